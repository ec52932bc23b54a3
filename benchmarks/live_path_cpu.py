"""CPU time of the live path per datagram, in-process: the soak's suits through ingest, the
pipeline and the server's pose subscribers, without the event loop, sockets or other processes.

The soak's wall-clock p99 moves with whatever else runs on the machine; the thread CPU time of
each stage does much less, so this is the figure to compare before and after a change, back to
back (run it from each checkout: ``PYTHONPATH=<checkout> python benchmarks/live_path_cpu.py``):

    python benchmarks/live_path_cpu.py                     # 3 suits x 40 nodes, 20 s of traffic
    python benchmarks/live_path_cpu.py --seconds 10 --suits 1 --nodes 15

The traffic is built first (``backend.testing.suit_load.build_suit``, the soak's suits: their
datagrams in send order), then fed as fast as it goes. The pose hub has what the server's has
during a soak: ``--clients`` WebSocket clients' subscribers that each take the pose's JSON (made
once for all of them) and a 3D view's subscriber that pickles every pose for a child process
(the message :mod:`backend.viewer.process` sends, without the socket write and with no child: what
the server did in its pose path before it sent each actor's newest from a timer instead, kept so
that checkouts before and after compare on the same work). Per datagram it prints the
median, p99 and max of thread CPU time (``time.thread_time``) and wall time for: the whole
datagram (``Ingest.feed_datagram``), the pipeline (``LivePipeline.on_samples``), its filter
(``_fuse``), the actor's pose (``Actor.pose``) and publishing (``PoseHub.publish``, the
subscribers included); "ingest" is the whole minus the pipeline; and a pose's JSON (made in the
WebSocket clients' tasks, not in the pose path; actor 1's poses). Timings are printed, never
asserted.
"""

from __future__ import annotations

import argparse
import gc
import heapq
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _timed(cls, name: str, out: dict, key: str) -> None:
    """Wrap ``cls.name`` so each call appends ``(wall s, CPU s)`` to ``out[key]``."""
    f = getattr(cls, name, None)
    if f is None:
        return
    rows = out.setdefault(key, [])
    pc, tt = time.perf_counter, time.thread_time

    def wrapper(*a, **kw):
        w0, c0 = pc(), tt()
        try:
            return f(*a, **kw)
        finally:
            rows.append((pc() - w0, tt() - c0))

    setattr(cls, name, wrapper)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="traffic to feed, s of suit time (default 20)"
    )
    ap.add_argument("--suits", type=int, default=3)
    ap.add_argument("--nodes", type=int, default=40)
    ap.add_argument("--clients", type=int, default=3, help="WebSocket clients' subscribers (default 3)")
    ap.add_argument("--no-view", action="store_true", help="without the 3D view's subscriber")
    ap.add_argument("--skip-s", type=float, default=2.0, help="leave the first seconds out (default 2)")
    args = ap.parse_args(argv)

    import backend
    from backend.ingest import Ingest
    from backend.live import pipeline as live_pipeline
    from backend.live.actor import Actor
    from backend.live.pipeline import LivePipeline
    from backend.live.poses import PoseHub
    from backend.testing.suit_load import build_suit

    live_pipeline.warm_up()
    suits = [build_suit(g + 1, args.nodes) for g in range(args.suits)]
    packets = [p.payload for p in heapq.merge(*[s.packets(duration_s=args.seconds) for s in suits])]
    ing, hub = Ingest(), PoseHub()
    pipe = LivePipeline(hub, ing.configs)
    ing.add_sample_listener(lambda batch: pipe.on_samples(batch))  # looked up at each call: timed
    raw: list = []
    ing.add_raw_listener(lambda pkt: raw.append(len(pkt.data)))  # the recorder's seam, kept cheap
    for _ in range(args.clients):
        latest: dict = {}

        def on_pose(pose, latest=latest):  # as /api/live's: the newest pose, sent from the client's task
            latest[(pose.source, pose.actor)] = pose

        hub.subscribe(on_pose)
    if not args.no_view:

        def view(pose):
            body = None if pose.body is None else (pose.body.height_m, pose.body.lengths_m)
            pickle.dumps(
                ("pose", "live", pose.actor, pose.segments, pose.parents, pose.q_world_segment,
                 pose.p_world_joint, pose.p_world_root, pose.stance, body),
                protocol=pickle.HIGHEST_PROTOCOL,
            )  # fmt: skip

        hub.subscribe(view)
    rec: dict = {}
    _timed(Ingest, "feed_datagram", rec, "datagram")
    _timed(LivePipeline, "on_samples", rec, "pipeline")
    _timed(LivePipeline, "_fuse", rec, "filter")
    _timed(Actor, "pose", rec, "pose")
    _timed(PoseHub, "publish", rec, "publish")
    # ingest alone: each datagram's time less its pipeline call's (samples datagrams only)
    feed, on_samples = Ingest.feed_datagram, LivePipeline.on_samples
    inner = [0.0, 0.0, False]
    ingest_rows = rec.setdefault("ingest", [])

    def timed_on_samples(*a, **kw):
        w0, c0 = time.perf_counter(), time.thread_time()
        try:
            return on_samples(*a, **kw)
        finally:
            inner[0] += time.perf_counter() - w0
            inner[1] += time.thread_time() - c0
            inner[2] = True

    def timed_feed(*a, **kw):
        inner[:] = [0.0, 0.0, False]
        w0, c0 = time.perf_counter(), time.thread_time()
        try:
            return feed(*a, **kw)
        finally:
            w, c = time.perf_counter() - w0, time.thread_time() - c0
            if inner[2]:
                ingest_rows.append((w - inner[0], c - inner[1]))

    Ingest.feed_datagram, LivePipeline.on_samples = timed_feed, timed_on_samples
    gc.collect()
    c0, w0 = time.process_time(), time.perf_counter()
    json_s, json_seq = [], 0
    for data in packets:
        ing.feed_datagram(data)
        pose = hub.latest.get(("live", 1))  # the clients' tasks: each pose's JSON, made once for all
        if pose is not None and pose.seq != json_seq:
            json_seq = pose.seq
            j0 = time.thread_time()
            pose.to_json()
            json_s.append(time.thread_time() - j0)
    c1, w1 = time.process_time(), time.perf_counter()

    per_s = len(packets) / args.seconds
    skip_dg = int(args.skip_s * per_s)
    n_dg = len(rec["datagram"])
    print(
        f"{backend.__file__}: {args.suits} suits x {args.nodes} nodes, {n_dg} datagrams, "
        f"{pipe.poses} poses, process CPU {1e6 * (c1 - c0) / n_dg:.0f} us a datagram "
        f"(wall {1e6 * (w1 - w0) / n_dg:.0f}); load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print(f"{'stage':10s} {'CPU median':>10s} {'p99':>8s} {'max':>8s} {'wall median':>12s} {'p99':>8s}  (us)")
    arrays = {}
    for key in ("datagram", "pipeline", "filter", "pose", "publish"):
        rows = rec.get(key)
        if not rows:
            continue
        a = np.asarray(rows) * 1e6
        a = a[int(skip_dg * len(a) / max(1, n_dg)) :]
        arrays[key] = a
        print(
            f"{key:10s} {np.median(a[:, 1]):10.1f} {np.percentile(a[:, 1], 99):8.1f} {a[:, 1].max():8.0f} "
            f"{np.median(a[:, 0]):12.1f} {np.percentile(a[:, 0], 99):8.1f}"
        )
    if "ingest" in rec:
        ingest = np.asarray(rec["ingest"]) * 1e6
        ingest = ingest[skip_dg:]
        print(
            f"{'ingest':10s} {np.median(ingest[:, 1]):10.1f} {np.percentile(ingest[:, 1], 99):8.1f} "
            f"{ingest[:, 1].max():8.0f} {np.median(ingest[:, 0]):12.1f} {np.percentile(ingest[:, 0], 99):8.1f}"
        )
    if json_s:
        j = np.asarray(json_s) * 1e6
        print(
            f"{'pose JSON':10s} {np.median(j):10.1f} {np.percentile(j, 99):8.1f} {j.max():8.0f}  (in the clients' tasks)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
