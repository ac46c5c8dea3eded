"""Figures of panels stacked in one column, laid out once and written as PNG files.

Why not ``Figure.tight_layout``: it measures every artist of every panel (ticks, labels, lines, legends)
on a renderer of its own, then ``savefig`` measures them all again while drawing; for the flight plots
that was a third of their time. Here the margins that do not depend on the data are fixed, in inches,
from the font sizes of the labels and titles (the rcParams defaults); only the left margin depends on
the data (the widest y axis: tick labels and label), and it is measured on the renderer that then
draws the figure, so the text metrics it computes are cached for the draw, and what it placed (the
y labels, the titles) is pinned so that the draw does not place it again.

The PNG is written from that one draw without its alpha channel (every pixel is opaque: the figure's
face is white) and at zlib's fastest level: lossless both, and half the encoding time of
``savefig``'s RGBA at level 6.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backend_bases import RendererBase
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

#: zlib level of the PNG files: 1 (fastest) is ~15 % larger than the default 6 and ~40 % faster.
PNG_COMPRESS_LEVEL = 1


@dataclass(frozen=True)
class Margins:
    """The fixed margins of a figure [in].

    Attributes:
        top_in: above the top panel: its title (12 pt, 6 pt above the axes).
        bottom_in: below the bottom panel: its x tick labels and x label (10 pt each).
        right_in: right of the panels: half of an x tick label centred on the right edge.
        gap_in: between stacked panels, which share x: only the y tick labels overhang.
        offset_text_in: added above a panel whose y axis shows an offset or a multiplier ("1e-5"),
            which sits above the axes.
        left_pad_in: left of the widest y tick label and y label.
    """

    top_in: float = 0.38
    bottom_in: float = 0.52
    right_in: float = 0.22
    gap_in: float = 0.2
    offset_text_in: float = 0.18
    left_pad_in: float = 0.08


def new_figure(width_in: float, height_in: float, dpi: float) -> Figure:
    """An empty figure drawn by Agg at ``dpi``: created at the resolution it is saved at, so that text is
    measured once, at that resolution, on the one renderer that draws it."""
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def stacked_panels(width_in: float, height_in: float, rows: int, dpi: float) -> tuple[Figure, list[Axes]]:
    """A figure of ``rows`` panels in one column sharing the x axis (x tick labels on the bottom one)."""
    fig = new_figure(width_in, height_in, dpi)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


@dataclass(frozen=True)
class _YAxisExtent:
    """What one panel's y axis needs, measured on the renderer.

    Attributes:
        overhang_px: how far its tick labels, label and offset text reach left of the panel [px].
        label_x_px: where its label goes, from the panel's left edge [px] (negative: left of it).
        has_offset_text: it shows an offset or a multiplier above the panel.
    """

    overhang_px: float
    label_x_px: float
    has_offset_text: bool


def lay_out(fig: Figure, margins: Margins = Margins()) -> None:
    """Places the figure's panels (one column, top to bottom as created) inside ``margins``, with the left
    margin as wide as the widest y axis (tick labels, label and offset text) of any panel needs.

    The vertical layout is settled first: the y ticks depend on the panels' heights, the left margin on
    the y ticks. A y offset text is only known once the ticks are, so a panel that has one gets more
    room above it and the y axes are measured again; so are they after the left margin is set when a
    panel has a fixed aspect (its limits, hence its y ticks, follow its width).

    What was measured is then pinned, so that the draw does not measure it again: each y label where
    matplotlib would put it (left of the tick labels), and each title where it stays unless an offset
    text is in its way (then matplotlib still places it).
    """
    axes: list[Axes] = list(fig.axes)
    renderer = agg_canvas(fig).get_renderer()
    room_above_in = [0.0] * len(axes)
    _place(fig, axes, margins, 1.0, room_above_in)  # any left margin: the y axes do not depend on it
    extents = [_measure_y_axis(ax, renderer) for ax in axes]
    if any(e.has_offset_text for e in extents):
        room_above_in = [margins.offset_text_in if e.has_offset_text else 0.0 for e in extents]
        _place(fig, axes, margins, 1.0, room_above_in)
        extents = [_measure_y_axis(ax, renderer) for ax in axes]
    _place(fig, axes, margins, _left_in(extents, fig.dpi, margins), room_above_in)
    fixed_aspect = any(ax.get_aspect() != "auto" for ax in axes)
    if fixed_aspect:
        extents = [_measure_y_axis(ax, renderer) for ax in axes]
        _place(fig, axes, margins, _left_in(extents, fig.dpi, margins), room_above_in)
    for ax, extent in zip(axes, extents, strict=True):
        if not fixed_aspect:
            ax.yaxis.set_label_coords(extent.label_x_px / ax.bbox.width, 0.5)
        if ax.get_title() and not extent.has_offset_text:
            ax.set_title(ax.get_title(), y=1.0)


def _measure_y_axis(ax: Axes, renderer: RendererBase) -> _YAxisExtent:
    ax.apply_aspect()  # the limits a fixed aspect sets at draw time, so that their ticks are measured
    box = ax.yaxis.get_tightbbox(renderer)  # also places the label left of the tick labels
    offset = ax.yaxis.offsetText
    return _YAxisExtent(
        overhang_px=ax.bbox.x0 - box.x0 if box is not None else 0.0,
        label_x_px=ax.yaxis.label.get_position()[0] - ax.bbox.x0,
        has_offset_text=bool(offset.get_visible() and offset.get_text()),
    )


def _left_in(extents: list[_YAxisExtent], dpi: float, margins: Margins) -> float:
    """The left margin [in]: the widest y axis and a pad."""
    return max(e.overhang_px for e in extents) / dpi + margins.left_pad_in


def _place(
    fig: Figure, axes: list[Axes], margins: Margins, left_in: float, extra_above_in: list[float]
) -> None:
    """Sets the panels' positions: ``left_in`` [in] from the left edge, ``margins`` elsewhere, equal heights,
    ``extra_above_in[i]`` [in] more room above panel ``i`` (in the top margin or in the gap above it)."""
    width_in, height_in = fig.get_size_inches()
    n = len(axes)
    panel_in = (
        height_in - margins.top_in - margins.bottom_in - margins.gap_in * (n - 1) - sum(extra_above_in)
    ) / n
    top_in = height_in - margins.top_in
    for i, ax in enumerate(axes):
        top_in -= extra_above_in[i] + (margins.gap_in if i else 0.0)
        bottom_in = top_in - panel_in
        ax.set_position(
            (
                left_in / width_in,
                bottom_in / height_in,
                1.0 - (left_in + margins.right_in) / width_in,
                panel_in / height_in,
            )
        )
        top_in = bottom_in


def agg_canvas(fig: Figure) -> FigureCanvasAgg:
    """The Agg canvas ``fig`` is drawn on (:func:`new_figure` makes it so); TypeError on another."""
    canvas = fig.canvas
    if not isinstance(canvas, FigureCanvasAgg):
        raise TypeError(f"a figure on the Agg canvas is needed, got {type(canvas).__name__}")
    return canvas


def save_png(fig: Figure, path: Path) -> None:
    """Draws ``fig`` once and writes it to ``path`` as an RGB PNG."""
    canvas = agg_canvas(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    Image.fromarray(rgba, "RGBA").convert("RGB").save(path, format="png", compress_level=PNG_COMPRESS_LEVEL)
