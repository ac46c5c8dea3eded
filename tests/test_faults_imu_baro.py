"""IMU and barometer faults flown through in lockstep, each judged against the simulator's truth.

Every flight is the shipped hover scenario (vision estimator, light turbulence) with one fault (or two)
injected at :data:`FAULT_S`, in the hover; ofnav.report.fault_outcome says when the vehicle said so,
what it did and how it came through. Stated outcomes (the limits the flights meet with margin):

- an IMU frozen, saturated or silent: said within 0.25 s, the vehicle flies on the other IMU and
  lands (LAND, then DISARMED) at <= 0.5 m/s, within 0.5 m of where it was;
- the backup IMU failing: said, the vehicle lands on the primary;
- a single spike: rejected at once, the flight goes on, height within 5 cm, tilt below 5 deg;
- a dropout of 0.06 s: said, ridden through, no mode change, height within 5 cm;
- both IMUs failed: EMERGENCY_LAND without attitude sensing, touchdown <= 0.5 m/s, no crash; it
  drifts with the wind (here about 3 m), which is the limit of a vehicle that cannot sense its tilt;
- a barometer step of 3 m: found within 0.15 s, re-referenced, height within 5 cm of truth's;
- a barometer drift of 0.1 m/s: found within 8 s, the height kept within 10 cm on the vision.

A clean 240 s hover says none of this (the sweep's own checks fly it too).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ofnav.flight import Flight, FlightResult
from ofnav.report.fault_outcome import SAFE_TOUCHDOWN_MPS, FaultOutcome, fault_outcome
from ofnav.scenarios.spec import Fault, load_scenario

#: When the faults are injected [s]: 6 s into the hover, 12 s after power-up (the backup IMU's offsets
#: from the primary have been learnt over 10 s by then).
FAULT_S = 12.0
#: What the vehicle's IMU and barometer STATUSTEXTs match (the mode events are separate texts).
IMU_SAYS = r"^IMU \d"
BARO_SAYS = r"^baro "


def fly(duration_s: float, *faults: Fault) -> FlightResult:
    scenario = dataclasses.replace(load_scenario("hover").with_duration(duration_s), faults=faults)
    return Flight(scenario, None, plots=False).run()


def outcome(result: FlightResult, kind: str, says: str) -> FaultOutcome:
    return fault_outcome(result.record, result.metrics, kind, FAULT_S, says)


def horizontal_travel_m(result: FlightResult, from_s: float) -> float:
    """The farthest the vehicle's truth went horizontally from where it was at ``from_s`` [m]."""
    position = result.record.truth_position
    start = position.at(np.array([from_s]))[0, :2]
    after = position.values[position.t_s >= from_s, :2]
    return float(np.max(np.linalg.norm(after - start, axis=1)))


def texts_after(result: FlightResult, from_s: float) -> list[str]:
    return [text for t, text in result.record.status_texts if t >= from_s]


def assert_landed_safely(o: FaultOutcome) -> None:
    assert o.landed, o
    assert not o.crashed, o
    assert o.touchdown_mps <= SAFE_TOUCHDOWN_MPS, o


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "failure", "within_s"),
    [("imu_freeze", "frozen", 0.1), ("imu_saturation", "saturated", 0.25), ("imu_dropout", "silent", 0.12)],
)
def test_a_failed_primary_imu_is_replaced_by_the_backup_and_the_vehicle_lands(
    kind: str, failure: str, within_s: float
) -> None:
    result = fly(FAULT_S + 12.0, Fault(at_s=FAULT_S, kind=kind))
    o = outcome(result, kind, IMU_SAYS)
    assert o.text == f"IMU 0 {failure}: flying on IMU 1"
    assert o.detection_delay_s is not None and o.detection_delay_s <= within_s, o
    assert o.modes_after == ("LAND", "DISARMED"), o
    assert "LAND: IMU redundancy lost" in texts_after(result, FAULT_S)
    assert_landed_safely(o)
    assert o.max_tilt_deg < 5.0, o
    assert horizontal_travel_m(result, FAULT_S) < 0.5


@pytest.mark.slow
def test_a_failed_backup_imu_lands_the_vehicle_on_the_primary() -> None:
    result = fly(FAULT_S + 12.0, Fault(at_s=FAULT_S, kind="imu_freeze", sensor=1))
    o = outcome(result, "imu_freeze", IMU_SAYS)
    assert o.text == "IMU 1 frozen: IMU 0 left"
    assert o.detection_delay_s is not None and o.detection_delay_s <= 0.1, o
    assert o.modes_after == ("LAND", "DISARMED"), o
    assert_landed_safely(o)
    assert horizontal_travel_m(result, FAULT_S) < 0.5


@pytest.mark.slow
def test_a_single_spike_is_rejected_and_the_hover_goes_on() -> None:
    result = fly(FAULT_S + 6.0, Fault(at_s=FAULT_S, kind="imu_spike"))
    o = outcome(result, "imu_spike", IMU_SAYS)
    assert o.text == "IMU 0: spike rejected"
    assert o.detection_delay_s == 0.0, o
    assert o.modes_after == (), o
    assert o.max_height_error_m < 0.05, o
    assert o.max_tilt_deg < 5.0, o
    assert not o.landed


@pytest.mark.slow
def test_a_short_dropout_is_ridden_through() -> None:
    result = fly(FAULT_S + 6.0, Fault(at_s=FAULT_S, kind="imu_dropout", duration_s=0.06))
    o = outcome(result, "imu_dropout", IMU_SAYS)
    # The last sample before it at FAULT_S - 0.02 s, the first after it at FAULT_S + 0.06 s.
    assert o.text == "IMU 0: 0.08 s without samples, rode through"
    assert o.modes_after == (), o
    assert o.max_height_error_m < 0.05, o
    assert not o.landed


@pytest.mark.slow
def test_with_both_imus_failed_the_vehicle_descends_level_on_the_barometer() -> None:
    """The limit: no attitude sensing at all. The controller holds zero torque and flies the descent
    on the barometer, predicted with the thrust's acceleration: here it comes down softly, but it drifts
    with the wind and tilts as the air pushes it, and nothing corrects that."""
    result = fly(
        FAULT_S + 12.0,
        Fault(at_s=FAULT_S, kind="imu_freeze", sensor=0),
        Fault(at_s=FAULT_S, kind="imu_dropout", sensor=1),
    )
    o = outcome(result, "imu_freeze", IMU_SAYS)
    said = texts_after(result, FAULT_S)
    assert said[:4] == [
        "IMU 0 frozen: flying on IMU 1",
        "LAND: IMU redundancy lost",
        "IMU 1 silent: no IMU left",
        "EMERGENCY_LAND: no IMU left: level descent on baro",
    ]
    assert o.modes_after == ("LAND", "EMERGENCY_LAND", "DISARMED"), o
    assert_landed_safely(o)
    assert o.max_tilt_deg < 15.0, o
    assert horizontal_travel_m(result, FAULT_S) < 5.0


@pytest.mark.slow
@pytest.mark.parametrize("step_m", [3.0, -3.0])
def test_a_barometer_step_is_found_and_re_referenced(step_m: float) -> None:
    result = fly(FAULT_S + 8.0, Fault(at_s=FAULT_S, kind="baro_step", magnitude=step_m))
    o = outcome(result, "baro_step", BARO_SAYS)
    assert o.text is not None and o.text.endswith("m: re-referenced"), o
    said_m = float(o.text.split()[2])
    assert abs(said_m - step_m) < 0.3, o.text
    assert o.detection_delay_s is not None and o.detection_delay_s <= 0.15, o
    assert o.modes_after == (), o
    assert o.max_height_error_m < 0.05, o


@pytest.mark.slow
def test_a_barometer_drift_is_found_and_the_height_kept_on_vision() -> None:
    result = fly(FAULT_S + 15.0, Fault(at_s=FAULT_S, kind="baro_drift", magnitude=0.1))
    o = outcome(result, "baro_drift", BARO_SAYS)
    assert o.text is not None and o.text.startswith("baro drifting"), o
    assert math.isclose(float(o.text.split()[2]), 0.1, abs_tol=0.03), o.text
    assert o.detection_delay_s is not None and o.detection_delay_s <= 8.0, o
    assert o.modes_after == (), o
    # By the end the barometer reads 1.5 m high.
    assert o.max_height_error_m < 0.1, o


@pytest.mark.slow
def test_a_clean_hover_says_nothing_of_its_sensors() -> None:
    result = fly(240.0)
    texts = [text for _, text in result.record.status_texts]
    assert not [text for text in texts if text.startswith(("IMU", "baro"))], texts
    assert result.metrics.landing.max_touchdown_vertical_speed_mps <= SAFE_TOUCHDOWN_MPS
