"""Every decoder and parser of external input given N hostile inputs each (default 100,000).

The decoders and their inputs are :mod:`bench.fuzz_targets`' (the generators
:mod:`bench.fuzz_strategies`'), the same that ``tests/test_fuzz_decoders.py`` runs a few hundred of
through Hypothesis. Here input ``i`` of a decoder is its generator seeded with ``i``: the same inputs
every run, and a failure is reproduced from its number. For each decoder the table says how many
inputs it accepted, how many it refused with its own error (or counted and dropped), how many raised
anything else or broke a promise (a drop not counted, a result that does not hold: "unhandled"), how
much the process's RSS grew from the end of the first tenth of the inputs to the end (with
``--trace-memory``, also the memory ofnav's own code holds: tracemalloc, allocations made in
protocol/, ground/, onboard/ and ofnav/; slower), what the decoder keeps between inputs against its
bound, and the inputs per second (wall clock).

Prints the table and the first input of each kind of failure, writes JSON (``--json``, default
out/bench/fuzz.json), and exits 1 when any input went unhandled. OpenCV and libpng print their own
complaints about the corrupt images of the frames file on stderr.

Usage: ``python -m bench.fuzz [--inputs 100000] [--only NAME[,NAME...]] [--trace-memory]``.
"""

from __future__ import annotations

import argparse
import platform
import random
import sys
import tempfile
import time
import traceback
import tracemalloc
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, given, settings

from bench.fuzz_strategies import strategy
from bench.fuzz_targets import TARGET_NAMES, BrokenContractError, Target, make_targets
from bench.side_by_side import write_json

ROOT = Path(__file__).resolve().parents[1]
#: Where the allocations tracemalloc counts are made: ofnav's own packages.
OWN_CODE = [
    tracemalloc.Filter(True, str(ROOT / package / "*"))
    for package in ("protocol", "ground", "onboard", "ofnav")
]
#: Kinds of failure kept per decoder, each with its first input.
KEPT_FAILURES = 10


@dataclass
class FuzzResult:
    """What one decoder made of its inputs (module docstring)."""

    name: str
    entry: str
    inputs: int = 0
    valid: int = 0
    rejected: int = 0
    unhandled: int = 0
    seconds: float = 0.0
    traced_growth_bytes: int | None = None
    rss_growth_bytes: int | None = None
    state: int = 0
    state_bound: int = 0
    #: The first input of each kind of failure (its exception and where it was raised), and how many
    #: inputs failed so.
    failures: list[str] = field(default_factory=list)
    failure_kinds: dict[str, int] = field(default_factory=dict)

    @property
    def inputs_per_s(self) -> float:
        return self.inputs / self.seconds if self.seconds > 0 else 0.0


def _rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * 4096


def _traced_bytes() -> int:
    snapshot = tracemalloc.take_snapshot().filter_traces(OWN_CODE)
    return sum(stat.size for stat in snapshot.statistics("filename"))


def _one(target: Target, value: Any, result: FuzzResult, raise_errors: bool) -> None:
    """``value`` through ``target``, counted in ``result``."""
    result.inputs += 1
    try:
        accepted = target.run(value)
    except Exception as error:  # anything but the decoder's own refusal: what the fuzzing looks for
        if raise_errors:
            raise
        result.unhandled += 1
        kind = "broken contract" if isinstance(error, BrokenContractError) else "unhandled"
        where = traceback.extract_tb(error.__traceback__)[-1]
        signature = f"{kind}: {type(error).__name__} at {where.filename}:{where.lineno}"
        result.failure_kinds[signature] = result.failure_kinds.get(signature, 0) + 1
        if result.failure_kinds[signature] == 1 and len(result.failures) < KEPT_FAILURES:
            result.failures.append(
                f"input {result.inputs - 1}: {signature}: {str(error)[:200]} on {repr(value)[:200]}"
            )
        return
    if accepted:
        result.valid += 1
    else:
        result.rejected += 1


def _finish(target: Target, result: FuzzResult) -> FuzzResult:
    result.state, result.state_bound = target.state_size()
    if result.state > result.state_bound:
        result.unhandled += 1
        result.failures.append(
            f"broken contract: keeps {result.state} between inputs, bound {result.state_bound}"
        )
    return result


def run_fuzz(target: Target, inputs: int, *, trace_memory: bool = False) -> FuzzResult:
    """Inputs 0 to ``inputs`` - 1 of ``target`` (input i: its generator seeded with i), each failure
    counted and kept with its number; the memory measured after the first tenth and at the end (the
    RSS, and with ``trace_memory`` ofnav's traced allocations: tracemalloc must be on)."""
    result = FuzzResult(target.name, target.entry)
    warm_up = max(1, inputs // 10)
    baseline = (0, 0)
    start = time.perf_counter()
    for seed in range(inputs):
        _one(target, target.generate(random.Random(seed)), result, raise_errors=False)
        if seed + 1 == warm_up:
            baseline = (_traced_bytes() if trace_memory else 0, _rss_bytes())
    result.seconds = time.perf_counter() - start
    result.rss_growth_bytes = _rss_bytes() - baseline[1]
    if trace_memory:
        result.traced_growth_bytes = _traced_bytes() - baseline[0]
    return _finish(target, result)


def run_hypothesis(target: Target, inputs: int) -> FuzzResult:
    """``inputs`` inputs of ``target`` whose seeds Hypothesis picks (derandomised: the same every
    run); an unhandled exception or a broken promise is raised, with the seed that made it (for the
    tests)."""
    result = FuzzResult(target.name, target.entry)

    @settings(
        max_examples=inputs,
        deadline=None,
        database=None,
        derandomize=True,
        phases=(Phase.generate, Phase.shrink),
        suppress_health_check=list(HealthCheck),
        print_blob=False,
    )
    @given(strategy(target.generate))
    def one(value: Any) -> None:
        _one(target, value, result, raise_errors=True)

    start = time.perf_counter()
    one()
    result.seconds = time.perf_counter() - start
    return _finish(target, result)


def _kib(value: int | None) -> str:
    return "-" if value is None else f"{value / 1024:+.0f}"


def report(results: list[FuzzResult]) -> list[str]:
    lines = [
        f"{'decoder':22s} {'inputs':>8s} {'valid':>8s} {'rejected':>8s} {'unhandled':>9s} "
        f"{'traced KiB':>10s} {'RSS KiB':>8s} {'state':>13s} {'inputs/s':>9s}"
    ]
    for r in results:
        lines.append(
            f"{r.name:22s} {r.inputs:8d} {r.valid:8d} {r.rejected:8d} {r.unhandled:9d} "
            f"{_kib(r.traced_growth_bytes):>10s} {_kib(r.rss_growth_bytes):>8s} "
            f"{f'{r.state}/{r.state_bound}':>13s} {r.inputs_per_s:9.0f}"
        )
    for r in results:
        lines += [f"{r.name}: {failure}" for failure in r.failures]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--inputs", type=int, default=100_000, help="hostile inputs per decoder")
    parser.add_argument(
        "--only", default="", help=f"decoders, comma-separated, of: {', '.join(TARGET_NAMES)}"
    )
    parser.add_argument(
        "--trace-memory", action="store_true", help="also trace ofnav's allocations (tracemalloc; slower)"
    )
    parser.add_argument("--json", type=Path, default=Path("out/bench/fuzz.json"))
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n] or list(TARGET_NAMES)
    unknown = sorted(set(names) - set(TARGET_NAMES))
    if unknown:
        parser.error(f"no decoder {', '.join(unknown)}; known: {', '.join(TARGET_NAMES)}")
    results = []
    if args.trace_memory:
        tracemalloc.start()
    with tempfile.TemporaryDirectory(prefix="ofnav-fuzz-") as folder:
        targets = make_targets(Path(folder))
        for name in names:
            result = run_fuzz(targets[name], args.inputs, trace_memory=args.trace_memory)
            print(report([result])[1], flush=True)
            results.append(result)
    tracemalloc.stop()
    for line in report(results):
        print(line)
    write_json(
        args.json,
        {
            "inputs_per_decoder": args.inputs,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "decoders": [{**asdict(r), "inputs_per_s": r.inputs_per_s} for r in results],
        },
    )
    return 1 if any(r.unhandled for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
