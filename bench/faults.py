"""Every fault, flown through in lockstep: when the vehicle said so, what it did, and whether it was safe.

``python -m bench.faults [--only KIND ...] [--seed N] [--jobs 2]``

Each case is the shipped hover (take-off to 1.5 m, hover on vision in light turbulence) cut to
:data:`FLIGHT_S`, with one fault injected at :data:`INJECT_S` and a landing commanded at
:data:`LAND_S`. The outcome is judged against the simulator's truth (:mod:`ofnav.report.fault_outcome`):
the first STATUSTEXT that names the fault (and the ground's first camera notice), the modes the
vehicle went through, the height kept while it flew on, the tilt, and the touchdown. Prints a table
and writes ``out/bench/faults.json``; exits 1 when a case is unsafe or its fault goes unsaid.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from bench.side_by_side import write_json
from ofnav.flight import Flight
from ofnav.report.fault_outcome import FaultOutcome, fault_outcome
from ofnav.scenarios.spec import Command, Fault, Scenario, load_scenario
from protocol.runtime.operator_requests import Land

INJECT_S = 30.0
LAND_S = 55.0
FLIGHT_S = 75.0


@dataclass(frozen=True)
class FaultCase:
    """One fault to fly through, and the words (a regular expression) the vehicle says it in."""

    name: str
    fault: Fault
    says: str


def _case(
    name: str,
    kind: str,
    says: str,
    duration_s: float | None = None,
    magnitude: float | None = None,
    sensor: int | None = None,
) -> FaultCase:
    fault = Fault(INJECT_S, kind, duration_s=duration_s, magnitude=magnitude, sensor=sensor)
    return FaultCase(name, fault, says)


CASES: tuple[FaultCase, ...] = (
    _case("radio_cut", "radio_cut", r"link lost"),
    _case("imu_spike", "imu_spike", r"IMU 0"),
    _case("imu_saturation", "imu_saturation", r"IMU 0", duration_s=5.0),
    _case("imu_freeze", "imu_freeze", r"IMU 0", duration_s=5.0),
    _case("imu_dropout_short", "imu_dropout", r"IMU 0", duration_s=0.06),
    _case("imu_dropout", "imu_dropout", r"IMU 0", duration_s=5.0),
    _case("imu_backup_freeze", "imu_freeze", r"IMU 1", duration_s=5.0, sensor=1),
    _case("baro_step", "baro_step", r"baro"),
    _case("baro_drift", "baro_drift", r"baro", duration_s=20.0),
    _case("camera_cover", "camera_cover", r"estimate lost"),
    _case("camera_freeze", "camera_freeze", r"estimate lost", duration_s=3.0),
    _case("camera_black", "camera_black", r"estimate lost", duration_s=3.0),
    _case("camera_white", "camera_white", r"estimate lost", duration_s=3.0),
    _case("camera_duplicate", "camera_duplicate", r"estimate lost", duration_s=5.0),
    _case("camera_reorder", "camera_reorder", r"estimate lost", duration_s=5.0),
    _case("camera_corrupt", "camera_corrupt", r"estimate lost", duration_s=5.0),
    _case("camera_delay", "camera_delay", r"estimate lost", duration_s=5.0),
    _case("cpu_starve_30ms", "cpu_starve", r"control loop", duration_s=5.0, magnitude=30.0),
    _case("cpu_starve_100ms", "cpu_starve", r"control loop", duration_s=5.0, magnitude=100.0),
    _case("ground_restart_2s", "ground_restart", r"estimate lost|link", duration_s=2.0),
    _case("ground_restart_10s", "ground_restart", r"link lost", duration_s=10.0),
)


def fault_scenario(case: FaultCase, seed: int) -> Scenario:
    """The hover cut to :data:`FLIGHT_S` with ``case``'s fault and a landing at :data:`LAND_S`."""
    base = load_scenario("hover").with_seed(seed).with_duration(FLIGHT_S)
    land = Command(at_s=LAND_S, command=Land())
    return dataclasses.replace(
        base,
        name=f"hover_{case.name}",
        commands=(*base.commands, land),
        faults=(case.fault,),
        phases=(),
        checks=(),
    )


@dataclass(frozen=True)
class CaseResult:
    """A case's outcome, and the ground's first camera notice after the fault (time [s], text)."""

    outcome: FaultOutcome
    ground_said_s: float | None
    ground_text: str | None

    @property
    def said(self) -> bool:
        return self.outcome.detected_s is not None or self.ground_said_s is not None


def fly(case: FaultCase, seed: int) -> CaseResult:
    flight = Flight(fault_scenario(case, seed), None, plots=False)
    result = flight.run()
    until = None if case.fault.duration_s is None else INJECT_S + case.fault.duration_s
    outcome = fault_outcome(
        result.record, result.metrics, case.fault.kind, INJECT_S, case.says, until_s=until
    )
    notices = [(t / 1e6, text) for t, text in flight.ground.camera_notices if t / 1e6 >= INJECT_S]
    ground_s, ground_text = notices[0] if notices else (None, None)
    return CaseResult(outcome, ground_s, ground_text)


def _after(t_s: float | None) -> str:
    return "-" if t_s is None else f"{t_s - INJECT_S:.2f}"


def _row(case: FaultCase, result: CaseResult) -> str:
    outcome = result.outcome
    delay = _after(outcome.detected_s)
    ground = _after(result.ground_said_s)
    touchdown = "-" if math.isnan(outcome.touchdown_mps) else f"{outcome.touchdown_mps:.2f}"
    modes = " > ".join(outcome.modes_after) or "(kept)"
    verdict = "safe" if outcome.safe else "UNSAFE"
    said = outcome.text or "-"
    if result.ground_text is not None:
        said += f" | ground: {result.ground_text}"
    return (
        f"{case.name:20} {delay:>7} {ground:>7} {outcome.max_height_error_m:7.2f} "
        f"{outcome.max_tilt_deg:5.1f} {touchdown:>6} {verdict:7} {modes[:40]:40} {said}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="case names (default: all)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("out/bench/faults.json"))
    args = parser.parse_args(argv)
    cases = [c for c in CASES if not args.only or c.name in args.only]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(fly, cases, [args.seed] * len(cases)))
    print(
        f"{'fault':20} {'vehicle':>7} {'ground':>7} {'dh [m]':>7} {'tilt':>5} {'td m/s':>6} {'outcome':7} "
        f"{'modes after the fault':40} what was said"
    )
    print(f"{'':20} {'said after [s]':>15}")
    for case, result in zip(cases, results, strict=True):
        print(_row(case, result))
    write_json(
        args.out,
        {
            "seed": args.seed,
            "inject_s": INJECT_S,
            "cases": [
                {
                    "name": c.name,
                    "fault": c.fault.request().to_json(),
                    **dataclasses.asdict(r.outcome),
                    "ground_said_s": r.ground_said_s,
                    "ground_text": r.ground_text,
                }
                for c, r in zip(cases, results, strict=True)
            ],
        },
    )
    bad = [c.name for c, r in zip(cases, results, strict=True) if not r.outcome.safe or not r.said]
    if bad:
        print(f"unsafe or unsaid: {', '.join(bad)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
