"""How regularly the ground's optic flow goes out: the rate and the gaps of the flow fields sent.

Times are the ground's clock [us]; in real time the process also records, per field, the time from the
newer frame's publication to the field's (the ground's share of the flow's latency).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from protocol.runtime.ground_status import FlowRateStatus

#: The rate is measured over this many fields (a minute at 10 Hz).
FIELDS_KEPT = 600
#: A gap longer than this between two fields is counted [us]: the 120 ms pair plus a frame period.
LONG_GAP_US = 150_000


class FlowRate:
    """The recent flow fields' times and latencies."""

    def __init__(self) -> None:
        self._times_us: deque[int] = deque(maxlen=FIELDS_KEPT)
        self._latencies_ms: deque[tuple[int, float]] = deque(maxlen=FIELDS_KEPT)

    def on_field(self, now_us: int) -> None:
        """A flow field was sent at ``now_us``."""
        self._times_us.append(now_us)

    def on_latency(self, now_us: int, frame_to_flow_ms: float) -> None:
        """The field sent at ``now_us`` left ``frame_to_flow_ms`` after its newer frame was published."""
        self._latencies_ms.append((now_us, frame_to_flow_ms))

    def status(self, now_us: int, window_s: float = 10.0) -> FlowRateStatus:
        """The fields of the last ``window_s``: rate [Hz], longest gap [ms], gaps over 150 ms, and the
        frame-to-flow latency p99 and max [ms] (None without enough fields)."""
        start = now_us - round(window_s * 1e6)
        times = [t for t in self._times_us if t >= start]
        if len(times) < 2:
            return FlowRateStatus()
        gaps = np.diff(times)
        delays = [d for t, d in self._latencies_ms if t >= start]
        return FlowRateStatus(
            rate_hz=round(len(times) / window_s, 2),
            max_gap_ms=round(float(gaps.max()) / 1000.0, 1),
            gaps_over_150ms=int(np.sum(gaps > LONG_GAP_US)),
            frame_to_flow_p99_ms=round(float(np.percentile(delays, 99)), 1) if delays else None,
            frame_to_flow_max_ms=round(max(delays), 1) if delays else None,
        )
