"""End to end: the ground process restarted in flight, back within 5 s: no failsafe; the optic flow and
the telemetry resume. The vehicle flies on vision: while the ground is away it has no flow and flies
blind (level, height on the barometer), and the hover resumes when the flow is back."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.e2e_figures import record
from tests.e2e_system import System

pytestmark = pytest.mark.e2e

FLOW_AT_ONBOARD = "ofnav/1/video -> ofnav/1/radio/uplink"


def flows_at_onboard(system: System, after_mono_ns: int = 0) -> int:
    status = system.wait_status("onboard", lambda e: True, 5.0, after_mono_ns)
    return status["runner"]["latency"].get(FLOW_AT_ONBOARD, 0)


def test_ground_restart_in_flight_within_5_s(tmp_path: Path) -> None:
    with System(tmp_path) as system:
        system.take_off(1.5)
        time.sleep(2.0)
        flows_before = flows_at_onboard(system, time.monotonic_ns())
        assert flows_before > 0
        stop_ns = time.monotonic_ns()
        uplink_at_stop = system.wait_status("onboard", lambda e: True, 5.0, stop_ns)["uplink_messages"]
        assert system.launcher.stop_one("ground") == 0
        system.launcher.start_one("ground")
        system.launcher.wait_ready(30.0, ["ground"])
        ready_ns = system.last_logged("ground", "ready")["mono_ns"]
        session = system.wait_event(
            "onboard", "link", lambda e: e["link"] == "radio" and e["state"] == "up", 10.0, stop_ns
        )
        # The new ground's uplink reaches the vehicle.
        status = system.wait_status(
            "onboard", lambda e: e["uplink_messages"] > uplink_at_stop + 5, 10.0, session["mono_ns"]
        )
        # Telemetry at the new ground (the control client's session reconnects by itself).
        time.sleep(2.0)
        ground = system.ctl.ground_status()
        assert ground.vehicle.mode == "HOVER" and ground.vehicle.height_m is not None
        assert ground.video.frames_received > 0
        flows_after = flows_at_onboard(system, time.monotonic_ns())
        assert flows_after > flows_before
        # A silence of the uplink over 1 s is logged when it ends; a quicker restart leaves none.
        gaps = [e["silence_s"] for e in system.events("onboard", "uplink_gap", stop_ns)]
        assert max(gaps, default=0.0) < 5.0
        assert not system.events("onboard", "uplink_lost", stop_ns)
        assert [m["mode"] for m in system.events("onboard", "mode", stop_ns)] == []
        record(
            "ground_restart",
            ground_down_to_ready_s=round((ready_ns - stop_ns) / 1e9, 3),
            uplink_silence_s=max(gaps) if gaps else "under 1 s",
            radio_session_after_ground_ready_s=round((session["mono_ns"] - ready_ns) / 1e9, 3),
            uplink_messages_after=status["uplink_messages"] - uplink_at_stop,
            flows_at_onboard_before=flows_before,
            flows_at_onboard_after=flows_after,
        )
        system.land()
