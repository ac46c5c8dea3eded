"""A starved flight computer: the injected CPU starvation, how it holds the control loop's commands,
and the loop's watch on its own lateness.

The fault (``cpu_starve``, :mod:`protocol.faults`) makes every control step take ``magnitude`` ms
longer: the step reads the state when it was due and its actuator command reaches the motors that
much later, and the steps that fall due meanwhile are skipped (the loop was not on the CPU when they
fell due; 30 ms a step leaves a 25 Hz loop). A starved CPU is both at once: the command is old when it
acts (a transport delay, which eats phase margin) and the loop runs less often. Between the steps the
process handles its messages as usual: the uplink, the flow fields and the sensors are late, not lost
(a loop kept busy step after step would starve them, and a long starvation would end in a false
link-loss failsafe). :class:`WallCpu` makes the delay real (the process's loop blocked);
:class:`SimulatedCpu` makes it in simulated time (lockstep).

The watch (:class:`ControlLagMonitor`) knows when each step was due and when its command left: the
difference is the loop's lag. While the loop is late the controller flies on slower gains
(:func:`starved_gains`): the attitude loop's 9 rad/s is designed for 35 ms of delay (its 10 ms hold
and the 25 ms rotor lag, about 40 deg of phase margin), and a lag ``tau`` more costs about
``9 tau`` rad at the crossover, so that with the design gains 50 ms of starvation overturned the
vehicle in lockstep (30 ms did not); scaled by ``35 / (35 + tau)`` every loop keeps its margin. The
price is authority: at the bound, :data:`TOLERABLE_LAG_MS` = 50 ms, the position loop is down to
0.3 rad/s (a gust's offset takes about 20 s to decay, against 9 s) and the velocity loop to
0.8 rad/s. Up to the bound the vehicle flies on and says so; beyond it (the mean over
:data:`LAND_AFTER_S`) it lands, on the slowed gains (the mission, if any, is abandoned: the
operator's commands work as before). Measured in lockstep (tests/test_fault_plumbing_flight.py, 5 s
of starvation in a hover at 1.5 m): 30 and 50 ms hover on within 3 mm of height, 100 ms lands at
0.27 m/s.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

from onboard.control.controller import ControllerParams
from protocol.faults import ActiveFaultStatus, Fault, FaultKind, active_status

#: A command that leaves this long after its step was due is late [ms] (half a 50 Hz period).
LATE_MS = 10.0
#: The largest lag flown on [ms]: the attitude loop keeps about 15 deg of phase margin (module docstring).
TOLERABLE_LAG_MS = 50.0
#: Beyond the bound this long, the vehicle lands [s] (a few late steps are a hiccup, not starvation).
LAND_AFTER_S = 0.3
#: On time this long after being late: the loop says it has recovered [s].
RECOVERED_AFTER_S = 1.0

#: Runs ``action(t_us)`` at ``t_us`` on the node's clock (the lockstep runner's ``at``).
Schedule = Callable[[int, Callable[[int], None]], None]


class CpuStarvation:
    """The injected starvation, if any (a new one replaces the old; ``clear`` ends it)."""

    def __init__(self) -> None:
        self._fault: Fault | None = None
        self._start_us = 0
        self._end_us: int | None = None
        #: Faults injected, ``clear`` included.
        self.injected = 0

    def inject(self, fault: Fault, now_us: int) -> None:
        if fault.kind not in (FaultKind.CPU_STARVE, FaultKind.CLEAR):
            raise ValueError(f"{fault.kind.value} is not a flight-computer fault")
        self.injected += 1
        if fault.kind is FaultKind.CLEAR:
            self._fault = None
            return
        self._fault, self._start_us = fault, now_us
        self._end_us = None if fault.duration_s is None else now_us + round(fault.duration_s * 1e6)

    def delay_us(self, now_us: int) -> int:
        """How much longer a control step takes at ``now_us`` [us] (0: no starvation)."""
        if self._fault is None:
            return 0
        if self._end_us is not None and now_us >= self._end_us:
            self._fault = None
            return 0
        return round(self._fault.strength * 1000)

    def active(self, now_us: int) -> list[ActiveFaultStatus]:
        if self.delay_us(now_us) == 0 or self._fault is None:
            return []
        return [active_status(self._fault, self._start_us, self._end_us, now_us)]


class WallCpu:
    """The real-time process's CPU: a held command is held by blocking the loop for the delay.

    Args:
        clock_us: the node's clock, read when the command leaves.

    Attributes:
        free_at_us: when the last hold ended [us]: a step that fell due before it is skipped.
    """

    def __init__(self, clock_us: Callable[[], int]) -> None:
        self._clock_us = clock_us
        self.free_at_us = 0

    def hold(self, now_us: int, delay_us: int, release: Callable[[int], None]) -> None:
        """Block the loop for ``delay_us``, then ``release(sent_us)``."""
        time.sleep(delay_us / 1e6)
        self.free_at_us = self._clock_us()
        release(self.free_at_us)


class SimulatedCpu:
    """The lockstep CPU: a held command is released ``delay`` later in simulated time.

    Args:
        schedule: runs an action at a later simulated time (:meth:`LockstepRunner.at`).

    Attributes:
        free_at_us: when the last hold ends [us]: a step that falls due before it is skipped.
    """

    def __init__(self, schedule: Schedule) -> None:
        self._schedule = schedule
        self.free_at_us = 0

    def hold(self, now_us: int, delay_us: int, release: Callable[[int], None]) -> None:
        """``release(sent_us)`` at ``now_us + delay_us``."""
        self.free_at_us = now_us + delay_us
        self._schedule(self.free_at_us, release)


@dataclass(frozen=True)
class LagReport:
    """What the watch has to say after a command left: a STATUSTEXT (None: nothing new) and whether
    the vehicle must land now."""

    text: str | None = None
    critical: bool = False
    land: bool = False


class ControlLagMonitor:
    """The control loop's watch on its own lag: when each step was due, and when its command left.

    The lag judged is the mean over the last :data:`LAND_AFTER_S`: one step late on a busy machine
    is a hiccup, not a starved loop, and a starved loop's lag alternates with the steps it skips (a
    starvation's lag is its magnitude on every step it runs).

    Attributes:
        lag_ms: the last command's lag [ms].
        max_lag_ms: the largest lag seen [ms].
        episode_lag_ms: the largest lag since the loop became late (0 while on time) [ms]: what the
            gains are scheduled on (:func:`starved_gains`).
        late_steps: commands that left more than :data:`LATE_MS` after their step was due.
        late: the loop is late now (from the mean lag beyond :data:`LATE_MS` until it is back under
            it for :data:`RECOVERED_AFTER_S`).
    """

    def __init__(self) -> None:
        self.lag_ms = 0.0
        self.max_lag_ms = 0.0
        self.episode_lag_ms = 0.0
        self.late_steps = 0
        self.late = False
        self._late_since_us = 0
        self._recent: deque[tuple[int, float]] = deque()
        self._on_time_since_us: int | None = None
        self._landing_asked = False

    def mean_lag_ms(self) -> float:
        """The mean lag over the last :data:`LAND_AFTER_S` [ms]."""
        return sum(lag for _, lag in self._recent) / len(self._recent) if self._recent else 0.0

    def on_command(self, due_us: int, sent_us: int, airborne: bool) -> LagReport:
        """A command of the step due at ``due_us`` left at ``sent_us`` [us]; ``airborne``: a landing
        can be asked for."""
        lag_ms = (sent_us - due_us) / 1000.0
        self.lag_ms = lag_ms
        self.max_lag_ms = max(self.max_lag_ms, lag_ms)
        self._recent.append((sent_us, lag_ms))
        while self._recent[0][0] < sent_us - LAND_AFTER_S * 1e6:
            self._recent.popleft()
        if lag_ms > LATE_MS:
            self.late_steps += 1
        mean = self.mean_lag_ms()
        if mean <= LATE_MS:
            if not self.late:
                return LagReport()
            if self._on_time_since_us is None:
                self._on_time_since_us = sent_us
            if sent_us - self._on_time_since_us < RECOVERED_AFTER_S * 1e6:
                return LagReport()
            worst, self.episode_lag_ms = self.episode_lag_ms, 0.0
            self.late, self._landing_asked, self._on_time_since_us = False, False, None
            return LagReport(f"control loop on time again (worst lag {worst:.0f} ms)")
        self._on_time_since_us = None
        report = LagReport()
        if not self.late:
            self.late, self._late_since_us = True, sent_us
            self.episode_lag_ms = max(lag for _, lag in self._recent)
            report = LagReport(
                f"control loop late: command {lag_ms:.0f} ms after its step was due "
                f"(flying on up to {TOLERABLE_LAG_MS:.0f} ms)"
            )
        self.episode_lag_ms = max(self.episode_lag_ms, lag_ms)
        judged = sent_us - self._late_since_us >= LAND_AFTER_S * 1e6
        if self._landing_asked or not airborne or not judged or mean <= TOLERABLE_LAG_MS:
            return report
        self._landing_asked = True
        return LagReport(
            f"control loop {mean:.0f} ms late, beyond {TOLERABLE_LAG_MS:.0f} ms: landing",
            critical=True,
            land=True,
        )


#: The delay the attitude loop's gains are designed for [ms]: its 10 ms hold and the 25 ms rotor lag
#: (:class:`onboard.control.controller.ControllerParams`).
DESIGN_DELAY_MS = 35.0


def starved_gains(params: ControllerParams, lag_ms: float) -> ControllerParams:
    """The gains that keep the design's phase margin with ``lag_ms`` more delay: every loop's
    bandwidth times ``35 / (35 + lag)``, so that bandwidth x delay, the phase lost at the crossover,
    stays what it was designed for (the loops keep their ratios, each well inside the next)."""
    scale = DESIGN_DELAY_MS / (DESIGN_DELAY_MS + max(0.0, lag_ms))
    return replace(
        params,
        attitude_bandwidth_radps=params.attitude_bandwidth_radps * scale,
        yaw_bandwidth_radps=params.yaw_bandwidth_radps * scale,
        velocity_bandwidth_radps=params.velocity_bandwidth_radps * scale,
        velocity_integral_gain=params.velocity_integral_gain * scale**2,
        position_bandwidth_radps=params.position_bandwidth_radps * scale,
        height_bandwidth_radps=params.height_bandwidth_radps * scale,
        climb_bandwidth_radps=params.climb_bandwidth_radps * scale,
        climb_integral_gain=params.climb_integral_gain * scale**2,
    )
