"""The ``identification`` stage: the plant's FRD identified in closed loop by a multisine, and
its agreement with the linear model (or the open-loop identification)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from casapeak.exceptions import ConfigError, SpecificationError
from casapeak.frd import FRD
from casapeak.study.context import fmu_work

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_identification"]


def stage_identification(study: Study) -> tuple[dict, dict]:
    """Closed-loop multisine identification of the plant FRD, compared with the linearised FRD.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.scan.identify import identify_frd, sampled_plant_frd

    if not study.config.identification.enabled:
        if study.config.design.frd_source == "identified":
            raise ConfigError("design.frd_source = 'identified' needs identification.enabled = true")
        return {"enabled": False}, {}
    idc = study.config.identification
    res = fmu_work(study, identify_frd, study.fmu_path, study.controllers(), periods=idc.periods, seed=idc.seed,
                   parameters=study.parameters, progress=study.progress,
                   band_hz=(float(study.config.grid.f_min_hz), float(study.config.grid.f_max_hz)),
                   sample_rate_hz=study.config.controllers.sample_rate_hz, axes=list(study.recipe.outputs),
                   actuators=study.recipe.actuators, stroke=dict(study.recipe.scan.stroke) or None)
    measured = res.frd  # includes the ZOH and the computation delay, like the linearised P with LOOP_DELAY_S
    inside = (study.omega >= measured.omega[0]) & (study.omega <= measured.omega[-1])
    if inside.sum() < 2:
        raise SpecificationError("the identified band does not overlap the design grid")
    P_grid = measured.interpolate(study.omega[inside])
    if study.has_state_space:
        abcd = study.plant_abcd()
        reference = sampled_plant_frd(abcd["A"], abcd["B"], abcd["C"], abcd["D"], measured.omega,
                                      study.config.controllers.sample_rate_hz,
                                      res.metadata.get("delay_samples", 1), inputs=measured.inputs,
                                      outputs=measured.outputs)
        against = "the sampled linear model"
    else:  # against the plant stage's open-loop identification, on the bins both cover
        open_loop = FRD.from_arrays(study.load("plant")[1], "P_bins")
        sel = (measured.omega >= open_loop.omega[0]) & (measured.omega <= open_loop.omega[-1])
        measured_common = FRD(measured.omega[sel], measured.response[:, :, sel], measured.inputs, measured.outputs)
        reference = open_loop.interpolate(measured_common.omega)
        measured = measured_common
        against = "the open-loop identification"
    summary = {"enabled": True, "periods": idc.periods, "seed": idc.seed, "reference": against,
               "agreement": _agreement(measured, reference, band_hz=(1.0, 300.0)),
               "grid_covered_hz": [float(P_grid.freq_hz[0]), float(P_grid.freq_hz[-1])],
               "metadata": res.metadata}
    arrays = {**measured.to_arrays("P_measured"), **P_grid.to_arrays("P_grid"), "noise_std": res.noise_std}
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
