"""The flight controller against a minimal ideal quadrotor: step responses, wind, limits, equilibrium.

The plant below is written here, independent of sim/: a rigid body (point mass plus attitude dynamics)
whose thrust and torques follow the commands through a 25 ms first-order lag (the rotors), integrated at
500 Hz, with the controller at 50 Hz holding its output for the period, and a flat ground at z = 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from onboard.control.controller import (
    AttitudeSetpoint,
    ControlCommand,
    ControllerParams,
    FlightController,
    MotorsIdle,
    MotorsOff,
    TranslationSetpoint,
)
from onboard.estimation.estimate import StateEstimate
from onboard.modes.commands import Arm, Command, CommandResult, Land, Takeoff
from onboard.modes.land_detector import LandDetector
from onboard.modes.machine import ModeMachine, VehicleInputs
from protocol.conventions import GRAVITY_MPS2, GRAVITY_W
from protocol.flight_modes import FlightMode

PHYSICS_DT_S = 0.002
CONTROL_DT_S = 0.02
STEPS_PER_CONTROL = 10
ROTOR_LAG_S = 0.025


class RigidBodyQuadrotor:
    """Ideal quadrotor: m p'' = m g_W - T R e3 + F_dist, J w' = tau - w x J w, first-order actuator lag."""

    def __init__(self, params: ControllerParams, height_m: float = 0.0) -> None:
        self.mass_kg = params.mass_kg
        self.J = np.array(params.inertia_kgm2)
        self.position_W = np.array([0.0, 0.0, -height_m])
        self.velocity_W = np.zeros(3)
        self.R_WB = np.eye(3)
        self.omega_B = np.zeros(3)
        # Start in equilibrium: in the air the rotors already carry the weight.
        self.thrust_n = params.hover_thrust_n if height_m > 0 else 0.0
        self.torque_B = np.zeros(3)
        self.disturbance_force_W = np.zeros(3)
        self.reports_position = True  # False: a velocity-only estimator (position NaN)

    def estimate(self, time_s: float) -> StateEstimate:
        return StateEstimate(
            time_us=round(time_s * 1e6),
            R_WB=self.R_WB.copy(),
            rates_frd_radps=self.omega_B.copy(),
            velocity_ned_mps=self.velocity_W.copy(),
            height_m=-self.position_W[2],
            climb_rate_mps=-self.velocity_W[2],
            position_ne_m=self.position_W[:2].copy() if self.reports_position else np.full(2, np.nan),
            source="truth",
            healthy=True,
        )

    def step(self, thrust_cmd_n: float, torque_cmd_B: np.ndarray, dt_s: float) -> None:
        blend = dt_s / (ROTOR_LAG_S + dt_s)  # backward-Euler first-order lag
        self.thrust_n += blend * (thrust_cmd_n - self.thrust_n)
        self.torque_B = self.torque_B + blend * (np.asarray(torque_cmd_B) - self.torque_B)

        force_W = self.mass_kg * GRAVITY_W - self.thrust_n * self.R_WB[:, 2] + self.disturbance_force_W
        self.velocity_W = self.velocity_W + force_W / self.mass_kg * dt_s
        self.position_W = self.position_W + self.velocity_W * dt_s
        omega_dot = (self.torque_B - cross(self.omega_B, self.J * self.omega_B)) / self.J
        self.omega_B = self.omega_B + omega_dot * dt_s
        self.R_WB = self.R_WB @ exp_so3(self.omega_B * dt_s)
        if self.position_W[2] >= 0.0 and self.velocity_W[2] >= 0.0:
            # Resting on the flat ground: no sinking, no sliding, no rotating.
            self.position_W[2] = 0.0
            self.velocity_W = np.zeros(3)
            self.omega_B = np.zeros(3)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross is slow on single vectors, and this runs 500 times a second)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def exp_so3(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of a rotation vector [rad]."""
    angle = math.sqrt(float(rotvec @ rotvec))
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = rotvec / angle
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class Flown:
    """The plant's history at every physics step (N samples).

    Attributes:
        t_s: (N,) time [s].
        position_W: (N, 3) position, world NED [m].
        velocity_W: (N, 3) velocity, world NED [m/s].
        R_WB: (N, 3, 3) attitude, body to world.
        tilt_rad: (N,) angle of the body's z axis from the world's [rad].
        euler_rad: (N, 3) (roll, pitch, yaw), aerospace 3-2-1 angles [rad].
    """

    t_s: np.ndarray
    position_W: np.ndarray
    velocity_W: np.ndarray
    R_WB: np.ndarray
    tilt_rad: np.ndarray
    euler_rad: np.ndarray


def fly(
    controller: FlightController,
    plant: RigidBodyQuadrotor,
    setpoint_at: Callable[[float], ControlCommand],
    duration_s: float,
) -> Flown:
    """Run the loop; ``setpoint_at(t)`` gives the command at ``t`` [s]. Returns the plant's history."""
    t_s: list[float] = []
    position_W: list[np.ndarray] = []
    velocity_W: list[np.ndarray] = []
    R_WB: list[np.ndarray] = []
    t = 0.0
    for _ in range(round(duration_s / CONTROL_DT_S)):
        wrench = controller.update(plant.estimate(t), setpoint_at(t), CONTROL_DT_S)
        for _ in range(STEPS_PER_CONTROL):
            plant.step(wrench.thrust_n, wrench.torque_frd_nm, PHYSICS_DT_S)
            t += PHYSICS_DT_S
            t_s.append(t)
            position_W.append(plant.position_W.copy())
            velocity_W.append(plant.velocity_W.copy())
            R_WB.append(plant.R_WB)
    attitudes = np.array(R_WB)
    return Flown(
        t_s=np.array(t_s),
        position_W=np.array(position_W),
        velocity_W=np.array(velocity_W),
        R_WB=attitudes,
        tilt_rad=np.arccos(np.clip(attitudes[:, 2, 2], -1.0, 1.0)),
        euler_rad=Rotation.from_matrix(attitudes).as_euler("ZYX")[:, ::-1],
    )


def step_metrics(t: np.ndarray, response: np.ndarray, target: float, tolerance: float) -> tuple[float, float]:
    """(overshoot as a fraction of the step, time [s] after which |response - target| stays <= tolerance);
    ``t`` and ``response`` (N,)."""
    start = response[0]
    step = target - start
    overshoot = max(0.0, float(np.max((response - target) * np.sign(step)))) / abs(step)
    outside = np.nonzero(np.abs(response - target) > tolerance)[0]
    settle_s = 0.0 if outside.size == 0 else float(t[min(outside[-1] + 1, len(t) - 1)])
    return overshoot, settle_s


def hold(
    height_m: float,
    position_ne_m: np.ndarray | None = None,
    velocity_ne_mps: tuple[float, float] = (0.0, 0.0),
    yaw_rad: float | None = None,
) -> TranslationSetpoint:
    """Hold ``height_m`` [m] at ``position_ne_m`` (2,) [m], or on ``velocity_ne_mps`` [m/s] alone."""
    return TranslationSetpoint(
        position_ne_m=position_ne_m,
        velocity_ne_mps=np.array(velocity_ne_mps),
        height_m=height_m,
        climb_rate_mps=0.0,
        yaw_rad=yaw_rad,
    )


@pytest.fixture
def params() -> ControllerParams:
    return ControllerParams()


def test_hover_wrench_at_equilibrium_is_weight_and_no_torque(params: ControllerParams) -> None:
    # Level, still, exactly at the setpoint: the thrust carries the weight and nothing turns.
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    wrench = controller.update(plant.estimate(0.0), hold(1.0, position_ne_m=np.zeros(2), yaw_rad=0.0), 0.02)
    assert wrench.motors_on
    assert wrench.thrust_n == pytest.approx(params.mass_kg * GRAVITY_MPS2, rel=1e-12)
    np.testing.assert_allclose(wrench.torque_frd_nm, 0.0, atol=1e-12)
    assert controller.telemetry is not None, "an update leaves its telemetry"
    np.testing.assert_allclose(controller.telemetry.desired_R_WB, np.eye(3), atol=1e-12)


def test_position_step_of_1_m_settles_within_5_s_with_little_overshoot(params: ControllerParams) -> None:
    # Hovering at the origin, the operator moves the target 1 m north.
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    result = fly(controller, plant, lambda t: hold(1.0, position_ne_m=np.array([1.0, 0.0])), 8.0)
    overshoot, settle_s = step_metrics(result.t_s, result.position_W[:, 0], 1.0, tolerance=0.05)
    print(f"position step 1 m: overshoot {overshoot:.1%}, within 5 cm after {settle_s:.2f} s")
    assert overshoot < 0.20
    assert settle_s < 5.0
    # The other axes stay put.
    assert np.max(np.abs(result.position_W[:, 1])) < 0.01
    assert np.max(np.abs(result.position_W[:, 2] + 1.0)) < 0.02


def test_height_step_from_ground_to_1_5_m_settles_within_5_s(params: ControllerParams) -> None:
    # On the ground with the rotors idle, the setpoint jumps to 1.5 m.
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=0.0)
    result = fly(controller, plant, lambda t: hold(1.5, position_ne_m=np.zeros(2)), 8.0)
    overshoot, settle_s = step_metrics(result.t_s, -result.position_W[:, 2], 1.5, tolerance=0.075)
    print(f"height step 0 -> 1.5 m: overshoot {overshoot:.1%}, within 7.5 cm after {settle_s:.2f} s")
    assert overshoot < 0.20
    assert settle_s < 5.0


def test_steady_wind_force_is_rejected_without_velocity_error(params: ControllerParams) -> None:
    # A steady 2 m/s wind pushes with a constant rotor drag (0.35 1/s x 0.65 kg x 2 m/s, about 0.5 N:
    # a 0.08 rad lean) while the vehicle is told to stay still on velocity alone (the paper's
    # velocity-based hover).
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    plant.disturbance_force_W = np.array([0.35, 0.35, 0.0])
    result = fly(controller, plant, lambda t: hold(1.0), 15.0)
    late = result.t_s > 11.0
    mean_velocity = np.mean(result.velocity_W[late, :2], axis=0)
    print(f"wind: mean velocity after 11 s {mean_velocity}, integral {controller.integral_ned_mps2}")
    np.testing.assert_allclose(mean_velocity, 0.0, atol=0.005)
    # The integrator holds exactly the acceleration the wind needs, F / m against it.
    np.testing.assert_allclose(
        controller.integral_ned_mps2[:2], -plant.disturbance_force_W[:2] / 0.65, atol=0.02
    )


def test_wind_is_rejected_in_position_hold_too(params: ControllerParams) -> None:
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    plant.disturbance_force_W = np.array([0.0, 0.5, 0.0])
    result = fly(controller, plant, lambda t: hold(1.0, position_ne_m=np.zeros(2)), 16.0)
    late = result.t_s > 12.0
    assert np.max(np.abs(result.position_W[late, :2])) < 0.02


@pytest.mark.parametrize("max_horizontal_accel_mps2", [3.0, 20.0])
def test_tilt_never_exceeds_the_max_tilt(max_horizontal_accel_mps2: float) -> None:
    # A 20 m position jump asks for far more acceleration than the tilt allows; with a loose
    # acceleration limit the tilt limit alone must hold the attitude.
    params = ControllerParams(
        max_horizontal_accel_mps2=max_horizontal_accel_mps2, max_horizontal_speed_mps=8.0
    )
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=2.0)
    result = fly(controller, plant, lambda t: hold(2.0, position_ne_m=np.array([20.0, -10.0])), 6.0)
    print(f"max tilt {np.max(result.tilt_rad):.3f} rad (limit {params.max_tilt_rad})")
    assert np.max(result.tilt_rad) <= params.max_tilt_rad + 1e-3  # the loop tracks the limited tilt
    assert np.max(result.tilt_rad) > 0.8 * min(
        params.max_tilt_rad, math.atan(max_horizontal_accel_mps2 / 9.8)
    )


def test_attitude_step_is_tracked_with_the_stated_bandwidth(params: ControllerParams) -> None:
    # A 0.2 rad roll step with the hover thrust: a second-order loop at omega_n = 9 rad/s and
    # zeta = 0.8 rises to 90 % in about 0.3 s. A sine at the stated bandwidth passes with at least -3 dB.
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=10.0)
    setpoint = AttitudeSetpoint(0.2, 0.0, 0.0, thrust_n=params.hover_thrust_n, climb_rate_mps=None)
    result = fly(controller, plant, lambda t: setpoint, 1.5)
    roll = result.euler_rad[:, 0]
    t90 = float(result.t_s[np.argmax(roll >= 0.18)])
    overshoot = float(np.max(roll)) / 0.2 - 1.0
    print(f"roll step 0.2 rad: 90 % after {t90:.3f} s, overshoot {overshoot:.1%}")
    assert t90 < 0.35
    assert overshoot < 0.25
    assert abs(roll[-1] - 0.2) < 0.01

    frequency_radps = params.attitude_bandwidth_radps
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=10.0)
    result = fly(
        controller,
        plant,
        lambda t: AttitudeSetpoint(
            0.1 * math.sin(frequency_radps * t), 0.0, 0.0, thrust_n=params.hover_thrust_n, climb_rate_mps=None
        ),
        4.0,
    )
    late = result.t_s > 1.5
    t, roll = result.t_s[late], result.euler_rad[late, 0]
    basis = np.column_stack([np.sin(frequency_radps * t), np.cos(frequency_radps * t)])
    amplitude = float(np.linalg.norm(np.linalg.lstsq(basis, roll, rcond=None)[0]))
    print(f"roll sine at {frequency_radps} rad/s: gain {amplitude / 0.1:.3f}")
    assert amplitude / 0.1 > 1 / math.sqrt(2)


def test_idle_and_off_wrenches(params: ControllerParams) -> None:
    controller = FlightController(params)
    estimate = RigidBodyQuadrotor(params).estimate(0.0)
    idle = controller.update(estimate, MotorsIdle(), 0.02)
    assert idle.motors_on and idle.thrust_n == params.min_thrust_n
    np.testing.assert_array_equal(idle.torque_frd_nm, 0.0)
    off = controller.update(estimate, MotorsOff(), 0.02)
    assert not off.motors_on and off.thrust_n == 0.0


def descending(control: ControlCommand) -> bool:
    """What the onboard node tells the land detector: a descent on climb-rate control."""
    climb_rate = getattr(control, "climb_rate_mps", None)
    return getattr(control, "height_m", None) is None and climb_rate is not None and climb_rate < 0


def fly_mission(
    params: ControllerParams, operator: Operator, duration_s: float
) -> tuple[RigidBodyQuadrotor, float | None, list[FlightMode]]:
    """The mode machine, the controller and the land detector on the plant, all at 50 Hz, the way the
    onboard node wires them. ``operator(t, machine, inputs)`` sends the commands and
    ``operator.uplink_age_s(t)`` gives the uplink age. Returns the plant, the time of the touchdown
    disarm and the modes in order."""
    machine = ModeMachine()
    controller = FlightController(params)
    detector = LandDetector()
    plant = RigidBodyQuadrotor(params, height_m=0.0)
    control: ControlCommand = MotorsOff()
    thrust_n = 0.0
    modes = [FlightMode.DISARMED]
    disarmed_s: float | None = None
    for k in range(round(duration_s / CONTROL_DT_S)):
        t = k * CONTROL_DT_S
        now_us = round(t * 1e6)
        estimate = plant.estimate(t)
        landed = detector.update(
            now_us,
            estimate.climb_rate_mps,
            thrust_n,
            params.hover_thrust_n,
            estimate.rates_frd_radps,
            descending(control),
        )
        inputs = VehicleInputs(
            now_us, estimate, estimate.height_m, estimate.climb_rate_mps, landed, operator.uplink_age_s(t)
        )
        operator(t, machine, inputs)
        output = machine.step(inputs)
        if output.reset_controller:
            controller.reset()
        if output.mode != modes[-1]:
            modes.append(output.mode)
            if output.mode == FlightMode.DISARMED:
                disarmed_s = t
        control = output.control
        wrench = controller.update(estimate, control, CONTROL_DT_S)
        thrust_n = wrench.thrust_n
        for _ in range(STEPS_PER_CONTROL):
            plant.step(wrench.thrust_n, wrench.torque_frd_nm, PHYSICS_DT_S)
    return plant, disarmed_s, modes


class Operator:
    """Sends each command once at its time; the link goes silent from ``link_lost_s``."""

    def __init__(self, schedule: Iterable[tuple[float, Command]], link_lost_s: float = math.inf) -> None:
        self.schedule = list(schedule)
        self.link_lost_s = link_lost_s
        self.results: list[CommandResult] = []

    def uplink_age_s(self, t: float) -> float:
        return 0.0 if t < self.link_lost_s else t - self.link_lost_s

    def __call__(self, t: float, machine: ModeMachine, inputs: VehicleInputs) -> None:
        while self.schedule and self.schedule[0][0] <= t + 1e-9:
            self.results.append(machine.handle(self.schedule.pop(0)[1], inputs))


def test_closed_loop_takeoff_hover_land_and_touchdown_disarm(params: ControllerParams) -> None:
    # The paper's flight (6.3): take-off button, hover, landing button, disarmed on the ground.
    operator = Operator([(0.0, Arm()), (0.5, Takeoff(1.5)), (8.0, Land())])
    plant, disarmed_s, modes = fly_mission(params, operator, 20.0)
    assert all(result.accepted for result in operator.results)
    assert modes == [
        FlightMode.DISARMED,
        FlightMode.IDLE,
        FlightMode.TAKEOFF,
        FlightMode.HOVER,
        FlightMode.LAND,
        FlightMode.DISARMED,
    ]
    # 0.5 m at 0.5 m/s, then 1 m at 0.25 m/s: on the ground about 5 s after the landing command, and
    # the land detector confirms the touchdown over its 0.5 s (measured: touchdown after 4.7 s,
    # disarmed after 5.2 s).
    assert disarmed_s is not None, f"not disarmed after {modes}"
    print(f"landing: disarmed {disarmed_s - 8.0:.2f} s after the landing command")
    assert 13.0 < disarmed_s < 14.5
    assert plant.position_W[2] == 0.0


def test_closed_loop_link_loss_in_hover_lands_and_disarms(params: ControllerParams) -> None:
    operator = Operator([(0.0, Arm()), (0.5, Takeoff(1.5))], link_lost_s=7.0)
    plant, disarmed_s, modes = fly_mission(params, operator, 20.0)
    assert modes[-3:] == [FlightMode.HOVER, FlightMode.EMERGENCY_LAND, FlightMode.DISARMED]
    # The failsafe at 12 s, then 1.5 m at 0.4 m/s.
    assert disarmed_s is not None, f"not disarmed after {modes}"
    print(f"link loss: disarmed {disarmed_s - 12.0:.2f} s after the failsafe")
    assert 12.0 + 1.5 / 0.4 < disarmed_s < 12.0 + 1.5 / 0.4 + 1.5
    assert plant.position_W[2] == 0.0


def test_without_a_position_estimate_the_position_setpoint_falls_back_to_velocity_control(
    params: ControllerParams,
) -> None:
    # The estimator gives velocity only (the paper's 6.2 flights): the position in the setpoint is
    # ignored and its velocity reference is flown instead.
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    plant.reports_position = False
    setpoint = hold(1.0, position_ne_m=np.array([5.0, 0.0]), velocity_ne_mps=(0.0, 0.5))
    result = fly(controller, plant, lambda t: setpoint, 6.0)
    np.testing.assert_allclose(result.velocity_W[-1, :2], [0.0, 0.5], atol=0.02)


def test_without_a_velocity_estimate_the_vehicle_levels_and_keeps_the_learned_wind_lean(
    params: ControllerParams,
) -> None:
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    plant.disturbance_force_W = np.array([0.5, 0.0, 0.0])
    fly(controller, plant, lambda t: hold(1.0), 12.0)
    learned = controller.integral_ned_mps2[:2].copy()
    estimate = plant.estimate(12.0)
    estimate.velocity_ned_mps = np.full(3, np.nan)
    wrench = controller.update(estimate, hold(1.0), CONTROL_DT_S)
    assert np.all(np.isfinite(wrench.torque_frd_nm)) and math.isfinite(wrench.thrust_n)
    # The integrator is frozen and still leans against the wind.
    np.testing.assert_array_equal(controller.integral_ned_mps2[:2], learned)
    assert controller.telemetry is not None, "an update leaves its telemetry"
    np.testing.assert_allclose(controller.telemetry.desired_accel_ned_mps2[:2], learned)


def test_reset_forgets_the_integrators_and_the_heading(params: ControllerParams) -> None:
    controller = FlightController(params)
    plant = RigidBodyQuadrotor(params, height_m=1.0)
    plant.disturbance_force_W = np.array([0.5, 0.0, 0.0])
    fly(controller, plant, lambda t: hold(1.0), 3.0)
    assert np.linalg.norm(controller.integral_ned_mps2) > 0.1
    controller.reset()
    np.testing.assert_array_equal(controller.integral_ned_mps2, 0.0)
    assert controller.yaw_setpoint_rad is None
