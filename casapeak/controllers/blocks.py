"""The SISO controller blocks of paper Fig. 2: PID, phase lead, notch, low-pass, the peak filter of
eq. (1) and the disturbance observer.

Every block has the same interface:

- ``frequency_response(omega)``: complex ``(n_freq,)`` at ``s = j omega`` (rad/s), vectorised;
- ``state_space()``: a minimal, proper continuous realisation ``(A, B, C, D)``;
- ``to_transfer_function()``: a ``control.TransferFunction``;
- ``discretise(sample_rate_hz)``: Tustin ``(Ad, Bd, Cd, Dd)``, prewarped at the block's
  characteristic frequency where that matters (notch, peak filter, phase lead).

Parameters are checked on construction (``SpecificationError``); a sample rate that is too low
for a block gives ``ExperimentError`` on ``discretise``.
"""

from __future__ import annotations

import math

import numpy as np

from casapeak.controllers import statespace
from casapeak.exceptions import ExperimentError, SpecificationError

__all__ = ["MIN_SAMPLES_PER_PERIOD", "TWO_PI", "Block", "PID", "PhaseLead", "LowPass", "Notch", "PeakFilter",
           "DisturbanceObserver", "block_from_description"]

#: ``discretise`` refuses sample rates below this multiple of a block's highest characteristic
#: frequency: with fewer than ~10 samples per period Tustin warps the response around the
#: crossover too much to keep the margins that were designed in continuous time.
MIN_SAMPLES_PER_PERIOD = 10.0

TWO_PI = 2.0 * math.pi


def _check_positive(name: str, value: float, block: str, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SpecificationError(f"{block}: {name} must be a real number; got {value!r}") from None
    ok = (v >= 0.0) if allow_zero else (v > 0.0)
    if not math.isfinite(v) or not ok:
        want = ">= 0" if allow_zero else "> 0"
        raise SpecificationError(f"{block}: {name} must be finite and {want}; got {value!r}")
    return v


def _optional_positive(name: str, value: float | None, block: str) -> float | None:
    """None for an attribute left out, else ``value`` checked as :func:`_check_positive` does."""
    return None if value is None else _check_positive(name, value, block)


def _optional_keyword(name: str, value: float | None) -> str:
    """``', name=value'`` for a block's repr, or '' for an attribute left out."""
    return "" if value is None else f", {name}={value:g}"


class Block:
    """Base class: a proper SISO rational block ``num(s)/den(s)``."""

    #: short kind name used in messages and ``repr``
    kind = "block"

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` polynomial coefficients in ``s``, highest power first, coprime, proper."""
        raise NotImplementedError

    def parameters(self) -> dict:
        """The block's constructor arguments (JSON-serialisable), e.g. for result provenance."""
        return {k: v for k, v in vars(self).items() if not k.startswith("_")}

    def describe(self) -> dict:
        """``{"kind": ..., **parameters}``."""
        return {"kind": self.kind, **self.parameters()}

    # --- characteristic frequencies -------------------------------------------------------
    def characteristic_frequencies_hz(self) -> tuple[float, ...]:
        """Frequencies (Hz) that the sample rate must resolve (corner, centre, notch frequencies)."""
        return ()

    @property
    def prewarp_rad_s(self) -> float | None:
        """Frequency (rad/s) at which Tustin is made exact; ``None`` for plain Tustin."""
        return None

    # --- the interface --------------------------------------------------------------------
    def frequency_response(self, omega) -> np.ndarray:
        """Complex response at ``s = j omega``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies in rad/s.

        Returns
        -------
        ndarray of complex, shape (n_freq,)
        """
        return self.response_at(1j * np.asarray(omega, dtype=float))

    def response_at(self, s) -> np.ndarray:
        """The transfer function at complex ``s`` (1/s), anywhere in the plane: ``frequency_response``
        is its value at ``s = j omega`` (the damped transforms of the window predictions need it off
        the imaginary axis, :mod:`casapeak.controllers.designed_window`).

        Parameters
        ----------
        s : array_like of complex, shape (n,)
        """
        num, den = self.coefficients()
        s = np.asarray(s, dtype=complex)
        return np.polyval(num, s) / np.polyval(den, s)

    def state_space(self) -> statespace.StateSpace:
        """Minimal continuous realisation ``(A, B, C, D)`` (controllable canonical form)."""
        return statespace.tf_to_ss(*self.coefficients())

    def to_transfer_function(self):
        """The block as a ``control.TransferFunction`` (continuous)."""
        import control

        num, den = self.coefficients()
        return control.tf(num, den)

    def check_sample_rate(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD) -> float:
        """Raise if ``sample_rate_hz`` cannot implement this block; return it as float.

        Parameters
        ----------
        sample_rate_hz : float
            The rate the block would run at, Hz; its characteristic frequencies must lie below
            the Nyquist frequency.
        min_samples_per_period : float
            Least samples per period of the block's highest characteristic frequency (below it
            the Tustin map distorts the response too much).
        """
        fs = _check_positive("sample_rate_hz", sample_rate_hz, repr(self))
        freqs = self.characteristic_frequencies_hz()
        if not freqs:
            return fs
        f_max = max(freqs)
        if f_max >= fs / 2.0:
            raise SpecificationError(
                f"{self!r}: characteristic frequency {f_max:g} Hz is at or above the Nyquist frequency "
                f"{fs / 2:g} Hz of sample rate {fs:g} Hz; lower the frequency or raise the sample rate above "
                f"{min_samples_per_period * f_max:g} Hz")
        if fs < min_samples_per_period * f_max:
            raise ExperimentError(
                f"{self!r}: sample rate {fs:g} Hz is below {min_samples_per_period:g} x its highest characteristic "
                f"frequency {f_max:g} Hz; use at least {min_samples_per_period * f_max:g} Hz or move the block's "
                "frequency down")
        return fs

    def discretise(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD
                   ) -> statespace.StateSpace:
        """Tustin discretisation ``(Ad, Bd, Cd, Dd)`` at ``sample_rate_hz`` (Hz).

        Prewarped at :attr:`prewarp_rad_s` when the block has one (exact response there).

        Parameters
        ----------
        sample_rate_hz : float
            Sample rate, Hz.
        min_samples_per_period : float
            As :meth:`check_sample_rate`, which runs first.
        """
        fs = self.check_sample_rate(sample_rate_hz, min_samples_per_period)
        return statespace.tustin(self.state_space(), fs, self.prewarp_rad_s)


# ----------------------------------------------------------------------------------------------
class PID(Block):
    """Parallel PID with a first-order tamed derivative.

    ``C(s) = kp + ki / s + kd s / (1 + s / w_d)``, ``w_d = 2 pi derivative_filter_hz``.

    Parameters
    ----------
    kp : float
        Proportional gain (input units -> output units, e.g. N/m), >= 0.
    ki : float
        Integral gain (per second), >= 0.
    kd : float
        Derivative gain (seconds), >= 0; needs ``derivative_filter_hz`` when > 0 so the block is proper.
    derivative_filter_hz : float, optional
        Corner of the derivative low-pass in Hz.
    """

    kind = "PID"

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, derivative_filter_hz: float | None = None):
        self.kp = _check_positive("kp", kp, "PID", allow_zero=True)
        self.ki = _check_positive("ki", ki, "PID", allow_zero=True)
        self.kd = _check_positive("kd", kd, "PID", allow_zero=True)
        if self.kp == 0 and self.ki == 0 and self.kd == 0:
            raise SpecificationError("PID: all gains are zero; give kp, ki or kd > 0")
        if self.kd > 0:
            if derivative_filter_hz is None:
                raise SpecificationError("PID: kd > 0 needs derivative_filter_hz (a tamed derivative keeps the "
                                         "controller proper); e.g. 3-10x the crossover frequency")
            self.derivative_filter_hz = _check_positive("derivative_filter_hz", derivative_filter_hz, "PID")
        else:
            self.derivative_filter_hz = _optional_positive("derivative_filter_hz", derivative_filter_hz, "PID")

    def __repr__(self) -> str:
        f = _optional_keyword("derivative_filter_hz", self.derivative_filter_hz)
        return f"PID(kp={self.kp:g}, ki={self.ki:g}, kd={self.kd:g}{f})"

    def coefficients(self):
        kp, ki, kd = self.kp, self.ki, self.kd
        if kd > 0:
            tau = 1.0 / (TWO_PI * self.derivative_filter_hz)
            if ki > 0:
                # [kp s (tau s + 1) + ki (tau s + 1) + kd s^2] / [s (tau s + 1)]
                num = np.array([kp * tau + kd, kp + ki * tau, ki])
                den = np.array([tau, 1.0, 0.0])
            else:
                num = np.array([kp * tau + kd, kp])
                den = np.array([tau, 1.0])
        elif ki > 0:
            num = np.array([kp, ki])
            den = np.array([1.0, 0.0])
        else:
            num = np.array([kp])
            den = np.array([1.0])
        return num, den

    def characteristic_frequencies_hz(self):
        return () if self.kd == 0 else (self.derivative_filter_hz,)


class PhaseLead(Block):
    """First-order phase lead ``k (1 + s / w_z) / (1 + s / w_p)`` with unit gain at its centre.

    ``w_z = w_c sqrt((1 - sin phi)/(1 + sin phi))``, ``w_p = w_c^2 / w_z``: the maximum phase
    ``phi`` sits at ``w_c = 2 pi center_hz`` and ``k`` makes ``|C(j w_c)| = 1`` so a lead does
    not move the crossover it is placed at.

    Parameters
    ----------
    center_hz : float
        Frequency of maximum phase lead, Hz.
    phase_deg : float
        Maximum phase lead in degrees, 0 < phase_deg < 90.
    """

    kind = "PhaseLead"

    def __init__(self, center_hz: float, phase_deg: float):
        self.center_hz = _check_positive("center_hz", center_hz, "PhaseLead")
        self.phase_deg = _check_positive("phase_deg", phase_deg, "PhaseLead")
        if not self.phase_deg < 90.0:
            raise SpecificationError(f"PhaseLead: phase_deg must be in (0, 90) degrees; got {phase_deg!r}")

    def __repr__(self) -> str:
        return f"PhaseLead(center_hz={self.center_hz:g}, phase_deg={self.phase_deg:g})"

    @property
    def ratio(self) -> float:
        """``w_p / w_z``."""
        s = math.sin(math.radians(self.phase_deg))
        return (1.0 + s) / (1.0 - s)

    @property
    def zero_hz(self) -> float:
        return self.center_hz / math.sqrt(self.ratio)

    @property
    def pole_hz(self) -> float:
        return self.center_hz * math.sqrt(self.ratio)

    def coefficients(self):
        wz, wp = TWO_PI * self.zero_hz, TWO_PI * self.pole_hz
        k = 1.0 / math.sqrt(self.ratio)
        return np.array([k / wz, k]), np.array([1.0 / wp, 1.0])

    def characteristic_frequencies_hz(self):
        return (self.pole_hz,)

    @property
    def prewarp_rad_s(self):
        return TWO_PI * self.center_hz


class LowPass(Block):
    """Unit-DC-gain low-pass: first order ``1/(1 + s/w)`` or second order ``w^2/(s^2 + 2 zeta w s + w^2)``.

    Parameters
    ----------
    cutoff_hz : float
        Corner frequency, Hz.
    order : {1, 2}
    damping : float
        ``zeta`` of the second-order form (ignored for order 1), > 0.
    """

    kind = "LowPass"

    def __init__(self, cutoff_hz: float, order: int = 2, damping: float = 0.7071067811865476):
        self.cutoff_hz = _check_positive("cutoff_hz", cutoff_hz, "LowPass")
        if order not in (1, 2):
            raise SpecificationError(f"LowPass: order must be 1 or 2; got {order!r}")
        self.order = int(order)
        self.damping = _check_positive("damping", damping, "LowPass")

    def __repr__(self) -> str:
        return f"LowPass(cutoff_hz={self.cutoff_hz:g}, order={self.order}, damping={self.damping:g})"

    def coefficients(self):
        w = TWO_PI * self.cutoff_hz
        if self.order == 1:
            return np.array([w]), np.array([1.0, w])
        return np.array([w * w]), np.array([1.0, 2.0 * self.damping * w, w * w])

    def characteristic_frequencies_hz(self):
        return (self.cutoff_hz,)


class _SecondOrderRatio(Block):
    """``(s^2 + 2 a w0 s + w0^2)/(s^2 + 2 b w0 s + w0^2)``: notch (a < b) and peak filter (a > b)."""

    def __init__(self, freq_hz: float, zeta_num: float, zeta_den: float):
        self.freq_hz = freq_hz
        self._zn = zeta_num
        self._zd = zeta_den

    @property
    def omega0_rad_s(self) -> float:
        return TWO_PI * self.freq_hz

    def coefficients(self):
        w = self.omega0_rad_s
        return (np.array([1.0, 2.0 * self._zn * w, w * w]),
                np.array([1.0, 2.0 * self._zd * w, w * w]))

    def frequency_response(self, omega):
        w0 = self.omega0_rad_s
        w = np.asarray(omega, dtype=float)
        re = w0 * w0 - w * w  # common real part of numerator and denominator
        return (re + 2j * self._zn * w0 * w) / (re + 2j * self._zd * w0 * w)

    def characteristic_frequencies_hz(self):
        return (self.freq_hz,)

    @property
    def prewarp_rad_s(self):
        return self.omega0_rad_s


class Notch(_SecondOrderRatio):
    """Notch ``(s^2 + 2 zeta_zero w0 s + w0^2)/(s^2 + 2 zeta_pole w0 s + w0^2)``.

    Depth at ``w0`` is ``zeta_zero / zeta_pole``; width grows with ``zeta_pole``.

    Parameters
    ----------
    freq_hz : float
        Notch frequency, Hz.
    zeta_zero, zeta_pole : float
        Damping of the zeros and poles, ``0 <= zeta_zero < zeta_pole``.
    """

    kind = "Notch"

    def __init__(self, freq_hz: float, zeta_zero: float = 0.02, zeta_pole: float = 0.3):
        f = _check_positive("freq_hz", freq_hz, "Notch")
        zz = _check_positive("zeta_zero", zeta_zero, "Notch", allow_zero=True)
        zp = _check_positive("zeta_pole", zeta_pole, "Notch")
        if not zz < zp:
            raise SpecificationError(f"Notch: needs zeta_zero < zeta_pole (a dip, not a peak); got "
                                     f"zeta_zero={zeta_zero!r}, zeta_pole={zeta_pole!r}")
        super().__init__(f, zz, zp)
        self.zeta_zero, self.zeta_pole = zz, zp

    @property
    def depth_db(self) -> float:
        return -math.inf if self.zeta_zero == 0 else 20.0 * math.log10(self.zeta_zero / self.zeta_pole)

    def __repr__(self) -> str:
        return f"Notch(freq_hz={self.freq_hz:g}, zeta_zero={self.zeta_zero:g}, zeta_pole={self.zeta_pole:g})"


class PeakFilter(_SecondOrderRatio):
    """Peak filter of paper eq. (1): ``F = (s^2 + 2 rho w0 s + w0^2)/(s^2 + 2 eta w0 s + w0^2) = Fn/Fd``.

    Gain ``rho/eta`` at ``w0`` (infinite for ``eta = 0``, an internal model of the sine).

    Parameters
    ----------
    freq_hz : float
        Peak frequency ``w0 / 2 pi``, Hz.
    rho, eta : float
        Damping of numerator and denominator, ``0 <= eta < rho <= 1``.
    """

    kind = "PeakFilter"

    def __init__(self, freq_hz: float, rho: float, eta: float = 0.0):
        f = _check_positive("freq_hz", freq_hz, "PeakFilter")
        r = _check_positive("rho", rho, "PeakFilter")
        e = _check_positive("eta", eta, "PeakFilter", allow_zero=True)
        if not (0.0 <= e < r <= 1.0):
            raise SpecificationError(f"PeakFilter: needs 0 <= eta < rho <= 1 (paper eq. 1; eta >= rho is a notch); "
                                     f"got rho={rho!r}, eta={eta!r}")
        super().__init__(f, r, e)
        self.rho, self.eta = r, e

    def __repr__(self) -> str:
        return f"PeakFilter(freq_hz={self.freq_hz:g}, rho={self.rho:g}, eta={self.eta:g})"

    @property
    def peak_gain(self) -> float:
        """``|F(j w0)| = rho / eta`` (inf for eta = 0)."""
        return math.inf if self.eta == 0 else self.rho / self.eta

    def numerator_response(self, omega) -> tuple[np.ndarray, np.ndarray]:
        """``Fn(j omega) = w0^2 - omega^2 + j 2 rho w0 omega`` as (real, imag) arrays ``(n_freq,)``.

        Affine in ``rho``: the real part does not depend on it, the imaginary part is ``rho`` times
        ``2 w0 omega`` (what the CCCP step of paper eqs. 24-29 uses).

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        return self._quadratic_parts(omega, self.rho)

    def denominator_response(self, omega) -> tuple[np.ndarray, np.ndarray]:
        """``Fd(j omega) = w0^2 - omega^2 + j 2 eta w0 omega`` as (real, imag) arrays ``(n_freq,)``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        return self._quadratic_parts(omega, self.eta)

    def _quadratic_parts(self, omega, damping: float) -> tuple[np.ndarray, np.ndarray]:
        """Real and imaginary parts of ``w0^2 - omega^2 + j 2 damping w0 omega`` (numerator: rho,
        denominator: eta)."""
        w0 = self.omega0_rad_s
        w = np.asarray(omega, dtype=float)
        return w0 * w0 - w * w, 2.0 * damping * w0 * w


# ----------------------------------------------------------------------------------------------
class DisturbanceObserver(Block):
    """Disturbance observer around a nominal double integrator ``P_n = 1/(m s^2)``.

    Signal flow (r = 0, so the measured output is ``y = -e``)::

        d_hat = Q (P_n^-1 y - u),   u = u_c - d_hat

    with ``Q = w_q^2 / (s^2 + 2 zeta_q w_q s + w_q^2)`` (relative degree 2, so ``Q P_n^-1`` is
    proper). ``u_c`` is the output of the blocks upstream of the observer, ``u`` its output. Solved
    for ``u`` this is the equivalent feedback block

        u = (u_c + Q m s^2 e) / (1 - Q),

    so a chain ``C_pre -> DOB -> C_post`` acts on the error as
    ``C_post (C_pre + Q m s^2)/(1 - Q)`` (``1 - Q`` has a zero at ``s = 0``: the observer adds
    integral action). The observer here acts on the error, as the equivalent feedback block of
    the classical one: identical for regulation (``r = 0``); in tracking the setpoint then passes
    the same path as the feedback (one degree of freedom), which is what the paper's loop
    ``L_i = P_ii C_i F_i`` and eq. (30) assume. On its own (``frequency_response``, ``state_space``) the block is taken with
    a unit upstream, ``u_c = e``: ``(1 + Q m s^2)/(1 - Q)``. ``AxisController`` uses
    :meth:`equivalent_response` and :meth:`two_input_state_space` to place it in a chain.

    Parameters
    ----------
    nominal_mass : float
        ``m`` of the nominal plant, kg (or kg m^2 for a rotation axis).
    q_cutoff_hz : float
        Corner of ``Q``, Hz (well below the crossover in the usual design).
    q_damping : float
        ``zeta_q`` of ``Q``.
    """

    kind = "DisturbanceObserver"

    def __init__(self, nominal_mass: float, q_cutoff_hz: float, q_damping: float = 1.0):
        self.nominal_mass = _check_positive("nominal_mass", nominal_mass, "DisturbanceObserver")
        self.q_cutoff_hz = _check_positive("q_cutoff_hz", q_cutoff_hz, "DisturbanceObserver")
        self.q_damping = _check_positive("q_damping", q_damping, "DisturbanceObserver")

    def __repr__(self) -> str:
        return (f"DisturbanceObserver(nominal_mass={self.nominal_mass:g}, q_cutoff_hz={self.q_cutoff_hz:g}, "
                f"q_damping={self.q_damping:g})")

    def _q_den(self) -> np.ndarray:
        w = TWO_PI * self.q_cutoff_hz
        return np.array([1.0, 2.0 * self.q_damping * w, w * w])

    def q_response(self, omega) -> np.ndarray:
        """The observer filter ``Q(j omega)``, complex ``(n_freq,)``.

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        w = TWO_PI * self.q_cutoff_hz
        s = 1j * np.asarray(omega, dtype=float)
        return w * w / np.polyval(self._q_den(), s)

    def equivalent_response(self, omega, upstream) -> np.ndarray:
        """``(C_pre + Q m s^2)/(1 - Q)`` for the upstream response ``C_pre(j omega)`` (complex, (n_freq,)).

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        upstream : complex or array_like of complex, shape (n_freq,)
            ``C_pre(j omega)``, the blocks before the observer (1 for none).
        """
        return self.equivalent_response_at(1j * np.asarray(omega, dtype=float), upstream)

    def equivalent_response_at(self, s, upstream) -> np.ndarray:
        """:meth:`equivalent_response` at complex ``s`` (1/s), ``C_pre`` given there.

        Parameters
        ----------
        s : array_like of complex, shape (n,)
        upstream : complex or array_like of complex, shape (n,)
        """
        w = TWO_PI * self.q_cutoff_hz
        s = np.asarray(s, dtype=complex)
        dq = np.polyval(self._q_den(), s)
        # multiply through by den(Q): (C_pre dq + w^2 m s^2) / (dq - w^2), no cancellation issue at s -> 0
        return (np.asarray(upstream) * dq + w * w * self.nominal_mass * s * s) / (dq - w * w)

    def frequency_response(self, omega) -> np.ndarray:
        """The observer alone, ``(1 + Q m s^2)/(1 - Q)`` (:meth:`equivalent_response` with ``C_pre = 1``).

        Parameters
        ----------
        omega : array_like, shape (n_freq,)
            Frequencies, rad/s.
        """
        return self.equivalent_response(omega, 1.0)

    def response_at(self, s) -> np.ndarray:
        """The observer alone at complex ``s`` (:meth:`equivalent_response_at` with ``C_pre = 1``).

        Parameters
        ----------
        s : array_like of complex, shape (n,)
        """
        return self.equivalent_response_at(s, 1.0)

    def equivalent_coefficients(self, num_pre, den_pre) -> tuple[np.ndarray, np.ndarray]:
        """Polynomials of ``(C_pre + Q m s^2)/(1 - Q)`` for ``C_pre = num_pre/den_pre``.

        Parameters
        ----------
        num_pre, den_pre : array_like
            Numerator and denominator of ``C_pre(s)``, highest power first (numpy.polyval order).
        """
        w2 = (TWO_PI * self.q_cutoff_hz) ** 2
        dq = self._q_den()
        num = np.polyadd(np.polymul(num_pre, dq), np.polymul([w2 * self.nominal_mass, 0.0, 0.0], den_pre))
        den = np.polymul(den_pre, np.polysub(dq, [w2]))
        return np.trim_zeros(num, "f"), np.trim_zeros(den, "f")

    def coefficients(self):
        return self.equivalent_coefficients([1.0], [1.0])

    def two_input_state_space(self) -> statespace.StateSpace:
        """Realisation with inputs ``(u_c, e)`` and output ``u`` (2 states, one at ``s = 0``).

        The ``Q`` filter of ``u`` and ``Q m s^2`` of ``e`` share one denominator (observable
        canonical form); the algebraic loop ``u = u_c + Q u + ...`` is closed exactly because
        ``Q`` is strictly proper.
        """
        w = TWO_PI * self.q_cutoff_hz
        a1, a0 = 2.0 * self.q_damping * w, w * w
        m = self.nominal_mass
        A = np.array([[-a1, 1.0], [-a0, 0.0]])
        Cq = np.array([[1.0, 0.0]])
        B_u = np.array([[0.0], [w * w]])  # Q = w^2 / den
        # Q m s^2 = m w^2 - m w^2 (a1 s + a0)/den
        B_e = np.array([[-m * w * w * a1], [-m * w * w * a0]])
        D_e = m * w * w
        # u = u_c + Cq x + D_e e;  x' = A x + B_u u + B_e e
        A_cl = A + B_u @ Cq
        B_cl = np.hstack([B_u, B_u * D_e + B_e])
        C_cl = Cq
        D_cl = np.array([[1.0, D_e]])
        return A_cl, B_cl, C_cl, D_cl

    def state_space(self) -> statespace.StateSpace:
        A, B, C, D = self.two_input_state_space()
        return A, B[:, :1] + B[:, 1:], C, D[:, :1] + D[:, 1:]

    def characteristic_frequencies_hz(self):
        return (self.q_cutoff_hz,)


class TransferFunction(Block):
    """A proper rational block given by its coefficients: continuous ``num(s)/den(s)``, or discrete
    ``num(z)/den(z)`` with its sample rate (e.g. a controller exported from a real machine).

    A discrete block responds as ``num(e^{j w T}) / den(e^{j w T})`` (exact, warping included);
    its continuous realisation (``coefficients``, ``state_space``) is the inverse Tustin image
    ``z = (1 + s T/2)/(1 - s T/2)``, so :meth:`discretise` at its own sample rate gives the
    original discrete controller back (and any other rate is refused). A continuous block is
    discretised by plain Tustin as one piece: a chain of casapeak blocks prewarps each notch and
    lead at its own frequency, so the two differ near a notch (about 1 % below 300 Hz for the
    stage preset at 10 kHz) though their continuous responses agree to rounding. High-order
    discrete coefficients (poles crowded near ``z = 1`` at a high sample rate) are ill-conditioned
    as polynomials; give such a controller in continuous form or as an FRD.

    Parameters
    ----------
    num, den : sequence of float
        Coefficients, highest power first (of ``s``, or of ``z`` when ``sample_rate_hz`` is given);
        ``den`` not all zero, ``deg num <= deg den``.
    sample_rate_hz : float, optional
        Sample rate of a discrete block, Hz.
    """

    kind = "TransferFunction"

    def __init__(self, num, den, sample_rate_hz: float | None = None):
        num_a, den_a = (np.trim_zeros(np.atleast_1d(np.asarray(v, dtype=float)), "f") for v in (num, den))
        if num_a.ndim != 1 or den_a.ndim != 1:
            raise SpecificationError("TransferFunction: num and den must be 1-D coefficient lists")
        if not (np.all(np.isfinite(num_a)) and np.all(np.isfinite(den_a))):
            raise SpecificationError("TransferFunction: num and den must be finite numbers")
        if den_a.size == 0 or num_a.size == 0:
            raise SpecificationError("TransferFunction: num and den need at least one non-zero coefficient")
        if num_a.size > den_a.size:
            raise SpecificationError(f"TransferFunction: improper (numerator degree {num_a.size - 1} > denominator "
                                     f"degree {den_a.size - 1}); a controller must be proper")
        self.num = [float(v) for v in num_a]
        self.den = [float(v) for v in den_a]
        self.sample_rate_hz = _optional_positive("sample_rate_hz", sample_rate_hz, "TransferFunction")

    def __repr__(self) -> str:
        fs = _optional_keyword("sample_rate_hz", self.sample_rate_hz)
        return f"TransferFunction(order {len(self.den) - 1}{fs})"

    def coefficients(self):
        num, den = np.array(self.num), np.array(self.den)
        if self.sample_rate_hz is None:
            return num, den
        # z = (1 + s h)/(1 - s h), h = T/2: multiply num(z), den(z) by (1 - s h)^n
        n = den.size - 1
        h = 0.5 / self.sample_rate_hz
        zp, zm = np.array([h, 1.0]), np.array([-h, 1.0])  # 1 + s h, 1 - s h

        def image(c):
            out = np.zeros(n + 1)
            deg = c.size - 1
            for k, ck in enumerate(c):
                p = deg - k  # power of z
                term = np.array([ck])
                for _ in range(p):
                    term = np.polymul(term, zp)
                for _ in range(n - p):
                    term = np.polymul(term, zm)
                out = np.polyadd(out, term)
            return out

        num_s, den_s = image(num), image(den)
        lead = den_s[np.nonzero(den_s)[0][0]]
        return num_s / lead, den_s / lead

    def frequency_response(self, omega):
        if self.sample_rate_hz is None:
            return super().frequency_response(omega)
        z = np.exp(1j * np.asarray(omega, dtype=float) / self.sample_rate_hz)
        return np.polyval(self.num, z) / np.polyval(self.den, z)

    def response_at(self, s):
        if self.sample_rate_hz is None:
            return super().response_at(s)
        z = np.exp(np.asarray(s, dtype=complex) / self.sample_rate_hz)
        return np.polyval(self.num, z) / np.polyval(self.den, z)

    def characteristic_frequencies_hz(self):
        if self.sample_rate_hz is not None:
            return ()
        roots = np.concatenate([np.roots(self.num), np.roots(self.den)]) if len(self.den) > 1 else np.zeros(0)
        mags = np.abs(roots[np.abs(roots) > 0]) / TWO_PI
        return tuple(float(m) for m in mags)

    def check_sample_rate(self, sample_rate_hz: float, min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD) -> float:
        if self.sample_rate_hz is None:
            return super().check_sample_rate(sample_rate_hz, min_samples_per_period)
        fs = _check_positive("sample_rate_hz", sample_rate_hz, repr(self))
        if not math.isclose(fs, self.sample_rate_hz, rel_tol=1e-9):
            raise SpecificationError(f"{self!r}: a discrete controller at {self.sample_rate_hz:g} Hz cannot run at "
                                     f"{fs:g} Hz; give its coefficients at {fs:g} Hz or run the loop at "
                                     f"{self.sample_rate_hz:g} Hz")
        return fs


_KINDS = {c.kind: c for c in (PID, PhaseLead, LowPass, Notch, PeakFilter, DisturbanceObserver, TransferFunction)}


def block_from_description(description: dict) -> Block:
    """Rebuild a block from :meth:`Block.describe` output.

    Parameters
    ----------
    description : dict
        ``kind`` (the block's :attr:`Block.kind`, e.g. ``"PID"``) and its constructor arguments.
    """
    d = dict(description)
    kind = d.pop("kind", None)
    if kind not in _KINDS:
        raise SpecificationError(f"unknown block kind {kind!r}; expected one of {sorted(_KINDS)}")
    try:
        return _KINDS[kind](**d)
    except TypeError as err:
        raise SpecificationError(f"block {kind!r}: bad parameters {sorted(d)}: {err}") from None
