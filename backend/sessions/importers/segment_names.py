"""The segment map a user gives (``imucap import --map SEGMENTS.json``, ``segments.json``).

A sensor's own name decides its segment where the map does not
(:func:`fusion.skeleton.sensor_names.segment_from_name`, re-exported here).
"""

from __future__ import annotations

from fusion.skeleton.segments import ALL_SEGMENTS
from fusion.skeleton.sensor_names import segment_from_name

__all__ = ["segment_from_name", "read_segment_map"]


def read_segment_map(path) -> dict[str, str]:
    """A ``{sensor name or file name: segment}`` JSON object (``--map``, ``segments.json``).

    Raises :class:`~backend.sessions.importers.recording.ImportFailed` naming the file and the
    entry for anything else."""
    import json
    from pathlib import Path

    from backend.sessions.importers.recording import ImportFailed

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ImportFailed(f"cannot read the segment map {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ImportFailed(f'{path}: not JSON ({exc}); write {{"sensor name": "segment", ...}}') from None
    if not isinstance(data, dict):
        raise ImportFailed(f'{path}: expected a JSON object {{"sensor name": "segment", ...}}')
    for key, seg in data.items():
        if seg not in ALL_SEGMENTS:
            raise ImportFailed(
                f"{path}: {key!r} maps to {seg!r}, not a segment; use one of {', '.join(ALL_SEGMENTS[:15])}, "
                "or a phalanx such as index2_l"
            )
    return {str(k): str(v) for k, v in data.items()}
