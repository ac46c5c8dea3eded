"""A scenario's checks: bounds on its flight's metrics that say whether the flight did what it must.

A scenario file lists them as ``[[checks]]``::

    [[checks]]
    metric = "phases.hover_200s.max_horizontal_drift_m"   # a number of metrics.json, by dotted path
    max = 0.4                                              # and/or min = ...
    why = "the paper's hover holds within a few decimetres"

    [[checks]]
    mode = "EMERGENCY_LAND"                                # a flight mode (metrics.json's modes)
    entered = false                                        # the flight must (not) enter it
                                                           # (entered = true: earliest_s / latest_s
                                                           # bound when it first does)

``ofnav run`` prints each check's verdict and exits 1 when one fails; a seed sweep lists the seeds
that failed one. A metric the flight did not produce (a phase not reached, a figure that is null)
fails its check: what was not measured did not pass.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from ofnav.report.json_form import JsonValue


@dataclass(frozen=True)
class Check:
    """``minimum <= metric <= maximum`` (either bound may be absent, not both).

    Attributes:
        metric: the dotted path of a number in metrics.json (``landing.touchdown_vertical_speed_mps``).
        minimum, maximum: the bounds, in the metric's own unit.
        why: what the bound stands for (shown with a failure).
    """

    metric: str
    minimum: float | None = None
    maximum: float | None = None
    why: str = ""

    def __post_init__(self) -> None:
        if self.minimum is None and self.maximum is None:
            raise ValueError(f"check of {self.metric}: needs a min or a max")
        if self.minimum is not None and self.maximum is not None and self.minimum > self.maximum:
            raise ValueError(f"check of {self.metric}: min {self.minimum} is above max {self.maximum}")

    def bound_text(self) -> str:
        """The bound as a reader writes it: ``<= 0.4``, ``>= 0.8`` or ``in [0.1, 0.3]``."""
        if self.minimum is not None and self.maximum is not None:
            return f"in [{self.minimum:g}, {self.maximum:g}]"
        if self.maximum is not None:
            return f"<= {self.maximum:g}"
        return f">= {self.minimum:g}"


@dataclass(frozen=True)
class ModeCheck:
    """The flight enters flight mode ``mode`` (``entered``; when earliest_s / latest_s are given [s of
    flight time], its first entry at or after earliest_s is by latest_s), or never does (not
    ``entered``)."""

    mode: str
    entered: bool
    why: str = ""
    earliest_s: float | None = None
    latest_s: float | None = None

    def __post_init__(self) -> None:
        if not self.entered and (self.earliest_s is not None or self.latest_s is not None):
            raise ValueError(f"check of mode {self.mode}: a time bound needs entered = true")

    def expected_text(self) -> str:
        if not self.entered:
            return "must not be entered"
        if self.earliest_s is not None and self.latest_s is not None:
            return f"must be entered within [{self.earliest_s:g}, {self.latest_s:g}] s"
        if self.earliest_s is not None:
            return f"must be entered after {self.earliest_s:g} s"
        if self.latest_s is not None:
            return f"must be entered by {self.latest_s:g} s"
        return "must be entered"

    def passes(self, entered_s: float | None) -> bool:
        if entered_s is None:
            return not self.entered
        return (
            self.entered
            and (self.earliest_s is None or entered_s >= self.earliest_s)
            and (self.latest_s is None or entered_s <= self.latest_s)
        )


@dataclass(frozen=True)
class CheckResult:
    """One check's verdict on one flight.

    Attributes:
        value: the metric's value (None when the flight did not produce it); for a mode check, the
            time the mode was first entered [s] (None: never).
        passed: the value is there, finite and within the bounds; for a mode check, the mode was
            entered or not as the check says.
    """

    check: Check | ModeCheck
    value: float | None
    passed: bool

    def line(self) -> str:
        """``ok   phases.hover_200s.max_horizontal_drift_m = 0.212 (<= 0.4)`` and the like."""
        c = self.check
        verdict = "ok  " if self.passed else "FAIL"
        why = f": {c.why}" if c.why and not self.passed else ""
        if isinstance(c, ModeCheck):
            seen = "not entered" if self.value is None else f"entered at {self.value:g} s"
            return f"{verdict} mode {c.mode} {seen} ({c.expected_text()}){why}"
        shown = "not measured" if self.value is None else f"{self.value:.4g}"
        return f"{verdict} {c.metric} = {shown} ({c.bound_text()}){why}"


def metric_at(metrics: JsonValue, path: str) -> float | None:
    """The number at dotted ``path`` in a metrics.json tree, or None when it is absent or not a number.

    A number in the path indexes a list (``camera_cover.covers.0.blind_drift_m``); a key may hold dots
    itself (the phase ``velocity_0.3``: ``phases.velocity_0.3.velocity_rmse_mps``).
    """
    found = _walk(metrics, path.split("."))
    if isinstance(found, bool) or not isinstance(found, int | float):
        return None
    return float(found)


def _walk(node: JsonValue, parts: list[str]) -> JsonValue:
    if not parts:
        return node
    if isinstance(node, list):
        index = parts[0]
        return _walk(node[int(index)], parts[1:]) if index.isdigit() and int(index) < len(node) else None
    if not isinstance(node, dict):
        return None
    for n in range(1, len(parts) + 1):
        key = ".".join(parts[:n])
        if key in node:
            found = _walk(node[key], parts[n:])
            if found is not None:
                return found
    return None


def first_entered_s(metrics: Mapping[str, JsonValue], mode: str, after_s: float = -math.inf) -> float | None:
    """When the flight first entered ``mode`` at or after ``after_s`` [s] (metrics.json's ``modes``:
    [time, name] pairs)."""
    modes = metrics.get("modes")
    for entry in modes if isinstance(modes, list) else []:
        if not (isinstance(entry, list) and len(entry) == 2 and isinstance(entry[0], int | float)):
            continue
        if entry[1] == mode and entry[0] >= after_s:
            return float(entry[0])
    return None


def evaluate(checks: Iterable[Check | ModeCheck], metrics: Mapping[str, JsonValue]) -> list[CheckResult]:
    """Every check's verdict on a flight's metrics (``FlightMetrics.to_json()``)."""
    tree: JsonValue = dict(metrics)
    results = []
    for check in checks:
        if isinstance(check, ModeCheck):
            earliest = check.earliest_s if check.earliest_s is not None else -math.inf
            entered_s = first_entered_s(metrics, check.mode, earliest)
            results.append(CheckResult(check, entered_s, check.passes(entered_s)))
            continue
        value = metric_at(tree, check.metric)
        passed = (
            value is not None
            and math.isfinite(value)
            and (check.minimum is None or value >= check.minimum)
            and (check.maximum is None or value <= check.maximum)
        )
        results.append(CheckResult(check, value, passed))
    return results
