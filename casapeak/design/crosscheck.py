"""Cross-check of the two solvers, the global check, the near-optimal range, the tie-break, the regime.

:func:`design_axis` runs the whole design of one axis: a dense scan of ``alpha_star`` (the exact
largest alpha a parameter point supports, in closed form) over the filter parameters, the exact
maximum of ``alpha_star`` (:mod:`casapeak.design.global_check`), IPOPT and the CCCP bisection each
from the paper's start, restarts where a solver stopped short, and the exact constraints on the
full grid at the answers.

**Independent runs and their agreement.** IPOPT from the paper's start (no start taken from the
scan) and the CCCP from the paper's start are the two independent runs; ``agreement`` compares
only these. The CCCP's outcome (:func:`cccp_outcome`) is one of ``converged``, ``stalled``,
``never_iterated`` (no step was taken: never "converged") and ``bracket_top_feasible``; "agree"
is said only when the CCCP converged, IPOPT succeeded and their alphas lie within the tolerance.

**Restarts.** Both solvers are local. One that ends more than the tolerance below the best point
known (the dense scan's best, the exact maximum, for the CCCP also IPOPT's answer) is run again
from there; every restart is a separate, labelled result (``AxisDesign.restarts``), never part
of the agreement. ``nlp`` / ``cccp`` are each solver's best run, ``nlp_paper_start`` /
``cccp_paper_start`` the independent ones.

**Multistart.** After the restarts, each solver in ``multistart`` (default both,
:data:`MULTISTART_SOLVERS`) also runs from the grid's corners and the global check's best point
(:func:`multistart_starts`); the best certified run of all is the solver's answer, every run a
labelled result (``AxisDesign.multistart``), never part of the agreement; a run far below the
global check's maximum carries "local: N % below" (:func:`local_mark`).

**Global check** (two-sided): every run's alpha against the exact maximum, within 1 % or with the
shortfall and why (``global_check``). **Near-optimal range**: the exact rho interval with
``alpha_star >= (1 - near_tol) alpha_best`` by root search (:mod:`casapeak.design.near_optimal`).
**Regime** (:func:`regime`): which of (20), (21), (22) limits alpha at the optimum, where, and
whether rho is interior.

The optimum is often flat in rho, so the rho of a run depends on its path while alpha agrees.
A point in the near-optimal set is picked by a user-selected tie-break:

``"max_alpha"``         the solver answer with the larger certified alpha (default);
``"largest_margin"``    the near-optimal point whose worst circle/Gershgorin margin is largest;
``"fastest_transient"`` the near-optimal point with the largest ``min_j rho_j w0_j`` (shortest
                        build-up time ``1 / (rho w0)`` of the filter, see eq. 30's caveat);
``"narrowest"``         the near-optimal point with the smallest rho (least effect away from w0).

The candidates are the dense scan's points, the exact search's samples and, with several filters
(where a random scan rarely comes within ``near_tol`` of the optimum), :func:`local_scan` samples
around the best answer.

The checks use the bisection's tolerance ``alpha_rtol`` but never less than ``near_tol``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from casapeak.design import status as statuses
from casapeak.design.cccp import CCCPSolver
from casapeak.design.global_check import compare_with_global, exact_maximum
from casapeak.design.near_optimal import near_optimal_ranges
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import KINDS, AxisProblem, ConstraintCheck
from casapeak.design.solution import DesignSolution, recorded_versions
from casapeak.exceptions import InfeasibleError, SolverError, SpecificationError

TIE_BREAKS = ("max_alpha", "largest_margin", "fastest_transient", "narrowest")


@dataclass
class ParameterScan:
    """Dense scan of ``alpha_star`` over the filter parameters.

    Attributes
    ----------
    Q : ndarray (n_points, n_q)
        Scanned points (problem coordinates).
    alpha : ndarray (n_points,)
        ``alpha_star`` at each point (0 where (20)/(21) fail).
    stability_margin : ndarray (n_points,)
        ``1 - max W|U|/|V|`` over the circle and Gershgorin rows (>= 0: satisfied).
    kind : str
        ``"grid"`` (one filter: rho log-grid x eta x w0 grid) or ``"random"`` (several filters).
    wall_time_s : float
        Time the scan took, s.
    """

    Q: np.ndarray
    alpha: np.ndarray
    stability_margin: np.ndarray
    kind: str
    wall_time_s: float

    @property
    def best(self) -> int:
        return int(np.argmax(self.alpha))


@dataclass
class NearOptimal:
    """The parameters whose alpha is within ``tol`` of the best known alpha.

    ``rho_range`` is exact (:func:`casapeak.design.near_optimal.near_optimal_range`: root search
    on the closed form along each filter's rho, the other coordinates at the optimum), never NaN.
    ``eta_range`` / ``freq_range_hz`` span the sampled points within ``tol`` (the scan, the exact
    search's samples), always including the optimum.

    Attributes
    ----------
    tol : float
        Relative distance below the best alpha.
    alpha_best : float
    n_points : int
        Sampled points within ``tol``.
    rho_range, eta_range, freq_range_hz : list of (float, float)
        Per filter (see above).
    rho_at_bound : list of (bool, bool)
        Whether each rho edge is a bound (23).
    q_best : list of float
        The optimum, problem coordinates.
    method : str
        How ``rho_range`` was found.
    """

    tol: float
    alpha_best: float
    n_points: int
    rho_range: list[tuple[float, float]]      # per filter: exact edges where alpha* = (1 - tol) alpha_best
    eta_range: list[tuple[float, float]]
    freq_range_hz: list[tuple[float, float]]
    rho_at_bound: list[tuple[bool, bool]] = field(default_factory=list)
    q_best: list[float] = field(default_factory=list)
    method: str = "root search of alpha*(rho) - (1 - tol) alpha_best on the closed form (Brent), per filter"


@dataclass
class AxisDesign:
    """Everything about one axis: both solvers, their agreement, the scan and the chosen point.

    Attributes
    ----------
    axis : str
    nlp, cccp : DesignSolution or None
        The two solvers' answers (None when not run).
    agreement : dict
        How the answers compare with each other and with the exact maximum.
    scan : ParameterScan
        The dense scan of ``alpha_star``.
    near_optimal : NearOptimal
    tie_break : str
        How the chosen point was picked among the near-optimal ones (:data:`TIE_BREAKS`).
    chosen : dict
        The chosen filter parameters and alpha.
    chosen_check : ConstraintCheck
        The exact constraints at the chosen point.
    timings_s : dict
        Wall time per part, s.
    notes : list of str
    cccp_paper_start, nlp_paper_start : DesignSolution or None
        The solvers from the paper's start point.
    local_scan : ParameterScan or None
        Samples around the optimum.
    global_check : dict
        The exact maximum and each solver's comparison with it.
    restarts : list of dict
        Solver restarts and why.
    multistart : list of dict
        The small multistart's runs (:func:`multistart_starts`), each labelled like a restart.
    cccp_paper_start_outcome : dict or None
        :func:`cccp_outcome` of the CCCP from the paper's start.
    cccp_paper_mode : DesignSolution or None
        The CCCP exactly as the paper states it (``CCCPSolver.solve(mode="paper")``: every alpha
        tested from the paper's start, ``alpha_ok`` raised only by a feasible step); its own result,
        never used for the chosen design.
    cccp_paper_mode_outcome : dict or None
        :func:`cccp_outcome` of that run (``"infeasible"`` when even ``alpha_min`` failed).
    regime : dict
        :func:`regime` at the chosen point.
    window : dict
        The scan window's verdict on the chosen filter
        (:func:`casapeak.design.window_choice.choose_in_window`); empty when not judged.
    versions : dict
        Package versions (:func:`casapeak.design.solution.recorded_versions`).
    """

    axis: str
    nlp: DesignSolution | None
    cccp: DesignSolution | None
    agreement: dict
    scan: ParameterScan
    near_optimal: NearOptimal
    tie_break: str
    chosen: dict
    chosen_check: ConstraintCheck
    timings_s: dict
    notes: list[str] = field(default_factory=list)
    cccp_paper_start: DesignSolution | None = None
    nlp_paper_start: DesignSolution | None = None
    local_scan: ParameterScan | None = None
    global_check: dict = field(default_factory=dict)
    restarts: list[dict] = field(default_factory=list)
    cccp_paper_start_outcome: dict | None = None
    regime: dict = field(default_factory=dict)
    cccp_paper_mode: DesignSolution | None = None
    cccp_paper_mode_outcome: dict | None = None
    window: dict = field(default_factory=dict)
    versions: dict = field(default_factory=recorded_versions)
    multistart: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"axis": self.axis, "nlp": self.nlp.to_dict() if self.nlp else None,
                "cccp": self.cccp.to_dict() if self.cccp else None, "agreement": self.agreement,
                "scan": {"kind": self.scan.kind, "n_points": int(self.scan.alpha.size),
                         "best_alpha": float(self.scan.alpha.max()), "best_q": self.scan.Q[self.scan.best].tolist(),
                         "wall_time_s": self.scan.wall_time_s},
                "near_optimal": dataclasses.asdict(self.near_optimal), "tie_break": self.tie_break,
                "chosen": self.chosen, "chosen_check": self.chosen_check.to_dict(), "timings_s": self.timings_s,
                "notes": self.notes, "versions": self.versions,
                "cccp_paper_start": self.cccp_paper_start.to_dict() if self.cccp_paper_start else None,
                "nlp_paper_start": self.nlp_paper_start.to_dict() if self.nlp_paper_start else None,
                "local_scan": None if self.local_scan is None else {
                    "kind": self.local_scan.kind, "n_points": int(self.local_scan.alpha.size),
                    "best_alpha": float(self.local_scan.alpha.max()),
                    "best_q": self.local_scan.Q[self.local_scan.best].tolist(),
                    "wall_time_s": self.local_scan.wall_time_s},
                "global_check": self.global_check, "restarts": self.restarts,
                "cccp_paper_start_outcome": self.cccp_paper_start_outcome, "regime": self.regime,
                "cccp_paper_mode": self.cccp_paper_mode.to_dict() if self.cccp_paper_mode else None,
                "cccp_paper_mode_outcome": self.cccp_paper_mode_outcome, "window": self.window,
                "multistart": self.multistart}

    def alpha_profile(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rho, alpha_star)`` along the scan at the best scanned eta (and w0): the alpha-versus-rho
        profile that shows where the optimum is flat (one filter; several filters: the random
        samples, sorted by the first filter's rho)."""
        Q, a = self.scan.Q, self.scan.alpha
        if self.scan.kind == "grid":
            b = self.scan.best
            sel = np.all(np.isclose(Q[:, 1:], Q[b, 1:]), axis=1)
            Q, a = Q[sel], a[sel]
        order = np.argsort(Q[:, 0])
        return Q[order, 0], a[order]

    def summary(self) -> str:
        lines = [f"axis {self.axis}:"]
        for first in (self.nlp_paper_start, self.cccp_paper_start):
            if first is not None:
                lines.append("  (paper start) " + first.summary())
        for s in (self.nlp, self.cccp):
            if s is not None:
                lines.append("  " + s.summary())
        ag = self.agreement
        if self.cccp_paper_start_outcome:
            o = self.cccp_paper_start_outcome
            lines.append(f"  CCCP from the paper's start: {o['status']} ({o['iterations']} iterations, alpha "
                         f"{o['final_alpha']:.6g}, rho {', '.join(f'{r:.4g}' for r in o['rho'])})")
        if self.cccp_paper_mode_outcome:
            o = self.cccp_paper_mode_outcome
            lines.append(f"  CCCP as the paper states it: {o['status']} (alpha {o['final_alpha']:.6g}, "
                         f"{o['iterations']} iterations)")
        rel = "n/a" if ag["alpha_rel_diff"] is None else f"{ag['alpha_rel_diff']:.3g}"
        lines.append(f"  agreement (paper starts): |dalpha|/alpha = {rel} (tolerance {ag['tolerance']:.3g}) "
                     f"-> {ag['verdict']}; {ag['explanation']}")
        no = self.near_optimal
        rr = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in no.rho_range)
        lines.append(f"  scan best alpha {self.scan.alpha.max():.6g} ({self.scan.alpha.size} points); exact maximum "
                     f"{self.global_check.get('alpha_exact', float('nan')):.6g}; alpha within {no.tol:.0%} of "
                     f"{no.alpha_best:.6g} for rho in {rr}")
        if self.regime:
            lines.append(f"  regime: {self.regime['binding']} binds at {self.regime['frequency_hz']:.4g} Hz; "
                         f"{self.regime['text']}")
        p = ", ".join(f"rho={x['rho']:.4g} eta={x['eta']:.3g} f0={x['freq_hz']:.4g} Hz" for x in self.chosen["params"])
        lines.append(f"  chosen ({self.chosen.get('source', self.tie_break)}): alpha={self.chosen['alpha']:.6g} {p}")
        if self.window.get("judged") is False:
            lines.append(f"  scan window: not judged ({self.window['reason']})")
        elif self.window:
            w = self.window
            lines.append(f"  scan window: predicted peak-to-peak {w['ratio']:.4g} x the one without the filter "
                         f"({'window condition binds' if w['binds'] else 'window condition slack'}); "
                         + ("filter offered" if w["offered"] else "no filter offered: " + w["reason"]))
        return "\n".join(lines)


def scan(problem: AxisProblem, n_rho: int = 200, n_eta: int = 2, n_freq: int = 9, n_random: int = 3000,
         seed: int = 0) -> ParameterScan:
    """Dense scan of ``alpha_star`` (exact, closed form) over the filter parameters.

    One filter: ``n_rho`` log-spaced rho over its bounds x ``n_eta`` etas in ``[0, eta_max]``
    (x ``n_freq`` frequencies across the bounds when w0 is free). Several filters: ``n_random``
    points, rho log-uniform, eta uniform, w0 uniform within bounds (seeded).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    n_rho, n_eta, n_freq : int
        Grid sizes of a one-filter scan (above).
    n_random : int
        Random samples of a several-filter scan.
    seed : int
        Random seed.
    """
    ap = problem
    t0 = time.perf_counter()
    if len(ap.filters) == 1:
        Q, kind = ap.grid_points(n_rho, n_eta, n_freq)[0], "grid"
    else:
        Q, kind = ap.random_points(n_random, seed), "random"
    alpha, stab = _batch_eval(ap, Q)
    return ParameterScan(Q=Q, alpha=alpha, stability_margin=stab, kind=kind, wall_time_s=time.perf_counter() - t0)


def local_scan(problem: AxisProblem, q_center: np.ndarray, n: int = 2000, spread: float = 1.5,
               seed: int = 0) -> ParameterScan:
    """Random samples of ``alpha_star`` around ``q_center`` (the centre is the first sample).

    Each ``rho_j`` log-uniform in ``[rho_j / spread, rho_j spread]``, each scaled eta uniform in
    its bounds, a free ``w0_j`` uniform within 1 % of the centre; everything clipped to the
    bounds (23). Used for the near-optimal range when the global scan is random (several filters).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    q_center : ndarray (n_q,)
        The centre, problem coordinates.
    n : int
        Samples.
    spread : float
        Factor of the rho interval around the centre.
    seed : int
        Random seed.
    """
    ap = problem
    t0 = time.perf_counter()
    if not spread > 1:
        raise SpecificationError(f"local_scan: spread must be > 1 (a factor on rho); got {spread!r}")
    lo, hi = ap.q_bounds()
    qc = np.asarray(q_center, dtype=float)
    rng = np.random.default_rng(seed)
    u = rng.random((n, ap.n_q))
    Q = np.empty((n, ap.n_q))
    for j in range(len(ap.filters)):
        Q[:, 3 * j] = qc[3 * j] * np.exp((2 * u[:, 3 * j] - 1) * np.log(spread))
        Q[:, 3 * j + 1] = lo[3 * j + 1] + u[:, 3 * j + 1] * (hi[3 * j + 1] - lo[3 * j + 1])
        Q[:, 3 * j + 2] = qc[3 * j + 2] * (1 + 0.01 * (2 * u[:, 3 * j + 2] - 1))
    Q = np.vstack([qc[None, :], np.clip(Q, lo, hi)])
    alpha, stab = _batch_eval(ap, Q)
    return ParameterScan(Q=Q, alpha=alpha, stability_margin=stab, kind="local", wall_time_s=time.perf_counter() - t0)


def _batch_eval(ap: AxisProblem, Q: np.ndarray, chunk: int = 512):
    """``(alpha_star, stability_margin)`` at many points (see :meth:`AxisProblem.batch_eval`)."""
    return ap.batch_eval(Q, chunk)


def near_optimal(problem: AxisProblem, sc: ParameterScan, alpha_best: float, tol: float = 0.01,
                 q_best: np.ndarray | None = None) -> NearOptimal:
    """The near-optimal range around ``q_best`` (default: the best point of ``sc``).

    The rho edges are exact (root search on the closed form, see
    :mod:`casapeak.design.near_optimal`); the eta and w0 ranges span the points of ``sc`` with
    ``alpha >= (1 - tol) alpha_best`` and the optimum itself.

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    sc : ParameterScan
        The scan whose points are sampled.
    alpha_best : float
        The best known alpha.
    tol : float
        Relative distance below it.
    q_best : ndarray (n_q,), optional
        The optimum (default the scan's best point).
    """
    ap = problem
    q_best = np.asarray(sc.Q[sc.best] if q_best is None else q_best, dtype=float)
    a_here = float(ap.batch_eval(q_best[None, :])[0][0])
    alpha_ref = max(float(alpha_best), a_here)
    ranges = near_optimal_ranges(ap, q_best, alpha_ref, 1.0 - tol)
    thr = (1.0 - tol) * alpha_ref
    Qn = np.vstack([sc.Q[sc.alpha >= thr], q_best[None, :]])
    eta_r, f_r = [], []
    for j, spec in enumerate(ap.filters):
        eta_r.append((float(Qn[:, 3 * j + 1].min() * spec.eta_max), float(Qn[:, 3 * j + 1].max() * spec.eta_max)))
        f_r.append((float(Qn[:, 3 * j + 2].min() / (2 * np.pi)), float(Qn[:, 3 * j + 2].max() / (2 * np.pi))))
    return NearOptimal(tol=tol, alpha_best=alpha_ref, n_points=int(Qn.shape[0]),
                       rho_range=[(r.rho_lo, r.rho_hi) for r in ranges], eta_range=eta_r, freq_range_hz=f_r,
                       rho_at_bound=[(r.lo_at_bound, r.hi_at_bound) for r in ranges], q_best=q_best.tolist())


#: Outcomes of the CCCP bisection from one start (see :func:`cccp_outcome`); ``"infeasible"``
#: only for a run that found no feasible alpha (no solution, :func:`infeasible_outcome`).
CCCP_OUTCOMES = ("converged", "stalled", "never_iterated", "bracket_top_feasible", "infeasible")


def cccp_outcome(sol: DesignSolution, alpha_exact: float, tol: float) -> dict:
    """What the CCCP bisection from one start did, in the vocabulary of :data:`CCCP_OUTCOMES`.

    ``never_iterated``: not one CCCP step was taken (every alpha tested was feasible at the start
    point already, e.g. the bracket lies below the start's alpha): such a run proves nothing and
    is never "converged". ``bracket_top_feasible``: it iterated, but ``alpha_max`` was feasible,
    so the bracket did not contain the optimum. ``converged``: the bracket closed and the
    certified alpha lies within ``tol`` of the exact maximum ``alpha_exact``. ``stalled``: the
    bracket closed (or hit its step cap) more than ``tol`` below it, at a stationary point of
    the linearisation (paper section 5: a local method).

    Parameters
    ----------
    sol : DesignSolution
        The CCCP's answer.
    alpha_exact : float
        The exact maximum of alpha.
    tol : float
        Relative shortfall accepted as converged.
    """
    steps = [r for r in sol.iterates if int(r.get("iteration", 0)) >= 1]
    n_iter = len(steps)
    rhos = [p["rho"] for p in sol.params]
    capped = sol.bracket.get("bisection_status", sol.status) == statuses.UPPER_BOUND_FEASIBLE
    # the paper's procedure is judged by the alpha its feasible steps reached, not by a certificate
    a_run = sol.alpha if sol.bracket.get("mode") == "paper" else sol.alpha_certified
    if n_iter == 0:
        status = "never_iterated"
        why = ("no CCCP step was taken: every alpha the bisection tested was already feasible at the start point"
               + (" and alpha_max was feasible (the bracket lies below the optimum)" if capped else ""))
    elif capped:
        status = "bracket_top_feasible"
        why = (f"alpha_max = {sol.bracket.get('alpha_ng', float('nan')):.4g} was feasible: the bracket does not "
               "contain the optimum (widen it)")
    elif a_run >= (1 - tol) * alpha_exact:
        status = "converged"
        why = None
    else:
        status = "stalled"
        start = ([float(sol.iterates[0]["q"][3 * j]) for j in range(len(rhos))]
                 if sol.iterates and "q" in sol.iterates[0] else rhos)
        stuck = all(r <= 10 * s0 for r, s0 in zip(rhos, start))
        why = (f"stopped at rho {', '.join(f'{r:.4g}' for r in rhos)} with alpha {a_run:.6g}, "
               f"{100 * (1 - a_run / alpha_exact):.3g} % below the exact maximum {alpha_exact:.6g}: "
               + ("it barely left its start, a stationary point of the linearised problem (there |V| has almost "
                  "no slope in rho, so the step sees no gain)" if stuck else
                  "a local optimum (the CCCP is a local method, paper section 5)"))
    return {"status": status, "iterations": n_iter, "bisection_steps": int(sol.bracket.get("steps", 0)),
            "final_alpha": float(a_run), "rho": rhos,
            "bisection_status": sol.bracket.get("bisection_status", sol.status), "mode": sol.bracket.get("mode"),
            "decided_by": _decision_counts(sol),
            "bracket": {k: sol.bracket.get(k) for k in ("alpha_min", "alpha_max", "alpha_ok", "alpha_ng")},
            "wall_time_s": float(sol.wall_time_s), "why": why}


def _decision_counts(sol: DesignSolution) -> dict:
    """How many bisection tests each reason decided (``bracket['decisions']``, :meth:`CCCPSolver.solve`)."""
    out: dict[str, int] = {}
    for d in sol.bracket.get("decisions", []):
        out[d["decided_by"]] = out.get(d["decided_by"], 0) + 1
    return out


def one_status(sol: DesignSolution, outcome: dict) -> DesignSolution:
    """Give a CCCP run ONE status, its outcome's (:func:`cccp_outcome`); the bisection's own word
    (``"converged"`` means only that the bracket closed) stays in ``bracket['bisection_status']``.

    Parameters
    ----------
    sol : DesignSolution
        A CCCP run.
    outcome : dict
        Its :func:`cccp_outcome`.
    """
    sol.bracket.setdefault("bisection_status", sol.status)
    sol.status = outcome["status"]
    return sol


def infeasible_outcome(err: Exception, mode: str) -> dict:
    """The outcome of a CCCP run that found no feasible alpha (InfeasibleError or SolverError).

    Parameters
    ----------
    err : Exception
        What the solver raised.
    mode : str
        The CCCP's mode.
    """
    return {"status": "infeasible", "iterations": 0, "bisection_steps": 0, "final_alpha": 0.0, "rho": [],
            "bisection_status": None, "mode": mode, "decided_by": {}, "bracket": {}, "wall_time_s": 0.0,
            "why": f"{type(err).__name__}: {err}"}


def _labelled(label: str, sol: DesignSolution, start: str, independent: bool, outcome: dict | None = None) -> dict:
    """A solver run as a separate, labelled result (``independent``: started without another
    solver's or the scan's answer)."""
    return {"label": label, "solver": sol.solver, "start": start, "independent": bool(independent),
            "alpha": float(sol.alpha_certified), "params": sol.params, "status": sol.status,
            "outcome": outcome, "result": sol.to_dict()}


def _explain(nlp_first: DesignSolution | None, cccp_first: DesignSolution | None, cccp_first_outcome: dict | None,
             nlp: DesignSolution | None, cccp: DesignSolution | None, sc: ParameterScan, glob: dict, tol: float,
             restarts: list[dict], multistart: list[dict] = ()) -> dict:
    """Agreement of the two INDEPENDENT runs (each solver from the paper's start) and why they differ.

    "agree" is said only when both solvers ran from the paper's start, both iterated to an
    answer (IPOPT succeeded, the CCCP's outcome is "converged") and their certified alphas lie
    within ``tol`` of each other. Restarts (from the scan's best point or from the other
    solver's answer) are reported as separate results and never make an agreement.
    """
    a_n = nlp_first.alpha_certified if nlp_first else None
    a_c = cccp_first.alpha_certified if cccp_first else None
    a_s = float(sc.alpha.max())
    a_ex = float(glob["alpha_exact"])
    rel = abs(a_n - a_c) / max(a_n, a_c) if a_n is not None and a_c is not None and max(a_n, a_c) > 0 else None
    reasons = []
    comparable = nlp_first is not None and cccp_first is not None
    if not comparable:
        reasons.append("only one solver ran from the paper's start: nothing to agree with")
    c_status = cccp_first_outcome["status"] if cccp_first_outcome else None
    if cccp_first is not None and c_status != "converged":
        comparable = False
        reasons.append(f"the CCCP from the paper's start is {c_status.replace('_', ' ')} "
                       f"({cccp_first_outcome['iterations']} iterations, alpha {a_c:.6g}): "
                       f"{cccp_first_outcome['why']}")
    if nlp_first is not None and not nlp_first.success:
        comparable = False
        reasons.append(f"IPOPT from the paper's start did not succeed ({nlp_first.status})")
    within = bool(comparable and rel is not None and rel <= tol)
    if comparable and not within:
        lower = "IPOPT" if a_n < a_c else "CCCP"
        reasons.append(f"{lower} stopped at a lower local optimum (|dalpha|/alpha = {rel:.3g})")
    if within:
        reasons.append(f"IPOPT and the CCCP, each from the paper's start, agree within {tol:.0%} "
                       f"(|dalpha|/alpha = {rel:.3g})")
    for r in restarts:
        reasons.append(f"{r['label']}: alpha {r['alpha']:.6g} (a separate result, not part of the agreement)")
    multi: dict[str, list[float]] = {}
    for r in multistart:                 # one line per solver's multistart, not per start
        multi.setdefault(r["solver"], []).append(r["alpha"])
    for name, alphas in multi.items():
        reasons.append(f"{'IPOPT' if name == 'ipopt' else 'CCCP'} multistart ({len(alphas)} starts): alpha in "
                       f"[{min(alphas):.6g}, {max(alphas):.6g}] (separate results, not part of the agreement)")
    reasons.append("global check " + ("passed" if glob["passed"] else "FAILED") + f" (exact maximum {a_ex:.6g}): "
                   + glob["text"])
    verdict = "agree" if within else ("disagree" if comparable else "not comparable")
    return {"verdict": verdict, "runs_compared": ["IPOPT from the paper's start", "CCCP from the paper's start"],
            "alpha_nlp": a_n, "alpha_cccp": a_c, "alpha_scan": a_s, "alpha_exact": a_ex, "alpha_rel_diff": rel,
            "tolerance": tol, "within_tolerance": within, "global_check_passed": bool(glob["passed"]),
            "alpha_nlp_final": nlp.alpha_certified if nlp else None,
            "alpha_cccp_final": cccp.alpha_certified if cccp else None,
            "restarted": [r["solver"] for r in restarts], "restarts": restarts,
            "explanation": "; ".join(reasons)}


def regime(problem: AxisProblem, q: np.ndarray, alpha: float, active_tol: float = 1e-3) -> dict:
    """Which condition limits alpha at the optimum ``q``, where, and whether rho is interior.

    The circle (20) or Gershgorin (21) condition binds when its worst margin at ``q`` is within
    ``active_tol`` of zero (a wider or deeper filter would break it); otherwise the sensitivity
    condition (22) alone sets alpha (the optimum then sits where two of its rows balance, or on
    a bound of (23)). The frequency is that of the binding constraint's worst row;
    ``sensitivity_rows_hz`` lists every row of (22) within ``active_tol`` of binding (an interior
    optimum of (22) alone has at least two: e.g. the grid points beside the line and a row near
    crossover, paper section 4).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    q : ndarray (n_q,)
        The optimum, problem coordinates.
    alpha : float
        Its alpha.
    active_tol : float
        Margin within which a condition counts as binding.
    """
    ap = problem
    chk = ap.check(q, alpha)
    kinds = {k.kind: k for k in chk.kinds}
    # the registry's stability conditions can bind; otherwise the one that scales with alpha does
    names = [c.name for c in ap.conditions if c.stability]
    sens = next(c.name for c in ap.conditions if c.scales_with_alpha)
    stab = [k for k in names if k in kinds and kinds[k].worst_margin <= active_tol]
    eq = {c.name: c.equation for c in ap.conditions}
    binding = min(stab, key=lambda k: kinds[k].worst_margin) if stab else sens
    f_hz = kinds[binding].worst_freq_hz
    sens_margin = ap.margin_profile(q, alpha)[sens]
    rows_hz = [float(f) for f in ap.freq_hz[np.isfinite(sens_margin) & (sens_margin <= active_tol)]]
    params = ap.params_from_q(q)
    interior = [bool(s.rho_min * (1 + 1e-6) < p["rho"] < s.rho_max * (1 - 1e-6)) for p, s in zip(params, ap.filters)]
    rho_txt = ", ".join(f"{p['rho']:.4g}" for p in params)
    margins = ", ".join(f"{k} {kinds[k].worst_margin:.3g} at {kinds[k].worst_freq_hz:.4g} Hz"
                        for k in names if k in kinds)
    if binding == sens:
        f0s = [p["freq_hz"] for p in params]
        near = min(f0s, key=lambda f: abs(f - f_hz))
        side = (f"at {f_hz / near:.2g} x the filter frequency {near:.4g} Hz" if abs(f_hz - near) > 0.02 * near
                else f"next to the filter frequency {near:.4g} Hz")

        def hz(fs):
            return ", ".join(f"{f:.4g}" for f in fs[:6]) + (", ..." if len(fs) > 6 else "") + " Hz"

        beside = [f for f in rows_hz if any(abs(f - f0) <= 0.02 * f0 for f0 in f0s)]
        away = [f for f in rows_hz if f not in beside]
        if beside and away:        # the paper's situation: the line's neighbours against a row elsewhere
            inner = (f"(22) binds beside the line at {hz(beside)}, where a wider filter adds loop gain, and at "
                     f"{hz(away)}, away from it: the optimum is their balance")
        else:
            inner = f"rows of (22) binding at {hz(rows_hz)}"
        where = (f"interior: the filter is as wide as the sensitivity rows around the line allow ({inner})"
                 if all(interior)
                 else f"on the bound rho = rho_max of (23): the binding row lies {side}, where a wider filter adds "
                      "loop gain, so a filter wider than (23) allows would still raise alpha")
        text = (f"the sensitivity condition (22) alone limits alpha (worst row at {f_hz:.4g} Hz); the circle and "
                f"Gershgorin conditions are slack (worst margins: {margins}); rho = {rho_txt} is {where}")
    else:
        text = (f"the {binding} condition {eq[binding]} limits how wide the filter may be: its worst margin is "
                f"{kinds[binding].worst_margin:.2g} at {f_hz:.4g} Hz at the optimum, rho = {rho_txt} "
                f"({'interior' if all(interior) else 'on a bound of (23)'}); (22) sets alpha there")
    return {"binding": eq[binding], "kind": binding, "frequency_hz": float(f_hz), "rho_interior": bool(all(interior)),
            "sensitivity_rows_hz": rows_hz,
            "rho": [p["rho"] for p in params],
            "margins": {k: {"worst_margin": kinds[k].worst_margin, "at_hz": kinds[k].worst_freq_hz} for k in kinds},
            "text": text}


def _choose(ap: AxisProblem, tie_break: str, nlp, cccp, sc: ParameterScan, thr: float) -> dict:
    if tie_break == "max_alpha":
        cands = [s for s in (nlp, cccp) if s is not None]
        best = max(cands, key=lambda s: s.alpha_certified)
        return {"source": best.solver, "q": np.asarray(best.q).tolist(), "alpha": best.alpha_certified,
                "params": best.params}
    near = np.nonzero(sc.alpha >= thr)[0]
    if near.size == 0:
        raise SpecificationError("no near-optimal scan point for the tie-break; refine the scan")
    Qn = sc.Q[near]
    if tie_break == "largest_margin":
        k = near[int(np.argmax(sc.stability_margin[near]))]
    elif tie_break == "fastest_transient":
        speed = np.min(np.column_stack([Qn[:, 3 * j] * Qn[:, 3 * j + 2] for j in range(len(ap.filters))]), axis=1)
        k = near[int(np.argmax(speed))]
    else:  # narrowest
        width = np.max(np.column_stack([Qn[:, 3 * j] for j in range(len(ap.filters))]), axis=1)
        k = near[int(np.argmin(width))]
    q = sc.Q[k]
    return {"source": f"scan:{tie_break}", "q": q.tolist(), "alpha": float(sc.alpha[k]), "params": ap.params_from_q(q)}


@dataclass
class _SolverRuns:
    """One solver's runs on an axis: the run from the paper's start, the best run, the restarts.

    Attributes
    ----------
    best, paper_start : DesignSolution or None
        The best certified run and the independent one from the paper's start.
    paper_start_outcome : dict or None
        :func:`cccp_outcome` of the CCCP's paper-start run (None for IPOPT).
    restarts : list of dict
        :func:`_labelled` restarts.
    notes : list of str
    errors : list of Exception
        Failures of the paper-start run.
    paper_mode, paper_mode_outcome : DesignSolution or None, dict or None
        The CCCP as the paper states it and its :func:`cccp_outcome`.
    multistart : list of dict
        :func:`_labelled` runs of the small multistart.
    """

    best: DesignSolution | None = None
    paper_start: DesignSolution | None = None
    paper_start_outcome: dict | None = None
    restarts: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    errors: list[Exception] = field(default_factory=list)
    paper_mode: DesignSolution | None = None
    paper_mode_outcome: dict | None = None
    multistart: list[dict] = field(default_factory=list)


def _check_design_arguments(tie_break: str, solvers: tuple[str, ...]) -> None:
    """SpecificationError for an unknown tie-break or solver set (before anything is computed)."""
    if tie_break not in TIE_BREAKS:
        raise SpecificationError(f"tie_break must be one of {TIE_BREAKS}; got {tie_break!r}")
    bad = [s for s in solvers if s not in ("ipopt", "cccp")]
    if bad or not solvers:
        raise SpecificationError(f"solvers must be a non-empty subset of ('ipopt', 'cccp'); got {solvers!r}")


#: Solvers that run the small multistart (:func:`multistart_starts`) by default: both, since on
#: studies/paper.toml (x axis; one start besides the paper's there, the corner rho = 1) it cost
#: IPOPT about 0.05 s and the CCCP about 0.13 s (medians of 5 design_axis runs, 2026-12-23).
MULTISTART_SOLVERS: tuple[str, ...] = ("ipopt", "cccp")


def multistart_starts(ap: AxisProblem, opt, max_corners: int = 16) -> list[tuple[np.ndarray, str]]:
    """The starts of the small multistart besides the paper's (which is the independent run's):
    the corners of the grid box (each rho and each free ``w0`` at its bounds (23), eta at its
    start: eta <= eta_max = 1e-9 moves no answer, so its corners would only double the cost), then
    the global check's best point; a start equal to the paper's start or to an earlier one is left out.

    Parameters
    ----------
    ap : AxisProblem
        The axis problem.
    opt : GlobalOptimum
        The global check's result (its ``q``: problem coordinates).
    max_corners : int
        At most this many corners (the first in lexicographic order).
    """
    import itertools

    lo, hi = ap.q_bounds()
    q0 = ap.q_start()
    ends = [sorted({lo[k], hi[k]}) if k % 3 != 1 else [q0[k]] for k in range(ap.n_q)]
    corners = [np.array(c, dtype=float) for c in itertools.islice(itertools.product(*ends), max_corners)]
    def corner(i, q):
        if ap.n_q != 3:
            return f"the grid corner {i}"
        return f"the grid corner rho {q[0]:.3g}" + (f", f0 {q[2] / (2 * np.pi):.5g} Hz" if hi[2] > lo[2] else "")

    labelled = [(q, corner(i, q)) for i, q in enumerate(corners)]
    labelled.append((np.asarray(opt.q, dtype=float), "the global check's best point"))
    starts, seen = [], [q0]
    scale = np.where(hi > lo, hi - lo, 1.0)
    for q, where in labelled:
        if all(np.max(np.abs(q - s) / scale) > 1e-9 for s in seen):
            starts.append((q, where))
            seen.append(q)
    return starts


def _multistart(runs: _SolverRuns, name: str, solve, starts: list[tuple[np.ndarray, str]], failures,
                tol: float) -> None:
    """Run ``solve(q)`` from every start; each run a labelled result in ``runs.multistart``; one
    that ends more than ``tol`` above ``runs.best`` replaces it (within ``tol`` the answer already
    found is kept: the paper start's stays the independent answer). A run far below the global
    check's maximum is marked later (:func:`local_mark`)."""
    t0, found = time.perf_counter(), []
    for q, where in starts:
        try:
            sol = solve(q)
        except failures as err:
            runs.notes.append(f"{name} multistart from {where} failed: {type(err).__name__}: {err}")
            continue
        sol.notes.append(f"started from {where} (multistart)")
        runs.multistart.append(_labelled(f"{name} multistart from {where}", sol, where, independent=False))
        found.append(sol.alpha_certified)
        if runs.best is None or sol.alpha_certified > runs.best.alpha_certified * (1 + tol):
            runs.best = sol
    if found:
        runs.notes.append(f"{name} multistart: {len(found)} of {len(starts)} starts answered, alpha in "
                          f"[{min(found):.6g}, {max(found):.6g}] ({time.perf_counter() - t0:.2f} s)")


def _run_ipopt(ap: AxisProblem, ns: NLPSolver, sc: ParameterScan, q_known: np.ndarray, a_known: float, tol: float,
               restart: bool, starts: list[tuple[np.ndarray, str]] = (), fallback_starts: int = 5) -> _SolverRuns:
    """IPOPT from the paper's start (no start from the scan: this run must be independent of
    it; when it fails, up to ``fallback_starts`` of the solver's own default starts in all), then, with ``restart``, from the dense scan's best point when it ended more than ``tol``
    below the best alpha known, then from each of ``starts`` (the multistart, ``runs.multistart``)."""
    runs = _SolverRuns()
    try:
        runs.paper_start = runs.best = ns.solve(multistart=fallback_starts, always_multistart=False)
    except SolverError as err:
        runs.errors.append(err)
        runs.notes.append(f"IPOPT from the paper's start failed: {err}")
    nlp = runs.best
    if restart and (nlp is None or a_known > nlp.alpha_certified * (1 + tol)) and a_known > 0:
        label = "IPOPT restarted from the dense scan's best point"
        q_from = sc.Q[sc.best] if sc.alpha.max() > 0 else q_known
        try:
            again = ns.solve(q0=q_from, multistart=1)
            runs.restarts.append(_labelled(label, again, "the dense scan's best point", independent=False))
            if nlp is not None:
                runs.notes.append(f"IPOPT from the paper's start stopped at a local optimum (alpha "
                                  f"{nlp.alpha:.6g}, rho {nlp.params[0]['rho']:.4g}); restarted from the scan's "
                                  f"best point: alpha {again.alpha:.6g}")
            if nlp is None or again.alpha_certified > nlp.alpha_certified:
                runs.best = again
        except SolverError as err:
            runs.notes.append(f"{label} failed: {err}")
    _multistart(runs, "IPOPT", lambda q: ns.solve(q0=q, multistart=1), list(starts), SolverError, tol)
    return runs


def _run_cccp(cs: CCCPSolver, sc: ParameterScan, opt, nlp: DesignSolution | None, a_known: float, tol: float,
              restart: bool, starts: list[tuple[np.ndarray, str]] = ()) -> _SolverRuns:
    """The CCCP from the paper's start, then restarts from better points known, then from each
    of ``starts`` (the multistart, ``runs.multistart``).

    The CCCP is local (paper section 5): from the paper's start it can stop at a stationary
    point (e.g. the plateau rho < 1e-3 where |V| has no slope in rho). With ``restart`` it is run
    again from the dense scan's best point, the exact search's maximum and IPOPT's answer, each
    while it still ends more than ``tol`` below the best of them; every restart is a separate,
    labelled result.
    """
    runs = _SolverRuns()
    try:
        runs.paper_start = runs.best = cs.solve()
        runs.paper_start_outcome = cccp_outcome(runs.best, a_known, tol)
        one_status(runs.paper_start, runs.paper_start_outcome)
    except (InfeasibleError, SolverError) as err:
        runs.errors.append(err)
        runs.notes.append(f"CCCP from the paper's start failed: {type(err).__name__}: {err}")
    try:                  # the paper's own procedure, its own result (never the chosen design)
        runs.paper_mode = cs.solve(mode="paper")
        runs.paper_mode_outcome = cccp_outcome(runs.paper_mode, a_known, tol)
        one_status(runs.paper_mode, runs.paper_mode_outcome)
    except (InfeasibleError, SolverError) as err:
        runs.paper_mode_outcome = infeasible_outcome(err, "paper")
    cands = [(sc.Q[sc.best], float(sc.alpha.max()), "the dense scan's best point"),
             (np.asarray(opt.q), opt.alpha, "the exact search's maximum")]
    if nlp is not None:
        cands.append((np.asarray(nlp.q), nlp.alpha_certified, "IPOPT's answer"))
    best_known = max(c[1] for c in cands)
    first = runs.best
    for q_from_pt, a_from, where in cands:
        a_now = runs.best.alpha_certified if runs.best else 0.0
        if not restart or a_now * (1 + tol) >= best_known or a_from <= a_now * (1 + tol):
            continue
        label = f"CCCP restarted from {where}"
        try:
            again = cs.solve(q_start=q_from_pt)
        except (InfeasibleError, SolverError) as err:
            runs.notes.append(f"{label} failed: {err}")
            continue
        again.notes.append(f"started from {where}")
        outcome = cccp_outcome(again, a_known, tol)
        one_status(again, outcome)
        runs.restarts.append(_labelled(label, again, where, independent=False, outcome=outcome))
        if first is not None:
            rhos = ", ".join(f"{p['rho']:.4g}" for p in first.params)
            runs.notes.append(f"CCCP from the paper's start stopped at a local optimum (alpha {first.alpha:.6g}, "
                              f"rho {rhos}); restarted from {where}: alpha {again.alpha:.6g}")
        else:
            runs.notes.append(f"CCCP from the paper's start failed; from {where}: alpha {again.alpha:.6g}")
        if runs.best is None or again.alpha_certified > runs.best.alpha_certified:
            runs.best = again

    def from_start(q):
        sol = cs.solve(q_start=q)
        one_status(sol, cccp_outcome(sol, a_known, tol))
        return sol

    _multistart(runs, "CCCP", from_start, list(starts), (InfeasibleError, SolverError), tol)
    return runs


def _raise_without_answer(ap: AxisProblem, ipopt: _SolverRuns, cccp: _SolverRuns, a_known: float) -> None:
    """InfeasibleError (no feasible point) or SolverError (every solver failed) when no run answered."""
    if ipopt.best is not None or cccp.best is not None:
        return
    errors = ipopt.errors + cccp.errors
    if any(isinstance(e, InfeasibleError) for e in errors) or a_known < ap.settings.alpha_bounds[0]:
        raise InfeasibleError(f"axis {ap.name!r}: no feasible design: " + "; ".join(str(e) for e in errors))
    raise SolverError(f"axis {ap.name!r}: every solver failed: " + "; ".join(str(e) for e in errors))


def _global_comparison(opt, ipopt: _SolverRuns, cccp: _SolverRuns, tol: float) -> dict:
    """Every run (each solver's best and its paper-start run) against the exact maximum;
    ``passed`` says whether the answers the design uses (each solver's best) are within ``tol``."""
    answers, reasons = {}, {}
    for label, sol in (("IPOPT", ipopt.best), ("CCCP", cccp.best)):
        if sol is not None:
            answers[label] = sol.alpha_certified
            reasons[label] = f"status {sol.status}"
    if cccp.paper_mode is not None:
        answers["CCCP as the paper states it"] = cccp.paper_mode.alpha
        reasons["CCCP as the paper states it"] = cccp.paper_mode_outcome["why"] or ""
    if cccp.paper_start is not None:
        answers["CCCP from the paper's start"] = cccp.paper_start.alpha_certified
        reasons["CCCP from the paper's start"] = cccp.paper_start_outcome["why"] or ""
    if ipopt.paper_start is not None:
        answers["IPOPT from the paper's start"] = ipopt.paper_start.alpha_certified
        reasons["IPOPT from the paper's start"] = f"IPOPT status {ipopt.paper_start.status} (a local optimum)"
    glob = compare_with_global(opt, answers, tol, reasons)
    glob["passed"] = all(r["within_tolerance"] for r in glob["solvers"] if r["label"] in ("IPOPT", "CCCP"))
    return glob


def local_mark(alpha: float, alpha_exact: float, tol: float) -> str | None:
    """The mark of a run that ends more than ``tol`` below the global check's maximum (else None).

    Parameters
    ----------
    alpha : float
        The run's certified alpha.
    alpha_exact : float
        The global check's maximum.
    tol : float
        Relative tolerance.
    """
    if alpha_exact > 0 and alpha < (1 - tol) * alpha_exact:
        return f"local: {100 * (1 - alpha / alpha_exact):.3g} % below the global check's maximum {alpha_exact:.6g}"
    return None


#: Statuses that already say a run fell short (the CCCP's outcomes): no mark needed.
_SAYS_SHORT = frozenset({"stalled", "never_iterated", "bracket_top_feasible", "infeasible"})


def _mark_local_optima(ipopt: _SolverRuns, cccp: _SolverRuns, restarts: list[dict], alpha_exact: float,
                       tol: float) -> None:
    """No run that ends far below the global check's maximum keeps a bare "optimal" (or "converged"):
    its status carries the mark :func:`local_mark` (and ``below_global`` in its record)."""
    sols = {id(s): s for s in (ipopt.best, ipopt.paper_start, cccp.best, cccp.paper_start, cccp.paper_mode)
            if s is not None}
    for sol in sols.values():
        mark = local_mark(sol.alpha if sol.bracket.get("mode") == "paper" else sol.alpha_certified, alpha_exact, tol)
        if mark and "local:" not in sol.status and sol.status not in _SAYS_SHORT:
            sol.status = f"{sol.status} ({mark})"
            sol.stats["below_global"] = mark
    for r in restarts:
        mark = local_mark(r["alpha"], alpha_exact, tol)
        if mark and "local:" not in str(r["status"]) and r["status"] not in _SAYS_SHORT:
            r["status"] = f"{r['status']} ({mark})"
            r["below_global"] = mark


def _best_point(ap: AxisProblem, opt, nlp: DesignSolution | None, cccp: DesignSolution | None):
    """The best certified ``(alpha, q)`` of the exact search and the solvers; InfeasibleError when
    even it lies below ``alpha_min`` (the specification asks for more than any filter gives).

    A solver's alpha counts for no more than ``alpha_star`` at its point, evaluated here (the
    solvers certify exactly that number, so this changes nothing for them): a certificate above
    it is for the global check to report, not for the near-optimal range to start from.
    """
    cands = [(opt.alpha, np.asarray(opt.q))] + [(min(s.alpha_certified, ap.alpha_star(np.asarray(s.q))[0]),
                                                 np.asarray(s.q)) for s in (nlp, cccp) if s is not None]
    alpha_best, q_best = max(cands, key=lambda c: c[0])
    if alpha_best < ap.settings.alpha_bounds[0]:
        raise InfeasibleError(f"axis {ap.name!r}: no feasible design for alpha >= alpha_min = "
                              f"{ap.settings.alpha_bounds[0]:.6g}: the best certified alpha (IPOPT, CCCP, the dense "
                              f"scan and the exact search) is {alpha_best:.6g}; lower alpha_min or relax the margins")
    return alpha_best, q_best


def _near_optimal_candidates(ap: AxisProblem, sc: ParameterScan, opt, q_best: np.ndarray,
                             local_scan_kwargs: dict | None) -> tuple[ParameterScan, ParameterScan | None]:
    """The sampled points the near-optimal set and the tie-breaks choose from: the dense scan, the
    exact search's samples and, with several filters (where random samples rarely come within
    ``near_tol`` of the optimum), a :func:`local_scan` around the best point (also returned)."""
    local = None
    parts = [sc, ParameterScan(Q=opt.samples_q, alpha=opt.samples_alpha,
                               stability_margin=opt.samples_stability_margin, kind="exact", wall_time_s=0.0)]
    if sc.kind != "grid":
        local = local_scan(ap, q_best, **(local_scan_kwargs or {}))
        parts.append(local)
    merged = ParameterScan(Q=np.vstack([p.Q for p in parts]), alpha=np.concatenate([p.alpha for p in parts]),
                           stability_margin=np.concatenate([p.stability_margin for p in parts]),
                           kind="+".join(p.kind for p in parts), wall_time_s=sum(p.wall_time_s for p in parts))
    return merged, local


def _design_notes(ap: AxisProblem, chosen: dict, no: NearOptimal, alpha_best: float, near_tol: float,
                  tie_break: str, glob: dict) -> list[str]:
    """Notes on the chosen point: a rho on a bound of (23), a flat optimum, a failed global check."""
    notes = []
    for j, (p, spec) in enumerate(zip(chosen["params"], ap.filters)):
        if p["rho"] >= spec.rho_max * (1 - 1e-6) or p["rho"] <= spec.rho_min * (1 + 1e-6):
            upper = p["rho"] >= spec.rho_max * (1 - 1e-6)
            why = (" (the binding rows ask for a wider filter than (23) allows)" if upper
                   else " (the filter does not help: it only narrows towards an internal model)")
            bound = "upper bound rho_max" if upper else "lower bound rho_min"
            notes.append(f"filter {j}: rho = {p['rho']:.4g} sits at its {bound}: "
                         f"the optimum is on the bound of (23), not interior{why}")
    for j, (r0, r1) in enumerate(no.rho_range):
        if r1 > 1.5 * r0:
            notes.append(f"flat optimum: alpha within {near_tol:.0%} of {alpha_best:.6g} for rho{j} in "
                         f"[{r0:.4g}, {r1:.4g}]; rho is not determined by alpha alone (tie-break: {tie_break})")
    if not glob["passed"]:
        notes.append("global check failed: " + glob["text"])
    return notes


def design_axis(problem: AxisProblem, tie_break: str = "max_alpha", near_tol: float = 0.01,
                solvers: tuple[str, ...] = ("ipopt", "cccp"), scan_kwargs: dict | None = None,
                nlp_solver: NLPSolver | None = None, cccp_solver: CCCPSolver | None = None,
                restart: bool = True, local_scan_kwargs: dict | None = None,
                global_kwargs: dict | None = None, multistart: tuple[str, ...] | None = None,
                nlp_fallback_starts: int = 5) -> AxisDesign:
    """Design one axis with both solvers and cross-check them (see module docstring).

    Each solver runs first from the paper's start; those two runs are the independent ones
    whose agreement is reported. Both are local: with ``restart``, a solver that ended more than
    ``alpha_rtol`` below the best point known (the dense scan's best, then for the CCCP IPOPT's
    answer) is run again from there, and each restart is a separate, labelled result
    (``AxisDesign.restarts``). ``nlp`` / ``cccp`` are the best run of each solver; the paper-start
    runs stay in ``nlp_paper_start`` / ``cccp_paper_start``. The global check compares every run
    with the exact maximum of ``alpha_star`` (:func:`casapeak.design.global_check.exact_maximum`).

    The steps: the dense scan (:func:`scan`), the exact maximum, :func:`_run_ipopt`,
    :func:`_run_cccp`, :func:`_global_comparison`, :func:`_best_point`, the near-optimal set
    (:func:`_near_optimal_candidates`, :func:`near_optimal`), the tie-break, the exact check and
    :func:`regime` at the chosen point, :func:`_design_notes`.

    Raises InfeasibleError when the specification has no feasible point (the CCCP's alpha_min
    fails and IPOPT finds nothing feasible), SolverError when every solver failed.

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    tie_break : str
        How to pick among near-optimal points (:data:`TIE_BREAKS`).
    near_tol : float
        Relative distance below the best alpha that counts as near-optimal.
    solvers : tuple of str
        ``"ipopt"`` and/or ``"cccp"``.
    scan_kwargs, local_scan_kwargs, global_kwargs : dict, optional
        Passed to :func:`scan`, :func:`local_scan` and the exact search (whose ``sample_floor``
        defaults to ``1 - near_tol``, so that its samples hold the whole near-optimal set).
    nlp_solver, cccp_solver : NLPSolver, CCCPSolver, optional
        Solvers to reuse (default built on the problem).
    restart : bool
        Run a solver again from the best known point when it ended below it (above).
    multistart : tuple of str, optional
        Solvers that also run from every start of :func:`multistart_starts` (the box's corners,
        the global check's best point), each run a labelled restart, the best kept; default
        :data:`MULTISTART_SOLVERS` (both; ``()`` turns it off). Each start costs one solve: a
        free ``w0`` doubles the corners.
    nlp_fallback_starts : int
        IPOPT's starts in all when the paper's start fails (``solvers.multistart`` of the study
        configuration; :meth:`casapeak.design.nlp.NLPSolver.solve`).
    """
    _check_design_arguments(tie_break, solvers)
    multistart = MULTISTART_SOLVERS if multistart is None else tuple(multistart)
    if any(m not in ("ipopt", "cccp") for m in multistart):
        raise SpecificationError(f"multistart must be a subset of ('ipopt', 'cccp'); got {multistart!r}")
    ap = problem
    # The checks (agreement, global check, the CCCP's outcome, restarts) use the bisection's
    # tolerance, but never below near_tol (1 %): a tolerance at float resolution (1e-300) would
    # otherwise call every solver "stalled" and every comparison failed.
    tol = max(ap.settings.alpha_rtol, near_tol)
    timings = {}
    t0 = time.perf_counter()
    sc = scan(ap, **(scan_kwargs or {}))
    timings["scan"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    opt = exact_maximum(ap, **{"sample_floor": 1.0 - near_tol, **(global_kwargs or {})})
    timings["global_check"] = time.perf_counter() - t0
    a_known = max(float(sc.alpha.max()), opt.alpha)
    q_known = opt.q if opt.alpha >= sc.alpha.max() else sc.Q[sc.best]
    starts = multistart_starts(ap, opt) if multistart else []
    ipopt_runs, cccp_runs = _SolverRuns(), _SolverRuns()   # empty: that solver is not run
    if "ipopt" in solvers:
        t0 = time.perf_counter()        # with the solver's build when this axis has none yet
        ipopt_runs = _run_ipopt(ap, ap.solver("ipopt", NLPSolver, nlp_solver), sc, q_known, a_known, tol, restart,
                                starts if "ipopt" in multistart else [], nlp_fallback_starts)
        timings["ipopt"] = time.perf_counter() - t0
    if "cccp" in solvers:
        t0 = time.perf_counter()
        cccp_runs = _run_cccp(ap.solver("cccp", CCCPSolver, cccp_solver), sc, opt, ipopt_runs.best, a_known, tol,
                              restart, starts if "cccp" in multistart else [])
        timings["cccp"] = time.perf_counter() - t0
    _raise_without_answer(ap, ipopt_runs, cccp_runs, a_known)
    nlp, cccp = ipopt_runs.best, cccp_runs.best
    restarts = ipopt_runs.restarts + cccp_runs.restarts
    multistart_runs = ipopt_runs.multistart + cccp_runs.multistart
    t0 = time.perf_counter()
    glob = _global_comparison(opt, ipopt_runs, cccp_runs, tol)
    agreement = _explain(ipopt_runs.paper_start, cccp_runs.paper_start, cccp_runs.paper_start_outcome, nlp, cccp,
                         sc, glob, tol, restarts, multistart_runs)
    _mark_local_optima(ipopt_runs, cccp_runs, restarts + multistart_runs, glob["alpha_exact"], tol)
    alpha_best, q_best = _best_point(ap, opt, nlp, cccp)
    sc_near, local = _near_optimal_candidates(ap, sc, opt, q_best, local_scan_kwargs)
    no = near_optimal(ap, sc_near, alpha_best, near_tol, q_best=q_best)
    chosen = _choose(ap, tie_break, nlp, cccp, sc_near, (1 - near_tol) * alpha_best)
    ap.require_within_bounds(np.asarray(chosen["q"]), f"the tie-break {tie_break!r}")
    chosen_check = ap.check(np.asarray(chosen["q"]), chosen["alpha"])
    reg = regime(ap, q_best, alpha_best)
    timings["crosscheck"] = time.perf_counter() - t0 + timings["scan"] + timings["global_check"]
    timings["total"] = sum(timings.get(k, 0.0) for k in ("ipopt", "cccp", "crosscheck"))
    notes = ipopt_runs.notes + cccp_runs.notes
    notes += _design_notes(ap, chosen, no, alpha_best, near_tol, tie_break, glob)
    return AxisDesign(axis=ap.name, nlp=nlp, cccp=cccp, agreement=agreement, scan=sc, near_optimal=no,
                      tie_break=tie_break, chosen=chosen, chosen_check=chosen_check, timings_s=timings, notes=notes,
                      cccp_paper_start=cccp_runs.paper_start, nlp_paper_start=ipopt_runs.paper_start,
                      local_scan=local, global_check=glob, restarts=restarts,
                      cccp_paper_start_outcome=cccp_runs.paper_start_outcome, regime=reg,
                      cccp_paper_mode=cccp_runs.paper_mode, cccp_paper_mode_outcome=cccp_runs.paper_mode_outcome,
                      multistart=multistart_runs)


__all__ = ["AxisDesign", "CCCP_OUTCOMES", "NearOptimal", "ParameterScan", "TIE_BREAKS", "cccp_outcome", "design_axis",
           "infeasible_outcome", "local_mark", "one_status",
           "local_scan", "near_optimal", "regime", "scan", "KINDS", "alpha_profile", "MULTISTART_SOLVERS",
           "multistart_starts"]


def alpha_profile(ap, axis_design: AxisDesign, n_rho: int = 200) -> dict[str, np.ndarray]:
    """Largest feasible alpha against rho of the first filter, eta and f0 held at the chosen design's.

    Parameters
    ----------
    ap : AxisProblem
        The axis's problem (its filters' rho bounds and its batch evaluation of alpha*).
    axis_design : AxisDesign
        The axis's design; its chosen filter parameters give eta, f0 and the other filters.
    n_rho : int
        Points of the profile, log-spaced over the first filter's ``[rho_min, rho_max]``.

    Returns
    -------
    dict of str to ndarray
        ``<axis>_profile_rho`` and ``<axis>_profile_alpha`` (the study's design arrays).
    """
    chosen = axis_design.chosen["params"]
    spec = ap.filters[0]
    rho = np.logspace(np.log10(spec.rho_min), np.log10(spec.rho_max), n_rho)
    Q = np.array([ap.q_from_params([dict(chosen[0], rho=r)] + list(chosen[1:])) for r in rho])
    return {f"{ap.name}_profile_rho": rho, f"{ap.name}_profile_alpha": ap.batch_alpha_star(Q)}
