"""``imucap serve``: the server (REST API, live WebSocket, sessions), optionally with the demo suit."""

from __future__ import annotations

import argparse
import gc
import secrets
import sys
from pathlib import Path

from backend.commands.errors import CliError
from backend.commands.options import add_suit_fault_options


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="run the imucap server: live poses, calibration, recording, playback, downloads",
        description=(
            "Run the server. Settings also come from the environment (IMUCAP_HOST, IMUCAP_PORT, "
            "IMUCAP_UDP_PORT, IMUCAP_TOKEN, IMUCAP_SESSIONS_DIR, ...); options given here win. "
            "Listening beyond 127.0.0.1 always requires a token (one is generated if none is given)."
        ),
    )
    p.add_argument("--host", default=None, help="HTTP address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default 8000)")
    p.add_argument("--udp-port", type=int, default=None, help="UDP port for gateways (default 9870)")
    p.add_argument("--udp-host", default=None, help="UDP address (default: the HTTP host)")
    p.add_argument(
        "--slimevr-port",
        type=int,
        default=None,
        help="UDP port for SlimeVR trackers and owoTrack phones, on the UDP address (default 6969; 0: off)",
    )
    p.add_argument(
        "--can", metavar="INTERFACE[:CHANNEL]", default=None, help="also read a CAN bus via python-can"
    )
    p.add_argument("--sessions", type=Path, default=None, help="sessions folder (default ./sessions)")
    p.add_argument(
        "--token", default=None, help="access token (default: none on loopback, generated otherwise)"
    )
    p.add_argument("--method", default=None, help="orientation method of the live pipeline (default imucap)")
    p.add_argument(
        "--demo", action="store_true", help="run the virtual suit (shipped CMU walk, looping) over UDP"
    )
    p.add_argument("--hands", action="store_true", help="with --demo: finger nodes too")
    p.add_argument(
        "--demo-stand-s",
        type=float,
        default=None,
        metavar="S",
        help="with --demo: after a calibration (accepted or cancelled) or a reset the virtual actor "
        "stands in the N-pose S seconds, then walks on (default 8; inf: it keeps standing)",
    )
    add_suit_fault_options(p, prefix="demo-")
    p.add_argument(
        "--jitter-buffer-ms",
        type=float,
        default=None,
        help="how long ingest waits for late or re-sent datagrams (default 10 ms; raise it on slow WiFi)",
    )
    p.add_argument("--no-view", action="store_true", help="do not run the 3D view (viser) at /view")
    p.add_argument(
        "--view-in-process",
        action="store_true",
        help="draw the 3D view in the server's process (default: a child process of its own, "
        "so the view never delays the pipeline)",
    )
    p.add_argument(
        "--ws-deflate",
        action="store_true",
        help="compress WebSocket messages for clients that offer it (costs CPU; for slow links)",
    )
    p.add_argument("--log-level", default="info", help="uvicorn log level (default info)")
    # ---- phantom gateways and connection floods ----
    p.add_argument(
        "--gateway-timeout",
        type=float,
        default=None,
        metavar="S",
        help="forget a gateway or node silent this long, s (default 30; a node that only said hello is silent)",
    )
    p.add_argument(
        "--max-gateways", type=int, default=None, help="gateways (suits) tracked at most (default 8)"
    )
    p.add_argument(
        "--max-nodes-per-gateway",
        type=int,
        default=None,
        help="nodes tracked per gateway at most (default 64)",
    )
    p.add_argument(
        "--max-connections",
        type=int,
        default=None,
        help="open HTTP/WebSocket connections at most (default 1000)",
    )
    p.add_argument(
        "--header-timeout",
        type=float,
        default=None,
        metavar="S",
        help="close a connection that has not sent its whole request within this long, s (default 10)",
    )
    p.add_argument(
        "--ws-max-clients", type=int, default=None, help="live WebSocket clients at most (default 32)"
    )
    # ---- Host/Origin checks and the token (docs/api.md, "Auth") -------------------------------
    p.add_argument(
        "--allow-host",
        action="append",
        default=None,
        metavar="NAME",
        help="also answer to this Host name (repeatable), e.g. the machine's DNS name or a proxy's; "
        "loopback names and the addresses the server listens on are always accepted",
    )
    p.add_argument(
        "--token-file",
        type=Path,
        default=None,
        metavar="PATH",
        help="read the access token from this file's first line (keeps it out of `ps`; or IMUCAP_TOKEN)",
    )
    # ---- live VMC streams (docs/integrations.md) -----------------------------------------------
    p.add_argument(
        "--vmc",
        action="append",
        default=None,
        metavar="HOST:PORT",
        help="stream the first actor's poses as VMC (OSC) at 60 Hz to this receiver (repeatable), e.g. "
        "127.0.0.1:39539 for Blender's VMC add-on, EVMC4U, VSeeFace or VNyan",
    )
    # ---- x-io x-IMU3 sensors (docs/hardware.md) ------------------------------------------------
    p.add_argument(
        "--ximu3",
        action="append",
        default=None,
        metavar="auto|udp://HOST[:PORT[:SEND_PORT]]|tcp://HOST[:PORT]",
        help="read x-io x-IMU3 sensors (repeatable): 'auto' discovers them on the network (their "
        "announcements on UDP port 10000), or connect to one by address (UDP port 9000, TCP 7000 "
        "by default); each device is a node of one x-IMU3 suit, its name decides its segment",
    )
    p.set_defaults(func=run)


def build_settings(args: argparse.Namespace):
    from backend.server.settings import Settings, is_loopback

    over = {
        k: v
        for k, v in {
            "host": args.host,
            "port": args.port,
            "udp_port": args.udp_port,
            "udp_host": args.udp_host,
            "slimevr_port": getattr(args, "slimevr_port", None),
            "can": args.can,
            "sessions_dir": args.sessions,
            "token": args.token,
            "method": args.method,
            "jitter_buffer_ms": getattr(args, "jitter_buffer_ms", None),
            "gateway_timeout_s": getattr(args, "gateway_timeout", None),
            "max_gateways": getattr(args, "max_gateways", None),
            "max_nodes_per_gateway": getattr(args, "max_nodes_per_gateway", None),
            "max_connections": getattr(args, "max_connections", None),
            "http_header_timeout_s": getattr(args, "header_timeout", None),
            "ws_max_clients": getattr(args, "ws_max_clients", None),
        }.items()
        if v is not None
    }
    if args.demo:
        over["demo"] = True
    if args.hands:
        over["demo_hands"] = True
    if getattr(args, "demo_stand_s", None) is not None:
        over["demo_stand_s"] = args.demo_stand_s
    if getattr(args, "demo_yaw_drift", 0.0):
        over["demo_yaw_drift_deg_s"] = args.demo_yaw_drift
    if getattr(args, "demo_strap_slip", None) is not None:
        over["demo_strap_slip"] = args.demo_strap_slip
    if getattr(args, "demo_mag_disturbance", None) is not None:
        over["demo_mag_disturbance"] = args.demo_mag_disturbance
    if getattr(args, "ws_deflate", False):
        over["ws_deflate"] = True
    if getattr(args, "allow_host", None):
        over["allow_hosts"] = list(args.allow_host)
    if getattr(args, "token_file", None) is not None:
        over["token_file"] = args.token_file
    if getattr(args, "vmc", None):
        over["vmc"] = list(args.vmc)
    if getattr(args, "ximu3", None):
        over["ximu3"] = list(args.ximu3)
    s = Settings(**over)
    check_token_length(s)
    if s.token_value is None and not is_loopback(s.host):
        from pydantic import SecretStr

        s = s.model_copy(update={"token": SecretStr(secrets.token_urlsafe(24))})
    return s


def check_token_length(settings) -> None:
    """Refuse a short token when listening beyond loopback (:data:`MIN_TOKEN_CHARS`)."""
    from backend.server.settings import MIN_TOKEN_CHARS, is_loopback

    tok = settings.token_value
    if tok is not None and len(tok) < MIN_TOKEN_CHARS and not is_loopback(settings.host):
        raise CliError(
            f"the access token has {len(tok)} characters; listening on {settings.host} (beyond this "
            f"machine) needs at least {MIN_TOKEN_CHARS} characters: leave --token out to get a generated "
            "one, or make one with: python -c 'import secrets; print(secrets.token_urlsafe(24))'"
        )


def url_of(settings, path: str = "") -> str:
    host = settings.host
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    url = f"http://{shown}:{settings.port}/{path}"
    return url + (f"?token={settings.token_value}" if settings.token_value else "")


def raise_open_files_limit() -> tuple[int, int]:
    """Raise this process's open-file limit (``RLIMIT_NOFILE``) to its hard limit, so a flood of
    connections meets ``--max-connections`` long before the descriptors run out; returns
    ``(soft, hard)`` after (``(-1, -1)`` where there is no such limit)."""
    try:
        import resource
    except ImportError:  # not on POSIX
        return -1, -1
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError):
            pass
    return soft, hard


def _validation_message(e: dict) -> str:
    loc = ".".join(map(str, e["loc"]))
    msg = e["msg"].removeprefix("Value error, ")
    return f"{loc}: {msg}" if loc else msg


#: how long a thread may hold the GIL before another one waiting for it gets it, s (Python's
#: default is 5 ms). The server's event loop does many short steps that each release the GIL for
#: a system call (accept, recv, send); with another thread busy (the demo suit's, the 3D view's,
#: uvicorn's thread pool) every one of them waited up to 5 ms to get it back: 2,000 half-sent
#: requests and 100 WebSocket handshakes in a burst kept the next /api/health waiting 0.9-1.4 s,
#: 0.28-0.35 s with 1 ms (docs/reliability.md, "Attacks and faults")
GIL_SWITCH_INTERVAL_S = 0.001


def freeze_startup_objects() -> None:
    """Keep what start-up made (modules, classes, the app and what its lifespan started: tens of
    thousands of objects) out of the garbage collector's full collections (``gc.freeze``), once
    what is garbage is collected; called when the server listens.

    A connection flood makes enough objects to set off a full collection, which walked all of
    them: a 210-ms stop of the event loop in the middle of a burst (a ``/api/health`` probe
    behind it waited that long); what is made later is collected as before."""
    gc.collect()
    gc.freeze()


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from backend.server.app import create_app

    try:
        settings = build_settings(args)
    except ValidationError as exc:
        raise CliError("; ".join(_validation_message(e) for e in exc.errors())) from None
    view = None
    if not getattr(args, "no_view", False):
        from backend.viewer.feed import ViewFeed

        in_process = getattr(args, "view_in_process", False)
        view = ViewFeed(settings.height_m, hands=True, process=not in_process, private=True)
    app = create_app(settings, viewer=view)
    from backend.server.connections import ConnectionGuard
    from backend.server.listener import run_server

    guard = ConnectionGuard(
        app.state.ctx.connections, settings.max_connections, settings.http_header_timeout_s
    )
    soft, _ = raise_open_files_limit()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    if 0 < soft < settings.max_connections + 200:
        print(
            f"  warning: only {soft} open files allowed (ulimit -n); lower --max-connections below it",
            flush=True,
        )
    print(f"imucap server: open {url_of(settings)}", flush=True)
    if view is not None:
        print(
            f"  3D view: {url_of(settings, 'view/body')}  (hands: {url_of(settings, 'view/hand')})",
            flush=True,
        )
    if settings.host in ("0.0.0.0", "", "::"):
        print(
            "  (listening on all interfaces: use this machine's address on the network, with the token)",
            flush=True,
        )
    print(
        f"  gateways: UDP {settings.effective_udp_host}:{settings.udp_port}"
        f"{f';  SlimeVR trackers: UDP {settings.slimevr_port}' if settings.slimevr_port else ''}"
        f"{'  (demo suit running)' if settings.demo else ''};  sessions: {Path(settings.sessions_dir).resolve()}"
        f";  API docs: /docs",
        flush=True,
    )
    if settings.ximu3:
        print(f"  x-IMU3 sensors: {', '.join(settings.ximu3)} (status in /api/health -> ximu3)", flush=True)
    try:
        # uvicorn.run's server, with every queued connection taken each loop turn (listener.py)
        config = uvicorn.Config(
            app,
            host=settings.host,
            port=settings.port,
            log_level=args.log_level,
            ws_max_size=settings.ws_max_bytes,
            ws_per_message_deflate=settings.ws_deflate,
            server_header=False,
            http=guard.http_protocol(),
            ws=guard.ws_protocol(),
            # a backstop: the guard keeps open connections near max_connections (the ones it cuts
            # leave on the next loop turn), so uvicorn's 503 answers only when twice as many
            # connections or requests are open at once
            limit_concurrency=2 * settings.max_connections,
            timeout_keep_alive=settings.http_keep_alive_s,
        )
        run_server(config, started=freeze_startup_objects)
    except OSError as exc:
        raise CliError(str(exc)) from None
    return 0
