"""End to end: faults injected into the running system over the fault links, on the ground (the links
and their effects, not the flight: the lockstep tests fly through them). ``ofnav fault camera_black``
shows in the simulator's status and ends with ``ofnav fault clear``; a CPU starvation of the flight
software really blocks its loop, which says so and says when it is on time again; the launcher kills
and restarts the ground, and the vehicle hears the new one."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from ofnav.cli import main
from ofnav.launcher_faults import GroundRestarts
from protocol.faults import Fault, FaultKind, FaultRequest, FaultTarget
from protocol.runtime.fault_client import FaultClient
from protocol.topics import Topics
from tests.e2e_system import System

pytestmark = pytest.mark.e2e


def test_faults_take_effect_and_clear_in_the_running_system(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    with System(tmp_path) as system:
        for key, value in system.env.items():
            monkeypatch.setenv(key, value)  # `ofnav fault` finds this system's links
        config = system.config
        with FaultClient(config.links, Topics(config.vehicle.id), config.zenoh) as faults:
            # The simulator's camera, through the command line.
            start = time.monotonic_ns()
            assert main(["fault", "camera_black", "--duration", "60", "--timeout", "10"]) == 0
            assert "camera_black: since t=" in capsys.readouterr().out
            logged = system.wait_event("sim", "fault", lambda e: e["kind"] == "camera_black", 10.0, start)
            assert logged["duration_s"] == 60.0
            system.wait_status("sim", lambda e: e["faults"] == ["camera_black"], 10.0, logged["mono_ns"])
            assert main(["fault", "clear", "--timeout", "10"]) == 0
            cleared = system.wait_event("sim", "fault", lambda e: e["kind"] == "clear", 10.0, start)
            system.wait_status("sim", lambda e: e["faults"] == [], 10.0, cleared["mono_ns"])
            assert faults.ask(FaultTarget.SIM, FaultRequest(), 10.0).active == ()

            # The flight computer's CPU: the loop blocked 30 ms a step, for 2 s.
            (status,) = faults.inject(Fault(FaultKind.CPU_STARVE, duration_s=2.0, magnitude=30.0), 10.0)
            assert [a.fault.kind for a in status.active] == [FaultKind.CPU_STARVE]
            late = system.wait_event(
                "onboard", "statustext", lambda e: e["text"].startswith("control loop late"), 10.0, start
            )
            back = system.wait_event(
                "onboard",
                "statustext",
                lambda e: e["text"].startswith("control loop on time again"),
                15.0,
                late["mono_ns"],
            )
            assert back["mono_ns"] - late["mono_ns"] >= 2.0e9  # the starvation's 2 s, then a second on time
            lag = system.wait_status("onboard", lambda e: True, 10.0, back["mono_ns"])["control_lag"]
            assert lag["max_lag_ms"] >= 30.0 and lag["late"] is False
            # On the ground it does not land: it cannot.
            assert system.events("onboard", "mode", start) == []
            assert faults.ask(FaultTarget.ONBOARD, FaultRequest(), 10.0).active == ()

        # The ground station killed and started again by the launcher, back after 1 s.
        restarts = GroundRestarts(system.launcher)
        old_pid = system.launcher.children["ground"].pid
        killed = time.monotonic_ns()
        status = restarts.service.handle(FaultRequest(Fault(FaultKind.GROUND_RESTART, duration_s=1.0)))
        assert [a.fault.kind for a in status.active] == [FaultKind.GROUND_RESTART]
        assert restarts.wait(90.0) and restarts.failures == []
        ground = system.launcher.children["ground"]
        assert ground.pid != old_pid and ground.alive()
        assert system.launcher.history["ground"][0].popen.returncode == -9  # killed, not stopped
        system.wait_event(
            "onboard", "link", lambda e: e["link"] == "radio" and e["state"] == "up", 30.0, killed
        )
        uplinks = system.wait_status("onboard", lambda e: True, 10.0, ground.require("ready")["mono_ns"])
        system.wait_status(
            "onboard", lambda e: e["uplink_messages"] > uplinks["uplink_messages"], 10.0, uplinks["mono_ns"]
        )
        system.stop()  # before the restarts' worker ends (its end would stop the ground it started)
        restarts.close()
