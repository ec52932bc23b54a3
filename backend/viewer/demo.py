"""Watch the 3D view without the server: the shipped captured motion, or the scripted actor.

Plays the true segment orientations of the demo motion (no sensors, no fusion) into a
:class:`SkeletonViewer` served through :func:`backend.viewer.relay.mount_viewer`, in real time::

    python -m backend.viewer.demo                      # the captured walk, looping
    python -m backend.viewer.demo --actions npose,rotate,tpose,walk --every 8

then open http://127.0.0.1:8090/view/body or /view/hand. Ctrl-C stops.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv=None) -> None:
    from fastapi import FastAPI

    from backend.suit.virtual_suit import DEMO_MOTION
    from backend.viewer import SkeletonViewer
    from backend.viewer.relay import mount_viewer
    from fusion.simulation.bvh import parse_bvh
    from fusion.simulation.motion_imu import MotionImuParams, suit_motion
    from fusion.simulation.scripted_motion import ACTIONS, MotionTimeline
    from fusion.skeleton.body_model import build_body

    ap = argparse.ArgumentParser(description="Play the demo motion into the 3D view.")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8090)
    ap.add_argument("--rate", type=float, default=60.0, help="poses per second")
    ap.add_argument("--actions", default="", help=f"comma-separated scripted actions ({', '.join(ACTIONS)})")
    ap.add_argument("--every", type=float, default=8.0, help="seconds per scripted action")
    args = ap.parse_args(argv)
    actions = [a for a in args.actions.split(",") if a]
    for a in actions:
        if a not in ACTIONS:
            ap.error(f"unknown action {a!r}; choose from {', '.join(ACTIONS)}")

    import uvicorn

    motion = suit_motion(parse_bvh(DEMO_MOTION.read_text()),
                         MotionImuParams(rate_hz=100.0, hands=True, loop=True), rng=np.random.default_rng(0))  # fmt: skip
    timeline = MotionTimeline(motion)
    skeleton = build_body(1.75, hands=True)
    if tuple(motion.segments) != skeleton.segments:
        raise RuntimeError("the demo motion's segments do not match the skeleton's")
    viewer = SkeletonViewer(skeleton).start()
    app = FastAPI()
    mount_viewer(app, viewer)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning")
    server = uvicorn.Server(config)
    import threading

    threading.Thread(target=server.run, daemon=True).start()
    print(f"3D view: http://{args.host}:{args.port}/view/body  and  /view/hand  (Ctrl-C stops)")
    t0 = time.monotonic()
    next_switch, i_action = t0 + (args.every if actions else np.inf), 0
    try:
        while True:
            now = time.monotonic()
            k = int((now - t0) * motion.rate_hz)
            if now >= next_switch:
                timeline.perform(actions[i_action % len(actions)], k)
                print(f"  performing {actions[i_action % len(actions)]}")
                i_action += 1
                next_switch += args.every
            kk = np.array([k])
            q = timeline.q_world_segment[kk][0]
            root = timeline.p_world_joint[kk][0, 0]
            viewer.publish(q, None, root)
            time.sleep(max(0.0, 1.0 / args.rate - (time.monotonic() - now)))
    except KeyboardInterrupt:
        pass
    finally:
        server.should_exit = True
        viewer.stop()


if __name__ == "__main__":
    main()
