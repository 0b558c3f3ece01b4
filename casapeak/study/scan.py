"""The ``scan`` stage: error records of the constant-velocity scan (the nonlinear FMU in closed
loop, the recipe's disturbance through the linearised loop, or measured records)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from casapeak.frd import FRD
from casapeak.study.context import fmu_work, scan_call, scan_setup

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_scan", "measured_scan_record", "linear_scan_record"]


def stage_scan(study: Study) -> tuple[dict, dict]:
    """The constant-velocity scan of the nonlinear FMU in closed loop (error records).

    With ``scan.enabled = false`` the records are the recipe's disturbance (and the default sensor
    noise) put through the linearised loop instead (:func:`linear_scan_record`).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.scan import ScanSetpoint, run_scan

    if study.config.scan.source == "measured":
        return measured_scan_record(study)
    if not study.config.scan.enabled:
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
            "seed": study.config.scan.seed,
            "cogging_frequency_hz": sc.velocity_m_s / pitch if pitch else None,
            "pitch_parameter": sc.pitch_parameter or None,
            "disturbance": study.recipe.disturbance.to_dict(),
            "expected_disturbance_hz": study.recipe.disturbance.expected_frequencies_hz(sc.velocity_m_s)}


def measured_scan_record(study: Study) -> tuple[dict, dict]:
    """Error records from ``scan.error_records`` (:func:`casapeak.measured.load_error_records`), "from data".

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.exceptions import MeasuredDataError
    from casapeak.measured import load_error_records

    sc = study.config.scan
    rec = load_error_records(sc.error_records, list(study.recipe.outputs))
    window = tuple(float(v) for v in sc.constant_velocity_window_s) or rec.t_window_s
    if window is None:
        raise MeasuredDataError(f"{sc.error_records}: the file gives no constant-velocity window; set "
                                "scan.constant_velocity_window_s = [start, end] (s)")
    if not (rec.t_s[0] <= window[0] < window[1] <= rec.t_s[-1]):
        raise MeasuredDataError(f"scan.constant_velocity_window_s = {list(window)} must lie inside the records "
                                f"[{rec.t_s[0]:.6g}, {rec.t_s[-1]:.6g}] s of {sc.error_records}")
    error, carried = rec.error, None
    if study.recipe.controller_label != "coefficients":
        error, carried = _carried_to_the_study(study, rec, window)
    inside = (rec.t_s >= window[0]) & (rec.t_s <= window[1])
    axis = study.recipe.scan.axis
    summary = {"source": f"from data: {Path(sc.error_records).name}", "from_data": True,
               "error_records": sc.error_records, "setpoint": {"axis": axis, "from_data": True},
               "seed": None, "cogging_frequency_hz": None, "expected_disturbance_hz": [],
               "constant_velocity_window_s": list(window),
               "peak_to_peak": {a: float(np.ptp(error[i, inside])) for i, a in enumerate(rec.axes)},
               "axes": list(rec.axes), "metadata": {"kind": "measured error records", "file": sc.error_records,
                                                    "sample_rate_hz": rec.sample_rate_hz}}
    if carried is not None:
        summary["carried_to_controllers"] = carried
        summary["peak_to_peak_as_measured"] = {a: float(np.ptp(rec.error[i, inside])) for i, a in enumerate(rec.axes)}
    return summary, {"t_s": rec.t_s, "error": error}


def _carried_to_the_study(study: Study, rec, window) -> tuple[np.ndarray, dict]:
    """The records, measured with ``controllers.coefficients`` (or ``controllers.frd``), carried to the
    study's own controllers (:mod:`casapeak.carried_records`); their summary.

    Raises
    ------
    ConfigError
        The records' controllers are not given.
    """
    from casapeak.carried_records import carry_records
    from casapeak.exceptions import ConfigError
    from casapeak.plant_recipe import coefficient_controllers

    cfg = study.config.controllers
    if not (cfg.coefficients or cfg.frd):
        raise ConfigError(f"controllers.preset = {study.recipe.controller_label!r} with measured error records: the "
                          "records were measured with other controllers, and eq. (30) needs the error these "
                          "controllers leave. Give the controllers the records were measured with in "
                          "controllers.coefficients (or controllers.frd): the records are then carried over, "
                          "e_new = (I + P C_new)^-1 (I + P C_old) e_old; or use preset = 'coefficients'")
    P = study.tuning_plant_frd()
    if list(rec.axes) != list(P.outputs):
        raise ConfigError(f"measured error records: their axes {list(rec.axes)} must be the plant's outputs "
                          f"{list(P.outputs)}, in that order, to be carried to other controllers")
    old = coefficient_controllers(study).frequency_responses(P.omega)
    new = study.controllers().frequency_responses(P.omega)
    res = carry_records(rec.t_s, rec.error, P, old, new, window)
    summary = {"from": "controllers.frd" if cfg.frd else "controllers.coefficients",
               "to": study.recipe.controller_label,
               "method": "e_new = (I + P C_new)^-1 (I + P C_old) e_old on the plant FRD's grid, held outside it "
                         "(casapeak.carried_records)",
               "wraparound": {a: float(v) for a, v in zip(rec.axes, res.wraparound)},
               "loop_gain_at_grid_ends": res.loop_gain_at_grid_ends}
    return res.error, summary


def linear_scan_record(study: Study) -> tuple[dict, dict]:
    """Error records without a simulation: ``e = -S (d_y + P d_u)`` of the linearised loop.

    ``P`` is the plant stage's linear model with the loop delay, ``S = (I + P C)^-1``; the
    disturbance is the recipe's, plus white sensor noise of the simulation's default level on
    every output. The record has the scan's time base and window (settle time of the setpoint,
    then the constant-velocity window), so the stages after it run unchanged.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.scan.disturbance import linear_error_record
    from casapeak.scan.noise import default_sensor_rms, disturbance_stream

    rec, sc = study.recipe, scan_setup(study)
    setpoint = sc.setpoint()
    fs = float(study.config.controllers.sample_rate_hz)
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
                            position, sc.velocity_m_s, disturbance_stream(study.config.scan.seed),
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
