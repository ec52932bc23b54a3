"""Accuracy on real recordings: the BROAD excerpts shipped in tests/data/broad (degrees)."""

from pathlib import Path

import numpy as np
import pytest

from fusion import estimate_orientation
from fusion.evaluation.orientation_metrics import orientation_errors

DATA = Path(__file__).resolve().parents[1] / "data" / "broad"

# trial: (imucap total RMSE limit, imucap inclination RMSE limit), deg; measured 2.22/0.49,
# 2.64/1.61, 2.01/0.56 on these excerpts
LIMITS = {
    "01_undisturbed_slow_rotation_A": (2.6, 0.7),
    "21_undisturbed_fast_combined": (3.0, 2.0),
    "32_disturbed_attached_magnet_1cm": (2.5, 0.8),
}


def load(name):
    d = np.load(DATA / f"{name}.npz")
    g, a, m = (np.ascontiguousarray(d[k], dtype=float) for k in ("gyr", "acc", "mag"))
    return g, a, m, d["opt_quat"].astype(float), d["movement"], float(d["sampling_rate"])


@pytest.mark.parametrize("name", list(LIMITS))
def test_imucap_accuracy_and_beats_vqf(name):
    vqf = pytest.importorskip("vqf", reason="the vqf peer is in the dev extra")
    g, a, m, q_ref, mov, rate = load(name)
    ours = orientation_errors(estimate_orientation(g, a, m, rate_hz=rate), q_ref, mov)
    theirs = orientation_errors(vqf.VQF(1.0 / rate).updateBatch(g, a, m)["quat9D"], q_ref, mov)
    total_max, incl_max = LIMITS[name]
    assert ours.total < total_max
    assert ours.inclination < incl_max
    assert ours.total < theirs.total


@pytest.mark.parametrize("name", list(LIMITS))
def test_paper_method_beats_gyro_on_every_excerpt(name):
    # measured paper / gyro total: 2.25 / 23.33, 3.84 / 7.93, 7.92 / 8.83 deg; on 21 (fast
    # combined motion) the per-sample accelerometer reference made it 15.2 against 12.0 on
    # the whole trial, before the world-frame low-pass
    g, a, m, q_ref, mov, rate = load(name)
    paper = orientation_errors(estimate_orientation(g, a, m, rate_hz=rate, method="paper"), q_ref, mov)
    gyro = orientation_errors(estimate_orientation(g, a, m, rate_hz=rate, method="gyro"), q_ref, mov)
    assert paper.total < gyro.total
    if name == "01_undisturbed_slow_rotation_A":
        assert paper.total < 3.0 and gyro.total > 10.0
    if name == "21_undisturbed_fast_combined":
        assert paper.inclination < 3.0


def test_6d_without_magnetometer_on_real_data():
    g, a, _, q_ref, mov, rate = load("21_undisturbed_fast_combined")
    e = orientation_errors(estimate_orientation(g, a, None, rate_hz=rate), q_ref, mov)
    assert e.inclination < 2.0
