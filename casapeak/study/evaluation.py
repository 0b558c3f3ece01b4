"""The ``evaluation`` stage: eq. (30) and the time-domain evaluation with the filters in the loop,
Table 1, the closed-loop poles."""

from __future__ import annotations

from typing import TYPE_CHECKING

from casapeak.study.summaries import EvaluationSummary, design_summary_from_json

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_evaluation"]


def stage_evaluation(study: Study) -> tuple[dict, dict]:
    """Eq. (30) and the time-domain evaluation with the filters in the loop, Table 1, closed-loop poles.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.evaluate import evaluate_design, evaluate_design_frd, peak_filters_from_params

    design_summary, _ = study.load("design")
    scan_summary, scan_arrays = study.load("scan")
    filters = peak_filters_from_params(design_summary_from_json(design_summary).filters)
    window = tuple(scan_summary["constant_velocity_window_s"])
    if study.has_state_space:
        ev = evaluate_design(scan_arrays["t_s"], scan_arrays["error"], window, study.plant_abcd(),
                             study.controllers(), filters)
    else:  # eq. (30) on the measured FRD; no time-domain estimate or poles without a state space
        ev = evaluate_design_frd(scan_arrays["t_s"], scan_arrays["error"], window, study.design_plant_frd(),
                                 study.controllers(), filters)
    summary = EvaluationSummary(steady_state=_row(ev.steady_state),
                                time_domain=_row(ev.time_domain) if ev.time_domain else None,
                                closed_loop_stable=ev.closed_loop_stable, max_real_part_1_s=ev.max_real_part_1_s,
                                least_damped_poles=ev.least_damped_poles, build_up_time_s=ev.build_up_time_s,
                                text=ev.format())
    arrays = {"t_window": ev.t_window, "e_window": ev.e_window, "e_steady_state": ev.e_steady_state}
    if ev.e_time_domain is not None:
        arrays["e_time_domain"] = ev.e_time_domain
    return summary.to_json(), arrays


def _row(row) -> dict:
    return {"label": row.estimate, "without": row.p2p_without, "with": row.p2p_with, "change_percent": row.change_percent}
