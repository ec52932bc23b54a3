"""The legs measured from the calibration walk, against a real ``imucap serve --demo``: the wizard's
walk step keeps them with the accepted calibration, and ``POST /api/actors/{id}/estimate`` with
``"from": "walk"`` takes the height from them (a quick reset since changes nothing). The demo actor's true legs are known (the shipped
CMU skeleton the virtual suit plays)."""

from __future__ import annotations

import pytest

from tests.backend.server_harness import Server, run_wizard_steps
from tests.backend.walk_truth import true_legs

DURATIONS = {"still": 2.5, "npose": 2.5, "walk": 6.0}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("walk_estimate"))
    try:
        srv.wait_ready()
        yield srv
    finally:
        srv.stop()


def test_without_a_walk_there_is_nothing_to_estimate_from(server):
    actor = server.get("/api/actors")["actors"][0]["id"]
    code, r = server.post_any(f"/api/actors/{actor}/estimate", {"from": "walk", "save": False})
    assert code == 409 and "calibrate it with the wizard" in r["detail"], r


def test_the_walk_measures_the_demo_actors_legs(server):
    res = run_wizard_steps(server, ("still", "npose", "walk"), DURATIONS)
    assert res["state"] == "result"
    status, acc = server.post("/api/calibration/accept")
    assert status == 200
    legs = acc["steps"]["walk"]["quality"]["legs"]
    assert "unavailable" not in legs, legs
    truth = true_legs()
    print("walk legs", legs, "truth", truth)
    # imucap's legs are straight down in the N-pose: the walk measures the hip's height above
    # the ankle (the CMU skeleton's legs splay 20 deg, so its bones are 6 % longer than that)
    assert legs["leg_m"] == pytest.approx(truth["vertical_m"], rel=0.05)
    assert legs["steps"] >= 4 and legs["leg_sd_m"] < 0.03

    actor = acc["actor"]
    status, _ = server.post("/api/calibration/reset", {"kind": "heading", "actor": actor})
    assert status == 200  # a quick reset since: the last accepted calibration's walk still counts
    code, r = server.post_any(f"/api/actors/{actor}/estimate", {"from": "walk", "save": False})
    assert code == 200, r
    assert r["height_from"] == "walk" and r["walk"]["legs"] == legs
    assert r["height_m"] == pytest.approx(legs["height_m"], abs=0.006)  # rounded to 1 cm
    leg = r["segment_lengths_m"]["thigh"] + r["segment_lengths_m"]["shank"]
    assert leg == pytest.approx(truth["vertical_m"], rel=0.05)
    assert r["uncertainty_m"]["thigh"] < r["uncertainty_m"]["upper_arm"]  # measured vs from the ratio

    code, r = server.post_any(f"/api/actors/{actor}/estimate", {"from": "walk", "height_m": 1.8})
    assert code == 422 and r["detail"][0]["loc"] == ["body", "height_m"], r
