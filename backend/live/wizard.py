"""The calibration wizard, server side: one continuous capture, steps marked in it, checks.

``start`` begins a calibration session (its raw data is recorded like any recording) and
collects the samples of every node of one actor: the suit (gateway) given, or the first that
delivers; its windows are on that suit's clock (several suits' clocks differ). Each step
(``still``, ``rotate``, ``npose``, ``tpose``, ``walk``) marks a capture window of its duration on the sample clock; progress is the part of the window
captured so far. When a window is complete its quick check runs (still: gyro bias; rotate:
magnetometer fit per node); a refusal is kept with its instruction. ``result`` runs
:func:`fusion.calibration.procedure.calibrate_recording` on the whole capture with the
windows as phases; ``accept`` applies it to the live pipeline as the calibrated actor's own
(and the default when there is none or no other actor; ``backend/server/routers/calibration.py``) and
saves it; ``redo`` drops a step (or everything) so it can be captured again.

Nodes that bring their own orientation (SlimeVR trackers, of one board or several) are
calibrated from those orientations: imucap's filter is not run for them, their gyro bias and
magnetometer are skipped (the still and rotate steps say so, naming them); the N-pose/T-pose
mounting and the facing apply as for any suit. In a mixed actor (trackers next to nodes imucap
fuses) only the trackers skip: the other nodes' gyro bias and magnetometer are fitted, imucap
fuses them, and the heading is per node (from the walk or the T-pose) for all.

The result also measures the legs from the walk (:func:`walk_legs`: the feet's zero-velocity
displacement against the calibrated leg orientations); the walk step's ``quality.legs`` holds
them (or ``{"unavailable": why}``), saved with the accepted calibration's steps, for
``POST /api/actors/{id}/estimate`` with ``"from": "walk"``.
"""

from __future__ import annotations

import time

import numpy as np

from backend.ingest.samples import SampleBatch
from backend.sessions.processing import align
from fusion.calibration.gyro_bias import estimate_gyro_bias
from fusion.calibration.magnetometer import fit_magnetometer
from fusion.calibration.result import CalibrationRefused, CalibrationResult
from fusion.math import quaternion as qt
from fusion.skeleton.walk_legs import LEG_SEGMENTS, WalkLegs, WalkLegsError, legs_from_walk

__all__ = ["CalibrationWizard", "WizardError", "STEPS", "DEFAULT_DURATION_S", "walk_legs"]

STEPS = ("still", "rotate", "npose", "tpose", "walk")
DEFAULT_DURATION_S = {"still": 3.0, "rotate": 30.0, "npose": 3.0, "tpose": 3.0, "walk": 6.0}
INSTRUCTIONS = {
    "still": "stand completely still (or lay the nodes down) until the bar is full",
    "rotate": "slowly turn every node through all directions (a figure of eight in each hand) until the bar is full",
    "npose": "stand upright, arms hanging, palms on the thighs, feet parallel, looking ahead; hold still",
    "tpose": "raise both arms sideways to horizontal, palms down; hold still",
    "walk": "stand still for a second, walk 4-6 steps straight forward, then stand still again",
}
MAX_CAPTURE_S = 300.0


class WizardError(RuntimeError):
    """A request that does not fit the wizard's state; the message says what to do (HTTP 409)."""


def _mag_of(cal: CalibrationResult, segments) -> tuple[np.ndarray, np.ndarray]:
    """``(hard_iron (N, 3), soft_iron (N, 3, 3))`` of ``cal`` for ``segments`` (identity where it
    has no node)."""
    nodes = [cal.for_segment(s) for s in segments]
    return np.array([n.mag_hard_iron for n in nodes]), np.array([n.mag_soft_iron for n in nodes])


def walk_legs(result: CalibrationResult, q_world_sensor, gyr, acc, segments, rate_hz: float, walk: slice):
    """The legs measured from the calibration's walk (:func:`fusion.skeleton.walk_legs.legs_from_walk`)
    with the calibrated orientations ``q_world_sensor (T, N, 4)`` and the signals ``gyr``, ``acc``
    ``(T, N, 3)`` of ``segments``: a ``WalkLegs``, or a message saying why the walk could not
    measure them."""
    segments = list(segments)
    need = [s for s in (*LEG_SEGMENTS, "foot_l", "foot_r") if s not in segments]
    if need:
        return f"no node on {', '.join(need)}: the walk measures the legs with nodes on both legs and feet"
    q_seg = result.segment_orientations(q_world_sensor[walk])
    use = [s for s in ("pelvis", *LEG_SEGMENTS) if s in segments]
    feet = [segments.index("foot_l"), segments.index("foot_r")]
    g, _, _ = result.correct_imu(gyr=gyr[walk])
    q_foot = qt.mul(result.q_world_ref[feet], q_world_sensor[walk][:, feet])
    try:
        return legs_from_walk(
            {s: q_seg[:, segments.index(s)] for s in use},
            g[:, feet],
            acc[walk][:, feet],
            q_foot,
            rate_hz=rate_hz,
        )
    except WalkLegsError as exc:
        return str(exc)


class CalibrationWizard:
    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.state = "idle"  # idle, capturing, result, accepted
        self.session_id: str | None = None
        self.facing_rad: float | None = None
        self.actor: int | None = None  # the gateway id of the suit being calibrated
        self.steps: dict[str, dict] = {}
        self.current: str | None = None
        self.result: CalibrationResult | None = None
        self.result_error: dict | None = None
        self._data: dict[tuple[int, int], dict] = {}
        self._segments: dict[tuple[int, int], str] = {}
        self._rate: dict[tuple[int, int], float] = {}
        self._q_own: np.ndarray | None = None  # (T, N, 4) of the last aligned(); NaN: imucap fuses
        self.t_latest: float | None = None
        self.t_first: float | None = None
        self.started = None

    # ---- capture ----------------------------------------------------------------------------------
    def begin(self, session_id: str, facing_deg: float | None, actor: int | None = None) -> None:
        """Start capturing the suit of gateway ``actor`` (None: the first whose samples arrive)."""
        self.reset()
        self.state = "capturing"
        self.session_id = session_id
        self.facing_rad = None if facing_deg is None else float(np.deg2rad(facing_deg))
        self.actor = actor
        self.started = time.time()

    def on_samples(self, batch: SampleBatch) -> None:
        """Ingest sample listener (only while capturing; only the calibrated actor's samples)."""
        if self.state != "capturing" or not len(batch):
            return
        if self.actor is None:
            self.actor = batch.gateway_id
        elif batch.gateway_id != self.actor:
            return
        if self.t_first is not None and self.t_latest - self.t_first > MAX_CAPTURE_S:
            return
        for n in np.unique(batch.node):
            key = (batch.gateway_id, int(n))
            sel = batch.node == n
            d = self._data.setdefault(key, {"t": [], "gyr": [], "acc": [], "mag": [], "q": []})
            for k in ("t", "gyr", "acc", "mag"):
                d[k].append(getattr(batch, k)[sel])
            own = batch.q_world_sensor
            d["q"].append(np.full((int(sel.sum()), 4), np.nan) if own is None else own[sel])
        tmax = float(batch.t.max())
        self.t_latest = tmax if self.t_latest is None else max(self.t_latest, tmax)
        if self.t_first is None:
            self.t_first = float(batch.t.min())
        if self.current is not None:
            st = self.steps[self.current]
            st["progress"] = float(np.clip((self.t_latest - st["t_start"]) / st["duration_s"], 0.0, 1.0))
            if self.t_latest >= st["t_end"]:
                st["state"] = "captured"
                self.current = None
                self._check_step(st)

    def set_configs(self, configs: dict) -> None:
        for (gw, n), cfg in configs.items():
            if cfg.segment is not None:
                self._segments[(gw, n)] = cfg.segment
                self._rate[(gw, n)] = float(cfg.rate_hz)
            else:  # unassigned from the studio
                self._segments.pop((gw, n), None)

    def start_step(self, step: str, duration_s: float | None, lead_s: float = 0.0) -> dict:
        """Start the window of ``step``, ``lead_s`` s from now on the sample clock (the demo suit
        needs a moment to switch to the action)."""
        if step not in STEPS:
            raise ValueError(f"unknown step {step!r}; the steps are {', '.join(STEPS)}")
        if self.state != "capturing":
            raise WizardError("start the calibration first (POST /api/calibration/start)")
        if self.current is not None:
            raise WizardError(f"the step '{self.current}' is still capturing; wait until it is done")
        if self.t_latest is None:
            raise WizardError(
                "no node has sent data yet: switch the suit on and wait for its nodes to appear"
            )
        d = DEFAULT_DURATION_S[step] if duration_s is None else float(duration_s)
        if not 0.5 <= d <= 120:
            raise ValueError(f"duration_s must be between 0.5 and 120 s, got {d}")
        self.result = None
        t0 = self.t_latest + max(0.0, float(lead_s))
        self.steps[step] = {
            "step": step,
            "state": "capturing",
            "duration_s": d,
            "t_start": t0,
            "t_end": t0 + d,
            "progress": 0.0,
            "instruction": INSTRUCTIONS[step],
            "quality": None,
            "refused": None,
        }
        self.current = step
        return self.public_step(step)

    def redo(self, step: str | None) -> None:
        if step is None:
            for s in list(self.steps):
                del self.steps[s]
            self.current = None
        elif step in self.steps:
            if self.current == step:
                self.current = None
            del self.steps[step]
        self.result, self.result_error = None, None
        if self.state == "result":
            self.state = "capturing"

    # ---- data -----------------------------------------------------------------------------------
    def aligned(self):
        """``(t_grid, gyr, acc, mag (T, N, 3), segments, rate)`` of the capture so far
        (:meth:`own_orientation` has the nodes' own orientations on the same grid)."""
        keys = [k for k in sorted(self._data) if k in self._segments]
        seen, use = set(), []
        for k in keys:
            if self._segments[k] not in seen:
                seen.add(self._segments[k])
                use.append(k)
        if not use:
            raise WizardError("no node with a known segment has sent data yet")
        cat = {k: {a: np.concatenate(v) for a, v in self._data[k].items()} for k in use}
        rate = max(self._rate[k] for k in use)
        t0 = max(cat[k]["t"][0] for k in use)
        t1 = min(cat[k]["t"][-1] for k in use)
        T = int(np.floor((t1 - t0) * rate)) + 1
        if T < 2:
            raise WizardError("too little data captured yet")
        grid = t0 + np.arange(T) / rate
        out = {a: np.empty((T, len(use), 3)) for a in ("gyr", "acc", "mag")}
        self._q_own = np.empty((T, len(use), 4))
        for j, k in enumerate(use):
            i = align(cat[k]["t"], grid)
            for a in out:
                out[a][:, j] = cat[k][a][i]
            self._q_own[:, j] = cat[k]["q"][i]
        return grid, out["gyr"], out["acc"], out["mag"], [self._segments[k] for k in use], rate

    def own_orientation(self) -> np.ndarray | None:
        """``q_world_sensor (T, N, 4)`` of the last :meth:`aligned` when some node brought its own
        (SlimeVR trackers; NaN throughout in the columns of the nodes imucap fuses), else None."""
        own = self.own_nodes()
        if not own.any():
            return None
        q = self._q_own.copy()
        q[:, ~own] = np.nan
        return q

    def own_nodes(self) -> np.ndarray:
        """``(N,)`` bool: the nodes of the last :meth:`aligned` that brought their own orientation
        in every sample."""
        q = self._q_own
        return np.zeros(0, bool) if q is None else np.isfinite(q).all(axis=(0, 2))

    def _slice(self, grid, step: str) -> slice | None:
        st = self.steps.get(step)
        if st is None or st["state"] == "capturing":
            return None
        a = int(np.searchsorted(grid, st["t_start"]))
        b = int(np.searchsorted(grid, st["t_end"]))
        return slice(a, b) if b - a >= 2 else None

    def _check_step(self, st: dict) -> None:
        try:
            grid, gyr, acc, mag, segs, rate = self.aligned()
            sl = self._slice(grid, st["step"])
            if sl is None:
                raise WizardError("the window holds too few samples: repeat the step")
            own = self.own_nodes()
            skipped = [s for s, o in zip(segs, own) if o]
            fused = [j for j, o in enumerate(own) if not o]
            if st["step"] in ("still", "rotate") and skipped and not fused:
                st["quality"] = {"skipped": "the trackers fuse on board: no gyro bias or magnetometer to fit"}
            elif st["step"] == "still":
                names = [segs[j] for j in fused]
                r = estimate_gyro_bias(gyr[sl][:, fused], acc[sl][:, fused], rate_hz=rate, node_names=names)
                st["quality"] = r.quality()
            elif st["step"] == "rotate":
                st["quality"] = {
                    segs[j]: fit_magnetometer(mag[sl, j], node_name=segs[j]).quality() for j in fused
                }
            if skipped and fused and st["step"] in ("still", "rotate"):
                st["quality"]["skipped"] = {
                    "nodes": skipped,
                    "why": "these trackers fuse on board: no gyro bias or magnetometer to fit",
                }
            st["state"] = "done"
        except (CalibrationRefused, WizardError) as exc:
            st["state"] = "refused"
            st["refused"] = {
                "message": str(exc),
                "step": getattr(exc, "step", st["step"]),
                "node": getattr(exc, "node", None),
            }

    def compute(self, in_force: CalibrationResult | None = None) -> CalibrationResult:
        """The calibration from the captured steps. WizardError / CalibrationRefused otherwise.

        Without the ``rotate`` step (the quick wizard) the magnetometer calibration of
        ``in_force`` (the actor's calibration in force), segment by segment, is kept."""
        from fusion.calibration.procedure import calibrate_recording

        if self.state not in ("capturing", "result"):
            raise WizardError("start the calibration first (POST /api/calibration/start)")
        if self.current is not None:
            raise WizardError(f"the step '{self.current}' is still capturing; wait until it is done")
        refused = [s for s, v in self.steps.items() if v["state"] == "refused"]
        if refused:
            raise WizardError(f"redo the refused step(s) first: {', '.join(refused)}")
        if "npose" not in self.steps:
            raise WizardError("the N-pose step is missing: run step 'npose'")
        grid, gyr, acc, mag, segs, rate = self.aligned()
        sl = {s: self._slice(grid, s) for s in STEPS}
        reference = "pelvis" if "pelvis" in segs else segs[0]
        q_own, own = self.own_orientation(), self.own_nodes()
        gyr, mag = gyr.copy(), mag.copy()
        gyr[:, own], mag[:, own] = 0.0, 0.0  # trackers: no gyro bias to find, no magnetometer
        fused = np.flatnonzero(~own)
        rotate = sl["rotate"]
        try:
            result, q_world_sensor = calibrate_recording(
                gyr,
                acc,
                None if not len(fused) else mag,
                q_world_sensor=q_own,
                rate_hz=rate,
                segments=segs,
                npose=sl["npose"],
                still=sl["still"],
                walk=sl["walk"],
                tpose=sl["tpose"],
                mag_windows=None if rotate is None or not len(fused) else {int(j): rotate for j in fused},
                mag_kept=None
                if not len(fused) or rotate is not None or in_force is None
                else _mag_of(in_force, segs),
                facing_rad=self.facing_rad,
                reference=reference,
            )
        except CalibrationRefused as exc:
            self.result_error = {"message": str(exc), "step": exc.step, "node": exc.node}
            raise
        self.result, self.result_error = result, None
        self.state = "result"
        if sl["walk"] is not None:  # the legs measured by the walk, kept with the step
            st = self.steps["walk"]
            if q_own is not None:
                legs = {"unavailable": "the trackers fuse on board: no foot signals to integrate"}
            else:
                legs = walk_legs(result, q_world_sensor, gyr, acc, segs, rate, sl["walk"])
                legs = legs.quality() if isinstance(legs, WalkLegs) else {"unavailable": legs}
            st["quality"] = {**(st["quality"] or {}), "legs": legs}
        return result

    # ---- views ------------------------------------------------------------------------------------
    def public_step(self, step: str) -> dict:
        st = self.steps[step]
        return {
            k: st[k] for k in ("step", "state", "duration_s", "progress", "instruction", "quality", "refused")
        }

    def next_instruction(self) -> str:
        if self.state == "idle":
            return "start the calibration"
        if self.current:
            return INSTRUCTIONS[self.current]
        for s in ("still", "npose"):
            if s not in self.steps:
                return f"next: step '{s}' ({INSTRUCTIONS[s]})"
        if "walk" not in self.steps and self.facing_rad is None and "tpose" not in self.steps:
            return f"next: step 'walk' ({INSTRUCTIONS['walk']}), or start again with facing_deg"
        return "compute the result (POST /api/calibration/result)"

    def status(self) -> dict:
        q = None if self.result is None else self.result.to_dict()["quality"]
        return {
            "state": self.state,
            "session_id": self.session_id,
            "actor": self.actor,
            "current_step": self.current,
            "steps": {s: self.public_step(s) for s in self.steps},
            "facing_deg": None if self.facing_rad is None else float(np.rad2deg(self.facing_rad)),
            "captured_s": 0.0 if self.t_first is None else round(self.t_latest - self.t_first, 3),
            "instruction": self.next_instruction(),
            "result_quality": q,
            "result_error": self.result_error,
        }
