"""End to end, real processes over Zenoh/UDP, on the vision estimator: take-off, hover and landing
commanded from the ground; telemetry and video at the ground; the touchdown seen by the simulator. The
ground computes the optic flow from the video in real time and the vehicle flies on it. (The radio cut
in a hover on vision, the flow gone with it, is flown by tests/test_e2e_mavsdk.py.)"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from tests.e2e_figures import record
from tests.e2e_system import System, heartbeat_age_s, truth_of

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("flight")) as running:
        yield running


def test_take_off_hover_land_on_vision_with_telemetry_at_the_ground(system: System) -> None:
    before = system.ctl.ground_status()
    start = time.monotonic_ns()
    hover = system.take_off(1.5)
    assert hover["previous"] == "TAKEOFF" and hover["estimator"] == "vision"
    time.sleep(5.0)
    ground = system.ctl.ground_status()
    # Telemetry: the ground sees the mode, a fresh heartbeat and the height the vehicle reports.
    assert ground.vehicle.mode == "HOVER" and ground.vehicle.armed
    assert heartbeat_age_s(ground) < 2.5
    assert ground.vehicle.height_m == pytest.approx(1.5, abs=0.2)
    assert truth_of(ground).height_m == pytest.approx(1.5, abs=0.25)
    assert ground.radio.dropped == 0
    # Video: 76,824-byte frames at 25 Hz over UDP, each arriving whole or not at all.
    video = ground.video
    assert video.frames_received > before.video.frames_received + 100
    assert video.frames_malformed == 0
    # The 3NKF loop over the real links: flow fields in, predictions out, the estimate healthy.
    vision = system.wait_status("onboard", lambda e: True, 5.0, time.monotonic_ns())["vision"]
    assert vision["healthy"] and vision["flow_fields"] > 50 and vision["predictions_sent"] > 50
    assert vision["flow_bad"] == 0
    system.land()
    touchdown = system.wait_event("sim", "touchdown", after_mono_ns=start, timeout_s=10)
    assert abs(touchdown["vertical_speed_mps"]) < 0.5
    motors = system.wait_event("sim", "motors", lambda e: not e["armed"], 10, start)
    assert motors["height_m"] < 0.2
    final = system.ctl.ground_status()
    ground_status = system.wait_status("ground", lambda e: True, 5.0, time.monotonic_ns())
    record(
        "flight",
        estimator="vision",
        frames_received=final.video.frames_received,
        frames_missing_in_sequence=final.video.frames_missing,
        frames_malformed=final.video.frames_malformed,
        flow_fields_at_vehicle=vision["flow_fields"],
        flow_too_late=vision["flow_too_late"],
        predictions_sent=vision["predictions_sent"],
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
        ground_latency=ground_status["runner"]["latency"],
    )


def test_every_process_exits_cleanly(system: System) -> None:
    statuses = system.stop()
    assert statuses == {"ground": 0, "onboard": 0, "linkemu": 0, "sim": 0}
    sim_stopped = system.last_logged("sim", "stopped")
    ground_stopped = system.last_logged("ground", "stopped")
    onboard_stopped = system.last_logged("onboard", "stopped")
    record(
        "flight_processes",
        frames_rendered=sim_stopped["frames_rendered"],
        frames_superseded_in_inbox=ground_stopped["runner"]["superseded"],
        sim_missed_deadlines=sim_stopped["runner"]["missed_deadlines"],
        onboard_missed_deadlines=onboard_stopped["runner"]["missed_deadlines"],
    )
