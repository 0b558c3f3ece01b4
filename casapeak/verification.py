"""The design proven on the plant: the nonlinear FMU scanned again with the designed filters.

Eq. (30) and the time-domain estimate of :mod:`casapeak.evaluate` both use the linearised loop.
This stage runs what a machine would measure: the same constant-velocity scan of the nonlinear
FMU, with the same seed (so floor vibration and sensor noise are the same sample by sample), with
the designed peak filters discretised by Tustin prewarped at ``f0``
(:meth:`casapeak.controllers.PeakFilter.discretise`) in series with the sampled controllers,
switched on from the start of the scan. The peak-to-peak error in the same window as the
evaluation (the constant-velocity window, shortened to whole periods of ``f0``) gives, per
axis, the change measured on the FMU next to eq. (30)'s and the time-domain estimate's.

Where the measured change differs from eq. (30) by more than :data:`EXPLAIN_ABOVE_POINTS`
percentage points, ``explanation`` says why, with the numbers: the filter's build-up
``1 / (rho w0)`` against the time from switch-on to the window (the linear time-domain estimate
includes it; eq. (30) is the steady state), and what the linear model lacks (the cogging force is
a nonlinear function of position; the loop is sampled, the filter discretised).

``verification.json`` (the stage summary)::

    {"axes": {AXIS: {"p2p_without", "p2p_with", "change_percent", "eq30_change_percent",
                     "time_domain_change_percent" (or null), "explanation" (or null)}},
     "source": "fmu" | "from data", "fmu": {...} | null, "seed", "filters", "note"}

``verification.npz``: ``t_s``, ``error_with`` (n_axes, n_t) the scan's error records with the
filters, ``t_window`` and ``e_window_without`` / ``e_window_with`` in the compared window.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casapeak.exceptions import InstabilityError, SpecificationError

__all__ = ["EXPLAIN_ABOVE_POINTS", "PlantVerification", "explain_difference", "stage_verification", "verify_on_plant"]

logger = logging.getLogger(__name__)

#: Measured and eq. (30) changes further apart than this (percentage points) are explained.
EXPLAIN_ABOVE_POINTS = 2.0


@dataclass
class PlantVerification:
    """The scan with the filters on the plant, compared over one window.

    Attributes
    ----------
    axes : tuple of str
    t_s : ndarray (n_t,)
    error_with : ndarray (n_axes, n_t)
        Error records of the scan with the filters in the loop (m or rad).
    t_window : ndarray (n_w,)
        Sample times of the compared window, s.
    e_window_without, e_window_with : ndarray (n_axes, n_w)
    p2p_without, p2p_with : dict axis -> float
    metadata : dict
        The scan's metadata (FMU, interface, solver, seed, filters, ...).
    """

    axes: tuple[str, ...]
    t_s: np.ndarray
    error_with: np.ndarray
    t_window: np.ndarray
    e_window_without: np.ndarray
    e_window_with: np.ndarray
    p2p_without: dict[str, float]
    p2p_with: dict[str, float]
    metadata: dict = field(default_factory=dict)

    @property
    def change_percent(self) -> dict[str, float | None]:
        return {a: (100.0 * (self.p2p_with[a] - v) / v if v > 0 else None) for a, v in self.p2p_without.items()}


def _window_mask(t: np.ndarray, t_window_s) -> np.ndarray:
    t0, t1 = (float(x) for x in t_window_s)
    m = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    if m.sum() < 8:
        raise SpecificationError(f"the compared window {t_window_s} s holds {int(m.sum())} samples of the scan; "
                                 "need at least 8")
    return m


def verify_on_plant(fmu_path, controllers, setpoint, filters: Mapping[str, Sequence], t_window_s, *,
                    seed: int | None, baseline_t_s: np.ndarray | None = None,
                    baseline_error: np.ndarray | None = None, solver: str = "rk4", **scan_kwargs) -> PlantVerification:
    """Scan the FMU with ``filters`` in the loop and compare the window with the scan without them.

    Parameters
    ----------
    fmu_path : path
        The plant FMU (Model Exchange: ``solver='rk4'``; Co-Simulation: ``solver='cs'``).
    controllers : ControllerSet
    setpoint : casapeak.scan.ScanSetpoint
    filters : mapping axis -> list of PeakFilter
        The designed filters (continuous; discretised by Tustin prewarped at ``f0`` in the loop).
    t_window_s : (float, float)
        The compared window (first and last sample time), s.
    seed : int or None
        Seed of the noise streams: the scan without filters must have used the same one.
    baseline_t_s, baseline_error : ndarray, optional
        The scan without filters (same setpoint, seed and plant). Default: scanned here too.
    solver : 'rk4' or 'cs'
    scan_kwargs
        Passed to :func:`casapeak.scan.run_scan` (``parameters``, ``sample_rate_hz``, ``axes``,
        ``actuators``, ``stroke``, ``progress``, ...).
    """
    from casapeak.scan import run_scan

    if not filters or not any(filters.values()):
        raise SpecificationError("verify_on_plant: no filters to verify; expected {axis: [PeakFilter, ...]}")
    with_f = run_scan(fmu_path, controllers, setpoint, seed=seed, filters=dict(filters), solver=solver, **scan_kwargs)
    if baseline_error is None:
        base = run_scan(fmu_path, controllers, setpoint, seed=seed, solver=solver, **scan_kwargs)
        baseline_t_s, baseline_error = base.t_s, base.error
    t0 = np.asarray(baseline_t_s, dtype=float)
    e0 = np.asarray(baseline_error, dtype=float)
    if t0.shape != with_f.t_s.shape or not np.allclose(t0, with_f.t_s, rtol=0, atol=1e-9):
        raise SpecificationError(f"the scan without filters has {t0.size} samples and the scan with them "
                                 f"{with_f.t_s.size} on other times; give the same setpoint and sample rate")
    m = _window_mask(with_f.t_s, t_window_s)
    axes = tuple(with_f.axes)
    ew0, ew1 = e0[:, m], with_f.error[:, m]
    return PlantVerification(axes=axes, t_s=with_f.t_s, error_with=with_f.error, t_window=with_f.t_s[m],
                             e_window_without=ew0, e_window_with=ew1,
                             p2p_without={a: float(np.ptp(ew0[i])) for i, a in enumerate(axes)},
                             p2p_with={a: float(np.ptp(ew1[i])) for i, a in enumerate(axes)},
                             metadata=dict(with_f.metadata))


def explain_difference(axis: str, measured: float | None, eq30: float | None, time_domain: float | None,
                       filters: Sequence, t_from_switch_on_s: float, sample_rate_hz: float,
                       threshold_points: float = EXPLAIN_ABOVE_POINTS, cogging: bool = True) -> str | None:
    """Why the change measured on the FMU differs from eq. (30)'s, or None when within the threshold.

    Parameters
    ----------
    axis : str
        Axis name, for the text.
    measured, eq30, time_domain : float or None
        Changes of the peak-to-peak error, percent (FMU; eq. 30; linear time domain with build-up).
    filters : list of PeakFilter
        The axis's filters (none: the axis has no filter of its own, it sees the others' through coupling).
    t_from_switch_on_s : float
        Time from switching the filters on to the start of the compared window, s.
    sample_rate_hz : float
        Sample rate of the records, Hz.
    threshold_points : float
        Differences up to this many percentage points need no explanation.
    cogging : bool
        The plant has a position-periodic (cogging) force; without one the text does not name it.
    """
    if measured is None or eq30 is None or abs(measured - eq30) <= threshold_points:
        return None
    diff = measured - eq30
    parts = [f"on the FMU the peak-to-peak error of {axis} changes by {measured:+.2f} %, eq. (30) predicts "
             f"{eq30:+.2f} % ({diff:+.2f} points)"]
    residue = 0.0
    if filters:
        tau = max(1.0 / (f.rho * 2 * np.pi * f.freq_hz) for f in filters)
        residue = float(np.exp(-t_from_switch_on_s / tau))
        parts.append(f"build-up: the slowest filter settles with 1/(rho w0) = {tau:.3g} s and the window starts "
                     f"{t_from_switch_on_s:.3g} s after switch-on (exp(-t/tau) = {residue:.2g} of its transient left)")
    else:
        parts.append(f"{axis} has no filter of its own: its change comes through the coupling from the filtered axes")
    if time_domain is not None:
        lin = time_domain - eq30
        rest = measured - time_domain
        parts.append(f"the linear time-domain estimate (same loop, filters on from the start) gives "
                     f"{time_domain:+.2f} % ({lin:+.2f} points from eq. (30))")
        if residue > 0.05:
            linear_cause = "the build-up"
            parts.append("so the filter has not settled within the window, which eq. (30), a steady state, ignores")
        else:
            linear_cause = "eq. (30)'s steady-state reading of a finite window"
            parts.append("the filter's own time constant has passed, so that gap is eq. (30)'s steady-state reading "
                         "of the window as one period of a periodic signal (what is not periodic in it, the error "
                         "from the acceleration and any broadband disturbance, is filtered as if it wrapped around), or a "
                         "closed-loop mode slower than 1/(rho w0) (see the evaluation's least-damped poles)")
        lacks = ("the cogging force is a nonlinear function of position (its harmonics move when the error "
                 "changes)" if cogging else "the FMU's own nonlinear terms, if it has any")
        parts.append(f"the remaining {rest:+.2f} points are what the linearised loop lacks: {lacks}, and the loop is "
                     f"sampled at {sample_rate_hz:g} Hz with the filter discretised by Tustin, prewarped at f0")
        parts.append("the larger part is " + (linear_cause if abs(lin) >= abs(rest) else "what the linear model lacks"))
    else:
        parts.append("no time-domain estimate to separate the build-up from the nonlinearity"
                     + (" (cogging force as a function of position)" if cogging else "")
                     + f" and the sampling at {sample_rate_hz:g} Hz")
    return "; ".join(parts)


def _selection_on_plant(study, design_summary: dict, setpoint, kwargs: dict, window, scan_arrays) -> dict:
    """Each filter set tried by ``design.filters = "auto"`` (:mod:`casapeak.design.filter_selection`)
    scanned on the FMU too: per axis, per row of the selection table, the axis's change measured
    (the other axes keep their chosen filters). Empty when no axis's filters were selected."""
    from casapeak.evaluate import peak_filters_from_params
    from casapeak.study.context import fmu_work

    out = {}
    for axis, d in (design_summary.get("axes") or {}).items():   # a robust design has no per-axis rows
        table = (d.get("window") or {}).get("filter_selection")
        if not table:
            continue
        measured = []
        for row in table["rows"]:
            if row.get("predicted_ratio") is None:        # the set had no design
                measured.append(None)
                continue
            params = dict(design_summary["filters"])
            if not row["chosen"]:
                params[axis] = row["params"]
            try:
                res = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint,
                               peak_filters_from_params(params), window, baseline_t_s=scan_arrays["t_s"],
                               baseline_error=scan_arrays["error"], **kwargs)
            except InstabilityError as err:     # a rejected set may not even run on the sampled loop
                measured.append(f"not run: {err}")
                continue
            measured.append(res.change_percent[axis])
        out[axis] = {"change_percent": measured}
    return out


def _has_cogging(study) -> bool:
    """A position-periodic force in the plant: the FMU's own (``scan.pitch_parameter`` is one of its
    parameters) or the study's ``disturbance.position_lines``."""
    pitch = study.config["scan"].get("pitch_parameter") or ""
    own = bool(pitch) and pitch in study.load("plant")[0].get("parameter_values", {})
    return own or bool(study.config["disturbance"].get("position_lines"))


def stage_verification(study) -> tuple[dict, dict]:
    """The ``verification`` stage: the FMU scanned again with the designed filters (see module docstring).

    Parameters
    ----------
    study : casapeak.pipeline.Study
        The running study (its config, plant, controllers, scan and design stages).

    Returns
    -------
    (summary, arrays) : (dict, dict)
        The stage's JSON summary and its arrays.
    """
    from casapeak.evaluate import peak_filters_from_params
    from casapeak.study.context import fmu_work, scan_call

    design_summary, _ = study.load("design")
    ev_summary, ev_arrays = study.load("evaluation")
    scan_summary, scan_arrays = study.load("scan")
    filters = peak_filters_from_params(design_summary["filters"])
    filters_json = {a: [dict(p) for p in ps] for a, ps in design_summary["filters"].items()}
    seed = scan_summary.get("seed")
    t_win = np.asarray(ev_arrays["t_window"], dtype=float)
    window = (float(t_win[0]), float(t_win[-1]))
    eq30 = {a: ev_summary["steady_state"]["change_percent"].get(a) for a in study.axes}
    td = {a: (ev_summary["time_domain"]["change_percent"].get(a) if ev_summary.get("time_domain") else None)
          for a in study.axes}
    fmu = Path(study.fmu_path)
    fs = float(study.config["controllers"]["sample_rate_hz"])
    measured = "measured" in (study.config["plant"].get("source"), study.config["scan"].get("source"))
    if measured or not fmu.is_file() or not study.config["scan"].get("enabled", True):
        why = ("the plant or its error records are measured data" if measured else
               ("no FMU file at " + str(fmu)) if not fmu.is_file() else "the scan is disabled (scan.enabled = false)")
        axes = {a: {"p2p_without": ev_summary["steady_state"]["without"][a],
                    "p2p_with": ev_summary["steady_state"]["with"][a], "change_percent": eq30[a],
                    "eq30_change_percent": eq30[a], "time_domain_change_percent": td[a],
                    "explanation": "no plant to run: the value is eq. (30)'s on the measured records"}
                for a in study.axes}
        summary = {"axes": axes, "source": "from data", "fmu": None, "seed": seed, "filters": filters_json,
                   "note": f"not verified on a plant ({why}): the design rests on measured data alone; the "
                           "'with' values are eq. (30)'s"}
        return summary, {}
    # the scan stage's own experiment (setpoint, names, disturbance, seed), now with the filters
    setpoint, kwargs = scan_call(study)
    res = fmu_work(study, verify_on_plant, study.fmu_path, study.controllers(), setpoint, filters, window,
                   baseline_t_s=scan_arrays["t_s"], baseline_error=scan_arrays["error"], **kwargs)
    change = res.change_percent
    t_in = window[0] - float(res.t_s[0])
    axes = {}
    for a in study.axes:
        axes[a] = {"p2p_without": res.p2p_without[a], "p2p_with": res.p2p_with[a], "change_percent": change[a],
                   "eq30_change_percent": eq30[a], "time_domain_change_percent": td[a],
                   "explanation": explain_difference(a, change[a], eq30[a], td[a], filters.get(a, []), t_in, fs,
                                                     cogging=_has_cogging(study))}
    explained = [a for a in study.axes if axes[a]["explanation"]]
    note = (f"the nonlinear FMU scanned again with seed {seed} and the designed filters (Tustin, prewarped at f0) in "
            f"the {fs:g} Hz loop from t = {float(res.t_s[0]):g} s; peak-to-peak over {window[0]:.4g}-{window[1]:.4g} s, "
            "the evaluation's window. "
            + (f"Differs from eq. (30) by more than {EXPLAIN_ABOVE_POINTS:g} points on: {', '.join(explained)}."
               if explained else f"Every axis within {EXPLAIN_ABOVE_POINTS:g} points of eq. (30)."))
    selection = _selection_on_plant(study, design_summary, setpoint, kwargs, window, scan_arrays)
    summary = {"axes": axes, "source": "fmu", "filter_selection": selection,
               "fmu": {"path": str(study.fmu_path), "sha256": res.metadata.get("fmu_sha256"),
                       "interface": res.metadata.get("fmu_interface"), "solver": res.metadata.get("solver"),
                       "fmi_version": res.metadata.get("fmi_version")},
               "seed": seed, "filters": filters_json, "t_window_s": list(window), "sample_rate_hz": fs, "note": note}
    arrays = {"t_s": res.t_s, "error_with": res.error_with, "t_window": res.t_window,
              "e_window_without": res.e_window_without, "e_window_with": res.e_window_with}
    return summary, arrays
