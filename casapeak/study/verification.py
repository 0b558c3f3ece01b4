"""The ``verification`` stage: the nonlinear FMU scanned again with the designed filters
(:func:`casapeak.verification.verify_on_plant`, the check itself and the file format of
``verification.json`` / ``verification.npz``), next to eq. (30)'s and the time-domain estimate's
change; its summary is :class:`casapeak.study.summaries.VerificationSummary`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from casapeak.exceptions import InstabilityError
from casapeak.study.context import fmu_work, scan_call
from casapeak.study.summaries import EvaluationSummary, VerificationSummary, VerifiedAxis, design_summary_from_json
from casapeak.verification import EXPLAIN_ABOVE_POINTS, explain_difference, verify_on_plant

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_verification"]


def _selection_on_plant(study, design_summary: dict, setpoint, kwargs: dict, window, scan_arrays) -> dict:
    """Each filter set tried by ``design.filters = "auto"`` (:mod:`casapeak.design.filter_selection`)
    scanned on the FMU too: per axis, per row of the selection table, the axis's change measured
    (the other axes keep their chosen filters). Empty when no axis's filters were selected."""
    from casapeak.evaluate import peak_filters_from_params

    out = {}
    for axis, d in (design_summary.get("axes") or {}).items():   # a robust design has no per-axis rows
        table = (d.get("window") or {}).get("filter_selection")
        if not table:
            continue
        measured = []
        for row in table["rows"]:
            if row.get("predicted_ratio") is None:        # the set had no design
                measured.append(None)
                continue
            params = dict(design_summary["filters"])
            if not row["chosen"]:
                params[axis] = row["params"]
            try:
                res = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint,
                               peak_filters_from_params(params), window, baseline_t_s=scan_arrays["t_s"],
                               baseline_error=scan_arrays["error"], **kwargs)
            except InstabilityError as err:     # a rejected set may not even run on the sampled loop
                measured.append(f"not run: {err}")
                continue
            measured.append(res.change_percent[axis])
        out[axis] = {"change_percent": measured}
    return out


def _joint_on_plant(study, designed: dict, setpoint, kwargs: dict, window, scan_arrays, res) -> dict:
    """The peak filters the controllers' own problem tuned with them (``controllers.designed_window_lines
    = "joint"``, :func:`casapeak.controllers.designed.solve_ipopt`) scanned on the FMU in place of the
    design stage's on their axis (the other axes keep the design stage's): per such axis, the
    measured error next to the design stage's, or why they were not run. Empty without them."""
    from casapeak.evaluate import peak_filters_from_params

    tuning = study.load("controllers")[0].get("tuning") or {}
    out = {}
    for axis, row in tuning.items():
        joint = (row or {}).get("joint_filters")
        if not joint:
            continue
        entry = {"filters": joint["filters"], "answer": joint.get("answer"),
                 "predicted_window_p2p": joint.get("predicted_window_p2p"),
                 "design_stage_p2p_with": res.p2p_with.get(axis), "p2p_without": res.p2p_without.get(axis)}
        if not joint.get("usable"):
            entry["not_run"] = ("the loop with them fails a row of the joint problem or is unstable "
                                f"(worst row {joint.get('worst_row')}, own loop stable {joint.get('own_loop_stable')}, "
                                f"n x n stable {joint.get('closed_loop_stable')})")
            out[axis] = entry
            continue
        params = {**{a: [dict(p) for p in ps] for a, ps in designed.items()}, axis: joint["filters"]}
        entry["dense_check"] = _joint_dense_check(study, axis, peak_filters_from_params({axis: joint["filters"]}))
        try:
            jr = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint,
                          peak_filters_from_params(params), window, baseline_t_s=scan_arrays["t_s"],
                          baseline_error=scan_arrays["error"], **kwargs)
        except InstabilityError as err:
            entry["not_run"] = f"the sampled loop with them is unstable: {err}"
            out[axis] = entry
            continue
        entry.update(p2p_with=jr.p2p_with[axis], change_percent=jr.change_percent[axis])
        entry["lower"] = "joint" if jr.p2p_with[axis] < res.p2p_with[axis] else "design stage"
        out[axis] = entry
    return out


def _joint_dense_check(study, axis: str, filters: dict) -> dict | None:
    """(20), (21) and the margins of ``axis``'s loop with the joint filters on the dense grid
    (:func:`casapeak.dense_check.dense_check`, the design stage's check, with the paper's circle and
    the unfiltered crossover); None without a state space."""
    from casapeak.dense_check import dense_check, dense_grid_hz
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.margins import circle

    if not study.has_state_space:
        return None
    dc = study.config.design
    abcd = study.plant_abcd()
    sigma, r_m = circle(float(dc.gain_margin_db), float(dc.phase_margin_deg))
    fc = study.load("controllers")[0]["margins"][axis]["crossover_hz"]
    f_range = dense_grid_hz(float(study.config.grid.f_min_hz), float(study.config.controllers.sample_rate_hz), abcd["A"])
    out = dense_check(abcd, study.controllers(), filters, [axis], sigma, r_m, tuple(float(v) for v in dc.gershgorin_band),
                      {axis: fc}, f_range, LOOP_DELAY_S)
    return {"holds": out["holds"], **out["axes"][axis], "f_min_hz": out["f_min_hz"], "f_max_hz": out["f_max_hz"],
            "n": out["n"]}


def _has_cogging(study) -> bool:
    """A position-periodic force in the plant: the FMU's own (``scan.pitch_parameter`` is one of its
    parameters) or the study's ``disturbance.position_lines``."""
    pitch = study.config.scan.pitch_parameter or ""
    own = bool(pitch) and pitch in study.load("plant")[0].get("parameter_values", {})
    return own or bool(study.config.disturbance.position_lines)


def stage_verification(study: Study) -> tuple[dict, dict]:
    """The ``verification`` stage: the FMU scanned again with the designed filters (see module docstring).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its config, plant, controllers, scan and design stages).

    Returns
    -------
    (summary, arrays) : (dict, dict)
        The stage's JSON summary and its arrays.
    """
    from casapeak.evaluate import peak_filters_from_params

    design_summary, _ = study.load("design")
    designed = design_summary_from_json(design_summary).filters
    ev_summary, ev_arrays = study.load("evaluation")
    evaluation = EvaluationSummary.from_json(ev_summary)
    scan_summary, scan_arrays = study.load("scan")
    filters = peak_filters_from_params(designed)
    filters_json = {a: [dict(p) for p in ps] for a, ps in designed.items()}
    seed = scan_summary.get("seed")
    t_win = np.asarray(ev_arrays["t_window"], dtype=float)
    window = (float(t_win[0]), float(t_win[-1]))
    eq30 = {a: evaluation.steady_state["change_percent"].get(a) for a in study.axes}
    td = {a: (evaluation.time_domain["change_percent"].get(a) if evaluation.time_domain else None)
          for a in study.axes}
    fmu = Path(study.fmu_path)
    fs = float(study.config.controllers.sample_rate_hz)
    measured = "measured" in (study.config.plant.source, study.config.scan.source)
    if measured or not fmu.is_file() or not study.config.scan.enabled:
        why = ("the plant or its error records are measured data" if measured else
               ("no FMU file at " + str(fmu)) if not fmu.is_file() else "the scan is disabled (scan.enabled = false)")
        axes = {a: VerifiedAxis(p2p_without=evaluation.steady_state["without"][a],
                                p2p_with=evaluation.steady_state["with"][a], change_percent=eq30[a],
                                eq30_change_percent=eq30[a], time_domain_change_percent=td[a],
                                explanation="no plant to run: the value is eq. (30)'s on the measured records")
                for a in study.axes}
        summary = VerificationSummary(axes=axes, source="from data", fmu=None, seed=seed, filters=filters_json,
                                      note=f"not verified on a plant ({why}): the design rests on measured data "
                                           "alone; the 'with' values are eq. (30)'s")
        return summary.to_json(), {}
    # the scan stage's own experiment (setpoint, names, disturbance, seed), now with the filters
    setpoint, kwargs = scan_call(study)
    res = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint, filters, window,
                   baseline_t_s=scan_arrays["t_s"], baseline_error=scan_arrays["error"], **kwargs)
    change = res.change_percent
    t_in = window[0] - float(res.t_s[0])
    axes = {}
    for a in study.axes:
        axes[a] = VerifiedAxis(p2p_without=res.p2p_without[a], p2p_with=res.p2p_with[a], change_percent=change[a],
                               eq30_change_percent=eq30[a], time_domain_change_percent=td[a],
                               explanation=explain_difference(a, change[a], eq30[a], td[a], filters.get(a, []), t_in,
                                                              fs, cogging=_has_cogging(study)))
    explained = [a for a in study.axes if axes[a].explanation]
    note = (f"the nonlinear FMU scanned again with seed {seed} and the designed filters (Tustin, prewarped at f0) in "
            f"the {fs:g} Hz loop from t = {float(res.t_s[0]):g} s; peak-to-peak over {window[0]:.4g}-{window[1]:.4g} s, "
            "the evaluation's window. "
            + (f"Differs from eq. (30) by more than {EXPLAIN_ABOVE_POINTS:g} points on: {', '.join(explained)}."
               if explained else f"Every axis within {EXPLAIN_ABOVE_POINTS:g} points of eq. (30)."))
    selection = _selection_on_plant(study, design_summary, setpoint, kwargs, window, scan_arrays)
    joint = _joint_on_plant(study, designed, setpoint, kwargs, window, scan_arrays, res)
    summary = VerificationSummary(axes=axes, source="fmu", filter_selection=selection, joint_filters=joint or None,
                                  fmu={"path": str(study.fmu_path), "sha256": res.metadata.get("fmu_sha256"),
                                       "interface": res.metadata.get("fmu_interface"),
                                       "solver": res.metadata.get("solver"),
                                       "fmi_version": res.metadata.get("fmi_version")},
                                  seed=seed, filters=filters_json, t_window_s=list(window), sample_rate_hz=fs, note=note)
    arrays = {"t_s": res.t_s, "error_with": res.error_with, "t_window": res.t_window,
              "e_window_without": res.e_window_without, "e_window_with": res.e_window_with}
    return summary.to_json(), arrays
