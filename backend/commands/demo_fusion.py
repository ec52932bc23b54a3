"""``imucap demo``: the orientation fusion on real recordings that ship with the project.

Runs every orientation method on the BROAD excerpts in ``tests/data/broad`` and prints
each one's error against the optical reference. (The live server with the virtual suit
replaces this demo once it lands.)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from backend.commands.errors import CliError

DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "broad"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo-fusion",
        aliases=["demo"],
        help="run the fusion on shipped real recordings and print its accuracy",
    )
    p.add_argument("--data", type=Path, default=DATA, help="folder of BROAD .npz excerpts")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fusion.evaluation.orientation_metrics import orientation_errors
    from fusion.orientation import METHODS, estimate_orientation

    files = sorted(Path(args.data).glob("*.npz"))
    if not files:
        raise CliError(f"no recordings (*.npz) in {args.data}")
    print("imucap demo: orientation of one IMU against an optical reference (BROAD, CC BY 4.0)")
    print(f"{'trial':34s} {'method':8s} {'total':>7s} {'heading':>8s} {'incl.':>7s}  (RMSE, deg)")
    for f in files:
        d = np.load(f)
        g, a, m = (np.ascontiguousarray(d[k], dtype=float) for k in ("gyr", "acc", "mag"))
        rate = float(d["sampling_rate"])
        for method in METHODS:
            t0 = time.perf_counter()
            q = estimate_orientation(g, a, m, rate_hz=rate, method=method)
            dt = time.perf_counter() - t0
            e = orientation_errors(q, d["opt_quat"].astype(float), d["movement"])
            print(
                f"{f.stem[:34]:34s} {method:8s} {e.total:7.2f} {e.heading:8.2f} {e.inclination:7.2f}  ({len(g)} samples, {dt:.2f} s)"
            )
    return 0
