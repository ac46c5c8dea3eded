"""Tests of the vision estimator: the fusion KF, the SFM EKF and the odometer wired together with their
timing, fed as the onboard node will feed them (IMU with the AHRS's attitude, pressure, flow fields),
on synthetic flights with exact truth (bench.vision_flight)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bench.vision_flight import SyntheticFlight, fly
from onboard.estimation.estimate import StateEstimate, TranslationEstimator
from onboard.estimation.vision_estimator import ImuInput, VisionEstimator, VisionParams
from protocol.camera import CameraModel
from protocol.conventions import GRAVITY_MPS2
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import (
    FlowFieldMessage,
    FlowFlags,
    FlowPredictionMessage,
    PredictionMode,
    VisionHealth,
    VisionStateMessage,
)
from sim.analytic_trajectory import DOWN, EAST, NORTH, YAW, AnalyticTrajectory, Sinusoid, SmoothStep

#: On the landing gear until 2 s, a climb to 1.5 m, a 1 m dog-leg north then east and back, turning.
TAKE_OFF_AND_MOVE = AnalyticTrajectory(
    start_ned_m=(0.0, 0.0, -0.08),
    components=(
        SmoothStep(DOWN, -1.42, 2.0, 4.0),
        SmoothStep(NORTH, 1.0, 7.0, 3.0),
        SmoothStep(EAST, 1.0, 10.0, 3.0),
        SmoothStep(NORTH, -1.0, 13.0, 3.0),
        SmoothStep(EAST, -1.0, 16.0, 3.0),
        SmoothStep(YAW, 0.5, 8.0, 6.0),
    ),
)
FLIGHT = SyntheticFlight(TAKE_OFF_AND_MOVE, duration_s=20.0, seed=3, takeoff_s=2.0)
#: A hover in the air with small motions, for the faults.
HOVER = SyntheticFlight(
    AnalyticTrajectory(
        start_ned_m=(0.0, 0.0, -1.5), components=(Sinusoid(NORTH, 0.3, 9.0), Sinusoid(EAST, 0.2, 7.0, 1.0))
    ),
    duration_s=14.0,
    seed=4,
)


def rms(values: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.asarray(values) ** 2, axis=0))


def test_it_is_the_translation_estimator_the_controller_reads() -> None:
    estimator = VisionEstimator()
    assert isinstance(estimator.name, str) and callable(estimator.fill)
    _: TranslationEstimator = estimator
    estimate = StateEstimate()
    estimator.fill(estimate, 0)
    assert estimate.source == "vision" and not estimate.healthy
    record = fly(replace(FLIGHT, duration_s=8.0))
    estimator = record.estimator
    estimate = StateEstimate()
    estimator.fill(estimate, 8_000_000)
    assert estimate.healthy and estimate.has_velocity and estimate.has_height and estimate.has_position
    assert estimate.climb_rate_mps == pytest.approx(-estimate.velocity_ned_mps[2])


def test_take_off_from_the_ground_and_fly_on_vision() -> None:
    record = fly(FLIGHT)
    assert np.all(record.healthy)
    # The estimate the controller reads, at the latest IMU sample, against the truth.
    assert np.all(rms(record.velocity_error_W) < 0.03)
    assert rms(record.height_error) < 0.05
    assert np.max(np.linalg.norm(record.position_error_flow, axis=1)) < 0.1
    assert np.max(np.linalg.norm(record.position_error_ekf, axis=1)) < 0.1
    e = record.estimator
    assert e.flow_too_late == 0 and e.flow_bad == 0 and e.ekf.flow_vectors_gated == 0


def test_a_late_flow_field_is_applied_at_its_own_time() -> None:
    """The same flight with the flow fields arriving 0 and 80 ms after their newer frame gives the same
    EKF, to rounding: each is applied at the middle of its frame interval. One arriving after the
    EKF's horizon has passed that time is dropped and counted."""
    on_time = fly(replace(FLIGHT, flow_latency_s=0.0, duration_s=10.0))
    late = fly(replace(FLIGHT, flow_latency_s=0.08, duration_s=10.0))
    np.testing.assert_allclose(late.x, on_time.x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=1e-9, atol=1e-15)
    last = late.estimator.ekf.last_flow
    assert last is not None, "ten seconds of flight updated on the flow"
    # Frames every 40 ms, so the middle of an 80 or 120 ms interval is on the 20 ms grid, 40 or 60 ms
    # before the newer frame, and the newer frame is the one the 100 ms flow tick found.
    newer_frame_us = last.time_us + np.array([40_000, 60_000])
    assert np.any(newer_frame_us % 40_000 == 0)
    assert late.estimator.flow_too_late == 0
    too_late = fly(replace(FLIGHT, flow_latency_s=0.2, duration_s=10.0))
    e = too_late.estimator
    assert e.flow_too_late == e.flow_fields > 50
    assert e.ekf.flow_updates == 0


def test_losing_the_flow_makes_the_estimate_unhealthy_and_coasting() -> None:
    """No flow field from 6 s to 9 s (the camera covered): healthy until 0.7 s after the middle of the
    last field's interval (which arrived 50 ms after its newer frame), coasting on the IMU meanwhile,
    healthy again once the flow is back: the first fields after the gap disagree with the coasted
    velocity and are gated until the gate gives way (``flow_reject_timeout_s``, 0.25 s)."""
    record = fly(replace(HOVER, flow_gaps_s=((6.0, 9.0),)), record_every=1)
    now_s = record.now_us / 1e6
    unhealthy = now_s[~record.healthy]
    # The last field before the gap: newer frame at 5.96 s or earlier, its middle about 40-60 ms
    # before: unhealthy from about 6.6 s, until the first field after 9 s reaches the EKF's horizon.
    assert 6.55 < unhealthy.min() < 6.75
    assert 9.0 < unhealthy.max() < 9.6
    assert np.all(record.healthy[now_s > 9.5])
    in_gap = (now_s > 6.2) & (now_s < 9.0)
    # Coasting: the velocity drifts on the IMU as the AHRS's tilt error moves (by 1.2 deg in this gap,
    # 0.2 m/s^2 of gravity), and its covariance grows with it, not quite as fast (the NEES of 3 dof is
    # about 5 here: SfmEkfParams.tilt_random_walk_per_accel is a compromise, see its description).
    assert np.all(np.isfinite(record.velocity_error_W[in_gap]))
    assert np.max(np.abs(record.velocity_error_W[in_gap])) < 0.6
    assert np.mean(record.nees(slice(0, 3))[in_gap]) < 7.0
    assert np.max(np.abs(record.velocity_error_W[now_s > 10.0])) < 0.05


def test_missing_and_outlier_vectors_are_left_out() -> None:
    clean = fly(HOVER)
    faulty = fly(replace(HOVER, dropout_probability=0.3, outlier_probability=0.05, outlier_px=8.0))
    e = faulty.estimator
    assert e.ekf.flow_vectors_gated > 10
    assert e.flow_vectors_used < 0.7 * clean.estimator.flow_vectors_used
    assert np.all(faulty.healthy)
    assert np.all(rms(faulty.velocity_error_W) < 0.03)
    # Started in the air, the height is only as good as the barometer's reference (one sample,
    # 0.1 m): compare with the same flight's clean flow.
    assert rms(faulty.height_error) < rms(clean.height_error) + 0.02


def test_the_position_source_is_a_parameter() -> None:
    params = VisionParams(position_source="ekf")
    record = fly(replace(HOVER, duration_s=4.0), params)
    estimator = record.estimator
    estimate = StateEstimate()
    estimator.fill(estimate, 4_000_000)
    np.testing.assert_allclose(estimate.position_ne_m, estimator.position_ne_m("ekf"), atol=1e-3)
    with pytest.raises(ValueError, match="position_source"):
        VisionParams(position_source="gps")  # type: ignore[arg-type]  # not a source: the error under test


def flow_field(time_us: int = 2_100_000, time_prev_us: int = 2_000_000) -> FlowFieldMessage:
    """A flow field at the region centres, the first vector flagged LOW_TEXTURE (and NaN)."""
    return FlowFieldMessage(
        time_us=time_us,
        time_prev_us=time_prev_us,
        seq=7,
        positions_px=CameraModel().region_centres_xy(),
        flow_pxps=np.column_stack([np.arange(9.0), [np.nan] + [1.0] * 8]),
        quality=np.full(9, 255),
        flags=np.array([FlowFlags.LOW_TEXTURE] + [FlowFlags.VALID] * 8),
        search_radius_px=np.full(9, 3),
        prediction_mode=PredictionMode.FULL,
    )


def over_the_wire(codec: MavlinkCodec, message: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """``message`` encoded and decoded again."""
    decoded = codec.decode(codec.encode(message))
    assert decoded is not None, f"{message.get_type()} does not decode"
    return decoded


def test_the_estimator_s_prediction_and_state_go_through_mavlink() -> None:
    codec = MavlinkCodec(1, 1)
    field = flow_field()
    assert field.mid_time_us == 2_050_000 and field.interval_s == pytest.approx(0.1)
    fresh = VisionEstimator()
    assert not fresh.on_flow(field) and fresh.flow_before_init == 1
    record = fly(replace(HOVER, duration_s=3.0))
    estimator = record.estimator
    prediction = estimator.prediction()
    assert prediction is not None and prediction.valid and prediction.depth_m.shape == (9,)
    decoded = FlowPredictionMessage.from_message(over_the_wire(codec, prediction.to_message()))
    assert decoded.valid
    np.testing.assert_allclose(decoded.depth_m, prediction.depth_m, rtol=1e-6)
    state = estimator.vision_state(3_000_000)
    assert state is not None
    decoded_state = VisionStateMessage.from_message(over_the_wire(codec, state.to_message()))
    assert decoded_state.vectors_used == 9
    assert decoded_state.health & VisionHealth.FLOW_OK
    assert not decoded_state.health & VisionHealth.UNHEALTHY
    assert decoded_state.height_m == pytest.approx(1.5, abs=0.1)


def test_bad_input_is_counted_and_dropped() -> None:
    estimator = VisionEstimator()
    level = np.eye(3)
    at_rest = np.array([0.0, 0.0, -GRAVITY_MPS2])
    assert estimator.on_imu(ImuInput(0, at_rest, np.zeros(3), level))
    assert not estimator.on_imu(ImuInput(0, at_rest, np.zeros(3), level))  # not later
    assert not estimator.on_imu(ImuInput(20_000, np.array([np.nan, 0.0, 0.0]), np.zeros(3), level))
    assert not estimator.on_imu(ImuInput(20_000, at_rest, np.zeros(2), level))
    assert estimator.imu_rejected == 3
    field = flow_field(100_000, 20_000)
    assert not estimator.on_flow(field) and estimator.flow_before_init == 1
    estimator.on_ground(20_000)
    # What the message's checks catch the node counts here (onboard.node); the estimator's own limit:
    assert not estimator.on_flow(flow_field(700_000, 100_000))  # a 0.6 s interval
    estimator.on_bad_flow()
    assert estimator.flow_bad == 2 and estimator.flow_fields == 3
    assert not estimator.on_pressure(20_000, float("nan"))
    assert not estimator.on_pressure(20_000, -3.0)
    assert estimator.baro_rejected == 2
    estimate = StateEstimate()
    estimator.fill(estimate, 20_000)
    assert estimate.healthy  # standing on the ground: the velocity is known
    assert estimate.height_m == pytest.approx(estimator.params.resting_height_m, abs=1e-6)
    with pytest.raises(ValueError, match="history_s"):
        VisionParams(history_s=0.1)
