"""A folder of per-node CSV files in the ``imucap fuse`` input format
(:mod:`backend.export.imu_csv`: ``t`` s, ``gyr_*`` rad/s, ``acc_*`` m/s^2, optional ``mag_*`` uT).

Which segment each file is: ``segments.json`` in the folder (or ``--map``), ``{"file name or
stem": "segment"}``; without an entry, a file named after its segment (``thigh_l.csv``) or a
sensor name that says one (``Left Upper Leg.csv``).

Clock: the files' ``t`` columns are one clock (as ``imucap fuse`` writes them); the session
starts at the earliest ``t`` of all files.
"""

from __future__ import annotations

from pathlib import Path

from backend.export.imu_csv import ImuCsvError, read_imu_csv
from backend.sessions.importers.recording import ImportedNode, ImportedRecording, ImportFailed
from backend.sessions.importers.segment_names import read_segment_map, segment_from_name

__all__ = ["FORMAT", "MAP_NAME", "is_imu_csv_folder", "read_imu_csv_folder"]

FORMAT = "imu-csv"
MAP_NAME = "segments.json"
HEADER_START = "t,"


def _csv_files(path: Path) -> list[Path]:
    return sorted(p for p in path.glob("*.csv") if p.is_file()) if path.is_dir() else []


def is_imu_csv_folder(path: Path) -> bool:
    """A folder whose CSV files start with a ``t,`` header."""
    files = _csv_files(path)
    try:
        return bool(files) and all(
            f.open(encoding="utf-8-sig").readline().startswith(HEADER_START) for f in files
        )
    except (OSError, UnicodeDecodeError):
        return False


def read_imu_csv_folder(path: Path, segment_map: dict[str, str] | None = None) -> ImportedRecording:
    files = _csv_files(path)
    if not files:
        raise ImportFailed(f"{path}: no .csv files; give a folder of per-node CSV files (t,gyr_x,...)")
    mapping = dict(read_segment_map(path / MAP_NAME)) if (path / MAP_NAME).is_file() else {}
    mapping.update(segment_map or {})
    nodes = []
    for f in files:
        seg = mapping.get(f.name) or mapping.get(f.stem) or segment_from_name(f.stem)
        if seg is None:
            raise ImportFailed(
                f"{f}: no segment for this file; name it after its segment (thigh_l.csv) or add it to "
                f'{path / MAP_NAME} ({{"{f.name}": "thigh_l"}})'
            )
        try:
            r = read_imu_csv(f)
        except ImuCsvError as exc:
            text = str(exc)
            raise ImportFailed(text if str(f) in text else f"{f}: {text}") from None
        node = ImportedNode(f.stem, seg, r.t, r.gyr, r.acc)
        if r.mag is not None:
            node.mag, node.t_mag = r.mag, r.t.copy()
        nodes.append(node)
    t0 = min(float(n.t[0]) for n in nodes)
    for n in nodes:
        n.t = n.t - t0
        if n.t_mag is not None:
            n.t_mag = n.t_mag - t0
    notes = {
        "units": {"gyr": "rad/s", "acc": "m/s^2", "mag": "uT"},
        "clock": "the files' t columns are one clock; the session starts at the earliest t",
        "files": {n.label: n.segment for n in nodes},
        "magnetometer": all(n.mag is not None for n in nodes),
    }
    return ImportedRecording(FORMAT, str(path), nodes, notes)
