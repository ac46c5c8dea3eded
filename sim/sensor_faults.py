"""How the injected IMU and barometer faults change the sensors' output (:mod:`protocol.faults`).

Pure functions of the sample and the faults active at its time (:class:`sim.faults.SensorFaults`); the
simulator node applies them between a sensor model and the wire, so a fault never touches the
models' random draws (a flight with a fault is the same flight as without, up to the fault).

IMU (each of the vehicle's IMUs by its index, :class:`ImuFaultShaper`):

- ``imu_spike``: the first sample of the fault reads ``magnitude`` [m/s^2] more on every accelerometer
  axis, and :data:`GYRO_PER_ACCEL_RANGE` times that [rad/s] more on every gyro axis (the same fraction
  of the gyros' full scale as of the accelerometers'): one bad sample, as an electrical glitch makes;
- ``imu_saturation``: the accelerometers clipped at +-``magnitude`` [m/s^2], the gyros at the same
  fraction of their range, as a sensor set to a range too small for what it measures;
- ``imu_freeze``: the last sample before the fault repeated, values unchanged, with new time stamps
  (a sensor whose data register stops updating while its driver keeps reading it);
- ``imu_dropout``: no sample at all.

Barometer (:func:`baro_height_error_m`): ``baro_step`` adds ``magnitude`` [m] to the height the
pressure reads from the fault's start on; ``baro_drift`` adds ``magnitude`` [m/s] times the time since
its start.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from protocol.conventions import GRAVITY_MPS2, US_PER_S
from protocol.faults import FaultKind
from sim.faults import ActiveFault, SensorFaults
from sim.sensors import ImuSample

#: The MPU-6000's largest full scales: +-16 g on the accelerometers, +-2000 deg/s on the gyros.
ACCEL_FULL_SCALE_MPS2 = 16.0 * GRAVITY_MPS2
GYRO_FULL_SCALE_RADPS = math.radians(2000.0)
#: A gyro fault's size per m/s^2 of the accelerometers' [rad/s per m/s^2]: the ratio of the two full
#: scales, 34.9 rad/s / 157 m/s^2 = 0.22 (a 50 m/s^2 spike comes with 11 rad/s on the gyros).
GYRO_PER_ACCEL_RANGE = GYRO_FULL_SCALE_RADPS / ACCEL_FULL_SCALE_MPS2


def _targets(entry: ActiveFault | None, sensor: int) -> bool:
    return entry is not None and (entry.fault.sensor or 0) == sensor


class ImuFaultShaper:
    """The faults of IMU number ``sensor`` applied to its samples (module docstring).

    Args:
        sensor: the IMU's index (0 the primary); a fault whose ``sensor`` is None breaks IMU 0.
    """

    def __init__(self, sensor: int) -> None:
        self.sensor = sensor
        self._last_good: ImuSample | None = None
        self._spiked_start_us: int | None = None

    def shape(self, sample: ImuSample, faults: SensorFaults) -> ImuSample | None:
        """``sample`` as the broken sensor sends it, or None when it sends nothing."""
        now_us = sample.time_us
        if _targets(faults.active(FaultKind.IMU_DROPOUT, now_us), self.sensor):
            return None
        if _targets(faults.active(FaultKind.IMU_FREEZE, now_us), self.sensor):
            frozen = self._last_good if self._last_good is not None else sample
            self._last_good = frozen
            return replace(frozen, time_us=now_us)
        self._last_good = sample
        saturation = faults.active(FaultKind.IMU_SATURATION, now_us)
        if saturation is not None and _targets(saturation, self.sensor):
            sample = _clipped(sample, saturation.fault.strength)
        spike = faults.active(FaultKind.IMU_SPIKE, now_us)
        if spike is not None and _targets(spike, self.sensor) and spike.start_us != self._spiked_start_us:
            self._spiked_start_us = spike.start_us
            sample = _spiked(sample, spike.fault.strength)
        return sample


def _clipped(sample: ImuSample, accel_limit_mps2: float) -> ImuSample:
    limit = abs(accel_limit_mps2)
    gyro_limit = limit * GYRO_PER_ACCEL_RANGE
    return replace(
        sample,
        accel_B_mps2=np.clip(sample.accel_B_mps2, -limit, limit),
        gyro_B_radps=np.clip(sample.gyro_B_radps, -gyro_limit, gyro_limit),
    )


def _spiked(sample: ImuSample, accel_jump_mps2: float) -> ImuSample:
    return replace(
        sample,
        accel_B_mps2=sample.accel_B_mps2 + accel_jump_mps2,
        gyro_B_radps=sample.gyro_B_radps + accel_jump_mps2 * GYRO_PER_ACCEL_RANGE,
    )


def baro_height_error_m(faults: SensorFaults, now_us: int) -> float:
    """The height error [m] the barometer's faults add at ``now_us`` (0.0 without one)."""
    error_m = 0.0
    step = faults.active(FaultKind.BARO_STEP, now_us)
    if step is not None:
        error_m += step.fault.strength
    drift = faults.active(FaultKind.BARO_DRIFT, now_us)
    if drift is not None:
        error_m += drift.fault.strength * (now_us - drift.start_us) / US_PER_S
    return error_m
