"""What every importer produces: the signals of each node of a recording, in SI units, on one
clock, before they are written as a session (:mod:`backend.sessions.importers.writer`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ImportFailed", "ImportedNode", "ImportedRecording"]


class ImportFailed(ValueError):
    """The recording cannot be imported; the message names the file (and line) and what to do.

    Nothing has been written when it is raised (no session is created)."""


@dataclass
class ImportedNode:
    """One sensor of an imported recording.

    Attributes
    ----------
    label : str
        What the source calls it (a device name, a file name); shown in the session's meta.
    segment : str
        Body segment (:data:`fusion.skeleton.segments.ALL_SEGMENTS`).
    t : (K,) ndarray
        Sample times, s from the session start (strictly increasing).
    gyr : (K, 3) ndarray
        Angular rate, rad/s, sensor frame.
    acc : (K, 3) ndarray
        Specific force, m/s^2 (+9.81 up at rest), sensor frame.
    mag : (M, 3) ndarray or None
        Magnetic field, uT, sensor frame, taken at ``t_mag`` (s, same clock as ``t``).
    battery : (B, 2) ndarray or None
        ``(t s, voltage V)`` rows.
    temperature : (C, 2) ndarray or None
        ``(t s, temperature degC)`` rows.
    """

    label: str
    segment: str
    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray | None = None
    t_mag: np.ndarray | None = None
    battery: np.ndarray | None = None
    temperature: np.ndarray | None = None


@dataclass
class ImportedRecording:
    """Every node of one recording, and what the session's meta says about where it came from."""

    format: str
    source: str
    nodes: list[ImportedNode]
    #: units, clock rule and anything skipped, written into the session's ``imported`` meta
    notes: dict = field(default_factory=dict)
