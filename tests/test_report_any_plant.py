"""The study report on plants other than the shipped stage, from real (reduced) runs: a 2x2 FMU with
its own names and units (mm, tests/plant_factory.py) set up by ``casapeak init --fmu``, the
Co-Simulation-only two-mass FMU (fmus/twomass_fmi2_cs.fmu, plant FRD identified open loop) and the
measured-data study (studies/measured_data.toml, plant and error records "from data").

References: the units are the ones the FMUs' model descriptions declare (``unit="mm"`` in
tests/plant_factory.py, ``unit="m"`` in fmus/twomass_fmi2_cs.fmu); the sources are the files each
config names; the pre-condition and tuning numbers are those of the controllers stage's summary.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from casapeak.cli import main
from casapeak.config import REPO_ROOT
from casapeak.report.numbers import number
from casapeak.report.plant_facts import UNIT_DECLARED, UNIT_STAGE_NAME, UNIT_UNKNOWN, plant_facts
from casapeak.report.study_figures import bode_cell_in, figure_specs, axis_loops
from casapeak.report.run_files import read_run
from casapeak.report.study_report import PAPER_OWN_STAGE
from tests.plant_factory import PLANT_2X2

#: Words that belong to the shipped stage only (its names, its notes, the paper's Table 1 columns).
STAGE_WORDS = ("theta_z", "F_x", "stage6dof", "25 kg chuck", "paper without", "cogging&#x27;s 2nd harmonic", "6x6")


def _no_stage_words(html: str) -> None:
    for word in STAGE_WORDS:   # as whole words: F_x_load (the filter of axis x_load) is not F_x
        assert not re.search(rf"(?<!\w){re.escape(word)}(?!\w)", html), word


def _reduce(path: Path) -> None:
    # 0.9 s: after the two-mass loop's 0.3 s settling, the window holds three periods of the 5 Hz line
    text = path.read_text().replace("n = 1000", "n = 200").replace("constant_velocity_s = 1.5",
                                                                    "constant_velocity_s = 0.9")
    path.write_text(text)


def _text(folder: Path) -> str:
    """The report's HTML without its embedded images (base64 can hold any letters)."""
    html = (folder / "report.html").read_text(encoding="utf-8")
    return re.sub(r'src="data:[^"]*"', 'src=""', html)


def _table(html: str, caption_start: str) -> str:
    k = html.index(caption_start)
    return html[html.rindex("<table", 0, k):html.index("</table>", k)]


@pytest.fixture(scope="module")
def chain2_run(stranger_report):
    return stranger_report


@pytest.fixture(scope="module")
def twomass_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report_twomass")
    cfg = folder / "twomass.toml"
    cfg.write_text((REPO_ROOT / "studies" / "twomass_cs.toml").read_text()
                   .replace('"../fmus/', f'"{REPO_ROOT / "fmus"}/'))
    _reduce(cfg)
    # the open-loop identification of the plant FRD, reduced: two periods of its 4 s multisine (0.25 Hz
    # resolution) after 8 s of settling instead of four after 40 s (the report's words are the point here)
    text = cfg.read_text()
    assert "periods = 4\n" in text
    cfg.write_text(text.replace("periods = 4\n", "periods = 2\nopen_loop_settle_s = 8.0\n"))
    code = main(["design", str(cfg), "--out", str(folder / "R"), "--no-progress"])
    # no state space to predict the window with: judged on the FMU afterwards (exit 4 when not improved)
    verdict = json.loads((folder / "R" / "verdict.json").read_text())
    assert code == (0 if verdict["status"] == "improved" else 4)
    return folder / "R"


@pytest.fixture(scope="module")
def measured_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report_measured")
    cfg = folder / "measured.toml"
    cfg.write_text((REPO_ROOT / "studies" / "measured_data.toml").read_text()
                   .replace('"data/', f'"{REPO_ROOT / "studies" / "data"}/'))
    assert main(["design", str(cfg), "--out", str(folder / "R"), "--no-progress"]) == 0
    return folder / "R"


# --- the plant's facts, by hand -------------------------------------------------------------------
def test_units_come_from_the_fmu_then_the_stage_names_else_none():
    declared = plant_facts({"outputs": ["enc_a"], "inputs": ["drive_a"], "fmu": "/p/chain.fmu",
                            "units": {"outputs": {"enc_a": "mm"}, "inputs": {"drive_a": "N"}}})
    assert declared.unit("enc_a") == "mm" and declared.unit_origin["enc_a"] == UNIT_DECLARED
    assert declared.element_unit("enc_a", "drive_a") == "mm/N" and not declared.shipped_stage
    stage = ["x", "y", "theta_z", "z", "theta_x", "theta_y"]
    data = plant_facts({"outputs": stage, "inputs": ["F_x", "F_y", "T_z", "F_z", "T_x", "T_y"], "from_data": True,
                        "frd_file": "/d/stage_plant.csv", "fmu": "from data: stage_plant.csv"},
                       {"source": "from data: errs.npz", "from_data": True})
    assert data.unit("theta_z") == "rad" and data.unit_origin["x"] == UNIT_STAGE_NAME
    assert data.plant_file == "stage_plant.csv" and data.scan_file == "errs.npz" and data.loop_delay_s is None
    assert not data.shipped_stage                       # measured data are not the shipped stage FMU
    assert data.scan_source == "from data: the measured error records errs.npz"
    carried = plant_facts({"outputs": stage, "inputs": [], "from_data": True, "frd_file": "/d/stage_plant.csv"},
                          {"source": "from data: errs.npz", "from_data": True,
                           "carried_to_controllers": {"from": "controllers.coefficients", "to": "designed"}})
    assert "carried to the 'designed' controllers" in carried.scan_source
    assert "controllers.coefficients" in carried.scan_source
    # a stranger's 1x1 plant whose output happens to be called x: no unit rather than a guessed one
    stranger = plant_facts({"outputs": ["x"], "inputs": ["u"], "fmu": "/p/other.fmu", "units": {"outputs": {"x": None}}})
    assert stranger.unit("x") == "" and stranger.unit_origin["x"] == UNIT_UNKNOWN and stranger.size == "1x1"
    shipped = plant_facts({"outputs": stage, "inputs": [], "fmu": str(REPO_ROOT / "fmus" / "stage6dof.fmu")})
    assert shipped.shipped_stage


def test_bode_cells_grow_for_small_plants_and_keep_the_stage_size():
    assert bode_cell_in(6) == (1.5, 1.1)
    w1, h1 = bode_cell_in(1)
    assert w1 * 1 + 0.9 >= 6.0 and h1 >= 2.5          # one panel as wide as the 6x6 figure's column
    assert bode_cell_in(2)[0] * 2 == pytest.approx(5.4)


# --- a 2x2 FMU with its own names, in mm ------------------------------------------------------------
def test_2x2_report_has_the_plants_units_names_and_size(chain2_run):
    html = _text(chain2_run)
    plant = json.loads((chain2_run / "plant.json").read_text())
    assert plant["units"]["outputs"] == {"enc_alpha": "mm", "enc_beta": "mm"}   # recorded by the plant stage
    ev = json.loads((chain2_run / "evaluation.json").read_text())["steady_state"]
    table = _table(html, "Peak-to-peak error in the constant-velocity window")
    for a in PLANT_2X2.output_names:
        assert f">{a}<" in table
        assert number(ev["without"][a], "mm") in table and number(ev["with"][a], "mm") in table
    assert not re.search(r"\d (µ|n|p)?m<", table)          # no metre unit on a plant measured in mm
    assert "velocity: 0.2 mm/s" in html                     # the scan's speed in output units per s
    assert "enc_alpha: mm; enc_beta: mm (declared by the FMU)" in html
    assert "2x2 plant FRD linearised from the FMU chain2.fmu" in html and "in dB of mm/N" in html
    _no_stage_words(html)
    assert PAPER_OWN_STAGE.replace("'", "&#x27;") in html


def test_2x2_report_states_the_precondition_and_the_auto_tuning(chain2_run):
    html = _text(chain2_run)
    ctrl = json.loads((chain2_run / "controllers.json").read_text())
    assert ctrl["preset"] == "auto"
    box = html[html.index('<div class="summary">'):html.index("</div>", html.index('<div class="summary">'))]
    pre = ctrl["precondition"]["axes"]["enc_beta"]
    assert "pre-condition (unfiltered loops)</th><td>met: nominal closed loop stable" in box
    assert f"enc_beta: circle clearance {number(pre['circle_clearance'], digits=3)}" in box
    tune = ctrl["tuning"]["enc_alpha"]
    assert "controller tuning (preset auto)" in box
    assert f"enc_alpha: crossover {number(tune['crossover_hz'], 'Hz')}" in box
    # the rigid-body mass in the plant's own units: N s^2/mm, i.e. the chain's first mass (4 kg,
    # tests/plant_factory.py) over 1000 mm/m
    mass = tune["plant"]["fitted_mass"]
    assert f"fitted rigid-body mass 1/(|P| w^2) {number(mass, 'N s^2/mm', digits=4)}" in box
    assert mass * 1000 == pytest.approx(PLANT_2X2.masses_kg[0], rel=0.01)


def test_2x2_figures_are_sized_by_the_plant(chain2_run):
    run = read_run(chain2_run)
    specs = {s.name: s for s in figure_specs(run, axis_loops(run))}
    bode = specs["plant_bode"].draw()
    assert sorted(g for g in bode.data) == ["freq_hz", "magnitude_db", "phase_deg"]
    assert bode.data["magnitude_db"].shape[:2] == (2, 2)
    assert bode.size_in[0] == pytest.approx(2 * bode_cell_in(2)[0] + 0.9)
    assert "2x2" in specs["plant_bode"].caption and "6x6" not in specs["plant_bode"].caption
    # the error in the plant's unit: mm re-prefixed from the metre (4.467e-8 mm = 44.67 pm), never "pmm"
    et = specs["error_time_enc_alpha"].draw()
    ev = json.loads((chain2_run / "evaluation.json").read_text())["steady_state"]["without"]["enc_alpha"]
    assert et.data["unit"] == "pm" and et.data["scale"] == pytest.approx(1e9)
    e = et.data["without peak filter"] * et.data["scale"]
    assert float(e.max() - e.min()) == pytest.approx(ev * 1e9, rel=1e-9)


# --- the Co-Simulation-only FMU -----------------------------------------------------------------------
def test_cs_only_report_says_the_plant_frd_is_identified(twomass_run):
    html = _text(twomass_run)
    assert ("1x1 plant FRD identified open loop on the Co-Simulation-only FMU twomass_fmi2_cs.fmu" in html)
    assert "plant</th><td>1x1 (F -&gt; x_load): identified open loop on the Co-Simulation-only FMU" in html
    assert "x_load: m (declared by the FMU)" in html
    ev = json.loads((twomass_run / "evaluation.json").read_text())
    a = "x_load"
    assert number(ev["steady_state"]["without"][a], "m") in html and "µm" in html
    # no state space: the poles are not computed, which is no "UNSTABLE"
    assert ev["closed_loop_stable"] is None and "poles not computed" in html and "UNSTABLE" not in html
    ident = json.loads((twomass_run / "identification.json").read_text())
    assert f"against {ident['reference']}" in html
    # the verdict on the plant leads the report, in its colour, with its signed numbers
    verdict = json.loads((twomass_run / "verdict.json").read_text())
    box = "verdict good" if verdict["status"] == "improved" else "verdict bad"
    assert box in html and f"VERDICT {verdict['status'].upper()}" in html
    assert html.index(box) < html.index("Summary")
    _no_stage_words(html)


# --- from measured data -----------------------------------------------------------------------------
def test_measured_report_marks_plant_scan_and_verification_from_data(measured_run):
    html = _text(measured_run)
    cfg = tomllib.loads((REPO_ROOT / "studies" / "measured_data.toml").read_text())
    frd, errs = Path(cfg["plant"]["frd"]).name, Path(cfg["scan"]["error_records"]).name
    assert f"from data: the measured FRD {frd}" in html and f"from data: the measured error records {errs}" in html
    assert f"Measured 6x6 plant FRD, from data ({frd}" in html
    ver = json.loads((measured_run / "verification.json").read_text())
    assert ver["source"] == "from data"
    table = _table(html, "Peak-to-peak error in the constant-velocity window")
    assert "verification: from data" in table and table.count("from data (no plant to run)") == 6
    assert "measured on the FMU" not in html
    # the stage's names give the units (the data carry none), and it is not the shipped stage FMU
    assert "(the shipped stage&#x27;s axis names)" in html and "µrad" in table
    assert "paper without" not in html and "the FRD as measured, any loop delay included" in html
