"""Flight metrics, from a :class:`ofnav.recorder.FlightRecord` and its scenario (the plots:
:mod:`ofnav.report.plots`).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofnav.recorder import FlightRecord
from ofnav.report.flow_errors import FLOW_FAILURE_PX, flow_errors
from ofnav.scenarios.spec import Scenario
from protocol.camera import CameraModel
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink

#: Time allowed for a reference change to settle before tracking errors are counted [s].
SETTLING_S = 3.0
#: Contacts closer together than this are one landing (the gear settling) [s].
TOUCHDOWN_GROUP_S = 0.5


@dataclass(frozen=True)
class Reference:
    """The operator's reference in force from ``t_s`` (from the scenario's commands)."""

    t_s: float
    kind: str
    values: dict


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def _clean(value):
    """JSON-friendly: NaN and inf become None, numpy scalars become floats."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.floating | float):
        return None if not math.isfinite(float(value)) else round(float(value), 6)
    if isinstance(value, np.integer):
        return int(value)
    return value


def _command_time(scenario: Scenario, do: str) -> float | None:
    times = [c.at_s for c in scenario.commands if c.do == do]
    return times[0] if times else None


def _takeoff_metrics(record: FlightRecord, scenario: Scenario) -> dict:
    takeoff = next((c for c in scenario.commands if c.do == "takeoff"), None)
    if takeoff is None or not len(record.truth_position):
        return {}
    target = takeoff.args["height_m"]
    later = [c.at_s for c in scenario.commands if c.at_s > takeoff.at_s]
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
    return {
        "target_height_m": target,
        "time_to_within_10cm_s": within,
        "rise_time_10_90_s": t90 - t10,
        "overshoot_m": overshoot,
        "overshoot_pct": 100.0 * overshoot / span if span > 0 else float("nan"),
    }


def references(scenario: Scenario) -> list[Reference]:
    """The horizontal and height references the scenario's commands set, in time order."""
    refs: list[Reference] = []
    height: float | None = None
    for c in scenario.commands:
        if c.do == "takeoff":
            height = c.args["height_m"]
            refs.append(Reference(c.at_s, "hover", {"height_m": height}))
        elif c.do == "hover":
            refs.append(Reference(c.at_s, "hover", {"height_m": height}))
        elif c.do == "velocity":
            refs.append(
                Reference(
                    c.at_s, "velocity", {"velocity_ne_mps": c.args["velocity_ne_mps"], "height_m": height}
                )
            )
        elif c.do == "position":
            height = c.args["height_m"]
            refs.append(
                Reference(c.at_s, "position", {"position_ne_m": c.args["position_ne_m"], "height_m": height})
            )
        elif c.do in ("land", "emergency_land", "manual_mode", "disarm"):
            refs.append(Reference(c.at_s, c.do, {}))
    return refs


def _reference_at(refs: list[Reference], t: float) -> Reference | None:
    current = None
    for r in refs:
        if r.t_s <= t:
            current = r
    return current


def _phase_metrics(record: FlightRecord, scenario: Scenario) -> dict:
    refs = references(scenario)
    out = {}
    for phase in scenario.phases:
        pos = record.truth_position.window(phase.start_s, phase.end_s)
        vel = record.truth_velocity.window(phase.start_s, phase.end_s)
        result: dict = {"kind": phase.kind, "start_s": phase.start_s, "end_s": phase.end_s}
        if not len(pos):
            out[phase.name] = result
            continue
        ref = _reference_at(refs, phase.start_s)
        target_height = ref.values.get("height_m") if ref else None
        if target_height is not None:
            settled = pos.t_s >= (ref.t_s + SETTLING_S if phase.kind == "position" else phase.start_s)
            height_error = -pos.values[settled, 2] - target_height
            result["height_rmse_m"] = _rms(height_error)
            result["height_max_error_m"] = float(np.max(np.abs(height_error))) if len(height_error) else None
        if phase.kind == "hover":
            drift = np.linalg.norm(pos.values[:, :2] - pos.values[0, :2], axis=1)
            result["max_horizontal_drift_m"] = float(drift.max())
            result["rms_horizontal_drift_m"] = _rms(drift)
            result["horizontal_speed_rms_mps"] = _rms(np.linalg.norm(vel.values[:, :2], axis=1))
            gps = record.gps_position.window(phase.start_s, phase.end_s)
            if len(gps):
                gps_drift = np.linalg.norm(gps.values[:, :2] - gps.values[0, :2], axis=1)
                result["gps_max_horizontal_drift_m"] = float(gps_drift.max())
                result["gps_rms_horizontal_drift_m"] = _rms(gps_drift)
        elif phase.kind == "trajectory":
            path = _streamed_path(scenario, phase)
            if path is not None:
                t_ref, ref = path
                inside = (pos.t_s >= t_ref[0]) & (pos.t_s <= t_ref[-1])
                target = np.column_stack([np.interp(pos.t_s[inside], t_ref, ref[:, i]) for i in range(2)])
                err = np.linalg.norm(pos.values[inside, :2] - target, axis=1)
                result["tracking_rmse_m"] = _rms(err)
                result["tracking_max_error_m"] = float(err.max()) if len(err) else float("nan")
        else:
            errors = []
            for t, p, v in zip(pos.t_s, pos.values, record.truth_velocity.at(pos.t_s), strict=True):
                r = _reference_at(refs, t)
                if r is None or t - r.t_s < SETTLING_S or r.kind != phase.kind:
                    continue
                if phase.kind == "velocity":
                    errors.append(v[:2] - np.array(r.values["velocity_ne_mps"]))
                else:
                    errors.append(p[:2] - np.array(r.values["position_ne_m"]))
            err = np.linalg.norm(np.array(errors), axis=1) if errors else np.zeros(0)
            key = "velocity" if phase.kind == "velocity" else "position"
            unit = "mps" if key == "velocity" else "m"
            result[f"{key}_rmse_{unit}"] = _rms(err)
            result[f"{key}_max_error_{unit}"] = float(err.max()) if len(err) else float("nan")
        result["estimate"] = _estimate_metrics(record, phase.start_s, phase.end_s)
        odometers = _odometer_metrics(record, phase.start_s, phase.end_s)
        if odometers:
            result["odometers"] = odometers
        out[phase.name] = result
    return out


def _streamed_path(scenario: Scenario, phase) -> tuple[np.ndarray, np.ndarray] | None:
    """(times (K,) [s], north/east (K, 2) [m]) of the position commands within a trajectory phase."""
    points = [
        (c.at_s, c.args["position_ne_m"])
        for c in scenario.commands
        if c.do == "position" and phase.start_s <= c.at_s <= phase.end_s
    ]
    if len(points) < 2:
        return None
    return np.array([t for t, _ in points]), np.array([p for _, p in points], dtype=float)


def airborne_window_s(record: FlightRecord, scenario: Scenario, touchdowns: list[tuple[float, float]]):
    """(start, end) of the airborne flight [s]: the take-off command to the last touchdown after it
    (the end of the record without one); None without a take-off."""
    takeoff_s = _command_time(scenario, "takeoff")
    if takeoff_s is None:
        return None
    later = [t for t, _ in touchdowns if t > takeoff_s + 1.0]
    if later:
        return takeoff_s, later[-1]
    end = float(record.truth_position.t_s[-1]) if len(record.truth_position) else takeoff_s
    return takeoff_s, end


def _estimate_metrics(record: FlightRecord, start_s: float = -math.inf, end_s: float = math.inf) -> dict:
    """The reported estimate (LOCAL_POSITION_NED) against truth and GPS over [start_s, end_s]."""
    est_p = record.estimate_position.window(start_s, end_s)
    est_v = record.estimate_velocity.window(start_s, end_s)
    if not len(est_p) or not len(record.truth_position):
        return {}
    truth_p = record.truth_position.at(est_p.t_s)
    truth_v = record.truth_velocity.at(est_v.t_s)
    finite = np.all(np.isfinite(est_p.values[:, :2]), axis=1)
    v_error = est_v.values - truth_v
    position_error = np.linalg.norm(est_p.values[finite, :2] - truth_p[finite, :2], axis=1)
    out = {
        "velocity_rmse_mps": _rms(np.linalg.norm(v_error, axis=1)),
        "horizontal_velocity_rmse_mps": _rms(np.linalg.norm(v_error[:, :2], axis=1)),
        "vertical_velocity_rmse_mps": _rms(v_error[:, 2]),
        "height_rmse_m": _rms(est_p.values[:, 2] - truth_p[:, 2]),
        "height_max_error_m": float(np.max(np.abs(est_p.values[:, 2] - truth_p[:, 2]))),
        "horizontal_position_rmse_m": _rms(position_error),
        "horizontal_position_max_error_m": float(position_error.max()) if len(position_error) else math.nan,
    }
    gps_v = record.gps_velocity.window(start_s, end_s)
    if len(gps_v) and len(est_v) > 1:
        # The estimate at the GPS times: the GPS's own error (about 0.1 m/s) is in this figure.
        estimate_at_gps = est_v.at(gps_v.t_s)[:, :2]
        vs_gps = np.linalg.norm(estimate_at_gps - gps_v.values, axis=1)
        out["horizontal_velocity_rmse_vs_gps_mps"] = _rms(vs_gps)
    return out


def _odometer_metrics(record: FlightRecord, start_s: float = -math.inf, end_s: float = math.inf) -> dict:
    """Each sampled odometer's horizontal position error against truth over [start_s, end_s]."""
    out = {}
    for source, series in record.odometers.items():
        window = series.window(start_s, end_s)
        if not len(window) or not len(record.truth_position):
            continue
        error = np.linalg.norm(window.values - record.truth_position.at(window.t_s)[:, :2], axis=1)
        out[source] = {
            "rmse_m": _rms(error),
            "max_error_m": float(error.max()),
            "final_error_m": float(error[-1]),
        }
    return out


def _camera_cover_metrics(record: FlightRecord, scenario: Scenario) -> dict:
    """What followed each ``camera_cover`` fault: the vision estimate's loss and return, the blind
    flight's drift (truth), and the emergency landing if the cover lasted too long.

    Returns ``{"covers": [...]}`` (empty dict without a cover), one dict per cover with the times [s]
    ``cover_s``, ``uncover_s``, ``unhealthy_s`` (first unhealthy vision state after the cover),
    ``healthy_again_s``, ``emergency_land_s``, ``disarmed_s`` (None where it did not happen before the
    next cover), ``last_valid_flow_field_mid_s`` (the middle of the last flow field with a valid vector
    before the estimate's loss), ``emergency_after_last_valid_field_s``, ``emergency_after_cover_s``, and
    ``blind_drift_m``: the truth's horizontal displacement while the estimate was unusable [m].
    """
    covers = [f.at_s for f in scenario.faults if f.kind == "camera_cover"]
    if not covers:
        return {}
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

        item: dict = {"cover_s": cover_s, "uncover_s": uncover_s}
        item["emergency_land_s"] = first_mode("EMERGENCY_LAND")
        item["disarmed_s"] = first_mode("DISARMED")
        lost_s = back_s = None
        if unhealthy is not None:
            window = (health.t_s >= cover_s) & (health.t_s < end_s)
            lost = np.flatnonzero(unhealthy & window)
            if len(lost):
                lost_s = float(health.t_s[lost[0]])
                back = np.flatnonzero(~unhealthy & window & (health.t_s > lost_s))
                back_s = float(health.t_s[back[0]]) if len(back) else None
        item["unhealthy_s"] = lost_s
        item["healthy_again_s"] = back_s
        if flow is not None and len(flow) and lost_s is not None:
            valid = np.any((flow.flags & mavlink.OFNAV_FLOW_FLAGS_VALID) != 0, axis=1)
            before = np.flatnonzero(valid & (flow.time_us / 1e6 <= lost_s))
            if len(before):
                last_s = float((flow.time_us[before[-1]] + flow.time_prev_us[before[-1]]) / 2e6)
                item["last_valid_flow_field_mid_s"] = last_s
                if item["emergency_land_s"] is not None:
                    item["emergency_after_last_valid_field_s"] = item["emergency_land_s"] - last_s
        if item["emergency_land_s"] is not None:
            item["emergency_after_cover_s"] = item["emergency_land_s"] - cover_s
        if lost_s is not None and len(record.truth_position):
            stop = [t for t in (back_s, item["emergency_land_s"]) if t is not None]
            stop_s = min(stop) if stop else float(record.truth_position.t_s[-1])
            ends = record.truth_position.at(np.array([lost_s, stop_s]))
            item["blind_drift_m"] = float(np.linalg.norm(ends[1, :2] - ends[0, :2]))
        out.append(item)
    return {"covers": out}


def _gps_metrics(record: FlightRecord) -> dict:
    gps_p, gps_v = record.gps_position, record.gps_velocity
    if not len(gps_p) or not len(record.truth_position):
        return {}
    truth_p = record.truth_position.at(gps_p.t_s)
    truth_v = record.truth_velocity.at(gps_v.t_s)
    horizontal = np.linalg.norm(gps_p.values[:, :2] - truth_p[:, :2], axis=1)
    return {
        "horizontal_rmse_m": _rms(horizontal),
        "horizontal_95pct_m": float(np.percentile(horizontal, 95)),
        "vertical_rmse_m": _rms(gps_p.values[:, 2] - truth_p[:, 2]),
        "horizontal_velocity_rmse_mps": _rms(np.linalg.norm(gps_v.values - truth_v[:, :2], axis=1)),
    }


def _flow_metrics(record: FlightRecord, camera: CameraModel) -> dict:
    flow = record.flow
    if flow is None or not len(flow):
        return {"fields": 0}
    errors = flow_errors(record, camera)
    dt_ms = (flow.time_us - flow.time_prev_us) / 1e3
    span_s = (flow.time_us[-1] - flow.time_prev_us[0]) / 1e6
    modes = {
        _prediction_mode_name(v): int(np.sum(flow.prediction_mode == v))
        for v in sorted(set(flow.prediction_mode.tolist()))
    }
    out: dict = {
        "fields": len(flow),
        "rate_hz": len(flow) / span_s if span_s > 0 else float("nan"),
        "interval_ms": {"min": float(dt_ms.min()), "max": float(dt_ms.max()), "mean": float(dt_ms.mean())},
        "contiguous_fraction": float(np.mean(flow.time_prev_us[1:] == flow.time_us[:-1]))
        if len(flow) > 1
        else float("nan"),
        "prediction_modes": modes,
        "valid_fraction": float(np.mean((flow.flags & mavlink.OFNAV_FLOW_FLAGS_VALID) != 0)),
        "low_texture_fraction": float(np.mean((flow.flags & mavlink.OFNAV_FLOW_FLAGS_LOW_TEXTURE) != 0)),
        "out_of_image_fraction": float(np.mean((flow.flags & mavlink.OFNAV_FLOW_FLAGS_OUT_OF_IMAGE) != 0)),
        "search_enlarged_fraction": float(
            np.mean((flow.flags & mavlink.OFNAV_FLOW_FLAGS_SEARCH_ENLARGED) != 0)
        ),
        "gated_fraction": float(np.mean((flow.flags & mavlink.OFNAV_FLOW_FLAGS_GATED) != 0)),
        "mean_search_radius_px": float(flow.search_radius_px.mean()),
        # The block-matching search area: (2 r + 1)^2 candidate positions per vector.
        "mean_search_area_px2": float(np.mean((2 * flow.search_radius_px + 1) ** 2)),
        "mean_quality": float(flow.quality.mean()),
    }
    if errors is not None:
        e = errors.error_px[errors.valid & np.all(np.isfinite(errors.true_px), axis=-1)]
        true_speed = np.linalg.norm(errors.true_px, axis=-1)
        out["vs_truth"] = {
            "vectors_compared": int(e.size),
            "median_error_px": float(np.median(e)) if e.size else float("nan"),
            "mean_error_px": float(np.mean(e)) if e.size else float("nan"),
            "p95_error_px": float(np.percentile(e, 95)) if e.size else float("nan"),
            "max_error_px": float(np.max(e)) if e.size else float("nan"),
            "failure_rate": float(np.mean(e > FLOW_FAILURE_PX)) if e.size else float("nan"),
            "over_1px_fraction": float(np.mean(e > 1.0)) if e.size else float("nan"),
            "median_true_displacement_px": float(np.nanmedian(true_speed)),
            "p95_true_displacement_px": float(np.nanpercentile(true_speed, 95)),
        }
        by_mode = {}
        compared = errors.valid & np.all(np.isfinite(errors.true_px), axis=-1)
        for value in sorted(set(flow.prediction_mode.tolist())):
            fields = flow.prediction_mode == value
            e = errors.error_px[compared & fields[:, None]]
            by_mode[_prediction_mode_name(value)] = {
                "fields": int(fields.sum()),
                "mean_search_area_px2": float(np.mean((2 * flow.search_radius_px[fields] + 1) ** 2)),
                "valid_fraction": float(np.mean(errors.valid[fields])),
                "median_error_px": float(np.median(e)) if e.size else float("nan"),
                "mean_error_px": float(np.mean(e)) if e.size else float("nan"),
                "p95_error_px": float(np.percentile(e, 95)) if e.size else float("nan"),
            }
        out["by_prediction_mode"] = by_mode
    return out


def _prediction_mode_name(value: int) -> str:
    """NONE, ROTATION or FULL for an OFNAV_PREDICTION_MODE value."""
    entry = mavlink.enums["OFNAV_PREDICTION_MODE"].get(value)
    return entry.name.removeprefix("OFNAV_PREDICTION_MODE_") if entry is not None else str(value)


def mode_transitions(record: FlightRecord) -> list[tuple[float, str]]:
    """(time [s], mode name) at each change of the vehicle's reported mode."""
    out: list[tuple[float, str]] = []
    for t, m in zip(record.mode.t_s, record.mode.values, strict=True):
        name = FlightMode(int(m)).name if int(m) in FlightMode._value2member_map_ else str(int(m))
        if not out or out[-1][1] != name:
            out.append((float(t), name))
    return out


def compute_metrics(
    record: FlightRecord,
    scenario: Scenario,
    touchdowns: list[tuple[float, float]],
    camera: CameraModel | None = None,
) -> dict:
    """The metrics of one flight (see the module docstring); JSON-ready.

    Args:
        touchdowns: (time [s], vertical speed at contact [m/s]) of every touchdown the simulator saw.
        camera: the simulated camera (for the true flow); None: the default camera.
    """
    camera = camera if camera is not None else CameraModel()
    takeoff_s = _command_time(scenario, "takeoff")
    landings: list[tuple[float, float]] = []
    for t, v in touchdowns:
        if takeoff_s is None or t <= takeoff_s + 1.0:
            continue
        # A contact within a moment of the previous one is the same landing settling on its gear.
        if landings and t - landings[-1][0] < TOUCHDOWN_GROUP_S:
            continue
        landings.append((t, v))
    window = airborne_window_s(record, scenario, touchdowns)
    metrics = {
        "takeoff": _takeoff_metrics(record, scenario),
        "phases": _phase_metrics(record, scenario),
        "landing": {
            "touchdowns": len(landings),
            "touchdown_vertical_speed_mps": landings[-1][1] if landings else float("nan"),
            "max_touchdown_vertical_speed_mps": max((v for _, v in landings), default=float("nan")),
            "touchdown_time_s": landings[-1][0] if landings else float("nan"),
        },
        "airborne_window_s": window,
        "estimate_vs_truth": _estimate_metrics(record, *(window or (-math.inf, math.inf))),
        "odometers": _odometer_metrics(record, *(window or (-math.inf, math.inf))),
        "gps_vs_truth": _gps_metrics(record),
        "camera_cover": _camera_cover_metrics(record, scenario),
        "flow": _flow_metrics(record, camera),
        "modes": mode_transitions(record),
        "status_texts": [(round(t, 3), text) for t, text in record.status_texts],
    }
    return _clean(metrics)
