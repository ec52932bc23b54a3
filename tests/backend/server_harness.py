"""Run a real ``imucap serve`` in a subprocess on free ports (127.0.0.1 only), and a minimal
independent BVH reader for the export tests."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(
        self, sessions: Path, *, demo: bool = True, token: str | None = None, view: bool = False, extra=()
    ):
        self.sessions = sessions
        self.token = token
        self._options = (demo, token, view, tuple(extra))
        self.log = None
        self._spawn()

    def _spawn(self) -> None:
        """Start ``imucap serve`` on new free ports (again after another process took one)."""
        demo, token, view, extra = self._options
        self.port = free_port()
        self.udp_port = free_port(socket.SOCK_DGRAM)
        self.slimevr_port = free_port(socket.SOCK_DGRAM)  # never the default 6969: tests run side by side
        args = [
            sys.executable,
            "-m",
            "backend.cli",
            "serve",
            "--port",
            str(self.port),
            "--udp-port",
            str(self.udp_port),
            "--slimevr-port",
            str(self.slimevr_port),
            "--sessions",
            str(self.sessions),
            *extra,
        ]
        if demo:
            args.append("--demo")
        if not view:
            args.append("--no-view")
        if token:
            args += ["--token", token]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        if self.log is not None:
            self.log.close()
        self.log = open(self.sessions.parent / f"server_{self.port}.log", "w+")
        self.proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        self.base = f"http://127.0.0.1:{self.port}"

    def headers(self) -> dict:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def get(self, path: str, *, raw: bool = False, headers=None, timeout=60):
        req = urllib.request.Request(self.base + path, headers={**self.headers(), **(headers or {})})
        with urllib.request.urlopen(req, timeout=timeout) as r:
            body = r.read()
            return (body, dict(r.headers)) if raw else json.loads(body)

    def post(self, path: str, body: dict | None = None, timeout=60, method: str = "POST"):
        """``(status, JSON answer)`` of a request with a JSON body (``method``: POST, PUT, ...)."""
        req = urllib.request.Request(
            self.base + path,
            data=json.dumps(body or {}).encode(),
            method=method,
            headers={"Content-Type": "application/json", **self.headers()},
        )
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read() or b"null")

    def post_any(self, path: str, body: dict | None = None, timeout=60, method: str = "POST"):
        """:meth:`post`, with a refusal's ``(status, JSON answer)`` returned instead of raised."""
        try:
            return self.post(path, body, timeout=timeout, method=method)
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def wait_ready(self, samples: bool = True, timeout: float = 90.0) -> dict:
        t_end = time.monotonic() + timeout
        last = None
        respawns = 3  # a port another process (a test beside this one) took between pick and bind
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                out = self.output()
                if "address already in use" in out.lower() and respawns:
                    respawns -= 1
                    self._spawn()
                    continue
                raise RuntimeError(f"server exited: {out}")
            try:
                h = self.get("/api/health", timeout=2)
                folder = Path(h["storage"]["folder"]).resolve()
                if folder != Path(self.sessions).resolve():  # not ours: ours cannot bind that port
                    if not respawns:
                        raise RuntimeError(f"another server answers on port {self.port} (sessions {folder})")
                    respawns -= 1
                    self.stop()
                    self._spawn()
                    continue
                if not samples or (h["pipeline"]["poses"] > 50):
                    return h
                last = h
            except OSError:
                pass
            time.sleep(0.3)
        raise TimeoutError(f"server not ready: {last} {self.output()[-2000:]}")

    def output(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return self.log.read()

    def stop(self, kill: bool = False) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL if kill else signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


# ---- a minimal BVH reader, independent of imucap's code -------------------------------------------
@contextlib.contextmanager
def running_server(sessions, ready_timeout: float = 90.0, samples: bool = True, **kwargs):
    """A started :class:`Server` (ready within ``ready_timeout`` s; with samples arriving unless
    ``samples`` is False) for a ``with`` block or a fixture's ``yield``; stopped at the end, also
    on failure."""
    srv = Server(sessions, **kwargs)
    try:
        srv.wait_ready(samples=samples, timeout=ready_timeout)
        yield srv
    finally:
        srv.stop()


def wait_until(predicate, what: str, timeout: float = 30.0):
    """``predicate()``'s first truthy value, polled every 0.2 s; TimeoutError naming ``what``."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise TimeoutError(f"waited {timeout} s for {what}")


def run_wizard_steps(
    srv: Server, steps=("still", "npose"), duration_s: float | dict = 3, facing_deg=0
) -> dict:
    """Start the calibration wizard (facing given) and run ``steps`` through the API, each to
    ``done`` (asserted; ``duration_s`` long, or ``duration_s[step]`` for a dict); returns the computed result (``POST /api/calibration/result``). A result
    refused with 409 (what to repeat, as the wizard tells a person; seen now and then on a host
    that a test beside this one keeps busy) is printed, and the wizard is run once more from the
    start, as a person would; a second refusal fails."""
    try:
        return _wizard_once(srv, steps, duration_s, facing_deg)
    except urllib.error.HTTPError as exc:
        if exc.code != 409:
            raise
        print(f"wizard result refused, run again from the start: {exc.read().decode()[:300]}")
        srv.post("/api/calibration/cancel")
        return _wizard_once(srv, steps, duration_s, facing_deg)


def _wizard_once(srv: Server, steps, duration_s: float | dict, facing_deg) -> dict:
    status, _ = srv.post("/api/calibration/start", {"name": "demo calibration", "facing_deg": facing_deg})
    assert status == 201
    for step in steps:
        d = duration_s[step] if isinstance(duration_s, dict) else duration_s
        status, _ = srv.post(f"/api/calibration/step/{step}", {"duration_s": d})
        assert status == 202
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:
            s = srv.get(f"/api/calibration/step/{step}")
            if s["state"] != "capturing":
                break
            time.sleep(0.3)
        assert s["state"] == "done", s
    status, res = srv.post("/api/calibration/result")
    assert status == 200
    return res


def live_messages(base: str, query: str, seconds: float) -> list[dict]:
    """Every message of ``/api/live?{query}`` (a real WebSocket) received within ``seconds``."""
    from websockets.sync.client import connect

    out = []
    with connect(f"{base.replace('http', 'ws')}/api/live?{query}", max_size=2**22) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                out.append(json.loads(ws.recv(timeout=0.5)))
            except TimeoutError:
                continue
    return out


def parse_bvh(text: str) -> dict:
    tok = text.split()
    i = 0
    joints = []  # dicts: name, parent, offset, channels, end

    def expect(s):
        nonlocal i
        assert tok[i] == s, f"expected {s!r} at token {i}, got {tok[i]!r}"
        i += 1

    expect("HIERARCHY")
    stack = []
    while tok[i] != "MOTION":
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            joints.append(
                {"name": tok[i + 1], "parent": stack[-1] if stack else -1, "channels": [], "end": None}
            )
            i += 2
            expect("{")
            stack.append(len(joints) - 1)
        elif t == "OFFSET":
            joints[stack[-1]]["offset"] = np.array([float(x) for x in tok[i + 1 : i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            joints[stack[-1]]["channels"] = tok[i + 2 : i + 2 + n]
            i += 2 + n
        elif t == "End":
            expect("End")
            expect("Site")
            expect("{")
            expect("OFFSET")
            joints[stack[-1]]["end"] = np.array([float(x) for x in tok[i : i + 3]])
            i += 3
            expect("}")
        elif t == "}":
            stack.pop()
            i += 1
        else:
            raise ValueError(f"unexpected token {t!r}")
    expect("MOTION")
    expect("Frames:")
    frames = int(tok[i])
    i += 1
    expect("Frame")
    expect("Time:")
    frame_time = float(tok[i])
    i += 1
    n_ch = sum(len(j["channels"]) for j in joints)
    values = np.array([float(x) for x in tok[i:]])
    assert values.size == frames * n_ch, f"{values.size} values for {frames} frames of {n_ch} channels"
    return {
        "joints": joints,
        "frames": frames,
        "frame_time": frame_time,
        "motion": values.reshape(frames, n_ch),
    }


def _rot(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    k = "XYZ".index(axis)
    i, j = (k + 1) % 3, (k + 2) % 3  # cyclic, so each is a right-handed rotation
    R[..., k, k] = 1
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def bvh_joint_positions(b: dict) -> np.ndarray:
    """World positions (F, J, 3) of every joint origin, in BVH axes."""
    F = b["frames"]
    col = 0
    R_w = {}
    P_w = {}
    out = np.zeros((F, len(b["joints"]), 3))
    for k, j in enumerate(b["joints"]):
        pos = np.zeros((F, 3))
        R = np.tile(np.eye(3), (F, 1, 1))
        for ch in j["channels"]:
            v = b["motion"][:, col]
            col += 1
            if ch.endswith("position"):
                pos[:, "XYZ".index(ch[0])] = v
            else:
                R = R @ _rot(ch[0], v)
        if j["parent"] < 0:
            P_w[k] = j["offset"] + pos
            R_w[k] = R
        else:
            p = j["parent"]
            P_w[k] = P_w[p] + np.einsum("fij,j->fi", R_w[p], j["offset"])
            R_w[k] = R_w[p] @ R
        out[:, k] = P_w[k]
    return out
