"""The lean export paths (what keeps an hour's BVH under 1 GB) give what the whole-take paths give,
bit for bit: the raw reader's int16 counts against its SI arrays, a take processed without joints
(its segments made a block of frames at a time, the root from contact points made in blocks)
against one processed whole, and the BVH written a block of frames at a time against its motion
computed for the whole take at once (resampled, bones, angles), at the take's rate and at 30 fps.
The take is long enough for several blocks (4,096 frames each) and has lost datagrams, a gateway
reboot and a clock jump."""

from __future__ import annotations

import io

import numpy as np
import pytest

from backend.export.bvh import FLU_TO_BVH, BvhOptions, bvh_text, zxy_deg
from backend.export.bvh_rig import bone_orientations, frame_times, resample, rig_bones
from backend.ingest.raw_batch import read_batch
from backend.sessions.processing import CountSamples, Processed, process_nodes, read_samples
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.math import quaternion as qt
from fusion.skeleton.kinematics import forward_kinematics, sites_from_root
from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS

SECONDS = 45.0  # 4,500 frames: two blocks


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lean")
    params = SuitParams(loop=True, seed=5, loss=0.03, restart_at_s=15.0, clock_jump=(2.0, 30.0), hands=True)
    suit = VirtualSuit.from_bvh(params=params, segments=(BODY_SEGMENTS + HAND_SEGMENTS)[:17])
    meta = write_session(folder, suit, seconds=SECONDS, start_time=1.7e9)
    raw = folder / meta["id"] / "raw.imucraw"
    nodes, _ = read_samples(raw)
    return raw, nodes, process_nodes(nodes), process_nodes(nodes, joints=False)


def test_counts_give_the_si_samples_bit_for_bit(take):
    raw, nodes, _, _ = take
    si, counts = read_batch(raw), read_batch(raw, counts=True)
    assert list(si.columns) == list(counts.columns)
    for key, a in si.columns.items():
        b = counts.columns[key]
        assert b["counts"].dtype == np.int16 and b["lsb"].shape in ((1, 3), (len(a["t"]), 3))
        for k, name in enumerate(("gyr", "acc", "mag")):
            np.testing.assert_array_equal(b["counts"][:, k] * b["lsb"][:, k : k + 1], a[name], strict=True)
        for name in ("t", "counter", "status", "recv"):
            np.testing.assert_array_equal(b[name], a[name], strict=True)
    ns = nodes[0]
    assert isinstance(ns, CountSamples)
    assert ns.gyr.flags.c_contiguous and ns.gyr is not ns.gyr  # made at each access
    with pytest.raises(AttributeError):
        ns.gyr = np.zeros((len(ns.t), 3))


def test_without_joints_the_same_segments_and_root(take):
    _, _, whole, lean = take
    F = len(whole.t)
    assert F > 4096 and lean.q_world_segment is None and lean.p_world_joint is None and not lean.angles
    np.testing.assert_array_equal(lean.p_world_root, whole.p_world_root, strict=True)
    np.testing.assert_array_equal(lean.t, whole.t, strict=True)
    for a, b in ((0, F), (4090, 4100), (F - 3, F)):
        np.testing.assert_array_equal(
            lean.q_world_segment_rows(a, b), whole.q_world_segment[a:b], strict=True
        )
    assert np.isfinite(whole.q_world_segment).all()


def _bvh_motion_at_once(p, opts: BvhOptions) -> list[str]:
    """The BVH's motion lines, every step over the whole take at once (as it was written)."""
    bones = rig_bones(p.segments, p.parents, p.p_parent_joint, p.p_segment_end, opts)
    t = frame_times(len(p.t), p.rate_hz, None, opts.fps)
    q_bone = bone_orientations(bones, p.parents, resample(p.q_world_segment, p.rate_hz, t, rotation=True))
    parent = np.array([b.parent for b in bones])
    child = np.flatnonzero(parent >= 0)
    q_bone[:, child] = qt.mul(qt.conj(q_bone[:, parent[child]]), q_bone[:, child])
    root = resample(p.p_world_root, p.rate_hz, t, rotation=False)
    data = np.concatenate([root @ FLU_TO_BVH.T, zxy_deg(q_bone.reshape(-1, 4)).reshape(len(t), -1)], axis=1)
    out = io.BytesIO()
    np.savetxt(out, data, "%.5f", " ")
    return out.getvalue().decode().splitlines()


@pytest.mark.parametrize("fps", [None, 30])
def test_the_bvh_in_blocks_is_the_whole_takes(take, fps):
    _, _, whole, lean = take
    opts = BvhOptions(fps=fps)
    text = bvh_text(lean, opts)
    assert text == bvh_text(whole, opts)
    lines = text.splitlines()
    motion = lines[lines.index("MOTION") + 3 :]
    assert motion == _bvh_motion_at_once(whole, opts)


def test_sites_from_root_in_blocks(take):
    _, _, whole, _ = take
    from fusion.skeleton.rig import Rig

    rig = Rig([s for s in whole.segments if s in (BODY_SEGMENTS + HAND_SEGMENTS)[:17]])
    q = whole.q_world_segment[:1000]
    names = [s.name for s in rig.skeleton.sites][::2]
    which = [k for k, s in enumerate(rig.skeleton.sites)][::2]
    np.testing.assert_array_equal(
        sites_from_root(rig.skeleton, q, names, block=77),
        forward_kinematics(rig.skeleton, q).sites[:, which],
        strict=True,
    )


def test_resampling_on_the_frames_skips_the_slerp_with_its_bits():
    from backend.export.bvh_rig import resample_rows

    rng = np.random.default_rng(7)
    x = qt.random_quat(rng, (40, 6)) * rng.choice([1.0, -1.0], (40, 6, 1))
    x[3, 1] = qt.IDENTITY  # zero components: the slerp decides their signs
    x[4, 2] = [0.0, -0.0, 1.0, 0.0]
    x[5, 0] = [-0.6, 0.0, -0.8, -0.0]
    x[6, 3] = [np.nan, 0.5, 0.5, 0.5]  # not finite, and next to it
    x[8, 4] *= 3.0  # off unit norm
    x[9, 5] *= 1e-3
    x[11, 0] = [1e100, 1e100, 1e100, 1e100]
    for t in (
        np.arange(40) / 100.0,
        np.arange(0.0, 0.39, 0.013),
        np.array([0.0, 0.39, 0.035, 0.03999999999]),
    ):
        with np.errstate(all="ignore"):
            want = resample(x, 100.0, t, rotation=True)
            got = resample_rows(lambda a, b: x[a:b], len(x), 100.0, t)  # the compiled loop
            ref = resample_rows(lambda a, b: x[a:b], len(x), 100.0, t, reference=True)
        assert got.shape == want.shape
        for other in (want, ref):
            assert np.array_equal(got, other, equal_nan=True)
            assert np.array_equal(np.signbit(got), np.signbit(other))


def test_the_frames_csv_in_blocks_is_the_whole_takes(take):
    from backend.export.csv_export import frames_csv

    _, _, whole, lean = take
    markers = [{"t_s": 1.0, "label": "start"}, {"t_s": 44.0, "label": "b, c"}, {"t_s": 44.0, "label": ""}]
    text = frames_csv(lean, markers, duration_s=SECONDS)
    assert text == frames_csv(whole, markers, duration_s=SECONDS)
    lines = text.splitlines()
    t = frame_times(len(whole.t), whole.rate_hz, SECONDS, None)
    k = np.clip(np.rint(t * whole.rate_hz).astype(int), 0, len(whole.t) - 1)
    cols = [(whole.t[k] - whole.t[k[0]])[:, None], (whole.t[k] + whole.t0)[:, None], whole.p_world_root[k]]
    cols += [whole.q_world_segment[k, i] for i in range(len(whole.segments))]
    cols += [whole.p_world_joint[k, i] for i in range(len(whole.segments))]
    cols += [a[k] for a in whole.angles.values()]
    out = io.BytesIO()
    np.savetxt(out, np.concatenate(cols, axis=1), "%.6f", ",")
    want = out.getvalue().decode().splitlines()
    assert len(lines) == len(want) + 1 and len(want) > 4096
    assert [r.rsplit(",", 1)[0] for r in lines[1:]] == want
    marked = {r.split(",", 1)[0]: r.rsplit(",", 1)[1] for r in lines[1:] if not r.endswith(",")}
    assert marked == {"1.000000": "start", "44.000000": "b c | marker"}


def test_the_c3d_in_blocks_is_ezc3ds_whole_take(take):
    from backend.export.c3d import c3d_bytes

    _, _, whole, lean = take
    markers = [{"t_s": 1.0, "label": "start"}]
    want = c3d_bytes(whole, markers, reference=True)
    assert c3d_bytes(whole, markers) == want
    assert c3d_bytes(lean, markers) == want


def _long_frames(frames: int, joints: int) -> Processed:
    """A two-segment figure of ``frames`` frames with ``joints`` sets of angles (made up)."""
    rng = np.random.default_rng(3)
    q = qt.normalize(rng.normal(size=(frames, 2, 4)))
    q[::7, 1] = [1.0, -0.0, 0.0, -0.0]
    angles = {f"j{k}": rng.normal(size=(frames, 3)) * (k % 3) for k in range(joints)}  # zeros, -0.0
    for a in angles.values():
        a[::5] *= -0.0
    return Processed(
        actor=1,
        actors=(1,),
        rate_hz=100.0,
        t0=0.0,
        t=np.arange(frames) / 100.0,
        segments=("pelvis", "thigh_l"),
        parents=(-1, 0),
        p_parent_joint=np.array([[0.0, 0.0, 0.0], [0.0, 0.1, -0.05]]),
        p_segment_end=np.array([[0.0, 0.0, 0.1], [0.0, 0.0, -0.4]]),
        q_world_segment=q,
        p_world_root=rng.normal(size=(frames, 3)),
        p_world_joint=rng.normal(size=(frames, 2, 3)),
        angles=angles,
        angle_names={j: ("a", "b", "c") for j in angles},
        nodes=[],
    )


@pytest.mark.parametrize(
    ("frames", "joints"),
    [(70_000, 1), (30_000, 100)],  # over 65,535 frames; over 65,535 blocks of data
)
def test_the_c3d_of_a_long_take_counts_its_frames_as_ezc3d(frames, joints):
    from backend.export.c3d import c3d_bytes

    p = _long_frames(frames, joints)
    assert c3d_bytes(p) == c3d_bytes(p, reference=True)
