"""The console's history ring (app.console.history): windows by time, across the wrap, cleared."""

import numpy as np
import pytest

from app.console.history import History


def filled(capacity: int, rows: int, rate: float = 100.0) -> History:
    history = History(capacity, 3)
    for k in range(rows):
        history.append((k / rate, k, -k))
    return history


@pytest.mark.parametrize("rows", [5, 10, 37])  # not full, exactly full, wrapped
def test_a_window_is_the_last_seconds_oldest_first(rows):
    history = filled(10, rows)
    held = np.array([(k / 100.0, k, -k) for k in range(max(rows - 10, 0), rows)])
    np.testing.assert_array_equal(history.window(1e9), held)  # all it holds
    window = history.window(0.035)  # the rows within 35 ms of the newest
    expected = held[held[:, 0] >= held[-1, 0] - 0.035]
    np.testing.assert_array_equal(window, expected)
    assert len(history) == min(rows, 10)


def test_an_empty_or_cleared_history_has_no_window_and_a_copy_is_returned():
    history = filled(8, 20)
    window = history.window(1.0)
    window[:] = 0.0
    assert history.window(1.0)[-1, 1] == 19  # (a copy: the caller may keep it)
    history.clear()
    assert history.window(1.0) is None and len(history) == 0
    history.append((5.0, 1, 1))
    np.testing.assert_array_equal(history.window(1.0), [[5.0, 1, 1]])
