"""The parameters across restarts: the flight software starts with the parameter file's values, keeps
what is set over MAVLink in it, and flies the defaults, saying why, when the file cannot be used; the
real-time process takes the vehicle's origin from the configuration."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from onboard.mavlink.parameters import encode_value
from onboard.node import OnboardConfig, OnboardNode
from onboard.parameters.spec import ParamKind
from onboard.parameters.store import ParameterFile
from onboard.process import onboard_config_from
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.config import ConfigError, load_config
from protocol.topics import Link, Topics


def start(path: Path) -> tuple[OnboardNode, dict[Link, InMemoryBus], Topics]:
    clock = SimClock(1_000_000)
    topics = Topics("1")
    buses = {link: InMemoryBus(clock) for link in Link}
    return OnboardNode(OnboardConfig(), buses, clock, topics, parameters=ParameterFile(path)), buses, topics


def test_the_flight_software_starts_with_the_files_values(tmp_path: Path) -> None:
    path = tmp_path / "parameters.parm"
    path.write_text("# kept\nLINK_TIMEOUT 7\nCTL_VEL_BW 2.5\nHOVER_POS_HOLD 0\nFLOW_MIN_QUAL 40\n")
    node, _, _ = start(path)
    assert node.parameter_problems == []
    assert node.link.timeout_s == 7.0 and node.modes.params.link_loss_timeout_s == 7.0
    assert node.controller.params.velocity_bandwidth_radps == 2.5
    assert node.modes.params.hover_uses_position is False
    # Read at the start only: the vision estimator is made with it.
    assert node.vision is not None and node.vision.params.min_quality == 40


def test_a_file_it_cannot_use_is_reported_and_the_defaults_flown(tmp_path: Path) -> None:
    path = tmp_path / "parameters.parm"
    path.write_text("LINK_TIMEOUT 0\nNOT_A_PARAM 1\nCTL_VEL_BW 3\n")
    node, _, _ = start(path)
    assert node.parameter_problems == [
        "LINK_TIMEOUT: 0 is outside [1, 30] s (kept 5)",
        "NOT_A_PARAM: no such parameter (ignored)",
    ]
    assert node.link.timeout_s == 5.0 and node.controller.params.velocity_bandwidth_radps == 3.0
    path.write_text("LINK_TIMEOUT five\n")
    broken, _, _ = start(path)
    assert broken.parameter_problems == [
        f"parameters not read, defaults flown: {path}:1: LINK_TIMEOUT: 'five' is not a number"
    ]
    assert broken.link.timeout_s == 5.0


def test_a_value_set_over_mavlink_is_kept_for_the_next_start(tmp_path: Path) -> None:
    path = tmp_path / "parameters.parm"
    node, buses, topics = start(path)
    client = MavlinkCodec(245, 190)
    for name, value, kind in (("TKO_HEIGHT", 2.0, ParamKind.REAL32), ("HOVER_POS_HOLD", 0, ParamKind.INT32)):
        message = mavlink.MAVLink_param_set_message(
            1, 1, name.encode(), encode_value(kind, value), kind.mav_param_type
        )
        buses[Link.RADIO].publish(topics.uplink, client.encode(message))
    buses[Link.RADIO].deliver_due(1_000_000)
    assert node.config.takeoff_height_m == 2.0
    assert ParameterFile(path).load() == {"TKO_HEIGHT": 2.0, "HOVER_POS_HOLD": 0.0}
    again, _, _ = start(path)
    assert again.config.takeoff_height_m == 2.0 and again.modes.params.hover_uses_position is False
    assert again.parameter_table.changed() == {"TKO_HEIGHT": 2.0, "HOVER_POS_HOLD": 0.0}


def test_the_process_takes_the_origin_and_the_parameter_file_from_the_configuration(tmp_path: Path) -> None:
    config = load_config(
        environ={
            "OFNAV_VEHICLE_ORIGIN_LAT_DEG": "47.3977",
            "OFNAV_VEHICLE_ORIGIN_LON_DEG": "8.5456",
            "OFNAV_VEHICLE_ORIGIN_ALT_M": "488.0",
            "OFNAV_ONBOARD_PARAMETERS_FILE": "vehicle-7.parm",
        },
        use_file=False,
    )
    assert onboard_config_from(config, bytes(32)).origin == GeodeticOrigin(47.3977, 8.5456, 488.0)
    assert config.parameters_path == config.folder / "vehicle-7.parm"


@pytest.mark.parametrize(
    ("variable", "value", "words"),
    [
        ("OFNAV_VEHICLE_ORIGIN_LAT_DEG", "95", "within [-89, 89]"),
        ("OFNAV_VEHICLE_ORIGIN_LON_DEG", "181", "in [-180, 180]"),
        ("OFNAV_VEHICLE_ORIGIN_ALT_M", "nan", "finite"),
        ("OFNAV_ONBOARD_PARAMETERS_FILE", '" "', "must not be empty"),
    ],
)
def test_a_bad_origin_or_parameter_file_is_refused_by_name(variable: str, value: str, words: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(words)) as error:
        load_config(environ={variable: value}, use_file=False)
    assert variable in str(error.value)
