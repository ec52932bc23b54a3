"""A real Dask cluster of separate processes on this machine: ``dask scheduler`` and ``dask
worker`` processes, as a user starts them on a cluster, for the tests and the benchmarks of
``imucap batch``.

The scheduler binds an ephemeral port (``--port 0``) and writes its address to a scheduler file;
each worker is one process of one thread (no nanny: the process started is the worker, so
stopping it stops it), with this checkout on its ``PYTHONPATH``.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["DaskCluster", "dask_cluster"]

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class DaskCluster:
    """The running cluster: its ``address`` (``tcp://127.0.0.1:PORT``) and its processes."""

    address: str
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen] = field(default_factory=list)
    log_dir: Path | None = None

    def logs(self) -> str:
        """Everything the processes printed so far (for a failing test's message)."""
        if self.log_dir is None:
            return ""
        return "\n".join(
            f"--- {f.name}\n{f.read_text(errors='replace')}" for f in sorted(self.log_dir.glob("*.log"))
        )


def _start(args: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with open(log, "w") as out:
        return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env, stdout=out, stderr=out)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@contextlib.contextmanager
def dask_cluster(n_workers: int, *, timeout_s: float = 60.0) -> Iterator[DaskCluster]:
    """Start ``dask scheduler`` and ``n_workers`` ``dask worker`` processes; yield the
    :class:`DaskCluster` once every worker is connected; stop them all at the end.

    Raises RuntimeError (with the processes' output) if the cluster does not come up in
    ``timeout_s``.
    """
    with tempfile.TemporaryDirectory(prefix="imucap-dask-") as tmp:
        logs = Path(tmp)
        sched_file = logs / "scheduler.json"
        scheduler = _start(
            [
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            logs / "scheduler.log",
        )
        cluster = DaskCluster("", scheduler, log_dir=logs)
        try:
            cluster.address = _wait_for_address(cluster, sched_file, timeout_s)
            for i in range(n_workers):
                cluster.workers.append(
                    _start(
                        [
                            "distributed.cli.dask_worker",
                            "--scheduler-file",
                            str(sched_file),
                            "--nthreads",
                            "1",
                            "--no-nanny",
                            "--no-dashboard",
                            "--host",
                            "127.0.0.1",
                            "--name",
                            f"worker-{i}",
                        ],
                        logs / f"worker-{i}.log",
                    )
                )
            _wait_for_workers(cluster, n_workers, timeout_s)
            yield cluster
        finally:
            for proc in [*cluster.workers, scheduler]:
                _stop(proc)


def _wait_for_address(cluster: DaskCluster, sched_file: Path, timeout_s: float) -> str:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if cluster.scheduler.poll() is not None:
            raise RuntimeError(f"dask scheduler exited:\n{cluster.logs()}")
        with contextlib.suppress(OSError, ValueError, KeyError):
            return json.loads(sched_file.read_text())["address"]
        time.sleep(0.1)
    raise RuntimeError(f"dask scheduler wrote no address in {timeout_s} s:\n{cluster.logs()}")


def _wait_for_workers(cluster: DaskCluster, n: int, timeout_s: float) -> None:
    from distributed import Client

    with Client(cluster.address, timeout=timeout_s) as client:
        try:
            client.wait_for_workers(n, timeout=timeout_s)
        except TimeoutError:
            raise RuntimeError(
                f"{n} dask workers did not connect in {timeout_s} s:\n{cluster.logs()}"
            ) from None
