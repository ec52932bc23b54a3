import csv

import numpy as np
import pytest

from backend.cli import main
from fusion.math import quaternion as quat
from tests.backend.cli_helpers import fuse_rejects
from tests.fusion.synthetic import signals_from_rates, smooth_random_rates

RATE = 100.0
HEADER = "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z"


def write_input(path, T=500, mag=True, extra=False):
    rng = np.random.default_rng(0)
    q, gyr, acc, m = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE), RATE)
    t = np.arange(T) / RATE
    cols = [t, *gyr.T, *acc.T] + ([*m.T] if mag else [])
    header = HEADER if mag else ",".join(HEADER.split(",")[:7])
    if extra:
        header += ",temperature"
        cols.append(np.full(T, 25.0))
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.17g")
    return q


@pytest.mark.parametrize("method", ["imucap", "paper", "cf", "gyro"])
def test_fuse_writes_quaternions(tmp_path, method, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    q_true = write_input(src, extra=True)
    assert main(["fuse", str(src), "-o", str(out), "--method", method]) == 0
    with open(out) as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "qw", "qx", "qy", "qz"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (500, 5)
    err = np.rad2deg(quat.angle_between(data[:, 1:], q_true))
    assert err[20:].max() < 1.0


def test_fuse_without_magnetometer(tmp_path):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_input(src, mag=False)
    assert main(["fuse", str(src), "-o", str(out)]) == 0
    assert out.exists()


BAD = {
    "missing column": ("t,gyr_x,gyr_y,acc_x,acc_y,acc_z\n0,0,0,0,0,9.8\n", "gyr_z"),
    "non-numeric": (HEADER + "\n0,0,0,0,0,0,9.8,1,2,3\n0.01,0,zero,0,0,0,9.8,1,2,3\n", "row 3, column gyr_y"),
    "NaN": (HEADER + "\n0,0,0,0,0,0,9.8,1,2,3\n0.01,0,0,0,0,0,nan,1,2,3\n", "row 3, column acc_z"),
    "time not increasing": (
        HEADER + "\n0,0,0,0,0,0,9.8,1,2,3\n0.01,0,0,0,0,0,9.8,1,2,3\n0.01,0,0,0,0,0,9.8,1,2,3\n",
        "row 4, column t",
    ),
    "empty file": ("", "empty"),
    "header only": (HEADER + "\n", "at least 2"),
    "partial magnetometer": ("t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,mag_x\n0,0,0,0,0,0,9.8,1\n", "mag_y"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_fuse_bad_input(tmp_path, capsys, case):
    text, needle = BAD[case]
    assert needle in fuse_rejects(tmp_path, capsys, text)
    assert not list(tmp_path.glob(".out.csv*"))


def test_fuse_unknown_method_and_missing_file(tmp_path, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_input(src)
    assert main(["fuse", str(src), "-o", str(out), "--method", "magic"]) == 2
    assert "unknown method 'magic'" in capsys.readouterr().err
    assert main(["fuse", str(tmp_path / "nope.csv"), "-o", str(out)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert not out.exists()


def test_fuse_offline(tmp_path, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    q_true = write_input(src)
    assert main(["fuse", str(src), "-o", str(out), "--offline"]) == 0
    with open(out) as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "qw", "qx", "qy", "qz"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (500, 5)
    assert np.rad2deg(quat.angle_between(data[:, 1:], q_true)).max() < 1.0
    assert main(["fuse", str(src), "-o", str(out), "--offline", "--method", "cf"]) == 2
    assert "--offline" in capsys.readouterr().err
