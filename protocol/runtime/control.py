"""Control requests between processes and their operators: JSON in, JSON out, over a Zenoh query.

Two control links exist besides the vehicle's links (each its own session, never the radio): the link
emulator's (``ofnav link ...`` and the GCS cut, impair and read the radio) and the ground process's
(operator commands and the ground's view of the vehicle, for the tests, the benchmark and the GCS
panel). A request is a JSON object that the server parses into a typed request
(:mod:`protocol.runtime.operator_requests`, :mod:`protocol.runtime.link_requests`); the reply is a
dataclass, sent as a JSON object with ``"ok": true`` and its fields (:mod:`protocol.runtime.json_dataclass`),
or ``"ok": false`` and an ``"error"`` saying why. A payload that is not a JSON object, or whose request
does not parse, is answered with the error and counted, never a crash.

Access: a server listening beyond loopback is given the access token (:mod:`protocol.runtime.token`)
and takes only the requests that carry it, as a ``"token"`` key of the JSON object; any other is
answered ``"ok": false`` with the reason, counted as ``refused``, and never reaches the parser or the
handler. A client sends the token when it has one; a server that does not ask ignores the key.

Keys: ``ofnav/<vehicle>/linkemu/control`` (requests; also accepted as plain puts),
``ofnav/<vehicle>/linkemu/status`` (the emulator's status, published every second),
``ofnav/<vehicle>/gcs/command`` and ``ofnav/<vehicle>/gcs/status`` (requests); the fault requests
(:class:`protocol.faults.FaultRequest`, answered with a :class:`protocol.faults.FaultStatus`) on
``ofnav/<vehicle>/sim/faults``, ``ofnav/<vehicle>/onboard/faults`` and ``ofnav/<vehicle>/launcher/faults``,
each on its process's own control link (``links.sim_control``, ``links.onboard_control``,
``links.launcher_control``).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from protocol.runtime.arguments import RequestError
from protocol.runtime.config import ZenohSection
from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.shutdown import CLOSE_TIMEOUT_S
from protocol.runtime.token import token_matches
from protocol.runtime.zenoh_bus import close_sessions, open_session
from protocol.topics import Topics

RequestT = TypeVar("RequestT")
ReplyT = TypeVar("ReplyT")
#: Runs a function on the owner's thread (the runner's inbox, the link emulator's loop).
Enqueue = Callable[[str, Callable[[], None]], None]


def linkemu_control_key(topics: Topics) -> str:
    return f"ofnav/{topics.vehicle}/linkemu/control"


def linkemu_status_key(topics: Topics) -> str:
    return f"ofnav/{topics.vehicle}/linkemu/status"


def gcs_command_key(topics: Topics) -> str:
    return f"ofnav/{topics.vehicle}/gcs/command"


def gcs_status_key(topics: Topics) -> str:
    return f"ofnav/{topics.vehicle}/gcs/status"


#: The request's key that carries the access token.
TOKEN_KEY = "token"


def sim_faults_key(topics: Topics) -> str:
    """The simulator's fault requests (its sensors and camera; :mod:`protocol.faults`)."""
    return f"ofnav/{topics.vehicle}/sim/faults"


def onboard_faults_key(topics: Topics) -> str:
    """The flight software's fault requests (its CPU starvation)."""
    return f"ofnav/{topics.vehicle}/onboard/faults"


def launcher_faults_key(topics: Topics) -> str:
    """The launcher's fault requests (``ofnav up``: the ground process's restart)."""
    return f"ofnav/{topics.vehicle}/launcher/faults"


class ControlError(RuntimeError):
    """A control request that got no answer, or an answer that says it failed."""


class AccessError(ValueError):
    """A request without the access token the server asks for, or with another one."""


def decode_request(payload: bytes) -> dict[str, Any]:
    """The request in ``payload``; ValueError saying what is wrong with it."""
    try:
        body = json.loads(payload.decode("utf-8"))
    except ValueError as error:  # not UTF-8, not JSON, or a number of more digits than Python reads
        raise ValueError(f"not JSON: {error}") from None
    except RecursionError:
        raise ValueError("not JSON: nested deeper than the parser goes") from None
    if not isinstance(body, dict):
        raise ValueError(f"a request is a JSON object, got {type(body).__name__}")
    return body


def encode(body: dict[str, Any]) -> bytes:
    return json.dumps(body, separators=(",", ":"), default=str).encode()


class ControlServer(Generic[RequestT]):
    """Answers the requests on one key, running ``handler`` on the owner's thread. It closes with its
    session, which its owner closes (a process's sessions close within a bound:
    :meth:`protocol.runtime.process.RealtimeProcess.close`).

    Args:
        session: the control link's session.
        key: the request key.
        parse: the JSON object -> the typed request (RequestError or ValueError: refused, the reason
            in the reply).
        handler: request -> reply, a dataclass (an exception becomes an error reply).
        enqueue: runs a function on the owner's thread.
        accept_puts: also take plain puts on ``key`` as requests (no reply).
        token: the access token every request must carry (None: none asked for; a ``token`` key is
            then ignored).

    Attributes:
        requests, bad_requests, failed: requests handled, refused as malformed, whose handler raised.
        refused: requests without the right token (neither parsed nor handled).
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        parse: Callable[[dict[str, Any]], RequestT],
        handler: Callable[[RequestT], object],
        enqueue: Enqueue,
        *,
        accept_puts: bool = False,
        token: str | None = None,
    ) -> None:
        self.key = key
        self._token = token
        self._parse = parse
        self._handler = handler
        self._enqueue = enqueue
        self._lock = threading.Lock()
        self.requests = 0
        self.bad_requests = 0
        self.failed = 0
        self.refused = 0
        self._queryable = session.declare_queryable(key, self._on_query)
        self._subscriber = session.declare_subscriber(key, self._on_put) if accept_puts else None

    def _count(self, name: str) -> None:
        with self._lock:
            setattr(self, name, getattr(self, name) + 1)

    def _read(self, payload: bytes) -> RequestT:
        """The typed request in ``payload``; AccessError without the right token, ValueError
        (RequestError) saying what is wrong."""
        body = decode_request(payload)
        given = body.pop(TOKEN_KEY, None)
        if self._token is not None and not token_matches(given, self._token):
            missing = "carries no access token" if given is None else "carries the wrong access token"
            raise AccessError(
                f"refused: the request {missing}; send the one in access.token_file as {TOKEN_KEY!r}"
            )
        return self._parse(body)

    def _on_query(self, query: zenoh.Query) -> None:
        # A Zenoh thread: parse, then hand over to the owner's thread.
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            request = self._read(payload)
        except AccessError as error:
            self._count("refused")
            self._reply(query, {"ok": False, "error": str(error)})
            return
        except ValueError as error:
            self._count("bad_requests")
            self._reply(query, {"ok": False, "error": str(error)})
            return
        self._enqueue(self.key, lambda: self._reply(query, self._handle(request)))

    def _on_put(self, sample: zenoh.Sample) -> None:
        try:
            request = self._read(sample.payload.to_bytes())
        except AccessError:
            self._count("refused")
            return
        except ValueError:
            self._count("bad_requests")
            return

        def handle() -> None:
            self._handle(request)  # a put has no asker to reply to

        self._enqueue(self.key, handle)

    def _handle(self, request: RequestT) -> dict[str, Any]:
        self._count("requests")
        try:
            reply = self._handler(request)
        except ValueError as error:  # RequestError among them: the request cannot be carried out
            self._count("failed")
            return {"ok": False, "error": str(error)}
        except Exception as error:  # a bug, not the asker's fault: say so rather than leave it waiting
            self._count("failed")
            return {"ok": False, "error": f"internal error: {type(error).__name__}: {error}"}
        body = to_json(reply)
        if not isinstance(body, dict):
            raise TypeError(f"a reply is a dataclass, got {type(reply).__name__}")
        return {"ok": True, **body}

    def _reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        try:
            query.reply(self.key, encode(body))
        except zenoh.ZError:
            pass  # the asker went away
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stubs leave drop() untyped

    def counts(self) -> dict[str, int]:
        return {
            "requests": self.requests,
            "bad_requests": self.bad_requests,
            "failed": self.failed,
            "refused": self.refused,
        }


class ControlClient:
    """Sends requests to a control link.

    Args:
        endpoint: the control link's endpoint (``links.<name>.connect``).
        settings: Zenoh session settings.
        token: the access token, sent with every request (None: none).
    """

    def __init__(self, endpoint: str, settings: ZenohSection | None = None, token: str | None = None) -> None:
        self.endpoint = endpoint
        self._token = token
        self.session = open_session([], [endpoint], settings)

    def ask(self, key: str, body: dict[str, Any], reply_type: type[ReplyT], timeout_s: float = 3.0) -> ReplyT:
        """The reply to ``body`` as ``reply_type``; ControlError when nobody answers within
        ``timeout_s``, the answer is an error, or it does not read as ``reply_type``."""
        answer = self.request(key, body, timeout_s)
        answer.pop("ok", None)
        try:
            return from_json(reply_type, answer)
        except RequestError as error:
            raise ControlError(f"{key}: the reply does not read as {reply_type.__name__}: {error}") from None

    def request(self, key: str, body: dict[str, Any], timeout_s: float = 3.0) -> dict[str, Any]:
        """The reply to ``body``, as JSON; ControlError when nobody answers within ``timeout_s`` or the
        answer is an error."""
        if self._token is not None:
            body = {**body, TOKEN_KEY: self._token}
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ControlError(f"no answer on {key} at {self.endpoint} within {timeout_s:.1f} s")
            for reply in self.session.get(key, payload=encode(body), timeout=remaining):
                result = reply.result
                if isinstance(result, zenoh.ReplyError):
                    # Someone got the request but did not answer in time: asking again could do
                    # twice what was asked once.
                    raise ControlError(f"{key} at {self.endpoint}: {result.payload.to_string()}")
                answer = json.loads(result.payload.to_bytes())
                if not isinstance(answer, dict):
                    raise ControlError(f"{key} at {self.endpoint}: a reply is a JSON object, got {answer!r}")
                if not answer.get("ok", False):
                    raise ControlError(answer.get("error", "request failed"))
                return answer
            # No queryable yet (the session is still connecting): ask again.
            time.sleep(0.05)

    def close(self) -> bool:
        """Close the session within CLOSE_TIMEOUT_S; False, said on stderr, when its close did not return
        (it is left closing on a daemon thread, which does not hold the program)."""
        name = f"control client {self.endpoint}"
        if close_sessions({name: self.session}, CLOSE_TIMEOUT_S):
            print(
                f"{name}: close_timeout: the Zenoh session did not close within {CLOSE_TIMEOUT_S:g} s",
                file=sys.stderr,
                flush=True,
            )
            return False
        return True

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
