"""End to end: the soak's short version (:meth:`bench.soak_plan.SoakPlan.short`, the code of
``python -m bench.soak``): take-off, a radio cut kept until the failsafe has landed the vehicle and the
take-off after it, a ground restart in flight, a 3 s cut ridden through, a landing, every process
sampled every 5 s. The targets of the hour, scaled: the RSS bound pro rata of the time measured after
the warm-up (10 MB per 55 minutes, at least 5 MB: :func:`bench.soak_plan.scaled_rss_bound_mb`); the
others as they are (no unplanned failsafe, the long cut's failsafe 5.0 +- 0.1 s after the last uplink,
no restart but the planned one)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.soak import run_soak
from bench.soak_plan import FAILSAFE_TOLERANCE_S, LINK_LOSS_TIMEOUT_S, Action, SoakPlan
from bench.soak_report import plot
from tests.e2e_figures import record

pytestmark = pytest.mark.e2e

PROCESSES = {"sim", "linkemu", "onboard", "ground"}


def test_short_soak_meets_the_soak_s_targets(tmp_path: Path) -> None:
    plan = SoakPlan.short()
    result = run_soak(plan, tmp_path / "run")
    print(result.text())
    plot(tmp_path / "soak.png", result.samples, result.log, result.start_mono_ns)
    record("soak_short", **{k: v for k, v in result.to_json().items() if k != "samples"})

    assert result.log.aborted is None, result.log.aborted
    assert [o.action for o in result.log.outcomes] == [p.action for p in plan.actions]
    for outcome in result.log.outcomes:
        assert outcome.ok, outcome
    (long_cut,) = [o for o in result.log.outcomes if o.action is Action.LONG_CUT]
    assert long_cut.failsafe_after_last_uplink_s is not None
    assert abs(long_cut.failsafe_after_last_uplink_s - LINK_LOSS_TIMEOUT_S) <= FAILSAFE_TOLERANCE_S
    assert result.unplanned == []
    # Every process sampled throughout (one sample a period, the restarted ground's gap aside).
    assert {r.process for r in result.rows} == PROCESSES
    expected = plan.duration_s / plan.sample_period_s
    for name in PROCESSES:
        assert len([s for s in result.samples if s.process == name]) >= 0.8 * expected, name
    runs = {r.process: r.runs for r in result.rows}
    assert runs == {"sim": 1, "linkemu": 1, "onboard": 1, "ground": 2}
    for row in result.rows:
        assert row.rss_growth_mb is not None and row.rss_growth_mb < plan.rss_growth_bound_mb, row
        assert row.sessions_end is not None and row.sessions_end > 0, row
    assert result.verdict.met, result.verdict
