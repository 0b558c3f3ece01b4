"""The study scripts at reduced size (CONTRIBUTING.md, conventions: studies are code).

studies.plant_swapping (study 2) and studies.nlp_vs_cccp (study 3) each run once into a
temporary folder (module-scoped fixtures, about 7 s each here); the tests check what they
return and write against answers that do not come from the code under test.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from studies import nlp_vs_cccp, plant_swapping

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == PNG_SIGNATURE


def _finite(*values) -> bool:
    return all(v is not None and math.isfinite(v) for v in values)


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    out = tmp_path_factory.mktemp("plant_swapping")
    return out, plant_swapping.run(out, reduced=True, log=lambda s: None)


@pytest.fixture(scope="module")
def solvers(tmp_path_factory):
    out = tmp_path_factory.mktemp("nlp_vs_cccp")
    return out, nlp_vs_cccp.run(out, reduced=True, log=lambda s: None)


# --- study 2: plant swapping ----------------------------------------------------------------------
def test_plant_swapping_table_has_every_plant(plants):
    _, res = plants
    names = [r["plant"] for r in res["rows"]]
    assert names == [c.name for c in plant_swapping.default_plants(reduced=True)]
    assert set(names) == {"stage_nominal", "stage_mass35", "stage_auto", "twomass_fmi2_auto", "twomass_fmi2_cs_auto",
                          "twomass_fmi2_stage_recipe", "twomass_fmi2_siso"}


def test_plant_swapping_numbers_finite_and_constraints_met(plants):
    _, res = plants
    ok = [r for r in res["rows"] if r["status"] == "ok"]
    assert len(ok) == 6
    for r in ok:
        assert _finite(r["alpha"], r["rho"], r["eta"], r["f0_hz"], r["circle_margin"], r["sensitivity_margin"],
                       r["p2p_without_m"], r["p2p_change_eq30_percent"]), r
        # bounds (23) of the paper: 0 <= eta <= eta_max = 1e-9 < rho_min = 1e-6 <= rho <= 1
        assert 1e-6 <= r["rho"] <= 1.0 and 0.0 <= r["eta"] <= 1e-9
        # the exact constraints (20), (22) hold at the chosen design (margin 1 - W|U|/|V| >= 0)
        assert r["circle_margin"] >= -1e-9 and r["sensitivity_margin"] >= -1e-9
        if r["recipe"] == "auto" and r["plant"] != "stage_auto":
            continue   # the default disturbance line of 'casapeak init --fmu' need not dominate the error
        assert r["stable_with_filter"] is True
        # a peak filter at the error-spectrum maximum lowers the peak-to-peak error (paper Table 1)
        assert r["p2p_change_eq30_percent"] < -10.0 and r["p2p_change_time_percent"] < -10.0


def test_plant_swapping_mass_scaling(plants):
    # Known answer (scaling argument): the controllers are re-tuned with kp proportional to the
    # mass, so L = P C and S do not change with the mass; the cogging force F gives e = S P F
    # proportional to 1/m, so |d| = |S^-1 e| ~ 1/m, alpha* = min 1/(|d| |S_F|) ~ m and the
    # relative p2p change is the same. 35 kg against 25 kg: alpha ratio 1.4, p2p ratio 25/35.
    _, res = plants
    rows = {r["plant"]: r for r in res["rows"]}
    nom, heavy = rows["stage_nominal"], rows["stage_mass35"]
    assert heavy["alpha"] / nom["alpha"] == pytest.approx(35 / 25, rel=0.03)
    assert heavy["p2p_without_m"] / nom["p2p_without_m"] == pytest.approx(25 / 35, rel=0.03)
    assert heavy["p2p_change_eq30_percent"] == pytest.approx(nom["p2p_change_eq30_percent"], abs=1.0)
    # re-tuned: the crossover stays at the 55 Hz target of casapeak.controllers.defaults
    assert heavy["crossover_hz"] == pytest.approx(55.0, abs=1.0)
    assert nom["solvers_agree"] is True and heavy["solvers_agree"] is True


def test_plant_swapping_reports_the_failure_with_its_reason(plants):
    # Known answer: the stage-default preset is for the six axes of casapeak.config.STAGE_AXES and
    # fmus/twomass.py's plant driven by F and measured at x_load has one output, x_load.
    _, res = plants
    failures = {r["plant"]: r for r in res["failures"]}
    assert list(failures) == ["twomass_fmi2_stage_recipe"]
    f = failures["twomass_fmi2_stage_recipe"]
    assert f["status"] == "failed" and f["failed_stage"] == "controllers"
    assert "ConfigError" in f["reason"] and "'stage-default'" in f["reason"] and "['x_load']" in f["reason"]
    assert f["alpha"] is None


def test_plant_swapping_siso_recipe_on_the_fmi2_plant(plants):
    out, res = plants
    r = {x["plant"]: x for x in res["rows"]}["twomass_fmi2_siso"]
    assert r["status"] == "ok" and r["fmi_version"] == "2.0" and r["axis"] == "x_load"
    # Known answer: the configured disturbance's strongest line is at 4 Hz; the spectrum stage
    # finds it to within one FFT bin of the 0.6 s window (1/0.6 Hz).
    assert abs(r["f0_hz"] - 4.0) < 1 / 0.6
    # one axis: no off-diagonal plant terms, so no Gershgorin rows (eq. 21 is void)
    assert r["gershgorin_margin"] is None
    scan = json.loads((out / "twomass_fmi2_siso" / "scan.json").read_text())
    assert [(x["freq_hz"], x["amplitude"]) for x in scan["disturbance"]["lines"]] == [(4.0, 1e-6), (20.0, 1e-7)]
    assert scan["source"] == "linear loop (scan.enabled = false)"


def test_plant_swapping_cs_only_fmu_matches_its_model_exchange_twin(plants):
    # Known answer: twomass_fmi2_cs.fmu is the same binary as twomass_fmi2.fmu without its Model
    # Exchange interface (fmus/README.md); its FRD identified open loop and then in closed loop
    # must give the design of the linearised twin within the identification's error.
    _, res = plants
    r = {x["plant"]: x for x in res["rows"]}
    cs, me = r["twomass_fmi2_cs_auto"], r["twomass_fmi2_auto"]
    assert cs["status"] == "ok" and cs["frd_source"] == "identified" and me["frd_source"] == "linearised"
    assert cs["crossover_hz"] == pytest.approx(me["crossover_hz"], rel=0.02)
    assert cs["alpha"] == pytest.approx(me["alpha"], rel=0.05)
    assert cs["p2p_change_time_percent"] is None          # no state space: eq. (30) from the FRD only


def test_plant_swapping_files(plants):
    out, res = plants
    assert _is_png(res["figures"]["sensitivity_overlay"])
    with open(res["files"]["csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["plant"] for r in rows] == [r["plant"] for r in res["rows"]]
    assert float(rows[0]["alpha"]) == pytest.approx(res["rows"][0]["alpha"], rel=1e-12)
    md = res["files"]["markdown"].read_text()
    assert "twomass_fmi2_stage_recipe" in md and "fails on" in md and "stage_mass35" in md
    assert len(json.loads(res["files"]["json"].read_text())) == len(res["rows"])
    # every plant keeps its results folder with the stage summaries of the pipeline
    assert (out / "stage_nominal" / "design.json").is_file()
    assert (out / "twomass_fmi2_stage_recipe" / "plant.json").is_file()


def test_plant_case_rejects_bad_specification():
    from casapeak.exceptions import SpecificationError

    with pytest.raises(SpecificationError, match="siso_mass_kg"):
        plant_swapping.PlantCase("bad", "x.fmu", ("F",), ("y",), recipe="siso", design_axis="y",
                                 disturbance_lines=((4.0, 1e-6),)).check()
    with pytest.raises(SpecificationError, match="design_axis"):
        plant_swapping.PlantCase("bad", "x.fmu", design_axis="q").check()


# --- study 3: NLP against CCCP --------------------------------------------------------------------
def test_nlp_vs_cccp_table(solvers):
    _, res = solvers
    assert [r["setting"] for r in res["rows"]] == [s.name for s in nlp_vs_cccp.default_settings(reduced=True)]
    for r in res["rows"]:
        # a solver either answers with a finite alpha or its failure is reported with the reason
        for solver, label in (("nlp", "IPOPT"), ("cccp", "CCCP")):
            assert _finite(r[f"alpha_{solver}"], r[f"rho_{solver}"], r[f"time_{solver}_s"]) \
                or f"{label} failed" in r["notes"], r
        assert _finite(r["alpha_scan"])


def test_nlp_vs_cccp_agreement_against_the_dense_scan(solvers):
    # Independent reference: the dense scan of the exact closed-form alpha* (casapeak.design.scan).
    _, res = solvers
    for r in res["rows"]:
        if r["setting"].startswith("margins"):
            continue
        assert r["agree"] is True, r
        for solver in ("nlp", "cccp"):
            assert r[f"alpha_{solver}"] >= (1 - 0.01) * r["alpha_scan"], r
        assert r["iter_nlp"] > 0 and r["bisection_steps_cccp"] > 0


def test_nlp_vs_cccp_stricter_margins_lower_alpha(solvers):
    # Known answer: the 6 dB/30 deg circle contains the 4 dB/20 deg circle (checked here with
    # eqs. 2-3), so its feasible set is a subset and its best alpha can only be lower.
    from casapeak.margins import circle

    s4, r4 = circle(4.0, 20.0)
    s6, r6 = circle(6.0, 30.0)
    assert abs(s6 - s4) + r4 <= r6
    _, res = solvers
    rows = {r["setting"]: r for r in res["rows"]}
    assert rows["margins 6 dB/30 deg"]["alpha_scan"] <= rows["baseline"]["alpha_scan"] * (1 + 1e-12)
    best = max(v for v in (rows["margins 6 dB/30 deg"]["alpha_nlp"], rows["margins 6 dB/30 deg"]["alpha_cccp"])
               if v is not None)
    assert best <= max(rows["baseline"]["alpha_nlp"], rows["baseline"]["alpha_cccp"]) * (1 + 1e-9)


def test_nlp_vs_cccp_profile_and_files(solvers):
    out, res = solvers
    assert set(res["figures"]) == {"baseline", "margins 6 dB/30 deg"}
    assert all(_is_png(p) for p in res["figures"].values())
    with open(res["files"]["csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(res["rows"])
    assert "| baseline |" in res["files"]["markdown"].read_text()
    base = next(r for r in res["rows"] if r["setting"] == "baseline")
    # the profile's plateau value at rho_min is alpha* at the paper's start point, by closed form
    # (eq. 28 solved for alpha), recomputed here from the problem itself
    b = nlp_vs_cccp.Base(out / "recheck", reduced=True, progress=False, log=lambda s: None)
    ap = b.problem(nlp_vs_cccp.default_settings(reduced=True)[0])
    a0, ok = ap.alpha_star(ap.q_start())
    assert ok and base["alpha_at_rho_min"] == pytest.approx(a0, rel=1e-9)
    rho, alpha = nlp_vs_cccp.alpha_profile_data(ap, n_rho=50)
    assert rho[0] == pytest.approx(1e-6) and rho[-1] == pytest.approx(1.0) and np.all(np.diff(rho) > 0)
    assert alpha[0] == pytest.approx(a0, rel=1e-9)


def test_plant_swapping_refuses_to_design_around_an_unstable_loop(tmp_path):
    # Known answer: the two-mass plant measured at the motor (x_motor) with the one-axis
    # controller tuned for 5 kg at 8 Hz has a negative phase margin (-22 deg at its single
    # 7.6 Hz crossover), so the nominal loop is unstable and conditions (20)-(22), sufficient only
    # around a stable loop, must not be used: the row is a failure with the reason.
    case = plant_swapping.twomass_cases(outputs=("x_motor",), name="motor")[1]
    row, curves = plant_swapping.run_case(case, tmp_path, reduced=True, log=lambda s: None)
    assert row["status"] == "failed" and row["failed_stage"] == "controllers" and curves is None
    assert row["reason"].startswith("InstabilityError") and "unstable" in row["reason"]
    assert (tmp_path / "motor_siso" / "plant.json").is_file()   # the finished stage is kept
    assert not (tmp_path / "motor_siso" / "controllers.json").exists()  # the failing stage is not recorded


def test_studies_refuse_two_cases_of_one_name_before_any_work(tmp_path):
    # Two settings of one name would write the same alpha-profile and table rows: refused up front.
    from casapeak.exceptions import SpecificationError
    from studies.cases import unique_cases

    twins = [nlp_vs_cccp.Setting("baseline"), nlp_vs_cccp.Setting("strict", gm_db=6.0),
             nlp_vs_cccp.Setting("baseline", pm_deg=30.0)]
    with pytest.raises(SpecificationError, match=r"setting names must be unique.*\['baseline'\] appear"):
        nlp_vs_cccp.run(tmp_path / "nvc", settings=twins, log=lambda s: None)
    assert not any((tmp_path / "nvc").glob("*.csv"))
    distinct = twins[:2]
    assert unique_cases(iter(distinct), "setting") == distinct


def test_nlp_vs_cccp_report_and_the_paper_mode(solvers):
    # the HTML report holds each setting's verdict in words and both profiles inline; the CCCP as the
    # paper states it runs beside the certified variant, and no iterate breaks the inner check
    _, res = solvers
    html = res["files"]["html"].read_text()
    for r in res["rows"]:
        assert r["verdict"] and r["verdict"] in html.replace("&#x27;", "'")
        assert r["outcome_cccp_paper"] in ("converged", "stalled", "bracket_top_feasible", "never_iterated")
        assert r["alpha_cccp_paper"] <= r["alpha_cccp"] * (1 + 1e-9)
        assert "inner-approximation" not in r["notes"]
        assert r["decided_by_cccp"]
    assert html.count("data:image/png;base64,") == len(res["figures"])
