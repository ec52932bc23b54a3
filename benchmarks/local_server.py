"""A real ``imucap serve`` in a subprocess on free loopback ports, and a small JSON client.

Shared by the server benchmarks (``server_demo.py``, ``soak.py``).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from backend.testing.viewer_helpers import free_port

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class LocalServer:
    proc: subprocess.Popen
    base: str  # http://127.0.0.1:PORT
    udp_port: int
    tmp: Path  # the sessions live in tmp / "sessions"
    token: str | None = None  # the server's access token, sent as a Bearer header

    def _headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def get(self, path: str):
        req = urllib.request.Request(self.base + path, headers=self._headers())
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def post(self, path: str, body=None):
        req = urllib.request.Request(
            self.base + path,
            data=json.dumps(body or {}).encode(),
            method="POST",
            headers={"Content-Type": "application/json", **self._headers()},
        )
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.loads(r.read())


def start_server(extra_args: list[str], prefix: str, token: str | None = None) -> LocalServer:
    """Start ``imucap serve`` with ``extra_args`` (e.g. ``["--demo", "--no-view"]``) and, if given,
    the access ``token``; not waited for."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    port, udp = free_port(), free_port(socket.SOCK_DGRAM)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "backend.cli",
            "serve",
            "--port",
            str(port),
            "--udp-port",
            str(udp),
            "--sessions",
            str(tmp / "sessions"),
            "--log-level",
            "warning",
            *([f"--token={token}"] if token else []),
            *extra_args,
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
    )
    return LocalServer(proc, f"http://127.0.0.1:{port}", udp, tmp, token)
