"""The vehicle's MAVLink microservices, over the flight software: what a stock ground station needs.

:class:`MavlinkServices` takes every uplink message the node does not handle itself (commands,
setpoints, the PARAM protocol, mode requests), answers on the radio, and sends the telemetry streams
at their intervals. It reaches the flight software only through :class:`Vehicle` (the node): the mode
machine's commands go through :meth:`Vehicle.fly`, so that its checks and refusals apply to a stock
client's commands exactly as to the panel's; the state comes as snapshots. A service the node adds
(:class:`UplinkService`, e.g. missions) is offered every message and every command this module does
not take, and the mode requests that start a mission.

Streams and their default intervals (MAV_CMD_SET_MESSAGE_INTERVAL changes them, but HEARTBEAT's: it
goes out at a fixed rate from its own task, as every client times the link out on it):

====================================================  ======================================
message                                               default
====================================================  ======================================
HEARTBEAT (fixed), EXTENDED_SYS_STATE, SYS_STATUS     the heartbeat rate (1 Hz)
ATTITUDE, LOCAL_POSITION_NED, ALTITUDE,               the telemetry rate (10 Hz)
POSITION_TARGET_LOCAL_NED, OFNAV_VISION_STATE
GLOBAL_POSITION_INT                                   half the telemetry rate (5 Hz)
CURRENT_MODE                                          0.5 Hz (and at once on a mode change)
HOME_POSITION                                         0.2 Hz
GPS_GLOBAL_ORIGIN                                     0.1 Hz
AUTOPILOT_VERSION, AVAILABLE_MODES                    on request
====================================================  ======================================

A mode change sends HEARTBEAT, EXTENDED_SYS_STATE and CURRENT_MODE at once, so that no client waits
for the next second to see it.

A command re-sent because its COMMAND_ACK was lost (:mod:`onboard.mavlink.repeats`: COMMAND_LONG with
``confirmation`` > 0, or an identical COMMAND_INT, within 3.5 s of the previous copy) is answered with
the first copy's result and reason and not carried out again; ``counts.commands_repeated`` counts them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Protocol

from onboard.mavlink.commands import (
    Action,
    CommandContext,
    CommandRequest,
    Fly,
    GetInterval,
    NotMine,
    Refuse,
    RequestMessage,
    SetInterval,
    StartMission,
    StartOffboard,
    command_name,
    interpret,
)
from onboard.mavlink.identity import AutopilotIdentity
from onboard.mavlink.modes import (
    AVAILABLE_MODES,
    ModeReport,
    Unavailable,
    available_modes_message,
    intent_of_custom_mode,
)
from onboard.mavlink.parameters import ParameterService, ParamReply
from onboard.mavlink.repeats import Answer, RepeatFilter
from onboard.mavlink.setpoints import Pose, Setpoint, SetpointLimits, global_setpoint, local_setpoint
from onboard.mavlink.status import SensorHealth, sys_status
from onboard.mavlink.statustext import StatusTexts
from onboard.mavlink.streams import StreamScheduler, message_name
from onboard.mavlink.telemetry import (
    VehicleSnapshot,
    altitude,
    attitude,
    extended_sys_state,
    global_position_int,
    gps_global_origin,
    heartbeat,
    home_position,
    local_position_ned,
    position_target_local_ned,
)
from onboard.modes.commands import Command, CommandResult, Hover
from onboard.modes.events import ModeEvent
from onboard.parameters.spec import ParameterSpec
from protocol.conventions import period_us
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import Px4Mode, custom_mode

_M = mavlink
Message = mavlink.MAVLink_message


class Vehicle(Protocol):
    """What the services need of the flight software (the onboard node)."""

    @property
    def mode(self) -> FlightMode: ...

    def fly(self, command: Command, now_us: int) -> CommandResult:
        """Hand ``command`` to the mode machine."""
        ...

    def snapshot(self, now_us: int) -> VehicleSnapshot: ...

    def sensor_health(self, now_us: int) -> SensorHealth: ...

    def pose(self, now_us: int) -> Pose: ...

    def vision_state(self, now_us: int) -> Message | None:
        """OFNAV_VISION_STATE, None when there is none to send."""
        ...


class Moment:
    """One instant of the vehicle, read at most once for all the messages built at it."""

    def __init__(self, vehicle: Vehicle, now_us: int) -> None:
        self.vehicle = vehicle
        self.now_us = now_us

    @cached_property
    def snapshot(self) -> VehicleSnapshot:
        return self.vehicle.snapshot(self.now_us)

    @cached_property
    def health(self) -> SensorHealth:
        return self.vehicle.sensor_health(self.now_us)


@dataclass(frozen=True)
class CommandOutcome:
    """A service's answer to a command: a MAV_RESULT and, for a refusal, the reason."""

    result: int
    reason: str = ""


class UplinkService(Protocol):
    """A service the node adds beside these (the mission protocol and its executor): it is offered
    every uplink message and every command these do not take (and MAV_CMD_MISSION_START for the mode
    requests that start a mission), stepped at every stream tick, and asked how the mode it flies is
    reported and which protocols it adds to AUTOPILOT_VERSION."""

    #: MAV_PROTOCOL_CAPABILITY bits it adds (:data:`onboard.mavlink.identity.MISSION_CAPABILITIES`).
    capabilities: int

    def on_message(self, message: Message, now_us: int) -> bool:
        """Handle ``message`` if it is this service's; True when it was."""
        ...

    def on_command(self, request: CommandRequest, now_us: int) -> CommandOutcome | None:
        """Answer ``request`` if it is this service's command; None when it is not."""
        ...

    def step(self, now_us: int) -> None:
        """Called at every stream tick (the control rate)."""
        ...

    def reported_mode(self, mode: FlightMode) -> Px4Mode | None:
        """How ``mode`` is reported to PX4-speaking clients while this service flies it (a mission
        flown in POSITION: :data:`protocol.mavlink.custom_mode.MISSION_PX4_MODE`), None when it does not."""
        ...


@dataclass(frozen=True)
class ServiceSettings:
    """Rates and identity of the services.

    Attributes:
        telemetry_rate_hz: the kinematic streams' default rate [Hz].
        heartbeat_rate_hz: HEARTBEAT's rate [Hz] (fixed) and the status streams' default.
        tick_rate_hz: how often :meth:`MavlinkServices.tick` is called [Hz]: the fastest stream.
        system_id, component_id: the vehicle's MAVLink identity (commands and PARAM_* addressed
            elsewhere are not answered).
    """

    telemetry_rate_hz: float
    heartbeat_rate_hz: float
    tick_rate_hz: float
    system_id: int
    component_id: int


def default_intervals(settings: ServiceSettings) -> dict[int, int]:
    """Each stream's default interval [us] (module docstring's table), in the order sent in a tick."""
    telemetry = period_us(settings.telemetry_rate_hz)
    status = period_us(settings.heartbeat_rate_hz)
    return {
        _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: status,
        _M.MAVLINK_MSG_ID_SYS_STATUS: status,
        _M.MAVLINK_MSG_ID_ATTITUDE: telemetry,
        _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: telemetry,
        _M.MAVLINK_MSG_ID_ALTITUDE: telemetry,
        _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: telemetry,
        _M.MAVLINK_MSG_ID_OFNAV_VISION_STATE: telemetry,
        _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2 * telemetry,
        _M.MAVLINK_MSG_ID_CURRENT_MODE: 2_000_000,
        _M.MAVLINK_MSG_ID_HOME_POSITION: 5_000_000,
        _M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 10_000_000,
        _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: -1,
    }


@dataclass
class ServiceCounts:
    """What the services did (for the process's status and the tests). ``commands`` counts every
    COMMAND_LONG and COMMAND_INT received, ``commands_repeated`` those of them that were copies re-sent
    for a lost acknowledgement (answered again, not carried out: :mod:`onboard.mavlink.repeats`)."""

    commands: int = 0
    commands_repeated: int = 0
    commands_refused: int = 0
    commands_unsupported: int = 0
    setpoints: int = 0
    setpoints_refused: int = 0
    setpoints_limited: int = 0
    messages_requested: int = 0
    not_for_us: int = 0
    by_command: dict[str, int] = field(default_factory=dict)


class MavlinkServices:
    """The MAVLink microservices of one vehicle.

    Args:
        vehicle: the flight software.
        settings: rates and identity.
        parameters: the PARAM protocol over the tunables.
        identity: AUTOPILOT_VERSION.
        origin: the local frame's origin on the Earth.
        send: puts one message on the radio.
        limits: the setpoint limits (the parameters SP_MAX_*; :meth:`retune` changes them).
        takeoff_height_m: TKO_HEIGHT, the take-off height when a request gives none.
        on_parameter: called with each parameter whose value changed (the node applies the settings).
        status_text_listeners: called with each status text (text, MAV_SEVERITY) before it is sent.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        settings: ServiceSettings,
        parameters: ParameterService,
        identity: AutopilotIdentity,
        origin: GeodeticOrigin,
        send: Callable[[Message], None],
        limits: SetpointLimits,
        takeoff_height_m: float,
        on_parameter: Callable[[ParameterSpec], None],
        status_text_listeners: Sequence[Callable[[str, int], None]] = (),
    ) -> None:
        self.vehicle = vehicle
        self.settings = settings
        self.parameters = parameters
        self.identity = identity
        self.origin = origin
        self.limits = limits
        self.takeoff_height_m = takeoff_height_m
        self._send = send
        self._on_parameter = on_parameter
        self.status_text_listeners = list(status_text_listeners)
        self.streams = StreamScheduler(default_intervals(settings), period_us(settings.tick_rate_hz))
        self.mode_report = ModeReport()
        self.extra_services: list[UplinkService] = []
        self.counts = ServiceCounts()
        self.repeats = RepeatFilter()
        self._texts = StatusTexts()
        self._last_setpoint_limited = False
        # A command of an operator is being carried out (a mode change now is the one asked for).
        self._commanding = False
        self._builders: dict[int, Callable[[Moment], Message | None]] = {
            _M.MAVLINK_MSG_ID_HEARTBEAT: lambda at: heartbeat(at.snapshot),
            _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda at: extended_sys_state(at.snapshot),
            _M.MAVLINK_MSG_ID_SYS_STATUS: lambda at: sys_status(at.health),
            _M.MAVLINK_MSG_ID_ATTITUDE: lambda at: attitude(at.snapshot),
            _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda at: local_position_ned(at.snapshot),
            _M.MAVLINK_MSG_ID_ALTITUDE: lambda at: altitude(at.snapshot, self.origin),
            _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: lambda at: position_target_local_ned(at.snapshot),
            _M.MAVLINK_MSG_ID_OFNAV_VISION_STATE: lambda at: self.vehicle.vision_state(at.now_us),
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda at: global_position_int(at.snapshot, self.origin),
            _M.MAVLINK_MSG_ID_CURRENT_MODE: lambda at: self.mode_report.message(
                at.snapshot.mode, at.snapshot.custom_mode
            ),
            _M.MAVLINK_MSG_ID_HOME_POSITION: lambda at: home_position(at.snapshot, self.origin),
            _M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda at: gps_global_origin(at.snapshot, self.origin),
            _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda at: self._identity().message(),
        }

    # --- the node's calls ----------------------------------------------------------------------

    def tick(self, now_us: int) -> None:
        """Send the streams due, the next values of a parameter list, and step the added services (the
        node's telemetry task, at the control rate)."""
        at = Moment(self.vehicle, now_us)
        for message_id in self.streams.due(now_us):
            message = self._builders[message_id](at)
            if message is not None:
                self._send(message)
        for message in self.parameters.step():
            self._send(message)
        for service in self.extra_services:
            service.step(now_us)

    def heartbeat(self, now_us: int) -> None:
        """Send HEARTBEAT (the node's heartbeat task, at the fixed heartbeat rate)."""
        self._send(heartbeat(Moment(self.vehicle, now_us).snapshot))

    def on_mode_change(self, now_us: int) -> None:
        """Tell every client at once: HEARTBEAT, EXTENDED_SYS_STATE and CURRENT_MODE."""
        if self._commanding:
            self.mode_report.on_commanded(self.vehicle.mode)
        at = Moment(self.vehicle, now_us)
        for message_id in (
            _M.MAVLINK_MSG_ID_HEARTBEAT,
            _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
            _M.MAVLINK_MSG_ID_CURRENT_MODE,
        ):
            message = self._builders[message_id](at)
            if message is not None:
                self._send(message)

    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT.custom_mode of ``mode``, as a service flying it reports it (or the table's)."""
        for service in self.extra_services:
            shown = service.reported_mode(mode)
            if shown is not None:
                return custom_mode(mode, shown)
        return custom_mode(mode)

    def _identity(self) -> AutopilotIdentity:
        added = 0
        for service in self.extra_services:
            added |= service.capabilities
        return replace(self.identity, capabilities=self.identity.capabilities | added)

    def on_mode_event(self, event: ModeEvent) -> None:
        self.mode_report.on_event(event)

    def status_text(self, text: str, severity: int) -> None:
        """Send ``text`` as STATUSTEXT (in chunks when it is longer than one)."""
        for listener in self.status_text_listeners:
            listener(text, severity)
        for message in self._texts.messages(text, severity):
            self._send(message)

    def on_uplink(self, message: Message, now_us: int) -> bool:
        """Handle an uplink message if it is one of the services'; True when it was."""
        ours = self._addressed_to_us(message)
        if ours is False:
            self.counts.not_for_us += 1
            return True
        if isinstance(message, _M.MAVLink_command_long_message):
            self._on_command(CommandRequest.from_long(message), now_us)
        elif isinstance(message, _M.MAVLink_command_int_message):
            self._on_command(CommandRequest.from_int(message), now_us)
        elif isinstance(message, _M.MAVLink_set_position_target_local_ned_message):
            self._on_setpoint(local_setpoint(message, self.vehicle.pose(now_us), self.limits), now_us)
        elif isinstance(message, _M.MAVLink_set_position_target_global_int_message):
            self._on_setpoint(global_setpoint(message, self.origin, self.limits), now_us)
        elif isinstance(message, _M.MAVLink_set_mode_message):
            self._on_set_mode(message, now_us)
        elif isinstance(message, _M.MAVLink_param_request_list_message):
            self.parameters.on_request_list()
        elif isinstance(message, _M.MAVLink_param_request_read_message):
            self._reply(self.parameters.on_request_read(message))
        elif isinstance(message, _M.MAVLink_param_set_message):
            self._reply(self.parameters.on_set(message))
        else:
            return any(service.on_message(message, now_us) for service in self.extra_services)
        return True

    def retune(self, limits: SetpointLimits, takeoff_height_m: float) -> None:
        """New setpoint limits and take-off height (their parameters changed)."""
        self.limits = limits
        self.takeoff_height_m = takeoff_height_m

    # --- addressing ----------------------------------------------------------------------------

    def _addressed_to_us(self, message: Message) -> bool | None:
        """Whether a targeted message is addressed to this vehicle (system 0 or ours, component 0 or
        ours); None for a message without a target (HEARTBEAT, MANUAL_CONTROL's are checked by the node)."""
        system = getattr(message, "target_system", None)
        if not isinstance(system, int):
            return None
        component = getattr(message, "target_component", 0)
        s = self.settings
        return system in (0, s.system_id) and (
            not isinstance(component, int) or component in (0, s.component_id)
        )

    # --- commands ------------------------------------------------------------------------------

    def _context(self, now_us: int) -> CommandContext:
        pose = self.vehicle.pose(now_us)
        return CommandContext(self.takeoff_height_m, self.origin, pose.position_ne_m, pose.height_m)

    def _on_command(self, request: CommandRequest, now_us: int) -> None:
        self.counts.commands += 1
        name = command_name(request.command)
        self.counts.by_command[name] = self.counts.by_command.get(name, 0) + 1
        action = interpret(request, self._context(now_us))
        answer = self.repeats.repeat_of(request, now_us)
        if answer is not None:
            # A copy re-sent for a lost COMMAND_ACK: the first copy's answer, nothing done again (but
            # what a read asks for, which the lost answer's follow-up may have been lost with).
            self.counts.commands_repeated += 1
            outcome = CommandOutcome(answer.result, answer.reason)
            read = isinstance(action, RequestMessage | GetInterval)
            self._answer(request, outcome, action if read else NotMine(), now_us)
            return
        outcome = self._carry_out(action, request, now_us)
        if outcome.result == _M.MAV_RESULT_UNSUPPORTED:
            self.counts.commands_unsupported += 1
        elif outcome.result != _M.MAV_RESULT_ACCEPTED:
            self.counts.commands_refused += 1
        if outcome.result != _M.MAV_RESULT_TEMPORARILY_REJECTED:
            # A temporary rejection asks for the command again: a copy of it is carried out.
            self.repeats.remember(request, Answer(outcome.result, outcome.reason), now_us)
        self._answer(request, outcome, action, now_us)

    def _answer(self, request: CommandRequest, outcome: CommandOutcome, action: Action, now_us: int) -> None:
        """COMMAND_ACK to the sender, the reason of a refusal, then what an accepted ``action`` sends."""
        self._send(
            _M.MAVLink_command_ack_message(
                request.command, outcome.result, 0, 0, request.source_system, request.source_component
            )
        )
        if outcome.reason:
            self.status_text(outcome.reason, _M.MAV_SEVERITY_WARNING)
        follow_up = (
            self._follow_up(action, request, now_us) if outcome.result == _M.MAV_RESULT_ACCEPTED else []
        )
        for message in follow_up:
            self._send(message)

    def _carry_out(self, action: Action, request: CommandRequest, now_us: int) -> CommandOutcome:
        """Do what ``action`` says; the answer to the command (its follow-up messages come after the ACK)."""
        if isinstance(action, Fly):
            return self._fly(action.command, now_us)
        if isinstance(action, StartOffboard):
            if self.vehicle.mode in (FlightMode.VELOCITY, FlightMode.POSITION):
                return CommandOutcome(_M.MAV_RESULT_ACCEPTED)
            return self._fly(Hover(), now_us)
        if isinstance(action, StartMission):
            # param1 NaN: no first item given, the mission resumes where it is (a start after a pause).
            mission_start = CommandRequest(
                _M.MAV_CMD_MISSION_START,
                (math.nan,) + (0.0,) * 6,
                None,
                request.source_system,
                request.source_component,
            )
            return self._offer(mission_start, now_us, "there is no mission to fly")
        if isinstance(action, Refuse):
            return CommandOutcome(action.result, action.reason)
        if isinstance(action, RequestMessage):
            return self._check_request(action, now_us)
        if isinstance(action, SetInterval):
            if action.message_id == _M.MAVLINK_MSG_ID_HEARTBEAT:
                return CommandOutcome(
                    _M.MAV_RESULT_DENIED, "message interval refused: HEARTBEAT's rate is fixed"
                )
            result = self.streams.set_interval(action.message_id, action.interval_us, now_us)
            if not result.accepted:
                return CommandOutcome(_M.MAV_RESULT_DENIED, f"message interval refused: {result.reason}")
            return CommandOutcome(_M.MAV_RESULT_ACCEPTED, result.reason)
        if isinstance(action, GetInterval):
            return CommandOutcome(_M.MAV_RESULT_ACCEPTED)
        assert isinstance(action, NotMine)
        return self._offer(request, now_us, f"{command_name(request.command)} is not supported")

    def _offer(self, request: CommandRequest, now_us: int, unsupported: str) -> CommandOutcome:
        for service in self.extra_services:
            outcome = service.on_command(request, now_us)
            if outcome is not None:
                return outcome
        return CommandOutcome(_M.MAV_RESULT_UNSUPPORTED, unsupported)

    def _fly(self, command: Command, now_us: int) -> CommandOutcome:
        result = self._commanded(command, now_us)
        if result.accepted:
            return CommandOutcome(_M.MAV_RESULT_ACCEPTED)
        return CommandOutcome(_M.MAV_RESULT_DENIED, result.reason)

    def _commanded(self, command: Command, now_us: int) -> CommandResult:
        """``command`` to the mode machine; the mode it leads to is the operator's intended mode."""
        self._commanding = True
        try:
            result = self.vehicle.fly(command, now_us)
        finally:
            self._commanding = False
        if result.accepted:
            self.mode_report.on_commanded(self.vehicle.mode)
        return result

    def _requested(self, action: RequestMessage, now_us: int) -> list[Message]:
        """The messages a REQUEST_MESSAGE asks for ([] when there is nothing to send yet)."""
        if action.message_id == _M.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = int(action.param2)
            indices = range(1, len(AVAILABLE_MODES) + 1) if index == 0 else [index]
            return [available_modes_message(i) for i in indices]
        builder = self._builders.get(action.message_id)
        message = builder(Moment(self.vehicle, now_us)) if builder is not None else None
        return [message] if message is not None else []

    def _check_request(self, action: RequestMessage, now_us: int) -> CommandOutcome:
        name = message_name(action.message_id)
        if action.message_id == _M.MAVLINK_MSG_ID_AVAILABLE_MODES:
            index = action.param2
            if not (float(index).is_integer() and 0 <= index <= len(AVAILABLE_MODES)):
                return CommandOutcome(
                    _M.MAV_RESULT_DENIED,
                    f"{name}: no mode {index:g} (modes 1-{len(AVAILABLE_MODES)}, 0: all)",
                )
            return CommandOutcome(_M.MAV_RESULT_ACCEPTED)
        if action.message_id not in self._builders:
            return CommandOutcome(_M.MAV_RESULT_DENIED, f"{name} is not a message this vehicle sends")
        if not self._requested(action, now_us):
            return CommandOutcome(_M.MAV_RESULT_TEMPORARILY_REJECTED, f"{name}: nothing to report yet")
        self.counts.messages_requested += 1
        return CommandOutcome(_M.MAV_RESULT_ACCEPTED)

    def _follow_up(self, action: Action, request: CommandRequest, now_us: int) -> list[Message]:
        if isinstance(action, RequestMessage):
            return self._requested(action, now_us)
        if isinstance(action, GetInterval):
            interval = (
                period_us(self.settings.heartbeat_rate_hz)
                if action.message_id == _M.MAVLINK_MSG_ID_HEARTBEAT
                else self.streams.interval_us(action.message_id)
            )
            return [_M.MAVLink_message_interval_message(action.message_id, interval)]
        return []

    def _on_set_mode(self, message: mavlink.MAVLink_set_mode_message, now_us: int) -> None:
        """The legacy SET_MODE (no acknowledgement in MAVLink: a refusal is said in a STATUSTEXT)."""
        if not message.base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.status_text("set mode refused: only custom modes", _M.MAV_SEVERITY_WARNING)
            return
        intent = intent_of_custom_mode(message.custom_mode, 0, self.takeoff_height_m)
        request = CommandRequest(
            _M.MAV_CMD_DO_SET_MODE, (0.0,) * 7, None, message.get_srcSystem(), message.get_srcComponent()
        )
        action: Action = (
            Refuse(_M.MAV_RESULT_DENIED, intent.reason) if isinstance(intent, Unavailable) else intent
        )
        outcome = self._carry_out(action, request, now_us)
        if outcome.reason:
            self.status_text(outcome.reason, _M.MAV_SEVERITY_WARNING)

    # --- setpoints and parameters --------------------------------------------------------------

    def _on_setpoint(self, setpoint: Setpoint, now_us: int) -> None:
        """A setpoint to the mode machine (MAVLink has no acknowledgement for them: a refusal is said in
        a STATUSTEXT, and a limited stream once, when it starts being limited)."""
        self.counts.setpoints += 1
        if setpoint.command is None:
            self.counts.setpoints_refused += 1
            self.status_text(setpoint.refusal, _M.MAV_SEVERITY_WARNING)
            return
        result = self._commanded(setpoint.command, now_us)
        if not result.accepted:
            self.counts.setpoints_refused += 1
            self.status_text(result.reason, _M.MAV_SEVERITY_WARNING)
            return
        limited = bool(setpoint.limited)
        if limited:
            self.counts.setpoints_limited += 1
            if not self._last_setpoint_limited:
                self.status_text(f"setpoint {setpoint.limited}", _M.MAV_SEVERITY_NOTICE)
        self._last_setpoint_limited = limited

    def _reply(self, reply: ParamReply) -> None:
        if reply.changed is not None:
            self._on_parameter(reply.changed)
        for message in reply.messages:
            self._send(message)
        if reply.text:
            self.status_text(reply.text, reply.severity)
