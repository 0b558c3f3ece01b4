"""The design problem object, on the analytic problems of ``tests/analytic_design.py`` (no FMU needed)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casapeak.design.problem import KINDS, AxisProblem, DesignProblem, DesignSettings, PeakFilterSpec, Variant
from casapeak.exceptions import DataError, DimensionError, SolverError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.margins import circle

from analytic_design import R_M, SIGMA, analytic_axis, analytic_loop, numpy_ratios, smooth_disturbance  # noqa: F401

# --- tests of the problem object ---------------------------------------------------------------


def test_circle_numbers_of_the_paper():
    # paper eqs. (2)-(3): 4 dB, 20 deg -> sigma = 0.9748, r_m = 0.3438
    w = paper_grid_rad_s(n=50)
    P, C = analytic_loop(w)
    prob = DesignProblem(FRD.from_siso(w, P, "F_x", "x"), FRD.from_siso(w, C, "e_x", "u_x"),
                         {"x": smooth_disturbance(w)}, {"x": PeakFilterSpec(6.67)})
    assert prob.sigma == pytest.approx(0.9748, abs=5e-5)
    assert prob.r_m == pytest.approx(0.3438, abs=5e-5)


def test_margins_without_circle_are_refused():
    # g cos(phi) <= 1: 2 dB (g = 1.259) and 40 deg (cos = 0.766) -> 0.964, no circle (eqs. 2-3)
    w = paper_grid_rad_s(n=50)
    P, C = analytic_loop(w)
    with pytest.raises(SpecificationError, match="no margin circle"):
        DesignProblem(FRD.from_siso(w, P), FRD.from_siso(w, C), {"y": smooth_disturbance(w)},
                      {"y": PeakFilterSpec(6.67)}, DesignSettings(gm_db=2.0, pm_deg=40.0))


def test_interaction_index_on_a_known_matrix_and_band():
    # P = [[p, a p], [b p, p]] with constant a, b: M = [[0, |a|], [|b|, 0]], spectral radius sqrt(|a b|)
    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    a, b = 0.05, 0.2
    R = np.zeros((2, 2, w.size), complex)
    R[0, 0], R[1, 1], R[0, 1], R[1, 0] = p, p, a * p, b * p
    P = FRD(w, R, ["F_x", "F_y"], ["x", "y"])
    C = FRD.diagonal(w, [c, c])
    prob = DesignProblem(P, C, np.vstack([smooth_disturbance(w)] * 2), {"x": PeakFilterSpec(6.67)},
                         crossover_hz={"x": 50.0})
    var = prob.axis("x").variants[0]
    np.testing.assert_allclose(var.lam_full, np.sqrt(a * b), rtol=1e-12)
    f = w / 2 / np.pi
    in_band = (f >= 25.0) & (f < 100.0)          # paper section 4.1: f_c/2 <= f < 2 f_c
    np.testing.assert_allclose(var.lam[in_band], np.sqrt(a * b), rtol=1e-12)
    assert np.all(var.lam[~in_band] == 0)
    assert prob.axis("x").row_kind.tolist().count(1) == int(in_band.sum())


def test_crossover_from_margins_is_used_for_the_band():
    # the analytic loop is tuned so that |P C| = 1 at 50 Hz exactly (closed form)
    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    R = np.zeros((2, 2, w.size), complex)
    R[0, 0], R[1, 1], R[0, 1], R[1, 0] = p, p, 0.1 * p, 0.1 * p
    prob = DesignProblem(FRD(w, R), FRD.diagonal(w, [c, c]), np.vstack([smooth_disturbance(w)] * 2),
                         {"y[0]": PeakFilterSpec(6.67)})
    assert prob.axis("y[0]").variants[0].crossover_hz == pytest.approx(50.0, rel=1e-3)


@settings(max_examples=25, deadline=None)
@given(rho=st.floats(1e-6, 1.0), etas=st.floats(0.0, 1.0), f0=st.floats(5.0, 9.0))
def test_symbolic_rows_equal_the_paper_definitions(rho, etas, f0):
    # casadi rows (and their affine fast path) against numpy from eqs. (20)-(22) times |Fd|
    ap = _AP_FREE
    q = ap.q_from_params([{"rho": rho, "eta": etas * 1e-9, "freq_hz": f0}])
    alpha = 1.3e6
    ratio = ap.ratios(q, alpha)
    ref = numpy_ratios(ap, ap.params_from_q(q), alpha)
    for k_i, k in enumerate(KINDS):
        rows = ap.row_kind == k_i
        if rows.any():
            np.testing.assert_allclose(ratio[rows], ref[k][0][ap.row_freq_index[rows]], rtol=1e-9)


def test_affine_fast_path_equals_the_casadi_map():
    ap = analytic_axis()
    assert ap.is_affine
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = ap.q_from_params([{"rho": 10 ** rng.uniform(-6, 0), "eta": rng.uniform(0, 1e-9)}])
        U, V = ap.uv(q)
        ure, uim, vre, vim = (np.asarray(x).ravel() for x in ap._map_uv(q, ap._data_dm))
        np.testing.assert_allclose(U, ure + 1j * uim, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(V, vre + 1j * vim, rtol=1e-10, atol=1e-14)


def test_batch_evaluation_equals_single_points_for_two_filters():
    ap = analytic_axis(filters=[PeakFilterSpec(6.67), PeakFilterSpec(13.3, free_freq=True)])
    assert not ap.is_affine
    Q = np.array([ap.q_from_params([{"rho": r, "eta": 0.0}, {"rho": 2 * r, "eta": 5e-10, "freq_hz": 13.0}])
                  for r in (1e-4, 1e-2, 0.3)])
    U, V = ap.batch_uv(Q)
    for i, q in enumerate(Q):
        Ui, Vi = ap.uv(q)
        np.testing.assert_allclose(U[:, i], Ui, rtol=1e-12)
        np.testing.assert_allclose(V[:, i], Vi, rtol=1e-12)
    ref = numpy_ratios(ap, ap.params_from_q(Q[1]), 1e6)
    np.testing.assert_allclose(ap.ratios(Q[1], 1e6)[ap.row_kind == 2], ref["sensitivity"][0], rtol=1e-9)


def test_alpha_star_is_the_closed_form_of_eq_28():
    ap = analytic_axis()
    q = ap.q_from_params([{"rho": 0.05, "eta": 0.0}])
    a, ok = ap.alpha_star(q)
    ref = numpy_ratios(ap, ap.params_from_q(q), 1.0)["sensitivity"][0]   # ratio per unit alpha
    assert ok
    assert a == pytest.approx(1.0 / ref.max(), rel=1e-9)
    assert ap.check(q, a).feasible
    assert not ap.check(q, a * 1.001).feasible


def test_paper_defaults():
    # paper section 4.1: rho_min 1e-6, eta_max 1e-9, start rho 1e-6 / eta 0, alpha in [1e5, 1e7], 1 %, 4 dB / 20 deg
    s, f = DesignSettings(), PeakFilterSpec(6.67)
    assert (s.gm_db, s.pm_deg, s.alpha_bounds, s.alpha_rtol, s.band_factors) == (4.0, 20.0, (1e5, 1e7), 0.01, (0.5, 2.0))
    assert (f.rho_min, f.eta_max, f.rho_init, f.eta_init, f.rho_max) == (1e-6, 1e-9, 1e-6, 0.0, 1.0)
    assert paper_grid_rad_s().size == 1000


@pytest.mark.parametrize("kwargs, err, text", [
    ({"filters": [PeakFilterSpec(700.0)]}, SpecificationError, "outside the design grid"),
    ({"filters": [PeakFilterSpec(6.67, eta_max=1e-5, rho_min=1e-6)]}, SpecificationError, "eta_max < rho_min"),
    ({"filters": [PeakFilterSpec(6.67, rho_init=2.0)]}, SpecificationError, "rho_init"),
    ({"filters": [PeakFilterSpec(6.67, free_freq=True, freq_bounds_hz=(7.0, 8.0))]}, SpecificationError, "contain"),
    ({"d": np.ones(999)}, DimensionError, "shape"),
    ({"d": np.full(1000, np.nan)}, DataError, "NaN"),
    ({"d": -np.ones(1000)}, DataError, "negative"),
    ({"d": np.zeros(1000)}, DataError, "zero everywhere"),
    ({"settings": DesignSettings(alpha_bounds=(1e7, 1e5))}, SpecificationError, "alpha_min < alpha_max"),
])
def test_bad_input_is_named(kwargs, err, text):
    settings_ = kwargs.pop("settings", None)
    with pytest.raises(err, match=text):
        if settings_ is not None:
            settings_.check()
        analytic_axis(**kwargs)


def test_problem_level_bad_input():
    w = paper_grid_rad_s(n=50)
    P, C = analytic_loop(w)
    Pf, Cf = FRD.from_siso(w, P, "F_x", "x"), FRD.from_siso(w, C)
    with pytest.raises(SpecificationError, match="not a plant output"):
        DesignProblem(Pf, Cf, {"z": smooth_disturbance(w)}, {"z": PeakFilterSpec(6.67)})
    with pytest.raises(SpecificationError, match="no disturbance spectrum"):
        DesignProblem(Pf, Cf, {"y": smooth_disturbance(w)}, {"x": PeakFilterSpec(6.67)})
    with pytest.raises(DimensionError, match="disturbance_abs"):
        DesignProblem(Pf, Cf, np.ones((2, 50)), {"x": PeakFilterSpec(6.67)})
    with pytest.raises(SpecificationError, match="no axis to design"):
        DesignProblem(Pf, Cf, {"x": smooth_disturbance(w)}, {})


_AP_FREE = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True, freq_bounds_hz=(5.0, 9.0))],
                         lam=np.where((paper_grid_rad_s() / 2 / np.pi > 25) & (paper_grid_rad_s() / 2 / np.pi < 100),
                                      0.05, 0.0))


@pytest.mark.parametrize("freqs", [(6.67, 13.34), (6.67, 13.34, 20.01)])
def test_multilinear_evaluation_of_several_fixed_filters_equals_the_paper_definitions(freqs):
    # Several filters with fixed w0: U, V are evaluated from multilinear coefficients taken at the
    # corners {0,1}^nf of the symbolic row. Reference: numpy_ratios (eqs. 20-22 multiplied through
    # by Fd, written from the paper's definitions) and the casadi map of the row itself.
    ap = analytic_axis(filters=[PeakFilterSpec(f) for f in freqs])
    assert ap.is_multilinear and not ap.is_affine
    rng = np.random.default_rng(3)
    Q = np.array([ap.q_from_params([{"rho": 10 ** rng.uniform(-6, 0), "eta": rng.uniform(0, 1e-9)} for _ in freqs])
                  for _ in range(6)])
    U_b, V_b = ap.batch_uv(Q)
    aU2, aV2 = ap.batch_abs2_uv(Q)
    alpha_b, stab_b = ap.batch_eval(Q)
    for i, q in enumerate(Q):
        U, V = ap.uv(q)
        ure, uim, vre, vim = (np.asarray(x).ravel() for x in ap._map_uv(q, ap._data_dm))
        np.testing.assert_allclose(U, ure + 1j * uim, rtol=1e-10, atol=1e-13 * np.abs(ure + 1j * uim).max())
        np.testing.assert_allclose(V, vre + 1j * vim, rtol=1e-10, atol=1e-13 * np.abs(vre + 1j * vim).max())
        np.testing.assert_allclose(U_b[:, i], U, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(aU2[:, i], np.abs(U) ** 2, rtol=1e-11, atol=1e-28)
        np.testing.assert_allclose(aV2[:, i], np.abs(V) ** 2, rtol=1e-11)
        ref = numpy_ratios(ap, ap.params_from_q(q), 1.0)
        np.testing.assert_allclose(ap.ratios(q, 1.0)[ap.row_kind == 0], ref["circle"][0], rtol=1e-9)
        np.testing.assert_allclose(ap.ratios(q, 1.0)[ap.row_kind == 2], ref["sensitivity"][0], rtol=1e-9)
        a, ok = ap.alpha_star(q)
        assert alpha_b[i] == pytest.approx(a if ok else 0.0, rel=1e-10)
        assert stab_b[i] == pytest.approx(1 - ref["circle"][0].max(), rel=1e-9, abs=1e-12)


def test_affine_batch_squares_equal_single_points():
    # the real-arithmetic batch path of one filter (einsum over the varying coordinates) against
    # the complex single-point evaluation and the casadi map of the row
    ap = analytic_axis()
    Q = np.array([ap.q_from_params([{"rho": r, "eta": e}]) for r in (1e-6, 1e-3, 0.2, 1.0) for e in (0.0, 1e-9)])
    aU2, aV2 = ap.batch_abs2_uv(Q)
    alpha, stab = ap.batch_eval(Q)
    for i, q in enumerate(Q):
        ure, uim, vre, vim = (np.asarray(x).ravel() for x in ap._map_uv(q, ap._data_dm))
        np.testing.assert_allclose(aU2[:, i], ure ** 2 + uim ** 2, rtol=1e-9, atol=1e-30)
        np.testing.assert_allclose(aV2[:, i], vre ** 2 + vim ** 2, rtol=1e-9)
        a, ok = ap.alpha_star(q)
        assert alpha[i] == pytest.approx(a if ok else 0.0, rel=1e-10)


def test_require_within_bounds_names_the_coordinate():
    ap = analytic_axis()
    q = ap.q_from_params([{"rho": 1.0, "eta": 0.0}])
    ap.require_within_bounds(q, "test")          # rho = rho_max exactly is inside
    q[0] = 1.00000001                           # what IPOPT's bound relaxation produced once
    with pytest.raises(SolverError, match=r"rho0 = 1\.00000001 not in \[1e-06, 1\.0\]"):
        ap.require_within_bounds(q, "test")


def test_loop_with_filters_is_g_times_the_peak_filters():
    # L F for the report: G times the product of the filters' responses, eq. (1), here through the
    # controller block PeakFilter (the time-domain code's own realisation of eq. 1)
    from casapeak.controllers import PeakFilter

    ap = analytic_axis(filters=[PeakFilterSpec(6.67, eta_max=1e-2, rho_min=0.011, rho_init=0.011),
                                PeakFilterSpec(20.0, eta_max=1e-2, rho_min=0.011, rho_init=0.011)])
    params = [{"freq_hz": 6.67, "rho": 0.05, "eta": 2e-3}, {"freq_hz": 20.0, "rho": 0.02, "eta": 1e-3}]
    L = ap.loop_with_filters(ap.q_from_params(params))
    F = np.prod([PeakFilter(p["freq_hz"], p["rho"], p["eta"]).frequency_response(ap.omega) for p in params], axis=0)
    np.testing.assert_allclose(L, ap.variants[0].loop * F, rtol=1e-12)


@pytest.mark.parametrize("ap", [_AP_FREE, analytic_axis(), analytic_axis(filters=[PeakFilterSpec(6.67),
                                                                                  PeakFilterSpec(13.34)])],
                         ids=["casadi map (free w0)", "affine", "multilinear"])
def test_some_rows_at_many_points_are_those_rows_of_all_rows(ap):
    # the exact search evaluates a few sensitivity rows at many points (an upper bound of alpha*):
    # each evaluation path must give the rows asked for, in the order asked, as the rows of the
    # full evaluation; and the bound is never below alpha* (the minimum over fewer rows)
    rng = np.random.default_rng(5)
    lo, hi = ap.q_bounds()
    Q = lo + rng.random((7, ap.n_q)) * (hi - lo)
    rows = ap.sensitivity_rows[[40, 3, 17, 200]]
    aU2, aV2 = ap.batch_abs2_uv(Q)
    sU2, sV2 = ap.batch_abs2_uv(Q, rows)
    np.testing.assert_allclose(sU2, aU2[rows], rtol=1e-12, atol=0)
    np.testing.assert_allclose(sV2, aV2[rows], rtol=1e-12, atol=0)
    alpha, _, binding = ap.batch_eval_binding(Q)
    assert np.all(ap.batch_alpha_bound(Q, rows) >= alpha)
    np.testing.assert_allclose(ap.batch_alpha_bound(Q, binding), np.sqrt(np.min(aV2[ap.sensitivity_rows] / (
        ap.row_w1[ap.sensitivity_rows, None] ** 2 * aU2[ap.sensitivity_rows]), axis=0)), rtol=1e-12)
    with pytest.raises(SpecificationError, match="sensitivity rows"):
        ap.batch_alpha_bound(Q, ap.stability_rows[:2])
