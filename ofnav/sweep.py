"""Seed sweeps: one scenario flown in lockstep on many seeds, in parallel processes, and summarised.

``ofnav run SCENARIO --seeds 1-20 --jobs 2`` flies each seed as ``ofnav run SCENARIO --seed N`` would
(its metrics, tlog and plots in ``OUT/seed<N>/``), ``--jobs`` at a time, each in its own process (a
lockstep flight is one busy thread: two cores fly two seeds), and writes beside them:

- ``summary.json``: per metric (every number of ``metrics.json``, named by its path, e.g.
  ``estimate_vs_truth.velocity_rmse_mps``), the seeds' mean, standard deviation, and the lowest and the
  highest with their seeds; the seeds whose flight failed, with the reason, and the seeds that failed
  one of the scenario's checks (:mod:`ofnav.scenarios.checks`), with the checks' verdicts;
- ``summary.txt``: the same as a table;
- ``per_seed.png``: the chosen figures seed by seed.

Which way is worse depends on the metric (an error: higher; a rate: lower), so the summary names both
ends rather than guessing a "worst".
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ofnav.report.json_form import JsonValue

#: The figures ``per_seed.png`` plots when the flights have them (the rest are in the summary).
PLOTTED = (
    "estimate_vs_truth.velocity_rmse_mps",
    "estimate_vs_truth.height_rmse_m",
    "estimate_vs_truth.horizontal_position_max_error_m",
    "takeoff.time_to_within_10cm_s",
    "landing.touchdown_vertical_speed_mps",
    "real_time_factor",
)
_RANGE = re.compile(r"^(\d+)(?:-(\d+))?$")


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"1-20"``, ``"3"`` or ``"1,4,7-9"`` (in the order given, each once).

    Raises:
        ValueError: a part that is not a seed or a range low-high with low <= high.
    """
    seeds: list[int] = []
    for part in text.split(","):
        match = _RANGE.match(part.strip())
        if match is None:
            raise ValueError(f"--seeds: {part.strip()!r} is not a seed or a range like 1-20")
        low = int(match.group(1))
        high = int(match.group(2)) if match.group(2) is not None else low
        if high < low:
            raise ValueError(f"--seeds: the range {part.strip()} goes down")
        seeds.extend(s for s in range(low, high + 1) if s not in seeds)
    return seeds


@dataclass(frozen=True)
class SeedRun:
    """One seed's flight: its numeric metrics by path, or why it failed.

    Attributes:
        seed: the scenario's seed.
        out_dir: where its outputs are.
        figures: every number of its metrics.json by path (empty when it failed).
        error: why the flight failed ("" when it flew).
        wall_s: how long it took [s].
        failed_checks: the verdict line of each scenario check the flight failed.
    """

    seed: int
    out_dir: str
    figures: dict[str, float]
    error: str
    wall_s: float
    failed_checks: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class MetricSpread:
    """One metric across the seeds that have it."""

    seeds: int
    mean: float
    std: float
    lowest: float
    lowest_seed: int
    highest: float
    highest_seed: int


@dataclass(frozen=True)
class SweepSummary:
    """A sweep's outcome (``summary.json``)."""

    scenario: str
    seeds: list[int]
    failed: dict[int, str]
    metrics: dict[str, MetricSpread] = field(default_factory=dict)
    runs: list[SeedRun] = field(default_factory=list)
    #: The seeds that flew but failed a check, with the failed checks' verdicts.
    failed_checks: dict[int, list[str]] = field(default_factory=dict)


def numeric_leaves(value: JsonValue, prefix: str = "") -> dict[str, float]:
    """Every finite number in a JSON tree, by its dotted path; the objects of a list of objects are
    named by their index (``camera_cover.covers.0.blind_drift_m``); other lists and booleans are left
    out (the paths :func:`ofnav.scenarios.checks.metric_at` reads)."""
    out: dict[str, float] = {}
    if isinstance(value, dict):
        for key, child in value.items():
            out.update(numeric_leaves(child, f"{prefix}.{key}" if prefix else key))
    elif isinstance(value, list) and value and all(isinstance(item, dict) for item in value):
        for index, child in enumerate(value):
            out.update(numeric_leaves(child, f"{prefix}.{index}" if prefix else str(index)))
    elif isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        out[prefix] = float(value)
    return out


def fly_seed(
    scenario: str, seed: int, out_dir: Path, duration_s: float | None, camera: bool | None
) -> SeedRun:
    """Fly ``scenario`` on ``seed`` into ``out_dir`` (in a worker process); a failure is reported, not
    raised, so that one seed does not end the sweep."""
    from ofnav.flight import Flight
    from ofnav.scenarios.spec import load_scenario

    start = time.monotonic()
    try:
        spec = load_scenario(scenario).with_seed(seed)
        if duration_s is not None:
            spec = spec.with_duration(duration_s)
        result = Flight(spec, out_dir, camera_enabled=camera).run()
    except Exception as error:  # one seed's failure is the sweep's data, not its end
        return SeedRun(seed, str(out_dir), {}, f"{type(error).__name__}: {error}", time.monotonic() - start)
    return SeedRun(
        seed,
        str(out_dir),
        numeric_leaves(result.metrics.to_json()),
        "",
        time.monotonic() - start,
        [c.line() for c in result.failed_checks],
    )


def summarise(scenario: str, runs: Sequence[SeedRun]) -> SweepSummary:
    """The spread of every metric over the seeds that flew."""
    flown = [r for r in runs if not r.error]
    names = sorted({name for r in flown for name in r.figures})
    metrics: dict[str, MetricSpread] = {}
    for name in names:
        have = [(r.seed, r.figures[name]) for r in flown if name in r.figures]
        values = np.array([v for _, v in have])
        low, high = int(np.argmin(values)), int(np.argmax(values))
        metrics[name] = MetricSpread(
            seeds=len(have),
            mean=float(values.mean()),
            std=float(values.std(ddof=1)) if len(values) > 1 else 0.0,
            lowest=float(values[low]),
            lowest_seed=have[low][0],
            highest=float(values[high]),
            highest_seed=have[high][0],
        )
    return SweepSummary(
        scenario=scenario,
        seeds=[r.seed for r in runs],
        failed={r.seed: r.error for r in runs if r.error},
        metrics=metrics,
        runs=list(runs),
        failed_checks={r.seed: r.failed_checks for r in flown if r.failed_checks},
    )


def table(summary: SweepSummary) -> list[str]:
    """``summary.txt``: a line per metric."""
    width = max((len(n) for n in summary.metrics), default=10)
    lines = [
        f"{summary.scenario}: {len(summary.seeds)} seeds, {len(summary.failed)} failed to fly, "
        f"{len(summary.failed_checks)} failed a check",
        f"{'metric':<{width}} {'seeds':>5} {'mean':>11} {'std':>10} {'lowest (seed)':>18}"
        f" {'highest (seed)':>18}",
    ]
    for name, m in summary.metrics.items():
        lines.append(
            f"{name:<{width}} {m.seeds:>5} {m.mean:>11.4g} {m.std:>10.3g} "
            f"{m.lowest:>11.4g} ({m.lowest_seed:>3}) {m.highest:>11.4g} ({m.highest_seed:>3})"
        )
    for seed, error in summary.failed.items():
        lines.append(f"seed {seed} failed: {error}")
    for seed, failures in summary.failed_checks.items():
        lines.extend(f"seed {seed} check {line}" for line in failures)
    return lines


def plot(summary: SweepSummary, path: Path, names: Iterable[str] = PLOTTED) -> bool:
    """``per_seed.png``: each of ``names`` the flights have, seed by seed, with the mean; False when
    there is nothing to plot."""
    shown = [n for n in names if n in summary.metrics]
    if not shown:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(len(shown), 1, figsize=(8, 2.2 * len(shown)), squeeze=False)
    for ax, name in zip(axes[:, 0], shown, strict=True):
        points = [(r.seed, r.figures[name]) for r in summary.runs if name in r.figures]
        ax.plot([s for s, _ in points], [v for _, v in points], "o")
        ax.axhline(summary.metrics[name].mean, color="grey", linestyle="--", linewidth=1)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("seed")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def sweep(
    scenario: str,
    seeds: Sequence[int],
    out: Path,
    jobs: int,
    duration_s: float | None = None,
    camera: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepSummary:
    """Fly every seed, ``jobs`` at a time, and write the summary into ``out`` (module docstring)."""
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    out.mkdir(parents=True, exist_ok=True)
    runs: list[SeedRun] = []
    # spawn: a fresh interpreter per worker, nothing inherited from the parent's threads.
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        pending: set[Future[SeedRun]] = {
            pool.submit(fly_seed, scenario, seed, out / f"seed{seed}", duration_s, camera) for seed in seeds
        }
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            runs.extend(f.result() for f in done)
            if progress is not None:
                progress(len(runs), len(seeds))
    order = {seed: i for i, seed in enumerate(seeds)}
    runs.sort(key=lambda r: order[r.seed])
    summary = summarise(scenario, runs)
    write(summary, out)
    return summary


def write(summary: SweepSummary, out: Path) -> None:
    """summary.json, summary.txt and per_seed.png into ``out``."""
    import json

    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    (out / "summary.txt").write_text("\n".join(table(summary)) + "\n")
    plot(summary, out / "per_seed.png")


def _jsonable(summary: SweepSummary) -> Mapping[str, object]:
    data = asdict(summary)
    data["failed"] = {str(seed): error for seed, error in summary.failed.items()}
    data["failed_checks"] = {str(seed): lines for seed, lines in summary.failed_checks.items()}
    return data
