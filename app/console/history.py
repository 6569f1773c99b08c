"""A fixed-size history of rows, newest last, time in column 0 (non-decreasing between clears):
appending costs one row's copy, and a window of the last ``seconds`` costs a binary search and
a copy of that window only, whatever the history holds (the console keeps a minute at up to
1 kHz and redraws 20 times a second, under a lock the bus thread also takes)."""

from __future__ import annotations

import numpy as np


class History:
    def __init__(self, capacity: int, width: int) -> None:
        self.rows = np.full((capacity, width), np.nan)
        self.count = 0  # rows appended since the last clear (the newest count - 1)

    def __len__(self) -> int:
        return min(self.count, len(self.rows))

    def append(self, row) -> None:
        self.rows[self.count % len(self.rows)] = row
        self.count += 1

    def clear(self) -> None:
        self.count = 0

    def window(self, seconds: float) -> np.ndarray | None:
        """The rows of the last ``seconds`` (up to the newest row), oldest first; None if
        empty."""
        if self.count == 0:
            return None
        capacity = len(self.rows)
        first, last = self.count - len(self), self.count  # logical indices held
        newest = self.rows[(last - 1) % capacity, 0]
        low, high = first, last - 1  # the first logical index with t >= newest - seconds
        while low < high:
            middle = (low + high) // 2
            if self.rows[middle % capacity, 0] >= newest - seconds:
                high = middle
            else:
                low = middle + 1
        start, stop = low % capacity, (last - 1) % capacity + 1
        if start < stop:
            return self.rows[start:stop].copy()
        return np.concatenate([self.rows[start:], self.rows[:stop]])
