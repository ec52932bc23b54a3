"""Displacement accuracy on the foot-mounted trials of ``../shared/data/footshoe`` (VICON truth),
and imucap's tuned parameters chosen leave-one-trial-out.

Run from the repository root::

    python benchmarks/displacement_footshoe.py            # tables (markdown) and docs/img/displacement_footshoe.png
    python benchmarks/displacement_footshoe.py --no-plot [--no-loto] [--detector gait gait-free gait-hysteresis fixed] [--hd-grid]

For every trial and method: horizontal error after the best rigid 2-D alignment (rotation about
the vertical and translation, no scale; Kabsch without scale) of the whole trajectory to VICON,
as RMSE (m) and final-position error (% of the distance walked), next to the PyShoe estimate
stored in the same file (aligned the same way). Then the paper's Table 1: the displacement error
at 0, 5, 10, 15, 20, 25 s of ``integrate`` and of the filters.

The VICON horizontal frame of these files has its vertical axis pointing down (as PyShoe's
navigation frame); imucap's world frame is ENU, z up, so VICON and PyShoe are mirrored
(``y -> -y``) before the comparison. A rigid alignment cannot undo a mirror.

The same parameters are used for every trial (the methods' defaults) in the first tables.

Leave-one-trial-out (``benchmarks/loto.py``): every combination of the ``--detector``'s grid in
:data:`LOTO_GRIDS` (values around today's defaults of that detector's and the filter's
parameters that were chosen on data) runs on every trial; for each trial the combination with
the lowest mean RMSE on the *other* trials is scored on it. The table puts that held-out figure
next to the in-sample one (the ``imucap`` method's defaults; see ``docs/results.md`` for the
trials each was chosen on) and PyShoe's, and checks the accuracy targets (LOTO mean RMSE
<= 0.85 x PyShoe's, no trial worse than 2 x PyShoe's). The offline ``imucap HD`` column
(``estimate_displacement(..., offline=True)``: the same filter smoothed) is scored held out
too: each trial is smoothed with the parameters its fold chose for the causal filter, so the
smoother adds no tuned parameter.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import scipy.io
from loto import describe, grid, leave_one_trial_out, score_matrix

from fusion.displacement import METHODS, MethodParams, estimate_displacement
from fusion.displacement import error_state_ins as eskf
from fusion.displacement import zero_velocity as zv
from fusion.evaluation.trajectory_metrics import align_rigid_2d, horizontal_errors, path_length

ROOT = Path(__file__).resolve().parents[1]

DATA = ROOT / ".." / "shared" / "data" / "footshoe"
MIRROR = np.array([1.0, -1.0])
TABLE1_TIMES = (0, 5, 10, 15, 20, 25)
PLOT_TRIAL = "2017-11-22-11-22-03"
#: the column of the offline (imucap HD) displacement: ``imucap``'s filter smoothed
HD = "imucap HD"

#: the grids of the leave-one-trial-out selection, one per detector (``--detector``): today's
#: default first in each row (it wins ties), values below and above it. ``fixed``: the
#: fixed-window detector ``zv.IMUCAP_FIXED``; ``gait``: the stride-adaptive ``zv.GAIT``, whose
#: stance ends at ``exit_ratio`` (= its ``adapt_contrast``, 30) times the stance's own floor and
#: not at a hysteresis chosen on the data; the folds choose its entry floor, onset delay, rate
#: gate ``max_gyr`` and the stance hold's density (m/sqrt(s), ``hold_weight`` ``"walk"``);
#: ``gait-free``: the same with the exit ratio chosen by the folds too (its own parameter);
#: ``gait-hysteresis``: ``zv.GAIT_HYSTERESIS`` (the exit at 3 x the entry threshold, until
#: 2026-12-24) with the grid of that time (``hysteresis`` and ``max_gyr`` fixed).
#: Detector: ``adapt_ratio``, ``max_gyr`` (rad/s), ``threshold`` (the floor), ``exit_ratio``;
#: filter: ``gyr_noise_deg`` (deg/s/sqrt(Hz), the datasheet's is 0.03), ``hold_position_std`` (m;
#: m/sqrt(s) for the ``gait`` grids, whose filter is ``imucap``'s ``"walk"`` hold)
LOTO_GRIDS = {
    "fixed": {
        "adapt_ratio": [4.0, 3.0, 6.0],
        "max_gyr": [1.0, 0.7, 1.5],
        "gyr_noise_deg": [0.1, 0.05, 0.2],
        "hold_position_std": [0.03, 0.01, 0.1],
    },
    "gait": {
        "threshold": [3.0e4, 1.0e4, 1.0e5],
        "onset_periods": [0.0, 0.02],
        "max_gyr": [1.0, 1.5],
        "hold_position_std": [0.06, 0.04, 0.08],
    },
    "gait-free": {
        "threshold": [3.0e4, 1.0e4, 1.0e5],
        "exit_ratio": [30.0, 10.0, 100.0],
        "onset_periods": [0.0, 0.02],
        "max_gyr": [1.0, 1.5],
        "hold_position_std": [0.06, 0.04, 0.08],
    },
    "gait-hysteresis": {
        "threshold": [3.0e4, 1.0e4, 1.0e5],
        "onset_periods": [0.0, 0.02],
        "hold_position_std": [0.06, 0.04, 0.08],
    },
}
DETECTORS = {
    "fixed": zv.IMUCAP_FIXED,
    "gait": zv.GAIT,
    "gait-free": zv.GAIT,
    "gait-hysteresis": zv.GAIT_HYSTERESIS,
}
#: the filter each detector's grid varies: ``fixed`` with the stance hold it was tuned with (per
#: sample, 0.03 m), the ``gait`` grids with today's ``imucap`` filter
FILTERS = {
    "fixed": dataclasses.replace(eskf.IMUCAP, hold_weight="sample", hold_position_std=0.03),
    "gait": eskf.IMUCAP,
    "gait-free": eskf.IMUCAP,
    "gait-hysteresis": eskf.IMUCAP,
}
DETECTOR_KEYS = {f.name for f in dataclasses.fields(zv.DetectorParams)}
#: the accuracy targets, as fractions of PyShoe's RMSE
TARGET_MEAN = 0.85
TARGET_WORST = 2.0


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
    _, p, _ = estimate_displacement(gyr, acc, t=t, method="imucap", offline=True)
    out["est"][HD] = p
    out["err"][HD] = horizontal_errors(p, gt)
    out["est"]["PyShoe"] = pyshoe
    out["err"]["PyShoe"] = horizontal_errors(pyshoe, gt)
    return out


def method_params(candidate: dict, detector: str = "gait") -> MethodParams:
    """``imucap``'s filter and ``detector`` (a key of :data:`DETECTORS`) with the grid's values of
    ``candidate``."""
    det = {k: v for k, v in candidate.items() if k in DETECTOR_KEYS}
    filt = {k: v for k, v in candidate.items() if k not in DETECTOR_KEYS and k != "gyr_noise_deg"}
    if "gyr_noise_deg" in candidate:
        filt["gyr_noise"] = np.deg2rad(candidate["gyr_noise_deg"])
    return MethodParams(
        detector=dataclasses.replace(DETECTORS[detector], **det),
        filter=dataclasses.replace(FILTERS[detector], **filt),
    )


def imucap_rmse(candidate: dict, data, detector: str = "gait", offline: bool = False) -> float:
    """Horizontal RMSE (m) after rigid 2-D alignment of imucap with ``candidate`` on one trial
    (``offline``: imucap HD, the same filter and detector smoothed)."""
    gyr, acc, t, gt, _ = data
    params = method_params(candidate, detector)
    _, p, _ = estimate_displacement(gyr, acc, t=t, method="imucap", params=params, offline=offline)
    return horizontal_errors(p, gt)["rmse_m"]


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def loto_section(files, trials, detector: str = "gait", hd_grid: bool = False) -> str:
    """Leave-one-trial-out selection of imucap's tuned parameters with ``detector``; markdown.

    The in-sample columns are the grid's first combination (the detector's defaults) on every
    trial, causal and smoothed. ``hd_grid``: also run the whole grid smoothed and choose imucap
    HD's parameters on its own scores."""
    space = LOTO_GRIDS[detector]
    defaults = {k: v[0] for k, v in space.items()}
    cands = grid(space, first=defaults)
    data = [load(f) for f in files]
    t0 = time.perf_counter()
    scores = score_matrix(
        cands, data, lambda c, d: imucap_rmse(c, d, detector), label=f"footshoe LOTO ({detector})"
    )
    seconds = time.perf_counter() - t0
    res = leave_one_trial_out(scores)
    ins = scores[0]
    ins_hd = np.array([imucap_rmse(cands[0], d, detector, offline=True) for d in data])
    ref = np.array([tr["err"]["PyShoe"]["rmse_m"] for tr in trials])
    held = res.held_out
    # imucap HD held out: each trial smoothed with the parameters its fold chose for the filter
    # (chosen on the other trials' causal scores), so the smoother adds no tuned parameter
    hd = np.array([imucap_rmse(cands[c], d, detector, offline=True) for c, d in zip(res.chosen, data)])
    own = None
    if hd_grid:
        t1 = time.perf_counter()
        hd_scores = score_matrix(
            cands,
            data,
            lambda c, d: imucap_rmse(c, d, detector, offline=True),
            label=f"footshoe LOTO ({detector}, {HD})",
        )
        own_seconds = time.perf_counter() - t1
        own = leave_one_trial_out(hd_scores)
    rows = [
        f"Detector `{detector}`. Grid ({len(cands)} combinations, {seconds:.0f} s): "
        + "; ".join(f"`{k}` {', '.join(f'{v:g}' for v in vals)}" for k, vals in space.items())
        + " (today's default first). Horizontal RMSE (m) after rigid 2-D alignment.",
        "",
        "| trial | imucap in-sample (defaults) | imucap held-out (LOTO) | chosen on the other trials "
        f"| {HD} in-sample | {HD} held-out (same choice) | PyShoe | in-sample / PyShoe "
        f"| held-out / PyShoe | {HD} in-sample / PyShoe | {HD} held-out / PyShoe |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for i, tr in enumerate(trials):
        rows.append(
            f"| {tr['name']} | {ins[i]:.3f} | {held[i]:.3f} | {describe(cands[res.chosen[i]], defaults)} "
            f"| {ins_hd[i]:.3f} | {hd[i]:.3f} | {ref[i]:.3f} | {ins[i] / ref[i]:.2f} | {held[i] / ref[i]:.2f} "
            f"| {ins_hd[i] / ref[i]:.2f} | {hd[i] / ref[i]:.2f} |"
        )
    rows.append(
        f"| **mean** | **{ins.mean():.3f}** | **{held.mean():.3f}** | | **{ins_hd.mean():.3f}** "
        f"| **{hd.mean():.3f}** | **{ref.mean():.3f}** | {ins.mean() / ref.mean():.2f} "
        f"| {held.mean() / ref.mean():.2f} | {ins_hd.mean() / ref.mean():.2f} | {hd.mean() / ref.mean():.2f} |"
    )
    rows += [
        "",
        f"Best on all {len(trials)} trials (in-sample, for comparison): "
        f"{describe(cands[res.in_sample_best], defaults)}, mean RMSE {scores[res.in_sample_best].mean():.3f} m.",
        "",
        "Targets (leave-one-trial-out, PyShoe's stored trajectories aligned the same way):",
        "",
    ]
    if own is not None:
        rows += [
            f"- {HD} choosing its own parameters on the other trials' smoothed scores "
            f"(`--hd-grid`, the grid smoothed: {own_seconds:.0f} s): mean RMSE "
            f"{own.held_out.mean():.3f} m; per trial "
            + ", ".join(
                f"{tr['name']} {own.held_out[i]:.3f}"
                + (f" ({describe(cands[own.chosen[i]], defaults)})" if own.chosen[i] else "")
                for i, tr in enumerate(trials)
            ),
            "",
        ]
    tracks = [("imucap in-sample", ins), ("imucap", held), (f"{HD} in-sample", ins_hd), (HD, hd)]
    if own is not None:
        tracks.append((f"{HD} (own choice)", own.held_out))
    for name, h in tracks:
        worst = int(np.argmax(h / ref))
        rows += [
            f"- {name}: mean RMSE {h.mean():.3f} <= {TARGET_MEAN} x PyShoe {ref.mean():.3f} = "
            f"{TARGET_MEAN * ref.mean():.3f} m: **{verdict(h.mean() <= TARGET_MEAN * ref.mean())}**",
            f"- {name}: no trial worse than {TARGET_WORST:g} x PyShoe: worst {trials[worst]['name']} "
            f"{h[worst]:.3f} m = {h[worst] / ref[worst]:.2f} x PyShoe {ref[worst]:.3f} m: "
            f"**{verdict(bool(np.all(h <= TARGET_WORST * ref)))}** "
            f"({int(np.sum(h > TARGET_WORST * ref))} of {len(trials)} trials over)",
        ]
    return "\n".join(rows)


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
    styles = {
        "imucap": ("tab:red", 1.4),
        HD: ("tab:purple", 1.2),
        "paper": ("tab:green", 1.0),
        "PyShoe": ("tab:blue", 1.0),
    }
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
    ap.add_argument("--no-loto", action="store_true", help="skip the leave-one-trial-out selection")
    ap.add_argument(
        "--detector",
        choices=sorted(LOTO_GRIDS),
        nargs="+",
        default=["gait"],
        help="the detector(s) whose parameters the leave-one-trial-out selection tunes (default gait)",
    )
    ap.add_argument(
        "--hd-grid",
        action="store_true",
        help=f"also choose {HD}'s parameters leave-one-trial-out on the smoothed grid (about 3 x longer)",
    )
    args = ap.parse_args(argv)
    files = sorted(args.data.glob("*.mat"))
    if not files:
        print(f"no .mat files in {args.data}", file=sys.stderr)
        return 2
    trials = [run_trial(f) for f in files]
    cols = list(METHODS)[::-1] + [HD, "PyShoe"]  # integrate, paper, imucap, imucap HD, PyShoe
    print("### Horizontal error after rigid 2-D alignment (same parameters for every trial)\n")
    print(accuracy_table(trials, cols))
    print("\n### Paper Table 1: displacement error (m) at 0-25 s, start anchored\n")
    print(table1(trials, ["integrate", "paper", "imucap", HD]))
    if not args.no_loto:
        print("\n### Leave-one-trial-out: imucap's tuned parameters chosen on the other trials\n")
        for detector in args.detector:
            print(f"\n#### Detector grid `{detector}`\n")
            print(loto_section(files, trials, detector, args.hd_grid))
    if not args.no_plot:
        plot(trials, ROOT / "docs" / "img" / "displacement_footshoe.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
