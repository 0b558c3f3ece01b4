"""Figures and the comparison-report writer: files, sizes, content, escaping, bad input.

The synthetic data are analytic: the loop L = k e^{-s tau} (1 + s/w_z) / (s^2 (1 + s/p)) (a
double integrator with a lead controller and delay, crossover near 40 Hz), the peak filter of
paper eq. (1), S = 1/(1 + L), and sines for the error records.
"""

import base64
import io
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from urllib.parse import unquote

import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest

from casapeak.exceptions import DataError, DimensionError, ResultsError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.report import Report
from casapeak.report import plots as P
from casapeak.report.document import format_value

DPI = 100  # small files for speed; pixel size = figsize_in * dpi is what is checked

# Paper eqs. (2)-(3) for 4 dB and 20 deg: sigma = 0.9748, r_m = 0.3438.
GM = 10 ** (4 / 20)
PM = np.radians(20.0)
SIGMA = (GM**2 - 1) / (2 * GM * (GM * np.cos(PM) - 1))
R_M = ((GM - 1) ** 2 + 2 * GM * (1 - np.cos(PM))) / (2 * GM * (GM * np.cos(PM) - 1))


@pytest.fixture(scope="module")
def loop():
    w = paper_grid_rad_s(300)
    f = w / (2 * np.pi)
    s = 1j * w
    k, tau, p, wz = (2 * np.pi * 25) ** 2, 3e-4, 2 * np.pi * 400, 2 * np.pi * 12
    L0 = k * (1 + s / wz) / (s**2 * (1 + s / p)) * np.exp(-s * tau)
    w0, rho, eta = 2 * np.pi * 6.67, 0.0065, 1e-4
    F = (s**2 + 2 * rho * w0 * s + w0**2) / (s**2 + 2 * eta * w0 * s + w0**2)
    L1 = L0 * F
    fc = f[np.argmin(np.abs(np.abs(L0) - 1))]
    band = (f >= fc / 2) & (f < 2 * fc)
    d = 1 / (1 + ((f - 6.67) / 0.3) ** 2) + 0.01
    return dict(w=w, f=f, L0=L0, L1=L1, band=band, d=d)


def read_png(path: Path, width_px: int, height_px: int) -> np.ndarray:
    """Read back with matplotlib and check size; the pixel size is figsize * dpi by construction."""
    assert path.is_file() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.shape[:2] == (height_px, width_px)
    # not blank: a white canvas with nothing drawn would have a single colour
    assert np.ptp(img[..., :3]) > 0.5
    return img


def run_quietly(fn, *args, **kwargs):
    """Call fn and assert that it raises no warning of any kind and leaves rcParams untouched."""
    before = dict(matplotlib.rcParams)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    assert [str(w.message) for w in caught] == []
    assert dict(matplotlib.rcParams) == before
    return out


# --- helpers with known answers ---------------------------------------------------------------
@pytest.mark.parametrize("value, unit, factor, shown", [
    (4.65e-6, "m", 1e6, "µm"),      # paper Table 1, e_x without filter
    (8.48e-7, "rad", 1e9, "nrad"),  # paper Table 1, e_theta_z
    (1e-6, "m", 1e6, "µm"),         # exactly one micrometre stays in µm
    (2.5e-3, "m", 1e3, "mm"),
    (3.0, "m", 1.0, "m"),
    (0.0, "m", 1.0, "m"),
    (4.467e-5, "mm", 1e6, "nm"),    # an output declared in mm: 44.67 nm, never "nmm"
    (2.0, "mm", 1.0, "mm"),         # 2 mm = 2e-3 m: stays in mm
    (5e-4, "mrad", 1e6, "nrad"),    # 5e-4 mrad = 5e-7 rad = 500 nrad
    (2e-6, "N", 1e6, "µN"),
])
def test_si_scale_known_prefixes(value, unit, factor, shown):
    # Known answer: SI prefixes (BIPM), chosen so that the scaled value is in [1, 1000).
    got_factor, got_unit = P.si_scale(value, unit)
    assert got_unit == shown
    assert got_factor == pytest.approx(factor, rel=1e-12)


def test_margin_circle_passes_through_minus_one_over_g_and_the_phase_margin_point():
    # Known answer (paper eqs. 2-3): the circle passes through -1/g and e^{j(pi + phi)}.
    assert SIGMA == pytest.approx(0.9748, abs=5e-5) and R_M == pytest.approx(0.3438, abs=5e-5)
    on_circle = np.array([-1 / GM, np.exp(1j * (np.pi + PM))])
    assert np.allclose(P.margin_circle_distance(on_circle, SIGMA, R_M), 0.0, atol=1e-12)
    assert P.margin_circle_distance(-1.0 + 0j, SIGMA, R_M) == pytest.approx(abs(SIGMA - 1) - R_M)


def test_worst_index_ignores_nan_and_takes_first_tie():
    v = np.array([np.nan, 1.0, 3.0, 3.0, -2.0])
    assert P.worst_index(v) == 2
    assert P.worst_index(v, largest=False) == 4


def test_near_optimal_range_of_an_analytic_profile():
    # alpha = A (1 - (ln(rho/rho0)/w)^2) is within 1 % of A exactly where |ln(rho/rho0)| <= 0.1 w.
    rho0, w, A = 6.5e-3, 2.0, 9.4e5
    rho = np.logspace(-5, 0, 2001)
    alpha = A * (1 - (np.log(rho / rho0) / w) ** 2)
    alpha[alpha < 0] = np.nan
    lo, hi = P.near_optimal_range(rho, alpha, 0.01)
    step = np.log(rho[1] / rho[0])
    assert abs(np.log(lo) - (np.log(rho0) - 0.1 * w)) <= step
    assert abs(np.log(hi) - (np.log(rho0) + 0.1 * w)) <= step
    with pytest.raises(DataError, match="fraction"):
        P.near_optimal_range(rho, alpha, 1.5)


def test_gershgorin_union_is_shaded_uniformly_where_circles_overlap(tmp_path):
    # Known behaviour: Agg fills with the non-zero winding rule, so two overlapping circles of one
    # counter-clockwise compound path get the same shade in the overlap as outside it.
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch

    fig = Figure(figsize=(2, 2), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_xlim(-2, 2)
    ax.set_ylim(-2, 2)
    ax.axis("off")
    path = P._circles_path(np.array([-0.3 + 0j, 0.3 + 0j]), np.array([1.0, 1.0]))
    ax.add_patch(PathPatch(path, facecolor="blue", edgecolor="none", alpha=0.3))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    buf.seek(0)
    img = mpimg.imread(buf)
    overlap, left_only, outside = img[100, 100, :3], img[100, 40, :3], img[5, 5, :3]
    assert np.allclose(overlap, left_only, atol=1 / 255)
    assert not np.allclose(overlap, outside, atol=0.05)


# --- each figure ------------------------------------------------------------------------------
def test_nyquist_writes_png_with_margin_circle_and_bands(tmp_path, loop):
    L0, L1, band = loop["L0"], loop["L1"], loop["band"]
    rg0, rg1 = 0.1 * np.abs(L0), 0.1 * np.abs(L1)
    out = run_quietly(P.nyquist_margins, tmp_path / "nyq.png", L0, L1, SIGMA, R_M, rg0, rg1, band,
                      freq_hz=loop["f"], dpi=DPI, figsize_in=(4.8, 9.2))
    img = read_png(out, 480, 920)
    # the critical point -1 is drawn as a pure red "+": such pixels must exist
    red = (img[..., 0] > 0.9) & (img[..., 1] < 0.15) & (img[..., 2] < 0.15)
    assert red.sum() > 10


def test_nyquist_without_before_curve_and_bad_input(tmp_path, loop):
    L1 = loop["L1"]
    read_png(run_quietly(P.nyquist_margins, tmp_path / "a.png", None, L1, SIGMA, R_M, dpi=DPI,
                         figsize_in=(4, 7)), 400, 700)
    with pytest.raises(DimensionError, match="300"):
        P.nyquist_margins(tmp_path / "b.png", L1[:-1], L1, SIGMA, R_M)
    with pytest.raises(DataError, match="0 finite points"):
        P.nyquist_margins(tmp_path / "b.png", None, np.full(L1.size, np.nan + 0j), SIGMA, R_M)
    with pytest.raises(DataError, match="must be real"):
        P.nyquist_margins(tmp_path / "b.png", None, L1, SIGMA, R_M, None, L1)
    with pytest.raises(DataError, match="r_m > 0"):
        P.nyquist_margins(tmp_path / "b.png", None, L1, SIGMA, -1.0)
    with pytest.raises(DataError, match=r"\.png"):
        P.nyquist_margins(tmp_path / "b.svg", None, L1, SIGMA, R_M)
    with pytest.raises(DimensionError, match="band_mask"):
        P.nyquist_margins(tmp_path / "b.png", None, L1, SIGMA, R_M, None, 0.1 * np.abs(L1), np.ones(5, bool))
    assert not (tmp_path / "b.png").exists()


def test_sensitivity_vs_weight(tmp_path, loop):
    S0, S1 = 1 / (1 + loop["L0"]), 1 / (1 + loop["L1"])
    W = 50.0 * loop["d"]
    W[0] = 0.0  # a zero weight (1/|W| infinite) must simply not be drawn
    out = run_quietly(P.sensitivity_vs_weight, tmp_path / "s.png", loop["f"], S0, S1, W, dpi=DPI,
                      figsize_in=(4.8, 3.6))
    read_png(out, 480, 360)
    with pytest.raises(DataError, match="non-negative"):
        P.sensitivity_vs_weight(tmp_path / "s2.png", loop["f"], S0, S1, -np.abs(W))
    with pytest.raises(DataError, match="increasing"):
        P.sensitivity_vs_weight(tmp_path / "s2.png", loop["f"][::-1], S0, S1, W)


def test_error_time_with_several_after_curves(tmp_path):
    t = np.arange(0.0, 3.0, 2e-4)
    e0 = 2.3e-6 * np.sin(2 * np.pi * 6.67 * t) + 2e-7 * np.sin(2 * np.pi * 60 * t)
    e1 = 0.63 * e0
    out = run_quietly(P.error_time, tmp_path / "e.png", t, e0, {"eq. (30)": e1, "time domain": 1.02 * e1},
                      window=(1.0, 2.0), dpi=DPI, figsize_in=(4.8, 3.4))
    read_png(out, 480, 340)
    read_png(run_quietly(P.error_time, tmp_path / "e2.png", t, e0, e1, unit="rad", axis_name="theta_z", dpi=DPI,
                         figsize_in=(4, 3)), 400, 300)
    # user text in the axis name cannot break mathtext (a stray '$' would raise at draw time)
    read_png(run_quietly(P.error_time, tmp_path / "e4.png", t, e0, e1, axis_name="y$^{", dpi=DPI,
                         figsize_in=(4, 3)), 400, 300)
    assert P._math_sub("e", "theta_z") == "e_{\\theta_{z}}"
    with pytest.raises(DataError, match="holds 0 samples"):
        P.error_time(tmp_path / "e3.png", t, e0, e1, window=(5.0, 6.0))
    with pytest.raises(DimensionError, match="e_after"):
        P.error_time(tmp_path / "e3.png", t, e0, {"x": e1[:-1]})


def test_error_spectrum_psd_and_amplitude(tmp_path):
    dt = 2e-4
    t = np.arange(0.0, 2.0, dt)
    e0 = 2.3e-6 * np.sin(2 * np.pi * 6.67 * t) + 1e-9
    f = np.fft.rfftfreq(t.size, dt)  # includes DC, which a log axis must leave out
    psd0 = 2 * dt / t.size * np.abs(np.fft.rfft(e0)) ** 2
    out = run_quietly(P.error_spectrum, tmp_path / "p.png", f, {"without": psd0, "with": 0.4 * psd0},
                      mark_hz=6.67, dpi=DPI, figsize_in=(4.8, 3.4))
    read_png(out, 480, 340)
    amp = np.fft.rfft(e0) * 2 / t.size  # complex amplitude spectrum: drawn as its modulus
    read_png(run_quietly(P.error_spectrum, tmp_path / "a.png", f, {"e_x": amp}, psd=False, dpi=DPI,
                         figsize_in=(4, 3)), 400, 300)
    with pytest.raises(DataError, match="non-empty dict"):
        P.error_spectrum(tmp_path / "p2.png", f, {})


def test_bode_matrix_square_and_truncated(tmp_path):
    w = paper_grid_rad_s(150)
    rng = np.random.default_rng(1)
    A = -np.diag(rng.uniform(10, 100, 3))
    B, C = rng.normal(size=(3, 3)), np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    frd = FRD.from_state_space(A, B, C, np.zeros((3, 3)), w, inputs=["x", "y", "z"], outputs=["X", "Y", "Z"])
    # size from the layout rule: width = 1.5 n + 0.9 in, height = 1.1 n + 2.9 in
    out = run_quietly(P.bode_matrix, tmp_path / "b.png", frd, max_axes=2, dpi=DPI)
    read_png(out, round((1.5 * 2 + 0.9) * DPI), round((1.1 * 2 + 2.9) * DPI))
    out = run_quietly(P.bode_matrix, tmp_path / "b3.png", frd, dpi=DPI)
    read_png(out, round((1.5 * 3 + 0.9) * DPI), round((1.1 * 3 + 2.9) * DPI))
    # a diagonal FRD (decentralised controllers) has exact zeros off the diagonal: no log10(0) warning
    diag = FRD.diagonal(w, [frd[0, 0], frd[1, 1]])
    read_png(run_quietly(P.bode_matrix, tmp_path / "bd.png", diag, dpi=DPI),
             round((1.5 * 2 + 0.9) * DPI), round((1.1 * 2 + 2.9) * DPI))
    with pytest.raises(DataError, match="FRD"):
        P.bode_matrix(tmp_path / "b4.png", frd.response)
    with pytest.raises(DataError, match="max_axes"):
        P.bode_matrix(tmp_path / "b4.png", frd, max_axes=0)


def test_alpha_profile_with_band_and_markers(tmp_path):
    rho = np.logspace(-4, -1, 40)
    alpha = 9.4e5 * (1 - (np.log(rho / 6.5e-3) / 3) ** 2)
    alpha[alpha <= 0] = np.nan
    marks = {"NLP (IPOPT)": (6.5e-3, 9.41e5), "CCCP": (6.1e-3, 9.3e5)}
    out = run_quietly(P.alpha_profile, tmp_path / "a.png", rho, alpha, 0.01, marks, dpi=DPI, figsize_in=(4.8, 3.4))
    read_png(out, 480, 340)
    read_png(run_quietly(P.alpha_profile, tmp_path / "a2.png", rho, alpha, (5e-3, 8e-3), dpi=DPI,
                         figsize_in=(4, 3)), 400, 300)
    with pytest.raises(DataError, match="NaN everywhere"):
        P.alpha_profile(tmp_path / "a3.png", rho, np.full(rho.size, np.nan))
    with pytest.raises(DataError, match="markers"):
        P.alpha_profile(tmp_path / "a3.png", rho, alpha, markers={"bad": (1.0,)})


def test_cccp_history_with_and_without_recorded_bracket(tmp_path):
    lo, hi = 1e5, 1e7
    steps, rebuilt = [], []
    for _ in range(6):
        a = np.sqrt(lo * hi)
        ok = a < 9.4e5
        lo, hi = (a, hi) if ok else (lo, a)
        rho_it = list(1e-6 * np.logspace(0, 3.8, 4))
        steps.append(dict(alpha=a, feasible=ok, alpha_lo=lo, alpha_hi=hi, rho=rho_it, eta=[0.0] * 4))
        rebuilt.append(dict(alpha=a, feasible=ok, rho=rho_it, eta=[0.0] * 4))
    read_png(run_quietly(P.cccp_history, tmp_path / "c.png", steps, dpi=DPI, figsize_in=(4.8, 7.2)), 480, 720)
    read_png(run_quietly(P.cccp_history, tmp_path / "c2.png", rebuilt, bracket=(1e5, 1e7), dpi=DPI,
                         figsize_in=(4.8, 7.2)), 480, 720)
    with pytest.raises(DataError, match="bracket"):
        P.cccp_history(tmp_path / "c3.png", rebuilt)
    with pytest.raises(DataError, match="'alpha' and 'feasible'"):
        P.cccp_history(tmp_path / "c3.png", [{"rho": [1.0]}])


def test_margin_map_single_and_per_solution(tmp_path, loop):
    f, L1, band = loop["f"], loop["L1"], loop["band"]
    circle = P.margin_circle_distance(L1, SIGMA, R_M)
    gersh = np.where(band, np.abs(L1 + 1) - 0.1 * np.abs(L1), np.nan)  # NaN where the band is off
    weight = np.abs(1 + L1) - 20.0 * loop["d"]  # violated near 6.67 Hz on purpose: shaded red side
    single = {"circle (20)": circle, "Gershgorin (21)": gersh, "weight (22)": weight}
    read_png(run_quietly(P.margin_map, tmp_path / "m.png", f, single, dpi=DPI, panel_in=(4.8, 2.2)),
             480, round((2.2 * 3 + 0.5) * DPI))
    per = {"NLP": single, "CCCP": {"circle (20)": circle * 1.01, "weight (22)": weight}}
    read_png(run_quietly(P.margin_map, tmp_path / "m2.png", f, per, dpi=DPI, panel_in=(4.8, 2.2)),
             480, round((2.2 * 3 + 0.5) * DPI))
    with pytest.raises(DataError, match="mixed"):
        P.margin_map(tmp_path / "m3.png", f, {"NLP": single, "circle": circle})


def test_figure_in_unwritable_folder_raises_results_error(tmp_path, loop):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ResultsError, match="cannot write"):
        P.sensitivity_vs_weight(blocker / "s.png", loop["f"], None, 1 / (1 + loop["L1"]), loop["d"], dpi=DPI)


# --- the report -------------------------------------------------------------------------------
@pytest.mark.parametrize("value, text", [
    (4.65e-6, "4.65e-06"), (941113.0, "9.411e+05"), (np.float64(0.0065), "0.0065"), (7, "7"),
    (np.int64(-3), "-3"), (True, "yes"), (None, "—"), (float("nan"), "nan"), (1 - 2j, "1-2j"),
])
def test_format_value(value, text):
    # Known answers: Python's format spec '.4g' (PEP 3101) for floats, exact ints.
    assert format_value(value) == text


@pytest.fixture()
def report_with_figure(tmp_path, loop):
    fig_dir = tmp_path / "run" / "figures"
    png = P.sensitivity_vs_weight(fig_dir / "sens x.png", loop["f"], 1 / (1 + loop["L0"]), 1 / (1 + loop["L1"]),
                                  50 * loop["d"], dpi=DPI, figsize_in=(4, 3))
    rep = Report("Design run <x axis> & checks")
    rep.heading("Solvers side by side", 2)
    rep.paragraph("User note: <script>alert('x')</script> & done")
    rep.table(["solver", "alpha", "rho", "eta", "converged"],
              [["NLP (IPOPT)", 941113.0, 0.0065, 0.0, True], ["CCCP | bisection", 938000.5, 0.00648, 1e-12, False]],
              caption="Both solvers")
    rep.table(["axis", "w/o F [m]", "w/ F [m]"], [["x", 4.65e-6, 2.93e-6], ["y", 8.74e-7, 8.85e-7]],
              caption="Table-1 rows", floatfmt=".3e")
    rep.figure(png, "Sensitivity against 1/|W_S|")
    rep.code("[design]\nalpha = [1e5, 1e7]\n```nested fence```", language="toml")
    rep.key_values({"fmu_sha256": "ab12", "rho_min": 1e-6, "versions": {"casadi": "3.8.2"}}, caption="Provenance")
    return rep, png, tmp_path / "run"


def test_markdown_report_has_numbers_relative_links_and_escaping(report_with_figure):
    rep, png, run = report_with_figure
    md_path = rep.write_markdown(run / "report.md")
    md = md_path.read_text(encoding="utf-8")
    for number in ("9.411e+05", "0.0065", "9.38e+05", "0.00648", "4.650e-06", "2.930e-06", "8.850e-07"):
        assert number in md
    assert "**Table 1.** Both solvers" in md and "**Table 2.** Table-1 rows" in md
    assert "CCCP \\| bisection" in md  # a pipe inside a cell must not split it
    link = re.search(r"!\[[^\]]*\]\(([^)]+)\)", md).group(1)
    assert link == "figures/sens%20x.png"  # relative, URL-encoded
    assert (md_path.parent / unquote(link)).resolve() == png.resolve()
    # no '<' survives, so no tag can open (CommonMark raw HTML starts with '<')
    assert "<" not in md.replace("&lt;", "") and "&lt;script>alert('x')&lt;/script> &amp; done" in md
    assert "````toml" in md  # the fence is longer than the backtick run inside the code
    assert "| fmu\\_sha256 | ab12 |" in md and '{"casadi": "3.8.2"}' in md


def test_html_report_is_self_contained_well_formed_and_escaped(report_with_figure):
    rep, png, run = report_with_figure
    html_path = rep.write_html(run / "report.html")
    text = html_path.read_text(encoding="utf-8")
    assert "<script" not in text.lower()
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;" in text
    # well-formed XML once the doctype is dropped: an independent check of the tag structure
    root = ET.fromstring(text.replace("<!DOCTYPE html>", "", 1))
    assert root.find("head/title").text == "Design run <x axis> & checks"
    imgs = root.findall(".//img")
    assert len(imgs) == 1
    src = imgs[0].get("src")
    assert src.startswith("data:image/png;base64,")
    assert base64.b64decode(src.split(",", 1)[1]) == png.read_bytes()
    cells = [td.text for td in root.iter("td")]
    for number in ("9.411e+05", "0.0065", "9.38e+05", "yes", "no", "4.650e-06", "8.740e-07"):
        assert number in cells
    assert "src=\"figures" not in text  # nothing refers to files outside the document
    assert root.find(".//figcaption").text == "Figure 1. Sensitivity against 1/|W_S|"


def test_report_bad_input(tmp_path, report_with_figure):
    rep, png, run = report_with_figure
    with pytest.raises(DataError, match="do not have 2 cells"):
        rep.table(["a", "b"], [[1, 2], [3]])
    with pytest.raises(DataError, match="level"):
        rep.heading("x", 7)
    with pytest.raises(DataError, match="floatfmt"):
        rep.table(["a"], [[1.0]], floatfmt="%d")
    with pytest.raises(ResultsError, match="does not exist"):
        rep.figure(tmp_path / "missing.png", "nothing")
    with pytest.raises(DataError, match="title"):
        Report("  ")
    png.unlink()  # a figure that vanished before writing: an error, and no half report left behind
    with pytest.raises(ResultsError, match="disappeared"):
        rep.write_html(run / "late.html")
    assert not (run / "late.html").exists()


def test_markdown_escapes_emphasis_links_and_block_markers():
    rep = Report("t")
    rep.paragraph("alpha_min * 2 [link](http://x)\n# not a heading\n1. not a list")
    md = rep.to_markdown()
    # CommonMark: a backslash before ASCII punctuation makes it literal
    assert "alpha\\_min \\* 2 \\[link\\](http://x)" in md
    assert "\n\\# not a heading\n" in md and "\n1\\. not a list" in md


def test_nyquist_and_sensitivity_with_an_undamped_filter_exactly_on_a_grid_point(tmp_path):
    # eta = 0 and w0 on the grid: F (eq. 1) has a pole on the axis, L = inf there, S = 0.
    f = np.linspace(1.0, 50.0, 99)
    w, f0 = 2 * np.pi * f, 6.0
    assert np.any(f == f0)
    s, w0, rho = 1j * w, 2 * np.pi * f0, 0.0065
    L0 = (2 * np.pi * 20) ** 2 * (1 + s / (2 * np.pi * 8)) / s**2
    with np.errstate(divide="ignore", invalid="ignore"):
        L1 = L0 * (s**2 + 2 * rho * w0 * s + w0**2) / (s**2 + w0**2)
        S1 = 1 / (1 + L1)
    assert np.sum(~np.isfinite(L1)) == 1
    S1_nan = S1.copy()  # 1/(1 + (inf+nanj)) is NaN in numpy: "no value", not drawn
    S1[~np.isfinite(S1)] = 0.0  # the limit of 1/(1+L) as L -> inf
    read_png(run_quietly(P.nyquist_margins, tmp_path / "n.png", L0, L1, SIGMA, R_M, dpi=DPI, figsize_in=(4, 7)),
             400, 700)
    read_png(run_quietly(P.sensitivity_vs_weight, tmp_path / "s.png", f, 1 / (1 + L0), S1, np.ones(f.size),
                         dpi=DPI, figsize_in=(4, 3)), 400, 300)
    assert np.sum(np.isnan(S1_nan)) == 1
    read_png(run_quietly(P.sensitivity_vs_weight, tmp_path / "s2.png", f, 1 / (1 + L0), S1_nan,
                         np.ones(f.size), dpi=DPI, figsize_in=(4, 3)), 400, 300)
    with pytest.raises(DataError, match="non-finite"):
        P.sensitivity_vs_weight(tmp_path / "s3.png", f, None, np.full(f.size, np.inf), np.ones(f.size))


def test_cccp_history_accepts_flat_per_iterate_records(tmp_path):
    # The design package records one dict per CCCP iterate with its bisection step; rho/eta come
    # from the problem coordinates q through a caller-given function.
    records = []
    for step, (alpha, n_it, ok) in enumerate([(1e5, 1, True), (1e7, 3, False), (1e6, 2, True)]):
        for it in range(n_it):
            records.append({"alpha": alpha, "bisection_step": step, "iteration": it,
                            "q": [1e-6 * 10 ** (it + step), 0.0, 41.9], "feasible": ok and it == n_it - 1})
    groups = P._group_flat_records(records, lambda r: (r["q"][0], r["q"][1] * 1e-9))
    assert [g["alpha"] for g in groups] == [1e5, 1e7, 1e6]
    assert [g["feasible"] for g in groups] == [True, False, True]
    assert [len(g["rho"]) for g in groups] == [1, 3, 2]
    out = run_quietly(P.cccp_history, tmp_path / "c.png", records,
                      bracket={"alpha_min": 1e5, "alpha_max": 1e7, "alpha_ok": 1e6, "alpha_ng": 1e7},
                      params_of=lambda r: (r["q"][0], r["q"][1] * 1e-9), dpi=DPI, figsize_in=(4.8, 7.2))
    read_png(out, 480, 720)


def test_rebuild_bracket_from_verdicts_and_from_geometric_midpoints():
    # Hand-worked bisection: the test at 1e7 fails but a certificate lifts alpha_ok to 4e6; the next
    # geometric midpoint sqrt(4e6 * 1e7) reveals it: alpha_ok = a^2 / alpha_ng = 4e6.
    a2 = np.sqrt(4e6 * 1e7)
    a3 = np.sqrt(4e6 * a2)
    alphas, ok = [1e5, 1e7, a2, a3], [True, False, False, True]
    plain = P.rebuild_bracket(alphas, ok, 1e5, 1e7)
    assert np.allclose(plain, [[1e5, 1e7], [1e5, 1e7], [1e5, a2], [a3, a2]])
    geo = P.rebuild_bracket(alphas, ok, 1e5, 1e7, midpoint="geometric")
    assert np.allclose(geo, [[1e5, 1e7], [4e6, 1e7], [4e6, a2], [a3, a2]])
    # arithmetic midpoints: (ok + ng) / 2 -> ok = 2a - ng
    m2 = (4e6 + 1e7) / 2
    ari = P.rebuild_bracket([1e5, 1e7, m2], [True, False, False], 1e5, 1e7, midpoint="arithmetic")
    assert np.allclose(ari, [[1e5, 1e7], [4e6, 1e7], [4e6, m2]])
    # widening: alpha_max = 1e7 feasible, then 1e8 tested and infeasible -> bracket [1e7, 1e8]
    wid = P.rebuild_bracket([1e5, 1e7, 1e8], [True, True, False], 1e5, 1e7)
    assert np.allclose(wid, [[1e5, 1e7], [1e7, 1e7], [1e7, 1e8]])
    with pytest.raises(DataError, match="midpoint"):
        P.rebuild_bracket(alphas, ok, 1e5, 1e7, midpoint="golden")


@pytest.mark.parametrize("value, unit, digits, text", [
    (6.664544471020583, "Hz", 4, "6.665 Hz"),       # f0 of the shipped study: one way everywhere
    (1.3369072468332605e-05, "m", 4, "13.37 µm"),  # SI prefix for lengths (BIPM)
    (8.48e-7, "rad", 3, "848 nrad"),                # paper Table 1, theta_z
    (0.30000000000000004, "m", 4, "300 mm"),        # float noise of 0.1 + 0.2 does not show
    (0.30000000000000004, "", 4, "0.3"),
    (-0.0001, "dB", 3, "-1e-4 dB"),                 # small but not zero: keeps its sign
    (-4e-9, "dB", 2, "-4e-9 dB"),
    (-0.0004, "dB", 1, "-4e-4 dB"),
    (680163.3351609223, "", 6, "680163"),
    (941113.0, "", 4, "941100"),
    (1e-12, "", 4, "1e-12"),
    (48.09438, "deg", 3, "48.1 deg"),
    (12, "", 4, "12"), (True, "", 4, "yes"), (None, "Hz", 4, "—"), (float("nan"), "", 4, "n/a"),
])
def test_number_formatter_known_answers(value, unit, digits, text):
    from casapeak.report.numbers import number

    assert number(value, unit, digits) == text


def test_number_formatter_never_writes_a_signed_zero():
    # -0.0004 dB at one significant digit in fixed notation would be "-0.000": it must be "0"
    # or keep its magnitude; any value that rounds to zero at the precision is "0".
    from casapeak.report.numbers import number, percent

    assert number(-0.0, "dB") == "0 dB"
    assert number(-1e-300, "", 3) != "-0"
    assert percent(4.65e-6, 4.65e-6) == "0 %"
    assert percent(0.0, 1.0) == "—"


def test_frd_command_adds_the_study_loop_delay_by_default_and_says_so(tmp_path, capsys):
    # The study's plant FRD carries casapeak.loop.LOOP_DELAY_S (150 us); `casapeak frd` must too:
    # its default response is the undelayed one times e^{-j w tau} (known answer of a pure delay).
    from casapeak.cli import main
    from casapeak.config import SHIPPED_STAGE_FMU
    from casapeak.loop import LOOP_DELAY_S

    with pytest.raises(SystemExit):
        main(["frd", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"default {LOOP_DELAY_S * 1e6:g} us" in help_text and "LOOP_DELAY_S" in help_text
    common = [str(SHIPPED_STAGE_FMU), "--trusted", "--n", "40", "--inputs", "F_x", "--outputs", "x"]
    assert main(["frd", *common, "--out", str(tmp_path / "d.npz")]) == 0
    assert main(["frd", *common, "--out", str(tmp_path / "z.npz"), "--delay-s", "0"]) == 0
    delayed, plain = FRD.load(tmp_path / "d.npz"), FRD.load(tmp_path / "z.npz")
    ratio = delayed.response[0, 0] / plain.response[0, 0]
    assert np.allclose(ratio, np.exp(-1j * plain.omega * LOOP_DELAY_S), rtol=1e-9, atol=1e-12)


def test_summary_and_key_values_are_kv_tables_in_html():
    # summary: a box with its caption as heading; key_values: a table with a <caption>.
    rep = Report("kv")
    rep.summary([("alpha", "9.4e5"), ("status <ok>", "yes")], caption="At a glance")
    rep.key_values({"rho": 0.0065}, caption="Design & run")
    rep.key_values({"n": 3})
    root = ET.fromstring(rep.to_html().replace("<!DOCTYPE html>", "", 1))
    box = root.find(".//div[@class='summary']")
    assert box.find("h2").text == "At a glance"
    assert [(tr.find("th").text, tr.find("td").text) for tr in box.iter("tr")] == [
        ("alpha", "9.4e5"), ("status <ok>", "yes")]
    plain = [t for t in root.iter("table") if t not in list(box.iter("table"))]
    assert [t.get("class") for t in plain] == ["kv", "kv"]
    assert plain[0].find("caption").text == "Design & run" and plain[1].find("caption") is None
    assert [(tr.find("th").text, tr.find("td").text) for t in plain for tr in t.iter("tr")] == [
        ("rho", "0.0065"), ("n", "3")]


def test_joint_filters_table_shows_both_sets_measured_on_the_plant():
    """The report's table of ``controllers.designed_window_lines = "joint"``: per axis the design
    stage's filters and the joint problem's, each with its error measured on the FMU and its change
    (verification.json), which was lower, and the dense grid's verdict; nothing without them."""
    from types import SimpleNamespace

    from casapeak.report.study_report import _joint_table

    tables = []
    rep = SimpleNamespace(table=lambda headers, rows, caption: tables.append((headers, rows, caption)))
    ver = {"axes": {"x_load": {"p2p_without": 1.5595e-06, "change_percent": -87.05}},
           "filters": {"x_load": [{"freq_hz": 5.0176, "rho": 0.452, "eta": 1e-9}]},
           "joint_filters": {"x_load": {"answer": "ipopt_fixed", "filters": [{"freq_hz": 5.0176, "rho": 0.3068,
                                                                             "eta": 1e-9}],
                                        "p2p_with": 1.2498e-07, "change_percent": -91.99,
                                        "design_stage_p2p_with": 2.0190e-07, "p2p_without": 1.5595e-06,
                                        "lower": "joint", "predicted_window_p2p": 1.2621e-07,
                                        "dense_check": {"holds": True}}}}
    _joint_table(rep, SimpleNamespace(verification=ver))
    (headers, rows, caption), = tables
    text = " ".join(str(c) for row in rows for c in row)
    assert len(rows) == 2 and "rho 0.452" in text and "rho 0.307" in text
    assert "-87.05 %" in text and "-91.99 %" in text
    assert "lower: joint" in text and "dense grid: hold" in text
    tables.clear()
    _joint_table(rep, SimpleNamespace(verification={"axes": {}}))
    assert tables == []
