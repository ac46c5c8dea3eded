"""The settings of the mission service: what a mission may ask, how it is flown, how it is transferred."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class MissionParams:
    """Limits, flight and transfer settings of missions.

    Attributes:
        max_items: the most items a mission may have (more: MAV_MISSION_NO_SPACE).
        min_height_m: the lowest height a position item may ask [m] (0.5: below about 0.15 m the
            ground is too close to the camera for the optic flow, and a mission should not fly near it).
        max_height_m: the highest [m] (10: the flow's texture resolution and the barometer's scale
            are checked up to a few metres).
        max_distance_m: the farthest a position may be from the take-off point, horizontally [m]
            (the visual odometer drifts with the distance flown).
        max_hold_s: the longest hold, loiter or delay an item may ask [s].
        speed_mps: the speed the legs are flown at unless a DO_CHANGE_SPEED item says otherwise [m/s]
            (at most the mode machine's approach speed; 0.5: see leg_acceleration_mps2).
        leg_acceleration_mps2: how fast the reference of a leg speeds up and slows down onto the
            waypoint [m/s^2]. The machine's own approach moves at a constant speed and stops dead, which
            the vehicle overshoots: on the 2 m square of bench/missions.py over the vision estimate
            (3 seeds), 0.6 m at 1 m/s, 0.3-0.6 m at 0.5 m/s; 0.3 m at 0.5 m/s with 0.5 m/s^2. At 1 m/s
            a ramp makes it worse (1.1 m): the long acceleration winds up the velocity loop's integral.
        acceptance_radius_m: how close, horizontally, the estimate must come to a waypoint for it to
            be reached [m], unless the item gives its own (NAV_WAYPOINT param2).
        altitude_acceptance_m: how close in height [m].
        settle_speed_mps: the horizontal speed the vehicle must be under to count as there [m/s].
        settle_time_s: how long it must stay within the radius and under that speed [s] (a
            waypoint flown through at speed is not reached).
        item_timeout_s: during an upload, how long the vehicle waits for the item it asked for before
            asking again [s] (MAVSDK's own timeout is 0.5 s).
        item_retries: how many times it asks again before giving the upload up.
        download_timeout_s: a download the client leaves unfinished for this long is forgotten [s].
        current_rate_hz: the rate of MISSION_CURRENT (it is also sent on each change) [Hz].
    """

    max_items: int = 100
    min_height_m: float = 0.5
    max_height_m: float = 10.0
    max_distance_m: float = 50.0
    max_hold_s: float = 600.0
    speed_mps: float = 0.5
    leg_acceleration_mps2: float = 0.5
    acceptance_radius_m: float = 0.3
    altitude_acceptance_m: float = 0.2
    settle_speed_mps: float = 0.2
    settle_time_s: float = 0.5
    item_timeout_s: float = 0.4
    item_retries: int = 5
    download_timeout_s: float = 5.0
    current_rate_hz: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"mission {f.name} must be positive and finite, got {value}")
        for name in ("max_items", "item_retries"):
            if not isinstance(getattr(self, name), int):
                raise ValueError(f"mission {name} must be an integer, got {getattr(self, name)!r}")
        if self.min_height_m >= self.max_height_m:
            raise ValueError(
                f"mission min_height_m ({self.min_height_m}) must be below max_height_m ({self.max_height_m})"
            )
