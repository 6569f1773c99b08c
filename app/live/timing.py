"""How late the control loop's cycles start: a fixed-size histogram, so that the figures of a
run of any length (20 cycles of 120 s at 1 kHz is 2.4 million cycles) cost a bounded memory
and one bin index per cycle.

Lateness is the time a cycle started after its deadline (start + k dt on the process's
monotonic clock). Bins are 10 us wide up to 100 ms, which resolves a 1 kHz period tenfold; a
later start (a stall) goes into the last bin, and the maximum is kept exactly.
"""

from __future__ import annotations

import math

import numpy as np

BIN = 10e-6  # s
BINS = 10_000  # up to 100 ms; later: the last bin


class LatenessHistogram:
    """Cycle lateness (s): ``add`` one per cycle; quantiles to within one bin (10 us)."""

    def __init__(self) -> None:
        self.counts = np.zeros(BINS, dtype=np.int64)
        self.count = 0
        self.max = 0.0

    def add(self, lateness: float) -> None:
        if not math.isfinite(lateness):
            return
        lateness = max(lateness, 0.0)  # (a wake before the deadline is on time)
        self.counts[min(int(lateness / BIN), BINS - 1)] += 1
        self.count += 1
        self.max = max(self.max, lateness)

    def quantile(self, q: float) -> float:
        """The upper edge of the bin holding the ``q`` quantile (s; 0 before any cycle),
        never above the largest lateness seen; in the last bin (a stall) that maximum, an
        upper bound."""
        return self._quantiles((q,))[0]

    def summary_ms(self) -> tuple[float, float, float]:
        """(p50, p99, max) in ms, rounded to the microsecond (every status carries it)."""
        p50, p99 = self._quantiles((0.5, 0.99))
        return tuple(round(value * 1e3, 3) for value in (p50, p99, self.max))

    def _quantiles(self, qs: tuple[float, ...]) -> list[float]:
        if self.count == 0:
            return [0.0] * len(qs)
        # no bin above the maximum's holds a count: summing only up to it keeps this a few
        # microseconds on a loop whose cycles start well within 10 ms of their deadline
        top = min(int(self.max / BIN), BINS - 1)
        cumulative = np.cumsum(self.counts[:top + 1])
        quantiles = []
        for q in qs:
            index = int(np.searchsorted(cumulative, q * self.count))
            quantiles.append(self.max if index >= BINS - 1 else
                             min((index + 1) * BIN, self.max))
        return quantiles
