"""What a soak flies: its length, the planned link cuts and ground restarts, and its targets.

Cuts alternate: a *short* cut (``short_cut_s``, under the 5 s link-loss timeout) the vehicle must ride
through with no failsafe, then a *long* one (kept until the vehicle has landed) whose EMERGENCY_LAND
must come 5.0 +- 0.1 s after the last valid uplink; after a long cut the operator restores the link,
re-arms and takes off again. The ground is restarted in flight every ``ground_restart_period_s``.

The RSS target: a process's resident memory grows less than ``rss_growth_bound_mb`` within a run after
its first ``warmup_s`` (10 MB over the 55 minutes after the first 5 of the hour's run). Shorter soaks
scale the bound with the time it is measured over, down to a floor (:data:`RSS_FLOOR_MB`): in its first
minutes a process still settles (a new ground's RSS rises by about 2.5 MB in its second and third
minute) and the allocator moves in steps (a new arena, a grown buffer), which are not a leak."""

from __future__ import annotations

import enum
from dataclasses import dataclass

#: The hour's RSS bound and the time it is measured over [MB, s].
RSS_BOUND_MB = 10.0
RSS_BOUND_OVER_S = 55 * 60.0
#: The least bound a shorter soak is given [MB].
RSS_FLOOR_MB = 5.0
LINK_LOSS_TIMEOUT_S = 5.0
#: A long cut's EMERGENCY_LAND within this of the timeout [s].
FAILSAFE_TOLERANCE_S = 0.1


class Action(enum.Enum):
    SHORT_CUT = "short cut"
    LONG_CUT = "long cut"
    GROUND_RESTART = "ground restart"


@dataclass(frozen=True)
class Planned:
    """One planned action, due ``at_s`` after the soak's start (done when the operator gets there)."""

    at_s: float
    action: Action


@dataclass(frozen=True)
class SoakPlan:
    """A soak's schedule and targets (see the module docstring).

    Attributes:
        duration_s: from the take-off to the landing command [s].
        warmup_s: a run's first seconds, not counted in its RSS growth [s].
        sample_period_s: between two samples of every process [s].
        actions: the planned cuts and restarts, in time order.
        short_cut_s: how long a short cut lasts [s].
        height_m: the take-off height [m].
        rss_growth_bound_mb: the RSS target per process and run [MB].
    """

    duration_s: float
    warmup_s: float
    sample_period_s: float
    actions: tuple[Planned, ...]
    short_cut_s: float = 3.0
    height_m: float = 1.5
    rss_growth_bound_mb: float = RSS_BOUND_MB

    def __post_init__(self) -> None:
        if self.duration_s <= self.warmup_s:
            raise ValueError(f"duration_s ({self.duration_s}) must exceed warmup_s ({self.warmup_s})")
        if not 0 < self.short_cut_s < LINK_LOSS_TIMEOUT_S - 1.0:
            raise ValueError(
                f"short_cut_s must be in (0, {LINK_LOSS_TIMEOUT_S - 1.0}) s, got {self.short_cut_s}"
            )
        times = [p.at_s for p in self.actions]
        if times != sorted(times) or any(not 0 < t < self.duration_s for t in times):
            raise ValueError("actions must be in time order, within the soak")

    @classmethod
    def for_minutes(
        cls, minutes: float, cut_period_s: float = 240.0, ground_restart_period_s: float = 600.0
    ) -> SoakPlan:
        """The soak of ``minutes``: a cut every ``cut_period_s`` from 3 minutes on (short, long, short,
        ...), a ground restart every ``ground_restart_period_s``, 5 minutes of warm-up, the RSS bound
        scaled to the time after it (:func:`scaled_rss_bound_mb`)."""
        duration_s = minutes * 60.0
        warmup_s = min(300.0, duration_s / 3.0)
        actions = []
        t, long = 180.0, False
        while t < duration_s - 60.0:
            actions.append(Planned(t, Action.LONG_CUT if long else Action.SHORT_CUT))
            t, long = t + cut_period_s, not long
        t = ground_restart_period_s
        while t < duration_s - 60.0:
            actions.append(Planned(t, Action.GROUND_RESTART))
            t += ground_restart_period_s
        return cls(
            duration_s=duration_s,
            warmup_s=warmup_s,
            sample_period_s=10.0,
            actions=tuple(sorted(actions, key=lambda p: p.at_s)),
            rss_growth_bound_mb=scaled_rss_bound_mb(duration_s - warmup_s),
        )

    @classmethod
    def short(cls) -> SoakPlan:
        """The two minutes of ``make test``: a long cut (and the take-off after it), a ground restart,
        a short cut, the landing; samples every 5 s, 30 s of warm-up."""
        duration_s, warmup_s = 105.0, 30.0
        return cls(
            duration_s=duration_s,
            warmup_s=warmup_s,
            sample_period_s=5.0,
            actions=(
                Planned(15.0, Action.LONG_CUT),
                Planned(55.0, Action.GROUND_RESTART),
                Planned(75.0, Action.SHORT_CUT),
            ),
            rss_growth_bound_mb=scaled_rss_bound_mb(duration_s - warmup_s),
        )


def scaled_rss_bound_mb(measured_s: float) -> float:
    """The RSS bound for growth measured over ``measured_s``: the hour's 10 MB per 55 minutes, pro rata,
    at least :data:`RSS_FLOOR_MB` [MB]."""
    return round(max(RSS_FLOOR_MB, RSS_BOUND_MB * measured_s / RSS_BOUND_OVER_S), 2)
