"""Numeric tables as text at the speed of numpy: the bytes ``np.savetxt`` writes for the formats
the exports use (``%.<d>f`` and ``%d`` fields between fixed text), many rows at a time.

A value is written from its correctly rounded ``round(x * 10**d)``: exact whenever ``x * 10**d``
is not within a few ulps of a half (then, and for values that are not finite or too large for
53 bits, the value is formatted by Python, as ``savetxt`` would), so the text is byte for byte
what ``fmt % tuple(row)`` gives. Rows are made a block at a time (:func:`format_rows` yields
them), so a long table never sits in memory twice.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial

import numba
import numpy as np

from backend.halves import in_halves

__all__ = [
    "RowFormat",
    "EncodedTails",
    "fixed_tails",
    "format_rows",
    "write_rows",
    "write_text",
    "byte_writer",
    "table_bytes",
    "BLOCK_ROWS",
]

_FIELD = re.compile(r"%(?:\.(\d+)f|d)")
#: rows per block
BLOCK_ROWS = 4096
_POW10 = 10 ** np.arange(19, dtype=np.uint64)
_PAIRS = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), np.uint8).copy()  # "00".."99"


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


@dataclass(frozen=True)
class EncodedTails:
    """The rows' tails as UTF-8 already: ``text (bytes,)`` uint8, the rows' one after the other,
    and ``at (rows + 1,)`` int64, where each row's starts (and the last one ends)."""

    text: np.ndarray
    at: np.ndarray

    def __len__(self) -> int:  # rows
        return len(self.at) - 1

    def rows(self, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """``(text, at)`` of rows ``a..b-1``, ``at`` from 0."""
        t0 = int(self.at[a])
        return self.text[t0 : int(self.at[b])], self.at[a : b + 1] - t0


def fixed_tails(text: np.ndarray) -> EncodedTails:
    """:class:`EncodedTails` of rows' tails of one width: ``text (rows, width)`` uint8."""
    text = np.ascontiguousarray(text, np.uint8)
    if text.ndim != 2:
        raise ValueError(f"fixed-width tails are (rows, width) bytes, got shape {text.shape}")
    return EncodedTails(text.reshape(-1), np.arange(len(text) + 1, dtype=np.int64) * text.shape[1])


@numba.njit(cache=True, nogil=True)
def _cells_ok(block, decimals, p10, ok):  # pragma: no cover - compiled
    """Whether each cell can be written from ``round(|x| * 10**d)`` into ``ok``: False where
    that may not be the correctly rounded decimal (within a few ulps of a half, not finite, too
    large for 53 bits) or, for ``%d``, where ``x`` is not an integer (those cells are formatted
    by Python). Returns how many are not. ``p10``: ``10.0 ** max(d, 0)`` of every column."""
    F, C = block.shape
    bad = 0
    for i in range(F):
        for j in range(C):
            v = abs(block[i, j]) * p10[j]
            good = np.isfinite(v) and v < 4503599627370496.0  # 2**52
            if good:
                fl = np.floor(v)
                good = abs(v - fl - 0.5) > v * 8.881784197001252e-16 + 8.673617379884035e-19
                if good and decimals[j] < 0:
                    good = v == fl
            ok[i, j] = good
            if not good:
                bad += 1
    return bad


@numba.njit(cache=True, nogil=True)
def _fill(block, ok, p10, decimals, text, text_at, py, py_at, tail, tail_at, out):  # pragma: no cover
    """The rows' bytes into ``out``; returns how many. A cell ``ok`` is written from
    ``round(|x| * 10**d)`` (and its sign bit); ``py``: Python's text of the cells not ``ok``, in
    row order; ``tail``: each row's text before its newline (``tail_at`` (rows + 1,) offsets).
    Unsigned integers throughout (a division by a constant is a multiplication then), the usual
    decimals (3, 5, 6, 8) by constants, six decimals in three pairs."""
    F, C = block.shape
    pos = 0
    q = 0
    p10u = p10.astype(np.uint64)
    hundred = np.uint64(100)
    for i in range(F):
        for j in range(C):
            t0, t1 = text_at[j], text_at[j + 1]
            if t1 - t0 == 1:  # a delimiter
                out[pos] = text[t0]
                pos += 1
            else:
                for b in range(t0, t1):
                    out[pos] = text[b]
                    pos += 1
            if not ok[i, j]:
                for b in range(py_at[q], py_at[q + 1]):
                    out[pos] = py[b]
                    pos += 1
                q += 1
                continue
            v = block[i, j]
            x = np.uint64(np.int64(np.rint(abs(v) * p10[j])))  # < 2**52: through int64, one instruction
            d = decimals[j]
            if (v < 0.0 or (v == 0.0 and math.copysign(1.0, v) < 0.0)) and (d >= 0 or x != 0):
                out[pos] = 45  # '-'
                pos += 1
            if d == 6:  # the integer part, then the d decimals
                ip = x // np.uint64(1000000)
            elif d == 5:
                ip = x // np.uint64(100000)
            elif d == 3:
                ip = x // np.uint64(1000)
            elif d == 8:
                ip = x // np.uint64(100000000)
            else:
                ip = x // p10u[j]
            fp = x - ip * p10u[j]
            if ip < 10:
                out[pos] = 48 + ip
                pos += 1
            else:  # its digits, two at a time from the back
                n = 2
                while n < 19 and ip >= _POW10[n]:
                    n += 1
                k = pos + n
                while ip >= 100:
                    two = 2 * (ip % hundred)
                    ip //= hundred
                    out[k - 1] = _PAIRS[two + 1]
                    out[k - 2] = _PAIRS[two]
                    k -= 2
                if ip >= 10:
                    out[k - 1] = _PAIRS[2 * ip + 1]
                    out[k - 2] = _PAIRS[2 * ip]
                else:
                    out[k - 1] = 48 + ip
                pos += n
            if d == 6:
                out[pos] = 46  # '.'
                f0 = fp // np.uint64(10000)
                r = fp - f0 * np.uint64(10000)
                f1 = r // hundred
                f2 = r - f1 * hundred
                out[pos + 1] = _PAIRS[2 * f0]
                out[pos + 2] = _PAIRS[2 * f0 + 1]
                out[pos + 3] = _PAIRS[2 * f1]
                out[pos + 4] = _PAIRS[2 * f1 + 1]
                out[pos + 5] = _PAIRS[2 * f2]
                out[pos + 6] = _PAIRS[2 * f2 + 1]
                pos += 7
            elif d > 0:
                out[pos] = 46
                k = pos + 1 + d
                pos = k
                for _ in range(d // 2):
                    two = 2 * (fp % hundred)
                    fp //= hundred
                    out[k - 1] = _PAIRS[two + 1]
                    out[k - 2] = _PAIRS[two]
                    k -= 2
                if d % 2:
                    out[k - 1] = 48 + fp
        end = text_at[C + 1] - 1  # the row's last text, its tail, then its newline
        for b in range(text_at[C], end):
            out[pos] = text[b]
            pos += 1
        for b in range(tail_at[i], tail_at[i + 1]):
            out[pos] = tail[b]
            pos += 1
        out[pos] = text[end]
        pos += 1
    return pos


def format_rows(
    data: np.ndarray,
    fmt: RowFormat,
    block_rows: int = BLOCK_ROWS,
    *,
    tails: list[str] | EncodedTails | None = None,
    threads: int = 2,
) -> Iterator[bytes]:
    """The text of ``data`` (rows, columns) in ``fmt``, ``block_rows`` rows per chunk (bytes).
    ``tails``: text to end each row with, before its newline (one per row; UTF-8), or their
    bytes (:class:`EncodedTails`).
    ``threads``: 2 formats the two halves of a block's rows at once, the second on the helper
    thread of :mod:`backend.halves` (the kernel releases the interpreter), each into a buffer of
    its own: the same bytes, a chunk per half."""
    data = np.asarray(data, float)
    if data.ndim != 2 or data.shape[1] != len(fmt.decimals):
        raise ValueError(f"data must be (rows, {len(fmt.decimals)}), got {data.shape}")
    if tails is not None and len(tails) != len(data):
        raise ValueError(f"one tail per row: {len(data)} rows, {len(tails)} tails")
    if threads not in (1, 2):
        raise ValueError(f"threads must be 1 or 2, got {threads!r}")
    p10 = 10.0 ** np.maximum(fmt.decimals, 0)
    specs = ["%d" if d < 0 else f"%.{d}f" for d in fmt.decimals.tolist()]
    no_tail = np.zeros(block_rows + 1, np.int64)
    bufs: list[np.ndarray | None] = [None, None]  # one per half, for every block: mapped once
    for a in range(0, len(data), block_rows):
        block = np.ascontiguousarray(data[a : a + block_rows])
        ok = np.empty(block.shape, np.bool_)
        if _cells_ok(block, fmt.decimals, p10, ok):
            cells = [(specs[j] % block[i, j]).encode() for i, j in np.argwhere(~ok).tolist()]  # as savetxt
        else:
            cells = []
        py = np.frombuffer(b"".join(cells), np.uint8) if cells else np.zeros(0, np.uint8)
        py_at = np.cumsum([0] + [len(c) for c in cells]).astype(np.int64)
        if tails is None:
            tail, tail_at = np.zeros(0, np.uint8), no_tail
        elif isinstance(tails, EncodedTails):
            tail, tail_at = tails.rows(a, a + len(block))
        else:
            tail, tail_at = _encoded(tails[a : a + len(block)])
        bad_before = np.zeros(len(block) + 1, np.int64)  # the cells Python wrote before each row
        if cells:
            np.cumsum(np.count_nonzero(~ok, axis=1), out=bad_before[1:])

        fill = partial(_fill_rows, block, ok, p10, fmt, py, py_at, tail, tail_at, bad_before, bufs)
        yield from in_halves(fill, len(block)) if threads == 2 else [fill(0, len(block))]


def _encoded(rows: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The rows' UTF-8 bytes, one after the other, and their ``(len(rows) + 1,)`` offsets: ASCII
    text (a timecode, most labels) in one encode, its lengths counted in C."""
    text = "".join(rows)
    if text.isascii():
        at = np.zeros(len(rows) + 1, np.int64)
        at[1:] = np.cumsum(np.fromiter(map(len, rows), np.int64, len(rows)))
        return np.frombuffer(text.encode(), np.uint8), at
    data = [r.encode() for r in rows]
    at = np.cumsum([0] + [len(r) for r in data]).astype(np.int64)
    return (np.frombuffer(b"".join(data), np.uint8) if data else np.zeros(0, np.uint8)), at


def _fill_rows(block, ok, p10, fmt, py, py_at, tail, tail_at, bad_before, bufs, r0: int, r1: int) -> bytes:
    """Rows ``r0..r1-1`` of a block as bytes (:func:`_fill`), made in ``bufs[0]`` for the first
    half of the block, ``bufs[1]`` for the second (each grown when too small); ``bad_before``:
    how many cells Python wrote before each row."""
    k = 0 if r0 == 0 else 1
    size = (r1 - r0) * (len(fmt.text) + 36 * block.shape[1]) + len(py) + len(tail)
    if bufs[k] is None or len(bufs[k]) < size:
        bufs[k] = np.empty(size, np.uint8)
    c0, c1 = int(bad_before[r0]), int(bad_before[r1])
    n = _fill(
        block[r0:r1], ok[r0:r1], p10, fmt.decimals, fmt.text, fmt.text_at,
        py, py_at[c0 : c1 + 1], tail, tail_at[r0 : r1 + 1], bufs[k],
    )  # fmt: skip
    return bufs[k][:n].tobytes()


def table_bytes(rows: int, columns: int) -> int:
    """At most how many bytes a table of ``rows`` rows of ``columns`` numbers takes as text (a
    cell of finite values up to 2**52 takes 18 at most: 24; a row's fixed text and tail: 256)."""
    return rows * (24 * columns + 256)


def byte_writer(out) -> Callable[[bytes], object]:
    """How to write UTF-8 bytes to the stream ``out``: a text stream (``io.TextIOBase``: a
    ``StringIO``, an open text file) takes them decoded, any other (a binary file, ``BytesIO``,
    a zip member) as they are, with no copy of a table's text as ``str``."""
    if isinstance(out, io.TextIOBase):
        return lambda b: out.write(b.decode())
    return out.write


def write_text(out, text: str) -> None:
    """Write ``text`` to the text or binary stream ``out`` (UTF-8, :func:`byte_writer`)."""
    if isinstance(out, io.TextIOBase):
        out.write(text)
    else:
        out.write(text.encode())


def write_rows(
    out, data: np.ndarray, fmt: RowFormat, *, tails: list[str] | EncodedTails | None = None
) -> None:
    """Write ``data`` in ``fmt`` to the text or binary stream ``out`` (as ``np.savetxt(out, data,
    fmt)``; ``tails``: as :func:`format_rows`)."""
    put = byte_writer(out)
    for chunk in format_rows(data, fmt, tails=tails):
        put(chunk)
