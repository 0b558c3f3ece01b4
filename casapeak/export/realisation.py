"""Realisations of the sections in a precision: coefficients quantised, arithmetic emulated.

Two structures, both a cascade of second-order sections (one per row of
:class:`~casapeak.export.sections.SecondOrderSections`):

``"df2t"``
    Transposed direct form II (what ``scipy.signal.sosfilt`` runs)::

        y = b0 x + s1;   s1 = b1 x - a1 y + s2;   s2 = b2 x - a2 y

    The coefficients are those of ``z``. A lightly damped pole pair at ``theta = w0 T`` has
    ``a1 = -2 cos(theta) r``, ``a2 = r^2``: at 6.67 Hz and 10 kHz ``2 + a1 = 1.75e-5``, so rounding
    ``a1`` to float32 (spacing 2.4e-7 near 2) moves ``theta^2`` by up to 0.7 % and the peak with it.

``"delta"``
    The delta operator ``delta = (z - 1)/Delta`` (``Delta = T``; Middleton and Goodwin): the
    section ``beta2 + (gamma1 delta + gamma0)/(delta^2 + alpha1 delta + alpha0)`` in observer form::

        y = x1 + beta2 x
        d1 = x2 - alpha1 x1 + gamma1 x;   d2 = gamma0 x - alpha0 x1
        x1 = x1 + Delta d1;               x2 = x2 + Delta d2

    ``alpha0 ~ w0^2`` and ``alpha1 ~ 2 eta w0`` are what the continuous filter's coefficients are,
    each held to the precision's relative resolution, so the peak stays where it was designed.
    A pair of poles has ``|z|^2 = 1 - Delta alpha1 + Delta^2 alpha0``; ``alpha1`` is rounded toward
    the stable side where plain rounding would put a pole outside the unit circle (a filter
    designed as an internal model, ``eta ~ 0``, then stays on or inside it).

Precisions: ``"double"`` (IEEE binary64), ``"float"`` (binary32, every operation rounded, as C99
with ``FLT_EVAL_METHOD == 0`` and no contraction computes it) and ``"q31"`` (``"df2t"`` only:
signals Q31 in ``int32_t``, coefficients Q2.30, products in ``int64_t`` rounded to nearest by
``(p + 2^29) >> 30``, states in ``int64_t``, every section's output saturated to the Q31 range).
:meth:`Realisation.simulate` runs exactly the C code's arithmetic (bit for bit: the tests compare).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from casapeak.exceptions import SpecificationError

__all__ = ["PRECISIONS", "STRUCTURES", "Q_COEFF_BITS", "Realisation", "realise"]

PRECISIONS = ("double", "float", "q31")
STRUCTURES = ("df2t", "delta")
#: Fractional bits of the Q31 realisation's coefficients (Q2.30: range [-2, 2)).
Q_COEFF_BITS = 30
_Q31_MIN, _Q31_MAX = -(1 << 31), (1 << 31) - 1


def _dtype(precision: str):
    return np.float32 if precision == "float" else np.float64


@dataclass(frozen=True)
class Realisation:
    """Sections in one structure and precision, their coefficients as the target stores them.

    Attributes
    ----------
    structure : {'df2t', 'delta'}
    precision : {'double', 'float', 'q31'}
    coefficients : ndarray (n_sections, 5)
        ``df2t``: ``[b0, b1, b2, a1, a2]`` per section (``a0 = 1``); ``delta``: ``[beta2, gamma1,
        gamma0, alpha1, alpha0]``. Values as stored (float32 values for ``float``); for ``q31`` the
        integers ``round(c 2^30)``.
    gain : float
        Overall gain, applied to the input in the precision (1 for the filters alone).
    delta : float
        ``Delta`` of the delta operator, s, as stored (0 for ``df2t``).
    sample_rate_hz : float
        Hz.
    """

    structure: str
    precision: str
    coefficients: np.ndarray
    gain: float
    delta: float
    sample_rate_hz: float

    @property
    def values(self) -> np.ndarray:
        """The coefficients as real numbers (the Q31 integers divided by 2^30)."""
        c = np.asarray(self.coefficients)
        return c.astype(float) / float(1 << Q_COEFF_BITS) if self.precision == "q31" else c.astype(float)

    # --- frequency response and poles ----------------------------------------------------------
    def frequency_response(self, omega) -> np.ndarray:
        """The realised filter's response at ``z = exp(j omega T)`` from its stored coefficients, (n_freq,).

        Parameters
        ----------
        omega : array_like (n_freq,)
            Frequencies, rad/s.
        """
        theta = np.asarray(omega, dtype=float) / self.sample_rate_hz
        h = np.full(theta.shape, complex(self.gain))
        if self.structure == "df2t":
            zi = np.exp(-1j * theta)
            for b0, b1, b2, a1, a2 in self.values:
                h = h * ((b0 + zi * (b1 + zi * b2)) / (1.0 + zi * (a1 + zi * a2)))
            return h
        # z - 1 = exp(j theta) - 1 without cancellation: -2 sin^2(theta/2) + j sin(theta)
        d = (-2.0 * np.sin(theta / 2) ** 2 + 1j * np.sin(theta)) / self.delta
        for beta2, g1, g0, a1, a0 in self.values:
            h = h * (beta2 + (g1 * d + g0) / (d * d + a1 * d + a0))
        return h

    def pole_radii(self) -> np.ndarray:
        """Largest ``|z|`` of each section's poles, from the stored coefficients (n_sections,).

        Whether a pole lies outside the unit circle is decided exactly, in rational arithmetic on the
        stored values, from the section's monic ``z``-polynomial ``z^2 + a1 z + a2`` (delta operator:
        ``a1 = Delta alpha1 - 2``, ``a2 = 1 - Delta alpha1 + Delta^2 alpha0``): a complex pair has
        ``|z|^2 = a2``; real roots lie in ``[-1, 1]`` when ``p(1) >= 0``, ``p(-1) >= 0`` and
        ``|a1| <= 2``. The radius is ``sqrt(a2)`` for a pair, ``max(1, |a2|)`` for a root at ``z = +-1``
        (an integrator), else the roots' numerically (capped at 1 when the exact test finds them inside).
        """
        out = []
        for row in self.values:
            if self.structure == "df2t":
                a1, a2 = Fraction(row[3]), Fraction(row[4])
            else:
                dl = Fraction(self.delta)
                a1 = dl * Fraction(row[3]) - 2
                a2 = 1 - dl * Fraction(row[3]) + dl * dl * Fraction(row[4])
            if a1 * a1 - 4 * a2 < 0:
                out.append(float(a2) ** 0.5)
                continue
            if 1 + a1 + a2 == 0 or 1 - a1 + a2 == 0:  # a root at z = +-1 exactly, the other one a2 or -a2
                out.append(max(1.0, abs(float(a2))))
                continue
            inside = (1 + a1 + a2 >= 0) and (1 - a1 + a2 >= 0) and abs(a1) <= 2
            r = float(np.max(np.abs(np.roots([1.0, float(a1), float(a2)]))))
            out.append(min(r, 1.0) if inside else max(r, float(np.nextafter(1.0, 2.0))))
        return np.array(out)

    # --- the arithmetic of the C code ----------------------------------------------------------
    def simulate(self, u) -> np.ndarray:
        """Run the realisation on input samples ``u`` in its precision, as the generated C code does.

        Parameters
        ----------
        u : array_like (n,)
            Input samples (real units; ``q31``: fractions of full scale, converted to Q31 with
            rounding to nearest and saturation, the output converted back).

        Returns
        -------
        ndarray (n,) of float
        """
        u = np.asarray(u, dtype=float)
        if self.precision == "q31":
            return self._simulate_q31(u)
        t = _dtype(self.precision)
        c = [[t(v) for v in row] for row in np.asarray(self.coefficients)]
        g, dl = t(self.gain), t(self.delta)
        n_sec = len(c)
        s1 = [t(0)] * n_sec
        s2 = [t(0)] * n_sec
        y_out = np.empty(u.size)
        with np.errstate(over="ignore", invalid="ignore"):
            for k, uk in enumerate(u):
                x = t(uk) * g
                for i in range(n_sec):
                    if self.structure == "df2t":
                        b0, b1, b2, a1, a2 = c[i]
                        y = b0 * x + s1[i]
                        s1[i] = b1 * x - a1 * y + s2[i]
                        s2[i] = b2 * x - a2 * y
                    else:
                        beta2, g1, g0, a1, a0 = c[i]
                        y = s1[i] + beta2 * x
                        d1 = s2[i] - a1 * s1[i] + g1 * x
                        d2 = g0 * x - a0 * s1[i]
                        s1[i] = s1[i] + dl * d1
                        s2[i] = s2[i] + dl * d2
                    x = y
                y_out[k] = float(x)
        return y_out

    def _simulate_q31(self, u: np.ndarray) -> np.ndarray:
        c = [[int(v) for v in row] for row in np.asarray(self.coefficients)]
        half = 1 << (Q_COEFF_BITS - 1)
        s1 = [0] * len(c)
        s2 = [0] * len(c)
        q_in = np.clip(np.rint(u * 2.0 ** 31), _Q31_MIN, _Q31_MAX).astype(np.int64)
        y_out = np.empty(u.size)
        for k, xq in enumerate(q_in.tolist()):
            x = xq
            for i, (b0, b1, b2, a1, a2) in enumerate(c):
                y = min(max(((b0 * x + half) >> Q_COEFF_BITS) + s1[i], _Q31_MIN), _Q31_MAX)
                s1[i] = ((b1 * x - a1 * y + half) >> Q_COEFF_BITS) + s2[i]
                s2[i] = (b2 * x - a2 * y + half) >> Q_COEFF_BITS
                x = y
            y_out[k] = x / 2.0 ** 31
        return y_out


def _delta_coefficients(sos: np.ndarray, delta: float) -> np.ndarray:
    """``[beta2, gamma1, gamma0, alpha1, alpha0]`` of each section in double precision."""
    rows = []
    for b0, b1, b2, a0, a1, a2 in np.asarray(sos, dtype=float):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        alpha1, alpha0 = (2.0 + a1) / delta, (1.0 + a1 + a2) / delta ** 2
        beta1, beta0 = (2.0 * b0 + b1) / delta, (b0 + b1 + b2) / delta ** 2
        rows.append([b0, beta1 - b0 * alpha1, beta0 - b0 * alpha0, alpha1, alpha0])
    return np.array(rows)


def _stable_alpha1(row: np.ndarray, delta, t) -> np.ndarray:
    """Raise the stored ``alpha1`` by whole steps of the precision until a complex pole pair has
    ``|z|^2 = 1 - Delta alpha1 + Delta^2 alpha0 <= 1`` (exactly, on the stored values)."""
    row = row.copy()
    dl, a0 = Fraction(float(delta)), Fraction(float(row[4]))
    for _ in range(64):
        a1 = Fraction(float(row[3]))
        if a1 * a1 - 4 * a0 >= 0 or 1 - dl * a1 + dl * dl * a0 <= 1:
            return row
        row[3] = np.nextafter(t(row[3]), t(np.inf))
    return row


def _pole_at_one(coef: np.ndarray) -> np.ndarray:
    """Sections ``[b0, b1, b2, a1, a2]`` with a pole exactly at ``z = 1`` (an integrator): ``1 + a1 + a2 == 0``.

    Their rounded ``a2`` is replaced by ``-1 - a1`` (exact in each precision), so the integrator
    stays an integrator instead of a pole a rounding step outside or inside the unit circle.
    """
    return (1.0 + coef[:, 3] + coef[:, 4] == 0.0) & (coef[:, 3] >= -2.0) & (coef[:, 3] <= -1.0)


def realise(sections, structure: str, precision: str) -> Realisation:
    """The sections in ``structure`` with their coefficients stored in ``precision``.

    Parameters
    ----------
    sections : casapeak.export.sections.SecondOrderSections
        The exact (double) discretisation.
    structure : {'df2t', 'delta'}
        The realisation (module docstring).
    precision : {'double', 'float', 'q31'}
        How coefficients are stored and the arithmetic done.
    """
    if structure not in STRUCTURES:
        raise SpecificationError(f"structure {structure!r} is not one of {list(STRUCTURES)}")
    if precision not in PRECISIONS:
        raise SpecificationError(f"precision {precision!r} is not one of {list(PRECISIONS)}")
    sos = np.asarray(sections.sos, dtype=float)
    fs = float(sections.sample_rate_hz)
    if precision == "q31":
        if structure != "df2t":
            raise SpecificationError("precision 'q31' is realised in transposed direct form II only (structure "
                                     "'df2t'); the delta operator's coefficients (alpha0 ~ w0^2) have no fixed "
                                     "scaling here")
        if sections.gain != 1.0:
            raise SpecificationError(f"precision 'q31' holds signals as fractions of full scale; the sections' gain "
                                     f"{sections.gain:.6g} (the controller's, --what loop) has no Q31 form: export "
                                     "the peak filters alone in Q31 (--what filter), or the loop in float or double")
        coef = np.column_stack([sos[:, 0], sos[:, 1], sos[:, 2], sos[:, 4], sos[:, 5]]) / sos[:, 3:4]
        big = np.abs(coef) >= 2.0
        if big.any():
            i, j = np.argwhere(big)[0]
            raise SpecificationError(f"precision 'q31': coefficient {['b0', 'b1', 'b2', 'a1', 'a2'][j]} of section {i} "
                                     f"is {coef[i, j]:.9g}, outside the Q2.30 range [-2, 2)")
        q = np.rint(coef * float(1 << Q_COEFF_BITS)).astype(np.int64)
        on_one = _pole_at_one(coef)
        q[on_one, 4] = -(1 << Q_COEFF_BITS) - q[on_one, 3]  # exact in integers
        return Realisation("df2t", "q31", q, 1.0, 0.0, fs)
    t = _dtype(precision)
    if structure == "df2t":
        coef = np.column_stack([sos[:, 0], sos[:, 1], sos[:, 2], sos[:, 4], sos[:, 5]]) / sos[:, 3:4]
        on_one = _pole_at_one(coef)
        coef = coef.astype(t)
        coef[on_one, 4] = t(-1.0) - coef[on_one, 3]  # exact (Sterbenz: 1 <= -a1 <= 2)
        return Realisation("df2t", precision, coef, float(t(sections.gain)), 0.0, fs)
    delta = float(t(1.0 / fs))
    coef = _delta_coefficients(sos, delta).astype(t)
    coef = np.vstack([_stable_alpha1(row, delta, t) for row in coef]).astype(t)
    return Realisation("delta", precision, coef, float(t(sections.gain)), delta, fs)
