"""The operator core: what the ground station does with an operator's command, the same for the GCS
panel, the JSON control link, MAVLink clients and the scenarios flown in lockstep.

:meth:`Operator.dispatch` turns one :data:`protocol.runtime.operator_requests.OperatorCommand` into
standard MAVLink on the radio uplink (through :class:`ground.operator.commander.Commander`), logs it in
the :class:`ground.operator.command_log.CommandLog` and answers with a
:class:`protocol.runtime.operator_requests.CommandReply`; a command that cannot be carried out as asked
raises :class:`protocol.runtime.arguments.RequestError`. Two periodic tasks, run by the ground node
on whatever runner drives it:

- ``command_retry``: the radio is UDP, so a COMMAND_LONG whose COMMAND_ACK does not come within
  ``retry_s`` is sent again, ``retries`` times at most, its ``confirmation`` field counting the
  attempts (the MAVLink convention); then it is given up (``unanswered``). The vehicle answers a copy
  of a command it already carried out with the first answer, without doing it again
  (:mod:`onboard.mavlink.repeats`), so a lost acknowledgement never makes a command happen twice. Each
  command's fate (accepted, refused, no answer, and the times it was sent) is in the command log, in
  the panel, and in the ground's status (``commands.recent``).
- ``trajectory``: a trajectory (:mod:`ground.operator.trajectories`) is played by sending the
  reference of the moment every ``Trajectory.period_s``; any other command stops it, and so does the
  vehicle leaving the modes a trajectory flies in (after the first second, for the mode change to come
  back in telemetry).

The core is pure: time comes in as an argument, the vehicle's state from the ground node's
:class:`VehicleView`, and everything it does goes out through ``send`` (a MAVLink message) and
``on_event`` (an :data:`OperatorEvent`, which the real-time process writes to its event log).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from ground.operator.command_log import CommandLog
from ground.operator.commander import Acknowledgement, Commander
from ground.operator.trajectories import Anchor, Trajectory, make_trajectory, path
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.arguments import RequestError
from protocol.runtime.ground_status import CommandsStatus, TrajectoryStatus
from protocol.runtime.node import PeriodicTask
from protocol.runtime.operator_requests import (
    Arm,
    CommandReply,
    Disarm,
    EmergencyLand,
    Hover,
    Land,
    ManualMode,
    ManualSticks,
    NamedTrajectory,
    OperatorCommand,
    PathTrajectory,
    Position,
    StopTrajectory,
    Takeoff,
    Velocity,
)

#: Modes a trajectory flies in; in any other (the operator or a failsafe took over) it stops.
TRAJECTORY_MODES = (FlightMode.HOVER, FlightMode.VELOCITY, FlightMode.POSITION)
#: A trajectory is checked against the vehicle's mode only after this long [s]: the mode its first
#: reference brings comes back with the next heartbeat.
_MODE_CHECK_AFTER_S = 1.0
#: Round trips kept for the median.
_ROUND_TRIPS_KEPT = 1000


@dataclass(frozen=True)
class OperatorConfig:
    """Attributes:
    retries: times an unacknowledged command is sent again.
    retry_s: wait for the COMMAND_ACK before sending again [s].
    retry_check_period_s: how often the outstanding commands are looked at [s].
    trajectory_period_s: how often the trajectory task runs [s]; a trajectory's own period is a
        multiple of it (a 10 Hz trajectory is sent every tenth run).
    """

    retries: int = 2
    retry_s: float = 0.7
    retry_check_period_s: float = 0.1
    trajectory_period_s: float = 0.01

    def __post_init__(self) -> None:
        if not 0 <= self.retries <= 255:
            # The copies count in COMMAND_LONG's confirmation, one byte.
            raise ValueError(f"retries must be in [0, 255], got {self.retries}")
        for name in ("retry_s", "retry_check_period_s", "trajectory_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")


class VehicleState(Protocol):
    """What the operator core reads of the vehicle (the ground node's :class:`VehicleView`)."""

    @property
    def mode(self) -> FlightMode | None: ...

    @property
    def local_position(self) -> mavlink.MAVLink_local_position_ned_message | None: ...

    @property
    def attitude(self) -> mavlink.MAVLink_attitude_message | None: ...


# --- events, for the process's event log ---------------------------------------------------------


@dataclass(frozen=True)
class CommandSent:
    EVENT: ClassVar[str] = "command"
    do: str
    label: str


@dataclass(frozen=True)
class CommandRetried:
    EVENT: ClassVar[str] = "command_retry"
    label: str
    attempt: int


@dataclass(frozen=True)
class CommandUnanswered:
    EVENT: ClassVar[str] = "command_unacknowledged"
    label: str
    attempts: int


@dataclass(frozen=True)
class AckReceived:
    """A COMMAND_ACK; ``attempts``: the times the command had been sent (1: no copy was needed);
    ``round_trip_ms`` from the first."""

    EVENT: ClassVar[str] = "ack"
    label: str
    result: str
    accepted: bool
    round_trip_ms: float
    attempts: int = 1


@dataclass(frozen=True)
class TrajectoryChanged:
    """A trajectory ``started`` (with its length), ``finished``, or ``stopped`` (and why)."""

    EVENT: ClassVar[str] = "trajectory"
    state: str
    name: str
    duration_s: float | None = None
    why: str | None = None


OperatorEvent = CommandSent | CommandRetried | CommandUnanswered | AckReceived | TrajectoryChanged


@dataclass
class _Outstanding:
    message: mavlink.MAVLink_command_long_message
    label: str
    last_sent_us: int
    attempts: int = 1


@dataclass
class _Playing:
    trajectory: Trajectory
    start_us: int
    sent: int = 0


class Operator:
    """The operator core (module docstring).

    Args:
        config: retries and task periods.
        commander: builds the MAVLink messages and matches the acknowledgements.
        vehicle: the vehicle as the ground sees it.
        send: sends one message over the radio uplink.
    """

    def __init__(
        self,
        config: OperatorConfig,
        commander: Commander,
        vehicle: VehicleState,
        send: Callable[[mavlink.MAVLink_message], None],
    ) -> None:
        self.config = config
        self.commander = commander
        self.vehicle = vehicle
        self._send = send
        self.event_listeners: list[Callable[[OperatorEvent], None]] = []
        self.command_log = CommandLog()
        #: The pilot's sticks, streamed as MANUAL_CONTROL by the ground node while not None.
        self.manual_sticks: ManualSticks | None = None
        self._outstanding: dict[int, _Outstanding] = {}
        self._playing: _Playing | None = None
        self.commands_sent = 0
        self.acks_received = 0
        #: Copies sent again for a missing COMMAND_ACK; commands the vehicle refused; given up.
        self.retransmissions = 0
        self.commands_refused = 0
        self.commands_unanswered = 0
        self.trajectory_references_sent = 0
        self.round_trips_ms: deque[float] = deque(maxlen=_ROUND_TRIPS_KEPT)

    def periodic_tasks(self) -> list[PeriodicTask]:
        c = self.config
        return [
            PeriodicTask("command_retry", round(c.retry_check_period_s * 1e6), self.retry),
            PeriodicTask("trajectory", round(c.trajectory_period_s * 1e6), self.fly_trajectory),
        ]

    def _event(self, event: OperatorEvent) -> None:
        for listener in self.event_listeners:
            listener(event)

    # --- commands ----------------------------------------------------------------------------------

    def dispatch(self, command: OperatorCommand, now_us: int) -> CommandReply:
        """Carry out one operator command; RequestError when it cannot be as asked."""
        if isinstance(command, NamedTrajectory | PathTrajectory):
            return self._start_trajectory(command, now_us)
        if self._playing is not None:
            self.stop_trajectory(f"operator command {command.DO}")
        if isinstance(command, StopTrajectory):
            return CommandReply("nothing (trajectory stopped)")
        if isinstance(command, ManualSticks):
            self.manual_sticks = command
            self._event(CommandSent(command.DO, "manual sticks"))
            return CommandReply("manual sticks (streamed as MANUAL_CONTROL)")
        self.manual_sticks = None
        message = self._message(command, now_us)
        self._send(message)
        self.commands_sent += 1
        if isinstance(message, mavlink.MAVLink_command_long_message):
            label = self.commander.pending[message.command].label
            self._outstanding[message.command] = _Outstanding(message, label, now_us)
            record = self.command_log.sent(label, now_us, message.command)
        else:
            label = message.get_type()
            record = self.command_log.sent(f"{command.DO} ({label})", now_us, None)
        self._event(CommandSent(command.DO, label))
        return CommandReply(label, record.number)

    def _message(self, command: OperatorCommand, now_us: int) -> mavlink.MAVLink_message:
        c = self.commander
        match command:
            case Arm():
                return c.arm(now_us)
            case Disarm(force=force):
                return c.disarm(now_us, force=force)
            case Takeoff(height_m=height_m):
                return c.takeoff(now_us, height_m)
            case Land():
                return c.land(now_us)
            case Hover():
                return c.hover(now_us)
            case Velocity():
                return c.velocity(
                    now_us, command.velocity_ne_mps, command.climb_rate_mps, command.yaw_rate_radps
                )
            case Position():
                return c.position(now_us, command.position_ne_m, command.height_m, command.yaw_rad)
            case ManualMode():
                return c.set_mode(now_us, FlightMode.MANUAL)
            case EmergencyLand():
                return c.set_mode(now_us, FlightMode.EMERGENCY_LAND)
        raise TypeError(f"not an operator command with a message: {command!r}")

    def retry(self, now_us: int) -> None:
        """The retry task: send again the commands whose acknowledgement is overdue; give up after
        the retries."""
        retry_us = round(self.config.retry_s * 1e6)
        for command, item in list(self._outstanding.items()):
            if now_us - item.last_sent_us < retry_us:
                continue
            if item.attempts > self.config.retries:
                del self._outstanding[command]
                self.commands_unanswered += 1
                self.command_log.unanswered(command, now_us)
                self._event(CommandUnanswered(item.label, item.attempts))
                continue
            item.message.confirmation = item.attempts
            item.attempts += 1
            self.retransmissions += 1
            self.command_log.resent(command)
            item.last_sent_us = now_us
            self._send(item.message)
            self._event(CommandRetried(item.label, item.attempts))

    def on_ack(self, ack: Acknowledgement) -> None:
        """A COMMAND_ACK for a command this station sent (the ground node's ack listener)."""
        outstanding = self._outstanding.pop(ack.command, None)
        attempts = outstanding.attempts if outstanding is not None else 1
        self.command_log.acknowledged(ack.command, ack.result_name, ack.received_us)
        self.acks_received += 1
        if not ack.accepted:
            self.commands_refused += 1
        round_trip_ms = (ack.received_us - ack.sent_us) / 1000.0
        self.round_trips_ms.append(round_trip_ms)
        self._event(AckReceived(ack.label, ack.result_name, ack.accepted, round_trip_ms, attempts))

    def on_status_text(self, text: str, now_us: int) -> None:
        """A STATUSTEXT from the vehicle: the reason of a refusal just answered, if there is one."""
        self.command_log.status_text(text, now_us)

    def commands_status(self) -> CommandsStatus:
        trips = self.round_trips_ms
        return CommandsStatus(
            sent=self.commands_sent,
            acks=self.acks_received,
            outstanding=tuple(o.label for o in self._outstanding.values()),
            round_trip_p50_ms=round(float(np.median(trips)), 3) if trips else None,
            retransmissions=self.retransmissions,
            refused=self.commands_refused,
            unanswered=self.commands_unanswered,
            recent=tuple(r.fate() for r in self.command_log.records if r.command is not None),
        )

    # --- trajectories ------------------------------------------------------------------------------

    def _start_trajectory(self, command: NamedTrajectory | PathTrajectory, now_us: int) -> CommandReply:
        if isinstance(command, PathTrajectory):
            trajectory = path(command)
        else:
            trajectory = make_trajectory(command.name, self._anchor(command.name))
        if self._playing is not None:
            self.stop_trajectory(f"trajectory {trajectory.name} started")
        self.manual_sticks = None
        self._playing = _Playing(trajectory, now_us)
        self._event(TrajectoryChanged("started", trajectory.name, duration_s=trajectory.duration_s))
        period_s = trajectory.period_s
        self.command_log.sent(f"trajectory {trajectory.name} (references every {period_s:g} s)", now_us, None)
        self._send_reference(now_us)
        return CommandReply(f"trajectory {trajectory.name}", duration_s=trajectory.duration_s)

    def _anchor(self, name: str) -> Anchor:
        """Where the vehicle is and heads: a pre-programmed trajectory starts there."""
        view = self.vehicle
        if view.mode not in TRAJECTORY_MODES:
            mode = view.mode.name if view.mode is not None else "unknown"
            raise RequestError(
                "", f"trajectory {name} refused: the vehicle is in {mode}, not hovering or flying"
            )
        p, a = view.local_position, view.attitude
        if p is None or a is None or not (math.isfinite(p.x) and math.isfinite(p.y)):
            raise RequestError("", f"trajectory {name} refused: the vehicle reports no horizontal position")
        return Anchor((p.x, p.y), -p.z, a.yaw)

    def stop_trajectory(self, why: str) -> None:
        if self._playing is not None:
            self._event(TrajectoryChanged("stopped", self._playing.trajectory.name, why=why))
            self._playing = None

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory being flown, if any."""
        return self._playing.trajectory if self._playing is not None else None

    def trajectory_status(self, now_us: int) -> TrajectoryStatus | None:
        if self._playing is None:
            return None
        elapsed_s = (now_us - self._playing.start_us) / 1e6
        trajectory = self._playing.trajectory
        return TrajectoryStatus(trajectory.name, round(elapsed_s, 1), round(trajectory.duration_s, 1))

    def _send_reference(self, now_us: int) -> None:
        playing = self._playing
        assert playing is not None
        trajectory = playing.trajectory
        ref = trajectory.reference((now_us - playing.start_us) / 1e6)
        c = self.commander
        if ref.kind == "position":
            message = c.position(now_us, ref.position_ne_m, ref.height_m)
        else:
            message = c.velocity(now_us, ref.velocity_ne_mps, ref.climb_rate_mps)
        self._send(message)
        playing.sent += 1
        self.trajectory_references_sent += 1

    def fly_trajectory(self, now_us: int) -> None:
        """The trajectory task: the reference of the moment when one is due; at the end the last
        reference (and a hover where the trajectory asks for one); stop when the vehicle left the modes
        a trajectory flies in."""
        playing = self._playing
        if playing is None:
            return
        trajectory = playing.trajectory
        elapsed_s = (now_us - playing.start_us) / 1e6
        mode = self.vehicle.mode
        if elapsed_s > _MODE_CHECK_AFTER_S and mode not in TRAJECTORY_MODES:
            self.stop_trajectory(f"the vehicle is in {mode.name if mode is not None else 'unknown'}")
            return
        if trajectory.finished(elapsed_s):
            if not trajectory.hover_at_end:
                self._send_reference(now_us)  # the end point, exactly
            self._playing = None
            self._event(TrajectoryChanged("finished", trajectory.name))
            if trajectory.hover_at_end:
                self.dispatch(Hover(), now_us)
            return
        # Due on the trajectory's own grid from its start (tolerating the task's phase).
        due_us = playing.start_us + round(playing.sent * trajectory.period_s * 1e6)
        if now_us + round(self.config.trajectory_period_s * 1e6) // 2 >= due_us:
            self._send_reference(now_us)
