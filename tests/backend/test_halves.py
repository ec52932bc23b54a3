"""``in_halves`` (:mod:`backend.halves`): the two halves of the rows, the second on the helper
thread; few rows in one call; what either half raises is raised."""

import threading

import pytest

from backend.halves import in_halves


def test_the_halves_cover_the_rows_the_second_on_another_thread():
    seen = []

    def work(a, b):
        seen.append((a, b, threading.current_thread() is threading.main_thread()))
        return list(range(a, b))

    parts = in_halves(work, 1001)
    assert sum(parts, []) == list(range(1001))
    assert sorted(seen) == [(0, 500, True), (500, 1001, False)]
    seen.clear()
    assert in_halves(work, 100) == [list(range(100))]  # fewer than MIN_ROWS: one call, here
    assert seen == [(0, 100, True)]
    assert in_halves(work, 10, min_rows=2) == [list(range(5)), list(range(5, 10))]


@pytest.mark.parametrize("failing", [0, 1])
def test_what_a_half_raises_is_raised(failing):
    done = []

    def work(a, b):
        if (a > 0) == bool(failing):
            raise KeyError(f"half {failing}")
        done.append(a)
        return a

    with pytest.raises(KeyError, match=f"half {failing}"):
        in_halves(work, 1000)
    assert len(done) == 1  # the other half ran to its end
