"""How fast the lockstep simulation runs: real-time factor with and without the camera, time per frame.

Flies the 240 s hover scenario (take-off, 200 s hover on vision, landing) in lockstep with and without
the camera, ``--repeat`` times each (the median is reported: this machine's timings vary by tens of
percent from run to run), times the camera renderer alone over a few hundred frames along a flight path,
and breaks the loop's wall time down by task. With ``--baseline REV`` the same bench is run first in a
checkout of that revision (the code before a change), and the two are printed side by side. Prints a
table and writes JSON (``--json``, default out/bench/sim_speed.json).

Targets on a 2-core machine: the loop with the camera at least 25x faster than real time (a 240 s
flight in under 10 s), without the camera at least 60x.
Usage: ``python -m bench.sim_speed [--duration S] [--repeat N] [--profile] [--baseline REV]``
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.side_by_side import checkout, environment_of
from ofnav.flight import Flight, sim_config_for
from ofnav.scenarios.spec import load_scenario

TARGET_WITH_CAMERA = 25.0
TARGET_WITHOUT_CAMERA = 60.0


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
        "anti_aliasing": config.render.anti_aliasing,
        "median_ms": float(np.median(ms)),
        "p95_ms": float(np.percentile(ms, 95)),
        "mean_ms": float(ms.mean()),
    }


def run_baseline(revision: str, duration_s: float | None, repeat: int, out: Path) -> dict:
    """This bench's JSON from a checkout of ``revision`` (made once under ``out``, then reused)."""
    tree = checkout(revision, out)
    json_path = out / f"sim_speed-{revision}.json"
    command = [sys.executable, "-m", "bench.sim_speed", "--repeat", str(repeat), "--json", str(json_path)]
    if duration_s is not None:
        command += ["--duration", str(duration_s)]
    subprocess.run(command, cwd=tree, env=environment_of(tree), check=True, capture_output=True)
    return json.loads(json_path.read_text())


def print_side_by_side(revision: str, before: dict, after: dict) -> None:
    print(f"\nside by side (median of each side's runs): {revision} -> this tree")
    print(f"{'configuration':26s} {'before':>9s} {'after':>9s} {'speed-up':>9s} {'target':>8s}")
    rows = (
        ("with the camera", "with_camera", TARGET_WITH_CAMERA),
        ("camera in a child process", "with_camera_in_child_process", TARGET_WITH_CAMERA),
        ("without the camera", "without_camera", TARGET_WITHOUT_CAMERA),
    )
    for name, key, target in rows:
        b, a = before[key]["real_time_factor"], after[key]["real_time_factor"]
        verdict = "met" if a >= target else "MISSED"
        print(f"{name:26s} {b:8.1f}x {a:8.1f}x {a / b:8.2f}x {target:6.0f}x {verdict}")
    b, a = before["render"]["median_ms"], after["render"]["median_ms"]
    print(f"{'render alone [ms/frame]':26s} {b:9.2f} {a:9.2f} {b / a:8.2f}x")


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
    parser.add_argument(
        "--baseline", help="a git revision to measure first, side by side (e.g. issue14-baseline)"
    )
    args = parser.parse_args(argv)
    before = (
        run_baseline(args.baseline, args.duration, args.repeat, Path("out/bench").resolve())
        if args.baseline
        else None
    )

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
        f"({render['frames']} frames, 320x240, {render['anti_aliasing']} anti-aliasing)"
    )
    best = max(with_camera["real_time_factor"], with_worker["real_time_factor"])
    verdict = "meets" if best >= TARGET_WITH_CAMERA else "MISSES"
    print(f"target >= {TARGET_WITH_CAMERA:.0f}x real time with the camera: {verdict} ({best:.1f}x)")
    plain = without_camera["real_time_factor"]
    verdict = "meets" if plain >= TARGET_WITHOUT_CAMERA else "MISSES"
    print(f"target >= {TARGET_WITHOUT_CAMERA:.0f}x real time without the camera: {verdict} ({plain:.1f}x)")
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
                "target_real_time_factor": TARGET_WITH_CAMERA,
                "target_real_time_factor_without_camera": TARGET_WITHOUT_CAMERA,
                "baseline": {"revision": args.baseline, "results": before} if before is not None else None,
                "with_camera": with_camera,
                "with_camera_in_child_process": with_worker,
                "without_camera": without_camera,
                "render": render,
            },
            indent=2,
        )
        + "\n"
    )
    if before is not None:
        after = {
            "with_camera": with_camera,
            "with_camera_in_child_process": with_worker,
            "without_camera": without_camera,
            "render": render,
        }
        print_side_by_side(args.baseline, before, after)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
