"""How fast the lockstep simulation runs: real-time factor with and without the camera, time per frame.

Flies the 200 s hover scenario (take-off, hover, landing) in lockstep with and without the camera,
``--repeat`` times each (the median is reported: this machine's timings vary by tens of percent from
run to run), times the camera renderer alone over a few hundred frames along a flight path, and breaks
the loop's wall time down by task. Prints a table and writes JSON (``--json``, default
out/bench/sim_speed.json).

Target: the whole loop with the camera at least 20x faster than real time on a 2-core machine.
Usage: ``python bench/sim_speed.py [--duration S] [--repeat N] [--profile]``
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
from dataclasses import replace
from pathlib import Path

import numpy as np

from ofnav.flight import Flight, sim_config_for
from ofnav.scenarios.spec import load_scenario

TARGET_REAL_TIME_FACTOR = 20.0


def fly(duration_s: float | None, camera: str, profile: bool) -> tuple[dict, str]:
    """One flight of the hover scenario; its speed figures and (when asked) a profile.

    ``camera`` is "off", "in-process" or "child-process" (sim.render_worker).
    """
    scenario = load_scenario("hover")
    if duration_s is not None:
        scenario = scenario.with_duration(duration_s)
    config = replace(
        sim_config_for(scenario, camera != "off"), camera_in_child_process=camera == "child-process"
    )
    flight = Flight(scenario, out_dir=None, sim_config=config)
    profiler = cProfile.Profile() if profile else None
    if profiler:
        profiler.enable()
    result = flight.run()
    report = ""
    if profiler:
        profiler.disable()
        stream = io.StringIO()
        pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(25)
        report = stream.getvalue()
    run = result.metrics.run
    by_task = {f"{s.node}.{s.task}": s.wall_s for s in flight.runner.stats}
    by_task["message handling"] = flight.runner.delivery_wall_s
    return {
        "camera": camera,
        "sim_duration_s": run.duration_s,
        "wall_time_s": run.wall_time_s,
        "real_time_factor": run.real_time_factor,
        "frames_rendered": run.frames_rendered,
        "wall_s_by_task": by_task,
    }, report


def fly_repeated(duration_s: float | None, camera: str, repeat: int, profile: bool) -> tuple[dict, str]:
    """The run with the median wall time of ``repeat`` runs, with every run's real-time factor.

    Profiling slows a run down, so a profiled run is an extra one, not one of the timed runs.
    """
    runs = [fly(duration_s, camera, False)[0] for _ in range(repeat)]
    median = sorted(runs, key=lambda r: r["wall_time_s"])[len(runs) // 2]
    report = fly(duration_s, camera, True)[1] if profile else ""
    return median | {"real_time_factors": [r["real_time_factor"] for r in runs]}, report


def time_renderer(frames: int = 300) -> dict:
    """The camera renderer alone along a slow spiral at hover height [ms per frame]."""
    from sim.camera import CameraRenderer
    from sim.world import make_ground

    config = sim_config_for(load_scenario("hover"))
    rng = np.random.default_rng(0)
    renderer = CameraRenderer(config.camera, make_ground(config.ground, rng), config.render)
    times = []
    for i in range(frames):
        angle = 0.02 * i
        R_WB = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
        p_W = np.array([0.01 * i, 0.005 * i, -1.5 - 0.002 * i])
        start = time.perf_counter()
        renderer.render(R_WB, p_W, rng)
        times.append(time.perf_counter() - start)
    ms = np.array(times[10:]) * 1e3
    return {
        "frames": len(ms),
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "mean_ms": float(ms.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="cut the scenario (default: all 240 s)")
    parser.add_argument(
        "--repeat", type=int, default=3, help="timed runs per configuration (median reported)"
    )
    parser.add_argument(
        "--profile", action="store_true", help="print the top of a cProfile of each configuration"
    )
    parser.add_argument("--json", type=Path, default=Path("out/bench/sim_speed.json"))
    args = parser.parse_args(argv)

    with_camera, profile_camera = fly_repeated(args.duration, "in-process", args.repeat, args.profile)
    with_worker, _ = fly_repeated(args.duration, "child-process", args.repeat, False)
    without_camera, profile_plain = fly_repeated(args.duration, "off", args.repeat, args.profile)
    render = time_renderer()

    print(
        f"{'run (median of ' + str(args.repeat) + ')':24s} {'sim s':>7s} {'wall s':>7s} {'x real time':>12s} "
        f"{'frames':>7s}  all runs"
    )
    rows = (
        ("loop, camera in-process", with_camera),
        ("loop, camera in a child", with_worker),
        ("loop without camera", without_camera),
    )
    for name, r in rows:
        print(
            f"{name:24s} {r['sim_duration_s']:7.1f} {r['wall_time_s']:7.2f} {r['real_time_factor']:12.1f} "
            f"{r['frames_rendered']:7d}  {', '.join(f'{f:.1f}x' for f in r['real_time_factors'])}"
        )
    print(
        f"camera render alone: median {render['median_ms']:.2f} ms, p95 {render['p95_ms']:.2f} ms per frame "
        f"({render['frames']} frames, 320x240, supersampled 2x)"
    )
    best = max(with_camera["real_time_factor"], with_worker["real_time_factor"])
    verdict = "meets" if best >= TARGET_REAL_TIME_FACTOR else "MISSES"
    print(f"target >= {TARGET_REAL_TIME_FACTOR:.0f}x real time with the camera: {verdict} ({best:.1f}x)")
    print("\nwhere the wall time goes, per simulated second (median run, camera in-process):")
    duration = with_camera["sim_duration_s"]
    for name, wall_s in sorted(with_camera["wall_s_by_task"].items(), key=lambda kv: -kv[1]):
        print(f"  {name:26s} {1000 * wall_s / duration:6.2f} ms")
    if args.profile:
        print("\n--- profile, loop with camera ---\n" + profile_camera)
        print("\n--- profile, loop without camera ---\n" + profile_plain)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(
        json.dumps(
            {
                "machine": {"python": sys.version.split()[0], "platform": platform.platform()},
                "target_real_time_factor": TARGET_REAL_TIME_FACTOR,
                "with_camera": with_camera,
                "with_camera_in_child_process": with_worker,
                "without_camera": without_camera,
                "render": render,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
