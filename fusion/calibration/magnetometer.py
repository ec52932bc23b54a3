"""Magnetometer hard- and soft-iron correction from a slow rotation (calibration step 2).

Model: the raw reading is ``m = D h + b`` with ``h`` the local field in the sensor frame
(constant norm ``F``), ``b`` the hard iron (uT) and ``D`` the soft iron and scale
distortion. The readings lie on the ellipsoid ``(m - b)^T M (m - b) = 1``. The fit is
the algebraic least-squares ellipsoid (nine parameters ``x^T A x + 2 u^T x = 1``; see
e.g. Vasconcelos et al., "Geometric approach to strapdown magnetometer calibration in
sensor frame", IEEE Trans. Aerosp. Electron. Syst. 47(2), 2011, for the model).
The correction is ``mag_cal = W (m - b)`` with ``W = F sqrtm(M)`` symmetric, where
``F = det(M)^(-1/6)`` keeps the field strength (the geometric mean of the radii), so
``|mag_cal| = F`` everywhere.

Coverage: the share of 80 equal-area cells of the unit sphere (a Fibonacci lattice)
that the corrected directions visit. A fit from a narrow band of directions is
ill-conditioned, so the step refuses below ``min_coverage``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.calibration.result import CalibrationRefused

__all__ = ["MagParams", "MagCalibration", "fit_magnetometer", "sphere_coverage"]


@dataclass(frozen=True)
class MagParams:
    """Thresholds of the magnetometer step.

    min_samples : fewest samples accepted (default 100)
    min_coverage : share of the sphere that must be visited, 0..1 (default 0.5)
    max_residual : largest accepted RMS of ``|mag_cal| - F`` relative to ``F`` (default 0.05)
    field_range_uT : plausible range of the corrected field strength (default 15..100 uT;
        Earth's field is 25..65 uT)
    cells : number of sphere cells of the coverage figure (default 80)
    """

    min_samples: int = 100
    min_coverage: float = 0.5
    max_residual: float = 0.05
    field_range_uT: tuple[float, float] = (15.0, 100.0)
    cells: int = 80


@dataclass(frozen=True)
class MagCalibration:
    """``hard_iron (3,)`` uT, ``soft_iron (3, 3)``; quality: ``field_uT``, ``coverage``
    (0..1) and ``residual`` (RMS of ``|mag_cal| - field`` over ``field``)."""

    hard_iron: np.ndarray
    soft_iron: np.ndarray
    field_uT: float
    coverage: float
    residual: float

    def apply(self, mag) -> np.ndarray:
        """Corrected field ``(..., 3)`` uT."""
        return (np.asarray(mag, dtype=float) - self.hard_iron) @ self.soft_iron.T

    def quality(self) -> dict:
        return {"field_uT": self.field_uT, "coverage": self.coverage, "residual": self.residual}


def _fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def sphere_coverage(directions, cells: int = 80) -> float:
    """Share (0..1) of ``cells`` equal-area sphere cells hit by ``directions (T, 3)``."""
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    centres = _fibonacci_sphere(cells)
    hit = np.unique(np.argmax(d @ centres.T, axis=1))
    return hit.size / cells


def _sqrtm_spd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(w)) @ V.T


def fit_magnetometer(mag, *, node_name: str = "the node", params: MagParams = MagParams()) -> MagCalibration:
    """Hard and soft iron of one node from readings ``mag (T, 3)`` (uT) of a slow rotation.

    Raises
    ------
    CalibrationRefused
        Too few samples, too little rotation coverage, a fit that is not an ellipsoid or
        does not explain the data, or an implausible field strength.
    """
    m = np.asarray(mag, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"mag must have shape (T, 3), got {m.shape}")
    m = m[np.all(np.isfinite(m), axis=1)]
    todo = (
        f"turn {node_name} slowly through every direction (figure-of-eight and roll it over), "
        "away from metal, and repeat"
    )
    if m.shape[0] < params.min_samples:
        raise CalibrationRefused(
            f"only {m.shape[0]} magnetometer samples (need {params.min_samples}): {todo}",
            step="magnetometer",
            node=node_name,
        )
    # quick coverage on the raw data about its centroid: a band of directions cannot be fitted
    c0 = m.mean(axis=0)
    raw_cov = sphere_coverage(m - c0, params.cells)
    s = np.abs(m - c0).max()
    x, y, z = ((m - c0) / s).T
    D = np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z], -1)
    p, *_ = np.linalg.lstsq(D, np.ones(len(x)), rcond=None)
    A = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    u = p[6:]
    ok = np.all(np.linalg.eigvalsh(A) > 0)
    if ok:
        centre = -np.linalg.solve(A, u)
        k = 1.0 + centre @ A @ centre
        ok = k > 0
    if not ok:
        raise CalibrationRefused(
            f"the magnetometer readings of {node_name} do not form an ellipsoid (coverage "
            f"{raw_cov:.0%}): {todo}",
            step="magnetometer",
            node=node_name,
        )
    M = A / k / s**2  # back to uT units
    b = c0 + centre * s
    F = float(np.linalg.det(M) ** (-1.0 / 6.0))
    W = F * _sqrtm_spd(M)
    cal = (m - b) @ W.T
    norms = np.linalg.norm(cal, axis=1)
    residual = float(np.sqrt(np.mean((norms - F) ** 2)) / F)
    coverage = sphere_coverage(cal, params.cells)
    result = MagCalibration(b, W, F, coverage, residual)
    if coverage < params.min_coverage:
        raise CalibrationRefused(
            f"{node_name} was turned through only {coverage:.0%} of all directions "
            f"(need {params.min_coverage:.0%}): {todo}",
            step="magnetometer",
            node=node_name,
        )
    if residual > params.max_residual:
        raise CalibrationRefused(
            f"the magnetometer fit of {node_name} leaves {residual:.1%} error (limit "
            f"{params.max_residual:.0%}): the field changed during the rotation (metal "
            f"nearby, or the node moved across the room): {todo}",
            step="magnetometer",
            node=node_name,
        )
    lo, hi = params.field_range_uT
    if not lo <= F <= hi:
        raise CalibrationRefused(
            f"{node_name} measures a field of {F:.0f} uT, outside {lo:.0f}..{hi:.0f} uT: a "
            "magnet or steel is close, or the magnetometer scale is wrong; move away and repeat",
            step="magnetometer",
            node=node_name,
        )
    return result
