"""The replay of a recorded flight on the GCS panel in a real browser (headless Chromium through
Playwright): a lockstep take-off and hover, recorded as ``ofnav run`` records it, served by
``ofnav replay`` as a user starts it, every step by clicks:

- the panel shows the recorded flight: the mode in the status, the replay's position moving at 1x,
  the camera view with the flow's markers;
- Play goes on, Pause holds the position; 4x plays four recorded seconds a second;
- a position typed next to the slider seeks there; Back 10 s goes back to the take-off (the ground
  node rebuilt from the start), Forward 10 s forward again; at the end it stays at the end, and
  Play there plays from the start;
- SIGTERM stops ``ofnav replay`` cleanly.

The screenshot of the replay panel is saved as ``out/gcs/replay_panel.png``."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink import mavutil

from ofnav.flight import Flight
from ofnav.scenarios.spec import load_scenario
from protocol.mavlink import ofnav as mavlink
from tests.e2e_system import mavlink_endpoints
from tests.gcs_browser import (
    camera_markers,
    chromium,
    free_tcp_port,
    mode_heading,
    skip_without_chromium,
    wait_until,
)
from tests.udp_ports import free_udp_ports

if TYPE_CHECKING:
    from playwright.sync_api import BrowserContext, Page

pytestmark = [pytest.mark.e2e, pytest.mark.browser]

skip_without_chromium()

ROOT = Path(__file__).resolve().parent.parent
ARTEFACTS = ROOT / "out" / "gcs"
FLIGHT_S = 40.0
START_S = 15.0
_POSITION = re.compile(r"replay flight\.tlog: ([0-9.]+) of ([0-9.]+) s, (.+)")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 60 s take-off and hover in lockstep: its flight.tlog and flight.frames."""
    out = tmp_path_factory.mktemp("flight")
    Flight(load_scenario("hover").with_duration(FLIGHT_S), out, plots=False).run()
    assert (out / "flight.frames").stat().st_size > 1_000_000
    return out / "flight.tlog"


@pytest.fixture(scope="module")
def mavlink_ports() -> tuple[int, int, int]:
    """Free ports for the replay's MAVLink endpoint: where it listens, and its two peers."""
    listen, gcs, api = free_udp_ports(3)
    return listen, gcs, api


@pytest.fixture(scope="module")
def served(
    recording: Path, mavlink_ports: tuple[int, int, int]
) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``ofnav replay flight.tlog --start 15 --paused`` on a free port (paused: a slow browser start
    does not play the flight away), and the panel's address it prints; its MAVLink endpoint on free
    ports too."""
    env = dict(os.environ, OFNAV_GROUND_GCS_PORT=str(free_tcp_port()), **mavlink_endpoints(mavlink_ports))
    process = subprocess.Popen(
        [sys.executable, "-m", "ofnav", "replay", str(recording), "--start", str(START_S), "--paused"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert process.stdout is not None
        address = None
        deadline = time.monotonic() + 60.0
        while address is None and time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            found = re.search(r"GCS panel at (http://\S+)", line)
            address = found.group(1) if found else None
        assert address is not None, f"ofnav replay printed no panel address (exit {process.poll()})"
        yield process, address
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=20)


@pytest.fixture(scope="module")
def browser(served: tuple[subprocess.Popen[str], str]) -> Iterator[BrowserContext]:
    with chromium() as context:
        yield context


@pytest.fixture(scope="module")
def page(served: tuple[subprocess.Popen[str], str], browser: BrowserContext) -> Page:
    page = browser.new_page()
    page.goto(served[1])
    page.get_by_text(_POSITION).wait_for()
    return page


def position(page: Page) -> tuple[float, float, str]:
    """(position [s], duration [s], what it is doing) as the replay tab says."""
    found = _POSITION.search(page.get_by_text(_POSITION).inner_text())
    assert found is not None, "the replay tab shows no position"
    return float(found.group(1)), float(found.group(2)), found.group(3)


def click(page: Page, label: str) -> None:
    page.get_by_role("button", name=label, exact=True).click()


def test_the_panel_shows_the_recorded_flight_playing_with_its_camera_view(page: Page) -> None:
    mode_heading(page, "HOVER").wait_for()
    page.get_by_text(re.compile(r"vision estimator: initialised")).wait_for()
    at, duration, doing = position(page)
    assert at == pytest.approx(START_S, abs=0.05) and doing == "paused"
    assert duration == pytest.approx(FLIGHT_S, abs=0.2)
    click(page, "Play")
    page.get_by_text(re.compile(r"playing at 1x")).wait_for()
    time.sleep(2.0)
    later, _, _ = position(page)
    assert 1.5 < later - at < 6.0
    click(page, "Pause")  # the rest at leisure (a busy machine screenshots slowly)
    page.get_by_text(re.compile(r"flight\.tlog: .* paused")).wait_for()
    _, valid, invalid, _ = camera_markers(page)
    assert valid + invalid >= 9 and valid >= 3, (valid, invalid)
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTEFACTS / "replay_panel.png"
    page.screenshot(path=str(shot))
    print(f"screenshot of the replay panel: {shot}")


def test_play_goes_on_and_pause_holds_the_position(page: Page) -> None:
    held = position(page)[0]
    click(page, "Play")
    page.get_by_text(re.compile(r"flight\.tlog: .* playing")).wait_for()
    wait_until(lambda: position(page)[0] > held + 0.5, 5.0, "the replay playing on")
    click(page, "Pause")
    page.get_by_text(re.compile(r"flight\.tlog: .* paused")).wait_for()
    held = position(page)[0]
    time.sleep(1.5)
    assert position(page)[0] == held


def seek_box(page: Page, position_s: float) -> None:
    """Type a position into the slider's number box (its hidden input skipped)."""
    slider = page.get_by_text("position [s]", exact=True)
    box = slider.locator("xpath=following::input[not(@type='hidden')][1]")
    box.fill(f"{position_s:g}")
    box.press("Enter")


def at_about(page: Page, position_s: float) -> bool:
    return abs(position(page)[0] - position_s) < 0.3


def choose_speed(page: Page, label: str) -> None:
    page.get_by_label("speed", exact=True).click()
    page.get_by_role("option", name=label, exact=True).click()
    wait_until(lambda: page.get_by_label("speed", exact=True).input_value() == label, 5.0, f"speed {label}")


def test_four_times_plays_four_recorded_seconds_a_second(page: Page) -> None:
    seek_box(page, START_S)
    wait_until(lambda: at_about(page, START_S), 10.0, f"the replay at {START_S:g} s")
    choose_speed(page, "4x")
    click(page, "Play")
    page.get_by_text(re.compile(r"playing at 4x")).wait_for()
    # The rate between two readings, each timed as it came (a busy browser reads slowly).
    before, before_s = position(page)[0], time.monotonic()
    time.sleep(3.0)
    after, after_s = position(page)[0], time.monotonic()
    click(page, "Pause")
    rate = (after - before) / (after_s - before_s)
    assert 2.5 < rate < 6.0, (before, after, after_s - before_s)
    choose_speed(page, "1x")


def test_back_goes_to_the_take_off_and_forward_comes_back(page: Page) -> None:
    page.get_by_text(re.compile(r"flight\.tlog: .* paused")).wait_for()
    seek_box(page, 14.0)
    wait_until(lambda: at_about(page, 14.0), 10.0, "the replay at 14 s")
    mode_heading(page, "HOVER").wait_for()
    # Back to the take-off (climbing from 2 s to 6 s): a new ground node, replayed from the start.
    click(page, "Back 10 s")
    wait_until(lambda: at_about(page, 4.0), 10.0, "the replay back at 4 s")
    mode_heading(page, "TAKEOFF").wait_for()
    click(page, "Forward 10 s")
    wait_until(lambda: at_about(page, 14.0), 10.0, "the replay forward at 14 s")
    mode_heading(page, "HOVER").wait_for()


def test_a_typed_position_plays_from_there_and_the_end_stays_the_end(page: Page) -> None:
    seek_box(page, 30.0)
    # A seek back replays the flight up to the new position, passing it on the way: the seek is done
    # when it says so.
    wait_until(
        lambda: at_about(page, 30.0) and not position(page)[2].startswith("seeking"),
        20.0,
        "the replay at 30 s",
    )
    assert position(page)[2] == "paused"
    click(page, "Play")
    seek_box(page, FLIGHT_S - 1.0)
    page.get_by_text(re.compile(r"at the end")).wait_for(timeout=30_000)
    assert position(page)[0] == pytest.approx(FLIGHT_S, abs=0.2)
    # Play at the end plays from the start.
    click(page, "Play")
    wait_until(lambda: position(page)[0] < 5.0, 10.0, "the replay from the start again")


def test_a_stock_station_at_the_api_peer_hears_the_replayed_vehicle(
    page: Page, mavlink_ports: tuple[int, int, int]
) -> None:
    station = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mavlink_ports[2]}", source_system=245)
    try:
        click(page, "Play")  # from wherever the replay is (at the end: from the start)
        heartbeat = station.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0)
        assert heartbeat is not None, "no HEARTBEAT from the replay's MAVLink endpoint"
        assert heartbeat.get_srcSystem() == 1 and heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
        # The recorded flight as the vehicle reported it: it climbs to its hover height.
        deadline = time.monotonic() + 30.0
        height_m = 0.0
        while height_m < 1.0 and time.monotonic() < deadline:
            position_ned = station.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
            if position_ned is not None:
                height_m = -position_ned.z
        assert height_m >= 1.0, f"the replayed vehicle never reported its hover (last height {height_m} m)"
    finally:
        click(page, "Pause")
        station.close()


def test_sigterm_stops_the_replay_cleanly(served: tuple[subprocess.Popen[str], str]) -> None:
    process, _ = served
    assert process.poll() is None, "ofnav replay died"
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=20) == 0
