"""``ofnav run``: fly a scenario in lockstep and write its metrics, log and plots.

ofnav run SCENARIO [--seed N] [--out DIR] [--duration S] [--no-camera]
ofnav run SCENARIO --seeds 1-20 [--jobs 2] [--out DIR]   (a seed sweep: ofnav/sweep.py)
ofnav run --list
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import fields
from pathlib import Path

from ofnav.report.metrics import FlightMetrics, FlownPhase, PhaseMetrics
from ofnav.scenarios.spec import ScenarioError, load_scenario, shipped_scenarios


class ProgressBar:
    """A one-line progress bar on stderr (silent when stderr is not a terminal, except at the end)."""

    def __init__(self, label: str, width: int = 30) -> None:
        self.label = label
        self.width = width
        self.interactive = sys.stderr.isatty()

    def __call__(self, done: float, total: float) -> None:
        if not self.interactive and done < total:
            return
        filled = int(self.width * done / total) if total > 0 else self.width
        bar = "#" * filled + "-" * (self.width - filled)
        end = "\n" if done >= total else ""
        print(f"\r{self.label} [{bar}] {done:6.1f}/{total:.0f} s", end=end, file=sys.stderr, flush=True)


def _figure(value: float | None, unit: str = "") -> str:
    """A figure for the summary: three decimals, "n/a" where it is missing."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.3f}{' ' + unit if unit else ''}"


#: The fields a phase line leaves out: its kind and window (said before), the estimate (a line of its own)
#: and the odometers.
_NOT_ON_THE_PHASE_LINE = frozenset({"kind", "start_s", "end_s", "estimate", "odometers"})


def _phase_lines(name: str, phase: PhaseMetrics) -> list[str]:
    if not isinstance(phase, FlownPhase):
        return [f"{name} ({phase.kind}): not reached"]
    figures = [
        f"{f.name} {_figure(getattr(phase, f.name))}"
        for f in fields(phase)
        if f.name not in _NOT_ON_THE_PHASE_LINE and getattr(phase, f.name) is not None
    ]
    lines = [f"{name} ({phase.kind}): " + ", ".join(figures)]
    if phase.estimate is not None:
        e = phase.estimate
        lines.append(
            f"  estimate: velocity RMSE {_figure(e.velocity_rmse_mps, 'm/s')}, "
            f"height RMSE {_figure(e.height_rmse_m, 'm')}, "
            f"position RMSE {_figure(e.horizontal_position_rmse_m, 'm')}"
        )
    return lines


def _summary(metrics: FlightMetrics) -> list[str]:
    run = metrics.run
    lines = [
        f"estimator: {run.estimator}   real-time factor: {run.real_time_factor}x (wall {run.wall_time_s} s)"
    ]
    takeoff = metrics.takeoff
    if takeoff is not None:
        lines.append(
            f"take-off: within 10 cm of {takeoff.target_height_m} m after "
            f"{_figure(takeoff.time_to_within_10cm_s, 's')}, overshoot {_figure(takeoff.overshoot_m, 'm')}"
        )
    for name, phase in metrics.phases.items():
        lines.extend(_phase_lines(name, phase))
    landing = metrics.landing
    if landing.touchdowns:
        lines.append(f"touchdown vertical speed: {_figure(landing.touchdown_vertical_speed_mps, 'm/s')}")
    lines.append("modes: " + " -> ".join(metrics.mode_names))
    return lines


def run_scenario(
    name: str, seed: int | None, out: Path | None, duration_s: float | None = None, camera: bool | None = None
) -> int:
    from ofnav.flight import Flight

    try:
        scenario = load_scenario(name)
    except ScenarioError as error:
        print(f"ofnav: {error}", file=sys.stderr)
        return 2
    if seed is not None:
        scenario = scenario.with_seed(seed)
    if duration_s is not None:
        scenario = scenario.with_duration(duration_s)
    out_dir = out or Path("out") / f"{scenario.name}-seed{scenario.seed}"
    flight = Flight(scenario, out_dir, camera_enabled=camera)
    result = flight.run(progress=ProgressBar(scenario.name))
    for line in _summary(result.metrics):
        print(line)
    if result.checks:
        print(f"checks ({len(result.checks) - len(result.failed_checks)} of {len(result.checks)} passed):")
        for check in result.checks:
            print("  " + check.line())
    elif scenario.duration_s < load_scenario(name).duration_s:
        print("checks: not evaluated (the flight was cut short)")
    print(f"results in {out_dir}/: " + ", ".join(result.files))
    return 1 if result.failed_checks else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav run`` to the ``ofnav`` command."""
    run = subparsers.add_parser(
        "run", help="fly a scenario in lockstep and write metrics.json, flight.tlog and plots"
    )
    run.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml file")
    run.add_argument("--list", action="store_true", help="list the shipped scenarios")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument(
        "--seeds", help="fly these seeds (1-20, or 1,4,7-9) and summarise them (summary.txt, summary.json)"
    )
    run.add_argument("--jobs", type=int, default=2, help="seeds flown at once, one process each (default 2)")
    run.add_argument("--out", type=Path, help="output folder (default out/<scenario>-seed<N>)")
    run.add_argument("--duration", type=float, help="cut the scenario to this many seconds")
    run.add_argument(
        "--no-camera",
        dest="camera",
        action="store_false",
        default=None,
        help="do not render the camera (the control loop alone)",
    )
    run.set_defaults(func=_run_command, parser=run)


def _run_command(args: argparse.Namespace) -> int:
    if args.list:
        for name in shipped_scenarios():
            print(f"{name:24s} {load_scenario(name).description}")
        return 0
    if not args.scenario:
        args.parser.error("run needs a SCENARIO (or --list)")
    if args.seeds is not None:
        if args.seed is not None:
            args.parser.error("--seed and --seeds: one or the other")
        return run_sweep(args.scenario, args.seeds, args.jobs, args.out, args.duration, args.camera)
    return run_scenario(args.scenario, args.seed, args.out, args.duration, args.camera)


def run_sweep(
    name: str, seeds_text: str, jobs: int, out: Path | None, duration_s: float | None, camera: bool | None
) -> int:
    """``ofnav run SCENARIO --seeds ...``: the sweep, its table printed; 1 when a seed failed to fly or
    failed a check."""
    from ofnav.sweep import parse_seeds, sweep, table

    try:
        seeds = parse_seeds(seeds_text)
        scenario = load_scenario(name)
    except (ValueError, ScenarioError) as error:
        print(f"ofnav: {error}", file=sys.stderr)
        return 2
    out_dir = out or Path("out") / f"{scenario.name}-seeds{seeds[0]}-{seeds[-1]}"
    started = time.monotonic()

    def progress(done: int, total: int) -> None:
        ProgressBar(f"{scenario.name}: seeds flown")(done, total)
        if done == total:
            print(f"{total} seeds in {time.monotonic() - started:.0f} s", file=sys.stderr)

    try:
        summary = sweep(name, seeds, out_dir, jobs, duration_s, camera, progress)
    except ValueError as error:  # --jobs below 1, refused before anything is flown or written
        print(f"ofnav: {error}", file=sys.stderr)
        return 2
    for line in table(summary):
        print(line)
    print(f"results in {out_dir}/: summary.txt, summary.json, per_seed.png, seed<N>/")
    return 1 if summary.failed or summary.failed_checks else 0
