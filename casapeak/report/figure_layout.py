"""Cheap figure furniture: one measured layout per figure, log-axis ticks without thousands of Tick objects.

Matplotlib's constrained layout runs two solver passes at every save and measures the tight
bounding box of every tick label; on log axes each minor tick is a ``Tick`` object (two lines,
two texts and a grid line, each a deep copy of the line properties) and each decade label is
parsed as mathtext. For the report's figures that was most of the drawing time. This module
replaces them with what the figures need, computed once when the figure is built:

- :func:`place_grid` sets fixed margins and gaps (``Figure.subplots_adjust``) from the measured
  extents of the titles, axis labels, tick labels and the legends outside the axes, so that
  nothing overlaps and no layout engine runs at save time;
- :func:`cheap_log_ticks` keeps matplotlib's own minor tick positions on log and symlog axes but
  draws them as one collection of tick marks per axis (same length, width and colour as a minor
  ``Tick``), and labels the decades with plain text (``0.1``, ``1``, ``10``, ``100`` or
  ``10⁻²⁰`` with Unicode superscripts) instead of mathtext.

:func:`classic_drawing` switches both off (constrained layout and matplotlib's own ticks, the
drawing path before this module) for comparisons such as ``benchmarks/bench_report.py``.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.legend import Legend
from matplotlib.markers import TICKDOWN, TICKLEFT, TICKRIGHT, TICKUP, MarkerStyle
from matplotlib.text import Text
from matplotlib.ticker import Formatter, NullLocator
from matplotlib.transforms import IdentityTransform

__all__ = ["classic_drawing", "is_classic", "place_grid", "cheap_log_ticks", "finish", "DecadeFormatter", "decade_text",
           "MINOR_TICKS_GID", "LAYOUT_RC"]

#: gid prefix of the minor tick marks drawn by :func:`cheap_log_ticks` (``minor_ticks_x``, ``minor_ticks_y``).
MINOR_TICKS_GID = "minor_ticks"

_PAD_IN = 0.04          # clearance between neighbouring pieces, inches
_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_MINUS = "\N{MINUS SIGN}"

_state = threading.local()

#: rc settings while a figure with the measured layout is built: a title at a fixed height above its
#: axes (``axes.titley`` set turns off matplotlib's search for top tick labels that the title
#: must clear, which measured every axis of the figure at every save; these figures have none).
LAYOUT_RC = {"axes.titley": 1.0}


def is_classic() -> bool:
    """True inside :func:`classic_drawing`: figures use constrained layout and matplotlib's own ticks."""
    return getattr(_state, "classic", False)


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


# --- decade labels -----------------------------------------------------------------------------
def decade_text(exponent: int, plain: bool) -> str:
    """The label of ``10**exponent``: ``'0.01'`` ... ``'1000'`` when ``plain``, else ``'10⁻²⁰'``."""
    if plain:
        return f"{10.0 ** exponent:g}"
    return "10" + str(int(exponent)).translate(_SUPERSCRIPT)


class DecadeFormatter(Formatter):
    """Plain-text labels of the decades of a log or symlog axis (no mathtext).

    The decades of one axis are written alike: as decimals (``0.01`` to ``1000``) when every
    labelled decade lies in that range, else all as ``10`` with a Unicode-superscript exponent.
    Zero (symlog) is ``0``, negative values carry a minus sign. A tick that is not a power of ten
    is written with ``%g``.
    """

    def __init__(self) -> None:
        super().__init__()
        self._plain = True

    def set_locs(self, locs) -> None:
        super().set_locs(locs)
        lo, hi = self.axis.get_view_interval() if self.axis is not None else (-np.inf, np.inf)
        lo, hi = min(lo, hi), max(lo, hi)
        shown = [abs(x) for x in locs if x != 0 and lo <= x <= hi]
        self._plain = all(1e-2 * (1 - 1e-9) <= x <= 1e3 * (1 + 1e-9) for x in shown)

    def __call__(self, x, pos=None) -> str:
        if x == 0:
            return "0"
        sign = _MINUS if x < 0 else ""
        e = np.log10(abs(x))
        k = int(round(e))
        if abs(e - k) > 1e-9:
            return sign + f"{abs(x):g}"
        return sign + decade_text(k, self._plain)


# --- minor ticks -------------------------------------------------------------------------------
def _minor_positions(axis) -> np.ndarray:
    """The minor tick positions matplotlib would draw on ``axis`` now (inside the view, not on a major)."""
    lo, hi = sorted(axis.get_view_interval())
    minor = np.asarray(axis.get_minor_locator()(), dtype=float)
    major = np.asarray(axis.get_major_locator()(), dtype=float)
    inside = (minor >= lo * (1 - 1e-12) if lo > 0 else minor >= lo) & (minor <= hi * (1 + 1e-12) if hi > 0
                                                                      else minor <= hi)
    minor = minor[inside]
    if major.size:
        on_major = np.isclose(minor[:, None], major[None, :], rtol=1e-10, atol=0).any(axis=1)
        minor = minor[~on_major]
    return minor


def _n_major_in_view(axis) -> int:
    lo, hi = sorted(axis.get_view_interval())
    major = np.asarray(axis.get_major_locator()(), dtype=float)
    return int(np.sum((major >= lo * (1 - 1e-12)) & (major <= hi * (1 + 1e-12))))


def _tick_marks(ax, name: str, positions: np.ndarray) -> PathCollection:
    """One collection of minor tick marks along ``ax``'s ``name`` ('x' or 'y') axis, sized in points."""
    rc = matplotlib.rcParams
    size, width = rc[f"{name}tick.minor.size"], rc[f"{name}tick.minor.width"]
    inward = rc[f"{name}tick.direction"] == "in"
    if name == "x":
        marker = TICKUP if inward else TICKDOWN
        offsets = np.column_stack([positions, np.zeros_like(positions)])
        transform = ax.get_xaxis_transform()
    else:
        marker = TICKRIGHT if inward else TICKLEFT
        offsets = np.column_stack([np.zeros_like(positions), positions])
        transform = ax.get_yaxis_transform()
    style = MarkerStyle(marker)
    path = style.get_path().transformed(style.get_transform())
    # sizes are points squared: a unit-long mark path scaled by sqrt(size**2) is ``size`` points long
    marks = PathCollection([path], sizes=[size ** 2], offsets=offsets, offset_transform=transform,
                           facecolors="none", edgecolors=rc[f"{name}tick.color"], linewidths=width,
                           clip_on=False, zorder=2.5, gid=f"{MINOR_TICKS_GID}_{name}")
    marks.set_transform(IdentityTransform())
    ax.add_collection(marks, autolim=False)
    return marks


def _log_axes(fig: Figure) -> list:
    """``(axes, 'x' or 'y', axis)`` of every log or symlog axis of ``fig`` with two labelled decades in view."""
    out = []
    for ax in fig.axes:
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if axis.get_scale() in ("log", "symlog") and _n_major_in_view(axis) >= 2:
                out.append((ax, name, axis))
    return out


def cheap_log_ticks(fig: Figure, log_axes: list | None = None) -> None:
    """On every log or symlog axis of ``fig``: minor ticks as one collection of marks, decades as plain text.

    Call it once the axes' limits and positions are final (the minor positions depend on both).
    An axis with fewer than two labelled decades in view keeps matplotlib's ticks (there the
    minor ticks carry labels).
    """
    if is_classic():
        return
    todo = _log_axes(fig) if log_axes is None else log_axes
    # shared axes share their locators: read every position before replacing any locator
    found = [(ax, name, axis, _minor_positions(axis)) for ax, name, axis in todo]
    for ax, name, axis, positions in found:
        if positions.size:
            _tick_marks(ax, name, positions)
    for ax, name, axis, positions in found:
        axis.set_minor_locator(NullLocator())
        axis.set_major_formatter(DecadeFormatter())


def finish(fig: Figure, grid: Sequence[Sequence] | None = None, *, legend_below: Legend | None = None,
           suptitle: Text | None = None) -> None:
    """Lay out ``grid`` with :func:`place_grid` (unless None: the figure placed its axes itself) and
    give its log axes :func:`cheap_log_ticks`; the last step of building a figure."""
    if is_classic():
        return
    log_axes = _log_axes(fig)
    for _, _, axis in log_axes:
        axis.set_major_formatter(DecadeFormatter())  # the labels measured for the margins are the ones drawn
    if grid is not None:
        place_grid(fig, grid, legend_below=legend_below, suptitle=suptitle)
    cheap_log_ticks(fig, log_axes)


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


def _tick_label_extent_in(axis, name: str, renderer, dpi: float) -> tuple[float, float]:
    """Width and height (inches) of the widest and tallest major tick label of ``axis``, 0 if hidden."""
    params = axis.get_tick_params(which="major")
    shown = params.get("labelbottom", True) if name == "x" else params.get("labelleft", True)
    if not shown:
        return 0.0, 0.0
    lo, hi = sorted(axis.get_view_interval())
    locs = [x for x in axis.get_major_locator()() if lo - 1e-12 * abs(lo) <= x <= hi + 1e-12 * abs(hi)]
    if not locs:
        return 0.0, 0.0
    size = params.get("labelsize", matplotlib.rcParams[f"{name}tick.labelsize"])
    prop = FontProperties(size=size)
    w = h = 0.0
    for text in axis.get_major_formatter().format_ticks(locs):
        if not text:
            continue
        tw, th, _ = renderer.get_text_width_height_descent(text, prop, ismath="$" in text)
        w, h = max(w, tw), max(h, th)
    return w / dpi * 1.05, h / dpi * 1.05


def _tick_room_in(name: str) -> float:
    """Tick length plus tick-label pad, inches."""
    rc = matplotlib.rcParams
    return (max(rc[f"{name}tick.major.size"], 0) + rc[f"{name}tick.major.pad"]) / 72


def _axes_needs(ax, renderer, dpi: float) -> dict[str, float]:
    """Room (inches) the axes needs outside its box on each side for its labels, title and own legends."""
    label_pad = matplotlib.rcParams["axes.labelpad"] / 72
    xw, xh = _tick_label_extent_in(ax.xaxis, "x", renderer, dpi)
    yw, yh = _tick_label_extent_in(ax.yaxis, "y", renderer, dpi)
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
    return {"left": (yw + _tick_room_in("y") if yw else 0.0) + (ylabel_w + label_pad if ylabel_w else 0.0),
            "bottom": (xh + _tick_room_in("x") if xh else 0.0) + (xlabel_h + label_pad if xlabel_h else 0.0),
            "top": title_h + title_pad if title_h else 0.0,
            "right": right}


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
    gap_w = max([right[c - 1] + left[c] + _PAD_IN for c in range(1, n_cols)], default=0.0)
    gap_h = max([bottom[r - 1] + top[r] + _PAD_IN for r in range(1, n_rows)], default=0.0)
    axes_w = (W - margin_l - margin_r - (n_cols - 1) * gap_w) / n_cols
    axes_h = (H - margin_t - margin_b - (n_rows - 1) * gap_h) / n_rows
    if axes_w <= 0.2 or axes_h <= 0.2:
        return  # too little room for fixed margins: leave matplotlib's defaults rather than negative sizes
    fig.subplots_adjust(left=margin_l / W, right=1 - margin_r / W, bottom=margin_b / H, top=1 - margin_t / H,
                        wspace=gap_w / axes_w, hspace=gap_h / axes_h)
