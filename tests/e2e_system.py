"""A running real-time system for the end-to-end tests: its own ports, key and logs, the four processes,
control clients, and helpers that read the processes' event logs.

Times: each event carries ``t_us`` (the logging process's own clock) and ``mono_ns`` (the machine's
monotonic clock, shared by every process); assertions on the failsafe use the onboard's ``t_us`` alone,
comparisons between processes use ``mono_ns``.
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ofnav.launch import Controls, Launcher
from protocol.runtime.config import (
    SIGNING_KEY_BYTES,
    OfnavConfig,
    endpoint_host_port,
    load_config,
    write_signing_key,
)
from protocol.runtime.ground_status import GroundStatus, TruthStatus
from protocol.runtime.operator_requests import Arm, Land, Takeoff
from tests.udp_ports import free_udp_ports

#: One record of a process's event log, as the JSON it was written as.
Event = dict[str, Any]
#: Generous: the tests run on a loaded 2-core machine.
READY_TIMEOUT_S = 90.0
LINK_TIMEOUT_S = 30.0

_LINK_KEYS = (
    "RADIO_LISTEN",
    "RADIO_RELAY_LISTEN",
    "WIRING_LISTEN",
    "VIDEO_LISTEN",
    "TRUTH_LISTEN",
    "TRUTH_FEED_LISTEN",
    "LINKEMU_CONTROL_LISTEN",
    "GCS_CONTROL_LISTEN",
    "SIM_CONTROL_LISTEN",
    "ONBOARD_CONTROL_LISTEN",
    "LAUNCHER_CONTROL_LISTEN",
)
#: How many ports :func:`local_endpoints` takes.
LINK_COUNT = len(_LINK_KEYS)


_MAVLINK_KEYS = ("LISTEN", "GCS_PEER", "API_PEER")


def mavlink_endpoints(ports: Sequence[int]) -> dict[str, str]:
    """Environment overrides putting the ground's MAVLink endpoint and its two peers on ``ports``
    (loopback), so that a test's system neither takes 14580 nor sends to a station's 14550 and 14540."""
    return {
        f"OFNAV_MAVLINK_{key}": f"udp/127.0.0.1:{port}"
        for key, port in zip(_MAVLINK_KEYS, ports, strict=True)
    }


def heartbeat_age_s(status: GroundStatus) -> float:
    """The age of the last heartbeat the ground heard from the vehicle [s] (it has heard one)."""
    age_s = status.vehicle.heartbeat_age_s
    assert age_s is not None, "the ground has heard no heartbeat from the vehicle"
    return age_s


def truth_of(status: GroundStatus) -> TruthStatus:
    """The simulator's truth as the ground shows it (the ground listens to the truth link)."""
    assert status.truth is not None, "the ground has no truth from the simulator"
    return status.truth


def local_endpoints(ports: Sequence[int], hosts: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment overrides putting every link on its own port (listen and connect alike), on
    127.0.0.1 unless ``hosts`` names another address for a link (e.g. ``{"WIRING": "10.1.0.1"}``)."""
    env = {}
    for key, port in zip(_LINK_KEYS, ports, strict=True):
        link = key.rsplit("_LISTEN", 1)[0]
        host = (hosts or {}).get(link, "127.0.0.1")
        connect_key = "RADIO_RELAY_CONNECT" if link == "RADIO_RELAY" else f"{link}_CONNECT"
        env[f"OFNAV_LINKS_{key}"] = f"udp/{host}:{port}"
        env[f"OFNAV_LINKS_{connect_key}"] = f"udp/{host}:{port}"
    return env


class FlyingSystem(ABC):
    """The operator's side of a running system, whichever way it runs (processes here, containers in
    tests/compose_system.py): waiting for modes and statuses, taking off, landing. A subclass reads
    the event logs (:meth:`wait_event`) and holds the ground's control client (:attr:`ctl`)."""

    @property
    @abstractmethod
    def ctl(self) -> Controls: ...

    @abstractmethod
    def wait_event(
        self,
        process: str,
        event: str,
        predicate: Callable[[Event], bool] = lambda e: True,
        timeout_s: float = 30.0,
        after_mono_ns: int = 0,
    ) -> Event:
        """The first ``event`` of ``process`` logged after ``after_mono_ns`` satisfying ``predicate``."""

    @abstractmethod
    def last_event(self, process: str, event: str) -> dict[str, Any] | None:
        """The last ``event`` ``process`` logged (None before the first)."""

    def last_logged(self, process: str, event: str) -> dict[str, Any]:
        """The last ``event`` ``process`` logged, one the caller knows is there (``ready`` once started)."""
        found = self.last_event(process, event)
        assert found is not None, f"{process} has logged no {event} event"
        return found

    def wait_status(
        self,
        process: str,
        predicate: Callable[[Event], bool],
        timeout_s: float = 30.0,
        after_mono_ns: int = 0,
    ) -> Event:
        return self.wait_event(process, "status", predicate, timeout_s, after_mono_ns)

    def wait_mode(self, mode: str, timeout_s: float = 30.0, after_mono_ns: int = 0) -> Event:
        """The onboard's next change into ``mode``."""
        return self.wait_event("onboard", "mode", lambda e: e["mode"] == mode, timeout_s, after_mono_ns)

    def wait_flyable(self, timeout_s: float = 60.0) -> None:
        """Until the onboard has its attitude and a healthy translation estimate and the ground hears it."""

        def flyable(e: Event) -> bool:
            return bool(e.get("ahrs_initialised") and e.get("height_m") is not None and e["estimate_healthy"])

        self.wait_status("onboard", flyable, timeout_s)
        deadline = time.monotonic() + timeout_s
        while self.ctl.ground_status().vehicle.mode is None:
            assert time.monotonic() < deadline, "the ground never heard the vehicle's heartbeat"
            time.sleep(0.1)

    def take_off(self, height_m: float = 1.5, wait_for_hover: bool = True) -> Event:
        """Arm and take off; returns the onboard's TAKEOFF (or, waiting, HOVER) mode event."""
        start = time.monotonic_ns()
        self.ctl.command(Arm())
        self.wait_mode("IDLE", 15.0, start)
        self.ctl.command(Takeoff(height_m))
        event = self.wait_mode("TAKEOFF", 15.0, start)
        if wait_for_hover:
            event = self.wait_mode("HOVER", 20.0 + 2.0 * height_m, start)
        return event

    def land(self) -> Event:
        """Land and wait for the disarm; returns the onboard's DISARMED mode event."""
        start = time.monotonic_ns()
        self.ctl.command(Land())
        return self.wait_mode("DISARMED", 30.0, start)


class System(FlyingSystem):
    """The four processes of one test run.

    Args:
        out_dir: logs and the signing key go here.
        env: extra ``OFNAV_*`` settings (they override the defaults of the test system).
        hosts: link hosts other than 127.0.0.1 (see :func:`local_endpoints`).
        prefixes: command prefixes per process (``ip netns exec ...``).
        truth_estimator: TEST ONLY: fly on the simulator's truth (``onboard.test_truth_estimator``)
            instead of the vision estimator, for a test that needs the flight independent of the
            camera and the ground's flow.
    """

    def __init__(
        self,
        out_dir: Path,
        env: Mapping[str, str] | None = None,
        hosts: Mapping[str, str] | None = None,
        prefixes: Mapping[str, Sequence[str]] | None = None,
        truth_estimator: bool = False,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.truth_estimator = truth_estimator
        self.out_dir.mkdir(parents=True, exist_ok=True)
        key_path = self.out_dir / "radio.key"
        write_signing_key(key_path, os.urandom(SIGNING_KEY_BYTES))
        self.key = key_path.read_text().strip()
        ports = free_udp_ports(len(_LINK_KEYS) + len(_MAVLINK_KEYS))
        self.env = {
            **local_endpoints(ports[: len(_LINK_KEYS)], hosts),
            **mavlink_endpoints(ports[len(_LINK_KEYS) :]),
            "OFNAV_RADIO_KEY_FILE": str(key_path),
            # Each run starts from the defaults and keeps what it sets to itself.
            "OFNAV_ONBOARD_PARAMETERS_FILE": str(self.out_dir / "parameters.parm"),
            "OFNAV_ONBOARD_TEST_TRUTH_ESTIMATOR": "true" if truth_estimator else "false",
            **(env or {}),
        }
        self.config: OfnavConfig = load_config(environ={**os.environ, **self.env})
        self.launcher = Launcher(self.out_dir, env=self.env, prefixes=prefixes)
        self.controls: Controls | None = None

    def mavlink_address(self, name: str) -> tuple[str, int]:
        """(host, port) of the MAVLink endpoint's ``listen``, ``gcs_peer`` or ``api_peer``."""
        return endpoint_host_port(self.config.mavlink.addresses()[name])

    # --- life ----------------------------------------------------------------------------------------

    def start(self) -> System:
        self.launcher.start()
        self.launcher.wait_ready(READY_TIMEOUT_S)
        wanted = [
            ("ground", "radio"),
            ("onboard", "radio"),
            ("onboard", "wiring"),
            ("ground", "video"),
            ("ground", "truth"),
        ]
        if self.config.onboard.test_truth_estimator:
            wanted.append(("onboard", "truth_feed"))
        states = self.launcher.wait_links(wanted, LINK_TIMEOUT_S)
        down = [f"{p} {link}" for (p, link), up in states.items() if not up]
        assert not down, f"links not up after {LINK_TIMEOUT_S:.0f} s: {', '.join(down)}"
        self.controls = Controls(self.config)
        self.wait_flyable()
        return self

    def stop(self) -> dict[str, int | None]:
        if self.controls is not None:
            self.controls.close()
            self.controls = None
        return self.launcher.stop()

    def __enter__(self) -> System:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def ctl(self) -> Controls:
        assert self.controls is not None, "the system is not started"
        return self.controls

    # --- reading the logs ----------------------------------------------------------------------------

    def events(self, process: str, event: str, after_mono_ns: int = 0, **match: Any) -> list[Event]:
        return [
            e
            for e in self.launcher.children[process].find(event, **match)
            if e.get("mono_ns", 0) > after_mono_ns
        ]

    def wait_event(
        self,
        process: str,
        event: str,
        predicate: Callable[[Event], bool] = lambda e: True,
        timeout_s: float = 30.0,
        after_mono_ns: int = 0,
    ) -> Event:
        return self.launcher.wait_for(process, event, predicate, timeout_s, after_mono_ns)

    def last_event(self, process: str, event: str) -> dict[str, Any] | None:
        return self.launcher.children[process].last(event)

    def last_status(self, process: str) -> dict[str, Any]:
        return self.last_logged(process, "status")
