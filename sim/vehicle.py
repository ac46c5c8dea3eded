"""Rigid-body dynamics of a small "+" quadrotor, its motor mixer and its contact with the ground.

The airframe is close to the AscTec X-3D-BL of the paper (section 5.1): 53 cm rotor tip to rotor tip,
about 0.65 kg with the autopilot, camera and battery. Frames follow :mod:`protocol.conventions`: world
NED with the ground plane z = 0, body FRD with its origin at the centre of mass.

Rotor layout ("+" configuration), indices as used everywhere in this module::

              0 front (+x_B)
                   |
    3 left (-y_B) -+- 1 right (+y_B)
                   |
              2 back (-x_B)

Front and back spin clockwise seen from above (spin vector along +z_B, which points down); right and
left spin anticlockwise. A rotor's drag torque on the body opposes its spin, so front/back push the
body's yaw towards -z_B and right/left towards +z_B (nose right).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.conventions import GRAVITY_MPS2
from protocol.geometry.rotations import orthonormalised
from sim.state import ATTITUDE, POSITION, RATES, ROTOR_SPEEDS, VELOCITY, VehicleState

#: How often the attitude matrix is re-orthonormalised [steps]. The exponential-map update keeps
#: R_WB orthonormal to rounding error each step; this only stops the rounding from accumulating.
_REORTHONORMALISE_EVERY_STEPS = 500

#: A vehicle resting on the ground lifts off when its net upward acceleration exceeds this [m/s^2].
#: It is far below anything physical and only stops rounding error in an exact hover-thrust balance
#: from toggling contact on and off every step.
_LIFTOFF_THRESHOLD_MPS2 = 1e-9


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the simulated quadrotor (SI units).

    Defaults are chosen to be close to the X-3D-BL of the paper (section 5.1):

    - ``mass_kg = 0.65``: the all-up mass quoted in the paper ("about 650 grams").
    - ``inertia_kgm2 = (0.0050, 0.0050, 0.0090)``: diagonal J_xx, J_yy, J_zz in body FRD [kg m^2],
      typical of a 0.5 m-class quadrotor; J_zz is nearly J_xx + J_yy as for a flat cross.
    - ``arm_m = 0.17``: centre of mass to rotor axis [m]. With 0.19 m (7.5 inch) rotors this gives the
      paper's 2 * 0.17 + 0.19 = 0.53 m tip to tip.
    - ``thrust_coeff = 5.6e-6``: k_f [N / (rad/s)^2], thrust of one rotor = k_f w^2. Hover is then at
      w = sqrt(m g / (4 k_f)) = 533 rad/s (about 5100 rpm) and full thrust is 2.85 times the weight.
    - ``torque_coeff = 1.4e-7``: k_m [N m / (rad/s)^2], drag torque of one rotor = k_m w^2
      (k_m / k_f = 0.025 m, usual for such propellers).
    - ``motor_time_constant_s = 0.025``: first-order lag of a rotor's speed to its command [s].
    - ``rotor_speed_min_radps = 100``: idle speed when armed [rad/s] (the ESC keeps the rotors turning).
    - ``rotor_speed_max_radps = 900``: maximum speed [rad/s].
    - ``rotor_drag_coeff = 1.0662e-4``: c [N / ((m/s) (rad/s))] of the rotor ("induced") drag,
      a horizontal force in the rotor plane F_B[0:2] = -c * sum(w_i) * v_rel_B[0:2]. The value makes the
      drag per unit mass at hover c * 4 * w_hover / m = 0.35 1/s, the figure measured on quadrotors of
      this size; it is why a quadrotor's accelerometer sees wind and sideslip.
    - ``body_drag_area_m2 = 0.01``: C_d A of the airframe [m^2] for the quadratic drag
      F = -1/2 rho C_d A |v_rel| v_rel (isotropic; terminal velocity in a free fall is about 32 m/s).
    - ``air_density_kgpm3 = 1.225``: rho at sea level, ISA [kg/m^3].
    - ``gear_height_m = 0.08``: height of the centre of mass above the ground when resting level [m].
    - ``ground_friction_coeff = 0.6``: Coulomb friction coefficient mu of the landing gear on the ground.
    - ``ground_settle_time_constant_s = 0.05``: time constant [s] with which the landing gear levels the
      airframe and damps its body rates while it rests on the ground (a stiff, well-damped gear).
    """

    mass_kg: float = 0.65
    inertia_kgm2: tuple[float, float, float] = (0.0050, 0.0050, 0.0090)
    arm_m: float = 0.17
    thrust_coeff: float = 5.6e-6
    torque_coeff: float = 1.4e-7
    motor_time_constant_s: float = 0.025
    rotor_speed_min_radps: float = 100.0
    rotor_speed_max_radps: float = 900.0
    rotor_drag_coeff: float = 1.0662e-4
    body_drag_area_m2: float = 0.01
    air_density_kgpm3: float = 1.225
    gear_height_m: float = 0.08
    ground_friction_coeff: float = 0.6
    ground_settle_time_constant_s: float = 0.05

    def __post_init__(self) -> None:
        inertia = tuple(float(j) for j in self.inertia_kgm2)
        if len(inertia) != 3:
            raise ValueError(f"inertia_kgm2 must have 3 diagonal entries, got {len(inertia)}")
        object.__setattr__(self, "inertia_kgm2", inertia)
        positive = (
            "mass_kg",
            "arm_m",
            "thrust_coeff",
            "torque_coeff",
            "motor_time_constant_s",
            "rotor_speed_max_radps",
            "air_density_kgpm3",
            "gear_height_m",
            "ground_settle_time_constant_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        for name in (
            "rotor_speed_min_radps",
            "rotor_drag_coeff",
            "body_drag_area_m2",
            "ground_friction_coeff",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        if any(not (math.isfinite(j) and j > 0) for j in inertia):
            raise ValueError(f"inertia_kgm2 entries must be positive, got {inertia}")
        jx, jy, jz = inertia
        if jx + jy < jz or jy + jz < jx or jz + jx < jy:
            raise ValueError(f"inertia_kgm2 {inertia} violates the triangle inequality of a rigid body")
        if self.rotor_speed_min_radps >= self.rotor_speed_max_radps:
            raise ValueError(
                f"rotor_speed_min_radps ({self.rotor_speed_min_radps}) must be below "
                f"rotor_speed_max_radps ({self.rotor_speed_max_radps})"
            )
        if self.max_thrust_n <= self.weight_n:
            raise ValueError(
                f"rotor_speed_max_radps and thrust_coeff give {self.max_thrust_n:.2f} N of thrust, "
                f"not enough to lift the weight of {self.weight_n:.2f} N"
            )
        if self.hover_rotor_speed_radps <= self.rotor_speed_min_radps:
            raise ValueError(
                "rotor_speed_min_radps must be below the hover speed, or the vehicle cannot land"
            )

    @property
    def weight_n(self) -> float:
        """m g [N]."""
        return self.mass_kg * GRAVITY_MPS2

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with every rotor at full speed [N]."""
        return 4.0 * self.thrust_coeff * self.rotor_speed_max_radps**2

    @property
    def hover_rotor_speed_radps(self) -> float:
        """Speed of each rotor when the thrust balances the weight [rad/s]."""
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coeff))

    @property
    def inertia_matrix_kgm2(self) -> np.ndarray:
        """(3, 3) inertia tensor J about the centre of mass, body FRD [kg m^2]."""
        return np.diag(self.inertia_kgm2)

    @property
    def allocation_matrix(self) -> np.ndarray:
        """(4, 4) A with (thrust_n, tau_x, tau_y, tau_z) = A @ w^2, w the rotor speeds [rad/s].

        Thrust acts along -z_B. tau_x (roll, right side down positive) = l k_f (w_left^2 - w_right^2);
        tau_y (pitch, nose up positive) = l k_f (w_front^2 - w_back^2); tau_z (yaw, nose right positive) =
        k_m (w_right^2 + w_left^2 - w_front^2 - w_back^2).
        """
        kf, km, arm = self.thrust_coeff, self.torque_coeff, self.arm_m
        return np.array(
            [
                [kf, kf, kf, kf],
                [0.0, -arm * kf, 0.0, arm * kf],
                [arm * kf, 0.0, -arm * kf, 0.0],
                [-km, km, -km, km],
            ]
        )


@dataclass(frozen=True)
class Touchdown:
    """One contact of the landing gear with the ground.

    Attributes:
        time_us: simulation time of the first step in contact [us].
        vertical_speed_mps: sink rate when the gear reached the ground [m/s], positive downwards.
        horizontal_speed_mps: ground speed when the gear reached the ground [m/s].
    """

    time_us: int
    vertical_speed_mps: float
    horizontal_speed_mps: float


class MotorMixer:
    """Turns a desired collective thrust and body torque into rotor speed commands, and back.

    The allocation is the exact inverse of :attr:`QuadrotorParams.allocation_matrix`, worked in squared
    rotor speeds u_i = w_i^2, where it is linear. When a rotor would leave [w_min, w_max] the demand is
    reduced in order of importance, so that the vehicle stays controllable:

    1. roll and pitch: the two half-differentials (u_left - u_right) / 2 and (u_front - u_back) / 2 are
       scaled down together, keeping the direction of the tilting torque, until each fits in half the
       available range of u;
    2. yaw: the difference between the mean of the right/left pair and that of the front/back pair is
       clipped to what is left once roll and pitch are met (at any collective thrust);
    3. collective thrust: last, the common mean of u is moved into the range that keeps every rotor
       within its limits with the torques above. The vehicle may briefly climb or sink rather than lose
       attitude control.

    With the "+" layout roll acts only on the right/left pair and pitch only on the front/back pair, so
    these three steps have closed forms and the result is the exact demand whenever it is feasible.
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params
        self._u_min = params.rotor_speed_min_radps**2
        self._u_max = params.rotor_speed_max_radps**2
        self._allocation = params.allocation_matrix

    def speeds_from_wrench(self, thrust_n: float, torque_B_nm: np.ndarray, armed: bool) -> np.ndarray:
        """Rotor speed commands (4,) [rad/s] for a thrust [N] along -z_B and a torque (3,) [N m] in body FRD.

        Disarmed: all zero. Armed: every speed in [rotor_speed_min_radps, rotor_speed_max_radps],
        saturated as described in the class docstring.
        """
        return np.array(self.speeds_from_wrench_floats(thrust_n, torque_B_nm, armed))

    def speeds_from_wrench_floats(
        self, thrust_n: float, torque_B_nm: np.ndarray | tuple[float, float, float], armed: bool
    ) -> tuple[float, float, float, float]:
        """:meth:`speeds_from_wrench` as four floats, for the physics step, which works on floats (and
        on floats itself: numpy's per-call cost on four values would be most of the work)."""
        if not armed:
            return (0.0, 0.0, 0.0, 0.0)
        tau_x, tau_y, tau_z = _as_floats(torque_B_nm)
        thrust_n = float(thrust_n)
        if not (
            math.isfinite(thrust_n) and math.isfinite(tau_x) and math.isfinite(tau_y) and math.isfinite(tau_z)
        ):
            raise ValueError(f"thrust_n and torque_B_nm must be finite, got {thrust_n}, {torque_B_nm}")
        p = self.params
        u_min, u_max = self._u_min, self._u_max
        half_range = 0.5 * (u_max - u_min)

        # Demands in squared-speed units.
        roll_half_diff = 0.5 * tau_x / (p.arm_m * p.thrust_coeff)  # (u_left - u_right) / 2
        pitch_half_diff = 0.5 * tau_y / (p.arm_m * p.thrust_coeff)  # (u_front - u_back) / 2
        yaw_half_diff = 0.25 * tau_z / p.torque_coeff  # (mean u_right,left - mean u_front,back) / 2
        mean_u = 0.25 * thrust_n / p.thrust_coeff

        # 1. Roll and pitch, scaled together so the tilting torque keeps its direction.
        largest = max(abs(roll_half_diff), abs(pitch_half_diff))
        if largest > half_range:
            scale = half_range / largest
            roll_half_diff *= scale
            pitch_half_diff *= scale

        # Each pair's mean must leave room for its differential.
        front_back_lo = u_min + abs(pitch_half_diff)
        front_back_hi = u_max - abs(pitch_half_diff)
        right_left_lo = u_min + abs(roll_half_diff)
        right_left_hi = u_max - abs(roll_half_diff)

        # 2. Yaw: pair means differ by 2 * yaw_half_diff; clip to what any thrust allows.
        yaw_half_diff = min(
            max(yaw_half_diff, 0.5 * (right_left_lo - front_back_hi)),
            0.5 * (right_left_hi - front_back_lo),
        )

        # 3. Collective thrust: the common mean that keeps both pairs in range.
        mean_lo = max(front_back_lo + yaw_half_diff, right_left_lo - yaw_half_diff)
        mean_hi = min(front_back_hi + yaw_half_diff, right_left_hi - yaw_half_diff)
        mean_u = min(max(mean_u, mean_lo), mean_hi)

        front_back_mean = mean_u - yaw_half_diff
        right_left_mean = mean_u + yaw_half_diff
        # The clip only absorbs rounding at the limits.
        return (
            math.sqrt(min(max(front_back_mean + pitch_half_diff, u_min), u_max)),  # front
            math.sqrt(min(max(right_left_mean - roll_half_diff, u_min), u_max)),  # right
            math.sqrt(min(max(front_back_mean - pitch_half_diff, u_min), u_max)),  # back
            math.sqrt(min(max(right_left_mean + roll_half_diff, u_min), u_max)),  # left
        )

    def wrench_from_speeds(self, rotor_speed_radps: np.ndarray) -> tuple[float, np.ndarray]:
        """(thrust_n along -z_B, torque_B_nm (3,) body FRD) produced by rotor speeds (4,) [rad/s]."""
        w = np.asarray(rotor_speed_radps, dtype=float)
        if w.shape != (4,):
            raise ValueError(f"rotor_speed_radps must have shape (4,), got {w.shape}")
        wrench = self._allocation @ (w * w)
        return float(wrench[0]), wrench[1:].copy()

    def hover_speeds(self) -> np.ndarray:
        """(4,) rotor speeds [rad/s] whose thrust balances the weight with no torque."""
        return np.full(4, self.params.hover_rotor_speed_radps)


def resting_state(params: QuadrotorParams) -> VehicleState:
    """Vehicle resting level on the ground at the world origin, rotors stopped."""
    return VehicleState(position_W=np.array([0.0, 0.0, -params.gear_height_m]), on_ground=True)


def hovering_state(params: QuadrotorParams, position_W: np.ndarray, time_us: int = 0) -> VehicleState:
    """Vehicle level and at rest at ``position_W`` (3,) world NED [m], rotors at hover speed."""
    return VehicleState(
        time_us=time_us,
        position_W=np.array(position_W, dtype=float),
        rotor_speed_radps=np.full(4, params.hover_rotor_speed_radps),
        on_ground=False,
    )


@dataclass
class _StepConstants:
    """What :meth:`Quadrotor.step` needs that depends only on the parameters and the step length:
    the factors of the exact discretisations, and products of parameters (each grouped as the
    step's expressions group it, so that the arithmetic is the same)."""

    dt_us: int
    dt_s: float
    half_dt_s: float
    inv_dt: float  # 1 / dt [1/s]
    motor_gain: float  # 1 - exp(-dt / tau_motor)
    settle_decay: float  # exp(-dt / tau_settle)
    settle_gain: float  # 1 - settle_decay
    roll_pitch_gain: float  # l k_f [N m / (rad/s)^2]
    minus_rotor_drag: float  # -c
    minus_half_rho_cd_a: float  # -1/2 rho C_d A [kg/m]
    inv_mass: float  # 1 / m [1/kg]


class Quadrotor:
    """6-DOF rigid-body quadrotor with first-order motors, rotor and body drag, and ground contact.

    ``state`` (:class:`sim.state.VehicleState`) is the true state; :meth:`step` replaces its arrays by
    new ones each step (an array read from an earlier state is a snapshot and never changes).

    Integration (fixed step, 2 ms at the simulator's 500 Hz): rotor speeds follow their commands through
    the exact discretisation of the first-order lag; forces and torques are then evaluated once and held
    over the step (zero-order hold, as the commands are), and the kinematics are integrated exactly for
    that held acceleration: v' = v + a dt, p' = p + (v + v') / 2 dt, R' = R exp([(omega + omega') / 2 dt]x)
    (Rodrigues, so R stays a rotation). The body rates take Euler's equations by the explicit midpoint
    rule, because the gyroscopic term omega x J omega depends on them and plain Euler would pump energy
    into a tumbling body. The scheme is semi-implicit (positions and attitude use the updated rates),
    exact for a free fall in vacuum or a constant angular acceleration, and stable with a wide margin at
    2 ms: the fastest dynamics are the 25 ms motor lag (discretised exactly) and the drag poles
    (0.35 1/s); rotations at a few rad/s are resolved with tens to hundreds of steps per radian.

    Ground contact is a non-penetration constraint (see :meth:`step`), not a spring, so it needs no small
    step and cannot bounce.
    """

    def __init__(self, params: QuadrotorParams, state: VehicleState | None = None) -> None:
        self.params = params
        self.state = resting_state(params) if state is None else state
        self.touchdowns: list[Touchdown] = []
        self._steps_since_orthonormalisation = 0
        self._constants: _StepConstants | None = None

    def _step_constants(self, dt_us: int) -> _StepConstants:
        constants = self._constants
        if constants is None or constants.dt_us != dt_us:
            if not (isinstance(dt_us, int | np.integer) and dt_us > 0):
                raise ValueError(f"dt_us must be a positive integer, got {dt_us!r}")
            p = self.params
            dt_s = dt_us * 1e-6
            settle_decay = math.exp(-dt_s / p.ground_settle_time_constant_s)
            constants = _StepConstants(
                dt_us=dt_us,
                dt_s=dt_s,
                half_dt_s=0.5 * dt_s,
                inv_dt=1.0 / dt_s,
                motor_gain=-math.expm1(-dt_s / p.motor_time_constant_s),
                settle_decay=settle_decay,
                settle_gain=1.0 - settle_decay,
                roll_pitch_gain=p.arm_m * p.thrust_coeff,
                minus_rotor_drag=-p.rotor_drag_coeff,
                minus_half_rho_cd_a=-0.5 * p.air_density_kgpm3 * p.body_drag_area_m2,
                inv_mass=1.0 / p.mass_kg,
            )
            self._constants = constants
        return constants

    def step(
        self,
        dt_us: int,
        rotor_speed_cmd_radps: np.ndarray | tuple[float, ...],
        wind_W: np.ndarray | tuple[float, ...],
    ) -> None:
        """Advance ``self.state`` by ``dt_us`` [us].

        Args:
            dt_us: step length [us], positive.
            rotor_speed_cmd_radps: (4,) rotor speed commands [rad/s] (front, right, back, left), held over
                the step; clipped to [0, rotor_speed_max_radps] as the speed controllers would. An array
                or a tuple of floats (which saves converting one at every step).
            wind_W: (3,) wind velocity at the vehicle, world NED [m/s], held over the step; an array or
                a tuple of floats.

        Ground contact (the ground is z = 0; contact while the centre of mass is at or below
        ``gear_height_m`` above it): the centre of mass is held at gear height, downward velocity is
        removed, horizontal velocity is removed by Coulomb friction (impulse up to mu times the normal
        impulse), and the gear levels the airframe and damps its body rates, until the net vertical force
        points up (lift-off). Each new contact is appended to ``touchdowns``.

        Written out on floats: at 500 Hz numpy's per-call cost on 3-vectors and 3x3 matrices (about
        1 us a call) would be several times the arithmetic. The state is read and written as floats
        too (:meth:`sim.state.VehicleState.floats`).
        """
        k = self._constants
        if k is None or k.dt_us != dt_us:
            k = self._step_constants(dt_us)
        dt = k.dt_s
        p = self.params
        s = self.state
        jx, jy, jz = p.inertia_kgm2
        gear_z = -p.gear_height_m

        x = s.floats()
        px, py, pz = x[POSITION]
        vx, vy, vz = x[VELOCITY]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[ATTITUDE]
        wx, wy, wz = x[RATES]
        w0, w1, w2, w3 = x[ROTOR_SPEEDS]
        c0, c1, c2, c3 = (
            rotor_speed_cmd_radps
            if type(rotor_speed_cmd_radps) is tuple
            else _as_floats(rotor_speed_cmd_radps)
        )
        wind_x, wind_y, wind_z = wind_W if type(wind_W) is tuple else _as_floats(wind_W)

        # Motors: exact first-order lag towards the (clipped) command.
        w_max = p.rotor_speed_max_radps
        gain = k.motor_gain
        w0 += gain * (min(max(c0, 0.0), w_max) - w0)
        w1 += gain * (min(max(c1, 0.0), w_max) - w1)
        w2 += gain * (min(max(c2, 0.0), w_max) - w2)
        w3 += gain * (min(max(c3, 0.0), w_max) - w3)
        u0, u1, u2, u3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3

        # Rotor wrench in body FRD.
        thrust = p.thrust_coeff * (u0 + u1 + u2 + u3)
        tau_x = k.roll_pitch_gain * (u3 - u1)
        tau_y = k.roll_pitch_gain * (u0 - u2)
        tau_z = p.torque_coeff * (u1 + u3 - u0 - u2)

        # Air-relative velocity, world and body.
        vrel_x, vrel_y, vrel_z = vx - wind_x, vy - wind_y, vz - wind_z
        vb_x = r00 * vrel_x + r10 * vrel_y + r20 * vrel_z
        vb_y = r01 * vrel_x + r11 * vrel_y + r21 * vrel_z

        # Body-frame force: thrust along -z_B, rotor drag in the rotor plane.
        rotor_drag = k.minus_rotor_drag * (w0 + w1 + w2 + w3)
        fb_x = rotor_drag * vb_x
        fb_y = rotor_drag * vb_y
        fb_z = -thrust

        # Quadratic airframe drag, world frame (isotropic).
        airspeed = math.sqrt(vrel_x * vrel_x + vrel_y * vrel_y + vrel_z * vrel_z)
        body_drag = k.minus_half_rho_cd_a * airspeed

        # Free-flight acceleration, world NED.
        inv_mass = k.inv_mass
        acc_x = (r00 * fb_x + r01 * fb_y + r02 * fb_z + body_drag * vrel_x) * inv_mass
        acc_y = (r10 * fb_x + r11 * fb_y + r12 * fb_z + body_drag * vrel_y) * inv_mass
        acc_z = (r20 * fb_x + r21 * fb_y + r22 * fb_z + body_drag * vrel_z) * inv_mass + GRAVITY_MPS2

        was_on_ground = s.on_ground and pz >= gear_z
        holds_on_ground = was_on_ground and acc_z > -_LIFTOFF_THRESHOLD_MPS2

        vx_new = vx + acc_x * dt
        vy_new = vy + acc_y * dt
        vz_new = vz + acc_z * dt
        pz_new = pz + 0.5 * (vz + vz_new) * dt
        in_contact = holds_on_ground or (not was_on_ground and pz_new >= gear_z)

        if in_contact:
            if not was_on_ground:
                self._record_touchdown(s.time_us + dt_us, vx, vy, vz, acc_z, gear_z - pz)
            # Normal impulse per unit mass: all the downward velocity the ground removes in this step.
            normal_impulse = max(vz_new, 0.0)
            vz_new = 0.0
            pz_new = gear_z
            speed_h = math.sqrt(vx_new * vx_new + vy_new * vy_new)
            friction_impulse = p.ground_friction_coeff * normal_impulse
            if speed_h <= friction_impulse:
                vx_new = vy_new = 0.0
            else:
                slip = 1.0 - friction_impulse / speed_h
                vx_new *= slip
                vy_new *= slip
            # The gear holds the airframe: rotor torques are reacted, rates die out.
            decay = k.settle_decay
            wx_new, wy_new, wz_new = wx * decay, wy * decay, wz * decay
        else:
            # Euler's equations J domega/dt = tau - omega x J omega, by the explicit midpoint rule: plain
            # Euler would grow the gyroscopic nutation by about (rate dt)^2 / 2 per step.
            hx, hy, hz = jx * wx, jy * wy, jz * wz
            half_dt = k.half_dt_s
            wx_mid = wx + (tau_x - (wy * hz - wz * hy)) / jx * half_dt
            wy_mid = wy + (tau_y - (wz * hx - wx * hz)) / jy * half_dt
            wz_mid = wz + (tau_z - (wx * hy - wy * hx)) / jz * half_dt
            hx, hy, hz = jx * wx_mid, jy * wy_mid, jz * wz_mid
            wx_new = wx + (tau_x - (wy_mid * hz - wz_mid * hy)) / jx * dt
            wy_new = wy + (tau_y - (wz_mid * hx - wx_mid * hz)) / jy * dt
            wz_new = wz + (tau_z - (wx_mid * hy - wy_mid * hx)) / jz * dt

        px_new = px + 0.5 * (vx + vx_new) * dt
        py_new = py + 0.5 * (vy + vy_new) * dt

        # Attitude: R' = R exp([phi]x), phi the rotation vector over the step (Rodrigues).
        phi_x = 0.5 * (wx + wx_new) * dt
        phi_y = 0.5 * (wy + wy_new) * dt
        phi_z = 0.5 * (wz + wz_new) * dt
        angle_sq = phi_x * phi_x + phi_y * phi_y + phi_z * phi_z
        if angle_sq > 0.0:
            if angle_sq > 1e-8:
                angle = math.sqrt(angle_sq)
                a = math.sin(angle) / angle
                b = (1.0 - math.cos(angle)) / angle_sq
            else:  # Taylor series; exact to rounding for such small angles
                a = 1.0 - angle_sq / 6.0
                b = 0.5 - angle_sq / 24.0
            # exp([phi]x) = I + a [phi]x + b [phi]x^2, with [phi]x^2 = phi phi^T - |phi|^2 I.
            e00 = 1.0 + b * (phi_x * phi_x - angle_sq)
            e11 = 1.0 + b * (phi_y * phi_y - angle_sq)
            e22 = 1.0 + b * (phi_z * phi_z - angle_sq)
            bxy, bxz, byz = b * phi_x * phi_y, b * phi_x * phi_z, b * phi_y * phi_z
            e01, e10 = bxy - a * phi_z, bxy + a * phi_z
            e02, e20 = bxz + a * phi_y, bxz - a * phi_y
            e12, e21 = byz - a * phi_x, byz + a * phi_x
            r00, r01, r02 = (
                r00 * e00 + r01 * e10 + r02 * e20,
                r00 * e01 + r01 * e11 + r02 * e21,
                r00 * e02 + r01 * e12 + r02 * e22,
            )
            r10, r11, r12 = (
                r10 * e00 + r11 * e10 + r12 * e20,
                r10 * e01 + r11 * e11 + r12 * e21,
                r10 * e02 + r11 * e12 + r12 * e22,
            )
            r20, r21, r22 = (
                r20 * e00 + r21 * e10 + r22 * e20,
                r20 * e01 + r21 * e11 + r22 * e21,
                r20 * e02 + r21 * e12 + r22 * e22,
            )

        R_WB: tuple[float, ...] = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
        if in_contact and (r02 != 0.0 or r12 != 0.0):
            R_WB = _tilted_towards_level(R_WB, k.settle_gain)
        self._steps_since_orthonormalisation += 1
        if self._steps_since_orthonormalisation >= _REORTHONORMALISE_EVERY_STEPS:
            R_WB = tuple(orthonormalised(np.array(R_WB).reshape(3, 3)).ravel().tolist())
            self._steps_since_orthonormalisation = 0

        # What the vehicle actually did over the step (includes the ground's reaction).
        inv_dt = k.inv_dt
        acc_x = (vx_new - vx) * inv_dt
        acc_y = (vy_new - vy) * inv_dt
        acc_z = (vz_new - vz) * inv_dt
        sf_x, sf_y, sf_z = acc_x, acc_y, acc_z - GRAVITY_MPS2
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_WB

        # One flat tuple in the layout of sim.state.VehicleState.floats.
        # fmt: off
        values = (
            px_new, py_new, pz_new,
            vx_new, vy_new, vz_new,
            r00, r01, r02, r10, r11, r12, r20, r21, r22,
            wx_new, wy_new, wz_new,
            acc_x, acc_y, acc_z,
            r00 * sf_x + r10 * sf_y + r20 * sf_z,
            r01 * sf_x + r11 * sf_y + r21 * sf_z,
            r02 * sf_x + r12 * sf_y + r22 * sf_z,
            w0, w1, w2, w3,
            wind_x, wind_y, wind_z,
        )
        # fmt: on
        s.set_floats(s.time_us + dt_us, in_contact, values)

    def _record_touchdown(
        self, time_us: int, vx: float, vy: float, vz: float, acc_z: float, drop_m: float
    ) -> None:
        """Append a touchdown; the sink rate is extrapolated to the instant the gear meets the ground."""
        sink_sq = vz * vz + 2.0 * acc_z * max(drop_m, 0.0)
        self.touchdowns.append(
            Touchdown(
                time_us=int(time_us),
                vertical_speed_mps=math.copysign(math.sqrt(abs(sink_sq)), sink_sq),
                horizontal_speed_mps=math.hypot(vx, vy),
            )
        )


def _as_floats(vector: np.ndarray | tuple[float, ...]) -> tuple[float, ...] | list[float]:
    """A vector's entries as Python floats: a tuple as it is, anything else through numpy."""
    if type(vector) is tuple:
        return vector
    values: list[float] = np.asarray(vector, dtype=float).tolist()
    return values


def _tilted_towards_level(R_WB: tuple[float, ...], fraction: float) -> tuple[float, ...]:
    """R_WB (row-major, 9 floats) turned by ``fraction`` of its tilt about the horizontal world axis that
    levels it.

    The smallest rotation that takes the body z axis to world down leaves the heading unchanged.
    On floats, as the step that calls it at every step on the ground.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R_WB
    b3_x, b3_y, b3_z = r02, r12, r22
    # axis = b3 x e3 = (b3_y, -b3_x, 0); |axis| = sin(tilt).
    sin_tilt = math.hypot(b3_x, b3_y)
    if sin_tilt == 0.0:
        return R_WB
    turn = fraction * math.atan2(sin_tilt, b3_z)
    n_x, n_y = b3_y / sin_tilt, -b3_x / sin_tilt
    c, s = math.cos(turn), math.sin(turn)
    # Rodrigues about the horizontal unit axis (n_x, n_y, 0): T R_WB with
    # T = [[c + n_x^2 (1 - c), n_x n_y (1 - c), n_y s], [n_x n_y (1 - c), c + n_y^2 (1 - c), -n_x s],
    #      [-n_y s, n_x s, c]].
    t00, t01, t02 = c + n_x * n_x * (1 - c), n_x * n_y * (1 - c), n_y * s
    t10, t11, t12 = n_x * n_y * (1 - c), c + n_y * n_y * (1 - c), -n_x * s
    t20, t21, t22 = -n_y * s, n_x * s, c
    return (
        t00 * r00 + t01 * r10 + t02 * r20,
        t00 * r01 + t01 * r11 + t02 * r21,
        t00 * r02 + t01 * r12 + t02 * r22,
        t10 * r00 + t11 * r10 + t12 * r20,
        t10 * r01 + t11 * r11 + t12 * r21,
        t10 * r02 + t11 * r12 + t12 * r22,
        t20 * r00 + t21 * r10 + t22 * r20,
        t20 * r01 + t21 * r11 + t22 * r21,
        t20 * r02 + t21 * r12 + t22 * r22,
    )
