"""One IMU's health: is each sample fit to fly on, and has the sensor failed?

A pure class stepped with the IMU's samples and the time (:class:`ImuMonitor`). Each sample gets a
:class:`SampleVerdict`; the sensor fails (a latched :class:`ImuFailure`: a sensor that froze or clipped
once is not trusted again in the flight) on:

- **freeze**: all six readings identical over ``freeze_samples`` consecutive samples. A MEMS sensor's
  noise never repeats exactly: the simulated MPU-6000's is 0.02 m/s^2 per accelerometer axis at 50 Hz,
  against its float32 resolution of 1e-6; even a real part's 16-bit output (4.8e-3 m/s^2 a count at
  +-16 g, the noise about four counts) repeats one axis with a chance of about 0.2 per sample, all
  three accelerometer axes with 0.008, four times running with 4e-9. A repeated sample is never used
  (it is not a new measurement), so a frozen sensor feeds the filters nothing before it is declared;
- **saturation**: one accelerometer axis stuck at the same value over ``flatline_samples`` consecutive
  samples while the others move (a reading clipped at a range too small for it: the clipped axis
  reads its rail exactly), or every reading of ``flatline_samples`` consecutive samples at or beyond
  the part's full scale. Ten samples, longer than the freeze's five, as one quantised axis repeats far
  more often than all six: 0.2^9 = 5e-7 a sample and axis for a real part; a sample at full scale is
  never used;
- **spikes**: a jump from the last sample used that no rigid body of this vehicle makes in one sample
  period is a spike, and the sample is not used; ``max_spikes`` of them in a row fail the sensor
  (readings that keep jumping are a broken sensor, not a glitch). The limits:
  ``max_accel_jump_mps2`` = 20 m/s^2: the rotors' full thrust is 2.85 m g (28 m/s^2 of specific
  force), and their 25 ms lag lets 55 % of a step from none to all of it through in 20 ms, 15 m/s^2;
  ``max_gyro_jump_radps`` = 5 rad/s: one rotor at full thrust and its opposite stopped turn the
  vehicle at 150 rad/s^2 on the roll and pitch axes, 3 rad/s in 20 ms even without the rotors' lag.
  A smaller spike passes: the AHRS's accelerometer gate rejects tilt errors beyond its chi-square
  bound, and a gyro spike of under 5 rad/s for one sample turns the attitude by under 0.1 rad, which
  the accelerometer corrects over the next seconds;
- **dropout**: no sample for longer than ``max_gap_s`` (0.1 s: five samples at 50 Hz, the rate at which
  SYS_STATUS already calls the IMU stale) on the clock the samples are stamped with, seen at another
  IMU's sample (:meth:`ImuMonitor.check_gap`); when every IMU is silent, ``all_silent_gap_s``. A
  shorter gap rides through: the AHRS propagates across it (:class:`onboard.estimation.ahrs.AhrsParams`
  ``max_gap_s``) and the controller holds its output;
  one longer than ``report_gap_s`` (0.05 s, two samples missed) is counted and its length kept
  (``gaps``, ``last_gap_s``) for the ground to be told.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocol.conventions import GRAVITY_MPS2, seconds_to_us, us_to_seconds

#: Three readings, one per body axis (FRD).
Triad = tuple[float, ...]


class SampleVerdict(enum.Enum):
    """What to do with one sample."""

    USE = "use"
    #: The same values as the previous sample: not a new measurement.
    REPEATED = "repeated"
    #: A jump no rigid body makes in one sample period.
    SPIKE = "spike"
    #: A reading at or beyond the full scale.
    AT_RANGE = "at range"
    #: The sensor has failed: nothing of it is used any more.
    FAILED = "failed"


class ImuFailure(enum.Enum):
    """Why an IMU is no longer trusted; the value is the words of its STATUSTEXT."""

    FROZEN = "frozen"
    SATURATED = "saturated"
    SPIKING = "spiking"
    SILENT = "silent"


@dataclass(frozen=True)
class ImuMonitorParams:
    """The detection thresholds (the module docstring says why each).

    Attributes:
        freeze_samples: consecutive identical samples that make a freeze.
        flatline_samples: consecutive samples with one accelerometer axis unchanged, or every reading
            at full scale, that make a saturation.
        accel_full_scale_mps2: the accelerometers' range [m/s^2] (the MPU-6000 at +-16 g).
        gyro_full_scale_radps: the gyros' range [rad/s] (+-2000 deg/s).
        max_accel_jump_mps2: the largest specific-force change between samples a rigid body of this
            vehicle makes [m/s^2].
        max_gyro_jump_radps: the largest rate change between samples [rad/s].
        max_spikes: consecutive spikes that fail the sensor.
        max_gap_s: the longest silence that rides through [s], while another IMU speaks.
        all_silent_gap_s: the longest silence that rides through when every IMU is silent [s]: 0.5 s,
            the AHRS's own ``max_gap_s``. All at once, the cause is as likely the wiring or a stalled
            process (a real-time simulator under load misses its deadlines by tens of milliseconds)
            as every sensor failing together, and a false alarm would leave nothing to fly on.
        report_gap_s: a silence longer than this is counted and reported [s].
    """

    freeze_samples: int = 5
    flatline_samples: int = 10
    accel_full_scale_mps2: float = 16.0 * GRAVITY_MPS2
    gyro_full_scale_radps: float = 34.9  # 2000 deg/s
    max_accel_jump_mps2: float = 20.0
    max_gyro_jump_radps: float = 5.0
    max_spikes: int = 3
    max_gap_s: float = 0.1
    report_gap_s: float = 0.05
    all_silent_gap_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("freeze_samples", "flatline_samples", "max_spikes"):
            if getattr(self, name) < 2:
                raise ValueError(f"{name} must be at least 2, got {getattr(self, name)}")
        for name in (
            "accel_full_scale_mps2",
            "gyro_full_scale_radps",
            "max_accel_jump_mps2",
            "max_gyro_jump_radps",
            "max_gap_s",
            "report_gap_s",
            "all_silent_gap_s",
        ):
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f"{name} must be positive, got {value}")


class ImuMonitor:
    """The health of one IMU (module docstring).

    Attributes:
        failure: why the sensor failed, None while it is healthy (latched).
        failed_us: when it failed [us, the samples' clock], None while healthy.
        spikes: samples rejected as spikes; ``repeats`` repeated samples not used; ``at_range``
            samples at full scale not used.
    """

    def __init__(self, params: ImuMonitorParams | None = None) -> None:
        self.params = params if params is not None else ImuMonitorParams()
        self.failure: ImuFailure | None = None
        self.failed_us: int | None = None
        self.spikes = 0
        self.repeats = 0
        self.at_range = 0
        self.gaps = 0
        self.last_gap_s = 0.0
        self._last_time_us: int | None = None
        self._previous: tuple[float, ...] | None = None
        self._used: tuple[float, ...] | None = None
        self._identical_run = 1
        self._axis_runs = [1, 1, 1]
        self._range_run = 0
        self._spike_run = 0
        self._max_gap_us = seconds_to_us(self.params.max_gap_s)
        self._report_gap_us = seconds_to_us(self.params.report_gap_s)

    @property
    def healthy(self) -> bool:
        return self.failure is None

    def check(self, time_us: int, accel_B_mps2: Triad, gyro_B_radps: Triad) -> SampleVerdict:
        """The verdict on the sample at ``time_us`` (accelerometers [m/s^2], gyros [rad/s], body FRD).

        Written out on floats: it runs for every sample of every IMU, and Python's generators and
        loops over three axes cost several times the arithmetic."""
        if self.failure is not None:
            return SampleVerdict.FAILED
        p = self.params
        last_us = self._last_time_us
        self._last_time_us = time_us
        if last_us is not None:
            gap_us = time_us - last_us
            if gap_us > self._max_gap_us:
                return self._fail(ImuFailure.SILENT, time_us)  # a silence just ended: too late
            if gap_us > self._report_gap_us:
                self.gaps += 1
                self.last_gap_s = gap_us / 1e6
        ax, ay, az = accel_B_mps2
        gx, gy, gz = gyro_B_radps
        previous = self._previous
        self._previous = (ax, ay, az, gx, gy, gz)
        if previous is not None:
            px, py, pz, qx, qy, qz = previous
            runs = self._axis_runs
            runs[0] = runs[0] + 1 if ax == px else 1
            runs[1] = runs[1] + 1 if ay == py else 1
            runs[2] = runs[2] + 1 if az == pz else 1
            identical = ax == px and ay == py and az == pz and gx == qx and gy == qy and gz == qz
            self._identical_run = self._identical_run + 1 if identical else 1
            if self._identical_run >= p.freeze_samples:
                return self._fail(ImuFailure.FROZEN, time_us)
            if max(runs) >= p.flatline_samples:
                return self._fail(ImuFailure.SATURATED, time_us)
            if identical:
                self.repeats += 1
                return SampleVerdict.REPEATED
        a_full, g_full = p.accel_full_scale_mps2, p.gyro_full_scale_radps
        if (
            abs(ax) >= a_full
            or abs(ay) >= a_full
            or abs(az) >= a_full
            or abs(gx) >= g_full
            or abs(gy) >= g_full
            or abs(gz) >= g_full
        ):
            self._range_run += 1
            self.at_range += 1
            if self._range_run >= p.flatline_samples:
                return self._fail(ImuFailure.SATURATED, time_us)
            return SampleVerdict.AT_RANGE
        self._range_run = 0
        used = self._used
        if used is not None:
            ux, uy, uz, vx, vy, vz = used
            a_jump = max(abs(ax - ux), abs(ay - uy), abs(az - uz))
            g_jump = max(abs(gx - vx), abs(gy - vy), abs(gz - vz))
            if a_jump > p.max_accel_jump_mps2 or g_jump > p.max_gyro_jump_radps:
                self._spike_run += 1
                self.spikes += 1
                if self._spike_run >= p.max_spikes:
                    return self._fail(ImuFailure.SPIKING, time_us)
                return SampleVerdict.SPIKE
        self._spike_run = 0
        self._used = self._previous
        return SampleVerdict.USE

    def check_gap(self, now_us: int, max_gap_s: float | None = None) -> bool:
        """Whether the sensor has been silent too long at ``now_us`` (the samples' clock); a silence
        beyond ``max_gap_s`` (the parameters' when None) fails it. False before its first sample
        (nothing to miss yet)."""
        if self.failure is not None:
            return self.failure is ImuFailure.SILENT
        limit_us = self._max_gap_us if max_gap_s is None else seconds_to_us(max_gap_s)
        if self._last_time_us is None or now_us - self._last_time_us <= limit_us:
            return False
        self._fail(ImuFailure.SILENT, now_us)
        return True

    def silence_s(self, now_us: int) -> float:
        """Seconds since its latest sample at ``now_us`` (0 before the first)."""
        return 0.0 if self._last_time_us is None else us_to_seconds(now_us - self._last_time_us)

    def _fail(self, failure: ImuFailure, time_us: int) -> SampleVerdict:
        self.failure = failure
        self.failed_us = time_us
        return SampleVerdict.FAILED
