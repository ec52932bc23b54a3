"""Loading the BROAD trials of ../shared/data/broad (development and benchmarks only)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
BROAD_DIR = SHARED / "broad"


@dataclass(frozen=True)
class BroadTrial:
    name: str
    gyr: np.ndarray  # (T, 3) rad/s
    acc: np.ndarray  # (T, 3) m/s^2
    mag: np.ndarray  # (T, 3) uT
    q_ref: np.ndarray  # (T, 4) wxyz, NaN rows
    movement: np.ndarray  # (T,) bool
    rate_hz: float


def load_trial(path: Path) -> BroadTrial:
    d = scipy.io.loadmat(path)
    return BroadTrial(
        name=path.stem,
        gyr=np.ascontiguousarray(d["imu_gyr"], dtype=float),
        acc=np.ascontiguousarray(d["imu_acc"], dtype=float),
        mag=np.ascontiguousarray(d["imu_mag"], dtype=float),
        q_ref=np.ascontiguousarray(d["opt_quat"], dtype=float),
        movement=d["movement"].ravel().astype(bool),
        rate_hz=float(np.squeeze(d["sampling_rate"])),
    )


def load_all(folder: Path = BROAD_DIR) -> list[BroadTrial]:
    files = sorted(folder.glob("*.mat"))
    if not files:
        raise SystemExit(f"no BROAD trials found in {folder}")
    return [load_trial(f) for f in files]
