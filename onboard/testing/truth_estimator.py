"""TEST ONLY: a translation estimator that reads the simulator's truth.

It lets the controller, the flight modes and the simulator be built and trusted before the vision
estimator exists. Only two places make one: the lockstep runner, when a scenario asks for
``estimator = "truth"``, and the real-time onboard process under the test switch
``onboard.test_truth_estimator`` (:mod:`onboard.testing.truth_feed`); every run records the estimator it flew
on. Attitude and rates still come from the onboard AHRS, as with every estimator.
"""

from __future__ import annotations

import numpy as np

from onboard.estimation.estimate import StateEstimate
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec


class TruthEstimator:
    """Velocity, height and position copied from OFNAV_SIM_TRUTH (simulator truth). Test use only."""

    name = "truth (test only)"

    def __init__(self) -> None:
        self._codec = MavlinkCodec(1, 1)
        self._position_ned_m: np.ndarray | None = None
        self._velocity_ned_mps = np.full(3, np.nan)
        self.time_us: int | None = None

    def on_truth_payload(self, payload: bytes) -> None:
        """Take one payload of the simulator's truth topic (other messages on it are ignored)."""
        message = self._codec.decode(payload)
        if not isinstance(message, mavlink.MAVLink_ofnav_sim_truth_message):
            return
        self._position_ned_m = np.array(message.position_ned_m, dtype=float)
        self._velocity_ned_mps = np.array(message.velocity_ned_mps, dtype=float)
        self.time_us = message.time_usec

    def fill(self, estimate: StateEstimate, now_us: int) -> None:
        estimate.source = self.name
        if self._position_ned_m is None:
            estimate.healthy = False
            return
        estimate.velocity_ned_mps = self._velocity_ned_mps.copy()
        estimate.height_m = float(-self._position_ned_m[2])
        estimate.climb_rate_mps = float(-self._velocity_ned_mps[2])
        estimate.position_ne_m = self._position_ned_m[:2].copy()
        estimate.healthy = True
