"""Reading and writing the IMU CSV files of ``imucap fuse``.

Input: a header row and columns ``t`` (s), ``gyr_x,gyr_y,gyr_z`` (rad/s),
``acc_x,acc_y,acc_z`` (m/s^2) and optionally ``mag_x,mag_y,mag_z`` (uT); other columns are
ignored. Every problem raises :class:`ImuCsvError` naming the row or column.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.files import atomic_write

__all__ = ["ImuCsvError", "ImuRecording", "read_imu_csv", "write_csv_atomic"]

GYR = ("gyr_x", "gyr_y", "gyr_z")
ACC = ("acc_x", "acc_y", "acc_z")
MAG = ("mag_x", "mag_y", "mag_z")


class ImuCsvError(ValueError):
    """The input CSV cannot be used; the message names the row or column."""


@dataclass(frozen=True)
class ImuRecording:
    t: np.ndarray  # (T,) s
    gyr: np.ndarray  # (T, 3) rad/s
    acc: np.ndarray  # (T, 3) m/s^2
    mag: np.ndarray | None  # (T, 3) uT or None

    @property
    def rate_hz(self) -> float:
        """Nominal rate: the inverse of the median time step."""
        return 1.0 / float(np.median(np.diff(self.t)))


def read_imu_csv(path: str | os.PathLike) -> ImuRecording:
    path = Path(path)
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise ImuCsvError(f"cannot read {path}: {exc.strerror}") from None
    with f:
        reader = csv.reader(f)
        try:
            header = next(reader)
        except StopIteration:
            raise ImuCsvError(f"{path} is empty: expected a header row with t,gyr_x,...") from None
        except csv.Error as exc:
            raise ImuCsvError(f"{path}: not a CSV file ({exc})") from None
        header = [h.strip() for h in header]
        col = {name: i for i, name in enumerate(header)}
        required = ("t",) + GYR + ACC
        missing = [c for c in required if c not in col]
        if missing:
            raise ImuCsvError(
                f"missing column(s) {', '.join(missing)}; the header must have "
                f"t,{','.join(GYR)},{','.join(ACC)} and optionally {','.join(MAG)}"
            )
        mag_present = [c for c in MAG if c in col]
        if mag_present and len(mag_present) != 3:
            absent = [c for c in MAG if c not in col]
            raise ImuCsvError(f"incomplete magnetometer: missing column(s) {', '.join(absent)}")
        names = list(required) + (list(MAG) if mag_present else [])
        idx = [col[n] for n in names]
        rows: list[list[float]] = []
        try:
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                values = []
                for name, i in zip(names, idx):
                    cell = row[i].strip() if i < len(row) else ""
                    try:
                        v = float(cell)
                    except ValueError:
                        shown = cell if cell else "an empty cell"
                        raise ImuCsvError(
                            f"row {line_no}, column {name}: {shown!r} is not a number"
                        ) from None
                    if not math.isfinite(v):
                        raise ImuCsvError(f"row {line_no}, column {name}: value is {cell} (not finite)")
                    values.append(v)
                rows.append(values)
        except csv.Error as exc:
            raise ImuCsvError(f"{path}: malformed CSV near row {reader.line_num}: {exc}") from None
    if len(rows) < 2:
        raise ImuCsvError(f"{path} has {len(rows)} data row(s); at least 2 are needed")
    data = np.asarray(rows, dtype=float)
    t = data[:, 0]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        r = int(bad[0]) + 3  # header is row 1, first data row is row 2
        raise ImuCsvError(
            f"row {r}, column t: time {t[bad[0] + 1]!r} does not increase (previous row has {t[bad[0]]!r})"
        )
    return ImuRecording(
        t=t,
        gyr=data[:, 1:4],
        acc=data[:, 4:7],
        mag=data[:, 7:10] if mag_present else None,
    )


def write_csv_atomic(path: str | os.PathLike, header: list[str], columns: list[np.ndarray]) -> None:
    """Write columns as CSV with full float precision; the file appears only when complete."""
    path = Path(path)
    data = np.column_stack([np.asarray(c, dtype=float) for c in columns])
    with atomic_write(path, newline="") as f:
        f.write(",".join(header) + "\n")
        # repr-precision floats: 17 significant digits round-trip float64 exactly
        np.savetxt(f, data, delimiter=",", fmt="%.17g")
