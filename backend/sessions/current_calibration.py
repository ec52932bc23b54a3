"""``calibration_current.json`` in the sessions folder: the calibrations in force, kept over a restart.

It holds the default calibration (or null) with where it came from (``source``) and every
actor's own (``actors``: gateway id -> ``{"source", "calibration"}``). A file from before
calibrations were per actor has no ``actors``: the default only.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from backend.sessions.store import write_json_atomic
from fusion.calibration.result import CalibrationResult

__all__ = [
    "CURRENT_CALIBRATION",
    "load_current_calibration",
    "load_calibration_times",
    "save_current_calibration",
]

log = logging.getLogger("imucap.server")

CURRENT_CALIBRATION = "calibration_current.json"


def save_current_calibration(
    root: Path,
    default: CalibrationResult | None,
    source: str | None,
    actors: dict[int, CalibrationResult],
    actor_sources: dict[int, str | None],
    made_at: dict[int | None, float] | None = None,
) -> None:
    """Write the calibrations in force to ``root / calibration_current.json`` (atomically).

    Parameters
    ----------
    root : Path
        The sessions folder.
    default : CalibrationResult or None
        The default calibration (every actor without one of its own).
    source : str or None
        Where the default came from.
    actors : dict
        Gateway id -> that actor's own calibration.
    actor_sources : dict
        Gateway id -> where its own came from (missing ids: null).
    made_at : dict, optional
        Gateway id (None: the default) -> when that calibration was made, host ``time.time()``
        s (missing: null, not known).
    """
    made_at = made_at or {}
    write_json_atomic(
        root / CURRENT_CALIBRATION,
        {
            "source": source,
            "made_at": made_at.get(None),
            "calibration": None if default is None else default.to_dict(),
            "actors": {
                str(a): {
                    "source": actor_sources.get(a),
                    "made_at": made_at.get(a),
                    "calibration": c.to_dict(),
                }
                for a, c in sorted(actors.items())
            },
        },
    )


def load_current_calibration(
    root: Path,
) -> tuple[CalibrationResult | None, str | None, dict[int, tuple[CalibrationResult, str]]]:
    """``(default, its source, {gateway id: (own calibration, its source)})`` from
    ``root / calibration_current.json``; nothing (``None, None, {}``) if it is missing or
    unreadable (logged)."""
    p = root / CURRENT_CALIBRATION
    if not p.is_file():
        return None, None, {}
    try:
        d = json.loads(p.read_text())
        cal = None if d["calibration"] is None else CalibrationResult.from_dict(d["calibration"])
        actors = {
            int(a): (CalibrationResult.from_dict(e["calibration"]), e.get("source") or "saved")
            for a, e in d.get("actors", {}).items()
        }
        return cal, d.get("source") or ("saved" if cal is not None else None), actors
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return None, None, {}


def load_calibration_times(root: Path) -> dict[int | None, float]:
    """When the calibrations of ``root / calibration_current.json`` were made: gateway id (None:
    the default) -> host ``time.time()``, s; those not known (files from before the time was
    kept) are missing, and so is everything of a missing or unreadable file."""
    try:
        d = json.loads((root / CURRENT_CALIBRATION).read_text())
        entries = [(None, d)] + [(int(a), e) for a, e in d.get("actors", {}).items()]
        return {a: float(e["made_at"]) for a, e in entries if isinstance(e.get("made_at"), (int, float))}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}
