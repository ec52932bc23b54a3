"""Trajectory error metrics: best rigid 2-D alignment and the errors after it.

Without a magnetometer the heading and the start point of a foot trajectory are arbitrary, so
an estimate is compared with its reference after the rigid motion (rotation about the vertical
plus translation, no scale) that fits it best in the least-squares sense (Kabsch / Umeyama
without scale).
"""

from __future__ import annotations

import numpy as np

__all__ = ["align_rigid_2d", "horizontal_errors", "path_length"]


def _xy(a, name):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] < 2:
        raise ValueError(f"{name} must have shape (T, 2) or (T, 3), got {a.shape}")
    return a[:, :2]


def align_rigid_2d(est, ref):
    """Rotate and translate ``est (T, 2)`` onto ``ref (T, 2)`` (m) in the least-squares sense.

    Returns the aligned ``(T, 2)`` estimate, the rotation ``(2, 2)`` and translation ``(2,)``.
    Rows that are not finite in either array are left out of the fit.
    """
    est, ref = _xy(est, "est"), _xy(ref, "ref")
    if est.shape != ref.shape:
        raise ValueError(f"est {est.shape} and ref {ref.shape} differ in shape")
    ok = np.all(np.isfinite(est), 1) & np.all(np.isfinite(ref), 1)
    if ok.sum() < 2:
        raise ValueError("need at least two finite samples to align")
    me, mr = est[ok].mean(0), ref[ok].mean(0)
    Hm = (est[ok] - me).T @ (ref[ok] - mr)
    U, _, Vt = np.linalg.svd(Hm)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, d]) @ U.T
    t = mr - R @ me
    return est @ R.T + t, R, t


def path_length(ref) -> float:
    """Length of the path ``ref (T, 2)``, m."""
    ref = _xy(ref, "ref")
    return float(np.sum(np.linalg.norm(np.diff(ref, axis=0), axis=1)))


def horizontal_errors(est, ref) -> dict:
    """Errors of ``est`` against ``ref`` after :func:`align_rigid_2d`.

    Returns a dict: ``rmse_m``, ``end_error_m``, ``end_error_pct`` (final-position error in
    percent of the distance walked) and ``aligned`` (the aligned ``(T, 2)`` estimate).
    """
    aligned, _, _ = align_rigid_2d(est, ref)
    ref = _xy(ref, "ref")
    err = np.linalg.norm(aligned - ref, axis=1)
    end = float(err[-1])
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "end_error_m": end,
        "end_error_pct": 100.0 * end / max(path_length(ref), 1e-9),
        "aligned": aligned,
    }
