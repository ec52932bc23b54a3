"""Export speed: a long virtual take downloaded in every format, from cold and then cached.

A take of ``--minutes`` (default 10) of ``--nodes`` (17) nodes at ``--rate`` (100) Hz is written
with :func:`backend.suit.session_writer.write_session` (what ``imucap simulate --session`` does);
then every export format goes through :func:`backend.export.session_files.session_file`, the
function the HTTP download answers with, each in a child process of its own:

- cold: the session's cache emptied, the numba kernels compiled beforehand on a 1-s take (so the
  time is the export's, not the compiler's); wall time of ``session_file`` (the file made into
  the cache by ``session_download``, what the download route streams, then read into memory),
  x real time, its CPU time (``time.process_time``, every thread of the child: far less
  sensitive than the wall time to other work on a shared machine), the export alone (the file
  made into the cache, before the read: what the download route waits for) and its CPU time,
  the child's peak RSS (VmHWM) after the export (the target) and after the read;
- cached: the same download again in a fresh child (a file read: ``session_file`` reads the
  whole cached file into memory, so its peak RSS is the file's size and more; the download route
  streams the file from disk instead). The RSS target is the cold export's.

Then the slowest format once more under cProfile (top 10 by own time), so the next step is clear.
Prints the load average (``os.getloadavg``) at the start and the end, and a table with the
speed targets (>= 360 x real time for BVH and CSV each, cached <= 0.2 s, peak RSS < 1 GB)
marked PASS/MISS. Never asserts.

Run::

    PYTHONPATH=. python benchmarks/export_speed.py              # the issue's 10-minute take
    PYTHONPATH=. python benchmarks/export_speed.py --minutes 1  # a quick look
    PYTHONPATH=. python benchmarks/export_speed.py --minutes 60 --formats bvh,csv:frames --no-profile

Formats: ``bvh``, ``csv:frames``, ``csv:samples``, ``json``, ``zip``, ``glb``, ``c3d``, ``opensim``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FORMATS = (("bvh", "frames"), ("csv", "frames"), ("csv", "samples"), ("json", "frames"), ("zip", "frames"))
FORMATS += (("glb", "frames"), ("c3d", "frames"), ("opensim", "frames"))
TARGET_X = 360.0  # x real time, BVH and CSV
TARGET_CACHED_S = 0.2
TARGET_RSS_MB = 1024.0


def vm_hwm_mb() -> float:
    """This process's peak resident set size, MB (``VmHWM`` of /proc/self/status)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def make_take(root: Path, minutes: float, nodes: int, rate: int, seed: int = 1) -> tuple[str, float]:
    """A virtual take in the sessions folder ``root``: ``(session id, seconds it took)``."""
    from backend.commands.simulate import node_segments
    from backend.suit.session_writer import write_session
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    segments = node_segments(nodes, False)
    params = SuitParams(rate_hz=rate, loop=True, seed=seed, hands=len(segments) > 15)
    t0 = time.perf_counter()
    suit = VirtualSuit.from_bvh(params=params, segments=segments)

    def progress(done, total):
        print(f"  writing the take: {done:7.1f} / {total:.1f} s", file=sys.stderr)

    meta = write_session(root, suit, seconds=minutes * 60.0, name="export speed", progress=progress)
    return meta["id"], time.perf_counter() - t0


def child(args) -> None:
    """One download in this process; prints a JSON line with its time and the peak RSS."""
    from backend.export.session_files import session_download, session_file
    from backend.sessions.processed_cache import clear_cache
    from backend.sessions.store import SessionStore

    store = SessionStore(args.root)
    store.open()
    if args.cold:
        clear_cache(store.folder(args.sid))
        if args.warm_sid:  # compile the kernels on a short take first
            clear_cache(store.folder(args.warm_sid))
            session_file(store, args.warm_sid, store.get(args.warm_sid), "bvh")
    meta = store.get(args.sid)
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t0, c0 = time.perf_counter(), time.process_time()
    d = session_download(store, args.sid, meta, args.fmt, table=args.table)  # what the route serves
    export_s, export_cpu = time.perf_counter() - t0, time.process_time() - c0
    export_rss = vm_hwm_mb()
    data = d.path.read_bytes() if d.data is None else d.data  # and session_file's read of it
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    if prof is not None:
        import pstats

        prof.disable()
        pstats.Stats(prof, stream=sys.stderr).sort_stats("tottime").print_stats(10)
    store.close()
    out = {
        "seconds": dt,
        "cpu_s": cpu,
        "export_s": export_s,
        "export_cpu_s": export_cpu,
        "bytes": len(data),
        "rss_mb": vm_hwm_mb(),
        "export_rss_mb": export_rss,
    }
    print(json.dumps(out))


def run_child(root, sid, fmt, table, *, cold, warm_sid="", profile=False) -> dict:
    cmd = [sys.executable, __file__, "--child", "--root", str(root), "--sid", sid, "--fmt", fmt]
    cmd += ["--table", table, "--warm-sid", warm_sid] + (["--cold"] if cold else [])
    cmd += ["--profile"] if profile else []
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"{fmt} {table}: {out.stderr[-3000:]}")
    if profile:
        print(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def mark(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the take, min (default 10)")
    ap.add_argument("--nodes", type=int, default=17)
    ap.add_argument("--rate", type=int, default=100)
    ap.add_argument("--keep", type=Path, default=None, help="sessions folder to keep (default: a temp one)")
    ap.add_argument(
        "--formats",
        default=",".join(f if f != "csv" else f"csv:{t}" for f, t in FORMATS),
        help="which downloads, comma-separated (csv:frames, csv:samples, bvh, json, zip, glb, c3d, opensim; "
        "default all)",
    )
    ap.add_argument("--no-profile", action="store_true", help="skip the profiled run of the slowest")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--sid", help=argparse.SUPPRESS)
    ap.add_argument("--warm-sid", default="", help=argparse.SUPPRESS)
    ap.add_argument("--fmt", help=argparse.SUPPRESS)
    ap.add_argument("--table", default="frames", help=argparse.SUPPRESS)
    ap.add_argument("--cold", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--profile", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    with tempfile.TemporaryDirectory(prefix="imucap-export-speed-") as tmp:
        root = args.keep or Path(tmp)
        take_s = args.minutes * 60.0
        sid, made_s = make_take(root, args.minutes, args.nodes, args.rate)
        warm, _ = make_take(root, 1 / 60, args.nodes, args.rate, seed=2)
        print(
            f"take: {take_s:.0f} s of {args.nodes} nodes at {args.rate} Hz written in {made_s:.1f} s "
            f"({take_s / made_s:.0f} x real time)"
        )
        rows = []
        load = (f"{os.getloadavg()[0]:.2f}",)
        chosen = [
            (f.split(":")[0], f.split(":")[1] if ":" in f else "frames") for f in args.formats.split(",")
        ]
        for fmt, table in chosen:
            cold = run_child(root, sid, fmt, table, cold=True, warm_sid=warm)
            cached = run_child(root, sid, fmt, table, cold=False)
            rows.append((fmt, table, cold, cached))
            print(
                f"  {fmt} {table}: {cold['seconds']:.2f} s cold, {cached['seconds']:.3f} s cached",
                file=sys.stderr,
            )
        print()
        print(f"load average at the start: {load[0]}, at the end: {os.getloadavg()[0]:.2f}")
        print(
            f"| format | cold, s | x real time | cold CPU, s | export alone, s / CPU s | export's peak RSS, MB | "
            f"with the read, MB | cached, s | cached peak RSS, MB | {TARGET_X:.0f} x | cached <= {TARGET_CACHED_S} s | "
            "RSS < 1 GB |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for fmt, table, cold, cached in rows:
            x = take_s / cold["seconds"]
            name = fmt if fmt != "csv" else f"csv ({table})"
            speed = mark(x >= TARGET_X) if fmt in ("bvh", "csv") else "-"
            cached_ok = mark(cached["seconds"] <= TARGET_CACHED_S)
            print(
                f"| {name} | {cold['seconds']:.2f} | {x:.0f} | {cold['cpu_s']:.2f} | "
                f"{cold['export_s']:.2f} / {cold['export_cpu_s']:.2f} | {cold['export_rss_mb']:.0f} | "
                f"{cold['rss_mb']:.0f} | "
                f"{cached['seconds']:.3f} | {cached['rss_mb']:.0f} | {speed} | {cached_ok} | "
                f"{mark(cold['export_rss_mb'] < TARGET_RSS_MB)} |"
            )
        if args.no_profile:
            return
        slow = max(rows, key=lambda r: r[2]["seconds"])
        print(f"\nwhere the time goes: {slow[0]} ({slow[1]}) from cold, cProfile top 10 by own time")
        run_child(root, sid, slow[0], slow[1], cold=True, warm_sid=warm, profile=True)


if __name__ == "__main__":
    main()
