"""The loop's lateness histogram (app.live.timing): quantiles to within a bin, the maximum exact."""

import math

import numpy as np
import pytest

from app.live.timing import BIN, BINS, LatenessHistogram


def test_quantiles_are_within_one_bin_and_the_maximum_is_exact():
    rng = np.random.default_rng(4)
    samples = rng.exponential(0.3e-3, 20_000)  # a 1 kHz loop's wake-up jitter, say
    histogram = LatenessHistogram()
    for value in samples:
        histogram.add(float(value))
    for q in (0.5, 0.9, 0.99):
        assert abs(histogram.quantile(q) - np.quantile(samples, q)) <= BIN
    assert histogram.max == samples.max() and histogram.count == samples.size
    p50, p99, latest = histogram.summary_ms()
    assert p50 == pytest.approx(np.quantile(samples, 0.5) * 1e3, abs=BIN * 1e3)
    assert latest == pytest.approx(samples.max() * 1e3, abs=1e-3)


def test_a_stall_is_kept_whole_in_the_maximum_and_bad_values_are_not_counted():
    histogram = LatenessHistogram()
    assert histogram.summary_ms() == (0.0, 0.0, 0.0)  # before any cycle
    for value in (1e-4, -2e-3, math.nan, math.inf, 5.0):
        histogram.add(value)
    assert histogram.count == 3  # NaN and inf are not cycles the loop timed
    assert histogram.max == 5.0  # beyond the bins (BINS * BIN): still exact
    assert histogram.counts[BINS - 1] == 1 and histogram.counts[0] == 1  # early: on time
    assert histogram.counts[10] == 1  # 0.1 ms: the bin from 100 to 110 us
    assert histogram.quantile(0.99) == 5.0
