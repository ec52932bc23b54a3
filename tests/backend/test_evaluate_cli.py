"""``imucap evaluate`` on the shipped CMU 131_01 clip (backend/data, no ../shared)."""

import json

import pytest

from backend.cli import main


@pytest.fixture(scope="module")
def report():
    import io
    from contextlib import redirect_stdout

    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["evaluate", "--json", "--seed", "3"]) == 0
    return json.loads(buf.getvalue())


def test_joint_angles_meet_the_targets(report):
    r = report["joint_rmse_deg"]
    assert len(r) == 14
    for j in ("knee_l", "knee_r", "elbow_l", "elbow_r"):
        assert r[j][0] <= 3.0, (j, r[j])
    for j, v in r.items():
        assert max(v) <= 5.0, (j, v)
    # the joints' errors without Euler angles: every joint scored, all within the target too
    rot = report["joint_rotation_rmse_deg"]
    assert set(rot) == set(r)
    assert 0.0 < max(rot.values()) <= 5.0, rot


def test_root_and_feet_are_reported(report):
    # drift measured 0.066-0.079 m for seeds 0-7 with the smoothed root velocity filter and the
    # feet nodes' accelerations (seed 3: 0.066; without those accelerations 0.082-0.101 m, seed 3
    # 0.092; the forward filter alone, as live, 0.096-0.104 m for seeds 0-3; the pin alone
    # 0.168-0.201 m; see docs/skeleton.md, "The smoothed root on CMU 131_01"). Sliding 1.74-1.96 cm
    # for seeds 0-7: the 2-cm target is met and asserted
    assert report["root_drift_m"] <= 0.08
    assert report["foot_sliding_cm"]["phases"] > 10
    assert report["foot_sliding_cm"]["max"] <= 2.0
    assert report["foot_sliding_cm"]["median"] < 1.0
    q = report["calibration_summary"]
    assert q["heading_mode"] == "shared" and q["npose_motion_deg_max"] < 3.0


def test_human_output_and_errors(capsys, tmp_path):
    assert main(["evaluate", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "knee_l" in out and "root horizontal drift" in out
    assert "coupled (no node" in out and "clavicle_l: coupled" in out
    assert main(["evaluate", "--motion", str(tmp_path / "missing.bvh")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["evaluate", "--method", "nope"]) == 2
