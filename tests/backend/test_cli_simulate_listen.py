import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main
from tests.backend.cli_helpers import free_udp_port

ROOT = Path(__file__).resolve().parents[2]


def test_simulate_into_listen_json(tmp_path):
    port = free_udp_port()
    listen = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "backend.cli",
            "listen",
            "--udp",
            str(port),
            "--host",
            "127.0.0.1",
            "--seconds",
            "8",
            "--json",
            "--record",
            str(tmp_path / "take.imuraw"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        import time

        for _ in range(400):  # until the listener has bound its port (start-up imports take a moment)
            probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                break
            finally:
                probe.close()
            time.sleep(0.05)
        truth = tmp_path / "truth.npz"
        rc = main(
            ["simulate", "--udp", f"127.0.0.1:{port}", "--seconds", "2", "--seed", "1", "--truth", str(truth)]
        )
        assert rc == 0
        out, _ = listen.communicate(timeout=30)
    finally:
        listen.kill()
    summary = json.loads(out)
    assert len(summary["nodes"]) == 15 and summary["bad_packets"] == 0
    assert {n["segment"] for n in summary["nodes"]} >= {"pelvis", "head", "foot_r"}
    t = np.load(truth)
    assert t["q_world_sensor"].shape == (200, 15, 4) and t["q_segment_sensor"].shape == (15, 4)
    assert summary["samples"] >= 0.9 * 200 * 15
    # the recording replays to the same samples
    from backend.ingest import Ingest, replay_into

    rep = Ingest()
    info = replay_into(rep, tmp_path / "take.imuraw")
    assert info["records"] == summary["packets"] and not info["truncated"]
    assert rep.stats.snapshot()["samples"] == summary["samples"]


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["simulate", "--udp", "nohost"], "HOST:PORT"),
        (["simulate", "--udp", "127.0.0.1:1", "--motion", "/nonexistent.bvh"], "not found"),
        (["simulate", "--udp", "127.0.0.1:1", "--loss", "1.5"], "loss"),
        (["listen", "--can", ":x"], "INTERFACE"),
    ],
)
def test_bad_input_is_exit_2(argv, msg, capsys):
    assert main(argv) == 2
    assert msg in capsys.readouterr().err
