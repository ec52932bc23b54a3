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


def test_when_each_calibration_was_made_is_kept_in_the_file(tmp_path):
    from backend.sessions.current_calibration import load_calibration_times, save_current_calibration
    from fusion.calibration.result import CalibrationResult

    cal = CalibrationResult.identity(("pelvis",))
    save_current_calibration(tmp_path, cal, "default", {2: cal, 3: cal}, {2: "two"}, {None: 100.0, 2: 200.0})
    assert load_calibration_times(tmp_path) == {None: 100.0, 2: 200.0}  # actor 3's time is not known
    save_current_calibration(tmp_path, cal, "default", {}, {})  # as before the time was kept
    assert load_calibration_times(tmp_path) == {}
    assert load_calibration_times(tmp_path / "missing") == {}


def test_drift_is_warned_of_when_the_bias_is_uncertain_or_nothing_holds_the_heading():
    import time

    import numpy as np

    from backend.live.node_health import DRIFT_NO_REST_S
    from backend.live.pipeline import LivePipeline
    from backend.live.poses import PoseHub
    from fusion.orientation.imucap_state import S_BIASP, S_MAG_NORM, S_MAG_REF_NORM, S_STARTED, STATE_SIZE

    rows = np.zeros((4, STATE_SIZE))
    rows[:, S_STARTED] = 1.0
    sigma_deg = np.array([0.3, 0.7, 0.3, 0.3])
    for i, s in enumerate(np.radians(sigma_deg)):
        rows[i, S_BIASP : S_BIASP + 9] = np.diag([s * s] * 3).ravel()
    rows[:3, S_MAG_NORM] = rows[:3, S_MAG_REF_NORM] = 50.0  # node 3 has no reference field (6D)
    pipe = LivePipeline(PoseHub(), dict)
    pipe.load_filter_state(
        {
            "method": "imucap",
            "keys": np.array([[1, n] for n in range(4)]),
            "segments": np.array(["pelvis", "chest", "head", "hand_r"]),
            "rates": np.full(4, 100.0),
            "rows": rows,
            "last_t": np.zeros(4),
            "q_world_sensor": np.tile([1.0, 0, 0, 0], (4, 1)),
        }
    )
    h = pipe.health.nodes()
    np.testing.assert_allclose([h[(1, n)]["bias_sigma_deg_s"] for n in range(4)], sigma_deg, atol=1e-3)
    assert [h[(1, n)]["drift"] for n in range(4)] == [False, True, False, False]
    # no rest for longer than DRIFT_NO_REST_S: a warning only where no magnetometer holds the heading
    for n in (2, 3):
        pipe.health.last_rest[(1, n)] = time.time() - DRIFT_NO_REST_S - 60.0
    pipe.health.every_s = 0.0
    h = pipe.health.nodes()
    assert [h[(1, n)]["drift"] for n in range(4)] == [False, True, False, True]
    assert h[(1, 3)]["no_rest_s"] > DRIFT_NO_REST_S
