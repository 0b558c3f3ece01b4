"""A study configuration written for a given FMU (``casapeak init CONFIG --fmu FMU``).

The FMU's model description is read (nothing of its code is loaded) and the configuration gets:

- ``plant.inputs`` / ``plant.outputs``: the FMU's real inputs and outputs paired in declared order
  (the first ``min(n_inputs, n_outputs)``), or the pairs given as ``IN:OUT``;
- ``scan.axis`` (and ``design.axes``): the first pair's output, or the one given;
- ``design.frd_source``: ``"linearised"`` for a Model Exchange FMU, ``"identified"`` for a
  Co-Simulation-only one (identification switched on);
- ``controllers.preset``: ``"auto"`` (tuned from the plant's own FRD) where
  :mod:`casapeak.controllers.auto` is installed, else ``"rigid-body"``;
- a default disturbance: one line at the scanned output (see
  :data:`DEFAULT_LINE`), so the design has a peak to work on even for a plant without cogging;
- ``scan.pitch_parameter`` only if the FMU has a parameter of that name;
- ``scan.stroke`` of the scanned axis twice the scan's travel (unless it is a stage axis name),
  so that a loop that diverges stops the run early;
- an absolute FMU path and an absolute results folder next to the configuration file, so the
  file runs from any folder.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence
from pathlib import Path

from casapeak.config import STAGE_AXES, default_config, validate
from casapeak.exceptions import ConfigError
from casapeak.fmu.conformance import disturbance_name_problems, variable_kind

__all__ = ["config_for_fmu", "pair_names", "disturbance_name_problems", "DEFAULT_LINE"]

#: The default disturbance line: 5 Hz, 1 micro-unit of the scanned output (a designer edits it).
DEFAULT_LINE = {"freq_hz": 5.0, "amplitude": 1e-6, "harmonics": 1}


def pair_names(description, pairs: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """``(inputs, outputs)`` paired in declared order, or from ``IN:OUT`` strings.

    Parameters
    ----------
    description : ModelDescription
        The FMU's model description.
    pairs : sequence of str, optional
        ``"INPUT:OUTPUT"`` pairs; none given: the first ``min(n_inputs, n_outputs)`` real inputs
        and real outputs in declared order.

    Returns
    -------
    inputs, outputs : list of str
        The paired input and output names, pair ``i`` at position ``i``.

    Raises
    ------
    ConfigError
        No real inputs/outputs to pair, or a pair naming something that is not a real input /
        output (a parameter, a local, an unknown name), or an input or output paired twice;
        every bad pair is listed.
    """
    variables = {v.name: v for v in description.variables}
    real_in = [v.name for v in description.variables if v.causality == "input" and v.is_real]
    real_out = [v.name for v in description.variables if v.causality == "output" and v.is_real]
    if not pairs:
        n = min(len(real_in), len(real_out))
        if n == 0:
            raise ConfigError("the FMU has nothing to pair: a loop needs real inputs and real outputs",
                              [f"real inputs: {real_in}", f"real outputs: {real_out}"])
        return real_in[:n], real_out[:n]
    problems = []
    inputs, outputs = [], []
    for i, text in enumerate(pairs):
        name_in, sep, name_out = str(text).partition(":")
        if not sep or not name_in or not name_out:
            problems.append(f"--pair {text!r}: expected INPUT:OUTPUT")
            continue
        if name_in not in real_in:
            problems.append(f"--pair {text!r}: {name_in!r} is not a real input ({variable_kind(name_in, variables)}); "
                            f"the inputs are {real_in}")
        if name_out not in real_out:
            problems.append(f"--pair {text!r}: {name_out!r} is not a real output ({variable_kind(name_out, variables)}); "
                            f"the outputs are {real_out}")
        inputs.append(name_in)
        outputs.append(name_out)
    for what, names in (("input", inputs), ("output", outputs)):
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            problems.append(f"--pair: each {what} may be paired once; {dupes} appear more than once")
    if problems:
        raise ConfigError(f"{len(problems)} problem(s) with the pairs", problems)
    return inputs, outputs


def config_for_fmu(fmu, config_path, pairs: Sequence[str] | None = None, scan: str | None = None) -> dict:
    """A validated study configuration for ``fmu``, to be written at ``config_path``.

    Parameters
    ----------
    fmu : str or Path
        The FMU archive; only its model description is read.
    config_path : str or Path
        Where the configuration will be written: the results folder is
        ``<its folder>/results/<its stem>``.
    pairs : sequence of str, optional
        ``"INPUT:OUTPUT"`` pairs (see :func:`pair_names`); default: declared order.
    scan : str, optional
        The scanned output, one of the paired outputs; default: the first pair's.

    Returns
    -------
    dict
        The configuration, validated by :func:`casapeak.config.validate`.

    Raises
    ------
    ConfigError
        If there is no file at ``fmu``, the pairs are bad (:func:`pair_names`) or ``scan`` is not a
        paired output.
    FMUArchiveError, ModelDescriptionError
        If the archive or its model description fails the archive check
        (:func:`casapeak.fmu.archive.check_archive`).
    """
    from casapeak.fmu import check_archive

    fmu = Path(fmu).expanduser().resolve()
    if not fmu.is_file():
        raise ConfigError(f"--fmu: no FMU file at {fmu}")
    description = check_archive(fmu).description
    inputs, outputs = pair_names(description, pairs)
    if scan is None:
        scan = outputs[0]
    elif scan not in outputs:
        raise ConfigError(f"--scan {scan!r}: the scanned output must be one of the paired outputs {outputs} (an "
                          "output with an input of its own); pair it with --pair IN:" + scan)
    parameters = {v.name for v in description.variables if v.causality == "parameter"}
    model_exchange = "ModelExchange" in description.kinds
    config = default_config()
    config_path = Path(config_path).expanduser().resolve()
    config["plant"].update(fmu=str(fmu), inputs=inputs, outputs=outputs)
    auto = importlib.util.find_spec("casapeak.controllers.auto") is not None
    config["controllers"]["preset"] = "auto" if auto else "rigid-body"
    config["scan"].update(axis=scan, pitch_parameter="cogging_pitch_m" if "cogging_pitch_m" in parameters else "")
    if scan not in STAGE_AXES:
        # a stroke for the scanned axis (twice the scan's travel), so that a diverging loop stops
        # the run early; a stage axis keeps the stage's strokes
        from casapeak.scan import ScanSetpoint

        sc = config["scan"]
        travel = ScanSetpoint(velocity_m_s=sc["velocity_m_s"], scan_length_m=sc["velocity_m_s"] * sc["constant_velocity_s"],
                              accel_m_s2=sc["accel_m_s2"]).travel_m
        sc["stroke"] = {scan: float(f"{2 * travel:.3g}")}
    config["identification"]["enabled"] = not model_exchange
    # alpha scales with 1 / |d|, in the units of a plant's outputs: the paper's bracket [1e5, 1e7]
    # need not hold a new plant's optimum, so the bracket is wide (bisection is logarithmic in it)
    config["design"].update(axes=[scan], frd_source="linearised" if model_exchange else "identified",
                            alpha_min=1.0, alpha_max=1e12, widen_bracket=True)
    config["disturbance"]["lines"] = [{"at": f"output:{scan}", **DEFAULT_LINE}]
    config["output"]["folder"] = str(config_path.parent / "results" / config_path.stem)
    return validate(config, source=f"configuration for {fmu.name}")
