"""End to end: the system served beyond loopback, as for a tablet on the field laptop's Wi-Fi: the GCS
panel on every address (``ground.gcs_allow_remote``) and both control links listening on every address
(``links.*_control.allow_remote``), with the access token. The project's clients (``Controls``, the
panel's link emulator client) bring the token and work; a client without it, or with another, is
refused by the ground and by the link emulator and counted there; the panel refuses a page without
it. Every request goes to 127.0.0.1: nothing is sent to another address."""

from __future__ import annotations

import http.client
import time
from collections.abc import Iterator
from typing import Any

import pytest

from protocol.runtime.control import ControlClient, ControlError, gcs_status_key, linkemu_control_key
from protocol.runtime.link_requests import LinkRequest
from protocol.runtime.token import create_token
from tests.e2e_system import System
from tests.gcs_browser import free_tcp_port
from tests.udp_ports import free_udp_ports

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    out = tmp_path_factory.mktemp("exposure")
    token_file = out / "access.token"
    create_token(token_file)
    gcs, linkemu = free_udp_ports(2)
    env = {
        "OFNAV_ACCESS_TOKEN_FILE": str(token_file),
        "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
        "OFNAV_GROUND_GCS_ALLOW_REMOTE": "true",
        "OFNAV_GROUND_GCS_PORT": str(free_tcp_port()),
        "OFNAV_LINKS_GCS_CONTROL_LISTEN": f"udp/0.0.0.0:{gcs}",
        "OFNAV_LINKS_GCS_CONTROL_CONNECT": f"udp/127.0.0.1:{gcs}",
        "OFNAV_LINKS_GCS_CONTROL_ALLOW_REMOTE": "true",
        "OFNAV_LINKS_LINKEMU_CONTROL_LISTEN": f"udp/0.0.0.0:{linkemu}",
        "OFNAV_LINKS_LINKEMU_CONTROL_CONNECT": f"udp/127.0.0.1:{linkemu}",
        "OFNAV_LINKS_LINKEMU_CONTROL_ALLOW_REMOTE": "true",
    }
    with System(out, env=env, truth_estimator=True) as running:  # the flight is not what is tested
        yield running


def page_status(port: int, path: str) -> int:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10.0)
    try:
        connection.request("GET", path)
        answer = connection.getresponse()
        answer.read()
        return answer.status
    finally:
        connection.close()


def test_the_project_s_clients_bring_the_token_and_strangers_are_refused(system: System) -> None:
    links = system.config.links
    token = system.config.token_path.read_text().strip()
    # Controls (started the system and saw it flyable) carries the token: both servers answer it.
    assert system.ctl.ground_status().vehicle.mode is not None
    assert system.ctl.link(LinkRequest.status()).directions["uplink"].settings.cut is False
    refusals = {None: "carries no access token", "0f" * 32: "carries the wrong access token"}
    asks: tuple[tuple[str, str, dict[str, Any]], ...] = (
        (links.gcs_control.connect, gcs_status_key(system.ctl.topics), {}),
        (links.linkemu_control.connect, linkemu_control_key(system.ctl.topics), LinkRequest.cut().to_json()),
    )
    for stranger, reason in refusals.items():
        for endpoint, key, body in asks:
            with (
                ControlClient(endpoint, system.config.zenoh, stranger) as client,
                pytest.raises(ControlError, match=f"refused: the request {reason}"),
            ):
                client.request(key, body, timeout_s=10.0)  # a new session: connecting may take a while
    # Nothing was cut, and each server counted the strangers (the panel's own polls went through).
    assert system.ctl.link(LinkRequest.status()).directions["uplink"].settings.cut is False
    since = time.monotonic_ns()
    ground = system.wait_status("ground", lambda e: True, 10.0, since)["control"][
        gcs_status_key(system.ctl.topics)
    ]
    assert ground["refused"] == len(refusals) and ground["requests"] > 0
    emu = system.wait_status("linkemu", lambda e: True, 10.0, since)["control"]
    assert emu["refused"] == len(refusals) and emu["requests"] > 2  # the panel's polls, Controls' requests
    # The panel on every address: a page without the token, or with another, is the refusal.
    address = system.last_logged("ground", "ready")["gcs_panel"]
    assert address.startswith("http://0.0.0.0:")
    port = int(address.rsplit(":", 1)[1])
    assert page_status(port, "/") == 403
    assert page_status(port, "/?token=" + "0f" * 32) == 403
    assert page_status(port, f"/?token={token}") == 200
    # The panel's figures in the ground's status count the refused pages (updated once a second).
    deadline = time.monotonic() + 10.0
    while (figures := system.ctl.ground_status().gcs or {}).get("access_refused", 0) < 2:
        assert time.monotonic() < deadline, f"the panel's figures: {figures}"
        time.sleep(0.2)
    assert figures["access_pages"] >= 1
