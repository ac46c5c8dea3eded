"""The five vision scenarios flown on the vision estimator, over several seeds, against the targets.

Flies each scenario (lockstep, vision estimator) for ``--seeds`` seeds, writing each flight's
metrics.json, flight.tlog and plots into ``--out``/<scenario>-seed<N>/, then two comparisons:

- the prediction feedback (the 3NKF loop, section 3.1) on versus off (``flight.flow_prediction =
  false``): the block-matching search area and the flow error against truth, on the 200 s hover and
  on the trajectories;
- the two odometer sources (``flight.odometer``): each flight measures both against truth (the one
  flown and the one alongside); the position hover and the trajectories are also flown on the other.

Prints the figures per scenario and seed, their seed means against the targets, and writes everything
as JSON (``--json``, default out/bench/vision_scenarios.json). The targets, seed-averaged:
the 200 s velocity-based hover drifts <= 0.5 m at most, the position-based hover <= 0.2 m, velocity
RMSE <= 0.05 m/s, height RMSE <= 0.10 m, touchdown <= 0.5 m/s.

Usage: ``python -m bench.vision_scenarios [--seeds 1 2 3] [--only NAME ...] [--no-comparisons]``
(about 25 minutes for everything on a quiet 2-core machine; ``--jobs 2`` flies two at a time).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from ofnav.report.json_form import to_json
from ofnav.report.metrics import FlightMetrics, FlowMetrics, HoverPhase, TrajectoryPhase, VelocityPhase

SCENARIOS = ("velocity_hover", "position_hover", "indoor_low_texture", "trajectories_gusts", "camera_covered")
TARGETS = {
    "velocity_hover_max_drift_m": 0.5,
    "position_hover_max_drift_m": 0.2,
    "velocity_rmse_mps": 0.05,
    "height_rmse_m": 0.10,
    "touchdown_mps": 0.5,
}


def fly(name: str, seed: int, out: Path | None, **flight_spec) -> FlightMetrics:
    """One flight; its metrics (written with the tlog and the plots when ``out`` is given)."""
    from ofnav.flight import Flight
    from ofnav.scenarios.spec import load_scenario

    scenario = load_scenario(name).with_seed(seed)
    if flight_spec:
        scenario = replace(scenario, flight=replace(scenario.flight, **flight_spec))
    return Flight(scenario, out).run().metrics


def _first_hover(m: FlightMetrics) -> HoverPhase | None:
    return next((p for p in m.phases.values() if isinstance(p, HoverPhase)), None)


def _flow_of(m: FlightMetrics) -> FlowMetrics:
    if m.flow is None:
        raise ValueError(f"{m.run.scenario} seed {m.run.seed}: the ground sent no flow field")
    return m.flow


def summary(name: str, m: FlightMetrics) -> dict:
    """The figures the report tabulates for one flight (as in metrics.json: rounded, null if missing)."""
    estimate = m.estimate_vs_truth
    flow = m.flow
    row: dict = {
        "velocity_rmse_mps": estimate.velocity_rmse_mps if estimate else None,
        "horizontal_velocity_rmse_mps": estimate.horizontal_velocity_rmse_mps if estimate else None,
        "velocity_rmse_vs_gps_mps": estimate.horizontal_velocity_rmse_vs_gps_mps if estimate else None,
        "height_rmse_m": estimate.height_rmse_m if estimate else None,
        "position_rmse_m": estimate.horizontal_position_rmse_m if estimate else None,
        "touchdown_mps": m.landing.max_touchdown_vertical_speed_mps,
        "modes": " ".join(m.mode_names),
        "odometer_rmse_m": {k: v.rmse_m for k, v in m.odometers.items()},
        "odometer_max_m": {k: v.max_error_m for k, v in m.odometers.items()},
        "search_area_px2": flow.mean_search_area_px2 if flow else None,
        "flow_median_error_px": flow.vs_truth.median_error_px if flow and flow.vs_truth else None,
        "real_time_factor": m.run.real_time_factor,
    }
    hover = _first_hover(m)
    if name == "velocity_hover":
        hover = m.phase("hover_200s", HoverPhase)
        row["flown_height_rmse_m"] = hover.height_rmse_m
        for leg in ("forward", "backward", "right", "left"):
            phase = m.phase(leg, VelocityPhase)
            row[f"{leg}_tracking_rmse_mps"] = phase.velocity_rmse_mps
            row[f"{leg}_estimate_velocity_rmse_mps"] = (
                phase.estimate.horizontal_velocity_rmse_mps if phase.estimate else None
            )
    if hover is not None:
        row["hover_max_drift_m"] = hover.max_horizontal_drift_m
        row["hover_rms_drift_m"] = hover.rms_horizontal_drift_m
        row["hover_gps_max_drift_m"] = hover.gps_max_horizontal_drift_m
        row["hover_gps_rms_drift_m"] = hover.gps_rms_horizontal_drift_m
        e = hover.estimate
        row["hover_velocity_rmse_mps"] = e.horizontal_velocity_rmse_mps if e else None
        row["hover_velocity_rmse_vs_gps_mps"] = e.horizontal_velocity_rmse_vs_gps_mps if e else None
        row["hover_height_rmse_m"] = e.height_rmse_m if e else None
        row["hover_position_max_error_m"] = e.horizontal_position_max_error_m if e else None
    for phase_name, flown in m.phases.items():
        if isinstance(flown, TrajectoryPhase):
            row[f"{phase_name}_tracking_rmse_m"] = flown.tracking_rmse_m
            row[f"{phase_name}_tracking_max_m"] = flown.tracking_max_error_m
    covers = m.camera_cover.covers if m.camera_cover is not None else ()
    for i, cover in enumerate(covers, start=1):
        row[f"cover{i}_blind_drift_m"] = cover.blind_drift_m
        row[f"cover{i}_vision_back_after_uncover_s"] = (
            cover.healthy_again_s - cover.uncover_s
            if cover.healthy_again_s is not None and cover.uncover_s is not None
            else None
        )
        row[f"cover{i}_emergency_after_last_valid_field_s"] = cover.emergency_after_last_valid_field_s
    return {key: to_json(value) for key, value in row.items()}


def mean_of(rows: list[dict]) -> dict:
    """Seed means of the numeric figures (nested dicts per key)."""
    out: dict = {}
    for key in rows[0]:
        values = [r.get(key) for r in rows]
        tables = [v for v in values if isinstance(v, dict)]
        if len(tables) == len(values):
            out[key] = {k: _mean([v.get(k) for v in tables]) for k in rows[0][key]}
        elif all(isinstance(v, int | float) or v is None for v in values):
            out[key] = _mean(values)
    return out


def _mean(values: list) -> float | None:
    numbers = [v for v in values if isinstance(v, int | float) and math.isfinite(v)]
    return round(float(np.mean(numbers)), 4) if numbers else None


def verdicts(means: dict[str, dict]) -> list[tuple[str, float | None, float, bool]]:
    """(target, seed mean, limit, met) for each of the targets."""
    hover, position = means.get("velocity_hover", {}), means.get("position_hover", {})
    checks = [
        (
            "200 s velocity-based hover: max drift [m]",
            hover.get("hover_max_drift_m"),
            "velocity_hover_max_drift_m",
        ),
        (
            "position-based hover: max drift [m]",
            position.get("hover_max_drift_m"),
            "position_hover_max_drift_m",
        ),
    ]
    for name, m in means.items():
        checks.append((f"{name}: velocity RMSE [m/s]", m.get("velocity_rmse_mps"), "velocity_rmse_mps"))
        checks.append((f"{name}: height RMSE [m]", m.get("height_rmse_m"), "height_rmse_m"))
        checks.append((f"{name}: touchdown [m/s]", m.get("touchdown_mps"), "touchdown_mps"))
    return [(label, v, TARGETS[key], v is not None and v <= TARGETS[key]) for label, v, key in checks]


def _job(args: tuple) -> tuple[tuple, FlightMetrics]:
    name, seed, out, spec = args
    return args, fly(name, seed, out, **spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--only", nargs="+", choices=SCENARIOS, help="fly only these scenarios")
    parser.add_argument("--no-comparisons", action="store_true", help="skip prediction off and odometer runs")
    parser.add_argument("--jobs", type=int, default=1, help="flights at a time (separate processes)")
    parser.add_argument("--out", type=Path, default=Path("out/vision_scenarios"))
    parser.add_argument("--json", type=Path, default=Path("out/bench/vision_scenarios.json"))
    args = parser.parse_args(argv)
    names = args.only or list(SCENARIOS)
    jobs: list[tuple] = [(n, s, args.out / f"{n}-seed{s}", {}) for n in names for s in args.seeds]
    if not args.no_comparisons:
        for s in args.seeds:
            for n in ("velocity_hover", "trajectories_gusts"):
                if n in names:
                    jobs.append((n, s, None, {"flow_prediction": False}))
            for n in ("position_hover", "trajectories_gusts"):
                if n in names:
                    jobs.append((n, s, None, {"odometer": "flow"}))
    results: dict[tuple, FlightMetrics] = {}
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            for key, metrics in pool.map(_job, jobs):
                results[(key[0], key[1], json.dumps(key[3], sort_keys=True))] = metrics
                print(f"flown {key[0]} seed {key[1]} {key[3] or ''}", file=sys.stderr, flush=True)
    else:
        for job in jobs:
            key, metrics = _job(job)
            results[(key[0], key[1], json.dumps(key[3], sort_keys=True))] = metrics
            print(f"flown {key[0]} seed {key[1]} {key[3] or ''}", file=sys.stderr, flush=True)

    report: dict = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "seeds": args.seeds,
        "targets": TARGETS,
        "scenarios": {},
    }
    means: dict[str, dict] = {}
    for name in names:
        rows = {s: summary(name, results[(name, s, "{}")]) for s in args.seeds}
        means[name] = mean_of(list(rows.values()))
        report["scenarios"][name] = {"per_seed": rows, "mean": means[name]}
    report["verdicts"] = [
        {"target": label, "mean": v, "limit": limit, "met": met} for label, v, limit, met in verdicts(means)
    ]
    comparisons: dict = {}
    for name in ("velocity_hover", "trajectories_gusts"):
        off = [r for s in args.seeds if (r := results.get((name, s, json.dumps({"flow_prediction": False}))))]
        if name in names and len(off) == len(args.seeds):
            on = [results[(name, s, "{}")] for s in args.seeds]
            comparisons[f"{name}: prediction on vs off"] = {
                "on": _flow_figures(on),
                "off": _flow_figures(off),
            }
    for name in ("position_hover", "trajectories_gusts"):
        other = [r for s in args.seeds if (r := results.get((name, s, json.dumps({"odometer": "flow"}))))]
        if name in names and len(other) == len(args.seeds):
            flown = [results[(name, s, "{}")] for s in args.seeds]
            comparisons[f"{name}: flown on the ekf vs the flow odometer"] = {
                "ekf": _odometer_figures(flown),
                "flow": _odometer_figures(other),
            }
    report["comparisons"] = comparisons
    print_report(report)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nJSON: {args.json}; flights: {args.out}/")
    return 0


def _flow_figures(runs: list[FlightMetrics]) -> dict:
    flow = [_flow_of(r) for r in runs]
    vs_truth = [f.vs_truth for f in flow if f.vs_truth is not None]
    return {
        "mean_search_area_px2": _mean([f.mean_search_area_px2 for f in flow]),
        "mean_search_radius_px": _mean([f.mean_search_radius_px for f in flow]),
        "median_error_px": _mean([v.median_error_px for v in vs_truth]),
        "mean_error_px": _mean([v.mean_error_px for v in vs_truth]),
        "p95_error_px": _mean([v.p95_error_px for v in vs_truth]),
        "failure_rate": _mean([v.failure_rate for v in vs_truth]),
        "valid_fraction": _mean([f.valid_fraction for f in flow]),
        "search_enlarged_fraction": _mean([f.search_enlarged_fraction for f in flow]),
        "estimate_velocity_rmse_mps": _mean(
            [r.estimate_vs_truth.velocity_rmse_mps for r in runs if r.estimate_vs_truth is not None]
        ),
    }


def _odometer_figures(runs: list[FlightMetrics]) -> dict:
    vision = runs[0].run.vision
    out = {
        "flown": vision.position_source if vision is not None else None,
        "estimate_velocity_rmse_mps": _mean(
            [r.estimate_vs_truth.velocity_rmse_mps for r in runs if r.estimate_vs_truth is not None]
        ),
    }
    for source in ("flow", "ekf"):
        out[f"{source}_odometer_rmse_m"] = _mean([r.odometers[source].rmse_m for r in runs])
        out[f"{source}_odometer_max_m"] = _mean([r.odometers[source].max_error_m for r in runs])
    hover = [_first_hover(r) for r in runs]
    if all(h is not None for h in hover):
        out["hover_max_drift_m"] = _mean([h.max_horizontal_drift_m for h in hover if h is not None])
    return out


def _fmt(value, width: int = 7, digits: int = 3) -> str:
    if value is None:
        return f"{'-':>{width}s}"
    return f"{value:{width}.{digits}f}"


def print_report(report: dict) -> None:
    seeds = report["seeds"]
    columns = (
        ("velocity_rmse_mps", "v RMSE"),
        ("velocity_rmse_vs_gps_mps", "v/GPS"),
        ("height_rmse_m", "h RMSE"),
        ("position_rmse_m", "p RMSE"),
        ("hover_max_drift_m", "drift"),
        ("hover_rms_drift_m", "drift rms"),
        ("hover_gps_max_drift_m", "GPS drift"),
        ("touchdown_mps", "touch"),
        ("real_time_factor", "RTF"),
    )
    for name, data in report["scenarios"].items():
        print(f"\n{name} (estimate against truth over the airborne flight; drift over the hover phase)")
        print("  seed  " + " ".join(f"{label:>9s}" for _, label in columns))
        for seed in seeds:
            row = data["per_seed"][seed]
            print(f"  {seed:4d}  " + " ".join(_fmt(row.get(key), 9) for key, _ in columns))
        mean = data["mean"]
        print("  mean  " + " ".join(_fmt(mean.get(key), 9) for key, _ in columns))
        extra = {
            k: v
            for k, v in mean.items()
            if k.endswith(("tracking_rmse_m", "tracking_max_m", "tracking_rmse_mps", "_s"))
            or k.startswith(("forward", "backward", "right", "left", "hover_velocity", "flown"))
        }
        for k, v in extra.items():
            print(f"        {k}: {v}")
        print(f"        odometer RMSE (flow / ekf) [m]: {mean.get('odometer_rmse_m')}")
        print(f"        modes (seed {seeds[0]}): {data['per_seed'][seeds[0]]['modes']}")
    print("\nTargets (seed means):")
    for v in report["verdicts"]:
        print(f"  {v['target']:52s} {_fmt(v['mean'])} <= {v['limit']:<5} {'met' if v['met'] else 'MISSED'}")
    for label, comparison in report["comparisons"].items():
        print(f"\n{label} (seed means)")
        keys = list(next(iter(comparison.values())))
        print("  " + " ".join(f"{k[:22]:>22s}" for k in ["", *keys]))
        for variant, figures in comparison.items():
            print(f"  {variant:>22s} " + " ".join(f"{figures[k]!s:>22s}" for k in keys))


if __name__ == "__main__":
    sys.exit(main())
