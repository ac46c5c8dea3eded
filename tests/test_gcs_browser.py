"""The GCS web panel in a real browser (headless Chromium through Playwright), on the whole real-time
system started as ``ofnav up`` starts it (:class:`sim.launch.Launcher`): a refused take-off says why;
arm, take off, hover at the commanded height (simulator truth), land and disarm, all by clicks; the
camera view shows the flow's markers, and its arrows while the vehicle is jogged forward (its pixels,
as the browser shows them); the flow keeps its 10 Hz with two tabs open; a cut of the uplink in flight
shows the failsafe's countdown, then EMERGENCY_LAND, and after Restore the telemetry is back and shows
the vehicle landed and disarmed. One system and one browser for all, in this order.

The screenshot of the panel in flight is saved as ``out/gcs/panel_in_flight.png``."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.e2e_figures import record
from tests.e2e_system import System
from tests.gcs_browser import (
    chromium,
    chromium_available,
    colour_mask,
    decode_png,
    free_tcp_port,
    mode_heading,
    wait_until,
)

pytestmark = [pytest.mark.e2e, pytest.mark.browser]

if not chromium_available():
    if os.environ.get("CI"):
        raise RuntimeError(
            "the GCS browser tests need /usr/bin/chromium and playwright (.ci/run installs them)"
        )
    pytest.skip("no /usr/bin/chromium or no playwright: apt-get install chromium", allow_module_level=True)

ARTEFACTS = Path(__file__).resolve().parent.parent / "out" / "gcs"
TAKEOFF_HEIGHT_M = 1.5
#: The camera view's colours (ground.gcs.overlay), as a JPEG in the browser shows them.
GREEN, RED = (40, 220, 40), (255, 40, 40)


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    env = {"OFNAV_GROUND_GCS_PORT": str(free_tcp_port())}
    with System(tmp_path_factory.mktemp("gcs"), env=env) as running:
        yield running


@pytest.fixture(scope="module")
def browser(system: System) -> Iterator[object]:
    with chromium() as context:
        yield context


@pytest.fixture(scope="module")
def page(system: System, browser: object) -> object:
    address = system.launcher.children["ground"].last("ready")["gcs_panel"]
    print(f"GCS panel at {address}")
    page = browser.new_page()  # type: ignore[attr-defined]
    page.goto(address)
    mode_heading(page, "DISARMED").wait_for()
    return page


def click(page: object, label: str) -> None:
    button = page.get_by_role("button", name=label, exact=True)  # type: ignore[attr-defined]
    button.click()


def truth_height_m(system: System) -> float | None:
    truth = system.ctl.ground_status()["truth"]
    return None if truth is None else truth["height_m"]


def take_off(system: System, page: object) -> None:
    click(page, "Arm")
    mode_heading(page, "IDLE").wait_for()
    click(page, "Take off")
    mode_heading(page, "HOVER").wait_for(timeout=40_000)


def wait_landed_and_disarmed(page: object, timeout_ms: int = 40_000) -> None:
    mode_heading(page, "DISARMED").wait_for(timeout=timeout_ms)
    page.get_by_text(re.compile("landed state on the ground")).wait_for(timeout=timeout_ms)  # type: ignore[attr-defined]


def camera_markers(page: object) -> tuple[np.ndarray, int, int, int]:
    """The camera view as the browser shows it, and how many regions have a valid marker (green),
    an invalid one (red), and green pixels beyond their dot (an arrow)."""
    label = page.get_by_text("camera (320x240, shown x2)")  # type: ignore[attr-defined]
    image = decode_png(label.locator("xpath=following::img[1]").screenshot())
    h, w = image.shape[:2]
    green, red = colour_mask(image, GREEN), colour_mask(image, RED)
    valid = invalid = arrows = 0
    for fx in (1 / 6, 1 / 2, 5 / 6):  # the 9 region centres, as fractions of the image
        for fy in (1 / 6, 1 / 2, 5 / 6):
            u, v = round(fx * w), round(fy * h)
            r = max(4, round(0.03 * w))
            near_g = green[v - r : v + r, u - r : u + r].sum()
            near_r = red[v - r : v + r, u - r : u + r].sum()
            valid += near_g > 3
            invalid += near_r > 3
            ring = green[v - 4 * r : v + 4 * r, u - 4 * r : u + 4 * r].sum() - near_g
            arrows += ring > 3
    return image, valid, invalid, arrows


def test_a_refused_take_off_shows_the_vehicle_s_reason(system: System, page: object) -> None:
    click(page, "Take off")
    page.get_by_text(re.compile("take-off refused: disarmed, arm first")).first.wait_for()  # type: ignore[attr-defined]
    assert system.ctl.ground_status()["vehicle"]["mode"] == "DISARMED"


def test_fly_from_the_browser_take_off_hover_land(system: System, page: object, browser: object) -> None:
    take_off(system, page)
    wait_until(
        lambda: abs((truth_height_m(system) or 0.0) - TAKEOFF_HEIGHT_M) < 0.15,
        20.0,
        f"the simulator's vehicle at {TAKEOFF_HEIGHT_M} m",
    )
    time.sleep(3.0)  # the plots and trails fill
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTEFACTS / "panel_in_flight.png"
    page.screenshot(path=str(shot))  # type: ignore[attr-defined]
    print(f"screenshot of the panel in flight: {shot}")

    # The camera view: a marker at every region, valid vectors in hover over grass.
    _, valid, invalid, _ = camera_markers(page)
    assert valid + invalid >= 9, (valid, invalid)
    assert valid >= 3, (valid, invalid)
    # Jog forward (held): the flow's arrows; released: hover.
    jog = page.get_by_role("button", name="Jog forward", exact=True)  # type: ignore[attr-defined]
    box = jog.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)  # type: ignore[attr-defined]
    page.mouse.down()  # type: ignore[attr-defined]
    mode_heading(page, "VELOCITY").wait_for(timeout=10_000)
    time.sleep(2.0)
    _, valid, invalid, arrows = camera_markers(page)
    page.mouse.up()  # type: ignore[attr-defined]
    assert arrows >= 3, (valid, invalid, arrows)
    mode_heading(page, "HOVER").wait_for(timeout=10_000)

    # A second tab: the flow keeps its 10 Hz while both are served.
    one_tab, before = system.ctl.ground_status(), system.last_status("ground")
    second = browser.new_page()  # type: ignore[attr-defined]
    second.goto(system.launcher.children["ground"].last("ready")["gcs_panel"])
    mode_heading(second, "HOVER").wait_for()
    time.sleep(2.0)
    start = system.ctl.ground_status()
    time.sleep(10.0)
    status, after = system.ctl.ground_status(), system.last_status("ground")
    flow, panel = status["flow"], status["gcs"]
    cpu_pct = 100.0 * (after["cpu_s"] - before["cpu_s"]) / (after["uptime_s"] - before["uptime_s"])
    # The video the simulator managed to send in the window sets the rate the flow can reach
    # (25 Hz gives 10 Hz); on a loaded machine the simulator's camera may miss frames.
    frames = status["video"]["frames_received"] - start["video"]["frames_received"]
    record(
        "gcs_two_tabs",
        flow_one_tab=one_tab["flow"],
        flow_two_tabs=flow,
        video_rate_hz=frames / 10.0,
        panel=panel,
        ground_cpu_pct_two_tabs=cpu_pct,
    )
    assert panel["clients"] >= 2
    # The ground keeps up: each field goes out within a flow period of its frame, and every pair of
    # the video that came makes its field.
    assert flow["frame_to_flow_p99_ms"] < 100.0, flow
    assert flow["rate_hz"] >= 0.95 * (frames / 10.0) / 2.5, (flow, frames)
    assert flow["rate_hz"] >= 8.0, flow
    second.close()

    click(page, "Land")
    wait_landed_and_disarmed(page)
    assert system.ctl.ground_status()["truth"]["on_ground"]


def test_cut_link_in_flight_counts_down_lands_and_restore_brings_telemetry_back(
    system: System, page: object
) -> None:
    take_off(system, page)
    page.get_by_role("tab", name="Link").click()  # type: ignore[attr-defined]
    click(page, "Cut link")  # the uplink (the default direction): the telemetry keeps coming
    page.get_by_text(re.compile(r"failsafe in \d")).wait_for(timeout=10_000)  # type: ignore[attr-defined]
    mode_heading(page, "EMERGENCY_LAND").wait_for(timeout=15_000)
    # The radio's session ends 10 s after the cut (its lease: no keep-alive from the ground), the
    # downlink with it, so the telemetry may be gone by now; the landing goes on after the restore.
    click(page, "Restore link")
    page.get_by_text(re.compile(r"uplink open")).first.wait_for()  # type: ignore[attr-defined]
    page.get_by_role("heading", name=re.compile(r"^DISARMED$")).wait_for(timeout=40_000)  # type: ignore[attr-defined]
    page.get_by_text(re.compile("landed state on the ground")).wait_for()  # type: ignore[attr-defined]
    status = system.ctl.ground_status()
    assert status["vehicle"]["heartbeat_age_s"] < 3.0 and status["truth"]["on_ground"]
    modes = [e["mode"] for e in system.events("onboard", "mode")]
    assert modes[-2:] == ["EMERGENCY_LAND", "DISARMED"], modes
