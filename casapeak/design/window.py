"""The scan window's error with the peak filters: the condition the machine measures.

Eq. (30) and alpha are steady-state quantities: they cannot see that a filter slows the loop's
settling after the acceleration, which the constant-velocity window of the scan still holds on
plants with slow closed-loop modes. This module predicts the scanned axis's error in the window,
sample by sample, for any filter parameters, from the error record measured WITHOUT the filters.

With ``C`` and ``F`` diagonal and only axis ``i`` filtered, eq. (30) reads

    e_F = (I + P F C)^-1 (I + P C) e = [I + T (F - I)]^-1 e,     T = (I + P C)^-1 P C,

so on the filtered axis ``e_F,i = e_i / (1 + T_ii G_i)`` with ``G_i = F_i - 1``: one fixed,
stable transfer ``T_ii`` (the closed loop from the setpoint to the measured position, loop delay
included) and the filter, which alone depends on the design parameters. ``T_ii`` is taken in
time, as the impulse response of its first-order-hold discretisation at the scan's sample rate
(the record is interpolated linearly between samples, as in :func:`casapeak.loop.apply_error_filter`);
the filters are discretised by Tustin prewarped at ``f0``, as the verification scan runs them
(:meth:`casapeak.controllers.PeakFilter.discretise`).

The loop is solved on the whole record at once by a damped discrete Fourier transform: with
``z_k = r exp(2 pi j k / L)``, ``r > 1``, and ``L >= 2 N`` (N samples from the switch-on to the
window's end), the damped sequences ``x[n] r^-n`` of the record, of ``T_ii``'s impulse response
and of the answer are transformed, ``E_F(z_k) = E(z_k) / (1 + T(z_k) G(z_k))``, and transformed
back. For a stable closed loop with the filter the circular wrap-around is ``O(r^-L)``
(:data:`ALIAS_LEVEL`, relative), so the answer is the causal time-domain solution to that level,
for narrow and wide filters alike, in ``O(L log L)`` per point and per derivative.

The condition, per designed axis: the predicted peak-to-peak of the window with the filters is at
most ``max_ratio`` times the peak-to-peak without them. :class:`WindowLoop` evaluates it for one
point or a batch of points (numpy) and gives IPOPT the window samples and their exact Jacobian
(:func:`casapeak.design.window_nlp.solve_in_window`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import DataError, DimensionError, SpecificationError

__all__ = ["ALIAS_LEVEL", "WindowLoop", "window_loop", "tustin_biquads", "filter_response_z"]

#: Relative level ``r^-L`` of the damped transform's circular wrap-around (see module docstring).
ALIAS_LEVEL = 1e-10


def tustin_biquads(params: Sequence[Mapping[str, float]], dt_s: float) -> np.ndarray:
    """Each peak filter (eq. 1) by Tustin prewarped at its ``w0``: ``(n_filters, 2, 3)`` rows
    ``[b0, b1, b2]`` and ``[a0, a1, a2]`` of ``F(z) = (b0 + b1 z^-1 + b2 z^-2) / (a0 + a1 z^-1 + a2 z^-2)``.

    ``s = K (1 - z^-1) / (1 + z^-1)`` with ``K = w0 / tan(w0 dt / 2)`` maps ``s^2 + 2 zeta w0 s + w0^2``
    to ``(K^2 + 2 zeta w0 K + w0^2) + 2 (w0^2 - K^2) z^-1 + (K^2 - 2 zeta w0 K + w0^2) z^-2``.

    Parameters
    ----------
    params : sequence of {'freq_hz', 'rho', 'eta'}
        The filters of one axis, in series.
    dt_s : float
        Sample period, s.
    """
    out = np.empty((len(params), 2, 3))
    for j, p in enumerate(params):
        w0 = 2 * np.pi * float(p["freq_hz"])
        K = w0 / np.tan(w0 * dt_s / 2)
        for r, zeta in enumerate((float(p["rho"]), float(p["eta"]))):
            out[j, r] = (K * K + 2 * zeta * w0 * K + w0 * w0, 2 * (w0 * w0 - K * K), K * K - 2 * zeta * w0 * K + w0 * w0)
    return out


def filter_response_z(biquads: np.ndarray, zinv: np.ndarray) -> np.ndarray:
    """``prod_j F_j(z)`` at the points whose inverse is ``zinv`` (any shape), from :func:`tustin_biquads`.

    Parameters
    ----------
    biquads : ndarray (n_filters, 2, 3)
    zinv : ndarray of complex
        ``z^-1`` at the evaluation points.
    """
    F = np.ones_like(zinv)
    for b, a in biquads:
        F = F * ((b[0] + zinv * (b[1] + zinv * b[2])) / (a[0] + zinv * (a[1] + zinv * a[2])))
    return F


@dataclass
class WindowLoop:
    """One filtered axis's loop without its filters, its error record and its window.

    Attributes
    ----------
    axis : str
    dt_s : float
        Sample period, s.
    record : ndarray (N,)
        The axis's error without filters, from the filters' switch-on to the window's end (m, rad).
    window : slice
        The window's samples in ``record``.
    impulse : ndarray (N,)
        Impulse response of ``T_ii`` (first-order hold), per sample.
    p2p_without : float
        Peak-to-peak of ``record[window]``.
    t0_s : float
        Time of ``record[0]`` (the switch-on), s.
    """

    axis: str
    dt_s: float
    record: np.ndarray = field(repr=False)
    window: slice
    impulse: np.ndarray = field(repr=False)
    p2p_without: float
    t0_s: float = 0.0

    def __post_init__(self):
        n = self.record.size
        self.n_fft = int(2 ** np.ceil(np.log2(2 * n)))
        # r^-L = ALIAS_LEVEL: the damping that makes the circular solution the causal one
        self.radius = float(ALIAS_LEVEL ** (-1.0 / self.n_fft))
        k = np.arange(self.n_fft // 2 + 1)
        self.zinv = np.exp(-2j * np.pi * k / self.n_fft) / self.radius
        self._damp = self.radius ** -np.arange(n)
        self._E = np.fft.rfft(self.record * self._damp, self.n_fft)
        self._T = np.fft.rfft(self.impulse * self._damp, self.n_fft)
        self._undamp = self.radius ** np.arange(self.window.start, self.window.stop)

    @property
    def n_window(self) -> int:
        return self.window.stop - self.window.start

    @property
    def t_window_s(self) -> tuple[float, float]:
        return (self.t0_s + self.window.start * self.dt_s, self.t0_s + (self.window.stop - 1) * self.dt_s)

    def _back(self, spectrum: np.ndarray) -> np.ndarray:
        """The window's samples of the sequence whose damped transform is ``spectrum`` (..., n_bins)."""
        x = np.fft.irfft(spectrum, self.n_fft, axis=-1)[..., self.window]
        return x * self._undamp

    def error(self, params: Sequence[Mapping[str, float]]) -> np.ndarray:
        """The window's error with the filters ``params`` switched on at ``t0_s`` (n_window,).

        Parameters
        ----------
        params : sequence of {'freq_hz', 'rho', 'eta'}
            The axis's filters, in series.
        """
        G = filter_response_z(tustin_biquads(params, self.dt_s), self.zinv) - 1.0
        return self._back(self._E / (1.0 + self._T * G))

    def ratio(self, params: Sequence[Mapping[str, float]]) -> float:
        """Peak-to-peak in the window with the filters over the one without.

        Parameters
        ----------
        params : sequence of {'freq_hz', 'rho', 'eta'}
        """
        return float(np.ptp(self.error(params)) / self.p2p_without)

    def batch_ratio(self, batch: Sequence[Sequence[Mapping[str, float]]], chunk: int = 32) -> np.ndarray:
        """:meth:`ratio` of many points (a list of parameter lists), in chunks.

        Parameters
        ----------
        batch : sequence of parameter lists
        chunk : int
            Points per transform (memory: ``chunk x L / 2`` complex numbers).
        """
        out = np.empty(len(batch))
        for s in range(0, len(batch), chunk):
            part = batch[s:s + chunk]
            G = np.stack([filter_response_z(tustin_biquads(p, self.dt_s), self.zinv) for p in part]) - 1.0
            x = self._back(self._E[None, :] / (1.0 + self._T[None, :] * G))
            out[s:s + len(part)] = np.ptp(x, axis=1) / self.p2p_without
        return out

    def error_and_jacobian(self, params: Sequence[Mapping[str, float]], wrt: Sequence[tuple[int, str]]):
        """The window's error and its derivatives with respect to the filter parameters ``wrt``.

        ``dE_F/dtheta = -E T dG/dtheta / (1 + T G)^2``; ``dG/dtheta`` in closed form from the biquads
        (``theta`` one of ``rho``, ``eta`` (per unit) or ``w0`` (rad/s) of filter ``j``).

        Parameters
        ----------
        params : sequence of {'freq_hz', 'rho', 'eta'}
        wrt : sequence of (filter index, name)
            ``name`` in ``{"rho", "eta", "w0"}``.

        Returns
        -------
        e : ndarray (n_window,)
        J : ndarray (n_window, len(wrt))
        """
        bq = tustin_biquads(params, self.dt_s)
        z = self.zinv
        parts = [(b[0] + z * (b[1] + z * b[2])) / (a[0] + z * (a[1] + z * a[2])) for b, a in bq]
        F = np.prod(parts, axis=0) if parts else np.ones_like(z)
        M = 1.0 / (1.0 + self._T * (F - 1.0))
        e = self._back(self._E * M)
        cols = []
        for j, name in wrt:
            dF = F / parts[j] * self._dfilter(params[j], z, name)
            cols.append(self._back(-self._E * self._T * dF * M * M))
        J = np.column_stack(cols) if cols else np.zeros((e.size, 0))
        return e, J

    def _dfilter(self, p: Mapping[str, float], z: np.ndarray, name: str) -> np.ndarray:
        """``dF_j(z)/dtheta`` of one biquad (quotient rule on the Tustin polynomials)."""
        w0 = 2 * np.pi * float(p["freq_hz"])
        h = self.dt_s
        K = w0 / np.tan(w0 * h / 2)
        rho, eta = float(p["rho"]), float(p["eta"])

        def poly(zeta):
            return K * K + 2 * zeta * w0 * K + w0 * w0 + z * (2 * (w0 * w0 - K * K) + z * (K * K - 2 * zeta * w0 * K + w0 * w0))

        N, D = poly(rho), poly(eta)
        if name == "rho":
            return 2 * w0 * K * (1 - z * z) / D
        if name == "eta":
            return -N / D ** 2 * 2 * w0 * K * (1 - z * z)
        if name == "w0":
            dK = 1 / np.tan(w0 * h / 2) - w0 * h / 2 / np.sin(w0 * h / 2) ** 2

            def dpoly(zeta):
                c0 = 2 * K * dK + 2 * zeta * (K + w0 * dK) + 2 * w0
                c1 = 2 * (2 * w0 - 2 * K * dK)
                c2 = 2 * K * dK - 2 * zeta * (K + w0 * dK) + 2 * w0
                return c0 + z * (c1 + z * c2)

            return (dpoly(rho) * D - N * dpoly(eta)) / D ** 2
        raise SpecificationError(f"window derivative: unknown parameter {name!r}; expected 'rho', 'eta' or 'w0'")


def _impulse_response(A, B, C, D, dt_s: float, n: int) -> np.ndarray:
    """``n`` samples of the impulse response of the first-order-hold discretisation of (A, B, C, D).

    With linear interpolation of the input, ``x[k+1] = Ad x[k] + Bd0 u[k] + Bd1 u[k+1]``;
    ``xi = x - Bd1 u`` makes it ``xi[k+1] = Ad xi[k] + (Ad Bd1 + Bd0) u[k]``,
    ``y[k] = C xi[k] + (C Bd1 + D) u[k]``.
    """
    from casapeak.loop import foh_discretise

    Ad, Bd0, Bd1 = foh_discretise((A, B, C, D), dt_s)
    b = (Ad @ Bd1 + Bd0)[:, 0]
    c = C[0]
    h = np.empty(n)
    h[0] = float(c @ Bd1[:, 0] + D[0, 0])
    # h[k] = c Ad^(k-1) b, a block of m samples per matrix product: V holds Ad^j b for j < m, and
    # each next block is Ad^m times the last (far fewer Python steps than one product per sample)
    m = min(64, max(n - 1, 1))
    V = np.empty((b.size, m))
    v = b.copy()
    for j in range(m):
        V[:, j] = v
        v = Ad @ v
    Am = np.linalg.matrix_power(Ad, m)
    k = 1
    while k < n:
        block = c @ V
        take = min(m, n - k)
        h[k:k + take] = block[:take]
        k += take
        V = Am @ V
    return h


def window_loop(plant_abcd, controllers, axis: str, t_s, e, t_window_s, delay_s: float | None = None,
                pade_order: int = 3, switch_on_s: float | None = None) -> WindowLoop:
    """The :class:`WindowLoop` of ``axis`` from the plant's state space and the scan's records.

    Parameters
    ----------
    plant_abcd : dict with A, B, C, D
        Linear plant; its first n inputs and outputs are the axes, in ``controllers.axis_order``.
    controllers : ControllerSet
        The fixed controllers (without peak filters).
    axis : str
        The filtered axis.
    t_s : array_like (n_t,)
        Uniform time base of the records, s.
    e : array_like (n_axes, n_t)
        The scan's errors without filters, axes in ``controllers.axis_order``.
    t_window_s : (float, float)
        The window, s (the evaluation's: the constant-velocity window, shortened to whole periods).
    delay_s : float, optional
        Loop delay, s (default ``casapeak.loop.LOOP_DELAY_S``).
    pade_order : int
        Order of the Pade approximation of the delay.
    switch_on_s : float, optional
        When the filters are switched on (default ``t_s[0]``, as the verification scan does).
    """
    from casapeak.loop import LOOP_DELAY_S, closed_loop

    axes = list(controllers.axis_order)
    if axis not in axes:
        raise SpecificationError(f"window condition: axis {axis!r} is not one of the loop's axes {axes}")
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(e, dtype=float)
    if t.ndim != 1 or x.shape != (len(axes), t.size):
        raise DimensionError(f"window condition: e must have shape (n_axes, n_t) = ({len(axes)}, {t.size}); "
                             f"got {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise DataError("window condition: the error records hold NaN/inf")
    dt = float(t[1] - t[0])
    k_on = 0 if switch_on_s is None else int(np.searchsorted(t, float(switch_on_s) - 0.5 * dt))
    mask = (t >= t_window_s[0] - 0.5 * dt) & (t <= t_window_s[1] + 0.5 * dt)
    idx = np.nonzero(mask)[0]
    if idx.size < 8 or idx[0] < k_on:
        raise SpecificationError(f"window condition: the window {tuple(t_window_s)} s must hold >= 8 samples after "
                                 f"the switch-on at {t[k_on]:.4g} s")
    record = x[axes.index(axis), k_on:idx[-1] + 1]
    cl = closed_loop(plant_abcd, controllers, None, LOOP_DELAY_S if delay_s is None else delay_s, pade_order)
    ir, iy = cl.inputs.index(f"r_{axis}"), cl.outputs.index(f"y_{axis}")
    h = _impulse_response(cl.A, cl.B[:, [ir]], cl.C[[iy], :], cl.D[np.ix_([iy], [ir])], dt, record.size)
    window = slice(int(idx[0] - k_on), int(idx[-1] - k_on + 1))
    p2p = float(np.ptp(record[window]))
    if not p2p > 0:
        raise DataError(f"window condition: axis {axis!r} has no error in the window (peak-to-peak 0)")
    return WindowLoop(axis=axis, dt_s=dt, record=record, window=window, impulse=h, p2p_without=p2p,
                      t0_s=float(t[k_on]))

