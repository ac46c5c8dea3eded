"""The soak's figures from its samples and the operator's log: a row per process, the planned actions,
the unplanned failsafes and restarts, the verdict on the targets (:mod:`bench.soak_plan`), a table
and a plot.

Per process (its runs: the ground is restarted): RSS at the end of the warm-up (of its first run) and at
the end, the largest growth within a run after that run's warm-up (from its first sample after the
warm-up to its last: the target) and the largest rise above that first sample in between (memory held
for a while and given back shows there, a leak in both), CPU (per cent of one core, over the
soak), open files and threads (at the end and the most seen), what it wrote per hour (over its runs),
its Zenoh sessions (open at the end; opened over the soak) and its runner's missed deadlines."""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bench.soak_operator import OperatorLog
from bench.soak_plan import SoakPlan
from bench.soak_sampler import Sample


@dataclass(frozen=True)
class ProcessRow:
    """One process's figures over the soak (the module docstring)."""

    process: str
    runs: int
    rss_warm_mb: float
    rss_end_mb: float
    rss_growth_mb: float | None
    rss_peak_mb: float | None
    cpu_pct: float
    open_files_end: int
    open_files_max: int
    threads_end: int
    threads_max: int
    log_mb_per_h: float | None
    sessions_end: int | None
    sessions_opened: int
    missed_deadlines: int | None


def _runs(samples: Sequence[Sample]) -> dict[int, list[Sample]]:
    runs: dict[int, list[Sample]] = defaultdict(list)
    for s in samples:
        runs[s.run].append(s)
    return dict(sorted(runs.items()))


def _warm(run: Sequence[Sample], warmup_s: float) -> Sample | None:
    """The run's first sample after its warm-up (None when the run was shorter)."""
    start = run[0].t_s
    return next((s for s in run if s.t_s - start >= warmup_s), None)


def _missed(runs: Iterable[Sequence[Sample]]) -> int | None:
    """Missed deadlines over every run (None for a process without a runner)."""
    counts = [run[-1].missed_deadlines for run in runs]
    known = [n for n in counts if n is not None]
    return sum(known) if known else None


def _written_mb(run: Sequence[Sample]) -> float:
    """What a run wrote [MB]: the growth of its files from sample to sample; where they shrank (a new
    run starts the ground's tlog and frames afresh, and may be sampled before it has), they started
    again from nothing."""
    total = 0.0
    for a, b in itertools.pairwise(run):
        total += b.log_mb - a.log_mb if b.log_mb >= a.log_mb else b.log_mb
    return total


def process_row(process: str, samples: Sequence[Sample], warmup_s: float) -> ProcessRow:
    """The row of ``process`` from its samples (time order)."""
    runs = _runs(samples)
    growths, peaks = [], []
    cpu_s = span_s = written_mb = 0.0
    for run in runs.values():
        warm = _warm(run, warmup_s)
        if warm is not None and run[-1].t_s > warm.t_s:
            growths.append(run[-1].rss_mb - warm.rss_mb)
            peaks.append(max(s.rss_mb for s in run if s.t_s >= warm.t_s) - warm.rss_mb)
        cpu_s += run[-1].cpu_s - run[0].cpu_s
        span_s += run[-1].t_s - run[0].t_s
        written_mb += _written_mb(run)
    first = runs[min(runs)]
    warm_first = _warm(first, warmup_s) or first[-1]
    last = samples[-1]
    return ProcessRow(
        process=process,
        runs=len(runs),
        rss_warm_mb=round(warm_first.rss_mb, 1),
        rss_end_mb=round(last.rss_mb, 1),
        rss_growth_mb=round(max(growths), 2) if growths else None,
        rss_peak_mb=round(max(peaks), 2) if peaks else None,
        cpu_pct=round(100.0 * cpu_s / span_s, 1) if span_s > 0 else 0.0,
        open_files_end=last.open_files,
        open_files_max=max(s.open_files for s in samples),
        threads_end=last.threads,
        threads_max=max(s.threads for s in samples),
        log_mb_per_h=round(written_mb / span_s * 3600.0, 1) if span_s > 0 else None,
        sessions_end=last.sessions,
        sessions_opened=sum(run[-1].sessions_opened for run in runs.values()),
        missed_deadlines=_missed(runs.values()),
    )


@dataclass(frozen=True)
class Unplanned:
    """A failsafe or a process run nobody asked for."""

    what: str
    process: str
    t_s: float | None
    detail: str


@dataclass(frozen=True)
class Verdict:
    """Each target: met or not (see :mod:`bench.soak_plan`)."""

    rss_growth: bool
    no_unplanned_failsafe: bool
    planned_cuts: bool
    no_unplanned_restart: bool
    plan_flown: bool

    @property
    def met(self) -> bool:
        return all(asdict(self).values())


def verdict(
    plan: SoakPlan, rows: Sequence[ProcessRow], log: OperatorLog, unplanned: Sequence[Unplanned]
) -> Verdict:
    return Verdict(
        rss_growth=all(
            r.rss_growth_mb is not None and r.rss_growth_mb < plan.rss_growth_bound_mb for r in rows
        ),
        no_unplanned_failsafe=not [u for u in unplanned if u.what == "failsafe"],
        planned_cuts=all(o.ok for o in log.outcomes),
        no_unplanned_restart=not [u for u in unplanned if u.what == "restart"],
        plan_flown=log.aborted is None and len(log.outcomes) == len(plan.actions),
    )


def table(
    plan: SoakPlan, rows: Sequence[ProcessRow], log: OperatorLog, unplanned: Sequence[Unplanned]
) -> str:
    """The soak's figures as text (Markdown tables)."""
    warm = f"{plan.warmup_s / 60:g} min"
    lines = [
        f"| process | runs | RSS at {warm} [MB] | RSS at end [MB] "
        f"| growth [MB] (bound {plan.rss_growth_bound_mb:g}) | peak rise [MB] | CPU [% core] "
        "| files end (max) | threads end (max) | log [MB/h] | Zenoh sessions end (opened) "
        "| missed deadlines |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.process} | {r.runs} | {r.rss_warm_mb} | {r.rss_end_mb} | {r.rss_growth_mb} "
            f"| {r.rss_peak_mb} | {r.cpu_pct} "
            f"| {r.open_files_end} ({r.open_files_max}) | {r.threads_end} ({r.threads_max}) "
            f"| {r.log_mb_per_h} | {r.sessions_end} ({r.sessions_opened}) | {r.missed_deadlines} |"
        )
    lines += ["", "| planned at [s] | done at [s] | action | failsafe after last uplink [s] | ok | detail |"]
    lines.append("|---|---|---|---|---|---|")
    for o in log.outcomes:
        delay = "" if o.failsafe_after_last_uplink_s is None else f"{o.failsafe_after_last_uplink_s:.3f}"
        lines.append(
            f"| {o.planned_at_s:g} | {o.at_s:g} | {o.action.value} | {delay} | {o.ok} | {o.detail} |"
        )
    lines.append("")
    said = [f"{u.what} of {u.process} at {u.t_s} s ({u.detail})" for u in unplanned]
    lines.append(f"unplanned: {', '.join(said) or 'none'}")
    lines.append(
        f"trajectories flown: {log.trajectories}; ground restarts: {log.ground_restarts}; take-offs after "
        f"an unplanned landing: {log.take_offs_after_unplanned_landings}"
    )
    if log.aborted is not None:
        lines.append(f"the operator stopped early {log.aborted}")
    return "\n".join(lines)


def plot(path: Path, samples: Sequence[Sample], log: OperatorLog, start_mono_ns: int) -> None:
    """RSS, CPU, open files and threads, and log size over time per process (a line per run), the
    planned actions as vertical lines; a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_process: dict[str, list[Sample]] = defaultdict(list)
    for s in samples:
        by_process[s.process].append(s)
    figure, axes = plt.subplots(2, 2, figsize=(13, 8), sharex=True)
    panels = [
        (axes[0][0], "RSS [MB]", lambda s: s.rss_mb),
        (axes[0][1], "CPU [% of a core, over the last interval]", None),
        (axes[1][0], "open files (solid), threads (dashed)", lambda s: s.open_files),
        (axes[1][1], "written to the out folder [MB]", lambda s: s.log_mb),
    ]
    colours = dict(zip(sorted(by_process), plt.rcParams["axes.prop_cycle"].by_key()["color"], strict=False))
    for process, own in sorted(by_process.items()):
        for run_index, run in _runs(own).items():
            t_min = [s.t_s / 60 for s in run]
            label = process if run_index == 0 else None
            colour = colours[process]
            for axis, _, value in panels:
                if value is None:
                    cpu = [100.0 * (b.cpu_s - a.cpu_s) / (b.t_s - a.t_s) for a, b in itertools.pairwise(run)]
                    axis.plot(t_min[1:], cpu, color=colour, label=label)
                else:
                    axis.plot(t_min, [value(s) for s in run], color=colour, label=label)
            axes[1][0].plot(t_min, [s.threads for s in run], color=colour, linestyle="--")
    for cut_ns, restored_ns in log.cut_windows_ns:
        for axis, _, _ in panels:
            axis.axvspan((cut_ns - start_mono_ns) / 6e10, (restored_ns - start_mono_ns) / 6e10, color="0.85")
    for o in log.outcomes:
        for axis, _, _ in panels:
            axis.axvline(o.at_s / 60, color="0.5", linewidth=0.6, linestyle=":")
    for axis, title, _ in panels:
        axis.set_title(title, fontsize=10)
        axis.grid(alpha=0.3)
    for axis in axes[1]:
        axis.set_xlabel("time [min] (grey: long cuts; dotted: planned actions)")
    axes[0][0].legend(fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90)
    plt.close(figure)


def as_json(
    plan: SoakPlan,
    rows: Sequence[ProcessRow],
    log: OperatorLog,
    unplanned: Sequence[Unplanned],
    result: Verdict,
    samples: Sequence[Sample],
) -> dict[str, Any]:
    return {
        "plan": {
            **asdict(plan),
            "actions": [{"at_s": p.at_s, "action": p.action.value} for p in plan.actions],
        },
        "processes": [asdict(r) for r in rows],
        "actions": [{**asdict(o), "action": o.action.value} for o in log.outcomes],
        "unplanned": [asdict(u) for u in unplanned],
        "trajectories": log.trajectories,
        "ground_restarts": log.ground_restarts,
        "take_offs_after_unplanned_landings": log.take_offs_after_unplanned_landings,
        "aborted": log.aborted,
        "verdict": {**asdict(result), "met": result.met},
        "samples": [asdict(s) for s in samples],
    }
