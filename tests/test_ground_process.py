"""The ground process's operator interface: requests become MAVLink on the radio uplink, malformed ones
are refused with the reason, unacknowledged commands are sent again and then given up. In memory."""

from __future__ import annotations

import io
import json
from types import SimpleNamespace

import pytest

from ground.node import GroundConfig, GroundNode
from ground.process import GroundStation
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.config import OfnavConfig
from protocol.runtime.eventlog import EventLog
from protocol.topics import Link, Topics

KEY = bytes(range(32))


def rig() -> tuple[GroundStation, list, SimClock, io.StringIO, InMemoryBus]:
    clock = SimClock()
    topics = Topics("1")
    radio = InMemoryBus(clock)
    node = GroundNode(GroundConfig(signing_key=KEY), {Link.RADIO: radio}, clock, topics)
    out = io.StringIO()
    process = SimpleNamespace(
        clock=clock, log=EventLog("ground", clock, out), config=OfnavConfig(), topics=topics
    )
    decoder = MavlinkCodec(1, 1, signing_key=KEY)
    sent: list = []
    radio.subscribe(topics.uplink, lambda payload: sent.append(decoder.decode(payload)))
    return GroundStation(node, process), sent, clock, out, radio


def test_requests_become_standard_messages() -> None:
    station, sent, clock, _, radio = rig()
    assert station.command({"do": "arm"}) == {"sent": "arm", "number": 1}  # the panel's command log number
    station.command({"do": "takeoff", "height_m": 1.5})
    station.command({"do": "velocity", "velocity_ne_mps": [0.5, 0.0], "climb_rate_mps": 0.1})
    station.command({"do": "position", "position_ne_m": [1.0, 2.0], "height_m": 1.5, "yaw_deg": 90})
    station.command({"do": "manual", "thrust": 0.6})
    assert station.node.manual_sticks == (0.0, 0.0, 0.0, 0.6)
    radio.deliver_due(clock.now_us())
    kinds = [m.get_type() for m in sent]
    assert kinds == [
        "COMMAND_LONG",
        "COMMAND_LONG",
        "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_LOCAL_NED",
    ]
    assert sent[1].command == mavlink.MAV_CMD_NAV_TAKEOFF and sent[1].param7 == 1.5
    assert sent[2].vx == 0.5 and sent[2].vz == pytest.approx(-0.1)
    assert sent[3].x == 1.0 and sent[3].y == 2.0 and sent[3].z == -1.5


@pytest.mark.parametrize(
    ("request_body", "message"),
    [
        ({"do": "fly-to-the-moon"}, "unknown command 'fly-to-the-moon'"),
        ({"do": "takeoff"}, "takeoff: height_m is required"),
        ({"do": "takeoff", "height_m": "high"}, "takeoff: height_m must be a finite number"),
        ({"do": "takeoff", "height_m": -1.0}, "height_m must be a positive number"),
        ({"do": "velocity", "velocity_ne_mps": [1.0]}, "velocity_ne_mps must be a list of 2 numbers"),
        ({"do": "manual", "thrust": float("nan")}, "thrust must be a finite number"),
    ],
)
def test_malformed_requests_are_refused_with_the_reason(request_body: dict, message: str) -> None:
    station = rig()[0]
    with pytest.raises(ValueError, match=message):
        station.command(request_body)


def test_an_unacknowledged_command_is_sent_again_then_given_up() -> None:
    station, sent, clock, out, radio = rig()
    station.command({"do": "arm"})
    for t_us in range(100_000, 3_000_001, 100_000):
        clock.advance_to(t_us)
        station.retry(t_us)
        radio.deliver_due(t_us)
    arms = [m for m in sent if m.get_type() == "COMMAND_LONG"]
    # The first send and two more (ground.command_retries = 2), 0.7 s apart, counting the attempts.
    assert [m.confirmation for m in arms] == [0, 1, 2]
    events = [json.loads(line)["event"] for line in out.getvalue().splitlines()]
    assert events.count("command_retry") == 2 and events[-1] == "command_unacknowledged"
