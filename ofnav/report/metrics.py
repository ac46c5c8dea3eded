"""The metrics of one lockstep flight, as dataclasses, from a :class:`ofnav.recorder.FlightRecord`, its
scenario and the run's own counters (computed by :mod:`ofnav.report.measure`); :meth:`FlightMetrics.to_json`
is metrics.json.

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

from dataclasses import dataclass, field
from typing import NamedTuple, TypeVar

from ground.flow_stage import FlowStageStats
from ofnav.report.json_form import ABSENT, JsonValue, object_to_json, rule
from protocol.mavlink.codec import LinkStats
from protocol.runtime.link_requests import LinkCounters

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
