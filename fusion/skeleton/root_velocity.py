"""Horizontal root velocity from the pinned foot and the pelvis node: a small Kalman filter.

Pinning the standing foot (:mod:`fusion.skeleton.root_motion`) gives the root's velocity exactly while
the pinned point of the foot really stands still. It fails where the foot turns fast on the
floor: a pivot on the ball, a swivel at the start of a turn, a heel that skids. The point that
stays put is then somewhere else on the sole than the one pinned, and pinning a point that is
``delta`` off from it is wrong by ``|omega_foot| * delta`` in velocity. On the virtual suit with
CMU 131_01 the left foot turns by 100 deg in 0.2 s at up to 17 rad/s (1.7-1.9 s); its ball moves
at up to 0.9 m/s there, and the pinned root took 11 cm of error in those 0.2 s (3 cm with this filter).

The pelvis node's horizontal specific force is its horizontal acceleration (gravity is
vertical), and over such short spells it integrates to a good velocity. So the filter keeps the
horizontal velocity of the pelvis node, predicts it with that acceleration and corrects it with
the velocity the pinned foot implies, weighted by how much the pin can be trusted:

- state: ``v_node`` (2,) m/s, horizontal velocity of the pelvis node, world; ``var``, its
  variance (m/s)^2, one for both axes (the noise models are isotropic);
- predict: ``v_node += f_world[:2] dt`` (trapezoidal: the mean of this sample's and the
  previous one's), ``var += accel_noise^2 dt``;
- correct with ``z = v_pin + (w_world x r_world)[:2]`` (the pinned root velocity moved to the
  node: rigid pelvis), noise ``(pin_noise + contact_uncertainty_m * |omega_foot| + accel_time_s *
  |a_foot|)^2``, ``a_foot`` the foot node's horizontal acceleration (world): a foot that turns or
  accelerates is not standing still (:func:`foot_motion`);
- gate: a pin more than ``gate`` standard deviations from the prediction (with the turning
  foot's doubt, not the accelerating one's) asks for a jump in velocity the body cannot make; the
  other foot's pin is used instead if it passes (the flagged foot was not the standing one), else
  the anchor's all the same (the prediction is off), unless that foot's flag is the calmer-foot
  rule's alone (its node does not pass the zero-velocity test: ``sure``) and ``drop_unsure`` is
  on (the recorded root's pass): then the foot slides (lands sliding, shuffles) and its pin is
  dropped, the prediction carrying the root, for at most ``max_drop_s`` in a row;
- both feet standing (``both_feet``): the other standing foot's pin corrects the estimate too,
  after the one used, with its own noise and through the same gate: each foot is a measurement
  of the same root velocity, and the legs' orientation errors, which make the two disagree, are
  then shared by both feet instead of all moving the foot that is not the anchor;
- output: ``v_root = v_node - (w_world x r_world)[:2]``.

While the foot stands still (``|omega_foot|`` well below 1 rad/s) the pin's noise is small
against the prediction's and the root follows the pin within a few samples (foot sliding
stays small); while the foot turns at 10 rad/s the pin weighs little and the acceleration
carries the root. With no pin (no foot flagged: a jump, running) the filter predicts only.

A horizontal specific force above ``accel_max`` is clipped, and the part clipped off is taken as
unknown: ``((|f| - accel_max) dt)^2`` is added to the variance, so the next pin decides.

Recorded (:func:`smooth`, for recordings, not live): the filter sees only the past. Run over
the whole recording with ``history`` kept, a Rauch-Tung-Striebel backward pass gives each
sample the estimate from all pins and accelerations, before and after it:
``v_s[k] = v_f[k] + C_k (v_s[k+1] - v_p[k+1])``, ``C_k = var_f[k] / var_p[k+1]`` (``_f``: after
the correction of sample ``k``, ``_p``: predicted). Nothing is carried back across a sample
where the model did not hold (every pin failed the gate, or the acceleration was clipped): a
pin the gate threw out, or a knock, stays where the forward pass put it; but the landing of a
flight (``landing_after_s``: no pin for that long, then pins that fail the gate and are dropped)
does not cut it: the flight's velocity then rests on the first pin used after it as well as on
the take-off. Seeing a spell of
turning foot from both ends, the smoother can trust the acceleration longer than the filter
(its forward pass runs with :meth:`RootVelocityParams.for_smoothing`).

Pure numpy; :class:`fusion.skeleton.root_motion.PinnedRoot` (batch, streaming and live) calls :func:`update` once
per sample (``root_from_feet`` is the batch function).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from fusion.math import quaternion as qt
from fusion.sensor import GRAVITY

__all__ = [
    "RootVelocityParams",
    "RootVelocityState",
    "PelvisMotion",
    "pelvis_motion",
    "foot_motion",
    "update",
    "smooth",
]


@dataclass(frozen=True)
class RootVelocityParams:
    """Settings of the root velocity filter (module docstring).

    accel_noise : m/s^2/sqrt(Hz), noise density of the pelvis node's horizontal acceleration in
        the world (sensor noise, bias, the tilt error of its orientation; default 0.3)
    pin_noise : m/s, velocity noise of a pin on a foot that does not turn (default 0.01: the
        root then follows a still foot's pin within a sample or two, whatever the pelvis node says)
    contact_uncertainty_m : m, how far the point that really stands still may be from the
        pinned one (heel, ball); a foot turning at ``w`` adds ``w`` times this to the pin's noise
        (default 0.05: about a quarter of a foot length)
    accel_time_s : s, a foot node whose horizontal acceleration (world frame; gravity is
        vertical, so the horizontal specific force) is ``a`` adds ``a`` times this to its pin's
        noise: the foot is moving, by about what that acceleration changes its velocity by over
        this time (default 0.03 s, three samples at 100 Hz). A foot that still slides as it lands
        or pushes off barely turns, and this is what shows it (one that skates at a steady speed
        does not accelerate, and is not caught); a standing foot reads the noise and the tilt
        error of its node (0.1-0.2 m/s^2: a few mm/s)
    p_segment_node : (3,) m, the pelvis node's position in the pelvis frame (x forward, z up,
        from the root joint); default on the sacrum, 0.10 m behind and 0.05 m above the root
        (where the suit's instructions and the virtual suit put it)
    accel_max : m/s^2, a larger horizontal specific force is taken as this much (a knock on the
        node, a saturated sample; default 2 g: walking stays within 0.5 g, sprint starts and
        sharp cuts within 1-1.5 g)
    gate : a pin whose velocity is further from the predicted one than this many standard
        deviations (of the prediction and the pin together) asks for a jump in velocity that a
        body cannot make; if the other foot's pin passes, that foot is taken as the standing one
        (default 4; None: the anchor's pin always)
    drop_unsure : a pin that fails the gate, no other foot's passing, is not used when its foot's
        flag is not the zero-velocity test's own (``update(sure=)``: the calmer-foot rule flags
        the calmer of two moving feet, and one that lands sliding or shuffles is calm but not
        still); the prediction carries the root. Default False for the forward filter (the live
        root): used all the same, as a foot the test flags always is (a node at rest stands, and
        the prediction is what is off). On the virtual suit the forward filter's drift with it on
        went from 0.54 / 0.52 to 0.32 / 0.30 m on the Bandai dance but from 0.19 / 0.24 to 0.32 /
        0.44 m on CMU 01_01, whose turn-around the forward prediction gets 0.5 m/s wrong
        (docs/skeleton.md); the recorded root turns it on (``smoothed_drop_unsure``)
    max_drop_s : s, a spell of such failing pins longer than this is the prediction's error, not a
        slide: its pins are used from then on, until one passes the gate (default 0.2 s, twice the
        longest such spell on the virtual suit with the four shared files, seed 0, 0.10 s; most
        are 1-3 samples. 0.1 s and up give the same figures there, 0.05 s lets the dance's feet
        slide 4.5 cm again, docs/skeleton.md)
    both_feet : with both feet standing (flagged at this sample and the one before, neither put
        in the air by the flight test), the other foot's pin corrects the velocity after the
        anchor's, if both pass the gate (default True; False: the anchor's pin alone). On the
        virtual suit a still stand on both feet (CMU 01_01, 14.0-14.6 s) let the legs' errors
        slide the non-anchor foot 3.4 cm; with both pins 2.6 cm (docs/skeleton.md)
    smoothed_accel_noise, smoothed_contact_uncertainty_m : ``accel_noise`` and
        ``contact_uncertainty_m`` of the forward pass that :func:`smooth` runs over (a recording,
        seen whole: :meth:`for_smoothing`). It sees a spell where the pin is doubtful from both
        ends, so it can trust the integrated acceleration about twice as long as the live filter
        (default 0.15 instead of 0.3) and doubt a turning foot's pin a little more (0.065
        instead of 0.05). Chosen on the virtual suit (CMU 131_01 at 0.5-2x speed and played
        backwards, the synthetic walker of the tests; docs/skeleton.md): trusting the
        acceleration more lowers the drift further but lets the feet slide more.
    landing_after_s : s, after a spell this long with no pin at all (no foot standing: a flight,
        a hop, a gap; default 0.1 s), the pins that fail the gate and are dropped
        (``drop_unsure``), until a pin is used again, do not cut :func:`smooth`'s chain (they do
        elsewhere). The prediction over the flight and the dropped landing is the pelvis node's
        acceleration alone, the model as it stands, so the backward pass may carry the first
        pin used after the landing back over them; cut at the landing, a flight's velocity
        rested on its take-off alone, whose pins are those of a foot rolling off its ball (CMU
        01_01 on the virtual suit: 0.06-0.1 m/s slow through every forward jump; drift 0.144 /
        0.176 m, 0.137 / 0.141 m with this rule, docs/skeleton.md). None: every dropped pin cuts
        it. Only the smoothed root depends on it (the forward filter's estimates do not)
    smoothed_drop_unsure : ``drop_unsure`` of that forward pass (default True: the backward pass
        corrects what the prediction got wrong over a dropped spell, and nothing is carried back
        across it; on the Bandai dance a foot landing from a hop with its ball sliding at 1.5 m/s
        stopped the root within a sample, 0.595 / 0.588 m of drift, 0.248 / 0.261 m without its pin)
    """

    accel_noise: float = 0.3
    pin_noise: float = 0.01
    contact_uncertainty_m: float = 0.05
    p_segment_node: tuple[float, float, float] = (-0.10, 0.0, 0.05)
    accel_max: float = 2.0 * GRAVITY
    gate: float | None = 4.0
    accel_time_s: float = 0.03
    both_feet: bool = True
    drop_unsure: bool = False
    max_drop_s: float = 0.2
    smoothed_accel_noise: float = 0.15
    smoothed_contact_uncertainty_m: float = 0.065
    smoothed_drop_unsure: bool = True
    landing_after_s: float | None = 0.1

    def __post_init__(self):
        if not (
            self.accel_noise > 0
            and self.pin_noise > 0
            and self.contact_uncertainty_m >= 0
            and self.smoothed_accel_noise > 0
            and self.smoothed_contact_uncertainty_m >= 0
        ):
            raise ValueError(
                "accel_noise, smoothed_accel_noise and pin_noise must be positive and the contact "
                f"uncertainties not negative, got {self.accel_noise}, {self.smoothed_accel_noise}, "
                f"{self.pin_noise}, {self.contact_uncertainty_m}, {self.smoothed_contact_uncertainty_m}"
            )
        if not self.accel_time_s >= 0:
            raise ValueError(f"accel_time_s must not be negative, got {self.accel_time_s}")
        if not self.accel_max > 0:
            raise ValueError(f"accel_max must be positive, got {self.accel_max}")
        if not self.max_drop_s >= 0:
            raise ValueError(f"max_drop_s must not be negative, got {self.max_drop_s}")
        if self.landing_after_s is not None and not self.landing_after_s >= 0:
            raise ValueError(f"landing_after_s must not be negative or None, got {self.landing_after_s}")
        if self.gate is not None and not self.gate > 0:
            raise ValueError(f"gate must be positive or None, got {self.gate}")
        if np.shape(self.p_segment_node) != (3,):
            raise ValueError(f"p_segment_node must be 3 numbers, got {self.p_segment_node!r}")

    def for_smoothing(self) -> RootVelocityParams:
        """These settings with the smoothed pass's acceleration noise and contact uncertainty."""
        return replace(
            self,
            accel_noise=self.smoothed_accel_noise,
            contact_uncertainty_m=self.smoothed_contact_uncertainty_m,
            drop_unsure=self.smoothed_drop_unsure,
        )


@dataclass
class RootVelocityState:
    """``v_node`` (2,) m/s and its variance ``var`` (m/s)^2; a fresh state knows nothing.
    ``a_prev``: the previous sample's horizontal acceleration ``(ax, ay)`` (the step from one
    sample to the next integrates the mean of both, trapezoidal), None at first. ``dropped_s``: s,
    how long the current spell of failing pins of calmer-foot flags has lasted
    (``RootVelocityParams.drop_unsure``). ``unpinned_s``: s, how long no pin has been used (no
    foot standing, then dropped pins; ``RootVelocityParams.landing_after_s``)."""

    v_node: np.ndarray = field(default_factory=lambda: np.zeros(2))
    var: float = 1.0
    a_prev: tuple[float, float] | None = None
    dropped_s: float = 0.0
    unpinned_s: float = 0.0


class PelvisMotion(NamedTuple):
    """The pelvis node's motion in the world, per sample or ``(T, 3)`` each."""

    f_world: np.ndarray  # specific force, m/s^2 (at rest (0, 0, +9.81))
    w_world: np.ndarray  # angular rate, rad/s
    r_world: np.ndarray  # node position relative to the root joint, m


def pelvis_motion(
    q_world_pelvis, q_world_sensor, gyr, acc, params: RootVelocityParams = RootVelocityParams()
) -> PelvisMotion:
    """The pelvis node's :class:`PelvisMotion` from its sensor-frame ``gyr`` (rad/s) and ``acc``
    (m/s^2), its orientation ``q_world_sensor`` and the pelvis segment's ``q_world_pelvis``
    (wxyz, same world; one sample ``(4,)`` or ``(T, 4)``)."""
    q_ws = np.asarray(q_world_sensor, dtype=float)
    q_wp = np.asarray(q_world_pelvis, dtype=float)
    g = np.asarray(gyr, dtype=float)
    a = np.asarray(acc, dtype=float)
    if (
        q_ws.shape[-1] != 4
        or q_wp.shape != q_ws.shape
        or g.shape != q_ws.shape[:-1] + (3,)
        or a.shape != g.shape
    ):
        raise ValueError(
            "q_world_pelvis and q_world_sensor must be (..., 4) and gyr and acc (..., 3) with the same "
            f"leading shape, got {q_wp.shape}, {q_ws.shape}, {g.shape}, {a.shape}"
        )
    if q_ws.ndim == 1:  # one sample, live: plain floats (numpy's overhead is 30 us per call here)
        return PelvisMotion(_rotate1(q_ws, a), _rotate1(q_ws, g), _rotate1(q_wp, params.p_segment_node))
    r = qt.rotate(q_wp, np.asarray(params.p_segment_node, dtype=float))
    return PelvisMotion(qt.rotate(q_ws, a), qt.rotate(q_ws, g), r)


def _rotate1(q, v) -> np.ndarray:
    """``qt.rotate`` of one vector by one unit quaternion (wxyz), in floats."""
    w, x, y, z = (float(c) for c in q)
    vx, vy, vz = (float(c) for c in v)
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)  # t = 2 u x v
    return np.array(
        [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)]
    )


def foot_motion(q_world_sensor, gyr, acc):
    """``(rate, accel)`` of a foot node: its angular rate (rad/s) and its horizontal acceleration
    (m/s^2, world: the horizontal part of its specific force, gravity being vertical), from its
    sensor-frame ``gyr``, ``acc`` and orientation ``q_world_sensor`` (wxyz). One sample (floats)
    or ``(..., 4)`` / ``(..., 3)`` arrays (arrays ``(...)``); what :func:`update` doubts a pin by."""
    q = np.asarray(q_world_sensor, dtype=float)
    g = np.asarray(gyr, dtype=float)
    a = np.asarray(acc, dtype=float)
    if q.shape[-1] != 4 or g.shape != q.shape[:-1] + (3,) or a.shape != g.shape:
        raise ValueError(
            "q_world_sensor must be (..., 4) and gyr and acc (..., 3) with the same leading shape, "
            f"got {q.shape}, {g.shape}, {a.shape}"
        )
    if q.ndim == 1:
        f = _rotate1(q, a)
        return math.hypot(*g), math.hypot(f[0], f[1])
    f = qt.rotate(q, a)
    return np.linalg.norm(g, axis=-1), np.hypot(f[..., 0], f[..., 1])


def update(
    params: RootVelocityParams,
    state: RootVelocityState,
    dt: float,
    pelvis: PelvisMotion,
    v_pin=None,
    foot_rate: float = 0.0,
    alternatives=(),
    history: list | None = None,
    foot_accel: float = 0.0,
    also=(),
    sure=(),
) -> np.ndarray:
    """One sample: predict over ``dt`` (s) with ``pelvis`` (one sample), correct with the pinned
    root velocity ``v_pin`` (2,) m/s if there is one (its foot turning at ``foot_rate`` rad/s and
    accelerating horizontally at ``foot_accel`` m/s^2: :func:`foot_motion`); returns the
    horizontal root velocity (2,) m/s. ``state`` is updated in place.

    ``alternatives``: ``(v_pin, foot_rate, foot_accel)`` of other feet that may be the one
    standing, used in ``v_pin``'s place when ``v_pin`` fails the gate (``params.gate``) and one
    of them passes.
    ``also``: ``(v_pin, foot_rate, foot_accel)`` of other feet that stand too; each corrects the
    estimate after ``v_pin`` if ``v_pin`` itself was used and passed and it passes the gate
    (``params.both_feet``; the caller gives them).
    ``history``: a list this sample's predicted and corrected estimates are appended to, for
    :func:`smooth`.
    ``sure``: whether each of ``v_pin``'s foot and the ``alternatives``' feet (in that order) is
    flagged by the zero-velocity test itself; a pin of a foot given as not sure that fails the
    gate, no other passing, is dropped (``params.drop_unsure``); feet not given count as sure."""
    # plain floats: this runs once per live pose, and numpy's overhead on 2-vectors is most of it
    fx, fy = float(pelvis.f_world[0]), float(pelvis.f_world[1])
    (wx, wy, wz), (rx, ry, rz) = pelvis.w_world, pelvis.r_world
    lx, ly = float(wy * rz - wz * ry), float(wz * rx - wx * rz)  # (w x r)[:2]
    vx, vy = float(state.v_node[0]), float(state.v_node[1])
    var = state.var
    broken = False  # the model did not hold here: the smoother carries nothing back across
    clipped = False
    if math.isfinite(fx + fy + lx + ly):
        n = math.hypot(fx, fy)
        if n > params.accel_max:  # a knock, a saturated sample: the part above the clip is unknown
            fx, fy = fx * params.accel_max / n, fy * params.accel_max / n
            var += ((n - params.accel_max) * dt) ** 2
            broken = clipped = True
        px, py = (fx, fy) if state.a_prev is None else state.a_prev
        vx, vy = vx + 0.5 * (fx + px) * dt, vy + 0.5 * (fy + py) * dt
        var += params.accel_noise**2 * dt
        state.a_prev = (fx, fy)
    else:  # no usable pelvis sample: nothing predicts, the pin alone decides
        lx = ly = 0.0
        var = 1.0
        state.a_prev = None
    vpx, vpy, var_p = vx, vy, var
    dropped = False  # a spell of failing pins of calmer-foot flags (``params.drop_unsure``)
    if v_pin is not None:
        use = None
        for j, (v, rate, accel) in enumerate(((v_pin, foot_rate, foot_accel), *alternatives)):
            ix, iy = float(v[0]) + lx - vx, float(v[1]) + ly - vy  # innovation
            base = params.pin_noise + params.contact_uncertainty_m * max(float(rate), 0.0)
            slide = params.accel_time_s * max(float(accel), 0.0)
            if not math.isfinite(ix + iy + base + slide):  # a NaN pin, rate or acceleration: not used
                continue
            # the gate tests the pin against the turning foot's doubt only: a foot whose
            # acceleration says it is still moving gets a softer correction, but a pin it cannot
            # explain is still caught (and nothing is smoothed back across it)
            s_gate = var + base**2
            passes = params.gate is None or ix * ix + iy * iy <= params.gate**2 * s_gate
            if use is None:
                use = (
                    ix,
                    iy,
                    var + (base + slide) ** 2,
                    passes,
                    j,
                )  # the anchor's pin (or the first usable one)
                if passes:
                    break
            elif passes:
                # the anchor's pin implies a jump the body cannot make and this foot's does not:
                # this foot is the one standing (a slow swing passes the zero-velocity test while
                # the standing foot rolls); if none agrees, the prediction is what is off
                use = (ix, iy, var + (base + slide) ** 2, passes, j)
                break
        if use is not None and not use[3]:
            broken = True  # no pin agreed with the prediction: one of them is wrong here
            if params.drop_unsure and use[4] < len(sure) and not sure[use[4]]:
                dropped = True  # a spell of failing pins of calmer-foot flags goes on
                if state.dropped_s + dt <= params.max_drop_s:
                    use = None  # a foot flagged only as the calmer one, sliding: the prediction carries on
                    if params.landing_after_s is not None and state.unpinned_s >= params.landing_after_s:
                        broken = clipped  # a flight's landing: the prediction holds across it
        if use is not None:
            ix, iy, s, passes, j = use
            gain = var / s
            vx, vy = vx + gain * ix, vy + gain * iy
            var *= 1.0 - gain
            if passes and j == 0:  # the anchor's pin held: the other standing feet's correct too
                for v, rate, accel in also:
                    ix, iy = float(v[0]) + lx - vx, float(v[1]) + ly - vy
                    base = params.pin_noise + params.contact_uncertainty_m * max(float(rate), 0.0)
                    slide = params.accel_time_s * max(float(accel), 0.0)
                    if not math.isfinite(ix + iy + base + slide):
                        continue
                    if params.gate is not None and ix * ix + iy * iy > params.gate**2 * (var + base**2):
                        continue  # this foot is not standing still after all
                    gain = var / (var + (base + slide) ** 2)
                    vx, vy = vx + gain * ix, vy + gain * iy
                    var *= 1.0 - gain
    state.v_node = np.array([vx, vy])
    state.var = var
    if v_pin is None or (dropped and use is None):
        state.unpinned_s += dt
    elif use is not None:
        state.unpinned_s = 0.0
    if dropped:
        state.dropped_s += dt
    elif state.dropped_s:
        state.dropped_s = 0.0
    if history is not None:
        history.append((vpx, vpy, var_p, vx, vy, var, lx, ly, broken))
    return np.array([vx - lx, vy - ly])


def smooth(history) -> np.ndarray:
    """Horizontal root velocities ``(K, 2)`` m/s from all ``K`` samples of a forward pass of
    :func:`update` (its ``history``): the Rauch-Tung-Striebel backward pass (module docstring).
    The last sample's is the filter's own; the others use the samples after them too."""
    K = len(history)
    out = np.empty((K, 2))
    if K == 0:
        return out
    h = history[-1]
    sx, sy = h[3], h[4]
    out[-1] = (sx - h[6], sy - h[7])
    for k in range(K - 2, -1, -1):  # floats: a 10-minute recording is 60,000 samples
        nxt, h = history[k + 1], history[k]
        if nxt[8]:
            sx, sy = h[3], h[4]
        else:
            c = h[5] / nxt[2]
            sx, sy = h[3] + c * (sx - nxt[0]), h[4] + c * (sy - nxt[1])
        out[k] = (sx - h[6], sy - h[7])
    return out
