"""The sensor monitors alone, on synthetic samples: each finds its fault, and none cries wolf over a
long clean stream with the simulated parts' noise (onboard.health, the barometer step of
onboard.estimation.baro_height, the failsafes of the mode machine, SYS_STATUS's bits)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.estimation.baro_height import BaroHeightFilter
from onboard.estimation.estimate import StateEstimate
from onboard.health.baro_drift import BaroDriftMonitor
from onboard.health.imu_alignment import ImuAlignment
from onboard.health.imu_monitor import ImuFailure, ImuMonitor, SampleVerdict
from onboard.health.imu_selector import ImuEventKind, ImuSelector
from onboard.mavlink.status import IMU2_BITS, IMU_BITS, SensorHealth, sys_status
from onboard.modes.commands import Arm, Takeoff
from onboard.modes.events import ModeEventKind
from onboard.modes.machine import ModeMachine, VehicleInputs
from protocol.flight_modes import FlightMode
from protocol.geometry.atmosphere import pressure_hpa
from sim.sensors import ImuParams
from tests.test_mavlink_telemetry import ALL_WELL

PERIOD_US = 20_000  # 50 Hz
ACCEL_STD = ImuParams().accel_noise_std_mps2
GYRO_STD = ImuParams().gyro_noise_std_radps


def imu_stream(seconds: float, seed: int = 0) -> list[tuple[int, tuple[float, ...], tuple[float, ...]]]:
    """A hovering vehicle that sways: a slow sinusoidal tilt and rate (0.3 rad/s), the specific force
    of a hover plus 2 m/s^2 of manoeuvre, and the simulated IMU's white noise, as float32 on the wire."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds * 50)) * PERIOD_US / 1e6
    accel = np.stack([2.0 * np.sin(0.7 * t), 2.0 * np.cos(0.5 * t), -9.81 + 1.0 * np.sin(1.3 * t)], axis=1)
    gyro = np.stack([0.3 * np.sin(1.1 * t), 0.3 * np.cos(0.9 * t), 0.1 * np.sin(0.3 * t)], axis=1)
    accel = (accel + ACCEL_STD * rng.standard_normal(accel.shape)).astype(np.float32)
    gyro = (gyro + GYRO_STD * rng.standard_normal(gyro.shape)).astype(np.float32)
    return [
        (k * PERIOD_US, tuple(a.tolist()), tuple(g.tolist()))
        for k, (a, g) in enumerate(zip(accel, gyro, strict=True))
    ]


# ------------------------------------------------------------------------------------ IMU monitor


def warmed_up(seconds: float = 2.0, samples: int = 50) -> tuple[ImuMonitor, list]:
    """A monitor that has judged the first ``samples`` of a clean stream of ``seconds``, and the stream."""
    monitor = ImuMonitor()
    stream = imu_stream(seconds)
    for t, a, g in stream[:samples]:
        assert monitor.check(t, a, g) is SampleVerdict.USE
    return monitor, stream


def test_a_long_clean_imu_stream_uses_every_sample() -> None:
    monitor = ImuMonitor()
    verdicts = {monitor.check(t, a, g) for t, a, g in imu_stream(300.0)}
    assert verdicts == {SampleVerdict.USE}
    assert monitor.healthy and monitor.spikes == monitor.repeats == monitor.gaps == 0


def test_a_frozen_imu_is_not_used_and_fails_on_the_fifth_identical_sample() -> None:
    monitor, stream = warmed_up(2.0, 50)
    _, a, g = stream[49]
    verdicts = [monitor.check(t, a, g) for t, _, _ in stream[50:55]]
    assert verdicts == [SampleVerdict.REPEATED] * 3 + [SampleVerdict.FAILED] * 2
    assert monitor.failure is ImuFailure.FROZEN
    assert monitor.failed_us == stream[53][0]  # the fifth identical sample: the 49th and four repeats


def test_a_clipped_axis_fails_the_imu_after_ten_samples() -> None:
    monitor, stream = warmed_up(2.0, 50)
    verdicts = [monitor.check(t, (a[0], a[1], max(a[2], -8.0)), g) for t, a, g in stream[50:60]]
    assert verdicts[:9] == [SampleVerdict.USE] * 9
    assert verdicts[9] is SampleVerdict.FAILED
    assert monitor.failure is ImuFailure.SATURATED


def test_readings_at_full_scale_are_not_used_and_fail_the_imu_when_they_last() -> None:
    monitor, stream = warmed_up(2.0, 50)
    full = monitor.params.gyro_full_scale_radps
    verdicts = [
        monitor.check(t, a, (full + k * 1e-3, g[1], g[2])) for k, (t, a, g) in enumerate(stream[50:60])
    ]
    assert verdicts[:9] == [SampleVerdict.AT_RANGE] * 9
    assert verdicts[9] is SampleVerdict.FAILED and monitor.failure is ImuFailure.SATURATED


def test_a_single_spike_is_rejected_and_the_next_sample_used() -> None:
    monitor, stream = warmed_up(2.0, 50)
    t, a, g = stream[50]
    assert monitor.check(t, tuple(x + 50.0 for x in a), tuple(x + 11.0 for x in g)) is SampleVerdict.SPIKE
    t, a, g = stream[51]
    assert monitor.check(t, a, g) is SampleVerdict.USE
    assert monitor.healthy and monitor.spikes == 1


def test_a_gyro_spike_alone_is_rejected() -> None:
    monitor, stream = warmed_up(1.0, 20)
    t, a, g = stream[20]
    assert monitor.check(t, a, (g[0] + 6.0, g[1], g[2])) is SampleVerdict.SPIKE


def test_spikes_that_last_fail_the_imu() -> None:
    monitor, stream = warmed_up(2.0, 50)
    verdicts = [monitor.check(t, (a[0] + 30.0, a[1], a[2]), g) for t, a, g in stream[50:53]]
    assert verdicts == [SampleVerdict.SPIKE, SampleVerdict.SPIKE, SampleVerdict.FAILED]
    assert monitor.failure is ImuFailure.SPIKING


def test_a_short_gap_rides_through_and_a_long_one_fails_the_imu() -> None:
    monitor, stream = warmed_up(3.0, 50)
    # Samples 50-52 missing: 0.08 s from sample 49 to sample 53.
    assert not monitor.check_gap(stream[52][0])
    t, a, g = stream[53]
    assert monitor.check(t, a, g) is SampleVerdict.USE
    assert monitor.gaps == 1 and math.isclose(monitor.last_gap_s, 0.08)
    # Then silent: a failure 0.1 s after the last sample, not before.
    assert not monitor.check_gap(t + 100_000)
    assert monitor.check_gap(t + 100_001)
    assert monitor.failure is ImuFailure.SILENT
    t, a, g = stream[60]
    assert monitor.check(t, a, g) is SampleVerdict.FAILED  # latched: it does not come back


# ----------------------------------------------------------------------- IMU selector and alignment


def feed(selector: ImuSelector, t: int, a: tuple[float, ...], g: tuple[float, ...], offset: float) -> list:
    """IMU 0's sample and IMU 1's (biased by ``offset`` on every axis), as the vehicle sends them."""
    mag = (0.3, 0.0, 0.35)
    used0 = selector.on_sample(0, t, a, g, mag)
    b = tuple(x + offset for x in a)
    h = tuple(x + offset for x in g)
    used1 = selector.on_sample(1, t, b, h, tuple(x + offset for x in mag))
    return [used0, used1]


def test_the_selector_flies_on_the_primary_and_switches_to_the_aligned_backup() -> None:
    selector = ImuSelector(2)
    stream = imu_stream(15.0)
    for t, a, g in stream[:600]:
        used0, used1 = feed(selector, t, a, g, 0.01)
        assert used0 is not None and used1 is None
    assert selector.take_events() == []
    _, a_frozen, g_frozen = stream[599]
    for t, a, g in stream[600:604]:
        selector.on_sample(0, t, a_frozen, g_frozen, (0.3, 0.0, 0.35))
        used = selector.on_sample(
            1, t, tuple(x + 0.01 for x in a), tuple(x + 0.01 for x in g), (0.31, 0.01, 0.36)
        )
    events = selector.take_events()
    assert [(e.kind, e.sensor, e.failure, e.active, e.aligned) for e in events] == [
        (ImuEventKind.SWITCHED, 0, ImuFailure.FROZEN, 1, True)
    ]
    assert events[0].text == "IMU 0 frozen: flying on IMU 1"
    # IMU 1's samples now flown, with the learnt offset taken off: IMU 0's biases go on.
    assert used is not None
    t, a, g = stream[603]
    np.testing.assert_allclose(used[0:3], a, atol=1e-6)
    np.testing.assert_allclose(used[3:6], g, atol=1e-6)


def test_the_selector_says_when_no_imu_is_left() -> None:
    selector = ImuSelector(2)
    stream = imu_stream(2.0)
    for t, a, g in stream[:50]:
        feed(selector, t, a, g, 0.0)
    # Both silent at once: ridden through for 0.5 s (a stalled process as likely as two failed sensors).
    selector.check_gaps(stream[49][0] + 500_000)
    assert selector.take_events() == [] and selector.active == 0
    selector.check_gaps(stream[49][0] + 500_001)
    events = selector.take_events()
    assert [e.kind for e in events] == [ImuEventKind.SWITCHED, ImuEventKind.ALL_FAILED]
    assert not events[0].aligned  # 1 s of pairs: too few to trust the offset
    assert selector.active is None and not selector.any_left and selector.failures == 2
    assert events[1].text == "IMU 1 silent: no IMU left"


def test_a_spike_is_said_at_most_once_a_second() -> None:
    selector = ImuSelector(2)
    stream = imu_stream(3.0)
    for k, (t, a, g) in enumerate(stream):
        spike = 50.0 if k in (50, 60, 110) else 0.0
        selector.on_sample(0, t, tuple(x + spike for x in a), g, (0.3, 0.0, 0.35))
    events = selector.take_events()
    assert [(e.kind, e.time_us) for e in events] == [
        (ImuEventKind.SPIKE_REJECTED, stream[50][0]),
        (ImuEventKind.SPIKE_REJECTED, stream[110][0]),
    ]


def test_samples_of_an_unknown_imu_are_counted_and_dropped() -> None:
    selector = ImuSelector(2)
    assert selector.on_sample(2, 0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), (0.3, 0.0, 0.35)) is None
    assert selector.unknown_sensor == 1 and not selector.monitors


def test_the_alignment_switches_with_an_offset_from_before_the_failure() -> None:
    alignment = ImuAlignment(time_constant_s=10.0, holdoff_s=0.5)
    for k in range(600):
        alignment.learn(k * PERIOD_US, (1.1,), (1.0,))
    # A failing primary read 1 too low for its last 0.2 s before it was found: not learnt into the
    # offset used.
    for k in range(600, 610):
        alignment.learn(k * PERIOD_US, (1.1,), (0.0,))
    offset = alignment.offset_at_switch(610 * PERIOD_US)
    assert offset is not None and math.isclose(offset[0], 0.1, abs_tol=1e-9)


def test_the_alignment_is_not_used_before_it_has_averaged_long_enough() -> None:
    alignment = ImuAlignment(time_constant_s=10.0)
    for k in range(400):
        alignment.learn(k * PERIOD_US, (1.1,), (1.0,))
    assert not alignment.ready and alignment.offset_at_switch(400 * PERIOD_US) is None


# ------------------------------------------------------------------------------------- barometer


def baro_hover(
    seconds: float, step_at_s: float = math.inf, step_m: float = 0.0, seed: int = 0
) -> BaroHeightFilter:
    """The height filter over a hover at 1.5 m: accelerometer noise, the MS5611's 0.012 hPa noise, and
    a step of ``step_m`` in the barometer's height from ``step_at_s``."""
    rng = np.random.default_rng(seed)
    f = BaroHeightFilter()
    f.set_reference(float(pressure_hpa(41.5)), height_m=1.5)
    for k in range(1, round(seconds * 50)):
        t_us = k * PERIOD_US
        f.predict(t_us, 0.05 * rng.standard_normal())
        height = 1.5 + (step_m if t_us >= step_at_s * 1e6 else 0.0)
        f.update_pressure(t_us, float(pressure_hpa(40.0 + height)) + 0.012 * float(rng.standard_normal()))
    return f


def test_a_long_clean_barometer_finds_no_step() -> None:
    f = baro_hover(300.0)
    assert f.steps_detected == 0


@pytest.mark.parametrize("step_m", [3.0, -1.0])
def test_a_barometer_step_is_found_in_five_samples_and_the_height_kept(step_m: float) -> None:
    f = baro_hover(10.0, step_at_s=5.0, step_m=step_m)
    assert f.steps_detected == 1
    assert math.isclose(f.last_step_m, step_m, abs_tol=0.1)
    assert abs(f.height_m - 1.5) < 0.1
    assert f.outliers_forced == 0


def test_a_step_within_the_gate_is_followed_as_height() -> None:
    """The limit: a step smaller than the innovation gate looks like height; the filter follows it."""
    f = baro_hover(10.0, step_at_s=5.0, step_m=0.3)
    assert f.steps_detected == 0
    assert abs(f.height_m - 1.8) < 0.1


def baro_error_stream(seconds: float, drift_mps: float, seed: int = 0) -> list[tuple[int, float]]:
    """b_baro as the vision estimator estimates it, twice a second: weather drift (Gauss-Markov,
    0.3 m, 300 s), the estimate's 0.03 m noise, and a fault's drift from the start."""
    rng = np.random.default_rng(seed)
    phi = math.exp(-0.5 / 300.0)
    weather = 0.3 * rng.standard_normal()
    out = []
    for k in range(round(seconds * 2)):
        weather = phi * weather + 0.3 * math.sqrt(1 - phi**2) * rng.standard_normal()
        out.append((k * 500_000, weather + drift_mps * k * 0.5 + 0.03 * rng.standard_normal()))
    return out


def test_weather_alone_is_no_drift() -> None:
    for seed in range(5):
        monitor = BaroDriftMonitor()
        for t_us, error_m in baro_error_stream(1800.0, 0.0, seed):
            monitor.update(t_us, error_m * 0.5, observed=True)  # within its 0.3 m std
        assert not monitor.drifting, seed


@pytest.mark.parametrize(("rate_mps", "within_s"), [(0.1, 6.0), (0.05, 11.0), (-0.2, 3.0)])
def test_a_drift_is_found_within_its_time(rate_mps: float, within_s: float) -> None:
    monitor = BaroDriftMonitor()
    for t_us, error_m in baro_error_stream(60.0, rate_mps):
        if monitor.update(t_us, error_m, observed=True):
            break
    assert monitor.drifting and monitor.detected_us is not None
    assert monitor.detected_us <= within_s * 1e6
    assert math.isclose(monitor.rate_mps, rate_mps, rel_tol=0.3)


def test_a_drift_is_not_judged_while_the_flow_does_not_observe_it() -> None:
    monitor = BaroDriftMonitor()
    for t_us, error_m in baro_error_stream(60.0, 0.1):
        monitor.update(t_us, error_m, observed=False)
    assert not monitor.drifting


# ------------------------------------------------------------------------------- the failsafes


def inputs(now_us: int, failures: int = 0, left: bool = True, landed: bool = False) -> VehicleInputs:
    estimate = StateEstimate(
        time_us=now_us,
        velocity_ned_mps=np.zeros(3),
        height_m=1.5,
        climb_rate_mps=0.0,
        position_ne_m=np.zeros(2),
        healthy=True,
    )
    return VehicleInputs(now_us, estimate, 1.5, 0.0, landed, 0.0, imu_failures=failures, imu_left=left)


def airborne_machine() -> ModeMachine:
    machine = ModeMachine()
    machine.handle(Arm(), inputs(0, landed=True))
    assert machine.handle(Takeoff(1.5), inputs(20_000, landed=True)).accepted
    machine.step(inputs(40_000))
    return machine


def test_an_imu_failure_lands_the_vehicle_and_a_second_one_descends_without_imu() -> None:
    machine = airborne_machine()
    output = machine.step(inputs(60_000, failures=1))
    assert machine.mode is FlightMode.LAND
    assert [e.kind for e in output.events] == [ModeEventKind.IMU_REDUNDANCY_LOST]
    assert output.events[0].text == "LAND: IMU redundancy lost"
    assert machine.step(inputs(80_000, failures=1)).events == []  # said once
    output = machine.step(inputs(100_000, failures=2, left=False))
    assert output.mode is FlightMode.EMERGENCY_LAND
    assert [e.kind for e in output.events] == [ModeEventKind.IMUS_LOST]
    assert output.flight_estimate == "baro_inertial"


def test_an_imu_failure_on_the_ground_changes_no_mode() -> None:
    machine = ModeMachine()
    assert machine.step(inputs(0, failures=1, landed=True)).events == []
    assert machine.mode is FlightMode.DISARMED


# -------------------------------------------------------------------------------------- SYS_STATUS


def health(**changes: bool) -> SensorHealth:
    return dataclasses.replace(ALL_WELL, **changes)


def test_sys_status_reports_each_imu_present_and_healthy() -> None:
    both = sys_status(health(imu2_present=True, imu2_ok=True))
    assert both.onboard_control_sensors_present & IMU2_BITS == IMU2_BITS
    assert both.onboard_control_sensors_health & (IMU_BITS | IMU2_BITS) == IMU_BITS | IMU2_BITS
    primary_failed = sys_status(health(imu_ok=False, imu2_present=True, imu2_ok=True))
    assert primary_failed.onboard_control_sensors_health & (IMU_BITS | IMU2_BITS) == IMU2_BITS
    one_imu = sys_status(health())
    assert one_imu.onboard_control_sensors_present & IMU2_BITS == 0
