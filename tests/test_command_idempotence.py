"""Commands are idempotent: a copy re-sent for a lost COMMAND_ACK is answered again, not carried out
again (onboard.mavlink.repeats), and the ground's operator core re-sends what is not acknowledged and
reports each command's fate. The last test flies through a lossy radio (40 % each way, seeded)."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import replace

import pytest

from ground.operator.command_log import CommandLog
from ground.operator.operator import OperatorConfig
from ofnav.flight import Flight
from onboard.mavlink.commands import CommandRequest
from onboard.mavlink.repeats import REPEAT_WINDOW_US, Answer, RepeatFilter
from onboard.modes.events import ModeEventKind
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.ground_status import CommandFate, GroundStatus
from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.link_requests import LinkDirection, LinkRequest
from protocol.runtime.operator_requests import Arm, Land, OperatorCommand, Takeoff
from tests.test_ground_process import Rig
from tests.test_mavlink_services_flight import NAN, RadioClient, S, quiet_scenario

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
LAND = mavlink.MAV_CMD_NAV_LAND
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
SOURCE = (245, 190)
PARAMS = (0.0, 0.0, 0.0, NAN, 0.0, 0.0, 2.0)
OK = Answer(ACCEPTED)


# --- the filter ------------------------------------------------------------------------------------


def request(
    command: int = TAKEOFF,
    params: tuple[float, ...] = PARAMS,
    confirmation: int | None = 0,
    frame: int | None = None,
    source: tuple[int, int] = SOURCE,
) -> CommandRequest:
    """A COMMAND_LONG (``frame`` None) or a COMMAND_INT (``confirmation`` None) as the vehicle reads it."""
    p1, p2, p3, p4, p5, p6, p7 = (*params, *(0.0,) * 7)[:7]
    return CommandRequest(command, (p1, p2, p3, p4, p5, p6, p7), frame, source[0], source[1], confirmation)


def test_a_copy_of_a_command_long_gets_the_first_answer() -> None:
    memory = RepeatFilter()
    assert memory.repeat_of(request(), 0) is None
    memory.remember(request(), OK, 0)
    # NaN parameters (defaults) are the same parameters in the copy.
    assert memory.repeat_of(request(confirmation=1), 700_000) == OK
    assert memory.repeat_of(request(confirmation=2), 1_400_000) == OK
    # A copy overtaken by a later one (jitter) is a copy too.
    assert memory.repeat_of(request(confirmation=1), 1_450_000) == OK


def test_confirmation_zero_is_always_a_new_command() -> None:
    memory = RepeatFilter()
    memory.remember(request(), OK, 0)
    assert memory.repeat_of(request(confirmation=0), 1) is None


def test_other_parameters_another_sender_or_another_command_are_new() -> None:
    memory = RepeatFilter()
    memory.remember(request(), OK, 0)
    assert memory.repeat_of(request(params=(*PARAMS[:6], 3.0), confirmation=1), 10) is None
    assert memory.repeat_of(request(source=(245, 191), confirmation=1), 10) is None
    assert memory.repeat_of(request(source=(1, 190), confirmation=1), 10) is None
    assert memory.repeat_of(request(LAND, confirmation=1), 10) is None
    # A COMMAND_INT is not a copy of a COMMAND_LONG.
    assert memory.repeat_of(request(confirmation=None, frame=mavlink.MAV_FRAME_GLOBAL), 10) is None


def test_the_window_runs_from_the_last_copy() -> None:
    memory = RepeatFilter()
    memory.remember(request(), OK, 0)
    # QGroundControl's copies, 3 s apart: each within the window of the one before.
    for k in range(1, 4):
        assert memory.repeat_of(request(confirmation=k), k * 3_000_000) == OK
    last = 9_000_000
    assert memory.repeat_of(request(confirmation=4), last + REPEAT_WINDOW_US + 1) is None
    assert len(memory) == 0  # forgotten once out of the window


def test_an_identical_command_int_within_the_window_is_a_copy() -> None:
    memory = RepeatFilter()
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    params = (-1.0, 0.0, 0.0, NAN, 47.39, 8.54, 2.0)
    reposition = request(mavlink.MAV_CMD_DO_REPOSITION, params, None, frame)
    memory.remember(reposition, OK, 0)
    assert memory.repeat_of(reposition, 500_000) == OK
    other_frame = request(mavlink.MAV_CMD_DO_REPOSITION, params, None, mavlink.MAV_FRAME_GLOBAL)
    assert memory.repeat_of(other_frame, 500_001) is None
    assert memory.repeat_of(reposition, 500_000 + REPEAT_WINDOW_US + 1) is None


def test_the_memory_is_bounded() -> None:
    memory = RepeatFilter(capacity=4)
    for command in range(10):
        memory.remember(request(command), OK, 0)
    assert len(memory) == 4
    assert memory.repeat_of(request(0, confirmation=1), 1) is None  # the oldest went first
    assert memory.repeat_of(request(9, confirmation=1), 1) == OK


@pytest.mark.parametrize(("window_us", "capacity"), [(0, 4), (-1, 4), (10, 0)])
def test_a_bad_setting_is_refused_by_name(window_us: int, capacity: int) -> None:
    with pytest.raises(ValueError, match=r"window_us|capacity"):
        RepeatFilter(window_us, capacity)


# --- the vehicle, with a stock client on the radio -------------------------------------------------


def send_long(client: RadioClient, command: int, params: tuple[float, ...], confirmation: int) -> int:
    return client.send(mavlink.MAVLink_command_long_message(1, 1, command, confirmation, *params))


def acks_since(client: RadioClient, since_us: int, command: int) -> list[int]:
    return [
        a.result for a in client.of(mavlink.MAVLink_command_ack_message, since_us) if a.command == command
    ]


def events_of(flight: Flight, kind: ModeEventKind) -> int:
    return sum(1 for e in flight.mode_events if e.kind is kind)


def test_a_take_off_sent_again_is_acknowledged_again_and_flown_once() -> None:
    flight = Flight(quiet_scenario(12.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    arm = (1.0, 0, 0, 0, 0, 0, 0)
    takeoff = (0, 0, 0, NAN, NAN, NAN, 1.0)
    for confirmation in (0, 1, 2):
        sent = send_long(client, ARM, arm, confirmation)
        client.run(0.1)
        assert acks_since(client, sent, ARM) == [ACCEPTED]
    sent = send_long(client, TAKEOFF, takeoff, 0)
    client.run(0.3)
    assert acks_since(client, sent, TAKEOFF) == [ACCEPTED]
    # Without the memory, this copy would be refused: the vehicle is already climbing.
    sent = send_long(client, TAKEOFF, takeoff, 1)
    client.run(0.3)
    assert acks_since(client, sent, TAKEOFF) == [ACCEPTED]
    assert not [t for t in client.texts(sent) if "refused" in t]
    counts = flight.onboard.mavlink.counts
    assert (counts.commands, counts.commands_repeated, counts.commands_refused) == (5, 3, 0)
    assert events_of(flight, ModeEventKind.ARMED) == 1
    assert events_of(flight, ModeEventKind.TAKEOFF_STARTED) == 1
    # A new take-off (confirmation 0) is a new command: carried out, and refused in the air.
    sent = send_long(client, TAKEOFF, takeoff, 0)
    client.run(0.3)
    assert acks_since(client, sent, TAKEOFF) == [DENIED]
    assert counts.commands_refused == 1 and counts.commands_repeated == 3


def test_a_refusal_sent_again_is_refused_again_with_its_reason() -> None:
    flight = Flight(quiet_scenario(5.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    land = (0, 0, 0, NAN, 0, 0, 0)
    first = send_long(client, LAND, land, 0)
    client.run(0.2)
    assert acks_since(client, first, LAND) == [DENIED]
    reason = [t for t in client.texts(first) if "land" in t]
    assert len(reason) == 1
    again = send_long(client, LAND, land, 1)
    client.run(0.2)
    assert acks_since(client, again, LAND) == [DENIED]
    assert [t for t in client.texts(again) if "land" in t] == reason
    counts = flight.onboard.mavlink.counts
    assert counts.commands_repeated == 1 and counts.commands_refused == 1


def test_a_command_int_copy_is_answered_once_done_and_after_the_window_done_again() -> None:
    flight = Flight(quiet_scenario(12.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    frame = mavlink.MAV_FRAME_GLOBAL

    def arm_int() -> int:
        message = mavlink.MAVLink_command_int_message(1, 1, frame, ARM, 0, 0, 1.0, 0, 0, 0, 0, 0, 0)
        return client.send(message)

    sent = arm_int()
    client.run(0.1)
    assert acks_since(client, sent, ARM) == [ACCEPTED]
    sent = arm_int()
    client.run(0.1)
    assert acks_since(client, sent, ARM) == [ACCEPTED]
    counts = flight.onboard.mavlink.counts
    assert counts.commands_repeated == 1
    client.run(REPEAT_WINDOW_US / S + 0.1)
    sent = arm_int()
    client.run(0.1)
    assert acks_since(client, sent, ARM) == [ACCEPTED]
    assert counts.commands == 3 and counts.commands_repeated == 1
    assert events_of(flight, ModeEventKind.ARMED) == 1  # the third was carried out: "already armed"


def test_a_copy_of_a_request_sends_what_it_asks_for_again() -> None:
    flight = Flight(quiet_scenario(5.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    request = (float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0, 0, 0)
    for confirmation in (0, 1):
        sent = send_long(client, mavlink.MAV_CMD_REQUEST_MESSAGE, request, confirmation)
        client.run(0.1)
        assert acks_since(client, sent, mavlink.MAV_CMD_REQUEST_MESSAGE) == [ACCEPTED]
        assert len(client.of(mavlink.MAVLink_autopilot_version_message, sent)) == 1
    assert flight.onboard.mavlink.counts.commands_repeated == 1


# --- the ground's retries through a lossy radio ----------------------------------------------------


@pytest.mark.parametrize("loss_pct", [40.0, 50.0])
def test_through_a_lossy_radio_every_command_takes_effect_once_and_is_acknowledged(loss_pct: float) -> None:
    """40 or 50 % of the uplink and of the downlink lost (seeded): the ground sends its commands again
    until acknowledged, the vehicle carries each out once, and the ground reports every one accepted
    (without the vehicle's memory of its answers, the take-off's copy was refused: already airborne)."""
    flight = Flight(quiet_scenario(30.0), camera_enabled=False)
    operator = flight.ground.operator
    # More retries than the default: at 40-50 % each way, one round trip in three or four gets through.
    operator.config = replace(operator.config, retries=12)
    flight.radio_link.apply(LinkRequest.loss(loss_pct))
    plan: list[tuple[float, OperatorCommand]] = [(2.0, Arm()), (3.0, Takeoff(1.0)), (16.0, Land())]
    for at_s, command in plan:
        flight.runner.at(round(at_s * S), functools.partial(flight._send, command))
    flight.runner.run_until(29 * S)  # the scenario's own landing, at 30 s, is not flown

    kinds = [e.kind for e in flight.mode_events]
    assert kinds.count(ModeEventKind.ARMED) == 1
    assert kinds.count(ModeEventKind.TAKEOFF_STARTED) == 1
    assert kinds.count(ModeEventKind.COMMANDED) == 1  # the landing
    assert ModeEventKind.LINK_LOST not in kinds
    assert [e.mode for e in flight.mode_events if e.kind is ModeEventKind.COMMANDED] == [FlightMode.LAND]
    assert flight.sim.vehicle.touchdowns and flight.onboard.modes.mode in (
        FlightMode.DISARMED,
        FlightMode.IDLE,
    )

    counts = flight.onboard.mavlink.counts
    status = operator.commands_status()
    fates = status.recent
    assert [f.label for f in fates] == ["arm", "take-off", "land"]
    assert all(f.outcome == "accepted" and f.result == "MAV_RESULT_ACCEPTED" for f in fates), fates
    assert status.refused == 0 and status.unanswered == 0 and status.outstanding == ()
    assert counts.commands_refused == 0
    # The loss made the ground send copies, and some reached the vehicle after the first had.
    assert status.retransmissions > 0 and counts.commands_repeated > 0
    assert counts.commands == len(plan) + counts.commands_repeated
    for direction in (LinkDirection.UPLINK, LinkDirection.DOWNLINK):
        assert flight.radio_link.counters(flight.radio_link.route(direction)).dropped_loss > 0
    assert math.isclose(sum(f.attempts for f in fates), len(plan) + status.retransmissions)


def test_the_ground_status_tells_each_command_s_fate_in_json() -> None:
    rig = Rig()
    rig.station.command(Arm())  # never answered
    rig.station.command(Land())  # refused on the first copy's ack
    pending = rig.node.commander.pending[LAND]
    ack = mavlink.MAVLink_command_ack_message(pending.command, DENIED, 0, 0, 255, 190)
    acknowledgement = rig.node.commander.on_ack(ack, 100_000)
    assert acknowledgement is not None
    rig.node.operator.on_ack(acknowledgement)
    rig.node.operator.on_status_text("land refused: on the ground", 110_000)
    rig.run_tasks(3_000_000)
    status = from_json(GroundStatus, json.loads(json.dumps(to_json(rig.station.status()))))
    commands = status.commands
    assert commands.recent == (
        CommandFate(1, "arm", "no answer", 3),
        CommandFate(2, "land", "refused", 1, "MAV_RESULT_DENIED", "land refused: on the ground"),
    )
    assert (commands.retransmissions, commands.refused, commands.unanswered) == (2, 1, 1)
    acks = [e for e in rig.events() if e["event"] == "ack"]
    assert [(a["label"], a["attempts"], a["accepted"]) for a in acks] == [("land", 1, False)]


def test_the_retries_fit_in_the_confirmation_byte() -> None:
    with pytest.raises(ValueError, match="retries"):
        OperatorConfig(retries=256)


def test_the_panel_says_how_many_times_a_command_was_sent() -> None:
    log = CommandLog()
    log.sent("take-off", 0, TAKEOFF)
    log.resent(TAKEOFF)
    log.resent(TAKEOFF)
    log.acknowledged(TAKEOFF, "MAV_RESULT_ACCEPTED", 1_450_000)
    log.sent("land", 2_000_000, LAND)
    log.resent(LAND)
    log.acknowledged(LAND, "MAV_RESULT_DENIED", 2_800_000)
    log.status_text("land refused: on the ground", 2_810_000)
    assert [r.describe() for r in log.records] == [
        "take-off: accepted (1450 ms, sent 3 times)",
        "land: DENIED: land refused: on the ground (sent 2 times)",
    ]
