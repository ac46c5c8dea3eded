"""Smooth analytic flights with their exact rigid-body state, for testing and benchmarking estimators.

A trajectory is a position p_W(t) and a heading psi(t), each a start value plus smooth steps (septic:
zero velocity, acceleration and jerk at both ends, so that the attitude and its rates are continuous)
and sinusoids. The attitude is that of a multirotor
flying it without rotor drag: the thrust, along -z_B, provides the acceleration against gravity, so
z_B = -(a_W - g_W) / |a_W - g_W|, and the heading sets the rest. The angular velocity is the exact
derivative of that attitude (a central difference at 10 us, accurate to 1e-8 rad/s), and the specific
force is (0, 0, -|a_W - g_W|) in body axes. :meth:`AnalyticTrajectory.state` returns a
:class:`sim.state.VehicleState`, which the sensor models of :mod:`sim.sensors` read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.conventions import GRAVITY_MPS2, GRAVITY_W
from sim.state import VehicleState

#: Axis indices: north, east, down (position) and the heading.
NORTH, EAST, DOWN, YAW = 0, 1, 2, 3
_DIFF_S = 1e-5


@dataclass(frozen=True)
class SmoothStep:
    """A change of ``delta`` (m, or rad for the heading) along ``axis`` from ``start_s`` over
    ``duration_s``, with the septic 35u^4 - 84u^5 + 70u^6 - 20u^7. (A quintic's jerk jumps at its
    ends, and with it the angular rate of a vehicle that tilts to accelerate.)"""

    axis: int
    delta: float
    start_s: float
    duration_s: float

    def value(self, t_s: float) -> tuple[float, float, float]:
        """(value, first and second time derivatives) at ``t_s``."""
        u = (t_s - self.start_s) / self.duration_s
        if u <= 0.0:
            return 0.0, 0.0, 0.0
        if u >= 1.0:
            return self.delta, 0.0, 0.0
        T = self.duration_s
        v = 1.0 - u
        s = u**4 * (35.0 + u * (-84.0 + u * (70.0 - 20.0 * u)))
        ds = 140.0 * u**3 * v**3 / T
        dds = 420.0 * u * u * v * v * (1.0 - 2.0 * u) / (T * T)
        return self.delta * s, self.delta * ds, self.delta * dds


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude`` sin(2 pi t / period + phase) along ``axis`` (m, or rad for the heading)."""

    axis: int
    amplitude: float
    period_s: float
    phase_rad: float = 0.0

    def value(self, t_s: float) -> tuple[float, float, float]:
        w = 2.0 * math.pi / self.period_s
        angle = w * t_s + self.phase_rad
        s, c = math.sin(angle), math.cos(angle)
        return self.amplitude * s, self.amplitude * w * c, -self.amplitude * w * w * s


@dataclass(frozen=True)
class AnalyticTrajectory:
    """A smooth flight (module docstring).

    Attributes:
        start_ned_m: (north, east, down) at t = 0 before the components [m]; the ground is z = 0.
        start_yaw_rad: heading at t = 0 before the components [rad].
        components: smooth steps and sinusoids, summed.
    """

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.5)
    start_yaw_rad: float = 0.0
    components: tuple[SmoothStep | Sinusoid, ...] = ()

    def kinematics(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(value, rate, acceleration), each (4,): north, east, down [m], heading [rad] and their
        derivatives."""
        value, rate, accel = self._kinematics_floats(t_s)
        return np.array(value), np.array(rate), np.array(accel)

    def _kinematics_floats(self, t_s: float) -> tuple[list[float], list[float], list[float]]:
        value = [*self.start_ned_m, self.start_yaw_rad]
        rate = [0.0, 0.0, 0.0, 0.0]
        accel = [0.0, 0.0, 0.0, 0.0]
        for component in self.components:
            v, dv, ddv = component.value(t_s)
            value[component.axis] += v
            rate[component.axis] += dv
            accel[component.axis] += ddv
        return value, rate, accel

    def attitude(self, t_s: float) -> np.ndarray:
        """R_WB (3, 3) at ``t_s``."""
        return np.array(self._attitude_rows(t_s)).reshape(3, 3)

    def _attitude_rows(self, t_s: float) -> tuple[float, ...]:
        """R_WB at ``t_s`` as 9 floats, row after row. On floats: :meth:`state` takes three of them,
        and numpy's per-call cost on 3-vectors would be most of the work of a test that flies
        thousands of states."""
        value, _, accel = self._kinematics_floats(t_s)
        # z_B = -f_W / |f_W|, f_W = a_W - g_W the specific force.
        f_x, f_y, f_z = accel[NORTH] - 0.0, accel[EAST] - 0.0, accel[DOWN] - GRAVITY_MPS2
        norm = math.sqrt(f_x * f_x + f_y * f_y + f_z * f_z)
        z_x, z_y, z_z = -f_x / norm, -f_y / norm, -f_z / norm
        h_x, h_y, h_z = math.cos(value[YAW]), math.sin(value[YAW]), 0.0
        # y_B = z_B x heading / |z_B x heading|, x_B = y_B x z_B.
        y_x, y_y, y_z = z_y * h_z - z_z * h_y, z_z * h_x - z_x * h_z, z_x * h_y - z_y * h_x
        norm = math.sqrt(y_x * y_x + y_y * y_y + y_z * y_z)
        y_x, y_y, y_z = y_x / norm, y_y / norm, y_z / norm
        x_x, x_y, x_z = y_y * z_z - y_z * z_y, y_z * z_x - y_x * z_z, y_x * z_y - y_y * z_x
        return (x_x, y_x, z_x, x_y, y_y, z_y, x_z, y_z, z_z)

    def state(self, t_s: float) -> VehicleState:
        """The exact rigid-body state at ``t_s`` (in the air: ``on_ground`` is False)."""
        value, rate, accel = self._kinematics_floats(t_s)
        rows = self._attitude_rows(t_s)
        R = np.array(rows).reshape(3, 3)
        later, earlier = self._attitude_rows(t_s + _DIFF_S), self._attitude_rows(t_s - _DIFF_S)
        two_h = 2.0 * _DIFF_S
        dR = np.array([(a - b) / two_h for a, b in zip(later, earlier, strict=True)]).reshape(3, 3)
        W = R.T @ dR  # [omega_B]x
        omega_B = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2.0
        specific_force_W = np.array(accel[:3]) - GRAVITY_W
        state = VehicleState()
        state.set_floats(
            round(t_s * 1e6),
            False,
            (
                *value[:3],
                *rate[:3],
                *rows,
                *omega_B.tolist(),
                *accel[:3],
                *(R.T @ specific_force_W).tolist(),
                *(0.0, 0.0, 0.0, 0.0),
                *(0.0, 0.0, 0.0),
            ),
        )
        return state
