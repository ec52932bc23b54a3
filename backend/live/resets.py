"""Quick resets, server side: capture an actor's filter outputs for a moment, then compute the reset.

A :class:`ResetCapture` is an ingest sample listener added after the live pipeline's: after each
sample batch of its actor (the pipeline has fused it) it keeps that actor's ``q_world_sensor`` by
segment, over a window on the actor's sample clock (``lead_s`` after its first batch, for
``duration_s``). :func:`compute_reset` turns the capture into the new calibration with
:mod:`fusion.calibration.resets`. Applying and saving it is the calibration route's
(``backend/server/services/resets.py``).
"""

from __future__ import annotations

import threading

import numpy as np

from backend.ingest.samples import SampleBatch
from fusion.calibration.resets import RESET_KINDS, full_reset, heading_reset, mounting_reset
from fusion.calibration.result import CalibrationResult

__all__ = [
    "RESET_KINDS",
    "DEFAULT_RESET_S",
    "MOUNTING_STAND_S",
    "INSTRUCTIONS",
    "ResetCapture",
    "compute_reset",
]

#: default capture of each reset, s
DEFAULT_RESET_S = {"heading": 0.5, "full": 0.5, "mounting": 3.5}
#: the mounting reset's capture starts with this much standing, s
MOUNTING_STAND_S = 0.5
INSTRUCTIONS = {
    "heading": "stand still, facing forward",
    "full": "stand still in the N-pose (arms hanging, feet parallel), facing forward",
    "mounting": "stand still facing forward, then squat down and up once (bend the torso forward a little)",
}


class ResetCapture:
    """The filter outputs of ``actor``'s nodes over a window on its sample clock.

    Parameters
    ----------
    q_world_sensor : callable
        ``f(actor) -> {segment: q_world_sensor (4,)}``: the pipeline's current outputs
        (:meth:`backend.live.pipeline.LivePipeline.q_world_sensor`).
    actor : int
        The actor's gateway id.
    duration_s : float
        Length of the window, s.
    t_open : float, optional
        Start of the window on the actor's sample clock, s (None: its next batch).
    """

    def __init__(self, q_world_sensor, actor: int, duration_s: float, t_open: float | None = None):
        self._q = q_world_sensor
        self.actor = actor
        self.duration_s = float(duration_s)
        self.t_open = t_open
        self.t: list[float] = []
        self.frames: list[dict[str, np.ndarray]] = []
        self.done = threading.Event()
        self.on_done = None  # called once when the window is complete

    def on_samples(self, batch: SampleBatch) -> None:
        """Ingest sample listener (after the pipeline's)."""
        if self.done.is_set() or batch.gateway_id != self.actor or not len(batch):
            return
        t = float(batch.t.max())
        if self.t_open is None:
            self.t_open = t
        if t < self.t_open:
            return
        self.t.append(t)
        self.frames.append(self._q(self.actor))
        if t >= self.t_open + self.duration_s:
            self.done.set()
            if self.on_done is not None:
                self.on_done()

    def arrays(self, segments) -> np.ndarray:
        """``q_world_sensor (T, N, 4)`` in the order of ``segments`` (NaN where a segment had no
        node in a frame)."""
        out = np.full((len(self.frames), len(segments), 4), np.nan)
        for k, f in enumerate(self.frames):
            for j, s in enumerate(segments):
                if s in f:
                    out[k, j] = f[s]
        return out


def compute_reset(
    kind: str, cal: CalibrationResult, capture: ResetCapture, facing_rad: float
) -> CalibrationResult:
    """The calibration after reset ``kind`` from ``capture`` (see :mod:`fusion.calibration.resets`).

    Raises ValueError (too little captured, unknown kind) or
    :class:`~fusion.calibration.result.CalibrationRefused` (the actor moved when it should stand).
    """
    if kind not in RESET_KINDS:
        raise ValueError(f"unknown reset {kind!r}; the resets are {', '.join(RESET_KINDS)}")
    q = capture.arrays(cal.segments)
    if len(q) < 2:
        raise ValueError(f"too little was captured ({len(q)} samples): keep the suit on and reset again")
    if kind == "heading":
        return heading_reset(cal, q, facing_rad)
    if kind == "full":
        return full_reset(cal, q, facing_rad)
    t = np.asarray(capture.t) - capture.t[0]
    n_stand = int(np.searchsorted(t, MOUNTING_STAND_S))
    if n_stand < 2 or n_stand >= len(t) - 2:
        raise ValueError("the capture is too short for a mounting reset: reset again with a longer duration")
    return mounting_reset(cal, q, facing_rad, stand=slice(0, n_stand))
