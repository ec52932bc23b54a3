"""``imucap simulate --session DIR --can [--fd]``: a virtual take stored as the CAN frames
``imucap serve --can`` records, read by the batch reader as by the reference replay."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from backend.cli import build_parser
from backend.commands.errors import CliError
from backend.commands.simulate import check_destination
from backend.ingest.raw_file import read_raw
from backend.ingest.samples import RAW_CAN, RAW_CAN_FD
from backend.protocol.can_codec import Kind
from backend.sessions.processing import read_samples
from backend.sessions.store import SessionStore
from tests.backend.server_harness import ROOT


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_simulate_a_can_session(tmp_path, fd):
    cmd = [sys.executable, "-m", "backend.cli", "simulate", "--session", str(tmp_path), "--can"]
    cmd += ["--fd"] * fd + ["--seconds", "2", "--nodes", "3", "--seed", "1"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    sid = out.stdout.split()[-1]
    store = SessionStore(tmp_path)
    store.open()
    meta = store.get(sid)
    raw = store.folder(sid) / "raw.imucraw"
    store.close()
    assert meta["state"] == "complete" and {n["gateway_id"] for n in meta["nodes"]} == {256}
    pkts = list(read_raw(raw))
    assert {p.channel for p in pkts} == {256}
    samples = {p.kind for p in pkts if p.can_id >> 6 in (Kind.FD_SAMPLE, Kind.ACC, Kind.GYR, Kind.MAG)}
    assert samples == {RAW_CAN_FD if fd else RAW_CAN}  # config, status and sync frames are classic ones
    kinds = {p.can_id >> 6 for p in pkts}
    assert kinds == (
        {Kind.SYNC, Kind.STATUS, Kind.CONFIG} | ({Kind.FD_SAMPLE} if fd else {Kind.ACC, Kind.GYR, Kind.MAG})
    )
    fast, info = read_samples(raw)
    ref, ref_info = read_samples(raw, reference=True)
    assert info == ref_info and len(fast) == len(ref) == 3
    for a, b in zip(fast, ref, strict=True):
        assert (a.gateway_id, a.node, a.segment) == (b.gateway_id, b.node, b.segment)
        assert len(a.t) == 200  # every sample of 2 s at 100 Hz
        for f in ("t", "counter", "gyr", "acc", "mag", "mag_valid", "recv"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        ([], "give one of"),
        (["--udp", "127.0.0.1:9870", "--can", "virtual:x"], "not both"),
        (["--session", "s", "--can", "socketcan:can0"], "without"),
        (["--can"], "needs INTERFACE"),
        (["--session", "s", "--fd"], "add --can"),
    ],
)
def test_the_destination_is_checked(argv, message):
    args = build_parser().parse_args(["simulate", *argv])
    with pytest.raises(CliError, match=message):
        check_destination(args)


def test_a_bare_can_with_a_session_parses():
    args = build_parser().parse_args(["simulate", "--session", "s", "--can", "--fd"])
    check_destination(args)
    assert args.can == "" and args.fd
