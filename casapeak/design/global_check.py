"""The two-sided global check: the exact maximum of alpha over the filter parameters.

For any filter parameters ``q`` the largest alpha they support is known in closed form,
``alpha_star(q) = min_r |V_r(q)| / (|d_r| |U_r(q)|)`` over the sensitivity rows (22)/(28), or 0
when the circle (20) or Gershgorin (21) condition fails at ``q`` (:meth:`AxisProblem.batch_eval`,
one pass over the grid per point). The maximum over ``q`` is then a search in few dimensions,
done here without either solver:

- one filter: a fine 1-D search over rho (log-spaced, every eta of a small grid, every ``w0`` of
  a small grid when it is free), then a coordinate search from the best grid points, each
  coordinate refined by a bounded scalar search between its grid neighbours;
- several filters: coordinate search with multistart, from the best points of a seeded random
  sample; each coordinate in turn by a fine grid over its bounds and a bounded refinement.

A search alone can miss the maximum (with several filters a coordinate search follows one
coordinate at a time: on studies/paper_two_harmonics.toml it stopped 0.67 % below IPOPT). So with
every ``w0`` fixed the search's best is then bounded from above over all the filters' parameters
(:func:`casapeak.design.global_bound.bound_maximum`, a branch and bound on a vertex bound of the
multilinear rows); the bound's best box centre, when higher, starts one more coordinate search.
``GlobalOptimum.exact`` says whether the maximum is PROVED within the tolerance (every box's
bound at most ``1 + tol`` times it); otherwise it is the best found and ``upper_bound`` says how
far above it the exact maximum may lie (NaN with a free ``w0``: no bound).

The search never starts from a solver's answer, so it can contradict one. Its grids are
screened: the minimum over a few sensitivity rows is an upper bound of ``alpha_star`` (the
minimum over all of them is ``alpha_star``, and (20)/(21) can only lower it to 0), so a grid point
whose bound from the rows that bind at the points evaluated so far lies below
``sample_floor x`` the best value known cannot be the maximum nor a near-optimal sample, and is
not evaluated on every row (:meth:`AxisProblem.batch_alpha_bound`). Every point at or above that
level keeps its exact value: the grids' maxima, the brackets of the refinements and the samples
near the optimum are the ones the unscreened search (``sample_floor=0``) gives, for a fraction
of the evaluations (paper study: 634 points in full instead of 8326).

:func:`compare_with_global` then says for every solver answer whether its alpha lies within
``tol`` of that maximum (two-sided: an answer more than ``tol`` ABOVE it means the search missed
the maximum, and the check has not confirmed anything), and how far it falls short otherwise.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from casapeak.design.problem import AxisProblem
from casapeak.exceptions import SpecificationError

__all__ = ["GlobalOptimum", "SolverComparison", "compare_with_global", "exact_maximum"]

logger = logging.getLogger(__name__)


@dataclass
class GlobalOptimum:
    """The exact maximum of ``alpha_star`` found by :func:`exact_maximum`.

    Attributes
    ----------
    alpha : float
        ``alpha_star`` at ``q`` (exact, closed form).
    q : ndarray (n_q,)
        The maximiser in problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j [rad/s])``.
    params : list of dict
        ``[{'freq_hz', 'rho', 'eta'}]`` per filter.
    method : str
        How the maximum was searched (plain words, with the sizes).
    n_evaluations : int
        Points at which ``alpha_star`` was evaluated.
    samples_q, samples_alpha, samples_stability_margin : ndarray
        Every evaluated point, its ``alpha_star`` and its worst circle/Gershgorin margin (used by
        the tie-breaks).
    wall_time_s : float
    exact : bool
        The maximum is PROVED within the tolerance by an upper bound over all the filters'
        parameters (:mod:`casapeak.design.global_bound`); False: the best found.
    upper_bound : float
        That upper bound of the exact maximum (NaN with a free ``w0``: no bound).
    bound : dict
        :meth:`casapeak.design.global_bound.GapBound.to_dict` (empty without a bound).
    """

    alpha: float
    q: np.ndarray
    params: list[dict]
    method: str
    n_evaluations: int
    samples_q: np.ndarray = field(repr=False)
    samples_alpha: np.ndarray = field(repr=False)
    samples_stability_margin: np.ndarray = field(repr=False)
    wall_time_s: float = 0.0
    exact: bool = False
    upper_bound: float = float("nan")
    bound: dict = field(default_factory=dict)

    @property
    def gap_percent(self) -> float:
        """How far above ``alpha`` the exact maximum may lie, percent (NaN without a bound)."""
        return 100.0 * (self.upper_bound / self.alpha - 1.0) if self.alpha > 0 else float("nan")

    def to_dict(self) -> dict:
        return {"alpha": float(self.alpha), "q": np.asarray(self.q).tolist(), "params": self.params,
                "method": self.method, "n_evaluations": int(self.n_evaluations), "wall_time_s": self.wall_time_s,
                "exact": bool(self.exact), "upper_bound": float(self.upper_bound),
                "gap_percent": float(self.gap_percent), "bound": self.bound}


@dataclass
class SolverComparison:
    """One solver answer against the exact maximum.

    Attributes
    ----------
    label : str
        Which run.
    alpha : float
        Its certified alpha.
    ratio : float
        ``alpha / alpha_exact``.
    shortfall_percent : float
        ``100 (1 - ratio)``; negative when the answer lies above the search's maximum.
    within_tolerance : bool
    why : str or None
        The explanation of a shortfall.
    """

    label: str
    alpha: float
    ratio: float              # alpha / alpha_exact
    shortfall_percent: float  # 100 (1 - ratio); negative when the answer lies above the search's maximum
    within_tolerance: bool
    why: str | None

    def to_dict(self) -> dict:
        return {"label": self.label, "alpha": float(self.alpha), "ratio": float(self.ratio),
                "shortfall_percent": float(self.shortfall_percent), "within_tolerance": bool(self.within_tolerance),
                "why": self.why}


class _Evaluator:
    """``alpha_star`` at points, counting evaluations and keeping every sample.

    :meth:`screened` skips the full evaluation of points that an upper bound from a few
    sensitivity rows (the rows that set ``alpha_star`` at the points evaluated so far,
    :meth:`AxisProblem.batch_alpha_bound`) proves below a level: the search needs exact values
    only where the maximum, or a sample the near-optimal set keeps, can be.
    """

    def __init__(self, ap: AxisProblem):
        self.ap = ap
        self.lo, self.hi = ap.q_bounds()
        self.Q: list[np.ndarray] = []
        self.A: list[np.ndarray] = []
        self.S: list[np.ndarray] = []
        self.bound_rows = np.empty(0, dtype=int)
        self.n_screened = 0

    def __call__(self, Q: np.ndarray) -> np.ndarray:
        Q = np.clip(np.atleast_2d(np.asarray(Q, dtype=float)), self.lo, self.hi)
        alpha, stab, binding = self.ap.batch_eval_binding(Q)
        self.bound_rows = np.union1d(self.bound_rows, binding)
        self.Q.append(Q)
        self.A.append(alpha)
        self.S.append(stab)
        return alpha

    def screened(self, Q: np.ndarray, level: float) -> np.ndarray:
        """``alpha_star`` at ``Q`` where it may reach ``level``; ``-inf`` where the bound proves it below.

        Every point with ``alpha_star >= level`` gets its exact value (the bound is never below
        it), so the maximum over ``Q`` is exact whenever it reaches ``level``.
        """
        Q = np.clip(np.atleast_2d(np.asarray(Q, dtype=float)), self.lo, self.hi)
        if not level > 0 or self.bound_rows.size == 0:
            return self(Q)
        keep = ~(self.ap.batch_alpha_bound(Q, self.bound_rows) < level)   # NaN bound: evaluate
        self.n_screened += int(Q.shape[0] - np.count_nonzero(keep))
        out = np.full(Q.shape[0], -np.inf)
        if np.any(keep):
            out[keep] = self(Q[keep])
        return out

    @property
    def n(self) -> int:
        return int(sum(a.size for a in self.A))

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.vstack(self.Q), np.concatenate(self.A), np.concatenate(self.S)


def _coordinate_values(k: int, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """A fine grid over coordinate ``k``: log-spaced for a rho, linear for eta and w0."""
    if hi[k] <= lo[k]:
        return np.array([lo[k]])
    if k % 3 == 0:
        return np.logspace(np.log10(lo[k]), np.log10(hi[k]), n)
    return np.linspace(lo[k], hi[k], max(n // 8, 5))


def _refine_coordinate(ev: _Evaluator, q: np.ndarray, a_q: float, k: int, grid: np.ndarray,
                       floor: float) -> tuple[np.ndarray, float]:
    """Best value of coordinate ``k`` (others held): grid, then a bounded search between neighbours.

    The grid is screened at ``floor * a_q`` (:meth:`_Evaluator.screened`); when no grid point
    reaches that level the rest of the grid is evaluated too, so the grid's argmax (whose
    neighbours bracket the bounded search) is always exact.
    """
    if grid.size == 1:
        return q, a_q
    Q = np.repeat(q[None, :], grid.size, axis=0)
    Q[:, k] = grid
    level = floor * a_q
    a = ev.screened(Q, level)
    if not np.max(a) >= level:
        skipped = a == -np.inf
        a[skipped] = ev(Q[skipped])
    i = int(np.argmax(a))
    best_q, best_a = (Q[i].copy(), float(a[i])) if a[i] > a_q else (q.copy(), a_q)
    lo_i, hi_i = max(i - 1, 0), min(i + 1, grid.size - 1)
    logscale = k % 3 == 0
    x0, x1 = grid[lo_i], grid[hi_i]
    if logscale:
        x0, x1 = np.log(x0), np.log(x1)

    def neg(x: float) -> float:
        qq = best_q.copy()
        qq[k] = np.exp(x) if logscale else x
        return -float(ev(qq)[0])

    if x1 > x0:
        res = minimize_scalar(neg, bounds=(x0, x1), method="bounded",
                              options={"xatol": 1e-10 * max(1.0, abs(x1)), "maxiter": 200})
        if -res.fun > best_a:
            best_q = best_q.copy()
            best_q[k] = np.exp(res.x) if logscale else res.x
            best_q = np.clip(best_q, ev.lo, ev.hi)
            best_a = float(ev(best_q)[0])
    return best_q, best_a


def _coordinate_search(ev: _Evaluator, q: np.ndarray, n_grid: int, floor: float, max_sweeps: int = 8,
                       rtol: float = 1e-10) -> tuple[np.ndarray, float]:
    lo, hi = ev.lo, ev.hi
    a = float(ev(q)[0])
    for _ in range(max_sweeps):
        a_before = a
        for k in range(q.size):
            q, a = _refine_coordinate(ev, q, a, k, _coordinate_values(k, lo, hi, n_grid), floor)
        if a <= a_before * (1 + rtol):
            break
    return q, a


def _polish_rhos(ev: _Evaluator, q: np.ndarray, a_q: float) -> tuple[np.ndarray, float]:
    """Several filters: Nelder-Mead on every log(rho_j) at once from ``q`` (the others held).

    A coordinate search moves one rho at a time and stops on a ridge that runs across the
    coordinates (paper_two_harmonics.toml: rho1 up needs rho2 up, or the circle (20) breaks);
    the simplex follows it."""
    from scipy.optimize import minimize

    cols = np.arange(0, q.size, 3)
    lo, hi = np.log(ev.lo[cols]), np.log(ev.hi[cols])

    def neg(z: np.ndarray) -> float:
        qq = q.copy()
        qq[cols] = np.exp(np.clip(z, lo, hi))
        return -float(ev(qq)[0])

    z0 = np.log(q[cols])
    simplex = np.vstack([z0] + [z0 + np.where(np.arange(z0.size) == k, -0.05, 0.0) for k in range(z0.size)])
    res = minimize(neg, z0, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-7, "fatol": 1e-9 * a_q, "maxfev": 400})
    if -res.fun > a_q:
        qq = q.copy()
        qq[cols] = np.exp(np.clip(res.x, lo, hi))
        return np.clip(qq, ev.lo, ev.hi), float(-res.fun)
    return q, a_q


def _profile_peaks(A: np.ndarray, n: int) -> np.ndarray:
    """Flat indices (into ``A.ravel()``) of the ``n`` best local maxima along axis 0 of ``A``
    (n_rho, n_slices): one per rho index (the best slice), so the starts lie in different basins."""
    up = np.vstack([np.ones((1, A.shape[1]), bool), A[1:] > A[:-1]])
    down = np.vstack([A[:-1] >= A[1:], np.ones((1, A.shape[1]), bool)])
    rows, cols = np.nonzero(up & down)
    best: dict[int, tuple[float, int]] = {}
    for r, c in zip(rows, cols):
        if r not in best or A[r, c] > best[r][0]:
            best[r] = (float(A[r, c]), int(c))
    ranked = sorted(best.items(), key=lambda kv: -kv[1][0])[:n]
    if not ranked:                                  # a constant profile: its first point
        return np.array([0])
    return np.array([r * A.shape[1] + c for r, (_, c) in ranked])


def _one_filter_grid(ev: _Evaluator, n_rho: int, n_eta: int, n_freq: int, n_starts: int, floor: float,
                     coarse_stride: int) -> tuple[np.ndarray, str]:
    """The fine grid rho x eta x w0 of one filter and the starts of the coordinate search.

    Every ``coarse_stride``-th rho (and the last) is evaluated first; its best ``alpha_star``
    sets the screening level ``floor * best`` for the rest of the grid, so every grid point at or
    above the level gets its exact value and the grid's maximum is exact. The starts are the best
    local maxima of the profile along rho that reach the level.
    """
    Q, (_, n_eta, n_w0) = ev.ap.grid_points(n_rho, n_eta, n_freq)
    coarse_rho = np.zeros(n_rho, dtype=bool)
    coarse_rho[::coarse_stride] = True
    coarse_rho[-1] = True
    coarse = np.repeat(coarse_rho, n_eta * n_w0)
    a = np.empty(Q.shape[0])
    a[coarse] = ev(Q[coarse])
    level = floor * float(np.max(a[coarse]))
    a[~coarse] = ev.screened(Q[~coarse], level)
    peaks = _profile_peaks(a.reshape(n_rho, n_eta * n_w0), n_starts)
    peaks = peaks[a[peaks] >= level] if np.any(a[peaks] >= level) else peaks[:1]
    method = (f"fine 1-D search of the closed-form alpha*(rho, eta) over {n_rho} log-spaced rho x {n_eta} eta"
              f" x {n_w0} w0 (exact wherever alpha* may reach {floor:g} x the grid's best: elsewhere an upper "
              f"bound from the binding sensitivity rows proves it below), then coordinate refinement (bounded "
              f"scalar search) from the best {len(peaks)} local maxima of the grid profile")
    return Q[peaks], method


def _random_starts(ev: _Evaluator, ap: AxisProblem, n_random: int, n_starts: int, seed: int) -> tuple[np.ndarray, str]:
    """Several filters: a seeded random sample (rho log-uniform), all evaluated; the best points start."""
    Q = ap.random_points(n_random, seed)
    a = ev(Q)
    starts = Q[np.argsort(-a, kind="stable")[:n_starts]]
    return starts, (f"{Q.shape[0]} seeded random points (seed {seed})")


def exact_maximum(problem: AxisProblem, n_rho: int = 2000, n_eta: int = 3, n_freq: int = 21, n_random: int = 2000,
                  n_starts: int = 3, seed: int = 0, sample_floor: float = 0.99,
                  coarse_stride: int = 20, prove_tol: float | None = 0.01) -> GlobalOptimum:
    """The largest ``alpha_star`` over the filter parameters, searched in closed form (see module docstring).

    Parameters
    ----------
    problem : AxisProblem
    n_rho : int
        Points of the fine log-spaced rho grid (the 1-D search, and each rho coordinate of the
        coordinate search).
    n_eta, n_freq : int
        Grid points of eta and of a free ``w0`` in the one-filter search.
    n_starts : int
        Starts of the coordinate search: one filter, the best local maxima of the grid profile
        along rho (different basins) that reach ``sample_floor`` x the grid's best; several
        filters, the best points of the random sample.
    n_random, seed : int
        Several filters: seeded random sample size and its seed.
    sample_floor : float in [0, 1)
        Grid points proved below ``sample_floor`` x the best value known at the time (by an
        upper bound from the binding sensitivity rows) are not evaluated in full and not kept
        as samples; 0 evaluates every point. Every sample at or above it is kept, so the
        near-optimal set ``alpha >= (1 - tol) alpha_best`` is complete for
        ``tol <= 1 - sample_floor``.
    coarse_stride : int
        One filter: every ``coarse_stride``-th rho of the grid is evaluated before the rest
        (its best sets the first screening level).
    prove_tol : float or None
        Every ``w0`` fixed: bound the maximum from above and prove the result within this
        relative tolerance (:func:`casapeak.design.global_bound.bound_maximum`); None: no bound.

    Returns
    -------
    GlobalOptimum
    """
    ap = problem
    if n_rho < 10 or n_eta < 1 or n_freq < 1 or n_starts < 1 or coarse_stride < 1 or not 0 <= sample_floor < 1:
        raise SpecificationError(f"exact_maximum: need n_rho >= 10, n_eta, n_freq, n_starts, coarse_stride >= 1 and "
                                 f"0 <= sample_floor < 1; got n_rho={n_rho}, n_eta={n_eta}, n_freq={n_freq}, "
                                 f"n_starts={n_starts}, coarse_stride={coarse_stride}, sample_floor={sample_floor}")
    t0 = time.perf_counter()
    ev = _Evaluator(ap)
    nf = len(ap.filters)
    if nf == 1:
        starts, method = _one_filter_grid(ev, n_rho, n_eta, n_freq, n_starts, sample_floor, coarse_stride)
    else:
        starts, sample = _random_starts(ev, ap, n_random, n_starts, seed)
        method = (f"coordinate search with multistart over {ap.n_q} coordinates ({nf} filters): starts = the best "
                  f"{len(starts)} of {sample}; each coordinate by a {n_rho}-point grid (rho, log-spaced) or a "
                  f"coarse grid (eta, w0) and a bounded refinement")
    best_q, best_a = starts[0].copy(), -np.inf
    for q in starts:
        q, a_q = _coordinate_search(ev, q.copy(), n_rho, sample_floor)
        if a_q > best_a:
            best_q, best_a = q, a_q
    if nf >= 2 and best_a > 0:
        best_q, best_a = _polish_rhos(ev, best_q, best_a)
    exact, upper, bound = False, float("nan"), {}
    if prove_tol is not None and not any(f.free_freq for f in ap.filters) and best_a > 0:
        from casapeak.design.global_bound import bound_maximum

        gb = bound_maximum(ap, best_a, best_q, tol=prove_tol, sens_rows=ev.bound_rows)
        if gb.alpha_lb > best_a:                  # a box centre above the search's best: refine from it
            q, a_q = _coordinate_search(ev, gb.q_lb.copy(), n_rho, sample_floor)
            if a_q > best_a:
                best_q, best_a = _polish_rhos(ev, q, a_q)
        exact, upper, bound = gb.proved, max(gb.upper_bound, best_a), gb.to_dict()
        method += "; then " + gb.method
    elif prove_tol is not None:
        method += "; no upper bound with a free w0: the best found"
    samples_q, samples_a, samples_s = ev.samples()
    wall = time.perf_counter() - t0
    logger.info("axis %s: exact maximum alpha* = %.6g at %s (%d evaluations, %d points screened out, %.2f s)",
                ap.name, best_a, ap.params_from_q(best_q), ev.n, ev.n_screened, wall)
    return GlobalOptimum(alpha=float(best_a), q=best_q, params=ap.params_from_q(best_q), method=method,
                         n_evaluations=ev.n, samples_q=samples_q, samples_alpha=samples_a,
                         samples_stability_margin=samples_s, wall_time_s=wall, exact=exact, upper_bound=upper,
                         bound=bound)


def compare_with_global(optimum: GlobalOptimum, answers: Mapping[str, float], tol: float = 0.01,
                        reasons: Mapping[str, str] | None = None) -> dict:
    """Each solver's alpha against the exact maximum, two-sided.

    Parameters
    ----------
    optimum : GlobalOptimum
    answers : mapping label -> alpha
        Certified alphas of the solver runs (e.g. ``{'IPOPT from the paper's start': 8.3e5}``).
    tol : float
        Relative tolerance (1 %).
    reasons : mapping label -> str, optional
        Why a run may fall short (its status, where it stopped), used in the ``why`` text.

    Returns
    -------
    dict
        ``passed`` (every answer within ``tol`` of the maximum), ``alpha_exact``, ``tolerance``,
        ``solvers``: one :class:`SolverComparison` dict per label, and ``text``.
    """
    if not 0 < tol < 1:
        raise SpecificationError(f"compare_with_global: tol must be in (0, 1); got {tol!r}")
    a_ex = float(optimum.alpha)
    rows, texts = [], []
    for label, alpha in answers.items():
        alpha = float(alpha)
        ratio = alpha / a_ex if a_ex > 0 else float("inf")
        short = 100.0 * (1.0 - ratio) if np.isfinite(ratio) else -100.0
        ok = bool(abs(ratio - 1.0) <= tol)
        why = None
        if not ok and ratio < 1:
            why = (f"{label} ends at alpha {alpha:.6g}, {short:.3g} % below the exact maximum {a_ex:.6g} at "
                   + ", ".join(f"rho={p['rho']:.4g}" for p in optimum.params))
            if reasons and reasons.get(label):
                why += f": {reasons[label]}"
        elif not ok:
            why = (f"{label} ends at alpha {alpha:.6g}, {-short:.3g} % ABOVE the exact search's maximum {a_ex:.6g}: "
                   "the global search missed the maximum, so it confirms nothing (refine it)")
        rows.append(SolverComparison(label, alpha, ratio, short, ok, why))
        texts.append(why or f"{label} within {tol:.0%} of the exact maximum ({short:+.3g} %)")
    passed = bool(rows) and all(r.within_tolerance for r in rows)
    if optimum.exact:
        what = (f"the maximum {a_ex:.6g} is proved within {optimum.gap_percent:.3g} % of the exact maximum "
                f"(upper bound {optimum.upper_bound:.6g})")
    elif np.isfinite(optimum.upper_bound):
        what = (f"the maximum {a_ex:.6g} is the best found: the exact maximum may lie up to "
                f"{optimum.gap_percent:.3g} % above it (upper bound {optimum.upper_bound:.6g})")
    else:
        what = f"the maximum {a_ex:.6g} is the best found (no upper bound: how far from exact is not known)"
    return {"passed": passed, "alpha_exact": a_ex, "tolerance": tol, "optimum": optimum.to_dict(),
            "exact": bool(optimum.exact), "upper_bound": float(optimum.upper_bound), "maximum": what,
            "solvers": [r.to_dict() for r in rows], "text": "; ".join(texts + [what])}
