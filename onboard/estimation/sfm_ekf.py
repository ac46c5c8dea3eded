"""Motion and structure from the translational flow: the third of the paper's nested filters (section 4.3).

State (16,)::

    X = (V_B (3) [m/s], Z_1..Z_9 (9) [m], b_baro (1) [m], theta_W (2) [rad], b_az (1) [m/s^2])

V_B is the velocity of the body origin in body (FRD) axes, the paper's "body-axis velocities"; Z_i is
the depth along the optical axis, from the centre of projection, of the ground seen at the nominal
centre of image region i (protocol.camera). The paper's state is (V, Z_1..Z_N); three error states are
added, because without them the filter's covariance is a fiction and its height drifts:

- b_baro, the error of the barometric height since it was referenced: a slow drift (weather, the
  sensor's temperature) of tenths of a metre over minutes, a first-order Gauss-Markov process.
- theta_W, the tilt error of the AHRS attitude (the x, y components of the small world-frame rotation
  taking the AHRS attitude to the true one, onboard.estimation.ahrs's convention): an AHRS levelled by the
  accelerometer is pulled towards level whenever a multirotor accelerates, by half a degree to a
  degree for seconds afterwards. It leaks gravity into eq. 16 (g sin 0.5 deg = 0.09 m/s^2, far more
  than the accelerometer's own bias, which it also absorbs), and it turns the horizontal velocity into
  a false climb rate in eq. 17 (0.5 deg at 0.5 m/s is 4 mm/s, 0.1 m in 25 s). A Gauss-Markov process
  whose noise grows while the horizontal specific force changes (what moves the AHRS's error); the
  flow observes it through the velocity it integrates into, the barometer through the climb rate.
- b_az, the accelerometer's bias along the body z axis, which the tilt does not explain.

Prediction (eqs. 16-18), with the IMU sample that covers the step: its specific force f_B, the AHRS
attitude R_WB and bias-corrected rates omega_B. n_B = R_WB^T e_down is the world's down in body axes
(the AHRS's), n_B - R_WB^T (theta x e_down) the true one, r_i the body-axis ray of region i scaled to
Z_C = 1, d_i = n_B . r_i the world-down component of that ray, t_B the camera's position on the body:

    dV_B/dt = f_B - b_az e_z + g (n_B - R_WB^T (theta x e_down)) - omega_B x V_B          (eq. 16)
    dZ_i/dt = ( -(n_B - R_WB^T (theta x e_down)) . (V_B + omega_B x t_B)
                + Z_i r_i . (omega_B x n_B) ) / d_i                                       (eq. 17)
    db_baro/dt = -b_baro / tau_baro,  dtheta/dt = -theta / tau_tilt,  db_az/dt = 0  (plus noises)

Eq. 16 is the paper's V_k+1 = V_k + gamma_k with gamma the acceleration in body axes: the specific
force plus gravity rotated into body axes, and the term -omega x V because the body axes rotate. Eq. 17
is the paper's Z_k+1 = Z_k - dt V_z for the depth at a fixed pixel over a flat ground, written for a
tilted and rotating camera: the height falls at the world-down velocity n . V, and a ray's depth along
the optical axis is the height over d_i, which changes as the camera rotates; for a level camera that
does not rotate it is exactly the paper's (the ground's relief goes into the noise, as in the paper).
The model is linear in X but for the products of theta with V in eq. 17; the covariance is propagated
with its Jacobian (eq. 18, X_k+1 = A X_k + B gamma_k, first order in dt = 20 ms). theta's effect on
d_i is left out (second order). A specific force beyond ``max_specific_force_mps2`` (a touchdown
sampled at its peak) is replaced by the previous sample's, with the velocity's variance raised.

Measurements:

- the translational flow from the fusion KF (eqs. 19-20) at the image points of the flow field, with
  the camera's velocity V_C = R_CB (V_B + omega_B x t_B):

      g_i(X) = 1 / (beta Z_i) (-V_Cx + beta x_i V_Cz, -V_Cy + beta y_i V_Cz)

  (the paper's 1 + beta Z is beta Z with our depth from the centre of projection, protocol.camera).
  Each vector is gated alone, its normalised innovation squared (2 dof) against ``flow_gate_nis``;
  the vectors that pass are used together, with the full covariance the fusion KF gives them. When
  every vector has been gated for ``flow_reject_timeout_s`` the filter gives way (it is more likely
  wrong than nine vectors that agree). An update that moves the state far (a start, a recovery) is
  redone as an iterated EKF: the flow's Jacobian in Z is proportional to V, so linearised at V = 0 it
  would declare the velocity known whatever the depth. A residual of the first-order update remains:
  its depth Jacobian -g/Z and its innovation both carry the velocity estimate's error, which on average
  pushes the depths up by P_ZZ s^2 E[e_V^2] / Z (s = 1 / (beta Z)), and the barometer's drift state
  lets the scale follow it (about +2 % a minute in a hover at these noise levels); a velocity process
  noise above the true input error makes it larger, so the noise model is kept honest.
- the barometric height (section 5.2), the measurement that fixes the scale: over a flat ground the
  camera's height is Z_i d_i at every region, so the barometer measures their mean plus b_baro.
  Without it only the ratio V / Z is observable at constant velocity (scaling V and every Z_i together
  leaves the flow unchanged); the IMU acceleration fixes the scale too, but only while the vehicle
  accelerates.

- at rest on the ground, V = 0 and the depths of the ground seen from the landing gear
  (:meth:`SfmEkf.update_at_rest`, a zero-velocity update): standing, the filter learns the
  barometer's offset, the AHRS's tilt error and the accelerometer's bias before take-off.

Every update uses the Joseph form the paper gives, P = (I - KC) P (I - KC)^T + K Sigma K^T
(:func:`onboard.estimation.kalman_update.joseph_update`), and the gates give way as every onboard
filter's do (:class:`onboard.estimation.give_way_gate.GiveWayGate`). After each update the filter keeps
its prior, innovation, innovation covariance and gain (``last_flow``, ``last_baro``, an
:class:`~onboard.estimation.kalman_update.UpdateInfo`). The layout of X is named at the top of the module
(``VELOCITY``, ``DEPTHS``, ``BARO_BIAS``, ``TILT``, ``ACCEL_Z_BIAS``), and used by name everywhere.
The linear algebra is LAPACK's Cholesky (scipy.linalg.lapack.dposv): numpy.linalg.solve costs nearly
twice as much on these 10-20 row systems, and this runs at 50 Hz in 200-second lockstep flights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dposv

from onboard.estimation.give_way_gate import GateVerdict, GiveWayGate
from onboard.estimation.kalman_update import UpdateInfo, joseph_update, joseph_update_scalar
from protocol.camera import N_REGIONS, CameraModel
from protocol.conventions import GRAVITY_MPS2, US_PER_S

# The layout of X (module docstring), by name wherever the state is taken apart.
#: V_B (3) [m/s], body FRD, and its components.
VELOCITY = slice(0, 3)
VELOCITY_X, VELOCITY_Y, VELOCITY_Z = 0, 1, 2
#: Z_1..Z_9 (9) [m], in the order of protocol.camera's regions.
DEPTHS = slice(3, 3 + N_REGIONS)
#: Each region's depth index in X, (9,) read-only: ``X[DEPTH_INDICES[i]]`` is Z of region i.
DEPTH_INDICES = np.arange(DEPTHS.start, DEPTHS.stop)
DEPTH_INDICES.flags.writeable = False
#: b_baro [m].
BARO_BIAS = DEPTHS.stop
#: theta_W (2) [rad], the AHRS's tilt error about world north (x) and east (y).
TILT_X = BARO_BIAS + 1
TILT_Y = TILT_X + 1
TILT = slice(TILT_X, TILT_Y + 1)
#: b_az [m/s^2].
ACCEL_Z_BIAS = TILT_Y + 1
N_STATE = ACCEL_Z_BIAS + 1

_I = np.eye(N_STATE)
_I.flags.writeable = False
_DIAGONAL = np.diag_indices(N_STATE)
#: The diagonal of a (16, 16) matrix, and the depths' part of it, in its flattened (reshape(-1)) view:
#: a strided slice, cheaper than the index arrays of np.diag_indices.
_DIAGONAL_FLAT = slice(0, N_STATE * N_STATE, N_STATE + 1)
_DEPTH_DIAGONAL_FLAT = slice(DEPTHS.start * (N_STATE + 1), DEPTHS.stop * (N_STATE + 1), N_STATE + 1)
#: The columns of the velocity and the tilt error, for A's velocity rows (eq. 16).
_VELOCITY_AND_TILT = np.array([*range(VELOCITY.start, VELOCITY.stop), TILT_X, TILT_Y])
_VELOCITY_AND_TILT.flags.writeable = False
_VELOCITY_DIAGONAL = (np.arange(VELOCITY.start, VELOCITY.stop), np.arange(VELOCITY.start, VELOCITY.stop))
_ALL_REGIONS = np.arange(N_REGIONS)
_ALL_REGIONS.flags.writeable = False
#: H's depth entries when every region is measured: (rows of x, rows of y, columns).
_DEPTH_ENTRIES_ALL = (2 * _ALL_REGIONS, 2 * _ALL_REGIONS + 1, DEPTH_INDICES)


@dataclass(frozen=True)
class SfmEkfParams:
    """Noise model, gates and limits of the SFM EKF.

    Attributes:
        accel_noise_mps2_per_rthz: white-noise density of the acceleration input [m/s^2/sqrt(Hz)], the
            velocity random walk of eq. 16: the accelerometer's own 0.004 (MPU-6000 class) and the
            vibration left after the IMU's filter: 0.01. Not larger than the truth: a velocity
            process noise above the real input error makes the velocity estimate wander more than the
            vehicle, and the flow updates then explain part of that by larger depths, a bias
            that accumulates (tests/test_sfm_ekf.py shows it).
        tilt_random_walk_rad_per_rts: random walk of each component of the AHRS tilt error theta
            when the vehicle does not accelerate [rad/sqrt(s)]: 0.001 (0.06 deg/sqrt(s)).
        tilt_random_walk_per_accel: its growth with the change of the horizontal specific force
            [rad/sqrt(s) per m/s^2]. An accelerometer-levelled AHRS takes the horizontal specific
            force (R_WB f_B)_xy for tilt and settles on it over seconds, so its error moves while that
            force differs from its recent mean (low-passed over ``ahrs_settling_time_s``), and not in
            a steady flight, where the rotor drag holds it constant. A compromise, 0.035: the
            simulated AHRS's error swings by 1.4 deg at 1 deg/s when the horizontal specific force
            swings by 0.16 m/s^2 (a hover with 0.3 m excursions), which 0.1 would cover (a coasting
            velocity's NEES of 1.1 for 3 dof; 5 with 0.035, 13 with 0.02); but a larger velocity
            process noise feeds the upward bias of the depths of the module docstring, and over a
            200 s hover in turbulence the height's RMS error is 0.02 m with 0.02, 0.04 m with 0.035
            and 0.1 m with 0.1 (bench/vision.py, the shadow flights).
        ahrs_settling_time_s: that low-pass's time constant [s]: 5 s, the simulated AHRS's.
        tilt_time_constant_s: its correlation time [s]: 30 s, the AHRS's accelerometer correction
            bringing it back once the manoeuvre ends.
        accel_z_bias_random_walk_mps2_per_rts: random walk of b_az [m/s^2/sqrt(s)]: the
            accelerometer's in-run drift (3e-4) and the scale factor under changing thrust: 0.005.
        relief_m_per_rtm: random walk of each depth per metre flown over the ground [m/sqrt(m)]
            (eq. 17's w_z): over a static ground the depth at a fixed pixel departs from the flat
            model only as new ground passes under it (grass, a kerb, a box): 0.02, 2 cm after 1 m,
            4 cm after 4 m. A noise that did not scale with the distance would let the depths wander
            in a hover, where the flow says nothing about them, and each flow update would then push
            them up (it explains part of any velocity error by a larger depth).
        depth_random_walk_m_per_rts: the depths' random walk at rest [m/sqrt(s)]: 2 mm/sqrt(s) (the
            vehicle's own vibration, grass moving in the downwash).
        baro_noise_m: white noise of one barometric height sample [m] (MS5611 at its highest
            oversampling: 0.012 hPa, 0.1 m).
        baro_drift_sigma_m: stationary std of b_baro [m]: 0.3 m (weather, thermal drift, airflow
            around the board), as the simulated sensor.
        baro_drift_time_constant_s: its correlation time [s]: 300 s.
        initial_velocity_sigma_mps: std of each velocity component at the initialisation on the
            ground [m/s] (at rest on the landing gear; the spinning rotors shake it a little).
        rest_velocity_sigma_mps: std of each component of the zero-velocity measurement at rest
            (:meth:`SfmEkf.update_at_rest`) [m/s]: 0.01.
        initial_height_sigma_m: std of the camera's height at the initialisation [m] (the landing gear
            on grass or a carpet).
        initial_depth_sigma_m: std of each depth beyond the common height error [m].
        initial_baro_bias_sigma_m: std of b_baro at the initialisation [m]: the reference is one
            pressure sample, 0.1 m.
        initial_tilt_sigma_rad: std of each tilt-error component at the initialisation [rad]: 0.5 deg,
            the AHRS at rest (the accelerometer's calibrated bias of 0.05 m/s^2 looks like 0.3 deg).
        initial_accel_z_bias_sigma_mps2: std of b_az at the initialisation [m/s^2]: 0.05, the
            calibrated bias.
        flow_gate_nis: chi-square gate of one flow vector's innovation (2 dof): 13.82, the 99.9 %
            quantile.
        baro_gate_nis: chi-square gate of a barometric height (1 dof): 10.83, the 99.9 % quantile.
        flow_reject_timeout_s: after this long with every flow vector gated [s], the estimate is more
            likely wrong than nine vectors that agree with each other (an outlier hits a vector or two):
            the velocity covariance is inflated by the velocity error the innovations imply and they
            are used. 0.25 s, the third flow field in a row: long enough to ride out one bad field,
            short enough for a touchdown the IMU did not see (its point samples can miss the 2 ms
            stop of the landing gear).
        baro_reject_timeout_s: the same for the barometer [s]: 1 s.
        min_depth_m: the depths are kept above this [m] (the camera cannot be below the ground).
        min_ray_down: the smallest world-down component of a region's ray in the flat-ground model
            (0.2: 78 deg from the vertical); a steeper ray is clamped to it.
        max_coast_s: the filter is unhealthy after this long without an accepted flow update [s],
            counted from the measurement's time (the middle of its frame interval): 0.7 s, about five
            flow fields at 10 Hz after their 0.1 s latency; on the IMU alone the velocity error grows
            by about 0.1 m/s in that time.
        max_velocity_sigma_mps: the filter is unhealthy while a velocity std exceeds this [m/s].
        relinearise_velocity_mps, relinearise_depth_fraction: a flow update that moves the velocity by
            more than this [m/s], or a depth by more than this fraction, was linearised too far from
            where it lands (the flow's Jacobian in Z is proportional to V: linearised at V = 0 it
            says the flow fixes V whatever the depth, a confidence the filter then never loses); it
            is redone as an iterated EKF. 0.1 m/s and 10 %: never in a steady flight, at every start
            and recovery.
        max_iterations: passes of that iterated update at most (it converges in two or three).
        max_specific_force_mps2: a specific force beyond this is not a flight acceleration [m/s^2]: 4 g,
            above the 2.9 g the vehicle's rotors can give; a touchdown or a knock sampled at its
            peak (the IMU holds it for a whole sample) would otherwise add metres per second.
        imu_rate_hz: the IMU's sample rate [Hz], one propagation model per sample: the span a held
            specific-force sample stands for, and the step of the horizontal specific force's
            low-pass. The onboard node sets it from its configuration (``OnboardConfig.imu_rate_hz``,
            the ``rates.imu`` of the configuration file); 50 Hz, the paper's.
    """

    accel_noise_mps2_per_rthz: float = 0.01
    tilt_random_walk_rad_per_rts: float = 0.001
    tilt_random_walk_per_accel: float = 0.035
    ahrs_settling_time_s: float = 5.0
    tilt_time_constant_s: float = 30.0
    accel_z_bias_random_walk_mps2_per_rts: float = 0.005
    relief_m_per_rtm: float = 0.02
    depth_random_walk_m_per_rts: float = 0.002
    baro_noise_m: float = 0.1
    baro_drift_sigma_m: float = 0.3
    baro_drift_time_constant_s: float = 300.0
    initial_velocity_sigma_mps: float = 0.05
    rest_velocity_sigma_mps: float = 0.01
    initial_height_sigma_m: float = 0.02
    initial_depth_sigma_m: float = 0.005
    initial_baro_bias_sigma_m: float = 0.1
    initial_tilt_sigma_rad: float = math.radians(0.5)
    initial_accel_z_bias_sigma_mps2: float = 0.05
    flow_gate_nis: float = 13.82
    baro_gate_nis: float = 10.83
    flow_reject_timeout_s: float = 0.25
    baro_reject_timeout_s: float = 1.0
    min_depth_m: float = 0.03
    min_ray_down: float = 0.2
    max_coast_s: float = 0.7
    max_velocity_sigma_mps: float = 0.5
    max_specific_force_mps2: float = 4.0 * GRAVITY_MPS2
    relinearise_velocity_mps: float = 0.1
    relinearise_depth_fraction: float = 0.1
    max_iterations: int = 5
    imu_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        positive = (
            "accel_noise_mps2_per_rthz",
            "baro_noise_m",
            "baro_drift_time_constant_s",
            "initial_velocity_sigma_mps",
            "rest_velocity_sigma_mps",
            "initial_height_sigma_m",
            "initial_depth_sigma_m",
            "initial_baro_bias_sigma_m",
            "initial_tilt_sigma_rad",
            "initial_accel_z_bias_sigma_mps2",
            "tilt_time_constant_s",
            "ahrs_settling_time_s",
            "flow_gate_nis",
            "baro_gate_nis",
            "flow_reject_timeout_s",
            "baro_reject_timeout_s",
            "min_depth_m",
            "min_ray_down",
            "max_coast_s",
            "max_velocity_sigma_mps",
            "max_specific_force_mps2",
            "imu_rate_hz",
        )
        for name in positive:
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        for name in (
            "tilt_random_walk_rad_per_rts",
            "tilt_random_walk_per_accel",
            "accel_z_bias_random_walk_mps2_per_rts",
            "relief_m_per_rtm",
            "depth_random_walk_m_per_rts",
            "baro_drift_sigma_m",
        ):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        if self.min_ray_down > 1.0:
            raise ValueError(f"min_ray_down must be at most 1, got {self.min_ray_down}")


@dataclass(eq=False, slots=True)
class PropagationModel:
    """The continuous-time model of one IMU sample (module docstring): dX/dt = A X + u plus the
    products of the tilt error with the velocity in eq. 17, which :meth:`SfmEkf.derivative` adds.

    Not frozen (treat it as read-only): one is made at every IMU sample, and a frozen dataclass's
    __init__, an object.__setattr__ per field, costs five times a plain one's.

    Attributes:
        A: (16, 16) the linear part.
        u: (16,) the input term.
        R_WB: (3, 3) the attitude it was made with.
        rates_B_radps: (3,) the body rates it was made with [rad/s].
        ray_down: (9,) the regions' d_i with that attitude; inv_ray_down: their inverses.
        tilt_noise: the tilt error's random-walk variance rate for this sample [rad^2/s].
        velocity_noise: extra velocity variance rate for this sample [(m/s)^2/s] (a specific force
            beyond ``max_specific_force_mps2`` was replaced by the previous sample's).
        tilt_rotation: (9, 2) how each tilt-error component changes eq. 17's rotational term,
            r_i . (omega x dn/dtheta) / d_i.
    """

    A: np.ndarray
    u: np.ndarray
    R_WB: np.ndarray
    rates_B_radps: np.ndarray
    ray_down: np.ndarray
    inv_ray_down: np.ndarray
    tilt_noise: float
    tilt_rotation: np.ndarray
    velocity_noise: float = 0.0


def _nan_per_region() -> np.ndarray:
    return np.full(N_REGIONS, np.nan)


def _none_per_region() -> np.ndarray:
    return np.zeros(N_REGIONS, dtype=bool)


@dataclass
class FlowUpdateInfo(UpdateInfo):
    """What the latest flow update did (for logs, NIS and NEES): the
    :class:`~onboard.estimation.kalman_update.UpdateInfo` of the vectors used (innovation (m,) with
    m = 2 x used [px/s], ``nis`` of m dof, NaN when none was used; ``forced`` when every vector had been
    gated for ``flow_reject_timeout_s`` and the covariance was inflated to take them), and each vector's
    gating.

    Attributes:
        vector_nis: (9,) the normalised innovation squared of each measured vector alone (NaN where
            not measured).
        used: (9,) the vectors used; gated: (9,) the vectors the gate rejected.
    """

    vector_nis: np.ndarray = field(default_factory=_nan_per_region)
    used: np.ndarray = field(default_factory=_none_per_region)
    gated: np.ndarray = field(default_factory=_none_per_region)

    @property
    def vectors_used(self) -> int:
        return int(np.count_nonzero(self.used))


class SfmEkf:
    """The EKF of the module docstring.

    Time is the filter's own (``time_us``): :meth:`predict` moves it on, the updates hold at it. The
    caller (onboard.estimation.vision_estimator) orders the IMU steps and the measurements in time.

    Args:
        camera: intrinsics and mounting (the nominal region centres define the depths).
        params: noise model, gates and limits.
    """

    def __init__(self, camera: CameraModel | None = None, params: SfmEkfParams | None = None) -> None:
        self.camera = camera if camera is not None else CameraModel()
        self.params = params if params is not None else SfmEkfParams()
        c, p = self.camera, self.params
        self.beta = c.beta
        self.R_BC = np.array(c.R_BC, dtype=float)
        self.R_CB = self.R_BC.T.copy()
        self.t_B_m = np.array(c.t_B_m, dtype=float)
        self._has_lever_arm = bool(np.any(self.t_B_m != 0.0))
        #: (9, 3) body-axis rays of the nominal region centres, scaled to Z_C = 1.
        self.rays_B = c.ray_C(c.region_centres_xy()) @ self.R_BC.T
        self._q_depth_rest = p.depth_random_walk_m_per_rts**2
        self._q_depth_per_m = p.relief_m_per_rtm**2
        self._q_diag = np.zeros(N_STATE)
        self._q_diag[VELOCITY] = p.accel_noise_mps2_per_rthz**2
        self._q_diag[BARO_BIAS] = 2.0 * p.baro_drift_sigma_m**2 / p.baro_drift_time_constant_s
        self._q_tilt_rest = p.tilt_random_walk_rad_per_rts**2
        self._q_tilt_per_accel = p.tilt_random_walk_per_accel**2
        self._mean_specific_force_ne: tuple[float, float] | None = None
        self._last_specific_force = (0.0, 0.0, -GRAVITY_MPS2)
        self.specific_force_spikes = 0
        self._q_diag[ACCEL_Z_BIAS] = p.accel_z_bias_random_walk_mps2_per_rts**2
        # The constant part of A: the z bias enters eq. 16, the barometer's and the AHRS's errors decay.
        self._A0 = np.zeros((N_STATE, N_STATE))
        self._A0[VELOCITY_Z, ACCEL_Z_BIAS] = -1.0
        self._A0[BARO_BIAS, BARO_BIAS] = -1.0 / p.baro_drift_time_constant_s
        self._A0[TILT_X, TILT_X] = self._A0[TILT_Y, TILT_Y] = -1.0 / p.tilt_time_constant_s
        #: The IMU's sample period [s], the span a held specific-force sample stands for.
        self._imu_period_s = 1.0 / p.imu_rate_hz
        self._x = np.zeros(N_STATE)
        self._P = np.eye(N_STATE)
        self._time_us: int | None = None
        self._last_flow_accept_us: int | None = None
        self._flow_gate = GiveWayGate(p.flow_gate_nis, p.flow_reject_timeout_s)
        self._baro_gate = GiveWayGate(p.baro_gate_nis, p.baro_reject_timeout_s)
        self.last_flow: FlowUpdateInfo | None = None
        self.last_baro: UpdateInfo | None = None
        self.flow_updates = 0
        self.flow_vectors_gated = 0
        self.flow_updates_forced = 0
        self.flow_updates_iterated = 0
        self.baro_updates = 0
        self.baro_rejected = 0
        self.baro_forced = 0
        self.not_positive_definite = 0

    # ------------------------------------------------------------------------------ initialisation

    def initialise(self, time_us: int, state: np.ndarray, covariance: np.ndarray) -> None:
        """Start from a given state (16,) and covariance (16, 16) at ``time_us``."""
        x = np.array(state, dtype=float)
        P = np.array(covariance, dtype=float)
        if x.shape != (N_STATE,) or P.shape != (N_STATE, N_STATE):
            raise ValueError(f"state must be ({N_STATE},) and covariance ({N_STATE}, {N_STATE})")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ValueError("state and covariance must be finite")
        x[DEPTHS] = np.maximum(x[DEPTHS], self.params.min_depth_m)
        self._x = x
        self._P = 0.5 * (P + P.T)
        self._time_us = int(time_us)
        self._last_flow_accept_us = int(time_us)
        self._flow_gate.reset()
        self._baro_gate.reset()

    def initialise_on_ground(self, time_us: int, R_WB: np.ndarray, camera_height_m: float) -> None:
        """At rest on the ground: V = 0, the depths of a flat ground seen from ``camera_height_m`` with
        the attitude R_WB, no barometric error (the barometer has just been referenced), no known AHRS
        tilt error or accelerometer bias."""
        if not (camera_height_m > 0.0 and math.isfinite(camera_height_m)):
            raise ValueError(f"camera_height_m must be positive and finite, got {camera_height_m}")
        p = self.params
        inv_down = 1.0 / self.ray_down(R_WB)
        x = np.zeros(N_STATE)
        x[DEPTHS] = camera_height_m * inv_down
        variances = np.empty(N_STATE)
        variances[VELOCITY] = p.initial_velocity_sigma_mps**2
        variances[DEPTHS] = p.initial_depth_sigma_m**2
        variances[BARO_BIAS] = p.initial_baro_bias_sigma_m**2
        variances[TILT] = p.initial_tilt_sigma_rad**2
        variances[ACCEL_Z_BIAS] = p.initial_accel_z_bias_sigma_mps2**2
        P = np.diag(variances)
        # The depths share the height's error: Z_i = h / d_i.
        P[DEPTHS, DEPTHS] += np.outer(inv_down, inv_down) * p.initial_height_sigma_m**2
        self.initialise(time_us, x, P)

    def update_at_rest(self, R_WB: np.ndarray, camera_height_m: float) -> UpdateInfo:
        """At rest on the ground, at the filter's time: measure V = 0 and the depths of a flat ground
        seen from ``camera_height_m`` with the attitude R_WB (a zero-velocity update). Unlike a new
        initialisation, it keeps what the filter has learnt about the barometer's offset, the AHRS's
        tilt error and the accelerometer's bias while standing (the barometer then measures b_baro
        directly, and any tilt error shows as a velocity the vehicle does not have). Counts as a flow
        update for the health (the vehicle's velocity is known). Returns what it did: the innovation
        (12,) of the velocity [m/s] and the depths [m]."""
        if self._time_us is None:
            raise RuntimeError("update_at_rest before initialise")
        if not (camera_height_m > 0.0 and math.isfinite(camera_height_m)):
            raise ValueError(f"camera_height_m must be positive and finite, got {camera_height_m}")
        p = self.params
        inv_down = 1.0 / self.ray_down(R_WB)
        # The measurement: V (3), then the depths (9).
        H = np.zeros((3 + N_REGIONS, N_STATE))
        H[0:3, VELOCITY] = np.eye(3)
        H[3:, DEPTHS] = np.eye(N_REGIONS)
        y = np.concatenate([np.zeros(3), camera_height_m * inv_down])
        R = np.zeros((3 + N_REGIONS, 3 + N_REGIONS))
        R[0:3, 0:3] = np.eye(3) * p.rest_velocity_sigma_mps**2
        R[3:, 3:] = np.outer(inv_down, inv_down) * p.initial_height_sigma_m**2 + np.eye(N_REGIONS) * (
            p.initial_depth_sigma_m**2
        )
        nu = y - H @ self._x
        HP = H @ self._P
        S = HP @ H.T + R
        info = UpdateInfo(self._time_us, self._x, self._P, nu, S)
        solved = self._solve(S, HP)
        if solved is None:
            return info
        K = solved.T
        self._apply(K, H, R, nu)
        info.gain, info.accepted = K, True
        whitened = self._solve(S, nu[:, None])
        info.nis = math.nan if whitened is None else float(nu @ whitened[:, 0])
        self._last_flow_accept_us = self._time_us
        self._flow_gate.reset()
        return info

    @property
    def initialised(self) -> bool:
        return self._time_us is not None

    # ---------------------------------------------------------------------------------- prediction

    def ray_down(self, R_WB: np.ndarray) -> np.ndarray:
        """(9,) world-down component d_i of each region's ray (scaled to Z_C = 1) with the attitude
        R_WB, clamped below at ``min_ray_down``."""
        ray_down: np.ndarray = np.maximum(
            self.rays_B @ np.asarray(R_WB, dtype=float)[2], self.params.min_ray_down
        )
        return ray_down

    def propagation_model(
        self, R_WB: np.ndarray, rates_B_radps: np.ndarray, accel_B_mps2: np.ndarray
    ) -> PropagationModel:
        """The model of eqs. 16-17 for one IMU sample.

        Args:
            R_WB: (3, 3) attitude from the AHRS.
            rates_B_radps: (3,) bias-corrected angular rate, body FRD [rad/s].
            accel_B_mps2: (3,) specific force, body FRD [m/s^2] (about (0, 0, -g) at rest, level).
        """
        # One per IMU sample (50 Hz): the 3-vector arithmetic is on floats, and A is filled block by
        # block into a copy of its constant part, in as few numpy calls as the blocks allow (numpy's
        # per-call overhead, about 1 us, is more than the arithmetic of most of them).
        R_WB = np.asarray(R_WB, dtype=float)
        (r00, r01, r02), (r10, r11, r12), (n0, n1, n2) = R_WB.tolist()
        w0, w1, w2 = float(rates_B_radps[0]), float(rates_B_radps[1]), float(rates_B_radps[2])
        f0, f1, f2 = float(accel_B_mps2[0]), float(accel_B_mps2[1]), float(accel_B_mps2[2])
        velocity_noise = 0.0
        if f0 * f0 + f1 * f1 + f2 * f2 > self.params.max_specific_force_mps2**2:
            # Not a flight acceleration (a touchdown or a knock, point-sampled): hold the previous
            # sample and let the velocity be that much less certain.
            p0, p1, p2 = self._last_specific_force
            change = math.sqrt((f0 - p0) ** 2 + (f1 - p1) ** 2 + (f2 - p2) ** 2)
            period_s = self._imu_period_s
            velocity_noise = (0.5 * change * period_s) ** 2 / period_s
            f0, f1, f2 = p0, p1, p2
            self.specific_force_spikes += 1
        self._last_specific_force = (f0, f1, f2)
        # The rays against n, omega x n and omega x (the rows 0 and 1 of R_WB) in one product (numpy's
        # cross and outer cost more than the rest of this function).
        columns = np.array(
            (
                (n0, w1 * n2 - w2 * n1, w1 * r12 - w2 * r11, -(w1 * r02 - w2 * r01)),
                (n1, w2 * n0 - w0 * n2, w2 * r10 - w0 * r12, -(w2 * r00 - w0 * r02)),
                (n2, w0 * n1 - w1 * n0, w0 * r11 - w1 * r10, -(w0 * r01 - w1 * r00)),
            )
        )
        products = np.dot(self.rays_B, columns)
        d = np.maximum(products[:, 0], self.params.min_ray_down)
        inv_d = 1.0 / d
        A = self._A0.copy()
        g = GRAVITY_MPS2
        # -omega x V, the rotating-frame term of eq. 16, and the gravity the tilt error leaks in:
        # g (true n - n) = -g R_WB^T (theta x e_down), i.e. theta_x g R_WB[1] - theta_y g R_WB[0].
        A[VELOCITY, _VELOCITY_AND_TILT] = (
            (0.0, w2, -w1, g * r10, -g * r00),
            (-w2, 0.0, w0, g * r11, -g * r01),
            (w1, -w0, 0.0, g * r12, -g * r02),
        )
        # dZ_i/dt = -(n . V) / d_i + Z_i (r_i . (omega x n)) / d_i (eq. 17).
        np.multiply(inv_d[:, None], (-n0, -n1, -n2), out=A[DEPTHS, VELOCITY])
        np.multiply(products[:, 1], inv_d, out=A.reshape(-1)[_DEPTH_DIAGONAL_FLAT])
        # The true down is n + theta_x R_WB[1] - theta_y R_WB[0]: its share of the rotational term.
        tilt_rotation = products[:, 2:4] * inv_d[:, None]
        # The horizontal specific force, which the AHRS's accelerometer correction takes for tilt.
        f_north = r00 * f0 + r01 * f1 + r02 * f2
        f_east = r10 * f0 + r11 * f1 + r12 * f2
        tilt_noise = self._q_tilt_rest + self._q_tilt_per_accel * self._specific_force_change(f_north, f_east)
        u = np.zeros(N_STATE)
        u[VELOCITY] = (f0 + g * n0, f1 + g * n1, f2 + g * n2)
        if self._has_lever_arm:
            t0, t1, t2 = self.t_B_m
            w_x_t = (w1 * t2 - w2 * t1, w2 * t0 - w0 * t2, w0 * t1 - w1 * t0)
            u[DEPTHS] = -(n0 * w_x_t[0] + n1 * w_x_t[1] + n2 * w_x_t[2]) * inv_d
        return PropagationModel(
            A=A,
            u=u,
            R_WB=R_WB,
            rates_B_radps=np.array((w0, w1, w2)),
            ray_down=d,
            inv_ray_down=inv_d,
            tilt_noise=tilt_noise,
            tilt_rotation=tilt_rotation,
            velocity_noise=velocity_noise,
        )

    def _specific_force_change(self, f_north: float, f_east: float) -> float:
        """|f_h - mean f_h|^2 [(m/s^2)^2]: how far the horizontal specific force is from its recent
        mean, which drives the AHRS's tilt error. Updated with every propagation model (one per IMU
        sample, in time order, at ``imu_rate_hz``)."""
        mean = self._mean_specific_force_ne
        if mean is None:
            self._mean_specific_force_ne = (f_north, f_east)
            return 0.0
        n0, e0 = mean
        alpha = 1.0 / (1.0 + self.params.ahrs_settling_time_s * self.params.imu_rate_hz)
        dn, de = f_north - n0, f_east - e0
        self._mean_specific_force_ne = (n0 + alpha * dn, e0 + alpha * de)
        return dn * dn + de * de

    @staticmethod
    def _tilt_terms(state: np.ndarray, model: PropagationModel) -> tuple[float, float, float, float]:
        """(theta_x, theta_y, north, east): the tilt error and the world-horizontal velocity
        R_WB V_B, whose products with it are eq. 17's nonlinear terms."""
        x = state.tolist()
        v0, v1, v2 = x[VELOCITY]
        (r00, r01, r02), (r10, r11, r12), _ = model.R_WB.tolist()
        return x[TILT_X], x[TILT_Y], r00 * v0 + r01 * v1 + r02 * v2, r10 * v0 + r11 * v1 + r12 * v2

    @staticmethod
    def derivative(state: np.ndarray, model: PropagationModel) -> np.ndarray:
        """dX/dt (16,) at ``state`` with ``model``: A X + u plus the tilt error's products in eq. 17,
        the climb rate it gives the horizontal velocity, (theta x e_down) . R_WB V_B / d_i, and its
        share of the rotational term."""
        theta_x, theta_y, north, east = SfmEkf._tilt_terms(state, model)
        dx: np.ndarray = np.dot(model.A, state)
        dx += model.u
        dx[DEPTHS] += (theta_y * north - theta_x * east) * model.inv_ray_down + state[DEPTHS] * np.dot(
            model.tilt_rotation, state[TILT]
        )
        return dx

    @staticmethod
    def derivative_and_jacobian(state: np.ndarray, model: PropagationModel) -> tuple[np.ndarray, np.ndarray]:
        """dX/dt (16,) (:meth:`derivative`) and its Jacobian d(dX/dt)/dX (16, 16) at ``state``."""
        theta_x, theta_y, north, east = SfmEkf._tilt_terms(state, model)
        inv_d = model.inv_ray_down
        Z = state[DEPTHS]
        tilt_rotation = np.dot(model.tilt_rotation, state[TILT])
        dx = np.dot(model.A, state)
        dx += model.u
        dx[DEPTHS] += (theta_y * north - theta_x * east) * inv_d + Z * tilt_rotation
        J = model.A.copy()
        (r00, r01, r02), (r10, r11, r12), _ = model.R_WB.tolist()
        J[DEPTHS, VELOCITY] += np.multiply(
            inv_d[:, None],
            (theta_y * r00 - theta_x * r10, theta_y * r01 - theta_x * r11, theta_y * r02 - theta_x * r12),
        )
        J[DEPTHS, TILT] = np.multiply(inv_d[:, None], (-east, north)) + Z[:, None] * model.tilt_rotation
        J.reshape(-1)[_DEPTH_DIAGONAL_FLAT] += tilt_rotation
        return dx, J

    def predict(self, time_us: int, model: PropagationModel) -> None:
        """Move the state and covariance on to ``time_us`` with ``model`` held over the step
        (eq. 18: X_pred = X + f(X) dt, P_pred = F P F^T + Sigma_w with F = I + (df/dX) dt)."""
        if self._time_us is None:
            raise RuntimeError("predict before initialise")
        time_us = int(time_us)
        dt_s = (time_us - self._time_us) / US_PER_S
        if dt_s < 0.0:
            raise ValueError(f"predict to time_us={time_us}, earlier than the filter's {self._time_us}")
        if dt_s == 0.0:
            return
        dx, J = self.derivative_and_jacobian(self._x, model)
        dx *= dt_s
        x = self._x + dx
        depths = x[DEPTHS]
        np.maximum(depths, self.params.min_depth_m, out=depths)
        # F = I + J dt, in J's memory (a new array of derivative_and_jacobian's).
        F = J
        F *= dt_s
        F.reshape(-1)[_DIAGONAL_FLAT] += 1.0
        P = np.dot(np.dot(F, self._P), F.T)
        v0, v1, v2 = x[VELOCITY].tolist()
        (r00, r01, r02), (r10, r11, r12), _ = model.R_WB.tolist()
        ground_speed = math.hypot(r00 * v0 + r01 * v1 + r02 * v2, r10 * v0 + r11 * v1 + r12 * v2)
        q = self._q_diag * dt_s
        q[DEPTHS] = (self._q_depth_rest + self._q_depth_per_m * ground_speed) * dt_s
        q[TILT] = model.tilt_noise * dt_s
        if model.velocity_noise:
            q[VELOCITY] += model.velocity_noise * dt_s
        P.reshape(-1)[_DIAGONAL_FLAT] += q
        self._x = x
        self._P = P
        self._time_us = time_us

    @classmethod
    def propagate_state(cls, state: np.ndarray, model: PropagationModel, dt_s: float) -> np.ndarray:
        """The state alone moved on by ``dt_s`` with ``model`` (the output predictor; no covariance)."""
        dx = cls.derivative(state, model)
        dx *= dt_s
        dx += state
        return dx

    # --------------------------------------------------------------------------------- flow update

    def update_flow(
        self,
        xy_px: np.ndarray,
        trans_flow_pxps: np.ndarray,
        trans_cov_pxps2: np.ndarray,
        measured: np.ndarray,
        rates_B_radps: np.ndarray | None = None,
    ) -> FlowUpdateInfo:
        """Update with the translational flow of one flow field, at the filter's time (eqs. 19-20).

        Args:
            xy_px: (9, 2) image points of the vectors [px].
            trans_flow_pxps: (9, 2) translational flow [px/s] (the fusion KF's output).
            trans_cov_pxps2: (18, 18) its covariance [(px/s)^2].
            measured: (9,) the vectors measured in this flow field (the others are ignored).
            rates_B_radps: (3,) body rates at the measurement [rad/s], for the camera's lever arm
                (only used when the camera is off the body origin).
        """
        if self._time_us is None:
            raise RuntimeError("update_flow before initialise")
        # The prior by reference: the state and covariance are replaced by the update, never changed.
        info = FlowUpdateInfo(self._time_us, self._x, self._P)
        self.last_flow = info
        xy = np.asarray(xy_px, dtype=float)
        flow = np.asarray(trans_flow_pxps, dtype=float)
        measured = np.asarray(measured, dtype=bool)
        if measured.all() and math.isfinite(float(flow.sum() + xy.sum())):
            regions = _ALL_REGIONS
        else:
            regions = np.flatnonzero(measured & np.isfinite(flow.sum(axis=1) + xy.sum(axis=1)))
        k = regions.size
        if k == 0:
            return info
        all_regions = k == N_REGIONS
        H, g = self.flow_measurement_model(xy, regions, rates_B_radps)
        R = np.asarray(trans_cov_pxps2, dtype=float)
        if all_regions:
            y = flow.ravel()
        else:
            rows = (2 * regions[:, None] + np.arange(2)).ravel()
            y = flow.ravel()[rows]
            R = R[np.ix_(rows, rows)]
        nu = y - g
        HP = H @ self._P
        S = HP @ H.T + R
        # The gate, vector by vector, on the 2x2 diagonal blocks of S.
        a, b, d = S.diagonal()[0::2], S.diagonal(1)[0::2], S.diagonal()[1::2]
        nx, ny = nu[0::2], nu[1::2]
        vector_nis = (d * nx * nx - 2.0 * b * nx * ny + a * ny * ny) / (a * d - b * b)
        info.vector_nis[regions] = vector_nis
        keep = vector_nis <= self._flow_gate.threshold
        # The measurement passes when any of its vectors does.
        verdict = self._flow_gate.judge(bool(keep.any()), self._time_us)
        if verdict is GateVerdict.REJECT:
            info.innovation, info.innovation_cov = nu, S
            info.gated[regions] = True
            self.flow_vectors_gated += k
            return info
        if verdict is GateVerdict.FORCE:
            # Every vector gated for too long: the estimate is more likely wrong than the flow. The
            # velocity variance is raised by the velocity error the worst innovation implies.
            depths = self._x[DEPTHS][regions]
            implied = float(np.max((self.beta * depths) ** 2 * (nx * nx + ny * ny)))
            self._P = self._P.copy()
            self._P[_VELOCITY_DIAGONAL] += implied
            info.P_prior = self._P
            HP = H @ self._P
            S = HP @ H.T + R
            keep[:] = True
            info.forced = True
            self.flow_updates_forced += 1
        if not keep.all():
            gated = regions[~keep]
            info.gated[gated] = True
            self.flow_vectors_gated += gated.size
            keep_rows = np.repeat(keep, 2)
            index = np.flatnonzero(keep_rows)
            H, HP, nu = H[index], HP[index], nu[index]
            R = R[np.ix_(index, index)]
            S = S[np.ix_(index, index)]
            regions = regions[keep]
        solved = self._solve(S, np.concatenate((HP, nu[:, None]), axis=1))
        if solved is None:
            return info
        K = solved[:, :N_STATE].T  # K = P C^T S^-1 (S and P symmetric)
        correction = K @ nu
        if self._needs_relinearising(correction):
            # Far from the linearisation point (a start, a recovery): the iterated EKF, each pass
            # linearised at the previous pass's estimate, x+ = x + K_i (y - g(x_i) - C_i (x - x_i)).
            y_all = nu + g if all_regions and keep.all() else None
            K, H, correction = self._iterate(xy, regions, rates_B_radps, R, nu, H, K, correction, y_all)
            self.flow_updates_iterated += 1
        self._apply(K, H, R, correction=correction)
        info.innovation, info.innovation_cov, info.gain = nu, S, K
        info.used[regions] = True
        info.accepted = True
        info.nis = float(nu @ solved[:, N_STATE])
        self._last_flow_accept_us = self._time_us
        self.flow_updates += 1
        return info

    def flow_measurement_model(
        self,
        xy: np.ndarray,
        regions: np.ndarray,
        rates_B_radps: np.ndarray | None,
        state: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The measurement model of eqs. 19-20 at some regions: its Jacobian C (2k, 16) and g(X) (2k,).

        Args:
            xy: (9, 2) image points of the vectors [px].
            regions: (k,) indices of the regions measured.
            rates_B_radps: (3,) body rates [rad/s] for the camera's lever arm, or None.
            state: (16,) the state to evaluate at (default the filter's).
        """
        beta = self.beta
        x_lin = self._x if state is None else state
        V_B = x_lin[VELOCITY]
        if self._has_lever_arm and rates_B_radps is not None:
            w = rates_B_radps
            t = self.t_B_m
            V_B = V_B + np.array(
                (w[1] * t[2] - w[2] * t[1], w[2] * t[0] - w[0] * t[2], w[0] * t[1] - w[1] * t[0])
            )
        R_CB = self.R_CB
        Vx, Vy, Vz = R_CB @ V_B
        all_regions = regions.size == N_REGIONS
        Z = x_lin[DEPTHS] if all_regions else x_lin[DEPTHS][regions]
        bx = beta * (xy[:, 0] if all_regions else xy[regions, 0])
        by = beta * (xy[:, 1] if all_regions else xy[regions, 1])
        s = 1.0 / (beta * Z)
        k = Z.size
        g = np.empty(2 * k)
        g[0::2] = s * (bx * Vz - Vx)
        g[1::2] = s * (by * Vz - Vy)
        # d g / d V_B: s (-R_CB[0] + beta x R_CB[2]) and s (-R_CB[1] + beta y R_CB[2]).
        H = np.zeros((2 * k, N_STATE))
        H[0::2, VELOCITY] = (s * bx)[:, None] * R_CB[2] - s[:, None] * R_CB[0]
        H[1::2, VELOCITY] = (s * by)[:, None] * R_CB[2] - s[:, None] * R_CB[1]
        if all_regions:
            rows_x, rows_y, columns = _DEPTH_ENTRIES_ALL
        else:
            rows_x = 2 * np.arange(k)
            rows_y, columns = rows_x + 1, DEPTH_INDICES[regions]
        H[rows_x, columns] = -g[0::2] / Z
        H[rows_y, columns] = -g[1::2] / Z
        return H, g

    # ---------------------------------------------------------------------------- barometer update

    def update_baro(
        self, height_m: float, R_WB: np.ndarray, ray_down: np.ndarray | None = None
    ) -> UpdateInfo:
        """Update with a barometric height of the body origin above the take-off ground [m] at the
        filter's time, with the attitude R_WB at that time (section 5.2). ``ray_down``: the regions'
        d_i for R_WB when already known (:class:`PropagationModel`)."""
        if self._time_us is None:
            raise RuntimeError("update_baro before initialise")
        if not math.isfinite(height_m):
            raise ValueError(f"height_m must be finite, got {height_m}")
        p = self.params
        camera_height_m = float(height_m)
        if self._has_lever_arm:
            camera_height_m += float(np.asarray(R_WB)[2] @ self.t_B_m)
        H = np.zeros(N_STATE)
        H[DEPTHS] = (self.ray_down(R_WB) if ray_down is None else ray_down) * (1.0 / N_REGIONS)
        H[BARO_BIAS] = 1.0
        x, P = self._x, self._P
        nu = camera_height_m - float(np.dot(H, x))
        PHt = np.dot(P, H)
        R = p.baro_noise_m**2
        HPHt = float(np.dot(H, PHt))
        S = HPHt + R
        nis = nu * nu / S
        verdict = self._baro_gate.check(nis, self._time_us)
        if verdict is GateVerdict.REJECT:
            info = self.last_baro = UpdateInfo.of_scalar(self._time_us, x, P, nu, S, nis)
            self.baro_rejected += 1
            return info
        if verdict is GateVerdict.FORCE:
            P = P.copy()
            P[BARO_BIAS, BARO_BIAS] += nu * nu
            PHt = np.dot(P, H)
            HPHt = float(np.dot(H, PHt))
            S = HPHt + R
            self.baro_forced += 1
        K = PHt / S
        x_new = K * nu
        x_new += x
        np.maximum(x_new[DEPTHS], p.min_depth_m, out=x_new[DEPTHS])
        # New arrays, not in-place changes: the info keeps the prior by reference. The Joseph form for
        # one scalar measurement (onboard.estimation.kalman_update), from P H^T and H P H^T + R.
        self._x, self._P = x_new, joseph_update_scalar(P, K, PHt, HPHt + R)
        info = self.last_baro = UpdateInfo.of_scalar(
            self._time_us, x, P, nu, S, nis, K, forced=verdict is GateVerdict.FORCE
        )
        self.baro_updates += 1
        return info

    def _solve(self, S: np.ndarray, B: np.ndarray) -> np.ndarray | None:
        """S^-1 B for a symmetric positive definite S (Cholesky); None (counted) if S is not."""
        solved: np.ndarray  # scipy's LAPACK wrappers are untyped
        _, solved, info = dposv(S, B, lower=1)
        if info != 0:
            self.not_positive_definite += 1
            return None
        return solved

    def _needs_relinearising(self, correction: np.ndarray) -> bool:
        """Whether an update moves the velocity or a depth so far that its linearisation is off:
        more than ``relinearise_velocity_mps`` or ``relinearise_depth_fraction`` of a depth."""
        p = self.params
        c0, c1, c2 = correction[VELOCITY].tolist()
        if c0 * c0 + c1 * c1 + c2 * c2 > p.relinearise_velocity_mps**2:
            return True
        return float(np.abs(correction[DEPTHS] / self._x[DEPTHS]).max()) > p.relinearise_depth_fraction

    def _iterate(
        self,
        xy: np.ndarray,
        regions: np.ndarray,
        rates_B_radps: np.ndarray | None,
        R: np.ndarray,
        nu: np.ndarray,
        H: np.ndarray,
        K: np.ndarray,
        correction: np.ndarray,
        y: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Passes of the iterated EKF from the first one's correction; returns the last K, C and the
        total correction.

        ``y``: (m,) the measurement of the regions used, or None to rebuild it from ``nu`` (m,) and
        g at the prior."""
        x_prior = self._x
        if y is None:
            y = nu + self.flow_measurement_model(xy, regions, rates_B_radps)[1]
        for _ in range(self.params.max_iterations - 1):
            x_i = x_prior + correction
            np.maximum(x_i[DEPTHS], self.params.min_depth_m, out=x_i[DEPTHS])
            H, g = self.flow_measurement_model(xy, regions, rates_B_radps, x_i)
            residual = y - g - H @ (x_prior - x_i)
            HP = H @ self._P
            solved = self._solve(HP @ H.T + R, HP)
            if solved is None:
                break
            K = solved.T
            step = K @ residual - correction
            correction = correction + step
            if float(step[VELOCITY] @ step[VELOCITY]) < 1e-8:
                break
        return K, H, correction

    def _apply(
        self,
        K: np.ndarray,
        H: np.ndarray,
        R: np.ndarray,
        nu: np.ndarray | None = None,
        correction: np.ndarray | None = None,
    ) -> None:
        x = self._x + (K @ nu if correction is None else correction)
        np.maximum(x[DEPTHS], self.params.min_depth_m, out=x[DEPTHS])
        # Joseph form: P = (I - KC) P (I - KC)^T + K Sigma K^T.
        self._x, self._P = x, joseph_update(self._P, K, H, R)

    # -------------------------------------------------------------------------------------- outputs

    @property
    def time_us(self) -> int | None:
        return self._time_us

    @property
    def state(self) -> np.ndarray:
        """(16,) X (a copy)."""
        return self._x.copy()

    @property
    def state_view(self) -> np.ndarray:
        """(16,) X by reference, for reading at once (no copy): every step replaces the array, none
        changes it."""
        return self._x

    @property
    def has_lever_arm(self) -> bool:
        """The camera is off the body origin (``t_B_m`` is not zero)."""
        return self._has_lever_arm

    @property
    def covariance(self) -> np.ndarray:
        """(16, 16) its covariance (a copy)."""
        return self._P.copy()

    @property
    def velocity_std_mps(self) -> np.ndarray:
        """(3,) the std of each component of V_B [m/s] (from the covariance's diagonal)."""
        P = self._P
        return np.array(
            (
                math.sqrt(max(P.item(VELOCITY_X, VELOCITY_X), 0.0)),
                math.sqrt(max(P.item(VELOCITY_Y, VELOCITY_Y), 0.0)),
                math.sqrt(max(P.item(VELOCITY_Z, VELOCITY_Z), 0.0)),
            )
        )

    @property
    def velocity_B_mps(self) -> np.ndarray:
        """(3,) V_B [m/s] (a copy)."""
        return self._x[VELOCITY].copy()

    @property
    def depths_m(self) -> np.ndarray:
        """(9,) Z_i [m] (a copy)."""
        return self._x[DEPTHS].copy()

    @staticmethod
    def tilt_corrected(vector_W: np.ndarray, state: np.ndarray) -> np.ndarray:
        """(3,) a world vector turned with the AHRS attitude, corrected by ``state``'s tilt error:
        Exp(theta) v, to first order in theta."""
        v0, v1, v2 = float(vector_W[0]), float(vector_W[1]), float(vector_W[2])
        theta_x, theta_y = float(state[TILT_X]), float(state[TILT_Y])
        # v + theta x v with theta = (theta_x, theta_y, 0).
        return np.array((v0 + theta_y * v2, v1 - theta_x * v2, v2 + theta_x * v1 - theta_y * v0))

    @staticmethod
    def velocity_W_mps(state: np.ndarray, R_WB: np.ndarray) -> np.ndarray:
        """(3,) world (NED) velocity of ``state`` with the AHRS attitude R_WB corrected by the
        state's tilt error: Exp(theta) R_WB V_B, to first order in theta."""
        # On floats (several times per IMU sample and per control step; a numpy product of a 3x3
        # matrix and a 3-vector costs more than its arithmetic).
        x = state.tolist()
        v0, v1, v2 = x[VELOCITY]
        theta_x, theta_y = x[TILT_X], x[TILT_Y]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R_WB, dtype=float).tolist()
        w0 = r00 * v0 + r01 * v1 + r02 * v2
        w1 = r10 * v0 + r11 * v1 + r12 * v2
        w2 = r20 * v0 + r21 * v1 + r22 * v2
        # v + theta x v with theta = (theta_x, theta_y, 0) (tilt_corrected).
        return np.array((w0 + theta_y * w2, w1 - theta_x * w2, w2 + theta_x * w1 - theta_y * w0))

    def camera_height_m(self, R_WB: np.ndarray, state: np.ndarray | None = None) -> tuple[float, float]:
        """(height, std) [m] of the camera above a flat ground, (1/9) sum Z_i d_i with the attitude
        R_WB, from ``state`` (default the filter's; the std is always the filter's)."""
        ray_down = self.ray_down(R_WB)
        x = self._x if state is None else state
        return self.camera_height_of(ray_down, x), self.camera_height_std_m(ray_down)

    @staticmethod
    def camera_height_of(ray_down: np.ndarray, state: np.ndarray) -> float:
        """The camera's height [m] above a flat ground, (1/9) sum Z_i d_i, of ``state`` (16,) with the
        regions' d_i ``ray_down`` (9,) (:meth:`ray_down`)."""
        return float(np.dot(ray_down / N_REGIONS, state[DEPTHS]))

    def camera_height_std_m(self, ray_down: np.ndarray) -> float:
        """The std [m] of :meth:`camera_height_of` with the filter's covariance."""
        h = ray_down / N_REGIONS
        return math.sqrt(max(float(np.dot(np.dot(h, self._P[DEPTHS, DEPTHS]), h)), 0.0))

    def coasting_s(self, time_us: int) -> float:
        """Time from the latest accepted flow update (or the initialisation) to ``time_us`` [s]; inf
        before the initialisation."""
        if self._last_flow_accept_us is None:
            return math.inf
        return (int(time_us) - self._last_flow_accept_us) / US_PER_S

    def healthy(self, time_us: int | None = None) -> bool:
        """Initialised, finite, a flow update accepted within ``max_coast_s`` of ``time_us`` (default
        the filter's time) and every velocity std within ``max_velocity_sigma_mps``."""
        if self._time_us is None:
            return False
        t = self._time_us if time_us is None else time_us
        if self.coasting_s(t) > self.params.max_coast_s:
            return False
        if not (np.isfinite(self._x).all() and np.isfinite(self._P).all()):
            return False
        P = self._P
        largest = max(
            P.item(VELOCITY_X, VELOCITY_X), P.item(VELOCITY_Y, VELOCITY_Y), P.item(VELOCITY_Z, VELOCITY_Z)
        )
        return largest <= self.params.max_velocity_sigma_mps**2
