

def test_a_candidate_that_fails_on_a_trial_scores_inf_and_is_never_chosen_with_it():
    def score(c, t):
        if c == "breaks" and t == 1:
            raise ValueError("diverged")
        return {"breaks": 0.0, "steady": 1.0}[c] + 0.0 * t

    s = loto.score_matrix(["breaks", "steady"], [0, 1, 2], score, progress=False)
    assert s.shape == (2, 3) and np.isinf(s[0, 1])
    res = loto.leave_one_trial_out(s)
    assert list(res.chosen) == [1, 0, 1]  # only the fold that holds trial 1 out may pick "breaks"
    multi = loto.score_matrix(["a"], [0, 1], lambda c, t: (t, 2 * t, 3 * t), n_outputs=3, progress=False)
    np.testing.assert_array_equal(multi, [[[0, 0, 0], [1, 2, 3]]])
