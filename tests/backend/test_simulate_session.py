"""``imucap simulate --session DIR``: a virtual take written as a recorded session, and the same
suit sent over real UDP to a real ``imucap serve`` and recorded there: the same exports."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
import time

import numpy as np
import pytest

from backend.export.session_files import session_file
from backend.sessions.store import SessionStore
from backend.suit.senders import UdpSender
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import ROOT, Server, parse_bvh

SECONDS = 6.0
NODES = 6
SEED = 11


def _suit() -> VirtualSuit:
    # what `imucap simulate --seconds 6 --nodes 6 --seed 11` builds
    return VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=SEED), segments=BODY_SEGMENTS[:NODES])


def _simulate_session(folder) -> str:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "backend.cli",
            "simulate",
            "--session",
            str(folder),
            "--seconds",
            str(SECONDS),
            "--nodes",
            str(NODES),
            "--seed",
            str(SEED),
            "--name",
            "virtual",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "x real time" in out.stderr  # the progress line
    return out.stdout.split()[-1]


def _frames(text: str) -> tuple[list[str], np.ndarray]:
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], numeric_frames(text)


def _aligned(live: dict, virtual: dict, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``a`` (over UDP) and ``b`` (virtual) of the same frames: the frame grids follow the
    gateway clock, and one may start a frame later (a first datagram the loaded host read after
    the recording's first frame); the CSVs' ``t_gateway`` columns give the shift."""
    h, f_live = _frames(live["csv"])
    _, f_virt = _frames(virtual["csv"])
    col = h.index("t_gateway")
    shift = int(round((f_live[0, col] - f_virt[0, col]) * 100.0))  # frames of 10 ms
    if abs(shift) > 1:
        raise AssertionError(f"the frame grids start {shift} frames apart")
    a, b = (a, b[shift:]) if shift >= 0 else (a[-shift:], b)
    n = min(len(a), len(b))
    return a[:n], b[:n]


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """(exports of the take recorded over UDP, exports of the simulated session, their metas)."""
    tmp = tmp_path_factory.mktemp("simsess")
    server = Server(tmp / "live", demo=False)
    try:
        server.wait_ready(samples=False)
        _, started = server.post("/api/sessions", {"kind": "recording", "name": "over udp"})
        sid = started["id"]
        sender = UdpSender("127.0.0.1", server.udp_port)
        try:
            _suit().run(sender, realtime=True, duration_s=SECONDS)
        finally:
            sender.close()
        time.sleep(0.5)
        server.post(f"/api/sessions/{sid}/stop")
        live_meta = server.get(f"/api/sessions/{sid}")
        live = {
            "csv": server.get(f"/api/sessions/{sid}/download/csv", raw=True)[0].decode(),
            "bvh": server.get(f"/api/sessions/{sid}/download/bvh", raw=True)[0].decode(),
        }
    finally:
        server.stop()
    vsid = _simulate_session(tmp / "virtual")
    store = SessionStore(tmp / "virtual")
    store.open()
    vmeta = store.get(vsid)
    assert [s["id"] for s in store.list()] == [vsid]  # the index entry
    virtual = {
        "csv": session_file(store, vsid, vmeta, "csv").data.decode(),
        "bvh": session_file(store, vsid, vmeta, "bvh").data.decode(),
    }
    files = sorted(p.name for p in store.folder(vsid).iterdir())
    store.close()
    return live, virtual, live_meta, vmeta, files


def test_session_is_complete(both):
    _, _, _, vmeta, files = both
    assert vmeta["state"] == "complete" and vmeta["kind"] == "recording"
    assert {"meta.json", "raw.imucraw"} <= set(files)
    assert vmeta["packets"] > SECONDS * 100
    assert vmeta["fusion"]["method"] == "imucap"


def test_same_nodes_and_duration(both):
    _, _, live_meta, vmeta, _ = both
    seg = lambda m: sorted((n["node"], n["segment"], n["rate_hz"]) for n in m["nodes"])  # noqa: E731
    assert seg(vmeta) == seg(live_meta)
    assert len(vmeta["nodes"]) == NODES
    # the recording runs a little before and after the take; its packets span the take
    print(f"duration: over UDP {live_meta['duration_s']} s (recording), virtual {vmeta['duration_s']} s")
    assert abs(vmeta["duration_s"] - SECONDS) <= 0.01 * SECONDS + 0.02


def test_frames_csv_agree(both):
    live, virtual, _, _, _ = both
    h_live, f_live = _frames(live["csv"])
    h_virt, f_virt = _frames(virtual["csv"])
    assert h_live == h_virt
    n_live, n_virt = len(f_live), len(f_virt)
    print(f"frames: over UDP {n_live}, virtual {n_virt}")
    assert abs(n_live - n_virt) <= 0.01 * n_virt + 1
    a, b = _aligned(live, virtual, f_live, f_virt)
    q_cols = [i for i, h in enumerate(h_live) if h.endswith((".qw", ".qx", ".qy", ".qz"))]
    assert q_cols
    diff = np.abs(a[:, q_cols] - b[:, q_cols])
    off = np.mean(diff > 1e-4)
    print(f"segment quaternions: max |diff| {diff.max():.2e}, {off:.3%} of values off by > 1e-4")
    # the same packets: only receive times differ, and the frames follow the gateway clock
    assert off < 1e-3


def test_bvh_agree(both):
    live, virtual, _, _, _ = both
    b_live, b_virt = parse_bvh(live["bvh"]), parse_bvh(virtual["bvh"])
    assert [j["name"] for j in b_live["joints"]] == [j["name"] for j in b_virt["joints"]]
    a, b = b_live["motion"], b_virt["motion"]
    assert abs(len(a) - len(b)) <= 0.01 * len(b) + 1
    a, b = _aligned(live, virtual, a, b)
    rot = np.abs(a[:, 3:] - b[:, 3:])
    rot = np.minimum(rot, 360 - rot)  # angles wrap
    off = np.mean(rot > 0.01)
    print(f"BVH rotations: max |diff| {rot.max():.2f} deg, {off:.3%} of values off by > 0.01 deg")
    assert off < 1e-3
