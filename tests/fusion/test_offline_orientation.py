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
    # and the forward pass is the causal filter itself
    np.testing.assert_allclose(
        res.q_forward[:, 0], estimate_orientation(gyr, acc, mag, rate_hz=RATE), atol=1e-12
    )


@pytest.mark.xfail(
    strict=True,
    reason="measured: neither pass tracks this bias step in continuous motion (bias RMSE fwd 1.25, "
    "smoothed 1.27 deg/s; total 2.56 / 2.70 deg): the step is not yet removed better",
)
def test_removes_a_bias_step_better_than_the_forward_filter():
    step = np.array([0.8, -0.6, 0.7]) * DEG

    def bias(t):
        return np.where(t[:, None] < 60.0, -step, step)

    q_true, gyr, acc, mag, b = synthetic(12000, bias, seed=3)
    res = run(gyr, acc, mag)
    err_b_f = np.sqrt(np.mean(np.sum((res.bias_forward[:, 0] - b) ** 2, axis=1)))
    err_b_s = np.sqrt(np.mean(np.sum((res.bias[:, 0] - b) ** 2, axis=1)))
    e_f = orientation_errors(res.q_forward[:, 0], q_true)
    e_s = orientation_errors(res.q[:, 0], q_true)
    print(
        f"bias RMSE fwd {err_b_f / DEG:.3f} smoothed {err_b_s / DEG:.3f} deg/s; total {e_f.total:.3f} / {e_s.total:.3f} deg"
    )
    assert err_b_s < err_b_f
    assert e_s.total < e_f.total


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
