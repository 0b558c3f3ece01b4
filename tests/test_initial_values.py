"""studies/initial_values.py at reduced size, the CCCP's multistart and the mark of a local optimum."""

import numpy as np
import pytest

from analytic_design import analytic_axis
from casapeak.design.cccp import CCCPSolver
from casapeak.design.crosscheck import _SolverRuns, _mark_local_optima, local_mark
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import PeakFilterSpec


def test_the_study_runs_on_a_results_folder_and_counts_consistently(small_study, tmp_path):
    from studies import initial_values

    res = initial_values.run(tmp_path, configs=(), results=[str(small_study)], n_random=2, log=lambda m: None)
    assert (tmp_path / "initial_values.md").read_text().startswith("| problem | solver |")
    assert {s["solver"] for s in res["summary"]} == set(initial_values.SOLVERS)
    for s in res["summary"]:
        rs = [r for r in res["runs"] if r["solver"] == s["solver"]]
        assert s["starts"] == len(rs) == 1 + 4 + 2     # paper start, 4 corners (rho x eta, w0 fixed), 2 random
        assert s["reached"] == sum(r["reached"] for r in rs)
        for r in rs:
            assert r["reached"] == (r["ratio"] >= 0.99)
            assert (r["mark"] is None) == (r["ratio"] >= 0.99 or not r["feasible_start"])
            assert r["alpha"] <= s["alpha_global"] * (1 + 0.01)      # no start beats the global check by > 1 %
    # the shipped stage, one filter: every solver reaches the maximum from the paper's start
    paper = [r for r in res["runs"] if r["start"] == "paper start"]
    assert all(r["reached"] for r in paper)


def test_cccp_multistart_takes_the_best_start():
    ap = analytic_axis(filters=[PeakFilterSpec(6.67)])
    cs = CCCPSolver(ap)
    best = cs.solve_multistart(n_random=1, seed=0)
    rec = best.stats["multistart"]
    assert len(rec) == 1 + 4 + 1                                     # paper start, 2^2 corners, 1 random
    assert best.alpha_certified == pytest.approx(max(r["alpha"] for r in rec), rel=1e-12)
    assert best.alpha_certified >= cs.solve().alpha_certified


def test_a_run_far_below_the_maximum_is_never_a_bare_optimal():
    ap = analytic_axis()
    sol = NLPSolver(ap).solve()
    assert sol.status == "optimal"
    assert local_mark(sol.alpha_certified, sol.alpha_certified * 1.005, 0.01) is None
    runs = _SolverRuns(best=sol, paper_start=sol)
    restarts = [{"alpha": sol.alpha_certified, "status": "optimal"}, {"alpha": 2.0, "status": "stalled"}]
    _mark_local_optima(runs, _SolverRuns(), restarts, 3.0 * sol.alpha_certified, 0.01)
    assert sol.status.startswith("optimal (local: 66.7 % below the global check's maximum")
    assert "below_global" in sol.stats and restarts[0]["status"].startswith("optimal (local: 66.7 %")
    assert restarts[1]["status"] == "stalled"                        # a status that already says so keeps its word
    np.testing.assert_array_equal(ap.start_points(0)[0][0], ap.q_start())
