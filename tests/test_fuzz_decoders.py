"""Every decoder and parser of external input under hostile input: each accepts an input (a valid
result) or refuses it with its own error, counted where it counts; it never raises anything else, and
keeps no more between inputs than its bound.

The decoders and their input are bench.fuzz_targets' (bench/fuzz.py gives each 100,000 inputs); here
Hypothesis picks the seeds of a few hundred inputs each, derandomised, so a run is the same every
time. Then the inputs the fuzzing found that once got through, each with the error it gets now.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.fuzz import run_hypothesis
from bench.fuzz_targets import TARGET_NAMES, Target, make_targets
from ofnav.scenarios.spec import ScenarioError, parse_scenario
from protocol.faults import parse_fault
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import ActuatorWrenchMessage, FlowFieldMessage, SimTruthMessage
from protocol.runtime.arguments import RequestError
from protocol.runtime.config import ConfigError, load_config, read_signing_key
from protocol.runtime.control import decode_request
from protocol.runtime.json_dataclass import from_json
from protocol.runtime.link_requests import LinkSettings, parse_link_request
from protocol.runtime.operator_requests import CommandReply, parse_operator_command
from protocol.video_log import FrameEncoding, FrameRecord, VideoLogError

#: Inputs per decoder (a few thousand in all); the slower readers get fewer.
EXAMPLES = {"config": 80, "tlog": 120, "packet_memo": 120, "scenario": 150}
DEFAULT_EXAMPLES = 200
#: Readers that keep what they can of any input: they refuse nothing, they count what they skip.
NEVER_REFUSE = {"tlog"}


@pytest.fixture(scope="module")
def targets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Target]:
    return make_targets(tmp_path_factory.mktemp("fuzz"))


@pytest.mark.parametrize("name", TARGET_NAMES)
def test_a_decoder_refuses_hostile_input_with_its_own_error(name: str, targets: dict[str, Target]) -> None:
    # An exception other than the decoder's own, or a broken promise, fails inside with its input.
    result = run_hypothesis(targets[name], EXAMPLES.get(name, DEFAULT_EXAMPLES))
    assert result.unhandled == 0, result.failures
    assert result.valid > 0, "the input reaches what the decoder accepts"
    assert name in NEVER_REFUSE or result.rejected > 0, "the input reaches what the decoder refuses"
    assert result.state <= result.state_bound


# ------------------------------------------------------------- what the fuzzing found, and fixed


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"[" * 100_000, "nested deeper than the parser goes"),
        (b'{"a":' * 5_000, "nested deeper than the parser goes"),
        (b"1" * 5_000, "Exceeds the limit"),  # an integer of more digits than Python reads
        (b"\xff{}", "codec can't decode"),
    ],
)
def test_a_control_request_that_is_no_json_is_refused_with_the_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(ValueError, match="not JSON") as refused:
        decode_request(payload)
    assert reason in str(refused.value)


def test_an_argument_too_large_for_a_float_is_not_a_number() -> None:
    with pytest.raises(RequestError, match=r"takeoff.height_m: must be a finite number"):
        parse_operator_command({"do": "takeoff", "height_m": 10**400})
    with pytest.raises(RequestError, match="magnitude: must be a finite number"):
        parse_fault({"kind": "baro_step", "magnitude": -(10**309)})
    with pytest.raises(RequestError, match=r"loss\.pct: must be a finite number"):
        parse_link_request({"op": "loss", "pct": 10**309})


@pytest.mark.parametrize(
    ("settings", "key"),
    [
        ({"loss_pct": "5"}, "set.loss_pct"),
        ({"latency_ms": [1.0]}, "set.latency_ms"),
        ({"bandwidth_bps": "fast"}, "set.bandwidth_bps"),
        ({"cut": 1}, "set.cut"),
        ({"jitter_ms": 10**400}, "set.jitter_ms"),
    ],
)
def test_a_link_setting_of_the_wrong_type_is_refused_naming_it(settings: dict[str, object], key: str) -> None:
    with pytest.raises(RequestError) as refused:
        parse_link_request({"op": "set", "settings": settings})
    assert refused.value.key == key


def test_link_settings_of_their_types_are_taken() -> None:
    request = parse_link_request(
        {"op": "set", "settings": {"cut": True, "loss_pct": 5, "bandwidth_bps": None}}
    )
    assert request.applied_to(LinkSettings()) == LinkSettings(cut=True, loss_pct=5.0, bandwidth_bps=None)


def test_a_recorded_frame_without_image_bytes_is_refused() -> None:
    # OpenCV asserts on an empty buffer instead of failing to decode it.
    with pytest.raises(VideoLogError, match="its 0 bytes are not a JPEG image"):
        FrameRecord(0, 0, 0, FrameEncoding.JPEG, 75, b"").decode()


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b'[vehicle]\nid = "\xff"\n', "not valid TOML"),  # not UTF-8
        (b"a = " + b"[" * 5_000, "nested deeper than the parser goes"),
        (b"[sim]\nseed = " + b"9" * 5_000 + b"\n", "not valid TOML"),
        (
            b"[sim]\nseed = 100000000000000000000\n",
            "sim.seed = 100000000000000000000: must be a whole number of 64 bits",
        ),
        (b"[rates]\ncamera = 1" + b"0" * 400 + b"\n", "rates.camera = 1000"),
    ],
)
def test_a_config_file_that_cannot_be_read_is_a_config_error(
    tmp_path: Path, content: bytes, words: str
) -> None:
    path = tmp_path / "ofnav.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=r"ofnav\.toml") as refused:
        load_config(path, environ={})
    assert words in str(refused.value)


def test_an_override_too_long_for_a_number_is_text_and_refused_as_such() -> None:
    # A value TOML cannot read is taken as text, which a number setting refuses by its name.
    environ = {"OFNAV_RATES_CAMERA": "9" * 5_000}
    with pytest.raises(
        ConfigError, match=r"environment OFNAV_RATES_CAMERA \(rates.camera\).*must be a number"
    ):
        load_config(environ=environ, use_file=False)


def test_a_signing_key_file_that_is_no_text_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "radio.key"
    path.write_bytes(b"\xff" * 64)
    with pytest.raises(ConfigError, match=r"radio\.key_file: .* must hold 32 bytes as 64 hex digits"):
        read_signing_key(path)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("a = " + "[" * 5_000, "fuzz.toml: not valid TOML: nested deeper than the parser goes"),
        ("a = " + "9" * 5_000, "fuzz.toml: not valid TOML: Exceeds the limit"),
        (f'name = "x"\nduration_s = {10**400}\n', "fuzz.toml: duration_s: must be a finite number"),
        (
            f'name = "x"\nduration_s = 5.0\n[wind]\nsteady_ned_mps = [{10**400}, 0, 0]\n',
            "fuzz.toml: wind.steady_ned_mps: must be a list of 3 finite numbers",
        ),
    ],
)
def test_a_scenario_that_cannot_be_read_is_a_scenario_error(text: str, words: str) -> None:
    with pytest.raises(ScenarioError) as refused:
        parse_scenario(text, "fuzz.toml")
    assert str(refused.value).startswith(words)


def test_a_reply_number_too_large_for_a_float_is_refused_naming_it() -> None:
    reason = r"CommandReply\.duration_s: must be a float, got an integer of 401 digits"
    with pytest.raises(RequestError, match=reason):
        from_json(CommandReply, {"sent": "take-off", "duration_s": 10**400})


def test_a_view_of_a_hand_made_message_with_an_integer_past_a_float_is_refused_naming_the_field() -> None:
    # The wire carries no such value: a sender's own message can.
    huge = 10**400
    wrench = mavlink.MAVLink_ofnav_actuator_wrench_message(0, huge, [0.0] * 3, 1)
    with pytest.raises(ValueError, match="thrust_n must be a number"):
        ActuatorWrenchMessage.from_message(wrench)
    truth = mavlink.MAVLink_ofnav_sim_truth_message(
        0, [huge, 0.0, 0.0], [0.0] * 3, [1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3, [0.0] * 4, 0.1, 1
    )
    with pytest.raises(ValueError, match="position_ned_m must be numbers"):
        SimTruthMessage.from_message(truth)
    zeros = [0.0] * 9
    flow = mavlink.MAVLink_ofnav_flow_field_message(
        2, 1, 0, [huge, *zeros[1:]], zeros, zeros, zeros, [0] * 9, [0] * 9, [0] * 9, 0
    )
    with pytest.raises(ValueError, match="x_px and y_px must be numbers"):
        FlowFieldMessage.from_message(flow)
