"""An FMU extracted and loaded in *this* process, ready to be linearised at operating points.

:class:`LocalSession` is what runs inside the worker process in isolated mode (see
:mod:`casapeak.fmu.worker`) and directly in the caller in trusted, in-process mode. Requests
arrive already validated by :class:`casapeak.fmu.model.FMUModel` (names resolved, values
finite); each linearisation uses a fresh instance so that no state leaks between calls.
"""

from __future__ import annotations

import shutil
import weakref

import numpy as np

from dataclasses import dataclass
from pathlib import Path

from casapeak.docstrings import shared_parameters
from casapeak.fmu.archive import ArchiveInfo, extract_archive
from casapeak.fmu.description import ModelDescription
from casapeak.fmu.instance import MEInstance
from casapeak.fmu.linearise import LinearisationPoint, LinearModel, linearise_instance
from casapeak.fmu.wire import LINEARISE_REQUEST

__all__ = ["FMUContext", "LocalSession"]


@dataclass(frozen=True)
class FMUContext:
    """What a function run by :meth:`FMUModel.run` gets: the extracted FMU and its description.

    Attributes
    ----------
    path : str
        The .fmu file this process reads (in a worker: its private, read-only copy).
    sha256 : str
    unzip_dir : pathlib.Path
        Extraction folder (pass it to ``fmpy.simulate_fmu`` as the filename).
    description : ModelDescription
    source : str
        The .fmu file the caller named (the label of messages), of which ``path`` is a copy.
    """

    path: str
    sha256: str
    unzip_dir: Path
    description: ModelDescription
    source: str = ""


class LocalSession:
    """Extract ``info``'s archive to a private folder and load its Model Exchange binary.

    Parameters
    ----------
    info : ArchiveInfo
        From :func:`casapeak.fmu.archive.check_archive`.
    max_unpacked_bytes : int
        Extraction limit, in bytes.
    destination : path, optional
        Parent folder of the extraction folder (default: the system temp folder).
    label : str, optional
        The FMU as messages name it (default: ``info.path``; a worker reads a copy of the file
        the caller named).
    """

    def __init__(self, info: ArchiveInfo, max_unpacked_bytes: int, destination=None, label: str | None = None):
        self.info = info
        self.label = str(info.path) if label is None else str(label)
        self._dir = extract_archive(info, destination=destination, max_unpacked_bytes=max_unpacked_bytes)
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(self._dir), True)
        self._instance = None
        try:
            if "ModelExchange" in info.kinds:
                self._instance = MEInstance(info.description, self._dir, self.label)
                # A trial instantiation, so that an FMU that cannot even be instantiated fails at load.
                call = f"fmi{info.fmi_version[0]}Instantiate (Model Exchange, trial instantiation at load)"
                with self._instance._guarded(call, ()):
                    self._instance._fmu.instantiate()
                self._instance._active = True
                self._instance.free()
        except BaseException:
            self.close()
            raise

    def ping(self) -> str:
        return "ok"

    def run(self, function, args=(), kwargs=None):
        """``function(context, *args, **kwargs)`` with an :class:`FMUContext` of this FMU.

        Parameters
        ----------
        function : callable
            Called with the :class:`FMUContext` first; its result is returned.
        args : tuple, optional
            Further positional arguments.
        kwargs : dict, optional
            Keyword arguments.
        """
        context = FMUContext(path=str(self.info.path), sha256=self.info.sha256, unzip_dir=self._dir,
                             description=self.info.description, source=self.label)
        return function(context, *args, **(kwargs or {}))

    @shared_parameters(linearise_request=LINEARISE_REQUEST)
    def linearise(self, request: dict) -> LinearModel:
        """Linearise at the operating point in ``request`` (see FMUModel.linearise), on a fresh
        instance that is freed afterwards.

        Parameters
        ----------
        {{linearise_request}}

        Returns
        -------
        LinearModel
            ``A, B, C, D`` with their names, the method used, the cross-check and the metadata.
        """
        desc = self.info.description
        by_name = desc.by_name()
        inst = self._instance
        params = {by_name[n]: v for n, v in request["parameters"].items()}
        inst.start(params, t=request["t"])
        try:
            x0 = inst.get_states()
            state_names = [s.state.name for s in desc.states]
            if request["states"] is not None:
                for name, value in request["states"].items():
                    x0[state_names.index(name)] = value
            # States exported with initial="calculated" have no start value to set: they are set
            # here, after initialisation, with SetContinuousStates.
            inst.set_states(x0)
            inputs = [by_name[n] for n in request["inputs"]]
            outputs = [by_name[n] for n in request["outputs"]]
            u0 = np.array([request["input_values"][n] for n in request["inputs"]], dtype=float)
            point = LinearisationPoint(inputs=inputs, outputs=outputs, x0=x0, u0=u0)
            A, B, C, D, method, crosscheck, notes = linearise_instance(
                inst, desc, point, request["method"], request["provides_dd"],
                rel_step=request["rel_step"], crosscheck_rtol=request["crosscheck_rtol"], label=self.label)
        finally:
            inst.free()
        metadata = {
            "fmu_path": self.label,
            "fmu_sha256": self.info.sha256,
            "fmi_version": desc.fmi_version,
            "model_name": desc.model_name,
            "parameters": dict(request["all_parameters"]),
            "operating_point": {
                "t_s": request["t"],
                "states": dict(zip(state_names, map(float, x0))),
                "inputs": dict(zip(request["inputs"], map(float, u0))),
            },
            "notes": notes,
        }
        return LinearModel(A=A, B=B, C=C, D=D, states=tuple(state_names), inputs=tuple(request["inputs"]),
                           outputs=tuple(request["outputs"]), method=method, crosscheck=crosscheck,
                           metadata=metadata)

    def close(self):
        if self._instance is not None:
            self._instance.close()
            self._instance = None
        self._cleanup()
