"""The paper's recipe from measured data to a design problem (sections 3.3 and 4.1).

error records of a constant-velocity scan -> error spectrum -> peak frequency per axis ->
``d = S^-1 e`` (eq. 15) mapped onto the design grid -> :class:`DesignProblem`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

from casapeak.design.problem import DesignProblem, DesignSettings, PeakFilterSpec
from casapeak.exceptions import SpecificationError
from casapeak.frd import FRD
from casapeak.spectrum import DisturbanceSpectrum, Spectrum, disturbance_spectrum, error_spectrum, peak_frequency_hz

__all__ = ["harmonic_filters", "Recipe", "problem_from_scan"]


def harmonic_filters(freq_hz: float, harmonics: int = 1, f_max_hz: float | None = None,
                     **spec_kwargs) -> list[PeakFilterSpec]:
    """Peak filters at the peak frequency and its harmonics: ``k * freq_hz`` for ``k = 1..harmonics``.

    The cogging line of a scan has harmonics (stage FMU: 6.665 Hz, 13.33 Hz, 20 Hz); one filter
    per harmonic, each with the same bounds and start values (``spec_kwargs``: further
    :class:`PeakFilterSpec` fields, e.g. ``rho_min``, ``eta_max``, ``rho_init``, ``free_freq``).
    ``harmonics = 1`` is the paper's single filter.

    Parameters
    ----------
    freq_hz : float
        Fundamental, Hz (the maximum of the error spectrum).
    harmonics : int
        Number of filters, >= 1.
    f_max_hz : float, optional
        Highest frequency allowed (the design grid's end); a harmonic above it is an error.

    Raises
    ------
    SpecificationError
        ``harmonics`` not a positive integer, ``freq_hz`` not positive and finite, or a harmonic above
        ``f_max_hz``.
    """
    if isinstance(harmonics, bool) or not isinstance(harmonics, int) or harmonics < 1:
        raise SpecificationError(f"design.harmonics must be an integer >= 1 (1 = the paper's single filter); got "
                                 f"{harmonics!r}")
    if isinstance(freq_hz, bool) or not (isinstance(freq_hz, numbers.Real) and math.isfinite(freq_hz) and freq_hz > 0):
        raise SpecificationError(f"the peak frequency (design.peak_frequency_hz) must be a positive number of Hz; got "
                                 f"{freq_hz!r}")
    if f_max_hz is not None and harmonics * freq_hz > f_max_hz:
        raise SpecificationError(f"harmonic {harmonics} of {freq_hz:.4g} Hz is {harmonics * freq_hz:.4g} Hz, above the "
                                 f"design grid's end {f_max_hz:.4g} Hz; use at most {int(f_max_hz // freq_hz)} "
                                 "harmonics (design.harmonics), or raise grid.f_max_hz")
    return [PeakFilterSpec(k * float(freq_hz), **spec_kwargs) for k in range(1, harmonics + 1)]


@dataclass
class Recipe:
    """What :func:`problem_from_scan` built, with the intermediate spectra.

    Attributes
    ----------
    problem : DesignProblem
    error_spectrum : Spectrum
        Amplitude spectrum of the error records in the window.
    disturbance : DisturbanceSpectrum
        ``d = S^-1 e`` (eq. 15) and ``|d|`` on the grid.
    peak_frequency_hz : {axis: float}
        Where each designed axis's filter was put, Hz.
    """

    problem: DesignProblem
    error_spectrum: Spectrum
    disturbance: DisturbanceSpectrum
    peak_frequency_hz: dict[str, float]


def problem_from_scan(plant: FRD, controllers, t_s, e, t_window_s, axes: Sequence[str] = ("x",),
                      mapping: str = "interpolate", settings: DesignSettings | None = None,
                      peak_band_hz: tuple[float, float] = (1.0, 500.0), filter_kwargs: dict | None = None,
                      window: str = "hann", metadata: dict | None = None, harmonics: int = 1) -> Recipe:
    """Build the design problem from a scan's error records (by default one peak filter per axis).

    Parameters
    ----------
    plant : FRD
        Square plant FRD on the design grid (outputs in the order of the error records).
    controllers : FRD or ControllerSet
        The fixed controllers.
    t_s, e : (n_t,), (n_axes, n_t)
        Time base (s) and error records without peak filters (m, rad).
    t_window_s : (float, float)
        Constant-velocity window, s.
    axes : sequence of str
        Axes to design; each gets one filter at the maximum of its error spectrum in ``peak_band_hz``.
    mapping : str
        How ``|d|`` is mapped onto the grid (see ``casapeak.spectrum``).
    settings : DesignSettings, optional
        Design settings (default the paper's).
    peak_band_hz : (float, float)
        Band searched for each axis's peak frequency, Hz.
    window : str
        Window of the error spectrum (``casapeak.spectrum.error_spectrum``).
    metadata : dict, optional
        Provenance kept with the problem.
    filter_kwargs : dict, optional
        Further PeakFilterSpec fields (bounds, start values, free_freq, ...).
    harmonics : int
        Filters per axis at ``k f0``, ``k = 1..harmonics`` (:func:`harmonic_filters`); 1 (the
        default) is the paper's single filter.
    """
    C = controllers if isinstance(controllers, FRD) else controllers.frd(plant.omega)
    spec = error_spectrum(t_s, e, window=window, t_window_s=t_window_s, axes=list(plant.outputs))
    S = (plant @ C).sensitivity()
    dist = disturbance_spectrum(spec, S, mapping, axes=list(plant.outputs))
    f0 = {a: peak_frequency_hz(spec, a, band=peak_band_hz) for a in axes}
    f_max_hz = float(plant.omega[-1] / (2 * math.pi))
    filters = {a: harmonic_filters(f0[a], harmonics, f_max_hz=f_max_hz, **(filter_kwargs or {})) for a in axes}
    meta = {"disturbance_mapping": mapping, "spectrum_window": window, "t_window_s": list(spec.t_window_s),
            "peak_frequency_hz": f0, "harmonics": harmonics, **(metadata or {})}
    prob = DesignProblem(plant, C, dist.as_mapping(), filters, settings, metadata=meta)
    return Recipe(problem=prob, error_spectrum=spec, disturbance=dist, peak_frequency_hz=f0)
