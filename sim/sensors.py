"""Simulated sensors: IMU with magnetometer, barometer and GPS, with the noise and biases of low-cost parts.

The paper's vehicle carries a MNAV100CA sensor board: IMU (3 accelerometers, 3 gyros, 3 magnetometers)
at 50 Hz, a static pressure sensor and a GPS receiver at 4 Hz. The models below use the published
figures of current low-cost parts of the same class (InvenSense MPU-6000, Honeywell HMC5883L,
MEAS MS5611, a u-blox consumer receiver), with the GPS degraded to the accuracy the paper states.

Each model reads the true :class:`sim.state.VehicleState` at a time the caller chooses (the simulator
node schedules the rates), takes a ``numpy.random.Generator`` at construction as its only source of
randomness, and so is deterministic for a given seed. Every random process advances by the time since
the model's previous sample, so any schedule with increasing times is handled consistently:

- white noise: a sensor sampled at ``fs`` behind an anti-alias filter at the Nyquist frequency ``fs/2``
  passes a white noise of density ``S`` [unit/sqrt(Hz)] with a per-sample standard deviation
  ``S * sqrt(fs / 2)`` (:func:`discrete_white_noise_std`). ``fs`` is the sensor's configured rate, which
  sets its filter, not the caller's spacing of samples;
- bias random walk: ``b += sigma_rw * sqrt(dt) * N(0, 1)``, ``sigma_rw`` in [unit/sqrt(s)], exact for any dt;
- first-order Gauss-Markov processes (:class:`GaussMarkovProcess`): exact discretisation with
  ``phi = exp(-dt / tau)``, started in their stationary distribution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.conventions import GRAVITY_MPS2, US_PER_S
from protocol.geometry import atmosphere
from protocol.geometry.geodesy import SIMULATED_SITE, GeodeticOrigin, geodetic_of_point
from sim.gauss_markov import GaussMarkovProcess
from sim.state import ATTITUDE, POSITION, RATES, SPECIFIC_FORCE, VELOCITY, VehicleState

#: sqrt(-2 ln 0.05): the radius, in per-axis standard deviations, holding 95 % of a circular 2-D Gaussian.
_RADIUS_95_PER_SIGMA_2D = math.sqrt(-2.0 * math.log(0.05))
#: The two-sided 95 % bound of a 1-D Gaussian, in standard deviations.
_BOUND_95_PER_SIGMA_1D = 1.959963984540054


def discrete_white_noise_std(noise_density: float, sample_rate_hz: float) -> float:
    """Per-sample standard deviation of white noise of density ``noise_density`` [unit/sqrt(Hz)] seen
    through an ideal anti-alias filter at the Nyquist frequency of ``sample_rate_hz``: S * sqrt(fs / 2)."""
    _require_non_negative("noise_density", noise_density)
    _require_positive("sample_rate_hz", sample_rate_hz)
    return noise_density * math.sqrt(sample_rate_hz / 2.0)


# --------------------------------------------------------------------------------------------- IMU


@dataclass(frozen=True)
class MagneticField:
    """The Earth's magnetic field at the flight site, as total intensity, inclination and declination.

    Defaults: Chiba, Japan (35.6 N, 140.1 E), rounded from the World Magnetic Model for the 2020s:
    total intensity about 46,000 nT = 0.46 gauss, inclination 49 deg (field pointing down into the
    ground, northern hemisphere), declination -7.5 deg (magnetic north 7.5 deg west of true north).
    The horizontal component is 0.46 cos 49 deg = 0.30 gauss.

    Attributes:
        total_intensity_gauss: |B| [gauss] (1 gauss = 100,000 nT).
        inclination_deg: dip below the horizontal [deg], positive down.
        declination_deg: angle from true north to magnetic north [deg], positive east.
    """

    total_intensity_gauss: float = 0.46
    inclination_deg: float = 49.0
    declination_deg: float = -7.5

    def __post_init__(self) -> None:
        _require_positive("total_intensity_gauss", self.total_intensity_gauss)
        if not -90.0 <= self.inclination_deg <= 90.0:
            raise ValueError(f"inclination_deg must be within [-90, 90], got {self.inclination_deg}")
        if not -180.0 <= self.declination_deg <= 180.0:
            raise ValueError(f"declination_deg must be within [-180, 180], got {self.declination_deg}")

    def field_W_gauss(self) -> np.ndarray:
        """The field as a world NED vector, (3,) [gauss]."""
        inclination = math.radians(self.inclination_deg)
        declination = math.radians(self.declination_deg)
        horizontal = self.total_intensity_gauss * math.cos(inclination)
        return np.array(
            [
                horizontal * math.cos(declination),
                horizontal * math.sin(declination),
                self.total_intensity_gauss * math.sin(inclination),
            ]
        )


@dataclass(frozen=True)
class MagnetometerParams:
    """Three-axis magnetometer after the Honeywell HMC5883L (datasheet, Form #900405).

    Attributes:
        noise_gauss: per-sample noise std per axis [gauss]. Datasheet "noise floor": 2 milli-gauss
            (standard deviation of 100 samples at the default gain). This is already a per-sample
            figure at the part's own filtering, so it is used as is (no density conversion). The part
            reaches 75 Hz in continuous mode and 160 Hz in single-measurement mode, so 50 Hz is within
            its range.
        hard_iron_sigma_gauss: std per axis [gauss] of the constant hard-iron offset left after a
            calibration, drawn once at construction. Assumed 5 milli-gauss: about 1 deg of heading
            error in the 0.30 gauss horizontal field at the site (the datasheet's offset is removed by
            calibration; what remains depends on the airframe).
        earth_field: the Earth's field at the site.
    """

    noise_gauss: float = 0.002
    hard_iron_sigma_gauss: float = 0.005
    earth_field: MagneticField = field(default_factory=MagneticField)

    def __post_init__(self) -> None:
        _require_non_negative("noise_gauss", self.noise_gauss)
        _require_non_negative("hard_iron_sigma_gauss", self.hard_iron_sigma_gauss)


@dataclass(frozen=True)
class ImuParams:
    """Six-axis IMU after the InvenSense MPU-6000 (Product Specification PS-MPU-6000A-00), plus magnetometer.

    Gyroscope:
        gyro_noise_density_radps_per_rthz: datasheet rate noise spectral density 0.005 deg/s/sqrt(Hz)
            (= 8.7e-5 rad/s/sqrt(Hz)). At 50 Hz the per-sample std is 0.005 * sqrt(25) = 0.025 deg/s
            (4.4e-4 rad/s). (The datasheet's total RMS noise, 0.05 deg/s, is for a 100 Hz bandwidth.)
        gyro_turn_on_bias_sigma_radps: std per axis of the bias at switch-on [rad/s]. The datasheet's
            initial zero-rate output tolerance is +-20 deg/s before calibration; after a factory-level
            calibration 0.5 deg/s (8.7e-3 rad/s) per axis 1-sigma is assumed. Drawn once at construction.
        gyro_bias_random_walk_radps_per_rts: in-run bias random walk [rad/s/sqrt(s)]. The datasheet gives
            no in-run stability figure; 2e-5 rad/s/sqrt(s) is an assumption of the order of published
            Allan-variance fits for MPU-6000/6050-class parts (rounded up). Over a 200 s flight the bias
            wanders by 2.8e-4 rad/s (0.016 deg/s) 1-sigma.

    Accelerometer:
        accel_noise_density_mps2_per_rthz: datasheet power spectral density 400 ug/sqrt(Hz)
            (= 3.9e-3 m/s^2/sqrt(Hz)). At 50 Hz the per-sample std is 2 mg = 0.0196 m/s^2.
        accel_turn_on_bias_sigma_mps2: std per axis of the bias at switch-on [m/s^2]. The datasheet's
            initial zero-g tolerance is +-50 mg (X, Y) and +-80 mg (Z) before calibration; after a
            factory-level calibration 0.05 m/s^2 (about 5 mg) per axis 1-sigma is assumed.
        accel_bias_random_walk_mps2_per_rts: in-run bias random walk [m/s^2/sqrt(s)]; not in the
            datasheet, 3e-4 m/s^2/sqrt(s) assumed (order of Allan-variance fits, rounded up): 4e-3 m/s^2
            (0.4 mg) over 200 s.

    Attributes:
        rate_hz: output rate [Hz]; the paper's IMU runs at 50 Hz. Sets the noise bandwidth.
        magnetometer: the magnetometer sampled with the IMU (the MNAV board reports both at 50 Hz).
    """

    rate_hz: float = 50.0
    gyro_noise_density_radps_per_rthz: float = math.radians(0.005)
    gyro_turn_on_bias_sigma_radps: float = math.radians(0.5)
    gyro_bias_random_walk_radps_per_rts: float = 2e-5
    accel_noise_density_mps2_per_rthz: float = 400e-6 * GRAVITY_MPS2
    accel_turn_on_bias_sigma_mps2: float = 0.05
    accel_bias_random_walk_mps2_per_rts: float = 3e-4
    magnetometer: MagnetometerParams = field(default_factory=MagnetometerParams)

    def __post_init__(self) -> None:
        _require_positive("rate_hz", self.rate_hz)
        for name in (
            "gyro_noise_density_radps_per_rthz",
            "gyro_turn_on_bias_sigma_radps",
            "gyro_bias_random_walk_radps_per_rts",
            "accel_noise_density_mps2_per_rthz",
            "accel_turn_on_bias_sigma_mps2",
            "accel_bias_random_walk_mps2_per_rts",
        ):
            _require_non_negative(name, getattr(self, name))

    @property
    def gyro_noise_std_radps(self) -> float:
        """Per-sample gyro noise std per axis at ``rate_hz`` [rad/s]."""
        return discrete_white_noise_std(self.gyro_noise_density_radps_per_rthz, self.rate_hz)

    @property
    def accel_noise_std_mps2(self) -> float:
        """Per-sample accelerometer noise std per axis at ``rate_hz`` [m/s^2]."""
        return discrete_white_noise_std(self.accel_noise_density_mps2_per_rthz, self.rate_hz)


@dataclass(frozen=True, eq=False)
class ImuSample:
    """One IMU reading (as HIGHRES_IMU carries it).

    Attributes:
        time_us: sample time [us].
        accel_B_mps2: (3,) specific force, body FRD [m/s^2] (about (0, 0, -9.81) at rest, level).
        gyro_B_radps: (3,) angular rate, body FRD [rad/s].
        mag_B_gauss: (3,) magnetic field, body FRD [gauss].
    """

    time_us: int
    accel_B_mps2: np.ndarray
    gyro_B_radps: np.ndarray
    mag_B_gauss: np.ndarray


class Imu:
    """Accelerometers, gyros and magnetometer of the vehicle.

    gyro = omega_B + gyro bias + noise; accel = specific_force_B + accel bias + noise;
    mag = R_WB^T B_W + hard iron + noise. The biases start at their turn-on values (drawn at
    construction) and random-walk by the time since the previous sample.

    Written out on floats, with the sample's 15 normal draws taken in one call: at 50 Hz numpy's
    per-call cost on 3-vectors (about 1 us a call) was most of the sample's time.
    """

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._clock = _SampleClock()
        self._field_W_gauss = params.magnetometer.earth_field.field_W_gauss()
        self._field_W = tuple(self._field_W_gauss.tolist())
        self._gyro_bias = tuple((params.gyro_turn_on_bias_sigma_radps * rng.standard_normal(3)).tolist())
        self._accel_bias = tuple((params.accel_turn_on_bias_sigma_mps2 * rng.standard_normal(3)).tolist())
        self._hard_iron = tuple((params.magnetometer.hard_iron_sigma_gauss * rng.standard_normal(3)).tolist())
        self._gyro_noise_std = params.gyro_noise_std_radps
        self._accel_noise_std = params.accel_noise_std_mps2

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        """True gyro bias at the latest sample, (3,) body FRD [rad/s] (a copy)."""
        return np.array(self._gyro_bias)

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """True accelerometer bias at the latest sample, (3,) body FRD [m/s^2] (a copy)."""
        return np.array(self._accel_bias)

    @property
    def hard_iron_gauss(self) -> np.ndarray:
        """True hard-iron offset, (3,) body FRD [gauss] (a copy)."""
        return np.array(self._hard_iron)

    @property
    def field_W_gauss(self) -> np.ndarray:
        """The Earth's field the magnetometer sees, (3,) world NED [gauss] (a copy)."""
        return self._field_W_gauss.copy()

    def sample(self, state: VehicleState, time_us: int) -> ImuSample:
        """Read the sensors at ``time_us`` (not earlier than the previous sample) from the true ``state``."""
        p = self.params
        sqrt_dt = math.sqrt(self._clock.advance(time_us))
        # The draws in their order: gyro bias walk, accel bias walk, gyro, accel and magnetometer noise.
        n = self._rng.standard_normal(15).tolist()
        x = state.floats()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = x[ATTITUDE]

        gyro_walk = p.gyro_bias_random_walk_radps_per_rts * sqrt_dt
        self._gyro_bias, gyro = _triad_reading(
            x[RATES], self._gyro_bias, gyro_walk, n[0:3], self._gyro_noise_std, n[6:9]
        )
        accel_walk = p.accel_bias_random_walk_mps2_per_rts * sqrt_dt
        self._accel_bias, accel = _triad_reading(
            x[SPECIFIC_FORCE], self._accel_bias, accel_walk, n[3:6], self._accel_noise_std, n[9:12]
        )

        # R_WB^T B_W, then the hard iron and the noise.
        e0, e1, e2 = self._field_W
        h0, h1, h2 = self._hard_iron
        std = p.magnetometer.noise_gauss
        mag = (
            r00 * e0 + r10 * e1 + r20 * e2 + h0 + std * n[12],
            r01 * e0 + r11 * e1 + r21 * e2 + h1 + std * n[13],
            r02 * e0 + r12 * e1 + r22 * e2 + h2 + std * n[14],
        )
        return ImuSample(
            time_us=int(time_us),
            accel_B_mps2=np.array(accel),
            gyro_B_radps=np.array(gyro),
            mag_B_gauss=np.array(mag),
        )


def _triad_reading(
    truth: Sequence[float],
    bias: tuple[float, ...],
    walk_std: float,
    walk_draws: Sequence[float],
    noise_std: float,
    noise_draws: Sequence[float],
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(bias', reading) of a three-axis inertial sensor: bias' = bias + walk_std N(0, 1), reading =
    truth + bias' + noise_std N(0, 1), each (3,) as floats, with the given N(0, 1) draws."""
    b0, b1, b2 = bias
    n0, n1, n2 = walk_draws
    b0, b1, b2 = b0 + walk_std * n0, b1 + walk_std * n1, b2 + walk_std * n2
    t0, t1, t2 = truth
    m0, m1, m2 = noise_draws
    return (b0, b1, b2), (t0 + b0 + noise_std * m0, t1 + b1 + noise_std * m1, t2 + b2 + noise_std * m2)


# --------------------------------------------------------------------------------------- barometer


@dataclass(frozen=True)
class BaroParams:
    """Static pressure sensor after the MEAS MS5611-01BA03 (datasheet DA5611-01BA03).

    Attributes:
        rate_hz: output rate [Hz], 50 Hz as the IMU. At the highest oversampling (OSR 4096) one
            conversion takes at most 9.04 ms, so a pressure and a temperature conversion fit in 20 ms.
        ground_altitude_msl_m: altitude of the world frame's ground (z = 0) above mean sea level [m];
            40 m for the default site near Chiba University (keep it equal to the GPS origin's).
        pressure_noise_hpa: per-sample pressure noise std [hPa]. Datasheet resolution RMS at OSR 4096:
            0.012 mbar (= hPa); with the ISA gradient of -0.12 hPa/m near sea level this is 10 cm. A
            per-sample figure, used as is.
        drift_sigma_m: stationary std [m] of a slow pressure-altitude error (weather, the sensor's
            thermal drift, airflow around the board), a first-order Gauss-Markov process. Assumed 0.3 m.
        drift_correlation_time_s: its correlation time [s]; assumed 300 s (a few minutes).
        temperature_noise_c: per-sample temperature noise std [deg C]; datasheet temperature resolution
            RMS at OSR 4096: 0.002 deg C.

    The reported temperature is the ISA temperature at the vehicle's altitude (the die temperature of a
    real sensor runs a few degrees warmer; the flight software does not use it).
    """

    rate_hz: float = 50.0
    ground_altitude_msl_m: float = 40.0
    pressure_noise_hpa: float = 0.012
    drift_sigma_m: float = 0.3
    drift_correlation_time_s: float = 300.0
    temperature_noise_c: float = 0.002

    def __post_init__(self) -> None:
        _require_positive("rate_hz", self.rate_hz)
        if not -500.0 <= self.ground_altitude_msl_m <= 9000.0:
            raise ValueError(
                f"ground_altitude_msl_m must be within [-500, 9000] m (the ISA model's troposphere), "
                f"got {self.ground_altitude_msl_m}"
            )
        _require_non_negative("pressure_noise_hpa", self.pressure_noise_hpa)
        _require_non_negative("drift_sigma_m", self.drift_sigma_m)
        _require_positive("drift_correlation_time_s", self.drift_correlation_time_s)
        _require_non_negative("temperature_noise_c", self.temperature_noise_c)


@dataclass(frozen=True)
class BaroSample:
    """One barometer reading (as SCALED_PRESSURE carries it).

    Attributes:
        time_us: sample time [us].
        pressure_hpa: static pressure [hPa].
        temperature_c: temperature [deg C].
    """

    time_us: int
    pressure_hpa: float
    temperature_c: float


class Barometer:
    """Static pressure from the ISA at the vehicle's altitude, with a slow drift and white noise.

    The drift is an error in pressure altitude [m]; it enters the pressure through the ISA, i.e. through
    the local pressure gradient (about -0.12 hPa/m near sea level): p = p_ISA(h_msl + drift) + noise.
    """

    def __init__(self, params: BaroParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._clock = _SampleClock()
        self._drift = GaussMarkovProcess(params.drift_sigma_m, params.drift_correlation_time_s, rng, size=1)

    @property
    def drift_m(self) -> float:
        """True pressure-altitude error at the latest sample [m] (positive: reads too high)."""
        return float(self._drift.value[0])

    def sample(self, state: VehicleState, time_us: int, height_error_m: float = 0.0) -> BaroSample:
        """Read the sensor at ``time_us`` (not earlier than the previous sample) from the true ``state``,
        with ``height_error_m`` [m] more pressure altitude than its own drift (an injected fault,
        :func:`sim.sensor_faults.baro_height_error_m`).

        On floats, with the three normal draws (drift, pressure, temperature) taken in one call: at
        50 Hz numpy's per-call cost was most of the sample's time."""
        p = self.params
        dt_s = self._clock.advance(time_us)
        n_drift, n_pressure, n_temperature = self._rng.standard_normal(3).tolist()
        (drift_m,) = self._drift.advance_with(dt_s, (n_drift,))
        _, _, down_m = state.floats()[POSITION]
        altitude_msl_m = p.ground_altitude_msl_m - down_m
        pressure = float(atmosphere.pressure_hpa(altitude_msl_m + drift_m + height_error_m))
        pressure += p.pressure_noise_hpa * n_pressure
        temperature_c = float(atmosphere.temperature_k(altitude_msl_m)) - 273.15
        temperature_c += p.temperature_noise_c * n_temperature
        return BaroSample(time_us=int(time_us), pressure_hpa=pressure, temperature_c=temperature_c)


# --------------------------------------------------------------------------------------------- GPS


@dataclass(frozen=True)
class GpsParams:
    """GPS receiver: a u-blox consumer receiver (u-blox 6 data sheet GPS.G6-HW-09005: 2.5 m CEP
    horizontal, 0.1 m/s velocity, up to 5 Hz) degraded to the paper's figures (section 6.3, footnote 2:
    "+-2 m accuracy in the horizontal position and +-5 m in the vertical position").

    The +- figures are read as 95 % bounds: 95 % of horizontal (radial) errors within 2 m, 95 % of
    vertical errors within 5 m. For a circular Gaussian the 95 % radius is sqrt(-2 ln 0.05) = 2.45
    per-axis sigmas, so the horizontal error has 0.82 m per axis; the vertical 5 / 1.96 = 2.55 m. Each
    axis's error is a first-order Gauss-Markov process (multipath and atmospheric errors change over
    tens of seconds) plus a small white noise, sharing that total variance.

    Attributes:
        rate_hz: update rate [Hz]; the paper's GPS updates at 4 Hz.
        origin: geodetic position of the world origin (the take-off point on the ground).
        horizontal_accuracy_95_m: radius holding 95 % of the horizontal errors [m].
        vertical_accuracy_95_m: bound holding 95 % of the vertical errors [m].
        horizontal_white_noise_m: per-sample white position noise per horizontal axis [m] (part of the
            total above; receiver measurement noise of a few decimetres).
        vertical_white_noise_m: per-sample white noise of the altitude [m].
        correlation_time_s: correlation time of the slowly varying part [s].
        velocity_noise_mps: per-sample white velocity noise per NED axis [m/s]; the u-blox figure of
            0.1 m/s (50 %) used as 1-sigma, rounded.
        satellites: number of satellites reported.
    """

    rate_hz: float = 4.0
    origin: GeodeticOrigin = SIMULATED_SITE
    horizontal_accuracy_95_m: float = 2.0
    vertical_accuracy_95_m: float = 5.0
    horizontal_white_noise_m: float = 0.15
    vertical_white_noise_m: float = 0.3
    correlation_time_s: float = 30.0
    velocity_noise_mps: float = 0.1
    satellites: int = 9

    def __post_init__(self) -> None:
        _require_positive("rate_hz", self.rate_hz)
        _require_positive("horizontal_accuracy_95_m", self.horizontal_accuracy_95_m)
        _require_positive("vertical_accuracy_95_m", self.vertical_accuracy_95_m)
        _require_non_negative("horizontal_white_noise_m", self.horizontal_white_noise_m)
        _require_non_negative("vertical_white_noise_m", self.vertical_white_noise_m)
        if self.horizontal_white_noise_m > self.horizontal_sigma_m:
            raise ValueError(
                f"horizontal_white_noise_m ({self.horizontal_white_noise_m} m) exceeds the per-axis "
                f"horizontal sigma ({self.horizontal_sigma_m:.3f} m) the 95 % accuracy allows"
            )
        if self.vertical_white_noise_m > self.vertical_sigma_m:
            raise ValueError(
                f"vertical_white_noise_m ({self.vertical_white_noise_m} m) exceeds the vertical sigma "
                f"({self.vertical_sigma_m:.3f} m) the 95 % accuracy allows"
            )
        _require_positive("correlation_time_s", self.correlation_time_s)
        _require_non_negative("velocity_noise_mps", self.velocity_noise_mps)
        if self.satellites < 0:
            raise ValueError(f"satellites must be non-negative, got {self.satellites}")

    @property
    def horizontal_sigma_m(self) -> float:
        """Total position error std per horizontal axis [m] (correlated and white parts together)."""
        return self.horizontal_accuracy_95_m / _RADIUS_95_PER_SIGMA_2D

    @property
    def vertical_sigma_m(self) -> float:
        """Total altitude error std [m]."""
        return self.vertical_accuracy_95_m / _BOUND_95_PER_SIGMA_1D


@dataclass(frozen=True, eq=False)
class GpsSample:
    """One GPS fix (as GPS_RAW_INT carries it).

    Attributes:
        time_us: fix time [us].
        lat_deg, lon_deg: WGS-84 latitude and longitude [deg].
        alt_msl_m: altitude above mean sea level [m].
        velocity_ned_mps: (3,) velocity, NED [m/s].
        fix_type: 3 (3-D fix), as MAVLink's GPS_FIX_TYPE.
        satellites: satellites used.
        eph_m, epv_m: the receiver's 1-sigma horizontal (per axis) and vertical position accuracy
            estimates [m] (GPS_RAW_INT h_acc and v_acc; its eph and epv fields are dilutions of precision).
    """

    time_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    velocity_ned_mps: np.ndarray
    fix_type: int = 3
    satellites: int = 0
    eph_m: float = float("nan")
    epv_m: float = float("nan")


class Gps:
    """Position and velocity fixes with a slowly varying position error."""

    def __init__(self, params: GpsParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._clock = _SampleClock()
        h_white = params.horizontal_white_noise_m
        v_white = params.vertical_white_noise_m
        white_sigma_m = np.array([h_white, h_white, v_white])
        self._white_sigma_m = tuple(white_sigma_m.tolist())
        correlated_sigma_m = np.sqrt(
            np.array([params.horizontal_sigma_m] * 2 + [params.vertical_sigma_m]) ** 2 - white_sigma_m**2
        )
        self._correlated = GaussMarkovProcess(correlated_sigma_m, params.correlation_time_s, rng, size=3)
        self._last_error_ned_m = tuple(self._correlated.value.tolist())

    @property
    def position_error_ned_m(self) -> np.ndarray:
        """True position error of the latest fix (correlated and white parts), (3,) NED [m] (a copy)."""
        return np.array(self._last_error_ned_m)

    def sample(self, state: VehicleState, time_us: int) -> GpsSample:
        """The fix at ``time_us`` (not earlier than the previous fix) for the true ``state``.

        On floats, with the nine normal draws (correlated error, white error, velocity) taken in one
        call, as the other sensors."""
        p = self.params
        dt_s = self._clock.advance(time_us)
        n = self._rng.standard_normal(9).tolist()
        c0, c1, c2 = self._correlated.advance_with(dt_s, n[0:3])
        s0, s1, s2 = self._white_sigma_m
        e0, e1, e2 = c0 + s0 * n[3], c1 + s1 * n[4], c2 + s2 * n[5]
        self._last_error_ned_m = (e0, e1, e2)
        x = state.floats()
        north_m, east_m, down_m = x[POSITION]
        lat_deg, lon_deg, alt_msl_m = geodetic_of_point(p.origin, north_m + e0, east_m + e1, down_m + e2)
        v0, v1, v2 = x[VELOCITY]
        std = p.velocity_noise_mps
        return GpsSample(
            time_us=int(time_us),
            lat_deg=lat_deg,
            lon_deg=lon_deg,
            alt_msl_m=alt_msl_m,
            velocity_ned_mps=np.array((v0 + std * n[6], v1 + std * n[7], v2 + std * n[8])),
            fix_type=3,
            satellites=p.satellites,
            eph_m=p.horizontal_sigma_m,
            epv_m=p.vertical_sigma_m,
        )


# ------------------------------------------------------------------------------------------ helpers


class _SampleClock:
    """The time since a model's previous sample; the first sample is the reference (dt = 0)."""

    def __init__(self) -> None:
        self._last_time_us: int | None = None

    def advance(self, time_us: int) -> float:
        if self._last_time_us is not None and time_us < self._last_time_us:
            raise ValueError(f"time_us went backwards: {time_us} after {self._last_time_us}")
        dt_s = 0.0 if self._last_time_us is None else (time_us - self._last_time_us) / US_PER_S
        self._last_time_us = int(time_us)
        return dt_s


def _require_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive and finite, got {value}")


def _require_non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be non-negative and finite, got {value}")
