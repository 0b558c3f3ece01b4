"""Paper-quality figures of a peak-filter design (paper Figs. 5-10 and the solver diagnostics).

Each ``draw_*`` function takes plain numpy arrays (or a :class:`casapeak.frd.FRD`), draws on its
own :class:`matplotlib.figure.Figure` (no pyplot, so no global figure state and no GUI backend)
and returns a :class:`Plotted`: the figure and the data it plots, every line tagged with a
``gid`` so that what was drawn can be read back. Saving is separate: :func:`save_png` renders
with Agg and writes atomically (:mod:`casapeak.atomic`). The functions without the ``draw_``
prefix do both in one call (``path`` first) and return the path. The pixel size of every PNG
is ``figsize_in * dpi`` exactly (no ``bbox_inches='tight'``), so a report can lay figures out
predictably.

Conventions: frequencies passed to these functions are in Hz (``freq_hz``),
times in s (``t_s``); complex loop responses are dimensionless; errors are in SI units and
scaled to a readable SI prefix on the axis (``4.65e-6 m`` is shown as ``4.65 µm``).
Sizes and fonts are chosen for the report's column: no figure is wider than
:data:`MAX_WIDTH_IN` (shown at 96 px per inch, its drawn size; the Bode matrix only up to its
default of 6 columns) and no text is smaller than :data:`MIN_TEXT_PT`; legends are placed outside the axes, so they never hide data.
"""

from __future__ import annotations

import inspect
import io
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.lines
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, PathPatch
from matplotlib.path import Path as MplPath
from matplotlib.text import Text
from matplotlib.ticker import Formatter, NullLocator

from casapeak.atomic import atomic_write_bytes
from casapeak.docstrings import shared_parameters
from casapeak.exceptions import DataError, DimensionError
from casapeak.report.numbers import decade_labels, number

__all__ = [
    "Plotted",
    "draw_controller_bode",
    "save_png",
    "draw_nyquist_margins",
    "draw_sensitivity_vs_weight",
    "draw_error_time",
    "draw_error_spectrum",
    "draw_bode_matrix",
    "draw_alpha_profile",
    "draw_cccp_history",
    "draw_margin_map",
    "draw_filter_bode",
    "filter_bode",
    "MAX_WIDTH_IN",
    "MIN_TEXT_PT",
    "nyquist_margins",
    "sensitivity_vs_weight",
    "error_time",
    "error_spectrum",
    "bode_matrix",
    "alpha_profile",
    "cccp_history",
    "margin_map",
    "si_scale",
    "near_optimal_range",
    "rebuild_bracket",
    "margin_circle_distance",
    "worst_index",
    "DEFAULT_DPI",
    "draw_on_axes",
]

#: Resolution of every PNG unless the caller asks otherwise: twice the 96 px per inch at which the
#: report shows a figure, so it stays sharp on a high-density screen and when opened alone.
DEFAULT_DPI = 192

#: Widest figure, in inches: the report's text column (960 CSS px) at 96 px per inch, so that a
#: figure is shown at its drawn size and its text at its point size (7 pt is 9.3 px).
MAX_WIDTH_IN = 10.0

#: Smallest font used in any figure, in points.
MIN_TEXT_PT = 7.0

# Okabe-Ito colour-blind-safe palette; "before" is grey and dashed, "after" curves are coloured.
_BEFORE = "#555555"
_AFTER = ("#D55E00", "#0072B2", "#009E73", "#CC79A7", "#E69F00", "#56B4E9")
_MARGIN = "#000000"

# Local rc settings (applied with rc_context while a figure is built and saved, then restored:
# nothing leaks into the caller's matplotlib state).
_RC = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.5,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.5,
    "ytick.labelsize": 8.5,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.4,
    "savefig.facecolor": "white",
    "figure.facecolor": "white",
    # tick labels in plain text: with mathtext every label of every axis is parsed at each draw
    "axes.formatter.use_mathtext": False,
    # minor ticks cost a Tick object each at every draw (eight a decade on a log axis) and carry
    # no label: off on linear axes here, on log axes by _finish
    "xtick.minor.visible": False,
    "ytick.minor.visible": False,
    # a title at a fixed height above its axes: left unset, matplotlib searches every axes of the
    # figure for top tick labels the title must clear, at every draw (these figures have none)
    "axes.titley": 1.0,
}



# Parameter texts shared by the draw_* functions' docstrings (casapeak.docstrings), written once.
_AXIS_NAME = """\
axis_name : str
    Name of the stage axis (``'x'``, ``'theta_z'``, ...), shown in the title, labels and legend,
    as the subscript of the plotted quantity (``'x'`` gives ``L_x``, ``S_x``, ``e_x``); Greek
    names become symbols, characters other than letters, digits and ``_`` are dropped."""
_TITLE = """\
title : str, optional
    Title of the figure; None (default) gives one that says what is drawn."""
_FIGSIZE_IN = """\
figsize_in : (float, float)
    Width and height of the figure in inches; at most :data:`MAX_WIDTH_IN` wide and
    ``4 * MAX_WIDTH_IN`` tall (DataError otherwise)."""
_TITLE_AND_SIZE = _TITLE + "\n" + _FIGSIZE_IN
_AXIS_TITLE_AND_SIZE = _AXIS_NAME + "\n" + _TITLE_AND_SIZE


_PNG_PATH = """\
path : str or os.PathLike
    The PNG file to write; its name must end in ``.png``. It is written atomically: a reader
    sees the old file or the whole new one."""
_PNG_DPI = """\
dpi : float
    Resolution in pixels per inch, 50 to 600 (default :data:`DEFAULT_DPI`); the PNG is
    ``figure size [in] * dpi`` pixels."""


_SI_PREFIXES = ((1e0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"), (1e-12, "p"), (1e-15, "f"))


# --- input checks ----------------------------------------------------------------------------
def _png_path(path: str | os.PathLike) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise DataError(f"figure path must end in .png; got {str(p)!r}")
    return p


def _check_dpi(dpi: Any) -> float:
    try:
        d = float(dpi)
    except (TypeError, ValueError) as err:
        raise DataError(f"dpi must be a number between 50 and 600; got {dpi!r}") from err
    if not 50 <= d <= 600:
        raise DataError(f"dpi must be between 50 and 600; got {d:g}")
    return d


def _vector(x: Any, name: str, *, complex_ok: bool = False, n: int | None = None,
            allow_nan: bool = False, allow_nonfinite: bool = False) -> np.ndarray:
    """A finite 1-D array named ``name`` (length ``n`` if given); complex only where allowed."""
    try:
        a = np.asarray(x)
    except Exception as err:  # noqa: BLE001 - anything numpy cannot turn into an array
        raise DataError(f"{name} must be a 1-D numeric array; got {type(x).__name__}") from err
    if a.dtype.kind == "c":
        if not complex_ok:
            raise DataError(f"{name} must be real; got a complex array")
        a = a.astype(complex)
    elif a.dtype.kind in "biuf":
        a = a.astype(float)
    else:
        raise DataError(f"{name} must be a 1-D numeric array; got dtype {a.dtype}")
    if a.ndim != 1 or a.size == 0:
        raise DimensionError(f"{name} must be a non-empty 1-D array; got shape {a.shape}")
    if n is not None and a.size != n:
        raise DimensionError(f"{name} must have {n} points (one per grid point); got {a.size}")
    if allow_nonfinite:
        return a
    bad = ~np.isfinite(a)
    if allow_nan:
        bad = bad & ~np.isnan(a)  # NaN means "no value here"; inf is still an error
    if bad.any():
        k = int(np.argmax(bad))
        raise DataError(f"{name} has {int(bad.sum())} non-finite values (first at index {k}); expected finite numbers")
    return a


def _freq(freq_hz: Any, name: str = "freq_hz") -> np.ndarray:
    f = _vector(freq_hz, name)
    if np.any(f < 0):
        raise DataError(f"{name} must be non-negative (Hz); smallest value is {f.min():g}")
    if np.any(np.diff(f) <= 0):
        k = int(np.argmax(np.diff(f) <= 0))
        raise DataError(f"{name} must be strictly increasing; {name}[{k}] = {f[k]:g} is followed by "
                        f"{f[k + 1]:g} Hz")
    if not np.any(f > 0):
        raise DataError(f"{name} needs at least one positive frequency for a log axis")
    return f


def _magnitude(x: Any, name: str, n: int, allow_nan: bool = False) -> np.ndarray:
    """|x| for a complex response or a magnitude array (which must then be non-negative)."""
    a = _vector(x, name, complex_ok=True, n=n, allow_nan=allow_nan)
    if a.dtype.kind == "c":
        return np.abs(a)
    if np.any(a[np.isfinite(a)] < 0):
        raise DataError(f"{name}: a magnitude must be non-negative; smallest value is {np.nanmin(a):g}")
    return a


def _finite_or_nan(a: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(a), a, np.nan)


def _db(H: np.ndarray) -> np.ndarray:
    """``20 log10 |H|`` in dB; NaN (not drawn) where ``H`` is zero (-inf dB) or not finite, without warnings."""
    a = np.abs(H)
    ok = np.isfinite(a) & (a > 0)
    db = np.full(a.shape, np.nan)
    db[ok] = 20 * np.log10(a[ok])
    return db


def _label_dict(x: Any, name: str) -> dict[str, Any]:
    if not isinstance(x, Mapping) or len(x) == 0:
        raise DataError(f"{name} must be a non-empty dict label -> array; got {type(x).__name__}")
    return {str(k): v for k, v in x.items()}


# --- helpers ---------------------------------------------------------------------------------
_PREFIX_VALUES = {"k": 1e3, "c": 1e-2, "m": 1e-3, "µ": 1e-6, "u": 1e-6, "n": 1e-9, "p": 1e-12, "f": 1e-15}


def _split_prefixed(unit: str) -> tuple[float, str]:
    """``'mm'`` -> ``(1e-3, 'm')``, ``'µrad'`` -> ``(1e-6, 'rad')``; any other unit -> ``(1.0, unit)``."""
    for base in ("rad", "m"):
        if len(unit) == len(base) + 1 and unit.endswith(base) and unit[0] in _PREFIX_VALUES:
            return _PREFIX_VALUES[unit[0]], base
    return 1.0, unit


def si_scale(max_abs: float, unit: str) -> tuple[float, str]:
    """The SI prefix that shows ``max_abs`` (in ``unit``) as a number from 1 to 1000.

    E.g. ``si_scale(4.65e-6, 'm') == (1e6, 'µm')``. Prefixes from ``''`` down to femto (smaller
    values get femto too); values of 1 or more keep the base unit; zero, a negative or a
    non-finite value, or an empty unit, keeps the unit as given (factor 1). A prefixed length or
    angle (``'mm'``, ``'µrad'``) is re-prefixed from its base unit: ``si_scale(4.47e-5, 'mm')`` is
    ``(1e6, 'nm')`` up to rounding; any other unit is taken as a base unit
    (``si_scale(1e-6, 'mN') == (1e6, 'µmN')``), so pass the SI unit itself.

    Parameters
    ----------
    max_abs : float
        The largest absolute value to be shown, in ``unit``.
    unit : str
        Its unit: an SI unit such as ``'m'``, ``'rad'``, or a prefixed length or angle
        (``'mm'``, ``'µrad'``, ``'urad'``).

    Returns
    -------
    factor : float
        Multiply values in ``unit`` by it to express them in ``scaled_unit``.
    scaled_unit : str
        The prefixed unit, e.g. ``'µm'``.
    """
    if not unit or not np.isfinite(max_abs) or max_abs <= 0:
        return 1.0, unit
    prefixed, base = _split_prefixed(unit)
    if prefixed != 1.0:
        # an output declared in mm (or mrad): re-prefix from the base unit, never "nmm"
        factor, shown = si_scale(max_abs * prefixed, base)
        return factor * prefixed, shown
    for scale, prefix in _SI_PREFIXES:
        # a tiny relative slack so that 1e-6 m is "1 µm", not "1000 nm"
        if max_abs >= scale * (1 - 1e-9):
            return 1.0 / scale, prefix + unit
    scale, prefix = _SI_PREFIXES[-1]
    return 1.0 / scale, prefix + unit


_GREEK = ("alpha", "beta", "gamma", "delta", "theta", "phi", "psi", "omega")


def _math_sub(symbol: str, axis_name: Any) -> str:
    """Mathtext for ``symbol`` with the axis name as subscript: ``('e', 'theta_z') -> e_{\\theta_z}``.

    Axis names are user text: anything but letters, digits and ``_`` is dropped so that mathtext
    cannot fail to parse (a stray ``$`` or ``^`` would raise at draw time); Greek names become
    symbols.
    """
    name = re.sub(r"[^A-Za-z0-9_]", "", str(axis_name)) or "?"
    head, _, tail = name.partition("_")
    if head.lower() in _GREEK:
        head = "\\" + head.lower()
    tex = head + (f"_{{{tail.replace('_', '')}}}" if tail else "")
    return f"{symbol}_{{{tex}}}" if symbol else tex


@dataclass
class Plotted:
    """A drawn figure and the data it plots.

    Every drawn line, band and marker carries a ``gid`` (e.g. ``"L_after"``, ``"inv_W_S"``), so
    that tests and callers can read back what was drawn with :meth:`artists`.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure, not yet rendered to a file (see :func:`save_png`).
    data : dict
        The arrays the figure shows, by name (e.g. ``"freq_hz"``, ``"L_after"``), in the units of
        the drawing function's parameters.
    """

    figure: Figure
    data: dict = field(default_factory=dict)

    def artists(self, gid: str) -> list:
        """Every artist of the figure whose ``gid`` is ``gid`` (in drawing order).

        Parameters
        ----------
        gid : str
            The group id the drawing function gave the artists (listed in its docstring).

        Returns
        -------
        list of matplotlib.artist.Artist
            Empty when none has it.
        """
        return self.figure.findobj(lambda a: a.get_gid() == gid)

    def line_xy(self, gid: str, panel: int = 0) -> np.ndarray:
        """``(n, 2)`` data of the ``panel``-th line with this ``gid``.

        Parameters
        ----------
        gid : str
            The group id of the line.
        panel : int
            Which of the lines with this ``gid``, in drawing order (0, the default, is the first;
            the Nyquist figure draws each curve once per panel).

        Returns
        -------
        ndarray, shape (n, 2)
            The line's x and y, in the units drawn on the axes.

        Raises
        ------
        DataError
            When there are not ``panel + 1`` lines with this ``gid``.
        """
        lines = [a for a in self.artists(gid) if hasattr(a, "get_xydata")]
        if len(lines) <= panel:
            raise DataError(f"the figure has {len(lines)} lines with gid {gid!r}; asked for number {panel}")
        return np.asarray(lines[panel].get_xydata(), dtype=float)

    @property
    def size_in(self) -> tuple[float, float]:
        """Figure width and height in inches."""
        w, h = self.figure.get_size_inches()
        return float(w), float(h)

    def smallest_text_pt(self, draw: bool = True) -> float:
        """Font size of the smallest visible, non-empty text of the figure, in points.

        Parameters
        ----------
        draw : bool
            Draw the figure with Agg first (default). Tick labels get their text only when the
            figure is drawn; pass False only when it was just rendered (e.g. by :func:`save_png`).

        Returns
        -------
        float
            The size in points; NaN when the figure has no visible text.
        """
        if draw:
            FigureCanvasAgg(self.figure).draw()
        sizes = [t.get_fontsize() for t in self.figure.findobj(Text) if t.get_visible() and t.get_text().strip()]
        return float(min(sizes)) if sizes else float("nan")


@shared_parameters(path=_PNG_PATH, dpi=_PNG_DPI)
def save_png(plotted: Plotted, path: str | os.PathLike, dpi: float = DEFAULT_DPI) -> Path:
    """Render ``plotted`` with Agg at ``dpi`` and write the PNG atomically; return the path.

    The PNG is ``figure size [in] * dpi`` pixels exactly (no tight bounding box).

    Parameters
    ----------
    plotted : Plotted
        The figure to render (a ``draw_*`` function's result).
    {{path}}
    {{dpi}}

    Returns
    -------
    pathlib.Path
        The file written (its folder is made if missing).

    Raises
    ------
    DataError
        When ``path`` does not end in ``.png`` or ``dpi`` is not a number from 50 to 600.
    ResultsError
        When the file cannot be written.
    """
    out = _png_path(path)
    d = _check_dpi(dpi)
    buffer = io.BytesIO()
    with matplotlib.rc_context(_RC):
        # zlib level 1: a third of the time of the default level 6, files about 10 % larger
        plotted.figure.savefig(buffer, format="png", dpi=d, pil_kwargs={"compress_level": 1})
    data = buffer.getvalue()
    return atomic_write_bytes(out, data)


def _new_figure(figsize_in: tuple[float, float]) -> Figure:
    w, h = (float(x) for x in figsize_in)
    if not (0 < w <= MAX_WIDTH_IN and 0 < h <= 4 * MAX_WIDTH_IN):
        raise DataError(f"figure size must be at most {MAX_WIDTH_IN:g} in wide (the report's column) and "
                        f"positive; got {w:g} x {h:g} in")
    # made at the resolution it is saved at: matplotlib caches laid-out text (and parsed mathtext)
    # per resolution, so the save reuses what the constrained layout measured
    return Figure(figsize=(w, h), dpi=DEFAULT_DPI, layout="constrained")


class _DecadeFormatter(Formatter):
    """A log axis's tick labels in plain text (:func:`casapeak.report.numbers.decade_labels`)."""

    def format_ticks(self, values):
        """Labels of the ticks at ``values``, written alike (see ``decade_labels``)."""
        return decade_labels(values)

    def __call__(self, x, pos=None):
        """The label of one tick at ``x`` (the cursor read-out)."""
        return decade_labels([x])[0]


def _finish(fig: Figure) -> None:
    """The last step of building a figure: plain-text decades and no minor ticks on its log axes.

    A log axis's eight minor ticks a decade are most of the ``Tick`` objects a figure draws and
    measures, and its default decade labels are mathtext, parsed at every draw. An axis that shows
    less than two decades keeps matplotlib's ticks (there matplotlib labels the minor ticks).
    """
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() not in ("log", "symlog"):
                continue
            lo, hi = sorted(axis.get_view_interval())
            major = np.asarray(axis.get_major_locator()(), dtype=float)
            if np.sum((major >= lo - 1e-12 * abs(lo)) & (major <= hi + 1e-12 * abs(hi))) >= 2:
                axis.set_minor_locator(NullLocator())
                axis.set_major_formatter(_DecadeFormatter())


def _legend_below(fig: Figure, ax, ncol: int = 2, **kwargs):
    """One legend under the panels, outside every axes, so that it never hides data."""
    handles, names = ax.get_legend_handles_labels()
    return fig.legend(handles, names, loc="outside lower center", ncol=ncol, framealpha=0.9, **kwargs)


def _log_x_limits(ax, f: np.ndarray) -> None:
    pos = f[f > 0]
    lo, hi = float(pos.min()), float(pos.max())
    if hi > lo:
        ax.set_xlim(lo, hi)


def _circles_path(centres: np.ndarray, radii: np.ndarray, n_vertices: int = 48) -> MplPath:
    """One compound path of circles, all drawn counter-clockwise.

    Agg fills paths with the non-zero winding rule, so overlapping circles of one path are
    filled once: the union gets a uniform shade instead of darkening where circles overlap.
    """
    theta = np.linspace(0.0, 2 * np.pi, n_vertices + 1)[:-1]
    ring = np.exp(1j * theta)
    pts = centres[:, None] + radii[:, None] * ring[None, :]
    verts = np.zeros((len(centres), n_vertices + 1, 2))
    verts[:, :n_vertices, 0] = pts.real
    verts[:, :n_vertices, 1] = pts.imag
    verts[:, n_vertices, :] = verts[:, 0, :]
    codes = np.full((len(centres), n_vertices + 1), MplPath.LINETO, dtype=MplPath.code_type)
    codes[:, 0] = MplPath.MOVETO
    codes[:, -1] = MplPath.CLOSEPOLY
    return MplPath(verts.reshape(-1, 2), codes.reshape(-1))


def margin_circle_distance(L: np.ndarray, sigma: float, r_m: float) -> np.ndarray:
    """Exact distance of ``L`` outside the margin circle, ``|L + sigma| - r_m`` (eq. 20; >= 0 is met).

    Parameters
    ----------
    L : complex array_like, any shape
        Open-loop response ``L(j omega)`` (dimensionless).
    sigma, r_m : float
        The margin circle of eqs. (2)-(3): centre ``-sigma``, radius ``r_m`` (dimensionless).

    Returns
    -------
    ndarray
        Real, the shape of ``L``; negative inside the circle.
    """
    from casapeak.design.conditions import CIRCLE, LoopData, clearance

    L = np.asarray(L)
    flat = L.reshape(-1).astype(complex)
    d = clearance(LoopData(omega=None, G=flat, lam=None, d=None, sigma=sigma, r_m=r_m), conditions=(CIRCLE,))
    return d["circle"].reshape(L.shape)[()]


def worst_index(values: np.ndarray, largest: bool = True) -> int:
    """Index of the largest (or smallest) finite value; ties go to the first.

    Parameters
    ----------
    values : real array_like, shape (n,)
        The values; NaN and infinities are passed over.
    largest : bool
        True (default): the largest value; False: the smallest.

    Returns
    -------
    int
        Its index (0 when no value is finite).
    """
    v = np.where(np.isfinite(values), values, -np.inf if largest else np.inf)
    return int(np.argmax(v) if largest else np.argmin(v))


# --- Figs. 5 and 7 ---------------------------------------------------------------------------
def _nyquist_inputs(L_before, L_after, sigma, r_m, rg_before, rg_after, band_mask, freq_hz):
    """Checked inputs of :func:`draw_nyquist_margins`: ``La, Lb, sigma, r_m, {key: r_g}, mask, f``."""
    # An undamped peak filter (eta = 0) has an infinite loop gain at w0: if w0 is a grid point, L
    # is infinite (or NaN from inf arithmetic) there. Such points are "at infinity": not drawn,
    # and counted in the legend.
    La = _vector(L_after, "L_after", complex_ok=True, allow_nonfinite=True).astype(complex)
    n = La.size
    Lb = (None if L_before is None
          else _vector(L_before, "L_before", complex_ok=True, n=n, allow_nonfinite=True).astype(complex))
    for name, L in (("L_after", La), ("L_before", Lb)):
        if L is not None and np.sum(np.isfinite(L)) < 2:
            raise DataError(f"{name} has {int(np.sum(np.isfinite(L)))} finite points; expected at least 2")
    sigma = float(sigma)
    r_m = float(r_m)
    if not (np.isfinite(sigma) and np.isfinite(r_m) and r_m > 0):
        raise DataError(f"margin circle needs finite sigma and r_m > 0; got sigma={sigma:g}, r_m={r_m:g}")
    rg = {}
    for key, val in (("before", rg_before), ("after", rg_after)):
        if val is not None:
            r = _vector(val, f"gershgorin_radius_{key}", n=n, allow_nonfinite=True)  # inf where L is
            if np.any(r[~np.isnan(r)] < 0):
                raise DataError(f"gershgorin_radius_{key} must be non-negative; smallest is {np.nanmin(r):g}")
            rg[key] = r
    if "before" in rg and Lb is None:
        raise DataError("gershgorin_radius_before was given without L_before")
    mask = None
    if band_mask is not None:
        mask = np.asarray(band_mask)
        if mask.dtype != bool or mask.shape != (n,):
            raise DimensionError(f"band_mask must be a bool array of shape ({n},); got {mask.dtype} {mask.shape}")
    f = None if freq_hz is None else _freq(freq_hz)
    if f is not None and f.size != n:
        raise DimensionError(f"freq_hz must have {n} points like L_after; got {f.size}")
    return La, Lb, sigma, r_m, rg, mask, f


def _draw_band(ax, L: np.ndarray, r: np.ndarray, mask, colour: str, key: str) -> None:
    """The Gershgorin band of eq. (21): the union of circles of radius ``r`` around ``L`` (shaded),
    and a few of the circles themselves, where ``r > 0`` (and ``mask``).

    The Nyquist views set their limits explicitly, so the patches are added with ``add_artist``:
    ``add_patch`` would walk every Bezier segment of a path to update data limits that are not used.
    """
    sel = (r > 0) & np.isfinite(r) & np.isfinite(L)
    if mask is not None:
        sel &= mask
    if not np.any(sel):
        return
    ax.add_artist(PathPatch(_circles_path(L[sel], r[sel]), facecolor=colour, edgecolor="none", alpha=0.18,
                                     gid=f"band_{key}",
                                     label=f"Gershgorin band {key} filter, radius $\\lambda |L|$ (21)"))
    idx = np.nonzero(sel)[0]
    for i in idx[:: max(1, len(idx) // 8)]:
        ax.add_artist(Circle((L[i].real, L[i].imag), r[i], fill=False, edgecolor=colour, lw=0.5, alpha=0.7))


@shared_parameters(axis_name=_AXIS_NAME, title_and_size=_TITLE_AND_SIZE)
def draw_nyquist_margins(L_before, L_after, sigma, r_m, gershgorin_radius_before=None,
                    gershgorin_radius_after=None, band_mask=None, axis_name="x", *, freq_hz=None,
                    wide_radius=None, title=None, figsize_in=(9.6, 5.6), curve_labels=None) -> Plotted:
    """Nyquist diagram of ``L_i`` with the margin circle and Gershgorin bands (paper Figs. 5, 7).

    Two panels, both with equal aspect: a zoom on the critical point -1 (half-width
    ``max(1.5, 1.25 (|sigma - 1| + r_m))``) and a wider view centred on 0; side by side when the
    figure is wider than tall, else one above the other. The point of ``L_after`` closest to the
    margin circle is marked in both.

    Parameters
    ----------
    L_before, L_after : complex array, shape (n_freq,)
        Open loop ``P_ii C_i`` without and ``P_ii C_i F_i`` with the peak filter, on the grid.
        ``L_before`` may be None (only the "after" curve is drawn). Non-finite values (an
        undamped filter, ``eta = 0``, exactly on a grid point) are points at infinity: not
        drawn, and counted in the legend.
    sigma, r_m : float
        Margin circle of eqs. (2)-(3): centre ``-sigma``, radius ``r_m`` (dimensionless).
    gershgorin_radius_before, gershgorin_radius_after : real array, shape (n_freq,), optional
        Band radii ``r_g,i = lambda |L_i|`` (eq. 11); a circle of that radius is drawn around
        ``L`` at every in-band frequency, the union shaded.
    band_mask : bool array, shape (n_freq,), optional
        Frequencies where the band applies (paper: ``f_c/2 <= f < 2 f_c``); default where ``r_g > 0``.
    {{axis_name}}
    freq_hz : real array, shape (n_freq,), optional
        The grid in Hz, strictly increasing; if given, the point of closest approach to the margin
        circle is labelled with its frequency.
    wide_radius : float, optional
        Half-width of the wide view (dimensionless). Default: ``min(10, 1.05 max |L|)`` over the
        finite points of both curves. Either way at least ``1.5`` and ``1.2 (sigma + r_m)``, so
        that the whole circle is in view.
    {{title_and_size}}
    curve_labels : (str, str), optional
        The legend's words after ``L_i`` for ``L_before`` and ``L_after`` (default "without peak
        filter", "with peak filter").

    Returns
    -------
    Plotted
        gids: ``L_before``, ``L_after`` (one line per panel), ``band_before``, ``band_after``
        (compound paths of circles of radius ``r_g`` around ``L``), ``margin_circle``, ``closest``.
        ``data`` holds the checked inputs by parameter name and ``clearance``, the smallest
        ``|L_after + sigma| - r_m``, at index ``clearance_index``.
    """
    La, Lb, sigma, r_m, rg, mask, f = _nyquist_inputs(L_before, L_after, sigma, r_m, gershgorin_radius_before,
                                                       gershgorin_radius_after, band_mask, freq_hz)
    sub = _math_sub("L", axis_name)
    curves = []  # (label, L, rg, colour, linestyle, gid suffix)
    if Lb is not None:
        curves.append((f"${sub}$ {(curve_labels or ('without peak filter',))[0]}", Lb, rg.get("before"), _BEFORE, "--",
                       "before"))
    curves.append((f"${sub}$ {(curve_labels or ('', 'with peak filter'))[1]}", La, rg.get("after"), _AFTER[0], "-", "after"))

    h = max(1.5, 1.25 * (abs(sigma - 1.0) + r_m))
    all_L = np.concatenate([c[1] for c in curves])
    extent = float(np.max(np.abs(all_L[np.isfinite(all_L)])))
    R = float(wide_radius) if wide_radius is not None else min(10.0, 1.05 * extent)
    R = max(R, 1.2 * (sigma + r_m), 1.5)

    data = {"L_before": Lb, "L_after": La, "sigma": sigma, "r_m": r_m, "freq_hz": f,
            "gershgorin_radius_before": rg.get("before"), "gershgorin_radius_after": rg.get("after"),
            "band_mask": mask}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        wide = figsize_in[0] > figsize_in[1]
        axes = fig.subplots(1, 2) if wide else fig.subplots(2, 1)
        k = worst_index(margin_circle_distance(La, sigma, r_m), largest=False)
        clearance = float(margin_circle_distance(La[k], sigma, r_m))
        data["clearance"], data["clearance_index"] = clearance, k
        for ax, (cx, half, what) in zip(axes, ((-1.0, h, "zoom on $-1$"), (0.0, R, "wide view"))):
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(-half, half)
            th = np.linspace(0, 2 * np.pi, 361)
            ax.plot(np.cos(th), np.sin(th), color="#999999", lw=0.6, ls=":", label="unit circle")
            for label, L, r, colour, ls, key in curves:
                if r is not None:
                    _draw_band(ax, L, r, mask, colour, key)
                n_inf = int(np.sum(~np.isfinite(L)))
                extra = f" ({n_inf} point{'s' if n_inf > 1 else ''} at infinity)" if n_inf else ""
                ax.plot(L.real, L.imag, color=colour, ls=ls, gid=f"L_{key}", label=label + extra)
            ax.add_patch(Circle((-sigma, 0.0), r_m, fill=False, edgecolor=_MARGIN, lw=1.2, ls="-.",
                                gid="margin_circle",
                                label=f"margin circle (20): centre $-\\sigma$ = {number(-sigma)}, "
                                      f"radius $r_m$ = {number(r_m)}"))
            ax.plot([-1.0], [0.0], marker="+", color="red", ms=10, mew=1.8, ls="none", label="$-1$")
            note = (f"closest approach: clearance $|L+\\sigma|-r_m$ = {number(clearance, digits=3)}"
                    + (f" at {number(f[k], 'Hz')}" if f is not None else ""))
            ax.plot([La[k].real], [La[k].imag], marker="o", mfc="none", mec=_AFTER[0], ms=7, ls="none",
                    gid="closest", label=note)
            ax.set_xlabel(f"Re ${sub}(j\\omega)$ [-]")
            ax.set_ylabel(f"Im ${sub}(j\\omega)$ [-]")
            ax.set_title(what, fontsize=9)
        _legend_below(fig, axes[0], ncol=2, fontsize=7.5)  # below both panels: never over the curve near -1
        fig.suptitle(title or f"Nyquist diagram of ${sub}$ with margin circle and Gershgorin bands",
                            fontsize=10)
        _finish(fig)
        return Plotted(fig, data)


# --- Figs. 6 and 8 ---------------------------------------------------------------------------
@shared_parameters(axis_title_and_size=_AXIS_TITLE_AND_SIZE)
def draw_sensitivity_vs_weight(freq_hz, S_before, S_after, W_S, axis_name="x", *, title=None,
                          figsize_in=(6.4, 4.4)) -> Plotted:
    """``|S_ii|`` before and after the peak filter against ``1/|W_S,i|`` in dB (paper Figs. 6, 8).

    The frequency where ``|S W_S|`` is largest is marked on each curve (the design condition is
    ``|S W_S| <= 1``, i.e. ``|S|`` below ``1/|W_S|``; eq. 22).

    Parameters
    ----------
    freq_hz : real array, shape (n_freq,)
        Grid in Hz, strictly increasing (log axis).
    S_before, S_after : complex or magnitude array, shape (n_freq,)
        Sensitivity ``1/(1 + L_i)`` without and with the filter (dimensionless; ``S_before`` may
        be None). NaN (an undamped filter exactly on a grid point) and zero are not drawn.
    W_S : complex or magnitude array, shape (n_freq,)
        Sensitivity weight ``|W_S| = alpha |d|`` (eq. 17); zeros and NaN are not drawn (``1/0``).
    {{axis_title_and_size}}

    Returns
    -------
    Plotted
        gids ``inv_W_S`` (``-20 log10 |W_S|`` dB), ``S_before``, ``S_after`` (dB), ``worst_before``,
        ``worst_after`` (the marks of largest ``|S W_S|``).
    """
    f = _freq(freq_hz)
    n = f.size
    # NaN (e.g. 1/(1 + L) where an undamped filter makes L = inf+nanj on a grid point) is "no
    # value here" and not drawn; inf stays an error.
    Sa = _finite_or_nan(_magnitude(S_after, "S_after", n, allow_nan=True))
    Sb = None if S_before is None else _finite_or_nan(_magnitude(S_before, "S_before", n, allow_nan=True))
    W = _finite_or_nan(_magnitude(W_S, "W_S", n, allow_nan=True))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w_db = np.where(W > 0, -20 * np.log10(np.where(W > 0, W, 1.0)), np.nan)
    sub = _math_sub("S", axis_name)
    data = {"freq_hz": f, "S_before": Sb, "S_after": Sa, "W_S": W}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax = fig.subplots()
        ax.set_xscale("log")
        ax.plot(f, inv_w_db, color="#000000", ls=":", lw=1.6, gid="inv_W_S",
                label=r"$1/|W_S| = 1/(\alpha |d|)$, eq. (17)")
        for S, label, colour, ls, key in ((Sb, "without peak filter", _BEFORE, "--", "before"),
                                          (Sa, "with peak filter", _AFTER[0], "-", "after")):
            if S is None:
                continue
            s_db = _db(S)  # |S| = 0 (an undamped filter exactly on a grid point) is -inf dB: not drawn
            sw = S * W
            k = worst_index(sw)
            ax.plot(f, s_db, color=colour, ls=ls, gid=f"S_{key}", label=f"$|{sub}|$ {label}")
            sw_db = 20 * np.log10(sw[k]) if sw[k] > 0 else -np.inf  # NaN compares False: -inf
            ax.plot([f[k]], [s_db[k]], marker="v", color=colour, ms=7, ls="none", gid=f"worst_{key}",
                    label=f"{label}: max $|{sub} W_S|$ = "
                          f"{'0 dB (binding)' if abs(sw_db) < 1e-3 else number(sw_db, 'dB', 3)} at {number(f[k], 'Hz')} "
                          "(eq. (22) holds where it is at most 0 dB)")
        _log_x_limits(ax, f)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("magnitude [dB]")
        _legend_below(fig, ax, ncol=1)
        ax.set_title(title or f"Sensitivity $|{sub}|$ and weight $1/|W_S|$")
        _finish(fig)
        return Plotted(fig, data)


# --- Fig. 9 ----------------------------------------------------------------------------------
@shared_parameters(axis_name=_AXIS_NAME, title_and_size=_TITLE_AND_SIZE)
def draw_error_time(t_s, e_before, e_after, window=None, unit="m", axis_name="x",
                    labels=("without peak filter", "with peak filter"), *, title=None,
                    figsize_in=(6.4, 4.0)) -> Plotted:
    """Position error ``e_i(t)`` without and with the filter in the constant-velocity window (Fig. 9).

    The legend gives each curve's peak-to-peak value in the window (the paper's Table 1 metric);
    it sits below the axes, so the peaks stay visible.

    Parameters
    ----------
    t_s : real array, shape (n_t,)
        Time in s, strictly increasing.
    e_before : real array, shape (n_t,), or None
        Error without the filter, in ``unit``.
    e_after : real array, shape (n_t,), or dict label -> array, or None
        Error(s) with the filter, in ``unit``, e.g. ``{'eq. (30)': e1, 'time domain': e2}``. At
        least one of ``e_before`` and ``e_after`` must be given.
    window : (t0_s, t1_s), optional
        Constant-velocity window in s; only samples with ``t0 <= t <= t1`` are drawn (at least 2).
        Default: all.
    unit : str
        Unit of the error (``'m'`` or ``'rad'``, or a prefixed one such as ``'mm'``); the axis is
        scaled to µm, nm, ... by :func:`si_scale`.
    {{axis_name}}
    labels : (str, str)
        Legend labels of the before curve and of an array ``e_after`` (a dict ``e_after`` is
        labelled by its keys).
    {{title_and_size}}

    Returns
    -------
    Plotted
        gids: ``e_before``, ``e_after_0``, ``e_after_1``, ... (values in the scaled unit shown on
        the axis, ``data['scale']`` times the value in ``unit``). ``data`` holds ``t_s``, ``scale``,
        ``unit`` (the scaled unit) and each curve's samples in the window, in ``unit``, by label.
    """
    t = _vector(t_s, "t_s")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise DataError("t_s must be strictly increasing (s)")
    series: list[tuple[str, np.ndarray, bool]] = []  # (label, e, is_before)
    if len(labels) != 2:
        raise DataError(f"labels must be (before_label, after_label); got {labels!r}")
    if e_before is not None:
        series.append((str(labels[0]), _vector(e_before, "e_before", n=t.size), True))
    if isinstance(e_after, Mapping):
        for k, v in _label_dict(e_after, "e_after").items():
            series.append((k, _vector(v, f"e_after[{k!r}]", n=t.size), False))
    elif e_after is not None:
        series.append((str(labels[1]), _vector(e_after, "e_after", n=t.size), False))
    if not series:
        raise DataError("error_time needs at least one of e_before, e_after")
    if window is None:
        sel = np.ones(t.size, dtype=bool)
    else:
        try:
            t0, t1 = (float(x) for x in window)
        except (TypeError, ValueError) as err:
            raise DataError(f"window must be (t0_s, t1_s); got {window!r}") from err
        if not t0 < t1:
            raise DataError(f"window must have t0 < t1; got ({t0:g}, {t1:g}) s")
        sel = (t >= t0) & (t <= t1)
        if sel.sum() < 2:
            raise DataError(f"window ({t0:g}, {t1:g}) s holds {int(sel.sum())} samples of t_s "
                            f"[{t[0]:g}, {t[-1]:g}] s; expected at least 2")
    peak = max(float(np.max(np.abs(e[sel]))) for _, e, _ in series)
    factor, shown = si_scale(peak, unit)
    data = {"t_s": t[sel], "scale": factor, "unit": shown, **{label: e[sel] for label, e, _ in series}}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax = fig.subplots()
        i_after = 0
        for label, e, is_before in series:
            w = e[sel]
            p2p = (float(w.max()) - float(w.min())) * factor
            if is_before:
                colour, ls, gid = _BEFORE, "--", "e_before"
            else:
                colour, ls, gid = _AFTER[i_after % len(_AFTER)], "-", f"e_after_{i_after}"
                i_after += 1
            ax.plot(t[sel], w * factor, color=colour, ls=ls, lw=1.1, gid=gid,
                    label=f"{label} (peak to peak {number(p2p, digits=3)} {shown})")
        ax.set_xlim(float(t[sel][0]), float(t[sel][-1]))
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"${_math_sub('e', axis_name)}$ [{shown}]")
        _legend_below(fig, ax, ncol=1)
        ax.set_title(title or f"Position error ${_math_sub('e', axis_name)}$ in the constant-velocity window")
        _finish(fig)
        return Plotted(fig, data)


# --- Fig. 10 ---------------------------------------------------------------------------------
@shared_parameters(axis_name=_AXIS_NAME, title_and_size=_TITLE_AND_SIZE)
def draw_error_spectrum(freq_hz, spectra, unit="m", psd=True, axis_name="x", *, mark_hz=None,
                        title=None, figsize_in=(6.4, 4.2)) -> Plotted:
    """Power (or amplitude) spectra of the error, log-log (paper Fig. 10).

    When several spectra are given, the first is the reference (grey, dashed), e.g. the error
    without the peak filter.

    Parameters
    ----------
    freq_hz : real array, shape (n_bins,)
        Frequencies in Hz, non-negative and strictly increasing; the zero bin (DC) is left out of
        the log axis.
    spectra : dict label -> array, shape (n_bins,)
        PSD in ``unit**2/Hz`` (``psd=True``) or amplitude in ``unit`` (``psd=False``), finite and
        non-negative; a complex amplitude spectrum is drawn as its modulus. Zero values are not
        drawn.
    unit : str
        Unit of the error, used in the y label only (the values are not rescaled).
    psd : bool
        True (default): the spectra are power spectral densities; False: amplitude spectra.
    {{axis_name}}
    mark_hz : float, optional
        A frequency in Hz to mark with a vertical line (e.g. the peak filter's 6.67 Hz).
    {{title_and_size}}

    Returns
    -------
    Plotted
        gids ``spectrum_0``, ``spectrum_1``, ... in the order of ``spectra``; ``data`` holds
        ``freq_hz`` and each spectrum's magnitude by label.
    """
    f = _freq(freq_hz)
    data = {k: _magnitude(v, f"spectra[{k!r}]", f.size) for k, v in _label_dict(spectra, "spectra").items()}
    pos = f > 0
    sub = _math_sub("e", axis_name)
    plotted = {"freq_hz": f, **data}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax = fig.subplots()
        ax.set_xscale("log")
        ax.set_yscale("log")
        for i, (label, v) in enumerate(data.items()):
            y = np.where(v > 0, v, np.nan)[pos]
            # the first of several spectra is the reference ("without filter"): grey and dashed
            if len(data) > 1 and i == 0:
                colour, ls = _BEFORE, "--"
            else:
                colour, ls = _AFTER[max(i - 1, 0) % len(_AFTER)], "-"
            ax.plot(f[pos], y, color=colour, ls=ls, lw=1.1, gid=f"spectrum_{i}", label=label)
        if mark_hz is not None:
            ax.axvline(float(mark_hz), color="#000000", lw=0.8, ls=":", label=number(float(mark_hz), "Hz"))
        _log_x_limits(ax, f)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(f"PSD of ${sub}$ [{unit}$^2$/Hz]" if psd else f"amplitude of ${sub}$ [{unit}]")
        _legend_below(fig, ax, ncol=2)
        ax.set_title(title or (f"Power spectrum of ${sub}$" if psd else f"Amplitude spectrum of ${sub}$"))
        _finish(fig)
        return Plotted(fig, plotted)


# --- plant / loop overview -------------------------------------------------------------------
@shared_parameters(title=_TITLE)
def draw_bode_matrix(frd, max_axes=6, *, title=None, cell_in=(1.5, 1.1)) -> Plotted:
    """Magnitude of every element of ``frd`` in an n x n grid, plus the phases of the diagonal.

    Every magnitude cell shares the dB range, so the size of the coupling terms can be read
    against the diagonal (highlighted); exact zeros are not drawn (a cell with nothing else says
    "zero"). Only the first ``max_axes`` outputs and inputs are drawn; the title says when the FRD
    was larger. The figure is ``cell_in[0] n_in + 0.9`` in wide and ``cell_in[1] n_out + 2.9`` in
    tall (``n_in``, ``n_out`` as drawn), with fixed margins; this width is not checked against
    :data:`MAX_WIDTH_IN` (more than 6 columns of the default cell are wider). The phase legend
    sits to the right of the phase panel, off the traces.

    Parameters
    ----------
    frd : casapeak.frd.FRD
        Any FRD (square or not); frequencies shown in Hz, magnitudes in dB of its output unit per
        input unit.
    max_axes : int
        Largest number of rows/columns to draw (1..12).
    {{title}}
    cell_in : (float, float)
        Width and height of one magnitude cell in inches (6 columns of 1.5 in fit the report's
        10 in column).

    Returns
    -------
    Plotted
        gids: ``mag_{i}_{j}`` (dB), ``phase_{k}`` (deg, unwrapped, diagonal element ``k``).
        ``data`` holds ``freq_hz``, ``magnitude_db`` (n_out, n_in, n_freq) as drawn (NaN where
        zero) and ``phase_deg`` of the whole FRD.
    """
    from casapeak.frd import FRD

    if not isinstance(frd, FRD):
        raise DataError(f"bode_matrix expects a casapeak.frd.FRD; got {type(frd).__name__}")
    if not isinstance(max_axes, (int, np.integer)) or not 1 <= max_axes <= 12:
        raise DataError(f"max_axes must be an integer from 1 to 12; got {max_axes!r}")
    n_out, n_in = (min(s, int(max_axes)) for s in frd.shape)
    f = frd.freq_hz
    # exact zeros (the off-diagonal terms of a decentralised controller) are -inf dB: not drawn,
    # and computed here rather than by frd.magnitude_db(), which would warn on log10(0)
    mag = _db(frd.response[:n_out, :n_in, :])
    finite = mag[np.isfinite(mag)]
    if finite.size == 0:
        raise DataError("bode_matrix: every element of the FRD is zero; nothing to draw")
    lo, hi = float(finite.min()), float(finite.max())
    span = max(hi - lo, 1.0)
    ylim = (lo - 0.05 * span, hi + 0.05 * span)
    n_diag = min(n_out, n_in)
    truncated = frd.shape != (n_out, n_in)
    with matplotlib.rc_context(_RC):
        # Fixed margins instead of constrained layout: the layout solver costs seconds for 42 axes.
        width_in = cell_in[0] * n_in + 0.9
        height_in = cell_in[1] * n_out + 1.9 + 1.0
        fig = Figure(figsize=(width_in, height_in), dpi=DEFAULT_DPI)
        outer = fig.add_gridspec(2, 1, height_ratios=[cell_in[1] * n_out, 1.9], left=0.7 / width_in,
                                 right=1 - 0.15 / width_in, bottom=0.45 / height_in, top=1 - 0.55 / height_in,
                                 hspace=0.55 / (cell_in[1] * n_out / 2 + 0.95))
        gs = outer[0].subgridspec(n_out, n_in, wspace=0.12, hspace=0.42)
        # Every cell gets the same limits. Sharing them makes each limit change walk all the
        # cells (quadratic in their number), so the cells are given the limits one by one instead.
        cells = []
        for i in range(n_out):
            for j in range(n_in):
                ax = fig.add_subplot(gs[i, j], )
                cells.append(ax)
                ax.set_xscale("log")
                if i == j:
                    ax.set_facecolor("#FFF4E0")
                    ax.plot(f, mag[i, j], color=_AFTER[0], lw=1.3, gid=f"mag_{i}_{j}")
                else:
                    ax.plot(f, mag[i, j], color=_AFTER[1], lw=0.9, gid=f"mag_{i}_{j}")
                if not np.any(np.isfinite(mag[i, j])):
                    ax.text(0.5, 0.5, "zero", transform=ax.transAxes, ha="center", va="center", fontsize=8,
                            color="#777777")
                ax.set_title(f"{frd.outputs[i]} / {frd.inputs[j]}", fontsize=8, pad=2)
                ax.tick_params(labelsize=7.5)
                if j == 0:
                    ax.set_ylabel("magnitude [dB]", fontsize=7.5)
                else:
                    ax.tick_params(labelleft=False)
                if i != n_out - 1:
                    ax.tick_params(labelbottom=False)
        for ax in cells:
            ax.set_ylim(*ylim)
            _log_x_limits(ax, f)
        # the phase panel takes the left part; its legend the rest, off the traces, as wide as its
        # longest label needs (about 0.075 in a character at 8 pt, plus the line sample)
        longest = max(len(f"{frd.outputs[k]} / {frd.inputs[k]}") for k in range(n_diag))
        legend_in = min(0.5 * width_in, 0.075 * longest * (1 if n_diag <= 6 else 2) + 0.75)
        ph_grid = outer[1].subgridspec(1, 2, width_ratios=[max(width_in - legend_in, 1.0), legend_in], wspace=0.05)
        ax_ph = fig.add_subplot(ph_grid[0])
        ax_ph.set_xscale("log")
        phase = frd.phase_deg()
        for k in range(n_diag):
            ax_ph.plot(f, phase[k, k], color=_AFTER[k % len(_AFTER)], lw=1.1, gid=f"phase_{k}",
                       label=f"{frd.outputs[k]} / {frd.inputs[k]}")
        _log_x_limits(ax_ph, f)
        ax_ph.set_xlabel("frequency [Hz]")
        ax_ph.set_ylabel("phase [deg]")
        ax_ph.set_title("phase of the diagonal elements", fontsize=9)
        ax_ph.legend(loc="center left", bbox_to_anchor=(1.03, 0.5), ncol=1 if n_diag <= 6 else 2, fontsize=8,
                     framealpha=0.9, title="output / input", title_fontsize=8)
        more = f" (first {n_out}x{n_in} of {frd.shape[0]}x{frd.shape[1]})" if truncated else ""
        fig.suptitle((title or "Magnitude of every element; diagonal highlighted") + more, fontsize=10)
        _finish(fig)
        return Plotted(fig, {"freq_hz": f, "magnitude_db": mag, "phase_deg": phase})


# --- solver diagnostics ----------------------------------------------------------------------
def near_optimal_range(rho: np.ndarray, alpha: np.ndarray, fraction: float) -> tuple[float, float]:
    """Smallest and largest ``rho`` of the grid points whose ``alpha >= (1 - fraction) max(alpha)``.

    NaN alphas (infeasible) are ignored. The set need not be connected; the range spans it.

    Parameters
    ----------
    rho : real array_like, shape (n,)
        Peak-filter numerator damping at each profile point (dimensionless).
    alpha : real array_like, shape (n,)
        Best feasible alpha at each ``rho`` (NaN where none is feasible).
    fraction : float
        Relative distance from the largest alpha, in (0, 1): ``0.01`` keeps the points within
        1 % of it.

    Returns
    -------
    (float, float)
        ``(rho_lo, rho_hi)``.

    Raises
    ------
    DataError
        When ``fraction`` is outside (0, 1), the shapes differ or no alpha is finite.
    """
    frac = float(fraction)
    if not 0 < frac < 1:
        raise DataError(f"near-optimal fraction must be in (0, 1); got {frac:g}")
    r = np.asarray(rho, dtype=float)
    a = np.asarray(alpha, dtype=float)
    ok = np.isfinite(a)
    if r.shape != a.shape or not ok.any():
        raise DataError(f"rho and alpha must have the same shape and some finite alpha; got {r.shape}, {a.shape}")
    near = np.nonzero(ok & (a >= (1 - frac) * np.max(a[ok])))[0]
    return float(r[near.min()]), float(r[near.max()])


@shared_parameters(axis_title_and_size=_AXIS_TITLE_AND_SIZE)
def draw_alpha_profile(rho, alpha, near_optimal_band=None, markers=None, *, axis_name="x", title=None,
                       figsize_in=(6.4, 4.2)) -> Plotted:
    """Best ``alpha`` against ``rho`` (log x), showing where the optimum is flat.

    The profile's largest alpha is starred; the y axis is logarithmic when the finite alphas are
    positive and span more than a factor of 30.

    Parameters
    ----------
    rho : real array, shape (n,)
        Peak-filter numerator damping values (dimensionless), positive, strictly increasing.
    alpha : real array, shape (n,)
        Best feasible ``alpha`` at each ``rho`` (NaN where no alpha is feasible; not all NaN).
    near_optimal_band : float in (0, 1) or (rho_lo, rho_hi), optional
        A fraction (``0.01``: alpha within 1 % of the largest value) whose rho range is computed
        from the profile with :func:`near_optimal_range` and shaded half a grid step beyond its
        outermost points, or the rho range itself (``0 < rho_lo <= rho_hi``), shaded as given.
    markers : dict label -> (rho, alpha), optional
        Solutions to mark (e.g. ``{'NLP (IPOPT)': (...), 'CCCP': (...)}``).
    {{axis_title_and_size}}

    Returns
    -------
    Plotted
        gid ``profile``; ``data`` holds ``rho``, ``alpha``, ``band`` (the shaded rho range, or
        None) and ``markers``.
    """
    r = _vector(rho, "rho")
    if np.any(r <= 0) or np.any(np.diff(r) <= 0):
        raise DataError("rho must be positive and strictly increasing (log axis)")
    a = _vector(alpha, "alpha", n=r.size, allow_nan=True)
    ok = np.isfinite(a)
    if not ok.any():
        raise DataError("alpha is NaN everywhere: no feasible point to draw")
    a_best = float(np.max(a[ok]))
    k_best = worst_index(a)
    band = None
    band_label = ""
    if near_optimal_band is not None:
        if np.ndim(near_optimal_band) == 0:
            frac = float(near_optimal_band)
            near_range = near_optimal_range(r, a, frac)
            i0, i1 = int(np.searchsorted(r, near_range[0])), int(np.searchsorted(r, near_range[1]))
            # shade half a grid step beyond the outermost near-optimal points (geometric
            # midpoints), so a band of one grid point is still visible
            band_lo = math.sqrt(r[i0] * r[i0 - 1]) if i0 > 0 else r[i0]
            band_hi = math.sqrt(r[i1] * r[i1 + 1]) if i1 < r.size - 1 else r[i1]
            band = (float(band_lo), float(band_hi))
            band_label = (f"$\\alpha$ within {100 * frac:.3g} % of max: "
                          f"$\\rho$ from {number(near_range[0], digits=3)} to {number(near_range[1], digits=3)}")
        else:
            try:
                band = tuple(float(x) for x in near_optimal_band)
            except (TypeError, ValueError) as err:
                raise DataError(f"near_optimal_band must be a fraction or (rho_lo, rho_hi); "
                                f"got {near_optimal_band!r}") from err
            if len(band) != 2 or not 0 < band[0] <= band[1]:
                raise DataError(f"near_optimal_band as a range must be 0 < rho_lo <= rho_hi; got {band}")
            band_label = f"near-optimal range: $\\rho$ from {number(band[0], digits=3)} to {number(band[1], digits=3)}"
    marks = {} if markers is None else _label_dict(markers, "markers")
    positive = a[ok]
    log_y = bool(np.all(positive > 0) and positive.max() / positive.min() > 30)
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax = fig.subplots()
        ax.set_xscale("log")
        if log_y:
            ax.set_yscale("log")
        ax.plot(r, a, color="#000000", lw=1.3, marker=".", ms=3, gid="profile", label=r"best $\alpha$ at fixed $\rho$")
        if band is not None:
            ax.axvspan(band[0], band[1], color=_AFTER[2], alpha=0.25, label=band_label)
        ax.plot([r[k_best]], [a[k_best]], marker="*", color="#000000", ms=9, ls="none",
                label=f"profile max $\\alpha$ = {number(a_best, digits=6)} at $\\rho$ = {number(r[k_best], digits=3)}")
        symbols = ("o", "s", "D", "^", "v", "P")
        for i, (label, value) in enumerate(marks.items()):
            try:
                mr, ma = (float(x) for x in value)
            except (TypeError, ValueError) as err:
                raise DataError(f"markers[{label!r}] must be (rho, alpha); got {value!r}") from err
            ax.plot([mr], [ma], marker=symbols[i % len(symbols)], mfc="none", mew=1.5, ms=8 + 2 * i,
                    color=_AFTER[i % len(_AFTER)], ls="none", label=f"{label}: $\\rho$ = {number(mr, digits=4)}, $\\alpha$ = {number(ma, digits=6)}")
        ax.set_xlabel(r"$\rho$ [-]")
        ax.set_ylabel(r"$\alpha$ [-]")
        _legend_below(fig, ax, ncol=1)
        ax.set_title(title or f"$\\alpha$ against $\\rho$ (axis ${_math_sub('', axis_name)}$)")
        _finish(fig)
        return Plotted(fig, {"rho": r, "alpha": a, "band": band, "markers": marks})


def _field(step: Any, name: str, default: Any = None) -> Any:
    if isinstance(step, Mapping):
        return step.get(name, default)
    return getattr(step, name, default)


def rebuild_bracket(alphas: Sequence[float], feasible: Sequence[bool], alpha_min: float, alpha_max: float,
                    midpoint: str | None = None) -> np.ndarray:
    """The bracket ``[alpha_ok, alpha_ng]`` after each bisection step, from the tested alphas.

    From the verdicts alone, a feasible test raises ``alpha_ok`` to it and an infeasible one lowers
    ``alpha_ng``. With ``midpoint`` ('geometric' or 'arithmetic'), a test strictly inside the
    current bracket is taken as the midpoint of the true bracket before it, which gives that
    bracket's lower end: ``a**2 / alpha_ng`` or ``2 a - alpha_ng`` (a solver with certificates may
    have raised ``alpha_ok`` above every alpha it tested). A test above ``alpha_ng`` is taken as a
    widening of the bracket.

    Parameters
    ----------
    alphas : sequence of float
        The alpha tested in each bisection step, in order.
    feasible : sequence of bool
        Each step's verdict at its tested alpha (True: a feasible point was found).
    alpha_min, alpha_max : float
        The initial bracket, ``0 < alpha_min < alpha_max`` (paper: 1e5, 1e7).
    midpoint : {None, 'geometric', 'arithmetic'}
        The rule the bisection used for its next alpha; None (default): the verdicts only.

    Returns
    -------
    ndarray, shape (n_steps, 2)
        ``[alpha_ok, alpha_ng]`` after each step (as many steps as the shorter of ``alphas`` and
        ``feasible``).

    Raises
    ------
    DataError
        When the bracket is not ``0 < alpha_min < alpha_max`` or ``midpoint`` is not one of the
        rules.
    """
    if not 0 < alpha_min < alpha_max:
        raise DataError(f"bracket must satisfy 0 < alpha_min < alpha_max; got ({alpha_min:g}, {alpha_max:g})")
    if midpoint not in (None, "geometric", "arithmetic"):
        raise DataError(f"midpoint must be None, 'geometric' or 'arithmetic'; got {midpoint!r}")
    lo, hi = float(alpha_min), float(alpha_max)
    out: list[list[float]] = []
    for a, ok in zip(alphas, feasible):
        a = float(a)
        if a > hi:
            # a test above the bracket is a widening of it (alpha_max was feasible)
            hi = a
        if midpoint is not None and out and lo < a < hi:
            implied = a * a / hi if midpoint == "geometric" else 2 * a - hi
            if implied > lo:
                lo = implied
                out[-1][0] = implied
        if ok:
            lo = max(lo, a)
        else:
            hi = min(hi, a)
        out.append([lo, hi])
    return np.array(out, dtype=float)


def _group_flat_records(records: Sequence[Any], params_of, certified_of=None) -> list[dict]:
    """Flat per-iterate records (each with ``bisection_step``) grouped into bisection steps.

    Each step gets ``alpha``, ``feasible`` (the verdict of its last iterate: the CCCP stops at the
    first feasible one), ``rho``/``eta`` per iterate and, with ``certified_of``, ``certified``:
    the largest alpha each iterate's point is feasible for (0 where it violates (20)-(21)).
    """
    steps: dict[int, dict] = {}
    for k, rec in enumerate(records):
        step = _field(rec, "bisection_step")
        alpha = _field(rec, "alpha")
        if step is None or alpha is None:
            raise DataError(f"iterates[{k}] needs 'bisection_step' and 'alpha' like the other records; "
                            f"got {rec!r:.120}")
        g = steps.setdefault(int(step), {"alpha": alpha, "feasible": False, "rho": [], "eta": [], "certified": []})
        g["feasible"] = bool(_field(rec, "feasible", False))
        if params_of is not None:
            rho_eta = np.asarray(params_of(rec), dtype=float).reshape(-1, 2)
            g["rho"].append(rho_eta[:, 0])
            g["eta"].append(rho_eta[:, 1])
        elif _field(rec, "rho") is not None:
            g["rho"].append(np.atleast_1d(np.asarray(_field(rec, "rho"), dtype=float)))
            if _field(rec, "eta") is not None:
                g["eta"].append(np.atleast_1d(np.asarray(_field(rec, "eta"), dtype=float)))
        if certified_of is not None:
            g["certified"].append(float(certified_of(rec)))
    return [steps[k] for k in sorted(steps)]


@dataclass
class _Bisection:
    """The bisection steps as arrays: what :func:`draw_cccp_history` draws."""

    tested: np.ndarray                 # (n_steps,) alpha tested in each step
    feasible: np.ndarray               # (n_steps,) bool, the step's verdict at its tested alpha
    bracket: np.ndarray                # (n_steps, 2) [alpha_ok, alpha_ng] after each step
    final: tuple[float, float] | None  # the solver's own final bracket
    rho_runs: list[np.ndarray]         # per step (n_iter, n_filters)
    eta_runs: list[np.ndarray]
    certified_runs: list[np.ndarray]   # per step (n_iter,) certified alpha of each iterate, or empty

    @property
    def steps(self) -> np.ndarray:
        return np.arange(1, self.tested.size + 1)


def _step_runs(step: Any, k: int, key: str) -> np.ndarray:
    v = _field(step, key)
    try:
        arr = np.zeros((0, 1)) if v is None or len(v) == 0 else np.asarray(v, dtype=float)
    except (TypeError, ValueError) as err:
        raise DataError(f"iterates[{k}]['{key}'] must be numbers, one per CCCP iteration") from err
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or not np.all(np.isfinite(arr)):
        raise DataError(f"iterates[{k}]['{key}'] must be finite values, one per CCCP iteration")
    return arr


def _parse_bisection(iterates, bracket, params_of, certified_of, midpoint) -> _Bisection:
    """Check and normalise the steps (or flat records) and the bracket of :func:`draw_cccp_history`."""
    if midpoint not in (None, "geometric", "arithmetic"):
        raise DataError(f"midpoint must be None, 'geometric' or 'arithmetic'; got {midpoint!r}")
    if isinstance(iterates, (str, bytes)) or not isinstance(iterates, Sequence) or len(iterates) == 0:
        raise DataError(f"iterates must be a non-empty sequence of bisection steps; got {type(iterates).__name__}")
    if all(_field(r, "bisection_step") is not None for r in iterates):
        iterates = _group_flat_records(iterates, params_of, certified_of)
    final = None
    if isinstance(bracket, Mapping):
        if bracket.get("alpha_ok") is not None and bracket.get("alpha_ng") is not None:
            final = (float(bracket["alpha_ok"]), float(bracket["alpha_ng"]))
        bracket = (bracket.get("alpha_min"), bracket.get("alpha_max"))
        if None in bracket:
            bracket = None
    tested, feas, given, rho_runs, eta_runs, cert_runs = [], [], [], [], [], []
    for k, step in enumerate(iterates):
        a, ok = _field(step, "alpha"), _field(step, "feasible")
        if a is None or ok is None:
            raise DataError(f"iterates[{k}] needs 'alpha' and 'feasible'; got {step!r:.120}")
        a = float(a)
        if not (np.isfinite(a) and a > 0):
            raise DataError(f"iterates[{k}]['alpha'] must be positive and finite; got {a:g}")
        tested.append(a)
        feas.append(bool(ok))
        s_lo, s_hi = _field(step, "alpha_lo"), _field(step, "alpha_hi")
        given.append(None if s_lo is None or s_hi is None else (float(s_lo), float(s_hi)))
        rho_runs.append(_step_runs(step, k, "rho"))
        eta_runs.append(_step_runs(step, k, "eta"))
        cert_runs.append(np.asarray(_field(step, "certified", []) or [], dtype=float))
    widths = {r.shape[1] for r in rho_runs + eta_runs if r.size}
    if len(widths) > 1:
        raise DimensionError("rho/eta iterates must have the same number of filters in every step; "
                             f"got {sorted(widths)}")
    if all(g is not None for g in given):
        lo_hi = np.array(given)
    elif any(g is not None for g in given):
        raise DataError("either every bisection step has 'alpha_lo'/'alpha_hi' or none has")
    elif bracket is None:
        raise DataError("the steps have no 'alpha_lo'/'alpha_hi'; pass bracket=(alpha_min, alpha_max) to rebuild it")
    else:
        lo_hi = rebuild_bracket(tested, feas, float(bracket[0]), float(bracket[1]), midpoint)
    return _Bisection(np.array(tested), np.array(feas, dtype=bool), lo_hi, final, rho_runs, eta_runs, cert_runs)


def _draw_bracket_panel(ax, b: _Bisection) -> None:
    """Panel 1: the bracket per step, the tested alphas and the alphas the iterates certify."""
    steps = b.steps
    ax.set_yscale("log")
    ax.fill_between(steps, b.bracket[:, 0], b.bracket[:, 1], step="mid", color=_AFTER[1], alpha=0.2, label="bracket")
    ax.plot(steps, b.bracket[:, 0], color=_AFTER[2], drawstyle="steps-mid", gid="alpha_ok",
            label=r"$\alpha^{ok}$: largest $\alpha$ shown feasible")
    ax.plot(steps, b.bracket[:, 1], color=_AFTER[0], drawstyle="steps-mid", gid="alpha_ng",
            label=r"$\alpha^{ng}$: smallest $\alpha$ judged infeasible")
    t, fz = b.tested, b.feasible
    ax.plot(steps[fz], t[fz], "o", color=_AFTER[2], ms=5, ls="none", gid="tested_feasible",
            label=r"tested $\alpha$: CCCP found a feasible point")
    ax.plot(steps[~fz], t[~fz], "o", mfc="none", color=_AFTER[0], ms=5, ls="none", gid="tested_infeasible",
            label=r"tested $\alpha$: no feasible point found")
    best = np.array([float(np.max(c)) if c.size else np.nan for c in b.certified_runs])
    has = np.isfinite(best) & (best > 0)
    if np.any(has):
        ax.plot(steps[has], best[has], "D", color=_AFTER[3], ms=5, ls="none", gid="certified",
                label=r"certified: largest $\alpha$ at which a point of the step meets (20)-(22)")
    shown = (b.bracket[-1, 0], b.bracket[-1, 1])
    if b.final is not None:
        shown = b.final
        # A solver with certificates raises alpha_ok above the alphas it tested; the final
        # bracket it reports is the truth, the rebuilt per-step one a lower estimate.
        ax.axhline(b.final[0], color=_AFTER[2], lw=1.0, ls="--", label=r"final $\alpha^{ok}$ (solver)")
        ax.axhline(b.final[1], color=_AFTER[0], lw=1.0, ls="--", label=r"final $\alpha^{ng}$ (solver)")
    ax.set_xlabel("bisection step")
    ax.set_ylabel(r"$\alpha$ [-]")
    ax.set_title(f"bisection on $\\alpha$: final bracket [{number(shown[0], digits=6)}, {number(shown[1], digits=6)}]",
                 fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, framealpha=0.9)


def _draw_width_panel(ax, b: _Bisection, rtol, xlim) -> None:
    """Panel 2: the bracket's relative width shrinking towards the tolerance."""
    steps = b.steps
    width = b.bracket[:, 1] / b.bracket[:, 0] - 1.0
    shown = width > 0
    ax.plot(steps[shown], width[shown], color=_AFTER[1], marker="o", ms=4, gid="width",
            label=r"$\alpha^{ng}/\alpha^{ok} - 1$")
    if np.any(shown) and np.max(width[shown]) / np.min(width[shown]) > 10:
        ax.set_yscale("log")
    if rtol is not None:
        ax.axhline(float(rtol), color="#000000", lw=0.8, ls=":", label=f"tolerance {number(float(rtol), digits=3)}")
    ax.set_xlim(xlim)
    ax.set_xlabel("bisection step")
    ax.set_ylabel("relative width [-]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, framealpha=0.9)


# iterate colours: feasible at the tested alpha, feasible at a lower certified alpha, neither
_ITERATE_KINDS = ((_AFTER[2], "feasible at the tested $\\alpha$"), (_AFTER[3], "feasible at a lower $\\alpha$ "
                  "(certified)"), (_AFTER[0], "violates (20) or (21)"))


def _iterate_kind(b: _Bisection, step: int, i: int) -> int:
    cert = b.certified_runs[step]
    if cert.size:
        if cert[i] >= b.tested[step] * (1 - 1e-12):
            return 0
        return 1 if cert[i] > 0 else 2
    return 0 if b.feasible[step] else 2


def _draw_iterate_panel(ax, b: _Bisection, runs: list[np.ndarray], name: str, logy: bool, gid: str) -> None:
    """Panels 3-4: ``rho`` or ``eta`` per CCCP iteration, coloured by what each iterate's point meets."""
    start = 0
    drawn = False
    for k, arr in enumerate(runs):
        if arr.size == 0:
            continue
        x = np.arange(start, start + arr.shape[0])
        for c in range(arr.shape[1]):
            ax.plot(x, arr[:, c], color="#999999", lw=0.8, gid=f"{gid}_{c}")
            kinds = np.array([_iterate_kind(b, k, i) for i in range(arr.shape[0])])
            for kind, (colour, _) in enumerate(_ITERATE_KINDS):
                if np.any(kinds == kind):
                    ax.plot(x[kinds == kind], arr[kinds == kind, c], marker="o", ms=4, ls="none", color=colour)
        if start > 0:
            ax.axvline(start - 0.5, color="#999999", lw=0.5, ls=":")
        start += arr.shape[0]
        drawn = True
    if drawn:
        vals = np.concatenate([a.ravel() for a in runs if a.size])
        # log only when the values span more than a decade (else the ticks are unreadable)
        if logy and np.all(vals > 0) and vals.max() / vals.min() > 10:
            ax.set_yscale("log")
        ax.set_title(f"{name} per CCCP iteration", fontsize=9)
        handles = [matplotlib.lines.Line2D([], [], marker="o", ls="none", color=col, label=lab)
                   for col, lab in _ITERATE_KINDS]
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, framealpha=0.9)
    else:
        ax.text(0.5, 0.5, f"no {name} iterates recorded", transform=ax.transAxes, ha="center")
    ax.set_xlabel("CCCP iteration (dotted lines: next bisection step)")
    ax.set_ylabel(f"{name} [-]")


@shared_parameters(title_and_size=_TITLE_AND_SIZE)
def draw_cccp_history(iterates, *, bracket=None, params_of=None, certified_of=None, midpoint=None, rtol=None,
                      title=None, figsize_in=(9.6, 9.0)) -> Plotted:
    """The bisection on alpha and the CCCP iterates inside it, four stacked panels.

    Panel 1: bracket [alpha_ok, alpha_ng] per bisection step (log y) with the tested alphas
    (filled = feasible, open = infeasible) and the certified alphas. Panel 2: its relative width
    ``alpha_ng/alpha_ok - 1`` shrinking towards ``rtol``. Panels 3 and 4: rho (log y when it spans
    more than a decade) and eta per CCCP iteration, all steps concatenated, with the step
    boundaries as vertical lines; each iterate coloured by whether its point is feasible at the
    tested alpha, only at a lower (certified) alpha, or violates the stability conditions
    (20)-(21).

    Parameters
    ----------
    iterates : sequence
        Either one entry per bisection step, a mapping (or an object with these attributes):

        - ``alpha`` (float): the alpha tested in this step;
        - ``feasible`` (bool): whether the CCCP found a feasible point at that alpha;
        - ``alpha_lo``, ``alpha_hi`` (float, optional): the bracket after this step; when missing
          they are rebuilt from ``bracket`` and the feasible/infeasible alphas so far;
        - ``rho``, ``eta`` (sequences, optional): the CCCP iterates at this alpha, one value per
          iteration (or shape (n_iter, n_filters) for several filters);
        - ``certified`` (sequence, optional): per iteration, the largest alpha its point is
          feasible for (0 where it violates (20) or (21));

        or one flat record per CCCP iterate, each with ``bisection_step``, ``alpha`` and
        ``feasible`` (the format of ``casapeak.design`` CCCP results); they are grouped by
        ``bisection_step`` and a step counts as feasible when its last iterate is.
    bracket : (alpha_min, alpha_max) or mapping, optional
        The initial bracket (paper: 1e5, 1e7), needed when the steps lack ``alpha_lo``/``alpha_hi``.
        A mapping may carry ``alpha_min``, ``alpha_max`` and the final ``alpha_ok``, ``alpha_ng``;
        the final pair is then shown in the first panel's title and as dashed lines (with
        certificates a solver may raise ``alpha_ok`` above the alphas it tested, which the rebuilt
        bracket cannot know).
    midpoint : {None, 'geometric', 'arithmetic'}
        When the bracket is rebuilt: the rule the bisection used for its next alpha. Each test
        strictly inside the bracket then reveals the bracket's lower end (``alpha_ok = a^2 /
        alpha_ng`` or ``2 a - alpha_ng``), which shows certificate jumps that the verdicts alone
        cannot (``casapeak.design``'s CCCP uses ``'geometric'``). None: verdicts only.
    rtol : float, optional
        The bisection's stopping tolerance on ``alpha_ng / alpha_ok - 1`` (paper: 1 %), drawn as a line.
    params_of : callable, optional
        For flat records: ``params_of(record) -> (rho, eta)`` or ``[(rho, eta), ...]`` per filter,
        e.g. ``lambda r: [(p['rho'], p['eta']) for p in problem.params_from_q(r['q'])]``.
    certified_of : callable, optional
        For flat records: ``certified_of(record) -> alpha``, the largest alpha the record's point
        satisfies (20)-(22) for on the full grid (0 where (20) or (21) fails), e.g. the problem's
        ``alpha_star``. Shown as the "certified" marks that explain a jump of ``alpha_ok``.
    {{title_and_size}}

    Returns
    -------
    Plotted
        gids: ``alpha_ok``, ``alpha_ng`` (the bracket), ``tested_feasible``, ``tested_infeasible``,
        ``certified``, ``width``, ``rho_{c}`` and ``eta_{c}`` (filter ``c``). ``data`` holds
        ``tested``, ``feasible``, ``bracket`` (n_steps, 2), ``final`` (the solver's final bracket
        or None) and per step ``rho``, ``eta`` (n_iter, n_filters) and ``certified``.
    """
    b = _parse_bisection(iterates, bracket, params_of, certified_of, midpoint)
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax_b, ax_w, ax_r, ax_e = fig.subplots(4, 1, height_ratios=[1.2, 0.8, 1.0, 1.0])
        _draw_bracket_panel(ax_b, b)
        _draw_width_panel(ax_w, b, rtol, ax_b.get_xlim())
        _draw_iterate_panel(ax_r, b, b.rho_runs, r"$\rho$", True, "rho")
        _draw_iterate_panel(ax_e, b, b.eta_runs, r"$\eta$", False, "eta")
        fig.suptitle(title or "CCCP inside the bisection on alpha", fontsize=10)
        _finish(fig)
        return Plotted(fig, {"tested": b.tested, "feasible": b.feasible, "bracket": b.bracket, "final": b.final,
                             "rho": b.rho_runs, "eta": b.eta_runs, "certified": b.certified_runs})


def _symlog_threshold(values: np.ndarray) -> float:
    """A linear threshold for a symlog axis: a power of ten near the small end of |values|."""
    a = np.abs(values[np.isfinite(values)])
    a = a[a > 0]
    if a.size == 0:
        return 1.0
    small = max(float(np.percentile(a, 2)), float(a.max()) * 1e-8)
    return 10.0 ** math.floor(math.log10(small))


@shared_parameters(title=_TITLE)
def draw_margin_map(freq_hz, margins, *, title=None, panel_in=(8.0, 2.2)) -> Plotted:
    """Exact constraint margins over the grid, one panel per constraint, one curve per solution.

    The y axis is symmetric-logarithmic, so margins of 1e-6 and of 1e3 are both readable; the
    violated side (< 0) is shaded red, and each curve's smallest margin is marked and labelled
    with its value and frequency.

    Parameters
    ----------
    freq_hz : real array, shape (n_freq,)
        Grid in Hz, strictly increasing (log axis).
    margins : dict constraint -> array, or dict solution -> (dict constraint -> array)
        Margin of each constraint at each frequency, with the convention ``>= 0`` means met
        (e.g. ``|L + sigma| - r_m`` for eq. 20). NaN where a constraint does not apply
        (e.g. the Gershgorin band outside its frequency range). A solution's label is shown in
        the legend; the constraint's is the panel's title.
    {{title}}
    panel_in : (float, float)
        Width and height of one constraint's panel in inches; the figure is ``panel_in[0]`` wide
        and ``panel_in[1] * n_constraints + 0.5`` tall.

    Returns
    -------
    Plotted
        gids ``margin_{constraint}_{k}`` (solution ``k`` in the order of ``margins``); ``data``
        holds ``freq_hz`` and ``margins`` as solution -> constraint -> array (solution ``''`` when
        ``margins`` was not nested).
    """
    f = _freq(freq_hz)
    top = _label_dict(margins, "margins")
    nested = all(isinstance(v, Mapping) for v in top.values())
    if not nested and any(isinstance(v, Mapping) for v in top.values()):
        raise DataError("margins must be either constraint -> array or solution -> (constraint -> array), not mixed")
    by_solution = {k: _label_dict(v, f"margins[{k!r}]") for k, v in top.items()} if nested else {"": top}
    constraints: list[str] = []
    for sol in by_solution.values():
        for c in sol:
            if c not in constraints:
                constraints.append(c)
    data = {s: {c: _vector(v, f"margins[{s!r}][{c!r}]" if s else f"margins[{c!r}]", n=f.size, allow_nan=True)
                for c, v in sol.items()} for s, sol in by_solution.items()}
    with matplotlib.rc_context(_RC):
        fig = _new_figure((panel_in[0], panel_in[1] * len(constraints) + 0.5))
        axes = np.atleast_1d(fig.subplots(len(constraints), 1, sharex=True))
        for ax, c in zip(axes, constraints):
            vals = np.concatenate([d[c] for d in data.values() if c in d])
            if not np.any(np.isfinite(vals)):
                ax.text(0.5, 0.5, "no values (constraint not applied)", transform=ax.transAxes, ha="center")
            ax.set_xscale("log")
            lin = _symlog_threshold(vals)
            ax.set_yscale("symlog", linthresh=lin)
            for i, (s, d) in enumerate(data.items()):
                if c not in d or not np.any(np.isfinite(d[c])):
                    continue
                m = d[c]
                colour = _AFTER[i % len(_AFTER)]
                k = worst_index(m, largest=False)
                name = f"{s}: " if s else ""
                ax.plot(f, m, color=colour, lw=1.1, ls=("-", "--", "-.", ":")[i % 4], marker="o", mfc="none",
                        ms=6, markevery=[k], gid=f"margin_{c}_{i}",
                        label=f"{name}smallest {number(m[k], digits=3)}\nat {number(f[k], 'Hz')}")
            ax.axhline(0.0, color="#000000", lw=0.8)
            y0, y1 = ax.get_ylim()
            if y0 < 0:
                ax.axhspan(y0, 0.0, color="red", alpha=0.08)
                ax.set_ylim(y0, y1)
            ax.set_ylabel("margin [-]")
            ax.set_title(f"{c} (>= 0: met)", fontsize=9)
            if ax.get_legend_handles_labels()[0]:  # a 1x1 plant has no Gershgorin band: nothing to label
                ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, framealpha=0.9)
        _log_x_limits(axes[-1], f)
        axes[-1].set_xlabel("frequency [Hz]")
        fig.suptitle(title or "Exact constraint margins on the design grid", fontsize=10)
        _finish(fig)
        return Plotted(fig, {"freq_hz": f, "margins": data})


# --- the peak filter and the controller with it ---------------------------------------------------
@shared_parameters(axis_title_and_size=_AXIS_TITLE_AND_SIZE)
def draw_filter_bode(freq_hz, F, C=None, axis_name="x", *, title=None, figsize_in=(9.6, 4.6)) -> Plotted:
    """Bode diagram of the peak filter ``F`` (eq. 1) and, beside it, of ``C`` and ``C F``.

    Magnitudes in dB, phases in degrees (wrapped to [-180, 180]). Without ``C`` the figure has
    one column, half the width of ``figsize_in``.

    Parameters
    ----------
    freq_hz : real array, shape (n_freq,)
        Grid in Hz, strictly increasing (log axis).
    F : complex array, shape (n_freq,)
        The filter's response ``F(j omega)`` (the product over the axis's filters; at least 2
        finite points). Non-finite values (an undamped filter exactly on a grid point) and zeros
        are not drawn.
    C : complex array, shape (n_freq,), optional
        The fixed controller ``C_i(j omega)`` of the axis, finite; without it only the filter is
        drawn.
    {{axis_title_and_size}}

    Returns
    -------
    Plotted
        gids ``F_db``, ``F_deg``, ``C_db``, ``C_deg``, ``CF_db``, ``CF_deg``; ``data`` holds
        ``freq_hz``, ``F`` and ``C`` (when given).
    """
    f = _freq(freq_hz)
    Fv = _vector(F, "F", complex_ok=True, n=f.size, allow_nonfinite=True).astype(complex)
    Cv = None if C is None else _vector(C, "C", complex_ok=True, n=f.size).astype(complex)
    if np.sum(np.isfinite(Fv)) < 2:
        raise DataError("F has fewer than 2 finite points; expected the filter's response on the grid")
    sub = _math_sub("F", axis_name)

    data = {"freq_hz": f, "F": Fv}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in if Cv is not None else (figsize_in[0] / 2, figsize_in[1]))
        cols = 2 if Cv is not None else 1
        axes = np.atleast_2d(fig.subplots(2, cols, sharex=True).reshape(2, cols))
        series = [(0, "F", Fv, _AFTER[0], "-", f"${sub}$ (peak filter)")]
        if Cv is not None:
            data["C"] = Cv
            series += [(1, "C", Cv, _BEFORE, "--", f"${_math_sub('C', axis_name)}$ without filter"),
                       (1, "CF", Cv * Fv, _AFTER[1], "-", f"${_math_sub('C', axis_name)}{sub}$ with filter")]
        for col, gid, H, colour, ls, label in series:
            db = _db(H)
            deg = np.where(np.isfinite(db), np.degrees(np.angle(np.where(np.isfinite(H), H, 1.0))), np.nan)
            axes[0, col].plot(f, db, color=colour, ls=ls, gid=f"{gid}_db", label=label)
            axes[1, col].plot(f, deg, color=colour, ls=ls, gid=f"{gid}_deg", label=label)
        for col in range(cols):
            axes[0, col].set_xscale("log")
            axes[0, col].set_ylabel("magnitude [dB]")
            axes[1, col].set_ylabel("phase [deg]")
            axes[1, col].set_xlabel("frequency [Hz]")
            axes[1, col].set_yticks([-180, -90, 0, 90, 180])
            _log_x_limits(axes[0, col], f)
        axes[0, 0].set_title(f"peak filter ${sub}$, eq. (1)")
        if Cv is not None:
            axes[0, 1].set_title("controller without and with the filter")
            handles = axes[0, 0].get_legend_handles_labels()[0] + axes[0, 1].get_legend_handles_labels()[0]
            labels = axes[0, 0].get_legend_handles_labels()[1] + axes[0, 1].get_legend_handles_labels()[1]
            fig.legend(handles, labels, loc="outside lower center", ncol=3, framealpha=0.9)
        fig.suptitle(title or f"Bode diagram of the peak filter (axis ${_math_sub('', axis_name)}$)")
        _finish(fig)
        return Plotted(fig, data)


# --- a figure of one axes for other reports ------------------------------------------------------
def draw_on_axes(draw: Callable[[Any], Mapping | None], figsize_in: tuple[float, float] = (7.0, 3.4)) -> Plotted:
    """A figure of one axes drawn by ``draw`` in the style of this module's figures.

    The same rc settings, constrained layout, resolution and plain-text log axes as the study
    report's figures, for a figure another report draws on a given axes (the fleet report).

    Parameters
    ----------
    draw : callable
        ``draw(ax) -> dict or None``: draws on the axes and returns what it plotted.
    figsize_in : (float, float)
        Width and height of the figure in inches; at most :data:`MAX_WIDTH_IN` wide.

    Returns
    -------
    Plotted
        The figure, with ``draw``'s dict as its data.
    """
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        data = draw(fig.add_subplot())
        _finish(fig)
    return Plotted(fig, dict(data or {}))


# --- draw and save in one call ---------------------------------------------------------------
_SECTION_HEAD = re.compile(r"^(\w[\w ]*)\n-{3,}\n", re.M)


def _parameters_entries(doc: str | None) -> str:
    """The entries of a numpydoc docstring's ``Parameters`` section, flush left ('' if none)."""
    if not doc:
        return ""
    text = inspect.cleandoc(doc) + "\n"
    heads = list(_SECTION_HEAD.finditer(text))
    for k, head in enumerate(heads):
        if head.group(1) == "Parameters":
            end = heads[k + 1].start() if k + 1 < len(heads) else len(text)
            return text[head.end():end].strip("\n")
    return ""


def _draw_and_save(draw):
    """The function ``name(path, *args, dpi=DEFAULT_DPI, **kwargs)``: ``draw(*args, **kwargs)`` saved as a PNG.

    Its name is ``draw``'s without the ``draw_`` prefix; its signature is ``draw``'s with ``path``
    first and ``dpi`` keyword-only, and its docstring lists ``path``, ``draw``'s own Parameters
    entries and ``dpi``, so that ``help`` and the docstring checks see every parameter.
    """

    def save(path, *args, dpi=DEFAULT_DPI, **kwargs) -> Path:
        out = _png_path(path)  # a bad path or dpi fails before any drawing
        _check_dpi(dpi)
        return save_png(draw(*args, **kwargs), out, dpi)

    save.__name__ = draw.__name__.removeprefix("draw_")
    save.__qualname__ = save.__name__
    drawn = inspect.signature(draw)
    first = [p for p in drawn.parameters.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    rest = [p for p in drawn.parameters.values() if p.kind is p.KEYWORD_ONLY]
    save.__signature__ = inspect.Signature(
        [inspect.Parameter("path", inspect.Parameter.POSITIONAL_OR_KEYWORD), *first,
         inspect.Parameter("dpi", inspect.Parameter.KEYWORD_ONLY, default=DEFAULT_DPI), *rest],
        return_annotation="Path")
    if draw.__doc__ is not None:  # None under python -OO
        entries = "\n".join(part for part in (_PNG_PATH, _parameters_entries(draw.__doc__), _PNG_DPI) if part)
        summary = inspect.cleandoc(draw.__doc__).splitlines()[0]
        save.__doc__ = (f"Draw with :func:`{draw.__name__}` and write the PNG to ``path``; return the path.\n\n"
                        f"The figure: {summary}\n\n"
                        f"Parameters\n----------\n{entries}\n\n"
                        "Returns\n-------\npathlib.Path\n    The file written.\n\n"
                        "Raises\n------\nDataError\n    When ``path`` does not end in ``.png`` or ``dpi`` is not a "
                        "number from 50 to 600\n    (before anything is drawn).\n"
                        "DataError or DimensionError\n    When the drawing function refuses its arguments.\n"
                        "ResultsError\n    When the file cannot be written.\n")
    return save


nyquist_margins = _draw_and_save(draw_nyquist_margins)
sensitivity_vs_weight = _draw_and_save(draw_sensitivity_vs_weight)
error_time = _draw_and_save(draw_error_time)
error_spectrum = _draw_and_save(draw_error_spectrum)
bode_matrix = _draw_and_save(draw_bode_matrix)
alpha_profile = _draw_and_save(draw_alpha_profile)
cccp_history = _draw_and_save(draw_cccp_history)
margin_map = _draw_and_save(draw_margin_map)
filter_bode = _draw_and_save(draw_filter_bode)

def draw_controller_bode(freq_hz, responses: dict, axis_name: str = "x", *, title=None,
                         figsize_in=(7.2, 4.6)) -> Plotted:
    """Bode diagram of one axis's fixed controllers (magnitude in dB, phase in degrees).

    Parameters
    ----------
    freq_hz : real array, shape (n_freq,)
        Grid in Hz, strictly increasing (log axis).
    responses : dict of str to complex array (n_freq,)
        ``label -> C(j omega)``, finite, drawn in order (the first dashed grey).
    axis_name : str
        The axis, for the title.
    title : str, optional
        Instead of the default title.
    figsize_in : (float, float)
        Width and height, inches.

    Returns
    -------
    Plotted
        gids ``C<k>_db``, ``C<k>_deg`` (``k`` the position in ``responses``); ``data`` holds
        ``freq_hz`` and each response under its label.
    """
    f = np.asarray(freq_hz, dtype=float)
    if f.ndim != 1 or f.size < 2 or not np.all(np.diff(f) > 0):
        raise DataError("freq_hz must be a strictly increasing 1-D grid of >= 2 points (Hz)")
    if not responses:
        raise DataError("responses is empty; expected at least one controller's response")
    data = {"freq_hz": f}
    with matplotlib.rc_context(_RC):
        fig = _new_figure(figsize_in)
        ax_db, ax_deg = fig.subplots(2, 1, sharex=True)
        for k, (label, H) in enumerate(responses.items()):
            H = np.asarray(H, dtype=complex)
            if H.shape != f.shape or not np.all(np.isfinite(H)) or np.any(H == 0):
                raise DataError(f"response {label!r} must be finite and nonzero on the grid's {f.size} points")
            data[label] = H
            colour, ls = (_BEFORE, "--") if k == 0 else (_AFTER[(k - 1) % len(_AFTER)], "-")
            ax_db.plot(f, 20 * np.log10(np.abs(H)), color=colour, ls=ls, gid=f"C{k}_db", label=label)
            ax_deg.plot(f, np.degrees(np.angle(H)), color=colour, ls=ls, gid=f"C{k}_deg", label=label)
        ax_db.set_xscale("log")
        ax_db.set_ylabel("magnitude [dB]")
        ax_deg.set_ylabel("phase [deg]")
        ax_deg.set_xlabel("frequency [Hz]")
        ax_deg.set_yticks([-180, -90, 0, 90, 180])
        _log_x_limits(ax_db, f)
        _legend_below(fig, ax_deg, ncol=max(1, len(responses)))
        fig.suptitle(title or f"fixed controller of axis {axis_name}: rule start and designed")
        _finish(fig)
    return Plotted(fig, data)
