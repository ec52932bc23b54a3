"""BVH options (names, rest pose, units, fps, extra joints) and markers in the frames CSV, on a
session recorded by a real ``imucap serve`` (the virtual suit over real UDP), read back with the
harness's independent reader and with PyPI ``bvh``."""

from __future__ import annotations

import io
import time
import zipfile

import numpy as np
import pytest

from backend.cli import main
from backend.sessions.reprocess import process_session
from backend.sessions.store import SessionStore
from tests.backend.server_harness import _rot, bvh_joint_positions, parse_bvh, running_server

RECORD_S = 3.0
MARKER_T = 1.5
#: BVH axes X, Y, Z in FLU coordinates
M = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("bvhopt") / "sessions"
    with running_server(sessions) as srv:
        _, meta = srv.post("/api/sessions", {"kind": "recording", "name": "take"})
        time.sleep(RECORD_S)
        srv.post(f"/api/sessions/{meta['id']}/stop")
        srv.post(f"/api/sessions/{meta['id']}/markers", {"label": "jump", "t_s": MARKER_T})
        sid = meta["id"]
        q = "names=mixamo&rest=tpose&units=cm&fps=30&extra=neck,clavicle,toe"
        http = {
            "bvh": srv.get(f"/api/sessions/{sid}/download/bvh?{q}", raw=True)[0].decode(),
            "csv": srv.get(f"/api/sessions/{sid}/download/csv", raw=True)[0].decode(),
            "zip": srv.get(f"/api/sessions/{sid}/download/zip?{q}", raw=True)[0],
        }
        try:
            srv.get(f"/api/sessions/{sid}/download/bvh?extra=tail", raw=True)
            http["bad"] = 200
        except Exception as exc:  # urllib's HTTPError
            http["bad"] = getattr(exc, "code", None)
    store = SessionStore(sessions)
    store.open()
    m = {**store.get(sid), "size_bytes": store.size(sid)}
    p = process_session(store, sid, m, None)[0]
    store.close()
    return sessions, sid, m, p, http


def _bvh(recorded, **opts) -> str:
    from backend.export.bvh import BvhOptions, bvh_text

    _, _, meta, p, _ = recorded
    return bvh_text(p, BvhOptions(**opts), duration_s=meta["duration_s"])


def world_rotations(b: dict) -> np.ndarray:
    """(F, J, 3, 3) world rotation of every joint, BVH axes (the harness's forward kinematics)."""
    F, col, out = b["frames"], 0, []
    for j in b["joints"]:
        R = np.tile(np.eye(3), (F, 1, 1))
        for ch in j["channels"]:
            if ch.endswith("rotation"):
                R = R @ _rot(ch[0], b["motion"][:, col])
            col += 1
        out.append(R if j["parent"] < 0 else out[j["parent"]] @ R)
    return np.stack(out, axis=1)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


HUMANOID = ["Hips", "Spine", "Chest", "Head", "LeftArm", "LeftForeArm", "LeftHand", "RightArm"]
HUMANOID += [
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
]
UNREAL = ["pelvis", "spine_01", "spine_02", "head", "upperarm_l", "lowerarm_l", "hand_l", "upperarm_r"]
UNREAL += ["lowerarm_r", "hand_r", "thigh_l", "calf_l", "foot_l", "thigh_r", "calf_r", "foot_r"]
IMUCAP = ["pelvis", "chest", "head", "upper_arm_l", "forearm_l", "hand_l", "upper_arm_r", "forearm_r"]
IMUCAP += ["hand_r", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r"]
NAMES = {
    "imucap": IMUCAP,
    "humanoid": HUMANOID,
    "mixamo": ["mixamorig:" + n for n in HUMANOID[:2]]
    + ["mixamorig:Spine1", "mixamorig:Spine2"]
    + ["mixamorig:" + n for n in HUMANOID[3:]],
    "unreal": UNREAL,
}
#: the bone of each scheme that carries each segment's whole measured orientation
BONE = {"chest": {"imucap": "chest", "humanoid": "Chest", "mixamo": "mixamorig:Spine2", "unreal": "spine_02"}}


def _segment_bone(scheme: str, seg: str) -> str:
    if seg in BONE:
        return BONE[seg][scheme]
    k = IMUCAP.index(seg)
    return NAMES[scheme][k + (0 if k == 0 or scheme == "imucap" else 1 if scheme != "mixamo" else 2)]


@pytest.mark.parametrize("rest", ["npose", "tpose"])
@pytest.mark.parametrize("scheme", ["imucap", "humanoid", "mixamo", "unreal"])
def test_names_rest_and_world_orientations(recorded, scheme, rest):
    bvh_mod = pytest.importorskip("bvh")
    _, _, meta, p, _ = recorded
    text = _bvh(recorded, names=scheme, rest=rest)
    b = parse_bvh(text)
    names = [j["name"] for j in b["joints"]]
    assert names == NAMES[scheme]
    assert bvh_mod.Bvh(text).get_joints_names() == names
    assert abs(b["frames"] - meta["duration_s"] * p.rate_hz) <= 1
    # every segment's bone has the session's world orientation (T-pose: times its rest offset)
    R_bvh = world_rotations(b)
    i0 = len(p.t) - b["frames"]
    h = np.sqrt(0.5)
    for seg in p.segments:
        q = p.q_world_segment[i0:, p.segments.index(seg)]
        if rest == "tpose" and seg.split("_")[0] in ("upper", "forearm", "hand"):
            q_sb = np.array([h, -h, 0, 0]) if seg.endswith("_l") else np.array([h, h, 0, 0])
            R_flu = _quat_matrix(q) @ _quat_matrix(q_sb)
        else:
            R_flu = _quat_matrix(q)
        want = M @ R_flu @ M.T
        got = R_bvh[:, names.index(_segment_bone(scheme, seg))]
        assert np.max(np.abs(got - want)) < 1e-3, (scheme, rest, seg)
    if rest == "tpose":  # arms held out sideways in the rest: the forearm's offset is along X (left)
        fa = b["joints"][names.index(_segment_bone(scheme, "forearm_l"))]["offset"]
        assert fa[0] > 0.2 and abs(fa[1]) < 1e-6
    if scheme == "imucap":  # and every joint where the session puts it, in both rest poses
        pos = bvh_joint_positions(b)[..., [2, 0, 1]]
        assert np.max(np.abs(pos - p.p_world_joint[i0:])) < 2e-3


@pytest.mark.parametrize("fps", [24, 25, 30, 50, 60, 100, 120])
def test_frame_count_is_duration_times_fps(recorded, fps):
    _, _, meta, _, _ = recorded
    b = parse_bvh(_bvh(recorded, fps=fps))
    assert abs(b["frames"] - meta["duration_s"] * fps) <= 1, (b["frames"], meta["duration_s"])
    assert abs(b["frame_time"] - 1 / fps) < 1e-6


def test_units_cm_scale_offsets_and_root_by_100(recorded):
    m, cm = parse_bvh(_bvh(recorded)), parse_bvh(_bvh(recorded, units="cm"))
    for a, c in zip(m["joints"], cm["joints"], strict=True):
        assert np.allclose(c["offset"], 100 * a["offset"], atol=1e-4)
    assert np.allclose(cm["motion"][:, :3], 100 * m["motion"][:, :3], atol=2e-3)
    assert np.allclose(cm["motion"][:, 3:], m["motion"][:, 3:])


def test_extra_joints_are_added_and_keep_the_recorded_world_orientations(recorded):
    plain = parse_bvh(_bvh(recorded, names="unreal"))
    b = parse_bvh(_bvh(recorded, names="unreal", extra=("neck", "clavicle", "toe")))
    names = [j["name"] for j in b["joints"]]
    for n in ("neck_01", "clavicle_l", "clavicle_r", "ball_l", "ball_r"):
        assert n in names
    assert b["joints"][names.index("upperarm_l")]["parent"] == names.index("clavicle_l")
    assert b["joints"][names.index("head")]["parent"] == names.index("neck_01")
    R, R_plain = world_rotations(b), world_rotations(plain)
    for k, j in enumerate(plain["joints"]):  # every bone of the plain BVH: the same world rotation
        np.testing.assert_allclose(R[:, names.index(j["name"])], R_plain[:, k], atol=1e-5, err_msg=j["name"])
    # toes: at rest relative to the foot (no node measures them)
    assert np.allclose(R[:, names.index("ball_r")], R[:, names.index("foot_r")], atol=1e-4)


def _arm_raising_take(frames: int = 61, rate_hz: float = 30.0):
    """A processed take whose left arm rises sideways from hanging (0 deg) to overhead (180 deg)
    while the chest leans and twists and the head nods; the right arm hangs. Returns
    ``(Processed, its rig, the left arm's abduction (F,) rad)``."""
    from fusion.math import quaternion as qt
    from fusion.skeleton.rig import Rig
    from fusion.skeleton.segments import BODY_SEGMENTS
    from tests.backend.export_helpers import processed_from

    rig = Rig(BODY_SEGMENTS, 1.75)
    u = np.linspace(0.0, 1.0, frames)
    local = {s: np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1)) for s in rig.segments}
    local["pelvis"] = qt.from_axis_angle([0.0, 0.0, 1.0], 0.6 * u)
    local["chest"] = qt.from_rotvec(np.outer(0.3 * np.sin(3 * u), [0.2, 0.5, 0.8]))
    local["head"] = qt.from_axis_angle([0.0, 1.0, 0.0], 0.5 * np.sin(4 * u))
    abduction = np.pi * u
    local["upper_arm_l"] = qt.from_axis_angle([1.0, 0.0, 0.0], abduction)  # +x: the hanging arm to the left
    local["forearm_l"] = qt.from_axis_angle([0.0, 1.0, 0.0], -0.4 * u)
    q = np.empty((frames, len(rig.segments), 4))
    for i, (s, par) in enumerate(zip(rig.segments, rig.parents)):
        q[:, i] = local[s] if par < 0 else qt.mul(q[:, par], local[s])
    return processed_from(rig, q, rate_hz), rig, abduction


@pytest.mark.parametrize("scheme", ["imucap", "mixamo"])
@pytest.mark.parametrize("rest", ["npose", "tpose"])
def test_extra_joints_leave_every_measured_world_orientation_as_it_was(scheme, rest):
    from backend.export.bvh import BvhOptions, bvh_text

    p, _, _ = _arm_raising_take()
    plain = parse_bvh(bvh_text(p, BvhOptions(names=scheme, rest=rest)))
    b = parse_bvh(bvh_text(p, BvhOptions(names=scheme, rest=rest, extra=("neck", "clavicle", "toe"))))
    names = [j["name"] for j in b["joints"]]
    assert len(names) == len(plain["joints"]) + 5
    R, R_plain = world_rotations(b), world_rotations(plain)
    worst = 0.0
    for k, j in enumerate(plain["joints"]):
        err = np.abs(R[:, names.index(j["name"])] - R_plain[:, k]).max()
        worst = max(worst, err)
        assert err < 1e-6, (j["name"], err)
    print(
        f"{scheme} {rest}: measured bones' world rotations with and without extra joints within {worst:.1e}"
    )


def test_the_clavicles_and_the_neck_follow_the_3d_view_s_coupling():
    """With ``extra=neck,clavicle``: the left clavicle rises relative to the chest as the arm
    rises above the horizontal, the right one (arm hanging) stays; the neck, clavicles and the
    joints they move are where the 3D view's coupled skeleton puts them."""
    from backend.export.bvh import BvhOptions, bvh_text
    from fusion.math import quaternion as qt
    from fusion.skeleton.coupled_joints import CoupledJointParams, coupled_pose, coupled_skeleton

    p, rig, abduction = _arm_raising_take()
    b = parse_bvh(bvh_text(p, BvhOptions(extra=("neck", "clavicle"))))
    names = [j["name"] for j in b["joints"]]
    R = world_rotations(b)
    R_chest_clav = np.einsum("fji,fjk->fik", R[:, names.index("chest")], R[:, names.index("clavicle_l")])
    # the clavicle's rise about the chest's forward axis (BVH Z), rad
    rise = np.arctan2(R_chest_clav[:, 1, 0], R_chest_clav[:, 0, 0])
    elevation = np.maximum(abduction - np.pi / 2, 0.0)  # the arm above the chest's horizontal
    params = CoupledJointParams()
    want = np.minimum(params.clavicle_elevation_fraction * elevation, params.clavicle_max_elevation_rad)
    np.testing.assert_allclose(np.abs(rise), want, atol=1e-6)
    assert np.abs(rise).max() > np.radians(20)  # overhead: the shoulder girdle is up
    R_chest_clav_r = np.einsum("fji,fjk->fik", R[:, names.index("chest")], R[:, names.index("clavicle_r")])
    np.testing.assert_allclose(R_chest_clav_r, np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-6)
    # the 3D view's coupled skeleton of the same body and pose
    sk = coupled_skeleton(rig.skeleton)
    q_view, pose = coupled_pose(sk, p.segments, p.q_world_segment, p.p_world_root)
    for seg in ("neck", "clavicle_l", "clavicle_r", "head", "upper_arm_l"):
        want_R = M @ _quat_matrix(q_view[:, sk.index(seg)]) @ M.T
        np.testing.assert_allclose(R[:, names.index(seg)], want_R, atol=1e-6, err_msg=seg)
    pos = bvh_joint_positions(b)[..., [2, 0, 1]]  # BVH axes -> FLU
    for seg in ("neck", "head", "clavicle_l", "upper_arm_l", "forearm_l", "hand_l"):
        np.testing.assert_allclose(
            pos[:, names.index(seg)], pose.joints[:, sk.index(seg)], atol=1e-5, err_msg=seg
        )
    # overhead, the shoulder joint is above where the plain body (no clavicle) has it
    raised = pos[-1, names.index("upper_arm_l")] - p.p_world_joint[-1, p.segments.index("upper_arm_l")]
    assert raised @ qt.rotate(p.q_world_segment[-1, p.segments.index("chest")], [0.0, 0.0, 1.0]) > 0.01


def test_http_download_and_zip(recorded):
    _, _, meta, p, http = recorded
    b = parse_bvh(http["bvh"])
    names = [j["name"] for j in b["joints"]]
    assert names[0] == "mixamorig:Hips" and "mixamorig:LeftToeBase" in names and "mixamorig:Neck" in names
    assert abs(b["frames"] - meta["duration_s"] * 30) <= 1
    assert http["bad"] == 422
    with zipfile.ZipFile(io.BytesIO(http["zip"])) as z:
        readme = next(z.read(n).decode() for n in z.namelist() if n.endswith("README.txt"))
        bvh_in_zip = next(z.read(n).decode() for n in z.namelist() if n.endswith(".bvh"))
    assert bvh_in_zip == http["bvh"]
    assert "joint names mixamo, rest pose tpose" in readme and "in cm" in readme
    assert f"{MARKER_T:.3f} s: jump" in readme
    n_bvh = parse_bvh(bvh_in_zip)["frames"]
    assert f"bvh {n_bvh} frames at 30 fps" in readme and f"c3d, sto, mot {len(p.t)} frames" in readme


def test_the_glb_and_c3d_hold_the_markers_on_the_csv_s_frame(recorded, tmp_path):
    """The zip's c3d event and glb marker are at the time, on those files' frames (every processed
    frame, from before the recording's start), of the csv's frame that holds the marker."""
    import ezc3d
    import pygltflib as gl

    _, _, _, p, http = recorded
    rows = [r.split(",") for r in http["csv"].splitlines()[1:]]
    hit = next(r for r in rows if r[-1] == "jump")
    t_frame = float(hit[1]) - p.t0  # its t_gateway on the processed frames' time
    with zipfile.ZipFile(io.BytesIO(http["zip"])) as z:
        c3d = next(z.read(n) for n in z.namelist() if n.endswith(".c3d"))
        glb = next(z.read(n) for n in z.namelist() if n.endswith(".glb"))
    (tmp_path / "take.c3d").write_bytes(c3d)
    c = ezc3d.c3d(str(tmp_path / "take.c3d"))
    ev = c["parameters"]["EVENT"]
    assert list(ev["LABELS"]["value"]) == ["jump"]
    minutes, seconds = np.asarray(ev["TIMES"]["value"], dtype=float).reshape(2, -1)[:, 0]
    assert abs(60 * minutes + seconds - t_frame) <= 0.5 / p.rate_hz + 1e-6, (60 * minutes + seconds, t_frame)
    g = gl.GLTF2.load_from_bytes(glb)
    (m,) = g.animations[0].extras["markers"]
    assert m["label"] == "jump" and abs(m["t_s"] - t_frame) <= 0.5 / p.rate_hz + 1e-6, (m, t_frame)


def test_marker_column_in_the_frames_csv(recorded):
    _, _, _, p, http = recorded
    lines = http["csv"].splitlines()
    head = lines[0].split(",")
    assert head[-1] == "marker"
    rows = [r.split(",") for r in lines[1:]]
    hits = [r for r in rows if r[-1]]
    assert [r[-1] for r in hits] == ["jump"]
    assert abs(float(hits[0][0]) - MARKER_T) <= 0.5 / p.rate_hz + 1e-6


def test_imucap_export_with_options(recorded, tmp_path):
    sessions, sid, meta, _, http = recorded
    out = tmp_path / "x.bvh"
    args = ["export", sid, "--sessions", str(sessions), "--format", "bvh", "-o", str(out)]
    opts = [
        "--names",
        "mixamo",
        "--rest",
        "tpose",
        "--units",
        "cm",
        "--fps",
        "30",
        "--extra",
        "neck,clavicle,toe",
    ]
    assert main(args + opts) == 0
    assert out.read_text() == http["bvh"]
    assert main(args + ["--extra", "tail"]) == 2
