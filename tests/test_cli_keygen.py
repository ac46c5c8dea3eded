"""``ofnav keygen``: a new key in the configuration's key file, never over an existing one unasked."""

from __future__ import annotations

from pathlib import Path

import pytest

from ofnav.cli import main
from protocol.runtime.config import read_signing_key


def test_keygen_writes_a_key_and_keeps_an_existing_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "ofnav.toml"
    config.write_text('[radio]\nkey_file = "radio.key"\n')
    assert main(["keygen", "--config", str(config)]) == 0
    key = read_signing_key(tmp_path / "radio.key")
    assert len(key) == 32
    assert main(["keygen", "--config", str(config)]) == 1
    assert "exists; --force replaces it" in capsys.readouterr().err
    assert read_signing_key(tmp_path / "radio.key") == key
    assert main(["keygen", "--config", str(config), "--force"]) == 0
    assert read_signing_key(tmp_path / "radio.key") != key


def test_link_without_a_running_system_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "ofnav.toml"
    config.write_text('[links.linkemu_control]\nlisten = "udp/127.0.0.1:9"\nconnect = "udp/127.0.0.1:9"\n')
    assert main(["link", "status", "--config", str(config), "--timeout", "0.5"]) == 1
    assert "is the system up?" in capsys.readouterr().err
