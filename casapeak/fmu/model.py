"""The user-facing FMU: load, list variables, describe, linearise by name.

Everything that needs only the model description (names, causalities, sizes, values) is checked
here, in the caller, before any request reaches native code; the FMU work itself runs in a
:class:`~casapeak.fmu.session.LocalSession` (in-process, trusted FMUs) or a
:class:`~casapeak.fmu.worker.WorkerSession` (isolated worker process, the default).

Why isolated by default: an FMU a user brings is native code casapeak cannot vet, and a crash
in-process would take the caller (and any unsaved results) with it. The shipped stage FMU, built
from this repository's sources, may be loaded with ``isolated=False``; the cost of isolation is a
one-off worker start-up plus a small per-request overhead (``benchmarks/bench_linearise.py``).
"""

from __future__ import annotations

import difflib
import logging
import math
from numbers import Real

import numpy as np

from casapeak.exceptions import (CapabilityError, DataError, DimensionError, UnknownVariableError)
from casapeak.fmu.archive import DEFAULT_MAX_UNPACKED_BYTES, ArchiveInfo, check_archive
from casapeak.fmu.description import VariableInfo
from casapeak.fmu.linearise import (DEFAULT_CROSSCHECK_RTOL, DEFAULT_REL_STEP, METHODS, LinearModel)
from casapeak.fmu.worker import DEFAULT_MEMORY_LIMIT_BYTES

__all__ = ["SWEEP_HINT", "FMUModel", "load_fmu"]

logger = logging.getLogger(__name__)

SWEEP_HINT = ("identify its frequency response from a simulated sweep instead with "
              "casapeak.scan.identify")


class FMUModel:
    """A checked and loaded FMU. Create it with :func:`load_fmu`.

    Parameters
    ----------
    info : ArchiveInfo
        The archive check's result (:func:`casapeak.fmu.archive.check_archive`).
    session : LocalSession or WorkerSession
        Where the FMU's native code runs; closed by :meth:`close`.
    isolated : bool
        Whether ``session`` is a worker process.

    Attributes
    ----------
    path : pathlib.Path
    fmi_version : str
        ``'2.0'`` or ``'3.0'``.
    kinds : frozenset of str
        ``'ModelExchange'`` and/or ``'CoSimulation'`` (those with a binary for this platform).
    provides_directional_derivatives : bool
        Whether the Model Exchange interface declares directional derivatives (read from the
        XML under the version's own attribute name).
    file_sha256 : str
    isolated : bool
        Whether the FMU runs in a worker process.
    """

    def __init__(self, info: ArchiveInfo, session, isolated: bool):
        self._info = info
        self._session = session
        self.isolated = isolated
        self.path = info.path
        self.fmi_version = info.fmi_version
        self.kinds = frozenset(info.kinds)
        self.provides_directional_derivatives = bool(
            info.description.directional_derivatives.get("ModelExchange", False)
            and "ModelExchange" in info.kinds)
        self.file_sha256 = info.sha256
        self._by_name = info.description.by_name()

    # -- context management ------------------------------------------------------------------
    def close(self):
        """Free the FMU, end its worker and remove its extraction folder."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def protections(self) -> list[dict]:
        """What contains this FMU's native code: one ``{name, active, detail}`` per protection
        (see :mod:`casapeak.fmu.sandbox`), as the worker reported it applied."""
        if self._session is not None and hasattr(self._session, "protections"):
            return [dict(p) for p in self._session.protections]
        return [{"name": "isolation", "active": False,
                 "detail": "trusted mode: the FMU runs inside this process, with no limits"}]

    def __repr__(self):
        kinds = "+".join(sorted(self.kinds))
        return f"FMUModel({str(self.path)!r}, FMI {self.fmi_version}, {kinds}, isolated={self.isolated})"

    # -- variables ---------------------------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.state.name for s in self._info.description.states)

    def variables(self, causality: str | None = None) -> list[VariableInfo]:
        """Variables of the model, optionally only those of one causality.

        Parameters
        ----------
        causality : str, optional
            An FMI causality (``'input'``, ``'output'``, ``'parameter'``, ``'local'``, ...) or
            ``'state'`` for the continuous states (in state-vector order).
        """
        desc = self._info.description
        if causality is None:
            return list(desc.variables)
        if causality == "state":
            return [s.state for s in desc.states]
        known = sorted({v.causality for v in desc.variables} | {"state", "input", "output", "parameter", "local"})
        if causality not in known:
            raise DataError(f"causality {causality!r} is not one of {', '.join(known)}")
        return [v for v in desc.variables if v.causality == causality]

    def describe(self) -> str:
        """A table of the FMU: version, kinds, capabilities, inputs, outputs, parameters, states."""
        desc = self._info.description
        kinds = ", ".join(sorted(self.kinds))
        lines = [
            f"FMU {self.path}",
            f"  model {desc.model_name!r}, FMI {self.fmi_version}, {kinds}",
            f"  directional derivatives: {'yes' if self.provides_directional_derivatives else 'no'}; "
            f"linearisation: {'yes (Model Exchange)' if 'ModelExchange' in self.kinds else 'no (Co-Simulation only)'}",
            f"  platforms in archive: {', '.join(self._info.platforms)}",
            f"  sha256 {self.file_sha256}",
        ]

        def fmt(x):
            if x is None:
                return "-"
            if isinstance(x, float):
                return f"{x:.6g}"
            return str(x)

        def table(title, rows):
            lines.append("")
            lines.append(f"{title} ({len(rows)})")
            if not rows:
                return
            head = ("name", "type", "unit", "start", "nominal", "variability", "description")
            cells = [head] + [(v.name, v.type_name + (f" ({v.declared_type})" if v.declared_type else ""),
                               fmt(v.unit), fmt(v.start), fmt(v.nominal),
                               v.variability + (", clocked" if v.clocked else ""), fmt(v.description))
                              for v in rows]
            widths = [max(len(r[i]) for r in cells) for i in range(len(head) - 1)]
            for r in cells:
                lines.append(("  " + "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1]).rstrip())

        table("Inputs", self.variables("input"))
        table("Outputs", self.variables("output"))
        table("Parameters", self.variables("parameter"))
        table("States", self.variables("state"))
        return "\n".join(lines)

    def _unknown(self, name, pool, what):
        names = [v.name for v in pool]
        close = difflib.get_close_matches(str(name), names, n=5, cutoff=0.5)
        exists = self._by_name.get(name)
        why = f" (it exists, with causality {exists.causality!r})" if exists is not None else ""
        hint = f"; close matches: {', '.join(close)}" if close else ""
        shown = ", ".join(names[:60]) + (" ..." if len(names) > 60 else "")
        return UnknownVariableError(
            f"FMU {str(self.path)!r} has no {what} named {name!r}{why}{hint}; valid {what}s: {shown or '(none)'}")

    def _resolve(self, names, causality, what, errors: list):
        """Names of the requested inputs or outputs, each checked to be a usable channel.

        Default (``names`` None): every continuous real variable of that causality. Outputs may
        also name continuous states (their C row is the identity). Each bad name appends an
        error to ``errors`` (so that all of them are reported at once) and is left out.
        """
        desc = self._info.description
        pool = [v for v in desc.variables if v.causality == causality]
        if causality == "output":
            pool += [s.state for s in desc.states if s.state.causality != "output"]
        by = {v.name: v for v in pool}
        if names is None:
            return [v.name for v in pool if v.is_continuous_real and v.causality == causality]
        if isinstance(names, str):
            names = [names]
        out = []
        for n in names:
            if n not in by:
                errors.append(self._unknown(n, [v for v in pool if v.is_continuous_real], what))
                continue
            reason = by[n].channel_problem()
            if reason is not None:
                errors.append(CapabilityError(f"FMU {str(self.path)!r}: {what} {n!r} cannot be linearised: {reason}"))
            elif n in out:
                errors.append(DimensionError(f"{what} {n!r} is listed twice; each {what} once is expected"))
            else:
                out.append(n)
        return out

    def _raise_all(self, errors: list):
        """One error for every bad channel: itself where there is one, else all of them listed."""
        if len(errors) == 1:
            raise errors[0]
        if errors:
            kind = next((type(e) for e in errors if isinstance(e, UnknownVariableError)), type(errors[0]))
            raise kind(f"FMU {str(self.path)!r}: {len(errors)} of the requested inputs and outputs cannot be used:\n"
                       + "\n".join(f"  - {e}" for e in errors))

    @staticmethod
    def _finite(value, what):
        if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
            raise DataError(f"{what} must be a real number, got {value!r} ({type(value).__name__})")
        if not math.isfinite(float(value)):
            raise DataError(f"{what} must be finite, got {value!r}")
        return float(value)

    def _named_values(self, values, names, what, pool_what):
        """dict {name: value} or a sequence in ``names`` order -> dict, checked."""
        if values is None:
            return {}
        if isinstance(values, dict):
            out = {}
            for n, v in values.items():
                if n not in names:
                    pool = [self._by_name[m] for m in names]
                    raise self._unknown(n, pool, pool_what)
                out[n] = self._finite(v, f"{pool_what} {n!r}")
            return out
        arr = np.asarray(values, dtype=float) if not isinstance(values, str) else None
        if arr is None or arr.ndim != 1 or arr.size != len(names):
            shape = "a string" if arr is None else f"shape {arr.shape}"
            raise DimensionError(f"{what} must be a dict {{name: value}} or a sequence of {len(names)} values "
                                 f"in the order {list(names)}; got {shape}")
        return {n: self._finite(v, f"{pool_what} {n!r}") for n, v in zip(names, arr)}

    # -- linearisation -----------------------------------------------------------------------
    def linearise(self, inputs=None, outputs=None, parameters=None, states=None, input_values=None,
                  method: str = "auto", t: float = 0.0, rel_step: float = DEFAULT_REL_STEP,
                  crosscheck_rtol: float = DEFAULT_CROSSCHECK_RTOL) -> LinearModel:
        """Linearise the Model Exchange equations at an operating point.

        Parameters
        ----------
        inputs, outputs : list of str, optional
            Input and output names, in the column / row order wanted (default: all continuous
            real inputs / outputs in declaration order). Outputs may also be continuous states;
            elements of FMI 3 arrays are named ``'u[1]'``, ``'A[2,1]'`` (1-based, row-major).
            An empty list is allowed: a model without inputs is its A and C.
        parameters : dict, optional
            {parameter name: value} set before initialisation (others keep their start values).
        states : dict or sequence, optional
            State values set after initialisation ({name: value}, or all n_x values in state
            order); states not given keep their initial values.
        input_values : dict or sequence, optional
            Input values at the operating point (default: start value, or 0).
        method : {'auto', 'directional', 'finite-difference'}
            'auto' uses directional derivatives where the FMU provides them and computes finite
            differences too as a cross-check (warns past ``crosscheck_rtol``); otherwise FD.
        t : float
            Time of the operating point, in s.
        rel_step : float
            Relative finite-difference step (scaled by max(|value|, nominal)).
        crosscheck_rtol : float
            Warning threshold of the relative DD-vs-FD difference.

        Returns
        -------
        LinearModel

        Raises
        ------
        CapabilityError
            Co-Simulation-only FMU, 'directional' asked of an FMU without them, a channel that
            cannot be linearised (discrete, Integer, Boolean or clocked; the message says why),
            or nothing to linearise (no states and no inputs or no outputs).
        UnknownVariableError, DimensionError, DataError
            Bad names, sizes or values.
        FMUCallError, FMUCrashError, FMUTimeoutError
            The FMU failed, returned NaN/inf, crashed or hung.
        """
        if self._session is None:
            raise CapabilityError(f"FMU {str(self.path)!r} was closed; load it again with load_fmu")
        if "ModelExchange" not in self.kinds:
            raise CapabilityError(
                f"FMU {str(self.path)!r} is Co-Simulation only (FMI {self.fmi_version}): it has no Model "
                f"Exchange interface, so it cannot be linearised from its equations; {SWEEP_HINT}")
        if method not in METHODS:
            raise DataError(f"method {method!r} is not one of {', '.join(METHODS)}")
        if method == "directional" and not self.provides_directional_derivatives:
            raise CapabilityError(
                f"FMU {str(self.path)!r} does not provide directional derivatives "
                f"(providesDirectionalDerivative{'s' if self.fmi_version == '3.0' else ''} is not true); "
                f"use method='finite-difference' or 'auto'")
        t = self._finite(t, "t (s)")
        for name, val in (("rel_step", rel_step), ("crosscheck_rtol", crosscheck_rtol)):
            if self._finite(val, name) <= 0:
                raise DataError(f"{name} must be positive, got {val!r}")
        errors: list = []
        in_names = self._resolve(inputs, "input", "input", errors)
        out_names = self._resolve(outputs, "output", "output", errors)
        self._raise_all(errors)
        n_states = len(self.state_names)
        if n_states == 0 and not (in_names and out_names):
            raise CapabilityError(
                f"FMU {str(self.path)!r}: nothing to linearise: {n_states} continuous states, "
                f"{len(in_names)} inputs and {len(out_names)} outputs give an empty model (a model without "
                f"states needs at least one input and one output for its D matrix)")
        params = {v.name: v for v in self.variables("parameter")}
        given_params = {}
        for n, v in (parameters or {}).items():
            if n not in params:
                raise self._unknown(n, list(params.values()), "parameter")
            var = params[n]
            if var.type_name == "Boolean":
                if not isinstance(v, (bool, np.bool_)):
                    raise DataError(f"parameter {n!r} is Boolean; got {v!r}")
                given_params[n] = bool(v)
            elif var.is_real:
                given_params[n] = self._finite(v, f"parameter {n!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                    raise DataError(f"parameter {n!r} is {var.type_name}; expected an integer, got {v!r}")
                given_params[n] = int(v)
        all_params = {v.name: v.start for v in params.values()}
        all_params.update(given_params)
        state_values = None if states is None else self._named_values(states, self.state_names, "states", "state")
        iv = self._named_values(input_values, in_names, "input_values", "input")
        full_inputs = {}
        for n in in_names:
            start = self._by_name[n].start
            full_inputs[n] = iv.get(n, float(start) if start is not None else 0.0)
        request = {
            "inputs": in_names, "outputs": out_names, "parameters": given_params,
            "all_parameters": all_params, "states": state_values, "input_values": full_inputs,
            "method": method, "provides_dd": self.provides_directional_derivatives, "t": t,
            "rel_step": float(rel_step), "crosscheck_rtol": float(crosscheck_rtol),
        }
        lin = self._session.linearise(request)
        for note in self._shape_notes(lin):
            lin.metadata.setdefault("notes", []).append(note)
            logger.info("%s: %s", self.path, note)
        return lin

    @staticmethod
    def _shape_notes(lin: LinearModel) -> list[str]:
        """What a linear model of an unusual shape is, said rather than left to be noticed."""
        notes = []
        if not lin.states:
            notes.append("no continuous states: the model is its D matrix (a static gain)")
        if not lin.inputs:
            notes.append("no inputs: the model is dx/dt = A x, y = C x; it has no frequency response")
        return notes

    linearize = linearise

    def run(self, function, *args, **kwargs):
        """Run ``function(context, *args, **kwargs)`` where the FMU lives (the worker if isolated).

        For FMU work casapeak does not wrap itself, e.g. a simulation with ``fmpy.simulate_fmu``
        on ``context.unzip_dir``; it gets the same time limit, memory limit and crash handling
        as :meth:`linearise`. In isolated mode ``function`` must be importable by name (a
        module-level function) and its arguments picklable; its result comes back as data only
        (numbers, strings, arrays, lists, tuples, dicts and the classes of
        :data:`casapeak.fmu.wire.WIRE_CLASSES`), never unpickled.

        Parameters
        ----------
        function : callable
            Called with a :class:`~casapeak.fmu.session.FMUContext` first.
        """
        if self._session is None:
            raise CapabilityError(f"FMU {str(self.path)!r} was closed; load it again with load_fmu")
        return self._session.run(function, args, kwargs)


def load_fmu(path, isolated: bool = True, timeout_s: float = 60.0,
             max_unpacked_bytes: int = DEFAULT_MAX_UNPACKED_BYTES,
             memory_limit_bytes: int = DEFAULT_MEMORY_LIMIT_BYTES) -> FMUModel:
    """Check an FMU archive, then load it in a worker process (default) or in-process.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.fmu`` file.
    isolated : bool
        True (default): run the FMU in a worker process with ``timeout_s`` and
        ``memory_limit_bytes``, so that a crash or hang cannot end the caller. False: load it
        into this process (faster; only for trusted FMUs such as the shipped stage FMU).
    timeout_s : float
        Time limit of each FMU request (load, linearise) in isolated mode, in seconds.
    max_unpacked_bytes : int
        Zip-bomb limit on the unpacked size, in bytes.
    memory_limit_bytes : int
        Address-space limit of the worker (``RLIMIT_AS``), in bytes.

    Returns
    -------
    FMUModel
    """
    for name, val in (("timeout_s", timeout_s), ("max_unpacked_bytes", max_unpacked_bytes),
                      ("memory_limit_bytes", memory_limit_bytes)):
        if isinstance(val, bool) or not isinstance(val, (Real, np.integer)) or not val > 0 or not math.isfinite(val):
            raise DataError(f"{name} must be a positive number, got {val!r}")
    info = check_archive(path, max_unpacked_bytes=max_unpacked_bytes)
    if isolated:
        from casapeak.fmu.worker import WorkerSession

        session = WorkerSession(info, max_unpacked_bytes, timeout_s=timeout_s,
                                memory_limit_bytes=memory_limit_bytes)
    else:
        from casapeak.fmu.session import LocalSession

        session = LocalSession(info, max_unpacked_bytes)
    return FMUModel(info, session, isolated=bool(isolated))
