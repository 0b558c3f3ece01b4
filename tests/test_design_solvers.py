"""IPOPT and CCCP on problems with known answers; bracket and infeasibility detection; solver failure."""

import numpy as np
import pytest

from casapeak.design.cccp import CCCPSolver
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import AxisProblem, DesignSettings, PeakFilterSpec, Variant
from casapeak.exceptions import InfeasibleError, SolverError
from casapeak.frd import paper_grid_rad_s
from analytic_design import R_M, SIGMA, analytic_axis, numpy_ratios


# --- a problem whose optimum is known in closed form -----------------------------------------------
# Constant loop G = 0.3 e^{-j 60 deg}; |d| nonzero at two grid points only, f1 ~ 5 Hz below and
# f2 ~ 9 Hz above w0 = 6.67 Hz. With eta = 0, F = 1 + j rho k(w), k = 2 w0 w / (w0^2 - w^2), so
# alpha*(rho) = min_i |1 + G + j G rho k_i| / d_i: the minimum of two square roots of quadratics
# in rho. Its maximum over [rho_min, 1] is at an end point or at a crossing (root of a quadratic).
# The circle stays clear (distance of -sigma from the line G + t jG is 0.79 > r_m), lambda = 0.
def _closed_form_problem():
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    w0 = 2 * np.pi * 6.67
    G = 0.3 * np.exp(-1j * np.pi / 3)
    k1, k2 = int(np.argmin(abs(f - 5.0))), int(np.argmin(abs(f - 9.0)))
    d = np.zeros_like(w)
    d[k1], d[k2] = 1.2e-6, 1e-6
    ap = AxisProblem("x", w, [Variant("const", np.full(w.size, G), np.zeros_like(w), np.zeros_like(w), 50.0)],
                     d, [PeakFilterSpec(6.67)], DesignSettings(), SIGMA, R_M)
    c = 1 + G
    quad = []
    for k, dk in ((k1, d[k1]), (k2, d[k2])):
        b = 1j * G * 2 * w0 * w[k] / (w0 ** 2 - w[k] ** 2)
        # |c + rho b|^2 / dk^2 = (|b|^2 rho^2 + 2 Re(conj(c) b) rho + |c|^2) / dk^2
        quad.append(np.array([abs(b) ** 2, 2 * np.real(np.conj(c) * b), abs(c) ** 2]) / dk ** 2)
    cands = [1e-6, 1.0] + [r.real for r in np.roots(quad[0] - quad[1]) if abs(r.imag) < 1e-12 and 1e-6 < r.real < 1]
    vals = [np.sqrt(min(np.polyval(quad[0], r), np.polyval(quad[1], r))) for r in cands]
    i = int(np.argmax(vals))
    return ap, vals[i], cands[i]


def test_closed_form_optimum_nlp_and_cccp():
    ap, alpha_opt, rho_opt = _closed_form_problem()
    assert 1e-3 < rho_opt < 0.9                     # the optimum is interior (a crossing), not a bound
    nlp = NLPSolver(ap).solve()
    assert nlp.success and nlp.status == "optimal" and nlp.stats["return_status"] == "Solve_Succeeded"
    assert nlp.alpha == pytest.approx(alpha_opt, rel=1e-6)
    assert nlp.params[0]["rho"] == pytest.approx(rho_opt, rel=1e-4)
    cccp = CCCPSolver(ap).solve()
    assert cccp.success
    assert cccp.alpha <= alpha_opt * (1 + 1e-9)     # inner approximation: never above the optimum
    assert cccp.alpha >= alpha_opt * (1 - ap.settings.alpha_rtol)


# --- the analytic stage-like axis ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def axis_and_solutions():
    ap = analytic_axis()
    return ap, NLPSolver(ap).solve(), CCCPSolver(ap).solve()


def test_nlp_and_cccp_agree(axis_and_solutions):
    ap, nlp, cccp = axis_and_solutions
    assert nlp.success and cccp.success
    assert abs(nlp.alpha - cccp.alpha) / nlp.alpha <= ap.settings.alpha_rtol
    for sol in (nlp, cccp):                          # both answers hold on the exact constraints (numpy)
        ref = numpy_ratios(ap, sol.params, sol.alpha)
        assert max(r.max() for r in ref.values()) <= 1 + 1e-9


def test_every_cccp_iterate_is_feasible_on_the_exact_constraints(axis_and_solutions):
    ap, _, cccp = axis_and_solutions
    steps = [r for r in cccp.iterates if r["status"] != "start_feasible"]
    assert len(steps) >= 5
    for r in steps:
        q = np.asarray(r["q"])
        ref = numpy_ratios(ap, ap.params_from_q(q), r["alpha"])
        # (20)-(21) hold exactly at every iterate (independent numpy evaluation)
        assert ref["circle"].max() <= 1.0 and ref["gershgorin"].max() <= 1.0
        # (22) holds up to the iterate's own slack (inner approximation), exactly when declared feasible
        assert r["inner_ok"]
        assert r["merit"] <= r["merit_prev"] + 1e-9      # monotone merit
        if r["feasible"]:
            assert ref["sensitivity"].max() <= 1.0


def test_solutions_record_provenance(axis_and_solutions):
    _, nlp, cccp = axis_and_solutions
    for sol in (nlp, cccp):
        d = sol.to_dict()
        assert {"casadi", "cvxpy", "clarabel", "numpy"} <= set(d["versions"])
        assert d["settings"]["alpha_bounds"] == (1e5, 1e7) and d["wall_time_s"] > 0
    assert cccp.stats["n_conic_solves"] >= 1 and cccp.bracket["steps"] >= 5


def test_plain_bisection_without_certificates_agrees(axis_and_solutions):
    ap, nlp, _ = axis_and_solutions
    plain = CCCPSolver(ap).solve(certificates=False)
    assert plain.success
    assert abs(plain.alpha - nlp.alpha) / nlp.alpha <= 2 * ap.settings.alpha_rtol


def test_bracket_not_containing_the_optimum_is_detected_and_widened(axis_and_solutions):
    ap, nlp, _ = axis_and_solutions               # optimum ~2e6
    capped = CCCPSolver(ap).solve(alpha_bounds=(1e4, 1e5))
    assert capped.status == "upper_bound_feasible"
    assert any("does not contain the optimum" in n for n in capped.notes)
    widened = CCCPSolver(ap).solve(alpha_bounds=(1e4, 1e5), widen=True)
    assert widened.status == "converged" and widened.bracket["widenings"] == [1e6, 1e7]
    assert abs(widened.alpha - nlp.alpha) / nlp.alpha <= ap.settings.alpha_rtol


def test_infeasible_alpha_min_raises(axis_and_solutions):
    ap, _, _ = axis_and_solutions
    with pytest.raises(InfeasibleError, match="even alpha_min"):
        CCCPSolver(ap).solve(alpha_bounds=(1e8, 1e9))


def test_start_violating_the_circle_raises():
    # 12 dB / 55 deg cannot be met by the loop without peak filter (it has ~9 dB, ~48 deg)
    ap = analytic_axis(settings=DesignSettings(gm_db=12.0, pm_deg=55.0))
    from casapeak.margins import circle

    ap.sigma, ap.r_m = circle(12.0, 55.0)
    ap._build()
    with pytest.raises(InfeasibleError, match="violates the circle"):
        CCCPSolver(ap).solve()


def test_ipopt_failure_is_reported_not_silent():
    ap = analytic_axis()
    solver = NLPSolver(ap, ipopt_options={"ipopt.max_iter": 1})
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        solver.solve(multistart=2)


def test_two_filters_and_free_frequency():
    # disturbance lines at 7.0 Hz and 13.5 Hz; filter 1 starts at 6.67 Hz with w0 free, filter 2 fixed at 13.5 Hz
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.exp(-0.5 * ((f - 7.0) / 0.05) ** 2) \
        + 2e-5 * np.exp(-0.5 * ((f - 13.5) / 0.05) ** 2)
    ap = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True, freq_bounds_hz=(6.0, 7.5)),
                                PeakFilterSpec(13.5)], d=d)
    nlp = NLPSolver(ap).solve()
    assert nlp.success
    ref = numpy_ratios(ap, nlp.params, nlp.alpha)
    assert max(r.max() for r in ref.values()) <= 1 + 1e-9
    # an internal model belongs at the line: w0 moves from 6.67 Hz to the 7.0 Hz line
    assert nlp.params[0]["freq_hz"] == pytest.approx(7.0, abs=0.02)
    # block-coordinate CCCP, w0 free in filter 1's coordinates: from the paper's start it stops at
    # a local optimum (measured 1.487e6 against IPOPT's 1.967e6); from IPOPT's answer it holds it
    cccp = CCCPSolver(ap).solve()
    assert cccp.success and 6.0 <= cccp.params[0]["freq_hz"] <= 7.5 and cccp.params[1]["freq_hz"] == 13.5
    warm = CCCPSolver(ap).solve(q_start=nlp.q)
    assert warm.success and warm.alpha_certified >= nlp.alpha * (1 - 0.01)
    assert warm.params[0]["freq_hz"] == pytest.approx(7.0, abs=0.02)


def test_plant_variants_all_satisfy_the_constraints():
    single = [NLPSolver(analytic_axis(masses=(m,))).solve().alpha for m in (25.0, 31.0)]
    ap = analytic_axis(masses=(25.0, 31.0))
    both = NLPSolver(ap).solve()
    # the constraints of both variants: alpha cannot exceed either variant's own optimum
    assert both.alpha <= min(single) * (1 + 1e-6)
    ref = numpy_ratios(ap, both.params, both.alpha)
    assert all(r.max() <= 1 + 1e-9 for r in ref.values())
    assert {k.worst_variant for k in both.check.kinds} <= {"m25", "m31"}


def test_multistart_rescues_a_failed_default_start():
    # 15 IPOPT iterations are too few from rho = 1e-6 (it needs ~40) but enough from a warm start
    # near the optimum (~8): the failure is reported in the notes and the next start's answer returned
    ap = analytic_axis()
    solver = NLPSolver(ap, ipopt_options={"ipopt.max_iter": 15})
    near = ap.q_from_params([{"rho": 0.0589, "eta": 0.0}])
    sol = solver.solve(extra_starts=[near], multistart=1)
    assert sol.success and sol.iterates[0]["good"] is False and sol.iterates[1]["good"] is True
    assert any("default start failed" in n for n in sol.notes)
    assert sol.alpha == pytest.approx(NLPSolver(ap).solve().alpha, rel=1e-6)


def test_conic_solver_failure_is_an_error_not_a_number():
    # a solver cvxpy does not have: every step fails -> SolverError naming the status
    ap = analytic_axis()
    with pytest.raises(SolverError, match="conic solve failed|conic solver failed"):
        CCCPSolver(ap, solver="NO_SUCH_SOLVER").solve()


# --- integration fixes: certifiable IPOPT answers, bounds ------------------------------------------
def _stage_axis(settings):
    # the stage FMU's model source (fmus/stage_model.py) with the default controllers and a smooth
    # disturbance with a line at 6.67 Hz (the benchmark's problem)
    from casapeak.controllers import default_stage_controllers
    from casapeak.design.problem import DesignProblem
    from casapeak.frd import FRD
    from casapeak.loop import LOOP_DELAY_S
    from fmus.stage_model import linear_model
    from analytic_design import smooth_disturbance

    w = paper_grid_rad_s()
    lm = linear_model()
    P = FRD.from_state_space(lm["A"], lm["B"][:, :6], lm["C"], lm["D"][:, :6], w, inputs=lm["inputs"][:6],
                             outputs=lm["outputs"], input_delay_s=LOOP_DELAY_S)
    C = default_stage_controllers().frd(w)
    return DesignProblem(P, C, np.vstack([smooth_disturbance(w)] * 6), {"x": PeakFilterSpec(6.67)},
                         settings).axis("x")


@pytest.fixture(scope="module")
def strict_margin_axis():
    # 7 dB / 35 deg: the circle (20) is active at the optimum (about 102 Hz). IPOPT relaxes the
    # constraint bound by 1e-8, so without the tightening its point broke the exact circle by
    # ~5e-9: certified alpha 0 from every start and a SolverError (seen in studies/nlp_vs_cccp).
    return _stage_axis(DesignSettings(gm_db=7.0, pm_deg=35.0))


def test_ipopt_answer_with_the_circle_active_is_certified(strict_margin_axis):
    from casapeak.design import scan

    ap = strict_margin_axis
    sol = NLPSolver(ap).solve()
    assert sol.success and sol.status == "optimal" and sol.check.feasible
    circle = sol.check.worst("circle")
    assert 0.0 <= circle.worst_margin < 1e-5                  # active, on the feasible side
    assert sol.alpha == sol.alpha_certified
    # independent global check: a dense exact scan (2000 rho x both eta ends) finds no better point,
    # and the tightening (1e-7 relative) costs less than 1e-4 of alpha against that scan's best
    sc = scan(ap, n_rho=2000)
    assert sol.alpha >= sc.alpha.max() * (1 - 1e-4)
    assert sol.stats["stability_margin"] == 1e-7 and sol.stats["backoff"] is None


def test_back_off_moves_a_rounding_violation_to_the_feasible_side(strict_margin_axis):
    ap = strict_margin_axis
    ns = NLPSolver(ap, stability_margin=0.0)                  # IPOPT on the exact rows
    good = NLPSolver(ap).solve()
    q_start = ap.q_start()
    # a point just beyond the active circle row (away from the start): what IPOPT's rounding gives
    q_bad = np.clip(good.q + 1e-4 * (good.q - q_start), *ap.q_bounds())
    assert not ap.alpha_star(q_bad)[1]                        # precondition: (20) broken
    q_new, rec = ns.back_off(q_bad, q_start, good.alpha)
    a_new, ok = ap.alpha_star(q_new)
    assert ok and ap.check(q_new, a_new).feasible
    assert rec["t"] <= 1e-3 and abs(rec["alpha_lost_rel"]) < 1e-3     # (alpha passed: the tightened optimum)
    assert rec["alpha_certified"] == a_new
    # the solve on the exact rows ends certifiable too (margin 0: by the back-off if IPOPT's point
    # broke a row), and within 1e-4 of the tightened answer
    sol = ns.solve()
    assert sol.check.feasible and sol.alpha == pytest.approx(good.alpha, rel=1e-4)
    if sol.stats["backoff"] is not None:
        assert any("feasible side" in n for n in sol.notes)


def test_every_returned_parameter_lies_within_its_bounds():
    # rho_max = 0.01 below the optimum's rho (~0.05 for this axis) so that the bound binds; IPOPT
    # with a large bound relaxation and no projection returns rho > rho_max internally. Every
    # returned parameter must still satisfy (23), and PeakFilter (0 <= eta < rho <= 1) accept it.
    from casapeak.controllers import PeakFilter
    from casapeak.design import design_axis

    ap = analytic_axis(filters=[PeakFilterSpec(6.67, rho_max=0.01)])
    ns = NLPSolver(ap, ipopt_options={"ipopt.bound_relax_factor": 1e-3, "ipopt.honor_original_bounds": "no"})
    res = design_axis(ap, nlp_solver=ns)
    lo, hi = ap.q_bounds()
    for q, params in ((res.nlp.q, res.nlp.params), (res.cccp.q, res.cccp.params),
                      (np.asarray(res.chosen["q"]), res.chosen["params"])):
        assert np.all(q >= lo) and np.all(q <= hi)
        assert params[0]["rho"] <= 0.01 and 0.0 <= params[0]["eta"] <= 1e-9
        PeakFilter(params[0]["freq_hz"], params[0]["rho"], params[0]["eta"])
    assert res.nlp.params[0]["rho"] == pytest.approx(0.01, rel=1e-9)     # the bound binds
    assert res.nlp.check.feasible and res.cccp.check.feasible
