"""An FMU instance prepared for a sample loop: Model Exchange or Co-Simulation, in-process.

The closed-loop simulation of :mod:`casapeak.scan.simulate` steps the FMU millions of times, so it
calls the FMU's C functions through raw pointers (:meth:`MEInstance.native`). Everything else is
the one FMU layer of :mod:`casapeak.fmu`:

- the archive check and extraction (:mod:`casapeak.fmu.archive`),
- the model description (:mod:`casapeak.fmu.description`: event indicators, the
  ``CompletedIntegratorStep`` flag and the dependencies that tell whether the model depends on
  time are read there, not a second time),
- instantiation, parameters and initialisation by :class:`casapeak.fmu.instance.MEInstance`
  (Model Exchange) or :class:`CSInstance` (Co-Simulation, the same life cycle and error
  handling with the slave's calls),
- the linearisation at the initial point by :func:`casapeak.fmu.linearise.finite_difference`
  (the same central differences and step rule as ``casapeak frd``).
"""

from __future__ import annotations

import difflib
import math
import shutil
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from casapeak.docstrings import shared_parameters
from casapeak.exceptions import DataError, ExperimentError, FMUCallError, UnknownVariableError
from casapeak.fmu.archive import check_archive, extract_archive
from casapeak.fmu.description import ModelDescription, VariableInfo
from casapeak.fmu.instance import UNZIPPED_FMU, MEInstance

__all__ = ["CSInstance", "SimulationPlant"]

_FMI_OK_OR_WARNING = 1


@shared_parameters(unzipped_fmu=UNZIPPED_FMU)
class CSInstance(MEInstance):
    """A Co-Simulation instance, initialised and in step mode at time ``t`` (see :class:`MEInstance`).

    Parameters
    ----------
    description : ModelDescription
        The FMU's model description.
    {{unzipped_fmu}}

    Raises
    ------
    FMUCallError
        If the FMU has no Co-Simulation interface or its shared library cannot be loaded.
    """

    INTERFACE = "CoSimulation"
    FMPY_CLASSES = {"2.0": ("fmpy.fmi2", "FMU2Slave"), "3.0": ("fmpy.fmi3", "FMU3Slave")}

    def __init__(self, description: ModelDescription, unzip_dir: Path, label: str):
        self._load(description, unzip_dir, label)
        self.n_states = 0          # a Co-Simulation FMU exposes no state vector
        self.state_vrs = []
        self.derivative_vrs = []
        self._active = False

    def start(self, parameters: dict[VariableInfo, object], t: float = 0.0):
        """Instantiate, set parameters and initialise; the slave is then in step mode at ``t`` (s).

        Parameters
        ----------
        parameters : dict of VariableInfo to value
            Values set before initialisation.
        t : float, optional
            Start time, s.
        """
        self._initialise(parameters, t)


def _close_names(name, pool):
    close = difflib.get_close_matches(str(name), list(pool), n=3)
    return f"; did you mean {close}?" if close else ""


class SimulationPlant:
    """One FMU instance for the sample loop, with the raw calls the loop uses.

    Parameters
    ----------
    fmu_path : path
        The FMU archive (.fmu); it is checked and extracted to a temporary folder.
    kind : 'auto', 'ModelExchange' or 'CoSimulation'
        'auto': Model Exchange where the FMU has it (the fast fixed-step path), else Co-Simulation.
    parameters : mapping name -> float, optional
        Real parameters set before initialisation.

    Attributes
    ----------
    kind, fmi_version, sha256, description, variables (name -> VariableInfo), state_names, nx,
    x0 (initial states, ME), parameters (those set), needs_completed_integrator_step,
    time_dependent (a derivative or output depends on time, or does not declare its
    dependencies), component (the instance handle) and the raw calls ``set_real``, ``get_real``
    and, ME, ``set_states``, ``get_states``, ``get_derivatives``, ``set_time``, ``completed_step``
    or, CS, ``do_step``.

    Raises
    ------
    ExperimentError
        If there is no file at ``fmu_path``, ``kind`` is not one of the three or not supported by
        the FMU, or a Model Exchange FMU has event indicators (the fixed-step loop does not locate
        events).
    UnknownVariableError
        If a parameter name is not a parameter of the FMU (with the closest names).
    DataError
        If a parameter value is not finite.
    FMUCallError
        If loading, instantiating or initialising the FMU fails.
    """

    def __init__(self, fmu_path, kind: str = "auto", parameters: Mapping[str, float] | None = None):
        self.path = Path(fmu_path)
        if not self.path.is_file():
            raise ExperimentError(f"no FMU file at {str(self.path)!r}; expected the path of a .fmu archive")
        self.info = check_archive(self.path)
        self.description = self.info.description
        self.sha256 = self.info.sha256
        kinds = set(self.info.kinds)
        if kind == "auto":
            kind = "ModelExchange" if "ModelExchange" in kinds else "CoSimulation"
        if kind not in ("ModelExchange", "CoSimulation"):
            raise ExperimentError(f"kind must be 'auto', 'ModelExchange' or 'CoSimulation'; got {kind!r}")
        if kind not in kinds:
            raise ExperimentError(f"FMU {self.path.name} does not support {kind}; it supports {sorted(kinds)}")
        self.kind = kind
        self.fmi_version = self.info.fmi_version
        d = self.description
        if kind == "ModelExchange" and d.event_indicators > 0:
            raise ExperimentError(
                f"FMU {self.path.name} has {d.event_indicators} event indicators; the fixed-step loop does not "
                f"locate events. Use its Co-Simulation interface (kind='CoSimulation') if it has one")
        self.needs_completed_integrator_step = bool(d.needs_completed_integrator_step) and kind == "ModelExchange"
        dependencies = [s.dependencies for s in d.states] + [o.dependencies for o in d.outputs]
        self.time_dependent = any(deps is None or any(v.causality == "independent" for v in deps)
                                  for deps in dependencies)
        self.variables = {v.name: v for v in d.variables}
        self.state_names = tuple(s.state.name for s in d.states)
        self.nx = len(self.state_names) if kind == "ModelExchange" else 0
        self._unzip = extract_archive(self.info)
        # the extraction folder goes when this object does, even if close() is never called
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._unzip), True)
        self.instance = None
        try:
            cls = MEInstance if kind == "ModelExchange" else CSInstance
            self.instance = cls(d, self._unzip, str(self.path))
            values = {}
            self.parameters = {}
            for name, value in dict(parameters or {}).items():
                var = self.variable(name, ("parameter",))
                value = float(value)
                if not math.isfinite(value):
                    raise DataError(f"parameter {name!r} must be finite; got {value!r}")
                values[var] = value
                self.parameters[name] = value
            self.instance.start(values, 0.0)
            self._bind_native()
            self.x0 = self.instance.get_states() if kind == "ModelExchange" else np.zeros(0)
        except BaseException:
            self.close()
            raise

    def _bind_native(self):
        inst, v3 = self.instance, self.fmi_version.startswith("3")
        self.component = inst.component
        p = "fmi3" if v3 else "fmi2"
        self.set_real = inst.native("fmi3SetFloat64" if v3 else "fmi2SetReal")
        self.get_real = inst.native("fmi3GetFloat64" if v3 else "fmi2GetReal")
        if self.kind == "ModelExchange":
            self.set_states = inst.native(f"{p}SetContinuousStates")
            self.get_states = inst.native(f"{p}GetContinuousStates")
            self.get_derivatives = inst.native("fmi3GetContinuousStateDerivatives" if v3 else "fmi2GetDerivatives")
            self.set_time = inst.native(f"{p}SetTime")
            self.completed_step = inst.native(f"{p}CompletedIntegratorStep")
        else:
            self.do_step = inst.native(f"{p}DoStep")

    @property
    def unzip_dir(self) -> Path:
        """The folder the archive is extracted to (removed by :meth:`close`)."""
        return self._unzip

    # --- names -----------------------------------------------------------------------------
    def variable(self, name: str, causality: str | tuple) -> VariableInfo:
        """The real variable ``name`` of one of the causalities ``causality``.

        Parameters
        ----------
        name : str
            The variable's name in the model description.
        causality : str or tuple of str
            The causality (``"input"``, ``"output"``, ``"parameter"``, ...) or causalities it may have.

        Raises
        ------
        UnknownVariableError
            If the FMU has no such variable of those causalities (listing the ones it has).
        ExperimentError
            If the variable is not real (FMI 2 Real, FMI 3 Float64/Float32).
        """
        causalities = (causality,) if isinstance(causality, str) else causality
        pool = [n for n, v in self.variables.items() if v.causality in causalities]
        v = self.variables.get(name)
        if v is None or v.causality not in causalities:
            raise UnknownVariableError(
                f"FMU {self.path.name} has no {'/'.join(causalities)} named {name!r}{_close_names(name, pool)} "
                f"its {'/'.join(causalities)}s are {pool}")
        if not v.is_real:
            raise ExperimentError(f"{name!r} of FMU {self.path.name} is of type {v.type_name}; the loop needs real "
                                  f"(Float64/Real) variables")
        return v

    def has(self, name: str, causality: str) -> bool:
        """Whether the FMU has a variable ``name`` of causality ``causality``.

        Parameters
        ----------
        name : str
            The variable's name.
        causality : str
            Its causality, e.g. ``"input"``.
        """
        v = self.variables.get(name)
        return v is not None and v.causality == causality

    def names(self, causality: str) -> list[str]:
        """The names of the FMU's variables of causality ``causality``, in declared order.

        Parameters
        ----------
        causality : str
            The causality, e.g. ``"output"``.
        """
        return [n for n, v in self.variables.items() if v.causality == causality]

    # --- slow-path access (set-up, linearisation) ------------------------------------------
    def check(self, status, call, names=()):
        """Raise if a raw call's FMI status is worse than warning.

        Parameters
        ----------
        status : int
            The status a :meth:`MEInstance.native` call returned (0 ok, 1 warning, 2 discard,
            3 error, 4 fatal).
        call : str
            The call's name, for the message.
        names : sequence of str, optional
            The variables involved, for the message.

        Raises
        ------
        FMUCallError
            If ``status`` is discard, error or fatal.
        """
        if status > _FMI_OK_OR_WARNING:
            raise FMUCallError(f"{call} returned status {status} on FMU {self.path.name}"
                               + (f" (variables {list(names)})" if names else ""))

    def set_reals(self, variables: Sequence[VariableInfo], values) -> None:
        """Set real variables through the checked (slow) path.

        Parameters
        ----------
        variables : sequence of VariableInfo
            The variables (see :meth:`variable`).
        values : sequence of float
            One value per variable.
        """
        self.instance.set_reals(list(variables), list(values))

    def get_reals(self, variables: Sequence[VariableInfo]) -> np.ndarray:
        """Read real variables through the checked (slow) path; FMUCallError on NaN/inf.

        Parameters
        ----------
        variables : sequence of VariableInfo
            The variables (see :meth:`variable`).
        """
        return self.instance.get_reals(list(variables))

    def set_state_vector(self, x) -> None:
        """Set the continuous states (Model Exchange).

        Parameters
        ----------
        x : array_like
            One value per state, in the order of :attr:`state_names`.
        """
        self.instance.set_states(np.asarray(x, dtype=float))

    def linearise(self, inputs: Sequence[VariableInfo], outputs: Sequence[VariableInfo], u0):
        """``(A, B, C, D)`` at the initial states ``x0`` and inputs ``u0`` (Model Exchange), by the
        central differences of :func:`casapeak.fmu.linearise.finite_difference`.

        Parameters
        ----------
        inputs, outputs : sequence of VariableInfo
            The linear model's inputs (columns of B, D) and outputs (rows of C, D).
        u0 : array_like
            The operating-point input values, one per input.

        Returns
        -------
        A, B, C, D : ndarray
            The state-space matrices (SI units of the variables; A in 1/s).

        Raises
        ------
        ExperimentError
            For a Co-Simulation instance (no equations to linearise).
        FMUCallError
            If a matrix has NaN/inf entries.
        """
        from casapeak.fmu.linearise import LinearisationPoint, finite_difference

        if self.kind != "ModelExchange":
            raise ExperimentError(f"FMU {self.path.name}: a Co-Simulation instance has no equations to linearise")
        point = LinearisationPoint(inputs=list(inputs), outputs=list(outputs), x0=self.x0.copy(),
                       u0=np.asarray(u0, dtype=float))
        A, B, C, D = finite_difference(self.instance, self.description, point)[:4]
        for name, m in zip("ABCD", (A, B, C, D)):
            if not np.all(np.isfinite(m)):
                raise FMUCallError(f"linearisation of FMU {self.path.name}: {name} has NaN/inf entries")
        return A, B, C, D

    def close(self):
        """Free the instance and remove the extraction folder (safe to call twice)."""
        try:
            if self.instance is not None:
                self.instance.close()
                self.instance = None
        finally:
            unzip = getattr(self, "_unzip", None)
            if unzip is not None:
                shutil.rmtree(unzip, ignore_errors=True)
