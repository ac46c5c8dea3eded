"""Flight modes on the wire: the HEARTBEAT's custom mode (ofnav's mode and the PX4 mode a PX4-speaking
client reads in it), what each mode request asks for, and the standard flight-modes messages."""

from __future__ import annotations

import struct

import pytest

from onboard.mavlink.modes import (
    AVAILABLE_MODES,
    Fly,
    ModeReport,
    StartMission,
    StartOffboard,
    Unavailable,
    available_modes_message,
    intent_of_custom_mode,
    intent_of_set_mode_params,
    intent_of_standard_mode,
)
from onboard.modes.commands import EmergencyLand, Hover, Land, SetMode, Takeoff
from onboard.modes.events import ModeEvent, ModeEventKind
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import (
    MISSION_PX4_MODE,
    PX4_MODE_OF,
    Px4AutoMode,
    Px4MainMode,
    Px4Mode,
    custom_mode,
    flight_mode_of,
    px4_mode_of,
    written_flight_mode,
)

TKO = 1.5
CUSTOM = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def px4_main_sub(value: int) -> tuple[int, int]:
    """The PX4 main and sub mode as MAVSDK reads them (``px4_custom_mode``: reserved 16 bits, then main,
    then sub), decoded independently of the module under test."""
    _reserved, main, sub = struct.unpack("<HBB", struct.pack("<I", value))
    return main, sub


@pytest.mark.parametrize("mode", list(FlightMode))
def test_each_mode_is_written_with_its_px4_mode_above_and_itself_in_bits_8_to_15(mode: FlightMode) -> None:
    value = custom_mode(mode)
    expected = PX4_MODE_OF[mode]
    assert px4_main_sub(value) == (expected.main, expected.sub)
    assert (value >> 8) & 0xFF == int(mode) and value & 0xFF == 0
    assert flight_mode_of(value) is mode and written_flight_mode(value) is mode
    # Exact in a float32, so that a client can send it back as DO_SET_MODE's param2.
    assert struct.unpack("<f", struct.pack("<f", float(value)))[0] == value


def test_mavsdk_reads_offboard_while_setpoints_are_flown_and_hold_in_hover() -> None:
    # MAVSDK's offboard plugin stops its setpoints when the HEARTBEAT does not say OFFBOARD (main 6).
    assert px4_main_sub(custom_mode(FlightMode.VELOCITY)) == (6, 0)
    assert px4_main_sub(custom_mode(FlightMode.POSITION)) == (6, 0)
    assert px4_main_sub(custom_mode(FlightMode.HOVER)) == (4, 3)  # AUTO / LOITER: MAVSDK's Hold
    assert px4_main_sub(custom_mode(FlightMode.TAKEOFF)) == (4, 2)
    assert px4_main_sub(custom_mode(FlightMode.LAND)) == (4, 6)
    assert px4_main_sub(custom_mode(FlightMode.MANUAL)) == (7, 0)  # STABILIZED


def test_a_mission_is_position_reported_as_auto_mission() -> None:
    value = custom_mode(FlightMode.POSITION, MISSION_PX4_MODE)
    assert px4_main_sub(value) == (4, 4)
    assert written_flight_mode(value) is FlightMode.POSITION


@pytest.mark.parametrize(
    "value",
    [
        0,  # no PX4 main mode: not written by this layout
        3,  # a small number (the layout before it: a bare FlightMode)
        (4 << 16) | (3 << 24) | 0x01,  # a low byte
        (4 << 16) | (3 << 24) | (99 << 8),  # no such flight mode
    ],
)
def test_values_the_layout_never_writes_hold_no_flight_mode(value: int) -> None:
    assert flight_mode_of(value) is None
    assert written_flight_mode(value) is None


def test_a_px4_clients_own_full_custom_mode_is_not_taken_for_an_ofnav_mode() -> None:
    px4_loiter = (4 << 16) | (3 << 24)  # bits 8-15 zero: DISARMED's index, but DISARMED is AUTO/READY
    assert written_flight_mode(px4_loiter) is None
    assert px4_mode_of(px4_loiter) == Px4Mode(Px4MainMode.AUTO, Px4AutoMode.LOITER)
    assert intent_of_custom_mode(px4_loiter, 0, TKO) == Fly(Hover())


def test_px4_mode_names() -> None:
    assert Px4Mode(4, 3).name == "AUTO/LOITER"
    assert Px4Mode(6).name == "OFFBOARD"
    assert Px4Mode(42, 1).name == "42/1"


@pytest.mark.parametrize(
    ("main", "sub", "intent"),
    [
        (4, 3, Fly(Hover())),  # MAVSDK hold(), offboard stop()
        (3, 0, Fly(Hover())),  # POSCTL
        (4, 2, Fly(Takeoff(TKO))),
        (4, 6, Fly(Land())),
        (4, 4, StartMission()),
        (6, 0, StartOffboard()),  # MAVSDK offboard start()
        (7, 0, Fly(SetMode(FlightMode.MANUAL))),  # STABILIZED; also ofnav's ground's MANUAL (7)
        (1, 0, Fly(SetMode(FlightMode.MANUAL))),
        (8, 0, Fly(EmergencyLand())),  # ofnav's ground's EMERGENCY_LAND (8)
    ],
)
def test_set_mode_reads_what_mavsdk_and_ofnavs_ground_send(main: int, sub: int, intent: object) -> None:
    assert intent_of_set_mode_params(CUSTOM, float(main), float(sub), TKO) == intent


@pytest.mark.parametrize(("main", "sub"), [(2, 0), (5, 0), (4, 5), (4, 1), (4, 0), (0, 0), (9, 0)])
def test_modes_ofnav_does_not_have_are_unavailable_with_their_name(main: int, sub: int) -> None:
    intent = intent_of_set_mode_params(CUSTOM, float(main), float(sub), TKO)
    assert isinstance(intent, Unavailable)
    assert Px4Mode(main, sub).name in intent.reason


@pytest.mark.parametrize(
    ("mode", "intent"),
    [
        (FlightMode.HOVER, Fly(Hover())),
        (FlightMode.LAND, Fly(Land())),
        (FlightMode.EMERGENCY_LAND, Fly(EmergencyLand())),
        (FlightMode.TAKEOFF, Fly(Takeoff(TKO))),
        (FlightMode.MANUAL, Fly(SetMode(FlightMode.MANUAL))),
        (FlightMode.VELOCITY, StartOffboard()),
        (FlightMode.DISARMED, Fly(SetMode(FlightMode.DISARMED))),  # the mode machine refuses it by name
    ],
)
def test_the_vehicles_own_custom_mode_sent_back_asks_for_that_mode(mode: FlightMode, intent: object) -> None:
    assert intent_of_set_mode_params(CUSTOM, float(custom_mode(mode)), 0.0, TKO) == intent
    assert intent_of_custom_mode(custom_mode(mode), 0, TKO) == intent  # SET_MODE's uint32


@pytest.mark.parametrize(
    ("param1", "param2", "param3", "words"),
    [
        (0.0, 4.0, 3.0, "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED"),
        (CUSTOM, 4.5, 3.0, "whole numbers"),
        (CUSTOM, float("nan"), 0.0, "whole numbers"),
        (CUSTOM, float(0x12345678), 0.0, "0x12345678"),
    ],
)
def test_bad_set_mode_requests_say_what_is_wrong(
    param1: float, param2: float, param3: float, words: str
) -> None:
    intent = intent_of_set_mode_params(param1, param2, param3, TKO)
    assert isinstance(intent, Unavailable) and words in intent.reason


@pytest.mark.parametrize(
    ("standard", "intent"),
    [
        (mavlink.MAV_STANDARD_MODE_POSITION_HOLD, Fly(Hover())),
        (mavlink.MAV_STANDARD_MODE_TAKEOFF, Fly(Takeoff(TKO))),
        (mavlink.MAV_STANDARD_MODE_LAND, Fly(Land())),
        (mavlink.MAV_STANDARD_MODE_MISSION, StartMission()),
    ],
)
def test_standard_modes(standard: int, intent: object) -> None:
    assert intent_of_standard_mode(float(standard), TKO) == intent


@pytest.mark.parametrize(
    "standard",
    [
        mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY,
        mavlink.MAV_STANDARD_MODE_ORBIT,
        mavlink.MAV_STANDARD_MODE_NON_STANDARD,
    ],
)
def test_standard_modes_ofnav_lacks_are_unavailable(standard: int) -> None:
    intent = intent_of_standard_mode(float(standard), TKO)
    assert isinstance(intent, Unavailable)
    assert mavlink.enums["MAV_STANDARD_MODE"][standard].name in intent.reason


def test_available_modes_lists_every_mode_once_with_the_heartbeats_custom_mode() -> None:
    assert sorted(entry.mode for entry in AVAILABLE_MODES) == sorted(FlightMode)
    messages = [available_modes_message(i) for i in range(1, len(AVAILABLE_MODES) + 1)]
    for i, message in enumerate(messages, start=1):
        assert message.number_modes == len(FlightMode) and message.mode_index == i
        mode = written_flight_mode(message.custom_mode)
        assert mode is not None
        standard = message.standard_mode != mavlink.MAV_STANDARD_MODE_NON_STANDARD
        # A standard mode's name is the ground station's to give; the others are named.
        assert message.mode_name == ("" if standard else mode.name)
    by_mode = {written_flight_mode(m.custom_mode): m for m in messages}
    assert by_mode[FlightMode.TAKEOFF].standard_mode == mavlink.MAV_STANDARD_MODE_TAKEOFF
    assert by_mode[FlightMode.LAND].standard_mode == mavlink.MAV_STANDARD_MODE_LAND
    assert by_mode[FlightMode.HOVER].standard_mode == mavlink.MAV_STANDARD_MODE_POSITION_HOLD
    not_selectable = {
        mode for mode, m in by_mode.items() if m.properties & mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE
    }
    assert not_selectable == {FlightMode.DISARMED, FlightMode.IDLE, FlightMode.VELOCITY, FlightMode.POSITION}


def event(kind: ModeEventKind, mode: FlightMode, previous: FlightMode) -> ModeEvent:
    return ModeEvent(kind, 0, mode, previous)


def test_current_mode_keeps_the_intended_mode_through_a_failsafe() -> None:
    report = ModeReport()
    assert report.message(FlightMode.DISARMED, custom_mode(FlightMode.DISARMED)).intended_custom_mode == 0
    report.on_event(event(ModeEventKind.COMMANDED, FlightMode.HOVER, FlightMode.VELOCITY))
    report.on_event(event(ModeEventKind.LINK_LOST, FlightMode.EMERGENCY_LAND, FlightMode.HOVER))
    report.on_event(event(ModeEventKind.LINK_RESTORED, FlightMode.EMERGENCY_LAND, FlightMode.EMERGENCY_LAND))
    message = report.message(FlightMode.EMERGENCY_LAND, custom_mode(FlightMode.EMERGENCY_LAND))
    assert message.custom_mode == custom_mode(FlightMode.EMERGENCY_LAND)
    assert message.intended_custom_mode == custom_mode(FlightMode.HOVER)
    assert message.standard_mode == mavlink.MAV_STANDARD_MODE_NON_STANDARD
    report.on_event(event(ModeEventKind.TOUCHDOWN, FlightMode.DISARMED, FlightMode.EMERGENCY_LAND))
    assert report.intended is FlightMode.DISARMED
