"""The paper's pre-condition, checked before any design: the fixed controllers alone (``F = 1``)
must already meet what the peak filter will be asked to keep.

- every unfiltered loop ``L_i = P_ii C_i`` is outside the margin circle, eq. (20) with ``F = 1``
  (circle of eqs. 2-3);
- the generalized Gershgorin bands, eq. (21) with ``F = 1``, stay clear of -1 in
  ``band_factors[0] f_c <= f < band_factors[1] f_c`` (paper eq. 11);
- the n x n closed loop is stable: from the state-space closed loop when the caller has it,
  else by the generalized Nyquist criterion on the FRD (:func:`nyquist_unstable_poles`), or,
  where that count cannot be trusted (suspension modes at the grid's start: on the shipped
  stage's measured FRD from 1 Hz, with modes at 0.35-1.23 Hz, ``det(I + L)`` of the "designed"
  controllers falls like ``w^-14.28`` there and the count reads -1), relative to controllers known
  to be stable on the same plant (:func:`relative_unstable_poles`, :func:`stability_against_reference`:
  the plant cancels; there the relative count reads 0, as the stage FMU's state space says).

:func:`check_unfiltered_loops` returns a :class:`PreconditionReport` or raises
:class:`~casapeak.exceptions.PreconditionError` naming every failing axis at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from casapeak.exceptions import DimensionError, GridError, PreconditionError, SpecificationError
from casapeak.margins import circle, interaction_index, loop_margins

__all__ = ["PreconditionReport", "NyquistCount", "check_unfiltered_loops", "nyquist_unstable_poles",
           "relative_unstable_poles", "stability_against_reference"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class NyquistCount:
    """Result of the generalized Nyquist count on a frequency grid.

    Attributes
    ----------
    unstable_poles : int
        Closed-loop poles in the right half plane, ``Z = P - N`` (rounded).
    raw_count : float
        The same before rounding (far from an integer means the grid misses part of the curve).
    origin_poles : int
        Poles of ``det(I + L)`` at ``s = 0`` read from the low-frequency slope (integrators).
    reliable : bool
        False when the grid cannot support the count (see ``notes``).
    notes : tuple of str
    """

    unstable_poles: int
    raw_count: float
    origin_poles: int
    reliable: bool
    notes: tuple = ()


def nyquist_unstable_poles(L: np.ndarray, omega: np.ndarray, open_loop_unstable_poles: int = 0) -> NyquistCount:
    """Closed-loop right-half-plane poles of ``(I + L)^-1`` by the generalized Nyquist criterion.

    The Nyquist D-contour (indented to the right around ``s = 0``) maps through
    ``f(s) = det(I + L(s))``; the number of clockwise encirclements of the origin is
    ``Z - P`` (``Z`` closed-loop, ``P`` open-loop right-half-plane poles). For a real system
    ``f(-j w) = conj f(j w)``, so the whole contour follows from the positive frequencies:
    ``Z = P - (2 D - Q pi) / (2 pi)``, with ``D`` the continuous change of ``arg f`` from
    ``w = 0+`` to ``w = inf`` and ``Q`` the order of the pole of ``f`` at the origin (the
    indentation turns its phase by ``-Q pi``).

    What the grid cannot see, and how it is closed:

    - below ``omega[0]`` the loop is taken to follow its local power law there,
      ``f ~ c (j w)^-Q`` with ``Q`` from the slope of ``log |det(I + L)|`` at the first grid
      points and ``c`` real. Lightly damped stable poles below the grid (a suspension mode)
      count the same as poles at the origin, so the count stays right as long as the loop
      gain is large below the grid (no gain crossover there); ``reliable`` is False when the
      smallest singular value of ``L(j omega[0])`` is not above 1, or when the slope is not
      close to a whole number or the phase is more than 30 deg off that power law (a mode
      right at the grid's start, as the stage's 0.35-1.23 Hz suspension on a grid from 1 Hz
      can be: then give the stability from the state space, or start the grid lower);
    - above ``omega[-1]`` every eigenvalue of ``L`` is taken to stay inside the unit circle,
      so ``arg f`` returns to 0 without a turn; ``reliable`` is False when ``L(j omega[-1])``
      has an eigenvalue of modulus >= 1 (a resonance beyond the grid cannot be seen at all);
    - between grid points ``arg f`` is unwrapped: a step over 90 deg (a lightly damped mode or
      ``f`` passing close to 0 between two points) makes the count ``reliable = False``.

    Parameters
    ----------
    L : array_like of complex, shape (n, n, n_freq)
        Open loop ``P C`` on the grid.
    omega : array_like, shape (n_freq,)
        rad/s, strictly increasing.
    open_loop_unstable_poles : int
        ``P``: open-loop poles with positive real part (poles at the origin do not count).

    Returns
    -------
    NyquistCount
    """
    L = np.asarray(L, dtype=complex)
    w = np.asarray(omega, dtype=float)
    if L.ndim != 3 or L.shape[0] != L.shape[1] or L.shape[2] != w.size:
        raise DimensionError(f"nyquist_unstable_poles: L must be (n, n, n_freq={w.size}); got {L.shape}")
    if w.size < 3 or np.any(np.diff(w) <= 0) or np.any(w <= 0):
        raise GridError("nyquist_unstable_poles: omega must be positive, strictly increasing, >= 3 points")
    n = L.shape[0]
    Lk = np.moveaxis(L, -1, 0)
    f = np.linalg.det(np.eye(n)[None] + Lk)
    notes = []
    if np.any(f == 0):
        k = int(np.argmax(f == 0))
        return NyquistCount(int(open_loop_unstable_poles) + 1, math.nan, 0, False,
                            (f"det(I + L) = 0 at {w[k] / TWO_PI:.4g} Hz: a closed-loop pole on the imaginary axis",))
    ph = np.unwrap(np.angle(f))
    step = np.max(np.abs(np.diff(ph)))
    if step > math.pi / 2:
        k = int(np.argmax(np.abs(np.diff(ph))))
        notes.append(f"arg det(I + L) turns by {math.degrees(step):.0f} deg between {w[k] / TWO_PI:.4g} and "
                     f"{w[k + 1] / TWO_PI:.4g} Hz: the grid is too coarse there for the count")
    # low end: f ~ c (j w)^-Q with c real
    slope = -(np.log(np.abs(f[2])) - np.log(np.abs(f[0]))) / (np.log(w[2]) - np.log(w[0]))
    q = int(round(slope))
    if abs(slope - q) > 0.25:
        notes.append(f"det(I + L) falls like w^-{slope:.2f} at the grid's start: no whole number of integrators; "
                     "start the grid lower")
    sv_min = float(np.linalg.svd(Lk[0], compute_uv=False).min())
    if q > 0 and not sv_min > 1.0:
        notes.append(f"the loop gain at the grid's start {w[0] / TWO_PI:.4g} Hz is not above 1 (smallest singular "
                     f"value {sv_min:.3g}): what happens below the grid is unknown")
    a0 = ph[0] + q * math.pi / 2
    closure_low = a0 - math.pi * round(a0 / math.pi)
    if abs(closure_low) > math.radians(30.0):
        notes.append(f"the phase of det(I + L) at the grid's start is {math.degrees(closure_low):+.0f} deg off a "
                     f"real c (j w)^-{q}: the low-frequency dynamics (e.g. a suspension mode near "
                     f"{w[0] / TWO_PI:.4g} Hz) are not resolved; start the grid lower")
    # high end: arg f returns to 0 through the eigenvalue factors, each inside the right half plane
    lam = np.linalg.eigvals(Lk[-1])
    if np.max(np.abs(lam)) >= 1.0:
        notes.append(f"the loop gain at the grid's end {w[-1] / TWO_PI:.4g} Hz is >= 1 (|eig L| up to "
                     f"{np.max(np.abs(lam)):.3g}): what happens above the grid is unknown")
    closure_high = -float(np.sum(np.angle(1.0 + lam)))
    D = (ph[-1] - ph[0]) + closure_low + closure_high
    raw = int(open_loop_unstable_poles) - (2.0 * D - q * math.pi) / TWO_PI
    z = int(round(raw))
    if abs(raw - z) > 0.25:
        notes.append(f"the count {raw:.2f} is not close to a whole number")
    elif z < 0:
        notes.append(f"the count is {z}: fewer closed-loop than zero unstable poles, so the open loop has more "
                     f"than the {open_loop_unstable_poles} unstable pole(s) given")
    return NyquistCount(max(z, 0), float(raw), q, not notes, tuple(notes))


def relative_unstable_poles(L, L_ref, omega, controller_ratio_below, reference_unstable_poles: int = 0,
                            decades_below: float = 4.0) -> NyquistCount:
    """Closed-loop right-half-plane poles with the loop ``L`` counted against a reference loop ``L_ref``
    on the same plant whose count is known (the controllers the data were measured with, stable on
    the machine).

    ``g = det(I + L) / det(I + L_ref)`` winds around 0 by ``Z_ref - Z`` times along the D-contour
    (the plant's poles cancel: both loops have them), so ``Z = Z_ref - (2 D_g) / (2 pi)`` with
    ``D_g`` the change of ``arg g`` from ``w = 0+`` to ``w = inf``, plus ``k pi / (2 pi)`` where ``g ~ c s^k``
    at the origin (``k`` the reference's integrators minus the new ones: the indentation around
    ``s = 0``). What the grid cannot see:

    - below ``omega[0]``, where both loops are large (``sigma_min > 1`` at the grid's start,
      checked), ``g -> det(C) / det(C_ref)``: the plant's unresolved dynamics there (suspension
      modes at or below the grid's start, which make :func:`nyquist_unstable_poles` unreliable)
      cancel, and the controllers' ratio is known at every frequency (``controller_ratio_below``,
      evaluated over ``decades_below`` decades under the grid, where it must follow ``c (j w)^k``
      with ``c`` real and ``k`` whole);
    - above ``omega[-1]`` both loops are small (checked) and ``g -> 1``.

    Parameters
    ----------
    L, L_ref : array_like of complex, shape (n, n, n_freq)
        The open loops ``P C`` and ``P C_ref`` on the grid.
    omega : array_like, shape (n_freq,)
        rad/s, strictly increasing, positive.
    controller_ratio_below : callable(omega) -> complex ndarray
        ``det C(j w) / det C_ref(j w)`` at any frequencies below the grid.
    reference_unstable_poles : int
        ``Z_ref``: closed-loop RHP poles with the reference (0 for controllers that run).
    decades_below : float
        How far below the grid the controllers' ratio is followed.

    Returns
    -------
    NyquistCount
        ``origin_poles`` is 0 (the integrators cancel in ``g``).
    """
    L = np.asarray(L, dtype=complex)
    L_ref = np.asarray(L_ref, dtype=complex)
    w = np.asarray(omega, dtype=float)
    if L.shape != L_ref.shape or L.ndim != 3 or L.shape[0] != L.shape[1] or L.shape[2] != w.size:
        raise DimensionError(f"relative_unstable_poles: L and L_ref must both be (n, n, n_freq={w.size}); got "
                             f"{L.shape} and {L_ref.shape}")
    if w.size < 3 or np.any(np.diff(w) <= 0) or np.any(w <= 0):
        raise GridError("relative_unstable_poles: omega must be positive, strictly increasing, >= 3 points")
    n = L.shape[0]
    eye = np.eye(n)[None]
    Lk, Rk = np.moveaxis(L, -1, 0), np.moveaxis(L_ref, -1, 0)
    g = np.linalg.det(eye + Lk) / np.linalg.det(eye + Rk)
    notes = []
    if not np.all(np.isfinite(g)) or np.any(g == 0):
        return NyquistCount(int(reference_unstable_poles) + 1, math.nan, 0, False,
                            ("det(I + L) or det(I + L_ref) is 0 on the grid: a closed-loop pole on the imaginary axis",))
    ph = np.unwrap(np.angle(g))
    if np.max(np.abs(np.diff(ph))) > math.pi / 2:
        notes.append("arg g turns by more than 90 deg between two grid points: the grid is too coarse for the count")
    for name, M in (("L", Lk), ("L_ref", Rk)):
        s0 = float(np.linalg.svd(M[0], compute_uv=False).min())
        if not s0 > 1.0:
            notes.append(f"{name}'s smallest singular value at the grid's start is {s0:.3g}, not above 1: the plant "
                         "does not cancel below the grid")
        e1 = float(np.max(np.abs(np.linalg.eigvals(M[-1]))))
        if e1 >= 1.0:
            notes.append(f"{name} has an eigenvalue of modulus {e1:.3g} at the grid's end: unknown above the grid")
    wb = w[0] * np.logspace(-float(decades_below), 0.0, 400)
    rb = np.asarray(controller_ratio_below(wb), dtype=complex)
    phb = np.unwrap(np.angle(rb))
    # join the controllers' ratio to g at the grid's start (both loops large there: g ~ ratio)
    join = ph[0] - phb[-1]
    join_off = join - TWO_PI * round(join / TWO_PI)
    if abs(join_off) > math.radians(30.0):
        notes.append(f"g and det C / det C_ref differ by {math.degrees(join_off):+.0f} deg at the grid's start: the "
                     "loops are not large enough there for the plant to cancel")
    # g ~ c s^k at 0+ (k: the reference's integrators minus the new ones, c real): the indentation
    # around s = 0 turns arg g by k pi / 2 on each half of the contour
    slope = float((np.log(np.abs(rb[40])) - np.log(np.abs(rb[0]))) / (np.log(wb[40]) - np.log(wb[0])))
    k_origin = int(round(slope))
    if abs(slope - k_origin) > 0.1:
        notes.append(f"det C / det C_ref goes like w^{slope:.2f} {decades_below:g} decades below the grid: not a whole "
                     "number of integrators")
    a0 = phb[0] - k_origin * math.pi / 2
    low_off = a0 - math.pi * round(a0 / math.pi)
    if abs(low_off) > math.radians(10.0):
        notes.append(f"det C / det C_ref is {math.degrees(low_off):+.0f} deg off a real c (j w)^{k_origin} "
                     f"{decades_below:g} decades below the grid")
    # arg g from 0+ (the controllers' real ratio) to the grid's start, the join, along the grid,
    # then back to 0 the short way above it (both loops small there: g -> 1)
    D = (phb[-1] - phb[0]) + join_off + (ph[-1] - ph[0]) - float(np.angle(g[-1]))
    raw = int(reference_unstable_poles) - (2.0 * D + k_origin * math.pi) / TWO_PI
    z = int(round(raw))
    if abs(raw - z) > 0.25:
        notes.append(f"the relative count {raw:.2f} is not close to a whole number")
    elif z < 0:
        notes.append(f"the relative count is {z}: fewer than zero unstable poles; the reference count is wrong")
    return NyquistCount(max(z, 0), float(raw), 0, not notes, tuple(notes))


def stability_against_reference(P, C, C_ref) -> NyquistCount | None:
    """The n x n loop's count with the diagonal controllers ``C`` against ``C_ref`` (stable: the
    controllers the measured data were taken with), by :func:`relative_unstable_poles`; None where
    ``C_ref`` has no response below the grid (a measured controller FRD).

    Parameters
    ----------
    P : casapeak.frd.FRD
        The plant on the grid (with the loop delay).
    C, C_ref : casapeak.controllers.ControllerSet
        Diagonal controllers with ``frequency_responses(omega)`` at any frequency.
    """
    if not (hasattr(C, "frequency_responses") and hasattr(C_ref, "frequency_responses")):
        return None
    w = P.omega
    c, r = C.frequency_responses(w), C_ref.frequency_responses(w)
    L, L_ref = P.response * c[None, :, :], P.response * r[None, :, :]

    def ratio(om):
        return np.prod(C.frequency_responses(om), axis=0) / np.prod(C_ref.frequency_responses(om), axis=0)

    return relative_unstable_poles(L, L_ref, w, ratio, 0)


@dataclass
class PreconditionReport:
    """The pre-condition's numbers, per axis and for the n x n loop.

    Attributes
    ----------
    axes : dict axis -> dict
        ``crossover_hz``, ``phase_margin_deg`` (smallest over the gain crossovers),
        ``gain_margin_db`` (least at phase crossovers above the crossover),
        ``circle_clearance`` (``min |L + sigma| - r_m``) and ``circle_clearance_hz`` (where),
        ``gershgorin_clearance`` (``min |1 + L| - lambda |L|`` over the band) and
        ``gershgorin_hz``, ``passed``, ``problems``.
    closed_loop_stable : bool
    stability_source : str
        ``"state space"`` (given by the caller) or ``"generalized Nyquist"``.
    nyquist : NyquistCount or None
    gm_db, pm_deg, sigma, r_m : float
        The circle (paper eqs. 2-3).
    band_factors : tuple of float
    problems : list of str
    """

    axes: dict
    closed_loop_stable: bool
    stability_source: str
    nyquist: NyquistCount | None
    gm_db: float
    pm_deg: float
    sigma: float
    r_m: float
    band_factors: tuple
    problems: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict:
        return {"axes": self.axes, "closed_loop_stable": self.closed_loop_stable,
                "stability_source": self.stability_source,
                "nyquist": None if self.nyquist is None else {
                    "unstable_poles": self.nyquist.unstable_poles, "raw_count": self.nyquist.raw_count,
                    "origin_poles": self.nyquist.origin_poles, "reliable": self.nyquist.reliable,
                    "notes": list(self.nyquist.notes)},
                "gm_db": self.gm_db, "pm_deg": self.pm_deg, "sigma": self.sigma, "r_m": self.r_m,
                "band_factors": list(self.band_factors), "passed": self.passed, "problems": list(self.problems)}


def _controller_diagonal(C, P) -> np.ndarray:
    """Diagonal controller responses (n, n_freq) from a ControllerSet or a diagonal FRD on P's grid."""
    n = P.shape[0]
    if hasattr(C, "axis_order") and hasattr(C, "frequency_responses"):
        c = C.frequency_responses(P.omega)
    elif hasattr(C, "response") and hasattr(C, "omega"):
        if C.shape != (n, n):
            raise DimensionError(f"check_unfiltered_loops: C must be {n}x{n} like the plant; got {C.shape}")
        if C.omega.shape != P.omega.shape or not np.allclose(C.omega, P.omega, rtol=1e-12, atol=0):
            raise GridError("check_unfiltered_loops: P and C must be on the same frequency grid")
        off = C.response.copy()
        off[np.arange(n), np.arange(n), :] = 0
        if np.any(off != 0):
            raise DimensionError("check_unfiltered_loops: C must be diagonal (decentralised controllers, "
                                 "C = diag(C_i))")
        c = np.diagonal(C.response, axis1=0, axis2=1).T
    else:
        raise DimensionError(f"check_unfiltered_loops: C must be an FRD or a ControllerSet; got {type(C).__name__}")
    if c.shape != (n, P.n_freq):
        raise DimensionError(f"check_unfiltered_loops: controllers give {c.shape}; the plant needs ({n}, {P.n_freq})")
    return c


def _advice(name, m, clear, f, fc, gm_up, gm_db, pm_deg, L) -> str:
    """What to change, from where the loop enters the circle."""
    k = int(np.argmin(clear))
    fk = f[k]
    if fk > 2.0 * fc:
        # a local peak of |L| beyond the band: a resonance, cut it out
        lo, hi = max(k - 3, 0), min(k + 4, L.size)
        if np.abs(L[k]) >= np.max(np.abs(L[lo:hi])) * 0.999 or gm_up < gm_db:
            return f"add a notch at {fk:.4g} Hz (the loop gain peaks there) or lower the crossover"
        return f"lower the crossover ({fc:.4g} Hz) or roll off more above it"
    if m.phase_margin_deg < pm_deg + 10.0:
        return f"more phase lead at the crossover {fc:.4g} Hz (PM {m.phase_margin_deg:.1f} deg) or a lower crossover"
    return f"lower the crossover ({fc:.4g} Hz) to raise the gain margin"


def _axis_precondition(name: str, L: np.ndarray, omega: np.ndarray, lam: np.ndarray, sigma: float, r_m: float,
                       gm_db: float, pm_deg: float, band: tuple[float, float]) -> dict:
    """One axis's loop ``L = P_ii C_i`` against the circle (20) and its Gershgorin band (21) with
    ``F = 1``: its margins, clearances and ``problems`` (each naming frequency, margins and what to
    change; none when it passes)."""
    a, b = band
    f = omega / TWO_PI
    m = loop_margins(L, omega)
    fc = m.crossover_hz
    above = m.phase_crossovers_hz > (fc if math.isfinite(fc) else 0.0)
    gm_up = float(np.min(m.gain_margins_db[above])) if np.any(above) else math.inf
    clear = np.abs(L + sigma) - r_m
    k = int(np.argmin(clear))
    row = {"crossover_hz": float(fc), "phase_margin_deg": float(m.phase_margin_deg), "gain_margin_db": gm_up,
           "circle_clearance": float(clear[k]), "circle_clearance_hz": float(f[k]),
           "gershgorin_clearance": math.nan, "gershgorin_hz": math.nan}
    problems = []
    if not math.isfinite(fc):
        problems.append(f"axis {name!r}: the loop P_ii C_i never crosses 0 dB on the grid "
                        f"[{f[0]:.4g}, {f[-1]:.4g}] Hz; check the controller's gain and the plant's units")
    else:
        found = f"GM {gm_up:.2f} dB, PM {m.phase_margin_deg:.1f} deg at crossover {fc:.4g} Hz"
        if clear[k] < 0:
            problems.append(
                f"axis {name!r}: the unfiltered loop enters the {gm_db:g} dB / {pm_deg:g} deg margin circle "
                f"(eq. 20, F = 1) at {f[k]:.4g} Hz (clearance {clear[k]:.3f}); {found}; "
                + _advice(name, m, clear, f, fc, gm_up, gm_db, pm_deg, L))
        in_band = (f >= a * fc) & (f < b * fc)
        if np.any(in_band):
            g = np.abs(1.0 + L[in_band]) - lam[in_band] * np.abs(L[in_band])
            j = int(np.argmin(g))
            row["gershgorin_clearance"] = float(g[j])
            row["gershgorin_hz"] = float(f[in_band][j])
            if g[j] < 0:
                problems.append(
                    f"axis {name!r}: the Gershgorin band (eq. 21, F = 1) covers -1 at {f[in_band][j]:.4g} Hz "
                    f"(|1 + L| - lambda |L| = {g[j]:.3f}, interaction index lambda {lam[in_band][j]:.3g}); {found}; "
                    "lower the crossover or more phase margin there, or decouple the axes")
        else:
            problems.append(f"axis {name!r}: no grid point in the Gershgorin band [{a * fc:.4g}, "
                            f"{b * fc:.4g}) Hz; extend the grid")
    row["passed"] = not problems
    row["problems"] = problems
    return row


def _closed_loop_stability(P, c: np.ndarray, closed_loop_stable: bool | None, open_loop_unstable_poles: int,
                           problems: list[str]):
    """``(stable, source, nyquist)`` of the n x n closed loop without filters: as given (from the
    state space), else counted on the FRD by :func:`nyquist_unstable_poles`; what is wrong is appended
    to ``problems`` (an unreliable count is a problem too)."""
    n = P.shape[0]
    if closed_loop_stable is not None:
        stable = bool(closed_loop_stable)
        if not stable:
            problems.append(f"the {n}x{n} closed loop (state space) is unstable; lower the crossovers or "
                            "add phase lead, check the plant's sign and units")
        return stable, "state space", None
    Lmat = np.einsum("ijk,jk->ijk", P.response, c)
    nyq = nyquist_unstable_poles(Lmat, P.omega, open_loop_unstable_poles)
    stable = nyq.unstable_poles == 0
    if not nyq.reliable:
        problems.append("the closed-loop stability cannot be told from the FRD (generalized Nyquist): "
                        + "; ".join(nyq.notes) + "; give closed_loop_stable from the state-space closed loop")
        stable = False
    elif not stable:
        problems.append(f"the {n}x{n} closed loop is unstable: the generalized Nyquist count of "
                        f"det(I + P C) gives {nyq.unstable_poles} right-half-plane pole(s) "
                        f"({open_loop_unstable_poles} open-loop); lower the crossovers or add phase lead")
    return stable, "generalized Nyquist", nyq


def check_unfiltered_loops(P, C, *, gm_db: float, pm_deg: float, band_factors=(0.5, 2.0),
                           closed_loop_stable: bool | None = None, open_loop_unstable_poles: int = 0
                           ) -> PreconditionReport:
    """The paper's pre-condition on the loops without peak filter (``F = 1``).

    Parameters
    ----------
    P : casapeak.frd.FRD, n x n
        Plant with the loop delay, on the design grid; axis ``i`` pairs input ``i`` with output ``i``.
    C : casapeak.frd.FRD (n x n, diagonal) or ControllerSet
        The fixed controllers on the same grid.
    gm_db, pm_deg : float
        The design's margins (circle of eqs. 2-3), dB and deg.
    band_factors : (float, float)
        The Gershgorin band ``[a f_c, b f_c)`` of each axis (paper: 0.5, 2).
    closed_loop_stable : bool, optional
        Stability of the n x n closed loop from its state-space model (e.g.
        ``casapeak.loop.closed_loop(...).is_stable``); when None it is counted on the FRD by
        :func:`nyquist_unstable_poles` (read its limits).
    open_loop_unstable_poles : int
        Right-half-plane poles of ``P C`` (for the Nyquist count).

    Returns
    -------
    PreconditionReport
        When every check passes.

    Raises
    ------
    PreconditionError
        Naming every failing axis: frequency, GM/PM found, circle clearance, what to change;
        ``.report`` holds the numbers.
    """
    sigma, r_m = circle(gm_db, pm_deg)
    try:
        a, b = (float(v) for v in band_factors)
    except (TypeError, ValueError):
        raise SpecificationError(f"band_factors must be two numbers (a, b); got {band_factors!r}") from None
    if not (0 < a < b and math.isfinite(b)):
        raise SpecificationError(f"band_factors must satisfy 0 < a < b; got {band_factors!r}")
    if not (isinstance(open_loop_unstable_poles, int) and open_loop_unstable_poles >= 0):
        raise SpecificationError(f"open_loop_unstable_poles must be an integer >= 0; got {open_loop_unstable_poles!r}")
    n_out, n_in = P.shape
    if n_out != n_in:
        raise DimensionError(f"check_unfiltered_loops: P must be square; got {n_out}x{n_in}")
    c = _controller_diagonal(C, P)
    f = P.omega / TWO_PI
    lam = interaction_index(P)
    diag = np.diagonal(P.response, axis1=0, axis2=1).T
    axes, problems = {}, []
    for i, name in enumerate(P.outputs):
        row = _axis_precondition(name, diag[i] * c[i], P.omega, lam, sigma, r_m, gm_db, pm_deg, (a, b))
        axes[name] = row
        problems.extend(row["problems"])
    stable, source, nyq = _closed_loop_stability(P, c, closed_loop_stable, open_loop_unstable_poles, problems)
    report = PreconditionReport(axes, bool(stable), source, nyq, float(gm_db), float(pm_deg), sigma, r_m,
                                (a, b), problems)
    if problems:
        failing = [n for n, r in axes.items() if not r["passed"]]
        head = (f"the fixed controllers miss the pre-condition (paper eqs. 20-21 with F = 1 and closed-loop "
                f"stability) before any design" + (f"; failing axes {failing}" if failing else ""))
        raise PreconditionError(head, problems, report)
    return report
