"""An upper bound of alpha over all filters' parameters that proves (or measures) the global check's gap.

The global check (:mod:`casapeak.design.global_check`) finds its maximum by search; with several
filters a search can miss the maximum (a coordinate search follows one coordinate at a time). This
module bounds ``alpha_star`` from above over whole boxes of the parameters, so that the search's
best value ``alpha_lb`` is PROVED within a tolerance of the exact maximum, or the remaining gap is
stated in numbers.

With every ``w0`` fixed, the rows' ``U`` and ``V`` are multilinear in ``(rho_1..rho_nf, eta_1..eta_nf)``
(eq. 1: each variable enters ``Fn`` or ``Fd`` affinely; :attr:`AxisProblem.is_multilinear`). On a
box ``B = prod_j [rho_lo_j, rho_hi_j] x [0, eta_max_j]``:

- ``max_B |V_r|`` is attained at a vertex of ``B``: ``|V_r|`` is the modulus of a function that is
  affine in each variable separately, hence convex in each variable separately, and its maximum
  over each edge is at an end (applied coordinate by coordinate, ``4^nf`` vertices);
- for the circle (24) and sensitivity (28) rows ``U_r = Fd`` times a positive constant depends on
  the etas only, and ``|Fd_j|^2 = (w0^2 - w^2)^2 + (2 eta_j w0 w)^2`` grows with ``eta_j >= 0``, so
  ``min_B |U_r| = |U_r|`` at ``eta = 0``.

Hence ``alpha_star(q) <= min_r max_B |V_r| / (|d_r| min_B |U_r|)`` for every ``q`` in ``B``, over
any subset of the sensitivity rows ((20)-(21) can only lower ``alpha_star`` to 0), and a box where
some circle row has ``r_m min_B |U_r| > max_B |V_r|`` holds no feasible point (its bound is 0).
A branch and bound over log-spaced boxes in rho splits every box whose bound exceeds
``(1 + tol) alpha_lb`` (evaluating ``alpha_star`` at its centre, which may raise ``alpha_lb``) until
none is left (proved) or a budget of boxes is spent (then ``upper_bound`` is the largest bound
left: the exact maximum lies in ``[alpha_lb, upper_bound]``).

With a free ``w0`` the rows are not multilinear in the problem coordinates and ``|U_r|`` depends
on ``w0``: no bound is attempted (:func:`bound_maximum` says so).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np

from casapeak.design.problem import AxisProblem
from casapeak.exceptions import SpecificationError

__all__ = ["GapBound", "bound_maximum", "box_upper_bounds", "fd_stability_rows"]


@dataclass
class GapBound:
    """The outcome of :func:`bound_maximum`.

    Attributes
    ----------
    proved : bool
        Every box's bound is at most ``(1 + tol) alpha_lb``: ``alpha_lb`` is within ``tol`` of the
        exact maximum.
    alpha_lb : float
        The best ``alpha_star`` known at the end (the search's, or a box centre's if higher).
    q_lb : ndarray (n_q,)
        Where.
    upper_bound : float
        An upper bound of the exact maximum (the largest bound of the final partition, at least
        ``alpha_lb``); NaN when no bound was attempted.
    gap_percent : float
        ``100 (upper_bound / alpha_lb - 1)``: how far above the best found the exact maximum may lie.
    n_boxes : int
        Boxes bounded in all.
    rounds : int
        Splitting rounds.
    method : str
        What was done, in words.
    wall_time_s : float
    """

    proved: bool
    alpha_lb: float
    q_lb: np.ndarray
    upper_bound: float
    gap_percent: float
    n_boxes: int
    rounds: int
    method: str
    wall_time_s: float = 0.0

    def to_dict(self) -> dict:
        return {"proved": bool(self.proved), "alpha_lb": float(self.alpha_lb), "q_lb": np.asarray(self.q_lb).tolist(),
                "upper_bound": float(self.upper_bound), "gap_percent": float(self.gap_percent),
                "n_boxes": int(self.n_boxes), "rounds": int(self.rounds), "method": self.method,
                "wall_time_s": float(self.wall_time_s)}


def _vertices(ap: AxisProblem, boxes: np.ndarray) -> np.ndarray:
    """The ``4^nf`` vertices of each box (rho edges x eta in {0, eta_max}) in problem coordinates,
    shape (n_boxes, 4^nf, n_q); ``w0`` at its fixed value."""
    nf = len(ap.filters)
    lo, hi = ap.q_bounds()
    corners = list(itertools.product((0, 1), repeat=2 * nf))
    V = np.empty((boxes.shape[0], len(corners), ap.n_q))
    for c, bits in enumerate(corners):
        for j in range(nf):
            V[:, c, 3 * j] = boxes[:, j, bits[j]]
            V[:, c, 3 * j + 1] = hi[3 * j + 1] if bits[nf + j] else lo[3 * j + 1]
            V[:, c, 3 * j + 2] = lo[3 * j + 2]
    return V


def fd_stability_rows(ap: AxisProblem) -> np.ndarray:
    """The stability rows whose ``U`` is ``Fd`` times a constant (the circle (24) rows and any such
    condition of the registry): the rows that can prove a box infeasible (module docstring).

    Parameters
    ----------
    ap : AxisProblem
        The axis problem.
    """
    return np.nonzero(ap.row_stability & _u_is_fd(ap))[0]


def _u_is_fd(ap: AxisProblem) -> np.ndarray:
    """Per row: ``U = cu_fd Fd`` with ``cu_fd > 0`` (row data columns 3, 4)."""
    return (ap.row_data[:, 4] == 0) & (ap.row_data[:, 3] > 0)


def box_upper_bounds(ap: AxisProblem, boxes: np.ndarray, sens_rows: np.ndarray,
                     circle_rows: np.ndarray | None = None) -> np.ndarray:
    """Upper bounds of ``alpha_star`` over each box (module docstring), 0 where a circle row proves it infeasible.

    Parameters
    ----------
    ap : AxisProblem
        A problem whose filters all have a fixed ``w0``.
    boxes : ndarray (n_boxes, nf, 2)
        ``[rho_lo, rho_hi]`` per filter; eta spans ``[0, eta_max]``.
    sens_rows : ndarray of int
        Sensitivity rows (22)/(28) used (any non-empty subset gives a valid bound).
    circle_rows : ndarray of int, optional
        Circle rows (20)/(24) used to prove boxes infeasible.

    Returns
    -------
    ndarray (n_boxes,)
    """
    if any(f.free_freq for f in ap.filters):
        raise SpecificationError("box_upper_bounds: the bound needs every w0 fixed (the rows multilinear in rho, eta)")
    sens_rows = np.asarray(sens_rows, dtype=int)
    if sens_rows.size == 0 or not np.all(ap.row_alpha[sens_rows]):
        raise SpecificationError("box_upper_bounds: sens_rows must be a non-empty set of sensitivity rows")
    if not np.all(_u_is_fd(ap)[sens_rows]):
        raise SpecificationError("box_upper_bounds: the bound needs sensitivity rows with U = Fd (eq. 28); a "
                                 "condition that scales with alpha has another U")
    circle_rows = np.asarray([] if circle_rows is None else circle_rows, dtype=int)
    if not np.all(np.isin(circle_rows, fd_stability_rows(ap))):
        raise SpecificationError("box_upper_bounds: circle_rows must be stability rows with U = Fd (circle rows)")
    rows = np.concatenate([sens_rows, circle_rows])
    V = _vertices(ap, boxes)
    nb, nc, nq = V.shape
    _, aV2 = ap.batch_abs2_uv(V.reshape(nb * nc, nq), rows)          # (n_rows, nb * nc)
    vmax = np.sqrt(np.max(aV2.reshape(rows.size, nb, nc), axis=2))    # max |V| over each box's vertices
    q_eta0 = V[:, 0, :]                                               # bits all 0: eta = 0 (rho irrelevant for U)
    aU2, _ = ap.batch_abs2_uv(q_eta0[:1], rows)                       # U of these rows depends on eta only
    umin = np.sqrt(aU2[:, 0])
    ns = sens_rows.size
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = vmax[:ns] / (ap.row_w1[sens_rows, None] * umin[:ns, None])
        ub = np.min(np.where(np.isnan(ratio), np.inf, ratio), axis=0)
        if circle_rows.size:
            infeasible = np.any(ap.row_w0[circle_rows, None] * umin[ns:, None] > vmax[ns:], axis=0)
            ub = np.where(infeasible, 0.0, ub)
    return ub


def _split(boxes: np.ndarray) -> np.ndarray:
    """Each box into ``2^nf`` halves at the geometric middle of every rho edge."""
    nf = boxes.shape[1]
    mid = np.sqrt(boxes[:, :, 0] * boxes[:, :, 1])
    parts = []
    for bits in itertools.product((0, 1), repeat=nf):
        b = boxes.copy()
        for j, hi_half in enumerate(bits):
            if hi_half:
                b[:, j, 0] = mid[:, j]
            else:
                b[:, j, 1] = mid[:, j]
        parts.append(b)
    return np.concatenate(parts)


def _rows_for_bound(ap: AxisProblem, Q: np.ndarray, extra_sens: np.ndarray, per_point: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The sensitivity rows that bind and the circle rows that fail worst at sample points ``Q``."""
    U, V = ap.batch_abs2_uv(Q)
    s_rows, c_rows = ap.sensitivity_rows, fd_stability_rows(ap)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = V[s_rows] / (ap.row_w1[s_rows, None] ** 2 * U[s_rows])
        order = np.argsort(np.where(np.isnan(a), np.inf, a), axis=0)[:per_point]
        sens = np.union1d(s_rows[order.ravel()], np.asarray(extra_sens, dtype=int))
        circ = np.array([], dtype=int)
        if c_rows.size:
            c = ap.row_w0[c_rows, None] ** 2 * U[c_rows] / V[c_rows]
            worst = np.argsort(-np.where(np.isnan(c), 0, c), axis=0)[:per_point]
            circ = np.unique(c_rows[worst.ravel()])
    return sens, circ


def bound_maximum(problem: AxisProblem, alpha_lb: float, q_lb: np.ndarray, tol: float = 0.01,
                  sens_rows: np.ndarray | None = None, n_init: int | None = None, max_boxes: int = 400_000,
                  max_rounds: int = 40) -> GapBound:
    """Prove ``alpha_lb`` within ``tol`` of the exact maximum of ``alpha_star``, or bound the gap (module docstring).

    Parameters
    ----------
    problem : AxisProblem
        The axis problem (every ``w0`` fixed; else no bound, ``proved = False``, ``upper_bound`` NaN).
    alpha_lb : float
        The best ``alpha_star`` the search found.
    q_lb : ndarray (n_q,)
        Where.
    tol : float
        Relative tolerance of the proof.
    sens_rows : ndarray of int, optional
        Sensitivity rows to bound with (default: the rows that bind at the box centres, three
        per centre, and these).
    n_init : int, optional
        Boxes per rho axis at the start (default 48 for one or two filters, 16 for three or more).
    max_boxes : int
        Budget: boxes bounded in all before the search gives up (and states the gap).
    max_rounds : int
        Budget: splitting rounds.
    """
    ap = problem
    t0 = time.perf_counter()
    q_lb = np.asarray(q_lb, dtype=float)
    if not 0 < tol < 1:
        raise SpecificationError(f"bound_maximum: tol must be in (0, 1); got {tol!r}")
    if any(f.free_freq for f in ap.filters):
        return GapBound(False, float(alpha_lb), q_lb, float("nan"), float("nan"), 0, 0,
                        "no bound: a free w0 makes the rows non-multilinear (best found)", time.perf_counter() - t0)
    nf = len(ap.filters)
    n_init = n_init or (48 if nf <= 2 else 16)
    lo, hi = ap.q_bounds()
    edges = [np.geomspace(lo[3 * j], hi[3 * j], n_init + 1) for j in range(nf)]
    boxes = np.array([[[edges[j][i[j]], edges[j][i[j] + 1]] for j in range(nf)]
                      for i in itertools.product(range(n_init), repeat=nf)])
    centres = _centres(ap, boxes, lo)
    a_c = ap.batch_alpha_star(centres)
    extra = np.asarray([] if sens_rows is None else sens_rows, dtype=int)
    sens, circ = _rows_for_bound(ap, centres, extra)
    best_a, best_q = float(alpha_lb), q_lb
    if a_c.size and a_c.max() > best_a:
        best_a, best_q = float(a_c.max()), centres[int(np.argmax(a_c))]
    n_boxes, rounds, ub_done = 0, 0, 0.0
    proved = False
    while True:
        ub = box_upper_bounds(ap, boxes, sens, circ)
        n_boxes += boxes.shape[0]
        open_ = ub > best_a * (1 + tol)
        ub_done = max(ub_done, float(np.max(ub[~open_], initial=0.0)))
        if not np.any(open_):
            proved = True
            break
        if rounds >= max_rounds or n_boxes + 2 ** nf * int(open_.sum()) > max_boxes:
            break
        rounds += 1
        boxes = _split(boxes[open_])
        centres = _centres(ap, boxes, lo)
        a_c = ap.batch_alpha_star(centres)
        if a_c.max() > best_a:
            best_a, best_q = float(a_c.max()), centres[int(np.argmax(a_c))]
    # the exact maximum lies below the largest bound of the final partition (the boxes pruned and,
    # when the budget ran out, the boxes still open)
    upper = max(best_a, ub_done, 0.0 if proved else float(np.max(ub[open_], initial=0.0)))
    gap = 100.0 * (upper / best_a - 1.0) if best_a > 0 else float("inf")
    method = (f"branch and bound over {nf} filters' rho (log-spaced boxes, {n_init}^{nf} to start, eta over "
              f"[0, eta_max]): a box's bound is min over {sens.size} sensitivity rows of max|V| at its vertices / "
              f"(|d| |U| at eta = 0), 0 where one of {circ.size} circle rows fails at every point; "
              f"{n_boxes} boxes in {rounds} rounds; "
              + (f"every box at most {1 + tol:g} x the best found: proved within {100 * tol:g} %" if proved else
                 f"budget spent: the exact maximum lies in [{best_a:.6g}, {upper:.6g}] (best found, up to "
                 f"{gap:.3g} % below exact)"))
    return GapBound(proved, best_a, np.asarray(best_q, dtype=float), upper, gap, n_boxes, rounds, method,
                    time.perf_counter() - t0)


def _centres(ap: AxisProblem, boxes: np.ndarray, lo: np.ndarray) -> np.ndarray:
    """The geometric centre of each box's rho edges, eta = 0, ``w0`` fixed (problem coordinates)."""
    Q = np.tile(ap.q_start(), (boxes.shape[0], 1))
    for j in range(boxes.shape[1]):
        Q[:, 3 * j] = np.sqrt(boxes[:, j, 0] * boxes[:, j, 1])
        Q[:, 3 * j + 1] = lo[3 * j + 1]
    return Q
