"""One solver-status vocabulary for the design's solvers, as cvxpy's ``settings`` statuses.

IPOPT (through casadi's ``nlpsol``: ``stats()['return_status']``) and Clarabel (directly, or
through cvxpy, which maps it already) each speak their own words; the design records and tests
these instead. The values are cvxpy's strings (readable in the JSON results), plus two for limits
cvxpy folds into ``user_limit``. The solvers' own words stay in the records beside them
(``return_status`` for IPOPT, ``solver_message`` for a conic step that raised).

The CCCP bisection's own outcomes (not a solver's) are named here too, so that no caller compares
free text.
"""

from __future__ import annotations

__all__ = ["OPTIMAL", "OPTIMAL_INACCURATE", "INFEASIBLE", "INFEASIBLE_INACCURATE", "UNBOUNDED",
           "UNBOUNDED_INACCURATE", "ITERATION_LIMIT", "TIME_LIMIT", "USER_LIMIT", "NUMERICAL_ERROR",
           "SOLVER_ERROR", "NOT_RUN", "SOLVED", "IPOPT_STATUS", "CLARABEL_STATUS", "from_ipopt", "from_clarabel",
           "from_cvxpy", "CONVERGED", "UPPER_BOUND_FEASIBLE", "BISECTION_STEP_CAP", "MAX_ITER", "STEP_FAILED",
           "CONVERGED_INFEASIBLE", "START_FEASIBLE", "BACKTRACKING_FAILED", "FEASIBLE"]

# --- solver statuses (cvxpy's words) --------------------------------------------------------------
OPTIMAL = "optimal"
OPTIMAL_INACCURATE = "optimal_inaccurate"
INFEASIBLE = "infeasible"
INFEASIBLE_INACCURATE = "infeasible_inaccurate"
UNBOUNDED = "unbounded"
UNBOUNDED_INACCURATE = "unbounded_inaccurate"
ITERATION_LIMIT = "iteration_limit"
TIME_LIMIT = "time_limit"
USER_LIMIT = "user_limit"
NUMERICAL_ERROR = "numerical_error"
SOLVER_ERROR = "solver_error"
NOT_RUN = "not_run"

#: Statuses whose point is accepted as a solution (then re-checked exactly on the full grid).
SOLVED = frozenset({OPTIMAL, OPTIMAL_INACCURATE})

#: IPOPT's ``return_status`` (IpReturnCodes_inc.h, as casadi reports them) -> the vocabulary.
IPOPT_STATUS = {
    "Solve_Succeeded": OPTIMAL,
    "Solved_To_Acceptable_Level": OPTIMAL_INACCURATE,
    "Feasible_Point_Found": OPTIMAL_INACCURATE,
    "Infeasible_Problem_Detected": INFEASIBLE,
    "Diverging_Iterates": UNBOUNDED,
    "Maximum_Iterations_Exceeded": ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": TIME_LIMIT,
    "Maximum_WallTime_Exceeded": TIME_LIMIT,
    "User_Requested_Stop": USER_LIMIT,
    "Search_Direction_Becomes_Too_Small": NUMERICAL_ERROR,
    "Restoration_Failed": NUMERICAL_ERROR,
    "Error_In_Step_Computation": NUMERICAL_ERROR,
    "Invalid_Number_Detected": NUMERICAL_ERROR,
    "Not_Enough_Degrees_Of_Freedom": SOLVER_ERROR,
    "Invalid_Problem_Definition": SOLVER_ERROR,
    "Invalid_Option": SOLVER_ERROR,
    "Unrecoverable_Exception": SOLVER_ERROR,
    "NonIpopt_Exception_Thrown": SOLVER_ERROR,
    "Insufficient_Memory": SOLVER_ERROR,
    "Internal_Error": SOLVER_ERROR,
}

#: Clarabel's ``SolverStatus`` names -> the vocabulary (cvxpy's own Clarabel interface maps the same way).
CLARABEL_STATUS = {
    "Solved": OPTIMAL,
    "AlmostSolved": OPTIMAL_INACCURATE,
    "PrimalInfeasible": INFEASIBLE,
    "AlmostPrimalInfeasible": INFEASIBLE_INACCURATE,
    "DualInfeasible": UNBOUNDED,
    "AlmostDualInfeasible": UNBOUNDED_INACCURATE,
    "MaxIterations": ITERATION_LIMIT,
    "MaxTime": TIME_LIMIT,
    "CallbackTerminated": USER_LIMIT,
    "NumericalError": NUMERICAL_ERROR,
    "InsufficientProgress": NUMERICAL_ERROR,
    "Unsolved": SOLVER_ERROR,
}

_CVXPY = frozenset({OPTIMAL, OPTIMAL_INACCURATE, INFEASIBLE, INFEASIBLE_INACCURATE, UNBOUNDED, UNBOUNDED_INACCURATE,
                    USER_LIMIT, SOLVER_ERROR})


def from_ipopt(return_status: str | None) -> str:
    """The vocabulary's status for IPOPT's ``return_status``; :data:`SOLVER_ERROR` for an unknown one.

    Parameters
    ----------
    return_status : str or None
        ``nlpsol(...).stats()['return_status']``; None when IPOPT did not run (:data:`NOT_RUN`).
    """
    if return_status is None:
        return NOT_RUN
    return IPOPT_STATUS.get(str(return_status), SOLVER_ERROR)


def from_clarabel(status) -> str:
    """The vocabulary's status for a Clarabel ``SolverStatus`` (or its name).

    Parameters
    ----------
    status : clarabel.SolverStatus or str
        ``solver.solve().status``, or its name (``"Solved"``, ``"AlmostSolved"``, ...).
    """
    name = str(status).rsplit(".", 1)[-1]
    return CLARABEL_STATUS.get(name, SOLVER_ERROR)


def from_cvxpy(status: str | None) -> str:
    """The vocabulary's status for ``cvxpy.Problem.status`` (the same words; None = not solved).

    Parameters
    ----------
    status : str or None
        ``problem.status`` after ``problem.solve()``.
    """
    if status is None:
        return NOT_RUN
    return status if status in _CVXPY else SOLVER_ERROR


# --- outcomes of the CCCP bisection (casapeak.design.cccp) ------------------------------------------
#: The bracket closed to the tolerance.
CONVERGED = "converged"
#: alpha_max was feasible: the bracket does not contain the optimum.
UPPER_BOUND_FEASIBLE = "upper_bound_feasible"
#: The bisection's step cap (or float resolution) ended it above the tolerance.
BISECTION_STEP_CAP = "bisection_step_cap"
#: One alpha's CCCP iterations hit their cap.
MAX_ITER = "max_iter"
#: A conic step of one alpha failed in the solver (its record says how).
STEP_FAILED = "step_failed"
#: The iterations converged to a point that does not meet the sensitivity rows.
CONVERGED_INFEASIBLE = "converged_infeasible"
#: One alpha's iterations reached a point that meets every row.
FEASIBLE = "feasible"
#: The start point already met the alpha tested (no step taken).
START_FEASIBLE = "start_feasible"
#: The exact acceptance could not restore (20)-(21) by backtracking.
BACKTRACKING_FAILED = "backtracking_failed"
