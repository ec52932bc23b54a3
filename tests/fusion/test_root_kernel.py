"""The compiled root loop (``fusion.skeleton.root_kernel``) is bit for bit the reference's
(``root_from_feet(..., reference=True)``: ``PinnedRoot.step`` once per sample in Python)."""

import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.skeleton.root_motion import RootParams, root_from_feet
from fusion.skeleton.root_velocity import PelvisMotion, RootVelocityParams
from tests.fusion.test_root_motion import RATE, SK, _compass_gait
from tests.fusion.test_root_velocity import _swivel, _true_pelvis


def _rough_take(seed: int, steps: int = 8):
    """A compass gait made rough: a swivelling foot, orientation noise on every segment, stance
    flags flipped at random (gaps with no foot, both feet, short blips), a biased and noisy
    pelvis node with knocks above the clip, NaN samples (a dropout) and turning, accelerating
    feet. Returns q, stance, PelvisMotion, foot rates and accelerations."""
    rng = np.random.default_rng(seed)
    q, stance = _compass_gait(steps=steps)
    T = len(q)
    qs, _, rate = _swivel(T=T, start=T // 3, n=15)
    q[:, SK.index("foot_l")] = qs[:, SK.index("foot_l")]
    q = qt.normalize(q + 0.01 * rng.standard_normal(q.shape))
    st = {s: f.copy() for s, f in stance.items()}
    for s in "lr":
        flip = rng.random(T) < 0.04
        st[s][flip] = ~st[s][flip]
    st["l"][T // 2 : T // 2 + 12] = False  # a gap: no foot flagged
    st["r"][T // 2 : T // 2 + 12] = False
    pin = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE, reference=True)
    pelvis = _true_pelvis(q, pin)
    f = pelvis.f_world + [0.2, -0.1, 0.0] + 0.3 * rng.standard_normal((T, 3))
    f[rng.integers(0, T, 5), :2] = 40.0  # knocks: clipped
    w = pelvis.w_world.copy()
    f[T // 4 : T // 4 + 3] = np.nan  # a dropout of the pelvis node
    w[2 * T // 3] = np.nan
    rates = np.abs(rate + 3.0 * rng.standard_normal((T, 2)))
    rates[T // 5] = np.nan
    accels = np.abs(2.0 * rng.standard_normal((T, 2)))
    return q, st, PelvisMotion(f, w, pelvis.r_world), rates, accels


PARAMS = [
    RootParams(),
    RootParams(smooth=False),
    RootParams(no_stance="lowest"),
    RootParams(pin_to_floor=False, floor_z=0.3),
    RootParams(height_tau_s=0.0),
    RootParams(velocity=None),
    RootParams(velocity=RootVelocityParams(gate=None, accel_max=5.0)),
    RootParams(velocity=RootVelocityParams(gate=0.5, pin_noise=0.001)),
    RootParams(velocity=RootVelocityParams(both_feet=False)),
    RootParams(velocity=RootVelocityParams(smoothed_drop_unsure=False)),
    RootParams(velocity=RootVelocityParams(max_drop_s=0.03)),
    RootParams(smooth=False, velocity=RootVelocityParams(drop_unsure=True, max_drop_s=0.03)),
    RootParams(velocity=RootVelocityParams(landing_after_s=None)),
    RootParams(velocity=RootVelocityParams(landing_after_s=0.0)),
    RootParams(velocity=RootVelocityParams(landing_after_s=0.03, max_drop_s=1.0)),
]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("params", PARAMS)
def test_the_compiled_root_is_the_reference_bit_for_bit(seed, params):
    q, st, pelvis, rates, accels = _rough_take(seed)
    rng = np.random.default_rng(seed + 10)
    sure = tuple(st[s] & (rng.random(len(q)) < 0.5) for s in "lr")  # the zero-velocity test's own
    for kw in (
        {},
        {"pelvis": pelvis, "foot_rate": rates, "foot_accel": accels},
        {"pelvis": pelvis, "foot_rate": rates, "p_world_root0": [1.0, -2.0, 0.9]},
        {"pelvis": pelvis, "foot_rate": rates, "foot_accel": accels, "stance_sure": sure},
    ):
        fast = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE, params=params, **kw)
        ref = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE, params=params, reference=True, **kw)
        np.testing.assert_array_equal(fast, ref)


def test_short_takes_are_the_reference():
    q, st, pelvis, rates, accels = _rough_take(3)
    for T in (0, 1, 2):
        kw = {
            "pelvis": PelvisMotion(*(x[:T] for x in pelvis)),
            "foot_rate": rates[:T],
            "foot_accel": accels[:T],
        }
        fast = root_from_feet(SK, q[:T], st["l"][:T], st["r"][:T], rate_hz=RATE, **kw)
        ref = root_from_feet(SK, q[:T], st["l"][:T], st["r"][:T], rate_hz=RATE, reference=True, **kw)
        assert fast.shape == (T, 3)
        np.testing.assert_array_equal(fast, ref)


def test_the_rough_take_exercises_the_filter():
    """The cases above are not trivially equal: the filter, its clip and gate move the root."""
    q, st, pelvis, rates, accels = _rough_take(0)
    kw = {"pelvis": pelvis, "foot_rate": rates, "foot_accel": accels}
    plain = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE)
    filtered = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE, **kw)
    assert np.isfinite(filtered).all()
    assert np.abs(filtered - plain).max() > 0.01
    kept = root_from_feet(
        SK,
        q,
        st["l"],
        st["r"],
        rate_hz=RATE,
        params=RootParams(velocity=RootVelocityParams(smoothed_drop_unsure=False)),
        **kw,
    )
    np.testing.assert_array_equal(filtered, kept)  # no stance_sure given: every pin is kept
    unsure = (np.zeros(len(q), bool), np.zeros(len(q), bool))  # every flag the calmer foot's alone
    dropped = root_from_feet(SK, q, st["l"], st["r"], rate_hz=RATE, stance_sure=unsure, **kw)
    assert np.abs(dropped - kept).max() > 0.01  # pins that fail the gate are dropped at times
    landings = [
        root_from_feet(
            SK,
            q,
            st["l"],
            st["r"],
            rate_hz=RATE,
            stance_sure=unsure,
            params=RootParams(velocity=RootVelocityParams(landing_after_s=a)),
            **kw,
        )
        for a in (None, 0.0)
    ]
    assert np.abs(landings[0] - landings[1]).max() > 1e-4  # landings are smoothed across at times
