"""The skeleton figures of ``imucap evaluate``, side by side: orientation methods (imucap, the
paper's Kalman filter, its plain complementary filter) and root rules (the velocity filter
smoothed over the recording, as ``evaluate`` and recordings use it; the forward filter alone, as
the live root; the pin alone; without the flight test, every stance flag believed; with the pins
of sliding calmer-foot flags kept; with a flight's landing cutting the smoother's chain), one run
per seed on one machine.

    .venv/bin/python benchmarks/skeleton_evaluate.py [--motion FILE.bvh] [--seeds 0 1 2 3]

Default motion: ``../shared/data/motion/cmu_131_01_start_walk_stop.bvh`` if present, else the copy
shipped in ``backend/data``. Writes ``benchmarks/out/skeleton_evaluate.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import fusion.evaluation.chain as evaluation
from backend.commands.evaluate import evaluate_motion
from backend.suit.virtual_suit import DEMO_MOTION
from fusion.skeleton.root_motion import RootParams, root_from_feet
from fusion.skeleton.root_velocity import RootVelocityParams

ROOT = Path(__file__).resolve().parents[1]

SHARED = ROOT.parent / "shared" / "data" / "motion" / "cmu_131_01_start_walk_stop.bvh"
DEFAULT_MOTION = SHARED if SHARED.is_file() else DEMO_MOTION
VARIANTS = (
    ("imucap", "smoothed"),
    ("imucap", "filter"),
    ("imucap", "pin"),
    ("imucap", "noflight"),
    ("imucap", "keeppins"),
    ("imucap", "landcut"),
    ("paper", "smoothed"),
    ("cf", "smoothed"),
)
#: ``evaluate``'s root rules: smoothed (the default), the forward filter (live), the pin alone, no flight
#: test, a failing pin used whatever flagged its foot (the rule before ``drop_unsure``), a landing's
#: dropped pins cutting the smoother's chain (the rule before ``landing_after_s``)
ROOT_RULES = {
    "smoothed": RootParams(),
    "filter": RootParams(smooth=False),
    "pin": RootParams(velocity=None),
    "noflight": RootParams(flight=None),
    "keeppins": RootParams(velocity=RootVelocityParams(smoothed_drop_unsure=False)),
    "landcut": RootParams(velocity=RootVelocityParams(landing_after_s=None)),
}


def use_root_rule(rule: str) -> None:
    """Make ``evaluate`` (``fusion.evaluation.chain``) compute its root with ``ROOT_RULES[rule]``."""
    params = ROOT_RULES[rule]

    def root(*a, **k):
        k["params"] = params
        return root_from_feet(*a, **k)

    evaluation.root_from_feet = root


def write_report(name: str, lines: list[str]) -> None:
    """Write ``benchmarks/out/<name>.md`` and print it."""
    out = ROOT / "benchmarks" / "out" / f"{name}.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", type=Path, default=DEFAULT_MOTION)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    args = ap.parse_args()
    rows = []
    for method, rule in VARIANTS:
        use_root_rule(rule)
        figs = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            res, _, _ = evaluate_motion(args.motion, seed=seed, method=method)
            dt = time.perf_counter() - t0
            rm = res.joint_rmse_deg
            flex = max(rm[j][0] for j in ("knee_l", "knee_r", "elbow_l", "elbow_r"))
            other = max(  # NaN: a joint always near gimbal lock has no first/third angle figure
                float(np.nanmax(v if j not in ("knee_l", "knee_r", "elbow_l", "elbow_r") else v[1:]))
                for j, v in rm.items()
            )
            figs.append(
                (flex, other, res.root_drift_m, res.foot_sliding_cm["max"], res.foot_sliding_cm["median"], dt)
            )
            print(
                method,
                rule,
                seed,
                f"drift {res.root_drift_m:.3f} m, sliding {res.foot_sliding_cm['max']:.2f} cm, "
                f"knee/elbow flexion {flex:.2f} deg, other {other:.2f} deg, {dt:.1f} s",
                flush=True,
            )
        rows.append((method, rule, np.array(figs)))
    evaluation.root_from_feet = root_from_feet

    def rng(a, fmt="{:.3f}"):
        return f"{fmt.format(a.min())}-{fmt.format(a.max())}"

    lines = [
        f"# imucap evaluate: {args.motion.name}, seeds {', '.join(map(str, args.seeds))}",
        "",
        "| orientation | root | knee/elbow flexion RMSE, worst (deg) | other joints, worst (deg) | "
        "root drift (m) | sliding max (cm) | sliding median (cm) | s per run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, rule, f in rows:
        lines.append(
            f"| {method} | {rule} | {rng(f[:, 0], '{:.2f}')} | {rng(f[:, 1], '{:.2f}')} | "
            f"{rng(f[:, 2])} (mean {f[:, 2].mean():.3f}) | {rng(f[:, 3], '{:.2f}')} | "
            f"{rng(f[:, 4], '{:.2f}')} | {f[:, 5].mean():.1f} |"
        )
    lines += [
        "",
        "Targets: flexion <= 3 deg, other joints <= 5 deg, drift <= 0.10 m, sliding <= 2 cm. "
        "'smoothed': `fusion.skeleton.root_velocity` with the pelvis node, smoothed over the "
        "recording (the default); 'filter': its forward pass alone (`RootParams(smooth=False)`, the live "
        "root); 'pin': `RootParams(velocity=None)`; 'noflight': `RootParams(flight=None)` (no "
        "`fusion.skeleton.flight` test: a flagged foot stands even where the pelvis node's height "
        "puts it in the air); 'keeppins': `RootVelocityParams(smoothed_drop_unsure=False)` (a pin that fails "
        "the velocity filter's gate is used even when only the calmer-foot rule flagged its foot); "
        "'landcut': `RootVelocityParams(landing_after_s=None)` (a flight's landing, its pins dropped, "
        "cuts the smoother's chain: the flight rests on its take-off alone).",
    ]
    write_report("skeleton_evaluate", lines)


if __name__ == "__main__":
    main()
