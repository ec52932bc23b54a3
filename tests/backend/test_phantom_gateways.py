"""Phantom gateways and nodes: forged hellos expire, are capped and counted,
the live status stays small, and a real suit that starts later is accepted.

In-process tests drive :class:`backend.ingest.Ingest` and the live pipeline with chosen receive
times; the end-to-end test runs a real ``imucap serve`` on loopback with the virtual suit over
real UDP. Settings go through the environment (``IMUCAP_GATEWAY_TIMEOUT_S``...), which a server
without these settings ignores, so the test fails there for the real reason.
"""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from backend.ingest import Ingest, IngestParams
from backend.live.pipeline import LivePipeline
from backend.live.poses import PoseHub
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from backend.protocol.udp_codec import encode_hello, encode_samples
from tests.backend.server_harness import Server, running_server

SEGMENTS = ["pelvis", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r"]


def _hello(gw: int, n_nodes: int = 64, t_us: int = 0) -> bytes:
    return encode_hello(gw, 0, t_us, [NodeConfig(n, None, 100) for n in range(n_nodes)])


def _samples(gw: int, seq: int, nodes, counter: int) -> bytes:
    rec = np.zeros(len(nodes), SAMPLE_DTYPE)
    rec["node"] = nodes
    rec["counter"] = counter
    rec["acc"] = (0, 0, 2048)
    rec["status"] = 1
    return encode_samples(gw, seq, counter * 10_000, rec)


def test_hello_only_gateways_expire_and_make_room_for_a_real_one():
    ing = Ingest(IngestParams(gateway_timeout_s=2.0, max_gateways=8))
    for gw in range(2, 33):  # 31 phantom gateways, 64 nodes each
        ing.feed_datagram(_hello(gw), 100.0)
    assert ing.n_gateways == 8
    assert ing.stats.dropped["over_gateway_cap"] == 23
    ing.feed_datagram(_hello(40, 3), 101.0)  # a real suit, too early: still full
    assert 40 not in {g for g, _ in ing.configs()}
    ing.feed_datagram(_hello(40, 3), 102.5)  # the phantoms said hello only: silent, forgotten
    assert {g for g, _ in ing.configs()} == {40}
    assert ing.stats.dropped["expired_gateways"] == 8
    assert ing.stats.dropped["expired_nodes"] == 8 * 64
    ing.feed_datagram(_samples(40, 1, [0, 1, 2], 1), 102.51)
    assert sorted(n for g, n in ing.stats.nodes) == [0, 1, 2]


def test_a_gateway_whose_nodes_deliver_stays_and_its_silent_nodes_go():
    ing = Ingest(IngestParams(gateway_timeout_s=2.0))
    ing.feed_datagram(_hello(1, 4), 0.0)
    for k in range(1, 400):  # nodes 0..3 for 1 s, then only 0 and 1 for 3 s
        nodes = [0, 1, 2, 3] if k < 100 else [0, 1]
        ing.feed_datagram(_samples(1, k, nodes, k), k * 0.01)
    ing.expire(4.0)
    assert sorted(n for _, n in ing.stats.nodes) == [0, 1]
    assert ing.stats.dropped["expired_nodes"] == 2 and ing.stats.dropped["expired_gateways"] == 0


def test_the_node_cap_refuses_the_excess_with_a_count():
    ing = Ingest(IngestParams(max_nodes_per_gateway=16))
    ing.feed_datagram(_hello(1, 64), 0.0)
    assert len(ing.configs()) == 16 and ing.stats.dropped["over_node_cap"] == 48
    ing.feed_datagram(_hello(1, 64), 1.0)  # the re-sent hello keeps the same 16
    assert sorted(n for _, n in ing.configs()) == list(range(16))


def test_the_pipeline_forgets_expired_nodes_and_keeps_the_other_actors_going():
    ing = Ingest(IngestParams(gateway_timeout_s=2.0))
    hub = PoseHub()
    pipe = LivePipeline(hub, ing.configs, method="cf")
    ing.add_sample_listener(pipe.on_samples)
    ing.add_expiry_listener(lambda e: pipe.forget(e.gateway_id, e.nodes))
    for gw in (1, 2):
        ing.feed_datagram(
            encode_hello(gw, 0, 0, [NodeConfig(n, SEGMENTS[n], 100) for n in range(len(SEGMENTS))]), 0.0
        )
    nodes = list(range(len(SEGMENTS)))
    for k in range(1, 100):
        for gw in (1, 2):
            ing.feed_datagram(_samples(gw, k, nodes, k), k * 0.01)
    assert len(pipe.nodes()) == 14 and set(pipe.actors) == {1, 2}
    seq_before = pipe.actors[1].seq
    for k in range(100, 400):  # gateway 2 falls silent
        ing.feed_datagram(_samples(1, k, nodes, k), k * 0.01)
    ing.expire(4.0)
    assert set(pipe.actors) == {1} and {n["gateway_id"] for n in pipe.nodes()} == {1}
    assert len(pipe._rows) == len(SEGMENTS)  # no growth of per-slot arrays
    ing.feed_datagram(_samples(1, 400, nodes, 400), 4.0)
    assert pipe.actors[1].seq > seq_before
    assert np.isfinite(hub.latest[("live", 1)].p_world_joint).all()


# ---- a real server -------------------------------------------------------------------------------
@pytest.fixture()
def phantom_server(tmp_path, monkeypatch):
    monkeypatch.setenv("IMUCAP_GATEWAY_TIMEOUT_S", "2")
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    with running_server(sessions, demo=True) as srv:
        yield srv


def _status_sizes(base: str, seconds: float) -> list[int]:
    from websockets.sync.client import connect

    sizes = []
    with connect(f"{base.replace('http', 'ws')}/api/live?rate=1", max_size=2**24) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                m = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if '"type": "status"' in m[:40] or json.loads(m)["type"] == "status":
                sizes.append(len(m))
    return sizes


def test_phantom_hellos_expire_and_a_new_suit_is_then_accepted(phantom_server):
    from backend.suit.virtual_suit import SuitParams, VirtualSuit

    srv = phantom_server
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for gw in range(2, 33):  # 31 hellos, 17 KB once
            s.sendto(_hello(gw), ("127.0.0.1", srv.udp_port))
    time.sleep(0.3)
    h = srv.get("/api/health")
    print("after the phantom hellos:", h["ingest"].get("gateways"), h["ingest"].get("dropped"))
    sizes = _status_sizes(srv.base, 2.5)
    print("status message sizes, bytes:", sizes)
    assert sizes and max(sizes) < 64_000, "the live status lists phantom nodes"
    assert len(srv.get("/api/nodes")) <= 8 * 64
    time.sleep(1.0)  # > 2 s since the hellos: the phantoms are silent

    suit = VirtualSuit.from_bvh(params=SuitParams(rate_hz=100, loop=True, seed=3, gateway_id=40))
    runner = suit.start_udp("127.0.0.1", srv.udp_port)
    try:
        t_end = time.monotonic() + 20
        actors = {}
        while time.monotonic() < t_end:
            h = srv.get("/api/health")
            actors = {a["actor"]: a["poses"] for a in h["pipeline"]["actors"]}
            if actors.get(40, 0) > 100:
                break
            time.sleep(0.3)
    finally:
        runner.stop()
    print("actors and their poses:", actors, "dropped:", h["ingest"].get("dropped"))
    assert actors.get(40, 0) > 100, f"the new suit drives no poses: {actors}"
    assert actors.get(1, 0) > 0  # the demo suit kept going
    gateways = {n["gateway_id"] for n in srv.get("/api/nodes")}
    assert gateways <= {1, 40}, f"phantom gateways still listed: {sorted(gateways)}"
    d = h["ingest"]["dropped"]
    assert d["over_gateway_cap"] > 0 and d["expired_gateways"] >= 7 and d["expired_nodes"] >= 7 * 64
    assert h["pipeline"]["nodes"] < 100


def test_the_gateway_cap_refuses_the_excess_with_a_count(tmp_path, monkeypatch):
    monkeypatch.setenv("IMUCAP_MAX_GATEWAYS", "3")
    monkeypatch.setenv("IMUCAP_MAX_NODES_PER_GATEWAY", "10")
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    srv = Server(sessions, demo=False)
    try:
        srv.wait_ready(samples=False)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for gw in range(2, 12):
                s.sendto(_hello(gw), ("127.0.0.1", srv.udp_port))
        time.sleep(0.5)
        h = srv.get("/api/health")
        nodes = srv.get("/api/nodes")
    finally:
        srv.stop()
    print("dropped:", h["ingest"].get("dropped"), "nodes:", len(nodes))
    assert h["ingest"]["dropped"]["over_gateway_cap"] == 7
    assert h["ingest"]["dropped"]["over_node_cap"] == 3 * 54
    assert len({n["gateway_id"] for n in nodes}) <= 3
