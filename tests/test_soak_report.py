"""The soak's plan and figures from samples (bench.soak_plan, bench.soak_report): the hour's schedule,
the RSS bound's scaling, growth measured within a run after its warm-up (a restarted process's new run
not counted as growth), CPU over the runs, and the verdict on each target."""

from __future__ import annotations

import pytest

from bench.soak_operator import ActionOutcome, OperatorLog
from bench.soak_plan import Action, Planned, SoakPlan, scaled_rss_bound_mb
from bench.soak_report import Unplanned, process_row, table, verdict
from bench.soak_sampler import Sample


def sample(t_s: float, rss_mb: float, run: int = 0, cpu_s: float = 0.0, log_mb: float = 0.0) -> Sample:
    return Sample(t_s, "ground", run, 100 + run, rss_mb, cpu_s, 30, 12, log_mb, 4, 4, 0)


def test_the_hour_cuts_every_4_minutes_alternately_short_and_long_and_restarts_the_ground_every_10() -> None:
    plan = SoakPlan.for_minutes(60)
    cuts = [p for p in plan.actions if p.action is not Action.GROUND_RESTART]
    assert [p.at_s for p in cuts] == [180.0 + 240.0 * i for i in range(14)]
    assert [p.action for p in cuts[:4]] == [Action.SHORT_CUT, Action.LONG_CUT] * 2
    restarts = [p.at_s for p in plan.actions if p.action is Action.GROUND_RESTART]
    assert restarts == [600.0, 1200.0, 1800.0, 2400.0, 3000.0]
    assert plan.warmup_s == 300.0 and plan.rss_growth_bound_mb == 10.0


def test_the_rss_bound_is_pro_rata_of_the_time_measured_with_a_floor() -> None:
    assert scaled_rss_bound_mb(55 * 60.0) == 10.0
    assert scaled_rss_bound_mb(110 * 60.0) == 20.0
    assert scaled_rss_bound_mb(90.0) == 5.0


def test_a_plan_out_of_order_or_past_its_end_is_refused() -> None:
    with pytest.raises(ValueError, match="time order"):
        SoakPlan(100.0, 10.0, 5.0, (Planned(50.0, Action.LONG_CUT), Planned(20.0, Action.SHORT_CUT)))
    with pytest.raises(ValueError, match="time order"):
        SoakPlan(100.0, 10.0, 5.0, (Planned(150.0, Action.LONG_CUT),))
    with pytest.raises(ValueError, match="short_cut_s"):
        SoakPlan(100.0, 10.0, 5.0, (), short_cut_s=4.5)


def test_growth_is_within_a_run_after_its_warm_up_and_cpu_over_the_runs() -> None:
    samples = [
        sample(0.0, 50.0, cpu_s=1.0),
        sample(10.0, 80.0, cpu_s=2.0),  # the warm-up's growth is not counted
        sample(20.0, 81.0, cpu_s=3.0, log_mb=1.0),
        sample(30.0, 83.5, cpu_s=4.0, log_mb=2.0),
        # Restarted: smaller, not negative growth; sampled before it started its files afresh.
        sample(40.0, 40.0, run=1, cpu_s=1.0, log_mb=2.5),
        sample(50.0, 70.0, run=1, cpu_s=1.5, log_mb=0.5),
        sample(60.0, 70.5, run=1, cpu_s=2.0, log_mb=1.0),
    ]
    row = process_row("ground", samples, warmup_s=10.0)
    assert row.runs == 2
    assert row.rss_warm_mb == 80.0 and row.rss_end_mb == 70.5
    assert row.rss_growth_mb == 3.5  # run 0: 80 -> 83.5; run 1: 70 -> 70.5
    assert row.rss_peak_mb == 3.5
    assert row.cpu_pct == pytest.approx(100.0 * (3.0 + 1.0) / (30.0 + 20.0))
    # 2 MB in run 0's 30 s, 1 MB in run 1's 20 s (its files started afresh).
    assert row.log_mb_per_h == pytest.approx(3.0 / 50.0 * 3600.0, abs=0.1)
    assert row.missed_deadlines == 0


def test_the_verdict_names_each_missed_target() -> None:
    plan = SoakPlan(100.0, 10.0, 5.0, (Planned(50.0, Action.LONG_CUT),), rss_growth_bound_mb=3.0)
    row = process_row("ground", [sample(0.0, 50.0), sample(20.0, 50.0), sample(90.0, 54.0)], 10.0)
    late = ActionOutcome(50.0, 51.0, Action.LONG_CUT, False, 5.15)
    log = OperatorLog(outcomes=[late])
    failsafe = Unplanned("failsafe", "onboard", 70.0, "uplink lost")
    result = verdict(plan, [row], log, [failsafe])
    assert not result.met
    assert not result.rss_growth and not result.planned_cuts and not result.no_unplanned_failsafe
    assert result.no_unplanned_restart and result.plan_flown
    text = table(plan, [row], log, [failsafe])
    assert "5.150" in text and "failsafe of onboard at 70.0 s" in text

    good_log = OperatorLog(outcomes=[ActionOutcome(50.0, 50.0, Action.LONG_CUT, True, 5.01)])
    # Memory held for a while and given back: a peak, not growth.
    steady = process_row(
        "ground", [sample(0.0, 50.0), sample(20.0, 50.0), sample(50.0, 62.0), sample(90.0, 51.0)], 10.0
    )
    assert steady.rss_peak_mb == 12.0 and steady.rss_growth_mb == 1.0
    assert verdict(plan, [steady], good_log, []).met
    # A run too short to be measured after its warm-up does not pass.
    unmeasured = process_row("ground", [sample(0.0, 50.0), sample(90.0, 51.0)], 10.0)
    assert unmeasured.rss_growth_mb is None
    assert not verdict(plan, [unmeasured], good_log, []).rss_growth
