"""The real-time system in Docker containers for the compose tests: Docker made to work
(``scripts/docker/setup.sh``), the image built from this checkout (``scripts/docker/build.sh``), and
``docker-compose.yml`` brought up as a project of its own, with its own signing key, read back through
the containers' logs and driven through the ground's operator control link from the host.

Times: each event carries ``t_us`` (the logging process's own clock) and ``mono_ns`` (the machine's
monotonic clock, which containers share with the host); assertions on the failsafe use the onboard's
``t_us`` alone, comparisons with the test's own times use ``mono_ns``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ofnav.launch import Controls
from protocol.runtime.config import (
    DEFAULT_CONFIG_PATH,
    SIGNING_KEY_BYTES,
    OfnavConfig,
    load_config,
    write_signing_key,
)
from protocol.runtime.token import create_token
from tests.e2e_system import Event, FlyingSystem
from tests.udp_ports import free_udp_ports

ROOT = Path(__file__).resolve().parent.parent
SETUP = ROOT / "scripts" / "docker" / "setup.sh"
BUILD = ROOT / "scripts" / "docker" / "build.sh"
TEARDOWN = ROOT / "scripts" / "docker" / "teardown.sh"
SERVICES = ("sim", "linkemu", "onboard", "ground")
#: The networks of docker-compose.yml and who is on each.
NETWORKS = {
    "radio_ground": {"ground", "linkemu"},
    "radio_vehicle": {"linkemu", "onboard"},
    "wiring": {"sim", "onboard"},
    "video": {"sim", "ground"},
    "truth": {"sim", "ground"},
    "operator": {"ground", "linkemu"},
}
#: The ports the ground and the link emulator listen on for control requests (config/ofnav.toml).
GCS_CONTROL_PORT = 7453
LINKEMU_CONTROL_PORT = 7452
#: The GCS port inside the ground's container (ground.gcs_port).
GCS_PORT = 8080
#: Generous: the tests run on a loaded 2-core machine.
READY_TIMEOUT_S = 120.0
LINK_TIMEOUT_S = 30.0


class DockerUnavailableError(RuntimeError):
    """Docker cannot be made to work here; the message says why."""


def _run(command: list[str], timeout_s: float, env: Mapping[str, str] | None = None) -> tuple[int, str]:
    try:
        done = subprocess.run(
            command,
            cwd=ROOT,
            env=dict(env) if env is not None else None,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except FileNotFoundError as error:
        return 127, str(error)
    except subprocess.TimeoutExpired:
        return 124, f"{' '.join(command)}: no answer within {timeout_s:.0f} s"
    return done.returncode, (done.stdout + done.stderr).strip()


def _tail(text: str, lines: int = 8) -> str:
    return " | ".join(text.splitlines()[-lines:])


def compose_command() -> list[str] | None:
    """``docker-compose`` (Debian's), else the ``docker compose`` plugin, else None."""
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker") and _run(["docker", "compose", "version"], 30)[0] == 0:
        return ["docker", "compose"]
    return None


def _docker_problem() -> str | None:
    """Why this machine cannot run the compose tests yet (None: it can)."""
    if not shutil.which("docker"):
        return "no docker command"
    if compose_command() is None:
        return "no docker-compose command"
    status, output = _run(["docker", "info", "--format", "{{.ServerVersion}}"], 30)
    if status != 0:
        return f"the Docker daemon does not answer: {_tail(output, 2)}"
    stamp = ROOT / "build" / "wheels" / "deps.built"
    if not stamp.exists():
        return "no dependency wheels in build/wheels/deps"
    if stamp.stat().st_mtime < (ROOT / "pyproject.toml").stat().st_mtime:
        return "the dependency wheels in build/wheels/deps are older than pyproject.toml"
    return None


class Docker:
    """Docker on this machine, made to work by ``scripts/docker/setup.sh`` when it does not yet.

    ``started_daemon`` is True when the daemon was not answering before and is after the setup: the
    daemon is then this test session's, and :meth:`release` stops it.
    """

    def __init__(self) -> None:
        self.started_daemon = False
        self.setup_s: float | None = None

    def ensure(self) -> None:
        """DockerUnavailableError with the reason when Docker cannot be made to work."""
        problem = _docker_problem()
        if problem is None:
            return
        daemon_was_up = _run(["docker", "info"], 30)[0] == 0
        start = time.monotonic()
        # The wheels follow the environment the tests run in.
        env = {**os.environ, "PYTHON": sys.executable}
        status, output = _run(["bash", str(SETUP)], 1800, env)
        self.setup_s = time.monotonic() - start
        self.started_daemon = not daemon_was_up and _run(["docker", "info"], 30)[0] == 0
        if status != 0:
            raise DockerUnavailableError(
                f"{problem}; scripts/docker/setup.sh, which installs and starts Docker, failed "
                f"(exit {status}): {_tail(output)}"
            )
        problem = _docker_problem()
        if problem is not None:
            raise DockerUnavailableError(f"after scripts/docker/setup.sh: {problem}")

    def build(self, image: str) -> float:
        """Build ``image`` from this checkout; returns the build time [s]."""
        env = {**os.environ, "OFNAV_IMAGE": image, "PYTHON": sys.executable}
        start = time.monotonic()
        status, output = _run(["bash", str(BUILD)], 1200, env)
        if status != 0:
            raise DockerUnavailableError(f"scripts/docker/build.sh failed (exit {status}): {_tail(output)}")
        return time.monotonic() - start

    def remove_image(self, image: str) -> None:
        _run(["docker", "image", "rm", "-f", image], 120)

    def release(self) -> None:
        """Stop the daemon if this session started it."""
        if self.started_daemon:
            _run(["bash", str(TEARDOWN)], 120)


def free_tcp_port(preferred: int) -> int:
    """``preferred`` if nothing on 127.0.0.1 holds it, else a port that is free."""
    for port in (preferred, 0):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return probe.getsockname()[1]
    raise RuntimeError("no free TCP port on 127.0.0.1")


class ServiceLog:
    """The event log of one service's container (``docker logs -f``: its stdout is JSON lines)."""

    def __init__(self, service: str, container: str) -> None:
        self.service = service
        self.container = container
        self.events: list[dict[str, Any]] = []
        self.stderr: list[str] = []
        self.lock = threading.Lock()
        self.popen = subprocess.Popen(
            ["docker", "logs", "--follow", container],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.readers = [
            threading.Thread(target=self._read_events, name=f"log-{service}", daemon=True),
            threading.Thread(target=self._read_stderr, name=f"err-{service}", daemon=True),
        ]
        for reader in self.readers:
            reader.start()

    def _read_events(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            try:
                event = json.loads(line)
                if not isinstance(event, dict):
                    raise ValueError
            except ValueError:
                event = {"event": "output", "text": line.rstrip("\n")}
            with self.lock:
                self.events.append(event)

    def _read_stderr(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            with self.lock:
                self.stderr.append(line.rstrip("\n"))

    def following(self) -> bool:
        """False once the container has stopped (``docker logs -f`` ends with it)."""
        return self.popen.poll() is None

    def find(self, event: str, after_mono_ns: int = 0, **match: Any) -> list[dict[str, Any]]:
        with self.lock:
            events = list(self.events)
        return [
            e
            for e in events
            if e.get("event") == event
            and e.get("mono_ns", 0) > after_mono_ns
            and all(e.get(k) == v for k, v in match.items())
        ]

    def last(self, event: str) -> dict[str, Any] | None:
        found = self.find(event)
        return found[-1] if found else None

    def why(self) -> str:
        """What the container's process said last, for a failure message."""
        failed = self.last("failed")
        with self.lock:
            stderr = self.stderr[-3:]
        return str(failed.get("reason")) if failed else " | ".join(stderr) or "no output"

    def close(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(5.0)
        for reader in self.readers:
            reader.join(timeout=5.0)


class ComposeSystem(FlyingSystem):
    """One compose project of ``docker-compose.yml``: its containers, networks, logs and controls.

    Args:
        out_dir: the configuration folder the containers mount goes here (a copy of
            ``config/ofnav.toml`` and a new signing key, as ``ofnav keygen`` writes it).
        image: the image to run (built beforehand).
        project: the compose project name (its containers and networks are named after it).
        env: extra ``OFNAV_*`` settings passed to docker-compose (those docker-compose.yml forwards).
    """

    def __init__(self, out_dir: Path, image: str, project: str, env: Mapping[str, str] | None = None) -> None:
        command = compose_command()
        if command is None:
            raise DockerUnavailableError("no docker-compose command")
        self.compose = [*command, "--project-name", project, "--file", str(ROOT / "docker-compose.yml")]
        self.project = project
        self.config_dir = Path(out_dir) / "config"
        self.config_dir.mkdir(parents=True, exist_ok=True)
        shutil.copy(DEFAULT_CONFIG_PATH, self.config_dir / "ofnav.toml")
        write_signing_key(self.config_dir / "radio.key", os.urandom(SIGNING_KEY_BYTES))
        # The panel and the control links listen beyond loopback in their containers: they ask for it.
        self.token = create_token(self.config_dir / "access.token")
        # The host's 8080 unless something else holds it (another run, a panel on this machine).
        self.gcs_port = free_tcp_port(GCS_PORT)
        # The host's port of the MAVLink endpoint: a free one, not 14580 (an `ofnav up` may hold it).
        self.mavlink_port = free_udp_ports(1)[0]
        self.env = {
            **os.environ,
            "OFNAV_IMAGE": image,
            "OFNAV_COMPOSE_CONFIG_DIR": str(self.config_dir),
            "OFNAV_COMPOSE_GCS_PORT": str(self.gcs_port),
            "OFNAV_COMPOSE_MAVLINK_PORT": str(self.mavlink_port),
            **(env or {}),
        }
        self.logs: dict[str, ServiceLog] = {}
        self.containers: dict[str, str] = {}
        self.controls: Controls | None = None
        self.config: OfnavConfig | None = None
        self.up_s: float | None = None
        self.is_down = False

    # --- docker ------------------------------------------------------------------------------------

    def run_compose(self, *args: str, timeout_s: float = 300.0) -> str:
        status, output = _run([*self.compose, *args], timeout_s, self.env)
        if status != 0:
            raise RuntimeError(
                f"{' '.join(self.compose[:1])} {' '.join(args)} (exit {status}): {_tail(output)}"
            )
        return output

    def network(self, name: str) -> str:
        """The Docker name of network ``name`` of docker-compose.yml."""
        return f"{self.project}_{name}"

    def inspect(self, service: str) -> dict[str, Any]:
        status, output = _run(["docker", "inspect", self.containers[service]], 60)
        if status != 0:
            raise RuntimeError(f"docker inspect {service}: {_tail(output)}")
        return json.loads(output)[0]

    def address(self, service: str, network: str) -> str:
        """The container's IPv4 address on ``network`` (a docker-compose.yml network name)."""
        networks = self.inspect(service)["NetworkSettings"]["Networks"]
        return networks[self.network(network)]["IPAddress"]

    def disconnect(self, service: str, network: str) -> None:
        status, output = _run(
            ["docker", "network", "disconnect", self.network(network), self.containers[service]], 60
        )
        if status != 0:
            raise RuntimeError(f"docker network disconnect {network} {service}: {_tail(output)}")

    def connect(self, service: str, network: str, alias: str) -> None:
        """Connect again, under the name the other side connects to (docker-compose.yml's alias)."""
        command = [
            "docker",
            "network",
            "connect",
            "--alias",
            alias,
            self.network(network),
            self.containers[service],
        ]
        status, output = _run(command, 60)
        if status != 0:
            raise RuntimeError(f"docker network connect {network} {service}: {_tail(output)}")

    def leftovers(self) -> dict[str, list[str]]:
        """The project's containers, networks and volumes that Docker still has."""
        label = f"label=com.docker.compose.project={self.project}"
        found = {}
        for kind, command in (
            ("containers", ["docker", "ps", "--all", "--filter", label, "--format", "{{.Names}}"]),
            ("networks", ["docker", "network", "ls", "--filter", label, "--format", "{{.Name}}"]),
            ("volumes", ["docker", "volume", "ls", "--filter", label, "--format", "{{.Name}}"]),
        ):
            status, output = _run(command, 60)
            if status != 0:
                raise RuntimeError(f"{' '.join(command)}: {_tail(output)}")
            found[kind] = output.split()
        # Networks by name too: compose labels what it creates, this catches what it would not.
        status, output = _run(["docker", "network", "ls", "--format", "{{.Name}}"], 60)
        found["networks"] += [n for n in output.split() if n.startswith(f"{self.project}_")]
        found["networks"] = sorted(set(found["networks"]))
        return found

    # --- life ----------------------------------------------------------------------------------------

    def up(self) -> ComposeSystem:
        """``docker-compose up -d``, then wait until every process is ready, its links are up and the
        vehicle is flyable; ``up_s`` is how long that took."""
        start = time.monotonic()
        self.run_compose("up", "--detach", "--no-build")
        for service in SERVICES:
            container = self.run_compose("ps", "--quiet", service).strip()
            if not container:
                raise RuntimeError(f"docker-compose up started no container for {service}")
            self.containers[service] = container
            self.logs[service] = ServiceLog(service, container)
        self.wait_ready()
        ground, linkemu = self.address("ground", "operator"), self.address("linkemu", "operator")
        self.config = load_config(
            DEFAULT_CONFIG_PATH,
            {
                "OFNAV_LINKS_GCS_CONTROL_CONNECT": f"udp/{ground}:{GCS_CONTROL_PORT}",
                "OFNAV_LINKS_LINKEMU_CONTROL_CONNECT": f"udp/{linkemu}:{LINKEMU_CONTROL_PORT}",
                "OFNAV_ACCESS_TOKEN_FILE": str(self.config_dir / "access.token"),
            },
        )
        self.controls = Controls(self.config)
        self.wait_flyable()
        self.up_s = time.monotonic() - start
        return self

    def wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        pending = list(SERVICES)
        while pending:
            for service in list(pending):
                log = self.logs[service]
                if log.find("ready"):
                    pending.remove(service)
                elif not log.following():
                    raise RuntimeError(f"the {service} container stopped before it was ready: {log.why()}")
            if pending and time.monotonic() > deadline:
                raise RuntimeError(f"not ready after {READY_TIMEOUT_S:.0f} s: {', '.join(pending)}")
            time.sleep(0.1)
        wanted = [
            ("ground", "radio"),
            ("onboard", "radio"),
            ("onboard", "wiring"),
            ("ground", "video"),
            ("ground", "truth"),
        ]
        if self.last_logged("onboard", "ready").get("test_truth_estimator"):
            wanted.append(("onboard", "truth_feed"))
        deadline = time.monotonic() + LINK_TIMEOUT_S
        while True:
            states = self.link_states()
            down = [f"{p} {link}" for p, link in wanted if not states.get((p, link), False)]
            if not down:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"links not up after {LINK_TIMEOUT_S:.0f} s: {', '.join(down)}")
            time.sleep(0.1)

    def link_states(self) -> dict[tuple[str, str], bool]:
        """(service, link) -> up, from each process's ``ready`` and later ``link`` events."""
        states: dict[tuple[str, str], bool] = {}
        for service, log in self.logs.items():
            ready = log.last("ready")
            if ready is None:
                continue
            for link, info in (ready.get("links") or {}).items():
                states[(service, link)] = bool(info.get("up"))
            for e in log.find("link", after_mono_ns=ready["mono_ns"] - 1):
                states[(service, e["link"])] = e.get("peers", 0) > 0
        return states

    def down(self) -> float:
        """``docker-compose down``, as an operator types it (docker-compose.yml declares no volumes:
        its containers and networks are all the project has); returns how long it took [s]."""
        if self.controls is not None:
            self.controls.close()
            self.controls = None
        start = time.monotonic()
        try:
            self.run_compose("down")
        finally:
            for log in self.logs.values():
                log.close()
            self.is_down = True
        return time.monotonic() - start

    def __enter__(self) -> ComposeSystem:
        try:
            return self.up()
        except BaseException:
            self.down()
            raise

    def __exit__(self, *exc: object) -> None:
        if not self.is_down:
            self.down()

    @property
    def ctl(self) -> Controls:
        assert self.controls is not None, "the system is not up"
        return self.controls

    # --- reading the logs ----------------------------------------------------------------------------

    def events(self, service: str, event: str, after_mono_ns: int = 0, **match: Any) -> list[Event]:
        return self.logs[service].find(event, after_mono_ns, **match)

    def last_event(self, process: str, event: str) -> dict[str, Any] | None:
        return self.logs[process].last(event)

    def wait_event(
        self,
        service: str,
        event: str,
        predicate: Callable[[Event], bool] = lambda e: True,
        timeout_s: float = 30.0,
        after_mono_ns: int = 0,
    ) -> Event:
        """The first ``event`` of ``service`` logged after ``after_mono_ns`` that satisfies
        ``predicate``; RuntimeError on a timeout or when the container stopped."""
        log = self.logs[service]
        deadline = time.monotonic() + timeout_s
        while True:
            for e in log.find(event, after_mono_ns):
                if predicate(e):
                    return e
            if not log.following():
                raise RuntimeError(f"waiting for {service} {event}: the container stopped: {log.why()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{service} logged no matching {event!r} within {timeout_s:.0f} s")
            time.sleep(0.05)
