"""The control links ask for the access token when they have one (beyond loopback): a real Zenoh
session on loopback, a server given the token and clients with none, a wrong one and the right one.
A request without the right token is answered with the reason, counted as refused, and reaches
neither the parser nor the handler; plain puts likewise. A server without a token ignores the key.
Which servers get a token is the configuration's business: :func:`protocol.runtime.token.control_token`."""

from __future__ import annotations

import json
import os
import stat
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from protocol.runtime.config import ConfigError, load_config
from protocol.runtime.control import ControlClient, ControlError, ControlServer
from protocol.runtime.token import (
    client_token,
    control_token,
    create_token,
    panel_token,
    read_token,
    token_matches,
    token_needed,
)
from protocol.runtime.zenoh_bus import open_session
from tests.udp_ports import free_udp_ports

TOKEN = "c4" * 32
KEY = "ofnav/1/test/control"


@dataclass(frozen=True)
class Echo:
    said: str


class Served:
    """A control server on a loopback session, with what reached its parser and its handler."""

    def __init__(self, token: str | None) -> None:
        port = free_udp_ports(1)[0]
        self.endpoint = f"udp/127.0.0.1:{port}"
        self.session = open_session([self.endpoint], [])
        self.parsed: list[dict[str, Any]] = []
        self.handled: list[dict[str, Any]] = []
        self.put_handled = threading.Event()
        self.server = ControlServer(
            self.session, KEY, self._parse, self._handle, lambda key, f: f(), accept_puts=True, token=token
        )

    def _parse(self, body: dict[str, Any]) -> dict[str, Any]:
        self.parsed.append(dict(body))
        return body

    def _handle(self, request: dict[str, Any]) -> Echo:
        self.handled.append(request)
        if request.get("put"):
            self.put_handled.set()
        return Echo(str(request.get("say", "")))

    def client(self, token: str | None) -> ControlClient:
        return ControlClient(self.endpoint, token=token)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def served() -> Iterator[Callable[[str | None], Served]]:
    made: list[Served] = []

    def make(token: str | None) -> Served:
        made.append(Served(token))
        return made[-1]

    yield make
    for s in made:
        s.close()


def test_requests_without_or_with_a_wrong_token_are_refused_and_counted(
    served: Callable[[str | None], Served],
) -> None:
    server = served(TOKEN)
    refusals = {
        None: "carries no access token",
        "a0" * 32: "carries the wrong access token",
        "": "carries the wrong access token",
        TOKEN.upper(): "carries the wrong access token",
    }
    for token, reason in refusals.items():
        with (
            server.client(token) as client,
            pytest.raises(ControlError, match=f"refused: the request {reason}"),
        ):
            client.request(KEY, {"say": "arm"}, timeout_s=10.0)
    # A token that is not text at all, sent by hand.
    with server.client(None) as client, pytest.raises(ControlError, match="wrong access token"):
        client.request(KEY, {"say": "arm", "token": 12345}, timeout_s=10.0)
    assert server.server.refused == len(refusals) + 1
    assert server.parsed == [] and server.handled == []  # nothing reached the parser or the handler
    assert server.server.counts() == {"requests": 0, "bad_requests": 0, "failed": 0, "refused": 5}


def test_the_right_token_is_taken_and_not_handed_to_the_parser(
    served: Callable[[str | None], Served],
) -> None:
    server = served(TOKEN)
    with server.client(TOKEN) as client:
        assert client.ask(KEY, {"say": "hover"}, Echo, timeout_s=10.0) == Echo("hover")
    assert server.parsed == [{"say": "hover"}]
    assert server.server.counts() == {"requests": 1, "bad_requests": 0, "failed": 0, "refused": 0}


def test_puts_without_the_token_are_dropped_and_counted(served: Callable[[str | None], Served]) -> None:
    server = served(TOKEN)
    with server.client(TOKEN) as client:
        client.ask(KEY, {"say": "first"}, Echo, timeout_s=10.0)  # the sessions are connected: the puts arrive
        publisher = client.session.declare_publisher(KEY)
        publisher.put(json.dumps({"say": "cut", "put": True}).encode())
        publisher.put(json.dumps({"say": "cut", "put": True, "token": "b1" * 32}).encode())
        publisher.put(json.dumps({"say": "cut", "put": True, "token": TOKEN}).encode())
        assert server.put_handled.wait(5.0)  # the last one, whose token is right
    assert server.server.refused == 2
    assert [r["say"] for r in server.handled] == ["first", "cut"]


def test_a_server_without_a_token_ignores_the_key(served: Callable[[str | None], Served]) -> None:
    server = served(None)
    for token in (None, TOKEN, "whatever"):
        with server.client(token) as client:
            assert client.ask(KEY, {"say": "land"}, Echo, timeout_s=10.0) == Echo("land")
    assert server.parsed == [{"say": "land"}] * 3 and server.server.refused == 0


def test_the_token_file_is_made_like_the_radio_key_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "access.token"
    token = create_token(path)
    assert len(token) == 64 and read_token(path) == token
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert create_token(path) != token
    path.write_text("short\n")
    with pytest.raises(
        ConfigError,
        match=r"access.token_file: .* must hold 32 bytes as 64 hex digits.*ofnav keygen --token --force",
    ):
        read_token(path)
    with pytest.raises(ConfigError, match=r"access.token_file: .*missing.token does not exist.*ofnav keygen"):
        read_token(tmp_path / "missing.token")
    assert token_matches(TOKEN, TOKEN) and not token_matches(TOKEN[:-1], TOKEN)
    assert (
        not token_matches(None, TOKEN)
        and not token_matches(b"x", TOKEN)
        and not token_matches("\udcff", TOKEN)
    )


def test_who_asks_for_the_token(tmp_path: Path) -> None:
    config_file = tmp_path / "ofnav.toml"
    config_file.write_text("")
    local = load_config(config_file, {})
    assert not token_needed(local)
    assert control_token(local, "gcs_control") is None and panel_token(local) is None
    assert client_token(local) is None  # no file yet: clients send none
    remote = load_config(
        config_file,
        {
            "OFNAV_LINKS_GCS_CONTROL_LISTEN": "udp/0.0.0.0:7453",
            "OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE": "true",
            "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
            "OFNAV_GROUND_GCS_ALLOW_REMOTE": "true",
        },
    )
    assert token_needed(remote)
    with pytest.raises(ConfigError, match=r"access.token_file: .* does not exist"):
        control_token(remote, "gcs_control")
    token = create_token(remote.token_path)
    assert remote.token_path == tmp_path / "access.token"
    assert control_token(remote, "gcs_control") == token and panel_token(remote) == token
    assert control_token(remote, "linkemu_control") is None  # still on loopback
    assert client_token(local) == token  # the file is there: clients send it
