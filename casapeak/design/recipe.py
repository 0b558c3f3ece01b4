"""The paper's recipe from measured data to a design problem (sections 3.3 and 4.1).

error records of a constant-velocity scan -> error spectrum -> peak frequency per axis ->
``d = S^-1 e`` (eq. 15) mapped onto the design grid -> :class:`DesignProblem`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from casapeak.design.problem import DesignProblem, DesignSettings, PeakFilterSpec
from casapeak.frd import FRD
from casapeak.spectrum import DisturbanceSpectrum, Spectrum, disturbance_spectrum, error_spectrum, peak_frequency_hz


@dataclass
class Recipe:
    """What :func:`problem_from_scan` built, with the intermediate spectra."""

    problem: DesignProblem
    error_spectrum: Spectrum
    disturbance: DisturbanceSpectrum
    peak_frequency_hz: dict[str, float]


def problem_from_scan(plant: FRD, controllers, t_s, e, t_window_s, axes: Sequence[str] = ("x",),
                      mapping: str = "interpolate", settings: DesignSettings | None = None,
                      peak_band_hz: tuple[float, float] = (1.0, 500.0), filter_kwargs: dict | None = None,
                      window: str = "hann", metadata: dict | None = None) -> Recipe:
    """Build the design problem from a scan's error records (one peak filter per designed axis).

    Parameters
    ----------
    plant : FRD
        Square plant FRD on the design grid (outputs in the order of the error records).
    controllers : FRD or ControllerSet
        The fixed controllers.
    t_s, e : (n_t,), (n_axes, n_t)
        Error records without peak filters (m, rad).
    t_window_s : (float, float)
        Constant-velocity window, s.
    axes : sequence of str
        Axes to design; each gets one filter at the maximum of its error spectrum in ``peak_band_hz``.
    mapping : str
        How ``|d|`` is mapped onto the grid (see ``casapeak.spectrum``).
    filter_kwargs : dict, optional
        Further PeakFilterSpec fields (bounds, start values, free_freq, ...).
    """
    C = controllers if isinstance(controllers, FRD) else controllers.frd(plant.omega)
    spec = error_spectrum(t_s, e, window=window, t_window_s=t_window_s, axes=list(plant.outputs))
    S = (plant @ C).sensitivity()
    dist = disturbance_spectrum(spec, S, mapping, axes=list(plant.outputs))
    f0 = {a: peak_frequency_hz(spec, a, band=peak_band_hz) for a in axes}
    filters = {a: PeakFilterSpec(f0[a], **(filter_kwargs or {})) for a in axes}
    meta = {"disturbance_mapping": mapping, "spectrum_window": window, "t_window_s": list(spec.t_window_s),
            "peak_frequency_hz": f0, **(metadata or {})}
    prob = DesignProblem(plant, C, dist.as_mapping(), filters, settings, metadata=meta)
    return Recipe(problem=prob, error_spectrum=spec, disturbance=dist, peak_frequency_hz=f0)
