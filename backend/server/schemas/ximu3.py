"""The x-IMU3 sensors' status in ``GET /api/health`` (``--ximu3``)."""

from __future__ import annotations

from backend.server.schemas.base import Answer, Real

__all__ = ["Ximu3Device", "Ximu3Status"]


class Ximu3Device(Answer):
    """One x-IMU3: who it is, its node and segment, how it is heard (messages per second, age of
    the last one, s), its battery and temperature, the device's own quaternion (wxyz, not used by
    imucap's fusion), its receive errors and the last problem."""

    key: str
    name: str = ""
    serial: str = ""
    address: str = ""
    node: int
    segment: str | None = None
    rate_hz: int | None = None
    state: str
    messages: int = 0
    messages_per_s: Real = 0.0
    last_message_age_s: Real | None = None
    battery_percent: Real | None = None
    battery_v: Real | None = None
    charging_status: Real | None = None
    temperature_c: Real | None = None
    quaternion_wxyz: list[Real] | None = None
    receive_errors: int = 0
    last_error: str = ""


class Ximu3Status(Answer):
    """The x-IMU3 source: its gateway id, targets, discovery, devices, errors by reason, units."""

    gateway_id: int
    targets: list[str]
    discovery: str
    devices: list[Ximu3Device]
    errors: dict[str, int] = {}
    units: dict[str, str] = {}
