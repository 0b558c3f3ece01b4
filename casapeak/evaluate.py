"""Evaluation of a design: eq. (30) in the frequency domain and in time, Table-1 rows, closed-loop poles.

Eq. (30): ``e_opt = (I + P F C)^-1 (I + P C) e = T e``. Two estimates of the error with the peak
filters in the loop, from the error record ``e`` measured without them:

- **steady state** (the paper's): the FFT of the constant-velocity window (rectangular, taken as
  one period of a periodic signal), multiplied bin by bin by ``T(j w)`` evaluated exactly at the
  bin frequencies (plant from its state space with the loop delay, controllers and filters from
  their blocks; ``T(0) = I`` because ``F(0) = 1``), inverse FFT. This assumes the filter has
  reached steady state, which takes a time of order ``1 / (rho w0)``, and that the window holds
  a whole number of periods of the lines (else the periodic extension jumps at the window's
  ends and ``T`` acts on that jump; choose the window length accordingly, e.g. 10 periods).
  ``T`` is evaluated as ``Fd (Fd + P C Fn)^-1 (I + P C)``, never dividing by ``Fd``.
- **time domain**: the record filtered by a realisation of ``T`` (``casapeak.loop.apply_error_filter``,
  the linearised closed loop with a Pade delay), the filters switched on at ``switch_on_s``
  (default the start of the record), so the build-up transient is included.

Peak-to-peak per axis in the window, with the percentage change, as the rows of the paper's Table 1.
Stability beyond the sufficient conditions of the design: the eigenvalues of the full closed loop
with the filters (``casapeak.loop.closed_loop``; the design grid stops at 500 Hz, the plant's
modes may not).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import DataError, DimensionError, GridError, SpecificationError
from casapeak.frd import FRD

__all__ = ["peak_filters_from_params", "filter_parts", "error_transfer", "transfer_at", "steady_state_error",
           "Table1Row", "peak_to_peak", "Evaluation", "whole_periods_window", "evaluate_design"]


def peak_filters_from_params(params: Mapping[str, Sequence[Mapping[str, float]]]):
    """``{axis: [PeakFilter, ...]}`` from ``{axis: [{'freq_hz', 'rho', 'eta'}, ...]}`` (design results).

    Parameters
    ----------
    params : {axis: [{'freq_hz', 'rho', 'eta'}, ...]}
        Filter frequency (Hz) and dampings per filter.
    """
    from casapeak.controllers import PeakFilter

    return {a: [PeakFilter(p["freq_hz"], p["rho"], p["eta"]) for p in plist] for a, plist in params.items()}


def filter_parts(filters: Mapping[str, Sequence], axes: Sequence[str], omega: np.ndarray):
    """Diagonal numerators and denominators ``Fn``, ``Fd`` of the filters, each ``(n, n_freq)``.

    Axes without filters get ``Fn = Fd = 1``; several filters per axis multiply.

    Parameters
    ----------
    filters : {axis: [PeakFilter, ...]}
        The peak filters of each filtered axis (in series with its controller).
    axes : sequence of str
        Axis order of the rows.
    omega : ndarray (n_freq,)
        Frequencies, rad/s.
    """
    w = np.asarray(omega, dtype=float)
    unknown = [a for a in filters if a not in axes]
    if unknown:
        raise SpecificationError(f"filters for unknown axes {unknown}; axes are {list(axes)}")
    Fn = np.ones((len(axes), w.size), dtype=complex)
    Fd = np.ones((len(axes), w.size), dtype=complex)
    for i, a in enumerate(axes):
        for f in filters.get(a, []) or []:
            nr, ni = f.numerator_response(w)
            dr, di = f.denominator_response(w)
            Fn[i] *= nr + 1j * ni
            Fd[i] *= dr + 1j * di
    return Fn, Fd


def _error_transfer_arrays(P: np.ndarray, Cd: np.ndarray, Fn: np.ndarray, Fd: np.ndarray) -> np.ndarray:
    """``T = (I + P F C)^-1 (I + P C) = Fd (Fd + P C Fn)^-1 (I + P C)`` per frequency, never dividing by Fd.

    With ``F = Fn / Fd`` and ``C`` diagonal, ``I + P C F = (Fd + P C Fn) Fd^-1``. ``P`` (n, n, k),
    ``Cd``, ``Fn``, ``Fd`` the diagonals (n, k). At ``w0`` with ``eta = 0`` the filtered row is 0.
    """
    n = P.shape[0]
    PC = P * Cd[None, :, :]
    I = np.eye(n)[:, :, None]
    Dd = np.zeros_like(P)
    Dd[np.arange(n), np.arange(n)] = Fd
    M = Dd + PC * Fn[None, :, :]
    X = np.linalg.solve(np.moveaxis(M, -1, 0), np.moveaxis(I + PC, -1, 0))
    return np.moveaxis(X, 0, -1) * Fd[:, None, :]


def error_transfer(P: FRD, C: FRD, filters: Mapping[str, Sequence]) -> FRD:
    """``T = (I + P F C)^-1 (I + P C)`` (eq. 30) on ``P``'s grid; ``F`` in series with ``C`` per axis.

    Parameters
    ----------
    P : FRD (n x n)
        Plant with the loop delay; its outputs name the axes.
    C : FRD (n x n)
        Diagonal controllers on the same grid.
    filters : {axis: [PeakFilter, ...]}
        The peak filters of each filtered axis (in series with its controller).
    """
    if P.shape[0] != P.shape[1] or C.shape != P.shape:
        raise DimensionError(f"P and C must be square of the same size; got {P.shape} and {C.shape}")
    Fn, Fd = filter_parts(filters, list(P.outputs), P.omega)
    T = _error_transfer_arrays(P.response, C.diagonal_elements(), Fn, Fd)
    return FRD(P.omega, T, P.outputs, P.outputs, {"kind": "eq30 error transfer"})


def transfer_at(plant_abcd, controllers, filters: Mapping[str, Sequence], omega: np.ndarray,
                delay_s: float | None = None) -> np.ndarray:
    """``T(j omega)`` (n, n, n_freq) from the plant's state space (first n inputs/outputs = the axes).

    Parameters
    ----------
    plant_abcd : dict with A, B, C, D
        Linear plant; its first n inputs and outputs are the axes, in ``controllers.axis_order``.
    controllers : ControllerSet
    filters : {axis: [PeakFilter, ...]}
        The peak filters of each filtered axis (in series with its controller).
    omega : ndarray (n_freq,)
        Frequencies, rad/s.
    delay_s : float, optional
        Loop delay at the plant's inputs, s (default ``casapeak.loop.LOOP_DELAY_S``).
    """
    from casapeak.loop import LOOP_DELAY_S

    delay = LOOP_DELAY_S if delay_s is None else delay_s
    axes = list(controllers.axis_order)
    n = len(axes)
    w = np.asarray(omega, dtype=float)
    A, B, Cm, D = (np.asarray(plant_abcd[k], dtype=float) for k in ("A", "B", "C", "D"))
    P = FRD.from_state_space(A, B[:, :n], Cm[:n], D[:n, :n], w, input_delay_s=delay).response
    Fn, Fd = filter_parts(filters, axes, w)
    return _error_transfer_arrays(P, np.asarray(controllers.frequency_responses(w)), Fn, Fd)


def _window(t: np.ndarray, t_window_s) -> np.ndarray:
    t0, t1 = (float(x) for x in t_window_s)
    if not t0 < t1:
        raise SpecificationError(f"t_window_s must be (start, end) with start < end; got {t_window_s!r}")
    m = (t >= t0) & (t <= t1)
    if m.sum() < 8:
        raise SpecificationError(f"the window {t_window_s} s holds {int(m.sum())} samples; need at least 8")
    return m


def _check_records(t_s, e, n_axes: int):
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(e, dtype=float)
    if t.ndim != 1 or x.shape != (n_axes, t.size):
        raise DimensionError(f"e must have shape (n_axes, n_t) = ({n_axes}, {t.size}); got {x.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t))):
        raise DataError("error records contain NaN/inf")
    dt = np.diff(t)
    if np.any(dt <= 0) or not np.allclose(dt, dt[0], rtol=1e-6, atol=0):
        raise GridError("t_s must be strictly increasing and uniform")
    return t, x, float(dt[0])


def _records_in_window(t_s, e, t_window_s, n_axes: int, filters: Mapping[str, Sequence], whole_periods: bool):
    """The checked records and the window both estimates of eq. (30) use.

    Returns ``(t, e, t_window_s, mask)``: times (s), errors ``(n_axes, n_t)``, the window (s),
    shortened to whole periods of the lowest filter frequency where ``whole_periods`` asks for
    it, and the mask of its samples.
    """
    t, x, dt = _check_records(t_s, e, n_axes)
    freqs = [f.freq_hz for fl in filters.values() for f in (fl or [])]
    if whole_periods and freqs:
        t_window_s = whole_periods_window(t_window_s, min(freqs), dt)
    return t, x, t_window_s, _window(t, t_window_s)


def _build_up_times_s(filters: Mapping[str, Sequence]) -> dict[str, float]:
    """Per axis with filters: the slowest filter's build-up time ``1 / (rho 2 pi f)``, s."""
    return {a: max(1.0 / (f.rho * 2 * np.pi * f.freq_hz) for f in fl) for a, fl in filters.items() if fl}


def steady_state_error(t_s, e, t_window_s, transfer) -> np.ndarray:
    """Eq. (30) on the window's FFT bins: ``irfft(T(bins) rfft(e_window))``, shape (n_axes, n_window).

    ``transfer(omega_rad_s) -> (n, n, n_bins)``; called on the positive bins (DC gets ``I``).

    Parameters
    ----------
    t_s : array_like (n_t,)
        Uniform time base, s.
    e : array_like (n_axes, n_t)
        Error records without filters (m, rad).
    t_window_s : (float, float)
        The window, s (taken as one period).
    transfer : callable
        ``omega (rad/s) -> T (n, n, n_bins)``, e.g. :func:`transfer_at`.
    """
    e = np.asarray(e, dtype=float)
    t, x, dt = _check_records(t_s, e, e.shape[0])
    m = _window(t, t_window_s)
    seg = x[:, m]
    n_t = seg.shape[1]
    X = np.fft.rfft(seg, axis=1)
    f = np.fft.rfftfreq(n_t, dt)
    T = np.empty((x.shape[0], x.shape[0], f.size), dtype=complex)
    T[:, :, 0] = np.eye(x.shape[0])
    T[:, :, 1:] = transfer(2 * np.pi * f[1:])
    Y = np.einsum("ijk,jk->ik", T, X)
    return np.fft.irfft(Y, n=n_t, axis=1)


@dataclass
class Table1Row:
    """One row pair of Table 1 for one estimate: peak-to-peak without and with the filters.

    Attributes
    ----------
    estimate : str
        How the "with" row was estimated.
    p2p_without, p2p_with : {axis: float}
        Peak-to-peak error per axis without and with the filters (m, rad).
    """

    estimate: str
    p2p_without: dict[str, float]
    p2p_with: dict[str, float]

    @property
    def change_percent(self) -> dict[str, float]:
        return {a: 100.0 * (self.p2p_with[a] - v) / v if v > 0 else float("nan") for a, v in self.p2p_without.items()}

    def format(self) -> str:
        axes = list(self.p2p_without)
        head = "axis      " + " ".join(f"{a:>11s}" for a in axes)
        r0 = "w/o F     " + " ".join(f"{self.p2p_without[a]:11.3e}" for a in axes)
        r1 = "w/ F      " + " ".join(f"{self.p2p_with[a]:11.3e}" for a in axes)
        r2 = "change %  " + " ".join(f"{self.change_percent[a]:+11.2f}" for a in axes)
        return f"[{self.estimate}]\n{head}\n{r0}\n{r1}\n{r2}"


def peak_to_peak(x: np.ndarray) -> np.ndarray:
    """``max - min`` along the last axis.

    Parameters
    ----------
    x : ndarray (..., n_t)
        Records.
    """
    return np.max(x, axis=-1) - np.min(x, axis=-1)


@dataclass
class Evaluation:
    """Eq. (30) in the frequency and the time domain, and the closed-loop poles with the filters.

    Attributes
    ----------
    axes : tuple of str
    t_window_s : (float, float)
        First and last sample time of the compared window, s.
    steady_state, time_domain : Table1Row, Table1Row or None
        The rows of eq. (30) in steady state and of the time-domain estimate.
    e_window, e_steady_state, e_time_domain : ndarray (n_axes, n_window)
        The error in the window without filters, and its two estimates with them (m, rad).
    t_window : ndarray (n_window,)
        Sample times of the window, s.
    closed_loop_stable, max_real_part_1_s : bool, float
        The full closed loop with the filters: stable, and its largest pole real part, 1/s.
    least_damped_poles : list of (freq_hz, zeta, real_1_s)
    build_up_time_s : {axis: float}
        ``1 / (rho w0)`` of each axis's slowest filter, s.
    """

    axes: tuple[str, ...]
    t_window_s: tuple[float, float]
    steady_state: Table1Row
    time_domain: Table1Row | None
    e_window: np.ndarray = field(repr=False)
    e_steady_state: np.ndarray = field(repr=False)
    e_time_domain: np.ndarray | None = field(repr=False)
    t_window: np.ndarray = field(repr=False)
    closed_loop_stable: bool | None = None
    max_real_part_1_s: float | None = None
    least_damped_poles: list = field(default_factory=list)
    build_up_time_s: dict = field(default_factory=dict)

    def format(self) -> str:
        parts = [self.steady_state.format()]
        if self.time_domain is not None:
            parts.append(self.time_domain.format())
        if self.closed_loop_stable is not None:
            parts.append(f"closed loop with filters: stable={self.closed_loop_stable}, max Re(pole) = "
                         f"{self.max_real_part_1_s:.4g} 1/s; least damped: " +
                         ", ".join(f"{f:.4g} Hz zeta={z:.3g}" for f, z, _ in self.least_damped_poles[:4]))
        if self.build_up_time_s:
            parts.append("filter build-up 1/(rho w0): " + ", ".join(f"{a}: {v:.3g} s" for a, v in self.build_up_time_s.items()))
        return "\n".join(parts)


def whole_periods_window(t_window_s, freq_hz: float, dt_s: float) -> tuple[float, float]:
    """The window (first and last sample times) shortened at its end so that its samples span a
    whole number of periods of ``freq_hz`` (``n_samples dt = k / freq_hz``, to the nearest sample).

    Parameters
    ----------
    t_window_s : (float, float)
        The window, s.
    freq_hz : float
        The frequency whose periods the window spans, Hz.
    dt_s : float
        Sample time, s.
    """
    t0, t1 = (float(x) for x in t_window_s)
    k = int(np.floor((t1 - t0 + dt_s) * freq_hz + 1e-6))
    if k < 1:
        raise SpecificationError(f"the window {t_window_s} s is shorter than one period of {freq_hz:g} Hz: lengthen "
                                 "scan.constant_velocity_s (scan.constant_velocity_window_s for measured records) "
                                 "or give a higher design.peak_frequency_hz")
    n = int(round(k / freq_hz / dt_s))
    return t0, t0 + (n - 1) * dt_s + 0.5 * dt_s


def evaluate_design(t_s, e, t_window_s, plant_abcd, controllers, filters: Mapping[str, Sequence],
                    time_domain: bool = True, switch_on_s: float | None = None, delay_s: float | None = None,
                    pade_order: int = 3, poles: bool = True, whole_periods: bool = True) -> Evaluation:
    """Table-1 rows by eq. (30) (steady state) and in time (with build-up), plus closed-loop poles.

    Parameters
    ----------
    t_s : array_like (n_t,)
        Uniform time base, s.
    e : array_like (n_axes, n_t)
        The scan's error records without peak filters, axes in ``controllers.axis_order``.
    t_window_s : (float, float)
        Constant-velocity window, s.
    plant_abcd : dict with A, B, C, D (e.g. ``fmus.stage_model.linear_model()``)
    controllers : ControllerSet
    filters : {axis: [PeakFilter, ...]}
    time_domain : bool
        Also estimate in time (the build-up included).
    switch_on_s : float, optional
        Time at which the filters are switched on for the time-domain estimate (default ``t_s[0]``).
    delay_s : float, optional
        Loop delay, s (default ``casapeak.loop.LOOP_DELAY_S``).
    pade_order : int
        Order of the Pade approximation of the delay in time.
    poles : bool
        Also compute the closed-loop poles with the filters.
    whole_periods : bool
        Shorten the window's end to a whole number of periods of the lowest filter frequency
        (the steady-state estimate treats the window as one period; see module docstring). Both
        estimates and the "without" row use the same window.
    """
    from casapeak.loop import LOOP_DELAY_S, apply_error_filter, closed_loop

    delay = LOOP_DELAY_S if delay_s is None else delay_s
    axes = tuple(controllers.axis_order)
    t, x, t_window_s, m = _records_in_window(t_s, e, t_window_s, len(axes), filters, whole_periods)
    e_ss = steady_state_error(t, x, t_window_s, lambda w: transfer_at(plant_abcd, controllers, filters, w, delay))
    p0 = dict(zip(axes, peak_to_peak(x[:, m])))
    ss = Table1Row("eq. (30), steady state (FFT of the window)", p0, dict(zip(axes, peak_to_peak(e_ss))))
    td_row, e_td = None, None
    if time_domain:
        t_on = t[0] if switch_on_s is None else float(switch_on_s)
        k_on = int(np.searchsorted(t, t_on))
        if k_on >= t.size - 1 or t[k_on] > t[m][0]:
            raise SpecificationError(f"switch_on_s = {t_on} must lie before the window start {t[m][0]} s")
        y = apply_error_filter(t[k_on:], x[:, k_on:], plant_abcd, controllers, filters, delay_s=delay,
                               pade_order=pade_order)
        full = x.copy()
        full[:, k_on:] = y
        e_td = full[:, m]
        td_row = Table1Row(f"time domain, filters on at {t_on:.3g} s (linearised loop, Pade {pade_order})", p0,
                           dict(zip(axes, peak_to_peak(e_td))))
    ev = Evaluation(axes=axes, t_window_s=(float(t[m][0]), float(t[m][-1])), steady_state=ss, time_domain=td_row,
                    e_window=x[:, m], e_steady_state=e_ss, e_time_domain=e_td, t_window=t[m])
    ev.build_up_time_s = _build_up_times_s(filters)
    if poles:
        cl = closed_loop(plant_abcd, controllers, filters, delay, pade_order)
        ev.closed_loop_stable = cl.is_stable
        ev.max_real_part_1_s = cl.max_real_part
        table = sorted(cl.pole_table(), key=lambda r: r[1])
        ev.least_damped_poles = [r for r in table if r[0] > 0][:8]
    return ev


def evaluate_design_frd(t_s, e, t_window_s, P: FRD, controllers, filters: Mapping[str, Sequence],
                        whole_periods: bool = True) -> Evaluation:
    """Eq. (30) from a plant FRD alone (no state space: a measured or identified plant).

    ``P`` is the plant with its loop delay on its own grid; at FFT bins outside that grid the
    error transfer is taken as ``I`` (the peak filters act well inside it, where ``F ~ 1`` no
    longer holds). There is no time-domain estimate and no closed-loop pole table.
    """
    axes = tuple(controllers.axis_order)
    t, x, t_window_s, m = _records_in_window(t_s, e, t_window_s, len(axes), filters, whole_periods)

    def transfer(w):
        T = np.repeat(np.eye(len(axes), dtype=complex)[:, :, None], w.size, axis=2)
        inside = (w >= P.omega[0]) & (w <= P.omega[-1])
        if inside.any():
            wi = w[inside]
            Pi = P.interpolate(wi).response
            Fn, Fd = filter_parts(filters, axes, wi)
            T[:, :, inside] = _error_transfer_arrays(Pi, np.asarray(controllers.frequency_responses(wi)), Fn, Fd)
        return T

    e_ss = steady_state_error(t, x, t_window_s, transfer)
    p0 = dict(zip(axes, peak_to_peak(x[:, m])))
    ss = Table1Row("eq. (30), steady state (FFT of the window, plant FRD)", p0, dict(zip(axes, peak_to_peak(e_ss))))
    ev = Evaluation(axes=axes, t_window_s=(float(t[m][0]), float(t[m][-1])), steady_state=ss, time_domain=None,
                    e_window=x[:, m], e_steady_state=e_ss, e_time_domain=None, t_window=t[m])
    ev.build_up_time_s = _build_up_times_s(filters)
    return ev
