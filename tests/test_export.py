"""``casapeak export``: the designed filters as sections, C99 and an FMU, each against scipy and the plant.

References: the bilinear map with prewarping of python-control (``control.sample_system(...,
'tustin', prewarp_frequency=w0)``) and of scipy (``scipy.signal.bilinear`` at ``fs' = c / 2``,
the prewarped ``c = w0 / tan(w0 T / 2)``); ``scipy.signal.sosfilt`` for the time domain;
the study's own ``verification`` stage for the plant. The paper study's filter (f0 = 6.6646 Hz,
rho = 1, eta = 1.5e-12 from ``casapeak design studies/paper.toml``) is the trap case of a
direct-form filter in single precision.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
import scipy.io
from scipy.signal import bilinear, sosfilt, tf2sos

from casapeak.cli import main
from casapeak.controllers import PeakFilter
from casapeak.export import PrecisionError, choose_realisation, export_results, filter_sections, realise
from casapeak.export.accuracy import measure, reference_signal
from casapeak.export.ccode import HEADER_NAME, SOURCE_NAME
from casapeak.export.run import VERIFY_WITHIN_POINTS

FS = 10_000.0
#: The paper study's design (results of ``casapeak design studies/paper.toml``, design.json "filters").
PAPER_FILTER = {"freq_hz": 6.66460538541935, "rho": 1.0, "eta": 1.5056473622498401e-12}
GRID = 2 * np.pi * np.geomspace(1.0, 500.0, 1000)
CC = shutil.which("cc")

HARNESS = """#include <stdio.h>
#include "casapeak_filters.h"
int main(void)
{
    casapeak_%(axis)s_state s;
    double u;
    casapeak_%(axis)s_init(&s);
    while (scanf("%%lf", &u) == 1) printf("%%.17g\\n", casapeak_%(axis)s_step(&s, u));
    return 0;
}
"""


def _prewarped_scipy_sos(p: dict) -> np.ndarray:
    """scipy's bilinear transform of eq. (1) at the prewarped rate c / 2."""
    w0 = 2 * np.pi * p["freq_hz"]
    c = w0 / np.tan(w0 / (2 * FS))
    b, a = bilinear([1, 2 * p["rho"] * w0, w0 ** 2], [1, 2 * p["eta"] * w0, w0 ** 2], fs=c / 2)
    return tf2sos(b, a)


def _run_c(folder, axis: str, u: np.ndarray, tmp_path) -> np.ndarray:
    """Compile the export's C with the harness (cc -std=c99 -Wall -Werror) and run it on ``u``."""
    (tmp_path / "main.c").write_text(HARNESS % {"axis": axis})
    exe = tmp_path / "harness"
    proc = subprocess.run([CC, "-std=c99", "-Wall", "-Werror", "-O2", f"-I{folder}", "-o", str(exe),
                           str(tmp_path / "main.c"), str(folder / SOURCE_NAME), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    out = subprocess.run([str(exe)], input="\n".join(f"{v:.17g}" for v in u), capture_output=True, text=True,
                         check=True).stdout
    return np.array(out.split(), dtype=float)


@pytest.fixture(scope="module")
def exported(small_study, tmp_path_factory):
    """The small study exported four ways (the first one verified on the plant)."""
    base = tmp_path_factory.mktemp("export")
    runs = {"double": dict(formats="sos,json,csv,c,fmu,mat", precision="double", verify=True),
            "float": dict(formats="json,c,fmu", precision="float", verify=False),
            # the small study's filter (eta 4.8e-10: a peak of ~200 dB) loses its peak in Q31, 0.48 dB on
            # the grid; the Q31 tests are of the arithmetic and the saturation, so that error is allowed
            "q31": dict(formats="json,c", precision="q31", verify=False, max_error_db=1.0),
            "loop": dict(formats="json,c", precision="float", what="loop", verify=False)}
    return {k: export_results(small_study, base / k, **kw) for k, kw in runs.items()}


# --- the discretisation ----------------------------------------------------------------------------
def test_sections_equal_python_control_and_scipy_tustin_prewarped_at_f0():
    import control

    p = PAPER_FILTER
    sec = filter_sections([p], FS)
    w0 = 2 * np.pi * p["freq_hz"]
    ref = control.sample_system(control.tf([1, 2 * p["rho"] * w0, w0 ** 2], [1, 2 * p["eta"] * w0, w0 ** 2]),
                                1 / FS, "tustin", prewarp_frequency=w0)
    num, den = sec.transfer_function_coefficients()
    np.testing.assert_allclose(num, ref.num[0][0] / ref.den[0][0][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(den, ref.den[0][0] / ref.den[0][0][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(sec.scipy_sos(), _prewarped_scipy_sos(p), rtol=0, atol=1e-12)
    # exact at f0 (what prewarping is for): the designed gain rho/eta there, to the double's resolution
    tf = sec.to_transfer_function()
    assert tf.dt == pytest.approx(1 / FS)
    np.testing.assert_allclose(tf(np.exp(1j * GRID[::50] / FS)), sec.frequency_response(GRID[::50]), rtol=1e-9)


def test_float_direct_form_is_refused_with_its_numbers_and_the_delta_operator_holds():
    p = PAPER_FILTER
    sec = filter_sections([p], FS)
    F = PeakFilter(**p).frequency_response
    with pytest.raises(PrecisionError, match=r"(?s)cannot hold.*df2t/float: largest error on the design grid 4\.\d+ dB"):
        choose_realisation(sec, F, GRID, "float", "df2t")
    r, acc, tried = choose_realisation(sec, F, GRID, "float")
    assert [t.structure for t in tried] == ["df2t", "delta"] and not tried[0].holds
    assert r.structure == "delta" and acc.holds
    # the float delta form is the exact discretisation to 1e-3 dB; the float direct form loses its peak
    assert acc.error_db - acc.exact_error_db < 1e-3
    assert tried[0].gain_at_f0_db[0]["realised"] < 100 < 200 < tried[0].gain_at_f0_db[0]["exact"]
    assert acc.max_pole_radius <= 1.0 and acc.time_error < acc.time_error_bound < 2e-6


def test_q31_coefficients_quantised_poles_inside_and_a_pole_outside_refused():
    sec = filter_sections([PAPER_FILTER], FS)
    r = realise(sec, "df2t", "q31")
    assert r.coefficients.dtype == np.int64
    np.testing.assert_array_equal(r.coefficients, np.rint(sec.sos[:, [0, 1, 2, 4, 5]] * 2 ** 30))
    assert np.all(r.pole_radii() <= 1.0)
    bad = filter_sections([PAPER_FILTER], FS)
    sos = bad.sos.copy()
    sos[0, 5] = 1.0 + 1e-6  # a2 > 1: a pole pair at |z| = 1 + 5e-7
    bad = type(bad)(sos=sos, gain=1.0, sample_rate_hz=FS, prewarp_hz=bad.prewarp_hz)
    acc = measure(realise(bad, "df2t", "double"), bad, PeakFilter(**PAPER_FILTER).frequency_response, GRID)
    assert not acc.holds and any("outside the unit circle" in s for s in acc.reasons)
    assert acc.max_pole_radius == pytest.approx(np.sqrt(1 + 1e-6), rel=1e-12)


def test_delta_operator_keeps_an_internal_model_on_or_inside_the_unit_circle():
    """eta = 0 puts the poles on the unit circle; rounding alpha1 to nearest would put about a quarter of
    these 120 cases outside (measured), the stable-side rounding none."""
    for f0 in np.geomspace(1.0, 400.0, 60):
        sec = filter_sections([{"freq_hz": f0, "rho": 0.5, "eta": 0.0}], FS)
        for precision in ("float", "double"):
            r = realise(sec, "delta", precision)
            assert r.pole_radii().max() <= 1.0, (f0, precision)
            w = 2 * np.pi * f0 * np.array([0.5, 2.0])
            np.testing.assert_allclose(r.frequency_response(w), sec.frequency_response(w), rtol=1e-5)


def test_an_integrator_stays_on_z_1_in_every_precision():
    """The auto-tuned controller of tests/plant_factory.py's 2x2 chain (casapeak init --fmu, preset auto):
    its integrator's pole, paired with a real one, rounded to |z| = 1 + 2.2e-15 before it was kept on z = 1."""
    from casapeak.controllers import PID, AxisController, LowPass, PhaseLead
    from casapeak.export import loop_sections

    ctrl = AxisController("enc_alpha", [PID(kp=153.172, ki=6382.18, kd=1.22538, derivative_filter_hz=159.155),
                                        PhaseLead(center_hz=53.0516, phase_deg=6.25396),
                                        LowPass(cutoff_hz=424.413, order=2, damping=0.7)])
    sec = loop_sections(ctrl, [dict(PAPER_FILTER, eta=0.0)], FS)
    for structure in ("df2t", "delta"):
        for precision in ("double", "float"):
            radii = realise(sec, structure, precision).pole_radii()
            # the integrator on z = 1 exactly; the peak filter's pair (eta = 0) on or just inside the circle
            assert radii.max() == 1.0 and radii[2] == 1.0 and 1.0 - radii[-1] < 1e-12, (structure, precision, radii - 1)


def test_rounding_keeps_a_pole_at_z_1_in_float_and_q31():
    """(z - 1)(z - p2) for 200 values of p2: plain rounding of a1 and a2 to float32 puts the pole outside
    the unit circle in 52 of them (measured; Q2.30 rounding keeps a1 + a2 = -1 by itself); kept on z = 1, none."""
    from casapeak.export import SecondOrderSections

    p2 = np.random.default_rng(3).uniform(0.5, 0.999, 200)
    a1 = -(1.0 + p2)
    sos = np.column_stack([np.ones(200), np.zeros(200), np.zeros(200), np.ones(200), a1, -1.0 - a1])
    for row in sos:
        sec = SecondOrderSections(sos=row[None, :], gain=1.0, sample_rate_hz=FS)
        for precision in ("float", "q31"):
            assert realise(sec, "df2t", precision).pole_radii().max() == 1.0, precision


# --- the files -------------------------------------------------------------------------------------
def test_json_csv_sos_and_mat_hold_the_prewarped_sections(exported):
    e = exported["double"]
    doc = json.loads((e.folder / "filters.json").read_text())
    for axis, entry in doc["axes"].items():
        ref = np.vstack([_prewarped_scipy_sos(p) for p in entry["filters"]])
        sos = np.array(entry["sos"])
        sos[0, :3] *= entry["gain"]
        np.testing.assert_allclose(sos, ref, rtol=0, atol=1e-9)
        assert entry["discretisation"].startswith("tustin prewarped") and entry["structure"] == "df2t"
        np.testing.assert_allclose(np.loadtxt(e.folder / f"{axis}.sos", ndmin=2), ref, rtol=0, atol=1e-9)
        mat = scipy.io.loadmat(e.folder / "casapeak_export.mat")
        np.testing.assert_allclose(mat[f"{axis}_sos"], ref, rtol=0, atol=1e-9)
        n = len(mat["axis_names"])
        assert mat["P"].shape[:2] == (n, n) and np.iscomplexobj(mat["L"])
    rows = (e.folder / "sos.csv").read_text().splitlines()
    assert rows[0] == "axis,section,b0,b1,b2,a0,a1,a2,gain" and len(rows) == 1 + sum(
        len(v["sos"]) for v in doc["axes"].values())
    assert doc["sample_rate_hz"] == FS


def test_api_gives_scipy_sos_and_a_discrete_python_control_transfer_function(exported):
    from scipy.signal import sosfreqz

    for e in exported["double"].axes.values():
        tf = e.to_transfer_function()
        w, h = sosfreqz(e.scipy_sos(), worN=GRID[::40], fs=2 * np.pi * FS)
        np.testing.assert_allclose(tf(np.exp(1j * GRID[::40] / FS)), h, rtol=1e-9)


# --- C and FMU against sosfilt -----------------------------------------------------------------------
@pytest.mark.skipif(CC is None, reason="no system C compiler (cc) to compile the exported C")
@pytest.mark.parametrize("kind", ["double", "float", "q31", "loop"])
def test_c_compiles_and_matches_sosfilt_within_the_stated_bound(exported, kind, tmp_path):
    e = exported[kind]
    for axis, ax in e.axes.items():
        u = reference_signal(ax.sections, seed=5)  # not one of the signals the bound was measured on
        y = _run_c(e.folder, axis, u, tmp_path)
        ref = sosfilt(ax.scipy_sos(), u)
        err = np.max(np.abs(y - ref)) / np.max(np.abs(ref))
        stated = json.loads((e.folder / "export.json").read_text())["axes"][axis]["accuracy"]["time_error_bound"]
        if kind == "double":
            assert err <= 1e-12 and stated == 1e-12
        else:
            # the bound export.json states is met, and the C is the emulation bit for bit
            assert 0 < err <= stated
            np.testing.assert_array_equal(y, ax.realisation.simulate(u))
        assert (e.folder / HEADER_NAME).read_text().count(f"double casapeak_{axis}_step(") == 1


@pytest.mark.skipif(CC is None, reason="no system C compiler (cc) to compile the exported C")
def test_q31_saturates_at_full_scale_as_its_emulation(exported, tmp_path):
    """A sine at f0 drives the internal model (eta ~ 0) past full scale: the output holds at the Q31 limits."""
    e = exported["q31"]
    for axis, ax in e.axes.items():
        f0 = ax.params[0]["freq_hz"]
        u = 0.4 * np.sin(2 * np.pi * f0 * np.arange(20_000) / FS)
        y = _run_c(e.folder, axis, u, tmp_path)
        np.testing.assert_array_equal(y, ax.realisation.simulate(u))
        assert y.max() == (2 ** 31 - 1) / 2 ** 31 and y.min() == -1.0
        assert np.max(np.abs(sosfilt(ax.scipy_sos(), u))) > 2.0  # in double it would have left the range


@pytest.mark.parametrize("kind", ["double", "float"])
def test_fmu_loads_in_fmpy_and_one_step_is_one_sosfilt_sample(exported, kind):
    import fmpy
    from fmpy.validation import validate_fmu

    e = exported[kind]
    fmu = e.folder / "casapeak_filters.fmu"
    assert validate_fmu(str(fmu)) == []
    axes = list(e.axes)
    u = reference_signal(e.axes[axes[0]].sections, seconds=0.3)
    t = np.arange(u.size) / FS
    sig = np.array(list(zip(t, *[u] * len(axes))), dtype=[("time", float)] + [(f"{a}_in", float) for a in axes])
    res = fmpy.simulate_fmu(str(fmu), step_size=1 / FS, stop_time=u.size / FS, input=sig,
                            output=[f"{a}_out" for a in axes], output_interval=1 / FS)
    for a in axes:
        ref = sosfilt(e.axes[a].scipy_sos(), u)
        y = res[f"{a}_out"][1:u.size + 1]  # the output after the step from t_k is y_k
        bound = 1e-12 if kind == "double" else e.axes[a].accuracy.time_error_bound
        assert np.max(np.abs(y - ref)) / np.max(np.abs(ref)) <= bound


# --- verification --------------------------------------------------------------------------------------
def test_exported_filter_verified_on_the_plant_and_by_the_conditions(exported, small_study):
    s = json.loads((exported["double"].folder / "export.json").read_text())
    design_ver = json.loads((small_study / "verification.json").read_text())
    for axis, r in s["plant"]["axes"].items():
        assert r["design_change_percent"] == design_ver["axes"][axis]["change_percent"]
        assert abs(r["difference_points"]) < 1e-3  # the same filter, realised as sections
    assert all(s["plant"]["within"].values())
    for axis, e in s["axes"].items():
        rc = e["conditions"]
        for kind in ("circle", "gershgorin"):
            assert rc["worst"][kind][0] == pytest.approx(rc["designed"]["worst"][kind][0], abs=1e-3)
        assert rc["alpha_ratio"] == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("kind", ["loop", "double"])
def test_the_block_the_scan_runs_is_the_realisation(exported, kind):
    """The state space the scan puts in its loop has the realisation's response (its gain and structure)."""
    from casapeak.controllers.statespace import discrete_response
    from casapeak.export.verify import ExportedSections, split_loop

    for ax in exported[kind].axes.values():
        r = ax.realisation
        h = discrete_response(ExportedSections(r).discretise(FS), GRID, FS)[0, 0]
        # 1e-6: at the grid point beside an undamped peak (|F| ~ 3e5) both responses divide by a
        # denominator ~1e-12 from zero, and rounding there is amplified accordingly
        np.testing.assert_allclose(h, r.frequency_response(GRID), rtol=1e-6)
        c_part, f_part = split_loop(r, ax.sections.filter_sections)
        np.testing.assert_allclose(c_part.frequency_response(GRID) * f_part.frequency_response(GRID), h, rtol=1e-6)
    with pytest.raises(Exception, match="runs at 10000 Hz; the loop runs at 5000 Hz"):
        ExportedSections(r).discretise(FS / 2)


def test_plant_scan_runs_the_exported_coefficients(small_study):
    """A filter exported 10 % off its frequency fails the 0.5-point check on the plant: the scan runs what it
    is given (the wide rho = 1 filter moves the change by about 1.6 points)."""
    import tomllib

    from casapeak import config as config_io
    from casapeak.export.verify import ExportedSections, verify_exported_on_plant

    params = json.loads((small_study / "design.json").read_text())["filters"]
    off = {a: [dict(p, freq_hz=1.1 * p["freq_hz"]) for p in ps] for a, ps in params.items()}
    config = config_io.validate(tomllib.loads((small_study / "config.toml").read_text()))
    filters = {a: [ExportedSections(realise(filter_sections(ps, FS), "df2t", "double"))] for a, ps in off.items()}
    res = verify_exported_on_plant(small_study, config, filters)
    axis = next(iter(params))
    assert abs(res["axes"][axis]["difference_points"]) > VERIFY_WITHIN_POINTS


# --- the command line --------------------------------------------------------------------------------
def test_cli_exports_and_refuses_a_precision_that_cannot_hold_the_filter(small_study, tmp_path, capsys):
    assert main(["export", str(small_study), "--out", str(tmp_path / "E"), "--format", "sos,json",
                 "--no-verify"]) == 0
    assert (tmp_path / "E" / "filters.json").is_file() and (tmp_path / "E" / "export.md").is_file()
    assert "df2t/double" in capsys.readouterr().out
    assert main(["export", str(small_study), "--out", str(tmp_path / "F"), "--precision", "float",
                 "--structure", "df2t", "--no-verify"]) == 2
    err = capsys.readouterr().err
    assert "cannot hold" in err and " dB" in err and "exact discretisation" in err
    assert main(["export", str(small_study), "--out", str(tmp_path / "G"), "--format", "pdf"]) == 2
    assert "expected a comma-separated list" in capsys.readouterr().err
