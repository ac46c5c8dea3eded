"""The GCS web panel in a real browser (headless Chromium through Playwright), on the whole real-time
system started as ``ofnav up`` starts it (:class:`ofnav.launch.Launcher`), every step by clicks (or keys):

- a refused take-off says why;
- arm, take off, hover at the commanded height (simulator truth); the camera view shows the flow's
  markers, and its arrows while the vehicle is jogged forward (its pixels, as the browser shows them);
  released, the jog hovers;
- go to a position; a square trajectory moves the vehicle and stops on a click;
- manual takeover: the thrust slider (arrow keys) climbs, back to autonomous hovers; Kill asks first;
- the flow keeps its 10 Hz with two tabs open;
- land and disarm;
- link faults from the panel: loss and latency shown; a cut of the uplink in flight shows the
  failsafe's countdown, then EMERGENCY_LAND, and after Restore the telemetry is back and shows the
  vehicle landed and disarmed.

One system and one browser for all, in this order (each step starts from where the last left the
vehicle). The screenshot of the panel in flight is saved as ``out/gcs/panel_in_flight.png``."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from protocol.runtime.json_dataclass import to_json
from protocol.runtime.link_requests import LinkDirection, LinkRequest
from protocol.runtime.operator_requests import Land
from tests.e2e_figures import record
from tests.e2e_system import System, heartbeat_age_s, truth_of
from tests.gcs_browser import (
    camera_markers,
    chromium,
    free_tcp_port,
    mode_heading,
    skip_without_chromium,
    wait_until,
)

if TYPE_CHECKING:
    from playwright.sync_api import BrowserContext, Locator, Page, ViewportSize

pytestmark = [pytest.mark.e2e, pytest.mark.browser]

skip_without_chromium()

ARTEFACTS = Path(__file__).resolve().parent.parent / "out" / "gcs"
TAKEOFF_HEIGHT_M = 1.5
VIEWPORT: ViewportSize = {"width": 1600, "height": 1000}
SCREENSHOT_VIEWPORT: ViewportSize = {"width": 1600, "height": 2200}


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    # The whole system as `ofnav up` starts it: the vehicle flies on vision, the panel drives it.
    env = {"OFNAV_GROUND_GCS_PORT": str(free_tcp_port())}
    with System(tmp_path_factory.mktemp("gcs"), env=env) as running:
        yield running


@pytest.fixture(scope="module")
def browser(system: System) -> Iterator[BrowserContext]:
    with chromium() as context:
        yield context


@pytest.fixture(scope="module")
def page(system: System, browser: BrowserContext) -> Page:
    address = system.last_logged("ground", "ready")["gcs_panel"]
    print(f"GCS panel at {address}")
    page = browser.new_page()
    page.goto(address)
    mode_heading(page, "DISARMED").wait_for()
    return page


def click(page: Page, label: str) -> None:
    button = page.get_by_role("button", name=label, exact=True)
    button.click()


def open_folder(page: Page, title: str) -> None:
    """Expand a folder of the control panel (those collapsed at first)."""
    page.get_by_text(title, exact=True).first.click()


def input_after(page: Page, label: str, n: int = 1) -> Locator:
    """The ``n``-th input box after a control's label (a slider's hidden input skipped)."""
    xpath = f"xpath=(following::input[not(@type='hidden')])[{n}]"
    return page.get_by_text(label, exact=True).locator(xpath)


def truth_ned_m(system: System) -> np.ndarray:
    truth = system.ctl.ground_status().truth
    assert truth is not None, "the ground has no truth"
    return np.array(truth.position_ned_m)


def estimated_ned_m(system: System) -> np.ndarray:
    """The vehicle's own position estimate (LOCAL_POSITION_NED at the ground) [m]."""
    position = system.ctl.ground_status().vehicle.position_ned_m
    assert position is not None, "the ground has no position from the vehicle"
    return np.array(position)


def truth_height_m(system: System) -> float | None:
    truth = system.ctl.ground_status().truth
    return None if truth is None else truth.height_m


def take_off(system: System, page: Page) -> None:
    click(page, "Arm")
    mode_heading(page, "IDLE").wait_for()
    click(page, "Take off")
    mode_heading(page, "HOVER").wait_for(timeout=40_000)


def hovering(system: System, page: Page) -> None:
    """Hovering, from wherever the last step left the vehicle (taking off when it is not flying)."""
    mode = system.ctl.ground_status().vehicle.mode
    if mode in ("VELOCITY", "POSITION"):
        click(page, "Hover here")
    elif mode != "HOVER":
        if mode != "DISARMED":
            system.ctl.command(Land())
            mode_heading(page, "DISARMED").wait_for(timeout=40_000)
        take_off(system, page)
    mode_heading(page, "HOVER").wait_for(timeout=10_000)


def dismiss_notifications(page: Page) -> None:
    """Close the browser's notices (software WebGL here): they hide part of the 3D scene."""
    close = page.locator(".mantine-Notification-closeButton")
    for _ in range(close.count()):
        close.first.click()


def wait_landed_and_disarmed(page: Page, timeout_ms: int = 40_000) -> None:
    mode_heading(page, "DISARMED").wait_for(timeout=timeout_ms)
    page.get_by_text(re.compile("landed state on the ground")).wait_for(timeout=timeout_ms)


def test_a_refused_take_off_shows_the_vehicle_s_reason(system: System, page: Page) -> None:
    click(page, "Take off")
    page.get_by_text(re.compile("take-off refused: disarmed, arm first")).first.wait_for()
    assert system.ctl.ground_status().vehicle.mode == "DISARMED"


def test_take_off_from_the_browser_hovers_at_the_commanded_height(system: System, page: Page) -> None:
    take_off(system, page)
    wait_until(
        lambda: abs((truth_height_m(system) or 0.0) - TAKEOFF_HEIGHT_M) < 0.15,
        20.0,
        f"the simulator's vehicle at {TAKEOFF_HEIGHT_M} m",
    )
    time.sleep(3.0)  # the plots and trails fill
    dismiss_notifications(page)
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTEFACTS / "panel_in_flight.png"
    # A tall window shows the camera view and every plot at once, and the status on top.
    page.set_viewport_size(SCREENSHOT_VIEWPORT)
    time.sleep(1.0)
    page.screenshot(path=str(shot))
    page.set_viewport_size(VIEWPORT)
    print(f"screenshot of the panel in flight: {shot}")

    # The camera view: a marker at every region, valid vectors in hover over grass.
    _, valid, invalid, _ = camera_markers(page)
    assert valid + invalid >= 9, (valid, invalid)
    assert valid >= 3, (valid, invalid)


def test_jog_held_shows_the_flow_s_arrows_and_released_hovers(system: System, page: Page) -> None:
    hovering(system, page)
    jog = page.get_by_role("button", name="Jog forward", exact=True)
    box = jog.bounding_box()
    assert box is not None, "the jog button is not shown"
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    mode_heading(page, "VELOCITY").wait_for(timeout=10_000)
    time.sleep(2.0)
    _, valid, invalid, arrows = camera_markers(page)
    page.mouse.up()
    assert arrows >= 3, (valid, invalid, arrows)
    mode_heading(page, "HOVER").wait_for(timeout=10_000)


def test_go_to_position_then_a_square_trajectory_stopped_by_a_click(system: System, page: Page) -> None:
    hovering(system, page)
    # Positions are the vehicle's own (its visual odometer's, from the take-off point): the goal is
    # given and reached in them; the truth moves by the same step, give or take the odometer's drift.
    start = estimated_ned_m(system)
    truth_start = truth_ned_m(system)
    goal = np.array([start[0] + 1.0, start[1] - 0.5, -2.0])  # north, east, down
    open_folder(page, "Go to position")
    for n, value in enumerate((goal[0], goal[1], -goal[2]), start=1):
        field = input_after(page, "north, east, height [m]", n)
        field.fill(f"{value:.2f}")
        field.press("Enter")
    time.sleep(0.3)  # the values reach the server before the click
    click(page, "Go to position")
    mode_heading(page, "POSITION").wait_for(timeout=10_000)
    wait_until(
        lambda: float(np.linalg.norm(estimated_ned_m(system) - goal)) < 0.15, 20.0, f"the vehicle at {goal}"
    )
    step = truth_ned_m(system) - truth_start
    assert float(np.linalg.norm(step[:2] - (goal - start)[:2])) < 0.4, step

    open_folder(page, "Trajectories (from the ground, every 0.1 s)")
    click(page, "Start trajectory")  # the square, the default
    page.get_by_text(re.compile(r"trajectory square: \d+ of \d+ s")).wait_for(timeout=10_000)
    wait_until(
        lambda: float(np.linalg.norm(estimated_ned_m(system)[:2] - goal[:2])) > 0.5,
        10.0,
        "the square's first side flown from the goal",
    )
    click(page, "Stop trajectory (hover)")
    mode_heading(page, "HOVER").wait_for(timeout=10_000)
    assert system.ctl.ground_status().trajectory is None
    stopped = [e for e in system.events("ground", "trajectory") if e.get("state") == "stopped"]
    assert stopped and stopped[-1]["name"] == "square", stopped


def test_manual_takeover_climbs_on_the_thrust_key_and_back_to_autonomous_hovers(
    system: System, page: Page
) -> None:
    hovering(system, page)
    open_folder(page, "Manual")
    click(page, "Manual takeover")
    mode_heading(page, "MANUAL").wait_for(timeout=10_000)
    height = truth_height_m(system) or 0.0
    thrust = page.get_by_text("thrust (0.5: hover)", exact=True).locator(
        "xpath=following::*[@role='slider'][1]"
    )
    thrust.focus()
    # 0.5 -> 0.52: +4 % thrust, a gentle climb (MANUAL holds no height).
    page.keyboard.press("ArrowRight")
    wait_until(lambda: (truth_height_m(system) or 0.0) > height + 0.15, 10.0, "a manual climb")
    sticks = system.ctl.ground_status().manual_sticks
    page.keyboard.press("ArrowLeft")  # the hover thrust again at once
    assert sticks is not None and sticks[3] > 0.5, sticks
    click(page, "Back to autonomous (hover)")
    mode_heading(page, "HOVER").wait_for(timeout=10_000)
    assert system.ctl.ground_status().manual_sticks is None
    # The climb stopped: HOVER holds the height it finds (a slow browser's clicks let it coast).
    assert (truth_height_m(system) or 0.0) < height + 3.0

    # Kill asks first; Cancel leaves the vehicle flying.
    click(page, "Kill motors")
    page.get_by_text("Kill the motors?").wait_for()
    click(page, "Cancel")
    page.get_by_text("Kill the motors?").wait_for(state="hidden")
    assert system.ctl.ground_status().vehicle.mode == "HOVER"


def test_two_tabs_keep_the_flow_at_its_10_hz(system: System, page: Page, browser: BrowserContext) -> None:
    hovering(system, page)
    one_tab, before = system.ctl.ground_status(), system.last_status("ground")
    second = browser.new_page()
    second.goto(system.last_logged("ground", "ready")["gcs_panel"])
    mode_heading(second, "HOVER").wait_for()
    time.sleep(2.0)
    start = system.ctl.ground_status()
    time.sleep(10.0)
    status, after = system.ctl.ground_status(), system.last_status("ground")
    flow, panel = status.flow, status.gcs
    cpu_pct = 100.0 * (after["cpu_s"] - before["cpu_s"]) / (after["uptime_s"] - before["uptime_s"])
    # The video the simulator managed to send in the window sets the rate the flow can reach
    # (25 Hz gives 10 Hz); on a loaded machine the simulator's camera may miss frames.
    frames = status.video.frames_received - start.video.frames_received
    record(
        "gcs_two_tabs",
        flow_one_tab=to_json(one_tab.flow),
        flow_two_tabs=to_json(flow),
        video_rate_hz=frames / 10.0,
        panel=panel,
        ground_cpu_pct_two_tabs=cpu_pct,
    )
    second.close()
    assert panel is not None and panel["clients"] >= 2
    # The ground keeps up: each field goes out within a flow period of its frame, and every pair of
    # the video that came makes its field.
    assert flow.frame_to_flow_p99_ms is not None and flow.frame_to_flow_p99_ms < 100.0, flow
    assert flow.rate_hz is not None and flow.rate_hz >= 0.95 * (frames / 10.0) / 2.5, (flow, frames)
    assert flow.rate_hz >= 8.0, flow


def test_land_from_the_browser_lands_and_disarms(system: System, page: Page) -> None:
    hovering(system, page)
    click(page, "Land")
    wait_landed_and_disarmed(page)
    assert truth_of(system.ctl.ground_status()).on_ground


def test_link_loss_and_latency_set_from_the_panel_are_shown(system: System, page: Page) -> None:
    page.get_by_role("tab", name="Link").click()
    loss = input_after(page, "loss [%]")  # the slider's number box
    loss.fill("20")
    loss.press("Enter")
    latency = input_after(page, "added latency [ms]")
    latency.fill("100")
    latency.press("Enter")
    time.sleep(0.3)
    click(page, "Set loss")
    click(page, "Set latency")
    page.get_by_text(re.compile(r"uplink.* open, loss 20 %, delay 100 ms")).wait_for(timeout=10_000)
    uplink = system.ctl.link(LinkRequest.status()).directions["uplink"].settings
    assert uplink.loss_pct == 20 and uplink.latency_ms == 100, uplink
    # Back to a clean link for the next step (through the control link: the panel shows it).
    system.ctl.link(LinkRequest.loss(0.0, LinkDirection.UPLINK))
    system.ctl.link(LinkRequest.delay(0.0, direction=LinkDirection.UPLINK))
    page.get_by_text(re.compile(r"uplink.* open, loss 0 %, delay 0 ms")).wait_for(timeout=10_000)
    page.get_by_role("tab", name="Fly").click()


def test_cut_link_in_flight_counts_down_lands_and_restore_brings_telemetry_back(
    system: System, page: Page
) -> None:
    take_off(system, page)
    page.get_by_role("tab", name="Link").click()
    click(page, "Cut link")  # the uplink (the default direction): the telemetry keeps coming
    page.get_by_text(re.compile(r"failsafe in \d")).wait_for(timeout=10_000)
    mode_heading(page, "EMERGENCY_LAND").wait_for(timeout=15_000)
    # The radio's session ends 10 s after the cut (its lease: no keep-alive from the ground), the
    # downlink with it, so the telemetry may be gone by now; the landing goes on after the restore.
    click(page, "Restore link")
    page.get_by_text(re.compile(r"uplink open")).first.wait_for()
    page.get_by_role("heading", name=re.compile(r"^DISARMED$")).wait_for(timeout=40_000)
    page.get_by_text(re.compile("landed state on the ground")).wait_for()
    status = system.ctl.ground_status()
    assert heartbeat_age_s(status) < 3.0 and truth_of(status).on_ground
    modes = [e["mode"] for e in system.events("onboard", "mode")]
    assert modes[-2:] == ["EMERGENCY_LAND", "DISARMED"], modes
