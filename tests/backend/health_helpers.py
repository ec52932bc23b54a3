"""A real ``imucap serve`` (no demo) fed over UDP by a virtual suit whose right hand comes near
iron :data:`DISTURBED_AT_S` s after it starts, with a calibration in force made
:data:`CALIBRATION_AGE_S` s ago: for the node-health tests of the server and of the dashboard."""

from __future__ import annotations

import contextlib
import json
import time

from tests.backend.conftest import suits_sharing_mountings
from tests.backend.server_harness import running_server, wait_until

DISTURBED = "hand_r"
DISTURBED_AT_S = 12.0
CALIBRATION_AGE_S = 600.0


def by_segment(nodes: list[dict]) -> dict[str, dict]:
    return {n["segment"]: n for n in nodes}


def all_undisturbed(nodes: list[dict]) -> bool:
    """Every node has fused, knows its reference field and is not disturbed."""
    return len(nodes) == 15 and all(
        n["health"].get("mag_reference") and not n["health"]["mag_disturbed"] for n in nodes
    )


def only_the_hand_disturbed(nodes: list[dict]) -> bool:
    return len(nodes) == 15 and all(
        n["health"].get("mag_disturbed") == (n["segment"] == DISTURBED) for n in nodes
    )


@contextlib.contextmanager
def disturbed_suit_server(tmp_path):
    """``(server, seconds since the suit started)``, once every node has fused undisturbed (well
    before the disturbance, which then lasts 10 min)."""
    (suit,), cal = suits_sharing_mountings((1,), mag_disturbance=(DISTURBED, 40.0, DISTURBED_AT_S, 600.0))
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    (sessions / "calibration_current.json").write_text(
        json.dumps(
            {
                "source": "test: the suit's mountings",
                "made_at": time.time() - CALIBRATION_AGE_S,
                "calibration": cal.to_dict(),
            }  # fmt: skip
        )
    )
    with running_server(sessions, samples=False, demo=False) as server:
        runner = suit.start_udp("127.0.0.1", server.udp_port)
        t0 = time.monotonic()
        try:
            undisturbed = wait_until(
                lambda: (lambda n: all_undisturbed(n) and n)(server.get("/api/nodes")),
                "every node fused with its reference field, undisturbed",
                timeout=DISTURBED_AT_S - 1.0,
            )
            yield server, undisturbed, t0
        finally:
            runner.stop()
