"""The mission service: what the onboard node hands every mission message to and steps each control period.

It joins the transfer protocol (:mod:`onboard.mission.transfer`), the plan's checks
(:mod:`onboard.mission.plan`) and the executor (:mod:`onboard.mission.executor`), and answers the
mission commands:

======================================================  ==============================================
message                                                 what it does
======================================================  ==============================================
MISSION_COUNT, _ITEM_INT, _ITEM, _REQUEST_LIST,         the transfers, both ways
_REQUEST_INT, _REQUEST, _ACK, _CLEAR_ALL
MISSION_SET_CURRENT                                     the current item (answered with MISSION_CURRENT)
COMMAND_LONG / COMMAND_INT MAV_CMD_MISSION_START        start at param1 (the first item; NaN: resume at
                                                        the current one); param2 (the last item) is not
                                                        used: a mission is flown to its end
COMMAND_LONG / COMMAND_INT MAV_CMD_DO_SET_MISSION_CURRENT  the current item (param1)
COMMAND_LONG / COMMAND_INT MAV_CMD_DO_SET_MODE, the     resume the mission (MAVSDK's start_mission for a
PX4 custom mode AUTO (param2 4) sub-mode MISSION        generic autopilot sends this)
(param3 4)
======================================================  ==============================================

The commands are answered with COMMAND_ACK (a refusal's reason in a STATUSTEXT), to their sender;
:meth:`MissionService.command` carries them out without the ACK, for a caller that sends its own.
MISSION_CURRENT (the current item, the number of items, MISSION_STATE, and mission_mode 1 while a
mission is flown, 2 otherwise) goes out at ``current_rate_hz`` and on each change; MISSION_ITEM_REACHED
as each item is reached. While a mission is flown the vehicle reports the modes the mode machine flies
it in (TAKEOFF, POSITION, HOVER, LAND): a mission is not a flight mode of its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from onboard.mission.executor import MissionExecutor, MissionState, StartResult
from onboard.mission.output import MissionOutput, Partner
from onboard.mission.params import MissionParams
from onboard.mission.plan import Planner
from onboard.mission.transfer import TRANSFER_MESSAGES, MissionTransfer
from onboard.mission.vehicle import MissionVehicle
from protocol.conventions import period_us
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink

#: The PX4 custom main mode AUTO and its sub-mode MISSION, as MAVSDK sends them in MAV_CMD_DO_SET_MODE
#: to start a mission on an autopilot that is not ArduPilot (px4_custom_mode.h).
PX4_CUSTOM_MAIN_MODE_AUTO = 4
PX4_CUSTOM_SUB_MODE_AUTO_MISSION = 4
#: MISSION_CURRENT.total when the vehicle holds no mission (MAVLink common.xml).
_NO_MISSION_TOTAL = 65535
#: MISSION_CURRENT.mission_mode: flying the mission, or not.
_IN_MISSION_MODE = 1
_SUSPENDED = 2

CommandMessage = mavlink.MAVLink_command_long_message | mavlink.MAVLink_command_int_message


def is_mission_command(command: int, params: Sequence[float]) -> bool:
    """MAV_CMD ``command`` with ``params`` (param1, param2, ...) is one of the service's: MISSION_START,
    DO_SET_MISSION_CURRENT, or DO_SET_MODE asking for the PX4 custom mode AUTO / MISSION."""
    if command in (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT):
        return True
    return (
        command == mavlink.MAV_CMD_DO_SET_MODE
        and len(params) >= 3
        and math.isfinite(params[0])
        and int(params[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED != 0
        and params[1] == PX4_CUSTOM_MAIN_MODE_AUTO
        and params[2] == PX4_CUSTOM_SUB_MODE_AUTO_MISSION
    )


class MissionService:
    """Missions, uploaded, downloaded and flown.

    Args:
        params: limits, flight and transfer settings.
        origin: the geodetic position of the take-off point, for items in a global frame (None: only
            MAV_FRAME_LOCAL_NED is taken).
        max_speed_mps: the fastest leg [m/s]: the mode machine's approach speed.
        system_id, component_id: the vehicle's MAVLink identity (what a mission message must be for).
    """

    def __init__(
        self,
        params: MissionParams,
        origin: GeodeticOrigin | None,
        max_speed_mps: float,
        system_id: int,
        component_id: int,
    ) -> None:
        self.params = params
        self.transfer = MissionTransfer(params, Planner(params, origin, max_speed_mps))
        self.executor = MissionExecutor(params, max_speed_mps)
        self.system_id = system_id
        self.component_id = component_id
        self._revision = self.transfer.revision
        self._current_period_us = period_us(params.current_rate_hz)
        self._next_current_us: int | None = None
        self._current_sent: tuple[int, int, int] | None = None

    @property
    def flying(self) -> bool:
        """A mission is being flown."""
        return self.executor.active

    def takes(self, message: mavlink.MAVLink_message) -> bool:
        """``message`` is the service's: a mission message or a mission command, for this vehicle."""
        if isinstance(message, (*TRANSFER_MESSAGES, mavlink.MAVLink_mission_set_current_message)):
            return self._for_us(message.target_system, message.target_component)
        if isinstance(message, (mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_int_message)):
            return is_mission_command(message.command, _params(message)) and self._for_us(
                message.target_system, message.target_component
            )
        return False

    def on_message(
        self, message: mavlink.MAVLink_message, now_us: int, vehicle: MissionVehicle
    ) -> MissionOutput:
        """Take a message :meth:`takes`; the replies and status texts."""
        out = MissionOutput()
        if isinstance(message, TRANSFER_MESSAGES):
            out.extend(self.transfer.on_message(message, now_us, flying=self.flying))
            self._load_new_plan()
        elif isinstance(message, mavlink.MAVLink_mission_set_current_message):
            error = self.executor.set_current(int(message.seq))
            if error is not None:
                out.warn(error)
            self._send_current(now_us, out)
        elif isinstance(message, (mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_int_message)):
            self._on_command(message, now_us, vehicle, out)
        return out

    def start(self, vehicle: MissionVehicle, first: int | None = None) -> StartResult:
        """Start the mission at item ``first`` (None: resume at the current item, or from the first
        once complete), or refuse with the reason (for whoever answers a start request of its own,
        e.g. a standard mode asking for MISSION)."""
        return self.executor.start(self.executor.resume_item() if first is None else first, vehicle)

    def operator_command(self) -> MissionOutput:
        """The operator's command was carried out: a mission being flown is paused (a takeover)."""
        return self.executor.interrupt("the operator took over")

    def step(self, now_us: int, vehicle: MissionVehicle) -> MissionOutput:
        """One control period: the transfer's retries and timeouts, the executor, MISSION_CURRENT."""
        out = self.transfer.step(now_us)
        out.extend(self.executor.step(now_us, vehicle))
        current = self._current()
        if current != self._current_sent or self._next_current_us is None or now_us >= self._next_current_us:
            self._send_current(now_us, out)
        return out

    # --- commands -------------------------------------------------------------------------------

    def _on_command(
        self, message: CommandMessage, now_us: int, vehicle: MissionVehicle, out: MissionOutput
    ) -> None:
        result, follow_up = self.carry_out(message.command, _params(message), vehicle, now_us)
        assert result is not None, "taken as a mission command"
        self._ack(message, result, out)
        out.extend(follow_up)

    def carry_out(
        self, command: int, params: Sequence[float], vehicle: MissionVehicle, now_us: int
    ) -> tuple[StartResult | None, MissionOutput]:
        """:meth:`command`, and what follows its COMMAND_ACK: the started or resumed mission said, and
        MISSION_CURRENT as it now is (None and nothing when it is not a mission command)."""
        result = self.command(command, params, vehicle)
        out = MissionOutput()
        if result is None:
            return None, out
        if result.accepted and command != mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            out.say(result.reason)
        self._send_current(now_us, out)
        return result, out

    def command(self, command: int, params: Sequence[float], vehicle: MissionVehicle) -> StartResult | None:
        """Carry out mission command ``command`` with ``params`` (param1, param2, ...): its answer, None
        when it is not a mission command (:func:`is_mission_command`). For whoever answers a command
        with its own COMMAND_ACK; :meth:`on_message` answers COMMAND_LONG and COMMAND_INT itself."""
        if not is_mission_command(command, params):
            return None
        first = params[0] if params else math.nan
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            whole = math.isfinite(first) and first == int(first)
            error = (
                self.executor.set_current(int(first))
                if whole
                else f"mission item {first} cannot be made current"
            )
            return StartResult(error is None, error or f"mission item {int(first)} is current")
        if command == mavlink.MAV_CMD_MISSION_START and not math.isnan(first):
            if not (math.isfinite(first) and first == int(first)):
                return StartResult(False, f"mission start refused: first item {first}")
            return self.start(vehicle, int(first))
        return self.start(vehicle)  # MISSION_START without a first item, or the mode AUTO / MISSION: resume

    def _ack(self, message: CommandMessage, result: StartResult, out: MissionOutput) -> None:
        partner = Partner.of(message)
        code = mavlink.MAV_RESULT_ACCEPTED if result.accepted else mavlink.MAV_RESULT_DENIED
        out.send(
            mavlink.MAVLink_command_ack_message(
                message.command, code, 0, 0, partner.system, partner.component
            )
        )
        if not result.accepted:
            out.warn(result.reason)

    # --- helpers --------------------------------------------------------------------------------

    def _for_us(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.system_id) and target_component in (0, self.component_id)

    def _load_new_plan(self) -> None:
        if self.transfer.revision != self._revision:
            self._revision = self.transfer.revision
            self.executor.load(self.transfer.plan)

    def _current(self) -> tuple[int, int, int]:
        executor = self.executor
        total = len(executor.plan) if len(executor.plan) else _NO_MISSION_TOTAL
        return executor.current, total, int(executor.state)

    def _send_current(self, now_us: int, out: MissionOutput) -> None:
        seq, total, state = current = self._current()
        mode = _IN_MISSION_MODE if state == MissionState.ACTIVE else _SUSPENDED
        out.send(mavlink.MAVLink_mission_current_message(seq, total, state, mode))
        self._current_sent = current
        self._next_current_us = now_us + self._current_period_us


def _params(message: CommandMessage) -> tuple[float, ...]:
    """param1 to param4 of a COMMAND_LONG or COMMAND_INT (the mission commands use no more)."""
    return (message.param1, message.param2, message.param3, message.param4)
