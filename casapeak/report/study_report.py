"""The comparison report of a results folder written by :func:`casapeak.pipeline.run_study`.

Reads only the folder (stage summaries, arrays and the design export), so a report can be
re-made later, elsewhere, from the files alone. It opens with a summary box (the design by each
solver, the margins before and after, the Table 1 row of the designed axis, the cross-check's
verdict), defines every margin where it first appears, and then gives the details: classical
margins with and without the filter, both solvers side by side, the normalised constraint
margins (checked against the design's own check), the paper's Table 1, provenance, settings
and the figures of :mod:`casapeak.report.study_figures`.

Every number goes through :func:`casapeak.report.numbers.number`, so the same quantity reads
the same everywhere.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.provenance import package_versions
from casapeak.margins import loop_margins
from casapeak.report.document import PAPER_TABLE1, Report
from casapeak.report.numbers import NO_VALUE, Formatted, number, percent, plain_exponents
from casapeak.report.plots import margin_circle_distance, worst_index
from casapeak.report.plant_facts import PlantFacts
from casapeak.report.run_files import RunFiles, design_facts, read_run, run_status, verification_facts
from casapeak.report.study_figures import (CONSTRAINTS, SOLVER_LABELS, AxisLoop, axis_loops,
                                           constraint_margins, draw_figures, figure_specs, run_plant_facts)

__all__ = ["study_report", "constraint_margins", "classical_margins", "solver_margins",
           "PLANT_DIFFERENCE", "PAPER_RESULT", "DEFINITIONS", "PAPER_OWN_STAGE", "definitions"]

log = logging.getLogger(__name__)

#: How our plant differs from the paper's; printed beside the figures.
PLANT_DIFFERENCE = (
    "The paper's FRD was measured on a real 6-DOF stage; ours comes from the shipped stage FMU "
    "(fmus/stage6dof.fmu: 25 kg chuck, weak suspension, 450/720 Hz flexible modes, actuator and sensor "
    "placement errors, cogging of 30 mm pitch). Its fixed controllers cross over at 50-55 Hz with about "
    "9 dB / 48 deg margins, its cogging amplitude and noise levels are ours, so alpha, rho and the "
    "peak-to-peak values are of the same kind as the paper's but not the same numbers.")

#: The paper's own answer (section 4), for the reader to set ours beside.
PAPER_RESULT = ("The paper (x axis, YALMIP + MOSEK, its measured FRD): one filter at 6.67 Hz, rho = 0.0065, eta = 0, "
                "alpha = 941113; x peak-to-peak error down by about 37 %, the other axes within about 1 %. Where the "
                "sensitivity condition binds decides rho: where it binds next to the line, a narrow filter is "
                "optimal (studies/paper_regime.toml calibrates the stage to that case); where it binds at another line "
                "(on the stage as shipped, studies/paper.toml, the cogging's 2nd harmonic at 13.3 Hz), only a wide "
                "filter raises |1 + L| there and rho goes to its bound 1 (studies/paper_two_harmonics.toml adds a "
                "filter at the harmonic). Which case this study is in: 'Which regime axis ... is in'.")

#: Every margin and distance the report uses, defined once, where the summary first uses them.
DEFINITIONS = (
    "Definitions. L = P_ii C_i is an axis's open loop (with the 150 us loop delay), L F the loop with the peak "
    "filter F of eq. (1). Gain margin (GM), phase margin (PM) and crossover are the classical ones of L "
    "(casapeak.margins.loop_margins: the gain crossover is where |L| = 1; PM = 180 deg + the phase of L "
    "there; GM = -20 log10 |L| where the phase of L crosses -180 deg, the crossing closest to 0 dB as in "
    "python-control: a negative GM is a crossing where |L| > 1, so the loop is conditionally stable and the gain "
    "may shrink, not grow, by that much). The margin circle of eq. (20) has "
    "centre -sigma and radius r_m (from the gain and phase margins asked for, the paper's 4 dB and 20 deg, "
    "eqs. (2)-(3)); its clearance is the distance of "
    "the Nyquist curve outside it, min |L + sigma| - r_m (> 0: outside, in the units of the Nyquist "
    "plane). The normalised margin of each condition (20), (21), (22) is 1 - lhs/rhs at each frequency "
    "(>= 0: met; the constraint-margins table gives its smallest value): for (20) it is 1 - r_m / |L F + sigma|, "
    "the clearance divided by |L F + sigma|, so the two numbers differ but vanish together.")

#: Said instead of the paper's numbers where the plant is not the shipped stage.
PAPER_OWN_STAGE = ("The paper's values (the peak-to-peak errors of its Table 1, its "
                   "filter at 6.67 Hz, alpha = 941113) are for its own 6-DOF stage, so they are not set beside this "
                   "plant's: alpha, rho and the peak-to-peak errors here are this plant's own.")


def definitions(facts: PlantFacts) -> str:
    """:data:`DEFINITIONS` with the loop delay this plant's FRD carries (none added to measured data).

    Parameters
    ----------
    facts : PlantFacts
        The run's plant facts; its ``loop_delay_s`` (s, None for measured data) goes into the text.
    """
    if facts.loop_delay_s is None:
        delay = "the FRD as measured, any loop delay included"
    else:
        delay = f"with the {number(1e6 * facts.loop_delay_s, digits=3)} us loop delay"
    return DEFINITIONS.replace("with the 150 us loop delay", delay)


# --- numbers the report computes -------------------------------------------------------------
def classical_margins(L: np.ndarray, omega: np.ndarray) -> dict[str, float]:
    """GM [dB], PM [deg], the lowest gain crossover and the one PM is taken at [Hz], and the modulus
    margin ``min |1 + L|`` of a sampled loop
    (:func:`casapeak.margins.loop_margins`); non-finite samples (a filter pole on the grid) dropped.

    Parameters
    ----------
    L : ndarray of complex
        The open loop sampled on ``omega`` (1-D).
    omega : ndarray
        Its frequencies, rad/s (1-D, increasing, as long as ``L``).

    Returns
    -------
    dict of str to float
        ``gain_margin_db``, ``phase_margin_deg``, ``crossover_hz``, ``phase_margin_crossover_hz``,
        ``modulus_margin``, ``upper_gain_margin_db`` and ``lower_gain_margin_db``.
    """
    ok = np.isfinite(L)
    m = loop_margins(L[ok], omega[ok])
    return {"gain_margin_db": m.gain_margin_db, "phase_margin_deg": m.phase_margin_deg,
            "crossover_hz": m.crossover_hz, "phase_margin_crossover_hz": m.phase_margin_crossover_hz,
            "modulus_margin": m.modulus_margin, "upper_gain_margin_db": m.upper_gain_margin_db,
            "lower_gain_margin_db": m.lower_gain_margin_db}


def solver_margins(loop: AxisLoop, key: str) -> dict[str, tuple[float, float]]:
    """Smallest normalised margin of (20), (21), (22) and its frequency [Hz], for one solver's filter.

    Parameters
    ----------
    loop : AxisLoop
        One designed axis, rebuilt from the design export.
    key : {"nlp", "cccp"}
        Which solver's filter; that solver's ``alpha_certified`` scales condition (22).

    Returns
    -------
    dict of str to tuple of float
        For each condition (its name in the report), ``(smallest margin, frequency in Hz)``; both
        NaN where the condition applies at no grid point.
    """
    res = loop.result[key]
    Fn, Fd = loop.filters[key]
    m = constraint_margins(loop.G, loop.lam, loop.d, Fn, Fd, loop.sigma, loop.r_m, res["alpha_certified"])
    nowhere = (float("nan"), float("nan"))  # e.g. an empty Gershgorin band: the condition applies nowhere
    return {kind: (float(v[k]), float(loop.freq_hz[k])) if np.isfinite(v).any() else nowhere
            for kind, v in m.items() for k in [worst_index(v, largest=False)]}


def _clearance(L: np.ndarray, loop: AxisLoop) -> tuple[float, float]:
    c = margin_circle_distance(L, loop.sigma, loop.r_m)
    k = worst_index(c, largest=False)
    return float(c[k]), float(loop.freq_hz[k])


def _solver_label(source: Any) -> str:
    """``'ipopt'``/``'nlp'`` -> ``'NLP (IPOPT)'``; ``'cccp'`` -> ``'CCCP (Clarabel)'``; else as given."""
    key = {"ipopt": "nlp"}.get(str(source), str(source))
    return SOLVER_LABELS.get(key, str(source))


def _filter_text(params: list[dict], eta_max: list[float]) -> str:
    parts = []
    for j, p in enumerate(params):
        eta = p["eta"]
        bound = eta_max[min(j, len(eta_max) - 1)] if eta_max else None
        eta_text = number(eta, digits=3)
        if bound is not None and bound < 1e-6 and eta:
            eta_text += f" (<= eta_max {number(bound, digits=3)}: undamped)"
        parts.append(f"f0 {number(p['freq_hz'], 'Hz')}, rho {number(p['rho'], digits=3)}, eta {eta_text}")
    return "; ".join(parts)


# --- the sections ---------------------------------------------------------------------------------
def _verification_text(vf: dict | None, unit: str) -> str:
    """The FMU verification of one axis in words: measured on the FMU, "from data", or not run."""
    if not vf:
        return "measured on the FMU: not run"
    if str(vf.get("source") or "").startswith("from data"):
        return "verification: from data (no plant to run the filter on; the 'with' value is eq. (30)'s)"
    return (f"measured on the FMU: {number(vf['without'], unit)} -> {number(vf['with'], unit)} "
            f"({percent(vf['without'], vf['with'])})")


def _plant_items(run: RunFiles, facts: PlantFacts) -> list[tuple[str, str]]:
    pairs = ", ".join(f"{c} -> {a}" for c, a in zip(facts.inputs, facts.outputs))
    items = [("plant", f"{facts.size} ({pairs}): {facts.plant_source}"),
             ("scan (error records)", facts.scan_source),
             ("units of the outputs", facts.units_text)]
    ctrl = run.summaries["controllers"]
    pre = ctrl.get("precondition")
    if isinstance(pre, dict):
        items.append(("pre-condition (unfiltered loops)", _precondition_text(pre, facts.outputs)))
    tuning = ctrl.get("tuning")
    if isinstance(tuning, dict) and tuning:
        items.append((f"controller tuning (preset {ctrl.get('preset', NO_VALUE)})",
                      "; ".join(f"{a}: {_tuning_text(t, _mass_unit(facts, a))}" for a, t in tuning.items())))
    elif ctrl.get("preset"):
        items.append(("controllers", f"preset {ctrl['preset']}"))
    return items


def _precondition_text(pre: dict, order=()) -> str:
    """The paper's pre-condition (circle (20) and Gershgorin bands (21) on the unfiltered loops, a
    stable nominal loop) in words and numbers."""
    verdict = "met" if pre.get("passed") else "NOT met"
    stable = pre.get("closed_loop_stable")
    stable_text = {True: "stable", False: "UNSTABLE", None: "stability not known"}[
        None if stable is None else bool(stable)]
    parts = []
    axes = pre.get("axes") or {}
    # in the plant's output order (the stage file's keys are sorted)
    for a in [*(o for o in order if o in axes), *(o for o in axes if o not in order)]:
        row = axes[a]
        text = (f"{a}: circle clearance {number(row.get('circle_clearance'), digits=3)} at "
                f"{number(row.get('circle_clearance_hz'), 'Hz')}, Gershgorin clearance "
                f"{number(row.get('gershgorin_clearance'), digits=3)} at {number(row.get('gershgorin_hz'), 'Hz')}")
        if row.get("problems"):
            text += f" ({'; '.join(str(p) for p in row['problems'])})"
        parts.append(text)
    return (f"{verdict}: nominal closed loop {stable_text} (by {pre.get('stability_source', NO_VALUE)}); "
            + "; ".join(parts))


def _mass_unit(facts: PlantFacts, axis: str) -> str:
    """Unit of the rigid-body gain 1/(|P| w^2) of ``axis``: input unit s^2 per output unit (kg for N
    and m); '' where either unit is not known."""
    if axis not in facts.outputs or len(facts.inputs) != len(facts.outputs):
        return ""
    out, inp = facts.unit(axis), facts.input_units.get(facts.inputs[facts.outputs.index(axis)], "")
    if not out or not inp:
        return ""
    return "kg" if (out, inp) == ("m", "N") else f"{inp} s^2/{out}"


def _tuning_text(t: dict, mass_unit: str = "") -> str:
    """One axis of the automatic controller tuning (preset "auto") in words and numbers."""
    if not isinstance(t, dict):
        return _human(t)
    text = (f"crossover {number(t.get('crossover_hz'), 'Hz')} (target {number(t.get('target_crossover_hz'), 'Hz')}), "
            f"PM {number(t.get('phase_margin_deg'), 'deg', 3)}, GM {number(t.get('gain_margin_db'), 'dB', 3)}")
    if t.get("phase_lead_deg") is not None:
        text += f", lead {number(t['phase_lead_deg'], 'deg', 3)}"
    mass = (t.get("plant") or {}).get("fitted_mass")
    if mass is not None:
        text += f", fitted rigid-body mass 1/(|P| w^2) {number(mass, mass_unit, digits=4)}"
    notches = t.get("notches_hz") or []
    res = t.get("resonances_hz") or []
    text += (f", notches at {', '.join(str(number(f, 'Hz')) for f in notches)}" if notches else ", no notches")
    if res:
        text += f" (resonances found at {', '.join(str(number(f, 'Hz')) for f in res)})"
    return text


def _summary_items(run: RunFiles, loops: list[AxisLoop], status: str, pf: PlantFacts) -> list[tuple[str, str]]:
    items = [("run status", status), *_plant_items(run, pf)]
    ev = run.summaries["evaluation"]
    for loop in loops:
        a, ax = loop.axis, loop.result
        eta_max = [f["eta_max"] for f in ax["filters"]]
        for key, label in SOLVER_LABELS.items():
            res = ax.get(key)
            if res:
                items.append((f"design, axis {a}, {label}",
                              f"alpha {number(res['alpha_certified'], digits=6)} (certified); "
                              f"{_filter_text(res['params'], eta_max)}; status {res['status']}"))
        items.append((f"chosen filter, axis {a}",
                      f"{_filter_text(ax['chosen']['params'], eta_max)} (from {_solver_label(ax['chosen'].get('source'))}, "
                      f"rule: {ax.get('tie_break', 'max_alpha').replace('_', ' ')})"))
        before, after = classical_margins(loop.G, loop.omega), classical_margins(loop.L(), loop.omega)
        items.append((f"classical margins of L_{a}, without -> with filter",
                      f"GM up {number(before['upper_gain_margin_db'], 'dB', 3)} -> "
                      f"{number(after['upper_gain_margin_db'], 'dB', 3)}, GM down "
                      f"{number(before['lower_gain_margin_db'], 'dB', 3)} -> {number(after['lower_gain_margin_db'], 'dB', 3)}; "
                      f"PM {number(before['phase_margin_deg'], 'deg', 3)} -> {number(after['phase_margin_deg'], 'deg', 3)}"
                      f" ({number(after['phase_margin_deg'] - before['phase_margin_deg'], 'deg', 2)}); crossover "
                      f"{number(before['crossover_hz'], 'Hz')} -> {number(after['crossover_hz'], 'Hz')}"))
        cb, fb = _clearance(loop.G, loop)
        ca, fa = _clearance(loop.L(), loop)
        items.append((f"circle clearance of L_{a} (20), without -> with filter",
                      f"{number(cb, digits=3)} at {number(fb, 'Hz')} -> {number(ca, digits=3)} at {number(fa, 'Hz')}"))
        unit = pf.unit(a)
        b = ev["steady_state"]["without"].get(a)
        w = ev["steady_state"]["with"].get(a)
        row = f"{number(b, unit)} -> {number(w, unit)} by eq. (30) ({percent(b, w)})"
        td = ev.get("time_domain")
        if td and a in td.get("with", {}):
            row += f"; {number(td['with'][a], unit)} in the time domain ({percent(b, td['with'][a])})"
        row += "; " + _verification_text(verification_facts(run.verification, a), unit)
        table = "Table 1" if pf.shipped_stage else "as in the paper's Table 1"
        items.append((f"peak-to-peak e_{a} ({table})", row))
        facts = design_facts(ax)
        verdict = {True: "NLP and CCCP agree", False: "NLP and CCCP DISAGREE", None: "no verdict recorded"}[
            None if facts["agreement_ok"] is None else bool(facts["agreement_ok"])]
        rel = ax.get("agreement", {}).get("alpha_rel_diff")
        tol = ax.get("agreement", {}).get("tolerance")
        detail = (f": their alphas differ by {number(100 * rel, '%', 2)} of alpha (tolerance {number(100 * tol, '%', 2)})"
                  if rel is not None and tol is not None else "")
        more = " Each finding is listed under 'Both solvers and the cross-check'." if facts["agreement_text"] else ""
        items.append((f"cross-check, axis {a}", f"{verdict}{detail}.{more}"))
    return items


def _regime_paragraphs(loops: list[AxisLoop]) -> list[str]:
    out = []
    for loop in loops:
        facts = design_facts(loop.result)
        reg = facts["regime"]
        if reg and reg.get("text"):
            where = f" at {number(reg['frequency_hz'], 'Hz')}" if reg.get("frequency_hz") else ""
            if len(reg.get("rows_hz") or []) > 1:      # an interior optimum of (22): rows that balance
                where = " at " + ", ".join(number(f, "Hz") for f in reg["rows_hz"][:6])
            if reg.get("rho_interior") is not None:
                where += "; rho interior" if reg["rho_interior"] else "; rho on a bound of (23)"
            out.append(f"Which regime axis {loop.axis} is in: {reg['text']} (binding: {reg.get('binding') or NO_VALUE}"
                       f"{where}).")
        else:
            out.append(f"Which regime axis {loop.axis} is in: not recorded by this design (not run).")
        ps = facts["paper_start"]
        if ps:
            alpha = f", alpha {number(ps['alpha'], digits=6)}" if ps["alpha"] is not None else ""
            why = f". Why: {ps['why']}" if ps.get("why") else ""
            out.append(f"CCCP from the paper's start (rho = 1e-6, eta = 0), axis {loop.axis}: {ps['status_text']}{alpha}"
                       f"{why}.")
        else:
            out.append(f"CCCP from the paper's start (rho = 1e-6, eta = 0), axis {loop.axis}: not run.")
        if facts["near_optimal_rho"]:
            lo, hi = facts["near_optimal_rho"]
            tol = facts["near_optimal_tol"]
            out.append(f"Near-optimal rho range, axis {loop.axis}: rho from {number(lo, digits=3)} to {number(hi, digits=3)} "
                       f"gives an alpha within {number(100 * tol, '%', 2) if tol else 'the tolerance'} of the best.")
        notes = loop.result.get("notes") or []
        out += [f"Design note, axis {loop.axis}: {plain_exponents(n)}" for n in notes]
    return out


def _classical_table(rep: Report, loops: list[AxisLoop]) -> None:
    rows = []
    for loop in loops:
        for label, L in (("without filter", loop.G), ("with filter", loop.L())):
            m = classical_margins(L, loop.omega)
            c, fc = _clearance(L, loop)
            rows.append([loop.axis, label, number(m["crossover_hz"], "Hz"), number(m["upper_gain_margin_db"], "dB", 3),
                         number(m["lower_gain_margin_db"], "dB", 3),
                         number(m["phase_margin_deg"], "deg", 3), number(m["modulus_margin"], digits=3),
                         Formatted(f"{number(c, digits=3)} at {number(fc, 'Hz')}")])
    rep.table(["axis", "loop", "crossover", "GM up", "GM down", "PM", "modulus margin min |1 + L|",
               "circle clearance (20)"], rows,
              caption="Classical margins of each designed axis without and with the chosen filter "
                      "(casapeak.margins.loop_margins on the design grid; GM up: how much the gain may grow, "
                      "GM down: how much it may shrink, inf when the phase never crosses -180 deg that way)")


def _selection_table(rep: Report, run) -> None:
    """``design.filters = "auto"``: every filter set tried, predicted and measured on the plant."""
    measured = (run.verification or {}).get("filter_selection") or {}
    for axis, d in run.summaries["design"]["axes"].items():
        table = (d.get("window") or {}).get("filter_selection")
        if not table:
            continue
        on_plant = (measured.get(axis) or {}).get("change_percent") or [None] * len(table["rows"])
        rows = []
        for k, (r, m) in enumerate(zip(table["rows"], on_plant)):
            pred = None if r["predicted_ratio"] is None else 100 * (r["predicted_ratio"] - 1)
            rows.append([k + 1, ", ".join(number(f, "Hz") for f in r["filters_hz"]),
                         "-" if r["alpha"] is None else number(r["alpha"], digits=4),
                         "-" if pred is None else Formatted(f"{pred:+.2f} %"),
                         Formatted(f"{m:+.2f} %") if isinstance(m, (int, float)) else Formatted(str(m or "-")),
                         "chosen" if r["chosen"] else ("kept" if r["kept"] else "refused"), r["why"]])
        rep.table(["#", "filters", "alpha", "window change predicted", "on the plant", "", "why"], rows,
                  caption=f"Filters chosen for axis {axis} (design.filters = 'auto'): lines of the error spectrum "
                          f"added one at a time, each kept when the predicted window peak-to-peak falls by more than "
                          f"{table['threshold_percent']:g} points")


def _signed_percent(v) -> Formatted:
    return Formatted(f"{v:+.2f} %") if isinstance(v, (int, float)) else Formatted("-")


def _joint_table(rep: Report, run) -> None:
    """``controllers.designed_window_lines = "joint"``: the peak filters tuned in the controllers' own
    problem, scanned on the FMU beside the design stage's (``verification.json``)."""
    joint = (run.verification or {}).get("joint_filters") or {}
    if not joint:
        return
    axes = (run.verification or {}).get("axes") or {}
    design_filters = (run.verification or {}).get("filters") or {}

    def filters(ps):
        return Formatted(", ".join(f"{p['freq_hz']:.4g} Hz, rho {p['rho']:.3g}" for p in ps) or "none")

    rows = []
    for axis, j in joint.items():
        rows.append([axis, "design stage (on the designed controllers)", filters(design_filters.get(axis, [])),
                     number(j.get("design_stage_p2p_with")), _signed_percent((axes.get(axis) or {}).get("change_percent")),
                     ""])
        measured = j.get("p2p_with")
        rows.append([axis, f"joint (the controllers' problem, answer {j.get('answer')})", filters(j.get("filters", [])),
                     number(measured) if measured is not None else Formatted("not run"),
                     _signed_percent(j.get("change_percent")),
                     Formatted(j.get("not_run") or f"lower: {j.get('lower')}; predicted "
                               f"{j.get('predicted_window_p2p'):.4g}; (20), (21) on the dense grid: "
                               + {True: "hold", False: "BROKEN", None: "not checked"}[
                                   (j.get("dense_check") or {}).get("holds")])])
    without = ", ".join(f"{a} {number(j.get('p2p_without'))}" for a, j in joint.items())
    rep.table(["axis", "peak filters", "filters", "p2p with (FMU)", "change %", ""], rows,
              caption="Peak filters designed in the controllers' own problem (controllers.designed_window_lines = "
                      "'joint') against those the design stage designs on the same controllers, both scanned on "
                      f"the FMU in the same experiment (without filters: {without})")


def _dense_table(rep: Report, run) -> None:
    """(20), (21) and the margins with the chosen filter on the dense grid (casapeak.dense_check)."""
    dense = run.summaries["design"].get("dense_check")
    if not dense:
        rep.paragraph("No dense-grid check: the plant has no state-space model (a measured FRD), so (20) and (21) "
                      "are known on the design grid only.")
        return
    rows = []
    for axis, r in dense["axes"].items():
        m, g = r["margins"], r["gershgorin"]
        rows.append([axis, "holds" if r["holds"] else "BROKEN",
                     Formatted(f"{number(r['circle']['margin'], digits=3)} at {number(r['circle']['at_hz'], 'Hz')}"),
                     Formatted("n/a" if g["margin"] is None else
                               f"{number(g['margin'], digits=3)} at {number(g['at_hz'], 'Hz')}"),
                     number(m["upper_gain_margin_db"], "dB", 3), number(m["lower_gain_margin_db"], "dB", 3),
                     number(m["phase_margin_deg"], "deg", 3), number(m["crossover_hz"], "Hz")])
    rep.table(["axis", "(20), (21)", "circle margin (20)", "Gershgorin margin (21)", "GM up", "GM down", "PM",
               "crossover"], rows,
              caption=f"The chosen filter on a dense grid of {dense['n']} points from {dense['f_min_hz']:.3g} Hz to "
                      f"the Nyquist frequency {dense['f_max_hz']:.4g} Hz (plant from its state space, loop delay "
                      "included); margins 1 - lhs/rhs, >= 0 holds")


def _crosscheck_table(rep: Report, loops: list[AxisLoop]) -> None:
    """The cross-check's findings (``agreement.explanation`` of design.json), one per row: the
    design writes them as one run-on text of '; '-separated clauses."""
    for loop in loops:
        text = design_facts(loop.result)["agreement_text"]
        if not text:
            continue
        clauses = [c.strip() for c in text.split("; ") if c.strip()]
        rows = [[k + 1, c[0].upper() + c[1:]] for k, c in enumerate(dict.fromkeys(clauses))]
        rep.table(["#", "what the cross-check found"], rows,
                  caption=f"The NLP-against-CCCP cross-check and the global check, axis {loop.axis}")


def _iterations_text(key: str, res: dict) -> str:
    its = res.get("iterates") or []
    if key == "nlp":
        n = sum(int(r.get("iter_count", 0) or 0) for r in its)
        return f"{n} IPOPT iterations in {len(its)} solve{'s' if len(its) != 1 else ''}"
    steps = (res.get("bracket") or {}).get("steps")
    return f"{len(its)} CCCP iterates" + (f" in {steps} bisection steps" if steps else "")


def _solver_table(rep: Report, loops: list[AxisLoop]) -> None:
    for loop in loops:
        ax = loop.result
        keys = [k for k in SOLVER_LABELS if ax.get(k)]
        if not keys:
            continue
        eta_max = [f["eta_max"] for f in ax["filters"]]
        rows = []

        def row(name, values, compare=None):
            rows.append([name, *values, compare if compare is not None else ""])

        def rel(vals, scale=None):
            if len(vals) != 2 or None in vals:
                return ""
            a, b = (float(v) for v in vals)
            big = max(abs(a), abs(b))
            if scale is not None and (big <= scale * (1 + 1e-9)) and scale < 1e-6:
                # eta's bound is tiny: both are an undamped filter, their ratio means nothing
                return Formatted(f"both within eta_max = {number(scale, digits=3)}: undamped")
            if scale is not None and big < 1e-6 * scale:
                return "both zero to the solver's precision"
            return Formatted(f"{number(abs(a - b) / big, digits=2)} relative") if big > 0 else "equal"

        alphas = [ax[k]["alpha_certified"] for k in keys]
        row("alpha (certified on the grid)", [number(v, digits=6) for v in alphas], rel(alphas))
        for j in range(len(ax["filters"])):
            tag = "" if len(ax["filters"]) == 1 else f", filter {j + 1}"
            for name, unit, field in (("f0", "Hz", "freq_hz"), ("rho", "", "rho"), ("eta", "", "eta")):
                vals = [ax[k]["params"][j][field] for k in keys]
                row(f"{name}{tag}", [number(v, unit) for v in vals],
                    rel(vals, scale=eta_max[j] if field == "eta" else None))
        row("status", [str(ax[k]["status"]) for k in keys])
        row("success", [number(bool(ax[k]["success"])) for k in keys])
        row("iterations", [_iterations_text(k, ax[k]) for k in keys])
        row("wall time", [number(ax[k]["wall_time_s"], "s", 3) for k in keys])
        headers = ["quantity", *[SOLVER_LABELS[k] for k in keys], "NLP against CCCP"]
        rep.table(headers, rows, caption=f"Both solvers side by side, axis {loop.axis} (the last column compares "
                                          "only the design quantities)")


def _margin_table(rep: Report, loops: list[AxisLoop]) -> None:
    rows = []
    for loop in loops:
        for key, label in SOLVER_LABELS.items():
            res = loop.result.get(key)
            if not res:
                continue
            ours = solver_margins(loop, key)
            theirs = {k["kind"]: k for k in (res.get("check") or {}).get("kinds", [])}
            for kind, name in CONSTRAINTS.items():
                m, f = ours[name]
                own = theirs.get(kind)
                rows.append([loop.axis, label, name, number(m, digits=3), number(f, "Hz"),
                             number(own["worst_margin"], digits=3) if own else NO_VALUE])
    rep.table(["axis", "solver", "condition", "smallest normalised margin", "at", "the design's own check"], rows,
              caption="Smallest normalised margin 1 - lhs/rhs of each condition over the design grid at the "
                      "solver's certified alpha (>= 0: met), recomputed from the exported data, beside the "
                      "design problem's own check")


def _table1(rep: Report, run: RunFiles, facts: PlantFacts) -> None:
    """Peak-to-peak errors before and after; the paper's Table 1 beside them only for the shipped stage."""
    ev = run.summaries["evaluation"]
    axes = [str(s) for s in run.summaries["scan"]["axes"]]
    td = ev.get("time_domain") or {}
    from_data = str((run.verification or {}).get("source") or "").startswith("from data")
    rows, explanations = [], []
    for a in axes:
        unit = facts.unit(a)
        b, w = ev["steady_state"]["without"].get(a), ev["steady_state"]["with"].get(a)
        t = (td.get("with") or {}).get(a)
        vf = verification_facts(run.verification, a)
        if vf and from_data:
            checked = "from data (no plant to run)"
        elif vf:
            checked = Formatted(f"{number(vf['with'], unit)} ({percent(vf['without'], vf['with'])})")
        else:
            checked = "not run"
        if vf and vf["explanation"] and from_data:
            explanations.append(f"Verification, every axis: {vf['explanation']}")  # the same words for each
        elif vf and vf["explanation"]:
            explanations.append(f"Measured on the FMU, axis {a}: {vf['explanation']}")
        row = [a, number(b, unit), number(w, unit), percent(b, w), number(t, unit) if t is not None else "not run",
               percent(b, t) if t is not None else NO_VALUE, checked]
        if facts.shipped_stage:
            p = PAPER_TABLE1.get(a, {})
            paper_after = (number(p["after"], unit) if p.get("after") is not None
                           else ("not in the paper's text (it states about -37 %)" if a == "x" else NO_VALUE))
            row += [number(p.get("before"), unit), paper_after, percent(p.get("before"), p.get("after"))]
        rows.append(row)
    headers = ["axis", "without filter", "with, eq. (30)", "change", "with, time domain", "change",
               "verification: from data" if from_data else "measured on the FMU"]
    if facts.shipped_stage:
        headers += ["paper without", "paper with", "paper change"]
        caption = ("Peak-to-peak error in the constant-velocity window without and with the peak filter (the "
                   "paper's Table 1)")
    else:
        caption = (f"Peak-to-peak error in the constant-velocity window without and with the peak filter, every "
                   f"axis of the {facts.size} plant (as in the paper's Table 1)")
    rep.table(headers, rows, caption=caption)
    if not facts.shipped_stage:
        rep.paragraph(PAPER_OWN_STAGE)
    if run.verification and run.verification.get("note"):
        label = "Verification (from data)" if from_data else (
            f"FMU verification ({run.verification.get('source', 'source not given')})")
        explanations.append(f"{label}: {run.verification['note']}")
    for text in dict.fromkeys(explanations):
        rep.paragraph(text)


def _human(value: Any) -> str:
    """A settings value as a reader says it: no JSON braces, no float noise."""
    if isinstance(value, dict):
        if not value:
            return "none"
        return "; ".join(f"{str(k).replace('_', ' ')}: {_human(v)}" for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return ", ".join(_human(v) for v in value) if value else "none"
    if isinstance(value, (bool, float)):
        return number(value)
    if value is None:
        return NO_VALUE
    return str(value)


#: Unit suffixes of configuration keys (CONTRIBUTING.md, conventions: units in names) and how a reader writes them.
_KEY_UNITS = (("_m_s3", "m/s^3"), ("_m_s2", "m/s^2"), ("_m_s", "m/s"), ("_hz", "Hz"), ("_s", "s"), ("_m", "m"),
              ("_deg", "deg"), ("_db", "dB"))


def _label_and_unit(key: str) -> tuple[str, str]:
    """``'scan_length_m'`` -> ``('scan length', 'm')``; a key without a unit suffix keeps its words."""
    for suffix, unit in _KEY_UNITS:
        if key.endswith(suffix):
            return key[: -len(suffix)].replace("_", " "), unit
    return key.replace("_", " "), ""


def _output_unit(key_unit: str, axis_unit: str) -> str:
    """A scan key's unit in the scanned output's own unit: the ``_m``, ``_m_s``, ``_m_s2`` keys are in
    output units (:class:`casapeak.plant_recipe.ScanSetup`), m only on a plant measured in m."""
    if key_unit not in ("m", "m/s", "m/s^2", "m/s^3"):
        return key_unit
    base = axis_unit or "output units"
    return base + key_unit[1:] if axis_unit else (base + (" per " + key_unit[2:].replace("^", "") if key_unit != "m" else ""))


def _value_with_unit(value: Any, unit: str) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return number(value, unit)
    return _human(value)


def _provenance(run: RunFiles, status: str, facts: PlantFacts) -> dict[str, str]:
    plant = run.summaries["plant"]
    op = plant.get("operating_point") or {}
    op_text = ("the model's start values" if not any(op.values()) else _human(op))
    versions = {**(run.design_doc.get("versions") or package_versions()),
                **package_versions(("fmpy", "control", "matplotlib"))}
    if facts.plant_file:
        source = {"plant FRD": f"from data: {plant.get('frd_file', facts.plant_file)}",
                  "plant FRD sha256": str(plant["fmu_sha256"]), "plant FRD by": str(plant["method"])}
    else:
        source = {"FMU": str(plant["fmu"]), "FMU sha256": str(plant["fmu_sha256"]),
                  "FMI version": str(plant["fmi_version"]), "plant FRD by": str(plant["method"])}
    source["error records"] = facts.scan_source
    return {**source,
            "parameters set": _human(plant.get("parameters_set")) if plant.get("parameters_set") else "none (defaults)",
            "operating point": op_text, "results status": status,
            "casapeak": str(run.manifest.get("casapeak_version")), "package versions": _human(versions)}


def _settings(run: RunFiles) -> dict[str, str]:
    design, spec, scan = run.summaries["design"], run.summaries["spectrum"], run.summaries["scan"]
    s = design["settings"]
    out = {"robustness margins (20)": f"{number(s['gm_db'], 'dB')} gain, {number(s['pm_deg'], 'deg')} phase",
           "alpha bracket": f"{number(s['alpha_bounds'][0])} to {number(s['alpha_bounds'][1])}, relative tolerance "
                            f"{number(100 * s['alpha_rtol'], '%')}",
           "Gershgorin band (21)": f"{number(s['band_factors'][0])} f_c to {number(s['band_factors'][1])} f_c"}
    out.update({str(k).replace("_", " "): _human(v) for k, v in s.items()
                if k not in ("gm_db", "pm_deg", "alpha_bounds", "alpha_rtol", "band_factors")})
    out.update({"FRD source": _human(run.design_doc.get("metadata", {}).get("frd_source")),
                "spectrum window": str(spec["window"]), "spectrum mapping": str(spec["mapping"]),
                "FFT bin spacing": number(spec["bin_spacing_hz"], "Hz"),
                "peak frequency": "; ".join(f"{a}: {number(v, 'Hz')}" for a, v in spec["peak_frequency_hz"].items())})
    sp = scan.get("setpoint")
    if sp:
        axis_unit = run_plant_facts(run).unit(str(sp.get("axis", "")))
        out["scan"] = "; ".join(f"{_label_and_unit(k)[0]}: {_value_with_unit(v, _output_unit(_label_and_unit(k)[1], axis_unit))}"
                                for k, v in sp.items())
    else:
        out["scan"] = _human(scan.get("source"))
    out["scan seed"] = _human(scan.get("seed"))
    return out


def _notes(run: RunFiles, loops: list[AxisLoop], facts: PlantFacts) -> list[str]:
    ctrl = run.summaries["controllers"]
    rows = "; ".join(f"{a}: crossover {number(m['crossover_hz'], 'Hz')}, GM {number(m['gain_margin_db'], 'dB', 3)}, "
                     f"PM {number(m['phase_margin_deg'], 'deg', 3)}" for a, m in ctrl["margins"].items())
    notes = [f"Fixed controllers without peak filter (preset {ctrl.get('preset', NO_VALUE)}), every axis: {rows}."]
    notes.append(PAPER_RESULT if facts.shipped_stage else f"This plant: {facts.size}, {facts.plant_source}.")
    ident = run.summaries.get("identification") or {}
    if ident.get("enabled"):
        diag = ident["agreement"]["diagonal"].values()
        band = ident["agreement"]["band_hz"]
        reference = ident.get("reference") or "the linearised FRD"
        notes.append(f"Identified FRD (closed-loop multisine) against {reference}, diagonal, "
                     f"{number(band[0], 'Hz')} to {number(band[1], 'Hz')}: worst "
                     f"{number(max(v['max_magnitude_error_percent'] for v in diag), '%', 3)} in magnitude and "
                     f"{number(max(v['max_phase_error_deg'] for v in diag), 'deg', 3)} in phase.")
    ev = run.summaries["evaluation"]
    if ev.get("closed_loop_stable") is not None:
        notes.append(f"Closed loop (all {facts.n} axes, {facts.size}) with the filters: "
                     f"{'stable' if ev['closed_loop_stable'] else 'UNSTABLE'}, "
                     f"largest pole real part {number(ev.get('max_real_part_1_s'), '1/s', 4)}.")
    elif "closed_loop_stable" in ev:
        notes.append(f"Closed loop (all {facts.n} axes, {facts.size}) with the filters: poles not computed (no "
                     "state-space model of this plant); conditions (20)-(22) hold on the design grid around the "
                     "nominal loop the pre-condition found stable.")
    if facts.shipped_stage:
        notes.append(PLANT_DIFFERENCE)
    return notes


# --- the report ---------------------------------------------------------------------------------
def study_report(folder: Path, fmt: str = "html") -> list[Path]:
    """Write the figures into ``folder/figures`` and the report(s); return the written paths.

    Figures whose stage files are unchanged since the last report are kept, not redrawn.

    Parameters
    ----------
    folder : str or Path
        A results folder written by :func:`casapeak.pipeline.run_study`.
    fmt : {"html", "markdown", "both"}, optional
        Which report to write: ``report.html``, ``report.md`` or both (any other value writes the
        figures only).

    Returns
    -------
    list of Path
        The report files written.

    Raises
    ------
    ResultsError
        If the folder is not a run or a stage the report needs is missing or unreadable
        (:func:`casapeak.report.run_files.read_run`).
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    run = read_run(folder)
    status = run_status(run.manifest)
    loops = axis_loops(run)
    facts = run_plant_facts(run)
    figures = draw_figures(run, figure_specs(run, loops), folder / "figures")
    rep = Report("casapeak design report: peak filter by NLP and CCCP, before against after")
    if run.verdict:
        from casapeak.verdict import SUCCESS, verdict_line

        rep.verdict(verdict_line(run.verdict), good=run.verdict["status"] == SUCCESS)
    rep.summary(_summary_items(run, loops, status, facts), caption="Summary")
    rep.paragraph(definitions(facts))
    rep.heading("Margins without and with the filter", 2)
    _classical_table(rep, loops)
    _dense_table(rep, run)
    _selection_table(rep, run)
    _joint_table(rep, run)
    rep.heading("Both solvers and the cross-check", 2)
    _solver_table(rep, loops)
    _crosscheck_table(rep, loops)
    for text in _regime_paragraphs(loops):
        rep.paragraph(text)
    rep.heading("Constraint margins", 2)
    _margin_table(rep, loops)
    rep.heading("Peak-to-peak error (the paper's Table 1)" if facts.shipped_stage else "Peak-to-peak error", 2)
    _table1(rep, run, facts)
    rep.heading("Figures", 2)
    for fig in figures:
        rep.figure(fig.path, fig.caption, width_in=fig.width_in, min_text_pt=fig.min_text_pt)
    rep.heading("Notes", 2)
    for n in _notes(run, loops, facts):
        rep.paragraph(n)
    rep.heading("Provenance", 2)
    rep.key_values(_provenance(run, status, facts))
    rep.heading("Settings", 2)
    rep.key_values(_settings(run))
    written = []
    if fmt in ("html", "both"):
        written.append(rep.write_html(folder / "report.html"))
    if fmt in ("markdown", "both"):
        written.append(rep.write_markdown(folder / "report.md"))
    log.info("report of %s written in %.2f s (%d figures, %d redrawn)", folder, time.perf_counter() - t0,
             len(figures), sum(f.redrawn for f in figures))
    return written
