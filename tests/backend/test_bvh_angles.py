"""The BVH's Euler angles (``zxy_deg``) are bit for bit the reference's (``qt.to_matrix``, the
axis permutation as a matmul, scipy's checks): signed zeros, near-gimbal-lock and not quite
unit quaternions included."""

import numpy as np

from backend.export.bvh import zxy_deg
from fusion.math import quaternion as qt


def _quaternions():
    rng = np.random.default_rng(7)
    q = [qt.random_quat(rng, 20000)]
    # exact zeros of either sign (segments that follow their parent, rest poses)
    exact = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0]], dtype=float)
    signs = np.array(np.meshgrid(*[[1.0, -1.0]] * 4)).reshape(4, -1).T
    q.append((exact[:, None, :] * signs[None]).reshape(-1, 4))
    half = np.sqrt(0.5)  # 90 deg about each axis: the middle angle at +-90 deg (gimbal lock)
    q.append(np.array([[half, half, 0, 0], [half, 0, half, 0], [half, 0, 0, half], [half, -half, 0, 0]]))
    # near the lock and a relative rotation as the BVH makes them (norm 1 to a few ulps)
    a = qt.from_axis_angle([1.0, 0.0, 0.0], np.pi / 2 + rng.normal(0, 1e-7, 200))
    b = qt.random_quat(rng, 200)
    q += [a, qt.mul(qt.conj(b), qt.mul(b, a))]
    return np.concatenate(q)


def test_the_bvh_angles_are_the_reference_bit_for_bit():
    q = _quaternions()
    np.testing.assert_array_equal(np.signbit(zxy_deg(q)), np.signbit(zxy_deg(q, reference=True)))
    np.testing.assert_array_equal(zxy_deg(q), zxy_deg(q, reference=True))


def test_quaternions_off_unit_norm_take_scipy_s_checks():
    """Not unit (scipy orthogonalises those matrices): still the reference's angles."""
    rng = np.random.default_rng(8)
    q = qt.random_quat(rng, 500) * rng.uniform(0.9, 1.1, (500, 1))
    np.testing.assert_array_equal(zxy_deg(q), zxy_deg(q, reference=True))


def test_the_bones_angles_are_the_reference_bit_for_bit():
    """``bone_angles`` (the relative rotations and the angles in one compiled loop, the frames
    in two halves at once) gives the bits of ``qt.mul`` then ``zxy_deg``; bones off unit norm
    take the reference."""
    from backend.export.bvh import bone_angles

    rng = np.random.default_rng(9)
    parent = np.array([-1, 0, 1, 1, 0, 4, -1])
    q = qt.random_quat(rng, (3000, len(parent)))
    quads = _quaternions()[-3000:]  # the exact, locked and near-lock ones last
    q[: len(quads), 2] = quads  # the edge cases relative to a rest parent
    q[: len(quads), 1] = [1.0, 0.0, 0.0, 0.0]
    q[100:200, 3] = q[100:200, 1]  # a bone that follows its parent: exact zeros
    np.testing.assert_array_equal(
        bone_angles(q, parent).view(np.int64), bone_angles(q, parent, reference=True).view(np.int64)
    )
    q[5, 4] *= 1.01
    np.testing.assert_array_equal(bone_angles(q, parent), bone_angles(q, parent, reference=True))


def test_bones_made_from_their_segments_in_the_loop_are_the_reference_bit_for_bit():
    """With ``segment`` and ``q_segment_bone`` (every bone its segment's whole rotation, a T-pose's
    quarter turns among them) the loop's bones are ``bone_orientations``' bits."""
    from backend.export.bvh import bone_angles

    rng = np.random.default_rng(10)
    q_seg = qt.random_quat(rng, (2000, 5))
    q_seg[:300, 1] = q_seg[:300, 0]  # a segment as its parent: exact zeros in the relative rotation
    segment = np.array([0, 1, 2, 2, 3, 4])
    parent = np.array([-1, 0, 1, 2, 0, 4])
    h = np.sqrt(0.5)
    q_sb = np.array([[1, 0, 0, 0], [1, 0, 0, 0], [h, -h, 0, 0], [h, h, 0, 0], [1, 0, 0, 0], [h, 0, 0, h]])
    want = bone_angles(qt.normalize(qt.mul(q_seg[:, segment], q_sb)), parent, reference=True)
    got = bone_angles(q_seg, parent, segment=segment, q_segment_bone=q_sb)
    np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
    ref = bone_angles(q_seg, parent, segment=segment, q_segment_bone=q_sb, reference=True)
    np.testing.assert_array_equal(got.view(np.int64), ref.view(np.int64))
