import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))  # synthetic_gait

FOOTSHOE = Path(__file__).resolve().parents[1] / "data" / "footshoe"


def load_footshoe(name: str):
    """One shipped trial: gyr (T,3) rad/s, acc (T,3) m/s^2, t (T,), gt and pyshoe (T,2) in a z-up frame."""
    d = np.load(FOOTSHOE / f"{name}.npz")
    imu = d["imu_data"].astype(float)
    mirror = np.array([1.0, -1.0])  # the VICON horizontal frame has z down (README)
    return imu[:, 3:], imu[:, :3], d["timestamps_all"], d["gt"] * mirror, d["pyshoeTrajectory"] * mirror


@pytest.fixture(scope="session")
def footshoe_slow():
    return load_footshoe("2017-11-27-11-11-24")


@pytest.fixture(scope="session")
def footshoe_fast():
    return load_footshoe("2017-12-15-18-01-18")
