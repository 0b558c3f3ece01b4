"""``casapeak init --fmu`` writes a configuration that runs on any plant: inputs paired with outputs by
the strength of their response (never a zero one), disturbance inputs left out and named, the scan
long enough for its lowest line, the invented disturbance marked a placeholder, the TOML written by a
library (every string round-trips). Plants: tests/plant_factory.py, their matrices the known answers."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from casapeak.cli import main
from casapeak.config import REPO_ROOT, default_config, dumps, validate
from casapeak.exceptions import ConfigError, SpecificationError
from casapeak.fmu_config import LINE_PERIODS, PI_SETTLE_TIME_CONSTANTS, WEAK_PAIR, pair_by_response
from tests.plant_factory import LinearPlant, build_linear_fmi2, current_loop_plant, drivetrain_plant, swapping_plants


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    return swapping_plants(tmp_path_factory.mktemp("swapping_plants"), names=("springs", "drivetrain"))


def _init(tmp_path, fmu, *args):
    path = tmp_path / "my.toml"
    assert main(["init", str(path), "--fmu", str(fmu), *args]) == 0
    return tomllib.loads(path.read_text()), path.read_text()


# --- pairing by the strength of the response ------------------------------------------------------
def test_pairs_follow_the_strongest_responses_not_the_declared_order():
    # outputs y0, y1, y2 respond most to u2, u0, u1 (units differ per output: rows are scaled)
    G = np.array([[1e-3, 2e-4, 5e-2], [3.0, 0.2, 0.1], [1e-6, 4e-5, 1e-7]])
    p = pair_by_response(G, ["u0", "u1", "u2"], ["y0", "y1", "y2"])
    assert list(zip(p.inputs, p.outputs)) == [("u2", "y0"), ("u0", "y1"), ("u1", "y2")]
    assert p.relative == [1.0, 1.0, 1.0]


def test_a_zero_response_is_never_paired_and_disturbances_are_left_out_named():
    # y1 responds to nothing (an output identically zero), y3 to the disturbance only; d_F is what
    # y0 responds to most, and takes no part in the relative responses (its units are its own)
    G = np.array([[1.0, 0.25, 4.0], [0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
    p = pair_by_response(G, ["F", "T", "d_F"], ["y0", "y1", "y2", "y3"], {"d_F": "named as a disturbance input"})
    assert list(zip(p.inputs, p.outputs)) == [("F", "y0"), ("T", "y2")]
    assert p.left_out_outputs == {"y1": "its response to every input is zero",
                                  "y3": "it responds to the disturbance inputs only"}
    assert p.left_out_inputs == {"d_F": "named as a disturbance input"}
    assert p.relative == [1.0, 1.0]
    # an input no output responds to by more than WEAK_PAIR of its strongest response is no actuator of it
    weak = pair_by_response(np.array([[1.0, WEAK_PAIR / 2], [2.0, WEAK_PAIR / 4]]), ["F", "T"], ["y0", "y1"])
    assert list(zip(weak.inputs, weak.outputs)) == [("F", "y0")]
    assert "no output responds mainly to it" in weak.left_out_inputs["T"]
    with pytest.raises(ConfigError, match="no input can be paired") as err:
        pair_by_response(np.zeros((1, 2)), ["F", "d_F"], ["y"], {"d_F": "named"})
    assert any("input d_F: named" in p for p in err.value.problems)


def test_init_on_an_fmu_with_an_output_identically_zero(tmp_path):
    # the current loop with a second output whose C row is zero (an estimate the model never sets):
    # the pair is the coil current, the zero output is left out and said so
    base = current_loop_plant()
    plant = LinearPlant(base.A, base.B, np.array([[0.0], [1.0]]), base.state_names, base.input_names,
                        ("torque_est", "i_meas"), base.input_units, ("N.m", "A"), base.state_units)
    fmu = build_linear_fmi2(tmp_path, "zero_out", plant, kinds=("ME",))
    cfg, text = _init(tmp_path, fmu)
    assert cfg["plant"]["inputs"] == ["v_coil"] and cfg["plant"]["outputs"] == ["i_meas"]
    assert '# left out: output "torque_est": its response to every input is zero' in text


def test_init_on_carriages_on_springs_leaves_the_disturbance_input_out(plants, tmp_path):
    cfg, text = _init(tmp_path, plants["springs"])
    assert cfg["plant"]["inputs"] == ["F_a", "F_b"] and cfg["plant"]["outputs"] == ["pa", "pb"]
    assert '# left out: input "d_F": named as a disturbance input' in text
    assert cfg["disturbance"]["placeholder"] is True and "disturbance.placeholder = true" in text
    # a type-0 plant (springs), a mass line above its 2-3 Hz modes: the feedforward is carriage a's
    # 4 kg (springs_plant), read at the crossover, not 1 / (|P| w^2) at 1 Hz (12 kg, below the mode)
    assert cfg["scan"]["feedforward_mass_kg"] == pytest.approx(4.0, rel=0.01)
    validate(cfg)


def test_init_on_the_cs_only_fmu_pairs_by_its_open_loop_response(tmp_path):
    # Known answer: fmus/twomass.py; d_F is the load's disturbance force, F the motor's
    cfg, text = _init(tmp_path, REPO_ROOT / "fmus" / "twomass_fmi2_cs.fmu")
    assert cfg["plant"]["inputs"] == ["F"] and "d_F" not in cfg["plant"]["inputs"]
    assert "open-loop identification" in text and cfg["design"]["frd_source"] == "identified"


def test_the_scan_holds_the_lowest_line_after_the_settling(plants, tmp_path):
    # the drivetrain's PI loop crosses over low (its anti-resonance at 13 Hz): the settling time
    # max(0.15, 40 / (2 pi f_c)) s is long, and the window after it holds LINE_PERIODS of 5 Hz
    from casapeak.controllers.auto import auto_tune
    from casapeak.frd import FRD, paper_grid_rad_s
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.plant_recipe import ScanSetup

    cfg, text = _init(tmp_path, plants["drivetrain"])
    assert cfg["scan"]["feedforward_mass_kg"] == 0.0     # a speed: no m a feedforward
    A, B, C, D = drivetrain_plant().matrices()
    P = FRD.from_state_space(A, B, C[:1], D[:1], paper_grid_rad_s(400), inputs=["tau"], outputs=["w_motor"],
                             input_delay_s=LOOP_DELAY_S)
    tuned = auto_tune(P).axes["w_motor"]
    fc = tuned["crossover_hz"]
    # a PI loop (an integrating plant): PI_SETTLE_TIME_CONSTANTS of its integral zero at fc / 8
    assert tuned["structure"] == "PI"
    settle = max(ScanSetup.settle_for(fc), math.ceil(PI_SETTLE_TIME_CONSTANTS * 8 / (2 * math.pi * fc) * 100) / 100)
    line = cfg["disturbance"]["lines"][0]["freq_hz"]
    assert settle > 1.5      # this plant's loop is slow: the paper's 1.5 s would not do
    assert cfg["scan"]["settle_s"] == pytest.approx(settle)
    assert cfg["scan"]["constant_velocity_s"] == pytest.approx(math.ceil((settle + LINE_PERIODS / line) * 10) / 10)
    # the stroke follows the longer scan (twice its travel)
    assert cfg["scan"]["stroke"]["w_motor"] > 2 * 0.2 * cfg["scan"]["constant_velocity_s"]


# --- the TOML is the library's ---------------------------------------------------------------------
@pytest.mark.parametrize("text", ['a "quoted" name', "line one\nline two", "form\ffeed", "back\\slash \\u0041",
                                  "tab\tand \u00e9\u4e2d", "trailing quote\""])
def test_every_string_round_trips(text):
    c = default_config()
    c["output"]["folder"] = f"/tmp/{text}"
    c["scan"]["pitch_parameter"] = text
    c["plant"]["parameters"] = {text: 1.5}
    assert validate(tomllib.loads(dumps(c))).to_dict() == c


# --- the plant-swapping table ------------------------------------------------------------------------
def test_plant_swapping_table_leads_with_the_verdict_and_the_signed_changes(tmp_path):
    import json

    from studies import plant_swapping

    folder = tmp_path / "p1"
    folder.mkdir()
    (folder / "verdict.json").write_text(json.dumps({
        "status": "worse_on_plant", "scanned_axis": "y0", "judged_on": "fmu", "tolerance_points": 1.0,
        "change_percent": {"eq30": -81.7, "time_domain": 1244.0, "plant": 1243.9}, "worse_axes": {"y1": 12.5},
        "reason": "the filter slows the settling in the window"}))
    (tmp_path / "p2").mkdir()
    (tmp_path / "p2" / "verification.json").write_text(json.dumps({"axes": {"y0": {"change_percent": -36.0}}}))
    v1, v2 = plant_swapping._verdict(folder, "y0"), plant_swapping._verdict(tmp_path / "p2", "y0")
    assert v1 == {"verdict": "worse_on_plant", "worse_axes": {"y1": 12.5}, "fmu_change_percent": 1243.9,
                  "verdict_reason": "the filter slows the settling in the window"}
    assert v2["verdict"] == "n/a" and v2["fmu_change_percent"] == -36.0
    rows = []
    for name, v, eq30, td in (("p1", v1, -81.7, 1244.0), ("p2", v2, -35.8, -36.0)):
        row = {k: None for k in plant_swapping.COLUMNS}
        row.update(plant=name, axis="y0", status="ok", exit_code=4 if name == "p1" else 0, reason="",
                   p2p_change_eq30_percent=eq30, p2p_change_time_percent=td, gm_up_db_after=9.1,
                   gm_down_db_after=10.5 if name == "p1" else math.inf, pm_deg_after=33.0,
                   description=name, **v)
        rows.append(row)
    md = plant_swapping.markdown_table(rows).splitlines()
    assert md[0] == ("| plant | verdict | exit | scanned axis | change on the FMU [%] | eq. (30) [%] | time domain [%] "
                     "| GM up w/ F [dB] | GM down w/ F [dB] | PM w/ F [deg] |")
    assert md[2].startswith("| p1 | worse_on_plant | 4 | y0 | +1243.9 | -81.7 | +1244.0 |")
    assert md[3].startswith("| p2 | n/a | 0 | y0 | -36.0 | -35.8 | -36.0 | 9.1 | inf | 33 |")


# --- the peak and the window ------------------------------------------------------------------------
def test_auto_peak_is_the_disturbance_line_not_the_transient_or_the_lowest_bin():
    # a settling transient 25x the line at the window's start (its spectrum falls from the lowest
    # bins) and a 5 Hz line of 0.2 um: the line is found, as the largest local maximum 6 dB up
    from casapeak.spectrum import error_spectrum, peak_frequency_hz

    fs = 10_000.0
    t = np.arange(0.0, 1.0, 1 / fs)
    e = 5e-6 * np.exp(-t / 0.05) + 2e-7 * np.sin(2 * np.pi * 5.0 * t)
    sp = error_spectrum(t, e[None], axes=["x"])
    mag = np.abs(sp.value[0])
    assert np.argmax(mag[1:101]) + 1 == 1          # the largest bin in 1-100 Hz is the lowest one
    assert peak_frequency_hz(sp, "x", band=(1.0, 100.0)) == pytest.approx(5.0, abs=0.1)
    # a line of fewer than two periods in the window is no line: the message names the keys
    short = error_spectrum(t[:3000], (2e-7 * np.sin(2 * np.pi * 0.5 * t[:3000]))[None], axes=["x"])
    with pytest.raises(SpecificationError, match="design.peak_frequency_hz.*scan.constant_velocity_s"):
        peak_frequency_hz(short, "x", band=(0.1, 100.0))


def test_a_window_too_short_for_its_line_names_the_keys_to_change():
    # the numbers of a drivetrain run whose "auto" peak was the refined lowest bin
    from casapeak.evaluate import whole_periods_window

    with pytest.raises(SpecificationError, match=r"scan\.constant_velocity_s.*design\.peak_frequency_hz"):
        whole_periods_window((0.84, 1.59), 1.20009, 1e-4)
