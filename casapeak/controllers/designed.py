"""Fixed controllers tuned from the plant's FRD under the paper's MIMO conditions (preset "designed").

Per axis ``i`` the structure is chosen from the diagonal element ``P_ii`` (loop delay included)::

    PID (tamed D: a first-order lead in series with a PI) -> low-pass -> notch(es)

- the plant's *type* (the slope of the trend of ``|P_ii|`` over the grid's lowest decade, in
  multiples of -20 dB/decade) and its *steepest roll-off* (the trend's largest slope anywhere)
  choose the structure: a plant whose trend never falls faster than -30 dB/decade (a current loop
  ``1/(L s + R)``, a first-order lag) gets a PI (``kd = 0``); any other (a mass ``1/(m s^2)``, a
  plant on springs above its suspension, a drivetrain) gets the PID with its tamed derivative;
- lightly damped resonances of ``P_ii`` (:func:`casapeak.controllers.auto.find_resonances`) above
  the start crossover get a notch with the resonance's own depth;
- the gains ``kp, ki, kd`` and (for IPOPT) the corners of the derivative filter and of the
  second-order low-pass are the variables of ONE symbolic CasADi problem.

The problem of one axis, at every frequency ``w_k`` of the tuning grid (the design grid, extended
to the sampled loop's Nyquist frequency where the plant has a state space), with
``L = P_ii C_i`` carried as real and imaginary parts (no complex numbers reach the solvers):

- (20) ``|L + sigma| >= r_m`` for the paper's margin circle (eqs. 2-3), and again for a *reserve*
  circle (``reserve_gm_db`` / ``reserve_pm_deg``, larger margins) that leaves room for the peak
  filters designed afterwards on these controllers, and for a circle on the real axis from
  ``-1/g`` to ``-10^(lower_gm_db/20)`` (the gain-reduction margin of the conditionally stable
  loop that integral action on a mass makes);
- (21) ``|1 + L| >= lambda |L|`` in the Gershgorin band ``[f_c / 2, 2 f_c)`` around the loop's
  crossover (eqs. 9-11, ``lambda`` the interaction index of the n x n plant); the band follows the
  crossover in an outer loop (solve, re-read ``f_c``, solve again while it moves);
- realisability: every corner at most ``fs / min_samples_per_period``
  (:meth:`casapeak.controllers.Block.check_sample_rate` then holds), gains >= 0.

Each row is written as a logarithm (``log |L + sigma| - log r_m >= 0``), which keeps rows at
``|L| ~ 1e3`` and at ``|L| ~ 1e-3`` on one scale. Objective (``objective``): ``"integral"``,
the integral gain ``ki`` (low-frequency disturbance rejection; Hast, Astrom, Bernhardsson and Boyd
2013 maximise it under the same kind of circle conditions), or ``"crossover"``, the loop gain at
the start's crossover projected on its direction, ``Re(conj(L0) L) / |L0|`` (raises ``|L|`` near
``f_c`` and with it the crossover), or ``"window"``, the scanned axis's window error predicted
from a scan with the integral-gain answer (:mod:`casapeak.controllers.designed_window`): IPOPT
minimises the predicted peak-to-peak itself (smooth through its epigraph), the CCCP a majoriser of
the window's error energy, and the predicted peak-to-peak is the choice criterion among all answers
and the start point; IPOPT runs from the record's own controllers (the integral-gain answer) too,
and they are a candidate themselves.

With the window objective and ``controllers.designed_window_lines = "joint"`` the problem also
carries the peak filters (paper eq. 1) at the lines the design stage's filters will take: their
``rho`` are variables (``w0`` at the line, ``eta`` at the paper's eta_max), the window is predicted
with them in the loop, and (20) with the paper's circle and (21) hold for ``L F`` as well as for
``L`` (:func:`solve_ipopt`); the answer's filters are reported with the rows, the axis's own and
the n x n loop's stability with them (``joint_filters``), and the verification scans them on the
FMU beside the design stage's.

Solved by IPOPT with the corners free (nonlinear) and with them fixed (the gains only, a linear
parametrisation), the latter also by the convex-concave procedure of
:mod:`casapeak.controllers.designed_cccp`; the two fixed-corner answers are compared (the
cross-check). The rows on a grid cannot see an encirclement of -1 (a crossover pushed above a
non-collocated mode meets every row and is unstable), so each answer's own loop is checked by the
generalized Nyquist count (:func:`casapeak.precondition.nyquist_unstable_poles`) and the best
stable answer per axis is taken; then the n x n closed loop is checked
(:func:`casapeak.loop.closed_loop` on the state space, or the Nyquist count on the FRD) and, while
it is unstable, every axis falls back to its next-best answer, down to its start point (stable by
construction).
The start point is, among the classical rule's points (log-spaced crossovers from twice the
grid's start; integral zero at ``f_c / 8`` to ``f_c / 16``, derivative zero at ``f_c / beta`` and
its filter pole at ``beta f_c`` for ``beta`` in 3-6, low-pass at ``8 f_c``, ``|L(j w_c)| = 1``) that
meet every row and whose own loop is stable, the one with the best objective: it is feasible, so
the convex-concave procedure starts inside its inner approximation.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from casapeak.controllers.auto import find_resonances
from casapeak.controllers.axis import AxisController, ControllerSet
from casapeak.controllers.blocks import MIN_SAMPLES_PER_PERIOD, PID, LowPass, Notch, PeakFilter
from casapeak.exceptions import ConfigError, DimensionError, InfeasibleError, SpecificationError
from casapeak.margins import circle, interaction_index, loop_margins

__all__ = ["DesignedSettings", "AxisStructure", "AxisProblem", "DesignedResult", "design_controllers",
           "choose_structure", "loop_rows"]

logger = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
#: What a (21) row outside the Gershgorin band is lifted by in the compiled problem (it then
#: never binds: the rows are logarithms of ratios of order 1).
OFF_BAND = 1e3
OBJECTIVES = ("integral", "crossover", "window")
#: The nominal peak filter the window objective tunes with (``designed_window_lines = "filtered"``):
#: paper eq. (1) at each line, eta at the paper's eta_max (bounds (23)); rho 0.3, about the width the
#: design stage's CCCP gives on the plant on springs (0.395-0.471). Measured there on the FMU (x_load,
#: filtered error, the window of studies/whole_loop.py, before the window objective also started from
#: the record's controllers): rho 0.1 -> 0.339 um, 0.3 -> 0.380 um, 1.0 -> 0.380 um; with "joint" it
#: is the start of the filters' rho, which the tuning moves.
NOMINAL_FILTER_RHO = 0.3
NOMINAL_FILTER_ETA = 1e-9
#: The joint design's bounds on each peak filter's rho (``designed_window_lines = "joint"``): below
#: 0.01 a filter at 5 Hz needs more than 3 s (1 / (rho w0)) to build up, longer than the windows of
#: the shipped studies; 1 is the bound (23) of the design stage.
JOINT_RHO_BOUNDS = (0.01, 1.0)


@dataclass(frozen=True)
class DesignedSettings:
    """What :func:`design_controllers` aims for, validated on construction.

    Attributes
    ----------
    objective : {"integral", "crossover", "window"}
        Maximised: the integral gain ``ki``, or the loop gain at the start's crossover, or (minimised)
        the scanned axis's predicted window error (:mod:`casapeak.controllers.designed_window`; the
        axes without a reference record then take ``"integral"``) (module docstring).
    circle_gm_db, circle_pm_deg : float
        The paper's margin circle (eqs. 2-3), dB and deg.
    reserve_gm_db, reserve_pm_deg : float
        A second, larger circle the unfiltered loop also clears (room for the peak filters), dB and deg.
    lower_gm_db : float
        A third circle, on the real axis from ``-1/g`` of the paper's circle to ``-10^(lower_gm_db/20)``:
        the gain-reduction margin of a conditionally stable loop (integral action on a mass
        crosses -180 deg below the crossover), dB; 0 leaves it out.
    band_factors : (float, float)
        The Gershgorin band ``[lo f_c, hi f_c)`` of eq. (21).
    row_clearance : float
        Each row holds with this much room in its logarithm (``1e-3``: 0.1 % in ``|.|``), so
        that it holds between grid points too.
    sample_rate_hz : float
        The loop's sample rate, Hz.
    min_samples_per_period : float
        Every corner at most ``sample_rate_hz / min_samples_per_period``.
    lowpass_damping : float
        ``zeta`` of the second-order low-pass.
    notch_zeta_pole, notch_zeta_zero_min : float
        Width of a notch, and the least damping of its zeros.
    max_notches : int
        Per axis.
    resonance_prominence_db, resonance_damping_max : float
        A lightly damped resonance (:func:`casapeak.controllers.auto.find_resonances`).
    free_corners : bool
        IPOPT also moves the derivative filter's and the low-pass's corners.
    crossover_candidates : int
        Log-spaced candidates for the start point.
    band_iterations : int
        Outer solves while the Gershgorin band follows the crossover.
    max_backoffs : int
        Halvings of the step toward the solver's answer when the n x n loop is unstable.
    gain_ratio_max : float
        Each gain at most this multiple of its start value (keeps the linear steps bounded).
    """

    # One field per requirement (documented above).
    objective: str = "integral"
    circle_gm_db: float = 4.0
    circle_pm_deg: float = 20.0
    reserve_gm_db: float = 9.0
    reserve_pm_deg: float = 40.0
    lower_gm_db: float = 10.0
    band_factors: tuple = (0.5, 2.0)
    row_clearance: float = 1e-3
    sample_rate_hz: float = 10_000.0
    min_samples_per_period: float = MIN_SAMPLES_PER_PERIOD
    lowpass_damping: float = 0.7
    notch_zeta_pole: float = 0.25
    notch_zeta_zero_min: float = 0.01
    max_notches: int = 4
    resonance_prominence_db: float = 3.0
    resonance_damping_max: float = 0.1
    free_corners: bool = True
    crossover_candidates: int = 40
    band_iterations: int = 3
    max_backoffs: int = 12
    gain_ratio_max: float = 1e3

    def __post_init__(self):
        problems = []
        if self.objective not in OBJECTIVES:
            problems.append(f"objective must be one of {list(OBJECTIVES)}; got {self.objective!r}")
        for name in ("sample_rate_hz", "min_samples_per_period", "lowpass_damping", "notch_zeta_pole",
                     "gain_ratio_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                problems.append(f"{name} must be a finite number > 0; got {v!r}")
        if not (0 <= self.row_clearance < 0.5):
            problems.append(f"row_clearance must be in [0, 0.5); got {self.row_clearance!r}")
        lo, hi = self.band_factors
        if not (0 < lo < 1 < hi):
            problems.append(f"band_factors must be (lo, hi) with 0 < lo < 1 < hi; got {self.band_factors!r}")
        for gm, pm in ((self.circle_gm_db, self.circle_pm_deg), (self.reserve_gm_db, self.reserve_pm_deg)):
            try:
                circle(gm, pm)
            except SpecificationError as err:
                problems.append(str(err))
        if problems:
            raise SpecificationError("DesignedSettings: " + "; ".join(problems))

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def max_corner_hz(self) -> float:
        """The highest corner a block may have at the sample rate, Hz (0.1 % inside the limit of
        :meth:`casapeak.controllers.Block.check_sample_rate`, so a corner on its bound passes)."""
        return 0.999 * self.sample_rate_hz / self.min_samples_per_period


# --- the structure ------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxisStructure:
    """The fixed structure of one axis, chosen from its plant (:func:`choose_structure`).

    Attributes
    ----------
    kind : {"PI", "PID"}
    plant_type : int
        Slope of the trend of ``|P_ii|`` over the grid's lowest decade, in -20 dB/decade (0: a
        current loop or a plant on springs, 2: a mass).
    steepest_rolloff : float
        Largest slope of the trend anywhere on the grid, in -20 dB/decade.
    resonances_hz : tuple of float
        The lightly damped resonances found.
    """

    kind: str
    plant_type: int
    steepest_rolloff: float
    resonances_hz: tuple


def _trend_slopes(h, omega):
    """Slope of the running-median trend of ``log |h|`` against ``log w`` (in -20 dB/decade units)."""
    from scipy.ndimage import median_filter

    x = np.log(omega)
    y = np.log(np.abs(h))
    step = float(np.median(np.diff(x)))
    win = max(5, int(round(math.log(2.0) / step)) | 1)
    trend = median_filter(y, size=win, mode="nearest")
    # slopes over a factor 2 in frequency, so a notch-like dip does not read as a roll-off
    k = max(1, int(round(math.log(2.0) / step)))
    return -(trend[k:] - trend[:-k]) / (x[k:] - x[:-k]), x


def choose_structure(h, omega, settings: DesignedSettings | None = None) -> AxisStructure:
    """The structure of one axis from its plant response (module docstring).

    Parameters
    ----------
    h : array_like of complex, shape (n_freq,)
        ``P_ii(j w)`` with the loop delay.
    omega : array_like, shape (n_freq,)
        rad/s, strictly increasing.
    settings : DesignedSettings, optional
        Its resonance detection settings.
    """
    s = DesignedSettings() if settings is None else settings
    h = np.asarray(h, dtype=complex)
    w = np.asarray(omega, dtype=float)
    slopes, x = _trend_slopes(h, w)
    low = x[: slopes.size] <= x[0] + math.log(10.0)
    plant_type = int(np.clip(round(float(np.median(slopes[low]))), 0, 2))
    steepest = float(np.max(slopes))
    res = find_resonances(h, w, s.resonance_prominence_db, s.resonance_damping_max)
    kind = "PI" if steepest < 1.5 else "PID"
    return AxisStructure(kind, plant_type, steepest, tuple(r.freq_hz for r in res))


# --- the rows -----------------------------------------------------------------------------------
def loop_rows(Lr, Li, sigma_rm: list[tuple[float, float]], lam, band, log):
    """The rows of one axis, each ``>= 0`` where it holds: (20) per circle at every frequency, then
    (21) in the band. Works on numpy arrays and on CasADi expressions alike (``log`` is the
    module's ``log``: ``np.log`` or ``casadi.log``).

    Parameters
    ----------
    Lr, Li : array or CasADi expression, shape (n_freq,)
        Real and imaginary part of ``L = P_ii C_i``.
    sigma_rm : list of (float, float)
        ``(sigma, r_m)`` of each circle (eqs. 2-3).
    lam : ndarray, shape (n_freq,)
        The interaction index (eq. 10).
    band : ndarray of bool, shape (n_freq,)
        The Gershgorin band.
    log : callable
        Elementwise logarithm.

    Returns
    -------
    list of expressions
        ``0.5 log((Lr + sigma)^2 + Li^2) - log r_m`` per circle, then
        ``0.5 log((1 + Lr)^2 + Li^2) - 0.5 log(Lr^2 + Li^2) - log lambda`` at the band's points.
    """
    numeric = isinstance(Lr, np.ndarray)
    if numeric:
        const = np.asarray
    else:
        import casadi as ca

        const = ca.DM
    rows = []
    for sigma, r_m in sigma_rm:
        rows.append(0.5 * log((Lr + sigma) ** 2 + Li ** 2) - math.log(r_m))
    idx = np.nonzero(band)[0]
    if idx.size:
        lr = Lr[idx] if numeric else Lr[idx.tolist()]
        li = Li[idx] if numeric else Li[idx.tolist()]
        lam_b = np.maximum(np.asarray(lam, dtype=float)[idx], 1e-12)
        rows.append(0.5 * log((1 + lr) ** 2 + li ** 2) - 0.5 * log(lr ** 2 + li ** 2) - const(np.log(lam_b)))
    return rows


@dataclass
class AxisProblem:
    """One axis's data: the fixed part of its loop and the parametrised blocks.

    ``L(j w) = G(j w) PID(j w; kp, ki, kd, w_d) LP(j w; w_lp)``, ``G = P_ii prod(notches)``.

    Attributes
    ----------
    name : str
    omega : ndarray
        The tuning grid, rad/s.
    G : ndarray of complex
        ``P_ii`` times the notches on the grid.
    lam : ndarray
        The interaction index on the grid.
    structure : AxisStructure
    notches : list of Notch
    settings : DesignedSettings
    window : casapeak.controllers.designed_window.WindowTarget, optional
        The reference record of the window objective (None: the settings' objective).
    """

    name: str
    omega: np.ndarray
    G: np.ndarray
    lam: np.ndarray
    structure: AxisStructure
    notches: list
    settings: DesignedSettings
    window: object = None

    @property
    def loop_filters(self) -> tuple:
        """The window objective's nominal peak filters: in the loop of its prediction while tuning
        (objective and choice criterion), not part of the controller; the rows hold for the loop
        without them as the design stage's pre-condition asks, and with :attr:`joint` for the loop
        with them too (:attr:`casapeak.controllers.designed_window.WindowTarget.loop_filters`)."""
        return tuple(getattr(self.window, "loop_filters", ()) or ())

    @property
    def joint(self) -> bool:
        """The peak filters' ``rho`` are variables of this problem (``designed_window_lines = "joint"``,
        :attr:`casapeak.controllers.designed_window.WindowTarget.joint`)."""
        return bool(getattr(self.window, "joint", False))

    def point_filters(self, point) -> tuple:
        """The peak filters in the loop at a candidate: its own (an answer of the joint problem) or
        the nominal :attr:`loop_filters`.

        Parameters
        ----------
        point : tuple
            ``(gains, wd, wlp, f_c[, filters])``.
        """
        return tuple(point[4]) if len(point) > 4 else self.loop_filters

    def loop_controller(self, gains, wd: float, wlp: float, filters=None):
        """``C(j w)`` times the peak filters in the loop (``filters``, default :attr:`loop_filters`):
        what the loop runs while tuning, as a callable of complex ``s`` (1/s: the window's damped
        transform evaluates it right of the imaginary axis).

        Parameters
        ----------
        gains : (kp, ki, kd)
        wd, wlp : float
            Corners, rad/s.
        filters : sequence of PeakFilter, optional
        """
        ctrl = self.controller(gains, wd, wlp)
        extra = self.loop_filters if filters is None else tuple(filters)
        return AxisController(self.name, [*ctrl.blocks, *extra]).response_at

    def filtered_loop(self, point):
        """``L F`` on the grid with the point's peak filters (:meth:`point_filters`); None without.

        Parameters
        ----------
        point : tuple
            ``(gains, wd, wlp, f_c[, filters])``.
        """
        filters = self.point_filters(point)
        if not filters:
            return None
        return self.loop(*point[:3]) * np.prod([f.frequency_response(self.omega) for f in filters], axis=0)

    def filtered_rows_numeric(self, point, crossover_hz) -> np.ndarray:
        """The joint problem's rows on the loop with the point's peak filters: the paper's circle
        (20) and the Gershgorin band (21) of ``L F`` (the design stage's conditions on the filtered
        loop; the reserve circles are the room the filters spend); empty without filters.

        Parameters
        ----------
        point : tuple
            ``(gains, wd, wlp, f_c[, filters])``.
        crossover_hz : float
            The band's centre, Hz (that of ``L``, as in the compiled problem).
        """
        L = self.filtered_loop(point)
        if L is None:
            return np.zeros(0)
        return np.concatenate(loop_rows(L.real, L.imag, self.circles[:1], self.lam, self.band(crossover_hz), np.log))

    @property
    def objective_kind(self) -> str:
        """This axis's objective: ``"window"`` where it has a reference record (:attr:`window`, a
        :class:`casapeak.controllers.designed_window.WindowTarget`), else the settings' (``"integral"``
        in place of ``"window"``)."""
        if self.window is not None:
            return "window"
        return "integral" if self.settings.objective == "window" else self.settings.objective

    def window_rows(self) -> np.ndarray:
        """The grid points that carry the window objective's weight (``W_k > 1e-6 max W``; the rest, below
        a millionth of the largest, would only worsen the convex steps' conditioning)."""
        W = self.window.weight
        return np.nonzero(W > 1e-6 * float(np.max(W)))[0]

    def choice_value(self, point) -> float:
        """What ranks the candidate answers (larger is better): the objective, or with a reference
        record minus the window's predicted peak-to-peak (the choice criterion of
        :mod:`casapeak.controllers.designed_window`).

        Parameters
        ----------
        point : tuple
            ``(gains, wd, wlp, ...)``, corners in rad/s.
        """
        if self.window is not None:
            return -self.window.predicted_p2p(self.loop_controller(*point[:3], filters=self.point_filters(point)))
        return objective_value(self, point[0], point[1], point[2], point)
    @property
    def circles(self) -> list[tuple[float, float]]:
        """``(sigma, r_m)`` of the paper's circle, the reserve circle and the lower-margin circle."""
        s = self.settings
        out = [circle(s.circle_gm_db, s.circle_pm_deg), circle(s.reserve_gm_db, s.reserve_pm_deg)]
        if s.lower_gm_db > 0:
            right, left = 10.0 ** (-s.circle_gm_db / 20.0), 10.0 ** (s.lower_gm_db / 20.0)
            out.append(((left + right) / 2.0, (left - right) / 2.0))
        return out

    def band(self, crossover_hz: float) -> np.ndarray:
        """The Gershgorin band's mask on the grid, ``[lo f_c, hi f_c)``.

        Parameters
        ----------
        crossover_hz : float
            ``f_c``, Hz.
        """
        f = self.omega / TWO_PI
        lo, hi = self.settings.band_factors
        return (f >= lo * crossover_hz) & (f < hi * crossover_hz)

    # numeric responses ---------------------------------------------------------------------
    def pid_basis(self, wd: float) -> np.ndarray:
        """Complex ``(3, n_freq)``: the responses of ``kp = 1``, ``ki = 1``, ``kd = 1`` with the
        derivative filter at ``wd`` rad/s (the PID is linear in its gains).

        Parameters
        ----------
        wd : float
            The derivative filter's corner, rad/s.
        """
        w = self.omega
        return np.vstack([np.ones_like(w, dtype=complex), -1j / w, 1j * w / (1.0 + 1j * w / wd)])

    def lowpass(self, wlp: float) -> np.ndarray:
        """The second-order low-pass at ``wlp`` rad/s on the grid, complex ``(n_freq,)``.

        Parameters
        ----------
        wlp : float
            Its corner, rad/s.
        """
        w = self.omega
        z = self.settings.lowpass_damping
        return wlp * wlp / (wlp * wlp - w * w + 2j * z * wlp * w)

    def _fixed_and_basis(self, wd: float, wlp: float):
        """``G LP`` and the PID basis, kept for the last corners asked (the start-point scan and
        the solvers ask for the same corners many times)."""
        key = (float(wd), float(wlp))
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = (self.G * self.lowpass(wlp), self.pid_basis(wd))
        return cache[key]

    def loop(self, gains, wd: float, wlp: float) -> np.ndarray:
        """``L`` on the grid for the gains ``(kp, ki, kd)`` and corners (rad/s).

        Parameters
        ----------
        gains : (kp, ki, kd)
        wd, wlp : float
            The derivative filter's and the low-pass's corners, rad/s.
        """
        fixed, b = self._fixed_and_basis(wd, wlp)
        kp, ki, kd = (float(g) for g in gains)
        return fixed * (kp * b[0] + ki * b[1] + kd * b[2])

    def objective(self, gains, wd: float, wlp: float, start) -> float:
        """The objective at a point (:func:`objective_value`; the CCCP calls it through the problem).

        Parameters
        ----------
        gains : (kp, ki, kd)
        wd, wlp : float
            Corners, rad/s.
        start : tuple
            The start point ``(gains, wd, wlp, f_c)``.
        """
        return objective_value(self, gains, wd, wlp, start)

    def controller(self, gains, wd: float, wlp: float) -> AxisController:
        """The realisable :class:`AxisController` (blocks checked at the sample rate).

        Parameters
        ----------
        gains : (kp, ki, kd)
            ``kd`` is dropped for a PI.
        wd, wlp : float
            The derivative filter's and the low-pass's corners, rad/s.
        """
        kp, ki, kd = (float(max(g, 0.0)) for g in gains)
        if self.structure.kind == "PI":
            kd = 0.0
        fd = wd / TWO_PI
        pid = PID(kp, ki, kd, fd if kd > 0 else None)
        ctrl = AxisController(self.name, [pid, LowPass(wlp / TWO_PI, 2, self.settings.lowpass_damping),
                                          *self.notches])
        ctrl.check_sample_rate(self.settings.sample_rate_hz, self.settings.min_samples_per_period)
        return ctrl

    def rows_numeric(self, gains, wd, wlp, crossover_hz) -> np.ndarray:
        """Every row (:func:`loop_rows`) at a point, concatenated; ``>= 0`` where it holds.

        Parameters
        ----------
        gains : (kp, ki, kd)
        wd, wlp : float
            Corners, rad/s.
        crossover_hz : float
            The Gershgorin band's centre, Hz.
        """
        L = self.loop(gains, wd, wlp)
        return np.concatenate(loop_rows(L.real, L.imag, self.circles, self.lam, self.band(crossover_hz), np.log))


def crossover_hz(L, omega) -> float:
    """The highest gain crossover of ``L`` on the grid, Hz (nan without one)."""
    m = loop_margins(L, omega)
    return float(m.crossover_hz)


# --- start point --------------------------------------------------------------------------------
def _rule_point(prob: AxisProblem, fc: float, beta: float = 3.0, integral_ratio: float = 8.0):
    """The classical rule's gains and corners at crossover ``fc`` (module docstring): derivative
    zero at ``fc / beta``, its filter pole at ``beta fc``, integral zero at ``fc / integral_ratio``."""
    s = prob.settings
    wc = TWO_PI * fc
    wmax = TWO_PI * s.max_corner_hz
    wlp = min(8.0 * wc, wmax)
    wd = min(beta * wc, wmax)
    if prob.structure.kind == "PID":
        kd_per_kp = beta / wc - 1.0 / (beta * wc)
        unit = np.array([1.0, wc / integral_ratio, kd_per_kp])
    else:
        unit = np.array([1.0, wc / (integral_ratio / 2.0), 0.0])
    k = np.argmin(np.abs(prob.omega - wc))
    Lu = prob.loop(unit, wd, wlp)[k]
    return unit / abs(Lu), wd, wlp


#: The rule's shapes tried for the start point: (beta, integral_ratio).
RULE_SHAPES = ((3.0, 8.0), (4.0, 10.0), (6.0, 16.0))


def start_point(prob: AxisProblem, circles=None):
    """Among the rule's points (every crossover candidate and :data:`RULE_SHAPES`) that meet every
    row, the one with the best objective: ``(gains, wd, wlp, f_c)``.

    Parameters
    ----------
    prob : AxisProblem
    circles : list of (sigma, r_m), optional
        Instead of the problem's own circles (the notch choice starts from the paper's circle only).
    """
    s = prob.settings
    f = prob.omega / TWO_PI
    hi = min(f[-1] / 3.0, s.max_corner_hz / 3.0)
    lo = f[0] * 2.0
    circles = prob.circles if circles is None else circles
    feasible, why = [], "no candidate"
    shapes = RULE_SHAPES if prob.structure.kind == "PID" else ((3.0, 8.0), (3.0, 16.0))
    for beta, ratio in shapes:
        for fc in np.geomspace(lo, hi, s.crossover_candidates):
            gains, wd, wlp = _rule_point(prob, float(fc), beta, ratio)
            L = prob.loop(gains, wd, wlp)
            fcl = crossover_hz(L, prob.omega)
            if not math.isfinite(fcl):
                continue
            r = np.concatenate(loop_rows(L.real, L.imag, circles, prob.lam, prob.band(fcl), np.log))
            if np.min(r) >= s.row_clearance:
                cand = (gains, wd, wlp, fcl)
                # (the window objective's start by its energy: ranking the ~100 candidates by the
                # predicted peak-to-peak tripled the tuning's time on fmus/twomass_fmi2.fmu and IPOPT
                # ended at the same answer)
                obj = fcl if prob.objective_kind == "crossover" else objective_value(prob, gains, wd, wlp, cand)
                feasible.append((obj, cand))
            else:
                why = f"at {fc:.4g} Hz the worst row is {np.min(r):.3g}"
    # the rows on the grid do not see an encirclement of -1 (a crossover above a non-collocated
    # mode): the best candidate whose own loop is stable by the Nyquist count
    best = None
    for _, cand in sorted(feasible, key=lambda oc: -oc[0]):
        if _siso_stable(prob, cand):
            best = cand
            break
        why = f"the loop at {cand[3]:.4g} Hz meets the rows but is unstable"
    if best is None:
        raise InfeasibleError(f"axis {prob.name!r}: no start point: the {prob.structure.kind} rule meets the circles "
                              f"and the Gershgorin band at no crossover in [{lo:.4g}, {hi:.4g}] Hz ({why}); ask "
                              "for smaller reserve margins")
    return best


#: The n x n closed loop counts as stable when its slowest pole decays faster than this, 1/s: a
#: time constant of 11 days, which no scan tells from a pole on the imaginary axis (a tamed-D
#: answer with kp = ki = 0 leaves one at -6e-13 1/s on the plant on springs).
MIN_DECAY_1_S = 1e-6

#: A PID term whose share of the controller's response at the crossover is below this is a
#: solver's rounding at the gain's bound 0 and is set to 0 (:func:`snap_gains`).
GAIN_SNAP = 1e-6


def snap_gains(prob: AxisProblem, gains, wd: float, crossover_hz: float) -> np.ndarray:
    """The gains with each term of the PID (``kp``, ``ki / s``, ``kd s / (1 + s / wd)``) whose
    magnitude at the crossover is below :data:`GAIN_SNAP` of the largest set to 0: an answer on a
    gain's bound (the window objective can drive ``ki`` and ``kp`` there) comes back from the
    interior-point solvers a rounding above it, and a ``ki`` of 3e-8 left in would realise an
    integrator with a closed-loop pole at -3e-12 1/s, which the sampled loop's check counts
    on the unit circle. Negative roundings become 0 too.

    Parameters
    ----------
    prob : AxisProblem
    gains : (kp, ki, kd)
    wd : float
        The derivative filter's corner, rad/s.
    crossover_hz : float
        Where the terms are compared, Hz (the grid's middle where there is none).
    """
    g = np.maximum(np.asarray(gains, dtype=float), 0.0)
    wc = TWO_PI * crossover_hz if math.isfinite(crossover_hz) else float(np.sqrt(prob.omega[0] * prob.omega[-1]))
    terms = np.abs(g * np.array([1.0, 1.0 / wc, wc / abs(1.0 + 1j * wc / wd)]))
    g[terms < GAIN_SNAP * np.max(terms)] = 0.0
    return g


def _siso_stable(prob: AxisProblem, point) -> bool:
    """The axis's own loop is stable by the generalized Nyquist count on the grid (True where the
    count is not reliable: the n x n check after the solve decides then)."""
    from casapeak.precondition import nyquist_unstable_poles

    # with peak filters in the window objective's loop, its prediction is that of the loop with them too
    loops = [L for L in (prob.loop(*point[:3]), prob.filtered_loop(point)) if L is not None]
    for Lk in loops:
        count = nyquist_unstable_poles(Lk[None, None, :], prob.omega)
        if count.reliable and count.unstable_poles != 0:
            return False
    return True


# --- IPOPT ---------------------------------------------------------------------------------------
def _cmul(a, b):
    """``a b`` of complex numbers carried as (real, imag) pairs (CasADi has no complex type)."""
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _cdiv(a, b):
    """``a / b`` of complex numbers carried as (real, imag) pairs."""
    den = b[0] ** 2 + b[1] ** 2
    return (a[0] * b[0] + a[1] * b[1]) / den, (a[1] * b[0] - a[0] * b[1]) / den


def _quadratic(sr, si, zeta_w0, w0):
    """``s^2 + 2 zeta w0 s + w0^2`` at ``s = sr + j si`` (``zeta_w0`` = ``zeta w0``), as (real, imag)."""
    return sr * sr - si * si + 2 * zeta_w0 * sr + w0 * w0, 2 * sr * si + 2 * zeta_w0 * si


def _pid_lowpass_parts(gains, wd, wlp, damping: float, sr, si):
    """``PID(s) LP(s)`` at ``s = sr + j si`` (1/s; ``sr = 0`` on the imaginary axis), as (real, imag):
    ``kp + ki / s + kd s / (1 + s / wd)`` times ``wlp^2 / (s^2 + 2 zeta wlp s + wlp^2)``, for
    symbolic or numeric gains and corners."""
    inv_s = _cdiv((1.0, 0.0), (sr, si))
    d = _cdiv((sr, si), (1 + sr / wd, si / wd))
    pid = (gains[0] + gains[1] * inv_s[0] + gains[2] * d[0], gains[1] * inv_s[1] + gains[2] * d[1])
    return _cmul(pid, _cdiv((wlp * wlp, 0.0), _quadratic(sr, si, damping * wlp, wlp)))


def _peak_filters_parts(filters, rhos, sr, si):
    """The product of peak filters (paper eq. 1) at ``s = sr + j si`` with symbolic ``rhos`` (their
    ``w0`` and ``eta`` fixed), as (real, imag) CasADi expressions."""
    out = (1.0, 0.0)
    for j, f in enumerate(filters):
        w0 = f.omega0_rad_s
        out = _cmul(out, _cdiv(_quadratic(sr, si, rhos[j] * w0, w0), _quadratic(sr, si, f.eta * w0, w0)))
    return out


def solve_ipopt(prob: AxisProblem, start, crossover: float, free_corners: bool):
    """One IPOPT solve; returns ``(gains, wd, wlp, objective, status, filters)``.

    With :attr:`AxisProblem.joint` the peak filters' ``rho`` (log-scaled from their nominal start,
    within :data:`JOINT_RHO_BOUNDS`) are variables too, in the window's prediction and in the rows
    of the filtered loop (:meth:`AxisProblem.filtered_rows_numeric`); ``filters`` are then the
    answer's, else the nominal :attr:`AxisProblem.loop_filters`.

    Parameters
    ----------
    prob : AxisProblem
    start : (gains, wd, wlp)
        The start point (its gains scale the variables).
    crossover : float
        The Gershgorin band's centre, Hz.
    free_corners : bool
        Move ``wd`` and ``wlp`` too (nonlinear), else only the gains.
    """
    import casadi as ca

    s = prob.settings
    g0, wd0, wlp0 = np.asarray(start[0], dtype=float), float(start[1]), float(start[2])
    scale = np.where(g0 > 0, g0, 1.0)
    pid_on = np.array([1.0, 1.0, 1.0 if prob.structure.kind == "PID" else 0.0])
    xg = ca.MX.sym("g", 3)
    gains = xg * ca.DM(scale)
    w = ca.DM(prob.omega)
    if free_corners:
        xc = ca.MX.sym("c", 2)  # log(w / w0)
        wd = wd0 * ca.exp(xc[0])
        wlp = wlp0 * ca.exp(xc[1])
        x = ca.vertcat(xg, xc)
    else:
        wd, wlp, x = wd0, wlp0, xg
    cr, ci = _pid_lowpass_parts(gains, wd, wlp, s.lowpass_damping, 0.0, w)
    Gr, Gi = ca.DM(prob.G.real), ca.DM(prob.G.imag)
    Lr, Li = Gr * cr - Gi * ci, Gr * ci + Gi * cr
    # (21) at every frequency, lifted by OFF_BAND where the band parameter is 0: one compiled
    # problem serves every band of the outer loop
    band_p = ca.MX.sym("band", prob.omega.size)
    rows = loop_rows(Lr, Li, prob.circles, prob.lam, np.ones(prob.omega.size, dtype=bool), ca.log)
    rows[-1] = rows[-1] + (1 - band_p) * OFF_BAND
    flt = prob.loop_filters if prob.joint else ()
    if flt:
        xr = ca.MX.sym("r", len(flt))  # log(rho / rho_start)
        rho0 = np.array([f.rho for f in flt])
        rhos = ca.DM(rho0) * ca.exp(xr)
        Fr, Fi = _peak_filters_parts(flt, rhos, 0.0, w)
        frows = loop_rows(Lr * Fr - Li * Fi, Lr * Fi + Li * Fr, prob.circles[:1], prob.lam,
                          np.ones(prob.omega.size, dtype=bool), ca.log)
        frows[-1] = frows[-1] + (1 - band_p) * OFF_BAND
        rows += frows
    g = ca.vertcat(*rows)
    n_rows = g.size1()
    objective = _objective_expr(prob, gains, Lr, Li, start, ca)
    if prob.window is not None:
        # the window's predicted peak-to-peak itself (smooth through its epigraph u - l, the window's
        # samples between l and u), in units of the start's (designed_window.WindowTarget.nlp_terms)
        tw = prob.window
        fixed = [*prob.notches, *(() if flt else prob.loop_filters)]
        notch_bins = np.prod([n.response_at(tw.s_bins) for n in fixed], axis=0) \
            if fixed else np.ones(tw.s_bins.size)
        terms = tw.nlp_terms(tw.plant_bins * notch_bins, prob.loop_controller(g0, wd0, wlp0))
        # the bins sit at s = sigma + j omega (the damped transform, designed_window)
        sr, si = float(tw.damping_1_s), ca.DM(terms["s"].imag)
        br, bi = _pid_lowpass_parts(gains, wd, wlp, s.lowpass_damping, sr, si)
        if flt:
            br, bi = _cmul((br, bi), _peak_filters_parts(flt, rhos, sr, si))
        Gbr, Gbi = ca.DM(terms["G"].real), ca.DM(terms["G"].imag)
        ar, ai = 1 + Gbr * br - Gbi * bi, Gbr * bi + Gbi * br
        d = ar ** 2 + ai ** 2
        Xo_r, Xo_i = ca.DM(terms["X_old"].real), ca.DM(terms["X_old"].imag)
        p2p0 = max(float(np.ptp(terms["start"])), 1e-300)
        e = (ca.DM(terms["offset"]) + ca.mtimes(ca.DM(terms["Ac"]), (Xo_r * ar + Xo_i * ai) / d)
             - ca.mtimes(ca.DM(terms["As"]), (Xo_i * ar - Xo_r * ai) / d)) / p2p0
        ul = ca.MX.sym("ul", 2)
        g = ca.vertcat(g, ul[0] - e, e - ul[1])
        objective = -(ul[0] - ul[1]) * p2p0
    lbx = [0.0, 0.0, 0.0]
    ubx = [s.gain_ratio_max, s.gain_ratio_max, s.gain_ratio_max * pid_on[2]]
    x0 = [1.0, 1.0, pid_on[2]]
    if free_corners:
        wmax = TWO_PI * s.max_corner_hz
        lbx += [math.log(0.2), math.log(0.2)]
        ubx += [math.log(wmax / wd0) if prob.structure.kind == "PID" else 0.0, math.log(wmax / wlp0)]
        ubx = [max(u, 0.0) for u in ubx]
        x0 += [0.0, 0.0]
    if flt:
        x = ca.vertcat(x, xr)
        lbx += [math.log(JOINT_RHO_BOUNDS[0] / r) for r in rho0]
        ubx += [math.log(JOINT_RHO_BOUNDS[1] / r) for r in rho0]
        x0 += [0.0] * len(flt)
    if prob.window is not None:
        e_start = terms["start"] / p2p0
        x = ca.vertcat(x, ul)
        lbx += [-ca.inf, -ca.inf]
        ubx += [ca.inf, ca.inf]
        x0 += [float(np.max(e_start)), float(np.min(e_start))]
    lbg = np.full(g.size1(), s.row_clearance)
    lbg[n_rows:] = 0.0
    key = ("ipopt", free_corners, id(start))
    cache = prob.__dict__.setdefault("_solvers", {})
    if key not in cache:
        cache[key] = ca.nlpsol("designed", "ipopt",
                               {"x": x, "p": band_p, "f": (-objective / p2p0 if prob.window is not None
                                                       else -objective / _objective_scale(prob, start)), "g": g},
                               {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                                "ipopt.max_iter": 500, "ipopt.tol": 1e-8,
                                "ipopt.mu_strategy": "adaptive"})
    solver = cache[key]
    sol = solver(x0=x0, p=prob.band(crossover).astype(float), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ca.inf)
    xv = np.asarray(sol["x"]).ravel()
    gains_v = xv[:3] * scale
    if free_corners:
        wd_v, wlp_v = wd0 * math.exp(xv[3]), wlp0 * math.exp(xv[4])
    else:
        wd_v, wlp_v = wd0, wlp0
    filters = prob.loop_filters
    if flt:
        k = 5 if free_corners else 3
        # (clipped into the bounds: IPOPT's interior point may sit a rounding outside them)
        filters = tuple(PeakFilter(f.freq_hz, float(np.clip(r * math.exp(v), *JOINT_RHO_BOUNDS)), f.eta)
                        for f, r, v in zip(flt, rho0, xv[k:k + len(flt)]))
    status = solver.stats()["return_status"]
    logger.debug("IPOPT %s: %d iterations, %.3g s", status, solver.stats()["iter_count"], solver.stats().get("t_wall_total", float("nan")))
    if prob.window is not None:  # the answer's objective as for every answer (the window energy)
        return gains_v, wd_v, wlp_v, objective_value(prob, gains_v, wd_v, wlp_v, start), status, filters
    return gains_v, wd_v, wlp_v, float(-sol["f"]) * _objective_scale(prob, start), status, filters


def _objective_scale(prob: AxisProblem, start) -> float:
    # abs: the window objective is a negative energy
    return max(abs(objective_value(prob, start[0], start[1], start[2], start)), 1e-300)


def _objective_expr(prob: AxisProblem, gains, Lr, Li, start, lib):
    kind = prob.objective_kind
    if kind == "integral":
        return gains[1]
    if kind == "window":
        # minus J = sum W_k / |1 + L_k|^2 over the weighted grid points (designed_window)
        idx = prob.window_rows()
        W = prob.window.weight[idx]
        if isinstance(Lr, np.ndarray):
            lr, li = Lr[idx], Li[idx]
        else:
            lr, li = Lr[idx.tolist()], Li[idx.tolist()]
            W = lib.DM(W)
        return -lib.sum1(W / ((1 + lr) ** 2 + li ** 2)) if not isinstance(Lr, np.ndarray) else \
            -float(np.sum(W / ((1 + lr) ** 2 + li ** 2)))
    L0 = prob.loop(*start[:3])
    k = int(np.argmin(np.abs(prob.omega - TWO_PI * start[3]))) if len(start) > 3 else int(np.argmax(np.abs(L0) < 1))
    u = np.conj(L0[k]) / abs(L0[k])
    return u.real * Lr[k] - u.imag * Li[k]


def objective_value(prob: AxisProblem, gains, wd, wlp, start) -> float:
    """The objective at a point (numeric twin of the solvers' objective).

    Parameters
    ----------
    prob : AxisProblem
    gains : (kp, ki, kd)
    wd, wlp : float
        Corners, rad/s.
    start : tuple
        The start point ``(gains, wd, wlp, f_c)`` (the crossover objective's direction).
    """
    L = prob.loop(gains, wd, wlp)
    return float(_objective_expr(prob, np.asarray(gains, dtype=float), L.real, L.imag, start, np))


# --- stability ----------------------------------------------------------------------------------
def _stable(plant_abcd, P, controllers: dict, axes, delay_s: float, reference=None):
    """(stable?, how): the n x n loop from the state space, else the Nyquist count on ``P``, else
    (a mode at the grid's start) the count relative to ``reference``, controllers known to be
    stable on the plant (:func:`casapeak.precondition.stability_against_reference`); ``None``: not known."""
    cs = ControllerSet(controllers, list(axes))
    if plant_abcd is not None:
        from casapeak.loop import closed_loop

        cl = closed_loop(plant_abcd, cs, None, delay_s)
        # (a pole a rounding left of the origin is one on it: the sampled loop's check counts it on
        # the unit circle, and the scan refuses to run)
        return bool(cl.max_real_part < -MIN_DECAY_1_S), f"state space (largest real part {cl.max_real_part:.4g} 1/s)"
    from casapeak.precondition import nyquist_unstable_poles

    L = P.response * cs.frequency_responses(P.omega)[None, :, :]
    count = nyquist_unstable_poles(L, P.omega)
    if not count.reliable and reference is not None:
        from casapeak.precondition import stability_against_reference

        rel = stability_against_reference(P, cs, reference)
        if rel is not None and rel.reliable:
            return bool(rel.unstable_poles == 0), "generalized Nyquist relative to the data's controllers"
    if not count.reliable:
        return None, "not known: the generalized Nyquist count on the FRD is not reliable (" + "; ".join(
            count.notes or ("see casapeak.precondition.nyquist_unstable_poles",)) + ")"
    return bool(count.unstable_poles == 0), "generalized Nyquist on the FRD"


# --- the result ---------------------------------------------------------------------------------
@dataclass
class DesignedResult:
    """What :func:`design_controllers` built.

    Attributes
    ----------
    controllers : ControllerSet
    axes : dict axis -> dict
        Per axis: ``structure``, ``start``, ``ipopt_free``, ``ipopt_fixed``, ``cccp`` (each
        ``gains``, ``corners_hz``, ``objective``, ``status``), ``crosscheck`` (the fixed-corner
        objectives' relative difference), ``chosen`` and ``fallbacks`` (answers passed over for the
        n x n loop's stability), ``margins``, the worst row of
        each kind, the controller's ``parameters``, ``transfer_function`` (num, den in s) and
        ``state_space`` (A, B, C, D).
    stability : dict
        ``stable`` (True, False, or None where the FRD-only count cannot tell), ``source`` and
        ``backoffs`` (fallback rounds) of the n x n loop with the chosen controllers.
    settings : DesignedSettings
    """

    controllers: ControllerSet
    axes: dict
    stability: dict
    settings: DesignedSettings = field(repr=False)


def _joint_summary(prob: AxisProblem, chosen, plant_abcd, P, ctrls: dict, axes, delay: float, reference) -> dict:
    """The joint problem's peak filters at the chosen answer, with what vouches for them: the rows on
    ``L F`` (on the tuning grid), the axis's own loop with them (Nyquist count) and the n x n loop
    with them appended to the axis's controller. ``usable`` is all three."""
    label, point = chosen
    filters = prob.point_filters(point)
    rows = prob.filtered_rows_numeric(point, point[3])
    with_f = dict(ctrls)
    with_f[prob.name] = AxisController(prob.name, [*ctrls[prob.name].blocks, *filters])
    stable, how = _stable(plant_abcd, P, with_f, axes, delay, reference)
    own = _siso_stable(prob, point)
    out = {"answer": label, "filters": [_filter_dict(f) for f in filters],
           "worst_row": float(np.min(rows)) if rows.size else None, "own_loop_stable": bool(own),
           "closed_loop_stable": stable, "closed_loop_source": how,
           "tuned": label.startswith("ipopt"),
           "predicted_window_p2p": -prob.choice_value(point)}
    out["usable"] = bool(rows.size and np.min(rows) >= 0 and own and stable is True)
    return out


def _filter_dict(f: PeakFilter) -> dict:
    return {"freq_hz": float(f.freq_hz), "rho": float(f.rho), "eta": float(f.eta)}


def _filtered_rows_hold(prob: AxisProblem, point) -> bool:
    """The joint problem's rows on ``L F`` hold at ``point`` (its band that of ``L``'s crossover)."""
    r = prob.filtered_rows_numeric(point, point[3])
    return bool(r.size == 0 or np.min(r) >= 0)


def _point_dict(gains, wd, wlp, objective, status) -> dict:
    return {"gains": {"kp": float(gains[0]), "ki": float(gains[1]), "kd": float(gains[2])},
            "corners_hz": {"derivative_filter": wd / TWO_PI, "lowpass": wlp / TWO_PI},
            "objective": float(objective), "status": status}


def _rows_summary(prob: AxisProblem, gains, wd, wlp, fc) -> dict:
    L = prob.loop(gains, wd, wlp)
    rows = loop_rows(L.real, L.imag, prob.circles, prob.lam, prob.band(fc), np.log)
    f = prob.omega / TWO_PI
    out = {}
    names = ["circle (20)", "reserve circle", "lower-margin circle"][:len(prob.circles)] + ["gershgorin (21)"]
    for name, r, fk in zip(names, rows, [f] * len(prob.circles) + [f[prob.band(fc)]]):
        if r.size:
            j = int(np.argmin(r))
            out[name] = {"worst_log_margin": float(r[j]), "at_hz": float(fk[j])}
    return out


def _export(ctrl: AxisController) -> dict:
    num, den = ctrl.coefficients()
    A, B, C, D = ctrl.state_space()
    return {"parameters": ctrl.describe(), "transfer_function": {"num": np.asarray(num).tolist(),
                                                                 "den": np.asarray(den).tolist()},
            "state_space": {"A": np.asarray(A).tolist(), "B": np.asarray(B).tolist(),
                            "C": np.asarray(C).tolist(), "D": np.asarray(D).tolist()}}


def _axis_problem(name, h, omega, lam, s: DesignedSettings, window=None) -> AxisProblem:
    structure = choose_structure(h, omega, s)
    prob = AxisProblem(name, omega, h.copy(), lam, structure, [], s)
    # notches: resonances above the start crossover (found without notches), deepest first
    fc0 = _start_or_nan(prob)[3]
    if not math.isfinite(fc0):
        raise InfeasibleError(f"axis {name!r}: the {structure.kind} rule meets the paper's circle and the Gershgorin "
                              "band at no crossover candidate")
    res = find_resonances(h, omega, s.resonance_prominence_db, s.resonance_damping_max)
    above = [r for r in res if not math.isfinite(fc0) or r.freq_hz > 1.5 * fc0]
    above = [r for r in above if r.freq_hz < s.max_corner_hz]
    above = sorted(above, key=lambda r: -r.prominence_db)[: s.max_notches]
    notches = [Notch(r.freq_hz, max(min(r.damping, 0.5 * s.notch_zeta_pole), s.notch_zeta_zero_min),
                     s.notch_zeta_pole) for r in sorted(above, key=lambda r: r.freq_hz)]
    G = h * np.prod([n.frequency_response(omega) for n in notches], axis=0) if notches else h.copy()
    return AxisProblem(name, omega, G, lam, structure, notches, s, window)


def _start_or_nan(prob):
    try:
        return start_point(prob, circles=prob.circles[:1])
    except InfeasibleError:
        return None, None, None, math.nan


def _ipopt_answer(prob: AxisProblem, start, free: bool):
    """IPOPT from ``start`` in the band's outer loop (solve, re-read the crossover, solve again while
    it moves): the candidate ``(gains, wd, wlp, f_c, filters)`` and its summary."""
    s = prob.settings
    fc = start[3]
    for _ in range(s.band_iterations):
        gains, wd, wlp, obj, status, filters = solve_ipopt(prob, start, fc, free)
        gains = snap_gains(prob, gains, wd, fc)
        fc_new = crossover_hz(prob.loop(gains, wd, wlp), prob.omega)
        moved = not math.isclose(fc_new, fc, rel_tol=0.02)
        fc = fc_new
        if not moved:
            break
    point = (gains, wd, wlp, fc, filters)
    row = {**_point_dict(gains, wd, wlp, obj, status), "crossover_hz": fc,
           "rows_hold": bool(np.min(prob.rows_numeric(gains, wd, wlp, fc)) >= 0)}
    if prob.joint:
        row["filters"] = [_filter_dict(f) for f in filters]
        row["filtered_rows_hold"] = _filtered_rows_hold(prob, point)
    return point, row


def design_axis(prob: AxisProblem) -> dict:
    """Start point, IPOPT (corners free and fixed), the CCCP (fixed), the band's outer loop; the
    point each gives (not yet checked for the n x n loop's stability).

    Parameters
    ----------
    prob : AxisProblem
    """
    from casapeak.controllers.designed_cccp import solve_cccp

    s = prob.settings
    g0, wd0, wlp0, fc0 = start_point(prob)
    start = (g0, wd0, wlp0, fc0)
    out = {"start": {**_point_dict(g0, wd0, wlp0, objective_value(prob, g0, wd0, wlp0, start), "rule"),
                     "crossover_hz": fc0}}
    candidates = {}
    runs = [("ipopt_free", start, True), ("ipopt_fixed", start, False)] if s.free_corners else \
        [("ipopt_fixed", start, False)]
    reference = getattr(prob.window, "reference_point", None)
    if reference is not None:
        # the window objective from the record's own controllers too: a better start than the rule's
        # on the plant on springs (joint: 0.048 -> 0.033 um on the FMU), and a candidate itself
        runs += [("ipopt_reference", reference, s.free_corners)] + \
            ([("ipopt_reference_fixed", reference, False)] if s.free_corners else [])
        candidates["reference"] = tuple(reference[:4])
        g, wd, wlp, fc = reference[:4]
        out["reference"] = {**_point_dict(g, wd, wlp, objective_value(prob, g, wd, wlp, start), "the record's"),
                            "crossover_hz": fc, "rows_hold": bool(np.min(prob.rows_numeric(g, wd, wlp, fc)) >= 0)}
    for label, from_point, free in runs:
        candidates[label], out[label] = _ipopt_answer(prob, from_point, free)
    # the CCCP on the fixed-corner problem, with the band of IPOPT's fixed-corner answer
    fc_fixed = candidates["ipopt_fixed"][3]
    cc = solve_cccp(prob, start, fc_fixed)
    cc["gains"] = snap_gains(prob, cc["gains"], wd0, fc_fixed)
    candidates["cccp"] = (cc["gains"], wd0, wlp0, crossover_hz(prob.loop(cc["gains"], wd0, wlp0), prob.omega))
    out["cccp"] = {**_point_dict(cc["gains"], wd0, wlp0, cc["objective"], cc["status"]),
                   "iterations": cc["iterations"], "crossover_hz": candidates["cccp"][3],
                   "rows_hold": bool(np.min(prob.rows_numeric(cc["gains"], wd0, wlp0, fc_fixed)) >= 0)}
    # cross-check of the linear case: both answers on the same problem (IPOPT's band)
    a, b = out["ipopt_fixed"]["objective"], out["cccp"]["objective"]
    out["crosscheck"] = {"objective_ipopt_fixed": a, "objective_cccp": b,
                         "relative_difference": abs(a - b) / max(abs(a), abs(b), 1e-300),
                         "agree": bool(abs(a - b) <= 0.01 * max(abs(a), abs(b)))}
    if prob.window is not None:
        out["crosscheck"]["note"] = ("window objective: IPOPT minimises the predicted peak-to-peak (its epigraph), the "
                                     "CCCP the window energy (its majoriser, designed_window); both compared here by "
                                     "the energy, and ranked by the predicted peak-to-peak"
                                     + ("; joint: IPOPT moves the peak filters' rho as well, the CCCP keeps the "
                                        "nominal filters (the energy is that of the loop without them)"
                                        if prob.joint else ""))
    out["_candidates"] = candidates
    out["_start"] = start
    return out


def design_controllers(P, settings: DesignedSettings | None = None, plant_abcd=None, delay_s: float | None = None,
                       windows: dict | None = None, reference=None) -> DesignedResult:
    """Design the fixed controller of every axis (module docstring) and check the n x n loop.

    Parameters
    ----------
    P : casapeak.frd.FRD, n x n
        The plant with the loop delay on the tuning grid (axis ``i`` pairs input ``i`` with output
        ``i``); the controllers are named after ``P.outputs``.
    settings : DesignedSettings, optional
    plant_abcd : dict with A, B, C, D, optional
        The plant's state space (its first n inputs and outputs are the axes): the n x n loop's
        stability is then judged from its poles, else by the Nyquist count on ``P``.
    delay_s : float, optional
        The loop delay for the state-space check, s (default :data:`casapeak.loop.LOOP_DELAY_S`).
    windows : dict axis -> WindowTarget, optional
        Reference records (:func:`casapeak.controllers.designed_window.window_target`, on ``P``'s
        grid) of the axes whose objective is the window error (``settings.objective = "window"``).
    reference : ControllerSet, optional
        Controllers known to stabilise the plant (measured data: those the data were taken with):
        without a state space the n x n loop is counted relative to them where the plain count
        cannot be trusted.

    Returns
    -------
    DesignedResult

    Raises
    ------
    DimensionError
        ``P`` is not square.
    InfeasibleError
        An axis has no start point, or no back-off makes the n x n loop stable.
    """
    from casapeak.loop import LOOP_DELAY_S

    s = DesignedSettings() if settings is None else settings
    if not isinstance(s, DesignedSettings):
        raise SpecificationError(f"design_controllers: settings must be DesignedSettings; got {type(s).__name__}")
    if not (hasattr(P, "response") and hasattr(P, "omega")):
        raise DimensionError(f"design_controllers: P must be a casapeak FRD; got {type(P).__name__}")
    n_out, n_in = P.shape
    if n_out != n_in:
        raise DimensionError(f"design_controllers: P must be square (one input per output); got {n_out}x{n_in}")
    delay = LOOP_DELAY_S if delay_s is None else float(delay_s)
    omega = P.omega
    lam = np.asarray(interaction_index(P), dtype=float) if n_out > 1 else np.zeros(omega.size)
    axes = list(P.outputs)
    probs, results, failures = {}, {}, []
    for i, name in enumerate(axes):
        h = P.response[i, i]
        if np.any(h == 0):
            failures.append(f"axis {name!r}: P[{i}, {i}] is zero at some frequency; no loop to shape")
            continue
        try:
            target = (windows or {}).get(name) if s.objective == "window" else None
            if target is not None and not np.array_equal(target.omega, omega):
                raise DimensionError(f"design_controllers: the window record of axis {name!r} is on another grid "
                                     "than P")
            probs[name] = _axis_problem(name, h, omega, lam, s, target)
            results[name] = design_axis(probs[name])
        except InfeasibleError as err:
            failures.append(str(err))
    if failures:
        raise InfeasibleError("design_controllers: " + "\n".join(failures))

    # per axis, the answers whose rows hold and whose own loop is stable (Nyquist count), best
    # first, the start point last; the n x n loop falls back one answer at a time while unstable
    ranked = {}
    for a in axes:
        r, c = results[a], results[a]["_candidates"]
        # (an answer with no crossover on the grid is no loop for the design stage's pre-condition:
        # the window objective's nominal filters can carry a loop whose own gain never reaches 1)
        ok = [k for k in ("ipopt_free", "ipopt_fixed", "cccp", "ipopt_reference", "ipopt_reference_fixed", "reference")
              if k in c and r[k]["rows_hold"] and math.isfinite(c[k][3]) and r[k].get("filtered_rows_hold", True)]
        for k in ok:
            r[k]["own_loop_stable"] = _siso_stable(probs[a], c[k])
        ok = sorted((k for k in ok if r[k]["own_loop_stable"]), key=lambda k: -r[k]["objective"])
        ranked[a] = [(k, c[k]) for k in ok] + [("start", r["_start"])]
        if probs[a].window is not None:
            # the choice criterion: the window's predicted peak-to-peak, the start point included
            for k, point in ranked[a]:
                # (with nominal filters the start point's loop with them is not stable by construction:
                # an unstable one's prediction means nothing, and it goes last; in the joint problem
                # neither is a loop with filters that fail its rows)
                stable = not probs[a].loop_filters or k != "start" or _siso_stable(probs[a], point)
                if probs[a].joint and k in ("start", "cccp", "reference"):
                    r[k]["filters"] = [_filter_dict(f) for f in probs[a].point_filters(point)]
                    r[k]["filtered_rows_hold"] = _filtered_rows_hold(probs[a], point)
                    stable = stable and r[k]["filtered_rows_hold"]
                r[k]["predicted_window_p2p"] = -probs[a].choice_value(point) if stable else math.inf
            ranked[a].sort(key=lambda kc: r[kc[0]]["predicted_window_p2p"])
            if ranked[a][-1][0] != "start":  # the last fallback stays the start point (stable by construction)
                ranked[a].append(("start", r["_start"]))
    level = {a: 0 for a in axes}

    def build():
        return {a: probs[a].controller(*ranked[a][level[a]][1][:3]) for a in axes}

    ctrls = build()
    stable, how = _stable(plant_abcd, P, ctrls, axes, delay, reference)
    backoffs = 0
    while stable is False and any(level[a] < len(ranked[a]) - 1 for a in axes):
        backoffs += 1
        for a in axes:
            level[a] = min(level[a] + 1, len(ranked[a]) - 1)
        ctrls = build()
        stable, how = _stable(plant_abcd, P, ctrls, axes, delay, reference)
    if stable is False:
        raise InfeasibleError(f"design_controllers: the n x n closed loop is unstable even with every axis at its "
                              f"start point ({how})")
    summary = {}
    for a in axes:
        r = results[a]
        prob = probs[a]
        g, wd, wlp = ranked[a][level[a]][1][:3]
        L = prob.loop(g, wd, wlp)
        m = loop_margins(L, omega)
        fc = float(m.crossover_hz)
        gm_up = m.gain_margins_db[m.phase_crossovers_hz > fc * 0.999]
        summary[a] = {
            "structure": asdict(prob.structure),
            "notches_hz": [n.freq_hz for n in prob.notches],
            **{k: r[k] for k in ("start", "ipopt_free", "ipopt_fixed", "cccp", "ipopt_reference",
                                 "ipopt_reference_fixed", "reference", "crosscheck") if k in r},
            "chosen": ranked[a][level[a]][0], "fallbacks": level[a],
            "crossover_hz": fc, "phase_margin_deg": float(m.phase_margin_deg),
            "gain_margin_db": float(np.min(gm_up)) if gm_up.size else math.inf,
            "rows": _rows_summary(prob, g, wd, wlp, fc),
            **_export(ctrls[a]),
        }
        if prob.joint:
            summary[a]["joint_filters"] = _joint_summary(prob, ranked[a][level[a]], plant_abcd, P, ctrls, axes,
                                                         delay, reference)
        logger.info("designed axis %s: %s, f_c %.3g Hz, PM %.1f deg, chosen %s", a, prob.structure.kind, fc,
                    m.phase_margin_deg, ranked[a][level[a]][0])
    return DesignedResult(ControllerSet(ctrls, axes), summary, {"stable": stable, "source": how,
                                                               "backoffs": backoffs}, s)


#: Points of the tuning grid when the plant's state space extends it to the Nyquist frequency.
TUNING_POINTS = 1500


def tuning_frd(P, plant_abcd=None, sample_rate_hz: float = 10_000.0, delay_s: float | None = None,
               n: int = TUNING_POINTS):
    """The FRD the controllers are tuned on: ``P`` itself (the measured route), or, with a state
    space, the plant from ``P``'s lowest frequency to the sampled loop's Nyquist frequency (modes
    above the design grid, where a phase crossover of the designed loop may lie, are then seen).

    Parameters
    ----------
    P : casapeak.frd.FRD
        The plant on the design grid, with the loop delay.
    plant_abcd : dict with A, B, C, D, optional
        Its state space (first n inputs and outputs are the axes).
    sample_rate_hz : float
        The loop's sample rate, Hz.
    delay_s : float, optional
        The loop delay, s (default :data:`casapeak.loop.LOOP_DELAY_S`).
    n : int
        Points of the extended grid.
    """
    from casapeak.frd import FRD
    from casapeak.loop import LOOP_DELAY_S

    if plant_abcd is None:
        return P
    k = P.shape[0]
    A, B, C, D = (np.asarray(plant_abcd[x], dtype=float) for x in ("A", "B", "C", "D"))
    f_hi = max(sample_rate_hz / 2.0, float(P.freq_hz[-1]))
    w = TWO_PI * np.logspace(math.log10(float(P.freq_hz[0])), math.log10(f_hi), int(n))
    return FRD.from_state_space(A, B[:, :k], C[:k], D[:k, :k], w, inputs=P.inputs, outputs=P.outputs,
                                input_delay_s=LOOP_DELAY_S if delay_s is None else delay_s)


def designed_controllers(study, known=None):
    """The controller factory of preset "designed" (:data:`casapeak.plant_recipe.CONTROLLER_FACTORIES`).

    The paper's circle and Gershgorin band are the study's own (``design.gain_margin_db``,
    ``phase_margin_deg``, ``gershgorin_band``); the reserve circle and the gain-reduction margin
    are ``controllers.designed_reserve`` ([GM dB, PM deg, lower GM dB], default [9, 40, 10]); the
    sample rate is ``controllers.sample_rate_hz``.
    The objective is ``controllers.designed_objective`` (``"integral"``, ``"crossover"`` or
    ``"window"``: the scanned axis's predicted window error from a scan with the integral-gain
    answer, :func:`_window_design`).
    The tuning's numbers per axis (the solvers' answers, the cross-check, the chosen point, its
    margins, the controller's parameters, transfer function and state space, the n x n loop's
    stability) are kept as the study's ``tuning_details`` (written into ``controllers.json``).

    Parameters
    ----------
    study : casapeak.study.study.Study
        The running study.
    known : ControllerSet or FRD-backed controllers, optional
        Where there is no state space (measured data): the controllers the records were taken with,
        the reference of the n x n loop's stability count (``controllers.coefficients``).
    """
    cfg, dc = study.config.controllers, study.config.design
    fs = float(cfg.sample_rate_hz)
    reserve = cfg.designed_reserve
    if not (isinstance(reserve, (list, tuple)) and len(reserve) == 3):
        raise ConfigError(f"controllers.designed_reserve: expected [GM dB, PM deg, gain-reduction margin dB]; "
                          f"got {reserve!r}")
    try:
        settings = DesignedSettings(sample_rate_hz=fs, circle_gm_db=float(dc.gain_margin_db),
                                    circle_pm_deg=float(dc.phase_margin_deg),
                                    band_factors=tuple(float(v) for v in dc.gershgorin_band),
                                    reserve_gm_db=float(reserve[0]), reserve_pm_deg=float(reserve[1]),
                                    lower_gm_db=float(reserve[2]))
    except SpecificationError as err:
        raise ConfigError(f"controllers.designed_reserve = {reserve!r}: {err}") from None
    objective = cfg.designed_objective
    if objective not in OBJECTIVES:
        raise ConfigError(f"controllers.designed_objective: expected one of {list(OBJECTIVES)}; got {objective!r}")
    abcd = study.plant_abcd() if study.has_state_space else None
    P = tuning_frd(study.tuning_plant_frd(), abcd, fs)
    if objective == "window":
        result, reference = _window_design(study, P, settings, abcd)
    else:
        result, reference = design_controllers(P, replace(settings, objective=objective), abcd,
                                               reference=known), None
    study.tuning_details = {a: {**row, "closed_loop": result.stability, "tuning_grid_hz": [float(P.freq_hz[0]),
                                                                                           float(P.freq_hz[-1])]}
                            for a, row in result.axes.items()}
    if reference is not None:
        study.tuning_details[reference["axis"]]["window_reference"] = reference
    return ControllerSet(result.controllers.controllers, list(study.recipe.outputs))


def _window_design(study, P, settings: DesignedSettings, abcd):
    """The window objective (:mod:`casapeak.controllers.designed_window`): the integral-gain answer
    first, the study's scan with it (the reference record), then the scanned axis tuned again with
    the predicted window error as objective and choice criterion (the other axes keep the
    integral gain). Returns the result and the reference's summary."""
    from casapeak.controllers.designed_window import reference_record, window_target

    axis = study.recipe.scan.axis
    first = design_controllers(P, replace(settings, objective="integral"), abcd)
    if axis not in first.axes:
        raise ConfigError(f"controllers.designed_objective = 'window': the scanned axis {axis!r} is not one of "
                          f"the loop's axes {list(first.axes)}")
    i = list(P.outputs).index(axis)
    c_old = first.controllers.controllers[axis]
    L_old = P.response[i, i] * c_old.frequency_response(P.omega)
    t, e, axes, window, settle_s = reference_record(study, first.controllers, first.axes[axis]["crossover_hz"])
    mode = study.config.controllers.designed_window_lines
    lines = lines_left_to_filters(study, t, e, axes, window, axis) if mode != "kept" else ()
    filters = tuple(PeakFilter(f, NOMINAL_FILTER_RHO, NOMINAL_FILTER_ETA) for f in lines) \
        if mode in ("filtered", "joint") else ()
    target = window_target(axis, P.omega, L_old, t, e[axes.index(axis)], window, _plant_at(P, abcd, i),
                           c_old.response_at, lines_hz=lines if mode == "left" else (), loop_filters=filters,
                           joint=mode == "joint" and bool(filters), damped=abcd is not None,
                           reference_point=_chosen_point(first.axes[axis]))
    result = design_controllers(P, replace(settings, objective="window"), abcd, windows={axis: target})
    chosen = result.controllers.controllers[axis]
    reference = {"axis": axis, "window_s": list(window), "settle_s": settle_s, "p2p_reference": target.p2p_old,
                 "lines_hz": list(lines),
                 "lines": mode, "nominal_filters": [repr(f) for f in filters],
                 "reference_gains": first.axes[axis]["parameters"],
                 "predicted_p2p_chosen": target.predicted_p2p(AxisController(axis, [*chosen.blocks, *filters]).response_at),
                 "damping_1_s": target.damping_1_s,
                 "note": "the reference record: the study's scan with the integral-gain answer; the window "
                         "objective minimises its predicted error energy, the candidates are ranked by the "
                         "predicted peak-to-peak; 'lines' says what both did with lines_hz, the lines the peak "
                         "filters take afterwards: kept, left out, or filtered by nominal_filters in the loop "
                         "(casapeak.controllers.designed_window)"}
    return result, reference


def _chosen_point(row: dict) -> tuple:
    """The chosen answer of an axis's summary (:func:`design_controllers`) as a point of its
    problem, ``(gains, wd, wlp, f_c)`` (corners rad/s, crossover Hz)."""
    answer = row[row["chosen"]]
    g, c = answer["gains"], answer["corners_hz"]
    return (np.array([g["kp"], g["ki"], g["kd"]], dtype=float), TWO_PI * c["derivative_filter"],
            TWO_PI * c["lowpass"], float(row["crossover_hz"]))


def lines_left_to_filters(study, t_s, error, axes, window, axis: str) -> tuple[float, ...]:
    """The lines the design stage's peak filters will take on ``axis``, found in the reference record
    as the spectrum and design stages find them (:mod:`casapeak.design.recipe`): the fundamental
    (``design.peak_frequency_hz``, or the record's spectrum maximum in the peak-search band) and its
    harmonics up to ``design.harmonics``; with ``design.filters = "auto"`` the record's candidate
    lines (:func:`casapeak.design.filter_selection.candidate_lines`, at most ``design.max_filters``).
    Empty where ``axis`` gets no filter.

    With ``controllers.designed_window_lines = "left"`` the window objective leaves these lines out:
    the peak filters designed on the new controllers take them, so what the controllers must make
    small is the rest of the window's error; with ``"filtered"`` it predicts the window with a
    nominal peak filter at each line in the loop (:data:`NOMINAL_FILTER_RHO`). Which pays is the
    plant's (filtered error on the FMU, ``studies/whole_loop.py``): on the plant on springs
    ``fmus/twomass_fmi2.fmu``, whose window the acceleration's transient sets, "kept" 0.0515 um,
    "left" 0.330 um, "filtered" 0.0286 um, "joint" 0.0326 um (0.0344 um with the joint problem's
    own filter); on the shipped stage 0.353 um with each.

    Parameters
    ----------
    study : casapeak.study.study.Study
    t_s : ndarray (N,)
    error : ndarray (n_axes, N)
        The reference record.
    axes : list of str
        ``error``'s rows.
    window : (float, float)
        The constant-velocity window, s.
    axis : str
        The scanned axis.
    """
    from casapeak.design.filter_selection import candidate_lines
    from casapeak.design.recipe import peak_frequencies, peak_search_band_hz
    from casapeak.spectrum import error_spectrum

    dc, g = study.config.design, study.config.grid
    if axis not in dc.axes:
        return ()
    e_spec = error_spectrum(t_s, error, t_window_s=window, axes=list(axes), window=dc.spectrum_window,
                            detrend=dc.spectrum_detrend)
    band = peak_search_band_hz(g.f_min_hz, g.f_max_hz)
    if dc.filters == "auto":
        lines = candidate_lines(e_spec, axis, band, floor_db=dc.line_floor_db, max_lines=dc.max_filters)
        return tuple(sorted(float(x["freq_hz"]) for x in lines))
    f0 = peak_frequencies(e_spec, [axis], band)[axis] if dc.peak_frequency_hz == "auto" else dc.peak_frequency_hz
    return tuple(spec.freq_hz for spec in study.config.filter_specs(float(f0), g.f_max_hz))


def _plant_at(P, abcd, i: int):
    """``P_ii(s)`` with the loop delay: from the state space anywhere in the s-plane, else (the FRD
    alone, known on the imaginary axis) at ``s = j w`` interpolated on ``P``'s grid (real and
    imaginary parts in log frequency, held outside)."""
    from casapeak.frd import transfer_at
    from casapeak.loop import LOOP_DELAY_S

    if abcd is not None:
        A, B, C, D = (np.asarray(abcd[x], dtype=float) for x in ("A", "B", "C", "D"))

        def at(s):
            return transfer_at(A, B[:, [i]], C[[i]], D[np.ix_([i], [i])], s, input_delay_s=LOOP_DELAY_S)[0, 0]
        return at
    x, h = np.log(P.omega), P.response[i, i]

    def interp(s):
        xw = np.log(np.asarray(s, dtype=complex).imag)
        return np.interp(xw, x, h.real) + 1j * np.interp(xw, x, h.imag)
    return interp
