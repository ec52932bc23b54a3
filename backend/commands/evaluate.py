"""``imucap evaluate``: the whole chain on a virtual suit, scored against the motion's truth.

The virtual suit (``fusion.simulation.motion_imu``) wears the motion with random mountings; it holds
an N-pose for 2 s first (``fusion.evaluation.chain.prepend_npose``); the MPU9250 error model
adds noise and bias (``fusion.simulation.signal_model``); then calibration (gyro bias and N-pose
mounting, facing entered), orientation filter, skeleton and root motion run as on a real
suit, and the figures of ``fusion.evaluation.chain`` are printed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.options import add_motion_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score calibration, fusion and skeleton on a virtual suit against a BVH motion",
        description=(
            "Run the virtual suit offline on a BVH motion (noise, bias and random mounting rotations "
            "on), a simulated calibration (the suit holds an N-pose first), the fusion and the "
            "skeleton, and print the error against the motion's own truth: joint-angle RMSE per "
            "joint (deg), root horizontal drift (m), foot sliding during stance (cm), and the "
            "calibration's quality figures."
        ),
    )
    add_motion_option(p)
    add_map_option(p)
    p.add_argument("--seed", type=int, default=0, help="random seed: mounting, noise, bias (default 0)")
    p.add_argument(
        "--hands",
        action="store_true",
        help="nodes on every phalanx too (procedural fingers if the BVH has none)",
    )
    p.add_argument("--method", default="imucap", help="orientation method (default imucap)")
    p.add_argument("--rate", type=float, default=100.0, help="node sample rate, Hz (default 100)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="save the paper's Fig. 25 as PNG: elbow flexion, truth vs this method vs the complementary filter",
    )
    p.set_defaults(func=run)


def add_map_option(p: argparse.ArgumentParser) -> None:
    """``--map FILE.json``: imucap segment -> the BVH's joint name (also used by ``simulate``)."""
    p.add_argument(
        "--map",
        type=Path,
        default=None,
        metavar="FILE.json",
        help=(
            'which BVH joint drives each segment, e.g. {"pelvis": "MyHips", "thigh_l": "LeftThigh", ...} '
            "(default: detected from the joint names: CMU, Daz/Poser, Unity/VRM, Mixamo, HumanIK, Rigify)"
        ),
    )


def read_map(path: Path | None) -> dict | None:
    """The ``--map`` file's object, None without one; CliError saying what to fix."""
    if path is None:
        return None
    from fusion.simulation.bvh_names import MAP_FORMAT

    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise CliError(f"cannot read --map {path}: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise CliError(f"--map {path} is not valid JSON ({exc}); write an object like {MAP_FORMAT}") from None
    if not isinstance(data, dict):
        raise CliError(f"--map {path} must hold one JSON object, like {MAP_FORMAT}")
    return data


def load_motion(motion_path: Path, joint_map: dict | None = None):
    """Parse a BVH file, with its segments named by ``joint_map`` (``--map``) if given;
    ValueError on bad input."""
    from fusion.simulation.bvh import parse_bvh, with_map

    bvh = parse_bvh(motion_path.read_text())
    return with_map(bvh, joint_map) if joint_map is not None else bvh


def bvh_summary(bvh) -> dict:
    """How a BVH was read: naming convention, unit (m per file unit), frame rate, which joint
    drives each segment, one line per composition (joints the body model does not have) and one
    per coupled joint (joints the body model has but no node measures: neck, clavicles, toes)."""
    from fusion.simulation.bvh import guess_unit_m, segment_map
    from fusion.simulation.bvh_names import coupling_notes

    sm = segment_map(bvh)
    return {
        "convention": sm.convention,
        "unit_m": guess_unit_m(bvh),
        "rate_hz": round(bvh.rate_hz, 3),
        "frames": bvh.n_frames,
        "segments": sm.joint_names(bvh.names),
        "compositions": list(sm.notes),
        "coupled": list(coupling_notes(bvh, sm.seg_joint)),
    }


def evaluate_motion(
    motion, *, seed: int = 0, hands: bool = False, method: str = "imucap", rate_hz: float = 100.0
):
    """Returns ``(EvaluationResult, LeadIn, measured signals)``; ``motion`` is a BVH file's
    path or a parsed :class:`fusion.simulation.bvh.Bvh`; raises ValueError on bad input."""
    import numpy as np

    from fusion.evaluation.chain import evaluate, prepend_npose
    from fusion.simulation.motion_imu import MotionImuParams, suit_motion
    from fusion.simulation.signal_model import SensorParams, simulate_signals
    from fusion.skeleton.node_map import default_node_map

    bvh = load_motion(motion) if isinstance(motion, Path) else motion
    rng = np.random.default_rng(seed)
    motion = suit_motion(bvh, MotionImuParams(rate_hz=rate_hz, hands=hands), rng=rng)
    lead = prepend_npose(motion)
    sig = simulate_signals(lead.gyr, lead.acc, lead.mag, rate_hz=rate_hz, params=SensorParams(), rng=rng)
    res = evaluate(
        lead, sig.gyr, sig.acc, sig.mag, npose=lead.npose, facing_rad=lead.facing_rad, method=method,
        clip=lead.clip, node_map=default_node_map("full") if hands else None,
    )  # fmt: skip
    return res, lead, sig


def _summary(d: dict) -> dict:
    q = d["calibration_quality"]
    out = {}
    if "gyro_bias" in q:
        out["gyro_noise_deg_s_max"] = round(max(q["gyro_bias"]["noise_deg_s"]), 3)
        out["still_rotation_deg_s_max"] = round(max(q["gyro_bias"]["spread_deg_s"]), 2)
    if "npose" in q:
        out["npose_motion_deg_max"] = round(max(q["npose"]["motion_deg"]), 2)
        out["npose_tilt_correction_deg_max"] = round(max(q["npose"]["tilt_correction_deg"]), 2)
    if "heading" in q:
        out["heading_mode"] = q["heading"]["mode"]
    return out


def run(args: argparse.Namespace) -> int:
    from backend.suit.virtual_suit import DEMO_MOTION
    from fusion.orientation import METHODS

    motion = args.motion or DEMO_MOTION
    if not motion.is_file():
        raise CliError(f"motion file {motion} not found")
    if args.method not in METHODS:
        raise CliError(f"unknown method {args.method!r}; choose one of {', '.join(METHODS)}")
    if args.plot is not None and not args.plot.parent.is_dir():
        raise CliError(f"folder of --plot {args.plot.parent} does not exist")
    joint_map = read_map(args.map)
    try:
        bvh = load_motion(motion, joint_map)
        bvh_info = bvh_summary(bvh)
        res, lead, sig = evaluate_motion(
            bvh, seed=args.seed, hands=args.hands, method=args.method, rate_hz=args.rate
        )
    except ValueError as exc:  # includes CalibrationRefused
        raise CliError(str(exc)) from None
    d = res.to_dict()
    d["motion"] = str(motion)
    d["seed"] = args.seed
    d["bvh"] = bvh_info
    d["calibration_summary"] = _summary(d)
    if args.plot is not None:
        _plot(args.plot, res, lead, sig, args.method)
        d["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(d))
        return 0
    print(
        f"imucap evaluate: {motion.name}, seed {args.seed}, method {args.method}, {len(lead.segments)} nodes"
    )
    print(
        f"BVH: {bvh_info['convention']} joint names, {bvh_info['frames']} frames at {bvh_info['rate_hz']:g} Hz, "
        f"unit {bvh_info['unit_m']:.6g} m"
    )
    for line in bvh_info["compositions"]:
        print(f"  {line}")
    print("coupled (no node; not scored, the joint angles above span them):")
    for line in bvh_info["coupled"]:
        print(f"  {line}")
    print(
        f"{'joint':<22} {'angle 1':>8} {'angle 2':>8} {'angle 3':>8} {'rotation':>8}"
        "   (RMSE, deg; names in docs/joint_angles.md)"
    )
    from fusion.evaluation.chain import LOCK_MARGIN_DEG
    from fusion.skeleton.joint_angles import ALL_JOINTS

    names = {j.name: j.names for j in ALL_JOINTS}
    rot = d["joint_rotation_rmse_deg"]
    lock = d["near_lock_fraction"]

    def cell(x):
        return f"{'-':>8}" if x is None else f"{x:8.2f}"

    for j, v in d["joint_rmse_deg"].items():
        note = f", angles 1 and 3 without {100 * lock[j]:.1f} % near gimbal lock" if j in lock else ""
        print(
            f"{j:<22} {cell(v[0])} {cell(v[1])} {cell(v[2])} {cell(rot.get(j))}   {'/'.join(names[j])}{note}"
        )
    if lock:
        print(
            f"  (near gimbal lock: the true middle angle within {LOCK_MARGIN_DEG:g} deg of +-90 deg, where angles 1 "
            "and 3 are not separable; rotation: the angle between the true and estimated joint rotations)"
        )
    print(f"root horizontal drift over the clip: {d['root_drift_m']:.3f} m")
    fs = d["foot_sliding_cm"]
    print(
        f"foot sliding in stance: median {fs['median']:.2f} cm, max {fs['max']:.2f} cm over {fs['phases']} stance phases"
    )
    print("calibration: " + ", ".join(f"{k} {v}" for k, v in d["calibration_summary"].items()))
    return 0


def _plot(path: Path, res, lead, sig, method: str) -> None:
    """Paper Fig. 25: elbow angle over time, truth against ``method`` against the paper's
    complementary filter (same calibration, orientation method ``cf``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from fusion.evaluation.chain import evaluate
    from fusion.skeleton.joint_angles import joint_angles

    cf = evaluate(lead, sig.gyr, sig.acc, sig.mag, npose=lead.npose, facing_rad=lead.facing_rad,
                  method="cf", clip=lead.clip)  # fmt: skip
    sk = res.skeleton
    t = np.arange(res.q_world_segment_true.shape[0]) / lead.rate_hz
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, side in zip(axes, "lr"):
        j = f"elbow_{side}"
        for q, label, style in ((res.q_world_segment_true, "truth (motion capture)", "k-"),
                                (res.q_world_segment_est, f"imucap ({method})", "C0-"),
                                (cf.q_world_segment_est, "complementary filter (cf)", "C3--")):  # fmt: skip
            ax.plot(t, np.rad2deg(joint_angles(sk, q)[j][:, 0]), style, lw=1, label=label)
        r1 = res.joint_rmse_deg[j][0]
        r2 = cf.joint_rmse_deg[j][0]
        ax.set_title(f"{j} flexion: RMSE {method} {r1:.2f} deg, cf {r2:.2f} deg", fontsize=10)
        ax.set_ylabel("deg")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time in the clip (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
