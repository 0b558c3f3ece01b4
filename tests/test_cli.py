"""The command line end to end on the shipped stage FMU: info, frd, init/check, design, report."""

import json
import re

import numpy as np
import pytest

from casapeak.cli import main
from casapeak.config import SHIPPED_STAGE_FMU, default_config, dumps
from casapeak.frd import FRD

TWOMASS = SHIPPED_STAGE_FMU.with_name("twomass_fmi2.fmu")


def test_info_lists_version_kind_capabilities_and_variables(capsys):
    assert main(["info", str(SHIPPED_STAGE_FMU), "--trusted"]) == 0
    out = capsys.readouterr().out
    assert "3.0" in out and "ModelExchange" in out
    for name in ("F_x", "T_y", "theta_y", "mass_kg", "cogging_pitch_m"):
        assert name in out


def test_info_on_fmi2_in_a_worker(capsys):
    assert main(["info", str(TWOMASS)]) == 0
    out = capsys.readouterr().out
    assert "2.0" in out and "CoSimulation" in out and "x_load" in out


def test_frd_writes_the_6x6_linearised_response(tmp_path, capsys):
    # Known answer: the rigid-body diagonal is 1/(m w^2) in the control band (fmus/stage_model.py,
    # |P_xx| m w^2 within 1.5 % over 10-200 Hz for m = 25 kg).
    out = tmp_path / "P.npz"
    # the six commands named: by default frd takes all of the FMU's continuous inputs (also the
    # floor accelerations and disturbance forces)
    assert main(["frd", str(SHIPPED_STAGE_FMU), "--trusted", "--out", str(out), "--n", "200",
                 "--param", "mass_kg=30", "--inputs", "F_x", "F_y", "T_z", "F_z", "T_x", "T_y"]) == 0
    frd = FRD.load(out)
    assert frd.shape == (6, 6) and frd.inputs[0] == "F_x" and frd.outputs[-1] == "theta_y"
    band = (frd.freq_hz > 10) & (frd.freq_hz < 200)
    ratio = np.abs(frd["x", "F_x"][band]) * 30.0 * frd.omega[band] ** 2
    assert np.allclose(ratio, 1.0, atol=0.015)
    assert "relative difference" in capsys.readouterr().out  # DD against FD cross-check reported


def test_frd_with_a_wrong_variable_name_exits_3_and_suggests(tmp_path, capsys):
    code = main(["frd", str(SHIPPED_STAGE_FMU), "--trusted", "--out", str(tmp_path / "p.npz"),
                 "--inputs", "F_xx"])
    assert code == 3
    err = capsys.readouterr().err
    assert "F_xx" in err and "F_x" in err
    assert not (tmp_path / "p.npz").exists()


def test_init_then_check_round_trip(tmp_path, capsys):
    path = tmp_path / "study.toml"
    assert main(["init", str(path)]) == 0
    assert main(["check", str(path)]) == 0
    assert main(["init", str(path)]) == 2  # refuses to replace without --force
    assert "exists" in capsys.readouterr().err


def small_config(tmp_path, **design):
    c = default_config()
    c["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    c["grid"]["n"] = 200
    c["scan"]["constant_velocity_s"] = 0.9
    c["identification"]["periods"] = 2
    c["output"]["folder"] = str(tmp_path / "run")
    c["output"]["report"] = "both"
    c["design"].update(design)
    path = tmp_path / "study.toml"
    path.write_text(dumps(c))
    return path


@pytest.mark.slow
def test_design_and_report_end_to_end(tmp_path, capsys):
    config = small_config(tmp_path)
    assert main(["design", str(config), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"x ipopt\s+alpha=", out) and re.search(r"x cccp\s+alpha=", out)
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    design = json.loads((run / "design.json").read_text())["axes"]["x"]
    html = (run / "report.html").read_text()
    md = (run / "report.md").read_text()
    for solver in ("nlp", "cccp"):
        alpha = design[solver]["alpha"]
        assert f"{alpha:.6g}" in html and f"{alpha:.6g}" in md
    figures = sorted((run / "figures").glob("*.png"))
    names = {p.stem for p in figures}
    assert {"nyquist_x", "sensitivity_x", "error_time_x", "error_psd_x", "plant_bode"} <= names
    assert all(p.stat().st_size > 10_000 for p in figures)
    # the report can be re-made from the folder alone
    (run / "report.html").unlink()
    assert main(["report", str(run)]) == 0
    assert (run / "report.html").stat().st_size > 100_000
    # re-running the same config resumes: every stage is kept
    assert main(["design", str(config), "--no-progress"]) == 0
    from casapeak.pipeline import STAGES

    assert capsys.readouterr().out.count("done earlier, kept") == len(STAGES)
