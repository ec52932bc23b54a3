"""Take editing against a real ``imucap serve`` (real uvicorn, a session written by the virtual
suit): rename, marker edits (add, move, delete) and a trim (a derived session) survive a restart
of the server and show in the exports (the CSV's marker column, the JSON, the file names); the
trimmed take lasts end - start and its exports cover only that span; bad edits get 4xx naming
the field."""

from __future__ import annotations

import csv
import io
import json
import re

import ezc3d
import httpx
import numpy as np
import pytest

from backend.ingest.raw_file import read_raw
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from tests.backend.server_harness import running_server

SEGMENTS = ("pelvis", "chest", "head", "thigh_l", "shank_l")
SECONDS = 4.0


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """(sessions folder, the take's id, its rate in Hz)."""
    root = tmp_path_factory.mktemp("takes") / "sessions"
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=5), segments=SEGMENTS)
    meta = write_session(root, suit, seconds=SECONDS, name="walk 1")
    return root, meta["id"], float(max(n["rate_hz"] for n in meta["nodes"]))


def _client(srv) -> httpx.Client:
    return httpx.Client(base_url=srv.base, timeout=120)


def _frames(text: str) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], rows[1:]


def _filename(r: httpx.Response) -> str:
    return re.search(r'filename="([^"]+)"', r.headers["content-disposition"]).group(1)


def test_rename_marker_edits_and_trim_survive_a_restart_and_reach_the_exports(take):
    root, sid, rate = take
    with running_server(root, demo=False, samples=False, ready_timeout=60) as srv, _client(srv) as c:
        r = c.patch(
            f"/api/sessions/{sid}",
            json={"name": "Jump take", "markers": [{"t_s": 1.0, "label": "a"}, {"t_s": 2.5, "label": "b"}]},
        )
        assert r.status_code == 200, r.text
        assert r.json()["name"] == "Jump take" and len(r.json()["markers"]) == 2
        # move "a" to 1.5 s and delete "b"; add "c" at 3.5 s (outside the trim below)
        r = c.patch(
            f"/api/sessions/{sid}", json={"markers": [{"t_s": 3.5, "label": "c"}, {"t_s": 1.5, "label": "a"}]}
        )
        assert r.status_code == 200, r.text
        assert r.json()["markers"] == [{"t_s": 1.5, "label": "a"}, {"t_s": 3.5, "label": "c"}]
        assert r.json()["name"] == "Jump take"  # a PATCH without a name keeps it
        r = c.post(f"/api/sessions/{sid}/trim", json={"start_s": 1.0, "end_s": 3.0})
        assert r.status_code == 201, r.text
        tid = r.json()["id"]
        assert tid != sid and r.json()["kind"] == "derived" and r.json()["parent"] == sid
    with running_server(root, demo=False, samples=False, ready_timeout=60) as srv, _client(srv) as c:
        orig = c.get(f"/api/sessions/{sid}").json()
        assert orig["name"] == "Jump take"
        assert orig["markers"] == [{"t_s": 1.5, "label": "a"}, {"t_s": 3.5, "label": "c"}]
        assert abs(orig["duration_s"] - SECONDS) < 2.0 / rate  # the original is untouched
        trimmed = c.get(f"/api/sessions/{tid}").json()
        assert abs(trimmed["duration_s"] - 2.0) <= 1.0 / rate, trimmed["duration_s"]
        assert trimmed["markers"] == [{"t_s": 0.5, "label": "a"}]  # shifted; "c" was outside
        assert trimmed["trim"] == {"session": sid, "start_s": 1.0, "end_s": 3.0}

        # the renamed take's files are named after its new name; its markers are in the exports
        r = c.get(f"/api/sessions/{sid}/download/csv")
        assert r.status_code == 200, r.text
        assert _filename(r) == f"Jump_take_{sid}.csv"
        head, rows = _frames(r.text)
        t = np.array([float(x[0]) for x in rows])
        labels = {x[-1]: t[k] for k, x in enumerate(rows) if x[-1]}
        assert head[-1] == "marker" and set(labels) == {"a", "c"}
        assert abs(labels["a"] - 1.5) <= 1.0 / rate and abs(labels["c"] - 3.5) <= 1.0 / rate
        gw0 = float(rows[0][head.index("t_gateway")])
        numbers = head.index("timecode")  # then the text columns: timecode, marker
        orig_rows = np.array([[float(v) for v in x[:numbers]] for x in rows])
        r = c.get(f"/api/sessions/{sid}/download/json")
        assert _filename(r) == f"Jump_take_{sid}.json"
        assert (
            r.json()["session"]["name"] == "Jump take" and r.json()["session"]["markers"] == orig["markers"]
        )

        # the trimmed take's exports cover only its part of the take
        r = c.get(f"/api/sessions/{tid}/download/csv")
        assert r.status_code == 200, r.text
        head, rows = _frames(r.text)
        tt = np.array([float(x[0]) for x in rows])
        assert abs(tt[-1] - 2.0) <= 2.0 / rate, tt[-1]
        gw = np.array([float(x[head.index("t_gateway")]) for x in rows])
        assert abs((gw[0] - gw0) - 1.0) <= 2.0 / rate and abs((gw[-1] - gw0) - 3.0) <= 2.0 / rate
        # the trimmed take continues from the filters' state at its start: the same poses as
        # the whole take's over the span, from its first frame on
        cut = np.array([[float(v) for v in x[: head.index("timecode")]] for x in rows])
        g = head.index("t_gateway")
        w = head.index("t_unix_s")  # the trimmed take's wall clock starts 1 s later
        assert abs((cut[0, w] - orig_rows[0, w]) - 1.0) <= 2.0 / rate
        j = np.array([int(np.argmin(abs(orig_rows[:, g] - x))) for x in cut[:, g]])
        assert np.all(abs(orig_rows[j, g] - cut[:, g]) < 0.5 / rate)
        worst = 0.0
        for col in [k for k, h in enumerate(head) if h.endswith(".qw")]:
            dot = np.abs(np.sum(orig_rows[j, col : col + 4] * cut[:, col : col + 4], axis=1))
            worst = max(worst, float(np.degrees(2 * np.arccos(np.clip(dot, 0, 1))).max()))
        assert worst < 1.0, (
            f"the trimmed take's segments differ from the whole take's by up to {worst:.1f} deg"
        )
        assert [(round(float(tt[k]), 2), x[-1]) for k, x in enumerate(rows) if x[-1]] == [
            (round(float(tt[np.argmin(abs(tt - 0.5))]), 2), "a")
        ]
        r = c.get(f"/api/sessions/{tid}/download/c3d")
        assert r.status_code == 200, r.text
        c3d_file = root.parent / "trimmed.c3d"
        c3d_file.write_bytes(r.content)
        par = ezc3d.c3d(str(c3d_file))["parameters"]
        assert par["EVENT"]["LABELS"]["value"] == ["a"]
        times = np.asarray(par["EVENT"]["TIMES"]["value"])
        assert abs(60 * times[0] + times[1] - 0.5) < 1e-6
        assert par["POINT"]["FRAMES"]["value"][0] == len(rows)
        j = c.get(f"/api/sessions/{tid}/download/json").json()
        assert j["session"]["markers"] == [{"t_s": 0.5, "label": "a"}]
        recv = np.array([p.recv_time for p in read_raw(root / tid / "raw.imucraw")])
        orig_recv = np.array([p.recv_time for p in read_raw(root / sid / "raw.imucraw")])
        rel = recv - orig_recv[0]
        assert rel.min() >= 1.0 - 1e-9 and rel.max() <= 3.0 + 1e-9
        assert len(recv) < 0.6 * len(orig_recv)


def _detail_fields(r: httpx.Response) -> list[str]:
    detail = r.json()["detail"]
    assert isinstance(detail, list), detail
    return [".".join(str(x) for x in d["loc"][1:]) for d in detail]


def test_bad_edits_and_trims_get_4xx_naming_the_field(take):
    root, sid, _ = take
    with running_server(root, demo=False, samples=False, ready_timeout=60) as srv, _client(srv) as c:
        before = c.get(f"/api/sessions/{sid}").json()
        n_sessions = len(c.get("/api/sessions").json())
        assert c.patch("/api/sessions/20260101T000000-abcdef", json={"name": "x"}).status_code == 404
        assert (
            c.post("/api/sessions/20260101T000000-abcdef/trim", json={"start_s": 0, "end_s": 1}).status_code
            == 404
        )
        cases = [
            ({"start_s": 2.0, "end_s": 1.0}, "end_s"),
            ({"start_s": 1.0, "end_s": 1.0}, "end_s"),
            ({"start_s": 1.0, "end_s": SECONDS + 5}, "end_s"),
            ({"start_s": SECONDS + 1, "end_s": SECONDS + 5}, "start_s"),
            ({"start_s": -1.0, "end_s": 1.0}, "start_s"),
            ({"start_s": 0.0, "end_s": 1.0, "name": " "}, "name"),
        ]
        for body, field in cases:
            r = c.post(f"/api/sessions/{sid}/trim", json=body)
            assert r.status_code == 422, (body, r.status_code, r.text)
            assert field in _detail_fields(r), (body, r.text)
        for raw, field in (
            (b'{"start_s": NaN, "end_s": 1}', "start_s"),
            (b'{"start_s": 0, "end_s": 1e999}', "end_s"),
            (b'{"markers": [{"t_s": Infinity, "label": "x"}]}', "markers.0.t_s"),
        ):
            path = f"/api/sessions/{sid}/trim" if b"start_s" in raw else f"/api/sessions/{sid}"
            r = c.request(
                "POST" if b"start_s" in raw else "PATCH",
                path,
                content=raw,
                headers={"Content-Type": "application/json"},
            )
            assert r.status_code == 422, (raw, r.text)
            assert any(f.startswith(field) for f in _detail_fields(r)), (raw, r.text)
        for body, field in (
            ({"name": ""}, "name"),
            ({"name": "a\x07b"}, "name"),
            ({"name": "x" * 121}, "name"),
            ({"markers": [{"t_s": SECONDS + 10, "label": "late"}]}, "markers.0.t_s"),
            ({"markers": [{"t_s": 1.0, "label": "ok"}, {"t_s": -1.0, "label": "neg"}]}, "markers.1.t_s"),
            ({"markers": [{"t_s": 1.0, "label": "bell\x07"}]}, "markers.0.label"),
        ):
            r = c.patch(f"/api/sessions/{sid}", json=body)
            assert r.status_code == 422, (body, r.text)
            assert field in _detail_fields(r), (body, r.text)
        after = c.get(f"/api/sessions/{sid}").json()
        assert {k: after.get(k) for k in ("name", "markers")} == {
            k: before.get(k) for k in ("name", "markers")
        }
        assert len(c.get("/api/sessions").json()) == n_sessions  # no refused trim made a session
        assert json.loads((root / sid / "meta.json").read_text())["name"] == before["name"]
