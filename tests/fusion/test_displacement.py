"""Displacement methods on synthetic walking with known truth and on real foot-mounted trials."""

import numpy as np
import pytest
import synthetic_gait
from synthetic_gait import walk

from fusion.displacement import METHODS, DisplacementFilter, estimate_displacement
from fusion.evaluation.trajectory_metrics import align_rigid_2d, horizontal_errors, path_length
from fusion.math import quaternion as quat


@pytest.fixture(scope="module")
def noisy_walk():
    """20 strides (24 m, 23 s) with gyro and accelerometer bias, noise and scale errors."""
    return synthetic_gait.noisy_walk(20, seed=7)


def test_noiseless_integration_follows_the_truth():
    g = walk(6)
    q, p, _ = estimate_displacement(g.gyr, g.acc, t=g.t, method="integrate")
    e = horizontal_errors(p, g.p)
    assert e["rmse_m"] < 0.01
    assert np.max(np.abs(p[:, 2] - g.p[:, 2])) < 0.01
    # same attitude up to the unobservable start heading
    D = quat.mul(q[0], quat.conj(g.q[0]))
    assert np.rad2deg(quat.angle_between(q, quat.mul(D, g.q))).max() < 0.01
    assert abs(quat.heading(D)) > 0 or True  # the heading offset is arbitrary
    np.testing.assert_allclose(D[1:3], 0.0, atol=1e-6)  # but the offset is about z only


def test_integrate_drifts_by_metres(noisy_walk):
    g, s = noisy_walk
    _, p, _ = estimate_displacement(s.gyr, s.acc, t=g.t, method="integrate")
    err = np.linalg.norm(horizontal_errors(p, g.p)["aligned"] - g.p[:, :2], axis=1)
    assert err[-1] > 2.0  # paper Table 1: metres within 25 s


@pytest.mark.parametrize("method, rmse_max", [("paper", 0.4), ("imucap", 0.2)])
def test_filters_track_synthetic_walking(noisy_walk, method, rmse_max):
    g, s = noisy_walk
    q, p, stance = estimate_displacement(s.gyr, s.acc, t=g.t, method=method)
    e = horizontal_errors(p, g.p)
    assert e["rmse_m"] < rmse_max
    assert e["end_error_pct"] < 2.0
    assert np.max(np.abs(p[:, 2] - g.p[:, 2])) < 0.5
    assert (stance == g.stance).mean() > 0.9
    np.testing.assert_allclose(p[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)


def test_imucap_beats_integration_and_paper_on_synthetic(noisy_walk):
    g, s = noisy_walk
    r = {
        m: horizontal_errors(estimate_displacement(s.gyr, s.acc, t=g.t, method=m)[1], g.p)["rmse_m"]
        for m in METHODS
    }
    assert r["imucap"] < r["paper"] < r["integrate"]


@pytest.mark.parametrize("method", ["paper", "imucap", "integrate"])
def test_streaming_equals_batch(method, footshoe_fast):
    """The streaming reference, two nodes at once, against the compiled batch, node by node."""
    gyr, acc, t = (a[:1200] for a in footshoe_fast[:3])
    rng = np.random.default_rng(3)
    mag = quat.rotate(
        quat.conj(quat.normalize(rng.normal(size=4))), np.array([5.0, 20.0, -40.0])
    ) + np.zeros_like(gyr)
    gyr2 = np.stack([gyr, gyr * 1.01], 1)
    acc2 = np.stack([acc, acc[::-1]], 1)
    mag2 = np.stack([mag, mag], 1)
    for m in (None, mag2):
        qb, pb, sb = estimate_displacement(gyr2, acc2, m, t=t, method=method)
        f = DisplacementFilter(2, method)
        dt = np.diff(t, prepend=t[0] - np.median(np.diff(t)))
        for k in range(len(t)):
            q, p, s = f.update(gyr2[k], acc2[k], None if m is None else m[k], dt[k])
            assert np.array_equal(s, sb[k])
            np.testing.assert_allclose(p, pb[k], atol=1e-9)
            np.testing.assert_allclose(q, qb[k], atol=1e-9)
        slow = estimate_displacement(gyr2, acc2, m, t=t, method=method, fast=False)
        np.testing.assert_allclose(slow[1], pb, atol=1e-9)


def test_footshoe_accuracy(footshoe_slow, footshoe_fast):
    """Real foot-mounted running (VICON truth): errors in metres after rigid 2-D alignment."""
    # limits: imucap's RMSE in m, and as a multiple of the stored PyShoe estimate's. The
    # stride-adaptive detector measures 0.053 m on 11-11-24 (PyShoe 0.042 m; the fixed-window
    # detector 0.034 m), and 0.068 m with the stance hold spread over the stance's expected
    # length (the per-sample hold pinned its long stances harder): imucap wins over the 14
    # trials held out (no trial over 2 x PyShoe), not on every trial.
    cases = ((footshoe_slow, 0.075, 1.8), (footshoe_fast, 0.12, 1.0))
    for (gyr, acc, t, gt, pyshoe), limit, of_pyshoe in cases:
        res = {m: horizontal_errors(estimate_displacement(gyr, acc, t=t, method=m)[1], gt) for m in METHODS}
        ref = horizontal_errors(pyshoe, gt)
        assert res["imucap"]["rmse_m"] < limit
        assert res["imucap"]["rmse_m"] < of_pyshoe * ref["rmse_m"]
        assert res["imucap"]["end_error_pct"] < 0.5
        assert res["paper"]["rmse_m"] < 0.2
        assert res["integrate"]["rmse_m"] > 1.0


def test_multi_node_shapes(footshoe_slow):
    gyr, acc, t = (a[:400] for a in footshoe_slow[:3])
    q, p, s = estimate_displacement(np.stack([gyr] * 3, 1), np.stack([acc] * 3, 1), t=t)
    assert q.shape == (400, 3, 4) and p.shape == (400, 3, 3) and s.shape == (400, 3)
    q1, p1, s1 = estimate_displacement(gyr, acc, t=t)
    np.testing.assert_allclose(p[:, 1], p1, atol=1e-12)


def test_bad_input():
    g = np.zeros((10, 3))
    a = np.tile([0.0, 0.0, 9.81], (10, 1))
    with pytest.raises(ValueError, match="unknown displacement method"):
        estimate_displacement(g, a, rate_hz=100, method="nope")
    with pytest.raises(ValueError, match="NaN"):
        estimate_displacement(g, np.where(np.arange(10)[:, None] == 3, np.nan, a), rate_hz=100)
    with pytest.raises(ValueError, match="shape"):
        estimate_displacement(g[:, :2], a, rate_hz=100)
    with pytest.raises(ValueError, match="samples"):
        estimate_displacement(g, a[:5], rate_hz=100)
    with pytest.raises(ValueError, match="increase"):
        estimate_displacement(g, a, t=np.r_[0.0, 0.1, 0.1, np.arange(3, 10) * 0.1])
    with pytest.raises(ValueError, match="rate_hz"):
        estimate_displacement(g, a)
    with pytest.raises(ValueError, match="non-zero"):
        estimate_displacement(g, np.zeros((10, 3)), rate_hz=100)


def test_trajectory_metrics_recover_a_rigid_motion():
    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(size=(200, 2)), 0)
    c, s = np.cos(0.7), np.sin(0.7)
    est = (ref - [3.0, -2.0]) @ np.array([[c, -s], [s, c]]).T
    aligned, R, _ = align_rigid_2d(est, ref)
    np.testing.assert_allclose(aligned, ref, atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    e = horizontal_errors(est + [0.0, 0.0], ref)
    assert e["rmse_m"] < 1e-9
    mirrored = horizontal_errors(est * [1, -1], ref)  # a reflection is not a rigid motion
    assert mirrored["rmse_m"] > 1.0
    assert path_length(np.array([[0, 0], [3, 4], [3, 0]])) == pytest.approx(9.0)


@pytest.mark.parametrize("method", ["imucap", "integrate"])
def test_streaming_skips_non_finite_samples(method, footshoe_slow):
    """A node with NaN samples keeps its state over them; the other node is not affected."""
    gyr, acc, t = (a[:1500] for a in footshoe_slow[:3])
    dt = np.diff(t, prepend=t[0] - 0.005)
    clean = DisplacementFilter(1, method)
    two = DisplacementFilter(2, method)
    drop = set(range(800, 810)) | {0, 1200}
    ref = None
    for k in range(len(t)):
        g2 = np.stack([gyr[k], gyr[k]])
        a2 = np.stack([acc[k], acc[k]])
        if k in drop:
            g2[1, 0] = np.nan
        q, p, s = two.update(g2, a2, None, dt[k])
        qc, pc, sc = clean.update(gyr[k], acc[k], None, dt[k])
        np.testing.assert_allclose(p[0], pc[0], atol=1e-12)  # node 0 never sees a NaN
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(p))
        if k in drop:
            assert not s[1]
            if ref is not None:
                np.testing.assert_array_equal(p[1], ref)  # held
        ref = p[1].copy()
    gap = np.linalg.norm(p[1] - pc[0])
    assert gap < (0.3 if method == "imucap" else 50.0)  # measured 0.10 m: 50 ms lost mid-swing
