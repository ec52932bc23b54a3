"""imucap's frames to Unity's: positions, quaternions and VRChat's Euler angles.

imucap's world is ENU (x east, y north, z up), right-handed; a segment is FLU (x forward, y left,
z up) in the N-pose, and an actor whose segments all have the identity orientation faces world +x
(``docs/conventions.md``). Unity is left-handed, Y up: x right, y up, z forward, and an avatar
with the identity rotation faces +z. imucap's forward (+x) becomes Unity's forward (+z), imucap's
left (+y) Unity's left (-x), up stays up.
"""

from __future__ import annotations

import numpy as np

__all__ = ["M_UNITY_IMUCAP", "to_unity", "mirror_unity", "euler_zxy_deg"]

#: ``v_unity = M_UNITY_IMUCAP @ v_imucap`` (det -1: the handedness changes)
M_UNITY_IMUCAP = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def to_unity(p=None, q=None):
    """A position and/or a quaternion from imucap's frame to Unity's, the one place this is done.

    Positions (m)::

        [x_u]   [0 -1  0] [x_i]        x_u = -y_i   (right = -left)
        [y_u] = [0  0  1] [y_i]        y_u =  z_i   (up)
        [z_u]   [1  0  0] [z_i]        z_u =  x_i   (forward)

    A rotation matrix becomes ``R_u = M R_i M^T``. ``M`` has determinant -1, so the quaternion's
    vector part (an axis, a pseudo-vector) is ``det(M) * M v = -M v`` and the angle is unchanged:
    ``(w, x, y, z)_i -> (w, y_i, -z_i, -x_i)_u``, with the same Hamilton algebra Unity's
    ``Quaternion`` uses. So a turn to the left by ``a`` about imucap's up axis is a rotation of
    ``-a`` about Unity's y axis (Unity's positive angles turn clockwise seen from above, to the
    right), and ``rotate(q_u, M v) == M rotate(q_i, v)`` for every vector.

    Parameters
    ----------
    p : (..., 3) array, optional
        Positions or directions in imucap's frame, m.
    q : (..., 4) array, optional
        Quaternions wxyz in imucap's frame.

    Returns
    -------
    The converted ``p`` and/or ``q`` (a tuple when both are given); quaternions stay wxyz.
    """
    out = []
    if p is not None:
        p = np.asarray(p, dtype=float)
        out.append(np.stack([-p[..., 1], p[..., 2], p[..., 0]], axis=-1))
    if q is not None:
        q = np.asarray(q, dtype=float)
        out.append(np.stack([q[..., 0], q[..., 2], -q[..., 3], -q[..., 1]], axis=-1))
    if not out:
        raise ValueError("to_unity needs p (positions) or q (quaternions)")
    return out[0] if len(out) == 1 else tuple(out)


def mirror_unity(p=None, q=None):
    """Mirror in Unity's frame across the avatar's middle plane (x -> -x): positions
    ``(-x, y, z)``, quaternions ``(w, x, -y, -z)`` (a reflection: axis ``-diag(-1, 1, 1) v``).
    The caller swaps the Left/Right names."""
    out = []
    if p is not None:
        p = np.array(p, dtype=float)
        p[..., 0] *= -1
        out.append(p)
    if q is not None:
        q = np.array(q, dtype=float)
        q[..., 2:] *= -1
        out.append(q)
    if not out:
        raise ValueError("mirror_unity needs p (positions) or q (quaternions)")
    return out[0] if len(out) == 1 else tuple(out)


def euler_zxy_deg(q_unity) -> np.ndarray:
    """Unity Euler angles ``(x, y, z)`` in degrees of a Unity quaternion (wxyz), in the order
    ``Quaternion.Euler`` and VRChat's OSC trackers use: z first, then x, then y, that is
    ``R = Ry(y) Rx(x) Rz(z)``. From the matrix: ``x = asin(-R[1,2])``,
    ``y = atan2(R[0,2], R[2,2])``, ``z = atan2(R[1,0], R[1,1])``.
    """
    w, x, y, z = np.moveaxis(np.asarray(q_unity, dtype=float), -1, 0)
    r12 = 2 * (y * z - w * x)
    r02 = 2 * (x * z + w * y)
    r22 = 1 - 2 * (x * x + y * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    ex = np.arcsin(np.clip(-r12, -1.0, 1.0))
    ey = np.arctan2(r02, r22)
    ez = np.arctan2(r10, r11)
    return np.degrees(np.stack([ex, ey, ez], axis=-1))
