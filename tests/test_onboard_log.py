"""The real-time onboard process's event log: each mode event with its kind and figures beside the
STATUSTEXT in its words, so that tools and the end-to-end tests wait on the kind. In memory."""

from __future__ import annotations

import io
import json
from types import SimpleNamespace

from onboard.modes.events import ModeEventKind
from onboard.process import OnboardLog
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.clock import SimClock
from protocol.runtime.eventlog import EventLog
from protocol.topics import Link
from tests.test_onboard_clocks import standing_rig


def test_a_mode_event_is_logged_with_its_kind_and_its_words() -> None:
    node, buses = standing_rig(0, seconds=1.0)
    clock = node.clock
    assert isinstance(clock, SimClock)
    out = io.StringIO()
    process = SimpleNamespace(clock=clock, log=EventLog("onboard", clock, out), topics=node.topics)
    OnboardLog(node, process, None)  # type: ignore[arg-type]  # a stand-in for RealtimeProcess: clock, log, topics
    # The ground arms the vehicle; the next control period reports it.
    ground = MavlinkCodec(255, 190)
    arm = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    radio = buses[Link.RADIO]
    radio.publish(node.topics.uplink, ground.encode(arm))
    radio.deliver_due(clock.now_us())
    control = next(task for task in node.periodic_tasks() if task.name == "control")
    control.callback(clock.now_us())
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    logged = [e for e in events if e["event"] == "mode_event"]
    assert len(logged) == 1
    assert logged[0]["kind"] == ModeEventKind.ARMED.name
    assert (logged[0]["mode"], logged[0]["previous"]) == ("IDLE", "DISARMED")
    assert logged[0]["t_us"] == clock.now_us()
    assert logged[0]["height_m"] is None and logged[0]["timeout_s"] is None  # no figures for this kind
    # The STATUSTEXT went out in the words stock ground stations show.
    texts = [e["text"] for e in events if e["event"] == "statustext"]
    assert logged[0]["text"] in texts and "IDLE: armed" in texts
