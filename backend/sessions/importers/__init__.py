"""Recordings from elsewhere imported as sessions (``imucap import``, ``POST /api/sessions/import``).

Formats (:data:`FORMATS`): ``ximu3-csv`` (x-IMU3 Data Logger folders,
:mod:`~backend.sessions.importers.ximu3_csv`), ``imu-csv`` (per-node CSV files in the
``imucap fuse`` format, :mod:`~backend.sessions.importers.imu_csv_folder`), ``raw`` (imucap's
own ``*.imucraw``, :mod:`~backend.sessions.importers.raw`). :func:`detect_format` tells them
apart; :func:`import_recording` reads, converts and writes the session
(:mod:`~backend.sessions.importers.writer`). Bad input raises
:class:`~backend.sessions.importers.recording.ImportFailed` naming the file and line, before
anything is written: no session is created.
"""

from __future__ import annotations

from pathlib import Path

from backend.sessions.importers import imu_csv_folder, raw, ximu3_csv
from backend.sessions.importers.recording import ImportedNode, ImportedRecording, ImportFailed
from backend.sessions.importers.segment_names import read_segment_map, segment_from_name
from backend.sessions.importers.writer import write_session
from backend.sessions.store import SessionStore

__all__ = [
    "FORMATS",
    "ImportFailed",
    "ImportedNode",
    "ImportedRecording",
    "detect_format",
    "import_recording",
    "read_segment_map",
    "segment_from_name",
]

FORMATS = (ximu3_csv.FORMAT, imu_csv_folder.FORMAT, raw.FORMAT)


def detect_format(path: Path) -> str:
    """The format of ``path``; ImportFailed if it is none of :data:`FORMATS`."""
    if not path.exists():
        raise ImportFailed(f"{path}: no such file or folder")
    if path.is_file():
        if raw.is_raw_file(path):
            return raw.FORMAT
        raise ImportFailed(f"{path}: not an imucap raw file; give a folder to import CSV recordings")
    if ximu3_csv.device_folders(path):
        return ximu3_csv.FORMAT
    if imu_csv_folder.is_imu_csv_folder(path):
        return imu_csv_folder.FORMAT
    raws = sorted(path.glob("*" + raw.SUFFIX))
    if len(raws) == 1:
        return raw.FORMAT
    raise ImportFailed(
        f"{path}: no recording found (no x-IMU3 device folder with an Inertial.csv, no CSV files with "
        f"a 't,gyr_x,...' header, no single *{raw.SUFFIX}); give --format {'|'.join(FORMATS)}"
    )


def import_recording(
    store: SessionStore,
    path: str | Path,
    *,
    fmt: str | None = None,
    name: str | None = None,
    segment_map: dict[str, str] | None = None,
) -> dict:
    """Import the recording at ``path`` as a new session of ``store``; returns its meta.

    ``fmt``: one of :data:`FORMATS` (None: :func:`detect_format`); ``name``: the session's name
    (default: the file or folder name); ``segment_map``: ``{sensor or file name: segment}``.
    """
    path = Path(path)
    if fmt is None:
        fmt = detect_format(path)
    elif fmt not in FORMATS:
        raise ImportFailed(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not path.exists():
        raise ImportFailed(f"{path}: no such file or folder")
    name = name or path.name
    if fmt == raw.FORMAT:
        if path.is_dir():
            found = sorted(path.glob("*" + raw.SUFFIX))
            if len(found) != 1:
                raise ImportFailed(f"{path}: {len(found)} *{raw.SUFFIX} files; give the file itself")
            path = found[0]
        return raw.import_raw(store, path, name)
    if fmt == ximu3_csv.FORMAT:
        rec = ximu3_csv.read_ximu3(path, segment_map)
    else:
        rec = imu_csv_folder.read_imu_csv_folder(path, segment_map)
    return write_session(store, rec, name)
