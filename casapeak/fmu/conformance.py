"""Check a study's FMU channels against the FMU's model description, before any code is loaded.

``casapeak check`` calls :func:`check_channels` so that a configuration that ``design`` would
reject (a misspelt input, a discrete output, a Boolean parameter given a number, a plant whose
size does not fit the controllers, an FMU without a binary for this machine) is refused at
once, with every problem listed. Only the archive's directory and ``modelDescription.xml`` are
read; the shared library is never opened.

:func:`default_channels` gives the channels a plant has by itself: its continuous real inputs
and outputs (its continuous states as outputs where it declares no usable outputs), which the
command line uses where the user names none.
"""

from __future__ import annotations

import difflib
import logging
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

from casapeak.exceptions import FMUError
from casapeak.fmu.archive import check_archive
from casapeak.fmu.description import ModelDescription, VariableInfo, parse_model_description

__all__ = ["DEFAULT_LOCATIONS", "check_channels", "default_channels", "read_description", "variable_kind",
           "disturbance_name_problems"]

logger = logging.getLogger(__name__)

#: Where each argument of :func:`check_channels` comes from in a study configuration.
DEFAULT_LOCATIONS = {
    "fmu": "plant.fmu", "inputs": "plant.inputs", "outputs": "plant.outputs",
    "parameters": "plant.parameters", "states": "operating_point.states",
    "input_values": "operating_point.inputs",
}


def read_description(path) -> ModelDescription:
    """The model description of an FMU archive, read without extracting or loading anything.

    Parameters
    ----------
    path : str or Path
        The FMU archive (.fmu).

    Returns
    -------
    ModelDescription
        Its parsed ``modelDescription.xml``.

    Raises
    ------
    FMUError
        Not a zip, or no ``modelDescription.xml`` at its root.
    ModelDescriptionError, CapabilityError
        As :func:`casapeak.fmu.description.parse_model_description`.
    """
    p = Path(path)
    try:
        with zipfile.ZipFile(p) as zf:
            infos = {i.filename.removeprefix("./"): i for i in zf.infolist()}
            info = infos.get("modelDescription.xml")
            if info is None:
                raise FMUError(f"FMU {str(p)!r} has no modelDescription.xml at the archive root")
            with zf.open(info) as f:
                xml = f.read(info.file_size + 1)
    except (OSError, zipfile.BadZipFile) as exc:
        raise FMUError(f"FMU {str(p)!r} cannot be read as a zip archive: {exc}") from None
    return parse_model_description(xml, source=f"{p}: modelDescription.xml")


def _as_description(description_or_path) -> ModelDescription:
    if isinstance(description_or_path, ModelDescription):
        return description_or_path
    return read_description(description_or_path)


def default_channels(description_or_path) -> tuple[list[str], list[str]]:
    """The FMU's own linearisable channels: (continuous real inputs, continuous real outputs).

    Where the FMU has no continuous real output, its continuous states stand in as outputs (a
    model such as ``der(x) = -k x`` is then still seen through its state).

    Parameters
    ----------
    description_or_path : ModelDescription or path of an FMU

    Returns
    -------
    (inputs, outputs) : tuple of two lists of str
        Names in declaration order (state-vector order for states).
    """
    desc = _as_description(description_or_path)
    inputs = [v.name for v in desc.variables if v.causality == "input" and v.is_continuous_real]
    outputs = [v.name for v in desc.variables if v.causality == "output" and v.is_continuous_real]
    if not outputs:
        outputs = [s.state.name for s in desc.states]
    return inputs, outputs


def _close(name, names) -> str:
    close = difflib.get_close_matches(str(name), list(names), n=3, cutoff=0.5)
    return f" (close matches: {', '.join(close)})" if close else ""


def _check_channel(where: str, name: str, pool: dict[str, VariableInfo], everything: dict[str, VariableInfo],
                   what: str) -> str | None:
    var = pool.get(name)
    if var is None:
        other = everything.get(name)
        if other is not None:
            return (f"{where}: {name!r} is not an {what} of the FMU (it is a {other.causality} variable); "
                    f"{what}s are: {', '.join(n for n, v in pool.items() if v.is_continuous_real) or '(none)'}")
        return (f"{where}: the FMU has no {what} named {name!r}{_close(name, pool)}; {what}s are: "
                f"{', '.join(n for n, v in pool.items() if v.is_continuous_real) or '(none)'}")
    reason = var.channel_problem()
    if reason is not None:
        return f"{where}: {what} {name!r} cannot be linearised: {reason}"
    return None


def check_channels(path, inputs: Sequence[str], outputs: Sequence[str], parameters: Mapping | Sequence = (),
                   states: Mapping | Sequence = (), input_values: Mapping | Sequence = (),
                   n_controller_axes: int | None = None,
                   locations: Mapping[str, str] | None = None, needs_model_exchange: bool = True) -> list[str]:
    """Every problem of a plant's channels against its FMU, reading only the description.

    Parameters
    ----------
    path : path
        The FMU file.
    inputs, outputs : sequence of str
        Input and output names (outputs may also be continuous states).
    parameters : mapping or sequence
        Parameter names (with values, where a mapping: the value's type is checked against the
        parameter's: a number for a real, an integer for an integer, true/false for a Boolean).
    states, input_values : mapping or sequence
        Names of operating-point states and inputs.
    n_controller_axes : int, optional
        Number of axes of the fixed controllers: inputs and outputs must have that many.
    locations : mapping, optional
        Where each argument comes from, as messages should name it (keys as in
        :data:`DEFAULT_LOCATIONS`, whose values are the default).
    needs_model_exchange : bool
        Whether the FMU must be linearisable (a Model Exchange binary for this platform); a study
        can also identify a Co-Simulation-only FMU's FRD, so it passes False.

    Returns
    -------
    list of str
        One message per problem, each starting with its location; empty if all is well.
    """
    where = dict(DEFAULT_LOCATIONS, **(locations or {}))
    problems: list[str] = []
    try:
        info = check_archive(path)
    except (FMUError, ValueError) as exc:  # the archive itself: platform, layout, description
        problems.append(f"{where['fmu']}: {exc}")
        info = None
    if info is not None and needs_model_exchange and "ModelExchange" not in info.kinds:
        problems.append(f"{where['fmu']}: the FMU has no Model Exchange binary for this platform, so it cannot be "
                        f"linearised (kinds with a binary: {', '.join(sorted(info.kinds))})")
    try:
        desc = info.description if info is not None else read_description(path)
    except (FMUError, ValueError) as exc:
        if not problems:
            problems.append(f"{where['fmu']}: {exc}")
        return problems
    everything = desc.by_name()
    state_pool = {s.state.name: s.state for s in desc.states}
    input_pool = {v.name: v for v in desc.variables if v.causality == "input"}
    output_pool = {v.name: v for v in desc.variables if v.causality == "output"}
    output_pool.update({n: v for n, v in state_pool.items() if n not in output_pool})
    for key, names, pool, what in (("inputs", inputs, input_pool, "input"), ("outputs", outputs, output_pool, "output")):
        for i, n in enumerate(names):
            problem = _check_channel(f"{where[key]}[{i}]", n, pool, everything, what)
            if problem:
                problems.append(problem)
    if n_controller_axes is not None:
        for key, names in (("inputs", inputs), ("outputs", outputs)):
            if len(names) != n_controller_axes:
                problems.append(f"{where[key]}: {len(names)} {key} given, but the fixed controllers have "
                                f"{n_controller_axes} axes (one {key[:-1]} per axis is expected)")
    param_pool = {v.name: v for v in desc.variables if v.causality == "parameter"}
    items = parameters.items() if isinstance(parameters, Mapping) else ((n, None) for n in parameters)
    for n, value in items:
        var = param_pool.get(n)
        if var is None:
            other = everything.get(n)
            why = f" (it is a {other.causality} variable)" if other is not None else _close(n, param_pool)
            problems.append(f"{where['parameters']}[{n!r}]: the FMU has no parameter named {n!r}{why}")
            continue
        if value is None:
            continue
        if var.type_name == "Boolean":
            ok = isinstance(value, bool)
        elif var.is_real:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        elif var.type_name in ("String", "Binary", "Clock"):
            ok = False
        else:
            ok = isinstance(value, int) and not isinstance(value, bool)
        if not ok:
            problems.append(f"{where['parameters']}[{n!r}]: parameter {n!r} is {var.type_name}; "
                            f"got {value!r} ({type(value).__name__})")
    for key, names, pool, what in (("states", states, state_pool, "state"),
                                   ("input_values", input_values, input_pool, "input")):
        for n in (names.keys() if isinstance(names, Mapping) else names):
            if n not in pool:
                problems.append(f"{where[key]}[{n!r}]: the FMU has no {what} named {n!r}{_close(n, pool)}")
            elif key == "input_values" and n not in inputs:
                problems.append(f"{where[key]}: {n!r} is not one of {where['inputs']} {list(inputs)}")
    logger.debug("checked %d inputs, %d outputs against %s: %d problems", len(inputs), len(outputs), path,
                 len(problems))
    return problems


def variable_kind(name: str, variables: dict) -> str:
    """What the FMU's variable ``name`` is, for a message saying why it cannot be used.

    Parameters
    ----------
    name : str
        The variable's name.
    variables : dict of str to VariableInfo
        The FMU's variables by name.
    """
    v = variables.get(name)
    return "the FMU has no such variable" if v is None else f"it is a {v.causality} of type {v.type_name}"


def disturbance_name_problems(config: dict, fmu_path) -> list[str]:
    """Problems of the ``[disturbance]`` table's ``input:NAME`` signals against the FMU's description.

    The plant's own channels, parameters and operating point are checked by
    :func:`casapeak.fmu.conformance.check_channels`; this adds the disturbance's inputs, so that
    :func:`casapeak.config.load_config` reports every name problem at once (no code is loaded).

    Parameters
    ----------
    config : StudyConfig
        A validated study configuration; nothing is checked unless ``plant.source`` is ``"fmu"``.
    fmu_path : str or Path
        The FMU whose model description the names are checked against.

    Returns
    -------
    list of str
        One message per disturbance component whose ``at`` is ``input:NAME`` with ``NAME`` not a
        real input of the FMU (empty: no problems).
    """
    if config.plant.source != "fmu":
        return []
    variables = {v.name: v for v in check_archive(fmu_path).description.variables}
    pool = [n for n, x in variables.items() if x.causality == "input" and x.is_real]
    problems = []
    for key in ("lines", "position_lines", "noise"):
        for i, comp in enumerate(getattr(config.disturbance, key)):
            kind, _, name = comp["at"].partition(":")
            v = variables.get(name)
            if kind == "input" and (v is None or v.causality != "input" or not v.is_real):
                problems.append(f"disturbance.{key}[{i}].at: {name!r} is not a real input of {Path(fmu_path).name} "
                                f"({variable_kind(name, variables)}); its inputs are {pool}")
    return problems
