"""The soak: ``ofnav up``'s four processes (brought up as the end-to-end tests do,
:class:`tests.e2e_system.System`: their own loopback ports and key, the vision estimator) flown for
``--minutes`` by a scripted operator (:mod:`bench.soak_operator`): take-off, hover and trajectories,
a radio cut every 4 minutes from the 3rd (alternately a 3 s one that must not trigger the failsafe
and one kept until the failsafe has landed the vehicle, which must come 5.0 +- 0.1 s after the last
uplink; then re-arm and take off), a ground restart in flight every 10 minutes, and a landing.

Every 10 s each process's RSS, CPU, open files, threads, what it has written, Zenoh sessions and
missed deadlines (:mod:`bench.soak_sampler`). At the end a table (:mod:`bench.soak_report`), a plot
(``--plot``, default out/bench/soak.png) and JSON (``--json``, default out/bench/soak.json), and exit
status 1 when a target is missed (:mod:`bench.soak_plan`): RSS growth < 10 MB per process after the
first 5 minutes; no unplanned failsafe; every long cut's failsafe at 5.0 +- 0.1 s; no process
restarted but the planned ground restarts; the plan flown to its end.

Usage: ``python -m bench.soak [--minutes 60] [--out out/bench/soak]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.realtime_deadlines import measure_window
from bench.side_by_side import write_json
from bench.soak_operator import Operator, OperatorLog
from bench.soak_plan import SoakPlan
from bench.soak_report import ProcessRow, Unplanned, Verdict, as_json, plot, process_row, table, verdict
from bench.soak_sampler import Sample, Sampler
from tests.e2e_system import Event, System

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class SoakResult:
    """A soak's figures (see :mod:`bench.soak_report`); ``sim_deadlines``: the sim's tasks from the end
    of the warm-up to the end (:func:`bench.realtime_deadlines.measure_window`)."""

    plan: SoakPlan
    rows: list[ProcessRow]
    log: OperatorLog
    unplanned: list[Unplanned]
    verdict: Verdict
    samples: list[Sample]
    sim_deadlines: dict[str, Any] | None
    start_mono_ns: int

    def text(self) -> str:
        lines = [table(self.plan, self.rows, self.log, self.unplanned)]
        if self.sim_deadlines is not None:
            tasks = self.sim_deadlines["tasks"]
            figures = ", ".join(
                f"{name} {t['missed']} of {t['runs']} missed, p99.9 {t['p999_late_ms']} ms"
                for name, t in tasks.items()
                if name in ("physics", "imu", "camera")
            )
            lines.append(f"sim after the warm-up ({self.sim_deadlines['window_s']} s): {figures}")
        lines.append(f"targets: {'met' if self.verdict.met else 'MISSED'} ({self.verdict})")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        data = as_json(self.plan, self.rows, self.log, self.unplanned, self.verdict, self.samples)
        data["sim_deadlines"] = self.sim_deadlines
        return data


def _within(mono_ns: int, windows: Sequence[tuple[int, int]]) -> bool:
    return any(start <= mono_ns <= end for start, end in windows)


def unplanned(system: System, log: OperatorLog, start_mono_ns: int) -> list[Unplanned]:
    """Failsafes outside the long cuts' windows, and process runs or exits nobody asked for."""
    found = []

    def t_s(e: Event) -> float:
        return round((e["mono_ns"] - start_mono_ns) / 1e9, 1)

    for e in system.events("onboard", "mode", start_mono_ns, mode="EMERGENCY_LAND"):
        if not _within(e["mono_ns"], log.cut_windows_ns):
            found.append(Unplanned("failsafe", "onboard", t_s(e), f"EMERGENCY_LAND from {e.get('previous')}"))
    for e in system.events("onboard", "uplink_lost", start_mono_ns):
        if not _within(e["mono_ns"], log.cut_windows_ns):
            found.append(Unplanned("failsafe", "onboard", t_s(e), "uplink lost"))
    planned_runs = {"ground": 1 + log.ground_restarts}
    for name, runs in system.launcher.history.items():
        extra = len(runs) - planned_runs.get(name, 1)
        if extra > 0:
            found.append(Unplanned("restart", name, None, f"{extra} run(s) more than planned"))
        for child in runs:
            if not child.stopping and not child.alive():
                found.append(Unplanned("restart", name, None, f"ended unasked: {child.why()}"))
    return found


def sim_window(system: System, after_mono_ns: int) -> dict[str, Any] | None:
    """The sim's task figures from its first status line after ``after_mono_ns`` to its last."""
    statuses = system.events("sim", "status", after_mono_ns)
    if len(statuses) < 2:
        return None
    return measure_window(statuses[0], statuses[-1])


def run_soak(plan: SoakPlan, out_dir: Path, env: dict[str, str] | None = None) -> SoakResult:
    """Bring the system up in ``out_dir`` (its logs, emptied first), fly ``plan``, sample, and judge."""
    shutil.rmtree(out_dir, ignore_errors=True)
    with System(out_dir, env=env) as system:
        start_mono = time.monotonic()
        start_ns = time.monotonic_ns()
        sampler = Sampler(system.launcher, out_dir, plan.sample_period_s, start_mono)
        sampler.start()
        try:
            log = Operator(system, plan, start_mono).fly()
        finally:
            sampler.stop()
        extra = unplanned(system, log, start_ns)
        deadlines = sim_window(system, start_ns + round(plan.warmup_s * 1e9))
    samples = sampler.snapshot()
    names = sorted({s.process for s in samples}, key=list(system.launcher.history).index)
    rows = [process_row(name, [s for s in samples if s.process == name], plan.warmup_s) for name in names]
    return SoakResult(plan, rows, log, extra, verdict(plan, rows, log, extra), samples, deadlines, start_ns)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="how long to fly (default 60)")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "out" / "bench" / "soak", help="the processes' logs"
    )
    parser.add_argument("--json", type=Path, default=ROOT / "out" / "bench" / "soak.json")
    parser.add_argument("--plot", type=Path, default=ROOT / "out" / "bench" / "soak.png")
    args = parser.parse_args(argv)
    if args.minutes < 3:
        parser.error(f"--minutes must be at least 3 (a warm-up and a cut), got {args.minutes}")
    plan = SoakPlan.for_minutes(args.minutes)
    load_before = os.getloadavg()
    result = run_soak(plan, args.out)
    print(result.text())
    plot(args.plot, result.samples, result.log, result.start_mono_ns)
    print(f"wrote {args.plot}")
    write_json(
        args.json,
        {**result.to_json(), "load_average_before": load_before, "load_average_after": os.getloadavg()},
    )
    return 0 if result.verdict.met else 1


if __name__ == "__main__":
    sys.exit(main())
