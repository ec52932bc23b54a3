"""The BVH and glb of a recorded virtual session (``imucap simulate --session``, ``imucap export``)
imported into real Blender (``bpy`` from PyPI, in the dev extra) by ``blender_import.py`` in a
process of its own: bone names, rest pose, frame count, and every checked bone's world orientation
at some frames equal to the session's.

Axes: both importers make Blender's world z up with the figure facing -y; from imucap's ENU/FLU
(x forward, y left, z up) that is forward -> -y, left -> +x, up -> +z (:data:`IMUCAP_TO_BLENDER`).
A bone's world orientation is compared as its rotation from Blender's rest (``posed @ rest.T``),
which does not depend on how each importer orients its bones (the glTF importer turns them to
point at their children): the BVH's rest is the T-pose, where the arms carry their quarter turn
``q_segment_bone``, the glb's is the N-pose, where every segment's rotation is the identity.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.cli import main
from backend.sessions.reprocess import process_session
from backend.sessions.store import SessionStore
from fusion.skeleton.body_model import build_body
from fusion.skeleton.coupled_joints import coupled_orientations, coupled_skeleton
from tests.backend.server_harness import ROOT, parse_bvh

SECONDS = 4.0
HELPER = Path(__file__).with_name("blender_import.py")
#: rows: Blender's x, y, z in imucap's coordinates (forward -> -y, left -> +x, up -> +z)
IMUCAP_TO_BLENDER = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: the humanoid BVH bone of each imucap segment (the bone that carries its whole orientation)
HUMANOID = {
    "pelvis": "Hips", "chest": "Chest", "head": "Head",
    **{f"{seg}_{s}": f"{side}{bone}" for s, side in (("l", "Left"), ("r", "Right"))
       for seg, bone in (("upper_arm", "Arm"), ("forearm", "ForeArm"), ("hand", "Hand"),
                         ("thigh", "UpLeg"), ("shank", "Leg"), ("foot", "Foot"))},
}  # fmt: skip
H = np.sqrt(0.5)

if importlib.util.find_spec("bpy") is None and sys.version_info[:2] != (3, 11):
    pytest.skip("bpy (Blender as a Python module) has wheels for Python 3.11 only", allow_module_level=True)


def _matrices(q_wxyz: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q_wxyz)[..., [1, 2, 3, 0]]).as_matrix()


def _blender(kind: str, path: Path, fps: int, frames: list[int]) -> dict:
    out = path.with_suffix(f".{kind}.json")
    run = subprocess.run(
        [sys.executable, str(HELPER), kind, str(path), str(fps), str(out), *map(str, frames)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    hint = (
        "bpy is in the dev extra: pip install -e '.[dev]'\n" if "No module named 'bpy'" in run.stderr else ""
    )
    assert run.returncode == 0, hint + run.stderr[-3000:]
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """(processed session, its BVH text, what Blender made of the BVH, of the glb)."""
    tmp = tmp_path_factory.mktemp("blender")
    sessions = tmp / "sessions"
    made = subprocess.run(
        [sys.executable, "-m", "backend.cli", "simulate", "--session", str(sessions)]
        + ["--seconds", str(SECONDS), "--seed", "5", "--name", "blender"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    sid = made.stdout.split()[-1]
    bvh, glb = tmp / "take.bvh", tmp / "take.glb"
    common = [sid, "--sessions", str(sessions)]
    assert (
        main(
            ["export", *common, "--format", "bvh", "--names", "humanoid", "--rest", "tpose"]
            + ["--extra", "neck,clavicle,toe", "-o", str(bvh)]
        )
        == 0
    )
    assert main(["export", *common, "--format", "glb", "-o", str(glb)]) == 0
    store = SessionStore(sessions)
    store.open()
    try:
        p = process_session(store, sid, store.get(sid), None)[0]
    finally:
        store.close()
    fps = round(p.rate_hz)
    text = bvh.read_text()
    n = parse_bvh(text)["frames"]
    frames = [1, n // 3, 2 * n // 3, n]  # Blender frames (the BVH's first frame is frame 1)
    return p, text, _blender("bvh", bvh, fps, frames), _blender("glb", glb, fps, [f - 1 for f in frames])


def _from_rest(d: dict, frame: int, bone: str) -> np.ndarray:
    """A bone's world rotation at ``frame`` relative to its rest, Blender's world axes."""
    posed = np.array(d["posed"][str(frame)][bone])[:3, :3]
    rest = np.array(d["rest"][bone])[:3, :3]
    return posed @ rest.T


def test_blender_reads_the_bvh_bones_rest_pose_and_frames(take):
    p, text, d, _ = take
    b = parse_bvh(text)
    assert d["bones"] == [j["name"] for j in b["joints"]]
    assert {d["parents"][j["name"]] for j in b["joints"] if j["parent"] < 0} == {None}
    assert all(
        d["parents"][j["name"]] == b["joints"][j["parent"]]["name"] for j in b["joints"] if j["parent"] >= 0
    )
    lo, hi = d["frame_range"]
    assert hi - lo + 1 == b["frames"] and abs(b["frames"] - SECONDS * p.rate_hz) <= 1
    # the T-pose rest: arms held out sideways (left is Blender's +x), legs straight down
    head = {k: np.array(m)[:3, 3] for k, m in d["rest"].items()}
    arm = head["LeftForeArm"] - head["LeftArm"]
    assert arm[0] > 0.2 and np.hypot(arm[1], arm[2]) < 1e-3, arm
    arm = head["RightForeArm"] - head["RightArm"]
    assert arm[0] < -0.2 and np.hypot(arm[1], arm[2]) < 1e-3, arm
    leg = head["LeftLeg"] - head["LeftUpLeg"]
    assert leg[2] < -0.3 and np.hypot(leg[0], leg[1]) < 1e-3, leg
    assert head["Head"][2] > head["Chest"][2] > head["Hips"][2]
    # and every joint where the BVH's offsets put it, in Blender's axes (the BVH's y up -> z)
    for j in b["joints"]:
        if j["parent"] >= 0:
            parent = b["joints"][j["parent"]]["name"]
            want = np.array([j["offset"][0], -j["offset"][2], j["offset"][1]])
            np.testing.assert_allclose(head[j["name"]] - head[parent], want, atol=1e-4, err_msg=j["name"])


def test_blender_bvh_world_orientations_are_the_sessions(take):
    p, text, d, _ = take
    i0 = len(p.t) - parse_bvh(text)["frames"]  # the BVH's first frame in the session
    C = IMUCAP_TO_BLENDER
    worst = 0.0
    for seg, bone in HUMANOID.items():
        q_sb = (
            {"l": [H, -H, 0, 0], "r": [H, H, 0, 0]}[seg[-1]]
            if seg.split("_")[0] in ("upper", "forearm", "hand")
            else [1, 0, 0, 0]
        )
        for f in map(int, d["posed"]):
            R = _matrices(p.q_world_segment[i0 + f - 1, p.segments.index(seg)]) @ _matrices(q_sb)
            err = np.max(np.abs(_from_rest(d, f, bone) - C @ R @ C.T))
            worst = max(worst, err)
            assert err < 2e-3, (seg, bone, f, err)
    print(f"Blender BVH import: world orientations within {worst:.1e} of the session's")
    # the extra joints: Neck and the Shoulders coupled as in the 3D view, the toes at rest on the foot
    view = coupled_skeleton(build_body(1.75))
    for f in map(int, d["posed"]):
        q_view = coupled_orientations(view, p.segments, p.q_world_segment[i0 + f - 1][None])[0]
        for seg, bone in (("neck", "Neck"), ("clavicle_l", "LeftShoulder"), ("clavicle_r", "RightShoulder")):
            R = _matrices(q_view[view.index(seg)])
            err = np.max(np.abs(_from_rest(d, f, bone) - C @ R @ C.T))
            assert err < 2e-3, (bone, f, err)
        np.testing.assert_allclose(_from_rest(d, f, "LeftToeBase"), _from_rest(d, f, "LeftFoot"), atol=2e-3)
    assert (
        np.degrees(
            Rotation.from_matrix(_from_rest(d, int(max(d["posed"], key=int)), "LeftUpLeg")).magnitude()
        )
        > 2
    )


def test_blender_reads_the_glb_bones_frames_and_world_orientations(take):
    p, _, _, d = take
    assert d["bones"] == list(p.segments)
    assert all(d["parents"][s] == (p.segments[k] if k >= 0 else None) for s, k in zip(p.segments, p.parents))
    lo, hi = d["frame_range"]
    assert hi - lo + 1 == len(p.t) and lo == 0  # a keyframe a frame, from the take's time 0
    head = {k: np.array(m)[:3, 3] for k, m in d["rest"].items()}
    arm = head["forearm_l"] - head["upper_arm_l"]  # the N-pose rest: arms down
    assert arm[2] < -0.2 and np.hypot(arm[0], arm[1]) < 1e-3, arm
    C = IMUCAP_TO_BLENDER
    worst = 0.0
    for f in map(int, d["posed"]):
        for seg in p.segments:
            R = _matrices(p.q_world_segment[f, p.segments.index(seg)])
            err = np.max(np.abs(_from_rest(d, f, seg) - C @ R @ C.T))
            worst = max(worst, err)
            assert err < 2e-3, (seg, f, err)
    print(f"Blender glTF import: world orientations within {worst:.1e} of the session's")
