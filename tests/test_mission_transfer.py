"""The MISSION transfer protocol, the vehicle's side, message by message and stepped in time: uploads
(with lost, repeated and out-of-order messages, retries and the timeout, legacy items, refusals that
keep the previous mission), downloads (both message forms, a snapshot per client), clears, mission types
other than flight plans, and two clients at once."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from onboard.mission.output import MissionOutput
from onboard.mission.params import MissionParams
from onboard.mission.plan import Planner
from onboard.mission.transfer import MissionTransfer, TransferMessage
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink

GCS = (255, 190)
OTHER = (245, 191)
MISSION, FENCE = mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE
WAYPOINT, TAKEOFF, LAND = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND
PARAMS = MissionParams()
TIMEOUT_US = round(PARAMS.item_timeout_s * 1e6)


def from_(sender: tuple[int, int], message: TransferMessage) -> TransferMessage:
    """``message`` as the vehicle receives it from ``sender`` (pymavlink sets the source on decode)."""
    message._header = mavlink.MAVLink_header(message.id, srcSystem=sender[0], srcComponent=sender[1])
    return message


def local_int(
    seq: int, command: int, north_m: float, east_m: float, height_m: float
) -> mavlink.MAVLink_mission_item_int_message:
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, mavlink.MAV_FRAME_LOCAL_NED, command, int(seq == 0), 1,
        0.0, 0.0, 0.0, math.nan, round(north_m * 1e4), round(east_m * 1e4), -height_m, MISSION,
    )  # fmt: skip


SQUARE = [
    local_int(0, TAKEOFF, 0.0, 0.0, 1.5),
    local_int(1, WAYPOINT, 2.0, 0.0, 1.5),
    local_int(2, WAYPOINT, 2.0, 2.0, 1.5),
    local_int(3, LAND, 2.0, 2.0, 0.0),
]


class Vehicle:
    """The transfer and a log of what it answered."""

    def __init__(self, params: MissionParams = PARAMS) -> None:
        origin = GeodeticOrigin(35.6275, 140.104, 40.0)
        self.transfer = MissionTransfer(params, Planner(params, origin, max_speed_mps=1.0))
        self.now_us = 0
        self.flying = False

    def hear(self, sender: tuple[int, int], message: TransferMessage) -> MissionOutput:
        return self.transfer.on_message(from_(sender, message), self.now_us, self.flying)

    def wait(self, dt_us: int) -> MissionOutput:
        self.now_us += dt_us
        return self.transfer.step(self.now_us)


def count(n: int, mission_type: int = MISSION) -> mavlink.MAVLink_mission_count_message:
    return mavlink.MAVLink_mission_count_message(1, 1, n, mission_type)


def only(out: MissionOutput) -> mavlink.MAVLink_message:
    assert len(out.messages) == 1, f"expected one message, got {out.messages}"
    return out.messages[0]


def request_seq(out: MissionOutput, sender: tuple[int, int] = GCS) -> int:
    """The seq of the one MISSION_REQUEST_INT in ``out``, checked to be addressed to ``sender``."""
    message = only(out)
    assert isinstance(message, mavlink.MAVLink_mission_request_int_message)
    assert (message.target_system, message.target_component) == sender and message.mission_type == MISSION
    return int(message.seq)


def ack_of(out: MissionOutput, sender: tuple[int, int] = GCS) -> int:
    acks = [m for m in out.messages if isinstance(m, mavlink.MAVLink_mission_ack_message)]
    assert len(acks) == 1, f"expected one MISSION_ACK, got {out.messages}"
    assert (acks[0].target_system, acks[0].target_component) == sender
    return int(acks[0].type)


def upload(
    vehicle: Vehicle, items: Sequence[TransferMessage], sender: tuple[int, int] = GCS
) -> MissionOutput:
    """A client's whole upload of ``items``, answering each request; the vehicle's last answer."""
    out = vehicle.hear(sender, count(len(items)))
    for _ in range(2 * len(items)):
        if not (out.messages and isinstance(out.messages[0], mavlink.MAVLink_mission_request_int_message)):
            return out
        out = vehicle.hear(sender, items[request_seq(out, sender)])
    raise AssertionError(f"the upload did not end: {out.messages}")


# --- upload -------------------------------------------------------------------------------------------


def test_an_upload_asks_for_each_item_in_turn_and_ends_with_mission_accepted() -> None:
    vehicle = Vehicle()
    out = vehicle.hear(GCS, count(4))
    asked = [request_seq(out)]
    for _ in range(3):
        out = vehicle.hear(GCS, SQUARE[asked[-1]])
        asked.append(request_seq(out))
    out = vehicle.hear(GCS, SQUARE[3])
    assert asked == [0, 1, 2, 3]
    assert ack_of(out) == mavlink.MAV_MISSION_ACCEPTED
    assert [t.text for t in out.texts] == ["mission received: 4 items"]
    plan = vehicle.transfer.plan
    assert len(plan) == 4 and [i.seq for i in plan.items] == [0, 1, 2, 3]
    assert vehicle.transfer.revision == 1 and vehicle.transfer.counts.uploads_accepted == 1


def test_an_item_that_does_not_come_is_asked_for_again_after_the_timeout() -> None:
    vehicle = Vehicle()
    vehicle.hear(GCS, count(4))
    vehicle.hear(GCS, SQUARE[0])  # the vehicle asks for 1; the request is lost
    assert vehicle.wait(TIMEOUT_US - 1).messages == []
    assert request_seq(vehicle.wait(1)) == 1
    assert request_seq(vehicle.wait(TIMEOUT_US)) == 1  # and again
    out = vehicle.hear(GCS, SQUARE[1])
    assert request_seq(out) == 2  # the retries start over for each item
    for _ in range(PARAMS.item_retries):
        assert request_seq(vehicle.wait(TIMEOUT_US)) == 2


def test_an_upload_left_unanswered_is_given_up_and_the_previous_mission_kept() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    previous = vehicle.transfer.plan
    vehicle.hear(GCS, count(2))
    retries = [request_seq(vehicle.wait(TIMEOUT_US)) for _ in range(PARAMS.item_retries)]
    assert retries == [0] * PARAMS.item_retries
    out = vehicle.wait(TIMEOUT_US)
    assert ack_of(out) == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert "timed out waiting for item 0 of 2; the previous mission is kept" in out.texts[0].text
    assert vehicle.transfer.plan is previous and not vehicle.transfer.uploading
    assert vehicle.transfer.counts.uploads_timed_out == 1
    assert vehicle.wait(10 * TIMEOUT_US).messages == []


def test_duplicates_are_ignored_and_a_gap_is_asked_for_at_once() -> None:
    vehicle = Vehicle()
    vehicle.hear(GCS, count(4))
    vehicle.hear(GCS, SQUARE[0])
    assert vehicle.hear(GCS, SQUARE[0]).messages == []  # a duplicate
    assert request_seq(vehicle.hear(GCS, SQUARE[2])) == 1  # item 1 went missing
    assert request_seq(vehicle.hear(GCS, SQUARE[1])) == 2
    assert vehicle.transfer.counts.ignored == 1


def test_a_lost_final_ack_is_answered_again_when_the_last_item_comes_again() -> None:
    vehicle = Vehicle()
    assert ack_of(upload(vehicle, SQUARE)) == mavlink.MAV_MISSION_ACCEPTED
    assert ack_of(vehicle.hear(GCS, SQUARE[3])) == mavlink.MAV_MISSION_ACCEPTED
    assert vehicle.transfer.revision == 1  # not stored twice


def test_a_count_again_from_the_uploading_client_starts_its_upload_over() -> None:
    vehicle = Vehicle()
    vehicle.hear(GCS, count(4))
    vehicle.hear(GCS, SQUARE[0])
    assert request_seq(vehicle.hear(GCS, count(4))) == 0


def test_legacy_items_are_taken_and_asked_for_with_the_legacy_request() -> None:
    vehicle = Vehicle()
    legacy = [
        mavlink.MAVLink_mission_item_message(
            1,
            1,
            seq,
            mavlink.MAV_FRAME_LOCAL_NED,
            command,
            0,
            1,
            0.0,
            0.0,
            0.0,
            math.nan,
            north,
            0.0,
            -1.5,
            MISSION,
        )
        for seq, command, north in ((0, TAKEOFF, 0.0), (1, WAYPOINT, 3.0))
    ]
    vehicle.hear(GCS, count(2))
    out = vehicle.hear(GCS, legacy[0])
    asked = only(out)
    assert isinstance(asked, mavlink.MAVLink_mission_request_message) and asked.seq == 1
    assert ack_of(vehicle.hear(GCS, legacy[1])) == mavlink.MAV_MISSION_ACCEPTED
    assert vehicle.transfer.plan.items[1].x == 3.0


@pytest.mark.parametrize(
    ("bad", "result", "words"),
    [
        (local_int(1, mavlink.MAV_CMD_DO_JUMP, 0.0, 0.0, 1.5), mavlink.MAV_MISSION_UNSUPPORTED, "DO_JUMP"),
        (local_int(1, WAYPOINT, 80.0, 0.0, 1.5), mavlink.MAV_MISSION_INVALID_PARAM5_X, "80.0 m north"),
        (local_int(1, WAYPOINT, 1.0, 0.0, 0.0), mavlink.MAV_MISSION_INVALID_PARAM7, "height 0.00 m"),
        (local_int(1, TAKEOFF, 0.0, 0.0, 1.5), mavlink.MAV_MISSION_INVALID_SEQUENCE, "first item"),
    ],
)
def test_an_item_the_vehicle_cannot_fly_ends_the_upload_with_its_result(
    bad: mavlink.MAVLink_mission_item_int_message, result: int, words: str
) -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    previous = vehicle.transfer.plan
    items = [SQUARE[0], bad, local_int(2, LAND, 2.0, 2.0, 0.0)]
    out = upload(vehicle, items)
    assert ack_of(out) == result
    assert words in out.texts[0].text and "item 1 refused" in out.texts[0].text
    assert out.texts[0].text.endswith("the previous mission is kept")
    assert vehicle.transfer.plan is previous and vehicle.transfer.counts.uploads_refused == 1
    assert vehicle.wait(10 * TIMEOUT_US).messages == []  # the upload is over: nothing is asked again


def test_an_item_after_the_landing_is_refused_when_it_comes() -> None:
    vehicle = Vehicle()
    out = upload(
        vehicle, [SQUARE[0], local_int(1, LAND, 0.0, 0.0, 0.0), local_int(2, WAYPOINT, 1.0, 0.0, 1.5)]
    )
    assert ack_of(out) == mavlink.MAV_MISSION_INVALID_SEQUENCE and "follows the landing" in out.texts[0].text


def test_too_many_items_no_space_and_an_empty_upload_clears() -> None:
    vehicle = Vehicle()
    out = vehicle.hear(GCS, count(PARAMS.max_items + 1))
    assert ack_of(out) == mavlink.MAV_MISSION_NO_SPACE and f"at most {PARAMS.max_items}" in out.texts[0].text
    upload(vehicle, SQUARE)
    assert ack_of(vehicle.hear(GCS, count(0))) == mavlink.MAV_MISSION_ACCEPTED
    assert len(vehicle.transfer.plan) == 0 and vehicle.transfer.revision == 2


def test_a_second_client_is_denied_while_one_uploads_and_the_first_goes_on() -> None:
    vehicle = Vehicle()
    vehicle.hear(GCS, count(4))
    out = vehicle.hear(OTHER, count(1))
    assert ack_of(out, OTHER) == mavlink.MAV_MISSION_DENIED and "another client's upload" in out.texts[0].text
    # The other client's items are not the upload's.
    assert vehicle.hear(OTHER, SQUARE[0]).messages == []
    assert request_seq(vehicle.hear(GCS, SQUARE[0])) == 1
    assert ack_of(vehicle.hear(OTHER, count(1)), OTHER) == mavlink.MAV_MISSION_DENIED


def test_while_a_mission_is_flown_uploads_and_clears_are_denied() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    vehicle.flying = True
    out = vehicle.hear(GCS, count(2))
    assert ack_of(out) == mavlink.MAV_MISSION_DENIED and "being flown" in out.texts[0].text
    out = vehicle.hear(GCS, mavlink.MAVLink_mission_clear_all_message(1, 1, MISSION))
    assert ack_of(out) == mavlink.MAV_MISSION_DENIED and len(vehicle.transfer.plan) == 4


def test_the_client_cancelling_ends_its_upload() -> None:
    vehicle = Vehicle()
    vehicle.hear(GCS, count(4))
    out = vehicle.hear(
        GCS, mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    )
    assert out.messages == [] and "ended by the client (MAV_MISSION_OPERATION_CANCELLED)" in out.texts[0].text
    assert not vehicle.transfer.uploading and vehicle.transfer.counts.uploads_cancelled == 1


@pytest.mark.parametrize("mission_type", [FENCE, mavlink.MAV_MISSION_TYPE_RALLY])
def test_geofences_and_rally_points_are_unsupported(mission_type: int) -> None:
    vehicle = Vehicle()
    for message in (
        count(3, mission_type),
        mavlink.MAVLink_mission_request_list_message(1, 1, mission_type),
        mavlink.MAVLink_mission_clear_all_message(1, 1, mission_type),
    ):
        out = vehicle.hear(GCS, message)
        ack = only(out)
        assert isinstance(ack, mavlink.MAVLink_mission_ack_message)
        assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
        assert "flight plans only" in out.texts[0].text


# --- download -----------------------------------------------------------------------------------------


def test_a_download_gives_the_count_then_each_item_asked_for_as_it_was_uploaded() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    listed = only(vehicle.hear(OTHER, mavlink.MAVLink_mission_request_list_message(1, 1, MISSION)))
    assert isinstance(listed, mavlink.MAVLink_mission_count_message)
    assert (listed.count, listed.target_system, listed.target_component) == (4, *OTHER)
    for seq in (0, 1, 2, 3, 1):  # item 1 asked again: its answer was lost
        item = only(vehicle.hear(OTHER, mavlink.MAVLink_mission_request_int_message(1, 1, seq, MISSION)))
        assert isinstance(item, mavlink.MAVLink_mission_item_int_message)
        sent = SQUARE[seq]
        assert (item.seq, item.command, item.frame, item.x, item.y, item.z) == (
            seq, sent.command, sent.frame, sent.x, sent.y, sent.z
        )  # fmt: skip
        assert (item.target_system, item.target_component) == OTHER
    assert vehicle.hear(OTHER, mavlink.MAVLink_mission_ack_message(1, 1, 0, MISSION)).messages == []
    assert vehicle.transfer.counts.downloads_started == 1


def test_a_legacy_request_is_answered_with_a_legacy_item_in_natural_units() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    item = only(vehicle.hear(GCS, mavlink.MAVLink_mission_request_message(1, 1, 2, MISSION)))
    assert isinstance(item, mavlink.MAVLink_mission_item_message)
    np.testing.assert_allclose([item.x, item.y, item.z], [2.0, 2.0, -1.5])


def test_a_request_beyond_the_mission_is_an_invalid_sequence() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    vehicle.hear(GCS, mavlink.MAVLink_mission_request_list_message(1, 1, MISSION))
    out = vehicle.hear(GCS, mavlink.MAVLink_mission_request_int_message(1, 1, 4, MISSION))
    assert ack_of(out) == mavlink.MAV_MISSION_INVALID_SEQUENCE and "has 4 items" in out.texts[0].text


def test_each_download_is_of_the_mission_as_it_was_when_listed() -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    vehicle.hear(OTHER, mavlink.MAVLink_mission_request_list_message(1, 1, MISSION))
    upload(vehicle, [SQUARE[0], local_int(1, WAYPOINT, -3.0, 0.0, 2.0)])
    item = only(vehicle.hear(OTHER, mavlink.MAVLink_mission_request_int_message(1, 1, 1, MISSION)))
    assert isinstance(item, mavlink.MAVLink_mission_item_int_message) and item.x == SQUARE[1].x
    # A client that lists now gets the new mission; the old download is forgotten after its timeout.
    listed = only(vehicle.hear(GCS, mavlink.MAVLink_mission_request_list_message(1, 1, MISSION)))
    assert isinstance(listed, mavlink.MAVLink_mission_count_message) and listed.count == 2
    vehicle.wait(round(PARAMS.download_timeout_s * 1e6))
    item = only(vehicle.hear(OTHER, mavlink.MAVLink_mission_request_int_message(1, 1, 1, MISSION)))
    assert isinstance(item, mavlink.MAVLink_mission_item_int_message) and item.x == -30_000


def test_an_empty_mission_lists_as_zero_items() -> None:
    listed = only(Vehicle().hear(GCS, mavlink.MAVLink_mission_request_list_message(1, 1, MISSION)))
    assert isinstance(listed, mavlink.MAVLink_mission_count_message) and listed.count == 0


# --- clear --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mission_type", [MISSION, mavlink.MAV_MISSION_TYPE_ALL])
def test_clear_all_empties_the_mission(mission_type: int) -> None:
    vehicle = Vehicle()
    upload(vehicle, SQUARE)
    out = vehicle.hear(GCS, mavlink.MAVLink_mission_clear_all_message(1, 1, mission_type))
    ack = only(out)
    assert isinstance(ack, mavlink.MAVLink_mission_ack_message)
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mission_type)
    assert len(vehicle.transfer.plan) == 0 and vehicle.transfer.revision == 2


def test_a_stray_item_or_ack_is_ignored_and_counted() -> None:
    vehicle = Vehicle()
    assert vehicle.hear(GCS, SQUARE[1]).messages == []
    assert vehicle.hear(GCS, mavlink.MAVLink_mission_ack_message(1, 1, 0, MISSION)).messages == []
    assert vehicle.transfer.counts.ignored == 2
