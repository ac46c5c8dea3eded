"""The vision estimator's speed and consistency: time per vision step, and NEES / NIS over seeded runs.

Speed: a synthetic flight (bench.vision_flight) with the vision step timed per flow field: the fusion
KF with its input handling (VisionEstimator.on_flow), the SFM EKF's flow update and the odometer, p50
and p99 over ``--repeat`` flights; and the work per IMU sample (VisionEstimator.on_imu: the model, the
EKF prediction at the horizon, the barometer update, the output predictor). Target: the vision step at
most 0.2 ms (the paper's vision thread took about 15 ms on its 400 MHz PXA255).

Consistency (Monte Carlo): ``--runs`` seeded flights, each started in the air from the truth plus an
error drawn from the initial covariance, so that the NEES of a consistent filter is chi-square with
the state's dimension. Per time step, the average over the runs of the NEES of V (3 dof), Z (9 dof)
and both (12 dof), and per flow update the average NIS (2 x vectors dof), against the two-sided 95 %
bounds of such an average; the table gives the time-mean and the fraction of steps inside the bounds
(95 % for a consistent filter). Two cases: the filter's own assumptions (true attitude and rates) and
the flight software's (the AHRS's attitude, with its tilt error). ``--shadow`` adds lockstep scenarios
of the full simulator with the estimator running alongside the truth-flown vehicle, for accuracy.

Usage: ``python -m bench.vision [--runs N] [--duration S] [--repeat N] [--shadow] [--json PATH]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.vision_flight import SyntheticFlight, chi2_interval, fly, shadow_flight
from onboard.estimation.sfm_ekf import N_STATE, SfmEkfParams
from onboard.estimation.vision_estimator import VisionParams
from sim.analytic_trajectory import EAST, NORTH, YAW, AnalyticTrajectory, Sinusoid

TARGET_STEP_S = 0.2e-3
#: A hover with 0.3 m excursions and a slow heading swing: enough motion for the scale, the
#: AHRS tilt error moves by about a degree.
TRAJECTORY = AnalyticTrajectory(
    start_ned_m=(0.0, 0.0, -1.5),
    components=(
        Sinusoid(NORTH, 0.3, 9.0),
        Sinusoid(EAST, 0.25, 7.0, 1.0),
        Sinusoid(YAW, 0.3, 20.0),
    ),
)
SHADOW_SCENARIOS = (("hover", None), ("velocity_square", None), ("position_hold_gusts", None))


def initial_sigma(params: SfmEkfParams) -> tuple[float, ...]:
    """Std of each state at the in-air start: the velocity 5 cm/s, the depths 5 %, the biases at
    their initial stds."""
    return tuple(
        [0.05] * 3
        + [0.05 * 1.5] * 9
        + [params.initial_baro_bias_sigma_m]
        + [params.initial_tilt_sigma_rad] * 2
        + [params.initial_accel_z_bias_sigma_mps2]
    )


def timing(duration_s: float, repeat: int) -> dict:
    parts_per_flight: list[np.ndarray] = []
    imu_per_flight: list[np.ndarray] = []
    per_flight: list[float] = []
    for k in range(repeat):
        record = fly(
            SyntheticFlight(TRAJECTORY, duration_s=duration_s, seed=100 + k), timed=True, record_every=10**9
        )
        parts_per_flight.append(record.step_times_s)
        imu_per_flight.append(record.imu_times_s)
        per_flight.append(float(np.percentile(record.step_times_s.sum(axis=1), 50)))
    parts = np.concatenate(parts_per_flight)
    steps = parts.sum(axis=1)
    imu = np.concatenate(imu_per_flight)

    def us(values: np.ndarray, q: float) -> float:
        return round(float(np.percentile(values, q)) * 1e6, 1)

    return {
        "vision_step_p50_us": us(steps, 50),
        "vision_step_p99_us": us(steps, 99),
        "fusion_kf_and_input_p50_us": us(parts[:, 0], 50),
        "sfm_ekf_flow_update_p50_us": us(parts[:, 1], 50),
        "odometer_p50_us": us(parts[:, 2], 50),
        "imu_sample_p50_us": us(imu, 50),
        "imu_sample_p99_us": us(imu, 99),
        "flow_fields_timed": int(steps.size),
        "vision_step_p50_per_flight_us": [round(v * 1e6, 1) for v in per_flight],
        "target_us": TARGET_STEP_S * 1e6,
        "meets_target": bool(
            np.percentile(steps, 50) <= TARGET_STEP_S and np.percentile(steps, 99) <= TARGET_STEP_S
        ),
    }


def _average_statistic(values: list[np.ndarray]) -> np.ndarray:
    n = min(len(v) for v in values)
    return np.mean([v[:n] for v in values], axis=0)


def consistency(case: str, runs: int, duration_s: float) -> dict:
    """NEES and NIS averaged over ``runs`` seeded flights, against their 95 % bounds."""
    params = VisionParams()
    sigma = initial_sigma(params.ekf)
    flight = SyntheticFlight(
        TRAJECTORY, duration_s=duration_s, initial_sigma=sigma, true_attitude=(case == "true attitude")
    )
    nees: dict[str, list[np.ndarray]] = {"V (3)": [], "Z (9)": [], "V and Z (12)": []}
    nis: list[np.ndarray] = []
    dof: list[np.ndarray] = []
    velocity_rms_mps: list[float] = []
    height_rms_m: list[float] = []
    gated_vectors = vectors = 0
    for seed in range(runs):
        record = fly(replace(flight, seed=seed), params)
        nees["V (3)"].append(record.nees(slice(0, 3)))
        nees["Z (9)"].append(record.nees(slice(3, 12)))
        nees["V and Z (12)"].append(record.nees(slice(0, 12)))
        nis.append(record.flow_nis)
        dof.append(record.flow_dof)
        velocity_rms_mps.append(float(np.sqrt(np.mean(record.velocity_error_W**2))))
        height_rms_m.append(float(np.sqrt(np.mean(record.height_error**2))))
        gated_vectors += int(record.estimator.ekf.flow_vectors_gated)
        vectors += int(record.estimator.flow_vectors_used + record.estimator.ekf.flow_vectors_gated)
    rows = {}
    for name, values in nees.items():
        n = int(name.split("(")[1].rstrip(")"))
        average = _average_statistic(values)
        low, high = chi2_interval(runs * n, runs)
        rows[f"NEES {name}"] = {
            "dof": n,
            "mean": round(float(np.mean(average)), 2),
            "bounds_95": [round(low, 2), round(high, 2)],
            "fraction_inside": round(float(np.mean((average >= low) & (average <= high))), 3),
        }
    n_updates = min(len(v) for v in nis)
    nis_sum = np.sum([v[:n_updates] for v in nis], axis=0)
    dof_sum = np.sum([v[:n_updates] for v in dof], axis=0)
    from scipy.stats import chi2

    low = chi2.ppf(0.025, dof_sum)
    high = chi2.ppf(0.975, dof_sum)
    rows["NIS flow (2 x vectors)"] = {
        "dof": round(float(np.mean(dof_sum) / runs), 1),
        "mean": round(float(np.mean(nis_sum / runs)), 2),
        "mean_per_dof": round(float(np.sum(nis_sum) / np.sum(dof_sum)), 3),
        "bounds_95": [round(float(np.mean(low / runs)), 2), round(float(np.mean(high / runs)), 2)],
        "fraction_inside": round(float(np.mean((nis_sum >= low) & (nis_sum <= high))), 3),
    }
    return {
        "case": case,
        "runs": runs,
        "duration_s": duration_s,
        "rows": rows,
        "velocity_rms_mps_mean": round(float(np.mean(velocity_rms_mps)), 4),
        "height_rms_m_mean": round(float(np.mean(height_rms_m)), 4),
        "gated_fraction": round(gated_vectors / max(vectors, 1), 4),
    }


def shadow() -> list[dict]:
    results = []
    for name, duration in SHADOW_SCENARIOS:
        started = time.perf_counter()
        record = shadow_flight(name, duration_s=duration)
        v = record.velocity_error_W
        results.append(
            {
                "scenario": name,
                "flight_s": round(float(record.time_s[-1]), 1),
                "wall_s": round(time.perf_counter() - started, 1),
                "velocity_rms_mps": [round(float(x), 4) for x in np.sqrt(np.mean(v**2, axis=0))],
                "height_rms_m": round(float(np.sqrt(np.mean(record.height_error**2))), 4),
                "position_max_error_flow_m": round(
                    float(np.max(np.linalg.norm(record.position_error_flow, axis=1))), 3
                ),
                "position_max_error_ekf_m": round(
                    float(np.max(np.linalg.norm(record.position_error_ekf, axis=1))), 3
                ),
                "nees_V_mean": round(float(np.mean(record.nees(slice(0, 3)))), 2),
                "nees_V_median": round(float(np.median(record.nees(slice(0, 3)))), 2),
                "healthy_fraction": round(float(np.mean(record.healthy)), 4),
            }
        )
    return results


def print_report(report: dict) -> None:
    t = report["timing"]
    flights = ", ".join(f"{v:.0f}" for v in t["vision_step_p50_per_flight_us"])
    print(
        f"\nVision step per flow field ({t['flow_fields_timed']} fields; p50 per flight {flights} us;"
        f" load average {report['load_average']} on {report['machine']['cpus']} CPUs):"
    )
    print(f"  {'part':34s} {'p50 [us]':>9s}")
    print(f"  {'fusion KF + input (on_flow)':34s} {t['fusion_kf_and_input_p50_us']:9.1f}")
    print(f"  {'SFM EKF flow update':34s} {t['sfm_ekf_flow_update_p50_us']:9.1f}")
    print(f"  {'odometer':34s} {t['odometer_p50_us']:9.1f}")
    print(
        f"  {'vision step':34s} {t['vision_step_p50_us']:9.1f}   p99 {t['vision_step_p99_us']:.1f}"
        f"   target <= {t['target_us']:.0f}: {'met' if t['meets_target'] else 'MISSED'}"
    )
    print(
        f"  {'per IMU sample (on_imu)':34s} {t['imu_sample_p50_us']:9.1f}   p99 {t['imu_sample_p99_us']:.1f}"
    )
    for c in report["consistency"]:
        print(f"\nConsistency, {c['case']}: {c['runs']} runs x {c['duration_s']:.0f} s")
        print(f"  {'statistic':26s} {'dof':>5s} {'mean':>7s} {'95 % bounds':>15s} {'inside':>7s}")
        for name, row in c["rows"].items():
            low, high = row["bounds_95"]
            inside = row["fraction_inside"]
            print(f"  {name:26s} {row['dof']:5} {row['mean']:7.2f} {low:7.2f}-{high:<7.2f} {inside:7.1%}")
        print(
            f"  velocity RMSE {c['velocity_rms_mps_mean']:.4f} m/s,"
            f" height RMSE {c['height_rms_m_mean']:.4f} m, vectors gated {c['gated_fraction']:.2%}"
        )
    if report.get("shadow"):
        print("\nShadow flights (lockstep simulator, AHRS, exact flows + 0.15 px noise, 60 ms latency):")
        print(
            f"  {'scenario':20s} {'flight s':>8s} {'V RMSE [m/s] N E D':>22s} {'h RMSE':>7s}"
            f" {'pos max flow/ekf':>17s} {'NEES V mean/med':>16s}"
        )
        for s in report["shadow"]:
            v = " ".join(f"{x:.3f}" for x in s["velocity_rms_mps"])
            print(
                f"  {s['scenario']:20s} {s['flight_s']:8.0f} {v:>22s} {s['height_rms_m']:7.3f}"
                f" {s['position_max_error_flow_m']:8.2f}/{s['position_max_error_ekf_m']:<8.2f}"
                f" {s['nees_V_mean']:7.1f}/{s['nees_V_median']:<7.1f}"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="Monte Carlo runs per case")
    parser.add_argument("--duration", type=float, default=30.0, help="flight length of each run [s]")
    parser.add_argument("--repeat", type=int, default=3, help="timed flights")
    parser.add_argument("--shadow", action="store_true", help="add the lockstep shadow flights")
    parser.add_argument("--json", type=Path, default=Path("out/bench/vision.json"))
    args = parser.parse_args(argv)
    started = time.perf_counter()
    report: dict[str, Any] = {
        "machine": {
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
        },
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "state_size": N_STATE,
        "timing": timing(args.duration, args.repeat),
        "consistency": [
            consistency(case, args.runs, args.duration) for case in ("true attitude", "AHRS attitude")
        ],
    }
    if args.shadow:
        report["shadow"] = shadow()
    wall_s = round(time.perf_counter() - started, 1)
    report["wall_s"] = wall_s
    print_report(report)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nwrote {args.json} ({wall_s:.0f} s)")
    return 0 if math.isfinite(wall_s) else 1


if __name__ == "__main__":
    sys.exit(main())
