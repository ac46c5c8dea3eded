"""How long a flight's plots take (:func:`ofnav.report.plots.write_plots`), per plot, in two source trees.

Flies ``velocity_square`` with the truth estimator for ``--duration`` seconds once, pickles its record,
then plots that same record in a fresh process per source tree and run: this tree and ``--baseline``
(a checkout of an older version, e.g. ``git worktree add /tmp/base <tag>``), alternately, ``--runs``
times each. Each process plots the record ``--repeat`` + 1 times; the first call (what ``ofnav run``
pays: caches cold) and the median of the others are reported. The time of one plot is from the end of
the previous PNG file to the end of its own (the first from the call's start): work done between two
files counts in the later one (the flow against truth, :func:`ofnav.report.flow_errors.flow_errors`,
in flow.png). Timings are CPU time of the
plotting process (``time.process_time``: steadier than wall time on a shared machine) and wall time.

Prints a table (ms per plot, before and after) and writes JSON (``--json``, default out/bench/plots.json).
Usage: ``python bench/plots.py --baseline /work/wt-baseline [--duration 20] [--runs 3] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.side_by_side import write_json

TREE = Path(__file__).resolve().parent.parent

#: The write_plots speed-up this work aims at (before / after, CPU time of the warm calls).
TARGET_SPEEDUP = 4.0


def fly(duration_s: float, record_path: Path) -> None:
    """Flies the scenario in this tree and pickles (record, scenario, camera model) to ``record_path``."""
    from dataclasses import replace

    from ofnav.flight import Flight
    from ofnav.scenarios.spec import load_scenario

    scenario = replace(load_scenario("velocity_square"), estimator="truth").with_duration(duration_s)
    flight = Flight(scenario, None)
    result = flight.run()
    with record_path.open("wb") as f:
        pickle.dump((result.record, scenario, flight.sim.config.camera), f)


def child(record_path: Path, out_dir: Path, repeat: int) -> None:
    """In a process whose ``PYTHONPATH`` is the tree to measure: plots the record ``repeat`` + 1 times and
    prints one JSON line per call, ``{plot: [cpu_ms, wall_ms]}`` in order."""
    from PIL import Image  # matplotlib writes its PNG files through Pillow, as does this tree

    marks: list[tuple[str, float, float]] = []
    save = Image.Image.save

    def timed_save(image: Image.Image, fp: Any, *args: Any, **kwargs: Any) -> None:
        save(image, fp, *args, **kwargs)
        marks.append((Path(str(fp)).name, time.process_time(), time.perf_counter()))

    Image.Image.save = timed_save  # type: ignore[method-assign, assignment]  # timing PIL's save in place
    from ofnav.report.plots import write_plots

    with record_path.open("rb") as f:
        record, scenario, camera = pickle.load(f)
    for _ in range(repeat + 1):
        marks.clear()
        cpu0, wall0 = time.process_time(), time.perf_counter()
        write_plots(record, scenario, out_dir, camera)
        cpu1, wall1 = time.process_time(), time.perf_counter()
        times: dict[str, list[float]] = {}
        for name, cpu, wall in marks:
            times[name] = [1e3 * (cpu - cpu0), 1e3 * (wall - wall0)]
            cpu0, wall0 = cpu, wall
        times["(after the last file)"] = [1e3 * (cpu1 - cpu0), 1e3 * (wall1 - wall0)]
        print(json.dumps(times), flush=True)


def run_tree(tree: Path, record_path: Path, out_dir: Path, repeat: int) -> list[dict[str, list[float]]]:
    """One fresh process plotting in ``tree``: its calls' times (the first call first)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    args = [sys.executable, str(Path(__file__).resolve()), "--child", str(record_path), str(out_dir)]
    out = subprocess.run(
        [*args, "--repeat", str(repeat)], cwd=tree, env=env, capture_output=True, text=True, check=True
    ).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def summarise(calls_by_run: list[list[dict[str, list[float]]]]) -> dict[str, Any]:
    """Per plot: the median over runs of the first call and of the warm calls [ms]."""
    names = list(calls_by_run[0][0])
    first = {n: [run[0][n] for run in calls_by_run] for n in names}
    warm = {n: [call[n] for run in calls_by_run for call in run[1:]] for n in names}

    def median(samples: list[list[float]], k: int) -> float:
        return round(statistics.median(s[k] for s in samples), 1)

    def totals(calls: list[dict[str, list[float]]], k: int) -> float:
        return round(statistics.median(sum(v[k] for v in call.values()) for call in calls), 1)

    return {
        "cpu_ms": {n: median(warm[n], 0) for n in names},
        "wall_ms": {n: median(warm[n], 1) for n in names},
        "first_call_cpu_ms": {n: median(first[n], 0) for n in names},
        "total_cpu_ms": totals([c for run in calls_by_run for c in run[1:]], 0),
        "total_wall_ms": totals([c for run in calls_by_run for c in run[1:]], 1),
        "first_call_total_cpu_ms": totals([run[0] for run in calls_by_run], 0),
        "first_call_total_wall_ms": totals([run[0] for run in calls_by_run], 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="the source tree to compare with")
    parser.add_argument("--duration", type=float, default=20.0, help="flight length [s]")
    parser.add_argument("--runs", type=int, default=3, help="fresh processes per tree, alternating")
    parser.add_argument("--repeat", type=int, default=3, help="warm calls per process")
    parser.add_argument("--record", type=Path, help="a pickled record to plot instead of flying one")
    parser.add_argument("--json", type=Path, default=Path("out/bench/plots.json"))
    parser.add_argument("--child", nargs=2, type=Path, metavar=("RECORD", "OUT_DIR"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1], args.repeat)
        return 0
    if args.baseline is None:
        parser.error("--baseline is required")

    with tempfile.TemporaryDirectory() as tmp:
        record_path = args.record or Path(tmp) / "record.pkl"
        if args.record is None:
            start = time.perf_counter()
            fly(args.duration, record_path)
            print(f"flew {args.duration:g} s in {time.perf_counter() - start:.1f} s")
        trees = {"before": args.baseline.resolve(), "after": TREE}
        calls: dict[str, list[list[dict[str, list[float]]]]] = {k: [] for k in trees}
        for _ in range(args.runs):
            for key, tree in trees.items():
                out_dir = Path(tmp) / key
                out_dir.mkdir(exist_ok=True)
                calls[key].append(run_tree(tree, record_path, out_dir, args.repeat))
    result = {key: summarise(c) for key, c in calls.items()}
    before, after = result["before"], result["after"]

    print(f"{'plot':24s} {'before ms':>10s} {'after ms':>9s} {'speed-up':>9s}   (CPU, median of warm calls)")
    for name in before["cpu_ms"]:
        b, a = before["cpu_ms"][name], after["cpu_ms"].get(name, float("nan"))
        ratio = f"{b / a:8.1f}x" if a >= 1.0 else f"{'-':>9s}"
        print(f"{name:24s} {b:10.1f} {a:9.1f} {ratio}")
    for label, key in (
        ("total, CPU", "total_cpu_ms"),
        ("total, wall", "total_wall_ms"),
        ("first call, CPU", "first_call_total_cpu_ms"),
        ("first call, wall", "first_call_total_wall_ms"),
    ):
        print(f"{label:24s} {before[key]:10.1f} {after[key]:9.1f} {before[key] / after[key]:8.1f}x")
    speedup = before["total_cpu_ms"] / after["total_cpu_ms"]
    verdict = "meets" if speedup >= TARGET_SPEEDUP else "MISSES"
    print(f"target >= {TARGET_SPEEDUP:.0f}x faster (CPU, warm): {verdict} ({speedup:.1f}x)")
    report = {
        "machine": {
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
        },
        "flight": {"scenario": "velocity_square", "estimator": "truth", "duration_s": args.duration},
        "trees": {k: str(v) for k, v in trees.items()},
        "runs": args.runs,
        "repeat": args.repeat,
        "target_speedup": TARGET_SPEEDUP,
        "speedup_cpu": round(speedup, 2),
        **result,
    }
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
