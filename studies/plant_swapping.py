"""Study 2: the same peak-filter design recipe on several plants, swapped by FMU file and by parameters.

Every plant runs the pipeline of :mod:`casapeak.pipeline` unchanged; what differs per plant is its
configuration and, where the case asks for it, the controller factory of its
:class:`casapeak.plant_recipe.PlantRecipe` (no subclass of the pipeline, no copied stage code).
Cases with ``recipe = "auto"`` use the configuration ``casapeak init --fmu`` writes for the FMU.

The recipe is the paper's x-axis chain of :mod:`casapeak.pipeline`: linearise the FMU at its
operating point and evaluate its FRD with the loop delay, fixed controllers, constant-velocity
scan of the nonlinear FMU, error spectrum and ``|d| = |S^-1 e|`` (eq. 15), the design by IPOPT and
by the CCCP (cross-checked), and eq. (30) / time-domain evaluation. The plants:

- the shipped stage with payload mass 20, 25 (nominal), 35 kg (FMU parameter ``mass_kg``);
- the stage with stronger coupling: actuator placement errors ``act_*_err_*_m`` and the CoG
  offsets ``cog_offset_*_m`` scaled by a factor (default 5);
- the 35 kg stage with the controllers tuned for the nominal 25 kg (not re-tuned);
- the stage, the FMI 2.0 two-mass plant (Model Exchange + Co-Simulation) and its
  Co-Simulation-only twin with the configuration ``casapeak init --fmu`` writes (``recipe =
  "auto"``: controllers tuned from each plant's own FRD, the default disturbance line; the
  Co-Simulation-only FMU's FRD identified, open loop and then in closed loop);
- any FMU a user passes with ``--fmu PATH [--pair IN:OUT ...] [--scan OUT]`` (the ``auto`` route),
  and in the tests the stranger plants of ``tests/plant_factory.py`` (2x2 FMI 3.0, 3x3 FMI 2.0).

Controllers. The stage's hand-tuned controllers are **re-tuned per plant** by default: built with
:func:`casapeak.controllers.default_stage_controllers` from the plant's parameter values (the FMU's
start values overridden by the plant's parameters), so ``mass_kg = 35`` gives a ``kp`` 1.4 times
the nominal and the crossover stays at 55 Hz. The case ``stage_mass35_nominal_tuning`` keeps the
25 kg tuning on the 35 kg plant: its controller factory is swapped in the plant recipe.

The two-mass plant. The stage's preset is for the stage's six axes; on the one-axis plant the
pipeline stops at its ``controllers`` stage with that reason - a row of the table. The ``siso``
case runs the same plant with the ``rigid-body`` preset (PID + disturbance observer + lead +
low-pass for a given mass and crossover) and ``scan.enabled = false``: its error records are
output disturbance lines ``(freq_hz, amplitude_m)`` and sensor noise through the linearised loop
(``e = -S d``), in place of the cogging scan.

The ``auto`` cases run the commands a new user runs, ``casapeak init CASE.toml --fmu FMU`` and
``casapeak design CASE.toml --out FOLDER``, with no edits (:func:`init_cases` makes one per FMU);
their exit codes are in the table.

Results: ``out_dir/<plant>/`` is each plant's results folder (stage summaries as in the pipeline);
``out_dir/plant_swapping.md`` the table, leading with what a reader asks (:data:`LEADING_COLUMNS`:
the verdict of the folder's ``verdict.json``, the exit code, the scanned axis's signed change
measured on the FMU, eq. (30) and the linear time domain side by side, the margins with the
filter), ``out_dir/plant_swapping.{csv,json}`` every column; ``out_dir/sensitivity_overlay.png``
``|S_ii|`` before and after per plant, overlaid.

Run: ``python -m studies.plant_swapping --out results/plant_swapping`` (``--reduced`` for the
quick version; ``--fmu PATH --pair IN:OUT`` to add a plant of your own by the ``auto`` route, or
``--fmu PATH --inputs F --outputs x_load --mass-kg 5 --crossover-hz 8`` by the ``siso`` one).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from casapeak.atomic import atomic_write_bytes, atomic_write_text
from casapeak.config import REPO_ROOT, STAGE_AXES, STAGE_COMMANDS, default_config, validate
from casapeak.exceptions import CasapeakError, InstabilityError, SpecificationError
from casapeak.frd import FRD
from casapeak.pipeline import STAGE_FUNCTIONS, STAGES, Study
from casapeak.plant_recipe import recipe_from_config
from casapeak.results import RunFolder
from studies.cases import unique_cases
from studies.tables import cell

STAGE_FMU = REPO_ROOT / "fmus" / "stage6dof.fmu"
TWOMASS_FMU = REPO_ROOT / "fmus" / "twomass_fmi2.fmu"
TWOMASS_CS_FMU = REPO_ROOT / "fmus" / "twomass_fmi2_cs.fmu"


#: The Markdown table's columns, what a reader asks first: the verdict, the scanned axis's signed
#: change measured on the FMU, eq. (30) and the linear time domain side by side, the margins with
#: the filter; the rest is in the CSV and the JSON.
LEADING_COLUMNS = ("plant", "verdict", "exit_code", "axis", "fmu_change_percent", "p2p_change_eq30_percent",
                   "p2p_change_time_percent", "gm_up_db_after", "gm_down_db_after", "pm_deg_after")

#: Columns of the CSV (and keys of each JSON row), in order.
COLUMNS = ("plant", "verdict", "exit_code", "fmu_change_percent", "worse_axes", "verdict_reason", "exit_code_init",
           "status", "recipe", "tuning", "fmi_version", "frd_source", "axis", "parameters", "crossover_hz",
           "gm_db_before", "pm_deg_before", "f0_hz", "alpha_nlp", "alpha_cccp", "alpha", "rho", "eta",
           "solvers_agree", "binding", "circle_margin", "gershgorin_margin", "sensitivity_margin", "gm_db_after",
           "gm_up_db_after", "gm_down_db_after", "margins_band_hz",
           "pm_deg_after", "p2p_without_m", "p2p_with_m", "p2p_change_eq30_percent", "p2p_change_time_percent",
           "stable_with_filter", "failed_stage", "reason", "wall_time_s")


@dataclass(frozen=True)
class PlantCase:
    """One plant of the study.

    Parameters
    ----------
    name : str
        Folder name and table label (letters, digits, ``_``, ``-``).
    fmu : str
        FMU file.
    inputs, outputs : tuple of str
        FMU inputs driven by the controllers and outputs they measure (axis order).
    parameters : mapping str -> float
        FMU parameters set on this plant.
    recipe : ``"stage"``, ``"siso"`` or ``"auto"``
        ``"stage"``: the pipeline as it is (stage-default controllers, cogging scan).
        ``"siso"``: one-axis rigid-body controller and a configured disturbance through the
        linearised loop (see module docstring).
        ``"auto"``: the configuration ``casapeak init --fmu`` writes for the FMU (pairs from
        ``inputs``/``outputs`` or declared order when they are empty, controllers ``auto``, the
        default disturbance, FRD ``identified`` for a Co-Simulation-only FMU).
    tuning : ``"retuned"`` or ``"nominal"``
        Controllers from this plant's parameters, or from the nominal stage's (``"stage"`` only).
    design_axis : str
        The axis that gets the peak filter (an output).
    description : str
    siso_mass_kg, siso_crossover_hz : float
        ``"siso"``: mass the one-axis controller is tuned for (kg) and its target crossover (Hz).
    disturbance_lines : tuple of (freq_hz, amplitude_m)
        ``"siso"``: output disturbance lines ``d(t) = sum a sin(2 pi f t + phi)``.
    noise_std_m : float
        ``"siso"``: white sensor noise added to the error, m (standard deviation per sample).
    """

    name: str
    fmu: str
    inputs: tuple[str, ...] = STAGE_COMMANDS
    outputs: tuple[str, ...] = STAGE_AXES
    parameters: Mapping[str, float] = field(default_factory=dict)
    recipe: str = "stage"
    tuning: str = "retuned"
    design_axis: str = "x"
    description: str = ""
    siso_mass_kg: float = float("nan")
    siso_crossover_hz: float = float("nan")
    disturbance_lines: tuple[tuple[float, float], ...] = ()
    noise_std_m: float = 1e-9

    def check(self) -> None:
        problems = []
        if not self.name or any(not (c.isalnum() or c in "_-") for c in self.name):
            problems.append(f"name must be letters, digits, '_' or '-'; got {self.name!r}")
        if self.recipe not in ("stage", "siso", "auto"):
            problems.append(f"recipe must be 'stage', 'siso' or 'auto'; got {self.recipe!r}")
        if self.tuning not in ("retuned", "nominal"):
            problems.append(f"tuning must be 'retuned' or 'nominal'; got {self.tuning!r}")
        if self.outputs and self.design_axis not in self.outputs:
            problems.append(f"design_axis {self.design_axis!r} is not one of the outputs {list(self.outputs)}")
        if self.recipe == "siso":
            if len(self.inputs) != 1 or len(self.outputs) != 1:
                problems.append(f"the siso recipe needs one input and one output; got inputs {list(self.inputs)}, "
                                f"outputs {list(self.outputs)}")
            if not (self.siso_mass_kg > 0 and self.siso_crossover_hz > 0):
                problems.append(f"the siso recipe needs siso_mass_kg > 0 and siso_crossover_hz > 0; got "
                                f"{self.siso_mass_kg!r} kg, {self.siso_crossover_hz!r} Hz")
            if not self.disturbance_lines or not all(f > 0 and a > 0 for f, a in self.disturbance_lines):
                problems.append(f"the siso recipe needs disturbance_lines ((freq_hz > 0, amplitude_m > 0), ...); "
                                f"got {self.disturbance_lines!r}")
        if problems:
            raise SpecificationError(f"plant case {self.name!r}: " + "; ".join(problems))


def _scaled_coupling(factor: float) -> dict[str, float]:
    """The stage's placement errors and CoG offsets times ``factor`` (FMU parameter values)."""
    from fmus.stage_model import DEFAULT_PARAMETERS

    return {k: factor * v[0] for k, v in DEFAULT_PARAMETERS.items()
            if (k.startswith("act_") and "_err_" in k and k.endswith("_m")) or k.startswith("cog_offset_")}


def twomass_cases(fmu: str | Path = TWOMASS_FMU, inputs=("F",), outputs=("x_load",), parameters=None,
                  mass_kg: float = 5.0, crossover_hz: float = 8.0,
                  lines: tuple[tuple[float, float], ...] = ((4.0, 1e-6), (20.0, 1e-7)), name: str | None = None
                  ) -> list[PlantCase]:
    """A one-axis FMU as two cases: the stage recipe as it is, and the adapted ``siso`` recipe.

    Defaults: the FMI 2.0 two-mass plant, force ``F`` to the load position ``x_load``
    (m1 + m2 = 5 kg; the 46 Hz resonance is kept above the 8 Hz crossover, where this structure
    gives 8.5 dB / 55 deg), disturbance lines at 4 Hz (1 um) and 20 Hz (0.1 um).
    """
    base = name or Path(fmu).stem
    params = dict(parameters or {})
    common = dict(fmu=str(fmu), inputs=tuple(inputs), outputs=tuple(outputs), parameters=params,
                  design_axis=outputs[0])
    return [
        PlantCase(name=f"{base}_stage_recipe", recipe="stage", description=f"{Path(fmu).name} through the stage "
                  "recipe unchanged (stage-default controllers, cogging scan)", **common),
        PlantCase(name=f"{base}_siso", recipe="siso", siso_mass_kg=mass_kg, siso_crossover_hz=crossover_hz,
                  disturbance_lines=tuple(lines), description=f"{Path(fmu).name}: one-axis controller "
                  f"({mass_kg:g} kg, {crossover_hz:g} Hz), configured disturbance lines "
                  + ", ".join(f"{f:g} Hz {a:.3g} m" for f, a in lines), **common),
    ]


def default_plants(reduced: bool = False) -> list[PlantCase]:
    """The study's plants (reduced: nominal, 35 kg re-tuned, the two-mass FMU's two cases)."""
    stage = str(STAGE_FMU)
    cases = [PlantCase("stage_nominal", stage, description="shipped stage, 25 kg")]
    if not reduced:
        cases.append(PlantCase("stage_mass20", stage, parameters={"mass_kg": 20.0},
                               description="payload mass 20 kg, controllers re-tuned"))
    cases.append(PlantCase("stage_mass35", stage, parameters={"mass_kg": 35.0},
                           description="payload mass 35 kg, controllers re-tuned"))
    if not reduced:
        cases += [
            PlantCase("stage_mass35_nominal_tuning", stage, parameters={"mass_kg": 35.0}, tuning="nominal",
                      description="payload mass 35 kg, controllers tuned for 25 kg"),
            PlantCase("stage_coupling_x5", stage, parameters=_scaled_coupling(5.0),
                      description="actuator placement errors and CoG offset x5"),
            PlantCase("stage_coupling_x20", stage, parameters=_scaled_coupling(20.0),
                      description="actuator placement errors and CoG offset x20"),
        ]
    cases += [PlantCase("stage_auto", stage, inputs=(), outputs=(), design_axis="x", recipe="auto",
                        description="shipped stage, the configuration 'casapeak init --fmu' writes (auto controllers)"),
              PlantCase("twomass_fmi2_auto", str(TWOMASS_FMU), inputs=("F",), outputs=("x_load",),
                        design_axis="x_load", recipe="auto",
                        description="FMI 2.0 two-mass ME+CS, 'casapeak init --fmu --pair F:x_load'")]
    if TWOMASS_CS_FMU.is_file():
        cases.append(PlantCase("twomass_fmi2_cs_auto", str(TWOMASS_CS_FMU), inputs=("F",), outputs=("x_load",),
                               design_axis="x_load", recipe="auto",
                               description="FMI 2.0 two-mass Co-Simulation only (FRD identified)"))
    return cases + twomass_cases()


def init_cases(fmus: Mapping[str, str | Path]) -> list[PlantCase]:
    """One ``auto`` case per FMU, ``{name: path}``: what ``casapeak init --fmu`` pairs and scans, no edits."""
    return [PlantCase(name, str(Path(path).resolve()), inputs=(), outputs=(), design_axis="", recipe="auto",
                      description=f"{Path(path).name}: 'casapeak init --fmu' + 'casapeak design', no edits")
            for name, path in fmus.items()]


# --- the recipe -----------------------------------------------------------------------------------
def _nominal_stage_controllers(study: Study):
    """The stage's controllers tuned for the nominal 25 kg (the FMU's parameters ignored)."""
    from casapeak.controllers import ControllerSet, default_stage_controllers

    cs = default_stage_controllers(None)
    return ControllerSet(cs.controllers, list(study.recipe.outputs))


def _config_for(case: PlantCase, out_dir: Path, reduced: bool) -> StudyConfig:
    """The case's study configuration: the one ``casapeak init --fmu`` writes (``auto``), or the stage's."""
    if case.recipe == "auto":
        from casapeak.config import load_config

        # as ``casapeak init --fmu`` wrote it (_init_case), as a plain dict to edit and validate again
        cfg = load_config(out_dir / f"{case.name}.toml").to_dict()
    else:
        cfg = default_config()
        cfg["plant"].update(fmu=str(case.fmu), inputs=list(case.inputs), outputs=list(case.outputs),
                            parameters=dict(case.parameters))
        cfg["identification"]["enabled"] = False
        cfg["design"]["axes"] = [case.design_axis]
        cfg["scan"]["axis"] = case.design_axis
    if case.recipe == "siso":
        # one-axis controller for the given mass and crossover; the error records are the given
        # output disturbance lines through the linearised loop (the plant has no cogging to scan)
        axis = case.design_axis
        cfg["controllers"].update(preset="rigid-body", rigid_body_mass={axis: case.siso_mass_kg},
                                  target_crossover_hz=case.siso_crossover_hz)
        cfg["scan"].update(enabled=False, pitch_parameter="")
        cfg["disturbance"]["lines"] = [{"at": f"output:{axis}", "freq_hz": f, "amplitude": a}
                                       for f, a in case.disturbance_lines]
    cfg["output"].update(folder=str(out_dir / case.name), progress=False)
    if reduced:
        cfg["grid"]["n"] = 300
        cfg["identification"]["periods"] = 2
        # init's scan holds its lowest line's periods: kept as written; the siso records' 4 Hz line
        # needs two periods after the 0.3 s settling (the peak search's least), the cogging's 6.67 Hz fewer
        if case.recipe != "auto":
            cfg["scan"]["constant_velocity_s"] = 1.0 if case.recipe == "siso" else 0.6
    return validate(cfg, source=f"plant case {case.name}")


def _init_case(case: PlantCase, out_dir: Path, reduced: bool) -> tuple[int, int, str]:
    """``casapeak init CASE.toml --fmu FMU [--pair ...]`` and ``casapeak design CASE.toml --out FOLDER``,
    with no edits (``reduced``: a coarser grid and fewer identification periods written into the file
    between the two). Returns the two exit codes and the command's error message ('' on success)."""
    import contextlib
    import tomllib

    import tomli_w

    from casapeak.cli import main as cli

    path = out_dir / f"{case.name}.toml"
    pairs = sum((["--pair", f"{i}:{o}"] for i, o in zip(case.inputs, case.outputs)), []) if case.inputs else []
    scan = ["--scan", case.design_axis] if case.inputs and case.design_axis else []
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code_init = cli(["init", str(path), "--fmu", str(case.fmu), "--force", *pairs, *scan])
    if code_init != 0:
        return code_init, None, err.getvalue().strip()
    if reduced or case.parameters:
        header = "".join(line + "\n" for line in path.read_text().splitlines() if line.startswith("#"))
        doc = tomllib.loads(path.read_text())
        doc["plant"]["parameters"] = dict(case.parameters)
        if reduced:
            doc["grid"]["n"] = 300
            doc["identification"]["periods"] = 2
            doc["identification"]["open_loop_settle_s"] = 8.0   # a Co-Simulation-only plant's open loop: 40 s
        path.write_text(header + tomli_w.dumps(doc))
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = cli(["design", str(path), "--out", str(out_dir / case.name), "--no-progress", "--no-report",
                    "--overwrite"])
    return code_init, code, err.getvalue().strip()


def _verdict(folder: Path, axis: str) -> dict:
    """The verdict of a results folder (``verdict.json``; "n/a" where the folder has none) and the
    scanned axis's change measured on the FMU (``verification.json``)."""
    out = {"verdict": "n/a", "worse_axes": None, "verdict_reason": None, "fmu_change_percent": None}
    v = folder / "verdict.json"
    if v.is_file():
        doc = json.loads(v.read_text())
        out.update(verdict=doc.get("status", "n/a"), worse_axes=doc.get("worse_axes"), verdict_reason=doc.get("reason"))
        plant_change = (doc.get("change_percent") or {}).get("plant")
        if plant_change is not None:
            out["fmu_change_percent"] = plant_change
    ver = folder / "verification.json"
    if out["fmu_change_percent"] is None and ver.is_file():
        out["fmu_change_percent"] = (json.loads(ver.read_text()).get("axes", {}).get(axis) or {}).get("change_percent")
    return out


def _sensitivity_curves(study: Study, axis: str) -> dict[str, np.ndarray]:
    """``S_ii`` of the designed axis's loop ``P_ii C_i`` without and with its peak filters.

    With the filter ``S = Fd / (Fd + P C Fn)`` (no division by ``Fd``, which is 0 at ``w0``
    when ``eta = 0``).
    """
    from casapeak.evaluate import filter_parts, peak_filters_from_params

    design_summary, _ = study.run.load_stage("design")
    P = study.design_plant_frd()
    i = P.outputs.index(axis) if axis in P.outputs else study.axes.index(axis)
    L = P.response[i, i] * study.controllers().frd(P.omega).response[i, i]
    filters = peak_filters_from_params({axis: design_summary["filters"][axis]})
    Fn, Fd = filter_parts(filters, [axis], P.omega)
    return {"freq_hz": P.freq_hz, "S_before": 1.0 / (1.0 + L), "S_after": Fd[0] / (Fd[0] + L * Fn[0]),
            "L_before": L, "Fn": Fn[0], "Fd": Fd[0]}


def _margins_after(curves: dict[str, np.ndarray]) -> tuple[float, float, float, float]:
    """Margins of ``L F`` on the design grid (points where ``Fd = 0`` left out: ``|L F|`` infinite):
    ``(gm_db, gm_up_db, gm_down_db, pm_deg)``, the least gain margin at any phase crossover and,
    named apart, the upper one (phase crossovers above the gain crossover: a gain increase) and the
    lower one (below it: a gain decrease, positive dB); ``inf`` where there is no such crossover."""
    from casapeak.margins import loop_margins

    ok = np.abs(curves["Fd"]) > 0
    LF = curves["L_before"][ok] * curves["Fn"][ok] / curves["Fd"][ok]
    m = loop_margins(LF, 2 * np.pi * curves["freq_hz"][ok])
    up = m.gain_margins_db[m.phase_crossovers_hz > m.crossover_hz]
    down = m.gain_margins_db[m.phase_crossovers_hz < m.crossover_hz]
    return (float(m.gain_margin_db), float(np.min(up)) if up.size else math.inf,
            float(np.min(-down)) if down.size else math.inf, float(m.phase_margin_deg))


def _param_text(parameters: Mapping[str, float]) -> str:
    if not parameters:
        return "FMU defaults"
    if len(parameters) > 3:
        return f"{len(parameters)} parameters (see JSON)"
    return ", ".join(f"{k}={v:g}" for k, v in parameters.items())


def run_case(case: PlantCase, out_dir: Path, reduced: bool = False, progress: bool = False,
             log: Callable[[str], None] = print) -> tuple[dict, dict | None]:
    """Run the recipe on one plant; returns ``(row, sensitivity curves or None)``.

    A CasapeakError in any stage is a result: the row gets ``status = "failed"``, the stage and the
    reason; the results folder keeps every stage completed before it.
    """
    case.check()
    t0 = time.perf_counter()
    row = {k: None for k in COLUMNS}
    row.update(plant=case.name, recipe=case.recipe, tuning=case.tuning if case.recipe == "stage" else "siso",
               axis=case.design_axis, parameters=_param_text(case.parameters), status="ok")
    current = "config"
    message = ""
    if case.recipe == "auto":
        current = "init"
        row["exit_code_init"], row["exit_code"], message = _init_case(case, out_dir, reduced)
        if row["exit_code_init"] != 0:
            row.update(status="failed", failed_stage="init", reason=message, wall_time_s=time.perf_counter() - t0,
                       description=case.description, parameters_set=dict(case.parameters),
                       **_verdict(out_dir / case.name, case.design_axis))
            return row, None
    try:
        config = _config_for(case, out_dir, reduced)
        current = "results folder"
        recipe = recipe_from_config(config)
        if case.tuning == "nominal":
            recipe = replace(recipe, controllers=_nominal_stage_controllers, controller_label="stage-default, 25 kg")
        # the init route's folder holds what 'casapeak design' left: its finished stages are resumed
        study = Study(config, RunFolder(config.output.folder, config, overwrite=case.recipe != "auto"),
                      progress=progress, log=log, recipe=recipe, stage_functions=STAGE_FUNCTIONS)
        for current in STAGES:
            study.stage(current, lambda name=current: study.stage_function(name)(study))
        current = "table"
        plant, _ = study.load("plant")
        ctrl, _ = study.load("controllers")
        design, _ = study.load("design")
        ev, _ = study.load("evaluation")
        a = case.design_axis or config.scan.axis
        row["axis"] = a
        d = design["axes"][a]
        chosen = d["chosen"]
        p = chosen["params"][0]
        kinds = {k["kind"]: k["worst_margin"] for k in d["chosen_check"]["kinds"]}
        m0 = ctrl["margins"][a]
        curves = _sensitivity_curves(study, a)
        gm_after, gm_up, gm_down, pm_after = _margins_after(curves)
        band = [float(study.omega[0] / (2 * np.pi)), float(study.omega[-1] / (2 * np.pi))]
        dense = (design.get("dense_check") or {})
        dense_axis = ((dense.get("axes") or {}).get(a) or {}).get("margins")
        if dense_axis:  # the design's own check on its dense grid (beyond the design grid) where it has one
            gm_up, gm_down = dense_axis["upper_gain_margin_db"], dense_axis["lower_gain_margin_db"]
            pm_after = dense_axis["phase_margin_deg"]
            band = [dense["f_min_hz"], dense["f_max_hz"]]
        td = ev.get("time_domain")
        row.update(fmi_version=plant["fmi_version"], tuning=ctrl["preset"], frd_source=config.design.frd_source,
                   crossover_hz=m0["crossover_hz"], gm_db_before=m0["gain_margin_db"],
                   pm_deg_before=m0["phase_margin_deg"], f0_hz=p["freq_hz"],
                   alpha_nlp=d["nlp"]["alpha_certified"] if d["nlp"] else None,
                   alpha_cccp=d["cccp"]["alpha_certified"] if d["cccp"] else None,
                   alpha=chosen["alpha"], rho=p["rho"], eta=p["eta"],
                   solvers_agree=bool(d["agreement"]["within_tolerance"]),
                   binding=min(kinds, key=kinds.get) if kinds else None,
                   circle_margin=kinds.get("circle"), gershgorin_margin=kinds.get("gershgorin"),
                   sensitivity_margin=kinds.get("sensitivity"), gm_db_after=gm_after, gm_up_db_after=gm_up,
                   gm_down_db_after=gm_down, margins_band_hz=band, pm_deg_after=pm_after,
                   p2p_without_m=ev["steady_state"]["without"][a],
                   p2p_with_m=ev["steady_state"]["with"][a],
                   p2p_change_eq30_percent=ev["steady_state"]["change_percent"][a],
                   p2p_change_time_percent=td["change_percent"][a] if td else None,
                   stable_with_filter=ev["closed_loop_stable"])
        notes = list(d.get("notes", []))
        if case.tuning == "nominal":
            notes.append("controllers tuned for the nominal 25 kg stage")
        if case.recipe == "siso":
            notes.append("error records: the disturbance lines through the linearised loop (no scan)")
        row["reason"] = "; ".join(notes) if notes else ""
        result_curves = curves
    except CasapeakError as err:
        row.update(status="failed", failed_stage=current, reason=f"{type(err).__name__}: {err}")
        result_curves = None
        log(f"[{case.name}] FAILED in stage {current}: {type(err).__name__}: {err}")
    if message and row["exit_code"]:
        row["reason"] = "; ".join(x for x in (row["reason"], f"casapeak design (exit {row['exit_code']}): {message}")
                                  if x)
    row.update(_verdict(out_dir / case.name, row["axis"]))
    row["wall_time_s"] = time.perf_counter() - t0
    row["description"] = case.description
    row["parameters_set"] = dict(case.parameters)
    return row, result_curves


# --- outputs --------------------------------------------------------------------------------------


def markdown_table(rows: Sequence[dict]) -> str:
    """The results as Markdown: the numbers per plant, then the failures and notes with reasons."""
    cols = list(LEADING_COLUMNS)
    heads = {"exit_code": "exit", "axis": "scanned axis", "fmu_change_percent": "change on the FMU [%]",
             "p2p_change_eq30_percent": "eq. (30) [%]", "p2p_change_time_percent": "time domain [%]",
             "gm_up_db_after": "GM up w/ F [dB]", "gm_down_db_after": "GM down w/ F [dB]",
             "pm_deg_after": "PM w/ F [deg]"}

    def signed(v):
        return f"{v:+.1f}" if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else cell(v)

    lines = ["| " + " | ".join(heads.get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        values = [signed(r.get(c)) if c.endswith("_percent") else
                  "inf" if isinstance(r.get(c), float) and math.isinf(r.get(c)) else cell(r.get(c)) for c in cols]
        lines.append("| " + " | ".join(v.replace("|", "/") for v in values) + " |")
    lines += ["", "Changes are the scanned axis's peak-to-peak error with the filter against without it (signed: "
              "negative is better); the verdict is the results folder's own (verdict.json, n/a where it has none); "
              "exit is that of 'casapeak design' on the configuration 'casapeak init --fmu' wrote (auto cases). "
              "GM up / down: the least gain margin for a gain increase / decrease, with the filter, on the design's "
              "dense check grid where it has one, else on the design grid (margins_band_hz in the JSON). "
              "Everything else is in the CSV and the JSON.", ""]
    failed = [r for r in rows if r["status"] != "ok"]
    lines.append("**Plants the recipe fails on**" + (":" if failed else ": none."))
    for r in failed:
        lines.append(f"- `{r['plant']}` ({r['description']}): stage `{r['failed_stage']}`: {r['reason']}")
    noted = [r for r in rows if r["status"] == "ok" and r["reason"]]
    if noted:
        lines += ["", "**Notes per plant**:"]
        lines += [f"- `{r['plant']}` ({r['description']}): {r['reason']}" for r in noted]
    return "\n".join(lines) + "\n"


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _json_safe(v.item())
    return v


def write_tables(rows: Sequence[dict], out_dir: Path, stem: str = "plant_swapping") -> dict[str, Path]:
    """``<stem>.md``, ``<stem>.csv``, ``<stem>.json`` in ``out_dir`` (atomic writes)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS) + ["description"], extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in list(COLUMNS) + ["description"]})
    paths = {"markdown": atomic_write_text(out_dir / f"{stem}.md", markdown_table(rows)),
             "csv": atomic_write_text(out_dir / f"{stem}.csv", buf.getvalue()),
             "json": atomic_write_text(out_dir / f"{stem}.json", json.dumps(_json_safe(list(rows)), indent=2))}
    return {k: Path(v) for k, v in paths.items()}


def sensitivity_overlay(path: Path, curves: Mapping[str, dict], dpi: int = 150) -> Path:
    """``|S_ii|`` in dB against frequency (log) per plant: dashed without, solid with the peak filter."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not curves:
        raise SpecificationError("sensitivity_overlay: no plant produced a design; nothing to draw")
    colours = ("#D55E00", "#0072B2", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
    with matplotlib.rc_context({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3}):
        fig = Figure(figsize=(6.4, 4.2), dpi=dpi)
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.set_xscale("log")
        for k, (name, c) in enumerate(curves.items()):
            col = colours[k % len(colours)]
            with np.errstate(divide="ignore"):
                b = 20 * np.log10(np.abs(c["S_before"]))
                a = 20 * np.log10(np.abs(c["S_after"]))
            a[~np.isfinite(a)] = np.nan   # |S| = 0 on the grid point at w0 when eta = 0
            # earlier plants drawn wider, so that coinciding curves (re-tuned masses) stay visible
            lw = max(2.6 - 0.35 * k, 0.8)
            ax.plot(c["freq_hz"], b, color=col, ls="--", lw=0.6 * lw, alpha=0.8)
            ax.plot(c["freq_hz"], a, color=col, ls="-", lw=lw, alpha=0.85, label=name)
        ax.plot([], [], color="grey", ls="--", label="without peak filter (dashed)")
        ax.plot([], [], color="grey", ls="-", label="with peak filter (solid)")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("$|S_{ii}|$ [dB]")
        ax.set_title("Sensitivity of the designed axis per plant")
        ax.legend(loc="lower right", fontsize=7, framealpha=0.9)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
    return Path(atomic_write_bytes(path, buf.getvalue()))


def run(out_dir, plants: Sequence[PlantCase] | None = None, reduced: bool = False, progress: bool = False,
        log: Callable[[str], None] = print) -> dict:
    """Run the recipe on every plant and write the table and the overlay figure.

    Parameters
    ----------
    out_dir : path
        Folder for the per-plant results folders, the tables and the figure.
    plants : sequence of PlantCase, optional
        Default :func:`default_plants` (``reduced``).
    reduced : bool
        Short scan windows (0.6 s; 1 s for the siso records; init's own for the ``auto`` cases) and
        a 300-point grid, for tests.
    progress : bool
        Progress bars on the long steps (only on a terminal).

    Returns
    -------
    dict
        ``rows`` (one dict per plant, keys :data:`COLUMNS` + ``description``, ``parameters_set``),
        ``failures`` (the failed rows), ``files`` (table paths), ``figures`` (PNG paths),
        ``wall_time_s``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = unique_cases(default_plants(reduced) if plants is None else plants, "plant")
    t0 = time.perf_counter()
    rows, curves = [], {}
    for case in cases:
        log(f"=== plant {case.name}: {case.description}")
        row, c = run_case(case, out, reduced=reduced, progress=progress, log=log)
        rows.append(row)
        if c is not None:
            curves[case.name] = c
    files = write_tables(rows, out)
    figures = {"sensitivity_overlay": sensitivity_overlay(out / "sensitivity_overlay.png", curves)} if curves else {}
    return {"rows": rows, "failures": [r for r in rows if r["status"] != "ok"], "files": files, "figures": figures,
            "wall_time_s": time.perf_counter() - t0}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.plant_swapping", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="examples:\n  python -m studies.plant_swapping --out results/plant_swapping\n"
                                        "  python -m studies.plant_swapping --reduced --out /tmp/ps\n"
                                        "  python -m studies.plant_swapping --fmu my.fmu --inputs F --outputs x "
                                        "--mass-kg 4 --crossover-hz 10 --line 5:1e-6")
    ap.add_argument("--out", default="results/plant_swapping", help="output folder (default: %(default)s)")
    ap.add_argument("--reduced", action="store_true", help="short scans and a coarse grid (quick check)")
    ap.add_argument("--fmu", help="add a plant: this FMU file")
    ap.add_argument("--inputs", nargs="+", help="its inputs driven by the controllers")
    ap.add_argument("--outputs", nargs="+", help="its measured outputs (axis order)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="an FMU parameter (repeatable)")
    ap.add_argument("--mass-kg", type=float, default=5.0, help="one-axis FMU: mass the controller is tuned for")
    ap.add_argument("--crossover-hz", type=float, default=8.0, help="one-axis FMU: target crossover")
    ap.add_argument("--line", action="append", default=[], metavar="FREQ_HZ:AMPLITUDE_M",
                    help="one-axis FMU: an output disturbance line (repeatable; default 4:1e-6 and 20:1e-7)")
    ap.add_argument("--pair", action="append", default=[], metavar="IN:OUT",
                    help="with --fmu: run the configuration 'casapeak init --fmu' writes, with these pairs "
                         "(repeatable; declared order when --inputs/--outputs/--pair are not given)")
    ap.add_argument("--scan", help="with --fmu --pair: the scanned output")
    ap.add_argument("--only-fmu", action="store_true", help="run only the --fmu plant")
    args = ap.parse_args(argv)
    plants = [] if args.only_fmu else default_plants(args.reduced)
    if args.fmu and (args.pair or not (args.inputs or args.outputs)):
        try:
            ins, outs = zip(*(p.split(":", 1) for p in args.pair)) if args.pair else ((), ())
        except ValueError:
            ap.error(f"--pair expects IN:OUT; got {args.pair}")
        name = "user_" + "".join(ch if ch.isalnum() else "_" for ch in Path(args.fmu).stem)
        plants.append(PlantCase(name, str(Path(args.fmu).resolve()), tuple(ins), tuple(outs), recipe="auto",
                                design_axis=args.scan or (outs[0] if outs else ""),
                                description=f"user FMU {args.fmu}, auto configuration"))
    elif args.fmu:
        if not args.inputs or not args.outputs:
            ap.error("--fmu needs --inputs and --outputs")
        try:
            params = {k: float(v) for k, v in (p.split("=", 1) for p in args.param)}
            lines = tuple(tuple(float(x) for x in s.split(":", 1)) for s in args.line) or ((4.0, 1e-6), (20.0, 1e-7))
        except ValueError:
            ap.error(f"--param expects NAME=VALUE and --line FREQ_HZ:AMPLITUDE_M; got {args.param} {args.line}")
        name = "user_" + "".join(ch if ch.isalnum() else "_" for ch in Path(args.fmu).stem)
        if len(args.outputs) == 1 and len(args.inputs) == 1:
            plants += twomass_cases(args.fmu, args.inputs, args.outputs, params, args.mass_kg, args.crossover_hz,
                                    lines, name=name)
        else:
            plants.append(PlantCase(name, str(Path(args.fmu).resolve()), tuple(args.inputs), tuple(args.outputs),
                                    params, design_axis=args.outputs[0], description=f"user FMU {args.fmu}"))
    try:
        res = run(args.out, plants=plants, reduced=args.reduced, progress=sys.stderr.isatty())
    except CasapeakError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(res["rows"]))
    print(f"tables: {', '.join(str(p) for p in res['files'].values())}; figures: "
          f"{', '.join(str(p) for p in res['figures'].values())}; {res['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
