"""Closed-loop simulation of a nonlinear FMU with digital controllers, and the constant-velocity scan.

The engine (:class:`ClosedLoopSimulator`) is a sample loop of its own over the FMU's C API,
not fmpy's ``simulate_fmu``: the controllers must run between the samples, and fmpy's loop steps
the FMU once per output interval with its inputs interpolated or held by fmpy, with tens of us of
Python per step. Per sample ``k`` (period ``h = 1 / sample_rate_hz``, ``t_k = k h``):

1. measure ``y_k`` (the FMU outputs at ``t_k``; sensor noise ``n_k`` is added),
2. controller: ``e_k = r_k - y_k - n_k``; ``[x_c; u_k] = [[A_d, B_d], [C_d, D_d]] [x_c; e_k]``
   (one block-diagonal discrete state space for all axes, one matrix-vector product),
3. command ``cmd_k = u_k + ff_k + exc_k`` (acceleration feedforward, identification excitation),
   written to the input row of sample ``k + delay_samples`` (the computation delay),
4. zero-order hold: the inputs of sample ``k`` are set once and held over ``[t_k, t_k+1)``,
5. the plant advances by ``h``: a Model Exchange FMU by fixed-step classical Runge-Kutta
   (``substeps`` RK4 steps per sample through ``SetContinuousStates`` /
   ``GetContinuousStateDerivatives``, ctypes buffers reused, raw C function pointers, no Python
   objects created per step but the time arguments), a Co-Simulation FMU by one ``DoStep``.

The loop runs in C (:mod:`casapeak.scan.c_loop`) wherever it applies (a Model Exchange FMU and
a C compiler), else as the Python loop over ctypes described here (:data:`ENGINES`); the two make
the same FMU calls and agree to rounding (``tests/test_fast_loop.py``). The run's
:attr:`ClosedLoopSimulator.engine_info` says which ran and, on the fall-back, why.

With ``delay_samples = 1`` the command computed from ``y_k`` acts from ``t_k+1``: one sample of
computation delay plus the hold's half sample, the 150 us ``LOOP_DELAY_S`` of
:mod:`casapeak.loop` at 10 kHz. The RK4 error at 10 kHz is negligible for the stage: its fastest
mode (720 Hz) has ``omega h = 0.45``, where the RK4 amplification factor differs from the exact
one by ~1e-5 per step.

Before anything long runs, :meth:`ClosedLoopSimulator.check_stability` linearises the FMU at its
initial state (the central differences of :mod:`casapeak.fmu.linearise`, on the live instance),
and closes the exact sampled-data loop (ZOH, the same discrete controllers and delay line) with
:func:`casapeak.loop.discrete_closed_loop`; it raises :class:`~casapeak.exceptions.InstabilityError`
if an eigenvalue lies on or outside the unit circle. That is the loop the simulation runs, not a
Pade approximation. The FMU instance itself is :class:`casapeak.fmu.simulation.SimulationPlant`.
"""

from __future__ import annotations

import ctypes
import dataclasses
import difflib
import json
import math
import os
import platform
import sys
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from casapeak.atomic import atomic_save_npz, atomic_write_text
from casapeak.controllers.statespace import series  # the series algebra is the same in discrete time
from casapeak.provenance import package_versions
from casapeak.strict_json import to_jsonable
from casapeak.exceptions import (
    DataError,
    DimensionError,
    ExperimentError,
    FMUCallError,
    InstabilityError,
    ResultsError,
    SpecificationError,
    UnknownVariableError,
)
from casapeak.controllers.axis import DiscreteControllerSet, DiscreteStateSpace
from casapeak.fmu.simulation import SimulationPlant
from casapeak.loop import discrete_closed_loop, unseen_zero_modes
from casapeak.scan.disturbance import Disturbance
from casapeak.scan.noise import FloorVibration, SensorNoise, disturbance_stream, noise_streams
from casapeak.scan.setpoint import ScanSetpoint

__all__ = ["STAGE_ACTUATORS", "STAGE_STROKE", "ENGINES", "CHUNK_SAMPLES", "SCAN_PACKAGES",
           "discretise_controllers", "LoopRecord", "ClosedLoopSimulator", "ScanResult", "mass_feedforward",
           "run_scan", "seeded_noise"]

log = logging.getLogger(__name__)

#: Logical actuator input of each stage axis (the shipped stage FMU's names).
STAGE_ACTUATORS = {"x": "F_x", "y": "F_y", "theta_z": "T_z", "z": "F_z", "theta_x": "T_x", "theta_y": "T_y"}

#: Default stroke (half range about 0, m or rad) of the shipped stage's axes; the stage FMU has
#: no end stops, so the simulation enforces these limits itself. A 300 mm wafer stage travels
#: about +-0.2 m in x and y; z and the tilts are short-stroke axes.
STAGE_STROKE = {"x": 0.2, "y": 0.2, "theta_z": 5e-3, "z": 1e-3, "theta_x": 5e-3, "theta_y": 5e-3}

#: Engines of the sample loop: 'auto' (the C loop where it applies, else the ctypes loop), 'c' (the
#: loop in C, :mod:`casapeak.scan.c_loop`), 'ctypes' (the Python loop over the FMU's C calls, the
#: fall-back).
ENGINES = ("auto", "c", "ctypes")

#: Samples per chunk of the simulation loop: progress, Ctrl-C, finiteness and stroke are checked
#: between chunks (0.1 s of simulated time at 10 kHz).
CHUNK_SAMPLES = 1000

_FMI_OK_OR_WARNING = 1


# ---------------------------------------------------------------------------------------------
# discrete controllers
# ---------------------------------------------------------------------------------------------
def _as_abcd(obj, what: str):
    if hasattr(obj, "abcd"):
        obj = obj.abcd
    try:
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in obj)
    except (TypeError, ValueError) as err:
        raise SpecificationError(f"{what}: expected a discrete state space (A, B, C, D); "
                                 f"got {type(obj).__name__}") from err
    n = A.shape[0]
    if A.size == 0:
        A = np.zeros((0, 0))
        B = np.zeros((0, D.shape[1]))
        C = np.zeros((D.shape[0], 0))
        n = 0
    if A.shape != (n, n) or B.shape != (n, 1) or C.shape != (1, n) or D.shape != (1, 1):
        raise DimensionError(f"{what}: expected a SISO discrete state space with A (n, n), B (n, 1), C (1, n), "
                             f"D (1, 1); got A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}")
    for name, m in zip("ABCD", (A, B, C, D)):
        if not np.all(np.isfinite(m)):
            raise DataError(f"{what}: matrix {name} has NaN/inf entries")
    return A, B, C, D


def discretise_controllers(controllers, axes: Sequence[str], sample_rate_hz: float, filters=None):
    """The controllers of ``axes`` as one block-diagonal discrete state space at ``sample_rate_hz``.

    Parameters
    ----------
    controllers : ControllerSet or mapping axis -> AxisController / discrete (A, B, C, D)
        A :class:`casapeak.controllers.ControllerSet` (discretised here with its own Tustin
        rules), or per axis an object with ``discretise(sample_rate_hz)`` or a discrete SISO
        ``(A, B, C, D)`` already at ``sample_rate_hz`` (input: error, output: command).
    axes : sequence of str
        Axis order of the loop.
    sample_rate_hz : float
    filters : mapping axis -> list of PeakFilter, optional
        Peak filters put in series after the axis controller (``C_i F_i``, paper Sec. 2.2).

    Returns
    -------
    (A, B, C, D) : ndarrays
        Block diagonal; inputs are the errors and outputs the commands, both in ``axes`` order.
    per_axis_states : list of int
        States per axis.
    """
    fs = float(sample_rate_hz)
    filters = {} if filters is None else dict(filters)
    bad = sorted(set(filters) - set(axes))
    if bad:
        raise ExperimentError(f"filters given for {bad}, which are not loop axes; the axes are {list(axes)}")
    if hasattr(controllers, "axis_order") and hasattr(controllers, "controllers"):
        known = list(controllers.axis_order)
        mapping = {a: controllers.controllers[a] for a in known}
    elif isinstance(controllers, Mapping):
        known = list(controllers)
        mapping = dict(controllers)
    else:
        raise SpecificationError("controllers: expected a ControllerSet or a mapping axis -> controller; "
                                 f"got {type(controllers).__name__}")
    missing = [a for a in axes if a not in mapping]
    extra = [a for a in known if a not in axes]
    if missing or extra:
        raise ExperimentError(
            f"controller axes {known} do not match the loop axes {list(axes)}"
            + (f"; no controller for {missing}" if missing else "")
            + (f"; controllers for axes the loop does not have: {extra}" if extra else "")
            + "; give one controller per measured output (axis names = FMU output names)")
    blocks = []
    for a in axes:
        c = mapping[a]
        try:
            d = c.discretise(fs) if hasattr(c, "discretise") else c
        except (SpecificationError, ValueError) as err:
            raise ExperimentError(f"sample_rate_hz = {fs:g} Hz does not suit the controller of axis {a!r}: "
                                  f"{err}") from err
        sys_d = _as_abcd(d, f"controller of axis {a!r}")
        for i, f in enumerate(filters.get(a, []) or []):
            try:
                fd = f.discretise(fs)
            except (SpecificationError, ValueError) as err:
                raise ExperimentError(f"sample_rate_hz = {fs:g} Hz does not suit peak filter {i} of axis {a!r}: "
                                      f"{err}") from err
            sys_d = series(sys_d, _as_abcd(fd, f"peak filter {i} of axis {a!r}"))
        blocks.append(sys_d)
    A = scipy.linalg.block_diag(*[b[0] for b in blocks]) if blocks else np.zeros((0, 0))
    n = A.shape[0]
    A = np.asarray(A, dtype=float).reshape(n, n)
    B = scipy.linalg.block_diag(*[b[1] for b in blocks]).reshape(n, len(axes))
    C = scipy.linalg.block_diag(*[b[2] for b in blocks]).reshape(len(axes), n)
    D = scipy.linalg.block_diag(*[b[3] for b in blocks]).reshape(len(axes), len(axes))
    return (A, B, C, D), [b[0].shape[0] for b in blocks]


# ---------------------------------------------------------------------------------------------
# the FMU side
# ---------------------------------------------------------------------------------------------
def _close_names(name, pool):
    close = difflib.get_close_matches(str(name), list(pool), n=3)
    return f"; did you mean {close}?" if close else ""


# ---------------------------------------------------------------------------------------------
# the engine
# ---------------------------------------------------------------------------------------------
@dataclass
class LoopRecord:
    """Records of one closed-loop run, all ``(n, n_t)`` and sampled at ``t_s``.

    Attributes
    ----------
    t_s : (n_t,) sample times, s
    position : (n_axes, n_t) true plant outputs y_k (m or rad)
    measured : (n_axes, n_t) measured outputs y_k + n_k
    reference : (n_axes, n_t) setpoint r_k
    error : (n_axes, n_t) the controller's error r_k - y_k - n_k
    command : (n_axes, n_t) command computed at sample k (controller + feedforward + excitation),
        applied from sample k + delay_samples
    applied : (n_axes, n_t) input held on the plant over [t_k, t_k+1)
    wall_s : wall-clock time of the sample loop, s
    """

    t_s: np.ndarray
    position: np.ndarray
    measured: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    wall_s: float


class ClosedLoopSimulator:
    """The digital closed loop of an FMU plant and decentralised discrete controllers.

    Parameters
    ----------
    fmu_path : path
        FMU archive (FMI 2.0 or 3.0; Model Exchange preferred, Co-Simulation supported).
    controllers : ControllerSet or mapping axis -> controller
        See :func:`discretise_controllers`; one per axis.
    axes : sequence of str, optional
        Measured outputs, one per loop (default: the controllers' axis order).
    actuators : mapping axis -> input name, optional
        The FMU input each axis's command drives (default: the stage's ``F_x, F_y, T_z, ...``).
    sample_rate_hz : float
        Controller sample rate, Hz.
    delay_samples : int
        Computation delay in samples (>= 0); 1 is the usual one-sample delay.
    parameters : mapping name -> float, optional
        FMU parameters, set before initialisation.
    filters : mapping axis -> list of PeakFilter, optional
    initial_states : mapping state name -> value, optional
        Set with SetContinuousStates after initialisation (ME only).
    substeps : int
        RK4 steps per sample (ME).
    kind : 'auto', 'ModelExchange' or 'CoSimulation'
    stroke : mapping axis -> half range, optional
        Default :data:`STAGE_STROKE` for stage axes, no limit otherwise.
    engine : 'auto', 'c' or 'ctypes'
        How the sample loop runs (:data:`ENGINES`): 'c' the loop in C, one call per chunk (raises
        where it does not apply); 'ctypes' the Python loop over the FMU's C calls; 'auto' (default,
        also for None) runs 'c' where it applies and 'ctypes' otherwise. :attr:`engine_info` says
        which ran and why.
    """

    def __init__(self, fmu_path, controllers, *, axes: Sequence[str] | None = None,
                 actuators: Mapping[str, str] | None = None, sample_rate_hz: float = 10_000.0,
                 delay_samples: int = 1, parameters: Mapping[str, float] | None = None, filters=None,
                 initial_states: Mapping[str, float] | None = None, substeps: int = 1, kind: str = "auto",
                 stroke: Mapping[str, float] | None = None, engine: str | None = None):
        engine = "auto" if engine is None else engine
        if engine not in ENGINES:
            raise ExperimentError(f"engine must be one of {list(ENGINES)}; got {engine!r}")
        self.engine = engine
        fs = float(sample_rate_hz)
        if not (math.isfinite(fs) and fs > 0):
            raise ExperimentError(f"sample_rate_hz must be a finite number > 0; got {sample_rate_hz!r}")
        if int(delay_samples) != delay_samples or delay_samples < 0:
            raise ExperimentError(f"delay_samples must be an integer >= 0; got {delay_samples!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ExperimentError(f"substeps must be an integer >= 1; got {substeps!r}")
        if axes is None:
            if hasattr(controllers, "axis_order"):
                axes = list(controllers.axis_order)
            elif isinstance(controllers, Mapping):
                axes = list(controllers)
            else:
                raise ExperimentError("axes not given and the controllers do not name theirs")
        self.axes = tuple(axes)
        if len(set(self.axes)) != len(self.axes) or not self.axes:
            raise ExperimentError(f"axes must be unique non-empty output names; got {list(self.axes)}")
        self.sample_rate_hz = fs
        self.delay_samples = int(delay_samples)
        self.substeps = int(substeps)
        self.controller_abcd, self.controller_states = discretise_controllers(controllers, self.axes, fs, filters)
        self.plant = SimulationPlant(fmu_path, kind=kind, parameters=parameters)
        try:
            self._resolve_names(actuators, stroke)
            self.initial_outputs = self.plant.get_reals(self._output_vars)
            if initial_states:
                self.set_initial_states(initial_states)
            self.stability = None
            self.linearisation = None
            self.engine_info = None
            self.closed_loop_matrices = None
            self._runs = 0
        except BaseException:
            self.plant.close()
            raise

    def set_initial_states(self, states: Mapping[str, float]) -> None:
        """Set named states of the initial state (Model Exchange only), with SetContinuousStates.

        Parameters
        ----------
        states : mapping of str to float
            State name -> value, in the state's own unit (m, rad, m/s, ...).
        """
        plant = self.plant
        if plant.kind != "ModelExchange":
            raise ExperimentError("initial states can only be set on a Model Exchange FMU (a Co-Simulation FMU "
                                  "exposes no state vector); start the setpoint where the FMU starts instead")
        x0 = plant.x0.copy()
        for name, value in states.items():
            if name not in plant.state_names:
                raise UnknownVariableError(f"FMU {plant.path.name} has no state named {name!r}"
                                           f"{_close_names(name, plant.state_names)} its states are "
                                           f"{list(plant.state_names)}")
            value = float(value)
            if not math.isfinite(value):
                raise DataError(f"initial state {name!r} must be finite; got {value!r}")
            x0[plant.state_names.index(name)] = value
        plant.x0 = x0
        plant.set_state_vector(x0)
        self.initial_outputs = plant.get_reals(self._output_vars)

    # --- names ---------------------------------------------------------------------------
    def _resolve_names(self, actuators, stroke):
        plant = self.plant
        self._output_vars = [plant.variable(a, "output") for a in self.axes]
        self._output_vrs = [v.value_reference for v in self._output_vars]
        if actuators is None:
            if all(a in STAGE_ACTUATORS for a in self.axes) and all(plant.has(STAGE_ACTUATORS[a], "input")
                                                                    for a in self.axes):
                actuators = {a: STAGE_ACTUATORS[a] for a in self.axes}
            else:
                raise ExperimentError(f"actuators not given: say which FMU input each axis drives, e.g. "
                                      f"actuators={{{self.axes[0]!r}: {plant.names('input')[:1]}[0]}}; the FMU's "
                                      f"inputs are {plant.names('input')}")
        actuators = dict(actuators)
        if sorted(actuators) != sorted(self.axes):
            raise ExperimentError(f"actuators must name one input per axis {list(self.axes)}; got {actuators}")
        self.actuators = actuators
        self._actuator_vars = [plant.variable(actuators[a], "input") for a in self.axes]
        self._actuator_vrs = [v.value_reference for v in self._actuator_vars]
        if len(set(self._actuator_vrs)) != len(self._actuator_vrs):
            raise ExperimentError(f"two axes drive the same FMU input: {actuators}")
        if stroke is None:
            stroke = {a: STAGE_STROKE[a] for a in self.axes if a in STAGE_STROKE}
        stroke = dict(stroke)
        bad = sorted(set(stroke) - set(self.axes))
        if bad:
            raise ExperimentError(f"stroke given for {bad}, which are not loop axes {list(self.axes)}")
        self.stroke = np.array([float(stroke.get(a, np.inf)) for a in self.axes])
        if np.any(~(self.stroke > 0)):
            raise ExperimentError(f"stroke limits must be > 0; got {stroke}")

    def exogenous_vrs(self, names: Sequence[str]) -> list[int]:
        """Value references of FMU inputs that signals other than the controllers drive.

        Parameters
        ----------
        names : sequence of str
            FMU input names; an input a controller drives is refused.
        """
        control = set(self.actuators.values())
        vrs = []
        for n in names:
            if n in control:
                raise ExperimentError(f"input {n!r} is driven by the controller of axis "
                                      f"{[a for a, i in self.actuators.items() if i == n][0]!r}; "
                                      f"add signals to it through the excitation instead")
            vrs.append(self.plant.variable(n, "input").value_reference)
        return vrs

    # --- stability of the sampled-data loop ---------------------------------------------
    def check_stability(self) -> dict:
        """Eigenvalues of the linearised sampled-data closed loop; raises InstabilityError if unstable.

        Model Exchange only (a Co-Simulation FMU exposes no states to linearise): the plant is
        linearised at its initial state by central differences, discretised exactly with a
        zero-order hold, and closed with the discrete controllers and the delay line.
        """
        if self.plant.kind != "ModelExchange":
            self.stability = {"checked": False, "reason": "Co-Simulation FMU: no state vector to linearise; "
                                                          "divergence is caught during the run (stroke, NaN)"}
            return self.stability
        na, d = len(self.axes), self.delay_samples
        A, B, C, D = self.plant.linearise(self._actuator_vars, self._output_vars, np.zeros(na))
        if np.max(np.abs(D)) > 1e-9 * max(1.0, np.max(np.abs(C))):
            raise ExperimentError("the plant's outputs depend directly on its inputs (D != 0); the sampled loop "
                                  "here assumes a strictly proper plant")
        Ac, Bc, Cc, Dc = self.controller_abcd
        fs = self.sample_rate_hz
        discrete = DiscreteControllerSet({}, self.axes, fs, DiscreteStateSpace(Ac, Bc, Cc, Dc, fs))
        plant_abcd = {"A": A, "B": B, "C": C, "D": np.zeros_like(D), "outputs": list(self.axes),
                      "inputs": [self.actuators[a] for a in self.axes]}
        cl = discrete_closed_loop(plant_abcd, discrete, fs, delay_samples=d, control_inputs=plant_abcd["inputs"],
                                  measured_outputs=list(self.axes))
        F, n = cl.A, cl.A.shape[0]
        #: x+ = F x + B_cmd r, y = C_y x, command = U_x x + r (r: the additive command input;
        #: deviations from the initial point).
        self.closed_loop_matrices = (cl.A, cl.B_command, cl.C_output, cl.U_command)
        #: the linearisation (A, B, C) the loop was closed on (control inputs -> loop outputs)
        self.linearisation = (A, B, C)
        lam, vecs = np.linalg.eig(F)
        # z = 1 modes the outputs do not see (a free inertia's angle under a speed loop) neither grow
        # nor reach the error: stability is judged without them (casapeak.loop.unseen_zero_modes)
        unseen = unseen_zero_modes(lam - 1.0, vecs, cl.C_output, 1.0, rtol=1e-9)
        radius = float(np.max(np.abs(lam[~unseen]))) if (~unseen).any() else 0.0
        self.stability = {"checked": True, "spectral_radius": radius, "n_states": int(n),
                          "method": "central-difference linearisation at the initial state "
                                    "(casapeak.fmu.linearise), ZOH, discrete controllers, "
                                    f"{d}-sample delay line (casapeak.loop.discrete_closed_loop)",
                          "marginal_unseen_modes_hz": sorted({round(abs(float(np.angle(z))) * fs / (2 * np.pi), 6)
                                                              for z in lam[unseen]})}
        if radius >= 1.0:
            bad = lam[(np.abs(lam) >= 1.0) & ~unseen]
            shown = bad[bad.imag >= 0]          # one of each conjugate pair
            desc = ", ".join(f"|z| = {abs(z):.6f} at {abs(np.angle(z)) * self.sample_rate_hz / (2 * np.pi):.4g} Hz"
                             for z in sorted(shown, key=lambda z: -abs(z))[:6])
            raise InstabilityError(
                f"the sampled closed loop of {self.plant.path.name} with these controllers at "
                f"{self.sample_rate_hz:g} Hz and a {d}-sample delay is unstable: {len(bad)} eigenvalue(s) on or "
                f"outside the unit circle ({desc}). Lower the controller gains, add phase lead or notches, or "
                f"raise the sample rate; nothing was simulated")
        return self.stability

    # --- the loop -------------------------------------------------------------------------
    def run(self, n_samples: int, reference: np.ndarray | None = None, feedforward: np.ndarray | None = None,
            exogenous: Mapping[str, np.ndarray] | None = None, sensor_noise: np.ndarray | None = None,
            progress: bool = True, on_chunk: Callable[[int, int], None] | None = None,
            description: str = "closed loop") -> LoopRecord:
        """Run ``n_samples`` samples from the initial state.

        Parameters
        ----------
        n_samples : int
        reference : (n_axes, n_samples), optional
            Setpoint per axis (m or rad); default zero.
        feedforward : (n_axes, n_samples), optional
            Added to the commands (N or N m): acceleration feedforward, excitation.
        exogenous : mapping input name -> (n_samples,), optional
            Other FMU inputs (floor acceleration, disturbance forces), held over each sample.
        sensor_noise : (n_axes, n_samples), optional
            Added to the measured outputs (m or rad).
        progress : bool
            Show a tqdm bar (only on a terminal).
        on_chunk : callable(done, total), optional
            Called between chunks; an exception it raises stops the run (nothing is kept).
        description : str
            The progress bar's label.
        """
        n = int(n_samples)
        if n < 1:
            raise ExperimentError(f"n_samples must be >= 1; got {n_samples!r}")
        if self.plant.kind == "CoSimulation" and self._runs > 0:
            raise ExperimentError("a Co-Simulation FMU cannot be rewound to t = 0 for a second run; make a new "
                                  "ClosedLoopSimulator")
        self._runs += 1
        na, d = len(self.axes), self.delay_samples
        h = 1.0 / self.sample_rate_hz
        ref, ffe, noise, U, ex_names, ex_vrs = self._input_rows(n, reference, feedforward, sensor_noise, exogenous)
        RN = np.ascontiguousarray(ref - noise)
        Y_log = np.zeros((n, na))
        loop = self._sample_loop(RN, ffe, U, Y_log, ex_names, ex_vrs)

        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=description, unit="sample", unit_scale=True, leave=False,
                   disable=(not progress) or not sys.stderr.isatty())
        t_wall = time.perf_counter()
        try:
            self._run_chunks(loop, n, Y_log, bar, on_chunk)
        finally:
            bar.close()
        wall = time.perf_counter() - t_wall
        t = np.arange(n) * h
        applied = U[:n, :na].T.copy()
        command = U[d:d + n, :na].T.copy()
        return LoopRecord(t_s=t, position=Y_log.T.copy(), measured=(Y_log + noise).T.copy(),
                          reference=ref.T.copy(), error=(RN - Y_log).T.copy(), command=command,
                          applied=applied, wall_s=wall)

    # --- the steps of run ------------------------------------------------------------------------
    def _input_rows(self, n: int, reference, feedforward, sensor_noise, exogenous):
        """``(reference, feedforward, noise)`` as ``(n, n_axes)`` rows (zeros where not given), the
        input rows ``U`` (``n + delay`` rows: the commands land ``delay`` rows down, the exogenous
        inputs in their columns), the exogenous inputs' names and value references; an error for an
        unknown input name, DimensionError / DataError for a wrong shape or NaN."""
        na, d = len(self.axes), self.delay_samples

        def rows(arr, what, unit):
            if arr is None:
                return np.zeros((n, na))
            a = np.asarray(arr, dtype=float)
            if a.shape != (na, n):
                raise DimensionError(f"{what} must have shape (n_axes={na}, n_samples={n}) in {unit}; got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise DataError(f"{what} has NaN/inf values")
            return np.ascontiguousarray(a.T)

        ref = rows(reference, "reference", "m or rad")
        ffe = rows(feedforward, "feedforward", "N or N m")
        noise = rows(sensor_noise, "sensor_noise", "m or rad")
        exogenous = dict(exogenous or {})
        ex_names = list(exogenous)
        ex_vrs = self.exogenous_vrs(ex_names)
        # Input rows: sample k's held inputs; the command of sample k lands in row k + d.
        U = np.zeros((n + d, na + len(ex_names)))
        for j, name in enumerate(ex_names):
            col = np.asarray(exogenous[name], dtype=float)
            if col.shape != (n,):
                raise DimensionError(f"exogenous input {name!r} must have shape (n_samples={n},); got {col.shape}")
            if not np.all(np.isfinite(col)):
                raise DataError(f"exogenous input {name!r} has NaN/inf values")
            U[:n, na + j] = col
        return ref, ffe, noise, U, ex_names, ex_vrs

    def _sample_loop(self, RN: np.ndarray, ffe: np.ndarray, U: np.ndarray, Y_log: np.ndarray,
                     ex_names: list[str], ex_vrs: list[int]) -> Callable[[int, int], None]:
        """The chunk function ``loop(k0, k1)`` of the engine chosen for this plant (the C loop or the
        Python loop over ctypes), the plant put at its initial state."""
        na, d, h = len(self.axes), self.delay_samples, 1.0 / self.sample_rate_hz
        Ac, Bc, Cc, Dc = self.controller_abcd
        nc = Ac.shape[0]
        Mc = np.ascontiguousarray(np.block([[Ac, Bc], [Cc, Dc]]))
        plant = self.plant
        plant_state = plant.x0.copy() if plant.kind == "ModelExchange" else None
        if plant.kind == "ModelExchange":
            plant.set_state_vector(plant_state)
        if self._engine() == "c":
            from casapeak.scan.c_loop import CSampleLoop

            return CSampleLoop(plant, self._output_vrs, self._actuator_vrs + ex_vrs, h, self.substeps, Mc, RN, ffe,
                               U, Y_log, d, plant_state)
        V = np.zeros(nc + na)      # [x_c; e]
        Z = np.zeros(nc + na)      # [x_c+; u]
        return _make_loop(plant, self._output_vrs, self._actuator_vrs + ex_vrs, U.shape[1], na, h, self.substeps,
                          Mc, V, Z, nc, RN, ffe, U, Y_log, d, plant_state)

    def _run_chunks(self, loop, n: int, Y_log: np.ndarray, bar, on_chunk) -> None:
        """``loop`` over chunks of :data:`CHUNK_SAMPLES` samples; after each, FMUCallError for NaN/inf
        outputs and ExperimentError for an axis outside its stroke, then the progress bar and
        ``on_chunk``."""
        h = 1.0 / self.sample_rate_hz
        k = 0
        while k < n:
            k1 = min(n, k + CHUNK_SAMPLES)
            loop(k, k1)
            block = Y_log[k:k1]
            if not np.all(np.isfinite(block)):
                bad = k + int(np.argmax(~np.all(np.isfinite(block), axis=1)))
                raise FMUCallError(f"FMU {self.plant.path.name} returned NaN/inf outputs at t = {bad * h:.6g} s")
            over = np.abs(block) > self.stroke
            if over.any():
                i, j = (int(v[0]) for v in np.nonzero(over))
                raise ExperimentError(
                    f"axis {self.axes[j]!r} left its stroke +-{self.stroke[j]:g} at t = {(k + i) * h:.6g} s "
                    f"(value {block[i, j]:.4g}); the loop diverges or the excitation/setpoint is too large. "
                    f"Reduce the excitation amplitude or the scan length, or check stability")
            bar.update(k1 - k)
            if on_chunk is not None:
                on_chunk(k1, n)
            k = k1

    def _engine(self) -> str:
        """``'c'`` or ``'ctypes'`` for this plant; :attr:`engine_info` records it with the reason of a
        fall-back."""
        if self.engine_info is None:
            from casapeak.scan.c_loop import c_loop_unavailable

            reason = None if self.engine == "ctypes" else c_loop_unavailable(self.plant)
            engine = "c" if self.engine != "ctypes" and reason is None else "ctypes"
            if reason is not None:
                if self.engine == "c":
                    raise ExperimentError(f"engine='c' does not apply to FMU {self.plant.path.name}: "
                                          f"{reason}; use engine='auto' or 'ctypes'")
                log.info("FMU %s: the sample loop runs on the ctypes engine: %s", self.plant.path.name, reason)
            self.engine_info = {"requested": self.engine, "engine": engine, "fallback_reason": reason}
        return self.engine_info["engine"]

    def close(self):
        self.plant.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _make_loop(plant: SimulationPlant, out_vrs, in_vrs, nu, na, h, substeps, Mc, V, Z, nc, RN, FFE, U, Y_log, d,
               x_state):
    """The hot loop, with every object it touches bound once (see the module docstring).

    Per-row numpy views and ctypes pointers are made once before the loop (a list index costs
    ~30 ns, a numpy row index ~150 ns and a ctypes pointer ~300 ns); the command of sample ``k``
    is written straight into input row ``k + d``, which is its log as well.
    """
    v3 = plant.fmi_version.startswith("3")
    inst = plant.component
    c_size = ctypes.c_size_t
    c_double = ctypes.c_double
    c_void_p = ctypes.c_void_p
    n_out = c_size(len(out_vrs))
    n_in = c_size(nu)
    vr_out = (ctypes.c_uint * len(out_vrs))(*out_vrs)
    vr_in = (ctypes.c_uint * nu)(*in_vrs)
    get_real, set_real = plant.get_real, plant.set_real
    n = Y_log.shape[0]
    u_base, u_stride = U.ctypes.data, U.strides[0]
    y_base, y_stride = Y_log.ctypes.data, Y_log.strides[0]
    p_u = [c_void_p(u_base + k * u_stride) for k in range(n)]
    p_y = [c_void_p(y_base + k * y_stride) for k in range(n)]
    y_rows = list(Y_log)
    rn_rows = list(RN)
    ff_rows = list(FFE)
    cmd_rows = [U[k + d, :na] for k in range(n)]
    Ve = V[nc:]
    Vx, Zx, Zu = V[:nc], Z[:nc], Z[nc:]
    has_c = nc > 0
    dot, subtract, add, copyto = np.dot, np.subtract, np.add, np.copyto

    if plant.kind == "CoSimulation":
        do_step = plant.do_step
        true_ = ctypes.c_bool(True) if v3 else ctypes.c_int(1)
        if v3:
            ev, term, early = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()
            last_t = c_double()
            extra = (ctypes.byref(ev), ctypes.byref(term), ctypes.byref(early), ctypes.byref(last_t))
        else:
            extra = ()
        c_h = c_double(h)

        def loop(k0, k1):
            for k in range(k0, k1):
                # outputs at t_k: the state after the previous DoStep (or the initialisation)
                st = get_real(inst, vr_out, n_out, p_y[k], n_out) if v3 else get_real(inst, vr_out, n_out, p_y[k])
                subtract(rn_rows[k], y_rows[k], out=Ve)
                dot(Mc, V, out=Z)
                if has_c:
                    copyto(Vx, Zx)
                add(Zu, ff_rows[k], out=cmd_rows[k])
                st |= set_real(inst, vr_in, n_in, p_u[k], n_in) if v3 else set_real(inst, vr_in, n_in, p_u[k])
                st |= do_step(inst, c_double(k * h), c_h, true_, *extra)
                if st > 1:
                    plant.check(st, "GetReal/SetReal/DoStep", ())
        return loop

    nx = plant.nx
    c_nx = c_size(nx)
    S = np.zeros((5, nx))          # rows: x, k1, k2, k3, k4
    S[0] = x_state
    XT = np.zeros(nx)
    p_row = [c_void_p(S.ctypes.data + i * S.strides[0]) for i in range(5)]
    p_x, p_k1, p_k2, p_k3, p_k4 = p_row
    p_xt = c_void_p(XT.ctypes.data)
    X = S[0]
    hs = h / substeps
    w2 = np.array([1.0, hs / 2, 0.0, 0.0, 0.0])
    w3 = np.array([1.0, 0.0, hs / 2, 0.0, 0.0])
    w4 = np.array([1.0, 0.0, 0.0, hs, 0.0])
    w5 = np.array([1.0, hs / 6, hs / 3, hs / 3, hs / 6])
    set_states, get_der, set_time = plant.set_states, plant.get_derivatives, plant.set_time
    time_dependent = plant.time_dependent
    completed = plant.completed_step if plant.needs_completed_integrator_step else None
    if v3:
        flag_t, ev, term = ctypes.c_bool(True), ctypes.c_bool(), ctypes.c_bool()
    else:
        flag_t, ev, term = ctypes.c_int(1), ctypes.c_int(), ctypes.c_int()
    p_ev, p_term = ctypes.byref(ev), ctypes.byref(term)

    # The controller update below stands again in the Co-Simulation loop above on purpose: both are
    # inlined per sample (no Python call in the hot loop of the fall-back engine).
    def loop(k0, k1):
        for k in range(k0, k1):
            st = set_states(inst, p_x, c_nx)
            st |= get_real(inst, vr_out, n_out, p_y[k], n_out) if v3 else get_real(inst, vr_out, n_out, p_y[k])
            subtract(rn_rows[k], y_rows[k], out=Ve)
            dot(Mc, V, out=Z)
            if has_c:
                copyto(Vx, Zx)
            add(Zu, ff_rows[k], out=cmd_rows[k])
            st |= set_real(inst, vr_in, n_in, p_u[k], n_in) if v3 else set_real(inst, vr_in, n_in, p_u[k])
            t = k * h
            for j in range(substeps):
                if j:
                    st |= set_states(inst, p_x, c_nx)
                ts = t + j * hs
                # A time-invariant model (no derivative or output depends on time) gets its time
                # once per RK4 step; a time-dependent one at every stage.
                st |= set_time(inst, c_double(ts))
                st |= get_der(inst, p_k1, c_nx)
                dot(w2, S, out=XT)
                if time_dependent:
                    st |= set_time(inst, c_double(ts + hs / 2))
                st |= set_states(inst, p_xt, c_nx)
                st |= get_der(inst, p_k2, c_nx)
                dot(w3, S, out=XT)
                st |= set_states(inst, p_xt, c_nx)
                st |= get_der(inst, p_k3, c_nx)
                dot(w4, S, out=XT)
                if time_dependent:
                    st |= set_time(inst, c_double(ts + hs))
                st |= set_states(inst, p_xt, c_nx)
                st |= get_der(inst, p_k4, c_nx)
                dot(w5, S, out=XT)
                copyto(X, XT)
            if completed is not None:
                st |= completed(inst, flag_t, p_ev, p_term)
                if term.value or ev.value:
                    raise ExperimentError(f"FMU {plant.path.name} asked for "
                                          f"{'termination' if term.value else 'event mode'} at t = {t + h:.6g} s; "
                                          f"the fixed-step loop handles neither (use kind='CoSimulation')")
            if st > 1:
                plant.check(st, "RK4 step (SetContinuousStates/GetDerivatives/SetTime)", ())
    return loop


# ---------------------------------------------------------------------------------------------
# the scan
# ---------------------------------------------------------------------------------------------
#: Packages whose versions a scan's metadata records.
SCAN_PACKAGES = ("numpy", "scipy", "fmpy", "casadi", "casapeak")


@dataclass
class ScanResult:
    """Records of a constant-velocity scan (all arrays ``(n_axes, n_t)`` on the time base ``t_s``).

    Attributes
    ----------
    t_s : (n_t,) s
    axes : tuple of str
    reference, position, measured, error, command_force : (n_axes, n_t)
        Setpoint, true outputs, measured outputs, error ``r - y_measured``, and the command
        (controller + feedforward) in N or N m.
    constant_velocity_window : (t0_s, t1_s)
    metadata : dict
        Seed, FMU SHA-256, settings, stability check, timings, package versions.
    """

    t_s: np.ndarray
    axes: tuple
    reference: np.ndarray
    position: np.ndarray
    measured: np.ndarray
    error: np.ndarray
    command_force: np.ndarray
    constant_velocity_window: tuple
    metadata: dict = field(default_factory=dict)

    @property
    def constant_velocity_mask(self) -> np.ndarray:
        """Boolean ``(n_t,)``: samples inside the constant-velocity window."""
        t0, t1 = self.constant_velocity_window
        return (self.t_s >= t0) & (self.t_s < t1)

    @property
    def sample_rate_hz(self) -> float:
        return float(self.metadata["sample_rate_hz"])

    def window_records(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, error)`` restricted to the constant-velocity window."""
        m = self.constant_velocity_mask
        return self.t_s[m], self.error[:, m]

    def peak_to_peak(self) -> dict[str, float]:
        """Peak-to-peak error per axis in the constant-velocity window (m or rad; paper Table 1)."""
        _, e = self.window_records()
        return {a: float(np.ptp(e[i])) for i, a in enumerate(self.axes)}

    def spectrum(self, window: str = "hann", detrend: str = "linear"):
        """Amplitude spectrum of the error in the constant-velocity window.

        Calls :func:`casapeak.spectrum.error_spectrum` on the samples of
        :attr:`constant_velocity_window` only: one window over the whole of it (no averaging,
        for the finest resolution, ``1 / window length``: a 1.4 s window gives 0.71 Hz bins),
        ``detrend`` (default linear: the slow drift is not part of the periodic disturbance),
        a Hann window by default, and amplitude normalisation (a sine's bin reads its peak
        amplitude; ``2 |FFT(w e)| / sum(w)``). A line at an exact bin keeps its amplitude; choose
        the window as a whole number of cogging periods (``settle_s``, ``scan_length_m``) for that.

        Parameters
        ----------
        window : str
            The taper, a :func:`scipy.signal.get_window` name.
        detrend : str
            ``'linear'``, ``'constant'`` or ``'none'``, removed from each axis before the taper.
        """
        from casapeak.spectrum import error_spectrum

        return error_spectrum(self.t_s, self.error, window=window, t_window_s=self.constant_velocity_mask,
                              detrend=detrend, axes=self.axes)

    # --- persistence --------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write ``<path>`` (.npz: arrays and the metadata as JSON) and ``<path>.json`` (metadata), atomically.

        Parameters
        ----------
        path : str or PathLike
            Target file; its suffix becomes ``.npz``.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        meta = dict(self.metadata, axes=list(self.axes), constant_velocity_window_s=list(self.constant_velocity_window))
        try:
            text = json.dumps(meta, sort_keys=True, indent=1, default=to_jsonable)
        except (TypeError, ValueError) as err:
            raise ResultsError(f"scan metadata is not JSON-serialisable: {err}") from err
        atomic_save_npz(path, t_s=self.t_s, reference=self.reference, position=self.position,
                        measured=self.measured, error=self.error, command_force=self.command_force,
                        metadata_json=np.array(text))
        atomic_write_text(path.with_suffix(".json"), text)
        return path

    @classmethod
    def load(cls, path) -> ScanResult:
        path = Path(path)
        if not path.is_file():
            raise ResultsError(f"no scan result at {path}")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["metadata_json"]))
            return cls(t_s=z["t_s"], axes=tuple(meta["axes"]), reference=z["reference"], position=z["position"],
                       measured=z["measured"], error=z["error"], command_force=z["command_force"],
                       constant_velocity_window=tuple(meta["constant_velocity_window_s"]), metadata=meta)


def mass_feedforward(plant: SimulationPlant, axis: str, feedforward_mass_kg) -> float:
    """The acceleration feedforward gain of ``axis`` (kg, or kg m^2 for a rotation).

    Parameters
    ----------
    plant : SimulationPlant
        The loaded FMU (its parameters and their values).
    axis : str
        The scanned output; ``theta_*`` axes are rotations.
    feedforward_mass_kg : float or None
        The gain where given, kg (kg m^2 on a rotation); None: the FMU's ``mass_kg``
        (``Jxx_kg_m2`` ... for ``theta_*``) parameter, the shipped stage's names, else 0 (no
        feedforward).
    """
    if feedforward_mass_kg is not None:
        return float(feedforward_mass_kg)
    name = "mass_kg" if not axis.startswith("theta") else f"J{axis[-1] * 2}_kg_m2"
    v = plant.variables.get(name)
    if v is not None and v.causality == "parameter" and v.start is not None:
        return float(plant.parameters.get(name, v.start))
    return 0.0


def run_scan(fmu_path, controllers, setpoint: ScanSetpoint | None = None, *, sample_rate_hz: float = 10_000.0,
             delay_samples: int = 1, floor_vibration: FloorVibration | None | bool | str = "auto",
             sensor_noise: SensorNoise | None | bool = True, seed: int | None = 0,
             parameters: Mapping[str, float] | None = None, filters=None, progress: bool = True,
             solver: str = "rk4", substeps: int = 1, axes: Sequence[str] | None = None,
             actuators: Mapping[str, str] | None = None, stroke: Mapping[str, float] | None = None,
             feedforward_mass_kg: float | None = None, initial_states: Mapping[str, float] | None = None,
             disturbance: Disturbance | None = None, start_where_fmu_starts: bool = False,
             save_to=None, on_chunk: Callable[[int, int], None] | None = None, engine: str | None = None) -> ScanResult:
    """Simulate a constant-velocity scan of the nonlinear FMU in closed loop.

    Parameters
    ----------
    fmu_path : path
        The plant FMU (e.g. ``fmus/stage6dof.fmu``).
    controllers : ControllerSet or mapping axis -> controller
        Fixed controllers (``casapeak.controllers.default_stage_controllers()``).
    setpoint : ScanSetpoint, optional
        Default ``ScanSetpoint(start_m=-0.15)``: 0.2 m/s over 0.3 m in x, centred in the stroke.
    sample_rate_hz : float
        Controller rate, Hz (10 kHz).
    delay_samples : int
        Computation delay, samples (1).
    floor_vibration : FloorVibration, True (default level), 'auto' (default level if the FMU has the
        stage's floor inputs, else off), False/None (off)
    sensor_noise : SensorNoise, True (default level), False/None (off)
    seed : int or None
        Seed of both noise streams; the same seed gives identical records.
    parameters : mapping, optional
        FMU parameters (e.g. ``{'cogging_enable': 0.0}``).
    filters : mapping axis -> list of PeakFilter, optional
        Peak filters in series with the controllers.
    progress : bool
        tqdm progress bar on a terminal.
    solver : 'rk4' or 'cs'
        'rk4': own fixed-step RK4 over the Model Exchange interface; 'cs': the FMU's
        Co-Simulation ``DoStep`` once per sample.
    substeps : int
        RK4 steps per sample.
    axes, actuators, stroke : optional
        Loop axes (FMU outputs), the input each drives, stroke half-ranges (default: the stage's).
    feedforward_mass_kg : float, optional
        Acceleration feedforward ``m a`` on the scanned axis; default the FMU's ``mass_kg``
        parameter (0 if it has none).
    initial_states : mapping, optional
        FMU states at t = 0; by default the scanned axis's ``pos_<axis>`` state (the stage's
        naming) is set to ``setpoint.start_m`` when the FMU has one.
    disturbance : Disturbance, optional
        Added in the loop (:mod:`casapeak.scan.disturbance`): at an input driven by an axis's
        controller it is added to that command, at another FMU input it drives that input, at an
        output it is added to the measurement. Position lines follow the scanned axis's setpoint.
        Its phases come from ``seed`` (a stream of its own, so the noise records do not change).
    start_where_fmu_starts : bool
        When the FMU has no ``pos_<axis>`` state to place the scanned axis at ``setpoint.start_m``
        (and no ``initial_states`` are given), start the setpoint where the FMU's output starts
        instead of raising.
    save_to : path, optional
        Written only after the whole run succeeded, atomically (see :meth:`ScanResult.save`).
    on_chunk : callable(done, total), optional
        Called between chunks of 1000 samples (progress hooks; raising stops the run).
    engine : 'auto', 'c', 'ctypes' or None
        The sample loop's engine (see :class:`ClosedLoopSimulator`); the metadata's ``engine``
        says which ran and, on a fall-back, why.

    Raises
    ------
    ExperimentError
        Scan outside the stroke, unknown axis names, sample rate too low for the controllers.
    InstabilityError
        The sampled closed loop is unstable (found before simulating).
    """
    sp = setpoint if setpoint is not None else ScanSetpoint(start_m=-0.15)
    kind = _check_scan_request(sp, controllers, solver, axes, stroke)
    t_setup = time.perf_counter()
    sim = ClosedLoopSimulator(fmu_path, controllers, axes=axes, actuators=actuators, sample_rate_hz=sample_rate_hz,
                              delay_samples=delay_samples, parameters=parameters, filters=filters,
                              initial_states=None, substeps=substeps, kind=kind,
                              stroke=stroke, engine=engine)
    try:
        sp, states = _place_at_start(sim, sp, initial_states or {}, start_where_fmu_starts)
        stability = sim.check_stability()
        n = int(round(sp.duration_s * sim.sample_rate_hz)) + 1
        t, pos, reference, ff, mass = _scan_commands(sim, sp, n, feedforward_mass_kg)
        exo, noise, floor_vibration, sensor_noise = _scan_inputs(sim, t, pos, ff, seed, floor_vibration,
                                                                 sensor_noise, disturbance)
        setup_s = time.perf_counter() - t_setup
        rec = sim.run(n, reference=reference, feedforward=ff, exogenous=exo, sensor_noise=noise, progress=progress,
                      on_chunk=on_chunk, description=f"scan {sp.axis} {sp.velocity_m_s:g} m/s")
        meta = _scan_metadata(sim, fmu_path, sp, rec, seed=seed, states=states, mass=mass,
                              floor_vibration=floor_vibration, sensor_noise=sensor_noise, filters=filters,
                              disturbance=disturbance, controllers=controllers, stability=stability, setup_s=setup_s)
        result = ScanResult(t_s=rec.t_s, axes=sim.axes, reference=rec.reference, position=rec.position,
                            measured=rec.measured, error=rec.error, command_force=rec.command,
                            constant_velocity_window=sp.constant_velocity_window_s, metadata=meta)
    finally:
        sim.close()
    if save_to is not None:
        result.save(save_to)
    return result


# --- the steps of run_scan ---------------------------------------------------------------------
def _check_scan_request(sp: ScanSetpoint, controllers, solver: str, axes, stroke) -> str:
    """The FMU interface for ``solver``; ExperimentError for an unknown solver, a setpoint axis that
    is not a loop axis, or a scan (with its ramps) beyond the scanned axis's stroke."""
    if solver not in ("rk4", "cs"):
        raise ExperimentError(f"solver must be 'rk4' (own RK4 on Model Exchange) or 'cs' (the FMU's DoStep); "
                              f"got {solver!r}")
    loop_axes = axes if axes is not None else (list(controllers.axis_order) if hasattr(controllers, "axis_order")
                                               else list(controllers) if isinstance(controllers, Mapping) else None)
    if loop_axes is not None and sp.axis not in loop_axes:
        raise ExperimentError(f"setpoint axis {sp.axis!r} is not a loop axis; the axes are {list(loop_axes)}")
    lo, hi = sp.positions_reached_m
    stroke_map = dict(stroke) if stroke is not None else dict(STAGE_STROKE)
    if sp.axis in stroke_map and max(abs(lo), abs(hi)) > stroke_map[sp.axis]:
        limit = stroke_map[sp.axis]
        raise ExperimentError(
            f"the scan travels {sp.axis} from {lo:.4g} to {hi:.4g} (scan {sp.scan_length_m:g} + ramps "
            f"{sp.travel_m - sp.scan_length_m:.4g}), beyond the stroke +-{limit:g}; shorten scan_length_m to at "
            f"most {2 * limit - (sp.travel_m - sp.scan_length_m):.4g} and centre it with start_m")
    return "ModelExchange" if solver == "rk4" else "CoSimulation"


def _place_at_start(sim: ClosedLoopSimulator, sp: ScanSetpoint, initial_states: Mapping[str, float],
                    start_where_fmu_starts: bool) -> tuple[ScanSetpoint, dict]:
    """The FMU's initial states (given, or the stage's ``pos_<axis>`` at ``start_m``) and the
    setpoint (moved to where the FMU starts when asked); ExperimentError when the two disagree."""
    states = dict(initial_states)
    auto_state = f"pos_{sp.axis}"
    if not states and auto_state in sim.plant.state_names and sp.start_m != 0.0:
        states = {auto_state: sp.start_m}
    if states:
        sim.set_initial_states(states)
    y0 = float(sim.initial_outputs[sim.axes.index(sp.axis)])
    if start_where_fmu_starts and not states:
        sp = dataclasses.replace(sp, start_m=y0)
    if abs(y0 - sp.start_m) > 1e-6 * max(1.0, abs(sp.start_m)):
        raise ExperimentError(f"the FMU starts at {sp.axis} = {y0:.6g} but the setpoint at start_m = "
                              f"{sp.start_m:g}; set start_m = {y0:.6g} or give initial_states")
    return sp, states


def _scan_commands(sim: ClosedLoopSimulator, sp: ScanSetpoint, n: int, feedforward_mass_kg: float | None):
    """Time base, scanned-axis position, references of every axis (the others held where they
    start) and the acceleration feedforward ``m a`` on the scanned axis."""
    ia = sim.axes.index(sp.axis)
    t = np.arange(n) / sim.sample_rate_hz
    pos, _vel, acc = sp.profile(t)
    reference = np.zeros((len(sim.axes), n))
    reference[ia] = pos
    for i in range(len(sim.axes)):
        if i != ia:
            reference[i] = sim.initial_outputs[i]
    mass = mass_feedforward(sim.plant, sp.axis, feedforward_mass_kg)
    ff = np.zeros_like(reference)
    ff[ia] = mass * acc
    return t, pos, reference, ff, mass


def seeded_noise(sim: ClosedLoopSimulator, n: int, seed, floor_vibration, sensor_noise):
    """Floor vibration (as exogenous FMU inputs) and sensor noise for ``n`` samples of ``sim``'s loop,
    from the seeded streams of :func:`casapeak.scan.noise.noise_streams` (floor first, then sensor),
    so that a seed gives the same records in every experiment.

    Parameters
    ----------
    sim : ClosedLoopSimulator
        The loop (its FMU's inputs, axes and sample rate).
    n : int
        Samples.
    seed : int or None
        Seed of both streams.
    floor_vibration : FloorVibration, True, 'auto', False or None
        True: the default level; 'auto': the default level if the FMU has the stage's floor
        inputs, else off; False/None: off. ExperimentError when it drives inputs the FMU lacks.
    sensor_noise : SensorNoise, True, False or None
        True: the default levels; False/None: off.

    Returns
    -------
    (exogenous, noise, floor_vibration, sensor_noise)
        ``{input name: (n,) m/s^2}``, ``(n_axes, n)`` noise in the outputs' units or None, and the
        two settings as resolved (None when off).
    """
    rng_floor, rng_sensor = noise_streams(seed)
    exo = {}
    if floor_vibration == "auto":
        floor_vibration = FloorVibration() if all(sim.plant.has(i, "input")
                                                  for i in FloorVibration().inputs) else None
    elif floor_vibration is True:
        floor_vibration = FloorVibration()
    if floor_vibration:
        missing = [i for i in floor_vibration.inputs if not sim.plant.has(i, "input")]
        if missing:
            raise ExperimentError(f"floor vibration drives inputs {missing} that FMU {sim.plant.path.name} "
                                  f"does not have (its inputs: {sim.plant.names('input')}); pass floor_vibration=None or "
                                  f"FloorVibration(inputs=...)")
        acc_floor = floor_vibration.generate(rng_floor, n, sim.sample_rate_hz)
        exo = {name: acc_floor[i] for i, name in enumerate(floor_vibration.inputs)}
    if sensor_noise is True:
        sensor_noise = SensorNoise()
    noise = sensor_noise.generate(rng_sensor, sim.axes, n) if sensor_noise else None
    return exo, noise, floor_vibration or None, sensor_noise or None


def _scan_inputs(sim: ClosedLoopSimulator, t: np.ndarray, pos: np.ndarray, ff: np.ndarray, seed, floor_vibration,
                 sensor_noise, disturbance):
    """:func:`seeded_noise`, plus the disturbance: at undriven FMU inputs (exogenous), at outputs
    (into the noise) and at driven inputs (added to the commands ``ff``, in place), from its own
    stream after the noise's. Returns ``(exogenous, noise, floor_vibration, sensor_noise)``."""
    n = t.size
    exo, noise, floor_vibration, sensor_noise = seeded_noise(sim, n, seed, floor_vibration, sensor_noise)
    if disturbance:
        disturbance.check_names(sim.plant.names("input"), sim.axes, where=f"disturbance on {sim.plant.path.name}")
        for (where, name), signal in disturbance.signals(t, pos, disturbance_stream(seed)).items():
            if where == "output":
                noise = (np.zeros((len(sim.axes), n)) if noise is None else noise)
                noise[sim.axes.index(name)] += signal
            elif name in sim.actuators.values():
                driven_by = next(a for a in sim.axes if sim.actuators[a] == name)
                ff[sim.axes.index(driven_by)] += signal
            else:
                exo[name] = exo.get(name, 0.0) + signal
    return exo, noise, floor_vibration, sensor_noise


def _scan_metadata(sim: ClosedLoopSimulator, fmu_path, sp: ScanSetpoint, rec, *, seed, states, mass, floor_vibration,
                   sensor_noise, filters, disturbance, controllers, stability, setup_s) -> dict:
    """Everything a scan's records depend on, and how fast it ran (:attr:`ScanResult.metadata`)."""
    n, fs = rec.t_s.size, sim.sample_rate_hz
    return {
        "kind": "constant-velocity scan",
        "fmu": str(Path(fmu_path).resolve()), "fmu_sha256": sim.plant.sha256, "fmi_version": sim.plant.fmi_version,
        "fmu_interface": sim.plant.kind, "solver": "own RK4" if sim.plant.kind == "ModelExchange" else "FMU DoStep",
        "substeps": sim.substeps, "sample_rate_hz": fs, "delay_samples": sim.delay_samples,
        "seed": seed, "parameters": dict(sim.plant.parameters), "initial_states": states,
        "setpoint": sp.to_dict(), "feedforward_mass_kg": mass, "actuators": sim.actuators,
        "stroke": {a: float(s) for a, s in zip(sim.axes, sim.stroke)},
        "floor_vibration": None if not floor_vibration else {"rms_m_s2": floor_vibration.rms_m_s2,
                                                             "band_hz": list(floor_vibration.band_hz),
                                                             "inputs": list(floor_vibration.inputs)},
        "sensor_noise_rms": None if not sensor_noise else dict(zip(sim.axes,
                                                                   sensor_noise.levels(sim.axes).tolist())),
        "filters": {a: [repr(f) for f in fl] for a, fl in (filters or {}).items()},
        "disturbance": disturbance.to_dict() if disturbance else None,
        "controllers": repr(controllers), "stability": stability,
        "engine": sim.engine_info, "wall_s": rec.wall_s, "setup_s": setup_s, "simulated_s": n / fs,
        "realtime_factor": (n / fs) / rec.wall_s if rec.wall_s > 0 else None,
        "versions": package_versions(SCAN_PACKAGES), "machine": platform.machine(), "pid": os.getpid(),
    }
