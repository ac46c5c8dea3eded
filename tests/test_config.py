"""The real-time system's configuration: the shipped file, environment overrides, errors that name the
key and the reason, the signing key file."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.runtime.config import (
    DEFAULT_CONFIG_PATH,
    ConfigError,
    OfnavConfig,
    endpoint_host_port,
    load_config,
    read_signing_key,
    write_signing_key,
)


def test_the_shipped_file_is_valid_and_says_what_the_defaults_say() -> None:
    shipped = load_config(DEFAULT_CONFIG_PATH, environ={})
    assert shipped.path == DEFAULT_CONFIG_PATH.resolve()
    defaults = load_config(environ={}, use_file=False)
    # The file documents the defaults; it must not silently differ from them.
    assert shipped == defaults
    assert shipped.onboard.test_truth_estimator is False
    assert shipped.zenoh.lease_ms == 10_000 and shipped.rates.control == 50.0


def test_environment_overrides_each_kind_of_value() -> None:
    config = load_config(
        environ={
            "OFNAV_LINKS_WIRING_LISTEN": "udp/0.0.0.0:9000",
            "OFNAV_RATES_CONTROL": "100",
            "OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "true",
            "OFNAV_VEHICLE_ID": "7",
            "OFNAV_LINKEMU_UPLINK_LOSS_PCT": "12.5",
            "UNRELATED": "x",
        },
        use_file=False,
    )
    assert config.links.wiring.listen == "udp/0.0.0.0:9000"
    assert config.links.wiring.connect == "udp/127.0.0.1:7448"
    assert config.rates.control == 100.0
    assert config.onboard.test_truth_estimator is True
    assert config.vehicle.id == "7"
    assert config.linkemu.uplink.loss_pct == 12.5


@pytest.mark.parametrize(
    ("env", "message"),
    [
        (
            {"OFNAV_RATES_CONTROL": "-3"},
            "OFNAV_RATES_CONTROL (rates.control) = -3: must be a positive number",
        ),
        ({"OFNAV_RATES_CONTROL": "fast"}, "rates.control) = 'fast': must be a number"),
        ({"OFNAV_RATES_PHYSICS": "100"}, "rates.physics) = 100: must be >= 500"),
        (
            {"OFNAV_LINKS_RADIO_LISTEN": "tcp/1.2.3.4:5"},
            "links.radio.listen) = 'tcp/1.2.3.4:5': must be a UDP",
        ),
        (
            {"OFNAV_LINKS_VIDEO_CONNECT": "udp/sim:70000"},
            "links.video.connect) = 'udp/sim:70000': must be a port",
        ),
        (
            {"OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "yes"},
            "onboard.test_truth_estimator) = 'yes': must be true",
        ),
        ({"OFNAV_VEHICLE_ID": "a b"}, "vehicle.id) = 'a b': must be 1-32 letters"),
        ({"OFNAV_SIM_CAMERA_RENDER": "gpu"}, "sim.camera_render) = 'gpu': must be 'thread' (a render"),
        ({"OFNAV_SIM_FIFO_PRIORITY": "100"}, "sim.fifo_priority) = 100: must be 0 (the normal scheduler)"),
        ({"OFNAV_LINKEMU_DOWNLINK_LOSS_PCT": "120"}, "must be a percentage in [0, 100]"),
        ({"OFNAV_RATES_CONTROLL": "50"}, "environment OFNAV_RATES_CONTROLL: no such setting"),
        (
            {"OFNAV_ZENOH_RETRY_PERIOD_MAX_MS": "100"},
            "zenoh.retry_period_max_ms = 100: must be >= zenoh.retry_period_init_ms",
        ),
    ],
)
def test_a_bad_value_names_its_key_and_the_reason(env: dict[str, str], message: str) -> None:
    with pytest.raises(ConfigError) as error:
        load_config(environ=env, use_file=False)
    assert message in str(error.value)


def test_the_file_is_checked_too(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[rates]\ncontrol = 0\n")
    with pytest.raises(ConfigError, match=r"c.toml: rates.control = 0: must be a positive number"):
        load_config(path, environ={})
    path.write_text("[rates]\ncontroll = 50.0\n")
    with pytest.raises(ConfigError, match=r"rates.controll: unknown key \(known in rates: physics, "):
        load_config(path, environ={})
    path.write_text("[rates\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path, environ={})
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml", environ={})


def test_the_config_path_comes_from_the_environment(tmp_path: Path) -> None:
    path = tmp_path / "other.toml"
    path.write_text('[vehicle]\nid = "v2"\n')
    config = load_config(environ={"OFNAV_CONFIG": str(path)})
    assert config.vehicle.id == "v2" and config.folder == tmp_path


def test_signing_key_file(tmp_path: Path) -> None:
    config = load_config(environ={"OFNAV_RADIO_KEY_FILE": str(tmp_path / "k.key")}, use_file=False)
    with pytest.raises(ConfigError, match="does not exist; create the radio signing key with `ofnav keygen`"):
        config.signing_key()
    key = bytes(range(32))
    write_signing_key(config.key_path, key)
    assert config.signing_key() == key
    assert config.key_path.stat().st_mode & 0o777 == 0o600
    config.key_path.write_text("not hex\n")
    with pytest.raises(ConfigError, match="must hold 32 bytes as 64 hex digits"):
        read_signing_key(config.key_path)
    with pytest.raises(ValueError, match="32 bytes"):
        write_signing_key(config.key_path, b"short")


def test_relative_key_file_is_relative_to_the_config_folder(tmp_path: Path) -> None:
    path = tmp_path / "ofnav.toml"
    path.write_text('[radio]\nkey_file = "keys/radio.key"\n')
    assert load_config(path, environ={}).key_path == tmp_path / "keys" / "radio.key"
    assert OfnavConfig().key_path.name == "radio.key"


def test_endpoint_host_port() -> None:
    assert endpoint_host_port("udp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert endpoint_host_port("udp/[::1]:7447") == ("::1", 7447)
    assert endpoint_host_port("udp/onboard:7447") == ("onboard", 7447)
    with pytest.raises(ValueError):
        endpoint_host_port("tcp/127.0.0.1:7447")


def test_the_mavlink_endpoint_is_loopback_unless_another_address_is_meant() -> None:
    config = load_config(environ={}, use_file=False)
    assert config.mavlink.addresses() == {
        "listen": "udp/127.0.0.1:14580",
        "gcs_peer": "udp/127.0.0.1:14550",
        "api_peer": "udp/127.0.0.1:14540",
    }
    with pytest.raises(ConfigError, match=r"mavlink.listen = 'udp/0.0.0.0:14580': not a loopback address"):
        load_config(environ={"OFNAV_MAVLINK_LISTEN": "udp/0.0.0.0:14580"}, use_file=False)
    with pytest.raises(
        ConfigError, match=r"mavlink.gcs_peer = 'udp/qgc-laptop:14550': not a loopback.*allow_remote"
    ):
        load_config(environ={"OFNAV_MAVLINK_GCS_PEER": "udp/qgc-laptop:14550"}, use_file=False)
    meant = load_config(
        environ={"OFNAV_MAVLINK_LISTEN": "udp/0.0.0.0:14580", "OFNAV_MAVLINK_ALLOW_REMOTE": "true"},
        use_file=False,
    )
    assert meant.mavlink.listen == "udp/0.0.0.0:14580"
    # Off, the endpoint's addresses are not checked; localhost and ::1 are loopback.
    load_config(
        environ={"OFNAV_MAVLINK_LISTEN": "udp/0.0.0.0:1", "OFNAV_MAVLINK_ENABLED": "false"}, use_file=False
    )
    load_config(
        environ={"OFNAV_MAVLINK_LISTEN": "udp/[::1]:14580", "OFNAV_MAVLINK_API_PEER": "udp/localhost:1"},
        use_file=False,
    )


def test_a_mavlink_peer_can_be_turned_off_and_a_bad_one_is_named() -> None:
    config = load_config(
        environ={"OFNAV_MAVLINK_GCS_PEER": "", "OFNAV_MAVLINK_API_PEER": '""'}, use_file=False
    )
    assert config.mavlink.addresses() == {"listen": "udp/127.0.0.1:14580"}
    with pytest.raises(ConfigError, match=r"mavlink.api_peer\) = '127.0.0.1:14540': must be a UDP endpoint"):
        load_config(environ={"OFNAV_MAVLINK_API_PEER": "127.0.0.1:14540"}, use_file=False)
    with pytest.raises(ConfigError, match=r"mavlink.client_max_rate_hz\) = 1: must be >= 10"):
        load_config(environ={"OFNAV_MAVLINK_CLIENT_MAX_RATE_HZ": "1"}, use_file=False)
