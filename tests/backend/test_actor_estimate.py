"""``POST /api/actors/{id}/estimate`` against a real ``imucap serve``: the lengths not measured
from the height (the anthropometric ratios, rounded to 1 cm), the height from measured lengths,
the measured ones kept, saved (and over a restart) or only answered, 422 naming the field."""

from __future__ import annotations

import json

import pytest

from fusion.skeleton.body_estimate import estimate_body
from tests.backend.server_harness import Server

ACTOR = 7


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("estimate")
    # an actor known by its saved settings alone (no suit needs to send)
    (sessions / "actors.json").write_text(
        json.dumps({"actors": {str(ACTOR): {"name": "Cy", "height_m": 1.70, "segment_lengths_m": {}}}})
    )
    srv = Server(sessions, demo=False)
    try:
        srv.wait_ready(samples=False)
        yield srv
    finally:
        srv.stop()


def test_lengths_from_a_given_height(server):
    code, r = server.post_any(f"/api/actors/{ACTOR}/estimate", {"height_m": 1.80, "save": False})
    assert code == 200 and r["saved"] is False and r["height_from"] == "given"
    assert r["segment_lengths_m"]["thigh"] == pytest.approx(0.44)  # 0.245 x 1.80 = 0.441, to 1 cm
    assert r["segment_lengths_m"]["shank"] == pytest.approx(0.44)
    assert r["uncertainty_m"]["thigh"] == pytest.approx(0.022)  # 5 % of the model's length
    assert set(r["estimated"]) == set(r["segment_lengths_m"])
    assert server.get(f"/api/actors/{ACTOR}")["height_m"] == 1.70  # not saved


def test_height_from_measured_lengths_kept_and_saved(server):
    measured = {"thigh": 0.49, "shank": 0.49}  # 0.49 / 0.245 = 2.00 m, 0.49 / 0.246 = 1.99 m
    code, r = server.post_any(f"/api/actors/{ACTOR}/estimate", {"segment_lengths_m": measured})
    assert code == 200 and r["saved"] is True and r["height_from"] == "lengths"
    assert r["height_m"] == pytest.approx(2.0)  # their mean, 1.996 m, to 1 cm
    assert 0.06 < r["uncertainty_m"]["height_m"] < 0.08  # 5 % / sqrt(2)
    assert r["segment_lengths_m"]["thigh"] == 0.49 and "thigh" not in r["estimated"]
    assert r["segment_lengths_m"]["upper_arm"] == pytest.approx(round(0.186 * r["height_m"], 2))
    a = server.get(f"/api/actors/{ACTOR}")
    assert a["name"] == "Cy" and a["height_m"] == r["height_m"]
    assert a["segment_lengths_m"] == r["segment_lengths_m"]  # every length is now given


def test_no_height_and_no_ratio_length_keeps_the_height(server):
    code, r = server.post_any(f"/api/actors/{ACTOR}/estimate", {"height_m": 1.64})
    assert code == 200
    code, r = server.post_any(f"/api/actors/{ACTOR}/estimate", {"segment_lengths_m": {"hip_width": 0.17}})
    assert code == 200 and r["height_from"] == "current" and r["height_m"] == 1.64
    assert r["segment_lengths_m"]["hip_width"] == 0.17


@pytest.mark.parametrize(
    "body, loc",
    [
        ({"segment_lengths_m": {"tail": 0.3}}, ["body", "segment_lengths_m", "tail"]),
        ({"segment_lengths_m": {"thigh": -0.3}}, ["body", "segment_lengths_m", "thigh"]),
        ({"segment_lengths_m": {"thigh": 0.05}}, ["body", "height_m"]),  # a 0.2-m person
        ({"height_m": 1.8, "segment_lengths_m": {"thigh": 1.5}}, ["body", "segment_lengths_m", "thigh"]),
    ],
)
def test_bad_input_is_refused_naming_the_field(server, body, loc):
    code, r = server.post_any(f"/api/actors/{ACTOR}/estimate", body)
    assert code == 422, r
    assert r["detail"][0]["loc"] == loc


def test_an_unknown_actor_is_404(server):
    code, r = server.post_any("/api/actors/99/estimate", {"height_m": 1.7})
    assert code == 404 and "GET /api/actors" in r["detail"]


def test_the_estimate_rounds_and_averages():
    e = estimate_body(1.7, None, {"thigh": 0.4410, "forearm": 0.2628})  # both say 1.80 m
    assert e.height_m == pytest.approx(1.80) and e.height_from == "lengths"
    assert e.lengths_m["thigh"] == 0.441 and e.lengths_m["shank"] == pytest.approx(0.44)
    assert all(round(e.lengths_m[k] * 100, 6) % 1 == 0 for k in e.estimated)  # whole cm
