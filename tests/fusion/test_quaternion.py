import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from fusion.math import quaternion as quat

shapes = st.sampled_from([(), (1,), (5,), (3, 4), (2, 1, 3)])
seeds = st.integers(0, 2**32 - 1)


def rand(seed, shape):
    return quat.random_quat(np.random.default_rng(seed), shape)


@settings(max_examples=60, deadline=None)
@given(seeds, shapes)
def test_mul_matches_scipy(seed, shape):
    p, q = rand(seed, shape), rand(seed + 1, shape)
    ref = (
        Rotation.from_quat(quat.as_xyzw(p).reshape(-1, 4))
        * Rotation.from_quat(quat.as_xyzw(q).reshape(-1, 4))
    ).as_quat()
    got = quat.as_xyzw(quat.mul(p, q)).reshape(-1, 4)
    np.testing.assert_allclose(np.abs(np.sum(ref * got, -1)), 1.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seeds, shapes)
def test_rotate_matches_matrix_and_scipy(seed, shape):
    q = rand(seed, shape)
    v = np.random.default_rng(seed).standard_normal(tuple(shape) + (3,))
    a = quat.rotate(q, v)
    b = np.einsum("...ij,...j->...i", quat.to_matrix(q), v)
    c = Rotation.from_quat(quat.as_xyzw(q).reshape(-1, 4)).apply(v.reshape(-1, 3)).reshape(a.shape)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(a, c, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seeds, shapes)
def test_matrix_round_trip(seed, shape):
    q = rand(seed, shape)
    np.testing.assert_allclose(quat.from_matrix(quat.to_matrix(q)), quat.positive_w(q), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(arrays(float, st.sampled_from([(3,), (7, 3), (2, 3, 3)]), elements=st.floats(-3.1, 3.1)))
def test_rotvec_round_trip(r):
    # angles beyond pi wrap to the other side: keep the rotation angle below pi
    n = np.linalg.norm(r, axis=-1, keepdims=True)
    r = r * np.minimum(1.0, 3.1 / np.maximum(n, 1e-300))
    np.testing.assert_allclose(quat.to_rotvec(quat.from_rotvec(r)), r, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(quat.from_rotvec(r), axis=-1), 1.0, atol=1e-12)


def test_rotvec_closed_form():
    q = quat.from_rotvec([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-15)
    np.testing.assert_allclose(quat.rotate(q, [1.0, 0, 0]), [0, 1.0, 0], atol=1e-15)
    np.testing.assert_allclose(quat.to_rotvec(quat.IDENTITY), [0, 0, 0])


@settings(max_examples=60, deadline=None)
@given(seeds, shapes)
def test_conj_is_inverse(seed, shape):
    q = rand(seed, shape)
    ident = np.broadcast_to(quat.IDENTITY, q.shape)
    np.testing.assert_allclose(quat.positive_w(quat.mul(q, quat.conj(q))), ident, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seeds, st.sampled_from([(), (4,), (2, 3)]))
def test_euler_zyx_round_trip_and_order(seed, shape):
    rng = np.random.default_rng(seed)
    rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], tuple(shape) + (3,))
    q = quat.quat_from_euler_zyx(rpy)
    np.testing.assert_allclose(quat.euler_zyx_from_quat(q), rpy, atol=1e-9)
    # q = Rz(yaw) Ry(pitch) Rx(roll)
    ref = Rotation.from_euler("ZYX", rpy[..., ::-1].reshape(-1, 3)).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(ref * quat.as_xyzw(q).reshape(-1, 4), -1)), 1, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seeds, shapes)
def test_from_two_vectors(seed, shape):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal(tuple(shape) + (3,))
    b = rng.standard_normal(tuple(shape) + (3,))
    q = quat.from_two_vectors(a, b)
    got = quat.rotate(q, a)
    np.testing.assert_allclose(
        got / np.linalg.norm(got, axis=-1, keepdims=True),
        b / np.linalg.norm(b, axis=-1, keepdims=True),
        atol=1e-9,
    )


def test_from_two_vectors_antiparallel():
    q = quat.from_two_vectors([0, 0, 1.0], [0, 0, -1.0])
    np.testing.assert_allclose(quat.rotate(q, [0, 0, 1.0]), [0, 0, -1.0], atol=1e-12)


def test_heading_and_slerp():
    q = quat.from_heading(0.3)
    assert quat.heading(q) == pytest.approx(0.3)
    mid = quat.slerp(quat.IDENTITY, quat.from_heading(1.0), 0.25)
    assert quat.heading(mid) == pytest.approx(0.25)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="last axis of 4"):
        quat.mul(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="zero quaternion"):
        quat.normalize(np.zeros(4))
    with pytest.raises(ValueError, match="last axis of 3"):
        quat.rotate(quat.IDENTITY, np.zeros(4))


def test_to_matrix_gives_the_formulas_bits_for_one_pose_and_for_long_batches():
    """Small batches (a pose's segments) go through one map of the products q_i q_j, large ones
    element by element: both give exactly the bits of paper eq. 9 written out."""
    rng = np.random.default_rng(3)
    for shape in [(4,), (45, 4), (3, 45, 4), (512, 4), (513, 4), (10, 100, 4)]:
        q = rng.normal(size=shape) * rng.choice([1e-3, 1.0, 1e3])
        w, x, y, z = np.moveaxis(q, -1, 0)
        rows = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
        expected = np.stack([np.stack(r, -1) for r in rows], axis=-2)
        assert np.array_equal(quat.to_matrix(q), expected), shape
    with pytest.raises(ValueError, match="last axis of 4"):
        quat.to_matrix(np.zeros((2, 3)))
