"""Stock MAVLink clients against the real-time system: a command's round trip and the parameter list.

Brings the four processes up (``ofnav.launch``, on vision, the MAVLink endpoint on its configured
ports), takes off with the ground's own operator and, in the hover, measures side by side:

- a command's round trip, COMMAND_LONG sent -> its COMMAND_ACK received, on the machine's monotonic
  clock: from a pymavlink client writing to the endpoint (``udpout``, as MAVProxy connects), from
  MAVSDK-Python (``action.hold()``, which returns on the ACK; it listens on the API peer), and from the
  ground's own operator (the panel's path: its ``ack`` log lines), ``--commands`` of each, one every
  0.2 s: MAV_CMD_NAV_LOITER_UNLIM (hold), answered while hovering (pymavlink sends a command again
  after 1 s without its ACK, as MAVSDK does after 0.5 s; the radio is best effort, and the table says
  how many were);
- the time from connection to the full parameter list: pymavlink (its first vehicle HEARTBEAT ->
  PARAM_REQUEST_LIST -> every PARAM_VALUE, the missing ones asked for again by index) and MAVSDK
  (``first_autopilot`` returning -> ``param.get_all_params()`` returning), ``--lists`` of each.

Prints a table and writes JSON (``--json``, default out/bench/mavlink_clients.json). There is no target:
the figures are what a user's station and scripts see.

Usage: ``python -m bench.mavlink_clients [--commands 50] [--lists 5]`` (needs nothing running on the
configured ports).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from pymavlink import mavutil

from bench.hovering import bring_up_and_hover, wait_until
from ofnav.launch import Controls, Launcher
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.config import SIGNING_KEY_BYTES, endpoint_host_port, load_config, write_signing_key
from protocol.runtime.operator_requests import Hover, Land

VEHICLE = (1, 1)
PYMAVLINK_CLIENT = (250, 1)
COMMAND_PERIOD_S = 0.2
#: A command unanswered this long is sent again [s], up to COMMAND_ATTEMPTS times in all.
ACK_TIMEOUT_S = 1.0
COMMAND_ATTEMPTS = 3


def _stats(samples_ms: list[float]) -> dict[str, float | int]:
    a = np.array(samples_ms)
    return {
        "count": len(a),
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p90_ms": round(float(np.percentile(a, 90)), 2),
        "max_ms": round(float(a.max()), 2),
    }


class PymavlinkClient:
    """A pymavlink client writing first to the endpoint."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.connection = mavutil.mavlink_connection(
            f"udpout:{address[0]}:{address[1]}",
            source_system=PYMAVLINK_CLIENT[0],
            source_component=PYMAVLINK_CLIENT[1],
        )
        self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def receive(self, wanted: Callable[[Any], bool], timeout_s: float) -> Any | None:
        """The first message for which ``wanted`` within ``timeout_s``, or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            message = self.connection.recv_match(blocking=True, timeout=0.05)
            if message is not None and wanted(message):
                return message
        return None

    def command_round_trip_ms(self) -> tuple[float, int]:
        """A hold command's round trip [ms] and how many times it was sent: a command whose ACK has not
        come in ``ACK_TIMEOUT_S`` is sent again (as MAVSDK and QGroundControl do; the radio is best
        effort), and the round trip runs from the first send."""
        sent = time.monotonic_ns()
        for attempt in range(1, COMMAND_ATTEMPTS + 1):
            self.connection.mav.command_long_send(
                *VEHICLE, mavlink.MAV_CMD_NAV_LOITER_UNLIM, attempt - 1, 0, 0, 0, 0, 0, 0, 0
            )
            ack = self.receive(
                lambda m: (
                    m.get_type() == "COMMAND_ACK"
                    and m.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM
                    and m.target_system == PYMAVLINK_CLIENT[0]
                ),
                ACK_TIMEOUT_S,
            )
            if ack is not None:
                return (time.monotonic_ns() - sent) / 1e6, attempt
        raise SystemExit(f"bench: no COMMAND_ACK to {COMMAND_ATTEMPTS} sends of a command")

    def parameter_list_ms(self) -> tuple[float, int]:
        """From the first vehicle HEARTBEAT to the whole list; (ms, parameters)."""
        vehicle = VEHICLE[0]
        if self.receive(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == vehicle, 5.0) is None:
            raise SystemExit("bench: no HEARTBEAT from the vehicle in 5 s")
        start = time.monotonic_ns()
        self.connection.mav.param_request_list_send(*VEHICLE)
        seen: set[int] = set()
        count: int | None = None
        rounds = 0
        while count is None or len(seen) < count:
            value = self.receive(lambda m: m.get_type() == "PARAM_VALUE", 0.5)
            if value is not None:
                count = value.param_count
                seen.add(value.param_index)
                continue
            if count is None or rounds == COMMAND_ATTEMPTS:
                raise SystemExit(f"bench: the parameter list stopped at {len(seen)} of {count}")
            for index in set(range(count)) - seen:  # lost on the way: asked for again
                self.connection.mav.param_request_read_send(*VEHICLE, b"", index)
            rounds += 1
        return (time.monotonic_ns() - start) / 1e6, len(seen)

    def close(self) -> None:
        self.connection.close()


class MavsdkClient:
    """MAVSDK-Python on the API peer's port."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.loop = asyncio.new_event_loop()
        self.address = address
        self.mavsdk: Mavsdk | None = None

    def run(self, step: Any, timeout_s: float = 60.0) -> Any:
        return self.loop.run_until_complete(asyncio.wait_for(step, timeout_s))

    def connect(self) -> Autopilot:
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.run(self.mavsdk.add_any_connection(f"udpin://{self.address[0]}:{self.address[1]}"))
        vehicle = self.run(self.mavsdk.first_autopilot(timeout_s=30.0))
        if vehicle is None:
            raise SystemExit("bench: MAVSDK found no autopilot")
        return vehicle

    def disconnect(self) -> None:
        if self.mavsdk is not None:
            self.mavsdk.destroy()
            self.mavsdk = None

    def parameter_list_ms(self) -> tuple[float, int]:
        vehicle = self.connect()
        start = time.monotonic_ns()
        params = self.run(ParamAsync(vehicle).get_all_params())
        elapsed = (time.monotonic_ns() - start) / 1e6
        self.disconnect()
        return elapsed, len(params.float_params) + len(params.int_params)

    def command_round_trips_ms(self, count: int) -> list[float]:
        vehicle = self.connect()
        action = ActionAsync(vehicle)
        samples = []
        for _ in range(count):
            sent = time.monotonic_ns()
            self.run(action.hold())
            samples.append((time.monotonic_ns() - sent) / 1e6)
            self.run(asyncio.sleep(COMMAND_PERIOD_S))
        self.disconnect()
        return samples

    def close(self) -> None:
        self.disconnect()
        self.loop.close()


def run(commands: int, lists: int, out_dir: Path) -> dict[str, Any]:
    key = out_dir / "radio.key"
    write_signing_key(key, os.urandom(SIGNING_KEY_BYTES))
    env = {"OFNAV_RADIO_KEY_FILE": str(key), "OFNAV_ONBOARD_PARAMETERS_FILE": str(out_dir / "params.parm")}
    config = load_config(environ={**os.environ, **env})
    addresses = {name: endpoint_host_port(a) for name, a in config.mavlink.addresses().items()}
    with Launcher(out_dir / "logs", env=env) as launcher, Controls(config) as controls:
        start = bring_up_and_hover(
            launcher, controls, [("ground", "radio"), ("onboard", "radio"), ("ground", "video")]
        )
        pymav = PymavlinkClient(addresses["listen"])
        sdk = MavsdkClient(addresses["api_peer"])
        try:
            pymav_lists = [pymav.parameter_list_ms() for _ in range(lists)]
            sdk_lists = [sdk.parameter_list_ms() for _ in range(lists)]
            pymav_sends = []
            for _ in range(commands):
                pymav_sends.append(pymav.command_round_trip_ms())
                time.sleep(COMMAND_PERIOD_S)
            sdk_rtt = sdk.command_round_trips_ms(commands)
            acks_before = len(launcher.children["ground"].find("ack"))
            for _ in range(commands):
                controls.command(Hover())
                time.sleep(COMMAND_PERIOD_S)
            wait_until(
                lambda: len(launcher.children["ground"].find("ack")) >= acks_before + commands,
                10.0,
                "the operator's acks",
            )
        finally:
            pymav.close()
            sdk.close()
        acks = launcher.children["ground"].find("ack")[acks_before:]
        controls.command(Land())
        launcher.wait_for("onboard", "mode", lambda e: e["mode"] == "DISARMED", 40.0, start)
    return {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "command_round_trip": {
            "pymavlink (endpoint, udpout)": {
                **_stats([ms for ms, _ in pymav_sends]),
                "sent_again": sum(attempts - 1 for _, attempts in pymav_sends),
            },
            "MAVSDK action.hold() (API peer)": _stats(sdk_rtt),
            "ground operator (panel path)": _stats([float(a["round_trip_ms"]) for a in acks]),
        },
        "parameter_list": {
            "pymavlink": {**_stats([ms for ms, _ in pymav_lists]), "parameters": pymav_lists[0][1]},
            "MAVSDK get_all_params": {**_stats([ms for ms, _ in sdk_lists]), "parameters": sdk_lists[0][1]},
        },
    }


def report(result: dict[str, Any]) -> list[str]:
    lines = [f"{'command round trip':36s} {'count':>6s} {'p50 ms':>8s} {'p90 ms':>8s} {'max ms':>8s}"]
    for label, s in result["command_round_trip"].items():
        again = f"   ({s['sent_again']} sent again)" if "sent_again" in s else ""
        lines.append(
            f"{label:36s} {s['count']:6d} {s['p50_ms']:8.2f} {s['p90_ms']:8.2f} {s['max_ms']:8.2f}{again}"
        )
    lines.append(
        f"{'connection -> full parameter list':36s} {'count':>6s} {'p50 ms':>8s} {'p90 ms':>8s}"
        f" {'max ms':>8s}"
    )
    for label, s in result["parameter_list"].items():
        lines.append(
            f"{label:36s} {s['count']:6d} {s['p50_ms']:8.1f} {s['p90_ms']:8.1f} {s['max_ms']:8.1f}"
            f"   ({s['parameters']} parameters)"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commands", type=int, default=50, help="commands timed per client")
    parser.add_argument("--lists", type=int, default=5, help="parameter lists timed per client")
    parser.add_argument("--json", type=Path, default=Path("out/bench/mavlink_clients.json"))
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ofnav-bench-") as tmp:
        result = run(args.commands, args.lists, Path(tmp))
    for line in report(result):
        print(line)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
