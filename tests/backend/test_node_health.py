"""Each node's health, live, through a real server: a virtual suit sends over real UDP, and when
its right hand comes near iron that node's status (``GET /api/nodes`` and the live status
message) says its magnetometer is disturbed while the others' do not; every node carries its
gyro bias, rest, drift and the age of the calibration in force, and the feet their stance."""

from __future__ import annotations

from tests.backend.health_helpers import (
    CALIBRATION_AGE_S,
    DISTURBED,
    by_segment,
    disturbed_suit_server,
    only_the_hand_disturbed,
)
from tests.backend.server_harness import live_messages, wait_until


def test_only_the_node_near_iron_reads_magnetically_disturbed(tmp_path):
    with disturbed_suit_server(tmp_path) as (server, before, _):
        assert not by_segment(before)[DISTURBED]["health"]["mag_disturbed"]
        nodes = wait_until(
            lambda: (lambda n: only_the_hand_disturbed(n) and n)(server.get("/api/nodes")),
            f"only {DISTURBED} to read disturbed",
        )
        hand = by_segment(nodes)[DISTURBED]["health"]
        assert hand["mag_norm_dev"] > 0.1 or abs(hand["mag_dip_dev_deg"]) > 10.0
        status = wait_until(
            lambda: [
                m
                for m in live_messages(server.base, "rate=1", 1.5)
                if m["type"] == "status" and only_the_hand_disturbed(m["nodes"])
            ],
            "a live status with only the hand disturbed",
        )[0]
        for n in status["nodes"] + nodes:
            h = n["health"]
            assert len(h["bias_deg_s"]) == 3 and 0.0 <= h["bias_sigma_deg_s"] < 1.0
            assert isinstance(h["rest"], bool) and isinstance(h["drift"], bool)
            assert abs(n["calibration_age_s"] - CALIBRATION_AGE_S) < 120.0
        feet = [n for n in nodes if n["segment"] in ("foot_l", "foot_r")]
        assert len(feet) == 2 and all(isinstance(n["health"]["stance"], bool) for n in feet)
        assert all("stance" not in n["health"] for n in nodes if n not in feet)
