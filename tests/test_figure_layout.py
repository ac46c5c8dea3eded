"""The fixed-margin layout of the flight plots (ofnav.report.figure_layout): no text cut off by the
figure's edge, no two texts over each other, whatever the tick labels are; and the PNG file it writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text
from matplotlib.transforms import Bbox
from PIL import Image

from ofnav.report.figure_layout import agg_canvas, lay_out, new_figure, save_png, stacked_panels

DPI = 110


def _out_of_view_tick_labels(fig: Figure) -> set[int]:
    """The tick labels matplotlib keeps for ticks beyond the axis limits, which it does not draw."""
    hidden = set()
    for ax in fig.axes:
        for axis, k in ((ax.xaxis, 0), (ax.yaxis, 1)):
            lo, hi = sorted(ax.bbox.get_points()[:, k])
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                for label in (tick.label1, tick.label2):
                    anchor = label.get_transform().transform(label.get_position())[k]
                    if not lo - 1 <= anchor <= hi + 1:
                        hidden.add(id(label))
    return hidden


def _drawn_texts(fig: Figure) -> list[tuple[str, Bbox]]:
    """Every drawn text of the figure but the plots' own annotations, with its extent [px]."""
    renderer = agg_canvas(fig).get_renderer()
    hidden = _out_of_view_tick_labels(fig)
    annotations = {id(t) for ax in fig.axes for t in ax.texts}
    return [
        (t.get_text(), t.get_window_extent(renderer))
        for t in fig.findobj(Text)
        if t.get_visible() and t.get_text() and id(t) not in hidden and id(t) not in annotations
    ]


def _assert_inside_and_apart(fig: Figure) -> None:
    fig.canvas.draw()
    width, height = fig.canvas.get_width_height()
    texts = _drawn_texts(fig)
    for text, box in texts:
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width and box.y1 <= height, f"{text!r} cut off"
    for i, (text, box) in enumerate(texts):
        for other, other_box in texts[i + 1 :]:
            assert not box.overlaps(other_box), f"{text!r} over {other!r}"


@pytest.mark.parametrize("scale", [1.0, 1e-4, 12345.0, -98765.0])
def test_panels_fit_their_tick_labels(scale: float) -> None:
    fig, axes = stacked_panels(10, 8, 3, DPI)
    t = np.linspace(0.0, 20.0, 200)
    for i, ax in enumerate(axes):
        ax.plot(t, scale * np.sin(t + i))
        ax.set_ylabel(f"value {i} [unit]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title("a title: three panels")
    axes[0].legend(["sin"], loc="upper right")
    axes[-1].set_xlabel("time [s]")
    lay_out(fig)
    _assert_inside_and_apart(fig)


def test_an_offset_text_gets_room_above_its_panel() -> None:
    fig, axes = stacked_panels(10, 6, 2, DPI)
    t = np.linspace(0.0, 20.0, 200)
    axes[0].plot(t, 1000.0 + 1e-3 * np.sin(t))  # an offset (+1e3) above the top panel, under the title
    axes[1].plot(t, 5.0 + 1e-4 * np.cos(t))  # and one in the gap between the panels
    axes[0].set_title("a title above an offset text")
    axes[1].set_xlabel("time [s]")
    lay_out(fig)
    fig.canvas.draw()
    renderer = agg_canvas(fig).get_renderer()
    assert all(ax.yaxis.offsetText.get_text() for ax in axes)
    top_of_lower_offset = axes[1].yaxis.offsetText.get_window_extent(renderer).y1
    assert top_of_lower_offset <= axes[0].bbox.y0 - 5  # below the upper panel's tick marks
    _assert_inside_and_apart(fig)


def test_a_fixed_aspect_panel_fits_its_limits() -> None:
    fig = new_figure(6.5, 6, DPI)
    ax = fig.subplots()
    ax.plot([-300.0, 250.0], [-1200.0, 40.0], label="track")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("top view")
    ax.legend()
    lay_out(fig)
    _assert_inside_and_apart(fig)


def test_a_log_axis_fits_its_tick_labels() -> None:
    fig, axes = stacked_panels(10, 8, 3, DPI)
    t = np.linspace(0.0, 20.0, 300)
    for ax in axes[:2]:
        ax.plot(t, np.cos(t))
    axes[2].semilogy(t, 10.0 ** np.sin(t) * 1e-2, ".", markersize=1)
    axes[2].set_ylabel("error [px]")
    axes[0].set_title("with a log axis")
    lay_out(fig)
    _assert_inside_and_apart(fig)


def test_the_png_is_the_drawn_figure(tmp_path: Path) -> None:
    fig, axes = stacked_panels(4, 3, 2, DPI)
    axes[0].plot([0, 1], [0, 1], color="tab:red")
    lay_out(fig)
    save_png(fig, tmp_path / "f.png")
    with Image.open(tmp_path / "f.png") as image:
        assert image.mode == "RGB" and image.size == (4 * DPI, 3 * DPI)
        written = np.asarray(image)
    drawn = np.asarray(agg_canvas(fig).buffer_rgba())
    assert np.all(drawn[..., 3] == 255)  # opaque: the alpha channel dropped holds nothing
    assert np.array_equal(written, drawn[..., :3])


def test_tick_labels_at_the_panel_ends_clear_each_other() -> None:
    """The worst case for the gaps and the right margin: a tick label on each end of every axis."""
    fig, axes = stacked_panels(10, 6, 2, DPI)
    t = np.linspace(0.0, 20.0, 201)
    axes[0].plot(t, np.sin(t))
    axes[1].plot(t, 2.0 * np.cos(t))
    axes[0].set_ylim(-1.0, 1.0)
    axes[1].set_ylim(-2.0, 2.0)
    axes[1].set_xlim(0.0, 20.0)
    axes[0].set_title("a title")
    axes[0].set_ylabel("y [m]")
    axes[1].set_xlabel("time [s]")
    lay_out(fig)
    _assert_inside_and_apart(fig)
