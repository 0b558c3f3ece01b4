"""The ``spectrum`` stage: the error spectra of the constant-velocity window, ``d = S^-1 e``
(eq. 15) and each designed axis's peak frequency."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from casapeak.study.study import Study

__all__ = ["stage_spectrum"]


def stage_spectrum(study: Study) -> tuple[dict, dict]:
    """Error spectra of the constant-velocity window, d = S^-1 e (eq. 15), and the peak frequency.

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study (its configuration, results folder and earlier stages).
    """
    from casapeak.design.recipe import disturbance_from_errors, peak_frequencies, peak_search_band_hz
    from casapeak.spectrum import error_spectrum, psd

    scan_summary, scan_arrays = study.load("scan")
    window = tuple(scan_summary["constant_velocity_window_s"])
    e_spec = error_spectrum(scan_arrays["t_s"], scan_arrays["error"], t_window_s=window, axes=study.axes,
                            window=study.config.design.spectrum_window,
                            detrend=study.config.design.spectrum_detrend)
    P = study.design_plant_frd()
    C = study.controllers().frd(P.omega)
    d = disturbance_from_errors(e_spec, P, C, mapping=study.config.design.spectrum_mapping)
    # the config's grid (not a measured FRD's own): the band the paper study's peaks come from
    g = study.config.grid
    peaks = peak_frequencies(e_spec, study.config.design.axes, peak_search_band_hz(g.f_min_hz, g.f_max_hz))
    f_psd, p_psd = psd(scan_arrays["t_s"], scan_arrays["error"], t_window_s=window)
    summary = {"window": e_spec.window, "normalisation": e_spec.normalisation, "detrend": e_spec.detrend,
               "t_window_s": list(e_spec.t_window_s), "mapping": d.mapping, "peak_frequency_hz": peaks,
               "bin_spacing_hz": float(e_spec.freq_hz[1] - e_spec.freq_hz[0])}
    arrays = {"e_freq_hz": e_spec.freq_hz, "e_re": e_spec.value.real, "e_im": e_spec.value.imag,
              "d_abs": d.abs, "d_omega": d.omega_rad_s, "psd_freq_hz": f_psd, "psd": p_psd}
    return summary, arrays
