from pathlib import Path

import numpy as np
import pytest

from fusion.math import quaternion as quat
from fusion.simulation.bvh import (
    forward_kinematics,
    guess_unit_m,
    map_segments,
    parse_bvh,
    segment_rest_corrections,
    to_enu,
)
from fusion.skeleton.segments import BODY_SEGMENTS

ROOT = Path(__file__).resolve().parents[2]
CMU = ROOT / "backend" / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh"


def _tpose_bvh(root: str = "0 90 0  0 0 0", leg_out_cm: float = 0.0) -> str:
    """A tiny MotionBuilder/Mixamo-style skeleton in a T-pose, centimetres; ``leg_out_cm``: how
    far each knee and ankle is out from the joint above it in the zero pose (splayed legs)."""

    def j(name, off, body=""):
        return f"JOINT {name}\n{{\nOFFSET {off}\nCHANNELS 3 Zrotation Xrotation Yrotation\n{body}}}\n"

    end = "End Site\n{\nOFFSET 0 -10 0\n}\n"

    def arm(s, x):
        return j(
            f"{s}Shoulder",
            f"{x * 5} 10 0",
            j(
                f"{s}Arm",
                f"{x * 10} 0 0",
                j(
                    f"{s}ForeArm",
                    f"{x * 28} 0 0",
                    j(f"{s}Hand", f"{x * 26} 0 0", f"End Site\n{{\nOFFSET {x * 18} 0 0\n}}\n"),
                ),
            ),
        )

    def leg(s, x):
        return j(
            f"{s}UpLeg",
            f"{x * 10} -5 0",
            j(
                f"{s}Leg",
                f"{x * leg_out_cm} -45 0",
                j(f"{s}Foot", f"{x * leg_out_cm} -42 0", "End Site\n{\nOFFSET 0 -5 15\n}\n"),
            ),
        )

    spine = j(
        "Spine",
        "0 10 0",
        j(
            "Spine1",
            "0 20 0",
            j("Neck", "0 20 0", j("Head", "0 10 0", end.replace("-10", "20")))
            + arm("Left", 1)
            + arm("Right", -1),
        ),
    )
    hier = (
        "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        + spine
        + leg("Left", 1)
        + leg("Right", -1)
        + "}\n"
    )
    n_ch = 6 + 3 * hier.count("CHANNELS 3")
    frames = root + " 0" * (n_ch - 6)
    return (hier + f"MOTION\nFrames: 2\nFrame Time: 0.01\n{frames}\n{frames}\n"), n_ch


def test_shipped_cmu_file_parses_and_maps():
    b = parse_bvh(CMU.read_text())
    assert b.n_frames == 994 and abs(b.rate_hz - 120) < 0.01 and len(b.names) == 31
    assert abs(guess_unit_m(b) - 0.0254 / 0.45) < 1e-12
    m = map_segments(b)
    assert set(BODY_SEGMENTS) <= set(m)
    assert b.names[m["upper_arm_l"]] == "LeftShoulder" and b.names[m["thigh_r"]] == "RightHip"
    qw, pw = forward_kinematics(b)
    q, p = to_enu(qw, pw, guess_unit_m(b))
    head, foot = p[:, m["head"], 2], p[:, m["foot_l"], 2]
    assert np.all(head - foot > 0.5) and np.median(head - foot) > 1.1  # z is up, metres
    left = p[:, m["thigh_l"]] - p[:, m["thigh_r"]]
    fwd = quat.rotate(q[:, m["pelvis"]], np.array([1.0, 0, 0]))
    # the pelvis x axis points forward: left cross forward... y (left) = z x x
    assert np.mean(np.einsum("ij,ij->i", np.cross(np.array([0, 0, 1.0]), fwd), left)) > 0
    # the walk goes forward along the pelvis heading
    walk = p[-1, m["pelvis"]] - p[0, m["pelvis"]]
    assert walk @ fwd[0] > 1.5


def test_tpose_skeleton_with_common_names():
    text, n_ch = _tpose_bvh()
    b = parse_bvh(text)
    assert guess_unit_m(b) == 0.01
    m = map_segments(b)
    assert b.names[m["upper_arm_l"]] == "LeftArm"  # LeftShoulder is the clavicle here
    assert b.names[m["chest"]] == "Spine1" and b.names[m["shank_r"]] == "RightLeg"
    corr = segment_rest_corrections(b, m)
    # arms stretched out: the correction turns "down" into the rest bone direction
    d = quat.rotate(corr["forearm_l"], np.array([0, -1.0, 0]))
    np.testing.assert_allclose(d, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(corr["thigh_l"], quat.IDENTITY)


def test_splayed_legs_get_frames_along_their_bones():
    """A zero pose with the legs splayed 20 deg (as CMU's ASF-derived files have it) is not the
    N-pose: the thighs' and shanks' frames are turned so that "down" is along the bone (the
    virtual suit's N-pose then stands on straight legs, as a body model's legs are); the feet
    keep the file's frame, flat."""
    out = 45.0 * np.tan(np.deg2rad(20.0))
    b = parse_bvh(_tpose_bvh(leg_out_cm=out)[0])
    m = map_segments(b)
    corr = segment_rest_corrections(b, m)
    for seg, x, length in (("thigh_l", 1.0, 45.0), ("shank_l", 1.0, 42.0), ("thigh_r", -1.0, 45.0)):
        d = quat.rotate(corr[seg], np.array([0, -1.0, 0]))
        bone = np.array([x * out, -length, 0.0])
        np.testing.assert_allclose(d, bone / np.linalg.norm(bone), atol=1e-12)
    np.testing.assert_allclose(corr["foot_l"], quat.IDENTITY)


def test_channel_order_is_applied_as_listed():
    text, _ = _tpose_bvh("0 0 0  30 40 50")
    b = parse_bvh(text)
    qw, _ = forward_kinematics(b)
    ez, ex, ey = (quat.from_axis_angle(np.eye(3)[i], np.deg2rad(a)) for i, a in ((2, 30), (0, 40), (1, 50)))
    np.testing.assert_allclose(qw[0, 0], quat.mul(quat.mul(ez, ex), ey), atol=1e-12)


@pytest.mark.parametrize(
    "text, msg",
    [
        ("", "ended early"),
        ("HIERARCHY\nJOINT x", "ROOT"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n}\n", "unknown channel"),
        (
            "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n1\n",
            "need 2",
        ),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 x\n", "expected a number"),
    ],
)
def test_malformed_bvh_is_a_value_error(text, msg):
    with pytest.raises(ValueError, match=msg):
        parse_bvh(text)


def test_unmappable_skeleton_names_the_missing_segments():
    b = parse_bvh(
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n1\n"
    )
    with pytest.raises(ValueError, match="pelvis"):
        map_segments(b)
