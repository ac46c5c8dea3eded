"""The GCS panel's door when it is served beyond loopback: an HTTP and websocket front that asks for the
access token (:mod:`protocol.runtime.token`) before a browser gets anything of the panel.

viser serves its page and its websocket on one port and has no hook on either before a client gets
the scene and the controls; so the panel's viser server binds loopback on a free port, and this gate
binds ``ground.gcs_host``:``gcs_port`` and passes on what carries the token:

- the token comes as ``?token=...`` in the address (as ``ofnav up`` prints it) or in the cookie the
  gate sets when it first sees it there (the page's websocket, its reloads and links carry it);
- a request without it, or with another one, gets 403 and a page saying where the token is, and is
  counted; a websocket handshake without it fails the same way, so that client gets no telemetry and
  no controls;
- a websocket whose ``Origin`` is another site than the one it connects to is refused too (a page of
  another site in the same browser would otherwise ride the cookie);
- the rest is relayed as it is: the page by HTTP GET, the websocket message by message both ways.

Tokens are compared in constant time. The gate has its own thread and asyncio loop (the panel's
loop and viser's are untouched); when the port is taken it takes the next free one, as viser does.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import http.client
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

import websockets.asyncio.client
import websockets.asyncio.server
import websockets.exceptions
from websockets.datastructures import Headers
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from protocol.runtime.token import token_matches

#: The cookie that carries the token after the first page.
COOKIE_NAME = "ofnav_token"
#: The largest websocket message relayed (viser's own limit) [bytes].
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
#: Ports tried after the configured one when it is taken.
PORT_ATTEMPTS = 100
#: At most one refusal a second is logged (each is counted): a stranger cannot flood the log.
REFUSAL_LOG_PERIOD_S = 1.0
#: How long the gate waits for viser to answer [s].
BACKEND_TIMEOUT_S = 10.0
#: Response headers of viser's that are the relay's own business, not passed on.
_HOP_HEADERS = frozenset({"connection", "keep-alive", "transfer-encoding", "upgrade"})
_REFUSED_PAGE = (
    "<!doctype html><html><head><meta charset='utf-8'><title>ofnav GCS: token required</title></head>"
    "<body style='font-family:sans-serif;max-width:40em;margin:3em auto'>"
    "<h1>Access token required</h1><p>This panel flies a vehicle, so it asks for its access token. "
    "Open the address <code>ofnav up</code> printed (<code>http://host:port/?token=...</code>); the "
    "token is in the file <code>access.token_file</code> names (default <code>config/access.token</code>)."
    "</p></body></html>"
)

EventSink = Callable[..., None]


@dataclass
class GateCounts:
    """Attributes:
    pages: HTTP requests relayed.
    websockets: websocket sessions relayed.
    refused: requests (HTTP or websocket) without the right token, or from another site (logged as
        ``gcs_refused`` at most once a second, with the count so far).
    backend_errors: requests viser did not answer.
    """

    pages: int = 0
    websockets: int = 0
    refused: int = 0
    backend_errors: int = 0


def given_token(request: Request) -> str | None:
    """The token a request carries: ``?token=`` first, else the cookie; None when neither."""
    query = parse_qs(urlsplit(request.path).query)
    if "token" in query:
        return query["token"][0]
    for header in request.headers.get_all("Cookie"):
        cookie: SimpleCookie = SimpleCookie()
        with contextlib.suppress(CookieError):
            cookie.load(header)
        if COOKIE_NAME in cookie:
            return cookie[COOKIE_NAME].value
    return None


def same_site(request: Request) -> bool:
    """Whether a websocket handshake comes from a page of the host it connects to (no ``Origin``: not
    a browser page, whose requests always carry one)."""
    origin = request.headers.get("Origin")
    if origin is None:
        return True
    return urlsplit(origin).netloc.lower() == (request.headers.get("Host") or "").lower()


class TokenGate:
    """The front of one panel (module docstring).

    Args:
        host, port: where browsers connect (``ground.gcs_host``, ``ground.gcs_port``).
        backend_port: where the panel's viser server listens on 127.0.0.1.
        token: the access token.
        on_event: logs an event (name, fields); thread-safe.
    """

    def __init__(
        self, host: str, port: int, backend_port: int, token: str, on_event: EventSink | None = None
    ) -> None:
        self.host = host
        self.port = port
        self._backend_port = backend_port
        self._token = token
        self._log = on_event or (lambda event, **fields: None)
        self.counts = GateCounts()
        self._refusal_logged_s = -math.inf
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._serve, name="gcs-gate", daemon=True)

    def start(self) -> int:
        """Bind and serve; returns the port bound. OSError when no port could be bound."""
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise self._error
        return self.port

    def stop(self) -> None:
        if self._loop is not None and self._stopped is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    # --- the gate's thread ---------------------------------------------------------------------------

    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stopped = asyncio.Event()
        server = None
        error: OSError | None = None
        for port in range(self.port, min(self.port + PORT_ATTEMPTS, 65536)):
            try:
                server = await websockets.asyncio.server.serve(
                    self._relay,
                    self.host,
                    port,
                    process_request=self._check,
                    select_subprotocol=lambda _, offered: next((Subprotocol(p) for p in offered), None),
                    max_size=MAX_MESSAGE_BYTES,
                    compression=None,
                )
            except OSError as failed:
                error = error or failed
                continue
            self.port = int(server.sockets[0].getsockname()[1]) if server.sockets else port
            break
        if server is None:
            self._error = error or OSError(f"no free port from {self.port}")
            self._ready.set()
            return
        self._ready.set()
        try:
            await self._stopped.wait()
        finally:
            server.close()
            await server.wait_closed()

    async def _check(
        self, connection: websockets.asyncio.server.ServerConnection, request: Request
    ) -> Response | None:
        """Refuse a request without the token; relay a page; let a websocket through to :meth:`_relay`."""
        token = given_token(request)
        websocket = (request.headers.get("Upgrade") or "").lower() == "websocket"
        if not token_matches(token, self._token) or (websocket and not same_site(request)):
            self.counts.refused += 1
            why = "no token" if token is None else "wrong token"
            if websocket and token_matches(token, self._token):
                why = "another site's page"
            now_s = time.monotonic()
            if now_s - self._refusal_logged_s >= REFUSAL_LOG_PERIOD_S:
                self._refusal_logged_s = now_s
                self._log(
                    "gcs_refused",
                    client=_peer(connection),
                    why=why,
                    websocket=websocket,
                    refused=self.counts.refused,
                )
            return _page(http.HTTPStatus.FORBIDDEN, _REFUSED_PAGE.encode())
        if websocket:
            return None
        path = urlsplit(request.path).path or "/"
        try:
            status, reason, headers, body = await asyncio.to_thread(
                self._fetch, path, request.headers.get("Accept-Encoding", "")
            )
        except (OSError, http.client.HTTPException) as error:
            self.counts.backend_errors += 1
            self._log("gcs_backend_error", error=str(error))
            return _page(http.HTTPStatus.BAD_GATEWAY, b"the panel did not answer")
        self.counts.pages += 1
        if "token" in parse_qs(urlsplit(request.path).query):
            # The page's websocket and its reloads come without the query: they carry the cookie.
            headers["Set-Cookie"] = f"{COOKIE_NAME}={self._token}; Path=/; HttpOnly; SameSite=Strict"
        return Response(status, reason, headers, body)

    def _fetch(self, path: str, accept_encoding: str) -> tuple[int, str, Headers, bytes]:
        """GET ``path`` from viser (on a worker thread: http.client blocks)."""
        connection = http.client.HTTPConnection("127.0.0.1", self._backend_port, timeout=BACKEND_TIMEOUT_S)
        try:
            connection.request("GET", path, headers={"Accept-Encoding": accept_encoding})
            answer = connection.getresponse()
            body = answer.read()
            headers = Headers((k, v) for k, v in answer.getheaders() if k.lower() not in _HOP_HEADERS)
            return answer.status, answer.reason, headers, body
        finally:
            connection.close()

    async def _relay(self, downstream: websockets.asyncio.server.ServerConnection) -> None:
        """One browser's websocket, relayed to viser's and back until either closes."""
        self.counts.websockets += 1
        offered = [downstream.subprotocol] if downstream.subprotocol is not None else None
        try:
            upstream = await websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{self._backend_port}/",
                subprotocols=offered,
                max_size=MAX_MESSAGE_BYTES,
                compression=None,
                open_timeout=BACKEND_TIMEOUT_S,
            )
        except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as error:
            self.counts.backend_errors += 1
            self._log("gcs_backend_error", error=str(error))
            await downstream.close(1011, "the panel did not answer")
            return
        async with upstream:
            pumps = [
                asyncio.create_task(_pump(downstream, upstream)),
                asyncio.create_task(_pump(upstream, downstream)),
            ]
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
            for pump in pumps:
                pump.cancel()
            await asyncio.gather(*pumps, return_exceptions=True)
            # Whichever side closed, the other is told with its code (viser's version check among them).
            code = upstream.close_code or downstream.close_code
            reason = upstream.close_reason or downstream.close_reason or ""
            # 1005 and 1006 say that no close frame came: they are not for sending.
            await downstream.close(code if code is not None and code not in (1005, 1006) else 1000, reason)


async def _pump(
    source: websockets.asyncio.server.ServerConnection | websockets.asyncio.client.ClientConnection,
    sink: websockets.asyncio.server.ServerConnection | websockets.asyncio.client.ClientConnection,
) -> None:
    with contextlib.suppress(websockets.exceptions.ConnectionClosed):
        async for message in source:
            await sink.send(message)


def _page(status: http.HTTPStatus, body: bytes) -> Response:
    headers = Headers({"Content-Type": "text/html; charset=utf-8", "Content-Length": str(len(body))})
    return Response(status.value, status.phrase, headers, body)


def _peer(connection: websockets.asyncio.server.ServerConnection) -> str:
    address = connection.remote_address
    return f"{address[0]}:{address[1]}" if address else "?"
