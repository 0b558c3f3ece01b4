"""The paper's recipe from measured data to a design problem (sections 3.3 and 4.1).

error records of a constant-velocity scan -> error spectrum -> peak frequency per axis ->
``d = S^-1 e`` (eq. 15) mapped onto the design grid -> :class:`DesignProblem`.

One recipe for every caller: :func:`problem_from_scan` composes the steps, and a study's spectrum
and design stages (:mod:`casapeak.study.spectrum`, :mod:`casapeak.study.design`) call the same
steps (:func:`peak_search_band_hz`, :func:`peak_frequencies`, :func:`disturbance_from_errors`,
:func:`harmonic_filters`) on the records and FRDs they keep in the results folder.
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

__all__ = ["PEAK_BAND_TOP_DIVISOR", "peak_search_band_hz", "peak_frequencies", "disturbance_from_errors",
           "harmonic_filters", "Recipe", "problem_from_scan"]

#: Peaks are looked for up to the design grid's top divided by this (1-100 Hz on the paper's
#: 1-500 Hz grid), from the grid's start.
PEAK_BAND_TOP_DIVISOR = 5


def peak_search_band_hz(f_min_hz: float, f_max_hz: float) -> tuple[float, float]:
    """The band searched for each axis's peak frequency, Hz: from the design grid's start to a
    :data:`PEAK_BAND_TOP_DIVISOR`-th of its top (1-100 Hz on the paper's 1-500 Hz grid).

    Parameters
    ----------
    f_min_hz, f_max_hz : float
        The design grid's lowest and highest frequency, Hz (``grid.f_min_hz``, ``grid.f_max_hz``).
    """
    return float(f_min_hz), float(f_max_hz) / PEAK_BAND_TOP_DIVISOR


def peak_frequencies(e_spec: Spectrum, axes: Sequence[str], band_hz: tuple[float, float]) -> dict[str, float]:
    """Each axis's filter frequency: the largest line of its error spectrum in ``band_hz``
    (:func:`casapeak.spectrum.peak_frequency_hz`, parabolic refinement), Hz.

    Parameters
    ----------
    e_spec : Spectrum
        The error spectra of the records (:func:`casapeak.spectrum.error_spectrum`).
    axes : sequence of str
        The designed axes.
    band_hz : (float, float)
        The band searched, Hz (:func:`peak_search_band_hz`).
    """
    return {a: float(peak_frequency_hz(e_spec, a, band=band_hz)) for a in axes}


def disturbance_from_errors(e_spec: Spectrum, plant: FRD, controllers: FRD, mapping: str = "interpolate",
                            axes: Sequence[str] | None = None) -> DisturbanceSpectrum:
    """``d = S^-1 e`` (eq. 15) with ``S = (I + P C)^-1`` of the unfiltered loop, ``|d|`` mapped onto
    the plant's grid (:func:`casapeak.spectrum.disturbance_spectrum`).

    Parameters
    ----------
    e_spec : Spectrum
        The error spectra of all the loop's axes, in the order of the plant's outputs.
    plant : FRD
        Square plant FRD on the design grid.
    controllers : FRD
        The fixed controllers on the same grid.
    mapping : str
        How ``|d|`` at the FFT bins is put onto the grid (see ``casapeak.spectrum``).
    axes : sequence of str, optional
        Axis names of ``d`` (default: the error spectrum's).
    """
    S = (plant @ controllers).sensitivity()
    return disturbance_spectrum(e_spec, S, mapping=mapping, axes=axes)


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
                      peak_band_hz: tuple[float, float] | None = None, filter_kwargs: dict | None = None,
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
    peak_band_hz : (float, float), optional
        Band searched for each axis's peak frequency, Hz; default the study's,
        :func:`peak_search_band_hz` of the plant's grid (1-100 Hz on the paper's 1-500 Hz grid).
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
    dist = disturbance_from_errors(spec, plant, C, mapping, axes=list(plant.outputs))
    if peak_band_hz is None:
        peak_band_hz = peak_search_band_hz(plant.freq_hz[0], plant.freq_hz[-1])
    f0 = peak_frequencies(spec, axes, peak_band_hz)
    f_max_hz = float(plant.omega[-1] / (2 * math.pi))
    filters = {a: harmonic_filters(f0[a], harmonics, f_max_hz=f_max_hz, **(filter_kwargs or {})) for a in axes}
    meta = {"disturbance_mapping": mapping, "spectrum_window": window, "t_window_s": list(spec.t_window_s),
            "peak_frequency_hz": f0, "harmonics": harmonics, **(metadata or {})}
    prob = DesignProblem(plant, C, dist.as_mapping(), filters, settings, metadata=meta)
    return Recipe(problem=prob, error_spectrum=spec, disturbance=dist, peak_frequency_hz=f0)
