"""The FastAPI application: ``create_app(settings, viewer=None)`` and its lifespan.

The lifespan opens the session store (rebuilding the index, marking interrupted sessions),
starts ingest (UDP, optionally CAN and x-IMU3 sensors), the live pipeline, the demo suit (``--demo``) and the
viewer, and stops them in reverse order.

Seam for the viewer: pass any object with some of

- ``attach(app, ctx)``: called by ``create_app``; add routes or mounts to ``app`` (they are behind
  the same token middleware), keep ``ctx``;
- ``async start(ctx)`` / ``async stop()``: called by the lifespan after the pipeline started /
  before it stops; subscribe to poses with ``ctx.poses.subscribe(fn)`` (``fn(pose)`` runs on the
  event loop for every live and playback :class:`~backend.live.poses.Pose`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import time
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.responses import FileResponse, JSONResponse

from backend.server.auth import AuthMiddleware, BodyLimitMiddleware, TokenAuth, install_log_redaction
from backend.server.context import ServerContext
from backend.server.origin import HostOriginMiddleware, HostOriginPolicy
from backend.server.settings import Settings

__all__ = ["create_app"]

log = logging.getLogger("imucap.server")

PAGE_NAME = re.compile(r"[a-z0-9_-]+\.(html|css|js|svg|png|ico)")
STATIC = Path(__file__).resolve().parents[2] / "frontend_static"


def _demo_suit(settings: Settings):
    from backend.suit.virtual_suit import DEMO_MOTION, SuitParams, VirtualSuit

    return VirtualSuit.from_bvh(
        DEMO_MOTION,
        SuitParams(
            rate_hz=100,
            hands=settings.demo_hands,
            loop=True,
            seed=settings.demo_seed,
            yaw_drift_deg_s=settings.demo_yaw_drift_deg_s,
            strap_slip=settings.demo_strap_slip,
            mag_disturbance=settings.demo_mag_disturbance,
        ),
    )


async def _start_slimevr(ctx: ServerContext) -> None:
    """Listen for SlimeVR trackers (``--slimevr-port``, 0: off) with their saved assignments; a
    port in use is reported (``/api/health``: ``slimevr.error``), the server runs without it."""
    from backend.ingest import SlimeVRSource
    from backend.sessions.tracker_assignments import (
        load_assignments,
        load_tracker_actors,
        save_tracker_actors,
    )

    s = ctx.settings
    if not s.slimevr_port:
        return
    feed = ctx.ingest.slimevr
    feed.assignments = load_assignments(ctx.store.root)
    feed.actors = load_tracker_actors(ctx.store.root)

    def save_actors() -> None:  # a new tracker's node id: kept across restarts
        try:
            save_tracker_actors(ctx.store.root, feed.actors)
        except OSError as exc:
            log.warning("cannot save the SlimeVR boards' actors: %s", exc)

    feed.on_actors_change = save_actors
    src = SlimeVRSource(ctx.ingest, s.effective_udp_host, s.slimevr_port)
    try:
        await src.start()
    except OSError as exc:
        ctx.slimevr_error = (
            f"cannot listen for SlimeVR trackers on UDP {s.effective_udp_host}:{s.slimevr_port} "
            f"({exc.strerror or exc}): stop the program using it (SlimeVR-Server?), pick another port "
            "with --slimevr-port, or turn it off with --slimevr-port 0"
        )
        log.warning(ctx.slimevr_error)
        return
    ctx.sources.append(src)
    ctx.slimevr_address = src.address


@asynccontextmanager
async def lifespan(app: FastAPI):
    from backend.ingest import CanSource, Ingest, IngestParams, TimingParams, UdpSource, parse_can_spec
    from backend.live.pipeline import LivePipeline, warm_up
    from backend.live.poses import PoseHub
    from backend.live.wizard import CalibrationWizard
    from backend.sessions.actors import load_actors
    from backend.sessions.current_calibration import load_calibration_times, load_current_calibration
    from backend.sessions.manager import CaptureManager
    from backend.sessions.store import SessionStore
    from backend.sessions.tracker_assignments import NODES, load_assignments
    from fusion.calibration.result import CalibrationResult

    ctx: ServerContext = app.state.ctx
    s = ctx.settings
    ctx.store = SessionStore(s.sessions_dir)
    ctx.store.open()
    await asyncio.get_running_loop().run_in_executor(None, warm_up, s.method)
    ctx.poses = PoseHub()
    ctx.ingest = Ingest(
        IngestParams(
            timing=TimingParams(jitter_buffer_s=s.jitter_buffer_ms / 1000.0),
            gateway_timeout_s=s.gateway_timeout_s,
            max_gateways=s.max_gateways,
            max_nodes_per_gateway=s.max_nodes_per_gateway,
        )
    )
    cal, cal_source, own = load_current_calibration(ctx.store.root)
    suit = None
    if s.demo:
        suit = await asyncio.get_running_loop().run_in_executor(None, _demo_suit, s)
        # the demo suit's mountings are known: they are in force (no saved calibration is) until
        # the wizard produces one
        cal = CalibrationResult.identity(suit.motion.segments).replace(
            q_segment_sensor=suit.motion.q_segment_sensor,
            quality={"heading": {"mode": "shared", "facing_deg": math.degrees(suit.params.heading_rad)}},
        )
        cal_source, own = "demo: the virtual suit's known sensor mountings", {}
    ctx.calibration_source = cal_source
    ctx.actor_calibration_sources = {a: src for a, (_, src) in own.items()}
    ctx.actors = load_actors(ctx.store.root)
    # the demo's known mountings are in force from now on
    ctx.calibration_times = {None: time.time()} if s.demo else load_calibration_times(ctx.store.root)
    ctx.pipeline = LivePipeline(
        ctx.poses,
        ctx.ingest.configs,
        method=s.method,
        height_m=s.height_m,
        calibration=cal,
        actor_calibrations={a: c for a, (c, _) in own.items()},
        actor_bodies={a: settings.body for a, settings in ctx.actors.items()},
    )
    ctx.ingest.node_segments = load_assignments(ctx.store.root, NODES)  # before any node says hello
    ctx.ingest.add_sample_listener(ctx.pipeline.on_samples)
    ctx.ingest.add_expiry_listener(lambda e: ctx.pipeline.forget(e.gateway_id, e.nodes))
    ctx.wizard = CalibrationWizard()
    ctx.ingest.add_sample_listener(ctx.wizard.on_samples)
    ctx.capture = CaptureManager(ctx.store, ctx.ingest, ctx.pipeline, flush_s=s.recorder_flush_s)
    udp = UdpSource(ctx.ingest, s.effective_udp_host, s.udp_port)
    try:
        await udp.start()
    except OSError as exc:
        log.error(
            "cannot listen for gateways on UDP %s:%d (%s): pick another port with --udp-port",
            s.effective_udp_host,
            s.udp_port,
            exc.strerror or exc,
        )
        ctx.store.close()
        raise
    ctx.sources.append(udp)
    ctx.udp_address = udp.address
    await _start_slimevr(ctx)
    if s.can:
        iface, channel = parse_can_spec(s.can)
        can_src = CanSource(ctx.ingest, iface, channel, bitrate=s.can_bitrate, fd=s.can_fd)
        await can_src.start()
        ctx.sources.append(can_src)
    if s.ximu3:
        from backend.ingest.ximu3_source import Ximu3Source, parse_ximu3_spec

        ctx.ximu3 = Ximu3Source(ctx.ingest, [parse_ximu3_spec(t) for t in s.ximu3])
        await ctx.ximu3.start()
        ctx.sources.append(ctx.ximu3)
    if suit is not None:
        host = "127.0.0.1" if ctx.udp_address[0] in ("0.0.0.0", "") else ctx.udp_address[0]
        host = "::1" if host == "::" else host
        ctx.suit_runner = suit.start_udp(host, ctx.udp_address[1])
    if ctx.viewer is not None and hasattr(ctx.viewer, "start"):
        await ctx.viewer.start(ctx)
    from backend.streams.manager import start_configured_streams

    ctx.streams = await start_configured_streams(ctx.poses, s.vmc)
    log.info("imucap server ready: UDP %s:%d%s", *ctx.udp_address[:2], " (demo suit running)" if suit else "")
    try:
        yield
    finally:
        ctx.streams.stop_all()
        if ctx.suit_runner is not None:
            await asyncio.get_running_loop().run_in_executor(None, ctx.suit_runner.stop)
        if ctx.playback is not None:
            await ctx.playback.stop()
            ctx.playback = None
        if ctx.capture.active:
            try:
                await ctx.capture.stop()
            except Exception:  # noqa: BLE001
                log.exception("stopping the running capture failed")
        if ctx.viewer is not None and hasattr(ctx.viewer, "stop"):
            await ctx.viewer.stop()
        for src in reversed(ctx.sources):
            await src.stop()
        ctx.store.close()


def create_app(settings: Settings | None = None, viewer=None) -> FastAPI:
    """The app. ``settings`` default to ``Settings()`` (environment); see the module doc for ``viewer``."""
    from backend import __version__
    from backend.server.errors import install_error_handlers
    from backend.server.routers import (
        actors,
        calibration,
        health,
        live,
        nodes,
        playback,
        sessions,
        streams,
        trackers,
    )

    settings = Settings() if settings is None else settings
    from backend.server.apidocs import install_api_docs

    install_log_redaction(settings.token_value)
    auth = TokenAuth(settings.token_value)
    app = FastAPI(
        title="imucap",
        version=__version__,
        lifespan=lifespan,
        docs_url=None,  # install_api_docs: Swagger UI from bundled files, nothing from a CDN
        redoc_url=None,
        description="Inertial motion capture server: live poses, calibration, recording, playback, "
        "downloads. See docs/api.md.",
    )
    app.state.ctx = ServerContext(settings=settings, auth=auth, viewer=viewer)
    install_error_handlers(app)
    install_api_docs(app, "imucap")
    for r in (
        health.router,
        actors.router,
        nodes.router,
        sessions.router,
        playback.router,
        calibration.router,
        live.router,
        streams.router,
        trackers.router,
    ):
        app.include_router(r)

    @app.get("/", include_in_schema=False)
    def index():
        page = STATIC / "index.html"
        if page.is_file():
            return FileResponse(page, headers={"Cache-Control": "no-cache"})
        return JSONResponse({"imucap": __version__, "api": "/docs"})

    if viewer is not None and hasattr(viewer, "attach"):
        viewer.attach(app, app.state.ctx)

    @app.get("/{name}", include_in_schema=False)
    def static_page(name: str):
        """The browser pages and their assets (``frontend_static/``, flat); after the viewer's routes."""
        page = STATIC / name
        if PAGE_NAME.fullmatch(name) and page.is_file():
            return FileResponse(page, headers={"Cache-Control": "no-cache"})
        raise HTTPException(404, f"no page {name!r}; start at /")

    if settings.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["*"],
            allow_headers=["*"],
            allow_credentials=True,
        )
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(AuthMiddleware, auth=auth)
    # outermost: a request for another name or from another origin is refused before anything else
    app.add_middleware(
        HostOriginMiddleware,
        policy=HostOriginPolicy(
            bind_host=settings.host,
            allow_hosts=tuple(settings.allow_hosts),
            allow_origins=tuple(settings.cors_origins),
        ),
        counters=app.state.ctx.connections,
    )
    return app
