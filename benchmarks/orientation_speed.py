"""Speed of the orientation filters: microseconds per sample per node, one run, one machine.

    .venv/bin/python benchmarks/orientation_speed.py [--repeat 5]

Data: BROAD trial 01 (57k samples at 285.7 Hz), copied to 17 nodes with small offsets so
that the nodes differ. VQF's C++ ``updateBatch`` runs node by node on the same data.
Best of ``--repeat`` runs; the first (compiling) call is not timed.
"""

from __future__ import annotations

import argparse
import functools
import time

import numpy as np
from broad import BROAD_DIR, load_trial

from fusion.orientation import METHODS, estimate_orientation


def best_of(fn, repeat):
    fn()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    from vqf import VQF

    tr = load_trial(BROAD_DIR / "01_undisturbed_slow_rotation_A.mat")
    T = len(tr.gyr)
    rows = []
    for n in (1, 17):
        off = np.linspace(-0.01, 0.01, n)[None, :, None]
        gyr = np.ascontiguousarray(tr.gyr[:, None] + off)
        acc = np.ascontiguousarray(tr.acc[:, None] + off)
        mag = np.ascontiguousarray(tr.mag[:, None] + off)
        for method in METHODS:
            run = functools.partial(estimate_orientation, gyr, acc, mag, rate_hz=tr.rate_hz, method=method)
            t = best_of(run, args.repeat)
            rows.append((method, n, t / (T * n) * 1e6))

        def run_vqf(n=n, gyr=gyr, acc=acc, mag=mag):
            for k in range(n):
                VQF(1.0 / tr.rate_hz).updateBatch(gyr[:, k].copy(), acc[:, k].copy(), mag[:, k].copy())

        t = best_of(run_vqf, args.repeat)
        rows.append(("VQF 9D updateBatch (C++)", n, t / (T * n) * 1e6))
    print(f"{T} samples per node, best of {args.repeat}\n")
    print("| method | nodes | us / sample / node |")
    print("|---|---|---|")
    for method, n, us in rows:
        print(f"| {method} | {n} | {us:.3f} |")


if __name__ == "__main__":
    main()
