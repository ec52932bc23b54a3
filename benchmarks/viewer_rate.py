"""How fast the 3D view updates with a full suit, measured end to end through the relay.

A FastAPI app with the viewer mounted runs under uvicorn; a WebSocket client connects to
``/view/body`` as the browser would and counts what arrives, while poses of the 45-segment
body with hands (15 body segments, 15 phalanges per hand) are published at a given rate. Prints a table: publish cost, scene update cost, updates drawn per second, viser
frames and bytes per second received through the relay. Run by hand::

    python benchmarks/viewer_rate.py [--rate 120] [--seconds 5]
"""

from __future__ import annotations

import argparse
import asyncio
import threading
import time

import numpy as np

from backend.testing.viewer_helpers import random_pose, relayed_viewer
from backend.viewer import ViewerParams
from fusion.skeleton.body_model import build_body


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=120.0, help="poses published per second")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--max-rate", type=float, default=120.0, help="viewer's max_rate_hz")
    args = ap.parse_args()

    sk = build_body(1.75, hands=True)
    with relayed_viewer(sk, ViewerParams(max_rate_hz=args.max_rate)) as (viewer, srv):
        rng = np.random.default_rng(0)
        poses = [random_pose(sk, rng, root=(0.01 * k, 0.0, 0.95)) for k in range(200)]
        got = {"frames": 0, "bytes": 0}
        stop = threading.Event()

        async def client():
            import viser
            from websockets.asyncio.client import connect

            url = srv.url.replace("http://", "ws://") + "/view/body"
            async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
                await ws.recv()  # the scene
                while not stop.is_set():
                    try:
                        data = await asyncio.wait_for(ws.recv(), 0.5)
                    except asyncio.TimeoutError:
                        continue
                    got["frames"] += 1
                    got["bytes"] += len(data)

        th = threading.Thread(target=lambda: asyncio.run(client()), daemon=True)
        th.start()
        time.sleep(1.0)
        s0 = viewer.stats()
        f0, b0 = got["frames"], got["bytes"]
        t0 = time.perf_counter()
        pub = 0.0
        n = int(args.rate * args.seconds)
        for k in range(n):
            q, j, r = poses[k % len(poses)]
            a = time.perf_counter()
            viewer.publish(q, j, r)
            pub += time.perf_counter() - a
            time.sleep(max(0.0, t0 + (k + 1) / args.rate - time.perf_counter()))
        elapsed = time.perf_counter() - t0
        viewer.wait_drawn(viewer.stats().drawn, 2.0)
        s1 = viewer.stats()
        frames, nbytes = got["frames"] - f0, got["bytes"] - b0
        stop.set()
        th.join(2)
    rows = [
        ("segments drawn", f"{len(sk.segments)} ({len(viewer.layout.bone_segment)} bones, "
                           f"{len(viewer.layout.ball_segment)} joints, hand stage {len(viewer.layout.hand_bones)} bones)"),
        ("poses published / s", f"{n / elapsed:.0f}"),
        ("publish cost", f"{1e6 * pub / n:.0f} us"),
        ("scene update cost (mean / max)", f"{1e3 * s1.draw_s_mean:.2f} / {1e3 * s1.draw_s_max:.2f} ms"),
        ("scene updates / s", f"{(s1.drawn - s0.drawn) / elapsed:.0f} (cap {args.max_rate:.0f})"),
        ("coalesced poses", f"{s1.coalesced - s0.coalesced}"),
        ("viser frames / s through the relay", f"{frames / elapsed:.0f}"),
        ("bytes / s through the relay", f"{nbytes / elapsed / 1e3:.0f} kB/s"),
    ]  # fmt: skip
    w = max(len(a) for a, _ in rows)
    for a, b in rows:
        print(f"{a:<{w}}  {b}")


if __name__ == "__main__":
    main()
