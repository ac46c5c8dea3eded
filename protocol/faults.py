"""Faults a test or an operator injects, as typed values: what breaks, for how long, and how hard.

One vocabulary serves the lockstep scenarios (``[[faults]]`` in a scenario file), ``ofnav fault`` on a
running system and the panel's fault controls. Each kind is carried out by one part of the system
(:data:`FAULT_TARGETS`): the simulator breaks its sensors and its camera, the flight software starves
its own control loop, the link emulator cuts the radio, the launcher kills and restarts the ground.

As JSON (the control links' form) a fault is ``{"kind": "imu_freeze", "duration_s": 3.0}``, with
``magnitude`` where the kind has one (its unit in :data:`FAULT_UNITS`) and ``sensor`` where the kind
breaks one of several redundant sensors. A missing ``duration_s`` means: until ``clear`` (or, for an
instantaneous kind, a single event).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from protocol.runtime import arguments as arg
from protocol.runtime.arguments import RequestError


class FaultKind(StrEnum):
    """Every fault that can be injected."""

    # The radio (the link emulator).
    RADIO_CUT = "radio_cut"
    RADIO_RESTORE = "radio_restore"
    # The IMU.
    IMU_SPIKE = "imu_spike"  # one sample off by ``magnitude`` [m/s^2 on the accelerometers]
    IMU_SATURATION = "imu_saturation"  # readings clipped at +-``magnitude`` [m/s^2]
    IMU_FREEZE = "imu_freeze"  # the same sample repeated
    IMU_DROPOUT = "imu_dropout"  # no samples
    # The barometer.
    BARO_STEP = "baro_step"  # the reading jumps by ``magnitude`` [m of height]
    BARO_DRIFT = "baro_drift"  # the reading drifts at ``magnitude`` [m/s of height]
    # The camera.
    CAMERA_COVER = "camera_cover"  # a lens cap: dark frames until camera_uncover
    CAMERA_UNCOVER = "camera_uncover"
    CAMERA_FREEZE = "camera_freeze"  # the same image sent again and again, with new timestamps
    CAMERA_BLACK = "camera_black"
    CAMERA_WHITE = "camera_white"
    CAMERA_DUPLICATE = "camera_duplicate"  # every frame sent twice
    CAMERA_REORDER = "camera_reorder"  # consecutive frames swapped
    CAMERA_CORRUPT = "camera_corrupt"  # frames with damaged bytes
    CAMERA_DELAY = "camera_delay"  # frames held ``magnitude`` [ms] longer on the video link
    # The flight computer.
    CPU_STARVE = "cpu_starve"  # each control step delayed by ``magnitude`` [ms]
    # The ground station process.
    GROUND_RESTART = "ground_restart"  # killed, and started again after ``duration_s``
    # Ends every sensor, camera and CPU fault still active.
    CLEAR = "clear"


class FaultTarget(StrEnum):
    """The part of the system that carries a fault out."""

    LINK = "link"
    SIM = "sim"
    ONBOARD = "onboard"
    LAUNCHER = "launcher"


FAULT_TARGETS: dict[FaultKind, FaultTarget] = {
    FaultKind.RADIO_CUT: FaultTarget.LINK,
    FaultKind.RADIO_RESTORE: FaultTarget.LINK,
    FaultKind.CPU_STARVE: FaultTarget.ONBOARD,
    FaultKind.GROUND_RESTART: FaultTarget.LAUNCHER,
    **{
        kind: FaultTarget.SIM
        for kind in FaultKind
        if kind.value.startswith(("imu_", "baro_", "camera_")) or kind is FaultKind.CLEAR
    },
}

#: The unit of ``magnitude`` for the kinds that have one, and its default.
FAULT_UNITS: dict[FaultKind, tuple[str, float]] = {
    FaultKind.IMU_SPIKE: ("m/s^2", 50.0),
    # Below 1 g, so the vertical axis clips in a hover too (at 12 a hover clips nothing: its 9.8 m/s^2
    # is within range, and only a manoeuvre's peaks would be cut).
    FaultKind.IMU_SATURATION: ("m/s^2", 8.0),
    FaultKind.BARO_STEP: ("m", 3.0),
    FaultKind.BARO_DRIFT: ("m/s", 0.1),
    FaultKind.CAMERA_DELAY: ("ms", 300.0),
    FaultKind.CPU_STARVE: ("ms", 30.0),
}

#: The kinds that break one of the vehicle's redundant sensors, and how many there are of it.
REDUNDANT_SENSORS: dict[str, int] = {"imu": 2}


@dataclass(frozen=True)
class Fault:
    """One fault to inject now.

    Attributes:
        kind: what breaks.
        duration_s: how long it lasts [s]; None until ``clear`` (instantaneous kinds ignore it).
        magnitude: how hard, in the unit of :data:`FAULT_UNITS` (its default where None is given).
        sensor: which of redundant sensors breaks (0 the primary); None for the kinds without.
    """

    kind: FaultKind
    duration_s: float | None = None
    magnitude: float | None = None
    sensor: int | None = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise RequestError("duration_s", f"must be a positive number of seconds, got {self.duration_s}")
        if self.magnitude is not None:
            if self.kind not in FAULT_UNITS:
                raise RequestError("magnitude", f"{self.kind.value} takes none")
            if not math.isfinite(self.magnitude):
                raise RequestError("magnitude", f"must be a finite number, got {self.magnitude}")
        if self.sensor is not None:
            count = REDUNDANT_SENSORS.get(self.kind.value.split("_")[0])
            if count is None:
                raise RequestError("sensor", f"{self.kind.value} breaks no redundant sensor")
            if not 0 <= self.sensor < count:
                raise RequestError("sensor", f"must be 0..{count - 1}, got {self.sensor}")

    @property
    def target(self) -> FaultTarget:
        return FAULT_TARGETS[self.kind]

    @property
    def strength(self) -> float:
        """``magnitude``, or the kind's default (0.0 for the kinds without one)."""
        if self.magnitude is not None:
            return self.magnitude
        return FAULT_UNITS[self.kind][1] if self.kind in FAULT_UNITS else 0.0

    def to_json(self) -> dict[str, Any]:
        body: dict[str, Any] = {"kind": self.kind.value}
        for key in ("duration_s", "magnitude", "sensor"):
            value = getattr(self, key)
            if value is not None:
                body[key] = value
        return body


def parse_fault(body: Any) -> Fault:
    """A :class:`Fault` from its JSON form; :class:`RequestError` names the bad key."""
    if not isinstance(body, dict):
        raise RequestError("", f"a fault must be a JSON object, got {type(body).__name__}")
    arg.refuse_unknown(body, ("kind", "duration_s", "magnitude", "sensor"))
    kind = FaultKind(arg.choice(body, "kind", [kind.value for kind in FaultKind]))
    sensor = body.get("sensor")
    if sensor is not None and (isinstance(sensor, bool) or not isinstance(sensor, int)):
        raise RequestError("sensor", f"must be an integer, got {sensor!r}")
    return Fault(
        kind,
        duration_s=arg.optional_number(body, "duration_s"),
        magnitude=arg.optional_number(body, "magnitude"),
        sensor=sensor,
    )


@dataclass(frozen=True)
class ActiveFaultStatus:
    """One fault in effect, as a control link reports it.

    Attributes:
        fault: the fault as it was injected.
        started_s: when it began, on the reporting process's clock [s].
        remaining_s: how long it has left [s]; None until ``clear``.
    """

    fault: Fault
    started_s: float
    remaining_s: float | None


@dataclass(frozen=True)
class FaultStatus:
    """The reply of a fault request: what the process that carries the faults out has in effect.

    Attributes:
        target: who answers (:class:`FaultTarget`'s value).
        now_s: that process's clock when it answered [s].
        active: the faults in effect, oldest first.
        injected: faults injected since the process started (``clear`` included).
        note: what the request did, in words (empty for a status request).
    """

    target: str
    now_s: float
    active: tuple[ActiveFaultStatus, ...] = ()
    injected: int = 0
    note: str = ""


@dataclass(frozen=True)
class FaultRequest:
    """A request on a fault control link: a fault to inject, or (``fault`` None) the status alone."""

    fault: Fault | None = None

    def to_json(self) -> dict[str, Any]:
        return {"op": "status"} if self.fault is None else {"op": "inject", "fault": self.fault.to_json()}


def parse_fault_request(body: Any) -> FaultRequest:
    """A :class:`FaultRequest` from its JSON form (``{"op": "status"}`` or ``{"op": "inject", "fault":
    {...}}``); :class:`RequestError` names the bad key."""
    if not isinstance(body, dict):
        raise RequestError("", f"a fault request must be a JSON object, got {type(body).__name__}")
    arg.refuse_unknown(body, ("op", "fault"))
    op = arg.choice(body, "op", ["status", "inject"])
    if op == "status":
        return FaultRequest()
    if "fault" not in body:
        raise RequestError("fault", "an inject request needs the fault")
    try:
        return FaultRequest(parse_fault(body["fault"]))
    except RequestError as error:
        raise error.within("fault") from None


def active_status(fault: Fault, start_us: int, end_us: int | None, now_us: int) -> ActiveFaultStatus:
    """A fault in effect from ``start_us`` to ``end_us`` (None: until cleared), as seen at ``now_us``
    [us, the reporting process's clock]."""
    remaining = None if end_us is None else max(0.0, (end_us - now_us) / 1e6)
    return ActiveFaultStatus(fault, start_us / 1e6, remaining)


class FaultService:
    """Answers the fault requests of one part of the system (its control link's handler).

    Args:
        target: the part this is.
        accepts: the kinds it carries out (another kind is refused, naming who carries it out).
        inject: ``inject(fault, now_us)``: carry a fault out.
        active: ``active(now_us)``: the faults in effect.
        injected: how many faults were injected so far.
        clock_us: the part's clock [us].
    """

    def __init__(
        self,
        target: FaultTarget,
        accepts: Collection[FaultKind],
        inject: Callable[[Fault, int], None],
        active: Callable[[int], Sequence[ActiveFaultStatus]],
        injected: Callable[[], int],
        clock_us: Callable[[], int],
    ) -> None:
        self.target = target
        self.accepts = frozenset(accepts)
        self._inject = inject
        self._active = active
        self._injected = injected
        self._clock_us = clock_us

    def handle(self, request: FaultRequest) -> FaultStatus:
        """Inject the request's fault, if any; the status after it. RequestError for a kind this part
        does not carry out."""
        now = self._clock_us()
        note = ""
        fault = request.fault
        if fault is not None:
            if fault.kind not in self.accepts:
                who = f"the {fault.target.value}, not the {self.target.value}"
                raise RequestError("kind", f"{fault.kind.value} is carried out by {who}")
            self._inject(fault, now)
            note = f"{fault.kind.value} injected"
        return FaultStatus(self.target.value, now / 1e6, tuple(self._active(now)), self._injected(), note)


def kinds_of(target: FaultTarget) -> tuple[FaultKind, ...]:
    """The kinds ``target`` carries out (``clear`` for the simulator and the flight computer both)."""
    kinds: list[FaultKind] = [k for k, t in FAULT_TARGETS.items() if t is target and k is not FaultKind.CLEAR]
    if target in (FaultTarget.SIM, FaultTarget.ONBOARD):
        kinds.append(FaultKind.CLEAR)
    return tuple(kinds)
