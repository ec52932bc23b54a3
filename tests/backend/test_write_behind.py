"""The exports' write-behind stream (:mod:`backend.export.write_behind`) writes every chunk in
order before it is left, and raises in the caller's thread what a write raised."""

from __future__ import annotations

import io

import pytest

from backend.export.write_behind import WriteBehind


def test_every_chunk_in_order():
    out = io.BytesIO()
    with WriteBehind(out, depth=1) as w:
        for k in range(500):
            w.write(f"{k},".encode())
        w.write(memoryview(b"end"))
    assert out.getvalue() == "".join(f"{k}," for k in range(500)).encode() + b"end"


class _Full(io.RawIOBase):
    def writable(self):
        return True

    def write(self, b):
        raise OSError(28, "No space left on device")


def test_a_failed_write_is_raised_in_the_callers_thread():
    with pytest.raises(OSError, match="No space"):
        with WriteBehind(_Full()) as w:
            for _ in range(100):
                w.write(b"x" * 1000)


def test_the_callers_own_error_is_the_one_seen():
    with pytest.raises(KeyError):
        with WriteBehind(_Full()) as w:
            w.write(b"x")
            raise KeyError("mine")
