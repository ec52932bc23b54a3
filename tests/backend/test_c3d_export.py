"""The C3D export read back with ``ezc3d`` and with ``c3d`` (a second, independent reader): marker
names, frame count, rate, units, a joint centre at some frame, the analog channels, the events."""

from __future__ import annotations

import io

import c3d
import ezc3d
import numpy as np
import pytest

from backend.export.c3d import analog_labels, c3d_bytes, point_labels
from tests.backend.export_helpers import MARKERS, segment_ends, synthetic_processed


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    p = synthetic_processed()
    f = tmp_path_factory.mktemp("c3d") / "take.c3d"
    f.write_bytes(c3d_bytes(p, MARKERS))
    return p, f


def test_the_names_follow_the_joints():
    p = synthetic_processed(frames=3)
    names = point_labels(p)
    assert names[0] == "pelvis" and {"knee_l", "hip_r", "shoulder_l", "wrist_r", "neck"} <= set(names)
    assert {"head_end", "hand_l_end", "foot_r_end"} <= set(names) and len(set(names)) == len(names)


def test_ezc3d_reads_markers_rate_units_and_a_joint_centre(session):
    p, f = session
    c = ezc3d.c3d(str(f))
    par = c["parameters"]
    assert par["POINT"]["LABELS"]["value"] == point_labels(p)
    assert par["POINT"]["RATE"]["value"][0] == pytest.approx(p.rate_hz)
    assert par["POINT"]["UNITS"]["value"] == ["mm"]
    pts = c["data"]["points"]
    assert pts.shape[2] == len(p.t)
    k = 41
    knee = point_labels(p).index("knee_l")
    np.testing.assert_allclose(
        pts[:3, knee, k], 1000 * p.p_world_joint[k, p.segments.index("shank_l")], atol=1e-2
    )
    foot_end = point_labels(p).index("foot_r_end")
    np.testing.assert_allclose(
        pts[:3, foot_end, k], 1000 * segment_ends(p)[k, p.segments.index("foot_r")], atol=1e-2
    )
    labels, units = analog_labels(p)
    assert par["ANALOG"]["LABELS"]["value"] == labels and par["ANALOG"]["UNITS"]["value"] == units
    assert par["ANALOG"]["RATE"]["value"][0] == pytest.approx(p.rate_hz)
    an = c["data"]["analogs"][0]
    np.testing.assert_allclose(
        an[labels.index("knee_l_flexion"), k], np.degrees(p.angles["knee_l"][k, 0]), atol=1e-3
    )
    np.testing.assert_allclose(an[labels.index("chest_qx"), k], p.q_world_segment[k, 1, 1], atol=1e-6)
    ev = par["EVENT"]
    assert ev["LABELS"]["value"] == [m["label"] for m in MARKERS]
    assert ev["CONTEXTS"]["value"] == ["General"] * len(MARKERS)
    times = np.asarray(ev["TIMES"]["value"])
    np.testing.assert_allclose(60 * times[0] + times[1], [m["t_s"] for m in MARKERS], atol=1e-6)


def test_the_c3d_package_reads_the_same(session):
    p, f = session
    r = c3d.Reader(io.BytesIO(f.read_bytes()))
    assert [s.strip() for s in r.point_labels] == point_labels(p)
    assert r.point_rate == pytest.approx(p.rate_hz) and r.analog_rate == pytest.approx(p.rate_hz)
    assert r.get("POINT:UNITS").string_value.strip() == "mm"
    frames = list(r.read_frames())
    assert len(frames) == len(p.t)
    k = 17
    points, analog = frames[k][1], frames[k][2]
    elbow = point_labels(p).index("elbow_r")
    np.testing.assert_allclose(
        points[elbow, :3], 1000 * p.p_world_joint[k, p.segments.index("forearm_r")], atol=1e-2
    )
    labels, _ = analog_labels(p)
    np.testing.assert_allclose(analog[labels.index("pelvis_qw"), 0], p.q_world_segment[k, 0, 0], atol=1e-6)
    ev = r.get("EVENT:LABELS").string_array
    assert [s.strip() for s in ev] == [m["label"] for m in MARKERS]
    times = r.get("EVENT:TIMES").float_array
    np.testing.assert_allclose(60 * times[:, 0] + times[:, 1], [m["t_s"] for m in MARKERS], atol=1e-6)


def test_markers_without_a_time_are_left_out(tmp_path):
    p = synthetic_processed(frames=5)
    f = tmp_path / "t.c3d"
    f.write_bytes(c3d_bytes(p, [{"label": "no time"}, {"t_s": "x"}, {"t_s": 0.02, "label": "ok"}]))
    assert ezc3d.c3d(str(f))["parameters"]["EVENT"]["LABELS"]["value"] == ["ok"]
    f.write_bytes(c3d_bytes(p, []))
    assert "EVENT" not in ezc3d.c3d(str(f))["parameters"]
