"""End to end, real processes over Zenoh/UDP, on the vision estimator: take-off, hover and landing
commanded from the ground; telemetry and video at the ground; the touchdown seen by the simulator. The
ground computes the optic flow from the video in real time and the vehicle flies on it; then the radio
is cut in a hover: the flow stops with it, the hover flies blind (level, height on the barometer), and
the link-loss failsafe lands the vehicle 5.0 s after the last uplink."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from protocol.runtime.link_requests import LinkRequest
from tests.e2e_figures import record
from tests.e2e_system import System, heartbeat_age_s, truth_of

pytestmark = pytest.mark.e2e

LINK_LOSS_TIMEOUT_S = 5.0
#: The tolerance on the failsafe's timing, from the onboard's own log times.
TOLERANCE_S = 0.1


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


def test_a_radio_cut_in_a_vision_hover_flies_blind_then_fails_safe_at_5_s(system: System) -> None:
    system.take_off(1.5)
    time.sleep(2.0)
    cut_ns = time.monotonic_ns()
    system.ctl.link(LinkRequest.cut())
    failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_ns)
    assert failsafe["previous"] == "HOVER"
    delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
    assert delay_s == pytest.approx(LINK_LOSS_TIMEOUT_S, abs=TOLERANCE_S)
    # The flow stopped with the radio: the hover flew blind before the failsafe.
    blind = system.wait_event("onboard", "mode_event", lambda e: e["kind"] == "BLIND_STARTED", 5.0, cut_ns)
    assert blind["mode"] == "HOVER" and blind["mono_ns"] < failsafe["mono_ns"]
    # The emergency landing came from the link (one from the estimate first would leave none to come).
    said = system.wait_event("onboard", "mode_event", lambda e: e["kind"] == "LINK_LOST", 5.0, cut_ns)
    assert said["mode"] == "EMERGENCY_LAND" and said["previous"] == "HOVER"
    assert said["timeout_s"] == LINK_LOSS_TIMEOUT_S
    disarmed = system.wait_mode("DISARMED", 30.0, cut_ns)
    assert disarmed["previous"] == "EMERGENCY_LAND"
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_ns)
    assert abs(touchdown["vertical_speed_mps"]) < 0.6
    restored_ns = time.monotonic_ns()
    system.ctl.link(LinkRequest.restore())
    system.wait_event("onboard", "uplink_back", timeout_s=20.0, after_mono_ns=restored_ns)
    record(
        "vision_loss_radio_cut",
        emergency_after_last_uplink_s=delay_s,
        blind_after_cut_s=(blind["mono_ns"] - cut_ns) / 1e9,
        descent_s=(disarmed["t_us"] - failsafe["t_us"]) / 1e6,
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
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
