"""The upper bound over all filters' parameters (casapeak.design.global_bound) and the proved global check.

Reference: the analytic stage loop of ``tests/analytic_design.py`` with lines at 6.67 Hz and
13.34 Hz and one filter at each (w0 fixed). Measured: IPOPT 1.82493e6 at rho = (0.0531, 0.0844);
the bound proves the search's maximum within 1 % (2308 boxes).
"""

import numpy as np
import pytest

from analytic_design import analytic_axis
from casapeak.design.global_bound import bound_maximum, box_upper_bounds
from casapeak.design.global_check import compare_with_global, exact_maximum
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import PeakFilterSpec
from casapeak.frd import paper_grid_rad_s


def _two_lines(n=400):
    w = paper_grid_rad_s(n)
    f = w / 2 / np.pi
    return w, 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.exp(-0.5 * ((f - 6.67) / 0.3) ** 2) \
        + 2e-5 * np.exp(-0.5 * ((f - 13.34) / 0.3) ** 2)


@pytest.fixture(scope="module")
def two():
    from analytic_design import R_M, SIGMA, analytic_loop
    from casapeak.design.problem import AxisProblem, DesignSettings, Variant

    w, d = _two_lines()
    P, C = analytic_loop(w)
    var = Variant("plant0", P * C, np.zeros_like(w), np.zeros_like(w), 50.0)
    ap = AxisProblem("x", w, [var], d, [PeakFilterSpec(6.67), PeakFilterSpec(13.34)], DesignSettings(), SIGMA, R_M)
    return {"ap": ap, "nlp": NLPSolver(ap).solve()}


def test_the_box_bound_is_never_below_alpha_star_inside_the_box(two):
    ap = two["ap"]
    rng = np.random.default_rng(0)
    circle = ap.kind_rows[0][1]
    for _ in range(4):
        r0 = np.exp(rng.uniform(np.log(1e-6), np.log(0.5), 2))
        boxes = np.array([[[r0[0], r0[0] * rng.uniform(1.05, 3)], [r0[1], r0[1] * rng.uniform(1.05, 3)]]])
        ub = box_upper_bounds(ap, boxes, ap.sensitivity_rows, circle)[0]
        Q = np.tile(ap.q_start(), (200, 1))
        for j in range(2):
            Q[:, 3 * j] = np.exp(rng.uniform(np.log(boxes[0, j, 0]), np.log(boxes[0, j, 1]), 200))
            Q[:, 3 * j + 1] = rng.uniform(0, 1, 200)
        a = ap.batch_alpha_star(Q)
        assert np.all(a <= ub * (1 + 1e-12))
        if ub == 0:                                   # proved infeasible: no point of the box is feasible
            assert np.all(a == 0)
    # and tight: a box shrunk to a feasible point bounds it within rounding
    q = two["nlp"].q
    box = np.array([[[q[0], q[0] * (1 + 1e-9)], [q[3], q[3] * (1 + 1e-9)]]])
    qq = q.copy()
    qq[1] = qq[4] = 0.0
    assert box_upper_bounds(ap, box, ap.sensitivity_rows, circle)[0] == pytest.approx(ap.alpha_star(qq)[0], rel=1e-6)


def test_the_bound_proves_the_maximum_and_finds_it_from_a_poor_start(two):
    ap, nlp = two["ap"], two["nlp"]
    poor = ap.q_start()                                   # the paper's start: far below the maximum
    a_poor = ap.alpha_star(poor)[0]
    assert a_poor < 0.5 * nlp.alpha_certified
    g = bound_maximum(ap, a_poor, poor)
    assert g.proved and g.gap_percent <= 1.0
    assert g.alpha_lb >= nlp.alpha_certified / 1.01        # a box centre came within the tolerance
    assert g.upper_bound >= nlp.alpha_certified * (1 - 1e-9)     # a bound is never below a feasible point


def test_a_spent_budget_says_best_found_and_how_far(two):
    ap, nlp = two["ap"], two["nlp"]
    g = bound_maximum(ap, ap.alpha_star(ap.q_start())[0], ap.q_start(), n_init=6, max_boxes=60)
    assert not g.proved and "budget spent" in g.method
    assert g.upper_bound >= nlp.alpha_certified * (1 - 1e-9) and g.gap_percent > 1.0


def test_exact_maximum_of_two_filters_is_proved_and_reported_so(two):
    ap, nlp = two["ap"], two["nlp"]
    opt = exact_maximum(ap, n_rho=300, n_random=300)
    assert opt.exact and 0 <= opt.gap_percent <= 1.0
    assert opt.alpha == pytest.approx(nlp.alpha_certified, rel=1e-3)
    out = compare_with_global(opt, {"IPOPT": nlp.alpha_certified})
    assert out["passed"] and out["exact"] and "is proved within" in out["text"]
    free = analytic_axis(filters=[PeakFilterSpec(6.67, free_freq=True)])
    o2 = exact_maximum(free, n_rho=200)
    assert not o2.exact and np.isnan(o2.upper_bound)
    assert "best found" in compare_with_global(o2, {"IPOPT": o2.alpha})["text"]


def test_the_simplex_polish_moves_every_rho_at_once(two):
    from casapeak.design.global_check import _Evaluator, _polish_rhos

    ap, nlp = two["ap"], two["nlp"]
    q = np.asarray(nlp.q).copy()
    q[0] *= 1.3                              # off the optimum in both rhos
    q[3] /= 1.3
    ev = _Evaluator(ap)
    a0 = float(ev(q)[0])
    assert a0 < nlp.alpha_certified * 0.999
    q1, a1 = _polish_rhos(ev, q, a0)
    assert a1 == pytest.approx(nlp.alpha_certified, rel=1e-4) and a1 == pytest.approx(ap.alpha_star(q1)[0], rel=1e-9)
