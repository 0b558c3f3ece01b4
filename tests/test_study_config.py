"""The validated study configuration is a frozen StudyConfig: attribute access, no changes after
validation, every problem at once with its location, derived configs validated again, and a
plain dict (TOML, JSON) form that round-trips.

Reference values are the schema's own defaults (``casapeak.config.SCHEMA``: the paper's
section 4 settings) and the values written into each test.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import pickle
import tomllib
from pathlib import Path

import pytest

from casapeak.config import SCHEMA, SECTION_CLASSES, StudyConfig, default_config, dumps, validate
from casapeak.config_types import FrozenTable
from casapeak.exceptions import ConfigError

REPO = Path(__file__).resolve().parents[1]



@pytest.fixture(scope="module")
def nested() -> StudyConfig:
    """A config with every kind of nested value: a parameter table, arrays, tables in an array,
    per-axis coefficient tables and a robust plant."""
    raw = default_config()
    raw["plant"]["parameters"] = {"mass_kg": 30.0}
    raw["design"]["axes"] = ["x", "y"]
    raw["disturbance"]["lines"] = [{"at": "output:x", "freq_hz": 6.67, "amplitude": 1e-6, "harmonics": 2}]
    raw["controllers"]["coefficients"] = {"x": {"num": [1.0, 2.0], "den": [1.0, 3.0, 4.0]}}
    raw["robust"]["plants"] = [{"name": "heavy", "parameters": {"mass_kg": 35.0}}]
    return validate(raw)


def test_values_are_attributes_with_the_schemas_defaults():
    c = validate({})
    # SCHEMA (paper section 4): 1000 points, 1-500 Hz, 4 dB / 20 deg, alpha in [1e5, 1e7]
    assert (c.grid.n, c.grid.f_min_hz, c.grid.f_max_hz) == (1000, 1.0, 500.0)
    assert (c.design.gain_margin_db, c.design.phase_margin_deg) == (4.0, 20.0)
    assert (c.design.alpha_min, c.design.alpha_max) == (1e5, 1e7)
    assert c.design.axes == ("x",) and c.scan.axis == "x"


def test_one_source_of_truth_fields_and_metadata_come_from_the_schema():
    assert list(dataclasses.fields(StudyConfig)) and [f.name for f in dataclasses.fields(StudyConfig)] == list(SCHEMA)
    for section, cls in SECTION_CLASSES.items():
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert list(fields) == list(SCHEMA[section]), section
        for key, f in fields.items():
            spec = SCHEMA[section][key]
            assert f.metadata["schema"] is spec and f.metadata["help"] == spec.help
            assert (f.metadata["minimum"], f.metadata["maximum"], f.metadata["choices"]) == \
                (spec.minimum, spec.maximum, spec.choices)
    assert dataclasses.fields(SECTION_CLASSES["grid"])[0].metadata["maximum"] == 20_000


def test_frozen_all_the_way_down(nested):
    with pytest.raises(dataclasses.FrozenInstanceError):
        nested.grid.n = 250
    with pytest.raises(dataclasses.FrozenInstanceError):
        nested.grid = None
    with pytest.raises(TypeError, match="with_values"):
        nested.plant.parameters["mass_kg"] = 1.0
    with pytest.raises(TypeError):
        nested.disturbance.lines[0]["freq_hz"] = 5.0
    with pytest.raises(TypeError):
        nested.controllers.coefficients["x"]["num"] += (3.0,)      # a tuple inside a FrozenTable
    with pytest.raises(TypeError):
        nested.plant.parameters.update(mass_kg=1.0)
    assert isinstance(nested.design.axes, tuple) and isinstance(nested.plant.parameters, FrozenTable)
    assert hash(nested) == hash(validate(nested.to_dict()))


def test_validate_does_not_share_the_callers_lists():
    raw = default_config()
    c = validate(raw)
    raw["design"]["axes"].append("y")
    raw["plant"]["parameters"]["mass_kg"] = 99.0
    assert c.design.axes == ("x",) and "mass_kg" not in c.plant.parameters


def test_round_trips_through_dict_toml_json_and_pickle(nested):
    d = nested.to_dict()
    assert type(d["plant"]["parameters"]) is dict and type(d["design"]["axes"]) is list
    assert type(d["disturbance"]["lines"][0]) is dict and type(d["controllers"]["coefficients"]["x"]["num"]) is list
    assert StudyConfig.from_dict(d) == nested
    assert validate(tomllib.loads(dumps(nested))) == nested
    assert dumps(nested) == dumps(d)                                  # dumps takes either
    assert validate(json.loads(json.dumps(d))) == nested
    assert pickle.loads(pickle.dumps(nested)) == nested               # Dask and process pools
    d["grid"]["n"] = 250                                              # the dict is the caller's own
    assert nested.grid.n == 1000


def test_derived_configs_are_validated_again_and_leave_the_original():
    c = validate({})
    r = c.with_values({"grid.n": 250, "output": {"folder": "R", "progress": False}})
    assert (r.grid.n, r.output.folder, r.output.progress, r.output.report) == (250, "R", False, "html")
    assert (c.grid.n, c.output.folder) == (1000, "results/paper")
    assert c.replace(**{"grid.n": 250}) == c.with_values({"grid.n": 250})
    with pytest.raises(ConfigError, match=r"grid.n: expected a value in \[10, 20000\], got 3"):
        c.replace(**{"grid.n": 3})


def test_every_problem_at_once_with_location_and_did_you_mean():
    with pytest.raises(ConfigError) as err:
        validate({}).with_values({"grdi.n": 5, "grid.nn": 5, "design.gain_margin_db": "four", "scan.axis": "xx"})
    problems = err.value.problems
    assert len(problems) == 4, problems
    assert any(p.startswith("[grdi]: unknown section (did you mean [grid]?)") for p in problems)
    assert any(p.startswith("grid.nn: unknown key (did you mean 'n'?)") for p in problems)
    assert "design.gain_margin_db: expected number, got str 'four'" in problems
    assert any(p.startswith("scan.axis: 'xx' is not one of plant.outputs") and "did you mean 'x'" in p
               for p in problems)


def test_design_settings_and_filter_specs_come_from_the_design_section():
    c = validate({"design": {"gain_margin_db": 6.0, "gershgorin_band": [0.4, 3.0], "harmonics": 2,
                             "rho_start": 1e-3}})
    s = c.design_settings()
    assert (s.gm_db, s.pm_deg, tuple(s.band_factors), tuple(s.alpha_bounds)) == (6.0, 20.0, (0.4, 3.0), (1e5, 1e7))
    specs = c.filter_specs(6.67, 500.0)
    assert [sp.freq_hz for sp in specs] == pytest.approx([6.67, 13.34])
    assert len(c.filter_specs(6.67, 500.0, harmonics=1)) == 1


def test_a_validated_config_is_read_by_attribute_only():
    c = validate({})
    with pytest.raises(TypeError):          # no item access: a dict-style read is a bug, not a fallback
        c["grid"]
    with pytest.raises(TypeError):
        c.grid["n"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.grid.n = 3


def _item_reads(root: Path) -> list[str]:
    """``config["..."]`` / ``x.config["..."]`` subscripts (a string key) in casapeak's code, by its
    syntax tree (strings and comments that show such a read are not reads)."""
    found = []
    for path in sorted((root / "casapeak").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant)
                    and isinstance(node.slice.value, str)):
                continue
            target = node.value
            name = target.id if isinstance(target, ast.Name) else target.attr if isinstance(target, ast.Attribute) \
                else None
            if name == "config":
                found.append(f"{rel}:{node.lineno}: config[{node.slice.value!r}]")
    return found


def test_casapeak_reads_the_config_by_attribute(tmp_path):
    # the check itself must see such a read: a module written with one is reported
    (tmp_path / "casapeak").mkdir()
    (tmp_path / "casapeak" / "bad.py").write_text('def f(config):\n    return config["grid"]["n"]\n')
    (tmp_path / "casapeak" / "fine.py").write_text('"""Reads ``config["grid"]``."""\nx = {"config": 1}["config"]\n')
    assert _item_reads(tmp_path) == ["casapeak/bad.py:2: config['grid']"]
    assert _item_reads(REPO) == []
