"""Measured data instead of an FMU: FRD, error-record and controller files, the export of a run, and
the design from the files against the design from the same run's arrays.

References: the exact linear stage model (``fmus.stage_model.linear_model``, evaluated with the
loop delay) and the hand-tuned preset (``default_stage_controllers``) for the shipped data set;
python-control's ``FRD`` and ``sample_system`` (Tustin) for the python-control and discrete
formats; the in-memory arrays of one reduced scan for the design comparison.
"""

import json
import math
import tomllib

import control
import numpy as np
import pytest

from casapeak.controllers import PID, AxisController, LowPass, default_stage_controllers
from casapeak.controllers import statespace
from casapeak.design import design_axis, problem_from_scan
from casapeak.exceptions import DataError, MeasuredDataError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.loop import LOOP_DELAY_S
from casapeak.measured import (
    ErrorRecords,
    controllers_from_spec,
    frd_from_control,
    load_error_records,
    load_frd,
    load_measured_inputs,
    write_error_records_npz,
    write_frd_csv,
)
from casapeak.results import dumps_json
from studies import export_measured

stage_model = pytest.importorskip("fmus.stage_model")

REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
FILTER_KWARGS = dict(rho_min=1e-6, eta_max=1e-9, rho_init=1e-6, eta_init=0.0)


def stage_plant_frd(omega):
    plant = stage_model.linear_model()
    return FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], omega,
                                inputs=plant["inputs"][:6], outputs=plant["outputs"], input_delay_s=LOOP_DELAY_S)


def small_frd():
    w = 2 * np.pi * np.array([1.0, 2.0, 5.0, 10.0, 20.0])
    r = np.arange(2 * 3 * 5).reshape(2, 3, 5) * (1 + 0.5j) + 1.0
    return FRD(w, r, ["u_a", "u_b", "u_c"], ["y_1", "theta_2"])


# --- FRD files -----------------------------------------------------------------------------------
@pytest.mark.parametrize("form", ["re_im", "mag_db_phase"])
def test_frd_csv_round_trip(tmp_path, form):
    frd = small_frd()
    path = write_frd_csv(frd, tmp_path / "P.csv", form=form, header_comment="two\ncomment lines")
    back = load_frd(path)
    assert back.outputs == frd.outputs and back.inputs == frd.inputs
    assert np.array_equal(back.omega, frd.omega)
    if form == "re_im":
        assert np.array_equal(back.response, frd.response)  # 17 digits: float64 bit for bit
    else:
        assert np.allclose(back.response, frd.response, rtol=1e-13, atol=0)
    sub = load_frd(path, inputs=["u_c", "u_a"], outputs=["theta_2"])
    assert sub.shape == (1, 2) and np.array_equal(sub.response[0, 0], back.response[1, 2])


def test_frd_csv_magnitude_in_abs_and_hand_written(tmp_path):
    # |h| = 2, phase -90 deg -> h = -2j; |h| = 0 dB, phase 180 -> -1
    path = tmp_path / "P.csv"
    path.write_text("freq_hz,x/F_mag,x/F_phase_deg\n1.0,2.0,-90\n3.0,1.0,180\n")
    frd = load_frd(path)
    assert np.allclose(frd.response[0, 0], [-2j, -1.0], atol=1e-15)
    assert np.allclose(frd.omega, 2 * np.pi * np.array([1.0, 3.0]))


def test_npz_formats_and_control_frd(tmp_path):
    frd = small_frd()
    frd.save(tmp_path / "casapeak.npz")
    assert np.array_equal(load_frd(tmp_path / "casapeak.npz").response, frd.response)
    np.savez(tmp_path / "pc.npz", omega=frd.omega, fresp=frd.response, inputs=np.array(frd.inputs),
             outputs=np.array(frd.outputs))
    pc = load_frd(tmp_path / "pc.npz")
    assert np.array_equal(pc.response, frd.response) and pc.inputs == frd.inputs
    np.savez(tmp_path / "pc_nameless.npz", omega=frd.omega, fresp=frd.response)
    assert load_frd(tmp_path / "pc_nameless.npz").shape == (2, 3)
    sys = control.FRD(frd.response, frd.omega, inputs=list(frd.inputs), outputs=list(frd.outputs))
    from_obj = frd_from_control(sys)
    assert np.array_equal(from_obj.response, frd.response) and from_obj.outputs == frd.outputs
    # a python-control FRD's own evaluation at its points is the data
    assert np.allclose(sys(1j * frd.omega[2]), frd.response[:, :, 2])


# --- error records -------------------------------------------------------------------------------
def test_error_records_csv_and_npz(tmp_path):
    t = np.arange(100) * 1e-4
    e = np.vstack([np.sin(2 * np.pi * 50 * t), 1e-6 * np.cos(2 * np.pi * 20 * t)])
    rows = "\n".join(f"{float(ti)!r},{float(a)!r},{float(b)!r}" for ti, a, b in zip(t, e[0], e[1]))
    (tmp_path / "e.csv").write_text("# scan\nt_s,x,theta_z\n" + rows + "\n")
    rec = load_error_records(tmp_path / "e.csv")
    assert rec.axes == ("x", "theta_z") and np.array_equal(rec.error, e) and rec.sample_rate_hz == pytest.approx(1e4)
    rec2 = load_error_records(tmp_path / "e.csv", axes=["theta_z"])
    assert rec2.axes == ("theta_z",) and np.array_equal(rec2.error[0], e[1])
    write_error_records_npz(ErrorRecords(t, e, ("x", "theta_z"), (0.001, 0.008)), tmp_path / "e.npz")
    rec3 = load_error_records(tmp_path / "e.npz")
    assert np.array_equal(rec3.error, e) and rec3.t_window_s == (0.001, 0.008)


# --- controllers -----------------------------------------------------------------------------------
def test_controllers_from_continuous_coefficients_reproduce_the_preset():
    cs = default_stage_controllers()
    spec = {}
    for a in cs.axis_order:
        num, den = cs[a].coefficients()
        spec[a] = {"num": list(num), "den": list(den)}
    got = controllers_from_spec(spec, cs.axis_order)
    w = paper_grid_rad_s()
    assert np.allclose(got.frequency_responses(w), cs.frequency_responses(w), rtol=1e-10, atol=0)
    got.discretise(10_000.0)  # the sample rate can implement them
    # and they describe / rebuild like any controller set
    again = type(got).from_description(json.loads(dumps_json(got.describe())))
    assert np.allclose(again.frequency_responses(w), got.frequency_responses(w), rtol=1e-14)


def test_controllers_from_discrete_coefficients():
    # python-control's Tustin discretisation is the reference for the discrete response
    c = AxisController("x", [PID(2e5, 1e6, 800.0, 150.0), LowPass(400.0)])
    d = control.sample_system(c.to_transfer_function(), 1e-4, method="tustin")
    spec = {"x": {"num": list(d.num[0][0]), "den": list(d.den[0][0]), "sample_rate_hz": 10_000.0}}
    got = controllers_from_spec(spec, ["x"])
    w = 2 * np.pi * np.logspace(0, 3.6, 200)
    ref = d(np.exp(1j * w * 1e-4))
    assert np.allclose(got["x"].frequency_response(w), ref, rtol=1e-12)
    # discretised again at its own rate it is the same controller
    Ad, Bd, Cd, Dd = got["x"].discretise(10_000.0)
    assert np.allclose(statespace.discrete_response((Ad, Bd, Cd, Dd), w, 1e4)[0, 0], ref, rtol=1e-8)
    with pytest.raises(ValueError, match="cannot run at 5000 Hz"):
        got["x"].check_sample_rate(5000.0)


def test_controllers_from_frd_files(tmp_path):
    w = paper_grid_rad_s(50)
    cs = default_stage_controllers()
    cs.frd(w).save(tmp_path / "C.npz")
    got = controllers_from_spec({"frd": "C.npz"}, cs.axis_order, base_dir=tmp_path)
    assert isinstance(got, FRD) and got.outputs == tuple(f"u_{a}" for a in cs.axis_order)
    assert np.array_equal(got.diagonal_elements(), cs.frequency_responses(w))
    # one axis measured, the others by coefficients: all on the file's grid
    FRD.from_siso(w, cs["x"].frequency_response(w)).save(tmp_path / "Cx.npz")
    spec = {a: {"num": list(cs[a].coefficients()[0]), "den": list(cs[a].coefficients()[1])} for a in cs.axis_order}
    spec["x"] = {"frd": str(tmp_path / "Cx.npz")}
    mixed = controllers_from_spec(spec, cs.axis_order)
    assert np.allclose(mixed.diagonal_elements(), cs.frequency_responses(w), rtol=1e-10)


# --- the shipped data set ---------------------------------------------------------------------------
def test_shipped_data_set_is_the_stage():
    config = tomllib.loads((REPO / "studies" / "measured_data.toml").read_text())
    mi = load_measured_inputs(config["plant"], config["scan"], config["controllers"], base_dir=REPO / "studies")
    # the plant is the stage's linear model with the loop delay on the paper grid
    ref = stage_plant_frd(paper_grid_rad_s())
    assert mi.plant.outputs == ref.outputs and mi.plant.inputs == ref.inputs
    assert np.allclose(mi.plant.omega, ref.omega, rtol=1e-12)
    scale = np.max(np.abs(ref.response), axis=(0, 1))  # per frequency, the elements span 1e6
    assert np.max(np.abs(mi.plant.response - ref.response) / scale) < 1e-6
    # the controllers are the hand-tuned preset
    C = default_stage_controllers()
    assert np.allclose(mi.controller_frd.diagonal_elements(), C.frequency_responses(ref.omega), rtol=1e-10)
    # the records: 10 kHz, the window inside them with margins, a few MB at most, float64
    rec = mi.records
    assert rec.sample_rate_hz == pytest.approx(1e4) and rec.error.dtype == np.float64
    assert rec.t_s[0] < mi.t_window_s[0] < mi.t_window_s[1] < rec.t_s[-1]
    for f in ("stage_plant.csv", "stage_scan_errors.npz"):
        assert (REPO / "studies" / "data" / f).stat().st_size < 4e6


# --- a reduced run: export, load, design ---------------------------------------------------------
@pytest.fixture(scope="module")
def reduced_run(tmp_path_factory):
    """A reduced stage run written as a results folder: 300-point plant FRD, a 0.2 m scan of the FMU."""
    from casapeak.scan import ScanSetpoint, run_scan

    folder = tmp_path_factory.mktemp("run")
    omega = paper_grid_rad_s(300)
    P = stage_plant_frd(omega)
    cs = default_stage_controllers()
    res = run_scan(REPO / "fmus" / "stage6dof.fmu", cs, ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.2,
                                                                    start_m=-0.1), seed=5, progress=False)
    window = tuple(float(v) for v in res.constant_velocity_window)
    config = (f'[plant]\nfmu = "{REPO / "fmus" / "stage6dof.fmu"}"\nparameters = {{}}\n'
              '[controllers]\npreset = "stage-default"\nsample_rate_hz = 10000.0\n'
              '[design]\naxes = ["x"]\ngain_margin_db = 4.0\nphase_margin_deg = 20.0\n'
              '[solvers]\nnlp = true\ncccp = true\n')
    (folder / "config.toml").write_text(config)
    stages = {
        "plant": ({}, {"P_omega": omega, "P_re": P.response.real, "P_im": P.response.imag,
                       "P_inputs": np.array(P.inputs), "P_outputs": np.array(P.outputs)}),
        "controllers": ({"preset": "stage-default"}, {"C_omega": omega, "C_re": cs.frd(omega).response.real,
                                                      "C_im": cs.frd(omega).response.imag}),
        "scan": ({"constant_velocity_window_s": list(window), "axes": list(res.axes)},
                 {"t_s": res.t_s, "error": res.error}),
    }
    for name, (summary, arrays) in stages.items():
        (folder / f"{name}.json").write_text(json.dumps(summary))
        np.savez(folder / f"{name}.npz", **arrays)
    return folder, P, cs, res, window


def test_export_writes_what_the_run_holds(reduced_run, tmp_path):
    folder, P, cs, res, window = reduced_run
    out = export_measured.run(folder, tmp_path / "data", tmp_path / "measured.toml", margin_s=0.02,
                              log=lambda s: None)
    config = tomllib.loads((tmp_path / "measured.toml").read_text())
    assert config["plant"]["frd"] == "data/stage_plant.csv"
    mi = load_measured_inputs(config["plant"], config["scan"], config["controllers"], base_dir=tmp_path)
    assert np.array_equal(mi.plant.response, P.response)  # bit for bit through the CSV
    keep = (res.t_s >= window[0] - 0.02) & (res.t_s <= window[1] + 0.02)
    assert np.array_equal(mi.records.t_s, res.t_s[keep]) and np.array_equal(mi.records.error, res.error[:, keep])
    assert mi.t_window_s == pytest.approx(window)
    assert out["controllers"].axis_order == cs.axis_order


def test_design_from_files_matches_design_from_the_run(reduced_run, tmp_path):
    folder, P, cs, res, window = reduced_run
    export_measured.run(folder, tmp_path / "data", tmp_path / "measured.toml", log=lambda s: None)
    config = tomllib.loads((tmp_path / "measured.toml").read_text())
    mi = load_measured_inputs(config["plant"], config["scan"], config["controllers"], base_dir=tmp_path)
    memory = problem_from_scan(P, cs, res.t_s, res.error, window, filter_kwargs=FILTER_KWARGS,
                               peak_band_hz=(1.0, 100.0))
    files = problem_from_scan(mi.plant, mi.controllers, mi.records.t_s, mi.records.error, mi.t_window_s,
                              filter_kwargs=FILTER_KWARGS, peak_band_hz=(1.0, 100.0))
    assert files.peak_frequency_hz["x"] == pytest.approx(memory.peak_frequency_hz["x"], rel=1e-9)
    a_mem = design_axis(memory.problem.axis("x")).chosen["alpha"]
    a_files = design_axis(files.problem.axis("x")).chosen["alpha"]
    assert math.isfinite(a_mem) and a_mem > 0
    assert abs(a_files / a_mem - 1.0) <= 0.01


# --- bad input -------------------------------------------------------------------------------------
def _problems(excinfo) -> str:
    return str(excinfo.value)


GOOD_CSV = "freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n2.0,0.5,0.25\n3.0,0.2,0.1\n"


@pytest.mark.parametrize("text, expected", [
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n2.0,nan,0.25\n3.0,0.2,0.1\n",
     r"NaN/inf values, first at line 3, column 'x/F_re'"),
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n2.0,inf,0.25\n3.0,0.2,0.1\n", r"NaN/inf"),
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n3.0,0.5,0.25\n2.0,0.2,0.1\n", r"not sorted: 3 Hz at line 3"),
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n2.0,0.5,0.25\n2.0,0.2,0.1\n", r"duplicate frequency 2 Hz at line 3 and line 4"),
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n2.0,0.5\n", r"line 3: 2 values for 3 columns"),
    ("f,x/F_re,x/F_im\n1.0,1.0,0.5\n", r"no column 'freq_hz'.*columns found: \['f', 'x/F_re', 'x/F_im'\]"),
    ("freq_hz,x/F_re\n1.0,1.0\n", r"element x/F has columns \['x/F_re'\]; expected either _re and _im"),
    ("freq_hz,x/F_re,x/F_im,y/G_re,y/G_im\n1.0,1,1,1,1\n", r"element x/G is missing: expected columns x/G_re"),
    ("freq_hz,x_F_re,x/F_im\n1.0,1,1\n", r"columns \['x_F_re'\] are not '<output>/<input>'"),
    ("freq_hz,x/F_re,x/F_im\n1.0,1.0,abc\n", r"line 2, column 'x/F_im': 'abc' is not a number"),
])
def test_bad_frd_csv(tmp_path, text, expected):
    path = tmp_path / "P.csv"
    path.write_text(text)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(MeasuredDataError, match=expected) as err:
        load_frd(path)
    assert str(path) in str(err.value)
    assert isinstance(err.value, DataError)  # a data problem: exit code 2
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_bad_frd_csv_lists_every_problem(tmp_path):
    path = tmp_path / "P.csv"
    path.write_text("freq_hz,x/F_re,x/F_im\n1.0,1.0,0.5\n1.0,nan,0.25\n0.5,0.2,0.1\n")
    with pytest.raises(MeasuredDataError) as err:
        load_frd(path)
    text = str(err.value)
    assert "duplicate" in text and "not sorted" in text and "NaN/inf" in text
    assert len(err.value.problems) == 3


def test_bad_frd_npz_and_names(tmp_path):
    w = np.array([1.0, 2.0, 3.0])
    np.savez(tmp_path / "shape.npz", omega=w, fresp=np.ones((1, 1, 4)))
    with pytest.raises(MeasuredDataError, match=r"shape \(1, 1, 4\) does not fit"):
        load_frd(tmp_path / "shape.npz")
    np.savez(tmp_path / "dup.npz", omega=np.array([1.0, 2.0, 2.0]), fresp=np.ones((1, 1, 3)))
    with pytest.raises(MeasuredDataError, match="duplicate frequency 2 rad/s at index 1 and index 2"):
        load_frd(tmp_path / "dup.npz")
    bad = np.ones((1, 1, 3), dtype=complex)
    bad[0, 0, 1] = np.nan
    np.savez(tmp_path / "nan.npz", omega=w, fresp=bad)
    with pytest.raises(MeasuredDataError, match="NaN/inf values, first at output 0, input 0, frequency index 1"):
        load_frd(tmp_path / "nan.npz")
    np.savez(tmp_path / "other.npz", a=w)
    with pytest.raises(MeasuredDataError, match=r"arrays \['a'\] are neither"):
        load_frd(tmp_path / "other.npz")
    (tmp_path / "P.csv").write_text(GOOD_CSV)
    with pytest.raises(MeasuredDataError, match=r"unknown output names \['z'\]; the file has \['x'\]"):
        load_frd(tmp_path / "P.csv", outputs=["z"])
    with pytest.raises(MeasuredDataError, match="no such FRD file"):
        load_frd(tmp_path / "missing.csv")
    with pytest.raises(MeasuredDataError, match="unknown FRD file type '.txt'"):
        (tmp_path / "P.txt").write_text(GOOD_CSV)
        load_frd(tmp_path / "P.txt")


def test_bad_error_records(tmp_path):
    t = np.arange(20) * 1e-4
    rows = "\n".join(f"{float(ti)!r},{0.1 * k}" for k, ti in enumerate(t))
    (tmp_path / "ok.csv").write_text("t_s,x\n" + rows + "\n")
    with pytest.raises(MeasuredDataError, match=r"unknown axes \['q'\]; the file has \['x'\]"):
        load_error_records(tmp_path / "ok.csv", axes=["x", "q"])
    t_bad = t.copy()
    t_bad[7] += 0.3e-4  # sample 7 is on line 9 (header on line 1)
    rows = "\n".join(f"{float(ti)!r},{0.1 * k}" for k, ti in enumerate(t_bad))
    (tmp_path / "jitter.csv").write_text("t_s,x\n" + rows + "\n")
    with pytest.raises(MeasuredDataError, match=r"time steps are not uniform.*line 8 to line 9 is 0.00013 s"):
        load_error_records(tmp_path / "jitter.csv")
    (tmp_path / "cols.csv").write_text("time,x\n0,1\n")
    with pytest.raises(MeasuredDataError, match=r"no column 't_s'.*columns found: \['time', 'x'\]"):
        load_error_records(tmp_path / "cols.csv")
    np.savez(tmp_path / "len.npz", t_s=t, error=np.zeros((2, 19)), axes=np.array(["x", "y"]))
    with pytest.raises(MeasuredDataError, match=r"shapes do not fit: t_s \(20,\), error \(2, 19\)"):
        load_error_records(tmp_path / "len.npz")
    e = np.zeros((1, 20))
    e[0, 4] = np.inf
    np.savez(tmp_path / "inf.npz", t_s=t, error=e, axes=np.array(["x"]))
    with pytest.raises(MeasuredDataError, match="NaN/inf values, first at axis 0, sample 4"):
        load_error_records(tmp_path / "inf.npz")
    np.savez(tmp_path / "names.npz", t_s=t, error=np.zeros((2, 20)), axes=np.array(["x"]))
    with pytest.raises(MeasuredDataError, match=r"1 axis names \['x'\] for 2 error rows"):
        load_error_records(tmp_path / "names.npz")
    np.savez(tmp_path / "keys.npz", t=t)
    with pytest.raises(MeasuredDataError, match=r"arrays \['t_s', 'error', 'axes'\] missing"):
        load_error_records(tmp_path / "keys.npz")


def test_bad_controller_specs(tmp_path):
    with pytest.raises(MeasuredDataError) as err:
        controllers_from_spec({"x": {"num": [1.0], "den": [1.0, 0.0]}, "q": {"num": [1], "den": [1]},
                               "y": {"num": [1.0, 2.0, 3.0], "den": [1.0, 1.0]}}, ["x", "y", "z"])
    text = str(err.value)
    assert "unknown axes ['q']" in text and "no controller for axes ['z']" in text and "improper" in text
    with pytest.raises(MeasuredDataError, match=r"controllers.x.den\[1\] must be a finite number"):
        controllers_from_spec({"x": {"num": [1.0], "den": [1.0, "a"]}}, ["x"])
    with pytest.raises(MeasuredDataError, match="controllers.x: keys"):
        controllers_from_spec({"x": {"num": [1.0], "poles": [1.0]}}, ["x"])
    with pytest.raises(MeasuredDataError, match="sample_rate_hz must be a number > 0"):
        controllers_from_spec({"x": {"num": [1.0], "den": [1.0], "sample_rate_hz": -1}}, ["x"])
    FRD(paper_grid_rad_s(10), np.ones((2, 2, 10))).save(tmp_path / "C.npz")
    with pytest.raises(MeasuredDataError, match="off-diagonal"):
        controllers_from_spec({"frd": str(tmp_path / "C.npz")}, ["x", "y"])
    with pytest.raises(MeasuredDataError, match="the 3 axes"):
        controllers_from_spec({"frd": str(tmp_path / "C.npz")}, ["x", "y", "z"])
    with pytest.raises(MeasuredDataError, match="scan.error_records"):
        load_measured_inputs({"frd": "P.csv"}, {}, {"coefficients": {}})


@pytest.mark.parametrize("name, text, loader", [
    ("P.csv", "# measured\nfreq_hz,x/F_re,x/F_im\n", load_frd),
    ("e.csv", "t_s,x,y\n", load_error_records),
])
def test_a_csv_with_a_header_and_no_rows_says_so(tmp_path, name, text, loader):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MeasuredDataError) as err:
        loader(path)
    assert err.value.problems == ["no data rows"]
