"""The exact near-optimal range: the rho interval where ``alpha_star(rho) >= fraction * alpha_opt``.

``alpha_star`` is the closed-form largest alpha a filter supports (eq. 28 solved for alpha; 0
where (20)/(21) fail). Along rho (filter ``j``; the other coordinates held at the optimum) the
interval around the optimum where it stays within ``1 - fraction`` of ``alpha_opt`` is found by
walking a fine log-spaced grid outwards from the optimum (in growing blocks, so a near edge costs
a few points) and locating each edge by a root search
(Brent) of ``alpha_star(rho) - fraction alpha_opt`` between the last grid point inside and the
first outside. An edge that reaches a bound of (23) is that bound. The interval always contains
the optimum, so it is never empty and never NaN.

This is the one function the design, the report and the studies use for the range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from casapeak.design.problem import AxisProblem
from casapeak.exceptions import SpecificationError

__all__ = ["RhoRange", "near_optimal_range", "near_optimal_ranges"]


@dataclass(frozen=True)
class RhoRange:
    """One filter's near-optimal rho interval.

    Attributes
    ----------
    rho_lo, rho_hi : float
        Edges of the interval (dimensionless damping of eq. 1).
    lo_at_bound, hi_at_bound : bool
        The edge is a bound of (23) (alpha stays within the fraction up to it).
    fraction : float
        ``alpha_star >= fraction * alpha_opt`` inside.
    alpha_opt : float
    """

    rho_lo: float
    rho_hi: float
    lo_at_bound: bool
    hi_at_bound: bool
    fraction: float
    alpha_opt: float

    def to_dict(self) -> dict:
        return {"rho_lo": self.rho_lo, "rho_hi": self.rho_hi, "lo_at_bound": self.lo_at_bound,
                "hi_at_bound": self.hi_at_bound, "fraction": self.fraction, "alpha_opt": self.alpha_opt}


def _alpha_along(ap: AxisProblem, q_opt: np.ndarray, k: int, rho: np.ndarray) -> np.ndarray:
    Q = np.repeat(np.asarray(q_opt, dtype=float)[None, :], np.size(rho), axis=0)
    Q[:, k] = rho
    return ap.batch_eval(Q)[0]


def _first_below(alpha_at, side: np.ndarray, level: float, block: int = 16) -> int | None:
    """Index of the first point of ``side`` where ``alpha_at`` is below ``level`` (None: nowhere).

    Evaluated in blocks growing 4x from the optimum outwards: an edge near the optimum costs a
    few points instead of the whole side of the grid. A block never leaves a single point for
    the next one (a lone point would be evaluated with its coordinates folded differently).
    """
    start = 0
    while start < side.size:
        stop = start + block if side.size - (start + block) != 1 else side.size
        below = np.nonzero(alpha_at(side[start:stop]) < level)[0]
        if below.size:
            return start + int(below[0])
        start, block = stop, 4 * block
    return None


def near_optimal_range(problem: AxisProblem, q_opt, alpha_opt: float, fraction: float = 0.99, filter_index: int = 0,
                       n_grid: int = 2000, xtol_rel: float = 1e-10) -> RhoRange:
    """The rho interval of filter ``filter_index`` around ``q_opt`` with ``alpha_star >= fraction alpha_opt``.

    Parameters
    ----------
    problem : AxisProblem
    q_opt : array (n_q,)
        The optimum (problem coordinates); the other coordinates are held there.
    alpha_opt : float
        The optimal alpha (the exact maximum, see :func:`casapeak.design.global_check.exact_maximum`).
    fraction : float in (0, 1)
        0.99: within 1 % of the optimum.
    filter_index : int
        The filter whose rho interval is sought.
    n_grid : int
        Log-spaced grid points over the rho bounds used to bracket each edge.
    xtol_rel : float
        Relative accuracy of each edge in rho.

    Returns
    -------
    RhoRange
    """
    ap = problem
    if not 0 < fraction < 1:
        raise SpecificationError(f"near_optimal_range: fraction must be in (0, 1); got {fraction!r}")
    if not (np.isfinite(alpha_opt) and alpha_opt > 0):
        raise SpecificationError(f"near_optimal_range: alpha_opt must be finite and > 0; got {alpha_opt!r}")
    if not 0 <= filter_index < len(ap.filters):
        raise SpecificationError(f"near_optimal_range: filter_index {filter_index} not in [0, {len(ap.filters)})")
    q_opt = np.asarray(q_opt, dtype=float)
    k = 3 * filter_index
    spec = ap.filters[filter_index]
    r_min, r_max = spec.rho_min, spec.rho_max
    r_opt = float(np.clip(q_opt[k], r_min, r_max))
    thr = fraction * alpha_opt
    a_opt_here = float(_alpha_along(ap, q_opt, k, np.array([r_opt]))[0])
    if a_opt_here < thr:
        raise SpecificationError(f"near_optimal_range: alpha_star at the given optimum ({a_opt_here:.6g}) is below "
                                 f"{fraction} x alpha_opt = {thr:.6g}; pass the optimum's alpha")
    grid = np.logspace(np.log10(r_min), np.log10(r_max), n_grid)
    below, above = grid[grid < r_opt], grid[grid > r_opt]

    def g(log_rho: float) -> float:
        return float(_alpha_along(ap, q_opt, k, np.array([np.exp(log_rho)]))[0]) - thr

    def edge(side: np.ndarray) -> tuple[float, bool]:
        """Walk ``side`` (ordered away from the optimum) until alpha drops below thr."""
        if side.size == 0:
            return r_opt, True
        i = _first_below(lambda rho: _alpha_along(ap, q_opt, k, rho), side, thr)
        if i is None:
            return float(side[-1]), True
        inside = r_opt if i == 0 else float(side[i - 1])
        x_in, x_out = np.log(inside), np.log(float(side[i]))
        root = brentq(g, min(x_in, x_out), max(x_in, x_out), xtol=xtol_rel, rtol=4 * np.finfo(float).eps)
        r = float(np.exp(root))
        # Brent returns a point within xtol of the sign change; keep the one inside the range
        if g(root) < 0:
            r = float(np.exp(root + (xtol_rel if x_in > x_out else -xtol_rel)))
        return r, False

    lo, lo_b = edge(below[::-1])
    hi, hi_b = edge(above)
    if below.size == 0 or r_opt <= r_min:
        lo, lo_b = r_min, True
    if above.size == 0 or r_opt >= r_max:
        hi, hi_b = r_max, True
    return RhoRange(rho_lo=float(min(lo, r_opt)), rho_hi=float(max(hi, r_opt)), lo_at_bound=bool(lo_b),
                    hi_at_bound=bool(hi_b), fraction=float(fraction), alpha_opt=float(alpha_opt))


def near_optimal_ranges(problem: AxisProblem, q_opt, alpha_opt: float, fraction: float = 0.99,
                        n_grid: int = 2000) -> list[RhoRange]:
    """:func:`near_optimal_range` for every filter of the axis (each with the others at the optimum).

    Parameters
    ----------
    problem : AxisProblem
    q_opt : array (n_q,)
        The optimum (problem coordinates).
    alpha_opt : float
        The optimal alpha.
    fraction : float in (0, 1)
        0.99: within 1 % of the optimum.
    n_grid : int
        Grid points bracketing each edge.
    """
    return [near_optimal_range(problem, q_opt, alpha_opt, fraction, j, n_grid) for j in range(len(problem.filters))]
