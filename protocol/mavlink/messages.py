"""One typed view per ofnav dialect message (``ofnav.xml``), shared by the sender and the receiver.

Each message of the dialect has here a frozen dataclass named after it (OFNAV_FLOW_FIELD is
:class:`FlowFieldMessage`, and so on), with numpy arrays of stated shapes and the unit in every field
name, ``to_message()`` giving the pymavlink message to encode and ``from_message(m)`` reading a
decoded one. The enums both sides use (OFNAV_FLOW_FLAGS, OFNAV_PREDICTION_MODE, OFNAV_VISION_HEALTH)
are here too, as :class:`FlowFlags`, :class:`PredictionMode` and :class:`VisionHealth`.

A view is checked when it is made, whichever way: what the wire cannot guarantee (array lengths of a
message made by hand, an interval that goes forward, a known enum value, a flag that is 0 or 1,
finite values where the meaning needs them, values a float32 or an unsigned field can carry) raises
ValueError naming the field, so a receiver counts and drops a bad message and a sender cannot send
one. Arrays are float64 copies (of the wire's float32 values after a decode), read-only like the
rest of the view; two views are equal when every field is, NaN equal to NaN.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, Self, TypeVar

import numpy as np

from protocol.camera import N_REGIONS
from protocol.mavlink import ofnav as mavlink

Wire = TypeVar("Wire", bound=mavlink.MAVLink_message)

#: The VALID bit of OFNAV_FLOW_FLAGS as an int (faster than the IntFlag in a loop).
_VALID = mavlink.OFNAV_FLOW_FLAGS_VALID
#: The largest magnitude a float32 field carries.
_FLOAT32_MAX = float(np.finfo(np.float32).max)
#: How far from 1 the norm of a wire quaternion may be (float32 rounding is ~1e-7).
_UNIT_QUATERNION_TOLERANCE = 1e-3


class FlowFlags(IntFlag):
    """Per-vector flags of OFNAV_FLOW_FIELD (OFNAV_FLOW_FLAGS)."""

    VALID = mavlink.OFNAV_FLOW_FLAGS_VALID
    OUT_OF_IMAGE = mavlink.OFNAV_FLOW_FLAGS_OUT_OF_IMAGE
    LOW_TEXTURE = mavlink.OFNAV_FLOW_FLAGS_LOW_TEXTURE
    SEARCH_ENLARGED = mavlink.OFNAV_FLOW_FLAGS_SEARCH_ENLARGED
    GATED = mavlink.OFNAV_FLOW_FLAGS_GATED
    LK_NOT_CONVERGED = mavlink.OFNAV_FLOW_FLAGS_LK_NOT_CONVERGED


class PredictionMode(IntEnum):
    """How the ground predicted the search centres of a flow field (OFNAV_PREDICTION_MODE; the
    fallbacks are described in :mod:`ground.flow.prediction`)."""

    NONE = mavlink.OFNAV_PREDICTION_MODE_NONE
    ROTATION = mavlink.OFNAV_PREDICTION_MODE_ROTATION
    FULL = mavlink.OFNAV_PREDICTION_MODE_FULL


class VisionHealth(IntFlag):
    """Health flags of OFNAV_VISION_STATE (OFNAV_VISION_HEALTH)."""

    INITIALISED = mavlink.OFNAV_VISION_HEALTH_INITIALISED
    FLOW_OK = mavlink.OFNAV_VISION_HEALTH_FLOW_OK
    COASTING = mavlink.OFNAV_VISION_HEALTH_COASTING
    UNHEALTHY = mavlink.OFNAV_VISION_HEALTH_UNHEALTHY


# ------------------------------------------------------------------------------------------ checks


def _unsigned(name: str, value: Any, bits: int) -> int:
    """``value`` as an int that an unsigned field of ``bits`` bits carries, else ValueError."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    number = int(value)
    if not 0 <= number < 1 << bits:
        raise ValueError(f"{name} must be within [0, 2^{bits}), got {number}")
    return number


def _flag(name: str, value: Any) -> bool:
    """A 0/1 field as a bool (True and False taken as they are), else ValueError."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if _unsigned(name, value, 8) not in (0, 1):
        raise ValueError(f"{name} must be 0 or 1, got {value!r}")
    return bool(value)


def _enum(name: str, enum: type[IntEnum], value: Any) -> Any:
    try:
        return enum(_unsigned(name, value, 8))
    except ValueError as error:
        known = ", ".join(f"{e.value} ({e.name})" for e in enum)
        raise ValueError(f"{name} must be one of {known}, got {value!r}") from error


@dataclass(frozen=True)
class _Allowed:
    """What a float field allows: ``test`` on each value (within float32's range, which NaN fails as
    it fails every comparison), ``meaning`` for the error."""

    test: Callable[[float], bool]
    meaning: str


_FINITE = _Allowed(lambda v: -_FLOAT32_MAX <= v <= _FLOAT32_MAX, "finite")
#: NaN says "not known"; an infinity is never meant.
_FINITE_OR_NAN = _Allowed(lambda v: v != v or -_FLOAT32_MAX <= v <= _FLOAT32_MAX, "finite or NaN")
_NON_NEGATIVE_OR_NAN = _Allowed(lambda v: v != v or 0.0 <= v <= _FLOAT32_MAX, "non-negative or NaN")
_NON_NEGATIVE = _Allowed(lambda v: 0.0 <= v <= _FLOAT32_MAX, "finite and non-negative")
_POSITIVE = _Allowed(lambda v: 0.0 < v <= _FLOAT32_MAX, "positive and finite")
#: Anything a float32 carries: NaN and the infinities too, not a finite value beyond its range.
_CARRIED = _Allowed(lambda v: not _FLOAT32_MAX < abs(v) < math.inf, "within a float32's range")


def _floats(name: str, value: Any, shape: tuple[int, ...], allowed: _Allowed, when: str = "") -> np.ndarray:
    """A read-only float64 copy of ``value`` of ``shape`` whose every value is ``allowed`` (``when``
    says when, for the error), else ValueError. The checks loop over Python floats: for arrays of a few
    values, faster than numpy's calls."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"{name} must be numbers, got {value!r}") from error
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not all(map(allowed.test, array.ravel().tolist())):
        raise ValueError(f"{name} must be {allowed.meaning}{when} (float32), got {array}")
    _read_only(array)
    return array


def _read_only(array: np.ndarray) -> None:
    # setflags, not ``flags.writeable = False``: on numpy 2 the attribute's setter costs about 0.5 us,
    # the call 0.3 us, and views are made some 200 times a simulated second, 6 arrays in some.
    array.setflags(write=False)


def _float(name: str, value: Any, allowed: _Allowed, when: str = "") -> float:
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError) as error:  # OverflowError: an int past a float's range
        raise ValueError(f"{name} must be a number, got {value!r}") from error
    if not allowed.test(number):
        raise ValueError(f"{name} must be {allowed.meaning}{when} (float32), got {number}")
    return number


def _columns(x_name: str, x: Any, y_name: str, y: Any) -> np.ndarray:
    """(9, 2) float64 from the wire's two arrays of 9 (x, y), else ValueError naming the one wrong."""
    for name, values in ((x_name, x), (y_name, y)):
        length = len(values) if isinstance(values, list | tuple | np.ndarray) else None
        if length != N_REGIONS:
            raise ValueError(f"{name} must have shape ({N_REGIONS},), got {np.shape(values)}")
    try:
        return np.array((x, y), dtype=np.float64).T
    except (TypeError, ValueError, OverflowError) as error:
        raise ValueError(f"{x_name} and {y_name} must be numbers, got {x!r}, {y!r}") from error


def _uint8s(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only uint8 copy of ``value`` of ``shape``, else ValueError."""
    array = np.array(value)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype != np.uint8:
        if array.dtype.kind not in "iu" or array.min() < 0 or array.max() > 255:
            raise ValueError(f"{name} must be integers within [0, 255], got {array}")
        array = array.astype(np.uint8)
    _read_only(array)
    return array


#: The attribute of a decoded pymavlink message through which the copies of one packet's message share
#: their typed views (:func:`share_views`).
_SHARED_VIEWS = "_ofnav_shared_views"


def share_views(message: mavlink.MAVLink_message, views: dict[type, Any]) -> None:
    """Let ``message`` share the typed views kept in ``views`` with the other copies of the same
    packet's message: for :mod:`protocol.mavlink.packet_memo` only, which gives such copies only for
    packets this process encoded, so a message from anywhere else is always read and checked."""
    setattr(message, _SHARED_VIEWS, views)


def _set(view: object, **values: Any) -> None:
    for name, value in values.items():
        object.__setattr__(view, name, value)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if a.dtype.kind == "f" or b.dtype.kind == "f":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


class DialectMessage:
    """What the typed views share: ``wire``, their pymavlink class; ``from_message``; equality field by
    field, arrays by value, NaN equal to NaN (views are not hashable)."""

    #: The pymavlink class of the message.
    wire: ClassVar[type[mavlink.MAVLink_message]]
    #: Set on each view by @dataclass (declared for the type checker).
    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))

    @classmethod
    def from_message(cls, message: mavlink.MAVLink_message) -> Self:
        """The view of a decoded message of ``wire``; ValueError naming the field that is wrong (or
        for a message of another kind).

        The receivers of one packet of this process (:mod:`protocol.mavlink.packet_memo`) share its
        view: it is made and checked for the first, and handed to the others as it is (views are
        read-only). Any other message is read and checked each time.
        """
        shared: dict[type, DialectMessage] | None = getattr(message, _SHARED_VIEWS, None)
        if shared is None:
            return cls._read(message)
        view = shared.get(cls)
        if view is None:
            # A message that fails its checks raises here for each receiver, with the same words.
            view = shared[cls] = cls._read(message)
        assert isinstance(view, cls), "the views are kept by their class"
        return view

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> Self:
        """The view of ``message``, read and checked (:meth:`from_message`)."""
        raise NotImplementedError

    def to_message(self) -> mavlink.MAVLink_message:
        """The pymavlink message of this view, to encode."""
        raise NotImplementedError

    @classmethod
    def _wire_of(cls, message: object, kind: type[Wire]) -> Wire:
        """``message`` as the pymavlink message ``kind`` this view reads, else ValueError."""
        if not isinstance(message, kind):
            name = message.get_type() if isinstance(message, mavlink.MAVLink_message) else type(message)
            raise ValueError(f"{cls.__name__} reads {kind.msgname}, not {name}")
        return message


def _floats_list(array: np.ndarray) -> list[float]:
    return array.ravel().tolist()


# ---------------------------------------------------------------------------------------- messages


@dataclass(frozen=True, eq=False)
class FlowFieldMessage(DialectMessage):
    """OFNAV_FLOW_FIELD: the optic flow at the 9 image regions between two video frames (ground to
    vehicle, 10 Hz). What the vehicle's estimator relies on:

    - ``time_us`` and ``time_prev_us`` are the times of the newer and the older frame (the middle of
      each exposure) [us]; the flow is the displacement between the two divided by their interval:
      flow [px/s] = d / (time_us - time_prev_us). The interval goes forward.
    - ``positions_px`` (9, 2) are the positions of the vectors in the NEWER frame, in centred image
      coordinates (origin at the principal point, x to the right, y down the image, pixels;
      :mod:`protocol.camera`); the ground measures at the 9 region centres of
      :func:`protocol.camera.CameraModel.region_centres_xy` snapped to the nearest pixel centre (half
      a pixel off at most), which do not move from one message to the next. Always finite.
    - d is the displacement of the scene point seen at (x, y) in the newer frame since the older one:
      it was at (x, y) - d.
    - ``flow_pxps`` (9, 2) is the ground's filtered flow (the per-vector Kalman filter, eq. 12) [px/s];
      NaN, and the VALID flag clear, where the vector is not to be used; finite wherever VALID is set.
    - ``quality`` (9,) uint8, 0 (none) to 255 (best); ``flags`` (9,) uint8 of :class:`FlowFlags` say
      why a vector is not valid (bits the dialect does not define are kept, and mean nothing yet).
    - ``search_radius_px`` (9,) uint8 is the final block-matching radius [px] and ``prediction_mode``
      how the search centres were predicted (:class:`PredictionMode`).
    - ``seq`` is the flow field's sequence number (uint32, wrapping).
    """

    time_us: int
    time_prev_us: int
    seq: int
    positions_px: np.ndarray
    flow_pxps: np.ndarray
    quality: np.ndarray
    flags: np.ndarray
    search_radius_px: np.ndarray
    prediction_mode: PredictionMode

    wire: ClassVar[type[mavlink.MAVLink_message]] = mavlink.MAVLink_ofnav_flow_field_message

    def __post_init__(self) -> None:
        time_us = _unsigned("time_us", self.time_us, 64)
        time_prev_us = _unsigned("time_prev_us", self.time_prev_us, 64)
        if time_us <= time_prev_us:
            raise ValueError(f"time_us {time_us} must be after time_prev_us {time_prev_us}")
        positions = _floats("positions_px", self.positions_px, (N_REGIONS, 2), _FINITE)
        flow = _floats("flow_pxps", self.flow_pxps, (N_REGIONS, 2), _FINITE_OR_NAN)
        flags = _uint8s("flags", self.flags, (N_REGIONS,))
        for (x, y), bits in zip(flow.tolist(), flags.tolist(), strict=True):
            if bits & _VALID and not (_FINITE.test(x) and _FINITE.test(y)):
                raise ValueError(f"flow_pxps must be finite where the VALID flag is set, got {flow}")
        _set(
            self,
            time_us=time_us,
            time_prev_us=time_prev_us,
            seq=_unsigned("seq", self.seq, 32),
            positions_px=positions,
            flow_pxps=flow,
            quality=_uint8s("quality", self.quality, (N_REGIONS,)),
            flags=flags,
            search_radius_px=_uint8s("search_radius_px", self.search_radius_px, (N_REGIONS,)),
            prediction_mode=_enum("prediction_mode", PredictionMode, self.prediction_mode),
        )

    @property
    def interval_s(self) -> float:
        """The frame interval [s]."""
        return (self.time_us - self.time_prev_us) / 1e6

    @property
    def mid_time_us(self) -> int:
        """The middle of the frame interval, the time the flow holds for [us]."""
        return (self.time_us + self.time_prev_us) // 2

    @property
    def valid(self) -> np.ndarray:
        """(9,) bool: the VALID flag of each vector."""
        # Annotated: numpy's stubs type comparisons as Any.
        valid: np.ndarray = (self.flags & FlowFlags.VALID) != 0
        return valid

    def to_message(self) -> mavlink.MAVLink_ofnav_flow_field_message:
        return mavlink.MAVLink_ofnav_flow_field_message(
            self.time_us,
            self.time_prev_us,
            self.seq,
            _floats_list(self.positions_px[:, 0]),
            _floats_list(self.positions_px[:, 1]),
            _floats_list(self.flow_pxps[:, 0]),
            _floats_list(self.flow_pxps[:, 1]),
            self.quality.tolist(),
            self.flags.tolist(),
            self.search_radius_px.tolist(),
            int(self.prediction_mode),
        )

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> FlowFieldMessage:
        """The view of a decoded OFNAV_FLOW_FIELD; ValueError naming the field that is wrong."""
        m = cls._wire_of(message, mavlink.MAVLink_ofnav_flow_field_message)
        return cls(
            time_us=m.time_usec,
            time_prev_us=m.time_prev_usec,
            seq=m.seq,
            positions_px=_columns("x_px", m.x_px, "y_px", m.y_px),
            flow_pxps=_columns("flow_x_pxps", m.flow_x_pxps, "flow_y_pxps", m.flow_y_pxps),
            quality=np.asarray(m.quality),
            flags=np.asarray(m.flags),
            search_radius_px=np.asarray(m.search_radius_px),
            prediction_mode=_enum("prediction_mode", PredictionMode, m.prediction_mode),
        )


@dataclass(frozen=True, eq=False)
class FlowPredictionMessage(DialectMessage):
    """OFNAV_FLOW_PREDICTION: the vehicle's prediction for the ground's next flow field (vehicle to
    ground, paper section 3.1): the search centres follow from eq. 14 with these values
    (:mod:`ground.flow.prediction`).

    Attributes:
        time_us: the time the values hold for [us] (the vehicle's latest IMU sample).
        gyro_frd_radps: (3,) bias-corrected angular rate, body FRD [rad/s]; finite.
        velocity_frd_mps: (3,) predicted velocity of the body, body FRD [m/s].
        depth_m: (9,) predicted depth of each region along the optical axis [m], regions in the
            order of :func:`protocol.camera.CameraModel.region_centres_xy`.
        valid: True when the velocity and the depths are usable (then finite, the depths positive);
            False when only the rates are (the velocity and depths may then be NaN).
    """

    time_us: int
    gyro_frd_radps: np.ndarray
    velocity_frd_mps: np.ndarray
    depth_m: np.ndarray
    valid: bool

    wire: ClassVar[type[mavlink.MAVLink_message]] = mavlink.MAVLink_ofnav_flow_prediction_message

    def __post_init__(self) -> None:
        valid = _flag("valid", self.valid)
        gyro = _floats("gyro_frd_radps", self.gyro_frd_radps, (3,), _FINITE)
        if valid:
            velocity = _floats("velocity_frd_mps", self.velocity_frd_mps, (3,), _FINITE, " when valid")
            depth = _floats("depth_m", self.depth_m, (N_REGIONS,), _POSITIVE, " when valid")
        else:
            velocity = _floats("velocity_frd_mps", self.velocity_frd_mps, (3,), _FINITE_OR_NAN)
            depth = _floats("depth_m", self.depth_m, (N_REGIONS,), _FINITE_OR_NAN)
        _set(
            self,
            time_us=_unsigned("time_us", self.time_us, 64),
            gyro_frd_radps=gyro,
            velocity_frd_mps=velocity,
            depth_m=depth,
            valid=valid,
        )

    def to_message(self) -> mavlink.MAVLink_ofnav_flow_prediction_message:
        return mavlink.MAVLink_ofnav_flow_prediction_message(
            self.time_us,
            _floats_list(self.gyro_frd_radps),
            _floats_list(self.velocity_frd_mps),
            _floats_list(self.depth_m),
            int(self.valid),
        )

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> FlowPredictionMessage:
        """The view of a decoded OFNAV_FLOW_PREDICTION; ValueError naming the field that is wrong."""
        m = cls._wire_of(message, mavlink.MAVLink_ofnav_flow_prediction_message)
        return cls(
            time_us=m.time_usec,
            gyro_frd_radps=np.asarray(m.gyro_frd_radps),
            velocity_frd_mps=np.asarray(m.velocity_frd_mps),
            depth_m=np.asarray(m.depth_m),
            valid=_flag("valid", m.valid),
        )


@dataclass(frozen=True, eq=False)
class VisionStateMessage(DialectMessage):
    """OFNAV_VISION_STATE: the vision estimator's state (vehicle to ground, at the telemetry rate).
    NaN in a float field means the estimator does not know it; an infinity is never sent.

    Attributes:
        time_us: time of the estimate [us] (the vehicle's sensor clock).
        velocity_frd_mps: (3,) velocity of the body, body FRD [m/s].
        velocity_std_mps: (3,) standard deviation of each velocity component [m/s], >= 0.
        height_m: height of the body origin above the ground [m].
        height_std_m: its standard deviation [m], >= 0.
        depth_m: (9,) estimated depth of each region along the optical axis [m].
        odometer_ne_m: (2,) the flown visual odometer's position, north and east of the take-off
            point [m].
        nis: normalised innovation squared of the last flow update, >= 0 (NaN before the first).
        vectors_used: flow vectors used in the last flow update, 0 to 9.
        health: :class:`VisionHealth` flags (bits the dialect does not define are kept).
    """

    time_us: int
    velocity_frd_mps: np.ndarray
    velocity_std_mps: np.ndarray
    height_m: float
    height_std_m: float
    depth_m: np.ndarray
    odometer_ne_m: np.ndarray
    nis: float
    vectors_used: int
    health: VisionHealth

    wire: ClassVar[type[mavlink.MAVLink_message]] = mavlink.MAVLink_ofnav_vision_state_message

    def __post_init__(self) -> None:
        vectors_used = _unsigned("vectors_used", self.vectors_used, 8)
        if vectors_used > N_REGIONS:
            raise ValueError(f"vectors_used must be at most {N_REGIONS}, got {vectors_used}")
        _set(
            self,
            time_us=_unsigned("time_us", self.time_us, 64),
            velocity_frd_mps=_floats("velocity_frd_mps", self.velocity_frd_mps, (3,), _FINITE_OR_NAN),
            velocity_std_mps=_floats("velocity_std_mps", self.velocity_std_mps, (3,), _NON_NEGATIVE_OR_NAN),
            height_m=_float("height_m", self.height_m, _FINITE_OR_NAN),
            height_std_m=_float("height_std_m", self.height_std_m, _NON_NEGATIVE_OR_NAN),
            depth_m=_floats("depth_m", self.depth_m, (N_REGIONS,), _FINITE_OR_NAN),
            odometer_ne_m=_floats("odometer_ne_m", self.odometer_ne_m, (2,), _FINITE_OR_NAN),
            nis=_float("nis", self.nis, _NON_NEGATIVE_OR_NAN),
            vectors_used=vectors_used,
            health=VisionHealth(_unsigned("health", self.health, 16)),
        )

    def to_message(self) -> mavlink.MAVLink_ofnav_vision_state_message:
        return mavlink.MAVLink_ofnav_vision_state_message(
            self.time_us,
            _floats_list(self.velocity_frd_mps),
            _floats_list(self.velocity_std_mps),
            self.height_m,
            self.height_std_m,
            _floats_list(self.depth_m),
            _floats_list(self.odometer_ne_m),
            self.nis,
            self.vectors_used,
            int(self.health),
        )

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> VisionStateMessage:
        """The view of a decoded OFNAV_VISION_STATE; ValueError naming the field that is wrong."""
        m = cls._wire_of(message, mavlink.MAVLink_ofnav_vision_state_message)
        return cls(
            time_us=m.time_usec,
            velocity_frd_mps=np.asarray(m.velocity_frd_mps),
            velocity_std_mps=np.asarray(m.velocity_std_mps),
            height_m=m.height_m,
            height_std_m=m.height_std_m,
            depth_m=np.asarray(m.depth_m),
            odometer_ne_m=np.asarray(m.odometer_ne_m),
            nis=m.nis,
            vectors_used=m.vectors_used,
            health=VisionHealth(_unsigned("health", m.health, 16)),
        )


@dataclass(frozen=True, eq=False)
class SimTruthMessage(DialectMessage):
    """OFNAV_SIM_TRUTH: the simulator's ground truth (simulator to ground, for evaluation and display
    only; the flight software never reads it). Every value is finite: the simulator knows its state.

    Attributes:
        time_us: simulation time [us].
        position_ned_m: (3,) centre of mass, world NED (origin on the ground below the take-off
            point) [m]; the height above the ground is -position_ned_m[2].
        velocity_ned_mps: (3,) velocity of the centre of mass, world NED [m/s].
        q_wxyz: (4,) attitude quaternion (w, x, y, z) turning body FRD vectors into world NED ones;
            of unit norm (within 1e-3).
        rates_frd_radps: (3,) angular velocity, body FRD [rad/s].
        wind_ned_mps: (3,) wind at the vehicle, world NED [m/s].
        rotor_speed_radps: (4,) rotor speeds [rad/s], in the simulator's rotor order.
        camera_height_m: height of the camera's centre of projection above the ground [m].
        on_ground: the vehicle rests on the ground.
    """

    time_us: int
    position_ned_m: np.ndarray
    velocity_ned_mps: np.ndarray
    q_wxyz: np.ndarray
    rates_frd_radps: np.ndarray
    wind_ned_mps: np.ndarray
    rotor_speed_radps: np.ndarray
    camera_height_m: float
    on_ground: bool

    wire: ClassVar[type[mavlink.MAVLink_message]] = mavlink.MAVLink_ofnav_sim_truth_message

    def __post_init__(self) -> None:
        arrays = {
            "position_ned_m": 3,
            "velocity_ned_mps": 3,
            "q_wxyz": 4,
            "rates_frd_radps": 3,
            "wind_ned_mps": 3,
            "rotor_speed_radps": 4,
        }
        values: dict[str, Any] = {}
        for name, length in arrays.items():
            values[name] = _floats(name, getattr(self, name), (length,), _FINITE)
        norm = math.hypot(*values["q_wxyz"].tolist())
        if abs(norm - 1.0) > _UNIT_QUATERNION_TOLERANCE:
            raise ValueError(f"q_wxyz must be a unit quaternion, got {values['q_wxyz']} (norm {norm})")
        _set(
            self,
            time_us=_unsigned("time_us", self.time_us, 64),
            camera_height_m=_float("camera_height_m", self.camera_height_m, _FINITE),
            on_ground=_flag("on_ground", self.on_ground),
            **values,
        )

    @property
    def height_m(self) -> float:
        """Height of the centre of mass above the ground [m]."""
        return float(-self.position_ned_m[2])

    def to_message(self) -> mavlink.MAVLink_ofnav_sim_truth_message:
        return mavlink.MAVLink_ofnav_sim_truth_message(
            self.time_us,
            _floats_list(self.position_ned_m),
            _floats_list(self.velocity_ned_mps),
            _floats_list(self.q_wxyz),
            _floats_list(self.rates_frd_radps),
            _floats_list(self.wind_ned_mps),
            _floats_list(self.rotor_speed_radps),
            self.camera_height_m,
            int(self.on_ground),
        )

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> SimTruthMessage:
        """The view of a decoded OFNAV_SIM_TRUTH; ValueError naming the field that is wrong."""
        m = cls._wire_of(message, mavlink.MAVLink_ofnav_sim_truth_message)
        return cls(
            time_us=m.time_usec,
            position_ned_m=np.asarray(m.position_ned_m),
            velocity_ned_mps=np.asarray(m.velocity_ned_mps),
            q_wxyz=np.asarray(m.q_wxyz),
            rates_frd_radps=np.asarray(m.rates_frd_radps),
            wind_ned_mps=np.asarray(m.wind_ned_mps),
            rotor_speed_radps=np.asarray(m.rotor_speed_radps),
            camera_height_m=m.camera_height_m,
            on_ground=_flag("on_ground", m.on_ground),
        )


@dataclass(frozen=True, eq=False)
class ActuatorWrenchMessage(DialectMessage):
    """OFNAV_ACTUATOR_WRENCH: the flight controller's output to the motor mixer (vehicle wiring,
    50 Hz).

    Attributes:
        time_us: time of the command [us] (the flight computer's clock).
        thrust_n: collective thrust along body -z (up) [N]; when armed, finite and non-negative.
        torque_frd_nm: (3,) torques about the body FRD axes [N m]; when armed, finite.
        armed: False stops the motors whatever the other fields say (they may then be anything,
            NaN included).
    """

    time_us: int
    thrust_n: float
    torque_frd_nm: np.ndarray
    armed: bool

    wire: ClassVar[type[mavlink.MAVLink_message]] = mavlink.MAVLink_ofnav_actuator_wrench_message

    def __post_init__(self) -> None:
        armed = _flag("armed", self.armed)
        # Disarmed, the values mean nothing: anything the wire carries goes.
        thrust, torque = (_NON_NEGATIVE, _FINITE) if armed else (_CARRIED, _CARRIED)
        _set(
            self,
            time_us=_unsigned("time_us", self.time_us, 64),
            thrust_n=_float("thrust_n", self.thrust_n, thrust, " when armed" if armed else ""),
            torque_frd_nm=_floats(
                "torque_frd_nm", self.torque_frd_nm, (3,), torque, " when armed" if armed else ""
            ),
            armed=armed,
        )

    def to_message(self) -> mavlink.MAVLink_ofnav_actuator_wrench_message:
        return mavlink.MAVLink_ofnav_actuator_wrench_message(
            self.time_us, self.thrust_n, _floats_list(self.torque_frd_nm), int(self.armed)
        )

    @classmethod
    def _read(cls, message: mavlink.MAVLink_message) -> ActuatorWrenchMessage:
        """The view of a decoded OFNAV_ACTUATOR_WRENCH; ValueError naming the field that is wrong."""
        m = cls._wire_of(message, mavlink.MAVLink_ofnav_actuator_wrench_message)
        return cls(
            time_us=m.time_usec,
            thrust_n=m.thrust_n,
            torque_frd_nm=np.asarray(m.torque_frd_nm),
            armed=_flag("armed", m.armed),
        )


#: The typed view of each dialect message, by its MAVLink name (``get_type()``).
VIEWS: dict[str, type[DialectMessage]] = {
    view.wire.msgname: view
    for view in (
        FlowFieldMessage,
        FlowPredictionMessage,
        VisionStateMessage,
        SimTruthMessage,
        ActuatorWrenchMessage,
    )
}
