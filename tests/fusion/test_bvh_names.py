"""BVH naming conventions: detection from the hierarchy, ``--map`` files, units, compositions.

Every hierarchy here is synthetic (built below, a couple of frames); the CMU file that ships is
in ``tests/fusion/test_bvh.py``.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusion.simulation.bvh import bone_vector, guess_unit_m, map_segments, parse_bvh, segment_map, with_map
from fusion.simulation.bvh_names import detect_segments, segments_from_map, split_name
from fusion.skeleton.segments import BODY_SEGMENTS

ROOT = Path(__file__).resolve().parents[2]

#: role -> (parent role, offset in cm: BVH axes, Y up, +Z forward, left at +X); "x" is the side sign
_GEOMETRY = {
    "hips": (None, (0, 0, 0)),
    "neck": ("chest", (0, 10, 0)),
    "head": ("neck", (0, 10, 0)),
    "clav": ("chest", ("3x", 8, 0)),
    "uarm": ("clav", ("15x", 0, 0)),
    "farm": ("uarm", (0, -30, 0)),
    "hand": ("farm", (0, -25, 0)),
    "butt": ("hips", ("4x", -2, 0)),
    "thigh": ("butt", ("6x", -3, 0)),
    "shank": ("thigh", (0, -42, 0)),
    "foot": ("shank", (0, -40, 0)),
    "toe": ("foot", (0, -5, 12)),
}
_END = {"head": (0, 15, 0), "hand": (0, -18, 0), "foot": (0, -5, 15), "toe": (0, 0, 5)}


def build_bvh(names: dict, spine: list[str], scale: float = 1.0, reference: str | None = None) -> str:
    """BVH text of an N-pose skeleton. ``names``: role -> joint name (``{S}`` Left/Right,
    ``{s}`` l/r, ``{X}`` L/R), roles left out are missing joints (their offset goes to the
    child); ``spine``: the joint names from the hips up to the chest (the last is the chest),
    50 cm in all; ``reference``: a still root above the hips, whose child carries 6 channels."""
    sides = (("Left", "l", "L", 1), ("Right", "r", "R", -1))

    def name(role, side):
        return names[role].format(S=side[0], s=side[1], X=side[2])

    def off(role, side):
        return np.array([float(str(v).replace("x", "")) * side[3] if "x" in str(v) else float(v)
                         for v in _GEOMETRY[role][1]])  # fmt: skip

    def joint(role, side, extra=np.zeros(3), indent=1) -> str:
        """A joint and its subtree; roles not in ``names`` are skipped (offset passed on)."""
        o = off(role, side) + extra
        kids = [r for r, (p, _) in _GEOMETRY.items() if p == role]
        if role not in names:
            return "".join(joint(k, side, o, indent) for k in kids)
        body = "".join(joint(k, side, np.zeros(3), indent + 1) for k in kids)
        if not body and role in _END:
            e = np.array(_END[role], float) * scale
            body = f"End Site\n{{\nOFFSET {e[0]:g} {e[1]:g} {e[2]:g}\n}}\n"
        o = o * scale
        return (
            f"JOINT {name(role, side)}\n{{\nOFFSET {o[0]:g} {o[1]:g} {o[2]:g}\n"
            f"CHANNELS 3 Zrotation Xrotation Yrotation\n{body}}}\n"
        )

    # the spine chain, chest on top, with neck and arms
    top = joint("neck", sides[0]) + joint("clav", sides[0]) + joint("clav", sides[1])
    step = 50.0 / len(spine) * scale
    chain = top
    for s in reversed(spine):
        chain = f"JOINT {s}\n{{\nOFFSET 0 {step:g} 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n{chain}}}\n"
    legs = joint("butt", sides[0]) + joint("butt", sides[1])
    six = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
    hips = f"{names['hips']}\n{{\nOFFSET 0 0 0\n{six}\n{chain}{legs}}}\n"
    if reference:
        text = f"HIERARCHY\nROOT {reference}\n{{\nOFFSET 0 0 0\n{six}\nJOINT {hips}}}\n"
    else:
        text = f"HIERARCHY\nROOT {hips}"
    n_ch = text.count("CHANNELS 3") * 3 + text.count("CHANNELS 6") * 6
    rows = []
    for k in range(2):
        row = np.zeros(n_ch)
        first = 6 if reference else 0
        row[first : first + 3] = (5.0 * k * scale, 95.0 * scale, 0.0)
        rows.append(" ".join(f"{v:g}" for v in row))
    return text + "MOTION\nFrames: 2\nFrame Time: 0.0333333\n" + "\n".join(rows) + "\n"


_LIMBS = ("uarm", "farm", "hand", "thigh", "shank", "foot")
_SEG_OF = {
    "uarm": "upper_arm",
    "farm": "forearm",
    "hand": "hand",
    "thigh": "thigh",
    "shank": "shank",
    "foot": "foot",
}

CONVENTIONS = {
    "cmu": (
        {"hips": "Hips", "neck": "Neck", "head": "Head", "clav": "{S}Collar", "uarm": "{S}Shoulder",
         "farm": "{S}Elbow", "hand": "{S}Wrist", "butt": "{X}HipJoint", "thigh": "{S}Hip",
         "shank": "{S}Knee", "foot": "{S}Ankle", "toe": "{S}Toe"},
        ["lowerback", "Chest", "Chest2"],
    ),
    "daz": (
        {"hips": "hip", "neck": "neck", "head": "head", "clav": "{s}Collar", "uarm": "{s}Shldr",
         "farm": "{s}ForeArm", "hand": "{s}Hand", "butt": "{s}Buttock", "thigh": "{s}Thigh",
         "shank": "{s}Shin", "foot": "{s}Foot"},
        ["abdomen", "chest"],
    ),
    "unity": (
        {"hips": "Hips", "neck": "Neck", "head": "Head", "clav": "{S}Shoulder", "uarm": "{S}UpperArm",
         "farm": "{S}LowerArm", "hand": "{S}Hand", "thigh": "{S}UpperLeg", "shank": "{S}LowerLeg",
         "foot": "{S}Foot", "toe": "{S}Toes"},
        ["Spine", "Chest", "UpperChest"],
    ),
    "unity_suffix": (
        {"hips": "Hips", "neck": "Neck", "head": "Head", "clav": "Shoulder_{X}", "uarm": "UpperArm_{X}",
         "farm": "LowerArm_{X}", "hand": "Hand_{X}", "thigh": "UpperLeg_{X}", "shank": "LowerLeg_{X}",
         "foot": "Foot_{X}", "toe": "Toes_{X}"},
        ["Spine", "Chest"],
    ),
    "mixamo": (
        {"hips": "mixamorig:Hips", "neck": "mixamorig:Neck", "head": "mixamorig:Head",
         "clav": "mixamorig:{S}Shoulder", "uarm": "mixamorig:{S}Arm", "farm": "mixamorig:{S}ForeArm",
         "hand": "mixamorig:{S}Hand", "thigh": "mixamorig:{S}UpLeg", "shank": "mixamorig:{S}Leg",
         "foot": "mixamorig:{S}Foot", "toe": "mixamorig:{S}ToeBase"},
        ["mixamorig:Spine", "mixamorig:Spine1", "mixamorig:Spine2"],
    ),
    "mixamo_other_prefix": (
        {"hips": "Char1:Hips", "neck": "Char1:Neck", "head": "Char1:Head", "clav": "Char1:{S}Shoulder",
         "uarm": "Char1:{S}Arm", "farm": "Char1:{S}ForeArm", "hand": "Char1:{S}Hand",
         "thigh": "Char1:{S}UpLeg", "shank": "Char1:{S}Leg", "foot": "Char1:{S}Foot"},
        ["Char1:Spine", "Char1:Spine1"],
    ),
    "humanik": (
        {"hips": "Hips", "neck": "Neck", "head": "Head", "clav": "{S}Shoulder", "uarm": "{S}Arm",
         "farm": "{S}ForeArm", "hand": "{S}Hand", "thigh": "{S}UpLeg", "shank": "{S}Leg",
         "foot": "{S}Foot", "toe": "{S}ToeBase"},
        ["Spine", "Spine1", "Spine2", "Spine3"],
    ),
    "rigify": (
        {"hips": "DEF-spine", "neck": "DEF-spine.004", "head": "DEF-spine.006", "clav": "DEF-shoulder.{X}",
         "uarm": "DEF-upper_arm.{X}", "farm": "DEF-forearm.{X}", "hand": "DEF-hand.{X}",
         "thigh": "DEF-thigh.{X}", "shank": "DEF-shin.{X}", "foot": "DEF-foot.{X}", "toe": "DEF-toe.{X}"},
        ["DEF-spine.001", "DEF-spine.002", "DEF-spine.003"],
    ),
}  # fmt: skip

LABELS = {"unity_suffix": "unity", "mixamo_other_prefix": "mixamo", "humanik": "humanik"}


def _expected(names: dict, spine: list[str]) -> dict[str, str]:
    out = {"pelvis": names["hips"], "chest": spine[-1], "head": names["head"]}
    for S, s, X in (("Left", "l", "L"), ("Right", "r", "R")):
        for role in _LIMBS:
            out[f"{_SEG_OF[role]}_{s}"] = names[role].format(S=S, s=s, X=X)
    return out


@pytest.mark.parametrize("conv", sorted(CONVENTIONS))
def test_every_convention_is_detected_from_the_hierarchy(conv):
    names, spine = CONVENTIONS[conv]
    ref = "Reference" if conv == "humanik" else ("joint_Root" if conv == "unity_suffix" else None)
    b = parse_bvh(build_bvh(names, spine, reference=ref))
    sm = detect_segments(b)
    assert sm.joint_names(b.names) == _expected(names, spine)
    assert sm.convention.split("/")[0] == LABELS.get(conv, conv)
    # the spine joints below the chest are composed into the lumbar angle, and said so
    lumbar = [n for n in sm.notes if n.startswith("chest ")]
    if len(spine) > 1:
        assert lumbar and all(s in lumbar[0] for s in spine[:-1])
    assert guess_unit_m(b) == 0.01


def test_a_still_reference_root_is_folded_into_the_hips():
    names, spine = CONVENTIONS["unity_suffix"]
    b = parse_bvh(build_bvh(names, spine, reference="joint_Root"))
    assert b.names[0] == "Hips" and b.parents[0] == -1
    from fusion.simulation.bvh import local_rotations

    root, _ = local_rotations(b)
    np.testing.assert_allclose(root[:, 0], [0.0, 5.0])  # the hips' own position channels move it


def test_split_name_sides_and_prefixes():
    assert split_name("mixamorig:LeftForeArm") == ("l", "forearm", "")
    assert split_name("DEF-upper_arm.L.001") == ("l", "upperarm", "001")
    assert split_name("rShldr") == ("r", "shldr", "")
    assert split_name("UpperLeg_R") == ("r", "upperleg", "")
    assert split_name("L_Thigh") == ("l", "thigh", "")
    assert split_name("lhand") == ("l", "hand", "")
    assert split_name("LowerBack") == (None, "lowerback", "")
    assert split_name("Bip01_L_Calf") == ("l", "calf", "")


@pytest.mark.parametrize(
    "drop, composed, rigid",
    [
        ({"clav"}, [], ["foot_l (LeftFoot): LeftToes"]),  # no clavicles: nothing to compose at the shoulder
        ({"toe"}, ["upper_arm_l (LeftUpperArm): composes LeftShoulder"], []),  # no toes: nothing left out
    ],
)
def test_missing_clavicles_or_toes_map_and_say_what_was_composed(drop, composed, rigid):
    names, spine = CONVENTIONS["unity"]
    names = {k: v for k, v in names.items() if k not in drop}
    b = parse_bvh(build_bvh(names, spine))
    sm = segment_map(b)
    assert sm.joint_names(b.names) == _expected(names, spine)
    shoulder = [n for n in sm.notes if n.startswith("upper_arm_l")]
    toes = [n for n in sm.notes if n.startswith("foot_l")]
    assert [n for n in shoulder if any(c in n for c in composed)] == shoulder if composed else not shoulder
    assert [n for n in toes if any(r in n for r in rigid)] == toes if rigid else not toes
    if "clav" in drop:  # the shoulder offset went to the upper arm: the arm is still 15+3 cm out
        assert np.isclose(b.offsets[b.index("LeftUpperArm")][0], 18.0)


def test_a_four_joint_spine_composes_three_joints_into_the_lumbar_angle():
    names, spine = CONVENTIONS["humanik"]
    sm = segment_map(parse_bvh(build_bvh(names, spine)))
    (lumbar,) = [n for n in sm.notes if n.startswith("chest")]
    assert lumbar == "chest (Spine3): composes Spine, Spine1, Spine2 into the pelvis-chest joint angle"


def test_a_single_spine_joint_is_the_chest():
    names, _ = CONVENTIONS["humanik"]
    sm = segment_map(parse_bvh(build_bvh(names, ["Spine"])))
    assert sm.joint_names(parse_bvh(build_bvh(names, ["Spine"])).names)["chest"] == "Spine"
    assert not [n for n in sm.notes if n.startswith("chest")]


@pytest.mark.parametrize("lying", [False, True])
@pytest.mark.parametrize("unit_m", [1.0, 0.01, 0.0254])
def test_units_from_the_skeleton_size_give_the_same_lengths_in_metres(unit_m, lying):
    """Metres, centimetres, inches; also when the zero pose is not standing (offsets turned
    90 deg about the forward axis: the figure lies on its side, as in baked-orient exports)."""
    from dataclasses import replace

    names, spine = CONVENTIONS["mixamo"]
    b = parse_bvh(build_bvh(names, spine, scale=0.01 / unit_m))
    if lying:
        b = replace(b, offsets=b.offsets @ np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]]).T)
    assert guess_unit_m(b) == pytest.approx(unit_m)
    m = map_segments(b)
    lengths = {
        s: guess_unit_m(b) * np.linalg.norm(bone_vector(b, m[s])) for s in ("thigh_l", "shank_l", "forearm_r")
    }
    assert lengths == pytest.approx({"thigh_l": 0.42, "shank_l": 0.40, "forearm_r": 0.25}, rel=1e-5)


def _generic():
    names = {"hips": "Becken", "neck": "Hals", "head": "Kopf", "uarm": "Oberarm{X}", "farm": "Unterarm{X}",
             "hand": "Hand{X}x", "thigh": "Oberschenkel{X}", "shank": "Unterschenkel{X}",
             "foot": "Fuss{X}"}  # fmt: skip
    return parse_bvh(build_bvh(names, ["Ruecken"]))


def test_unknown_names_are_refused_with_the_joints_and_the_map_format():
    b = _generic()
    with pytest.raises(ValueError) as e:
        detect_segments(b)
    msg = str(e.value)
    assert "Oberschenkel" in msg and "Becken" in msg  # the joints it found
    assert "--map FILE.json" in msg and '"pelvis": "Hips"' in msg  # what to write


def _generic_map() -> dict:
    m = {"pelvis": "Becken", "chest": "Ruecken", "head": "Kopf"}
    for X, s in (("L", "l"), ("R", "r")):
        m |= {f"upper_arm_{s}": f"Oberarm{X}", f"forearm_{s}": f"Unterarm{X}", f"hand_{s}": f"Hand{X}x",
              f"thigh_{s}": f"Oberschenkel{X}", f"shank_{s}": f"Unterschenkel{X}", f"foot_{s}": f"Fuss{X}"}  # fmt: skip
    return m


def test_a_map_file_maps_anything():
    b = with_map(_generic(), _generic_map())
    assert segment_map(b).convention == "map file"
    assert b.names[map_segments(b)["shank_r"]] == "UnterschenkelR"
    assert guess_unit_m(b) == 0.01


@pytest.mark.parametrize(
    "edit, msg",
    [
        (lambda m: m.pop("shank_l"), "shank_l"),
        (lambda m: m.update(foot_r="FussRechts"), "FussRechts"),
        (lambda m: m.update(knee_l="UnterschenkelL"), "knee_l"),
        (lambda m: m.update(hand_l="Kopf"), "hand_l"),  # not below the forearm
    ],
)
def test_map_errors_name_the_missing_segment_or_joint(edit, msg):
    m = _generic_map()
    edit(m)
    with pytest.raises(ValueError, match=msg):
        segments_from_map(_generic(), m)


def test_map_option_of_the_commands_names_the_missing_joint(tmp_path):
    bvh = tmp_path / "generic.bvh"
    names = {"hips": "Becken", "neck": "Hals", "head": "Kopf", "uarm": "Oberarm{X}", "farm": "Unterarm{X}",
             "hand": "Hand{X}x", "thigh": "Oberschenkel{X}", "shank": "Unterschenkel{X}", "foot": "Fuss{X}"}  # fmt: skip
    bvh.write_text(build_bvh(names, ["Ruecken"]))
    m = _generic_map()
    m["foot_l"] = "LinkerFuss"
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps(m))
    for cmd in (["evaluate"], ["simulate", "--udp", "127.0.0.1:9", "--fast", "--seconds", "0.1"]):
        r = subprocess.run(
            [sys.executable, "-m", "backend.cli", *cmd, "--motion", str(bvh), "--map", str(mp)],
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
        assert r.returncode != 0 and "LinkerFuss" in r.stderr, r.stderr
    mp.write_text("{not json")
    r = subprocess.run(
        [sys.executable, "-m", "backend.cli", "evaluate", "--motion", str(bvh), "--map", str(mp)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode != 0 and "not valid JSON" in r.stderr


def test_body_segments_all_mapped_on_every_convention():
    for names, spine in CONVENTIONS.values():
        assert set(BODY_SEGMENTS) <= set(map_segments(parse_bvh(build_bvh(names, spine))))


def test_segment_frames_of_a_rig_with_baked_joint_orients_come_from_the_motion():
    """The same motion with every joint's frame turned by its own constant rotation (a Unity/Maya
    export with joint orients baked in) gives back the standard segment frames."""
    from dataclasses import replace

    from fusion.math import quaternion as quat
    from fusion.simulation.bvh import forward_kinematics
    from fusion.simulation.bvh_frames import anatomical_corrections

    names, spine = CONVENTIONS["mixamo"]
    b = parse_bvh(build_bvh(names, spine))
    m = map_segments(b)
    F = 60
    t = np.linspace(0, 2 * np.pi, F)
    motion = np.repeat(b.motion[:1], F, axis=0)
    col = np.cumsum([0] + [len(c) for c in b.channels])
    for name, ax, amp in (("LeftLeg", "X", 60), ("RightLeg", "X", 40), ("LeftForeArm", "X", -70),
                          ("RightForeArm", "X", -50), ("LeftUpLeg", "X", -30), ("LeftFoot", "X", 15),
                          ("mixamorig:Spine1", "Y", 20), ("RightArm", "Z", 20)):  # fmt: skip
        j = b.index(f"mixamorig:{name}" if ":" not in name else name)
        k = col[j] + b.channels[j].index(f"{ax}rotation")
        motion[:, k] = amp * (0.5 - 0.5 * np.cos(t))
    b = replace(b, motion=motion)
    qw, pw = forward_kinematics(b)
    rng = np.random.default_rng(3)
    baked = quat.random_quat(rng, (len(b.names),))
    corr = anatomical_corrections(quat.mul(qw, baked), pw, b.parents, m)
    for s in BODY_SEGMENTS:
        q = quat.mul(quat.mul(qw[:, m[s]], baked[m[s]]), corr[s])
        err = np.rad2deg(quat.angle(quat.mul(quat.conj(qw[:, m[s]]), q)))
        # the feet are set at right angles to the shank at the clip's mean ankle angle (7.5 deg here)
        assert err.max() < (8.0 if s.startswith("foot") else 0.5), (s, err.max())


def test_the_shipped_cmu_file_and_what_evaluate_says_about_it():
    from backend.commands.evaluate import bvh_summary, load_motion

    info = bvh_summary(load_motion(ROOT / "backend" / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh"))
    assert info["convention"] == "cmu" and info["rate_hz"] == pytest.approx(120.0, abs=0.01)
    assert info["unit_m"] == pytest.approx(0.0254 / 0.45)
    assert info["segments"]["upper_arm_l"] == "LeftShoulder" and info["segments"]["chest"] == "Chest2"
    assert (
        "chest (Chest2): composes lowerback, Chest into the pelvis-chest joint angle" in info["compositions"]
    )
    assert "foot_l (LeftAnkle): LeftToe not modelled, the segment is rigid" in info["compositions"]
    # joints the body model has but no node measures: coupled, and said so
    assert (
        info["coupled"][0]
        == "neck: coupled, halfway from the chest to the head (the file's lowerneck, Neck composed into it)"
    )
    assert any(c.startswith("clavicle_l: coupled") and "LeftCollar" in c for c in info["coupled"])
    assert "toes_l: at rest on the foot (the file's LeftToe not measured)" in info["coupled"]
