"""Cross-check of the two solvers, the global scan, the near-optimal range and the tie-break.

:func:`design_axis` runs the whole design of one axis: a dense scan of ``alpha_star`` (the exact
largest alpha a parameter point supports, in closed form) over the filter parameters as a global
check, IPOPT from the paper's start and from the scan's best point, the CCCP bisection from the
paper's start, and then evaluates both answers on the exact constraints on the full grid.

The optimum is often flat in rho (alpha within 1 % of its maximum over a wide rho range), so the
CCCP's rho depends on its path while alpha agrees. The result therefore reports the near-optimal
range (every scanned point with ``alpha_star >= (1 - near_tol) alpha_best``) and picks a point in
it by a user-selected tie-break:

``"max_alpha"``         the solver answer with the larger certified alpha (default);
``"largest_margin"``    the near-optimal point whose worst circle/Gershgorin margin is largest;
``"fastest_transient"`` the near-optimal point with the largest ``min_j rho_j w0_j`` (shortest
                        build-up time ``1 / (rho w0)`` of the filter, see eq. 30's caveat);
``"narrowest"``         the near-optimal point with the smallest rho (least effect away from w0).

Both solvers are local. When one ends more than ``alpha_rtol`` below the best point known (the
scan's best or, for the CCCP, IPOPT's answer if higher) it is restarted from that point; the
first answer is kept (``AxisDesign.nlp_paper_start`` / ``cccp_paper_start``) and the restart is
named in the notes and in ``agreement['restarts']`` / ``agreement['explanation']``. With several
filters the global scan is random and rarely comes within ``near_tol`` of the optimum, so the
near-optimal range and the tie-breaks also use :func:`local_scan` samples around the best answer.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from casapeak.design.cccp import CCCPSolver
from casapeak.design.nlp import NLPSolver
from casapeak.design.problem import KINDS, AxisProblem, ConstraintCheck
from casapeak.design.solution import DesignSolution, package_versions
from casapeak.exceptions import InfeasibleError, SolverError, SpecificationError

TIE_BREAKS = ("max_alpha", "largest_margin", "fastest_transient", "narrowest")


@dataclass
class ScanResult:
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
    """The parameters whose alpha is within ``tol`` of the best known alpha."""

    tol: float
    alpha_best: float
    n_points: int
    rho_range: list[tuple[float, float]]      # per filter (min, max) over near-optimal scan points
    eta_range: list[tuple[float, float]]
    freq_range_hz: list[tuple[float, float]]


@dataclass
class AxisDesign:
    """Everything about one axis: both solvers, their agreement, the scan and the chosen point."""

    axis: str
    nlp: DesignSolution | None
    cccp: DesignSolution | None
    agreement: dict
    scan: ScanResult
    near_optimal: NearOptimal
    tie_break: str
    chosen: dict
    chosen_check: ConstraintCheck
    timings_s: dict
    notes: list[str] = field(default_factory=list)
    cccp_paper_start: DesignSolution | None = None
    nlp_paper_start: DesignSolution | None = None
    local_scan: ScanResult | None = None
    versions: dict = field(default_factory=package_versions)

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
                    "wall_time_s": self.local_scan.wall_time_s}}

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
        lines.append(f"  agreement: |dalpha|/alpha = {ag['alpha_rel_diff']:.3g} (tolerance {ag['tolerance']:.3g}) "
                     f"-> {'agree' if ag['within_tolerance'] else 'DISAGREE'}; {ag['explanation']}")
        no = self.near_optimal
        rr = ", ".join(f"[{a:.4g}, {b:.4g}]" for a, b in no.rho_range)
        lines.append(f"  scan best alpha {self.scan.alpha.max():.6g} ({self.scan.alpha.size} points); "
                     f"alpha within {no.tol:.0%} of {no.alpha_best:.6g} for rho in {rr}")
        p = ", ".join(f"rho={x['rho']:.4g} eta={x['eta']:.3g} f0={x['freq_hz']:.4g} Hz" for x in self.chosen["params"])
        lines.append(f"  chosen ({self.tie_break}): alpha={self.chosen['alpha']:.6g} {p}")
        return "\n".join(lines)


def scan(problem: AxisProblem, n_rho: int = 200, n_eta: int = 2, n_freq: int = 9, n_random: int = 3000,
         seed: int = 0) -> ScanResult:
    """Dense scan of ``alpha_star`` (exact, closed form) over the filter parameters.

    One filter: ``n_rho`` log-spaced rho over its bounds x ``n_eta`` etas in ``[0, eta_max]``
    (x ``n_freq`` frequencies across the bounds when w0 is free). Several filters: ``n_random``
    points, rho log-uniform, eta uniform, w0 uniform within bounds (seeded).
    """
    ap = problem
    t0 = time.perf_counter()
    lo, hi = ap.q_bounds()
    if len(ap.filters) == 1:
        spec = ap.filters[0]
        rho = np.logspace(np.log10(spec.rho_min), np.log10(spec.rho_max), n_rho)
        eta = np.linspace(lo[1], hi[1], n_eta if hi[1] > lo[1] else 1)
        w0 = np.linspace(lo[2], hi[2], n_freq) if spec.free_freq else np.array([lo[2]])
        R, E, W0 = np.meshgrid(rho, eta, w0, indexing="ij")
        Q = np.column_stack([R.ravel(), E.ravel(), W0.ravel()])
        kind = "grid"
    else:
        rng = np.random.default_rng(seed)
        u = rng.random((n_random, ap.n_q))
        Q = lo + u * (hi - lo)
        for j in range(len(ap.filters)):
            Q[:, 3 * j] = np.exp(np.log(lo[3 * j]) + u[:, 3 * j] * (np.log(hi[3 * j]) - np.log(lo[3 * j])))
        Q = np.vstack([ap.q_start()[None, :], Q])
        kind = "random"
    alpha, stab = _batch_eval(ap, Q)
    return ScanResult(Q=Q, alpha=alpha, stability_margin=stab, kind=kind, wall_time_s=time.perf_counter() - t0)


def local_scan(problem: AxisProblem, q_center: np.ndarray, n: int = 2000, spread: float = 1.5,
               seed: int = 0) -> ScanResult:
    """Random samples of ``alpha_star`` around ``q_center`` (the centre is the first sample).

    Each ``rho_j`` log-uniform in ``[rho_j / spread, rho_j spread]``, each scaled eta uniform in
    its bounds, a free ``w0_j`` uniform within 1 % of the centre; everything clipped to the
    bounds (23). Used for the near-optimal range when the global scan is random (several filters).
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
    return ScanResult(Q=Q, alpha=alpha, stability_margin=stab, kind="local", wall_time_s=time.perf_counter() - t0)


def _batch_eval(ap: AxisProblem, Q: np.ndarray, chunk: int = 512):
    """``(alpha_star, stability_margin)`` at many points (see :meth:`AxisProblem.batch_eval`)."""
    return ap.batch_eval(Q, chunk)


def near_optimal(problem: AxisProblem, sc: ScanResult, alpha_best: float, tol: float = 0.01) -> NearOptimal:
    """Ranges of the parameters over the scanned points with ``alpha >= (1 - tol) alpha_best``.

    For one filter with fixed w0 the rho edges are refined between grid points (exact 1-D
    evaluation), so the range is accurate to about 0.1 % rather than the grid spacing.
    """
    ap = problem
    thr = (1.0 - tol) * alpha_best
    near = sc.alpha >= thr
    Qn = sc.Q[near]
    rho_r, eta_r, f_r = [], [], []
    for j, spec in enumerate(ap.filters):
        if Qn.size == 0:
            rho_r.append((np.nan, np.nan)); eta_r.append((np.nan, np.nan)); f_r.append((np.nan, np.nan))
            continue
        r0, r1 = float(Qn[:, 3 * j].min()), float(Qn[:, 3 * j].max())
        if sc.kind == "grid" and ap.is_affine:
            eta_best = sc.Q[sc.best, 1]
            r0, r1 = _refine_edge(ap, r0, thr, eta_best, -1), _refine_edge(ap, r1, thr, eta_best, +1)
        rho_r.append((r0, r1))
        eta_r.append((float(Qn[:, 3 * j + 1].min() * spec.eta_max), float(Qn[:, 3 * j + 1].max() * spec.eta_max)))
        f_r.append((float(Qn[:, 3 * j + 2].min() / (2 * np.pi)), float(Qn[:, 3 * j + 2].max() / (2 * np.pi))))
    return NearOptimal(tol=tol, alpha_best=float(alpha_best), n_points=int(near.sum()), rho_range=rho_r,
                       eta_range=eta_r, freq_range_hz=f_r)


def _refine_edge(ap: AxisProblem, rho_edge: float, thr: float, etas: float, direction: int) -> float:
    spec = ap.filters[0]
    step = 1.08  # a little more than the grid's spacing
    a, b = (rho_edge / step, rho_edge) if direction < 0 else (rho_edge, rho_edge * step)
    a, b = max(a, spec.rho_min), min(b, spec.rho_max)
    rr = np.logspace(np.log10(a), np.log10(b), 64)
    Q = np.column_stack([rr, np.full(rr.size, etas), np.full(rr.size, 2 * np.pi * spec.freq_hz)])
    alpha, _ = _batch_eval(ap, Q)
    ok = rr[alpha >= thr]
    if ok.size == 0:
        return rho_edge
    return float(ok.min() if direction < 0 else ok.max())


def _explain(ap: AxisProblem, nlp: DesignSolution | None, cccp: DesignSolution | None, sc: ScanResult,
             tol: float, restarts: list[dict] | None = None) -> dict:
    """Agreement of the two solvers (after any restart) and why they differ, with the restarts."""
    restarts = list(restarts or [])
    a_n = nlp.alpha_certified if nlp else np.nan
    a_c = cccp.alpha_certified if cccp else np.nan
    a_s = float(sc.alpha.max())
    rel = abs(a_n - a_c) / max(a_n, a_c) if nlp and cccp else np.nan
    within = bool(rel <= tol)
    reasons = []
    if nlp is None or cccp is None:
        reasons.append("only one solver produced an answer")
    if cccp is not None and cccp.status == "upper_bound_feasible":
        reasons.append(f"the CCCP bracket capped alpha at {cccp.bracket.get('alpha_ng', np.nan):.4g} "
                       "(alpha_max feasible): widen the bracket")
    best_solver = np.nanmax([a_n, a_c])
    if a_s > best_solver * (1 + tol):
        reasons.append(f"the dense scan found alpha {a_s:.6g} above both solvers ({best_solver:.6g}): local optima")
    if not within and not reasons:
        lower = "IPOPT" if a_n < a_c else "CCCP"
        reasons.append(f"{lower} stopped at a lower local optimum")
    if within and not reasons:
        reasons.append(f"agree within the bisection tolerance; the scan's best ({a_s:.6g}) confirms the optimum "
                       f"(global check passed)")
    for r in restarts:
        who = "CCCP" if r["solver"] == "cccp" else "IPOPT"
        rhos = ", ".join(f"{x:.4g}" for x in (r.get("rhos_paper_start") or [r["rho_paper_start"]]))
        first = (f"stalled at alpha {r['alpha_paper_start']:.6g} (rho {rhos})"
                 if r["alpha_paper_start"] is not None else "failed")
        reasons.insert(0, f"{who} from the paper's start {first}; the agreement is that of its restart from "
                          f"{r['from']} (alpha {r['alpha_restart']:.6g})")
    return {"alpha_nlp": a_n, "alpha_cccp": a_c, "alpha_scan": a_s, "alpha_rel_diff": rel, "tolerance": tol,
            "within_tolerance": within, "global_check_passed": bool(a_s <= best_solver * (1 + tol)),
            "restarted": [r["solver"] for r in restarts], "restarts": restarts,
            "explanation": "; ".join(reasons)}


def _choose(ap: AxisProblem, tie_break: str, nlp, cccp, sc: ScanResult, thr: float) -> dict:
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


def design_axis(problem: AxisProblem, tie_break: str = "max_alpha", near_tol: float = 0.01,
                solvers: tuple[str, ...] = ("ipopt", "cccp"), scan_kwargs: dict | None = None,
                nlp_solver: NLPSolver | None = None, cccp_solver: CCCPSolver | None = None,
                restart: bool = True, local_scan_kwargs: dict | None = None) -> AxisDesign:
    """Design one axis with both solvers and cross-check them (see module docstring).

    Both solvers start from the paper's start (IPOPT also from the scan's best point if that
    start fails). Both are local: with ``restart``, a solver that ended more than ``alpha_rtol``
    below the dense scan is run once more from the scan's best point; the first answer is kept
    in ``AxisDesign.nlp_paper_start`` / ``cccp_paper_start`` and in the notes.

    Raises InfeasibleError when the specification has no feasible point (the CCCP's alpha_min
    fails and IPOPT finds nothing feasible), SolverError when every solver failed.
    """
    if tie_break not in TIE_BREAKS:
        raise SpecificationError(f"tie_break must be one of {TIE_BREAKS}; got {tie_break!r}")
    bad = [s for s in solvers if s not in ("ipopt", "cccp")]
    if bad or not solvers:
        raise SpecificationError(f"solvers must be a non-empty subset of ('ipopt', 'cccp'); got {solvers!r}")
    ap = problem
    timings = {}
    notes = []
    t0 = time.perf_counter()
    sc = scan(ap, **(scan_kwargs or {}))
    timings["scan"] = time.perf_counter() - t0
    nlp = cccp = cccp_paper_start = nlp_paper_start = None
    errors = []
    restarts: list[dict] = []
    if "ipopt" in solvers:
        t0 = time.perf_counter()
        ns = nlp_solver or getattr(ap, "_nlp_solver", None) or NLPSolver(ap)
        ap._nlp_solver = ns
        try:
            nlp = ns.solve(extra_starts=[sc.Q[sc.best]] if sc.alpha.max() > 0 else [], always_multistart=False)
        except SolverError as err:
            errors.append(err)
            notes.append(f"IPOPT failed: {err}")
        if (nlp is not None and restart
                and sc.alpha.max() > nlp.alpha_certified * (1 + ap.settings.alpha_rtol)):
            # IPOPT is local too: restart from the scan's best point, keep the first answer
            try:
                again = ns.solve(q0=sc.Q[sc.best], multistart=1)
                if again.alpha_certified > nlp.alpha_certified:
                    notes.append(f"IPOPT from the paper's start stopped at a local optimum (alpha "
                                 f"{nlp.alpha:.6g}, rho {nlp.params[0]['rho']:.4g}); restarted from the scan's "
                                 f"best point: alpha {again.alpha:.6g}")
                    restarts.append({"solver": "ipopt", "from": "the dense scan's best point",
                                     "q_start": sc.Q[sc.best].tolist(), "alpha_paper_start": nlp.alpha_certified,
                                     "rho_paper_start": nlp.params[0]["rho"],
                                     "rhos_paper_start": [p["rho"] for p in nlp.params],
                                     "alpha_restart": again.alpha_certified})
                    nlp_paper_start, nlp = nlp, again
            except SolverError as err:
                notes.append(f"IPOPT restart from the scan's best point failed: {err}")
        timings["ipopt"] = time.perf_counter() - t0
    if "cccp" in solvers:
        t0 = time.perf_counter()
        cs = cccp_solver or getattr(ap, "_cccp_solver", None) or CCCPSolver(ap)
        ap._cccp_solver = cs
        try:
            cccp = cs.solve()
        except (InfeasibleError, SolverError) as err:
            errors.append(err)
            notes.append(f"CCCP failed: {type(err).__name__}: {err}")
        tol = ap.settings.alpha_rtol
        # The CCCP is local (paper section 5): from the paper's start it can stop at a stationary
        # point (e.g. the plateau rho < 1e-3 where |V| has no slope in rho). Restart it from the
        # dense scan's best point (independent of IPOPT), and if it still ends below IPOPT's
        # answer, from that answer; keep the first answer and record every restart.
        cands = [(sc.Q[sc.best], float(sc.alpha.max()), "the dense scan's best point")]
        if nlp is not None:
            cands.append((np.asarray(nlp.q), nlp.alpha_certified, "IPOPT's answer"))
        first = cccp
        for q_from_pt, a_known, label in cands:
            a_now = cccp.alpha_certified if cccp else 0.0
            best_known = max(c[1] for c in cands)
            if not restart or a_now * (1 + tol) >= best_known or a_known <= a_now * (1 + tol):
                continue
            try:
                again = cs.solve(q_start=q_from_pt)
            except (InfeasibleError, SolverError) as err:
                notes.append(f"CCCP restart from {label} failed: {err}")
                continue
            again.notes.append(f"started from {label}")
            if first is not None:
                rhos = ", ".join(f"{p['rho']:.4g}" for p in first.params)
                notes.append(f"CCCP from the paper's start stopped at a local optimum (alpha {first.alpha:.6g}, "
                             f"rho {rhos}); restarted from {label}: alpha {again.alpha:.6g}")
            else:
                notes.append(f"CCCP from the paper's start failed; from {label}: alpha {again.alpha:.6g}")
            restarts.append({"solver": "cccp", "from": label, "q_start": np.asarray(q_from_pt).tolist(),
                             "alpha_paper_start": first.alpha_certified if first else None,
                             "rho_paper_start": first.params[0]["rho"] if first else None,
                             "rhos_paper_start": [p["rho"] for p in first.params] if first else None,
                             "alpha_restart": again.alpha_certified})
            if cccp is None or again.alpha_certified > cccp.alpha_certified:
                cccp = again
        if cccp is not first:
            cccp_paper_start = first
        timings["cccp"] = time.perf_counter() - t0
    if nlp is None and cccp is None:
        if any(isinstance(e, InfeasibleError) for e in errors) or sc.alpha.max() < ap.settings.alpha_bounds[0]:
            raise InfeasibleError(f"axis {ap.name!r}: no feasible design: " + "; ".join(str(e) for e in errors))
        raise SolverError(f"axis {ap.name!r}: every solver failed: " + "; ".join(str(e) for e in errors))
    t0 = time.perf_counter()
    agreement = _explain(ap, nlp, cccp, sc, ap.settings.alpha_rtol, restarts)
    alpha_best = max([sc.alpha.max()] + [s.alpha_certified for s in (nlp, cccp) if s is not None])
    if alpha_best < ap.settings.alpha_bounds[0]:
        # The specification asks for more than any filter gives: that is infeasibility, not a result.
        raise InfeasibleError(f"axis {ap.name!r}: no feasible design for alpha >= alpha_min = "
                              f"{ap.settings.alpha_bounds[0]:.6g}: the best certified alpha (IPOPT, CCCP and the dense "
                              f"scan) is {alpha_best:.6g}; lower alpha_min or relax the margins")
    local = None
    sc_near = sc
    if sc.kind != "grid":
        # several filters: random samples rarely come within near_tol of the optimum, so the
        # near-optimal range and the tie-breaks also use samples around the best solver point
        best_sol = max((s for s in (nlp, cccp) if s is not None), key=lambda s: s.alpha_certified)
        local = local_scan(ap, np.asarray(best_sol.q), **(local_scan_kwargs or {}))
        sc_near = ScanResult(Q=np.vstack([sc.Q, local.Q]), alpha=np.concatenate([sc.alpha, local.alpha]),
                             stability_margin=np.concatenate([sc.stability_margin, local.stability_margin]),
                             kind="random+local", wall_time_s=sc.wall_time_s + local.wall_time_s)
    no = near_optimal(ap, sc_near, alpha_best, near_tol)
    chosen = _choose(ap, tie_break, nlp, cccp, sc_near, (1 - near_tol) * alpha_best)
    ap.require_within_bounds(np.asarray(chosen["q"]), f"the tie-break {tie_break!r}")
    chosen_check = ap.check(np.asarray(chosen["q"]), chosen["alpha"])
    timings["crosscheck"] = time.perf_counter() - t0 + timings["scan"]
    timings["total"] = sum(timings.get(k, 0.0) for k in ("ipopt", "cccp", "crosscheck"))
    for j, (p, spec) in enumerate(zip(chosen["params"], ap.filters)):
        if p["rho"] >= spec.rho_max * (1 - 1e-6) or p["rho"] <= spec.rho_min * (1 + 1e-6):
            upper = p["rho"] >= spec.rho_max * (1 - 1e-6)
            why = (" (the binding rows ask for a wider filter than (23) allows)" if upper
                   else " (the filter does not help: it only narrows towards an internal model)")
            bound = "upper bound rho_max" if upper else "lower bound rho_min"
            notes.append(f"filter {j}: rho = {p['rho']:.4g} sits at its {bound}: "
                         f"the optimum is on the bound of (23), not interior{why}")
    if ap.filters and len(ap.filters) == 1 and no.rho_range and np.isfinite(no.rho_range[0][0]):
        r0, r1 = no.rho_range[0]
        if r1 > 1.5 * r0:
            notes.append(f"flat optimum: alpha within {near_tol:.0%} of {alpha_best:.6g} for rho in "
                         f"[{r0:.4g}, {r1:.4g}]; rho is not determined by alpha alone (tie-break: {tie_break})")
    return AxisDesign(axis=ap.name, nlp=nlp, cccp=cccp, agreement=agreement, scan=sc, near_optimal=no,
                      tie_break=tie_break, chosen=chosen, chosen_check=chosen_check, timings_s=timings, notes=notes,
                      cccp_paper_start=cccp_paper_start, nlp_paper_start=nlp_paper_start, local_scan=local)


__all__ = ["AxisDesign", "NearOptimal", "ScanResult", "TIE_BREAKS", "design_axis", "local_scan", "near_optimal", "scan",
           "KINDS"]
