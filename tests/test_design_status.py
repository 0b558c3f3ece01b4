"""The solver-status vocabulary (casapeak.design.status) against the solvers' own status lists."""

import clarabel
import cvxpy as cp

from casapeak.design import status


def test_every_clarabel_status_is_mapped_and_solved_ones_are_accepted():
    # clarabel.SolverStatus lists its statuses; each has a word, and only Solved/AlmostSolved are SOLVED
    names = [n for n in dir(clarabel.SolverStatus) if not n.startswith("_") and n[0].isupper()]
    assert set(names) <= set(status.CLARABEL_STATUS), set(names) - set(status.CLARABEL_STATUS)
    solved = {n for n in names if status.from_clarabel(getattr(clarabel.SolverStatus, n)) in status.SOLVED}
    assert solved == {"Solved", "AlmostSolved"}
    assert status.from_clarabel("PrimalInfeasible") == status.INFEASIBLE


def test_ipopt_and_cvxpy_words():
    assert status.from_ipopt("Solve_Succeeded") == status.OPTIMAL
    assert status.from_ipopt("Solved_To_Acceptable_Level") == status.OPTIMAL_INACCURATE
    assert status.from_ipopt("Maximum_Iterations_Exceeded") == status.ITERATION_LIMIT
    assert status.from_ipopt("Infeasible_Problem_Detected") == status.INFEASIBLE
    assert status.from_ipopt("something new") == status.SOLVER_ERROR and status.from_ipopt(None) == status.NOT_RUN
    # the vocabulary's words are cvxpy's own
    for word in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED,
                 cp.UNBOUNDED_INACCURATE, cp.USER_LIMIT, cp.SOLVER_ERROR):
        assert status.from_cvxpy(word) == word
    assert status.SOLVED == {cp.OPTIMAL, cp.OPTIMAL_INACCURATE}
