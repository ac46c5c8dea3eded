"""Bad input on the buses is counted and dropped, never a crash; refusals reach the operator in words."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ofnav.flight import Flight
from ofnav.scenarios.spec import load_scenario, parse_scenario
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.topics import Link

IDLE_ON_THE_GROUND = """
name = "idle"
duration_s = 3.0
[[commands]]
at_s = 0.5
do = "disarm"
"""


def short_flight(duration_s: float = 12.0) -> Flight:
    # TEST ONLY truth estimator, camera off: the bad input's handling, not the vision, is under test.
    scenario = replace(load_scenario("hover"), estimator="truth")
    return Flight(scenario.with_duration(duration_s), camera_enabled=False)


def test_garbage_on_every_topic_is_counted_and_the_flight_goes_on() -> None:
    flight = short_flight()
    rng = np.random.default_rng(7)
    good = MavlinkCodec(255, 190).encode(
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 0, 0, 0, 0, 3)
    )
    junk = [b"", b"\x00" * 5, rng.bytes(300), good[:-3], good + b"\x00", bytes([good[0]]) + rng.bytes(40)]
    unknown = bytearray(good)
    unknown[7:10] = (54321).to_bytes(3, "little")
    junk.append(bytes(unknown))

    def inject(now_us: int) -> None:
        # Well formed but unsigned: fine on the wiring, not on the signed radio.
        flight.buses[Link.RADIO].publish(flight.topics.uplink, good)
        for payload in junk:
            flight.buses[Link.RADIO].publish(flight.topics.uplink, payload)
            flight.buses[Link.RADIO].publish(flight.topics.downlink, payload)
            flight.buses[Link.WIRING].publish(flight.topics.sensors, payload)
            flight.buses[Link.WIRING].publish(flight.topics.actuators, payload)
            flight.buses[Link.TRUTH].publish(flight.topics.truth, payload)
            flight.buses[Link.VIDEO].publish(flight.topics.video, payload)

    for t_s in (0.5, 4.0, 8.0):  # on the ground, climbing, hovering
        flight.runner.at(int(t_s * 1e6), inject)
    result = flight.run()

    uplink = flight.onboard.radio.stats
    # Every junk payload is dropped everywhere; on the signed uplink the unsigned heartbeat is too.
    assert uplink.dropped == 3 * (len(junk) + 1)
    assert uplink.unsigned >= 3
    assert flight.onboard.wiring.stats.dropped == 3 * len(junk)
    assert flight.onboard.wiring.stats.unknown == 3
    assert flight.sim.codec.stats.dropped == 3 * len(junk)
    assert flight.ground.radio.stats.dropped == 3 * len(junk)
    assert flight.recorder.codec.stats.dropped >= 3 * len(junk)
    assert flight.ground.frames_malformed == 3 * len(junk)
    assert result.metrics.modes[-1].mode == "HOVER"  # and the flight went on regardless


def test_malformed_video_frames_are_counted() -> None:
    flight = Flight(replace(load_scenario("hover"), estimator="truth").with_duration(2.0))
    flight.runner.at(
        1_000_000, lambda now: flight.buses[Link.VIDEO].publish(flight.topics.video, b"OFVF junk")
    )
    flight.run()
    assert flight.ground.frames_malformed == 1
    assert flight.ground.frames_received == 50


def test_a_refused_command_reaches_the_operator_with_its_reason() -> None:
    flight = Flight(parse_scenario(IDLE_ON_THE_GROUND), camera_enabled=False)
    ground = flight.ground
    flight.runner.at(1_000_000, lambda now: ground.send(ground.commander.takeoff(now, 1.5)))
    flight.run()
    ack = ground.commander.acks[-1]
    assert ack.label == "take-off" and ack.result == mavlink.MAV_RESULT_DENIED
    texts = [text for _, _, text in ground.vehicle.status_texts]
    assert any("take-off refused" in text and "arm" in text for text in texts)
    assert flight.onboard.modes.mode is FlightMode.DISARMED


def test_unsupported_command_is_acknowledged_as_such() -> None:
    flight = short_flight(2.0)
    ground = flight.ground

    def send(now: int) -> None:
        ground.send(ground.commander._long(now, "reboot", mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0))

    flight.runner.at(1_000_000, send)
    flight.run()
    assert ground.commander.acks[-1].result == mavlink.MAV_RESULT_UNSUPPORTED


def test_long_status_texts_are_sent_in_chunks() -> None:
    flight = short_flight(1.0)
    text = "x" * 120
    flight.runner.at(500_000, lambda now: flight.onboard.status_text(text, mavlink.MAV_SEVERITY_INFO))
    flight.run()
    chunks = [t for _, _, t in flight.ground.vehicle.status_texts]
    assert "".join(chunks) == text and len(chunks) == 3
