"""Numeric tables as text at the speed of numpy: the bytes ``np.savetxt`` writes for the formats
the exports use (``%.<d>f`` and ``%d`` fields between fixed text), many rows at a time.

A value is written from its correctly rounded ``round(x * 10**d)``: exact whenever ``x * 10**d``
is not within a few ulps of a half (then, and for values that are not finite or too large for
53 bits, the value is formatted by Python, as ``savetxt`` would), so the text is byte for byte
what ``fmt % tuple(row)`` gives. Rows are made a block at a time (:func:`format_rows` yields
them), so a long table never sits in memory twice.
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import numba
import numpy as np

__all__ = ["RowFormat", "format_rows", "write_rows", "BLOCK_ROWS"]

_FIELD = re.compile(r"%(?:\.(\d+)f|d)")
#: rows per block
BLOCK_ROWS = 4096


class RowFormat:
    """A ``savetxt`` row format (``"%.6f,%.6f"``, or ``fmt`` and ``delimiter`` for ``columns``
    fields): its fields (decimals, -1 for ``%d``) and the fixed text around them."""

    def __init__(self, fmt: str, columns: int | None = None, delimiter: str = " "):
        if columns is not None and fmt.count("%") == 1:  # one field for every column, as savetxt
            fmt = delimiter.join([fmt] * columns)
        src = fmt.replace("%%", "\0")
        texts, decimals, pos = [], [], 0
        for m in _FIELD.finditer(src):
            texts.append(src[pos : m.start()])
            decimals.append(-1 if m.group(1) is None else int(m.group(1)))
            pos = m.end()
        texts.append(src[pos:] + "\n")
        if not decimals or max(decimals) > 15 or any("%" in t for t in texts):
            raise ValueError(f"a row format has only %.<0..15>f and %d fields, got {fmt!r}")
        self.fmt = fmt
        self.decimals = np.array(decimals, np.int64)
        enc = [t.replace("\0", "%").encode() for t in texts]
        self.text = np.frombuffer(b"".join(enc), np.uint8).copy()
        self.text_at = np.cumsum([0] + [len(e) for e in enc]).astype(np.int64)


def _scaled(block: np.ndarray, decimals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(round(x * 10**d) as int64, ok)``; ``ok`` False where that may not be the correctly
    rounded decimal (near a half, not finite, too large) or, for ``%d``, where ``x`` is not an
    integer: those cells are formatted by Python."""
    d = np.maximum(decimals, 0)
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.abs(block) * (10.0**d)
        r = np.rint(v)
        frac = np.abs(v - np.floor(v) - 0.5)
        ok = np.isfinite(v) & (v < 2.0**52) & (frac > v * 2.0**-50 + 2.0**-60)
        ok &= np.where(decimals < 0, v == np.floor(v), True)
    r = np.where(ok, r, 0.0).astype(np.int64)
    return r, ok


@numba.njit(cache=True)
def _fill(r, neg, ok, decimals, text, text_at, py, py_at, out):  # pragma: no cover - compiled
    """The rows' bytes into ``out``; returns how many. ``py``: Python's text of the cells not ``ok``."""
    F, C = r.shape
    pos = 0
    q = 0
    digits = np.empty(24, np.uint8)
    for i in range(F):
        for j in range(C):
            for b in range(text_at[j], text_at[j + 1]):
                out[pos] = text[b]
                pos += 1
            if not ok[i, j]:
                for b in range(py_at[q], py_at[q + 1]):
                    out[pos] = py[b]
                    pos += 1
                q += 1
                continue
            x = r[i, j]
            d = decimals[j]
            if neg[i, j] and (d >= 0 or x != 0):
                out[pos] = 45  # '-'
                pos += 1
            nd = 0
            while True:  # digits, least significant first, at least d + 1 of them
                digits[nd] = 48 + x % 10
                x //= 10
                nd += 1
                if x == 0 and nd > max(d, 0):
                    break
            for k in range(nd - 1, -1, -1):
                if d > 0 and k == d - 1:
                    out[pos] = 46  # '.'
                    pos += 1
                out[pos] = digits[k]
                pos += 1
        for b in range(text_at[C], text_at[C + 1]):
            out[pos] = text[b]
            pos += 1
    return pos


def format_rows(data: np.ndarray, fmt: RowFormat, block_rows: int = BLOCK_ROWS) -> Iterator[bytes]:
    """The text of ``data`` (rows, columns) in ``fmt``, ``block_rows`` rows per chunk (bytes)."""
    data = np.asarray(data, float)
    if data.ndim != 2 or data.shape[1] != len(fmt.decimals):
        raise ValueError(f"data must be (rows, {len(fmt.decimals)}), got {data.shape}")
    for a in range(0, len(data), block_rows):
        block = data[a : a + block_rows]
        r, ok = _scaled(block, fmt.decimals)
        bad = np.argwhere(~ok)
        specs = ["%d" if d < 0 else f"%.{d}f" for d in fmt.decimals.tolist()]
        cells = [(specs[j] % block[i, j]).encode() for i, j in bad.tolist()]  # as savetxt does
        py = np.frombuffer(b"".join(cells), np.uint8) if cells else np.zeros(0, np.uint8)
        py_at = np.cumsum([0] + [len(c) for c in cells]).astype(np.int64)
        out = np.empty(len(block) * (len(fmt.text) + 36 * block.shape[1]) + len(py), np.uint8)
        n = _fill(r, np.signbit(block), ok, fmt.decimals, fmt.text, fmt.text_at, py, py_at, out)
        yield out[:n].tobytes()


def write_rows(out, data: np.ndarray, fmt: RowFormat) -> None:
    """Write ``data`` in ``fmt`` to the text stream ``out`` (as ``np.savetxt(out, data, fmt)``)."""
    for chunk in format_rows(data, fmt):
        out.write(chunk.decode("ascii"))
