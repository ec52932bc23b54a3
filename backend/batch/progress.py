"""The batch's progress bar (sessions done of all, failures, elapsed, ETA) and its closing summary."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from backend.batch.job import Outcome

__all__ = ["Progress", "summary_lines", "clock"]

#: characters of the bar
WIDTH = 24
#: without a terminal (a log file), a line at most this often (s), and the last one always
LOG_EVERY_S = 2.0


def clock(seconds: float) -> str:
    """``seconds`` as ``M:SS`` (``H:MM:SS`` from an hour on)."""
    s = max(0, round(seconds))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"


class Progress:
    """``N/M sessions`` with a bar, the failures so far, the elapsed time and an ETA, on ``stream``
    (default stderr): redrawn in place on a terminal, a line every few seconds otherwise.

    The ETA is the time per session processed so far (skipped ones cost nothing) times the
    sessions left.
    """

    def __init__(self, total: int, what: str, stream: TextIO | None = None):
        self.total = total
        self.what = what
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self.done = self.failed = self.skipped = 0
        self._last_line = -LOG_EVERY_S

    def update(self, outcome: Outcome) -> None:
        """Count one finished session and redraw."""
        self.done += 1
        self.failed += outcome.status == "failed"
        self.skipped += outcome.status == "skipped"
        self._draw(final=self.done == self.total)

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        filled = WIDTH * self.done // max(self.total, 1)
        worked = self.done - self.skipped
        left = self.total - self.done
        eta = clock(elapsed / worked * left) if worked and left else ("0:00" if not left else "?")
        extra = f", {self.failed} failed" if self.failed else ""
        extra += f", {self.skipped} already done" if self.skipped else ""
        return (
            f"{self.what} [{'#' * filled}{'.' * (WIDTH - filled)}] {self.done}/{self.total} sessions"
            f"{extra}  elapsed {clock(elapsed)}  ETA {eta}"
        )

    def start(self) -> None:
        """Draw the empty bar."""
        self._draw(final=self.total == 0)

    def _draw(self, final: bool) -> None:
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if final else ""))
        elif final or now - self._last_line >= LOG_EVERY_S:
            self.stream.write(self.line() + "\n")
            self._last_line = now
        self.stream.flush()


def summary_lines(what: str, outcomes: list[Outcome], elapsed_s: float, out_dir: str) -> list[str]:
    """The closing summary: how many files were written, skipped and failed, then one line per
    failed session with its reason."""
    written = [o for o in outcomes if o.status == "written"]
    skipped = sum(o.status == "skipped" for o in outcomes)
    failed = [o for o in outcomes if o.status == "failed"]
    mb = sum(o.bytes for o in written) / 1e6
    lines = [
        f"{what}: {len(written)} written ({mb:.1f} MB) to {out_dir}, {skipped} already there, "
        f"{len(failed)} failed, in {clock(elapsed_s)}"
    ]
    if failed:
        lines.append("failed sessions (fix them and run the same command again; finished ones are skipped):")
        lines += [f"  {o.sid}: {o.reason}" for o in sorted(failed, key=lambda o: o.sid)]
    return lines
