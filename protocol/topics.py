"""Topic names (Zenoh key expressions) and the links they travel on.

Each physical link is its own bus (a Zenoh session in the real system, docs/architecture.md section 4), so
that traffic cannot go round a cut link:

========  ==========================  ========================================================
link      topics                      carries
========  ==========================  ========================================================
RADIO     uplink, downlink            signed MAVLink: flow, commands, heartbeats (up);
                                      telemetry, acks, flow prediction, vision state (down)
WIRING    sensors, actuators          on-vehicle: IMU and barometer (up), thrust and torques
VIDEO     video                       camera frames (sim -> ground), see :mod:`protocol.video`
TRUTH     truth, ground_map           simulator truth and GPS (sim -> ground, evaluation only);
                                      a map of the simulated ground (display only), see
                                      :mod:`protocol.ground_map`
========  ==========================  ========================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from functools import cached_property


class Link(StrEnum):
    """The physical links of the system."""

    RADIO = "radio"
    WIRING = "wiring"
    VIDEO = "video"
    TRUTH = "truth"


_VEHICLE_ID = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


@dataclass(frozen=True)
class Topics:
    """The topic names of one vehicle (``ofnav/<vehicle>/...``)."""

    vehicle: str = "1"

    def __post_init__(self) -> None:
        if not _VEHICLE_ID.match(self.vehicle):
            raise ValueError(f"vehicle id must be 1-32 letters, digits, '-' or '_', got {self.vehicle!r}")

    def _key(self, *parts: str) -> str:
        return "/".join(("ofnav", self.vehicle, *parts))

    @cached_property
    def uplink(self) -> str:
        """Ground -> vehicle MAVLink (radio)."""
        return self._key("radio", "uplink")

    @cached_property
    def downlink(self) -> str:
        """Vehicle -> ground MAVLink (radio)."""
        return self._key("radio", "downlink")

    @cached_property
    def sensors(self) -> str:
        """Simulator (sensor hardware) -> flight software MAVLink: HIGHRES_IMU, SCALED_PRESSURE."""
        return self._key("wiring", "sensors")

    @cached_property
    def actuators(self) -> str:
        """Flight software -> simulator (motor controllers) MAVLink: OFNAV_ACTUATOR_WRENCH."""
        return self._key("wiring", "actuators")

    @cached_property
    def video(self) -> str:
        """Camera frames, simulator -> ground."""
        return self._key("video")

    @cached_property
    def truth(self) -> str:
        """Simulator truth and simulated GPS, simulator -> ground (never to the flight software)."""
        return self._key("truth")

    @cached_property
    def ground_map(self) -> str:
        """A downsampled map of the simulated ground, simulator -> ground (GCS display only)."""
        return self._key("truth", "ground_map")

    @cached_property
    def _links(self) -> dict[str, Link]:
        return {
            self.uplink: Link.RADIO,
            self.downlink: Link.RADIO,
            self.sensors: Link.WIRING,
            self.actuators: Link.WIRING,
            self.video: Link.VIDEO,
            self.truth: Link.TRUTH,
            self.ground_map: Link.TRUTH,
        }

    def link_of(self, topic: str) -> Link:
        """The link a topic of this vehicle travels on; ValueError for a foreign topic."""
        try:
            return self._links[topic]
        except KeyError:
            raise ValueError(f"{topic!r} is not a topic of vehicle {self.vehicle!r}") from None
