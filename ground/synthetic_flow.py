"""BENCHMARK ONLY: a stand-in for the optic flow, to time the flow path before the flow exists.

On the video frame that closes each 100 ms interval (10 Hz, docs/architecture.md section 5) it sends an
OFNAV_FLOW_FIELD at once, from inside the frame's handler, like the flow stage will: the 9 region
centres, every vector NaN and flagged invalid (flags 0, quality 0), so that no estimator can take it for
a measurement; the first frame only starts the first interval. Its computation time is nil; what it
measures is the path: frame published by the simulator -> frame at the ground -> flow at the onboard.
Enabled by ``ground.synthetic_flow``.
"""

from __future__ import annotations

import numpy as np

from ground.node import GroundNode
from protocol.camera import N_REGIONS, region_centres_xy
from protocol.mavlink.messages import FlowFieldMessage, PredictionMode
from protocol.video import VideoFrame

FLOW_PERIOD_US = 100_000


class SyntheticFlow:
    """Sends an invalid flow field for each 100 ms of video."""

    def __init__(self, node: GroundNode) -> None:
        self.node = node
        self._xy = region_centres_xy()
        self._next_us: int | None = None
        self._previous_us: int | None = None
        self.sent = 0

    def on_frame(self, frame: VideoFrame) -> None:
        if self._next_us is not None and frame.time_us < self._next_us:
            return
        if self._previous_us is not None:
            nan = np.full((N_REGIONS, 2), np.nan)
            zeros = np.zeros(N_REGIONS, dtype=np.uint8)
            field = FlowFieldMessage(
                time_us=frame.time_us,
                time_prev_us=self._previous_us,
                seq=self.sent & 0xFFFFFFFF,
                positions_px=self._xy,
                flow_pxps=nan,
                quality=zeros,
                flags=zeros,
                search_radius_px=zeros,
                prediction_mode=PredictionMode.NONE,
            )
            self.node.send(field.to_message())
            self.sent += 1
        self._previous_us = frame.time_us
        base = self._next_us if self._next_us is not None else frame.time_us
        # Back on the 10 Hz grid, skipping what a gap in the video left behind.
        self._next_us = base + FLOW_PERIOD_US * max(1, (frame.time_us - base) // FLOW_PERIOD_US + 1)
