"""Study configuration: defaults are the paper's, round trip, every problem reported at once."""

import tomllib

import pytest

from casapeak.config import default_config, dumps, load_config, validate
from casapeak.exceptions import ConfigError


def test_defaults_are_the_papers_settings():
    # Paper section 4: 1000 points 1-500 Hz, 4 dB / 20 deg, rho_min 1e-6, eta_max 1e-9,
    # start rho 1e-6 / eta 0, alpha in [1e5, 1e7], stop at 1 %.
    c = default_config()
    assert (c["grid"]["n"], c["grid"]["f_min_hz"], c["grid"]["f_max_hz"]) == (1000, 1.0, 500.0)
    d = c["design"]
    assert (d["gain_margin_db"], d["phase_margin_deg"]) == (4.0, 20.0)
    assert (d["rho_min"], d["eta_max"], d["rho_start"], d["eta_start"]) == (1e-6, 1e-9, 1e-6, 0.0)
    assert (d["alpha_min"], d["alpha_max"], d["tolerance"]) == (1e5, 1e7, 0.01)
    assert d["axes"] == ["x"]


def test_round_trip_through_toml():
    c = default_config()
    c["design"]["axes"] = ["x", "y"]
    c["plant"]["parameters"] = {"mass_kg": 30.0}
    c["design"]["peak_frequency_hz"] = 6.67
    assert validate(tomllib.loads(dumps(c))).to_dict() == c
    assert validate(tomllib.loads(dumps(validate(c)))) == validate(c)


def test_every_problem_is_reported_at_once_with_its_location(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("""
[desgin]
axes = ["x"]
[design]
gain_margin_dB = 4
phase_margin_deg = "twenty"
alpha_min = 1e7
alpha_max = 1e5
axes = ["xx"]
[grid]
n = 3
""")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    text = str(info.value)
    problems = info.value.problems
    assert len(problems) == 6, problems
    assert "[desgin]: unknown section (did you mean [design]?)" in text
    assert "design.gain_margin_dB: unknown key (did you mean 'gain_margin_db'?)" in text
    assert "design.phase_margin_deg: expected number, got str 'twenty'" in text
    assert "design.alpha_min (1e+07) must be below design.alpha_max (100000)" in text
    assert "'xx' is not one of plant.outputs" in text and "did you mean 'x'" in text
    assert "grid.n: expected a value in [10, 20000], got 3" in text


def test_not_toml_and_missing_file_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.toml")
    (tmp_path / "broken.toml").write_text("[design\nx = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(tmp_path / "broken.toml")


def test_booleans_are_not_numbers_and_inf_is_rejected():
    with pytest.raises(ConfigError) as info:
        validate({"design": {"gain_margin_db": True, "alpha_max": float("inf")}})
    assert len(info.value.problems) == 2
