"""The ``plant`` stage: the plant's FRD on the design grid (with the loop delay) and its facts.

An FMU with Model Exchange is linearised at the operating point; a Co-Simulation-only FMU is
identified open loop; a study from data reads its measured FRD. ``plant.json`` holds the method,
names, units, parameters, open-loop modes and couplings; ``plant.npz`` the state space (when there
is one) and the FRD (:meth:`casapeak.frd.FRD.to_arrays`, prefix ``P``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from casapeak.exceptions import SpecificationError
from casapeak.frd import FRD
from casapeak.study.context import fmu_work
from casapeak.study.study import check_same_fmu

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_plant", "declared_units", "plant_from_data", "plant_from_open_loop"]


def stage_plant(study: Study) -> tuple[dict, dict]:
    """Load the FMU, linearise it at the operating point, evaluate its FRD (with the loop delay).

    A Co-Simulation-only FMU has no equations to linearise: its FRD is identified open loop
    (:func:`plant_from_open_loop`), and the stages that need a state-space model say so.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.fmu import check_archive
    from casapeak.loop import LOOP_DELAY_S

    if study.from_data:
        return plant_from_data(study)
    info = check_archive(study.fmu_path)
    if "ModelExchange" not in info.kinds:
        return plant_from_open_loop(study)
    cfg = study.config
    op = cfg.operating_point.to_dict()
    model = study.fmu_model()  # kept for the study's other FMU stages
    check_same_fmu(study, info.sha256, model.file_sha256)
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
    arrays = {"A": lin.A, "B": lin.B, "C": lin.C, "D": lin.D, **P.to_arrays("P")}
    return summary, arrays


def declared_units(info, inputs, outputs) -> dict[str, dict[str, str | None]]:
    """The units the FMU's model description declares for the plant's inputs and outputs (its own or
    its declared type's), ``{"inputs": {name: unit}, "outputs": {name: unit}}``; None where it declares none.

    Parameters
    ----------
    info : casapeak.fmu.archive.ArchiveInfo
        The checked archive (:func:`casapeak.fmu.check_archive`), its model description.
    inputs, outputs : sequence of str
        The plant's input and output variable names.
    """
    unit_of = {v.name: v.unit for v in info.description.variables}
    return {"inputs": {str(n): unit_of.get(str(n)) for n in inputs},
            "outputs": {str(n): unit_of.get(str(n)) for n in outputs}}


def plant_from_data(study: Study) -> tuple[dict, dict]:
    """The plant FRD from ``plant.frd`` (:func:`casapeak.measured.load_frd`): the design grid is the
    file's, there is no state space and no FMU ("from data").

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    import hashlib

    from casapeak.loop import LOOP_DELAY_S
    from casapeak.measured import load_frd

    cfg = study.config
    path = Path(cfg.plant.frd)
    P = load_frd(path, inputs=list(study.recipe.inputs), outputs=list(study.recipe.outputs))
    summary = {"fmu": f"from data: {path.name}", "from_data": True, "frd_file": str(path),
               "fmu_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "fmi_version": "from data",
               "kinds": [], "directional_derivatives": False, "method": f"from data (measured FRD {path.name})",
               "state_space": False, "crosscheck": None, "inputs": list(P.inputs), "outputs": list(P.outputs),
               "states": [], "parameters_set": {}, "parameter_values": {}, "operating_point": cfg.operating_point.to_dict(),
               "loop_delay_s": LOOP_DELAY_S, "loop_delay_note": "as measured (the file's FRD is used as it is)",
               "open_loop_modes_hz": [], "max_interaction_index": float(np.max(_interaction(P))),
               "coupling_db": _coupling_table_db(P)}
    return summary, P.to_arrays("P")


def _open_loop_stroke(study: Study) -> dict[str, float]:
    """No stroke limit in the open-loop experiment: scan.stroke bounds the scan (a free mass driven
    open loop drifts, and the drift is part of the measurement); NaN/inf still stop the run."""
    return {a: float("inf") for a in study.recipe.outputs}


def plant_from_open_loop(study: Study) -> tuple[dict, dict]:
    """The plant FRD of an FMU without Model Exchange, by the open-loop multisine of
    :func:`casapeak.scan.open_loop.identify_open_loop` over the design grid's band (no state space).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.fmu import check_archive
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.scan.open_loop import identify_open_loop

    cfg = study.config
    info = check_archive(study.fmu_path)
    g = cfg.grid
    # measured from a quarter of the grid's lowest frequency: the Nyquist count of the loop's
    # stability needs the loop's low-frequency power law, which the grid's start may not show
    f_lo = g.f_min_hz / 4
    res = fmu_work(study, identify_open_loop, study.fmu_path, list(study.recipe.inputs), list(study.recipe.outputs),
                   band_hz=(f_lo, g.f_max_hz), resolution_hz=f_lo,
                   transient_periods=max(1, int(np.ceil(cfg.identification.open_loop_settle_s * f_lo - 1e-9))),
                   periods=max(cfg.identification.periods, 2), rms=cfg.identification.open_loop_rms,
                   seed=cfg.identification.seed, sample_rate_hz=cfg.controllers.sample_rate_hz,
                   parameters=study.parameters, stroke=_open_loop_stroke(study), progress=study.progress)
    measured = res.frd
    inside = (study.omega >= measured.omega[0] * (1 - 1e-12)) & (study.omega <= measured.omega[-1] * (1 + 1e-12))
    if inside.sum() < study.omega.size:
        raise SpecificationError(f"the open-loop identification covers {measured.freq_hz[0]:g}-"
                                 f"{measured.freq_hz[-1]:g} Hz, less than the design grid "
                                 f"{g.f_min_hz:g}-{g.f_max_hz:g} Hz")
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
               "parameter_values": parameter_values, "operating_point": cfg.operating_point.to_dict(),
               "loop_delay_s": LOOP_DELAY_S, "open_loop_identification": res.metadata, "open_loop_modes_hz": [],
               "max_interaction_index": float(np.max(_interaction(P))), "coupling_db": _coupling_table_db(P)}
    arrays = {**P.to_arrays("P"), **measured.to_arrays("P_bins"), "P_bins_noise_std": res.noise_std}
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
