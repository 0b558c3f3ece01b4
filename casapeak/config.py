"""One TOML file describes a design study; this module reads, checks and writes it.

Every problem in a file (unknown keys, wrong types, values out of range, a missing FMU) is
collected and reported at once, each with its location (``design.gain_margin_db``), so a
user fixes a config in one pass. Defaults reproduce the paper's x-axis case on the shipped
stage FMU.

The schema (:data:`SCHEMA`, section -> key -> :class:`Field`) is the one place a key is defined:
the frozen section dataclasses of :class:`StudyConfig` (``config.grid.n``) are generated from it,
with each Field in their fields' metadata. :func:`validate` and :func:`load_config` return a
StudyConfig; a changed study is derived with ``config.with_values({"grid.n": 250})`` (validated
again), and ``config.to_dict()`` is the plain nested dict that TOML, JSON and the results folder
hold.
"""

from __future__ import annotations

import copy
import difflib
import functools
import math
import operator
import re
import tomllib
from collections.abc import Mapping
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from casapeak.config_types import FrozenTable, Section, StudyConfigBase, freeze, thaw
from casapeak.exceptions import ConfigError

__all__ = ["REPO_ROOT", "SHIPPED_STAGE_FMU", "STAGE_AXES", "STAGE_COMMANDS", "CONTROLLER_PRESETS", "StudyConfig",
           "default_config", "validate", "as_study_config", "check_table", "section_class", "load_config", "dumps", "robust_plant_configs",
           "resolve_fmu_path"]

REPO_ROOT = Path(__file__).resolve().parents[1]
SHIPPED_STAGE_FMU = REPO_ROOT / "fmus" / "stage6dof.fmu"
STAGE_AXES = ("x", "y", "theta_z", "z", "theta_x", "theta_y")
STAGE_COMMANDS = ("F_x", "F_y", "T_z", "F_z", "T_x", "T_y")
CONTROLLER_PRESETS = ("stage-default", "auto", "rigid-body", "coefficients", "designed")


@dataclass(frozen=True)
class Field:
    """One configurable value: its type, default, allowed range or choices, and meaning."""

    kind: type | tuple[type, ...]
    default: Any
    help: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple | None = None
    exclusive_minimum: bool = False
    item_kind: type | tuple[type, ...] | None = None  # for lists and tables


NUMBER = (int, float)
MAX_TIMEOUT_S = 7 * 86400.0   # a week: larger values overflow timers and are no time limit at all
MAX_SEED = 2**32 - 1          # numpy's SeedSequence takes non-negative integers
#: Identification band of the study (Hz), which must lie below the Nyquist frequency.
IDENTIFICATION_BAND_HZ = (1.0, 500.0)
#: Simulated controller samples a study may ask for (scan plus identification experiments):
#: about 10 s of simulation per million on this project's machines.
MAX_SIMULATED_SAMPLES = 20_000_000
#: Peak resident memory per simulated sample, measured on the shipped stage (peak RSS of
#: identify_frd: 302 MiB at 2 periods, 871 MiB at 8, i.e. 1.6 kB per sample of all experiments;
#: run_scan: 39 MiB for 16801 samples, fixed costs included), rounded up.
BYTES_PER_IDENTIFICATION_SAMPLE = 1700
BYTES_PER_SCAN_SAMPLE = 2500
#: What one FMU worker may use for the records: its 2 GiB address-space limit
#: (casapeak.fmu.worker.DEFAULT_MEMORY_LIMIT_BYTES) less the interpreter and its libraries.
WORKER_MEMORY_BUDGET_BYTES = 1.5 * 2**30

#: The schema: section -> key -> Field. Its defaults are the paper's settings (section 4).
SCHEMA: dict[str, dict[str, Field]] = {
    "plant": {
        "source": Field(str, "fmu", "'fmu' (the plant FMU) or 'measured' (design from data: plant.frd, "
                                    "scan.error_records; the stages that need an FMU are marked 'from data')",
                        choices=("fmu", "measured")),
        "fmu": Field(str, "fmus/stage6dof.fmu", "path of the plant FMU (relative to the config file, or the repo)"),
        "frd": Field(str, "", "'measured': the plant FRD file (casapeak .npz, python-control FRD data .npz, or "
                              "CSV; with the loop delay), relative to the config file"),
        "inputs": Field(list, list(STAGE_COMMANDS), "FMU inputs used as the 6 control commands", item_kind=str),
        "outputs": Field(list, list(STAGE_AXES), "FMU outputs measured by the loop (paper axis order)", item_kind=str),
        "parameters": Field(dict, {}, "FMU parameters to set, name = value", item_kind=NUMBER),
        "isolated": Field(bool, True, "run FMU work (linearise, scan, identify) in a worker process, so a crashing "
                                      "or hanging FMU cannot take the run down; false only for trusted FMUs"),
        "timeout_s": Field(NUMBER, 300.0, "time limit of one FMU call in the worker, s", minimum=0, exclusive_minimum=True,
                           maximum=MAX_TIMEOUT_S),
    },
    "operating_point": {
        "states": Field(dict, {}, "state values at the linearisation point", item_kind=NUMBER),
        "inputs": Field(dict, {}, "input values at the linearisation point", item_kind=NUMBER),
    },
    "controllers": {
        "preset": Field(str, "stage-default", "fixed controllers C: 'stage-default' (the shipped stage's hand-tuned "
                                              "PID, DOB, lead, notches), 'auto' (tuned per axis from the plant's own "
                                              "FRD), 'rigid-body' (PID + DOB + lead + low-pass per axis for a mass "
                                              "estimated from the FRD), 'coefficients' (controllers.coefficients "
                                              "or controllers.frd), 'designed' (tuned from the FRD under "
                                              "the circle and Gershgorin conditions)", choices=CONTROLLER_PRESETS),
        "coefficients": Field(dict, {}, "'coefficients': per axis {num, den} (continuous, powers of s), {num, den, "
                                        "sample_rate_hz} (discrete, powers of z) or {frd = path}"),
        "frd": Field(str, "", "'coefficients': one diagonal controller FRD file for every axis, instead"),
        "closed_loop_stable": Field((str, bool), "auto", "stability of the n x n loop without peak filter where there "
                                                        "is no state space (data, Co-Simulation): 'auto' counts it on "
                                                        "the FRD (generalized Nyquist); true when known, e.g. the "
                                                        "error records were measured with these controllers"),
        "sample_rate_hz": Field(NUMBER, 10_000.0, "controller sample rate", minimum=100.0, maximum=100_000.0),
        "target_crossover_hz": Field((str, *NUMBER), "auto", "'auto' and 'rigid-body': target gain crossover, Hz, "
                                                           "or 'auto' (the preset's own choice)"),
        "phase_margin_deg": Field(NUMBER, 45.0, "'auto': target phase margin of each unfiltered loop", minimum=0,
                                  maximum=90, exclusive_minimum=True),
        "designed_reserve": Field(list, [9.0, 40.0, 10.0], "'designed': [GM dB, PM deg, gain-reduction margin dB] the "
                                  "unfiltered loops keep, room for the peak filters", item_kind=NUMBER),
        "designed_objective": Field(str, "integral", "'designed': what the tuning maximises: 'integral' (the integral "
                                    "gain), 'crossover' (the loop gain at the crossover) or 'window' (the scanned "
                                    "axis's predicted window error, from a scan with the 'integral' answer)",
                                    choices=("integral", "crossover", "window")),
        "designed_window_lines": Field(str, "kept", "'designed' with the 'window' objective: the lines the peak "
                                       "filters take afterwards 'kept' in the predicted window error, 'left' to "
                                       "the filters (removed from it), 'filtered' (a nominal peak filter at "
                                       "each line in the loop while tuning) or 'joint' (the peak filters' rho "
                                       "tuned with the controllers, in one problem; the verification scans "
                                       "both filter sets)", choices=("kept", "left", "filtered", "joint")),
        "rigid_body_mass": Field(dict, {}, "'rigid-body': mass (kg) or inertia (kg m^2) per axis; axes not listed "
                                           "get 1 / (|P_ii| omega^2) at the lowest grid frequency", item_kind=NUMBER),
    },
    "scan": {
        "source": Field(str, "fmu", "'fmu' (simulated on the FMU, or see scan.enabled) or 'measured' "
                                    "(scan.error_records)", choices=("fmu", "measured")),
        "enabled": Field(bool, True, "simulate the constant-velocity scan on the FMU; false: the error records are "
                                     "the [disturbance] put through the linearised loop (e = -S (d_y + P d_u))"),
        "error_records": Field(str, "", "'measured': the error-records file (CSV or NPZ: t_s and one column per "
                                        "axis), relative to the config file"),
        "constant_velocity_window_s": Field(list, [], "'measured': [start, end] of the constant-velocity window, s "
                                                      "(default: the file's)", item_kind=NUMBER),
        "axis": Field(str, "x", "the scanned axis: any of plant.outputs"),
        "velocity_m_s": Field(NUMBER, 0.2, "scan velocity of the scanned axis, its units per s (paper: 0.2 m/s "
                                           "-> 6.67 Hz cogging)", minimum=0, exclusive_minimum=True, maximum=10.0),
        "constant_velocity_s": Field(NUMBER, 1.5, "duration of the constant-velocity window", minimum=0.1,
                                     maximum=10.0),
        "accel_m_s2": Field(NUMBER, 5.0, "peak acceleration of the setpoint", minimum=0, exclusive_minimum=True),
        "start_m": Field((str, *NUMBER), "centre", "position before the scan, or 'centre' (the scan centred on 0)"),
        "settle_s": Field((str, *NUMBER), "auto", "time after the acceleration left out of the window; 'auto': "
                                                   "max(0.15 s, 40 / (2 pi f_c)) with f_c the scanned axis's "
                                                   "crossover (the loop's transient, integrator included), at "
                                                   "most half of constant_velocity_s"),
        "stroke": Field(dict, {}, "half range per axis (output units); the run stops if an axis leaves it. Axes not "
                                  "listed: the shipped stage's strokes for its axis names, else no limit",
                        item_kind=NUMBER),
        "feedforward_mass_kg": Field((str, *NUMBER), "auto", "acceleration feedforward m a on the scanned axis; "
                                                             "'auto': the FMU's 'mass_kg' parameter for a stage "
                                                             "translation, else the rigid-body mass of the plant FRD"),
        "pitch_parameter": Field(str, "cogging_pitch_m", "FMU parameter holding the position period of a built-in "
                                                         "position-periodic disturbance (expected frequency v / "
                                                         "pitch); '' if the plant has none"),
        "floor_vibration_rms_m_s2": Field((str, *NUMBER), "auto", "RMS floor acceleration of each floor input, "
                                                                 "m/s^2 (0: off); 'auto': 1e-4 where the FMU has "
                                                                 "the floor inputs, else off"),
        "seed": Field(int, 0, "seed of floor vibration, sensor noise and the disturbance's phases", minimum=0,
                      maximum=MAX_SEED),
    },
    "disturbance": {
        "lines": Field(list, [], "lines {at = 'input:NAME' or 'output:NAME', freq_hz, amplitude, harmonics = 1}; "
                                 "harmonic k has amplitude / k"),
        "position_lines": Field(list, [], "lines periodic in the scanned axis's position {at, pitch_m, amplitude, "
                                          "harmonics = 1} (cogging-like: v / pitch Hz at velocity v)"),
        "noise": Field(list, [], "broadband white noise {at, rms} (standard deviation per sample)"),
        "placeholder": Field(bool, False, "true: these lines are invented ('casapeak init --fmu' writes one so the "
                                          "design has a line to work on), not the plant's disturbance; the report "
                                          "says so. Replace them with the measured lines and set false"),
    },
    "identification": {
        "enabled": Field(bool, True, "identify the plant FRD by a closed-loop multisine experiment"),
        "periods": Field(int, 4, "multisine periods kept per experiment", minimum=2, maximum=64),
        "seed": Field(int, 1, "seed of the multisine phases and noise", minimum=0, maximum=MAX_SEED),
        "open_loop_settle_s": Field(NUMBER, 40.0, "Co-Simulation-only plant: time discarded before the open-loop "
                                                 "multisine's measured periods (lightly damped slow modes need "
                                                 "several of their decay times)", minimum=0),
        "open_loop_rms": Field(NUMBER, 20.0, "RMS of the open-loop multisine per input (input units) that gives the "
                                             "plant FRD of a Co-Simulation-only FMU (no equations to linearise)",
                               minimum=0, exclusive_minimum=True),
    },
    "grid": {
        "n": Field(int, 1000, "design grid points (paper: 1000)", minimum=10, maximum=20_000),
        "f_min_hz": Field(NUMBER, 1.0, "lowest grid frequency (paper: 1 Hz)", minimum=1e-3),
        "f_max_hz": Field(NUMBER, 500.0, "highest grid frequency (paper: 500 Hz), below the Nyquist frequency",
                          minimum=0, exclusive_minimum=True, maximum=50_000.0),
    },
    "design": {
        "axes": Field(list, ["x"], "axes that get a peak filter", item_kind=str),
        "frd_source": Field(str, "linearised", "plant FRD used by the design ('measured': plant.frd)",
                            choices=("linearised", "identified", "measured")),
        "gain_margin_db": Field(NUMBER, 4.0, "gain margin of the circle condition (paper: 4 dB)", minimum=0,
                                exclusive_minimum=True, maximum=40.0),
        "phase_margin_deg": Field(NUMBER, 20.0, "phase margin of the circle condition (paper: 20 deg)", minimum=0,
                                  maximum=90, exclusive_minimum=True),
        "gershgorin_band": Field(list, [0.5, 2.0], "band [lo, hi] x f_c where the Gershgorin radii apply",
                                 item_kind=NUMBER),
        "peak_frequency_hz": Field((str, *NUMBER), "auto", "peak-filter frequency, or 'auto' (error-spectrum maximum)"),
        "harmonics": Field(int, 1, "peak filters per axis at f0, 2 f0, ... (paper: 1; cogging has harmonics)",
                           minimum=1, maximum=6),
        "free_frequency": Field(bool, False, "let both solvers tune each filter's w0 within its band (paper: w0 "
                                             "fixed at the line)"),
        "frequency_band_percent": Field(NUMBER, 10.0, "half-width of a free w0's band, percent of its start",
                                        minimum=0, exclusive_minimum=True, maximum=50.0),
        "spectrum_mapping": Field(str, "interpolate", "how FFT-bin spectra are mapped onto the grid",
                                  choices=("interpolate", "nearest", "band-max", "bins")),
        "spectrum_detrend": Field(str, "linear", "trend removed from the window before the FFT ('constant' with "
                                                 "'boxcar' over whole line periods: a linear fit of a sine adds a "
                                                 "ramp that leaks as 1/f)", choices=("linear", "constant", "none")),
        "spectrum_window": Field(str, "hann", "window of the error spectrum ('boxcar': no leakage of a line over a "
                                              "whole number of its periods)", choices=("hann", "boxcar")),
        "rho_min": Field(NUMBER, 1e-6, "lower bound of rho (paper: 1e-6)", minimum=1e-12, maximum=1.0),
        "eta_max": Field(NUMBER, 1e-9, "upper bound of eta (paper: 1e-9)", minimum=0, maximum=1.0),
        "rho_start": Field(NUMBER, 1e-6, "CCCP start rho (paper: 1e-6)", minimum=1e-12, maximum=1.0),
        "eta_start": Field(NUMBER, 0.0, "CCCP start eta (paper: 0)", minimum=0, maximum=1.0),
        "alpha_min": Field(NUMBER, 1e5, "lower end of the alpha bracket (paper: 1e5)", minimum=1e-6, maximum=1e15),
        "alpha_max": Field(NUMBER, 1e7, "upper end of the alpha bracket (paper: 1e7)", minimum=1e-6, maximum=1e15),
        "tolerance": Field(NUMBER, 0.01, "bisection stops when alpha_hi/alpha_lo - 1 < tolerance (paper: 1 %)",
                           minimum=1e-6, maximum=1),
        "widen_bracket": Field(bool, False, "widen the alpha bracket when it does not contain the optimum"),
        "tie_break": Field(str, "max_alpha", "choice among near-optimal filters (the optimum is often flat in rho)",
                           choices=("max_alpha", "largest_margin", "fastest_transient", "narrowest")),
        "filters": Field(str, "harmonics", "how many filters, and where: 'harmonics' (design.harmonics filters at f0, "
                                           "2 f0, ...) or 'auto' (lines of the error spectrum added one at a time, "
                                           "each kept when it lowers the predicted window error by more than "
                                           "design.filter_threshold_percent)", choices=("harmonics", "auto")),
        "filter_threshold_percent": Field(NUMBER, 2.0, "'auto' filters: least fall of the predicted window "
                                                       "peak-to-peak (points) a further filter must bring",
                                          minimum=0, maximum=100.0),
        "max_filters": Field(int, 4, "'auto' filters: at most this many per axis", minimum=1, maximum=6),
        "line_floor_db": Field(NUMBER, 20.0, "'auto' filters: a candidate line stands this far above the error "
                                             "spectrum's local floor (running median)", minimum=0, maximum=120.0),
        "window_condition": Field(bool, True, "judge every filter by the scan window's predicted error (the loop "
                                              "simulated over the scan's own record) as well as by (20)-(22)"),
        "window_objective": Field(str, "auto", "when the window condition binds: 'window' minimises the predicted "
                                               "window error subject to (20)-(21), 'alpha' maximises alpha subject "
                                               "to (20)-(22) and the window; 'auto': the steady-state optimum while "
                                               "the window holds, else 'window'",
                                  choices=("auto", "window", "alpha")),
        "window_max_ratio": Field(NUMBER, 1.0, "window condition: predicted peak-to-peak with the filters at most "
                                               "this times the one without", minimum=0, exclusive_minimum=True,
                                  maximum=10.0),
        "min_improvement_percent": Field(NUMBER, 1.0, "a filter is offered, and a study succeeds, only when the "
                                                      "scanned axis's peak-to-peak falls by more than this (points)",
                                         minimum=0, maximum=100.0),
    },
    "solvers": {
        "nlp": Field(bool, True, "solve the exact NLP with IPOPT"),
        "cccp": Field(bool, True, "solve by the paper's CCCP (cvxpy + Clarabel)"),
        "multistart": Field(int, 5, "IPOPT's starts in all when the paper's start fails (both solvers also run "
                                             "from the box's corners and the global check's best point)", minimum=1,
                            maximum=100),
    },
    "robust": {
        "plants": Field(list, [], "more plants for one robust filter: {name, fmu = path (default plant.fmu), "
                                  "parameters = {...} (over plant.parameters)}; the [plant] is the first",
                        item_kind=dict),
        "base_name": Field(str, "base", "name of the [plant] among the robust design's plants"),
        "disturbance": Field(str, "envelope", "|d| of (22) for every plant: 'envelope' (max over the plants' "
                                              "error spectra, eq. 15 each) or 'base' (the [plant]'s)",
                             choices=("envelope", "base")),
        "own_designs": Field(bool, True, "also design each plant alone (same filter frequency), for the price "
                                         "of robustness"),
    },
    "output": {
        "folder": Field(str, "results/paper", "results folder (absolute, or relative to the current directory)"),
        "report": Field(str, "html", "report format", choices=("html", "markdown", "both")),
        "progress": Field(bool, True, "show progress bars on a terminal"),
    },
}


#: Sections written by :func:`dumps` only when they differ from their defaults.
OPTIONAL_SECTIONS = {"robust": {key: f.default for key, f in SCHEMA["robust"].items()}}


def default_config() -> dict[str, dict[str, Any]]:
    """The paper's x-axis study on the shipped stage FMU, as a plain nested dict."""
    return {section: {key: copy.deepcopy(f.default) for key, f in fields.items()}
            for section, fields in SCHEMA.items()}


def _type_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {int: "integer", float: "number", str: "string", bool: "true/false", list: "array", dict: "table"}
    if float in kinds:  # an int is accepted wherever a float is
        kinds = tuple(k for k in kinds if k is not int)
    return " or ".join(dict.fromkeys(names.get(k, k.__name__) for k in kinds))


def _is_kind(value, kind) -> bool:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool):  # TOML true is not a number
        return bool in kinds
    if float in kinds and isinstance(value, int):
        return True
    return isinstance(value, kinds)


def _range_text(f: Field) -> str:
    def num(x):  # integers in full (seeds), floats short
        return str(x) if isinstance(x, int) else f"{x:g}"

    if f.minimum is not None and f.maximum is not None:
        return f"a value in {'(' if f.exclusive_minimum else '['}{num(f.minimum)}, {num(f.maximum)}]"
    if f.minimum is not None:
        return f"{'>' if f.exclusive_minimum else '>='} {num(f.minimum)}"
    return f"<= {num(f.maximum)}"


def _frozen_type(kind) -> Any:
    """The annotation of a frozen value of ``kind``: arrays are tuples, tables FrozenTable."""
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return functools.reduce(operator.or_, [{list: tuple, dict: FrozenTable}.get(k, k) for k in kinds])


def section_class(section: str, schema: dict[str, Field], name: str | None = None) -> type:
    """The frozen dataclass of one table, its fields (and their metadata) from its schema.

    Parameters
    ----------
    section : str
        The table's name in the file (``grid``), for the docstring.
    schema : dict of str to Field
        Its keys: each becomes a field whose default is the Field's (frozen) and whose metadata
        holds the Field (``metadata["schema"]``) and its type, help, range and choices.
    name : str, optional
        The class name; default ``GridConfig`` for ``grid``.

    Returns
    -------
    type
        A frozen dataclass (a :class:`casapeak.config_types.Section`).
    """
    name = name or "".join(part.capitalize() for part in section.split("_")) + "Config"
    specs = [(key, _frozen_type(f.kind),
              dataclasses.field(default=freeze(f.default),
                                metadata={"schema": f, "kind": f.kind, "help": f.help, "minimum": f.minimum,
                                          "maximum": f.maximum, "exclusive_minimum": f.exclusive_minimum,
                                          "choices": f.choices}))
             for key, f in schema.items()]
    cls = dataclasses.make_dataclass(name, specs, bases=(Section,), frozen=True)
    cls.__module__ = __name__
    attributes = "\n".join(f"{key} : {_type_name(f.kind)}\n    {f.help}" for key, f in schema.items())
    cls.__doc__ = (f"The ``[{section}]`` section of a validated study, frozen (generated from the schema).\n\n"
                   f"Attributes\n----------\n{attributes}\n")
    return cls


class _StudyConfigMethods(StudyConfigBase):
    """Deriving a configuration (validated again), and what a study takes from it beyond plain values."""

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str = "config"):
        """Validate a nested dict (as read from TOML) into a configuration.

        Parameters
        ----------
        raw : mapping
            ``{section: {key: value}}``; missing sections and keys take their defaults.
        source : str, optional
            Where ``raw`` came from, the start of the error message.

        Raises
        ------
        ConfigError
            Listing every problem at once (:func:`casapeak.config.validate`).
        """
        return validate(raw, source=source)

    def with_values(self, values: Mapping[str, Any], source: str = "derived configuration"):
        """A new configuration with some values changed, validated again.

        Parameters
        ----------
        values : mapping
            ``{"section.key": value}``; a bare ``"section"`` with a table replaces the keys it
            names in that section (``{"output": {"folder": "R", "progress": False}}``).
        source : str, optional
            The start of the error message if the result is not valid.

        Returns
        -------
        StudyConfig
            The derived configuration (this one is not changed).

        Raises
        ------
        ConfigError
            Listing every problem of the result at once; an unknown section or key is reported
            with its closest known name.
        """
        raw = self.to_dict()
        for name, value in values.items():
            section, dot, key = str(name).partition(".")
            if dot:
                table = raw.setdefault(section, {})
                if isinstance(table, dict):
                    table[key] = thaw(value)
            elif isinstance(value, Mapping) and isinstance(raw.get(section), dict):
                raw[section].update(thaw(value))
            else:
                raw[section] = thaw(value)  # not a known section with a table: validate says why
        return validate(raw, source=source)

    def replace(self, **values: Any):
        """:meth:`with_values` with keyword arguments: ``config.replace(**{"grid.n": 250})``.

        Parameters
        ----------
        **values
            ``"section.key"`` (or ``"section"``) -> new value.
        """
        return self.with_values(values)

    def design_settings(self):
        """:class:`casapeak.design.DesignSettings` from ``[design]``: the margins (dB, deg), the
        Gershgorin band, the alpha bracket, its tolerance and ``widen_bracket``."""
        from casapeak.design import DesignSettings

        dc = self.design
        return DesignSettings(gm_db=dc.gain_margin_db, pm_deg=dc.phase_margin_deg,
                              band_factors=tuple(dc.gershgorin_band), alpha_bounds=(dc.alpha_min, dc.alpha_max),
                              alpha_rtol=dc.tolerance, widen_bracket=dc.widen_bracket)

    def filter_specs(self, freq_hz: float, f_max_hz: float, harmonics: int | None = None):
        """An axis's peak-filter specifications at ``freq_hz`` from ``[design]`` (bounds and
        start values of rho and eta).

        Parameters
        ----------
        freq_hz : float
            The fundamental, Hz.
        f_max_hz : float
            The design grid's highest frequency, Hz.
        harmonics : int, optional
            Filters at ``freq_hz``, 2 ``freq_hz``, ...; default ``design.harmonics``.

        Returns
        -------
        list of PeakFilterSpec
            One per harmonic (:func:`casapeak.design.harmonic_filters`).

        Raises
        ------
        SpecificationError
            For a harmonic above ``f_max_hz`` or a bad ``freq_hz`` or ``harmonics``.
        """
        from casapeak.design import harmonic_filters

        dc = self.design
        return harmonic_filters(float(freq_hz), dc.harmonics if harmonics is None else harmonics, f_max_hz=f_max_hz,
                                rho_min=dc.rho_min, eta_max=dc.eta_max, rho_init=dc.rho_start,
                                eta_init=dc.eta_start)


#: The section classes, by section name (``SECTION_CLASSES["grid"]`` is ``GridConfig``).
SECTION_CLASSES: dict[str, type] = {section: section_class(section, schema) for section, schema in SCHEMA.items()}
globals().update({cls.__name__: cls for cls in SECTION_CLASSES.values()})  # importable by name: pickle finds them

StudyConfig = dataclasses.make_dataclass(
    "StudyConfig", [(section, cls, dataclasses.field(default_factory=cls)) for section, cls in SECTION_CLASSES.items()],
    bases=(_StudyConfigMethods,), frozen=True)
StudyConfig.__module__ = __name__
StudyConfig.__doc__ = """A validated study configuration, frozen all the way down.

One attribute per section (``config.scan.axis``, ``config.grid.n``); arrays are tuples and tables
:class:`casapeak.config_types.FrozenTable`. Build one with :func:`validate`, :func:`load_config`
or :meth:`StudyConfig.from_dict`; derive another with :meth:`with_values` (validated again).

Attributes
----------
""" + "\n".join(f"{section} : {cls.__name__}\n    The ``[{section}]`` section." for section, cls in SECTION_CLASSES.items())


def _freeze_config(plain: dict[str, dict[str, Any]]) -> StudyConfig:
    """A checked plain configuration (every section and key present) as a StudyConfig."""
    return StudyConfig(**{section: cls(**{key: freeze(plain[section][key]) for key in SCHEMA[section]})
                          for section, cls in SECTION_CLASSES.items()})


def as_study_config(config: StudyConfig | Mapping[str, Any], source: str = "config") -> StudyConfig:
    """A StudyConfig as it is, a nested dict validated (what the study entry points accept).

    Parameters
    ----------
    config : StudyConfig or mapping
        A validated configuration, or ``{section: {key: value}}`` as read from TOML.
    source : str, optional
        Where a dict came from, the start of the error message.

    Raises
    ------
    ConfigError
        If ``config`` is a dict with problems (every one listed).
    """
    if isinstance(config, StudyConfig):
        return config
    return validate(config, source=source)


def _check_value(where: str, value, f: Field, problems: list[str]) -> None:
    if not _is_kind(value, f.kind):
        problems.append(f"{where}: expected {_type_name(f.kind)}, got {type(value).__name__} {value!r}")
        return
    if f.item_kind is not None and isinstance(value, (list, dict)):
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for k, item in items:
            if not _is_kind(item, f.item_kind):
                problems.append(f"{where}[{k!r}]: expected {_type_name(f.item_kind)}, got {item!r}")
            elif isinstance(item, float) and not math.isfinite(item):
                problems.append(f"{where}[{k!r}]: expected a finite number, got {item!r}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            problems.append(f"{where}: expected a finite number, got {value!r}")
            return
        low = f.minimum is not None and (value < f.minimum or (f.exclusive_minimum and value == f.minimum))
        if low or (f.maximum is not None and value > f.maximum):
            problems.append(f"{where}: expected {_range_text(f)}, got {value!r}")
    if f.choices is not None and value not in f.choices:
        problems.append(f"{where}: expected one of {list(f.choices)}, got {value!r}")


def check_table(where: str, table: Mapping[str, Any], schema: dict[str, Field], problems: list[str],
                title: str | None = None) -> dict[str, Any]:
    """Check one table against its schema: unknown keys (with the closest known one), then each
    value's type, range and choices (:class:`Field`). The study's sections and the fleet's own
    tables are checked by this one function.

    Parameters
    ----------
    where : str
        The table's location, the prefix of each problem (``grid``, ``variants[2]``).
    table : mapping
        The table as read from TOML.
    schema : dict of str to Field
        Its keys.
    problems : list of str
        Where each problem is appended.
    title : str, optional
        How the problem names the table in "keys of ... are" (default ``[where]``).

    Returns
    -------
    dict
        The table's known keys and their values (also those with a problem: the caller stops on
        any problem, but the cross-checks can still look at the rest).
    """
    known: dict[str, Any] = {}
    for key, value in table.items():
        if key not in schema:
            close = difflib.get_close_matches(str(key), schema, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            problems.append(f"{where}.{key}: unknown key{hint}; keys of {title or f'[{where}]'} are {list(schema)}")
            continue
        _check_value(f"{where}.{key}", value, schema[key], problems)
        known[key] = value
    return known


def validate(raw: Mapping[str, Any] | StudyConfig, source: str = "config") -> StudyConfig:
    """Merge ``raw`` over the defaults, check it and freeze it.

    Parameters
    ----------
    raw : dict or StudyConfig
        The study as read from TOML: ``{section: {key: value}}``; missing sections and keys take
        their defaults (:func:`default_config`). A StudyConfig is checked again as its dict.
    source : str, optional
        Name of where ``raw`` came from (a file path), the start of the error message.

    Returns
    -------
    StudyConfig
        The full configuration, every section and key present, frozen.

    Raises
    ------
    ConfigError
        Listing every problem at once: unknown sections or keys (with the closest known name),
        wrong types, values out of range or not among the choices, and inconsistent values.
    """
    return _freeze_config(_checked(raw, source))


def _checked(raw: Mapping[str, Any] | StudyConfig, source: str) -> dict[str, dict[str, Any]]:
    """:func:`validate` before freezing: the checked configuration as a new plain dict."""
    raw = thaw(raw)  # a copy: nothing the caller holds is shared with the result
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a table of sections, got {type(raw).__name__}")
    problems: list[str] = []
    plain = default_config()
    for section, table in raw.items():
        if section not in SCHEMA:
            close = difflib.get_close_matches(section, SCHEMA, n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            problems.append(f"[{section}]: unknown section{hint}; sections are {list(SCHEMA)}")
            continue
        if not isinstance(table, dict):
            problems.append(f"{section}: expected a table [{section}], got {type(table).__name__}")
            continue
        plain[section].update(check_table(section, table, SCHEMA[section], problems))
    _check_cross_field(plain, problems)
    if problems:
        raise ConfigError(f"{source}: {len(problems)} problem(s) in the study configuration", problems)
    return plain


def _check_cross_field(plain: dict, problems: list[str]) -> None:
    d, g = plain["design"], plain["grid"]
    if isinstance(d["alpha_min"], NUMBER) and isinstance(d["alpha_max"], NUMBER) and d["alpha_min"] >= d["alpha_max"]:
        problems.append(f"design.alpha_min ({d['alpha_min']:g}) must be below design.alpha_max ({d['alpha_max']:g})")
    if isinstance(d["eta_max"], NUMBER) and isinstance(d["rho_min"], NUMBER) and d["eta_max"] >= d["rho_min"]:
        problems.append(f"design.eta_max ({d['eta_max']:g}) must be below design.rho_min ({d['rho_min']:g}) "
                        "(eq. 23: eta <= eta_max < rho_min <= rho)")
    if isinstance(g["f_min_hz"], NUMBER) and isinstance(g["f_max_hz"], NUMBER) and g["f_min_hz"] >= g["f_max_hz"]:
        problems.append(f"grid.f_min_hz ({g['f_min_hz']:g}) must be below grid.f_max_hz ({g['f_max_hz']:g})")
    band = d["gershgorin_band"]
    if isinstance(band, list) and (len(band) != 2 or not all(_is_kind(b, NUMBER) for b in band)
                                   or not 0 < band[0] < band[1] <= 100):
        problems.append(f"design.gershgorin_band: expected [lo, hi] with 0 < lo < hi <= 100 (times the crossover), "
                        f"got {band!r}")
    floor = plain["scan"]["floor_vibration_rms_m_s2"]
    if (isinstance(floor, str) and floor != "auto") or (_is_kind(floor, NUMBER) and not isinstance(floor, str)
                                                        and not floor >= 0):
        problems.append(f"scan.floor_vibration_rms_m_s2: expected 'auto' or an RMS >= 0 in m/s^2, got {floor!r}")
    peak = d["peak_frequency_hz"]
    if isinstance(peak, str) and peak != "auto":
        problems.append(f"design.peak_frequency_hz: expected a frequency in Hz or 'auto', got {peak!r}")
    elif _is_kind(peak, NUMBER) and not isinstance(peak, str) and isinstance(g["f_min_hz"], NUMBER) \
            and isinstance(g["f_max_hz"], NUMBER) and not g["f_min_hz"] <= peak <= g["f_max_hz"]:
        problems.append(f"design.peak_frequency_hz: {peak:g} Hz is outside the grid "
                        f"[{g['f_min_hz']:g}, {g['f_max_hz']:g}] Hz")
    outputs, inputs = plain["plant"]["outputs"], plain["plant"]["inputs"]
    if isinstance(d["axes"], list) and not d["axes"]:
        problems.append("design.axes: expected at least one axis to design, got []")
    if isinstance(inputs, list) and isinstance(outputs, list):
        if len(inputs) != len(outputs):
            problems.append(f"plant.inputs ({len(inputs)}) and plant.outputs ({len(outputs)}) must pair up one "
                            "command per measured axis (the loop is square)")
        for key, names in (("inputs", inputs), ("outputs", outputs)):
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                problems.append(f"plant.{key}: names must be unique; {dupes} appear more than once")
    if isinstance(d["axes"], list) and isinstance(outputs, list):
        for axis in d["axes"]:
            if axis not in outputs:
                close = difflib.get_close_matches(str(axis), [str(o) for o in outputs], n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                problems.append(f"design.axes: {axis!r} is not one of plant.outputs {outputs}{hint}")
    _check_sampling(plain, problems)
    _check_scan_and_disturbance(plain, problems)
    _check_measured(plain, problems)
    _check_robust(plain, problems)
    if not (plain["solvers"]["nlp"] or plain["solvers"]["cccp"]):
        problems.append("solvers: at least one of solvers.nlp and solvers.cccp must be true")


def _check_sampling(plain: dict, problems: list[str]) -> None:
    """Frequencies against the Nyquist frequency, and the simulation's size before it is allocated."""
    fs, g = plain["controllers"]["sample_rate_hz"], plain["grid"]
    if not (_is_kind(fs, NUMBER) and math.isfinite(fs) and fs > 0):
        return
    nyquist = fs / 2
    if _is_kind(g["f_max_hz"], NUMBER) and g["f_max_hz"] >= nyquist:
        problems.append(f"grid.f_max_hz ({g['f_max_hz']:g} Hz) must be below the Nyquist frequency "
                        f"{nyquist:g} Hz of controllers.sample_rate_hz = {fs:g} Hz")
    ident, scan = plain["identification"], plain["scan"]
    if ident["enabled"] is True and IDENTIFICATION_BAND_HZ[1] >= nyquist:
        problems.append(f"identification excites up to {IDENTIFICATION_BAND_HZ[1]:g} Hz, at or above the Nyquist "
                        f"frequency {nyquist:g} Hz: controllers.sample_rate_hz must exceed "
                        f"{2 * IDENTIFICATION_BAND_HZ[1]:g} Hz (or set identification.enabled = false)")
    samples = 0.0
    budget_gib = WORKER_MEMORY_BUDGET_BYTES / 2**30
    if scan["enabled"] is True and _is_kind(scan["constant_velocity_s"], NUMBER):
        scan_samples = fs * 2 * scan["constant_velocity_s"]  # the window plus run-up and settling, at most as long
        samples += scan_samples
        if scan_samples * BYTES_PER_SCAN_SAMPLE > WORKER_MEMORY_BUDGET_BYTES:
            problems.append(f"the scan would need about {scan_samples * BYTES_PER_SCAN_SAMPLE / 2**30:.2f} GiB in its "
                            f"FMU worker, more than its {budget_gib:g} GiB: lower scan.constant_velocity_s or "
                            "controllers.sample_rate_hz")
    if ident["enabled"] is True and _is_kind(ident["periods"], int):
        n_inputs = len(plain["plant"]["inputs"]) if isinstance(plain["plant"]["inputs"], list) else 6
        resolution_hz = IDENTIFICATION_BAND_HZ[0]  # one period lasts 1 / resolution
        per_period = max(1, n_inputs) * fs / resolution_hz
        ident_samples = (ident["periods"] + 1) * per_period  # one transient period per experiment
        samples += ident_samples
        if ident_samples * BYTES_PER_IDENTIFICATION_SAMPLE > WORKER_MEMORY_BUDGET_BYTES:
            most = int(WORKER_MEMORY_BUDGET_BYTES / (BYTES_PER_IDENTIFICATION_SAMPLE * per_period)) - 1
            problems.append(f"the identification would need about "
                            f"{ident_samples * BYTES_PER_IDENTIFICATION_SAMPLE / 2**30:.2f} GiB in its FMU worker, more "
                            f"than its {budget_gib:g} GiB: at controllers.sample_rate_hz = {fs:g} Hz, "
                            f"identification.periods can be at most {most}" if most >= 2 else
                            f"the identification would need more than the {budget_gib:g} GiB of its FMU worker even "
                            f"with 2 periods: lower controllers.sample_rate_hz")
    if samples > MAX_SIMULATED_SAMPLES:
        problems.append(f"the scan and identification would simulate about {samples:.3g} controller samples, more "
                        f"than {MAX_SIMULATED_SAMPLES:.3g} (memory and time): lower controllers.sample_rate_hz, "
                        "scan.constant_velocity_s or identification.periods")


def _check_scan_and_disturbance(plain: dict, problems: list[str]) -> None:
    from casapeak.scan.disturbance import parse_disturbance

    sc, outputs = plain["scan"], plain["plant"]["outputs"]
    if isinstance(outputs, list):
        if isinstance(sc["axis"], str) and sc["axis"] not in outputs and sc["source"] != "measured":
            close = difflib.get_close_matches(sc["axis"], [str(o) for o in outputs], n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            problems.append(f"scan.axis: {sc['axis']!r} is not one of plant.outputs {outputs}{hint}; the scanned "
                            "axis must be a measured output with its own input")
        if isinstance(sc["stroke"], dict):
            for axis, value in sc["stroke"].items():
                if axis not in outputs:
                    problems.append(f"scan.stroke[{axis!r}]: not one of plant.outputs {outputs}")
                elif _is_kind(value, NUMBER) and not value > 0:
                    problems.append(f"scan.stroke[{axis!r}]: expected > 0, got {value!r}")
    for key, word in (("start_m", "centre"), ("feedforward_mass_kg", "auto"), ("settle_s", "auto")):
        value = sc[key]
        if isinstance(value, str) and value != word:
            problems.append(f"scan.{key}: expected a number or {word!r}, got {value!r}")
        elif key in ("feedforward_mass_kg", "settle_s") and _is_kind(value, NUMBER) and not isinstance(value, str) \
                and value < 0:
            problems.append(f"scan.{key}: expected >= 0, got {value!r}")
    c = plain["controllers"]
    if isinstance(c["closed_loop_stable"], str) and c["closed_loop_stable"] != "auto":
        problems.append(f"controllers.closed_loop_stable: expected true, false or 'auto', got {c['closed_loop_stable']!r}")
    target = c["target_crossover_hz"]
    if isinstance(target, str) and target != "auto":
        problems.append(f"controllers.target_crossover_hz: expected a frequency in Hz or 'auto', got {target!r}")
    elif _is_kind(target, NUMBER) and not isinstance(target, str) and not target > 0:
        problems.append(f"controllers.target_crossover_hz: expected > 0, got {target!r}")
    if isinstance(c["rigid_body_mass"], dict) and isinstance(outputs, list):
        for axis, value in c["rigid_body_mass"].items():
            if axis not in outputs:
                problems.append(f"controllers.rigid_body_mass[{axis!r}]: not one of plant.outputs {outputs}")
            elif _is_kind(value, NUMBER) and not value > 0:
                problems.append(f"controllers.rigid_body_mass[{axis!r}]: expected > 0, got {value!r}")
    disturbance = parse_disturbance(plain["disturbance"], "disturbance", problems)
    if disturbance is not None and isinstance(outputs, list):
        for where, comp in _located(disturbance):
            kind, _, name = comp.at.partition(":")
            if kind == "output" and name not in outputs:
                problems.append(f"{where}.at: {comp.at!r} is not one of plant.outputs {outputs}")


def _check_measured(plain: dict, problems: list[str]) -> None:
    plant, scan, c, d = plain["plant"], plain["scan"], plain["controllers"], plain["design"]
    measured = plant["source"] == "measured"
    if measured:
        if not plant["frd"]:
            problems.append("plant.frd: plant.source = 'measured' needs the plant FRD file")
        if scan["source"] != "measured":
            problems.append("scan.source: plant.source = 'measured' has no FMU to scan; set scan.source = 'measured' "
                            "and scan.error_records")
        if plain["identification"]["enabled"]:
            problems.append("identification.enabled: plant.source = 'measured' has no FMU to identify; set it false")
        if d["frd_source"] != "measured":
            problems.append(f"design.frd_source: plant.source = 'measured' designs on plant.frd; set 'measured', "
                            f"got {d['frd_source']!r}")
    elif d["frd_source"] == "measured":
        problems.append("design.frd_source = 'measured' needs plant.source = 'measured' and plant.frd")
    if scan["source"] == "measured" and not scan["error_records"]:
        problems.append("scan.error_records: scan.source = 'measured' needs the error-records file")
    window = scan["constant_velocity_window_s"]
    if isinstance(window, list) and window and (len(window) != 2 or not all(_is_kind(w, NUMBER) for w in window)
                                                or not window[0] < window[1]):
        problems.append(f"scan.constant_velocity_window_s: expected [start, end] with start < end, got {window!r}")
    if c["preset"] == "coefficients" and not (c["coefficients"] or c["frd"]):
        problems.append("controllers.coefficients: preset 'coefficients' needs controllers.coefficients (per-axis "
                        "num/den) or controllers.frd")


#: Keys of one entry of ``robust.plants``.
ROBUST_PLANT_KEYS = ("name", "fmu", "parameters")


def _check_robust(plain: dict, problems: list[str]) -> None:
    """``[robust]``: each plant's keys, a unique folder-safe name, numeric parameters."""
    rb = plain["robust"]
    if not isinstance(rb["plants"], list) or not rb["plants"]:
        return
    if plain["plant"]["source"] == "measured":
        problems.append("robust.plants: a robust design scans every plant on its FMU; plant.source = 'measured' "
                        "has none")
    base = rb["base_name"] if isinstance(rb["base_name"], str) else "base"
    seen = [base]
    for i, entry in enumerate(rb["plants"]):
        where = f"robust.plants[{i}]"
        if not isinstance(entry, dict):
            continue  # reported by the item check
        for key in entry:
            if key not in ROBUST_PLANT_KEYS:
                close = difflib.get_close_matches(str(key), ROBUST_PLANT_KEYS, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                problems.append(f"{where}.{key}: unknown key{hint}; keys are {list(ROBUST_PLANT_KEYS)}")
        name = entry.get("name")
        if not (isinstance(name, str) and re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name)):
            problems.append(f"{where}.name: expected a folder name (letters, digits, '-', '_', '.'), got {name!r}")
        elif name in seen:
            problems.append(f"{where}.name: {name!r} is used already (names so far: {seen}, robust.base_name "
                            "first); each plant needs its own")
        else:
            seen.append(name)
        if "fmu" in entry and not (isinstance(entry["fmu"], str) and entry["fmu"]):
            problems.append(f"{where}.fmu: expected the path of an FMU file, got {entry['fmu']!r}")
        params = entry.get("parameters", {})
        if not isinstance(params, dict):
            problems.append(f"{where}.parameters: expected a table name = value, got {params!r}")
        else:
            for key, value in params.items():
                if not (_is_kind(value, NUMBER) and math.isfinite(value)):
                    problems.append(f"{where}.parameters[{key!r}]: expected a finite number, got {value!r}")
        if "fmu" not in entry and not params:
            problems.append(f"{where}: neither fmu nor parameters: the plant would be the [plant] itself")


def robust_plant_configs(config: StudyConfig) -> list[dict]:
    """``robust.plants`` with their defaults: ``{name, fmu, parameters}``, parameters over ``plant.parameters``.

    Parameters
    ----------
    config : StudyConfig
        A validated study configuration (:func:`validate` or :func:`load_config`).

    Returns
    -------
    list of dict
        One plain entry per robust plant: its ``name``, its ``fmu`` (the [plant]'s where it names none)
        and its ``parameters`` (its own over ``plant.parameters``).
    """
    return [{"name": e["name"], "fmu": e.get("fmu", config.plant.fmu),
             "parameters": {**config.plant.parameters, **e.get("parameters", {})}}
            for e in config.robust.plants]


def _located(disturbance):
    for key in ("lines", "position_lines", "noise"):
        for i, comp in enumerate(getattr(disturbance, key)):
            yield f"disturbance.{key}[{i}]", comp


def load_config(path: str | Path) -> StudyConfig:
    """Read and validate a study TOML file; the FMU path is resolved against the file's folder.

    Parameters
    ----------
    path : str or Path
        The study's TOML file (UTF-8, a byte-order mark allowed).

    Returns
    -------
    StudyConfig
        The validated configuration, its FMU and data-file paths (``plant.fmu``, ``plant.frd``,
        ``scan.error_records``, ``controllers.frd`` and the coefficients' ``frd``) made absolute.

    Raises
    ------
    ConfigError
        If the file is missing or not TOML, and otherwise listing every problem at once: those of
        :func:`validate`, FMU or data files that do not exist, and input, output, parameter, state
        and disturbance names the FMU's model description does not have (robust plants' FMUs
        included).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such configuration file")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a byte-order mark is no error
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML", [str(err)]) from err
    problems: list[str] = []
    try:
        plain = _checked(raw, source=str(path))  # plain: its paths are made absolute below, before freezing
    except ConfigError as err:
        problems = err.problems
        plain = None
    plant_raw = raw.get("plant", {}) if isinstance(raw.get("plant"), dict) else {}
    measured = plant_raw.get("source", "fmu") == "measured"
    fmu = plant_raw.get("fmu", SCHEMA["plant"]["fmu"].default)
    resolved = None
    if isinstance(fmu, str) and not measured:
        resolved = resolve_fmu_path(fmu, base=path.parent)
        if not resolved.is_file():
            relative = "" if Path(fmu).expanduser().is_absolute() else ", relative to the config's folder"
            problems.append(f"plant.fmu: no FMU file at {resolved} (given as {fmu!r}{relative})")
        elif plain is not None:
            from casapeak.fmu.conformance import check_channels, disturbance_name_problems

            plant, point = plain["plant"], plain["operating_point"]
            axes = len(STAGE_AXES) if plain["controllers"]["preset"] == "stage-default" else None
            problems += check_channels(resolved, plant["inputs"], plant["outputs"], plant["parameters"],
                                       point["states"], point["inputs"], n_controller_axes=axes,
                                       needs_model_exchange=False)
            problems += disturbance_name_problems(_freeze_config(plain), resolved)
    if resolved is not None and resolved.is_file():  # even when other keys are wrong: all problems at once
        problems += _robust_fmu_problems(plain if plain is not None else _lenient(raw), resolved, path.parent)
    files = {}
    for section, key in (("plant", "frd"), ("scan", "error_records"), ("controllers", "frd")):
        table = raw.get(section, {})
        value = table.get(key) if isinstance(table, dict) else None
        if isinstance(value, str) and value:
            files[(section, key)] = resolve_fmu_path(value, base=path.parent)
            if not files[(section, key)].is_file():
                relative = "" if Path(value).expanduser().is_absolute() else ", relative to the config's folder"
                problems.append(f"{section}.{key}: no file at {files[(section, key)]} (given as {value!r}{relative})")
    if problems:
        raise ConfigError(f"{path}: {len(problems)} problem(s) in the study configuration", problems)
    if resolved is not None:
        plain["plant"]["fmu"] = str(resolved)
    for (section, key), file in files.items():
        plain[section][key] = str(file)
    for axis, spec in plain["controllers"]["coefficients"].items():
        if isinstance(spec, dict) and isinstance(spec.get("frd"), str):
            spec["frd"] = str(resolve_fmu_path(spec["frd"], base=path.parent))
    return _freeze_config(plain)


def _lenient(raw: dict) -> dict:
    """The defaults with every value of ``raw`` that has the right type (for checks that can run
    on a config with problems elsewhere)."""
    plain = default_config()
    for section in ("plant", "operating_point", "controllers", "robust"):
        table = raw.get(section)
        for key, value in (table.items() if isinstance(table, dict) else ()):
            if key in SCHEMA[section] and _is_kind(value, SCHEMA[section][key].kind):
                plain[section][key] = value
    return plain


def _robust_fmu_problems(plain: dict, base_fmu: Path, base: Path) -> list[str]:
    """Each robust plant's FMU resolved (in place) and its names checked against that FMU's description.

    A plant on the [plant]'s FMU has its own parameters checked (the [plant]'s check covers the
    rest); a plant on another FMU has every name checked. Entries whose own keys are malformed
    are skipped: :func:`_check_robust` reports them.
    """
    from casapeak.fmu.conformance import DEFAULT_LOCATIONS, check_channels

    problems: list[str] = []
    plant, point = plain["plant"], plain["operating_point"]
    axes = len(STAGE_AXES) if plain["controllers"]["preset"] == "stage-default" else None
    plants = plain["robust"]["plants"] if isinstance(plain["robust"]["plants"], list) else []
    for i, entry in enumerate(plants):
        where = f"robust.plants[{i}]"
        if not (isinstance(entry, dict) and isinstance(entry.get("fmu", ""), str) and entry.get("fmu", "x")
                and isinstance(entry.get("parameters", {}), dict)):
            continue
        own = {k: v for k, v in entry.get("parameters", {}).items() if _is_kind(v, NUMBER)}
        if "fmu" not in entry:
            found = check_channels(base_fmu, plant["inputs"], plant["outputs"], own,
                                   locations={**DEFAULT_LOCATIONS, "parameters": f"{where}.parameters"},
                                   needs_model_exchange=False)
            problems += [p for p in found if p.startswith(f"{where}.parameters")]
            continue
        fmu = resolve_fmu_path(entry["fmu"], base=base)
        if not fmu.is_file():
            problems.append(f"{where}.fmu: no FMU file at {fmu} (given as {entry['fmu']!r}, relative to the "
                            "config's folder)")
            continue
        params = {k: v for k, v in plant["parameters"].items() if _is_kind(v, NUMBER)} | own
        locations = {**DEFAULT_LOCATIONS, "fmu": f"{where}.fmu",
                     "parameters": f"{where}.parameters (over plant.parameters)"}
        found = check_channels(fmu, plant["inputs"], plant["outputs"], params, point["states"], point["inputs"],
                               n_controller_axes=axes, locations=locations, needs_model_exchange=False)
        problems += [p if p.startswith(where) else f"{where} ({entry.get('name')}), its FMU {fmu.name}: {p}"
                     for p in found]
        entry["fmu"] = str(fmu)
    return problems


def resolve_fmu_path(fmu: str, base: Path | None = None) -> Path:
    """An absolute path of an FMU (or data file): as given if absolute, else the first existing
    one relative to ``base`` (the config's folder), the current folder or the repo.

    Parameters
    ----------
    fmu : str
        The path as written in the configuration (``~`` expanded).
    base : Path, optional
        The configuration file's folder, tried first.

    Returns
    -------
    Path
        The resolved absolute path; where no candidate exists, the path relative to ``base`` (or
        the current folder without one), so the caller can report it as missing.
    """
    candidate = Path(fmu).expanduser()
    if candidate.is_absolute():
        return candidate
    for root in ([base] if base is not None else []) + [Path.cwd(), REPO_ROOT]:
        if (root / candidate).exists():
            return (root / candidate).resolve()
    return ((base or Path.cwd()) / candidate).resolve()


def dumps(config: StudyConfig | Mapping[str, Any]) -> str:
    """Write a config as TOML with ``tomli_w``, so that ``validate(tomllib.loads(dumps(c))) == c``.

    Every string round-trips, whatever it holds (quotes, backslashes, newlines, form feeds,
    non-ASCII): the TOML is written by the library, not by hand.

    Parameters
    ----------
    config : StudyConfig or dict
        A validated configuration, or a full nested dict (every section and key of the schema;
        optional sections such as ``robust`` may be missing and are left out while at their
        defaults).

    Returns
    -------
    str
        The TOML text, sections and keys in the schema's order.

    Raises
    ------
    TypeError
        If a value is not a bool, number, string, list or table.
    """
    import tomli_w

    config = thaw(config)
    doc: dict[str, dict[str, Any]] = {}
    for section, fields in SCHEMA.items():
        if section in OPTIONAL_SECTIONS and config.get(section, OPTIONAL_SECTIONS[section]) == OPTIONAL_SECTIONS[section]:
            continue  # a study without it reads (and hashes) as it did before the section existed
        doc[section] = {key: config[section][key] for key in fields}
    return tomli_w.dumps(doc)
