"""Cross-check, near-optimal range, tie-breaks, export and the stage's x axis with both solvers."""

import json

import numpy as np
import pytest

from casapeak.design import (CCCPSolver, DesignProblem, PeakFilterSpec, design, design_axis, load_design, recheck,
                             save_design)
from casapeak.design.crosscheck import TIE_BREAKS, _batch_eval
from casapeak.exceptions import ResultsError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from analytic_design import analytic_axis, analytic_loop, numpy_ratios, smooth_disturbance


@pytest.fixture(scope="module")
def analytic_design():
    ap = analytic_axis()
    return ap, design_axis(ap)


def test_solvers_agree_and_the_scan_confirms(analytic_design):
    ap, res = analytic_design
    ag = res.agreement
    assert ag["within_tolerance"] and ag["global_check_passed"]
    assert ag["alpha_rel_diff"] <= ap.settings.alpha_rtol
    assert res.scan.alpha.max() <= max(ag["alpha_nlp"], ag["alpha_cccp"]) * (1 + ap.settings.alpha_rtol)
    for s in (res.nlp, res.cccp):
        kinds = {k.kind: k for k in s.check.kinds}
        assert kinds["sensitivity"].worst_margin >= 0 and kinds["circle"].worst_margin > 0
        assert 1.0 <= kinds["circle"].worst_freq_hz <= 500.0


def test_near_optimal_range_edges_are_exact(analytic_design):
    ap, res = analytic_design
    no = res.near_optimal
    r0, r1 = no.rho_range[0]
    thr = (1 - no.tol) * no.alpha_best
    # at the edges alpha is within 1 %; 1 % beyond them it is not (independent numpy evaluation)
    for rho, inside in ((r0, True), (r1, True), (r0 / 1.01, False), (r1 * 1.01, False)):
        # the range is of alpha*(rho) at the best point's eta (the multistart may end beside the scan's best)
        params = [{"freq_hz": 6.67, "rho": rho, "eta": no.q_best[1] * 1e-9}]
        a = 1.0 / max(numpy_ratios(ap, params, 1.0)["sensitivity"].max(), 1e-300)
        assert (a >= thr) == inside, (rho, a, thr)
    for s in (res.nlp, res.cccp):
        assert r0 <= s.params[0]["rho"] <= r1


@pytest.mark.parametrize("tie_break", TIE_BREAKS)
def test_tie_breaks_pick_feasible_near_optimal_points(analytic_design, tie_break):
    ap, base = analytic_design
    res = design_axis(ap, tie_break=tie_break)
    assert res.chosen_check.feasible
    assert res.chosen["alpha"] >= (1 - res.near_optimal.tol) * res.near_optimal.alpha_best
    r0, r1 = res.near_optimal.rho_range[0]
    assert r0 <= res.chosen["params"][0]["rho"] <= r1


def test_tie_breaks_order(analytic_design):
    ap, _ = analytic_design
    rho = {tb: design_axis(ap, tie_break=tb, solvers=("ipopt",)).chosen["params"][0]["rho"]
           for tb in ("fastest_transient", "narrowest", "largest_margin")}
    assert rho["narrowest"] < rho["fastest_transient"]
    alpha, margin = _batch_eval(ap, np.array([[r, 0.0, 2 * np.pi * 6.67] for r in rho.values()]))
    assert margin[2] >= margin[:2].max() - 1e-12      # largest_margin has the largest stability margin


def test_bad_tie_break_and_solver_names(analytic_design):
    ap, _ = analytic_design
    with pytest.raises(SpecificationError, match="tie_break"):
        design_axis(ap, tie_break="prettiest")
    with pytest.raises(SpecificationError, match="solvers"):
        design_axis(ap, solvers=("mosek",))


def test_export_round_trip_and_independent_recheck(tmp_path):
    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    R = np.zeros((2, 2, w.size), complex)
    R[0, 0], R[1, 1], R[0, 1], R[1, 0] = p, p, 0.02 * p, 0.05 * p
    prob = DesignProblem(FRD(w, R, ["F_x", "F_y"], ["x", "y"]), FRD.diagonal(w, [c, c]),
                         np.vstack([smooth_disturbance(w)] * 2), {"x": PeakFilterSpec(6.67)},
                         metadata={"source": "analytic test plant"})
    res = design(prob)
    from casapeak.spectrum import disturbance_spectrum, error_spectrum

    t = np.arange(3000) / 1000.0
    sp = error_spectrum(t, np.vstack([1e-6 * np.cos(2 * np.pi * (20 / 3) * t), np.zeros(t.size)]), axes=["x", "y"])
    ds = disturbance_spectrum(sp, (prob.plants[0] @ prob.controllers[0]).sensitivity())
    js, npz = save_design(tmp_path / "run", prob, res, error_spectrum=sp, disturbance=ds)
    doc, arrays = load_design(tmp_path / "run")
    np.testing.assert_array_equal(arrays["error_spectrum_re"] + 1j * arrays["error_spectrum_im"], sp.value)
    np.testing.assert_array_equal(arrays["disturbance_re"] + 1j * arrays["disturbance_im"], ds.bins_value)
    np.testing.assert_allclose(arrays["x_weight_abs"], res["x"].chosen["alpha"] * smooth_disturbance(w))
    assert doc["format"] == "casapeak-design" and doc["metadata"] == {"source": "analytic test plant"}
    np.testing.assert_array_equal(arrays["omega_rad_s"], w)
    np.testing.assert_array_equal(arrays["plant0_re"] + 1j * arrays["plant0_im"], R)
    assert json.loads(js.read_text())["axes"][0]["cccp"]["iterates"]
    for which in ("chosen", "nlp", "cccp"):
        chk = recheck(tmp_path / "run", which)["x"]
        ref = res["x"].chosen_check if which == "chosen" else getattr(res["x"], which).check
        ap = prob.axis("x")
        if which != "chosen":
            ref = ap.check(getattr(res["x"], which).q, getattr(res["x"], which).alpha_certified)
        assert chk["feasible"]
        for k in ref.kinds:
            assert chk["worst"][k.kind][0] == pytest.approx(k.worst_margin, abs=1e-9)
            if k.worst_margin < 0.5:   # where it binds the location is unique
                assert chk["worst"][k.kind][1] == pytest.approx(k.worst_freq_hz, rel=1e-9)
    with pytest.raises(ResultsError):
        load_design(tmp_path / "nothing")


def test_stage_fmu_x_axis_nlp_and_cccp_agree():
    # the shipped stage FMU, linearised through casapeak.fmu, with the default controllers
    from pathlib import Path

    from casapeak.controllers import default_stage_controllers
    from casapeak.fmu import load_fmu
    from casapeak.loop import LOOP_DELAY_S

    w = paper_grid_rad_s()
    fmu = Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu"
    axes = ["x", "y", "theta_z", "z", "theta_x", "theta_y"]
    lin = load_fmu(fmu, isolated=False).linearise(inputs=["F_x", "F_y", "T_z", "F_z", "T_x", "T_y"], outputs=axes)
    P = FRD.from_state_space(lin.A, lin.B, lin.C, lin.D, w, inputs=lin.inputs, outputs=axes,
                             input_delay_s=LOOP_DELAY_S)
    C = default_stage_controllers().frd(w)
    prob = DesignProblem(P, C, np.vstack([smooth_disturbance(w)] * 6), {"x": PeakFilterSpec(6.67)})
    res = design(prob)["x"]
    assert res.nlp.success and res.cccp.success
    assert res.agreement["within_tolerance"], res.agreement
    assert res.agreement["global_check_passed"]
    assert {k.kind for k in res.nlp.check.kinds} == {"circle", "gershgorin", "sensitivity"}


def test_capped_bracket_is_explained():
    from casapeak.design.problem import DesignSettings

    ap = analytic_axis(settings=DesignSettings(alpha_bounds=(1e4, 1e5)))
    res = design_axis(ap)
    assert res.cccp.bracket["bisection_status"] == "upper_bound_feasible"
    assert res.cccp.status == "never_iterated"          # one status per run: the outcome's
    # alpha_max is feasible at the start point already: the CCCP never took a step, so it is
    # not "converged" and its alpha is no agreement with IPOPT (a vacuous comparison)
    assert res.cccp_paper_start_outcome["status"] == "never_iterated"
    assert res.cccp_paper_start_outcome["iterations"] == 0
    assert res.agreement["verdict"] == "not comparable" and not res.agreement["within_tolerance"]
    assert "bracket lies below the optimum" in res.agreement["explanation"]
    # not silently capped: the certified alpha of the CCCP's point is reported, above alpha_max
    assert res.cccp.alpha_certified > 1e5 and res.cccp.check.feasible
    assert res.nlp.alpha > 1e5


def test_cccp_local_optimum_from_the_paper_start_is_detected_and_restarted():
    # a triangular line (what 'interpolate' makes of a line between coarse FFT bins) traps the CCCP
    # at rho ~ 1e-6: there |V| is stationary in rho, so the linearisation sees no gain (paper
    # section 5: local optima). The dense scan exposes it; the restart from the scan agrees with IPOPT.
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.maximum(0, 1 - abs(f - 6.67) / 0.3)
    res = design_axis(analytic_axis(d=d))
    first = res.cccp_paper_start
    assert first is not None and first.alpha < 0.5 * res.nlp.alpha
    assert res.cccp_paper_start_outcome["status"] == "stalled" and res.cccp_paper_start_outcome["iterations"] > 0
    assert any("local optimum" in n for n in res.notes)
    # the restart is its own labelled result; it reaches IPOPT's optimum but is no agreement
    assert [r["label"] for r in res.restarts] == ["CCCP restarted from the dense scan's best point"]
    assert res.restarts[0]["alpha"] == pytest.approx(res.nlp.alpha, rel=res.nlp.settings["alpha_rtol"])
    assert not res.restarts[0]["independent"]
    assert res.agreement["verdict"] == "not comparable" and not res.agreement["within_tolerance"]
    assert res.agreement["global_check_passed"]                 # the answers used (IPOPT, restarted CCCP)
    no_restart = design_axis(analytic_axis(d=d), restart=False, solvers=("ipopt", "cccp"), multistart=())
    assert not no_restart.agreement["within_tolerance"] and not no_restart.agreement["global_check_passed"]
    assert "stalled" in no_restart.agreement["explanation"]


def test_multistart_recovers_a_stall_without_restarts_and_keeps_it_reported():
    # the stall above (CCCP from the paper's start at rho ~ 1e-6): with no restart, the CCCP's small
    # multistart alone (grid corner rho = 1, the global check's best point) reaches the maximum,
    # while the paper-start run stays what it was (stalled)
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.maximum(0, 1 - abs(f - 6.67) / 0.3)
    res = design_axis(analytic_axis(d=d), restart=False, solvers=("cccp",), multistart=("cccp",))
    exact, tol = res.global_check["alpha_exact"], 0.01
    assert res.restarts == []
    assert res.cccp.alpha_certified >= (1 - tol) * exact and res.global_check["passed"]
    assert res.cccp_paper_start.alpha_certified < 0.5 * exact and res.cccp_paper_start.status == "stalled"
    # the paper's start itself (rho_min, eta_start) is a corner: left out, not run twice
    assert [r["start"] for r in res.multistart] == ["the grid corner rho 1", "the global check's best point"]
    assert all(r["solver"] == "cccp" and not r["independent"] for r in res.multistart)
    assert "CCCP multistart (2 starts)" in res.agreement["explanation"]
    assert res.agreement["verdict"] == "not comparable"          # a multistart never makes an agreement


def test_multistart_names_are_checked():
    with pytest.raises(SpecificationError, match="multistart must be a subset"):
        design_axis(analytic_axis(), multistart=("newton",))


def test_margin_profile_and_alpha_profile(analytic_design):
    ap, res = analytic_design
    prof = ap.margin_profile(res.nlp.q, res.nlp.alpha)
    ref = numpy_ratios(ap, res.nlp.params, res.nlp.alpha)
    np.testing.assert_allclose(prof["circle"], 1 - ref["circle"][0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(prof["sensitivity"], 1 - ref["sensitivity"][0], rtol=1e-9, atol=1e-12)
    assert np.all(np.isnan(prof["gershgorin"]))          # SISO: lambda = 0, no Gershgorin rows
    rho, alpha = res.alpha_profile()
    assert np.all(np.diff(rho) > 0) and rho.size == 200
    assert alpha.max() == pytest.approx(res.scan.alpha.max())


def test_ipopt_local_optimum_is_detected_and_restarted():
    # the same trap for IPOPT: from rho = 0.1 on the triangular line it ends at rho ~ 1e-6 (alpha
    # ~7.8e5, below the scan's 1.98e6); the restart from the scan's best point recovers the optimum
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.maximum(0, 1 - abs(f - 6.67) / 0.3)
    # (the trap depends on IPOPT's path: with the answer projected onto the bounds after every
    # round, honor_original_bounds = yes, the default here, this start reaches the optimum; the
    # option 'no' keeps the path that stalls, which is what this test needs)
    from casapeak.design import NLPSolver

    ap = analytic_axis(d=d, filters=[PeakFilterSpec(6.67, rho_init=0.1)])
    ns = NLPSolver(ap, ipopt_options={"ipopt.honor_original_bounds": "no"})
    res = design_axis(ap, solvers=("ipopt",), nlp_solver=ns)
    assert res.nlp_paper_start is not None and res.nlp_paper_start.alpha < 0.5 * res.scan.alpha.max()
    assert res.nlp.alpha >= res.scan.alpha.max() * (1 - 1e-9)
    assert any("IPOPT from the paper's start stopped at a local optimum" in n for n in res.notes)


def test_problem_from_scan_records():
    # error records with a line at 6.6667 Hz on x: the recipe puts the filter there (paper: 6.67 Hz)
    from casapeak.design import problem_from_scan

    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    R = np.zeros((2, 2, w.size), complex)
    R[0, 0], R[1, 1], R[0, 1], R[1, 0] = p, p, 0.02 * p, 0.05 * p
    P = FRD(w, R, ["F_x", "F_y"], ["x", "y"])
    t = np.arange(int(3.5 * 2000)) / 2000.0
    rng = np.random.default_rng(2)
    e = 1e-8 * rng.standard_normal((2, t.size))
    e[0] += 1e-6 * np.sin(2 * np.pi * (20 / 3) * t)
    rec = problem_from_scan(P, FRD.diagonal(w, [c, c]), t, e, (0.5, 3.5 - 1 / 2000), axes=["x"])
    assert rec.peak_frequency_hz["x"] == pytest.approx(20 / 3, abs=0.01)
    assert rec.problem.filters["x"][0].freq_hz == rec.peak_frequency_hz["x"]
    k = int(np.argmin(abs(w / 2 / np.pi - 20 / 3)))
    # |d| = |1 + L| |e| at the line (S^-1 of the diagonal loop dominates), up to the coupling
    assert rec.problem.disturbance_abs["x"][k] == pytest.approx(abs(1 + p[k] * c[k]) * 1e-6, rel=0.05)
    res = design(rec.problem)["x"]
    # alpha* = 4.05e7 lies above the paper's bracket [1e5, 1e7]: the CCCP reports it, no agreement
    assert res.nlp.success and res.cccp_paper_start_outcome["status"] == "bracket_top_feasible"
    assert res.agreement["verdict"] == "not comparable" and res.agreement["global_check_passed"]
    # the DisturbanceSpectrum itself is accepted; on another grid it is refused
    prob2 = DesignProblem(P, FRD.diagonal(w, [c, c]), rec.disturbance, {"x": PeakFilterSpec(6.67)})
    np.testing.assert_array_equal(prob2.disturbance_abs["x"], rec.problem.disturbance_abs["x"])
    from casapeak.exceptions import DimensionError

    w2 = paper_grid_rad_s(n=500)
    p2, c2 = analytic_loop(w2)
    with pytest.raises(DimensionError, match="another grid"):
        DesignProblem(FRD(w2, R[:, :, ::2], ["F_x", "F_y"], ["x", "y"]), FRD.diagonal(w2, [c2, c2]),
                      rec.disturbance, {"x": PeakFilterSpec(6.67)})


# --- the real scan of the shipped stage FMU (the integration cases) -----------------------------------
@pytest.fixture(scope="module")
def real_scan(tmp_path_factory):
    """Plant, controllers and the x-axis error spectrum of the constant-velocity scan of
    fmus/stage6dof.fmu, made by the pipeline with the paper's settings (identification off)."""
    from casapeak.config import default_config, validate
    from casapeak.pipeline import Study, run_study
    from casapeak.results import RunFolder
    from casapeak.spectrum import error_spectrum, peak_frequency_hz

    cfg = default_config()
    cfg["identification"]["enabled"] = False
    cfg["output"].update(folder=str(tmp_path_factory.mktemp("real_scan") / "run"), progress=False)
    cfg = validate(cfg, source="test real scan")
    run_study(cfg, overwrite=True, report=False, stages=("plant", "controllers", "scan", "identification", "spectrum"),
              log=lambda s: None)
    study = Study(cfg, RunFolder(cfg.output.folder, cfg), progress=False, log=lambda s: None)
    scan_summary, scan_arrays = study.run.load_stage("scan")
    window = tuple(scan_summary["constant_velocity_window_s"])
    e_spec = error_spectrum(scan_arrays["t_s"], scan_arrays["error"], t_window_s=window, axes=study.axes)
    return {"abcd": study.plant_abcd(), "controllers": study.controllers(), "e_spec": e_spec, "window": window,
            "t_s": scan_arrays["t_s"], "error": scan_arrays["error"],
            "f0_hz": float(peak_frequency_hz(e_spec, "x", band=(1.0, 100.0)))}


def _real_axis(real_scan, n_grid=1000, filters=None, settings=None):
    from casapeak.design.problem import DesignSettings
    from casapeak.loop import LOOP_DELAY_S
    from casapeak.spectrum import disturbance_spectrum

    a = real_scan["abcd"]
    w = paper_grid_rad_s(n_grid)
    P = FRD.from_state_space(a["A"], a["B"], a["C"], a["D"], w, inputs=a["inputs"], outputs=a["outputs"],
                             input_delay_s=LOOP_DELAY_S)
    C = real_scan["controllers"].frd(w)
    d = disturbance_spectrum(real_scan["e_spec"], (P @ C).sensitivity())
    filters = filters or [PeakFilterSpec(real_scan["f0_hz"])]
    return DesignProblem(P, C, d.abs, {"x": filters}, settings or DesignSettings()).axis("x")


@pytest.fixture(scope="module")
def real_single(real_scan):
    ap = _real_axis(real_scan)
    return ap, design_axis(ap)


def test_real_scan_paper_settings_optimum_on_the_rho_bound(real_single):
    # lead's integration run (casapeak design studies/paper.toml): both solvers alpha = 8.31e5 at
    # rho = 1 (the upper bound), sensitivity binding at 13.3 Hz (the cogging's 2nd harmonic)
    from casapeak.controllers import PeakFilter

    ap, res = real_single
    assert res.agreement["within_tolerance"] and res.agreement["global_check_passed"]
    for sol in (res.nlp, res.cccp):
        assert sol.alpha == pytest.approx(8.31e5, rel=0.01)
        assert sol.params[0]["rho"] <= 1.0 and sol.params[0]["rho"] == pytest.approx(1.0, rel=1e-6)
        assert sol.check.worst("sensitivity").worst_freq_hz == pytest.approx(13.3, abs=0.1)
        PeakFilter(**{k: sol.params[0][k] for k in ("freq_hz", "rho", "eta")})   # accepted (0 <= eta < rho <= 1)
    assert any("upper bound rho_max" in n for n in res.notes)


def test_real_scan_2000_points_cccp_stall_is_restarted_and_reported(real_scan):
    # 2000-point grid: the CCCP from the paper's start stalls on the plateau rho < 1e-3 (alpha
    # ~1.67e5) while the optimum is ~8.15e5 at rho = 1 (lead's run); design_axis restarts it
    # and says so in the notes AND the agreement
    ap = _real_axis(real_scan, n_grid=2000)
    direct = CCCPSolver(ap).solve()
    assert direct.params[0]["rho"] < 1e-3 and direct.alpha < 0.3e6         # the stall (the study sees it)
    res = design_axis(ap)
    assert res.cccp_paper_start is not None and res.cccp_paper_start.alpha == pytest.approx(direct.alpha, rel=1e-9)
    out = res.cccp_paper_start_outcome
    assert out["status"] == "stalled" and out["rho"][0] < 1e-3
    assert out["final_alpha"] == pytest.approx(direct.alpha_certified, rel=1e-9)
    assert res.agreement["restarted"] == ["cccp"]
    r = res.agreement["restarts"][0]
    assert r["label"] == "CCCP restarted from the dense scan's best point" and not r["independent"]
    assert "the CCCP from the paper's start is stalled" in res.agreement["explanation"]
    assert any("CCCP from the paper's start stopped at a local optimum" in n for n in res.notes)
    # the answer used is the restart's; IPOPT vs the scan-started CCCP is not an agreement
    assert res.cccp.alpha == pytest.approx(8.15e5, rel=0.01) and not res.agreement["within_tolerance"]
    assert res.nlp.alpha == pytest.approx(res.cccp.alpha, rel=ap.settings.alpha_rtol)
    shortfall = {s["label"]: s for s in res.global_check["solvers"]}["CCCP from the paper's start"]
    assert not shortfall["within_tolerance"] and shortfall["shortfall_percent"] > 70


def test_restart_is_reported_in_the_agreement_of_an_analytic_stall():
    # the triangular line of test_cccp_local_optimum_... : the agreement names the restart
    w = paper_grid_rad_s()
    f = w / 2 / np.pi
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.maximum(0, 1 - abs(f - 6.67) / 0.3)
    res = design_axis(analytic_axis(d=d))
    assert res.agreement["restarted"] == ["cccp"]
    assert res.agreement["restarts"][0]["alpha"] == pytest.approx(res.cccp.alpha_certified)
    assert res.agreement["explanation"].startswith("the CCCP from the paper's start is stalled")
    quiet = design_axis(analytic_axis())                 # no stall: nothing restarted
    assert quiet.agreement["restarted"] == [] and quiet.cccp_paper_start is quiet.cccp
    assert quiet.cccp_paper_start_outcome["status"] == "converged" and quiet.agreement["verdict"] == "agree"


def test_two_harmonic_filters_on_the_real_scan(real_scan, real_single):
    # filters at f0 and 2 f0 (both fixed). Known answers: the single-filter optimum embeds in the
    # two-filter problem (second filter at rho = rho_min, eta = 0: F ~ 1 except within ~1e-6 of
    # 2 f0, where a grid row sits), so alpha_2 >= alpha_1 up to that row (1e-3); both solvers agree;
    # eq. (30) p2p on x improves on the single filter; the near-optimal range is finite and
    # contains the chosen point.
    from casapeak.design import harmonic_filters
    from casapeak.evaluate import evaluate_design, peak_filters_from_params

    ap1, res1 = real_single
    f0 = real_scan["f0_hz"]
    ap = _real_axis(real_scan, filters=harmonic_filters(f0, 2, f_max_hz=500.0))
    assert ap.is_multilinear and [s.freq_hz for s in ap.filters] == [f0, 2 * f0]
    q_embed = ap.q_from_params(res1.chosen["params"] + [{"rho": 1e-6, "eta": 0.0, "freq_hz": 2 * f0}])
    assert ap.alpha_star(q_embed)[0] >= res1.chosen["alpha"] * (1 - 1e-3)
    res = design_axis(ap)
    # from the paper's start the CCCP stalls at the single-filter optimum (alpha 8.3e5: the second
    # filter stays at rho_min, where |V| has no slope); its restart from the exact search's
    # maximum reaches IPOPT's alpha, which is a separate result, not an agreement
    assert res.nlp.success and res.cccp.success
    assert res.cccp_paper_start_outcome["status"] == "stalled"
    assert res.cccp_paper_start.alpha == pytest.approx(res1.chosen["alpha"], rel=0.01)
    assert res.agreement["verdict"] == "not comparable" and res.agreement["global_check_passed"]
    assert res.cccp.alpha == pytest.approx(res.nlp.alpha, rel=0.01)
    assert res.chosen["alpha"] > 2.0 * res1.chosen["alpha"]          # lead's scan: 3.2e6 against 8.3e5
    for (r0, r1), p in zip(res.near_optimal.rho_range, res.chosen["params"]):
        assert np.isfinite(r0) and r0 <= p["rho"] <= r1
    # the local scan is centred on the best point known, here the exact search's (its simplex polish
    # ends 1.1e-7 above IPOPT's answer, the chosen one): nothing it finds is better beyond that
    assert res.local_scan is not None and res.local_scan.alpha.max() <= res.chosen["alpha"] * (1 + 1e-6)
    assert res.global_check["exact"]
    ev1 = evaluate_design(real_scan["t_s"], real_scan["error"], real_scan["window"], real_scan["abcd"],
                          real_scan["controllers"], peak_filters_from_params({"x": res1.chosen["params"]}))
    ev2 = evaluate_design(real_scan["t_s"], real_scan["error"], real_scan["window"], real_scan["abcd"],
                          real_scan["controllers"], peak_filters_from_params({"x": res.chosen["params"]}))
    assert ev2.closed_loop_stable
    assert ev2.steady_state.p2p_with["x"] < 0.5 * ev1.steady_state.p2p_with["x"]
    assert ev2.steady_state.p2p_without["x"] == ev1.steady_state.p2p_without["x"]


def test_recipe_offers_harmonics_of_the_peak_frequency():
    from casapeak.design import harmonic_filters, problem_from_scan

    w = paper_grid_rad_s()
    p, c = analytic_loop(w)
    P = FRD.from_siso(w, p, input="F_x", output="x")
    t = np.arange(int(3.5 * 2000)) / 2000.0
    e = 1e-8 * np.random.default_rng(2).standard_normal((1, t.size))
    e[0] += 1e-6 * np.sin(2 * np.pi * (20 / 3) * t) + 3e-7 * np.sin(2 * np.pi * (40 / 3) * t)
    C = FRD.from_siso(w, c, input="x", output="F_x")
    default = problem_from_scan(P, C, t, e, (0.5, 3.5 - 1 / 2000))
    assert len(default.problem.filters["x"]) == 1                      # the paper's single filter
    rec = problem_from_scan(P, C, t, e, (0.5, 3.5 - 1 / 2000), harmonics=2, filter_kwargs={"rho_min": 1e-5})
    f0 = rec.peak_frequency_hz["x"]
    assert f0 == pytest.approx(20 / 3, abs=0.01)
    assert [s.freq_hz for s in rec.problem.filters["x"]] == [f0, 2 * f0]
    assert all(s.rho_min == 1e-5 and not s.free_freq for s in rec.problem.filters["x"])
    assert rec.problem.metadata["harmonics"] == 2
    assert [s.freq_hz for s in harmonic_filters(6.665, 3)] == [6.665, 13.33, 6.665 * 3]
    with pytest.raises(SpecificationError, match="integer >= 1"):
        harmonic_filters(6.665, 0)
    with pytest.raises(SpecificationError, match="integer >= 1"):
        harmonic_filters(6.665, 2.0)
    with pytest.raises(SpecificationError, match="above the design grid's end 500 Hz; use at most 75"):
        harmonic_filters(6.665, 80, f_max_hz=500.0)
    with pytest.raises(SpecificationError, match="positive number of Hz"):
        harmonic_filters(float("nan"), 2)


def test_the_configured_fallback_starts_reach_ipopt(monkeypatch):
    # solvers.multistart of the study config is IPOPT's number of starts when the paper's start
    # fails: design_axis must hand it to the solver's run from the paper's start
    from casapeak.design.nlp import NLPSolver

    seen = []
    original = NLPSolver.solve

    def recording(self, *args, **kwargs):
        seen.append(kwargs.get("multistart"))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(NLPSolver, "solve", recording)
    design_axis(analytic_axis(), solvers=("ipopt",), multistart=(), restart=False, nlp_fallback_starts=3)
    assert seen[0] == 3
