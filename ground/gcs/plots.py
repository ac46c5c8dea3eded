"""The live plots (uPlot): velocity estimate vs GPS vs truth, height estimate vs barometer vs truth,
horizontal position, and the flow of a chosen region, over a sliding window in flight time.

The GPS's height is not plotted (its +-5 m vertical error would flatten the height plot); the
barometer's is. Every series is sampled at the snapshot rate (10 Hz); a GPS fix (4 Hz) is held until
the next one and dropped when it is more than 1 s old.
"""

from __future__ import annotations

import math

import numpy as np
import viser
import viser.uplot as uplot

from ground.gcs.feed import CameraView, Snapshot
from ground.gcs.overlay import predicted_flow_pxps
from ground.gcs.series import SlidingWindow
from protocol.camera import N_REGIONS, CameraModel

_EST, _GPS, _TRUTH, _BARO, _PRED = "#1f5fe0", "#f08c14", "#14aa3c", "#9b30c0", "#3c8cff"
_GPS_MAX_AGE_US = 1_000_000


def _series(label: str, colour: str, dash: bool = False) -> uplot.Series:
    series: uplot.Series = {"label": label, "stroke": colour, "width": 1.5}
    if dash:
        series["dash"] = [6, 4]
    return series


def _time_axis() -> uplot.Series:
    return {"label": "flight time [s]"}


def plottable(values: np.ndarray) -> np.ndarray | None:
    """The columns (N, K) made safe for uPlot, or None when none has a finite value.

    uPlot bridges NaN samples within a series, but a series whose first sample is NaN spoils its
    chart's scale (nothing is drawn). So each series starts with a finite value: its first finite
    one (bridged to it like any gap), or, for a series with none at all, the median of the others
    (a single point: no line, and the scale the others set).
    """
    finite = np.isfinite(values)
    if not finite.any():
        return None
    out = np.array(values, dtype=float, copy=True)
    fallback = float(np.median(values[finite]))
    for column in np.flatnonzero(~finite[0]):
        rows = np.flatnonzero(finite[:, column])
        out[0, column] = out[rows[0], column] if len(rows) else fallback
    return out


class PlotView:
    """Owns the plots and their windows (on the panel's thread).

    Args:
        server: the viser server (plots added in the current GUI container).
        camera: the camera (for the predicted flow).
        window_s: the sliding window [s].
    """

    def __init__(self, server: viser.ViserServer, camera: CameraModel, window_s: float = 60.0) -> None:
        gui = server.gui
        self.camera = camera
        self.window_s = window_s
        self.region = N_REGIONS // 2
        self.velocity = SlidingWindow(6, window_s)
        self.height = SlidingWindow(3, window_s)
        self.position = SlidingWindow(6, window_s)
        self.flow = SlidingWindow(4 * N_REGIONS, window_s)
        self.origin_us = 0
        self.updates = 0
        empty = (np.zeros(1), np.zeros(1))
        x_scale: dict[str, uplot.Scale] = {"x": {"time": False}}
        self.velocity_plot = gui.add_uplot(
            empty + (np.zeros(1),) * 5,
            (
                _time_axis(),
                _series("north est", _EST),
                _series("east est", _EST, True),
                _series("north GPS", _GPS),
                _series("east GPS", _GPS, True),
                _series("north truth", _TRUTH),
                _series("east truth", _TRUTH, True),
            ),
            title="velocity [m/s]",
            scales=x_scale,
            aspect=1.6,
        )
        self.height_plot = gui.add_uplot(
            empty + (np.zeros(1),) * 2,
            (_time_axis(), _series("estimate", _EST), _series("barometer", _BARO), _series("truth", _TRUTH)),
            title="height [m]",
            scales=x_scale,
            aspect=1.6,
        )
        self.position_plot = gui.add_uplot(
            empty + (np.zeros(1),) * 5,
            (
                _time_axis(),
                _series("north est", _EST),
                _series("east est", _EST, True),
                _series("north GPS", _GPS),
                _series("east GPS", _GPS, True),
                _series("north truth", _TRUTH),
                _series("east truth", _TRUTH, True),
            ),
            title="horizontal position [m]",
            scales=x_scale,
            aspect=1.6,
        )
        self.flow_plot = gui.add_uplot(
            empty + (np.zeros(1),) * 3,
            (
                _time_axis(),
                _series("x measured", _EST),
                _series("y measured", _EST, True),
                _series("x predicted", _PRED),
                _series("y predicted", _PRED, True),
            ),
            title=self._flow_title(),
            scales=x_scale,
            aspect=1.6,
        )

    def _flow_title(self) -> str:
        return f"optic flow of region {self.region} [px/s]"

    def set_region(self, region: int) -> None:
        if not 0 <= region < N_REGIONS:
            raise ValueError(f"region must be 0-{N_REGIONS - 1}, got {region}")
        self.region = region
        self.flow_plot.title = self._flow_title()

    def take(self, s: Snapshot) -> None:
        """Sample one snapshot."""
        if s.armed_since_us is not None:
            self.origin_us = s.armed_since_us
        v = s.velocity_ned_mps or (math.nan,) * 3
        tv = s.truth_velocity_ned_mps or (math.nan,) * 3
        fresh_gps = s.gps_time_us is not None and s.truth_time_us is not None
        fresh_gps = fresh_gps and abs(s.truth_time_us - s.gps_time_us) <= _GPS_MAX_AGE_US  # type: ignore[operator]
        gv = s.gps_velocity_ne_mps if fresh_gps and s.gps_velocity_ne_mps else (math.nan,) * 2
        gp = s.gps_ned_m if fresh_gps and s.gps_ned_m else (math.nan,) * 3
        p = s.position_ned_m or (math.nan,) * 3
        tp = s.truth_position_ned_m or (math.nan,) * 3
        self.velocity.append(s.time_us, (v[0], v[1], gv[0], gv[1], tv[0], tv[1]))
        self.height.append(s.time_us, (-p[2], s.baro_height_m, -tp[2]))
        self.position.append(s.time_us, (p[0], p[1], gp[0], gp[1], tp[0], tp[1]))

    def take_flow(self, view: CameraView, received_us: int) -> None:
        """Sample one flow field (measured, and predicted from the vehicle's prediction)."""
        if view.positions_px is None or view.flow_pxps is None:
            return
        measured = (
            np.where(view.valid[:, None], view.flow_pxps, np.nan)
            if view.valid is not None
            else view.flow_pxps
        )
        if view.prediction is not None:
            predicted = predicted_flow_pxps(self.camera, view.positions_px, view.prediction)
        else:
            predicted = np.full((N_REGIONS, 2), np.nan)
        row = np.concatenate([measured, predicted], axis=1).reshape(-1)
        self.flow.append(received_us, row.tolist())

    def update(self) -> None:
        """Send the windows to the plots."""
        self.updates += 1
        for window, plot in (
            (self.velocity, self.velocity_plot),
            (self.height, self.height_plot),
            (self.position, self.position_plot),
        ):
            t, values = window.arrays(self.origin_us)
            safe = plottable(values) if len(t) >= 2 else None
            if safe is not None:
                plot.data = (t, *safe.T)
        t, values = self.flow.arrays(self.origin_us)
        r = 4 * self.region
        safe = plottable(values[:, r : r + 4]) if len(t) >= 2 else None
        if safe is not None:
            self.flow_plot.data = (t, *safe.T)
