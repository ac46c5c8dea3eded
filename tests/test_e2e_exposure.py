"""End to end: the system served beyond loopback, as for a tablet on the field laptop's Wi-Fi: the GCS
panel on every address (``ground.gcs_allow_remote``) and both control links listening on every address
(``links.*_control.allow_remote``), with the access token. The project's clients (``Controls``, the
panel's link emulator client) bring the token and work; a client without it, or with another, is
refused by the ground and by the link emulator and counted there; the panel refuses a page without
it. ``ofnav up`` so configured makes the token and prints the panel's address with it. Every request
goes to 127.0.0.1: nothing is sent to another address."""

from __future__ import annotations

import http.client
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ofnav.launch import ROOT
from protocol.runtime.config import SIGNING_KEY_BYTES, write_signing_key
from protocol.runtime.control import ControlClient, ControlError, gcs_status_key, linkemu_control_key
from protocol.runtime.link_requests import LinkRequest
from protocol.runtime.token import create_token, read_token
from tests.e2e_system import LINK_COUNT, System, local_endpoints, mavlink_endpoints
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


def test_up_makes_the_token_and_prints_the_panel_s_address_with_it(tmp_path: Path) -> None:
    """``ofnav up`` with the panel on every address: no token yet, so it makes one, and prints the
    address a tablet opens, with the token (as Jupyter prints its own)."""
    key = tmp_path / "radio.key"
    write_signing_key(key, os.urandom(SIGNING_KEY_BYTES))
    token_file = tmp_path / "access.token"
    env = {
        **os.environ,
        **local_endpoints(free_udp_ports(LINK_COUNT)),
        **mavlink_endpoints(free_udp_ports(3)),
        "OFNAV_RADIO_KEY_FILE": str(key),
        "OFNAV_ACCESS_TOKEN_FILE": str(token_file),
        "OFNAV_ONBOARD_PARAMETERS_FILE": str(tmp_path / "parameters.parm"),
        "OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "true",  # the flight is not what is tested
        "OFNAV_GROUND_GCS_HOST": "0.0.0.0",
        "OFNAV_GROUND_GCS_ALLOW_REMOTE": "true",
        "OFNAV_GROUND_GCS_PORT": str(free_tcp_port()),
        "PYTHONPATH": str(ROOT),
    }
    up = subprocess.Popen(
        [sys.executable, "-m", "ofnav", "up", "--out", str(tmp_path / "logs")],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    try:
        assert up.stdout is not None
        for line in up.stdout:  # ends when `ofnav up` does (then the assertions below say why)
            lines.append(line.rstrip("\n"))
            if "Ctrl-C stops everything" in line:
                break
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(timeout=60.0)
    output = "\n".join(lines)
    token = read_token(token_file)
    assert f"no access token yet: created {token_file}" in output, output
    (panel,) = [line for line in lines if line.startswith("GCS web panel:")]
    port = env["OFNAV_GROUND_GCS_PORT"]
    assert panel == f"GCS web panel: http://{socket.gethostname()}:{port}/?token={token}", output
