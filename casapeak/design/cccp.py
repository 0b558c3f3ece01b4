"""Solver 2: the paper's CCCP (eqs. 24-29) in cvxpy with Clarabel, inside a bisection on alpha.

Each row of the problem (see ``casapeak.design.problem``) reads ``W |U(q)| - |V(q)| <= 0`` with
``U``, ``V`` affine in the parameters ``x = (rho_j, eta_j / eta_max_j)`` of one filter ``j`` when
the others are held (``w0`` fixed; a free ``w0``: below). ``W |U|`` is convex; the subtracted ``|V|`` is replaced by
its linearisation at the previous iterate, ``|V| >= Re(conj(V_prev) V) / |V_prev|`` (eqs. 25, 27,
29, with the plain modulus in the denominator where (25) prints ``|...|^*``, and ``Fd(eta_l)``
in the new term of (29) where the paper prints ``Fd(eta_{l-1})``, by the pattern of (25) and (27)). The linearised row is a second-order cone and an inner approximation: a point it
accepts satisfies the exact row.

Feasibility of one alpha (the inner loop) is a phase-1 problem

    minimise t  s.t.  stability rows (20)/(21) linearised <= 0,
                      sensitivity rows (22) linearised <= t n_r,   bounds (23),

so that every iterate keeps the circle and Gershgorin conditions EXACTLY (the previous iterate is
feasible for the linearised problem, and each step is accepted only after an exact check on the
full grid, backtracking towards the previous iterate if the solver's tolerance broke one) and the
slack ``t`` bounds the exact sensitivity violation: ``W|U(x_l)| - |V(x_l)| <= t_l n_r`` with a
normalisation ``n_r = |V_r|`` fixed at the start of each alpha, so the merit
``max_r (W|U| - |V|)_r / n_r`` never increases from one iterate to the next. alpha is feasible
when the exact check on the full grid passes (never on the linearised slack). The inner loop
stops as converged-infeasible when the merit stops decreasing (by ``cccp_tol``, or after three
iterations by less than 1 % of itself). Several filters per axis are updated one at a time
(block coordinate). A filter with a free ``w0`` moves in its filter coordinates
``x = ((w0/w0n)^2, rho w0/w0n, (eta/eta_max) w0/w0n)``, i.e. ``(a0, a1, b1) = (w0^2, 2 rho w0, 2 eta w0)``
scaled, in which ``Fn = s^2 + a1 s + a0`` and ``Fd = s^2 + b1 s + a0`` are affine jointly, so the step
stays a cone program; the bounds (23) and the band in these coordinates are in :class:`_Step`
(``rho = a1 / (2 sqrt(a0))`` is not linear: ``rho <= rho_max`` is ``a1 <= 2 rho_max sqrt(a0)``, convex;
``rho >= rho_min`` is concave and linearised at the previous iterate, an inner approximation).

The CCCP is local (paper section 5): from the paper's start ``rho = 1e-6`` it can stop at a
stationary point where ``|V|`` has zero slope in rho at the binding row (then the linearisation
sees no gain); ``casapeak.design.crosscheck`` detects this against a dense scan and restarts.

The cvxpy problem is built once with real-valued Parameters only (DPP, compiled once): each
group has ``settings.cccp_rows`` row slots filled, per step, with the rows that are most critical at
the previous iterate; rows outside the slots are checked exactly after every step and brought in
when violated (constraint generation), so the inner-approximation guarantee holds on the full grid.
The linearisation data come from the CasADi row function (value and gradient) of the problem.

Bisection (paper section 4.1): ``alpha_ok`` feasible, ``alpha_ng`` infeasible, geometric midpoint,
stop when ``alpha_ng / alpha_ok - 1 <= alpha_rtol``. Each test starts from the best point so far;
with ``certificates`` (default) the point a test ends at, feasible or not, certifies
``alpha_star(q)`` (closed form, exact) and moves ``alpha_ok`` up to it (``certificates=False``: the
plain bisection). When ``alpha_max`` is
feasible the bracket does not contain the optimum: reported (status ``"upper_bound_feasible"``)
or, with ``settings.widen_bracket``, widened. When ``alpha_min`` fails: InfeasibleError.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from casapeak.design import status as statuses
from casapeak.design.problem import AxisProblem, small_matvec
from casapeak.design.solution import DesignSolution
from casapeak.exceptions import InfeasibleError, SolverError, SpecificationError

__all__ = ["INNER_TOL", "CCCP_MODES", "CCCPSolver", "solve_cccp"]

#: The CCCP's procedures (:meth:`CCCPSolver.solve`): the certified variant and the paper's own.
CCCP_MODES = ("certified", "paper")

#: Tolerance of the exact inner-approximation check, relative to ``max(1, |t|)``: Clarabel's
#: accuracy is ~1e-8 RELATIVE to the size of the numbers. An absolute 1e-7 was broken at large
#: slacks by rounding alone (studies/nlp_vs_cccp.py, measured: grid 2000 at alpha 1e7, t =
#: 59.033997773 against the exact merit 59.033997981, 3.5e-9 relative; alpha bracket [1e3, 1e9]
#: at alpha 1e9, t = 5745.433092 against 5745.433126, 5.9e-9 relative; both iterates had every
#: row in its slots after constraint generation).
INNER_TOL = 1e-7


def _inner_tol(t: float) -> float:
    """The absolute tolerance of the inner-approximation check at slack ``t`` (:data:`INNER_TOL`)."""
    return INNER_TOL * max(1.0, abs(float(t)))


class _Group:
    """Parameters of one group of SOC rows: ``||A0 + A1 x|| <= b0 + B1 x (+ t)``, ``x`` of size ``k``.

    All the numbers of a group are ONE real Parameter ``(m, 3 + 3 k)`` with columns ``Re a0, Im a0,
    b0, Re A1 (k), Im A1 (k), B1 (k)``: cvxpy validates every Parameter assignment (about
    0.15 ms each), so one assignment per group and step instead of six. Slices of a Parameter
    are parameter-affine, so the problem stays DPP (checked in CCCPSolver).
    """

    def __init__(self, m: int, name: str, k: int = 2):
        self.m, self.k = m, k
        self.data = cp.Parameter((m, 3 + 3 * k), name=f"{name}_data")
        self._buf = np.zeros((m, 3 + 3 * k))

    def constraint(self, x, slack=None):
        D, k = self.data, self.k
        rhs = D[:, 2] + D[:, 3 + 2 * k:3 + 3 * k] @ x
        if slack is not None:
            rhs = rhs + slack
        return cp.SOC(rhs, cp.vstack([D[:, 0] + D[:, 3:3 + k] @ x, D[:, 1] + D[:, 3 + k:3 + 2 * k] @ x]), axis=0)

    def set(self, a0, a1, b0, b1):
        buf, k = self._buf, self.k
        buf[:, 0], buf[:, 1], buf[:, 2] = a0.real, a0.imag, b0
        buf[:, 3:3 + k], buf[:, 3 + k:3 + 2 * k], buf[:, 3 + 2 * k:] = a1.real, a1.imag, b1
        self.data.value = buf


class _Step:
    """One compiled cvxpy problem: minimise ``t`` over one filter's coordinates under the
    linearised rows (a stability group and a sensitivity group) and that filter's bounds.

    ``k = 2``, a fixed ``w0``: ``x = (rho, eta / eta_max)`` in a box. ``k = 3``, a free ``w0``:
    the filter coordinates ``x = (x0, x1, x2)`` of :meth:`AxisProblem.x_from_q` (``x0 = (w0 /
    w0n)^2``, ``x1 = rho w0 / w0n``, ``x2 = (eta / eta_max) w0 / w0n``), in which ``Fn`` and ``Fd``
    are affine, with the bounds (23) and the frequency band written in them:

    - band ``w_lo <= w0 <= w_hi``: ``(w_lo / w0n)^2 <= x0 <= (w_hi / w0n)^2`` (linear);
    - ``rho <= rho_max``: ``x1 <= rho_max sqrt(x0)`` (``sqrt`` is concave: a convex constraint);
    - ``eta <= eta_max``: ``x2 <= sqrt(x0)`` (convex; ``x2 <= 0`` when ``eta_max = 0``), ``eta >= 0``: ``x2 >= 0``;
    - ``rho >= rho_min``: ``x1 >= rho_min sqrt(x0)`` is the reverse (a concave function bounded
      below, not convex); it is linearised in the CCCP manner, ``sqrt(x0) <= sqrt(x0p) + (x0 -
      x0p) / (2 sqrt(x0p))`` at the previous iterate ``x0p`` (the tangent lies above the concave
      ``sqrt``), so ``x1 >= rho_min (sqrt(x0p) + (x0 - x0p) / (2 sqrt(x0p)))`` implies the exact
      bound: an inner approximation, holding at the previous iterate.
    """

    def __init__(self, m_stab: int, m_sens: int, k: int):
        self.k = k
        self.x = cp.Variable(k, name="x")
        self.t = cp.Variable(name="t")
        self.stab = _Group(m_stab, "stab", k)
        self.sens = _Group(m_sens, "sens", k)
        self.x_lo = cp.Parameter(k, name="x_lo")
        self.x_hi = cp.Parameter(k, name="x_hi")
        cons = [self.stab.constraint(self.x), self.sens.constraint(self.x, self.t), self.x >= self.x_lo,
                self.x <= self.x_hi, self.t >= -1.0]
        if k == 3:
            self.rho_max = cp.Parameter(nonneg=True, name="rho_max")
            self.eta_hi = cp.Parameter(nonneg=True, name="eta_hi")
            self.tangent = cp.Parameter(2, name="rho_min_tangent")     # x1 >= c0 + c1 x0
            root = cp.sqrt(self.x[0])
            cons += [self.x[1] <= self.rho_max * root, self.x[2] <= self.eta_hi * root,
                     self.x[1] >= self.tangent[0] + self.tangent[1] * self.x[0]]
        self.cvx = cp.Problem(cp.Minimize(self.t), cons)
        if not self.cvx.is_dpp():  # pragma: no cover - guards the compile-once property
            raise SolverError("internal: the CCCP problem is not DPP; it would be re-compiled every solve")
        self.bounds_block = None


class _Block:
    """The coordinates one CCCP step moves: filter ``j``'s ``(rho, eta / eta_max)`` (fixed ``w0``, k = 2)
    or its filter coordinates ``x`` (free ``w0``, k = 3, :meth:`AxisProblem.x_from_q`), at the
    previous iterate ``q_prev``, with the map back to problem coordinates and the Jacobian's chain rule."""

    def __init__(self, ap: AxisProblem, q_prev: np.ndarray, j: int):
        self.ap, self.j, self.q_prev = ap, j, np.asarray(q_prev, dtype=float)
        self.spec = ap.filters[j]
        self.free = bool(self.spec.free_freq)
        self.k = 3 if self.free else 2
        self.cols = np.arange(3 * j, 3 * j + self.k)
        if self.free:
            self.x_prev = ap.x_from_q(self.q_prev)[self.cols]
            self._dq_dx = ap.dq_dx(self.q_prev, j)
        else:
            self.x_prev = self.q_prev[self.cols]

    def jacobian(self, J: np.ndarray) -> np.ndarray:
        """``d(.)/dx`` of the block from ``d(.)/dq`` (n, n_q) (exact: U, V are affine in the block's x)."""
        if not self.free:
            return J[:, self.cols]
        Jb = J[:, self.cols]
        return Jb[:, 0:1] * self._dq_dx[0] + Jb[:, 1:2] * self._dq_dx[1] + Jb[:, 2:3] * self._dq_dx[2]

    def point(self, x: np.ndarray) -> np.ndarray:
        """The problem point with the block at ``x``, clipped to the bounds (23) (rounding only)."""
        lo, hi = self.ap.q_bounds()
        q = self.q_prev.copy()
        if self.free:
            xs = np.asarray(x, dtype=float).copy()
            xs[0] = max(xs[0], 1e-300)
            full = self.ap.x_from_q(self.q_prev)
            full[self.cols] = xs
            q[self.cols] = self.ap.q_from_x(full)[self.cols]
        else:
            q[self.cols] = x
        q[self.cols] = np.clip(q[self.cols], lo[self.cols], hi[self.cols])
        return q

    def set_bounds(self, st: "_Step") -> None:
        lo, hi = self.ap.q_bounds()
        if not self.free:
            if st.bounds_block != self.j:    # (each Parameter assignment is validated by cvxpy)
                st.x_lo.value, st.x_hi.value = lo[self.cols], hi[self.cols]
                st.bounds_block = self.j
            return
        w0n = 2 * np.pi * self.spec.freq_hz
        x0_lo, x0_hi = (lo[3 * self.j + 2] / w0n) ** 2, (hi[3 * self.j + 2] / w0n) ** 2
        eta_hi = 1.0 if self.spec.eta_max > 0 else 0.0
        if st.bounds_block != self.j:
            st.x_lo.value = np.array([x0_lo, 0.0, 0.0])
            st.x_hi.value = np.array([x0_hi, self.spec.rho_max * np.sqrt(x0_hi), eta_hi * np.sqrt(x0_hi)])
            st.rho_max.value, st.eta_hi.value = self.spec.rho_max, eta_hi
            st.bounds_block = self.j
        r = np.sqrt(self.x_prev[0])        # tangent of sqrt(x0) at the previous iterate (rho >= rho_min)
        st.tangent.value = np.array([self.spec.rho_min * r / 2, self.spec.rho_min / (2 * r)])


class CCCPSolver:
    """CCCP bisection on one :class:`AxisProblem`; the cvxpy problems are compiled once.

    Parameters
    ----------
    problem : AxisProblem
    solver : str
        cvxpy solver name (default Clarabel).
    rows : int, optional
        Row slots per group (default ``settings.cccp_rows``).
    """

    def __init__(self, problem: AxisProblem, solver: str = "CLARABEL", rows: int | None = None):
        self.problem = ap = problem
        self.solver_name = solver
        m = int(rows or ap.settings.cccp_rows)
        self.m_stab = min(m, ap.stability_rows.size)
        self.m_sens = min(m, ap.sensitivity_rows.size)
        # one compiled problem per block size: 2 (fixed w0), 3 (free w0), only those needed
        self._steps = {k: _Step(self.m_stab, self.m_sens, k) for k in sorted({3 if f.free_freq else 2
                                                                             for f in ap.filters})}
        self.n_solves = 0
        self.solve_time_s = 0.0

    # --- one linearised step -------------------------------------------------------------------
    def _jac(self, q, rows):
        return self.problem.uv_jac(q, rows)

    def _fill(self, group: _Group, rows, q, block: "_Block", alpha, nref):
        ap = self.problem
        U, V, JU, JV = self._jac(q, rows)
        W = ap.row_weights(alpha)[rows]
        nv = np.abs(V)
        n = nref[rows]
        xb = block.x_prev
        JUb, JVb = block.jacobian(JU), block.jacobian(JV)     # d/dx of the block's coordinates
        a1 = (W / n)[:, None] * JUb
        a0 = W * U / n - small_matvec(a1, xb)
        G = np.real(np.conj(V / nv)[:, None] * JVb)         # gradient of |V| at the previous iterate
        b1 = G / n[:, None]
        b0 = nv / n - small_matvec(b1, xb)                              # |V_prev| + G (x - x_prev), over nref
        group.set(a0, a1, b0, b1)

    @staticmethod
    def _pick(order_rows, ratio, m, force):
        """``m`` rows: the forced ones, then by decreasing ratio (padding repeats the most critical)."""
        ranked = order_rows[np.argsort(-ratio[order_rows], kind="stable")]
        force = np.asarray(force, dtype=int)
        if force.size:
            _, first = np.unique(force, return_index=True)
            force = force[np.sort(first)]                          # unique, in the order given
            ranked = ranked[~np.isin(ranked, force)]
        return np.concatenate([force, ranked[:max(m - force.size, 0)]])[:m].astype(int)

    def step(self, q_prev: np.ndarray, block: int, alpha: float, nref: np.ndarray, max_rounds: int = 4) -> dict:
        """One CCCP step on filter ``block`` from ``q_prev`` (exactly feasible for (20)-(21)).

        ``nref`` (n_rows,) is the fixed positive normalisation of the rows during one alpha, so
        that the merit ``max_r (W|U| - |V|)_r / nref_r`` over the sensitivity rows decreases
        monotonically (each step's slack ``t`` is at most the previous merit, and the new merit
        at most ``t``).

        Parameters
        ----------
        q_prev : ndarray (n_q,)
            The current iterate, problem coordinates (``AxisProblem.q_from_params``).
        block : int
            Index of the filter whose parameters move (the others are held): ``(rho, eta)``, or
            with a free ``w0`` its filter coordinates (:class:`_Step`).
        alpha : float
            The alpha being tested.
        nref : ndarray (n_rows,)
            Row normalisation (above).
        max_rounds : int
            Rounds of adding violated rows to the conic problem.
        """
        ap = self.problem
        lo, hi = ap.q_bounds()
        blk = _Block(ap, q_prev, block)
        st = self._steps[blk.k]
        blk.set_bounds(st)
        U0, V0 = ap.uv(q_prev)
        W = ap.row_weights(alpha)
        ratio0 = W * np.abs(U0) / np.abs(V0)
        s_rows, d_rows = ap.stability_rows, ap.sensitivity_rows
        force_s, force_d = np.array([], int), np.array([], int)
        rec = {"rounds": 0, "backtracks": 0}
        for rnd in range(max_rounds):
            rec["rounds"] = rnd + 1
            sel_s = self._pick(s_rows, ratio0, self.m_stab, force_s)
            sel_d = self._pick(d_rows, ratio0, self.m_sens, force_d)
            self._fill(st.stab, sel_s, q_prev, blk, alpha, nref)
            self._fill(st.sens, sel_d, q_prev, blk, alpha, nref)
            t0 = time.perf_counter()
            try:
                # cvxpy warns (UserWarning) on inaccurate solutions; record it with the iterate
                # instead of letting a warnings filter turn it into an exception mid-bisection.
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    st.cvx.solve(solver=self.solver_name)
                status = statuses.from_cvxpy(st.cvx.status)
                if caught:
                    rec["warnings"] = [str(w.message) for w in caught]
            except cp.error.SolverError as err:
                status = statuses.SOLVER_ERROR
                rec["solver_message"] = str(err)
            self.solve_time_s += time.perf_counter() - t0
            self.n_solves += 1
            rec["status"] = status
            if status not in statuses.SOLVED:
                rec.update(q=q_prev, t=np.nan, accepted=False)
                return rec
            x_new = np.asarray(st.x.value, dtype=float)
            q_new = blk.point(x_new)
            t_lin = float(st.t.value)
            U, V = ap.uv(q_new)
            excess = W * np.abs(U) - np.abs(V)
            viol_s = s_rows[excess[s_rows] > 0]
            viol_d = d_rows[excess[d_rows] / nref[d_rows] > t_lin + _inner_tol(t_lin)]
            new_s = np.setdiff1d(viol_s, sel_s)
            new_d = np.setdiff1d(viol_d, sel_d)
            rec["rows_outside_violated"] = int(new_s.size + new_d.size)   # 0: every violated row in the slots
            if new_s.size == 0 and new_d.size == 0:
                break
            force_s = np.concatenate([force_s, new_s[np.argsort(-excess[new_s])][: self.m_stab // 2]])
            force_d = np.concatenate([force_d, new_d[np.argsort(-excess[new_d])][: self.m_sens // 2]])
        # Exact acceptance: (20)-(21) must hold; the solver tolerance may break an active row by
        # ~1e-9, so backtrack towards the (feasible) previous iterate; the segment is feasible for
        # the convex linearised problem, hence for the exact one up to that tolerance.
        lam = 1.0
        for _ in range(30):
            if not np.any(excess[s_rows] > 0):
                break
            lam *= 0.5
            rec["backtracks"] += 1
            q_new = blk.point(blk.x_prev + lam * (x_new - blk.x_prev))
            U, V = ap.uv(q_new)
            excess = W * np.abs(U) - np.abs(V)
        else:
            rec.update(q=q_prev, t=np.nan, accepted=False, status=statuses.BACKTRACKING_FAILED)
            return rec
        merit = float(np.max(excess[d_rows] / nref[d_rows]))
        rec.update(q=q_new, t=t_lin, merit=merit, accepted=True, inner_ok=bool(lam < 1.0 or merit <= t_lin + _inner_tol(t_lin)),
                   max_stab_ratio=float(np.max(W[s_rows] * np.abs(U[s_rows]) / np.abs(V[s_rows]))),
                   max_sens_ratio=float(np.max(W[d_rows] * np.abs(U[d_rows]) / np.abs(V[d_rows]))))
        return rec

    # --- feasibility of one alpha -------------------------------------------------------------
    def feasibility(self, alpha: float, q_start: np.ndarray, iterates: list | None = None,
                    bisection_step: int = 0) -> tuple[bool, np.ndarray, str]:
        """CCCP iterations for one alpha from ``q_start``; returns (feasible, q, status).

        Parameters
        ----------
        alpha : float
            The alpha tested.
        q_start : ndarray (n_q,)
            Start point, problem coordinates (``AxisProblem.q_from_params``); must meet (20)-(21).
        iterates : list, optional
            Receives one record per iteration.
        bisection_step : int
            The bisection step, recorded with the iterates.
        """
        ap = self.problem
        s = ap.settings
        q = np.asarray(q_start, dtype=float).copy()
        a_star, stab_ok = ap.alpha_star(q)
        if not stab_ok:
            raise InfeasibleError(f"axis {ap.name!r}: the start point {ap.params_from_q(q)} violates the circle "
                                  "or Gershgorin condition (20)-(21); the CCCP needs a feasible start "
                                  "(check the margins of the loop without peak filter)")
        if a_star >= alpha:
            if iterates is not None:
                iterates.append({"alpha": alpha, "bisection_step": bisection_step, "iteration": 0, "block": -1,
                                 "q": q.tolist(), "t": np.nan, "feasible": True, "status": statuses.START_FEASIBLE,
                                 "inner_ok": True, "solve_time_s": 0.0})
            return True, q, statuses.START_FEASIBLE
        nf = len(ap.filters)
        _, V = ap.uv(q)
        nref = np.abs(V)
        W = ap.row_weights(alpha)
        U, _ = ap.uv(q)
        t_prev = float(np.max((W * np.abs(U) - nref)[ap.sensitivity_rows] / nref[ap.sensitivity_rows]))
        stalled = 0
        status = statuses.MAX_ITER
        for it in range(1, s.cccp_max_iter + 1):
            block = (it - 1) % nf
            t0 = time.perf_counter()
            rec = self.step(q, block, alpha, nref)
            dt = time.perf_counter() - t0
            feasible = False
            if rec["accepted"]:
                q = rec["q"]
                feasible = rec["max_sens_ratio"] <= 1.0
            if iterates is not None:
                iterates.append({"alpha": alpha, "bisection_step": bisection_step, "iteration": it, "block": block,
                                 "q": np.asarray(rec["q"]).tolist(), "t": rec["t"], "merit": rec.get("merit", np.nan),
                                 "merit_prev": t_prev, "feasible": feasible,
                                 "status": rec["status"], "solver_message": rec.get("solver_message"),
                                 "inner_ok": rec.get("inner_ok", False),
                                 "max_stab_ratio": rec.get("max_stab_ratio", np.nan),
                                 "max_sens_ratio": rec.get("max_sens_ratio", np.nan),
                                 "rounds": rec["rounds"], "backtracks": rec["backtracks"],
                                 "rows_outside_violated": rec.get("rows_outside_violated", 0), "solve_time_s": dt})
            if not rec["accepted"]:
                status = statuses.STEP_FAILED
                break
            if feasible:
                return True, q, statuses.FEASIBLE
            # Converged: the merit no longer decreases (absolutely, or after a few iterations by
            # less than 1 % of itself while positive: linear convergence that will not reach zero).
            rel = 0.01 * rec["merit"] if it > 3 else 0.0
            if t_prev - rec["merit"] < max(s.cccp_tol, rel):
                stalled += 1
                if stalled >= nf:
                    status = statuses.CONVERGED_INFEASIBLE
                    break
            else:
                stalled = 0
            t_prev = rec["merit"]
        return False, q, status

    # --- bisection ----------------------------------------------------------------------------
    def solve(self, q_start: np.ndarray | None = None, alpha_bounds: tuple[float, float] | None = None,
              widen: bool | None = None, certificates: bool = True, mode: str = "certified") -> DesignSolution:
        """The bisection on alpha around the CCCP; every iterate and every test's decision is recorded.

        ``mode="certified"`` (default): each test starts from the best point so far, and with
        ``certificates`` every point the CCCP ends at, feasible or not for the alpha tested,
        raises ``alpha_ok`` to ``alpha_star(q)`` (exact, closed form); ``certificates=False`` is
        the plain bisection from the best point. ``mode="paper"``: the procedure exactly as
        paper section 4.1 states it: each tested alpha is decided by the sequence of convex inner
        approximations from the start ``q_start`` (the paper's start by default), and
        ``alpha_ok`` is raised only to an alpha at which that sequence reached a feasible point.

        ``bracket["decisions"]`` lists every test: the alpha, the verdict, what decided it
        (``"start point"`` already feasible, ``"feasible step"``, ``"certificate"``: infeasible at
        the alpha tested but the end point's ``alpha_star`` raised ``alpha_ok``, or
        ``"infeasible"``), the end point's ``alpha_star`` and the bracket after it.

        Parameters
        ----------
        q_start : ndarray (n_q,), optional
            Start point, problem coordinates (``AxisProblem.q_from_params``) (default the problem's start).
        alpha_bounds : (float, float), optional
            The bracket (default the settings').
        widen : bool, optional
            Widen the bracket when its top is feasible (default the settings').
        certificates : bool
            Certified mode: use ``alpha_star`` of every point reached (above); ignored in paper mode.
        mode : {"certified", "paper"}
            Which procedure (above).
        """
        if mode not in CCCP_MODES:
            raise SpecificationError(f"CCCP mode must be one of {CCCP_MODES}; got {mode!r}")
        ap = self.problem
        s = ap.settings
        t_start = time.perf_counter()
        self.n_solves, self.solve_time_s = 0, 0.0
        lo, hi = alpha_bounds or s.alpha_bounds
        if not 0 < lo < hi:
            raise SpecificationError(f"alpha bounds must satisfy 0 < alpha_min < alpha_max; got ({lo}, {hi})")
        widen = s.widen_bracket if widen is None else widen
        q0 = ap.q_start() if q_start is None else np.asarray(q_start, dtype=float)
        paper = mode == "paper"
        certificates = certificates and not paper
        b = _Bisection(alpha_ok=lo, alpha_ng=hi, q_ok=q0, q0=q0, paper=paper,
                       bracket={"alpha_min": lo, "alpha_max": hi, "widenings": [], "mode": mode,
                                "certificates": bool(certificates)})
        self._test_the_bracket(b, lo, hi, q0, certificates)
        if b.alpha_ok >= hi:
            self._widen_the_bracket(b, widen)
        self._bisect(b, certificates)
        failed = self._failed_solves(b)
        b.bracket.update(alpha_ok=b.alpha_ok, alpha_ng=b.alpha_ng, steps=b.step, decisions=b.decisions)
        return self._solution(b, failed, time.perf_counter() - t_start)

    def solve_multistart(self, n_random: int = 4, seed: int = 0, mode: str = "certified",
                         starts: np.ndarray | None = None) -> DesignSolution:
        """The bisection from several starts (:meth:`AxisProblem.start_points`: the paper's start,
        the box's corners, random points); the best certified answer, every start's result in
        ``stats['multistart']``. A start that breaks (20)-(21) is skipped and recorded.

        Parameters
        ----------
        n_random : int
            Random starts besides the paper's start and the corners.
        seed : int
            Their seed.
        mode : {"certified", "paper"}
            As in :meth:`solve`.
        starts : ndarray (n, n_q), optional
            The starts instead (problem coordinates).
        """
        ap = self.problem
        if starts is None:
            Q, labels = ap.start_points(n_random, seed)
        else:
            Q = np.atleast_2d(np.asarray(starts, dtype=float))
            labels = [f"start {i}" for i in range(Q.shape[0])]
        best, records = None, []
        t0 = time.perf_counter()
        for q, label in zip(Q, labels):
            try:
                sol = self.solve(q_start=q, mode=mode)
            except (InfeasibleError, SolverError) as err:
                records.append({"start": label, "q0": q.tolist(), "alpha": 0.0, "error": f"{type(err).__name__}: {err}"})
                continue
            records.append({"start": label, "q0": q.tolist(), "alpha": float(sol.alpha_certified if mode == "certified"
                                                                             else sol.alpha),
                            "status": sol.status, "n_iterates": int(sol.stats["n_iterates"]),
                            "wall_time_s": float(sol.wall_time_s)})
            if best is None or records[-1]["alpha"] > (best.alpha_certified if mode == "certified" else best.alpha):
                best = sol
        if best is None:
            raise InfeasibleError(f"axis {ap.name!r}: the CCCP found no feasible alpha from any of {len(records)} "
                                  f"starts: " + "; ".join(r["error"] for r in records[:3]))
        best.stats["multistart"] = records
        best.wall_time_s = time.perf_counter() - t0
        best.notes.append(f"multistart: best of {len(records)} starts ({sum('error' in r for r in records)} failed)")
        return best

    # --- the steps of solve (each updates the bisection record b) ------------------------------
    def _test(self, b: _Bisection, alpha: float, certificates: bool) -> tuple[bool, np.ndarray, float]:
        """One test of ``alpha`` (from the paper's start in paper mode, else from the best point so
        far); updates ``alpha_ok`` / ``alpha_ng`` and records what decided it."""
        ap = self.problem
        start = b.q0 if b.paper else b.q_ok
        n0 = len(b.iterates)
        ok, q, st = self.feasibility(alpha, start, b.iterates, b.step)
        a_star = ap.alpha_star(q)[0]
        before = b.alpha_ok
        if ok:
            b.q_ok, b.alpha_ok = q, (max(alpha, a_star) if certificates else alpha)
            by = "start point" if st == statuses.START_FEASIBLE else "feasible step"
        else:
            b.alpha_ng = min(b.alpha_ng, alpha)
            by = "infeasible"
            if certificates and a_star > b.alpha_ok:
                b.alpha_ok, b.q_ok = a_star, q
                by = "certificate"
        b.decisions.append({"step": b.step, "alpha": float(alpha), "feasible": bool(ok), "decided_by": by,
                            "feasibility_status": st, "iterations": len(b.iterates) - n0,
                            "alpha_star_end": float(a_star), "raised_by_certificate": bool(b.alpha_ok > max(before, alpha)
                                                                                           if ok else by == "certificate"),
                            "alpha_ok": float(b.alpha_ok), "alpha_ng": float(b.alpha_ng)})
        return ok, q, a_star

    def _test_the_bracket(self, b: _Bisection, lo: float, hi: float, q0: np.ndarray, certificates: bool) -> None:
        """The CCCP at ``alpha_min`` (SolverError when its conic solve fails, InfeasibleError when it
        finds no point) and then at ``alpha_max``."""
        ap = self.problem
        ok, q_ok, st = self.feasibility(lo, q0, b.iterates, b.step)
        if not ok and st == statuses.STEP_FAILED:
            last = b.iterates[-1]
            raise SolverError(f"axis {ap.name!r}: the conic solver failed at alpha_min = {lo:.4g}: {last['status']}"
                              + (f" ({last['solver_message']})" if last.get("solver_message") else ""))
        if not ok:
            raise InfeasibleError(f"axis {ap.name!r}: even alpha_min = {lo:.4g} is infeasible for the CCCP "
                                  f"from {ap.params_from_q(q0)} ({st}); lower alpha_bounds[0] or relax the margins")
        a_star = ap.alpha_star(q_ok)[0]
        b.q_ok, b.alpha_ok = q_ok, (max(lo, a_star) if certificates else lo)
        b.decisions.append({"step": b.step, "alpha": float(lo), "feasible": True,
                            "decided_by": "start point" if st == statuses.START_FEASIBLE else "feasible step",
                            "feasibility_status": st, "iterations": len(b.iterates), "alpha_star_end": float(a_star),
                            "raised_by_certificate": bool(b.alpha_ok > lo), "alpha_ok": float(b.alpha_ok),
                            "alpha_ng": float(b.alpha_ng)})
        if b.alpha_ok < hi:
            b.step += 1
            self._test(b, hi, certificates)

    def _widen_the_bracket(self, b: _Bisection, widen: bool) -> None:
        """The top of the bracket is feasible: raise it by ``widen_factor`` (at most ``max_widen``
        times, when ``widen``); still feasible at the end: UPPER_BOUND_FEASIBLE, with a note."""
        s = self.problem.settings
        n_w = 0
        while widen and b.alpha_ok >= b.alpha_ng and n_w < s.max_widen:
            n_w += 1
            new_hi = b.alpha_ng * s.widen_factor
            b.bracket["widenings"].append(new_hi)
            b.step += 1
            b.alpha_ng = new_hi
            self._test(b, new_hi, not b.paper)
        if b.alpha_ok >= b.alpha_ng:
            b.status = statuses.UPPER_BOUND_FEASIBLE
            b.notes.append(f"alpha_max = {b.alpha_ng:.4g} is feasible (a point supports alpha = {b.alpha_ok:.4g}): "
                           "the bracket does not contain the optimum; widen it (widen_bracket=True) "
                           "or raise alpha_bounds[1]")

    def _bisect(self, b: _Bisection, certificates: bool) -> None:
        """The paper's bisection (geometric midpoints) until ``alpha_ng / alpha_ok - 1 <= alpha_rtol``,
        the step cap, or a bracket at float resolution (BISECTION_STEP_CAP, with a note)."""
        s = self.problem.settings
        n_bisect = 0
        while b.status == statuses.CONVERGED and b.alpha_ng / b.alpha_ok - 1.0 > s.alpha_rtol:
            a = float(np.sqrt(b.alpha_ok * b.alpha_ng))
            if n_bisect >= s.bisection_max_steps or not b.alpha_ok < a < b.alpha_ng:
                # the step cap, or a bracket at float resolution: a tolerance this tight cannot be met
                b.notes.append(f"bisection stopped after {n_bisect} steps with alpha_ng / alpha_ok - 1 = "
                               f"{b.alpha_ng / b.alpha_ok - 1:.3g} above the tolerance {s.alpha_rtol:.3g} ("
                               + ("step cap bisection_max_steps" if n_bisect >= s.bisection_max_steps
                                  else "the bracket is at float resolution") + ")")
                b.status = statuses.BISECTION_STEP_CAP
                break
            n_bisect += 1
            b.step += 1
            ng_before = b.alpha_ng
            ok, q, a_star = self._test(b, a, certificates)
            if ok and a_star >= ng_before:
                b.notes.append(f"a point found at alpha = {a:.4g} supports alpha = {a_star:.4g} above the "
                               f"alpha judged infeasible ({ng_before:.4g}): the CCCP's infeasible verdict is local")

    def _failed_solves(self, b: _Bisection) -> list[dict]:
        """The iterates whose conic solve failed (counted as infeasible, with a note); SolverError when
        every solve failed."""
        failed = [r for r in b.iterates
                  if r.get("status") not in statuses.SOLVED | {statuses.START_FEASIBLE, statuses.BACKTRACKING_FAILED}]
        if failed:
            n_ok = sum(1 for r in b.iterates if r.get("status") in statuses.SOLVED)
            if n_ok == 0:
                raise SolverError(f"axis {self.problem.name!r}: every conic solve failed ({len(failed)}); first status: "
                                  f"{failed[0]['status']}")
            b.notes.append(f"{len(failed)} CCCP steps failed in the conic solver (first: {failed[0]['status']}); "
                           "those alphas were counted as infeasible")
        return failed

    def _solution(self, b: _Bisection, failed: list[dict], wall: float) -> DesignSolution:
        """The answer: the last feasible point (clipped to the bounds), its alpha capped by the
        certified ``alpha_star`` there, and the exact check of (20)-(22) at it."""
        ap, s = self.problem, self.problem.settings
        q_ok = np.clip(b.q_ok, *ap.q_bounds())
        ap.require_within_bounds(q_ok, "the CCCP")
        a_cert, _ = ap.alpha_star(q_ok)
        alpha = min(b.alpha_ok, a_cert)
        check = ap.check(q_ok, alpha)
        n_inner_bad = sum(1 for r in b.iterates
                          if r.get("status") != statuses.START_FEASIBLE and not r.get("inner_ok", True))
        if n_inner_bad:
            b.notes.append(f"{n_inner_bad} iterates broke the inner-approximation check (tolerance {INNER_TOL} "
                           "relative): a row outside the slots or the conic solver's accuracy")
        return DesignSolution(axis=ap.name, solver="cccp", alpha=alpha, alpha_certified=a_cert,
                              params=ap.params_from_q(q_ok), q=q_ok, success=bool(check.feasible), status=b.status,
                              check=check, wall_time_s=wall, iterates=b.iterates, bracket=b.bracket, notes=b.notes,
                              settings={**s.to_dict(), "cvxpy_solver": self.solver_name, "mode": b.bracket["mode"],
                                        "rows_stab": self.m_stab,
                                        "rows_sens": self.m_sens},
                              stats={"n_conic_solves": self.n_solves, "conic_solve_time_s": self.solve_time_s,
                                     "n_iterates": len(b.iterates), "n_rows": ap.n_rows,
                                     "n_failed_conic_solves": len(failed)})


@dataclass
class _Bisection:
    """The state of :meth:`CCCPSolver.solve`'s bisection on alpha, shared by its steps."""

    alpha_ok: float          # largest alpha shown feasible (certified by alpha_star where used)
    alpha_ng: float          # smallest alpha judged infeasible
    q_ok: np.ndarray         # the point that shows alpha_ok
    bracket: dict
    q0: np.ndarray | None = None   # the start of every test in paper mode
    paper: bool = False            # paper mode (CCCPSolver.solve)
    step: int = 0
    status: str = statuses.CONVERGED
    decisions: list = field(default_factory=list)
    iterates: list = field(default_factory=list)
    notes: list = field(default_factory=list)


# The same convenience as casapeak.design.nlp.solve_nlp: one per solver, so that each module's API stands alone.
def solve_cccp(problem: AxisProblem, **kwargs) -> DesignSolution:
    """Convenience: ``CCCPSolver(problem).solve(**kwargs)`` (the solver is cached on the problem).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem.
    **kwargs
        Passed to :meth:`CCCPSolver.solve`.
    """
    return problem.solver("cccp", CCCPSolver).solve(**kwargs)
