"""Starts, watches and stops the processes of the real-time system (``ofnav up``, the end-to-end tests,
the latency benchmark).

Each process (``sim``, ``linkemu``, ``onboard``, ``ground``) runs as ``python -m <module>`` from the
repository root with the given configuration and environment overrides. Its stdout is its JSON-line
event log: the launcher copies it to ``<out>/<name>.jsonl`` and keeps the events in memory; stderr goes
to ``<out>/<name>.stderr``; what a process records goes there too (``--out``: the ground's
``ground.tlog`` and ``ground.frames``). A process is *ready* when it logs ``ready``.

No orphans: each child is in its own process group (a Ctrl-C on the terminal reaches the launcher
only, which stops the children in order) and is sent SIGTERM by the kernel if the launcher dies
(``PR_SET_PDEATHSIG``); :meth:`Launcher.stop` sends SIGTERM, waits :data:`STOP_TIMEOUT_S`, then
SIGKILLs what is left, and reports it (:attr:`Launcher.killed`, a ``killed`` event). A process bounds its
own shutdown below that timeout (:mod:`protocol.runtime.shutdown`), so a kill is a bug: the tests fail
on one.

A process can be started with a command prefix, e.g. ``ip netns exec <namespace>`` to run the onboard
in its own network namespace.

Priority: each process is started at niceness ``nice`` (default :data:`PRIORITY_NICE`), it and the
autogroup of its session (with the kernel's autogrouping, CPU time is shared between sessions first,
so a session's weight is what counts against the machine's other work): a busy machine slows the
system's processes, a ground restart among them, less. Lowering a niceness needs the privilege
(CAP_SYS_NICE, or an RLIMIT_NICE that allows it); without it a process runs at the launcher's own,
and :attr:`Child.nice` says what it got.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.runtime.config import OfnavConfig
from protocol.runtime.control import ControlClient, gcs_command_key, gcs_status_key, linkemu_control_key
from protocol.runtime.ground_status import GroundStatus
from protocol.runtime.link_requests import LinkRequest, LinkStatus
from protocol.runtime.operator_requests import CommandReply, OperatorCommand
from protocol.runtime.shutdown import SHUTDOWN_BOUND_S
from protocol.runtime.token import client_token
from protocol.topics import Topics

ROOT = Path(__file__).resolve().parent.parent

#: The processes in start order (stopped in the reverse order).
MODULES = {"sim": "sim", "linkemu": "sim.linkemu", "onboard": "onboard", "ground": "ground"}
START_ORDER = ("sim", "linkemu", "onboard", "ground")
_PR_SET_PDEATHSIG = 1
#: The niceness the launcher asks for its processes: each weighs 9.3 times a process (or session) at 0
#: in the kernel's share of the CPU (weights 9548 and 1024), of which they use little (about 30 % of
#: one core between the four) but need it on time.
PRIORITY_NICE = -10
_AUTOGROUP = "/proc/self/autogroup"


class LaunchError(RuntimeError):
    """A process that did not come up or died; the message says which and why."""


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _child_setup(nice: int | None) -> Callable[[], None]:
    """What runs in the child between fork and exec: die with the launcher; at ``nice``, the process
    and its (new) session's autogroup, as far as the privilege allows (None: the launcher's)."""

    def setup() -> None:
        _die_with_parent()
        if nice is None:
            return
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        with contextlib.suppress(OSError), open(_AUTOGROUP, "w") as autogroup:
            autogroup.write(str(nice))

    return setup


def _niceness(pid: int) -> int | None:
    """The niceness of ``pid`` (None when it is gone)."""
    try:
        return os.getpriority(os.PRIO_PROCESS, pid)
    except OSError:
        return None


def describe_exit(returncode: int | None) -> str:
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited with status {returncode}"


@dataclass
class Child:
    """One run of one process."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    stderr_path: Path
    started_mono_ns: int
    events: list[dict[str, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    reader: threading.Thread | None = None
    stopping: bool = False
    #: The niceness it runs at (what it asked for if the privilege allowed it; None once gone).
    nice: int | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def snapshot(self) -> list[dict[str, Any]]:
        with self.lock:
            return list(self.events)

    def find(self, event: str, **match: Any) -> list[dict[str, Any]]:
        return [
            e
            for e in self.snapshot()
            if e.get("event") == event and all(e.get(k) == v for k, v in match.items())
        ]

    def last(self, event: str) -> dict[str, Any] | None:
        found = self.find(event)
        return found[-1] if found else None

    def require(self, event: str) -> dict[str, Any]:
        """The last ``event`` the process logged; RuntimeError naming the process when it logged none."""
        found = self.last(event)
        if found is None:
            raise RuntimeError(f"{self.name} logged no {event!r} event: {self.why()}")
        return found

    def why(self) -> str:
        """Why the process ended, as well as the launcher can tell."""
        parts = [f"{self.name} (pid {self.pid}) {describe_exit(self.popen.poll())}"]
        failed = self.last("failed")
        if failed is not None:
            parts.append(str(failed.get("reason")))
        else:
            tail = _tail(self.stderr_path)
            if tail:
                parts.append(tail)
        return ": ".join(parts)


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


EventCallback = Callable[[str, dict[str, Any]], None]

#: How long a process has to end after SIGTERM before it is killed [s]: 2 s beyond a process's own bound
#: on its shutdown (6 s), so that it ends by itself, even through its watchdog, on a busy machine.
STOP_TIMEOUT_S = SHUTDOWN_BOUND_S + 2.0


@dataclass(frozen=True)
class StopRecord:
    """How one process was stopped.

    Attributes:
        name, pid: the process.
        signal: what it was asked to stop with (``SIGTERM``, ``SIGINT``).
        waited_s: from the signal to its end [s] (with the SIGKILL, when one was needed).
        killed: it did not end within the timeout and was killed (SIGKILL to its process group).
        returncode: its exit status (negative: the signal that ended it).
    """

    name: str
    pid: int
    signal: str
    waited_s: float
    killed: bool
    returncode: int | None


class Launcher:
    """The processes of one run of the system.

    Args:
        out_dir: where the logs go.
        config_path: the configuration file (None: the default, or ``$OFNAV_CONFIG``).
        env: environment overrides for every process (``OFNAV_*`` settings).
        prefixes: a command prefix per process name (e.g. ``{"onboard": ["ip", "netns", "exec", ns]}``).
        on_event: called with (process name, event) for every event, on the reader threads.
        python: the interpreter.
        nice: the niceness to run the processes at (module docstring; None: the launcher's own).
    """

    def __init__(
        self,
        out_dir: Path,
        config_path: Path | None = None,
        env: Mapping[str, str] | None = None,
        prefixes: Mapping[str, Sequence[str]] | None = None,
        on_event: EventCallback | None = None,
        python: str = sys.executable,
        nice: int | None = PRIORITY_NICE,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.config_path = config_path
        self.env = dict(env or {})
        self.prefixes = {k: list(v) for k, v in (prefixes or {}).items()}
        self.on_event = on_event
        self.python = python
        self.nice = nice
        self.children: dict[str, Child] = {}
        self.history: dict[str, list[Child]] = {}
        #: Every stop of a running process, in order (:meth:`stop_one`).
        self.stops: list[StopRecord] = []

    # --- starting ----------------------------------------------------------------------------------

    def _environment(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update(self.env)
        env["PYTHONUNBUFFERED"] = "1"
        # The repository root first, so that this checkout's packages are the ones imported.
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
        return env

    def start(self, names: Iterable[str] = START_ORDER) -> None:
        for name in names:
            self.start_one(name)

    def start_one(self, name: str) -> Child:
        """Start process ``name`` (a new run if it ran before)."""
        if name in self.children and self.children[name].alive():
            raise LaunchError(f"{name} is already running (pid {self.children[name].pid})")
        runs = len(self.history.get(name, []))
        suffix = "" if runs == 0 else f".{runs}"
        log_path = self.out_dir / f"{name}{suffix}.jsonl"
        stderr_path = self.out_dir / f"{name}{suffix}.stderr"
        # --out: where a process writes what it records (the ground's tlog and frames, for `ofnav replay`);
        # absolute, as the children run from the repository root.
        out = str(self.out_dir.resolve())
        command = [*self.prefixes.get(name, []), self.python, "-m", MODULES[name], "--out", out]
        if self.config_path is not None:
            command += ["--config", str(self.config_path)]
        stderr = stderr_path.open("wb")
        try:
            popen = subprocess.Popen(
                command,
                cwd=ROOT,
                env=self._environment(),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=stderr,
                start_new_session=True,
                preexec_fn=_child_setup(self.nice),
            )
        finally:
            stderr.close()
        child = Child(name, popen, log_path, stderr_path, time.monotonic_ns(), nice=_niceness(popen.pid))
        child.reader = threading.Thread(target=self._read, args=(child,), name=f"log-{name}", daemon=True)
        child.reader.start()
        self.children[name] = child
        self.history.setdefault(name, []).append(child)
        return child

    def _read(self, child: Child) -> None:
        assert child.popen.stdout is not None
        with child.log_path.open("w") as log:
            for raw in child.popen.stdout:
                line = raw.decode("utf-8", errors="replace")
                log.write(line)
                log.flush()
                try:
                    event = json.loads(line)
                    if not isinstance(event, dict):
                        raise ValueError
                except ValueError:
                    event = {"event": "output", "text": line.rstrip("\n")}
                with child.lock:
                    child.events.append(event)
                if self.on_event is not None:
                    self.on_event(child.name, event)

    # --- waiting -----------------------------------------------------------------------------------

    def wait_ready(self, timeout_s: float = 60.0, names: Iterable[str] | None = None) -> None:
        """Wait until each process logged ``ready``; LaunchError naming the first that died or that
        did not become ready in time."""
        pending = list(names or self.children)
        deadline = time.monotonic() + timeout_s
        while pending:
            for name in list(pending):
                child = self.children[name]
                if child.find("ready"):
                    pending.remove(name)
                elif not child.alive():
                    self._join_reader(child)
                    raise LaunchError(child.why())
            if pending and time.monotonic() > deadline:
                raise LaunchError(f"not ready after {timeout_s:.0f} s: {', '.join(pending)}")
            time.sleep(0.05)

    def wait_for(
        self,
        name: str,
        event: str,
        predicate: Callable[[dict[str, Any]], bool] = lambda e: True,
        timeout_s: float = 30.0,
        after_mono_ns: int = 0,
    ) -> dict[str, Any]:
        """The first event ``event`` of process ``name`` (logged after ``after_mono_ns``) satisfying
        ``predicate``; LaunchError on a timeout or when the process died."""
        deadline = time.monotonic() + timeout_s
        while True:
            child = self.children[name]
            for e in child.find(event):
                if e.get("mono_ns", 0) > after_mono_ns and predicate(e):
                    return e
            if not child.alive():
                self._join_reader(child)
                raise LaunchError(f"waiting for {name} {event}: {child.why()}")
            if time.monotonic() > deadline:
                raise LaunchError(f"{name} logged no matching {event!r} within {timeout_s:.0f} s")
            time.sleep(0.05)

    def link_states(self) -> dict[tuple[str, str], bool]:
        """(process, link) -> up, from each process's latest ``link`` events."""
        states: dict[tuple[str, str], bool] = {}
        for name, child in self.children.items():
            ready = child.last("ready")
            if ready is not None:
                for link, info in (ready.get("links") or {}).items():
                    states[(name, link)] = bool(info.get("up"))
            for e in child.find("link"):
                if e.get("mono_ns", 0) >= (ready or {}).get("mono_ns", 0):
                    states[(name, e["link"])] = e.get("peers", 0) > 0
        return states

    def wait_links(self, wanted: Iterable[tuple[str, str]], timeout_s: float = 20.0) -> dict:
        """Wait until every (process, link) in ``wanted`` is up; returns the states (up or not)."""
        wanted = list(wanted)
        deadline = time.monotonic() + timeout_s
        while True:
            states = self.link_states()
            if all(states.get(w, False) for w in wanted) or time.monotonic() > deadline:
                return {w: states.get(w, False) for w in wanted}
            for child in self.children.values():
                if not child.alive():
                    raise LaunchError(child.why())
            time.sleep(0.05)

    def first_dead(self) -> Child | None:
        """A process that ended without being asked to, if any."""
        for child in self.children.values():
            if not child.stopping and not child.alive():
                self._join_reader(child)
                return child
        return None

    # --- stopping ----------------------------------------------------------------------------------

    def stop_one(
        self, name: str, timeout_s: float = STOP_TIMEOUT_S, sig: signal.Signals = signal.SIGTERM
    ) -> int | None:
        """Stop process ``name``: ``sig``, then SIGKILL to its process group after ``timeout_s``;
        returns its exit status. Every stop is kept in :attr:`stops`; one that needed the SIGKILL is
        also a ``killed`` event of the launcher's (in the child's events and to ``on_event``) and a line
        on stderr."""
        child = self.children.get(name)
        if child is None:
            return None
        child.stopping = True
        if child.alive():
            asked = time.monotonic()
            killed = False
            with contextlib.suppress(ProcessLookupError):
                child.popen.send_signal(sig)
            try:
                child.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                killed = True
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, signal.SIGKILL)
                child.popen.wait(5.0)
            record = StopRecord(
                name, child.pid, sig.name, round(time.monotonic() - asked, 3), killed, child.popen.returncode
            )
            self.stops.append(record)
            if killed:
                self._launcher_event(child, record)
        self._join_reader(child)
        return child.popen.returncode

    def _launcher_event(self, child: Child, record: StopRecord) -> None:
        event = {
            "event": "killed",
            "by": "launcher",
            "proc": record.name,
            "pid": record.pid,
            "waited_s": record.waited_s,
            "signal": record.signal,
            "mono_ns": time.monotonic_ns(),
        }
        with child.lock:
            child.events.append(event)
        if self.on_event is not None:
            self.on_event(child.name, event)
        print(
            f"launcher: {record.name} (pid {record.pid}) had not ended within the stop timeout after "
            f"{record.signal}: killed ({record.waited_s:.1f} s in all)",
            file=sys.stderr,
            flush=True,
        )

    @property
    def killed(self) -> list[StopRecord]:
        """The stops that needed a SIGKILL (a process that did not end within the timeout)."""
        return [s for s in self.stops if s.killed]

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> dict[str, int | None]:
        """Stop every process, the last started first; returns their exit statuses."""
        statuses = {}
        for name in reversed(list(self.children)):
            statuses[name] = self.stop_one(name, timeout_s)
        return statuses

    def restart(self, name: str, down_s: float, ready_timeout_s: float = 60.0) -> Child:
        """Kill process ``name`` (SIGKILL: a crash, not a stop), start it again after ``down_s`` and wait
        until the new run is ready; returns it. LaunchError when it does not come back. Call it from a
        thread that lives as long as the process should: the child is sent SIGTERM when the thread
        that started it ends (``PR_SET_PDEATHSIG`` follows the thread, not the process)."""
        if name not in self.children:
            raise LaunchError(f"{name} was never started")
        self.stop_one(name, sig=signal.SIGKILL)
        time.sleep(down_s)  # the outage itself: what the other processes must ride out
        child = self.start_one(name)
        self.wait_ready(ready_timeout_s, [name])
        return child

    def _join_reader(self, child: Child) -> None:
        if child.reader is not None:
            child.reader.join(timeout=5.0)

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Controls:
    """Control clients of a running system: the ground's operator interface and the link emulator's.

    Args:
        config: the system's configuration (for the endpoints, the vehicle id and the access token,
            sent when its file is there: :mod:`protocol.runtime.token`).
    """

    def __init__(self, config: OfnavConfig) -> None:
        self.topics = Topics(config.vehicle.id)
        token = client_token(config)
        self.gcs = ControlClient(config.links.gcs_control.connect, config.zenoh, token)
        self.linkemu = ControlClient(config.links.linkemu_control.connect, config.zenoh, token)

    def command(self, command: OperatorCommand, timeout_s: float = 5.0) -> CommandReply:
        """Send an operator command through the ground process (see :mod:`ground.process`)."""
        return self.gcs.ask(gcs_command_key(self.topics), command.to_json(), CommandReply, timeout_s)

    def ground_status(self, timeout_s: float = 5.0) -> GroundStatus:
        return self.gcs.ask(gcs_status_key(self.topics), {}, GroundStatus, timeout_s)

    def link(self, request: LinkRequest, timeout_s: float = 5.0) -> LinkStatus:
        """A link emulator request (see :mod:`sim.linkemu`); returns its status."""
        return self.linkemu.ask(linkemu_control_key(self.topics), request.to_json(), LinkStatus, timeout_s)

    def close(self) -> None:
        self.gcs.close()
        self.linkemu.close()

    def __enter__(self) -> Controls:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
