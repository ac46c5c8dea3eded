"""The simulated vehicle's true state, shared by the dynamics, the sensors and the camera."""

from __future__ import annotations

from typing import Any, overload

import numpy as np

from protocol.conventions import GRAVITY_MPS2

#: Where each array of the state sits in :meth:`VehicleState.floats` (31 floats, row-major ``R_WB``).
POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
ATTITUDE = slice(6, 15)
RATES = slice(15, 18)
ACCELERATION = slice(18, 21)
SPECIFIC_FORCE = slice(21, 24)
ROTOR_SPEEDS = slice(24, 28)
WIND = slice(28, 31)
FLOAT_COUNT = 31

#: The state of ``VehicleState()``: at rest at the origin, level, rotors stopped, calm.
_DEFAULT_FLOATS = (
    *(0.0, 0.0, 0.0),
    *(0.0, 0.0, 0.0),
    *(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
    *(0.0, 0.0, 0.0),
    *(0.0, 0.0, 0.0),
    *(0.0, 0.0, -GRAVITY_MPS2),
    *(0.0, 0.0, 0.0, 0.0),
    *(0.0, 0.0, 0.0),
)


class _ArrayField:
    """One array attribute of :class:`VehicleState`: made from the state's floats when first read."""

    def __init__(self, part: slice, shape: tuple[int, ...]) -> None:
        self.part = part
        self.shape = shape
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, state: None, owner: type | None = None) -> _ArrayField: ...

    @overload
    def __get__(self, state: VehicleState, owner: type | None = None) -> np.ndarray: ...

    def __get__(self, state: VehicleState | None, owner: type | None = None) -> np.ndarray | _ArrayField:
        if state is None:
            return self
        arrays = state._arrays
        array = arrays.get(self.name)
        if array is None:
            array = np.array(state._floats[self.part]).reshape(self.shape)
            arrays[self.name] = array
        return array

    def __set__(self, state: VehicleState, value: np.ndarray) -> None:
        state._arrays[self.name] = value


class VehicleState:
    """True state of the rigid body at ``time_us``.

    Attributes:
        time_us: simulation time [us].
        position_W: (3,) centre of mass, world NED [m] (the ground is z = 0, so height is -z).
        velocity_W: (3,) velocity, world NED [m/s].
        R_WB: (3, 3) body FRD to world NED rotation matrix.
        omega_B: (3,) angular velocity, body FRD [rad/s].
        acceleration_W: (3,) acceleration, world NED [m/s^2] (what an ideal accelerometer integrates).
        specific_force_B: (3,) non-gravitational force per unit mass in body axes [m/s^2]: what an ideal
            accelerometer reads (about (0, 0, -9.81) when hovering or resting level).
        rotor_speed_radps: (4,) rotor speeds [rad/s].
        on_ground: True while resting on the ground (contact).
        wind_W: (3,) wind velocity at the vehicle, world NED [m/s].

    The arrays behave as plain attributes: they can be read, assigned and changed in place, and
    :meth:`sim.vehicle.Quadrotor.step` replaces them by new ones (an array read earlier is a snapshot).
    Stored underneath is a tuple of 31 floats (the layout of :meth:`floats`) that the dynamics write
    with :meth:`set_floats`, and an array is made from it only when it is first read: the dynamics
    step 500 times a simulated second and the sensors, the camera and the truth read the state 25 to
    50 times, and making eight small arrays (0.4 us each, numpy 2.x) cost more than the step's
    arithmetic. Hence a hand-written class rather than a dataclass.
    """

    __slots__ = ("_arrays", "_floats", "on_ground", "time_us")

    position_W = _ArrayField(POSITION, (3,))
    velocity_W = _ArrayField(VELOCITY, (3,))
    R_WB = _ArrayField(ATTITUDE, (3, 3))
    omega_B = _ArrayField(RATES, (3,))
    acceleration_W = _ArrayField(ACCELERATION, (3,))
    specific_force_B = _ArrayField(SPECIFIC_FORCE, (3,))
    rotor_speed_radps = _ArrayField(ROTOR_SPEEDS, (4,))
    wind_W = _ArrayField(WIND, (3,))

    def __init__(
        self,
        time_us: int = 0,
        position_W: np.ndarray | None = None,
        velocity_W: np.ndarray | None = None,
        R_WB: np.ndarray | None = None,
        omega_B: np.ndarray | None = None,
        acceleration_W: np.ndarray | None = None,
        specific_force_B: np.ndarray | None = None,
        rotor_speed_radps: np.ndarray | None = None,
        on_ground: bool = True,
        wind_W: np.ndarray | None = None,
    ) -> None:
        """Omitted arrays take the state of a vehicle at rest, level, at the origin (see the class
        docstring's attributes); given ones are kept as they are (not copied)."""
        self.time_us = time_us
        self.on_ground = on_ground
        self._floats: tuple[float, ...] = _DEFAULT_FLOATS
        given = {
            "position_W": position_W,
            "velocity_W": velocity_W,
            "R_WB": R_WB,
            "omega_B": omega_B,
            "acceleration_W": acceleration_W,
            "specific_force_B": specific_force_B,
            "rotor_speed_radps": rotor_speed_radps,
            "wind_W": wind_W,
        }
        self._arrays: dict[str, Any] = {name: value for name, value in given.items() if value is not None}

    def floats(self) -> tuple[float, ...]:
        """The whole state but ``time_us`` and ``on_ground`` as 31 floats: position, velocity, R_WB
        (row-major), omega, acceleration, specific force, rotor speeds, wind (the slices above)."""
        if not self._arrays:
            return self._floats
        values = list(self._floats)
        for name, array in self._arrays.items():
            field: _ArrayField = getattr(VehicleState, name)
            flat = np.asarray(array, dtype=float).ravel().tolist()
            if len(flat) != field.part.stop - field.part.start:
                raise ValueError(f"{name} must have shape {field.shape}, got {np.shape(array)}")
            values[field.part] = flat
        return tuple(values)

    def set_floats(self, time_us: int, on_ground: bool, values: tuple[float, ...]) -> None:
        """Replace the whole state: ``values`` in the layout of :meth:`floats`. Arrays read before
        keep their values."""
        self.time_us = time_us
        self.on_ground = on_ground
        self._floats = values
        self._arrays = {}

    def copy(self) -> VehicleState:
        """An independent copy (its arrays are new ones)."""
        state = VehicleState(time_us=self.time_us, on_ground=self.on_ground)
        state._floats = self._floats
        state._arrays = {name: np.array(array, dtype=float) for name, array in self._arrays.items()}
        return state

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in _FIELD_NAMES)
        return f"VehicleState({fields})"


_FIELD_NAMES = (
    "time_us",
    "position_W",
    "velocity_W",
    "R_WB",
    "omega_B",
    "acceleration_W",
    "specific_force_B",
    "rotor_speed_radps",
    "on_ground",
    "wind_W",
)
