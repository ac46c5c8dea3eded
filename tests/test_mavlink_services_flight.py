"""The vehicle's MAVLink microservices in lockstep flights, with a stock-client stand-in on the radio:
a pymavlink codec signing with the radio's key as the ground's endpoint does for its clients (system
245, component 190, MAVSDK's identity), speaking to the flight software message by message.

The PARAM protocol (list, read by name and index, set, a refused value, a lost value asked again, a
value taking effect), the stream intervals and one-shot requests, the commands and setpoints MAVSDK
sends with their acknowledgements to the client that sent them, and the global position reported
through the origin on the vision estimate.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, TypeVar

import numpy as np
import pytest

from ofnav.flight import Flight, lockstep_signing_key
from ofnav.scenarios.spec import Scenario, parse_scenario
from onboard.mavlink.commands import CommandRequest
from onboard.mavlink.parameters import decode_value, encode_value, param_name
from onboard.mavlink.services import CommandOutcome
from onboard.parameters.spec import ParamKind
from onboard.parameters.tunables import TUNABLES
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import geodetic_from_ned
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.commanding import IGNORE_ACCELERATION, IGNORE_POSITION, IGNORE_YAW_RATE
from protocol.mavlink.custom_mode import MISSION_PX4_MODE, Px4Mode, flight_mode_of, px4_mode_of
from protocol.runtime.link_requests import LinkRequest
from protocol.topics import Link

S = 1_000_000
CLIENT = (245, 190)
NAN = math.nan
Message = mavlink.MAVLink_message
M = TypeVar("M", bound=Message)


def quiet_scenario(duration_s: float, estimator: str = "truth") -> Scenario:
    """A flight in which the scenario does nothing (its one command comes after the end): the client
    flies it."""
    return parse_scenario(
        f'name = "client"\nseed = 3\nduration_s = {duration_s}\nestimator = "{estimator}"\n'
        f'[[commands]]\nat_s = {duration_s}\ndo = "land"\n',
        "test",
    )


class RadioClient:
    """A ground station on the flight's radio: what it sends is signed with the radio's key (its own
    signing stream), what it receives is every downlink message, with the time it arrived."""

    def __init__(self, flight: Flight, identity: tuple[int, int] = CLIENT) -> None:
        self.flight = flight
        key = lockstep_signing_key(flight.scenario.seed)
        self.codec = MavlinkCodec(*identity, signing_key=key, signing_timestamp=flight._signing_timestamp)
        self.received: list[tuple[int, Message]] = []
        flight.buses[Link.RADIO].subscribe(flight.topics.downlink, self._on_downlink)

    def _on_downlink(self, payload: bytes) -> None:
        message = self.codec.decode(payload)
        if message is not None:
            self.received.append((self.flight.clock.now_us(), message))

    @property
    def now_us(self) -> int:
        return self.flight.clock.now_us()

    def send(self, message: Message) -> int:
        """Send ``message`` now; returns the time, to read what came after it."""
        self.flight.buses[Link.RADIO].publish(self.flight.topics.uplink, self.codec.encode(message))
        return self.now_us

    def run(self, seconds: float) -> None:
        self.flight.runner.run_until(self.now_us + round(seconds * S))

    def of(self, kind: type[M], since_us: int = 0) -> list[M]:
        return [m for t, m in self.received if t >= since_us and isinstance(m, kind)]

    def command(
        self, command: int, *params: float, wait_s: float = 0.1
    ) -> mavlink.MAVLink_command_ack_message:
        """COMMAND_LONG to the vehicle; its one COMMAND_ACK (which must come within ``wait_s``)."""
        p = [*params] + [0.0] * (7 - len(params))
        sent = self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        self.run(wait_s)
        acks = [a for a in self.of(mavlink.MAVLink_command_ack_message, sent) if a.command == command]
        assert len(acks) == 1, f"{len(acks)} acks of {command}"
        ack = acks[0]
        assert (ack.target_system, ack.target_component) == CLIENT  # to the sender, not the ground
        return ack

    def texts(self, since_us: int = 0) -> list[str]:
        """The STATUSTEXTs received since ``since_us``, a long one's chunks joined (by their id)."""
        out: list[str] = []
        open_ids: dict[int, int] = {}
        for m in self.of(mavlink.MAVLink_statustext_message, since_us):
            text = m.text if isinstance(m.text, str) else m.text.decode()
            if m.id == 0:
                out.append(text)
            elif m.id in open_ids:
                out[open_ids[m.id]] += text
            else:
                open_ids[m.id] = len(out)
                out.append(text)
        return out

    def param_values(self, since_us: int = 0) -> list[tuple[str, float, int, int]]:
        """(name, value, index, count) of each PARAM_VALUE received since ``since_us``."""
        out = []
        for m in self.of(mavlink.MAVLink_param_value_message, since_us):
            out.append(
                (
                    param_name(m.param_id),
                    decode_value(m.param_type, m.param_value),
                    m.param_index,
                    m.param_count,
                )
            )
        return out

    def set_param(self, name: str, value: float, kind: ParamKind = ParamKind.REAL32) -> int:
        return self.send(
            mavlink.MAVLink_param_set_message(
                1, 1, name.encode(), encode_value(kind, value), kind.mav_param_type
            )
        )


def mode_of(flight: Flight) -> FlightMode:
    """The vehicle's flight mode now (a call, so that the checker does not pin it between steps)."""
    return flight.onboard.mode


def accepted(ack: mavlink.MAVLink_command_ack_message) -> bool:
    return ack.result == mavlink.MAV_RESULT_ACCEPTED


# --- the PARAM protocol ------------------------------------------------------------------------------


def test_the_param_protocol_message_by_message() -> None:
    flight = Flight(quiet_scenario(8.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    # The whole list, paced: every parameter once, in order, a few per 20 ms tick.
    sent = client.send(mavlink.MAVLink_param_request_list_message(1, 1))
    client.run(1.0)
    listed = client.param_values(sent)
    names = [spec.name for spec in TUNABLES]
    assert [name for name, *_ in listed] == names
    assert [index for _, _, index, _ in listed] == list(range(len(TUNABLES)))
    assert {count for *_, count in listed} == {len(TUNABLES)}
    arrivals = [
        t for t, m in client.received if t >= sent and isinstance(m, mavlink.MAVLink_param_value_message)
    ]
    assert max(arrivals.count(t) for t in set(arrivals)) <= 2
    assert arrivals[-1] - arrivals[0] >= (len(TUNABLES) // 2 - 1) * 20_000
    by_name = {name: value for name, value, *_ in listed}
    assert by_name["LINK_TIMEOUT"] == 5.0 and by_name["TKO_HEIGHT"] == 1.5 and by_name["HOVER_POS_HOLD"] == 1

    # A PARAM_VALUE lost on the way: the client asks for that index again, and by name.
    lost = names.index("CTL_VEL_BW")
    sent = client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", lost))
    client.run(0.05)
    assert client.param_values(sent) == [("CTL_VEL_BW", by_name["CTL_VEL_BW"], lost, len(TUNABLES))]
    sent = client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"LINK_TIMEOUT", -1))
    client.run(0.05)
    assert client.param_values(sent) == [("LINK_TIMEOUT", 5.0, names.index("LINK_TIMEOUT"), len(TUNABLES))]
    sent = client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    client.run(0.05)
    assert client.param_values(sent) == [] and client.texts(sent) == ["no parameter 'NO_SUCH'"]

    # A set: the new value broadcast, flown at once by the cores that read it.
    sent = client.set_param("LINK_TIMEOUT", 8.0)
    client.run(0.05)
    assert [v[:2] for v in client.param_values(sent)] == [("LINK_TIMEOUT", 8.0)]
    assert flight.onboard.link.timeout_s == 8.0 and flight.onboard.modes.params.link_loss_timeout_s == 8.0
    # Sent again (a client retrying after a lost answer): the same answer.
    sent = client.set_param("LINK_TIMEOUT", 8.0)
    client.run(0.05)
    assert [v[:2] for v in client.param_values(sent)] == [("LINK_TIMEOUT", 8.0)]
    # An INT32 set bytewise.
    sent = client.set_param("HOVER_POS_HOLD", 0, ParamKind.INT32)
    client.run(0.05)
    assert [v[:2] for v in client.param_values(sent)] == [("HOVER_POS_HOLD", 0.0)]
    assert flight.onboard.modes.params.hover_uses_position is False

    # A refused value: answered with the value it kept, and why.
    sent = client.set_param("LINK_TIMEOUT", 0.0)
    client.run(0.05)
    assert [v[:2] for v in client.param_values(sent)] == [("LINK_TIMEOUT", 8.0)]
    assert client.texts(sent) == ["parameter refused: LINK_TIMEOUT: 0 is outside [1, 30] s"]
    assert flight.onboard.link.timeout_s == 8.0
    # One read at the start only: kept, and said so.
    sent = client.set_param("FLOW_MIN_QUAL", 40, ParamKind.INT32)
    client.run(0.05)
    assert client.texts(sent) == ["FLOW_MIN_QUAL set to 40: flown at the next restart"]
    assert flight.onboard.parameter_table.changed() == {
        "LINK_TIMEOUT": 8.0,
        "HOVER_POS_HOLD": 0.0,
        "FLOW_MIN_QUAL": 40.0,
    }


def test_a_param_set_for_another_vehicle_is_not_answered() -> None:
    flight = Flight(quiet_scenario(2.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(0.5)
    sent = client.send(
        mavlink.MAVLink_param_set_message(7, 1, b"LINK_TIMEOUT", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
    )
    client.run(0.2)
    assert client.param_values(sent) == [] and flight.onboard.link.timeout_s == 5.0
    assert flight.onboard.mavlink.counts.not_for_us == 1


def test_the_link_loss_timeout_set_over_mavlink_is_when_the_failsafe_lands() -> None:
    flight = Flight(quiet_scenario(30.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    client.set_param("LINK_TIMEOUT", 7.0)
    client.run(0.1)
    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert accepted(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.0))
    client.run(8.0)
    assert mode_of(flight) is FlightMode.HOVER
    flight.radio_link.apply(LinkRequest.cut())
    client.run(9.0)
    lost = [e for e in flight.mode_events if e.mode is FlightMode.EMERGENCY_LAND]
    assert len(lost) == 1 and lost[0].timeout_s == 7.0
    last_uplink = flight.onboard.link.last_uplink_us
    assert last_uplink is not None
    # The failsafe acts at the first control step 7.0 s after the last valid uplink (20 ms steps).
    assert 7.0 * S <= lost[0].time_us - last_uplink < 7.0 * S + 20_000


# --- streams and requests ---------------------------------------------------------------------------


def count(client: RadioClient, kind: type[Message], since_us: int, until_us: int) -> int:
    return sum(1 for t, m in client.received if since_us <= t < until_us and isinstance(m, kind))


def test_stream_intervals_set_and_read_over_mavlink() -> None:
    flight = Flight(quiet_scenario(12.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(2.0)
    attitude = float(mavlink.MAVLINK_MSG_ID_ATTITUDE)
    start = client.now_us
    client.run(2.0)
    assert count(client, mavlink.MAVLink_attitude_message, start, client.now_us) == 20  # the default 10 Hz
    assert count(client, mavlink.MAVLink_sys_status_message, start, client.now_us) == 2
    assert count(client, mavlink.MAVLink_global_position_int_message, start, client.now_us) == 10

    assert accepted(client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 40_000.0, wait_s=0.02))
    start = client.now_us
    client.run(2.0)
    assert count(client, mavlink.MAVLink_attitude_message, start, client.now_us) in (49, 50, 51)  # 25 Hz

    ack = client.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, attitude)
    interval = client.of(mavlink.MAVLink_message_interval_message, client.now_us - 100_000)
    assert accepted(ack) and [(m.message_id, m.interval_us) for m in interval] == [(30, 40_000)]

    assert accepted(client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1.0, wait_s=0.02))
    start = client.now_us
    client.run(1.0)
    assert count(client, mavlink.MAVLink_attitude_message, start, client.now_us) == 0

    assert accepted(client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0.0, wait_s=0.02))
    start = client.now_us
    client.run(1.0)
    assert count(client, mavlink.MAVLink_attitude_message, start, client.now_us) in (9, 10, 11)

    # A stream whose rate is fixed, one that is no stream, and a rate above the tick's.
    heartbeat = float(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
    before = client.now_us
    assert (
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, heartbeat, 100_000.0).result
        == mavlink.MAV_RESULT_DENIED
    )
    imu = float(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
    assert (
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, imu, 100_000.0).result
        == mavlink.MAV_RESULT_DENIED
    )
    fast = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 1000.0)
    assert accepted(fast)
    assert client.texts(before) == [
        "message interval refused: HEARTBEAT's rate is fixed",
        "message interval refused: HIGHRES_IMU is not a stream of this vehicle",
        "ATTITUDE: at most every 20000 us (asked 1000 us)",
    ]


def test_requested_messages_come_once_after_their_ack() -> None:
    flight = Flight(quiet_scenario(4.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.5)
    for command, params in (
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),)),
        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1.0,)),  # what MAVSDK tries on its odd retries
    ):
        sent = client.send(
            mavlink.MAVLink_command_long_message(1, 1, command, 0, *params, *[0.0] * (7 - len(params)))
        )
        client.run(0.05)
        after = [m for t, m in client.received if t >= sent]
        kinds = [
            type(m)
            for m in after
            if isinstance(m, mavlink.MAVLink_command_ack_message | mavlink.MAVLink_autopilot_version_message)
        ]
        assert kinds == [mavlink.MAVLink_command_ack_message, mavlink.MAVLink_autopilot_version_message]
        version = client.of(mavlink.MAVLink_autopilot_version_message, sent)[0]
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2

    sent = client.send(
        mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 435.0, 0, 0, 0, 0, 0, 0
        )
    )
    client.run(0.05)
    modes = client.of(mavlink.MAVLink_available_modes_message, sent)
    assert [m.mode_index for m in modes] == list(range(1, len(FlightMode) + 1))
    assert {flight_mode_of(m.custom_mode) for m in modes} == set(FlightMode)

    for message_id in (
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
        mavlink.MAVLINK_MSG_ID_CURRENT_MODE,
    ):
        sent = client.now_us
        assert accepted(client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(message_id)))
        assert [m.get_msgId() for t, m in client.received if t >= sent and m.get_msgId() == message_id] == [
            message_id
        ]

    sent = client.now_us
    ack = client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU))
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert client.texts(sent) == ["HIGHRES_IMU is not a message this vehicle sends"]
    ack = client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 435.0, 42.0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    ack = client.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


# --- commands and setpoints as MAVSDK sends them -----------------------------------------------------


def velocity_setpoint(
    vn: float, ve: float, vd: float
) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """MAVSDK's set_velocity_ned (offboard_impl.cpp): yaw kept in the mask, yaw rate ignored."""
    mask = IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW_RATE
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0.0, 0.0
    )


def stream(client: RadioClient, message: Message, seconds: float, rate_hz: float = 20.0) -> None:
    """Send ``message`` at ``rate_hz`` for ``seconds`` (MAVSDK's offboard plugin sends at 20 Hz)."""
    for _ in range(round(seconds * rate_hz)):
        client.send(message)
        client.run(1.0 / rate_hz)


def heartbeat_mode(client: RadioClient) -> tuple[FlightMode | None, str]:
    beat = client.of(mavlink.MAVLink_heartbeat_message)[-1]
    return flight_mode_of(beat.custom_mode), px4_mode_of(beat.custom_mode).name


def test_a_stock_client_flies_the_vehicle_with_mavsdks_messages() -> None:
    flight = Flight(quiet_scenario(60.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    truth = flight.sim.vehicle.state
    assert (
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.0).result
        == mavlink.MAV_RESULT_DENIED
    )
    assert client.texts(client.now_us - 100_000) == ["take-off refused: disarmed, arm first"]
    client.set_param("TKO_HEIGHT", 1.2)
    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    # NaN height: the take-off height parameter.
    assert accepted(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN))
    client.run(8.0)
    assert mode_of(flight) is FlightMode.HOVER and -truth.position_W[2] == pytest.approx(1.2, abs=0.1)
    assert heartbeat_mode(client) == (FlightMode.HOVER, "AUTO/LOITER")

    # Offboard as MAVSDK does it: a setpoint first, then DO_SET_MODE OFFBOARD, the setpoints at 20 Hz.
    client.send(velocity_setpoint(0.0, 0.0, 0.0))
    offboard = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert accepted(client.command(mavlink.MAV_CMD_DO_SET_MODE, offboard, 6.0, 0.0, wait_s=0.02))
    stream(client, velocity_setpoint(0.4, 0.0, 0.0), 4.0)
    assert mode_of(flight) is FlightMode.VELOCITY
    assert heartbeat_mode(client) == (FlightMode.VELOCITY, "OFFBOARD")  # what MAVSDK's watchdog waits for
    assert truth.velocity_W[0] == pytest.approx(0.4, abs=0.1)
    # Faster than the panel's limit: flown at SP_MAX_SPEED, said once.
    before = client.now_us
    stream(client, velocity_setpoint(0.0, 3.0, 0.0), 4.0)
    assert truth.velocity_W[1] == pytest.approx(1.0, abs=0.15)
    limited = [t for t in client.texts(before) if "limited" in t]
    assert limited == ["setpoint speed 3.00 m/s limited to 1.00 m/s (SP_MAX_SPEED)"]
    # MAVSDK's offboard stop: AUTO/LOITER.
    assert accepted(client.command(mavlink.MAV_CMD_DO_SET_MODE, offboard, 4.0, 3.0))
    assert mode_of(flight) is FlightMode.HOVER

    # MAVSDK's goto_location: DO_REPOSITION as COMMAND_INT in MAV_FRAME_GLOBAL_INT (AMSL).
    here = truth.position_W[:2].copy()
    target = here + np.array([2.0, -1.0])
    origin = flight.onboard.config.origin
    lat, lon, alt = geodetic_from_ned(origin, [target[0], target[1], -1.5])
    sent = client.send(
        mavlink.MAVLink_command_int_message(
            1,
            1,
            mavlink.MAV_FRAME_GLOBAL_INT,
            mavlink.MAV_CMD_DO_REPOSITION,
            0,
            0,
            -1.0,
            1.0,
            0.0,
            NAN,
            round(lat * 1e7),
            round(lon * 1e7),
            alt,
        )
    )
    client.run(10.0)
    acks = client.of(mavlink.MAVLink_command_ack_message, sent)
    assert [(a.command, a.result, a.target_system) for a in acks] == [
        (mavlink.MAV_CMD_DO_REPOSITION, 0, CLIENT[0])
    ]
    assert mode_of(flight) is FlightMode.POSITION
    np.testing.assert_allclose(truth.position_W[:2], target, atol=0.15)
    assert -truth.position_W[2] == pytest.approx(1.5, abs=0.1)

    # MAVProxy's "land" (DO_LAND_START), then the landing and the disarm.
    assert accepted(client.command(mavlink.MAV_CMD_DO_LAND_START))
    client.run(10.0)
    assert mode_of(flight) is FlightMode.DISARMED
    assert heartbeat_mode(client) == (FlightMode.DISARMED, "AUTO/READY")
    # The ground's own operator never saw these acknowledgements as its own.
    assert all(a.command != mavlink.MAV_CMD_DO_REPOSITION for a in flight.ground.commander.acks)


def test_a_client_s_joystick_flies_manual_as_the_panel_s_keys_do() -> None:
    """MANUAL_CONTROL from a stock station (QGroundControl's joystick) is the pilot's sticks in MANUAL,
    asked for as PX4's STABILIZED; out of MANUAL the mode machine refuses them, quietly (a joystick
    streams at 20 Hz), and the vehicle holds where it is."""
    flight = Flight(quiet_scenario(40.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    truth = flight.sim.vehicle.state

    def sticks(pitch: int, thrust: int, seconds: float) -> None:
        for _ in range(round(seconds * 20)):  # a joystick's 20 Hz
            client.send(mavlink.MAVLink_manual_control_message(1, pitch, 0, thrust, 0, 0))
            client.run(0.05)

    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert accepted(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.5))
    client.run(7.0)
    assert mode_of(flight) is FlightMode.HOVER
    held = truth.position_W.copy()
    sticks(300, 500, 1.0)
    assert mode_of(flight) is FlightMode.HOVER
    np.testing.assert_allclose(truth.position_W, held, atol=0.05)
    stabilized = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert accepted(client.command(mavlink.MAV_CMD_DO_SET_MODE, stabilized, 7.0, 0.0))
    assert mode_of(flight) is FlightMode.MANUAL
    assert heartbeat_mode(client)[0] is FlightMode.MANUAL
    north = float(truth.position_W[0])
    sticks(300, 500, 2.0)  # pitch forward at hover thrust: the vehicle goes north
    assert float(truth.velocity_W[0]) > 0.3 and float(truth.position_W[0]) > north + 0.3
    sticks(0, 500, 0.5)
    assert mode_of(flight) is FlightMode.MANUAL and -float(truth.position_W[2]) > 0.5
    assert accepted(client.command(mavlink.MAV_CMD_NAV_LOITER_UNLIM))
    assert mode_of(flight) is FlightMode.HOVER


def test_current_mode_and_the_mode_change_are_sent_at_once() -> None:
    flight = Flight(quiet_scenario(4.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.5)
    sent = client.now_us
    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, wait_s=0.02))
    # With the acknowledgement, not at the next second's heartbeat.
    acked = next(
        t for t, m in client.received if t >= sent and isinstance(m, mavlink.MAVLink_command_ack_message)
    )
    at_once = [type(m) for t, m in client.received if t == acked]
    for kind in (
        mavlink.MAVLink_heartbeat_message,
        mavlink.MAVLink_extended_sys_state_message,
        mavlink.MAVLink_current_mode_message,
    ):
        assert kind in at_once
    current = client.of(mavlink.MAVLink_current_mode_message, sent)[0]
    assert flight_mode_of(current.custom_mode) is FlightMode.IDLE
    assert flight_mode_of(current.intended_custom_mode) is FlightMode.IDLE


# --- the global position on the vision estimate ------------------------------------------------------


def test_the_global_position_is_the_vision_estimate_through_the_origin_and_agrees_with_truth() -> None:
    scenario = replace(quiet_scenario(16.0, estimator="vision"), ground="grass")
    flight = Flight(scenario)
    client = RadioClient(flight)
    client.run(2.0)
    status = client.of(mavlink.MAVLink_sys_status_message)[-1]
    flow = mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    assert status.onboard_control_sensors_present & flow == flow
    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert accepted(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.5))
    client.run(8.0)
    stream(client, velocity_setpoint(0.5, 0.3, 0.0), 4.0)
    client.run(2.0)
    origin = flight.onboard.config.origin
    pairs = []
    local_by_time = {m.time_boot_ms: m for m in client.of(mavlink.MAVLink_local_position_ned_message, 10 * S)}
    for m in client.of(mavlink.MAVLink_global_position_int_message, 10 * S):
        local = local_by_time.get(m.time_boot_ms)
        if local is not None:
            pairs.append((m, local))
    assert len(pairs) >= 20
    for m, local in pairs:
        lat, lon, alt = geodetic_from_ned(origin, [local.x, local.y, local.z])
        assert (m.lat, m.lon) == (round(lat * 1e7), round(lon * 1e7))
        assert m.alt == round(alt * 1000.0)
    # The last report against the truth at its time: within the vision estimate's error.
    last = client.of(mavlink.MAVLink_global_position_int_message)[-1]
    truth = flight.sim.vehicle.state.position_W
    t_lat, t_lon, t_alt = geodetic_from_ned(origin, truth)
    metres_per_deg_lat = 111_000.0
    assert abs(last.lat / 1e7 - t_lat) * metres_per_deg_lat < 0.5
    assert abs(last.lon / 1e7 - t_lon) * metres_per_deg_lat * math.cos(math.radians(origin.lat_deg)) < 0.5
    assert abs(last.alt / 1000.0 - t_alt) < 0.2
    status = client.of(mavlink.MAVLink_sys_status_message)[-1]
    assert status.onboard_control_sensors_health & flow == flow
    assert not status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK


class FakeMissionService:
    """An added service, as the mission protocol will be: it takes MISSION_* messages and MISSION_START,
    says how its flight is reported, and adds its protocol to AUTOPILOT_VERSION."""

    capabilities = mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT

    def __init__(self) -> None:
        self.messages: list[str] = []
        self.commands: list[tuple[int, int]] = []
        self.steps = 0
        self.flying = False

    def on_message(self, message: Message, now_us: int) -> bool:
        if message.get_type().startswith("MISSION_"):
            self.messages.append(message.get_type())
            return True
        return False

    def on_command(self, request: CommandRequest, now_us: int) -> CommandOutcome | None:
        if request.command != mavlink.MAV_CMD_MISSION_START:
            return None
        self.commands.append((request.command, request.source_system))
        self.flying = True
        return CommandOutcome(mavlink.MAV_RESULT_ACCEPTED)

    def step(self, now_us: int) -> None:
        self.steps += 1

    def reported_mode(self, mode: FlightMode) -> Px4Mode | None:
        return MISSION_PX4_MODE if self.flying and mode is FlightMode.DISARMED else None


def test_an_added_service_gets_what_the_others_do_not_take() -> None:
    flight = Flight(quiet_scenario(4.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    # The vehicle's own mission service taken out, to see the hook alone.
    flight.onboard.mavlink.extra_services.clear()
    # Without a service: a mission cannot be started, and says so.
    mission = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    sent = client.now_us
    assert (
        client.command(mavlink.MAV_CMD_DO_SET_MODE, mission, 4.0, 4.0).result
        == mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert client.texts(sent) == ["there is no mission to fly"]
    service = FakeMissionService()
    flight.onboard.mavlink.extra_services.append(service)
    client.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
    client.run(0.1)
    assert service.messages == ["MISSION_COUNT"] and service.steps >= 4
    # MAVSDK's mission start (AUTO/MISSION) and the standard mode MISSION reach it as MISSION_START.
    assert accepted(client.command(mavlink.MAV_CMD_DO_SET_MODE, mission, 4.0, 4.0))
    assert accepted(
        client.command(mavlink.MAV_CMD_DO_SET_STANDARD_MODE, float(mavlink.MAV_STANDARD_MODE_MISSION))
    )
    assert service.commands == [(mavlink.MAV_CMD_MISSION_START, CLIENT[0])] * 2
    client.run(1.5)
    assert heartbeat_mode(client) == (FlightMode.DISARMED, "AUTO/MISSION")
    assert accepted(
        client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    )
    version = client.of(mavlink.MAVLink_autopilot_version_message)[-1]
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    # Commands neither takes stay unsupported.
    assert client.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1.0).result == mavlink.MAV_RESULT_UNSUPPORTED


# --- bad input ---------------------------------------------------------------------------------------

_INT_RANGES = {
    "uint8_t": (0, 2**8),
    "int8_t": (-(2**7), 2**7),
    "uint16_t": (0, 2**16),
    "int16_t": (-(2**15), 2**15),
    "uint32_t": (0, 2**32),
    "int32_t": (-(2**31), 2**31),
}
#: Floats a client may send: ordinary values, and the ones that break naive arithmetic.
_FLOATS = (0.0, -1.0, 1.0, 0.5, 2.0, 21196.0, 1e6, -1e6, 3.4e38, math.nan, math.inf, -math.inf)
#: Commands to draw from: every one the services read, and some they do not.
_COMMANDS = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_DO_LAND_START,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_DO_SET_STANDARD_MODE,
    mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_MISSION_START,
    12345,
)


def random_message(kind: type[Message], rng: np.random.Generator) -> Message:
    """``kind`` with random field values (addressed to the vehicle where it has a target)."""
    values: dict[str, Any] = {}
    lengths = dict(zip(kind.ordered_fieldnames, kind.array_lengths, strict=True))
    for name, ftype in zip(kind.fieldnames, kind.fieldtypes, strict=True):
        length = lengths[name]
        if ftype == "char":
            values[name] = bytes(rng.integers(0, 256, size=int(rng.integers(0, 17)), dtype=np.uint8))
        elif ftype == "float":
            draw = [
                float(rng.choice(_FLOATS)) if rng.random() < 0.5 else float(rng.normal(0, 50))
                for _ in range(max(length, 1))
            ]
            values[name] = draw if length else draw[0]
        else:
            low, high = _INT_RANGES[ftype]
            ints = [int(rng.integers(low, high)) for _ in range(max(length, 1))]
            values[name] = ints if length else ints[0]
    for name in ("target_system", "target"):
        if name in values:
            values[name] = 1
    if "target_component" in values:
        values["target_component"] = int(rng.choice([0, 1]))
    if "command" in values:
        values["command"] = int(rng.choice(_COMMANDS))
    if "param_index" in values and rng.random() < 0.5:
        values["param_index"] = int(rng.integers(-1, len(TUNABLES) + 2))
    return kind(**values)


def test_random_fields_in_every_message_the_services_read_never_break_the_vehicle() -> None:
    """Signed, well-formed, with any field values: every command answered once, nothing raised, and the
    vehicle still flying its modes (the mode machine refusing what it cannot do)."""
    flight = Flight(quiet_scenario(40.0), camera_enabled=False)
    client = RadioClient(flight)
    client.run(1.0)
    assert accepted(client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    assert accepted(client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.5))
    client.run(6.0)
    rng = np.random.default_rng(11)
    kinds = (
        mavlink.MAVLink_command_long_message,
        mavlink.MAVLink_command_int_message,
        mavlink.MAVLink_set_position_target_local_ned_message,
        mavlink.MAVLink_set_position_target_global_int_message,
        mavlink.MAVLink_set_mode_message,
        mavlink.MAVLink_param_set_message,
        mavlink.MAVLink_param_request_read_message,
        mavlink.MAVLink_manual_control_message,
    )
    sent_commands = 0
    start = client.now_us
    for _ in range(150):
        for kind in kinds:
            message = random_message(kind, rng)
            sent_commands += isinstance(
                message, mavlink.MAVLink_command_long_message | mavlink.MAVLink_command_int_message
            )
            client.send(message)
        client.run(0.02)
    client.run(1.0)
    acks = client.of(mavlink.MAVLink_command_ack_message, start)
    assert len(acks) == sent_commands
    assert {a.target_system for a in acks} == {CLIENT[0]}
    counts = flight.onboard.mavlink.counts
    assert counts.commands == sent_commands + 2 and counts.setpoints == 300
    for spec, value in flight.onboard.parameter_table.changed().items():
        index = flight.onboard.parameter_table.index_of(spec)
        assert index is not None and TUNABLES[index].rejection(value) is None  # nothing out of range got in
    # The flight software goes on: heartbeats every second to the end, the mode one of its own.
    client.run(3.0)
    beats = [
        t
        for t, m in client.received
        if isinstance(m, mavlink.MAVLink_heartbeat_message) and t > client.now_us - 2_500_000
    ]
    assert len(beats) >= 2
    assert heartbeat_mode(client)[0] is mode_of(flight)
