"""``imucap batch export|reprocess``: every session of a folder exported (or processed again with
another method) on Dask distributed, one task per session, on this machine or on a cluster."""

from __future__ import annotations

import argparse
import logging
import sys
import time

from backend.commands.errors import CliError
from backend.commands.options import add_file_options, bvh_options

#: exit status when the batch ran but at least one session failed (2 is bad input, as everywhere)
EXIT_FAILED = 1

EPILOG = f"""\
Each session becomes one file in --out named after it (the download's name, <name>_<id>.<ext>;
reprocess adds _<method>), the same bytes as `imucap export` of that session. Files are written
under a temporary name and renamed when complete: run the same command again after an
interruption and the sessions whose file is there are skipped.

Without --scheduler the batch runs on a Dask LocalCluster of --workers processes on this machine.
With --scheduler it runs on that cluster (`dask scheduler` and `dask worker tcp://HOST:8786` on
the machines): the workers must see --sessions and --out at the same paths (a shared folder), or
give fsspec URLs (s3://bucket/archive, sftp://host/archive, zip://sessions::file:///study.zip;
the protocol's fsspec package, such as s3fs, installed on every worker).

Exit status: 0 every session written or already there; {EXIT_FAILED} the batch ran but some sessions
failed (listed at the end with the reason); 2 bad options or no cluster to run on; 130
interrupted (Ctrl-C)."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="export (or reprocess) every session of a folder on a Dask cluster",
        description=(
            "export: every session of --sessions as the sessions page downloads it (the method,\n"
            "calibrations and filter state saved with it). reprocess: processed again with --method\n"
            "instead, written to --out (the sessions themselves are left as they are)."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("action", choices=("export", "reprocess"), help="what to do with each session")
    p.add_argument(
        "--sessions", required=True, metavar="DIR|URL", help="the sessions folder, or an fsspec URL of one"
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR|URL",
        help="where the files go (a folder or URL, made if missing)",
    )
    p.add_argument(
        "--method",
        default=None,
        help="reprocess: the orientation method to process with (offline: imucap HD, the whole take smoothed)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:8786",
        help="a running Dask scheduler to run on (default: a LocalCluster on this machine)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="LocalCluster: worker processes (default one per CPU); --scheduler: wait for N workers",
    )
    add_file_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from backend.batch.job import Job
    from backend.batch.location import LocationError, Output, absolute, list_sessions
    from backend.batch.progress import Progress, summary_lines
    from backend.batch.run import ClusterUnavailable, dask_client, run_batch

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be 1 or more, got {args.workers}")
    try:
        job = Job(
            args.action,
            args.format,
            absolute(args.out),
            method=args.method,
            table=args.table,
            actor=args.actor,
            bvh=bvh_options(args),
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    try:
        ids = list_sessions(args.sessions)
    except LocationError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot list the sessions folder {args.sessions}: {exc.strerror or exc}") from None
    if not ids:
        raise CliError(f"no sessions in {args.sessions} (session folders hold a meta.json)")
    try:
        Output(job.out_dir).make()
    except LocationError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot make the output folder {args.out}: {exc.strerror or exc}") from None
    what = f"batch {args.action} {args.format}"
    t0 = time.monotonic()
    try:
        with dask_client(args.scheduler, args.workers) as client:
            n = len(client.scheduler_info()["workers"])
            print(f"{what}: {len(ids)} sessions on {n} workers ({client.scheduler.address})", file=sys.stderr)
            progress = Progress(len(ids), what)
            progress.start()
            try:
                outcomes = run_batch(client, args.sessions, ids, job, progress.update)
            except KeyboardInterrupt:
                logging.disable(logging.CRITICAL)  # the cluster's own tracebacks while it stops
                raise
    except ClusterUnavailable as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        print(
            f"\n{what}: interrupted after {progress.done} of {len(ids)} sessions; every file in {args.out} "
            "is complete: run the same command again to do the rest",
            file=sys.stderr,
        )
        return 130
    for line in summary_lines(what, outcomes, time.monotonic() - t0, str(args.out)):
        print(line, file=sys.stderr)
    return EXIT_FAILED if any(o.status == "failed" for o in outcomes) else 0
