"""Lockstep flights through the process faults: a starved flight computer and a restarted ground
station, judged against the simulator's truth (:mod:`ofnav.report.fault_outcome`)."""

from __future__ import annotations

import functools

import pytest

from ofnav.flight import Flight, FlightResult
from ofnav.report.fault_outcome import SAFE_TOUCHDOWN_MPS, FaultOutcome, fault_outcome
from ofnav.scenarios.spec import parse_scenario
from onboard.control.starvation import LAND_AFTER_S, TOLERABLE_LAG_MS

INJECTED_S = 12.0

FLIGHT = """
name = "{name}"
seed = 3
duration_s = {duration_s}
[[commands]]
at_s = 1.0
do = "arm"
[[commands]]
at_s = 2.0
do = "takeoff"
height_m = 1.5
{commands}
[[faults]]
at_s = {injected_s}
kind = "{kind}"
duration_s = {fault_s}
{magnitude}
"""


@functools.cache
def fly(kind: str, fault_s: float, magnitude: float | None = None) -> tuple[Flight, FlightResult]:
    """A hover at 1.5 m on vision with the fault at 12 s; with a ground restart, the (new) ground
    commands a landing at 24 s."""
    text = FLIGHT.format(
        name=f"{kind}_{fault_s:g}",
        duration_s=40.0 if kind == "ground_restart" else 26.0,
        commands='[[commands]]\nat_s = 24.0\ndo = "land"' if kind == "ground_restart" else "",
        injected_s=INJECTED_S,
        kind=kind,
        fault_s=fault_s,
        magnitude="" if magnitude is None else f"magnitude = {magnitude}",
    )
    flight = Flight(parse_scenario(text, kind), plots=False)
    return flight, flight.run()


def outcome(kind: str, fault_s: float, says: str, magnitude: float | None = None) -> FaultOutcome:
    _, result = fly(kind, fault_s, magnitude)
    return fault_outcome(result.record, result.metrics, kind, INJECTED_S, says)


def test_a_30_ms_starvation_is_flown_through_on_slower_gains() -> None:
    flight, result = fly("cpu_starve", 5.0, 30.0)
    seen = outcome("cpu_starve", 5.0, "control loop late", 30.0)
    # The mean lag over the watch's window past its threshold.
    assert seen.detection_delay_s is not None and seen.detection_delay_s <= LAND_AFTER_S
    assert seen.modes_after == ()  # it hovers on
    assert seen.safe and not seen.landed
    assert seen.max_height_error_m < 0.05 and seen.max_tilt_deg < 5.0
    lag = flight.onboard.control_lag
    assert 30.0 <= lag.max_lag_ms <= TOLERABLE_LAG_MS  # the hold and the late start of a skipped step
    texts = [text for t, text in result.record.status_texts if t >= INJECTED_S + 5.0]
    assert any(text.startswith("control loop on time again") for text in texts)
    # Back on time, back on the design gains.
    assert flight.onboard.controller.params == flight.onboard.config.controller


@pytest.mark.parametrize("magnitude", [100.0])
def test_a_100_ms_starvation_lands_the_vehicle_softly(magnitude: float) -> None:
    seen = outcome("cpu_starve", 5.0, "beyond 50 ms: landing", magnitude)
    assert seen.detection_delay_s is not None and seen.detection_delay_s <= 2 * LAND_AFTER_S
    assert seen.modes_after[:1] == ("LAND",) and "DISARMED" in seen.modes_after
    assert seen.safe and seen.landed and seen.touchdown_mps <= SAFE_TOUCHDOWN_MPS
    assert seen.max_tilt_deg < 10.0


def test_a_2_s_ground_restart_is_ridden_out_and_the_new_ground_lands_it() -> None:
    flight, result = fly("ground_restart", 2.0)
    assert flight.ground_process.restarts == 1 and flight.refused == []
    seen = fault_outcome(
        result.record, result.metrics, "ground_restart", INJECTED_S, "link lost", until_s=24.0
    )
    assert seen.detected_s is None  # no link-loss failsafe: 2 s is inside its 5 s
    modes = seen.modes_after
    assert "EMERGENCY_LAND" not in modes and modes[-2:] == ("LAND", "DISARMED")
    landing = [c.t_s for c in result.metrics.modes if c.mode == "LAND"]
    assert landing and landing[0] == pytest.approx(24.0, abs=0.1)  # the new ground's command
    assert seen.safe and seen.landed and seen.max_height_error_m < 0.1
    # The fresh ground hears the vehicle again.
    assert flight.ground.frames_received > 0 and flight.ground.radio.stats.received > 0


def test_a_10_s_ground_restart_lands_by_the_link_loss_failsafe() -> None:
    flight, _ = fly("ground_restart", 10.0)
    seen = outcome("ground_restart", 10.0, "link lost")
    assert seen.detection_delay_s is not None and 4.9 <= seen.detection_delay_s <= 5.2  # from the last uplink
    assert seen.modes_after[:1] == ("EMERGENCY_LAND",)
    assert seen.safe and seen.landed and seen.touchdown_mps <= SAFE_TOUCHDOWN_MPS
    assert seen.max_height_error_m < 0.15
    # The new ground's landing command finds the vehicle on the ground, and says so.
    assert flight.ground_process.restarts == 1
    assert [why for _, do, why in flight.refused] == []
