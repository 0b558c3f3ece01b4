"""A fleet configuration: one base study and its machine variants, split into training and held out.

A fleet file is TOML::

    [fleet]
    variant_reports = false          # HTML report per variant study (slower)
    ship_fmu = false                 # send FMU bytes with the task instead of a shared path

    [split]
    held_out = ["stage07"]           # names held out of the robust design, or
    # held_out_count = 2             # that many picked at random (seeded by [split].seed)
    # seed = 0

    [robust]
    peak_frequency_hz = "auto"       # median of the training variants' peak frequencies, or Hz
    # alpha_min = 1e5                # lower end of the robust bisection (default: study.design.alpha_min)

    [study.grid]                     # the base study: any table of a study file, under [study.*]
    n = 1000

    [[variants]]                     # explicit variants: parameter sets and/or another FMU file
    name = "heavy"
    parameters = { mass_kg = 27.5 }

    [[distributions]]                # generated variants: `count` draws, seeded
    prefix = "stage"
    count = 8
    seed = 1
    [distributions.parameters]
    mass_kg = { distribution = "uniform", low = 22.5, high = 27.5 }
    mode1_freq_hz = { distribution = "normal", mean = 450.0, std = 7.5 }

Every problem of a file (unknown keys, bad distributions, a parameter the FMU lacks, names held
out that no variant has) is reported at once, as :func:`casapeak.config.validate` does for a study.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from casapeak.config import MAX_SEED, NUMBER, Field, StudyConfig, check_table, resolve_fmu_path, section_class, validate
from casapeak.config_types import FrozenTable, freeze
from casapeak.exceptions import ConfigError

__all__ = ["FleetConfig", "VariantSpec", "FleetOptions", "SplitOptions", "RobustOptions", "FLEET_SCHEMA",
           "load_fleet", "fleet_from_dict", "variant_study_config", "robust_design_config", "DISTRIBUTIONS"]

#: Distribution kinds and the keys each needs.
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std")}

_TOP_KEYS = ("fleet", "split", "robust", "study", "variants", "distributions")

#: The fleet's own tables, checked as the study's sections are (:func:`casapeak.config.check_table`).
FLEET_SCHEMA: dict[str, dict[str, Field]] = {
    "fleet": {
        "variant_reports": Field(bool, False, "write an HTML report per variant study (slower)"),
        "ship_fmu": Field(bool, False, "send the FMU bytes with each task instead of a shared path"),
    },
    "split": {
        "held_out": Field(list, [], "names of the variants held out of the robust design", item_kind=str),
        "held_out_count": Field(int, 0, "that many variants held out, picked at random (seeded by split.seed)",
                                minimum=0),
        "seed": Field(int, 0, "seed of the random pick of held_out_count", minimum=0, maximum=MAX_SEED),
    },
    "robust": {
        "enabled": Field(bool, True, "run the robust design over the training variants"),
        "peak_frequency_hz": Field((str, *NUMBER), "auto", "the robust filter's frequency, Hz, or 'auto' (median "
                                                           "of the training variants' peak frequencies)"),
        "alpha_min": Field(NUMBER, None, "lower end of the robust bisection over alpha (default: "
                                         "study.design.alpha_min)", minimum=0, exclusive_minimum=True),
    },
}
#: Keys of one ``[[variants]]`` entry.
VARIANT_SCHEMA: dict[str, Field] = {
    "name": Field(str, "", "folder name of its study (letters, digits, '-', '_', '.')"),
    "fmu": Field(str, "", "path of its FMU file (default: study.plant.fmu), relative to the fleet file"),
    "parameters": Field(dict, {}, "FMU parameters over study.plant.parameters", item_kind=NUMBER),
}
#: Keys of one ``[[distributions]]`` entry.
DISTRIBUTION_SCHEMA: dict[str, Field] = {
    "prefix": Field(str, "variant", "names of the drawn variants: prefix01, prefix02, ..."),
    "count": Field(int, 1, "number of variants drawn", minimum=1),
    "seed": Field(int, 0, "seed of the draws (one stream per parameter)", minimum=0, maximum=MAX_SEED),
    "fmu": Field(str, "", "path of their FMU file (default: study.plant.fmu)"),
    "parameters": Field(dict, {}, "one distribution per parameter: { distribution = 'uniform', low, high } or "
                                  "{ distribution = 'normal', mean, std }"),
}

FleetOptions = section_class("fleet", FLEET_SCHEMA["fleet"], name="FleetOptions")
SplitOptions = section_class("split", FLEET_SCHEMA["split"], name="SplitOptions")
RobustOptions = section_class("robust", FLEET_SCHEMA["robust"], name="RobustOptions")
for _cls in (FleetOptions, SplitOptions, RobustOptions):
    _cls.__module__ = __name__  # pickled by name (Dask)


@dataclass(frozen=True)
class VariantSpec:
    """One machine of the fleet.

    Attributes
    ----------
    name : str
        Folder name of its study (``DIR/variants/NAME``); letters, digits, ``-``, ``_``, ``.``.
    fmu : str
        Absolute path of its FMU file.
    parameters : FrozenTable
        FMU parameters set on top of the base study's ``plant.parameters`` (read-only).
    held_out : bool
        True: not used by the robust design, verified with the robust filter instead.
    """

    name: str
    fmu: str
    parameters: Mapping[str, float]
    held_out: bool = False

    def __post_init__(self):
        object.__setattr__(self, "parameters", freeze(self.parameters))  # deeply frozen, like the study

    @property
    def role(self) -> str:
        return "held_out" if self.held_out else "training"


@dataclass(frozen=True)
class FleetConfig:
    """A validated fleet: the base study (a validated StudyConfig) and its variants, frozen.

    Attributes
    ----------
    base : StudyConfig
        The base study, validated as a study file is (FMU path absolute).
    variants : tuple of VariantSpec
        Every variant, explicit ones first, then the drawn ones.
    options : FleetOptions
        The ``[fleet]`` table.
    split : SplitOptions
        The ``[split]`` table.
    robust : RobustOptions
        The ``[robust]`` table.
    source : str
        Where the fleet came from (its file), for messages.
    raw : FrozenTable
        The fleet tables as read (read-only; ``thaw`` it to edit and validate again).
    """

    base: StudyConfig
    variants: tuple[VariantSpec, ...]
    options: FleetOptions = field(default_factory=FleetOptions)
    split: SplitOptions = field(default_factory=SplitOptions)
    robust: RobustOptions = field(default_factory=RobustOptions)
    source: str = "fleet"
    raw: FrozenTable = field(default_factory=FrozenTable, repr=False, compare=False)

    @property
    def variant_reports(self) -> bool:
        """``fleet.variant_reports``: an HTML report per variant study."""
        return self.options.variant_reports

    @property
    def ship_fmu(self) -> bool:
        """``fleet.ship_fmu``: the FMU bytes travel with each task."""
        return self.options.ship_fmu

    @property
    def robust_enabled(self) -> bool:
        """``robust.enabled``: run the robust design over the training variants."""
        return self.robust.enabled

    @property
    def robust_peak_frequency_hz(self) -> float | str:
        """``robust.peak_frequency_hz``: Hz, or ``'auto'`` (median of the training variants')."""
        return self.robust.peak_frequency_hz

    @property
    def robust_alpha_min(self) -> float | None:
        """``robust.alpha_min``: lower end of the robust bisection (None: ``design.alpha_min``)."""
        return self.robust.alpha_min

    @property
    def training(self) -> list[VariantSpec]:
        return [v for v in self.variants if not v.held_out]

    @property
    def held_out(self) -> list[VariantSpec]:
        return [v for v in self.variants if v.held_out]

    def variant(self, name: str) -> VariantSpec:
        """The variant called ``name`` (KeyError for none).

        Parameters
        ----------
        name : str
            The variant's name (its folder name).
        """
        for v in self.variants:
            if v.name == name:
                return v
        raise KeyError(name)


def _unknown_keys(where: str, table: dict, allowed, problems: list[str]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), allowed, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            problems.append(f"{where}.{key}: unknown key{hint}; keys are {list(allowed)}")


def _array_of_tables(raw: dict, key: str, fields: str, schema: dict[str, Field],
                     problems: list[str]) -> Iterator[tuple[str, dict]]:
    """``(location, table)`` for each table of the array of tables ``[[key]]`` that is a table.

    A ``key`` that is not an array, an entry that is not a table (``fields`` names what it should
    hold), and unknown keys and bad values of a table (:func:`casapeak.config.check_table`) are
    appended to ``problems``; the entries that are not tables are skipped.
    """
    entries = raw.get(key, [])
    if not isinstance(entries, list):
        problems.append(f"{key}: expected an array of tables [[{key}]]")
        return
    for i, table in enumerate(entries):
        where = f"{key}[{i}]"
        if not isinstance(table, dict):
            problems.append(f"{where}: expected a table with {fields}")
            continue
        yield where, check_table(where, table, schema, problems, title=f"[[{key}]]")


def _fmu_entry(table: dict) -> str | None:
    """The table's optional ``fmu`` path; None where it is missing or not a string (reported by
    the table's check)."""
    fmu = table.get("fmu")
    return fmu if isinstance(fmu, str) and fmu else None


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _valid_name(name) -> bool:
    return isinstance(name, str) and bool(name) and all(c.isalnum() or c in "-_." for c in name) \
        and name not in (".", "..")


def _draw(spec: dict, rng: np.random.Generator, count: int) -> np.ndarray:
    kind = spec["distribution"]
    if kind == "uniform":
        return rng.uniform(spec["low"], spec["high"], count)
    return rng.normal(spec["mean"], spec["std"], count)


def _check_distribution(where: str, spec, problems: list[str]) -> bool:
    if not isinstance(spec, dict):
        problems.append(f"{where}: expected a table {{ distribution = \"uniform\", low = .., high = .. }} or "
                        f"{{ distribution = \"normal\", mean = .., std = .. }}, got {spec!r}")
        return False
    kind = spec.get("distribution")
    if kind not in DISTRIBUTIONS:
        problems.append(f"{where}.distribution: expected one of {list(DISTRIBUTIONS)}, got {kind!r}")
        return False
    needed = DISTRIBUTIONS[kind]
    _unknown_keys(where, spec, ("distribution", *needed), problems)
    ok = True
    for key in needed:
        if not _is_number(spec.get(key)):
            problems.append(f"{where}.{key}: expected a finite number, got {spec.get(key)!r}")
            ok = False
    if ok and kind == "uniform" and not spec["low"] < spec["high"]:
        problems.append(f"{where}: expected low < high, got low={spec['low']!r}, high={spec['high']!r}")
        ok = False
    if ok and kind == "normal" and not spec["std"] > 0:
        problems.append(f"{where}.std: expected > 0, got {spec['std']!r}")
        ok = False
    return ok


def _numbers(params) -> dict:
    """The finite numeric entries of a parameter table, as floats (the table's check reports the rest)."""
    return {str(k): float(v) for k, v in params.items() if _is_number(v)} if isinstance(params, dict) else {}


def _fmu_parameter_names(fmu: str, cache: dict) -> list[str] | None:
    """Names of the FMU's parameters (from modelDescription.xml, no binary loaded); None if unreadable."""
    if fmu not in cache:
        from casapeak.fmu import check_archive

        try:
            info = check_archive(fmu)
            cache[fmu] = [v.name for v in info.description.variables
                          if v.causality in ("parameter", "calculatedParameter")]
        except Exception as err:  # noqa: BLE001 - any archive problem is reported as a config problem
            cache[fmu] = err
    return cache[fmu]


def fleet_from_dict(raw: dict, base_dir: Path | None = None, source: str = "fleet") -> FleetConfig:
    """Validate a fleet description (the parsed TOML); raise ConfigError listing every problem.

    Parameters
    ----------
    raw : dict
        The fleet tables (see the module docstring).
    base_dir : path, optional
        Folder that relative FMU paths refer to (the fleet file's folder).
    source : str
        Where the tables came from (the file's path), for messages.
    """
    problems: list[str] = []
    _unknown_keys("fleet file", {k: None for k in raw}, _TOP_KEYS, problems)
    opts, split, robust = _option_tables(raw, problems)
    base, base_fmu = _base_study(raw.get("study", {}), base_dir, problems)
    specs = _listed_variants(raw, problems) + _drawn_variants(raw, problems)
    names = [s[0] for s in specs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        problems.append(f"variants: names must be unique; {dupes} appear more than once")
    if not specs:
        problems.append("variants: the fleet has no variant; add [[variants]] or [[distributions]]")
    resolved = _variants_on_their_fmus(specs, base_fmu, base_dir, problems)
    held = _held_out_names(split, names, problems)
    if held is not None and names and len(set(held)) >= len(set(names)):
        problems.append(f"split: every variant is held out ({len(names)}); at least one must be for training")
    if problems:
        raise ConfigError(f"{source}: {len(problems)} problem(s) in the fleet configuration", problems)
    variants = tuple(VariantSpec(name, path, params, name in held) for name, path, params in resolved)
    return FleetConfig(base=base, variants=variants, options=FleetOptions(**freeze(opts)),
                       split=SplitOptions(**freeze(split)), robust=RobustOptions(**freeze(robust)), source=source,
                       raw=freeze(raw))


# --- the steps of fleet_from_dict (each appends what is wrong to ``problems``) ------------------
def _option_tables(raw: dict, problems: list[str]) -> tuple[dict, dict, dict]:
    """The ``[fleet]``, ``[split]`` and ``[robust]`` tables (empty where missing or not a table),
    their keys and values checked."""
    tables = []
    for where, schema in FLEET_SCHEMA.items():
        table = raw.get(where, {})
        if not isinstance(table, dict):
            problems.append(f"[{where}]: expected a table, got {type(table).__name__}")
            table = {}
        tables.append(check_table(where, table, schema, problems))
    opts, split, robust = tables
    peak = robust.get("peak_frequency_hz", "auto")  # its type is checked; the word and the sign here
    if isinstance(peak, str) and peak != "auto" or _is_number(peak) and not peak > 0:
        problems.append(f"robust.peak_frequency_hz: expected 'auto' or a frequency in Hz > 0, got {peak!r}")
    return opts, split, robust


def _base_study(study_raw, base_dir: Path | None, problems: list[str]) -> tuple[StudyConfig | None, str | None]:
    """The base study validated as a study file is, and its FMU's resolved path (None where either
    is wrong)."""
    if not isinstance(study_raw, dict):
        problems.append(f"[study]: expected the base study's tables ([study.plant], [study.grid], ...), "
                        f"got {type(study_raw).__name__}")
        return None, None
    try:
        base = validate(study_raw, source="study")
    except ConfigError as err:
        problems += [f"study: {p}" for p in err.problems]
        return None, None
    base_fmu = str(resolve_fmu_path(base.plant.fmu, base=base_dir))
    if not Path(base_fmu).is_file():
        problems.append(f"study.plant.fmu: no FMU file at {base_fmu}")
        return base, None
    return base.with_values({"plant.fmu": base_fmu}, source="study"), base_fmu


def _listed_variants(raw: dict, problems: list[str]) -> list[tuple[str, str | None, dict, str]]:
    """``(name, fmu, parameters, where)`` of each ``[[variants]]`` entry."""
    specs = []
    for where, v in _array_of_tables(raw, "variants", "name, parameters and/or fmu", VARIANT_SCHEMA, problems):
        if not _valid_name(v.get("name")):
            problems.append(f"{where}.name: expected a folder name (letters, digits, '-', '_', '.'), "
                            f"got {v.get('name')!r}")
            continue
        specs.append((v["name"], _fmu_entry(v), _numbers(v.get("parameters", {})), where))
    return specs


def _drawn_variants(raw: dict, problems: list[str]) -> list[tuple[str, str | None, dict, str]]:
    """``(name, fmu, parameters, where)`` of the variants each ``[[distributions]]`` entry draws:
    ``count`` of them, named ``prefix01``..., each parameter from its own seeded stream ``(seed, j)``
    so that adding a parameter does not change the others' draws."""
    specs = []
    for where, d in _array_of_tables(raw, "distributions", "prefix, count, seed and parameters",
                                     DISTRIBUTION_SCHEMA, problems):
        count, seed, prefix = d.get("count"), d.get("seed", 0), d.get("prefix", "variant")
        if count is None:
            problems.append(f"{where}.count: expected the number of variants to draw (an integer >= 1)")
        if isinstance(prefix, str) and not _valid_name(prefix):
            problems.append(f"{where}.prefix: expected letters, digits, '-', '_', '.', got {prefix!r}")
        # wrong types and ranges were reported by the table's check: such an entry draws nothing
        ok = (_is_int(count) and count >= 1 and _is_int(seed) and 0 <= seed <= MAX_SEED
              and isinstance(prefix, str) and _valid_name(prefix))
        params = d.get("parameters", {})
        if not isinstance(params, dict) or not params:
            problems.append(f"{where}.parameters: expected a table of distributions, one per parameter name")
            continue
        for name, spec in params.items():
            ok = _check_distribution(f"{where}.parameters.{name}", spec, problems) and ok
        fmu = _fmu_entry(d)
        if not ok:
            continue
        draws = {name: _draw(spec, np.random.default_rng([seed, j]), count)
                 for j, (name, spec) in enumerate(params.items())}
        width = max(2, len(str(count)))
        for k in range(count):
            specs.append((f"{prefix}{k + 1:0{width}d}", fmu, {n: float(x[k]) for n, x in draws.items()}, where))
    return specs


def _variants_on_their_fmus(specs, base_fmu: str | None, base_dir: Path | None,
                            problems: list[str]) -> list[tuple[str, str, dict]]:
    """``(name, fmu path, parameters)`` of each variant whose FMU exists and has every parameter it
    sets (a missing one named, with close matches)."""
    cache: dict = {}
    resolved = []
    for name, fmu, params, where in specs:
        path = str(resolve_fmu_path(fmu, base=base_dir)) if fmu else base_fmu
        if fmu and not Path(path).is_file():
            problems.append(f"{where}.fmu: no FMU file at {path} (variant {name!r})")
            continue
        if path is None:
            continue
        known = _fmu_parameter_names(path, cache)
        if isinstance(known, Exception):
            problems.append(f"{where}: FMU {path} cannot be read: {known}")
            continue
        for p in params:
            if p not in known:
                close = difflib.get_close_matches(p, known, n=3, cutoff=0.5)
                hint = f"; close matches: {close}" if close else ""
                problems.append(f"{where}: variant {name!r} sets parameter {p!r}, which {Path(path).name} "
                                f"does not have{hint}")
        resolved.append((name, path, params))
    return resolved


def _held_out_names(split: dict, names: list[str], problems: list[str]) -> list[str] | None:
    if "held_out" in split and "held_out_count" in split:
        problems.append("split: give held_out (names) or held_out_count, not both")
        return None
    if "held_out" in split:
        held = split["held_out"]
        if not isinstance(held, list) or not all(isinstance(h, str) for h in held):
            return None  # reported by the table's check
        for h in held:
            if h not in names:
                close = difflib.get_close_matches(h, names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                problems.append(f"split.held_out: no variant is named {h!r}{hint}")
        return list(held)
    count = split.get("held_out_count", 0)
    seed = split.get("seed", 0)
    if not (_is_int(count) and count >= 0 and _is_int(seed) and 0 <= seed <= MAX_SEED):
        return None  # reported by the table's check
    if count > len(names):
        problems.append(f"split.held_out_count: {count} is more than the {len(names)} variants")
        return None
    pick = np.random.default_rng(seed).choice(len(names), size=count, replace=False) if count else []
    return [names[i] for i in sorted(int(i) for i in pick)]


def load_fleet(path) -> FleetConfig:
    """Read and validate a fleet TOML file; FMU paths are relative to the file's folder.

    Parameters
    ----------
    path : str or PathLike
        The fleet file (TOML, see the module docstring).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such fleet configuration file")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not valid TOML", [str(err)]) from err
    return fleet_from_dict(raw, base_dir=path.parent, source=str(path))


def robust_design_config(fleet: FleetConfig) -> dict[str, Any]:
    """The base study config with the robust design's own alpha bracket (``robust.alpha_min``).

    Parameters
    ----------
    fleet : FleetConfig
        The validated fleet.
    """
    config = fleet.base
    if fleet.robust_alpha_min is not None:
        alpha_min = float(fleet.robust_alpha_min)
        config = config.with_values({"design.alpha_min": alpha_min,
                                     "design.alpha_max": max(config.design.alpha_max, 10.0 * alpha_min)},
                                    source=f"{fleet.source}: the robust design's study")
    return config


def variant_study_config(fleet: FleetConfig, variant: VariantSpec, out_dir) -> dict[str, Any]:
    """The variant's study: a deep copy of the base with its FMU, parameters and folder.

    The folder is ``out_dir/variants/NAME``; progress bars are off (the study runs in a worker).

    Parameters
    ----------
    fleet : FleetConfig
        The validated fleet.
    variant : VariantSpec
        One of its variants.
    out_dir : str or PathLike
        The fleet's results folder.
    """
    base = fleet.base
    return base.with_values({"plant.fmu": variant.fmu, "plant.parameters": {**base.plant.parameters, **variant.parameters},
                             "output.folder": str(Path(out_dir) / "variants" / variant.name),
                             "output.progress": False}, source=f"{fleet.source}: variant {variant.name!r}")
