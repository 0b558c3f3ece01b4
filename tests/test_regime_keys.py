"""The spectrum keys the paper's regime needs: the 'bins' mapping, the window, the detrend, the floor level."""

import numpy as np
import pytest

from casapeak.config import default_config, validate
from casapeak.exceptions import ConfigError
from casapeak.spectrum import _map_to_grid, error_spectrum


def test_bins_mapping_puts_each_bin_on_its_nearest_grid_point_and_zero_elsewhere():
    fb = np.array([1.0, 1.5, 2.0, 2.02])
    mag = np.array([3.0, 5.0, 7.0, 11.0])
    grid = np.array([0.99, 1.2, 1.49, 2.01, 3.0])
    out = _map_to_grid(fb, mag, grid, "bins")
    # 1.0 -> 0.99; 1.5 -> 1.49; 2.0 and 2.02 both -> 2.01 (the larger); nothing at 1.2 and 3.0
    np.testing.assert_array_equal(out, [3.0, 0.0, 5.0, 11.0, 0.0])


def test_a_linear_detrend_of_a_whole_number_of_periods_leaks_and_a_constant_one_does_not():
    fs, n = 1000.0, 1000                      # 1 s, a 5 Hz sine: 5 periods, on bin 5
    t = np.arange(n) / fs
    e = np.sin(2 * np.pi * 5 * t)
    lin = np.abs(error_spectrum(t, e, window="boxcar", detrend="linear").value[0])
    const = np.abs(error_spectrum(t, e, window="boxcar", detrend="constant").value[0])
    assert const[5] == pytest.approx(1.0, rel=1e-9) and np.max(np.delete(const, 5)) < 1e-12
    assert lin[1] > 1e-3                       # the fitted ramp's 1/f leakage


def test_the_new_keys_validate():
    cfg = default_config()
    cfg["design"].update(spectrum_mapping="bins", spectrum_window="boxcar", spectrum_detrend="constant",
                         free_frequency=True, frequency_band_percent=1.0)
    cfg["scan"]["floor_vibration_rms_m_s2"] = 0.0
    validate(cfg)
    cfg["scan"]["floor_vibration_rms_m_s2"] = "loud"
    with pytest.raises(ConfigError, match="floor_vibration_rms_m_s2"):
        validate(cfg)
