"""Barometer-inertial height filter: height and climb rate from the barometer and the world vertical
acceleration, without vision.

The EMERGENCY_LAND descent flies on it ("descend on barometer and IMU alone", docs/architecture.md section 6).
A linear Kalman filter with the state

    x = [height_m (above the take-off point, up positive), climb_rate_mps (up positive),
         accel_bias_mps2 (bias of the vertical acceleration input, up positive)]

Prediction (:meth:`BaroHeightFilter.predict`, 50 Hz) with the world vertical acceleration from the
AHRS, ``accel_up = -a_W[2]`` (see :func:`onboard.estimation.ahrs.specific_force_to_world`), modelled as
``accel_up = true climb acceleration + accel_bias + white noise``; the bias random-walks.

Update (:meth:`BaroHeightFilter.update_pressure`, 50 Hz) with the barometric height
``protocol.geometry.atmosphere.height_above_reference_m(p, reference) + reference height``. A sample whose
normalised innovation squared exceeds ``baro_nis_gate`` (chi-square, 1 dof) is rejected and counted
(``outliers_rejected``): a pressure spike (a gust on the port, propeller wash) cannot throw the height
off. So that a real, lasting step (the filter being wrong) is not locked out, once every sample has
been rejected for ``baro_reject_timeout_s`` the height variance is raised by the squared innovation and
the sample is used (``outliers_forced``).

A barometer that steps (a door opening, sun on the sensor, a gust held on the port) shows as a run of
rejected samples that all read off by about the same height, on the same side: after
``step_samples`` of them in a row, each off by at least ``step_min_m``, the filter takes the run's
median as the step and re-references the barometer by it (``steps_detected``, ``last_step_m``): the
height goes on from the accelerometers' prediction, and the barometer, shifted, is used again at
once. It is judged against the inertial prediction only, which is what a gate can judge against: a
step smaller than the gate (about 0.4 m in a hover, where the innovation's std is 0.12 m) is taken
as height and followed; a filter gone wrong faster than ``step_min_m`` in 0.1 s would be taken for a
step (the accelerometers do not let the height filter run off so fast).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.estimation.give_way_gate import GateVerdict, GiveWayGate
from onboard.estimation.kalman_update import UpdateInfo
from protocol.conventions import US_PER_S
from protocol.geometry.atmosphere import height_above_reference_m


@dataclass(frozen=True)
class BaroHeightParams:
    """Noise model and gating of the height filter.

    Attributes:
        baro_noise_m: per-sample noise std of the barometric height [m]. MS5611-class sensor at its
            highest oversampling: 0.012 hPa RMS, 0.1 m with the -0.12 hPa/m pressure gradient near sea
            level.
        accel_noise_density_mps2_per_rthz: white-noise density of the vertical acceleration input
            [m/s^2/sqrt(Hz)]; the velocity random walk of the prediction. The accelerometer alone has
            400 ug/sqrt(Hz) (0.004); in flight the vibration left after the IMU's filter and the tilt
            error of the AHRS dominate: 0.05, i.e. 0.25 m/s^2 per 50 Hz sample.
        accel_bias_random_walk_mps2_per_rts: random walk of the vertical acceleration bias
            [m/s^2/sqrt(s)]. It follows the accelerometer bias (3e-4 m/s^2/sqrt(s) for an MPU-6000-class
            part) and the slowly changing tilt error of the AHRS, which turns horizontal accelerometer
            biases into vertical ones: 0.01, a change of 0.1 m/s^2 over 100 s.
        initial_height_sigma_m: std of the initial height [m], and of the height after
            :meth:`BaroHeightFilter.set_reference` reset it; one barometer sample, 0.1 m.
        initial_climb_rate_sigma_mps: std of the initial climb rate [m/s]: 0.1 m/s, a vehicle on the
            ground or held in a hover.
        initial_accel_bias_sigma_mps2: std of the initial vertical acceleration bias [m/s^2]: 0.3 m/s^2,
            an uncalibrated accelerometer bias (up to 50-80 mg before calibration) after most of it is
            removed by the factory calibration, plus a degree or two of AHRS tilt error.
        baro_nis_gate: chi-square threshold of the barometer innovation (1 dof): 10.83, the 99.9 %
            quantile.
        baro_reject_timeout_s: after this long with every barometer sample rejected [s], the next one is
            used with an inflated height variance: 1 s, as the height may not dead-reckon on the
            accelerometers for longer in a descent to the ground.
        max_pressure_lag_s: a pressure sample older than the filter's time by more than this [s] is
            discarded (counted in ``stale_samples``); a smaller lag is handled exactly in the
            measurement model. 0.1 s, five samples at 50 Hz.
        step_samples: rejected samples in a row, off to the same side, that make a step: 5 (0.1 s).
            Ten times the gate's false-rejection rate of 0.1 % makes a chance of 1e-15 that noise does.
        step_min_m: the smallest innovation [m] a step's samples have: 0.5 m, five per-sample noise
            stds, above the gate's own bound in a hover.
        no_accel_noise_density_mps2_per_rthz: the acceleration noise once no accelerometer is left
            [m/s^2/sqrt(Hz)], when the prediction is the thrust's acceleration, level: 0.3, for the
            thrust's lag, the unknown tilt and the wind's vertical push. With no prediction at all
            (zero acceleration) the filter would be the barometer's alone, too slow for the land
            detector (a climb rate of 0.1 m/s std takes 0.6 s to follow the start of a descent, and
            meanwhile a vehicle asked down that does not seem to move is taken as landed).
    """

    baro_noise_m: float = 0.1
    accel_noise_density_mps2_per_rthz: float = 0.05
    accel_bias_random_walk_mps2_per_rts: float = 0.01
    initial_height_sigma_m: float = 0.1
    initial_climb_rate_sigma_mps: float = 0.1
    initial_accel_bias_sigma_mps2: float = 0.3
    baro_nis_gate: float = 10.83
    baro_reject_timeout_s: float = 1.0
    max_pressure_lag_s: float = 0.1
    step_samples: int = 5
    step_min_m: float = 0.5
    no_accel_noise_density_mps2_per_rthz: float = 0.3

    def __post_init__(self) -> None:
        if self.step_samples < 2:
            raise ValueError(f"step_samples must be at least 2, got {self.step_samples}")
        for name in (
            "baro_noise_m",
            "initial_height_sigma_m",
            "initial_climb_rate_sigma_mps",
            "initial_accel_bias_sigma_mps2",
            "baro_nis_gate",
            "baro_reject_timeout_s",
            "step_min_m",
            "no_accel_noise_density_mps2_per_rthz",
        ):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        for name in (
            "accel_noise_density_mps2_per_rthz",
            "accel_bias_random_walk_mps2_per_rts",
            "max_pressure_lag_s",
        ):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be non-negative and finite, got {value}")


class BaroHeightFilter:
    """The height filter of the module docstring.

    Diagnostics: ``last_update``, the :class:`~onboard.estimation.kalman_update.UpdateInfo` of the
    latest pressure sample that reached the gate (innovation (1,) [m], None before the first and after a
    sample that was taken as the reference or discarded as stale), and the counters ``updates``,
    ``outliers_rejected``, ``outliers_forced``, ``stale_samples``.
    """

    def __init__(self, params: BaroHeightParams | None = None) -> None:
        self.params = params if params is not None else BaroHeightParams()
        p = self.params
        self._x = np.zeros(3)
        self._P = np.diag(
            [
                p.initial_height_sigma_m**2,
                p.initial_climb_rate_sigma_mps**2,
                p.initial_accel_bias_sigma_mps2**2,
            ]
        )
        self._time_us: int | None = None
        self._last_accel_up_mps2 = 0.0
        self._reference_hpa: float | None = None
        self._reference_height_m = 0.0
        self._gate = GiveWayGate(p.baro_nis_gate, p.baro_reject_timeout_s)
        self.last_update: UpdateInfo | None = None
        self.updates = 0
        self.outliers_rejected = 0
        self.outliers_forced = 0
        self.stale_samples = 0
        self.steps_detected = 0
        self.last_step_m = math.nan
        self._step_run: list[float] = []
        self._q_accel = p.accel_noise_density_mps2_per_rthz**2
        #: The accelerometers are gone (:meth:`accelerometer_lost`): a barometer-only filter.
        self.without_accelerometer = False

    def set_reference(self, pressure_hpa: float, height_m: float = 0.0) -> None:
        """Take ``pressure_hpa`` as the pressure at height ``height_m`` [m] above the take-off point
        (normally on the ground before take-off, height 0).

        The height estimate is reset to ``height_m`` with the std of one barometer sample; the climb
        rate and the bias keep their estimates.
        """
        _require_pressure(pressure_hpa)
        if not math.isfinite(height_m):
            raise ValueError(f"height_m must be finite, got {height_m}")
        self._reference_hpa = float(pressure_hpa)
        self._reference_height_m = float(height_m)
        # New arrays, not in-place changes: the latest UpdateInfo keeps its prior by reference.
        x, P = self._x.copy(), self._P.copy()
        x[0] = height_m
        P[0, :] = 0.0
        P[:, 0] = 0.0
        P[0, 0] = self.params.initial_height_sigma_m**2
        self._x, self._P = x, P
        self._gate.reset()

    def predict(self, time_us: int, accel_up_mps2: float) -> None:
        """Advance the state to ``time_us`` with the world vertical acceleration ``accel_up_mps2``
        [m/s^2, up positive] (held since the previous prediction).

        The first call only sets the filter's time. A time equal to the filter's is a zero-length step;
        an earlier one raises ValueError.
        """
        time_us = int(time_us)
        if not math.isfinite(accel_up_mps2):
            raise ValueError(f"accel_up_mps2 must be finite, got {accel_up_mps2}")
        if self._time_us is not None:
            if time_us < self._time_us:
                raise ValueError(
                    f"predict time_us={time_us} is earlier than the filter's time_us={self._time_us}"
                )
            self._propagate((time_us - self._time_us) / US_PER_S, float(accel_up_mps2))
        self._time_us = time_us
        self._last_accel_up_mps2 = float(accel_up_mps2)

    def update_pressure(self, time_us: int, pressure_hpa: float) -> bool:
        """Correct with a static pressure [hPa] measured at ``time_us``; returns True if it was used.

        Without a reference the first pressure becomes the reference (height 0). A sample newer than the
        filter's time first predicts to it with the latest acceleration; an older one (by at most
        ``max_pressure_lag_s``) is compared with the height at its own time, ``h - climb_rate * lag``.
        """
        time_us = int(time_us)
        _require_pressure(pressure_hpa)
        if self._time_us is None:
            self._time_us = time_us
        self.last_update = None
        if self._reference_hpa is None:
            self.set_reference(pressure_hpa)
            return True
        if time_us > self._time_us:
            self.predict(time_us, self._last_accel_up_mps2)
        lag_s = (self._time_us - time_us) / US_PER_S
        if lag_s > self.params.max_pressure_lag_s:
            self.stale_samples += 1
            return False
        # The matrix products below are written out on floats: on a 3-state filter at 50 Hz numpy's
        # per-call overhead (about 1 us) is several times their arithmetic. H = (1, -lag, 0): the
        # height at the sample's time, h - climb_rate * lag.
        p = self.params
        z_m = height_above_reference_m(pressure_hpa, self._reference_hpa) + self._reference_height_m
        R = p.baro_noise_m**2
        x0, x1, x2 = self._x.tolist()
        y = z_m - (x0 - lag_s * x1)
        P = self._P.tolist()
        # a = P H, and S = H P H^T + R
        a0, a1, a2 = (row[0] - lag_s * row[1] for row in P)
        S = (a0 - lag_s * a1) + R
        nis = y * y / S
        verdict = self._gate.check(nis, time_us)
        if verdict is GateVerdict.REJECT:
            self.last_update = UpdateInfo.of_scalar(time_us, self._x, self._P, y, S, nis)
            self.outliers_rejected += 1
            self._watch_for_step(y)
            return False
        self._step_run.clear()
        if verdict is GateVerdict.FORCE:
            # Rejected for too long: the height estimate is more likely wrong than the barometer.
            self._P = self._P.copy()
            self._P[0, 0] += y * y
            P = self._P.tolist()
            a0, a1, a2 = (row[0] - lag_s * row[1] for row in P)
            S = (a0 - lag_s * a1) + R
            self.outliers_forced += 1
        x_prior, P_prior = self._x, self._P
        k = (a0 / S, a1 / S, a2 / S)
        self._x = np.array((x0 + k[0] * y, x1 + k[1] * y, x2 + k[2] * y))
        # The Joseph form, valid for any gain (onboard.estimation.kalman_update), for one scalar
        # measurement: P - k a^T - a k^T + S k k^T.
        a = (a0, a1, a2)
        self._P = np.array(
            [[P[i][j] - k[i] * a[j] - k[j] * a[i] + S * k[i] * k[j] for j in range(3)] for i in range(3)]
        )
        self.last_update = UpdateInfo.of_scalar(
            time_us, x_prior, P_prior, y, S, nis, np.array(k), forced=verdict is GateVerdict.FORCE
        )
        self.updates += 1
        return True

    def accelerometer_lost(self) -> None:
        """No accelerometer is left: the caller predicts with a model's acceleration instead (the
        thrust's, level), whose error is larger than the accelerometer's and its bias unknown: the
        acceleration noise becomes ``no_accel_noise_density_mps2_per_rthz`` and the bias starts again
        at zero with its initial std, uncorrelated."""
        self.without_accelerometer = True
        x, P = self._x.copy(), self._P.copy()
        x[2] = 0.0
        P[2, :] = 0.0
        P[:, 2] = 0.0
        P[2, 2] = self.params.initial_accel_bias_sigma_mps2**2
        self._x, self._P = x, P
        self._q_accel = self.params.no_accel_noise_density_mps2_per_rthz**2

    def _watch_for_step(self, innovation_m: float) -> None:
        """Count a rejected sample towards a step; re-reference the barometer when the run is long
        enough (module docstring)."""
        run = self._step_run
        if abs(innovation_m) < self.params.step_min_m or (run and (run[0] > 0) != (innovation_m > 0)):
            run.clear()
            if abs(innovation_m) < self.params.step_min_m:
                return
        run.append(innovation_m)
        if len(run) < self.params.step_samples:
            return
        step_m = float(np.median(run))
        run.clear()
        self._reference_height_m -= step_m
        self._gate.reset()
        self.steps_detected += 1
        self.last_step_m = step_m

    def _propagate(self, dt_s: float, accel_up_mps2: float) -> None:
        # On floats (update_pressure says why), with F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
        # and B = (dt^2 / 2, dt, 0): x = F x + B a, P = F P F^T + Q, symmetrised.
        if dt_s == 0.0:
            return
        p = self.params
        half_dt2 = 0.5 * dt_s**2
        x0, x1, x2 = self._x.tolist()
        self._x = np.array(
            (
                x0 + dt_s * x1 - half_dt2 * x2 + half_dt2 * accel_up_mps2,
                x1 - dt_s * x2 + dt_s * accel_up_mps2,
                x2,
            )
        )
        # Continuous white acceleration noise integrated over the step, and the bias random walk.
        q_accel = self._q_accel
        q00, q01, q11 = q_accel * (dt_s**3 / 3.0), q_accel * (dt_s**2 / 2.0), q_accel * dt_s
        q22 = p.accel_bias_random_walk_mps2_per_rts**2 * dt_s
        # M = F P (its rows), then F P F^T = M F^T (its columns are M's rows against F's rows).
        (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = self._P.tolist()
        m0 = (
            p00 + dt_s * p10 - half_dt2 * p20,
            p01 + dt_s * p11 - half_dt2 * p21,
            p02 + dt_s * p12 - half_dt2 * p22,
        )
        m1 = (p10 - dt_s * p20, p11 - dt_s * p21, p12 - dt_s * p22)
        m2 = (p20, p21, p22)
        rows = [(m[0] + dt_s * m[1] - half_dt2 * m[2], m[1] - dt_s * m[2], m[2]) for m in (m0, m1, m2)]
        rows[0] = (rows[0][0] + q00, rows[0][1] + q01, rows[0][2])
        rows[1] = (rows[1][0] + q01, rows[1][1] + q11, rows[1][2])
        rows[2] = (rows[2][0], rows[2][1], rows[2][2] + q22)
        self._P = np.array([[0.5 * (rows[i][j] + rows[j][i]) for j in range(3)] for i in range(3)])

    # ------------------------------------------------------------------------------------- outputs

    @property
    def time_us(self) -> int | None:
        """The filter's time [us], None before the first call."""
        return self._time_us

    @property
    def reference_hpa(self) -> float | None:
        """The reference pressure [hPa], None until set."""
        return self._reference_hpa

    @property
    def height_m(self) -> float:
        """Height above the take-off point [m], up positive."""
        return float(self._x[0])

    @property
    def climb_rate_mps(self) -> float:
        """Climb rate [m/s], up positive."""
        return float(self._x[1])

    @property
    def accel_bias_mps2(self) -> float:
        """Estimated bias of the vertical acceleration input [m/s^2], up positive."""
        return float(self._x[2])

    @property
    def height_std_m(self) -> float:
        return float(math.sqrt(self._P[0, 0]))

    @property
    def climb_rate_std_mps(self) -> float:
        return float(math.sqrt(self._P[1, 1]))

    @property
    def accel_bias_std_mps2(self) -> float:
        return float(math.sqrt(self._P[2, 2]))

    @property
    def covariance(self) -> np.ndarray:
        """State covariance (3, 3) of [height, climb rate, accel bias] (a copy)."""
        return self._P.copy()


def _require_pressure(pressure_hpa: float) -> None:
    if not (math.isfinite(pressure_hpa) and pressure_hpa > 0.0):
        raise ValueError(f"pressure_hpa must be positive and finite, got {pressure_hpa}")
