"""The linearised multi-axis closed loop: plant, loop delay, fixed controllers and peak filters.

- :func:`closed_loop` builds the continuous closed loop (delay as a Pade approximation) and its
  poles; :func:`check_closed_loop_stable` raises before a long simulation of an unstable loop.
- :func:`error_filter` realises paper eq. (30), ``T = (I + P F C)^-1 (I + P C)``, the map from the
  error measured without peak filters to the error with them, and :func:`apply_error_filter`
  runs a measured error record through it (with the filter's build-up transient from rest).
- :func:`discrete_closed_loop` is the sampled loop (ZOH plant, Tustin controllers, a
  computation delay of whole samples): an independent check of the ``LOOP_DELAY_S`` model.

Conventions: ``e = r - y``; the controller output ``u = C F e`` (plus an additive command input)
passes the loop delay and drives the plant's control inputs; the plant's other inputs
(floor vibration, disturbance forces) stay inputs of the closed loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from casapeak.controllers import statespace
from casapeak.controllers.axis import ControllerSet, DiscreteControllerSet
from casapeak.docstrings import shared_parameters
from casapeak.exceptions import DataError, DimensionError, InstabilityError, SpecificationError

__all__ = ["unseen_zero_modes", "LOOP_DELAY_S", "SAMPLE_RATE_HZ", "pade_coefficients", "pade_delay", "ClosedLoop", "closed_loop",
           "check_closed_loop_stable", "zoh", "DiscreteClosedLoop", "discrete_closed_loop",
           "discrete_loop_response", "error_filter", "foh_discretise", "apply_error_filter"]

#: Loop delay of the 10 kHz digital loop: one sample of computation delay (100 us) plus the
#: zero-order hold's half sample (50 us). Used as the FRD input delay ``e^{-s tau}``.
LOOP_DELAY_S = 150e-6

#: Sample rate the default loop runs at, Hz.
SAMPLE_RATE_HZ = 10_000.0


# Parameter texts shared by the loop functions' docstrings (casapeak.docstrings), written once.
_PLANT_ABCD = """\
plant_abcd : dict, object or tuple
    ``A, B, C, D`` (+ ``inputs``/``outputs`` names) of the linear plant, e.g.
    ``fmus.stage_model.linear_model()``, or a tuple ``(A, B, C, D)``."""
_CONTROLLERS = """\
controllers : ControllerSet
    The fixed controllers, one per axis."""
_PLANT_AND_CONTROLLERS = _PLANT_ABCD + "\n" + _CONTROLLERS
_FILTERS_IN_SERIES = """\
filters : dict axis -> list of PeakFilter, optional
    Appended in series to the axis controllers (``C_i F_i``)."""
_PEAK_FILTERS = """\
filters : dict axis -> list of PeakFilter
    The peak filters (at least one axis)."""
_LOOP_DELAY = """\
delay_s : float, optional
    Loop delay at each plant control input, s (default :data:`LOOP_DELAY_S`).
pade_order : int, optional
    Order of its Pade approximation, 0..10 (0: no delay)."""
_PLANT_CHANNELS = """\
control_inputs, measured_outputs : sequence of str (or int), optional
    Plant input/output names in axis order; default: outputs named like the axes and inputs
    named ``F_<axis>`` / ``T_<q>`` (for ``theta_<q>``), else the first ``n_axes`` of each."""
_DIGITAL_LOOP = """\
sample_rate_hz : float, optional
    Sample rate of the digital loop, Hz (default :data:`SAMPLE_RATE_HZ`).
delay_samples : int, optional
    Computation delay, whole samples (>= 0)."""


# --- the plant --------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Plant:
    A: np.ndarray
    B_u: np.ndarray      # control inputs (n_states, n_axes), in axis order
    B_w: np.ndarray      # other inputs
    C: np.ndarray        # measured outputs (n_axes, n_states), in axis order
    D_u: np.ndarray
    D_w: np.ndarray
    control_inputs: tuple
    outputs: tuple
    other_inputs: tuple


def _get(obj, key):
    if isinstance(obj, Mapping):
        return obj.get(key)
    return getattr(obj, key, None)


def _plant(plant_abcd, axes: Sequence[str], control_inputs=None, measured_outputs=None) -> _Plant:
    """Pick the control inputs and measured outputs of a plant in axis order.

    ``plant_abcd``: a dict / object with ``A, B, C, D`` (and optionally ``inputs``, ``outputs``
    name lists, as ``fmus.stage_model.linear_model`` and ``casapeak.fmu`` give), or a tuple
    ``(A, B, C, D)``. Defaults: outputs named like the axes, inputs named like the stage's
    commands (``F_x`` for ``x``, ``T_z`` for ``theta_z``); without such names the first
    ``n_axes`` inputs and outputs, in axis order.
    """
    if isinstance(plant_abcd, (tuple, list)):
        if len(plant_abcd) != 4:
            raise DimensionError(f"plant_abcd as a tuple must be (A, B, C, D); got {len(plant_abcd)} items")
        A, B, C, D = plant_abcd
        in_names = out_names = None
    else:
        A, B, C, D = (_get(plant_abcd, k) for k in "ABCD")
        if any(m is None for m in (A, B, C, D)):
            raise DimensionError("plant_abcd must have A, B, C, D (a dict, an object with attributes, or a tuple)")
        in_names, out_names = _get(plant_abcd, "inputs"), _get(plant_abcd, "outputs")
    A, B, C, D = statespace.as_ss(A, B, C, D)
    for name, m in zip("ABCD", (A, B, C, D)):
        if not np.all(np.isfinite(m)):
            raise DataError(f"plant matrix {name} has NaN/inf entries")
    n = len(axes)
    n_in, n_out = B.shape[1], C.shape[0]
    in_names = [f"u{i}" for i in range(n_in)] if in_names is None else list(in_names)
    out_names = [f"y{i}" for i in range(n_out)] if out_names is None else list(out_names)
    if len(in_names) != n_in or len(out_names) != n_out:
        raise DimensionError(f"plant names do not fit the matrices: {len(in_names)} input names for {n_in} inputs, "
                             f"{len(out_names)} output names for {n_out} outputs")

    def pick(names, given, default, what):
        if given is None:
            given = list(axes) if what == "output" and all(a in names for a in axes) else default
        given = list(given)
        if len(given) != n:
            raise DimensionError(f"need {n} {what}s, one per axis {list(axes)}; got {given}")
        idx = []
        for g in given:
            if isinstance(g, (int, np.integer)):
                idx.append(int(g))
            elif g in names:
                idx.append(names.index(g))
            else:
                raise SpecificationError(f"plant has no {what} {g!r}; its {what}s are {names}")
        if len(set(idx)) != n or not all(0 <= i < len(names) for i in idx):
            raise SpecificationError(f"the {what}s for axes {list(axes)} must be {n} different plant {what}s "
                                     f"out of {names}; got {given}")
        return idx

    if n_in < n or n_out < n:
        raise DimensionError(f"the plant has {n_in} inputs and {n_out} outputs; the controllers need {n} of each "
                             f"(axes {list(axes)})")
    if control_inputs is None:
        # the stage's naming (F_x, F_y, F_z for translations, T_z for theta_z, ...) when present
        by_name = [("T_" + a[len("theta_"):]) if a.startswith("theta_") else "F_" + a for a in axes]
        if all(b in in_names for b in by_name):
            control_inputs = by_name
    iu = pick(in_names, control_inputs, list(range(n)), "input")
    iy = pick(out_names, measured_outputs, list(range(n)), "output")
    iw = [i for i in range(n_in) if i not in iu]
    return _Plant(A, B[:, iu], B[:, iw], C[iy, :], D[np.ix_(iy, iu)], D[np.ix_(iy, iw)],
                  tuple(in_names[i] for i in iu), tuple(out_names[i] for i in iy), tuple(in_names[i] for i in iw))


def pade_coefficients(delay_s: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of the diagonal ``[n/n]`` Pade approximation of ``e^{-s delay_s}``.

    Highest power first, ``den`` monic: ``den = sum_k c_k (tau s)^k``, ``num = sum_k (-1)^k c_k (tau s)^k``
    with ``c_k = (2n-k)! n! / ((2n)! k! (n-k)!)`` (Baker & Graves-Morris, Pade Approximants, eq. 1.2.8;
    the formula of python-control's ``pade``, equal to it to rounding, ``tests/test_loop.py``). The
    ``c_k`` are exact rationals here; python-control itself is not imported for it: it costs 0.36 s of
    the main job's import (``python -X importtime``), and nothing else of the job needs it.

    Parameters
    ----------
    delay_s : float
        The delay ``tau`` [s], > 0.
    order : int
        ``n``, the degree of numerator and denominator (>= 1).
    """
    from fractions import Fraction

    n, tau = int(order), float(delay_s)
    c = [Fraction(math.factorial(2 * n - k) * math.factorial(n), math.factorial(2 * n) * math.factorial(k)
                  * math.factorial(n - k)) for k in range(n + 1)]
    den = np.array([float(c[k]) * tau ** k for k in range(n, -1, -1)])
    num = np.array([float(c[k]) * (-tau) ** k for k in range(n, -1, -1)])
    return num / den[0], den / den[0]


def pade_delay(delay_s: float, order: int) -> statespace.StateSpace:
    """SISO Pade approximation of ``e^{-s delay_s}`` of ``order``, as state space.

    Parameters
    ----------
    delay_s : float
        The delay, s (>= 0; 0 gives the unit gain).
    order : int
        Pade order, 0..10 (0 gives the unit gain).

    Returns
    -------
    (A, B, C, D)
        A realisation with ``order`` states (A in 1/s).

    Raises
    ------
    SpecificationError
        For a negative or non-finite delay or an order outside 0..10.
    """
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise SpecificationError(f"delay_s must be >= 0 seconds; got {delay_s!r}")
    if not (isinstance(order, (int, np.integer)) and 0 <= order <= 10):
        raise SpecificationError(f"pade_order must be an integer in 0..10; got {order!r}")
    if delay_s == 0 or order == 0:
        return statespace.static_gain(1.0)
    # Realised for a unit delay and then time-scaled, H(s) = H_1(s tau) = C (s I - A/tau)^-1 B/tau + D:
    # the companion matrix of the tau-delay itself holds 120/tau^3 = 3.6e13 next to 1 (order 3,
    # 150 us), and a one-ulp change of its coefficients moved the time-domain error filter
    # (apply_error_filter) by 1e-5 relative; the scaled one has entries of order 1 to 1e2.
    A, B, C, D = statespace.tf_to_ss(*pade_coefficients(1.0, order))
    return A / delay_s, B / delay_s, C, D


# --- the closed loop --------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosedLoop:
    """A continuous closed loop ``x' = A x + B v``, ``z = C x + D v``.

    Attributes
    ----------
    A, B, C, D : ndarray
        The closed loop's state-space matrices (A in 1/s).
    inputs : tuple of str
        ``r_<axis>`` (setpoint), ``du_<axis>`` (added to the controller output, before the delay),
        then the plant's other inputs by name.
    outputs : tuple of str
        ``e_<axis>`` (error), ``y_<axis>`` (measured position), ``u_<axis>`` (controller output
        before the delay, without the added command).
    poles : ndarray of complex
        Eigenvalues of ``A`` (rad/s).
    axes : tuple of str
        The loop axes, in controller order.
    delay_s, pade_order : float, int
        The loop delay (s) and the order of its Pade approximation.
    unseen : ndarray of bool or None
        Mask of the poles at 0 whose modes the measured outputs do not see
        (:func:`unseen_zero_modes`); stability is judged without them.
    """

    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    C: np.ndarray = field(repr=False)
    D: np.ndarray = field(repr=False)
    inputs: tuple
    outputs: tuple
    poles: np.ndarray = field(repr=False)
    axes: tuple
    delay_s: float
    pade_order: int
    #: Poles at 0 whose modes the measured outputs do not see (a free inertia's angle under a speed
    #: loop): they neither grow nor reach the error, so stability is judged without them.
    unseen: np.ndarray | None = field(default=None, repr=False)

    @property
    def _judged(self) -> np.ndarray:
        return self.poles if self.unseen is None else self.poles[~self.unseen]

    @property
    def max_real_part(self) -> float:
        """Largest real part of the poles (those at 0 the outputs do not see left out), 1/s (< 0 for a
        stable loop)."""
        judged = self._judged
        return float(np.max(judged.real)) if judged.size else -math.inf

    @property
    def is_stable(self) -> bool:
        """Whether every judged pole has a negative real part."""
        return bool(self.max_real_part < 0.0)

    def unstable_poles(self) -> np.ndarray:
        """The judged poles with real part >= 0, rad/s."""
        judged = self._judged
        return judged[judged.real >= 0.0]

    def pole_table(self, poles=None) -> list[tuple[float, float, float]]:
        """``(frequency_hz, damping, real_part_1_s)`` per pole (one per conjugate pair).

        Parameters
        ----------
        poles : array_like of complex, optional
            The poles to tabulate, rad/s (default all of :attr:`poles`); those with negative
            imaginary part are left out (their conjugates stand for them).
        """
        p = self.poles if poles is None else np.asarray(poles)
        p = p[p.imag >= 0]
        out = []
        for lam in p:
            wn = abs(lam)
            out.append((wn / (2 * math.pi), (-lam.real / wn) if wn > 0 else 1.0, float(lam.real)))
        return out

    def frd(self, omega, outputs: Sequence[str] | None = None, inputs: Sequence[str] | None = None):
        """The closed loop (or a selection of it) as a ``casapeak.frd.FRD`` on ``omega`` (rad/s).

        Parameters
        ----------
        omega : array_like
            Frequencies, rad/s (1-D, strictly increasing).
        outputs, inputs : sequence of str, optional
            Names of :attr:`outputs` / :attr:`inputs` to keep (default all).
        """
        from casapeak.frd import FRD

        f = FRD.from_state_space(self.A, self.B, self.C, self.D, omega, inputs=self.inputs, outputs=self.outputs)
        if outputs is None and inputs is None:
            return f
        return f.select(outputs=outputs, inputs=inputs)


def _controllers_with_filters(controllers: ControllerSet, filters) -> ControllerSet:
    if not isinstance(controllers, ControllerSet):
        raise SpecificationError(f"controllers must be a casapeak.controllers.ControllerSet; got "
                                 f"{type(controllers).__name__}")
    return controllers.with_filters(filters)


def _loop_matrices(plant: _Plant, K: statespace.StateSpace, Dl: statespace.StateSpace):
    """Close ``e = r - y``, ``u_p = Delay(K e + v)`` around the plant.

    Returns ``(A, B, C, D)`` with inputs ``[r, v, w]`` and outputs ``[e, y, u]``.
    """
    n = plant.C.shape[0]
    Ak, Bk, Ck, Dk = K
    Ad, Bd, Cd, Dd = Dl
    Ap, Bu, Bw, Cp, Du, Dw = plant.A, plant.B_u, plant.B_w, plant.C, plant.D_u, plant.D_w
    nw = Bw.shape[1]
    nk, nd, nxp = Ak.shape[0], Ad.shape[0], Ap.shape[0]
    N = nk + nd + nxp
    # open loop in x = [xk, xd, xp], with e treated as an input:
    #   u   = Ck xk + Dk e                       (controller output)
    #   up  = Cd xd + Dd (u + v)                 (delayed command)
    #   y   = Cp xp + Du up + Dw w
    ix = slice(0, nk), slice(nk, nk + nd), slice(nk + nd, N)
    # y = Y_x x + Y_e e + Y_v v + Y_w w
    Up_x = np.zeros((n, N))
    Up_x[:, ix[0]] = Dd @ Ck
    Up_x[:, ix[1]] = Cd
    Up_e, Up_v = Dd @ Dk, Dd
    Y_x = Du @ Up_x
    Y_x[:, ix[2]] += Cp
    Y_e, Y_v, Y_w = Du @ Up_e, Du @ Up_v, Dw
    # close e = r - y  ->  (I + Y_e) e = r - Y_x x - Y_v v - Y_w w
    M = np.eye(n) + Y_e
    try:
        Mi = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        raise InstabilityError("the loop has an algebraic loop I + D_plant D_controller that is singular") from None
    E_x, E_r, E_v, E_w = -Mi @ Y_x, Mi, -Mi @ Y_v, -Mi @ Y_w
    # state equations
    A = np.zeros((N, N))
    Bm = np.zeros((N, 2 * n + nw))
    r_, v_, w_ = slice(0, n), slice(n, 2 * n), slice(2 * n, 2 * n + nw)
    # xk' = Ak xk + Bk e
    A[ix[0], :] += Bk @ E_x
    A[ix[0], ix[0]] += Ak
    Bm[ix[0], r_] = Bk @ E_r
    Bm[ix[0], v_] = Bk @ E_v
    Bm[ix[0], w_] = Bk @ E_w
    # u = Ck xk + Dk e
    U_x = Dk @ E_x
    U_x[:, ix[0]] += Ck
    U_r, U_v, U_w = Dk @ E_r, Dk @ E_v, Dk @ E_w
    # xd' = Ad xd + Bd (u + v)
    A[ix[1], :] += Bd @ U_x
    A[ix[1], ix[1]] += Ad
    Bm[ix[1], r_] = Bd @ U_r
    Bm[ix[1], v_] = Bd @ (U_v + np.eye(n))
    Bm[ix[1], w_] = Bd @ U_w
    # up = Cd xd + Dd (u + v)
    UP_x = Dd @ U_x
    UP_x[:, ix[1]] += Cd
    UP_r, UP_v, UP_w = Dd @ U_r, Dd @ (U_v + np.eye(n)), Dd @ U_w
    # xp' = Ap xp + Bu up + Bw w
    A[ix[2], :] += Bu @ UP_x
    A[ix[2], ix[2]] += Ap
    Bm[ix[2], r_] = Bu @ UP_r
    Bm[ix[2], v_] = Bu @ UP_v
    Bm[ix[2], w_] = Bu @ UP_w + Bw
    # outputs e, y, u
    Y_xc = Y_x + Y_e @ E_x
    Cm = np.vstack([E_x, Y_xc, U_x])
    Dm = np.vstack([np.hstack([E_r, E_v, E_w]),
                    np.hstack([Y_e @ E_r, Y_v + Y_e @ E_v, Y_w + Y_e @ E_w]),
                    np.hstack([U_r, U_v, U_w])])
    return A, Bm, Cm, Dm


@shared_parameters(plant_and_controllers=_PLANT_AND_CONTROLLERS, filters=_FILTERS_IN_SERIES,
                   loop_delay=_LOOP_DELAY, plant_channels=_PLANT_CHANNELS)
def closed_loop(plant_abcd, controllers: ControllerSet, filters: Mapping[str, Sequence] | None = None,
                delay_s: float = LOOP_DELAY_S, pade_order: int = 3, control_inputs: Sequence[str] | None = None,
                measured_outputs: Sequence[str] | None = None) -> ClosedLoop:
    """The continuous closed loop of the plant with the controllers (and peak filters).

    Parameters
    ----------
    {{plant_and_controllers}}
    {{filters}}
    {{loop_delay}}
    {{plant_channels}}

    Returns
    -------
    ClosedLoop

    Raises
    ------
    SpecificationError
        If ``controllers`` is not a ControllerSet, a named input or output is not the plant's, or
        the delay or Pade order is out of range.
    DimensionError, DataError
        If the plant's matrices do not fit or hold NaN/inf.
    InstabilityError
        If the loop's algebraic part ``I + D_plant D_controller`` is singular.
    """
    cs = _controllers_with_filters(controllers, filters)
    axes = cs.axis_order
    plant = _plant(plant_abcd, axes, control_inputs, measured_outputs)
    K = cs.state_space()
    Dl = statespace.block_diag([pade_delay(delay_s, pade_order)] * len(axes))
    A, B, C, D = _loop_matrices(plant, K, Dl)
    if A.size:
        poles, vecs = np.linalg.eig(A)
        measured = C[len(axes):2 * len(axes)]   # the y_<axis> rows
        unseen = unseen_zero_modes(poles, vecs, measured, np.linalg.norm(A, np.inf))
    else:
        poles, unseen = np.zeros(0, dtype=complex), np.zeros(0, dtype=bool)
    inputs = tuple(f"r_{a}" for a in axes) + tuple(f"du_{a}" for a in axes) + plant.other_inputs
    outputs = tuple(f"e_{a}" for a in axes) + tuple(f"y_{a}" for a in axes) + tuple(f"u_{a}" for a in axes)
    return ClosedLoop(A, B, C, D, inputs, outputs, poles, axes, float(delay_s), int(pade_order), unseen)


def unseen_zero_modes(poles: np.ndarray, vecs: np.ndarray, C_measured: np.ndarray, scale: float,
                      rtol: float = 1e-10) -> np.ndarray:
    """Mask of poles at 0 (``|lambda| <= rtol max(1, scale)``) whose modes ``C_measured`` does not
    see (PBH test: ``C v = 0``, to ``1e-9`` of ``|C| |v|``).

    Parameters
    ----------
    poles : ndarray of complex (n,)
    vecs : ndarray (n, n)
        Right eigenvectors, one column per pole.
    C_measured : ndarray (p, n)
        Rows of the measured outputs.
    scale : float
        A norm of the matrix the poles belong to, 1/s.
    rtol : float
        Relative size of a pole counted as 0.
    """
    at_zero = np.abs(poles) <= rtol * max(1.0, float(scale))
    if not at_zero.any():
        return at_zero
    seen = np.linalg.norm(C_measured @ vecs, axis=0)
    limit = 1e-9 * max(float(np.linalg.norm(C_measured)), 1e-300) * np.linalg.norm(vecs, axis=0)
    return at_zero & (seen <= limit)


def _describe_poles(cl: ClosedLoop, poles) -> str:
    rows = cl.pole_table(poles)
    return "; ".join(f"{f:.4g} Hz, damping {z:+.3g} (real part {re:+.3g} 1/s)" for f, z, re in rows)


@shared_parameters(plant_and_controllers=_PLANT_AND_CONTROLLERS, filters=_FILTERS_IN_SERIES,
                   loop_delay=_LOOP_DELAY)
def check_closed_loop_stable(plant_abcd, controllers: ControllerSet, filters=None, delay_s: float = LOOP_DELAY_S,
                             pade_order: int = 3, **kwargs) -> ClosedLoop:
    """Return the closed loop if stable; else raise ``InstabilityError`` naming the unstable poles.

    Call before a long simulation. ``kwargs`` go to :func:`closed_loop`.

    Parameters
    ----------
    {{plant_and_controllers}}
    {{filters}}
    {{loop_delay}}

    Raises
    ------
    InstabilityError
        If a judged pole has real part >= 0 (each named with its frequency and damping).
    """
    cl = closed_loop(plant_abcd, controllers, filters, delay_s, pade_order, **kwargs)
    if not cl.is_stable:
        bad = cl.unstable_poles()
        raise InstabilityError(
            f"the closed loop with {'peak filters on ' + str(sorted(filters)) if filters else 'no peak filter'} "
            f"and a {delay_s * 1e6:g} us delay (Pade {pade_order}) is unstable: {bad.size} pole(s) with real "
            f"part >= 0: {_describe_poles(cl, bad)}. Lower the controller gain / crossover, retune the filter "
            "(smaller rho or a lower peak gain) or check the plant's sign and units")
    return cl


# --- discrete closed loop -------------------------------------------------------------------
def zoh(sys: statespace.StateSpace, sample_rate_hz: float) -> statespace.StateSpace:
    """Exact zero-order-hold discretisation of a continuous ``(A, B, C, D)`` (``scipy.signal.cont2discrete``).

    Parameters
    ----------
    sys : (A, B, C, D)
        The continuous system (A in 1/s).
    sample_rate_hz : float
        Sample rate, Hz (period ``1 / sample_rate_hz`` s).
    """
    from scipy.signal import cont2discrete  # here, not at import: the plant stage imports this module

    Ad, Bd, Cd, Dd, _ = cont2discrete(sys, 1.0 / sample_rate_hz, method="zoh")
    return Ad, Bd, Cd, Dd


@dataclass(frozen=True)
class DiscreteClosedLoop:
    """Sampled closed loop; ``poles`` are eigenvalues in the z-plane.

    Attributes
    ----------
    A : ndarray
        State matrix of the loop, per sample: plant, controller and delay-line states.
    poles : ndarray of complex
        Eigenvalues of ``A`` (z-plane; stable inside the unit circle).
    sample_rate_hz : float
        Sample rate, Hz.
    delay_samples : int
        Computation delay, samples.
    B_command, C_output, U_command : ndarray or None
        ``x+ = A x + B_command r``, ``y = C_output x``, ``command = U_command x + r`` for an
        additive command input ``r``.
    """

    A: np.ndarray = field(repr=False)
    poles: np.ndarray = field(repr=False)
    sample_rate_hz: float
    delay_samples: int
    #: x+ = A x + B_command r, y = C_output x, command = U_command x + r, for an additive command
    #: input r (feedforward, excitation) and deviations from the operating point.
    B_command: np.ndarray | None = field(default=None, repr=False)
    C_output: np.ndarray | None = field(default=None, repr=False)
    U_command: np.ndarray | None = field(default=None, repr=False)

    @property
    def max_pole_magnitude(self) -> float:
        """Largest ``|z|`` of the poles (0 without states)."""
        return float(np.max(np.abs(self.poles))) if self.poles.size else 0.0

    @property
    def is_stable(self) -> bool:
        """Whether every pole is inside the unit circle."""
        return bool(self.max_pole_magnitude < 1.0)

    def continuous_equivalent_poles(self) -> np.ndarray:
        """``log(z) fs`` of each pole, 1/s (for frequency and damping)."""
        return np.log(self.poles.astype(complex)) * self.sample_rate_hz


@shared_parameters(plant_abcd=_PLANT_ABCD, digital_loop=_DIGITAL_LOOP, plant_channels=_PLANT_CHANNELS)
def discrete_closed_loop(plant_abcd, controllers: ControllerSet, sample_rate_hz: float = SAMPLE_RATE_HZ,
                         filters=None, delay_samples: int = 1, control_inputs=None,
                         measured_outputs=None) -> DiscreteClosedLoop:
    """The digital loop: plant sampled with a ZOH, Tustin controllers, ``delay_samples`` of
    computation delay (the command computed from sample k is applied at sample k + delay).

    With one sample of computation delay and the ZOH this is the loop that ``LOOP_DELAY_S``
    approximates in continuous time. ``controllers`` may also be a
    :class:`~casapeak.controllers.axis.DiscreteControllerSet` already at ``sample_rate_hz`` (with
    any filters in it), as the sample loop of :mod:`casapeak.scan.simulate` runs it.

    Parameters
    ----------
    {{plant_abcd}}
    controllers : ControllerSet or DiscreteControllerSet
        The controllers (continuous ones are discretised by Tustin at ``sample_rate_hz``).
    {{digital_loop}}
    filters : dict axis -> list of PeakFilter, optional
        Appended in series to the axis controllers; not with a DiscreteControllerSet.
    {{plant_channels}}

    Raises
    ------
    SpecificationError
        For filters with a DiscreteControllerSet, one at another sample rate, a negative or
        non-integer delay, or a plant with direct feedthrough from its control inputs.
    """
    if isinstance(controllers, DiscreteControllerSet):
        if filters:
            raise SpecificationError("filters go into a DiscreteControllerSet before it is discretised")
        if not np.isclose(controllers.sample_rate_hz, sample_rate_hz, rtol=1e-12):
            raise SpecificationError(f"the discrete controllers run at {controllers.sample_rate_hz:g} Hz, "
                                     f"not at sample_rate_hz = {sample_rate_hz:g}")
        axes, discrete = controllers.axis_order, controllers
    else:
        cs = _controllers_with_filters(controllers, filters)
        axes, discrete = cs.axis_order, None
    n = len(axes)
    plant = _plant(plant_abcd, axes, control_inputs, measured_outputs)
    if not (isinstance(delay_samples, (int, np.integer)) and delay_samples >= 0):
        raise SpecificationError(f"delay_samples must be an integer >= 0; got {delay_samples!r}")
    if np.any(plant.D_u != 0):
        raise SpecificationError("discrete_closed_loop needs a strictly proper plant (D from control inputs = 0)")
    Ap, Bp = zoh((plant.A, plant.B_u, plant.C, plant.D_u), sample_rate_hz)[:2]
    Ak, Bk, Ck, Dk = (discrete or cs.discretise(sample_rate_hz)).block_diagonal.abcd
    nxp, nk, nd = Ap.shape[0], Ak.shape[0], n * delay_samples
    N = nxp + nk + nd
    A = np.zeros((N, N))
    # y[k] = Cp xp[k]; e[k] = -y[k] (r = 0); u[k] = Ck xk[k] + Dk e[k]
    # delay line d1..dD: d1[k+1] = u[k], dj[k+1] = d(j-1)[k]; applied up[k] = dD[k] (or u[k] if D = 0)
    Cp = plant.C
    ip, ik = slice(0, nxp), slice(nxp, nxp + nk)
    U_x = np.zeros((n, N))
    U_x[:, ik] = Ck
    U_x[:, ip] = -Dk @ Cp
    if delay_samples == 0:
        UP_x = U_x
    else:
        UP_x = np.zeros((n, N))
        UP_x[:, nxp + nk + n * (delay_samples - 1): N] = np.eye(n)
    A[ip, :] = Bp @ UP_x
    A[ip, ip] += Ap
    A[ik, ip] = -Bk @ Cp
    A[ik, ik] = Ak
    if delay_samples > 0:
        A[nxp + nk: nxp + nk + n, :] = U_x
        for j in range(1, delay_samples):
            r0 = nxp + nk + n * j
            A[r0: r0 + n, r0 - n: r0] = np.eye(n)
    B_cmd = np.zeros((N, n))
    if delay_samples == 0:
        B_cmd[ip] = Bp
    else:
        B_cmd[nxp + nk: nxp + nk + n] = np.eye(n)
    C_y = np.zeros((n, N))
    C_y[:, ip] = Cp
    return DiscreteClosedLoop(A, np.linalg.eigvals(A), float(sample_rate_hz), int(delay_samples), B_cmd, C_y, U_x)


@shared_parameters(plant_abcd=_PLANT_ABCD, digital_loop=_DIGITAL_LOOP, filters=_FILTERS_IN_SERIES,
                   plant_channels=_PLANT_CHANNELS)
def discrete_loop_response(plant_abcd, controllers: ControllerSet, omega, sample_rate_hz: float = SAMPLE_RATE_HZ,
                           filters=None, delay_samples: int = 1, control_inputs=None, measured_outputs=None):
    """The sampled open loop ``P_zoh(z) z^-delay C_d(z)`` at ``z = exp(j omega / fs)`` as an FRD
    (outputs: the measured outputs; inputs: the errors), for margins of the digital loop itself.

    ``P_zoh`` is the exact ZOH sampling of the plant's control channels.

    Parameters
    ----------
    {{plant_abcd}}
    controllers : ControllerSet
        The fixed controllers (discretised by Tustin at ``sample_rate_hz``).
    omega : array_like
        Frequencies, rad/s, below the Nyquist frequency ``pi * sample_rate_hz``.
    {{digital_loop}}
    {{filters}}
    {{plant_channels}}

    Raises
    ------
    SpecificationError
        If a frequency is at or above the Nyquist frequency.
    """
    from casapeak.frd import FRD

    cs = _controllers_with_filters(controllers, filters)
    plant = _plant(plant_abcd, cs.axis_order, control_inputs, measured_outputs)
    w = np.asarray(omega, dtype=float)
    if np.any(w >= math.pi * sample_rate_hz):
        raise SpecificationError(f"omega must stay below the Nyquist frequency {sample_rate_hz / 2:g} Hz")
    Ap, Bp = zoh((plant.A, plant.B_u, plant.C, plant.D_u), sample_rate_hz)[:2]
    Pz = statespace.discrete_response((Ap, Bp, plant.C, plant.D_u), w, sample_rate_hz)
    Cz = statespace.discrete_response(cs.discretise(sample_rate_hz).block_diagonal.abcd, w, sample_rate_hz)
    delay = np.exp(-1j * w * delay_samples / sample_rate_hz)
    L = np.einsum("ijf,jkf->ikf", Pz, Cz) * delay[None, None, :]
    return FRD(w, L, inputs=tuple(f"e_{a}" for a in cs.axis_order), outputs=plant.outputs,
               metadata={"kind": "sampled open loop", "sample_rate_hz": float(sample_rate_hz),
                         "delay_samples": int(delay_samples)})


# --- eq. (30): the error filter ---------------------------------------------------------------
@shared_parameters(plant_and_controllers=_PLANT_AND_CONTROLLERS, peak_filters=_PEAK_FILTERS,
                   loop_delay=_LOOP_DELAY, plant_channels=_PLANT_CHANNELS)
def error_filter(plant_abcd, controllers: ControllerSet, filters: Mapping[str, Sequence],
                 delay_s: float = LOOP_DELAY_S, pade_order: int = 3, control_inputs=None,
                 measured_outputs=None) -> statespace.StateSpace:
    """A realisation ``(A, B, C, D)`` of ``T = (I + P F C)^-1 (I + P C)`` (paper eq. 30).

    ``P`` includes the loop delay (Pade). Written as ``T = I + (I + P F C)^-1 P (I - F) C``, which
    needs only stable pieces: ``(I - F)`` has a zero at ``s = 0`` (so the controllers' integrators
    see a zero-mean signal) and ``(I + P F C)^-1 P`` is the filtered closed loop from an added
    command to the output. Inputs: the measured errors ``e_<axis>``; outputs: the errors with the
    filters in the loop.

    Parameters
    ----------
    {{plant_and_controllers}}
    {{peak_filters}}
    {{loop_delay}}
    {{plant_channels}}

    Raises
    ------
    SpecificationError
        With no filters, or filters for axes the controllers do not have.
    """
    if not filters:
        raise SpecificationError("error_filter needs at least one peak filter: with none, T = I")
    cs = _controllers_with_filters(controllers, None)
    bad = [a for a in filters if a not in cs.axis_order]
    if bad:
        raise SpecificationError(f"filters given for unknown axes {bad}; axes are {list(cs.axis_order)}")
    axes = cs.axis_order
    n = len(axes)
    # (I - F) C per axis (identity-free: zero for axes without a filter)
    pre = []
    for a in axes:
        fl = list(filters.get(a) or [])
        if fl:
            F = statespace.static_gain(1.0)
            for f in fl:
                F = statespace.series(F, f.state_space())
            Af, Bf, Cf, Df = F
            one_minus_F = (Af, Bf, -Cf, 1.0 - Df)
            pre.append(statespace.series(one_minus_F, cs[a].state_space()))
        else:
            pre.append(statespace.static_gain(0.0))
    G = statespace.block_diag(pre)
    cl = closed_loop(plant_abcd, controllers, filters, delay_s, pade_order, control_inputs, measured_outputs)
    iv = [cl.inputs.index(f"du_{a}") for a in axes]
    iy = [cl.outputs.index(f"y_{a}") for a in axes]
    Z = (cl.A, cl.B[:, iv], cl.C[iy, :], cl.D[np.ix_(iy, iv)])
    A, B, C, D = statespace.series(G, Z)
    return A, B, C, D + np.eye(n)


def foh_discretise(sys: statespace.StateSpace, dt_s: float):
    """First-order-hold (linear interpolation of the input) discretisation.

    Returns ``(Ad, Bd0, Bd1)`` with ``x[k+1] = Ad x[k] + Bd0 u[k] + Bd1 u[k+1]``.

    Parameters
    ----------
    sys : (A, B, C, D)
        The continuous system (only A, in 1/s, and B are used).
    dt_s : float
        Sample period, s.
    """
    A, B = sys[0], sys[1]
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A * dt_s
    M[:n, n:n + m] = B * dt_s
    M[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(M)
    Ad = E[:n, :n]
    Bd1 = E[:n, n + m:]
    Bd0 = E[:n, n:n + m] - Bd1
    return Ad, Bd0, Bd1


@shared_parameters(plant_and_controllers=_PLANT_AND_CONTROLLERS, peak_filters=_PEAK_FILTERS,
                   loop_delay=_LOOP_DELAY)
def apply_error_filter(t_s, e, plant_abcd, controllers: ControllerSet, filters: Mapping[str, Sequence],
                       delay_s: float = LOOP_DELAY_S, pade_order: int = 3, **kwargs) -> np.ndarray:
    """Filter a measured error record by eq. (30): the error with the peak filters in the loop.

    The filter starts at rest at ``t_s[0]`` (the peak filters switched on then), so the result
    contains their build-up transient. The record is interpolated linearly between samples
    (exact first-order-hold discretisation of :func:`error_filter`).

    Parameters
    ----------
    t_s : array_like, shape (n_t,)
        Uniform time base, s.
    e : array_like, shape (n_axes, n_t)
        Errors measured without peak filters, axes in ``controllers.axis_order`` (m, rad).
    {{plant_and_controllers}}
    {{peak_filters}}
    {{loop_delay}}

    Returns
    -------
    ndarray, shape (n_axes, n_t)
        The errors with the filters in the loop (units of ``e``).

    Raises
    ------
    DimensionError
        If ``t_s`` is not 1-D with >= 2 samples or ``e`` is not ``(n_axes, n_t)``.
    DataError
        If ``t_s`` is not strictly increasing and uniform, or ``e`` has NaN/inf.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(e, dtype=float)
    n = len(controllers.axis_order) if isinstance(controllers, ControllerSet) else None
    if t.ndim != 1 or t.size < 2:
        raise DimensionError(f"t_s must be 1-D with >= 2 samples; got shape {t.shape}")
    if e.ndim != 2 or e.shape != (n, t.size):
        raise DimensionError(f"e must have shape (n_axes, n_t) = ({n}, {t.size}); got {e.shape}")
    dt = np.diff(t)
    if np.any(dt <= 0) or not np.allclose(dt, dt[0], rtol=1e-6, atol=0):
        raise DataError("t_s must be strictly increasing and uniformly spaced")
    if not np.all(np.isfinite(e)):
        raise DataError("e has NaN/inf samples")
    A, B, C, D = error_filter(plant_abcd, controllers, filters, delay_s, pade_order, **kwargs)
    Ad, Bd0, Bd1 = foh_discretise((A, B, C, D), float(dt[0]))
    n_t = t.size
    x = np.zeros(A.shape[0])
    X = np.empty((n_t, A.shape[0]))
    u0 = Bd0 @ e  # (n_states, n_t): input terms precomputed, vectorised
    u1 = Bd1 @ e
    X[0] = x
    AdT = np.ascontiguousarray(Ad)
    for k in range(n_t - 1):
        x = AdT @ x + u0[:, k] + u1[:, k + 1]
        X[k + 1] = x
    return C @ X.T + D @ e
