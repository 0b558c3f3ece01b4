"""Any plant, any names: the disturbance, the plant recipe, ``casapeak init --fmu`` and a full run on
FMUs built here with their own names, declaration order and units (``tests/plant_factory.py``)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from casapeak.cli import main
from casapeak.config import default_config, validate
from casapeak.exceptions import ConfigError, SpecificationError
from casapeak.scan.disturbance import Disturbance, Line, PositionLine, linear_error_record, parse_disturbance
from tests.plant_factory import (
    PLANT_2X2,
    PLANT_3X3,
    build_mass_chain,
    build_mass_chain_fmi2,
    chain_matrices,
    declared,
)


@pytest.fixture(scope="module")
def chains(tmp_path_factory):
    folder = tmp_path_factory.mktemp("chains")
    # a 2x2 FMI 3.0 plant exported by CasADi and a 3x3 FMI 2.0 plant written in C
    return {"chain2": build_mass_chain(folder, "chain2", PLANT_2X2),
            "chain3": build_mass_chain_fmi2(folder, "chain3", PLANT_3X3)}


# --- the disturbance --------------------------------------------------------------------------
def test_output_line_through_the_loop_has_the_hand_derived_sensitivity():
    # P = 1/(m s^2), C = kp + kd s (a PD on a double integrator): S = m s^2 / (m s^2 + kd s + kp)
    m, kp, kd, f, a = 2.0, 4.0e4, 300.0, 7.0, 1e-6
    fs = 2000.0
    t = np.arange(int(2.0 * fs)) / fs
    P_at = lambda w: (1.0 / (m * (1j * w) ** 2))[None, None, :]  # noqa: E731
    C_at = lambda w: (kp + kd * 1j * w)[None, None, :]  # noqa: E731
    d = Disturbance(lines=(Line("output:y", f, a),))
    e = linear_error_record(d, P_at, C_at, ["u"], ["y"], t, None, None, np.random.default_rng(0))
    s = 2j * np.pi * f
    S = m * s ** 2 / (m * s ** 2 + kd * s + kp)
    amplitude = 2 * abs(np.fft.rfft(e[0])[int(f * t.size / fs)]) / t.size  # 14 whole periods: exact bin
    assert amplitude == pytest.approx(abs(S) * a, rel=1e-9)


def test_input_line_reaches_the_error_through_s_p():
    # e = -S P d_u for a force line on the double integrator with the same PD
    m, kp, kd, f, a = 2.0, 4.0e4, 300.0, 5.0, 0.3
    fs = 1000.0
    t = np.arange(int(2.0 * fs)) / fs
    P_at = lambda w: (1.0 / (m * (1j * w) ** 2))[None, None, :]  # noqa: E731
    C_at = lambda w: (kp + kd * 1j * w)[None, None, :]  # noqa: E731
    d = Disturbance(lines=(Line("input:u", f, a),))
    e = linear_error_record(d, P_at, C_at, ["u"], ["y"], t, None, None, np.random.default_rng(0))
    s = 2j * np.pi * f
    SP = 1.0 / (m * s ** 2 + kd * s + kp)
    amplitude = 2 * abs(np.fft.rfft(e[0])[int(f * t.size / fs)]) / t.size
    assert amplitude == pytest.approx(abs(SP) * a, rel=1e-9)


def test_position_line_has_frequency_velocity_over_pitch_and_harmonics_fall_as_one_over_k():
    fs, v, pitch = 1000.0, 0.2, 0.04          # 5 Hz fundamental, 10 Hz second harmonic
    t = np.arange(int(2.0 * fs)) / fs
    d = Disturbance(position_lines=(PositionLine("input:F", pitch, 2.0, harmonics=2),))
    sig = d.signals(t, -0.1 + v * t, np.random.default_rng(1))[("input", "F")]
    spec = 2 * np.abs(np.fft.rfft(sig)) / t.size
    freqs = np.fft.rfftfreq(t.size, 1 / fs)
    assert spec[freqs == 5.0][0] == pytest.approx(2.0, rel=1e-9)
    assert spec[freqs == 10.0][0] == pytest.approx(1.0, rel=1e-9)
    assert d.expected_frequencies_hz(v) == [5.0, 10.0]


def test_disturbance_table_problems_are_all_reported_with_their_location():
    table = {"lines": [{"at": "plant:x", "freq_hz": 5.0, "amplitude": 1.0}, {"at": "output:x", "freq_hz": -1}],
             "position_lines": [{"at": "input:F", "pitch_m": 0.0, "amplitude": 1.0, "harmonics": 0}],
             "noise": ["loud"]}
    with pytest.raises(SpecificationError) as err:
        parse_disturbance(table)
    text = str(err.value)
    for where in ("disturbance.lines[0].at", "disturbance.lines[1].freq_hz", "disturbance.lines[1].amplitude",
                  "disturbance.position_lines[0].pitch_m", "disturbance.position_lines[0].harmonics",
                  "disturbance.noise[0]"):
        assert where in text


# --- the configuration ------------------------------------------------------------------------
def test_scan_axis_stroke_and_disturbance_outputs_are_checked_against_the_plant_outputs():
    cfg = default_config()
    cfg["scan"].update(axis="q", stroke={"qq": 1.0}, start_m="left")
    cfg["disturbance"]["lines"] = [{"at": "output:nope", "freq_hz": 5.0, "amplitude": 1e-6}]
    cfg["controllers"]["target_crossover_hz"] = -3.0
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    text = "\n".join(err.value.problems)
    for where in ("scan.axis", "scan.stroke['qq']", "scan.start_m", "disturbance.lines[0].at",
                  "controllers.target_crossover_hz"):
        assert where in text
    assert len(err.value.problems) == 5


# --- casapeak init --fmu ------------------------------------------------------------------------
def test_init_pairs_each_mass_with_its_own_force_with_absolute_paths(chains, tmp_path, monkeypatch):
    # Known answer: chain_matrices; each output responds most to the force on its own mass (the
    # couplings are soft), whatever order the inputs and outputs are declared in
    monkeypatch.chdir(tmp_path)
    assert main(["init", "my.toml", "--fmu", str(chains["chain3"])]) == 0
    cfg = tomllib.loads((tmp_path / "my.toml").read_text())
    outputs = declared(PLANT_3X3, "outputs")
    assert cfg["plant"]["outputs"] == outputs
    assert cfg["plant"]["inputs"] == [PLANT_3X3.input_names[PLANT_3X3.output_names.index(o)] for o in outputs]
    assert cfg["plant"]["inputs"] != declared(PLANT_3X3, "inputs")
    assert cfg["scan"]["axis"] == declared(PLANT_3X3, "outputs")[0] == cfg["design"]["axes"][0]
    assert Path(cfg["plant"]["fmu"]).is_absolute() and Path(cfg["output"]["folder"]).is_absolute()
    assert cfg["controllers"]["preset"] == "auto" and cfg["design"]["frd_source"] == "linearised"
    assert cfg["scan"]["pitch_parameter"] == ""          # the chain has no cogging parameter
    assert cfg["disturbance"]["lines"][0]["at"] == f"output:{cfg['scan']['axis']}"


def test_init_without_fmu_still_writes_the_paper_study_runnable_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["init", "paper.toml"]) == 0
    cfg = tomllib.loads((tmp_path / "paper.toml").read_text())
    assert Path(cfg["plant"]["fmu"]).is_file() and cfg["output"]["folder"] != "results/paper"
    assert cfg["plant"]["outputs"] == ["x", "y", "theta_z", "z", "theta_x", "theta_y"]


@pytest.mark.parametrize("args, expected", [
    (["--pair", "k_c:enc_alpha"], "not a real input"),
    (["--pair", "drive_alpha:q0"], "not a real output"),
    (["--pair", "drive_alpha:enc_alpha", "--scan", "enc_beta"], "the scanned output must be one of the paired"),
])
def test_init_bad_pairs_exit_2_and_write_nothing(chains, tmp_path, capsys, args, expected):
    target = tmp_path / "bad.toml"
    assert main(["init", str(target), "--fmu", str(chains["chain2"]), *args]) == 2
    assert expected in capsys.readouterr().err
    assert not target.exists()


# --- the known answer of the test plants ---------------------------------------------------------
@pytest.mark.parametrize("name, plant, method", [("chain2", PLANT_2X2, "directional"),
                                                 ("chain3", PLANT_3X3, "finite-difference")])
def test_chain_fmus_linearise_to_the_hand_derived_matrices(chains, name, plant, method):
    from casapeak.fmu import load_fmu

    A, B, C, D = chain_matrices(plant)
    with load_fmu(chains[name], isolated=False) as model:
        assert model.fmi_version == ("3.0" if name == "chain2" else "2.0")
        lin = model.linearise(inputs=list(plant.input_names), outputs=list(plant.output_names), method=method)
    order = [lin.states.index(f"{s}{i}") for i in range(plant.n) for s in ("q", "w")]
    np.testing.assert_allclose(lin.A[np.ix_(order, order)], A, atol=1e-6)
    np.testing.assert_allclose(lin.B[order], B, atol=1e-9)
    np.testing.assert_allclose(lin.C[:, order], C, rtol=1e-9, atol=1e-9)


# --- a whole study from an empty folder ----------------------------------------------------------
def _reduce(path: Path, **scan):
    text = path.read_text().replace("n = 1000", "n = 200").replace("constant_velocity_s = 1.5",
                                                                    "constant_velocity_s = 0.6")
    for k, v in scan.items():
        text = text.replace(f"{k} = true", f"{k} = {v}")
    path.write_text(text)


@pytest.mark.parametrize("enabled", ["true", "false"])
def test_init_then_design_runs_to_the_report_on_a_strangers_plant(chains, tmp_path, monkeypatch, enabled):
    from casapeak.design.export import recheck
    from casapeak.results import read_manifest

    monkeypatch.chdir(tmp_path)
    pairs = sum((["--pair", p] for p in PLANT_3X3.pairs()), [])
    assert main(["init", "my.toml", "--fmu", str(chains["chain3"]), *pairs, "--scan", "pos_mid_mm"]) == 0
    _reduce(tmp_path / "my.toml", enabled=enabled)
    assert main(["design", "my.toml", "--out", "R", "--no-progress"]) == 0
    run = tmp_path / "R"
    assert read_manifest(run)["status"] == "complete"
    scan = json.loads((run / "scan.json").read_text())
    assert scan["setpoint"]["axis"] == "pos_mid_mm" and scan["cogging_frequency_hz"] is None
    assert scan["source"] == ("simulated" if enabled == "true" else "linear loop (scan.enabled = false)")
    ctrl = json.loads((run / "controllers.json").read_text())
    assert list(ctrl["margins"]) == list(PLANT_3X3.output_names) and ctrl["precondition"]["passed"]
    spectrum = json.loads((run / "spectrum.json").read_text())
    assert spectrum["peak_frequency_hz"]["pos_mid_mm"] == pytest.approx(5.0, abs=1.0)   # the default line
    checked = recheck(run / "design_export")
    assert checked["pos_mid_mm"]["feasible"]
    assert "complete" in (run / "report.html").read_text()


# --- Co-Simulation only ------------------------------------------------------------------------
def test_open_loop_identification_of_the_cs_only_fmu_matches_the_hand_derived_model():
    # Known answer: fmus/twomass.py's hand-derived matrices (the C model of twomass_fmi2_cs.fmu),
    # sampled with the same zero-order hold and one-sample delay (casapeak.scan.sampled_plant_frd).
    from casapeak.config import REPO_ROOT
    from casapeak.scan import sampled_plant_frd
    from casapeak.scan.open_loop import identify_open_loop
    from fmus import twomass

    res = identify_open_loop(REPO_ROOT / "fmus" / "twomass_fmi2_cs.fmu", ["F"], ["x_load"], band_hz=(1.0, 300.0),
                             periods=2, rms=20.0, seed=3)
    lm = twomass.linear_model()
    ref = sampled_plant_frd(lm["A"], lm["B"][:, :1], lm["C"][1:2], lm["D"][1:2, :1], res.frd.omega, 10_000.0, 1)
    rel = np.abs(res.frd.response[0, 0] / ref.response[0, 0] - 1)
    assert res.metadata["interface"] == "CoSimulation"
    assert np.median(rel) < 0.01 and rel.max() < 0.05
    # the free mass's drift is removed exactly: the lowest bin (1 Hz, 1/(m w^2) = 5.07 mm/N) is right
    assert rel[0] < 1e-3


def test_plant_swapping_study_on_the_strangers_plants(chains, tmp_path):
    from studies import plant_swapping

    cases = [plant_swapping.PlantCase(name, str(chains[name]), tuple(plant.input_names), tuple(plant.output_names),
                                      recipe="auto", design_axis=plant.output_names[-1], description=name)
             for name, plant in (("chain2", PLANT_2X2), ("chain3", PLANT_3X3))]
    res = plant_swapping.run(tmp_path, plants=cases, reduced=True, log=lambda s: None)
    rows = {r["plant"]: r for r in res["rows"]}
    assert [r["status"] for r in res["rows"]] == ["ok", "ok"], res["failures"]
    assert rows["chain3"]["axis"] == "pos_right_mm" and rows["chain3"]["tuning"] == "auto"
    for r in rows.values():
        assert r["circle_margin"] >= -1e-9 and r["sensitivity_margin"] >= -1e-9 and r["gershgorin_margin"] >= -1e-9
        assert r["binding"] in ("circle", "gershgorin", "sensitivity")
        # the commands themselves ran: 'casapeak init --fmu' (exit 0) and 'casapeak design' (0, or 4 with a
        # verdict that is not "improved"); the scanned axis's change measured on the FMU is in the row
        assert r["exit_code_init"] == 0 and r["exit_code"] in (0, 4) and r["fmu_change_percent"] is not None
        assert (r["exit_code"] == 4) == (r["verdict"] not in ("improved", "n/a"))
        assert (tmp_path / f"{r['plant']}.toml").read_text().startswith("# casapeak design study for")


# --- from measured data ------------------------------------------------------------------------
def test_measured_data_route_fed_the_fmu_routes_own_frd_and_errors_gives_its_alpha(stranger_study, tmp_path,
                                                                                   monkeypatch):
    # The FMU route on a stranger's plant (tests/conftest.py: the 2x2 chain set up by 'casapeak init
    # --fmu' and designed at 200 grid points, 0.6 s), its FRD and error records exported as files
    # (studies/export_measured.py), and the route from data: the same alpha (within 1 %).
    from casapeak.config import load_config
    from casapeak.pipeline import run_study
    from studies import export_measured

    monkeypatch.chdir(tmp_path)
    fmu_run = stranger_study   # only read here
    export_measured.run(fmu_run, out_dir=tmp_path / "data", config_path=tmp_path / "data.toml",
                        log=lambda s: None)
    # the records were measured with these controllers in closed loop, so that loop is stable (the
    # 200-point test grid does not resolve the chain's sub-1 Hz modes for a count on the FRD)
    config = load_config(tmp_path / "data.toml").with_values({
        "output": {"folder": str(tmp_path / "R_data"), "progress": False}, "controllers.closed_loop_stable": True})
    res = run_study(config, report=False, log=lambda s: None)
    axis = PLANT_2X2.output_names[0]
    # The data route has no state space to predict the scan window with, so it answers for the
    # steady-state problem alone: the FMU route's steady-state optimum (before its window judged it).
    fmu_axis = json.loads((fmu_run / "design.json").read_text())["axes"][axis]
    fmu_alpha = fmu_axis["window"]["steady_state_choice"]["alpha"]
    data_axis = res.summaries["design"]["axes"][axis]
    assert data_axis["chosen"]["alpha"] == pytest.approx(fmu_alpha, rel=0.01)
    assert data_axis["window"]["judged"] is False and "state-space" in data_axis["window"]["reason"]
    plant = res.summaries["plant"]
    assert plant["from_data"] and plant["fmi_version"] == "from data" and res.summaries["scan"]["from_data"]
    assert res.summaries["evaluation"]["time_domain"] is None        # no state space from data


def test_measured_config_problems_are_listed_together(tmp_path):
    cfg = default_config()
    cfg["plant"]["source"] = "measured"
    cfg["design"]["frd_source"] = "linearised"
    cfg["controllers"]["preset"] = "coefficients"
    with pytest.raises(ConfigError) as err:
        validate(cfg)
    text = "\n".join(err.value.problems)
    for where in ("plant.frd", "scan.source", "identification.enabled", "design.frd_source",
                  "controllers.coefficients"):
        assert where in text


def test_check_lists_every_name_the_fmu_does_not_have(chains, tmp_path, capsys):
    cfg = default_config()
    cfg["plant"].update(fmu=str(chains["chain2"]), inputs=["drive_alpha", "k_c"], outputs=["enc_alpha", "x"],
                        parameters={"mass": 1.0})
    cfg["scan"]["axis"] = "enc_alpha"
    cfg["design"]["axes"] = ["enc_alpha"]
    cfg["disturbance"]["lines"] = [{"at": "input:F_q", "freq_hz": 5.0, "amplitude": 1.0}]
    cfg["controllers"]["preset"] = "auto"  # controllers sized by the plant: only the names are wrong
    from casapeak.config import dumps

    (tmp_path / "c.toml").write_text(dumps(cfg))
    assert main(["check", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err
    for where in ("plant.inputs[1]", "plant.outputs[1]", "plant.parameters['mass']", "disturbance.lines[0].at"):
        assert where in err
    assert "plant.inputs[0]" not in err and "4 problem(s)" in err


def test_init_refuses_an_fmu_with_nothing_to_pair():
    from types import SimpleNamespace

    from casapeak.fmu.description import VariableInfo
    from casapeak.fmu_config import pair_names

    only_outputs = SimpleNamespace(variables=[VariableInfo("y", "output", "continuous", "m", None, None, None, 1),
                                              VariableInfo("k", "parameter", "fixed", None, 1.0, None, None, 2)])
    with pytest.raises(ConfigError, match="nothing to pair"):
        pair_names(only_outputs)


@pytest.mark.parametrize("fmu, error", [("twomass_fmi2.fmu", "InstabilityError"),
                                        ("twomass_fmi2_cs.fmu", "PreconditionError")])
def test_unstable_loop_is_found_with_and_without_a_state_space(tmp_path, capsys, fmu, error):
    # Known answer: the ME twin's state-space closed loop (casapeak.loop.closed_loop) is unstable
    # with a 60 Hz rigid-body crossover on the non-collocated load position; the Co-Simulation-only
    # FMU has no state space, and the Nyquist count on its open-loop bins must find the same.
    from casapeak.config import REPO_ROOT

    cfg_path = tmp_path / "c.toml"
    assert main(["init", str(cfg_path), "--fmu", str(REPO_ROOT / "fmus" / fmu), "--pair", "F:x_load"]) == 0
    text = cfg_path.read_text().replace('preset = "auto"', 'preset = "rigid-body"')
    if fmu == "twomass_fmi2_cs.fmu":
        # the plant FRD's open-loop multisine, reduced: two periods after 8 s of settling (not four after 40 s)
        assert "periods = 4\n" in text and "open_loop_settle_s = 40.0\n" in text
        text = text.replace("periods = 4\n", "periods = 2\n").replace("open_loop_settle_s = 40.0\n",
                                                                        "open_loop_settle_s = 8.0\n")
    cfg_path.write_text(text.replace('target_crossover_hz = "auto"', "target_crossover_hz = 60.0"))
    capsys.readouterr()
    assert main(["design", str(cfg_path), "--out", str(tmp_path / "R"), "--no-progress"]) == 4
    err = capsys.readouterr().err
    assert f"error ({error})" in err and "unstable" in err
    assert not (tmp_path / "R" / "design.json").exists()


@pytest.mark.parametrize("name", ["paper.toml", "twomass_cs.toml", "measured_data.toml"])
def test_shipped_study_configs_check(name, capsys):
    from casapeak.config import REPO_ROOT

    assert main(["check", str(REPO_ROOT / "studies" / name)]) == 0, capsys.readouterr().err


def test_disturbance_lines_in_the_simulated_scan_match_the_linear_loop(chains, tmp_path):
    # The chain is linear, so the simulated scan (run_scan, the disturbance added in the sampled
    # loop) and scan.enabled = false (e = -S (d_y + P d_u) on the linearised loop) must give the same
    # lines in the error spectrum: a force line on the scanned axis's input and a line at another
    # output, on exact bins of the 1.35 s window (10 and 15 bins), where the scan's own error is small.
    from casapeak.config import load_config
    from casapeak.pipeline import run_study

    cfg_path = tmp_path / "my.toml"
    pairs = sum((["--pair", p] for p in PLANT_3X3.pairs()), [])
    assert main(["init", str(cfg_path), "--fmu", str(chains["chain3"]), *pairs, "--scan", "pos_mid_mm"]) == 0
    f_in, f_out = 10 / 1.35, 15 / 1.35
    cfg = load_config(cfg_path).with_values({
        "grid.n": 200, "disturbance.lines": [{"at": "input:u_mid", "freq_hz": f_in, "amplitude": 0.5},
                                             {"at": "output:pos_left_mm", "freq_hz": f_out, "amplitude": 1e-3}]})
    spectra = {}
    for enabled in (True, False):
        c = cfg.with_values({"scan.enabled": enabled,
                             "output": {"folder": str(tmp_path / f"R_{enabled}"), "progress": False}})
        run_study(c, report=False, stages=("plant", "controllers", "scan", "identification", "spectrum"),
                  log=lambda s: None)
        z = np.load(tmp_path / f"R_{enabled}" / "spectrum.npz")
        spectra[enabled] = (z["e_freq_hz"], np.abs(z["e_re"] + 1j * z["e_im"]))
    for f0, row in ((f_in, PLANT_3X3.output_names.index("pos_mid_mm")), (f_out, 0)):
        values = []
        for enabled in (True, False):
            f, a = spectra[enabled]
            k = int(np.argmin(np.abs(f - f0)))
            assert abs(f[k] - f0) < 0.01 * (f[1] - f[0])   # the line sits on a bin of both windows
            values.append(a[row, k])
        assert values[0] == pytest.approx(values[1], rel=0.03), (f0, values)


def test_settle_time_follows_the_scanned_axis_crossover_and_keeps_the_papers_on_the_stage():
    from casapeak.plant_recipe import ScanSetup

    # the stage's x loop crosses over at 55 Hz: 40 / (2 pi 55) = 0.116 s < 0.15 s, the paper's value stays
    assert ScanSetup.settle_for(54.98) == 0.15
    # a 9.2 Hz loop (the two-mass plant): five time constants of its integral corner, 0.692 s
    assert ScanSetup.settle_for(9.2) == pytest.approx(40 / (2 * np.pi * 9.2), rel=1e-12)
    assert ScanSetup.settle_for(float("nan")) == 0.15
