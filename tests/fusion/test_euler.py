"""The compiled Euler angles (:mod:`fusion.math.euler`) are SciPy's bit for bit: every sequence,
from quaternions (any norm) and from rotation matrices, in radians and degrees; random
rotations, exact zeros of either sign, gimbal lock and near it; what SciPy refuses it refuses."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.math import quaternion as qt
from fusion.math.euler import euler_from_matrix, euler_from_quat

SEQUENCES = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ"]
SEQUENCES += [s.lower() for s in SEQUENCES]


def _quaternions() -> np.ndarray:
    rng = np.random.default_rng(11)
    q = [qt.random_quat(rng, 4000), rng.normal(size=(2000, 4)) * 10.0 ** rng.integers(-3, 3, (2000, 1))]
    exact = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
    signs = np.array(np.meshgrid(*[[1.0, -1.0]] * 4)).reshape(4, -1).T
    q.append((exact[:, None, :] * signs[None]).reshape(-1, 4))
    half = np.sqrt(0.5)  # quarter turns: the middle angle of one sequence or another at its lock
    quarter = np.array([[half, half, 0, 0], [half, 0, half, 0], [half, 0, 0, half], [half, -half, 0, 0]])
    q.append(np.concatenate([quarter, quarter[:, [1, 0, 2, 3]], quarter[:, [2, 3, 0, 1]]]))
    for axis in np.eye(3):  # near each lock
        q.append(qt.from_axis_angle(axis, np.pi / 2 + rng.normal(0, 1e-7, 100)))
        q.append(qt.from_axis_angle(axis, np.pi + rng.normal(0, 1e-7, 100)))
        q.append(qt.from_axis_angle(axis, rng.normal(0, 1e-7, 100)))
    return np.concatenate(q)


def _scipy(q, seq, degrees):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler(seq, degrees=degrees)


def _bits(x):
    return np.ascontiguousarray(x).view(np.int64)


@pytest.mark.parametrize("seq", SEQUENCES)
def test_from_quaternions_scipy_s_bits(seq):
    q = _quaternions()
    for degrees in (False, True):
        np.testing.assert_array_equal(
            _bits(euler_from_quat(q, seq, degrees=degrees)), _bits(_scipy(q, seq, degrees))
        )
    # any leading shape, and the reference is SciPy itself
    q3 = q[:3000].reshape(10, 300, 4)
    got = euler_from_quat(q3, seq)
    assert got.shape == (10, 300, 3)
    np.testing.assert_array_equal(_bits(got), _bits(euler_from_quat(q3, seq, reference=True)))


@pytest.mark.parametrize("seq", ["ZXY", "YXZ", "xyz", "ZYZ"])
def test_from_matrices_scipy_s_bits(seq):
    R = qt.to_matrix(qt.normalize(_quaternions()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        want = Rotation.from_matrix(R, assume_valid=True).as_euler(seq, degrees=True)
    np.testing.assert_array_equal(_bits(euler_from_matrix(R, seq, degrees=True)), _bits(want))
    np.testing.assert_array_equal(
        _bits(euler_from_matrix(R, seq, degrees=True)),
        _bits(euler_from_matrix(R, seq, degrees=True, reference=True)),
    )


def test_what_scipy_refuses_is_refused():
    q = np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]])
    with pytest.raises(ValueError, match="zero norm"):
        euler_from_quat(q, "ZXY")
    with pytest.raises(ValueError, match="zero norm"):
        euler_from_quat(np.array([[np.nan, 0, 0, 1.0]]), "ZXY")
    for bad in ("ZX", "ZZX", "ZxY", "abc"):
        with pytest.raises(ValueError):
            euler_from_quat(q[:1], bad)
    with pytest.raises(ValueError, match="last axis of 4"):
        euler_from_quat(np.zeros((2, 3)), "ZXY")
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\)"):
        euler_from_matrix(np.zeros((2, 3)), "ZXY")
