"""Root translation from the feet: the stance foot is pinned to the floor.

Inertial suits measure orientations well and positions badly; the figure's translation
comes instead from the legs' kinematics: while a foot stands on the floor, one of its
contact points (heel, ball or knee; the lowest at that instant) does not move, so the root
is ``p_world_root = p_pin - (p_world_contact - p_world_root)`` evaluated with the pose.

Rules (streaming: each sample uses only the past):

- the *anchor* foot is the one that has stood longest; the root follows its pin;
- a foot that touches down is pinned where it is (its lowest contact point), with the
  height of the floor (``floor_z``) so the figure does not sink or float;
- the pinned contact point rolls from heel to ball (or onto the knee): when another point of the
  anchor foot becomes the lowest, it is re-pinned at its current place (no jump);
- when the anchor lifts, the other standing foot becomes the anchor, re-pinned where it was a
  sample ago (or, just touched down, where the root keeping its velocity puts it: no jump, and
  no stop); while no foot is flagged the root keeps its last velocity (``no_stance=
  "coast"``, default), or the lower foot carries the figure (``"lowest"``);
- vertically the root puts the anchor's contact point on the floor; at a switch the
  height difference is kept as an offset that decays with ``RootParams.height_tau_s``,
  so switching anchors never makes the figure hop.

With the pelvis node's motion given (``pelvis=``), the horizontal velocity is not the pin's
alone: :mod:`fusion.skeleton.root_velocity` weighs the pin by how fast its foot turns against the node's
acceleration (a foot swivelling on the floor no longer drags the figure).

Stance flags come from a zero-velocity detector (the displacement issue's ZUPT detector,
or :func:`detect_stance` here, a minimal one to swap); :func:`detect_support` adds, where
neither foot passes it, the calmer foot (a foot turning on its ball carries the body at an
angular rate well above the test's limit), except in flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fusion.skeleton import flight
from fusion.skeleton.body_model import Skeleton
from fusion.skeleton.flight import FlightParams
from fusion.skeleton.kinematics import forward_kinematics, sites_from_root
from fusion.skeleton.root_kernel import root_positions
from fusion.skeleton.root_velocity import PelvisMotion, RootVelocityParams, RootVelocityState, smooth
from fusion.skeleton.root_velocity import update as velocity_update
from fusion.skeleton.stance import StanceParams, calmness, detect_stance, detect_support

__all__ = [
    "RootParams",
    "StanceParams",
    "detect_stance",
    "detect_support",
    "calmness",
    "root_from_feet",
    "RootTracker",
    "PinnedRoot",
    "FOOT_SITES",
]

#: contact points per side (sites of :func:`fusion.skeleton.body_model.build_body`): the heel, the
#: ball (metatarsal heads), about which the foot turns at heel-off while the toes bend, and
#: the front of the knee (kneeling); the rigid foot's toe tip is for drawing only
FOOT_SITES = {s: (f"heel_{s}", f"ball_{s}", f"knee_{s}") for s in ("l", "r")}


@dataclass(frozen=True)
class RootParams:
    """Settings of :func:`root_from_feet`.

    floor_z : m, floor height in the world frame (default 0)
    height_tau_s : s, time constant of the vertical correction smoother (default 0.1 s)
    pin_to_floor : bool, pin contact points at ``floor_z`` (True) or at their own height
    no_stance : while no foot is flagged, "coast" (default) keeps the last root velocity
        (short gaps, running, jumps); "lowest" pins the lower foot (for detectors that miss
        stance samples; on CMU 131_01 with true orientations it gave 0.23 m instead of
        0.35 m drift, on the synthetic walker of the tests 0.31 m instead of 0.11 m)
    velocity : the horizontal velocity filter used when the pelvis node's motion is given
        (:mod:`fusion.skeleton.root_velocity`); without that motion, or with ``velocity=None``, the root
        follows the pin exactly and coasts on its last velocity
    smooth : :func:`root_from_feet` (a recording, seen whole) smooths that filter backwards
        (:func:`fusion.skeleton.root_velocity.smooth`, its forward pass with
        ``velocity.for_smoothing()``; default True); False: the batch root is the forward
        filter's, the live root's. The streaming :class:`RootTracker` and the live root never
        smooth.
    flight : with the pelvis node's motion given, flagged feet that its vertical motion puts
        in the air lose their flags (:mod:`fusion.skeleton.flight`: take-off, hops, jumps; default
        on); None: every flag is believed
    """

    floor_z: float = 0.0
    height_tau_s: float = 0.1
    pin_to_floor: bool = True
    no_stance: str = "coast"
    velocity: RootVelocityParams | None = RootVelocityParams()
    smooth: bool = True
    flight: FlightParams | None = FlightParams()

    def __post_init__(self):
        if self.no_stance not in ("lowest", "coast"):
            raise ValueError(f"no_stance must be 'lowest' or 'coast', got {self.no_stance!r}")


def root_from_feet(
    skeleton: Skeleton,
    q_world_segment,
    stance_l,
    stance_r,
    *,
    rate_hz: float,
    p_world_root0=None,
    params: RootParams = RootParams(),
    pelvis: PelvisMotion | None = None,
    foot_rate=None,
    foot_accel=None,
    reference: bool = False,
    contacts=None,
    stance_sure=None,
    trace: list | None = None,
) -> np.ndarray:
    """Root positions ``(T, 3)`` (m, world) that keep the standing foot in place.

    Parameters
    ----------
    skeleton : Skeleton
        Must have the sites ``heel_<s>``, ``ball_<s>`` and ``knee_<s>`` (see :func:`build_body`).
    q_world_segment : (T, S, 4) array
    stance_l, stance_r : (T,) bool arrays
        Per-sample stance flags of each foot.
    p_world_root0 : (3,) array, optional
        Root position of the first sample; default: horizontally at the origin and
        high enough that the lowest contact point touches the floor.
    pelvis : PelvisMotion of ``(T, 3)`` arrays, optional
        The pelvis node's motion (:func:`fusion.skeleton.root_velocity.pelvis_motion`); with it the
        horizontal velocity comes from :mod:`fusion.skeleton.root_velocity` (the pin, weighted by how
        fast its foot turns, and the pelvis node's acceleration), smoothed over the whole
        recording unless ``params.smooth`` is False.
    foot_rate : (T, 2) array, optional
        Angular rate (rad/s) of the left and right foot nodes, needed with ``pelvis``.
    foot_accel : (T, 2) array, optional
        Horizontal acceleration (m/s^2, world) of the left and right foot nodes, with ``pelvis``
        (default 0: not known); ``foot_rate, foot_accel = fusion.skeleton.root_velocity.foot_motion(...)``.
    reference : bool
        Step :class:`RootTracker` once per sample in Python (the reference) instead of the
        compiled loop of :mod:`fusion.skeleton.root_kernel` (the default; bit for bit the same).
    contacts : (T, 6, 3) array, optional
        The :data:`FOOT_SITES` (left, right) relative to the root, m (``sites_from_root``, made in
        blocks of samples by the caller); then ``q_world_segment`` is not used (None).
    stance_sure : (sure_l, sure_r) of (T,) bool, optional
        The flags the zero-velocity test itself gave (:func:`detect_stance` of each foot node;
        ``stance_l``/``stance_r`` may add the calmer foot): the flight test never drops these
        (:mod:`fusion.skeleton.flight`), and the velocity filter uses their pins when they fail
        its gate (``RootVelocityParams.drop_unsure``: other pins that fail it are dropped).
        Default: none: the flight test may drop any flag, and the velocity filter keeps every pin
        (none is known to be the calmer-foot rule's alone, e.g. with one foot node).
    trace : list, optional
        Gets one :meth:`PinnedRoot.pinned` per sample, ``(side, contact index)`` of the pin the
        root followed (``(None, -1)``: no foot); the reference loop runs then (the root is the
        same). For diagnostics: which foot and contact point carried the root when
        (``benchmarks/skeleton_evaluate.py --spells``).
    """
    shape = np.shape(q_world_segment if contacts is None else contacts)
    if len(shape) != 3 or (contacts is not None and (shape[1] % 2 or shape[2] != 3)):
        raise ValueError(f"q_world_segment must have shape (T, S, 4) (contacts (T, 2K, 3)), got {shape}")
    T = shape[0]
    st = {"l": np.asarray(stance_l, dtype=bool), "r": np.asarray(stance_r, dtype=bool)}
    for s, f in st.items():
        if f.shape != (T,):
            raise ValueError(f"stance_{s} must have shape ({T},), got {f.shape}")
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if pelvis is not None:
        pelvis = PelvisMotion(*(np.asarray(x, dtype=float) for x in pelvis))
        w = np.asarray(foot_rate, dtype=float) if foot_rate is not None else None
        if any(x.shape != (T, 3) for x in pelvis) or w is None or w.shape != (T, 2):
            raise ValueError(
                f"pelvis must hold three ({T}, 3) arrays and foot_rate be ({T}, 2), got "
                f"{[x.shape for x in pelvis]} and {None if w is None else w.shape}"
            )
        fa = np.zeros((T, 2)) if foot_accel is None else np.asarray(foot_accel, dtype=float)
        if fa.shape != (T, 2):
            raise ValueError(f"foot_accel must be ({T}, 2), got {fa.shape}")
    smoothing = pelvis is not None and params.velocity is not None and params.smooth
    if smoothing:
        params = replace(params, velocity=params.velocity.for_smoothing())
    tracker = RootTracker(skeleton, params=params, p_world_root0=p_world_root0)
    if contacts is None:  # a block of samples at a time
        contacts = sites_from_root(skeleton, q_world_segment, FOOT_SITES["l"] + FOOT_SITES["r"])
    c_l, c_r = np.split(np.asarray(contacts, dtype=float), 2, axis=1)  # views
    dt = 1.0 / rate_hz
    air = vz = None
    sure = (None, None) if stance_sure is None else tuple(np.asarray(f, dtype=bool) for f in stance_sure)
    if any(f is not None and f.shape != (T,) for f in sure):
        raise ValueError(f"stance_sure must be two ({T},) arrays, got {[np.shape(f) for f in sure]}")
    sure_l, sure_r = (np.ones(T, dtype=bool) if f is None else f for f in sure)  # None: every pin kept
    if pelvis is not None and params.flight is not None:  # gated once for the whole recording
        st["l"], st["r"], air, _, vz = flight.gate_stance(
            c_l, c_r, st["l"], st["r"], dt, pelvis.f_world[:, 2], pelvis.r_world[:, 2], params.flight,
            sure_l=sure[0], sure_r=sure[1],
        )  # fmt: skip
    if not reference and trace is None:
        fast = (params, pelvis, w, fa) if pelvis is not None else (params, None, None, None)
        return root_positions(
            c_l, c_r, st["l"], st["r"], dt, p_world_root0, smoothing, *fast, air, vz, (sure_l, sure_r)
        )
    history = tracker.history = [] if smoothing else None
    root = np.empty((T, 3))
    for t in range(T):
        imu = (
            None if pelvis is None else (PelvisMotion(pelvis[0][t], pelvis[1][t], pelvis[2][t]), w[t], fa[t])
        )
        gated = None if air is None else (bool(air[t, 0]), bool(air[t, 1]), float(vz[t]))
        sure_t = (bool(sure_l[t]), bool(sure_r[t]))
        root[t] = tracker.step(c_l[t], c_r[t], bool(st["l"][t]), bool(st["r"][t]), dt, imu, gated, sure_t)
        if trace is not None:
            trace.append(tracker.pinned())
    if smoothing and T > 1:  # every sample after the first took its horizontal step from the filter
        root[1:, :2] = root[0, :2] + np.cumsum(smooth(history), axis=0) * dt
    return root


class PinnedRoot:
    """The rules of :func:`root_from_feet` one sample at a time, on the feet's contact points
    relative to the root (no skeleton): what :class:`RootTracker` and the live root
    (``fusion.skeleton.live_root``) step. ``p_world_root0``: the first sample's root (default: at the
    origin, its lowest contact point on the floor). ``history``: None, or a list every step of the
    velocity filter appends to (:func:`fusion.skeleton.root_velocity.smooth`; ``root_from_feet`` keeps one)."""

    def __init__(self, params: RootParams = RootParams(), p_world_root0=None):
        self.params = params
        self._r0 = None if p_world_root0 is None else np.asarray(p_world_root0, dtype=float).reshape(3).copy()
        self.history: list | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the track; the next step starts it again."""
        self.t = 0  # samples seen
        self.p_world_root: np.ndarray | None = None if self._r0 is None else self._r0.copy()
        self.velocity = np.zeros(3)
        self.anchor: str | None = None
        self._z_off = 0.0  # decaying vertical offset that keeps the root continuous at switches
        self._since = {"l": -1, "r": -1}  # sample at which the current stance began
        self._pin: dict[str, tuple[int, np.ndarray] | None] = {"l": None, "r": None}
        self._vel = RootVelocityState()
        self._c_prev: dict[str, np.ndarray] | None = None  # the previous sample's contact points
        self._flight = flight.FlightState()

    def step(
        self,
        c_l: np.ndarray,
        c_r: np.ndarray,
        st_l: bool,
        st_r: bool,
        dt: float,
        imu=None,
        flown=None,
        sure=(False, False),
    ) -> np.ndarray:
        """Root position (3,) m of one sample; ``c_*``: the contact points of :data:`FOOT_SITES`
        relative to the root, (K, 3); ``st_*``: stance flags; ``dt`` > 0 in s; ``imu``: None or
        ``(PelvisMotion of one sample, (rate_l, rate_r)[, (accel_l, accel_r)])`` for the velocity
        filter (the feet nodes' angular rates, rad/s, and horizontal accelerations, m/s^2); with
        ``imu`` and ``RootParams.flight`` the flags go through :func:`fusion.skeleton.flight.step`
        first (live), unless ``flown`` = ``(airborne_l, airborne_r, vz)`` is given: then the flags
        are taken as already gated (:func:`root_from_feet` gates a recording at once), the two
        flags say which feet the flight test put in the air and ``vz`` (m/s) is its vertical
        velocity. With no foot standing the root's height moves with that velocity. ``sure``:
        (left, right), flags from the zero-velocity test itself, which the flight test keeps and
        whose pins the velocity filter uses even when they fail its gate."""
        prm = self.params
        c = {"l": c_l, "r": c_r}
        gated = flown is None and imu is not None and prm.flight is not None
        if gated:  # feet the pelvis node's vertical motion puts in the air do not stand
            p = imu[0]
            st_l, st_r = flight.step(
                prm.flight,
                self._flight,
                c_l,
                c_r,
                st_l,
                st_r,
                dt,
                float(p.f_world[2]),
                float(p.r_world[2]),
                sure,
            )
        st = {"l": st_l, "r": st_r}
        t = self.t
        if self.p_world_root is None:
            lowest = min(c_l[:, 2].min(), c_r[:, 2].min())
            self.p_world_root = np.array([0.0, 0.0, prm.floor_z - lowest])
        r_prev = self.p_world_root
        since, pin = self._since, self._pin
        for s in ("l", "r"):
            if st[s] and since[s] < 0:
                since[s] = t
                k = int(np.argmin(c[s][:, 2]))
                pin[s] = (k, r_prev + c[s][k])  # where it touches down
        # no foot flagged: with "lowest" the lower foot carries the figure (a missed detection)
        keep = None
        if prm.no_stance == "lowest" and not (st_l or st_r):
            keep = min(("l", "r"), key=lambda s: c[s][:, 2].min())
        for s in ("l", "r"):
            if not st[s] and s != keep:
                since[s] = -1
                pin[s] = None
        if keep is not None and since[keep] < 0:
            since[keep] = t
        standing = [s for s in ("l", "r") if since[s] >= 0]
        switched = False
        anchor = self.anchor
        if anchor not in standing:
            switched = True
            anchor = min(standing, key=lambda s: since[s]) if standing else None
            if anchor is not None:  # re-pin the new anchor: no jump, and no stop either
                k = int(np.argmin(c[anchor][:, 2]))
                pin[anchor] = (k, self._repin(anchor, k, c, r_prev, dt))
        if anchor is None:
            r = r_prev + self.velocity * dt
            vz = self._flight.vz if gated else (flown[2] if flown is not None else math.nan)
            if math.isfinite(vz):  # in the air: the flight filter's vertical velocity (ballistic)
                r[2] = r_prev[2] + vz * dt
        else:
            k, p = pin[anchor]
            k_low = int(np.argmin(c[anchor][:, 2]))
            if k_low != k:  # roll over heel -> ball, the new point pinned where it is
                p = p - c[anchor][k] + c[anchor][k_low]
                k = k_low
                pin[anchor] = (k, p)
                switched = True
            r = p - c[anchor][k]
            if prm.pin_to_floor:
                z_exact = prm.floor_z - c[anchor][k, 2]
                if t == 0:
                    self._z_off = 0.0
                elif switched:
                    self._z_off = r_prev[2] - z_exact
                else:
                    alpha = 1.0 - np.exp(-dt / prm.height_tau_s) if prm.height_tau_s > 0 else 1.0
                    self._z_off *= 1.0 - alpha
                r[2] = z_exact + self._z_off
        if imu is not None and prm.velocity is not None and t > 0:
            airborne = flown[:2] if flown is not None else self._flight.airborne if gated else (False, False)
            r = self._filtered(r, r_prev, c, anchor, dt, *imu, airborne=airborne, sure=sure)
        self._c_prev = c
        if t > 0:
            self.velocity = (r - r_prev) / dt
        self.anchor = anchor
        self.p_world_root = r
        self.t = t + 1
        return r.copy()

    def pinned(self) -> tuple[str | None, int]:
        """``(side, k)`` of the pin the last step's root followed: the anchor foot (``"l"``,
        ``"r"``) and the index of its contact point in :data:`FOOT_SITES` (0 heel, 1 ball, 2 knee);
        ``(None, -1)`` while no foot stands (the root coasts or flies)."""
        pin = self._pin.get(self.anchor) if self.anchor is not None else None
        return (None, -1) if pin is None else (self.anchor, int(pin[0]))

    def hold(self, p_world_root) -> None:
        """Put the root at ``p_world_root`` (3,) m at rest: its velocity, the velocity filter's
        and the flight test's start afresh (the live root, after a bad pose)."""
        self.p_world_root = np.asarray(p_world_root, dtype=float).reshape(3).copy()
        self.velocity = np.zeros(3)
        self._vel = RootVelocityState()
        self._flight = flight.FlightState()

    def _repin(self, anchor: str, k: int, c: dict, r_prev: np.ndarray, dt: float) -> np.ndarray:
        """Where to pin contact point ``k`` of a foot that becomes the anchor now (world, m). If it
        stood at the previous sample too, where it was then (relative to the root ``r_prev``): its
        motion since moves the root, as any pinned foot's. If it has just touched down, where the
        root keeps its velocity for this one sample puts it. Pinning it where it is now against
        ``r_prev`` would stop the figure for a sample at every switch (about 1 cm per step,
        walking)."""
        if self._c_prev is not None and 0 <= self._since[anchor] < self.t:
            return r_prev + self._c_prev[anchor][k]
        return r_prev + self.velocity * dt + c[anchor][k]

    def _filtered(
        self,
        r_pin,
        r_prev,
        c,
        anchor,
        dt: float,
        pelvis: PelvisMotion,
        foot_rate,
        foot_accel=(0.0, 0.0),
        airborne=(False, False),
        sure=(False, False),
    ) -> np.ndarray:
        """The root of this sample with its horizontal step from :mod:`fusion.skeleton.root_velocity`:
        ``r_pin`` (what the pin rules gave) keeps its height, its horizontal position becomes
        ``r_prev`` plus the filtered velocity times ``dt``, and the pins move along so that they
        stay where the root put them. The pin's velocity is measured only when the anchor foot
        also stood at the previous sample; ``c``: contact points relative to the root;
        ``foot_rate``, ``foot_accel``: (left, right) rad/s and m/s^2; ``airborne``: (left, right),
        feet the flight test puts in the air, which are no alternative to the anchor's pin."""
        c_prev, pins = self._c_prev, self._pin

        def pin_velocity(side: str, k: int) -> tuple[float, float]:  # floats: once per live pose
            now, then = c[side][k], c_prev[side][k]
            return (float(then[0] - now[0]) / dt, float(then[1] - now[1]) / dt)

        v_pin, others, also = None, (), ()
        if anchor is not None and c_prev is not None and 0 <= self._since[anchor] < self.t:
            v_pin = pin_velocity(anchor, pins[anchor][0])  # the pinned point held still since then
            other = "r" if anchor == "l" else "l"  # in case the anchor is not the foot that stands
            j = 0 if other == "l" else 1
            if not airborne[j]:
                others = ((pin_velocity(other, int(np.argmin(c[other][:, 2]))), foot_rate[j], foot_accel[j]),)
                if self.params.velocity.both_feet and 0 <= self._since[other] < self.t:
                    also = others  # both feet stand: both pins measure the root's velocity
        i = 0 if anchor == "l" else 1
        rate, accel = (foot_rate[i], foot_accel[i]) if anchor is not None else (0.0, 0.0)
        v = velocity_update(
            self.params.velocity,
            self._vel,
            dt,
            pelvis,
            v_pin,
            rate,
            others,
            self.history,
            accel,
            also,
            sure if i == 0 else (sure[1], sure[0]),  # the anchor's first
        )
        r = np.array(r_pin, dtype=float)
        r[:2] = r_prev[:2] + v * dt
        shift = r[:2] - r_pin[:2]
        for s, pin in pins.items():
            if pin is not None:
                p = pin[1].copy()
                p[:2] += shift
                pins[s] = (pin[0], p)
        return r


class RootTracker(PinnedRoot):
    """Streaming :func:`root_from_feet`: one :meth:`update` per sample, same result (the
    forward filter's: ``RootParams(smooth=False)``).

    >>> tracker = RootTracker(skeleton)
    >>> p_world_root = tracker.update(q_world_segment, stance_l, stance_r, dt)  # (S, 4) -> (3,)
    """

    def __init__(self, skeleton: Skeleton, *, params: RootParams = RootParams(), p_world_root0=None):
        self.skeleton = skeleton
        site_index = {n.name: k for k, n in enumerate(skeleton.sites)}
        try:
            self._cidx = {s: [site_index[n] for n in FOOT_SITES[s]] for s in ("l", "r")}
        except KeyError as e:
            raise ValueError(f"skeleton has no foot contact site {e.args[0]!r}") from None
        super().__init__(params, p_world_root0)

    def update(
        self,
        q_world_segment,
        stance_l: bool,
        stance_r: bool,
        dt: float,
        pelvis: PelvisMotion | None = None,
        foot_rate=(0.0, 0.0),
        foot_accel=(0.0, 0.0),
    ) -> np.ndarray:
        """Root position (3,) m for one sample of ``q_world_segment (S, 4)``; ``dt`` in s;
        ``pelvis``, ``foot_rate`` and ``foot_accel`` (left, right; rad/s, m/s^2): one sample of
        :func:`root_from_feet`'s."""
        q = np.asarray(q_world_segment, dtype=float)
        if q.shape != (len(self.skeleton.segments), 4):
            raise ValueError(
                f"q_world_segment must have shape ({len(self.skeleton.segments)}, 4), got {q.shape}"
            )
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        rel = forward_kinematics(self.skeleton, q[None]).sites[0]
        imu = None if pelvis is None else (pelvis, foot_rate, foot_accel)
        return self.step(
            rel[self._cidx["l"]], rel[self._cidx["r"]], bool(stance_l), bool(stance_r), float(dt), imu
        )
