"""Linearisation of a Model Exchange FMU at an operating point: A, B, C, D.

For the ME equations ``dx/dt = f(x, u)``, ``y = g(x, u)`` the Jacobians

    A = df/dx,  B = df/du,  C = dg/dx,  D = dg/du

are taken either from the FMU's directional derivatives (one call per known, seed 1) or by
central finite differences with step ``h_j = rel_step * max(|z_j|, nominal_j)`` (nominal 0 is
illegal in FMI but occurs: it is clamped to 1), whose truncation error is O(h^2) and whose
round-off error is O(eps |f| / h); ``rel_step = eps**(1/3)`` balances the two, with eps the
resolution of the variable's type (float32's where a Float32 value is involved, see
:func:`relative_step`). The nominal is the variable's own or, failing that, its declared type's.

Exporter traps handled here: an output that *is* a state (same value reference) gets its C row
from the identity and a zero D row, because some exporters declare such outputs with empty
dependencies and their directional-derivative rows come out zero; an output whose declared
dependencies are empty but which is not a state gets its row by finite differences.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from casapeak.docstrings import shared_parameters
from casapeak.fmu.description import ModelDescription, VariableInfo
from casapeak.fmu.instance import MEInstance

__all__ = ["DEFAULT_REL_STEP", "DEFAULT_CROSSCHECK_RTOL", "FLOAT32_REL_STEP", "METHODS", "LinearModel",
           "LinearisationPoint", "relative_step", "finite_difference", "directional", "linearise_instance"]

#: Default relative finite-difference step, eps**(1/3).
DEFAULT_REL_STEP = float(np.finfo(float).eps ** (1.0 / 3.0))
#: Relative DD-vs-FD difference (each entry against the largest entry of its row) above which
#: 'auto' warns.
DEFAULT_CROSSCHECK_RTOL = 1e-4

#: Relative finite-difference step where Float32 values are involved, float32 eps**(1/3).
FLOAT32_REL_STEP = float(np.finfo(np.float32).eps ** (1.0 / 3.0))

METHODS = ("auto", "directional", "finite-difference")

# Texts shared by the linearisation functions' docstrings (casapeak.docstrings), written once.
_AT_POINT = """\
inst : MEInstance
    A started Model Exchange instance; it is left at the operating point.
description : ModelDescription
    The FMU's model description (its states, in state-vector order).
point : LinearisationPoint
    The operating point: ``inputs`` and ``outputs`` (VariableInfo, in column and row
    order), ``x0`` and ``u0`` (state and input values)."""
_JACOBIANS = """\
A, B, C, D : ndarray
    The Jacobians, shapes (n_x, n_x), (n_x, n_u), (n_y, n_x), (n_y, n_u)."""


@dataclass
class LinearModel:
    """A linearised FMU: ``dx/dt = A x + B u``, ``y = C x + D u`` (deviations from the point).

    Attributes
    ----------
    A, B, C, D : numpy.ndarray
        Shapes (n_x, n_x), (n_x, n_u), (n_y, n_x), (n_y, n_u), in the FMU's own units
        (per second for A; output unit per input unit for D, etc.).
    states, inputs, outputs : tuple of str
        Names in row/column order.
    method : str
        ``'directional'`` or ``'finite-difference'`` (the method the matrices come from).
    crosscheck : dict or None
        Where both methods ran: the difference DD - FD as floats ``'A_max_abs'``,
        ``'A_max_rel'``, ... ``'D_max_rel'`` and the overall worst relative ``'max_rel'``; each
        entry's relative difference is taken against the largest |entry| of its row.
    metadata : dict
        FMU path and SHA-256, FMI version, parameters, operating point (t, states, inputs),
        finite-difference step, notes on rows taken from the identity or FD.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple
    inputs: tuple
    outputs: tuple
    method: str
    crosscheck: dict | None = None
    metadata: dict = field(default_factory=dict)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A (1/s), the poles of the linear model; empty without states."""
        return np.linalg.eigvals(self.A) if self.A.size else np.zeros(0, dtype=complex)

    def to_frd(self, omega, input_delay_s: float = 0.0):
        """Frequency response on ``omega`` (rad/s), optional input delay (s), as an FRD.

        Parameters
        ----------
        omega : array_like
            Frequencies, rad/s (1-D, strictly increasing, as :class:`casapeak.frd.FRD` requires).
        input_delay_s : float, optional
            A delay ``e^(-s tau)`` on every input, s (0: the FMU's own response).

        Returns
        -------
        FRD
            ``C (j omega I - A)^-1 B + D`` with the delay, shape (n_y, n_u, n_freq), the
            linearisation's metadata kept.

        Raises
        ------
        CapabilityError
            The model has no inputs or no outputs (its response would be empty).
        """
        from casapeak.exceptions import CapabilityError
        from casapeak.frd import FRD

        if not self.inputs or not self.outputs:
            raise CapabilityError(
                f"the linear model has {len(self.inputs)} inputs and {len(self.outputs)} outputs, so it has no "
                f"frequency response; it is described by A (eigenvalues {np.round(self.eigenvalues, 6).tolist()} 1/s)"
                + (" and C" if self.outputs else ""))

        return FRD.from_state_space(self.A, self.B, self.C, self.D, omega, inputs=self.inputs,
                                    outputs=self.outputs, input_delay_s=input_delay_s,
                                    metadata=dict(self.metadata, linearisation=self.method))


def _nominal(var: VariableInfo) -> float:
    nominal = var.nominal
    if nominal is None or nominal == 0.0 or not np.isfinite(nominal):
        return 1.0  # FMI default; nominal 0 is illegal but occurs
    return abs(nominal)


@dataclass
class LinearisationPoint:
    """Resolved operating point of one linearisation (made by the sessions of :mod:`casapeak.fmu.session`
    and by :class:`casapeak.fmu.simulation.SimulationPlant`).

    Attributes
    ----------
    inputs, outputs : list of VariableInfo
        The inputs in the column order of B and D, the outputs in the row order of C and D.
    x0, u0 : ndarray
        The state and input values.
    """

    inputs: list          # VariableInfo, in B/D column order
    outputs: list         # VariableInfo, in C/D row order
    x0: np.ndarray        # state values
    u0: np.ndarray        # input values


def _evaluate(inst: MEInstance, point: LinearisationPoint, x: np.ndarray, u: np.ndarray):
    inst.set_states(x)
    if point.inputs:
        inst.set_reals(point.inputs, u)
    dx = inst.derivatives()
    y = inst.get_reals(point.outputs) if point.outputs else np.zeros(0)
    return dx, y


def relative_step(known: VariableInfo | None, outputs, rel_step: float = DEFAULT_REL_STEP) -> float:
    """Relative step of one finite-difference column.

    A Float32 value carries about 7 digits (eps = 1.2e-7), so a step of float64's eps**(1/3)
    (6e-6 relative) moves a Float32 input by only some 50 units of its last place and a Float32
    output's rounding (eps32 |y| / 2h) spoils the quotient by up to 1 %. Where the known or any
    requested output is Float32 the step is float32's eps**(1/3) = 4.9e-3 instead (the larger of
    it and ``rel_step``), which balances truncation and round-off at float32 precision.

    Parameters
    ----------
    known : VariableInfo or None
        The state or input perturbed in this column.
    outputs : sequence of VariableInfo
        The requested outputs.
    rel_step : float, optional
        The relative step asked for (dimensionless).

    Returns
    -------
    float
        The relative step (dimensionless): ``rel_step``, or at least :data:`FLOAT32_REL_STEP`
        where a Float32 value is involved.
    """
    if (known is not None and known.is_float32) or any(o.is_float32 for o in outputs):
        return max(rel_step, FLOAT32_REL_STEP)
    return rel_step


@shared_parameters(at_point=_AT_POINT, jacobians=_JACOBIANS)
def finite_difference(inst: MEInstance, description: ModelDescription, point: LinearisationPoint,
                      rel_step: float = DEFAULT_REL_STEP):
    """Central-difference Jacobians (A, B, C, D) and the steps used (per state, per input).

    Step of column j: ``h_j = relative_step(...) * max(|z_j|, nominal_j)``; for a Float32 input
    the perturbed values are rounded to float32 first and the quotient uses the step actually
    applied, ``fl32(u + h) - fl32(u - h)``.

    Parameters
    ----------
    {{at_point}}
    rel_step : float, optional
        Relative step (dimensionless), see :func:`relative_step`.

    Returns
    -------
    {{jacobians}}
    h_x, h_u : ndarray
        The absolute steps per state and per input (in their units).
    """
    nx, nu, ny = len(point.x0), len(point.u0), len(point.outputs)
    state_vars = [s.state for s in description.states]
    h_x = np.array([relative_step(v, point.outputs, rel_step) * max(abs(x), _nominal(v))
                    for x, v in zip(point.x0, state_vars)])
    h_u = np.array([relative_step(v, point.outputs, rel_step) * max(abs(u), _nominal(v))
                    for u, v in zip(point.u0, point.inputs)])
    J = np.zeros((nx + ny, nx + nu))
    for j in range(nx + nu):
        x, u = point.x0.copy(), point.u0.copy()
        if j < nx:
            h = h_x[j]
            x[j] += h
            dxp, yp = _evaluate(inst, point, x, u)
            x[j] -= 2 * h
            dxm, ym = _evaluate(inst, point, x, u)
            span = 2 * h
        else:
            k = j - nx
            up, um = u[k] + h_u[k], u[k] - h_u[k]
            if point.inputs[k].is_float32:
                up, um = float(np.float32(up)), float(np.float32(um))
            u[k] = up
            dxp, yp = _evaluate(inst, point, x, u)
            u[k] = um
            dxm, ym = _evaluate(inst, point, x, u)
            span = up - um
        J[:nx, j] = (dxp - dxm) / span
        J[nx:, j] = (yp - ym) / span
    _evaluate(inst, point, point.x0, point.u0)  # leave the instance at the operating point
    return J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:], h_x, h_u


def _grouped(variables):
    """Variables -> (entries, position): one (value reference, n_values, name) entry per distinct
    FMU variable (an FMI 3 array once, with all its elements), and for each given variable its
    position in the flattened element vector of those entries."""
    entries, offsets, position = [], {}, []
    total = 0
    for v in variables:
        group = (v.value_reference, v.type_name)
        if group not in offsets:
            offsets[group] = total
            entries.append((v.value_reference, v.array_size, v.array_name or v.name))
            total += v.array_size
        position.append(offsets[group] + v.element)
    return entries, position, total


@shared_parameters(at_point=_AT_POINT, jacobians=_JACOBIANS)
def directional(inst: MEInstance, description: ModelDescription, point: LinearisationPoint):
    """Jacobians (A, B, C, D) from the FMU's directional derivatives, one column per call.

    FMI 3 arrays are asked for whole (the standard's value references name arrays), seeded one
    element at a time; a request with no unknowns (no states and no outputs) or no knowns is not
    sent to the FMU at all.

    Parameters
    ----------
    {{at_point}}

    Returns
    -------
    {{jacobians}}
    """
    nx = len(point.x0)
    _evaluate(inst, point, point.x0, point.u0)
    unknowns = [s.derivative for s in description.states] + list(point.outputs)
    knowns = [s.state for s in description.states] + list(point.inputs)
    J = np.zeros((len(unknowns), len(knowns)))
    if unknowns and knowns:
        u_entries, u_pos, _ = _grouped(unknowns)
        k_entries, k_pos, n_known = _grouped(knowns)
        for j in range(len(knowns)):
            seed = np.zeros(n_known)
            seed[k_pos[j]] = 1.0
            J[:, j] = inst.directional_derivative(u_entries, k_entries, seed)[u_pos]
    return J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]


def _difference(dd, fd) -> dict:
    """DD - FD per matrix: ``'<M>_max_abs'``, ``'<M>_max_rel'`` for M in A, B, C, D, and the
    worst relative difference over all four as ``'max_rel'`` (a flat dict of floats).

    The relative difference of an entry is taken against the largest |entry| of its row, because
    rows carry different units (a position row of A is in 1/s, the acceleration row of a stiff
    mode up to ~1e7 1/s^2): one scale per matrix would hide an error in a small row.
    """
    out = {}
    for name, a, b in zip("ABCD", dd, fd):
        if a.size == 0:
            out[f"{name}_max_abs"] = out[f"{name}_max_rel"] = 0.0
            continue
        diff = np.abs(a - b)
        row_scale = np.maximum(np.max(np.abs(a), axis=1), np.max(np.abs(b), axis=1))[:, None]
        rel = np.divide(diff, row_scale, out=np.zeros_like(diff), where=row_scale > 0)
        out[f"{name}_max_abs"] = float(np.max(diff))
        out[f"{name}_max_rel"] = float(np.max(rel))
    out["max_rel"] = max(out[f"{m}_max_rel"] for m in "ABCD")
    return out


@shared_parameters(at_point=_AT_POINT, jacobians=_JACOBIANS)
def linearise_instance(inst: MEInstance, description: ModelDescription, point: LinearisationPoint,
                       method: str, provides_dd: bool, rel_step: float = DEFAULT_REL_STEP,
                       crosscheck_rtol: float = DEFAULT_CROSSCHECK_RTOL, label: str = "FMU"):
    """Run the chosen method(s); returns (A, B, C, D, method, crosscheck, notes).

    With directional derivatives, an output that is a state gets its C row from the identity,
    and an output declaring no dependencies its C and D rows by finite differences.

    Parameters
    ----------
    {{at_point}}
    method : {"auto", "directional", "finite-difference"}
        ``"auto"``: directional derivatives where the FMU provides them, cross-checked against
        finite differences; otherwise finite differences (also for ``"directional"`` on an FMU
        without directional derivatives).
    provides_dd : bool
        Whether the FMU declares directional derivatives.
    rel_step : float, optional
        Relative finite-difference step (dimensionless).
    crosscheck_rtol : float, optional
        Relative difference between the two methods above which a RuntimeWarning is issued.
    label : str, optional
        How the warning names the FMU.

    Returns
    -------
    {{jacobians}}
    method : str
        ``"directional"`` or ``"finite-difference"``: where the matrices come from.
    crosscheck : dict or None
        The differences of :attr:`LinearModel.crosscheck` where both methods ran.
    notes : list of str
        The steps used and the rows taken from the identity or finite differences.
    """
    notes = []
    state_index = {s.state.key: i for i, s in enumerate(description.states)}
    deps = {o.variable.name: o.dependencies for o in description.outputs}
    fd = dd = None
    if method in ("auto", "finite-difference") or not provides_dd:
        A, B, C, D, h_x, h_u = finite_difference(inst, description, point, rel_step)
        fd = (A, B, C, D)
        notes.append(f"finite-difference steps: states {h_x.tolist()}, inputs {h_u.tolist()}")
    if provides_dd and method in ("auto", "directional"):
        A, B, C, D = directional(inst, description, point)
        C, D = C.copy(), D.copy()
        fd_rows = None
        for i, out in enumerate(point.outputs):
            if out.is_real and out.key in state_index:
                C[i, :] = 0.0
                C[i, state_index[out.key]] = 1.0
                D[i, :] = 0.0
                notes.append(f"output {out.name!r} is the state itself: C row from the identity")
            elif deps.get(out.name) == ():
                if fd_rows is None:
                    fd_rows = fd if fd is not None else finite_difference(inst, description, point, rel_step)[:4]
                C[i, :] = fd_rows[2][i, :]
                D[i, :] = fd_rows[3][i, :]
                notes.append(f"output {out.name!r} declares no dependencies: C, D rows by finite differences")
        dd = (A, B, C, D)
    if dd is not None:
        crosscheck = _difference(dd, fd) if fd is not None else None
        if crosscheck is not None:
            worst = crosscheck["max_rel"]
            if worst > crosscheck_rtol:
                warnings.warn(
                    f"{label}: directional derivatives and finite differences differ by up to "
                    f"{worst:.3g} relative (tolerance {crosscheck_rtol:g}): "
                    + ", ".join(f"{m}: {crosscheck[m + '_max_rel']:.3g}" for m in "ABCD")
                    + "; the FMU's derivatives or its nominals may be wrong", RuntimeWarning, stacklevel=3)
        return (*dd, "directional", crosscheck, notes)
    return (*fd, "finite-difference", None, notes)
