"""The design study end to end, as resumable stages of a results folder.

::

    plant --> controllers --> scan --> identification --> spectrum --> design --> evaluation --> verification
          --> report

Each stage reads what it needs from the stages before it *through the results folder*
(:class:`casapeak.results.RunFolder`), so a run that is interrupted or fails keeps every
completed stage, and a re-run with the same configuration starts where it stopped. Objects that
are cheap and deterministic to rebuild (the FMU handle, the controllers) are rebuilt from the
configuration; everything measured or optimised is stored.
"""

from __future__ import annotations

import functools
import importlib
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.strict_json import to_jsonable
from casapeak.exceptions import ConfigError, InstabilityError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.plant_recipe import PlantRecipe, recipe_from_config
from casapeak.results import RunFolder, read_manifest
from casapeak.study.context import fmu_work, grid_with_bins, scan_call, scan_setup
from casapeak.verification import stage_verification

__all__ = ["STAGES", "STAGE_FUNCTIONS", "Study", "StudyResult", "run_study", "write_report", "fmu_work", "scan_call",
           "scan_setup", "import_in_background", "draw_plant_figure_in_background", "check_precondition"]

logger = logging.getLogger(__name__)

#: Third-party modules the later stages need, imported in a background thread while the plant
#: stage and the FMU stages run: then the main process only waits for the FMU worker, and these
#: imports cost 1-1.5 s of the main job (``python -X importtime -m casapeak.cli design
#: studies/paper.toml`` at load 2: scipy.signal 0.66 s, cvxpy 0.23 s, matplotlib's figure and Agg
#: 0.37 s). Only modules that never import casapeak, so that the thread and the stages cannot wait
#: on each other's import locks.
SIGNAL_MODULES = ("scipy.signal",)                   # controllers, scan, spectrum, evaluation
DESIGN_MODULES = ("casadi", "cvxpy", "clarabel", "scipy.optimize")
REPORT_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.collections",
                  "matplotlib.patches")


def _later_stage_modules(stages, report: bool) -> tuple[str, ...]:
    """The modules of :data:`SIGNAL_MODULES`, :data:`DESIGN_MODULES` and :data:`REPORT_MODULES` that
    the stages to run (and the report) will import."""
    return (SIGNAL_MODULES * any(s != "plant" for s in stages) + DESIGN_MODULES * ("design" in stages)
            + REPORT_MODULES * bool(report))


#: Times the design grid takes the dense check's broken frequencies and the design runs again.
MAX_GRID_REFINEMENTS = 2

STAGES = ("plant", "controllers", "scan", "identification", "spectrum", "design", "evaluation", "verification",
          "verdict")


def _frd_arrays(prefix: str, frd: FRD) -> dict[str, np.ndarray]:
    return {f"{prefix}_omega": frd.omega, f"{prefix}_re": frd.response.real, f"{prefix}_im": frd.response.imag,
            f"{prefix}_inputs": np.array(frd.inputs), f"{prefix}_outputs": np.array(frd.outputs)}


def _frd_from(arrays: dict, prefix: str, metadata=None) -> FRD:
    return FRD(arrays[f"{prefix}_omega"], arrays[f"{prefix}_re"] + 1j * arrays[f"{prefix}_im"],
               [str(s) for s in arrays[f"{prefix}_inputs"]], [str(s) for s in arrays[f"{prefix}_outputs"]],
               metadata)


@dataclass
class Study:
    """A design study in progress: its configuration, its folder, and the objects rebuilt from them.

    Extension points (instead of subclassing): ``recipe`` (:class:`casapeak.plant_recipe.PlantRecipe`:
    names, scan set-up, disturbance, controller factory; default from the configuration) and
    ``overrides`` (stage name -> function(study) -> (summary, arrays), replacing that stage).

    Attributes
    ----------
    config : dict
        The validated configuration (:func:`casapeak.config.load_config`).
    run : casapeak.results.RunFolder
        The results folder the stages read from and write to.
    progress : bool
        Draw the scan's and the identification's progress bars (a terminal only).
    log : callable(str)
        Receives the progress lines (default: the ``casapeak.pipeline`` logger at INFO).
    timings_s : dict
        Free for callers' own timings, s (the stages record theirs in their summaries).
    recipe : casapeak.plant_recipe.PlantRecipe, optional
        The plant's names, scan set-up, disturbance and controller factory.
    overrides : dict
        Stage name -> function(study) -> (summary, arrays), used instead of
        :data:`STAGE_FUNCTIONS`' entry.
    tuning_details : dict, optional
        What the controller factory reported about its tuning (the "auto" preset's numbers).
    """

    config: dict
    run: RunFolder
    progress: bool = True
    log: Callable[[str], None] = logger.info
    timings_s: dict = field(default_factory=dict)
    recipe: PlantRecipe | None = None
    overrides: dict[str, Callable] = field(default_factory=dict)

    _loaded: dict = field(default_factory=dict, repr=False, init=False)
    _fmu_model: Any = field(default=None, repr=False, init=False)
    _controllers: Any = field(default=None, repr=False, init=False)
    tuning_details: dict | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.recipe is None:
            self.recipe = recipe_from_config(self.config)
        unknown = sorted(set(self.overrides) - set(STAGES))
        if unknown:
            raise SpecificationError(f"stage overrides for unknown stages {unknown}; the stages are {list(STAGES)}")

    def fmu_model(self):
        """The study's FMU, loaded once for all its FMU stages (one worker when ``plant.isolated``).

        The worker's start (an interpreter, numpy, fmpy, the sandbox) is paid once per study, not
        once per stage; :meth:`close` ends it. A worker that crashed is restarted by its session.
        The worker reads a private copy of the FMU made as it starts; its SHA-256 must be the one
        the results folder's manifest recorded (FMUArchiveError otherwise), so that every stage
        of a run, a resumed one too, works on the same file.
        """
        from casapeak.fmu import load_fmu

        cfg = self.config["plant"]
        if self._fmu_model is None:
            model = load_fmu(self.fmu_path, isolated=cfg["isolated"], timeout_s=cfg["timeout_s"])
            # the file the run folder was opened for (its manifest's identity), and no other
            expected = (getattr(self.run, "manifest", {}).get("identity") or {}).get("fmu_sha256")
            if expected is not None and model.file_sha256 != expected:
                model.close()
                _same_fmu(self, expected, model.file_sha256)
            self._fmu_model = model
        return self._fmu_model

    def close(self) -> None:
        """End the study's FMU worker (if one runs)."""
        model, self._fmu_model = self._fmu_model, None
        if model is not None:
            model.close()

    def load(self, stage: str) -> tuple[dict, dict]:
        """A completed stage's (summary, arrays), read from the folder once per study.

        Parameters
        ----------
        stage : str
            One of :data:`STAGES`; ResultsError when it is not complete in the folder.
        """
        if stage not in self._loaded:
            self._loaded[stage] = self.run.load_stage(stage)
        return self._loaded[stage]

    def stage_function(self, name: str) -> Callable:
        """The function that computes stage ``name``: the override if one is given, else the
        pipeline's own (:data:`STAGE_FUNCTIONS`).

        Parameters
        ----------
        name : str
            One of :data:`STAGES`.
        """
        return self.overrides.get(name, STAGE_FUNCTIONS[name])

    # --- rebuilt objects -------------------------------------------------------------------------
    @property
    def fmu_path(self) -> Path:
        return Path(self.config["plant"]["fmu"])

    @property
    def parameters(self) -> dict[str, float]:
        return dict(self.config["plant"]["parameters"])

    @property
    def axes(self) -> list[str]:
        return list(self.recipe.outputs)

    @property
    def from_data(self) -> bool:
        """True for a study from measured data (no FMU)."""
        return self.config["plant"]["source"] == "measured"

    @property
    def omega(self) -> np.ndarray:
        """The design grid, rad/s: the config's, or the measured FRD's."""
        if self.from_data:
            return self.load("plant")[1]["P_omega"]
        g = self.config["grid"]
        return paper_grid_rad_s(g["n"], g["f_min_hz"], g["f_max_hz"])

    def controllers(self):
        """The fixed controllers, from the recipe's factory (built once per study)."""
        if self._controllers is None:
            self._controllers = self.recipe.controllers(self)
            got = list(self._controllers.axis_order)
            if got != list(self.recipe.outputs):
                raise SpecificationError(f"the controller factory {self.recipe.controller_label!r} returned "
                                         f"controllers for {got}; expected one per plant output, in the order "
                                         f"{list(self.recipe.outputs)}")
        return self._controllers

    def model_parameters(self) -> dict[str, float]:
        """The FMU's parameter values (start values overridden by the config), for tuning C."""
        summary, _ = self.load("plant")
        return dict(summary["parameter_values"])

    _model_parameters = model_parameters

    @property
    def has_state_space(self) -> bool:
        return "A" in self.load("plant")[1]

    def plant_abcd(self) -> dict[str, Any]:
        summary, arrays = self.load("plant")
        if "A" not in arrays:
            raise SpecificationError(f"{self.fmu_path.name}: the plant stage has no state-space model "
                                     f"({summary['method']}); this step needs one")
        return {"A": arrays["A"], "B": arrays["B"], "C": arrays["C"], "D": arrays["D"],
                "inputs": summary["inputs"], "outputs": summary["outputs"], "states": summary["states"]}

    def tuning_plant_frd(self) -> FRD:
        """The plant FRD the fixed controllers are tuned from: the plant stage's (with the loop delay)."""
        _, arrays = self.load("plant")
        return _frd_from(arrays, "P", {"source": self.load("plant")[0].get("method", "linearised")})

    def design_plant_frd(self) -> FRD:
        """The plant FRD the design uses (linearised or identified, with the loop delay)."""
        _, arrays = self.load("plant")
        if self.config["design"]["frd_source"] == "measured":
            return _frd_from(arrays, "P", {"source": "measured"})
        if self.config["design"]["frd_source"] == "identified":
            _, ident = self.load("identification")
            return _frd_from(ident, "P_grid", {"source": "identified"})
        return _frd_from(arrays, "P", {"source": "linearised"})

    # --- stage machinery -------------------------------------------------------------------------
    def stage(self, name: str, compute: Callable[[], tuple[dict, dict]]) -> dict:
        """Stage ``name``'s summary: kept from the folder when it is complete there, else computed
        and saved (with its wall time, ``wall_time_s``).

        Parameters
        ----------
        name : str
            One of :data:`STAGES`.
        compute : callable() -> (dict, dict)
            Computes the stage's (summary, arrays) when it has to run.
        """
        if self.run.has_stage(name):
            self.log(f"[{name}] done earlier, kept ({self.run.path / (name + '.json')})")
            return self.load(name)[0]
        self.log(f"[{name}] ...")
        t0 = time.perf_counter()
        summary, arrays = compute()
        summary["wall_time_s"] = time.perf_counter() - t0
        self.run.save_stage(name, summary, arrays)
        self.log(f"[{name}] done in {summary['wall_time_s']:.2f} s")
        return summary


def _same_fmu(study: Study, checked: str, loaded: str) -> None:
    """FMUArchiveError where the FMU the stage checked is not the one its worker loaded (the file
    at the study's path was replaced in between): a stage never mixes two files."""
    from casapeak.exceptions import FMUArchiveError

    if checked != loaded:
        raise FMUArchiveError(f"FMU {str(study.fmu_path)!r} changed while the study opened it (SHA-256 {checked[:16]}... "
                              f"checked, {loaded[:16]}... loaded); leave the file alone while a study runs")


# --- stages -------------------------------------------------------------------------------------
def stage_plant(study: Study) -> tuple[dict, dict]:
    """Load the FMU, linearise it at the operating point, evaluate its FRD (with the loop delay).

    A Co-Simulation-only FMU has no equations to linearise: its FRD is identified open loop
    (:func:`plant_from_open_loop`), and the stages that need a state-space model say so.
    """
    from casapeak.fmu import check_archive
    from casapeak.loop import LOOP_DELAY_S

    if study.from_data:
        return plant_from_data(study)
    info = check_archive(study.fmu_path)
    if "ModelExchange" not in info.kinds:
        return plant_from_open_loop(study)
    cfg = study.config
    op = cfg["operating_point"]
    model = study.fmu_model()  # kept for the study's other FMU stages
    _same_fmu(study, info.sha256, model.file_sha256)
    lin = model.linearise(inputs=list(study.recipe.inputs), outputs=list(study.recipe.outputs),
                          parameters=study.parameters, states=op["states"] or None,
                          input_values=op["inputs"] or None)
    parameter_values = {v.name: float(v.start) for v in model.variables(causality="parameter")
                        if isinstance(v.start, (int, float)) and not isinstance(v.start, bool)}
    sha256 = model.file_sha256
    description = {"fmi_version": model.fmi_version, "kinds": sorted(model.kinds),
                   "directional_derivatives": bool(model.provides_directional_derivatives),
                   "protections": model.protections}
    parameter_values.update(study.parameters)
    omega = study.omega
    P = FRD.from_state_space(lin.A, lin.B, lin.C, lin.D, omega, inputs=lin.inputs, outputs=lin.outputs,
                             input_delay_s=LOOP_DELAY_S)
    poles = np.linalg.eigvals(lin.A)
    lam_full = _interaction(P)
    summary = {"fmu": str(study.fmu_path), "fmu_sha256": sha256, **description, "method": lin.method,
               "crosscheck": lin.crosscheck, "inputs": list(lin.inputs), "outputs": list(lin.outputs),
               "states": list(lin.states), "units": declared_units(info, lin.inputs, lin.outputs),
               "parameters_set": study.parameters, "parameter_values": parameter_values,
               "operating_point": op, "loop_delay_s": LOOP_DELAY_S,
               "open_loop_modes_hz": sorted({round(abs(p) / (2 * np.pi), 3) for p in poles if abs(p) > 2 * np.pi * 100}),
               "max_interaction_index": float(np.max(lam_full)),
               "coupling_db": _coupling_table_db(P)}
    arrays = {"A": lin.A, "B": lin.B, "C": lin.C, "D": lin.D, **_frd_arrays("P", P)}
    return summary, arrays


def declared_units(info, inputs, outputs) -> dict[str, dict[str, str | None]]:
    """The units the FMU's model description declares for the plant's inputs and outputs (its own or
    its declared type's), ``{"inputs": {name: unit}, "outputs": {name: unit}}``; None where it declares none."""
    unit_of = {v.name: v.unit for v in info.description.variables}
    return {"inputs": {str(n): unit_of.get(str(n)) for n in inputs},
            "outputs": {str(n): unit_of.get(str(n)) for n in outputs}}


def plant_from_data(study: Study) -> tuple[dict, dict]:
    """The plant FRD from ``plant.frd`` (:func:`casapeak.measured.load_frd`): the design grid is the
    file's, there is no state space and no FMU ("from data")."""
    import hashlib

    from casapeak.loop import LOOP_DELAY_S
    from casapeak.measured import load_frd

    cfg = study.config
    path = Path(cfg["plant"]["frd"])
    P = load_frd(path, inputs=list(study.recipe.inputs), outputs=list(study.recipe.outputs))
    summary = {"fmu": f"from data: {path.name}", "from_data": True, "frd_file": str(path),
               "fmu_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "fmi_version": "from data",
               "kinds": [], "directional_derivatives": False, "method": f"from data (measured FRD {path.name})",
               "state_space": False, "crosscheck": None, "inputs": list(P.inputs), "outputs": list(P.outputs),
               "states": [], "parameters_set": {}, "parameter_values": {}, "operating_point": cfg["operating_point"],
               "loop_delay_s": LOOP_DELAY_S, "loop_delay_note": "as measured (the file's FRD is used as it is)",
               "open_loop_modes_hz": [], "max_interaction_index": float(np.max(_interaction(P))),
               "coupling_db": _coupling_table_db(P)}
    return summary, _frd_arrays("P", P)


def _open_loop_stroke(study: Study) -> dict[str, float]:
    """No stroke limit in the open-loop experiment: scan.stroke bounds the scan (a free mass driven
    open loop drifts, and the drift is part of the measurement); NaN/inf still stop the run."""
    return {a: float("inf") for a in study.recipe.outputs}


def plant_from_open_loop(study: Study) -> tuple[dict, dict]:
    """The plant FRD of an FMU without Model Exchange, by the open-loop multisine of
    :func:`casapeak.scan.open_loop.identify_open_loop` over the design grid's band (no state space)."""
    from casapeak.fmu import check_archive
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.scan.open_loop import identify_open_loop

    cfg = study.config
    info = check_archive(study.fmu_path)
    g = cfg["grid"]
    # measured from a quarter of the grid's lowest frequency: the Nyquist count of the loop's
    # stability needs the loop's low-frequency power law, which the grid's start may not show
    f_lo = g["f_min_hz"] / 4
    res = fmu_work(study, identify_open_loop, study.fmu_path, list(study.recipe.inputs), list(study.recipe.outputs),
                   band_hz=(f_lo, g["f_max_hz"]), resolution_hz=f_lo,
                   transient_periods=max(1, int(np.ceil(cfg["identification"]["open_loop_settle_s"] * f_lo - 1e-9))),
                   periods=max(cfg["identification"]["periods"], 2), rms=cfg["identification"]["open_loop_rms"],
                   seed=cfg["identification"]["seed"], sample_rate_hz=cfg["controllers"]["sample_rate_hz"],
                   parameters=study.parameters, stroke=_open_loop_stroke(study), progress=study.progress)
    measured = res.frd
    inside = (study.omega >= measured.omega[0] * (1 - 1e-12)) & (study.omega <= measured.omega[-1] * (1 + 1e-12))
    if inside.sum() < study.omega.size:
        raise SpecificationError(f"the open-loop identification covers {measured.freq_hz[0]:g}-"
                                 f"{measured.freq_hz[-1]:g} Hz, less than the design grid "
                                 f"{g['f_min_hz']:g}-{g['f_max_hz']:g} Hz")
    P = measured.interpolate(study.omega)
    parameter_values = {v.name: float(v.start) for v in info.description.variables
                        if v.causality == "parameter" and isinstance(v.start, (int, float))
                        and not isinstance(v.start, bool)}
    parameter_values.update(study.parameters)
    summary = {"fmu": str(study.fmu_path), "fmu_sha256": info.sha256, "fmi_version": info.fmi_version,
               "kinds": sorted(info.kinds), "directional_derivatives": False,
               "method": "identified open loop (Co-Simulation only: no equations to linearise)",
               "state_space": False, "crosscheck": None, "inputs": list(study.recipe.inputs),
               "outputs": list(study.recipe.outputs), "states": [],
               "units": declared_units(info, study.recipe.inputs, study.recipe.outputs),
               "parameters_set": study.parameters,
               "parameter_values": parameter_values, "operating_point": cfg["operating_point"],
               "loop_delay_s": LOOP_DELAY_S, "open_loop_identification": res.metadata, "open_loop_modes_hz": [],
               "max_interaction_index": float(np.max(_interaction(P))), "coupling_db": _coupling_table_db(P)}
    arrays = {**_frd_arrays("P", P), **_frd_arrays("P_bins", measured), "P_bins_noise_std": res.noise_std}
    return summary, arrays


def _interaction(P: FRD) -> np.ndarray:
    from casapeak.margins import interaction_index

    return np.asarray(interaction_index(P), dtype=float)


def _coupling_table_db(P: FRD) -> list[list[float]]:
    """max over the grid of 20 log10 |P_ij / P_jj| (the Gershgorin ratios of eq. 10)."""
    diag = P.diagonal_elements()
    ratio = np.abs(P.response) / np.abs(diag)[None, :, :]
    table = 20 * np.log10(ratio.max(axis=2))
    np.fill_diagonal(table, np.nan)
    return table.tolist()


def stage_controllers(study: Study) -> tuple[dict, dict]:
    """Fixed controllers C on the grid, per-axis margins, and the 6x6 closed-loop poles."""
    from casapeak.loop import LOOP_DELAY_S, closed_loop
    from casapeak.margins import loop_margins

    C = study.controllers()
    P = _frd_from(study.load("plant")[1], "P")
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
    if stable is None and study.config["controllers"]["coefficients"] and study.recipe.controller_label != "coefficients":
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
    return summary, _frd_arrays("C", Cf)


def _stability_from_bins(study: Study, C) -> bool | None:
    """Stability of the unfiltered loop by the generalized Nyquist count on the plant stage's
    open-loop bins (they start below the design grid); None where there are none or the count
    is not reliable (the pre-condition then counts on the design grid and says why it cannot)."""
    from casapeak.precondition import nyquist_unstable_poles

    arrays = study.load("plant")[1]
    if "P_bins_omega" not in arrays:
        return None
    bins = _frd_from(arrays, "P_bins")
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

    dc = study.config["design"]
    declared = study.config["controllers"]["closed_loop_stable"]
    if closed_loop_stable is None and declared != "auto":
        closed_loop_stable = bool(declared)
    try:
        report = check_unfiltered_loops(P, C.frd(P.omega), gm_db=dc["gain_margin_db"],
                                        pm_deg=dc["phase_margin_deg"], band_factors=tuple(dc["gershgorin_band"]),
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


def stage_scan(study: Study) -> tuple[dict, dict]:
    """The constant-velocity scan of the nonlinear FMU in closed loop (error records).

    With ``scan.enabled = false`` the records are the recipe's disturbance (and the default sensor
    noise) put through the linearised loop instead (:func:`linear_scan_record`).
    """
    from casapeak.scan import ScanSetpoint, run_scan

    if study.config["scan"]["source"] == "measured":
        return measured_scan_record(study)
    if not study.config["scan"]["enabled"]:
        return linear_scan_record(study)
    setpoint, kwargs = scan_call(study)
    res = fmu_work(study, run_scan, study.fmu_path, study.controllers(), setpoint, **kwargs)
    window = tuple(float(x) for x in res.constant_velocity_window)
    setpoint = ScanSetpoint(**{k: v for k, v in res.metadata["setpoint"].items()
                               if k in ScanSetpoint.__dataclass_fields__})
    summary = {**_scan_summary(study, setpoint), "source": "simulated", "constant_velocity_window_s": window,
               "peak_to_peak": res.peak_to_peak(), "axes": list(res.axes), "metadata": res.metadata}
    arrays = {"t_s": res.t_s, "error": res.error, "reference": res.reference, "position": res.position,
              "command_force": res.command_force}
    return summary, arrays


def _scan_summary(study: Study, setpoint) -> dict:
    """Set-up and expected disturbance frequencies of a scan (the cogging pitch only if the FMU has it)."""
    sc = study.recipe.scan
    pitch = sc.expected_pitch_m(study.model_parameters())
    return {"setpoint": {"velocity_m_s": sc.velocity_m_s, "scan_length_m": sc.scan_length_m, "axis": sc.axis,
                         "start_m": setpoint.start_m, "settle_s": setpoint.settle_s},
            "seed": study.config["scan"]["seed"],
            "cogging_frequency_hz": sc.velocity_m_s / pitch if pitch else None,
            "pitch_parameter": sc.pitch_parameter or None,
            "disturbance": study.recipe.disturbance.to_dict(),
            "expected_disturbance_hz": study.recipe.disturbance.expected_frequencies_hz(sc.velocity_m_s)}


def measured_scan_record(study: Study) -> tuple[dict, dict]:
    """Error records from ``scan.error_records`` (:func:`casapeak.measured.load_error_records`), "from data"."""
    from casapeak.exceptions import MeasuredDataError
    from casapeak.measured import load_error_records

    sc = study.config["scan"]
    rec = load_error_records(sc["error_records"], list(study.recipe.outputs))
    window = tuple(float(v) for v in sc["constant_velocity_window_s"]) or rec.t_window_s
    if window is None:
        raise MeasuredDataError(f"{sc['error_records']}: the file gives no constant-velocity window; set "
                                "scan.constant_velocity_window_s = [start, end] (s)")
    if not (rec.t_s[0] <= window[0] < window[1] <= rec.t_s[-1]):
        raise MeasuredDataError(f"scan.constant_velocity_window_s = {list(window)} must lie inside the records "
                                f"[{rec.t_s[0]:.6g}, {rec.t_s[-1]:.6g}] s of {sc['error_records']}")
    inside = (rec.t_s >= window[0]) & (rec.t_s <= window[1])
    axis = study.recipe.scan.axis
    summary = {"source": f"from data: {Path(sc['error_records']).name}", "from_data": True,
               "error_records": sc["error_records"], "setpoint": {"axis": axis, "from_data": True},
               "seed": None, "cogging_frequency_hz": None, "expected_disturbance_hz": [],
               "constant_velocity_window_s": list(window),
               "peak_to_peak": {a: float(np.ptp(rec.error[i, inside])) for i, a in enumerate(rec.axes)},
               "axes": list(rec.axes), "metadata": {"kind": "measured error records", "file": sc["error_records"],
                                                    "sample_rate_hz": rec.sample_rate_hz}}
    return summary, {"t_s": rec.t_s, "error": rec.error}


def linear_scan_record(study: Study) -> tuple[dict, dict]:
    """Error records without a simulation: ``e = -S (d_y + P d_u)`` of the linearised loop.

    ``P`` is the plant stage's linear model with the loop delay, ``S = (I + P C)^-1``; the
    disturbance is the recipe's, plus white sensor noise of the simulation's default level on
    every output. The record has the scan's time base and window (settle time of the setpoint,
    then the constant-velocity window), so the stages after it run unchanged.
    """
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.scan.disturbance import linear_error_record
    from casapeak.scan.noise import default_sensor_rms, disturbance_stream

    rec, sc = study.recipe, scan_setup(study)
    setpoint = sc.setpoint()
    fs = float(study.config["controllers"]["sample_rate_hz"])
    # the scan's own window: constant velocity for constant_velocity_s, the first settle_s left out
    t0_cv, t1_cv = setpoint.constant_velocity_interval_s
    t = np.arange(int(round((t1_cv - t0_cv) * fs))) / fs
    position = setpoint.start_m + sc.velocity_m_s * t
    abcd = study.plant_abcd()
    C = study.controllers()

    def P_at(w):
        return FRD.from_state_space(abcd["A"], abcd["B"], abcd["C"], abcd["D"], w, inputs=abcd["inputs"],
                                    outputs=abcd["outputs"], input_delay_s=LOOP_DELAY_S).response

    e = linear_error_record(rec.disturbance, P_at, lambda w: C.frd(w).response, rec.inputs, rec.outputs, t,
                            position, sc.velocity_m_s, disturbance_stream(study.config["scan"]["seed"]),
                            noise_std=default_sensor_rms(rec.outputs))
    window = (float(setpoint.settle_s), float(t[-1]) + 0.5 / fs)
    inside = (t >= window[0]) & (t < window[1])
    reference = np.zeros_like(e)
    reference[rec.outputs.index(sc.axis)] = position
    summary = {**_scan_summary(study, setpoint), "source": "linear loop (scan.enabled = false)",
               "constant_velocity_window_s": window,
               "peak_to_peak": {a: float(np.ptp(e[i, inside])) for i, a in enumerate(rec.outputs)},
               "axes": list(rec.outputs), "metadata": {"kind": "disturbance through the linearised loop"}}
    return summary, {"t_s": t, "error": e, "reference": reference}


def stage_identification(study: Study) -> tuple[dict, dict]:
    """Closed-loop multisine identification of the plant FRD, compared with the linearised FRD."""
    from casapeak.scan.identify import identify_frd, sampled_plant_frd

    if not study.config["identification"]["enabled"]:
        if study.config["design"]["frd_source"] == "identified":
            raise ConfigError("design.frd_source = 'identified' needs identification.enabled = true")
        return {"enabled": False}, {}
    idc = study.config["identification"]
    res = fmu_work(study, identify_frd, study.fmu_path, study.controllers(), periods=idc["periods"], seed=idc["seed"],
                   parameters=study.parameters, progress=study.progress,
                   band_hz=(float(study.config["grid"]["f_min_hz"]), float(study.config["grid"]["f_max_hz"])),
                   sample_rate_hz=study.config["controllers"]["sample_rate_hz"], axes=list(study.recipe.outputs),
                   actuators=study.recipe.actuators, stroke=dict(study.recipe.scan.stroke) or None)
    measured = res.frd  # includes the ZOH and the computation delay, like the linearised P with LOOP_DELAY_S
    inside = (study.omega >= measured.omega[0]) & (study.omega <= measured.omega[-1])
    if inside.sum() < 2:
        raise SpecificationError("the identified band does not overlap the design grid")
    P_grid = measured.interpolate(study.omega[inside])
    if study.has_state_space:
        abcd = study.plant_abcd()
        reference = sampled_plant_frd(abcd["A"], abcd["B"], abcd["C"], abcd["D"], measured.omega,
                                      study.config["controllers"]["sample_rate_hz"],
                                      res.metadata.get("delay_samples", 1), inputs=measured.inputs,
                                      outputs=measured.outputs)
        against = "the sampled linear model"
    else:  # against the plant stage's open-loop identification, on the bins both cover
        open_loop = _frd_from(study.load("plant")[1], "P_bins")
        sel = (measured.omega >= open_loop.omega[0]) & (measured.omega <= open_loop.omega[-1])
        measured_common = FRD(measured.omega[sel], measured.response[:, :, sel], measured.inputs, measured.outputs)
        reference = open_loop.interpolate(measured_common.omega)
        measured = measured_common
        against = "the open-loop identification"
    summary = {"enabled": True, "periods": idc["periods"], "seed": idc["seed"], "reference": against,
               "agreement": _agreement(measured, reference, band_hz=(1.0, 300.0)),
               "grid_covered_hz": [float(P_grid.freq_hz[0]), float(P_grid.freq_hz[-1])],
               "metadata": res.metadata}
    arrays = {**_frd_arrays("P_measured", measured), **_frd_arrays("P_grid", P_grid), "noise_std": res.noise_std}
    return summary, arrays


def _agreement(measured: FRD, reference: FRD, band_hz) -> dict:
    """Agreement of the identified FRD with the sampled linear model, per element, in ``band_hz``."""
    from casapeak.scan.identify import compare_frd

    table = compare_frd(measured, reference, band_hz)
    diagonal = {}
    for i, axis in enumerate(measured.outputs):
        e = table[(axis, measured.inputs[i])]
        diagonal[axis] = {"max_magnitude_error_percent": 100 * e["max_mag_error"], "at_hz": e["worst_mag_hz"],
                          "max_phase_error_deg": e["max_phase_error_deg"], "phase_at_hz": e["worst_phase_hz"]}
    elements = {f"{o}/{i}": {k: v for k, v in e.items()} for (o, i), e in table.items()}
    return {"band_hz": list(band_hz), "diagonal": diagonal, "elements": elements}


def stage_spectrum(study: Study) -> tuple[dict, dict]:
    """Error spectra of the constant-velocity window, d = S^-1 e (eq. 15), and the peak frequency."""
    from casapeak.spectrum import disturbance_spectrum, error_spectrum, peak_frequency_hz, psd

    scan_summary, scan_arrays = study.load("scan")
    window = tuple(scan_summary["constant_velocity_window_s"])
    e_spec = error_spectrum(scan_arrays["t_s"], scan_arrays["error"], t_window_s=window, axes=study.axes,
                            window=study.config["design"]["spectrum_window"],
                            detrend=study.config["design"]["spectrum_detrend"])
    P = study.design_plant_frd()
    C = study.controllers().frd(P.omega)
    S = (P @ C).sensitivity()
    d = disturbance_spectrum(e_spec, S, mapping=study.config["design"]["spectrum_mapping"])
    # Peaks are looked for below a fifth of the grid's top (1-100 Hz on the paper's 1-500 Hz grid).
    g = study.config["grid"]
    band = (float(g["f_min_hz"]), float(g["f_max_hz"]) / 5)
    peaks = {a: float(peak_frequency_hz(e_spec, a, band=band)) for a in study.config["design"]["axes"]}
    f_psd, p_psd = psd(scan_arrays["t_s"], scan_arrays["error"], t_window_s=window)
    summary = {"window": e_spec.window, "normalisation": e_spec.normalisation, "detrend": e_spec.detrend,
               "t_window_s": list(e_spec.t_window_s), "mapping": d.mapping, "peak_frequency_hz": peaks,
               "bin_spacing_hz": float(e_spec.freq_hz[1] - e_spec.freq_hz[0])}
    arrays = {"e_freq_hz": e_spec.freq_hz, "e_re": e_spec.value.real, "e_im": e_spec.value.imag,
              "d_abs": d.abs, "d_omega": d.omega_rad_s, "psd_freq_hz": f_psd, "psd": p_psd}
    return summary, arrays


def stage_design(study: Study) -> tuple[dict, dict]:
    """The design problem, solved by IPOPT and by the CCCP, cross-checked."""
    from casapeak.design import DesignProblem, DesignSettings, alpha_profile, design, harmonic_filters, save_design

    dc = study.config["design"]
    spec_summary, spec = study.load("spectrum")
    P = study.design_plant_frd()
    if dc["frd_source"] == "identified":  # the controllers stage checked the plant stage's FRD
        # the loop is the same one (same plant, same controllers): its stability as found there
        check_precondition(study, P, study.controllers(),
                           closed_loop_stable=study.load("controllers")[0]["closed_loop_stable"])
    P0 = P
    P, d_abs, e_spec, d_bins = grid_with_bins(study, P0)
    C = study.controllers().frd(P.omega)
    settings = DesignSettings(gm_db=dc["gain_margin_db"], pm_deg=dc["phase_margin_deg"],
                              band_factors=tuple(dc["gershgorin_band"]),
                              alpha_bounds=(dc["alpha_min"], dc["alpha_max"]), alpha_rtol=dc["tolerance"],
                              widen_bracket=dc["widen_bracket"])
    metadata = {"fmu_sha256": study.load("plant")[0]["fmu_sha256"], "frd_source": dc["frd_source"]}
    solvers = tuple(s for s, on in (("ipopt", study.config["solvers"]["nlp"]), ("cccp", study.config["solvers"]["cccp"]))
                    if on)
    filters, selection = {}, {}
    for axis in dc["axes"]:
        if dc["filters"] == "auto":
            filters[axis], selection[axis] = _selected_filters(study, axis, P, C, d_abs, e_spec, settings, solvers)
            continue
        f0 = spec_summary["peak_frequency_hz"][axis] if dc["peak_frequency_hz"] == "auto" else dc["peak_frequency_hz"]
        filters[axis] = harmonic_filters(float(f0), dc["harmonics"], f_max_hz=float(P.freq_hz[-1]),
                                         **_filter_spec_options(dc))
    extra_hz: list[float] = []
    for _ in range(MAX_GRID_REFINEMENTS + 1):
        problem = DesignProblem(P, C, d_abs, filters, settings, metadata=metadata)
        designs = design(problem, tie_break=dc["tie_break"], solvers=solvers)
        if dc["window_condition"]:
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
                peak_frequency={a: {"freq_hz": filters[a][0].freq_hz, "choice": dc["peak_frequency_hz"],
                                    "rule": _frequency_rule(dc)} for a in dc["axes"]})
    arrays = {}
    for axis, d in designs.items():
        study.log(d.summary())
        arrays.update(alpha_profile(problem.axis(axis), d))
    summary = {"axes": {a: d.to_dict() for a, d in designs.items()},
               "filters": {a: d.chosen["params"] for a, d in designs.items()},
               "sigma": problem.sigma, "r_m": problem.r_m, "settings": settings.to_dict(),
               "dense_check": dense, "grid_refined_hz": extra_hz}
    return summary, arrays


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
                            float(study.config["controllers"]["sample_rate_hz"]), abcd["A"])
    filters = peak_filters_from_params({a: d.chosen["params"] for a, d in designs.items()})
    crossover = {a: problem.axis(a).variants[0].crossover_hz for a in designs}
    return dense_check(abcd, study.controllers(), filters, list(designs), problem.sigma, problem.r_m,
                       tuple(problem.settings.band_factors), crossover, f_range, LOOP_DELAY_S)


def _frequency_rule(dc: dict) -> str:
    """How the filter frequencies were chosen, in words (for the design export)."""
    if dc["filters"] == "auto":
        return ("forward selection over the error spectrum's lines (design.filters = 'auto'): each kept when it "
                "lowers the predicted window error by more than design.filter_threshold_percent")
    if dc["peak_frequency_hz"] == "auto":
        return ("the error spectrum's largest line in 1-100 Hz, refined by a parabola through the log-magnitudes "
                "of the peak bin and its neighbours")
    return "given in the configuration"


def _filter_spec_options(dc: dict) -> dict:
    """The bounds (23) and start values of every filter, from ``[design]``."""
    return {"rho_min": dc["rho_min"], "eta_max": dc["eta_max"], "rho_init": dc["rho_start"], "eta_init": dc["eta_start"],
            "free_freq": dc["free_frequency"], "band_percent": float(dc["frequency_band_percent"])}


def _selected_filters(study: Study, axis: str, P: FRD, C: FRD, d_abs, e_spec, settings, solvers):
    """``design.filters = "auto"``: the axis's filter frequencies by forward selection
    (:mod:`casapeak.design.filter_selection`), each trial set designed in full and judged by the
    scan window; returns the chosen filters' specs and the selection table."""
    from casapeak.design import DesignProblem, PeakFilterSpec, design
    from casapeak.design.filter_selection import candidate_lines, select_filters

    dc = study.config["design"]
    if not (dc["window_condition"] and study.has_state_space):
        raise ConfigError("design.filters = 'auto' judges each filter by the scan window's predicted error, which "
                          "needs design.window_condition = true and a state-space model of the plant; use "
                          "design.filters = 'harmonics' here")
    scan_summary = study.load("scan")[0]
    g = study.config["grid"]
    band = (float(g["f_min_hz"]), float(g["f_max_hz"]) / 5)
    lines = candidate_lines(e_spec, axis, band, expected_hz=scan_summary.get("cogging_frequency_hz"),
                            floor_db=dc["line_floor_db"], max_lines=2 * dc["max_filters"])
    if not lines:
        raise SpecificationError(f"design.filters = 'auto': axis {axis!r} has no line more than "
                                 f"{dc['line_floor_db']:g} dB above its error spectrum's floor in {band} Hz; lower "
                                 "design.line_floor_db or give design.peak_frequency_hz")
    options = _filter_spec_options(dc)

    def design_set(freqs):
        specs = {axis: [PeakFilterSpec(float(f), **options) for f in freqs]}
        problem = DesignProblem(P, C, d_abs, specs, settings, metadata={"frd_source": dc["frd_source"]})
        designs = design(problem, tie_break=dc["tie_break"], solvers=solvers)
        _judge_in_window(study, problem, designs)
        return designs[axis], designs[axis].window

    chosen, _, rows = select_filters([x["freq_hz"] for x in lines], design_set,
                                     threshold=dc["filter_threshold_percent"] / 100.0, max_filters=dc["max_filters"])
    if not chosen:      # no set was worth keeping: the largest line alone, judged (and refused) as any other
        chosen = [lines[0]["freq_hz"]]
    table = {"candidates": lines, "rows": rows, "chosen_hz": chosen,
             "threshold_percent": dc["filter_threshold_percent"], "max_filters": dc["max_filters"]}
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

    dc = study.config["design"]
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
        d.window = choose_in_window(ap, d, wl, objective=dc["window_objective"], max_ratio=dc["window_max_ratio"],
                                    min_improvement=dc["min_improvement_percent"] / 100.0)
        d.window["judged"] = True


def stage_evaluation(study: Study) -> tuple[dict, dict]:
    """Eq. (30) and the time-domain evaluation with the filters in the loop, Table 1, closed-loop poles."""
    from casapeak.evaluate import evaluate_design, evaluate_design_frd, peak_filters_from_params

    design_summary, _ = study.load("design")
    scan_summary, scan_arrays = study.load("scan")
    filters = peak_filters_from_params(design_summary["filters"])
    window = tuple(scan_summary["constant_velocity_window_s"])
    if study.has_state_space:
        ev = evaluate_design(scan_arrays["t_s"], scan_arrays["error"], window, study.plant_abcd(),
                             study.controllers(), filters)
    else:  # eq. (30) on the measured FRD; no time-domain estimate or poles without a state space
        ev = evaluate_design_frd(scan_arrays["t_s"], scan_arrays["error"], window, study.design_plant_frd(),
                                 study.controllers(), filters)
    summary = {"steady_state": _row(ev.steady_state), "time_domain": _row(ev.time_domain) if ev.time_domain else None,
               "closed_loop_stable": ev.closed_loop_stable, "max_real_part_1_s": ev.max_real_part_1_s,
               "least_damped_poles": ev.least_damped_poles, "build_up_time_s": ev.build_up_time_s,
               "text": ev.format()}
    arrays = {"t_window": ev.t_window, "e_window": ev.e_window, "e_steady_state": ev.e_steady_state}
    if ev.e_time_domain is not None:
        arrays["e_time_domain"] = ev.e_time_domain
    return summary, arrays


def stage_verdict(study: Study) -> tuple[dict, dict]:
    """Did the filter lower the error the machine measures? (:func:`casapeak.verdict.judge`)."""
    from casapeak.verdict import judge

    return judge(study.recipe.scan.axis, study.load("design")[0], study.load("evaluation")[0],
                 study.load("verification")[0], study.config["design"]["min_improvement_percent"],
                 bool(study.config["disturbance"].get("placeholder", False))), {}


def _row(row) -> dict:
    return {"label": row.estimate, "without": row.p2p_without, "with": row.p2p_with, "change_percent": row.change_percent}


STAGE_FUNCTIONS = {"plant": stage_plant, "controllers": stage_controllers, "scan": stage_scan,
                   "identification": stage_identification, "spectrum": stage_spectrum, "design": stage_design,
                   "evaluation": stage_evaluation, "verification": stage_verification, "verdict": stage_verdict}


@dataclass
class StudyResult:
    """What :func:`run_study` returns.

    Attributes
    ----------
    folder : Path
        The results folder.
    summaries : dict
        Stage name -> the stage's JSON summary, for the stages run or kept.
    reports : list of Path
        The report files written (none with ``report=False``).
    """

    folder: Path
    summaries: dict[str, dict]
    reports: list[Path]

    def summary_text(self) -> str:
        lines = [f"results: {self.folder} ({read_manifest(self.folder)['status']})"]
        verdict = self.summaries.get("verdict") or {}
        if "status" in verdict:
            from casapeak.verdict import verdict_line

            lines.insert(0, verdict_line(verdict))
        design = self.summaries.get("design", {})
        for axis, d in design.get("axes", {}).items():
            for solver in ("nlp", "cccp"):
                s = d.get(solver)
                if s:
                    filters = "; ".join(f"f0={p['freq_hz']:.4g} Hz rho={p['rho']:.4g} eta={p['eta']:.3g}"
                                        for p in s["params"])
                    lines.append(f"  {axis} {s['solver']:6s} alpha={s['alpha']:.6g} {filters} status={s['status']}")
            ag = d["agreement"]
            lines.append(f"  {axis} agreement: {ag['verdict']}: {ag['explanation']}")   # design.json's words
            w = d.get("window") or {}
            if w.get("judged"):
                lines.append(f"  {axis} scan window: predicted peak-to-peak x {w['ratio']:.4g} with the filter "
                             f"({'the window condition binds' if w['binds'] else 'the window condition is slack'})")
        ev = self.summaries.get("evaluation")
        if ev:
            lines.append(ev["text"])
        lines += [f"report: {p}" for p in self.reports]
        if "status" in verdict:
            lines.append(verdict_line(verdict))   # first and last: the line a reader sees
        return "\n".join(lines)

    @property
    def succeeded(self) -> bool:
        """The verdict is ``improved`` (a study without a verdict stage has not succeeded)."""
        from casapeak.verdict import SUCCESS

        return (self.summaries.get("verdict") or {}).get("status") == SUCCESS


def _in_background(name: str, tasks) -> threading.Thread | None:
    """Run ``tasks`` (``(label, callable)`` pairs) one after the other in a daemon thread and return
    it; None when there is nothing to do. A task
    that fails is only logged: the stage that needs its result does the work itself and raises what
    is wrong."""
    tasks = list(tasks)
    if not tasks:
        return None

    def work():
        for label, task in tasks:
            try:
                task()
            except Exception as err:  # noqa: BLE001 - reported by the stage that needs it
                logger.debug("background %s failed (%s: %s); the stage that needs it does it", label,
                             type(err).__name__, err)

    thread = threading.Thread(target=work, name=name, daemon=True)
    thread.start()
    return thread


def import_in_background(modules) -> threading.Thread | None:
    """Import ``modules`` in a daemon thread; return it (None when there are none).

    The thread only fills ``sys.modules`` earlier: a module that fails to import here is left for
    the stage that needs it, which then raises the error itself.

    Parameters
    ----------
    modules : sequence of str
        Module names, imported in this order.
    """
    return _in_background("casapeak-imports", ((f"import of {name}", functools.partial(importlib.import_module, name))
                                               for name in modules))


def draw_plant_figure_in_background(folder: Path) -> threading.Thread | None:
    """Draw the report's plant figure (:func:`casapeak.report.study_figures.draw_plant_figure`) in a
    daemon thread, while the FMU worker runs the scan and the identification and this process only
    waits; return the thread.

    The report module is imported here, in the calling thread, so that the thread imports nothing of
    casapeak while a stage may (no two threads waiting on each other's import locks). A failure is
    only logged: the report draws the figure itself then, and raises what is wrong.

    Parameters
    ----------
    folder : Path
        The results folder, its plant stage complete.
    """
    from casapeak.report.study_figures import draw_plant_figure

    return _in_background("casapeak-plant-figure",
                          [("drawing of the plant figure", functools.partial(draw_plant_figure, folder))])


def run_study(config: dict, overwrite: bool = False, report: bool = True, stages=STAGES,
              log: Callable[[str], None] | None = None, recipe: PlantRecipe | None = None,
              overrides: dict[str, Callable] | None = None) -> StudyResult:
    """Run (or resume) a design study described by a validated configuration.

    Parameters
    ----------
    config : dict
        A configuration as :func:`casapeak.config.load_config` returns it; ``output.folder`` is
        the results folder.
    overwrite : bool
        Start again in a folder that holds another study's results (else ResultsFolderError).
    report : bool
        Write the report (``output.report``: html, markdown or both) after the stages.
    stages : sequence of str
        The stages to run, in :data:`STAGES` order (the run is complete only with all of them).
    log : callable(str), optional
        Receives each progress line (``[stage] ...``, ``[stage] done in 0.64 s``); default: the
        ``casapeak.pipeline`` logger at INFO (the command line shows these on stdout).
    recipe, overrides
        The extension points of :class:`Study`.

    A config with ``robust.plants`` is a robust study (:func:`casapeak.robust_study.run_robust_study`).
    """
    import sys

    log = logger.info if log is None else log
    if config.get("robust", {}).get("plants"):
        from casapeak.robust_study import check_robust_call, run_robust_study

        check_robust_call(recipe, overrides)
        if tuple(stages) != STAGES:
            raise SpecificationError("robust.plants: a robust study runs every stage")
        return run_robust_study(config, overwrite=overwrite, report=report, log=log)

    run = RunFolder(config["output"]["folder"], config, overwrite=overwrite, lock=True)
    progress = bool(config["output"]["progress"]) and sys.stderr.isatty()
    from tqdm import tqdm

    # One bar over the stages (shown on a terminal only); the scan's and the identification's own
    # bars are shown too when the FMU runs in this process (a worker's output goes to its log).
    bar = tqdm(total=len(stages), desc="casapeak study", unit="stage", disable=not progress, leave=False)
    study = Study(config, run, progress=progress, log=log, recipe=recipe, overrides=dict(overrides or {}))
    imports = import_in_background(_later_stage_modules(stages, report))
    plant_figure = None
    summaries = {}
    try:
        for name in stages:
            bar.set_postfix_str(name)
            if name == "scan" and report and run.has_stage("plant") and not run.has_stage("scan"):
                plant_figure = draw_plant_figure_in_background(run.path)
            summaries[name] = study.stage(name, lambda name=name: study.stage_function(name)(study))
            bar.update()
        # Neither the FMU worker nor the background threads are needed by the report; ended first, so
        # that the report draws in a process with no other thread (it may fork to draw in parallel).
        study.close()
        for thread in (imports, plant_figure):
            if thread is not None:
                thread.join()
        reports = []
        if report:
            study.log("[report] ...")
            t0 = time.perf_counter()
            reports = write_report(run.path, fmt=config["output"]["report"])
            study.log(f"[report] done in {time.perf_counter() - t0:.2f} s: " + ", ".join(str(p) for p in reports))
        if tuple(stages) == STAGES:
            # the run is complete; whether it succeeded is the verdict's (scripts read both here)
            run.manifest["verdict"] = summaries["verdict"].get("status")
            run.mark_complete()  # only once the report exists (it reads "every stage done" as complete)
    except BaseException as err:
        run.mark_failed(err)
        raise
    finally:
        bar.close()
        study.close()
        run.close()
        for thread in (imports, plant_figure):
            if thread is not None:
                thread.join(timeout=30.0)  # not left working in an interpreter that shuts down
    return StudyResult(run.path, summaries, reports)


def write_report(folder, fmt: str = "html") -> list[Path]:
    """Figures and the comparison report of a results folder; return the written report files.

    Parameters
    ----------
    folder : str or Path
        A results folder with every stage the report needs (ResultsError otherwise).
    fmt : {"html", "markdown", "both"}
        Which report files to write.
    """
    from casapeak.report.study_report import study_report

    return study_report(Path(folder), fmt=fmt)
