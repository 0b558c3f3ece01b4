"""The designed filters, and the whole controller ``C_i F_i``, as discrete second-order sections.

Each peak filter of eq. (1), ``F = (s^2 + 2 rho w0 s + w0^2)/(s^2 + 2 eta w0 s + w0^2)``, is
discretised by Tustin prewarped at its own ``w0``: ``s = c (z - 1)/(z + 1)`` with
``c = w0 / tan(w0 T / 2)``, so the discrete filter equals the continuous one at ``w0`` (the
verification stage's discretisation, :meth:`casapeak.controllers.PeakFilter.discretise`). For a
quadratic ``p(s) = s^2 + p1 s + p2`` the image is, after multiplying by ``(z + 1)^2``,

    (c^2 + p1 c + p2) z^2 + 2 (p2 - c^2) z + (c^2 - p1 c + p2),

which this module writes directly (no state space, no root finding) and divides by the
denominator's leading coefficient, so ``a0 = 1``. The fixed controller ``C_i`` is discretised by
its own rule (:meth:`casapeak.controllers.AxisController.discretise`: Tustin block by block, each
prewarped at its own frequency) and turned into sections from its poles and zeros
(``scipy.signal.zpk2sos``); the peak filter's sections follow it unchanged.

Sections are in scipy's layout, one row ``[b0, b1, b2, a0, a1, a2]`` per section, with an overall
``gain``: ``H(z) = gain * prod_k (b0 + b1 z^-1 + b2 z^-2)/(a0 + a1 z^-1 + a2 z^-2)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import SpecificationError

__all__ = ["TUSTIN_PREWARPED", "SecondOrderSections", "peak_filter_sections", "filter_sections", "loop_sections", "controller_zpk",
           "sections_response"]

#: How the sections were obtained (written into every export).
TUSTIN_PREWARPED = "tustin prewarped at each filter's f0"


def _tustin_quadratic(p1: float, p2: float, c: float) -> np.ndarray:
    """``(z + 1)^2 p(c (z - 1)/(z + 1))`` for ``p(s) = s^2 + p1 s + p2``, highest power of z first."""
    return np.array([c * c + p1 * c + p2, 2.0 * (p2 - c * c), c * c - p1 * c + p2])


def sections_response(sos: np.ndarray, gain: float, omega, sample_rate_hz: float) -> np.ndarray:
    """``H(exp(j omega T))`` of sections ``sos`` (n_sections, 6) times ``gain``, complex (n_freq,).

    Parameters
    ----------
    sos : ndarray (n_sections, 6)
        Rows ``[b0, b1, b2, a0, a1, a2]``.
    gain : float
        Overall gain.
    omega : array_like (n_freq,)
        Frequencies, rad/s.
    sample_rate_hz : float
        Sample rate, Hz.
    """
    zi = np.exp(-1j * np.asarray(omega, dtype=float) / float(sample_rate_hz))
    h = np.full(zi.shape, complex(gain))
    for b0, b1, b2, a0, a1, a2 in np.asarray(sos, dtype=float):
        h = h * ((b0 + zi * (b1 + zi * b2)) / (a0 + zi * (a1 + zi * a2)))
    return h


@dataclass(frozen=True)
class SecondOrderSections:
    """A discrete SISO filter as second-order sections (double precision, the exact discretisation).

    Attributes
    ----------
    sos : ndarray (n_sections, 6)
        Rows ``[b0, b1, b2, a0, a1, a2]`` (``a0 = 1``), scipy's layout.
    gain : float
        Overall gain (the controller's gain for ``C_i F_i``; 1 for the peak filters alone).
    sample_rate_hz : float
        The rate the sections run at, Hz.
    discretisation : str
        How they were obtained.
    structure : str
        What they hold, e.g. ``"peak filters"`` or ``"controller and peak filters"``.
    filter_sections : int
        How many of the last sections are the peak filters (the rest is the controller).
    prewarp_hz : tuple of float
        The peak filters' frequencies ``f0``, Hz (each is exact there).
    """

    sos: np.ndarray
    gain: float
    sample_rate_hz: float
    discretisation: str = TUSTIN_PREWARPED
    structure: str = "peak filters"
    filter_sections: int = 0
    prewarp_hz: tuple = field(default=())

    @property
    def n_sections(self) -> int:
        return int(self.sos.shape[0])

    def frequency_response(self, omega) -> np.ndarray:
        """``H(exp(j omega / fs))``, complex (n_freq,).

        Parameters
        ----------
        omega : array_like (n_freq,)
            Frequencies, rad/s.
        """
        return sections_response(self.sos, self.gain, omega, self.sample_rate_hz)

    def scipy_sos(self) -> np.ndarray:
        """The sections for ``scipy.signal.sosfilt`` (the gain folded into the first numerator)."""
        sos = np.array(self.sos, dtype=float)
        sos[0, :3] *= self.gain
        return sos

    def transfer_function_coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` in powers of ``z`` (highest first), the product of the sections."""
        num, den = np.array([float(self.gain)]), np.array([1.0])
        for row in np.asarray(self.sos, dtype=float):
            num, den = np.polymul(num, row[:3]), np.polymul(den, row[3:])
        return num, den

    def to_transfer_function(self):
        """The filter as a discrete ``control.TransferFunction(num, den, dt)``, ``dt = 1 / fs`` s."""
        import control

        return control.TransferFunction(*self.transfer_function_coefficients(), 1.0 / self.sample_rate_hz)


def peak_filter_sections(freq_hz: float, rho: float, eta: float, sample_rate_hz: float) -> np.ndarray:
    """One peak filter of eq. (1) as a section ``[b0, b1, b2, 1, a1, a2]``, Tustin prewarped at ``f0``.

    Parameters
    ----------
    freq_hz : float
        Filter frequency ``f0 = w0 / 2 pi``, Hz; below the Nyquist frequency.
    rho, eta : float
        Damping of numerator and denominator of eq. (1).
    sample_rate_hz : float
        Sample rate, Hz.
    """
    fs = float(sample_rate_hz)
    if not (math.isfinite(fs) and fs > 0):
        raise SpecificationError(f"sample_rate_hz must be finite and > 0; got {sample_rate_hz!r}")
    if not 0 < freq_hz < fs / 2:
        raise SpecificationError(f"peak filter at {freq_hz:g} Hz cannot be sampled at {fs:g} Hz: its frequency must "
                                 f"lie below the Nyquist frequency {fs / 2:g} Hz")
    w0 = 2.0 * math.pi * float(freq_hz)
    c = w0 / math.tan(w0 / (2.0 * fs))
    num = _tustin_quadratic(2.0 * rho * w0, w0 * w0, c)
    den = _tustin_quadratic(2.0 * eta * w0, w0 * w0, c)
    return np.concatenate([num, den]) / den[0]


def filter_sections(params: Sequence[dict], sample_rate_hz: float) -> SecondOrderSections:
    """The peak filters ``[{freq_hz, rho, eta}, ...]`` of one axis as sections (one per filter, gain 1).

    Parameters
    ----------
    params : sequence of {'freq_hz', 'rho', 'eta'}
        The axis's designed filters (``design.json["filters"][axis]``).
    sample_rate_hz : float
        Sample rate, Hz.
    """
    if not params:
        raise SpecificationError("no peak filters to export; expected [{'freq_hz', 'rho', 'eta'}, ...]")
    sos = np.vstack([peak_filter_sections(p["freq_hz"], p["rho"], p["eta"], sample_rate_hz) for p in params])
    return SecondOrderSections(sos=sos, gain=1.0, sample_rate_hz=float(sample_rate_hz), structure="peak filters",
                               filter_sections=len(params), prewarp_hz=tuple(float(p["freq_hz"]) for p in params))


def _tustin_c(prewarp_rad_s, sample_rate_hz: float) -> float:
    """The bilinear map's ``c`` (``s = c (z - 1)/(z + 1)``): ``2 fs``, or ``w_p / tan(w_p T / 2)``."""
    if prewarp_rad_s is None or prewarp_rad_s <= 0:
        return 2.0 * sample_rate_hz
    return prewarp_rad_s / math.tan(prewarp_rad_s / (2.0 * sample_rate_hz))


def _zpk_s(num, den) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles and gain in ``s`` of ``num(s)/den(s)`` (trailing zero coefficients are exact roots at 0)."""
    num, den = np.trim_zeros(np.asarray(num, float), "f"), np.trim_zeros(np.asarray(den, float), "f")
    return np.roots(num), np.roots(den), float(num[0] / den[0])


def controller_zpk(controller, sample_rate_hz: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles and gain in ``z`` of the axis controller discretised as it is in the loop.

    The roots are found in ``s``, where a controller's poles and zeros are spread over decades and
    well separated, and mapped one block at a time by that block's own bilinear map
    ``z = (c + s)/(c - s)`` (``scipy.signal.bilinear_zpk``); roots of the discrete polynomial,
    clustered within 1e-3 of ``z = 1`` at 10 kHz, would be ill-conditioned. A disturbance
    observer and the blocks before it form one rational function (``(C_pre + Q m s^2)/(1 - Q)``),
    mapped with one ``c``: they must share a prewarp (all the shipped blocks of that part use none).

    Parameters
    ----------
    controller : casapeak.controllers.AxisController
        The axis's fixed controller.
    sample_rate_hz : float
        Sample rate, Hz.
    """
    from scipy.signal import bilinear_zpk

    from casapeak.controllers.blocks import DisturbanceObserver

    fs = controller.check_sample_rate(sample_rate_hz)
    blocks = list(controller.blocks)
    k_dob = next((i for i, b in enumerate(blocks) if isinstance(b, DisturbanceObserver)), None)
    groups = []  # (num, den, prewarp) of parts mapped by one bilinear map each
    if k_dob is None:
        groups += [(*b.coefficients(), b.prewarp_rad_s) for b in blocks]
    else:
        dob, pre = blocks[k_dob], blocks[:k_dob]
        warps = {b.prewarp_rad_s for b in pre} | {dob.prewarp_rad_s}
        if len(warps) > 1:
            raise SpecificationError(f"axis {controller.name!r}: the blocks before the disturbance observer are "
                                     f"prewarped at different frequencies {sorted(map(str, warps))}; their discrete "
                                     "composition is not one bilinear map, so it cannot be factored into sections here")
        num, den = np.array([1.0]), np.array([1.0])
        for b in pre:
            n, d = b.coefficients()
            num, den = np.polymul(num, n), np.polymul(den, d)
        groups.append((*dob.equivalent_coefficients(num, den), dob.prewarp_rad_s))
        groups += [(*b.coefficients(), b.prewarp_rad_s) for b in blocks[k_dob + 1:]]
    zs, ps, k = [], [], 1.0
    for num, den, warp in groups:
        z, p, g = _zpk_s(num, den)
        zd, pd, gd = bilinear_zpk(z, p, g, _tustin_c(warp, fs) / 2.0)
        zs.append(zd)
        ps.append(pd)
        k *= float(np.real(gd))
    return np.concatenate(zs), np.concatenate(ps), k


#: The sections of ``C_i`` must reproduce the loop's state-space discretisation to this relative error.
CONTROLLER_SECTIONS_RTOL = 1e-6


def loop_sections(controller, params: Sequence[dict], sample_rate_hz: float, omega=None) -> SecondOrderSections:
    """The whole discrete controller ``C_i F_i`` of one axis: the controller's sections, then the filters'.

    Parameters
    ----------
    controller : casapeak.controllers.AxisController
        The axis's fixed controller (discretised by its own Tustin rule).
    params : sequence of {'freq_hz', 'rho', 'eta'}
        The axis's designed filters.
    sample_rate_hz : float
        Sample rate, Hz.
    omega : array_like, optional
        Frequencies (rad/s) where the controller's sections are checked against its state-space
        discretisation (:meth:`AxisController.discretise`, what the scan runs); default 1-500 Hz.
    """
    from scipy.signal import zpk2sos

    from casapeak.controllers.statespace import discrete_response

    fs = float(sample_rate_hz)
    filt = filter_sections(params, fs)
    z, p, k = controller_zpk(controller, fs)
    # the gain kept apart so that the sections' coefficients stay of order one (~1e6 N/m for the stage)
    sos_c = zpk2sos(z, p, 1.0, pairing="nearest")
    if np.any(p == 1.0):
        # an integrator's pole is z = 1 exactly (s = 0 maps to it); the rounded product
        # (z - 1)(z - p2) = z^2 - (1 + p2) z + p2 can leave it at 1 + 1e-15, outside the unit circle.
        # a2 = -1 - a1 is exact (Sterbenz, 1 <= -a1 <= 2) and puts the pole back on z = 1.
        for row in sos_c:
            if abs(row[3] + row[4] + row[5]) <= 8 * np.finfo(float).eps and -2.0 <= row[4] <= -1.0:
                row[5] = -1.0 - row[4]
    w = 2 * np.pi * np.geomspace(1.0, min(500.0, 0.4 * fs), 400) if omega is None else np.asarray(omega, float)
    ref = discrete_response(controller.discretise(fs), w, fs)[0, 0]
    err = float(np.max(np.abs(sections_response(sos_c, k, w, fs) / ref - 1.0)))
    if not err <= CONTROLLER_SECTIONS_RTOL:
        raise SpecificationError(f"axis {controller.name!r}: the controller's sections differ from its discretisation "
                                 f"by {err:.3g} (relative, largest over {w.size} frequencies); expected at most "
                                 f"{CONTROLLER_SECTIONS_RTOL:g}")
    return SecondOrderSections(sos=np.vstack([sos_c, filt.sos]), gain=k, sample_rate_hz=fs,
                               discretisation="controller: Tustin block by block, each prewarped at its own frequency "
                                              f"(casapeak.controllers.AxisController.discretise); filters: "
                                              f"{TUSTIN_PREWARPED}",
                               structure="controller and peak filters", filter_sections=filt.n_sections,
                               prewarp_hz=filt.prewarp_hz)
