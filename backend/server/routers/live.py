"""``WS /api/live``: node status, session state and poses.

Messages (JSON text): first ``{"type": "hello", "pose_rate_hz", "angles"}``; ``{"type": "skeleton",
"source", "actor", "segments", "parents"}`` before an actor's first pose and whenever its skeleton
changes; ``{"type": "pose", ...}`` (:meth:`backend.live.poses.Pose.to_message`) at most ``rate`` per
second per source and actor (query ``?rate=`` Hz, default 30, max 240; ``?angles=1`` adds joint
angles; ``?source=live|playback|all``, default all; ``?actor=<gateway id>`` one actor only, default
all); ``{"type": "status", "nodes", "nodes_omitted", "dropped", "capture", "playback",
"calibration"}`` every second (the active nodes only, at most ``STATUS_MAX_NODES``; made once a
second for all clients). Slow clients get the newest pose of each actor only; one that takes no
message for ``ws_send_timeout_s`` is dropped (close code 1008, or cut if its buffer is full).
At most ``ws_max_clients`` clients (both routes together): more are accepted and closed with
1013 (try again later).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from backend.ingest.gateways import DROP_REASONS
from backend.server.connections import WS_SLOW_CLIENT, WS_TRY_AGAIN_LATER
from backend.server.context import ServerContext
from backend.server.services.calibration import calibration_summary
from backend.server.services.nodes import status_nodes

router = APIRouter(prefix="/api", tags=["live"])


class SlowClient(Exception):
    """A WebSocket client took no message for ``ws_send_timeout_s``."""


async def send_or_drop(ws: WebSocket, ctx: ServerContext, text: str) -> None:
    """Send ``text``; raise :class:`SlowClient` when the client has not taken it in time.

    ``asyncio.timeout`` (Python 3.11+) times the send in the running task; ``asyncio.wait_for``
    (the 3.10 fallback) wraps every send in a task of its own, which cut the pose rate the soak's
    clients received under load from 29 to 2 poses/s."""
    try:
        if hasattr(asyncio, "timeout"):
            async with asyncio.timeout(ctx.settings.ws_send_timeout_s):
                await ws.send_text(text)
        else:  # pragma: no cover - Python 3.10
            await asyncio.wait_for(ws.send_text(text), ctx.settings.ws_send_timeout_s)
    except asyncio.TimeoutError:
        raise SlowClient from None


async def wait_or_time_out(event: asyncio.Event, timeout_s: float) -> None:
    """Wait until ``event`` is set or ``timeout_s`` has passed. ``asyncio.timeout`` waits in the
    running task; ``asyncio.wait_for`` (Python 3.11; here the 3.10 fallback) makes a task of every
    wait, one per pose a client sends, and that task's steps are more callbacks on the loop."""
    try:
        if hasattr(asyncio, "timeout"):
            async with asyncio.timeout(timeout_s):
                await event.wait()
        else:  # pragma: no cover - Python 3.10
            await asyncio.wait_for(event.wait(), timeout_s)
    except asyncio.TimeoutError:
        pass


async def admit(ws: WebSocket, ctx: ServerContext) -> bool:
    """Accept ``ws``; over ``ws_max_clients`` close it with 1013 and count it (False)."""
    await ws.accept()
    c = ctx.connections
    if c.ws_clients >= ctx.settings.ws_max_clients:
        c.ws_refused += 1
        await ws.close(
            code=WS_TRY_AGAIN_LATER,
            reason=f"{c.ws_clients} live clients already (the cap): close a page or raise --ws-max-clients",
        )
        return False
    c.ws_clients += 1
    return True


async def drop_slow(ws: WebSocket, ctx: ServerContext) -> None:
    ctx.connections.ws_slow_dropped += 1
    try:
        await asyncio.wait_for(ws.close(code=WS_SLOW_CLIENT, reason="too slow: messages not taken"), 1.0)
    except (asyncio.TimeoutError, RuntimeError, WebSocketDisconnect):
        pass


@contextlib.asynccontextmanager
async def serving(ws: WebSocket, ctx: ServerContext):
    """The body of an admitted live WebSocket. Yields a task that reads (and ignores) what the
    client sends, so that ``while not reading.done()`` ends when the client goes; a slow client
    is dropped (:func:`drop_slow`), a gone one ends quietly; the client count and the reader are
    released at the end."""

    async def reader():
        while True:
            await ws.receive_text()  # clients may ping; messages are ignored

    reading = asyncio.create_task(reader())
    try:
        yield reading
    except SlowClient:
        await drop_slow(ws, ctx)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        ctx.connections.ws_clients -= 1
        reading.cancel()


async def refuse(ws: WebSocket, reason: str) -> None:
    """Accept, then close with 4400 and ``reason``: the page sees the code and the reason."""
    await ws.accept()
    await ws.close(code=4400, reason=reason)


def status_text(ctx: ServerContext, app) -> str:
    """The status message as JSON text, made at most once every 0.5 s for every client."""
    now = time.monotonic()
    cached = getattr(app.state, "live_status", None)
    if cached is None or now - cached[0] > 0.5:
        cached = app.state.live_status = (now, json.dumps(_status(ctx), default=float))
    return cached[1]


def _status(ctx: ServerContext) -> dict:
    nodes, omitted = status_nodes(ctx)
    return {
        "type": "status",
        "time": time.time(),
        "nodes": nodes,
        "nodes_omitted": omitted,
        "dropped": {
            **{r: ctx.ingest.stats.dropped[r] for r in DROP_REASONS},
            "ws_slow_dropped": ctx.connections.ws_slow_dropped,
            "ws_refused": ctx.connections.ws_refused,
        },
        "capture": ctx.capture.status(),
        "playback": None if ctx.playback is None else ctx.playback.status(),
        "calibration": {**calibration_summary(ctx), "wizard": ctx.wizard.state},
        "latency": ctx.pipeline.latency.summary(),
    }


@router.websocket("/live")
async def live(ws: WebSocket):
    ctx: ServerContext = ws.app.state.ctx
    q = ws.query_params
    try:
        rate = min(240.0, max(0.5, float(q.get("rate", ctx.settings.live_pose_rate_hz))))
    except ValueError:
        rate = ctx.settings.live_pose_rate_hz
    angles = q.get("angles") in ("1", "true", "yes")
    want = q.get("source", "all")
    try:
        want_actor = None if q.get("actor") is None else int(q["actor"])
    except ValueError:
        await refuse(ws, "?actor= is an actor's gateway id (an integer)")
        return
    if not await admit(ws, ctx):
        return
    latest: dict[tuple[str, int], object] = {}  # (source, actor) -> newest pose not sent yet
    wake = asyncio.Event()

    def on_pose(pose):
        if (want == "all" or pose.source == want) and (want_actor is None or pose.actor == want_actor):
            latest[(pose.source, pose.actor)] = pose
            wake.set()

    unsubscribe = ctx.poses.subscribe(on_pose)
    sent_skeleton: dict[tuple[str, int], tuple] = {}
    last_sent: dict[tuple[str, int], float] = {}
    next_status = 0.0
    try:
        async with serving(ws, ctx) as reading:
            await send_or_drop(ws, ctx, json.dumps({"type": "hello", "pose_rate_hz": rate, "angles": angles}))
            while not reading.done():
                now = time.monotonic()
                if now >= next_status:
                    await send_or_drop(ws, ctx, status_text(ctx, ws.app))
                    next_status = now + 1.0
                for stream, pose in list(latest.items()):
                    if now - last_sent.get(stream, 0.0) < 1.0 / rate:
                        continue
                    del latest[stream]
                    key = (pose.segments, pose.parents)
                    if sent_skeleton.get(stream) != key:
                        await send_or_drop(
                            ws,
                            ctx,
                            json.dumps(
                                {
                                    "type": "skeleton",
                                    "source": pose.source,
                                    "actor": pose.actor,
                                    "segments": list(pose.segments),
                                    "parents": list(pose.parents),
                                }
                            ),
                        )
                        sent_skeleton[stream] = key
                    await send_or_drop(ws, ctx, pose.to_json(angles=angles))
                    last_sent[stream] = now
                wake.clear()
                timeout = min(max(0.0, next_status - time.monotonic()), 1.0 / rate)
                await wait_or_time_out(wake, max(timeout, 0.001))
    finally:
        unsubscribe()


@router.websocket("/live/samples")
async def live_samples(ws: WebSocket):
    """``WS /api/live/samples?gateway=1&node=3[&rate=30]``: one node's samples as received, SI units.

    Messages ``{"type": "samples", "gateway_id", "node", "t" (s, gateway clock), "gyr" (rad/s),
    "acc" (m/s^2), "mag" (uT)}`` with every sample since the previous message, ``rate`` messages/s
    (at most 1000 samples are kept between two messages).
    """
    from collections import deque

    import numpy as np

    ctx: ServerContext = ws.app.state.ctx
    q = ws.query_params
    try:
        gw, node = int(q.get("gateway", "1")), int(q["node"])
        rate = min(100.0, max(1.0, float(q.get("rate", "30"))))
    except (KeyError, ValueError):
        await refuse(ws, "give ?gateway=<id>&node=<id> (integers) and optionally &rate=<Hz>")
        return
    if not await admit(ws, ctx):
        return
    buf: deque = deque(maxlen=1000)

    def on_samples(batch):
        if batch.gateway_id != gw:
            return
        sel = np.flatnonzero(batch.node == node)
        for k in sel:
            buf.append(
                (float(batch.t[k]), batch.gyr[k].tolist(), batch.acc[k].tolist(), batch.mag[k].tolist())
            )

    ctx.ingest.add_sample_listener(on_samples)
    try:
        async with serving(ws, ctx) as reading:
            while not reading.done():
                await asyncio.sleep(1.0 / rate)
                if buf:
                    rows = list(buf)
                    buf.clear()
                    await send_or_drop(
                        ws,
                        ctx,
                        json.dumps(
                            {
                                "type": "samples",
                                "gateway_id": gw,
                                "node": node,
                                "t": [r[0] for r in rows],
                                "gyr": [r[1] for r in rows],
                                "acc": [r[2] for r in rows],
                                "mag": [r[3] for r in rows],
                            }
                        ),
                    )
    finally:
        ctx.ingest.remove_sample_listener(on_samples)
