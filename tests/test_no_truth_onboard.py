"""The flight software cannot read the simulator's truth or its GPS.

Four walls, each tested:

- what onboard/ imports: no sim, no ground (tests/test_dependency_rule.py), and the truth estimator
  only in the TEST ONLY switch onboard/testing/truth_feed.py;
- what the onboard node listens to: the radio uplink and the wiring's sensor topic, nothing else,
  whatever buses it is handed;
- what reaches it: in a lockstep flight on the vision estimator, nothing but IMU and barometer samples
  on the wiring and the ground's messages on the radio; the truth and GPS are only on the truth link,
  which only the ground listens to;
- the real-time process: on the default configuration it opens no truth link (only the test switch
  does) and flies on the vision estimator.
"""

from __future__ import annotations

import ast
from collections import Counter
from dataclasses import replace
from pathlib import Path

from ofnav.flight import Flight
from ofnav.scenarios.spec import load_scenario
from onboard.estimation.vision_estimator import VisionEstimator
from onboard.node import OnboardConfig, OnboardNode
from onboard.process import translation_estimator
from onboard.testing.truth_estimator import TruthEstimator
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import Callback, InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.config import load_config
from protocol.topics import Link, Topics

ROOT = Path(__file__).resolve().parent.parent
#: What carries truth: the simulator's truth message and its GPS (by their names and their pymavlink
#: classes) and the TEST ONLY estimator.
TRUTH_NAMES = (
    "OFNAV_SIM_TRUTH",
    "MAVLink_ofnav_sim_truth_message",
    "GPS_RAW_INT",
    "MAVLink_gps_raw_int_message",
    "TruthEstimator",
    "truth_feed",
)


class RecordingBus(InMemoryBus):
    """An in-memory bus that remembers every subscription."""

    def __init__(self, clock: SimClock) -> None:
        super().__init__(clock)
        self.topics: list[str] = []

    def subscribe(self, topic: str, callback: Callback) -> None:
        self.topics.append(topic)
        super().subscribe(topic, callback)


def names_in(path: Path) -> set[str]:
    """Every identifier, attribute and string constant of a module (docstrings and comments aside)."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = {
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
    }
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in docstrings:
            continue
        if isinstance(node, ast.Name):
            found.add(node.id)
        elif isinstance(node, ast.Attribute):
            found.add(node.attr)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            found.add(node.value)
        elif isinstance(node, ast.ImportFrom):
            found.update(alias.name for alias in node.names)
            found.add(node.module or "")
    return found


def test_only_the_test_switch_in_onboard_names_truth_or_gps() -> None:
    mentions = {}
    for path in sorted((ROOT / "onboard").rglob("*.py")):
        named = {n for n in names_in(path) if any(t in n for t in TRUTH_NAMES)}
        if named:
            mentions[path.relative_to(ROOT).as_posix()] = named
    # The TEST ONLY estimator reads OFNAV_SIM_TRUTH; the switch opens its feed; the process names
    # the switch's module in its one TEST ONLY branch.
    assert set(mentions) == {
        "onboard/testing/truth_estimator.py",
        "onboard/testing/truth_feed.py",
        "onboard/process.py",
    }
    assert mentions["onboard/process.py"] == {"onboard.testing.truth_feed", "open_truth_feed"}
    assert "GPS_RAW_INT" not in set().union(*mentions.values())


def test_the_onboard_node_listens_to_the_uplink_and_the_sensors_only() -> None:
    clock = SimClock()
    topics = Topics("1")
    buses = {link: RecordingBus(clock) for link in Link}
    node = OnboardNode(OnboardConfig(), buses, clock, topics)
    assert isinstance(node.estimator, VisionEstimator)
    subscribed = {link: bus.topics for link, bus in buses.items()}
    assert subscribed[Link.RADIO] == [topics.uplink]
    assert subscribed[Link.WIRING] == [topics.sensors]
    assert subscribed[Link.TRUTH] == [] and subscribed[Link.VIDEO] == []


def test_in_a_lockstep_vision_flight_only_sensors_and_ground_messages_reach_the_vehicle() -> None:
    flight = Flight(load_scenario("camera_covered").with_duration(12.0))
    assert isinstance(flight.onboard.estimator, VisionEstimator)
    truth_bus = flight.buses[Link.TRUTH]
    # The truth link's only listener is the ground station (display and evaluation).
    # The ground's handlers sit behind its process's view of the bus (ofnav.lockstep_process).
    listeners = [
        getattr(callback, "callback", callback)
        for callbacks in truth_bus._subscribers.values()
        for callback in callbacks
    ]
    assert listeners and all(getattr(callback, "__self__", None) is flight.ground for callback in listeners)
    received: dict[Link, Counter[str]] = {Link.RADIO: Counter(), Link.WIRING: Counter()}
    codec = MavlinkCodec(0, 0)
    wrapped = {
        Link.RADIO: (flight.buses[Link.RADIO], flight.topics.uplink),
        Link.WIRING: (flight.buses[Link.WIRING], flight.topics.sensors),
    }

    def counting(link: Link) -> Callback:
        def count(payload: bytes) -> None:
            message = codec.decode(payload)
            assert message is not None, f"a packet on the {link.name} link that does not decode"
            received[link].update([message.get_type()])

        return count

    for link, (bus, topic) in wrapped.items():
        bus.subscribe(topic, counting(link))
    result = flight.run()
    assert result.metrics.run.estimator == "vision"
    assert set(received[Link.WIRING]) == {"HIGHRES_IMU", "SCALED_PRESSURE"}
    assert received[Link.RADIO]["OFNAV_FLOW_FIELD"] > 80
    assert not set(received[Link.RADIO]) & {"OFNAV_SIM_TRUTH", "GPS_RAW_INT"}
    # ... while the truth and the GPS were there, on the truth link.
    assert result.record.packets_by_type["OFNAV_SIM_TRUTH"] > 500
    assert result.record.packets_by_type["GPS_RAW_INT"] > 40


def test_the_truth_estimator_gets_the_truth_feed_only_when_a_scenario_names_it() -> None:
    assert load_scenario("hover").estimator == "vision"
    scenario = replace(load_scenario("hover"), estimator="truth").with_duration(1.0)
    flight = Flight(scenario, camera_enabled=False)
    assert isinstance(flight.onboard.estimator, TruthEstimator) and flight.onboard.vision is None


class StubProcess:
    """Stands in for protocol.runtime.process.RealtimeProcess: records the links asked for."""

    def __init__(self, test_truth_estimator: bool) -> None:
        config = load_config(
            environ={"OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": str(test_truth_estimator).lower()}
        )
        self.config = config
        self.topics = Topics(config.vehicle.id)
        self.opened: list[str] = []

    def open_link(self, name: str, **endpoints: object) -> InMemoryBus:
        self.opened.append(name)
        return InMemoryBus(SimClock())


def test_the_real_time_onboard_opens_no_truth_link_unless_the_test_switch_is_on() -> None:
    process = StubProcess(test_truth_estimator=False)
    estimator, notice = translation_estimator(process)  # type: ignore[arg-type]  # a stand-in for RealtimeProcess
    assert estimator is None and notice is None  # the node makes its own vision estimator
    assert process.opened == []
    switched = StubProcess(test_truth_estimator=True)
    estimator, notice = translation_estimator(switched)  # type: ignore[arg-type]  # a stand-in for RealtimeProcess
    assert isinstance(estimator, TruthEstimator) and notice is not None and "TEST ONLY" in notice
    assert switched.opened == ["truth_feed"]


def test_the_real_time_onboard_opens_the_radio_and_the_wiring_only() -> None:
    tree = ast.parse((ROOT / "onboard/process.py").read_text())
    links = [
        str(call.args[0].value)
        for call in ast.walk(tree)
        if isinstance(call, ast.Call)
        and isinstance(call.func, ast.Attribute)
        and call.func.attr == "open_link"
        and call.args
        and isinstance(call.args[0], ast.Constant)
    ]
    assert sorted(links) == ["radio", "wiring"]
