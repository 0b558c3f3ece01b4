"""The ``controllers`` stage: the fixed controllers on the grid, their margins, the closed loop's
stability and the paper's pre-condition on the unfiltered loops (:func:`check_precondition`)."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from casapeak.exceptions import InstabilityError
from casapeak.frd import FRD
from casapeak.strict_json import to_jsonable

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_controllers", "check_precondition"]


def stage_controllers(study: Study) -> tuple[dict, dict]:
    """Fixed controllers C on the grid, per-axis margins, and the 6x6 closed-loop poles.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.loop import LOOP_DELAY_S, closed_loop
    from casapeak.margins import loop_margins

    C = study.controllers()
    P = FRD.from_arrays(study.load("plant")[1], "P")
    Cf = C.frd(study.omega)
    margins = {}
    for i, axis in enumerate(study.axes):
        m = loop_margins(P.response[i, i] * Cf.response[i, i], study.omega)
        margins[axis] = {"crossover_hz": float(m.crossover_hz), "gain_margin_db": float(m.gain_margin_db),
                         "phase_margin_deg": float(m.phase_margin_deg)}
    cl = closed_loop(study.plant_abcd(), C, None, LOOP_DELAY_S) if study.has_state_space else None
    if cl is not None and not cl.is_stable:
        # Conditions (20)-(22) are sufficient only around a stable nominal loop: stop here.
        n = len(study.axes)
        raise InstabilityError(f"the nominal closed loop is unstable: the fixed controllers do not stabilise "
                               f"{study.fmu_path.name} (largest real part of the {n}x{n} closed-loop poles "
                               f"{cl.max_real_part:.4g} 1/s); retune the controllers before designing a peak filter")
    stable = bool(cl.is_stable) if cl else _stability_from_bins(study, C)
    relative = None
    if stable is None and study.config.controllers.coefficients and study.recipe.controller_label != "coefficients":
        # measured data: counted against the controllers the data were taken with (precondition.py)
        from casapeak.plant_recipe import coefficient_controllers
        from casapeak.precondition import stability_against_reference

        relative = stability_against_reference(P, C, coefficient_controllers(study))
        stable = (relative.unstable_poles == 0) if relative is not None and relative.reliable else None
    precondition = check_precondition(study, P, C, closed_loop_stable=stable)
    summary = {"preset": study.recipe.controller_label, "margins": margins, "tuning": study.tuning_details,
               "precondition": precondition,
               "closed_loop_stable": bool(cl.is_stable) if cl else precondition["closed_loop_stable"],
               "closed_loop_max_real_part_1_s": float(cl.max_real_part) if cl else None,
               "stability_source": "state space" if cl else (
                   "generalized Nyquist relative to controllers.coefficients (the data's controllers)"
                   if relative is not None and stable is not None else
                   "generalized Nyquist on the open-loop bins (from a quarter of the grid's start)"
                   if stable is not None else precondition["stability_source"]),
               "controllers": repr(C)}
    if hasattr(C, "describe"):  # the blocks, so that the controllers can be rebuilt from the folder
        summary["description"] = C.describe()
    return summary, Cf.to_arrays("C")


def _stability_from_bins(study: Study, C) -> bool | None:
    """Stability of the unfiltered loop by the generalized Nyquist count on the plant stage's
    open-loop bins (they start below the design grid); None where there are none or the count
    is not reliable (the pre-condition then counts on the design grid and says why it cannot)."""
    from casapeak.precondition import nyquist_unstable_poles

    arrays = study.load("plant")[1]
    if "P_bins_omega" not in arrays:
        return None
    bins = FRD.from_arrays(arrays, "P_bins")
    L = bins.response * C.frequency_responses(bins.omega)[None, :, :]
    count = nyquist_unstable_poles(L, bins.omega)
    return count.unstable_poles == 0 if count.reliable else None


def check_precondition(study: Study, P: FRD, C, closed_loop_stable: bool | None) -> dict:
    """The paper's pre-condition on the unfiltered loops (circle, Gershgorin bands, stability), before
    any design; raises PreconditionError (exit 4) naming the failing axes. Returns its summary.

    Parameters
    ----------
    study : Study
        The running study (its margins, Gershgorin band and ``controllers.closed_loop_stable``).
    P : casapeak.frd.FRD
        The plant FRD (with the loop delay) on the design grid.
    C : casapeak.controllers.ControllerSet
        The fixed controllers.
    closed_loop_stable : bool or None
        The n x n closed loop's stability when known (from the state space); None: from the
        configuration, else a generalized Nyquist count on ``P``.
    """
    from casapeak.exceptions import PreconditionError
    from casapeak.precondition import check_unfiltered_loops

    dc = study.config.design
    declared = study.config.controllers.closed_loop_stable
    if closed_loop_stable is None and declared != "auto":
        closed_loop_stable = bool(declared)
    try:
        report = check_unfiltered_loops(P, C.frd(P.omega), gm_db=dc.gain_margin_db,
                                        pm_deg=dc.phase_margin_deg, band_factors=tuple(dc.gershgorin_band),
                                        closed_loop_stable=closed_loop_stable)
    except PreconditionError as err:
        if closed_loop_stable is not None or not any("Nyquist" in p for p in err.problems):
            raise
        # no state space: the stability came from a count on the FRD; say how to state it instead
        hint = ("no state-space model here (data or a Co-Simulation-only FMU): if this loop is known to be stable "
                "(it runs on the machine, or on the FMU in closed loop), set controllers.closed_loop_stable = true")
        raise PreconditionError(str(err).split("\n")[0], [*err.problems, hint], getattr(err, "report", None)) from err
    return json.loads(json.dumps({"passed": bool(report.passed), "axes": report.axes,
                                  "closed_loop_stable": report.closed_loop_stable,
                                  "stability_source": report.stability_source}, default=to_jsonable))
