"""A layout measured once per figure, in place of matplotlib's constrained layout.

Constrained layout runs two solver passes at every save and measures the tight bounding box of
every tick label (on log axes a ``Tick`` object per minor tick, each decade label parsed as
mathtext); for the report's figures that was most of the drawing time. Here the figure is laid
out once, when it is built:

- :func:`place_grid` sets fixed margins and gaps (``Figure.subplots_adjust``) from the measured
  extents of the titles, axis labels, tick labels and the legends outside the axes, so that
  nothing overlaps and no layout engine runs at save time;
- :func:`finish`, the last step of every figure, lays it out and then draws its ticks as a few
  artists (:mod:`casapeak.report.flat_ticks`), with the decades of log axes in plain text.

:func:`classic_drawing` switches both off (constrained layout and matplotlib's own ticks, the
drawing path before this module) for comparisons such as ``benchmarks/bench_report.py``.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.legend import Legend
from matplotlib.text import Text

from casapeak.report.flat_ticks import DecadeFormatter, flatten_ticks, plain_label

__all__ = ["classic_drawing", "is_classic", "place_grid", "finish", "LAYOUT_RC"]

_PAD_IN = 0.04          # clearance between neighbouring pieces, inches

_state = threading.local()

#: rc settings while a figure with the measured layout is built: a title at a fixed height above its
#: axes (``axes.titley`` set turns off matplotlib's search for top tick labels that the title
#: must clear, which measured every axis of the figure at every save; these figures have none).
LAYOUT_RC = {"axes.titley": 1.0}


#: ``1``: every figure drawn as in :func:`classic_drawing` (the baseline of ``benchmarks/bench_all.py``'s
#: main job).
CLASSIC_VARIABLE = "CASAPEAK_REPORT_CLASSIC"


def is_classic() -> bool:
    """True inside :func:`classic_drawing` or with ``CASAPEAK_REPORT_CLASSIC=1``: figures use
    constrained layout and matplotlib's own ticks."""
    return getattr(_state, "classic", False) or os.environ.get(CLASSIC_VARIABLE) == "1"


@contextlib.contextmanager
def classic_drawing() -> Iterator[None]:
    """Draw figures as before the measured layout: constrained layout, a ``Tick`` per minor tick,
    mathtext decade labels (slower; kept as the baseline of ``benchmarks/bench_report.py``)."""
    before = is_classic()
    _state.classic = True
    try:
        yield
    finally:
        _state.classic = before


# --- ticks --------------------------------------------------------------------------------------
def _n_major_in_view(axis) -> int:
    lo, hi = sorted(axis.get_view_interval())
    major = np.asarray(axis.get_major_locator()(), dtype=float)
    return int(np.sum((major >= lo * (1 - 1e-12)) & (major <= hi * (1 + 1e-12))))


def _flat_axes(fig: Figure) -> tuple[list, list]:
    """``(axes, 'x' or 'y', axis)`` of every axis whose ticks :func:`flatten_ticks` draws, and those of
    them that are log or symlog. A log axis with fewer than two decades in view keeps matplotlib's
    ticks (there matplotlib labels minor ticks too)."""
    flat, log = [], []
    for ax in fig.axes:
        if not ax.axison:
            continue
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if not axis.get_visible():
                continue
            if axis.get_scale() in ("log", "symlog"):
                if _n_major_in_view(axis) < 2:
                    continue
                log.append((ax, name, axis))
            flat.append((ax, name, axis))
    return flat, log


def finish(fig: Figure, grid: Sequence[Sequence] | None = None, *, legend_below: Legend | None = None,
           suptitle: Text | None = None) -> None:
    """The last step of building a figure: decade labels in plain text, the layout, the ticks.

    Parameters
    ----------
    fig : Figure
        The figure, its limits final.
    grid : 2-D sequence of Axes, optional
        The figure's grid of subplots, laid out by :func:`place_grid`; None when the figure placed
        its axes itself.
    legend_below, suptitle : Legend, Text, optional
        As for :func:`place_grid`.

    Log axes get a :class:`~casapeak.report.flat_ticks.DecadeFormatter` first (the labels
    measured for the margins are the ones drawn); then the layout; then every axis's ticks are
    drawn as a few artists (:func:`~casapeak.report.flat_ticks.flatten_ticks`). Does nothing
    under :func:`classic_drawing`.
    """
    if is_classic():
        return
    flat, log = _flat_axes(fig)
    for _, _, axis in log:
        axis.set_major_formatter(DecadeFormatter())
    if grid is not None:
        place_grid(fig, grid, legend_below=legend_below, suptitle=suptitle)
    for ax in fig.axes:
        ax.apply_aspect()  # an equal-aspect axes takes its final box now: the ticks are read from it
    flatten_ticks(flat, _renderer(fig))


# --- layout ------------------------------------------------------------------------------------
def _renderer(fig: Figure):
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    return canvas.get_renderer()


def _extent_in(artist, renderer, dpi: float) -> tuple[float, float]:
    if artist is None or not artist.get_visible():
        return 0.0, 0.0
    if isinstance(artist, Text) and not artist.get_text().strip():
        return 0.0, 0.0
    box = artist.get_window_extent(renderer)
    return box.width / dpi, box.height / dpi


def _tick_labels_in(ax, axis, name: str, renderer, dpi: float) -> tuple[float, float, float, float]:
    """Extent of ``axis``'s major tick labels, inches: the widest and tallest label, and how far the
    first and last reach past the ends of the axis (labels are centred on their ticks); zeros
    when the labels are hidden."""
    params = axis.get_tick_params(which="major")
    shown = params.get("labelbottom", True) if name == "x" else params.get("labelleft", True)
    if not shown:
        return 0.0, 0.0, 0.0, 0.0
    lo, hi = sorted(axis.get_view_interval())
    locs = [x for x in axis.get_major_locator()() if lo - 1e-12 * abs(lo) <= x <= hi + 1e-12 * abs(hi)]
    if not locs:
        return 0.0, 0.0, 0.0, 0.0
    size = params.get("labelsize", matplotlib.rcParams[f"{name}tick.labelsize"])
    prop = FontProperties(size=size)
    scale = axis.get_transform()
    t_lo, t_hi, *t_locs = scale.transform(np.reshape([lo, hi, *locs], (-1, 1))).ravel()
    box = ax.get_position()
    length_in = box.width * ax.figure.get_figwidth() if name == "x" else box.height * ax.figure.get_figheight()
    w = h = before = after = 0.0
    for text, t in zip(axis.get_major_formatter().format_ticks(locs), t_locs):
        text = plain_label(text)  # as flatten_ticks draws it
        if not text:
            continue
        tw, th, _ = renderer.get_text_width_height_descent(text, prop, ismath="$" in text)
        tw, th = 1.05 * tw / dpi, 1.05 * th / dpi
        w, h = max(w, tw), max(h, th)
        along = (tw if name == "x" else th) / 2
        at_in = (t - t_lo) / (t_hi - t_lo) * length_in if t_hi != t_lo else 0.0
        before, after = max(before, along - at_in), max(after, along - (length_in - at_in))
    return w, h, before, after


def _tick_room_in(name: str) -> float:
    """Tick length plus tick-label pad, inches."""
    rc = matplotlib.rcParams
    return (max(rc[f"{name}tick.major.size"], 0) + rc[f"{name}tick.major.pad"]) / 72


def _tick_length_in(name: str) -> float:
    """How far the major tick marks reach out of the axes, inches (0 for ticks drawn inward)."""
    rc = matplotlib.rcParams
    reach = {"out": 1.0, "inout": 0.5}.get(rc[f"{name}tick.direction"], 0.0)
    return reach * max(rc[f"{name}tick.major.size"], 0) / 72


def _axes_needs(ax, renderer, dpi: float) -> dict[str, float]:
    """Room (inches) the axes needs outside its box on each side for its labels, title and own legends."""
    label_pad = matplotlib.rcParams["axes.labelpad"] / 72
    xw, xh, x_before, x_after = _tick_labels_in(ax, ax.xaxis, "x", renderer, dpi)
    yw, yh, y_before, y_after = _tick_labels_in(ax, ax.yaxis, "y", renderer, dpi)
    _, xlabel_h = _extent_in(ax.xaxis.label, renderer, dpi)
    ylabel_w, _ = _extent_in(ax.yaxis.label, renderer, dpi)
    _, title_h = _extent_in(ax.title, renderer, dpi)
    title_pad = matplotlib.rcParams["axes.titlepad"] / 72
    right = 0.0
    legend = ax.get_legend()
    if legend is not None:
        lw, _ = _extent_in(legend, renderer, dpi)
        # anchored at x = 1.01 of the axes width, plus its border pad
        right = lw + 0.02 * ax.get_position().width * ax.figure.get_figwidth() + _PAD_IN if lw else 0.0
    # without tick labels the tick marks still reach out of the axes
    y_ticks = yw + _tick_room_in("y") if yw else _tick_length_in("y")
    x_ticks = xh + _tick_room_in("x") if xh else _tick_length_in("x")
    # a tick label centred on a tick near an end of the axis reaches past it
    return {"left": max(y_ticks + (ylabel_w + label_pad if ylabel_w else 0.0), x_before),
            "bottom": max(x_ticks + (xlabel_h + label_pad if xlabel_h else 0.0), y_before),
            "top": max(title_h + title_pad if title_h else 0.0, y_after),
            "right": max(right, x_after)}


def place_grid(fig: Figure, axes: Sequence[Sequence], *, legend_below: Legend | None = None,
               suptitle: Text | None = None) -> None:
    """Margins and gaps of a grid of subplots measured once, in place of a layout engine.

    Parameters
    ----------
    fig : Figure
        The figure, whose axes were made by one ``fig.subplots`` call (one grid).
    axes : 2-D sequence of Axes
        The grid, rows by columns.
    legend_below : Legend, optional
        A figure legend at the bottom centre (``loc='outside lower center'``); room is made for it
        under the lowest row's labels.
    suptitle : Text, optional
        The figure title; room is made for it above the top row.

    Every side's room is the largest need of the axes on that side (tick labels, axis label,
    title, legends anchored outside an axes on its right); the gaps between rows and columns are
    the neighbours' needs added. Under :func:`classic_drawing` nothing is changed (the figure
    keeps its constrained layout).
    """
    if is_classic():
        return
    grid = [list(row) for row in axes]
    n_rows, n_cols = len(grid), len(grid[0])
    W, H = fig.get_size_inches()
    dpi = fig.dpi
    renderer = _renderer(fig)
    need = [[_axes_needs(ax, renderer, dpi) for ax in row] for row in grid]
    left = [max(need[r][c]["left"] for r in range(n_rows)) for c in range(n_cols)]
    right = [max(need[r][c]["right"] for r in range(n_rows)) for c in range(n_cols)]
    top = [max(need[r][c]["top"] for c in range(n_cols)) for r in range(n_rows)]
    bottom = [max(need[r][c]["bottom"] for c in range(n_cols)) for r in range(n_rows)]
    _, legend_h = _extent_in(legend_below, renderer, dpi)
    _, suptitle_h = _extent_in(suptitle, renderer, dpi)
    margin_l = left[0] + _PAD_IN
    margin_r = right[-1] + _PAD_IN
    margin_t = top[0] + _PAD_IN + (suptitle_h + (1 - suptitle.get_position()[1]) * H if suptitle_h else 0.0)
    # a figure legend sits borderaxespad (font-size units) above the figure's bottom edge
    legend_room = (legend_h + (legend_below.borderaxespad * legend_below.prop.get_size_in_points()) / 72 + _PAD_IN
                   if legend_h else 0.0)
    margin_b = bottom[-1] + _PAD_IN + legend_room
    # a gap is padded on both sides, as constrained layout pads every axes
    gap_w = max([right[c - 1] + left[c] + 2 * _PAD_IN for c in range(1, n_cols)], default=0.0)
    gap_h = max([bottom[r - 1] + top[r] + 2 * _PAD_IN for r in range(1, n_rows)], default=0.0)
    axes_w = (W - margin_l - margin_r - (n_cols - 1) * gap_w) / n_cols
    axes_h = (H - margin_t - margin_b - (n_rows - 1) * gap_h) / n_rows
    if axes_w <= 0.2 or axes_h <= 0.2:
        return  # too little room for fixed margins: leave matplotlib's defaults rather than negative sizes
    fig.subplots_adjust(left=margin_l / W, right=1 - margin_r / W, bottom=margin_b / H, top=1 - margin_t / H,
                        wspace=gap_w / axes_w, hspace=gap_h / axes_h)
