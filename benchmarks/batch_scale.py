"""``imucap batch`` scaling: an archive of virtual takes exported on 1 and 2 workers.

    PYTHONPATH=. python benchmarks/batch_scale.py [--sessions 20] [--seconds 20] [--nodes 15] [--format bvh]

Writes ``--sessions`` virtual takes (``--nodes`` nodes at 100 Hz, ``--seconds`` s each, the shipped
walk looped) into a temporary sessions folder, then exports all of them from cold (every session's
processed cache cleared first) through :func:`backend.batch.run.run_batch`, the work of ``imucap
batch export``, on:

- a Dask ``LocalCluster`` of 1 worker process, then of 2;
- a ``dask scheduler`` and 2 ``dask worker`` processes started here (as on a cluster).

Per row: the time to bring the cluster up, the time of the batch itself (first task submitted to
last file written), sessions per second, recorded seconds exported per wall second (x real time),
throughput per worker (sessions per second), the speed-up of the batch over 1 worker and the
mean time a worker spent on one session (task s: it grows when the workers share busy cores). The workers' own import and
compiled-code loading happen in the first task of each, so they count. The machine's load
average is printed: on a shared machine the speed-up is bounded by the cores that are free.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path

from backend.batch.job import Job
from backend.batch.run import dask_client, list_sessions, run_batch
from backend.sessions.processed_cache import clear_cache
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.dask_cluster import dask_cluster
from fusion.skeleton.segments import BODY_SEGMENTS, HAND_SEGMENTS


def make_archive(folder: Path, n: int, seconds: float, nodes: int) -> list[str]:
    segments = (BODY_SEGMENTS + HAND_SEGMENTS)[:nodes]
    for i in range(n):
        suit = VirtualSuit.from_bvh(
            params=SuitParams(loop=True, seed=100 + i, hands=nodes > 15), segments=segments
        )
        write_session(folder, suit, seconds=seconds, name=f"take {i + 1}")
    return list_sessions(folder)


@contextlib.contextmanager
def cluster_of(kind: str, workers: int):
    """A client on a LocalCluster (``local``) or on scheduler + worker processes (``processes``)."""
    if kind == "local":
        with dask_client(None, workers) as client:
            yield client
    else:
        with dask_cluster(workers) as c, dask_client(c.address, workers) as client:
            yield client


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=20, help="takes in the archive (default 20)")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each take, s (default 20)")
    ap.add_argument("--nodes", type=int, default=15, help="nodes per suit (default 15: the body)")
    ap.add_argument("--format", default="bvh", help="export format (default bvh)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="imucap-batch-scale-") as tmp:
        sessions = Path(tmp) / "sessions"
        t0 = time.perf_counter()
        ids = make_archive(sessions, a.sessions, a.seconds, a.nodes)
        print(
            f"imucap batch export {a.format}: {len(ids)} takes of {a.seconds:g} s, {a.nodes} nodes at "
            f"100 Hz (written in {time.perf_counter() - t0:.1f} s); {os.cpu_count()} CPUs, "
            f"load average {os.getloadavg()[0]:.1f} at the start"
        )
        header = (
            f"{'cluster':<30} {'workers':>7} {'up s':>6} {'batch s':>8} {'sessions/s':>10} "
            f"{'x real time':>11} {'per worker':>10} {'speed-up':>8} {'task s':>6} {'failed':>6}"
        )
        print(header)
        base = None
        for label, kind, workers in (
            ("LocalCluster", "local", 1),
            ("LocalCluster", "local", 2),
            ("dask scheduler + dask worker", "processes", 2),
        ):
            for sid in ids:
                clear_cache(sessions / sid)
            out = Path(tmp) / f"out-{kind}-{workers}"
            job = Job("export", a.format, str(out))
            out.mkdir()
            t_up = time.perf_counter()
            with cluster_of(kind, workers) as client:
                t_run = time.perf_counter()
                outcomes = run_batch(client, sessions, ids, job, lambda o: None)
                t_end = time.perf_counter()
            batch_s = t_end - t_run
            base = base or batch_s
            rate = len(ids) / batch_s
            task_s = sum(o.seconds for o in outcomes) / len(outcomes)
            print(
                f"{label:<30} {workers:>7} {t_run - t_up:>6.1f} {batch_s:>8.1f} {rate:>10.2f} "
                f"{len(ids) * a.seconds / batch_s:>11.1f} {rate / workers:>10.2f} {base / batch_s:>8.2f} "
                f"{task_s:>6.2f} {sum(o.status == 'failed' for o in outcomes):>6}"
            )
        print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
