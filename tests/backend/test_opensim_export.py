"""The OpenSim exports parsed back: the ``.sto`` header and ``<segment>_imu`` columns OpenSense reads,
its quaternions (the session's, turned to OpenSim's Y-up ground), the ``.mot`` joint angles in degrees;
and the ``opensim`` download's zip."""

from __future__ import annotations

import io
import zipfile

import numpy as np

from backend.export.opensim import Q_OPENSIM_WORLD, imu_segments, mot_text, sto_text
from backend.export.rig_files import rig_file
from fusion.math import quaternion as qt
from tests.backend.export_helpers import synthetic_processed


def _table(text: str) -> tuple[dict, list[str], list[list[str]]]:
    head, body = text.split("endheader\n")
    lines = head.strip().split("\n")
    header = dict(x.split("=", 1) for x in lines if "=" in x)
    rows = [r.split("\t") for r in body.strip().split("\n")]
    return header, rows[0], rows[1:]


def test_the_world_turns_z_up_to_y_up():
    # imucap up (z) is OpenSim up (y); forward (x) stays x; left (y) is OpenSim -z (z points right)
    np.testing.assert_allclose(
        qt.rotate(Q_OPENSIM_WORLD, np.eye(3)), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12
    )


def test_sto_header_columns_and_quaternions():
    p = synthetic_processed()
    header, cols, rows = _table(sto_text(p))
    assert header == {
        "DataRate": "60.000000",
        "DataType": "Quaternion",
        "version": "3",
        "OpenSimVersion": "4.5",
    }
    assert cols == ["time", *(f"{s}_imu" for s in p.segments)]  # no node named: every segment
    assert len(rows) == len(p.t)
    for k in (0, 50, len(p.t) - 1):
        assert float(rows[k][0]) == np.round(p.t[k], 6)
        for j, s in enumerate(p.segments):
            q = np.array([float(x) for x in rows[k][1 + j].split(",")])
            assert len(q) == 4
            want = qt.mul(Q_OPENSIM_WORLD, p.q_world_segment[k, j])
            assert min(np.abs(q - want).max(), np.abs(q + want).max()) < 1e-7, (s, k)
            # the pelvis' up axis is OpenSim's y where the session's is z
            if s == "pelvis":
                up = qt.rotate(p.q_world_segment[k, j], [0, 0, 1.0])
                np.testing.assert_allclose(qt.rotate(q, [0, 0, 1.0])[1], up[2], atol=1e-6)


def test_sto_has_a_column_per_measured_segment():
    p = synthetic_processed(frames=4)

    class Node:
        def __init__(self, gw, seg):
            self.gateway_id, self.segment = gw, seg

    p.nodes.extend([Node(7, "thigh_l"), Node(7, "pelvis"), Node(8, "head"), Node(7, None)])
    assert imu_segments(p) == ["pelvis", "thigh_l"]
    assert _table(sto_text(p))[1] == ["time", "pelvis_imu", "thigh_l_imu"]


def test_mot_is_the_joint_angles_in_degrees():
    p = synthetic_processed()
    header, cols, rows = _table(mot_text(p, "take"))
    assert header["inDegrees"] == "yes" and header["version"] == "1"
    assert int(header["nRows"]) == len(p.t) == len(rows)
    assert int(header["nColumns"]) == len(cols) == 1 + 3 * len(p.angles)
    assert cols[:4] == ["time", "spine_flexion", "spine_lateral_flexion_right", "spine_axial_rotation_left"]
    data = np.array(rows, float)
    i = cols.index("knee_r_flexion")
    np.testing.assert_allclose(data[:, i], np.degrees(p.angles["knee_r"][:, 0]), atol=1e-6)
    np.testing.assert_allclose(data[:, 0], p.t, atol=1e-6)


def test_the_opensim_download_is_a_zip_of_both():
    p = synthetic_processed(frames=10)
    data, name, media = rig_file(p, "opensim", "take_x", [], created=1.7e9)
    assert name == "take_x_opensim.zip" and media == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(data))
    assert z.namelist() == ["take_x_opensim/take_x_imu.sto", "take_x_opensim/take_x_angles.mot"]
    assert z.read("take_x_opensim/take_x_imu.sto").decode() == sto_text(p)
    assert rig_file(p, "opensim", "take_x", [], created=1.7e9)[0] == data  # the same bytes every time
