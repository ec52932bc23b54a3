"""Where the recorded root's drift comes from: ``imucap evaluate``'s root replayed spell by spell.

A spell is a run of samples over which the root followed one pin (the same foot, the same contact
point: heel, ball or knee, and the same kind of flag: the zero-velocity test's own, "sure", or the
calmer-foot rule's alone), or no pin at all (no foot standing: the root coasts or flies). For each
spell: how much the horizontal error against the truth grew over it, how long it lasted, and how
fast the truth's own contact point under that pin moved (the median over the spell; a pin assumes
0). The spells are listed worst first, then summed by kind.

    .venv/bin/python benchmarks/root_spells.py [--motion FILE.bvh ...] [--seeds 0 1] [--top 12]

Default: every BVH in ``../shared/data/motion`` but the 75-frame clip. Writes
``benchmarks/out/root_spells.md``.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from skeleton_evaluate import ROOT, write_report

import fusion.evaluation.chain as evaluation
from backend.commands.evaluate import evaluate_motion
from fusion.skeleton.kinematics import forward_kinematics
from fusion.skeleton.root_motion import FOOT_SITES, root_from_feet

MOTIONS = ROOT.parent / "shared" / "data" / "motion"
POINTS = ("heel", "ball", "knee")


def replay(motion: Path, seed: int):
    """``evaluate``'s chain on ``motion`` with ``seed``, its root replayed with a trace: returns
    ``(spells, rate_hz)``, each spell ``(t0, t1, side, k, sure, de (2,), truth speed or NaN)``,
    samples ``t0..t1`` of the clip, ``de`` the growth of the horizontal error over the spell (m)."""
    seen = {}

    def capture(*a, **k):
        seen["args"], seen["kwargs"] = a, k
        return root_from_feet(*a, **k)

    evaluation.root_from_feet = capture
    try:
        res, lead, _ = evaluate_motion(motion, seed=seed)
    finally:
        evaluation.root_from_feet = root_from_feet
    a, k = seen["args"], seen["kwargs"]
    trace: list = []
    root = root_from_feet(*a, **k, trace=trace)
    sk, rate = a[0], k["rate_hz"]
    p_true = np.asarray(lead.p_world_joint, dtype=float)[lead.clip, list(lead.segments).index(sk.segments[0])]
    e = (root[:, :2] - root[0, :2]) - (p_true[:, :2] - p_true[0, :2])
    names = [s.name for s in sk.sites]
    sites = forward_kinematics(sk, res.q_world_segment_true, p_true).sites
    sure = k.get("stance_sure")
    T = len(e)

    def kind(t):
        side, j = trace[t]
        is_sure = None if side is None or sure is None else bool(sure["lr".index(side)][t])
        return side, j, is_sure

    spells, t = [], 0
    while t < T:
        key, u = kind(t), t
        while u + 1 < T and kind(u + 1) == key:
            u += 1
        side, j, is_sure = key
        speed = np.nan
        if side is not None:
            pt = sites[t : u + 2, names.index(FOOT_SITES[side][j]), :2]
            if len(pt) > 1:
                speed = float(np.median(np.linalg.norm(np.diff(pt, axis=0), axis=1)) * rate)
        spells.append((t, u, side, j, is_sure, e[min(u + 1, T - 1)] - e[t], speed))
        t = u + 1
    return spells, rate


def label(side, j, is_sure) -> str:
    if side is None:
        return "no pin"
    return f"{POINTS[j]}, {'sure' if is_sure else 'calmer foot'}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = sorted(p for p in MOTIONS.glob("*.bvh") if "75frames" not in p.name)
    ap.add_argument("--motion", type=Path, nargs="+", default=default)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args()
    lines = ["# Where the recorded root's drift comes from (`imucap evaluate`, spell by spell)", ""]
    for motion in args.motion:
        for seed in args.seeds:
            spells, rate = replay(motion, seed)
            growth = [float(np.linalg.norm(s[5])) for s in spells]
            lines += [
                f"## {motion.stem}, seed {seed}: {len(spells)} spells, error growth summed "
                f"{sum(growth):.3f} m",
                "",
                "| start (s) | duration (s) | pin | error growth (m) | truth's speed there (m/s) |",
                "|---|---|---|---|---|",
            ]
            for i in np.argsort(growth)[::-1][: args.top]:
                t0, t1, side, j, is_sure, de, speed = spells[i]
                where = "-" if side is None else f"{side} {label(side, j, is_sure)}"
                lines.append(
                    f"| {t0 / rate:.2f} | {(t1 - t0 + 1) / rate:.2f} | {where} | {growth[i]:.3f} "
                    f"({de[0]:+.3f}, {de[1]:+.3f}) | {'-' if np.isnan(speed) else f'{speed:.2f}'} |"
                )
            by = defaultdict(lambda: [0, 0.0, 0.0, np.zeros(2), []])
            for (t0, t1, side, j, is_sure, de, speed), g in zip(spells, growth):
                b = by[label(side, j, is_sure)]
                b[0] += 1
                b[1] += (t1 - t0 + 1) / rate
                b[2] += g
                b[3] += de
                if not np.isnan(speed):
                    b[4].append(speed)
            lines += [
                "",
                "| pin | spells | time (s) | error growth summed (m) | net (m) | truth's speed, median (m/s) |",
                "|---|---|---|---|---|---|",
            ]
            for name, (n, dur, g, de, sp) in sorted(by.items(), key=lambda x: -x[1][2]):
                med = f"{np.median(sp):.2f}" if sp else "-"
                lines.append(f"| {name} | {n} | {dur:.1f} | {g:.3f} | ({de[0]:+.3f}, {de[1]:+.3f}) | {med} |")
            lines.append("")
    write_report("root_spells", lines)


if __name__ == "__main__":
    main()
