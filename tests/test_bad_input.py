"""Bad input on the buses is counted and dropped, never a crash; refusals reach the operator in words."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ofnav.flight import Flight, lockstep_signing_key
from ofnav.scenarios.spec import load_scenario, parse_scenario
from onboard.modes.commands import CommandResult, Refusal
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import (
    FlowFieldMessage,
    FlowFlags,
    PredictionMode,
    VisionHealth,
    VisionStateMessage,
)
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


def test_dialect_messages_that_fail_their_checks_are_counted_and_dropped_by_their_receivers() -> None:
    # On the vision estimator (the flow field's receiver), the camera off: only the injected field.
    scenario = load_scenario("hover").with_duration(3.0)
    flight = Flight(scenario, camera_enabled=False)
    nan, zeros = float("nan"), [0.0] * 9
    # Each decodes (CRC and signature good) and fails its typed view's checks.
    backwards_flow = mavlink.MAVLink_ofnav_flow_field_message(
        100_000, 200_000, 0, zeros, zeros, zeros, zeros, [255] * 9, [1] * 9, [3] * 9, 0
    )
    nan_rates = mavlink.MAVLink_ofnav_flow_prediction_message(0, [nan, 0.0, 0.0], [0.0] * 3, [1.0] * 9, 1)
    too_many_vectors = mavlink.MAVLink_ofnav_vision_state_message(
        0, [0.0] * 3, [0.1] * 3, 1.0, 0.1, [1.0] * 9, [0.0, 0.0], 1.0, 12, 1
    )
    not_unit = mavlink.MAVLink_ofnav_sim_truth_message(
        0, [0.0] * 3, [0.0] * 3, [2.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, [0.0] * 4, 0.1, 1
    )
    nan_thrust = mavlink.MAVLink_ofnav_actuator_wrench_message(0, nan, [0.0] * 3, 1)
    # A second vehicle component on the radio, signed with the run's key (its own signing stream).
    vehicle = MavlinkCodec(
        1, 42, signing_key=lockstep_signing_key(scenario.seed), signing_timestamp=flight._signing_timestamp
    )
    simulator = MavlinkCodec(1, 200)

    def inject(now_us: int) -> None:
        flight.ground.send(backwards_flow)
        for message in (nan_rates, too_many_vectors):
            flight.buses[Link.RADIO].publish(flight.topics.downlink, vehicle.encode(message))
        flight.buses[Link.TRUTH].publish(flight.topics.truth, simulator.encode(not_unit))
        flight.buses[Link.WIRING].publish(flight.topics.actuators, simulator.encode(nan_thrust))

    flight.runner.at(1_000_000, inject)
    flight.run()
    assert flight.onboard.vision is not None
    assert flight.onboard.vision.flow_bad == 1 and flight.onboard.vision.flow_fields == 1
    assert flight.ground.flow is not None and flight.ground.flow.stats.predictions_bad == 1
    assert flight.ground.messages_invalid == 2  # the vision state and the truth
    assert flight.ground.last_invalid.startswith(
        ("OFNAV_VISION_STATE: vectors_used", "OFNAV_SIM_TRUTH: q_wxyz")
    )
    assert flight.ground.truth is not None and flight.ground.truth.time_us == 3_000_000  # the good ones go on
    assert flight.sim.actuators_invalid == 1 and "thrust_n" in flight.sim.last_invalid
    # The passive recorder logs them all and leaves them out of its series.
    assert flight.recorder.codec.stats.dropped == 0  # they all decoded
    assert dict(flight.recorder.invalid_by_type) == {
        "OFNAV_FLOW_FIELD": 1,
        "OFNAV_VISION_STATE": 1,
        "OFNAV_SIM_TRUTH": 1,
        "OFNAV_ACTUATOR_WRENCH": 1,
    }


def test_the_vehicle_sends_no_vision_message_its_estimator_got_wrong(monkeypatch: pytest.MonkeyPatch) -> None:
    flight = Flight(load_scenario("hover").with_duration(3.0), camera_enabled=False)
    vision = flight.onboard.vision
    assert vision is not None

    def diverged(*_: object) -> VisionStateMessage:
        # What the message's checks make of an estimate gone infinite.
        velocity = np.array([math.inf, 0.0, 0.0])
        return VisionStateMessage(
            0, velocity, np.zeros(3), 1.0, 0.1, np.ones(9), np.zeros(2), 1.0, 9, VisionHealth.INITIALISED
        )

    monkeypatch.setattr(vision, "prediction", diverged)
    monkeypatch.setattr(vision, "vision_state", diverged)
    n = 9
    valid = np.full(n, FlowFlags.VALID)
    field = FlowFieldMessage(
        1_000_000,
        900_000,
        0,
        np.zeros((n, 2)),
        np.zeros((n, 2)),
        np.full(n, 255),
        valid,
        np.full(n, 3),
        PredictionMode.NONE,
    )
    flight.runner.at(1_000_000, lambda now: flight.ground.send(field.to_message()))
    flight.run()
    # Every telemetry period once the vision estimator starts, and the prediction after the field.
    assert flight.onboard.vision_messages_invalid >= 2 * flight.onboard.config.telemetry_rate_hz
    assert "velocity_frd_mps must be finite or NaN" in flight.onboard.last_invalid
    assert flight.onboard.predictions_sent == 0
    assert flight.ground.vehicle.vision_state is None and flight.ground.vehicle.flow_prediction is None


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
    assert CommandResult.refused("take-off", Refusal.ARM_FIRST).reason in texts
    assert flight.onboard.modes.mode is FlightMode.DISARMED


def test_a_scenario_command_the_operator_core_refuses_is_reported_and_the_flight_goes_on() -> None:
    # A pre-programmed trajectory needs the vehicle flying: on the ground the operator core refuses it,
    # as it would refuse the panel's button; the run goes on and the metrics say so.
    text = IDLE_ON_THE_GROUND + '[[commands]]\nat_s = 1.0\ndo = "trajectory"\nname = "square"\n'
    flight = Flight(
        parse_scenario(text.replace("duration_s = 3.0", "duration_s = 25.0")), camera_enabled=False
    )
    result = flight.run()
    (refused,) = result.metrics.run.commands_refused
    assert refused.t_s == 1.0 and refused.do == "trajectory"
    assert "trajectory square refused: the vehicle is in DISARMED" in refused.why
    operator = flight.ground.operator
    assert operator.trajectory is None and operator.trajectory_references_sent == 0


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
