"""The convex-concave procedure for the designed controllers' linear case: the gains with fixed corners.

With the derivative filter's and the low-pass's corners fixed, the loop of one axis is linear in
the gains ``g = (kp, ki, kd)``: ``L(j w_k) = b_k^T g`` with ``b_k`` complex and known
(:meth:`casapeak.controllers.designed.AxisProblem.pid_basis` times the fixed part). The rows of
:mod:`casapeak.controllers.designed` then read, as in the paper's eqs. (24)-(29) for the peak
filter,

- (20): ``r_m e^c - |b_k^T g + sigma| <= 0``, a constant minus a convex function;
- (21): ``lambda_k e^c |b_k^T g| - |1 + b_k^T g| <= 0``, a convex function minus a convex one;

(``c`` the rows' clearance). The subtracted norm is replaced by its linearisation at the previous
iterate ``g_{l-1}``, ``|a| >= Re(conj(a_{l-1}) a) / |a_{l-1}|`` (the tangent plane of a norm lies
below it), so every step is a second-order-cone program whose feasible points satisfy the exact
rows: an inner approximation, started from a feasible point (the rule's start point of
:func:`casapeak.controllers.designed.start_point`), so every iterate is feasible and the objective
never falls. Each linearised row is divided by ``|a_{l-1}|`` (it stays ~1 at the iterate, whether
``|L|`` is 1e3 or 1e-3 there). Solved by cvxpy with Clarabel, the problem compiled once with its
linearisation as parameters. Iterates until the objective moves by less than ``rtol``.

The window objective (:mod:`casapeak.controllers.designed_window`), ``J = sum W_k / |1 + L_k|^2``,
is minimised through its majoriser at the iterate: ``|1 + L_k| >= t_k``, ``t_k`` the same tangent
plane bound (linear in ``g``, equal to ``|1 + L_k|`` at the iterate), and ``1 / t_k^2`` is convex
for ``t_k > 0``: each step minimises an upper bound of ``J`` tight at the iterate, so ``J`` never
rises.
"""

from __future__ import annotations

import math

import numpy as np

from casapeak.exceptions import InfeasibleError

__all__ = ["solve_cccp"]


def solve_cccp(prob, start, crossover_hz: float, max_iterations: int = 300, rtol: float = 1e-7) -> dict:
    """Maximise the objective over the gains with the corners of ``start`` fixed (module docstring).

    Parameters
    ----------
    prob : casapeak.controllers.designed.AxisProblem
        The axis: fixed part, interaction index, structure, settings.
    start : tuple
        ``(gains, wd, wlp, f_c)`` of the start point (feasible; its corners are kept, rad/s).
    crossover_hz : float
        The Gershgorin band's centre, Hz.
    max_iterations : int
        Convex steps at most.
    rtol : float
        Stop when the objective moved by less than this, relative.

    Returns
    -------
    dict
        ``gains`` (ndarray (3,)), ``objective``, ``iterations``, ``status`` ("converged" or
        "iteration limit"), ``history`` (objective per iterate).

    Raises
    ------
    InfeasibleError
        The start point violates a row (the procedure needs a feasible start), or a step fails.
    """
    import cvxpy as cp


    s = prob.settings
    g0, wd, wlp = np.asarray(start[0], dtype=float), float(start[1]), float(start[2])
    scale = np.where(g0 > 0, g0, 1.0)
    Bc = (prob.G * prob.lowpass(wlp))[None, :] * prob.pid_basis(wd) * scale[:, None]   # (3, K), in x = g / scale
    B = Bc.T                                                                            # (K, 3)
    Br, Bi = B.real, B.imag
    band = prob.band(crossover_hz)
    ib = np.nonzero(band)[0]
    lam = np.asarray(prob.lam, dtype=float)[ib]
    ec = math.exp(s.row_clearance)
    K = B.shape[0]
    circles = prob.circles
    x = cp.Variable(3)
    # linearisations: per circle a row a_k . x >= rhs_k; per band point the SOC's right-hand side
    Ac = [cp.Parameter((K, 3)) for _ in circles]
    rc = [cp.Parameter(K) for _ in circles]
    Ag = cp.Parameter((ib.size, 3))
    rg = cp.Parameter(ib.size)
    cg = cp.Parameter(ib.size, nonneg=True)
    cons = [x >= 0, x <= s.gain_ratio_max]
    if prob.structure.kind == "PI":
        cons.append(x[2] == 0)
    for A_, r_ in zip(Ac, rc):
        cons.append(A_ @ x >= r_)
    if ib.size:
        X = cp.vstack([cp.multiply(cg, Br[ib] @ x), cp.multiply(cg, Bi[ib] @ x)])   # (2, n_band)
        cons.append(cp.SOC(Ag @ x + rg, X, axis=0))
    kind = prob.objective_kind
    iw = prob.window_rows() if kind == "window" else np.zeros(0, dtype=int)
    if kind == "window":
        # minimise J = sum W_k / |1 + L_k|^2 through its majoriser sum W_k / t_k^2, t_k the tangent-plane
        # bound of |1 + L_k| at the iterate (module docstring): a convex step, tight at the iterate
        # t_k in units of |1 + L_k| at the start, W_k over J at the start: the solver sees numbers of
        # order 1 (|1 + L| may be ~1e3 where the weight is)
        m_start = np.abs(1.0 + prob.loop(g0, wd, wlp)[iw])
        W = prob.window.weight[iw] / m_start ** 2 / max(abs(prob.objective(g0, wd, wlp, start)), 1e-300)
        tr, ti, t0 = cp.Parameter(iw.size), cp.Parameter(iw.size), cp.Parameter(iw.size)
        t_expr = (cp.multiply(tr, (Br[iw] / m_start[:, None]) @ x) + cp.multiply(ti, (Bi[iw] / m_start[:, None]) @ x)
                  + t0)
        obj_expr = -(W @ cp.power(t_expr, -2))
    elif kind == "integral":
        obj_expr = x[1] * scale[1]
    else:
        L0 = prob.loop(g0, wd, wlp)
        k = int(np.argmin(np.abs(prob.omega - 2 * math.pi * start[3])))
        u = np.conj(L0[k]) / abs(L0[k])
        obj_expr = u.real * (Br[k] @ x) - u.imag * (Bi[k] @ x)
    obj_scale = 1.0 if kind == "window" else max(abs(prob.objective(g0, wd, wlp, start)), 1e-300)
    problem = cp.Problem(cp.Maximize(obj_expr / obj_scale), cons)

    def linearise(xv):
        L = B @ xv
        if iw.size:
            b0 = 1.0 + L[iw]
            m0 = np.abs(b0)
            tr.value, ti.value, t0.value = b0.real / m0, b0.imag / m0, b0.real / m0 / m_start
        for (sigma, r_m), A_, r_ in zip(circles, Ac, rc):
            a0 = L + sigma
            n0 = np.abs(a0)
            # Re(conj(a0) (B x + sigma)) / |a0|^2 >= r_m e^c / |a0|
            A_.value = (a0.real[:, None] * Br + a0.imag[:, None] * Bi) / (n0 * n0)[:, None]
            r_.value = r_m * ec / n0 - (a0.real * sigma) / (n0 * n0)
        if ib.size:
            b0 = 1.0 + L[ib]
            m0 = np.abs(b0)
            # lambda e^c |B x| <= Re(conj(b0) (1 + B x)) / |b0|, both sides over |b0|
            Ag.value = (b0.real[:, None] * Br[ib] + b0.imag[:, None] * Bi[ib]) / (m0 * m0)[:, None]
            rg.value = b0.real / (m0 * m0)
            cg.value = lam * ec / m0

    xv = np.array([1.0, 1.0, 1.0 if prob.structure.kind == "PID" else 0.0])
    if np.min(prob.rows_numeric(xv * scale, wd, wlp, crossover_hz)) < s.row_clearance * (1 - 1e-9):
        raise InfeasibleError(f"axis {prob.name!r}: the CCCP's start point violates a row (worst "
                              f"{np.min(prob.rows_numeric(xv * scale, wd, wlp, crossover_hz)):.3g}); it needs a "
                              "feasible start")
    history = [prob.objective(xv * scale, wd, wlp, start)]
    status = "iteration limit"
    it = 0
    for it in range(1, max_iterations + 1):
        linearise(xv)
        try:
            problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as err:
            raise InfeasibleError(f"axis {prob.name!r}: CCCP step {it} failed: {err}") from err
        if problem.status not in ("optimal", "optimal_inaccurate") or x.value is None:
            raise InfeasibleError(f"axis {prob.name!r}: CCCP step {it} ended {problem.status!r}")
        x_new = np.clip(np.asarray(x.value, dtype=float), 0.0, None)
        if prob.structure.kind == "PI":
            x_new[2] = 0.0
        # a step may land a hair outside a row through the solver's tolerance: keep the last feasible
        if np.min(prob.rows_numeric(x_new * scale, wd, wlp, crossover_hz)) < 0:
            status = "stalled (solver tolerance)"
            break
        xv = x_new
        history.append(prob.objective(xv * scale, wd, wlp, start))
        if abs(history[-1] - history[-2]) <= rtol * max(abs(history[-1]), 1e-300):
            status = "converged"
            break
    return {"gains": xv * scale, "objective": history[-1], "iterations": it, "status": status,
            "history": history}
