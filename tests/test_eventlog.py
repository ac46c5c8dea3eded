"""The JSON-line event log: one object per line with both clocks, numbers JSON can hold, a closed
output silencing it rather than raising."""

from __future__ import annotations

import io
import json
import math

import numpy as np

from protocol.runtime.clock import SimClock
from protocol.runtime.eventlog import EventLog


def test_each_event_is_one_json_line_with_both_clocks() -> None:
    out = io.StringIO()
    log = EventLog("onboard", SimClock(1234), out)
    log.event("mode", mode="HOVER", height_m=math.nan, vector=np.array([1.0, 2.0]), count=np.int64(3))
    log.event("mode", t_us=99, mode="LAND")
    first, second = (json.loads(line) for line in out.getvalue().splitlines())
    assert first["proc"] == "onboard" and first["event"] == "mode" and first["t_us"] == 1234
    assert isinstance(first["mono_ns"], int)
    assert first["height_m"] is None and first["vector"] == [1.0, 2.0] and first["count"] == 3
    assert second["t_us"] == 99 and log.lines == 2


def test_a_closed_output_silences_the_log() -> None:
    out = io.StringIO()
    log = EventLog("sim", SimClock(), out)
    out.close()
    log.event("status")  # no exception
    log.event("status")
    assert log.lines == 0
