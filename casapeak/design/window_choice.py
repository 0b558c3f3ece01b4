"""The filter an axis gets, judged by the scan window as well as by (20)-(22).

After both solvers and the cross-check (:func:`casapeak.design.crosscheck.design_axis`) have
found the steady-state optimum (the largest alpha), its window error is predicted
(:mod:`casapeak.design.window`). When the window's peak-to-peak with it stays within
``max_ratio`` of the one without, it is the answer (the window condition is slack: the paper's
problem and its answer are unchanged). When it does not, the window condition binds: the dense
scan's points that meet (20)-(21) are predicted in one batch, the best of them starts IPOPT on the
window-constrained problem (:func:`casapeak.design.window_nlp.solve_in_window`), and the answer
replaces the chosen point, with the reason. A filter is *offered* only when its predicted window
error is lower than without it by more than ``min_improvement`` (relative); otherwise the axis gets
no filter and the record says why, with the numbers.

The CCCP answers the steady-state problem; its point is predicted too and reported as meeting or
failing the window condition.
"""

from __future__ import annotations

import numpy as np

from casapeak.design.conditions import WINDOW
from casapeak.design.problem import AxisProblem
from casapeak.design.window import WindowLoop
from casapeak.design.window_nlp import solve_in_window
from casapeak.exceptions import SpecificationError

__all__ = ["WINDOW_OBJECTIVES", "choose_in_window"]

#: ``design.window_objective`` (see :mod:`casapeak.design.window_nlp`; ``auto``: the module docstring).
WINDOW_OBJECTIVES = ("auto", "window", "alpha")


def _meets(ratio, max_ratio: float):
    """The window condition of the registry (:data:`casapeak.design.conditions.WINDOW`) holds."""
    return WINDOW.evaluate(ratio, max_ratio) >= 0


def _describe(params) -> str:
    return ", ".join(f"f0 {p['freq_hz']:.4g} Hz rho {p['rho']:.3g}" for p in params)


def _scan_start(ap: AxisProblem, axis_design, wl: WindowLoop, objective: str, max_ratio: float):
    """The dense scan's best point for ``objective`` among those that meet (20)-(21), its ratio and alpha."""
    sc = axis_design.scan
    keep = np.nonzero(sc.alpha > 0)[0]
    if keep.size == 0:
        return None
    ratios = wl.batch_ratio([ap.params_from_q(q) for q in sc.Q[keep]])
    if objective == "alpha":
        ok = _meets(ratios, max_ratio)
        if not ok.any():
            k = int(np.argmin(ratios))
        else:
            k = int(np.flatnonzero(ok)[np.argmax(sc.alpha[keep][ok])])
    else:
        k = int(np.argmin(ratios))
    return sc.Q[keep[k]], float(ratios[k]), float(sc.alpha[keep[k]]), int(keep.size)


def choose_in_window(ap: AxisProblem, axis_design, wl: WindowLoop, objective: str = "auto", max_ratio: float = 1.0,
                     min_improvement: float = 0.01) -> dict:
    """Judge ``axis_design``'s chosen filter by the window and choose again where it fails.

    Updates ``axis_design.chosen`` and ``chosen_check`` when the window condition binds, appends
    to its notes, and returns the window record (stored as ``AxisDesign.window``).

    Parameters
    ----------
    ap : AxisProblem
        The axis problem the design solved.
    axis_design : AxisDesign
        Both solvers' answers and the chosen (steady-state) point.
    wl : WindowLoop
        The axis's window predictor.
    objective : {"auto", "window", "alpha"}
        ``design.window_objective``.
    max_ratio : float
        ``design.window_max_ratio``.
    min_improvement : float
        Relative fall of the window's peak-to-peak below which no filter is offered.
    """
    if objective not in WINDOW_OBJECTIVES:
        raise SpecificationError(f"design.window_objective = {objective!r}: expected one of {list(WINDOW_OBJECTIVES)}")
    ad = axis_design
    chosen = ad.chosen
    predicted = {"chosen_steady_state": wl.ratio(chosen["params"])}
    for name, sol in (("ipopt", ad.nlp), ("cccp", ad.cccp)):
        if sol is not None:
            predicted[name] = wl.ratio(sol.params)
    rec = {"p2p_without": wl.p2p_without, "t_window_s": list(wl.t_window_s), "max_ratio": float(max_ratio),
           "objective": objective, "min_improvement": float(min_improvement), "predicted_ratio": predicted,
           "steady_state_choice": {"params": chosen["params"], "alpha": chosen["alpha"],
                                   "ratio": predicted["chosen_steady_state"]}}
    rec["binds"] = binds = not _meets(predicted["chosen_steady_state"], max_ratio)
    if "cccp" in predicted:
        rec["cccp_meets_window"] = bool(_meets(predicted["cccp"], max_ratio))
    if not binds and objective != "window":
        rec.update(source="steady_state", ratio=predicted["chosen_steady_state"])
        return _offer(rec, ad)
    use = "window" if objective in ("auto", "window") else "alpha"
    start = _scan_start(ap, ad, wl, use, max_ratio)
    if start is None:
        rec.update(source="none", ratio=predicted["chosen_steady_state"], offered=False,
                   reason="no point of the dense scan meets (20)-(21)")
        return rec
    q0, r0, a0, n_scanned = start
    rec["scan"] = {"points": n_scanned, "best_ratio": r0, "best_alpha": a0, "best_params": ap.params_from_q(q0)}
    sol = solve_in_window(ap, wl, q0, objective=use, max_ratio=max_ratio)
    rec["ipopt"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in sol.items()}
    better_than_scan = sol["success"] and (sol["ratio"] <= r0 * (1 + 1e-6) if use == "window"
                                           else sol["alpha_certified"] >= a0 * (1 - 1e-6))
    if better_than_scan:
        q, ratio, alpha, source = sol["q"], sol["ratio"], sol["alpha_certified"], f"ipopt:{use}"
    else:   # IPOPT failed or ended below the scan: the scan's point, said so
        q, ratio, alpha, source = q0, r0, ap.alpha_star(q0)[0], f"scan:{use}"
        ad.notes.append(f"window-constrained IPOPT {'failed (' + sol['return_status'] + ')' if not sol['success'] else 'ended below the dense scan'}"
                        f"; the scan's best point is used (window ratio {r0:.4g})")
    ad.chosen = {"source": source, "q": np.asarray(q).tolist(), "alpha": float(alpha), "params": ap.params_from_q(q)}
    ad.chosen_check = ap.check(np.asarray(q), float(alpha))
    rec.update(source=source, ratio=float(ratio))
    why = (f"the steady-state optimum ({_describe(chosen['params'])}, alpha {chosen['alpha']:.4g}) predicts the scan "
           f"window's peak-to-peak at {predicted['chosen_steady_state']:.3g} x the one without the filter (the filter "
           f"slows the loop's settling after the acceleration, which eq. (30) cannot see)")
    goal = ("minimises the predicted window error subject to (20)-(21)" if use == "window" else
            f"maximises alpha subject to (20)-(22) and a window at most {max_ratio:g} x")
    ad.notes.append(f"window condition binds: {why}; the filter chosen {goal}: {_describe(ad.chosen['params'])}, "
                    f"predicted window ratio {ratio:.3g}, alpha {alpha:.4g}")
    if rec.get("cccp_meets_window") is False:
        ad.notes.append(f"the CCCP's answer fails the window condition (predicted ratio {predicted['cccp']:.3g}); "
                        "it solves the steady-state problem (20)-(22) only")
    return _offer(rec, ad)


def _offer(rec: dict, ad) -> dict:
    """Offer the chosen filter only when it lowers the predicted window error enough."""
    ratio = rec["ratio"]
    rec["offered"] = offered = ratio < 1.0 - rec["min_improvement"]
    if not offered:
        rec["reason"] = (f"no filter lowers the predicted window error by more than "
                         f"{100 * rec['min_improvement']:.3g} %: the best one found changes it by "
                         f"{100 * (ratio - 1):+.3g} % ({_describe(ad.chosen['params'])})")
        ad.notes.append("no filter offered: " + rec["reason"])
    return rec
