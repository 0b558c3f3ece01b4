"""The bad-input suite: every bad input gets a clear error, the right exit code, and
costs no earlier result.

Each test hands casapeak one distinct bad input, through the public API or the command line
(``casapeak.cli.main``), and checks four things: the error type, a message that names the problem
(and what was expected), the exit code for the CLI (see the table in ``casapeak/cli.py``), and that
an earlier results folder and an earlier FRD file are byte-identical afterwards and still count
as complete (fixture ``earlier``).

Known answers: the hostile and broken FMUs are built by ``tests/fmu_factory.py`` with exactly one
defect each, so the error and the words of its message follow from how the file was made; the
design problems are a double integrator with lead + PI control (analytic loop, paper-like numbers),
for which the margin circle of eqs. (2)-(3) and the start point's feasibility follow in closed form.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from casapeak import exceptions as ex
from casapeak.cli import main
from casapeak.config import default_config, dumps
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.results import RunFolder

try:
    from tests import fmu_factory
except ImportError:  # tests/ on sys.path
    import fmu_factory

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
CS_ONLY_FMU = ROOT / "fmus" / "twomass_fmi2_cs.fmu"
TWOMASS_IO = ["--inputs", "F1", "F2", "--outputs", "x1", "a2"]


# --- fixtures: FMUs, an earlier result that must survive, the CLI -------------------------------------
@pytest.fixture(scope="session")
def factory_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu_factory_bad_inputs")


def bad_fmu(factory_dir, kind: str, site: str) -> Path:
    return fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name=f"bad_{kind}_{site}",
                              fail_site=site, fail_kind=kind)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


class Earlier:
    """A completed results folder and a saved FRD, made before the bad input is tried."""

    STAGES = ("plant", "scan")

    def __init__(self, base: Path):
        self.base = base
        self.folder = base / "earlier_run"
        self.config = default_config()
        self.config["output"]["folder"] = str(self.folder)
        run = RunFolder(self.folder, self.config)
        omega = paper_grid_rad_s(n=20)
        self.frd = FRD.from_siso(omega, 1.0 / (1j * omega) ** 2, "F_x", "x")  # 1/s^2
        run.save_stage("plant", {"note": "earlier"}, {"omega": omega, "P_re": self.frd.response.real})
        run.save_stage("scan", {"p2p": 1.5e-7}, {"error": np.linspace(-1, 1, 11)})
        run.mark_complete()
        self.frd_path = self.frd.save(base / "earlier_frd.npz")
        self.before = _snapshot(self.folder)
        self.frd_before = self.frd_path.read_bytes()

    def assert_intact(self):
        """Files byte-identical, FRD loads back, stages still complete (this last check opens the run)."""
        assert _snapshot(self.folder) == self.before
        assert self.frd_path.read_bytes() == self.frd_before
        np.testing.assert_array_equal(FRD.load(self.frd_path).response, self.frd.response)
        manifest = json.loads((self.folder / "manifest.json").read_text())
        assert manifest["status"] == "complete"
        run = RunFolder(self.folder, self.config)
        assert all(run.has_stage(s) for s in self.STAGES)


@pytest.fixture
def earlier(tmp_path):
    return Earlier(tmp_path)


def cli(capsys, *argv) -> tuple[int, str]:
    """Run ``casapeak argv``; return (exit code, stderr)."""
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def assert_cli_error(code, err, expected_code, error_type, *words):
    assert code == expected_code, err
    assert f"error ({error_type.__name__})" in err, err
    assert "Traceback" not in err, err          # a clear message, not a traceback
    for w in words:
        assert w in err, (w, err)


# --- hostile and broken FMUs through `casapeak info` ------------------------------------------------
# kind -> (error type, words the message must contain); one defect per archive (fmu_factory.py)
HOSTILE = {
    "not_zip": (ex.FMUArchiveError, ["not a zip archive"]),
    "traversal": (ex.FMUArchiveError, ["../../evil.sh", "path traversal"]),
    "absolute": (ex.FMUArchiveError, ["/tmp/casapeak_evil.txt", "absolute path"]),
    "symlink": (ex.FMUArchiveError, ["resources/passwd", "symbolic link"]),
    "zip_bomb": (ex.FMUArchiveError, ["resources/zeros.bin", "zip bomb"]),
    "no_binary": (ex.FMUArchiveError, ["no binary for this platform", "x86_64-linux"]),
    "malformed_xml": (ex.ModelDescriptionError, ["malformed XML"]),
    "fmi1": (ex.ModelDescriptionError, ["fmiVersion is '1.0'"]),
    "bad_crc": (ex.FMUArchiveError, ["damaged zip archive", "binaries/x86_64-linux/m.so"]),
}


@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_info_refuses_hostile_archive(capsys, tmp_path, earlier, kind):
    path = fmu_factory.hostile_archive(tmp_path / "hostile", kind)
    error_type, words = HOSTILE[kind]
    code, err = cli(capsys, "info", path)
    assert_cli_error(code, err, 3, error_type, str(path), *words)
    assert not (tmp_path.parent / "evil.sh").exists() and not Path("/tmp/casapeak_evil.txt").exists()
    earlier.assert_intact()


def test_info_lists_every_model_description_problem_at_once(capsys, tmp_path, earlier):
    from casapeak.fmu import check_archive

    # SEVERAL_PROBLEMS_FMI3 has seven defects: no instantiationToken, a shared valueReference, a
    # constant input, a continuous parameter, a nameless variable, a dependency on valueReference
    # 99 and a derivative without derivative=; the API error lists each in .problems
    path = fmu_factory.hostile_archive(tmp_path, "several_problems")
    with pytest.raises(ex.ModelDescriptionError) as info:
        check_archive(path)
    assert len(info.value.problems) == 7, info.value.problems
    code, err = cli(capsys, "info", path)
    assert_cli_error(code, err, 3, ex.ModelDescriptionError, *info.value.problems)
    earlier.assert_intact()


def test_info_on_missing_fmu_path(capsys, tmp_path, earlier):
    code, err = cli(capsys, "info", tmp_path / "no_such_plant.fmu")
    assert_cli_error(code, err, 3, ex.FMUArchiveError, "no_such_plant.fmu", "does not exist",
                     "expected the path of a .fmu file")
    earlier.assert_intact()


@pytest.mark.parametrize("kind,error_type,words", [
    ("segfault", ex.FMUCrashError, ["SIGSEGV", "loading the FMU"]),
    ("abort", ex.FMUCrashError, ["SIGABRT", "loading the FMU"]),
    ("hang", ex.FMUTimeoutError, ["did not finish loading the FMU within the time limit of 1.5 s"]),
])
def test_info_survives_an_fmu_that_fails_on_load(capsys, factory_dir, earlier, kind, error_type, words):
    path = bad_fmu(factory_dir, kind, "instantiate")
    code, err = cli(capsys, "info", path, "--timeout-s", 1.5)   # isolated (the default): the worker dies, not this process
    assert_cli_error(code, err, 3, error_type, str(path), *words)
    earlier.assert_intact()


@pytest.mark.parametrize("site,doing", [("instantiate", "loading the FMU"), ("derivatives", "linearising")])
def test_frd_segfault_in_isolated_mode_is_exit_3(capsys, factory_dir, earlier, site, doing):
    path = bad_fmu(factory_dir, "segfault", site)
    code, err = cli(capsys, "frd", path, *TWOMASS_IO, "--n", 50, "--out", earlier.frd_path)
    assert_cli_error(code, err, 3, ex.FMUCrashError, str(path), "SIGSEGV", doing)
    earlier.assert_intact()   # --out pointed at the earlier FRD: not replaced


def test_frd_hang_hits_the_time_limit(capsys, factory_dir, earlier):
    path = bad_fmu(factory_dir, "hang", "derivatives")
    code, err = cli(capsys, "frd", path, *TWOMASS_IO, "--n", 50, "--timeout-s", 1.5, "--out", earlier.frd_path)
    assert_cli_error(code, err, 3, ex.FMUTimeoutError, str(path), "time limit of 1.5 s", "killed")
    earlier.assert_intact()


def test_frd_time_limit_is_settable_from_the_cli(capsys, factory_dir, earlier):
    path = bad_fmu(factory_dir, "hang", "instantiate")
    try:
        code, err = cli(capsys, "frd", path, *TWOMASS_IO, "--timeout-s", 1.5, "--out", earlier.frd_path)
    except SystemExit as stop:  # argparse: unknown option
        pytest.fail(f"argparse refused --timeout-s (exit {stop.code})")
    assert_cli_error(code, err, 3, ex.FMUTimeoutError, "time limit of 1.5 s")
    earlier.assert_intact()


def test_frd_nan_from_the_fmu(capsys, factory_dir, earlier):
    path = bad_fmu(factory_dir, "nan", "derivatives")
    code, err = cli(capsys, "frd", path, *TWOMASS_IO, "--n", 50, "--out", earlier.frd_path)
    assert_cli_error(code, err, 3, ex.FMUCallError, "fmi2GetDerivatives returned non-finite values", "der(v1)=nan")
    earlier.assert_intact()


def test_frd_error_status_from_the_fmu(capsys, factory_dir, earlier):
    path = bad_fmu(factory_dir, "error", "derivatives")
    code, err = cli(capsys, "frd", path, *TWOMASS_IO, "--n", 50, "--out", earlier.frd_path)
    assert_cli_error(code, err, 3, ex.FMUCallError, "fmi2GetDerivatives returned status 'error'")
    earlier.assert_intact()


# --- wrong names, wrong capabilities, wrong options -----------------------------------------------------
def test_frd_wrong_input_name_lists_close_matches(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--inputs", "F_xx", "--trusted", "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 3, ex.UnknownVariableError, "has no input named 'F_xx'", "close matches: F_x",
                     "valid inputs: F_x, F_y")
    assert not (tmp_path / "p.npz").exists()
    earlier.assert_intact()


def test_frd_wrong_output_name_says_what_it_is(capsys, tmp_path, earlier):
    # F_x exists, but as an input: the message says so instead of only "unknown"
    code, err = cli(capsys, "frd", STAGE_FMU, "--inputs", "F_x", "--outputs", "F_x", "--trusted",
                    "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 3, ex.UnknownVariableError, "has no output named 'F_x'",
                     "it exists, with causality 'input'")
    earlier.assert_intact()


def test_frd_unknown_parameter(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--param", "mass_kgg=30", "--trusted", "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 3, ex.UnknownVariableError, "no parameter named 'mass_kgg'", "mass_kg")
    earlier.assert_intact()


def test_frd_nan_parameter_value(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--param", "mass_kg=nan", "--trusted", "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 2, ex.DataError, "parameter 'mass_kg' must be finite, got nan")
    assert not (tmp_path / "p.npz").exists()
    earlier.assert_intact()


def test_frd_unknown_state(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--state", "pos_q=1e-3", "--trusted", "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 3, ex.UnknownVariableError, "has no state named 'pos_q'", "close matches: pos_z",
                     "valid states: pos_x")
    earlier.assert_intact()


def test_frd_negative_delay(capsys, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--trusted", "--n", 50, "--delay-s", -1e-4, "--out", earlier.frd_path)
    assert_cli_error(code, err, 2, ex.DataError, "input_delay_s must be finite and >= 0 seconds")
    earlier.assert_intact()


def test_frd_param_without_value(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--param", "mass_kg", "--trusted", "--out", tmp_path / "p.npz")
    assert_cli_error(code, err, 2, ex.ConfigError, "--param 'mass_kg'", "expected NAME=NUMBER")
    earlier.assert_intact()


def test_frd_of_co_simulation_only_fmu(capsys, tmp_path, earlier):
    code, err = cli(capsys, "frd", CS_ONLY_FMU, "--inputs", "F", "--outputs", "x_load", "--out", tmp_path / "cs.npz")
    assert_cli_error(code, err, 3, ex.CapabilityError, "Co-Simulation only", "cannot be linearised",
                     "casapeak.scan.identify")
    assert not (tmp_path / "cs.npz").exists()
    earlier.assert_intact()


def test_frd_inverted_frequency_band(capsys, earlier):
    code, err = cli(capsys, "frd", STAGE_FMU, "--trusted", "--f-min-hz", 500, "--f-max-hz", 1, "--out",
                    earlier.frd_path)
    assert_cli_error(code, err, 2, ex.GridError, "0 < f_min_hz < f_max_hz", "f_min_hz=500.0")
    earlier.assert_intact()


def test_frd_unknown_method_is_a_usage_error(capsys, earlier):
    with pytest.raises(SystemExit) as stop:
        main(["frd", str(STAGE_FMU), "--method", "magic", "--out", str(earlier.frd_path)])
    assert stop.value.code == 2
    assert "invalid choice: 'magic'" in capsys.readouterr().err
    earlier.assert_intact()


def test_frd_output_under_a_regular_file(capsys, tmp_path, earlier):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code, err = cli(capsys, "frd", STAGE_FMU, "--trusted", "--n", 50, "--out", blocker / "sub" / "p.npz")
    assert_cli_error(code, err, 5, ex.ResultsError, "cannot write", str(blocker / "sub" / "p.npz"))
    assert blocker.read_text() == "not a folder"
    earlier.assert_intact()


# --- configurations ----------------------------------------------------------------------------------
BAD_CONFIG = """
[plant]
fmu = "fmus/stage6dof.fmu"
isolatd = true
[grid]
n = "fifty"
[design]
axes = ["x", "w"]
alpha_min = 1e7
alpha_max = 1e6
rho_min = 1e-9
eta_max = 1e-6
"""


def test_check_reports_every_config_problem_at_once(capsys, tmp_path, earlier):
    path = tmp_path / "bad.toml"
    path.write_text(BAD_CONFIG)
    code, err = cli(capsys, "check", path)
    assert_cli_error(code, err, 2, ex.ConfigError, "5 problem(s)",
                     "plant.isolatd: unknown key (did you mean 'isolated'?)",
                     "grid.n: expected integer, got str 'fifty'",
                     "design.alpha_min (1e+07) must be below design.alpha_max (1e+06)",
                     "design.eta_max (1e-06) must be below design.rho_min (1e-09)",
                     "design.axes: 'w' is not one of plant.outputs")
    earlier.assert_intact()


def test_design_with_bad_config_touches_no_results(capsys, tmp_path, earlier):
    path = tmp_path / "bad.toml"
    path.write_text(BAD_CONFIG)
    code, err = cli(capsys, "design", path, "--out", earlier.folder, "--no-report", "--no-progress")
    assert_cli_error(code, err, 2, ex.ConfigError, "5 problem(s)")
    earlier.assert_intact()


def test_check_peak_frequency_outside_the_grid(capsys, tmp_path, earlier):
    path = tmp_path / "peak.toml"
    path.write_text("[design]\npeak_frequency_hz = 600.0\n")
    code, err = cli(capsys, "check", path)
    assert_cli_error(code, err, 2, ex.ConfigError, "design.peak_frequency_hz: 600 Hz is outside the grid [1, 500] Hz")
    earlier.assert_intact()


def test_check_not_toml(capsys, tmp_path, earlier):
    path = tmp_path / "broken.toml"
    path.write_text("[design\ngain_margin_db = ")
    code, err = cli(capsys, "check", path)
    assert_cli_error(code, err, 2, ex.ConfigError, "not valid TOML")
    earlier.assert_intact()


def test_check_missing_fmu(capsys, tmp_path, earlier):
    path = tmp_path / "missing.toml"
    path.write_text('[plant]\nfmu = "nowhere/plant.fmu"\n')
    code, err = cli(capsys, "check", path)
    assert_cli_error(code, err, 2, ex.ConfigError, "plant.fmu", "nowhere/plant.fmu")
    earlier.assert_intact()


def test_check_sees_config_problems_that_need_no_fmu(capsys, tmp_path, earlier):
    path = tmp_path / "shapes.toml"
    path.write_text('[plant]\ninputs = ["F_x", "F_y"]\noutputs = ["x", "x", "theta_z", "z", "theta_x", "theta_y"]\n'
                    '[design]\naxes = []\n')
    code, err = cli(capsys, "check", path)
    assert_cli_error(code, err, 2, ex.ConfigError, "3 problem(s)", "design.axes", "plant.inputs", "'x'")
    earlier.assert_intact()


def test_init_refuses_to_replace_an_existing_file(capsys, tmp_path, earlier):
    target = tmp_path / "study.toml"
    target.write_text("# my edited study\n")
    code, err = cli(capsys, "init", target)
    assert_cli_error(code, err, 2, ex.ConfigError, "exists; use --force")
    assert target.read_text() == "# my edited study\n"
    earlier.assert_intact()


def test_init_under_a_regular_file(capsys, tmp_path, earlier):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    code, err = cli(capsys, "init", blocker / "study.toml")
    assert_cli_error(code, err, 5, ex.ResultsError, f"cannot write {blocker / 'study.toml'}",
                     "expected a writable folder")
    assert blocker.read_text() == "x"
    earlier.assert_intact()


# --- results folders ---------------------------------------------------------------------------------
def test_results_folder_of_another_configuration_is_refused(capsys, tmp_path, earlier):
    other = default_config()
    other["design"]["gain_margin_db"] = 6.0
    path = tmp_path / "other.toml"
    path.write_text(dumps(other))
    code, err = cli(capsys, "design", path, "--out", earlier.folder, "--no-report", "--no-progress")
    assert_cli_error(code, err, 5, ex.ResultsError, str(earlier.folder), "different configuration",
                     "status 'complete'", "--overwrite")
    earlier.assert_intact()


def test_design_output_under_a_regular_file(capsys, tmp_path, earlier):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    path = tmp_path / "ok.toml"
    path.write_text(dumps(default_config()))
    code, err = cli(capsys, "design", path, "--out", blocker / "run", "--no-report", "--no-progress")
    assert_cli_error(code, err, 5, ex.ResultsError, "cannot create results folder", "choose a writable folder")
    assert blocker.read_text() == "x"
    earlier.assert_intact()


def test_results_folder_with_a_damaged_manifest(capsys, tmp_path, earlier):
    # a copy of the earlier run whose manifest was cut short: refused, nothing rewritten
    damaged = tmp_path / "damaged_run"
    damaged.mkdir()
    for name, data in earlier.before.items():
        (damaged / name).write_bytes(data)
    (damaged / "manifest.json").write_bytes(earlier.before["manifest.json"][:40])
    before = _snapshot(damaged)
    path = tmp_path / "same.toml"
    path.write_text(dumps(earlier.config))
    code, err = cli(capsys, "design", path, "--out", damaged, "--no-report", "--no-progress")
    assert_cli_error(code, err, 5, ex.ResultsError, "manifest.json is unreadable", "not a casapeak run")
    assert _snapshot(damaged) == before
    earlier.assert_intact()


def test_report_of_a_folder_that_is_not_a_run(capsys, tmp_path, earlier):
    (tmp_path / "empty").mkdir()
    code, err = cli(capsys, "report", tmp_path / "empty")
    assert_cli_error(code, err, 5, ex.ResultsError, "is not a casapeak results folder", "no manifest.json")
    earlier.assert_intact()


def test_report_of_a_run_that_stopped_before_the_design(capsys, earlier):
    # the earlier run has only plant and scan: the first stage the report needs after them is missing
    code, err = cli(capsys, "report", earlier.folder)
    assert_cli_error(code, err, 5, ex.ResultsError, str(earlier.folder), "has no completed 'controllers' stage",
                     "run 'casapeak design' first")
    earlier.assert_intact()


# --- FRDs --------------------------------------------------------------------------------------------
def test_frd_with_nan(earlier):
    w = paper_grid_rad_s(n=50)
    h = 1.0 / (1j * w) ** 2
    h[10] = np.nan
    with pytest.raises(ex.DataError) as info:
        FRD.from_siso(w, h)
    assert f"1 NaN/inf values; first at element (0, 0), {w[10] / 2 / np.pi:.4g} Hz" in str(info.value)
    assert "expected finite complex values" in str(info.value)
    earlier.assert_intact()


def test_frd_with_wrong_shape(earlier):
    w = paper_grid_rad_s(n=50)
    with pytest.raises(ex.DimensionError, match=r"shape \(n_out, n_in, n_freq=50\); got \(2, 2, 49\)"):
        FRD(w, np.ones((2, 2, 49)))
    earlier.assert_intact()


def test_frd_with_unsorted_grid(earlier):
    w = np.array([1.0, 3.0, 2.0, 4.0])
    with pytest.raises(ex.GridError, match=r"strictly increasing; omega\[1\] = 3 is followed by omega\[2\] = 2 rad/s"):
        FRD(w, np.ones(4))
    earlier.assert_intact()


def test_frd_series_product_of_mismatched_systems(earlier):
    w = paper_grid_rad_s(n=50)
    a = FRD(w, np.ones((2, 3, 50)))
    with pytest.raises(ex.DimensionError, match="a has 3 inputs but b has 2 outputs"):
        a @ FRD(w, np.ones((2, 2, 50)))
    with pytest.raises(ex.GridError, match="same grid; got 50 points .* and 60 points"):
        a @ FRD(paper_grid_rad_s(n=60), np.ones((3, 1, 60)))
    earlier.assert_intact()


def test_frd_interpolation_outside_the_data(earlier):
    with pytest.raises(ex.GridError, match=r"leaves the data's range \[1, 500\] Hz"):
        earlier.frd.interpolate(paper_grid_rad_s(n=10, f_min_hz=0.5, f_max_hz=100))
    earlier.assert_intact()


def test_frd_load_of_a_file_that_is_not_an_frd(tmp_path, earlier):
    path = tmp_path / "not_frd.npz"
    np.savez(path, something=np.arange(3))
    with pytest.raises(ex.DataError, match="not_frd.npz is not a casapeak FRD file"):
        FRD.load(path)
    assert np.load(path)["something"].tolist() == [0, 1, 2]  # read only, never rewritten
    earlier.assert_intact()


# --- design specifications ---------------------------------------------------------------------------
def analytic_axis(gm_db=4.0, pm_deg=20.0, n=80, d=None, filters=None, settings=None):
    """x axis: P = e^{-s tau} / (m s^2), m = 25 kg, tau = 150 us, lead (3x around 50 Hz) + PI, crossover
    50 Hz (|P C| = 1 there by construction); |d| a smooth floor plus a line at 6.67 Hz."""
    from casapeak.design import AxisProblem, DesignSettings, PeakFilterSpec, Variant
    from casapeak.margins import circle

    w = paper_grid_rad_s(n=n)
    s, wc = 1j * w, 2 * np.pi * 50.0

    def c0(s):
        return (s / (wc / 3) + 1) / (s / (wc * 3) + 1) * (1 + wc / 10 / s)

    def p(s):
        return np.exp(-s * 150e-6) / (25.0 * s ** 2)

    k = 1 / abs(c0(1j * wc) * p(1j * wc))
    loop = p(s) * k * c0(s)
    f = w / 2 / np.pi
    if d is None:
        d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.exp(-0.5 * ((f - 6.67) / 0.3) ** 2)
    sigma, r_m = circle(gm_db, pm_deg)
    settings = settings or DesignSettings(gm_db=gm_db, pm_deg=pm_deg)
    return AxisProblem("x", w, [Variant("m25", loop, np.zeros(n), np.zeros(n), 50.0)], d,
                       filters or [PeakFilterSpec(6.67)], settings, sigma, r_m)


def test_margins_so_strict_that_even_alpha_min_fails(earlier):
    from casapeak.design import design_axis

    # 10 dB / 60 deg: the loop without peak filter has 44.7 deg phase margin at 50 Hz, so the start
    # point already violates the circle (20): alpha_star(q_start) = 0 -> no feasible design at all
    ap = analytic_axis(gm_db=10.0, pm_deg=60.0)
    assert ap.alpha_star(ap.q_start()) == (0.0, False)
    with pytest.raises(ex.InfeasibleError) as info:
        design_axis(ap)
    text = str(info.value)
    assert "axis 'x': no feasible design" in text and "Infeasible_Problem_Detected" in text
    assert "violates the circle or Gershgorin condition (20)-(21)" in text
    earlier.assert_intact()


def test_alpha_min_above_the_optimum_is_infeasible(earlier):
    from casapeak.design import DesignSettings, design_axis

    # the optimum of this problem is alpha ~ 2e6 (both solvers agree at the paper's bracket); ask >= 1e9
    ap = analytic_axis(settings=DesignSettings(alpha_bounds=(1e9, 1e10)))
    with pytest.raises(ex.InfeasibleError, match="alpha_min"):
        design_axis(ap)
    earlier.assert_intact()


@pytest.mark.parametrize("gm_db,pm_deg", [(1.0, 60.0), (2.0, 40.0)])
def test_margins_without_a_circle(earlier, gm_db, pm_deg):
    from casapeak.design import DesignSettings
    from casapeak.margins import circle

    g, c = 10 ** (gm_db / 20), math.cos(math.radians(pm_deg))
    assert g * c <= 1  # eqs. (2)-(3): no circle through -1/g and the unit-circle point
    with pytest.raises(ex.SpecificationError) as info:
        circle(gm_db, pm_deg)
    assert f"g cos(pm) = {g * c:.4g} <= 1" in str(info.value) and "no margin circle exists" in str(info.value)
    # and through the whole design problem (DesignProblem computes the circle itself)
    from casapeak.design import DesignProblem, PeakFilterSpec

    w = paper_grid_rad_s(n=50)
    P = FRD.from_siso(w, 1 / (25 * (1j * w) ** 2), "F_x", "x")
    with pytest.raises(ex.SpecificationError, match="no margin circle exists"):
        DesignProblem(P, FRD.from_siso(w, np.full(50, 1e5 + 0j), "e", "u"), {"x": np.ones(50)},
                      {"x": PeakFilterSpec(6.67)}, DesignSettings(gm_db=gm_db, pm_deg=pm_deg))
    earlier.assert_intact()


def test_weight_of_the_wrong_shape(earlier):
    from casapeak.design import DesignProblem, PeakFilterSpec

    with pytest.raises(ex.DimensionError, match=r"disturbance \|d\| must have shape \(80,\) .*got \(79,\)"):
        analytic_axis(d=np.ones(79))
    w = paper_grid_rad_s(n=50)
    P = FRD(w, np.ones((2, 2, 50)), ["F_x", "F_y"], ["x", "y"])
    with pytest.raises(ex.DimensionError, match=r"disturbance_abs must be .* \(2, 50\); got shape \(2, 49\)"):
        DesignProblem(P, FRD.identity(w, ["x", "y"]), np.ones((2, 49)), {"x": PeakFilterSpec(6.67)})
    earlier.assert_intact()


def test_controllers_on_another_grid_than_the_plant(earlier):
    from casapeak.design import DesignProblem, PeakFilterSpec

    w = paper_grid_rad_s(n=50)
    P = FRD.from_siso(w, 1 / (25 * (1j * w) ** 2), "F_x", "x")
    C = FRD.from_siso(paper_grid_rad_s(n=51), np.full(51, 1e5 + 0j), "e", "u")
    with pytest.raises(ex.GridError, match="controllers vs plant: both FRDs must be on the same grid"):
        DesignProblem(P, C, {"x": np.ones(50)}, {"x": PeakFilterSpec(6.67)})
    earlier.assert_intact()


def test_nan_in_the_disturbance_spectrum(earlier):
    d = np.ones(80)
    d[3] = np.nan
    with pytest.raises(ex.DataError, match=r"disturbance \|d\| must be finite and >= 0; got 1 NaN/inf"):
        analytic_axis(d=d)
    earlier.assert_intact()


def test_nan_in_the_error_records(earlier):
    from casapeak.spectrum import error_spectrum

    t = np.arange(200) / 1e4
    e = np.sin(2 * np.pi * 50 * t)[None, :].repeat(2, axis=0)
    e[1, 7] = np.nan
    with pytest.raises(ex.DataError, match="1 NaN/inf samples"):
        error_spectrum(t, e)
    earlier.assert_intact()


def test_peak_frequency_outside_the_grid(earlier):
    from casapeak.design import PeakFilterSpec

    with pytest.raises(ex.SpecificationError, match=r"freq_hz = 600.0 is outside the design grid \[1, 500\] Hz"):
        analytic_axis(filters=[PeakFilterSpec(600.0)])
    earlier.assert_intact()


def test_filter_bounds_that_break_eq_23(earlier):
    from casapeak.design import PeakFilterSpec

    with pytest.raises(ex.SpecificationError, match=r"need 0 <= eta_max < rho_min \(eq. 23\)"):
        analytic_axis(filters=[PeakFilterSpec(6.67, rho_min=1e-9, eta_max=1e-6, rho_init=1e-6)])
    earlier.assert_intact()


def test_solver_failure_forced_by_options(earlier):
    from casapeak.design import NLPSolver, design_axis

    ap = analytic_axis()
    starved = NLPSolver(ap, ipopt_options={"ipopt.max_iter": 1})  # IPOPT cannot converge in 1 iteration
    with pytest.raises(ex.SolverError) as info:
        starved.solve()
    text = str(info.value)
    assert "IPOPT failed on axis 'x' from all 5 starts" in text
    assert text.count("Maximum_Iterations_Exceeded") == 5
    with pytest.raises(ex.SolverError, match="every solver failed: IPOPT failed"):
        design_axis(ap, solvers=("ipopt",), nlp_solver=starved)
    earlier.assert_intact()


# --- scan -------------------------------------------------------------------------------------------
def test_unstable_closed_loop_is_refused_before_simulating(earlier):
    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import ScanSetpoint, run_scan

    fs = 10_000.0
    d = default_stage_controllers().discretise(fs)
    flipped = {a: (s.A, s.B, -s.C, -s.D) for a, s in d.axes.items()}  # positive feedback on every axis
    chunks = []
    with pytest.raises(ex.InstabilityError) as info:
        run_scan(STAGE_FMU, flipped, ScanSetpoint(start_m=-0.15), progress=False, sample_rate_hz=fs,
                 on_chunk=lambda done, total: chunks.append(done))
    assert "nothing was simulated" in str(info.value)
    assert chunks == []
    earlier.assert_intact()


def test_zip_with_unsafe_name_is_never_extracted(tmp_path, earlier):
    # API path of the traversal archive: check_archive refuses before any extraction
    from casapeak.fmu import check_archive

    path = fmu_factory.hostile_archive(tmp_path / "api", "traversal")
    with pytest.raises(ex.FMUArchiveError, match="path traversal"):
        check_archive(path)
    with zipfile.ZipFile(path) as zf:
        assert "../../evil.sh" in zf.namelist()  # the archive really holds it
    assert not (tmp_path / "evil.sh").exists() and not (tmp_path.parent / "evil.sh").exists()
    earlier.assert_intact()


# --- archives, results folders and values `check` must not let through -------------------------------
def test_a_damaged_zip_in_trusted_mode_is_exit_3(capsys, tmp_path, earlier):
    path = fmu_factory.hostile_archive(tmp_path / "hostile", "bad_crc")
    code, err = cli(capsys, "info", path, "--trusted")
    assert_cli_error(code, err, 3, ex.FMUArchiveError, "damaged zip archive", "Bad CRC-32")
    earlier.assert_intact()


def test_an_oversized_description_is_refused_at_its_limit(capsys, tmp_path, monkeypatch, earlier):
    from casapeak.fmu import archive

    monkeypatch.setattr(archive, "MAX_DESCRIPTION_BYTES", 4096)
    md = fmu_factory.MINIMAL_FMI3.format(t="{big}").replace("<ModelVariables>", "<!--" + "x" * 8000 + "-->\n<ModelVariables>")
    path = tmp_path / "big.fmu"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", md)
        zf.writestr("binaries/x86_64-linux/m.so", b"\x7fELF")
    code, err = cli(capsys, "info", path)
    assert_cli_error(code, err, 3, ex.ModelDescriptionError, "larger than the limit of 4096 bytes",
                     "not read beyond that")
    assert "are read" not in err


def _design_config(tmp_path, folder) -> Path:
    cfg = default_config()
    cfg["output"]["folder"] = str(folder)
    cfg["plant"]["fmu"] = str(STAGE_FMU)
    path = tmp_path / "study.toml"
    path.write_text(dumps(cfg))
    return path


@pytest.mark.parametrize("manifest,words", [
    ("[]", ["expected a JSON object, got list"]),
    ('{"status": 3, "config_sha256": [], "stages": []}', ["status: expected one of", "config_sha256: expected a string",
                                                          "stages: expected an object"]),
    ('{"status": "complete", "config_sha256": "x", "stages": {"plant": {"files": {"../x": 1}}}}',
     ["stages.plant: expected"]),
])
def test_a_malformed_manifest_is_exit_5(capsys, tmp_path, earlier, manifest, words):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "manifest.json").write_text(manifest)
    code, err = cli(capsys, "design", _design_config(tmp_path, folder), "--no-progress")
    assert_cli_error(code, err, 5, ex.ResultsError, "not a valid casapeak manifest", *words)
    code, err = cli(capsys, "report", folder)
    assert_cli_error(code, err, 5, ex.ResultsError, "not a valid casapeak manifest")
    assert (folder / "manifest.json").read_text() == manifest
    earlier.assert_intact()


def test_a_malformed_stage_file_is_a_results_error(tmp_path, earlier):
    import hashlib

    run = RunFolder(tmp_path / "run", default_config())
    run.save_stage("scan", {"p2p": 1.0}, {"e": np.ones(3)})
    npz = tmp_path / "run" / "scan.npz"
    npz.write_bytes(b"PK\x03\x04 not an npz")
    run.manifest["stages"]["scan"]["files"]["scan.npz"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    with pytest.raises(ex.ResultsError, match="scan.npz is not a readable array file"):
        run.load_stage("scan")
    earlier.assert_intact()


def test_a_run_killed_before_its_first_manifest_is_taken_over(tmp_path, earlier):
    """A run killed between writing its ``config.toml`` and its first manifest (a fleet worker lost at
    the start) leaves that file alone; the same configuration's next run takes the folder over, a
    different configuration's is still refused and the file is left as it was."""
    from casapeak.config import dumps as config_dumps

    folder = tmp_path / "run"
    folder.mkdir()
    config = default_config()
    (folder / "config.toml").write_text(config_dumps(config))
    RunFolder(folder, config).close()
    assert (folder / "manifest.json").is_file()
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.toml").write_text(config_dumps(config))
    changed = default_config()
    changed["grid"]["n"] = 123
    with pytest.raises(ex.ResultsError, match=r"is not empty \(config.toml\)"):
        RunFolder(other, changed)
    assert (other / "config.toml").read_text() == config_dumps(config)
    earlier.assert_intact()


def test_a_second_run_on_a_folder_in_use_is_exit_5(capsys, tmp_path, earlier):
    import os

    folder = tmp_path / "run"
    holder = RunFolder(folder, default_config(), lock=True)
    try:
        code, err = cli(capsys, "design", _design_config(tmp_path, folder), "--no-progress")
    finally:
        holder.close()
    assert_cli_error(code, err, 5, ex.ResultsError, f"in use by pid {os.getpid()}")
    assert not (folder / ".lock").exists()  # released and removed
    earlier.assert_intact()


def test_a_config_with_a_utf8_byte_order_mark_is_valid(capsys, tmp_path, earlier):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + dumps(default_config()).encode())
    code, _ = cli(capsys, "check", path)
    assert code == 0
    earlier.assert_intact()


def test_control_characters_in_names_are_escaped(capsys, earlier):
    name = "F_x\x1b[2J\u202etxt"
    code, err = cli(capsys, "frd", STAGE_FMU, "--out", "x.npz", "--inputs", name, "--outputs", "x", "--trusted")
    assert code == 3
    assert "\x1b" not in err and "\u202e" not in err
    assert "\\x1b[2J\\u202etxt" in err
    earlier.assert_intact()


def test_a_large_time_limit_runs(capsys, earlier):
    # 1e7 s overflowed the old poll(); every read now waits at most an hour per wake-up
    code, err = cli(capsys, "info", STAGE_FMU, "--timeout-s", "1e7")
    assert code == 0, err


# Every numeric bound of the study configuration: a value just outside is refused with the allowed
# range named; the extreme inside passes `check`.
BOUNDS = [
    ("plant", "timeout_s", 1e7, 7 * 86400.0, "(0, 604800]"),
    ("controllers", "sample_rate_hz", 1e9, 100_000.0, "[100, 100000]"),
    ("scan", "velocity_m_s", 1e3, 10.0, "(0, 10]"),
    ("scan", "constant_velocity_s", 1e4, 10.0, "[0.1, 10]"),
    ("scan", "seed", -1, 2**32 - 1, "[0, 4294967295]"),
    ("identification", "periods", 10**6, 14, "[2, 64]"),
    ("identification", "seed", 2**40, 0, "[0, 4294967295]"),
    ("grid", "n", 10**7, 20_000, "[10, 20000]"),
    ("grid", "f_min_hz", 0.0, 1e-3, ">= 0.001"),
    ("design", "gain_margin_db", 1e4, 40.0, "(0, 40]"),
    ("design", "rho_min", 2.0, 1.0, "[1e-12, 1]"),
    ("design", "rho_start", 1.5, 1.0, "[1e-12, 1]"),
    ("design", "eta_max", 1.5, 0.0, "[0, 1]"),
    ("design", "alpha_max", 1e300, 1e15, "[1e-06, 1e+15]"),
    ("design", "tolerance", 1e-300, 1e-6, "[1e-06, 1]"),
    ("solvers", "multistart", 10**6, 100, "[1, 100]"),
]


@pytest.mark.parametrize("section,key,outside,inside,allowed", BOUNDS, ids=[f"{b[0]}.{b[1]}" for b in BOUNDS])
def test_every_bound_names_its_range(section, key, outside, inside, allowed):
    from casapeak.config import validate

    with pytest.raises(ex.ConfigError) as info:
        validate({section: {key: outside}})
    assert f"{section}.{key}: expected {'a value in ' if allowed[0] in '[(' else ''}{allowed}, got {outside!r}" \
        in str(info.value)
    raw = {section: {key: inside}}
    if key in ("rho_min", "rho_start"):
        raw["design"]["eta_max"] = 0.0
    if key == "eta_max":
        raw["design"]["rho_min"] = 0.5
    if key == "sample_rate_hz" or (section == "scan" and key == "constant_velocity_s"):
        raw["identification"] = {"enabled": False}
    validate(raw)


def test_frequencies_against_nyquist_and_simulation_size():
    from casapeak.config import validate

    with pytest.raises(ex.ConfigError) as info:
        validate({"controllers": {"sample_rate_hz": 800.0}, "grid": {"f_max_hz": 450.0}})
    text = str(info.value)
    assert "grid.f_max_hz (450 Hz) must be below the Nyquist frequency 400 Hz" in text
    assert "controllers.sample_rate_hz must exceed 1000 Hz" in text
    with pytest.raises(ex.ConfigError, match="would simulate about 3.9e\\+07 controller samples"):
        validate({"controllers": {"sample_rate_hz": 100_000.0}, "identification": {"periods": 64},
                  "scan": {"enabled": False}})


@pytest.mark.parametrize("argv,words", [
    (["--n", "10000000"], ["--n: expected a value in [2, 100000], got 10000000"]),
    (["--f-min-hz", "nan", "--f-max-hz", "inf"], ["--f-min-hz: expected a positive finite", "--f-max-hz"]),
])
def test_frd_numbers_out_of_range_are_usage_errors(capsys, tmp_path, earlier, argv, words):
    code, err = cli(capsys, "frd", STAGE_FMU, "--out", tmp_path / "x.npz", *argv)
    assert_cli_error(code, err, 2, ex.ConfigError, *words)
    assert not (tmp_path / "x.npz").exists()
    earlier.assert_intact()


def test_the_gershgorin_band_is_bounded():
    from casapeak.config import validate

    with pytest.raises(ex.ConfigError, match=r"expected \[lo, hi\] with 0 < lo < hi <= 100"):
        validate({"design": {"gershgorin_band": [0.5, 1e300]}})
    validate({"design": {"gershgorin_band": [0.5, 100.0]}})


def test_the_identification_memory_is_estimated_before_it_runs():
    # Measured (see casapeak/config.py): 14 periods at 10 kHz ran in a 2 GiB worker, 17 ran out of
    # memory; the estimate refuses from 15 on and says how many periods fit.
    from casapeak.config import validate

    validate({"identification": {"periods": 14}})
    with pytest.raises(ex.ConfigError, match="identification.periods can be at most 14"):
        validate({"identification": {"periods": 15}})
    with pytest.raises(ex.ConfigError, match="even with 2 periods: lower controllers.sample_rate_hz"):
        validate({"controllers": {"sample_rate_hz": 100_000.0}})
