"""The exact global check, the exact near-optimal range, the CCCP's outcome, the bisection's step cap.

Reference numbers: a two-frequency problem solved by hand. With ``eta = 0`` each row of the
sensitivity condition (22)/(28) at a grid frequency ``w`` (``a = w0^2 - w^2``, ``b = 2 w0 w``,
``Fn = a + j b rho``, ``Fd = a``) gives

    alpha_r(rho)^2 = (|G + 1|^2 a^2 - 2 a b Im(G) rho + |G|^2 b^2 rho^2) / (d a)^2,

a quadratic in rho. One row rising in rho and one falling make an interior optimum where they
cross (the falling row turns up again at rho = 0.69, so rho = 1 is a second, lower local maximum), and the edges of the 99 % range are roots of ``alpha_r(rho)^2 = (0.99 alpha_opt)^2``:
all by the quadratic formula, independent of the code under test.
"""

import math

import numpy as np
import pytest

from casapeak.design import CCCPSolver, NLPSolver, design_axis
from casapeak.design.crosscheck import cccp_outcome
from casapeak.design.global_check import compare_with_global, exact_maximum
from casapeak.design.near_optimal import near_optimal_range
from casapeak.design.problem import AxisProblem, DesignSettings, PeakFilterSpec, Variant, circle_condition

F0_HZ = 2.0
F_HZ = np.array([1.0, 3.0])
G = np.array([3.0 - 2.0j, 0.3 - 0.3j])       # row 1 rises in rho (Im G < 0, a > 0); row 2 falls (a < 0)
RHO_CROSS = 0.3                               # d2 is chosen so that the rows cross here


def _row_quadratic(k):
    w0, w = 2 * np.pi * F0_HZ, 2 * np.pi * F_HZ[k]
    a, b = w0 ** 2 - w ** 2, 2 * w0 * w
    g = G[k]
    # coefficients of (d a)^2 alpha^2 = c2 rho^2 + c1 rho + c0
    return abs(g) ** 2 * b ** 2, -2 * a * b * g.imag, abs(g + 1) ** 2 * a ** 2, a


def _alpha_row(k, rho, d):
    c2, c1, c0, a = _row_quadratic(k)
    return math.sqrt(c2 * rho ** 2 + c1 * rho + c0) / (d * abs(a))


def _hand_problem():
    d1 = 1e-5                                  # alpha* ~ 4.5e5, inside the paper bracket [1e5, 1e7]
    c2, c1, c0, a2 = _row_quadratic(1)
    d2 = math.sqrt(c2 * RHO_CROSS ** 2 + c1 * RHO_CROSS + c0) / (abs(a2) * _alpha_row(0, RHO_CROSS, d1))
    sigma, r_m = circle_condition(4.0, 20.0)
    w = 2 * np.pi * F_HZ
    var = Variant("hand", G.copy(), np.zeros(2), np.zeros(2), 10.0)
    ap = AxisProblem("x", w, [var], np.array([d1, d2]), [PeakFilterSpec(F0_HZ)], DesignSettings(), sigma, r_m)
    return ap, (d1, d2)


def _roots(k, d, level):
    """rho where alpha_r(rho) = level (the quadratic formula)."""
    c2, c1, c0, a = _row_quadratic(k)
    c0 = c0 - (level * d * abs(a)) ** 2
    disc = math.sqrt(c1 ** 2 - 4 * c2 * c0)
    return sorted(((-c1 - disc) / (2 * c2), (-c1 + disc) / (2 * c2)))


def test_hand_problem_rows_are_the_closed_form():
    ap, (d1, d2) = _hand_problem()
    for rho in (1e-3, 0.1, RHO_CROSS, 0.9):
        a_code = ap.alpha_star(ap.q_from_params([{"rho": rho, "eta": 0.0, "freq_hz": F0_HZ}]))[0]
        assert a_code == pytest.approx(min(_alpha_row(0, rho, d1), _alpha_row(1, rho, d2)), rel=1e-10)


def test_exact_maximum_and_near_optimal_range_against_the_hand_solution():
    ap, (d1, d2) = _hand_problem()
    alpha_opt = _alpha_row(0, RHO_CROSS, d1)
    opt = exact_maximum(ap)
    assert opt.alpha == pytest.approx(alpha_opt, rel=1e-7)
    assert opt.params[0]["rho"] == pytest.approx(RHO_CROSS, rel=1e-5)
    # edges: the rising row sets the lower edge, the falling row the upper one
    lo = [r for r in _roots(0, d1, 0.99 * alpha_opt) if 0 < r < RHO_CROSS]
    hi = [r for r in _roots(1, d2, 0.99 * alpha_opt) if RHO_CROSS < r <= 1]
    assert len(lo) == 1 and len(hi) == 1
    rng = near_optimal_range(ap, opt.q, opt.alpha, fraction=0.99)
    assert rng.rho_lo == pytest.approx(lo[0], rel=1e-6) and rng.rho_hi == pytest.approx(hi[0], rel=1e-6)
    assert not rng.lo_at_bound and not rng.hi_at_bound
    assert np.isfinite([rng.rho_lo, rng.rho_hi]).all()


def test_near_optimal_range_reaching_the_bound_is_the_bound_never_nan():
    ap, (d1, _) = _hand_problem()
    # a fraction so low that the whole lower side qualifies: the edge is rho_min, flagged
    q = ap.q_from_params([{"rho": RHO_CROSS, "eta": 0.0, "freq_hz": F0_HZ}])
    alpha = ap.alpha_star(q)[0]
    rng = near_optimal_range(ap, q, alpha, fraction=_alpha_row(0, 1e-6, d1) / alpha * 0.999)
    assert rng.rho_lo == ap.filters[0].rho_min and rng.lo_at_bound


def test_global_check_fails_for_an_answer_2_percent_low_and_2_percent_high():
    ap, _ = _hand_problem()
    opt = exact_maximum(ap)
    ok = compare_with_global(opt, {"IPOPT": opt.alpha * 0.995})
    assert ok["passed"]
    low = compare_with_global(opt, {"IPOPT": opt.alpha, "CCCP": opt.alpha * 0.98}, reasons={"CCCP": "stalled"})
    assert not low["passed"]
    row = {r["label"]: r for r in low["solvers"]}["CCCP"]
    assert row["shortfall_percent"] == pytest.approx(2.0, rel=1e-9) and "stalled" in row["why"]
    high = compare_with_global(opt, {"IPOPT": opt.alpha * 1.02})
    assert not high["passed"] and "ABOVE" in high["solvers"][0]["why"]


class _LowSolver:
    """IPOPT's answer with its alpha injected 2 % low (what a solver stopping short would return)."""

    def __init__(self, ap):
        self.real = NLPSolver(ap)

    def solve(self, **kwargs):
        s = self.real.solve(**kwargs)
        s.alpha *= 0.98
        s.alpha_certified *= 0.98
        return s


def test_design_global_check_catches_an_injected_2_percent_shortfall():
    ap, _ = _hand_problem()
    fine = design_axis(ap, solvers=("ipopt",), restart=False)
    assert fine.global_check["passed"]
    res = design_axis(ap, solvers=("ipopt",), nlp_solver=_LowSolver(ap), restart=False)
    assert not res.global_check["passed"] and not res.agreement["global_check_passed"]
    row = {r["label"]: r for r in res.global_check["solvers"]}["IPOPT"]
    assert row["shortfall_percent"] == pytest.approx(2.0, abs=1e-3)
    assert any("global check failed" in n for n in res.notes)


def test_a_cccp_that_cannot_iterate_is_not_converged():
    ap, _ = _hand_problem()
    opt = exact_maximum(ap)
    # a bracket entirely below what the start point already supports: every test is feasible at
    # the start, not one CCCP step is taken, and the bisection itself reports "upper_bound_feasible"
    a_start = ap.alpha_star(ap.q_start())[0]
    low = AxisProblem("x", ap.omega, ap.variants, ap.disturbance_abs, ap.filters,
                      DesignSettings(alpha_bounds=(a_start / 100, a_start / 10)), ap.sigma, ap.r_m)
    sol = CCCPSolver(low).solve()
    out = cccp_outcome(sol, opt.alpha, 0.01)
    assert out["iterations"] == 0 and out["status"] == "never_iterated"
    res = design_axis(low, restart=False)
    assert res.cccp_paper_start_outcome["status"] == "never_iterated"
    assert res.agreement["verdict"] != "agree" and not res.agreement["within_tolerance"]


def test_bisection_tolerance_below_float_resolution_ends_at_the_step_cap():
    ap, _ = _hand_problem()
    tight = AxisProblem("x", ap.omega, ap.variants, ap.disturbance_abs, ap.filters,
                        DesignSettings(alpha_rtol=1e-300, bisection_max_steps=6), ap.sigma, ap.r_m)
    sol = CCCPSolver(tight).solve()
    assert sol.status == "bisection_step_cap"
    assert any("bisection stopped after" in n for n in sol.notes)
    assert sol.bracket["steps"] <= 6 + 1          # the cap, plus the alpha_max test


def test_design_with_a_tolerance_at_float_resolution_ends_and_checks_at_1_percent():
    # design.tolerance = 1e-300 (a valid configuration): the bisection ends at its step cap, and the
    # agreement / global check use 1 % rather than calling every answer short of 1e-300
    ap, _ = _hand_problem()
    tight = AxisProblem("x", ap.omega, ap.variants, ap.disturbance_abs, ap.filters,
                        DesignSettings(alpha_rtol=1e-300), ap.sigma, ap.r_m)
    res = design_axis(tight)
    assert res.cccp_paper_start.bracket["bisection_status"] == "bisection_step_cap"
    assert res.global_check["tolerance"] == 0.01 and res.global_check["passed"]
    # from the paper's start the CCCP ends at the lower local maximum on the bound rho = 1; one
    # status per run: the run's status is its outcome's
    assert res.cccp_paper_start_outcome["status"] == "stalled" == res.cccp_paper_start.status
    assert res.cccp_paper_start.params[0]["rho"] == pytest.approx(1.0)
    assert "a local optimum" in res.cccp_paper_start_outcome["why"]
