"""The lateness histogram: binning, percentiles as upper bounds, the status-line form and its windows."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.runtime.lateness import BIN_KEYS, EDGES_MS, LatenessHistogram, percentile_ms, window


def test_runs_go_to_the_first_bin_whose_edge_is_not_below_them() -> None:
    h = LatenessHistogram()
    for late_us in (-3, 0, 50, 51, 2_000, 2_001, 4_999, 5_000, 6_000_000):
        h.add(late_us)
    assert h.sparse() == {"0.05": 3, "0.1": 1, "2": 1, "3": 1, "5": 2, ">5000": 1}
    assert h.total == 9
    assert h.max_us == 6_000_000


def test_percentiles_bound_the_exact_ones_from_above_within_one_bin() -> None:
    rng = np.random.default_rng(3)
    late_us = np.concatenate([rng.exponential(300.0, 100_000), rng.uniform(3_000, 12_000, 150)]).astype(int)
    h = LatenessHistogram()
    for value in late_us:
        h.add(int(value))
    for q in (50.0, 99.0, 99.9):
        exact_ms = float(np.percentile(late_us, q, method="inverted_cdf")) / 1000
        bound = h.percentile_ms(q)
        assert bound is not None and bound >= exact_ms
        below = [e for e in EDGES_MS if e < bound]
        assert not below or below[-1] < exact_ms  # the next edge down would have been too low


def test_the_overflow_bin_reports_the_largest_lateness_and_empty_is_none() -> None:
    h = LatenessHistogram()
    assert h.percentile_ms(99.9) is None
    h.add(7_000_000)
    assert h.percentile_ms(50.0) == 7000.0
    assert percentile_ms(h.counts, 50.0) == float("inf")
    with pytest.raises(ValueError, match="percentage"):
        h.percentile_ms(101.0)


def test_two_status_lines_subtract_into_the_window_between_them() -> None:
    h = LatenessHistogram()
    for _ in range(10):
        h.add(10)
    before = h.sparse()
    for late_us in (10, 4_500, 4_500):
        h.add(late_us)
    counts = window(before, h.sparse())
    assert counts[BIN_KEYS.index("0.05")] == 1 and counts[BIN_KEYS.index("5")] == 2 and sum(counts) == 3
    assert percentile_ms(counts, 50.0) == 5.0
    with pytest.raises(ValueError, match="went from"):
        window(h.sparse(), before)
    with pytest.raises(ValueError, match="not a lateness bin"):
        window({}, {"6": 1})
