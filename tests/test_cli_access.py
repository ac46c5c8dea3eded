"""``ofnav keygen`` makes the access token beside the radio key, as it makes the key; ``ofnav up``
prints the panel's address with the token when the panel is served beyond loopback (and tells which
control links ask for it), and as before on loopback."""

from __future__ import annotations

import os
import socket
import stat
from pathlib import Path

import pytest

from ofnav.cli import main
from ofnav.cli.up import _control_access_lines, _panel_lines
from protocol.runtime.config import load_config, read_signing_key
from protocol.runtime.token import create_token, read_token

REMOTE = {
    "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
    "OFNAV_GROUND_GCS_ALLOW_REMOTE": "true",
    "OFNAV_LINKS_GCS_CONTROL_LISTEN": "udp/0.0.0.0:7453",
    "OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE": "true",
}


def test_keygen_writes_the_access_token_beside_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "ofnav.toml"
    config.write_text("")
    assert main(["keygen", "--config", str(config)]) == 0
    key, token = read_signing_key(tmp_path / "radio.key"), read_token(tmp_path / "access.token")
    assert stat.S_IMODE(os.stat(tmp_path / "access.token").st_mode) == 0o600
    assert main(["keygen", "--config", str(config)]) == 1  # both there: kept
    assert capsys.readouterr().err.count("exists; --force replaces it") == 2
    assert main(["keygen", "--config", str(config), "--token", "--force"]) == 0
    assert read_token(tmp_path / "access.token") != token
    assert read_signing_key(tmp_path / "radio.key") == key  # --token: the key is kept
    (tmp_path / "access.token").unlink()
    assert main(["keygen", "--config", str(config)]) == 0  # the missing token alone is made
    assert read_signing_key(tmp_path / "radio.key") == key
    assert "access token" in capsys.readouterr().out


def test_up_prints_the_panel_with_its_token_beyond_loopback(tmp_path: Path) -> None:
    config_file = tmp_path / "ofnav.toml"
    config_file.write_text("")
    local = load_config(config_file, {})
    assert _panel_lines(local, "http://127.0.0.1:8080")[0].startswith("GCS web panel: http://127.0.0.1:8080 ")
    assert _control_access_lines(local) == []
    remote = load_config(config_file, REMOTE)
    token = create_token(remote.token_path)
    lines = _panel_lines(remote, "http://0.0.0.0:8081")
    assert lines[0] == f"GCS web panel: http://{socket.gethostname()}:8081/?token={token}"
    assert "served on http://0.0.0.0:8081" in lines[1] and str(remote.token_path) in lines[1]
    named = load_config(config_file, {**REMOTE, "OFNAV_GROUND_GCS_HOST": "192.168.1.5"})
    assert _panel_lines(named, "http://192.168.1.5:8080")[0].endswith(
        f"http://192.168.1.5:8080/?token={token}"
    )
    (line,) = _control_access_lines(remote)
    assert line.strip().startswith("links.gcs_control listen beyond loopback") and '"token"' in line
