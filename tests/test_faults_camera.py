"""Camera faults flown through, in lockstep: the shipped hover, a camera fault injected at 25 s in the
hover, and what the ground saw, what the vehicle did and said, against the simulator's truth.

Two kinds of outcome:

- The ground drops the bad frames and the flow goes on from the good ones (duplicate, out-of-order
  and corrupt frames): the vehicle never notices, holds its position and its height.
- No good frame is left (frozen, black, white, late): the ground sends no flow, the vehicle says the
  estimate is lost and flies blind (level, the height on the barometer), and resumes its hover when
  the fault ends, or lands itself (EMERGENCY_LAND, a soft touchdown) when it lasts.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from ofnav.flight import Flight, FlightResult
from ofnav.report.fault_outcome import SAFE_TOUCHDOWN_MPS, FaultOutcome, fault_outcome
from ofnav.scenarios.spec import Fault, load_scenario
from protocol.runtime.ground_status import FramesRefused

INJECT_S = 25.0
FAULT_S = 3.0
FLIGHT_S = 35.0
#: What the vehicle says when the flow stops (onboard.modes.events BLIND_STARTED and EMERGENCY_LAND).
SAYS_LOST = r"estimate lost"


@dataclasses.dataclass(frozen=True)
class Flown:
    """One fault's flight: the result, the ground's refusals and notices, the outcome."""

    result: FlightResult
    refused: FramesRefused
    flow_too_late: int
    notices: tuple[tuple[float, str], ...]
    outcome: FaultOutcome

    def drift_m(self, start_s: float, end_s: float) -> float:
        """The largest horizontal distance [m] of the truth from where it was at ``start_s``."""
        position = self.result.record.truth_position
        at = position.at(np.array([start_s]))[0, :2]
        window = position.window(start_s, end_s).values[:, :2]
        return float(np.max(np.hypot(*(window - at).T)))

    def notice_after(self, word: str) -> float:
        """When the ground first said ``word`` about the camera after the injection [s]."""
        return next(t for t, text in self.notices if t >= INJECT_S and word in text)


@functools.cache
def fly(
    kind: str | None, duration_s: float = FAULT_S, flight_s: float = FLIGHT_S, magnitude: float | None = None
) -> Flown:
    """The hover cut to ``flight_s`` with the fault ``kind`` (None: none) at 25 s for ``duration_s``."""
    scenario = load_scenario("hover").with_duration(flight_s)
    faults = (
        () if kind is None else (Fault(at_s=INJECT_S, kind=kind, duration_s=duration_s, magnitude=magnitude),)
    )
    flight = Flight(dataclasses.replace(scenario, faults=faults), None, plots=False)
    result = flight.run()
    ground = flight.ground
    outcome = fault_outcome(
        result.record, result.metrics, kind or "none", INJECT_S, SAYS_LOST, until_s=INJECT_S + duration_s
    )
    notices = tuple((t / 1e6, text) for t, text in ground.camera_notices)
    vision = flight.onboard.vision
    assert vision is not None
    return Flown(result, ground.camera.as_status(), vision.flow_too_late, notices, outcome)


def refused_only(refused: FramesRefused, **expected_at_least: int) -> None:
    """``refused`` counts at least the given reasons and nothing else."""
    for name, count in dataclasses.asdict(refused).items():
        if name in expected_at_least:
            assert count >= expected_at_least[name], (name, count)
        else:
            assert count == 0, (name, count)


def test_a_clean_hover_refuses_no_frame_and_says_nothing() -> None:
    clean = fly(None)
    refused_only(clean.refused)
    assert clean.notices == ()
    assert clean.outcome.detected_s is None and clean.outcome.modes_after == ()


@pytest.mark.parametrize(
    ("kind", "reason", "per_second"),
    [
        ("camera_duplicate", "duplicate", 25),  # every frame sent twice: the second copy dropped
        ("camera_reorder", "out_of_order", 12),  # swapped in twos: the older of each two dropped
        ("camera_corrupt", "corrupt", 12),  # every other frame damaged
    ],
)
def test_frames_the_ground_drops_are_ridden_through(kind: str, reason: str, per_second: int) -> None:
    flown = fly(kind)
    o = flown.outcome
    refused_only(flown.refused, **{reason: round(per_second * FAULT_S) - 1})
    # Said by the ground on the first bad frame (the fault's first frame leaves 40 ms later).
    assert flown.notice_after(reason.upper().replace("_", " ")) - INJECT_S <= 0.1
    # The flow went on: the vehicle never lost its estimate.
    assert o.detected_s is None and o.modes_after == ()
    assert o.safe and not o.landed
    assert o.max_height_error_m <= 0.05
    assert flown.drift_m(INJECT_S, FLIGHT_S) <= 0.15


@pytest.mark.parametrize(
    ("kind", "reason", "word"),
    [
        ("camera_freeze", "frozen", "FROZEN"),
        ("camera_black", "dark", "DARK"),
        ("camera_white", "saturated", "SATURATED"),
        ("camera_delay", "late", "LATE"),  # 300 ms more on the video link
    ],
)
def test_no_good_frame_left_the_vehicle_flies_blind_and_resumes(kind: str, reason: str, word: str) -> None:
    flown = fly(kind)
    o = flown.outcome
    # Pairs (10 a second) or frames (25) refused over the fault.
    refused_only(flown.refused, **{reason: round(9 * FAULT_S)})
    # The ground says it on the first pair it refuses (a dark or white image at once, a frozen one
    # on the first pair of two repeats), or on the first late frame (300 ms after it was due).
    assert flown.notice_after(word) - INJECT_S <= 0.4
    # The vehicle: the estimate lost 0.7 s after the last flow (its coasting limit), blind flight.
    assert o.detection_delay_s is not None and o.detection_delay_s <= 1.0, o
    texts = [text for t, text in flown.result.record.status_texts if t >= INJECT_S]
    assert texts == ["estimate lost: level on baro, lands in 5.0 s", "estimate back: HOVER resumed"]
    assert o.modes_after == () and o.safe and not o.landed
    # Level on the barometer: the height kept; the wind carries it off meanwhile, then it flies back.
    assert o.max_height_error_m <= 0.1
    assert o.max_tilt_deg <= 20.0
    assert flown.drift_m(INJECT_S, FLIGHT_S) <= 1.5
    position = flown.result.record.truth_position.at(np.array([INJECT_S, FLIGHT_S]))
    assert np.hypot(*(position[1, :2] - position[0, :2])) <= 0.3


def test_frames_late_within_the_grounds_bound_are_fused_at_their_own_time_or_dropped_onboard() -> None:
    """80 ms more on the video link: under the ground's 0.1 s bound, so it sends their flow; the vehicle
    applies each flow field at its own time on its delayed horizon, and drops those older than the
    horizon (0.15 s), so no flow is ever used as current. Enough are fused to fly on."""
    flown = fly("camera_delay", magnitude=80.0)
    o = flown.outcome
    refused_only(flown.refused)
    assert flown.flow_too_late >= 10  # of the 30 fields of the fault (none on a clean flight)
    assert fly(None).flow_too_late == 0
    assert o.detected_s is None and o.modes_after == () and not o.landed
    assert o.max_height_error_m <= 0.05
    assert flown.drift_m(INJECT_S, FLIGHT_S) <= 0.15


def test_a_frozen_camera_drifts_no_more_than_a_blind_one() -> None:
    """The worst camera fault: a frozen image's zero flow would hold the vehicle "still" while the wind
    carries it away. Refused, it leaves the vehicle as blind as a black camera, and no worse."""
    frozen, black = fly("camera_freeze"), fly("camera_black")
    window = (INJECT_S, INJECT_S + FAULT_S + 1.0)
    assert frozen.drift_m(*window) <= black.drift_m(*window) + 0.05


def test_a_camera_frozen_for_good_lands_the_vehicle_softly() -> None:
    flown = fly("camera_freeze", duration_s=20.0, flight_s=45.0)
    o = flown.outcome
    assert flown.refused.frozen >= 9 * 15
    assert o.detection_delay_s is not None and o.detection_delay_s <= 1.0
    texts = [text for t, text in flown.result.record.status_texts if t >= INJECT_S]
    assert texts[:2] == [
        "estimate lost: level on baro, lands in 5.0 s",
        "EMERGENCY_LAND: state estimate unusable for 5.0 s",
    ]
    assert "EMERGENCY_LAND" in o.modes_after
    assert o.landed and not o.crashed and o.touchdown_mps <= SAFE_TOUCHDOWN_MPS
