"""The design's conditions, each written once: the circle (20), the Gershgorin band (21), the
sensitivity weight (22) and the scan window.

A per-frequency condition is one row shape of the symbolic problem (:mod:`casapeak.design.problem`),
multiplied through by ``Fd`` (the paper's forms (24), (26), (28)):

    W(alpha) |cu_fd Fd + cu_gfn G Fn| <= |G Fn + cv_fd Fd|,     W(alpha) = W0 + alpha W1,

with ``G = P_ii C_i`` and ``Fn``, ``Fd`` the filters' numerator and denominator (eq. 1). A
:class:`Condition` gives, for the numbers of one loop (:class:`LoopData`), the three coefficients,
the weights ``W0``, ``W1`` on the grid and the grid points where it applies (:class:`Rows`). From
that one description come

- the problem's rows (:meth:`casapeak.design.problem.AxisProblem` stacks :func:`row_block` per
  variant and condition; which rows are stability rows and which scale with alpha is read here);
- the numpy margin ``1 - W |U| / |V|`` on any FRD (:func:`margins`): the report's constraint
  margins, the export's re-check, the re-check of an exported response and the dense check.

============  ============  ==============  =========  ===================  =====================
condition     ``cu_fd``     ``cu_gfn``      ``cv_fd``  ``W0``               ``W1``
============  ============  ==============  =========  ===================  =====================
circle        1             0               ``sigma``  ``r_m``              0
gershgorin    0             1               1          ``lambda`` (band)    0
sensitivity   1             0               1          0                    ``|d|``
============  ============  ==============  =========  ===================  =====================

A stability condition (today (20) and (21)) has a fixed weight (``W1 = 0``): it enters the NLP's
stability margin factor and must hold for ``alpha_star > 0``; a condition that scales with alpha
(``W0 = 0``) is what ``alpha_star`` solves for. Every per-frequency condition is exactly one of the
two (checked when the rows are built).

The window condition is evaluated on the scan record, not per grid row (``per_frequency = False``):
the predicted peak-to-peak of the scan window with the filters over the one without is at most
``design.window_max_ratio`` (:mod:`casapeak.design.window`); :func:`window_margin` is its margin.

Adding a condition: one :class:`Condition` in :data:`CONDITIONS` (or a tuple passed as
``conditions=`` to the problem and the margin functions), its settings field, one test.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from casapeak.exceptions import SpecificationError

__all__ = ["LoopData", "Rows", "Condition", "CIRCLE", "GERSHGORIN", "SENSITIVITY", "WINDOW", "CONDITIONS",
           "frequency_conditions", "stability_conditions", "condition", "row_block", "margins",
           "alpha_limit", "clearance", "worst_margins", "window_margin"]


@dataclass(frozen=True)
class LoopData:
    """The numbers of one axis loop (one plant variant) that the conditions read, on one grid.

    Parameters
    ----------
    omega : ndarray (n_freq,) or None
        Grid, rad/s (needed for the problem's rows only).
    G : complex ndarray (n_freq,)
        ``P_ii C_i`` without peak filter (dimensionless).
    lam : ndarray (n_freq,) or None
        Interaction index (eq. 10), 0 outside the Gershgorin band; None where not known.
    d : ndarray (n_freq,) or None
        ``|d_i|`` on the grid; None where not known (off the design grid).
    sigma, r_m : float
        The margin circle (eqs. 2-3): centre ``-sigma``, radius ``r_m``.
    """

    omega: np.ndarray | None
    G: np.ndarray
    lam: np.ndarray | None
    d: np.ndarray | None
    sigma: float
    r_m: float


@dataclass(frozen=True)
class Rows:
    """One condition's rows on one loop: ``W |cu_fd Fd + cu_gfn G Fn| <= |G Fn + cv_fd Fd|``.

    Parameters
    ----------
    index : ndarray of int
        Grid points where the condition applies (a zero weight cannot bind: no row there).
    cu_fd, cu_gfn, cv_fd : float
        The coefficients of ``U`` and ``V`` (module docstring).
    w0, w1 : ndarray (n_freq,)
        ``W = w0 + alpha w1`` on the whole grid.
    """

    index: np.ndarray
    cu_fd: float
    cu_gfn: float
    cv_fd: float
    w0: np.ndarray
    w1: np.ndarray


@dataclass(frozen=True)
class Condition:
    """One condition of the design (module docstring).

    Parameters
    ----------
    name : str
        Its name in results (``'circle'``, ...): the key of checks, margins and exports.
    equation : str
        Its equation in the paper, e.g. ``'(20)'``.
    multiplied : str
        The equation of the form multiplied through by ``Fd`` (e.g. ``'(24)'``), or ``''``.
    stability : bool
        A stability condition: fixed weight, inside the NLP's stability margin factor, and
        ``alpha_star`` is 0 where it fails.
    scales_with_alpha : bool
        Its weight is ``alpha W1``: the condition ``alpha_star`` is solved from.
    config_field : str or None
        The configuration keys that set it (``design.*``), or None.
    rows : callable(LoopData) -> Rows, optional
        The rows of a per-frequency condition.
    per_frequency : bool
        False for a condition evaluated on a record, not per grid row (``evaluate``).
    evaluate : callable, optional
        The margin of a condition that is not per frequency (>= 0: met).
    """

    name: str
    equation: str
    multiplied: str
    stability: bool
    scales_with_alpha: bool
    config_field: str | None
    rows: Callable[[LoopData], Rows] | None = None
    per_frequency: bool = True
    evaluate: Callable[..., float] | None = None

    def __post_init__(self):
        if self.per_frequency and self.rows is None:
            raise SpecificationError(f"condition {self.name!r}: a per-frequency condition needs its rows function")
        if self.per_frequency and self.stability == self.scales_with_alpha:
            raise SpecificationError(f"condition {self.name!r}: a per-frequency condition either holds the loop "
                                     f"stable (fixed weight) or scales with alpha; got stability={self.stability}, "
                                     f"scales_with_alpha={self.scales_with_alpha}")
        if not self.per_frequency and self.evaluate is None:
            raise SpecificationError(f"condition {self.name!r}: a condition that is not per frequency needs its "
                                     "evaluate function")

    @property
    def equations(self) -> str:
        """``'(20)/(24)'``: the condition and its multiplied-through form."""
        return f"{self.equation}/{self.multiplied}" if self.multiplied else self.equation


def _all(loop: LoopData) -> np.ndarray:
    return np.arange(np.size(loop.G))


def _zeros(loop: LoopData) -> np.ndarray:
    return np.zeros(np.size(loop.G))


def _need(loop: LoopData, what: str, name: str) -> np.ndarray:
    x = getattr(loop, what)
    if x is None:
        raise SpecificationError(f"condition {name!r} needs the loop's {what!r} on the grid; it was not given")
    return x


def _circle_rows(loop: LoopData) -> Rows:
    # (20) |L + sigma| >= r_m, times |Fd|: r_m |Fd| <= |G Fn + sigma Fd|  (24)
    return Rows(_all(loop), 1.0, 0.0, loop.sigma, np.full(np.size(loop.G), loop.r_m), _zeros(loop))


def _gershgorin_rows(loop: LoopData) -> Rows:
    # (21) lambda |L| <= |1 + L|, times |Fd|: lambda |G Fn| <= |G Fn + Fd|  (26); only in the band,
    # where lambda carries the mask
    lam = _need(loop, "lam", "gershgorin")
    return Rows(np.nonzero(lam > 0)[0], 0.0, 1.0, 1.0, lam, _zeros(loop))


def _sensitivity_rows(loop: LoopData) -> Rows:
    # (22) alpha |d| <= |1 + L|, times |Fd|: alpha |d| |Fd| <= |G Fn + Fd|  (28)
    d = _need(loop, "d", "sensitivity")
    return Rows(np.nonzero(d > 0)[0], 1.0, 0.0, 1.0, _zeros(loop), d)


def window_margin(ratio, max_ratio: float):
    """Margin of the window condition: ``1 - ratio / max_ratio`` (>= 0: met).

    Parameters
    ----------
    ratio : float or ndarray
        Predicted peak-to-peak of the scan window with the filters over the one without
        (:meth:`casapeak.design.window.WindowLoop.ratio`, ``batch_ratio``), dimensionless.
    max_ratio : float
        ``design.window_max_ratio`` (> 0).

    Returns
    -------
    float or ndarray
        As ``ratio``.
    """
    if not (np.isfinite(max_ratio) and max_ratio > 0):
        raise SpecificationError(f"window condition: max_ratio must be > 0; got {max_ratio!r}")
    m = 1.0 - np.asarray(ratio, dtype=float) / float(max_ratio)
    return float(m) if m.ndim == 0 else m


CIRCLE = Condition("circle", "(20)", "(24)", stability=True, scales_with_alpha=False,
                   config_field="design.gain_margin_db, design.phase_margin_deg", rows=_circle_rows)
GERSHGORIN = Condition("gershgorin", "(21)", "(26)", stability=True, scales_with_alpha=False,
                       config_field="design.gershgorin_band", rows=_gershgorin_rows)
SENSITIVITY = Condition("sensitivity", "(22)", "(28)", stability=False, scales_with_alpha=True,
                        config_field=None, rows=_sensitivity_rows)
WINDOW = Condition("window", "(30)", "", stability=False, scales_with_alpha=False,
                   config_field="design.window_max_ratio", per_frequency=False, evaluate=window_margin)

#: Every condition of the design, in row order.
CONDITIONS: tuple[Condition, ...] = (CIRCLE, GERSHGORIN, SENSITIVITY, WINDOW)


def frequency_conditions(conditions: Sequence[Condition] | None = None) -> tuple[Condition, ...]:
    """The per-frequency conditions (the problem's rows), in order; default :data:`CONDITIONS`'.

    Parameters
    ----------
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`).
    """
    conds = CONDITIONS if conditions is None else tuple(conditions)
    bad = [c for c in conds if not isinstance(c, Condition)]
    if bad:
        raise SpecificationError(f"conditions must be Condition entries; got {[type(c).__name__ for c in bad]}")
    names = [c.name for c in conds]
    if len(set(names)) != len(names):
        raise SpecificationError(f"condition names must be unique; got {names}")
    return tuple(c for c in conds if c.per_frequency)


def stability_conditions(conditions: Sequence[Condition] | None = None) -> tuple[Condition, ...]:
    """The per-frequency stability conditions, in order.

    Parameters
    ----------
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`).
    """
    return tuple(c for c in frequency_conditions(conditions) if c.stability)


def condition(name: str, conditions: Sequence[Condition] | None = None) -> Condition:
    """The condition called ``name``; SpecificationError naming the ones there are.

    Parameters
    ----------
    name : str
        Its name.
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`).
    """
    conds = CONDITIONS if conditions is None else tuple(conditions)
    for c in conds:
        if c.name == name:
            return c
    raise SpecificationError(f"no condition {name!r}; conditions are {[c.name for c in conds]}")


def row_block(cond: Condition, loop: LoopData) -> tuple[np.ndarray, np.ndarray]:
    """The problem's rows of one condition on one loop: ``(index, data)``.

    ``data`` is ``(len(index), 8)``: ``[Re G, Im G, w, cu_fd, cu_gfn, cv_fd, W0, W1]`` per row
    (:attr:`casapeak.design.problem.AxisProblem.row_data`).

    Parameters
    ----------
    cond : Condition
        A per-frequency condition.
    loop : LoopData
        The loop's numbers.
    """
    if loop.omega is None:
        raise SpecificationError(f"condition {cond.name!r}: the problem's rows need the grid omega")
    r = cond.rows(loop)
    idx = np.asarray(r.index, dtype=int)
    if cond.stability and np.any(r.w1[idx] != 0):
        raise SpecificationError(f"condition {cond.name!r} is a stability condition: its weight must not scale "
                                 "with alpha (W1 = 0)")
    if cond.scales_with_alpha and np.any(r.w0[idx] != 0):
        raise SpecificationError(f"condition {cond.name!r} scales with alpha: its weight must be alpha W1 (W0 = 0)")
    block = np.empty((idx.size, 8))
    G = loop.G[idx]
    block[:, 0], block[:, 1], block[:, 2] = G.real, G.imag, loop.omega[idx]
    block[:, 3], block[:, 4], block[:, 5] = r.cu_fd, r.cu_gfn, r.cv_fd
    block[:, 6], block[:, 7] = r.w0[idx], r.w1[idx]
    return idx, block


def _comb(a: float, x: np.ndarray, b: float, y: np.ndarray) -> np.ndarray:
    """``a x + b y``, a term with a zero coefficient left out (so an infinite ``L`` at a filter pole
    on the grid does not turn a term that is not there into NaN)."""
    if b == 0:
        return a * x
    if a == 0:
        return b * y
    return a * x + b * y


def margins(loop: LoopData, Fn: np.ndarray, Fd: np.ndarray, alpha: float,
            conditions: Sequence[Condition] | None = None) -> dict[str, np.ndarray]:
    """The margin ``1 - W |U| / |V|`` of each per-frequency condition on the grid (>= 0: met).

    NaN where a condition has no row (e.g. (21) outside the Gershgorin band). With ``Fn`` the
    filter's response and ``Fd = 1`` it is the margin of a loop ``L = G F`` (an exported response).

    Parameters
    ----------
    loop : LoopData
        The loop's numbers; a condition whose inputs are None (``d`` off the design grid) must
        not be among ``conditions``.
    Fn, Fd : complex ndarray (n_freq,)
        The filters' numerator and denominator of eq. (1) on the grid
        (:func:`casapeak.design.export.filter_polynomials`).
    alpha : float
        The sensitivity weight's scale (dimensionless).
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`); only its per-frequency entries are evaluated.

    Returns
    -------
    dict of str to ndarray (n_freq,)
        By condition name, dimensionless.
    """
    gfn = loop.G * Fn
    out = {}
    for c in frequency_conditions(conditions):
        r = c.rows(loop)
        m = np.full(np.size(loop.G), np.nan)
        i = np.asarray(r.index, dtype=int)
        with np.errstate(divide="ignore", invalid="ignore"):
            W = r.w0[i] + alpha * r.w1[i]
            m[i] = 1 - W * np.abs(_comb(r.cu_fd, Fd[i], r.cu_gfn, gfn[i])) / np.abs(_comb(1.0, gfn[i], r.cv_fd, Fd[i]))
        out[c.name] = m
    return out


def alpha_limit(loop: LoopData, Fn: np.ndarray, Fd: np.ndarray,
                conditions: Sequence[Condition] | None = None) -> np.ndarray:
    """The largest alpha each grid point allows, ``|V| / (W1 |U|)`` (the conditions that scale with
    alpha solved for alpha, e.g. (22)/(28)), the least over them; NaN where none has a row.

    Parameters
    ----------
    loop : LoopData
        The loop's numbers.
    Fn, Fd : complex ndarray (n_freq,)
        As in :func:`margins`.
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`).

    Returns
    -------
    ndarray (n_freq,)
        Dimensionless; ``alpha_star`` is its minimum when the stability conditions hold.
    """
    gfn = loop.G * Fn
    out = np.full(np.size(loop.G), np.nan)
    for c in frequency_conditions(conditions):
        if not c.scales_with_alpha:
            continue
        r = c.rows(loop)
        i = np.asarray(r.index, dtype=int)
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.abs(_comb(1.0, gfn[i], r.cv_fd, Fd[i])) / (r.w1[i] * np.abs(_comb(r.cu_fd, Fd[i], r.cu_gfn, gfn[i])))
        out[i] = np.fmin(out[i], a)
    return out


def clearance(loop: LoopData, alpha: float = 0.0,
              conditions: Sequence[Condition] | None = None) -> dict[str, np.ndarray]:
    """Each condition in the Nyquist plane of ``L = G``: ``|L + cv_fd| - W |cu_fd + cu_gfn L|``
    (>= 0: met), e.g. the distance of ``L`` outside the margin circle ``|L + sigma| - r_m`` (20).

    NaN where a condition has no row.

    Parameters
    ----------
    loop : LoopData
        ``G`` is the loop with its filters, ``L`` (any 1-D shape).
    alpha : float
        The sensitivity weight's scale (dimensionless).
    conditions : sequence of Condition, optional
        A registry (default :data:`CONDITIONS`).

    Returns
    -------
    dict of str to ndarray
        By condition name, the shape of ``G``, dimensionless.
    """
    L = loop.G
    out = {}
    for c in frequency_conditions(conditions):
        r = c.rows(loop)
        i = np.asarray(r.index, dtype=int)
        m = np.full(np.size(L), np.nan)
        with np.errstate(invalid="ignore"):
            W = r.w0[i] + alpha * r.w1[i]
            m[i] = np.abs(_comb(1.0, L[i], r.cv_fd, 1.0)) - W * np.abs(_comb(r.cu_fd, 1.0, r.cu_gfn, L[i]))
        out[c.name] = m
    return out


def worst_margins(margin: dict[str, np.ndarray], freq_hz: np.ndarray,
                  worst: dict[str, list] | None = None) -> dict[str, list]:
    """``{name: [worst margin, its frequency in Hz]}``, merged into ``worst`` (lower wins).

    A condition without any finite margin stays ``[inf, nan]``.

    Parameters
    ----------
    margin : dict of str to ndarray (n_freq,)
        :func:`margins`' output.
    freq_hz : ndarray (n_freq,)
        The grid, Hz.
    worst : dict, optional
        Worst margins so far (e.g. of the other plant variants), updated in place.
    """
    worst = {} if worst is None else worst
    for name, m in margin.items():
        cur = worst.setdefault(name, [np.inf, np.nan])
        ok = np.isfinite(m)
        if ok.any():
            i = int(np.flatnonzero(ok)[np.argmin(m[ok])])
            if m[i] < cur[0]:
                cur[0], cur[1] = float(m[i]), float(freq_hz[i])
    return worst
