"""Displacement accuracy on the 6 foot-mounted trials of ``../shared/data/footshoe`` (VICON truth).

Run from the repository root::

    python benchmarks/displacement_footshoe.py            # tables (markdown) and docs/img/displacement_footshoe.png
    python benchmarks/displacement_footshoe.py --no-plot

For every trial and method: horizontal error after the best rigid 2-D alignment (rotation about
the vertical and translation, no scale; Kabsch without scale) of the whole trajectory to VICON,
as RMSE (m) and final-position error (% of the distance walked), next to the PyShoe estimate
stored in the same file (aligned the same way). Then the paper's Table 1: the displacement error
at 0, 5, 10, 15, 20, 25 s of ``integrate`` and of the filters.

The VICON horizontal frame of these files has its vertical axis pointing down (as PyShoe's
navigation frame); imucap's world frame is ENU, z up, so VICON and PyShoe are mirrored
(``y -> -y``) before the comparison. A rigid alignment cannot undo a mirror.

The same parameters are used for every trial (the methods' defaults).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import scipy.io

from fusion.displacement import METHODS, estimate_displacement
from fusion.evaluation.trajectory_metrics import align_rigid_2d, horizontal_errors, path_length

ROOT = Path(__file__).resolve().parents[1]

DATA = ROOT / ".." / "shared" / "data" / "footshoe"
MIRROR = np.array([1.0, -1.0])
TABLE1_TIMES = (0, 5, 10, 15, 20, 25)
PLOT_TRIAL = "2017-11-22-11-22-03"


def load(path: Path):
    d = scipy.io.loadmat(path)
    imu = d["imu_data"].astype(float)
    t = d["timestamps_all"].ravel().astype(float)
    return imu[:, 3:], imu[:, :3], t, d["gt"] * MIRROR, d["pyshoeTrajectory"] * MIRROR


def run_trial(path: Path) -> dict:
    gyr, acc, t, gt, pyshoe = load(path)
    out = {"name": path.stem, "t": t, "gt": gt, "dist": path_length(gt), "est": {}, "err": {}}
    for m in METHODS:
        _, p, stance = estimate_displacement(gyr, acc, t=t, method=m)
        out["est"][m] = p
        out["err"][m] = horizontal_errors(p, gt)
        out.setdefault("stance", stance.mean())
    out["est"]["PyShoe"] = pyshoe
    out["err"]["PyShoe"] = horizontal_errors(pyshoe, gt)
    return out


def accuracy_table(trials, cols) -> str:
    head = "| trial | distance (m) | " + " | ".join(f"{c} RMSE (m) | {c} end (%)" for c in cols) + " |"
    sep = "|---|---:|" + "---:|---:|" * len(cols)
    rows = [head, sep]
    for tr in trials:
        cells = " | ".join(
            f"{tr['err'][c]['rmse_m']:.3f} | {tr['err'][c]['end_error_pct']:.2f}" for c in cols
        )
        rows.append(f"| {tr['name']} | {tr['dist']:.1f} | {cells} |")
    mean = " | ".join(
        f"**{np.mean([tr['err'][c]['rmse_m'] for tr in trials]):.3f}** | "
        f"**{np.mean([tr['err'][c]['end_error_pct'] for tr in trials]):.2f}**"
        for c in cols
    )
    rows.append(f"| **mean** | {np.mean([tr['dist'] for tr in trials]):.1f} | {mean} |")
    return "\n".join(rows)


def anchored_errors(tr, method):
    """Error vectors (T, 2) with the start anchored: the imucap alignment's rotation, translation
    so that the first sample sits on VICON's first sample (paper Table 1 starts at error 0).
    All methods start from the same attitude, so one rotation serves them all."""
    _, R, _ = align_rigid_2d(tr["est"]["imucap"], tr["gt"])
    p = tr["est"][method][:, :2] @ R.T
    p = p - p[0] + tr["gt"][0]
    return p - tr["gt"]


def table1(trials, methods) -> str:
    rows = [
        "| method | axis | " + " | ".join(f"{s} s" for s in TABLE1_TIMES) + " |",
        "|---|---|" + "---:|" * len(TABLE1_TIMES),
    ]
    first = trials[0]
    for m in methods:
        e = anchored_errors(first, m)
        for ax, name in ((0, "x"), (1, "y")):
            cells = []
            for s in TABLE1_TIMES:
                k = np.searchsorted(first["t"] - first["t"][0], s)
                cells.append(f"{e[min(k, len(e) - 1), ax]:+.2f}" if k < len(e) else "-")
            rows.append(f"| {m} ({first['name']}) | {name} | " + " | ".join(cells) + " |")
    for m in methods:
        cells = []
        for s in TABLE1_TIMES:
            vals = []
            for tr in trials:
                k = np.searchsorted(tr["t"] - tr["t"][0], s)
                if k < len(tr["t"]):
                    vals.append(np.linalg.norm(anchored_errors(tr, m)[k]))
            cells.append(f"{np.mean(vals):.2f} ({len(vals)})")
        rows.append(f"| {m} (mean of trials) | horizontal | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def plot(trials, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = next(t for t in trials if t["name"] == PLOT_TRIAL)
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.5))
    gt = tr["gt"]
    styles = {"imucap": ("tab:red", 1.4), "paper": ("tab:green", 1.0), "PyShoe": ("tab:blue", 1.0)}
    ax[0].plot(gt[:, 0], gt[:, 1], "k", lw=2.0, label="VICON")
    for m, (c, lw) in styles.items():
        a = tr["err"][m]["aligned"]
        ax[0].plot(a[:, 0], a[:, 1], color=c, lw=lw, label=f"{m} (RMSE {tr['err'][m]['rmse_m']:.3f} m)")
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x (m)")
    ax[0].set_ylabel("y (m)")
    ax[0].set_title(f"footshoe {tr['name']}: horizontal path after rigid 2-D alignment")
    ax[0].legend(loc="best", fontsize=8)
    t = tr["t"] - tr["t"][0]
    for m, (c, lw) in styles.items():
        ax[1].plot(t, np.linalg.norm(tr["err"][m]["aligned"] - gt, axis=1), color=c, lw=lw, label=m)
    e_int = np.linalg.norm(anchored_errors(tr, "integrate"), axis=1)
    ax[1].plot(t, e_int, color="0.5", lw=1.0, label="integrate (start anchored)")
    ax[1].set_yscale("log")
    ax[1].set_ylim(1e-3, 1e3)
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("horizontal error (m)")
    ax[1].set_title("error against VICON")
    ax[1].legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"\nplot: {path.relative_to(ROOT)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="folder with the footshoe .mat files")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    files = sorted(args.data.glob("*.mat"))
    if not files:
        print(f"no .mat files in {args.data}", file=sys.stderr)
        return 2
    trials = [run_trial(f) for f in files]
    cols = list(METHODS)[::-1] + ["PyShoe"]  # integrate, paper, imucap, PyShoe
    print("### Horizontal error after rigid 2-D alignment (same parameters for every trial)\n")
    print(accuracy_table(trials, cols))
    print("\n### Paper Table 1: displacement error (m) at 0-25 s, start anchored\n")
    print(table1(trials, ["integrate", "paper", "imucap"]))
    if not args.no_plot:
        plot(trials, ROOT / "docs" / "img" / "displacement_footshoe.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
