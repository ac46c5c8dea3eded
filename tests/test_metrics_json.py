"""metrics.json from the typed metrics: the rules of its JSON form, and the same keys, nesting and JSON
types as it has always had.

The reference (tests/data/metrics_key_tree.json) is the key tree of the metrics.json the report wrote
for the two flights below before its metrics were dataclasses: keys and JSON types only, no values.
A list is kept as its distinct element shapes.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ofnav.cli.run import _summary
from ofnav.flight import Flight, FlightResult
from ofnav.report.json_form import ABSENT, rule, to_json
from ofnav.report.metrics import HoverPhase, PositionPhase, TrajectoryPhase, VelocityPhase
from ofnav.scenarios.spec import parse_scenario
from protocol.mavlink.codec import LinkStats

KEY_TREE = Path(__file__).parent / "data" / "metrics_key_tree.json"

EVERY_METRIC = """
name = "every_metric"
description = "Take-off, hover, velocity, position, a circle, the camera covered for 2 s, landing."
seed = 3
duration_s = 42.0
[wind]
steady_ned_mps = [0.3, 0.2, 0.0]
turbulence_sigma_mps = 0.1
[[commands]]
at_s = 1.0
do = "arm"
[[commands]]
at_s = 2.0
do = "takeoff"
height_m = 1.5
[[commands]]
at_s = 12.0
do = "velocity"
velocity_ne_mps = [0.3, 0.0]
[[commands]]
at_s = 17.0
do = "position"
position_ne_m = [1.5, 0.0]
height_m = 1.5
[[commands]]
at_s = 23.0
do = "trajectory"
shape = "circle"
centre_ne_m = [1.0, 0.0]
size_m = 0.5
speed_mps = 0.5
height_m = 1.5
[[commands]]
at_s = 35.0
do = "land"
[[faults]]
at_s = 30.0
kind = "camera_cover"
[[faults]]
at_s = 32.0
kind = "camera_uncover"
[[phases]]
name = "hover"
kind = "hover"
start_s = 8.0
end_s = 12.0
[[phases]]
name = "velocity"
kind = "velocity"
start_s = 12.0
end_s = 17.0
[[phases]]
name = "position"
kind = "position"
start_s = 17.0
end_s = 23.0
[[phases]]
name = "circle"
kind = "trajectory"
start_s = 23.0
end_s = 29.0
"""

# Armed on the ground, never flown: what the metrics say when there is nothing to measure.
NO_TAKEOFF = """
name = "no_takeoff"
duration_s = 6.0
[[commands]]
at_s = 1.0
do = "arm"
[[phases]]
name = "sitting"
kind = "hover"
start_s = 2.0
end_s = 5.0
"""


def key_tree(value: object) -> object:
    """``value`` (parsed JSON) with each leaf replaced by its JSON type, each list by its distinct
    element shapes."""
    if isinstance(value, dict):
        return {k: key_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        shapes: list[object] = []
        for item in value:
            shape = key_tree(item)
            if shape not in shapes:
                shapes.append(shape)
        return shapes
    names = {bool: "bool", int: "int", float: "float", str: "str", type(None): "null"}
    return names[type(value)]


#: Each flight's name: its result and the metrics.json it wrote.
Flown = dict[str, tuple[FlightResult, dict[str, Any]]]


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    """Both flights: the result and the metrics.json written."""
    out: Flown = {}
    for text in (EVERY_METRIC, NO_TAKEOFF):
        scenario = parse_scenario(text, "test")
        result = Flight(scenario, tmp_path_factory.mktemp(scenario.name), plots=False).run()
        assert result.out_dir is not None
        out[scenario.name] = (result, json.loads((result.out_dir / "metrics.json").read_text()))
    return out


@pytest.mark.parametrize("name", ["every_metric", "no_takeoff"])
def test_metrics_json_has_the_keys_nesting_and_types_it_always_had(flown: Flown, name: str) -> None:
    expected = json.loads(KEY_TREE.read_text())[name]
    assert key_tree(flown[name][1]) == expected


def test_the_file_holds_the_typed_figures_rounded(flown: Flown) -> None:
    result, written = flown["every_metric"]
    m = result.metrics
    hover = m.phase("hover", HoverPhase)
    assert hover.estimate is not None
    assert written["phases"]["hover"]["max_horizontal_drift_m"] == round(hover.max_horizontal_drift_m, 6)
    assert written["phases"]["hover"]["estimate"]["height_rmse_m"] == round(hover.estimate.height_rmse_m, 6)
    assert written["phases"]["velocity"]["velocity_rmse_mps"] == round(
        m.phase("velocity", VelocityPhase).velocity_rmse_mps, 6
    )
    assert (
        written["links"]["uplink_received_by_vehicle"]["dropped"]
        == m.run.links.uplink_received_by_vehicle.dropped
    )
    assert written["modes"] == [[round(t, 6), mode] for t, mode in m.modes]
    assert m.mode_names == [
        "DISARMED",
        "IDLE",
        "TAKEOFF",
        "HOVER",
        "VELOCITY",
        "POSITION",
        "LAND",
        "DISARMED",
    ]
    assert m.phase("position", PositionPhase).position_rmse_m < 0.2
    assert m.phase("circle", TrajectoryPhase).tracking_rmse_m is not None


def test_what_did_not_happen_stays_null_never_zero(flown: Flown) -> None:
    result, written = flown["no_takeoff"]
    m = result.metrics
    assert m.takeoff is None and written["takeoff"] == {}
    assert m.airborne_window_s is None and written["airborne_window_s"] is None
    assert m.landing.touchdowns == 0 and math.isnan(m.landing.touchdown_vertical_speed_mps)
    assert written["landing"]["touchdown_vertical_speed_mps"] is None
    assert written["landing"]["max_touchdown_vertical_speed_mps"] is None
    # Without a take-off there is no commanded height to measure the height against.
    sitting = m.phase("sitting", HoverPhase)
    assert sitting.height_rmse_m is None and "height_rmse_m" not in written["phases"]["sitting"]
    # The short cover of the other flight: no emergency landing, so no delay to it.
    result, written = flown["every_metric"]
    assert result.metrics.camera_cover is not None
    cover = result.metrics.camera_cover.covers[0]
    assert cover.emergency_land_s is None and written["camera_cover"]["covers"][0]["emergency_land_s"] is None
    assert "emergency_after_cover_s" not in written["camera_cover"]["covers"][0]


def test_asking_for_a_phase_of_the_wrong_kind_or_name_says_so(flown: Flown) -> None:
    m = flown["every_metric"][0].metrics
    with pytest.raises(TypeError, match="phase 'hover' is a HoverPhase, not a VelocityPhase"):
        m.phase("hover", VelocityPhase)
    with pytest.raises(
        KeyError, match="no phase 'landing'; the phases are: hover, velocity, position, circle"
    ):
        m.phase("landing", HoverPhase)


def test_the_run_summary_reads_each_phase(flown: Flown) -> None:
    lines = _summary(flown["every_metric"][0].metrics)
    assert lines[0].startswith("estimator: vision")
    assert any(line.startswith("circle (trajectory): ") and "tracking_rmse_m" in line for line in lines)
    assert any(line.startswith("  estimate: velocity RMSE ") for line in lines)
    assert (
        lines[-1] == "modes: DISARMED -> IDLE -> TAKEOFF -> HOVER -> VELOCITY -> POSITION -> LAND -> DISARMED"
    )


# --- the rules of the JSON form ------------------------------------------------------------------------


@dataclass(frozen=True)
class _Inner:
    a_m: float
    n: int


@dataclass(frozen=True)
class _Base:
    first: str
    closing: float | None = field(metadata=rule(last=True))


@dataclass(frozen=True)
class _Outer(_Base):
    inner: _Inner = field(metadata=rule(inline=True))
    happened_s: float | None
    optional_m: float | None = field(metadata=rule(none_as=ABSENT))
    block: _Inner | None = field(metadata=rule(none_as={}))
    by_name: dict[str, int] = field(metadata=rule(omit_empty=True))
    pairs: tuple[tuple[float, str], ...]


def test_floats_are_rounded_and_a_missing_figure_is_null() -> None:
    assert to_json(1.23456789) == 1.234568
    assert to_json(np.float64(2.5e-7)) == 0.0
    assert to_json(np.int64(7)) == 7 and isinstance(to_json(np.int64(7)), int)
    assert to_json([math.nan, math.inf, -math.inf, 1.0]) == [None, None, None, 1.0]
    assert to_json(True) is True  # a bool stays a bool, not 1


def test_field_rules_say_how_none_empty_inline_and_last_are_written() -> None:
    value = _Outer(
        first="x",
        closing=math.nan,
        inner=_Inner(1.0, 2),
        happened_s=None,
        optional_m=None,
        block=None,
        by_name={},
        pairs=((0.5, "a"),),
    )
    written = to_json(value)
    assert written == {
        "first": "x",
        "a_m": 1.0,
        "n": 2,
        "happened_s": None,
        "block": {},
        "pairs": [[0.5, "a"]],
        "closing": None,
    }
    assert isinstance(written, dict) and list(written)[-1] == "closing"
    present = to_json(_Outer("x", 1.0, _Inner(1.0, 2), 3.0, 0.25, _Inner(4.0, 5), {"k": 1}, ()))
    assert isinstance(present, dict)
    assert present["optional_m"] == 0.25 and present["block"] == {"a_m": 4.0, "n": 5}
    assert present["by_name"] == {"k": 1}


def test_a_stats_dataclass_is_written_with_its_own_as_dict() -> None:
    stats = LinkStats(received=4, unsigned=1, bad_signature=2, dropped=3)
    written = to_json(stats)
    assert isinstance(written, dict) and written == stats.as_dict()
    assert list(written)[-2:] == ["last_error", "dropped"]  # metrics.json's order


def test_what_json_cannot_hold_is_refused_by_name() -> None:
    with pytest.raises(TypeError, match="cannot write a ndarray to JSON"):
        to_json(np.zeros(2))
