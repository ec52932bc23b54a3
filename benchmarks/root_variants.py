"""Root drift and foot sliding beyond the one clip: CMU 131_01 played at other speeds and
backwards, and the synthetic walker of the tests, each with the recorded root (the velocity filter
smoothed over the recording, the default) and the live root's forward filter alone. Beside them,
the truth's own foot sliding, scored the same way: the truth's feet skate, and the slower the
clip plays, the more of that skating is slow enough to count as stance.

    .venv/bin/python benchmarks/root_variants.py [--motion FILE.bvh] [--seeds 0 1 2]

A variant changes the clip's ``Frame Time`` (0.5x plays it at half speed) or reverses its frames
(walking backwards, stopping first); the files are written to a temporary folder and not kept. A
slowed-down clip is not a real slow walk (its swing slows down too), so these show how the root
copes with other timing, not how people walk. Writes ``benchmarks/out/root_variants.md``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from skeleton_evaluate import DEFAULT_MOTION, use_root_rule, write_report

import fusion.evaluation.chain as evaluation
from backend.commands.evaluate import evaluate_motion
from fusion.evaluation.chain import evaluate, foot_sliding_cm, true_stance
from fusion.simulation.signal_model import SensorParams, simulate_signals
from fusion.skeleton.root_motion import root_from_feet


def variant(text: str, speed: float = 1.0, reverse: bool = False) -> str:
    """The BVH ``text`` played ``speed`` times as fast, or backwards."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("Frame Time"))
    frame_time = float(lines[i].split(":")[1])
    frames = [line for line in lines[i + 1 :] if line.strip()]
    if reverse:
        frames = frames[::-1]
    return "\n".join(lines[:i] + [f"Frame Time: {frame_time / speed:.8f}"] + frames) + "\n"


def _truth_sliding_cm(res, p_world_root, rate_hz: float) -> float:
    """The truth's own foot sliding (max, cm), in its own stance phases, as ``evaluate`` scores
    the estimate's."""
    sk, q = res.skeleton, res.q_world_segment_true
    return foot_sliding_cm(sk, q, p_world_root, *true_stance(sk, q, p_world_root, rate_hz))["max"]


def _walker(seed: int):
    from backend.testing.synthetic_walk import walk_truth

    truth = walk_truth()
    sig = simulate_signals(
        truth.gyr,
        truth.acc,
        truth.mag,
        rate_hz=truth.rate_hz,
        params=SensorParams(),
        rng=np.random.default_rng(seed),
    )
    res = evaluate(truth, sig.gyr, sig.acc, sig.mag, npose=truth.npose, facing_rad=0.0)
    root = np.asarray(truth.p_world_joint)[:, list(truth.segments).index(res.skeleton.segments[0])]
    return res, _truth_sliding_cm(res, root, truth.rate_hz)


def _clip(path: Path, seed: int):
    res, lead, _ = evaluate_motion(path, seed=seed)
    root = np.asarray(lead.p_world_joint)[lead.clip, list(lead.segments).index(res.skeleton.segments[0])]
    return res, _truth_sliding_cm(res, root, lead.rate_hz)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", type=Path, default=DEFAULT_MOTION)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    text = args.motion.read_text()
    cases = [
        ("1x", 1.0, False),
        ("0.5x", 0.5, False),
        ("0.8x", 0.8, False),
        ("1.25x", 1.25, False),
        ("2x", 2.0, False),
        ("backwards", 1.0, True),
    ]
    table: dict[tuple[str, str], list[tuple[float, float]]] = {}
    truth_slide: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, speed, reverse in cases + [("synthetic walker", 0.0, False)]:
            path = Path(tmp) / f"{name}.bvh"
            if speed:
                path.write_text(variant(text, speed, reverse))
            for rule in ("smoothed", "filter"):
                use_root_rule(rule)
                for seed in args.seeds if speed else [s + 3 for s in args.seeds]:
                    res, truth_slide[name] = _clip(path, seed) if speed else _walker(seed)
                    table.setdefault((name, rule), []).append((res.root_drift_m, res.foot_sliding_cm["max"]))
                    print(
                        name,
                        rule,
                        seed,
                        f"drift {res.root_drift_m:.3f} m, sliding max {res.foot_sliding_cm['max']:.2f} cm",
                        flush=True,
                    )
    evaluation.root_from_feet = root_from_feet
    lines = [
        f"# Root drift and foot sliding: {args.motion.name} at other speeds and backwards, seeds "
        f"{', '.join(map(str, args.seeds))} (walker: seeds {', '.join(str(s + 3) for s in args.seeds)})",
        "",
        "| motion | drift, smoothed (m) | drift, filter (m) | sliding max, smoothed (cm) | "
        "sliding max, filter (cm) | the truth's own sliding max (cm) |",
        "|---|---|---|---|---|---|",
    ]
    for name in [c[0] for c in cases] + ["synthetic walker"]:
        s, f = np.array(table[(name, "smoothed")]), np.array(table[(name, "filter")])
        lines.append(
            f"| {name} | {s[:, 0].min():.3f}-{s[:, 0].max():.3f} | {f[:, 0].min():.3f}-{f[:, 0].max():.3f} | "
            f"{s[:, 1].min():.2f}-{s[:, 1].max():.2f} | {f[:, 1].min():.2f}-{f[:, 1].max():.2f} | "
            f"{truth_slide[name]:.2f} |"
        )
    lines += [
        "",
        "Targets (on real clips): drift <= 0.10 m, sliding <= 2 cm. 'smoothed': the "
        "default of `imucap evaluate` and recordings; 'filter': `RootParams(smooth=False)`, the live root.",
    ]
    write_report("root_variants", lines)


if __name__ == "__main__":
    main()
