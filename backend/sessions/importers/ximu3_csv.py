"""x-IMU3 logged CSV folders (x-io Technologies' x-IMU3 GUI "Data Logger").

One folder per device, named ``<device name> <serial> (<interface>)``, holding ``Inertial.csv``
(``Timestamp (us)``, ``Gyroscope X/Y/Z (deg/s)``, ``Accelerometer X/Y/Z (g)``),
``Magnetometer.csv`` (``X/Y/Z (a.u.)``), and optionally ``Battery.csv``, ``Temperature.csv``,
``Quaternion.csv``, ``Command.json`` (the device's name, serial and the log's start time).
PATH is one such folder or a folder of them.

Units (to SI, the table the live x-IMU3 source uses too, :mod:`backend.protocol.ximu3_units`):
deg/s -> rad/s (x pi/180); g -> m/s^2 (x 9.80665, specific force as imucap's nodes measure it);
magnetometer a.u. -> uT (x :data:`~backend.protocol.ximu3_units.UT_PER_AU`); V, degC as they are.

Clocks: each device's ``Timestamp (us)`` is its own clock (microseconds since it powered up),
so the devices' clocks cannot be compared directly. The Data Logger starts every device's log
at the same moment, so each device's first sample (in any of its files) is taken as the
session's start: ``t = (Timestamp - first Timestamp of that device) / 1e6`` s. The devices
are then aligned to within a sample period plus their network latency.

``Quaternion.csv`` (the device's own fusion) is not used: imucap fuses the inertial and
magnetometer data itself, so an imported session calibrates and reprocesses like any other.
``HighGAccelerometer.csv`` and ``Rssi.csv`` are not used either (the session says so).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np

from backend.protocol.ximu3_units import ACCEL, GYRO, MAG, UNITS_NOTE, UT_PER_AU
from backend.sessions.importers.recording import ImportedNode, ImportedRecording, ImportFailed
from fusion.skeleton.sensor_names import segment_from_name

__all__ = ["UT_PER_AU", "FORMAT", "is_device_folder", "device_folders", "read_ximu3"]

FORMAT = "ximu3-csv"
FOLDER_NAME = re.compile(r"^(?P<name>.*?) (?P<serial>[0-9A-Fa-f]{8}) \((?P<interface>[^)]*)\)$")

FILES = {
    "Inertial.csv": (("Gyroscope", GYRO), ("Accelerometer", ACCEL)),
    "Magnetometer.csv": (("", MAG),),
    "Battery.csv": None,
    "Temperature.csv": None,
}
UNUSED = ("Quaternion.csv", "HighGAccelerometer.csv", "Rssi.csv", "EulerAngles.csv", "LinearAcceleration.csv")
COLUMN = re.compile(r"^(?P<stem>.*?)\s*\((?P<unit>[^)]*)\)$")


def is_device_folder(path: Path) -> bool:
    return path.is_dir() and (path / "Inertial.csv").is_file()


def device_folders(path: Path) -> list[Path]:
    """The device folders at ``path`` (itself, or its sub-folders that hold an ``Inertial.csv``)."""
    if is_device_folder(path):
        return [path]
    return sorted(p for p in path.iterdir() if is_device_folder(p)) if path.is_dir() else []


def _read_table(path: Path) -> tuple[list[str], np.ndarray]:
    """Header and float rows of one CSV; ImportFailed naming the file and line for any problem."""
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise ImportFailed(f"cannot read {path}: {exc.strerror or exc}") from None
    rows = []
    with f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ImportFailed(f"{path}, line 1: the file is empty; expected a header row") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise ImportFailed(f"{path}, line 1: not a CSV file ({exc})") from None
        if not header or header[0] != "Timestamp (us)":
            raise ImportFailed(
                f"{path}, line 1: bad header: the first column is {header[0] if header else ''!r}, "
                "expected 'Timestamp (us)' (an x-IMU3 Data Logger file)"
            )
        try:
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise ImportFailed(
                        f"{path}, line {line}: {len(row)} fields, the header has {len(header)}"
                    )
                try:
                    values = [float(c) for c in row]
                except ValueError:
                    bad = next(c for c in row if not _is_float(c))
                    raise ImportFailed(f"{path}, line {line}: {bad!r} is not a number") from None
                if not all(math.isfinite(v) for v in values):
                    raise ImportFailed(f"{path}, line {line}: a value is not finite")
                if rows and values[0] <= rows[-1][0]:
                    raise ImportFailed(
                        f"{path}, line {line}: the timestamp {row[0].strip()} does not increase "
                        f"(the line before has {rows[-1][0]:.0f}); the file is not in time order"
                    )
                rows.append(values)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise ImportFailed(f"{path}, line {reader.line_num}: malformed CSV ({exc})") from None
    return header, np.asarray(rows, float).reshape(-1, len(header))


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _vector(path: Path, header: list[str], data: np.ndarray, stem: str, units: dict) -> np.ndarray:
    """The X/Y/Z columns of ``stem`` in SI; ImportFailed for a missing column or mixed/unknown units."""
    found = []
    for axis in "XYZ":
        want = f"{stem} {axis}".strip()
        hit = [
            (i, m["unit"])
            for i, h in enumerate(header)
            if (m := COLUMN.match(h)) and m["stem"].strip() == want
        ]
        if not hit:
            raise ImportFailed(
                f"{path}, line 1: bad header: no column {want!r} (<{want} (unit)>); the header is "
                f"{','.join(header)}"
            )
        found.append(hit[0])
    unit_set = {u for _, u in found}
    if len(unit_set) > 1:
        raise ImportFailed(
            f"{path}, line 1: mixed units in the {stem or 'X/Y/Z'} columns ({', '.join(sorted(unit_set))}); "
            "all three axes must be in one unit"
        )
    unit = unit_set.pop()
    if unit not in units:
        raise ImportFailed(
            f"{path}, line 1: unknown unit {unit!r} for {stem or 'the magnetometer'}; expected one of "
            f"{', '.join(units)}"
        )
    return data[:, [i for i, _ in found]] * units[unit]


def _device_name(folder: Path) -> str:
    cmd = folder / "Command.json"
    if cmd.is_file():
        try:
            for entry in json.loads(cmd.read_text(encoding="utf-8")):
                ping = entry.get("ping") if isinstance(entry, dict) else None
                if isinstance(ping, dict) and isinstance(ping.get("name"), str):
                    return ping["name"]
        except (OSError, ValueError, AttributeError, TypeError):
            pass  # the folder's name says it too
    m = FOLDER_NAME.match(folder.name)
    return m["name"] if m else folder.name


def _column(path: Path, header: list[str], data: np.ndarray, name: str) -> np.ndarray:
    if name not in header:
        raise ImportFailed(
            f"{path}, line 1: bad header: no column {name!r}; the header is {','.join(header)}"
        )
    return data[:, header.index(name)]


def _read_device(folder: Path, segment_map: dict[str, str]) -> tuple[ImportedNode, float, list[str]]:
    """One device: its node (times still on its own clock, s) and its first timestamp (s)."""
    name = _device_name(folder)
    segment = segment_map.get(name) or segment_map.get(folder.name) or segment_from_name(name)
    if segment is None:
        raise ImportFailed(
            f"{folder}: the device name {name!r} names no body segment; rename the device (e.g. "
            "'Left Upper Leg') or give --map SEGMENTS.json ({\"" + name + '": "thigh_l", ...})'
        )
    ip = folder / "Inertial.csv"
    header, inertial = _read_table(ip)
    if len(inertial) < 2:
        raise ImportFailed(f"{ip}: {len(inertial)} data line(s); at least 2 are needed")
    gyr = _vector(ip, header, inertial, "Gyroscope", GYRO)
    acc = _vector(ip, header, inertial, "Accelerometer", ACCEL)
    t = inertial[:, 0] * 1e-6
    firsts = [t[0]]
    node = ImportedNode(name, segment, t, gyr, acc)
    mp = folder / "Magnetometer.csv"
    if mp.is_file():
        header, m = _read_table(mp)
        if len(m):
            node.mag = _vector(mp, header, m, "", MAG)
            node.t_mag = m[:, 0] * 1e-6
            firsts.append(node.t_mag[0])
    for fname, col, attr in (
        ("Battery.csv", "Voltage (V)", "battery"),
        ("Temperature.csv", "Temperature (degC)", "temperature"),
    ):
        p = folder / fname
        if p.is_file():
            header, d = _read_table(p)
            if len(d):
                setattr(node, attr, np.column_stack([d[:, 0] * 1e-6, _column(p, header, d, col)]))
    unused = [f for f in UNUSED if (folder / f).is_file()]
    return node, min(firsts), unused


def read_ximu3(path: Path, segment_map: dict[str, str] | None = None) -> ImportedRecording:
    """Every device folder at ``path`` as one recording (see the module docstring for the rules)."""
    folders = device_folders(path)
    if not folders:
        raise ImportFailed(
            f"{path}: no x-IMU3 device folder (a folder with an Inertial.csv, named "
            "'<name> <serial> (<interface>)'); give one device's folder or the folder holding them"
        )
    nodes, unused = [], set()
    for folder in folders:
        node, first, skipped = _read_device(folder, segment_map or {})
        # the device's own clock -> s from the session start (its first sample)
        node.t = node.t - first
        if node.t_mag is not None:
            node.t_mag = node.t_mag - first
        for attr in ("battery", "temperature"):
            rows = getattr(node, attr)
            if rows is not None:
                rows[:, 0] -= first
                setattr(node, attr, rows[rows[:, 0] >= 0])
        nodes.append(node)
        unused.update(skipped)
    notes = {
        "units": dict(UNITS_NOTE),
        "clock": "each device's first sample is the session start (the Data Logger starts all devices together)",
        "devices": [n.label for n in nodes],
        "not_used": sorted(unused),
    }
    return ImportedRecording(FORMAT, str(path), nodes, notes)
