"""What every real-time process has: its configuration, clock, event log, inbox, one Zenoh session per
link, and the runner that drives its node.

A process's life, as its event log tells it: ``starting``, a ``link_open`` per session, ``ready`` once
every session is open and the runner starts, ``link`` each time a link's peer comes or goes, ``status``
every ``realtime.status_period_s`` (CPU time, link states, the runner's counts, the node's figures),
``stopped`` on SIGINT or SIGTERM with the final counts and the latency summaries, then ``closed`` with
the sessions closed and how long that took. A fatal problem
(a bad configuration, an endpoint that cannot be bound) is a ``failed`` event with the reason, also
printed on stderr, and exit status 2.

Shutting down is bounded (:mod:`protocol.runtime.shutdown`): the sessions close together within
``CLOSE_TIMEOUT_S`` (2 s), a session that does not is a ``close_timeout`` event and is left behind, and
the process then exits with status 3 without waiting for it; from the request to stop, the whole
shutdown has ``SHUTDOWN_BOUND_S`` (6 s), after which a ``shutdown_timeout`` event says where the main
thread was and the process ends with status 3. A clean stop exits with 0.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import zenoh

from protocol.runtime.clock import WallClock
from protocol.runtime.config import ConfigError, OfnavConfig, load_config
from protocol.runtime.control import ControlServer
from protocol.runtime.eventlog import EventLog
from protocol.runtime.node import Node, PeriodicTask
from protocol.runtime.realtime import (
    Delivery,
    Inbox,
    RealTimeRunner,
    RunnerHooks,
    StrictClock,
    install_stop_signals,
)
from protocol.runtime.shutdown import (
    CLOSE_TIMEOUT_S,
    EXIT_SHUTDOWN_TIMEOUT,
    SHUTDOWN_BOUND_S,
    ShutdownWatchdog,
)
from protocol.runtime.zenoh_bus import LinkWatch, ZenohBus, close_sessions, init_zenoh_logging, open_session
from protocol.topics import Topics

StatusSource = Callable[[], dict[str, Any]]
RequestT = TypeVar("RequestT")


class ProcessError(RuntimeError):
    """A problem the process cannot run with (the message says what and where)."""


def parse_process_args(name: str, argv: Sequence[str] | None, description: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=f"python -m {name}", description=description)
    parser.add_argument("--config", help="configuration file (default $OFNAV_CONFIG or config/ofnav.toml)")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: on a signal)")
    parser.add_argument(
        "--out",
        type=Path,
        help="where the process writes what it records (the ground: its tlog and frames; default: nothing)",
    )
    return parser.parse_args(argv)


class RealtimeProcess:
    """One process of the real-time system.

    Args:
        name: the process name (``sim``, ``onboard``, ``ground``, ``linkemu``).
        config: the system's configuration.
    """

    def __init__(self, name: str, config: OfnavConfig) -> None:
        init_zenoh_logging()
        self.name = name
        self.config = config
        self._wall = WallClock()
        self.clock = StrictClock(self._wall)
        self.log = EventLog(name, self.clock)
        self.inbox = Inbox()
        self.topics = Topics(config.vehicle.id)
        self.sessions: dict[str, zenoh.Session] = {}
        self.buses: dict[str, ZenohBus] = {}
        self.watches: dict[str, LinkWatch] = {}
        self.servers: dict[str, ControlServer[Any]] = {}  # each server its own request type
        self.runner: RealTimeRunner | None = None
        self._status_sources: list[StatusSource] = []
        self._started_wall = time.monotonic()
        #: Armed when the process is asked to stop (or its run ends): ends it after SHUTDOWN_BOUND_S.
        self.watchdog = ShutdownWatchdog(SHUTDOWN_BOUND_S, self._shutdown_timed_out)
        #: False once a session did not close within CLOSE_TIMEOUT_S.
        self.closed_cleanly = True
        self.log.event("starting", pid=os.getpid(), config=str(config.path) if config.path else None)

    # --- links -------------------------------------------------------------------------------------

    def open_session(
        self, name: str, *, listen: Iterable[str] = (), connect: Iterable[str] = ()
    ) -> zenoh.Session:
        """Open the session of link ``name`` and follow its peers; ProcessError if it cannot be opened."""
        listen, connect = list(listen), list(connect)
        try:
            session = open_session(listen, connect, self.config.zenoh)
        except zenoh.ZError as error:
            where = ", ".join(f"listen {e}" for e in listen) or ", ".join(f"connect {e}" for e in connect)
            raise ProcessError(f"link {name}: cannot open the Zenoh session ({where}): {error}") from None
        self.sessions[name] = session
        self.watches[name] = LinkWatch(session, name, self._on_link_change)
        self.log.event("link_open", link=name, listen=listen, connect=connect)
        return session

    def open_link(self, name: str, *, listen: Iterable[str] = (), connect: Iterable[str] = ()) -> ZenohBus:
        """Open link ``name`` as a bus whose deliveries go to this process's inbox."""
        session = self.open_session(name, listen=listen, connect=connect)
        bus = ZenohBus(session, self.inbox, self.topics, name, probes=self.config.realtime.latency_probes)
        self.buses[name] = bus
        return bus

    def serve(
        self,
        link: str,
        key: str,
        parse: Callable[[dict[str, Any]], RequestT],
        handler: Callable[[RequestT], object],
        *,
        accept_puts: bool = False,
        token: str | None = None,
    ) -> ControlServer[RequestT]:
        """Answer control requests on ``key`` (link ``link``): ``parse`` reads each (on Zenoh's
        thread), ``handler`` answers it with a dataclass (on the runner's thread); with ``token``,
        only the requests that carry it (:mod:`protocol.runtime.token`)."""
        server = ControlServer(
            self.sessions[link], key, parse, handler, self._enqueue, accept_puts=accept_puts, token=token
        )
        self.servers[key] = server
        return server

    def _enqueue(self, key: str, function: Callable[[], None]) -> None:
        self.inbox.put(Delivery(key, lambda f: f(), function, time.monotonic_ns()))

    def _on_link_change(self, name: str, up: bool, peer: str, peers: int) -> None:
        self.log.event("link", link=name, state="up" if up else "down", peer=peer, peers=peers)

    def links_up(self) -> dict[str, bool]:
        return {name: watch.up for name, watch in self.watches.items()}

    # --- status ------------------------------------------------------------------------------------

    def add_status(self, source: StatusSource) -> None:
        """Add ``source()``'s figures to every status line."""
        self._status_sources.append(source)

    def status(self, *, latency: bool = False) -> dict[str, Any]:
        fields: dict[str, Any] = {
            "cpu_s": round(time.process_time(), 3),
            "uptime_s": round(time.monotonic() - self._started_wall, 3),
            "links": self.links_up(),
            "buses": {name: bus.counts() for name, bus in self.buses.items()},
        }
        if self.servers:
            fields["control"] = {key: s.counts() for key, s in self.servers.items()}
        if self.runner is not None:
            fields["runner"] = self.runner.stats(latency)
        for source in self._status_sources:
            fields.update(source())
        return fields

    # --- running -----------------------------------------------------------------------------------

    def run(
        self,
        node: Node,
        *,
        catch_up: Iterable[str] = (),
        extra_tasks: Iterable[PeriodicTask] = (),
        hooks: RunnerHooks | None = None,
        duration_s: float | None = None,
        ready: dict[str, Any] | None = None,
    ) -> int:
        """Run ``node`` until SIGINT or SIGTERM (or ``duration_s``); log ``ready`` first and ``stopped``
        last; close every session. Returns the exit status (0)."""
        hooks = hooks or RunnerHooks()
        if hooks.on_error is None:
            hooks.on_error = lambda where, text: self.log.error(f"exception in {where}", traceback=text)
        status_task = PeriodicTask(
            "status",
            round(self.config.realtime.status_period_s * 1e6),
            lambda now: self.log.event("status", **self.status()),
            # The first status one period after the start, not at once.
            phase_us=round(self.config.realtime.status_period_s * 1e6) - 1,
        )
        self.runner = RealTimeRunner(
            node,
            self.clock,
            self.inbox,
            extra_tasks=[*extra_tasks, status_task],
            catch_up=catch_up,
            late_message_us=round(self.config.realtime.late_message_ms * 1000),
            hooks=hooks,
        )
        runner = self.runner

        def stop() -> None:
            self.watchdog.arm()
            runner.stop()

        restore = install_stop_signals(stop)
        try:
            self.log.event(
                "ready",
                pid=os.getpid(),
                clock_origin_mono_ns=time.monotonic_ns() - self._wall.now_us() * 1000,
                links={name: {"up": w.up} for name, w in self.watches.items()},
                **(ready or {}),
            )
            self.runner.run(duration_s)
        finally:
            self.watchdog.arm()
            restore()
            self.log.event("stopped", **self.status(latency=True))
            self.close()
        return 0 if self.closed_cleanly else EXIT_SHUTDOWN_TIMEOUT

    def close(self) -> None:
        """Close every session (Zenoh keeps a process alive until its sessions are closed), together and
        within CLOSE_TIMEOUT_S; a session that does not close is a ``close_timeout`` event, and the
        process then ends with status 3 as soon as its main code is done, not waiting for that session.
        Closing starts the shutdown's bound (the watchdog)."""
        self.watchdog.arm()
        sessions, self.sessions = self.sessions, {}
        if not sessions:
            return
        started = time.monotonic()
        hung = close_sessions(sessions, CLOSE_TIMEOUT_S)
        for name in hung:
            self.log.event("close_timeout", session=name, timeout_s=CLOSE_TIMEOUT_S)
        self.log.event(
            "closed",
            sessions=[n for n in sessions if n not in hung],
            close_s=round(time.monotonic() - started, 3),
        )
        if hung and self.closed_cleanly:
            self.closed_cleanly = False
            # After the main code and the threads, before the interpreter tears down the modules (where
            # the session left behind would be dropped, and could block again).
            atexit.register(_end_now, EXIT_SHUTDOWN_TIMEOUT)

    def _shutdown_timed_out(self, elapsed_s: float, main_thread: str) -> None:
        self.log.event(
            "shutdown_timeout",
            bound_s=SHUTDOWN_BOUND_S,
            elapsed_s=round(elapsed_s, 3),
            main_thread=main_thread,
            exit_status=EXIT_SHUTDOWN_TIMEOUT,
        )


def _end_now(status: int) -> None:
    """End the process with ``status`` at once (what is buffered on stdout and stderr written first)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(status)


def fail(name: str, reason: str, log: EventLog | None = None) -> NoReturn:
    """Report a fatal problem (stderr and, when there is one, the event log) and exit with status 2."""
    if log is not None:
        log.event("failed", reason=reason)
    else:
        EventLog(name, WallClock()).event("failed", reason=reason)
    print(f"{name}: {reason}", file=sys.stderr, flush=True)
    raise SystemExit(2)


def load_or_fail(name: str, path: str | None) -> OfnavConfig:
    """The configuration, or a clear exit when it is bad."""
    try:
        return load_config(path)
    except ConfigError as error:
        fail(name, str(error))
