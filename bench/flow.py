"""Accuracy and speed of the ground's optic flow against OpenCV's, on rendered sequences with exact truth.

Each case is a camera path over a ground built from real photographic texture (:mod:`sim.world`),
rendered by the simulator's camera (:class:`sim.camera.CameraRenderer`) at the frames the ground's
flow stage pairs at 10 Hz from 25 Hz video (80 and 120 ms pairs, :class:`ground.flow_stage.
FramePairSelector`). The true displacement of the 9 region points is projected from the known poses
(:mod:`sim.flow_truth`). Cases: small (1-3 px per pair), medium (5-10), large (15-25), very large
(30-45) translation; fast yaw; fast roll and pitch; combined motion; descent (divergence); low texture;
sensor noise; motion blur.

Methods, in the same run on the same frames and points:
- ``ours``: :func:`ground.flow.measurement`, the measurement alone (block matching + Lucas-Kanade);
- ``ours+KF``: :class:`ground.flow.PredictiveFlow`, the full pipeline with the vector Kalman filter
  (without a prediction it centres the search on its own track);
- ``pyrLK``: ``cv2.calcOpticalFlowPyrLK``, 21x21 window, 3 pyramid levels (maxLevel 2), with the
  prediction as initial flow (OPTFLOW_USE_INITIAL_FLOW) where there is one;
- ``DIS``: ``cv2.DISOpticalFlow`` (medium preset), dense, sampled at the points (no prediction).

The prediction is given three ways: none; truth plus a 2 px error; truth plus a 6 px error (each
vector's error has that length in a random direction). With a prediction, ours also gets the gyro
rate (as the vehicle sends it) for the adaptive patch. Every method tracks from the newer frame to
the older, so that all measure the flow at the same points of the newer frame.

Columns: median, mean and 95th-percentile end-point error of the vectors returned [px]; failure rate
(error above 5 px, or no vector returned) over the vectors whose truth stays inside the image; time per
frame pair [ms] (median). A second table puts the times side by side: median and 99th percentile per
pair of ours, ours+KF and pyrLK on the same pairs, with a prediction. Prints both and writes JSON
(``--json``, default out/bench/flow.json; the times under each row's ``ms_per_pair`` and
``p99_ms_per_pair``).

Targets: median error no worse than pyramidal LK's on every case; < 1 % failures at 30-45
px/frame with a 2 px prediction error; 95th percentile at most half of the best OpenCV method's on every
case with a prediction; all 9 vectors with prediction and gyro in <= 1 ms per frame pair at the median
and <= 2 ms at the 99th percentile.

Usage: ``python bench/flow.py [--pairs N] [--cases a,b] [--profile]``
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ground.flow import PredictiveFlow, measure
from ground.flow_stage import FramePairSelector
from protocol.camera import CameraModel
from protocol.geometry.rotations import exp_so3
from protocol.video import VideoFrame
from sim.camera import CameraRenderer, RenderParams
from sim.truth_flow import true_displacement_px
from sim.world import make_ground

FAILURE_PX = 5.0
#: Vectors are judged only where the truth keeps the patch this far inside the older image [px].
MARGIN_PX = 16.0
FRAME_PERIOD_US = 40_000
PREDICTIONS = ("none", "2px", "6px")
PREDICTION_ERROR_PX = {"none": None, "2px": 2.0, "6px": 6.0}
TARGET_MS = 1.0
TARGET_P99_MS = 2.0
#: The methods whose times the timing table puts side by side.
TIMED = ("ours", "ours+KF", "pyrLK")


@dataclass(frozen=True)
class Case:
    """One rendered sequence.

    Attributes:
        name, what: label and description.
        velocity_W_mps: (3,) base velocity, world NED [m/s].
        rates_B_radps: (3,) base body rates [rad/s].
        wobble_B_radps: (3,) amplitude of sinusoidal body rates added (0.7 Hz) [rad/s].
        height_m: starting height of the camera.
        ground: ground name (sim.world.make_ground).
        render: camera rendering (noise, blur).
    """

    name: str
    what: str
    velocity_W_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates_B_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wobble_B_radps: tuple[float, float, float] = (0.02, 0.02, 0.0)
    height_m: float = 1.5
    ground: str = "grass"
    render: RenderParams = field(default_factory=lambda: RenderParams(noise_sigma_dn=0.0))


CLEAN = RenderParams(noise_sigma_dn=0.0)
CASES = (
    Case("small", "0.1 m/s at 1.5 m: 1-3 px per pair", velocity_W_mps=(0.08, 0.06, 0.0)),
    Case("medium", "0.4 m/s: 5-10 px", velocity_W_mps=(0.3, 0.26, 0.0)),
    Case("large", "1.0 m/s: 15-25 px", velocity_W_mps=(0.8, 0.6, 0.0)),
    Case("very_large", "1.9 m/s: 30-45 px", velocity_W_mps=(1.5, 1.15, 0.0)),
    Case("fast_yaw", "yaw 2 rad/s", velocity_W_mps=(0.05, 0.0, 0.0), rates_B_radps=(0.0, 0.0, 2.0)),
    Case(
        "fast_roll_pitch",
        "roll and pitch rates 1 rad/s",
        velocity_W_mps=(0.1, 0.0, 0.0),
        wobble_B_radps=(1.0, 1.0, 0.0),
    ),
    Case(
        "combined",
        "0.6 m/s, yaw 1 rad/s, roll/pitch 0.5 rad/s",
        velocity_W_mps=(0.5, 0.33, 0.0),
        rates_B_radps=(0.0, 0.0, 1.0),
        wobble_B_radps=(0.5, 0.5, 0.0),
    ),
    Case("descent", "descent 0.5 m/s from 4 m to 1 m", velocity_W_mps=(0.05, 0.0, 0.5), height_m=4.0),
    Case(
        "low_texture",
        "0.4 m/s, low-texture field",
        velocity_W_mps=(0.3, 0.26, 0.0),
        ground="outdoor_low_texture",
    ),
    Case(
        "sensor_noise",
        "0.4 m/s, read noise 4 DN",
        velocity_W_mps=(0.3, 0.26, 0.0),
        render=RenderParams(noise_sigma_dn=4.0),
    ),
    Case(
        "motion_blur",
        "1.0 m/s, 20 ms exposure",
        velocity_W_mps=(0.8, 0.6, 0.0),
        render=RenderParams(noise_sigma_dn=0.0, exposure_s=0.020, blur_samples=8),
    ),
)


@dataclass
class Sequence:
    """Rendered frames with their truth."""

    times_us: list[int]
    frames: list[np.ndarray]
    poses: list[tuple[np.ndarray, np.ndarray]]
    gyro_C: list[np.ndarray]  # mean camera rate over each pair [rad/s]


def _pair_times(n_pairs: int) -> list[int]:
    """The frame times the flow stage pairs: 25 Hz frames through its 10 Hz pair selector."""
    selector = FramePairSelector(10.0, 0.3)
    dummy = np.zeros((1, 1), dtype=np.uint8)
    times: list[int] = []
    k = 0
    while len(times) < n_pairs + 1:
        pair = selector.offer(VideoFrame(k * FRAME_PERIOD_US, k, dummy))
        if k == 0:
            times.append(0)
        elif pair is not None:
            times.append(pair[1].time_us)
        k += 1
    return times


def render_sequence(case: Case, camera: CameraModel, n_pairs: int, seed: int) -> Sequence:
    """Integrate the case's path at 1 ms and render the paired frames."""
    rng = np.random.default_rng(seed)
    ground = make_ground(case.ground, np.random.default_rng(seed + 1000))
    renderer = CameraRenderer(camera, ground, case.render)
    times = _pair_times(n_pairs)
    step_us = 1000
    R = np.eye(3) @ exp_so3(np.array([0.0, 0.0, rng.uniform(0, 2 * np.pi)]))
    p = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -case.height_m])
    v = np.array(case.velocity_W_mps)
    base, wobble = np.array(case.rates_B_radps), np.array(case.wobble_B_radps)
    phase = rng.uniform(0, 2 * np.pi, 3)

    def rates(t_s: float) -> np.ndarray:
        return base + wobble * np.sin(2 * np.pi * 0.7 * t_s + phase)

    poses: list[tuple[np.ndarray, np.ndarray]] = []
    frames: list[np.ndarray] = []
    gyro: list[np.ndarray] = []
    t_us = 0
    R_prev = None
    for target in times:
        while t_us < target:
            omega = rates((t_us + step_us / 2) / 1e6)
            R = R @ exp_so3(omega * step_us / 1e6)
            p = p + v * step_us / 1e6
            t_us += step_us
        frames.append(renderer.render_moving(R, p, v, rates(t_us / 1e6), rng))
        poses.append((R.copy(), p.copy()))
        if R_prev is not None:
            R_rel = (R_prev @ camera.R_BC).T @ (R @ camera.R_BC)
            angle = np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1))
            axis = np.array([R_rel[2, 1] - R_rel[1, 2], R_rel[0, 2] - R_rel[2, 0], R_rel[1, 0] - R_rel[0, 1]])
            rotvec = axis / (2 * np.sin(angle)) * angle if angle > 1e-12 else 0.5 * axis
            gyro.append(rotvec / ((target - times[len(gyro)]) / 1e6))
        R_prev = R.copy()
    return Sequence(times, frames, poses, gyro)


@dataclass
class Tally:
    """Errors and timings of one method on one case."""

    errors: list[float] = field(default_factory=list)
    failures: int = 0
    judged: int = 0
    returned: int = 0
    times_ms: list[float] = field(default_factory=list)

    def add(self, estimate: np.ndarray, truth: np.ndarray, ok: np.ndarray, eligible: np.ndarray) -> None:
        err = np.linalg.norm(estimate - truth, axis=1)
        good = ok & np.isfinite(err)
        self.errors.extend(err[good & eligible].tolist())
        self.judged += int(eligible.sum())
        self.returned += int((good & eligible).sum())
        self.failures += int((eligible & (~good | (err > FAILURE_PX))).sum())

    def row(self) -> dict:
        e = np.array(self.errors)
        return {
            "median_px": float(np.median(e)) if e.size else float("nan"),
            "mean_px": float(np.mean(e)) if e.size else float("nan"),
            "p95_px": float(np.percentile(e, 95)) if e.size else float("nan"),
            "failure_rate": self.failures / self.judged if self.judged else float("nan"),
            "returned_fraction": self.returned / self.judged if self.judged else float("nan"),
            "ms_per_pair": float(np.median(self.times_ms)) if self.times_ms else float("nan"),
            "p99_ms_per_pair": float(np.percentile(self.times_ms, 99)) if self.times_ms else float("nan"),
            "vectors": self.judged,
        }


def run_case(
    case: Case, camera: CameraModel, n_pairs: int, seed: int
) -> tuple[list[dict], dict, dict[tuple[str, str], list[float]]]:
    """The rows of one case, its description, and each (method, prediction)'s times per pair [ms]."""
    seq = render_sequence(case, camera, n_pairs, seed)
    rng = np.random.default_rng(seed + 7)
    points = camera.region_centres_xy()
    principal = np.array(camera.principal_point_px)
    points = np.rint(points + principal) - principal  # the pixel centres every method measures at
    pts_px = (points + principal).astype(np.float32)
    tallies: dict[tuple[str, str], Tally] = {}
    pipelines = {pred: PredictiveFlow(camera, points_xy=points) for pred in PREDICTIONS}
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    lk_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
    truth_norms = []
    for k in range(1, len(seq.frames)):
        prev, curr = seq.frames[k - 1], seq.frames[k]
        t0, t1 = seq.times_us[k - 1], seq.times_us[k]
        dt = (t1 - t0) / 1e6
        (R0, p0), (R1, p1) = seq.poses[k - 1], seq.poses[k]
        truth = true_displacement_px(camera, R0, p0, R1, p1, points)
        truth_norms.extend(np.linalg.norm(truth, axis=1).tolist())
        at_prev = points + principal - truth
        eligible = (
            (at_prev[:, 0] >= MARGIN_PX)
            & (at_prev[:, 0] <= camera.width_px - 1 - MARGIN_PX)
            & (at_prev[:, 1] >= MARGIN_PX)
            & (at_prev[:, 1] <= camera.height_px - 1 - MARGIN_PX)
        )
        gyro = seq.gyro_C[k - 1]
        for pred in PREDICTIONS:
            err_px = PREDICTION_ERROR_PX[pred]
            predicted = None
            if err_px is not None:
                angle = rng.uniform(0, 2 * np.pi, len(points))
                predicted = truth + err_px * np.column_stack([np.cos(angle), np.sin(angle)])
            g = gyro if predicted is not None else None

            start = time.perf_counter()
            m = measure(
                prev,
                curr,
                points,
                predicted,
                g,
                dt if g is not None else None,
                search_radius_px=3 if predicted is not None else 12,
                camera=camera,
            )
            tally = tallies.setdefault(("ours", pred), Tally())
            tally.times_ms.append((time.perf_counter() - start) * 1e3)
            tally.add(m.displacement_px, truth, m.valid, eligible)

            start = time.perf_counter()
            f = pipelines[pred].process(prev, t0, curr, t1, predicted_px=predicted, gyro_C_radps=g)
            tally = tallies.setdefault(("ours+KF", pred), Tally())
            tally.times_ms.append((time.perf_counter() - start) * 1e3)
            tally.add(f.displacement_px, truth, f.valid, eligible)

            flags = 0
            initial = None
            if predicted is not None:
                initial = (pts_px - predicted).astype(np.float32)
                flags = cv2.OPTFLOW_USE_INITIAL_FLOW
            start = time.perf_counter()
            found, status, _ = cv2.calcOpticalFlowPyrLK(
                curr, prev, pts_px, initial, winSize=(21, 21), maxLevel=2, criteria=lk_criteria, flags=flags
            )
            tally = tallies.setdefault(("pyrLK", pred), Tally())
            tally.times_ms.append((time.perf_counter() - start) * 1e3)
            tally.add(pts_px - found, truth, status[:, 0] == 1, eligible)

        start = time.perf_counter()
        flow = dis.calc(curr, prev, None)  # type: ignore[call-overload]  # OpenCV's stubs require the output array; None allocates it
        sampled = flow[pts_px[:, 1].astype(int), pts_px[:, 0].astype(int)]
        tally = tallies.setdefault(("DIS", "none"), Tally())
        tally.times_ms.append((time.perf_counter() - start) * 1e3)
        tally.add(-sampled.astype(float), truth, np.ones(len(points), dtype=bool), eligible)

    rows = []
    for (method, pred), tally in tallies.items():
        rows.append({"case": case.name, "method": method, "prediction": pred} | tally.row())
    times = {key: tally.times_ms for key, tally in tallies.items()}
    tn = np.array(truth_norms)
    info = {
        "what": case.what,
        "pairs": len(seq.frames) - 1,
        "true_displacement_px": {
            "p5": float(np.percentile(tn, 5)),
            "median": float(np.median(tn)),
            "p95": float(np.percentile(tn, 95)),
        },
    }
    return rows, info, times


def check_targets(rows: list[dict]) -> dict:
    """Each target of the module docstring, per case: met or not, with the figures compared."""
    by = {(r["case"], r["method"], r["prediction"]): r for r in rows}
    cases = sorted({r["case"] for r in rows}, key=[c.name for c in CASES].index)
    out: dict = {"median_vs_pyrLK": {}, "p95_vs_best_opencv": {}, "time_ms": {}}
    for case in cases:
        med = {}
        for pred in PREDICTIONS:
            ours = by[(case, "ours", pred)]["median_px"]
            lk = by[(case, "pyrLK", pred)]["median_px"]
            med[pred] = {"ours": ours, "pyrLK": lk, "met": bool(ours <= lk)}
        out["median_vs_pyrLK"][case] = med
        p95 = {}
        for pred in ("2px", "6px"):
            ours = by[(case, "ours", pred)]["p95_px"]
            best = min(by[(case, "pyrLK", pred)]["p95_px"], by[(case, "DIS", "none")]["p95_px"])
            p95[pred] = {"ours": ours, "best_opencv": best, "met": bool(ours <= 0.5 * best)}
        out["p95_vs_best_opencv"][case] = p95
        ours_2px = by[(case, "ours", "2px")]
        ms, p99 = ours_2px["ms_per_pair"], ours_2px["p99_ms_per_pair"]
        out["time_ms"][case] = {
            "ours_2px": ms,
            "ours_2px_p99": p99,
            "pyrLK_2px": by[(case, "pyrLK", "2px")]["ms_per_pair"],
            "met": bool(ms <= TARGET_MS and p99 <= TARGET_P99_MS),
        }
    if "very_large" in cases:
        ours = by[("very_large", "ours", "2px")]["failure_rate"]
        lk = by[("very_large", "pyrLK", "2px")]["failure_rate"]
        out["very_large_failures_2px"] = {"ours": ours, "pyrLK": lk, "met": bool(ours < 0.01)}
    return out


def print_table(rows: list[dict], infos: dict) -> None:
    columns = ("median", "mean", "p95")
    header = f"{'case':16s} {'method':8s} {'pred':5s} " + " ".join(f"{c:>8s}" for c in columns)
    header += f" {'fail %':>7s} {'ms':>6s}"
    print(header)
    print("-" * len(header))
    last = None
    for r in rows:
        if r["case"] != last:
            info = infos[r["case"]]
            d = info["true_displacement_px"]
            print(
                f"{r['case']} ({info['what']}; true |d| p5-p95 {d['p5']:.1f}-{d['p95']:.1f} px, "
                f"{info['pairs']} pairs)"
            )
            last = r["case"]
        print(
            f"{'':16s} {r['method']:8s} {r['prediction']:5s} {r['median_px']:8.3f} {r['mean_px']:8.3f} "
            f"{r['p95_px']:8.3f} {100 * r['failure_rate']:7.2f} {r['ms_per_pair']:6.2f}"
        )


def print_timing(
    rows: list[dict], pooled: dict[tuple[str, str], list[float]] | None = None, prediction: str = "2px"
) -> None:
    """The time per frame pair of each method in :data:`TIMED` on the same pairs, side by side, per
    case and (``pooled``: each (method, prediction)'s times over all cases [ms]) over all cases."""
    by = {(r["case"], r["method"], r["prediction"]): r for r in rows}
    cases = [c.name for c in CASES if any(r["case"] == c.name for r in rows)]
    print(f"time per pair [ms], prediction {prediction}: median / p99")
    print(f"{'case':16s} " + " ".join(f"{m:>15s}" for m in TIMED))
    for case in cases:
        cells = []
        for method in TIMED:
            r = by[(case, method, prediction)]
            cells.append(f"{r['ms_per_pair']:7.3f}/{r['p99_ms_per_pair']:7.3f}")
        print(f"{case:16s} " + " ".join(f"{c:>15s}" for c in cells))
    if pooled:
        cells = []
        for method in TIMED:
            t = np.asarray(pooled.get((method, prediction), [np.nan]))
            cells.append(f"{np.median(t):7.3f}/{np.percentile(t, 99):7.3f}")
        print(f"{'all cases':16s} " + " ".join(f"{c:>15s}" for c in cells))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=60, help="frame pairs per case")
    parser.add_argument("--cases", help="comma-separated case names (default all)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path, default=Path("out/bench/flow.json"))
    parser.add_argument("--profile", action="store_true", help="profile the measurement alone")
    args = parser.parse_args(argv)
    camera = CameraModel()
    chosen = [c for c in CASES if args.cases is None or c.name in args.cases.split(",")]
    rows, infos = [], {}
    pooled: dict[tuple[str, str], list[float]] = {}
    profiler = cProfile.Profile() if args.profile else None
    for i, case in enumerate(chosen):
        if profiler:
            profiler.enable()
        case_rows, info, times = run_case(case, camera, args.pairs, args.seed + 100 * i)
        for key, t in times.items():
            pooled.setdefault(key, []).extend(t)
        if profiler:
            profiler.disable()
        rows.extend(case_rows)
        infos[case.name] = info
        print(f"{case.name}: done", file=sys.stderr)
    print_table(rows, infos)
    print()
    print_timing(rows, pooled)
    targets = check_targets(rows)
    print()
    print(json.dumps(targets, indent=1))
    if profiler:
        stream = io.StringIO()
        pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(25)
        print(stream.getvalue())
    args.json.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "machine": {
            "python": platform.python_version(),
            "opencv": cv2.__version__,
            "cpu": platform.processor(),
        },
        "pairs_per_case": args.pairs,
        "cases": infos,
        "rows": rows,
        "timing_all_cases_ms": {
            f"{method} {pred}": {"median": float(np.median(t)), "p99": float(np.percentile(t, 99))}
            for (method, pred), t in pooled.items()
        },
        "targets": targets,
    }
    args.json.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
