"""The scanned axis's window error as the objective of preset "designed" (``controllers.designed_objective = "window"``).

The peak filters' window condition (:mod:`casapeak.design.window`) predicts the window error for
new filters from a record measured without them. For new *controllers* the record is one
measured with other controllers ``C_old``; eq. (30) generalised to a change of the loop ``L_old
-> L_new`` of the scanned axis (diagonal loops, the other axes unchanged) reads, per frequency,

    e_new = (1 + L_old) / (1 + L_new) e_old.

Two uses of it, both on the scanned axis only:

- the **objective** (smooth): the window's error energy predicted on the tuning grid,
  ``J(L) = sum_k W_k / |1 + L(j w_k)|^2`` with ``W_k = sum |E_old(f_b)|^2 |1 + L_old(j 2 pi f_b)|^2``
  over the window's DFT bins ``f_b`` nearest to ``w_k`` (Parseval: the energy of the window's
  samples, its steady-state part). ``W`` is fixed data, so ``J`` is a smooth function of the
  loop's real and imaginary parts; IPOPT minimises it, and the convex-concave procedure of
  :mod:`casapeak.controllers.designed_cccp` majorises it (``|1 + L| >= t`` with ``t`` the
  tangent-plane bound, ``1/t^2`` convex for ``t > 0``);
- the **choice criterion** among the solvers' candidate answers (and the start point): the
  window's predicted peak-to-peak, the record put through ``(1 + L_old)/(1 + L_new)`` in time
  (the whole record from the scan's start, so that the acceleration's transient is carried
  through the new loop). The ratio is evaluated at the transform's bins themselves from the
  plant's and the controllers' responses there; interpolating it from the tuning grid instead is
  not enough: the acceleration's error (~300 um on the springs plant ``fmus/twomass_fmi2.fmu``
  against ~2 um in the window) leaks microns into the window through the smallest error of the
  ratio below the grid.

The product is taken by a damped transform, as the peak filters' window condition does
(:mod:`casapeak.design.window`): the record ``x[n] exp(-sigma t_n)`` is transformed with
``L >= 2 N`` points, the ratio evaluated at ``s_k = sigma + j omega_k`` (right of the imaginary
axis, where the plant's state space and the controllers' transfer functions are known), and the
product transformed back and multiplied by ``exp(sigma t_n)``. With ``exp(-sigma L dt)`` =
:data:`casapeak.design.window.ALIAS_LEVEL` the circular wrap-around is at that level relative,
so the prediction is the causal linear one for slow closed loops too. A plain zero-padded
transform (``sigma = 0``) is not: its wrap-around is the ratio's impulse response beyond the
padding, and on the springs plant an answer with a closed-loop pole at -0.48 1/s was predicted
at 0.101 um with its peak filter where the FMU measured 0.782 um (the damped transform: 0.796
um); tuned on that prediction, the window objective preferred slow loops whose tails it could not
see. Where the plant has no state space (its FRD alone, known on the imaginary axis only) the
transform is undamped (:attr:`WindowTarget.damping_1_s` 0, the DC bin at a thousandth of the bin
spacing: the limit ``ki_old / ki_new`` of two loops with integral action) and the prediction
holds for closed loops that settle within the record.

With ``controllers.designed_window_lines = "left"`` both uses leave out the disturbance lines the
peak filters take afterwards (``lines_hz``: their least-squares sines removed from the window,
:func:`line_basis`; :func:`casapeak.controllers.designed.lines_left_to_filters`): the filters are
designed on the new controllers, so the controllers are asked for the rest of the window's error.

The reference record comes from a scan (the study's own experiment, :func:`casapeak.study.context.scan_call`)
with the controllers of the integral-gain objective, which are designed first: the window objective
costs one more tuning and one scan. Those controllers are also a start of the window objective's
IPOPT runs (corners free and fixed) beside the rule's, and a candidate themselves
(:attr:`WindowTarget.reference_point`): the answer is never predicted worse than the record it
was tuned from.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import ConfigError, DataError, DimensionError

__all__ = ["WindowTarget", "window_target", "reference_record"]

TWO_PI = 2.0 * math.pi


@dataclass
class WindowTarget:
    """The scanned axis's reference record and the data of both uses (module docstring).

    Attributes
    ----------
    axis : str
    omega : ndarray (K,)
        The tuning grid, rad/s.
    return_old : ndarray of complex (K,)
        ``1 + L_old`` on the tuning grid.
    weight : ndarray (K,)
        ``W_k`` of the objective, m^2 (rad^2) per grid point.
    record : ndarray (N,)
        The axis's error with ``C_old`` from the scan's start, m (rad).
    dt_s : float
        Sample period, s.
    window : slice
        The constant-velocity window's samples in ``record``.
    plant_bins : ndarray of complex (n_fft // 2 + 1,)
        ``P_ii`` (loop delay included) at :attr:`s_bins`.
    controller_old_bins : ndarray of complex (n_fft // 2 + 1,)
        ``C_old`` at :attr:`s_bins`.
    damping_1_s : float
        ``sigma`` of the damped transform, 1/s (module docstring; 0: undamped).
    lines_hz : tuple of float
        Disturbance lines left to the peak filters: the criterion is the peak-to-peak of the window
        with their sines removed (least squares, :meth:`line_free`); empty: the whole error.
    loop_filters : tuple of PeakFilter
        Nominal peak filters in the loop while the controllers are tuned (not part of them): the
        prediction is that of ``C F``; the rows hold for ``C`` alone, as the design stage's
        pre-condition asks (``controllers.designed_window_lines = "filtered"``).
    reference_point : tuple, optional
        The record's own controllers as a point of the tuning problem, ``(gains, wd, wlp, f_c)``
        (corners rad/s, crossover Hz): IPOPT starts from it as well as from the rule's start, and it
        is a candidate itself (:func:`casapeak.controllers.designed.design_axis`).
    joint : bool
        The :attr:`loop_filters`' ``rho`` are variables of the tuning itself: they start there, and
        the loop with them must meet the paper's circle (20) and the Gershgorin band (21) too
        (``controllers.designed_window_lines = "joint"``: the peak filters designed in the
        controllers' own problem, :func:`casapeak.controllers.designed.solve_ipopt`).
    """

    axis: str
    omega: np.ndarray = field(repr=False)
    return_old: np.ndarray = field(repr=False)
    weight: np.ndarray = field(repr=False)
    record: np.ndarray = field(repr=False)
    dt_s: float
    window: slice
    plant_bins: np.ndarray = field(repr=False, default=None)
    controller_old_bins: np.ndarray = field(repr=False, default=None)
    damping_1_s: float = 0.0
    lines_hz: tuple = ()
    loop_filters: tuple = ()
    joint: bool = False
    reference_point: tuple | None = None

    def __post_init__(self):
        t = np.arange(self.record.size) * self.dt_s
        self._E = np.fft.rfft(self.record * np.exp(-self.damping_1_s * t), self.n_fft)
        self._undamp = np.exp(self.damping_1_s * t[self.window])
        self._Q = None   # the lines' basis over the whole window, built on first use (line_free)
        if self.plant_bins is None or self.plant_bins.shape != self._E.shape:
            raise DimensionError(f"window objective: the plant at the {self._E.size} DFT bins is needed")

    @property
    def n_fft(self) -> int:
        """The zero-padded transform's length (at least twice the record)."""
        return bins_length(self.record.size)

    @property
    def s_bins(self) -> np.ndarray:
        """Where the transform's bins sit in the s-plane, ``sigma + j omega_k`` (1/s; undamped, the
        DC bin at a thousandth of the spacing, module docstring)."""
        return s_bins(self.record.size, self.dt_s, self.damping_1_s)

    @property
    def p2p_old(self) -> float:
        """Peak-to-peak of the record in the window (with ``C_old``), m (rad)."""
        return float(np.ptp(self.record[self.window]))

    def energy(self, L) -> float:
        """The objective ``J(L) = sum W_k / |1 + L_k|^2`` (module docstring), m^2.

        Parameters
        ----------
        L : ndarray of complex (K,)
            The new loop on the tuning grid.
        """
        return float(np.sum(self.weight / np.abs(1.0 + np.asarray(L)) ** 2))

    def predicted_window(self, controller) -> np.ndarray:
        """The window's samples predicted for the new controller (module docstring), m (rad).

        Parameters
        ----------
        controller : callable(s) -> complex ndarray
            ``C_new(s)`` at complex ``s`` (an :class:`~casapeak.controllers.AxisController`'s ``response_at``).
        """
        C = np.asarray(controller(self.s_bins), dtype=complex)
        if C.shape != self._E.shape:
            raise DimensionError(f"window prediction: the controller's response must have shape {self._E.shape}; "
                                 f"got {C.shape}")
        q = (1.0 + self.plant_bins * self.controller_old_bins) / (1.0 + self.plant_bins * C)
        e = np.fft.irfft(self._E * q, self.n_fft)[self.window]
        return e * self._undamp

    def predicted_p2p(self, controller) -> float:
        """Peak-to-peak of :meth:`predicted_window` with the lines removed (:meth:`line_free`), m (rad).

        Parameters
        ----------
        controller : callable(s) -> complex ndarray
            ``C_new(s)``.
        """
        return float(np.ptp(self.line_free(self.predicted_window(controller))))

    def line_projector(self, samples=None) -> np.ndarray:
        """``I - A (A^T A)^-1 A^T``, ``A`` the sines and cosines of :attr:`lines_hz` at the window's
        ``samples`` (default all): what is left of a window after the least-squares fit of the lines.

        Parameters
        ----------
        samples : ndarray of int, optional
            Indices in the window.
        """
        n = np.arange(self.n_window) if samples is None else np.asarray(samples)
        Q = line_basis(n * self.dt_s, self.lines_hz)
        return np.eye(n.size) - Q @ Q.T

    def line_free(self, window_samples) -> np.ndarray:
        """A window's samples with the lines' sines removed (least squares); unchanged without lines.

        Parameters
        ----------
        window_samples : ndarray (n_window,)
        """
        x = np.asarray(window_samples, dtype=float)
        if not self.lines_hz:
            return x
        if self._Q is None or self._Q.shape[0] != x.size:
            self._Q = line_basis(np.arange(x.size) * self.dt_s, self.lines_hz)
        return x - self._Q @ (self._Q.T @ x)

    def nlp_terms(self, fixed_bins, start_controller, f_max_hz: float = 300.0, max_samples: int = 400) -> dict:
        """The window's samples as a smooth function of the new loop, for IPOPT's objective.

        ``e_j = sum_b (Ac_jb Re X_b - As_jb Im X_b) + offset_j`` with ``X_b = E_b (1 + L_old,b) /
        (1 + G_b C_b)`` over the bins below ``f_max_hz`` (the inverse real DFT written out: cosines
        and sines, times the damped transform's ``exp(sigma t_j)``), at most ``max_samples`` window
        samples (evenly decimated); ``offset`` is what the bins above ``f_max_hz`` add with the
        start's controller (exact at the start; there both loops are small and the ratio near 1).

        Parameters
        ----------
        fixed_bins : ndarray of complex (n_bins,)
            The loop's fixed part at :attr:`s_bins` (the plant times the notches).
        start_controller : callable(s) -> complex ndarray
            The full controller at the start point.
        f_max_hz : float
            Highest bin carried as a variable term, Hz.
        max_samples : int
            Window samples at most.

        Returns
        -------
        dict
            ``s`` (complex, 1/s), ``G`` (complex), ``X_old`` (``E (1 + L_old)``, complex), ``Ac``,
            ``As`` (n_samples, n_kept), ``offset`` (n_samples,), ``samples`` (indices in the window),
            ``start`` (the samples at the start); with :attr:`lines_hz` the lines' sines are removed
            from every term (:meth:`line_projector` at the samples).
        """
        sb = self.s_bins
        keep = np.nonzero(sb.imag <= TWO_PI * f_max_hz)[0]
        step = max(1, int(math.ceil(self.n_window / max_samples)))
        n_idx = np.arange(self.window.start, self.window.stop, step)
        c = np.where(keep == 0, 1.0, 2.0) / self.n_fft
        theta = TWO_PI * np.outer(n_idx, keep) / self.n_fft
        undamp = np.exp(self.damping_1_s * n_idx * self.dt_s)[:, None]
        Ac, As = np.cos(theta) * c * undamp, np.sin(theta) * c * undamp
        X_old = self._E * (1.0 + self.plant_bins * self.controller_old_bins)
        full = self.predicted_window(start_controller)[(n_idx - self.window.start)]
        C0 = np.asarray(start_controller(sb[keep]), dtype=complex)
        X0 = X_old[keep] / (1.0 + self.plant_bins[keep] * C0)   # the full controller on the plant alone
        low = Ac @ X0.real - As @ X0.imag
        # the lines' sines removed (a linear map of the samples)
        proj = self.line_projector(n_idx - self.window.start)
        return {"s": sb[keep], "G": fixed_bins[keep], "X_old": X_old[keep], "Ac": proj @ Ac, "As": proj @ As,
                "offset": proj @ (full - low), "samples": n_idx - self.window.start, "start": proj @ full}

    @property
    def n_window(self) -> int:
        """Samples in the window."""
        return self.window.stop - self.window.start


def line_basis(t_s, lines_hz) -> np.ndarray:
    """An orthonormal basis ``(n, 2 n_lines)`` of the lines' sines and cosines at the times ``t_s``
    (``(n, 0)`` without lines): ``x - Q Q^T x`` is ``x`` with the lines' least-squares fit removed.

    Parameters
    ----------
    t_s : ndarray (n,)
        Times, s.
    lines_hz : sequence of float
        The lines, Hz.
    """
    t = np.asarray(t_s, dtype=float)
    if not len(lines_hz):
        return np.zeros((t.size, 0))
    A = np.column_stack([f(TWO_PI * fl * t) for fl in lines_hz for f in (np.sin, np.cos)])
    Q, _ = np.linalg.qr(A)
    return Q


def bins_length(n: int) -> int:
    """The zero-padded DFT length for a record of ``n`` samples: the power of two >= ``2 n``.

    Parameters
    ----------
    n : int
        Samples in the record.
    """
    return int(2 ** math.ceil(math.log2(2 * n)))


def s_bins(n: int, dt_s: float, damping_1_s: float = 0.0) -> np.ndarray:
    """The bins of :func:`bins_length`'s transform in the s-plane, ``sigma + j omega_k`` (1/s);
    undamped (``sigma = 0``) the DC bin at a thousandth of the spacing (module docstring).

    Parameters
    ----------
    n : int
        Samples in the record.
    dt_s : float
        Sample period, s.
    damping_1_s : float
        ``sigma``, 1/s.
    """
    f = np.fft.rfftfreq(bins_length(n), dt_s)
    if damping_1_s == 0:
        f[0] = 1e-3 * f[1]
    return damping_1_s + 1j * TWO_PI * f


def damping_for(n: int, dt_s: float) -> float:
    """``sigma`` of the damped transform for a record of ``n`` samples: ``exp(-sigma L dt)`` =
    :data:`casapeak.design.window.ALIAS_LEVEL`, ``L`` = :func:`bins_length` (module docstring), 1/s.

    Parameters
    ----------
    n : int
        Samples in the record.
    dt_s : float
        Sample period, s.
    """
    from casapeak.design.window import ALIAS_LEVEL

    return -math.log(ALIAS_LEVEL) / (bins_length(n) * dt_s)


def window_target(axis: str, omega, L_old, t_s, e, t_window_s, plant, controller_old, lines_hz=(),
                  loop_filters=(), joint: bool = False, damped: bool = True, reference_point=None) -> WindowTarget:
    """The :class:`WindowTarget` of ``axis`` from a record measured with the loop ``L_old``.

    Parameters
    ----------
    axis : str
        The scanned axis.
    omega : array_like (K,)
        The tuning grid, rad/s, increasing.
    L_old : array_like of complex (K,)
        The scanned axis's loop with the record's controllers on the grid.
    t_s : array_like (N,)
        Uniform time base of the record, s.
    e : array_like (N,)
        The scanned axis's error, m (rad).
    t_window_s : (float, float)
        The constant-velocity window, s.
    plant : callable(s) -> complex ndarray
        The scanned axis's ``P_ii(s)`` with the loop delay, at complex ``s`` (1/s); on the imaginary
        axis only where ``damped`` is false.
    controller_old : callable(s) -> complex ndarray
        The record's controller ``C_old(s)``.
    lines_hz : sequence of float
        Disturbance lines left to the peak filters (:attr:`WindowTarget.lines_hz`), Hz.
    loop_filters : sequence of PeakFilter
        Nominal peak filters in the loop while tuning (:attr:`WindowTarget.loop_filters`).
    joint : bool
        Their ``rho`` tuned with the controllers (:attr:`WindowTarget.joint`).
    damped : bool
        The damped transform (module docstring); false where ``plant`` is known on the imaginary
        axis only.
    reference_point : tuple, optional
        ``C_old`` as a point of the tuning problem (:attr:`WindowTarget.reference_point`).
    """
    if joint and not loop_filters:
        raise ConfigError("window objective: the joint design needs the peak filters' start (loop_filters)")
    w = np.asarray(omega, dtype=float)
    L_old = np.asarray(L_old, dtype=complex)
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(e, dtype=float)
    if w.ndim != 1 or L_old.shape != w.shape:
        raise DimensionError(f"window objective: L_old must have the grid's shape {w.shape}; got {L_old.shape}")
    if t.ndim != 1 or x.shape != t.shape or t.size < 16:
        raise DimensionError(f"window objective: the record and its time base must be 1-D of one length >= 16; "
                             f"got {x.shape} and {t.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(L_old))):
        raise DataError("window objective: the record or the reference loop holds NaN/inf")
    dt = float(t[1] - t[0])
    idx = np.nonzero((t >= t_window_s[0] - 0.5 * dt) & (t <= t_window_s[1] + 0.5 * dt))[0]
    if idx.size < 16:
        raise DataError(f"window objective: the window {tuple(t_window_s)} s holds {idx.size} samples; expected >= 16")
    window = slice(int(idx[0] - 0), int(idx[-1] + 1))
    # the objective's weight: the window's DFT power times |1 + L_old|^2 (the disturbance seen by
    # the loop), each bin added to the nearest grid point in log frequency; the mean is left out
    # (a constant offset has no peak-to-peak)
    seg = x[window] - np.mean(x[window])
    # the lines left to the peak filters are not the controllers' to reduce (the criterion's line_free)
    Q = line_basis(np.arange(seg.size) * dt, lines_hz)
    seg = seg - Q @ (Q.T @ seg)
    spec = np.fft.rfft(seg)
    f = np.fft.rfftfreq(seg.size, dt)[1:]
    power = (np.abs(spec[1:]) ** 2) * (2.0 / seg.size ** 2)
    lw = np.log(w / TWO_PI)
    ret_bins = 1.0 + (np.interp(np.log(f), lw, L_old.real) + 1j * np.interp(np.log(f), lw, L_old.imag))
    k = np.clip(np.searchsorted(lw, np.log(f)), 1, w.size - 1)
    k = np.where(np.abs(np.log(f) - lw[k - 1]) < np.abs(np.log(f) - lw[k]), k - 1, k)
    weight = np.bincount(k, weights=power * np.abs(ret_bins) ** 2, minlength=w.size)
    sigma = damping_for(x.size, dt) if damped else 0.0
    sb = s_bins(x.size, dt, sigma)
    return WindowTarget(axis, w, 1.0 + L_old, weight, x.copy(), dt, window,
                        np.asarray(plant(sb), dtype=complex), np.asarray(controller_old(sb), dtype=complex),
                        sigma, tuple(float(f) for f in lines_hz), tuple(loop_filters), bool(joint),
                        None if reference_point is None else tuple(reference_point))


def reference_record(study, controllers, crossover_hz: float):
    """The study's scan (:func:`casapeak.study.context.scan_call`) run with ``controllers``: ``(t_s,
    error (n_axes, N), axes, window (s), settle_s)``.

    ``settle_s`` is the scan's settle time, which sets where the window starts: resolved here from
    the reference controllers' crossover where ``auto``, it is kept for the study's own scans of the
    tuned controllers (:func:`casapeak.study.context.scan_setup` reads it from the tuning's
    ``window_reference``), so that the scan measures the window the objective was tuned on (from
    another crossover the rule would move the window's start: 0.58 s at 11 Hz, 0.66 s at 9.7 Hz on
    the plant on springs, and the transient still decaying there is not the one predicted).

    Parameters
    ----------
    study : casapeak.pipeline.Study
        The running study (its controllers stage not yet written).
    controllers : ControllerSet
        The reference controllers ``C_old``.
    crossover_hz : float
        The scanned axis's crossover with them, Hz (the settle time ``auto`` is resolved from it,
        as :func:`casapeak.study.context.scan_setup` does from the controllers stage).
    """
    from casapeak.scan import run_scan
    from casapeak.study.context import fmu_work, scan_call

    sc_cfg = study.config.scan
    if sc_cfg.source != "fmu" or not sc_cfg.enabled:
        raise ConfigError("controllers.designed_objective = 'window' needs a scan of the FMU (scan.source = 'fmu', "
                          f"scan.enabled = true) for its reference record; got scan.source = {sc_cfg.source!r}, "
                          f"enabled = {sc_cfg.enabled!r}: use 'integral' or 'crossover' here")
    recipe = study.recipe
    sc = recipe.scan
    if sc.settle_s is None:
        # the controllers stage is not written yet: the settle time from these controllers' crossover
        sc = dataclasses.replace(sc, settle_s=min(sc.settle_for(float(crossover_hz)), 0.5 * sc.constant_velocity_s))
        study.recipe = dataclasses.replace(recipe, scan=sc)
    try:
        setpoint, kwargs = scan_call(study)
        kwargs["progress"] = False
        res = fmu_work(study, run_scan, study.fmu_path, controllers, setpoint, **kwargs)
    finally:
        study.recipe = recipe
    return (res.t_s, res.error, list(res.axes), tuple(float(v) for v in res.constant_velocity_window),
            float(sc.settle_s))
