"""Tests of the visual odometer (paper section 5.2) on closed loops flown on the simulator's truth."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.estimation.odometer import OdometerParams, VisualOdometer
from protocol.camera import CENTRE_REGION, CameraModel, rotational_flow_matrices
from sim import truth_flow
from sim.analytic_trajectory import EAST, NORTH, YAW, AnalyticTrajectory, Sinusoid, SmoothStep
from sim.state import VehicleState

CAMERA = CameraModel()
CENTRE_XY = CAMERA.region_centres_xy()[CENTRE_REGION : CENTRE_REGION + 1]
#: A 3 m square, north, east, south, west, at 1.5 m with the heading swinging 30 deg either way.
LOOP = AnalyticTrajectory(
    start_ned_m=(0.0, 0.0, -1.5),
    components=(
        SmoothStep(NORTH, 3.0, 1.0, 5.0),
        SmoothStep(EAST, 3.0, 6.0, 5.0),
        SmoothStep(NORTH, -3.0, 11.0, 5.0),
        SmoothStep(EAST, -3.0, 16.0, 5.0),
        Sinusoid(YAW, 0.5, 11.0),
    ),
)
END_S = 22.0


def translational_centre_flow(
    older: tuple[int, VehicleState], newer: tuple[int, VehicleState]
) -> tuple[np.ndarray, np.ndarray]:
    """The flow (2,) [px/s] of the ground seen at the image centre of the older frame (each frame: its
    time [us] and the true state), with the rotational flow of eq. 14 at the point's position in the
    middle of the interval taken out (as the fusion KF does), and that position (2,) [px]."""
    (t0, s0), (t1, s1) = older, newer
    interval_s = (t1 - t0) / 1e6
    xy1, flow = truth_flow.frame_flow(
        CAMERA, (s0.R_WB, s0.position_W), (s1.R_WB, s1.position_W), CENTRE_XY, interval_s
    )
    xy_mid = xy1 - 0.5 * interval_s * flow
    omega_C = CAMERA.R_BC.T @ LOOP.state((t0 + t1) / 2e6).omega_B
    return (flow - rotational_flow_matrices(xy_mid, CAMERA.beta) @ omega_C)[0], xy_mid


def fly_loop(
    centre_missing_s: tuple[float, float] | None = None,
) -> tuple[VisualOdometer, list[np.ndarray], list[np.ndarray]]:
    """The loop with the EKF source fed the true velocity at 50 Hz and the flow source the centre
    flow of frames at 25 Hz paired every 0.1 s (intervals of 80 and 120 ms), with the true depth and
    attitude at the middle of each interval. Returns the odometer and the errors of both sources."""
    odometer = VisualOdometer(CAMERA.beta)
    odometer.reset(0)
    frames = [(t, LOOP.state(t / 1e6)) for t in range(0, round(END_S * 1e6) + 1, 40_000)]
    fields = []
    older = frames[0]
    for t_us in range(100_000, round(END_S * 1e6) + 1, 100_000):
        newer = max((f for f in frames if f[0] <= t_us), key=lambda f: f[0])
        fields.append((older, newer))
        older = newer
    errors_flow: list[np.ndarray] = []
    errors_ekf: list[np.ndarray] = []
    t_ekf = 0
    for older, newer in fields:
        mid_us = (older[0] + newer[0]) // 2
        # The EKF source up to the flow field's time, at 50 Hz with the mean velocity of each step.
        for t_next in [*range(t_ekf + 20_000 - t_ekf % 20_000, mid_us, 20_000), mid_us]:
            if t_next > t_ekf:
                odometer.add_velocity(t_next, LOOP.state((t_ekf + t_next) / 2e6).velocity_W)
                t_ekf = t_next
        state = LOOP.state(mid_us / 1e6)
        velocity = None
        if centre_missing_s is None or not centre_missing_s[0] <= mid_us / 1e6 <= centre_missing_s[1]:
            flow, xy_mid = translational_centre_flow(older, newer)
            depth = truth_flow.depths_m(CAMERA, state.R_WB, state.position_W, xy_mid)[0]
            V_C = CAMERA.R_BC.T @ state.R_WB.T @ state.velocity_W
            velocity = odometer.centre_flow_velocity_W(
                flow, depth, state.R_WB @ CAMERA.R_BC, V_C[2], xy_mid[0]
            )
        odometer.add_centre_flow(mid_us, velocity)
        errors_flow.append(odometer.position_ne_m("flow") - state.position_W[:2])
        errors_ekf.append(odometer.position_ne_m("ekf") - state.position_W[:2])
    return odometer, errors_flow, errors_ekf


def test_both_odometers_return_to_zero_after_a_closed_loop() -> None:
    odometer, errors_flow, errors_ekf = fly_loop()
    # 12 m flown; the centre flow, integrated at 10 Hz and converted with the depth, closes to 1 cm.
    assert np.max(np.linalg.norm(errors_flow, axis=1)) < 0.03
    assert np.linalg.norm(odometer.position_ne_m("flow")) < 0.01
    assert np.max(np.linalg.norm(errors_ekf, axis=1)) < 0.01
    assert np.linalg.norm(odometer.position_ne_m("ekf")) < 0.005
    assert odometer.flow_gaps_bridged == 1  # the first flow field only: nothing before it
    assert odometer.flow_samples == len(errors_flow)


def test_a_missing_centre_vector_is_bridged_with_the_ekf_velocity() -> None:
    odometer, errors_flow, _ = fly_loop(centre_missing_s=(7.0, 8.5))
    # Each missing field, the first one after the gap (nothing to pair with) and the very first.
    assert odometer.flow_gaps_bridged == 15 + 1 + 1
    assert np.max(np.linalg.norm(errors_flow, axis=1)) < 0.03
    assert np.linalg.norm(odometer.position_ne_m("flow")) < 0.015


def test_the_centre_flow_gives_the_camera_velocity() -> None:
    """At the image centre eq. 14 is flow = -V_C,xy / (beta Z): a level camera 2 m up moving at 1 m/s
    forward (image top) sees the ground move down the image at 150 px/s."""
    odometer = VisualOdometer(CAMERA.beta)
    R_WC = np.eye(3) @ CAMERA.R_BC  # level, heading north
    velocity = odometer.centre_flow_velocity_W(np.array([0.0, 150.0]), 2.0, R_WC, 0.0)
    np.testing.assert_allclose(velocity, [1.0, 0.0, 0.0], atol=1e-12)


def test_bad_input() -> None:
    odometer = VisualOdometer(CAMERA.beta)
    odometer.reset(1_000_000, (1.0, 2.0))
    np.testing.assert_array_equal(odometer.position_ne_m("flow"), [1.0, 2.0])
    with pytest.raises(ValueError, match="earlier"):
        odometer.add_velocity(0, np.zeros(3))
    with pytest.raises(ValueError, match="earlier"):
        odometer.add_centre_flow(0, None)
    with pytest.raises(ValueError, match="unknown odometer source"):
        odometer.position_ne_m("gps")
    # A non-finite velocity counts as a missing centre vector.
    odometer.add_velocity(1_100_000, np.array([1.0, 0.0, 0.0]))
    odometer.add_centre_flow(1_100_000, np.array([np.nan, 0.0, 0.0]))
    np.testing.assert_allclose(odometer.position_ne_m("flow"), [1.1, 2.0])
    with pytest.raises(ValueError, match="max_flow_gap_s"):
        OdometerParams(max_flow_gap_s=0.0)
    with pytest.raises(ValueError, match="beta"):
        VisualOdometer(-1.0)
