"""Attitude and heading reference system: a multiplicative extended Kalman filter on the IMU at 50 Hz.

The paper's AHRS thread (section 5.2) updates the attitude at 50 Hz by fusing the IMU's gyros,
accelerometers and magnetometers with an EKF. This one is an error-state ("multiplicative") EKF:

Nominal state
    ``R_WB`` (body FRD to world NED, kept as a 3x3 matrix: :attr:`Ahrs.R_WB_matrix`, with a scipy
    :class:`~scipy.spatial.transform.Rotation` view in :attr:`Ahrs.R_WB`) and the gyro bias
    ``b`` (3,) [rad/s], body FRD: ``gyro = omega_B + b + noise``.

Error state (6,), the order of :attr:`Ahrs.covariance`
    ``[dtheta_W (3), db (3)]`` with ``R_WB_true = Exp(dtheta_W) R_WB`` (a small rotation in the *world*
    frame, so that its x, y components are tilt and its z component is heading) and
    ``b_true = b + db``.

Propagation (every :meth:`Ahrs.update`)
    ``R_WB <- R_WB Exp((gyro - b) dt)``; the error follows ``dtheta_W' = dtheta_W - R_WB (db + n) dt``,
    ``db' = db + w``, with the gyro white noise ``n`` (per-sample std ``S_g sqrt(B)``, ``S_g`` the
    noise density and ``B`` the IMU's noise bandwidth, half its 50 Hz rate) and the bias random walk
    ``w`` (variance ``sigma_rw^2 dt``).

Accelerometer update: the gravity direction (tilt only)
    At rest the accelerometer reads the specific force ``R_WB^T (0, 0, -g)``. The measured "down"
    direction ``-a_B / |a_B|`` is turned to the world with the estimate; its horizontal components
    (scaled so that their length is the tilt angle) are the innovation (2,), zero when the estimate is
    right. A linear acceleration corrupts it, so each sample passes this rule (``e = | |a_B| - g |``):

    1. ``e > accel_skip_norm_error_mps2``: the update is skipped (counted in ``accel_skipped_norm``).
    2. A chi-square test of the normalised innovation squared (2 dof) against the normal direction
       noise, of variance ``(sigma_sensor^2 + sigma_unmodelled^2) / g^2``: above ``accel_nis_gate``
       the sample is rejected (counted in ``accel_rejected_nis``). This is what catches a sustained
       horizontal acceleration, which the norm hardly sees. So that a wrong estimate cannot lock
       itself out, once every sample has been rejected for ``accel_reject_timeout_s`` the tilt
       variance is raised by the squared innovation and the sample is used (counted in
       ``accel_forced``).
    3. A sample that passes is used with its noise variance inflated by
       ``2 g max(0, e - accel_norm_deadband_mps2) / g^2``: the square of the largest *horizontal*
       acceleration consistent with the norm error (a horizontal acceleration ``a_h`` changes the norm
       by only ``a_h^2 / (2 g)``), so that a manoeuvre small enough to pass the gate is trusted less.
       The gate is tested before the inflation, which would otherwise let the very samples it should
       reject pass with a small weight.

Magnetometer update: heading only
    The measured field is turned to the world with the estimate; the angle of its horizontal component
    minus the declination is the heading innovation (1,). The gain is restricted to the heading (the
    rotation about the world vertical) and to the part of the gyro bias about the world vertical, and
    the covariance is updated in Joseph form (valid for any gain), so a magnetic disturbance can turn
    the heading but can never tilt the attitude. A sample whose field strength differs from the Earth's
    by more than ``mag_field_tolerance`` is skipped (``mag_rejected``). A heading innovation beyond the
    chi-square gate ``mag_nis_gate`` (1 dof) is rejected (``mag_rejected_nis``): a local disturbance (a
    steel structure, a power cable) then leaves both the heading and the gyro bias alone, and the
    heading is carried by the gyros. The gate gives way as the accelerometer's does: after
    ``mag_reject_timeout_s`` of rejections the heading variance is raised by the squared innovation and
    the sample is used (``mag_forced``), so a lasting change (or a wrong initial heading) is taken in one
    step, by the heading rather than by the bias.

:func:`specific_force_to_world` gives the gravity-compensated world acceleration that the barometric
height filter and the vision estimator integrate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from onboard.estimation.give_way_gate import GateVerdict, GiveWayGate
from onboard.estimation.kalman_update import UpdateInfo, joseph_update
from protocol.conventions import GRAVITY_MPS2, GRAVITY_W, US_PER_S, rotation_from_euler_321
from protocol.geometry.rotations import euler_321_from_matrix, exp_so3, orthonormalised, wrap_pi

#: Updates between re-orthonormalisations of the attitude matrix (rounding drift is ~1e-15 per update).
_ORTHONORMALISE_EVERY = 500


@dataclass(frozen=True)
class AhrsParams:
    """Noise model, gating and site magnetic field of the AHRS.

    Sensor figures are those of the InvenSense MPU-6000 (gyros, accelerometers) and Honeywell
    HMC5883L (magnetometer), the low-cost parts of the class of the paper's MNAV100CA board.

    Attributes:
        gyro_noise_density_radps_per_rthz: gyro rate noise density [rad/s/sqrt(Hz)]; MPU-6000
            datasheet: 0.005 deg/s/sqrt(Hz).
        gyro_bias_random_walk_radps_per_rts: gyro bias random walk [rad/s/sqrt(s)]. Not in the
            datasheet; 3e-5 rad/s/sqrt(s) is slightly above Allan-variance fits of MPU-6000-class parts,
            so that the filter keeps following a bias that drifts with temperature.
        accel_noise_density_mps2_per_rthz: accelerometer noise density [m/s^2/sqrt(Hz)]; MPU-6000
            datasheet: 400 ug/sqrt(Hz).
        imu_noise_bandwidth_hz: noise bandwidth of the IMU samples [Hz]: the anti-alias filter at the
            Nyquist frequency of the 50 Hz output, 25 Hz. A density ``S`` gives a per-sample std
            ``S sqrt(bandwidth)`` (0.025 deg/s for the gyros, 2 mg for the accelerometers).
        accel_unmodelled_sigma_mps2: std [m/s^2] of what the accelerometer sees besides gravity and
            white noise in normal flight: vibration left by the IMU's filter, small manoeuvring
            accelerations, residual bias (calibrated parts keep about 5 mg). 0.3 m/s^2 (3 % of g,
            1.7 deg of tilt) for a small rotorcraft near hover; set 0 for a vehicle at rest.
        accel_norm_deadband_mps2: norm error [m/s^2] tolerated before the noise is inflated (rule 2 of
            the module docstring): 0.1 m/s^2, five times the per-sample noise of the norm (2 mg) plus
            a scale-factor error of about 0.5 %.
        accel_skip_norm_error_mps2: norm error [m/s^2] above which the sample is skipped (rule 1):
            2.5 m/s^2 (a quarter of g), a clear manoeuvre or a shock.
        accel_nis_gate: chi-square threshold of the accelerometer innovation (2 dof): 13.82, the 99.9 %
            quantile.
        accel_reject_timeout_s: after this long with every accelerometer sample rejected by the gate
            [s], the next sample is used with an inflated tilt variance (rule 3): 5 s, longer than the
            sustained accelerations of a small rotorcraft flying on optic flow.
        mag_noise_gauss: magnetometer per-sample noise std per axis [gauss]; HMC5883L datasheet noise
            floor: 2 milli-gauss.
        mag_heading_unmodelled_sigma_rad: std of the heading error [rad] besides the sensor noise: the
            residual of the hard- and soft-iron calibration and of the motors' currents; 2 deg.
        mag_field_gauss: total intensity of the Earth's field at the site [gauss]; Chiba, Japan
            (World Magnetic Model): 0.46 gauss.
        mag_inclination_rad: dip of the field below the horizontal [rad], positive down; Chiba: 49 deg.
        mag_declination_rad: angle from true north to magnetic north [rad], positive east; Chiba:
            -7.5 deg (magnetic north 7.5 deg west of true north).
        mag_field_tolerance: relative difference of the measured field strength from
            ``mag_field_gauss`` above which the sample is skipped (a nearby magnet or current): 0.25.
        mag_nis_gate: chi-square threshold of the heading innovation (1 dof): 10.83, the 99.9 % quantile.
        mag_reject_timeout_s: after this long with every magnetometer sample rejected by the gate [s],
            the next sample is used with an inflated heading variance: 5 s, over which the gyros alone
            keep the heading within a fraction of a degree once their bias is known.
        initial_attitude_sigma_rad: std per axis of the attitude error after an initialisation [rad]:
            15 deg, generous for a vehicle initialised while being handled, and large enough that the
            first updates are not gated.
        initial_gyro_bias_sigma_radps: std per axis of the gyro bias at switch-on [rad/s]; the turn-on
            bias of a calibrated MPU-6000 stays within about 1 deg/s.
        max_gap_s: a time step longer than this [s] is a gap in the IMU stream (the normal step is 0.02 s).
        gap_rate_sigma_radps: std per axis [rad/s] of the unknown angular-rate change during a gap: over
            a gap of ``dt`` the attitude variance grows by ``(gap_rate_sigma * dt)^2`` more than the gyro
            noise alone gives, because one sample cannot tell what happened in between. 0.3 rad/s, the
            rates of gentle flight.
    """

    gyro_noise_density_radps_per_rthz: float = math.radians(0.005)
    gyro_bias_random_walk_radps_per_rts: float = 3e-5
    accel_noise_density_mps2_per_rthz: float = 400e-6 * GRAVITY_MPS2
    imu_noise_bandwidth_hz: float = 25.0
    accel_unmodelled_sigma_mps2: float = 0.3
    accel_norm_deadband_mps2: float = 0.1
    accel_skip_norm_error_mps2: float = 2.5
    accel_nis_gate: float = 13.82
    accel_reject_timeout_s: float = 5.0
    mag_noise_gauss: float = 0.002
    mag_heading_unmodelled_sigma_rad: float = math.radians(2.0)
    mag_field_gauss: float = 0.46
    mag_inclination_rad: float = math.radians(49.0)
    mag_declination_rad: float = math.radians(-7.5)
    mag_field_tolerance: float = 0.25
    mag_nis_gate: float = 10.83
    mag_reject_timeout_s: float = 5.0
    initial_attitude_sigma_rad: float = math.radians(15.0)
    initial_gyro_bias_sigma_radps: float = math.radians(1.0)
    max_gap_s: float = 0.5
    gap_rate_sigma_radps: float = 0.3

    def __post_init__(self) -> None:
        for name in (
            "gyro_noise_density_radps_per_rthz",
            "gyro_bias_random_walk_radps_per_rts",
            "accel_noise_density_mps2_per_rthz",
            "accel_unmodelled_sigma_mps2",
            "accel_norm_deadband_mps2",
            "mag_noise_gauss",
            "mag_heading_unmodelled_sigma_rad",
            "gap_rate_sigma_radps",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {value}")
        for name in (
            "imu_noise_bandwidth_hz",
            "accel_skip_norm_error_mps2",
            "accel_nis_gate",
            "accel_reject_timeout_s",
            "mag_field_gauss",
            "mag_nis_gate",
            "mag_reject_timeout_s",
            "initial_attitude_sigma_rad",
            "initial_gyro_bias_sigma_radps",
            "max_gap_s",
        ):
            value = getattr(self, name)
            if not (value > 0.0 and not math.isnan(value)):
                raise ValueError(f"{name} must be positive, got {value}")
        if self.accel_noise_density_mps2_per_rthz == 0.0 and self.accel_unmodelled_sigma_mps2 == 0.0:
            raise ValueError(
                "accel_noise_density_mps2_per_rthz and accel_unmodelled_sigma_mps2 cannot both be zero "
                "(the accelerometer update needs a noise)"
            )
        if self.mag_noise_gauss == 0.0 and self.mag_heading_unmodelled_sigma_rad == 0.0:
            raise ValueError(
                "mag_noise_gauss and mag_heading_unmodelled_sigma_rad cannot both be zero "
                "(the magnetometer update needs a noise)"
            )
        if not abs(self.mag_inclination_rad) < math.radians(85.0):
            raise ValueError(
                f"mag_inclination_rad must be within +-85 deg (a horizontal field is needed for heading), "
                f"got {math.degrees(self.mag_inclination_rad):.1f} deg"
            )
        if not abs(self.mag_declination_rad) <= math.pi:
            raise ValueError(f"mag_declination_rad must be within [-pi, pi], got {self.mag_declination_rad}")
        if not 0.0 < self.mag_field_tolerance < 1.0:
            raise ValueError(f"mag_field_tolerance must be within (0, 1), got {self.mag_field_tolerance}")

    @property
    def gyro_noise_std_radps(self) -> float:
        """Per-sample gyro noise std per axis [rad/s]."""
        return self.gyro_noise_density_radps_per_rthz * math.sqrt(self.imu_noise_bandwidth_hz)

    @property
    def accel_noise_std_mps2(self) -> float:
        """Per-sample accelerometer noise std per axis [m/s^2]."""
        return self.accel_noise_density_mps2_per_rthz * math.sqrt(self.imu_noise_bandwidth_hz)

    @property
    def mag_horizontal_gauss(self) -> float:
        """Horizontal component of the Earth's field at the site [gauss]."""
        return self.mag_field_gauss * math.cos(self.mag_inclination_rad)


def specific_force_to_world(R_WB: Rotation | np.ndarray, accel_B_mps2: npt.ArrayLike) -> np.ndarray:
    """Gravity-compensated world acceleration a_W = R_WB a_B + g_W, (3,) NED [m/s^2].

    ``accel_B_mps2`` (3,) is the accelerometer's specific force in body FRD; at rest it is
    ``R_WB^T (0, 0, -g)`` and the result is zero. The climb acceleration (up positive) is ``-a_W[2]``.
    """
    R = R_WB.as_matrix() if isinstance(R_WB, Rotation) else R_WB
    a_W: np.ndarray = R @ np.asarray(accel_B_mps2, dtype=float) + GRAVITY_W
    return a_W


def _as_vector3(value: npt.ArrayLike, name: str) -> np.ndarray:
    vector = np.asarray(value, dtype=float)
    if vector.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {vector.shape}")
    return vector


def _finite3(v: np.ndarray) -> bool:
    # math.isfinite per element: numpy.all(numpy.isfinite(v)) costs 4 us on a 3-vector, at 50 Hz.
    v0, v1, v2 = v.tolist()
    return math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2)


_I6 = np.eye(6)
_I6.flags.writeable = False
#: The accelerometer's measurement matrix: its innovation (world x, y of the measured down) is the
#: tilt error (-dtheta_y, dtheta_x).
_H_ACCEL = np.zeros((2, 6))
_H_ACCEL[0, 1] = -1.0
_H_ACCEL[1, 0] = 1.0
_H_ACCEL.flags.writeable = False
#: The magnetometer's: its innovation (the heading error) is -dtheta_z.
_H_MAG = np.zeros((1, 6))
_H_MAG[0, 2] = -1.0
_H_MAG.flags.writeable = False
#: The error state before an update: zero, the nominal state carries the estimate.
_ZERO_ERROR = np.zeros(6)
_ZERO_ERROR.flags.writeable = False


def _symmetrised(P: np.ndarray) -> np.ndarray:
    """0.5 (P + P^T), in P's own memory (P is a new array of the caller's)."""
    P += P.T.copy()  # the copy: adding a transposed view of itself would make numpy buffer it (3 us)
    P *= 0.5
    return P


class Ahrs:
    """The multiplicative EKF of the module docstring.

    Diagnostics, updated by every :meth:`update`: ``last_accel`` and ``last_mag``, the
    :class:`~onboard.estimation.kalman_update.UpdateInfo` of the accelerometer's and the magnetometer's
    updates (None when the sample did not reach the gate: skipped, or not given). The accelerometer's
    innovation (2,) [rad] is the tilt error it sees (world x, y), the magnetometer's (1,) [rad] the
    heading error; their error-state prior is zero. Their ``nis`` is the gate's, against the normal
    noise (the accelerometer's update itself uses the inflated noise of rule 3, which its
    ``innovation_cov`` includes). And the counters ``accel_updates``, ``accel_skipped_norm``,
    ``accel_rejected_nis``, ``accel_forced``, ``mag_updates``, ``mag_rejected`` (field strength),
    ``mag_rejected_nis``, ``mag_forced``.
    """

    def __init__(self, params: AhrsParams | None = None) -> None:
        self.params = params if params is not None else AhrsParams()
        self._set_attitude(np.eye(3))
        self._updates_since_orthonormalisation = 0
        self._bias_radps = np.zeros(3)
        self._P = np.zeros((6, 6))
        self._initialised = False
        self._last_time_us: int | None = None
        self._rates_radps = np.zeros(3)
        # The transition matrix of the propagation, kept: only its upper right block changes (a view).
        self._Phi = np.eye(6)
        self._Phi_attitude_bias = self._Phi[0:3, 3:6]
        # The process noise of the latest step length (the same at every regular sample).
        self._q_dt_s = math.nan
        self._Q = np.zeros((6, 6))
        self._accel_gate = GiveWayGate(self.params.accel_nis_gate, self.params.accel_reject_timeout_s)
        self._mag_gate = GiveWayGate(self.params.mag_nis_gate, self.params.mag_reject_timeout_s)
        self.last_accel: UpdateInfo | None = None
        self.last_mag: UpdateInfo | None = None
        self.accel_updates = 0
        self.accel_skipped_norm = 0
        self.accel_rejected_nis = 0
        self.accel_forced = 0
        self.mag_updates = 0
        self.mag_rejected = 0
        self.mag_rejected_nis = 0
        self.mag_forced = 0

    # ------------------------------------------------------------------------------ initialisation

    def initialise(self, accel_B_mps2: npt.ArrayLike, mag_B_gauss: npt.ArrayLike | None = None) -> None:
        """Tilt from the accelerometer (assumed at rest), heading from the magnetometer.

        Without a magnetometer sample the heading is set to north with a standard deviation of pi
        (unknown); the first magnetometer update then sets it. The gyro bias starts at zero.
        """
        accel = _as_vector3(accel_B_mps2, "accel_B_mps2")
        norm = float(np.linalg.norm(accel))
        if not (math.isfinite(norm) and norm > 0.1 * GRAVITY_MPS2):
            raise ValueError(f"accel_B_mps2 must show gravity to initialise the tilt, got {accel}")
        roll = math.atan2(-accel[1], -accel[2])
        pitch = math.atan2(accel[0], math.hypot(accel[1], accel[2]))
        R_tilt = rotation_from_euler_321(roll, pitch, 0.0)
        heading_sigma_rad = math.pi
        yaw = 0.0
        if mag_B_gauss is not None:
            mag = _as_vector3(mag_B_gauss, "mag_B_gauss")
            mag_tilted = R_tilt.apply(mag)
            if np.all(np.isfinite(mag_tilted)) and math.hypot(mag_tilted[0], mag_tilted[1]) > 0.0:
                yaw = wrap_pi(self.params.mag_declination_rad - math.atan2(mag_tilted[1], mag_tilted[0]))
                heading_sigma_rad = self.params.initial_attitude_sigma_rad
        self.initialise_to(rotation_from_euler_321(roll, pitch, yaw), np.zeros(3))
        self._P[2, 2] = heading_sigma_rad**2

    def initialise_to(
        self,
        R_WB: Rotation | np.ndarray,
        gyro_bias_radps: npt.ArrayLike = (0.0, 0.0, 0.0),
        attitude_sigma_rad: float | None = None,
        gyro_bias_sigma_radps: float | None = None,
    ) -> None:
        """Start from a given attitude and gyro bias (3,) [rad/s], with the given (or the parameters'
        initial) standard deviations per axis."""
        bias = _as_vector3(gyro_bias_radps, "gyro_bias_radps")
        attitude_sigma = (
            self.params.initial_attitude_sigma_rad if attitude_sigma_rad is None else attitude_sigma_rad
        )
        bias_sigma = (
            self.params.initial_gyro_bias_sigma_radps
            if gyro_bias_sigma_radps is None
            else gyro_bias_sigma_radps
        )
        if not attitude_sigma > 0.0:
            raise ValueError(f"attitude_sigma_rad must be positive, got {attitude_sigma}")
        if not bias_sigma > 0.0:
            raise ValueError(f"gyro_bias_sigma_radps must be positive, got {bias_sigma}")
        R = R_WB.as_matrix() if isinstance(R_WB, Rotation) else np.asarray(R_WB, dtype=float)
        if R.shape != (3, 3):
            raise ValueError(f"R_WB must be a Rotation or a 3x3 matrix, got shape {R.shape}")
        self._set_attitude(orthonormalised(R))
        self._bias_radps = bias.copy()
        self._P = np.diag([attitude_sigma**2] * 3 + [bias_sigma**2] * 3)
        self._accel_gate.reset()
        self._mag_gate.reset()
        self._initialised = True

    def sensor_changed(self) -> None:
        """Another IMU feeds the filter from now on (the one flown on failed): the attitude is kept,
        but the gyro bias learnt was the old sensor's, which says nothing of the new one's; it starts
        again at zero with the initial uncertainty, uncorrelated with the attitude, and the gates
        forget the old sensor's rejections."""
        P = self._P.copy()
        P[3:6, :] = 0.0
        P[:, 3:6] = 0.0
        P[3:6, 3:6] = np.eye(3) * self.params.initial_gyro_bias_sigma_radps**2
        self._P = P
        self._bias_radps = np.zeros(3)
        self._accel_gate.reset()
        self._mag_gate.reset()

    # ---------------------------------------------------------------------------------------- update

    def update(
        self,
        time_us: int,
        gyro_B_radps: npt.ArrayLike,
        accel_B_mps2: npt.ArrayLike,
        mag_B_gauss: npt.ArrayLike | None = None,
    ) -> None:
        """Propagate to ``time_us`` with the bias-corrected gyro, then correct with the accelerometer
        and (when given) the magnetometer.

        Args:
            time_us: sample time [us]; must be later than the previous update's.
            gyro_B_radps: (3,) angular rate, body FRD [rad/s], the mean rate since the previous sample.
            accel_B_mps2: (3,) specific force, body FRD [m/s^2]; a non-finite sample is skipped.
            mag_B_gauss: (3,) magnetic field, body FRD [gauss], or None; a non-finite sample is skipped.

        The first call initialises from accel and mag (:meth:`initialise`) unless the filter was
        initialised already.
        """
        time_us = int(time_us)
        gyro = _as_vector3(gyro_B_radps, "gyro_B_radps")
        if not _finite3(gyro):
            raise ValueError(f"gyro_B_radps must be finite, got {gyro}")
        accel = _as_vector3(accel_B_mps2, "accel_B_mps2")
        mag = None if mag_B_gauss is None else _as_vector3(mag_B_gauss, "mag_B_gauss")
        if self._last_time_us is not None and time_us <= self._last_time_us:
            raise ValueError(
                f"update time_us={time_us} must be later than the previous update's "
                f"time_us={self._last_time_us}"
            )
        self.last_accel = None
        self.last_mag = None
        if not self._initialised:
            self.initialise(accel, mag)
            self._last_time_us = time_us
            self._rates_radps = gyro - self._bias_radps
            return
        if self._last_time_us is not None:
            self._propagate(gyro, (time_us - self._last_time_us) / US_PER_S)
        self._last_time_us = time_us
        self._correct_with_accel(accel, time_us)
        if mag is not None:
            self._correct_with_mag(mag, time_us)
        self._rates_radps = gyro - self._bias_radps

    def _propagate(self, gyro_B_radps: np.ndarray, dt_s: float) -> None:
        p = self.params
        omega_B = gyro_B_radps - self._bias_radps
        self._set_attitude(np.dot(self._R_WB_matrix, exp_so3(omega_B * dt_s)))
        # Phi = [[I, -R_WB dt], [0, I]], written into a kept buffer: only its upper right block changes.
        np.multiply(self._R_WB_matrix, -dt_s, out=self._Phi_attitude_bias)
        Phi = self._Phi
        if dt_s != self._q_dt_s:
            attitude_var = (p.gyro_noise_std_radps * dt_s) ** 2
            if dt_s > p.max_gap_s:
                attitude_var += (p.gap_rate_sigma_radps * dt_s) ** 2
            bias_var = p.gyro_bias_random_walk_radps_per_rts**2 * dt_s
            self._q_dt_s = dt_s
            self._Q = np.diag((attitude_var, attitude_var, attitude_var, bias_var, bias_var, bias_var))
        P = np.dot(np.dot(Phi, self._P), Phi.T)
        P += self._Q
        self._P = _symmetrised(P)

    def _set_attitude(self, R_WB: np.ndarray) -> None:
        self._R_WB_matrix = R_WB
        self._R_WB_matrix.flags.writeable = False
        self._R_WB_rotation: Rotation | None = None

    def _apply_correction(self, dx: np.ndarray) -> None:
        R = np.dot(exp_so3(dx[0:3]), self._R_WB_matrix)
        self._updates_since_orthonormalisation += 1
        if self._updates_since_orthonormalisation >= _ORTHONORMALISE_EVERY:
            R = orthonormalised(R)
            self._updates_since_orthonormalisation = 0
        self._set_attitude(R)
        self._bias_radps = self._bias_radps + dx[3:6]

    def _correct_with_accel(self, accel_B: np.ndarray, time_us: int) -> None:
        # Written out on floats where the operands are 2- and 3-vectors and 2x2 matrices: numpy's
        # per-call overhead (about 1 us) is more than their arithmetic, and this runs at 50 Hz. The
        # measurement matrix H picks and signs two entries of the error state, so H P H^T and P H^T
        # are entries and columns of P, exactly as the matrix products give them.
        p = self.params
        a0, a1, a2 = accel_B.tolist()
        norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if not math.isfinite(norm) or norm == 0.0:
            return
        norm_error = abs(norm - GRAVITY_MPS2)
        if norm_error > p.accel_skip_norm_error_mps2:
            self.accel_skipped_norm += 1
            return
        # The measured down direction in the world: R_WB (-a_B / |a_B|).
        m0, m1, m2 = -a0 / norm, -a1 / norm, -a2 / norm
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R_WB_matrix.tolist()
        d0 = r00 * m0 + r01 * m1 + r02 * m2
        d1 = r10 * m0 + r11 * m1 + r12 * m2
        d2 = r20 * m0 + r21 * m1 + r22 * m2
        horizontal = math.hypot(d0, d1)
        # Horizontal components rescaled to the tilt angle: the innovation stays the rotation vector of
        # the tilt error however large it is.
        scale = math.atan2(horizontal, d2) / horizontal if horizontal > 1e-12 else 1.0
        y0, y1 = d0 * scale, d1 * scale
        (P00, P01), (P10, P11) = self._P[0:2, 0:2].tolist()
        # S_normal = H P H^T + I normal_var, with H = _H_ACCEL.
        normal_var = (p.accel_noise_std_mps2**2 + p.accel_unmodelled_sigma_mps2**2) / GRAVITY_MPS2**2
        s00, s01, s10, s11 = P11 + normal_var, -P10, -P01, P00 + normal_var
        det = s00 * s11 - s01 * s10
        # nis = y^T S_normal^-1 y
        i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
        nis = (y0 * i00 + y1 * i10) * y0 + (y0 * i01 + y1 * i11) * y1
        verdict = self._accel_gate.check(nis, time_us)
        if verdict is GateVerdict.REJECT:
            y = np.array((y0, y1))
            S_normal = np.array(((s00, s01), (s10, s11)))
            self.last_accel = UpdateInfo(time_us, _ZERO_ERROR, self._P, y, S_normal, nis=nis)
            self.accel_rejected_nis += 1
            return
        if verdict is GateVerdict.FORCE:
            # Rejected for too long: the estimate is more likely wrong than the vehicle still manoeuvring.
            yy = y0 * y0 + y1 * y1
            self._P = self._P.copy()
            self._P[0:2, 0:2] += np.eye(2) * yy
            (P00, P01), (P10, P11) = self._P[0:2, 0:2].tolist()
            self.accel_forced += 1
        inflation_var = (
            2.0 * GRAVITY_MPS2 * max(0.0, norm_error - p.accel_norm_deadband_mps2) / GRAVITY_MPS2**2
        )
        r = normal_var + inflation_var
        R = np.eye(2) * r
        # S = H P H^T + R
        s00, s01, s10, s11 = P11 + r, -P10, -P01, P00 + r
        S = np.array(((s00, s01), (s10, s11)))
        S_inverse = np.array(((s11, -s01), (-s10, s00))) / (s00 * s11 - s01 * s10)
        P_prior = self._P
        # K = P H^T S^-1, P H^T being the columns -P[:, 1] and P[:, 0].
        PHt = np.empty((6, 2))
        np.negative(P_prior[:, 1], out=PHt[:, 0])
        PHt[:, 1] = P_prior[:, 0]
        K = np.dot(PHt, S_inverse)
        y = np.array((y0, y1))
        self._apply_correction(np.dot(K, y))
        self._P = joseph_update(P_prior, K, _H_ACCEL, R)
        self.last_accel = UpdateInfo(
            time_us, _ZERO_ERROR, P_prior, y, S, K, nis, accepted=True, forced=verdict is GateVerdict.FORCE
        )
        self.accel_updates += 1

    def _correct_with_mag(self, mag_B: np.ndarray, time_us: int) -> None:
        # On floats where the operands are 3-vectors (_correct_with_accel says why); H picks the
        # heading entry of the error state, so H P H^T is P[2, 2] and P H^T the column -P[:, 2].
        p = self.params
        b0, b1, b2 = mag_B.tolist()
        norm = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if not math.isfinite(norm):
            return
        if abs(norm - p.mag_field_gauss) > p.mag_field_tolerance * p.mag_field_gauss:
            self.mag_rejected += 1
            return
        # The measured field in the world: R_WB mag_B (its horizontal components).
        (r00, r01, r02), (r10, r11, r12), vertical_B = self._R_WB_matrix.tolist()
        w0 = r00 * b0 + r01 * b1 + r02 * b2
        w1 = r10 * b0 + r11 * b1 + r12 * b2
        if math.hypot(w0, w1) < 0.25 * p.mag_horizontal_gauss:
            # The measured field looks nearly vertical: the heading is not observable from it.
            self.mag_rejected += 1
            return
        y = wrap_pi(math.atan2(w1, w0) - p.mag_declination_rad)
        r = (p.mag_noise_gauss / p.mag_horizontal_gauss) ** 2 + p.mag_heading_unmodelled_sigma_rad**2
        S = float(self._P[2, 2]) + r
        nis = y * y / S
        verdict = self._mag_gate.check(nis, time_us)
        if verdict is GateVerdict.REJECT:
            self.last_mag = UpdateInfo.of_scalar(time_us, _ZERO_ERROR, self._P, y, S, nis)
            self.mag_rejected_nis += 1
            return
        if verdict is GateVerdict.FORCE:
            self._P = self._P.copy()
            self._P[2, 2] += y * y
            S = float(self._P[2, 2]) + r
            self.mag_forced += 1
        P_prior = self._P
        # K = P H^T / S
        K = np.empty((6, 1))
        np.divide(P_prior[:, 2], -S, out=K[:, 0])
        # Heading only: no tilt correction, and only the bias component about the world vertical.
        K[0:2, 0] = 0.0
        k3, k4, k5 = K[3:6, 0].tolist()
        along = vertical_B[0] * k3 + vertical_B[1] * k4 + vertical_B[2] * k5
        K[3:6, 0] = (vertical_B[0] * along, vertical_B[1] * along, vertical_B[2] * along)
        self._apply_correction(K[:, 0] * y)
        self._P = joseph_update(P_prior, K, _H_MAG, np.array(((r,),)))
        self.last_mag = UpdateInfo.of_scalar(
            time_us, _ZERO_ERROR, P_prior, y, S, nis, K, forced=verdict is GateVerdict.FORCE
        )
        self.mag_updates += 1

    # ------------------------------------------------------------------------------------- outputs

    @property
    def initialised(self) -> bool:
        """True once the filter has an attitude (after :meth:`initialise`, :meth:`initialise_to` or the
        first :meth:`update`)."""
        return self._initialised

    @property
    def time_us(self) -> int | None:
        """Time of the latest update [us], None before the first."""
        return self._last_time_us

    @property
    def R_WB(self) -> Rotation:
        """Estimated attitude, body FRD to world NED, as a scipy Rotation (built on demand)."""
        if self._R_WB_rotation is None:
            self._R_WB_rotation = Rotation.from_matrix(self._R_WB_matrix)
        return self._R_WB_rotation

    @property
    def R_WB_matrix(self) -> np.ndarray:
        """Estimated attitude, body FRD to world NED, (3, 3) read-only matrix (replaced, never changed,
        at each update)."""
        return self._R_WB_matrix

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        """Estimated gyro bias, (3,) body FRD [rad/s] (a copy)."""
        return self._bias_radps.copy()

    @property
    def rates_frd_radps(self) -> np.ndarray:
        """Latest gyro sample minus the estimated bias, (3,) body FRD [rad/s] (a copy)."""
        return self._rates_radps.copy()

    @property
    def covariance(self) -> np.ndarray:
        """Error-state covariance (6, 6): [attitude error, world frame (rad); gyro bias (rad/s)] (a copy)."""
        return self._P.copy()

    @property
    def euler_321(self) -> np.ndarray:
        """(roll, pitch, yaw) [rad], aerospace 3-2-1 convention."""
        return np.array(euler_321_from_matrix(self._R_WB_matrix))

    def climb_acceleration_mps2(self, accel_B_mps2: np.ndarray) -> float:
        """The upward (climb) component of :meth:`world_acceleration_mps2`, -a_W[2] [m/s^2], of a
        specific force sample (3,) [m/s^2] (on floats: the barometric height filter takes it at every
        IMU sample)."""
        a0, a1, a2 = accel_B_mps2.tolist()
        r20, r21, r22 = self._R_WB_matrix[2].tolist()
        climb: float = -(r20 * a0 + r21 * a1 + r22 * a2 + GRAVITY_MPS2)
        return climb

    def world_acceleration_mps2(self, accel_B_mps2: npt.ArrayLike) -> np.ndarray:
        """Gravity-compensated world acceleration (3,) NED [m/s^2] of a specific force sample, with the
        current attitude (:func:`specific_force_to_world`)."""
        return specific_force_to_world(self._R_WB_matrix, accel_B_mps2)
