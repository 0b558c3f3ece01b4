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
verification are the robust filter's on that plant. :func:`robust_problem` is also the fleet's
builder (:mod:`casapeak.fleet.robust`).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casapeak.exceptions import InfeasibleError, ResultsError, RobustInfeasibleError, SpecificationError
from casapeak.frd import FRD

__all__ = ["VARIANTS_FOLDER", "ROBUSTNESS_FILE", "RobustStudyResult", "design_settings", "axis_filters",
           "disturbance_envelope", "named_plant", "robust_problem", "study_design_inputs", "variant_config",
           "stage_robust_design", "stage_robust_filter", "run_robust_study", "check_robust_call",
           "diagnose_infeasible"]

logger = logging.getLogger(__name__)

#: Sub-folder of the results folder holding each further plant's study.
VARIANTS_FOLDER = "variants"
#: The price-of-robustness table, written into the results folder.
ROBUSTNESS_FILE = "robustness.json"


def design_settings(config: dict):
    """:class:`casapeak.design.DesignSettings` from a study config's ``[design]``.

    Parameters
    ----------
    config : dict
        A validated study configuration: its margins (dB, deg), Gershgorin band, alpha bracket,
        tolerance and ``widen_bracket`` are used.
    """
    from casapeak.design import DesignSettings

    dc = config["design"]
    return DesignSettings(gm_db=dc["gain_margin_db"], pm_deg=dc["phase_margin_deg"],
                          band_factors=tuple(dc["gershgorin_band"]), alpha_bounds=(dc["alpha_min"], dc["alpha_max"]),
                          alpha_rtol=dc["tolerance"], widen_bracket=dc["widen_bracket"])


def axis_filters(config: dict, freq_hz: float, f_max_hz: float):
    """The axis's filter specifications (harmonics, bounds, start values) at ``freq_hz`` (Hz).

    Parameters
    ----------
    config : dict
        A study configuration; its ``[design]`` gives ``harmonics``, ``rho_min``, ``eta_max``,
        ``rho_start`` and ``eta_start``.
    freq_hz : float
        The fundamental, Hz.
    f_max_hz : float
        The design grid's highest frequency, Hz.

    Returns
    -------
    list of PeakFilterSpec
        One per harmonic (:func:`casapeak.design.harmonic_filters`).

    Raises
    ------
    SpecificationError
        For a harmonic above ``f_max_hz`` or a bad ``freq_hz`` or ``harmonics``.
    """
    from casapeak.design import harmonic_filters

    dc = config["design"]
    return harmonic_filters(float(freq_hz), dc["harmonics"], f_max_hz=f_max_hz, rho_min=dc["rho_min"],
                            eta_max=dc["eta_max"], rho_init=dc["rho_start"], eta_init=dc["eta_start"])


def disturbance_envelope(inputs: dict[str, dict], axes) -> dict[str, np.ndarray]:
    """``max_v |d_i,v|`` per axis over the plants' design inputs, on their common grid.

    Parameters
    ----------
    inputs : dict of str to dict
        Each plant's design inputs (:func:`study_design_inputs`); their ``d_abs`` ``{axis:
        (n_freq,)}`` is used.
    axes : iterable of str
        The designed axes.

    Returns
    -------
    dict of str to ndarray
        Per axis, the largest ``|d|`` over the plants at each frequency (the axis's units).
    """
    return {a: np.max(np.vstack([inp["d_abs"][a] for inp in inputs.values()]), axis=0) for a in axes}


def named_plant(P: FRD, name: str) -> FRD:
    """``P`` with ``name`` as its variant name (the design's rows and messages name it).

    Parameters
    ----------
    P : FRD
        A plant FRD.
    name : str
        Its variant (plant) name, stored as ``metadata["variant"]``.
    """
    return FRD(P.omega, P.response, P.inputs, P.outputs, {**(P.metadata or {}), "variant": name})


def _peak_frequencies(inputs: dict[str, dict], axes, peak) -> dict[str, float]:
    if peak != "auto":
        return {a: float(peak) for a in axes}
    return {a: float(np.median([inp["peak_frequency_hz"][a] for inp in inputs.values()])) for a in axes}


def robust_problem(inputs: dict[str, dict], config: dict, peak_frequency_hz="auto", d_abs=None,
                   metadata: dict | None = None):
    """The design problem on every plant of ``inputs`` at once.

    Parameters
    ----------
    inputs : dict name -> design inputs
        ``plant`` (FRD the design uses), ``controllers`` (FRD on its grid), ``d_abs`` ``{axis:
        (n_freq,)}``, ``peak_frequency_hz`` ``{axis: Hz}``, ``fmu_sha256`` of each plant (same
        grid, same axes): :func:`study_design_inputs` or :func:`casapeak.fleet.tasks.design_inputs`.
    config : dict
        The base study config (design settings, axes, harmonics).
    peak_frequency_hz : 'auto' or float
        Filter frequency, Hz: 'auto' takes the median of the plants' error-spectrum peaks.
    d_abs : dict axis -> ndarray, optional
        Disturbance magnitude; default :func:`disturbance_envelope` of ``inputs``.
    metadata : dict, optional
        Added to the problem's metadata (which names the plants and their FMU hashes).

    Returns
    -------
    (DesignProblem, dict axis -> float)
        The problem and each axis's filter frequency, Hz.
    """
    from casapeak.design import DesignProblem

    axes = list(config["design"]["axes"])
    names = list(inputs)
    plants = [named_plant(inputs[n]["plant"], n) for n in names]
    f_max_hz = float(plants[0].freq_hz[-1])
    f0 = _peak_frequencies(inputs, axes, peak_frequency_hz)
    filters = {a: axis_filters(config, f0[a], f_max_hz) for a in axes}
    d = d_abs if d_abs is not None else disturbance_envelope(inputs, axes)
    meta = {"plants": names, "fmu_sha256": sorted({inputs[n]["fmu_sha256"] for n in names}), **(metadata or {})}
    problem = DesignProblem(plants, [inputs[n]["controllers"] for n in names], d, filters, design_settings(config),
                            metadata=meta)
    return problem, f0


def study_design_inputs(study) -> dict:
    """What the robust design needs from one plant's study (its stages up to the spectrum).

    Parameters
    ----------
    study : casapeak.pipeline.Study
        A plant's study whose stages up to ``spectrum`` are complete.

    Returns
    -------
    dict
        ``plant`` (the FRD the design uses), ``controllers`` (their FRD on its grid), ``d_abs``
        ``{axis: (n_freq,)}`` (mapped onto the plant's grid), ``peak_frequency_hz`` ``{axis: Hz}``
        and ``fmu_sha256``.
    """
    from casapeak.study.context import grid_with_bins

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
                               "output.folder": str(Path(config["output"]["folder"]) / VARIANTS_FOLDER / plant["name"])})


def _solvers(config: dict) -> tuple[str, ...]:
    return tuple(s for s, on in (("ipopt", config["solvers"]["nlp"]), ("cccp", config["solvers"]["cccp"])) if on)


def _disturbance(config: dict, inputs: dict[str, dict]) -> dict[str, np.ndarray]:
    axes = list(config["design"]["axes"])
    if config["robust"]["disturbance"] == "base":
        base = inputs[config["robust"]["base_name"]]
        return {a: np.asarray(base["d_abs"][a]) for a in axes}
    return disturbance_envelope(inputs, axes)


def diagnose_infeasible(inputs: dict[str, dict], config: dict, problem) -> dict[str, dict]:
    """Which training variants make the common problem infeasible, per axis.

    A dense scan of the filter parameters (:func:`casapeak.design.scan` on the common problem)
    gives each variant's ``alpha_v(q)`` on its own rows (same filter, same disturbance envelope);
    the common ``alpha(q) = min_v alpha_v(q)``. At the point where it is largest, the variants
    with ``alpha_v < alpha_min`` are the culprits; ``alone_feasible`` says whether a variant
    would be feasible by itself.

    Parameters
    ----------
    inputs : dict of str to dict
        Each plant's design inputs by name (:func:`study_design_inputs`, or a fleet's
        :func:`casapeak.fleet.tasks.design_inputs`): ``plant``, ``controllers``, ``d_abs``, ...
    config : dict
        The base study configuration (design settings, axes, solvers).
    problem : DesignProblem
        The common problem (:func:`robust_problem`), whose disturbance and filters each
        variant's own rows use.

    Returns
    -------
    dict of str to dict
        Per axis: ``culprits``, ``alpha_common_best``, ``params`` (the best common filter),
        ``alpha_at_best`` per variant, ``alone_feasible`` per variant and ``explanation``.

    Raises
    ------
    RobustInfeasibleError
        When no variant is below ``alpha_min`` at the scan's best point (the scan is too coarse
        to name culprits); ``.details`` holds the per-axis findings.
    """
    from casapeak.design import DesignProblem, scan

    names = list(inputs)
    alpha_min = problem.settings.alpha_bounds[0]
    out = {}
    for axis in problem.design_axes:
        common = problem.axis(axis)
        sc = scan(common)
        per = np.vstack([
            DesignProblem([named_plant(inputs[n]["plant"], n)], [inputs[n]["controllers"]],
                          {axis: problem.disturbance_abs[axis]}, {axis: problem.filters[axis]},
                          problem.settings).axis(axis).batch_alpha_star(sc.Q)
            for n in names])
        worst = per.min(axis=0)
        b = int(np.argmax(worst))
        params = common.params_from_q(sc.Q[b])
        culprits = [n for n, a in zip(names, per[:, b]) if a < alpha_min]
        alone = {n: bool(per[i].max() >= alpha_min) for i, n in enumerate(names)}
        at = ", ".join(f"{n}: alpha {per[names.index(n), b]:.4g}" for n in culprits)
        explanation = (f"axis {axis}: at the best common filter (rho={params[0]['rho']:.3g}, "
                       f"f0={params[0]['freq_hz']:.4g} Hz) the largest common alpha is {worst[b]:.4g} "
                       f"< alpha_min {alpha_min:.4g}; held back by {at}")
        lone = [n for n, ok in alone.items() if not ok]
        if lone:
            explanation += f"; infeasible even alone: {lone}"
        out[axis] = {"culprits": culprits, "alpha_common_best": float(worst[b]), "params": params,
                     "alpha_at_best": {n: float(per[i, b]) for i, n in enumerate(names)},
                     "alone_feasible": alone, "explanation": explanation}
    if not any(d["culprits"] for d in out.values()):
        raise RobustInfeasibleError("the common design is infeasible but no variant is below alpha_min at the "
                                    "scan's best point; the scan is too coarse to name culprits", [], out)
    return out


def stage_robust_design(study, studies: dict) -> tuple[dict, dict]:
    """The ``design`` stage of a robust study: one problem on every plant, both solvers, cross-checked.

    ``studies`` maps each plant's name to its :class:`casapeak.pipeline.Study` (the [plant] first),
    whose stages up to the spectrum are complete. Raises InfeasibleError naming the plants that
    hold the common design back when no filter satisfies (20)-(22) on all of them.

    Parameters
    ----------
    study : casapeak.pipeline.Study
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
    from casapeak.study.context import design_spectra

    config = study.config
    dc = config["design"]
    inputs = {n: study_design_inputs(s) for n, s in studies.items()}
    d_abs = _disturbance(config, inputs)
    problem, f0 = robust_problem(inputs, config, dc["peak_frequency_hz"], d_abs=d_abs,
                                 metadata={"frd_source": dc["frd_source"],
                                           "disturbance": config["robust"]["disturbance"]})
    try:
        designs = design(problem, tie_break=dc["tie_break"], solvers=_solvers(config))
    except InfeasibleError as err:
        try:
            diagnosis = "; ".join(d["explanation"] for d in diagnose_infeasible(inputs, config, problem).values())
        except InfeasibleError as inner:  # the scan could not name the plants
            diagnosis = str(inner)
        raise InfeasibleError(f"no one filter satisfies (20)-(22) on all {len(inputs)} plants {list(inputs)}: "
                              f"{err}; {diagnosis}") from err
    e_spec, d_bins = design_spectra(study, inputs[config["robust"]["base_name"]]["plant"])
    rule = ("the median over the plants of each error spectrum's largest line in 1-100 Hz"
            if dc["peak_frequency_hz"] == "auto" else "given in the configuration")
    save_design(study.run.path / "design_export", problem, designs, error_spectrum=e_spec, disturbance=d_bins,
                peak_frequency={a: {"freq_hz": f0[a], "choice": dc["peak_frequency_hz"], "rule": rule}
                                for a in dc["axes"]})
    arrays = {}
    for axis, d in designs.items():
        study.log(d.summary())
        arrays.update(alpha_profile(problem.axis(axis), d))
        for name, inp in inputs.items():   # each plant's own |d| on the design grid (its eq. 15)
            arrays[f"{axis}_own_d_abs_{list(inputs).index(name)}"] = np.asarray(inp["d_abs"][axis])
    filters = {a: d.chosen["params"] for a, d in designs.items()}
    robust = {"plants": list(inputs), "base": config["robust"]["base_name"],
              "disturbance": config["robust"]["disturbance"], "peak_frequency_hz": f0,
              "alpha": {a: float(d.chosen["alpha"]) for a, d in designs.items()},
              "per_plant": _price_of_robustness(config, inputs, filters, designs, f0)}
    summary = {"axes": {a: d.to_dict() for a, d in designs.items()}, "filters": filters,
               "sigma": problem.sigma, "r_m": problem.r_m, "settings": problem.settings.to_dict(), "robust": robust}
    return summary, arrays


def _price_of_robustness(config: dict, inputs: dict, filters: dict, designs: dict, f0: dict) -> dict:
    """Per plant and axis: the alpha the robust filter certifies on that plant with its own ``|d|``,
    and (``robust.own_designs``) the plant's own design at the same filter frequency."""
    from casapeak.design import DesignProblem, design

    settings = design_settings(config)
    out = {}
    for name, inp in inputs.items():
        row = {}
        for axis in config["design"]["axes"]:
            specs = axis_filters(config, f0[axis], float(inp["plant"].freq_hz[-1]))
            problem = DesignProblem(named_plant(inp["plant"], name), inp["controllers"], {axis: inp["d_abs"][axis]},
                                    {axis: specs}, settings)
            ap = problem.axis(axis)
            a_star, stable = ap.alpha_star(ap.q_from_params(filters[axis]))
            entry = {"robust_alpha": float(designs[axis].chosen["alpha"]),
                     "robust_filter_alpha_own_d": float(a_star) if stable else 0.0}
            if config["robust"]["own_designs"]:
                try:
                    own = design(problem, tie_break=config["design"]["tie_break"], solvers=_solvers(config))[axis]
                    entry["own_alpha"] = float(own.chosen["alpha"])
                    entry["own_filters"] = own.chosen["params"]
                    entry["price_of_robustness"] = entry["robust_alpha"] / entry["own_alpha"]
                except InfeasibleError as err:
                    entry["own_alpha"], entry["own_error"] = None, str(err)
            row[axis] = entry
        out[name] = row
    return out


def stage_robust_filter(study, main) -> tuple[dict, dict]:
    """The ``design`` stage of a further plant's study: the robust design's filters (from ``main``).

    Parameters
    ----------
    study : casapeak.pipeline.Study
        The further plant's study (its stage gets no arrays of its own).
    main : casapeak.pipeline.Study
        The [plant]'s study, whose ``design`` stage is complete.

    Returns
    -------
    summary, arrays : dict
        The filters, the robust alpha per axis, the plants and the source; no arrays.
    """
    summary, _ = main.load("design")
    return {"source": f"robust design of {main.run.path}", "filters": summary["filters"],
            "robust_alpha": summary["robust"]["alpha"], "plants": summary["robust"]["plants"]}, {}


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


def _robustness_table(studies: dict, summaries: dict) -> dict:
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


def run_robust_study(config: dict, overwrite: bool = False, report: bool = True,
                     log: Callable[[str], None] | None = None) -> RobustStudyResult:
    """Run (or resume) a study with ``robust.plants``: see the module docstring.

    Parameters
    ----------
    config : dict
        A validated study configuration with ``robust.plants``.
    overwrite : bool, optional
        Replace results folders written for a different configuration.
    report : bool, optional
        Write the report (format ``output.report``) at the end.
    log : callable, optional
        Called with each progress line (a further plant's lines prefixed with its name); default:
        the ``casapeak.pipeline`` logger at INFO.

    Returns
    -------
    RobustStudyResult

    Raises
    ------
    InfeasibleError
        When no filter satisfies (20)-(22) on every plant (naming the plants that hold it back).
    ResultsError
        When a results folder cannot be used, or a resumed plant's study holds other filters
        than the robust design's.
    """
    from casapeak.atomic import atomic_write_text
    from casapeak.config import robust_plant_configs
    from casapeak.pipeline import STAGES, Study, write_report
    from casapeak.results import RunFolder, dumps_json

    from casapeak.config import as_study_config

    config = as_study_config(config)  # a dict is validated here
    if log is None:
        log = logging.getLogger("casapeak.pipeline").info
    base_name = config["robust"]["base_name"]
    progress = bool(config["output"]["progress"]) and sys.stderr.isatty()
    studies: dict = {}
    runs = [RunFolder(config["output"]["folder"], config, overwrite=overwrite, lock=True)]
    try:
        main = Study(config, runs[0], progress=progress, log=log,
                     overrides={"design": lambda s: stage_robust_design(s, studies)})
        studies[base_name] = main
        for plant in robust_plant_configs(config):
            vc = variant_config(config, plant)
            runs.append(RunFolder(vc["output"]["folder"], vc, overwrite=overwrite, lock=True))
            studies[plant["name"]] = Study(vc, runs[-1], progress=progress,
                                           log=lambda text, n=plant["name"]: log(f"({n}) {text}"),
                                           overrides={"design": lambda s: stage_robust_filter(s, main)})
        summaries: dict[str, dict] = {n: {} for n in studies}
        for stage in STAGES:  # stage by stage over the plants: the design needs every spectrum
            for name, s in studies.items():
                summaries[name][stage] = s.stage(stage, lambda s=s, stage=stage: s.stage_function(stage)(s))
            if stage == "design":
                _check_copies(main, studies)
        robustness = _robustness_table(studies, summaries)
        atomic_write_text(runs[0].path / ROBUSTNESS_FILE, dumps_json(robustness))
        reports = []
        if report:
            t0 = time.perf_counter()
            reports = write_report(runs[0].path, fmt=config["output"]["report"])
            log(f"[report] done in {time.perf_counter() - t0:.2f} s: " + ", ".join(str(p) for p in reports))
        for r in runs:
            r.mark_complete()  # only once the report exists
    except BaseException as err:
        for r in runs:
            r.mark_failed(err)
        raise
    finally:
        for r in runs:
            r.close()
    return RobustStudyResult(runs[0].path, summaries, robustness, reports)


def _check_copies(main, studies: dict) -> None:
    """A further plant's kept design stage must hold the robust design's filters (a resumed run)."""
    filters = main.load("design")[0]["filters"]
    stale = [n for n, s in studies.items() if s is not main and s.load("design")[0]["filters"] != filters]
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
