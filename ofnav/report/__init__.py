"""Flight metrics and plots, from a :class:`ofnav.recorder.FlightRecord` and its scenario.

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
- the ground's optic flow (OFNAV_FLOW_FIELD) against the true flow of each region, computed from the
  truth poses at the two frame times (:mod:`sim.truth_flow`): rate and intervals, end-point error of
  the displacement over each pair, failures, validity, prediction modes, search radii and areas, and
  the error by prediction mode.
- a covered camera (faults ``camera_cover`` / ``camera_uncover``): for each cover, when the vision
  estimate turned unhealthy and came back, how far the vehicle drifted flying blind meanwhile, and when
  the emergency landing began, after the cover and after the middle of the last valid flow field.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

from ofnav.recorder import FlightRecord, Series
from ofnav.scenarios.spec import Scenario, sent_commands
from protocol.camera import CENTRE_REGION, CameraModel
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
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
from sim.truth_flow import true_displacement_px

#: Time allowed for a reference change to settle before tracking errors are counted [s].
SETTLING_S = 3.0
#: Contacts closer together than this are one landing (the gear settling) [s].
TOUCHDOWN_GROUP_S = 0.5
#: A flow vector whose displacement is this far from the truth is a failure [px] (as bench/flow.py).
FLOW_FAILURE_PX = 5.0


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
    takeoff = next((c for c in scenario.commands if isinstance(c.command, Takeoff)), None)
    if takeoff is None or not isinstance(takeoff.command, Takeoff) or not len(record.truth_position):
        return {}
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
        (c.at_s, c.command.position_ne_m)
        for c in sent_commands(scenario)
        if isinstance(c.command, Position) and phase.start_s <= c.at_s <= phase.end_s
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


@dataclass(frozen=True, eq=False)
class FlowErrors:
    """The ground's flow against truth, per message and region.

    Attributes:
        t_s: (M,) time of the newer frame [s].
        dt_s: (M,) the pair's interval [s].
        measured_px: (M, 9, 2) measured displacement over the pair [px] (NaN where not valid).
        true_px: (M, 9, 2) true displacement [px] (NaN where the truth is unknown).
        valid: (M, 9) the vector was flagged valid.
    """

    t_s: np.ndarray
    dt_s: np.ndarray
    measured_px: np.ndarray
    true_px: np.ndarray
    valid: np.ndarray

    @property
    def error_px(self) -> np.ndarray:
        """(M, 9) end-point error of the valid vectors [px] (NaN elsewhere)."""
        return np.linalg.norm(self.measured_px - self.true_px, axis=-1)


def _poses_at(record: FlightRecord, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_WB (M, 3, 3), p_W (M, 3)) from the truth feed at times ``t_s`` (exact at its samples)."""
    q = record.truth_q_wxyz.at(t_s)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return R, record.truth_position.at(t_s)


def flow_errors(record: FlightRecord, camera: CameraModel) -> FlowErrors | None:
    """The flow fields of ``record`` against the truth; None without flow or truth."""
    flow = record.flow
    if flow is None or not len(flow) or record.truth_q_wxyz is None or len(record.truth_q_wxyz) < 2:
        return None
    t2 = flow.time_us / 1e6
    t1 = flow.time_prev_us / 1e6
    truth_t = record.truth_position.t_s
    known = (t1 >= truth_t[0]) & (t2 <= truth_t[-1])
    R1, p1 = _poses_at(record, t1)
    R2, p2 = _poses_at(record, t2)
    true = np.full(flow.positions_px.shape, np.nan)
    for k in np.flatnonzero(known & (p1[:, 2] < 0) & (p2[:, 2] < 0)):
        true[k] = true_displacement_px(camera, R1[k], p1[k], R2[k], p2[k], flow.positions_px[k])
    dt = t2 - t1
    valid = (flow.flags & mavlink.OFNAV_FLOW_FLAGS_VALID) != 0
    measured = np.where(valid[..., None], flow.flow_pxps * dt[:, None, None], np.nan)
    return FlowErrors(t_s=t2, dt_s=dt, measured_px=measured, true_px=true, valid=valid)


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


def _mode_spans(record: FlightRecord) -> list[tuple[float, float, str]]:
    transitions = mode_transitions(record)
    end = float(record.mode.t_s[-1]) if len(record.mode) else 0.0
    return [
        (t, transitions[i + 1][0] if i + 1 < len(transitions) else end, name)
        for i, (t, name) in enumerate(transitions)
    ]


def _plot_series(ax, series: Series, column: int | None, label: str, **style) -> None:
    if not len(series):
        return
    values = series.values if column is None else series.values[:, column]
    ax.plot(series.t_s, values, label=label, **style)


def write_plots(
    record: FlightRecord, scenario: Scenario, out_dir, camera: CameraModel | None = None
) -> list[str]:
    """Writes the flight's PNG plots into ``out_dir``; returns their file names."""
    names = []
    truth = {"color": "black", "linewidth": 1.0}
    est = {"color": "tab:blue", "linewidth": 1.0}
    gps = {"color": "tab:orange", "linewidth": 0.8, "alpha": 0.8}
    title = f"{scenario.name} (seed {scenario.seed})"

    fig, ax = plt.subplots(figsize=(6.5, 6))
    if len(record.gps_position):
        ax.plot(
            record.gps_position.values[:, 1],
            record.gps_position.values[:, 0],
            ".",
            markersize=2,
            label="GPS",
            color="tab:orange",
            alpha=0.5,
        )
    if len(record.estimate_position):
        ax.plot(
            record.estimate_position.values[:, 1],
            record.estimate_position.values[:, 0],
            label="estimate",
            **est,
        )
    if len(record.truth_position):
        ax.plot(
            record.truth_position.values[:, 1], record.truth_position.values[:, 0], label="truth", **truth
        )
    reference = [c.command.position_ne_m for c in sent_commands(scenario) if isinstance(c.command, Position)]
    if reference:
        ref = np.array(reference, dtype=float)
        ax.plot(ref[:, 1], ref[:, 0], "x", markersize=3, color="tab:green", label="position references")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"{title}: trajectory, top view")
    names.append(_save(fig, out_dir, "trajectory.png"))

    names.append(_position_plot(record, title, out_dir, truth, est, gps))

    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax = axes[0]
    if len(record.truth_position):
        ax.plot(record.truth_position.t_s, -record.truth_position.values[:, 2], label="truth", **truth)
    if len(record.estimate_position):
        ax.plot(record.estimate_position.t_s, -record.estimate_position.values[:, 2], label="estimate", **est)
    _plot_series(ax, record.baro_height, None, "barometer", color="tab:green", linewidth=0.6, alpha=0.7)
    if len(record.gps_position):
        ax.plot(record.gps_position.t_s, -record.gps_position.values[:, 2], label="GPS", **gps)
    ax.set_ylabel("height [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    ax.set_title(f"{title}: height")
    ax = axes[1]
    _plot_series(ax, record.thrust, None, "thrust command", color="tab:red", linewidth=0.8)
    ax.set_ylabel("thrust [N]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)
    names.append(_save(fig, out_dir, "height.png"))

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, axis_name in enumerate(("north", "east", "down")):
        ax = axes[i]
        _plot_series(ax, record.truth_velocity, i, "truth", **truth)
        _plot_series(ax, record.estimate_velocity, i, "estimate", **est)
        if i < 2:
            _plot_series(ax, record.gps_velocity, i, "GPS", **gps)
        ax.set_ylabel(f"v {axis_name} [m/s]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: velocity")
    axes[-1].set_xlabel("time [s]")
    names.append(_save(fig, out_dir, "velocity.png"))

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, axis_name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[i]
        for series, label, style in (
            (record.truth_attitude_rpy, "truth", truth),
            (record.estimate_attitude_rpy, "AHRS", est),
        ):
            if len(series):
                ax.plot(series.t_s, np.degrees(series.values[:, i]), label=label, **style)
        ax.set_ylabel(f"{axis_name} [deg]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: attitude")
    axes[-1].set_xlabel("time [s]")
    names.append(_save(fig, out_dir, "attitude.png"))

    fig, ax = plt.subplots(figsize=(10, 3))
    modes = list(FlightMode)
    for start, end, name in _mode_spans(record):
        level = modes.index(FlightMode[name]) if name in FlightMode.__members__ else -1
        ax.plot([start, end], [level, level], linewidth=6, solid_capstyle="butt")
        ax.text(start, level + 0.25, name, fontsize=7)
    ax.set_yticks(range(len(modes)), [m.name for m in modes], fontsize=7)
    for t, _ in record.status_texts:
        ax.axvline(t, color="grey", linewidth=0.5, alpha=0.5)
    ax.set_xlabel("time [s]")
    ax.set_title(f"{title}: flight modes (grey: status texts)")
    ax.grid(True, axis="x", alpha=0.3)
    names.append(_save(fig, out_dir, "modes.png"))

    errors = flow_errors(record, camera if camera is not None else CameraModel())
    if errors is not None:
        names.append(_flow_plot(errors, title, out_dir))
        names.append(_integrated_flow_plot(errors, title, out_dir))
    return names


def _position_plot(record: FlightRecord, title: str, out_dir, truth: dict, est: dict, gps: dict) -> str:
    """North and east over time: the reported estimate, both odometers when sampled, GPS and truth
    (the paper's Figs. 7 and 8)."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    odometer_styles = {
        "flow": {"color": "tab:purple", "linewidth": 0.8, "linestyle": "--"},
        "ekf": {"color": "tab:cyan", "linewidth": 0.8, "linestyle": ":"},
    }
    for i, axis_name in enumerate(("north", "east")):
        ax = axes[i]
        _plot_series(ax, record.gps_position, i, "GPS", **gps)
        _plot_series(ax, record.truth_position, i, "truth", **truth)
        _plot_series(ax, record.estimate_position, i, "estimate (flown)", **est)
        for source, series in record.odometers.items():
            _plot_series(ax, series, i, f"odometer: {source}", **odometer_styles.get(source, {}))
        ax.set_ylabel(f"{axis_name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{title}: horizontal position")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, "position.png")


def _integrated_flow_plot(errors: FlowErrors, title: str, out_dir) -> str:
    """The image displacement at the image centre, the flow integrated over the flight, measured
    against truth (the paper's Fig. 9); a pair without a valid centre vector adds nothing to the
    measured sum."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    c = CENTRE_REGION
    known = np.all(np.isfinite(errors.true_px[:, c]), axis=-1)
    for i, axis_name in enumerate(("x", "y")):
        ax = axes[i]
        true_sum = np.cumsum(np.where(known, errors.true_px[:, c, i], 0.0))
        measured_sum = np.cumsum(np.nan_to_num(errors.measured_px[:, c, i]))
        ax.plot(errors.t_s, true_sum, label="truth", color="black", linewidth=1.0)
        ax.plot(errors.t_s, measured_sum, label="ground optic flow", color="tab:blue", linewidth=1.0)
        ax.set_ylabel(f"displacement {axis_name} [px]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: integrated optic flow at the image centre")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, "integrated_flow.png")


def _flow_plot(errors: FlowErrors, title: str, out_dir) -> str:
    """The centre region's flow against truth, and every vector's error, over time."""
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    c = CENTRE_REGION
    for i, axis_name in enumerate(("x", "y")):
        ax = axes[i]
        true_pxps = errors.true_px[:, c, i] / errors.dt_s
        ax.plot(errors.t_s, true_pxps, label="truth", color="black", linewidth=1.0)
        ax.plot(
            errors.t_s,
            errors.measured_px[:, c, i] / errors.dt_s,
            ".",
            markersize=2,
            label="ground optic flow",
            color="tab:blue",
        )
        ax.set_ylabel(f"flow {axis_name} [px/s]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: optic flow at the image centre, and the error of all 9 vectors")
    ax = axes[2]
    err = errors.error_px
    t = np.repeat(errors.t_s[:, None], err.shape[1], axis=1)
    shown = np.isfinite(err)
    ax.semilogy(t[shown], np.maximum(err[shown], 1e-3), ".", markersize=1.5, color="tab:red", alpha=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # pairs without a valid vector
        median = np.nanmedian(err, axis=1)
    ax.semilogy(errors.t_s, median, color="black", linewidth=0.8, label="median")
    ax.axhline(FLOW_FAILURE_PX, color="grey", linewidth=0.8, linestyle="--", label="failure")
    ax.set_ylabel("displacement error [px]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return _save(fig, out_dir, "flow.png")


def _save(fig, out_dir, name: str) -> str:
    fig.tight_layout()
    fig.savefig(f"{out_dir}/{name}", dpi=110)
    plt.close(fig)
    return name
