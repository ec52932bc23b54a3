"""``imucap fuse --position``: output columns, and bad input (exit 2, a message, no output file)."""

import sys
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main
from tests.backend.cli_helpers import fuse_rejects
from tests.fusion.synthetic_gait import walk

HEADER = "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z"


def write_walk(path: Path, n_strides=3, mag=False) -> None:
    g = walk(n_strides, still_s=0.6)
    cols = [g.t, *g.gyr.T, *g.acc.T]
    header = HEADER
    if mag:
        cols += [np.full(len(g.t), 20.0), np.zeros(len(g.t)), np.full(len(g.t), -40.0)]
        header += ",mag_x,mag_y,mag_z"
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=header, comments="", fmt="%.10g")


def read_out(path: Path):
    header = path.read_text().splitlines()[0].split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1)


@pytest.mark.parametrize("method", ["imucap", "paper", "integrate"])
def test_position_columns(tmp_path, method):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_walk(src)
    assert main(["fuse", str(src), "-o", str(out), "--position", "--method", method]) == 0
    header, data = read_out(out)
    assert header == ["t", "qw", "qx", "qy", "qz", "px", "py", "pz", "stance"]
    assert data.shape[1] == 9
    np.testing.assert_allclose(data[0, 5:8], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(data[:, 1:5], axis=1), 1.0, atol=1e-9)
    assert set(np.unique(data[:, 8])) <= {0.0, 1.0}
    dist = np.linalg.norm(data[-1, 5:7])  # 3 strides of 1.2 m on a gentle curve
    assert 3.0 < dist < 4.0


def test_position_default_method_and_mag(tmp_path):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_walk(src, mag=True)
    assert main(["fuse", str(src), "-o", str(out), "--position"]) == 0
    _, data = read_out(out)
    assert data[:, 8].mean() > 0.3


BAD = {
    "missing_column": ("t,gyr_x,gyr_y,gyr_z,acc_x,acc_y\n0,0,0,0,0,0\n0.01,0,0,0,0,0\n", "acc_z"),
    "non_numeric": (HEADER + "\n0,0,0,0,0,0,9.8\n0.01,0,abc,0,0,0,9.8\n", "row 3, column gyr_y"),
    "nan": (HEADER + "\n0,0,0,0,0,0,9.8\n0.01,0,0,0,0,nan,9.8\n", "row 3, column acc_y"),
    "time_not_increasing": (
        HEADER + "\n0,0,0,0,0,0,9.8\n0.01,0,0,0,0,0,9.8\n0.01,0,0,0,0,0,9.8\n",
        "row 4, column t",
    ),
    "empty_file": ("", "empty"),
    "header_only": (HEADER + "\n", "data row"),
    "zero_accel": (HEADER + "\n0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0\n", "accelerometer"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_position_bad_input(tmp_path, capsys, case):
    text, needle = BAD[case]
    err = fuse_rejects(tmp_path, capsys, text, "--position")
    assert "imucap fuse: error:" in err and needle in err
    assert list(tmp_path.iterdir()) == [tmp_path / "in.csv"]  # no temporary file left either


def test_position_unknown_method(tmp_path, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_walk(src, n_strides=1)
    assert main(["fuse", str(src), "-o", str(out), "--position", "--method", "cf"]) == 2
    err = capsys.readouterr().err
    assert "unknown displacement method 'cf'" in err and "imucap" in err
    assert not out.exists()


@pytest.mark.parametrize("method", ["imucap", "paper"])
def test_offline_position_smooths_the_filter(tmp_path, method):
    """imucap HD position: same columns; the smoothed path ends where the filter's does and
    differs from it before (the whole recording is used)."""
    src, causal, smoothed = tmp_path / "in.csv", tmp_path / "causal.csv", tmp_path / "smoothed.csv"
    write_walk(src, n_strides=4, mag=True)
    base = ["fuse", str(src), "--position", "--method", method]
    assert main([*base, "-o", str(causal)]) == 0
    assert main([*base, "-o", str(smoothed), "--offline"]) == 0
    header, hd = read_out(smoothed)
    _, fw = read_out(causal)
    assert header == ["t", "qw", "qx", "qy", "qz", "px", "py", "pz", "stance"]
    assert hd.shape == fw.shape
    np.testing.assert_array_equal(hd[:, 0], fw[:, 0])
    np.testing.assert_allclose(hd[0, 5:8], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(hd[:, 1:5], axis=1), 1.0, atol=1e-9)
    assert 4.3 < np.linalg.norm(hd[-1, 5:7]) < 5.3  # 4 strides of 1.2 m on a gentle curve
    assert np.abs(hd[:, 5:8] - fw[:, 5:8]).max() > 1e-3
    assert set(np.unique(hd[:, 8])) <= {0.0, 1.0} and 0.3 < hd[:, 8].mean() < 0.9


def test_offline_position_refuses_integrate(tmp_path, capsys):
    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    write_walk(src, n_strides=1)
    assert main(["fuse", str(src), "-o", str(out), "--position", "--offline", "--method", "integrate"]) == 2
    assert "imucap or paper" in capsys.readouterr().err
    assert not out.exists()


def test_position_missing_input_and_output_folder(tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert main(["fuse", str(tmp_path / "nope.csv"), "-o", str(out), "--position"]) == 2
    assert "cannot read" in capsys.readouterr().err
    src = tmp_path / "in.csv"
    write_walk(src, n_strides=1)
    assert main(["fuse", str(src), "-o", str(tmp_path / "no" / "out.csv"), "--position"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()


def test_python_dash_m_reports_errors_without_traceback(tmp_path):
    import subprocess

    src, out = tmp_path / "in.csv", tmp_path / "out.csv"
    src.write_text(HEADER + "\n0,0,0,0,0,0,9.8\n0.01,0,abc,0,0,0,9.8\n")
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run(
        [sys.executable, "-m", "backend.cli", "fuse", str(src), "-o", str(out), "--position"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "row 3, column gyr_y" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
