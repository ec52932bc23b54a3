"""Server settings: one pydantic-settings class, from the environment (``IMUCAP_*``) and the CLI.

Nothing is created at import time: ``Settings()`` reads the environment when called.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

__all__ = ["Settings", "is_loopback", "MIN_TOKEN_CHARS"]

#: the shortest access token accepted when listening beyond loopback
MIN_TOKEN_CHARS = 16


def is_loopback(host: str) -> bool:
    """True if ``host`` only accepts connections from this machine."""
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _items(v) -> list[str]:
    """A repeatable option's values: a list, or one comma-separated string (the environment)."""
    if isinstance(v, str):
        v = v.split(",")
    return [h.strip() for h in v if h and h.strip()]


class Settings(BaseSettings):
    """Everything ``imucap serve`` can be told. Environment: ``IMUCAP_<NAME>`` (e.g. ``IMUCAP_TOKEN``)."""

    model_config = SettingsConfigDict(env_prefix="IMUCAP_", extra="ignore")

    host: str = Field("127.0.0.1", description="HTTP address to bind; beyond loopback a token is required")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0: a free one)")
    udp_host: str | None = Field(None, description="UDP address for gateways (default: the HTTP host)")
    udp_port: int = Field(9870, ge=0, le=65535, description="UDP port for gateway datagrams (0: a free one)")
    slimevr_port: int = Field(
        6969, ge=0, le=65535,
        description="UDP port for SlimeVR trackers and owoTrack phones, on the UDP address (0: off); "
        "a port in use (SlimeVR-Server running) is reported in /api/health, the server starts anyway",
    )  # fmt: skip
    can: str | None = Field(None, description="python-can INTERFACE[:CHANNEL], e.g. slcan:/dev/ttyACM0")
    can_bitrate: int = Field(1_000_000, gt=0)
    can_fd: bool = False
    sessions_dir: Path = Field(Path("sessions"), description="folder of recorded sessions")
    token: SecretStr | None = Field(None, description="access token; generated when binding beyond loopback")
    demo: bool = Field(False, description="run the virtual suit over UDP to this server")
    demo_hands: bool = Field(False, description="the demo suit has finger nodes too")
    demo_seed: int = 1
    demo_stand_s: float = Field(
        8.0,
        ge=0.0,
        description="the demo actor stands in the N-pose this long after a calibration is accepted "
        "or cancelled and after a reset, s, then walks on (inf: it stands until the next action)",
    )
    demo_yaw_drift_deg_s: float = Field(0.0, description="fault of the demo suit: heading drift, deg/s")
    demo_strap_slip: tuple[str, float, float] | None = Field(
        None,
        description="fault of the demo suit: (segment, deg, at_s), a strap slip about the segment's long axis",
    )
    demo_mag_disturbance: tuple[str, float, float, float] | None = Field(
        None,
        description="fault of the demo suit: (segment, uT, at_s, dur_s), one node near iron for a while",
    )
    method: str = Field("imucap", description="orientation method of the live pipeline")
    height_m: float = Field(1.75, ge=0.5, le=2.5, description="actor height for the skeleton, m")
    cors_origins: list[str] = Field(
        default_factory=list, description="allowed CORS origins (none by default)"
    )
    max_body_bytes: int = Field(1_000_000, gt=0, description="largest accepted request body, bytes")
    ws_max_bytes: int = Field(65_536, gt=0, description="largest accepted WebSocket message, bytes")
    live_pose_rate_hz: float = Field(30.0, gt=0, le=240, description="default pose rate per WebSocket client")
    ws_deflate: bool = Field(
        False,
        description="compress WebSocket messages (per-message deflate) for clients that offer it; off by default: "
        "a pose is ~4 kB of JSON, compressing every client's copy took 8 % of a core in the soak (3 clients, "
        "3 actors), and the 3D view's frames are compressed already; turn it on for clients on a slow link",
    )  # fmt: skip
    recorder_flush_s: float = Field(
        0.5, gt=0, le=1.0, description="recordings reach the OS at least this often, s"
    )
    jitter_buffer_ms: float = Field(
        10.0, ge=0, le=500,
        description="how long ingest waits for a late or re-sent datagram, ms; raise it on WiFi with a "
        "longer round trip so that re-sent (NACKed) datagrams arrive in time (0: no waiting, no NACKs)",
    )  # fmt: skip

    # ---- phantom gateways and connection floods (docs/reliability.md, "Attacks and faults") ----
    gateway_timeout_s: float = Field(
        30.0, gt=0, le=3600,
        description="a gateway or node silent this long is forgotten, s (a node that only said hello "
        "counts as silent); a new gateway is accepted once silent ones are gone",
    )  # fmt: skip
    max_gateways: int = Field(8, ge=1, le=1024, description="gateways (suits) tracked at most")
    max_nodes_per_gateway: int = Field(
        64, ge=1, le=64, description="nodes tracked per gateway at most (64: every node id the protocol has)"
    )
    max_connections: int = Field(
        1000, ge=8, le=100_000,
        description="open HTTP and WebSocket connections at most; a new one beyond it first closes the "
        "connection that has waited longest for its request, else it is refused",
    )  # fmt: skip
    http_header_timeout_s: float = Field(
        10.0, gt=0, le=600,
        description="a connection must send its request (headers and body) within this long of opening or "
        "of its last response, s, else it is closed (slow or half-sent requests)",
    )  # fmt: skip
    http_keep_alive_s: int = Field(
        5, ge=1, le=600, description="idle keep-alive connections are closed after this, s"
    )
    ws_max_clients: int = Field(
        32,
        ge=1,
        le=10_000,
        description="live WebSocket clients at most; more are closed with 1013 (try again later)",
    )
    ws_send_timeout_s: float = Field(
        5.0, gt=0, le=600,
        description="a live WebSocket client that has not taken a message for this long is dropped as slow "
        "(closed with 1008, or cut when its buffer is full)",
    )  # fmt: skip

    @field_validator("method")
    @classmethod
    def _method_known(cls, v: str) -> str:
        from fusion.orientation import METHODS

        if v not in METHODS:
            raise ValueError(f"unknown orientation method {v!r}; choose one of {', '.join(METHODS)}")
        return v

    @property
    def effective_udp_host(self) -> str:
        return self.udp_host if self.udp_host is not None else self.host

    @property
    def token_value(self) -> str | None:
        return None if self.token is None else (self.token.get_secret_value() or None)

    # ---- Host/Origin checks and where the token comes from (docs/api.md, "Auth") ----------------
    allow_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="extra Host names the server answers to besides loopback and the addresses it "
        "listens on (--allow-host, repeatable; IMUCAP_ALLOW_HOSTS: comma-separated or a JSON list)",
    )
    token_file: Path | None = Field(
        None, description="read the access token from this file (its first line), so it is not in `ps`"
    )

    @field_validator("allow_hosts", mode="before")
    @classmethod
    def _hosts_list(cls, v):
        if isinstance(v, str):
            import json

            v = json.loads(v) if v.strip().startswith("[") else [h for h in v.split(",")]
        return [h.strip() for h in v if h and h.strip()]

    @model_validator(mode="after")
    def _read_token_file(self):
        if self.token_file is None:
            return self
        if self.token_value is not None:
            raise ValueError("give the token once: --token (IMUCAP_TOKEN) or --token-file, not both")
        try:
            text = Path(self.token_file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read the token file {self.token_file}: {exc}") from None
        first = text.strip().splitlines()[0].strip() if text.strip() else ""
        if not first:
            raise ValueError(f"the token file {self.token_file} is empty: put the token on its first line")
        self.token = SecretStr(first)
        return self

    # ---- live VMC streams (docs/integrations.md) ------------------------------------------------
    vmc: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="send VMC (OSC) bundles to these HOST:PORT receivers from the start, 60 Hz, the first "
        "actor (--vmc, repeatable; IMUCAP_VMC: comma-separated); more at runtime with POST /api/streams",
    )

    @field_validator("vmc", mode="before")
    @classmethod
    def _vmc_list(cls, v):
        from backend.streams.manager import StreamError, parse_host_port

        out = _items(v)
        for h in out:
            try:
                parse_host_port(h)
            except StreamError as exc:
                raise ValueError(str(exc)) from None
        return out

    # ---- x-io x-IMU3 sensors (docs/hardware.md, "x-IMU3") --------------------------------------
    ximu3: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="read x-IMU3 sensors through x-io's ximu3 package: 'auto' (discover them on the network) "
        "or udp://HOST[:PORT[:SEND_PORT]] / tcp://HOST[:PORT] (--ximu3, repeatable; IMUCAP_XIMU3: "
        "comma-separated); off by default",
    )

    @field_validator("ximu3", mode="before")
    @classmethod
    def _ximu3_list(cls, v):
        from backend.ingest.ximu3_source import parse_ximu3_spec

        return [str(parse_ximu3_spec(h)) for h in _items(v)]  # a ValueError names the bad one
