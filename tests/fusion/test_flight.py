"""Flight (fusion/skeleton/flight.py): a jump with its ballistic truth. The feet stay flagged in
the air (the calmer-foot rule flags one foot wherever the pelvis node is not in free fall), so
only the pelvis node's vertical motion can tell that no foot stands."""

import numpy as np
import pytest

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY
from fusion.skeleton.flight import FlightParams, FlightState, gate_stance, step
from fusion.skeleton.kinematics import npose_orientations, sites_from_root
from fusion.skeleton.live_root import LiveRoot
from fusion.skeleton.root_motion import FOOT_SITES, RootParams, root_from_feet
from fusion.skeleton.root_velocity import RootVelocityParams
from tests.fusion.test_root_motion import RATE, SK
from tests.fusion.test_root_velocity import _true_pelvis


def _legs(th):
    """N-pose with both stiff legs pitched forward by ``th`` (T,) rad, the feet level."""
    q = npose_orientations(SK, 0.0, (len(th),)).copy()
    for side in "lr":
        for seg in ("thigh", "shank"):
            q[:, SK.index(f"{seg}_{side}")] = qt.from_axis_angle([0, 1, 0], -th)
    return q


def _jump(hold=30, push=8, hold_after=30):
    """Stand with both stiff legs ahead (0.9 rad), swing them back at 5 rad/s over the pinned
    feet (the body vaults forward and up: about 3.9 m/s forward, 2.2 m/s up at 0.5 rad), and
    fly ballistically from there while the legs swing on to upright (0.1 s) and hold, until the
    feet are back on the floor; stand. The feet leave the floor smoothly, as real feet do.
    Returns q (T, S, 4), the true root (T, 3) and the flight's samples."""
    w = 5.0 / RATE  # rad per sample
    th_a = np.concatenate([np.full(hold, 0.9), 0.9 - w * np.arange(1, push + 1)])
    n_a = len(th_a)
    q_a = _legs(th_a)
    both = np.ones(n_a, bool)
    root_a = root_from_feet(SK, q_a, both, both, rate_hz=RATE, params=RootParams(flight=None))
    v = (root_a[-1] - root_a[-2]) * RATE  # the take-off velocity of the pinned chain
    t = np.arange(1, 200) / RATE
    th_b = np.clip(th_a[-1] - 5.0 * t, 0.0, None)
    q_b = _legs(th_b)
    root_b = root_a[-1] + v * t[:, None]
    root_b[:, 2] += -0.5 * GRAVITY * t**2
    low = sites_from_root(SK, q_b, FOOT_SITES["l"])[..., 2].min(axis=1) + root_b[:, 2]
    n_b = int(np.argmax((low <= 0.0) & (t > 0.1)))  # back on the floor
    root_b[n_b, 2] -= low[n_b]  # landing on the floor exactly
    root_b = root_b[: n_b + 1]
    root = np.concatenate([root_a, root_b, np.repeat(root_b[-1:], hold_after, axis=0)])
    q = np.concatenate([q_a, q_b[: n_b + 1], np.repeat(q_b[n_b : n_b + 1], hold_after, axis=0)])
    return q, root, slice(n_a, n_a + n_b)


def test_a_jump_flies_from_the_take_off_velocity_instead_of_standing_on_a_flagged_foot():
    q, truth, fly = _jump()
    T = len(q)
    assert truth[fly.stop, 0] - truth[fly.start, 0] > 1.3  # a long jump (1.41 m)
    pelvis = _true_pelvis(q, truth)
    both = np.ones(T, bool)  # the feet stay flagged all the way: the calmer-foot rule's output
    # the zero-velocity test passes where the feet stand level and still: before take-off and
    # after landing (the feet do not turn while the stiff legs swing over them)
    sure = np.ones(T, bool)
    sure[fly] = False
    rate = np.zeros((T, 2))
    kw = dict(rate_hz=RATE, p_world_root0=truth[0], pelvis=pelvis, foot_rate=rate, stance_sure=(sure, sure))
    est = root_from_feet(SK, q, both, both, **kw)
    # the code before the flight test (and before the dropped pins, which alone bridge 0.2 s)
    before = RootParams(flight=None, velocity=RootVelocityParams(smoothed_drop_unsure=False))
    old = root_from_feet(SK, q, both, both, params=before, **kw)
    err = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    err_old = np.linalg.norm(old[:, :2] - truth[:, :2], axis=1)
    assert err_old.max() > 1.0  # pinned to a foot in the air, the root stops at take-off
    # ballistic from the take-off velocity, then pinned where it lands. The rising feet stay
    # flagged until they are 4 cm up (contact_tol_m), and the landing feet from 6 samples before
    # they land: their pins fail the velocity filter's gate and, flagged by the calmer-foot rule
    # alone, are dropped (0.15 m when they were used: a take-off 0.5 m/s too fast, cut short)
    assert err.max() < 0.08
    # the same in the streaming form (the live root): the forward filter, which uses those pins
    # (RootVelocityParams.drop_unsure off: 0.16 m, the landing cutting short a flight its take-off
    # made too fast; 0.20 m with them dropped)
    live = LiveRoot([s.name for s in SK.sites], params=RootParams(smooth=False))
    names = [s.name for s in SK.sites]
    rel = sites_from_root(SK, q, names)
    live._core.p_world_root = truth[0].copy()
    got = []
    for t in range(T):
        live.sure = (bool(sure[t]), bool(sure[t]))  # what LiveRoot.support sets
        got.append(
            live.step(rel[t], {"l": True, "r": True}, 1.0 / RATE, type(pelvis)(*(x[t] for x in pelvis)))
        )
    got = np.array(got)
    assert np.linalg.norm(got[:, :2] - truth[:, :2], axis=1).max() < 0.2


def test_the_flight_filter_unflags_feet_in_the_air_and_keeps_them_on_the_floor():
    q, truth, fly = _jump()
    T = len(q)
    pelvis = _true_pelvis(q, truth)
    c = sites_from_root(SK, q, FOOT_SITES["l"] + FOOT_SITES["r"])
    both = np.ones(T, bool)
    st_l, st_r, air, z, _ = gate_stance(
        c[:, :3], c[:, 3:], both, both, 1.0 / RATE, pelvis.f_world[:, 2], pelvis.r_world[:, 2]
    )
    flying = ~st_l & ~st_r
    # standing before and after: every flag kept; in the air soon after take-off until landing
    assert st_l[: fly.start].all() and st_r[: fly.start].all()
    assert st_l[fly.stop + 1 :].all() and st_r[fly.stop + 1 :].all()
    lifted = truth[:, 2] + c[:, :, 2].min(axis=1) > 0.09  # the feet 9 cm above the floor
    assert flying[lifted].all()
    assert air[lifted].all()
    # the node's height follows the ballistic truth (within what the rising feet's pins took
    # from it before they were found in the air)
    node_true = truth[:, 2] + pelvis.r_world[:, 2]
    assert np.abs(z - node_true).max() < 0.07
    # a recording may date the take-off back to the last sample a foot was surely on the floor
    bd_l, _, _, _, _ = gate_stance(
        c[:, :3], c[:, 3:], both, both, 1.0 / RATE, pelvis.f_world[:, 2], pelvis.r_world[:, 2],
        FlightParams(backdate_max_s=0.15),
    )  # fmt: skip
    first = int(np.argmax(~st_l[fly.start :])) + fly.start
    first_bd = int(np.argmax(~bd_l[fly.start :])) + fly.start
    assert first_bd < first and (bd_l[:first_bd] == st_l[:first_bd]).all()
    # a flagged foot that never stands again (the filter has drifted) is believed after max_flight_s
    state = FlightState()
    prm = FlightParams(max_flight_s=0.2)
    cl, cr = c[0, :3], c[0, 3:]
    rz = float(pelvis.r_world[0, 2])
    step(prm, state, cl, cr, True, True, 0.01, GRAVITY, rz)
    kept = [step(prm, state, cl, cr, True, True, 0.01, GRAVITY + 5.0, rz) for _ in range(60)]
    # the node "rises" at 5 m/s^2 against the pins: within 0.3 s the feet seem in the air ...
    assert all(k == (True, True) for k in kept[:25]) and kept[30] == (False, False)
    assert (True, True) in kept[40:55]  # ... and 0.2 s later they are believed again
    # a foot its own node says is at rest (the zero-velocity test, not the calmer-foot rule) stands
    # (above, without it, both feet were dropped within 0.3 s)
    state = FlightState()
    step(prm, state, cl, cr, True, True, 0.01, GRAVITY, rz)
    kept = [step(prm, state, cl, cr, True, True, 0.01, GRAVITY + 5.0, rz, (False, True)) for _ in range(40)]
    assert all(k[1] for k in kept) and not kept[30][0]  # the right foot stands, the left may not
    with pytest.raises(ValueError, match="contact_tol_m"):
        FlightParams(contact_tol_m=0.0)
    with pytest.raises(ValueError, match="max_flight_s"):
        FlightParams(max_flight_s=0.0)


@pytest.mark.parametrize("backdate_s", [0.0, 0.15])
def test_the_compiled_loop_gives_the_python_loops_bits(backdate_s):
    """gate_stance's compiled loop against its Python loop over step(): the jump, then random
    flags, drifting accelerations (flights past max_flight_s), zero-velocity flags and NaNs."""
    q, truth, _ = _jump()
    pelvis = _true_pelvis(q, truth)
    c = sites_from_root(SK, q, FOOT_SITES["l"] + FOOT_SITES["r"])
    T = len(q)
    rng = np.random.default_rng(3)
    both = np.ones(T, bool)
    fz, rz = pelvis.f_world[:, 2].copy(), pelvis.r_world[:, 2].copy()
    cases = [(c, both, both, None, None, fz, rz)]
    fz2 = fz + rng.normal(0.0, 3.0, T) + 2.0 * np.sin(np.arange(T) / 7.0)
    fz2[rng.random(T) < 0.05] = np.nan
    rz2 = rz.copy()
    rz2[rng.random(T) < 0.05] = np.nan
    c2 = c + rng.normal(0.0, 0.02, c.shape)
    cases.append(
        (c2, rng.random(T) < 0.7, rng.random(T) < 0.6, rng.random(T) < 0.2, rng.random(T) < 0.2, fz2, rz2)
    )
    prm = FlightParams(backdate_max_s=backdate_s, max_flight_s=0.3)
    for cc, sl, sr, ul, ur, f, r in cases:
        args = (cc[:, :3], cc[:, 3:], sl, sr, 1.0 / RATE, f, r, prm)
        fast = gate_stance(*args, sure_l=ul, sure_r=ur)
        ref = gate_stance(*args, sure_l=ul, sure_r=ur, fast=False)
        for a, b in zip(fast, ref):
            np.testing.assert_array_equal(a, b)
        assert (~fast[0]).any() and fast[0].any()  # the case gates some feet, keeps others
