"""End to end under load: the real-time system with a CPU hog on both cores (one busy process per core at
nice 0, :class:`bench.cpu_hog.CpuHog`), from before the take-off to the end. In a 60 s hover on vision:
no false failsafe (no mode change, no ``uplink_lost``), the optic flow at the ground >= 8 Hz in every
status line (its rate over the last 10 s), the vehicle kept at its height (simulator truth). Then the
radio cut: EMERGENCY_LAND 5.0-5.2 s after the last valid uplink (the onboard's own log times, as
tests/test_e2e_failsafe.py measures it), and the landing.

The launcher runs the system's processes at niceness -10, each in its own session (:mod:`ofnav.launch`),
ahead of the hog at 0. The sim's deadlines under the hog, the hogs' CPU time and the failsafe's
timing go to ``out/e2e/figures.jsonl``."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest

from bench.cpu_hog import CpuHog
from bench.realtime_deadlines import measure_window
from protocol.runtime.link_requests import LinkRequest
from tests.e2e_figures import record
from tests.e2e_system import Event, System, truth_of

pytestmark = pytest.mark.e2e

HOVER_S = 60.0
HEIGHT_M = 1.5
#: The ground's flow rate is over the last 10 s: a status line is a 10 s window.
MIN_FLOW_HZ = 8.0
LINK_LOSS_TIMEOUT_S = 5.0
#: The failsafe's window under load [s after the last uplink]: the timeout, and 0.2 s of lateness.
FAILSAFE_WINDOW_S = (5.0, 5.2)
#: The hover's height held within this of the command [m] (truth).
HEIGHT_TOLERANCE_M = 0.3
#: The hog's own bound: the module's flights and their margins [s].
HOG_LIMIT_S = 400.0


@pytest.fixture(scope="module")
def loaded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[System, CpuHog]]:
    with System(tmp_path_factory.mktemp("load")) as system, CpuHog(HOG_LIMIT_S) as hog:
        yield system, hog
    assert hog.started is not None
    # What the hogs got of the machine (the system's processes run at the launcher's niceness, ahead
    # of them): for the record, and a hog that got nothing was no load.
    wall_s = time.monotonic() - hog.started
    record("load_hog", cpu_s=[round(c, 1) for c in hog.cpu_s], wall_s=round(wall_s, 1))
    assert all(c > 0 for c in hog.cpu_s), f"a hog did not spin: {hog.cpu_s}"


def test_hover_under_load_no_false_failsafe_and_flow_at_8_hz(loaded: tuple[System, CpuHog]) -> None:
    system, _ = loaded
    system.take_off(HEIGHT_M)
    start = time.monotonic_ns()
    sim_before = system.wait_status("sim", lambda e: True, 5.0, start)
    heights = []
    deadline = time.monotonic() + HOVER_S
    while time.monotonic() < deadline:
        time.sleep(1.0)
        heights.append(truth_of(system.ctl.ground_status()).height_m)
    end = time.monotonic_ns()
    sim_after = system.wait_status("sim", lambda e: True, 5.0, end)

    assert [m["mode"] for m in system.events("onboard", "mode", start)] == []
    assert not system.events("onboard", "uplink_lost", start)
    # Every status line whose 10 s window lies in the hover.
    windows: list[Event] = [
        e for e in system.events("ground", "status", start + 10_000_000_000) if e["mono_ns"] <= end
    ]
    assert len(windows) >= HOVER_S - 15, f"{len(windows)} ground status lines in {HOVER_S:.0f} s"
    rates = [e["flow"]["rate_hz"] for e in windows]
    assert min(rates) >= MIN_FLOW_HZ, f"flow rate {min(rates)} Hz at the ground"
    assert max(abs(h - HEIGHT_M) for h in heights) <= HEIGHT_TOLERANCE_M, heights
    deadlines = measure_window(sim_before, sim_after)
    record(
        "load_hover",
        hover_s=HOVER_S,
        load_average=os.getloadavg(),
        flow_rate_min_hz=min(rates),
        flow_max_gap_ms=max(e["flow"]["max_gap_ms"] for e in windows),
        height_error_max_m=round(max(abs(h - HEIGHT_M) for h in heights), 3),
        sim_cpu_pct=deadlines["sim_cpu_pct"],
        sim_tasks={
            name: {k: t[k] for k in ("runs", "missed", "p99_late_ms", "p999_late_ms", "max_late_ms")}
            for name, t in deadlines["tasks"].items()
        },
        onboard_control=system.last_status("onboard")["runner"]["tasks"]["control"],
    )


def test_radio_cut_under_load_lands_5_0_to_5_2_s_after_the_last_uplink(
    loaded: tuple[System, CpuHog],
) -> None:
    system, _ = loaded
    assert system.last_status("onboard")["mode"] == "HOVER"
    cut_ns = time.monotonic_ns()
    system.ctl.link(LinkRequest.cut())
    failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_ns)
    assert failsafe["previous"] == "HOVER"
    delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
    low, high = FAILSAFE_WINDOW_S
    assert low <= delay_s <= high, f"failsafe {delay_s:.3f} s after the last uplink"
    disarmed = system.wait_mode("DISARMED", 40.0, cut_ns)
    assert disarmed["previous"] == "EMERGENCY_LAND"
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_ns)
    assert abs(touchdown["vertical_speed_mps"]) < 0.6
    system.ctl.link(LinkRequest.restore())
    record(
        "load_failsafe",
        failsafe_after_last_uplink_s=delay_s,
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
    )
