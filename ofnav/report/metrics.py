"""The metrics of one lockstep flight, as dataclasses, from a :class:`ofnav.recorder.FlightRecord`, its
scenario and the run's own counters; :meth:`FlightMetrics.to_json` is metrics.json.

Metrics (all against simulator truth unless named otherwise):
- take-off: time from the take-off command to within 10 cm of the commanded height, 10-90 % rise
  time, overshoot above the commanded height.
- each hover phase: maximum and RMS horizontal drift from the position at the phase start, by truth
  and by the simulated GPS (as the paper measured it), height RMSE against the commanded height.
- each velocity phase: RMSE of the horizontal velocity against the reference (after a settling time).
- each position phase: RMS and maximum horizontal distance to the target (after a settling time).
- each trajectory phase: RMS and maximum horizontal distance to the streamed reference, interpolated
  in time between its points.
- each phase, and the whole airborne flight (take-off command to the last touchdown): the estimate the
  vehicle reported (LOCAL_POSITION_NED) against truth and against the GPS: velocity RMSE (horizontal,
  vertical), height RMSE, horizontal position error; and, when the run sampled them, both of the
  vision estimator's odometers against truth.
- landing: vertical speed at each touchdown after take-off.
- the GPS against truth.
- the ground's optic flow (OFNAV_FLOW_FIELD) against the true flow of each region
  (:mod:`ofnav.report.flow_errors`): rate and intervals, end-point error of the displacement over each
  pair, failures, validity, prediction modes, search radii and areas, and the error by prediction mode.
- a covered camera (faults ``camera_cover`` / ``camera_uncover``): for each cover, when the vision
  estimate turned unhealthy and came back, how far the vehicle drifted flying blind meanwhile, and when
  the emergency landing began, after the cover and after the middle of the last valid flow field.

What is missing stays visible: a figure without a sample to compute it from is NaN (null in
metrics.json); an event that did not happen (no uncover, no emergency landing) is None (null); a block
that cannot be computed at all (no take-off, no estimate, no GPS) is None, written ``{}``; and a few
figures only some flights have are None and left out of metrics.json (each says so), as they always
were.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple, TypeVar

import numpy as np

from ground.flow_stage import FlowStageStats
from ofnav.recorder import FlightRecord
from ofnav.report.flow_errors import FLOW_FAILURE_PX, flow_errors
from ofnav.report.json_form import ABSENT, JsonValue, object_to_json, rule
from ofnav.scenarios.spec import Phase, Scenario, sent_commands
from protocol.camera import CameraModel
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import LinkStats
from protocol.runtime.link_requests import LinkCounters
from protocol.runtime.operator_requests import (
    Disarm,
    EmergencyLand,
    Hover,
    Land,
    ManualMode,
    Position,
    Takeoff,
    Velocity,
)

#: Time allowed for a reference change to settle before tracking errors are counted [s].
SETTLING_S = 3.0
#: Contacts closer together than this are one landing (the gear settling) [s].
TOUCHDOWN_GROUP_S = 0.5

#: A figure only some flights have: None, and left out of metrics.json.
_OPTIONAL = rule(none_as=ABSENT)
#: A block that may not be computable: None, written {}.
_BLOCK = rule(none_as={})


# --- the run: what flew, how fast, and what the nodes counted -----------------------------------------


@dataclass(frozen=True)
class VisionCounters:
    """What the vision estimator took and dropped over a flight (counts since start)."""

    flow_fields: int
    flow_bad: int
    flow_too_late: int
    flow_out_of_order: int
    flow_before_init: int
    flow_vectors_used: int
    flow_vectors_gated: int
    flow_updates: int
    flow_updates_forced: int
    imu_rejected: int
    baro_rejected: int
    #: The odometer flown: "ekf" or "flow".
    position_source: str


@dataclass(frozen=True)
class LinkMetrics:
    """What crossed the radio: each end's receiving codec, and the link emulator per direction (topic)."""

    uplink_received_by_vehicle: LinkStats
    downlink_received_by_ground: LinkStats
    radio_emulator: dict[str, LinkCounters]


class RefusedCommand(NamedTuple):
    """A scenario command the operator core refused: when [s], its word, and why (a JSON array)."""

    t_s: float
    do: str
    why: str


@dataclass(frozen=True)
class RunInfo:
    """The lockstep run itself (not from the record): the scenario flown, the wall time it took and the
    nodes' counters at the end.

    Attributes:
        duration_s: simulated time flown [s].
        wall_time_s: wall time the flight took [s], to the millisecond.
        real_time_factor: simulated over wall time, to two decimals (None for a zero wall time).
        flow_stage: the ground's flow stage counters (None without a flow stage).
        tasks: runs of each periodic task, by "node.task".
        flow_prediction: the onboard node sent flow predictions (the scenario's ``flight.flow_prediction``).
        vision: the vision estimator's counters (None when it did not run).
        commands_refused: the scenario's commands the ground's operator core could not carry out
            (a trajectory with the vehicle on the ground, say), with when and why.
    """

    scenario: str
    seed: int
    estimator: str
    duration_s: float
    wall_time_s: float
    real_time_factor: float | None
    frames_rendered: int
    frames_received_by_ground: int
    flow_stage: FlowStageStats | None
    links: LinkMetrics
    tasks: dict[str, int]
    flow_prediction: bool
    flow_predictions_sent: int
    vision: VisionCounters | None
    commands_refused: tuple[RefusedCommand, ...] = ()


# --- the flight, from the record ----------------------------------------------------------------------


@dataclass(frozen=True)
class TakeoffMetrics:
    """The climb after the take-off command (truth height); NaN for a threshold never reached.

    Attributes:
        target_height_m: the commanded height [m].
        time_to_within_10cm_s: from the command to the first sample within 10 cm of it [s].
        rise_time_10_90_s: from 10 % to 90 % of the climb [s].
        overshoot_m: the highest point above the commanded height (0 without overshoot) [m].
        overshoot_pct: the overshoot in percent of the climb (NaN without a climb).
    """

    target_height_m: float
    time_to_within_10cm_s: float
    rise_time_10_90_s: float
    overshoot_m: float
    overshoot_pct: float


@dataclass(frozen=True)
class EstimateMetrics:
    """The estimate the vehicle reported (LOCAL_POSITION_NED) against truth over a window, at the
    estimate's samples, and its horizontal velocity against the GPS.

    Attributes:
        velocity_rmse_mps, horizontal_velocity_rmse_mps, vertical_velocity_rmse_mps: [m/s].
        height_rmse_m, height_max_error_m: [m].
        horizontal_position_rmse_m, horizontal_position_max_error_m: over the samples with a position
            (NaN for an estimate of velocity only) [m].
        horizontal_velocity_rmse_vs_gps_mps: at the GPS times, the GPS's own error (about 0.1 m/s)
            included [m/s]; None without GPS in the window (left out of metrics.json).
    """

    velocity_rmse_mps: float
    horizontal_velocity_rmse_mps: float
    vertical_velocity_rmse_mps: float
    height_rmse_m: float
    height_max_error_m: float
    horizontal_position_rmse_m: float
    horizontal_position_max_error_m: float
    horizontal_velocity_rmse_vs_gps_mps: float | None = field(metadata=_OPTIONAL)


@dataclass(frozen=True)
class OdometerMetrics:
    """One odometer's horizontal position against truth over a window [m]."""

    rmse_m: float
    max_error_m: float
    final_error_m: float


@dataclass(frozen=True)
class PhaseMetrics:
    """A window of the scenario (its ``[[phases]]``): the base of the figures of each kind of phase.

    Attributes:
        kind: hover, velocity, position or trajectory.
        start_s, end_s: the window [s].
    """

    kind: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class PhaseNotFlown(PhaseMetrics):
    """A phase without a truth sample (the flight was cut short before it): its window only."""


@dataclass(frozen=True)
class FlownPhase(PhaseMetrics):
    """What every flown phase has, whatever its kind.

    Attributes:
        height_rmse_m, height_max_error_m: true height against the commanded height [m] (in a
            position phase once settled); None without a commanded height (left out of metrics.json).
        estimate: the reported estimate over the phase; None without an estimate sample (``{}``).
        odometers: both odometers over the phase by source ("flow", "ekf"); empty when not sampled
            (left out of metrics.json).
    """

    height_rmse_m: float | None = field(metadata=_OPTIONAL)
    height_max_error_m: float | None = field(metadata=_OPTIONAL)
    # After the kind's own figures in metrics.json.
    estimate: EstimateMetrics | None = field(metadata=rule(none_as={}, last=True))
    odometers: dict[str, OdometerMetrics] = field(metadata=rule(omit_empty=True, last=True))


@dataclass(frozen=True)
class HoverPhase(FlownPhase):
    """A hover: drift from the position at the phase start, by truth and by GPS (the paper's measure).

    Attributes:
        max_horizontal_drift_m, rms_horizontal_drift_m: truth [m].
        horizontal_speed_rms_mps: truth [m/s].
        gps_max_horizontal_drift_m, gps_rms_horizontal_drift_m: the GPS's [m]; None without a GPS fix
            in the phase (left out of metrics.json).
    """

    max_horizontal_drift_m: float
    rms_horizontal_drift_m: float
    horizontal_speed_rms_mps: float
    gps_max_horizontal_drift_m: float | None = field(metadata=_OPTIONAL)
    gps_rms_horizontal_drift_m: float | None = field(metadata=_OPTIONAL)


@dataclass(frozen=True)
class VelocityPhase(FlownPhase):
    """Velocity references: the true horizontal velocity against the reference in force, from
    :data:`SETTLING_S` after each reference change [m/s]."""

    velocity_rmse_mps: float
    velocity_max_error_mps: float


@dataclass(frozen=True)
class PositionPhase(FlownPhase):
    """A position reference: the true horizontal distance to the target, from :data:`SETTLING_S` after
    each reference change [m]."""

    position_rmse_m: float
    position_max_error_m: float


@dataclass(frozen=True)
class TrajectoryPhase(FlownPhase):
    """A streamed path: the true horizontal distance to the reference interpolated in time between its
    points [m]; None with fewer than two points in the phase (left out of metrics.json)."""

    tracking_rmse_m: float | None = field(metadata=_OPTIONAL)
    tracking_max_error_m: float | None = field(metadata=_OPTIONAL)


@dataclass(frozen=True)
class LandingMetrics:
    """The touchdowns after take-off (contacts within :data:`TOUCHDOWN_GROUP_S` are one); NaN without.

    Attributes:
        touchdown_vertical_speed_mps, touchdown_time_s: of the last touchdown [m/s], [s].
        max_touchdown_vertical_speed_mps: of the hardest [m/s].
    """

    touchdowns: int
    touchdown_vertical_speed_mps: float
    max_touchdown_vertical_speed_mps: float
    touchdown_time_s: float


class TimeWindow(NamedTuple):
    """A window of the flight [s] (an array ``[start, end]`` in metrics.json)."""

    start_s: float
    end_s: float


@dataclass(frozen=True)
class GpsMetrics:
    """The simulated GPS against truth at its fixes."""

    horizontal_rmse_m: float
    horizontal_95pct_m: float
    vertical_rmse_m: float
    horizontal_velocity_rmse_mps: float


@dataclass(frozen=True)
class CoverMetrics:
    """What followed one ``camera_cover`` fault, up to the next cover. Times [s]; None for what did not
    happen.

    Attributes:
        unhealthy_s: the first unhealthy vision state after the cover; healthy_again_s: the first
            healthy one after that.
        last_valid_flow_field_mid_s: the middle of the last flow field with a valid vector before the
            estimate's loss; emergency_after_last_valid_field_s and emergency_after_cover_s: the
            emergency landing's delays after it and after the cover [s].
        blind_drift_m: the truth's horizontal displacement while the estimate was unusable [m].
        The last four are None when they cannot be said (left out of metrics.json).
    """

    cover_s: float
    uncover_s: float | None
    emergency_land_s: float | None
    disarmed_s: float | None
    unhealthy_s: float | None
    healthy_again_s: float | None
    last_valid_flow_field_mid_s: float | None = field(metadata=_OPTIONAL)
    emergency_after_last_valid_field_s: float | None = field(metadata=_OPTIONAL)
    emergency_after_cover_s: float | None = field(metadata=_OPTIONAL)
    blind_drift_m: float | None = field(metadata=_OPTIONAL)


@dataclass(frozen=True)
class CameraCoverMetrics:
    """Each camera cover of the scenario, in time order."""

    covers: tuple[CoverMetrics, ...]


@dataclass(frozen=True)
class IntervalStatsMs:
    """The frame-pair intervals of the flow fields [ms]."""

    min: float
    max: float
    mean: float


@dataclass(frozen=True)
class FlowVsTruth:
    """The valid flow vectors' end-point error of the displacement over their pair against truth [px].

    Attributes:
        failure_rate: the fraction farther than :data:`FLOW_FAILURE_PX` from the truth.
        over_1px_fraction: the fraction farther than 1 px.
        median_true_displacement_px, p95_true_displacement_px: of every region, valid or not [px].
    """

    vectors_compared: int
    median_error_px: float
    mean_error_px: float
    p95_error_px: float
    max_error_px: float
    failure_rate: float
    over_1px_fraction: float
    median_true_displacement_px: float
    p95_true_displacement_px: float


@dataclass(frozen=True)
class PredictionModeFlow:
    """The flow fields searched with one prediction mode, against truth.

    Attributes:
        fields: how many.
        mean_search_area_px2: candidate positions per vector, (2 r + 1)^2 [px^2].
        valid_fraction: of their vectors.
        median_error_px, mean_error_px, p95_error_px: of their valid vectors [px].
    """

    fields: int
    mean_search_area_px2: float
    valid_fraction: float
    median_error_px: float
    mean_error_px: float
    p95_error_px: float


@dataclass(frozen=True)
class FlowMetrics:
    """The flow fields the ground sent (OFNAV_FLOW_FIELD).

    Attributes:
        fields: how many.
        rate_hz: fields per second over the span of their frames [Hz].
        contiguous_fraction: of fields whose older frame is the previous field's newer one.
        prediction_modes: fields by prediction mode (NONE, ROTATION, FULL).
        valid_fraction, low_texture_fraction, out_of_image_fraction, search_enlarged_fraction,
            gated_fraction: of all vectors, by flag.
        mean_search_radius_px [px]; mean_search_area_px2: candidate positions per vector [px^2].
        mean_quality: 0 to 255.
        vs_truth, by_prediction_mode: against truth; None without a truth pose (left out of
            metrics.json).
    """

    fields: int
    rate_hz: float
    interval_ms: IntervalStatsMs
    contiguous_fraction: float
    prediction_modes: dict[str, int]
    valid_fraction: float
    low_texture_fraction: float
    out_of_image_fraction: float
    search_enlarged_fraction: float
    gated_fraction: float
    mean_search_radius_px: float
    mean_search_area_px2: float
    mean_quality: float
    vs_truth: FlowVsTruth | None = field(metadata=_OPTIONAL)
    by_prediction_mode: dict[str, PredictionModeFlow] | None = field(metadata=_OPTIONAL)


class ModeChange(NamedTuple):
    """The vehicle's reported mode changed to ``mode`` (a FlightMode name) at ``t_s`` [s]."""

    t_s: float
    mode: str


class StatusText(NamedTuple):
    """A STATUSTEXT the vehicle sent at ``t_s`` [s, to the millisecond]."""

    t_s: float
    text: str


P = TypeVar("P", bound=PhaseMetrics)


@dataclass(frozen=True)
class FlightMetrics:
    """The metrics of one flight (see the module docstring); :meth:`to_json` is metrics.json.

    Attributes:
        run: the run itself (its fields open metrics.json).
        takeoff: None without a take-off command or truth (``{}``).
        phases: by phase name, in the scenario's order.
        airborne_window_s: the take-off command to the last touchdown after it (the end of the record
            without one); None without a take-off.
        estimate_vs_truth, odometers: over the airborne window (the whole record without one);
            estimate_vs_truth None without an estimate (``{}``).
        gps_vs_truth: None without a GPS fix (``{}``).
        camera_cover: None without a ``camera_cover`` fault (``{}``).
        flow: None when the ground sent no flow field (``{"fields": 0}``).
        modes: each change of the reported mode; status_texts: every STATUSTEXT.
    """

    run: RunInfo = field(metadata=rule(inline=True))
    takeoff: TakeoffMetrics | None = field(metadata=_BLOCK)
    phases: dict[str, PhaseMetrics]
    landing: LandingMetrics
    airborne_window_s: TimeWindow | None
    estimate_vs_truth: EstimateMetrics | None = field(metadata=_BLOCK)
    odometers: dict[str, OdometerMetrics]
    gps_vs_truth: GpsMetrics | None = field(metadata=_BLOCK)
    camera_cover: CameraCoverMetrics | None = field(metadata=_BLOCK)
    flow: FlowMetrics | None = field(metadata=rule(none_as={"fields": 0}))
    modes: tuple[ModeChange, ...]
    status_texts: tuple[StatusText, ...]

    def to_json(self) -> dict[str, JsonValue]:
        """metrics.json's content."""
        return object_to_json(self)

    def phase(self, name: str, kind: type[P]) -> P:
        """The phase ``name``, which must be of ``kind`` (e.g. :class:`HoverPhase`)."""
        try:
            found = self.phases[name]
        except KeyError:
            raise KeyError(f"no phase {name!r}; the phases are: {', '.join(self.phases)}") from None
        if not isinstance(found, kind):
            raise TypeError(f"phase {name!r} is a {type(found).__name__}, not a {kind.__name__}")
        return found

    @property
    def mode_names(self) -> list[str]:
        """The reported modes in the order flown."""
        return [change.mode for change in self.modes]


# --- computing them -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """The operator's reference in force from ``t_s`` (from the scenario's commands)."""

    t_s: float
    kind: str
    values: dict


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _command_time(scenario: Scenario, do: str) -> float | None:
    times = [c.at_s for c in scenario.commands if c.do == do]
    return times[0] if times else None


def _takeoff_metrics(record: FlightRecord, scenario: Scenario) -> TakeoffMetrics | None:
    takeoff = next((c for c in scenario.commands if isinstance(c.command, Takeoff)), None)
    if takeoff is None or not isinstance(takeoff.command, Takeoff) or not len(record.truth_position):
        return None
    target = takeoff.command.height_m
    later = [c.at_s for c in sent_commands(scenario) if c.at_s > takeoff.at_s]
    end = min(later) if later else scenario.duration_s
    window = record.truth_position.window(takeoff.at_s, end)
    t, height = window.t_s, -window.values[:, 2]
    start_height = float(height[0])
    span = target - start_height

    def first_time(mask: np.ndarray) -> float:
        idx = np.flatnonzero(mask)
        return float(t[idx[0]] - takeoff.at_s) if len(idx) else float("nan")

    t10 = first_time(height >= start_height + 0.1 * span)
    t90 = first_time(height >= start_height + 0.9 * span)
    within = first_time(np.abs(height - target) <= 0.10)
    overshoot = float(max(0.0, height.max() - target))
    return TakeoffMetrics(
        target_height_m=target,
        time_to_within_10cm_s=within,
        rise_time_10_90_s=t90 - t10,
        overshoot_m=overshoot,
        overshoot_pct=100.0 * overshoot / span if span > 0 else float("nan"),
    )


def references(scenario: Scenario) -> list[Reference]:
    """The horizontal and height references the scenario's commands set, in time order."""
    refs: list[Reference] = []
    height: float | None = None
    for c in sent_commands(scenario):
        command = c.command
        if isinstance(command, Takeoff):
            height = command.height_m
            refs.append(Reference(c.at_s, "hover", {"height_m": height}))
        elif isinstance(command, Hover):
            refs.append(Reference(c.at_s, "hover", {"height_m": height}))
        elif isinstance(command, Velocity):
            refs.append(
                Reference(
                    c.at_s, "velocity", {"velocity_ne_mps": command.velocity_ne_mps, "height_m": height}
                )
            )
        elif isinstance(command, Position):
            height = command.height_m
            refs.append(
                Reference(c.at_s, "position", {"position_ne_m": command.position_ne_m, "height_m": height})
            )
        elif isinstance(command, Land | EmergencyLand | ManualMode | Disarm):
            refs.append(Reference(c.at_s, c.do, {}))
    return refs


def _reference_at(refs: list[Reference], t: float) -> Reference | None:
    current = None
    for r in refs:
        if r.t_s <= t:
            current = r
    return current


def _phase_metrics(record: FlightRecord, scenario: Scenario) -> dict[str, PhaseMetrics]:
    refs = references(scenario)
    out: dict[str, PhaseMetrics] = {}
    for phase in scenario.phases:
        pos = record.truth_position.window(phase.start_s, phase.end_s)
        if not len(pos):
            out[phase.name] = PhaseNotFlown(phase.kind, phase.start_s, phase.end_s)
            continue
        ref = _reference_at(refs, phase.start_s)
        target_height = ref.values.get("height_m") if ref else None
        height_rmse_m: float | None = None
        height_max_error_m: float | None = None
        if ref is not None and target_height is not None:
            settled = pos.t_s >= (ref.t_s + SETTLING_S if phase.kind == "position" else phase.start_s)
            height_error = -pos.values[settled, 2] - target_height
            height_rmse_m = _rms(height_error)
            height_max_error_m = float(np.max(np.abs(height_error))) if len(height_error) else math.nan
        flown = FlownPhase(
            phase.kind,
            phase.start_s,
            phase.end_s,
            height_rmse_m=height_rmse_m,
            height_max_error_m=height_max_error_m,
            estimate=_estimate_metrics(record, phase.start_s, phase.end_s),
            odometers=_odometer_metrics(record, phase.start_s, phase.end_s),
        )
        if phase.kind == "hover":
            out[phase.name] = _hover_phase(record, flown)
        elif phase.kind == "trajectory":
            out[phase.name] = _trajectory_phase(record, scenario, phase, flown)
        else:
            out[phase.name] = _reference_phase(record, refs, flown)
    return out


def _base_fields(flown: FlownPhase) -> dict[str, Any]:
    """The fields every flown phase shares, to build the phase of its kind from."""
    return {f.name: getattr(flown, f.name) for f in fields(FlownPhase)}


def _hover_phase(record: FlightRecord, flown: FlownPhase) -> HoverPhase:
    pos = record.truth_position.window(flown.start_s, flown.end_s)
    vel = record.truth_velocity.window(flown.start_s, flown.end_s)
    drift = np.linalg.norm(pos.values[:, :2] - pos.values[0, :2], axis=1)
    gps = record.gps_position.window(flown.start_s, flown.end_s)
    gps_max: float | None = None
    gps_rms: float | None = None
    if len(gps):
        gps_drift = np.linalg.norm(gps.values[:, :2] - gps.values[0, :2], axis=1)
        gps_max, gps_rms = float(gps_drift.max()), _rms(gps_drift)
    return HoverPhase(
        **_base_fields(flown),
        max_horizontal_drift_m=float(drift.max()),
        rms_horizontal_drift_m=_rms(drift),
        horizontal_speed_rms_mps=_rms(np.linalg.norm(vel.values[:, :2], axis=1)),
        gps_max_horizontal_drift_m=gps_max,
        gps_rms_horizontal_drift_m=gps_rms,
    )


def _trajectory_phase(
    record: FlightRecord, scenario: Scenario, phase: Phase, flown: FlownPhase
) -> TrajectoryPhase:
    pos = record.truth_position.window(phase.start_s, phase.end_s)
    rmse: float | None = None
    max_error: float | None = None
    path = _streamed_path(scenario, phase)
    if path is not None:
        t_ref, ref = path
        inside = (pos.t_s >= t_ref[0]) & (pos.t_s <= t_ref[-1])
        target = np.column_stack([np.interp(pos.t_s[inside], t_ref, ref[:, i]) for i in range(2)])
        err = np.linalg.norm(pos.values[inside, :2] - target, axis=1)
        rmse = _rms(err)
        max_error = float(err.max()) if len(err) else float("nan")
    return TrajectoryPhase(**_base_fields(flown), tracking_rmse_m=rmse, tracking_max_error_m=max_error)


def _reference_phase(
    record: FlightRecord, refs: list[Reference], flown: FlownPhase
) -> VelocityPhase | PositionPhase:
    """A velocity or position phase: the error to the reference in force, once settled."""
    pos = record.truth_position.window(flown.start_s, flown.end_s)
    errors = []
    for t, p, v in zip(pos.t_s, pos.values, record.truth_velocity.at(pos.t_s), strict=True):
        r = _reference_at(refs, t)
        if r is None or t - r.t_s < SETTLING_S or r.kind != flown.kind:
            continue
        if flown.kind == "velocity":
            errors.append(v[:2] - np.array(r.values["velocity_ne_mps"]))
        else:
            errors.append(p[:2] - np.array(r.values["position_ne_m"]))
    err = np.linalg.norm(np.array(errors), axis=1) if errors else np.zeros(0)
    rmse = _rms(err)
    max_error = float(err.max()) if len(err) else float("nan")
    if flown.kind == "velocity":
        return VelocityPhase(**_base_fields(flown), velocity_rmse_mps=rmse, velocity_max_error_mps=max_error)
    return PositionPhase(**_base_fields(flown), position_rmse_m=rmse, position_max_error_m=max_error)


def _streamed_path(scenario: Scenario, phase) -> tuple[np.ndarray, np.ndarray] | None:
    """(times (K,) [s], north/east (K, 2) [m]) of the position commands within a trajectory phase."""
    points = [
        (c.at_s, c.command.position_ne_m)
        for c in sent_commands(scenario)
        if isinstance(c.command, Position) and phase.start_s <= c.at_s <= phase.end_s
    ]
    if len(points) < 2:
        return None
    return np.array([t for t, _ in points]), np.array([p for _, p in points], dtype=float)


def airborne_window_s(
    record: FlightRecord, scenario: Scenario, touchdowns: list[tuple[float, float]]
) -> TimeWindow | None:
    """(start, end) of the airborne flight [s]: the take-off command to the last touchdown after it
    (the end of the record without one); None without a take-off."""
    takeoff_s = _command_time(scenario, "takeoff")
    if takeoff_s is None:
        return None
    later = [t for t, _ in touchdowns if t > takeoff_s + 1.0]
    if later:
        return TimeWindow(takeoff_s, later[-1])
    end = float(record.truth_position.t_s[-1]) if len(record.truth_position) else takeoff_s
    return TimeWindow(takeoff_s, end)


def _estimate_metrics(
    record: FlightRecord, start_s: float = -math.inf, end_s: float = math.inf
) -> EstimateMetrics | None:
    """The reported estimate (LOCAL_POSITION_NED) against truth and GPS over [start_s, end_s]."""
    est_p = record.estimate_position.window(start_s, end_s)
    est_v = record.estimate_velocity.window(start_s, end_s)
    if not len(est_p) or not len(record.truth_position):
        return None
    truth_p = record.truth_position.at(est_p.t_s)
    truth_v = record.truth_velocity.at(est_v.t_s)
    finite = np.all(np.isfinite(est_p.values[:, :2]), axis=1)
    v_error = est_v.values - truth_v
    position_error = np.linalg.norm(est_p.values[finite, :2] - truth_p[finite, :2], axis=1)
    vs_gps: float | None = None
    gps_v = record.gps_velocity.window(start_s, end_s)
    if len(gps_v) and len(est_v) > 1:
        # The estimate at the GPS times: the GPS's own error (about 0.1 m/s) is in this figure.
        estimate_at_gps = est_v.at(gps_v.t_s)[:, :2]
        vs_gps = _rms(np.linalg.norm(estimate_at_gps - gps_v.values, axis=1))
    return EstimateMetrics(
        velocity_rmse_mps=_rms(np.linalg.norm(v_error, axis=1)),
        horizontal_velocity_rmse_mps=_rms(np.linalg.norm(v_error[:, :2], axis=1)),
        vertical_velocity_rmse_mps=_rms(v_error[:, 2]),
        height_rmse_m=_rms(est_p.values[:, 2] - truth_p[:, 2]),
        height_max_error_m=float(np.max(np.abs(est_p.values[:, 2] - truth_p[:, 2]))),
        horizontal_position_rmse_m=_rms(position_error),
        horizontal_position_max_error_m=float(position_error.max()) if len(position_error) else math.nan,
        horizontal_velocity_rmse_vs_gps_mps=vs_gps,
    )


def _odometer_metrics(
    record: FlightRecord, start_s: float = -math.inf, end_s: float = math.inf
) -> dict[str, OdometerMetrics]:
    """Each sampled odometer's horizontal position error against truth over [start_s, end_s]."""
    out = {}
    for source, series in record.odometers.items():
        window = series.window(start_s, end_s)
        if not len(window) or not len(record.truth_position):
            continue
        error = np.linalg.norm(window.values - record.truth_position.at(window.t_s)[:, :2], axis=1)
        out[source] = OdometerMetrics(
            rmse_m=_rms(error), max_error_m=float(error.max()), final_error_m=float(error[-1])
        )
    return out


def _camera_cover_metrics(record: FlightRecord, scenario: Scenario) -> CameraCoverMetrics | None:
    """What followed each ``camera_cover`` fault (see :class:`CoverMetrics`); None without a cover."""
    covers = [f.at_s for f in scenario.faults if f.kind == "camera_cover"]
    if not covers:
        return None
    uncovers = [f.at_s for f in scenario.faults if f.kind == "camera_uncover"]
    transitions = mode_transitions(record)
    health = record.vision_health
    unhealthy = (
        (health.values.astype(int) & mavlink.OFNAV_VISION_HEALTH_UNHEALTHY) != 0
        if health is not None and len(health)
        else None
    )
    flow = record.flow
    out = []
    for i, cover_s in enumerate(covers):
        end_s = covers[i + 1] if i + 1 < len(covers) else math.inf
        uncover_s = next((t for t in uncovers if cover_s < t < end_s), None)

        def first_mode(name: str, start_s: float = cover_s, stop_s: float = end_s) -> float | None:
            return next((t for t, mode in transitions if mode == name and start_s <= t < stop_s), None)

        emergency_land_s = first_mode("EMERGENCY_LAND")
        lost_s: float | None = None
        back_s: float | None = None
        if health is not None and unhealthy is not None:
            window = (health.t_s >= cover_s) & (health.t_s < end_s)
            lost = np.flatnonzero(unhealthy & window)
            if len(lost):
                lost_s = float(health.t_s[lost[0]])
                back = np.flatnonzero(~unhealthy & window & (health.t_s > lost_s))
                back_s = float(health.t_s[back[0]]) if len(back) else None
        last_s: float | None = None
        after_last_s: float | None = None
        blind_drift_m: float | None = None
        if flow is not None and len(flow) and lost_s is not None:
            valid = np.any((flow.flags & mavlink.OFNAV_FLOW_FLAGS_VALID) != 0, axis=1)
            before = np.flatnonzero(valid & (flow.time_us / 1e6 <= lost_s))
            if len(before):
                last_s = float((flow.time_us[before[-1]] + flow.time_prev_us[before[-1]]) / 2e6)
                if emergency_land_s is not None:
                    after_last_s = emergency_land_s - last_s
        if lost_s is not None and len(record.truth_position):
            stop = [t for t in (back_s, emergency_land_s) if t is not None]
            stop_s = min(stop) if stop else float(record.truth_position.t_s[-1])
            ends = record.truth_position.at(np.array([lost_s, stop_s]))
            blind_drift_m = float(np.linalg.norm(ends[1, :2] - ends[0, :2]))
        out.append(
            CoverMetrics(
                cover_s=cover_s,
                uncover_s=uncover_s,
                emergency_land_s=emergency_land_s,
                disarmed_s=first_mode("DISARMED"),
                unhealthy_s=lost_s,
                healthy_again_s=back_s,
                last_valid_flow_field_mid_s=last_s,
                emergency_after_last_valid_field_s=after_last_s,
                emergency_after_cover_s=emergency_land_s - cover_s if emergency_land_s is not None else None,
                blind_drift_m=blind_drift_m,
            )
        )
    return CameraCoverMetrics(tuple(out))


def _gps_metrics(record: FlightRecord) -> GpsMetrics | None:
    gps_p, gps_v = record.gps_position, record.gps_velocity
    if not len(gps_p) or not len(record.truth_position):
        return None
    truth_p = record.truth_position.at(gps_p.t_s)
    truth_v = record.truth_velocity.at(gps_v.t_s)
    horizontal = np.linalg.norm(gps_p.values[:, :2] - truth_p[:, :2], axis=1)
    return GpsMetrics(
        horizontal_rmse_m=_rms(horizontal),
        horizontal_95pct_m=float(np.percentile(horizontal, 95)),
        vertical_rmse_m=_rms(gps_p.values[:, 2] - truth_p[:, 2]),
        horizontal_velocity_rmse_mps=_rms(np.linalg.norm(gps_v.values - truth_v[:, :2], axis=1)),
    )


def _error_figure(e: np.ndarray, reduce: Callable[[np.ndarray], Any]) -> float:
    """``reduce(e)`` as a float, NaN for no error to reduce."""
    return float(reduce(e)) if e.size else float("nan")


def _flow_metrics(record: FlightRecord, camera: CameraModel) -> FlowMetrics | None:
    flow = record.flow
    if flow is None or not len(flow):
        return None
    errors = flow_errors(record, camera)
    dt_ms = (flow.time_us - flow.time_prev_us) / 1e3
    span_s = (flow.time_us[-1] - flow.time_prev_us[0]) / 1e6
    modes = {
        _prediction_mode_name(v): int(np.sum(flow.prediction_mode == v))
        for v in sorted(set(flow.prediction_mode.tolist()))
    }
    vs_truth: FlowVsTruth | None = None
    by_mode: dict[str, PredictionModeFlow] | None = None
    if errors is not None:
        e = errors.error_px[errors.valid & np.all(np.isfinite(errors.true_px), axis=-1)]
        true_speed = np.linalg.norm(errors.true_px, axis=-1)
        vs_truth = FlowVsTruth(
            vectors_compared=int(e.size),
            median_error_px=_error_figure(e, np.median),
            mean_error_px=_error_figure(e, np.mean),
            p95_error_px=_error_figure(e, lambda x: np.percentile(x, 95)),
            max_error_px=_error_figure(e, np.max),
            failure_rate=_error_figure(e, lambda x: np.mean(x > FLOW_FAILURE_PX)),
            over_1px_fraction=_error_figure(e, lambda x: np.mean(x > 1.0)),
            median_true_displacement_px=float(np.nanmedian(true_speed)),
            p95_true_displacement_px=float(np.nanpercentile(true_speed, 95)),
        )
        by_mode = {}
        compared = errors.valid & np.all(np.isfinite(errors.true_px), axis=-1)
        for value in sorted(set(flow.prediction_mode.tolist())):
            fields = flow.prediction_mode == value
            e = errors.error_px[compared & fields[:, None]]
            by_mode[_prediction_mode_name(value)] = PredictionModeFlow(
                fields=int(fields.sum()),
                mean_search_area_px2=float(np.mean((2 * flow.search_radius_px[fields] + 1) ** 2)),
                valid_fraction=float(np.mean(errors.valid[fields])),
                median_error_px=_error_figure(e, np.median),
                mean_error_px=_error_figure(e, np.mean),
                p95_error_px=_error_figure(e, lambda x: np.percentile(x, 95)),
            )

    def flagged(flag: int) -> float:
        return float(np.mean((flow.flags & flag) != 0))

    return FlowMetrics(
        fields=len(flow),
        rate_hz=len(flow) / span_s if span_s > 0 else float("nan"),
        interval_ms=IntervalStatsMs(float(dt_ms.min()), float(dt_ms.max()), float(dt_ms.mean())),
        contiguous_fraction=float(np.mean(flow.time_prev_us[1:] == flow.time_us[:-1]))
        if len(flow) > 1
        else float("nan"),
        prediction_modes=modes,
        valid_fraction=flagged(mavlink.OFNAV_FLOW_FLAGS_VALID),
        low_texture_fraction=flagged(mavlink.OFNAV_FLOW_FLAGS_LOW_TEXTURE),
        out_of_image_fraction=flagged(mavlink.OFNAV_FLOW_FLAGS_OUT_OF_IMAGE),
        search_enlarged_fraction=flagged(mavlink.OFNAV_FLOW_FLAGS_SEARCH_ENLARGED),
        gated_fraction=flagged(mavlink.OFNAV_FLOW_FLAGS_GATED),
        mean_search_radius_px=float(flow.search_radius_px.mean()),
        # The block-matching search area: (2 r + 1)^2 candidate positions per vector.
        mean_search_area_px2=float(np.mean((2 * flow.search_radius_px + 1) ** 2)),
        mean_quality=float(flow.quality.mean()),
        vs_truth=vs_truth,
        by_prediction_mode=by_mode,
    )


def _prediction_mode_name(value: int) -> str:
    """NONE, ROTATION or FULL for an OFNAV_PREDICTION_MODE value."""
    entry = mavlink.enums["OFNAV_PREDICTION_MODE"].get(value)
    return entry.name.removeprefix("OFNAV_PREDICTION_MODE_") if entry is not None else str(value)


def mode_transitions(record: FlightRecord) -> list[ModeChange]:
    """Each change of the vehicle's reported mode (a FlightMode name, or the number if unknown)."""
    out: list[ModeChange] = []
    for t, m in zip(record.mode.t_s, record.mode.values, strict=True):
        name = FlightMode(int(m)).name if int(m) in FlightMode._value2member_map_ else str(int(m))
        if not out or out[-1].mode != name:
            out.append(ModeChange(float(t), name))
    return out


def _landing_metrics(scenario: Scenario, touchdowns: list[tuple[float, float]]) -> LandingMetrics:
    takeoff_s = _command_time(scenario, "takeoff")
    landings: list[tuple[float, float]] = []
    for t, v in touchdowns:
        if takeoff_s is None or t <= takeoff_s + 1.0:
            continue
        # A contact within a moment of the previous one is the same landing settling on its gear.
        if landings and t - landings[-1][0] < TOUCHDOWN_GROUP_S:
            continue
        landings.append((t, v))
    return LandingMetrics(
        touchdowns=len(landings),
        touchdown_vertical_speed_mps=float(landings[-1][1]) if landings else float("nan"),
        max_touchdown_vertical_speed_mps=float(max((v for _, v in landings), default=float("nan"))),
        touchdown_time_s=float(landings[-1][0]) if landings else float("nan"),
    )


def compute_metrics(
    run: RunInfo,
    record: FlightRecord,
    scenario: Scenario,
    touchdowns: list[tuple[float, float]],
    camera: CameraModel | None = None,
) -> FlightMetrics:
    """The metrics of one flight (see the module docstring).

    Args:
        run: the run's own figures and counters.
        touchdowns: (time [s], vertical speed at contact [m/s]) of every touchdown the simulator saw.
        camera: the simulated camera (for the true flow); None: the default camera.
    """
    camera = camera if camera is not None else CameraModel()
    window = airborne_window_s(record, scenario, touchdowns)
    start_s, end_s = window if window is not None else (-math.inf, math.inf)
    return FlightMetrics(
        run=run,
        takeoff=_takeoff_metrics(record, scenario),
        phases=_phase_metrics(record, scenario),
        landing=_landing_metrics(scenario, touchdowns),
        airborne_window_s=window,
        estimate_vs_truth=_estimate_metrics(record, start_s, end_s),
        odometers=_odometer_metrics(record, start_s, end_s),
        gps_vs_truth=_gps_metrics(record),
        camera_cover=_camera_cover_metrics(record, scenario),
        flow=_flow_metrics(record, camera),
        modes=tuple(mode_transitions(record)),
        status_texts=tuple(StatusText(round(t, 3), text) for t, text in record.status_texts),
    )
