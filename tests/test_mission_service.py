"""The mission service as the onboard node uses it: which messages are its, the mission commands and
their COMMAND_ACK to the sender (MISSION_START, DO_SET_MISSION_CURRENT, MAVSDK's AUTO/MISSION mode),
MISSION_SET_CURRENT, MISSION_CURRENT at its rate and on each change, and the operator's takeover."""

from __future__ import annotations

import math

import pytest

from onboard.mission.executor import MissionState
from onboard.mission.output import MissionOutput
from onboard.mission.params import MissionParams
from onboard.mission.service import MissionService
from onboard.modes.commands import Arm, Takeoff
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from tests.mission_fakes import DT_US, FakeVehicle

VEHICLE_ID = (1, mavlink.MAV_COMP_ID_AUTOPILOT1)
GCS = (255, 190)
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
PARAMS = MissionParams()


def from_(sender: tuple[int, int], message: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    message._header = mavlink.MAVLink_header(message.id, srcSystem=sender[0], srcComponent=sender[1])
    return message


def local_item(
    seq: int, command: int, north_m: float, height_m: float
) -> mavlink.MAVLink_mission_item_int_message:
    return mavlink.MAVLink_mission_item_int_message(
        *VEHICLE_ID, seq, mavlink.MAV_FRAME_LOCAL_NED, command, int(seq == 0), 1,
        0.0, 0.0, 0.0, math.nan, round(north_m * 1e4), 0, -height_m, MISSION,
    )  # fmt: skip


MISSION_ITEMS = [
    local_item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 1.5),
    local_item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 1.5),
]


class Node:
    """The service as the node drives it: messages in, a step each control period, the fake vehicle."""

    def __init__(self) -> None:
        origin = GeodeticOrigin(35.6275, 140.104, 40.0)
        self.service = MissionService(PARAMS, origin, 1.0, *VEHICLE_ID)
        self.vehicle = FakeVehicle()

    def hear(self, message: mavlink.MAVLink_message, sender: tuple[int, int] = GCS) -> MissionOutput:
        message = from_(sender, message)
        assert self.service.takes(message)
        return self.service.on_message(message, self.vehicle.now_us, self.vehicle)

    def step(self) -> MissionOutput:
        out = self.service.step(self.vehicle.now_us, self.vehicle)
        self.vehicle.physics()
        return out

    def upload(self) -> None:
        out = self.hear(mavlink.MAVLink_mission_count_message(*VEHICLE_ID, len(MISSION_ITEMS), MISSION))
        while out.messages and isinstance(out.messages[0], mavlink.MAVLink_mission_request_int_message):
            out = self.hear(MISSION_ITEMS[out.messages[0].seq])
        assert isinstance(out.messages[0], mavlink.MAVLink_mission_ack_message)
        assert out.messages[0].type == mavlink.MAV_MISSION_ACCEPTED


def command(number: int, *params: float, kind: str = "long") -> mavlink.MAVLink_message:
    p = [*params, *[0.0] * (7 - len(params))]
    if kind == "long":
        return mavlink.MAVLink_command_long_message(*VEHICLE_ID, number, 0, *p)
    return mavlink.MAVLink_command_int_message(
        *VEHICLE_ID, mavlink.MAV_FRAME_MISSION, number, 0, 0, p[0], p[1], p[2], p[3], 0, 0, p[6]
    )


def acks(out: MissionOutput) -> list[mavlink.MAVLink_command_ack_message]:
    return [m for m in out.messages if isinstance(m, mavlink.MAVLink_command_ack_message)]


def currents(out: MissionOutput) -> list[mavlink.MAVLink_mission_current_message]:
    return [m for m in out.messages if isinstance(m, mavlink.MAVLink_mission_current_message)]


def test_the_service_takes_mission_messages_and_commands_for_this_vehicle_only() -> None:
    service = Node().service
    assert service.takes(mavlink.MAVLink_mission_count_message(1, 1, 3, MISSION))
    assert service.takes(mavlink.MAVLink_mission_request_list_message(0, 0, MISSION))  # broadcast
    assert service.takes(mavlink.MAVLink_mission_set_current_message(1, 0, 2))
    assert not service.takes(mavlink.MAVLink_mission_count_message(2, 1, 3, MISSION))  # another vehicle
    assert not service.takes(mavlink.MAVLink_mission_count_message(1, 154, 3, MISSION))  # a gimbal's
    assert service.takes(command(mavlink.MAV_CMD_MISSION_START))
    assert service.takes(command(mavlink.MAV_CMD_MISSION_START, kind="int"))
    assert service.takes(command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0))
    # MAVSDK's start_mission: DO_SET_MODE with the PX4 custom mode AUTO (4) / MISSION (4).
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert service.takes(command(mavlink.MAV_CMD_DO_SET_MODE, flags, 4.0, 4.0))
    # ofnav's own DO_SET_MODE VELOCITY (custom mode 4, no sub-mode) is not a mission's.
    assert not service.takes(command(mavlink.MAV_CMD_DO_SET_MODE, flags, 4.0, 0.0))
    assert not service.takes(command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5))
    assert not service.takes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))


@pytest.mark.parametrize("kind", ["long", "int"])
def test_mission_start_is_acknowledged_to_its_sender_and_flies_the_mission(kind: str) -> None:
    node = Node()
    node.upload()
    assert node.vehicle.operator(Arm()).accepted
    out = node.hear(command(mavlink.MAV_CMD_MISSION_START, 0.0, 0.0, kind=kind), sender=(245, 200))
    (ack,) = acks(out)
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_RESULT_ACCEPTED)
    assert (ack.target_system, ack.target_component) == (245, 200)
    assert [t.text for t in out.texts] == ["mission started at item 0"]
    (current,) = currents(out)
    assert (current.seq, current.total, current.mission_state, current.mission_mode) == (
        0, 2, mavlink.MISSION_STATE_ACTIVE, 1
    )  # fmt: skip
    assert node.service.flying
    node.step()
    assert node.vehicle.mode is FlightMode.TAKEOFF


def test_the_commands_answer_whoever_sends_its_own_ack() -> None:
    node = Node()
    node.upload()
    service, vehicle = node.service, node.vehicle
    assert service.command(mavlink.MAV_CMD_NAV_LAND, (0.0,), vehicle) is None
    denied = service.command(mavlink.MAV_CMD_MISSION_START, (0.0, 0.0), vehicle)
    assert denied is not None and (denied.accepted, denied.reason) == (
        False, "mission start refused: disarmed, arm first"
    )  # fmt: skip
    current = service.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (1.0,), vehicle)
    assert current is not None and current.accepted and service.executor.current == 1
    vehicle.operator(Arm())
    flags = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    # A start at item 1 on the ground is refused: the mission mode resumes at the current item.
    resumed = service.command(mavlink.MAV_CMD_DO_SET_MODE, (flags, 4.0, 4.0), vehicle)
    assert resumed is not None and "item 1 is not a take-off" in resumed.reason
    started = service.command(mavlink.MAV_CMD_MISSION_START, (0.0, 0.0), vehicle)
    assert started is not None and started.accepted and service.flying


def test_a_refused_start_is_denied_with_its_reason() -> None:
    node = Node()
    node.upload()
    out = node.hear(command(mavlink.MAV_CMD_MISSION_START))
    (ack,) = acks(out)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert [t.text for t in out.texts] == ["mission start refused: disarmed, arm first"]
    assert [t.severity for t in out.texts] == [mavlink.MAV_SEVERITY_WARNING]
    out = node.hear(command(mavlink.MAV_CMD_MISSION_START, 2.5))
    assert acks(out)[0].result == mavlink.MAV_RESULT_DENIED and "first item 2.5" in out.texts[0].text


def test_mavsdk_s_mission_mode_resumes_at_the_current_item() -> None:
    node = Node()
    node.upload()
    node.vehicle.operator(Arm())
    node.vehicle.operator(Takeoff(1.5))
    for _ in range(500):
        node.vehicle.physics()
    assert node.vehicle.mode is FlightMode.HOVER
    node.hear(mavlink.MAVLink_mission_set_current_message(*VEHICLE_ID, 1))
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    out = node.hear(command(mavlink.MAV_CMD_DO_SET_MODE, flags, 4.0, 4.0))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert out.texts[0].text == "mission started at item 1"


def test_set_current_is_answered_with_mission_current() -> None:
    node = Node()
    node.upload()
    out = node.hear(mavlink.MAVLink_mission_set_current_message(*VEHICLE_ID, 1))
    (current,) = currents(out)
    assert (current.seq, current.mission_state) == (1, mavlink.MISSION_STATE_NOT_STARTED)
    out = node.hear(mavlink.MAVLink_mission_set_current_message(*VEHICLE_ID, 5))
    (current,) = currents(out)
    assert current.seq == 1 and "item 5 cannot be made current" in out.texts[0].text
    out = node.hear(command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 0.0))
    assert acks(out)[0].result == mavlink.MAV_RESULT_ACCEPTED and currents(out)[0].seq == 0
    out = node.hear(command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 9.0))
    assert acks(out)[0].result == mavlink.MAV_RESULT_DENIED


def test_mission_current_goes_out_at_its_rate_and_on_each_change() -> None:
    node = Node()
    sent: list[tuple[int, mavlink.MAVLink_mission_current_message]] = []
    for _ in range(round(2.5e6 / DT_US)):
        now = node.vehicle.now_us
        sent += [(now, m) for m in currents(node.step())]
    assert [t for t, _ in sent] == [0, 1_000_000, 2_000_000]
    # No mission: total UINT16_MAX (MAVLink's "no mission"), state NO_MISSION.
    assert {(m.total, m.mission_state) for _, m in sent} == {(65535, mavlink.MISSION_STATE_NO_MISSION)}
    node.upload()
    changed = currents(node.step())
    assert [(m.total, m.mission_state) for m in changed] == [(2, mavlink.MISSION_STATE_NOT_STARTED)]
    assert currents(node.step()) == []


def test_an_operator_command_pauses_a_mission_being_flown() -> None:
    node = Node()
    node.upload()
    node.vehicle.operator(Arm())
    node.hear(command(mavlink.MAV_CMD_MISSION_START))
    node.step()
    out = node.service.operator_command()
    assert [t.text for t in out.texts] == ["mission paused at item 0: the operator took over"]
    assert node.service.executor.state is MissionState.PAUSED and not node.service.flying
    assert currents(node.step())[0].mission_state == mavlink.MISSION_STATE_PAUSED
    assert node.service.operator_command().texts == []  # nothing to pause


def test_uploads_are_denied_while_a_mission_is_flown() -> None:
    node = Node()
    node.upload()
    node.vehicle.operator(Arm())
    node.hear(command(mavlink.MAV_CMD_MISSION_START))
    out = node.hear(mavlink.MAVLink_mission_count_message(*VEHICLE_ID, 1, MISSION))
    ack = out.messages[0]
    assert isinstance(ack, mavlink.MAVLink_mission_ack_message) and ack.type == mavlink.MAV_MISSION_DENIED
