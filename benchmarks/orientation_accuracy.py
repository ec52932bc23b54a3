"""Orientation accuracy on the BROAD trials in ../shared/data/broad, every method side by side,
and imucap's tuned parameters chosen leave-one-trial-out.

    .venv/bin/python benchmarks/orientation_accuracy.py [--no-ahrs] [--no-loto] [--markdown OUT.md]

Peers, all with their default parameters: VQF 9D (``vqf`` package, C++), acausal offline VQF
(``vqf.offlineVQF``), Madgwick and Mahony (``ahrs`` package), x-io Fusion (``imufusion``). Errors:
BROAD's total, heading and inclination RMSE in degrees over the ``movement`` samples.

Leave-one-trial-out (``benchmarks/loto.py``): every combination of :data:`LOTO_GRID` (values
around today's defaults of the parameters that were chosen on data) runs on every trial; for
each trial the combination with the lowest mean total RMSE on the *other* trials is scored on it.
The table puts that held-out figure next to the in-sample one (today's defaults, which were
chosen on these trials) and the peers, and checks the accuracy targets (LOTO mean total
<= 0.85 x VQF 9D's, LOTO mean inclination <= VQF 9D's).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from broad import load_all
from loto import describe, grid, leave_one_trial_out, score_matrix

from fusion.evaluation.orientation_metrics import orientation_errors
from fusion.math import quaternion as quat
from fusion.orientation import METHODS, estimate_orientation
from fusion.orientation.imucap_params import Params

#: the grid of the leave-one-trial-out selection: today's default (listed first in each row, it
#: wins ties) and values below and above it, for the imucap parameters that were chosen on data
LOTO_GRID = {
    "tau_mag": [15.0, 9.0, 25.0],
    "tau_acc": [3.0, 2.0, 4.5],
    "bias_sigma_mag": [0.3, 0.1, 1.0],
    "mag_new_first_time": [5.0, 2.0, 10.0],
}
#: the accuracy targets for the causal filter, as fractions of VQF 9D's mean
TARGET_TOTAL = 0.85
TARGET_INCLINATION = 1.0
#: inclination means closer than this (deg, below the tables' 0.01 resolution) count as equal:
#: imucap's inclination stage is VQF's algorithm and matches it to about 1e-5 deg
INCLINATION_TOL_DEG = 0.005

NWU_TO_ENU = quat.from_heading(np.pi / 2)  # world x north -> y north


def peer_vqf(tr):
    from vqf import VQF

    return VQF(1.0 / tr.rate_hz).updateBatch(tr.gyr, tr.acc, tr.mag)["quat9D"]


def peer_vqf_offline(tr):
    from vqf import offlineVQF

    return offlineVQF(tr.gyr, tr.acc, tr.mag, 1.0 / tr.rate_hz)["quat9D"]


def peer_madgwick(tr):
    from ahrs.filters import Madgwick

    q = Madgwick(gyr=tr.gyr, acc=tr.acc, mag=tr.mag, frequency=tr.rate_hz).Q
    return quat.mul(NWU_TO_ENU, q)  # ahrs' MARG filters use a north-west-up world


def peer_mahony(tr):
    from ahrs.filters import Mahony

    # unlike its Madgwick, ahrs' Mahony MARG update already works in an east-north-up world
    return Mahony(gyr=tr.gyr, acc=tr.acc, mag=tr.mag, frequency=tr.rate_hz).Q


def peer_xio(tr):
    """x-io Fusion with the settings of its own README example, world ENU."""
    import imufusion

    settings = imufusion.AhrsSettings()
    settings.convention = imufusion.CONVENTION_ENU
    settings.gain = 0.5
    settings.gyroscope_range = 2000.0
    settings.acceleration_rejection = 10.0
    settings.magnetic_rejection = 10.0
    settings.rejection_timeout = 5.0 * tr.rate_hz
    settings.sample_rate = tr.rate_hz
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(settings)
    out = np.empty((len(tr.gyr), 4))
    g = np.rad2deg(tr.gyr)
    a = tr.acc / 9.80665
    for i in range(len(g)):
        ahrs.update(g[i], a[i], tr.mag[i])
        out[i] = ahrs.get_quaternion()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-ahrs", action="store_true", help="skip the slow pure-Python ahrs filters")
    ap.add_argument("--no-loto", action="store_true", help="skip the leave-one-trial-out selection")
    ap.add_argument("--markdown", type=Path, help="also write the tables to this file")
    args = ap.parse_args()
    trials = load_all()
    runners = {
        m: (lambda tr, m=m: estimate_orientation(tr.gyr, tr.acc, tr.mag, rate_hz=tr.rate_hz, method=m))
        for m in METHODS
    }
    runners["VQF 9D"] = peer_vqf
    runners["VQF offline"] = peer_vqf_offline
    runners["imucap HD (offline)"] = lambda tr: estimate_orientation(
        tr.gyr, tr.acc, tr.mag, rate_hz=tr.rate_hz, offline=True
    )
    runners["x-io Fusion"] = peer_xio
    if not args.no_ahrs:
        runners["Madgwick (ahrs)"] = peer_madgwick
        runners["Mahony (ahrs)"] = peer_mahony
    results = {name: [] for name in runners}
    for tr in trials:
        for name, run in runners.items():
            t0 = time.perf_counter()
            q = run(tr)
            e = orientation_errors(q, tr.q_ref, tr.movement)
            results[name].append((e.total, e.heading, e.inclination))
            print(
                f"{tr.name:40s} {name:16s} {e.total:7.2f} {e.heading:7.2f} {e.inclination:6.2f}  ({time.perf_counter() - t0:.1f} s)",
                file=sys.stderr,
            )
    lines = ["### Total RMSE per trial (deg)", ""]
    names = list(runners)
    lines.append("| trial | " + " | ".join(names) + " |")
    lines.append("|---" * (len(names) + 1) + "|")
    for i, tr in enumerate(trials):
        lines.append(f"| {tr.name} | " + " | ".join(f"{results[n][i][0]:.2f}" for n in names) + " |")
    lines.append(
        "| **mean** | " + " | ".join(f"**{np.mean([r[0] for r in results[n]]):.2f}**" for n in names) + " |"
    )
    lines += [
        "",
        "### Mean over the trials (deg)",
        "",
        "| method | total | heading | inclination |",
        "|---|---|---|---|",
    ]
    for n in names:
        r = np.array(results[n])
        lines.append(f"| {n} | {r[:, 0].mean():.2f} | {r[:, 1].mean():.2f} | {r[:, 2].mean():.2f} |")
    for k, label in ((1, "Heading"), (2, "Inclination")):
        lines += [
            "",
            f"### {label} RMSE per trial (deg)",
            "",
            "| trial | " + " | ".join(names) + " |",
            "|---" * (len(names) + 1) + "|",
        ]
        for i, tr in enumerate(trials):
            lines.append(f"| {tr.name} | " + " | ".join(f"{results[n][i][k]:.2f}" for n in names) + " |")
    if not args.no_loto:
        lines += ["", *loto_section(trials, results)]
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


def imucap_errors(candidate: dict, tr) -> tuple[float, float, float]:
    """imucap with ``candidate`` overriding its default ``Params``: (total, heading, inclination) deg."""
    q = estimate_orientation(
        tr.gyr, tr.acc, tr.mag, rate_hz=tr.rate_hz, method="imucap", params=Params(**candidate)
    )
    e = orientation_errors(q, tr.q_ref, tr.movement)
    return e.total, e.heading, e.inclination


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def loto_section(trials, results) -> list[str]:
    """Leave-one-trial-out selection of imucap's tuned parameters; markdown lines."""
    defaults = {k: v[0] for k, v in LOTO_GRID.items()}
    cands = grid(LOTO_GRID, first=defaults)
    t0 = time.perf_counter()
    errs = score_matrix(cands, trials, imucap_errors, n_outputs=3, label="orientation LOTO")
    seconds = time.perf_counter() - t0
    res = leave_one_trial_out(errs[..., 0])
    T = len(trials)
    held = errs[res.chosen, np.arange(T)]  # (T, 3)
    ins = np.array(results["imucap"])  # today's defaults, (T, 3)
    best = errs[res.in_sample_best]
    vqf = np.array(results["VQF 9D"])
    off = np.array(results["VQF offline"])
    lines = [
        "### Leave-one-trial-out: imucap's tuned parameters chosen on the other trials",
        "",
        f"Grid ({len(cands)} combinations, {seconds:.0f} s): "
        + "; ".join(f"`{k}` {', '.join(f'{v:g}' for v in vals)}" for k, vals in LOTO_GRID.items())
        + " (today's default first). Total / inclination RMSE (deg).",
        "",
        "| trial | imucap in-sample (defaults) | imucap held-out (LOTO) | chosen on the other trials "
        "| VQF 9D | VQF offline |",
        "|---|---|---|---|---|---|",
    ]
    for i, tr in enumerate(trials):
        lines.append(
            f"| {tr.name} | {ins[i, 0]:.2f} / {ins[i, 2]:.2f} | {held[i, 0]:.2f} / {held[i, 2]:.2f} "
            f"| {describe(cands[res.chosen[i]], defaults)} | {vqf[i, 0]:.2f} / {vqf[i, 2]:.2f} "
            f"| {off[i, 0]:.2f} / {off[i, 2]:.2f} |"
        )
    lines.append(
        f"| **mean** | **{ins[:, 0].mean():.2f} / {ins[:, 2].mean():.2f}** "
        f"| **{held[:, 0].mean():.2f} / {held[:, 2].mean():.2f}** | "
        f"| **{vqf[:, 0].mean():.2f} / {vqf[:, 2].mean():.2f}** "
        f"| **{off[:, 0].mean():.2f} / {off[:, 2].mean():.2f}** |"
    )
    lines += [
        "",
        f"Best on all {T} trials (in-sample, for comparison): {describe(cands[res.in_sample_best], defaults)}, "
        f"mean total {best[:, 0].mean():.2f} deg, inclination {best[:, 2].mean():.2f} deg. "
        f"Heading, mean: in-sample {ins[:, 1].mean():.2f}, held-out {held[:, 1].mean():.2f}, "
        f"VQF 9D {vqf[:, 1].mean():.2f}, VQF offline {off[:, 1].mean():.2f} deg.",
        "",
        "Targets (causal imucap, leave-one-trial-out, VQF 9D in the same run):",
        "",
        f"- mean total {held[:, 0].mean():.2f} <= {TARGET_TOTAL} x VQF 9D {vqf[:, 0].mean():.2f} "
        f"= {TARGET_TOTAL * vqf[:, 0].mean():.2f} deg: "
        f"**{verdict(held[:, 0].mean() <= TARGET_TOTAL * vqf[:, 0].mean())}**",
        f"- mean inclination {held[:, 2].mean():.3f} <= VQF 9D {vqf[:, 2].mean():.3f} deg "
        f"(difference {held[:, 2].mean() - vqf[:, 2].mean():+.1e} deg, tolerance {INCLINATION_TOL_DEG} deg): "
        f"**{verdict(held[:, 2].mean() <= TARGET_INCLINATION * vqf[:, 2].mean() + INCLINATION_TOL_DEG)}**",
    ]
    return lines


if __name__ == "__main__":
    main()
