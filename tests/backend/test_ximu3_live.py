"""x-IMU3 sensors live, without a device: configuration, names to segments, messages replayed
into the source's callbacks, and the real ``ximu3`` package talking to a played device over a
real UDP socket (``backend.testing.ximu3_device``), up to a real ``imucap serve``."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from backend.ingest import Ingest
from backend.ingest.ximu3_devices import GATEWAY_ID, RATE_SAMPLES, Ximu3Gateway
from backend.ingest.ximu3_source import Ximu3Source, Ximu3Target, parse_ximu3_spec
from backend.protocol.layout import Status
from backend.server.settings import Settings
from backend.testing.ximu3_device import Ximu3UdpDevice
from fusion.sensor import GRAVITY, MAG_UT_PER_LSB, accel_lsb_m_s2, gyro_lsb_rad_s
from tests.backend.conftest import reconstruct
from tests.backend.server_harness import ROOT, running_server

GYR_LSB, ACC_LSB = gyro_lsb_rad_s(2000), accel_lsb_m_s2(16)
DEG = math.pi / 180.0


# ---- configuration ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "spec, target",
    [
        ("auto", Ximu3Target("auto")),
        (" AUTO ", Ximu3Target("auto")),
        ("udp://192.168.1.10", Ximu3Target("udp", "192.168.1.10", 9000, 0)),
        ("udp://192.168.1.10:9001", Ximu3Target("udp", "192.168.1.10", 9001, 0)),
        ("udp://imu.local:9001:8001", Ximu3Target("udp", "imu.local", 9001, 8001)),
        ("udp://127.0.0.1:9001:0", Ximu3Target("udp", "127.0.0.1", 9001, 0)),
        ("tcp://10.0.0.2", Ximu3Target("tcp", "10.0.0.2", 7000, 0)),
        ("tcp://10.0.0.2:7001", Ximu3Target("tcp", "10.0.0.2", 7001, 0)),
    ],
)
def test_addresses_parse(spec, target):
    assert parse_ximu3_spec(spec) == target
    assert parse_ximu3_spec(str(target)) == target  # what the settings keep reads back the same


@pytest.mark.parametrize(
    "spec",
    [
        "",
        "discover",
        "udp://",
        "http://1.2.3.4:9000",
        "udp:1.2.3.4",
        "udp://h:70000",
        "tcp://h:1:2",
        "udp://h:x",
    ],
)
def test_bad_addresses_say_what_is_expected(spec):
    with pytest.raises(
        ValueError, match=r"expected auto, udp://HOST|tcp:// takes one port|ports are 1\.\.65535|IPv4 only"
    ):
        parse_ximu3_spec(spec)


def test_settings_and_environment_take_targets_and_refuse_bad_ones(monkeypatch):
    assert Settings().ximu3 == []  # off by default
    assert Settings(ximu3=["auto", "tcp://10.0.0.2"]).ximu3 == ["auto", "tcp://10.0.0.2:7000"]
    monkeypatch.setenv("IMUCAP_XIMU3", "udp://10.0.0.3, auto")
    assert Settings().ximu3 == ["udp://10.0.0.3:9000:0", "auto"]
    with pytest.raises(ValidationError, match="bad x-IMU3 address 'udp//oops'"):
        Settings(ximu3=["udp//oops"])


def test_serve_refuses_a_bad_address_with_a_clear_error():
    r = subprocess.run(
        [sys.executable, "-m", "backend.cli", "serve", "--ximu3", "udp://", "--no-view", "--port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "bad x-IMU3 address 'udp://'" in r.stderr and "udp://HOST[:PORT[:SEND_PORT]]" in r.stderr


# ---- names to segments ---------------------------------------------------------------------
def test_device_names_decide_segments_or_leave_nodes_unassigned():
    gw = Ximu3Gateway(Ingest())
    for key, name in enumerate(["Left Upper Leg", "pelvis", "Right Foot", "x-IMU3", "Left Thigh"]):
        gw.add_device(str(key), name)
    assert [d.segment for d in gw.devices.values()] == ["thigh_l", "pelvis", "foot_r", None, None]
    assert gw.errors["duplicate_segment"] == 1  # "Left Thigh" is thigh_l too: left for the user
    assert [d.node for d in gw.devices.values()] == [0, 1, 2, 3, 4]
    gw.rename("3", "Head")  # a ping response names a device later
    assert gw.devices["3"].segment == "head"


# ---- messages replayed into the adapter and the callbacks ------------------------------------
def _hub() -> tuple[Ingest, list]:
    """A hub and the sample batches it delivers."""
    ingest, got = Ingest(), []
    ingest.add_sample_listener(got.append)
    return ingest, got


def _inertial(t_us, gyr_dps, acc_g):
    return SimpleNamespace(
        timestamp=t_us,
        gyroscope_x=gyr_dps[0],
        gyroscope_y=gyr_dps[1],
        gyroscope_z=gyr_dps[2],
        accelerometer_x=acc_g[0],
        accelerometer_y=acc_g[1],
        accelerometer_z=acc_g[2],
    )


GYR_DPS = (10.0, -20.0, 30.0)
ACC_G = (0.02, -0.01, 1.0)
MAG_AU = (0.5, 0.1, -0.8)


def _check_samples(d, n_expected=None):
    """SI values of the samples GYR_DPS / ACC_G / MAG_AU, within a count."""
    np.testing.assert_allclose(d["gyr"], np.tile(np.multiply(GYR_DPS, DEG), (len(d["gyr"]), 1)), atol=GYR_LSB)
    np.testing.assert_allclose(
        d["acc"], np.tile(np.multiply(ACC_G, GRAVITY), (len(d["acc"]), 1)), atol=ACC_LSB
    )
    if n_expected is not None:
        assert len(d["gyr"]) == n_expected


def test_fields_become_si_samples_aligned_to_receive_time():
    """The adapter's input is the messages' fields: a device clock 5 s after power-up, received
    100 s into the gateway's clock with 1..20 ms of delay, comes out on the receive clock at the
    least delay, in SI units, on the device's segment."""
    ingest, got = _hub()
    epoch = 1_000_000.0
    gw = Ximu3Gateway(ingest, epoch=epoch)
    gw.add_device("k", "Left Upper Leg", "0011AABB", "udp://x")
    rng = np.random.default_rng(3)
    n, rate = 200, 400
    delays = 0.001 + rng.uniform(0, 0.019, n)
    delays[50] = 0.001  # the least-delayed message
    items = []
    for k in range(n):
        t_dev = 5_000_000 + k * 2500
        recv = epoch + 100.0 + k / rate + delays[k]
        items.append(("k", "inertial", recv, (t_dev, *GYR_DPS, *ACC_G)))
        if k % 4 == 0:  # magnetometer at 100 Hz
            items.append(("k", "magnetometer", recv, (t_dev, *MAG_AU)))
    items.append(("k", "battery", epoch + 101, (5_500_000, 80.0, 3.9, 0.0)))
    items.append(("k", "temperature", epoch + 101, (5_500_000, 25.5)))
    items.append(("k", "quaternion", epoch + 101, (5_500_000, 1.0, 0.0, 0.0, 0.0)))
    for i in range(0, len(items), 7):  # as the loop drains them, a few at a time
        gw.feed(items[i : i + 7])
    cfg = ingest.configs()[(GATEWAY_ID, 0)]
    assert (cfg.segment, cfg.rate_hz, cfg.gyr_range_dps, cfg.acc_range_g) == ("thigh_l", 400, 2000, 16)
    d = reconstruct(got, 1)[0]
    _check_samples(d, n)
    assert all(b.gateway_id == GATEWAY_ID and b.source == "ximu3" for b in got)
    np.testing.assert_array_equal(d["counter"] - d["counter"][0], np.arange(n))  # every sample, in order
    # after the least-delayed message, times are the device's clock on the receive clock plus 1 ms
    k = np.arange(60, n)
    np.testing.assert_allclose(d["t"][k], 100.0 + k / rate + 0.001, atol=2e-4)
    mag = np.concatenate([b.mag for b in got])
    status = np.concatenate([b.status for b in got])
    np.testing.assert_allclose(mag, np.tile(np.multiply(MAG_AU, 50.0), (n, 1)), atol=MAG_UT_PER_LSB)
    assert ((status & int(Status.MAG_VALID)) != 0).sum() == n // 4  # fresh once per reading
    assert ingest.status[(GATEWAY_ID, 0)] == {"battery_mv": 3900, "temperature_c": 25.5, "flags": 0}
    dev = gw.status()[0]
    assert dev["quaternion_wxyz"] == [1.0, 0.0, 0.0, 0.0] and dev["battery_percent"] == 80.0
    assert ingest.stats.bad_total == 0


def test_devices_on_their_own_clocks_line_up_on_the_receive_clock():
    """Two devices powered up 1229 s apart, sampling at the same instants, their messages
    arriving 1..20 ms late (in order per device) and drained together every 4 ms (sharing
    datagrams): both come out on the receive clock at their least delay, within 0.5 ms, so their
    samples line up."""
    ingest, got = _hub()
    gw = Ximu3Gateway(ingest, epoch=0.0)
    gw.add_device("a", "Left Foot")
    gw.add_device("b", "Right Foot")
    rng = np.random.default_rng(5)
    n, rate = 800, 400
    items, last, least = [], {"a": 0.0, "b": 0.0}, {"a": 1.0, "b": 1.0}
    for k in range(n):
        for key, t0_us in (("a", 5_000_000), ("b", 1_234_000_000)):
            delay = 0.001 + (0.0 if k % 97 == 0 else rng.uniform(0, 0.019))
            last[key] = max(last[key], 100.0 + k / rate + delay)  # one device's messages stay in order
            least[key] = min(least[key], last[key] - 100.0 - k / rate)
            items.append((key, "inertial", last[key], (t0_us + k * 2500, *GYR_DPS, *ACC_G)))
    items.sort(key=lambda i: i[2])
    t = 100.0
    while items:  # a drain every 4 ms takes what has arrived
        t += 0.004
        now = [i for i in items if i[2] <= t]
        items = items[len(now) :]
        gw.feed(now)
    per_node = reconstruct(got, 2)
    k = np.arange(200, n)
    for node, key in ((0, "a"), (1, "b")):
        d = per_node[node]
        np.testing.assert_array_equal(d["counter"] - d["counter"][0], np.arange(n))
        np.testing.assert_allclose(d["t"][k], 100.0 + k / rate + least[key], atol=5e-4)
    assert ingest.stats.packets < n  # both devices' samples share datagrams


def test_bad_values_and_restarts_are_counted_never_fed():
    ingest, got = _hub()
    gw = Ximu3Gateway(ingest)
    gw.add_device("k", "pelvis")
    now = time.time()
    good = [
        ("k", "inertial", now + k / 100, (2_000_000 + k * 10_000, *GYR_DPS, *ACC_G))
        for k in range(RATE_SAMPLES + 4)
    ]
    bad = [
        ("k", "inertial", now + 1, (300_000, math.nan, 0, 0, 0, 0, 1)),
        ("k", "magnetometer", now + 1, (300_000, math.inf, 0, 0)),
        ("k", "quaternion", now + 1, (300_000, 2.0, 0, 0, 0)),  # not a unit quaternion
        ("k", "receive_error", now + 1, ("Invalid escape sequence",)),
        ("nobody", "inertial", now + 1, (300_000, *GYR_DPS, *ACC_G)),
        ("k", "inertial", now + 1, (2_000_000 + (RATE_SAMPLES + 3) * 10_000, *GYR_DPS, *ACC_G)),  # again
    ]
    restart = [
        ("k", "inertial", now + 2 + k / 100, (1000 + k * 10_000, *GYR_DPS, *ACC_G)) for k in range(3)
    ]  # powered up again
    gw.feed(good + bad + restart)
    assert dict(gw.errors) == {
        "not_finite": 2,
        "bad_quaternion": 1,
        "receive_error": 1,
        "unknown_device": 1,
        "not_increasing": 1,
        "device_restart": 1,
    }
    d = reconstruct(got, 1)[0]
    _check_samples(d, RATE_SAMPLES + 4 + 3)
    status = np.concatenate([b.status for b in got])
    assert ((status & int(Status.RESET)) != 0).sum() == 1
    assert gw.devices["k"].receive_errors == 1 and gw.devices["k"].last_error == "Invalid escape sequence"
    assert gw.devices["k"].quaternion is None


async def _wait(cond, timeout=10.0):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise TimeoutError
        await asyncio.sleep(0.02)


def test_messages_replayed_into_the_callbacks_reach_the_hub_from_the_loop():
    """The callbacks run on the package's threads; the hub is fed on the loop."""
    ingest = Ingest()
    got, threads = [], set()
    ingest.add_sample_listener(lambda b: (got.append(b), threads.add(threading.get_ident())))

    async def main():
        src = Ximu3Source(ingest, [])
        await src.start()
        src.gateway.add_device("k", "Right Foot")
        cbs = src.message_callbacks("k")

        def device():  # the package's dispatcher thread
            for k in range(40):
                cbs["inertial"](_inertial(k * 2500, GYR_DPS, ACC_G))
                if k % 4 == 0:
                    cbs["magnetometer"](
                        SimpleNamespace(timestamp=k * 2500, x=MAG_AU[0], y=MAG_AU[1], z=MAG_AU[2])
                    )
            cbs["battery"](SimpleNamespace(timestamp=0, percentage=55.0, voltage=3.7, charging_status=1.0))
            cbs["temperature"](SimpleNamespace(timestamp=0, temperature=31.0))

        th = threading.Thread(target=device)
        th.start()
        th.join()
        await _wait(lambda: sum(len(b) for b in got) == 40)
        status = src.status()
        await src.stop()
        return status

    status = asyncio.run(main())
    assert threads == {threading.main_thread().ident}
    d = reconstruct(got, 1)[0]
    _check_samples(d, 40)
    dev = status["devices"][0]
    assert (dev["segment"], dev["rate_hz"], dev["messages"], dev["temperature_c"]) == (
        "foot_r",
        400,
        52,
        31.0,
    )
    assert ingest.status[(GATEWAY_ID, 0)]["battery_mv"] == 3700


# ---- the real ximu3 package and a played device on a real UDP socket ---------------------------
def _quick_source(ingest: Ingest, spec: str) -> Ximu3Source:
    """A source that calls a device silent after 0.5 s and connects again every 0.5 s."""
    return Ximu3Source(ingest, [parse_ximu3_spec(spec)], silent_s=0.5, reconnect_s=0.5)


def _stream(dev: Ximu3UdpDevice, t0_us: int, n: int) -> None:
    for k in range(n):
        t = t0_us + k * 2500
        msgs = [dev.inertial(t, GYR_DPS, ACC_G)]
        if k % 4 == 0:
            msgs.append(dev.magnetometer(t, MAG_AU))
        dev.send(*msgs)
        time.sleep(0.0005)


def test_a_device_over_udp_through_the_ximu3_package_then_silent_then_back():
    ingest, got = _hub()
    with Ximu3UdpDevice("Left Upper Leg", "64F61C2E") as dev:

        async def main():
            src = _quick_source(ingest, f"udp://127.0.0.1:{dev.port}:0")
            await src.start()
            await _wait(lambda: src.status()["devices"][0]["name"] == "Left Upper Leg")  # pinged, answered
            await asyncio.get_running_loop().run_in_executor(None, _stream, dev, 1_000_000, 100)
            await _wait(lambda: sum(len(b) for b in got) == 100)
            first = src.status()["devices"][0]
            n_commands = len(dev.commands)
            await _wait(lambda: src.gateway.errors["reconnects"] >= 1)  # silent: connected again
            silent = src.status()["devices"][0]["state"]
            await _wait(lambda: len(dev.commands) > n_commands)  # the new connection pings
            await asyncio.get_running_loop().run_in_executor(None, _stream, dev, 2_000_000, 40)
            await _wait(lambda: sum(len(b) for b in got) == 140)
            last = src.status()
            await src.stop()
            return first, silent, last

        first, silent, last = asyncio.run(main())
    assert (first["segment"], first["serial"], first["rate_hz"], first["state"]) == (
        "thigh_l",
        "64F61C2E",
        400,
        "connected",
    )
    assert silent == "silent" and last["devices"][0]["state"] == "connected"
    assert last["errors"].get("silent", 0) >= 1
    d = reconstruct(got, 1)[0]
    _check_samples(d, 140)
    assert (np.diff(d["counter"]) > 0).all()
    assert ingest.stats.bad_total == 0


def test_an_announced_device_is_connected_over_udp():
    """Discovery: the announcement's fields (as ``ximu3.NetworkAnnouncement`` hands them over;
    listening on its fixed port 10000 is left out here) lead to a UDP connection."""
    ingest, got = _hub()
    with Ximu3UdpDevice("Pelvis", "ABCD0123") as dev:

        async def main():
            src = Ximu3Source(ingest, [])
            await src.start()
            announce = SimpleNamespace(
                device_name="Pelvis",
                serial_number="ABCD0123",
                ip_address="127.0.0.1",
                tcp_port=7000,
                udp_send=0,
                udp_receive=dev.port,
                battery=80,
            )
            for _ in range(3):  # once a second; the same device is connected once
                src.announcement_callback(announce)
            await _wait(lambda: dev.commanded.is_set() and src.status()["devices"][0]["serial"] == "ABCD0123")
            await asyncio.get_running_loop().run_in_executor(None, _stream, dev, 0, 30)
            await _wait(lambda: sum(len(b) for b in got) == 30)
            status = src.status()
            await src.stop()
            return status

        status = asyncio.run(main())
    assert len(status["devices"]) == 1
    dev_status = status["devices"][0]
    assert (dev_status["segment"], dev_status["address"], dev_status["battery_percent"]) == (
        "pelvis",
        f"udp://127.0.0.1:{dev.port}:0",
        80.0,
    )
    _check_samples(reconstruct(got, 1)[0], 30)


def test_a_device_that_cannot_be_reached_is_reported():
    async def main():
        src = Ximu3Source(Ingest(), [parse_ximu3_spec("tcp://127.0.0.1:1")])  # nothing listens on port 1
        await src.start()
        await _wait(lambda: src.gateway.errors["connect_failed"] >= 1)
        status = src.status()
        await src.stop()
        return status

    status = asyncio.run(main())
    dev = status["devices"][0]
    assert dev["state"] == "failed" and "cannot connect to tcp://127.0.0.1:1:" in dev["last_error"]


def test_serve_with_an_ximu3_device_shows_it_in_health_and_nodes_and_records_it(tmp_path: Path):
    with Ximu3UdpDevice("Right Foot", "0011AABB") as dev:
        extra = ["--ximu3", f"udp://127.0.0.1:{dev.port}:0"]
        with running_server(tmp_path / "sessions", demo=False, samples=False, extra=extra) as srv:
            assert dev.commanded.wait(20), srv.output()
            t_end = time.monotonic() + 20
            health = srv.get("/api/health")
            while not health["ximu3"]["devices"] or health["ximu3"]["devices"][0]["name"] != "Right Foot":
                assert time.monotonic() < t_end, health
                time.sleep(0.1)
                health = srv.get("/api/health")
            _stream(dev, 0, 200)
            while srv.get("/api/health")["ingest"]["samples"] < 200:
                assert time.monotonic() < t_end, srv.get("/api/health")
                time.sleep(0.1)
            health = srv.get("/api/health")
            nodes = srv.get("/api/nodes")
            # a take of it: recorded, then downloaded as its samples
            status, meta = srv.post("/api/sessions", {"kind": "recording", "name": "x-IMU3 take"})
            assert status == 201
            _stream(dev, 1_000_000, 400)
            time.sleep(0.5)
            status, _ = srv.post(f"/api/sessions/{meta['id']}/stop")
            assert status == 200
            samples_csv = srv.get(f"/api/sessions/{meta['id']}/download/csv?table=samples", raw=True)[0]
            raw_path = Path(srv.sessions) / meta["id"] / "raw.imucraw"
    from backend.sessions.processing import read_samples

    (recorded,) = read_samples(raw_path)[0]
    assert recorded.segment == "foot_r" and len(recorded.gyr) == 400  # the take holds what was sent
    np.testing.assert_allclose(recorded.gyr, np.tile(np.multiply(GYR_DPS, DEG), (400, 1)), atol=GYR_LSB)
    lines = samples_csv.decode().splitlines()
    assert len(lines) == 401 and "foot_r" in samples_csv.decode()
    x = health["ximu3"]
    assert x["targets"] == [f"udp://127.0.0.1:{dev.port}:0"] and x["gateway_id"] == GATEWAY_ID
    assert (x["devices"][0]["segment"], x["devices"][0]["rate_hz"]) == ("foot_r", 400)
    assert x["units"]["gyr"] == "deg/s -> rad/s"
    node = next(n for n in nodes if n["gateway_id"] == GATEWAY_ID)
    assert node["segment"] == "foot_r"
    np.testing.assert_allclose(node["last_gyr"], np.multiply(GYR_DPS, DEG), atol=GYR_LSB)


# ---- one conversion: the shipped x-IMU3 log, live and imported ---------------------------------
def test_a_logged_device_streamed_live_gives_the_samples_its_import_gives_and_records(tmp_path: Path):
    """The shipped Data Logger folder (tests/data/ximu3_sample) fed message by message through the
    live gateway, and imported with ``imucap import``: the same SI samples (within the live full
    scale's count), the same segment; the raw file of the live feed replays to what the hub gave."""
    from backend.ingest import RawWriter
    from backend.sessions.importers import import_recording
    from backend.sessions.processing import read_samples
    from backend.sessions.store import SessionStore

    folder = Path(__file__).resolve().parents[1] / "data" / "ximu3_sample" / "Right Upper Leg 64F61C2E (UDP)"
    inertial = np.loadtxt(folder / "Inertial.csv", delimiter=",", skiprows=1)
    magnetometer = np.loadtxt(folder / "Magnetometer.csv", delimiter=",", skiprows=1)
    store = SessionStore(tmp_path / "sessions")
    store.open()
    (imported,) = read_samples(store.raw_path(import_recording(store, folder)["id"]))[0]
    store.close()

    ingest, live = _hub()
    raw = tmp_path / "live.imucraw"
    with RawWriter(raw) as w:
        ingest.add_raw_listener(w.write)
        gw = Ximu3Gateway(ingest, epoch=0.0)
        gw.add_device("k", "Right Upper Leg")
        items = [("k", "inertial", 10.0 + (r[0] - inertial[0, 0]) * 1e-6 + 0.002, tuple(r)) for r in inertial]
        items += [
            ("k", "magnetometer", 10.0 + (r[0] - inertial[0, 0]) * 1e-6 + 0.002, tuple(r))
            for r in magnetometer
        ]
        items.sort(key=lambda i: i[2])
        for i in range(0, len(items), 5):
            gw.feed(items[i : i + 5])
    d = reconstruct(live, 1)[0]
    assert ingest.configs()[(GATEWAY_ID, 0)].segment == imported.segment == "thigh_r"
    assert len(d["gyr"]) == len(imported.gyr) == len(inertial)
    np.testing.assert_allclose(d["gyr"], imported.gyr, atol=GYR_LSB)
    np.testing.assert_allclose(d["acc"], imported.acc, atol=ACC_LSB)
    valid = imported.mag_valid
    np.testing.assert_allclose(d["mag"][valid], imported.mag[valid], atol=MAG_UT_PER_LSB)
    np.testing.assert_array_equal(np.diff(d["counter"]), np.diff(imported.counter))  # one 50 Hz grid
    np.testing.assert_allclose(np.diff(d["t"]), np.diff(imported.t), atol=1e-4)
    (replayed,) = read_samples(raw)[0]
    np.testing.assert_array_equal(replayed.gyr, d["gyr"])
    np.testing.assert_array_equal(replayed.t, d["t"])


def test_a_device_over_tcp_reconnected_after_it_drops_the_connection():
    from backend.testing.ximu3_device import Ximu3TcpDevice

    ingest, got = _hub()
    with Ximu3TcpDevice("Left Hand", "00C0FFEE") as dev:

        async def main():
            src = _quick_source(ingest, f"tcp://127.0.0.1:{dev.port}")
            await src.start()
            await _wait(lambda: src.status()["devices"][0]["segment"] == "hand_l")
            run = asyncio.get_running_loop().run_in_executor
            await run(None, _stream, dev, 0, 50)
            await _wait(lambda: sum(len(b) for b in got) == 50)
            dev.drop()  # switched off: the connection is gone, nothing more arrives
            await _wait(lambda: dev.commanded.is_set())  # silent, so connected and pinged again
            await run(None, _stream, dev, 10_000_000, 50)
            await _wait(lambda: sum(len(b) for b in got) == 100)
            status = src.status()
            await src.stop()
            return status

        status = asyncio.run(main())
    assert status["errors"]["reconnects"] >= 1 and status["devices"][0]["state"] == "connected"
    d = reconstruct(got, 1)[0]
    _check_samples(d, 100)
