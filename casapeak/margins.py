"""Loop margins on frequency-response data, the margin circle (paper eqs. 2-3) and the generalized
Gershgorin interaction index (paper eqs. 9-11).

All functions work on sampled responses: ``L`` complex ``(n_freq,)`` on a strictly increasing grid
``omega`` (rad/s), or a 1x1 :class:`casapeak.frd.FRD`. Crossings between grid points are located
by linear interpolation in log-frequency (of ``log |L|`` for gain crossovers, of the unwrapped
phase for phase crossovers), so margins are accurate to second order in the grid spacing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import DataError, DimensionError, GridError, SpecificationError

__all__ = ["Margins", "loop_margins", "axis_margins", "circle", "interaction_matrix", "interaction_index",
           "gershgorin_band", "gershgorin_clearance"]


# The numpydoc layout of a record class; its fields are the loop's own margins.
@dataclass(frozen=True)
class Margins:
    """Stability margins of a SISO loop ``L`` sampled on a grid.

    Attributes
    ----------
    gain_margin_db : float
        The gain margin closest to 0 dB over all phase crossovers (as python-control's
        ``stability_margins``): positive means the gain may grow by this much, negative (a
        phase crossover where ``|L| > 1``, as at low frequency in a conditionally stable loop
        with integral action on a double integrator) means it may shrink by this much. ``inf``
        when the phase never crosses -180 deg on the grid.
    phase_margin_deg : float
        The phase margin of smallest magnitude over all gain crossovers, deg in [-180, 180);
        ``inf`` when ``|L|`` never crosses 1.
    crossover_hz : float
        The lowest gain crossover (the loop's bandwidth ``f_c`` used for the Gershgorin band),
        Hz; ``nan`` without one.
    phase_crossover_hz : float
        Frequency of the phase crossover that gives ``gain_margin_db``, Hz.
    phase_margin_crossover_hz : float
        Frequency of the gain crossover that gives ``phase_margin_deg``, Hz.
    modulus_margin : float
        ``min |1 + L|`` on the grid (inverse of the sensitivity peak).
    modulus_margin_hz : float
    gain_crossovers_hz, phase_margins_deg : ndarray
        All gain crossovers and the phase margin at each.
    phase_crossovers_hz, gain_margins_db : ndarray
        All phase crossovers and the gain margin at each.

    The two directions are named apart by :attr:`upper_gain_margin_db` (how much the gain may
    grow: the smallest positive margin) and :attr:`lower_gain_margin_db` (how much it may shrink:
    the smallest magnitude of the negative ones), each ``inf`` when there is none.
    """

    gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    phase_crossover_hz: float
    phase_margin_crossover_hz: float
    modulus_margin: float
    modulus_margin_hz: float
    gain_crossovers_hz: np.ndarray = field(repr=False)
    phase_margins_deg: np.ndarray = field(repr=False)
    phase_crossovers_hz: np.ndarray = field(repr=False)
    gain_margins_db: np.ndarray = field(repr=False)

    @property
    def upper_gain_margin_db(self) -> float:
        up = self.gain_margins_db[self.gain_margins_db >= 0]
        return float(up.min()) if up.size else math.inf

    @property
    def lower_gain_margin_db(self) -> float:
        down = self.gain_margins_db[self.gain_margins_db < 0]
        return float(-down.max()) if down.size else math.inf

    def meets(self, gm_db: float, pm_deg: float) -> bool:
        """True when ``gain_margin_db >= gm_db`` and ``phase_margin_deg >= pm_deg``.

        Parameters
        ----------
        gm_db, pm_deg : float
            Required gain margin (dB) and phase margin (deg).
        """
        return bool(self.gain_margin_db >= gm_db and self.phase_margin_deg >= pm_deg)

    def as_dict(self) -> dict:
        return {"gain_margin_db": self.gain_margin_db, "phase_margin_deg": self.phase_margin_deg,
                "crossover_hz": self.crossover_hz, "phase_crossover_hz": self.phase_crossover_hz,
                "phase_margin_crossover_hz": self.phase_margin_crossover_hz,
                "upper_gain_margin_db": self.upper_gain_margin_db, "lower_gain_margin_db": self.lower_gain_margin_db,
                "modulus_margin": self.modulus_margin, "modulus_margin_hz": self.modulus_margin_hz,
                "gain_crossovers_hz": self.gain_crossovers_hz.tolist(),
                "phase_margins_deg": self.phase_margins_deg.tolist(),
                "phase_crossovers_hz": self.phase_crossovers_hz.tolist(),
                "gain_margins_db": self.gain_margins_db.tolist()}


def _siso(L, omega):
    """``(L (n,), omega (n,))`` from an array or a 1x1 FRD."""
    if hasattr(L, "response") and hasattr(L, "omega"):
        if L.shape != (1, 1):
            raise DimensionError(f"loop_margins needs a SISO loop (1x1 FRD); got an FRD of shape {L.shape}; "
                                 "select one element, e.g. L[i, i]")
        if omega is None:
            omega = L.omega
        L = L.response[0, 0]
    if omega is None:
        raise GridError("loop_margins: give omega (rad/s) with an array L")
    L = np.asarray(L, dtype=complex)
    w = np.asarray(omega, dtype=float)
    if L.ndim != 1 or w.ndim != 1 or L.shape != w.shape:
        raise DimensionError(f"loop_margins: L and omega must be 1-D of the same length; got L {L.shape}, "
                             f"omega {w.shape}")
    if w.size < 2 or np.any(w <= 0) or np.any(np.diff(w) <= 0):
        raise GridError("loop_margins: omega must be positive and strictly increasing (rad/s) with >= 2 points")
    if not np.all(np.isfinite(L)):
        raise DataError("loop_margins: L has NaN/inf values")
    if np.any(L == 0):
        raise DataError("loop_margins: L is exactly zero at some frequency; margins need log|L|")
    return L, w


def loop_margins(L, omega=None) -> Margins:
    """Gain and phase margins, crossovers and modulus margin of a sampled SISO loop.

    Parameters
    ----------
    L : array_like of complex, shape (n_freq,), or 1x1 FRD
        Open-loop response ``L(j omega)`` (e.g. ``P_ii C_i`` with the loop delay).
    omega : array_like, shape (n_freq,)
        Strictly increasing frequencies in rad/s (taken from the FRD when omitted).

    Returns
    -------
    Margins
    """
    L, w = _siso(L, omega)
    x = np.log(w)
    lm = np.log(np.abs(L))
    ph = np.unwrap(np.angle(L))

    # gain crossovers: sign change of log|L| (a grid point exactly on |L| = 1 counts once)
    s = np.sign(lm)
    idx = np.where(s[:-1] * s[1:] < 0)[0]
    exact = np.where(s == 0)[0]
    xs, phs = [], []
    for k in idx:
        t = lm[k] / (lm[k] - lm[k + 1])
        xs.append(x[k] + t * (x[k + 1] - x[k]))
        phs.append(ph[k] + t * (ph[k + 1] - ph[k]))
    for k in exact:
        xs.append(x[k])
        phs.append(ph[k])
    order = np.argsort(xs)
    gc_hz = np.exp(np.asarray(xs, dtype=float)[order]) / (2 * math.pi)
    pm = np.remainder(np.degrees(np.asarray(phs, dtype=float)[order]), 360.0) - 180.0

    # phase crossovers: the unwrapped phase crosses -180 + 360 n
    q = (np.degrees(ph) + 180.0) / 360.0
    xs, lms = [], []
    for k in range(q.size - 1):
        lo, hi = sorted((q[k], q[k + 1]))
        n_lo, n_hi = math.ceil(lo), math.floor(hi)
        for n in range(n_lo, n_hi + 1):
            if q[k + 1] == q[k]:
                t = 0.0
            else:
                t = (n - q[k]) / (q[k + 1] - q[k])
            if t == 1.0:
                continue  # counted as t = 0 of the next interval
            xs.append(x[k] + t * (x[k + 1] - x[k]))
            lms.append(lm[k] + t * (lm[k + 1] - lm[k]))
    order = np.argsort(xs)
    pc_hz = np.exp(np.asarray(xs, dtype=float)[order]) / (2 * math.pi)
    gm = -20.0 / math.log(10.0) * np.asarray(lms, dtype=float)[order]

    if gm.size:
        i = int(np.argmin(np.abs(gm)))
        gain_margin_db, phase_crossover_hz = float(gm[i]), float(pc_hz[i])
    else:
        gain_margin_db, phase_crossover_hz = math.inf, math.nan
    if pm.size:
        i = int(np.argmin(np.abs(pm)))
        phase_margin_deg, pm_hz = float(pm[i]), float(gc_hz[i])
        crossover_hz = float(gc_hz[0])
    else:
        phase_margin_deg, pm_hz, crossover_hz = math.inf, math.nan, math.nan
    d = np.abs(1.0 + L)
    j = int(np.argmin(d))
    return Margins(gain_margin_db, phase_margin_deg, crossover_hz, phase_crossover_hz, pm_hz,
                   float(d[j]), float(w[j] / (2 * math.pi)), gc_hz, pm, pc_hz, gm)


def axis_margins(P, C, omega=None) -> dict:
    """Margins of every axis loop ``L_i = P_ii C_i`` (paper Sec. 2.2), keyed by axis.

    Parameters
    ----------
    P : FRD (n x n) or array (n, n, n_freq)
        Plant (with the loop delay if it should count).
    C : ControllerSet, FRD (n x n diagonal) or array (n, n_freq) of diagonal responses
    omega : array_like, optional
        rad/s; taken from ``P`` when it is an FRD.

    Returns
    -------
    dict axis name -> Margins
        Names from the ControllerSet, else from ``P.outputs``, else ``"0", "1", ...``.
    """
    r = _square_response(P)
    if omega is None:
        omega = getattr(P, "omega", None)
    if omega is None:
        raise GridError("axis_margins: give omega (rad/s) with an array P")
    n = r.shape[0]
    names = None
    if hasattr(C, "axis_order") and hasattr(C, "frequency_responses"):
        names = list(C.axis_order)
        c = C.frequency_responses(omega)
    elif hasattr(C, "response"):
        c = np.diagonal(C.response, axis1=0, axis2=1).T
    else:
        c = np.asarray(C, dtype=complex)
    if c.shape != (n, r.shape[2]):
        raise DimensionError(f"axis_margins: controllers give diagonal responses of shape {c.shape}; the plant "
                             f"needs ({n}, {r.shape[2]})")
    if names is None:
        names = list(getattr(P, "outputs", [str(i) for i in range(n)]))
    return {names[i]: loop_margins(r[i, i] * c[i], omega) for i in range(n)}


def circle(gm_db: float, pm_deg: float) -> tuple[float, float]:
    """Centre ``-sigma`` and radius ``r_m`` of the margin circle, paper eqs. (2)-(3).

    ``g = 10^(gm_db/20)``, ``phi = pm_deg`` in rad:
    ``sigma = (g^2 - 1) / (2 g (g cos phi - 1))``,
    ``r_m = ((g - 1)^2 + 2 g (1 - cos phi)) / (2 g (g cos phi - 1))``.
    The circle passes through ``-1/g`` and the unit-circle point at angle ``-180 + pm``; a loop
    outside it has at least these margins. Reference: 4 dB, 20 deg -> (0.9748, 0.3438).

    Parameters
    ----------
    gm_db : float
        Gain margin, dB (> 0).
    pm_deg : float
        Phase margin, deg (in (0, 90)).

    Raises
    ------
    SpecificationError
        When ``gm_db <= 0``, ``pm_deg`` is outside (0, 90) or ``g cos(phi) <= 1`` (no circle
        through both points with the critical point outside).
    """
    try:
        gm_db, pm_deg = float(gm_db), float(pm_deg)
    except (TypeError, ValueError):
        raise SpecificationError(f"circle: gm_db and pm_deg must be numbers; got {gm_db!r}, {pm_deg!r}") from None
    if not (math.isfinite(gm_db) and gm_db > 0):
        raise SpecificationError(f"circle: gain margin must be > 0 dB; got {gm_db!r} dB")
    if not (math.isfinite(pm_deg) and 0 < pm_deg < 90):
        raise SpecificationError(f"circle: phase margin must be in (0, 90) deg; got {pm_deg!r} deg")
    g = 10.0 ** (gm_db / 20.0)
    c = math.cos(math.radians(pm_deg))
    if g * c <= 1.0:
        raise SpecificationError(
            f"circle: gm = {gm_db:g} dB (g = {g:.4g}) and pm = {pm_deg:g} deg give g cos(pm) = {g * c:.4g} <= 1: "
            "no margin circle exists (eqs. 2-3); ask for a larger gain margin or a smaller phase margin")
    den = 2.0 * g * (g * c - 1.0)
    return (g * g - 1.0) / den, ((g - 1.0) ** 2 + 2.0 * g * (1.0 - c)) / den


def _square_response(P) -> np.ndarray:
    r = P.response if hasattr(P, "response") else np.asarray(P)
    r = np.asarray(r, dtype=complex)
    if r.ndim != 3 or r.shape[0] != r.shape[1]:
        raise DimensionError(f"expected a square plant response (n, n, n_freq); got shape {r.shape}")
    return r


def interaction_matrix(P) -> np.ndarray:
    """``M_ij = |P_ij / P_jj|`` off the diagonal, 0 on it (paper eq. 9); shape ``(n, n, n_freq)``.

    Parameters
    ----------
    P : FRD (n x n) or array_like (n, n, n_freq)
        Square plant response.
    """
    r = _square_response(P)
    diag = np.diagonal(r, axis1=0, axis2=1).T  # (n, n_freq)
    if np.any(diag == 0):
        raise DataError("interaction_matrix: a diagonal element P_jj is zero at some frequency")
    M = np.abs(r / diag[None, :, :])
    n = r.shape[0]
    M[np.arange(n), np.arange(n), :] = 0.0
    return M


def interaction_index(P) -> np.ndarray:
    """``lambda(omega) = max |eig(M(omega))|``, the spectral radius of :func:`interaction_matrix`
    (paper eq. 10); real ``(n_freq,)``.

    Invariant to the units of the axes (a diagonal scaling of inputs and outputs is a similarity
    transform of ``M``).

    Parameters
    ----------
    P : FRD (n x n) or array_like (n, n, n_freq)
        Square plant response.
    """
    M = interaction_matrix(P)
    ev = np.linalg.eigvals(np.moveaxis(M, -1, 0))
    return np.max(np.abs(ev), axis=1)


def gershgorin_band(omega, crossover_hz: float) -> np.ndarray:
    """Boolean mask of the paper's band ``f_c/2 <= f < 2 f_c`` (eq. 11) on ``omega`` (rad/s).

    Parameters
    ----------
    omega : array_like (n_freq,)
        Grid, rad/s.
    crossover_hz : float
        The loop's crossover ``f_c``, Hz (> 0).
    """
    f = np.asarray(omega, dtype=float) / (2 * math.pi)
    if not (math.isfinite(crossover_hz) and crossover_hz > 0):
        raise SpecificationError(f"gershgorin_band: crossover_hz must be > 0; got {crossover_hz!r}")
    return (f >= crossover_hz / 2.0) & (f < 2.0 * crossover_hz)


def gershgorin_clearance(L, lam, omega, crossover_hz: float) -> float:
    """``min over the band of |1 + L| - lambda |L|`` (> 0: the Gershgorin band clears -1, eq. 21
    without peak filter).

    Parameters
    ----------
    L : array_like of complex, shape (n_freq,)
        ``P_ii C_i`` (with delay) of one axis.
    lam : array_like, shape (n_freq,)
        :func:`interaction_index` on the same grid.
    omega : array_like, shape (n_freq,)
        rad/s.
    crossover_hz : float
        ``f_c`` of this axis.
    """
    L = np.asarray(L, dtype=complex)
    lam = np.asarray(lam, dtype=float)
    mask = gershgorin_band(omega, crossover_hz)
    if not np.any(mask):
        raise GridError(f"gershgorin_clearance: no grid point in [{crossover_hz / 2:g}, {2 * crossover_hz:g}) Hz")
    return float(np.min(np.abs(1.0 + L[mask]) - lam[mask] * np.abs(L[mask])))
