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

_EST, _GPS, _TRUTH, _BARO = "#1f5fe0", "#f08c14", "rgba(20, 170, 60, 0.6)", "#9b30c0"
#: The flow plot's colours are the camera view's: measured green, predicted blue.
_MEASURED, _PRED = "#1e9e1e", "#3c8cff"
_GPS_MAX_AGE_US = 1_000_000
#: Width over height of each plot (the left panel's width: about 250 px high).
PLOT_ASPECT = 2.0
#: Line widths [px]. The truth is drawn wide and pale under the others, the estimate last on top: a
#: vehicle flying on a good estimate would otherwise show one line of the two.
_WIDTH = {"estimate": 1.5, "sensor": 1.0, "truth": 3.5}


def _series(label: str, colour: str, kind: str, dash: bool = False) -> uplot.Series:
    series: uplot.Series = {"label": label, "stroke": colour, "width": _WIDTH[kind]}
    if dash:
        series["dash"] = (6, 4)
    return series


def _dots(label: str, colour: str, hollow: bool = False) -> uplot.Series:
    """A series drawn as dots, no line: uPlot joins the samples on either side of a NaN, so a line
    would hide the flow's gaps (invalid vectors, no prediction); hollow dots for a second component."""
    return {
        "label": label,
        "stroke": colour,
        "width": 0,
        "points": {
            "show": True,
            "size": 4,
            "width": 1,
            "stroke": colour,
            "fill": "#ffffff" if hollow else colour,
        },
    }


def _time_axis() -> uplot.Series:
    return {"label": "flight time [s]"}


def _north_east(what: str, colour: str, kind: str) -> tuple[uplot.Series, uplot.Series]:
    return _series(f"north {what}", colour, kind), _series(f"east {what}", colour, kind, True)


def plottable(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The samples (t (N,), values (N, K)) made safe for uPlot, or None when there is nothing to draw.

    uPlot bridges NaN samples within a series, but a series whose first sample is NaN spoils its
    chart's scale (nothing is drawn). So the plot starts where the last of the series that have data
    in the window has its first sample (bridging a series from the window's start to its first sample
    would draw a flat line where it had none: the flow before take-off, invalid on the ground); a
    series without any gets another's first value as its own (a single point, under that one: no
    line, and the scale the others set). At least 2 samples are left, or None.
    """
    finite = np.isfinite(values)
    if len(t) < 2 or not finite.any():
        return None
    with_data = finite.any(axis=0)
    start = int(max(np.argmax(finite[:, column]) for column in np.flatnonzero(with_data)))
    start = min(start, len(t) - 2)
    out = np.array(values[start:], dtype=float, copy=True)
    # A series without data starts on another's first sample: its one point hides under that one.
    first = out[0][np.isfinite(out[0])]
    fallback = float(first[0]) if len(first) else float(np.median(out[np.isfinite(out)]))
    for column in np.flatnonzero(~np.isfinite(out[0])):
        rows = np.flatnonzero(np.isfinite(out[:, column]))
        out[0, column] = out[rows[0], column] if len(rows) else fallback
    return t[start:], out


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
        x_scale: dict[str, uplot.Scale] = {"x": {"time": False}}
        # Values at the cursor would take a second legend line; the legend names the lines.
        legend: uplot.Legend = {"live": False}

        def add(title: str, *series: uplot.Series) -> viser.GuiUplotHandle:
            empty = (np.zeros(1),) * (len(series) + 1)
            return gui.add_uplot(
                empty, (_time_axis(), *series), title=title, scales=x_scale, legend=legend, aspect=PLOT_ASPECT
            )

        # Columns in drawing order: sensors first, then the truth, the estimate on top.
        self.velocity_plot = add(
            "velocity [m/s]",
            *_north_east("GPS", _GPS, "sensor"),
            *_north_east("truth", _TRUTH, "truth"),
            *_north_east("estimate", _EST, "estimate"),
        )
        self.height_plot = add(
            "height [m]",
            _series("barometer", _BARO, "sensor"),
            _series("truth", _TRUTH, "truth"),
            _series("estimate", _EST, "estimate"),
        )
        self.position_plot = add(
            "horizontal position [m]",
            *_north_east("GPS", _GPS, "sensor"),
            *_north_east("truth", _TRUTH, "truth"),
            *_north_east("estimate", _EST, "estimate"),
        )
        self.flow_plot = add(
            self._flow_title(),
            _dots("x predicted", _PRED),
            _dots("y predicted", _PRED, hollow=True),
            _dots("x measured", _MEASURED),
            _dots("y measured", _MEASURED, hollow=True),
        )

    def _flow_title(self) -> str:
        return f"optic flow of region {self.region} [px/s]"

    def set_region(self, region: int) -> None:
        if not 0 <= region < N_REGIONS:
            raise ValueError(f"region must be 0-{N_REGIONS - 1}, got {region}")
        self.region = region
        self.flow_plot.title = self._flow_title()

    def clear(self) -> None:
        """Forget the windows' samples (a replay that seeks starts them again from its new feed)."""
        for window in (self.velocity, self.height, self.position, self.flow):
            window.clear()
        self.origin_us = 0

    def take(self, s: Snapshot) -> None:
        """Sample one snapshot."""
        if s.armed_since_us is not None:
            self.origin_us = s.armed_since_us
        v = s.velocity_ned_mps or (math.nan,) * 3
        tv = s.truth_velocity_ned_mps or (math.nan,) * 3
        fresh_gps = (
            s.gps_time_us is not None
            and s.truth_time_us is not None
            and abs(s.truth_time_us - s.gps_time_us) <= _GPS_MAX_AGE_US
        )
        gv = s.gps_velocity_ne_mps if fresh_gps and s.gps_velocity_ne_mps else (math.nan,) * 2
        gp = s.gps_ned_m if fresh_gps and s.gps_ned_m else (math.nan,) * 3
        p = s.position_ned_m or (math.nan,) * 3
        tp = s.truth_position_ned_m or (math.nan,) * 3
        self.velocity.append(s.time_us, (gv[0], gv[1], tv[0], tv[1], v[0], v[1]))
        self.height.append(s.time_us, (s.baro_height_m, -tp[2], -p[2]))
        self.position.append(s.time_us, (gp[0], gp[1], tp[0], tp[1], p[0], p[1]))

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
        row = np.concatenate([predicted, measured], axis=1).reshape(-1)
        self.flow.append(received_us, row.tolist())

    def update(self) -> None:
        """Send the windows to the plots."""
        self.updates += 1
        for window, plot in (
            (self.velocity, self.velocity_plot),
            (self.height, self.height_plot),
            (self.position, self.position_plot),
        ):
            safe = plottable(*window.arrays(self.origin_us))
            if safe is not None:
                plot.data = (safe[0], *safe[1].T)
        t, values = self.flow.arrays(self.origin_us)
        r = 4 * self.region  # the region's predicted x, y and measured x, y
        safe = plottable(t, values[:, r : r + 4])
        if safe is not None:
            self.flow_plot.data = (safe[0], *safe[1].T)
