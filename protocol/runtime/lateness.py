"""How late a periodic task's runs start, as a fixed-bin histogram: cheap enough to count every run of a
500 Hz task for hours, exact enough to say "99.9 % of the IMU samples were at most 5 ms late".

A run's lateness is the time from when it was due to when it started [us]. The bins' upper edges
(:data:`EDGES_MS`) are round numbers around the deadlines that matter (the 2 ms physics period, the
5 ms IMU target, the 20 ms control period); a percentile is reported as the upper edge of the bin it
falls in, so it is an upper bound, never an underestimate. A run later than the last edge goes to the
overflow bin, reported as the histogram's largest lateness seen.

In a status line the histogram is a dict of its non-empty bins, ``{"<upper edge [ms]>": count}``
(``">5000"`` for the overflow bin): two of them, from two status lines, subtract into the histogram
of the runs in between (:func:`window`).
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping, Sequence

#: Upper edges of the bins [ms]: a run of lateness L goes to the first bin whose edge is >= L.
EDGES_MS: tuple[float, ...] = (
    0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0, 50.0,
    75.0, 100.0, 150.0, 200.0, 300.0, 500.0, 1000.0, 2000.0, 5000.0,
)  # fmt: skip
_EDGES_US = tuple(round(e * 1000) for e in EDGES_MS)
#: The status-line key of each bin, the overflow last.
BIN_KEYS: tuple[str, ...] = (*(f"{e:g}" for e in EDGES_MS), f">{EDGES_MS[-1]:g}")


class LatenessHistogram:
    """Counts of runs per lateness bin, and the largest lateness seen.

    Attributes:
        counts: runs per bin (``len(EDGES_MS) + 1``, the overflow last).
        max_us: the largest lateness added [us].
    """

    def __init__(self) -> None:
        self.counts = [0] * len(BIN_KEYS)
        self.max_us = 0

    def add(self, late_us: int) -> None:
        """Count one run ``late_us`` after it was due (a negative lateness, early, counts as 0)."""
        self.counts[bisect.bisect_left(_EDGES_US, late_us)] += 1
        if late_us > self.max_us:
            self.max_us = late_us

    @property
    def total(self) -> int:
        return sum(self.counts)

    def sparse(self) -> dict[str, int]:
        """The non-empty bins, ``{bin key: count}`` (the status-line form)."""
        return {key: n for key, n in zip(BIN_KEYS, self.counts, strict=True) if n}

    def percentile_ms(self, q: float) -> float | None:
        """The lateness at most ``q`` percent of the runs exceeded [ms], to the upper edge of its bin
        (the overflow bin: the largest lateness seen); None without runs."""
        return percentile_ms(self.counts, q, self.max_us / 1000)


def percentile_ms(counts: Sequence[int], q: float, max_ms: float | None = None) -> float | None:
    """The ``q``-th percentile [ms] of per-bin ``counts`` (``len(BIN_KEYS)``), as a bin's upper edge;
    in the overflow bin, ``max_ms`` (or infinity when unknown). None when every count is 0."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"q must be a percentage in [0, 100], got {q}")
    if len(counts) != len(BIN_KEYS):
        raise ValueError(f"expected {len(BIN_KEYS)} bin counts, got {len(counts)}")
    total = sum(counts)
    if total == 0:
        return None
    # The smallest bin whose cumulative count reaches q % of the runs (at least one run).
    needed = max(1.0, q / 100.0 * total)
    seen = 0
    for index, n in enumerate(counts):
        seen += n
        if seen >= needed - 1e-9:
            if index < len(EDGES_MS):
                return EDGES_MS[index]
            break
    return max_ms if max_ms is not None else float("inf")


def window(before: Mapping[str, int], after: Mapping[str, int]) -> list[int]:
    """Per-bin counts of the runs between two status-line histograms (``after`` minus ``before``);
    ValueError for a key that is not a bin or a count that went down (not the same task's, or not
    in that order)."""
    counts = []
    for key in set(before) | set(after):
        if key not in BIN_KEYS:
            raise ValueError(f"{key!r} is not a lateness bin (expected one of {', '.join(BIN_KEYS)})")
    for key in BIN_KEYS:
        n = after.get(key, 0) - before.get(key, 0)
        if n < 0:
            raise ValueError(f"bin {key!r} went from {before.get(key, 0)} to {after.get(key, 0)} runs")
        counts.append(n)
    return counts
