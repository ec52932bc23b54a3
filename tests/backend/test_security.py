"""Property tests for the server's pure security helpers: session ids and
download names that cannot leave the sessions folder, and the token check.

The helpers live with the server (``backend.sessions.names``, ``backend.server.auth``); the server's
own tests cover the routes. These add hostile and arbitrary input (hypothesis)."""

import hmac
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.server.auth import TokenAuth
from backend.sessions.names import check_name, is_valid_id, new_session_id, safe_filename

STEM = re.compile(r"[A-Za-z0-9_-]{1,80}")
WINDOWS_RESERVED = (
    {"CON", "PRN", "AUX", "NUL"} | {f"COM{i}" for i in range(10)} | {f"LPT{i}" for i in range(10)}
)

HOSTILE = [
    "..",
    "../..",
    "../../etc/passwd",
    "..\\..\\windows\\system32",
    "/etc/passwd",
    "C:\\x",
    "\\\\server\\share",
    "a/../../b",
    "\x00",
    "a\x00b",
    "con",
    "CON",
    "nul.txt",
    "Com1",
    "lpt9",
    "aux.",
    " con ",
    "COM¹",
    "." * 300,
    "x" * 10_000,
    "",
    "   ",
    "-",
    "_",
    "é",
    "日本語",
    "\u202e",
    "\ud800",
    "\r\n",
    "~root",
    "$HOME",
    "%2e%2e%2f",
    "..%c0%af",
    "a:b",
    "a|b",
    'a*?"<>',
    "\t",
]


def _download_name(name: str) -> str:
    """What the sessions router sends as the file name: stem + '_' + id + extension."""
    return safe_filename(name) + "_" + new_session_id(0) + ".bvh"


@pytest.mark.parametrize("name", HOSTILE)
def test_hostile_session_names_give_plain_download_names(name, tmp_path):
    stem = safe_filename(name)
    assert STEM.fullmatch(stem), stem
    dl = _download_name(name)
    assert (tmp_path / dl).resolve().parent == tmp_path.resolve()
    assert dl.split(".")[0].upper() not in WINDOWS_RESERVED  # the '_<id>' suffix keeps 'con' usable


@settings(max_examples=300, deadline=None)
@given(name=st.text(max_size=300))
def test_any_text_gives_a_download_name_inside_the_folder(name, tmp_path_factory):
    stem = safe_filename(name)
    assert STEM.fullmatch(stem) and "." not in stem and "/" not in stem and "\\" not in stem
    root = tmp_path_factory.getbasetemp().resolve()
    assert (root / _download_name(name)).resolve().parent == root


@settings(max_examples=300, deadline=None)
@given(sid=st.one_of(st.text(max_size=40), st.from_regex(r"[0-9]{8}T[0-9]{6}-[0-9a-f]{6}", fullmatch=True)))
def test_only_server_made_ids_are_valid_and_they_stay_inside(sid, tmp_path_factory):
    if is_valid_id(sid):
        root = tmp_path_factory.getbasetemp().resolve()
        assert (root / sid).resolve().parent == root
        assert re.fullmatch(r"[0-9a-fT-]+", sid)
    for bad in ("..", "../" + sid, sid + "/..", sid + "\x00", "/" + sid, sid + "\n"):
        assert not is_valid_id(bad)


@settings(max_examples=200, deadline=None)
@given(name=st.text(max_size=200))
def test_session_names_with_control_characters_or_nul_are_refused(name):
    try:
        kept = check_name(name)
    except ValueError:
        return
    assert "\x00" not in kept and "\n" not in kept and 0 < len(kept) <= 120


def _scope(authorization: str | None = None, query: str = "") -> dict:
    headers = [] if authorization is None else [(b"authorization", authorization.encode("latin-1"))]
    return {"type": "http", "headers": headers, "query_string": query.encode("latin-1")}


@settings(max_examples=200, deadline=None)
@given(
    token=st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=64),
    given_=st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=126), max_size=64),
)
def test_bearer_token_accepted_exactly(token, given_):
    auth = TokenAuth(token)
    assert auth.check_scope(_scope(f"Bearer {token}"))[0]
    assert auth.check_scope(_scope(f"Bearer {given_}"))[0] == (given_ == token)
    assert not auth.check_scope(_scope())[0]


def test_token_comparison_is_hmac_compare_digest(monkeypatch):
    calls = []
    real = hmac.compare_digest
    monkeypatch.setattr(hmac, "compare_digest", lambda a, b: calls.append((a, b)) or real(a, b))
    auth = TokenAuth("s3cret")
    assert not auth.check_scope(_scope("Bearer s3crex"))[0]
    assert (b"s3crex", b"s3cret") in calls  # constant-time primitive, on bytes


def test_a_non_ascii_token_matches_in_the_header_and_the_query():
    from urllib.parse import quote

    token = "clé-été-токен"
    auth = TokenAuth(token)
    raw = [(b"authorization", b"Bearer " + token.encode())]  # what an HTTP client sends: UTF-8 bytes
    assert auth.check_scope({"type": "http", "headers": raw, "query_string": b""})[0]
    assert auth.check_scope(
        {"type": "http", "headers": [], "query_string": f"token={quote(token)}".encode()}
    )[0]
    wrong = [(b"authorization", b"Bearer " + b"cle-ete")]
    assert not auth.check_scope({"type": "http", "headers": wrong, "query_string": b""})[0]
