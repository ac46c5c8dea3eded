"""How long the lockstep and unit tests take, before and after a change, side by side on this machine.

Runs the suite ``make test`` runs first (``pytest -m "not e2e" -n 2 --dist loadfile``: everything but
the real-time end-to-end, compose and browser tests) in a checkout of ``--baseline`` and in this tree,
alternating, ``--repeat`` times each, and reports the median wall time of each side, the speed-up, the
tests each side collected and passed, and the tests the baseline has that this tree does not (renamed
or dropped: a speed-up must not come from testing less). Prints a table and writes JSON (``--json``,
default out/bench/suite_speed.json).

Target: at least 3x faster than the baseline.
Usage: ``python -m bench.suite_speed [--baseline REV] [--repeat N]``
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from bench.side_by_side import ROOT, checkout, environment_of, write_json

TARGET_SPEED_UP = 3.0
SUITE = ["-m", "not e2e", "-p", "no:cacheprovider"]
_PASSED = re.compile(r"(\d+) passed")


@dataclass(frozen=True)
class SuiteRun:
    """One run of the suite in one tree."""

    wall_s: float
    passed: int
    exit_code: int
    tail: str


def pytest(tree: Path, extra: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pytest", *SUITE, *extra],
        cwd=tree,
        env=environment_of(tree),
        capture_output=True,
        text=True,
    )


def run_suite(tree: Path, workers: int) -> SuiteRun:
    start = time.monotonic()
    done = pytest(tree, ["-q", "-n", str(workers), "--dist", "loadfile"])
    wall = time.monotonic() - start
    match = _PASSED.search(done.stdout.splitlines()[-1] if done.stdout else "")
    return SuiteRun(wall, int(match.group(1)) if match else 0, done.returncode, done.stdout[-600:])


def collected(tree: Path) -> set[str]:
    """The node ids the suite collects in ``tree``."""
    done = pytest(tree, ["--collect-only", "-q"])
    return {line for line in done.stdout.splitlines() if "::" in line}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="issue14-baseline")
    parser.add_argument("--repeat", type=int, default=1, help="runs per side, alternating (median reported)")
    parser.add_argument("--workers", type=int, default=2, help="pytest-xdist workers, as make test uses")
    parser.add_argument("--json", type=Path, default=Path("out/bench/suite_speed.json"))
    args = parser.parse_args(argv)
    old = checkout(args.baseline, Path("out/bench"))
    before_ids, after_ids = collected(old), collected(ROOT)
    before: list[SuiteRun] = []
    after: list[SuiteRun] = []
    for _ in range(args.repeat):
        before.append(run_suite(old, args.workers))
        after.append(run_suite(ROOT, args.workers))
    b = statistics.median(r.wall_s for r in before)
    a = statistics.median(r.wall_s for r in after)
    missing = sorted(before_ids - after_ids)
    title = f"suite (not e2e, {args.workers} workers)"
    print(f"{title:30s} {'collected':>9s} {'passed':>7s} {'wall s':>8s}")
    print(f"{'before (' + args.baseline + ')':30s} {len(before_ids):9d} {before[-1].passed:7d} {b:8.1f}")
    print(f"{'after (this tree)':30s} {len(after_ids):9d} {after[-1].passed:7d} {a:8.1f}")
    verdict = "met" if b / a >= TARGET_SPEED_UP else "MISSED"
    print(f"speed-up {b / a:.2f}x (target >= {TARGET_SPEED_UP:g}x: {verdict})")
    failed = [r for r in before + after if r.exit_code != 0]
    for r in failed:
        print(f"a run exited {r.exit_code}:\n{r.tail}")
    print(f"tests of the baseline not in this tree ({len(missing)}):")
    for node in missing:
        print(f"  {node}")
    write_json(
        args.json,
        {
            "baseline": args.baseline,
            "workers": args.workers,
            "before": [asdict(r) for r in before],
            "after": [asdict(r) for r in after],
            "before_median_s": b,
            "after_median_s": a,
            "speed_up": b / a,
            "target_speed_up": TARGET_SPEED_UP,
            "collected_before": len(before_ids),
            "collected_after": len(after_ids),
            "missing_from_after": missing,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
