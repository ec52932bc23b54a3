"""The leave-one-trial-out machinery of ``benchmarks/loto.py`` (synthetic score matrices)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import loto  # noqa: E402


def test_a_trial_never_chooses_its_own_parameters():
    # candidate 1 is by far the best on trial 0 alone and the best on all trials together
    # (in-sample), but worse than candidate 0 on trials 1 and 2
    scores = np.array(
        [
            [5.0, 1.0, 1.0],
            [0.0, 1.5, 1.5],
        ]
    )
    res = loto.leave_one_trial_out(scores)
    assert res.in_sample_best == 1
    assert res.chosen[0] == 0  # chosen on trials 1, 2 only
    assert res.held_out[0] == 5.0
    # trials 1 and 2: trained on {0, 2} / {0, 1}: candidate 1 (mean 0.75) beats candidate 0 (3.0)
    assert list(res.chosen[1:]) == [1, 1]
    np.testing.assert_array_equal(res.held_out, [5.0, 1.5, 1.5])


def test_the_held_out_column_does_not_change_its_own_choice():
    rng = np.random.default_rng(3)
    scores = rng.uniform(1, 2, size=(12, 6))
    base = loto.leave_one_trial_out(scores)
    for k in range(6):
        for value in (-1e9, 0.0, 1e9, np.nan):
            s = scores.copy()
            s[:, k] = value
            s[k % 12, k] = -1e12  # make one candidate look perfect on the held-out trial
            assert loto.leave_one_trial_out(s).chosen[k] == base.chosen[k]


def test_best_on_returns_the_lowest_training_mean():
    rng = np.random.default_rng(7)
    for _ in range(50):
        scores = rng.uniform(0, 1, size=(rng.integers(1, 20), 8))
        train = rng.choice(8, size=rng.integers(1, 8), replace=False)
        brute = min(range(len(scores)), key=lambda c: np.mean(scores[c, train]))
        assert loto.best_on(scores, train) == brute


def test_failed_candidates_are_not_chosen_and_ties_go_to_the_first():
    scores = np.array([[1.0, 1.0, 1.0], [0.1, np.inf, 0.1], [1.0, 1.0, 1.0]])
    assert loto.best_on(scores, [0, 1]) == 0
    assert loto.best_on(scores, [0, 2]) == 1
    assert loto.best_on(np.array([[np.nan, 2.0], [3.0, 3.0]]), [0, 1]) == 1


def test_grid_search_end_to_end_picks_the_training_optimum():
    # trials are 1-D targets; a candidate's score is its squared distance to the trial's target
    targets = [1.0, 1.2, 0.9, 5.0]
    cands = loto.grid({"x": [0.0, 1.0, 2.0, 5.0], "y": [0.0, 1.0]}, first={"x": 2.0, "y": 0.0})
    assert cands[0] == {"x": 2.0, "y": 0.0} and len(cands) == 8
    scores = loto.score_matrix(cands, targets, lambda c, t: (c["x"] - t) ** 2 + c["y"], progress=False)
    res = loto.leave_one_trial_out(scores)
    # trial 3 (target 5) held out: the others pull towards x = 1; in sample, x = 2 wins the mean
    assert cands[res.chosen[3]] == {"x": 1.0, "y": 0.0}
    assert res.held_out[3] == pytest.approx(16.0)
    assert cands[res.in_sample_best] == {"x": 2.0, "y": 0.0}
    for k in range(3):
        assert cands[res.chosen[k]]["y"] == 0.0


def test_bad_input_says_what_to_do():
    with pytest.raises(ValueError, match="at least one"):
        loto.grid({"x": []})
    with pytest.raises(ValueError, match="not in the grid"):
        loto.grid({"x": [1, 2]}, first={"x": 3})
    with pytest.raises(ValueError, match=">= 2 trials"):
        loto.leave_one_trial_out(np.ones((3, 1)))
    with pytest.raises(ValueError, match="training trial"):
        loto.best_on(np.ones((3, 3)), [])


def test_a_candidate_that_fails_on_a_trial_scores_inf_and_is_never_chosen_with_it():
    def score(c, t):
        if c == "breaks" and t == 1:
            raise ValueError("diverged")
        return {"breaks": 0.0, "steady": 1.0}[c]

    s = loto.score_matrix(["breaks", "steady"], [0, 1, 2], score, progress=False)
    assert s.shape == (2, 3) and np.isinf(s[0, 1])
    res = loto.leave_one_trial_out(s)
    assert list(res.chosen) == [1, 0, 1]  # only the fold that holds trial 1 out may pick "breaks"
    multi = loto.score_matrix(["a"], [0, 1], lambda c, t: (t, 2 * t, 3 * t), n_outputs=3, progress=False)
    np.testing.assert_array_equal(multi, [[[0, 0, 0], [1, 2, 3]]])
