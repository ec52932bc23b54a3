"""Unit quaternions and frame utilities, vectorised over leading axes.

Conventions (see ``docs/conventions.md``):

- scalar first, ``wxyz``, float64, arrays of shape ``(..., 4)``;
- Hamilton product, right-handed; ``q_a_b`` rotates a vector from frame ``b`` to
  frame ``a``: ``v_a = rotate(q_a_b, v_b)``, and ``q_a_c = mul(q_a_b, q_b_c)``;
- rotation vectors ``(..., 3)`` in radians (axis times angle).

Every function broadcasts over leading axes, so one call handles one sample, one
node over time ``(T, 4)`` or a whole suit ``(T, N, 4)``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "IDENTITY",
    "mul",
    "conj",
    "normalize",
    "rotate",
    "from_rotvec",
    "to_rotvec",
    "from_axis_angle",
    "to_matrix",
    "from_matrix",
    "from_two_vectors",
    "angle",
    "angle_between",
    "euler_zyx_from_quat",
    "quat_from_euler_zyx",
    "heading",
    "from_heading",
    "positive_w",
    "slerp",
    "random_quat",
    "as_xyzw",
    "from_xyzw",
    "skew",
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_EYE3 = np.eye(3)


def _q(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion arrays must have a last axis of 4 (wxyz), got shape {q.shape}")
    return q


def _v(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (3,):
        raise ValueError(f"vector arrays must have a last axis of 3, got shape {v.shape}")
    return v


def mul(p, q) -> np.ndarray:
    """Hamilton product ``p * q`` of ``(..., 4)`` arrays (broadcasting)."""
    p, q = _q(p), _q(q)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def conj(q) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion): ``q_b_a = conj(q_a_b)``."""
    return _q(q) * np.array([1.0, -1.0, -1.0, -1.0])


def normalize(q) -> np.ndarray:
    """Scale to unit norm. Raises ``ValueError`` for a zero quaternion."""
    q = _q(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("cannot normalise a zero quaternion")
    return q / n


def positive_w(q) -> np.ndarray:
    """The same rotation with a non-negative scalar part (``q`` and ``-q`` are equal rotations)."""
    q = _q(q)
    return np.where(q[..., :1] < 0, -q, q)


def rotate(q_a_b, v_b) -> np.ndarray:
    """Rotate vectors ``v_b (..., 3)`` from frame b to frame a: ``v_a = q v q*``."""
    q = _q(q_a_b)
    v = _v(v_b)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def skew(v) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``skew(a) @ b == cross(a, b)``, shape ``(..., 3, 3)``."""
    v = _v(v)
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2)


def from_rotvec(rotvec) -> np.ndarray:
    """Exponential map: rotation vector (rad, ``(..., 3)``) to quaternion.

    This is the exact form of paper eq. 5-6, ``exp(0.5 * Omega(w) dt)``, for a
    rotation vector ``w dt``.
    """
    r = _v(rotvec)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x with its Taylor series near zero
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * r], axis=-1)


def to_rotvec(q) -> np.ndarray:
    """Logarithm map: quaternion to rotation vector (rad), angle in ``[0, pi]``."""
    q = positive_w(_q(q))
    w = np.clip(q[..., :1], -1.0, 1.0)
    u = q[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    k = np.where(small, 2.0 / np.where(w == 0, 1.0, w), angle / np.where(small, 1.0, s))
    return k * u


def from_axis_angle(axis, angle_rad) -> np.ndarray:
    """Quaternion of a rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    axis = _v(axis)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("rotation axis must be non-zero")
    angle_rad = np.asarray(angle_rad, dtype=float)[..., None]
    return np.concatenate([np.cos(0.5 * angle_rad), np.sin(0.5 * angle_rad) * axis / n], axis=-1)


def _matrix_of_products() -> np.ndarray:
    """``(16, 9)``: the rotation matrix less the identity as a linear map of the products
    ``q_i q_j`` (row ``4 i + j``; paper eq. 9, in wxyz order)."""
    w, x, y, z = range(4)
    terms = {
        (0, 0): ((y, y, -2), (z, z, -2)),
        (0, 1): ((x, y, 2), (w, z, -2)),
        (0, 2): ((x, z, 2), (w, y, 2)),
        (1, 0): ((x, y, 2), (w, z, 2)),
        (1, 1): ((x, x, -2), (z, z, -2)),
        (1, 2): ((y, z, 2), (w, x, -2)),
        (2, 0): ((x, z, 2), (w, y, -2)),
        (2, 1): ((y, z, 2), (w, x, 2)),
        (2, 2): ((x, x, -2), (y, y, -2)),
    }
    m = np.zeros((4, 4, 3, 3))
    for (r, c), products in terms.items():
        for i, j, k in products:
            m[i, j, r, c] = k
    return m.reshape(16, 9)


_PRODUCTS_TO_MATRIX = _matrix_of_products()
#: up to this many quaternions, :func:`to_matrix` takes the products' map (one small matrix
#: product: ~10 us for a pose of 45 segments against ~50 us); above it, the formula element by
#: element (a large batch: the map's matrix product is ~3x slower there). Both give the same bits.
_SMALL_BATCH = 512


def to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R_a_b (..., 3, 3)`` of ``q_a_b`` (paper eq. 9, in wxyz order)."""
    q = _q(q)
    if q.size <= 4 * _SMALL_BATCH:
        products = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
        return (products @ _PRODUCTS_TO_MATRIX).reshape(*q.shape[:-1], 3, 3) + _EYE3
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(R) -> np.ndarray:
    """Quaternion (w >= 0) of rotation matrices ``(..., 3, 3)`` (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {R.shape}")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack(
                [
                    1 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    diag = np.stack([tr, m00, m11, m22], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    return positive_w(normalize(q))


def from_two_vectors(v_from, v_to) -> np.ndarray:
    """Shortest-arc quaternion ``q`` with ``rotate(q, v_from) ∥ v_to``.

    Antiparallel inputs rotate by pi about an axis perpendicular to ``v_from``.
    """
    a = _v(v_from)
    b = _v(v_to)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.sum(a * b, axis=-1, keepdims=True)
    c = np.cross(a, b)
    q = np.concatenate([1.0 + d, c], axis=-1)
    anti = (1.0 + d[..., 0]) < 1e-12
    if np.any(anti):
        # pick any axis perpendicular to a
        ref = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        axis = np.cross(a, ref)
        alt = np.concatenate([np.zeros_like(d), axis], axis=-1)
        q = np.where(anti[..., None], alt, q)
    return normalize(q)


def angle(q) -> np.ndarray:
    """Rotation angle of ``q`` in radians, in ``[0, pi]``."""
    q = _q(q)
    w = np.abs(q[..., 0]) / np.linalg.norm(q, axis=-1)
    return 2.0 * np.arccos(np.clip(w, -1.0, 1.0))


def angle_between(p, q) -> np.ndarray:
    """Angle (rad) of the rotation taking ``q`` to ``p``: ``angle(p * conj(q))``."""
    return angle(mul(p, conj(q)))


def euler_zyx_from_quat(q) -> np.ndarray:
    """Paper eq. 15: ZYX (yaw-pitch-roll) Euler angles, returned as ``(..., 3)`` ``[roll, pitch, yaw]`` in rad.

    ``q = Rz(yaw) * Ry(pitch) * Rx(roll)``; display and export only.
    """
    q = _q(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], -1)


def quat_from_euler_zyx(rpy) -> np.ndarray:
    """Inverse of :func:`euler_zyx_from_quat` (paper eq. 15): ``[roll, pitch, yaw]`` rad to ``q``."""
    rpy = _v(rpy)
    cr, cp, cy = (np.cos(0.5 * rpy[..., i]) for i in range(3))
    sr, sp, sy = (np.sin(0.5 * rpy[..., i]) for i in range(3))
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        -1,
    )


def heading(q_world_x) -> np.ndarray:
    """Heading (rad) of the frame's x axis about world z (ENU: 0 = east, counter-clockwise)."""
    x_world = rotate(q_world_x, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(x_world[..., 1], x_world[..., 0])


def from_heading(yaw_rad) -> np.ndarray:
    """Rotation about world z by ``yaw_rad``."""
    yaw_rad = np.asarray(yaw_rad, dtype=float)
    z = np.zeros_like(yaw_rad)
    return np.stack([np.cos(0.5 * yaw_rad), z, z, np.sin(0.5 * yaw_rad)], -1)


def slerp(p, q, t) -> np.ndarray:
    """Spherical interpolation from ``p`` (t=0) to ``q`` (t=1) along the short arc."""
    p, q = _q(p), _q(q)
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(p * q, axis=-1, keepdims=True)
    q = np.where(d < 0, -q, q)
    delta = to_rotvec(mul(conj(p), q))
    return mul(p, from_rotvec(delta * t))


def random_quat(rng: np.random.Generator, shape=()) -> np.ndarray:
    """Uniformly distributed random unit quaternions (w >= 0) of shape ``shape + (4,)``."""
    shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    q = rng.standard_normal(shape + (4,))
    return positive_w(normalize(q))


def as_xyzw(q) -> np.ndarray:
    """To scipy's scalar-last order; use only at a library boundary."""
    return np.roll(_q(q), -1, axis=-1)


def from_xyzw(q_xyzw) -> np.ndarray:
    """From scipy's scalar-last order."""
    return np.roll(_q(q_xyzw), 1, axis=-1)
