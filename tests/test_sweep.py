"""Seed sweeps (ofnav/sweep.py, ``ofnav run SCENARIO --seeds ... --jobs ...``): the seeds parsed, the
spread computed, and a real sweep in two processes giving each seed the flight ``ofnav run --seed``
gives it, with its summary files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ofnav.cli.run import run_scenario, run_sweep
from ofnav.flight import Flight
from ofnav.report.json_form import JsonValue
from ofnav.scenarios.spec import load_scenario
from ofnav.sweep import SeedRun, numeric_leaves, parse_seeds, summarise, sweep, table

#: Figures that measure the machine, not the flight.
MACHINE = {"wall_time_s", "real_time_factor"}


def test_seeds_are_ranges_and_lists_each_once() -> None:
    assert parse_seeds("1-5") == [1, 2, 3, 4, 5]
    assert parse_seeds("7") == [7]
    assert parse_seeds("1,4,7-9, 4") == [1, 4, 7, 8, 9]


@pytest.mark.parametrize("text", ["", "a", "1-", "5-3", "1,,2", "-2"])
def test_a_bad_seed_list_says_what_is_wrong(text: str) -> None:
    with pytest.raises(ValueError, match="--seeds"):
        parse_seeds(text)


def test_numeric_leaves_name_every_number_by_its_path() -> None:
    tree: JsonValue = {
        "a": 1,
        "b": {"c": 2.5, "d": None, "e": [1, 2], "f": True, "g": float("nan")},
        "h": {"covers": [{"x": 1.5}, {"x": 2.5, "y": None}]},
    }
    assert numeric_leaves(tree) == {"a": 1.0, "b.c": 2.5, "h.covers.0.x": 1.5, "h.covers.1.x": 2.5}


def test_the_summary_gives_each_metric_s_spread_and_both_ends_and_the_failed_seeds() -> None:
    runs = [
        SeedRun(1, "s1", {"x": 1.0, "y": 5.0}, "", 1.0),
        SeedRun(2, "s2", {"x": 3.0}, "", 1.0),
        SeedRun(3, "s3", {}, "RuntimeError: boom", 1.0),
        SeedRun(4, "s4", {"x": 2.0, "y": 7.0}, "", 1.0),
    ]
    summary = summarise("demo", runs)
    x = summary.metrics["x"]
    assert (x.seeds, x.mean, x.lowest, x.lowest_seed, x.highest, x.highest_seed) == (3, 2.0, 1.0, 1, 3.0, 2)
    assert x.std == pytest.approx(1.0)
    assert summary.metrics["y"].seeds == 2 and summary.metrics["y"].mean == 6.0
    assert summary.failed == {3: "RuntimeError: boom"}


def test_a_sweep_in_two_processes_flies_each_seed_as_a_single_run_does(tmp_path: Path) -> None:
    seeds = [2, 5]
    summary = sweep("hover", seeds, tmp_path, jobs=2, duration_s=8.0, camera=False)
    assert summary.failed == {} and [r.seed for r in summary.runs] == seeds
    for name in ("summary.json", "summary.txt", "per_seed.png"):
        assert (tmp_path / name).stat().st_size > 0
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["seeds"] == seeds and set(written["metrics"]) == set(summary.metrics)
    for run in summary.runs:
        assert (tmp_path / f"seed{run.seed}" / "metrics.json").exists()
        alone = Flight(
            load_scenario("hover").with_seed(run.seed).with_duration(8.0), None, camera_enabled=False
        ).run()
        expected = numeric_leaves(alone.metrics.to_json())
        assert {k: v for k, v in run.figures.items() if k not in MACHINE} == {
            k: v for k, v in expected.items() if k not in MACHINE
        }
    # The seeds differ: the sweep is not one flight copied.
    assert summary.metrics["estimate_vs_truth.height_rmse_m"].std > 0


def test_a_seed_that_fails_is_reported_with_its_reason_and_the_others_summarised(tmp_path: Path) -> None:
    # The workers load the scenario themselves: one they cannot load fails every seed, each saying why.
    summary = sweep("no_such_scenario", [1, 2], tmp_path, jobs=2)
    assert set(summary.failed) == {1, 2}
    assert all("no_such_scenario" in reason for reason in summary.failed.values())
    assert summary.metrics == {}
    assert "2 seeds, 2 failed to fly" in (tmp_path / "summary.txt").read_text()
    assert json.loads((tmp_path / "summary.json").read_text())["failed"].keys() == {"1", "2"}


def test_a_bad_seed_list_or_scenario_is_refused_before_flying(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_sweep("hover", "3-1", 2, tmp_path, None, False) == 2
    assert "goes down" in capsys.readouterr().err
    assert run_sweep("no_such_scenario", "1-2", 2, tmp_path, None, False) == 2
    assert run_sweep("hover", "1-2", 0, tmp_path, None, False) == 2
    assert "--jobs" in capsys.readouterr().err
    assert not (tmp_path / "summary.json").exists()


def test_the_seeds_that_failed_a_check_are_listed_with_the_verdicts() -> None:
    failing = "FAIL landing.touchdown_vertical_speed_mps = 0.7 (<= 0.5)"
    runs = [SeedRun(1, "s1", {"x": 1.0}, "", 1.0), SeedRun(2, "s2", {"x": 2.0}, "", 1.0, [failing])]
    summary = summarise("demo", runs)
    assert summary.failed == {} and summary.failed_checks == {2: [failing]}
    lines = table(summary)
    assert lines[0] == "demo: 2 seeds, 0 failed to fly, 1 failed a check"
    assert lines[-1] == f"seed 2 check {failing}"


def test_ofnav_run_prints_the_checks_and_fails_on_a_failed_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        'name = "short"\nduration_s = 3.0\nestimator = "truth"\n[camera]\nenabled = false\n'
        '[[commands]]\nat_s = 0.5\ndo = "arm"\n'
        '[[checks]]\nmode = "IDLE"\nentered = true\nlatest_s = 1.0\n'
        '[[checks]]\nmode = "TAKEOFF"\nentered = true\nwhy = "it never took off"\n'
    )
    assert run_scenario(str(scenario), None, tmp_path / "out") == 1
    out = capsys.readouterr().out
    assert "checks (1 of 2 passed):" in out
    assert "ok   mode IDLE entered at 0.5" in out
    assert "FAIL mode TAKEOFF not entered (must be entered): it never took off" in out
