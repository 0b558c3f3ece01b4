"""The registry of conditions (casapeak/design/conditions.py): a condition added through it alone is seen by
the problem's rows and check, both solvers, the report's margins, the dense check, the export's re-check and
the binding regime.

The toy condition is a modulus margin, a circle of radius ``1/Ms`` about -1 that ``L`` must stay out of:
``|1 + L| >= 1/Ms``, multiplied through by ``|Fd|``: ``(1/Ms) |Fd| <= |G Fn + Fd|`` (a stability
condition, fixed weight). Its reference margins are written out here from that definition in numpy,
sharing no code with the registry.
"""

import numpy as np
import pytest

from casapeak.design import DesignProblem, PeakFilterSpec, design, recheck, save_design
from casapeak.design.conditions import (CONDITIONS, SENSITIVITY, WINDOW, Condition, LoopData, Rows, clearance,
                                        condition, frequency_conditions, margins, row_block, window_margin)
from casapeak.design.export import filter_polynomials
from casapeak.design.problem import AxisProblem
from casapeak.exceptions import SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from analytic_design import R_M, SIGMA, analytic_axis, analytic_loop, numpy_ratios, smooth_disturbance


def modulus_condition(w0: float) -> Condition:
    """``|1 + L| >= w0`` (``w0 = 1/Ms``), the one entry a new condition needs."""
    def rows(loop: LoopData) -> Rows:
        n = np.size(loop.G)
        return Rows(np.arange(n), 1.0, 0.0, 1.0, np.full(n, w0), np.zeros(n))

    return Condition("modulus", "(T1)", "(T1')", stability=True, scales_with_alpha=False,
                     config_field="design.max_sensitivity", rows=rows)


def _registry(w0):
    return CONDITIONS + (modulus_condition(w0),)


def _loop_min_return_difference(ap, q):
    """``min |1 + L|`` over the grid at ``q`` (numpy, from eq. (1))."""
    Fn, Fd = filter_polynomials(ap.params_from_q(q), ap.omega)
    return float(np.min(np.abs(ap.variants[0].loop * Fn + Fd) / np.abs(Fd)))


def test_the_registry_has_the_papers_conditions_in_row_order():
    names = [c.name for c in CONDITIONS]
    assert names == ["circle", "gershgorin", "sensitivity", "window"]
    assert [c.equation for c in CONDITIONS] == ["(20)", "(21)", "(22)", "(30)"]
    assert [c.name for c in frequency_conditions()] == ["circle", "gershgorin", "sensitivity"]
    assert [c.stability for c in frequency_conditions()] == [True, True, False]
    assert SENSITIVITY.scales_with_alpha and not WINDOW.per_frequency
    assert window_margin(1.2, 1.0) == pytest.approx(-0.2) and window_margin(0.5, 1.0) == 0.5
    with pytest.raises(SpecificationError, match="max_ratio must be > 0"):
        window_margin(0.5, 0.0)
    with pytest.raises(SpecificationError, match="no condition 'nope'; conditions are"):
        condition("nope")


def test_an_entry_that_is_both_or_neither_stability_and_alpha_is_refused():
    rows = modulus_condition(0.5).rows
    for stab, alpha in ((True, True), (False, False)):
        with pytest.raises(SpecificationError, match="either holds the loop stable"):
            Condition("bad", "(0)", "", stability=stab, scales_with_alpha=alpha, config_field=None, rows=rows)
    with pytest.raises(SpecificationError, match="unique"):
        frequency_conditions(CONDITIONS + (CONDITIONS[0],))
    # a stability condition whose weight scales with alpha would break alpha_star's closed form
    wrong = Condition("wrong", "(0)", "", stability=True, scales_with_alpha=False, config_field=None,
                      rows=lambda lp: Rows(np.arange(2), 1.0, 0.0, 1.0, np.zeros(2), np.ones(2)))
    with pytest.raises(SpecificationError, match="must not scale with alpha"):
        row_block(wrong, LoopData(np.ones(2), np.ones(2, complex), None, None, SIGMA, R_M))


def test_the_registrys_rows_are_the_paper_definitions():
    """The default registry's margins equal (20)-(22) written out from the paper (tests/analytic_design.py)."""
    lam = np.where((paper_grid_rad_s() > 2 * np.pi * 25) & (paper_grid_rad_s() < 2 * np.pi * 100), 0.3, 0.0)
    ap = analytic_axis(lam=lam)
    params = [{"freq_hz": 6.67, "rho": 0.3, "eta": 0.0}]
    ref = numpy_ratios(ap, params, 2e5)
    Fn, Fd = filter_polynomials(params, ap.omega)
    var = ap.variants[0]
    m = margins(LoopData(ap.omega, var.loop, var.lam, ap.disturbance_abs, ap.sigma, ap.r_m), Fn, Fd, 2e5)
    band = lam > 0
    np.testing.assert_allclose(m["circle"], 1 - ref["circle"][0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(m["sensitivity"], 1 - ref["sensitivity"][0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(m["gershgorin"][band], 1 - ref["gershgorin"][0][band], rtol=1e-13, atol=1e-15)
    assert np.all(np.isnan(m["gershgorin"][~band]))
    # the same conditions in the Nyquist plane of L = G F: distances outside the circles
    L = var.loop * Fn / Fd
    d = clearance(LoopData(None, L, var.lam, ap.disturbance_abs, ap.sigma, ap.r_m), 2e5)
    np.testing.assert_allclose(d["circle"], np.abs(L + ap.sigma) - ap.r_m, rtol=1e-12)
    np.testing.assert_allclose(d["gershgorin"][band], np.abs(1 + L[band]) - lam[band] * np.abs(L[band]), rtol=1e-12)
    np.testing.assert_allclose(d["sensitivity"], np.abs(1 + L) - 2e5 * ap.disturbance_abs, rtol=1e-12)


def test_a_toy_condition_is_seen_by_the_rows_the_check_and_alpha_star():
    base = analytic_axis()
    q = base.q_from_params([{"freq_hz": 6.67, "rho": 0.5, "eta": 0.0}])
    m0 = _loop_min_return_difference(base, q)
    for w0, holds in ((0.9 * m0, True), (1.1 * m0, False)):
        ap = AxisProblem(base.name, base.omega, base.variants, base.disturbance_abs, base.filters, base.settings,
                         base.sigma, base.r_m, conditions=_registry(w0))
        assert [c.name for c in ap.conditions] == ["circle", "gershgorin", "sensitivity", "modulus"]
        toy = ap.kind_rows[-1][1]
        assert ap.kind_rows[-1][0] == "modulus" and toy.size == ap.omega.size
        assert np.all(ap.row_stability[toy]) and np.all(np.isin(toy, ap.stability_rows))
        chk = ap.check(q, 1e5)
        k = chk.worst("modulus")
        # reference: 1 - w0 / min |1 + L| (the toy's definition, numpy)
        assert k.equation == "(T1)/(T1')" and k.worst_margin == pytest.approx(1 - w0 / m0, rel=1e-9)
        a_base, _ = base.alpha_star(q)
        a_toy, ok = ap.alpha_star(q)
        assert ok is holds
        assert a_toy == (a_base if holds else 0.0)
        np.testing.assert_allclose(ap.margin_profile(q, 1e5)["modulus"].min(), 1 - w0 / m0, rtol=1e-9)


def test_a_binding_toy_condition_is_seen_by_both_solvers_the_export_recheck_and_the_report(tmp_path):
    """With ``1/Ms`` set to ``min |1 + L|`` of the filter with rho = 0.03 the toy binds: without it the
    optimum is interior at rho = 0.0589 (exact maximum of alpha_star, measured on this analytic loop),
    and a wider filter lowers ``min |1 + L|``; so both solvers must end at rho = 0.03 on the toy's circle,
    with alpha = alpha_star there (within the bisection's 1 %), and the re-check from the exported
    folder, the report's margins and the regime name it."""
    from casapeak.design.crosscheck import regime
    from casapeak.report.study_figures import constraint_margins

    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    plant, ctrl = FRD(w, p[None, None], ["F_x"], ["x"]), FRD(w, c[None, None], ["x"], ["x"])
    ap0 = DesignProblem(plant, ctrl, smooth_disturbance(w)[None], {"x": PeakFilterSpec(6.67)}).axis("x")
    q_cap, q_free = (ap0.q_from_params([{"freq_hz": 6.67, "rho": r, "eta": 1e-9}]) for r in (0.03, 0.0589))
    w0 = _loop_min_return_difference(ap0, q_cap)
    assert _loop_min_return_difference(ap0, q_free) < w0 and ap0.alpha_star(q_free)[0] > ap0.alpha_star(q_cap)[0]
    reg = _registry(w0)
    prob = DesignProblem(plant, ctrl, smooth_disturbance(w)[None], {"x": PeakFilterSpec(6.67)}, conditions=reg)
    res = design(prob)
    ax = res["x"]
    for sol in (ax.nlp, ax.cccp):
        toy = sol.check.worst("modulus")
        assert -1e-9 <= toy.worst_margin <= 1e-3       # met, and binding: the optimum sits on the toy's circle
        assert sol.params[0]["rho"] == pytest.approx(0.03, rel=0.05)
        assert sol.alpha_certified == pytest.approx(ap0.alpha_star(q_cap)[0], rel=0.01)
    assert regime(prob.axis("x"), np.asarray(ax.chosen["q"]), ax.chosen["alpha"])["kind"] == "modulus"
    save_design(tmp_path / "run", prob, res)
    chk = recheck(tmp_path / "run", conditions=reg)["x"]
    own = ax.chosen_check.worst("modulus")
    assert chk["worst"]["modulus"][0] == pytest.approx(own.worst_margin, abs=1e-9)
    assert chk["worst"]["modulus"][1] == pytest.approx(own.worst_freq_hz, rel=1e-9)
    assert "modulus" not in recheck(tmp_path / "run")["x"]["worst"]
    # the report's margins, and the exported response's re-check with the continuous filter
    Fn, Fd = filter_polynomials(ax.chosen["params"], w)
    rep = constraint_margins(p * c, np.zeros(w.size), smooth_disturbance(w), Fn, Fd, SIGMA, R_M,
                             ax.chosen["alpha"], conditions=reg)
    assert np.nanmin(rep["modulus (T1)"]) == pytest.approx(own.worst_margin, abs=1e-9)
    from casapeak.export.verify import recheck_exported

    exp = recheck_exported(tmp_path / "run", {"x": lambda om: Fn / Fd}, conditions=reg)["x"]
    assert exp["worst"]["modulus"][0] == pytest.approx(own.worst_margin, abs=1e-9)
    assert exp["designed"]["worst"]["modulus"][0] == pytest.approx(own.worst_margin, abs=1e-9)


def test_the_dense_check_checks_a_toy_stability_condition():
    from casapeak.dense_check import dense_check

    # one axis, P = 1/(m s^2) (m = 25 kg) as state space, a pure gain k as its controller: L = -k / (m w^2)
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1 / 25.0]])
    C, D = np.array([[1.0, 0.0]]), np.zeros((1, 1))
    k = 4e4

    class Gain:
        axis_order = ["x"]

        def frequency_responses(self, om):
            return np.full((1, np.size(om)), k + 0j)

    out = dense_check({"A": A, "B": B, "C": C, "D": D}, Gain(), {"x": []}, ["x"], SIGMA, R_M, (0.5, 2.0),
                      {"x": 6.4}, (1.0, 500.0), 0.0, n=400, conditions=_registry(0.5))
    L = -k / (25.0 * (2 * np.pi * np.logspace(0, np.log10(500.0), 400)) ** 2)
    row = out["axes"]["x"]
    assert row["modulus"]["margin"] == pytest.approx(1 - 0.5 / np.min(np.abs(1 + L)), rel=1e-9)
    assert row["circle"]["margin"] == pytest.approx(1 - R_M / np.min(np.abs(L + SIGMA)), rel=1e-9)
    # |1 + L| = 0 at 6.4 Hz: both circles break there, and the list of broken frequencies says so
    assert not row["holds"] and row["broken_hz"]
