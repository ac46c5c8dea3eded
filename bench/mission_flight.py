"""Missions flown in lockstep by a MAVLink client on the radio, and their tracking error against truth.

:class:`RadioClient` talks to the vehicle the way a stock ground station does: it signs what it sends
with the run's radio key under its own component (as the ground's endpoint re-signs a client's
messages), hears everything the vehicle sends down, and answers the vehicle's MISSION_REQUEST_INT and
MISSION_REQUEST with the mission it uploads, as MAVSDK and MAVProxy do. :func:`square_mission` builds a
take-off, four waypoints and a landing in the local or the global frame; :func:`fly_mission` flies it
on the vision estimator; :func:`mission_tracking` judges the flight against the simulator's truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from ofnav.flight import Flight, FlightResult, lockstep_signing_key
from ofnav.recorder import FlightRecord
from ofnav.scenarios.spec import parse_scenario
from protocol.geometry.geodesy import GeodeticOrigin, geodetic_from_ned
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.topics import Link

M = TypeVar("M", bound=mavlink.MAVLink_message)
ItemMessage = mavlink.MAVLink_mission_item_int_message | mavlink.MAVLink_mission_item_message

#: The vehicle's MAVLink identity in a lockstep flight.
VEHICLE = (1, mavlink.MAV_COMP_ID_AUTOPILOT1)


@dataclass
class Heard:
    """One message the client heard: when [us] and what."""

    time_us: int
    message: mavlink.MAVLink_message


@dataclass
class RadioClient:
    """A MAVLink client on the radio of ``flight``.

    Attributes:
        flight: the lockstep flight.
        system, component: the client's MAVLink identity (the vehicle takes uplink from system 255).
        link_id: its signing stream.
        heard: everything the vehicle sent down, in order.
        upload: the items it answers item requests with (set by :meth:`start_upload`).
        answer_requests: False: it leaves the vehicle's item requests unanswered.
        lose_requests: item requests to leave unanswered once, by seq (a lost message).
        downloaded: the items of the latest download (:meth:`start_download`), as they came.
    """

    flight: Flight
    system: int = 255
    component: int = mavlink.MAV_COMP_ID_MISSIONPLANNER + 1
    link_id: int = 7
    heard: list[Heard] = field(default_factory=list)
    upload: list[ItemMessage] = field(default_factory=list)
    answer_requests: bool = True
    lose_requests: set[int] = field(default_factory=set)
    downloaded: list[mavlink.MAVLink_mission_item_int_message] = field(default_factory=list)
    _downloading: bool = field(default=False, init=False)
    _download_count: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        flight = self.flight
        self.codec = MavlinkCodec(
            self.system,
            self.component,
            signing_key=lockstep_signing_key(flight.scenario.seed),
            link_id=self.link_id,
            signing_timestamp=flight._signing_timestamp,
        )
        # Without a key it decodes the vehicle's signed downlink without checking it (a passive listener).
        self._listener = MavlinkCodec(0, 0)
        flight.buses[Link.RADIO].subscribe(flight.topics.downlink, self._hear)

    def send(self, message: mavlink.MAVLink_message) -> None:
        self.flight.buses[Link.RADIO].publish(self.flight.topics.uplink, self.codec.encode(message))

    def at(self, t_s: float, message: mavlink.MAVLink_message) -> None:
        """Send ``message`` at simulated time ``t_s``."""
        self.flight.runner.at(round(t_s * 1e6), lambda now_us: self.send(message))

    def start_upload(self, items: Sequence[ItemMessage]) -> None:
        """Send MISSION_COUNT for ``items`` and answer the vehicle's requests with them."""
        self.upload = list(items)
        self.send(
            mavlink.MAVLink_mission_count_message(*VEHICLE, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
        )

    def upload_at(self, t_s: float, items: Sequence[ItemMessage]) -> None:
        self.flight.runner.at(round(t_s * 1e6), lambda now_us: self.start_upload(items))

    def start_download(self) -> None:
        """Ask for the mission (MISSION_REQUEST_LIST), then for each item in turn as MAVSDK does, and
        end with MISSION_ACK; the items land in :attr:`downloaded`."""
        self.downloaded = []
        self._downloading, self._download_count = True, 0
        self.send(mavlink.MAVLink_mission_request_list_message(*VEHICLE, mavlink.MAV_MISSION_TYPE_MISSION))

    def command_at(self, t_s: float, command: int, *params: float) -> None:
        """Send COMMAND_LONG ``command`` with ``params`` (the others 0) at ``t_s``."""
        values = [*params, *[0.0] * (7 - len(params))]
        self.at(t_s, mavlink.MAVLink_command_long_message(*VEHICLE, command, 0, *values))

    def of_type(self, kind: type[M]) -> list[M]:
        """The messages of class ``kind`` heard, in order."""
        return [h.message for h in self.heard if isinstance(h.message, kind)]

    def timed(self, kind: type[M]) -> list[tuple[int, M]]:
        """(time [us], message) of the messages of class ``kind`` heard."""
        return [(h.time_us, h.message) for h in self.heard if isinstance(h.message, kind)]

    def texts(self) -> list[str]:
        return [m.text for m in self.of_type(mavlink.MAVLink_statustext_message)]

    def mine(self, message: mavlink.MAVLink_message) -> bool:
        """``message`` is addressed to this client."""
        target = (getattr(message, "target_system", -1), getattr(message, "target_component", -1))
        return target == (self.system, self.component)

    def _hear(self, payload: bytes) -> None:
        message = self._listener.decode(payload)
        if message is None:
            return
        self.heard.append(Heard(self.flight.clock.now_us(), message))
        self._download(message)
        requests = (mavlink.MAVLink_mission_request_int_message, mavlink.MAVLink_mission_request_message)
        if not (isinstance(message, requests) and self.answer_requests and self.mine(message)):
            return
        seq = int(message.seq)
        if seq in self.lose_requests:
            self.lose_requests.discard(seq)
            return
        if seq < len(self.upload):
            self.send(self.upload[seq])

    def _download(self, message: mavlink.MAVLink_message) -> None:
        """The client's side of a download: each item asked for once the one before has come."""
        if not (self._downloading and self.mine(message)):
            return
        if isinstance(message, mavlink.MAVLink_mission_count_message):
            self._download_count = int(message.count)
        elif isinstance(message, mavlink.MAVLink_mission_item_int_message) and message.seq == len(
            self.downloaded
        ):
            self.downloaded.append(message)
        else:
            return
        seq = len(self.downloaded)
        if seq < self._download_count:
            self.send(
                mavlink.MAVLink_mission_request_int_message(*VEHICLE, seq, mavlink.MAV_MISSION_TYPE_MISSION)
            )
        else:
            self._downloading = False
            self.send(mavlink.MAVLink_mission_ack_message(*VEHICLE, mavlink.MAV_MISSION_ACCEPTED, 0))


def item_int(
    seq: int,
    command: int,
    x: int,
    y: int,
    z: float,
    frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, math.nan),
) -> mavlink.MAVLink_mission_item_int_message:
    """MISSION_ITEM_INT ``seq`` for the lockstep vehicle (x and y as the message carries them)."""
    return mavlink.MAVLink_mission_item_int_message(
        *VEHICLE, seq, frame, command, int(seq == 0), 1, *params, x, y, z, mavlink.MAV_MISSION_TYPE_MISSION
    )


def local_item(
    seq: int, command: int, north_m: float, east_m: float, height_m: float, hold_s: float = 0.0
) -> mavlink.MAVLink_mission_item_int_message:
    """An item in MAV_FRAME_LOCAL_NED (x, y in metres * 1e4, z down), param1 ``hold_s``."""
    return item_int(
        seq,
        command,
        round(north_m * 1e4),
        round(east_m * 1e4),
        -height_m,
        params=(hold_s, 0.0, 0.0, math.nan),
    )


def global_item(
    seq: int,
    command: int,
    origin: GeodeticOrigin,
    north_m: float,
    east_m: float,
    height_m: float,
    hold_s: float = 0.0,
) -> mavlink.MAVLink_mission_item_int_message:
    """An item in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (as MAVSDK sends them) at ``north_m``, ``east_m``
    of ``origin``, ``height_m`` above it."""
    lat_deg, lon_deg, _ = geodetic_from_ned(origin, [north_m, east_m, 0.0])
    return item_int(
        seq,
        command,
        round(lat_deg * 1e7),
        round(lon_deg * 1e7),
        height_m,
        frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        params=(hold_s, 0.0, 0.0, math.nan),
    )


#: The corners of the square, north and east of the take-off point [m], flown in this order.
SQUARE_NE_M = ((2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0))


def square_mission(
    origin: GeodeticOrigin | None, height_m: float = 1.5, hold_s: float = 1.0
) -> list[mavlink.MAVLink_mission_item_int_message]:
    """Take-off, the four corners of :data:`SQUARE_NE_M` (each held ``hold_s``), landing where it
    ends: in the global frame through ``origin``, or in the local frame when it is None."""
    takeoff, waypoint, land = (
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LAND,
    )

    def item(
        seq: int, command: int, ne: tuple[float, float], h: float, hold: float = 0.0
    ) -> mavlink.MAVLink_mission_item_int_message:
        if origin is None:
            return local_item(seq, command, ne[0], ne[1], h, hold)
        return global_item(seq, command, origin, ne[0], ne[1], h, hold)

    items = [item(0, takeoff, (0.0, 0.0), height_m)]
    items += [item(i + 1, waypoint, ne, height_m, hold_s) for i, ne in enumerate(SQUARE_NE_M)]
    items.append(item(len(items), land, SQUARE_NE_M[-1], height_m))
    return items


MISSION_SCENARIO = """
name = "mission_square"
description = "A take-off, a 2 m square of waypoints at 1.5 m and a landing, sent by a MAVLink client."
seed = {seed}
duration_s = {duration_s}
estimator = "vision"
[world]
ground = "grass"
[wind]
steady_ned_mps = [0.5, 0.3, 0.0]
turbulence_sigma_mps = 0.3
turbulence_time_constant_s = 2.0
[[commands]]
at_s = 1.0
do = "arm"
"""


@dataclass
class MissionFlight:
    """A mission flown: the flight, its client, the waypoints [m] (north, east, height: the take-off
    point at the take-off height, then the corners) and the result."""

    flight: Flight
    client: RadioClient
    waypoints: npt.NDArray[np.float64]
    result: FlightResult


def fly_mission(seed: int, global_frame: bool, duration_s: float = 45.0) -> MissionFlight:
    """The square mission uploaded at 0.5 s, the vehicle armed at 1 s (by the ground), the mission
    started at 2 s, and downloaded again 2 s before the end (once it has landed)."""
    flight = Flight(parse_scenario(MISSION_SCENARIO.format(seed=seed, duration_s=duration_s), "mission"))
    client = RadioClient(flight)
    origin = flight.sim.config.gps.origin if global_frame else None
    height_m = 1.5
    client.upload_at(0.5, square_mission(origin, height_m))
    client.command_at(2.0, mavlink.MAV_CMD_MISSION_START, 0.0, 0.0)
    flight.runner.at(round((duration_s - 2.0) * 1e6), lambda now_us: client.start_download())
    result = flight.run()
    waypoints = np.array([(0.0, 0.0, height_m), *[(n, e, height_m) for n, e in SQUARE_NE_M]])
    return MissionFlight(flight, client, waypoints, result)


@dataclass(frozen=True)
class LegTracking:
    """One leg (from the item before it reached to its waypoint reached), against truth.

    Attributes:
        item: the waypoint's item.
        rms_cross_track_m, max_cross_track_m: the true horizontal distance from the straight leg [m].
        rms_height_error_m: the true height against the leg's [m].
        arrival_error_m: the true horizontal distance from the waypoint when it was reached [m].
        estimate_error_m: the vision estimate's horizontal error then [m] (the odometer's drift).
    """

    item: int
    rms_cross_track_m: float
    max_cross_track_m: float
    rms_height_error_m: float
    arrival_error_m: float
    estimate_error_m: float


@dataclass(frozen=True)
class MissionTracking:
    """The legs of a mission and their pooled figures (RMS over every sample of every leg, max of the
    maxima)."""

    legs: tuple[LegTracking, ...]
    rms_cross_track_m: float
    max_cross_track_m: float
    rms_height_error_m: float
    max_arrival_error_m: float
    max_estimate_error_m: float


def _distance_to_segment(
    points: npt.NDArray[np.float64], a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Distance of (N, 2) ``points`` from the segment ``a``-``b``."""
    ab = b - a
    length2 = float(ab @ ab)
    along = np.zeros(len(points)) if length2 == 0.0 else np.clip((points - a) @ ab / length2, 0.0, 1.0)
    closest = a + along[:, None] * ab
    result: npt.NDArray[np.float64] = np.linalg.norm(points - closest, axis=1)
    return result


def mission_tracking(
    record: FlightRecord, reached_us: Sequence[int], waypoints: npt.NDArray[np.float64]
) -> MissionTracking:
    """The truth against the legs between ``waypoints`` (K, 3: north, east, height), waypoint k
    reached at ``reached_us[k]``; leg k (k >= 1) runs from ``reached_us[k - 1]`` to ``reached_us[k]``."""
    truth, estimate = record.truth_position, record.estimate_position
    legs: list[LegTracking] = []
    cross_all: list[npt.NDArray[np.float64]] = []
    height_all: list[npt.NDArray[np.float64]] = []
    for k in range(1, len(waypoints)):
        start_s, end_s = reached_us[k - 1] / 1e6, reached_us[k] / 1e6
        leg = truth.window(start_s, end_s)
        ne = leg.values[:, :2]
        cross = _distance_to_segment(ne, waypoints[k - 1, :2], waypoints[k, :2])
        height_error = -leg.values[:, 2] - waypoints[k, 2]
        at = np.array([end_s])
        true_ne = truth.at(at)[0, :2]
        estimated_ne = estimate.at(at)[0, :2]
        legs.append(
            LegTracking(
                item=k,
                rms_cross_track_m=float(np.sqrt(np.mean(cross**2))),
                max_cross_track_m=float(np.max(cross)),
                rms_height_error_m=float(np.sqrt(np.mean(height_error**2))),
                arrival_error_m=float(np.linalg.norm(true_ne - waypoints[k, :2])),
                estimate_error_m=float(np.linalg.norm(estimated_ne - true_ne)),
            )
        )
        cross_all.append(cross)
        height_all.append(height_error)
    cross_pooled, height_pooled = np.concatenate(cross_all), np.concatenate(height_all)
    return MissionTracking(
        legs=tuple(legs),
        rms_cross_track_m=float(np.sqrt(np.mean(cross_pooled**2))),
        max_cross_track_m=max(leg.max_cross_track_m for leg in legs),
        rms_height_error_m=float(np.sqrt(np.mean(height_pooled**2))),
        max_arrival_error_m=max(leg.arrival_error_m for leg in legs),
        max_estimate_error_m=max(leg.estimate_error_m for leg in legs),
    )


def reached_times_us(client: RadioClient) -> dict[int, int]:
    """When each item was first reached (MISSION_ITEM_REACHED) [us], by item."""
    reached: dict[int, int] = {}
    for t_us, message in client.timed(mavlink.MAVLink_mission_item_reached_message):
        reached.setdefault(int(message.seq), t_us)
    return reached


def tracking_of(mission: MissionFlight) -> MissionTracking:
    """The tracking of the square mission flown (its take-off and four waypoints reached)."""
    reached = reached_times_us(mission.client)
    missing = [k for k in range(len(mission.waypoints)) if k not in reached]
    if missing:
        raise ValueError(f"items {missing} were never reached")
    return mission_tracking(
        mission.result.record, [reached[k] for k in range(len(mission.waypoints))], mission.waypoints
    )
