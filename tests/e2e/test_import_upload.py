"""The sessions page imports a recording: a zip chosen in the page goes to ``POST
/api/sessions/import`` of a real ``imucap serve`` and lists as a session that downloads; bad
zips answer 422 naming the file and line, and no session is made."""

from __future__ import annotations

import base64
import io
import json
import urllib.error
import urllib.request
import zipfile
from pathlib import Path

import pytest

from backend.testing.browser import CHROMIUM, chromium_browser
from tests.backend.server_harness import parse_bvh, running_server

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "ximu3_sample"


def _zip(folder: Path, edit=None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                data = f.read_bytes()
                z.writestr(str(Path(folder.name) / f.relative_to(folder)), edit(f, data) if edit else data)
    return buf.getvalue()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(
        tmp_path_factory.mktemp("upload") / "sessions", demo=False, samples=False, ready_timeout=60
    ) as srv:
        yield srv


def _post_import(srv, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(
        srv.base + "/api/sessions/import",
        data=json.dumps(body).encode(),
        method="POST",
        headers={"Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_the_route_imports_a_zip_and_refuses_bad_ones(server):
    before = len(server.get("/api/sessions"))

    def non_monotonic(f: Path, data: bytes) -> bytes:
        if f.name != "Inertial.csv":
            return data
        lines = data.decode().splitlines()
        lines[10] = "917418306,0,0,0,0,0,1"
        return ("\n".join(lines) + "\n").encode()

    status, err = _post_import(server, {"zip_base64": base64.b64encode(_zip(SAMPLE, non_monotonic)).decode()})
    assert status == 422, err
    assert "Inertial.csv, line 11" in err["detail"] and "imucap-import-" not in err["detail"]
    slip = io.BytesIO()
    with zipfile.ZipFile(slip, "w") as z:
        z.writestr("../evil.imucraw", b"IMUCRAW1")
    status, err = _post_import(server, {"zip_base64": base64.b64encode(slip.getvalue()).decode()})
    assert status == 422 and "points outside the zip" in err["detail"]
    status, err = _post_import(server, {"zip_base64": "not base64!"})
    assert status == 422
    assert len(server.get("/api/sessions")) == before  # nothing was made
    status, meta = _post_import(
        server, {"zip_base64": base64.b64encode(_zip(SAMPLE)).decode(), "name": "leg"}
    )
    assert status == 201 and meta["name"] == "leg" and meta["imported"]["format"] == "ximu3-csv"
    body, _ = server.get(f"/api/sessions/{meta['id']}/download/bvh", raw=True)
    assert parse_bvh(body.decode())["frames"] > 50
    status, st = server.post(f"/api/sessions/{meta['id']}/playback", {"speed": 4.0})
    assert status == 200 and st["session_id"] == meta["id"] and st["duration_s"] > 1.5
    server.post("/api/playback/stop")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")
def test_the_sessions_page_imports_a_zip(server, tmp_path):
    pytest.importorskip("playwright.sync_api")
    upload = tmp_path / "right leg.zip"
    upload.write_bytes(_zip(SAMPLE))
    with chromium_browser() as b:
        pg = b.new_page()
        errors = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(f"{server.base}/sessions.html")
        pg.set_input_files("#import-file", str(upload))
        pg.click("#import-go")
        pg.wait_for_selector("#message:has-text('Imported')", timeout=30_000)
        row = pg.locator("tr[data-id]", has_text="ximu3_sample")
        row.first.wait_for(timeout=10_000)
        assert row.first.locator("[data-format=bvh]").count() == 1
        assert not errors, errors
