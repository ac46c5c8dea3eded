"""Every shipped scenario's flight metrics, before and after a change: a seed sweep of each in both trees.

Flies ``ofnav run SCENARIO --seeds ... --jobs ...`` for every shipped scenario twice, once in a checkout
of ``--baseline`` (a git revision, checked out into a worktree under the output folder) and once in this
tree, and compares every flight metric (take-off, phases, landing, the estimate against truth, the
odometers, GPS, the camera cover, the flow's figures: not the machine's timings or the task counts) by
its seed-to-seed spread:

    within  <=>  |mean_after - mean_before| <= 2 * max(std_before, std_after)  (+ 1e-9 and 1e-6 relative
                 for figures that do not vary from seed to seed)

Prints, per scenario, the sweep's wall time both sides, how many metrics are within, and every metric
that is not (with both means and spreads); writes JSON (``--json``, default
out/bench/scenario_sweep.json) with every metric of every scenario. The seeds that failed a check are
listed for both sides.

Usage: ``python -m bench.scenario_sweep [--baseline REV] [--seeds 1-5] [--jobs 2] [--scenarios a,b]``
(``--before-from DIR`` / ``--after-from DIR`` reuse sweeps already flown into DIR/<scenario>/ by the same
command: the spreads are computed again from each seed's metrics.json).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.side_by_side import ROOT, checkout, environment_of, write_json
from ofnav.scenarios.spec import shipped_scenarios
from ofnav.sweep import SeedRun, numeric_leaves, summarise

#: The sections of metrics.json that describe the flight (the rest describe the run: timings, counts).
FLIGHT_SECTIONS = (
    "takeoff",
    "phases",
    "landing",
    "estimate_vs_truth",
    "odometers",
    "gps_vs_truth",
    "camera_cover",
)
#: Flow figures that describe the flight (the flow stage's own counters and timings are left out).
FLOW_PREFIXES = (
    "flow.valid_fraction",
    "flow.vs_truth.",
    "flow.low_texture_fraction",
    "flow.gated_fraction",
    "flow.mean_search_radius_px",
    "flow.rate_hz",
    "flow.mean_quality",
)
SPREAD_FACTOR = 2.0


@dataclass(frozen=True)
class MetricComparison:
    """One metric of one scenario, both sides."""

    metric: str
    before_mean: float
    before_std: float
    after_mean: float
    after_std: float
    within: bool


@dataclass(frozen=True)
class ScenarioComparison:
    """One scenario's sweeps, both sides."""

    scenario: str
    seeds: list[int]
    before_wall_s: float
    after_wall_s: float
    before_failed: dict[str, str]
    after_failed: dict[str, str]
    before_failed_checks: dict[str, list[str]]
    after_failed_checks: dict[str, list[str]]
    metrics: list[MetricComparison]

    @property
    def outside(self) -> list[MetricComparison]:
        return [m for m in self.metrics if not m.within]


def is_flight_metric(name: str) -> bool:
    return name.split(".")[0] in FLIGHT_SECTIONS or name.startswith(FLOW_PREFIXES)


def fly_sweep(tree: Path, scenario: str, seeds: str, jobs: int, out: Path) -> float:
    """``ofnav run SCENARIO --seeds`` with the code of ``tree``; its wall time [s] (a sweep with failed
    seeds or checks exits 1: that is data, read from its summary)."""
    env = environment_of(tree)
    start = time.monotonic()
    command = [sys.executable, "-m", "ofnav", "run", scenario, "--seeds", seeds, "--jobs", str(jobs), "--out"]
    done = subprocess.run([*command, str(out)], cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode not in (0, 1) or not (out / "summary.json").exists():
        raise RuntimeError(f"{scenario} in {tree}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return time.monotonic() - start


def spreads_of(sweep_dir: Path) -> dict:
    """A sweep's summary.json, its spreads computed again from each seed's metrics.json with this
    tree's :func:`ofnav.sweep.numeric_leaves` (so that both sides name the same figures the same way,
    whichever code wrote them)."""
    summary = json.loads((sweep_dir / "summary.json").read_text())
    runs = [
        SeedRun(seed, str(sweep_dir / f"seed{seed}"), numeric_leaves(json.loads(path.read_text())), "", 0.0)
        for seed in summary["seeds"]
        if (path := sweep_dir / f"seed{seed}" / "metrics.json").exists()
        and str(seed) not in summary["failed"]
    ]
    summary["metrics"] = {
        name: asdict(spread) for name, spread in summarise(summary["scenario"], runs).metrics.items()
    }
    return summary


def compare(
    scenario: str, before_dir: Path, after_dir: Path, walls: tuple[float, float]
) -> ScenarioComparison:
    before, after = spreads_of(before_dir), spreads_of(after_dir)
    rows = []
    for name in sorted(set(before["metrics"]) & set(after["metrics"])):
        if not is_flight_metric(name):
            continue
        b, a = before["metrics"][name], after["metrics"][name]
        allowed = SPREAD_FACTOR * max(b["std"], a["std"]) + 1e-9 + 1e-6 * abs(b["mean"])
        rows.append(
            MetricComparison(
                name, b["mean"], b["std"], a["mean"], a["std"], abs(a["mean"] - b["mean"]) <= allowed
            )
        )
    missing = sorted(n for n in set(before["metrics"]) ^ set(after["metrics"]) if is_flight_metric(n))
    for name in missing:  # a metric one side has and the other lacks is a difference, not a pass
        side = before["metrics"].get(name) or after["metrics"][name]
        nan = float("nan")
        rows.append(
            MetricComparison(
                name,
                side["mean"] if name in before["metrics"] else nan,
                0.0,
                side["mean"] if name in after["metrics"] else nan,
                0.0,
                False,
            )
        )
    return ScenarioComparison(
        scenario,
        before["seeds"],
        walls[0],
        walls[1],
        before["failed"],
        after["failed"],
        before.get("failed_checks", {}),
        after.get("failed_checks", {}),
        rows,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="issue14-baseline", help="the git revision to compare with")
    parser.add_argument("--seeds", default="1-5")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--scenarios", help="comma-separated (default: every shipped scenario)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/scenario_sweep"))
    parser.add_argument("--before-from", type=Path, help="reuse the baseline sweeps in DIR/<scenario>/")
    parser.add_argument("--after-from", type=Path, help="reuse this tree's sweeps in DIR/<scenario>/")
    parser.add_argument("--json", type=Path, default=Path("out/bench/scenario_sweep.json"))
    args = parser.parse_args(argv)
    scenarios = args.scenarios.split(",") if args.scenarios else shipped_scenarios()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    old_tree = None if args.before_from else checkout(args.baseline, out)
    results = []
    for scenario in scenarios:
        if args.before_from:
            before_dir, before_wall = args.before_from / scenario, float("nan")
        else:
            assert old_tree is not None
            before_dir = out / "before" / scenario
            before_wall = fly_sweep(old_tree, scenario, args.seeds, args.jobs, before_dir)
        after_dir = out / "after" / scenario
        if args.after_from:
            after_dir, after_wall = args.after_from / scenario, float("nan")
        else:
            after_wall = fly_sweep(ROOT, scenario, args.seeds, args.jobs, after_dir)
        result = compare(scenario, before_dir, after_dir, (before_wall, after_wall))
        results.append(result)
        print(
            f"{scenario:22s} seeds {args.seeds}: sweep {before_wall:6.0f} s -> {after_wall:6.0f} s; "
            f"{len(result.metrics) - len(result.outside)}/{len(result.metrics)} flight metrics within "
            f"{SPREAD_FACTOR:g} sd",
            flush=True,
        )
        for m in result.outside:
            print(
                f"    outside: {m.metric:58s} {m.before_mean:10.4g} ±{m.before_std:<9.3g} -> "
                f"{m.after_mean:10.4g} ±{m.after_std:.3g}"
            )
        for side, failed, checks in (
            ("before", result.before_failed, result.before_failed_checks),
            ("after", result.after_failed, result.after_failed_checks),
        ):
            for seed, why in failed.items():
                print(f"    {side}: seed {seed} failed to fly: {why}")
            for seed, lines in checks.items():
                for line in lines:
                    print(f"    {side}: seed {seed} check {line}")
    total = sum(len(r.metrics) for r in results)
    outside = sum(len(r.outside) for r in results)
    print(f"all: {total - outside}/{total} flight metrics within {SPREAD_FACTOR:g} seed-to-seed sd")
    write_json(
        args.json,
        {
            "baseline": args.baseline,
            "seeds": args.seeds,
            "rule": f"|mean_after - mean_before| <= {SPREAD_FACTOR} * max(std_before, std_after)",
            "scenarios": [asdict(r) for r in results],
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
