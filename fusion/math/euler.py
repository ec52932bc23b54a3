"""Euler angles of quaternions and rotation matrices, compiled, with SciPy's bits.

``Rotation.from_quat(q).as_euler(seq)`` and ``Rotation.from_matrix(R, assume_valid=True)
.as_euler(seq)`` (SciPy's Cython backend: the quaternion normalised, or made from the matrix
by its largest-diagonal rule and normalised, then Bernardes & Viollet's quaternion formula,
"Quaternion to Euler angles conversion", PLOS ONE 2022) written on scalars for numba, the same
floating-point operations in the same order (libm's ``atan2`` and ``hypot``, as SciPy calls
them), so the angles are SciPy's to the last bit. :func:`euler_from_quat` and
:func:`euler_from_matrix` are the array functions; ``reference=True`` calls SciPy itself, and
so do they for input SciPy refuses or checks (a zero or not finite quaternion), so its
exceptions stay. Gimbal lock gives SciPy's angles (the third set to zero) without its warning.

Sequences as SciPy's: three of ``xyz`` (extrinsic) or of ``XYZ`` (intrinsic); angles in rad,
``(..., 3)`` in the sequence's order.
"""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

__all__ = [
    "euler_from_quat",
    "euler_from_matrix",
    "sequence_axes",
    "euler_scalar",
    "quat_euler_scalar",
    "matrix_to_xyzw",
    "normalize_xyzw",
    "RAD_TO_DEG",
]

#: numpy's ``rad2deg`` factor, ``180 / pi``
RAD_TO_DEG = 180.0 / np.pi


def sequence_axes(seq: str) -> tuple[int, int, int, int, bool, bool]:
    """SciPy's reading of an Euler sequence: ``(i, j, k, sign, symmetric, extrinsic)``, the
    axes of the extrinsic order (an intrinsic sequence reversed), ``k`` the third axis of a
    symmetric one, ``sign`` the permutation's parity (+1 or -1). ValueError for anything
    SciPy refuses."""
    if not isinstance(seq, str) or len(seq) != 3:
        raise ValueError(f"Expected 3 axes, got {seq!r}.")
    intrinsic = re.fullmatch(r"[XYZ]{3}", seq) is not None
    extrinsic = re.fullmatch(r"[xyz]{3}", seq) is not None
    if not (intrinsic or extrinsic):
        raise ValueError(f"Expected axes from `seq` to be from ['x', 'y', 'z'] or ['X', 'Y', 'Z'], got {seq}")
    if seq[0] == seq[1] or seq[1] == seq[2]:
        raise ValueError(f"Expected consecutive axes to be different, got {seq}")
    s = seq.lower() if extrinsic else seq.lower()[::-1]
    i, j, k = ("xyz".index(c) for c in s)
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    return i, j, k, sign, symmetric, extrinsic


@njit(cache=True, nogil=True, error_model="numpy")
def normalize_xyzw(x, y, z, w):
    """SciPy's ``_normalize4``: ``(x, y, z, w) / sqrt(x*x + y*y + z*z + w*w)``, its order of sums."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


@njit(cache=True, nogil=True, error_model="numpy")
def matrix_to_xyzw(m00, m01, m02, m10, m11, m12, m20, m21, m22):
    """SciPy's ``from_matrix`` of an orthogonal matrix: the quaternion (xyzw, normalised) from
    the largest of the diagonal and the trace (the first largest on a tie)."""
    tr = m00 + m11 + m22
    choice = 0
    best = m00
    if m11 > best:
        choice, best = 1, m11
    if m22 > best:
        choice, best = 2, m22
    if tr > best:
        choice = 3
    if choice == 0:  # i, j, k = 0, 1, 2
        q0 = 1 - tr + 2 * m00
        q1 = m10 + m01
        q2 = m20 + m02
        q3 = m21 - m12
    elif choice == 1:  # i, j, k = 1, 2, 0
        q1 = 1 - tr + 2 * m11
        q2 = m21 + m12
        q0 = m01 + m10
        q3 = m02 - m20
    elif choice == 2:  # i, j, k = 2, 0, 1
        q2 = 1 - tr + 2 * m22
        q0 = m02 + m20
        q1 = m12 + m21
        q3 = m10 - m01
    else:
        q0 = m21 - m12
        q1 = m02 - m20
        q2 = m10 - m01
        q3 = 1 + tr
    return normalize_xyzw(q0, q1, q2, q3)


@njit(cache=True, nogil=True, error_model="numpy")
def euler_scalar(x, y, z, w, i, j, k, sign, symmetric, extrinsic):
    """SciPy's ``as_euler`` of one unit quaternion (xyzw) for the sequence read by
    :func:`sequence_axes`: the three angles (rad) in the sequence's order."""
    q = (x, y, z, w)
    if symmetric:
        a = w
        b = q[i]
        c = q[j]
        d = q[k] * sign
    else:
        a = w - q[j]
        b = q[i] + q[k] * sign
        c = q[j] + w
        d = q[k] * sign - q[i]
    first, third = (0, 2) if extrinsic else (2, 0)
    e = [0.0, 0.0, 0.0]
    e[1] = 2 * math.atan2(math.hypot(c, d), math.hypot(a, b))
    case = 0
    if abs(e[1]) <= 1e-7:
        case = 1
    elif abs(e[1] - math.pi) <= 1e-7:
        case = 2
    half_sum = math.atan2(b, a)
    half_diff = math.atan2(d, c)
    if case == 0:
        e[first] = half_sum - half_diff
        e[third] = half_sum + half_diff
    else:
        e[2] = 0.0
        if case == 1:
            e[0] = 2 * half_sum
        elif extrinsic:
            e[0] = 2 * half_diff * -1
        else:
            e[0] = 2 * half_diff * 1
    if not symmetric:
        e[third] *= sign
        e[1] -= math.pi / 2
    for n in range(3):
        if e[n] < -math.pi:
            e[n] += 2 * math.pi
        elif e[n] > math.pi:
            e[n] -= 2 * math.pi
    return e[0], e[1], e[2]


@njit(cache=True, nogil=True, error_model="numpy")
def quat_euler_scalar(w, x, y, z, i, j, k, sign, symmetric, extrinsic):
    """``(ok, a0, a1, a2)``: :func:`euler_scalar` of the wxyz quaternion normalised as SciPy's
    ``from_quat`` does; ``ok`` False (angles 0) when its norm is zero or not finite."""
    nn = x * x + y * y + z * z + w * w
    if not (nn > 0.0 and nn < np.inf):
        return False, 0.0, 0.0, 0.0
    x, y, z, w = normalize_xyzw(x, y, z, w)
    a0, a1, a2 = euler_scalar(x, y, z, w, i, j, k, sign, symmetric, extrinsic)
    return True, a0, a1, a2


@njit(cache=True, nogil=True, error_model="numpy")
def _quat_kernel(q, i, j, k, sign, symmetric, extrinsic, scale, out):  # pragma: no cover - compiled
    """``out[n] = as_euler(q[n]) * scale`` for ``q (N, 4)`` wxyz, normalised as SciPy's
    ``from_quat``; returns how many rows were zero or not finite (``out`` then unusable)."""
    bad = 0
    for n in range(q.shape[0]):
        ok, a0, a1, a2 = quat_euler_scalar(
            q[n, 0], q[n, 1], q[n, 2], q[n, 3], i, j, k, sign, symmetric, extrinsic
        )
        if not ok:
            bad += 1
            continue
        out[n, 0] = a0 * scale
        out[n, 1] = a1 * scale
        out[n, 2] = a2 * scale
    return bad


@njit(cache=True, nogil=True, error_model="numpy")
def _matrix_kernel(R, i, j, k, sign, symmetric, extrinsic, scale, out):  # pragma: no cover - compiled
    """``out[n] = from_matrix(R[n]).as_euler() * scale`` for orthogonal ``R (N, 3, 3)``."""
    for n in range(R.shape[0]):
        x, y, z, w = matrix_to_xyzw(
            R[n, 0, 0],
            R[n, 0, 1],
            R[n, 0, 2],
            R[n, 1, 0],
            R[n, 1, 1],
            R[n, 1, 2],
            R[n, 2, 0],
            R[n, 2, 1],
            R[n, 2, 2],
        )
        a0, a1, a2 = euler_scalar(x, y, z, w, i, j, k, sign, symmetric, extrinsic)
        out[n, 0] = a0 * scale
        out[n, 1] = a1 * scale
        out[n, 2] = a2 * scale


def euler_from_quat(q_wxyz, seq: str, *, degrees: bool = False, reference: bool = False) -> np.ndarray:
    """Euler angles ``(..., 3)`` (rad, or degrees) of the quaternions ``q_wxyz (..., 4)`` (any
    norm but zero), bit for bit ``Rotation.from_quat(xyzw).as_euler(seq, degrees)``.

    ``reference``: SciPy itself (its gimbal-lock warning silenced). A zero or not finite
    quaternion anywhere: SciPy too (it raises for zero norms)."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion arrays must have a last axis of 4 (wxyz), got shape {q.shape}")
    axes = sequence_axes(seq)
    flat = np.ascontiguousarray(q.reshape(-1, 4))
    if not reference:
        out = np.empty((len(flat), 3))
        if not _quat_kernel(flat, *axes, RAD_TO_DEG if degrees else 1.0, out):
            return out.reshape(q.shape[:-1] + (3,))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal-lock warning
        e = Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_euler(seq, degrees=degrees)
    return e.reshape(q.shape[:-1] + (3,))


def euler_from_matrix(R, seq: str, *, degrees: bool = False, reference: bool = False) -> np.ndarray:
    """Euler angles ``(..., 3)`` of rotation matrices ``R (..., 3, 3)`` known to be orthogonal,
    bit for bit ``Rotation.from_matrix(R, assume_valid=True).as_euler(seq, degrees)``
    (``reference``: that call)."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {R.shape}")
    axes = sequence_axes(seq)
    flat = np.ascontiguousarray(R.reshape(-1, 3, 3))
    if reference:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            e = Rotation.from_matrix(flat, assume_valid=True).as_euler(seq, degrees=degrees)
    else:
        e = np.empty((len(flat), 3))
        _matrix_kernel(flat, *axes, RAD_TO_DEG if degrees else 1.0, e)
    return e.reshape(R.shape[:-2] + (3,))
