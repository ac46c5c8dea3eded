"""End to end: a hard cut. The onboard runs in its own network namespace, joined to the host by two veth
pairs, one for the radio (to the link emulator) and one for the on-vehicle wiring (to the simulator).
``ip link set <radio veth> down`` cuts the radio as a dead radio would, below every process: the
failsafe timing is the same; link up, the sessions come back by themselves.

Needs root (``ip netns``); when the namespace cannot be made the test fails and says why. The vehicle
flies on vision, as in tests/test_e2e_failsafe.py."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from protocol.runtime.link_requests import LinkRequest
from tests.e2e_figures import record
from tests.e2e_system import System, heartbeat_age_s
from tests.netns import ip

pytestmark = pytest.mark.e2e


@dataclass(frozen=True)
class Namespace:
    name: str
    radio_host_if: str
    radio_host_ip: str
    radio_vehicle_ip: str
    wiring_host_ip: str
    wiring_vehicle_ip: str


@pytest.fixture
def namespace() -> Iterator[Namespace]:
    n = os.getpid() % 100_000
    subnet = f"10.213.{os.getpid() % 250}"
    ns = Namespace(
        name=f"ofnav-e2e-{n}",
        radio_host_if=f"ofr{n}h",
        radio_host_ip=f"{subnet}.1",
        radio_vehicle_ip=f"{subnet}.2",
        wiring_host_ip=f"{subnet}.5",
        wiring_vehicle_ip=f"{subnet}.6",
    )
    steps = [
        ("netns", "add", ns.name),
        ("netns", "exec", ns.name, "ip", "link", "set", "lo", "up"),
        # With a veth down its subnet's route goes; without this, datagrams for the vehicle would take
        # the host's default route out of the machine instead of failing.
        ("route", "add", "unreachable", f"{subnet}.0/29", "metric", "1000"),
    ]
    for kind, host_ip, vehicle_ip in (
        ("r", ns.radio_host_ip, ns.radio_vehicle_ip),
        ("w", ns.wiring_host_ip, ns.wiring_vehicle_ip),
    ):
        host_if, vehicle_if = f"of{kind}{n}h", f"of{kind}{n}n"
        steps += [
            ("link", "add", host_if, "type", "veth", "peer", "name", vehicle_if),
            ("link", "set", vehicle_if, "netns", ns.name),
            ("addr", "add", f"{host_ip}/30", "dev", host_if),
            ("link", "set", host_if, "up"),
            ("netns", "exec", ns.name, "ip", "addr", "add", f"{vehicle_ip}/30", "dev", vehicle_if),
            ("netns", "exec", ns.name, "ip", "link", "set", vehicle_if, "up"),
        ]
    try:
        for step in steps:
            ip(*step)
    except (RuntimeError, FileNotFoundError) as error:
        cleanup(ns, n, subnet)
        pytest.fail(f"cannot make the onboard's network namespace (needs root and iproute2): {error}")
    try:
        yield ns
    finally:
        cleanup(ns, n, subnet)


def cleanup(ns: Namespace, n: int, subnet: str) -> None:
    for args in (
        ("link", "del", f"ofr{n}h"),
        ("link", "del", f"ofw{n}h"),
        ("netns", "del", ns.name),
        ("route", "del", "unreachable", f"{subnet}.0/29", "metric", "1000"),
    ):
        subprocess.run(["ip", *args], capture_output=True, check=False)


def test_hard_cut_of_the_onboard_radio_interface(tmp_path: Path, namespace: Namespace) -> None:
    hosts = {
        "RADIO": namespace.radio_vehicle_ip,  # the onboard listens in its namespace
        "WIRING": namespace.wiring_host_ip,  # the simulator listens on the host end of the wiring
        "TRUTH_FEED": namespace.wiring_host_ip,
    }
    prefixes = {"onboard": ["ip", "netns", "exec", namespace.name]}
    with System(tmp_path, hosts=hosts, prefixes=prefixes) as system:
        system.take_off(1.5)
        time.sleep(1.0)
        cut_ns = time.monotonic_ns()
        ip("link", "set", namespace.radio_host_if, "down")
        failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_ns)
        delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
        assert abs(delay_s - 5.0) <= 0.1, f"failsafe {delay_s:.3f} s after the last uplink"
        disarmed = system.wait_mode("DISARMED", 30.0, cut_ns)
        assert disarmed["uplink_messages"] == failsafe["uplink_messages"]
        system.wait_event("sim", "motors", lambda e: not e["armed"], 10.0, cut_ns)
        touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_ns)
        # The relay could not send to the dead interface: counted, not fatal.
        relay = system.ctl.link(LinkRequest.status()).relay
        assert relay.unreachable_uplink > 0
        # Past the 10 s lease the radio session is gone on both ends.
        system.wait_event(
            "onboard", "link", lambda e: e["link"] == "radio" and e["state"] == "down", 20.0, cut_ns
        )
        up_ns = time.monotonic_ns()
        ip("link", "set", namespace.radio_host_if, "up")
        session = system.wait_event(
            "onboard", "link", lambda e: e["link"] == "radio" and e["state"] == "up", 20.0, up_ns
        )
        back = system.wait_event("onboard", "uplink_back", timeout_s=20.0, after_mono_ns=up_ns)
        time.sleep(1.5)
        assert heartbeat_age_s(system.ctl.ground_status()) < 2.0
        record(
            "hard_cut_netns",
            failsafe_after_last_uplink_s=delay_s,
            touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
            radio_session_back_after_link_up_s=round((session["mono_ns"] - up_ns) / 1e9, 3),
            uplink_back_after_link_up_s=round((back["mono_ns"] - up_ns) / 1e9, 3),
            relay=relay,
        )
