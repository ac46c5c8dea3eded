"""End to end, real processes on vision: MAVSDK-Python (the native MAVSDK library in its wheel) flies
the vehicle through the ground's MAVLink endpoint, as a user's first script would, listening where the
ground sends to API clients (MAVSDK's ``udpin://0.0.0.0:14540``, here on the system's own port).

- Parameters: reads one of each type, lists them all, sets one (kept in the run's parameter file) and
  has a value refused (MAVSDK retries, then fails; the vehicle says why in a STATUSTEXT and keeps its
  value).
- A flight: connects (a generic autopilot), waits until MAVSDK's health says local position and
  armable, arms, takes off (MAVSDK sends the height it was set in param7), hovers, flies four
  offboard velocity steps (its 20 Hz setpoints; the HEARTBEAT must say OFFBOARD or MAVSDK stops
  them after 3 s), stops offboard (hold), lands and sees the disarm.
- The radio's uplink cut in a MAVSDK-flown hover on vision: the flow stops with it and the hover flies
  blind, the failsafe lands the vehicle 5.0 s after the last uplink (the link's failsafe, not the
  estimate's), and MAVSDK, still hearing the vehicle, sees the landing and, the uplink back while it
  lands (the landing goes on), the disarm; the touchdown is gentle.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest
from mavsdk.asyncio import Autopilot
from mavsdk.asyncio.plugins.offboard import VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode
from mavsdk.plugins.param import ParamError

from onboard.parameters.spec import ParamKind
from onboard.parameters.store import ParameterFile
from onboard.parameters.tunables import TUNABLES
from protocol.runtime.config import endpoint_host_port
from protocol.runtime.link_requests import LinkDirection, LinkRequest
from tests.e2e_system import System, truth_of
from tests.mavsdk_session import MavsdkSession

pytestmark = pytest.mark.e2e

#: The offboard steps: north/east velocity [m/s], each held this long [s].
STEPS = ((0.5, 0.0), (0.0, 0.5), (-0.5, 0.0), (0.0, -0.5))
STEP_S = 3.0
#: The link-loss failsafe's timeout [s] (paper 6.1) and how far from it the onboard may act [s] (its
#: 50 Hz control step and the timing of a loaded machine).
LINK_LOSS_TIMEOUT_S = 5.0
TOLERANCE_S = 0.1


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("mavsdk")) as running:
        yield running


def api_peer(system: System) -> tuple[str, int]:
    """Where the ground's MAVLink endpoint sends the vehicle's messages to API clients unasked."""
    return endpoint_host_port(system.env["OFNAV_MAVLINK_API_PEER"])


@pytest.fixture
def script(system: System) -> Iterator[MavsdkSession]:
    session = MavsdkSession(*api_peer(system))
    try:
        yield session
    finally:
        session.close()


def test_mavsdk_reads_and_sets_parameters_and_a_refused_value_is_kept(
    system: System, script: MavsdkSession
) -> None:
    assert script.run(script.param.get_param_float("TKO_HEIGHT")) == pytest.approx(1.5)
    assert script.run(script.param.get_param_int("HOVER_POS_HOLD")) == 1
    every = script.run(script.param.get_all_params())
    floats = {p.name for p in every.float_params}
    ints = {p.name for p in every.int_params}
    assert floats == {s.name for s in TUNABLES if s.kind is ParamKind.REAL32}
    assert ints == {s.name for s in TUNABLES if s.kind is ParamKind.INT32}

    script.run(script.param.set_param_float("POS_APPR_SPEED", 0.8))
    assert script.run(script.param.get_param_float("POS_APPR_SPEED")) == pytest.approx(0.8)
    kept = ParameterFile(system.out_dir / "parameters.parm").load()
    assert kept["POS_APPR_SPEED"] == pytest.approx(0.8)

    # Refused: answered with the value kept, which MAVSDK retries against and then gives up on.
    with pytest.raises(ParamError):
        script.run(script.param.set_param_float("LINK_TIMEOUT", 0.0))
    assert script.run(script.param.get_param_float("LINK_TIMEOUT")) == 5.0
    script.pause(0.5)
    assert "parameter refused: LINK_TIMEOUT: 0 is outside [1, 30] s" in script.texts
    logged = [e["text"] for e in system.events("onboard", "statustext")]
    assert "parameter refused: LINK_TIMEOUT: 0 is outside [1, 30] s" in logged
    script.run(script.param.set_param_float("POS_APPR_SPEED", 1.0))  # back to the default


def test_mavsdk_flies_take_off_hover_offboard_velocity_steps_and_landing(
    system: System, script: MavsdkSession
) -> None:
    assert script.run(script.vehicle.autopilot_type()) == Autopilot.GENERIC
    health = script.run(
        script.first(script.telemetry.subscribe_health(), lambda h: h.is_local_position_ok and h.is_armable),
        timeout_s=60.0,
    )
    assert health.is_gyrometer_calibration_ok and health.is_home_position_ok
    assert not health.is_global_position_ok  # no GPS, and the vehicle does not pretend to have one

    start = time.monotonic_ns()
    script.run(script.action.set_takeoff_altitude(1.5))
    script.run(script.action.arm())
    system.wait_mode("IDLE", 15.0, start)
    script.run(script.action.takeoff())
    system.wait_mode("HOVER", 30.0, start)
    position = script.run(script.telemetry.position())
    assert position.relative_altitude_m == pytest.approx(1.5, abs=0.25)
    assert script.run(script.telemetry.flight_mode()) == FlightMode.HOLD

    hover = time.monotonic_ns()
    script.pause(3.0)
    assert system.events("onboard", "mode", hover) == []  # it holds, nothing changes

    script.run(script.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0)))
    script.run(script.offboard.start())
    for north, east in STEPS:
        script.run(script.offboard.set_velocity_ned(VelocityNedYaw(north, east, 0.0, 0.0)))
        script.pause(STEP_S / 2)
        before = np.array(truth_of(system.ctl.ground_status()).position_ned_m[:2])
        script.pause(STEP_S / 2)
        after = np.array(truth_of(system.ctl.ground_status()).position_ned_m[:2])
        flown = (after - before) / (STEP_S / 2)
        np.testing.assert_allclose(flown, [north, east], atol=0.15, err_msg=f"step {north, east}")
        reported = script.run(script.telemetry.velocity_ned())
        np.testing.assert_allclose([reported.north_m_s, reported.east_m_s], [north, east], atol=0.15)
    # Well past MAVSDK's 3 s watchdog: the HEARTBEAT said OFFBOARD all along.
    assert script.run(script.offboard.is_active())
    assert script.run(script.telemetry.flight_mode()) == FlightMode.OFFBOARD
    assert system.last_logged("onboard", "mode")["mode"] == "VELOCITY"

    stop = time.monotonic_ns()
    script.run(script.offboard.stop())
    system.wait_mode("HOVER", 10.0, stop)
    script.pause(2.0)
    assert script.run(script.telemetry.flight_mode()) == FlightMode.HOLD

    land = time.monotonic_ns()
    script.run(script.action.land())
    system.wait_mode("LAND", 10.0, land)
    system.wait_mode("DISARMED", 40.0, land)
    assert (
        script.run(script.first(script.telemetry.subscribe_armed(), lambda armed: not armed), timeout_s=10.0)
        is False
    )
    assert truth_of(system.ctl.ground_status()).on_ground
    for words in ("TAKEOFF: climbing to 1.50 m", "VELOCITY: velocity reference", "DISARMED: touchdown"):
        assert words in script.texts, words


def test_a_radio_cut_in_a_mavsdk_flown_hover_lands_and_mavsdk_sees_it(
    system: System, script: MavsdkSession
) -> None:
    script.run(
        script.first(script.telemetry.subscribe_health(), lambda h: h.is_local_position_ok and h.is_armable),
        timeout_s=60.0,
    )
    start = time.monotonic_ns()
    script.run(script.action.set_takeoff_altitude(1.5))
    script.run(script.action.arm())
    script.run(script.action.takeoff())
    system.wait_mode("HOVER", 30.0, start)
    script.pause(3.0)

    cut = time.monotonic_ns()
    system.ctl.link(LinkRequest.cut(LinkDirection.UPLINK))
    try:
        failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut)
        delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
        assert abs(delay_s - LINK_LOSS_TIMEOUT_S) <= TOLERANCE_S, (
            f"failsafe {delay_s:.3f} s after the last uplink"
        )
        assert failsafe["previous"] == "HOVER"
        # The flow comes over the radio and stopped with it: the hover flew blind before the failsafe,
        # and the emergency landing came from the link (one from the estimate first would leave none).
        blind = system.wait_event("onboard", "mode_event", lambda e: e["kind"] == "BLIND_STARTED", 5.0, cut)
        assert blind["mode"] == "HOVER" and blind["mono_ns"] < failsafe["mono_ns"]
        lost = system.wait_event("onboard", "mode_event", lambda e: e["kind"] == "LINK_LOST", 5.0, cut)
        assert lost["previous"] == "HOVER" and lost["timeout_s"] == LINK_LOSS_TIMEOUT_S
        # The telemetry still comes down: MAVSDK sees the failsafe's landing and its words.
        assert script.run(
            script.first(script.telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND), 10.0
        )
    finally:
        # Back before the radio's sessions time out on the silent uplink (10 s), which would end the
        # telemetry too; the emergency landing goes on until an operator commands otherwise.
        system.ctl.link(LinkRequest.restore())
    system.wait_event("onboard", "mode_event", lambda e: e["kind"] == "LINK_RESTORED", 10.0, cut)
    system.wait_mode("DISARMED", 40.0, cut)
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut)
    assert abs(touchdown["vertical_speed_mps"]) < 0.6
    assert (
        script.run(script.first(script.telemetry.subscribe_armed(), lambda armed: not armed), 10.0) is False
    )
    assert "EMERGENCY_LAND: link lost for 5.0 s" in script.texts
    assert system.last_logged("onboard", "mode")["previous"] == "EMERGENCY_LAND"
    assert truth_of(system.ctl.ground_status()).on_ground
