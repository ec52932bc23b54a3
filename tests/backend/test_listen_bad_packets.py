"""``imucap listen --json`` reports bad packets by reason (UDP on 127.0.0.1, CAN on python-can's
virtual bus), next to the valid traffic it received."""

import json
import socket
import threading
import uuid
import zlib

import can
import numpy as np

from backend.cli import main
from backend.ingest import CanSource, UdpSource
from backend.protocol import can_codec, udp_codec
from backend.protocol.layout import SAMPLE_DTYPE, NodeConfig
from tests.backend.cli_helpers import free_udp_port


def _started(monkeypatch, cls):
    """An event set once ``cls.start`` (the listener's source) has bound its socket or bus."""
    ready = threading.Event()
    original = cls.start

    async def start(self):
        await original(self)
        ready.set()

    monkeypatch.setattr(cls, "start", start)
    return ready


def _run_listen(argv):
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("rc", main(argv)))
    th.start()
    return th, box


def _recrc(b: bytes) -> bytes:
    return b[:-4] + zlib.crc32(b[:-4]).to_bytes(4, "little")


def test_listen_json_counts_bad_datagrams_by_reason(monkeypatch, capsys):
    ready = _started(monkeypatch, UdpSource)
    port = free_udp_port()
    th, box = _run_listen(["listen", "--udp", str(port), "--host", "127.0.0.1", "--seconds", "1.5", "--json"])
    assert ready.wait(10), "listen did not start"
    hello = udp_codec.encode_hello(4, 0, 10_000, [NodeConfig(0, "pelvis"), NodeConfig(1, "head")])
    rec = np.zeros(2, SAMPLE_DTYPE)
    rec["node"] = [0, 1]
    good = udp_codec.encode_samples(4, 1, 20_000, rec)
    flipped = bytearray(good)
    flipped[30] ^= 0x01
    version = bytearray(good)
    version[4] = 9
    bad = {
        "too_short": [b"IMUC"],
        "too_long": [bytes(1500)],
        "bad_magic": [b"XXXX" + good[4:], bytes(40)],
        "bad_checksum": [bytes(flipped)],
        "bad_version": [_recrc(bytes(version))],
    }
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(hello, ("127.0.0.1", port))
        for datagrams in bad.values():
            for d in datagrams:
                tx.sendto(d, ("127.0.0.1", port))
        tx.sendto(good, ("127.0.0.1", port))
    finally:
        tx.close()
    th.join(30)
    assert box.get("rc") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["bad_by_reason"] == {k: len(v) for k, v in sorted(bad.items())}
    assert summary["bad_packets"] == 6
    assert summary["samples"] == 2 and summary["packets"] == 8


def test_listen_json_counts_bad_can_frames_by_reason(monkeypatch, capsys):
    ready = _started(monkeypatch, CanSource)
    channel = f"imucap-{uuid.uuid4().hex}"
    th, box = _run_listen(["listen", "--can", f"virtual:{channel}", "--seconds", "1.5", "--json"])
    assert ready.wait(10), "listen did not start"
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        cfg = can_codec.encode_config(NodeConfig(3, "pelvis"))
        tx.send(can.Message(arbitration_id=cfg.arbitration_id, data=cfg.data, is_extended_id=False))
        tx.send(can.Message(arbitration_id=7 << 6 | 3, data=bytes(8), is_extended_id=False))  # bad_type
        tx.send(can.Message(arbitration_id=1 << 6 | 3, data=bytes(5), is_extended_id=False))  # bad_length
        tx.send(can.Message(arbitration_id=0x123456, data=bytes(8), is_extended_id=True))  # bad_frame
        tx.send(
            can.Message(arbitration_id=1 << 6 | 3, is_remote_frame=True, is_extended_id=False)
        )  # bad_frame
        rec = np.zeros(1, SAMPLE_DTYPE)
        rec["node"] = 3
        for f in can_codec.encode_classic_samples(rec):
            tx.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
    finally:
        tx.shutdown()
    th.join(30)
    assert box.get("rc") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["bad_by_reason"] == {"bad_frame": 2, "bad_length": 1, "bad_type": 1}
    assert summary["samples"] == 1
    node = [n for n in summary["nodes"] if n["node"] == 3][0]
    assert node["bad"] == 2  # the bad frames that name node 3 (not the 29-bit and remote ones)
