"""Error records measured with one set of fixed controllers, carried over to another.

Measured error records (``scan.source = "measured"``) hold the loop's error with the controllers
they were measured with, ``C_old`` (``controllers.coefficients`` or ``controllers.frd``). A study
whose controllers are others (``controllers.preset = "designed"``, ``"auto"``, ...) designs its
peak filters on ``C_new``, so eq. (30) needs the error ``C_new`` would leave. With the same
disturbance ``d`` (at the output, or at the input as ``P d_u``), ``e = -(I + P C)^-1 d``, so

    e_new = (I + P C_new)^-1 (I + P C_old) e_old,

eq. (30)'s map with the controllers changed instead of the filters. Per bin of the records'
transform (zero-padded to twice their length) the ratio ``R = (I + P C_new)^-1 (I + P C_old)`` is
taken on the plant FRD's grid and interpolated between its points (real and imaginary parts of
each element in log frequency) and held outside it: below the grid both loops are large and ``R``
tends to ``C_new^-1 C_old`` (for integral action on both, a constant: the ratio of the integral
gains), above it both are small and ``R`` tends to ``I``; the loops' gain at the grid's ends is
reported so that the hold can be judged.

The transform is undamped (the FRD is known on the imaginary axis only), so its circular
wrap-around is that of ``R``'s impulse response beyond the padding: :func:`carry_records` reports
it as the largest difference in the window between twice and four times the records' length of
padding, which is small where the new closed loop settles within the records.

Records cut out of a longer scan start and end mid-signal. Put through ``R`` as they are, the jumps
from and to the zero padding ring through the held (non-causal) part of ``R`` into the window; the
records are therefore extended at both ends by ``taper_s`` of their first and last value faded out
by a raised cosine. Measured on the shipped data set (``studies/measured_data.toml``: the stage's
records taken with the hand-tuned controllers, 0.19-1.61 s of the scan), carried to the "auto"
and "designed" controllers tuned from its FRD, against the FMU scanned with those controllers:
x over the window 0.24-1.59 s, without the taper 13.43 / 0.954 um against 11.95 / 0.885 um
measured (+12 % / +8 %), with 0.1 s of taper 12.35 / 0.903 um (+3.3 % / +2.0 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from casapeak.exceptions import DataError, DimensionError

__all__ = ["CarriedRecords", "carry_records", "loop_ratio"]


@dataclass(frozen=True)
class CarriedRecords:
    """What :func:`carry_records` gives.

    Attributes
    ----------
    error : ndarray (n_axes, N)
        The records carried to ``C_new``, units of the axes.
    wraparound : ndarray (n_axes,)
        Per axis, the largest difference in the window between two paddings (module docstring).
    loop_gain_at_grid_ends : dict
        ``{"old": [low, high], "new": [low, high]}``: the largest diagonal ``|P_ii C_i|`` at the
        FRD grid's first and last point, with each set of controllers.
    """

    error: np.ndarray
    wraparound: np.ndarray
    loop_gain_at_grid_ends: dict


def loop_ratio(P, c_old: np.ndarray, c_new: np.ndarray) -> np.ndarray:
    """``R = (I + P C_new)^-1 (I + P C_old)`` on ``P``'s grid, complex ``(n, n, K)``.

    Parameters
    ----------
    P : casapeak.frd.FRD, n x n
        The plant with the loop delay.
    c_old, c_new : ndarray of complex (n, K)
        The diagonal controllers on ``P``'s grid.
    """
    H = np.moveaxis(P.response, -1, 0)                       # (K, n, n)
    n = H.shape[1]
    eye = np.eye(n)[None]
    A = eye + H * c_new.T[:, None, :]                        # P diag(C): column j times C_j
    B = eye + H * c_old.T[:, None, :]
    return np.moveaxis(np.linalg.solve(A, B), 0, -1)


def _carried(t_s, error, P, R, n_fft: int) -> np.ndarray:
    dt = float(t_s[1] - t_s[0])
    f_bins = np.fft.rfftfreq(n_fft, dt)
    f_bins[0] = 1e-3 * f_bins[1]       # held below the grid like every bin there
    x, xb = np.log(P.freq_hz), np.log(f_bins)
    n = R.shape[0]
    Rb = np.empty((n, n, f_bins.size), dtype=complex)
    for i in range(n):
        for j in range(n):
            Rb[i, j] = np.interp(xb, x, R[i, j].real) + 1j * np.interp(xb, x, R[i, j].imag)
    E = np.fft.rfft(error, n_fft, axis=1)
    return np.fft.irfft(np.einsum("ijk,jk->ik", Rb, E), n_fft, axis=1)[:, : error.shape[1]]


def _tapered(error, m: int) -> np.ndarray:
    """``error`` with ``m`` samples before and after: its first and last value faded in and out."""
    if m <= 0:
        return error
    fade = 0.5 * (1.0 - np.cos(np.pi * np.arange(m) / m))
    return np.hstack([error[:, :1] * fade[None, :], error, error[:, -1:] * fade[None, ::-1]])


def carry_records(t_s, error, P, c_old, c_new, window_s, taper_s: float = 0.1) -> CarriedRecords:
    """The records ``error`` measured with ``c_old`` as ``c_new`` would leave them (module docstring).

    Parameters
    ----------
    t_s : array_like (N,)
        Uniform time base, s.
    error : array_like (n_axes, N)
        The records, in ``P``'s output order.
    P : casapeak.frd.FRD, n x n
        The plant with the loop delay.
    c_old, c_new : ndarray of complex (n, K)
        The diagonal controllers on ``P``'s grid: those the records were measured with, and the new.
    window_s : (float, float)
        The constant-velocity window, s (where the wrap-around is measured).
    taper_s : float
        The fades added at both ends (module docstring), s; 0: none.

    Raises
    ------
    DimensionError
        Shapes that do not fit ``P``.
    DataError
        NaN or inf in the records or the responses.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(error, dtype=float)
    n = P.shape[0]
    K = P.omega.size
    if e.ndim != 2 or e.shape != (n, t.size) or t.size < 16:
        raise DimensionError(f"carry_records: the records must be ({n}, N >= 16) with N = len(t_s) = {t.size}; "
                             f"got {e.shape}")
    c_old, c_new = (np.asarray(c, dtype=complex) for c in (c_old, c_new))
    if c_old.shape != (n, K) or c_new.shape != (n, K):
        raise DimensionError(f"carry_records: the controllers must be ({n}, {K}) on P's grid; got {c_old.shape} "
                             f"and {c_new.shape}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(c_old)) and np.all(np.isfinite(c_new))):
        raise DataError("carry_records: NaN/inf in the records or the controllers' responses")
    R = loop_ratio(P, c_old, c_new)
    if not np.all(np.isfinite(R)):
        raise DataError("carry_records: I + P C_new is singular at some grid frequency (a closed-loop pole on the "
                        "imaginary axis)")
    m = int(round(max(float(taper_s), 0.0) / float(t[1] - t[0])))
    x = _tapered(e, m)
    n_fft = int(2 ** np.ceil(np.log2(2 * x.shape[1])))
    out = _carried(t, x, P, R, n_fft)[:, m:m + t.size]
    longer = _carried(t, x, P, R, 2 * n_fft)[:, m:m + t.size]
    inside = (t >= window_s[0]) & (t <= window_s[1])
    diag = np.einsum("iik->ik", P.response)
    ends = {k: [float(np.max(np.abs(diag[:, j] * c[:, j]))) for j in (0, -1)] for k, c in (("old", c_old),
                                                                                           ("new", c_new))}
    return CarriedRecords(out, np.max(np.abs(out[:, inside] - longer[:, inside]), axis=1), ends)
