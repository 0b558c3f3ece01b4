"""The CCCP as the paper states it (mode "paper") beside the certified variant, and what decided each test.

Reference: the analytic stage loop of ``tests/analytic_design.py`` (one line at 6.67 Hz), where
both modes end within the bisection's 1 % of IPOPT's optimum.
"""

import numpy as np
import pytest

from analytic_design import analytic_axis
from casapeak.design import cccp as cccp_module
from casapeak.design.cccp import CCCPSolver
from casapeak.design.crosscheck import cccp_outcome, one_status
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import DesignSettings
from casapeak.exceptions import SpecificationError


@pytest.fixture(scope="module")
def runs():
    ap = analytic_axis()
    cs = CCCPSolver(ap)
    starts = {"certified": [], "paper": []}
    original = cs.feasibility

    def spy(mode):
        def feasibility(alpha, q_start, *a, **k):
            starts[mode].append(np.array(q_start, dtype=float))
            return original(alpha, q_start, *a, **k)
        return feasibility

    out = {"ap": ap, "starts": starts, "nlp": NLPSolver(ap).solve()}
    for mode in ("certified", "paper"):
        cs.feasibility = spy(mode)
        out[mode] = cs.solve(mode=mode)
    cs.feasibility = original
    return out


def test_paper_mode_tests_every_alpha_from_the_paper_start(runs):
    q0 = runs["ap"].q_start()
    assert len(runs["starts"]["paper"]) >= 3
    for q in runs["starts"]["paper"]:
        np.testing.assert_array_equal(q, q0)
    # the certified variant starts later tests from the best point so far
    assert any(not np.array_equal(q, q0) for q in runs["starts"]["certified"])


def test_paper_mode_raises_alpha_ok_only_by_a_feasible_step(runs):
    sol = runs["paper"]
    dec = sol.bracket["decisions"]
    assert sol.bracket["mode"] == "paper" and sol.settings["mode"] == "paper"
    assert {d["decided_by"] for d in dec} <= {"start point", "feasible step", "infeasible"}
    feasible = [d["alpha"] for d in dec if d["feasible"]]
    # alpha_ok is the largest alpha tested feasible: no certificate moved it
    assert sol.bracket["alpha_ok"] == pytest.approx(max(feasible), rel=1e-15)
    assert sol.alpha == pytest.approx(max(feasible), rel=1e-15)
    for d in dec:                      # alpha_ok never above the alphas shown feasible so far
        assert d["alpha_ok"] <= max([x["alpha"] for x in dec[:dec.index(d) + 1] if x["feasible"]]) * (1 + 1e-15)
    assert any(d["decided_by"] == "feasible step" for d in dec)
    assert sol.bracket["alpha_ng"] / sol.bracket["alpha_ok"] - 1 <= runs["ap"].settings.alpha_rtol
    assert sol.alpha == pytest.approx(runs["nlp"].alpha_certified, rel=0.02)


def test_certified_variant_records_what_decided_each_test(runs):
    sol = runs["certified"]
    dec = sol.bracket["decisions"]
    assert len(dec) == sol.bracket["steps"] + 1            # alpha_min, alpha_max and every midpoint
    assert {d["decided_by"] for d in dec} <= {"start point", "feasible step", "certificate", "infeasible"}
    assert any(d["raised_by_certificate"] for d in dec)
    for d in dec:
        if d["decided_by"] == "certificate":
            assert not d["feasible"] and d["alpha_ok"] == pytest.approx(d["alpha_star_end"])
    assert sol.alpha_certified == pytest.approx(runs["nlp"].alpha_certified, rel=0.01)
    assert runs["paper"].alpha <= sol.alpha_certified * (1 + 1e-9)


def test_one_status_per_run(runs):
    sol = CCCPSolver(runs["ap"]).solve(mode="paper")
    out = cccp_outcome(sol, runs["nlp"].alpha_certified, 0.01)
    one_status(sol, out)
    assert sol.status == out["status"] == "converged" and sol.bracket["bisection_status"] == "converged"
    assert cccp_outcome(sol, runs["nlp"].alpha_certified, 0.01)["status"] == out["status"]   # idempotent
    # judged by the alpha its feasible steps reached: 2 % short of the optimum is stalled
    assert cccp_outcome(sol, sol.alpha * 1.02, 0.01)["status"] == "stalled"
    # not by the end point's certificate (measured: alpha 1.9456e6, alpha_star there 1.9491e6)
    assert sol.alpha < sol.alpha_certified * (1 - 1e-3)
    assert cccp_outcome(sol, sol.alpha_certified, 1e-3)["status"] == "stalled"
    with pytest.raises(SpecificationError, match="mode"):
        CCCPSolver(runs["ap"]).solve(mode="exact")


def test_inner_approximation_check_is_relative_to_the_slack():
    # a wide bracket [1e3, 1e9] makes the slack t of order 1e3 at alpha_max; the conic solver's
    # accuracy is relative, so an absolute 1e-7 on the merit would be broken by rounding alone
    ap = analytic_axis(settings=DesignSettings(alpha_bounds=(1e3, 1e9)))
    sol = CCCPSolver(ap).solve()
    steps = [r for r in sol.iterates if r["iteration"] >= 1 and np.isfinite(r["t"])]
    assert max(abs(r["t"]) for r in steps) > 10
    assert all(r["inner_ok"] for r in steps) and not any("inner-approximation" in n for n in sol.notes)
    assert cccp_module._inner_tol(5745.4) == pytest.approx(5.7454e-4)
    assert cccp_module._inner_tol(0.01) == pytest.approx(1e-7)
