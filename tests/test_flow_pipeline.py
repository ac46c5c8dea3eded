"""The stateful optic flow: prediction modes (eq. 1, 14), the per-vector Kalman filter (eq. 12), the
flow field message, the frame pairing at 10 Hz and the flow stage's handling of bad input.

Stated figures:
- the vector Kalman filter on a constant flow measured with 3 px/s noise: the filtered error's rms
  below half the raw one's after 20 steps; an injected 300 px/s outlier is gated and the state moves
  by less than 1 px/s;
- eq. 14 prediction for a known V, Omega and depths: within 0.3 px of the true displacement;
- 25 Hz frames give pairs of 120 and 80 ms alternately, 10 Hz exactly on average.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import pytest

from ground.flow import PredictiveFlow
from ground.flow.prediction import PredictionParams, predict_search_centres
from ground.flow.vector_kf import VectorKalmanFilter, VectorKalmanParams
from ground.flow_stage import FlowStage, FramePairSelector
from protocol.camera import N_REGIONS
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import FlowFieldMessage, FlowFlags, FlowPredictionMessage, PredictionMode
from protocol.video import VideoFrame
from tests.flow_scenes import CAMERA, POINTS, grass, render_pair

if TYPE_CHECKING:
    from ofnav.flight import Flight, FlightResult


def test_the_vector_kf_reduces_noise_on_a_constant_flow() -> None:
    rng = np.random.default_rng(2)
    kf = VectorKalmanFilter(1, VectorKalmanParams(process_noise_pxps_per_sqrt_s=2.0))
    truth = np.array([[40.0, -25.0]])
    R = np.eye(2)[None] * 3.0**2
    raw: list[np.ndarray] = []
    filtered: list[np.ndarray] = []
    for k in range(60):
        z = truth + rng.normal(0.0, 3.0, (1, 2))
        accepted, gated = kf.update(k * 100_000, z, R, np.array([True]))
        assert accepted[0] and not gated[0]
        if k >= 20:
            raw.append(z[0] - truth[0])
            filtered.append(kf.x_pxps[0] - truth[0])

    def rms(errors: list[np.ndarray]) -> float:
        return math.sqrt(np.mean(np.sum(np.square(errors), axis=1)))

    assert rms(filtered) < 0.5 * rms(raw)


def test_the_vector_kf_gates_an_outlier_then_follows_a_real_change() -> None:
    kf = VectorKalmanFilter(1, VectorKalmanParams(process_noise_pxps_per_sqrt_s=20.0, restart_after_gated=2))
    R = np.eye(2)[None] * 1.0
    for k in range(10):
        kf.update(k * 100_000, np.array([[10.0, 5.0]]), R, np.array([True]))
    before = kf.x_pxps.copy()
    accepted, gated = kf.update(1_000_000, np.array([[310.0, 5.0]]), R, np.array([True]))
    assert gated[0] and not accepted[0]
    assert kf.nis[0] > kf.params.gate_nis
    assert np.linalg.norm(kf.x_pxps - before) < 1.0
    # The same jump again: a real change of the flow, followed.
    accepted, gated = kf.update(1_100_000, np.array([[310.0, 5.0]]), R, np.array([True]))
    assert accepted[0] and not gated[0]
    np.testing.assert_allclose(kf.x_pxps[0], [310.0, 5.0])


def test_the_vector_kf_takes_the_known_change_of_rotational_flow() -> None:
    kf = VectorKalmanFilter(1, VectorKalmanParams(process_noise_pxps_per_sqrt_s=5.0))
    R = np.eye(2)[None] * 1.0
    kf.update(0, np.array([[0.0, 0.0]]), R, np.array([True]))
    # The rates changed by +200 px/s of rotational flow: with it as input, no gate.
    accepted, gated = kf.update(
        100_000, np.array([[200.0, 0.0]]), R, np.array([True]), np.array([[200.0, 0.0]])
    )
    assert accepted[0] and not gated[0]


def prediction(
    time_us: int,
    valid: bool = True,
    velocity: tuple[float, float, float] = (0.3, -0.2, 0.05),
    depth: float = 1.5,
) -> FlowPredictionMessage:
    """The vehicle's prediction at ``time_us``: its velocity [m/s] and one depth [m] for every region."""
    return FlowPredictionMessage(
        time_us, np.array([0.2, -0.1, 0.5]), np.array(velocity), np.full(N_REGIONS, depth), valid
    )


def test_prediction_modes_fall_back_and_report() -> None:
    params = PredictionParams()
    t0, t1 = 1_000_000, 1_100_000
    assert predict_search_centres(CAMERA, POINTS, None, t0, t1, params).mode is PredictionMode.NONE
    fresh = predict_search_centres(CAMERA, POINTS, prediction(t1), t0, t1, params)
    assert fresh.mode is PredictionMode.FULL and fresh.omega_C_radps is not None
    rates_only = predict_search_centres(CAMERA, POINTS, prediction(t1, valid=False), t0, t1, params)
    assert rates_only.mode is PredictionMode.ROTATION
    np.testing.assert_allclose(rates_only.displacement_px, rates_only.rotational_pxps * 0.1)
    stale = predict_search_centres(CAMERA, POINTS, prediction(t0 - 300_000), t0, t1, params)
    assert stale.mode is PredictionMode.NONE
    # Without its depths the vehicle says valid = 0: the rates alone.
    no_depth = predict_search_centres(CAMERA, POINTS, prediction(t1, False, depth=np.nan), t0, t1, params)
    assert no_depth.mode is PredictionMode.ROTATION


def test_the_eq_14_prediction_matches_the_true_displacement() -> None:
    # Level flight at 1.5 m, body velocity and rates known: eq. 14 times dt against the projection.
    pair = render_pair(
        grass(), velocity_W_mps=(0.4, 0.25, 0.0), rates_B_radps=(0.1, -0.15, 0.3), attitude=(0, 0, 0)
    )
    depths = CAMERA.ground_depths_m(POINTS, CAMERA.R_BC, 1.5)
    p = FlowPredictionMessage(50_000, np.array([0.1, -0.15, 0.3]), np.array([0.4, 0.25, 0.0]), depths, True)
    centres = predict_search_centres(CAMERA, POINTS, p, 0, 100_000, PredictionParams())
    assert centres.mode is PredictionMode.FULL
    assert np.all(np.linalg.norm(centres.displacement_px - pair.truth_px, axis=1) < 0.3)


def test_predictive_flow_uses_the_vehicle_prediction_and_ignores_older_ones() -> None:
    flow = PredictiveFlow(CAMERA, points_xy=POINTS)
    assert flow.on_prediction(prediction(200_000))
    assert not flow.on_prediction(prediction(100_000))
    assert flow.prediction is not None and flow.prediction.time_us == 200_000


def test_the_flow_field_survives_the_wire() -> None:
    ground = grass()
    pair = render_pair(ground, velocity_W_mps=(0.3, 0.2, 0.0))
    flow = PredictiveFlow(CAMERA)
    field = flow.process(pair.prev, 1_000_000, pair.curr, 1_100_000)
    assert field.prediction_mode is PredictionMode.NONE
    assert field.valid.all()
    assert np.all(field.flags & FlowFlags.VALID)
    np.testing.assert_allclose(field.displacement_px, pair.truth_px, atol=0.1)
    codec = MavlinkCodec(255, 190)
    message = codec.decode(codec.encode(field.message(7).to_message()))
    assert message is not None, "the field does not decode"
    decoded = FlowFieldMessage.from_message(message)
    assert (decoded.time_us, decoded.time_prev_us, decoded.seq) == (1_100_000, 1_000_000, 7)
    np.testing.assert_allclose(decoded.positions_px, field.positions_px)
    np.testing.assert_allclose(decoded.flow_pxps, field.flow_pxps, rtol=1e-6)
    np.testing.assert_array_equal(decoded.flags, field.flags)
    assert decoded.prediction_mode is PredictionMode.NONE
    assert field.message(2**32 + 5).seq == 5  # the sequence number wraps


def test_invalid_vectors_are_nan_on_the_wire() -> None:
    flat = np.full((240, 320), 128, dtype=np.uint8)
    field = PredictiveFlow(CAMERA).process(flat, 0, flat, 100_000)
    assert not field.valid.any()
    assert np.all(field.flags & FlowFlags.LOW_TEXTURE)
    message = field.message(0).to_message()
    assert all(math.isnan(v) for v in message.flow_x_pxps)


def frames(times_us: list[int], seqs: list[int] | None = None) -> list[VideoFrame]:
    """Blank frames at ``times_us``, numbered ``seqs`` (by default in order)."""
    pixels = np.zeros((240, 320), dtype=np.uint8)
    numbers = range(len(times_us)) if seqs is None else seqs
    return [VideoFrame(t, s, pixels) for t, s in zip(times_us, numbers, strict=True)]


def test_25_hz_frames_pair_at_10_hz_with_the_exact_intervals() -> None:
    selector = FramePairSelector(10.0, 0.3)
    pairs = [p for f in frames([40_000 * k for k in range(1001)]) if (p := selector.offer(f))]
    intervals = [b.time_us - a.time_us for a, b in pairs]
    assert set(intervals) == {80_000, 120_000}
    assert len(pairs) == 400  # 40 s of frames at 10 Hz
    assert sum(intervals) == 40_000_000
    assert all(pairs[i][1] is pairs[i + 1][0] for i in range(len(pairs) - 1))  # contiguous


def test_late_repeated_and_dropped_frames_are_counted() -> None:
    selector = FramePairSelector(10.0, 0.3)
    stream = frames([0, 40_000, 40_000, 20_000, 160_000, 200_000], seqs=[0, 1, 1, 2, 4, 5])
    pairs = [p for f in stream if (p := selector.offer(f))]
    assert selector.stats.late == 2
    assert selector.stats.dropped == 2  # seq 2 came late; 3 never came
    assert [(a.time_us, b.time_us) for a, b in pairs] == [(0, 160_000), (160_000, 200_000)]


def test_a_video_outage_restarts_the_pairing() -> None:
    selector = FramePairSelector(10.0, 0.3)
    pairs = [p for f in frames([0, 120_000, 1_000_000, 1_040_000, 1_120_000]) if (p := selector.offer(f))]
    assert selector.stats.gaps == 1
    assert [(a.time_us, b.time_us) for a, b in pairs] == [(0, 120_000), (1_000_000, 1_120_000)]


def test_the_stage_counts_bad_frames_and_predictions_and_keeps_going() -> None:
    sent: list[mavlink.MAVLink_message] = []
    stage = FlowStage(camera=CAMERA, publish=sent.append)
    pair = render_pair(grass(), velocity_W_mps=(0.2, 0.0, 0.0))
    stage.on_frame(VideoFrame(0, 0, np.zeros((100, 100), dtype=np.uint8)))
    stage.on_frame(VideoFrame(0, 0, np.zeros((240, 320), dtype=np.float32)))
    bad = mavlink.MAVLink_ofnav_flow_prediction_message(0, [math.nan, 0, 0], [0, 0, 0], [1.0] * 9, 1)
    stage.on_prediction(bad)
    stage.on_frame(VideoFrame(0, 0, pair.prev))
    stage.on_frame(VideoFrame(100_000, 1, pair.curr))  # below the 10 Hz tick
    stage.on_frame(VideoFrame(120_000, 2, pair.curr))
    s = stage.stats
    assert (s.frames_bad, s.predictions_bad, s.fields_published) == (2, 1, 1)
    published = sent[0]
    assert isinstance(published, mavlink.MAVLink_ofnav_flow_field_message) and published.time_prev_usec == 0


@pytest.fixture(scope="module")
def flown() -> tuple[Flight, FlightResult]:
    from ofnav.flight import Flight
    from ofnav.scenarios.spec import load_scenario

    # TEST ONLY truth estimator: the same flight whatever the flow measures.
    scenario = replace(load_scenario("velocity_square"), estimator="truth").with_duration(14.0)
    flight = Flight(scenario, out_dir=None)
    return flight, flight.run()


def test_the_ground_node_sends_the_flow_at_10_hz_over_a_lockstep_run(
    flown: tuple[Flight, FlightResult],
) -> None:
    flight, result = flown
    flow = result.record.flow
    assert flow is not None, "the flight recorded no flow"
    assert len(flow) == pytest.approx(10 * 14, abs=2)
    intervals = flow.time_us - flow.time_prev_us
    assert set(intervals.tolist()) == {80_000, 120_000}
    assert np.all(flow.time_prev_us[1:] == flow.time_us[:-1])
    assert np.all(flow.time_us % 40_000 == 0)  # frame times, not the ground's clock
    assert flight.ground.flow is not None, "the ground measured no flow"
    stage = flight.ground.flow.stats
    assert stage.fields_published == len(flow)
    assert (stage.frames_bad, stage.frames_late, stage.frames_dropped) == (0, 0, 0)
    # No vehicle prediction yet: every field fell back to NONE.
    assert result.metrics.flow is not None
    assert result.metrics.flow.prediction_modes == {"NONE": len(flow)}


def test_the_lockstep_flow_is_accurate_against_truth(flown: tuple[Flight, FlightResult]) -> None:
    _, result = flown
    assert result.metrics.flow is not None and result.metrics.flow.vs_truth is not None
    vs_truth = result.metrics.flow.vs_truth
    assert vs_truth.vectors_compared > 900
    assert vs_truth.median_error_px < 0.1
    assert vs_truth.failure_rate < 0.01
