"""A free filter frequency in both solvers: the filter coordinates, the CCCP's convex step, the global check.

Reference case: the analytic stage loop of ``tests/analytic_design.py`` with one disturbance line
at 7.0 Hz (0.3 Hz wide) and a filter started at 6.67 Hz with w0 free in [6.0, 7.5] Hz. Measured
(IPOPT, CCCP and the exact search agree within 0.4 %): alpha 1.952e6 at f0 = 7.02 Hz, rho = 0.059,
against 1.886e6 with w0 fixed at 6.67 Hz.
"""

import numpy as np
import pytest

from analytic_design import analytic_axis, numpy_ratios, smooth_disturbance
from casapeak.design.cccp import CCCPSolver
from casapeak.design.global_check import exact_maximum
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import PeakFilterSpec
from casapeak.frd import paper_grid_rad_s


def _disturbance():
    return smooth_disturbance(paper_grid_rad_s(), f0=7.0, width_hz=0.3)


@pytest.fixture(scope="module")
def free():
    ap = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True, freq_bounds_hz=(6.0, 7.5))], d=_disturbance())
    return {"ap": ap, "nlp": NLPSolver(ap).solve(), "cccp": CCCPSolver(ap).solve(), "exact": exact_maximum(ap)}


def test_filter_coordinates_are_the_polynomial_coefficients():
    ap = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True), PeakFilterSpec(13.3, free_freq=True)],
                       d=_disturbance())
    Q = ap.random_points(20, seed=3)
    X = ap.x_from_q(Q)
    np.testing.assert_allclose(ap.q_from_x(X), Q, rtol=1e-13)
    for j, spec in enumerate(ap.filters):
        w0n, rho, eta, w0 = 2 * np.pi * spec.freq_hz, Q[:, 3 * j], Q[:, 3 * j + 1] * spec.eta_max, Q[:, 3 * j + 2]
        np.testing.assert_allclose(w0n ** 2 * X[:, 3 * j], w0 ** 2, rtol=1e-13)                 # a0 = w0^2
        np.testing.assert_allclose(2 * w0n * X[:, 3 * j + 1], 2 * rho * w0, rtol=1e-13)         # a1 = 2 rho w0
        np.testing.assert_allclose(2 * w0n * spec.eta_max * X[:, 3 * j + 2], 2 * eta * w0, rtol=1e-13, atol=1e-30)
    # the chain rule of the CCCP's step against central differences of q_from_x
    q = Q[1]
    D = ap.dq_dx(q, 1)
    x = ap.x_from_q(q)
    for i in range(3):
        h = 1e-6 * max(abs(x[3 + i]), 1e-3)
        xp, xm = x.copy(), x.copy()
        xp[3 + i] += h
        xm[3 + i] -= h
        np.testing.assert_allclose((ap.q_from_x(xp) - ap.q_from_x(xm))[3:6] / (2 * h), D[:, i], rtol=1e-6, atol=1e-9)


def test_multi_affine_evaluation_equals_the_symbolic_row():
    ap = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True), PeakFilterSpec(13.3, free_freq=True)],
                       d=_disturbance())
    Q = ap.random_points(6, seed=1)
    U, V = ap.batch_uv(Q)
    for k, q in enumerate(Q):
        ure, uim, vre, vim = (np.asarray(a).ravel() for a in ap._map_uv(q, ap._data_dm))
        np.testing.assert_allclose(U[:, k], ure + 1j * uim, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(V[:, k], vre + 1j * vim, rtol=1e-11, atol=1e-13)
    # and the rows are the paper's eq. (1) products: the exact ratios of a numpy reference
    params = ap.params_from_q(Q[2])
    alpha = 0.5 * ap.alpha_star(Q[2])[0] if ap.alpha_star(Q[2])[1] else 1e5
    ref = numpy_ratios(ap, params, alpha)
    r = ap.ratios(Q[2], alpha)
    assert max(v.max() for v in ref.values()) == pytest.approx(r.max(), rel=1e-9)


def test_both_solvers_move_w0_to_the_line_and_agree(free):
    nlp, cccp, opt = free["nlp"], free["cccp"], free["exact"]
    for sol in (nlp, cccp):
        assert sol.success
        assert sol.params[0]["freq_hz"] == pytest.approx(7.02, abs=0.05)       # interior, beside the 7.0 Hz line
        ref = numpy_ratios(free["ap"], sol.params, sol.alpha)
        assert max(v.max() for v in ref.values()) <= 1 + 1e-9
    assert cccp.alpha_certified == pytest.approx(nlp.alpha_certified, rel=0.01)
    assert opt.alpha == pytest.approx(nlp.alpha_certified, rel=0.01)
    assert 6.0 <= opt.params[0]["freq_hz"] <= 7.5
    fixed = CCCPSolver(analytic_axis(filters=[PeakFilterSpec(6.67)], d=_disturbance())).solve()
    assert nlp.alpha_certified >= fixed.alpha_certified * 1.02                  # measured 1.952e6 vs 1.886e6


def test_every_cccp_iterate_meets_the_bounds_and_the_stability_rows(free):
    ap, cccp = free["ap"], free["cccp"]
    lo, hi = ap.q_bounds()
    steps = [r for r in cccp.iterates if r["iteration"] >= 1 and np.isfinite(r["t"])]
    assert steps
    for r in steps:
        q = np.asarray(r["q"])
        assert np.all(q >= lo) and np.all(q <= hi)
        assert r["max_stab_ratio"] <= 1.0
        # the sensitivity merit never exceeds the linearised slack: an inner approximation
        assert r["merit"] <= r["t"] + 1e-7


def test_a_narrow_band_holds_w0_and_rho_min():
    # band [6.6, 6.7] Hz, below the 7.0 Hz line: w0 goes to the top of the band, never past it
    ap = analytic_axis(filters=[PeakFilterSpec(6.65, free_freq=True, freq_bounds_hz=(6.6, 6.7), rho_min=1e-3,
                                               rho_init=1e-3)], d=_disturbance())
    cccp = CCCPSolver(ap).solve()
    f, rho = cccp.params[0]["freq_hz"], cccp.params[0]["rho"]
    assert 6.6 <= f <= 6.7 and f == pytest.approx(6.7, abs=1e-3)
    assert 1e-3 <= rho <= 1.0
    nlp = NLPSolver(ap).solve()
    assert cccp.alpha_certified == pytest.approx(nlp.alpha_certified, rel=0.01)


def test_band_percent_sets_the_default_band_and_is_checked():
    assert PeakFilterSpec(10.0, free_freq=True, band_percent=5.0).bounds_hz == pytest.approx((9.5, 10.5))
    with pytest.raises(Exception, match="band_percent"):
        PeakFilterSpec(10.0, free_freq=True, band_percent=150.0).check((1.0, 500.0))
