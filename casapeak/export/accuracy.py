"""How well a realisation holds the designed filter, and the choice of one that does.

Each realisation (:mod:`casapeak.export.realisation`) is measured three ways:

- **frequency response** from its stored coefficients against the designed continuous filter on
  the design grid: the largest magnitude error (dB) and phase error (degrees), beside the same two
  numbers of the exact (double) discretisation, whose own error is Tustin's frequency warping, not
  the precision's; and the gain at each filter's ``f0`` (continuous ``rho/eta``, infinite for
  ``eta = 0``; discrete at ``z = exp(j w0 T)``);
- **poles**: the largest ``|z|`` of the stored sections (exactly for complex pairs);
- **arithmetic**: the realisation run in its precision on the reference signal
  (:func:`reference_signal`) against ``scipy.signal.sosfilt`` of the exact sections in double:
  the largest difference relative to the largest output (``time_error``, seed 0). The bound the
  export states, ``time_error_bound``, is twice the largest of that over the seeds
  :data:`BOUND_SEEDS`, rounded up to two digits: an empirical bound (rounding noise driven through
  a filter with a pole pair on the unit circle has no finite worst case), which signals of other
  seeds are tested against.

A realisation *holds* the filter when its response errors exceed the exact discretisation's by at
most ``max_error_db`` and ``max_error_deg`` and no pole lies outside the unit circle.
:func:`choose_realisation` takes the first structure that holds (transposed direct form II
first, the delta operator next) or the one asked for, and raises :class:`PrecisionError` with the
numbers of every structure tried when none does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import SpecificationError
from casapeak.export.realisation import PRECISIONS, STRUCTURES, Realisation, realise

__all__ = ["MAX_ERROR_DB", "MAX_ERROR_DEG", "REFERENCE_SECONDS", "BOUND_SEEDS", "PrecisionError", "Accuracy", "reference_signal",
           "measure", "choose_realisation"]

#: Largest magnitude error (dB) a precision may add to the exact discretisation's on the design grid.
MAX_ERROR_DB = 0.1
#: Largest phase error (degrees) a precision may add.
MAX_ERROR_DEG = 1.0
#: Length of the reference signal, s.
REFERENCE_SECONDS = 1.0
#: The least bound stated for double precision (relative to the output's peak).
DOUBLE_BOUND = 1e-12
#: Seeds of the reference signals the stated arithmetic bound is measured on.
BOUND_SEEDS = (0, 1, 2, 3)


class PrecisionError(SpecificationError):
    """A precision (and structure) that cannot hold the designed filter; the message has the numbers."""


def _db(x) -> float:
    x = float(x)
    return math.inf if x == math.inf else (20.0 * math.log10(x) if x > 0 else -math.inf)


def reference_signal(sections, seconds: float = REFERENCE_SECONDS, seed: int = 0) -> np.ndarray:
    """White noise (uniform, ``numpy.random.default_rng(seed)``) scaled so that the exact sections' output
    peaks at 0.5 (half of full scale, for the Q31 form); ``round(seconds fs)`` samples.

    Parameters
    ----------
    sections : casapeak.export.sections.SecondOrderSections
        The exact discretisation (its sample rate sets the length).
    seconds : float
        Length, s.
    seed : int
        Seed of the noise.
    """
    from scipy.signal import sosfilt

    n = max(int(round(seconds * sections.sample_rate_hz)), 16)
    u = np.random.default_rng(seed).uniform(-1.0, 1.0, n)
    peak = float(np.max(np.abs(sosfilt(sections.scipy_sos(), u))))
    return u * (0.5 / peak)


@dataclass
class Accuracy:
    """The measured numbers of one realisation (module docstring); angles in degrees, gains in dB.

    Attributes
    ----------
    structure, precision : str
    error_db, error_deg : float
        Largest response error against the continuous filter on the design grid.
    exact_error_db, exact_error_deg : float
        The same for the exact (double) discretisation.
    gain_at_f0_db : list of dict
        Per filter: ``freq_hz``, ``continuous``, ``exact``, ``realised`` (dB).
    max_pole_radius, exact_max_pole_radius : float
    time_error : float
        Largest ``|y - y_sosfilt| / max |y_sosfilt|`` on the reference signal (seed 0).
    time_error_bound : float
        The stated bound of that ratio (module docstring).
    holds : bool
    reasons : list of str
        Why it does not hold (empty when it does).
    """

    structure: str
    precision: str
    error_db: float
    error_deg: float
    exact_error_db: float
    exact_error_deg: float
    gain_at_f0_db: list
    max_pole_radius: float
    exact_max_pole_radius: float
    time_error: float
    time_error_bound: float
    holds: bool
    reasons: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return dict(vars(self))

    def describe(self) -> str:
        """One line with the numbers."""
        g = "; ".join(f"gain at {d['freq_hz']:.4g} Hz {d['realised']:.4g} dB (designed {d['continuous']:.4g} dB, exact "
                      f"discretisation {d['exact']:.4g} dB)" for d in self.gain_at_f0_db)
        return (f"{self.structure}/{self.precision}: largest error on the design grid {self.error_db:.3g} dB and "
                f"{self.error_deg:.3g} deg (exact discretisation {self.exact_error_db:.3g} dB, {self.exact_error_deg:.3g} "
                f"deg); {g}; largest pole radius 1 {self.max_pole_radius - 1:+.3g}; arithmetic error "
                f"{self.time_error:.3g} of the output's peak on the reference signal (stated bound "
                f"{self.time_error_bound:.2g})")


def measure(realisation: Realisation, sections, continuous_response, omega, *, max_error_db: float = MAX_ERROR_DB,
            max_error_deg: float = MAX_ERROR_DEG) -> Accuracy:
    """Measure ``realisation`` against the continuous filter (module docstring).

    Parameters
    ----------
    realisation : Realisation
        The sections as stored in their precision.
    sections : casapeak.export.sections.SecondOrderSections
        The exact discretisation it came from.
    continuous_response : callable(omega) -> complex ndarray
        The designed continuous filter (or ``C_i F_i``) at ``s = j omega``.
    omega : array_like (n_freq,)
        The design grid, rad/s.
    max_error_db, max_error_deg : float
        What the precision may add to the exact discretisation's error (dB, degrees).
    """
    from scipy.signal import sosfilt

    w = np.asarray(omega, dtype=float)
    hc = continuous_response(w)
    he, hr = sections.frequency_response(w), realisation.frequency_response(w)

    def errors(h):
        r = h / hc
        return float(np.max(np.abs(20 * np.log10(np.abs(r))))), float(np.max(np.abs(np.degrees(np.angle(r)))))

    e_db, e_deg = errors(hr)
    x_db, x_deg = errors(he)
    gains = []
    for f in sections.prewarp_hz:
        w0 = np.array([2 * np.pi * f])
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.abs(continuous_response(w0))[0]
        gains.append({"freq_hz": float(f), "continuous": _db(c if np.isfinite(c) else math.inf),
                      "exact": _db(np.abs(sections.frequency_response(w0))[0]),
                      "realised": _db(np.abs(realisation.frequency_response(w0))[0])})
    radius = float(np.max(realisation.pole_radii()))
    exact_radius = float(np.max(realise(sections, "df2t", "double").pole_radii()))
    t_errs = []
    for seed in BOUND_SEEDS:
        u = reference_signal(sections, seed=seed)
        y_ref = sosfilt(sections.scipy_sos(), u)
        with np.errstate(invalid="ignore", over="ignore"):
            t_errs.append(float(np.max(np.abs(realisation.simulate(u) - y_ref)) / np.max(np.abs(y_ref))))
    t_err = t_errs[0]
    worst = 2.0 * max(t_errs)
    bound = float(f"{worst:.1e}")
    if bound < worst:  # round up, in the second digit
        bound = float(f"{bound + 10 ** (math.floor(math.log10(worst)) - 1):.1e}")
    if realisation.precision == "double":
        # sosfilt runs the same recursion in double: room for another compiler's rounding only
        bound = max(bound, DOUBLE_BOUND)
    reasons = []
    if not e_db <= x_db + max_error_db:
        reasons.append(f"its magnitude error {e_db:.3g} dB exceeds the exact discretisation's {x_db:.3g} dB by more "
                       f"than {max_error_db:g} dB")
    if not e_deg <= x_deg + max_error_deg:
        reasons.append(f"its phase error {e_deg:.3g} deg exceeds the exact discretisation's {x_deg:.3g} deg by more "
                       f"than {max_error_deg:g} deg")
    if not radius <= 1.0:
        reasons.append(f"a pole lies outside the unit circle (|z| = 1 {radius - 1:+.3g})")
    if not math.isfinite(worst):
        reasons.append("its output overflows on the reference signal")
    return Accuracy(realisation.structure, realisation.precision, e_db, e_deg, x_db, x_deg, gains, radius,
                    exact_radius, t_err, bound, not reasons, reasons)


def choose_realisation(sections, continuous_response, omega, precision: str, structure: str = "auto", *,
                       max_error_db: float = MAX_ERROR_DB, max_error_deg: float = MAX_ERROR_DEG,
                       what: str = "the filter") -> tuple[Realisation, Accuracy, list[Accuracy]]:
    """The realisation of ``sections`` in ``precision`` that holds the filter, its numbers, and every one tried.

    Parameters
    ----------
    sections : casapeak.export.sections.SecondOrderSections
        The exact discretisation.
    continuous_response : callable(omega) -> complex ndarray
        The designed continuous response.
    omega : array_like (n_freq,)
        The design grid, rad/s.
    precision : {'double', 'float', 'q31'}
    structure : {'auto', 'df2t', 'delta'}
        ``'auto'``: the first of :data:`~casapeak.export.realisation.STRUCTURES` that holds.
    max_error_db, max_error_deg : float
        See :func:`measure`.
    what : str
        What the sections are, for the message (e.g. ``"axis x's peak filters"``).
    """
    if precision not in PRECISIONS:
        raise SpecificationError(f"precision {precision!r} is not one of {list(PRECISIONS)}")
    if structure != "auto" and structure not in STRUCTURES:
        raise SpecificationError(f"structure {structure!r} is not one of {['auto', *STRUCTURES]}")
    names = [structure] if structure != "auto" else [s for s in STRUCTURES if not (precision == "q31" and s != "df2t")]
    tried = []
    for name in names:
        r = realise(sections, name, precision)
        acc = measure(r, sections, continuous_response, omega, max_error_db=max_error_db, max_error_deg=max_error_deg)
        tried.append(acc)
        if acc.holds:
            return r, acc, tried
    lines = [f"{a.describe()}: refused, {'; '.join(a.reasons)}" for a in tried]
    raise PrecisionError(f"precision {precision!r} cannot hold {what}:\n  " + "\n  ".join(lines)
                         + "\nchoose another precision or structure (--precision double|float|q31, --structure "
                           "df2t|delta), or allow a larger error (--max-error-db, --max-error-deg)")
