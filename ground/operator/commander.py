"""The operator's commands as standard MAVLink messages, and the bookkeeping of their acknowledgements.

Mode-changing commands are COMMAND_LONG and are answered by a COMMAND_ACK; references (velocity,
position) are SET_POSITION_TARGET_LOCAL_NED, answered by the vehicle's POSITION_TARGET_LOCAL_NED echo
or, when refused, a STATUSTEXT saying why (MAVLink has no acknowledgement for setpoint streams).

Frames: positions are NED metres from the take-off point, heights are above the take-off point
(MAV_CMD_NAV_TAKEOFF's param7 is read as a height above the ground there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.commanding import (
    FORCE_DISARM_MAGIC,
    IGNORE_ACCELERATION,
    IGNORE_POSITION,
    IGNORE_VELOCITY,
    IGNORE_YAW,
    IGNORE_YAW_RATE,
)


@dataclass
class PendingCommand:
    """A COMMAND_LONG sent and not yet acknowledged."""

    command: int
    sent_us: int
    label: str


@dataclass(frozen=True)
class Acknowledgement:
    """A COMMAND_ACK received for a command this station sent."""

    command: int
    label: str
    result: int
    sent_us: int
    received_us: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return (
            mavlink.enums["MAV_RESULT"][self.result].name
            if self.result in mavlink.enums["MAV_RESULT"]
            else str(self.result)
        )


class Commander:
    """Builds the operator's commands for one vehicle and matches the acknowledgements.

    Args:
        target_system, target_component: the vehicle's MAVLink identity.
    """

    def __init__(
        self, target_system: int = 1, target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.pending: dict[int, PendingCommand] = {}
        self.acks: list[Acknowledgement] = []

    def _long(
        self, now_us: int, label: str, command: int, *params: float
    ) -> mavlink.MAVLink_command_long_message:
        p = list(params) + [0.0] * (7 - len(params))
        self.pending[command] = PendingCommand(command, now_us, label)
        return mavlink.MAVLink_command_long_message(self.target_system, self.target_component, command, 0, *p)

    def arm(self, now_us: int) -> mavlink.MAVLink_message:
        return self._long(now_us, "arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def disarm(self, now_us: int, force: bool = False) -> mavlink.MAVLink_message:
        return self._long(
            now_us,
            "kill" if force else "disarm",
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            0.0,
            float(FORCE_DISARM_MAGIC) if force else 0.0,
        )

    def takeoff(self, now_us: int, height_m: float) -> mavlink.MAVLink_message:
        if not (math.isfinite(height_m) and height_m > 0):
            raise ValueError(f"height_m must be a positive number, got {height_m}")
        return self._long(now_us, "take-off", mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, height_m)

    def land(self, now_us: int) -> mavlink.MAVLink_message:
        return self._long(now_us, "land", mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0)

    def hover(self, now_us: int) -> mavlink.MAVLink_message:
        return self._long(now_us, "hover", mavlink.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, math.nan, 0, 0, 0)

    def set_mode(self, now_us: int, mode: FlightMode) -> mavlink.MAVLink_message:
        return self._long(
            now_us,
            f"mode {mode.name}",
            mavlink.MAV_CMD_DO_SET_MODE,
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(int(mode)),
        )

    def velocity(
        self,
        now_us: int,
        velocity_ne_mps: tuple[float, float],
        climb_rate_mps: float = 0.0,
        yaw_rate_radps: float = 0.0,
    ) -> mavlink.MAVLink_message:
        """A velocity reference (world NED, climb up positive) held until the next command."""
        mask = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW
        vn, ve = velocity_ne_mps
        return mavlink.MAVLink_set_position_target_local_ned_message(
            int(now_us // 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            0,
            0,
            0,
            vn,
            ve,
            -climb_rate_mps,
            0,
            0,
            0,
            0,
            yaw_rate_radps,
        )

    def position(
        self, now_us: int, position_ne_m: tuple[float, float], height_m: float, yaw_rad: float | None = None
    ) -> mavlink.MAVLink_message:
        """A position reference: north/east of the take-off point and height above it."""
        mask = (
            IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE | (IGNORE_YAW if yaw_rad is None else 0)
        )
        n, e = position_ne_m
        return mavlink.MAVLink_set_position_target_local_ned_message(
            int(now_us // 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED,
            mask,
            n,
            e,
            -height_m,
            0,
            0,
            0,
            0,
            0,
            0,
            0.0 if yaw_rad is None else yaw_rad,
            0,
        )

    def manual(self, roll: float, pitch: float, yaw: float, thrust: float) -> mavlink.MAVLink_message:
        """MANUAL_CONTROL from normalised sticks: roll, pitch (forward +) and yaw in [-1, 1],
        thrust in [0, 1]."""

        def scale(v: float, low: float) -> int:
            return round(max(low, min(1.0, v)) * 1000)

        return mavlink.MAVLink_manual_control_message(
            self.target_system, scale(pitch, -1.0), scale(roll, -1.0), scale(thrust, 0.0), scale(yaw, -1.0), 0
        )

    def on_ack(self, ack: mavlink.MAVLink_command_ack_message, now_us: int) -> Acknowledgement | None:
        """Match a COMMAND_ACK to the command it answers (None for an ack of nothing we sent)."""
        pending = self.pending.pop(ack.command, None)
        if pending is None:
            return None
        record = Acknowledgement(ack.command, pending.label, ack.result, pending.sent_us, now_us)
        self.acks.append(record)
        return record
