"""Orientation accuracy on the BROAD trials in ../shared/data/broad, every method side by side.

    .venv/bin/python benchmarks/orientation_accuracy.py [--no-ahrs] [--markdown OUT.md]

Peers, all with their default parameters: VQF 9D (``vqf`` package, C++), Madgwick and
Mahony (``ahrs`` package), x-io Fusion (``imufusion``). Errors: BROAD's total, heading and
inclination RMSE in degrees over the ``movement`` samples.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from broad import load_all

from fusion.evaluation.orientation_metrics import orientation_errors
from fusion.math import quaternion as quat
from fusion.orientation import METHODS, estimate_orientation

NWU_TO_ENU = quat.from_heading(np.pi / 2)  # world x north -> y north


def peer_vqf(tr):
    from vqf import VQF

    return VQF(1.0 / tr.rate_hz).updateBatch(tr.gyr, tr.acc, tr.mag)["quat9D"]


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
    ap.add_argument("--markdown", type=Path, help="also write the tables to this file")
    args = ap.parse_args()
    trials = load_all()
    runners = {
        m: (lambda tr, m=m: estimate_orientation(tr.gyr, tr.acc, tr.mag, rate_hz=tr.rate_hz, method=m))
        for m in METHODS
    }
    runners["VQF 9D"] = peer_vqf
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
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
