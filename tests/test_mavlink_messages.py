"""The typed view of each dialect message (protocol.mavlink.messages): every one survives the codec,
signed or not, back to an equal view; the dialect has no message without one; and each of the checks
``from_message`` makes refuses its bad value, naming the field."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.camera import N_REGIONS
from protocol.mavlink import messages
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import (
    VIEWS,
    ActuatorWrenchMessage,
    DialectMessage,
    FlowFieldMessage,
    FlowFlags,
    FlowPredictionMessage,
    PredictionMode,
    SimTruthMessage,
    VisionHealth,
    VisionStateMessage,
)

KEY = bytes(range(32))
NAN = math.nan

# --- values a float32 field carries ---------------------------------------------------------------

finite = st.floats(-1e6, 1e6, width=32)
positive = st.floats(0.0, 1e4, exclude_min=True, width=32)
non_negative = st.floats(0.0, 1e4, width=32)
finite_or_nan = st.one_of(finite, st.just(NAN))
non_negative_or_nan = st.one_of(non_negative, st.just(NAN))
anything = st.floats(width=32)  # NaN and the infinities included
uint8 = st.integers(0, 255)
times = st.integers(0, 2**64 - 1)


def arrays(elements: st.SearchStrategy[Any], *shape: int) -> st.SearchStrategy[np.ndarray]:
    size = math.prod(shape)
    return st.lists(elements, min_size=size, max_size=size).map(lambda v: np.array(v).reshape(shape))


@st.composite
def flow_fields(draw: st.DrawFn) -> FlowFieldMessage:
    time_prev_us = draw(st.integers(0, 2**64 - 2))
    flags = draw(arrays(uint8, N_REGIONS))  # undefined bits too: kept, not refused
    valid = (flags & FlowFlags.VALID) != 0
    flow = np.array([[draw(finite if v else finite_or_nan) for _ in range(2)] for v in valid])
    return FlowFieldMessage(
        time_us=draw(st.integers(time_prev_us + 1, 2**64 - 1)),
        time_prev_us=time_prev_us,
        seq=draw(st.integers(0, 2**32 - 1)),
        positions_px=draw(arrays(finite, N_REGIONS, 2)),
        flow_pxps=flow,
        quality=draw(arrays(uint8, N_REGIONS)),
        flags=flags,
        search_radius_px=draw(arrays(uint8, N_REGIONS)),
        prediction_mode=draw(st.sampled_from(PredictionMode)),
    )


@st.composite
def flow_predictions(draw: st.DrawFn) -> FlowPredictionMessage:
    valid = draw(st.booleans())
    return FlowPredictionMessage(
        time_us=draw(times),
        gyro_frd_radps=draw(arrays(finite, 3)),
        velocity_frd_mps=draw(arrays(finite if valid else finite_or_nan, 3)),
        depth_m=draw(arrays(positive if valid else finite_or_nan, N_REGIONS)),
        valid=valid,
    )


vision_states = st.builds(
    VisionStateMessage,
    time_us=times,
    velocity_frd_mps=arrays(finite_or_nan, 3),
    velocity_std_mps=arrays(non_negative_or_nan, 3),
    height_m=finite_or_nan,
    height_std_m=non_negative_or_nan,
    depth_m=arrays(finite_or_nan, N_REGIONS),
    odometer_ne_m=arrays(finite_or_nan, 2),
    nis=non_negative_or_nan,
    vectors_used=st.integers(0, N_REGIONS),
    health=st.integers(0, 2**16 - 1).map(VisionHealth),
)


def _unit_float32(q: np.ndarray) -> np.ndarray:
    return (q / np.linalg.norm(q)).astype(np.float32).astype(float)


sim_truths = st.builds(
    SimTruthMessage,
    time_us=times,
    position_ned_m=arrays(finite, 3),
    velocity_ned_mps=arrays(finite, 3),
    q_wxyz=arrays(st.floats(-1.0, 1.0), 4).filter(lambda q: np.linalg.norm(q) > 0.1).map(_unit_float32),
    rates_frd_radps=arrays(finite, 3),
    wind_ned_mps=arrays(finite, 3),
    rotor_speed_radps=arrays(non_negative, 4),
    camera_height_m=finite,
    on_ground=st.booleans(),
)


@st.composite
def actuator_wrenches(draw: st.DrawFn) -> ActuatorWrenchMessage:
    armed = draw(st.booleans())
    return ActuatorWrenchMessage(
        time_us=draw(times),
        thrust_n=draw(non_negative if armed else anything),  # disarmed, the values mean nothing
        torque_frd_nm=draw(arrays(finite if armed else anything, 3)),
        armed=armed,
    )


STRATEGIES: dict[str, st.SearchStrategy[Any]] = {
    "OFNAV_FLOW_FIELD": flow_fields(),
    "OFNAV_FLOW_PREDICTION": flow_predictions(),
    "OFNAV_VISION_STATE": vision_states,
    "OFNAV_SIM_TRUTH": sim_truths,
    "OFNAV_ACTUATOR_WRENCH": actuator_wrenches(),
}


class FakeTime:
    def __init__(self) -> None:
        self.now = 1_000_000

    def __call__(self) -> int:
        self.now += 1
        return self.now


def through_the_codec(message: mavlink.MAVLink_message, signed: bool) -> mavlink.MAVLink_message:
    key = KEY if signed else None
    clock = FakeTime()
    tx = MavlinkCodec(255, 190, signing_key=key, signing_timestamp=clock)
    rx = MavlinkCodec(1, 1, signing_key=key, signing_timestamp=clock)
    decoded = rx.decode(tx.encode(message))
    assert decoded is not None, rx.stats.last_error
    assert rx.stats.received == 1 and rx.stats.dropped == 0
    return decoded


# --- round trips ------------------------------------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("name", sorted(STRATEGIES))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_dialect_message_round_trips_to_an_equal_view(
    name: str, signed: bool, data: st.DataObject
) -> None:
    view = data.draw(STRATEGIES[name])
    decoded = through_the_codec(view.to_message(), signed)
    assert decoded.get_type() == name
    back = VIEWS[name].from_message(decoded)
    assert back == view
    assert type(back) is type(view)


def test_the_round_trip_keeps_nan_and_the_enums() -> None:
    field = FlowFieldMessage(
        time_us=2_100_000,
        time_prev_us=2_000_000,
        seq=4,
        positions_px=np.zeros((N_REGIONS, 2)),
        flow_pxps=np.full((N_REGIONS, 2), NAN),
        quality=np.zeros(N_REGIONS, dtype=np.uint8),
        flags=np.full(N_REGIONS, FlowFlags.LOW_TEXTURE),
        search_radius_px=np.full(N_REGIONS, 12),
        prediction_mode=PredictionMode.ROTATION,
    )
    back = FlowFieldMessage.from_message(through_the_codec(field.to_message(), signed=True))
    assert np.isnan(back.flow_pxps).all() and not back.valid.any()
    assert back.prediction_mode is PredictionMode.ROTATION
    assert back.interval_s == pytest.approx(0.1) and back.mid_time_us == 2_050_000
    # Equal means every field equal.
    assert dataclasses.replace(field, seq=5) != field
    assert dataclasses.replace(field, flow_pxps=np.zeros((N_REGIONS, 2))) != field


def test_views_are_read_only_copies() -> None:
    gyro = np.array([0.1, 0.2, 0.3])
    prediction = FlowPredictionMessage(1, gyro, np.zeros(3), np.ones(N_REGIONS), True)
    gyro[0] = 9.0
    assert prediction.gyro_frd_radps[0] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="read-only"):
        prediction.gyro_frd_radps[0] = 1.0
    assert gyro.flags.writeable  # the caller's array is left as it was


# --- the dialect has no message without a view ------------------------------------------------------


def test_every_ofnav_message_of_the_dialect_has_its_view() -> None:
    dialect = {cls.msgname: cls for cls in mavlink.mavlink_map.values() if cls.msgname.startswith("OFNAV_")}
    assert len(dialect) >= 5
    missing = sorted(set(dialect) - set(VIEWS))
    assert not missing, f"dialect messages without a dataclass in protocol.mavlink.messages: {missing}"
    for name, view in VIEWS.items():
        assert view.wire is dialect[name]
        assert name in STRATEGIES, f"{view.__name__} has no strategy in this test"
    defined = {
        obj
        for obj in vars(messages).values()
        if isinstance(obj, type) and issubclass(obj, DialectMessage) and obj is not DialectMessage
    }
    assert defined == set(VIEWS.values())


def test_the_enums_are_the_dialect_s() -> None:
    for enum, name in ((FlowFlags, "OFNAV_FLOW_FLAGS"), (PredictionMode, "OFNAV_PREDICTION_MODE"),
                       (VisionHealth, "OFNAV_VISION_HEALTH")):  # fmt: skip
        entries = {
            e.name.removeprefix(f"{name}_"): value
            for value, e in mavlink.enums[name].items()
            if not e.name.endswith("_ENUM_END")
        }
        assert {member.name: member.value for member in enum} == entries


# --- each check refuses its bad value ---------------------------------------------------------------


def good(name: str) -> mavlink.MAVLink_message:
    """A valid message of each kind, as pymavlink objects to spoil."""
    views: dict[str, DialectMessage] = {
        "OFNAV_FLOW_FIELD": FlowFieldMessage(
            200_000,
            100_000,
            1,
            np.zeros((N_REGIONS, 2)),
            np.ones((N_REGIONS, 2)),
            np.full(N_REGIONS, 200),
            np.full(N_REGIONS, FlowFlags.VALID),
            np.full(N_REGIONS, 3),
            PredictionMode.FULL,
        ),
        "OFNAV_FLOW_PREDICTION": FlowPredictionMessage(
            100_000, np.zeros(3), np.zeros(3), np.full(N_REGIONS, 1.5), True
        ),
        "OFNAV_VISION_STATE": VisionStateMessage(
            100_000,
            np.zeros(3),
            np.full(3, 0.1),
            1.5,
            0.05,
            np.full(N_REGIONS, 1.5),
            np.zeros(2),
            3.0,
            9,
            VisionHealth.INITIALISED | VisionHealth.FLOW_OK,
        ),
        "OFNAV_SIM_TRUTH": SimTruthMessage(
            100_000,
            np.array([0.0, 0.0, -1.5]),
            np.zeros(3),
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            np.zeros(3),
            np.full(4, 400.0),
            1.5,
            False,
        ),
        "OFNAV_ACTUATOR_WRENCH": ActuatorWrenchMessage(100_000, 6.0, np.zeros(3), True),
    }
    return views[name].to_message()


def replaced_item(field: str, index: int, value: Any) -> Callable[[Any], None]:
    def spoil(m: Any) -> None:
        values = list(getattr(m, field))
        values[index] = value
        setattr(m, field, values)

    return spoil


def replaced(field: str, value: Any) -> Callable[[Any], None]:
    return lambda m: setattr(m, field, value)


#: (message, how to spoil it, whether the spoilt message still goes through the codec, error text).
BAD = [
    ("OFNAV_FLOW_FIELD", replaced("time_prev_usec", 200_000), True, "time_us 200000 must be after"),
    ("OFNAV_FLOW_FIELD", replaced("time_prev_usec", 300_000), True, "must be after time_prev_us"),
    ("OFNAV_FLOW_FIELD", replaced("x_px", [0.0] * 8), False, r"x_px must have shape \(9,\)"),
    ("OFNAV_FLOW_FIELD", replaced("flow_y_pxps", [0.0] * 10), False, r"flow_y_pxps must have shape \(9,\)"),
    ("OFNAV_FLOW_FIELD", replaced_item("y_px", 2, NAN), True, "positions_px must be finite"),
    ("OFNAV_FLOW_FIELD", replaced_item("flow_x_pxps", 3, math.inf), True, "flow_pxps must be finite or NaN"),
    ("OFNAV_FLOW_FIELD", replaced_item("flow_x_pxps", 3, NAN), True, "finite where the VALID flag"),
    ("OFNAV_FLOW_FIELD", replaced("quality", [255] * 8), False, r"quality must have shape \(9,\)"),
    ("OFNAV_FLOW_FIELD", replaced("flags", ["valid"] * 9), False, "flags must be integers"),
    (
        "OFNAV_FLOW_FIELD",
        replaced_item("search_radius_px", 0, 300),
        False,
        "search_radius_px must be integers",
    ),
    ("OFNAV_FLOW_FIELD", replaced("prediction_mode", 7), True, "prediction_mode must be one of 0 .NONE."),
    ("OFNAV_FLOW_FIELD", replaced("seq", -1), False, "seq must be within"),
    ("OFNAV_FLOW_FIELD", replaced("time_usec", 2.5e5), False, "time_us must be an integer"),
    ("OFNAV_FLOW_PREDICTION", replaced_item("gyro_frd_radps", 1, NAN), True, "gyro_frd_radps must be finite"),
    (
        "OFNAV_FLOW_PREDICTION",
        replaced_item("velocity_frd_mps", 0, NAN),
        True,
        "velocity_frd_mps must be finite when valid",
    ),
    ("OFNAV_FLOW_PREDICTION", replaced_item("depth_m", 4, 0.0), True, "depth_m must be positive and finite"),
    ("OFNAV_FLOW_PREDICTION", replaced("depth_m", [1.0] * 8), False, r"depth_m must have shape \(9,\)"),
    ("OFNAV_FLOW_PREDICTION", replaced("valid", 2), True, "valid must be 0 or 1"),
    ("OFNAV_VISION_STATE", replaced_item("velocity_frd_mps", 0, -math.inf), True, "velocity_frd_mps must be"),
    (
        "OFNAV_VISION_STATE",
        replaced_item("velocity_std_mps", 2, -0.1),
        True,
        "velocity_std_mps must be non-neg",
    ),
    ("OFNAV_VISION_STATE", replaced("height_m", math.inf), True, "height_m must be finite or NaN"),
    ("OFNAV_VISION_STATE", replaced("height_std_m", -1.0), True, "height_std_m must be non-negative"),
    ("OFNAV_VISION_STATE", replaced_item("depth_m", 8, math.inf), True, "depth_m must be finite or NaN"),
    (
        "OFNAV_VISION_STATE",
        replaced("odometer_ne_m", [0.0] * 3),
        False,
        r"odometer_ne_m must have shape \(2,\)",
    ),
    ("OFNAV_VISION_STATE", replaced("nis", -2.0), True, "nis must be non-negative or NaN"),
    ("OFNAV_VISION_STATE", replaced("vectors_used", 10), True, "vectors_used must be at most 9"),
    ("OFNAV_VISION_STATE", replaced("health", -1), False, "health must be within"),
    ("OFNAV_SIM_TRUTH", replaced_item("position_ned_m", 2, NAN), True, "position_ned_m must be finite"),
    ("OFNAV_SIM_TRUTH", replaced("q_wxyz", [1.0, 0.1, 0.0, 0.0]), True, "q_wxyz must be a unit quaternion"),
    (
        "OFNAV_SIM_TRUTH",
        replaced("rotor_speed_radps", [1.0] * 3),
        False,
        r"rotor_speed_radps must have shape",
    ),
    ("OFNAV_SIM_TRUTH", replaced_item("wind_ned_mps", 0, math.inf), True, "wind_ned_mps must be finite"),
    ("OFNAV_SIM_TRUTH", replaced("camera_height_m", NAN), True, "camera_height_m must be finite"),
    ("OFNAV_SIM_TRUTH", replaced("on_ground", 3), True, "on_ground must be 0 or 1"),
    ("OFNAV_ACTUATOR_WRENCH", replaced("thrust_n", NAN), True, "thrust_n must be finite and non-negative"),
    ("OFNAV_ACTUATOR_WRENCH", replaced("thrust_n", -1.0), True, "thrust_n must be finite and non-negative"),
    (
        "OFNAV_ACTUATOR_WRENCH",
        replaced_item("torque_frd_nm", 2, math.inf),
        True,
        "torque_frd_nm must be finite when armed",
    ),
    ("OFNAV_ACTUATOR_WRENCH", replaced("armed", 255), True, "armed must be 0 or 1"),
    (
        "OFNAV_ACTUATOR_WRENCH",
        replaced("torque_frd_nm", ["a", "b", "c"]),
        False,
        "torque_frd_nm must be numbers",
    ),
]


@pytest.mark.parametrize(("name", "spoil", "on_the_wire", "error"), BAD, ids=[b[3] for b in BAD])
def test_each_check_refuses_its_bad_value(
    name: str, spoil: Callable[[Any], None], on_the_wire: bool, error: str
) -> None:
    message = good(name)
    assert VIEWS[name].from_message(message) is not None  # good as made
    spoil(message)
    if on_the_wire:
        message = through_the_codec(message, signed=False)
    with pytest.raises(ValueError, match=error):
        VIEWS[name].from_message(message)


def test_a_view_reads_only_its_own_message() -> None:
    with pytest.raises(ValueError, match="FlowFieldMessage reads OFNAV_FLOW_FIELD, not OFNAV_SIM_TRUTH"):
        FlowFieldMessage.from_message(good("OFNAV_SIM_TRUTH"))


def test_what_the_wire_cannot_carry_cannot_be_made() -> None:
    with pytest.raises(ValueError, match="thrust_n must be within a float32's range"):
        ActuatorWrenchMessage(0, 1e39, np.zeros(3), False)
    with pytest.raises(ValueError, match="time_us must be within"):
        ActuatorWrenchMessage(2**64, 1.0, np.zeros(3), True)
    with pytest.raises(ValueError, match="vectors_used must be an integer"):
        VisionStateMessage(
            0, np.zeros(3), np.zeros(3), 1.0, 0.1, np.ones(9), np.zeros(2), 1.0, True, VisionHealth(0)
        )
    # Disarmed, the wrench means nothing: any value goes (the motors stop).
    stop = ActuatorWrenchMessage(0, NAN, np.full(3, math.inf), False)
    assert ActuatorWrenchMessage.from_message(through_the_codec(stop.to_message(), signed=True)) == stop
