"""The operator core and the ground process around it: operator commands become MAVLink on the radio
uplink, malformed requests are refused with the reason, unacknowledged commands are sent again and then
given up, trajectories stream their references and stop when another command comes. In memory, on a
simulated clock: the same core the lockstep flights and the real-time ground run."""

from __future__ import annotations

import io
import json
import math
from types import SimpleNamespace
from typing import Any, TypeVar

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ground.node import GroundConfig, GroundNode
from ground.process import GroundStation
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.arguments import RequestError
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.config import OfnavConfig
from protocol.runtime.eventlog import EventLog
from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.operator_requests import (
    Arm,
    CommandReply,
    Hover,
    ManualSticks,
    NamedTrajectory,
    OperatorCommand,
    PathTrajectory,
    Position,
    Takeoff,
    Velocity,
    parse_operator_command,
)
from protocol.topics import Link, Topics

KEY = bytes(range(32))
Message = TypeVar("Message", bound=mavlink.MAVLink_message)


class Rig:
    """A ground node on an in-memory radio, what it sends decoded, its process's event log."""

    def __init__(self) -> None:
        self.clock = SimClock()
        topics = Topics("1")
        self.radio = InMemoryBus(self.clock)
        self.node = GroundNode(GroundConfig(signing_key=KEY), {Link.RADIO: self.radio}, self.clock, topics)
        self.out = io.StringIO()
        process = SimpleNamespace(
            clock=self.clock,
            log=EventLog("ground", self.clock, self.out),
            config=OfnavConfig(),
            topics=topics,
            inbox=SimpleNamespace(current_origin=None),
        )
        self.station = GroundStation(self.node, process)  # type: ignore[arg-type]  # a stand-in for RealtimeProcess
        self.decoder = MavlinkCodec(1, 1, signing_key=KEY)
        self.sent: list[mavlink.MAVLink_message] = []
        self.radio.subscribe(topics.uplink, self._hear)

    def _hear(self, payload: bytes) -> None:
        message = self.decoder.decode(payload)
        assert message is not None, "the ground sent a packet the vehicle cannot decode"
        self.sent.append(message)

    def sent_of(self, kind: type[Message]) -> list[Message]:
        """What the ground sent of one kind, in order."""
        return [message for message in self.sent if isinstance(message, kind)]

    def run_tasks(self, until_us: int, step_us: int = 10_000) -> None:
        """The node's operator tasks and the bus, stepped to ``until_us``."""
        tasks = {t.name: t for t in self.node.periodic_tasks()}
        t = self.clock.now_us()
        while t < until_us:
            t += step_us
            self.clock.advance_to(t)
            for name in ("command_retry", "trajectory"):
                if t % tasks[name].period_us == 0:
                    tasks[name].callback(t)
            self.radio.deliver_due(t)

    def deliver(self) -> None:
        self.radio.deliver_due(self.clock.now_us())

    def events(self) -> list[dict[str, Any]]:
        return [json.loads(line) for line in self.out.getvalue().splitlines()]

    def heard_mode(self, mode: FlightMode, north: float = 0.0, east: float = 0.0) -> None:
        """The vehicle's telemetry as the ground would have heard it: a mode, a position, a heading."""
        view = self.node.vehicle
        view.mode = mode
        view.local_position = mavlink.MAVLink_local_position_ned_message(0, north, east, -1.5, 0, 0, 0)
        view.attitude = mavlink.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0, 0, 0)


def test_commands_become_standard_messages() -> None:
    rig = Rig()
    assert rig.station.command(Arm()) == CommandReply("arm", 1)  # the panel's command log number
    rig.station.command(Takeoff(1.5))
    rig.station.command(Velocity((0.5, 0.0), climb_rate_mps=0.1))
    rig.station.command(Position((1.0, 2.0), 1.5, yaw_deg=90.0))
    rig.station.command(ManualSticks(thrust=0.6))
    assert rig.node.operator.manual_sticks == ManualSticks(0.0, 0.0, 0.0, 0.6)
    rig.deliver()
    kinds = [m.get_type() for m in rig.sent]
    assert kinds == [
        "COMMAND_LONG",
        "COMMAND_LONG",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_LOCAL_NED",
    ]
    takeoff = rig.sent_of(mavlink.MAVLink_command_long_message)[1]
    velocity, position = rig.sent_of(mavlink.MAVLink_set_position_target_local_ned_message)
    assert takeoff.command == mavlink.MAV_CMD_NAV_TAKEOFF and takeoff.param7 == 1.5
    assert velocity.vx == 0.5 and velocity.vz == pytest.approx(-0.1)
    assert (position.x, position.y, position.z) == (1.0, 2.0, -1.5)
    assert position.yaw == pytest.approx(math.pi / 2)
    logged = [(e["do"], e["label"]) for e in rig.events() if e["event"] == "command"]
    assert logged[:2] == [("arm", "arm"), ("takeoff", "take-off")]


@pytest.mark.parametrize(
    ("request_body", "message"),
    [
        ({"do": "fly-to-the-moon"}, "do: unknown command 'fly-to-the-moon'"),
        ({"do": "takeoff"}, "takeoff.height_m: missing (required)"),
        ({"do": "takeoff", "height_m": "high"}, "takeoff.height_m: must be a finite number, got 'high'"),
        ({"do": "takeoff", "height_m": -1.0}, "takeoff.height_m: must be a positive number, got -1.0"),
        ({"do": "velocity", "velocity_ne_mps": [1.0]}, "velocity.velocity_ne_mps: must be a list of 2"),
        ({"do": "manual", "thrust": float("nan")}, "manual.thrust: must be a finite number, got nan"),
        ({"do": "manual", "roll": 1.5}, "manual.roll: must be in [-1, 1], got 1.5"),
        ({"do": "arm", "now": True}, "arm.now: unknown argument (known: do)"),
        ({"do": "trajectory", "name": "figure_eight"}, "trajectory.name: must be one of square, circle"),
        ({"do": "trajectory", "shape": "circle"}, "trajectory.centre_ne_m: missing (required)"),
    ],
)
def test_malformed_requests_are_refused_with_the_reason(request_body: dict[str, Any], message: str) -> None:
    with pytest.raises(RequestError) as refused:
        parse_operator_command(request_body)
    assert message in str(refused.value)


@given(
    st.one_of(
        st.builds(Takeoff, st.floats(0.1, 10.0)),
        st.builds(
            Velocity,
            st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
            st.floats(-1, 1),
            st.floats(-1, 1),
        ),
        st.builds(
            Position,
            st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
            st.floats(0.1, 10),
            st.one_of(st.none(), st.floats(-180, 180)),
        ),
        st.builds(ManualSticks, st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1)),
        st.builds(NamedTrajectory, st.sampled_from(("square", "circle", "velocity_profile"))),
        st.builds(
            PathTrajectory,
            st.sampled_from(("circle", "square")),
            st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
            st.floats(0.5, 5),
            st.floats(0.1, 2),
            st.floats(0.5, 5),
        ),
    )
)
def test_a_command_travels_as_json_and_comes_back_the_same(command: OperatorCommand) -> None:
    wire = json.loads(json.dumps(command.to_json()))
    assert parse_operator_command(wire) == command


def test_the_reply_travels_as_json_too() -> None:
    reply = CommandReply("trajectory square", duration_s=20.0)
    assert from_json(CommandReply, json.loads(json.dumps(to_json(reply)))) == reply


def test_an_unacknowledged_command_is_sent_again_then_given_up() -> None:
    rig = Rig()
    rig.station.command(Arm())
    rig.run_tasks(3_000_000)
    arms = rig.sent_of(mavlink.MAVLink_command_long_message)
    # The first send and two more (ground.command_retries = 2), 0.7 s apart, counting the attempts.
    assert [m.confirmation for m in arms] == [0, 1, 2]
    events = [e["event"] for e in rig.events()]
    assert events.count("command_retry") == 2 and events[-1] == "command_unacknowledged"
    assert rig.node.operator.command_log.records[-1].describe() == "arm: no answer after 3 tries"


def test_an_acknowledged_command_is_not_sent_again() -> None:
    rig = Rig()
    rig.station.command(Arm())
    pending = rig.node.commander.pending[mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    ack = mavlink.MAVLink_command_ack_message(pending.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    acknowledgement = rig.node.commander.on_ack(ack, 200_000)
    assert acknowledgement is not None, "the ack answers the pending arm"
    rig.node.operator.on_ack(acknowledgement)
    rig.run_tasks(3_000_000)
    assert [m.get_type() for m in rig.sent] == ["COMMAND_LONG"]
    assert rig.node.operator.command_log.records[-1].describe() == "arm: accepted (200 ms)"


def test_a_path_streams_its_references_on_its_own_grid_and_holds_its_end() -> None:
    rig = Rig()
    rig.heard_mode(FlightMode.POSITION, 3.0, 2.0)
    circle = PathTrajectory("circle", (1.0, 2.0), 2.0, 0.5, 1.5, rate_hz=5.0)
    reply = rig.station.command(circle)
    assert reply.duration_s == pytest.approx(2 * math.pi * 2.0 / 0.5)
    rig.run_tasks(round((circle.duration_s + 1.0) * 1e6))
    targets = rig.sent_of(mavlink.MAVLink_set_position_target_local_ned_message)
    # Every 0.2 s from the start, and the end point once more at the end; no hover after a path.
    assert len(targets) == math.ceil(circle.duration_s * 5.0) + 1
    assert (targets[0].x, targets[0].y) == pytest.approx((3.0, 2.0))  # the circle's north point
    quarter = targets[round(circle.duration_s * 5.0 / 4)]
    assert (quarter.x, quarter.y) == pytest.approx((1.0, 4.0), abs=0.05)  # clockwise: then east
    assert (targets[-1].x, targets[-1].y) == pytest.approx((3.0, 2.0))
    assert all(t.z == -1.5 for t in targets)
    assert not rig.sent_of(mavlink.MAVLink_command_long_message)
    assert [e["state"] for e in rig.events() if e["event"] == "trajectory"] == ["started", "finished"]
    assert rig.node.operator.trajectory is None


def test_a_pre_programmed_trajectory_starts_where_the_vehicle_is_and_hovers_at_its_end() -> None:
    rig = Rig()
    rig.heard_mode(FlightMode.HOVER, 4.0, -1.0)
    reply = rig.station.command(NamedTrajectory("velocity_profile"))
    assert reply.sent == "trajectory velocity_profile"
    assert reply.duration_s is not None, "a pre-programmed trajectory has a duration"
    rig.run_tasks(round((reply.duration_s + 0.5) * 1e6))
    last, first = rig.sent[-1], rig.sent[0]
    assert isinstance(last, mavlink.MAVLink_command_long_message)
    assert last.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM
    assert isinstance(first, mavlink.MAVLink_set_position_target_local_ned_message)
    assert (first.vx, first.vy) == pytest.approx((0.5, 0.0))  # forward, along the heading (north)


def test_a_pre_programmed_trajectory_is_refused_on_the_ground() -> None:
    rig = Rig()
    rig.heard_mode(FlightMode.IDLE)
    with pytest.raises(RequestError, match="refused: the vehicle is in IDLE"):
        rig.station.command(NamedTrajectory("square"))
    assert rig.sent == []


def test_another_command_stops_the_trajectory_and_a_mode_change_too() -> None:
    rig = Rig()
    rig.heard_mode(FlightMode.HOVER)
    rig.station.command(NamedTrajectory("square"))
    rig.run_tasks(2_000_000)
    rig.station.command(Hover())
    stopped = [e for e in rig.events() if e["event"] == "trajectory"][-1]
    assert stopped["state"] == "stopped" and stopped["why"] == "operator command hover"
    rig.deliver()
    count = len(rig.sent)
    rig.run_tasks(4_000_000)
    assert len(rig.sent) == count + 2  # the hover's retries (no ack here), no more references
    rig.station.command(NamedTrajectory("circle"))
    rig.heard_mode(FlightMode.EMERGENCY_LAND)
    rig.run_tasks(6_000_000)
    stopped = [e for e in rig.events() if e["event"] == "trajectory"][-1]
    assert stopped["state"] == "stopped" and stopped["why"] == "the vehicle is in EMERGENCY_LAND"


def test_the_status_says_what_the_ground_knows() -> None:
    rig = Rig()
    rig.heard_mode(FlightMode.HOVER, 1.0, 2.0)
    rig.station.command(NamedTrajectory("circle"))
    status = rig.station.status()
    assert status.vehicle.mode == "HOVER" and status.vehicle.position_ned_m == (1.0, 2.0, -1.5)
    assert status.trajectory is not None and status.trajectory.name == "circle"
    assert status.commands.sent == 0  # references are not commands; the log has them
    assert status.truth is None and status.flow.rate_hz is None  # nothing heard: None, not 0
    wire = json.loads(json.dumps(to_json(status)))
    assert from_json(type(status), wire) == status
