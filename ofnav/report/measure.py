"""Computing a lockstep flight's metrics (:mod:`ofnav.report.metrics`) from its record, its scenario and
the run's own counters: :func:`compute_metrics`. What each figure means is said in the metrics module.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from ofnav.recorder import FlightRecord
from ofnav.report.flow_errors import FLOW_FAILURE_PX, flow_errors
from ofnav.report.metrics import (
    SETTLING_S,
    TOUCHDOWN_GROUP_S,
    CameraCoverMetrics,
    CoverMetrics,
    EstimateMetrics,
    FlightMetrics,
    FlowMetrics,
    FlownPhase,
    FlowVsTruth,
    GpsMetrics,
    HoverPhase,
    IntervalStatsMs,
    LandingMetrics,
    ModeChange,
    OdometerMetrics,
    PhaseMetrics,
    PhaseNotFlown,
    PositionPhase,
    PredictionModeFlow,
    RunInfo,
    StatusText,
    TakeoffMetrics,
    TimeWindow,
    TrajectoryPhase,
    VelocityPhase,
)
from ofnav.scenarios.spec import Phase, Scenario, sent_commands
from protocol.camera import CameraModel
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.custom_mode import flight_mode_of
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
    """Each change of the vehicle's reported mode (a FlightMode name, or the HEARTBEAT's custom mode
    if it holds none)."""
    out: list[ModeChange] = []
    for t, m in zip(record.mode.t_s, record.mode.values, strict=True):
        mode = flight_mode_of(int(m))
        name = mode.name if mode is not None else str(int(m))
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
