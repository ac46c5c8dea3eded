"""The plots of one lockstep flight, as PNG files, from its :class:`ofnav.recorder.FlightRecord`.

Drawn with matplotlib's object API (:class:`matplotlib.figure.Figure`): no pyplot state and no backend
to choose, so importing this module changes nothing for anyone else using matplotlib. Each figure is
laid out and written by :mod:`ofnav.report.figure_layout` (fixed margins, one draw per figure).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ofnav.recorder import FlightRecord, Series
from ofnav.report.figure_layout import lay_out, new_figure, save_png, stacked_panels
from ofnav.report.flow_errors import FLOW_FAILURE_PX, FlowErrors, flow_errors
from ofnav.report.measure import mode_transitions
from ofnav.scenarios.spec import Scenario, sent_commands
from protocol.camera import CENTRE_REGION, CameraModel
from protocol.flight_modes import FlightMode
from protocol.runtime.operator_requests import Position

#: Resolution of the PNG files [dots per inch].
DPI = 110


def _mode_spans(record: FlightRecord) -> list[tuple[float, float, str]]:
    transitions = mode_transitions(record)
    end = float(record.mode.t_s[-1]) if len(record.mode) else 0.0
    return [
        (t, transitions[i + 1][0] if i + 1 < len(transitions) else end, name)
        for i, (t, name) in enumerate(transitions)
    ]


def _plot_series(ax: Axes, series: Series, column: int | None, label: str, **style: Any) -> None:
    if not len(series):
        return
    values = series.values if column is None else series.values[:, column]
    ax.plot(series.t_s, values, label=label, **style)


def write_plots(
    record: FlightRecord, scenario: Scenario, out_dir: Path | str, camera: CameraModel | None = None
) -> list[str]:
    """Writes the flight's PNG plots into ``out_dir``; returns their file names."""
    names = []
    truth: dict[str, Any] = {"color": "black", "linewidth": 1.0}
    est: dict[str, Any] = {"color": "tab:blue", "linewidth": 1.0}
    gps: dict[str, Any] = {"color": "tab:orange", "linewidth": 0.8, "alpha": 0.8}
    title = f"{scenario.name} (seed {scenario.seed})"

    fig = new_figure(6.5, 6, DPI)
    ax = fig.subplots()
    if len(record.gps_position):
        ax.plot(
            record.gps_position.values[:, 1],
            record.gps_position.values[:, 0],
            ".",
            markersize=2,
            label="GPS",
            color="tab:orange",
            alpha=0.5,
        )
    if len(record.estimate_position):
        ax.plot(
            record.estimate_position.values[:, 1],
            record.estimate_position.values[:, 0],
            label="estimate",
            **est,
        )
    if len(record.truth_position):
        ax.plot(
            record.truth_position.values[:, 1], record.truth_position.values[:, 0], label="truth", **truth
        )
    reference = [c.command.position_ne_m for c in sent_commands(scenario) if isinstance(c.command, Position)]
    if reference:
        ref = np.array(reference, dtype=float)
        ax.plot(ref[:, 1], ref[:, 0], "x", markersize=3, color="tab:green", label="position references")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(f"{title}: trajectory, top view")
    names.append(_save(fig, out_dir, "trajectory.png"))

    names.append(_position_plot(record, title, out_dir, truth, est, gps))

    fig, axes = stacked_panels(10, 6, 2, DPI)
    ax = axes[0]
    if len(record.truth_position):
        ax.plot(record.truth_position.t_s, -record.truth_position.values[:, 2], label="truth", **truth)
    if len(record.estimate_position):
        ax.plot(record.estimate_position.t_s, -record.estimate_position.values[:, 2], label="estimate", **est)
    _plot_series(ax, record.baro_height, None, "barometer", color="tab:green", linewidth=0.6, alpha=0.7)
    if len(record.gps_position):
        ax.plot(record.gps_position.t_s, -record.gps_position.values[:, 2], label="GPS", **gps)
    ax.set_ylabel("height [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    ax.set_title(f"{title}: height")
    ax = axes[1]
    _plot_series(ax, record.thrust, None, "thrust command", color="tab:red", linewidth=0.8)
    ax.set_ylabel("thrust [N]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)
    names.append(_save(fig, out_dir, "height.png"))

    fig, axes = stacked_panels(10, 8, 3, DPI)
    for i, axis_name in enumerate(("north", "east", "down")):
        ax = axes[i]
        _plot_series(ax, record.truth_velocity, i, "truth", **truth)
        _plot_series(ax, record.estimate_velocity, i, "estimate", **est)
        if i < 2:
            _plot_series(ax, record.gps_velocity, i, "GPS", **gps)
        ax.set_ylabel(f"v {axis_name} [m/s]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: velocity")
    axes[-1].set_xlabel("time [s]")
    names.append(_save(fig, out_dir, "velocity.png"))

    fig, axes = stacked_panels(10, 8, 3, DPI)
    for i, axis_name in enumerate(("roll", "pitch", "yaw")):
        ax = axes[i]
        for series, label, style in (
            (record.truth_attitude_rpy, "truth", truth),
            (record.estimate_attitude_rpy, "AHRS", est),
        ):
            if len(series):
                ax.plot(series.t_s, np.degrees(series.values[:, i]), label=label, **style)
        ax.set_ylabel(f"{axis_name} [deg]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: attitude")
    axes[-1].set_xlabel("time [s]")
    names.append(_save(fig, out_dir, "attitude.png"))

    fig = new_figure(10, 3, DPI)
    ax = fig.subplots()
    modes = list(FlightMode)
    for start, end, name in _mode_spans(record):
        level = modes.index(FlightMode[name]) if name in FlightMode.__members__ else -1
        ax.plot([start, end], [level, level], linewidth=6, solid_capstyle="butt")
        ax.text(start, level + 0.25, name, fontsize=7)
    ax.set_yticks(range(len(modes)), [m.name for m in modes], fontsize=7)
    for t, _ in record.status_texts:
        ax.axvline(t, color="grey", linewidth=0.5, alpha=0.5)
    ax.set_xlabel("time [s]")
    ax.set_title(f"{title}: flight modes (grey: status texts)")
    ax.grid(True, axis="x", alpha=0.3)
    names.append(_save(fig, out_dir, "modes.png"))

    errors = flow_errors(record, camera if camera is not None else CameraModel())
    if errors is not None:
        names.append(_flow_plot(errors, title, out_dir))
        names.append(_integrated_flow_plot(errors, title, out_dir))
    return names


def _position_plot(
    record: FlightRecord,
    title: str,
    out_dir: Path | str,
    truth: dict[str, Any],
    est: dict[str, Any],
    gps: dict[str, Any],
) -> str:
    """North and east over time: the reported estimate, both odometers when sampled, GPS and truth
    (the paper's Figs. 7 and 8)."""
    fig, axes = stacked_panels(10, 6, 2, DPI)
    odometer_styles: dict[str, dict[str, Any]] = {
        "flow": {"color": "tab:purple", "linewidth": 0.8, "linestyle": "--"},
        "ekf": {"color": "tab:cyan", "linewidth": 0.8, "linestyle": ":"},
    }
    for i, axis_name in enumerate(("north", "east")):
        ax = axes[i]
        _plot_series(ax, record.gps_position, i, "GPS", **gps)
        _plot_series(ax, record.truth_position, i, "truth", **truth)
        _plot_series(ax, record.estimate_position, i, "estimate (flown)", **est)
        for source, series in record.odometers.items():
            _plot_series(ax, series, i, f"odometer: {source}", **odometer_styles.get(source, {}))
        ax.set_ylabel(f"{axis_name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{title}: horizontal position")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, "position.png")


def _integrated_flow_plot(errors: FlowErrors, title: str, out_dir: Path | str) -> str:
    """The image displacement at the image centre, the flow integrated over the flight, measured
    against truth (the paper's Fig. 9); a pair without a valid centre vector adds nothing to the
    measured sum."""
    fig, axes = stacked_panels(10, 6, 2, DPI)
    c = CENTRE_REGION
    known = np.all(np.isfinite(errors.true_px[:, c]), axis=-1)
    for i, axis_name in enumerate(("x", "y")):
        ax = axes[i]
        true_sum = np.cumsum(np.where(known, errors.true_px[:, c, i], 0.0))
        measured_sum = np.cumsum(np.nan_to_num(errors.measured_px[:, c, i]))
        ax.plot(errors.t_s, true_sum, label="truth", color="black", linewidth=1.0)
        ax.plot(errors.t_s, measured_sum, label="ground optic flow", color="tab:blue", linewidth=1.0)
        ax.set_ylabel(f"displacement {axis_name} [px]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: integrated optic flow at the image centre")
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir, "integrated_flow.png")


def _flow_plot(errors: FlowErrors, title: str, out_dir: Path | str) -> str:
    """The centre region's flow against truth, and every vector's error, over time."""
    fig, axes = stacked_panels(10, 8, 3, DPI)
    c = CENTRE_REGION
    for i, axis_name in enumerate(("x", "y")):
        ax = axes[i]
        true_pxps = errors.true_px[:, c, i] / errors.dt_s
        ax.plot(errors.t_s, true_pxps, label="truth", color="black", linewidth=1.0)
        ax.plot(
            errors.t_s,
            errors.measured_px[:, c, i] / errors.dt_s,
            ".",
            markersize=2,
            label="ground optic flow",
            color="tab:blue",
        )
        ax.set_ylabel(f"flow {axis_name} [px/s]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{title}: optic flow at the image centre, and the error of all 9 vectors")
    ax = axes[2]
    err = errors.error_px
    t = np.repeat(errors.t_s[:, None], err.shape[1], axis=1)
    shown = np.isfinite(err)
    ax.semilogy(t[shown], np.maximum(err[shown], 1e-3), ".", markersize=1.5, color="tab:red", alpha=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # pairs without a valid vector
        median = np.nanmedian(err, axis=1)
    ax.semilogy(errors.t_s, median, color="black", linewidth=0.8, label="median")
    ax.axhline(FLOW_FAILURE_PX, color="grey", linewidth=0.8, linestyle="--", label="failure")
    ax.set_ylabel("displacement error [px]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    return _save(fig, out_dir, "flow.png")


def _save(fig: Figure, out_dir: Path | str, name: str) -> str:
    lay_out(fig)
    save_png(fig, Path(out_dir) / name)
    return name
