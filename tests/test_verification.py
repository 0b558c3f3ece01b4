"""The verification stage: the FMU scanned again with the designed filters in its sampled loop."""

import json
from pathlib import Path

import numpy as np
import pytest

from casapeak.config import default_config, validate
from casapeak.controllers import PID, AxisController, ControllerSet, PeakFilter
from casapeak.pipeline import STAGES, Study, run_study
from casapeak.results import RunFolder
from casapeak.scan import ScanSetpoint
from casapeak.study.verification import stage_verification
from casapeak.verification import explain_difference, verify_on_plant

FMUS = Path(__file__).resolve().parents[1] / "fmus"
KEYS = {"p2p_without", "p2p_with", "change_percent", "eq30_change_percent", "time_domain_change_percent",
        "explanation"}


def _strict(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def reduced_study(tmp_path_factory):
    """The paper's study on fmus/stage6dof.fmu with a short scan and a coarse grid, every stage."""
    cfg = default_config()
    cfg["identification"]["enabled"] = False
    cfg["scan"]["constant_velocity_s"] = 0.45
    cfg["grid"]["n"] = 300
    cfg["output"].update(folder=str(tmp_path_factory.mktemp("verification") / "run"), progress=False)
    cfg = validate(cfg, source="test verification")
    res = run_study(cfg, overwrite=True, report=False, log=lambda s: None)
    return cfg, res


def test_verification_is_a_stage_after_evaluation():
    assert STAGES.index("verification") == STAGES.index("evaluation") + 1


def test_verification_on_the_shipped_fmu(reduced_study):
    cfg, res = reduced_study
    folder = Path(cfg.output.folder)
    doc = _strict((folder / "verification.json").read_text())
    assert doc["source"] == "fmu" and doc["seed"] == cfg.scan.seed
    assert doc["fmu"]["interface"] == "ModelExchange" and doc["fmu"]["sha256"]
    assert set(doc["axes"]) == {"x", "y", "theta_z", "z", "theta_x", "theta_y"}
    for a, row in doc["axes"].items():
        assert set(row) == KEYS, a
    x = doc["axes"]["x"]
    # what a machine measures against the linearised loop with build-up (time-domain estimate):
    # the same filter in the nonlinear, sampled loop changes x by the same amount within 2 points
    assert x["change_percent"] < -20
    assert abs(x["change_percent"] - x["time_domain_change_percent"]) < 2.0
    # the "without" row is the scan stage's own records over the evaluation's window
    with np.load(folder / "verification.npz") as z:
        ew0, ew1, tw = z["e_window_without"], z["e_window_with"], z["t_window"]
    with np.load(folder / "evaluation.npz") as z:
        np.testing.assert_array_equal(z["e_window"], ew0)
        np.testing.assert_array_equal(z["t_window"], tw)
    assert x["p2p_with"] == pytest.approx(float(np.ptp(ew1[0])), rel=1e-12)
    assert x["p2p_without"] == pytest.approx(float(np.ptp(ew0[0])), rel=1e-12)
    # same seed, same plant: away from the filtered axis the records barely move
    assert abs(doc["axes"]["z"]["change_percent"]) < 1.0


def test_verification_without_a_plant_says_so(reduced_study):
    cfg, _ = reduced_study
    study = Study(cfg, RunFolder(cfg.output.folder, cfg), progress=False, log=lambda s: None)
    study.config = cfg.with_values({"scan.enabled": False})
    summary, arrays = stage_verification(study)
    assert summary["source"] == "from data" and summary["fmu"] is None and arrays == {}
    assert "not verified on a plant" in summary["note"]
    assert set(summary["axes"]["x"]) == KEYS


def _twomass_controller():
    # PID on the collocated motor position, crossover ~15 Hz on the 5 kg total mass (as in test_identify)
    m, wc = 5.0, 2 * np.pi * 15
    kp = m * wc ** 2 / 3
    return ControllerSet({"x_motor": AxisController("x_motor", [PID(kp=kp, ki=kp * 2 * np.pi * 2, kd=m * wc,
                                                                    derivative_filter_hz=150.0)])})


def test_verification_on_a_co_simulation_only_fmu_matches_model_exchange():
    # the same two-mass model as a Co-Simulation-only FMU (its own DoStep) and as Model Exchange
    # (casapeak's RK4): two independent integrations of one loop give the same records
    sp = ScanSetpoint(velocity_m_s=0.05, scan_length_m=0.02, axis="x_motor", start_m=0.0, settle_s=0.05)
    filters = {"x_motor": [PeakFilter(5.0, 0.5)]}
    out = {}
    for name, solver in (("twomass_fmi2_cs.fmu", "cs"), ("twomass_fmi2.fmu", "rk4")):
        out[solver] = verify_on_plant(FMUS / name, _twomass_controller(), sp, filters, sp.constant_velocity_window_s,
                                      seed=0, solver=solver, actuators={"x_motor": "F"}, progress=False)
    assert out["cs"].metadata["fmu_interface"] == "CoSimulation"
    assert out["rk4"].metadata["fmu_interface"] == "ModelExchange"
    cs, me = out["cs"], out["rk4"]
    assert cs.p2p_with["x_motor"] == pytest.approx(me.p2p_with["x_motor"], rel=1e-6)
    assert cs.p2p_without["x_motor"] == pytest.approx(me.p2p_without["x_motor"], rel=1e-6)
    # the filter is in the loop: the records with it differ from those without
    assert abs(cs.change_percent["x_motor"]) > 5.0


def test_explanation_names_build_up_and_nonlinearity_with_numbers():
    f = [PeakFilter(6.67, 0.0169)]
    text = explain_difference("x", -14.15, -53.82, -14.16, f, 0.24, 10_000.0)
    assert "+39.67 points" in text and "1/(rho w0) = 1.41 s" in text and "0.24 s after switch-on" in text
    assert "the larger part is the build-up" in text
    assert explain_difference("x", -72.97, -73.16, -72.99, f, 0.24, 10_000.0) is None
    # a settled filter (two harmonics, 1/(rho w0) = 0.025 s): the gap is eq. (30)'s steady-state reading
    settled = explain_difference("x", -89.19, -94.86, -89.21, [PeakFilter(6.665, 0.97)], 0.24, 10_000.0)
    assert "the filter's own time constant has passed" in settled
    assert "the larger part is eq. (30)'s steady-state reading of a finite window" in settled
    assert "cogging" in text
    # a plant without a position-periodic force is not told about cogging
    plain = explain_difference("x", -14.15, -53.82, -14.16, f, 0.24, 10_000.0, cogging=False)
    assert "cogging" not in plain and "the FMU's own nonlinear terms" in plain


def test_design_export_is_recheckable_alone(reduced_study):
    # the export holds the error spectrum, |d| at the FFT bins before mapping, the mapping and the
    # peak-frequency choice: the grid's |d| is recomputed from them with numpy alone ('interpolate':
    # linear in log-frequency between the bins, casapeak.spectrum)
    cfg, _ = reduced_study
    folder = Path(cfg.output.folder) / "design_export"
    doc = _strict((folder / "design.json").read_text())
    ax = doc["axes"][0]
    assert ax["disturbance_mapping"] == "interpolate"
    assert ax["peak_frequency"]["choice"] == "auto" and ax["peak_frequency"]["freq_hz"] == ax["filters"][0]["freq_hz"]
    with np.load(folder / "design_data.npz") as z:
        names = [str(s) for s in z["error_spectrum_axes"]]
        k = names.index("x")
        f_grid = z["omega_rad_s"] / (2 * np.pi)
        d_grid = np.interp(np.log(f_grid), np.log(z["disturbance_freq_hz"]), z["disturbance_bins_abs"][k])
        np.testing.assert_allclose(d_grid, z["disturbance_abs"][0], rtol=1e-12)
        np.testing.assert_allclose(z["disturbance_bins_abs"], np.hypot(z["disturbance_re"], z["disturbance_im"]),
                                   rtol=1e-12)
        e = np.hypot(z["error_spectrum_re"][k], z["error_spectrum_im"][k])
        band = (z["error_spectrum_freq_hz"] >= 1.0) & (z["error_spectrum_freq_hz"] <= 100.0)
        # the filter frequency: the error spectrum's largest line in 1-100 Hz, refined by a parabola
        # through the log-magnitudes of the peak bin and its neighbours (the rule the export states)
        fb = z["error_spectrum_freq_hz"]
        i = np.nonzero(band)[0][np.argmax(e[band])]
        la, lb, lc = np.log(e[i - 1:i + 2])
        f_peak = fb[i] + np.clip(0.5 * (la - lc) / (la - 2 * lb + lc), -0.5, 0.5) * (fb[1] - fb[0])
    assert ax["filters"][0]["freq_hz"] == pytest.approx(f_peak, rel=1e-9)
    assert "parabola" in ax["peak_frequency"]["rule"]
