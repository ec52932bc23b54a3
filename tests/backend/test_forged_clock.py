"""Untrusted gateway clocks: the clock rule (unit tests of :mod:`backend.ingest.clock_guard`), and
forged datagrams (the suit's gateway id, a valid CRC, a far-future or zero clock) sent to a real
``imucap serve`` on 127.0.0.1 during a take: exports keep the take's length, nothing answers 500,
and the quarantine shows in ``/api/health``."""

from __future__ import annotations

import io
import json
import socket
import time
import urllib.error
import zipfile

import numpy as np
import pytest

from backend.ingest.clock_guard import QUARANTINE_REASON, ClockGuard, ClockGuardParams
from backend.protocol.layout import SAMPLE_DTYPE
from backend.protocol.udp_codec import encode_samples
from tests.backend.export_helpers import numeric_frames
from tests.backend.server_harness import parse_bvh, running_server
from tests.backend.test_epochs import record, suit, wait_for_samples


def feed(guard, clocks_us, recv_s, seqs=None):
    out = []
    for i, (c, r) in enumerate(zip(clocks_us, recv_s)):
        out += guard.admit(i, c, r, None if seqs is None else seqs[i])
    return out


def test_plausible_clocks_pass_unchanged():
    g = ClockGuard()
    t = np.arange(100) * 0.01
    out = feed(g, 7_000_000 + t * 1e6, t + 0.003)
    assert [o[0] for o in out] == list(range(100)) and g.quarantined == 0 and g.epochs == 1
    np.testing.assert_allclose([o[1] for o in out], 7_000_000 + t * 1e6, atol=1)


@pytest.mark.parametrize("forged_us", [300e6, 1e9 * 1e6, -7_000_000, 2**64 - 1])
def test_one_forged_clock_is_quarantined(forged_us):
    g = ClockGuard()
    t = np.arange(20) * 0.01
    clocks = 7_000_000 + t * 1e6
    clocks[10] = 7_000_000 + forged_us
    out = feed(g, clocks, t)
    assert 10 not in [o[0] for o in out] and len(out) == 19 and g.quarantined == 1 and g.epochs == 1
    assert max(o[1] for o in out) < 7_000_000 + 0.2e6


def test_two_forged_clocks_never_start_an_epoch():
    g = ClockGuard(ClockGuardParams(confirm=3))
    clocks = [0, 10_000, 300e6, 300.01e6, 20_000, 30_000, 40_000]
    out = feed(g, clocks, [0, 0.01, 0.015, 0.016, 0.02, 0.03, 0.04])
    # held until three plausible datagrams show the current epoch goes on, then quarantined
    assert [o[0] for o in out] == [0, 1, 4, 5, 6] and g.quarantined == 2 and g.epochs == 1
    assert not g.holding


def test_a_datagram_held_back_across_a_reboot_leaves_the_new_epoch_whole():
    # seq 129 (sent just before the reboot) is held back on the way and arrives after the new
    # epoch's first datagram: it fits the old epoch, and the new epoch still starts with nothing
    # quarantined
    g = ClockGuard()
    t = list(np.arange(50) * 0.01)
    clocks = [9e6 + x * 1e6 for x in t[:30]] + [(x - t[30]) * 1e6 for x in t[30:]]  # reboot at 30
    seqs = [*range(100, 130), *range(20)]
    recv = [x + 0.003 for x in t]
    order = [*range(29), 30, 29, *range(31, 50)]  # 29 arrives after 30
    out = []
    for i in order:
        recv_i = recv[i] + (0.006 if i == 29 else 0.0)
        out += g.admit(i, clocks[i], recv_i, seqs[i])
    assert sorted(o[0] for o in out) == list(range(50)) and g.quarantined == 0 and g.epochs == 2
    times = dict((o[0], o[1]) for o in out)
    assert times[29] == int(9e6 + t[29] * 1e6)  # the old time base


@pytest.mark.parametrize("new_clock_us", [0, 300e6])
def test_a_reboot_or_jump_starts_an_epoch_aligned_on_receive_time(new_clock_us):
    g = ClockGuard()
    t = np.arange(200) * 0.01
    clocks = 5e6 + t * 1e6
    clocks[100:] = new_clock_us + (t[100:] - t[100]) * 1e6  # from tick 100: another clock
    out = feed(g, clocks, t + 100.0)
    assert len(out) == 200 and g.quarantined == 0 and g.epochs == 2
    assert [o[2] for o in out].count(True) == 1 and out[100][2]
    times = np.array([o[1] for o in sorted(out)])
    np.testing.assert_allclose(np.diff(times), 10_000, atol=2)  # one time base, 10 ms steps


def test_a_late_copy_passes_and_moves_nothing():
    # a suit paced 5x faster than real time (the fault relay's tests); seq 1 sent again, 0.9 s of
    # its clock late: passed on as it is (the jitter buffer finds it too late), no epoch
    g = ClockGuard()
    clocks = [k * 50_000 for k in range(20)] + [50_000, 20 * 50_000]
    recv = [k * 0.01 for k in range(20)] + [0.195, 0.2]
    out = feed(g, clocks, recv, seqs=[*range(20), 1, 20])
    assert len(out) == 22 and g.quarantined == 0 and g.epochs == 1
    assert out[20][1] == 50_000 and not any(o[2] for o in out)


# ---- a real server ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("forged") / "sessions", demo=False, samples=False) as srv:
        yield srv


def forged(gateway_id: int, clock_us: int, seq: int) -> bytes:
    s = np.zeros(15, SAMPLE_DTYPE)
    s["node"] = np.arange(15)
    s["counter"] = 1234
    s["acc"][:, 2] = 2048
    return encode_samples(gateway_id, seq, clock_us, s)


@pytest.mark.parametrize("ahead_s", [300.0, 1e9])
def test_a_forged_far_future_datagram_leaves_exports_the_take_length(server, ahead_s):
    runner = suit(seed=21).start_udp("127.0.0.1", server.udp_port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = []

    def attack(t):
        if t > 1.5 and not sent:  # the suit's own clock is at most 1000 s; this is far ahead of it
            clock = int(runner.suit.gateway_us(time.monotonic() - t0) + ahead_s * 1e6)
            sock.sendto(forged(1, clock, 123_456), ("127.0.0.1", server.udp_port))
            sent.append(clock)

    try:
        t0 = time.monotonic()
        wait_for_samples(server)
        before = server.get("/api/health")["ingest"]["bad_by_reason"].get(QUARANTINE_REASON, 0)
        meta = record(server, 4.0, attack)
    finally:
        runner.stop()
        sock.close()
    assert sent
    rec = float(server.get(f"/api/sessions/{meta['id']}")["duration_s"])
    sid = meta["id"]
    for path in (
        f"/api/sessions/{sid}/download/csv",
        f"/api/sessions/{sid}/download/bvh",
        f"/api/sessions/{sid}/download/zip",
        f"/api/sessions/{sid}/download/json",
        f"/api/sessions/{sid}/joint_angles",
    ):
        try:
            body, _ = server.get(path, raw=True)
        except urllib.error.HTTPError as exc:
            pytest.fail(f"{path} answered {exc.code}")
        if path.endswith("/csv"):
            frames = numeric_frames(body.decode())
            assert abs(frames[-1, 0] - rec) <= 0.02 * rec, f"{frames[-1, 0]:.2f} s of a {rec:.2f}-s take"
        if path.endswith("/zip"):
            with zipfile.ZipFile(io.BytesIO(body)) as z:
                readme = next(z.read(n).decode() for n in z.namelist() if n.endswith("README.txt"))
            assert f"packets_{QUARANTINE_REASON}: 1" in readme, readme
        if path.endswith("/json"):
            assert json.loads(body)["skipped"] == {f"packets_{QUARANTINE_REASON}": 1}
        if path.endswith("/bvh"):
            b = parse_bvh(body.decode())
            assert abs((b["frames"] - 1) * b["frame_time"] - rec) <= 0.02 * rec
    after = server.get("/api/health")["ingest"]["bad_by_reason"].get(QUARANTINE_REASON, 0)
    assert after == before + 1


def test_a_late_copy_from_before_a_reboot_stays_on_the_old_time_base():
    g = ClockGuard()
    t = list(np.arange(50) * 0.01)
    clocks = [9e6 + x * 1e6 for x in t[:30]] + [(x - t[30]) * 1e6 for x in t[30:]]  # reboot at 30
    seqs = [*range(100, 130), *range(20)]
    out = feed(g, clocks + [9e6 + 0.25e6], t + [0.5], seqs=seqs + [125])  # seq 125 sent again, late
    assert len(out) == 51 and g.epochs == 2 and g.quarantined == 0
    assert out[-1][1] == int(9e6 + 0.25e6) and not out[-1][2]
