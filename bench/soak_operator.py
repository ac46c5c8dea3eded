"""The soak's scripted operator: take-off, then hover and trajectories (the ground's pre-programmed
square and circle, :mod:`ground.operator.trajectories`) between the planned actions, each action done
from a hover, and a landing at the end.

- short cut: the radio cut for ``short_cut_s`` and restored; no failsafe may follow;
- long cut: the radio cut until the failsafe has landed the vehicle; its EMERGENCY_LAND's time after
  the last valid uplink (the onboard's own log times, as the failsafe test measures it); then the link
  restored, the vehicle re-armed and taken off again;
- ground restart: ``stop_one("ground")`` and ``start_one("ground")``, in flight.

Every action's outcome is an :class:`ActionOutcome`; the link windows of the long cuts are kept so that
a failsafe outside them counts as unplanned (:mod:`bench.soak_report`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from itertools import cycle

from bench.soak_plan import FAILSAFE_TOLERANCE_S, LINK_LOSS_TIMEOUT_S, Action, Planned, SoakPlan
from ofnav.launch import LaunchError
from protocol.runtime.link_requests import LinkRequest
from protocol.runtime.operator_requests import Hover, NamedTrajectory
from tests.e2e_system import System

#: Before an action, out of any trajectory, in a hover this long [s].
SETTLE_S = 3.0
#: The trajectories flown between actions, in turn (each returns to where it started).
TRAJECTORIES = ("square", "circle")
#: A trajectory is started only with this much time left before the next action, beyond its length [s].
TRAJECTORY_MARGIN_S = 10.0
#: What the pre-programmed ones last at their default speeds (a 2 m square at 0.4 m/s, a 1 m circle at
#: 0.3 m/s), to decide whether one fits [s].
TRAJECTORY_S = {"square": 20.0, "circle": 21.0}
#: After a short cut is restored, how long the operator watches for a failsafe [s]: past the 5 s from
#: the last uplink before the cut.
SHORT_CUT_WATCH_S = 4.0


@dataclass
class ActionOutcome:
    """What one planned action did.

    Attributes:
        planned_at_s, at_s: when it was due and when it was done [s since the soak's start].
        action: what it was.
        ok: whether it met its target.
        failsafe_after_last_uplink_s: a long cut's EMERGENCY_LAND after the last uplink [s].
        detail: what went wrong, or what was measured.
    """

    planned_at_s: float
    at_s: float
    action: Action
    ok: bool
    failsafe_after_last_uplink_s: float | None = None
    detail: str = ""


@dataclass
class OperatorLog:
    """What the operator did: actions, the long cuts' windows [mono ns], trajectories flown, the
    ground restarts done, the take-offs it needed after a landing it had not planned (an unplanned
    failsafe's), and why it stopped early (None when it flew the whole plan)."""

    outcomes: list[ActionOutcome] = field(default_factory=list)
    cut_windows_ns: list[tuple[int, int]] = field(default_factory=list)
    trajectories: int = 0
    ground_restarts: int = 0
    take_offs_after_unplanned_landings: int = 0
    aborted: str | None = None


class Operator:
    """Flies ``plan`` on ``system``, times measured from ``start_mono_s``."""

    def __init__(self, system: System, plan: SoakPlan, start_mono_s: float) -> None:
        self.system = system
        self.plan = plan
        self.start_mono_s = start_mono_s
        self.log = OperatorLog()
        self._trajectories = cycle(TRAJECTORIES)

    def now_s(self) -> float:
        return time.monotonic() - self.start_mono_s

    def fly(self) -> OperatorLog:
        """Take off, fly the plan, land; a process that died or a step that timed out ends it early
        (:attr:`OperatorLog.aborted` says why)."""
        try:
            self.system.take_off(self.plan.height_m)
            for planned in self.plan.actions:
                self._fill_until(planned.at_s)
                self._check_alive()
                self._airborne()
                self.log.outcomes.append(self._do(planned))
                self._check_alive()
                self._airborne()
            self._fill_until(self.plan.duration_s)
            self.system.land()
        except (LaunchError, AssertionError, TimeoutError) as error:
            self.log.aborted = f"at {self.now_s():.0f} s: {error}"
        return self.log

    def _check_alive(self) -> None:
        dead = self.system.launcher.first_dead()
        if dead is not None:
            raise LaunchError(f"a process died: {dead.why()}")

    def _airborne(self) -> None:
        """After a landing nobody planned (a failsafe's), wait for the disarm and take off again, so
        that the rest of the plan is flown."""
        last = self.system.last_event("onboard", "mode")
        if last is None or last["mode"] not in ("EMERGENCY_LAND", "LAND", "DISARMED"):
            return
        if last["mode"] != "DISARMED":
            self.system.wait_mode("DISARMED", 40.0, last["mono_ns"])
        now = time.monotonic_ns()
        self.system.wait_status("onboard", lambda e: bool(e["estimate_healthy"]), 30.0, now)
        self.system.take_off(self.plan.height_m)
        self.log.take_offs_after_unplanned_landings += 1

    # --- between actions ---------------------------------------------------------------------------

    def _fill_until(self, at_s: float) -> None:
        """Hover and fly trajectories until ``at_s``, in a hover for the last :data:`SETTLE_S`."""
        while True:
            left_s = at_s - self.now_s()
            name = next(self._trajectories)
            if left_s < TRAJECTORY_S[name] + TRAJECTORY_MARGIN_S:
                break
            self._trajectory(name)
            self._check_alive()
            self._airborne()
        time.sleep(max(0.0, at_s - self.now_s()))

    def _trajectory(self, name: str) -> None:
        start = time.monotonic_ns()
        self.system.ctl.command(NamedTrajectory(name))
        started = self.system.wait_event(
            "ground", "trajectory", lambda e: e["state"] == "started", 10.0, start
        )
        self.system.wait_event(
            "ground",
            "trajectory",
            lambda e: e["state"] in ("finished", "stopped"),
            (started.get("duration_s") or TRAJECTORY_S[name]) + 15.0,
            started["mono_ns"],
        )
        self.system.ctl.command(Hover())
        self.log.trajectories += 1
        time.sleep(SETTLE_S)

    # --- the actions -------------------------------------------------------------------------------

    def _do(self, planned: Planned) -> ActionOutcome:
        at_s = round(self.now_s(), 1)
        if planned.action is Action.SHORT_CUT:
            ok, detail = self._short_cut()
            return ActionOutcome(planned.at_s, at_s, planned.action, ok, detail=detail)
        if planned.action is Action.LONG_CUT:
            delay_s, detail = self._long_cut()
            ok = delay_s is not None and abs(delay_s - LINK_LOSS_TIMEOUT_S) <= FAILSAFE_TOLERANCE_S
            return ActionOutcome(planned.at_s, at_s, planned.action, ok, delay_s, detail)
        ok, detail = self._ground_restart()
        return ActionOutcome(planned.at_s, at_s, planned.action, ok, detail=detail)

    def _short_cut(self) -> tuple[bool, str]:
        system = self.system
        cut_ns = time.monotonic_ns()
        system.ctl.link(LinkRequest.cut())
        time.sleep(self.plan.short_cut_s)
        system.ctl.link(LinkRequest.restore())
        time.sleep(SHORT_CUT_WATCH_S)
        lost = system.events("onboard", "uplink_lost", cut_ns)
        modes = [m["mode"] for m in system.events("onboard", "mode", cut_ns)]
        gaps = [e["silence_s"] for e in system.events("onboard", "uplink_gap", cut_ns)]
        ok = not lost and "EMERGENCY_LAND" not in modes
        return ok, f"uplink silence {max(gaps, default=0.0):.2f} s, modes {modes}"

    def _long_cut(self) -> tuple[float | None, str]:
        system = self.system
        cut_ns = time.monotonic_ns()
        system.ctl.link(LinkRequest.cut())
        try:
            failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_ns)
            delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
            disarmed = system.wait_mode("DISARMED", 40.0, cut_ns)
            touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_ns)
        finally:
            restored_ns = time.monotonic_ns()
            system.ctl.link(LinkRequest.restore())
            self.log.cut_windows_ns.append((cut_ns, restored_ns))
        back = system.wait_event("onboard", "uplink_back", timeout_s=20.0, after_mono_ns=restored_ns)
        system.wait_status("onboard", lambda e: bool(e["estimate_healthy"]), 30.0, back["mono_ns"])
        system.take_off(self.plan.height_m)
        descent_s = (disarmed["t_us"] - failsafe["t_us"]) / 1e6
        return delay_s, f"descent {descent_s:.1f} s, touchdown {touchdown['vertical_speed_mps']:.2f} m/s"

    def _ground_restart(self) -> tuple[bool, str]:
        system = self.system
        stop_ns = time.monotonic_ns()
        status = system.launcher.stop_one("ground")
        system.launcher.start_one("ground")
        system.launcher.wait_ready(30.0, ["ground"])
        ready_ns = system.last_logged("ground", "ready")["mono_ns"]
        system.wait_event(
            "onboard", "link", lambda e: e["link"] == "radio" and e["state"] == "up", 10.0, stop_ns
        )
        self.log.ground_restarts += 1
        time.sleep(SETTLE_S)
        lost = system.events("onboard", "uplink_lost", stop_ns)
        ok = status == 0 and not lost
        return ok, f"exit status {status}, down to ready {(ready_ns - stop_ns) / 1e9:.2f} s"
