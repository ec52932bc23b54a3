"""imucap HD, the offline orientation estimate (fusion.orientation.offline)."""

from pathlib import Path

import numpy as np
import pytest

from fusion import estimate_orientation
from fusion.evaluation.orientation_metrics import orientation_errors
from fusion.math import quaternion as quat
from fusion.orientation import OrientationFilter
from fusion.orientation.imucap_params import DEG
from fusion.orientation.offline import smooth_orientation
from tests.fusion.synthetic import signals_from_rates, smooth_random_rates

RATE = 100.0
BROAD = Path(__file__).resolve().parents[1] / "data" / "broad"


def synthetic(T, bias_fn, seed=0):
    rng = np.random.default_rng(seed)
    q, gyr, acc, mag = signals_from_rates(quat.random_quat(rng), smooth_random_rates(rng, T, RATE, 1.0), RATE)
    b = bias_fn(np.arange(T) / RATE)
    gyr = gyr + b + rng.normal(0, 0.2 * DEG, gyr.shape)
    acc = acc + rng.normal(0, 0.05, acc.shape)
    return q, gyr, acc, mag, b


def run(gyr, acc, mag):
    return smooth_orientation(gyr[:, None], acc[:, None], mag[:, None], np.full((len(gyr), 1), 1 / RATE))


def test_smoothed_bias_equals_forward_at_last_sample():
    _, gyr, acc, mag, _ = synthetic(3000, lambda t: np.tile([0.5 * DEG, -0.3 * DEG, 0.2 * DEG], (len(t), 1)))
    res = run(gyr, acc, mag)
    # the backward pass has only its prior at the last sample: the forward bias, exactly
    np.testing.assert_allclose(res.bias[-1], res.bias_forward[-1], atol=1e-12)
    # a constant bias has no jump, so the forward pass is the causal filter itself
    assert not res.bias_jumps.any()
    np.testing.assert_array_equal(res.q_forward, res.q_causal)
    np.testing.assert_allclose(
        res.q_causal[:, 0], estimate_orientation(gyr, acc, mag, rate_hz=RATE), atol=1e-12
    )


def test_removes_a_bias_step_better_than_the_forward_filter():
    step = np.array([0.8, -0.6, 0.7]) * DEG

    def bias(t):
        return np.where(t[:, None] < 60.0, -step, step)

    q_true, gyr, acc, mag, b = synthetic(12000, bias, seed=3)
    res = run(gyr, acc, mag)
    # measured: one jump found at 58.6 s; bias RMSE causal 1.25, smoothed 0.59 deg/s; total
    # RMSE causal 2.56, smoothed 1.34 deg (the old two-filter smoother without jumps: 1.27
    # deg/s, it did not beat the causal filter's bias)
    jumps = np.flatnonzero(res.bias_jumps[:, 0]) / RATE
    assert len(jumps) == 1 and abs(jumps[0] - 60.0) < 5.0, jumps
    err_b_f = np.sqrt(np.mean(np.sum((res.bias_causal[:, 0] - b) ** 2, axis=1)))
    err_b_s = np.sqrt(np.mean(np.sum((res.bias[:, 0] - b) ** 2, axis=1)))
    e_f = orientation_errors(res.q_causal[:, 0], q_true)
    e_s = orientation_errors(res.q[:, 0], q_true)
    assert err_b_s < 0.7 * err_b_f, (err_b_s / DEG, err_b_f / DEG)
    assert e_s.total < 0.8 * e_f.total, (e_s.total, e_f.total)
    # the smoothed bias tracks the step from both sides: the right sign on each
    assert np.all(np.sign(res.bias[int(50 * RATE), 0]) == np.sign(-step))
    assert np.all(np.sign(res.bias[int(70 * RATE), 0]) == np.sign(step))
    # and still equals the forward pass (the forward filter with the jump) at the last sample
    np.testing.assert_allclose(res.bias[-1], res.bias_forward[-1], atol=1e-12)
    np.testing.assert_array_equal(res.q_causal[:, 0], estimate_orientation(gyr, acc, mag, rate_hz=RATE))


def test_passes_refuse_a_bad_jump_variance():
    from fusion.orientation.offline import passes

    g = np.zeros((10, 1, 3))
    a = np.tile([0.0, 0.0, 9.81], (10, 1, 1))
    dt = np.full((10, 1), 1 / RATE)
    with pytest.raises(ValueError, match="jump_var must have shape"):
        passes(g, a, None, dt, jump_var=np.zeros((10, 1)))
    with pytest.raises(ValueError, match="variances >= 0"):
        passes(g, a, None, dt, jump_var=np.full((10, 1, 3), -1.0))


def load(name):
    d = np.load(BROAD / f"{name}.npz")
    g, a, m = (np.ascontiguousarray(d[k], dtype=float) for k in ("gyr", "acc", "mag"))
    return g, a, m, d["opt_quat"].astype(float), d["movement"], float(d["sampling_rate"])


# measured total / inclination (deg): HD 2.20/0.35, 2.36/1.09, 2.00/0.54; causal imucap
# 2.22/0.49, 2.64/1.61, 2.01/0.56; vqf.offlineVQF 3.57/0.34, 4.40/1.01, 1.63/0.38 (on the 1-cm
# magnet excerpt offline VQF's heading is better; over the 15 shared trials HD is 0.80 x its
# mean total error: benchmarks/orientation_accuracy.py)
@pytest.mark.parametrize(
    "name",
    ["01_undisturbed_slow_rotation_A", "21_undisturbed_fast_combined", "32_disturbed_attached_magnet_1cm"],
)
def test_broad_excerpts(name):
    vqf = pytest.importorskip("vqf", reason="the vqf peer is in the dev extra")
    g, a, m, q_ref, mov, rate = load(name)
    hd = orientation_errors(estimate_orientation(g, a, m, rate_hz=rate, offline=True), q_ref, mov)
    causal = orientation_errors(estimate_orientation(g, a, m, rate_hz=rate), q_ref, mov)
    off = orientation_errors(vqf.offlineVQF(g, a, m, 1.0 / rate)["quat9D"], q_ref, mov)
    assert hd.inclination <= causal.inclination + 0.05
    assert hd.total <= causal.total + 0.02, "HD at least as accurate as the causal filter"
    assert hd.total <= 1.25 * off.total


def test_offline_needs_imucap_and_has_no_streaming_filter():
    g = np.zeros((10, 3))
    a = np.tile([0.0, 0.0, 9.81], (10, 1))
    with pytest.raises(ValueError, match="method='imucap'"):
        estimate_orientation(g, a, rate_hz=RATE, method="cf", offline=True)
    with pytest.raises(ValueError, match="unknown orientation method"):
        OrientationFilter(1, method="imucap-hd")
    q = estimate_orientation(g, a, rate_hz=RATE, offline=True)  # 6D works
    assert q.shape == (10, 4) and np.all(np.isfinite(q))


def test_offline_is_a_batch_method_by_name():
    from fusion.orientation import BATCH_METHODS, METHODS, streaming_method

    _, gyr, acc, mag, _ = synthetic(500, lambda t: np.zeros((len(t), 3)))
    np.testing.assert_array_equal(
        estimate_orientation(gyr, acc, mag, rate_hz=RATE, method="offline"),
        estimate_orientation(gyr, acc, mag, rate_hz=RATE, offline=True),
    )
    assert "offline" in BATCH_METHODS and "offline" not in METHODS
    assert streaming_method("offline") == "imucap" and streaming_method("cf") == "cf"
    with pytest.raises(ValueError, match="unknown orientation method 'nope'.*offline"):
        streaming_method("nope")
    with pytest.raises(ValueError, match="unknown orientation method"):
        OrientationFilter(1, method="offline")  # no streaming update


def test_with_heading_of_keeps_the_inclination_and_takes_the_heading():
    from fusion.math import quaternion as qt
    from fusion.orientation.offline import with_heading_of

    rng = np.random.default_rng(4)
    q, ref = qt.random_quat(rng, 200), qt.random_quat(rng, 200)
    out = with_heading_of(q, ref)
    z = np.array([0.0, 0.0, 1.0])
    # inclination: where the sensor's own axes see world up is unchanged
    np.testing.assert_allclose(qt.rotate(qt.conj(out), z), qt.rotate(qt.conj(q), z), atol=1e-12)
    # heading: the remaining difference to ref is a pure tilt (no twist about world z)
    d = qt.mul(ref, qt.conj(out))
    np.testing.assert_allclose(d[:, 3], 0.0, atol=1e-12)
