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
     "source": "fmu" | "from data", "fmu": {...} | null, "seed", "filters", "note",
     "filter_selection", "joint_filters": {AXIS: {"filters", "p2p_with", "change_percent",
                                                  "design_stage_p2p_with", "lower"} or "not_run"}}

``joint_filters``: the peak filters tuned in the controllers' own problem
(``controllers.designed_window_lines = "joint"``) scanned in place of the design stage's on their
axis, the same experiment and baseline.

``verification.npz``: ``t_s``, ``error_with`` (n_axes, n_t) the scan's error records with the
filters, ``t_window`` and ``e_window_without`` / ``e_window_with`` in the compared window.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import SpecificationError

__all__ = ["EXPLAIN_ABOVE_POINTS", "PlantVerification", "explain_difference", "verify_on_plant"]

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
