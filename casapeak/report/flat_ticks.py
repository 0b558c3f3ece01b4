"""An axis's ticks as a handful of artists instead of one ``Tick`` object per tick.

Matplotlib builds every tick as a ``Tick`` (two marks, two labels and a grid line, each a copy of
the line properties) when a figure is drawn, and again measures them for the layout; on log axes
with their eight minor ticks per decade, and in a 6x6 Bode matrix, that was most of the time a
report spent drawing. :func:`flatten_ticks` reads what the axis's locators, formatter and tick
parameters would draw, once the axes' limits and position are final, and draws the same as one
collection of grid lines, one collection of tick marks per kind (marks sized in points, like a
``Tick``'s marker) and one ``Text`` per label, placed with matplotlib's own tick-label transforms;
the axis label is put outside the labels as matplotlib would. The axis's locators are then
``NullLocator`` so that matplotlib creates no ``Tick`` at all.

:class:`DecadeFormatter` labels the decades of a log axis in plain text (``0.1``, ``1``, ``10``,
``100``, or ``10⁻²⁰`` with Unicode superscripts), which draws without parsing mathtext.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.markers import TICKDOWN, TICKLEFT, TICKRIGHT, TICKUP, MarkerStyle
from matplotlib.text import Text
from matplotlib.ticker import Formatter, NullLocator
from matplotlib.transforms import IdentityTransform, ScaledTranslation

__all__ = ["DecadeFormatter", "decade_text", "flatten_ticks", "plain_decades", "plain_label", "MAJOR_TICKS_GID",
           "MINOR_TICKS_GID", "GRID_GID", "TICK_LABEL_GID",
           "OFFSET_TEXT_GID"]

#: gids of what :func:`flatten_ticks` draws, followed by ``_x`` or ``_y``.
MAJOR_TICKS_GID = "major_ticks"
MINOR_TICKS_GID = "minor_ticks"
GRID_GID = "grid"
TICK_LABEL_GID = "tick_label"
OFFSET_TEXT_GID = "offset_text"

_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_MINUS = "\N{MINUS SIGN}"
_OFFSET_TEXT_PAD_PT = 3.0  # matplotlib's Axis.OFFSETTEXTPAD


# --- decade labels -----------------------------------------------------------------------------
def decade_text(exponent: int, plain: bool) -> str:
    """The label of ``10**exponent``: ``'0.01'`` ... ``'1000'`` when ``plain``, else ``'10⁻²⁰'``.

    Parameters
    ----------
    exponent : int
        The decade.
    plain : bool
        Write it as a decimal number (for exponents from -2 to 3) rather than as a power of ten.
    """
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
        """Take the tick positions of the axis and choose decimals or powers of ten for all of them.

        Parameters
        ----------
        locs : sequence of float
            The major tick positions (data units); those inside the view decide.
        """
        super().set_locs(locs)
        lo, hi = sorted(self.axis.get_view_interval()) if self.axis is not None else (-np.inf, np.inf)
        self._plain = plain_decades([x for x in locs if lo <= x <= hi])

    def __call__(self, x, pos=None) -> str:
        if x == 0:
            return "0"
        sign = _MINUS if x < 0 else ""
        e = np.log10(abs(x))
        k = int(round(e))
        if abs(e - k) > 1e-9:
            return sign + f"{abs(x):g}"
        return sign + decade_text(k, self._plain)


def plain_decades(values) -> bool:
    """True when every non-zero value lies between 0.01 and 1000 in magnitude (decimals read well).

    Parameters
    ----------
    values : iterable of float
        Tick positions.
    """
    return all(1e-2 * (1 - 1e-9) <= abs(x) <= 1e3 * (1 + 1e-9) for x in values if x != 0)


_MATHDEFAULT = re.compile(r"^\$\\mathdefault\{([-−+.,0-9 ]*)\}\$$")


def plain_label(text: str) -> str:
    """A tick label as plain text.

    ScalarFormatter's ``$\\mathdefault{-200}$`` (mathtext in the regular font, for
    ``axes.formatter.use_mathtext``) is written ``-200`` in that font, without parsing mathtext;
    anything else is returned as it is.

    Parameters
    ----------
    text : str
        A label from the axis's formatter.
    """
    match = _MATHDEFAULT.match(text)
    return match.group(1) if match else text


# --- what the axis would draw --------------------------------------------------------------------
@dataclass
class _AxisTicks:
    """What one axis's ticks draw: positions, labels and their style (points, colours)."""

    ax: object
    name: str                      # 'x' or 'y'
    major: np.ndarray              # positions in data units, inside the view
    labels: list[str]              # one per major position ('' where none)
    minor: np.ndarray
    offset_text: str               # a ScalarFormatter's offset or scale ('' if none)
    params: dict                   # the axis's major tick parameters, rc defaults filled in
    minor_params: dict


def _params(axis, name: str, which: str) -> dict:
    rc = matplotlib.rcParams
    given = axis.get_tick_params(which=which)
    first, second = ("bottom", "top") if name == "x" else ("left", "right")
    colour = given.get("color", rc[f"{name}tick.color"])
    label_colour = given.get("labelcolor", rc[f"{name}tick.labelcolor"])
    return {
        "size": given.get("length", rc[f"{name}tick.{which}.size"]),
        "width": given.get("width", rc[f"{name}tick.{which}.width"]),
        "pad": given.get("pad", rc[f"{name}tick.{which}.pad"]),
        "color": colour,
        "labelcolor": colour if label_colour == "inherit" else label_colour,
        "labelsize": given.get("labelsize", rc[f"{name}tick.labelsize"]),
        "direction": given.get("direction", rc[f"{name}tick.direction"]),
        "tick1": given.get(first, rc[f"{name}tick.{first}"]),
        "tick2": given.get(second, rc[f"{name}tick.{second}"]),
        "label1": given.get(f"label{first}", rc[f"{name}tick.label{first}"]),
        "label2": given.get(f"label{second}", rc[f"{name}tick.label{second}"]),
        "grid": given.get("gridOn", False),
        "grid_kw": {k.removeprefix("grid_"): v for k, v in given.items() if k.startswith("grid_")},
    }


def _in_view(axis, values: np.ndarray) -> np.ndarray:
    """Mask of ``values`` inside the axis's view, compared on the scale (as matplotlib picks ticks)."""
    if values.size == 0:
        return np.zeros(0, dtype=bool)
    scale = axis.get_transform()
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = sorted(scale.transform(np.reshape(axis.get_view_interval(), (-1, 1))).ravel())
        v = scale.transform(values.reshape(-1, 1)).ravel()
    slack = 1e-10 * (hi - lo)
    return np.isfinite(v) & (v >= lo - slack) & (v <= hi + slack)


def _read_axis(ax, name: str, axis) -> _AxisTicks:
    """Positions, labels and style of ``axis``'s ticks, from its locators, formatter and parameters."""
    major_all = np.asarray(axis.get_major_locator()(), dtype=float)
    labels_all = axis.get_major_formatter().format_ticks(list(major_all)) if major_all.size else []
    keep = _in_view(axis, major_all)
    major = major_all[keep]
    labels = [s for s, k in zip(labels_all, keep) if k]
    minor = np.asarray(axis.get_minor_locator()(), dtype=float)
    minor = minor[_in_view(axis, minor)]
    if major.size and minor.size:
        minor = minor[~np.isclose(minor[:, None], major[None, :], rtol=1e-10, atol=0).any(axis=1)]
    formatter = axis.get_major_formatter()
    offset = formatter.get_offset() if hasattr(formatter, "get_offset") else ""
    return _AxisTicks(ax, name, major, labels, minor, offset, _params(axis, name, "major"),
                      _params(axis, name, "minor"))


# --- drawing it ----------------------------------------------------------------------------------
def _mark_path(name: str, direction: str, second_side: bool):
    """The unit-long path of a tick mark (matplotlib's tick markers), pointing out of or into the axes."""
    if direction == "inout":
        style = MarkerStyle("|" if name == "x" else "_")
    else:
        out = direction == "out"
        if name == "x":
            style = MarkerStyle((TICKDOWN if out else TICKUP) if not second_side else (TICKUP if out else TICKDOWN))
        else:
            style = MarkerStyle((TICKLEFT if out else TICKRIGHT) if not second_side else
                                (TICKRIGHT if out else TICKLEFT))
    return style.get_path().transformed(style.get_transform())


def _marks(t: _AxisTicks, positions: np.ndarray, params: dict, kind: str) -> None:
    ax, name = t.ax, t.name
    zorder = (ax.xaxis if name == "x" else ax.yaxis).get_zorder()
    for side, on in ((0.0, params["tick1"]), (1.0, params["tick2"])):
        if not on or positions.size == 0:
            continue
        fixed = np.full(positions.shape, side)
        offsets = np.column_stack([positions, fixed] if name == "x" else [fixed, positions])
        transform = ax.get_xaxis_transform() if name == "x" else ax.get_yaxis_transform()
        # sizes are points squared: the unit-long path scaled by sqrt(size**2) is ``size`` points long
        marks = PathCollection([_mark_path(name, params["direction"], side == 1.0)], sizes=[params["size"] ** 2],
                               offsets=offsets, offset_transform=transform, facecolors="none",
                               edgecolors=params["color"], linewidths=params["width"], clip_on=False,
                               zorder=zorder, gid=f"{kind}_{name}")
        marks.set_transform(IdentityTransform())
        ax.add_collection(marks, autolim=False)


def _grid(t: _AxisTicks) -> None:
    if not t.params["grid"] or t.major.size == 0:
        return
    rc = matplotlib.rcParams
    ax, name = t.ax, t.name
    style = {"color": rc["grid.color"], "linestyle": rc["grid.linestyle"], "linewidth": rc["grid.linewidth"],
             "alpha": rc["grid.alpha"]}
    style.update({k: v for k, v in t.params["grid_kw"].items() if k in ("color", "linestyle", "linewidth", "alpha")})
    if name == "x":
        segments = [((x, 0.0), (x, 1.0)) for x in t.major]
        transform = ax.get_xaxis_transform(which="grid")
    else:
        segments = [((0.0, y), (1.0, y)) for y in t.major]
        transform = ax.get_yaxis_transform(which="grid")
    lines = LineCollection(segments, colors=style["color"], linestyles=style["linestyle"],
                           linewidths=style["linewidth"], alpha=style["alpha"], transform=transform,
                           zorder=(ax.xaxis if name == "x" else ax.yaxis).get_zorder(), gid=f"{GRID_GID}_{name}")
    ax.add_collection(lines, autolim=False)
    lines.set_clip_path(ax.patch)


def _pad_pt(params: dict) -> float:
    """Distance from the spine to a tick label, points (matplotlib's ``Tick`` pad for each direction)."""
    d = params["direction"]
    return params["pad"] + (params["size"] if d == "out" else params["size"] / 2 if d == "inout" else 0.0)


def _labels(t: _AxisTicks, renderer) -> float:
    """Draw the tick labels on the first side (bottom or left); return their largest extent across
    the axis (height of x labels, width of y labels), in points, 0 without labels."""
    ax, name, p = t.ax, t.name, t.params
    if not p["label1"]:
        return 0.0
    pad = _pad_pt(p)
    if name == "x":
        transform, va, ha = ax.get_xaxis_text1_transform(pad)
    else:
        transform, va, ha = ax.get_yaxis_text1_transform(pad)
    zorder = (ax.xaxis if name == "x" else ax.yaxis).get_zorder()
    extent = 0.0
    dpi = ax.figure.dpi
    for pos, text in zip(t.major, t.labels):
        text = plain_label(text)
        if not text:
            continue
        xy = (pos, 0.0) if name == "x" else (0.0, pos)
        label = Text(*xy, text, fontsize=p["labelsize"], color=p["labelcolor"], va=va, ha=ha, transform=transform,
                     clip_on=False, zorder=zorder, gid=f"{TICK_LABEL_GID}_{name}")
        ax.add_artist(label)
        box = label.get_window_extent(renderer)
        extent = max(extent, (box.height if name == "x" else box.width) * 72 / dpi)
    return extent


def _offset_text(t: _AxisTicks, label_extent_pt: float) -> None:
    """A ScalarFormatter's offset or scale (``×10⁻¹⁰``), where matplotlib puts it."""
    if not t.offset_text:
        return
    ax, p = t.ax, t.params
    fig = ax.figure
    if t.name == "y":
        transform = ax.transAxes + ScaledTranslation(0, _OFFSET_TEXT_PAD_PT / 72, fig.dpi_scale_trans)
        xy, va, ha = (0.0, 1.0), "baseline", "left"
    else:
        below = (_pad_pt(p) + label_extent_pt + _OFFSET_TEXT_PAD_PT) / 72
        transform = ax.transAxes + ScaledTranslation(0, -below, fig.dpi_scale_trans)
        xy, va, ha = (1.0, 0.0), "top", "right"
    ax.add_artist(Text(*xy, t.offset_text, fontsize=p["labelsize"], color=p["labelcolor"], va=va, ha=ha,
                       transform=transform, clip_on=False, gid=f"{OFFSET_TEXT_GID}_{t.name}"))


def _axis_label(t: _AxisTicks, label_extent_pt: float) -> None:
    """Put the axis label outside the tick labels, ``axes.labelpad`` away, as matplotlib's axis does."""
    ax = t.ax
    axis = ax.xaxis if t.name == "x" else ax.yaxis
    away = axis.labelpad + (_pad_pt(t.params) + label_extent_pt if label_extent_pt else 0.0)
    fig = ax.figure
    if t.name == "x":
        axis.set_label_coords(0.5, 0.0, transform=ax.transAxes + ScaledTranslation(0, -away / 72,
                                                                                   fig.dpi_scale_trans))
    else:
        axis.set_label_coords(0.0, 0.5, transform=ax.transAxes + ScaledTranslation(-away / 72, 0,
                                                                                  fig.dpi_scale_trans))


def flatten_ticks(axes_and_names, renderer) -> None:
    """Draw the ticks of each ``(axes, 'x' or 'y', axis)`` as a few artists and remove its ``Tick`` objects.

    Parameters
    ----------
    axes_and_names : sequence of (Axes, str, Axis)
        The axes, ``'x'`` or ``'y'``, and that axis.
    renderer : RendererAgg
        Measures the tick labels (to put the axis label outside them).

    Call it once the axes' limits and positions are final: the positions come from the axis's
    locators as they would be at drawing time. Shared axes share their locators, so every axis is
    read before any locator is replaced.
    """
    read = [_read_axis(ax, name, axis) for ax, name, axis in axes_and_names]
    for t in read:
        _grid(t)
        _marks(t, t.major, t.params, MAJOR_TICKS_GID)
        _marks(t, t.minor, t.minor_params, MINOR_TICKS_GID)
        extent = _labels(t, renderer)
        _offset_text(t, extent)
        _axis_label(t, extent)
    for ax, name, axis in axes_and_names:
        axis.set_major_locator(NullLocator())
        axis.set_minor_locator(NullLocator())
        # a ScalarFormatter given no ticks keeps its last offset: the axis would draw it a second time
        axis.offsetText.set_visible(False)
