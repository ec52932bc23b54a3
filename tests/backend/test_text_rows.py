"""The exports' table writer (:mod:`backend.export.text_rows`) writes what ``np.savetxt`` writes,
byte for byte: values of every magnitude, ties, signed zeros, NaN and infinities, integer fields
and fixed text between the fields, across blocks."""

from __future__ import annotations

import io

import numpy as np
import pytest

from backend.export.text_rows import EncodedTails, RowFormat, fixed_tails, format_rows, write_rows, write_text
from backend.halves import MIN_ROWS

EDGES = [0.0, -0.0, -1e-9, 5e-7, 2.5e-6, -2.5e-6, 0.0078125, 0.5, 1.5, -2.5, 1e15, -1e17, 1e300]
EDGES += [np.nan, np.inf, -np.inf, 123456.0000005, 0.1 + 0.2, 4503599627370495.5]


def _values(rows: int, cols: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(rows, cols)) * 10.0 ** rng.integers(-9, 8, size=(rows, cols))
    x[rng.random((rows, cols)) < 0.05] = 0.0
    edges = np.resize(np.array(EDGES), (len(EDGES) // cols + 1) * cols).reshape(-1, cols)
    return np.concatenate([x, edges, -edges])


@pytest.mark.parametrize("fmt", ["%.6f", "%.5f", "%.3f", "%.0f", "%d"])
@pytest.mark.parametrize("delimiter", [",", " ", "\t"])
def test_rows_equal_savetxt(fmt, delimiter):
    x = _values(5000, 7, 1)
    if fmt == "%d":
        x = np.where(np.isfinite(x), np.trunc(x), 0.0)
    ref = io.StringIO()
    np.savetxt(ref, x, fmt=fmt, delimiter=delimiter)
    got = b"".join(format_rows(x, RowFormat(fmt, x.shape[1], delimiter), block_rows=777))
    assert got.decode() == ref.getvalue()


def test_a_row_format_with_text_and_integer_fields():
    rng = np.random.default_rng(2)
    x = np.column_stack(
        [
            rng.normal(size=3000) * 100,
            rng.integers(0, 70000, 3000),
            rng.normal(size=(3000, 3)),
            rng.integers(0, 2, 3000),
        ]
    )
    fmt = "%.6f,1,12,thigh_l,%d,%.6f,%.5f,%.3f,%d"
    ref = io.StringIO()
    np.savetxt(ref, x, fmt=fmt)
    assert b"".join(format_rows(x, RowFormat(fmt))).decode() == ref.getvalue()


def test_what_it_cannot_write_is_refused():
    with pytest.raises(ValueError, match="only"):
        RowFormat("%.17g", 3)
    with pytest.raises(ValueError, match=r"\(rows, 3\)"):
        list(format_rows(np.zeros((2, 2)), RowFormat("%.3f", 3)))


def test_rows_end_with_their_tails_and_go_to_text_or_binary_streams():
    x = _values(3000, 3, 3)
    tails = [f",{i:05d},étiquette {i % 7}" if i % 3 else "" for i in range(len(x))]
    ref = io.StringIO()
    np.savetxt(ref, x, fmt="%.6f", delimiter=",")
    want = "".join(r + t + "\n" for r, t in zip(ref.getvalue().splitlines(), tails, strict=True))
    fmt = RowFormat("%.6f", 3, ",")
    assert b"".join(format_rows(x, fmt, block_rows=500, tails=tails)).decode() == want
    text, binary = io.StringIO(), io.BytesIO()
    for out in (text, binary):
        write_text(out, "a,b,c\n")
        write_rows(out, x, fmt, tails=tails)
    assert text.getvalue() == "a,b,c\n" + want
    assert binary.getvalue() == ("a,b,c\n" + want).encode()
    with pytest.raises(ValueError, match="one tail per row"):
        list(format_rows(x, fmt, tails=tails[:-1]))


def test_tails_given_as_bytes_are_the_tails_given_as_text():
    """Tails already encoded (:class:`EncodedTails`, of one width: :func:`fixed_tails`) give the
    bytes of the same tails as strings, over blocks and their halves."""
    x = _values(3001, 3, 3)
    fmt = RowFormat("%.6f", 3, ",")
    tails = [f",{i % 100000:05d},{'ab'[i % 2]}" for i in range(len(x))]
    fixed = fixed_tails(np.frombuffer("".join(tails).encode(), np.uint8).reshape(len(x), -1))
    varied = [f",{i}" if i % 3 else "" for i in range(len(x))]
    data = [t.encode() for t in varied]
    encoded = EncodedTails(
        np.frombuffer(b"".join(data), np.uint8), np.cumsum([0] + [len(d) for d in data]).astype(np.int64)
    )
    for as_text, as_bytes in ((tails, fixed), (varied, encoded)):
        for block in (4096, 1000, 257):
            for threads in (1, 2):
                want = b"".join(format_rows(x, fmt, block_rows=block, tails=as_text, threads=threads))
                got = b"".join(format_rows(x, fmt, block_rows=block, tails=as_bytes, threads=threads))
                assert got == want
    with pytest.raises(ValueError, match="one tail per row"):
        list(format_rows(x[:-1], fmt, tails=fixed))


def test_the_two_halves_of_a_block_give_one_thread_s_bytes():
    """A block's halves formatted at once (the second on the helper thread) give the bytes of one
    pass: cells Python writes and tails on both sides of the split, odd row counts."""
    x = _values(4001, 5, 4)
    x[::97] = np.nan  # Python-formatted cells in every part
    x[2000:2003, 1] = 0.5
    tails = [f",{i}" if i % 5 else "" for i in range(len(x))]
    fmt = RowFormat("%.6f", 5, ",")
    ref = io.StringIO()
    np.savetxt(ref, x, fmt="%.6f", delimiter=",")
    want = "".join(r + t + "\n" for r, t in zip(ref.getvalue().splitlines(), tails, strict=True))
    for block in (4096, 1001, 257):
        one = b"".join(format_rows(x, fmt, block_rows=block, tails=tails, threads=1))
        two = list(format_rows(x, fmt, block_rows=block, tails=tails, threads=2))
        sizes = [min(block, len(x) - a) for a in range(0, len(x), block)]
        assert len(two) == sum(2 if n >= MIN_ROWS else 1 for n in sizes)  # a chunk per half
        assert b"".join(two) == one == want.encode()
    with pytest.raises(ValueError, match="threads"):
        list(format_rows(x, fmt, threads=3))
