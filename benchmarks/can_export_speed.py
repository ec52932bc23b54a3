"""CAN export speed: a long virtual CAN take (classic or FD) read and exported as BVH and frames
CSV through the frame-by-frame replay (the reference, what every CAN session took before
:mod:`backend.ingest.can_batch`) and through the batch reader.

A take of ``--minutes`` (default 2) of ``--nodes`` (17) nodes at ``--rate`` (100) Hz is written
as CAN frames with :func:`backend.suit.session_writer.write_session` (what ``imucap simulate
--session DIR --can [--fd]`` does). Then, each in a child process of its own, with the numba
kernels compiled beforehand on a 1-s take of the same kind:

- read: :func:`backend.sessions.processing.read_samples` of the raw file alone, s;
- every format of ``--formats``: the cold download (the session's cache emptied) through
  :func:`backend.export.session_files.session_download`, the function the HTTP download answers
  with, s and x real time.

``reference`` runs with ``read_batch`` declining the file (so processing replays it frame by
frame, as before); ``batch`` is the code as it is. Prints a table and the load (``uptime``)
before and after. Never asserts.

Run::

    PYTHONPATH=. python benchmarks/can_export_speed.py                  # 2 min, classic CAN
    PYTHONPATH=. python benchmarks/can_export_speed.py --fd --minutes 10
    PYTHONPATH=. python benchmarks/can_export_speed.py --paths batch --minutes 10
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def make_take(
    root: Path, minutes: float, nodes: int, rate: int, fd: bool, seed: int = 1
) -> tuple[str, float]:
    """A virtual CAN take in the sessions folder ``root``: ``(session id, seconds it took)``."""
    from backend.commands.simulate import node_segments
    from backend.suit.session_writer import write_session
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    segments = node_segments(nodes, False)
    params = SuitParams(rate_hz=rate, loop=True, seed=seed, hands=len(segments) > 15)
    t0 = time.perf_counter()
    suit = VirtualSuit.from_bvh(params=params, segments=segments)
    meta = write_session(root, suit, seconds=minutes * 60.0, name="can export speed", transport="can", fd=fd)
    return meta["id"], time.perf_counter() - t0


def child(args) -> None:
    """One measurement in this process; prints a JSON line with its time."""
    import backend.sessions.processing as processing
    from backend.export.session_files import session_download, session_file
    from backend.sessions.processed_cache import clear_cache
    from backend.sessions.store import RAW_NAME, SessionStore

    if args.path == "reference":
        processing.read_batch = lambda *a, **k: None  # the file replayed frame by frame, as before
    store = SessionStore(args.root)
    store.open()
    clear_cache(store.folder(args.warm_sid))
    session_file(store, args.warm_sid, store.get(args.warm_sid), "bvh")  # the kernels compiled
    clear_cache(store.folder(args.sid))
    meta = store.get(args.sid)
    t0 = time.perf_counter()
    if args.fmt == "read":
        nodes, _ = processing.read_samples(store.folder(args.sid) / RAW_NAME)
        size = sum(len(n.t) for n in nodes)
    else:
        d = session_download(store, args.sid, meta, args.fmt, table=args.table)
        size = d.path.stat().st_size if d.data is None else len(d.data)
    dt = time.perf_counter() - t0
    store.close()
    print(json.dumps({"seconds": dt, "size": size}))


def run_child(root, sid, warm, path, fmt, table) -> dict:
    cmd = [sys.executable, __file__, "--child", "--root", str(root), "--sid", sid, "--warm-sid", warm]
    cmd += ["--path", path, "--fmt", fmt, "--table", table]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=7200)
    if out.returncode != 0:
        raise RuntimeError(f"{path} {fmt} {table}: {out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def load() -> str:
    """``uptime``'s line: the machine's load while the benchmark runs."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="length of the take, min (default 2)")
    ap.add_argument("--nodes", type=int, default=17)
    ap.add_argument("--rate", type=int, default=100)
    ap.add_argument("--fd", action="store_true", help="CAN FD (one frame a sample) instead of classic")
    ap.add_argument(
        "--formats", default="bvh,csv:frames", help="downloads, comma-separated (default bvh,csv:frames)"
    )
    ap.add_argument("--paths", default="reference,batch", help="reference, batch or both (default both)")
    ap.add_argument("--keep", type=Path, default=None, help="sessions folder to keep (default: a temp one)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--sid", help=argparse.SUPPRESS)
    ap.add_argument("--warm-sid", default="", help=argparse.SUPPRESS)
    ap.add_argument("--path", default="batch", help=argparse.SUPPRESS)
    ap.add_argument("--fmt", help=argparse.SUPPRESS)
    ap.add_argument("--table", default="frames", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    with tempfile.TemporaryDirectory(prefix="imucap-can-export-speed-") as tmp:
        root = args.keep or Path(tmp)
        take_s = args.minutes * 60.0
        sid, made_s = make_take(root, args.minutes, args.nodes, args.rate, args.fd)
        warm, _ = make_take(root, 1 / 60, args.nodes, args.rate, args.fd, seed=2)
        raw_mb = (root / sid / "raw.imucraw").stat().st_size / 1e6
        kind = "CAN FD" if args.fd else "classic CAN"
        print(
            f"take: {take_s:.0f} s of {args.nodes} nodes at {args.rate} Hz, {kind}, {raw_mb:.1f} MB raw, "
            f"written in {made_s:.1f} s"
        )
        print(f"before: {load()}")
        jobs = [("read", "frames")] + [
            (f.split(":")[0], f.split(":")[1] if ":" in f else "frames") for f in args.formats.split(",")
        ]
        rows = []
        for path in args.paths.split(","):
            for fmt, table in jobs:
                r = run_child(root, sid, warm, path, fmt, table)
                rows.append((path, fmt, table, r))
                print(f"  {path} {fmt} {table}: {r['seconds']:.2f} s", file=sys.stderr)
        print(f"after: {load()}")
        print()
        print("| path | what | s | x real time |")
        print("|---|---|---|---|")
        for path, fmt, table, r in rows:
            name = "read_samples" if fmt == "read" else (fmt if fmt != "csv" else f"csv ({table})")
            print(f"| {path} | {name} | {r['seconds']:.2f} | {take_s / r['seconds']:.0f} |")


if __name__ == "__main__":
    main()
