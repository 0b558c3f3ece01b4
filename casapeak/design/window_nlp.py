"""IPOPT on the design problem with the scan window's condition (:mod:`casapeak.design.window`).

The same CasADi rows as :mod:`casapeak.design.nlp` (the squares of (24), (26), (28),
``|V_r|^2 - W_r^2 |U_r|^2 >= 0`` on every row of the grid, each scaled by ``|V_r|^2`` at the
start), plus the window: with ``e_k(q)`` the window's predicted samples divided by their
peak-to-peak without the filters, two auxiliary variables bound them,
``e_min <= e_k(q) <= e_max``, so that ``e_max - e_min`` is the window's exact peak-to-peak ratio
(no smoothing). Two objectives:

- ``"alpha"``: maximise alpha subject to (20)-(22) and ``e_max - e_min <= max_ratio``;
- ``"window"``: minimise ``e_max - e_min`` subject to (20) and (21); alpha is then the point's
  certified ``alpha_star`` (the sensitivity weight it meets), not an objective.

The window samples and their Jacobian come from the damped transform (a CasADi ``Callback``,
exact first derivatives); IPOPT uses a limited-memory Hessian. The answer is re-checked on the
exact rows (``alpha_star``) and the window re-predicted at the returned point; a solve that fails
either is reported as such, never as a result.
"""

from __future__ import annotations

import time
import casadi as ca
import numpy as np

from casapeak.design import status as statuses
from casapeak.design.conditions import WINDOW
from casapeak.design.nlp import filter_variables
from casapeak.design.problem import AxisProblem, casadi_name
from casapeak.design.window import WindowLoop
from casapeak.exceptions import SpecificationError

__all__ = ["OBJECTIVES", "WindowSolve", "solve_in_window"]

#: What the window-constrained problem optimises (module docstring).
OBJECTIVES = ("alpha", "window")

#: Relative tightening of the stability rows (20)/(21), as in :data:`casapeak.design.nlp.STABILITY_MARGIN`.
STABILITY_MARGIN = 1e-7

_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-8,
            "ipopt.max_iter": 200, "ipopt.hessian_approximation": "limited-memory",
            "ipopt.honor_original_bounds": "yes", "ipopt.mu_strategy": "adaptive"}


class _WindowSamples(ca.Callback):
    """``theta -> e_k / p2p_without`` over the window; ``theta`` = (rho_j, eta_j, w0_j) per filter."""

    def __init__(self, name: str, wl: WindowLoop, n_filters: int, index: np.ndarray, jacobian: bool = True):
        ca.Callback.__init__(self)
        self.wl, self.nf, self.with_jacobian = wl, n_filters, jacobian
        self.index = np.asarray(index, dtype=int)
        self._jac = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(3 * self.nf, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.index.size, 1)

    def params(self, theta) -> list[dict]:
        th = np.asarray(theta, dtype=float).ravel()
        return [{"rho": th[3 * j], "eta": th[3 * j + 1], "freq_hz": th[3 * j + 2] / (2 * np.pi)} for j in range(self.nf)]

    def eval(self, arg):
        return [self.wl.error(self.params(arg[0]))[self.index] / self.wl.p2p_without]

    def has_jacobian(self):
        return self.with_jacobian

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _WindowJacobian(name, self, opts)
        return self._jac


class _WindowJacobian(ca.Callback):
    def __init__(self, name: str, parent: _WindowSamples, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2        # theta, the nominal output

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(3 * self.parent.nf, 1) if i == 0 else ca.Sparsity.dense(self.parent.index.size, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.index.size, 3 * self.parent.nf)

    def eval(self, arg):
        p = self.parent
        wrt = [(j, name) for j in range(p.nf) for name in ("rho", "eta", "w0")]
        _, J = p.wl.error_and_jacobian(p.params(arg[0]), wrt)
        return [J[p.index] / p.wl.p2p_without]


class WindowSolve(dict):
    """The record of one window-constrained solve (a dict, JSON-ready except ``q``).

    Keys: ``objective``, ``q`` (ndarray), ``params``, ``alpha_certified``, ``stability_ok``,
    ``ratio`` (the window's peak-to-peak ratio predicted over the whole window at ``q``),
    ``status``, ``return_status``, ``success``, ``iter_count``, ``rounds``, ``samples`` (window
    samples IPOPT saw in the last round), ``wall_time_s``, ``max_ratio``, ``start`` (the start
    point's params, ratio and alpha).
    """


def _z_layout(ap: AxisProblem):
    """IPOPT's filter variables as :class:`casapeak.design.nlp.NLPSolver` scales them, in MX (the window's
    ``Callback`` takes MX only)."""
    z, lb, ub, q, theta = filter_variables(ap, ca.MX)
    return z, lb, ub, ca.vertcat(*q), ca.vertcat(*theta)


def _z_of(ap: AxisProblem, q: np.ndarray) -> list[float]:
    z = []
    for j, spec in enumerate(ap.filters):
        z += [np.log(max(q[3 * j], spec.rho_min)), q[3 * j + 1]]
        if spec.free_freq:
            z.append(np.log(q[3 * j + 2] / (2 * np.pi * spec.freq_hz)))
    return z


def _initial_samples(e: np.ndarray, n_spread: int = 64, n_extreme: int = 32) -> np.ndarray:
    """Window samples IPOPT sees first: every local extremum among the largest and smallest
    values, plus an even spread (the extremes may move in time as the filter changes)."""
    order = np.argsort(e)
    spread = np.linspace(0, e.size - 1, n_spread).astype(int)
    return np.unique(np.concatenate([order[:n_extreme], order[-n_extreme:], spread]))


def _build(ap: AxisProblem, wl: WindowLoop, objective: str, max_ratio: float, index: np.ndarray, q0: np.ndarray,
           options: dict):
    """The nlpsol of one round (the window samples ``index``), its bounds and the ``x -> q`` map."""
    z_f, lb, ub, q, theta = _z_layout(ap)
    cb = _WindowSamples(casadi_name("window", ap.name), wl, len(ap.filters), index)
    e = cb(theta)
    e_hi, e_lo = ca.MX.sym("e_max"), ca.MX.sym("e_min")
    stab = ap.row_stability
    rows = np.arange(ap.n_rows) if objective == "alpha" else np.nonzero(stab)[0]
    D = ap.row_data[rows].copy()
    D[:, 6:8] *= np.where(stab[rows], 1.0 + STABILITY_MARGIN, 1.0)[:, None]
    _, V0 = ap.uv(q0)
    scale = 1.0 / np.maximum(np.abs(V0[rows]) ** 2, 1e-300)
    ure, uim, vre, vim = ap.f_row.map(rows.size, "serial")(q, ca.DM(D.T))
    z_parts = list(z_f) + [e_hi, e_lo]
    lbx, ubx = lb + [-np.inf, -np.inf], ub + [np.inf, np.inf]
    alpha, f, g_window, ub_window, alpha_ref = 0.0, e_hi - e_lo, [], [], None
    if objective == "alpha":
        a0, _ = ap.alpha_star(q0)
        alpha_ref = a0 if a0 > 0 else float(np.sqrt(np.prod(ap.settings.alpha_bounds)))
        la = ca.MX.sym("log_alpha")
        z_parts.insert(0, la)
        lbx.insert(0, -60.0)
        ubx.insert(0, 60.0)
        alpha = alpha_ref * ca.exp(la)
        f = -la
        g_window, ub_window = [e_hi - e_lo], [max_ratio]
    W = ca.DM(D[:, 6]) + alpha * ca.DM(D[:, 7])
    g_rows = (vre.T ** 2 + vim.T ** 2 - W ** 2 * (ure.T ** 2 + uim.T ** 2)) * ca.DM(scale)
    g = ca.vertcat(g_rows, e_hi - e, e - e_lo, *g_window)
    n = index.size
    lbg = np.concatenate([np.zeros(rows.size), np.zeros(2 * n), -np.inf * np.ones(len(g_window))])
    ubg = np.concatenate([np.full(rows.size, np.inf), np.full(2 * n, np.inf), ub_window])
    x = ca.vertcat(*z_parts)
    solver = ca.nlpsol(casadi_name("window_nlp", ap.name), "ipopt", {"x": x, "f": f, "g": g}, options)
    return solver, (lbx, ubx, lbg, ubg), ca.Function("q_of", [x], [q]), alpha_ref, cb


def solve_in_window(ap: AxisProblem, wl: WindowLoop, q0: np.ndarray, objective: str = "window",
                    max_ratio: float = 1.0, ipopt_options: dict | None = None, max_rounds: int = 8) -> WindowSolve:
    """IPOPT on ``ap`` with the window condition of ``wl``, from ``q0`` (module docstring).

    IPOPT sees a few hundred of the window's samples at a time (the extremes and an even spread);
    after each solve the whole window is predicted at the answer and the samples that break the
    bounds ``e_min <= e_k <= e_max`` are brought in, warm-started, until none does (as the rows
    of :class:`casapeak.design.nlp.NLPSolver` are chosen).

    Parameters
    ----------
    ap : AxisProblem
        The axis problem (its rows (20)-(22)).
    wl : WindowLoop
        The axis's window predictor.
    q0 : ndarray (n_q,)
        Start point, problem coordinates; should meet (20)-(21).
    objective : {"alpha", "window"}
        What to optimise (module docstring).
    max_ratio : float
        The window condition ``p2p_with <= max_ratio p2p_without`` of the ``"alpha"`` objective.
    ipopt_options : dict, optional
        Merged over the defaults (casadi nlpsol option names).
    max_rounds : int
        Rounds of sample generation.
    """
    if objective not in OBJECTIVES:
        raise SpecificationError(f"window objective {objective!r}: expected one of {list(OBJECTIVES)}")
    WINDOW.evaluate(1.0, max_ratio)    # the registry's window condition checks max_ratio
    options = {**_OPTIONS, **(ipopt_options or {})}
    q0 = np.asarray(q0, dtype=float)
    a0, _ = ap.alpha_star(q0)
    e0 = wl.error(ap.params_from_q(q0)) / wl.p2p_without
    index = _initial_samples(e0)
    z = _z_of(ap, q0)
    x0 = None
    lo, hi = ap.q_bounds()
    t0 = time.perf_counter()
    rounds, iters, returned, success, missed = 0, 0, [], False, -1
    q_sol, e_full = q0, e0
    while rounds < max_rounds:
        rounds += 1
        solver, (lbx, ubx, lbg, ubg), q_of, alpha_ref, _cb = _build(ap, wl, objective, max_ratio, index, q0, options)
        if x0 is None:
            x0 = z + [float(e0.max()), float(e0.min())]
            if objective == "alpha":
                x0.insert(0, 0.0)     # alpha_ref is alpha_star(q0)
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        st = solver.stats()
        success = bool(st.get("success", False))
        returned.append(str(st.get("return_status", "unknown")))
        iters += int(st.get("iter_count", 0))
        xs = np.asarray(sol["x"]).ravel()
        q_sol = np.clip(np.asarray(q_of(xs)).ravel(), lo, hi)
        e_full = wl.error(ap.params_from_q(q_sol)) / wl.p2p_without
        e_hi, e_lo = xs[-2], xs[-1]
        tol = 1e-7 * max(e_hi - e_lo, 1e-12)
        broken = np.nonzero((e_full > e_hi + tol) | (e_full < e_lo - tol))[0]
        missed = int(broken.size)
        if not success or missed == 0:
            break
        worst = broken[np.argsort(-np.maximum(e_full[broken] - e_hi, e_lo - e_full[broken]))][:64]
        index = np.union1d(index, np.union1d(worst, _initial_samples(e_full, 0, 16)))
        x0 = list(xs[:-2]) + [max(e_hi, float(e_full.max())), min(e_lo, float(e_full.min()))]
    wall = time.perf_counter() - t0
    a_cert, stab_ok = ap.alpha_star(q_sol)
    params = ap.params_from_q(q_sol)
    ratio = float(np.ptp(e_full))
    ok_window = objective == "window" or WINDOW.evaluate(ratio, max_ratio) >= -1e-6
    return WindowSolve(objective=objective, q=q_sol, params=params, alpha_certified=a_cert, stability_ok=stab_ok,
                       ratio=ratio, status=statuses.from_ipopt(returned[-1] if returned else None),
                       return_status=returned[-1] if returned else statuses.NOT_RUN,
                       success=success and missed == 0 and stab_ok and ok_window, iter_count=iters, rounds=rounds,
                       samples=int(index.size), wall_time_s=wall,
                       max_ratio=float(max_ratio) if objective == "alpha" else None,
                       start={"params": ap.params_from_q(q0), "ratio": float(np.ptp(e0)),
                              "alpha_certified": float(a0)})
