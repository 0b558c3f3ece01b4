"""The ``design`` stage: the design problem, solved by IPOPT and by the CCCP, cross-checked,
judged in the scan window, checked on a dense grid (the grid refined where (20) or (21) breaks
between its points), and exported (``design_export/``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from casapeak.exceptions import ConfigError, SpecificationError
from casapeak.frd import FRD
from casapeak.study.context import grid_with_bins
from casapeak.study.controllers import check_precondition
from casapeak.study.summaries import DesignSummary

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["MAX_GRID_REFINEMENTS", "stage_design"]

#: Times the design grid takes the dense check's broken frequencies and the design runs again.
MAX_GRID_REFINEMENTS = 2


def stage_design(study: Study) -> tuple[dict, dict]:
    """The design problem, solved by IPOPT and by the CCCP, cross-checked.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.design import DesignProblem, alpha_profile, design, harmonic_filters, save_design
    from casapeak.design.robust import design_settings, solver_names

    dc = study.config.design
    spec_summary, spec = study.load("spectrum")
    P = study.design_plant_frd()
    if dc.frd_source == "identified":  # the controllers stage checked the plant stage's FRD
        # the loop is the same one (same plant, same controllers): its stability as found there
        check_precondition(study, P, study.controllers(),
                           closed_loop_stable=study.load("controllers")[0]["closed_loop_stable"])
    P0 = P
    P, d_abs, e_spec, d_bins = grid_with_bins(study, P0)
    C = study.controllers().frd(P.omega)
    settings = design_settings(study.config)
    metadata = {"fmu_sha256": study.load("plant")[0]["fmu_sha256"], "frd_source": dc.frd_source}
    solvers = solver_names(study.config)
    filters, selection = {}, {}
    for axis in dc.axes:
        if dc.filters == "auto":
            filters[axis], selection[axis] = _selected_filters(study, axis, P, C, d_abs, e_spec, settings, solvers)
            continue
        f0 = spec_summary["peak_frequency_hz"][axis] if dc.peak_frequency_hz == "auto" else dc.peak_frequency_hz
        filters[axis] = harmonic_filters(float(f0), dc.harmonics, f_max_hz=float(P.freq_hz[-1]),
                                         **_filter_spec_options(dc))
    extra_hz: list[float] = []
    for _ in range(MAX_GRID_REFINEMENTS + 1):
        problem = DesignProblem(P, C, d_abs, filters, settings, metadata=metadata)
        designs = design(problem, tie_break=dc.tie_break, solvers=solvers,
                         nlp_fallback_starts=study.config.solvers.multistart)
        if dc.window_condition:
            _judge_in_window(study, problem, designs)
        dense = _dense_check(study, problem, designs)
        broken = sorted({f for row in (dense or {}).get("axes", {}).values() for f in row["broken_hz"]
                         if P0.freq_hz[0] <= f <= P0.freq_hz[-1]})    # outside the band: the verdict says so
        if not broken or set(broken) <= set(extra_hz):
            break
        # (20) or (21) breaks between the grid's points: the design grid takes those frequencies too
        extra_hz = sorted(set(extra_hz) | set(broken))
        study.log(f"[design] (20)/(21) break at {len(broken)} dense-grid frequencies between the grid's points "
                  f"({broken[0]:.4g}-{broken[-1]:.4g} Hz): designing again with them in the grid")
        P, d_abs, e_spec, d_bins = grid_with_bins(study, P0, extra_hz)
        C = study.controllers().frd(P.omega)
    for axis, table in selection.items():
        designs[axis].window["filter_selection"] = table
    save_design(study.run.path / "design_export", problem, designs, error_spectrum=e_spec, disturbance=d_bins,
                peak_frequency={a: {"freq_hz": filters[a][0].freq_hz, "choice": dc.peak_frequency_hz,
                                    "rule": _frequency_rule(dc)} for a in dc.axes})
    arrays = {}
    for axis, d in designs.items():
        study.log(d.summary())
        arrays.update(alpha_profile(problem.axis(axis), d))
    summary = DesignSummary(axes={a: d.to_dict() for a, d in designs.items()},
                            filters={a: d.chosen["params"] for a, d in designs.items()},
                            sigma=problem.sigma, r_m=problem.r_m, settings=settings.to_dict(),
                            dense_check=dense, grid_refined_hz=extra_hz)
    return summary.to_json(), arrays


def _dense_check(study: Study, problem, designs) -> dict | None:
    """(20), (21) and the margins with the chosen filters from well below the grid to Nyquist
    (:func:`casapeak.dense_check.dense_check`); None without a state space (the FRD is all there is)."""
    from casapeak.dense_check import dense_check, dense_grid_hz
    from casapeak.evaluate import peak_filters_from_params
    from casapeak.loop import LOOP_DELAY_S

    if not study.has_state_space:
        return None
    abcd = study.plant_abcd()
    f_range = dense_grid_hz(float(problem.axis(next(iter(designs))).freq_hz[0]),
                            float(study.config.controllers.sample_rate_hz), abcd["A"])
    filters = peak_filters_from_params({a: d.chosen["params"] for a, d in designs.items()})
    crossover = {a: problem.axis(a).variants[0].crossover_hz for a in designs}
    return dense_check(abcd, study.controllers(), filters, list(designs), problem.sigma, problem.r_m,
                       tuple(problem.settings.band_factors), crossover, f_range, LOOP_DELAY_S)


def _frequency_rule(dc: dict) -> str:
    """How the filter frequencies were chosen, in words (for the design export)."""
    if dc.filters == "auto":
        return ("forward selection over the error spectrum's lines (design.filters = 'auto'): each kept when it "
                "lowers the predicted window error by more than design.filter_threshold_percent")
    if dc.peak_frequency_hz == "auto":
        return ("the error spectrum's largest line in 1-100 Hz, refined by a parabola through the log-magnitudes "
                "of the peak bin and its neighbours")
    return "given in the configuration"


def _filter_spec_options(dc: dict) -> dict:
    """The bounds (23) and start values of every filter, from ``[design]``."""
    return {"rho_min": dc.rho_min, "eta_max": dc.eta_max, "rho_init": dc.rho_start, "eta_init": dc.eta_start,
            "free_freq": dc.free_frequency, "band_percent": float(dc.frequency_band_percent)}


def _selected_filters(study: Study, axis: str, P: FRD, C: FRD, d_abs, e_spec, settings, solvers):
    """``design.filters = "auto"``: the axis's filter frequencies by forward selection
    (:mod:`casapeak.design.filter_selection`), each trial set designed in full and judged by the
    scan window; returns the chosen filters' specs and the selection table."""
    from casapeak.design import DesignProblem, PeakFilterSpec, design
    from casapeak.design.filter_selection import candidate_lines, select_filters
    from casapeak.design.recipe import peak_search_band_hz

    dc = study.config.design
    if not (dc.window_condition and study.has_state_space):
        raise ConfigError("design.filters = 'auto' judges each filter by the scan window's predicted error, which "
                          "needs design.window_condition = true and a state-space model of the plant; use "
                          "design.filters = 'harmonics' here")
    scan_summary = study.load("scan")[0]
    g = study.config.grid
    band = peak_search_band_hz(g.f_min_hz, g.f_max_hz)
    lines = candidate_lines(e_spec, axis, band, expected_hz=scan_summary.get("cogging_frequency_hz"),
                            floor_db=dc.line_floor_db, max_lines=2 * dc.max_filters)
    if not lines:
        raise SpecificationError(f"design.filters = 'auto': axis {axis!r} has no line more than "
                                 f"{dc.line_floor_db:g} dB above its error spectrum's floor in {band} Hz; lower "
                                 "design.line_floor_db or give design.peak_frequency_hz")
    options = _filter_spec_options(dc)

    def design_set(freqs):
        specs = {axis: [PeakFilterSpec(float(f), **options) for f in freqs]}
        problem = DesignProblem(P, C, d_abs, specs, settings, metadata={"frd_source": dc.frd_source})
        designs = design(problem, tie_break=dc.tie_break, solvers=solvers,
                         nlp_fallback_starts=study.config.solvers.multistart)
        _judge_in_window(study, problem, designs)
        return designs[axis], designs[axis].window

    chosen, _, rows = select_filters([x["freq_hz"] for x in lines], design_set,
                                     threshold=dc.filter_threshold_percent / 100.0, max_filters=dc.max_filters)
    if not chosen:      # no set was worth keeping: the largest line alone, judged (and refused) as any other
        chosen = [lines[0]["freq_hz"]]
    table = {"candidates": lines, "rows": rows, "chosen_hz": chosen,
             "threshold_percent": dc.filter_threshold_percent, "max_filters": dc.max_filters}
    return [PeakFilterSpec(float(f), **options) for f in sorted(chosen)], table


def _judge_in_window(study: Study, problem, designs) -> None:
    """Each designed axis's filter judged by the scan window's predicted error, chosen again where
    the window condition binds (:func:`casapeak.design.window_choice.choose_in_window`).

    The window is the evaluation's: the constant-velocity window shortened to whole periods of the
    axis's lowest filter frequency. Without a state space (a measured FRD) there is no loop to
    simulate: the record says so and the design stays the steady-state one.
    """
    from casapeak.design.window import window_loop
    from casapeak.design.window_choice import choose_in_window
    from casapeak.evaluate import whole_periods_window

    dc = study.config.design
    if not study.has_state_space:
        for d in designs.values():
            d.window = {"judged": False, "offered": True, "reason": "no state-space model of the plant (measured "
                        "FRD): the window's error cannot be predicted; the design is judged by eq. (30) alone"}
        return
    scan_summary, scan_arrays = study.load("scan")
    t = scan_arrays["t_s"]
    for axis, d in designs.items():
        ap = problem.axis(axis)
        window = tuple(scan_summary["constant_velocity_window_s"])
        try:
            window = whole_periods_window(window, min(f.freq_hz for f in ap.filters), float(t[1] - t[0]))
        except SpecificationError:      # shorter than a period: eq. (30) refuses it, the time domain need not
            pass
        wl = window_loop(study.plant_abcd(), study.controllers(), axis, t, scan_arrays["error"], window)
        d.window = choose_in_window(ap, d, wl, objective=dc.window_objective, max_ratio=dc.window_max_ratio,
                                    min_improvement=dc.min_improvement_percent / 100.0)
        d.window["judged"] = True
