"""Error spectrum normalisation, peak frequency, d = S^-1 e (eq. 15) and the grid mappings."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casapeak.exceptions import DataError, DimensionError, GridError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.spectrum import MAPPINGS, disturbance_spectrum, error_spectrum, peak_frequency_hz, psd

FS = 2000.0
T = np.arange(int(3.0 * FS)) / FS          # 3 s: bins 1/3 Hz apart; 6.6667 Hz = bin 20


def test_amplitude_and_phase_of_a_sine_on_a_bin():
    # a sine A cos(2 pi f t + phi) on bin k reads A e^{j phi} (module docstring's normalisation)
    e = 2e-6 * np.cos(2 * np.pi * (20 / 3) * T + 0.4) + 5e-7 * np.cos(2 * np.pi * 50.0 * T - 1.0)
    sp = error_spectrum(T, e, detrend="none")
    for f, a, ph in ((20 / 3, 2e-6, 0.4), (50.0, 5e-7, -1.0)):
        k = int(round(f * 3.0))
        assert sp.freq_hz[k] == pytest.approx(f)
        assert abs(sp.value[0, k]) == pytest.approx(a, rel=1e-9)
        assert np.angle(sp.value[0, k]) == pytest.approx(ph, abs=1e-9)
    box = error_spectrum(T, e, window="boxcar", detrend="none")
    assert abs(box.value[0, 150]) == pytest.approx(5e-7, rel=1e-9)


def test_window_selection_and_detrend():
    e = 1e-6 * np.cos(2 * np.pi * 10.0 * T) + 3e-6 * T       # a drift removed by the linear detrend
    sp = error_spectrum(T, e, t_window_s=(1.0, 2.0 - 1 / FS))
    assert sp.t_window_s == pytest.approx((1.0, 2.0 - 1 / FS))
    assert sp.freq_hz[1] == pytest.approx(1.0)
    assert abs(sp.value[0, 10]) == pytest.approx(1e-6, rel=1e-6)
    assert abs(sp.value[0, 1]) < 1e-8


def test_peak_frequency_on_and_off_bin():
    e = np.vstack([1e-6 * np.cos(2 * np.pi * (20 / 3) * T), 1e-6 * np.cos(2 * np.pi * 6.8 * T)])
    sp = error_spectrum(T, e, axes=["x", "y"])
    assert peak_frequency_hz(sp, "x") == pytest.approx(20 / 3, abs=1e-6)       # paper: 6.67 Hz
    assert peak_frequency_hz(sp, "y") == pytest.approx(6.8, abs=0.01)          # parabolic refinement
    assert abs(peak_frequency_hz(sp, "y", refine="none") - 6.8) > 0.05
    with pytest.raises(SpecificationError, match="no FFT bin"):
        peak_frequency_hz(sp, "x", band=(1500.0, 1600.0))
    with pytest.raises(DimensionError, match="no axis named"):
        peak_frequency_hz(sp, "z")


def _mimo_sensitivity(w):
    s = 1j * w
    L = 4e5 * (s / 100 + 1) / (s ** 2 * (s / 2000 + 1))
    R = np.zeros((2, 2, w.size), complex)
    R[0, 0], R[1, 1] = L, L
    R[0, 1], R[1, 0] = 0.05 * L, 0.1 * L
    return (FRD(w, R) + FRD.identity(w, ["y[0]", "y[1]"])).inv(), L


def test_disturbance_is_recovered_at_the_bins():
    # e = S d with a known MIMO S and known lines in d; d = S^-1 e (eq. 15) recovers d at the bins
    w = paper_grid_rad_s()
    S, _ = _mimo_sensitivity(w)
    f_line = np.array([20 / 3, 40.0])
    d_true = np.array([[3e-6, 1e-6], [0.0, 2e-6]])           # axis x lines at both, axis y at 40 Hz
    Sb = S.interpolate(2 * np.pi * f_line).response           # the test builds e from S at the bins
    e = np.zeros((2, T.size))
    for k, f in enumerate(f_line):
        ek = Sb[:, :, k] @ d_true[:, k]
        e += np.abs(ek)[:, None] * np.cos(2 * np.pi * f * T[None, :] + np.angle(ek)[:, None])
    sp = error_spectrum(T, e, detrend="none")
    ds = disturbance_spectrum(sp, S)
    for k, f in enumerate(f_line):
        b = int(np.argmin(abs(ds.bins_freq_hz - f)))
        np.testing.assert_allclose(np.abs(ds.bins_value[:, b]), d_true[:, k], rtol=1e-6, atol=1e-12)


def test_mappings_onto_the_grid():
    w = paper_grid_rad_s()
    S, _ = _mimo_sensitivity(w)
    e = np.vstack([1e-6 * np.cos(2 * np.pi * (20 / 3) * T), 1e-7 * np.cos(2 * np.pi * 200.5 * T)])
    sp = error_spectrum(T, e, detrend="none")
    out = {m: disturbance_spectrum(sp, S, m) for m in MAPPINGS}
    fb, mag = out["interpolate"].bins_freq_hz, np.abs(out["interpolate"].bins_value)
    f = w / 2 / np.pi
    # interpolation passes through the bin values (linear in log f); nearest takes the nearest bin
    np.testing.assert_allclose(out["interpolate"].abs[0], np.interp(np.log(f), np.log(fb), mag[0]), rtol=1e-12)
    k = int(np.argmin(abs(f - 6.5)))
    near = int(np.argmin(abs(fb - f[k])))
    assert out["nearest"].abs[0, k] == pytest.approx(mag[0, near], rel=1e-12)
    # band-max is conservative: never below the interpolation, and keeps a line between grid points
    assert np.all(out["band-max"].abs >= out["interpolate"].abs * (1 - 1e-12))
    assert out["band-max"].abs[1].max() == pytest.approx(mag[1].max(), rel=1e-12)
    assert out["interpolate"].as_mapping().keys() == {"e0", "e1"}
    assert disturbance_spectrum(sp, S, axes=["x", "y"]).as_mapping().keys() == {"x", "y"}


def test_psd_of_white_noise():
    # Welch PSD of white noise of variance s2 sampled at FS: one-sided level 2 s2 / FS
    rng = np.random.default_rng(0)
    x = rng.normal(scale=1e-6, size=(1, T.size))
    f, p = psd(T, x, nperseg=512)
    assert np.median(p[0, 5:-5]) == pytest.approx(2e-12 / FS, rel=0.15)


def test_bad_input():
    w = paper_grid_rad_s()
    S, _ = _mimo_sensitivity(w)
    e = np.zeros((2, T.size))
    with pytest.raises(DataError, match="NaN"):
        error_spectrum(T, np.full(T.size, np.nan))
    with pytest.raises(DimensionError, match="same n_t"):
        error_spectrum(T, np.zeros(10))
    with pytest.raises(GridError, match="uniformly"):
        error_spectrum(np.r_[T[:-1], T[-1] + 1.0], np.zeros(T.size))
    with pytest.raises(SpecificationError, match="window"):
        error_spectrum(T, e, window="no-such-window")
    with pytest.raises(SpecificationError, match="t_start < t_end"):
        error_spectrum(T, e, t_window_s=(2.0, 1.0))
    sp = error_spectrum(T, e)
    with pytest.raises(SpecificationError, match="mapping"):
        disturbance_spectrum(sp, S, "cubic")
    with pytest.raises(DimensionError):
        disturbance_spectrum(error_spectrum(T, np.zeros((3, T.size))), S)
    short = np.arange(16) / 10000.0
    with pytest.raises(GridError, match="FFT bins"):
        disturbance_spectrum(error_spectrum(short, np.zeros((2, 16))), S)


@settings(max_examples=30, deadline=None)
@given(amp=st.floats(1e-9, 1e-3), phase=st.floats(-3.0, 3.0), k=st.integers(3, 900),
       window=st.sampled_from(["hann", "boxcar", "hamming"]))
def test_any_sine_on_a_bin_reads_its_amplitude_and_phase(amp, phase, k, window):
    # the normalisation 2 FFT(w e) / sum(w) recovers A e^{j phi} of A cos(2 pi f t + phi) on bin k
    e = amp * np.cos(2 * np.pi * (k / 3.0) * T + phase)
    sp = error_spectrum(T, e, window=window, detrend="none")
    assert abs(sp.value[0, k]) == pytest.approx(amp, rel=1e-9)
    assert np.angle(sp.value[0, k] * np.exp(-1j * phase)) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("window", ["hann", "boxcar"])
def test_dc_and_nyquist_bins_read_their_amplitude(window):
    # a constant c reads c at DC, and c_N cos(pi k) (the Nyquist line of an even record) reads
    # c_N at the last bin: both bins have no mirror image, so the one-sided factor 2 is not applied
    # there (module docstring); an odd record has no Nyquist bin and its last bin keeps the 2
    t = np.arange(400) / FS
    e = 3e-6 + 2e-7 * np.cos(np.pi * np.arange(400))
    sp = error_spectrum(t, e, window=window, detrend="none")
    assert sp.freq_hz[-1] == pytest.approx(FS / 2)
    assert sp.value[0, 0].real == pytest.approx(3e-6, rel=1e-12)
    assert sp.value[0, -1].real == pytest.approx(2e-7, rel=1e-9)
    t_odd = np.arange(401) / FS
    k = 200                                           # bin 200 of 401 samples: 200 FS / 401 Hz, below FS / 2
    odd = error_spectrum(t_odd, 2e-7 * np.cos(2 * np.pi * k / 401 * np.arange(401)), window=window, detrend="none")
    assert abs(odd.value[0, -1]) == pytest.approx(2e-7 if window == "boxcar" else 1e-7, rel=1e-9)


def test_band_max_against_its_definition():
    # 'band-max': grid point k owns [sqrt(f_{k-1} f_k), sqrt(f_k f_{k+1})] (the first and last cells
    # end at the grid's ends) and takes max(interpolated, largest bin in its band); written here
    # as a plain loop over the grid
    w = paper_grid_rad_s(n=120)
    S, _ = _mimo_sensitivity(w)
    rng = np.random.default_rng(3)
    e = 1e-7 * rng.standard_normal((2, T.size))
    sp = error_spectrum(T, e, detrend="none")
    ds = disturbance_spectrum(sp, S, "band-max")
    fb, mag = ds.bins_freq_hz, np.abs(ds.bins_value)
    f = w / (2 * np.pi)
    interp = np.interp(np.log(f), np.log(fb), mag[0])
    ref = interp.copy()
    for k in range(f.size):
        lo = f[0] if k == 0 else np.sqrt(f[k - 1] * f[k])
        hi = f[-1] if k == f.size - 1 else np.sqrt(f[k] * f[k + 1])
        inside = (fb >= lo) & (fb <= hi)
        if inside.any():
            ref[k] = max(ref[k], mag[0, inside].max())
    np.testing.assert_allclose(ds.abs[0], ref, rtol=1e-12)
    assert np.any(ds.abs[0] > interp * (1 + 1e-6))   # the bands do matter on this grid
