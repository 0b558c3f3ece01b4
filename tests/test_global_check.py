"""The exact search's screening: a narrow interior maximum, a solver answer above the maximum, the bound.

Reference numbers: a three-frequency problem solved by hand (``eta = 0``, so ``Fd = a`` and
``Fn = a + j b rho`` at a grid frequency ``w``, ``a = w0^2 - w^2``, ``b = 2 w0 w``; the loop
with filter is ``L = G (1 + j k rho)``, ``k = b / a``):

- at ``f1`` just below the filter frequency (``k1 = 1000``) only the sensitivity row (22)/(28)
  counts: ``alpha_1(rho) = |1 + G1 + j k1 G1 rho| / d1``, rising in rho with slope ~1 (log-log);
- at ``f2`` above it (``k2 < 0``, no disturbance there) the circle row (20)/(24) ``|L + sigma| >= r_m``
  holds until ``L2`` enters the margin circle at ``rho_c``, the smaller root of the quadratic
  ``|G2 + sigma + j k2 G2 rho|^2 = r_m^2``; ``G2`` is chosen so that the line ``L2(rho)`` heads
  for the circle's centre from just outside it, and ``k2`` so that ``rho_c`` lies just below a
  point of the search's coarse pass (its other root, where ``L2`` leaves the circle, is beyond
  ``rho = 1``).
- at ``f3`` far above it the sensitivity row of a small disturbance floor, never binding.

So ``alpha_star`` rises to ``alpha_1(rho_c)`` at ``rho = rho_c`` and is 0 above: the maximum is
interior and narrow (alpha within 1 % of it for about 1 % of rho), and the coarse pass's best
point lies more than 10 % below it. All by the quadratic formula, independent of the code.
"""

import inspect
import math

import numpy as np
import pytest

from casapeak.design import NLPSolver, design_axis
from casapeak.design.global_check import exact_maximum
from casapeak.design.near_optimal import near_optimal_range
from casapeak.design.problem import AxisProblem, DesignSettings, PeakFilterSpec, Variant, circle_condition

F0_HZ = 10.0
K1 = 1000.0                       # b / a at f1: the filter's effect on row 1 is large already at small rho
G1 = 1.0 + 0.0j
D1 = 5e-5                         # alpha* ~ 1e6, inside the paper's bracket [1e5, 1e7]
EPS_CIRCLE = 0.05                 # |G2 + sigma| = (1 + EPS) r_m: L2 starts just outside the circle
_DEFAULTS = inspect.signature(exact_maximum).parameters
N_RHO, STRIDE = _DEFAULTS["n_rho"].default, _DEFAULTS["coarse_stride"].default   # fine grid, coarse pass
SIGMA, R_M = circle_condition(4.0, 20.0)


def _freq_for_k(k):
    """Grid frequency (Hz) where ``b / a = k`` (quadratic ``k w^2 + 2 w0 w - k w0^2 = 0``, root w > 0)."""
    w0 = 2 * np.pi * F0_HZ
    w = w0 * (-1 + math.sqrt(1 + k * k)) / k if k > 0 else w0 * (1 + math.sqrt(1 + k * k)) / (-k)
    return w / (2 * np.pi)


def _line_g2():
    """``G2`` on the line through the circle's centre, ``|G2 + sigma| = (1 + EPS) r_m``: with
    ``-sigma = G2 (1 - j t)``, ``|G2 + sigma| = sigma t / sqrt(1 + t^2)``."""
    s = (1 + EPS_CIRCLE) * R_M / SIGMA
    t = s / math.sqrt(1 - s * s)
    return -SIGMA / (1 - 1j * t)


def _circle_roots(g2):
    """Roots x of ``|g2 + sigma - j g2 x|^2 = r_m^2`` (x = |k2| rho, k2 < 0)."""
    p, q = g2 + SIGMA, -1j * g2
    c2, c1, c0 = abs(q) ** 2, 2 * (p.conjugate() * q).real, abs(p) ** 2 - R_M ** 2
    disc = math.sqrt(c1 * c1 - 4 * c2 * c0)
    return (-c1 - disc) / (2 * c2), (-c1 + disc) / (2 * c2)


def _alpha_1(rho):
    return abs(1 + G1 + 1j * K1 * G1 * rho) / D1


def _narrow_problem():
    """The problem above, its ``rho_c`` and ``alpha_opt``."""
    g2 = _line_g2()
    x_c, x_e = _circle_roots(g2)
    coarse = np.logspace(-6, 0, N_RHO)[::STRIDE]
    rho_c = coarse[np.searchsorted(coarse, 0.05)] * (1 - 1e-3)    # just below a coarse point
    k2 = -x_c / rho_c
    assert x_e / -k2 > 1.0                                          # L2 leaves the circle beyond rho = 1
    f_hz = np.array([_freq_for_k(K1), _freq_for_k(k2), 20 * F0_HZ])
    g = np.array([G1, g2, 0.01 + 0.0j])
    d = np.array([D1, 0.0, 1e-12])
    var = Variant("hand", g, np.zeros(3), np.zeros(3), 2 * F0_HZ)
    ap = AxisProblem("x", 2 * np.pi * f_hz, [var], d, [PeakFilterSpec(F0_HZ)], DesignSettings(), SIGMA, R_M)
    return ap, rho_c, _alpha_1(rho_c)


def test_the_narrow_problem_is_what_the_hand_solution_says():
    ap, rho_c, alpha_opt = _narrow_problem()
    for rho in (1e-4, 0.5 * rho_c, 0.999 * rho_c):
        a_code, stable = ap.alpha_star(ap.q_from_params([{"rho": rho, "eta": 0.0}]))
        assert stable and a_code == pytest.approx(_alpha_1(rho), rel=1e-9)
    assert ap.alpha_star(ap.q_from_params([{"rho": 1.001 * rho_c, "eta": 0.0}])) == (0.0, False)
    # the premise: the coarse pass alone ends more than 10 % below the maximum, and the maximum is narrow
    coarse = np.logspace(-6, 0, N_RHO)[::STRIDE]
    best_coarse = max(_alpha_1(r) for r in coarse if r < rho_c)
    assert best_coarse < 0.9 * alpha_opt
    lo_edge = rho_c * 0.99        # alpha_1 grows at most linearly in rho, so the 99 % range is narrower
    assert _alpha_1(lo_edge) < 0.995 * alpha_opt


def test_exact_maximum_finds_a_narrow_interior_maximum_the_coarse_pass_misses():
    ap, rho_c, alpha_opt = _narrow_problem()
    opt = exact_maximum(ap)
    assert opt.alpha == pytest.approx(alpha_opt, rel=1e-7)
    assert opt.params[0]["rho"] == pytest.approx(rho_c, rel=1e-7)
    # 99 % range: from the root of alpha_1(rho) = 0.99 alpha_opt (quadratic formula) to the circle's edge
    rng = near_optimal_range(ap, opt.q, opt.alpha, fraction=0.99)
    assert rng.rho_lo == pytest.approx(_alpha_1_root(0.99 * opt.alpha), rel=1e-7)
    assert rng.rho_hi == pytest.approx(rho_c, rel=1e-7)


def _alpha_1_root(level):
    """rho where ``alpha_1(rho) = level`` (quadratic formula, the positive root)."""
    c2, c1, c0 = (K1 * abs(G1)) ** 2, 2 * K1 * (np.conj(1 + G1) * 1j * G1).real, abs(1 + G1) ** 2
    c0 -= (level * D1) ** 2
    return (-c1 + math.sqrt(c1 * c1 - 4 * c2 * c0)) / (2 * c2)


@pytest.mark.parametrize("fraction", [0.99, 0.5, 0.1])
def test_near_optimal_edges_near_and_far_from_the_maximum(fraction):
    # 0.99: the edge within the first block of the walk; 0.5 and 0.1: tens and hundreds of grid points away
    ap, rho_c, alpha_opt = _narrow_problem()
    q = ap.q_from_params([{"rho": rho_c, "eta": 0.0}])
    rng = near_optimal_range(ap, q, alpha_opt * (1 - 1e-12), fraction=fraction)
    assert rng.rho_lo == pytest.approx(_alpha_1_root(fraction * alpha_opt * (1 - 1e-12)), rel=1e-8)
    assert rng.rho_hi == pytest.approx(rho_c, rel=1e-7) and not rng.lo_at_bound and not rng.hi_at_bound


@pytest.mark.parametrize("first_out", [15, 16, 17, 80])
def test_near_optimal_edge_at_the_walks_block_boundaries(first_out):
    # near_optimal_range walks the grid below the optimum in blocks of 16, 64, ... points: an
    # edge whose first grid point outside is the last of a block, the first of the next (16, 80)
    # or just after it must be found between the right neighbours
    ap, rho_c, alpha_opt = _narrow_problem()
    grid = np.logspace(np.log10(ap.filters[0].rho_min), np.log10(ap.filters[0].rho_max), 2000)
    side = grid[grid < rho_c][::-1]
    level = math.sqrt(_alpha_1(side[first_out]) * _alpha_1(side[first_out - 1]))
    q = ap.q_from_params([{"rho": rho_c, "eta": 0.0}])
    rng = near_optimal_range(ap, q, alpha_opt * (1 - 1e-12), fraction=level / (alpha_opt * (1 - 1e-12)))
    assert side[first_out] < rng.rho_lo < side[first_out - 1]
    assert rng.rho_lo == pytest.approx(_alpha_1_root(level), rel=1e-8)


def test_screening_keeps_the_path_and_every_sample_near_the_maximum():
    ap, _, _ = _narrow_problem()
    full = exact_maximum(ap, sample_floor=0.0)         # every point evaluated in full
    fast = exact_maximum(ap)                           # screened at 0.99 x the best known
    assert fast.alpha == full.alpha and np.array_equal(fast.q, full.q)
    assert fast.n_evaluations < full.n_evaluations / 3

    def near(o):
        keep = o.samples_alpha >= 0.99 * o.alpha
        return {tuple(q) for q in o.samples_q[keep]}, np.sort(o.samples_alpha[keep])

    (q_full, a_full), (q_fast, a_fast) = near(full), near(fast)
    assert q_fast == q_full and np.array_equal(a_fast, a_full)


def test_the_bound_from_some_rows_is_never_below_alpha_star_and_is_it_at_the_binding_row():
    ap, rho_c, _ = _narrow_problem()
    rho = np.logspace(-6, 0, 300)
    Q = np.array([ap.q_from_params([{"rho": r, "eta": e}]) for r in rho for e in (0.0, 5e-10)])
    alpha, _, binding = ap.batch_eval_binding(Q)
    row_1 = ap.sensitivity_rows[:1]                    # f1's row: the binding one wherever (20) holds
    assert set(binding.tolist()) == set(row_1.tolist())
    bound = ap.batch_alpha_bound(Q, row_1)
    assert np.all(bound >= alpha)
    stable = alpha > 0
    assert np.allclose(bound[stable], alpha[stable], rtol=1e-11, atol=0)
    # the floor row alone bounds from far above: alpha* of the problem is never more than it
    far = ap.batch_alpha_bound(Q, ap.sensitivity_rows[1:])
    assert np.all(far >= alpha) and np.all(far > 100 * bound)


class _HighSolver:
    """IPOPT's answer with its alpha injected 2 % high (what a solver with a wrong certificate
    would return; the exact search must contradict it, not take it)."""

    def __init__(self, ap):
        self.real = NLPSolver(ap)

    def solve(self, **kwargs):
        s = self.real.solve(**kwargs)
        s.alpha *= 1.02
        s.alpha_certified *= 1.02
        return s


def test_a_solver_answer_above_the_exact_maximum_is_reported_as_above():
    ap, _, alpha_opt = _narrow_problem()
    res = design_axis(ap, solvers=("ipopt",), nlp_solver=_HighSolver(ap), restart=False)
    assert res.global_check["alpha_exact"] == pytest.approx(alpha_opt, rel=1e-7)
    assert not res.global_check["passed"]
    row = {r["label"]: r for r in res.global_check["solvers"]}["IPOPT"]
    assert not row["within_tolerance"] and row["shortfall_percent"] == pytest.approx(-2.0, abs=1e-3)
    assert "ABOVE" in row["why"] and any("global check failed" in n for n in res.notes)
