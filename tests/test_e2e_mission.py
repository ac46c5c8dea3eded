"""End to end, real processes on vision: MAVSDK-Python (the native MAVSDK library in its wheel) uploads a
mission through the ground's MAVLink endpoint and the vehicle flies it, as a user's first mission
script would.

What MAVSDK's mission plugin sends (mission_impl.cpp, for an autopilot that is not ArduPilot): the
plan's items as MISSION_ITEM_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, a take-off item as NAV_TAKEOFF at
its latitude and longitude, each waypoint as NAV_WAYPOINT (param1 hold 0.5 s unless fly-through,
param2 its acceptance radius, param4 its heading, NaN here), a landing action as NAV_LAND after its
waypoint; the upload through MISSION_COUNT and the vehicle's MISSION_REQUEST_INT; the start as
MAV_CMD_DO_SET_MODE to the PX4 custom mode AUTO / MISSION; progress from MISSION_CURRENT (finished when
its mission_state says COMPLETE) and MISSION_ITEM_REACHED.

The flight: the home position read from the vehicle (HOME_POSITION, the configured origin), a take-off
to 1.5 m, the four corners of a 1.5 m square around home, a landing at the last; uploaded, downloaded
back, armed, started; the progress followed to the end, the truth sampled on the way (each corner
passed within 0.5 m), the landing and the disarm seen by MAVSDK.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan

from protocol.geometry.geodesy import GeodeticOrigin, geodetic_from_ned
from tests.e2e_system import System, truth_of
from tests.mavsdk_session import MavsdkSession
from tests.udp_ports import free_udp_ports

pytestmark = pytest.mark.e2e

HEIGHT_M = 1.5
#: The corners, north and east of home [m], flown in this order.
CORNERS_NE_M = ((1.5, 0.0), (1.5, 1.5), (0.0, 1.5), (0.0, 0.0))
#: How near the true track must pass each corner [m]: the acceptance radius asked (0.3 m, on the
#: vehicle's estimate) plus the visual odometer's drift (0.2 m over this flight in lockstep).
CORNER_TOLERANCE_M = 0.5


@pytest.fixture(scope="module")
def api_port() -> int:
    """The port MAVSDK listens on, where the ground's endpoint sends to API clients (14540 by default)."""
    return free_udp_ports(1)[0]


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory, api_port: int) -> Iterator[System]:
    env = {"OFNAV_MAVLINK_API_PEER": f"udp/127.0.0.1:{api_port}"}
    with System(tmp_path_factory.mktemp("mission"), env=env) as running:
        yield running


@pytest.fixture
def session(system: System, api_port: int) -> Iterator[MavsdkSession]:
    running = MavsdkSession("127.0.0.1", api_port)
    try:
        yield running
    finally:
        running.close()


def square_plan(home: GeodeticOrigin) -> MissionPlan:
    """Take-off at home, the corners, a landing at the last corner (MAVSDK's own mission items)."""

    def item(north_m: float, east_m: float, action: MissionItem.VehicleAction) -> MissionItem:
        lat_deg, lon_deg, _ = geodetic_from_ned(home, [north_m, east_m, 0.0])
        return MissionItem(
            latitude_deg=lat_deg,
            longitude_deg=lon_deg,
            relative_altitude_m=HEIGHT_M,
            speed_m_s=math.nan,
            is_fly_through=False,
            acceptance_radius_m=0.3,
            yaw_deg=math.nan,
            loiter_time_s=math.nan,
            vehicle_action=action,
        )

    actions = MissionItem.VehicleAction
    items = [item(0.0, 0.0, actions.TAKEOFF)]
    items += [item(n, e, actions.NONE) for n, e in CORNERS_NE_M[:-1]]
    items.append(item(*CORNERS_NE_M[-1], actions.LAND))
    return MissionPlan(items)


def test_mavsdk_uploads_a_four_waypoint_mission_that_the_vehicle_flies_on_vision_and_lands(
    system: System, session: MavsdkSession
) -> None:
    session.run(
        session.first(
            session.telemetry.subscribe_health(), lambda h: h.is_local_position_ok and h.is_armable
        ),
        timeout_s=60.0,
    )
    home_position = session.run(session.telemetry.home())
    home = GeodeticOrigin(
        home_position.latitude_deg, home_position.longitude_deg, home_position.absolute_altitude_m
    )
    plan = square_plan(home)
    session.run(session.mission.upload_mission(plan))  # raises MissionError unless MISSION_ACK accepted
    session.pause(0.5)
    assert "mission received: 6 items" in session.texts  # MAVSDK's 5 items: the landing is its own
    downloaded = session.run(session.mission.download_mission())
    assert len(downloaded.mission_items) == len(plan.mission_items)
    for sent, back in zip(plan.mission_items, downloaded.mission_items, strict=True):
        assert back.latitude_deg == pytest.approx(sent.latitude_deg, abs=2e-7)
        assert back.longitude_deg == pytest.approx(sent.longitude_deg, abs=2e-7)
        assert back.relative_altitude_m == pytest.approx(HEIGHT_M)

    start = time.monotonic_ns()
    session.run(session.action.arm())
    system.wait_mode("IDLE", 15.0, start)
    session.run(session.mission.start_mission())
    system.wait_mode("TAKEOFF", 10.0, start)

    track: list[np.ndarray] = []
    progress: list[tuple[int, int]] = []
    deadline = time.monotonic() + 120.0
    while not session.run(session.mission.is_mission_finished()):
        assert time.monotonic() < deadline, f"the mission did not finish; progress {progress[-1:]}"
        track.append(np.array(truth_of(system.ctl.ground_status()).position_ned_m[:2]))
        now = session.run(session.mission.mission_progress())
        if not progress or progress[-1] != (now.current, now.total):
            progress.append((now.current, now.total))
        session.pause(0.2)
    # MAVSDK counts its own items (a landing action is part of its waypoint): 5 of 5 at the end.
    final = session.run(session.mission.mission_progress())
    assert (final.current, final.total) == (5, 5)
    assert [c for c, _ in progress] == sorted(c for c, _ in progress) and len(progress) >= 4
    system.wait_mode("DISARMED", 30.0, start)
    disarmed = session.first(session.telemetry.subscribe_armed(), lambda armed: not armed)
    assert session.run(disarmed, 10.0) is False
    touchdown = system.wait_event("sim", "touchdown", after_mono_ns=start, timeout_s=10.0)
    assert abs(touchdown["vertical_speed_mps"]) < 0.5

    path = np.array(track)
    for corner in CORNERS_NE_M:
        nearest_m = float(np.min(np.linalg.norm(path - np.array(corner), axis=1)))
        assert nearest_m <= CORNER_TOLERANCE_M, f"the vehicle passed {nearest_m:.2f} m from corner {corner}"
    # The vehicle flew it in the modes it reports for a mission, and said how it went.
    modes = [e["mode"] for e in system.events("onboard", "mode", start)]
    assert modes == ["IDLE", "TAKEOFF", "HOVER", "POSITION", "LAND", "DISARMED"]
    for words in ("mission started at item 0", "mission complete: landed"):
        assert words in session.texts, words
