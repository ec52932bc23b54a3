"""Storage faults against a real ``imucap serve`` (the demo suit over real UDP on 127.0.0.1): a disk
that fills up during a recording, a read-only sessions folder, a folder that cannot be made, and
the modes of the files written (0600) and folders made (0700).

The disk is a small tmpfs (``mount -t tmpfs``), which needs root; as root, mode bits do not stop
writes, so "read-only" is a tmpfs remounted ``ro``. Without root these tests are skipped (the
injected-ENOSPC tests of ``test_server_api.py`` still run).
"""

from __future__ import annotations

import json
import os
import sqlite3
import stat
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from backend.ingest.raw_file import read_raw
from tests.backend.server_harness import Server

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


def _mount(path: Path, size: str) -> None:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(path)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _free_bytes(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def _fill(path: Path, leave: int) -> Path:
    """A ballast file that leaves about ``leave`` bytes free on ``path``'s disk."""
    ballast = path / "ballast.bin"
    n = max(0, _free_bytes(path) - leave)
    with open(ballast, "wb") as f:
        f.write(b"\0" * n)
    return ballast


def _sessions_on(disk: Path, tmp_path: Path) -> Path:
    """``tmp_path/sessions``, a link to a folder on ``disk`` (the harness writes the server's log
    next to the sessions folder: it stays off the small disk); the store resolves the link."""
    target = disk / "sessions"
    target.mkdir(mode=0o700, exist_ok=True)
    link = tmp_path / "sessions"
    link.symlink_to(target)
    return link


def _client(srv: Server) -> httpx.Client:
    return httpx.Client(base_url=srv.base, timeout=30)


def _index_state(root: Path, sid: str) -> str | None:
    db = sqlite3.connect(f"file:{root / 'index.sqlite3'}?mode=ro", uri=True)
    try:
        row = db.execute("SELECT state FROM sessions WHERE id = ?", (sid,)).fetchone()
    finally:
        db.close()
    return None if row is None else row[0]


@needs_root
def test_disk_full_during_a_recording_on_a_real_server(tmp_path):
    mnt = tmp_path / "disk"
    _mount(mnt, "8m")
    srv = None
    try:
        srv = Server(_sessions_on(mnt, tmp_path))
        srv.wait_ready()
        root = mnt / "sessions"
        with _client(srv) as c:
            ballast = _fill(mnt, 300_000)
            r = c.post("/api/sessions", json={"kind": "recording", "name": "fills the disk"})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            t_end = time.monotonic() + 60
            while time.monotonic() < t_end and c.get("/api/health").json()["capture"]["active"]:
                time.sleep(0.3)
            cap = c.get("/api/health").json()["capture"]
            assert cap["active"] is False, "the disk never filled up"
            reason = cap["last_error"]["error"]
            assert "disk is full" in reason
            # the session is in state error with the reason: on disk, in the index, in the answers
            on_disk = json.loads((root / sid / "meta.json").read_text())
            assert on_disk["state"] == "error" and on_disk["error"] == reason, on_disk
            assert _index_state(root, sid) == "error"
            listed = {m["id"]: m for m in c.get("/api/sessions").json()}
            assert listed[sid]["state"] == "error" and listed[sid]["error"] == reason
            # every later change answers 507 with the reason; nothing answers 500
            for path, body in [
                (f"/api/sessions/{sid}/stop", None),
                (f"/api/sessions/{sid}/markers", {"label": "late", "t_s": 1.0}),
            ]:
                r = c.post(path, json=body) if body is not None else c.post(path)
                assert r.status_code == 507 and reason in r.json()["detail"], (path, r.status_code, r.text)
            r = c.post("/api/sessions", json={"kind": "recording", "name": "still full"})
            assert r.status_code == 507 and "disk is full" in r.json()["detail"], r.text
            for path in (
                f"/api/sessions/{sid}",
                f"/api/sessions/{sid}/download/raw",
                f"/api/sessions/{sid}/download/csv",
            ):
                assert c.get(path).status_code == 200, path
            # no temporary file left, no empty session from the refused start
            assert not list(root.rglob("*.tmp")), list(root.rglob("*.tmp"))
            assert not list(root.rglob(".reserve"))
            assert [m["id"] for m in c.get("/api/sessions").json()] == [sid]
            # the raw file reads back up to the failure (a torn last record is dropped by its CRC)
            info: dict = {}
            packets = list(read_raw(root / sid / "raw.imucraw", stats=info))
            assert len(packets) > 100
            print(
                f"\ndisk full after {len(packets)} packets ({on_disk.get('duration_s')} s); torn tail: {info.get('truncated')}"
            )
            # space back: a new recording works, the server never stopped
            ballast.unlink()
            r = c.post("/api/sessions", json={"kind": "recording", "name": "after"})
            assert r.status_code == 201, r.text
            time.sleep(1.5)
            done = c.post(f"/api/sessions/{r.json()['id']}/stop").json()
            assert done["state"] == "complete" and done["packets"] > 50
            assert srv.proc.poll() is None
            assert "Traceback" not in srv.output()
    finally:
        if srv is not None:
            srv.stop()
        _umount(mnt)


@needs_root
def test_read_only_sessions_folder_starts_with_recording_off(tmp_path):
    mnt = tmp_path / "disk"
    _mount(mnt, "16m")
    srv = None
    try:
        link = _sessions_on(mnt, tmp_path)
        root = mnt / "sessions"
        srv = Server(link)
        srv.wait_ready()
        with _client(srv) as c:
            sid = c.post("/api/sessions", json={"kind": "recording", "name": "take"}).json()["id"]
            time.sleep(2.0)
            assert c.post(f"/api/sessions/{sid}/stop").json()["state"] == "complete"
        srv.stop()
        r = subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True)
        assert r.returncode == 0, r.stderr
        srv = Server(link)
        h = srv.wait_ready()
        expected = f"sessions folder {root} is read-only"
        assert h["storage"]["writable"] is False and h["storage"]["recording"] is False
        assert (
            expected in h["storage"]["message"]
            and "--sessions DIR on a writable disk" in h["storage"]["message"]
        )
        with _client(srv) as c:
            r = c.post("/api/sessions", json={"kind": "recording", "name": "x"})
            assert r.status_code == 507 and expected in r.json()["detail"], r.text
            r = c.post("/api/calibration/start", json={"name": "cal"})
            assert r.status_code == 507, r.text
            for path, body in [
                (f"/api/sessions/{sid}/markers", {"label": "m", "t_s": 0.5}),
                (f"/api/sessions/{sid}/reprocess", {"method": "cf"}),
            ]:
                r = c.post(path, json=body)
                assert r.status_code == 507, (path, r.status_code, r.text)
            assert c.delete(f"/api/sessions/{sid}").status_code == 507
            # what is on the disk still reads, downloads and plays back
            assert [m["id"] for m in c.get("/api/sessions").json()] == [sid]
            assert c.get(f"/api/sessions/{sid}/download/raw").status_code == 200
            assert c.get(f"/api/sessions/{sid}/download/bvh").status_code == 200
            r = c.post(f"/api/sessions/{sid}/playback", json={"speed": 1.0})
            assert r.status_code == 200 and r.json()["active"] is True, r.text
            c.post("/api/playback/stop")
        _dashboard_shows(srv, expected)
        assert "Traceback" not in srv.output()
    finally:
        if srv is not None:
            srv.stop()
        _umount(mnt)


def _dashboard_shows(srv: Server, text: str) -> None:
    """The dashboard (real Chromium) shows the storage message."""
    from backend.testing.browser import CHROMIUM, chromium_browser

    pytest.importorskip("playwright.sync_api")
    if CHROMIUM is None:
        print("chromium missing: dashboard not checked")
        return
    with chromium_browser() as b:
        pg = b.new_page()
        pg.goto(srv.base + "/")
        banner = pg.locator("#storage-warning")
        banner.wait_for(state="visible", timeout=15_000)
        assert text in banner.inner_text()


def test_a_sessions_folder_that_cannot_be_made(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    (tmp_path / "sessions").symlink_to(blocker / "sessions")  # the harness logs next to the link
    srv = Server(tmp_path / "sessions", demo=False)
    try:
        h = srv.wait_ready(samples=False)
        assert h["storage"]["writable"] is False
        assert "cannot be created" in h["storage"]["message"] and "--sessions DIR" in h["storage"]["message"]
        with _client(srv) as c:
            assert c.get("/api/sessions").json() == []
            r = c.post("/api/sessions", json={"kind": "recording", "name": "x"})
            assert r.status_code == 507 and "cannot be created" in r.json()["detail"]
    finally:
        srv.stop()


def test_session_files_are_private_whatever_the_umask(tmp_path):
    root = tmp_path / "sessions"
    old = os.umask(0)  # the server inherits it: files would be 0666, folders 0777
    try:
        srv = Server(root)
    finally:
        os.umask(old)
    try:
        srv.wait_ready()
        with _client(srv) as c:
            sid = c.post("/api/sessions", json={"kind": "recording", "name": "modes"}).json()["id"]
            time.sleep(6.0)  # a filter checkpoint (every 5 s) too
            c.post(f"/api/sessions/{sid}/markers", json={"label": "m"})
            c.post(f"/api/sessions/{sid}/stop")
            assert c.post(f"/api/sessions/{sid}/reprocess", json={"method": "cf"}).status_code == 201
    finally:
        srv.stop()
    from backend.sessions.current_calibration import save_current_calibration

    old = os.umask(0)
    try:
        save_current_calibration(root, None, None, {}, {})
    finally:
        os.umask(old)
    seen = {"files": 0, "folders": 0}
    for p in [root, *root.rglob("*")]:
        mode = stat.S_IMODE(p.stat().st_mode)
        if p.is_dir():
            assert mode == 0o700, f"{p} is {mode:o}"
            seen["folders"] += 1
        elif not p.name.startswith("server_"):
            assert mode == 0o600, f"{p} is {mode:o}"
            seen["files"] += 1
    names = {p.name for p in root.rglob("*")}
    assert {
        "index.sqlite3",
        "calibration_current.json",
        "meta.json",
        "raw.imucraw",
        "filter_state.npz",
    } <= names
    assert any(p.parent.name == "checkpoints" for p in root.rglob("*.npz"))
    print(f"\n{seen['files']} files 0600, {seen['folders']} folders 0700")
