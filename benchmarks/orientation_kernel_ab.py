"""Same-run A/B of the imucap kernel: this checkout's against a git revision's, alternated.

    PYTHONPATH=. .venv/bin/python benchmarks/orientation_kernel_ab.py --base REV [--repeat 7] [--nodes 17]

On a shared machine two runs minutes apart differ by +-30 %; alternating the two versions in
one process, several times, and timing each run by CPU time lets other processes bias neither
side. The revision's ``fusion/`` is exported (``git archive``) into a temporary folder as the
package ``fusion_base`` (its imports renamed), so both versions load side by side and compile
once each (the first, compiling call is not timed).

Data: BROAD trial 01 copied to ``--nodes`` nodes with small offsets, as in
``orientation_speed.py``. The single-threaded ``kernel`` is timed by its thread's CPU time,
``kernel_parallel`` by the process's CPU time (all threads) and by wall time. Prints the
minimum and median per version, nanoseconds per sample per node, the load average, and
whether the two versions' outputs are identical (``np.array_equal``).
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np
from broad import BROAD_DIR, load_trial

ROOT = Path(__file__).resolve().parents[1]


def export_base(rev: str, folder: Path) -> None:
    """``fusion/`` at ``rev`` into ``folder/fusion_base``, its own imports renamed."""
    tar = subprocess.run(["git", "archive", rev, "fusion"], cwd=ROOT, check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(folder, filter="data")
    (folder / "fusion").rename(folder / "fusion_base")
    for path in (folder / "fusion_base").rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\bfrom fusion\b", "from fusion_base", text)
        text = re.sub(r"\bimport fusion\b", "import fusion_base", text)
        path.write_text(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git revision to compare against (e.g. HEAD~3, main)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--nodes", type=int, default=17)
    args = ap.parse_args()

    tmp = tempfile.TemporaryDirectory()
    export_base(args.base, Path(tmp.name))
    sys.path.insert(0, tmp.name)
    versions = {}
    for label, pkg in ((args.base, "fusion_base"), ("this checkout", "fusion")):
        versions[label] = (
            importlib.import_module(pkg + ".orientation.imucap_filter"),
            importlib.import_module(pkg + ".math.kernel_io"),
        )

    tr = load_trial(BROAD_DIR / "01_undisturbed_slow_rotation_A.mat")
    n = args.nodes
    off = np.linspace(-0.01, 0.01, n)[None, :, None]
    prepare = versions["this checkout"][1].prepare
    g, a, m, has_mag, dt = prepare(
        tr.gyr[:, None] + off, tr.acc[:, None] + off, tr.mag[:, None] + off, 1 / tr.rate_hz
    )
    T = len(g)
    outs = {}

    def run(label, parallel):
        f, _ = versions[label]
        rows = f.init_state(n).rows
        out = np.empty((T, n, 4))
        kernel = f.kernel_parallel if parallel else f.kernel
        cpu = time.process_time if parallel else time.thread_time
        c0, w0 = cpu(), time.perf_counter()
        kernel(rows, f.Params().as_array(), g, a, m, has_mag, dt, out)
        c1, w1 = cpu(), time.perf_counter()
        outs[label, parallel] = out
        return c1 - c0, w1 - w0

    cases = [(label, par) for par in (False, True) for label in versions]
    for case in cases:  # compile
        run(*case)
    times = {case: [] for case in cases}
    for r in range(args.repeat):
        for case in cases if r % 2 == 0 else cases[::-1]:
            times[case].append(run(*case))

    print(
        f"{T} samples x {n} nodes, {args.repeat} runs each, alternated; load average {os.getloadavg()[0]:.2f}"
    )
    print("ns per sample per node (CPU: the thread's for kernel, all threads' for kernel_parallel)\n")
    print("| kernel | version | CPU min | CPU median | wall min | wall median |")
    print("|---|---|---|---|---|---|")
    for label, par in cases:
        v = np.array(times[label, par]) / (T * n) * 1e9
        name = "kernel_parallel" if par else "kernel"
        print(
            f"| {name} | {label} | {v[:, 0].min():.1f} | {np.median(v[:, 0]):.1f} | "
            f"{v[:, 1].min():.1f} | {np.median(v[:, 1]):.1f} |"
        )
    base, new = outs[args.base, False], outs["this checkout", False]
    if np.array_equal(base, new):
        print("\noutputs identical (np.array_equal)")
    else:
        print(f"\noutputs differ: largest difference {np.nanmax(np.abs(base - new)):.3g}")


if __name__ == "__main__":
    main()
