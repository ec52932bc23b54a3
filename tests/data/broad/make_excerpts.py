"""Recreate the BROAD excerpts of this folder from ../shared/data/broad (run from the repo root).

.venv/bin/python tests/data/broad/make_excerpts.py
"""

from pathlib import Path

import numpy as np
import scipy.io

ROOT = Path(__file__).resolve().parents[3]
SRC = ROOT.parent / "shared" / "data" / "broad"
TRIALS = {
    "01_undisturbed_slow_rotation_A": 100.0,
    "21_undisturbed_fast_combined": 100.0,
    "32_disturbed_attached_magnet_1cm": 110.0,
}

for name, seconds in TRIALS.items():
    d = scipy.io.loadmat(SRC / f"{name}.mat")
    rate = float(np.squeeze(d["sampling_rate"]))
    n = int(seconds * rate)
    np.savez_compressed(
        Path(__file__).parent / f"{name}.npz",
        gyr=d["imu_gyr"][:n].astype(np.float32),
        acc=d["imu_acc"][:n].astype(np.float32),
        mag=d["imu_mag"][:n].astype(np.float32),
        opt_quat=d["opt_quat"][:n].astype(np.float32),
        movement=d["movement"].ravel()[:n].astype(bool),
        sampling_rate=rate,
    )
