"""Request bodies against a real ``imucap serve`` (the demo suit over UDP, 127.0.0.1): every JSON
route is walked from the server's own ``/openapi.json``. NaN, Infinity, -Infinity, 1e999 in a
number field and a lone surrogate in a text field get 422 naming the field (never 500); a
``text/plain`` or form body to a state-changing route gets 415; nothing non-finite reaches
``meta.json`` or the JSON export.
"""

from __future__ import annotations

import json
import time

import httpx
import pytest

from tests.backend.server_harness import running_server

NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e999")
STATE_CHANGING = ("post", "put", "patch", "delete")


def _strict(text: str):
    """Parse JSON refusing NaN/Infinity (as every JSON parser but Python's does)."""

    def refuse(token):
        raise ValueError(f"{token} is not JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("validation") / "sessions") as srv:
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.base, timeout=30) as c:
        yield c


@pytest.fixture(scope="module")
def session_id(client):
    sid = client.post("/api/sessions", json={"kind": "recording", "name": "take"}).json()["id"]
    time.sleep(1.0)
    assert client.post(f"/api/sessions/{sid}/stop").status_code == 200
    return sid


def _routes(client, session_id):
    """``(method, path, body fields {name: "number"|"string"})`` of every route of the API."""
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    out = []
    for path, ops in spec["paths"].items():
        concrete = path.replace("{sid}", session_id).replace("{step}", "still").replace("{actor}", "1")
        concrete = concrete.replace("{fmt}", "json")
        for method, op in ops.items():
            fields = {}
            body = op.get("requestBody", {}).get("content", {}).get("application/json")
            if body is not None:
                ref = body["schema"]["$ref"].rsplit("/", 1)[1]
                for name, prop in schemas[ref]["properties"].items():
                    types = {t.get("type") for t in prop.get("anyOf", [prop])}
                    if types & {"number"}:
                        fields[name] = "number"
                    elif types & {"string"}:
                        fields[name] = "string"
            out.append((method, concrete, fields))
    return out


def test_every_json_route_refuses_non_finite_numbers_and_lone_surrogates(client, session_id):
    routes = _routes(client, session_id)
    with_bodies = [r for r in routes if r[2]]
    assert len(with_bodies) >= 7, with_bodies  # sessions, markers, reprocess, playback, calibration
    checked = 0
    for method, path, fields in with_bodies:
        for name, kind in fields.items():
            values = NON_FINITE if kind == "number" else ('"\\ud800"', '"a\\udfffb"')
            for v in values:
                r = client.request(
                    method, path, content=f'{{"{name}": {v}}}', headers={"Content-Type": "application/json"}
                )
                assert r.status_code == 422, (method, path, name, v, r.status_code, r.text)
                locs = [e["loc"] for e in r.json()["detail"]]
                assert ["body", name] in locs, (method, path, name, v, locs)
                checked += 1
            if kind == "number":  # lax parsing must not turn strings into infinities either
                for v in ('"NaN"', '"inf"', '"-Infinity"'):
                    r = client.request(
                        method,
                        path,
                        content=f'{{"{name}": {v}}}',
                        headers={"Content-Type": "application/json"},
                    )
                    assert r.status_code == 422, (method, path, name, v, r.status_code, r.text)
                    checked += 1
    # a nested or unknown field is refused too, and invalid UTF-8
    r = client.post(
        "/api/playback/stop", content=b'{"x": [1, {"y": NaN}]}', headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422 and ["body", "x", 1, "y"] in [e["loc"] for e in r.json()["detail"]]
    r = client.post(
        "/api/sessions", content=b'{"name": "\xff"}', headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422, r.text
    print(f"\n{checked} bad values on {len(with_bodies)} routes with bodies: all 422 with the field named")


def test_marker_at_1e999_is_refused_and_nothing_non_finite_is_written(server, client, session_id):
    r = client.post(
        f"/api/sessions/{session_id}/markers",
        content=b'{"label": "far", "t_s": 1e999}',
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "t_s"], r.text
    assert (
        client.post(f"/api/sessions/{session_id}/markers", json={"label": "ok", "t_s": 0.5}).status_code
        == 201
    )
    meta = _strict((server.sessions / session_id / "meta.json").read_text())
    assert [m["t_s"] for m in meta["markers"]] == [0.5]
    _strict(client.get(f"/api/sessions/{session_id}/download/json").text)
    _strict(client.get(f"/api/sessions/{session_id}").text)


def test_state_changing_routes_take_json_only(client, session_id):
    routes = [(m, p) for m, p, _ in _routes(client, session_id) if m in STATE_CHANGING]
    assert len(routes) >= 12, routes
    for method, path in routes:
        for ctype, body in [
            ("text/plain", "{}"),
            ("text/plain;charset=UTF-8", ""),
            ("application/x-www-form-urlencoded", "a=1"),
            ("multipart/form-data; boundary=x", "--x--"),
        ]:
            r = client.request(method, path, content=body, headers={"Content-Type": ctype})
            assert r.status_code == 415, (method, path, ctype, r.status_code, r.text)
            assert "application/json" in r.json()["detail"]
        r = client.request(method, path, content="{}")  # a body without a Content-Type
        assert r.status_code == 415, (method, path, r.status_code)
    # what the pages send: JSON with its header, or no body at all (the stop buttons)
    assert client.post("/api/playback/stop").status_code == 200
    r = client.post(
        "/api/playback/stop", content="{}", headers={"Content-Type": "application/json; charset=utf-8"}
    )
    assert r.status_code == 200
    print(f"\n{len(routes)} state-changing routes: text/plain, form, multipart and untyped bodies all 415")
