"""Error spectrum of a scan, the disturbance spectrum ``d = S^-1 e`` (eq. 15) and the peak frequency.

Choices (the design's weight ``|W_S| = alpha |d|`` is only as good as these):

- **Window** of the constant-velocity part of the record: Hann by default (side lobes fall fast, so
  the cogging line does not leak into the low-frequency floor); ``'boxcar'`` and any scipy window
  name are accepted. The record is detrended first (linear by default: a slow drift in the window
  would otherwise leak into the lowest bins).
- **Normalisation**: amplitude spectrum, one-sided, scaled so that a sine ``A cos(2 pi f t + phi)``
  whose frequency falls on a bin reads ``A e^{j phi}`` at that bin: ``X_k = 2 FFT(w e)_k / sum(w)``
  (factor 1 at DC and at Nyquist). Between bins the Hann window reads at least ``A / 2``
  (scalloping up to -6 dB); choose the record length so the line sits on a bin when that matters.
- **Averaging**: none; one window, complex values, because ``d = S^-1 e`` is a MIMO product that
  needs the phases between axes. For plots :func:`psd` gives a Welch average (power, m^2/Hz).
- **Mapping onto the design grid**: the FFT bins of a 1-3 s scan are 0.3-1 Hz apart, far coarser
  than the 1000-point log grid at low frequency (0.04 Hz apart at 6.67 Hz) and finer above ~100 Hz.
  ``d`` is computed AT THE BINS, with ``S^-1 = I + P C`` interpolated from the grid onto the bins
  (``S^-1`` is smooth and densely sampled, while ``e`` is made of lines that interpolation would
  smear), and only then ``|d|`` is mapped onto the grid, by one of:

  ``'interpolate'`` (default) ``|d|`` linear in log-frequency between bins (a line becomes a
  triangle one bin wide on each side); ``'nearest'`` the nearest bin (a plateau one bin wide);
  ``'band-max'`` the larger of the interpolated value and the largest bin within each grid
  point's band (between the geometric midpoints to its neighbours): conservative, never below
  ``'interpolate'`` and never misses a line between grid points at high frequency. alpha and the
  optimal rho move with this choice (a wider plateau around the line asks for a wider filter).
  ``'bins'``: ``|d|`` only at the grid point nearest to each bin (the largest bin where several
  share one), zero elsewhere: the spectrum as known, at its bins and nowhere between; the rows
  of (22) without a bin are dropped. With a rectangular window over a whole number of line
  periods a line does not leak, and this is the paper's situation of one line above a floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from casapeak.exceptions import DataError, DimensionError, GridError, SpecificationError
from casapeak.frd import FRD

__all__ = ["MAPPINGS", "Spectrum", "DisturbanceSpectrum", "error_spectrum", "psd", "disturbance_spectrum",
           "peak_frequency_hz"]

MAPPINGS = ("interpolate", "nearest", "band-max", "bins")


@dataclass
class Spectrum:
    """One-sided amplitude spectrum of error records.

    Attributes
    ----------
    freq_hz : ndarray (n_bins,)
        Bin frequencies, Hz (``k / T``).
    value : ndarray complex (n_axes, n_bins)
        Amplitude (peak) and phase per bin, units of the record (m, rad).
    axes : tuple of str
    window, normalisation, detrend : str
    t_window_s : (float, float)
        Start and end of the analysed window, s.
    sample_rate_hz : float
    """

    freq_hz: np.ndarray
    value: np.ndarray
    axes: tuple[str, ...]
    window: str
    normalisation: str
    detrend: str
    t_window_s: tuple[float, float]
    sample_rate_hz: float

    def axis_index(self, axis) -> int:
        """Row of ``axis`` in :attr:`value`.

        Parameters
        ----------
        axis : str or int
            Axis name, or its index (checked against the number of axes).
        """
        if isinstance(axis, (int, np.integer)):
            if not 0 <= axis < len(self.axes):
                raise DimensionError(f"axis index {axis} out of range for {len(self.axes)} axes {list(self.axes)}")
            return int(axis)
        if axis not in self.axes:
            raise DimensionError(f"no axis named {axis!r}; axes are {list(self.axes)}")
        return self.axes.index(axis)


@dataclass
class DisturbanceSpectrum:
    """``d = S^-1 e`` (eq. 15) at the FFT bins and ``|d|`` mapped onto the design grid.

    Attributes
    ----------
    omega_rad_s : ndarray (n_freq,)
        Design grid.
    abs : ndarray (n_axes, n_freq)
        ``|d|`` on the grid (the weight is ``alpha |d|``, eq. 17).
    bins_freq_hz : ndarray (n_bins_used,)
        The FFT bins inside the grid's range (where ``S`` is known).
    bins_value : ndarray complex (n_axes, n_bins_used)
        ``d`` at those bins.
    mapping : str
    axes : tuple of str
    metadata : dict
        The error spectrum's window and analysed time span.
    """

    omega_rad_s: np.ndarray
    abs: np.ndarray
    bins_freq_hz: np.ndarray
    bins_value: np.ndarray
    mapping: str
    axes: tuple[str, ...]
    metadata: dict = field(default_factory=dict)

    def as_mapping(self) -> dict[str, np.ndarray]:
        """``{axis: |d| on the grid}``, the form ``DesignProblem`` takes."""
        return {a: self.abs[i] for i, a in enumerate(self.axes)}


def _window_mask(t: np.ndarray, t_window_s) -> np.ndarray:
    if t_window_s is None:
        return np.ones(t.size, dtype=bool)
    if isinstance(t_window_s, np.ndarray) and t_window_s.dtype == bool:
        if t_window_s.shape != t.shape:
            raise DimensionError(f"window mask must have the shape of t_s {t.shape}; got {t_window_s.shape}")
        return t_window_s
    t0, t1 = (float(x) for x in t_window_s)
    if not t0 < t1:
        raise SpecificationError(f"t_window_s must be (t_start, t_end) with t_start < t_end; got {t_window_s!r}")
    return (t >= t0) & (t <= t1)


def _records(t_s, e) -> tuple[np.ndarray, np.ndarray, float]:
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(e, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if t.ndim != 1 or x.ndim != 2 or x.shape[1] != t.size:
        raise DimensionError(f"t_s must be (n_t,) and e (n_axes, n_t) with the same n_t; got t_s {t.shape}, e {x.shape}")
    if t.size < 8:
        raise DimensionError(f"need at least 8 samples for a spectrum; got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise DataError(f"error records contain {int(np.sum(~np.isfinite(x)))} NaN/inf samples "
                        f"(and t_s {int(np.sum(~np.isfinite(t)))}); expected finite values")
    dt = np.diff(t)
    if np.any(dt <= 0) or not np.allclose(dt, dt[0], rtol=1e-6, atol=0):
        raise GridError("t_s must be strictly increasing and uniformly sampled")
    return t, x, 1.0 / float(dt[0])


def error_spectrum(t_s, e, window: str = "hann", t_window_s=None, detrend: str = "linear",
                   axes: Sequence[str] | None = None) -> Spectrum:
    """Amplitude spectrum of the error records in the constant-velocity window (see module docstring).

    Parameters
    ----------
    t_s : array_like (n_t,)
        Uniform time base, s.
    e : array_like (n_axes, n_t) or (n_t,)
        Error records (m, rad).
    window : str
        ``'hann'`` (default), ``'boxcar'`` or another ``scipy.signal.get_window`` name.
    t_window_s : (float, float) or bool mask (n_t,), optional
        The constant-velocity window; default the whole record.
    detrend : {'linear', 'constant', 'none'}
    axes : sequence of str, optional
        Axis names (default ``e0, e1, ...``).
    """
    t, x, fs = _records(t_s, e)
    mask = _window_mask(t, t_window_s)
    n = int(mask.sum())
    if n < 8:
        raise SpecificationError(f"the window holds {n} samples; need at least 8 (check t_window_s)")
    seg = x[:, mask]
    if detrend not in ("linear", "constant", "none"):
        raise SpecificationError(f"detrend must be 'linear', 'constant' or 'none'; got {detrend!r}")
    if detrend != "none":
        seg = scipy.signal.detrend(seg, axis=1, type=detrend)
    try:
        w = scipy.signal.get_window(window, n, fftbins=True)
    except (ValueError, TypeError) as err:
        raise SpecificationError(f"unknown window {window!r}: {err}") from err
    X = np.fft.rfft(seg * w[None, :], axis=1)
    scale = np.full(X.shape[1], 2.0 / w.sum())
    scale[0] = 1.0 / w.sum()
    if n % 2 == 0:
        scale[-1] = 1.0 / w.sum()
    names = tuple(axes) if axes is not None else tuple(f"e{i}" for i in range(x.shape[0]))
    if len(names) != x.shape[0]:
        raise DimensionError(f"{len(names)} axis names for {x.shape[0]} records")
    tw = t[mask]
    return Spectrum(freq_hz=np.fft.rfftfreq(n, 1.0 / fs), value=X * scale[None, :], axes=names, window=window,
                    normalisation="amplitude (peak), one-sided: 2 FFT(w e) / sum(w)", detrend=detrend,
                    t_window_s=(float(tw[0]), float(tw[-1])), sample_rate_hz=fs)


def psd(t_s, e, t_window_s=None, nperseg: int | None = None, window: str = "hann") -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density for plots: ``(freq_hz (n_bins,), psd (n_axes, n_bins))`` in unit^2/Hz.

    Parameters
    ----------
    t_s : array_like (n_t,)
        Uniform time base, s.
    e : array_like (n_axes, n_t) or (n_t,)
        Records (m, rad).
    t_window_s : (float, float) or bool mask (n_t,), optional
        Analysed window; default the whole record.
    nperseg : int, optional
        Welch segment length, samples (default one second, at most the window).
    window : str
        ``scipy.signal.get_window`` name.
    """
    t, x, fs = _records(t_s, e)
    mask = _window_mask(t, t_window_s)
    seg = x[:, mask]
    nper = int(nperseg or min(seg.shape[1], int(fs)))
    f, p = scipy.signal.welch(seg, fs=fs, window=window, nperseg=nper, axis=1, detrend="linear")
    return f, p


def _map_to_grid(fb: np.ndarray, mag: np.ndarray, f_grid: np.ndarray, mapping: str) -> np.ndarray:
    x_b, x_g = np.log(fb), np.log(f_grid)
    if mapping == "bins":
        out = np.zeros(f_grid.size)
        idx = np.clip(np.searchsorted(f_grid, fb), 1, f_grid.size - 1)
        nearest = np.where(fb - f_grid[idx - 1] <= f_grid[idx] - fb, idx - 1, idx)
        np.maximum.at(out, nearest, mag)
        return out
    interp = np.interp(x_g, x_b, mag)
    if mapping == "interpolate":
        return interp
    if mapping == "nearest":
        idx = np.clip(np.searchsorted(fb, f_grid), 1, fb.size - 1)
        left_closer = (f_grid - fb[idx - 1]) <= (fb[idx] - f_grid)
        return mag[np.where(left_closer, idx - 1, idx)]
    # band-max: each grid point owns the band between the geometric midpoints to its neighbours
    edges = np.sqrt(f_grid[1:] * f_grid[:-1])
    lo = np.concatenate([[f_grid[0]], edges])
    hi = np.concatenate([edges, [f_grid[-1]]])
    i0 = np.searchsorted(fb, lo, side="left")
    i1 = np.searchsorted(fb, hi, side="right")
    out = interp.copy()
    for k in np.nonzero(i1 > i0)[0]:
        out[k] = max(out[k], mag[i0[k]:i1[k]].max())
    return out


def disturbance_spectrum(e_spec: Spectrum, S: FRD, mapping: str = "interpolate",
                         axes: Sequence[str] | None = None) -> DisturbanceSpectrum:
    """``d = S^-1 e`` (eq. 15, MIMO) at the FFT bins, and ``|d|`` mapped onto ``S``'s grid.

    Parameters
    ----------
    e_spec : Spectrum
        Error spectra of all ``n`` axes (the order of ``S``'s outputs).
    S : FRD
        Sensitivity ``(I + P C)^-1`` (n x n) on the design grid, without peak filter.
    mapping : {'interpolate', 'nearest', 'band-max', 'bins'}
        How ``|d|`` at the bins is put onto the grid (see module docstring).
    axes : sequence of str, optional
        Axis names of ``d`` (default: the error spectrum's axes).
    """
    if mapping not in MAPPINGS:
        raise SpecificationError(f"mapping must be one of {MAPPINGS}; got {mapping!r}")
    if not isinstance(S, FRD):
        raise DimensionError(f"S must be an FRD (n x n); got {type(S).__name__}")
    n = S.shape[0]
    if S.shape != (n, n) or e_spec.value.shape[0] != n:
        raise DimensionError(f"S must be square and match the {e_spec.value.shape[0]} error records; got S {S.shape}")
    if not np.all(np.isfinite(e_spec.value)):
        raise DataError("error spectrum contains NaN/inf")
    f_grid = S.freq_hz
    inside = (e_spec.freq_hz >= f_grid[0]) & (e_spec.freq_hz <= f_grid[-1])
    if inside.sum() < 2:
        raise GridError(f"only {int(inside.sum())} FFT bins fall inside the grid [{f_grid[0]:.4g}, {f_grid[-1]:.4g}] Hz; "
                        "use a longer record")
    fb = e_spec.freq_hz[inside]
    Sinv = S.inv().interpolate(2 * np.pi * fb)               # S^-1 = I + P C, smooth: interpolate it
    eb = e_spec.value[:, inside]                               # (n, n_bins)
    d_bins = np.einsum("ijk,jk->ik", Sinv.response, eb)
    mag = np.abs(d_bins)
    d_grid = np.vstack([_map_to_grid(fb, mag[i], f_grid, mapping) for i in range(n)])
    axes = tuple(axes) if axes is not None else tuple(e_spec.axes)
    if len(axes) != n:
        raise DimensionError(f"{len(axes)} axis names for {n} axes")
    return DisturbanceSpectrum(omega_rad_s=S.omega, abs=d_grid, bins_freq_hz=fb, bins_value=d_bins, mapping=mapping,
                               axes=axes, metadata={"window": e_spec.window, "t_window_s": e_spec.t_window_s})


#: Periods of a line the window must hold for :func:`peak_frequency_hz` to take it: below, the
#: window's transient (the settling after the acceleration) and the lowest bins' leakage dominate.
MIN_PERIODS_IN_WINDOW = 2.0
#: How far a line stands above the spectrum around it (scipy's peak prominence, of ``|e|``): 6 dB.
LINE_PROMINENCE_DB = 6.0


def peak_frequency_hz(e_spec: Spectrum, axis, band: tuple[float, float] = (1.0, 500.0),
                      refine: str = "parabolic", min_periods: float = MIN_PERIODS_IN_WINDOW) -> float:
    """Frequency of the largest line of one axis's error spectrum within ``band`` (Hz).

    A line is a local maximum of ``|e|`` standing :data:`LINE_PROMINENCE_DB` above the spectrum
    on both sides within four bins (scipy's peak prominence), at a frequency the window holds at
    least ``min_periods`` periods of: the smooth, falling spectrum of the window's transient and
    the lowest bins are no line, however large. Paper section 4: 6.67 Hz on x.

    ``refine='parabolic'`` fits a parabola through the log-magnitudes of the peak bin and its two
    neighbours (for a Hann window the bias is below 0.1 bin); ``'none'`` returns the bin itself.

    Parameters
    ----------
    e_spec : Spectrum
        Error spectra (:func:`error_spectrum`).
    axis : str or int
        The axis searched.
    band : (float, float)
        Frequencies searched, Hz (bins within, ends included).
    refine : {'parabolic', 'none'}
        Sub-bin refinement.
    min_periods : float
        Least number of periods of a line inside the window ``e_spec.t_window_s``.

    Raises
    ------
    SpecificationError
        No bin in the band, or no line in it (the message names the keys that change the band
        and the window, and ``design.peak_frequency_hz``, which gives the frequency instead).
    """
    if refine not in ("parabolic", "none"):
        raise SpecificationError(f"refine must be 'parabolic' or 'none'; got {refine!r}")
    i = e_spec.axis_index(axis)
    df = float(e_spec.freq_hz[1] - e_spec.freq_hz[0])
    span_s = float(e_spec.t_window_s[1] - e_spec.t_window_s[0]) + 1.0 / float(e_spec.sample_rate_hz)
    f0 = max(float(band[0]), min_periods / span_s)
    f1 = float(band[1])
    # bins on the band's ends belong to it (a relative 1e-9: the bin spacing of a resampled record)
    sel = np.nonzero((e_spec.freq_hz >= f0 * (1 - 1e-9)) & (e_spec.freq_hz <= f1 * (1 + 1e-9)))[0]
    if sel.size == 0:
        raise SpecificationError(f"no FFT bin in band ({f0:.4g}, {f1:.4g}) Hz (bins {df:.3g} Hz apart; the band "
                                 f"starts where the {span_s:.4g} s window holds {min_periods:g} periods): widen "
                                 "grid.f_min_hz / grid.f_max_hz or lengthen the window (scan.constant_velocity_s, "
                                 "or scan.constant_velocity_window_s for measured records)")
    mag = np.abs(e_spec.value[i])
    peaks, props = scipy.signal.find_peaks(mag, prominence=0.0, wlen=9)
    # the prominence of a peak against the larger of its two bases: the line's height over what is around it
    height_db = 20 * np.log10(np.maximum(mag[peaks], 1e-300) / np.maximum(mag[peaks] - props["prominences"], 1e-300))
    lines = peaks[(height_db >= LINE_PROMINENCE_DB) & (peaks >= sel[0]) & (peaks <= sel[-1])]
    if lines.size == 0:
        raise SpecificationError(
            f"axis {e_spec.axes[i]!r}: no line in its error spectrum between {f0:.4g} and {f1:.4g} Hz (no local "
            f"maximum {LINE_PROMINENCE_DB:g} dB above its surroundings; the lowest {min_periods:g} periods of the "
            f"{span_s:.4g} s window are left out): give the line's frequency as design.peak_frequency_hz, or "
            "lengthen the window (scan.constant_velocity_s, or scan.constant_velocity_window_s for measured records)")
    k = int(lines[np.argmax(mag[lines])])
    if refine == "none" or k == 0 or k == mag.size - 1:
        return float(e_spec.freq_hz[k])
    a, b, c = np.log(np.maximum(mag[k - 1:k + 2], 1e-300))
    den = a - 2 * b + c
    delta = 0.5 * (a - c) / den if den != 0 else 0.0
    return float(e_spec.freq_hz[k] + np.clip(delta, -0.5, 0.5) * df)
