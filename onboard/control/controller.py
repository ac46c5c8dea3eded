"""Hierarchical nonlinear flight controller, run at 50 Hz (paper section 5.2).

The paper's controller (its refs. [29, 30]) nests a translational loop, which turns position, velocity
and height errors into a desired thrust vector, around an attitude loop, which turns the attitude error
into body torques. This module implements that structure with the geometric construction of
Lee, Leok and McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)", CDC 2010:

Outer loop (world NED, g_W = (0, 0, +9.80665) m/s^2)::

    v_sp  = k_p (p_sp - p) + v_ff                        position loop (only when both p_sp and p exist)
    c_sp  = k_h (h_sp - h) + c_ff                        height loop (c = climb rate, up positive)
    a_d   = k_v (v_sp - v) + I_v + a_ff                  velocity PI, saturated so that tilt <= max tilt
    F_W   = m (a_d - g_W)                                desired force on the vehicle
    b3_d  = -F_W / |F_W|                                 body z (down) points against the desired force
    R_d   = [b2_d x b3_d, b3_d x b1_c / |.|, b3_d]        with b1_c = (cos yaw_d, sin yaw_d, 0)
    T     = -F_W . (R_WB e3)                             thrust projected on the current body axis

Inner loop (body FRD)::

    e_R   = 1/2 vee(R_d^T R - R^T R_d)
    e_W   = omega - R^T R_d omega_d
    tau   = J (-k_R e_R - k_W e_W) + omega x J omega

The gains are set from loop bandwidths that suit a 50 Hz controller whose output is held for the
period (half a sample, 10 ms, of delay) and rotors with a 25 ms first-order lag: each loop is about
four times slower than the one inside it (attitude 9 rad/s, velocity 2 rad/s, position 0.7 rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.estimation.estimate import StateEstimate
from onboard.modes.commands import finite_float, finite_vector
from protocol.conventions import GRAVITY_MPS2
from protocol.geometry.rotations import euler_321_from_matrix, matrix_from_euler_321, wrap_pi


@dataclass(frozen=True, eq=False)
class TranslationSetpoint:
    """What the outer loop tracks (HOVER, TAKEOFF, VELOCITY, POSITION, LAND).

    Compared by identity, as it holds arrays.

    Attributes:
        position_ne_m: (2,) horizontal position to hold, north/east [m], or None for velocity control.
            Ignored (velocity control) while the estimate has no position.
        velocity_ne_mps: (2,) horizontal velocity [m/s]: the reference without a position, the
            feed-forward with one.
        height_m: height above the ground to hold [m], or None for climb-rate control.
        climb_rate_mps: rate of climb, up positive [m/s]: the reference without a height, the
            feed-forward with one.
        yaw_rad: heading to hold [rad], or None to hold the heading the controller has (integrating
            ``yaw_rate_radps``).
        yaw_rate_radps: yaw rate [rad/s]: the feed-forward with a heading, the reference without.
        accel_ff_ned_mps2: (3,) acceleration feed-forward, world NED [m/s^2].
    """

    position_ne_m: np.ndarray | None
    velocity_ne_mps: np.ndarray
    height_m: float | None
    climb_rate_mps: float
    yaw_rad: float | None
    yaw_rate_radps: float = 0.0
    accel_ff_ned_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if self.position_ne_m is not None:
            object.__setattr__(self, "position_ne_m", finite_vector(self.position_ne_m, "position_ne_m", 2))
        object.__setattr__(self, "velocity_ne_mps", finite_vector(self.velocity_ne_mps, "velocity_ne_mps", 2))
        if self.height_m is not None:
            object.__setattr__(self, "height_m", finite_float(self.height_m, "height_m"))
        object.__setattr__(self, "climb_rate_mps", finite_float(self.climb_rate_mps, "climb_rate_mps"))
        if self.yaw_rad is not None:
            object.__setattr__(self, "yaw_rad", finite_float(self.yaw_rad, "yaw_rad"))
        object.__setattr__(self, "yaw_rate_radps", finite_float(self.yaw_rate_radps, "yaw_rate_radps"))
        object.__setattr__(
            self, "accel_ff_ned_mps2", finite_vector(self.accel_ff_ned_mps2, "accel_ff_ned_mps2", 3)
        )


@dataclass(frozen=True)
class AttitudeSetpoint:
    """A level or stick-given attitude with either a thrust or a climb rate (MANUAL, EMERGENCY_LAND).

    Attributes:
        roll_rad: roll angle (3-2-1 Euler) [rad], right wing down positive.
        pitch_rad: pitch angle [rad], nose up positive.
        yaw_rate_radps: yaw rate [rad/s]; the heading is integrated from it.
        thrust_n: collective thrust [N] (MANUAL flies on the thrust stick), or None.
        climb_rate_mps: rate of climb to hold, up positive [m/s] (EMERGENCY_LAND), or None.
            Exactly one of ``thrust_n`` and ``climb_rate_mps`` is given.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rate_radps: float
    thrust_n: float | None
    climb_rate_mps: float | None

    def __post_init__(self) -> None:
        for name in ("roll_rad", "pitch_rad", "yaw_rate_radps"):
            object.__setattr__(self, name, finite_float(getattr(self, name), name))
        if (self.thrust_n is None) == (self.climb_rate_mps is None):
            raise ValueError("exactly one of thrust_n and climb_rate_mps must be given")
        if self.thrust_n is not None:
            object.__setattr__(self, "thrust_n", finite_float(self.thrust_n, "thrust_n"))
        if self.climb_rate_mps is not None:
            object.__setattr__(self, "climb_rate_mps", finite_float(self.climb_rate_mps, "climb_rate_mps"))


@dataclass(frozen=True)
class MotorsIdle:
    """Armed on the ground: rotors at idle (minimum thrust), no torque."""


@dataclass(frozen=True)
class MotorsOff:
    """Disarmed: rotors stopped."""


ControlCommand = TranslationSetpoint | AttitudeSetpoint | MotorsIdle | MotorsOff


@dataclass(frozen=True, eq=False)
class Wrench:
    """The actuator command: collective thrust along body -z (up) and body torques.

    Attributes:
        thrust_n: collective thrust [N], >= 0.
        torque_frd_nm: (3,) torque about body FRD axes [N m].
        motors_on: False when the rotors must stop (disarmed).
    """

    thrust_n: float
    torque_frd_nm: np.ndarray
    motors_on: bool


@dataclass(frozen=True)
class ControllerParams:
    """Vehicle model, loop bandwidths and limits of :class:`FlightController`.

    The defaults are the paper's vehicle (section 5.1: 650 g with battery, sensors and camera) and the
    project's simulated X-3D-BL-like quadrotor.

    Attributes:
        mass_kg: vehicle mass [kg] (0.65, paper 5.1).
        inertia_kgm2: (3,) principal moments of inertia about body FRD [kg m^2].
        min_thrust_n: thrust at rotor idle [N]; the rotors keep turning in flight, so the thrust never
            drops below it while armed.
        max_thrust_n: collective thrust at full rotor speed [N] (about 2.8 m g).
        max_torque_frd_nm: (3,) torque limits [N m]: roll/pitch from differential thrust over about
            0.19 m arms, yaw from rotor drag, which is an order of magnitude weaker.
        max_tilt_rad: largest tilt of the thrust axis the outer loop asks for [rad] (0.35 rad = 20 deg).
        max_horizontal_accel_mps2: horizontal acceleration limit [m/s^2]; also bounded by the tilt
            limit, g tan(0.35) = 3.6 m/s^2 at constant height.
        max_up_accel_mps2: upward acceleration limit [m/s^2] (needs m (g + 4) = 9.0 N, half the thrust).
        max_down_accel_mps2: downward acceleration limit [m/s^2] (keeps the thrust above 0.3 m g).
        max_horizontal_speed_mps: limit on the velocity the position loop asks for [m/s].
        max_climb_rate_mps: limit on the climb rate the height loop asks for [m/s].
        max_descent_rate_mps: limit on the descent rate the height loop asks for [m/s].
        position_bandwidth_radps: position loop gain k_p [1/s] (0.7 rad/s: a 1 m step without overshoot
            within 5 s, well inside the velocity loop).
        velocity_bandwidth_radps: velocity loop gain k_v [1/s] (2 rad/s, a quarter of the attitude loop,
            and slow enough for the 10 Hz vision velocity).
        velocity_integral_gain: k_i of the velocity-error integral [1/s^2]; it learns the acceleration
            that a steady wind or a thrust-model error needs (0.8: its zero at 0.4 rad/s, well below the
            velocity bandwidth, so it adds no overshoot to a position step; the slowest closed-loop
            pole of position hold is then at 0.34 rad/s, so a wind gust's offset decays in ~9 s).
        max_horizontal_integral_mps2: anti-windup bound of the horizontal integral [m/s^2] (a 0.2 rad
            lean, more than a 5 m/s wind needs on this vehicle).
        height_bandwidth_radps: height loop gain k_h [1/s].
        climb_bandwidth_radps: climb-rate loop gain [1/s].
        climb_integral_gain: k_i of the climb-rate-error integral [1/s^2]; it learns the thrust offset
            (mass, battery voltage, rotor wear) so that the height holds without error.
        max_vertical_integral_mps2: anti-windup bound of the vertical integral [m/s^2] (a 30 % thrust
            error).
        attitude_bandwidth_radps: natural frequency of the roll/pitch loop sqrt(k_R) [rad/s]
            (9 rad/s: the fastest that keeps about 40 deg of phase margin with 10 ms hold delay and a
            25 ms rotor lag).
        yaw_bandwidth_radps: natural frequency of the yaw loop [rad/s] (yaw torque is weak).
        attitude_damping: damping ratio of the attitude loops; k_W = 2 zeta omega_n.
    """

    mass_kg: float = 0.65
    inertia_kgm2: tuple[float, float, float] = (0.0050, 0.0050, 0.0090)
    min_thrust_n: float = 0.5
    max_thrust_n: float = 18.0
    max_torque_frd_nm: tuple[float, float, float] = (0.5, 0.5, 0.15)
    max_tilt_rad: float = 0.35
    max_horizontal_accel_mps2: float = 3.0
    max_up_accel_mps2: float = 4.0
    max_down_accel_mps2: float = 3.0
    max_horizontal_speed_mps: float = 2.0
    max_climb_rate_mps: float = 1.0
    max_descent_rate_mps: float = 1.0
    position_bandwidth_radps: float = 0.7
    velocity_bandwidth_radps: float = 2.0
    velocity_integral_gain: float = 0.8
    max_horizontal_integral_mps2: float = 2.0
    height_bandwidth_radps: float = 1.0
    climb_bandwidth_radps: float = 3.0
    climb_integral_gain: float = 1.5
    max_vertical_integral_mps2: float = 3.0
    attitude_bandwidth_radps: float = 9.0
    yaw_bandwidth_radps: float = 3.0
    attitude_damping: float = 0.8

    def __post_init__(self) -> None:
        for name in (
            "mass_kg",
            "max_thrust_n",
            "max_tilt_rad",
            "max_horizontal_accel_mps2",
            "max_up_accel_mps2",
            "max_down_accel_mps2",
            "max_horizontal_speed_mps",
            "max_climb_rate_mps",
            "max_descent_rate_mps",
            "position_bandwidth_radps",
            "velocity_bandwidth_radps",
            "height_bandwidth_radps",
            "climb_bandwidth_radps",
            "attitude_bandwidth_radps",
            "yaw_bandwidth_radps",
            "attitude_damping",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        for name in ("min_thrust_n", "velocity_integral_gain", "climb_integral_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        for name in ("max_horizontal_integral_mps2", "max_vertical_integral_mps2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        for name in ("inertia_kgm2", "max_torque_frd_nm"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (3,) or not np.all(np.isfinite(values) & (values > 0)):
                raise ValueError(f"{name} must be three positive numbers, got {getattr(self, name)}")
        if self.min_thrust_n >= self.max_thrust_n:
            raise ValueError(f"min_thrust_n ({self.min_thrust_n}) must be below max_thrust_n")
        if self.max_tilt_rad >= math.pi / 2:
            raise ValueError(f"max_tilt_rad must be below pi/2, got {self.max_tilt_rad}")
        if self.mass_kg * (GRAVITY_MPS2 + self.max_up_accel_mps2) > self.max_thrust_n:
            raise ValueError("max_up_accel_mps2 needs more than max_thrust_n")
        if self.max_down_accel_mps2 >= GRAVITY_MPS2:
            raise ValueError(f"max_down_accel_mps2 must be below g, got {self.max_down_accel_mps2}")

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that balances gravity, m g [N]."""
        return self.mass_kg * GRAVITY_MPS2

    @property
    def attitude_gain(self) -> np.ndarray:
        """k_R per body axis [1/s^2]: omega_n^2."""
        bandwidth = np.array([self.attitude_bandwidth_radps] * 2 + [self.yaw_bandwidth_radps])
        return bandwidth**2

    @property
    def rate_gain(self) -> np.ndarray:
        """k_W per body axis [1/s]: 2 zeta omega_n."""
        bandwidth = np.array([self.attitude_bandwidth_radps] * 2 + [self.yaw_bandwidth_radps])
        return 2.0 * self.attitude_damping * bandwidth


@dataclass(frozen=True, eq=False)
class ControllerTelemetry:
    """What the controller computed in its last update, for logs, plots and tests.

    Attributes:
        desired_R_WB: desired attitude, body FRD to world NED.
        desired_accel_ned_mps2: (3,) saturated desired acceleration, world NED [m/s^2] (NaN for an
            attitude setpoint, which has no horizontal acceleration).
        velocity_setpoint_ned_mps: (3,) velocity the velocity loop tracked [m/s] (NaN where unused).
        attitude_error_rad: (3,) e_R, body FRD.
        integral_ned_mps2: (3,) velocity-error integrals (north, east, down) [m/s^2].
        yaw_setpoint_rad: heading the attitude loop held [rad].
        horizontal_saturated: True when the horizontal acceleration was limited.
        vertical_saturated: True when the vertical acceleration was limited.
    """

    desired_R_WB: np.ndarray
    desired_accel_ned_mps2: np.ndarray
    velocity_setpoint_ned_mps: np.ndarray
    attitude_error_rad: np.ndarray
    integral_ned_mps2: np.ndarray
    yaw_setpoint_rad: float
    horizontal_saturated: bool
    vertical_saturated: bool


Vector3 = tuple[float, float, float]
#: A 3x3 matrix as its rows.
Rows3 = tuple[Vector3, Vector3, Vector3]


# The loops below are written out on floats, the matrices as tuples of rows: at 50 Hz on 2- and
# 3-vectors and 3x3 matrices, numpy's per-call overhead (about 1 us, several for np.linalg.norm and
# np.clip) is many times their arithmetic. Arrays are made once, for the wrench and the telemetry.


def _clip_norm2(x: float, y: float, limit: float) -> tuple[float, float, bool]:
    """(x, y) scaled down to the length ``limit`` if longer, and whether it was."""
    norm = math.sqrt(x * x + y * y)
    if norm <= limit:
        return x, y, False
    scale = limit / norm
    return x * scale, y * scale, True


def _cross(a: Vector3, b: Vector3) -> Vector3:
    """a x b."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


class FlightController:
    """The 50 Hz hierarchical controller: a setpoint and the state estimate in, a wrench out.

    Attributes:
        params: the gains and limits.
        telemetry: what the last update computed (None before the first flying update).
    """

    def __init__(self, params: ControllerParams | None = None) -> None:
        self.retune(params or ControllerParams())
        # What the last flying update computed (R_d, a_d, v_sp, e_R, integrals, yaw, saturations), made
        # into a ControllerTelemetry when it is read.
        self._telemetry_values: tuple[Rows3, Vector3, Vector3, Vector3, Vector3, float, bool, bool] | None = (
            None
        )
        self._telemetry: ControllerTelemetry | None = None
        # Working values of the update in progress, gathered into the telemetry at its end.
        self._accel_d: Vector3 = (math.nan, math.nan, math.nan)
        self._velocity_sp: Vector3 = (math.nan, math.nan, math.nan)
        self._climb_sp = math.nan
        self._yaw_rate_ref = 0.0
        self._horizontal_saturated = False
        self._vertical_saturated = False
        self.reset()

    def retune(self, params: ControllerParams) -> None:
        """Fly with new gains and limits from the next update on. The integrators and the held heading
        are kept, so that a gain changed in flight (a parameter) does not jolt the vehicle."""
        self.params = params
        j0, j1, j2 = (float(v) for v in params.inertia_kgm2)
        self._J = (j0, j1, j2)
        k0, k1, k2 = params.attitude_gain.tolist()
        self._k_R = (k0, k1, k2)
        w0, w1, w2 = params.rate_gain.tolist()
        self._k_W = (w0, w1, w2)
        t0, t1, t2 = (float(v) for v in params.max_torque_frd_nm)
        self._max_torque = (t0, t1, t2)
        self._tan_max_tilt = math.tan(params.max_tilt_rad)
        self._cos_max_tilt = math.cos(params.max_tilt_rad)

    def reset(self) -> None:
        """Forget the integrators and the held heading (on arming and on mode changes)."""
        self._integral_ne = (0.0, 0.0)
        self._integral_up = 0.0
        self._yaw_setpoint_rad: float | None = None

    @property
    def telemetry(self) -> ControllerTelemetry | None:
        """What the last flying update computed (None before the first)."""
        if self._telemetry is None and self._telemetry_values is not None:
            R_d, accel_d, velocity_sp, e_R, integral, yaw, horizontal, vertical = self._telemetry_values
            self._telemetry = ControllerTelemetry(
                desired_R_WB=np.array(R_d),
                desired_accel_ned_mps2=np.array(accel_d),
                velocity_setpoint_ned_mps=np.array(velocity_sp),
                attitude_error_rad=np.array(e_R),
                integral_ned_mps2=np.array(integral),
                yaw_setpoint_rad=yaw,
                horizontal_saturated=horizontal,
                vertical_saturated=vertical,
            )
        return self._telemetry

    @property
    def integral_ned_mps2(self) -> np.ndarray:
        """(3,) the velocity-error integrals, world NED [m/s^2]."""
        return np.array([self._integral_ne[0], self._integral_ne[1], -self._integral_up])

    @property
    def yaw_setpoint_rad(self) -> float | None:
        """The heading held [rad], None until the first flying update after a reset."""
        return self._yaw_setpoint_rad

    def update(self, estimate: StateEstimate, command: ControlCommand, dt_s: float) -> Wrench:
        """One control period.

        Args:
            estimate: the state at the start of the period (attitude and rates always valid; the
                translational part may be NaN, in which case that loop holds zero error).
            command: the setpoint of the active flight mode.
            dt_s: time since the previous update [s], for the integrators; the wrench is held for the
                coming period.

        Returns:
            the wrench to apply until the next update.
        """
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be non-negative and finite, got {dt_s}")
        if isinstance(command, MotorsOff):
            return Wrench(0.0, np.zeros(3), motors_on=False)
        if isinstance(command, MotorsIdle):
            return Wrench(self.params.min_thrust_n, np.zeros(3), motors_on=True)

        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = estimate.R_WB.tolist()
        R_WB: Rows3 = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
        if self._yaw_setpoint_rad is None:
            self._yaw_setpoint_rad = euler_321_from_matrix(estimate.R_WB)[2]
        if isinstance(command, TranslationSetpoint):
            R_d, thrust_n = self._translation(estimate, command, R_WB, dt_s)
        elif isinstance(command, AttitudeSetpoint):
            R_d, thrust_n = self._attitude_setpoint(estimate, command, R_WB, dt_s)
        else:
            raise TypeError(f"unknown control command {command!r}")

        w0, w1, w2 = estimate.rates_frd_radps.tolist()
        torque, e_R = self._attitude_loop(R_WB, (w0, w1, w2), R_d, self._yaw_rate_ref)
        thrust_n = min(max(float(thrust_n), self.params.min_thrust_n), self.params.max_thrust_n)
        self._telemetry = None
        self._telemetry_values = (
            R_d,
            self._accel_d,
            self._velocity_sp,
            e_R,
            (self._integral_ne[0], self._integral_ne[1], -self._integral_up),
            self._yaw_setpoint_rad,
            self._horizontal_saturated,
            self._vertical_saturated,
        )
        return Wrench(thrust_n, np.array(torque), motors_on=True)

    # --- outer loop -------------------------------------------------------------------------------

    def _translation(
        self, estimate: StateEstimate, sp: TranslationSetpoint, R_WB: Rows3, dt_s: float
    ) -> tuple[Rows3, float]:
        p = self.params
        ff0, ff1, ff2 = sp.accel_ff_ned_mps2.tolist()
        accel_up = self._vertical_accel(estimate, sp.height_m, sp.climb_rate_mps, -ff2, dt_s)

        # Horizontal: position P (when both sides have a position) feeding a velocity PI.
        vs0, vs1 = sp.velocity_ne_mps.tolist()
        if sp.position_ne_m is not None and estimate.has_position:
            p0, p1 = sp.position_ne_m.tolist()
            e0, e1 = estimate.position_ne_m.tolist()
            k_p = p.position_bandwidth_radps
            vs0, vs1, _ = _clip_norm2(
                vs0 + k_p * (p0 - e0), vs1 + k_p * (p1 - e1), p.max_horizontal_speed_mps
            )
        # Largest horizontal acceleration that keeps the thrust axis within max tilt at this vertical
        # acceleration: tan(tilt) = |a_h| / (g + a_up).
        accel_limit = min(p.max_horizontal_accel_mps2, (GRAVITY_MPS2 + accel_up) * self._tan_max_tilt)
        i0, i1 = self._integral_ne
        if estimate.has_velocity:
            v0, v1, _ = estimate.velocity_ned_mps.tolist()
            e0, e1 = vs0 - v0, vs1 - v1
            k_v = p.velocity_bandwidth_radps
            u0, u1 = k_v * e0 + i0 + ff0, k_v * e1 + i1 + ff1
            a0, a1, saturated = _clip_norm2(u0, u1, accel_limit)
            # Anti-windup: integrate only while that does not push further into the limit.
            if not saturated or e0 * u0 + e1 * u1 < 0:
                k_i = p.velocity_integral_gain
                i0, i1, _ = _clip_norm2(
                    i0 + k_i * e0 * dt_s, i1 + k_i * e1 * dt_s, p.max_horizontal_integral_mps2
                )
                self._integral_ne = (i0, i1)
        else:
            # No velocity: keep the learned wind compensation, fly no horizontal feedback.
            a0, a1, saturated = _clip_norm2(ff0 + i0, ff1 + i1, accel_limit)
        self._horizontal_saturated = saturated
        self._velocity_sp = (vs0, vs1, -self._climb_sp)

        if sp.yaw_rad is not None:
            self._yaw_setpoint_rad = sp.yaw_rad
        else:
            assert self._yaw_setpoint_rad is not None, "update() holds a heading before the loops run"
            self._yaw_setpoint_rad = wrap_pi(self._yaw_setpoint_rad + sp.yaw_rate_radps * dt_s)
        self._yaw_rate_ref = sp.yaw_rate_radps

        self._accel_d = (a0, a1, -accel_up)
        # F_W = m (a_d - g_W)
        m = p.mass_kg
        force_W = (m * (a0 - 0.0), m * (a1 - 0.0), m * (-accel_up - GRAVITY_MPS2))
        R_d = self._attitude_from_force(force_W, self._yaw_setpoint_rad)
        # T = -F_W . (R_WB e3)
        thrust_n = -(force_W[0] * R_WB[0][2] + force_W[1] * R_WB[1][2] + force_W[2] * R_WB[2][2])
        return R_d, thrust_n

    def _vertical_accel(
        self,
        estimate: StateEstimate,
        height_m: float | None,
        climb_rate_mps: float,
        accel_ff_up_mps2: float,
        dt_s: float,
    ) -> float:
        """Upward acceleration from the height and climb-rate loops [m/s^2], saturated."""
        p = self.params
        climb_sp = climb_rate_mps
        if height_m is not None and estimate.has_height:
            climb_sp += p.height_bandwidth_radps * (height_m - estimate.height_m)
            climb_sp = min(max(climb_sp, -p.max_descent_rate_mps), p.max_climb_rate_mps)
        self._climb_sp = climb_sp
        if not math.isfinite(estimate.climb_rate_mps):
            self._vertical_saturated = False
            return min(max(accel_ff_up_mps2 + self._integral_up, -p.max_down_accel_mps2), p.max_up_accel_mps2)
        error = climb_sp - estimate.climb_rate_mps
        unsaturated = p.climb_bandwidth_radps * error + self._integral_up + accel_ff_up_mps2
        accel_up = min(max(unsaturated, -p.max_down_accel_mps2), p.max_up_accel_mps2)
        self._vertical_saturated = accel_up != unsaturated
        if not self._vertical_saturated or error * unsaturated < 0:
            limit = p.max_vertical_integral_mps2
            self._integral_up = min(
                max(self._integral_up + p.climb_integral_gain * error * dt_s, -limit), limit
            )
        return accel_up

    @staticmethod
    def _attitude_from_force(force_W: Vector3, yaw_rad: float) -> Rows3:
        """R_d whose body z points against ``force_W`` and whose x axis heads ``yaw_rad`` (Lee 2010)."""
        f0, f1, f2 = force_W
        norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        b3_d = (-f0 / norm, -f1 / norm, -f2 / norm)
        b1_c = (math.cos(yaw_rad), math.sin(yaw_rad), 0.0)
        c0, c1, c2 = _cross(b3_d, b1_c)
        norm = math.sqrt(
            c0 * c0 + c1 * c1 + c2 * c2
        )  # never zero: the tilt limit keeps b3_d far from horizontal
        b2_d = (c0 / norm, c1 / norm, c2 / norm)
        b1_d = _cross(b2_d, b3_d)
        # The columns b1_d, b2_d, b3_d.
        return (
            (b1_d[0], b2_d[0], b3_d[0]),
            (b1_d[1], b2_d[1], b3_d[1]),
            (b1_d[2], b2_d[2], b3_d[2]),
        )

    def _attitude_setpoint(
        self, estimate: StateEstimate, sp: AttitudeSetpoint, R_WB: Rows3, dt_s: float
    ) -> tuple[Rows3, float]:
        p = self.params
        assert self._yaw_setpoint_rad is not None, "update() holds a heading before the loops run"
        self._yaw_setpoint_rad = wrap_pi(self._yaw_setpoint_rad + sp.yaw_rate_radps * dt_s)
        self._yaw_rate_ref = sp.yaw_rate_radps
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = matrix_from_euler_321(
            sp.roll_rad, sp.pitch_rad, self._yaw_setpoint_rad
        ).tolist()
        R_d: Rows3 = ((d00, d01, d02), (d10, d11, d12), (d20, d21, d22))
        self._horizontal_saturated = False
        if sp.thrust_n is not None:
            self._climb_sp = math.nan
            self._vertical_saturated = False
            self._accel_d = (math.nan, math.nan, math.nan)
            thrust_n = sp.thrust_n
        else:
            assert sp.climb_rate_mps is not None, "an AttitudeSetpoint has a thrust or a climb rate"
            accel_up = self._vertical_accel(estimate, None, sp.climb_rate_mps, 0.0, dt_s)
            self._accel_d = (math.nan, math.nan, -accel_up)
            # Tilt compensation: the vertical component of the thrust must give m (g + a_up); the
            # cosine is floored at the max tilt so that an upset does not ask for full thrust.
            cos_tilt = max(R_WB[2][2], self._cos_max_tilt)
            thrust_n = p.mass_kg * (GRAVITY_MPS2 + accel_up) / cos_tilt
        self._velocity_sp = (math.nan, math.nan, -self._climb_sp)
        return R_d, thrust_n

    # --- inner loop -------------------------------------------------------------------------------

    def _attitude_loop(
        self, R_WB: Rows3, omega_B: Vector3, R_d: Rows3, yaw_rate_ref_radps: float
    ) -> tuple[Vector3, Vector3]:
        """Geometric attitude control on SO(3) (Lee 2010); returns (torque FRD [N m], e_R)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_WB
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = R_d
        # M = R_d^T R (its entries M_ij = sum_k R_d[k][i] R[k][j]); R^T R_d is its transpose.
        m01 = d00 * r01 + d10 * r11 + d20 * r21
        m02 = d00 * r02 + d10 * r12 + d20 * r22
        m10 = d01 * r00 + d11 * r10 + d21 * r20
        m12 = d01 * r02 + d11 * r12 + d21 * r22
        m20 = d02 * r00 + d12 * r10 + d22 * r20
        m21 = d02 * r01 + d12 * r11 + d22 * r21
        m22 = d02 * r02 + d12 * r12 + d22 * r22
        # e_R = 1/2 vee(R_d^T R - R^T R_d), vee(S) = (S[2][1], S[0][2], S[1][0])
        e_R = (0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))
        # omega_d: the commanded yaw rate about the desired body z; the rate of the thrust direction
        # itself is left out (it would need the derivative of the outer loop's output).
        # e_W = omega - R^T R_d omega_d, with omega_d = (0, 0, yaw rate): R^T R_d's last column, M's last row.
        w0, w1, w2 = omega_B
        e_W = (w0 - m20 * yaw_rate_ref_radps, w1 - m21 * yaw_rate_ref_radps, w2 - m22 * yaw_rate_ref_radps)
        J, k_R, k_W = self._J, self._k_R, self._k_W
        gyroscopic = _cross(omega_B, (J[0] * w0, J[1] * w1, J[2] * w2))  # omega x J omega
        # tau = J (-k_R e_R - k_W e_W) + omega x J omega, clipped to the torque limits
        torque = [J[i] * (-k_R[i] * e_R[i] - k_W[i] * e_W[i]) + gyroscopic[i] for i in range(3)]
        limit = self._max_torque
        t0, t1, t2 = (min(max(torque[i], -limit[i]), limit[i]) for i in range(3))
        return (t0, t1, t2), e_R
