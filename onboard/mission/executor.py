"""The mission executor: flies a plan's steps through the mode machine, on the vision estimate.

A mission is not a flight mode of its own. The executor is a client of the mode machine
(:mod:`onboard.mission.vehicle`) and the vehicle reports the modes it flies: TAKEOFF for the take-off,
POSITION for the legs, holds and loiters (HOVER after the take-off and at the end of a mission that
does not land), LAND for the landing. How each step is flown:

- take-off (on the ground): the machine's Takeoff to the item's height; reached when the machine
  says so (HOVER). Started in the air, a take-off item is a climb or descent to its height where the
  vehicle is.
- a leg (waypoint, loiter, the approach of a landing at a position): a position reference (SetPosition)
  moved from where the vehicle is straight to the item's position, given every control period: it
  speeds up and slows down at ``leg_acceleration_mps2`` and flies the mission's speed between
  (``speed_mps``, or a DO_CHANGE_SPEED's; at most the machine's approach speed, which moves its own
  reference no faster); then the reference held at the item. Reached when the estimate has stayed
  within the acceptance radius (and ``altitude_acceptance_m`` in height) and under ``settle_speed_mps``
  for ``settle_time_s``; then held for the item's hold or loiter time.
- a delay: where the vehicle is, for its time. A speed change: at once.
- landing: the machine's Land; reached on touchdown (the machine disarms).

MISSION_ITEM_REACHED is sent when an item is reached (a hold begins after it); the current item moves
on when the item is done. A mission that ends in the air ends in HOVER.

The executor stops, says so in a STATUSTEXT, and leaves the vehicle to the mode machine (which holds the
reference it was given) when the operator takes over (any operator command carried out, or a mode
change the executor did not ask for), on a failsafe (EMERGENCY_LAND), or when the machine refuses one
of its commands. A stopped mission is PAUSED at its current item: a start resumes it. While the
estimate cannot be flown on, the mission waits where it is, its reference held: the mode machine
levels the vehicle on the barometer meanwhile and, when the estimate stays lost, lands it (its
EMERGENCY_LAND, which pauses the mission; :mod:`onboard.modes.machine`); when the estimate comes back
first, as it does after a short loss of the flow, the mission goes on.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.mission.output import MissionOutput
from onboard.mission.params import MissionParams
from onboard.mission.plan import DelayStep, GoToStep, LandStep, MissionPlan, PlanStep, SpeedStep, TakeoffStep
from onboard.mission.vehicle import MissionVehicle, estimate_flyable
from onboard.modes.commands import Command, Hover, Land, SetPosition, Takeoff
from protocol.conventions import us_to_seconds
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink


class MissionState(enum.IntEnum):
    """Where a mission stands (MISSION_CURRENT.mission_state, MAVLink's MISSION_STATE)."""

    NO_MISSION = mavlink.MISSION_STATE_NO_MISSION
    NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED
    ACTIVE = mavlink.MISSION_STATE_ACTIVE
    PAUSED = mavlink.MISSION_STATE_PAUSED
    COMPLETE = mavlink.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class StartResult:
    """The answer to a start (sent back as COMMAND_ACK, a refusal's reason as STATUSTEXT)."""

    accepted: bool
    reason: str


#: Mode changes the mode machine makes by itself while the executor flies: not a takeover.
_AUTOMATIC = frozenset({(FlightMode.TAKEOFF, FlightMode.HOVER), (FlightMode.LAND, FlightMode.DISARMED)})


@dataclass
class _Leg:
    """A straight flight to ``target`` (north, east, height [m]) and the settle check at its end.

    Its reference is ``start + travelled_m`` along the line to ``target``; ``start`` is set when the
    leg is first flown."""

    target: npt.NDArray[np.float64]
    acceptance_radius_m: float
    yaw_rad: float | None
    start: npt.NDArray[np.float64] | None = None
    travelled_m: float = 0.0
    speed_mps: float = 0.0
    inside_since_us: int | None = None

    @property
    def length_m(self) -> float:
        assert self.start is not None, "a leg's length is known once it has started"
        return float(np.linalg.norm(self.target - self.start))

    @property
    def done(self) -> bool:
        """The reference has come to the target."""
        return self.start is not None and self.travelled_m >= self.length_m

    def reference(self) -> npt.NDArray[np.float64]:
        assert self.start is not None, "a leg's reference is known once it has started"
        if self.done:
            return self.target.copy()
        reference: npt.NDArray[np.float64] = self.start + (self.target - self.start) * (
            self.travelled_m / self.length_m
        )
        return reference


@dataclass
class _Progress:
    """How far the current item has come."""

    leg: _Leg | None = None
    started_us: int | None = None
    taking_off: bool = False
    landing: bool = False
    reached_us: int | None = None


class MissionExecutor:
    """Flies a :class:`MissionPlan`.

    Args:
        params: acceptance and settle settings.
        max_speed_mps: the fastest leg [m/s] (the mode machine's approach speed).

    Attributes:
        plan: the mission loaded.
        state: where it stands.
        current: the current item (``len(plan)`` once complete).
    """

    def __init__(self, params: MissionParams, max_speed_mps: float) -> None:
        self.params = params
        self.max_speed_mps = max_speed_mps
        self.plan = MissionPlan()
        self.state = MissionState.NO_MISSION
        self.current = 0
        self._default_speed_mps = min(params.speed_mps, max_speed_mps)
        self._speed_mps = self._default_speed_mps
        self._progress = _Progress()
        self._last_us: int | None = None
        # The mode the vehicle was in after the executor's last step: a change it did not make (nor the
        # machine by itself) is a takeover.
        self._mode_after: FlightMode | None = None
        # The estimate cannot be flown on: the mission waits (said once).
        self._waiting = False
        # The last position reference given, where the next leg starts when the vehicle still holds it.
        self._reference: npt.NDArray[np.float64] | None = None

    @property
    def active(self) -> bool:
        return self.state is MissionState.ACTIVE

    def load(self, plan: MissionPlan) -> None:
        """Hold ``plan`` (not started); a mission being flown is stopped first by the caller."""
        self.plan = plan
        self.current = 0
        self.state = MissionState.NOT_STARTED if len(plan) else MissionState.NO_MISSION

    def start(self, first: int, vehicle: MissionVehicle) -> StartResult:
        """Start (or resume) the mission at item ``first``, or refuse with the reason."""
        mode = vehicle.mode
        count = len(self.plan)
        if count == 0:
            return StartResult(False, "mission start refused: no mission on the vehicle")
        if not 0 <= first < count:
            return StartResult(False, f"mission start refused: no item {first} (the mission has {count})")
        if mode is FlightMode.DISARMED:
            return StartResult(False, "mission start refused: disarmed, arm first")
        if mode in (FlightMode.LAND, FlightMode.EMERGENCY_LAND):
            return StartResult(False, f"mission start refused: landing ({mode.name})")
        if mode is FlightMode.IDLE and not isinstance(self.plan.steps[first], TakeoffStep):
            return StartResult(
                False, f"mission start refused: on the ground, and item {first} is not a take-off"
            )
        if not estimate_flyable(vehicle.estimate):
            return StartResult(False, "mission start refused: no usable state estimate with a position")
        resumed = self.state is MissionState.PAUSED and first == self.current
        if not resumed:
            self._speed_mps = self._default_speed_mps
        self.state = MissionState.ACTIVE
        self._begin_item(first)
        self._last_us = None
        self._mode_after = None
        self._waiting = False
        return StartResult(True, f"mission {'resumed' if resumed else 'started'} at item {first}")

    def resume_item(self) -> int:
        """The item a resume starts at: the current one, or the first once the mission is complete."""
        return 0 if self.state is MissionState.COMPLETE else self.current

    def set_current(self, seq: int) -> str | None:
        """Make ``seq`` the current item (flown next if the mission is active); the reason when not."""
        if not 0 <= seq < len(self.plan):
            return f"mission item {seq} cannot be made current: the mission has {len(self.plan)} items"
        self._begin_item(seq)
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.PAUSED
        return None

    def interrupt(self, why: str) -> MissionOutput:
        """Pause an active mission because of ``why`` (the operator took over)."""
        out = MissionOutput()
        if self.active:
            self._stop(out, why)
        return out

    def step(self, now_us: int, vehicle: MissionVehicle) -> MissionOutput:
        """Fly the mission on by one control period: watch for what stops it, then fly the current
        item and move on past the items done."""
        out = MissionOutput()
        if not self.active:
            return out
        dt_s = 0.0 if self._last_us is None else us_to_seconds(now_us - self._last_us)
        self._last_us = now_us
        why = self._why_stop(vehicle)
        if why is not None:
            self._stop(out, why)
            return out
        if not self._progress.landing and not estimate_flyable(vehicle.estimate):
            if not self._waiting:
                self._waiting = True
                out.warn(f"mission waiting at item {self.current}: the state estimate cannot be flown on")
            self._mode_after = vehicle.mode
            return out
        if self._waiting:
            self._waiting = False
            out.say(f"mission going on at item {self.current}: the state estimate is back")
        # Items done at once (a speed change, a reached take-off in the air) do not wait for the next step.
        for _ in range(len(self.plan) + 1):
            if not self.active or not self._fly(self.plan.steps[self.current], now_us, dt_s, vehicle, out):
                break
            self._next_item(vehicle, out)
        self._mode_after = vehicle.mode
        return out

    # --- the items ------------------------------------------------------------------------------

    def _fly(
        self, step: PlanStep, now_us: int, dt_s: float, vehicle: MissionVehicle, out: MissionOutput
    ) -> bool:
        """Fly ``step`` for this period; True when it is done."""
        progress = self._progress
        if progress.started_us is None:
            progress.started_us = now_us
        match step:
            case TakeoffStep(height_m=height_m):
                if progress.leg is None and not progress.taking_off:
                    if vehicle.mode is FlightMode.IDLE:
                        if not self._command(Takeoff(height_m), vehicle, out):
                            return False
                        progress.taking_off = True
                    else:
                        position = vehicle.estimate.position_ne_m
                        target = np.array([position[0], position[1], height_m])
                        progress.leg = _Leg(target, self.params.acceptance_radius_m, None)
                if progress.taking_off:
                    return self._reached(vehicle.mode is FlightMode.HOVER, now_us, 0.0, out)
                return self._reached(self._fly_leg(now_us, dt_s, vehicle, out), now_us, 0.0, out)
            case GoToStep():
                if progress.leg is None:
                    target = np.array([step.position_ne_m[0], step.position_ne_m[1], step.height_m])
                    progress.leg = _Leg(target, step.acceptance_radius_m, step.yaw_rad)
                return self._reached(self._fly_leg(now_us, dt_s, vehicle, out), now_us, step.hold_s, out)
            case DelayStep(duration_s=duration_s):
                done = us_to_seconds(now_us - progress.started_us) >= duration_s
                return self._reached(done, now_us, 0.0, out)
            case SpeedStep(speed_mps=speed_mps):
                if speed_mps is not None:
                    self._speed_mps = min(speed_mps, self.max_speed_mps)
                return self._reached(True, now_us, 0.0, out)
            case LandStep(position_ne_m=position):
                return self._fly_landing(position, now_us, dt_s, vehicle, out)
        raise AssertionError(f"no flight for {step!r}")

    def _fly_landing(
        self,
        position: npt.NDArray[np.float64] | None,
        now_us: int,
        dt_s: float,
        vehicle: MissionVehicle,
        out: MissionOutput,
    ) -> bool:
        """Fly to the landing position at the current height (if one is given and the vehicle is not
        there), then land; done on touchdown."""
        progress = self._progress
        if not progress.landing:
            estimate = vehicle.estimate
            if progress.leg is None and position is not None:
                distance = float(np.hypot(*(position - estimate.position_ne_m)))
                if distance > self.params.acceptance_radius_m:
                    target = np.array([position[0], position[1], estimate.height_m])
                    progress.leg = _Leg(target, self.params.acceptance_radius_m, None)
            if progress.leg is not None and not self._fly_leg(now_us, dt_s, vehicle, out):
                return False
            if not self.active or not self._command(Land(), vehicle, out):
                return False
            progress.landing = True
        return self._reached(vehicle.mode is FlightMode.DISARMED, now_us, 0.0, out)

    def _fly_leg(self, now_us: int, dt_s: float, vehicle: MissionVehicle, out: MissionOutput) -> bool:
        """Move the leg's reference on and check for arrival; True once the vehicle has settled there."""
        leg = self._progress.leg
        assert leg is not None, "a leg is flown once it is set"
        estimate = vehicle.estimate
        if leg.start is None:
            # From the reference the vehicle still holds, else from where it is (the machine's own
            # reference starts there on entering POSITION).
            held = self._reference if vehicle.mode is FlightMode.POSITION else None
            here = np.array([estimate.position_ne_m[0], estimate.position_ne_m[1], estimate.height_m])
            leg.start = held.copy() if held is not None else here
            if not self._give_reference(leg, vehicle, out):
                return False
        if not leg.done:
            # A trapezoidal profile: speed up at the leg acceleration, fly at the mission's speed, slow
            # down onto the waypoint at the same rate (v = sqrt(2 a d)), so the vehicle does not overshoot.
            accel = self.params.leg_acceleration_mps2
            remaining_m = leg.length_m - leg.travelled_m
            leg.speed_mps = min(
                leg.speed_mps + accel * dt_s, self._speed_mps, math.sqrt(2.0 * accel * remaining_m)
            )
            leg.travelled_m = min(leg.length_m, leg.travelled_m + leg.speed_mps * dt_s)
            if not self._give_reference(leg, vehicle, out):
                return False
            if not leg.done:
                leg.inside_since_us = None
                return False
        horizontal_m = float(np.hypot(*(estimate.position_ne_m - leg.target[:2])))
        vertical_m = abs(estimate.height_m - float(leg.target[2]))
        speed_mps = float(np.hypot(*estimate.velocity_ned_mps[:2]))
        p = self.params
        inside = (
            horizontal_m <= leg.acceptance_radius_m
            and vertical_m <= p.altitude_acceptance_m
            and speed_mps <= p.settle_speed_mps
        )
        if not inside:
            leg.inside_since_us = None
            return False
        if leg.inside_since_us is None:
            leg.inside_since_us = now_us
        return us_to_seconds(now_us - leg.inside_since_us) >= p.settle_time_s

    def _give_reference(self, leg: _Leg, vehicle: MissionVehicle, out: MissionOutput) -> bool:
        reference = self._reference = leg.reference()
        position = SetPosition(reference[:2], height_m=float(reference[2]), yaw_rad=leg.yaw_rad)
        return self._command(position, vehicle, out)

    # --- bookkeeping ----------------------------------------------------------------------------

    def _reached(self, arrived: bool, now_us: int, hold_s: float, out: MissionOutput) -> bool:
        """MISSION_ITEM_REACHED on arrival; True once ``hold_s`` has passed since."""
        progress = self._progress
        if progress.reached_us is None:
            if not arrived:
                return False
            progress.reached_us = now_us
            out.send(mavlink.MAVLink_mission_item_reached_message(self.current))
        return us_to_seconds(now_us - progress.reached_us) >= hold_s

    def _next_item(self, vehicle: MissionVehicle, out: MissionOutput) -> None:
        if self.current + 1 < len(self.plan):
            self._begin_item(self.current + 1)
            return
        self.current = len(self.plan)
        self.state = MissionState.COMPLETE
        if isinstance(self.plan.steps[-1], LandStep):
            out.say("mission complete: landed")
            return
        result = vehicle.fly(Hover())
        out.say("mission complete: hovering" if result.accepted else f"mission complete; {result.reason}")

    def _begin_item(self, seq: int) -> None:
        self.current = seq
        self._progress = _Progress()

    def _command(self, command: Command, vehicle: MissionVehicle, out: MissionOutput) -> bool:
        """Give ``command``; a refusal stops the mission with the machine's reason."""
        result = vehicle.fly(command)
        if not result.accepted:
            self._stop(out, result.reason)
        return result.accepted

    def _why_stop(self, vehicle: MissionVehicle) -> str | None:
        mode = vehicle.mode
        if mode is FlightMode.EMERGENCY_LAND:
            return "failsafe, EMERGENCY_LAND"
        after = self._mode_after
        if after is not None and mode is not after and (after, mode) not in _AUTOMATIC:
            return f"the vehicle went from {after.name} to {mode.name}"
        return None

    def _stop(self, out: MissionOutput, why: str) -> None:
        self.state = MissionState.PAUSED
        self._reference = None
        out.warn(f"mission paused at item {self.current}: {why}")
