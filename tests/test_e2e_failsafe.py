"""End to end: the radio cut at random times in flight (take-off, manual). The onboard enters
EMERGENCY_LAND 5.0 s +- 0.1 s after its last valid uplink (its own log times), the vehicle lands and
disarms (simulator truth), and no uplink got through while the radio was cut (in manual, the link comes
back in the descent, and the landing goes on). One system flies the cases one after another. A cut in
a hover, on vision and MAVSDK-flown, is tests/test_e2e_mavsdk.py's.

The vehicle flies on vision: the optic flow, which reaches it over the radio, stops with the cut, and the
autonomous modes fly blind (level, height on the barometer) until the link-loss failsafe's 5 s, which
come before the 5 s the estimate's own loss would allow (it starts 0.7 s after the last flow field)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from protocol.runtime.link_requests import LinkRequest
from protocol.runtime.operator_requests import ManualMode, ManualSticks
from tests.e2e_figures import record
from tests.e2e_system import Event, System

pytestmark = pytest.mark.e2e

LINK_LOSS_TIMEOUT_S = 5.0
#: The tolerance on the failsafe's timing, from the onboard's own log times.
TOLERANCE_S = 0.1
RNG = np.random.default_rng(20240605)


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("failsafe")) as running:
        yield running


def fly_into(system: System, case: str) -> Event:
    """Take off and get into the case's mode; returns the onboard's event of entering it."""
    if case == "takeoff":
        # High enough that the climb (0.5 m/s) outlasts the cut plus the 5 s timeout.
        return system.take_off(3.5, wait_for_hover=False)
    system.take_off(1.5)
    start = time.monotonic_ns()
    system.ctl.command(ManualMode())
    entered = system.wait_mode("MANUAL", 10.0, start)
    system.ctl.command(ManualSticks(thrust=0.5))  # sticks centred: level, hover thrust
    return entered


@pytest.mark.parametrize(
    ("case", "mode", "cut_after_s", "restore_in_descent"),
    [
        # A cut in HOVER is flown on vision in a MAVSDK-flown hover by tests/test_e2e_mavsdk.py (the
        # link back in the descent there too).
        ("takeoff", "TAKEOFF", RNG.uniform(0.3, 1.5), False),
        ("manual", "MANUAL", RNG.uniform(0.5, 2.0), True),
    ],
)
def test_radio_cut_lands_the_vehicle_5_s_after_the_last_uplink(
    system: System, case: str, mode: str, cut_after_s: float, restore_in_descent: bool
) -> None:
    entered = fly_into(system, case)
    assert entered["mode"] == mode
    time.sleep(cut_after_s)
    cut_mono_ns = time.monotonic_ns()
    system.ctl.link(LinkRequest.cut())
    cut_done_ns = time.monotonic_ns()
    dropped_at_cut = system.ctl.link(LinkRequest.status()).directions["uplink"].counters.dropped_cut

    failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_mono_ns)
    assert failsafe["previous"] == mode
    delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
    assert abs(delay_s - LINK_LOSS_TIMEOUT_S) <= TOLERANCE_S, (
        f"failsafe {delay_s:.3f} s after the last uplink"
    )
    # The last valid uplink came before the cut took effect (both on the machine's monotonic clock).
    origin_ns = system.last_logged("onboard", "ready")["clock_origin_mono_ns"]
    assert origin_ns + failsafe["last_uplink_us"] * 1000 <= cut_done_ns
    lost = system.wait_event("onboard", "uplink_lost", timeout_s=5.0, after_mono_ns=cut_mono_ns)
    assert lost["last_uplink_us"] == failsafe["last_uplink_us"]

    restored_ns = None
    if restore_in_descent:
        time.sleep(1.0)
        restored_ns = time.monotonic_ns()
        system.ctl.link(LinkRequest.restore())
        said = system.wait_event(
            "onboard", "mode_event", lambda e: e["kind"] == "LINK_RESTORED", 10.0, restored_ns
        )
        assert said["mode"] == "EMERGENCY_LAND"  # the landing goes on until the operator commands

    disarmed = system.wait_mode("DISARMED", 30.0, cut_mono_ns)
    assert disarmed["previous"] == "EMERGENCY_LAND"
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_mono_ns)
    motors = system.wait_event("sim", "motors", lambda e: not e["armed"], 10.0, cut_mono_ns)
    assert motors["height_m"] < 0.2
    assert abs(touchdown["vertical_speed_mps"]) < 0.6

    if restored_ns is None:
        # Nothing from the ground got through while the radio was cut: the uplink count did not move
        # from the failsafe to the disarm, although the ground kept sending (the emulator dropped it).
        assert disarmed["uplink_messages"] == failsafe["uplink_messages"]
        status = system.ctl.link(LinkRequest.status()).directions["uplink"].counters
        assert status.dropped_cut > dropped_at_cut
        restored_ns = time.monotonic_ns()
        system.ctl.link(LinkRequest.restore())
    else:
        # The link came back in the descent: the vehicle kept landing, no mode change in between.
        modes = system.events("onboard", "mode", after_mono_ns=failsafe["mono_ns"])
        assert [m["mode"] for m in modes] == ["DISARMED"]
    back = system.wait_event("onboard", "uplink_back", timeout_s=20.0, after_mono_ns=restored_ns)
    recovery_s = (back["mono_ns"] - restored_ns) / 1e9
    record(
        "failsafe",
        case=case,
        cut_after_entering_s=round(cut_after_s, 3),
        failsafe_after_last_uplink_s=delay_s,
        descent_s=(disarmed["t_us"] - failsafe["t_us"]) / 1e6,
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
        uplink_back_after_restore_s=round(recovery_s, 3),
        restored_during_descent=restore_in_descent,
    )
