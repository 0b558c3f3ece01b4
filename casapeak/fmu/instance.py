"""One Model Exchange instance of an extracted FMU, evaluated at an operating point (in-process).

This is the only module that calls the FMU's native code (through fmpy). Every call goes through
:meth:`MEInstance._call`, which turns fmpy's status exceptions (discard, error, fatal), a failed
instantiation and NaN/inf results into :class:`~casapeak.exceptions.FMUCallError` naming the FMU,
the FMI function and the variables involved.

ME functions that take arrays (``SetContinuousStates``, ``GetDerivatives``...) take raw ctypes
pointers in fmpy; numpy arrays are passed with ``ndarray.ctypes.data_as``.
"""

from __future__ import annotations

import ctypes
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from casapeak.docstrings import shared_parameters
from casapeak.exceptions import FMUCallError
from casapeak.fmu.description import ModelDescription, VariableInfo

__all__ = ["MEInstance"]

_STATUS = {1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}

# FMI type -> (fmpy FMI 2 setter, fmpy FMI 3 setter)
_SETTERS = {
    "Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString",
    "Enumeration": "setInteger", "Float64": "setFloat64", "Float32": "setFloat32",
    "Int8": "setInt8", "UInt8": "setUInt8", "Int16": "setInt16", "UInt16": "setUInt16",
    "Int32": "setInt32", "UInt32": "setUInt32", "Int64": "setInt64", "UInt64": "setUInt64",
}
_MAX_EVENT_ITERATIONS = 100

#: The unpacked FMU an instance is made from, as its constructor's docstring (and CSInstance's) names it.
UNZIPPED_FMU = """\
unzip_dir : path
    Extraction folder of the FMU (see :func:`casapeak.fmu.archive.extract_archive`).
label : str
    How messages name the FMU (its path)."""


def _entry(var):
    """(value reference, n_values, name) of a VariableInfo; an entry tuple is kept as it is."""
    if isinstance(var, VariableInfo):
        return (var.value_reference, var.array_size, var.array_name or var.name)
    return var


def _pointer(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


@shared_parameters(unzipped_fmu=UNZIPPED_FMU)
class MEInstance:
    """A Model Exchange instance driven to continuous-time mode at time ``t``.

    Parameters
    ----------
    description : ModelDescription
        The FMU's model description (its variables, states and model identifiers).
    {{unzipped_fmu}}

    Raises
    ------
    FMUCallError
        If the FMU has no interface of this kind or its shared library cannot be loaded.
    """

    #: The FMI interface this instance drives, and fmpy's class for it per FMI version.
    INTERFACE = "ModelExchange"
    FMPY_CLASSES = {"2.0": ("fmpy.fmi2", "FMU2Model"), "3.0": ("fmpy.fmi3", "FMU3Model")}

    def __init__(self, description: ModelDescription, unzip_dir: Path, label: str):
        self._load(description, unzip_dir, label)
        self.n_states = len(description.states)
        self.state_vrs = [s.state.value_reference for s in description.states]
        self.derivative_vrs = [s.derivative.value_reference for s in description.states]
        self._active = False

    def _load(self, description: ModelDescription, unzip_dir: Path, label: str) -> None:
        """Load the shared library through fmpy's class for :attr:`INTERFACE` (no instance yet)."""
        import importlib

        self.description = description
        self.label = label
        self.version = description.fmi_version
        ident = description.model_identifiers.get(self.INTERFACE)
        if ident is None:
            raise FMUCallError(f"FMU {label!r} has no {self._interface_words} interface")
        module, name = self.FMPY_CLASSES["2.0" if self.version == "2.0" else "3.0"]
        with self._guarded("loading the shared library", ()):
            cls = getattr(importlib.import_module(module), name)
            self._fmu = cls(guid=description.guid, modelIdentifier=ident, unzipDirectory=str(unzip_dir),
                            instanceName="casapeak")

    @property
    def _interface_words(self) -> str:
        return "Model Exchange" if self.INTERFACE == "ModelExchange" else "Co-Simulation"

    def _initialise(self, parameters: dict[VariableInfo, object], t: float) -> None:
        """Instantiate, set ``parameters`` and run initialization mode at ``t`` (s), as FMI 2 and 3
        order those calls; the same for Model Exchange and Co-Simulation."""
        f = self._fmu
        with self._guarded(f"fmi{self.version[0]}Instantiate ({self._interface_words})", ()):
            f.instantiate()
        self._active = True
        names = [v.name for v in parameters]
        if self.version == "3.0":
            self._set(parameters, "setting parameters")
            with self._guarded("entering initialization mode", names):
                f.enterInitializationMode(startTime=t)
        else:
            with self._guarded("setting up the experiment", names):
                f.setupExperiment(startTime=t)
            self._set(parameters, "setting parameters")
            with self._guarded("entering initialization mode", names):
                f.enterInitializationMode()
        with self._guarded("exiting initialization mode", names):
            f.exitInitializationMode()

    # -- error handling ---------------------------------------------------------------------
    @contextmanager
    def _guarded(self, call: str, variables):
        from fmpy.fmi1 import FMICallException

        try:
            yield
        except FMUCallError:
            raise
        except FMICallException as exc:
            label = _STATUS.get(exc.status, f"illegal status {exc.status}")
            names = ", ".join(variables) if variables else "(none)"
            raise FMUCallError(
                f"FMU {self.label!r}: {exc.function} returned status {label!r} while {call}; "
                f"variables involved: {names}") from None
        except Exception as exc:  # fmpy raises bare Exception on failed instantiation / loading
            names = ", ".join(variables) if variables else "(none)"
            raise FMUCallError(f"FMU {self.label!r}: {call} failed: {exc}; variables involved: {names}") from None

    def _check_finite(self, values: np.ndarray, names, call: str):
        bad = ~np.isfinite(values)
        if bad.any():
            which = [f"{n}={v}" for n, v, b in zip(names, values, bad) if b]
            raise FMUCallError(f"FMU {self.label!r}: {call} returned non-finite values: {', '.join(which)}")

    # -- life cycle --------------------------------------------------------------------------
    def start(self, parameters: dict[VariableInfo, object], t: float = 0.0):
        """Instantiate, set parameters, initialise and enter continuous-time mode at ``t`` (s).

        Parameters
        ----------
        parameters : dict of VariableInfo to value
            Values set before initialisation, each with its type's setter (elements of an array
            parameter not given keep their start values).
        t : float, optional
            Start time, s.

        Raises
        ------
        FMUCallError
            If a call fails (naming the call and the variables) or the FMU asks to terminate
            during the initial event iteration.
        """
        f = self._fmu
        v3 = self.version == "3.0"
        self._initialise(parameters, t)
        with self._guarded("the initial event iteration", ()):
            for _ in range(_MAX_EVENT_ITERATIONS):
                if v3:
                    need_update, terminate = f.updateDiscreteStates()[:2]
                else:
                    need_update, terminate = f.newDiscreteStates()[:2]
                if terminate:
                    raise FMUCallError(f"FMU {self.label!r} asked to terminate during initialisation")
                if not need_update:
                    break
            f.enterContinuousTimeMode()
            f.setTime(t)

    def _set(self, values: dict[VariableInfo, object], call: str):
        def starts(groups):  # elements of an array parameter not given keep their start values
            return {g: [e.start for e in self.description.elements(g[1], g[0])] for g in groups}

        for var, value in values.items():
            with self._guarded(f"{call} ({_SETTERS[var.type_name]})", [var.name]):
                if var.array_size == 1:
                    self._write({var: value}, starts)
        arrays = {v: x for v, x in values.items() if v.array_size > 1}
        if arrays:
            with self._guarded(f"{call} (array parameters)", [v.name for v in arrays]):
                self._write(arrays, starts)

    def free(self):
        """Free the instance (the shared library stays loaded for the next one)."""
        if self._active:
            self._active = False
            f = self._fmu
            try:
                if self.version == "3.0":
                    f.fmi3FreeInstance(f.component)
                else:
                    f.fmi2FreeInstance(f.component)
            except Exception:  # freeing a broken instance must not mask the original error
                pass

    def close(self):
        self.free()
        try:
            self._fmu.freeLibrary()
        except Exception:
            pass

    # -- evaluation --------------------------------------------------------------------------
    def get_states(self) -> np.ndarray:
        x = np.zeros(self.n_states)
        if self.n_states:
            with self._guarded("reading the continuous states", self._state_names()):
                self._fmu.getContinuousStates(_pointer(x), self.n_states)
            self._check_finite(x, self._state_names(), "GetContinuousStates")
        return x

    def get_state_nominals(self) -> np.ndarray:
        x = np.ones(self.n_states)
        if self.n_states:
            with self._guarded("reading the state nominals", self._state_names()):
                self._fmu.getNominalsOfContinuousStates(_pointer(x), self.n_states)
        return x

    def set_states(self, x: np.ndarray):
        """Set the continuous state vector.

        Parameters
        ----------
        x : array_like
            One value per continuous state, in the model description's order (SI units of each).
        """
        x = np.ascontiguousarray(x, dtype=float)
        if self.n_states:
            with self._guarded("setting the continuous states", self._state_names()):
                self._fmu.setContinuousStates(_pointer(x), self.n_states)

    def _accessor(self, type_name: str, action: str):
        """fmpy's getter or setter for an FMI type (``action`` is 'get' or 'set')."""
        base = _SETTERS[type_name][3:]
        if self.version == "3.0" and type_name == "Enumeration":
            base = "Int64"  # FMI 3 enumerations are accessed as Int64 (FMI 2: as Integer)
        return getattr(self._fmu, f"{action}{base}")

    def _read(self, groups) -> dict:
        """(type, value reference, n_values) -> list of values; scalars of a type in one call."""
        out = {}
        scalars: dict[str, list[int]] = {}
        for type_name, vr, size in groups:
            if size == 1:
                scalars.setdefault(type_name, [])
                if vr not in scalars[type_name]:
                    scalars[type_name].append(vr)
            elif (type_name, vr, size) not in out:
                out[(type_name, vr, size)] = list(self._accessor(type_name, "get")([vr], nValues=size))
        for type_name, vrs in scalars.items():
            for vr, value in zip(vrs, self._accessor(type_name, "get")(vrs)):
                out[(type_name, vr, 1)] = [value]
        return out

    @staticmethod
    def _group(var: VariableInfo):
        return (var.type_name, var.value_reference, var.array_size)

    def _write(self, values: dict, fill):
        """Set {VariableInfo: value}; an array is set whole, its other elements from ``fill(group)``."""
        arrays: dict = {}
        scalars: dict[str, tuple[list, list]] = {}
        for var, value in values.items():
            if var.array_size > 1:
                arrays.setdefault(self._group(var), {})[var.element] = value
            else:
                vrs, vals = scalars.setdefault(var.type_name, ([], []))
                vrs.append(var.value_reference)
                vals.append(value)
        for type_name, (vrs, vals) in scalars.items():
            self._accessor(type_name, "set")(vrs, vals)
        if arrays:
            current = fill(list(arrays))
            for group, given in arrays.items():
                full = list(current[group])
                for k, value in given.items():
                    full[k] = value
                self._accessor(group[0], "set")([group[1]], full)

    def set_reals(self, variables, values):
        """Set real variables (FMI 2 Real; FMI 3 Float64 or Float32, arrays element-wise).

        Parameters
        ----------
        variables : sequence of VariableInfo
            The variables (inputs, or parameters before initialisation).
        values : sequence of float
            One value per variable.
        """
        names = [v.name for v in variables]
        with self._guarded("setting inputs", names):
            self._write({v: float(x) for v, x in zip(variables, values)}, self._read)

    def get_reals(self, variables) -> np.ndarray:
        """Read real variables (arrays element-wise); raises FMUCallError on NaN/inf, naming them.

        Parameters
        ----------
        variables : sequence of VariableInfo
            The variables to read (an FMI 3 array element is read from its array).

        Returns
        -------
        ndarray
            One value per variable.
        """
        names = [v.name for v in variables]
        call = "fmi3GetFloat64/fmi3GetFloat32" if self.version == "3.0" else "fmi2GetReal"
        with self._guarded("reading outputs", names):
            got = self._read([self._group(v) for v in variables])
        y = np.array([got[self._group(v)][v.element] for v in variables], dtype=float)
        self._check_finite(y, names, call)
        return y

    def derivatives(self) -> np.ndarray:
        dx = np.zeros(self.n_states)
        if self.n_states:
            names = [s.derivative.name for s in self.description.states]
            with self._guarded("evaluating the state derivatives", names):
                if self.version == "3.0":
                    self._fmu.getContinuousStateDerivatives(_pointer(dx), self.n_states)
                else:
                    self._fmu.getDerivatives(_pointer(dx), self.n_states)
            call = "fmi3GetContinuousStateDerivatives" if self.version == "3.0" else "fmi2GetDerivatives"
            self._check_finite(dx, names, call)
        return dx

    def directional_derivative(self, unknowns, knowns, seed) -> np.ndarray:
        """Directional derivative of ``unknowns`` along ``seed`` over ``knowns``.

        Parameters
        ----------
        unknowns, knowns : list of tuple or VariableInfo
            Entries ``(value reference, n_values, name)``, one per variable, an FMI 3 array counted
            with all its elements (a scalar VariableInfo may stand for its entry): the derivatives
            or outputs differentiated, and the states or inputs they are differentiated over.
        seed : sequence of float
            One value per known element: the direction.

        Returns
        -------
        ndarray
            One value per unknown element (zeros, without calling the FMU, when either list is
            empty).

        Raises
        ------
        FMUCallError
            If the FMU's call fails or returns NaN/inf.
        """
        unknowns = [_entry(v) for v in unknowns]
        knowns = [_entry(v) for v in knowns]
        n_unknown = sum(n for _, n, _ in unknowns)
        if n_unknown == 0 or not knowns:
            return np.zeros(n_unknown)  # nothing to ask: FMUs need not accept empty requests
        u_vrs = [vr for vr, _, _ in unknowns]
        k_vrs = [vr for vr, _, _ in knowns]
        names = [n for _, _, n in unknowns] + [n for _, _, n in knowns]
        with self._guarded("computing directional derivatives (method='finite-difference' avoids them)", names):
            if self.version == "3.0":
                raw = self._fmu.getDirectionalDerivative(u_vrs, k_vrs, list(map(float, seed)),
                                                         nSensitivity=n_unknown)
            else:
                raw = self._fmu.getDirectionalDerivative(u_vrs, k_vrs, list(map(float, seed)))
            out = np.array(raw, dtype=float)
        call = f"fmi{self.version[0]}GetDirectionalDerivative"
        self._check_finite(out, [f"d {n}" for _, size, n in unknowns for _ in range(size)], call)
        return out

    def _state_names(self):
        return [s.state.name for s in self.description.states]

    # -- raw access for sample loops (casapeak.fmu.simulation) -----------------------------------
    @property
    def component(self) -> ctypes.c_void_p:
        """The instance handle, for :meth:`native` calls."""
        return ctypes.c_void_p(self._fmu.component)

    def native(self, name: str):
        """A raw function pointer of the FMU's library (``fmi2GetReal``...), without fmpy's wrapper,
        returning the status as an int: for loops that call the FMU millions of times.

        Parameters
        ----------
        name : str
            The FMI function's C name, e.g. ``"fmi2GetReal"`` or ``"fmi3DoStep"``.
        """
        f = self._fmu.dll[name]
        f.restype = ctypes.c_int
        return f
