"""Solver 1: the exact design problem as a smooth NLP, solved by IPOPT through CasADi ``nlpsol``.

maximise ``alpha`` subject to ``|V_r(q)|^2 - W_r(alpha)^2 |U_r(q)|^2 >= 0`` for every row ``r``
(the squares of (24), (26), (28): smooth, and never a division by ``Fd``), with the scaled variables

    z = [log(alpha / alpha_ref), log(rho_j), eta_j / eta_max_j, log(w0_j / w0_nominal_j) (free w0 only), ...]

Each row is divided by ``|V_r(q_start)|^2`` so that all constraints start near one. IPOPT sees
``settings.nlp_rows`` rows at a time (their data are nlpsol parameters, so the solver is built
once); the rows are chosen by constraint generation against the exact constraints on the full grid.
``nlpsol`` does not raise when IPOPT fails: ``stats()['success']`` and ``return_status`` are read
after every solve, the answer is checked on the exact constraints, and when the default start
fails further starts are tried (``multistart``). A failure of every start raises SolverError.

IPOPT's answer must pass the EXACT check, which is never loosened: IPOPT relaxes the bound
``g >= 0`` by ``bound_relax_factor`` (1e-8), so where the circle (20) or Gershgorin (21) row is
active its point can break that row by ~5e-9. IPOPT therefore sees those rows tightened by
:data:`STABILITY_MARGIN` (relative, costs about 2e-5 of alpha where the circle binds), and a
point that still breaks (20)/(21) is moved towards its start to the feasible side
(:meth:`NLPSolver.back_off`; the alpha lost is recorded in ``stats['backoff']`` and the notes).
Every returned point lies within the bounds (23) (``honor_original_bounds``, clipping, re-check).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from casapeak.design import status as statuses
from casapeak.design.problem import AxisProblem, casadi_name
from casapeak.design.solution import DesignSolution
from casapeak.exceptions import SolverError, SpecificationError

__all__ = ["DEFAULT_IPOPT_OPTIONS", "STABILITY_MARGIN", "NLPSolver", "solve_nlp", "filter_variables"]

#: IPOPT options used unless overridden. Quiet, and a tolerance well below the bisection's 1 %.
#: ``honor_original_bounds``: IPOPT relaxes every bound by ``bound_relax_factor`` (1e-8) while it
#: iterates; project the answer back onto the original variable bounds (the answer is clipped to
#: them once more in :meth:`NLPSolver.q_from` and re-checked).
DEFAULT_IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                         "ipopt.tol": 1e-9, "ipopt.max_iter": 300, "ipopt.mu_strategy": "adaptive",
                         "ipopt.honor_original_bounds": "yes"}

#: Relative tightening of the circle (20) and Gershgorin (21) rows inside IPOPT: IPOPT sees
#: ``(1 + m) W |U| <= |V|``. IPOPT relaxes the constraint bound ``0`` by ``bound_relax_factor``
#: (1e-8) and stops within ``tol``, so at an optimum where (20)/(21) is active its point can
#: break the exact row by ~5e-9 relative; the certified alpha is then 0. With the margin the
#: point lies on the feasible side; the exact check is never loosened. The alpha this costs is
#: of order ``m`` (relative) and is reported (``stats['stability_margin']``).
STABILITY_MARGIN = 1e-7


def filter_variables(ap: AxisProblem, sym=ca.SX):
    """IPOPT's scaled variables of the axis's filters (module docstring) and what they map to.

    Per filter ``log rho``, ``eta / eta_max`` and, for a free frequency, ``log(w0 / w0_nominal)``.

    Parameters
    ----------
    ap : AxisProblem
        The axis problem (its filters and bounds (23)).
    sym : casadi.SX or casadi.MX
        The symbol type (MX where a ``casadi.Callback`` is called on them).

    Returns
    -------
    (z, lb, ub, q, theta) : lists
        The variables and their bounds; the problem coordinates ``(rho, eta / eta_max, w0)`` and the
        physical ``(rho, eta, w0)`` per filter as expressions of them.
    """
    q_lo, q_hi = ap.q_bounds()
    z, lb, ub, q, theta = [], [], [], [], []
    for j, spec in enumerate(ap.filters):
        lr, es = sym.sym(f"log_rho{j}"), sym.sym(f"eta_scaled{j}")
        z += [lr, es]
        lb += [np.log(spec.rho_min), 0.0]
        ub += [np.log(spec.rho_max), q_hi[3 * j + 1]]
        w0n = 2 * np.pi * spec.freq_hz
        if spec.free_freq:
            lw = sym.sym(f"log_w0{j}")
            z.append(lw)
            lb.append(np.log(q_lo[3 * j + 2] / w0n))
            ub.append(np.log(q_hi[3 * j + 2] / w0n))
            w0 = w0n * ca.exp(lw)
        else:
            w0 = sym(w0n)
        rho = ca.exp(lr)
        q += [rho, es, w0]
        theta += [rho, es * spec.eta_max, w0]
    return z, lb, ub, q, theta


class NLPSolver:
    """IPOPT on one :class:`AxisProblem`; the nlpsol object is built once and reused.

    Parameters
    ----------
    problem : AxisProblem
    ipopt_options : dict, optional
        Merged over :data:`DEFAULT_IPOPT_OPTIONS` (casadi nlpsol option names).
    alpha_ref : float, optional
        Scale of alpha; default ``alpha_star(q_start)`` (the alpha of the start point), else the
        geometric mean of ``settings.alpha_bounds``.
    stability_margin : float, optional
        Relative tightening of the rows (20)/(21) inside IPOPT (default :data:`STABILITY_MARGIN`);
        0 gives IPOPT the exact rows (its point may then need the back-off of :meth:`solve_from`).
    """

    def __init__(self, problem: AxisProblem, ipopt_options: dict | None = None, alpha_ref: float | None = None,
                 stability_margin: float = STABILITY_MARGIN):
        self.problem = ap = problem
        self.options = {**DEFAULT_IPOPT_OPTIONS, **(ipopt_options or {})}
        if not (np.isfinite(stability_margin) and 0.0 <= stability_margin < 1e-2):
            raise SpecificationError(f"stability_margin must be in [0, 1e-2) (a relative tightening); "
                                     f"got {stability_margin!r}")
        self.stability_margin = float(stability_margin)
        # (1 + m) on W for the stability rows (the sensitivity rows are certified by alpha_star)
        self._w_factor = np.where(ap.row_stability, 1.0 + self.stability_margin, 1.0)
        qs = ap.q_start()
        if alpha_ref is None:
            a0, ok = ap.alpha_star(qs)
            lo, hi = ap.settings.alpha_bounds
            alpha_ref = a0 if ok and np.isfinite(a0) and a0 > 0 else float(np.sqrt(lo * hi))
        self.alpha_ref = float(alpha_ref)

        # z -> q mapping (the free coordinates only)
        z_parts, q_parts, lbz, ubz, self._z_index = [ca.SX.sym("la")], [], [], [], []
        lo_a, hi_a = ap.settings.alpha_bounds
        lbz.append(np.log(lo_a / self.alpha_ref) - np.log(1e3))
        ubz.append(np.log(hi_a / self.alpha_ref) + np.log(1e3))
        zf, lbf, ubf, q_parts, _ = filter_variables(ap, ca.SX)
        z_parts += zf
        lbz += lbf
        ubz += ubf
        z = ca.vertcat(*z_parts)
        q = ca.vertcat(*q_parts)
        self.n_z = z.numel()
        self.lbz, self.ubz = np.array(lbz), np.array(ubz)
        self._z_to_q = ca.Function("z_to_q", [z], [q])

        # K row slots whose data are nlpsol parameters: the rows in play are chosen by constraint
        # generation (see solve_from) and the solver is built once.
        self.n_slots = K = int(min(ap.settings.nlp_rows, ap.n_rows))
        D = ca.SX.sym("D", 8, K)
        scale = ca.SX.sym("row_scale", K)
        ure, uim, vre, vim = ap.f_row.map(K, "serial")(q, D)   # the same rows the CCCP linearises
        alpha = self.alpha_ref * ca.exp(z[0])
        W = D[6, :] + alpha * D[7, :]
        g = ((vre ** 2 + vim ** 2 - W ** 2 * (ure ** 2 + uim ** 2)) * scale.T).T
        nlp = {"x": z, "p": ca.vertcat(ca.vec(D), scale), "f": -z[0], "g": g}
        t0 = time.perf_counter()
        self.solver = ca.nlpsol(casadi_name("peak_nlp", ap.name), "ipopt", nlp, self.options)
        self.build_time_s = time.perf_counter() - t0

    def _params(self, rows: np.ndarray, q0: np.ndarray) -> np.ndarray:
        ap = self.problem
        _, V = ap.uv(q0)
        sc = 1.0 / np.maximum(np.abs(V[rows]) ** 2, 1e-300)
        data = ap.row_data[rows].copy()
        data[:, 6:8] *= self._w_factor[rows, None]     # the tightened (20)/(21) rows, see STABILITY_MARGIN
        return np.concatenate([data.ravel(), sc])  # vec(D) is column-major: row data contiguous

    def _select(self, ratio: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """K rows: ``keep`` first, then the largest ratios (the violated and near-active rows)."""
        K = self.n_slots
        order = np.argsort(-ratio, kind="stable")
        keep = np.asarray(keep, dtype=int)[:K]
        if keep.size:
            _, first = np.unique(keep, return_index=True)
            keep = keep[np.sort(first)]                      # unique, in the order given
            order = order[~np.isin(order, keep)]
        return np.concatenate([keep, order[:K - keep.size]]).astype(int)

    # --- coordinates ------------------------------------------------------------------------
    def z_from(self, q: np.ndarray, alpha: float) -> np.ndarray:
        """IPOPT's variables ``z`` (module docstring) of the problem point ``q`` and ``alpha``.

        Parameters
        ----------
        q : ndarray (n_q,)
            A point, problem coordinates (``AxisProblem.q_from_params``).
        alpha : float
            Its alpha.
        """
        ap = self.problem
        z = [np.log(alpha / self.alpha_ref)]
        for j, spec in enumerate(ap.filters):
            z += [np.log(max(q[3 * j], spec.rho_min)), q[3 * j + 1]]
            if spec.free_freq:
                z.append(np.log(q[3 * j + 2] / (2 * np.pi * spec.freq_hz)))
        return np.clip(np.array(z, dtype=float), self.lbz, self.ubz)

    def q_from(self, z: np.ndarray) -> np.ndarray:
        """Problem coordinates of ``z``, clipped to the bounds (IPOPT may overstep them by ~1e-8).

        Parameters
        ----------
        z : ndarray
            IPOPT's variables.
        """
        lo, hi = self.problem.q_bounds()
        return np.clip(np.asarray(self._z_to_q(z)).ravel(), lo, hi)

    # --- solving ----------------------------------------------------------------------------
    def solve_from(self, q0: np.ndarray, alpha0: float | None = None, max_rounds: int = 12,
                   alpha_fraction: float = 0.5) -> dict:
        """One IPOPT run from ``q0`` with constraint generation; returns a record (never raises).

        IPOPT sees ``n_slots`` rows at a time; after each solve the exact constraints are evaluated
        on the full grid and the violated rows are brought in (rows active at the previous answer
        stay), warm-started from the previous answer, until no row outside the selection is
        violated (and none inside by more than 1e-4; the reported alpha is then the certified
        ``alpha_star(q)``).
        ``alpha0`` defaults to ``alpha_fraction * alpha_star(q0)``: 0.5 for a cold start (IPOPT
        is robust from there), 0.9 for a warm start near the optimum (a few iterations).

        Parameters
        ----------
        q0 : ndarray (n_q,)
            Start point, problem coordinates (``AxisProblem.q_from_params``).
        alpha0 : float, optional
            Start alpha (default below).
        max_rounds : int
            Rounds of constraint generation.
        alpha_fraction : float
            Fraction of ``alpha_star(q0)`` to start from.
        """
        ap = self.problem
        q0 = np.asarray(q0, dtype=float)
        if alpha0 is None:
            a, ok = ap.alpha_star(q0)
            alpha0 = alpha_fraction * a if ok and np.isfinite(a) and a > 0 else ap.settings.alpha_bounds[0]
        z = self.z_from(q0, alpha0)
        rows = self._select(ap.ratios(q0, alpha0), np.array([], dtype=int))
        t0 = time.perf_counter()
        rounds, iters, returned, success = 0, 0, [], False
        q, alpha, n_viol = q0, alpha0, -1  # q: current point (scales the rows)
        while rounds < max_rounds:
            rounds += 1
            # rows are scaled by |V|^2 at the current point (the start on the first round) so that
            # IPOPT's absolute tolerance is a relative one on every row
            sol = self.solver(x0=z, p=self._params(rows, q), lbx=self.lbz, ubx=self.ubz, lbg=0.0, ubg=np.inf)
            st = self.solver.stats()
            success = bool(st.get("success", False))
            returned.append(str(st.get("return_status", "unknown")))
            iters += int(st.get("iter_count", 0))
            z = np.asarray(sol["x"]).ravel()
            q = self.q_from(z)
            alpha = float(self.alpha_ref * np.exp(z[0]))
            ratio = ap.ratios(q, alpha)
            # Rows in play hold to IPOPT's tolerance (the reported alpha is the certified one,
            # which absorbs that); new rows come in when any row outside the selection is violated.
            outside = np.ones(ap.n_rows, dtype=bool)
            outside[rows] = False
            viol = (outside & (ratio > 1.0)) | (ratio > 1.0 + 1e-4)
            n_viol = int(viol.sum())
            if not success or n_viol == 0:
                break
            active = rows[ratio[rows] > 1.0 - 1e-6]
            rows = self._select(np.where(viol, ratio + 1.0, ratio), active)
        a_star, stab_ok = ap.alpha_star(q)
        backoff = None
        if not stab_ok:
            q, backoff = self.back_off(q, q0, alpha)
            a_star, stab_ok = ap.alpha_star(q)
        dt = time.perf_counter() - t0
        return {"q0": q0.tolist(), "alpha0": float(alpha0), "q": q, "alpha": alpha,
                "alpha_certified": a_star, "stability_ok": stab_ok, "success": success and n_viol == 0,
                "status": statuses.from_ipopt(returned[-1] if returned else None),
                "return_status": returned[-1] if returned else statuses.NOT_RUN, "statuses": returned,
                "rounds": rounds, "violated_rows": n_viol, "iter_count": iters, "wall_time_s": dt,
                "backoff": backoff}

    def back_off(self, q: np.ndarray, q_anchor: np.ndarray, alpha: float) -> tuple[np.ndarray, dict | None]:
        """Move ``q`` (which breaks (20)/(21), typically by rounding) towards ``q_anchor`` until
        the exact circle and Gershgorin rows hold; never loosens the exact check.

        The point tried is ``q + t (q_anchor - q)`` for ``t = 2^-40, 2^-39, ..., 1`` (the
        smallest ``t`` that passes wins; the segment stays inside the box bounds). Returns the
        point and a record ``{'t', 'alpha', 'alpha_certified', 'alpha_lost', 'alpha_lost_rel'}``
        (``alpha`` is IPOPT's), or ``(q, None)`` when the anchor itself breaks (20)/(21).

        Parameters
        ----------
        q : ndarray (n_q,)
            IPOPT's point, problem coordinates (``AxisProblem.q_from_params``).
        q_anchor : ndarray (n_q,)
            A point that meets (20)-(21) (the start).
        alpha : float
            IPOPT's alpha.
        """
        ap = self.problem
        q, q_anchor = np.asarray(q, float), np.asarray(q_anchor, float)
        if not ap.alpha_star(q_anchor)[1]:
            return q, None
        lo, hi = ap.q_bounds()
        for k in range(40, -1, -1):
            t = 2.0 ** -k
            qt = np.clip(q + t * (q_anchor - q), lo, hi)
            a_t, ok = ap.alpha_star(qt)
            if ok:
                return qt, {"t": t, "alpha": float(alpha), "alpha_certified": a_t, "alpha_lost": float(alpha - a_t),
                            "alpha_lost_rel": float((alpha - a_t) / alpha) if alpha > 0 else float("nan")}
        return q, None  # pragma: no cover - t = 1 is the anchor, which passed

    def default_starts(self, n: int) -> list[np.ndarray]:
        """The problem's start point, then ``n - 1`` starts with rho log-spaced over its bounds.

        Parameters
        ----------
        n : int
            Number of starts.
        """
        ap = self.problem
        starts = [ap.q_start()]
        if n > 1:
            for r in np.logspace(-4, -0.5, n - 1):
                q = ap.q_start().copy()
                for j, spec in enumerate(ap.filters):
                    q[3 * j] = float(np.clip(r, spec.rho_min, spec.rho_max))
                starts.append(q)
        return starts

    def solve(self, q0: np.ndarray | None = None, multistart: int = 5, always_multistart: bool = False,
              extra_starts: Sequence[np.ndarray] = ()) -> DesignSolution:
        """Maximise alpha; multistart when the first start fails (or always, for a global check).

        A start counts as good when IPOPT reports success and its point satisfies the exact
        constraints at the returned alpha (to 1e-6 relative). The best good start wins.
        Raises SolverError (with every start's status) when no start is good.

        Parameters
        ----------
        q0 : ndarray (n_q,), optional
            First start, problem coordinates (``AxisProblem.q_from_params``) (default the problem's start).
        multistart : int
            Starts tried when the first fails (or always).
        always_multistart : bool
            Try every start even when the first is good.
        extra_starts : sequence of ndarray (n_q,)
            Warm starts tried after the first (e.g. the CCCP's answer).
        """
        ap = self.problem
        t0 = time.perf_counter()
        starts = [np.asarray(q0, float)] if q0 is not None else []
        starts += self.default_starts(multistart if (always_multistart or q0 is None) else 1)
        warm = [False] + [True] * len(extra_starts) + [False] * (len(starts) - 1)
        starts = starts[:1] + [np.asarray(q, float) for q in extra_starts] + starts[1:]
        records, notes = [], []
        for k, qs in enumerate(starts):
            rec = self.solve_from(qs, alpha_fraction=0.9 if warm[k] else 0.5)
            rec["warm"] = warm[k]
            rec["good"] = bool(rec["success"] and rec["stability_ok"]
                               and rec["alpha_certified"] >= rec["alpha"] * (1 - 1e-4))
            records.append(rec)
            if k == 0 and not rec["good"]:
                notes.append(f"default start failed: IPOPT {rec['return_status']}, certified alpha "
                             f"{rec['alpha_certified']:.4g} vs {rec['alpha']:.4g}; trying {len(starts) - 1} more starts")
            if rec["good"] and not always_multistart and k == 0:
                break
        good = [r for r in records if r["good"]]
        wall = time.perf_counter() - t0
        if not good:
            lines = [f"start {i}: {r['return_status']} (success={r['success']}, alpha={r['alpha']:.4g}, "
                     f"certified={r['alpha_certified']:.4g})" for i, r in enumerate(records)]
            raise SolverError(f"IPOPT failed on axis {ap.name!r} from all {len(records)} starts: " + "; ".join(lines))
        best = max(good, key=lambda r: r["alpha"])
        alpha = min(best["alpha"], best["alpha_certified"])
        lo, hi = ap.settings.alpha_bounds
        if alpha > hi:
            notes.append(f"the optimum alpha {alpha:.4g} lies above the CCCP bracket's alpha_max {hi:.4g}")
        if alpha < lo:
            notes.append(f"the optimum alpha {alpha:.4g} lies below the bracket's alpha_min {lo:.4g}: infeasible spec")
        spread = [r["alpha"] for r in good]
        if len(good) > 1 and max(spread) > min(spread) * (1 + ap.settings.alpha_rtol):
            notes.append(f"starts found different local optima: alpha in [{min(spread):.4g}, {max(spread):.4g}]")
        if best.get("backoff"):
            b = best["backoff"]
            notes.append(f"IPOPT's point broke the circle/Gershgorin condition by rounding; moved "
                         f"{b['t']:.3g} of the way to its start to the feasible side: certified alpha "
                         f"{b['alpha_certified']:.6g}, {100 * b['alpha_lost_rel']:.3g} % below IPOPT's {b['alpha']:.6g}")
        check = ap.check(best["q"], alpha)
        ap.require_within_bounds(best["q"], "IPOPT")
        iterates = [{**r, "q": np.asarray(r["q"]).tolist()} for r in records]
        return DesignSolution(axis=ap.name, solver="ipopt", alpha=alpha, alpha_certified=best["alpha_certified"],
                              params=ap.params_from_q(best["q"]), q=best["q"], success=bool(check.feasible),
                              status=best["status"], check=check, wall_time_s=wall, iterates=iterates,
                              notes=notes, settings={**ap.settings.to_dict(), "ipopt_options": dict(self.options),
                                                     "alpha_ref": self.alpha_ref, "n_starts": len(records)},
                              stats={"n_rows": ap.n_rows, "n_slots": self.n_slots, "n_z": self.n_z,
                                     "build_time_s": self.build_time_s, "iter_count": best["iter_count"],
                                     "rounds": best["rounds"], "stability_margin": self.stability_margin,
                                     "backoff": best.get("backoff"), "return_status": best["return_status"]})


# The same convenience as casapeak.design.cccp.solve_cccp: one per solver, so that each module's API stands alone.
def solve_nlp(problem: AxisProblem, **kwargs) -> DesignSolution:
    """Convenience: ``NLPSolver(problem).solve(**kwargs)`` (the solver is cached on the problem).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    **kwargs
        Passed to :meth:`NLPSolver.solve`.
    """
    return problem.solver("ipopt", NLPSolver).solve(**kwargs)
