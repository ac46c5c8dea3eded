"""The vehicle's true state (sim/state.py): arrays made from the dynamics' floats behave as attributes."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.conventions import GRAVITY_MPS2
from sim.state import ATTITUDE, FLOAT_COUNT, POSITION, ROTOR_SPEEDS, VELOCITY, WIND, VehicleState
from sim.vehicle import Quadrotor, QuadrotorParams, hovering_state

PARAMS = QuadrotorParams()
DT_US = 2000
CALM = (0.0, 0.0, 0.0)


def _hovering() -> Quadrotor:
    return Quadrotor(PARAMS, hovering_state(PARAMS, np.array([0.0, 0.0, -2.0])))


def _some_floats() -> tuple[float, ...]:
    return tuple(float(v) for v in np.linspace(-1.0, 1.0, FLOAT_COUNT))


def test_default_state_rests_level_at_the_origin() -> None:
    state = VehicleState()
    np.testing.assert_array_equal(state.position_W, np.zeros(3))
    np.testing.assert_array_equal(state.R_WB, np.eye(3))
    np.testing.assert_array_equal(state.specific_force_B, [0.0, 0.0, -GRAVITY_MPS2])
    np.testing.assert_array_equal(state.rotor_speed_radps, np.zeros(4))
    assert state.on_ground and state.time_us == 0
    assert state.floats()[ATTITUDE] == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def test_arrays_are_made_from_the_floats_in_their_layout() -> None:
    values = _some_floats()
    state = VehicleState()
    state.set_floats(7, False, values)
    assert state.time_us == 7 and not state.on_ground
    np.testing.assert_array_equal(state.position_W, values[POSITION])
    np.testing.assert_array_equal(state.R_WB, np.array(values[ATTITUDE]).reshape(3, 3))
    np.testing.assert_array_equal(state.rotor_speed_radps, values[ROTOR_SPEEDS])
    np.testing.assert_array_equal(state.wind_W, values[WIND])
    assert state.position_W is state.position_W  # made once, then the same array
    assert state.floats() == values


def test_an_assigned_array_is_the_state_and_the_next_step_starts_from_it() -> None:
    quad = _hovering()
    quad.state.velocity_W = np.array([1.0, 0.0, 0.0])
    assert quad.state.floats()[VELOCITY] == (1.0, 0.0, 0.0)
    quad.step(DT_US, (PARAMS.hover_rotor_speed_radps,) * 4, CALM)
    assert quad.state.position_W[0] == pytest.approx(1.0 * DT_US * 1e-6, rel=1e-3)


def test_an_array_changed_in_place_is_the_state() -> None:
    quad = _hovering()
    quad.step(DT_US, (PARAMS.hover_rotor_speed_radps,) * 4, CALM)
    quad.state.position_W[2] = -5.0
    assert quad.state.floats()[POSITION][2] == -5.0
    quad.step(DT_US, (PARAMS.hover_rotor_speed_radps,) * 4, CALM)
    assert quad.state.position_W[2] == pytest.approx(-5.0, abs=1e-6)


def test_arrays_read_before_a_step_are_snapshots() -> None:
    quad = _hovering()
    hover = (PARAMS.hover_rotor_speed_radps + 50.0,) * 4
    quad.step(DT_US, hover, CALM)
    before = quad.state.velocity_W
    kept = before.copy()
    quad.step(DT_US, hover, CALM)
    np.testing.assert_array_equal(before, kept)
    assert quad.state.velocity_W[2] < kept[2]  # still climbing faster


def test_copy_is_independent() -> None:
    quad = _hovering()
    quad.step(DT_US, (PARAMS.hover_rotor_speed_radps,) * 4, CALM)
    assert quad.state.omega_B[0] == 0.0  # one array made, the others still floats
    copy = quad.state.copy()
    copy.omega_B[0] = 3.0
    copy.position_W = np.array([9.0, 9.0, 9.0])
    assert quad.state.omega_B[0] == 0.0
    assert quad.state.position_W[0] == 0.0
    assert copy.floats()[POSITION] == (9.0, 9.0, 9.0)


def test_an_array_of_the_wrong_shape_is_named() -> None:
    state = VehicleState(position_W=np.zeros(4))
    with pytest.raises(ValueError, match="position_W"):
        state.floats()
