"""A study configuration written for a given FMU (``casapeak init CONFIG --fmu FMU``).

The FMU's model description is read, and its code run in a worker process (``isolated``) to
measure its responses; the configuration gets:

- ``plant.inputs`` / ``plant.outputs``: inputs paired with outputs by the strength of their
  response (:func:`pair_by_response`: from the linearisation's band gains for a Model Exchange
  FMU, from an open-loop multisine identification for a Co-Simulation-only one), or the pairs
  given as ``IN:OUT``. A pair whose response is zero is never made; inputs that are disturbance
  channels (:func:`disturbance_inputs`: named ``d_*``, ``floor_*``, ``disturbance*``..., or so
  described) are left out, and the configuration's header says which and why;
- ``scan.axis`` (and ``design.axes``): the first pair's output, or the one given;
- ``design.frd_source``: ``"linearised"`` for a Model Exchange FMU, ``"identified"`` for a
  Co-Simulation-only one (identification switched on);
- ``controllers.preset``: ``"auto"`` (tuned from the plant's own FRD,
  :mod:`casapeak.controllers.auto`);
- a default disturbance: one line at the scanned output (see :data:`DEFAULT_LINE`), so the design
  has a peak to work on even for a plant without cogging, marked ``disturbance.placeholder = true``;
- ``scan.constant_velocity_s``: long enough for :data:`LINE_PERIODS` periods of the lowest line
  after the settling time of the scanned axis's tuned loop (:meth:`ScanSetup.settle_for`; a PI
  loop's ``scan.settle_s`` is :data:`PI_SETTLE_TIME_CONSTANTS` of its integral zero), and a
  design grid from half the lowest line to five times the highest (the peak search's band);
- ``scan.feedforward_mass_kg = 0`` where the scanned axis is not a rigid body (its acceleration
  feedforward ``m a`` is a mass's);
- ``scan.pitch_parameter`` only if the FMU has a parameter of that name;
- ``scan.stroke`` of the scanned axis twice the scan's travel (unless it is a stage axis name),
  so that a loop that diverges stops the run early;
- an absolute FMU path and an absolute results folder next to the configuration file, so the
  file runs from any folder.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from casapeak.config import STAGE_AXES, StudyConfig, default_config, validate
from casapeak.exceptions import CasapeakError, ConfigError
from casapeak.fmu.conformance import disturbance_name_problems, variable_kind

__all__ = ["config_for_fmu", "init_for_fmu", "pair_names", "pair_by_response", "Pairing", "disturbance_inputs",
           "DEFAULT_LINE", "LINE_PERIODS", "PI_SETTLE_TIME_CONSTANTS", "ZERO_RESPONSE"]

log = logging.getLogger(__name__)

#: The default disturbance line: 5 Hz, 1 micro-unit of the scanned output (a designer edits it).
DEFAULT_LINE = {"freq_hz": 5.0, "amplitude": 1e-6, "harmonics": 1}
#: Periods of the lowest line the constant-velocity window holds after the settling time.
LINE_PERIODS = 5
#: Time constants of a PI loop's integral zero left out of the window after the acceleration.
PI_SETTLE_TIME_CONSTANTS = 20.0
#: A response below this fraction of the output's strongest response (to any input) is zero.
ZERO_RESPONSE = 1e-6
#: A pair is made only where the output responds at least this much, relative to its strongest
#: response, to the input: below it the output is another input's.
WEAK_PAIR = 1e-2
#: Band of the response strengths, Hz (the design band's lines).
GAIN_BAND_HZ = (1.0, 100.0)

#: Names of disturbance channels: ``d_F``, ``dist_x``, ``disturbance_force``, ``floor_acc_x``, ``noise_y``.
_DISTURBANCE_NAME = re.compile(r"^(d|dist|disturbance|floor|ground|noise)(_|\[|$)|disturbance", re.IGNORECASE)
#: Words of a description that declare an input a disturbance (an exogenous excitation, not a command).
_DISTURBANCE_WORDS = re.compile(r"\b(disturbance|floor|ground|noise|vibration)s?\b", re.IGNORECASE)


def _quoted(name: str) -> str:
    """A name as a JSON string: quotes, newlines and control characters escaped (safe in a comment)."""
    return json.dumps(str(name))


def disturbance_inputs(description) -> dict[str, str]:
    """The real inputs that are disturbance channels, with the reason: ``{name: reason}``.

    An input is one when its name says so (``d_F``, ``dist_x``, ``disturbance_force``,
    ``floor_acc_x``, ``noise_y``) or its description in the model description names an exogenous
    excitation ("disturbance", "floor", "ground", "noise", "vibration").

    Parameters
    ----------
    description : ModelDescription
        The FMU's model description.
    """
    out = {}
    for v in description.variables:
        if v.causality != "input" or not v.is_real:
            continue
        if _DISTURBANCE_NAME.search(v.name):
            out[v.name] = "named as a disturbance input"
        elif v.description and _DISTURBANCE_WORDS.search(v.description):
            out[v.name] = f"declared a disturbance in its description ({_quoted(v.description)})"
    return out


def pair_names(description, pairs: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """``(inputs, outputs)`` paired in declared order, or from ``IN:OUT`` strings.

    Parameters
    ----------
    description : ModelDescription
        The FMU's model description.
    pairs : sequence of str, optional
        ``"INPUT:OUTPUT"`` pairs; none given: the first ``min(n_inputs, n_outputs)`` real inputs
        and real outputs in declared order (:func:`pair_by_response` pairs by response instead).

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


@dataclass
class Pairing:
    """Inputs paired with outputs by the strength of their response (:func:`pair_by_response`).

    Attributes
    ----------
    inputs, outputs : list of str
        The pairs, pair ``i`` at position ``i``, in the outputs' declared order.
    relative : list of float
        Each pair's response relative to its output's strongest response to an input that is not a
        disturbance (1: the output responds most to its own input).
    left_out_inputs, left_out_outputs : dict of str to str
        What was not paired, with the reason.
    gains : ndarray, shape (n_outputs, n_inputs)
        The band gains of every output to every input (output units per input unit), geometric
        mean of ``|G_ij(j w)|`` over :data:`GAIN_BAND_HZ`.
    all_inputs, all_outputs : list of str
        The rows and columns of ``gains``.
    source : str
        Where the responses came from ("linearisation" or "open-loop identification").
    """

    inputs: list[str]
    outputs: list[str]
    relative: list[float]
    left_out_inputs: dict[str, str]
    left_out_outputs: dict[str, str]
    gains: np.ndarray
    all_inputs: list[str]
    all_outputs: list[str]
    source: str = ""

    def notes(self) -> list[str]:
        """What the pairing did, one line per fact (the configuration's header)."""
        lines = [f"inputs paired with outputs by the strength of their response ({self.source}, band gains "
                 f"{GAIN_BAND_HZ[0]:g}-{GAIN_BAND_HZ[1]:g} Hz):"]
        lines += [f"  {_quoted(i)} -> {_quoted(o)} (relative response {r:.3g})"
                  for i, o, r in zip(self.inputs, self.outputs, self.relative)]
        lines += [f"left out: input {_quoted(n)}: {why}" for n, why in self.left_out_inputs.items()]
        lines += [f"left out: output {_quoted(n)}: {why}" for n, why in self.left_out_outputs.items()]
        return lines


def pair_by_response(gains, inputs: Sequence[str], outputs: Sequence[str],
                     disturbances: dict[str, str] | None = None) -> Pairing:
    """Pair inputs with outputs by the strength of their response, never where it is zero.

    Each output's gains are divided by its strongest gain to an input that is not a disturbance,
    so that outputs in different units compare: ``R_ij = 1`` where output ``i`` responds most to
    input ``j``. The pairs maximise ``prod R_ij`` over one-to-one matchings of
    outputs with the inputs that are not disturbances (``scipy.optimize.linear_sum_assignment``;
    ties go to the output and input declared first). A pair with ``R_ij < WEAK_PAIR`` (the output
    is another input's) or a zero response (``R_ij < ZERO_RESPONSE``, or an output that responds
    to nothing) is not made.

    Parameters
    ----------
    gains : array_like, shape (n_outputs, n_inputs)
        Band gains ``|G_ij|`` (>= 0), output units per input unit.
    inputs, outputs : sequence of str
        The columns and rows of ``gains``, in declared order.
    disturbances : dict of str to str, optional
        Inputs that are disturbance channels, with the reason (:func:`disturbance_inputs`).

    Returns
    -------
    Pairing

    Raises
    ------
    ConfigError
        No pair can be made (every response zero, or only disturbance inputs), saying why.
    """
    from scipy.optimize import linear_sum_assignment

    G = np.asarray(gains, dtype=float)
    inputs, outputs = list(inputs), list(outputs)
    disturbances = dict(disturbances or {})
    G = np.where(np.isfinite(G), np.abs(G), 0.0)
    actuators = [j for j, n in enumerate(inputs) if n not in disturbances]
    # each output's responses relative to its strongest to an actuator (disturbance inputs, often in
    # other units, e.g. a floor acceleration against a force, take no part in it)
    row_max = G[:, actuators].max(axis=1) if actuators and G.size else np.zeros(len(outputs))
    left_out_outputs = {o: "its response to every input is zero" for o, m in zip(outputs, row_max)
                        if not m > 0 and not np.any(G[outputs.index(o)] > 0)}
    left_out_outputs.update({o: "it responds to the disturbance inputs only" for o, m in zip(outputs, row_max)
                             if not m > 0 and o not in left_out_outputs})
    R = np.divide(G, row_max[:, None], out=np.zeros_like(G), where=row_max[:, None] > 0)
    rows = [i for i, o in enumerate(outputs) if o not in left_out_outputs]
    pairs: list[tuple[int, int]] = []
    if actuators and rows:
        sub = R[np.ix_(rows, actuators)]
        usable = sub >= WEAK_PAIR
        with np.errstate(divide="ignore"):
            cost = np.where(usable, -np.log(np.where(usable, sub, 1.0)), 1e6)
        # ties: the earlier declared output and input (a cost far below any real difference)
        cost = cost + 1e-9 * (np.arange(len(rows))[:, None] + np.arange(len(actuators))[None, :])
        r_idx, c_idx = linear_sum_assignment(cost)
        pairs = sorted((rows[r], actuators[c]) for r, c in zip(r_idx, c_idx) if usable[r, c])
    paired_in = {j for _, j in pairs}
    paired_out = {i for i, _ in pairs}
    left_out_inputs = dict(disturbances)
    for j in actuators:
        if j in paired_in:
            continue
        col = R[:, j]
        if not np.any(G[:, j] > ZERO_RESPONSE * np.maximum(row_max, 1e-300)):
            left_out_inputs[inputs[j]] = "no output responds to it (a zero response)"
        elif np.max(col) < WEAK_PAIR:
            left_out_inputs[inputs[j]] = (f"no output responds mainly to it (at most {np.max(col):.2g} of an "
                                          "output's strongest response): a disturbance channel?")
        else:
            left_out_inputs[inputs[j]] = "every output it drives is paired with an input it responds to more"
    for i, o in enumerate(outputs):
        if i not in paired_out and o not in left_out_outputs:
            strongest = inputs[actuators[int(np.argmax(G[i, actuators]))]]
            left_out_outputs[o] = f"the input it responds to most, {_quoted(strongest)}, is paired with another output"
    if not pairs:
        raise ConfigError("no input can be paired with an output: every response is zero or every input a "
                          "disturbance; give the pairs with --pair IN:OUT",
                          [f"input {n}: {why}" for n, why in left_out_inputs.items()]
                          + [f"output {n}: {why}" for n, why in left_out_outputs.items()])
    return Pairing([inputs[j] for _, j in pairs], [outputs[i] for i, _ in pairs], [float(R[i, j]) for i, j in pairs],
                   left_out_inputs, left_out_outputs, G, inputs, outputs)


def _band_gains(frd) -> np.ndarray:
    """Geometric mean of ``|G_ij(j w)|`` over :data:`GAIN_BAND_HZ`, on 60 log-spaced points (so that a
    linear grid, an identification's, weighs the band as a log grid does); 0 where the response is zero."""
    f = frd.freq_hz
    lo, hi = max(GAIN_BAND_HZ[0], float(f[0])), min(GAIN_BAND_HZ[1], float(f[-1]))
    mag = np.abs(frd.interpolate(2 * np.pi * np.geomspace(lo, hi, 60)).response)
    peak = mag.max(axis=2)
    with np.errstate(divide="ignore"):
        logs = np.log(np.maximum(mag, 1e-300))
    return np.where(peak > 0, np.exp(logs.mean(axis=2)), 0.0)


def _open_loop_response(context, inputs, outputs, sample_rate_hz, rms, seed):
    """Open-loop FRD of every output to every input (a Co-Simulation-only FMU), in the worker, on the
    FMU file the worker holds (``context.path``: the worker may read nothing else).

    identify_open_loop pairs one input per output: the outputs are measured in groups of
    ``len(inputs)`` (the last group padded with the first outputs), each group a full experiment.
    Returns ``(omega, real, imag)`` of the ``(n_out, n_in, n_freq)`` response."""
    from casapeak.scan.open_loop import identify_open_loop

    fmu_path = context.path
    n_in = len(inputs)
    outputs = list(outputs)
    rows = {}
    for start in range(0, len(outputs), n_in):
        group = outputs[start:start + n_in]
        padded = group + [o for o in outputs if o not in group][:n_in - len(group)]
        if len(padded) < n_in:  # fewer outputs than inputs: one experiment per input group instead
            break
        res = identify_open_loop(fmu_path, inputs, padded, band_hz=(GAIN_BAND_HZ[0], 500.0), periods=2,
                                 transient_periods=1, rms=rms, seed=seed, sample_rate_hz=sample_rate_hz,
                                 sensor_noise=False)
        for k, o in enumerate(padded):
            rows.setdefault(o, res.frd.response[k])
        omega = res.frd.omega
    if len(rows) < len(outputs):  # more inputs than outputs: each output with groups of the inputs
        cols = {}
        for start in range(0, n_in, len(outputs)):
            group = list(inputs[start:start + len(outputs)])
            padded = group + [i for i in inputs if i not in group][:len(outputs) - len(group)]
            res = identify_open_loop(fmu_path, padded, outputs, band_hz=(GAIN_BAND_HZ[0], 500.0), periods=2,
                                     transient_periods=1, rms=rms, seed=seed, sample_rate_hz=sample_rate_hz,
                                     sensor_noise=False)
            for k, i in enumerate(padded):
                cols.setdefault(i, res.frd.response[:, k])
            omega = res.frd.omega
        response = np.stack([cols[i] for i in inputs], axis=1)
    else:
        response = np.stack([rows[o] for o in outputs], axis=0)
    return omega, response.real, response.imag


def plant_responses(fmu, description, parameters=None, isolated: bool = True, grid=None,
                    sample_rate_hz: float = 10_000.0, rms: float = 20.0, seed: int = 1):
    """The FRD of every continuous real output to every continuous real input, with the loop delay.

    A Model Exchange FMU is linearised at its start values (and ``parameters``) and evaluated on
    ``grid`` with :data:`casapeak.loop.LOOP_DELAY_S`; a Co-Simulation-only FMU is identified open
    loop by a multisine (1-500 Hz, 1 Hz apart; the sampled loop's hold and delay included).

    Parameters
    ----------
    fmu : Path
        The FMU archive.
    description : ModelDescription
        Its model description.
    parameters : dict, optional
        FMU parameter values.
    isolated : bool
        Run the FMU in a worker process.
    grid : array_like, optional
        rad/s (Model Exchange); default the paper's grid at 400 points.
    sample_rate_hz : float
        The loop's sample rate (the identification's), Hz.
    rms : float
        RMS of the identification's multisine per input (input units).
    seed : int
        Seed of the multisine's phases.

    Returns
    -------
    (FRD, str)
        The response and where it came from.
    """
    from casapeak.fmu import load_fmu
    from casapeak.frd import FRD, paper_grid_rad_s
    from casapeak.loop import LOOP_DELAY_S

    inputs = [v.name for v in description.variables if v.causality == "input" and v.is_continuous_real]
    outputs = [v.name for v in description.variables if v.causality == "output" and v.is_continuous_real]
    if not inputs or not outputs:
        raise ConfigError("the FMU has nothing to pair: a loop needs continuous real inputs and outputs",
                          [f"continuous real inputs: {inputs}", f"continuous real outputs: {outputs}"])
    omega = paper_grid_rad_s(400) if grid is None else np.asarray(grid, dtype=float)
    with load_fmu(fmu, isolated=isolated) as model:
        if "ModelExchange" in description.kinds:
            lin = model.linearise(inputs=inputs, outputs=outputs, parameters=parameters or None)
            return FRD.from_state_space(lin.A, lin.B, lin.C, lin.D, omega, inputs=lin.inputs, outputs=lin.outputs,
                                        input_delay_s=LOOP_DELAY_S), "linearisation"
        from casapeak.scan.c_loop import library

        library()  # built here: the worker may not start a compiler
        w, re_, im = model.run(_open_loop_response, inputs, outputs, sample_rate_hz, rms, seed)
    return FRD(np.asarray(w), np.asarray(re_) + 1j * np.asarray(im), inputs, outputs,
               {"source": "open-loop multisine"}), "open-loop identification"


def _scan_length(raw: dict, P, notes: list[str], stage_mass: bool = False) -> None:
    """``scan.constant_velocity_s`` for :data:`LINE_PERIODS` periods of the lowest line after the settling
    time of the scanned axis's auto-tuned loop, and the acceleration feedforward: "auto" on a rigid body
    (or a stage translation with its ``mass_kg``, ``stage_mass``), the mass line's mass at the crossover
    where the plant is a mass there only (above its springs), 0 where it is not a mass at all."""
    from casapeak.controllers.auto import PLANT_TYPES, AutoTuneSettings, auto_tune, plant_type
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.plant_recipe import ScanSetup

    sc = raw["scan"]
    scan = P.outputs[0]
    kind, phase = plant_type(P.response[0, 0], P.omega, LOOP_DELAY_S)
    what = PLANT_TYPES.get(kind, f"a plant whose phase at {P.freq_hz[0]:.3g} Hz is {phase:+.0f} deg")
    lowest = min(line["freq_hz"] for line in raw["disturbance"]["lines"])
    dc, cc = raw["design"], raw["controllers"]
    try:
        res = auto_tune(P, AutoTuneSettings(phase_margin_deg=float(cc["phase_margin_deg"]),
                                            sample_rate_hz=float(cc["sample_rate_hz"]),
                                            circle_gm_db=float(dc["gain_margin_db"]),
                                            circle_pm_deg=float(dc["phase_margin_deg"])))
    except CasapeakError as err:
        if kind != 2 and not stage_mass:
            sc["feedforward_mass_kg"] = 0.0
            notes.append(f"scan.feedforward_mass_kg = 0: the scanned axis is {what}, not a mass")
        notes.append(f"scan.constant_velocity_s kept at {sc['constant_velocity_s']:g} s: the scanned axis's loop "
                     f"could not be tuned here ({str(err).splitlines()[0][:200]})")
        return
    axis = res.axes[scan]
    fc = float(axis["crossover_hz"])
    if axis["structure"] != "PID":
        sc["feedforward_mass_kg"] = 0.0
        notes.append(f"scan.feedforward_mass_kg = 0: the scanned axis is {what}, not a mass at its crossover "
                     f"({axis['slope_at_crossover_db_per_decade']:+.0f} dB/decade there): no m a feedforward")
    elif kind != 2 and not stage_mass:
        sc["feedforward_mass_kg"] = float(f"{axis['plant']['fitted_mass']:.4g}")
        notes.append(f"scan.feedforward_mass_kg = {sc['feedforward_mass_kg']:g}: the scanned axis is {what}, a "
                     f"mass line at its crossover {fc:.3g} Hz only; its mass read there")
    settle = ScanSetup.settle_for(fc)
    if axis["structure"] == "PI":
        # a PI loop's slowest pole lies below its integral zero fc / integral_ratio (on a current loop
        # 1/(L s + R) at 53 Hz: -27 1/s against the zero's 42 rad/s), and on a type-0 or type-1 plant the
        # ramp-tracking transient it carries is many times a line's share of the error: wait
        # PI_SETTLE_TIME_CONSTANTS of the zero's time constant (settle_for's five suit a PID on a mass)
        tau_i = res.settings.integral_ratio / (2 * math.pi * fc)
        settle = max(settle, math.ceil(PI_SETTLE_TIME_CONSTANTS * tau_i * 100.0) / 100.0)
        sc["settle_s"] = settle
    needed = settle + LINE_PERIODS / lowest
    if needed > sc["constant_velocity_s"]:
        sc["constant_velocity_s"] = math.ceil(needed * 10.0) / 10.0
    settled = (f"scan.settle_s = {settle:g} s, {PI_SETTLE_TIME_CONSTANTS:g} time constants of its integral zero"
               if axis["structure"] == "PI" else f"settling {settle:.3g} s")
    notes.append(f"scan.constant_velocity_s = {sc['constant_velocity_s']:g} s: the scanned axis's tuned loop "
                 f"({axis['structure']}) crosses over at {fc:.3g} Hz ({settled}), then {LINE_PERIODS} "
                 f"periods of the lowest line ({lowest:g} Hz)")


def _grid_covers_the_lines(raw: dict, notes: list[str]) -> None:
    """The design grid reaches a factor 2 below the lowest line and holds every line's harmonics in the
    peak search's band (its lower fifth: the pipeline searches up to ``grid.f_max_hz / 5``)."""
    g = raw["grid"]
    lines = raw["disturbance"]["lines"]
    lowest = min(line["freq_hz"] for line in lines)
    highest = max(line["freq_hz"] * line.get("harmonics", 1) for line in lines)
    if g["f_min_hz"] > lowest / 2:
        g["f_min_hz"] = float(f"{lowest / 2:.3g}")
        notes.append(f"grid.f_min_hz = {g['f_min_hz']:g}: half the lowest line")
    if g["f_max_hz"] < 5 * highest:
        g["f_max_hz"] = float(f"{min(5 * highest, 0.45 * raw['controllers']['sample_rate_hz']):.3g}")
        notes.append(f"grid.f_max_hz = {g['f_max_hz']:g}: five times the highest line's harmonic")


def init_for_fmu(fmu, config_path, pairs: Sequence[str] | None = None, scan: str | None = None,
                 isolated: bool = True) -> tuple[StudyConfig, list[str]]:
    """A validated study configuration for ``fmu`` and the notes on how it was made (its header).

    Parameters
    ----------
    fmu : str or Path
        The FMU archive.
    config_path : str or Path
        Where the configuration will be written: the results folder is
        ``<its folder>/results/<its stem>``.
    pairs : sequence of str, optional
        ``"INPUT:OUTPUT"`` pairs (see :func:`pair_names`); default: by response
        (:func:`pair_by_response`).
    scan : str, optional
        The scanned output, one of the paired outputs; default: the first pair's.
    isolated : bool
        Run the FMU's code (the linearisation or identification) in a worker process.

    Returns
    -------
    (StudyConfig, list of str)
        The configuration, validated by :func:`casapeak.config.validate`, and one note per line.

    Raises
    ------
    ConfigError
        If there is no file at ``fmu``, the pairs are bad (:func:`pair_names`), nothing can be
        paired (:func:`pair_by_response`) or ``scan`` is not a paired output.
    FMUArchiveError, ModelDescriptionError, FMUError
        If the archive or its model description fails the archive check
        (:func:`casapeak.fmu.archive.check_archive`), or the FMU fails when run.
    """
    from casapeak.fmu import check_archive

    fmu = Path(fmu).expanduser().resolve()
    if not fmu.is_file():
        raise ConfigError(f"--fmu: no FMU file at {fmu}")
    description = check_archive(fmu).description
    raw = default_config()  # a plain dict, edited before it is validated
    notes: list[str] = []
    P, source = plant_responses(fmu, description, isolated=isolated, sample_rate_hz=raw["controllers"]["sample_rate_hz"],
                                rms=raw["identification"]["open_loop_rms"], seed=raw["identification"]["seed"])
    if pairs:
        inputs, outputs = pair_names(description, pairs)
        notes.append("inputs and outputs paired as given (--pair)")
    else:
        pairing = pair_by_response(_band_gains(P), list(P.inputs), list(P.outputs), disturbance_inputs(description))
        pairing.source = source
        inputs, outputs = pairing.inputs, pairing.outputs
        notes += pairing.notes()
    if scan is None:
        scan = outputs[0]
    elif scan not in outputs:
        raise ConfigError(f"--scan {scan!r}: the scanned output must be one of the paired outputs {outputs} (an "
                          "output with an input of its own); pair it with --pair IN:" + scan)
    parameters = {v.name for v in description.variables if v.causality == "parameter"}
    model_exchange = "ModelExchange" in description.kinds
    config_path = Path(config_path).expanduser().resolve()
    raw["plant"].update(fmu=str(fmu), inputs=list(inputs), outputs=list(outputs))
    raw["controllers"]["preset"] = "auto"
    raw["scan"].update(axis=scan, pitch_parameter="cogging_pitch_m" if "cogging_pitch_m" in parameters else "")
    raw["disturbance"]["lines"] = [{"at": f"output:{scan}", **DEFAULT_LINE}]
    raw["disturbance"]["placeholder"] = True
    notes.append(f"disturbance.placeholder = true: the line at {DEFAULT_LINE['freq_hz']:g} Hz, "
                 f"{DEFAULT_LINE['amplitude']:g} of {_quoted(scan)}'s unit, is invented so that the design has a "
                 "line to work on; replace it with the plant's measured lines and set placeholder = false")
    from casapeak.frd import FRD

    i, j = list(P.outputs).index(scan), list(P.inputs).index(inputs[outputs.index(scan)])
    stage_mass = scan in ("x", "y", "z") and "mass_kg" in parameters   # ScanSetup.feedforward_for reads it
    _scan_length(raw, FRD(P.omega, P.response[i:i + 1, j:j + 1], [P.inputs[j]], [scan], dict(P.metadata)), notes,
                 stage_mass)
    if scan not in STAGE_AXES:
        # a stroke for the scanned axis (twice the scan's travel), so that a diverging loop stops
        # the run early; a stage axis keeps the stage's strokes
        from casapeak.scan import ScanSetpoint

        sc = raw["scan"]
        travel = ScanSetpoint(velocity_m_s=sc["velocity_m_s"], scan_length_m=sc["velocity_m_s"] * sc["constant_velocity_s"],
                              accel_m_s2=sc["accel_m_s2"]).travel_m
        sc["stroke"] = {scan: float(f"{2 * travel:.3g}")}
    _grid_covers_the_lines(raw, notes)
    raw["identification"]["enabled"] = not model_exchange
    # alpha scales with 1 / |d|, in the units of a plant's outputs: the paper's bracket [1e5, 1e7]
    # need not hold a new plant's optimum, so the bracket is wide (bisection is logarithmic in it)
    raw["design"].update(axes=[scan], frd_source="linearised" if model_exchange else "identified",
                            alpha_min=1.0, alpha_max=1e12, widen_bracket=True)
    raw["output"]["folder"] = str(config_path.parent / "results" / config_path.stem)
    return validate(raw, source=f"configuration for {fmu.name}"), notes


def config_for_fmu(fmu, config_path, pairs: Sequence[str] | None = None, scan: str | None = None,
                   isolated: bool = True) -> StudyConfig:
    """A validated study configuration for ``fmu`` (:func:`init_for_fmu` without its notes).

    Parameters
    ----------
    fmu : str or Path
        The FMU archive.
    config_path : str or Path
        Where the configuration will be written.
    pairs : sequence of str, optional
        ``"INPUT:OUTPUT"`` pairs; default: by response.
    scan : str, optional
        The scanned output; default: the first pair's.
    isolated : bool
        Run the FMU's code in a worker process.
    """
    return init_for_fmu(fmu, config_path, pairs, scan, isolated)[0]


