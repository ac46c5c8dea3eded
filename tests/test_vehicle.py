"""Quadrotor dynamics, motor mixer and ground contact (sim/vehicle.py)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from protocol.conventions import GRAVITY_MPS2
from sim.state import VehicleState
from sim.vehicle import MotorMixer, Quadrotor, QuadrotorParams, hovering_state

DT_US = 2000  # the simulator's 500 Hz physics step
DT_S = DT_US * 1e-6
CALM = np.zeros(3)
PARAMS = QuadrotorParams()
MIXER = MotorMixer(PARAMS)
GEAR_Z = -PARAMS.gear_height_m


def run(quad: Quadrotor, seconds: float, cmd: np.ndarray, wind_W: np.ndarray = CALM) -> list[VehicleState]:
    """Step ``quad`` for ``seconds`` with a fixed command; the state after every step."""
    states = []
    for _ in range(round(seconds / DT_S)):
        quad.step(DT_US, cmd, wind_W)
        states.append(quad.state.copy())
    return states


def tilt_rad(R_WB: np.ndarray) -> float:
    """Angle between the body z axis and world down."""
    return math.acos(min(1.0, R_WB[2, 2]))


def quadratic_drag_fall(t_s: np.ndarray, params: QuadrotorParams) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] and speed [m/s] of a fall from rest with quadratic drag (closed form)."""
    drag_per_mass = 0.5 * params.air_density_kgpm3 * params.body_drag_area_m2 / params.mass_kg
    terminal = math.sqrt(GRAVITY_MPS2 / drag_per_mass)
    x = GRAVITY_MPS2 * t_s / terminal
    return terminal**2 / GRAVITY_MPS2 * np.log(np.cosh(x)), terminal * np.tanh(x)


# --- parameters -------------------------------------------------------------------------------------


def test_default_parameters_hover_and_rotor_drag() -> None:
    assert PARAMS.hover_rotor_speed_radps == pytest.approx(533.45, abs=0.01)
    drag_per_mass_at_hover = PARAMS.rotor_drag_coeff * 4 * PARAMS.hover_rotor_speed_radps / PARAMS.mass_kg
    assert drag_per_mass_at_hover == pytest.approx(0.35, rel=1e-4)


@pytest.mark.parametrize(
    "change",
    [
        {"mass_kg": -0.1},
        {"inertia_kgm2": (0.005, 0.005, 0.02)},
        {"inertia_kgm2": (0.005, 0.005)},
        {"rotor_speed_min_radps": 950.0},
        {"rotor_speed_max_radps": 400.0},
        {"motor_time_constant_s": 0.0},
        {"ground_friction_coeff": -0.1},
    ],
)
def test_bad_parameters_raise(change: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        QuadrotorParams(**change)


def test_bad_step_length_raises() -> None:
    with pytest.raises(ValueError, match="dt_us"):
        Quadrotor(PARAMS).step(0, np.zeros(4), CALM)


# --- mixer ------------------------------------------------------------------------------------------


def test_mixer_round_trip_unsaturated() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        thrust = rng.uniform(0.5, 1.5) * PARAMS.weight_n
        torque = rng.uniform(-1, 1, 3) * np.array([0.1, 0.1, 0.02])
        speeds = MIXER.speeds_from_wrench(thrust, torque, armed=True)
        assert np.all(speeds > PARAMS.rotor_speed_min_radps)
        assert np.all(speeds < PARAMS.rotor_speed_max_radps)
        thrust_back, torque_back = MIXER.wrench_from_speeds(speeds)
        assert thrust_back == pytest.approx(thrust, rel=1e-6)
        assert np.linalg.norm(torque_back - torque) <= 1e-6 * np.linalg.norm(torque)


def test_mixer_floats_are_the_array_speeds() -> None:
    rng = np.random.default_rng(9)
    for _ in range(200):
        thrust = rng.uniform(0.0, 3.0) * PARAMS.weight_n
        torque = rng.normal(0.0, 0.2, 3)  # often saturating
        speeds = MIXER.speeds_from_wrench(thrust, torque, armed=True)
        assert MIXER.speeds_from_wrench_floats(thrust, tuple(torque.tolist()), True) == tuple(speeds.tolist())
    assert MIXER.speeds_from_wrench_floats(5.0, (0.0, 0.0, 0.0), False) == (0.0, 0.0, 0.0, 0.0)


def test_mixer_torque_signs_follow_frd() -> None:
    hover = MIXER.hover_speeds()
    front, right, back, left = range(4)
    roll = MIXER.speeds_from_wrench(PARAMS.weight_n, np.array([0.05, 0, 0]), True)
    assert roll[left] > hover[left] and roll[right] < hover[right]  # right side goes down
    pitch = MIXER.speeds_from_wrench(PARAMS.weight_n, np.array([0, 0.05, 0]), True)
    assert pitch[front] > hover[front] and pitch[back] < hover[back]  # nose goes up
    yaw = MIXER.speeds_from_wrench(PARAMS.weight_n, np.array([0, 0, 0.01]), True)
    assert yaw[right] > yaw[front]  # right/left spin anticlockwise, their drag turns the nose right


def test_mixer_disarmed_is_zero_and_armed_idles_at_minimum() -> None:
    assert np.array_equal(MIXER.speeds_from_wrench(PARAMS.weight_n, np.zeros(3), armed=False), np.zeros(4))
    idle = MIXER.speeds_from_wrench(0.0, np.zeros(3), armed=True)
    np.testing.assert_allclose(idle, PARAMS.rotor_speed_min_radps, rtol=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_mixer_huge_roll_demand_stays_in_limits_and_keeps_its_sign(sign: float) -> None:
    speeds = MIXER.speeds_from_wrench(PARAMS.weight_n, np.array([sign * 100.0, 0.0, 0.0]), armed=True)
    assert np.all(speeds >= PARAMS.rotor_speed_min_radps)
    assert np.all(speeds <= PARAMS.rotor_speed_max_radps)
    _, torque = MIXER.wrench_from_speeds(speeds)
    full_roll_nm = (
        PARAMS.arm_m
        * PARAMS.thrust_coeff
        * (PARAMS.rotor_speed_max_radps**2 - PARAMS.rotor_speed_min_radps**2)
    )
    assert torque[0] == pytest.approx(sign * full_roll_nm, rel=1e-9)  # all the authority there is
    assert abs(torque[1]) < 1e-9 and abs(torque[2]) < 1e-9


def test_mixer_saturated_tilt_keeps_direction_and_roll_pitch_beat_yaw() -> None:
    demand = np.array([60.0, -30.0, 5.0])
    speeds = MIXER.speeds_from_wrench(PARAMS.weight_n, demand, armed=True)
    assert np.all((speeds >= PARAMS.rotor_speed_min_radps) & (speeds <= PARAMS.rotor_speed_max_radps))
    _, torque = MIXER.wrench_from_speeds(speeds)
    assert torque[1] / torque[0] == pytest.approx(demand[1] / demand[0], rel=1e-9)
    assert 0.0 <= torque[2] < demand[2]  # yaw is what gives way


def test_mixer_attitude_beats_collective_thrust() -> None:
    demand_torque = np.array([0.2, -0.1, 0.02])
    speeds = MIXER.speeds_from_wrench(PARAMS.max_thrust_n, demand_torque, armed=True)
    assert np.all(speeds <= PARAMS.rotor_speed_max_radps)
    thrust, torque = MIXER.wrench_from_speeds(speeds)
    np.testing.assert_allclose(torque, demand_torque, rtol=1e-9)
    assert PARAMS.weight_n < thrust < PARAMS.max_thrust_n


# --- free flight ------------------------------------------------------------------------------------


def test_hover_equilibrium() -> None:
    quad = Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -2.0])))
    states = run(quad, 5.0, MIXER.speeds_from_wrench(PARAMS.weight_n, np.zeros(3), armed=True))
    heights = np.array([-s.position_W[2] for s in states])
    assert np.max(np.abs(heights - 2.0)) < 0.01
    assert max(tilt_rad(s.R_WB) for s in states) < 1e-6
    assert not quad.state.on_ground
    np.testing.assert_allclose(quad.state.specific_force_B, [0, 0, -GRAVITY_MPS2], atol=1e-6)
    assert quad.state.time_us == 5_000_000


def test_step_takes_tuples_and_arrays_alike() -> None:
    arrays = Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -3.0])))
    floats = Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -3.0])))
    cmd = MIXER.speeds_from_wrench(PARAMS.weight_n, np.array([0.01, -0.02, 0.003]), armed=True)
    wind = np.array([2.0, -1.0, 0.5])
    for _ in range(100):
        arrays.step(DT_US, cmd, wind)
        floats.step(DT_US, tuple(cmd.tolist()), tuple(wind.tolist()))
    assert arrays.state.floats() == floats.state.floats()


def test_motor_lag_is_first_order() -> None:
    quad = Quadrotor(PARAMS)
    command = np.full(4, 600.0)
    run(quad, 0.1, command)
    expected = 600.0 * (1.0 - math.exp(-0.1 / PARAMS.motor_time_constant_s))
    np.testing.assert_allclose(quad.state.rotor_speed_radps, expected, rtol=1e-9)


@pytest.mark.parametrize("torque", [(0.02, 0.0, 0.0), (0.0, -0.02, 0.0), (0.0, 0.0, 0.004)])
def test_torque_step_gives_angular_acceleration_inverse_inertia_times_torque(
    torque: tuple[float, float, float],
) -> None:
    torque_B = np.array(torque)
    quad = Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -20.0])))
    command = MIXER.speeds_from_wrench(PARAMS.weight_n, torque_B, armed=True)
    run(quad, 10 * PARAMS.motor_time_constant_s, command)  # let the rotors reach the command
    omega_before = quad.state.omega_B.copy()
    quad.step(DT_US, command, CALM)
    angular_acceleration = (quad.state.omega_B - omega_before) / DT_S
    expected = torque_B / np.array(PARAMS.inertia_kgm2)
    np.testing.assert_allclose(angular_acceleration, expected, rtol=0.02, atol=0.02 * np.abs(expected).max())


def test_torque_free_tumble_conserves_angular_momentum_and_energy() -> None:
    inertia = np.array(PARAMS.inertia_kgm2)
    omega0 = np.array([3.0, -2.0, 5.0])
    state = VehicleState(position_W=np.array([0.0, 0.0, -1000.0]), omega_B=omega0.copy(), on_ground=False)
    quad = Quadrotor(PARAMS, state)
    momentum0_W = inertia * omega0
    energy0 = 0.5 * omega0 @ (inertia * omega0)
    run(quad, 2.0, np.zeros(4))
    omega = quad.state.omega_B
    np.testing.assert_allclose(quad.state.R_WB @ (inertia * omega), momentum0_W, rtol=1e-4, atol=1e-7)
    assert 0.5 * omega @ (inertia * omega) == pytest.approx(energy0, rel=1e-5)
    np.testing.assert_allclose(quad.state.R_WB.T @ quad.state.R_WB, np.eye(3), atol=1e-12)


def test_rotor_drag_pushes_downwind() -> None:
    wind_W = np.array([3.0, -2.0, 0.0])
    no_body_drag = dataclasses.replace(PARAMS, body_drag_area_m2=0.0)
    quad = Quadrotor(no_body_drag, hovering_state(no_body_drag, np.array([0.0, 0.0, -2.0])))
    quad.step(DT_US, MotorMixer(no_body_drag).hover_speeds(), wind_W)
    v_rel = -wind_W[:2]
    np.testing.assert_allclose(quad.state.acceleration_W[:2], -0.35 * v_rel, rtol=1e-3)
    # The accelerometer feels it (level attitude: body x, y are north, east).
    np.testing.assert_allclose(quad.state.specific_force_B[:2], -0.35 * v_rel, rtol=1e-3)

    # With the airframe's quadratic drag added, a little more.
    quad = Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -2.0])))
    quad.step(DT_US, MIXER.hover_speeds(), wind_W)
    body_drag = 0.5 * PARAMS.air_density_kgpm3 * PARAMS.body_drag_area_m2 * np.linalg.norm(wind_W)
    expected = (-0.35 - body_drag / PARAMS.mass_kg) * v_rel
    np.testing.assert_allclose(quad.state.acceleration_W[:2], expected, rtol=2e-3)


# --- ground contact ---------------------------------------------------------------------------------


def test_free_fall_from_10_m_lands_and_rests() -> None:
    start_height_m = 10.0
    quad = Quadrotor(PARAMS, VehicleState(position_W=np.array([0.0, 0.0, -start_height_m]), on_ground=False))
    states = run(quad, 3.0, np.zeros(4))
    z = np.array([s.position_W[2] for s in states])
    t = DT_S * np.arange(1, len(states) + 1)
    airborne = np.array([not s.on_ground for s in states])
    fallen = z[airborne] + start_height_m

    # Quadratic drag takes at most 4 % off 1/2 g t^2 over this fall (its terminal speed is 32 m/s);
    # the closed form with drag is matched to 5 mm.
    free = 0.5 * GRAVITY_MPS2 * t[airborne] ** 2
    assert np.all(fallen <= free) and np.all(fallen >= 0.96 * free)
    np.testing.assert_allclose(fallen, quadratic_drag_fall(t[airborne], PARAMS)[0], atol=0.005)

    assert np.all(z <= GEAR_Z)  # never below the gear height
    assert quad.state.on_ground and quad.state.position_W[2] == GEAR_Z
    np.testing.assert_array_equal(quad.state.velocity_W, np.zeros(3))

    assert len(quad.touchdowns) == 1
    drop_m = start_height_m - PARAMS.gear_height_m
    vacuum_speed = math.sqrt(2 * GRAVITY_MPS2 * drop_m)
    drag_per_mass = 0.5 * PARAMS.air_density_kgpm3 * PARAMS.body_drag_area_m2 / PARAMS.mass_kg
    speed_with_drag = math.sqrt(GRAVITY_MPS2 / drag_per_mass * -math.expm1(-2 * drag_per_mass * drop_m))
    touchdown = quad.touchdowns[0]
    assert touchdown.vertical_speed_mps == pytest.approx(speed_with_drag, rel=0.005)
    assert 0.94 * vacuum_speed < touchdown.vertical_speed_mps < vacuum_speed
    assert touchdown.time_us == states[int(np.argmax(~airborne))].time_us


@pytest.mark.parametrize("wind_W", [CALM, np.array([3.0, 2.0, 0.0])])
def test_resting_on_the_ground_with_idle_rotors_does_not_move(wind_W: np.ndarray) -> None:
    quad = Quadrotor(PARAMS)
    start = quad.state.copy()
    idle = MIXER.speeds_from_wrench(0.0, np.zeros(3), armed=True)
    states = run(quad, 10.0, idle, wind_W)
    assert all(s.on_ground for s in states)
    # Exactly: no drift and no jitter, not even at rounding level.
    assert np.all(np.array([s.position_W for s in states]) == start.position_W)
    assert np.all(np.array([s.velocity_W for s in states]) == 0.0)
    assert np.all(np.array([s.R_WB for s in states]) == np.eye(3))
    np.testing.assert_array_equal(quad.state.specific_force_B, [0.0, 0.0, -GRAVITY_MPS2])
    assert quad.touchdowns == []


def test_landing_at_0p4_mps_does_not_bounce() -> None:
    state = hovering_state(PARAMS, np.array([0.0, 0.0, GEAR_Z - 0.1]))
    state.velocity_W = np.array([0.0, 0.0, 0.4])
    quad = Quadrotor(PARAMS, state)
    states = run(quad, 2.0, MIXER.hover_speeds())  # thrust = weight: the worst case for a bounce
    first_contact = next(i for i, s in enumerate(states) if s.on_ground)
    after = states[first_contact:]
    assert all(s.on_ground for s in after)
    assert all(s.position_W[2] == GEAR_Z for s in after)
    assert all(s.velocity_W[2] >= 0.0 for s in after)  # NED: never upwards
    assert all(s.position_W[2] <= GEAR_Z for s in states)
    assert len(quad.touchdowns) == 1
    assert quad.touchdowns[0].vertical_speed_mps == pytest.approx(0.4, rel=0.01)


def test_tilted_touchdown_settles_level_and_stops_sliding() -> None:
    state = VehicleState(
        position_W=np.array([0.0, 0.0, GEAR_Z - 0.05]),
        velocity_W=np.array([0.5, 0.0, 0.5]),
        R_WB=np.array([[1, 0, 0], [0, math.cos(0.2), -math.sin(0.2)], [0, math.sin(0.2), math.cos(0.2)]]),
        omega_B=np.array([0.5, -0.3, 0.2]),
        on_ground=False,
    )
    quad = Quadrotor(PARAMS, state)
    run(quad, 1.0, np.zeros(4))
    assert quad.state.on_ground
    assert tilt_rad(quad.state.R_WB) < 1e-6
    assert np.linalg.norm(quad.state.omega_B) < 1e-6
    np.testing.assert_array_equal(quad.state.velocity_W, np.zeros(3))


@pytest.mark.parametrize(("thrust_to_weight", "lifts_off"), [(1.3, True), (0.9, False)])
def test_take_off_needs_thrust_above_weight(thrust_to_weight: float, lifts_off: bool) -> None:
    quad = Quadrotor(PARAMS)
    command = MIXER.speeds_from_wrench(thrust_to_weight * PARAMS.weight_n, np.zeros(3), armed=True)
    states = run(quad, 2.0, command)
    if lifts_off:
        assert not quad.state.on_ground
        height_gain = GEAR_Z - quad.state.position_W[2]
        # 0.3 g for 2 s, less the spin-up: about 5.7 m
        assert 5.0 < height_gain < 0.5 * 0.3 * GRAVITY_MPS2 * 2.0**2
        assert tilt_rad(quad.state.R_WB) < 1e-9
        assert quad.touchdowns == []
    else:
        assert all(s.on_ground and s.position_W[2] == GEAR_Z for s in states)
