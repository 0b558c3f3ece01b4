"""The study report of a real (small) results folder: what its figures plot against the
definitions, its numbers against the design problem's own check, its status, formatting,
units, captions, legend placement and text sizes, and the figure cache.

References: the peak filter of paper eq. (1), ``F = (s^2 + 2 rho w0 s + w0^2) / (s^2 + 2 eta w0
s + w0^2)``, computed here from the exported parameters; the loop ``G = P_ii C_i`` and ``|d|``
read from ``design_export/design_data.npz`` with numpy; the margins of each condition from the
design problem's own check (``DesignProblem.check`` stored in ``design.json``); classical
margins cross-checked with python-control's ``stability_margins``.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from html import unescape

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.legend import Legend

from casapeak.report import plots
from casapeak.report.numbers import number, percent
from casapeak.report.run_files import design_facts, read_run, run_status
from casapeak.report.study_figures import axis_loops, figure_specs
from casapeak.report.study_report import classical_margins, solver_margins, study_report


@pytest.fixture(scope="module")
def exported(small_study):
    """The design export read with numpy only: the independent side of every comparison."""
    doc = json.loads((small_study / "design_export" / "design.json").read_text())
    with np.load(small_study / "design_export" / "design_data.npz") as z:
        arr = {k: z[k] for k in z.files}
    ax = doc["axes"][0]
    a = ax["axis"]
    w = arr["omega_rad_s"]
    s = 1j * w
    F = np.ones_like(s)
    for p in ax["chosen"]["params"]:
        w0 = 2 * np.pi * p["freq_hz"]
        F = F * (s**2 + 2 * p["rho"] * w0 * s + w0**2) / (s**2 + 2 * p["eta"] * w0 * s + w0**2)
    G = arr[f"{a}_loop0_re"] + 1j * arr[f"{a}_loop0_im"]
    return dict(doc=doc, ax=ax, axis=a, omega=w, G=G, F=F, lam=arr[f"{a}_lambda0"], d=arr["disturbance_abs"][0])


@pytest.fixture(scope="module")
def reported(small_report):
    """The small study with its report (tests/conftest.py: drawn once per session, read only here)."""
    return small_report


@pytest.fixture(scope="module")
def report_text(reported):
    """The HTML report, as text without the embedded images."""
    html = (reported / "report.html").read_text(encoding="utf-8")
    return unescape(re.sub(r'src="data:[^"]+"', "", html))


@pytest.fixture(scope="module")
def drawn(small_study):
    """Every figure of the report, drawn (not saved), by name."""
    run = read_run(small_study)
    loops = axis_loops(run)
    return {spec.name: (spec, spec.draw()) for spec in figure_specs(run, loops)}


# --- plotted data against the definitions ---------------------------------------------------
def test_nyquist_curve_is_the_loop_with_the_filter(drawn, exported):
    _, fig = drawn[f"nyquist_{exported['axis']}"]
    LF = exported["G"] * exported["F"]
    ok = np.isfinite(LF)
    for panel in (0, 1):
        xy = fig.line_xy("L_after", panel)
        assert np.allclose(xy[ok, 0], LF[ok].real, rtol=1e-9, atol=1e-12)
        assert np.allclose(xy[ok, 1], LF[ok].imag, rtol=1e-9, atol=1e-12)
        before = fig.line_xy("L_before", panel)
        assert np.allclose(before[:, 0] + 1j * before[:, 1], exported["G"], rtol=1e-9, atol=1e-12)


def test_gershgorin_band_radii_are_lambda_times_the_loop_magnitude(drawn, exported):
    # Paper eq. (11): r_g = lambda |L|; each band is a compound path of 48-vertex circles (+ close).
    _, fig = drawn[f"nyquist_{exported['axis']}"]
    LF = exported["G"] * exported["F"]
    sel = (exported["lam"] > 0) & np.isfinite(LF)
    for key, L in (("after", LF), ("before", exported["G"])):
        patch = fig.artists(f"band_{key}")[0]
        verts = patch.get_path().vertices.reshape(-1, 49, 2)[:, :48, :]
        centres = verts.mean(axis=1)
        radii = np.linalg.norm(verts - centres[:, None, :], axis=2).mean(axis=1)
        assert np.allclose(centres[:, 0] + 1j * centres[:, 1], L[sel], rtol=1e-9, atol=1e-12)
        assert np.allclose(radii, exported["lam"][sel] * np.abs(L[sel]), rtol=1e-9)


def test_sensitivity_bound_is_one_over_alpha_d(drawn, exported):
    _, fig = drawn[f"sensitivity_{exported['axis']}"]
    f = exported["omega"] / (2 * np.pi)
    alpha = exported["ax"]["chosen"]["alpha"]
    xy = fig.line_xy("inv_W_S")
    assert np.allclose(xy[:, 0], f)
    assert np.allclose(xy[:, 1], 20 * np.log10(1 / (alpha * exported["d"])), rtol=1e-9)
    S = fig.line_xy("S_after")
    LF = exported["G"] * exported["F"]
    ok = np.isfinite(S[:, 1])
    assert np.allclose(S[ok, 1], 20 * np.log10(np.abs(1 / (1 + LF[ok]))), rtol=1e-9, atol=1e-9)


def test_constraint_margins_agree_with_the_design_problems_own_check(small_study):
    run = read_run(small_study)
    for loop in axis_loops(run):
        for key in ("nlp", "cccp"):
            res = loop.result[key]
            ours = solver_margins(loop, key)
            theirs = {k["kind"]: k for k in res["check"]["kinds"]}
            for kind, name in (("circle", "circle (20)"), ("gershgorin", "Gershgorin (21)"),
                               ("sensitivity", "sensitivity (22)")):
                margin, at_hz = ours[name]
                assert margin == pytest.approx(theirs[kind]["worst_margin"], rel=1e-6, abs=1e-9), (key, kind)
                assert at_hz == pytest.approx(theirs[kind]["worst_freq_hz"], rel=1e-9), (key, kind)


def test_classical_margins_with_the_filter_agree_with_python_control(small_study, exported):
    import control

    LF = exported["G"] * exported["F"]
    ok = np.isfinite(LF)
    ours = classical_margins(LF, exported["omega"])
    gm, pm, _, _, wgc = control.stability_margins(control.FrequencyResponseData(LF[ok], exported["omega"][ok]))[:5]
    assert ours["phase_margin_deg"] == pytest.approx(pm, abs=0.5)
    # python-control reports the crossover its (smallest) phase margin is taken at
    assert ours["phase_margin_crossover_hz"] == pytest.approx(wgc / (2 * np.pi), rel=0.02)
    assert ours["gain_margin_db"] == pytest.approx(20 * np.log10(gm), abs=0.3)


# --- what a reader sees ---------------------------------------------------------------------------
def test_every_figure_fits_the_column_with_readable_text(drawn):
    for name, (_, fig) in drawn.items():
        assert fig.size_in[0] <= plots.MAX_WIDTH_IN, name
        assert fig.smallest_text_pt() >= plots.MIN_TEXT_PT, name


def _data_points_px(ax) -> np.ndarray:
    pts = []
    for line in ax.get_lines():
        xy = np.asarray(line.get_xydata(), dtype=float)
        xy = xy[np.all(np.isfinite(xy), axis=1)]
        if xy.size:
            pts.append(ax.transData.transform(xy))
    for patch in ax.patches:
        if patch.get_gid() and patch.get_gid().startswith("band_"):
            pts.append(patch.get_transform().transform(patch.get_path().vertices))
    if not pts:
        return np.zeros((0, 2))
    p = np.concatenate(pts)
    box = ax.bbox
    inside = (p[:, 0] >= box.x0) & (p[:, 0] <= box.x1) & (p[:, 1] >= box.y0) & (p[:, 1] <= box.y1)
    return p[inside]


def test_no_legend_covers_plotted_data(drawn):
    # Bounding boxes in display pixels after a full draw: no data point of any axes may fall
    # inside any legend's box.
    for name, (_, fig) in drawn.items():
        canvas = FigureCanvasAgg(fig.figure)
        canvas.draw()
        renderer = canvas.get_renderer()
        legends = [leg for leg in fig.figure.findobj(Legend)]
        assert legends, name
        for leg in legends:
            box = leg.get_window_extent(renderer)
            for ax in fig.figure.axes:
                p = _data_points_px(ax)
                hit = (p[:, 0] > box.x0) & (p[:, 0] < box.x1) & (p[:, 1] > box.y0) & (p[:, 1] < box.y1)
                assert not hit.any(), f"{name}: a legend covers {int(hit.sum())} data points"


def test_captions_cite_the_equations_their_panels_show(drawn, exported):
    a = exported["axis"]
    caption = {name: spec.caption for name, (spec, _) in drawn.items()}
    assert "(20)" in caption[f"nyquist_{a}"] and "(21)" in caption[f"nyquist_{a}"]
    assert "(22)" in caption[f"sensitivity_{a}"] and "(17)" in caption[f"sensitivity_{a}"]
    margins = caption[f"margins_{a}"]
    assert all(eq in margins for eq in ("(20)", "(21)", "(22)"))
    # (24)-(29) are the CCCP's convexified conditions: only its figure may cite them
    for name, text in caption.items():
        if not name.startswith("cccp_"):
            assert not re.search(r"\((2[4-9])\)", text), name
    assert "(24)-(29)" in caption[f"cccp_{a}"]
    assert "(1)" in caption[f"filter_bode_{a}"]


def test_report_numbers_are_formatted_once_with_units(small_study, exported, report_text):
    text = report_text
    # no float noise, no raw dicts, no signed zeros
    assert not re.search(r"\d\.\d{9,}", text)
    assert "{" not in re.sub(r"<style>.*?</style>", "", text, flags=re.S)
    assert not re.search(r">(True|False)<", text) and not re.search(r"\de[+-]0\d", text)  # Python's e-05 style
    assert not re.search(r"-0(\.0+)?(?![.\d])", text.replace("e-0", "e-"))
    # f0 is written one way everywhere
    f0 = exported["ax"]["chosen"]["params"][0]["freq_hz"]
    shown = set(re.findall(r"f0 (?:= )?(\d+\.\d+) Hz", text))
    assert shown == {number(f0, digits=4).split()[0]}
    # Table 1 with units and the change by eq. (30)
    ev = json.loads((small_study / "evaluation.json").read_text())["steady_state"]
    a = exported["axis"]
    assert number(ev["without"][a], "m") in text and number(ev["with"][a], "m") in text
    assert percent(ev["without"][a], ev["with"][a]) in text
    assert "µm" in text and ("nrad" in text or "µrad" in text)
    assert "scan length: 120 mm" in text and "velocity: 0.2 m/s" in text
    # the verification stage's own numbers (the FMU scanned with the filter), formatted like the rest
    ver = json.loads((small_study / "verification.json").read_text())["axes"][a]
    assert (f"measured on the FMU: {number(ver['p2p_without'], 'm')} -> {number(ver['p2p_with'], 'm')} "
            f"({percent(ver['p2p_without'], ver['p2p_with'])})") in text
    assert "not in the paper's text" in text       # the paper's missing x value says why
    for unit in (" dB", " deg", " Hz"):
        assert unit in text


def test_summary_box_has_design_margins_table1_and_verdict(report_text):
    html = report_text
    box = html[html.index('<div class="summary">'):html.index("</div>", html.index('<div class="summary">'))]
    for needle in ("run status</th><td>complete", "NLP (IPOPT)", "CCCP (Clarabel)", "GM", "PM", "crossover",
                   "circle clearance", "Table 1", "cross-check"):
        assert needle in box, needle
    assert re.search(r"chosen filter, axis x</th><td>f0 .*\(from (NLP \(IPOPT\)|CCCP \(Clarabel\)), rule", box)
    assert "Definitions." in html and html.index("Definitions.") > html.index("</div>")


def test_run_status_from_the_manifest_and_its_stages():
    stages = {s: {"files": {f"{s}.json": "0" * 64}} for s in
              ("plant", "controllers", "scan", "spectrum", "design", "evaluation")}
    assert run_status({"status": "complete", "stages": stages}) == "complete"
    # the study writes its report before it marks the run complete: every stage done means complete
    assert run_status({"status": "running", "stages": stages}) == "complete"
    partial = {k: v for k, v in stages.items() if k != "evaluation"}
    assert run_status({"status": "running", "stages": partial}) == "running (stages not yet done: evaluation)"
    assert run_status({"status": "failed", "error": "SolverError: x", "stages": partial}) == "failed: SolverError: x"
    assert run_status({"status": "interrupted", "stages": partial}) == "interrupted"


def _record_as_written(folder):
    """The manifest's sha256 of every file it lists made those of the files as they are now, as
    if the run had written the edited files (the report refuses files the run did not write)."""
    import hashlib

    manifest = json.loads((folder / "manifest.json").read_text())
    for files in [e["files"] for e in manifest["stages"].values()] + [manifest.get("files", {})]:
        for name in files:
            files[name] = hashlib.sha256((folder / name).read_bytes()).hexdigest()
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_verification_and_regime_are_rendered_when_present(reported, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(reported, folder)
    (folder / "verification.json").write_text(json.dumps({
        "axes": {"x": {"p2p_without": 1.2e-5, "p2p_with": 4.0e-6, "change_percent": -66.7,
                       "eq30_change_percent": -70.0, "time_domain_change_percent": -69.0,
                       "explanation": "the FMU's cogging is not linear in the error"}},
        "source": "fmu", "note": "one scan with the filter in the loop"}))
    design = folder / "design_export" / "design.json"
    doc = json.loads(design.read_text())
    doc["axes"][0]["regime"] = {"binding": "sensitivity", "frequency_hz": 13.33, "rho_interior": False,
                                "text": "the sensitivity condition binds at the 2nd harmonic"}
    design.write_text(json.dumps(doc))
    _record_as_written(folder)
    html = study_report(folder)[0].read_text(encoding="utf-8")
    assert "measured on the FMU: 12 µm -&gt; 4 µm (-66.7 %)" in html
    assert "the FMU&#x27;s cogging is not linear in the error" in html
    assert "the sensitivity condition binds at the 2nd harmonic" in html and "13.33 Hz" in html
    facts = design_facts(doc["axes"][0])
    assert facts["regime"]["binding"] == "sensitivity" and facts["near_optimal_rho"] is not None


def test_a_second_report_from_unchanged_stages_redraws_nothing(reported, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(reported, folder)  # figures drawn by an earlier report of the same stage files
    pngs = sorted((folder / "figures").glob("*.png"))
    stamp = {p.name: p.stat().st_mtime_ns for p in pngs}
    study_report(folder)
    assert {p.name: p.stat().st_mtime_ns for p in pngs} == stamp
    # a changed evaluation stage (its digest in the manifest) redraws exactly the figures drawn from it
    evaluation = folder / "evaluation.json"
    evaluation.write_text(evaluation.read_text() + "\n")
    _record_as_written(folder)
    study_report(folder)
    changed = {p.name for p in pngs if p.stat().st_mtime_ns != stamp[p.name]}
    assert changed == {n for n in stamp if n.startswith(("error_time_", "error_psd_"))}
    # so does a changed design export (the figures of the design are drawn from it)
    stamp = {p.name: p.stat().st_mtime_ns for p in pngs}
    export = folder / "design_export" / "design.json"
    export.write_text(export.read_text() + "\n")
    _record_as_written(folder)
    study_report(folder)
    changed = {p.name for p in pngs if p.stat().st_mtime_ns != stamp[p.name]}
    assert changed and "plant_bode.png" not in changed and "nyquist_x.png" in changed


def test_filter_and_controller_bode_are_eq1_and_c_times_f(drawn, exported, small_study):
    a = exported["axis"]
    _, fig = drawn[f"filter_bode_{a}"]
    with np.load(small_study / "design_export" / "design_data.npz") as z:
        names = [str(s) for s in z["axis_names"]]
        i = names.index(a)
        C = z["controllers0_re"][i, i] + 1j * z["controllers0_im"][i, i]
    F = exported["F"]
    ok = np.isfinite(F)
    assert np.allclose(fig.line_xy("F_db")[ok, 1], 20 * np.log10(np.abs(F[ok])), atol=1e-9)
    assert np.allclose(fig.line_xy("F_deg")[ok, 1], np.degrees(np.angle(F[ok])), atol=1e-9)
    assert np.allclose(fig.line_xy("C_db")[:, 1], 20 * np.log10(np.abs(C)), atol=1e-9)
    assert np.allclose(fig.line_xy("CF_db")[ok, 1], 20 * np.log10(np.abs(C[ok] * F[ok])), atol=1e-9)


def test_plant_bode_and_error_traces_are_the_stage_data(drawn, small_study):
    with np.load(small_study / "plant.npz") as z:
        P = z["P_re"] + 1j * z["P_im"]
        f = z["P_omega"] / (2 * np.pi)
    _, bode = drawn["plant_bode"]
    for i, j in ((0, 0), (0, 1), (5, 5)):
        xy = bode.line_xy(f"mag_{i}_{j}")
        assert np.allclose(xy[:, 0], f) and np.allclose(xy[:, 1], 20 * np.log10(np.abs(P[i, j])), atol=1e-9)
    with np.load(small_study / "evaluation.npz") as z:
        e0, e1 = z["e_window"][0], z["e_steady_state"][0]
    _, et = drawn["error_time_x"]
    scale = et.data["scale"]
    assert np.allclose(et.line_xy("e_before")[:, 1], e0 * scale, rtol=1e-12)
    assert np.allclose(et.line_xy("e_after_0")[:, 1], e1 * scale, rtol=1e-12)


def test_cccp_certificates_are_the_closed_form_alpha_of_eq22(small_study, drawn):
    # The CCCP's own alpha_certified (DesignProblem.alpha_star on the full grid) is the report's
    # certificate of its final point; the largest certified mark is the solver's final alpha_ok.
    from casapeak.report.study_figures import alpha_certified

    run = read_run(small_study)
    loop = axis_loops(run)[0]
    res = loop.result["cccp"]
    assert alpha_certified(loop, res["params"]) == pytest.approx(res["alpha_certified"], rel=1e-9)
    _, fig = drawn[f"cccp_{loop.axis}"]
    marks = fig.line_xy("certified")[:, 1]
    assert marks.max() == pytest.approx(res["bracket"]["alpha_ok"], rel=1e-6)


@pytest.mark.parametrize("agreement, ok", [
    ({"within_tolerance": True, "explanation": "agree"}, True),
    ({"within_tolerance": False}, False),
    ({"verdict": "disagree: the CCCP stalled"}, False),   # a verdict in words is read, not truth-tested
    ({"verdict": "agree within the tolerance"}, True),
    ({}, None),
])
def test_design_facts_read_the_cross_check_verdict_in_any_recorded_form(agreement, ok):
    facts = design_facts({"agreement": agreement, "cccp_paper_start": {"status": "stalled_at_step_3", "alpha": 5e5}})
    assert facts["agreement_ok"] is ok
    assert facts["paper_start"]["status_text"] == "stalled before the bracket closed"
    assert facts["regime"] is None and facts["near_optimal_rho"] is None


def test_every_figure_is_shown_at_its_drawn_size_and_links_to_its_png(report_text, drawn):
    figures = re.findall(r'<figure><a href="([^"]+)"[^>]*><img [^>]*width="(\d+)" data-width-in="([\d.]+)"', report_text)
    assert len(figures) == len(drawn)
    for href, width_px, width_in in figures:
        name = Path(href).stem
        assert href == f"figures/{name}.png"
        assert int(width_px) == round(96 * drawn[name][1].size_in[0])  # 96 CSS px per inch: the drawn size
        assert float(width_in) == pytest.approx(drawn[name][1].size_in[0], rel=1e-3)


def test_constraint_margins_of_a_loop_without_filter_by_hand():
    # With F = 1 (Fn = Fd = 1) the conditions read r_m <= |G + sigma|, lambda |G| <= |1 + G|,
    # alpha |d| <= |1 + G|; at G = -0.5 + 0j, sigma = 0.9748, r_m = 0.3438 (4 dB / 20 deg):
    # 1 - 0.3438/0.4748, 1 - 0.2*0.5/0.5 = 0.8 (in the band), 1 - 1e5*2e-6/0.5 = 0.6.
    from casapeak.report.study_figures import constraint_margins

    G = np.array([-0.5 + 0j, -0.5 + 0j])
    one = np.ones(2, dtype=complex)
    m = constraint_margins(G, np.array([0.2, 0.0]), np.full(2, 2e-6), one, one, 0.9748, 0.3438, 1e5)
    assert m["circle (20)"] == pytest.approx([1 - 0.3438 / 0.4748] * 2)
    assert m["Gershgorin (21)"][0] == pytest.approx(0.8) and np.isnan(m["Gershgorin (21)"][1])  # out of band
    assert m["sensitivity (22)"] == pytest.approx([0.6, 0.6])
