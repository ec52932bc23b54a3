"""Downloads of a long take from a real ``imucap serve``: streamed from the file (the raw file,
or the processed cache it is written into a block at a time), with its ``Content-Length``, so
the page can show progress; complete and byte-identical to the cached file, cold and cached,
and to what ``imucap export`` writes (:func:`~backend.export.session_files.session_file`)."""

from __future__ import annotations

import urllib.request

import pytest

from backend.export.session_files import session_file
from backend.sessions.processed_cache import CACHE_DIR
from backend.sessions.store import SessionStore
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.server_harness import running_server

SECONDS = 180.0


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("stream") / "sessions"
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=7), segments=BODY_SEGMENTS[:10])
    meta = write_session(sessions, suit, seconds=SECONDS, name="long take")
    return sessions, meta["id"]


def _stream(base: str, path: str) -> tuple[bytes, dict, int]:
    """The body read in 64-KB pieces, the headers, and how many pieces came."""
    with urllib.request.urlopen(base + path, timeout=600) as r:
        headers = {k.lower(): v for k, v in r.headers.items()}
        parts = []
        while piece := r.read(65536):
            parts.append(piece)
    return b"".join(parts), headers, len(parts)


def _cached(folder, body: bytes) -> bytes:
    """The cached file holding ``body`` (the one of its size)."""
    same = [f.read_bytes() for f in (folder / CACHE_DIR).glob("*.bin") if f.stat().st_size == len(body)]
    assert len(same) == 1, "the download is not in the cache"
    return same[0]


def test_streamed_downloads_are_complete_and_identical_to_the_cache(take):
    sessions, sid = take
    folder = sessions / sid
    with running_server(sessions, demo=False, samples=False) as srv:
        for fmt in ("bvh", "csv", "csv?table=samples"):
            body, headers, pieces = _stream(srv.base, f"/api/sessions/{sid}/download/{fmt}")
            assert int(headers["content-length"]) == len(body) and pieces > 10
            assert body == _cached(folder, body), fmt
            again, headers2, _ = _stream(srv.base, f"/api/sessions/{sid}/download/{fmt}")  # cached
            assert again == body and int(headers2["content-length"]) == len(body)
            assert headers["content-disposition"].startswith('attachment; filename="long_take_')
        raw, headers, _ = _stream(srv.base, f"/api/sessions/{sid}/download/raw")
        assert raw == (folder / "raw.imucraw").read_bytes() and int(headers["content-length"]) == len(raw)
        bvh = _stream(srv.base, f"/api/sessions/{sid}/download/bvh")[0]
    text = bvh.decode()
    frames = int(text.split("Frames: ")[1].split()[0])
    assert frames == int(SECONDS * 100) and len(text.rstrip("\n").split("\n")[-1].split()) > 30
    store = SessionStore(sessions)
    store.open()
    try:
        meta = store.get(sid)
        assert session_file(store, sid, meta, "bvh").data == bvh
        for f in (folder / CACHE_DIR).glob("*.*"):
            f.unlink()
        assert session_file(store, sid, meta, "bvh").data == bvh  # made again, in this process
    finally:
        store.close()
