"""Scenarios as data: TOML files of timed commands, wind, faults, ground texture and seed.

A scenario says what the operator does and what the world does, never how the flight software works.
Loading checks every key; a bad file raises :class:`ScenarioError` naming the key and the reason, e.g.
``hover.toml: commands[2].height_m: must be a positive number, got -1``.

Layout (every section but ``commands`` is optional)::

    name = "hover"
    description = "..."
    seed = 1
    duration_s = 240.0
    estimator = "vision"           # the state estimator the flight software flies on: "vision" (the
                                   # default), or "truth" (TEST ONLY: simulator truth, for the
                                   # controller alone)

    [world]
    ground = "grass"               # see sim.world.make_ground

    [wind]
    steady_ned_mps = [1.0, 0.0, 0.0]
    turbulence_sigma_mps = 0.3
    turbulence_time_constant_s = 2.0
    gusts = [{ start_s = 60, duration_s = 4, peak_ned_mps = [2.0, 0.0, 0.0] }]

    [camera]
    enabled = true
    noise_sigma_dn = 2.0
    blur_samples = 1

    [links]
    radio_latency_ms = 5.0
    video_latency_ms = 40.0

    [flight]
    hover_uses_position = true     # false: HOVER holds zero velocity (the paper's 6.2)
    flow_prediction = true         # false: no OFNAV_FLOW_PREDICTION (the 3NKF loop open)
    odometer = "ekf"               # the odometer flown: "ekf" (integrated EKF velocity) or "flow"

    [[commands]]                   # sent by the ground station over the radio at at_s
    at_s = 1.0
    do = "arm"

    [[commands]]                   # a pre-programmed path, streamed as position references
    at_s = 20.0
    do = "trajectory"
    shape = "circle"               # circle (from its north point, clockwise) | square (from its
    centre_ne_m = [0.0, 1.5]       # north-west corner, clockwise)
    size_m = 1.5                   # the circle's radius or the square's side
    speed_mps = 0.5
    height_m = 1.5
    laps = 1                       # default 1
    rate_hz = 10.0                 # how often the ground sends the next point (default 10)

    [[faults]]                     # injected at at_s (protocol.faults: every kind, its unit)
    at_s = 100.0
    kind = "imu_freeze"            # radio_cut | radio_restore | camera_cover | imu_spike | ...
    duration_s = 3.0               # optional: how long (absent: until a "clear" fault)
    magnitude = 50.0               # optional: how hard, in the kind's unit
    sensor = 0                     # optional: which of the redundant sensors (the IMUs)
    [[phases]]                     # windows the metrics are computed over
    name = "hover"
    kind = "hover"                 # hover | velocity | position | trajectory
    start_s = 30.0
    end_s = 230.0

    [[checks]]                     # what the flight must achieve (ofnav.scenarios.checks)
    metric = "phases.hover.max_horizontal_drift_m"   # a number of metrics.json by dotted path
    max = 0.4                      # and/or min
    why = "the hover holds within a few decimetres"

A command is an operator command (:mod:`protocol.runtime.operator_requests`: the same keys as the
ground's JSON control requests) with the time it is sent; the flight hands each to the ground's
operator core at its time, as the panel would. A trajectory is what a GCS does with a pre-programmed
path: the operator core streams a position reference every 1 / rate_hz along the path at the given
speed (the vehicle flies each as POSITION: its reference moves to the point at the approach speed);
a trajectory phase measures the distance to that moving reference. The vehicle must be at the path's
start (a position command before it) when it begins.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal, TypeVar

from ground.operator.trajectories import Anchor, make_trajectory, path
from ofnav.scenarios.checks import Check, ModeCheck
from protocol.faults import Fault as FaultRequest
from protocol.faults import FaultKind
from protocol.flight_modes import FlightMode
from protocol.runtime.arguments import RequestError
from protocol.runtime.operator_requests import (
    NamedTrajectory,
    OperatorCommand,
    PathTrajectory,
    Position,
    read_operator_command,
)

ESTIMATORS = ("vision", "truth")
GROUNDS = ("grass", "outdoor_low_texture", "indoor_floor")
FAULT_KINDS = tuple(kind.value for kind in FaultKind)
PHASE_KINDS = ("hover", "velocity", "position", "trajectory")
#: The odometer flown (the flight software's ``VisionParams.position_source``).
Odometer = Literal["ekf", "flow"]
ODOMETERS: tuple[Odometer, ...] = ("ekf", "flow")

_Choice = TypeVar("_Choice", bound=str)


class ScenarioError(ValueError):
    """A scenario file that cannot be flown; the message names the key and the reason."""


@dataclass(frozen=True)
class Gust:
    start_s: float
    duration_s: float
    peak_ned_mps: tuple[float, float, float]


@dataclass(frozen=True)
class WindSpec:
    steady_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_sigma_mps: float = 0.0
    turbulence_time_constant_s: float = 2.0
    gusts: tuple[Gust, ...] = ()


@dataclass(frozen=True)
class CameraSpec:
    enabled: bool = True
    noise_sigma_dn: float = 2.0
    blur_samples: int = 1


@dataclass(frozen=True)
class LinkSpec:
    radio_latency_ms: float = 5.0
    video_latency_ms: float = 40.0


@dataclass(frozen=True)
class FlightSpec:
    """How the flight software is set up (the module docstring's ``[flight]``)."""

    hover_uses_position: bool = True
    flow_prediction: bool = True
    odometer: Odometer = "ekf"


@dataclass(frozen=True)
class Command:
    """One operator command, sent at ``at_s``."""

    at_s: float
    command: OperatorCommand

    @property
    def do(self) -> str:
        """The command's word (``takeoff``, ``trajectory``, ...)."""
        return self.command.DO


@dataclass(frozen=True)
class Fault:
    """A fault of the scenario (:mod:`protocol.faults`) and the time it is injected [s]."""

    at_s: float
    kind: str
    duration_s: float | None = None
    magnitude: float | None = None
    sensor: int | None = None

    def request(self) -> FaultRequest:
        """The fault as the system injects it."""
        return FaultRequest(FaultKind(self.kind), self.duration_s, self.magnitude, self.sensor)


@dataclass(frozen=True)
class Phase:
    name: str
    kind: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    seed: int
    duration_s: float
    estimator: str
    ground: str
    wind: WindSpec
    camera: CameraSpec
    links: LinkSpec
    flight: FlightSpec
    commands: tuple[Command, ...]
    faults: tuple[Fault, ...]
    phases: tuple[Phase, ...]
    source: str = ""
    #: What the flight must achieve (:mod:`ofnav.scenarios.checks`).
    checks: tuple[Check | ModeCheck, ...] = ()

    def with_seed(self, seed: int) -> Scenario:
        return _replace(self, seed=seed)

    def with_duration(self, duration_s: float) -> Scenario:
        """The same scenario cut (or extended) to ``duration_s``: later commands and faults are dropped,
        and a cut flight has no checks (it is not the flight they were written for)."""
        return _replace(
            self,
            duration_s=duration_s,
            commands=tuple(c for c in self.commands if c.at_s <= duration_s),
            faults=tuple(f for f in self.faults if f.at_s <= duration_s),
            phases=tuple(p for p in self.phases if p.end_s <= duration_s),
            checks=self.checks if duration_s >= self.duration_s else (),
        )


def _replace(scenario: Scenario, **changes: Any) -> Scenario:
    from dataclasses import replace

    return replace(scenario, **changes)


def _is_finite_number(value: Any) -> bool:
    """An int or float, finite (an int too large for a float is not: TOML's reader takes any)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


class _Reader:
    """Typed access to one TOML table, with errors that name the key path."""

    def __init__(self, table: Any, where: str, source: str) -> None:
        if not isinstance(table, dict):
            raise ScenarioError(f"{source}: {where or 'file'}: must be a table, got {type(table).__name__}")
        self.table = dict(table)
        self.where = where
        self.source = source
        self.used: set[str] = set()

    def _path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, reason: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self._path(key)}: {reason}")

    def get(self, key: str, default: Any = None, *, required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.table:
            if required:
                raise self.fail(key, "missing (required)")
            return default
        return self.table[key]

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        required: bool = False,
        minimum: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self.get(key, default, required=required)
        if not _is_finite_number(value):
            raise self.fail(key, f"must be a finite number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"must be a positive number, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value!r}")
        return float(value)

    def integer(self, key: str, default: int, *, minimum: int = 0) -> int:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(key, f"must be an integer >= {minimum}, got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def string(
        self,
        key: str,
        default: str | None = None,
        *,
        choices: tuple[str, ...] | None = None,
        required: bool = False,
    ) -> str:
        value = self.get(key, default, required=required)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def choice(self, key: str, default: _Choice, choices: tuple[_Choice, ...]) -> _Choice:
        """The string at ``key``, one of ``choices`` and typed as they are (Literal values stay Literal)."""
        value = self.string(key, default, choices=choices)
        return next(known for known in choices if known == value)

    def vector3(
        self, key: str, default: tuple[float, float, float] | None = None, *, required: bool = False
    ) -> tuple[float, float, float]:
        value = self.get(key, default, required=required)
        if (
            not isinstance(value, list | tuple)
            or len(value) != 3
            or not all(_is_finite_number(v) for v in value)
        ):
            raise self.fail(key, f"must be a list of 3 finite numbers, got {value!r}")
        x, y, z = (float(v) for v in value)
        return x, y, z

    def tables(self, key: str) -> list[_Reader]:
        value = self.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, f"must be an array of tables, got {type(value).__name__}")
        return [_Reader(item, f"{self._path(key)}[{i}]", self.source) for i, item in enumerate(value)]

    def section(self, key: str) -> _Reader:
        return _Reader(self.get(key, {}), self._path(key), self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.fail(
                unknown[0], "unknown key" + (f" (known: {', '.join(sorted(self.used))})" if self.used else "")
            )


def _command(reader: _Reader, duration_s: float) -> Command:
    at_s = reader.number("at_s", required=True, minimum=0.0)
    if at_s > duration_s:
        raise reader.fail("at_s", f"{at_s} s is after the end of the scenario ({duration_s} s)")
    try:
        command = read_operator_command(reader.table, extra_keys=("at_s",))
    except RequestError as error:
        raise reader.fail(error.key, error.reason) from None
    reader.used.update(reader.table)
    length_s = trajectory_duration_s(command)
    if length_s is not None and at_s + length_s > duration_s:
        end_s = at_s + length_s
        raise reader.fail("at_s", f"the trajectory ends at {end_s:g} s, after the end ({duration_s} s)")
    return Command(at_s=at_s, command=command)


def trajectory_duration_s(command: OperatorCommand) -> float | None:
    """How long a trajectory command flies [s] (None for other commands)."""
    if isinstance(command, PathTrajectory):
        return command.duration_s
    if isinstance(command, NamedTrajectory):
        # A pre-programmed trajectory's length does not depend on where it starts.
        return make_trajectory(command.name, Anchor((0.0, 0.0), 1.0, 0.0)).duration_s
    return None


def sent_commands(scenario: Scenario) -> list[Command]:
    """The scenario's commands as the operator core sends them, in time order: each path trajectory
    as the position references it streams (a pre-programmed trajectory, anchored where the vehicle is,
    stays one command: where its references go is known only in flight)."""
    out: list[Command] = []
    for scheduled in scenario.commands:
        command = scheduled.command
        if not isinstance(command, PathTrajectory):
            out.append(scheduled)
            continue
        for t_s, ref in path(command).schedule():
            out.append(Command(scheduled.at_s + t_s, Position(ref.position_ne_m, ref.height_m)))
    return sorted(out, key=lambda c: c.at_s)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """The scenario in TOML ``text``; :class:`ScenarioError` names the key and the reason otherwise."""
    try:
        data = tomllib.loads(text)
    except ValueError as error:  # TOMLDecodeError, or an integer longer than Python reads
        raise ScenarioError(f"{source}: not valid TOML: {error}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: not valid TOML: nested deeper than the parser goes") from None
    top = _Reader(data, "", source)
    name = top.string("name", required=True)
    description = top.string("description", "")
    seed = top.integer("seed", 0)
    duration_s = top.number("duration_s", required=True, positive=True)
    estimator = top.string("estimator", "vision", choices=ESTIMATORS)

    world = top.section("world")
    ground = world.string("ground", "grass", choices=GROUNDS)
    world.finish()

    w = top.section("wind")
    gusts = []
    for g in w.tables("gusts"):
        gusts.append(
            Gust(
                g.number("start_s", required=True, minimum=0.0),
                g.number("duration_s", required=True, positive=True),
                g.vector3("peak_ned_mps", required=True),
            )
        )
        g.finish()
    wind = WindSpec(
        steady_ned_mps=w.vector3("steady_ned_mps", (0.0, 0.0, 0.0)),
        turbulence_sigma_mps=w.number("turbulence_sigma_mps", 0.0, minimum=0.0),
        turbulence_time_constant_s=w.number("turbulence_time_constant_s", 2.0, positive=True),
        gusts=tuple(gusts),
    )
    w.finish()

    c = top.section("camera")
    camera = CameraSpec(
        enabled=c.boolean("enabled", True),
        noise_sigma_dn=c.number("noise_sigma_dn", 2.0, minimum=0.0),
        blur_samples=c.integer("blur_samples", 1, minimum=1),
    )
    c.finish()

    lk = top.section("links")
    links = LinkSpec(
        radio_latency_ms=lk.number("radio_latency_ms", 5.0, minimum=0.0),
        video_latency_ms=lk.number("video_latency_ms", 40.0, minimum=0.0),
    )
    lk.finish()

    fl = top.section("flight")
    flight = FlightSpec(
        hover_uses_position=fl.boolean("hover_uses_position", True),
        flow_prediction=fl.boolean("flow_prediction", True),
        odometer=fl.choice("odometer", FlightSpec.odometer, ODOMETERS),
    )
    fl.finish()

    commands = tuple(sorted((_command(r, duration_s) for r in top.tables("commands")), key=lambda c: c.at_s))
    if not commands:
        raise top.fail("commands", "a scenario needs at least one command")

    faults = []
    for r in top.tables("faults"):
        duration = r.get("duration_s")
        magnitude = r.get("magnitude")
        sensor = r.get("sensor")
        fault = Fault(
            r.number("at_s", required=True, minimum=0.0),
            r.string("kind", required=True, choices=FAULT_KINDS),
            duration_s=None if duration is None else r.number("duration_s", positive=True),
            magnitude=None if magnitude is None else r.number("magnitude"),
            sensor=None if sensor is None else r.integer("sensor", 0),
        )
        try:
            fault.request()
        except RequestError as error:
            raise r.fail(error.key, error.reason) from None
        faults.append(fault)
        r.finish()

    phases = []
    for r in top.tables("phases"):
        phase = Phase(
            r.string("name", required=True),
            r.string("kind", required=True, choices=PHASE_KINDS),
            r.number("start_s", required=True, minimum=0.0),
            r.number("end_s", required=True),
        )
        if phase.end_s <= phase.start_s:
            raise r.fail("end_s", f"must be after start_s ({phase.start_s}), got {phase.end_s}")
        if phase.end_s > duration_s:
            raise r.fail("end_s", f"{phase.end_s} s is after the end of the scenario ({duration_s} s)")
        r.finish()
        phases.append(phase)
    checks = tuple(_check(r, {p.name for p in phases}) for r in top.tables("checks"))
    top.finish()
    return Scenario(
        name,
        description,
        seed,
        duration_s,
        estimator,
        ground,
        wind,
        camera,
        links,
        flight,
        commands,
        tuple(sorted(faults, key=lambda f: f.at_s)),
        tuple(phases),
        source,
        checks,
    )


def _check(reader: _Reader, phase_names: set[str]) -> Check | ModeCheck:
    """One ``[[checks]]`` table; a phase metric must name one of the scenario's phases."""
    if "mode" in reader.table:
        mode = reader.string("mode", choices=tuple(m.name for m in FlightMode))
        bounds = [
            reader.number(k, minimum=0.0) if k in reader.table else None for k in ("earliest_s", "latest_s")
        ]
        try:
            mode_check = ModeCheck(mode, reader.boolean("entered", True), reader.string("why", ""), *bounds)
        except ValueError as error:
            raise reader.fail("entered", str(error)) from None
        reader.finish()
        return mode_check
    metric = reader.string("metric", required=True)
    parts = metric.split(".")
    if not all(parts):
        raise reader.fail("metric", f"must be a dotted path of metrics.json, got {metric!r}")
    if parts[0] == "phases" and not any(metric.startswith(f"phases.{name}.") for name in phase_names):
        known = ", ".join(sorted(phase_names)) or "none"
        raise reader.fail("metric", f"{metric!r} names no phase of this scenario (phases: {known})")
    minimum = reader.number("min", required=False) if "min" in reader.table else None
    maximum = reader.number("max", required=False) if "max" in reader.table else None
    why = reader.string("why", "")
    try:
        check = Check(metric, minimum, maximum, why)
    except ValueError as error:
        raise reader.fail("max" if "max" in reader.table else "min", str(error)) from None
    reader.finish()
    return check


def load_scenario(path_or_name: str | Path) -> Scenario:
    """A scenario from a file path, or by name from the scenarios shipped with ofnav."""
    path = Path(path_or_name)
    if path.suffix == ".toml" and path.exists():
        return parse_scenario(path.read_text(), str(path))
    shipped = resources.files("ofnav.scenarios") / f"{path_or_name}.toml"
    if shipped.is_file():
        return parse_scenario(shipped.read_text(), f"{path_or_name}.toml")
    raise ScenarioError(
        f"no scenario file or shipped scenario named {str(path_or_name)!r}; "
        f"shipped: {', '.join(shipped_scenarios())}"
    )


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in ofnav/scenarios/."""
    folder = resources.files("ofnav.scenarios")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))
