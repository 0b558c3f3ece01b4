"""The study's verdict, judged on the plant: did the filter lower the error the machine measures?

alpha and eq. (30) answer for the paper's steady-state proxy; the machine measures the scan
window. The verdict reads the scanned axis's change of the window's peak-to-peak error where it
was measured closest to the machine: on the FMU's verification scan, else by the linear
time-domain evaluation (the loop with its settling), else by eq. (30) (a measured FRD without a
state space, said so). With ``tol`` = ``design.min_improvement_percent`` points:

- ``improved``: the scanned axis falls by more than ``tol`` (exit 0);
- ``worse_on_plant``: it rises by more than ``tol`` (exit 4);
- ``no_filter``: no filter was offered (:mod:`casapeak.design.window_choice`: none lowers the
  predicted window error enough), the chosen one breaks (20) or (21) on the dense grid
  (:mod:`casapeak.dense_check`), or the change lies within ``tol`` (exit 4).

Other axes that get worse by more than ``tol`` through the coupling are named in every case.

``verdict.json``::

    {"status", "scanned_axis", "judged_on": "fmu" | "time_domain" | "eq30", "tolerance_points",
     "change_percent": {"eq30", "time_domain", "plant"}, "worse_axes": {AXIS: change},
     "offered": bool, "placeholder_disturbance": bool, "reason": str}
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = ["STATUSES", "SUCCESS", "judge", "verdict_line"]

#: The verdict's statuses (module docstring); only :data:`SUCCESS` is a success.
STATUSES = ("improved", "worse_on_plant", "no_filter")
SUCCESS = "improved"


def _change(row: Mapping | None, axis: str):
    if not row:
        return None
    v = (row.get("change_percent") or {}).get(axis)
    return None if v is None else float(v)


def judge(scanned_axis: str, design: Mapping, evaluation: Mapping, verification: Mapping,
          tolerance_points: float = 1.0, placeholder_disturbance: bool = False) -> dict:
    """The verdict of a finished study (module docstring) from its stage summaries.

    Parameters
    ----------
    scanned_axis : str
        The axis the scan moves (``scan.axis``).
    design, evaluation, verification : dict
        The summaries of those stages (``design.json``, ``evaluation.json``, ``verification.json``).
    tolerance_points : float
        Changes within this many percentage points count as no change.
    placeholder_disturbance : bool
        The study's disturbance is a placeholder (``disturbance.placeholder``), not the machine's.
    """
    a = scanned_axis
    eq30 = _change(evaluation.get("steady_state"), a)
    td = _change(evaluation.get("time_domain"), a)
    on_fmu = verification.get("source") == "fmu"
    plant = float(verification["axes"][a]["change_percent"]) if on_fmu and a in verification.get("axes", {}) else None
    judged_on, judged = (("fmu", plant) if plant is not None else ("time_domain", td) if td is not None
                         else ("eq30", eq30))
    windows = {ax: (d.get("window") or {}) for ax, d in (design.get("axes") or {}).items()}
    refused = {ax: w.get("reason", "") for ax, w in windows.items() if w.get("offered") is False}
    dense = design.get("dense_check") or {}
    for ax, row in (dense.get("axes") or {}).items():
        if not row.get("holds", True):
            broken = [f"({eq}) margin {row[k]['margin']:+.3g} at {row[k]['at_hz']:.4g} Hz"
                      for eq, k in (("20", "circle"), ("21", "gershgorin"))
                      if row[k].get("margin") is not None and row[k]["margin"] < 0]
            refused[ax] = (f"the filter breaks {', '.join(broken)} on the dense grid "
                           f"{dense['f_min_hz']:.3g}-{dense['f_max_hz']:.4g} Hz")
    measured_by = {"fmu": "on the FMU's verification scan", "time_domain": "by the linear time-domain evaluation",
                   "eq30": "by eq. (30) alone (no state space to simulate the loop)"}[judged_on]
    if on_fmu:
        others = {ax: float(r["change_percent"]) for ax, r in verification["axes"].items()
                  if ax != a and r.get("change_percent") is not None}
    else:
        row = evaluation.get("time_domain") or evaluation.get("steady_state") or {}
        others = {ax: float(v) for ax, v in (row.get("change_percent") or {}).items() if ax != a and v is not None}
    worse = {ax: v for ax, v in others.items() if v > tolerance_points}
    if refused:
        status = "no_filter"
        reason = "no filter offered: " + "; ".join(f"{ax}: {why}" for ax, why in refused.items())
    elif judged is None:
        status, reason = "no_filter", f"the change of {a} could not be measured"
    elif judged > tolerance_points:
        status = "worse_on_plant"
        reason = (f"the filter makes {a} worse {measured_by}: {judged:+.2f} % (peak-to-peak in the scan window), "
                  f"although eq. (30) predicts {eq30:+.2f} %")
    elif judged > -tolerance_points:
        status = "no_filter"
        reason = (f"the filter changes {a} by {judged:+.2f} % {measured_by}, within the {tolerance_points:g}-point "
                  "tolerance: not worth a filter")
    else:
        status = "improved"
        reason = f"the filter lowers {a} by {-judged:.2f} % {measured_by}"
    if worse:
        reason += "; worse through the coupling: " + ", ".join(f"{ax} {v:+.2f} %" for ax, v in worse.items())
    if placeholder_disturbance:
        reason += ("; the disturbance is a placeholder written by `casapeak init`, not your machine's: replace "
                   "[disturbance] with the machine's before trusting this result")
    return {"status": status, "scanned_axis": a, "judged_on": judged_on, "tolerance_points": float(tolerance_points),
            "change_percent": {"eq30": eq30, "time_domain": td, "plant": plant}, "worse_axes": worse,
            "offered": not refused, "placeholder_disturbance": bool(placeholder_disturbance), "reason": reason}


def verdict_line(verdict: Mapping) -> str:
    """One line for the command's summary: status, the signed numbers and the reason.

    Parameters
    ----------
    verdict : dict
        What :func:`judge` returns (``verdict.json``).
    """
    c = verdict["change_percent"]

    def pc(v):
        return "n/a" if v is None else f"{v:+.2f} %"

    return (f"VERDICT {verdict['status'].upper()} ({verdict['scanned_axis']}: plant {pc(c['plant'])}, time domain "
            f"{pc(c['time_domain'])}, eq. (30) {pc(c['eq30'])}): {verdict['reason']}")
