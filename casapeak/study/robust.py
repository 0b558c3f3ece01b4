"""One peak filter per designed axis for several plants of one study (``[robust] plants``).

::

    [plant] + robust.plants --(each: plant, controllers, scan, identification, spectrum)-->
        robust design (one problem on every plant: IPOPT + CCCP, cross-checked) -->
        (each: evaluation, verification with the robust filter) --> robustness.json, report

:class:`casapeak.design.DesignProblem` takes several plants: every constraint row of (24), (26)
and (28) is written once per plant, each with its own ``G = P_ii C_i`` and Gershgorin index
``lambda``, so the filter satisfies (20)-(22) on every plant at once. ``|d_i|`` of (22) is one per
axis: ``robust.disturbance = 'envelope'`` takes ``max_v |d_i,v|(w)`` over the plants' own error
spectra (eq. 15 each), ``'base'`` the [plant]'s. With the envelope each plant's own problem
(its own ``|d|``, the same filter frequency) contains the robust one, so the robust alpha is at
most each plant's own: their ratio is the price of robustness, reported per plant.

The [plant]'s stages are the results folder's own (its report is the study's); every other plant
has a study folder ``variants/NAME`` (its config is the [plant]'s with that FMU and parameters),
resumable like the main one. Its ``design`` stage holds the robust filter, so its evaluation and
verification are the robust filter's on that plant. The multi-plant problem itself is
:mod:`casapeak.design.robust`'s, shared with the fleet (:mod:`casapeak.fleet.robust`); the
studies are run stage by stage over the plants by :func:`casapeak.study.runner.run_robust_study`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from casapeak.exceptions import InfeasibleError, ResultsError, SpecificationError
from casapeak.study.context import design_spectra, grid_with_bins
from casapeak.study.summaries import RobustDesignSummary, RobustFilterSummary, design_summary_from_json

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["VARIANTS_FOLDER", "ROBUSTNESS_FILE", "RobustStudyResult", "study_design_inputs", "variant_config",
           "stage_robust_design", "stage_robust_filter", "robustness_table", "check_copies", "check_robust_call"]

#: Sub-folder of the results folder holding each further plant's study.
VARIANTS_FOLDER = "variants"
#: The price-of-robustness table, written into the results folder.
ROBUSTNESS_FILE = "robustness.json"


def study_design_inputs(study: Study) -> dict:
    """What the robust design needs from one plant's study (its stages up to the spectrum).

    Parameters
    ----------
    study : casapeak.study.study.Study
        A plant's study whose stages up to ``spectrum`` are complete.

    Returns
    -------
    dict
        ``plant`` (the FRD the design uses), ``controllers`` (their FRD on its grid), ``d_abs``
        ``{axis: (n_freq,)}`` (mapped onto the plant's grid), ``peak_frequency_hz`` ``{axis: Hz}``
        and ``fmu_sha256``.
    """
    # the single-plant design's grid: the config's points and the error spectrum's FFT bins
    P, d_abs, _, _ = grid_with_bins(study, study.design_plant_frd())
    C = study.controllers().frd(P.omega)
    spec_summary, _ = study.load("spectrum")
    return {"plant": P, "controllers": C, "d_abs": {a: d_abs[i] for i, a in enumerate(P.outputs)},
            "peak_frequency_hz": dict(spec_summary["peak_frequency_hz"]),
            "fmu_sha256": study.load("plant")[0]["fmu_sha256"]}


def variant_config(config: dict, plant: dict) -> dict:
    """The study config of one further plant: the [plant]'s with its FMU, parameters and folder.

    ``plant`` is an entry of :func:`casapeak.config.robust_plant_configs` (parameters already over
    ``plant.parameters``); the result has no ``robust.plants`` (it is a single-plant study).

    Parameters
    ----------
    config : dict
        The robust study's configuration (not changed).
    plant : dict
        ``{name, fmu, parameters}`` of the further plant.

    Returns
    -------
    dict
        A copy of ``config`` with that FMU and those parameters, ``[robust]`` at its defaults and
        the results folder ``<output.folder>/variants/<name>``.
    """
    from casapeak.config import default_config

    return config.with_values({"plant.fmu": plant["fmu"], "plant.parameters": dict(plant["parameters"]),
                               "robust": default_config()["robust"],
                               "output.folder": str(Path(config.output.folder) / VARIANTS_FOLDER / plant["name"])})


def _disturbance(config: dict, inputs: dict[str, dict]) -> dict[str, np.ndarray]:
    axes = list(config.design.axes)
    if config.robust.disturbance == "base":
        base = inputs[config.robust.base_name]
        return {a: np.asarray(base["d_abs"][a]) for a in axes}
    from casapeak.design.robust import disturbance_envelope

    return disturbance_envelope(inputs, axes)


def stage_robust_design(study: Study, studies: dict) -> tuple[dict, dict]:
    """The ``design`` stage of a robust study: one problem on every plant, both solvers, cross-checked.

    ``studies`` maps each plant's name to its :class:`casapeak.study.study.Study` (the [plant] first),
    whose stages up to the spectrum are complete. Raises InfeasibleError naming the plants that
    hold the common design back when no filter satisfies (20)-(22) on all of them.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The [plant]'s study, whose results folder receives the design export.
    studies : dict of str to Study
        Every plant's study by name, the [plant]'s first.

    Returns
    -------
    summary, arrays : dict
        The stage summary (per-axis designs, filters, sigma, r_m, settings and the ``robust``
        record with the price of robustness per plant) and its arrays (alpha profiles).
    """
    from casapeak.design import alpha_profile, design, save_design
    from casapeak.design.robust import diagnose_infeasible, price_of_robustness, robust_problem, solver_names

    config = study.config
    dc = config.design
    inputs = {n: study_design_inputs(s) for n, s in studies.items()}
    d_abs = _disturbance(config, inputs)
    problem, f0 = robust_problem(inputs, config, dc.peak_frequency_hz, d_abs=d_abs,
                                 metadata={"frd_source": dc.frd_source,
                                           "disturbance": config.robust.disturbance})
    try:
        designs = design(problem, tie_break=dc.tie_break, solvers=solver_names(config),
                         nlp_fallback_starts=config.solvers.multistart)
    except InfeasibleError as err:
        try:
            diagnosis = "; ".join(d["explanation"] for d in diagnose_infeasible(inputs, config, problem).values())
        except InfeasibleError as inner:  # the scan could not name the plants
            diagnosis = str(inner)
        raise InfeasibleError(f"no one filter satisfies (20)-(22) on all {len(inputs)} plants {list(inputs)}: "
                              f"{err}; {diagnosis}") from err
    e_spec, d_bins = design_spectra(study, inputs[config.robust.base_name]["plant"])
    rule = ("the median over the plants of each error spectrum's largest line in 1-100 Hz"
            if dc.peak_frequency_hz == "auto" else "given in the configuration")
    save_design(study.run.path / "design_export", problem, designs, error_spectrum=e_spec, disturbance=d_bins,
                peak_frequency={a: {"freq_hz": f0[a], "choice": dc.peak_frequency_hz, "rule": rule}
                                for a in dc.axes})
    arrays = {}
    for axis, d in designs.items():
        study.log(d.summary())
        arrays.update(alpha_profile(problem.axis(axis), d))
        for name, inp in inputs.items():   # each plant's own |d| on the design grid (its eq. 15)
            arrays[f"{axis}_own_d_abs_{list(inputs).index(name)}"] = np.asarray(inp["d_abs"][axis])
    filters = {a: d.chosen["params"] for a, d in designs.items()}
    robust = {"plants": list(inputs), "base": config.robust.base_name,
              "disturbance": config.robust.disturbance, "peak_frequency_hz": f0,
              "alpha": {a: float(d.chosen["alpha"]) for a, d in designs.items()},
              "per_plant": price_of_robustness(config, inputs, filters, designs, f0)}
    summary = RobustDesignSummary(axes={a: d.to_dict() for a, d in designs.items()}, filters=filters,
                                  sigma=problem.sigma, r_m=problem.r_m, settings=problem.settings.to_dict(), robust=robust)
    return summary.to_json(), arrays


def stage_robust_filter(study: Study, main: Study) -> tuple[dict, dict]:
    """The ``design`` stage of a further plant's study: the robust design's filters (from ``main``).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The further plant's study (its stage gets no arrays of its own).
    main : casapeak.study.study.Study
        The [plant]'s study, whose ``design`` stage is complete.

    Returns
    -------
    summary, arrays : dict
        The filters, the robust alpha per axis, the plants and the source; no arrays.
    """
    design = RobustDesignSummary.from_json(main.load("design")[0])
    return RobustFilterSummary(source=f"robust design of {main.run.path}", filters=design.filters,
                               robust_alpha=design.robust["alpha"], plants=design.robust["plants"]).to_json(), {}


@dataclass
class RobustStudyResult:
    """A robust study's folder, each plant's stage summaries and the price-of-robustness table.

    Attributes
    ----------
    folder : Path
        The [plant]'s results folder (further plants in ``variants/NAME`` below it).
    summaries : dict of str to dict of str to dict
        Plant name -> stage name -> that stage's summary.
    robustness : dict
        The table written to ``robustness.json``: alpha and filters per axis, per-plant rows.
    reports : list of Path
        The report files written (empty without a report).
    """

    folder: Path
    summaries: dict[str, dict[str, dict]]
    robustness: dict
    reports: list[Path] = field(default_factory=list)

    def summary_text(self) -> str:
        """The robust alpha and filters per axis and each plant's row, as printed by the CLI."""
        lines = [f"robust results: {self.folder} (plants {list(self.summaries)})"]
        for axis, alpha in self.robustness["alpha"].items():
            filt = "; ".join(f"f0={p['freq_hz']:.4g} Hz rho={p['rho']:.4g} eta={p['eta']:.3g}"
                             for p in self.robustness["filters"][axis])
            lines.append(f"  {axis} robust alpha={alpha:.6g} {filt}")
            for name, row in self.robustness["plants"].items():
                r = row["axes"][axis]
                own = "" if r.get("own_alpha") is None else (f" own alpha={r['own_alpha']:.6g} "
                                                             f"(price {r['price_of_robustness']:.3f})")
                change = row.get("steady_state_change_percent", {}).get(axis)
                lines.append(f"    {name:12s}{own} robust filter on own |d|: alpha={r['robust_filter_alpha_own_d']:.6g}"
                             + ("" if change is None else f", p2p change (eq. 30) {change:+.1f} %"))
        from casapeak.verdict import verdict_line

        for name, stages in self.summaries.items():
            if stages.get("verdict"):
                lines.append(f"  ({name}) " + verdict_line(stages["verdict"]))
        lines += [f"report: {p}" for p in self.reports]
        return "\n".join(lines)

    @property
    def succeeded(self) -> bool:
        """Every plant's verdict is ``improved`` (the robust filter lowers each one's scanned axis)."""
        from casapeak.verdict import SUCCESS

        return all((stages.get("verdict") or {}).get("status") == SUCCESS for stages in self.summaries.values())


def robustness_table(studies: dict, summaries: dict) -> dict:
    """The price-of-robustness table of ``robustness.json``: the robust alpha, filters, disturbance and
    peak frequency per axis, and per plant its folder, FMU, parameters, alphas and changes.

    Parameters
    ----------
    studies : dict of str to Study
        Every plant's study by name, the [plant]'s first.
    summaries : dict of str to dict
        Plant name -> stage name -> that stage's summary (the design, evaluation and verification).
    """
    design = summaries[next(iter(studies))]["design"]
    plants = {}
    for name, s in studies.items():
        ev = summaries[name].get("evaluation", {})
        ver = summaries[name].get("verification", {})
        plants[name] = {"folder": str(s.run.path), "fmu": str(s.fmu_path), "parameters": s.parameters,
                        "axes": design["robust"]["per_plant"][name],
                        "steady_state_change_percent": (ev.get("steady_state") or {}).get("change_percent"),
                        "verification": {k: ver.get(k) for k in ("change_percent", "source", "note") if k in ver}}
    return {"plant_order": list(studies), "alpha": design["robust"]["alpha"], "filters": design["filters"],
            "disturbance": design["robust"]["disturbance"], "peak_frequency_hz": design["robust"]["peak_frequency_hz"],
            "plants": plants}


def check_copies(main: Study, studies: dict) -> None:
    """A further plant's kept design stage must hold the robust design's filters (a resumed run);
    ResultsError naming the plants whose stage holds others.

    Parameters
    ----------
    main : Study
        The [plant]'s study, its design stage complete.
    studies : dict of str to Study
        Every plant's study by name (``main`` among them).
    """
    filters = RobustDesignSummary.from_json(main.load("design")[0]).filters
    stale = [n for n, s in studies.items()
             if s is not main and design_summary_from_json(s.load("design")[0]).filters != filters]
    if stale:
        raise ResultsError(f"the studies of {stale} were evaluated with other filters than the robust design's "
                           f"in {main.run.path}; re-run with --overwrite")


def check_robust_call(recipe, overrides) -> None:
    """A robust study builds its plants from the config; recipes and stage overrides are single-plant.

    Parameters
    ----------
    recipe : object or None
        The plant recipe passed to the study.
    overrides : dict or None
        Stage overrides passed to the study.

    Raises
    ------
    SpecificationError
        If either is given.
    """
    if recipe is not None or overrides:
        raise SpecificationError("robust.plants: a robust study takes no recipe or stage overrides (each plant's "
                                 "study is built from the configuration)")
