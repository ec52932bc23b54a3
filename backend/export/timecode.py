"""A take's clock in its exports: the wall-clock time of its first frame (ISO 8601) and SMPTE-style
``HH:MM:SS:FF`` timecode labels of its frames.

Where the time comes from: ``meta["started"]``, the server's clock (``time.time()``, as good as the
machine's NTP) when the recording started. The CSV's and BVH's first frame is that moment (their
frames end at the last sample and span the take's duration, :func:`backend.export.bvh_rig.frame_times`;
the markers' ``t_s`` count from it too). The processed frames (glTF, C3D) may start up to one
datagram batch earlier; :func:`take_clock` gives the wall time of processed frame 0 so each file
states its own first frame's time. A session without ``started`` (none so far: recordings,
imports and simulated takes all set it) has no clock and its exports no timecode.

Timecode: the time of day in the server's local time zone (a studio's generator set to time of
day, as cameras and audio recorders are), non-drop, at ``fps`` = the take's frame rate rounded to
whole frames per second (``FF`` runs 0 .. fps - 1, 00 .. 99 at 100 Hz, which SMPTE 12M never
defined above 30 fps: tools that accept high-rate timecode read it this way). A frame's ``FF`` is
the whole frames elapsed in its second of the wall clock, so labels follow the wall clock and not a
frame count (they agree when the rate is a whole number). The zone's offset at the start holds for
the whole take (a daylight-saving change during a take is not followed). The take's own time
(``take_timecode``) counts from 00:00:00:00 at its first frame.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TakeClock", "take_clock", "smpte", "DAY_S"]

DAY_S = 86400.0


def smpte(seconds: float, fps: int) -> str:
    """``HH:MM:SS:FF`` of ``seconds`` (s, >= 0; wrapped at 24 h) at ``fps`` whole frames per second."""
    seconds = float(seconds) % DAY_S
    whole = math.floor(seconds + 1e-9)
    ff = min(fps - 1, int(math.floor((seconds - whole) * fps + 1e-6)))
    return f"{whole // 3600:02d}:{whole // 60 % 60:02d}:{whole % 60:02d}:{max(ff, 0):02d}"


@dataclass(frozen=True)
class TakeClock:
    """The wall clock of a file's frames.

    Attributes
    ----------
    start_unix_s : float
        Wall-clock time of time 0 of the frames (s since 1970-01-01 UTC).
    rate_hz : float
        The frames' rate, Hz.
    utc_offset_s : float
        The local time zone's offset from UTC at the start, s (0: UTC).
    """

    start_unix_s: float
    rate_hz: float
    utc_offset_s: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.start_unix_s) and math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"a take clock needs a finite start and a rate > 0 Hz, got {self}")

    @property
    def fps(self) -> int:
        """Whole frames per second of the timecode (the rate rounded, at least 1)."""
        return max(1, int(round(self.rate_hz)))

    def shifted(self, t_s: float) -> TakeClock:
        """The clock whose time 0 is this clock's ``t_s`` (s)."""
        return TakeClock(self.start_unix_s + float(t_s), self.rate_hz, self.utc_offset_s)

    def iso(self, t_s: float = 0.0) -> str:
        """Wall-clock time ``t_s`` (s) after time 0, ISO 8601 in local time with its offset, ms."""
        zone = dt.timezone(dt.timedelta(seconds=self.utc_offset_s))
        d = dt.datetime.fromtimestamp(self.start_unix_s + t_s, tz=dt.timezone.utc).astimezone(zone)
        return d.isoformat(timespec="milliseconds")

    def iso_utc(self, t_s: float = 0.0) -> str:
        d = dt.datetime.fromtimestamp(self.start_unix_s + t_s, tz=dt.timezone.utc)
        return d.isoformat(timespec="milliseconds").replace("+00:00", "Z")

    def timecode(self, t_s: float = 0.0) -> str:
        """Time-of-day timecode (local) of the frame ``t_s`` (s) after time 0."""
        return smpte(self.start_unix_s + self.utc_offset_s + t_s, self.fps)

    def _fields(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hours, minutes, seconds and frames (int arrays) of :meth:`timecode` of every time of ``t_s``."""
        tod = np.mod(self.start_unix_s + self.utc_offset_s + np.asarray(t_s, dtype=float), DAY_S)
        whole = np.floor(tod + 1e-9)
        ff = np.clip(np.floor((tod - whole) * self.fps + 1e-6), 0, self.fps - 1).astype(int)
        w = whole.astype(int)
        return w // 3600, w // 60 % 60, w % 60, ff

    def timecodes(self, t_s: np.ndarray) -> list[str]:
        """:meth:`timecode` of every time of ``t_s`` (s after time 0), vectorised."""
        h, m, s, ff = (v.tolist() for v in self._fields(t_s))
        return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}" for a, b, c, d in zip(h, m, s, ff)]

    def timecode_text(self, t_s: np.ndarray) -> np.ndarray:
        """:meth:`timecodes` as ASCII, ``(n, 11)`` uint8, a ``HH:MM:SS:FF`` a row, made by numpy;
        ValueError above 100 fps (``FF`` has three digits then: :meth:`timecodes`)."""
        if self.fps > 100:
            raise ValueError(f"timecode_text writes two digits of frames, up to 100 fps, not {self.fps}")
        fields = self._fields(t_s)
        out = np.empty((len(fields[0]), 11), np.uint8)
        out[:, 2::3] = ord(":")
        for col, v in zip((0, 3, 6, 9), fields):  # every field below 100 (hours: 0 .. 24)
            out[:, col] = 48 + v // 10
            out[:, col + 1] = 48 + v % 10
        return out

    def take_timecode(self, t_s: float) -> str:
        """The take's own timecode ``t_s`` (s) after its first frame (00:00:00:00 there)."""
        return smpte(max(0.0, float(t_s)), self.fps)

    def to_dict(self, duration_s: float | None = None) -> dict:
        """The clock as exported: ISO starts (local, UTC), unix start, rate, fps, the start's
        timecode, and with ``duration_s`` (s) the last frame's and the take's length as timecode."""
        d = {
            "start": self.iso(),
            "start_utc": self.iso_utc(),
            "start_unix_s": round(self.start_unix_s, 6),
            "rate_hz": float(self.rate_hz),
            "fps": self.fps,
            "drop_frame": False,
            "start_timecode": self.timecode(),
            "timecode_kind": "time of day, local time zone, non-drop",
        }
        if duration_s is not None and math.isfinite(duration_s):
            d["duration_s"] = round(float(duration_s), 6)
            d["end_timecode"] = self.timecode(duration_s)
            d["duration_timecode"] = self.take_timecode(duration_s)
        return d


def take_clock(meta: dict, rate_hz: float, *, first_frame_s: float = 0.0) -> TakeClock | None:
    """The clock of a session's frames at ``rate_hz`` whose time ``first_frame_s`` (s) is the
    recording's start (``meta["started"]``, see the module docstring); None without a start."""
    started = meta.get("started")
    try:
        started = float(started)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(started) or not (math.isfinite(rate_hz) and rate_hz > 0):
        return None
    offset = dt.datetime.fromtimestamp(started, tz=dt.timezone.utc).astimezone().utcoffset()
    return TakeClock(
        started - float(first_frame_s), float(rate_hz), offset.total_seconds() if offset else 0.0
    )
