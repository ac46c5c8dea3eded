"""``ofnav run``: fly a scenario in lockstep and write its metrics, log and plots.

ofnav run SCENARIO [--seed N] [--out DIR] [--duration S] [--no-camera]
ofnav run --list
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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


def _summary(metrics: dict) -> list[str]:
    lines = [
        f"estimator: {metrics['estimator']}   real-time factor: {metrics['real_time_factor']}x "
        f"(wall {metrics['wall_time_s']} s)"
    ]
    takeoff = metrics.get("takeoff") or {}
    if takeoff:
        lines.append(
            f"take-off: within 10 cm of {takeoff['target_height_m']} m after "
            f"{takeoff['time_to_within_10cm_s']} s, overshoot {takeoff['overshoot_m']} m"
        )
    for name, phase in metrics.get("phases", {}).items():
        figures = ", ".join(f"{k} {v}" for k, v in phase.items() if k not in ("kind", "start_s", "end_s"))
        lines.append(f"{name} ({phase['kind']}): {figures}")
    landing = metrics.get("landing") or {}
    if landing.get("touchdowns"):
        lines.append(f"touchdown vertical speed: {landing['touchdown_vertical_speed_mps']} m/s")
    lines.append("modes: " + " -> ".join(name for _, name in metrics.get("modes", [])))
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
    print(f"results in {out_dir}/: " + ", ".join(result.files))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``ofnav run`` to the ``ofnav`` command."""
    run = subparsers.add_parser(
        "run", help="fly a scenario in lockstep and write metrics.json, flight.tlog and plots"
    )
    run.add_argument("scenario", nargs="?", help="a shipped scenario name or a .toml file")
    run.add_argument("--list", action="store_true", help="list the shipped scenarios")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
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
    return run_scenario(args.scenario, args.seed, args.out, args.duration, args.camera)
