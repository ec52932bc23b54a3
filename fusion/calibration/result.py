"""The calibration result: what every step found, saved with a session, applied later.

Steps (each its own module, each returning a quality figure and raising
:class:`CalibrationRefused` with an instruction when the input is bad):

1. :mod:`fusion.calibration.gyro_bias`: gyro bias while still;
2. :mod:`fusion.calibration.magnetometer`: hard and soft iron from a slow rotation;
3. :mod:`fusion.calibration.mounting`: sensor-to-segment alignment from a static N-pose
   (gravity: inclination) and heading alignment to the actor's facing direction (from a
   few steps forward, or from a T-pose for the arms).

Applying a result to a recording::

    gyr, acc, mag = result.correct_imu(gyr, acc, mag)          # bias, hard/soft iron
    q_world_sensor = estimate_orientation(gyr, acc, mag, rate_hz=...)
    q_world_segment = result.segment_orientations(q_world_sensor)

with, per node ``i``::

    q_world_segment = q_world_ref[i] * q_world_sensor * conj(q_segment_sensor[i])

or, node by node (how session processing and the live pipeline apply it, by segment name)::

    node = result.for_segment("thigh_l")                        # identity if not calibrated
    gyr, mag = node.correct_gyr(gyr), node.correct_mag(mag)
    q_world_segment = node.world_segment(q_world_sensor)

Every one of these goes through the same three functions (:func:`correct_gyr`,
:func:`correct_mag`, :func:`world_segment`), the 4 x 4 maps of the live path too.

``q_world_ref[i]`` is a rotation about the vertical that maps node ``i``'s own heading
reference onto the common world (identity when all nodes share magnetic north).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from fusion.math import quaternion as qt

__all__ = [
    "CalibrationRefused",
    "CalibrationResult",
    "NodeCalibration",
    "FORMAT_VERSION",
    "correct_gyr",
    "correct_mag",
    "world_segment",
]

FORMAT_VERSION = 1


class CalibrationRefused(ValueError):
    """A calibration step refused its input; ``str(e)`` tells the user what to do.

    ``step`` names the step (``"gyro_bias"``, ``"magnetometer"``, ``"npose"``,
    ``"tpose"``, ``"facing"``), ``node`` the offending node's name or ``None``.
    """

    def __init__(self, message: str, *, step: str, node: str | None = None):
        super().__init__(message)
        self.step = step
        self.node = node


def correct_gyr(gyr: np.ndarray, gyro_bias: np.ndarray) -> np.ndarray:
    """Gyro rates ``(..., 3)`` rad/s less the bias ``(..., 3)`` (broadcast), sensor frame."""
    return gyr - gyro_bias


def correct_mag(mag: np.ndarray, soft_iron: np.ndarray, hard_iron: np.ndarray) -> np.ndarray:
    """``soft_iron @ (mag - hard_iron)``: magnetometer ``(..., 3)`` uT with ``soft_iron``
    ``(..., 3, 3)`` and ``hard_iron`` ``(..., 3)`` broadcast over the leading axes."""
    return np.einsum("...ij,...j->...i", soft_iron, mag - hard_iron)


def world_segment(q_world_ref: np.ndarray, q_world_sensor: np.ndarray, q_segment_sensor: np.ndarray):
    """``q_world_segment = q_world_ref * q_world_sensor * conj(q_segment_sensor)`` (wxyz,
    ``(..., 4)``, broadcast): a node's segment in the common world."""
    return qt.mul(qt.mul(q_world_ref, q_world_sensor), qt.conj(q_segment_sensor))


@dataclass(frozen=True)
class NodeCalibration:
    """One node's share of a :class:`CalibrationResult` (identity where it has none).

    Attributes: ``gyro_bias (3,)`` rad/s, ``mag_hard_iron (3,)`` uT, ``mag_soft_iron (3, 3)``,
    ``q_world_ref (4,)`` and ``q_segment_sensor (4,)`` wxyz, as in :class:`CalibrationResult`.
    """

    gyro_bias: np.ndarray
    mag_hard_iron: np.ndarray
    mag_soft_iron: np.ndarray
    q_world_ref: np.ndarray
    q_segment_sensor: np.ndarray
    calibrated: bool = True

    @classmethod
    def identity(cls) -> NodeCalibration:
        """No correction: zero biases, identity soft iron and rotations."""
        return cls(np.zeros(3), np.zeros(3), np.eye(3), qt.IDENTITY.copy(), qt.IDENTITY.copy(), False)

    def correct_gyr(self, gyr: np.ndarray) -> np.ndarray:
        """Gyro ``(..., 3)`` rad/s without the bias."""
        return correct_gyr(gyr, self.gyro_bias)

    def correct_mag(self, mag: np.ndarray) -> np.ndarray:
        """Magnetometer ``(..., 3)`` uT with hard and soft iron removed."""
        return correct_mag(mag, self.mag_soft_iron, self.mag_hard_iron)

    def world_sensor(self, q_world_sensor: np.ndarray) -> np.ndarray:
        """The sensor's own orientation ``(..., 4)`` in the common (calibrated) world."""
        return qt.mul(self.q_world_ref, q_world_sensor)

    def world_segment(self, q_world_sensor: np.ndarray) -> np.ndarray:
        """``q_world_segment (..., 4)`` of the node's segment from its ``q_world_sensor``."""
        return world_segment(self.q_world_ref, q_world_sensor, self.q_segment_sensor)

    def segment_map(self) -> np.ndarray:
        """:meth:`world_segment` as one linear map of ``q_world_sensor``: ``(4, 4)``, so that
        ``segment_map() @ q == world_segment(q)`` (column k is the product for the k-th basis
        quaternion). The live path applies it to every node in one ``einsum``."""
        return self.world_segment(np.eye(4)).T

    def sensor_map(self) -> np.ndarray:
        """:meth:`world_sensor` as a ``(4, 4)`` linear map, the same way."""
        return self.world_sensor(np.eye(4)).T


def _arr(x, shape, name) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Per-node calibration, in node order (``nodes[i]`` is on segment ``segments[i]``).

    Attributes
    ----------
    nodes, segments : tuple of str
        Node names and the segment each node is strapped to.
    gyro_bias : (N, 3) array
        rad/s, sensor frame, subtracted from the gyro.
    mag_hard_iron : (N, 3) array
        uT, sensor frame; ``mag_cal = mag_soft_iron @ (mag - mag_hard_iron)``.
    mag_soft_iron : (N, 3, 3) array
        Unitless, symmetric positive definite (identity if not calibrated).
    q_segment_sensor : (N, 4) array
        Mounting of each sensor on its segment (wxyz).
    q_world_ref : (N, 4) array
        Heading alignment of each node's reference frame to the common world (wxyz,
        rotations about z).
    quality : dict
        JSON-able quality figures of every step (see each step's docs).
    """

    nodes: tuple[str, ...]
    segments: tuple[str, ...]
    gyro_bias: np.ndarray
    mag_hard_iron: np.ndarray
    mag_soft_iron: np.ndarray
    q_segment_sensor: np.ndarray
    q_world_ref: np.ndarray
    quality: dict = field(default_factory=dict)

    def __post_init__(self):
        N = len(self.nodes)
        if len(self.segments) != N:
            raise ValueError(f"{N} nodes but {len(self.segments)} segments")
        object.__setattr__(self, "gyro_bias", _arr(self.gyro_bias, (N, 3), "gyro_bias"))
        object.__setattr__(self, "mag_hard_iron", _arr(self.mag_hard_iron, (N, 3), "mag_hard_iron"))
        object.__setattr__(self, "mag_soft_iron", _arr(self.mag_soft_iron, (N, 3, 3), "mag_soft_iron"))
        q1 = qt.normalize(_arr(self.q_segment_sensor, (N, 4), "q_segment_sensor"))
        q2 = qt.normalize(_arr(self.q_world_ref, (N, 4), "q_world_ref"))
        object.__setattr__(self, "q_segment_sensor", q1)
        object.__setattr__(self, "q_world_ref", q2)

    @classmethod
    def identity(cls, nodes, segments=None) -> CalibrationResult:
        """No correction at all: every sensor aligned with its segment."""
        nodes = tuple(nodes)
        N = len(nodes)
        q = np.tile(qt.IDENTITY, (N, 1))
        return cls(
            nodes=nodes,
            segments=tuple(segments) if segments is not None else nodes,
            gyro_bias=np.zeros((N, 3)),
            mag_hard_iron=np.zeros((N, 3)),
            mag_soft_iron=np.tile(np.eye(3), (N, 1, 1)),
            q_segment_sensor=q,
            q_world_ref=q.copy(),
        )

    def replace(self, **changes) -> CalibrationResult:
        """A copy with some fields replaced (``quality`` is merged, not replaced)."""
        d = {
            "nodes": self.nodes, "segments": self.segments, "gyro_bias": self.gyro_bias,
            "mag_hard_iron": self.mag_hard_iron, "mag_soft_iron": self.mag_soft_iron,
            "q_segment_sensor": self.q_segment_sensor, "q_world_ref": self.q_world_ref,
        }  # fmt: skip
        quality = {**self.quality, **changes.pop("quality", {})}
        unknown = set(changes) - set(d)
        if unknown:
            raise ValueError(f"unknown CalibrationResult fields {sorted(unknown)}")
        d.update(changes)
        return CalibrationResult(**d, quality=quality)

    # -- applying -------------------------------------------------------------
    def correct_imu(self, gyr=None, acc=None, mag=None):
        """Remove gyro bias and hard/soft iron from ``(T, N, 3)`` signals (any may be None).

        Returns ``(gyr, acc, mag)``; ``acc`` is passed through unchanged.
        """
        N = len(self.nodes)

        def chk(x, name):
            if x is None:
                return None
            x = np.asarray(x, dtype=float)
            if x.shape[-2:] != (N, 3):
                raise ValueError(f"{name} must have shape (T, {N}, 3), got {x.shape}")
            return x

        gyr, acc, mag = chk(gyr, "gyr"), chk(acc, "acc"), chk(mag, "mag")
        if gyr is not None:
            gyr = correct_gyr(gyr, self.gyro_bias)
        if mag is not None:
            mag = correct_mag(mag, self.mag_soft_iron, self.mag_hard_iron)
        return gyr, acc, mag

    def for_segment(self, segment: str | None) -> NodeCalibration:
        """The calibration of the node on ``segment`` (the first, if several), or the identity
        (``calibrated`` False) when this result has no node there."""
        if segment is None or segment not in self.segments:
            return NodeCalibration.identity()
        j = self.segments.index(segment)
        return NodeCalibration(
            self.gyro_bias[j],
            self.mag_hard_iron[j],
            self.mag_soft_iron[j],
            self.q_world_ref[j],
            self.q_segment_sensor[j],
        )

    def segment_orientations(self, q_world_sensor) -> np.ndarray:
        """``q_world_segment (..., N, 4)`` of each node's segment from ``q_world_sensor (..., N, 4)``."""
        q = np.asarray(q_world_sensor, dtype=float)
        N = len(self.nodes)
        if q.shape[-2:] != (N, 4):
            raise ValueError(f"q_world_sensor must have shape (..., {N}, 4), got {q.shape}")
        return world_segment(self.q_world_ref, q, self.q_segment_sensor)

    # -- serialisation ----------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-able dict; :meth:`from_dict` reads it back."""
        return {
            "format": "imucap-calibration",
            "version": FORMAT_VERSION,
            "nodes": list(self.nodes),
            "segments": list(self.segments),
            "gyro_bias_rad_s": self.gyro_bias.tolist(),
            "mag_hard_iron_uT": self.mag_hard_iron.tolist(),
            "mag_soft_iron": self.mag_soft_iron.tolist(),
            "q_segment_sensor_wxyz": self.q_segment_sensor.tolist(),
            "q_world_ref_wxyz": self.q_world_ref.tolist(),
            "quality": json.loads(json.dumps(self.quality, default=jsonable)),
        }

    @classmethod
    def from_dict(cls, d) -> CalibrationResult:
        if d.get("format") != "imucap-calibration":
            raise ValueError("not an imucap calibration (format field missing or different)")
        if d.get("version") != FORMAT_VERSION:
            raise ValueError(f"calibration format version {d.get('version')} is not {FORMAT_VERSION}")
        try:
            return cls(
                nodes=tuple(d["nodes"]),
                segments=tuple(d["segments"]),
                gyro_bias=d["gyro_bias_rad_s"],
                mag_hard_iron=d["mag_hard_iron_uT"],
                mag_soft_iron=d["mag_soft_iron"],
                q_segment_sensor=d["q_segment_sensor_wxyz"],
                q_world_ref=d["q_world_ref_wxyz"],
                quality=dict(d.get("quality", {})),
            )
        except KeyError as e:
            raise ValueError(f"calibration dict is missing the key {e.args[0]!r}") from None


def jsonable(x):
    """``json.dumps(..., default=jsonable)``: numpy arrays as lists, numpy scalars as Python
    numbers; TypeError for anything else (it has no place in a calibration)."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    raise TypeError(f"cannot store {type(x).__name__} in a calibration")
