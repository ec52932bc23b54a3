"""Session exports and reprocessing with the offline orientation method (imucap HD): a virtual
take written as a recorded session with its truth (``imucap simulate --session --truth``),
exported with ``imucap export --method offline``, ``?method=offline`` on a real ``imucap serve``
and a session reprocessed with ``method: offline``."""

from __future__ import annotations

import subprocess
import sys
import urllib.error

import numpy as np
import pytest

from backend.export.session_files import session_file
from backend.sessions.reprocess import with_method
from backend.sessions.store import SessionStore
from fusion.evaluation.orientation_metrics import error_angles_deg
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import ROOT, Server

SECONDS = 8.0
NODES = 6
SEED = 11


def _cli(*args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "backend.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """(sessions folder, session id, the simulator's truth, the causal frames csv)."""
    tmp = tmp_path_factory.mktemp("hdsess")
    sessions, truth = tmp / "sessions", tmp / "truth.npz"
    out = _cli(
        "simulate",
        "--session",
        str(sessions),
        "--seconds",
        str(SECONDS),
        "--nodes",
        str(NODES),
        "--seed",
        str(SEED),
        "--truth",
        str(truth),
    )
    sid = out.split()[-1]
    store = SessionStore(sessions)
    store.open()
    try:
        meta = store.get(sid)
        meta["size_bytes"] = store.size(sid)
        causal = session_file(store, sid, meta, "csv").data.decode()
    finally:
        store.close()
    return sessions, sid, dict(np.load(truth)), causal


def _node_errors(text: str, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per node: total and inclination RMSE (deg) of the frames csv ``text`` against the true
    ``q_world_sensor``: the session has no calibration, so a node's segment orientation is its
    sensor's (frame k is the suit's tick k: one grid at the nodes' rate from the first sample)."""
    header = text.split("\n", 1)[0].split(",")
    f = numeric_frames(text)
    total, incl = [], []
    for j, seg in enumerate(truth["segments"]):
        q = f[:, [header.index(f"{seg}.q{a}") for a in "wxyz"]]
        n = min(len(q), len(truth["t"]))
        e_total, _, e_incl = error_angles_deg(q[:n], truth["q_world_sensor"][:n, j])
        total.append(np.sqrt(np.mean(e_total**2)))
        incl.append(np.sqrt(np.mean(e_incl**2)))
    return np.array(total), np.array(incl)


def test_offline_export_is_closer_to_the_truth_and_cached_apart(take, tmp_path):
    sessions, sid, truth, causal = take
    out = tmp_path / "offline.csv"
    _cli("export", sid, "--sessions", str(sessions), "--format", "csv", "--method", "offline", "-o", str(out))
    offline = out.read_text()
    cache = sessions / sid / "processed"
    cached = sorted(p.name for p in cache.glob("*.bin"))
    assert len(cached) == 2, cached  # the causal and the offline frames, keyed apart by the method
    assert offline != causal
    store = SessionStore(sessions)
    store.open()
    try:
        meta = store.get(sid)
        meta["size_bytes"] = store.size(sid)
        again = session_file(store, sid, with_method(meta, "offline"), "csv").data.decode()
        assert session_file(store, sid, meta, "csv").data.decode() == causal
    finally:
        store.close()
    assert again == offline and sorted(p.name for p in cache.glob("*.bin")) == cached  # from the cache
    t_c, i_c = _node_errors(causal, truth)
    t_o, i_o = _node_errors(offline, truth)
    # measured (8 s take, seed 11), per node: total causal 13.4-16.2, offline 7.3-15.2 deg (the
    # heading, the causal pass's, carries the uncalibrated hard iron); inclination causal 2.9-11.9,
    # offline 0.6-1.8 deg
    print(f"total causal {np.round(t_c, 2)} offline {np.round(t_o, 2)}")
    print(f"inclination causal {np.round(i_c, 2)} offline {np.round(i_o, 2)}")
    assert np.all(t_o <= t_c + 0.05) and t_o.mean() < t_c.mean()
    assert i_o.mean() < 0.5 * i_c.mean()


def test_server_downloads_and_reprocesses_with_the_offline_method(take):
    sessions, sid, truth, causal = take
    server = Server(sessions, demo=False)
    try:
        server.wait_ready(samples=False)
        offline = server.get(f"/api/sessions/{sid}/download/csv?method=offline", raw=True)[0].decode()
        assert server.get(f"/api/sessions/{sid}/download/csv", raw=True)[0].decode() == causal
        with pytest.raises(urllib.error.HTTPError) as bad:
            server.get(f"/api/sessions/{sid}/download/csv?method=nope", raw=True)
        assert bad.value.code == 422
        status, derived = server.post(f"/api/sessions/{sid}/reprocess", {"method": "offline"})
        assert status == 201 and derived["fusion"]["method"] == "offline" and derived["parent"] == sid
        # the derived session exports what ?method=offline gives (same frames; its own file names)
        own = server.get(f"/api/sessions/{derived['id']}/download/csv", raw=True)[0].decode()
        np.testing.assert_array_equal(numeric_frames(own), numeric_frames(offline))
        # and plays back with the causal filter it smooths (a stream cannot wait for the take's end)
        status, st = server.post(f"/api/sessions/{derived['id']}/playback", {"speed": 1.0})
        assert status == 200 and st["active"]
        server.post("/api/playback/stop")
        # a part of it keeps the method; the filter state saved at its cut is that causal filter's
        status, part = server.post(f"/api/sessions/{derived['id']}/trim", {"start_s": 2.0, "end_s": 6.0})
        assert status == 201 and part["fusion"]["method"] == "offline"
        assert (sessions / part["id"] / "filter_state.npz").is_file()
        cut = server.get(f"/api/sessions/{part['id']}/download/csv", raw=True)[0].decode()
        assert 350 <= len(numeric_frames(cut)) <= 450
    finally:
        server.stop()
    assert _node_errors(offline, truth)[1].mean() < _node_errors(causal, truth)[1].mean()
