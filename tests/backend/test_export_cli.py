"""``imucap export``: a session recorded by a real ``imucap serve`` (the virtual suit over real UDP)
written in every format, byte for byte what the HTTP download of the same session gives."""

from __future__ import annotations

import time

import pytest

from backend.cli import main
from backend.export.session_files import FORMATS
from tests.backend.server_harness import running_server

RECORD_S = 3.0


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """``(sessions folder, session id, {format: downloaded bytes})``; the server stopped."""
    sessions = tmp_path_factory.mktemp("export") / "sessions"
    with running_server(sessions) as srv:
        status, meta = srv.post("/api/sessions", {"kind": "recording", "name": "take 1"})
        assert status == 201
        time.sleep(RECORD_S)
        status, _ = srv.post(f"/api/sessions/{meta['id']}/stop")
        assert status == 200
        sid = meta["id"]
        downloads = {fmt: srv.get(f"/api/sessions/{sid}/download/{fmt}", raw=True) for fmt in FORMATS}
        downloads["samples"] = srv.get(f"/api/sessions/{sid}/download/csv?table=samples", raw=True)
    return sessions, sid, downloads


@pytest.mark.parametrize("fmt", FORMATS)
def test_export_equals_the_download(recorded, tmp_path, fmt):
    sessions, sid, downloads = recorded
    body, headers = downloads[fmt]
    out = tmp_path / f"out.{fmt}"
    assert main(["export", sid, "--sessions", str(sessions), "--format", fmt, "-o", str(out)]) == 0
    assert out.read_bytes() == body
    assert len(body) > 100


def test_export_of_a_session_folder_with_the_download_name(recorded, tmp_path, monkeypatch):
    sessions, sid, downloads = recorded
    body, headers = downloads["samples"]
    monkeypatch.chdir(tmp_path)
    assert main(["export", str(sessions / sid), "--format", "csv", "--table", "samples"]) == 0
    name = headers["content-disposition"].split('filename="')[1].rstrip('"')
    assert (tmp_path / name).read_bytes() == body


def test_export_errors_say_what_to_do(recorded, tmp_path, capsys):
    sessions, sid, _ = recorded
    assert main(["export", "20200101T000000-abcdef", "--sessions", str(sessions), "--format", "bvh"]) == 2
    assert "no session 20200101T000000-abcdef" in capsys.readouterr().err
    assert main(["export", "../etc", "--sessions", str(sessions), "--format", "bvh"]) == 2
    assert "neither a session folder nor a session id" in capsys.readouterr().err
    out = tmp_path / "x.bvh"
    assert (
        main(["export", sid, "--sessions", str(sessions), "--format", "bvh", "--actor", "9", "-o", str(out)])
        == 2
    )
    assert "has no actor 9" in capsys.readouterr().err and not out.exists()
    assert main(["export", sid, "--sessions", str(sessions), "--format", "csv", "--method", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'nope'" in err and "offline" in err  # the names it takes
