"""The live filters' state saved with a session: at its start and every few seconds while recording.

``filter_state.npz`` (written by :class:`~backend.sessions.manager.CaptureManager` when the
capture starts) lets reprocessing and playback start from the filters the live view had, so
they show the same poses; ``checkpoints/*.npz`` (each with its ``position_s``, s from the start)
let a playback seek anywhere and still match.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from backend.sessions.manager import CHECKPOINT_DIR, FILTER_STATE_NAME

__all__ = ["load_filter_state", "load_checkpoints"]


def load_filter_state(folder: Path) -> dict | None:
    """The filter state saved when the session in ``folder`` started (name -> array); None if
    absent or unreadable."""
    p = folder / FILTER_STATE_NAME
    if not p.is_file():
        return None
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None


def load_checkpoints(folder: Path) -> list[tuple[float, dict]]:
    """``[(position_s, filter state)]`` saved while recording, oldest first (position: s from the
    start); unreadable checkpoints are skipped."""
    d = folder / CHECKPOINT_DIR
    out = []
    for f in sorted(d.glob("*.npz")) if d.is_dir() else []:
        try:
            with np.load(f) as z:
                st = {k: z[k] for k in z.files}
            out.append((float(st.pop("position_s")), st))
        except (OSError, ValueError, KeyError):
            continue
    return out
