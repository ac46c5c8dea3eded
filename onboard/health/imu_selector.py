"""Which IMU the vehicle flies on: the primary while it is healthy, else the next healthy one.

The vehicle carries several IMUs (HIGHRES_IMU's ``id``), each watched by its own
:class:`~onboard.health.imu_monitor.ImuMonitor`. The flight software flies on one of them (the
AHRS, the height filter and the vision estimator take its samples and no other's): IMU 0, the
primary, while it is healthy; when it fails, the healthy IMU with the lowest index. Each failure is an
:class:`ImuHealthEvent` for the ground (a STATUSTEXT) and for the mode machine, which lands while an
IMU is left to land on (the redundancy is gone) and descends without one when none is. As PX4's
sensor voting and ArduPilot's EKF lanes, but simpler: a failed sensor is dropped for the rest of the
flight, never voted back in. While the primary is healthy each backup's offsets from it are learnt
(:mod:`onboard.health.imu_alignment`), and after a switch its samples are corrected by them.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from onboard.health.imu_alignment import ImuAlignment, Reading
from onboard.health.imu_monitor import ImuFailure, ImuMonitor, ImuMonitorParams, SampleVerdict, Triad


class ImuEventKind(enum.Enum):
    """What changed; the value is the words of the STATUSTEXT, over the event's fields."""

    #: A sample of IMU ``sensor`` was a spike and was not used (said at most once a second).
    SPIKE_REJECTED = "IMU {sensor}: spike rejected"
    #: IMU ``sensor`` was silent for ``gap_s``, short enough to ride through.
    GAP_RIDDEN = "IMU {sensor}: {gap_s:.2f} s without samples, rode through"
    #: The IMU flown on failed; the vehicle now flies on ``active``.
    SWITCHED = "IMU {sensor} {failure}: flying on IMU {active}"
    #: An IMU not flown on failed; the vehicle flies on as before.
    BACKUP_LOST = "IMU {sensor} {failure}: IMU {active} left"
    #: The last healthy IMU failed: no attitude sensing is left.
    ALL_FAILED = "IMU {sensor} {failure}: no IMU left"


@dataclass(frozen=True)
class ImuHealthEvent:
    """One IMU failure and what the selector did about it.

    Attributes:
        kind: what changed.
        time_us: when the failure was seen [us, the samples' clock].
        sensor: the IMU that failed.
        failure: why (None for a rejected spike and a gap ridden through).
        gap_s: the silence ridden through [s] (GAP_RIDDEN), else NaN.
        active: the IMU flown on afterwards (None when none is left).
        aligned: after a switch, the new IMU's samples are corrected to the primary's biases (False:
            not enough learnt yet, the filters must learn its biases afresh).
    """

    kind: ImuEventKind
    time_us: int
    sensor: int
    failure: ImuFailure | None
    active: int | None
    gap_s: float = math.nan
    aligned: bool = False

    @property
    def text(self) -> str:
        failure = self.failure.value if self.failure is not None else ""
        return self.kind.value.format(
            sensor=self.sensor, failure=failure, active=self.active, gap_s=self.gap_s
        )


class ImuSelector:
    """The monitors of up to ``max_sensors`` IMUs (made as each one's first sample arrives) and the
    one flown on.

    Attributes:
        active: the index of the IMU flown on (0 before any sample); None when every IMU has failed.
        failures: how many IMUs have failed since the start.
        unknown_sensor: samples with an ``id`` beyond ``max_sensors`` (dropped).
    """

    #: The shortest time between two SPIKE_REJECTED events of one IMU [us].
    SPIKE_REPORT_INTERVAL_US = 1_000_000

    def __init__(self, max_sensors: int, params: ImuMonitorParams | None = None) -> None:
        if max_sensors < 1:
            raise ValueError(f"max_sensors must be at least 1, got {max_sensors}")
        self.params = params if params is not None else ImuMonitorParams()
        self.max_sensors = max_sensors
        self.monitors: dict[int, ImuMonitor] = {}
        self.active: int | None = 0
        self.failures = 0
        self.unknown_sensor = 0
        self._events: list[ImuHealthEvent] = []
        self._spike_reported_us: dict[int, int] = {}
        self.alignments: dict[int, ImuAlignment] = {}
        self._primary_used: tuple[int, Reading] | None = None
        self._correction: tuple[float, ...] | None = None

    @property
    def any_left(self) -> bool:
        return self.active is not None

    def healthy(self, sensor: int) -> bool:
        monitor = self.monitors.get(sensor)
        return monitor is not None and monitor.healthy

    def on_sample(
        self, sensor: int, time_us: int, accel_B_mps2: Triad, gyro_B_radps: Triad, mag_B_gauss: Triad
    ) -> Reading | None:
        """Judge IMU ``sensor``'s sample at ``time_us``; the nine readings to fly on (accelerometers,
        gyros, magnetometers; corrected when a backup is flown on), or None when it is not to be flown
        on (another IMU's, or unfit). The other IMUs' silences are checked at its time first, so a
        sensor that stopped is found by the next sample of another."""
        if not 0 <= sensor < self.max_sensors:
            self.unknown_sensor += 1
            return None
        monitor = self.monitors.get(sensor)
        if monitor is None:
            monitor = self.monitors[sensor] = ImuMonitor(self.params)
        for other, other_monitor in self.monitors.items():
            if other != sensor and other_monitor.healthy and other_monitor.check_gap(time_us):
                self._failed(other, time_us)
        was_healthy, gaps = monitor.healthy, monitor.gaps
        verdict = monitor.check(time_us, accel_B_mps2, gyro_B_radps)
        if was_healthy and not monitor.healthy:
            self._failed(sensor, time_us)
        elif verdict is SampleVerdict.SPIKE:
            self._spike(sensor, time_us)
        if monitor.gaps > gaps and monitor.healthy:
            self._events.append(
                ImuHealthEvent(
                    ImuEventKind.GAP_RIDDEN, time_us, sensor, None, self.active, gap_s=monitor.last_gap_s
                )
            )
        if verdict is not SampleVerdict.USE:
            return None
        reading = (*accel_B_mps2, *gyro_B_radps, *mag_B_gauss)
        self._learn(sensor, time_us, reading)
        if sensor != self.active:
            return None
        correction = self._correction
        if correction is None or sensor == 0:
            return reading
        return tuple(value - offset for value, offset in zip(reading, correction, strict=True))

    def _learn(self, sensor: int, time_us: int, reading: Reading) -> None:
        """A fit sample of the healthy primary, or of a backup simultaneous with one: learn the offset."""
        if sensor == 0:
            self._primary_used = (time_us, reading) if self.healthy(0) else None
            return
        primary = self._primary_used
        if primary is not None and primary[0] == time_us and self.healthy(0):
            alignment = self.alignments.get(sensor)
            if alignment is None:
                alignment = self.alignments[sensor] = ImuAlignment()
            alignment.learn(time_us, reading, primary[1])

    def fresh(self, sensor: int, now_us: int, stale_s: float) -> bool:
        """IMU ``sensor`` is healthy and its latest sample at most ``stale_s`` old at ``now_us`` (the
        samples' clock)."""
        monitor = self.monitors.get(sensor)
        return monitor is not None and monitor.healthy and monitor.silence_s(now_us) <= stale_s

    def check_gaps(self, now_us: int) -> None:
        """Check every IMU's silence at ``now_us`` (the samples' clock, read off the caller's own):
        when no sample arrives at all, only this finds it, after ``all_silent_gap_s`` (a single silent
        IMU is found sooner, by another's samples)."""
        for sensor, monitor in self.monitors.items():
            if monitor.healthy and monitor.check_gap(now_us, self.params.all_silent_gap_s):
                self._failed(sensor, now_us)

    def take_events(self) -> list[ImuHealthEvent]:
        """The events since the last call, in order."""
        events, self._events = self._events, []
        return events

    def _spike(self, sensor: int, time_us: int) -> None:
        last_us = self._spike_reported_us.get(sensor)
        if last_us is None or time_us - last_us >= self.SPIKE_REPORT_INTERVAL_US:
            self._spike_reported_us[sensor] = time_us
            self._events.append(
                ImuHealthEvent(ImuEventKind.SPIKE_REJECTED, time_us, sensor, None, self.active)
            )

    def _failed(self, sensor: int, time_us: int) -> None:
        failure = self.monitors[sensor].failure
        assert failure is not None, "only a failed monitor is reported"
        self.failures += 1
        aligned = False
        if sensor == self.active:
            healthy = sorted(index for index, monitor in self.monitors.items() if monitor.healthy)
            self.active = healthy[0] if healthy else None
            kind = ImuEventKind.SWITCHED if self.active is not None else ImuEventKind.ALL_FAILED
            alignment = self.alignments.get(self.active) if self.active is not None else None
            self._correction = alignment.offset_at_switch(time_us) if alignment is not None else None
            aligned = self._correction is not None
        elif self.active is not None:
            kind = ImuEventKind.BACKUP_LOST
        else:
            return  # nothing was flown on already
        self._events.append(ImuHealthEvent(kind, time_us, sensor, failure, self.active, aligned=aligned))
