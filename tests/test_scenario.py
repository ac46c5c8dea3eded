"""Scenario files: every shipped one loads; a bad one names the key and the reason."""

from __future__ import annotations

import math

import pytest

from ofnav.report.json_form import JsonValue
from ofnav.scenarios.checks import Check, ModeCheck, evaluate
from ofnav.scenarios.spec import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    sent_commands,
    shipped_scenarios,
)
from protocol.runtime.operator_requests import PathTrajectory, Position, Velocity

MINIMAL = """
name = "t"
duration_s = 10.0
[[commands]]
at_s = 1.0
do = "arm"
"""


def test_all_shipped_scenarios_load() -> None:
    names = shipped_scenarios()
    assert {"hover", "velocity_square", "position_hold_gusts", "indoor_low_texture"} <= set(names)
    for name in names:
        scenario = load_scenario(name)
        assert scenario.name == name
        assert scenario.commands and scenario.description


def test_every_shipped_scenario_flies_on_vision() -> None:
    for name in shipped_scenarios():
        assert load_scenario(name).estimator == "vision", name


def test_the_papers_flights_are_shipped_as_scenarios() -> None:
    velocity = load_scenario("velocity_hover")
    assert not velocity.flight.hover_uses_position
    hover = next(p for p in velocity.phases if p.name == "hover_200s")
    assert hover.end_s - hover.start_s == 200.0
    assert [c.command.velocity_ne_mps for c in velocity.commands if isinstance(c.command, Velocity)] == [
        (0.5, 0.0),
        (-0.5, 0.0),
        (0.0, 0.5),
        (0.0, -0.5),
    ]
    assert load_scenario("position_hover").ground == "outdoor_low_texture"
    assert load_scenario("position_hover").flight.hover_uses_position
    indoor = load_scenario("indoor_low_texture")
    assert indoor.ground == "indoor_floor" and "manual_mode" in [c.do for c in indoor.commands]
    trajectories = load_scenario("trajectories_gusts")
    assert {p.kind for p in trajectories.phases} == {"trajectory", "velocity"}
    assert trajectories.wind.gusts
    covered = load_scenario("camera_covered")
    assert [f.kind for f in covered.faults] == ["camera_cover", "camera_uncover", "camera_cover"]


def test_the_200_s_hover_scenario_is_what_it_says() -> None:
    scenario = load_scenario("hover")
    assert [c.do for c in scenario.commands] == ["arm", "takeoff", "land"]
    phase = scenario.phases[0]
    assert phase.kind == "hover" and phase.end_s - phase.start_s == 200.0


def test_minimal_scenario_gets_defaults() -> None:
    scenario = parse_scenario(MINIMAL)
    assert scenario.estimator == "vision" and scenario.ground == "grass" and scenario.camera.enabled
    assert scenario.flight.hover_uses_position and scenario.flight.flow_prediction
    assert scenario.flight.odometer == "ekf"


TRAJECTORY = (
    MINIMAL.replace("duration_s = 10.0", "duration_s = 40.0")
    + """
[[commands]]
at_s = 2.0
do = "trajectory"
shape = "{shape}"
centre_ne_m = [1.0, 2.0]
size_m = 2.0
speed_mps = 0.5
height_m = 1.5
"""
)


def positions(scenario: Scenario) -> list[tuple[float, Position]]:
    """(time [s], position command) of what the operator core sends for the scenario."""
    return [(c.at_s, c.command) for c in sent_commands(scenario) if isinstance(c.command, Position)]


def test_a_trajectory_is_one_command_for_the_operator_core() -> None:
    scenario = parse_scenario(TRAJECTORY.format(shape="circle"))
    (trajectory,) = [c for c in scenario.commands if c.do == "trajectory"]
    assert trajectory.at_s == 2.0
    assert trajectory.command == PathTrajectory("circle", (1.0, 2.0), 2.0, 0.5, 1.5)


def test_a_circle_becomes_position_references_along_it_at_the_speed() -> None:
    scenario = parse_scenario(TRAJECTORY.format(shape="circle"))
    points = positions(scenario)
    duration = 2 * math.pi * 2.0 / 0.5
    assert len(points) == math.ceil(duration * 10) + 1
    assert points[0][0] == 2.0 and points[-1][0] == pytest.approx(2.0 + duration)
    assert points[0][1].position_ne_m == pytest.approx((3.0, 2.0))  # the north point
    quarter = next(p for t, p in points if t == pytest.approx(2.0 + duration / 4, abs=0.05))
    assert quarter.position_ne_m == pytest.approx((1.0, 4.0), abs=0.05)  # clockwise: then east
    assert points[-1][1].position_ne_m == pytest.approx((3.0, 2.0))
    assert all(p.height_m == 1.5 and p.yaw_deg is None for _, p in points)


def test_a_square_starts_at_its_north_west_corner_and_turns_clockwise() -> None:
    scenario = parse_scenario(TRAJECTORY.format(shape="square"))
    points = {round(t, 3): p.position_ne_m for t, p in positions(scenario)}
    assert points[2.0] == pytest.approx((2.0, 1.0))
    assert points[6.0] == pytest.approx((2.0, 3.0))  # 2 m east at 0.5 m/s
    assert points[10.0] == pytest.approx((0.0, 3.0))
    assert points[14.0] == pytest.approx((0.0, 1.0))
    assert points[18.0] == pytest.approx((2.0, 1.0))


def test_flight_switches_and_camera_faults_parse() -> None:
    text = (
        MINIMAL
        + """
[flight]
hover_uses_position = false
flow_prediction = false
odometer = "flow"
[[faults]]
at_s = 3
kind = "camera_cover"
[[faults]]
at_s = 5
kind = "camera_uncover"
"""
    )
    scenario = parse_scenario(text)
    assert (scenario.flight.hover_uses_position, scenario.flight.flow_prediction) == (False, False)
    assert scenario.flight.odometer == "flow"
    assert [f.kind for f in scenario.faults] == ["camera_cover", "camera_uncover"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name = 1\nduration_s = 1\n", r"name: must be a string"),
        ('name = "t"\n', r"duration_s: missing \(required\)"),
        ('name = "t"\nduration_s = -1\n', r"duration_s: must be a positive number, got -1"),
        ('name = "t"\nduration_s = 1\n', r"commands: a scenario needs at least one command"),
        (MINIMAL + 'colour = "red"\n', r"commands\[0\].colour: unknown argument"),
        (MINIMAL + '[world]\nground = "moon"\n', r"world.ground: must be one of .*; got 'moon'"),
        (
            MINIMAL + "[wind]\nsteady_ned_mps = [1, 2]\n",
            r"wind.steady_ned_mps: must be a list of 3 finite numbers",
        ),
        (MINIMAL + "[wind]\nturbulence_sigma_mps = -0.5\n", r"wind.turbulence_sigma_mps: must be >= 0.0"),
        (
            MINIMAL + '[[commands]]\nat_s = 2\ndo = "takeoff"\nheight_m = -1\n',
            r"commands\[1\].height_m: must be a positive number, got -1",
        ),
        (MINIMAL + '[[commands]]\nat_s = 2\ndo = "takeoff"\n', r"commands\[1\].height_m: missing"),
        (
            MINIMAL + '[[commands]]\nat_s = 2\ndo = "fly"\n',
            r"commands\[1\].do: unknown command 'fly'",
        ),
        (MINIMAL + '[[commands]]\nat_s = 20\ndo = "land"\n', r"commands\[1\].at_s: 20.0 s is after the end"),
        (
            MINIMAL + '[[commands]]\nat_s = 2\ndo = "land"\nheight_m = 3\n',
            r"commands\[1\].height_m: unknown argument \(known: at_s, do\)",
        ),
        (
            MINIMAL + '[[commands]]\nat_s = 2\ndo = "manual"\nthrust = 1.5\n',
            r"commands\[1\].thrust: must be in \[0, 1\]",
        ),
        (
            MINIMAL + '[[phases]]\nname = "p"\nkind = "hover"\nstart_s = 5\nend_s = 4\n',
            r"phases\[0\].end_s: must be after start_s",
        ),
        (MINIMAL + '[[faults]]\nat_s = 2\nkind = "meteor"\n', r"faults\[0\].kind: must be one of"),
        ('estimator = "oracle"\n' + MINIMAL, r"estimator: must be one of vision, truth"),
        (MINIMAL + '[flight]\nodometer = "gps"\n', r"flight.odometer: must be one of ekf, flow"),
        (
            TRAJECTORY.format(shape="triangle"),
            r"commands\[1\].shape: must be one of circle, square",
        ),
        (
            TRAJECTORY.format(shape="circle").replace("duration_s = 40.0", "duration_s = 20.0"),
            r"commands\[1\].at_s: the trajectory ends at 27.1327 s, after the end \(20.0 s\)",
        ),
        (
            TRAJECTORY.format(shape="square").replace("speed_mps = 0.5", "speed_mps = 0"),
            r"commands\[1\].speed_mps: must be a positive number",
        ),
        ("name = [", r"not valid TOML"),
        (
            MINIMAL + '[[checks]]\nmetric = "landing.touchdowns"\n',
            r"checks\[0\].min: check of .* needs a min or a max",
        ),
        (
            MINIMAL + '[[checks]]\nmetric = "phases.nope.max_horizontal_drift_m"\nmax = 1\n',
            r"checks\[0\].metric: 'phases.nope.max_horizontal_drift_m' names no phase",
        ),
        (
            MINIMAL + '[[checks]]\nmetric = "landing..x"\nmax = 1\n',
            r"checks\[0\].metric: must be a dotted path",
        ),
        (MINIMAL + '[[checks]]\nmetric = "a.b"\nmin = 2\nmax = 1\n', r"checks\[0\].max: .*min 2.0 is above"),
        (MINIMAL + '[[checks]]\nmetric = "a.b"\nmax = "low"\n', r"checks\[0\].max: must be a finite number"),
        (MINIMAL + '[[checks]]\nmetric = "a.b"\nmax = 1\nlimit = 2\n', r"checks\[0\].limit: unknown key"),
        (
            MINIMAL + '[[checks]]\nmode = "LOITER"\n',
            r"checks\[0\].mode: must be one of DISARMED, .*; got 'LOITER'",
        ),
        (
            MINIMAL + '[[checks]]\nmode = "HOVER"\nentered = "no"\n',
            r"checks\[0\].entered: must be true or false",
        ),
    ],
)
def test_bad_scenarios_name_the_key_and_the_reason(text: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message) as error:
        parse_scenario(text, "bad.toml")
    assert str(error.value).startswith("bad.toml: ")


def test_unknown_scenario_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match=r"shipped: .*hover"):
        load_scenario("no_such_scenario")


def test_cutting_a_scenario_drops_what_comes_after() -> None:
    scenario = load_scenario("hover").with_duration(30.0)
    assert scenario.duration_s == 30.0
    assert [c.do for c in scenario.commands] == ["arm", "takeoff"]
    assert scenario.phases == ()


def test_every_shipped_scenario_has_checks_on_what_it_flies_for() -> None:
    for name in shipped_scenarios():
        scenario = load_scenario(name)
        assert scenario.checks, name
        # A cut flight is not judged by the full flight's checks.
        assert scenario.with_duration(scenario.duration_s / 2).checks == ()
        assert scenario.with_duration(scenario.duration_s).checks == scenario.checks


def test_checks_judge_the_metrics_and_what_was_not_measured_fails() -> None:
    metrics: dict[str, JsonValue] = {
        "landing": {"touchdowns": 1, "touchdown_vertical_speed_mps": 0.31},
        "phases": {"hover": {"max_horizontal_drift_m": None}},
        "flow": {"valid_fraction": 0.93},
        "legs": {"velocity_0.3": {"rmse": 0.05}},
        "camera_cover": {"covers": [{"blind_drift_m": 0.9}]},
    }
    checks = [
        Check("landing.touchdown_vertical_speed_mps", maximum=0.5),
        Check("landing.touchdown_vertical_speed_mps", maximum=0.3, why="a soft landing"),
        Check("flow.valid_fraction", minimum=0.8, maximum=1.0),
        Check("phases.hover.max_horizontal_drift_m", maximum=0.4),
        Check("phases.missing.x", minimum=0.0),
        Check("camera_cover.covers.0.blind_drift_m", maximum=2.0),
        Check("camera_cover.covers.1.blind_drift_m", maximum=2.0),
        Check("legs.velocity_0.3.rmse", maximum=0.1),
    ]
    verdicts = evaluate(checks, metrics)
    assert [v.passed for v in verdicts] == [True, False, True, False, False, True, False, True]
    assert verdicts[1].line() == ("FAIL landing.touchdown_vertical_speed_mps = 0.31 (<= 0.3): a soft landing")
    assert verdicts[2].line() == "ok   flow.valid_fraction = 0.93 (in [0.8, 1])"
    assert verdicts[3].value is None and "not measured" in verdicts[3].line()


def test_a_mode_check_says_whether_the_flight_entered_the_mode() -> None:
    metrics: dict[str, JsonValue] = {"modes": [[0.0, "DISARMED"], [1.0, "IDLE"], [41.5, "EMERGENCY_LAND"]]}
    entered, never, must = evaluate(
        [
            ModeCheck("EMERGENCY_LAND", entered=True),
            ModeCheck("EMERGENCY_LAND", entered=False, why="no vision-loss landing"),
            ModeCheck("MANUAL", entered=True),
        ],
        metrics,
    )
    on_time, late = evaluate(
        [
            ModeCheck("EMERGENCY_LAND", entered=True, earliest_s=41.0, latest_s=42.0),
            ModeCheck("EMERGENCY_LAND", entered=True, latest_s=40.0),
        ],
        metrics,
    )
    assert on_time.passed and not late.passed
    assert late.line() == "FAIL mode EMERGENCY_LAND entered at 41.5 s (must be entered by 40 s)"
    assert entered.passed and entered.value == 41.5
    assert entered.line() == "ok   mode EMERGENCY_LAND entered at 41.5 s (must be entered)"
    assert not never.passed
    assert never.line() == (
        "FAIL mode EMERGENCY_LAND entered at 41.5 s (must not be entered): no vision-loss landing"
    )
    assert not must.passed and must.value is None and "not entered" in must.line()
    # With a time bound, the first entry at or after its start counts (DISARMED at 0 s is not the one).
    metrics["modes"] = [[0.0, "DISARMED"], [1.0, "IDLE"], [30.2, "DISARMED"]]
    (disarmed,) = evaluate([ModeCheck("DISARMED", entered=True, earliest_s=25.0)], metrics)
    assert disarmed.passed and disarmed.value == 30.2


def test_checks_are_read_from_the_scenario_file() -> None:
    text = MINIMAL + (
        '[[checks]]\nmetric = "landing.touchdowns"\nmin = 1\nmax = 1\nwhy = "one landing"\n'
        '[[checks]]\nmode = "EMERGENCY_LAND"\nentered = false\n'
        '[[checks]]\nmode = "LAND"\nearliest_s = 4\nlatest_s = 6\n'
    )
    assert parse_scenario(text).checks == (
        Check("landing.touchdowns", minimum=1.0, maximum=1.0, why="one landing"),
        ModeCheck("EMERGENCY_LAND", entered=False),
        ModeCheck("LAND", entered=True, earliest_s=4.0, latest_s=6.0),
    )
