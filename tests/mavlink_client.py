"""A pymavlink client of the ground's MAVLink endpoint, for the end-to-end tests: listening where the
ground sends to API clients (as MAVSDK does) or writing first to the endpoint's port (as
``mavproxy.py --master=udpout:...`` does), and everything it heard with the monotonic time [ns] it was
read.

The test reads the socket whenever it waits (:meth:`MavlinkClient.pump`), so that the vehicle's
telemetry never fills the socket's buffer and drops the message a test looks for."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

from protocol.mavlink import ofnav as mavlink
from tests.e2e_system import System

VEHICLE = (1, 1)
API_CLIENT = (245, 190)  # MAVSDK's identity as a ground station
PROXY_CLIENT = (250, 1)


def _any(message: Any) -> bool:
    return True


class MavlinkClient:
    """A pymavlink connection at ``url`` as MAVLink ``identity`` (system, component)."""

    def __init__(self, url: str, identity: tuple[int, int]) -> None:
        self.connection = mavutil.mavlink_connection(
            url, source_system=identity[0], source_component=identity[1]
        )
        self.mav = self.connection.mav
        self.heard: list[tuple[int, Any]] = []

    @classmethod
    def api(cls, system: System) -> MavlinkClient:
        """Listening where the ground sends unasked (MAVSDK's ``udpin://:14540``)."""
        host, port = system.mavlink_address("api_peer")
        return cls(f"udpin:{host}:{port}", API_CLIENT)

    @classmethod
    def proxy(cls, system: System) -> MavlinkClient:
        """Writing first, as ``mavproxy.py --master=udpout:...`` does (a HEARTBEAT, to be answered)."""
        host, port = system.mavlink_address("listen")
        client = cls(f"udpout:{host}:{port}", PROXY_CLIENT)
        client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return client

    def pump(self) -> None:
        while (message := self.connection.recv_match(blocking=False)) is not None:
            self.heard.append((time.monotonic_ns(), message))

    def all_of(self, kind: str, after_ns: int = 0, wanted: Callable[[Any], bool] = _any) -> list[Any]:
        """Every ``kind`` message heard after ``after_ns`` for which ``wanted``."""
        self.pump()
        return [m for t, m in self.heard if t > after_ns and m.get_type() == kind and wanted(m)]

    def wait_for(
        self, kind: str, wanted: Callable[[Any], bool] = _any, timeout_s: float = 5.0, after_ns: int = 0
    ) -> Any:
        """The first ``kind`` message heard after ``after_ns`` for which ``wanted``; AssertionError after
        ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not (found := self.all_of(kind, after_ns, wanted)):
            assert time.monotonic() < deadline, f"no {kind} within {timeout_s} s"
            time.sleep(0.01)
        return found[0]

    def quiet(self, seconds: float) -> None:
        """Read, and answer nothing, for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()
            time.sleep(0.01)

    def vehicle_heartbeats(self, after_ns: int = 0) -> list[Any]:
        return self.all_of("HEARTBEAT", after_ns, lambda m: m.get_srcSystem() == VEHICLE[0])

    def acks(self) -> list[tuple[int, int, int, int]]:
        """(command, result, target system, target component) of every COMMAND_ACK heard."""
        return [
            (m.command, m.result, m.target_system, m.target_component) for m in self.all_of("COMMAND_ACK")
        ]

    def texts(self, after_ns: int) -> list[str]:
        return [m.text for m in self.all_of("STATUSTEXT", after_ns)]

    def arm(self, arm: bool) -> None:
        self.mav.command_long_send(
            *VEHICLE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0
        )

    def close(self) -> None:
        self.connection.close()
