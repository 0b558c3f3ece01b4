"""The peak-filter design problem of paper sections 3-4, built once as CasADi expressions.

One :class:`AxisProblem` per designed axis holds the numbers (grid, ``P_ii C_i`` of every plant
variant, the Gershgorin interaction index, the disturbance magnitude ``|d_i|``, the margin circle)
and the filter parametrisation, and builds the constraints (20)-(22) multiplied through by ``Fd``
(the forms (24), (26), (28); the code never divides by ``Fd``, which vanishes at ``w0`` when
``eta = 0``). Every constraint row ``r`` (one frequency, one variant, one kind) has the shape

    W_r(alpha) |U_r(q)| - |V_r(q)| <= 0,    W_r(alpha) = W0_r + alpha W1_r,

with complex ``U_r``, ``V_r`` carried as real and imaginary parts (CasADi has no complex type):

=============  =============================  ===================  ==========================
kind           ``W``                          ``U``                ``V``
=============  =============================  ===================  ==========================
circle  (24)   ``r_m``                        ``Fd``               ``G Fn + sigma Fd``
gershgorin(26) ``lambda`` (0 outside band)    ``G Fn``             ``G Fn + Fd``
sensitivity(28)``alpha |d|``                  ``Fd``               ``G Fn + Fd``
=============  =============================  ===================  ==========================

where ``G = P_ii C_i`` and ``Fn``, ``Fd`` are the products over the axis's peak filters (eq. 1).
Each kind's coefficients and weights are written once, in the registry of conditions
(:mod:`casapeak.design.conditions`); the problem stacks the rows of the conditions it is given.
For (26) ``r_g |Fd| = lambda |G Fn|`` because ``r_g`` itself contains ``Fn / Fd``.
Rows with ``W = 0`` (Gershgorin outside its band, zero disturbance) are dropped: they cannot bind.

Each filter ``j`` contributes the problem coordinates ``q[3j:3j+3] = (rho_j, eta_j / eta_max_j,
w0_j)``; the middle one is scaled so that the solvers see a number of order one, not 1e-9. The
row itself is written in the filter coordinates ``x_j = ((w0_j/w0n_j)^2, rho_j w0_j/w0n_j,
(eta_j/eta_max_j) w0_j/w0n_j)`` (``w0n_j`` the spec's frequency), the scaled coefficients
``(a0, a1, b1) = (w0^2, 2 rho w0, 2 eta w0)`` of ``Fn = s^2 + a1 s + a0`` and ``Fd = s^2 + b1 s + a0``:
``U``, ``V`` are affine in each ``x_j`` (jointly in its three entries), even with ``w0`` free
(:meth:`AxisProblem.x_from_q`; ``f_row`` is ``f_row_x`` at the polynomial ``x(q)``).
With ``w0`` fixed, ``U`` and ``V`` are affine in ``(rho_j, eta_j)`` for each filter separately,
which is what the CCCP (``casapeak.design.cccp``) uses; the IPOPT NLP (``casapeak.design.nlp``)
uses the squared, smooth form ``|V|^2 - W^2 |U|^2 >= 0``. Both are generated from the casadi
Functions built here; nothing is written twice.

The constraints are written ONCE, as a symbolic row ``f_row(q, d) -> (Re U, Im U, Re V, Im V)``
(SX) whose data ``d`` are 8 numbers per row (``Re G, Im G, w, cu_fd, cu_gfn, cv_fd, W0, W1``,
:attr:`AxisProblem.row_data`); ``f_row_jac`` adds the gradients. Mapped over all rows
(``Function.map``) they give the exact evaluation on the full grid; mapped over row slots whose
data are parameters they give IPOPT's constraints and the CCCP's linearisation data. With one
filter and fixed ``w0`` the rows are affine in ``q`` and are evaluated as ``U0 + J q`` with the
exact Jacobian of the same row (fast path for scans; tested equal to the casadi map).

With several filters and every ``w0`` fixed, ``U = A(rho) + B(eta)`` with ``A``, ``B``
multilinear (``Fn`` depends on the rhos only, ``Fd`` on the etas only); their coefficients are
taken once from the symbolic row at the corners of ``{0, 1}^nf`` (Moebius transform), and
``U``, ``V`` at any point are small sums of products (:attr:`AxisProblem.is_multilinear`; tested
equal to the casadi map and to the paper's definitions). Without this a random scan of 3000
two-filter points took 44 s in casadi's virtual machine; with it 0.2 s.

Each frequency's row is divided by the fixed positive number ``prod_j (|w0_j^2 - w^2| + w0_j w)``
(from the nominal ``w0``); the constraints are homogeneous in ``(Fn, Fd)`` so this changes no
feasible set, only the numbers' range (from 1e7 to about 1).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from casapeak.design.conditions import Condition, LoopData, frequency_conditions, row_block
from casapeak.exceptions import DataError, DimensionError, SolverError, SpecificationError
from casapeak.frd import FRD

__all__ = ["KINDS", "KIND_EQUATIONS", "PeakFilterSpec", "DesignSettings", "circle_condition", "casadi_name",
           "small_matvec", "MAX_MULTILINEAR_FILTERS", "Variant", "AxisProblem", "KindCheck", "ConstraintCheck",
           "DesignProblem"]

#: Names of the constraint kinds in row order, and their equation numbers in the paper (from the
#: registry, :data:`casapeak.design.conditions.CONDITIONS`).
KINDS = tuple(c.name for c in frequency_conditions())
KIND_EQUATIONS = {c.name: c.equations for c in frequency_conditions()}


@dataclass(frozen=True)
class PeakFilterSpec:
    """Parametrisation of one peak filter (eq. 1) in the design.

    Parameters
    ----------
    freq_hz : float
        Filter frequency ``w0 / (2 pi)`` in Hz: the value when ``free_freq`` is False, the start
        value (and the scale) when it is True.
    free_freq : bool
        Let both solvers move ``w0`` within ``freq_bounds_hz``: IPOPT on the same rows, the CCCP
        in the filter coordinates ``(w0^2, 2 rho w0, 2 eta w0)`` in which ``Fn`` and ``Fd`` are
        affine (:meth:`AxisProblem.x_from_q`; the bounds (23) and the band in them:
        ``casapeak.design.cccp``).
    freq_bounds_hz : (float, float) or None
        Bounds of a free frequency, Hz; default ``freq_hz`` +- ``band_percent`` %.
    band_percent : float
        Half-width of the default band of a free frequency, percent of ``freq_hz`` (0 < p < 100).
    rho_min, rho_max, eta_max : float
        Bounds (23): ``0 <= eta <= eta_max < rho_min <= rho <= rho_max <= 1``.
        Paper section 4: ``rho_min = 1e-6``, ``eta_max = 1e-9``.
    rho_init, eta_init : float
        Start values (paper: ``rho = 1e-6``, ``eta = 0``).
    """

    freq_hz: float
    free_freq: bool = False
    freq_bounds_hz: tuple[float, float] | None = None
    band_percent: float = 10.0
    rho_min: float = 1e-6
    rho_max: float = 1.0
    eta_max: float = 1e-9
    rho_init: float = 1e-6
    eta_init: float = 0.0

    def check(self, f_grid_hz: tuple[float, float]) -> None:
        """Raise SpecificationError naming every bound of (23) that does not hold.

        Parameters
        ----------
        f_grid_hz : (float, float)
            Lowest and highest grid frequency, Hz.
        """
        problems = []
        f_lo, f_hi = f_grid_hz
        if not (np.isfinite(self.freq_hz) and f_lo <= self.freq_hz <= f_hi):
            problems.append(f"freq_hz = {self.freq_hz!r} is outside the design grid [{f_lo:.4g}, {f_hi:.4g}] Hz")
        if not 0 < self.rho_min <= self.rho_max <= 1:
            problems.append(f"need 0 < rho_min <= rho_max <= 1; got rho_min={self.rho_min!r}, rho_max={self.rho_max!r}")
        if not 0 <= self.eta_max < self.rho_min:
            problems.append(f"need 0 <= eta_max < rho_min (eq. 23); got eta_max={self.eta_max!r}, rho_min={self.rho_min!r}")
        if not self.rho_min <= self.rho_init <= self.rho_max:
            problems.append(f"rho_init = {self.rho_init!r} is outside [rho_min, rho_max] = [{self.rho_min}, {self.rho_max}]")
        if not 0 <= self.eta_init <= self.eta_max:
            problems.append(f"eta_init = {self.eta_init!r} is outside [0, eta_max] = [0, {self.eta_max}]")
        if not (np.isfinite(self.band_percent) and 0 < self.band_percent < 100):
            problems.append(f"band_percent = {self.band_percent!r} must lie in (0, 100) (percent of freq_hz)")
        elif self.free_freq:
            lo, hi = self.bounds_hz
            if not (f_lo <= lo <= self.freq_hz <= hi <= f_hi):
                problems.append(f"freq_bounds_hz = ({lo:.4g}, {hi:.4g}) must contain freq_hz = {self.freq_hz:.4g} "
                                f"and lie inside the grid [{f_lo:.4g}, {f_hi:.4g}] Hz")
        if problems:
            raise SpecificationError("peak filter specification: " + "; ".join(problems))

    @property
    def bounds_hz(self) -> tuple[float, float]:
        if not self.free_freq:
            return (self.freq_hz, self.freq_hz)
        if self.freq_bounds_hz is None:
            p = self.band_percent / 100.0
            return ((1 - p) * self.freq_hz, (1 + p) * self.freq_hz)
        return (float(self.freq_bounds_hz[0]), float(self.freq_bounds_hz[1]))


@dataclass(frozen=True)
class DesignSettings:
    """Settings of a design run; the defaults are the paper's section 4.

    Parameters
    ----------
    gm_db, pm_deg : float
        Gain and phase margin of the circle condition (eqs. 2-3); paper 4 dB, 20 deg.
    band_factors : (float, float)
        Generalized Gershgorin bands are applied for ``band_factors[0] f_c <= f < band_factors[1] f_c``
        (paper: 1/2 and 2), ``f_c`` the gain crossover without peak filter; elsewhere ``lambda = 0``.
    alpha_bounds : (float, float)
        Bisection bracket for alpha (paper: 1e5, 1e7).
    alpha_rtol : float
        Bisection stops when ``alpha_ng / alpha_ok - 1 <= alpha_rtol`` (paper: 1 %).
    widen_bracket, widen_factor, max_widen : bool, float, int
        When alpha_max turns out feasible, multiply it by ``widen_factor`` (at most ``max_widen``
        times) until it is not; otherwise report status ``"upper_bound_feasible"``.
    cccp_max_iter, cccp_tol : int, float
        CCCP iterations per alpha, and the slack decrease below which it is taken as converged.
    bisection_max_steps : int
        Cap on the bisection's steps (a ``alpha_rtol`` below float resolution, e.g. 1e-300,
        would otherwise never end; 60 geometric halvings shrink any bracket to 1e-16 relative).
    nlp_rows : int
        Rows IPOPT sees at a time (constraint generation against the full grid).
    cccp_rows : int
        Rows per constraint group in the compiled cvxpy problem (active-set size; the exact
        constraints are checked on the full grid after every step and missing rows are added).
    """

    gm_db: float = 4.0
    pm_deg: float = 20.0
    band_factors: tuple[float, float] = (0.5, 2.0)
    alpha_bounds: tuple[float, float] = (1e5, 1e7)
    alpha_rtol: float = 0.01
    widen_bracket: bool = False
    widen_factor: float = 10.0
    max_widen: int = 4
    cccp_max_iter: int = 40
    cccp_tol: float = 1e-5
    bisection_max_steps: int = 60
    cccp_rows: int = 32
    nlp_rows: int = 64

    def check(self) -> None:
        problems = []
        a0, a1 = self.alpha_bounds
        if not (np.isfinite(a0) and np.isfinite(a1) and 0 < a0 < a1):
            problems.append(f"alpha_bounds must satisfy 0 < alpha_min < alpha_max; got {self.alpha_bounds!r}")
        if not 0 < self.alpha_rtol < 1:
            problems.append(f"alpha_rtol must be in (0, 1); got {self.alpha_rtol!r}")
        b0, b1 = self.band_factors
        if not 0 <= b0 < b1:
            problems.append(f"band_factors must satisfy 0 <= low < high; got {self.band_factors!r}")
        if self.widen_factor <= 1:
            problems.append(f"widen_factor must be > 1; got {self.widen_factor!r}")
        if not (isinstance(self.bisection_max_steps, int) and self.bisection_max_steps >= 1):
            problems.append(f"bisection_max_steps must be an integer >= 1; got {self.bisection_max_steps!r}")
        if self.nlp_rows < 4:
            problems.append(f"nlp_rows must be >= 4; got {self.nlp_rows!r}")
        if self.cccp_rows < 4:
            problems.append(f"cccp_rows must be >= 4; got {self.cccp_rows!r}")
        if problems:
            raise SpecificationError("design settings: " + "; ".join(problems))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def circle_condition(gm_db: float, pm_deg: float) -> tuple[float, float]:
    """Centre ``-sigma`` and radius ``r_m`` of the margin circle (eqs. 2-3), via casapeak.margins.

    Parameters
    ----------
    gm_db : float
        Gain margin, dB.
    pm_deg : float
        Phase margin, deg.
    """
    from casapeak.margins import circle

    return circle(gm_db, pm_deg)


# --- complex arithmetic on (re, im) pairs of casadi expressions ------------------------------------
def _cmul(a, b):
    return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])


def _cadd(a, b):
    return (a[0] + b[0], a[1] + b[1])


def _cscale(c: float, a):
    return (c * a[0], c * a[1])


def casadi_name(prefix: str, name: str) -> str:
    """A valid casadi Function name from an axis name (letters, digits, single underscores).

    Parameters
    ----------
    prefix : str
        Name's start (the Function's role).
    name : str
        Axis name, cleaned to letters, digits and single underscores.
    """
    import re

    clean = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", str(name))).strip("_")
    return f"{prefix}_{clean}" if clean else prefix


def small_matvec(J: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``J @ q`` for a tall complex ``J`` with a handful of columns, without BLAS (whose
    threads make this 1000x slower on a loaded 2-core machine).

    Parameters
    ----------
    J : ndarray (n, k)
        Tall matrix (complex or real), few columns.
    q : ndarray (k,)
        Vector.
    """
    out = J[:, 0] * q[0]
    for k in range(1, q.size):
        out = out + J[:, k] * q[k]
    return out


#: Largest number of filters per axis for the multilinear evaluation (2^nf coefficients per row).
MAX_MULTILINEAR_FILTERS = 6
#: Largest number of filters per axis with a free ``w0`` for the multi-affine evaluation in the
#: filter coordinates (4^nf coefficients per row).
MAX_FREE_FREQUENCY_FILTERS = 3


def _moebius(F: np.ndarray, nf: int) -> np.ndarray:
    """Coefficients ``c_S`` of the multilinear ``f(x) = sum_S c_S prod_{j in S} x_j`` from its
    corner values ``F[:, m] = f(bits of m)`` (Moebius transform over the subset lattice)."""
    c = F.copy()
    for j in range(nf):
        bit = 1 << j
        for m in range(2 ** nf):
            if m & bit:
                c[:, m] -= c[:, m ^ bit]
    return c


def _dm(x: np.ndarray) -> ca.DM:
    return ca.DM(np.asarray(x, dtype=float).reshape(-1, 1))


@dataclass
class Variant:
    """The numbers of one plant variant for one axis: ``G = P_ii C_i`` and ``lambda`` on the grid.

    Attributes
    ----------
    name : str
        Variant name.
    loop : ndarray complex (n_freq,)
        ``G = P_ii C_i`` without peak filter.
    lam : ndarray (n_freq,)
        Interaction index (eq. 10), 0 outside the Gershgorin band.
    lam_full : ndarray (n_freq,)
        Interaction index before the band mask.
    crossover_hz : float
        Gain crossover of ``G``, Hz.
    """

    name: str
    loop: np.ndarray          # complex (n_freq,): P_ii C_i without peak filter
    lam: np.ndarray           # real (n_freq,): interaction index, 0 outside the Gershgorin band
    lam_full: np.ndarray      # real (n_freq,): interaction index before the band mask
    crossover_hz: float


class AxisProblem:
    """The design problem of one axis, symbolic, built once.

    Use :meth:`DesignProblem.axis` to get one; or build directly from arrays.

    Parameters
    ----------
    name : str
        Axis name (e.g. ``"x"``).
    omega : ndarray (n_freq,)
        Design grid, rad/s.
    variants : list of Variant
        One per plant variant; all must satisfy the constraints.
    disturbance_abs : ndarray (n_freq,)
        ``|d_i|`` on the grid (units of the error signal per unit of ``|S^-1|``; alpha carries the scale).
    filters : list of PeakFilterSpec
        The axis's peak filters in series.
    settings : DesignSettings
    sigma, r_m : float
        The margin circle (eqs. 2-3).
    conditions : sequence of Condition, optional
        The conditions whose rows the problem has (its per-frequency entries, in order); default
        :data:`casapeak.design.conditions.CONDITIONS`.
    """

    def __init__(self, name: str, omega: np.ndarray, variants: list[Variant], disturbance_abs: np.ndarray,
                 filters: Sequence[PeakFilterSpec], settings: DesignSettings, sigma: float, r_m: float,
                 conditions: Sequence[Condition] | None = None):
        self.name = str(name)
        #: the per-frequency conditions, in row order (``row_kind`` indexes this tuple)
        self.conditions = frequency_conditions(conditions)
        self.omega = np.asarray(omega, dtype=float)
        self.freq_hz = self.omega / (2 * np.pi)
        self.variants = list(variants)
        self.settings = settings
        self.sigma, self.r_m = float(sigma), float(r_m)
        self.filters = list(filters)
        if not self.filters:
            raise SpecificationError(f"axis {self.name!r}: at least one peak filter is needed; got none")
        d = np.asarray(disturbance_abs, dtype=float)
        if d.shape != self.omega.shape:
            raise DimensionError(f"axis {self.name!r}: disturbance |d| must have shape ({self.omega.size},) "
                                 f"(one value per grid point); got {d.shape}")
        if not np.all(np.isfinite(d)) or np.any(d < 0):
            raise DataError(f"axis {self.name!r}: disturbance |d| must be finite and >= 0; got "
                            f"{int(np.sum(~np.isfinite(d)))} NaN/inf and {int(np.sum(d < 0))} negative values")
        if not np.any(d > 0):
            raise DataError(f"axis {self.name!r}: disturbance |d| is zero everywhere; alpha would be unbounded")
        self.disturbance_abs = d
        grid = (self.freq_hz[0], self.freq_hz[-1])
        for f in self.filters:
            f.check(grid)
        self._build()

    # --- construction ------------------------------------------------------------------------
    @property
    def n_q(self) -> int:
        return 3 * len(self.filters)

    def _build(self) -> None:
        w = self.omega
        nf = len(self.filters)
        # One row = one frequency of one variant of one condition, described by 8 numbers:
        # [Re G, Im G, w (rad/s), cu_fd, cu_gfn, cv_fd, W0, W1] with
        # U = cu_fd Fd + cu_gfn G Fn,  V = G Fn + cv_fd Fd,  W = W0 + alpha W1
        # (casapeak.design.conditions writes each condition's coefficients and weights once).
        data, kind, variant, freq_index = [], [], [], []
        for v_i, var in enumerate(self.variants):
            loop = LoopData(omega=w, G=var.loop, lam=var.lam, d=self.disturbance_abs, sigma=self.sigma, r_m=self.r_m)
            for k_i, cond in enumerate(self.conditions):
                idx, block = row_block(cond, loop)
                if idx.size == 0:
                    continue
                data.append(block)
                kind.append(np.full(idx.size, k_i)); variant.append(np.full(idx.size, v_i)); freq_index.append(idx)
        self.row_data = np.concatenate(data)
        self.row_kind = np.concatenate(kind)
        self.row_variant = np.concatenate(variant)
        self.row_freq_index = np.concatenate(freq_index)
        self.row_w0 = self.row_data[:, 6].copy()
        self.row_w1 = self.row_data[:, 7].copy()
        self.n_rows = self.row_kind.size
        #: per row: its condition is a stability condition (fixed weight; the NLP's margin factor)
        self.row_stability = np.array([c.stability for c in self.conditions], dtype=bool)[self.row_kind]
        self.stability_rows = np.nonzero(self.row_stability)[0]
        #: per row: its condition scales with alpha (the rows alpha_star is solved from)
        self.row_alpha = np.array([c.scales_with_alpha for c in self.conditions], dtype=bool)[self.row_kind]
        self.sensitivity_rows = np.nonzero(self.row_alpha)[0]
        if self.sensitivity_rows.size == 0:
            raise SpecificationError(f"axis {self.name!r}: no condition scales with alpha (no sensitivity row); "
                                     f"conditions are {[c.name for c in self.conditions]}")
        #: (kind, row indices) for every condition that has rows, in the order of self.conditions
        self.kind_rows = [(c.name, np.nonzero(self.row_kind == k_i)[0]) for k_i, c in enumerate(self.conditions)
                          if np.any(self.row_kind == k_i)]

        # The symbolic row: the one place where the row shape of (24), (26), (28) is written (their
        # coefficients and weights: casapeak.design.conditions), in the filter
        # coordinates x (module docstring: Fn, Fd affine in each filter's x), and in the problem
        # coordinates q through the polynomial x(q).
        q = ca.SX.sym("q", 3 * nf)
        x = ca.SX.sym("x", 3 * nf)
        d = ca.SX.sym("d", 8)
        wk = d[2]
        fn = (ca.SX(1.0), ca.SX(0.0))
        fd = (ca.SX(1.0), ca.SX(0.0))
        x_of_q = []
        for j, spec in enumerate(self.filters):
            a0, a1, b1 = x[3 * j], x[3 * j + 1], x[3 * j + 2]
            w0n = 2 * np.pi * spec.freq_hz
            sc = 1.0 / (ca.fabs(w0n ** 2 - wk ** 2) + w0n * wk)   # fixed positive scale, see module docstring
            real = (w0n ** 2 * a0 - wk ** 2) * sc                  # w0^2 - w^2
            fn = _cmul(fn, (real, 2 * w0n * a1 * wk * sc))          # + j 2 rho w0 w
            fd = _cmul(fd, (real, 2 * w0n * spec.eta_max * b1 * wk * sc))   # + j 2 eta w0 w
            rho, etas, w0 = q[3 * j], q[3 * j + 1], q[3 * j + 2]
            x_of_q += [(w0 / w0n) ** 2, rho * w0 / w0n, etas * w0 / w0n]
        gfn = _cmul((d[0], d[1]), fn)
        U = _cadd(_cscale(d[3], fd), _cscale(d[4], gfn))
        V = _cadd(gfn, _cscale(d[5], fd))
        #: (x, row data) -> (U_re, U_im, V_re, V_im) of one row in the filter coordinates x
        self.f_row_x = ca.Function(casadi_name("row_x", self.name), [x, d], [U[0], U[1], V[0], V[1]], ["x", "d"],
                                   ["U_re", "U_im", "V_re", "V_im"])
        out = list(self.f_row_x(ca.vertcat(*x_of_q), d))
        #: (q, row data) -> (U_re, U_im, V_re, V_im) of one row
        self.f_row = ca.Function(casadi_name("row", self.name), [q, d], out, ["q", "d"], ["U_re", "U_im", "V_re", "V_im"])
        jac = [ca.jacobian(o, q) for o in out]
        #: (q, row data) -> U, V and their gradients w.r.t. q (the CCCP linearisation data)
        self.f_row_jac = ca.Function(casadi_name("row_jac", self.name), [q, d], out + jac, ["q", "d"],
                                     ["U_re", "U_im", "V_re", "V_im", "JU_re", "JU_im", "JV_re", "JV_im"])
        self._map_uv = self.f_row.map(self.n_rows, "serial")
        self._map_jac = self.f_row_jac.map(self.n_rows, "serial")
        self._data_dm = ca.DM(self.row_data.T)
        self._batch_cache: dict[int, ca.Function] = {}
        self._solvers: dict[str, Any] = {}
        # With one filter and w0 fixed, U and V are affine in q (eq. 1): a dense scan is then two
        # matrix products with the exact Jacobian (taken from the same symbolic row).
        self._affine = None
        self._jac_maps: dict[int, ca.Function] = {}
        if nf == 1 and not self.filters[0].free_freq:
            q0 = self.q_start()
            U0, V0, JU, JV = self.uv_jac(q0)
            self._affine = (U0 - small_matvec(JU, q0), JU, V0 - small_matvec(JV, q0), JV)
        # Several filters, every w0 fixed: Fn = prod_j (a_j + rho_j b_j) and Fd = prod_j (a_j +
        # eta_j c_j), so U = A(rho) + B(eta) with A, B multilinear (eq. 1). A multilinear
        # function is fixed by its values at the 2^nf corners of {0, 1}^nf; those values come
        # from the symbolic row (casadi, exact), the coefficients from the Moebius transform.
        # Then U, V at any point are two small sums of products (no casadi call per point).
        self._multi = None
        if 2 <= nf <= MAX_MULTILINEAR_FILTERS and not any(f.free_freq for f in self.filters):
            self._multi = self._multilinear_coefficients()
        # A free w0: U, V are affine in each filter's x = (a0, a1, b1) (scaled) separately, so
        # multi-affine in (x_1, ..., x_nf): sum over k in {0..3}^nf of c_k prod_j phi_{k_j}(x_j)
        # with phi_0 = 1, phi_i = x_j[i-1]; the coefficients come from the symbolic row f_row_x
        # at the points x_j in {0, e_1, e_2, e_3} (one casadi map per point, exact).
        self._xaffine = None
        if self._affine is None and self._multi is None and nf <= MAX_FREE_FREQUENCY_FILTERS:
            self._xaffine = self._block_affine_coefficients()

    def _block_affine_coefficients(self):
        nf = len(self.filters)
        n_k = 4 ** nf
        map_x = self.f_row_x.map(self.n_rows, "serial")
        U = np.empty((self.n_rows, n_k), dtype=complex)
        V = np.empty((self.n_rows, n_k), dtype=complex)
        for k in range(n_k):
            xk = np.zeros(3 * nf)
            for j in range(nf):
                i = (k // 4 ** j) % 4
                if i:
                    xk[3 * j + i - 1] = 1.0
            ure, uim, vre, vim = (np.asarray(a).ravel() for a in map_x(xk, self._data_dm))
            U[:, k], V[:, k] = ure + 1j * uim, vre + 1j * vim
        for c in (U, V):                 # per block: c_{..i..} = f(..e_i..) - f(..0..)
            for j in range(nf):
                for k in range(n_k):
                    if (k // 4 ** j) % 4:
                        c[:, k] -= c[:, k - ((k // 4 ** j) % 4) * 4 ** j]
        return U, V

    def _x_monomials(self, Q: np.ndarray) -> np.ndarray:
        """``prod_j phi_{k_j}(x_j)`` for every ``k`` in ``{0..3}^nf`` (base-4 digits of the row
        index), shape (4^nf, n_points), for points ``Q`` (n_points, n_q) in problem coordinates."""
        X = self.x_from_q(Q)
        nf = len(self.filters)
        m = np.ones((4 ** nf, X.shape[0]))
        for k in range(4 ** nf):
            for j in range(nf):
                i = (k // 4 ** j) % 4
                if i:
                    m[k] *= X[:, 3 * j + i - 1]
        return m

    def x_from_q(self, Q: np.ndarray) -> np.ndarray:
        """Filter coordinates ``x_j = ((w0/w0n)^2, rho w0/w0n, (eta/eta_max) w0/w0n)`` of points in problem
        coordinates (``w0n`` the spec's ``freq_hz`` in rad/s): ``a0 = w0n^2 x0``, ``a1 = 2 w0n x1``,
        ``b1 = 2 w0n eta_max x2`` are the coefficients of ``Fn = s^2 + a1 s + a0``, ``Fd = s^2 + b1 s + a0``.

        Parameters
        ----------
        Q : ndarray (n_q,) or (n_points, n_q)
            Points, problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)``.
        """
        Q = np.asarray(Q, dtype=float)
        X = np.empty_like(Q)
        for j, spec in enumerate(self.filters):
            r = Q[..., 3 * j + 2] / (2 * np.pi * spec.freq_hz)
            X[..., 3 * j], X[..., 3 * j + 1], X[..., 3 * j + 2] = r * r, Q[..., 3 * j] * r, Q[..., 3 * j + 1] * r
        return X

    def q_from_x(self, X: np.ndarray) -> np.ndarray:
        """Problem coordinates of points in filter coordinates (the inverse of :meth:`x_from_q`, ``x0 > 0``).

        Parameters
        ----------
        X : ndarray (n_q,) or (n_points, n_q)
            Points, filter coordinates.
        """
        X = np.asarray(X, dtype=float)
        Q = np.empty_like(X)
        for j, spec in enumerate(self.filters):
            r = np.sqrt(X[..., 3 * j])
            Q[..., 3 * j], Q[..., 3 * j + 1], Q[..., 3 * j + 2] = X[..., 3 * j + 1] / r, X[..., 3 * j + 2] / r, \
                2 * np.pi * spec.freq_hz * r
        return Q

    def dq_dx(self, q: np.ndarray, block: int) -> np.ndarray:
        """Jacobian (3, 3) of filter ``block``'s problem coordinates ``(rho, eta/eta_max, w0)`` with
        respect to its filter coordinates ``x = (x0, x1, x2)`` at ``q`` (:meth:`x_from_q`):
        ``rho = x1 / sqrt(x0)``, ``eta/eta_max = x2 / sqrt(x0)``, ``w0 = w0n sqrt(x0)``.

        Parameters
        ----------
        q : ndarray (n_q,)
            The point, problem coordinates.
        block : int
            Index of the filter.
        """
        rho, etas, w0 = (float(v) for v in np.asarray(q, dtype=float)[3 * block:3 * block + 3])
        w0n = 2 * np.pi * self.filters[block].freq_hz
        r = w0 / w0n
        x0 = r * r
        return np.array([[-rho / (2 * x0), 1 / r, 0.0], [-etas / (2 * x0), 0.0, 1 / r], [w0n / (2 * r), 0.0, 0.0]])

    def _multilinear_coefficients(self):
        nf = len(self.filters)
        n_s = 2 ** nf
        base = self.q_start()
        base[0::3], base[1::3] = 0.0, 0.0            # w0 of every filter stays at its fixed value
        vals = {}
        for part in (0, 1):                           # 0: the rho coordinates, 1: the scaled etas
            U = np.empty((self.n_rows, n_s), dtype=complex)
            V = np.empty((self.n_rows, n_s), dtype=complex)
            for m in range(n_s):
                q = base.copy()
                for j in range(nf):
                    q[3 * j + part] = float((m >> j) & 1)
                ure, uim, vre, vim = (np.asarray(a).ravel() for a in self._map_uv(q, self._data_dm))
                U[:, m], V[:, m] = ure + 1j * uim, vre + 1j * vim
            vals[part] = (_moebius(U, nf), _moebius(V, nf))
        (cUr, cVr), (cUe, cVe) = vals[0], vals[1]
        # U(rho, eta) = A(rho) + B(eta) - U(0, 0): the constant is counted once (in A)
        cUe[:, 0] = 0.0
        cVe[:, 0] = 0.0
        return cUr, cUe, cVr, cVe

    def _monomials(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``prod_{j in S} rho_j`` and ``prod_{j in S} eta_j`` for every subset ``S`` (bit ``j`` of
        the column index), shape (2^nf, n_points) each, for points ``Q`` (n_points, n_q)."""
        nf = len(self.filters)
        mr = np.ones((2 ** nf, Q.shape[0]))
        me = np.ones((2 ** nf, Q.shape[0]))
        for m in range(2 ** nf):
            for j in range(nf):
                if (m >> j) & 1:
                    mr[m] *= Q[:, 3 * j]
                    me[m] *= Q[:, 3 * j + 1]
        return mr, me

    @property
    def is_multilinear(self) -> bool:
        """Several filters, every ``w0`` fixed: ``U``, ``V`` are evaluated from their multilinear
        coefficients in (rho) and (eta) (taken from the symbolic row; tested equal to the casadi map)."""
        return self._multi is not None

    @property
    def is_affine(self) -> bool:
        """One filter with fixed ``w0``: ``U``, ``V`` are affine in ``q`` and evaluated as
        ``U0 + JU q`` with the exact Jacobian of the symbolic row (same numbers, no casadi call)."""
        return self._affine is not None

    def uv_jac(self, q: np.ndarray, rows: np.ndarray | None = None):
        """Complex ``U``, ``V`` (n,) and Jacobians ``dU/dq``, ``dV/dq`` (n, n_q) at ``q`` (all rows or ``rows``).

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        rows : ndarray of int, optional
            Row indices (default all rows).
        """
        q = np.asarray(q, dtype=float)
        if self._affine is not None:
            U0, JU, V0, JV = self._affine
            sel = slice(None) if rows is None else np.asarray(rows)
            JUs, JVs = JU[sel], JV[sel]
            return U0[sel] + small_matvec(JUs, q), V0[sel] + small_matvec(JVs, q), JUs, JVs
        if rows is None:
            res = self._map_jac(q, self._data_dm)
            n = self.n_rows
        else:
            rows = np.asarray(rows)
            n = rows.size
            f = self._jac_maps.get(n)
            if f is None:
                f = self._jac_maps.setdefault(n, self.f_row_jac.map(n, "serial"))
            res = f(q, ca.DM(self.row_data[rows].T))
        ure, uim, vre, vim = (np.asarray(a).ravel() for a in res[:4])
        jur, jui, jvr, jvi = (np.asarray(a).reshape(n, self.n_q) for a in res[4:])
        return ure + 1j * uim, vre + 1j * vim, jur + 1j * jui, jvr + 1j * jvi

    def solver(self, name: str, build: Callable[[AxisProblem], Any], given: Any = None) -> Any:
        """The solver ``name`` of this axis, built once by ``build(self)`` and kept for later calls.

        A solver holds compiled problems (casadi ``nlpsol``, the cvxpy problem): building it costs
        more than a solve, so one axis keeps one of each.

        Parameters
        ----------
        name : str
            Which solver (e.g. ``"ipopt"``, ``"cccp"``).
        build : callable
            ``build(axis_problem) -> solver`` when none is kept yet.
        given : solver, optional
            Use this one and keep it instead.
        """
        if given is not None:
            self._solvers[name] = given
        elif name not in self._solvers:
            self._solvers[name] = build(self)
        return self._solvers[name]

    # --- coordinates ------------------------------------------------------------------------
    def q_from_params(self, params: Sequence[Mapping[str, float]]) -> np.ndarray:
        """Problem coordinates from ``[{'rho':, 'eta':, 'freq_hz':}, ...]`` (one dict per filter).

        Parameters
        ----------
        params : sequence of {'rho', 'eta', 'freq_hz'}
            One dict per filter (``freq_hz`` optional: the spec's).
        """
        if len(params) != len(self.filters):
            raise DimensionError(f"axis {self.name!r}: expected {len(self.filters)} filter parameter sets, got {len(params)}")
        q = np.empty(self.n_q)
        for j, (spec, p) in enumerate(zip(self.filters, params)):
            q[3 * j] = p["rho"]
            q[3 * j + 1] = p["eta"] / spec.eta_max if spec.eta_max > 0 else 0.0
            q[3 * j + 2] = 2 * np.pi * p.get("freq_hz", spec.freq_hz)
        return q

    def params_from_q(self, q: np.ndarray) -> list[dict]:
        """``[{'freq_hz':, 'rho':, 'eta':}, ...]`` from problem coordinates.

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        """
        q = np.asarray(q, dtype=float)
        return [{"freq_hz": float(q[3 * j + 2] / (2 * np.pi)), "rho": float(q[3 * j]),
                 "eta": float(q[3 * j + 1] * spec.eta_max)} for j, spec in enumerate(self.filters)]

    def q_start(self) -> np.ndarray:
        """The start point (paper: ``rho = 1e-6``, ``eta = 0``)."""
        return self.q_from_params([{"rho": s.rho_init, "eta": s.eta_init, "freq_hz": s.freq_hz} for s in self.filters])

    def q_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.empty(self.n_q), np.empty(self.n_q)
        for j, s in enumerate(self.filters):
            f0, f1 = s.bounds_hz
            lo[3 * j:3 * j + 3] = (s.rho_min, 0.0, 2 * np.pi * f0)
            hi[3 * j:3 * j + 3] = (s.rho_max, 1.0 if s.eta_max > 0 else 0.0, 2 * np.pi * f1)
        return lo, hi

    def grid_points(self, n_rho: int, n_eta: int, n_freq: int) -> tuple[np.ndarray, tuple[int, int, int]]:
        """One filter: the grid of ``n_rho`` log-spaced rho x ``n_eta`` etas x ``n_freq`` ``w0`` over the bounds (23).

        A coordinate whose bounds coincide (eta with ``eta_max = 0``, a fixed ``w0``) has one value.

        Parameters
        ----------
        n_rho, n_eta, n_freq : int
            Grid points of rho (log-spaced), of the scaled eta and of ``w0`` (linear).

        Returns
        -------
        Q : ndarray (n_points, 3)
            The points, rho slowest, ``w0`` fastest.
        shape : (int, int, int)
            Points per coordinate.
        """
        if len(self.filters) != 1:
            raise SpecificationError(f"axis {self.name!r}: grid_points is for one filter; the axis has "
                                     f"{len(self.filters)} (use random_points)")
        lo, hi = self.q_bounds()
        rho = np.logspace(np.log10(lo[0]), np.log10(hi[0]), n_rho)
        eta = np.linspace(lo[1], hi[1], n_eta if hi[1] > lo[1] else 1)
        w0 = np.linspace(lo[2], hi[2], n_freq if hi[2] > lo[2] else 1)
        R, E, W0 = np.meshgrid(rho, eta, w0, indexing="ij")
        return np.column_stack([R.ravel(), E.ravel(), W0.ravel()]), (rho.size, eta.size, w0.size)

    def random_points(self, n: int, seed: int) -> np.ndarray:
        """The start point, then ``n`` seeded random points within the bounds (23), shape (n + 1, n_q).

        Each rho log-uniform over its bounds (it spans six decades), the scaled eta and ``w0``
        uniform.

        Parameters
        ----------
        n : int
            Random points.
        seed : int
            Seed of ``numpy.random.default_rng``.
        """
        lo, hi = self.q_bounds()
        u = np.random.default_rng(seed).random((n, self.n_q))
        Q = lo + u * (hi - lo)
        for j in range(len(self.filters)):
            Q[:, 3 * j] = np.exp(np.log(lo[3 * j]) + u[:, 3 * j] * (np.log(hi[3 * j]) - np.log(lo[3 * j])))
        return np.vstack([self.q_start()[None, :], Q])

    def start_points(self, n_random: int = 0, seed: int = 0, max_corners: int = 64) -> tuple[np.ndarray, list[str]]:
        """Starts of a multistart: the problem's start, the corners of the box (23) (rho at its
        bounds, eta at 0 and eta_max, a free ``w0`` at its band's ends; at most ``max_corners``),
        then ``n_random`` seeded random points (:meth:`random_points`); with a label for each.

        Parameters
        ----------
        n_random : int
            Random starts.
        seed : int
            Their seed.
        max_corners : int
            At most this many corners (the first in lexicographic order).
        """
        import itertools

        lo, hi = self.q_bounds()
        axes = [sorted({lo[k], hi[k]}) for k in range(self.n_q)]
        corners = [np.array(c) for c in itertools.islice(itertools.product(*axes), max_corners)]
        Q = [self.q_start()] + corners
        labels = ["paper start"] + [f"corner {i}" for i in range(len(corners))]
        if n_random:
            Q += list(self.random_points(n_random, seed)[1:])
            labels += [f"random {i} (seed {seed})" for i in range(n_random)]
        return np.vstack(Q), labels

    def require_within_bounds(self, q: np.ndarray, who: str) -> None:
        """Raise SolverError naming every coordinate of ``q`` outside the bounds (23) (``q_bounds``).

        Solvers clip their answers to the bounds; this is the re-check that they did (IPOPT
        relaxes bounds by ``bound_relax_factor`` while it iterates, and a rho of 1.00000001 is
        refused by ``PeakFilter``).

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        who : str
            The solver, named in the error.
        """
        lo, hi = self.q_bounds()
        q = np.asarray(q, dtype=float)
        if q.shape != lo.shape or not (np.all(q >= lo) and np.all(q <= hi)):
            if q.shape != lo.shape:
                raise SolverError(f"internal: {who} returned {q.shape[0] if q.ndim else 0} coordinates on axis "
                                  f"{self.name!r}; expected {lo.size}")
            names = [f"{n}{j}" for j in range(len(self.filters)) for n in ("rho", "eta/eta_max", "w0_rad_s")]
            bad = [f"{names[i]} = {float(q[i])!r} not in [{float(lo[i])!r}, {float(hi[i])!r}]" for i in range(q.size)
                   if not lo[i] <= q[i] <= hi[i]]
            raise SolverError(f"{who} returned a point outside the bounds (23) on axis {self.name!r}: " + "; ".join(bad))

    # --- exact evaluation --------------------------------------------------------------------
    def row_weights(self, alpha: float) -> np.ndarray:
        """``W_r(alpha) = W0_r + alpha W1_r``, shape (n_rows,).

        Parameters
        ----------
        alpha : float
            Weight scale of the sensitivity rows.
        """
        return self.row_w0 + float(alpha) * self.row_w1

    def uv(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Complex ``U(q)``, ``V(q)`` of every row, shape (n_rows,).

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        """
        if self._affine is not None:
            U0, JU, V0, JV = self._affine
            q = np.asarray(q, dtype=float)
            return U0 + small_matvec(JU, q), V0 + small_matvec(JV, q)
        if self._multi is not None:
            cUr, cUe, cVr, cVe = self._multi
            mr, me = self._monomials(np.asarray(q, dtype=float)[None, :])
            mr, me = mr[:, 0], me[:, 0]
            return (small_matvec(cUr, mr) + small_matvec(cUe, me), small_matvec(cVr, mr) + small_matvec(cVe, me))
        if self._xaffine is not None:
            cU, cV = self._xaffine
            m = self._x_monomials(np.asarray(q, dtype=float)[None, :])[:, 0]
            return small_matvec(cU, m), small_matvec(cV, m)
        ure, uim, vre, vim = (np.asarray(a).ravel() for a in self._map_uv(np.asarray(q, dtype=float), self._data_dm))
        return ure + 1j * uim, vre + 1j * vim

    def ratios(self, q: np.ndarray, alpha: float) -> np.ndarray:
        """Exact constraint ratios ``W |U| / |V|`` per row; feasible means all <= 1.

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        alpha : float
            Weight scale of the sensitivity rows, ``|W_S| = alpha |d|`` (eq. 17).
        """
        U, V = self.uv(q)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = self.row_weights(alpha) * np.abs(U) / np.abs(V)
        return np.where(np.abs(V) > 0, r, np.inf)

    def alpha_star(self, q: np.ndarray) -> tuple[float, bool]:
        """The largest alpha for which ``q`` is feasible, and whether (20)-(21) hold at ``q``.

        Closed form: ``min_r |V_r| / (|d_r| |U_r|)`` over the sensitivity rows (eq. 28 solved for alpha).
        Returns ``(0.0, False)`` when the circle or Gershgorin condition is violated at ``q``.

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates ``(rho_j, eta_j / eta_max_j, w0_j)`` per filter.
        """
        U, V = self.uv(q)
        s = self.stability_rows
        with np.errstate(divide="ignore", invalid="ignore"):
            stab = np.max(self.row_w0[s] * np.abs(U[s]) / np.abs(V[s]), initial=0.0)
            if not stab <= 1.0:
                return 0.0, False
            r = self.sensitivity_rows
            a = np.abs(V[r]) / (self.row_w1[r] * np.abs(U[r]))
        # Rounded down by 1e-12 (relative) so that the exact check passes in floating point.
        return float(np.min(a)) * (1.0 - 1e-12), True

    def check(self, q: np.ndarray, alpha: float) -> ConstraintCheck:
        """Every constraint on the full grid: worst margin ``1 - W|U|/|V|`` per kind and where.

        Parameters
        ----------
        q, alpha : ndarray (n_q,), float
            As in :meth:`ratios`.
        """
        ratio = self.ratios(q, alpha)
        kinds = []
        equations = {c.name: c.equations for c in self.conditions}
        for k, rows in self.kind_rows:
            r = rows[int(np.argmax(ratio[rows]))]
            kinds.append(KindCheck(kind=k, equation=equations[k], worst_margin=float(1.0 - ratio[r]),
                                   worst_freq_hz=float(self.freq_hz[self.row_freq_index[r]]),
                                   worst_variant=self.variants[self.row_variant[r]].name, n_rows=int(rows.size)))
        a_star, stab_ok = self.alpha_star(q)
        return ConstraintCheck(alpha=float(alpha), feasible=bool(np.all(ratio <= 1.0)), kinds=kinds,
                               alpha_star=a_star, stability_ok=stab_ok)

    def margin_profile(self, q: np.ndarray, alpha: float) -> dict[str, np.ndarray]:
        """Exact margin ``1 - W|U|/|V|`` of each constraint kind over the grid, worst over the
        variants; shape (n_freq,) each, NaN where the kind has no row (e.g. outside the band).

        Parameters
        ----------
        q, alpha : ndarray (n_q,), float
            As in :meth:`ratios`.
        """
        ratio = self.ratios(q, alpha)
        out = {c.name: np.full(self.omega.size, np.nan) for c in self.conditions}
        for k, rows in self.kind_rows:
            worst = np.full(self.omega.size, -np.inf)
            np.maximum.at(worst, self.row_freq_index[rows], ratio[rows])
            has = np.isfinite(worst)
            out[k][has] = 1.0 - worst[has]
        return out

    def batch_uv(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``U``, ``V`` for many points: ``Q`` (n_points, n_q) -> complex (n_rows, n_points) each.

        Parameters
        ----------
        Q : ndarray (n_points, n_q)
            Points in problem coordinates.
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if self._affine is not None:
            U0, JU, V0, JV = self._affine
            U = np.repeat(U0[:, None], Q.shape[0], axis=1)
            V = np.repeat(V0[:, None], Q.shape[0], axis=1)
            for k in range(self.n_q):
                U += JU[:, k, None] * Q[None, :, k]
                V += JV[:, k, None] * Q[None, :, k]
            return U, V
        if self._multi is not None:
            cUr, cUe, cVr, cVe = self._multi
            mr, me = self._monomials(Q)
            ein = lambda c, m: np.einsum("ik,kj->ij", c, m)   # noqa: E731 - no BLAS threads
            return ein(cUr, mr) + ein(cUe, me), ein(cVr, mr) + ein(cVe, me)
        if self._xaffine is not None:
            m = self._x_monomials(Q)
            return tuple(np.einsum("ik,kj->ij", c, m) for c in self._xaffine)
        n = Q.shape[0]
        f = self._batch_cache.get(n)
        if f is None:
            f = self._batch_cache.setdefault(n, self.f_row.map(self.n_rows * n, "serial"))
        ure, uim, vre, vim = (np.asarray(a).reshape(n, self.n_rows).T
                              for a in f(np.repeat(Q.T, self.n_rows, axis=1), ca.repmat(self._data_dm, 1, n)))
        return ure + 1j * uim, vre + 1j * vim

    def batch_abs2_uv(self, Q: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``|U|^2``, ``|V|^2`` for many points: ``Q`` (n_points, n_q) -> real (n_rows or len(rows), n_points).

        With one filter and fixed ``w0`` (affine rows) the sums ``U0 + sum_k J_k q_k`` are formed
        in real arithmetic, a coordinate that is the same at every point folded into the
        constant (the numbers equal :meth:`batch_uv`'s; tested). Squares, because ``np.hypot``
        and complex ``abs`` are 5-20x slower than the products, and the rows are scaled to O(1).

        Parameters
        ----------
        Q : ndarray (n_points, n_q)
            Points in problem coordinates.
        rows : ndarray of int, optional
            Row indices (default all rows).
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if self._multi is not None:
            sel = slice(None) if rows is None else np.asarray(rows)
            cUr, cUe, cVr, cVe = (c[sel] for c in self._multi)
            mr, me = self._monomials(Q)
            out = []
            for cr, ce in ((cUr, cUe), (cVr, cVe)):
                re = np.einsum("ik,kj->ij", np.ascontiguousarray(cr.real), mr)
                re += np.einsum("ik,kj->ij", np.ascontiguousarray(ce.real), me)
                im = np.einsum("ik,kj->ij", np.ascontiguousarray(cr.imag), mr)
                im += np.einsum("ik,kj->ij", np.ascontiguousarray(ce.imag), me)
                re *= re
                im *= im
                re += im
                out.append(re)
            return out[0], out[1]
        if self._xaffine is not None:
            sel = slice(None) if rows is None else np.asarray(rows)
            m = self._x_monomials(Q)
            out = []
            for c in self._xaffine:
                re = np.einsum("ik,kj->ij", np.ascontiguousarray(c[sel].real), m)
                im = np.einsum("ik,kj->ij", np.ascontiguousarray(c[sel].imag), m)
                re *= re
                im *= im
                re += im
                out.append(re)
            return out[0], out[1]
        if self._affine is None:
            U, V = self.batch_uv(Q)
            if rows is not None:
                U, V = U[rows], V[rows]
            return U.real ** 2 + U.imag ** 2, V.real ** 2 + V.imag ** 2
        U0, JU, V0, JV = self._affine
        sel = slice(None) if rows is None else np.asarray(rows)
        out = []
        # the coordinates that vary between points; the others are folded into the constant
        varying = [k for k in range(self.n_q) if not np.all(Q[:, k] == Q[0, k])]
        fixed = [k for k in range(self.n_q) if k not in varying]
        P = np.vstack([np.ones(Q.shape[0])] + [Q[:, k] for k in varying])     # (1 + n_varying, n_points)
        out = []
        for A0, J in ((U0[sel], JU[sel]), (V0[sel], JV[sel])):
            base = A0 + (small_matvec(J[:, fixed], Q[0, fixed]) if fixed else 0.0)
            coef = np.column_stack([base] + [J[:, k] for k in varying])        # (n, 1 + n_varying) complex
            # einsum without optimize: numpy's own loop, no BLAS threads (see small_matvec)
            re = np.einsum("ik,kj->ij", np.ascontiguousarray(coef.real), P)
            im = np.einsum("ik,kj->ij", np.ascontiguousarray(coef.imag), P)
            re *= re
            im *= im
            re += im
            out.append(re)
        return out[0], out[1]

    def _point_abs2_uv(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``|U|^2``, ``|V|^2`` of every row at one point of an affine problem, shape (n_rows, 1) each.

        The same numbers as :meth:`batch_abs2_uv` for one point (there every coordinate is
        folded into the constant, ``U0 + J q`` as :meth:`uv` forms it), without slicing the
        Jacobians per row set: a bounded scalar search evaluates single points many times.
        """
        U, V = self.uv(q)
        out = []
        for Z in (U, V):
            re, im = Z.real[:, None] ** 2, Z.imag[:, None] ** 2
            re += im
            out.append(re)
        return out[0], out[1]

    def batch_eval(self, Q: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`alpha_star` for many points and the worst circle/Gershgorin margin.

        Returns ``alpha`` (n_points,), 0 where (20)-(21) fail, and ``stability_margin``
        ``1 - max W|U|/|V|`` over the circle and Gershgorin rows (>= 0: satisfied).

        Parameters
        ----------
        Q : ndarray (n_points, n_q)
            Points in problem coordinates.
        chunk : int
            Points evaluated at a time (memory).
        """
        alpha, stab, _ = self.batch_eval_binding(Q, chunk)
        return alpha, stab

    def batch_eval_binding(self, Q: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`batch_eval` and, per point, the sensitivity row (22) that sets ``alpha_star``.

        Returns ``alpha`` and ``stability_margin`` as :meth:`batch_eval`, and ``binding_row``
        (n_points,) of int: the index (into all rows) of the sensitivity row with the smallest
        ``|V| / (|d| |U|)`` at each point, whether or not (20)-(21) hold there. A search uses
        these rows for :meth:`batch_alpha_bound`.

        Parameters
        ----------
        Q, chunk : ndarray (n_points, n_q), int
            As in :meth:`batch_eval`.
        """
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        s, r = self.stability_rows, self.sensitivity_rows
        alpha = np.empty(Q.shape[0])
        stab = np.empty(Q.shape[0])
        binding = np.empty(Q.shape[0], dtype=int)
        w0s2, w1r2 = self.row_w0[s, None] ** 2, self.row_w1[r, None] ** 2
        for i0 in range(0, Q.shape[0], chunk):
            Qc = Q[i0:i0 + chunk]
            abs2 = self._point_abs2_uv(Qc[0]) if Qc.shape[0] == 1 and self._affine is not None else None
            # in place: the arrays are (rows x points) and fresh from batch_abs2_uv or the fancy index
            with np.errstate(divide="ignore", invalid="ignore"):
                if s.size:
                    aU2, aV2 = (abs2[0][s], abs2[1][s]) if abs2 else self.batch_abs2_uv(Qc, s)
                    aU2 *= w0s2
                    aU2 /= aV2
                    st = np.sqrt(np.max(aU2, axis=0))
                else:
                    st = np.zeros(Qc.shape[0])
                aU2, aV2 = (abs2[0][r], abs2[1][r]) if abs2 else self.batch_abs2_uv(Qc, r)
                aU2 *= w1r2
                aV2 /= aU2                                   # |V|^2 / (|d|^2 |U|^2)
                worst = np.argmin(aV2, axis=0)
                # argmin picks the first NaN (0/0) if there is one, as np.min returns it
                a = np.sqrt(aV2[worst, np.arange(aV2.shape[1])]) * (1.0 - 1e-12)   # rounded down as in alpha_star
            stab[i0:i0 + chunk] = 1.0 - st
            alpha[i0:i0 + chunk] = np.where(st <= 1.0, a, 0.0)
            binding[i0:i0 + chunk] = r[worst]
        return alpha, stab, binding

    def batch_alpha_bound(self, Q: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """An upper bound of :meth:`alpha_star` at many points from some of the sensitivity rows.

        ``min_{r in rows} |V_r| / (|d_r| |U_r|)``: the minimum over fewer rows of (22)/(28) is at
        least the minimum over all of them, and (20)-(21) can only lower ``alpha_star`` to 0.
        A point whose bound lies below a level is proved below it without the other rows.

        Parameters
        ----------
        Q : ndarray (n_points, n_q)
            Points in problem coordinates.
        rows : ndarray of int
            Sensitivity row indices (into all rows, e.g. :meth:`batch_eval_binding`'s).

        Returns
        -------
        ndarray (n_points,)
            The bound (NaN where a row gives 0/0: no bound there).
        """
        rows = np.asarray(rows, dtype=int)
        if rows.size == 0 or not np.all(self.row_alpha[rows]):
            kinds = sorted({self.conditions[k].name for k in self.row_kind[rows].tolist()})
            raise SpecificationError(f"batch_alpha_bound: rows must be a non-empty set of sensitivity rows; got "
                                     f"{rows.size} rows of kinds {kinds}")
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        aU2, aV2 = self.batch_abs2_uv(Q, rows)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.sqrt(np.min(aV2 / (self.row_w1[rows, None] ** 2 * aU2), axis=0))

    def batch_alpha_star(self, Q: np.ndarray, chunk: int = 512) -> np.ndarray:
        """:meth:`alpha_star` for many points (0 where (20)-(21) fail), shape (n_points,).

        Parameters
        ----------
        Q, chunk : ndarray (n_points, n_q), int
            As in :meth:`batch_eval`.
        """
        return self.batch_eval(Q, chunk)[0]

    def loop_with_filters(self, q: np.ndarray, variant: int = 0) -> np.ndarray:
        """``L = P_ii C_i F_i`` on the grid for reporting (divides by ``Fd``: inf at ``w0`` when ``eta = 0``).

        ``F`` is eq. (1) as the controller block :class:`casapeak.controllers.PeakFilter` defines it
        (the one numeric definition; the symbolic row above is its CasADi form, tested equal).

        Parameters
        ----------
        q : ndarray (n_q,)
            Problem coordinates (:meth:`q_from_params`).
        variant : int
            Index of the plant variant whose ``G = P_ii C_i`` is used.
        """
        from casapeak.controllers import PeakFilter

        F = np.ones(self.omega.size, dtype=complex)
        with np.errstate(divide="ignore", invalid="ignore"):
            for p in self.params_from_q(q):
                F = F * PeakFilter(p["freq_hz"], p["rho"], p["eta"]).frequency_response(self.omega)
        return self.variants[variant].loop * F

    def data(self) -> dict[str, Any]:
        """The complete numbers of this axis problem (for export and independent re-checking)."""
        return {
            "name": self.name, "omega_rad_s": self.omega, "sigma": self.sigma, "r_m": self.r_m,
            "disturbance_abs": self.disturbance_abs,
            "variants": [{"name": v.name, "loop": v.loop, "lambda": v.lam, "lambda_unmasked": v.lam_full,
                          "crossover_hz": v.crossover_hz} for v in self.variants],
            "filters": [dataclasses.asdict(f) for f in self.filters],
        }


@dataclass
class KindCheck:
    """Worst row of one constraint kind: ``worst_margin = 1 - max W|U|/|V|`` (>= 0 when satisfied).

    Attributes
    ----------
    kind : str
        ``'circle'``, ``'gershgorin'`` or ``'sensitivity'``.
    equation : str
        Its equations in the paper.
    worst_margin : float
        ``1 - max W|U|/|V|`` over its rows.
    worst_freq_hz : float
        Where, Hz.
    worst_variant : str
        In which plant variant.
    n_rows : int
        Rows of this kind.
    """

    kind: str
    equation: str
    worst_margin: float
    worst_freq_hz: float
    worst_variant: str
    n_rows: int


@dataclass
class ConstraintCheck:
    """The exact constraints (20)-(22) on the full grid at one design point.

    Attributes
    ----------
    alpha : float
        The alpha checked.
    feasible : bool
        Every row holds.
    kinds : list of KindCheck
        Worst row per kind.
    alpha_star : float
        Largest alpha the point supports (eq. 28 solved for alpha).
    stability_ok : bool
        (20)-(21) hold at the point.
    """

    alpha: float
    feasible: bool
    kinds: list[KindCheck] = field(default_factory=list)
    alpha_star: float = float("nan")
    stability_ok: bool = False

    def worst(self, kind: str) -> KindCheck:
        """The :class:`KindCheck` of one kind; KeyError naming the kinds there are.

        Parameters
        ----------
        kind : str
            A constraint kind (:data:`KINDS`).
        """
        for k in self.kinds:
            if k.kind == kind:
                return k
        raise KeyError(f"no constraint of kind {kind!r}; kinds are {[k.kind for k in self.kinds]}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# --- building from FRDs -----------------------------------------------------------------------------
def _as_list(x):
    return list(x) if isinstance(x, (list, tuple)) else [x]


def _controller_frd(c, omega: np.ndarray) -> FRD:
    if isinstance(c, FRD):
        return c
    if hasattr(c, "frd"):
        return c.frd(omega)
    raise DimensionError(f"controllers must be an FRD or a ControllerSet (with .frd(omega)); got {type(c).__name__}")


class DesignProblem:
    """The whole design: plants, fixed controllers, disturbance magnitudes, filters per axis.

    Parameters
    ----------
    plants : FRD or sequence of FRD
        Square ``n x n`` plant FRD(s) on the design grid; several = plant variants that must all
        satisfy the constraints. Output ``i`` and input ``i`` belong to axis ``i``.
    controllers : FRD, ControllerSet, or a sequence (one per plant)
        The fixed decentralised controllers ``C`` (diagonal ``n x n``).
    disturbance_abs : mapping axis -> ndarray (n_freq,), ndarray (n_axes, n_freq), or DisturbanceSpectrum
        ``|d_i|`` on the design grid (see ``casapeak.spectrum.disturbance_spectrum``).
    filters : mapping axis -> PeakFilterSpec or list of PeakFilterSpec
        The axes to design and their filters; other axes keep ``F = 1``.
    settings : DesignSettings
    crossover_hz : mapping axis -> float, optional
        Gain crossover per axis without peak filter (overrides the computation from the loop).
    metadata : mapping, optional
        Provenance kept with the problem (FMU hash, operating point, ...).
    conditions : sequence of Condition, optional
        The conditions of every axis problem (default :data:`casapeak.design.conditions.CONDITIONS`).
    """

    def __init__(self, plants, controllers, disturbance_abs, filters: Mapping[str, Any],
                 settings: DesignSettings | None = None, crossover_hz: Mapping[str, float] | None = None,
                 metadata: Mapping[str, Any] | None = None, conditions: Sequence[Condition] | None = None):
        self.conditions = frequency_conditions(conditions)
        self.settings = settings or DesignSettings()
        self.settings.check()
        self.plants = _as_list(plants)
        if not self.plants or not all(isinstance(p, FRD) for p in self.plants):
            raise DimensionError(f"plants must be an FRD or a list of FRDs; got {type(plants).__name__}")
        omega = self.plants[0].omega
        for p in self.plants:
            p._require_square("design plant")
            p._check_grid_match(self.plants[0], "plant variants")
            if p.shape != self.plants[0].shape:
                raise DimensionError(f"plant variants must have the same shape; got {p.shape} and {self.plants[0].shape}")
        cons = _as_list(controllers)
        if len(cons) == 1:
            cons = cons * len(self.plants)
        if len(cons) != len(self.plants):
            raise DimensionError(f"give one controller set or one per plant variant ({len(self.plants)}); got {len(cons)}")
        self.controllers = [_controller_frd(c, omega) for c in cons]
        n = self.plants[0].shape[0]
        for c in self.controllers:
            c._check_grid_match(self.plants[0], "controllers vs plant")
            if c.shape != (n, n):
                raise DimensionError(f"controllers must be {n}x{n} like the plant; got {c.shape[0]}x{c.shape[1]}")
        self.omega = omega
        self.axis_names = list(self.plants[0].outputs)
        self.sigma, self.r_m = circle_condition(self.settings.gm_db, self.settings.pm_deg)
        self.metadata = dict(metadata or {})

        d = disturbance_abs
        if hasattr(d, "as_mapping") and hasattr(d, "omega_rad_s"):   # a spectrum.DisturbanceSpectrum
            if d.omega_rad_s.shape != omega.shape or not np.allclose(d.omega_rad_s, omega, rtol=1e-12):
                raise DimensionError("the disturbance spectrum is on another grid than the plant; map it onto "
                                     f"the plant's grid ({omega.size} points) with disturbance_spectrum(spec, S)")
            d = d.as_mapping()
        if isinstance(d, Mapping):
            d_map = {str(k): np.asarray(v) for k, v in d.items()}
        else:
            arr = np.asarray(d)
            if arr.ndim != 2 or arr.shape != (n, omega.size):
                raise DimensionError(f"disturbance_abs must be a mapping axis -> (n_freq,) or an array "
                                     f"({n}, {omega.size}); got shape {arr.shape}")
            d_map = {name: arr[i] for i, name in enumerate(self.axis_names)}
        if not filters:
            raise SpecificationError("no axis to design: filters is empty; expected e.g. {'x': PeakFilterSpec(6.67)}")
        self.filters = {}
        for axis, fl in filters.items():
            if axis not in self.axis_names:
                raise SpecificationError(f"filters name axis {axis!r}, which is not a plant output; axes are {self.axis_names}")
            fl = _as_list(fl)
            if not all(isinstance(f, PeakFilterSpec) for f in fl):
                raise SpecificationError(f"filters[{axis!r}] must be PeakFilterSpec or a list of them")
            if axis not in d_map:
                raise SpecificationError(f"no disturbance spectrum for axis {axis!r}; have {sorted(d_map)}")
            self.filters[axis] = fl
        self.disturbance_abs = d_map
        self.crossover_override = dict(crossover_hz or {})
        self._axes: dict[str, AxisProblem] = {}

    @property
    def design_axes(self) -> list[str]:
        return list(self.filters)

    def _variant(self, axis: str, v: int) -> Variant:
        from casapeak.margins import interaction_index, loop_margins

        i = self.axis_names.index(axis)
        P, C = self.plants[v], self.controllers[v]
        loop = P.response[i, i, :] * C.response[i, i, :]
        if axis in self.crossover_override:
            fc = float(self.crossover_override[axis])
        else:
            fc = float(loop_margins(loop, self.omega).crossover_hz)
        if not np.isfinite(fc) or fc <= 0:
            raise SpecificationError(f"axis {axis!r}, variant {v}: no gain crossover found for the loop without "
                                     f"peak filter (got {fc!r}); give crossover_hz={{'{axis}': ...}}")
        lam_full = np.asarray(interaction_index(P), dtype=float) if P.shape[0] > 1 else np.zeros(self.omega.size)
        f = self.omega / (2 * np.pi)
        lo, hi = self.settings.band_factors
        lam = np.where((f >= lo * fc) & (f < hi * fc), lam_full, 0.0)
        return Variant(name=str(P.metadata.get("variant", f"plant{v}")), loop=loop, lam=lam, lam_full=lam_full,
                       crossover_hz=fc)

    def axis(self, name: str) -> AxisProblem:
        """The (cached) symbolic problem of one axis.

        Parameters
        ----------
        name : str
            A designed axis.
        """
        if name not in self.filters:
            raise SpecificationError(f"axis {name!r} is not designed; designed axes are {self.design_axes}")
        if name not in self._axes:
            variants = [self._variant(name, v) for v in range(len(self.plants))]
            self._axes[name] = AxisProblem(name, self.omega, variants, self.disturbance_abs[name],
                                           self.filters[name], self.settings, self.sigma, self.r_m,
                                           conditions=self.conditions)
        return self._axes[name]
