"""``imucap import``: x-IMU3 CSV folders, imucap-format CSV folders and raw files become sessions
that list, play through ``read_samples``, and export like recorded ones; bad input is an error
naming the file and line, exit 2, and no session."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main
from backend.export.imu_csv import write_csv_atomic
from backend.export.session_files import session_file
from backend.sessions.importers import import_recording, segment_from_name
from backend.sessions.processing import read_samples
from backend.sessions.reprocess import process_session
from backend.sessions.store import SessionStore
from tests.backend.server_harness import parse_bvh

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "ximu3_sample"
DEVICE = "Right Upper Leg 64F61C2E (UDP)"


def _store(root: Path) -> SessionStore:
    s = SessionStore(root)
    s.open()
    return s


def _angle_deg(p, q):
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(p * q, axis=-1)), 0, 1)))


@pytest.mark.parametrize(
    "name, segment",
    [
        ("Right Upper Leg", "thigh_r"),
        ("Left Upper Leg", "thigh_l"),
        ("Left Foot", "foot_l"),
        ("right lower leg", "shank_r"),
        ("Pelvis", "pelvis"),
        ("Hip", "pelvis"),
        ("Head", "head"),
        ("Chest", "chest"),
        ("Left Forearm", "forearm_l"),
        ("Right Upper Arm", "upper_arm_r"),
        ("Left Hand", "hand_l"),
        ("x-IMU3 Left Thigh", "thigh_l"),
        ("thigh_l", "thigh_l"),
        ("index2_r", "index2_r"),
        ("Upper Leg", None),  # a sided part without a side
        ("Left Pelvis", None),  # an unsided part with one
        ("Left Right Foot", None),
        ("x-IMU3", None),
        ("Steering Wheel", None),
    ],
)
def test_the_device_name_decides_the_segment(name, segment):
    assert segment_from_name(name) == segment


def test_ximu3_sample_imports_lists_plays_and_exports(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    assert main(["import", str(SAMPLE), "--sessions", str(sessions), "--name", "leg"]) == 0
    assert "Right Upper Leg -> thigh_r" in capsys.readouterr().out
    store = _store(sessions)
    (meta,) = store.list()
    assert meta["name"] == "leg" and meta["state"] == "complete" and meta["kind"] == "recording"
    assert meta["imported"]["format"] == "ximu3-csv"
    assert [(n["segment"], n["rate_hz"]) for n in meta["nodes"]] == [("thigh_r", 50)]
    # the device's own samples, in SI, times from its first sample
    inertial = np.loadtxt(SAMPLE / DEVICE / "Inertial.csv", delimiter=",", skiprows=1)
    t_dev = (inertial[:, 0] - inertial[0, 0]) * 1e-6
    (ns,) = read_samples(store.raw_path(meta["id"]))[0]
    assert ns.segment == "thigh_r" and len(ns.t) == len(inertial)
    assert np.abs(ns.t - t_dev).max() < 0.5 / 50 + 1e-6  # on the 50 Hz counter grid
    assert np.abs(ns.gyr - np.radians(inertial[:, 1:4])).max() < np.radians(250) / 32768
    assert np.abs(ns.acc - inertial[:, 4:7] * 9.80665).max() < 2 * 9.80665 / 32768
    assert ns.mag_valid.sum() > 30 and 40 < np.linalg.norm(ns.mag[ns.mag_valid], axis=1).mean() < 65
    # exports: the right duration and the device's segment
    meta = {**store.get(meta["id"]), "size_bytes": store.size(meta["id"])}
    bvh = parse_bvh(session_file(store, meta["id"], meta, "bvh").data.decode())
    duration = t_dev[-1]
    assert abs((bvh["frames"] - 1) * bvh["frame_time"] - duration) < 0.03
    csv = session_file(store, meta["id"], meta, "csv").data.decode().splitlines()
    assert abs(float(csv[-1].split(",")[0]) - duration) < 0.03
    assert "thigh_r" in csv[0]
    samples = session_file(store, meta["id"], meta, "csv", table="samples").data.decode().splitlines()
    assert len(samples) == len(inertial) + 1
    store.close()


def test_devices_on_their_own_clocks_are_aligned_at_their_first_sample(tmp_path):
    src = tmp_path / "log"
    src.mkdir()
    shutil.copytree(SAMPLE / DEVICE, src / DEVICE)
    other = src / "Left Foot 0000ABCD (UDP)"
    shutil.copytree(SAMPLE / DEVICE, other)
    (other / "Command.json").unlink()  # the folder's name says the device's name too
    for f in other.glob("*.csv"):  # the same log on a clock 1234.5 s later
        lines = f.read_text().splitlines()
        shifted = [lines[0]] + [
            f"{int(x.split(',')[0]) + 1_234_500_000},{x.split(',', 1)[1]}" for x in lines[1:]
        ]
        f.write_text("\n".join(shifted) + "\n")
    store = _store(tmp_path / "s")
    meta = import_recording(store, src)
    nodes = {ns.segment: ns for ns in read_samples(store.raw_path(meta["id"]))[0]}
    assert set(nodes) == {"thigh_r", "foot_l"}
    assert np.array_equal(nodes["thigh_r"].t, nodes["foot_l"].t)
    store.close()


def _suit_csvs(folder: Path, seconds: float = 8.0):
    """The virtual suit's measured signals as one imucap-format CSV per segment; its truth."""
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    suit = VirtualSuit.from_bvh(params=SuitParams(loop=False, record_truth=True, seed=3))
    suit.generate(int(seconds * 100))
    tr = suit.truth()
    folder.mkdir()
    header = ["t", "gyr_x", "gyr_y", "gyr_z", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z"]
    for j, seg in enumerate(tr["segments"]):
        cols = [tr["t"] + 12.5] + [tr[k][:, j, a] for k in ("gyr", "acc", "mag") for a in range(3)]
        write_csv_atomic(folder / f"{seg}.csv", header, cols)
    return tr


def test_imucap_csvs_from_the_virtual_suit_match_its_truth(tmp_path):
    """Segment orientations exported from an imported session against the suit's truth.

    Uncalibrated, a segment's exported orientation is its sensor's: compared with the true
    sensor orientation. The filter itself is off the truth by a few degrees (noise, gyro bias
    that no calibration removed: 2-10 deg here, the same with the signals fused directly);
    the import may add only its int16 quantisation (< 1.5 deg after the filters' first second, when
    they start from the first sample; < 0.5 deg in the median).
    """
    from fusion.orientation import estimate_orientation

    tr = _suit_csvs(tmp_path / "csv")
    store = _store(tmp_path / "s")
    meta = import_recording(store, tmp_path / "csv")
    assert meta["imported"]["format"] == "imu-csv"
    p = process_session(store, meta["id"], store.get(meta["id"]), None)[0]
    K = len(tr["t"])
    assert abs(len(p.t) - K) <= 1
    n = min(K, len(p.t))
    settle = 300  # 3 s for the filter to converge from its first sample
    for j, seg in enumerate(tr["segments"]):
        q_imp = p.q_world_segment[:n, p.segments.index(seg)]
        q_true = tr["q_world_sensor"][:n, j]
        q_direct = estimate_orientation(tr["gyr"][:, j], tr["acc"][:, j], tr["mag"][:, j], t=tr["t"])[:n]
        err_imp = np.median(_angle_deg(q_imp, q_true)[settle:])
        err_direct = np.median(_angle_deg(q_direct, q_true)[settle:])
        assert err_imp < 12.0, seg
        assert abs(err_imp - err_direct) < 0.5, seg
        assert _angle_deg(q_imp, q_direct)[100:].max() < 1.5, seg  # after the first second
    store.close()


def test_a_raw_file_is_copied_into_a_new_session(tmp_path):
    store = _store(tmp_path / "s")
    first = import_recording(store, SAMPLE)
    raw = store.raw_path(first["id"])
    assert main(["import", str(raw), "--sessions", str(tmp_path / "s"), "--name", "copy"]) == 0
    store.rebuild()
    (copy,) = [m for m in store.list() if m["name"] == "copy"]
    assert copy["imported"]["format"] == "raw"
    assert store.raw_path(copy["id"]).read_bytes() == raw.read_bytes()
    assert copy["duration_s"] == first["duration_s"]
    assert [n["segment"] for n in copy["nodes"]] == ["thigh_r"]
    store.close()


# ---- bad input: the file and line named, exit 2, no session ------------------------------------
def _device_copy(tmp_path: Path) -> Path:
    d = tmp_path / "log" / DEVICE
    shutil.copytree(SAMPLE / DEVICE, d)
    return d


def _edit(path: Path, line: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = text
    path.write_text("\n".join(lines) + "\n")


def _rejects(tmp_path, capsys, src: Path, *options: str) -> str:
    sessions = tmp_path / "sessions"
    assert main(["import", str(src), "--sessions", str(sessions), *options]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imucap import: error: ")
    assert not [d for d in sessions.iterdir() if d.is_dir()] if sessions.exists() else True
    return err


def test_a_missing_file_is_named(tmp_path, capsys):
    err = _rejects(tmp_path, capsys, tmp_path / "nowhere")
    assert "nowhere: no such file or folder" in err
    d = _device_copy(tmp_path)
    (d / "Inertial.csv").unlink()
    assert "no x-IMU3 device folder" in _rejects(tmp_path, capsys, d, "--format", "ximu3-csv")


def test_a_bad_header_is_named(tmp_path, capsys):
    d = _device_copy(tmp_path)
    _edit(d / "Inertial.csv", 1, "Timestamp (us),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyro Z,A,B,C")
    err = _rejects(tmp_path, capsys, d.parent)
    assert "Inertial.csv, line 1: bad header" in err and "Gyroscope Z" in err


def test_non_monotonic_timestamps_are_named(tmp_path, capsys):
    d = _device_copy(tmp_path)
    _edit(d / "Inertial.csv", 11, "917418306,0,0,0,0,0,1")
    err = _rejects(tmp_path, capsys, d.parent)
    assert "Inertial.csv, line 11: the timestamp 917418306 does not increase" in err


def test_mixed_units_are_named(tmp_path, capsys):
    d = _device_copy(tmp_path)
    lines = (d / "Inertial.csv").read_text().splitlines()
    _edit(d / "Inertial.csv", 1, lines[0].replace("Gyroscope Y (deg/s)", "Gyroscope Y (rad/s)"))
    err = _rejects(tmp_path, capsys, d.parent)
    assert "Inertial.csv, line 1: mixed units in the Gyroscope columns (deg/s, rad/s)" in err


def test_a_bad_number_and_an_unknown_unit_are_named(tmp_path, capsys):
    d = _device_copy(tmp_path)
    _edit(d / "Magnetometer.csv", 5, "917613892,0.9,oops,0.4")
    assert "Magnetometer.csv, line 5: 'oops' is not a number" in _rejects(tmp_path, capsys, d.parent)
    shutil.rmtree(tmp_path / "log")
    d = _device_copy(tmp_path)
    _edit(d / "Magnetometer.csv", 1, "Timestamp (us),X (gauss),Y (gauss),Z (gauss)")
    assert "unknown unit 'gauss'" in _rejects(tmp_path, capsys, d.parent)


def test_a_device_without_a_segment_needs_a_map(tmp_path, capsys):
    src = tmp_path / "log"
    shutil.copytree(SAMPLE / DEVICE, src / "Sensor 0000ABCD (UDP)")
    (src / "Sensor 0000ABCD (UDP)" / "Command.json").unlink()
    assert "names no body segment" in _rejects(tmp_path, capsys, src)
    mapping = tmp_path / "map.json"
    mapping.write_text('{"Sensor": "shank_l"}')
    assert main(["import", str(src), "--sessions", str(tmp_path / "sessions"), "--map", str(mapping)]) == 0
    store = _store(tmp_path / "sessions")
    assert [n["segment"] for n in store.list()[0]["nodes"]] == ["shank_l"]
    store.close()
    mapping.write_text('{"Sensor": "tail"}')
    assert "maps to 'tail', not a segment" in _rejects(tmp_path / "x", capsys, src, "--map", str(mapping))


def test_bad_imu_csv_rows_are_named(tmp_path, capsys):
    src = tmp_path / "csv"
    src.mkdir()
    good = "t,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z\n" + "".join(
        f"{k / 100},0,0,0,0,0,9.8\n" for k in range(50)
    )
    (src / "foot_l.csv").write_text(good)
    (src / "foot_r.csv").write_text(good.replace("0.2,0,0,0", "0.1,0,0,0"))
    err = _rejects(tmp_path, capsys, src)
    assert "foot_r.csv" in err and "row 22, column t" in err and "does not increase" in err
    (src / "foot_r.csv").write_text(good)
    (src / "mystery.csv").write_text(good)
    assert "mystery.csv: no segment for this file" in _rejects(tmp_path, capsys, src)
    (src / "segments.json").write_text('{"mystery.csv": "pelvis"}')
    assert main(["import", str(src), "--sessions", str(tmp_path / "ok")]) == 0
