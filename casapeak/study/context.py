"""The study context the stages share: FMU work in the study's worker, the scan's experiment, the
spectra the design exports.

Below the stage modules (:mod:`casapeak.study.plant` ... :mod:`casapeak.study.verification`,
:mod:`casapeak.study.robust`) and :mod:`casapeak.fleet.tasks`, which all import it and none of which it
imports: a study is passed in (:class:`casapeak.study.study.Study`), only its attributes are used.
"""

from __future__ import annotations

import os

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from casapeak.frd import FRD
    from casapeak.study.study import Study

__all__ = ["fmu_work", "scan_call", "scan_setup", "design_spectra", "error_spectrum_of", "grid_with_bins"]


def _call(context, function, args, kwargs):
    """Adapter for :meth:`FMUModel.run`: call ``function`` where the FMU lives, the study's FMU path
    among its arguments replaced by the worker's checked private copy (``context.path``): the
    worker reads nothing at the path the caller named, so a file swapped there during the study
    changes no stage."""
    def own(value):
        if isinstance(value, (str, os.PathLike)) and os.path.realpath(value) == context.source:
            return context.path
        return value

    return function(*[own(a) for a in args], **kwargs)


def fmu_work(study: Study, function, *args, **kwargs):
    """Run FMU work (a scan, an identification) in a worker process when ``plant.isolated``.

    A segfault, abort, hang or runaway allocation in the FMU then ends the worker and raises
    FMUCrashError / FMUTimeoutError here; the stages already finished are kept. The work's
    progress bars are forwarded from the worker and drawn here, on a terminal. The worker is the
    study's (:meth:`Study.fmu_model`), started once for all its FMU stages.

    Parameters
    ----------
    study : Study
        The running study (its ``plant.isolated``, FMU path and time limit).
    function : callable
        A module-level function (the worker imports it by name), called as
        ``function(*args, **kwargs)``; its first argument is usually the FMU path.
    *args, **kwargs
        Data only (arrays, numbers, strings, casapeak's wire classes): they cross the process
        boundary by :mod:`casapeak.fmu.wire`.
    """
    if not study.config.plant.isolated:
        return function(*args, **kwargs)
    from casapeak.scan.c_loop import library

    library()  # built here: the worker may not start a compiler, and loads it from the caller's cache
    return study.fmu_model().run(_call, function, args, kwargs)


def scan_call(study: Study) -> tuple[Any, dict]:
    """The setpoint and keyword arguments of :func:`casapeak.scan.run_scan` for this study's scan.

    One place for the plant's names, the scan set-up and the disturbance, so that every scan of
    the study (the scan stage, the verification stage's scan with the filters, a fleet's scan of a
    held-out machine) runs the same experiment.

    Parameters
    ----------
    study : Study
        A study whose plant and controllers stages are complete.
    """
    rec, sc = study.recipe, scan_setup(study)
    kwargs = {"seed": study.config.scan.seed, "parameters": study.parameters, "progress": study.progress,
              "sample_rate_hz": study.config.controllers.sample_rate_hz, "axes": list(rec.outputs),
              "actuators": rec.actuators, "stroke": dict(sc.stroke) or None,
              "feedforward_mass_kg": sc.feedforward_for(study.model_parameters(), study.tuning_plant_frd()),
              "disturbance": rec.disturbance or None, "start_where_fmu_starts": sc.start_m is None,
              "solver": "rk4" if "ModelExchange" in study.load("plant")[0]["kinds"] else "cs"}
    floor = study.config.scan.floor_vibration_rms_m_s2
    if not isinstance(floor, str):      # a level given: that level (0 = off) instead of the default
        from casapeak.scan.noise import FloorVibration

        kwargs["floor_vibration"] = FloorVibration(rms_m_s2=float(floor)) if floor > 0 else None
    return sc.setpoint(), kwargs


def scan_setup(study: Study):
    """The recipe's scan set-up with its settle time resolved (``settle_s`` None: from the scanned
    axis's crossover in the controllers stage, :meth:`ScanSetup.settle_for`, at most half of
    ``constant_velocity_s``; the reference scan's where the controllers were tuned for its window,
    ``controllers.json`` ``tuning.AXIS.window_reference.settle_s``).

    Parameters
    ----------
    study : Study
        A study whose controllers stage is complete (when the settle time is ``auto``).
    """
    sc = study.recipe.scan
    if sc.settle_s is not None:
        return sc
    controllers = study.load("controllers")[0]
    # controllers tuned for the window of a reference scan are scanned in that window
    # (casapeak.controllers.designed_window.reference_record)
    ref = ((controllers.get("tuning") or {}).get(sc.axis) or {}).get("window_reference") or {}
    if ref.get("settle_s") is not None:
        return dataclasses.replace(sc, settle_s=float(ref["settle_s"]))
    fc = controllers["margins"].get(sc.axis, {}).get("crossover_hz", float("nan"))
    # at most half the constant-velocity time, so that a window remains
    return dataclasses.replace(sc, settle_s=min(sc.settle_for(float(fc)), 0.5 * sc.constant_velocity_s))


def error_spectrum_of(study: Study):
    """The scan's error spectrum as the spectrum stage saved it (the same numbers; computing it
    again from the scan's records took a third of the design export's time); a spectrum stage that
    saved no error spectrum (an override) gets it computed from the records.

    Parameters
    ----------
    study : Study
        A study whose scan and spectrum stages are complete.
    """
    from casapeak.spectrum import Spectrum, error_spectrum

    spec_summary, spec = study.load("spectrum")
    scan_summary, scan_arrays = study.load("scan")
    t_s = scan_arrays["t_s"]
    if {"e_freq_hz", "e_re", "e_im"} <= set(spec) and {"window", "normalisation", "detrend", "t_window_s"} <= set(
            spec_summary):
        value = np.empty(spec["e_re"].shape, dtype=complex)
        value.real, value.imag = spec["e_re"], spec["e_im"]
        return Spectrum(freq_hz=spec["e_freq_hz"], value=value, axes=tuple(study.axes),
                        window=spec_summary["window"], normalisation=spec_summary["normalisation"],
                        detrend=spec_summary["detrend"], t_window_s=tuple(spec_summary["t_window_s"]),
                        sample_rate_hz=1.0 / float(t_s[1] - t_s[0]))
    return error_spectrum(t_s, scan_arrays["error"], t_window_s=tuple(scan_summary["constant_velocity_window_s"]),
                          axes=study.axes, window=study.config.design.spectrum_window,
                          detrend=study.config.design.spectrum_detrend)


def design_spectra(study: Study, P: FRD):
    """The scan's error spectrum (:func:`error_spectrum_of`) and ``d = S^-1 e`` at its bins (before
    mapping), for the export.

    Parameters
    ----------
    study : Study
        A study whose scan and spectrum stages are complete.
    P : FRD
        The plant FRD the sensitivity ``S = (I + P C)^-1`` is formed with.

    Returns
    -------
    (Spectrum, Spectrum)
        The error spectrum and the disturbance spectrum ``d = S^-1 e``.
    """
    from casapeak.design.recipe import disturbance_from_errors

    e_spec = error_spectrum_of(study)
    return e_spec, disturbance_from_errors(e_spec, P, study.controllers().frd(P.omega),
                                           mapping=study.config.design.spectrum_mapping)


def grid_with_bins(study: Study, P: FRD, extra_hz=()):
    """The design grid with every FFT bin of the error spectrum inside it, and ``|d|`` there.

    Condition (22) holds only where it is imposed; the error spectrum is known exactly at its bins
    and only interpolated between them, so the certificate is taken at every bin in the grid's band
    as well as at the grid's own points (and at ``extra_hz``: the dense check's frequencies where
    (20) or (21) broke between the grid's points). The plant there: from its state space (the linearised
    FRD, with the loop delay), else the FRD interpolated (an identified or measured one).
    Returns ``(P, |d|, error spectrum, d)`` on the combined grid.

    Parameters
    ----------
    study : Study
        A study whose plant, scan and spectrum stages are complete.
    P : FRD
        The plant FRD the design would use (its grid is the design grid).
    extra_hz : sequence of float
        Further frequencies the grid must hold, Hz (those outside ``P``'s band are left out).
    """
    from casapeak.design.recipe import disturbance_from_errors
    from casapeak.frd import FRD
    from casapeak.loop import LOOP_DELAY_S

    e_spec = error_spectrum_of(study)
    fb = e_spec.freq_hz[(e_spec.freq_hz >= P.freq_hz[0]) & (e_spec.freq_hz <= P.freq_hz[-1])]
    fx = np.asarray(extra_hz, dtype=float)
    fx = fx[(fx >= P.freq_hz[0]) & (fx <= P.freq_hz[-1])]       # (22) and |d| live on the grid's band
    w = np.unique(np.concatenate([P.omega, 2 * np.pi * fb, 2 * np.pi * fx]))
    w = w[np.concatenate([[True], np.diff(w) > 1e-9 * w[1:]])]   # a bin on a grid point counts once
    if study.has_state_space and study.config.design.frd_source == "linearised":
        abcd = study.plant_abcd()
        Pw = FRD.from_state_space(abcd["A"], abcd["B"], abcd["C"], abcd["D"], w, inputs=abcd["inputs"],
                                  outputs=abcd["outputs"], input_delay_s=LOOP_DELAY_S)
        Pw = FRD(w, Pw.response, P.inputs, P.outputs, P.metadata)
    else:
        Pw = P.interpolate(w)
    d = disturbance_from_errors(e_spec, Pw, study.controllers().frd(w), mapping=study.config.design.spectrum_mapping)
    return Pw, d.abs, e_spec, d
