"""The take's timecode in its exports, read back: the JSON's start (ISO and HH:MM:SS:FF), the
frames CSV's t_unix_s and timecode columns, the C3D's TIMECODE group (ezc3d) and the glb's asset
extras (pygltflib), for a virtual take written with a known wall-clock start."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import zipfile

import ezc3d
import numpy as np
import pygltflib as gl
import pytest

from backend.export.session_files import session_file
from backend.export.timecode import TakeClock, smpte
from backend.sessions.store import SessionStore
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.skeleton.segments import BODY_SEGMENTS

START = 1798111845.25  # a wall-clock start (s since 1970 UTC) with a fraction of a second


def _tod_code(unix_s: float, fps: int) -> str:
    """The local time-of-day timecode of ``unix_s``, worked out from the datetime module."""
    d = dt.datetime.fromtimestamp(unix_s, tz=dt.timezone.utc).astimezone()
    frac = unix_s - math.floor(unix_s)
    return f"{d.hour:02d}:{d.minute:02d}:{d.second:02d}:{int(frac * fps + 1e-6):02d}"


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    folder = tmp_path_factory.mktemp("timecode")
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=5), segments=BODY_SEGMENTS[:6])
    meta = write_session(folder, suit, seconds=2.0, name="tc", start_time=START)
    store = SessionStore(folder)
    store.open()
    files = {f: session_file(store, meta["id"], meta, f).data for f in ("json", "csv", "c3d", "glb", "zip")}
    store.close()
    return meta, files, folder


def test_smpte_labels():
    assert smpte(0.0, 100) == "00:00:00:00"
    assert smpte(3661.5, 100) == "01:01:01:50"
    assert smpte(3661.999, 30) == "01:01:01:29"
    assert smpte(86400.0 + 12.04, 25) == "00:00:12:01"  # wraps at 24 h
    c = TakeClock(START, 100.0)
    assert c.timecodes([0.0, 0.01, 0.75]) == [c.timecode(0.0), c.timecode(0.01), c.timecode(0.75)]
    assert c.take_timecode(62.5) == "00:01:02:50"
    t = np.r_[np.arange(0.0, 3.0, 0.01), 86400.0 - START % 86400.0 + np.arange(-0.05, 0.05, 0.001)]
    for rate, offset in ((100.0, 0.0), (99.7, 3600.0), (59.94, -18000.0), (25.0, 19800.0), (24.0, -1.5)):
        c = TakeClock(START, rate, offset)
        text = c.timecode_text(t)  # numpy's bytes, the labels' text (midnight's wrap included)
        assert [bytes(r).decode() for r in text] == c.timecodes(t)
    with pytest.raises(ValueError, match="100 fps"):
        TakeClock(START, 120.0).timecode_text(t)
    with pytest.raises(ValueError, match="rate"):
        TakeClock(START, 0.0)


def test_json_carries_the_start(take):
    meta, files, _ = take
    tc = json.loads(files["json"])["timecode"]
    assert tc["start_unix_s"] == pytest.approx(START) and tc["fps"] == 100 and tc["drop_frame"] is False
    assert dt.datetime.fromisoformat(tc["start"]).timestamp() == pytest.approx(START, abs=1e-3)
    assert tc["start_utc"].endswith("Z")
    assert dt.datetime.fromisoformat(tc["start_utc"].replace("Z", "+00:00")).timestamp() == pytest.approx(
        START
    )
    assert tc["start_timecode"] == _tod_code(START, 100)
    assert tc["start_timecode"].endswith(":25")  # 0.25 s into its second at 100 fps
    assert tc["duration_timecode"] == smpte(meta["duration_s"], 100)


def test_csv_columns_follow_the_wall_clock(take):
    _, files, _ = take
    rows = list(csv.reader(io.StringIO(files["csv"].decode())))
    head = rows[0]
    assert head[-2:] == ["t_unix_s", "timecode"]
    t, wall, code = head.index("t"), head.index("t_unix_s"), head.index("timecode")
    first, later = rows[1], rows[51]
    assert float(first[t]) == 0.0 and float(first[wall]) == pytest.approx(START, abs=1e-3)
    assert first[code] == _tod_code(START, 100)
    assert float(later[wall]) - float(first[wall]) == pytest.approx(float(later[t]), abs=1e-3)
    assert later[code] == _tod_code(float(later[wall]), 100)


def test_c3d_timecode_group(take):
    _, files, folder = take
    f = folder / "take.c3d"
    f.write_bytes(files["c3d"])
    par = ezc3d.c3d(str(f))["parameters"]
    rate = par["POINT"]["RATE"]["value"][0]
    tc = par["TIMECODE"]
    start = tc["START"]["value"][0]
    assert tc["DROP_FRAMES"]["value"][0] == 0 and tc["SUBFRAMESPERFRAME"]["value"][0] == 1
    assert tc["RATE"]["value"][0] == round(rate) == 100
    assert [int(x) for x in tc["START_HMSF"]["value"]] == [int(x) for x in start.split(":")]
    # the processed frames start at most a datagram batch before the take's start
    first = dt.datetime.fromisoformat(tc["START_ISO"]["value"][0]).timestamp()
    assert START - 0.2 <= first <= START + 1e-3
    assert start == _tod_code(first, 100)


def test_glb_asset_extras(take):
    _, files, _ = take
    g = gl.GLTF2.load_from_bytes(files["glb"])
    tc = g.asset.extras["timecode"]
    assert START - 0.2 <= tc["start_unix_s"] <= START + 1e-3
    assert tc["start_timecode"] == _tod_code(tc["start_unix_s"], 100)
    assert tc["end_timecode"] == _tod_code(tc["start_unix_s"] + tc["duration_s"], 100)


def test_zip_readme_states_the_start(take):
    _, files, _ = take
    z = zipfile.ZipFile(io.BytesIO(files["zip"]))
    readme = z.read(next(n for n in z.namelist() if n.endswith("README.txt"))).decode()
    assert f"timecode {_tod_code(START, 100)} at 100 fps" in readme
    assert "BVH has no place for it" in readme
