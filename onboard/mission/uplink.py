"""The mission service as one of the vehicle's MAVLink services.

:class:`onboard.mavlink.services.MavlinkServices` offers every uplink message and every command it
does not take itself to the services added beside it (:class:`onboard.mavlink.services.UplinkService`);
:class:`MissionUplink` is the missions' one. The transfers and MISSION_SET_CURRENT come as messages;
MISSION_START, DO_SET_MISSION_CURRENT and the mode requests that start a mission (DO_SET_MODE with
PX4's AUTO / MISSION, DO_SET_STANDARD_MODE MISSION) come as commands, which the MAVLink services
acknowledge themselves. The mission is stepped at every stream tick, the control rate: a command the
executor gives is in the mode machine for its next control step.
"""

from __future__ import annotations

from collections.abc import Callable

from onboard.mavlink.commands import CommandRequest
from onboard.mavlink.identity import MISSION_CAPABILITIES
from onboard.mavlink.services import CommandOutcome
from onboard.mission.output import MissionOutput
from onboard.mission.service import MissionService
from onboard.mission.vehicle import MissionVehicle
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import MISSION_PX4_MODE, Px4Mode

_COMMANDS = (mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_int_message)


class MissionUplink:
    """Missions over the vehicle's MAVLink services.

    Args:
        missions: the mission service.
        vehicle: the vehicle as the executor flies it, at a time [us] (the mode machine at its inputs).
        send: sends a message on the radio.
        say: sends a STATUSTEXT (text, MAV_SEVERITY).
    """

    capabilities = MISSION_CAPABILITIES

    def __init__(
        self,
        missions: MissionService,
        vehicle: Callable[[int], MissionVehicle],
        send: Callable[[mavlink.MAVLink_message], None],
        say: Callable[[str, int], None],
    ) -> None:
        self.missions = missions
        self._vehicle = vehicle
        self._send = send
        self._say = say

    def on_message(self, message: mavlink.MAVLink_message, now_us: int) -> bool:
        # Commands come through on_command, acknowledged by the MAVLink services.
        if isinstance(message, _COMMANDS) or not self.missions.takes(message):
            return False
        self.emit(self.missions.on_message(message, now_us, self._vehicle(now_us)))
        return True

    def on_command(self, request: CommandRequest, now_us: int) -> CommandOutcome | None:
        result, follow_up = self.missions.carry_out(
            request.command, request.params, self._vehicle(now_us), now_us
        )
        if result is None:
            return None
        # Before the services' COMMAND_ACK: MISSION_CURRENT is a stream, not the answer.
        self.emit(follow_up)
        if result.accepted:
            return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED)
        return CommandOutcome(mavlink.MAV_RESULT_DENIED, result.reason)

    def step(self, now_us: int) -> None:
        self.emit(self.missions.step(now_us, self._vehicle(now_us)))

    def reported_mode(self, mode: FlightMode) -> Px4Mode | None:
        """A mission flown in POSITION shows as PX4's AUTO / MISSION (what MAVSDK's mission plugin
        waits for); its take-off, hover and landing as those modes are."""
        if self.missions.flying and mode is FlightMode.POSITION:
            return MISSION_PX4_MODE
        return None

    def operator_took_over(self) -> None:
        """The operator's command was carried out: a mission being flown is paused."""
        self.emit(self.missions.operator_command())

    def emit(self, out: MissionOutput) -> None:
        for message in out.messages:
            self._send(message)
        for text in out.texts:
            self._say(text.text, text.severity)
