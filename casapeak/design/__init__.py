"""The peak-filter design of paper sections 3-4: one symbolic problem, two solvers, a cross-check.

- :mod:`casapeak.design.conditions`: the registry of conditions ((20), (21), (22), the scan window),
  each written once: its rows, its numpy margin, whether it is a stability condition.
- :mod:`casapeak.design.problem`: :class:`DesignProblem` / :class:`AxisProblem`, the constraints
  (24), (26), (28) as one CasADi row function; exact evaluation on the full grid.
- :mod:`casapeak.design.nlp`: IPOPT (casadi ``nlpsol``) on the exact problem.
- :mod:`casapeak.design.cccp`: the paper's CCCP (cvxpy + Clarabel) inside the bisection on alpha.
- :mod:`casapeak.design.crosscheck`: both solvers, a dense scan, the near-optimal range, tie-breaks,
  the CCCP's outcome and the regime (which condition binds).
- :mod:`casapeak.design.global_check`: the exact maximum of alpha over the filter parameters.
- :mod:`casapeak.design.near_optimal`: the exact rho interval within 1 % of the optimum.
- :mod:`casapeak.design.export`: JSON + NPZ export of the complete problem data and results, and a
  numpy-only re-check.
- :mod:`casapeak.design.recipe`: from a scan's error records to the problem (spectrum, peak
  frequency, ``d = S^-1 e``).
"""

from casapeak.design.cccp import CCCPSolver, solve_cccp
from casapeak.design.conditions import CONDITIONS, Condition
from casapeak.design.crosscheck import TIE_BREAKS, AxisDesign, alpha_profile, design_axis, local_scan, near_optimal, scan
from casapeak.design.export import load_design, recheck, save_design
from casapeak.design.global_check import GlobalOptimum, compare_with_global, exact_maximum
from casapeak.design.near_optimal import RhoRange, near_optimal_range, near_optimal_ranges
from casapeak.design.nlp import NLPSolver, solve_nlp
from casapeak.design.problem import (AxisProblem, ConstraintCheck, DesignProblem, DesignSettings, PeakFilterSpec,
                                     Variant)
from casapeak.design.recipe import Recipe, harmonic_filters, problem_from_scan
from casapeak.design.solution import DesignSolution

__all__ = ["AxisDesign", "AxisProblem", "CCCPSolver", "CONDITIONS", "Condition", "ConstraintCheck", "DesignProblem", "DesignSettings",
           "DesignSolution", "NLPSolver", "PeakFilterSpec", "TIE_BREAKS", "Variant", "design_axis", "load_design",
           "near_optimal", "recheck", "save_design", "scan", "solve_cccp", "solve_nlp", "design", "Recipe",
           "harmonic_filters", "problem_from_scan", "local_scan", "GlobalOptimum", "compare_with_global",
           "exact_maximum", "RhoRange", "near_optimal_range", "near_optimal_ranges", "alpha_profile"]


def design(problem: DesignProblem, tie_break: str = "max_alpha", **kwargs) -> dict[str, AxisDesign]:
    """Design every axis of ``problem`` (see :func:`design_axis`); returns ``{axis: AxisDesign}``.

    Parameters
    ----------
    problem : DesignProblem
        The whole design problem.
    tie_break : str
        See :func:`design_axis`.
    **kwargs
        Passed to :func:`design_axis`.
    """
    return {a: design_axis(problem.axis(a), tie_break=tie_break, **kwargs) for a in problem.design_axes}
