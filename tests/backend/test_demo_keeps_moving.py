"""The demo actor moves again after a calibration: a real ``imucap serve --demo``.

The wizard calibrates the demo actor through the API (still + N-pose) and the result is accepted;
the actor stands in the N-pose for ``demo_stand_s`` (8 s by default, 3.5 s here:
``--demo-stand-s``), then walks on, so takes
recorded later are not a statue. A heading reset makes it stand again, then walk on again; so
does a calibration cancelled after its N-pose step. The
movement is the spread over 3 s of ``/api/live`` poses: the left thigh's orientation and the
pelvis' position (the captured clip starts and stops walking, so a window may catch a slow
part: the thresholds sit well above a standing actor's, 1 deg and 5 mm); the figures are printed
(``-s``). Walking on is watched for as the poses come, over the last 3 s, and must show by the
time a fixed wait of the stand, the blend and a margin, then a 3-s window, would have ended.
"""

from __future__ import annotations

import json
import time

import numpy as np

from fusion.math import quaternion as qt
from tests.backend.server_harness import live_messages, run_wizard_steps, running_server, wait_until

#: the stand the server is started with, s (longer than the 2-s window that sees it standing)
STAND_S = 3.5
#: the stand and the blend back into the motion (1 s), with a margin, s
BACK_IN_MOTION_S = STAND_S + 2.5
#: walking: the left thigh's RMS spread (deg) and the pelvis' (m) over a 3-s window exceed these
#: (standing: < 1 deg, < 0.005 m)
MOVING = (5.0, 0.03)


def _spread(msgs: list[dict]) -> tuple[float, float]:
    """Spread of actor 1's live poses in ``msgs`` (``/api/live`` messages): the left thigh's angle
    to its mean orientation (RMS, deg) and the pelvis' horizontal distance to its mean position
    (RMS, m)."""
    segs = [m for m in msgs if m["type"] == "skeleton"][-1]["segments"]
    poses = [m for m in msgs if m["type"] == "pose"]
    assert len(poses) > 30, f"{len(poses)} live poses"
    q = np.array([p["q_world_segment"] for p in poses], dtype=float).reshape(len(poses), len(segs), 4)
    p = np.array([p["p_world_joint"] for p in poses], dtype=float).reshape(len(poses), len(segs), 3)
    thigh = q[:, segs.index("thigh_l")]
    thigh = thigh * np.sign(np.sum(thigh * thigh[:1], axis=-1, keepdims=True))
    mean = qt.normalize(thigh.mean(axis=0))
    thigh_deg = float(np.sqrt(np.mean(np.rad2deg(qt.angle_between(thigh, mean)) ** 2)))
    xy = p[:, segs.index("pelvis"), :2]
    root_m = float(np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=-1))))
    return thigh_deg, root_m


def _movement(srv, seconds: float = 3.0) -> tuple[float, float]:
    """:func:`_spread` of ``seconds`` of actor 1's live poses."""
    return _spread(live_messages(srv.base, "rate=30&source=live", seconds))


def _moving_again(srv, by_s: float, window_s: float = 3.0) -> tuple[float, float]:
    """The first :func:`_spread` over the last ``window_s`` s of live poses (read as they come,
    one WebSocket) that shows walking (:data:`MOVING`), within ``by_s`` s from now; else the
    last one (the caller's assert fails on it). ``by_s`` is when a fixed wait of
    :data:`BACK_IN_MOTION_S` and a ``window_s`` window would end: walking must show by then."""
    from websockets.sync.client import connect

    t_start = t_check = time.monotonic()
    msgs, seen = [], (0.0, 0.0)
    with connect(f"{srv.base.replace('http', 'ws')}/api/live?rate=30&source=live", max_size=2**22) as ws:
        skel = None
        while time.monotonic() - t_start < by_s:
            try:
                m = json.loads(ws.recv(timeout=0.5))
            except TimeoutError:
                continue
            if m["type"] == "skeleton":
                skel = m
            elif m["type"] == "pose":
                msgs.append((time.monotonic(), m))
            now = time.monotonic()
            msgs = [(t, m) for t, m in msgs if t > now - window_s]
            if skel is None or now - t_start < window_s or len(msgs) <= 30 or now < t_check:
                continue
            t_check = now + 0.25
            seen = _spread([skel] + [m for _, m in msgs])
            if seen[0] > MOVING[0] and seen[1] > MOVING[1]:
                return seen
    return seen


def test_the_demo_actor_walks_on_after_accept_a_reset_and_cancel(tmp_path):
    with running_server(tmp_path / "sessions", extra=("--demo-stand-s", str(STAND_S))) as srv:
        run_wizard_steps(srv)
        status, acc = srv.post("/api/calibration/accept")
        assert status == 200 and acc["state"] == "accepted"
        standing = _movement(srv, 2.0)  # right after accept: it stands
        moving = _moving_again(srv, BACK_IN_MOTION_S + 3.0 - 2.0)
        status, res = srv.post("/api/calibration/reset", {"kind": "heading", "actor": 1})
        assert status == 200 and res["state"] == "applied", res
        again = _moving_again(srv, BACK_IN_MOTION_S + 3.0)
        assert srv.post("/api/calibration/start", {"name": "cancelled", "facing_deg": 0})[0] == 201
        assert srv.post("/api/calibration/step/npose", {"duration_s": 2})[0] == 202
        wait_until(lambda: srv.get("/api/calibration/step/npose")["state"] != "capturing", "the N-pose step")
        status, _ = srv.post("/api/calibration/cancel")
        assert status == 200
        cancelled = _moving_again(srv, BACK_IN_MOTION_S + 3.0)
        print(
            "demo actor, left thigh RMS deg / pelvis RMS m over the window: "
            f"after accept {standing[0]:.2f} / {standing[1]:.3f}, {BACK_IN_MOTION_S:.0f} s later "
            f"{moving[0]:.2f} / {moving[1]:.3f}, after a heading reset {again[0]:.2f} / {again[1]:.3f}, "
            f"after a cancelled calibration {cancelled[0]:.2f} / {cancelled[1]:.3f}"
        )
        assert standing[0] < 2.0, standing
        for thigh_deg, root_m in (moving, again, cancelled):
            assert thigh_deg > MOVING[0] and root_m > MOVING[1], (
                moving,
                again,
                cancelled,
            )  # standing: < 1 deg, < 0.005 m
