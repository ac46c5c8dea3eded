"""The GCS panel asks for the access token when it has one (beyond loopback): a real panel (its viser
server and the token gate in front, on free ports of 127.0.0.1), reached over HTTP and websocket as a
browser reaches it. Without the token, or with another one, a client gets the refusal page and no
websocket (so no telemetry and no controls); with it, in the address or in the cookie the gate set,
it gets viser's page and the panel's messages."""

from __future__ import annotations

import http.client
from collections.abc import Iterator

import pytest
import viser
import websockets.exceptions
import websockets.sync.client

from ground.gcs.auth import COOKIE_NAME
from ground.gcs.panel import GcsPanel, PanelConfig
from tests.panel_rig import serving_panel

TOKEN = "5f" * 32
WRONG = "a0" * 32
SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def panel() -> Iterator[GcsPanel]:
    with serving_panel(TOKEN) as served:
        yield served


def body_of(panel: GcsPanel, path: str, headers: dict[str, str] | None = None) -> tuple[int, bytes, str]:
    assert panel.gate is not None
    connection = http.client.HTTPConnection("127.0.0.1", panel.gate.port, timeout=10.0)
    connection.request("GET", path, headers=headers or {})
    answer = connection.getresponse()
    body = answer.read()
    cookie = answer.getheader("Set-Cookie") or ""
    connection.close()
    return answer.status, body, cookie


def websocket(panel: GcsPanel, headers: dict[str, str]) -> websockets.sync.client.ClientConnection:
    assert panel.gate is not None
    return websockets.sync.client.connect(
        f"ws://127.0.0.1:{panel.gate.port}/",
        subprotocols=[websockets.typing.Subprotocol(SUBPROTOCOL)],
        additional_headers=headers,
        open_timeout=10.0,
        max_size=None,
    )


def test_a_panel_beyond_loopback_cannot_be_made_without_a_token() -> None:
    with pytest.raises(ValueError, match=r"0.0.0.0 \(not loopback\) needs an access token"):
        PanelConfig(host="0.0.0.0")
    assert PanelConfig(host="0.0.0.0", token=TOKEN).token == TOKEN
    assert TOKEN not in repr(PanelConfig(token=TOKEN))  # not in logs


def test_the_page_without_or_with_a_wrong_token_is_the_refusal(panel: GcsPanel) -> None:
    assert panel.gate is not None and panel.server is not None
    assert panel.gate.port != panel.server.get_port()  # viser behind the gate, on its own port
    assert panel.address == f"http://127.0.0.1:{panel.gate.port}"
    refused_before = panel.gate.counts.refused
    for path, headers in (
        ("/", {}),
        (f"/?token={WRONG}", {}),
        ("/?token=", {}),
        ("/", {"Cookie": f"{COOKIE_NAME}={WRONG}"}),
        (f"/?token={TOKEN[:-2]}", {}),
    ):
        status, body, cookie = body_of(panel, path, headers)
        assert status == 403, (path, headers)
        assert b"Access token required" in body and b"Viser" not in body
        assert cookie == ""
    assert panel.gate.counts.refused - refused_before == 5


def test_the_page_with_the_token_is_viser_s_and_sets_the_cookie(panel: GcsPanel) -> None:
    status, body, cookie = body_of(panel, f"/?token={TOKEN}")
    assert status == 200 and b"Viser client" in body
    assert (
        cookie.startswith(f"{COOKIE_NAME}={TOKEN};") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    )
    status, body, cookie = body_of(panel, "/", {"Cookie": f"other=1; {COOKIE_NAME}={TOKEN}"})
    assert status == 200 and b"Viser client" in body and cookie == ""


def test_the_websocket_without_or_with_a_wrong_token_is_refused(panel: GcsPanel) -> None:
    assert panel.gate is not None
    refused_before, relayed_before = panel.gate.counts.refused, panel.gate.counts.websockets
    for headers in (
        {},
        {"Cookie": f"{COOKIE_NAME}={WRONG}"},
        # the right token from another site's page (it would ride the browser's cookie)
        {"Cookie": f"{COOKIE_NAME}={TOKEN}", "Origin": "http://elsewhere.example"},
    ):
        with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
            websocket(panel, headers)
        assert refused.value.response.status_code == 403, headers
    assert panel.gate.counts.refused - refused_before == 3
    assert panel.gate.counts.websockets == relayed_before  # none reached viser


def test_the_websocket_with_the_token_gets_the_panel(panel: GcsPanel) -> None:
    assert panel.gate is not None
    origin = f"http://127.0.0.1:{panel.gate.port}"
    for headers in (
        {"Cookie": f"{COOKIE_NAME}={TOKEN}", "Origin": origin},
        {"Cookie": f"{COOKIE_NAME}={TOKEN}"},
    ):
        with websocket(panel, headers) as connection:
            assert connection.subprotocol == SUBPROTOCOL
            message = connection.recv(timeout=10.0)  # the scene and the controls, as viser sends them
            assert isinstance(message, bytes) and len(message) > 0
