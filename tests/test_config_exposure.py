"""Serving beyond loopback takes an explicit setting, for each of the ways in: the GCS panel
(``ground.gcs_allow_remote``), the two control links (``links.<name>.allow_remote``) and the MAVLink
endpoint (``mavlink.allow_remote``); without it the configuration is refused, naming the key and why.
The shipped configuration serves loopback alone, so nothing in it asks for the access token."""

from __future__ import annotations

import pytest

from protocol.runtime.config import ConfigError, load_config
from protocol.runtime.token import token_needed


@pytest.mark.parametrize(
    ("environ", "refusal"),
    [
        (
            {"OFNAV_GROUND_GCS_HOST": "0.0.0.0"},
            r"ground.gcs_host = '0.0.0.0': not a loopback address.*"
            r"set ground.gcs_allow_remote = true",
        ),
        ({"OFNAV_GROUND_GCS_HOST": "192.168.1.5"}, r"ground.gcs_host = '192.168.1.5'.*gcs_allow_remote"),
        (
            {"OFNAV_LINKS_GCS_CONTROL_LISTEN": "udp/0.0.0.0:7453"},
            r"links.gcs_control.listen = "
            r"'udp/0.0.0.0:7453': not a loopback address.*set links.gcs_control.allow_remote = true",
        ),
        (
            {"OFNAV_LINKS_LINKEMU_CONTROL_LISTEN": "udp/linkemu:7452"},
            r"links.linkemu_control.listen = "
            r"'udp/linkemu:7452'.*links.linkemu_control.allow_remote",
        ),
        (
            {"OFNAV_MAVLINK_LISTEN": "udp/0.0.0.0:14580"},
            r"mavlink.listen = 'udp/0.0.0.0:14580'.*"
            r"set mavlink.allow_remote = true",
        ),
        # One's setting does not open another.
        (
            {
                "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
                "OFNAV_MAVLINK_ALLOW_REMOTE": "true",
                "OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE": "true",
            },
            r"ground.gcs_host.*gcs_allow_remote",
        ),
    ],
)
def test_a_bind_beyond_loopback_without_its_setting_is_refused(environ: dict[str, str], refusal: str) -> None:
    with pytest.raises(ConfigError, match=refusal):
        load_config(environ=environ, use_file=False)


def test_with_its_setting_each_binds_where_it_is_told() -> None:
    config = load_config(
        environ={
            "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
            "OFNAV_GROUND_GCS_ALLOW_REMOTE": "true",
            "OFNAV_LINKS_GCS_CONTROL_LISTEN": "udp/0.0.0.0:7453",
            "OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE": "true",
            "OFNAV_LINKS_LINKEMU_CONTROL_LISTEN": "udp/0.0.0.0:7452",
            "OFNAV_LINKS_LINKEMU_CONTROL_ALLOW_REMOTE": "true",
        },
        use_file=False,
    )
    assert config.ground.gcs_host == "0.0.0.0" and config.links.gcs_control.allow_remote
    assert token_needed(config)
    # Loopback under any name needs nothing; a client may connect to another machine's control link.
    load_config(
        environ={
            "OFNAV_GROUND_GCS_HOST": "localhost",
            "OFNAV_LINKS_GCS_CONTROL_LISTEN": "udp/[::1]:7453",
            "OFNAV_LINKS_GCS_CONTROL_CONNECT": "udp/field-laptop:7453",
        },
        use_file=False,
    )


def test_the_shipped_configuration_serves_loopback_alone() -> None:
    config = load_config(environ={})
    assert not config.ground.gcs_allow_remote and not config.mavlink.allow_remote
    assert not config.links.gcs_control.allow_remote and not config.links.linkemu_control.allow_remote
    assert config.mavlink.allowed_clients == "" and config.token_path.name == "access.token"
    assert not token_needed(config)
