"""A wizard step asked for right after the calibration starts, before the suit's first samples
since have arrived (a suit switched on a moment later, or a loaded host), waits for them instead
of refusing; with no suit at all it is refused with what to do. A real ``imucap serve`` without
the demo suit, and a virtual suit over real UDP."""

from __future__ import annotations

import threading
import time
import urllib.error

import pytest

from backend.suit.senders import UdpSender
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.server_harness import running_server


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("wizfirst") / "sessions", demo=False, samples=False) as srv:
        yield srv


def test_with_no_suit_a_step_is_refused_with_what_to_do(server):
    status, _ = server.post("/api/calibration/start", {"name": "no suit", "facing_deg": 0})
    assert status == 201
    try:
        with pytest.raises(urllib.error.HTTPError) as exc:
            server.post("/api/calibration/step/still", {"duration_s": 1})
        assert exc.value.code == 409 and "switch the suit on" in exc.value.read().decode()
    finally:
        server.post("/api/calibration/cancel")


def test_a_step_asked_for_before_the_first_samples_waits_for_them(server):
    status, _ = server.post("/api/calibration/start", {"name": "suit a moment later", "facing_deg": 0})
    assert status == 201
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=3), segments=BODY_SEGMENTS[:4])
    sender = UdpSender("127.0.0.1", server.udp_port)

    def run():
        time.sleep(0.5)  # switched on just after the step was asked for
        suit.run(sender, realtime=True, duration_s=3.0)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        status, st = server.post("/api/calibration/step/still", {"duration_s": 1})
        assert status == 202 and st["state"] == "capturing", st
    finally:
        th.join(10)
        sender.close()
        server.post("/api/calibration/cancel")
