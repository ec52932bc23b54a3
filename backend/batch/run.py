"""A batch on Dask distributed: the cluster it runs on (:func:`dask_client`: a ``LocalCluster``
of worker processes, or an existing scheduler) and the run itself (:func:`run_batch`: one task per
session, outcomes as they finish). The sessions of a folder or URL: :mod:`backend.batch.location`
(:func:`list_sessions` is re-exported here).
"""

from __future__ import annotations

import contextlib
import logging
import os
import uuid
from collections.abc import Callable, Iterator

from backend.batch.job import Job, Outcome, run_session
from backend.batch.location import absolute, list_sessions

__all__ = ["list_sessions", "default_workers", "dask_client", "run_batch", "ClusterUnavailable"]

#: how long to wait for the scheduler to answer, and for the workers asked for, s
CONNECT_TIMEOUT_S = 30.0


class ClusterUnavailable(RuntimeError):
    """The scheduler cannot be reached, or the workers asked for did not come; the message says
    what to start."""


def default_workers() -> int:
    """One worker process per CPU this process may run on (each runs one session at a time)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator:
    """A ``distributed.Client``: on a new ``LocalCluster`` of ``workers`` processes (None:
    :func:`default_workers`) of one thread each, closed at the end; or, with ``scheduler``
    (``tcp://HOST:8786``), on that cluster, waiting until ``workers`` (if given) are connected.

    Raises :class:`ClusterUnavailable` if the scheduler does not answer or the workers do not come.
    """
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = workers or default_workers()
        with (
            LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterUnavailable(
            f"cannot reach the Dask scheduler at {scheduler} ({exc}); start one with `dask scheduler` "
            "and workers with `dask worker ADDRESS`, or leave out --scheduler to run on this machine"
        ) from None
    with client:
        if workers:
            try:
                client.wait_for_workers(workers, timeout=CONNECT_TIMEOUT_S)
            except TimeoutError:
                have = len(client.scheduler_info()["workers"])
                raise ClusterUnavailable(
                    f"the scheduler at {scheduler} has {have} workers, not the {workers} asked for, "
                    f"after {CONNECT_TIMEOUT_S:.0f} s; start more with `dask worker {scheduler}` "
                    "or ask for fewer with --workers"
                ) from None
        yield client


def run_batch(
    client, sessions: str | os.PathLike, ids: list[str], job: Job, on_outcome: Callable[[Outcome], None]
) -> list[Outcome]:
    """Run ``job`` on every session of ``ids`` in the sessions folder or URL ``sessions``, one Dask task
    each; ``on_outcome(outcome)`` as each finishes; returns the outcomes in the order of ``ids``.

    A task that raised, or whose worker died, is a ``failed`` outcome with the error's type and
    message: one bad session never stops the others.
    """
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]  # keys unique to this run: a shared scheduler never mixes two runs
    folder = absolute(sessions)
    futures = {
        client.submit(
            run_session, folder, sid, job, key=f"imucap-{job.action}-{sid}-{token}", pure=False
        ): sid
        for sid in ids
    }
    outcomes: dict[str, Outcome] = {}
    for future in as_completed(futures):
        sid = futures[future]
        try:
            outcome = future.result()
        except Exception as exc:  # noqa: BLE001 - any error of one session is that session's failure
            outcome = Outcome(sid, "failed", reason=f"{type(exc).__name__}: {exc}")
        future.release()
        outcomes[sid] = outcome
        on_outcome(outcome)
    return [outcomes[sid] for sid in ids]
