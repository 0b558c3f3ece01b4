"""Fleet tuning on a LocalCluster of 2 workers: config, robust design, held-out scans, lost workers.

Sizes are reduced (grid of 200 points, 0.6 s constant-velocity scans, no identification) so a
small fleet of 3-4 variants runs in seconds per variant. References: numpy's seeded Generator for
the distributions; the paper's conditions (24), (26), (28) written out again in numpy from the
variants' stored plant and controller FRDs and casapeak.controllers.PeakFilter (not the design
package's CasADi rows) for the robust filter.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from casapeak.cli import main
from casapeak.config import SHIPPED_STAGE_FMU, default_config, validate
from casapeak.config_types import thaw
from casapeak.exceptions import ConfigError
from casapeak.fleet import ClusterError, fleet_client, fleet_from_dict, run_fleet
from casapeak.fleet.config import load_fleet
from casapeak.fleet.robust import design_robust, disturbance_envelope
from casapeak.fleet.tasks import design_inputs

# accel_m_s2 is not ScanSetpoint's default (5 m/s^2), so a held-out scan that rebuilt the setpoint
# from defaults would be another experiment (test_held_out_scan_is_the_studys_own_experiment)
SMALL_STUDY = {"grid": {"n": 200}, "scan": {"constant_velocity_s": 0.6, "accel_m_s2": 4.0},
               "identification": {"enabled": False}}


def small_fleet(variants, held_out=(), **extra) -> dict:
    raw = {"study": copy.deepcopy(SMALL_STUDY), "variants": [dict(v) for v in variants],
           "split": {"held_out": list(held_out)}}
    raw.update(extra)
    return raw


TRAINING = [{"name": "light", "parameters": {"mass_kg": 23.5, "cogging_amp1_N": 5.8}},
            {"name": "heavy", "parameters": {"mass_kg": 26.5, "cogging_amp1_N": 4.3, "mode1_freq_hz": 465.0}}]
HELD = {"name": "spare", "parameters": {"mass_kg": 25.5, "cogging_amp1_N": 5.2, "meas_point_y_m": -0.021}}
# A negatively damped torsion mode: the fixed controllers cannot stabilise it, the study stops.
BROKEN = {"name": "broken", "parameters": {"mode1_damping": -0.3}}


@pytest.fixture(scope="module")
def client():
    with fleet_client(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def fleet_run(client, tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet")
    fleet = fleet_from_dict(small_fleet(TRAINING + [HELD, BROKEN], held_out=["spare"]))
    return fleet, out, run_fleet(fleet, out, client=client, progress=False)


# --- configuration -------------------------------------------------------------------------------
def test_distributions_are_the_seeded_numpy_draws():
    raw = {"study": SMALL_STUDY, "split": {"held_out_count": 2, "seed": 3},
           "distributions": [{"prefix": "m", "count": 5, "seed": 11, "parameters": {
               "mass_kg": {"distribution": "uniform", "low": 22.5, "high": 27.5},
               "mode1_freq_hz": {"distribution": "normal", "mean": 450.0, "std": 7.5}}}]}
    fleet = fleet_from_dict(raw)
    # Reference: numpy's Generator with the (seed, parameter index) streams the file format defines.
    mass = np.random.default_rng([11, 0]).uniform(22.5, 27.5, 5)
    mode = np.random.default_rng([11, 1]).normal(450.0, 7.5, 5)
    assert [v.name for v in fleet.variants] == ["m01", "m02", "m03", "m04", "m05"]
    np.testing.assert_array_equal([v.parameters["mass_kg"] for v in fleet.variants], mass)
    np.testing.assert_array_equal([v.parameters["mode1_freq_hz"] for v in fleet.variants], mode)
    held = sorted(int(i) for i in np.random.default_rng(3).choice(5, size=2, replace=False))
    assert [v.name for v in fleet.held_out] == [f"m{i + 1:02d}" for i in held]
    assert len(fleet.training) == 3
    assert fleet_from_dict(raw).variants == fleet.variants        # same file, same fleet


def test_fleet_tables_are_checked_by_the_study_validator_and_frozen():
    import dataclasses
    import pickle

    from casapeak.config import StudyConfig

    raw = small_fleet(TRAINING, held_out=["light"], fleet={"ship_fmu": "yes", "variant_report": True},
                      robust={"alpha_mni": 1.0, "alpha_min": -2.0})
    raw["split"]["seed"] = -1
    raw["study"]["grid"] = {"nn": 200}
    raw["variants"][1] = {**TRAINING[1], "parameters": {"mass_kg": "heavy"}}
    with pytest.raises(ConfigError) as err:
        fleet_from_dict(raw)
    problems = err.value.problems
    for expected in ("fleet.ship_fmu: expected true/false, got str 'yes'",
                     "fleet.variant_report: unknown key (did you mean 'variant_reports'?)",
                     "robust.alpha_mni: unknown key (did you mean 'alpha_min'?)",
                     "robust.alpha_min: expected > 0, got -2.0",
                     "split.seed: expected a value in [0, 4294967295], got -1",
                     "study: grid.nn: unknown key (did you mean 'n'?)",
                     "variants[1].parameters['mass_kg']: expected number, got 'heavy'"):
        assert any(p.startswith(expected) for p in problems), (expected, problems)
    assert len(problems) == 7, problems
    fleet = fleet_from_dict(small_fleet(TRAINING, held_out=["light"], robust={"alpha_min": 2e5}))
    assert isinstance(fleet.base, StudyConfig) and fleet.base.grid.n == 200
    assert (fleet.robust_alpha_min, fleet.split.held_out, fleet.ship_fmu) == (2e5, ("light",), False)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fleet.robust.alpha_min = 1.0
    with pytest.raises(TypeError):
        fleet.variants[0].parameters["mass_kg"] = 1.0
    assert pickle.loads(pickle.dumps(fleet)) == fleet                 # sent to Dask workers


def test_bad_fleet_reports_every_problem_with_close_matches():
    raw = small_fleet([{"name": "a", "parameters": {"mass_kgg": 25.0}},
                       {"name": "a", "parameters": {"cogging_amp_N": 5.0}}],
                      held_out=["b"], robust={"peak_frequency_hz": -1.0})
    raw["distributions"] = [{"count": 0, "parameters": {"mass_kg": {"distribution": "gauss", "mean": 1}}}]
    with pytest.raises(ConfigError) as err:
        fleet_from_dict(raw)
    text = "\n".join(err.value.problems)
    assert "'mass_kgg'" in text and "'mass_kg'" in text                 # the close match is named
    assert "'cogging_amp_N'" in text and "cogging_amp1_N" in text
    assert "['a'] appear more than once" in text
    assert "no variant is named 'b'" in text
    assert "robust.peak_frequency_hz" in text
    assert "distributions[0].count" in text and "'gauss'" in text
    assert len(err.value.problems) >= 7


def test_cli_fleet_with_an_unknown_parameter_is_a_usage_error(tmp_path, capsys):
    path = tmp_path / "fleet.toml"
    path.write_text('[[variants]]\nname = "a"\nparameters = { cogging_amp_1_N = 5.0 }\n')
    assert main(["fleet", str(path), "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "'cogging_amp_1_N'" in err and "cogging_amp1_N" in err
    assert not (tmp_path / "out").exists()          # refused before any cluster or folder


def test_variant_fmu_files_are_checked_against_their_own_parameters():
    from casapeak.config import REPO_ROOT

    other = str(REPO_ROOT / "fmus" / "twomass_fmi2.fmu")
    ok = fleet_from_dict(small_fleet([TRAINING[0], {"name": "tm", "fmu": other, "parameters": {"m1": 2.0}}]))
    assert ok.variant("tm").fmu == other and ok.variant("light").fmu == str(SHIPPED_STAGE_FMU)
    with pytest.raises(ConfigError) as err:      # the stage's mass is not a parameter of the two-mass FMU
        fleet_from_dict(small_fleet([{"name": "tm", "fmu": other, "parameters": {"mass_kg": 2.0}},
                                     {"name": "gone", "fmu": "no/such.fmu"}]))
    text = "\n".join(err.value.problems)
    assert "'mass_kg'" in text and "twomass_fmi2.fmu" in text
    assert "no FMU file" in text and "'gone'" in text


def test_every_variant_held_out_is_refused():
    with pytest.raises(ConfigError, match="at least one must be for training"):
        fleet_from_dict(small_fleet(TRAINING, held_out=["light", "heavy"]))


def test_init_fleet_writes_the_shipped_eight_machines(tmp_path):
    path = tmp_path / "fleet.toml"
    assert main(["init", str(path), "--fleet"]) == 0
    fleet = load_fleet(path)
    assert len(fleet.variants) == 8 and len(fleet.training) == 6 and len(fleet.held_out) == 2
    from casapeak.fmu import check_archive

    start = {v.name: v.start for v in check_archive(SHIPPED_STAGE_FMU).description.variables}
    for v in fleet.variants:   # the tolerances of the shipped fleet, against the FMU's own start values
        assert abs(v.parameters["mass_kg"] / start["mass_kg"] - 1) <= 0.10
        assert abs(v.parameters["mode2_freq_hz"] / start["mode2_freq_hz"] - 1) <= 0.05
        assert abs(v.parameters["cogging_amp1_N"] / start["cogging_amp1_N"] - 1) <= 0.20
        assert abs(v.parameters["meas_point_x_m"] - start["meas_point_x_m"]) <= 2e-3 + 1e-15
    assert len({v.parameters["mass_kg"] for v in fleet.variants}) == 8


# --- the cluster ---------------------------------------------------------------------------------
def test_unreachable_scheduler_is_a_clear_error_within_the_time_limit(tmp_path):
    with socket.socket() as s:      # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    with pytest.raises(ClusterError, match="cannot reach the Dask scheduler") as err:
        with fleet_client(scheduler=address, connect_timeout_s=1.0):
            pass
    assert address in str(err.value)
    path = tmp_path / "fleet.toml"
    assert main(["init", str(path), "--fleet"]) == 0
    assert main(["fleet", str(path), "--out", str(tmp_path / "out"), "--scheduler", address,
                 "--connect-timeout-s", "1"]) == 2


def test_local_cluster_leaves_the_environment_as_it_was():
    before = dict(os.environ)
    with fleet_client(workers=1) as c:
        env = c.run(lambda: dict(os.environ))
    assert dict(os.environ) == before
    (worker_env,) = env.values()
    assert "MALLOC_TRIM_THRESHOLD_" not in worker_env or "MALLOC_TRIM_THRESHOLD_" in before


# --- a small fleet end to end --------------------------------------------------------------------
def test_fleet_json_and_failing_variant_recorded(fleet_run):
    fleet, out, result = fleet_run
    summary = json.loads((out / "fleet.json").read_text())
    by_name = {v["name"]: v for v in summary["variants"]}
    assert set(by_name) == {"light", "heavy", "spare", "broken"}
    assert by_name["broken"]["status"] == "failed"
    assert by_name["broken"]["error_type"] == "InstabilityError" and "unstable" in by_name["broken"]["error"]
    for name in ("light", "heavy", "spare"):
        v = by_name[name]
        assert v["status"] == "complete" and v["alpha"] > 0 and 0 < v["rho"] <= 1
        assert (out / "variants" / name / "design.json").is_file()     # the same folders as 'casapeak design'
        assert v["margins"]["gain_margin_db"] > 0
    assert summary["robust"]["status"] == "designed"
    assert "broken" in summary["robust"]["error"]          # designed without it, and said so
    assert (out / "fleet_report.html").is_file()
    assert result.report == out / "fleet_report.html"


def test_robust_alpha_is_at_most_each_training_variants_own(fleet_run):
    _, _, result = fleet_run
    own = {v["name"]: v["alpha"] for v in result.variants if v["role"] == "training" and v["status"] == "complete"}
    alpha = result.robust["alpha"]["x"]
    rtol = default_config()["design"]["tolerance"]
    # The robust feasible set is inside each variant's (more plants, larger |d|): alpha cannot be higher.
    assert all(alpha <= a * (1 + rtol) for a in own.values()), (alpha, own)
    agreement = result.robust["axes"]["x"]["agreement"]
    assert agreement["within_tolerance"] and agreement["alpha_nlp"] and agreement["alpha_cccp"]


def _filter_polynomials(params: list, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fn(jw), Fd(jw) of the product of the peak filters (casapeak.controllers.PeakFilter, eq. 1)."""
    from casapeak.controllers import PeakFilter

    Fn, Fd = np.ones(w.size, complex), np.ones(w.size, complex)
    for p in params:
        f = PeakFilter(p["freq_hz"], p["rho"], p["eta"])
        nr, ni = f.numerator_response(w)
        dr, di = f.denominator_response(w)
        Fn, Fd = Fn * (nr + 1j * ni), Fd * (dr + 1j * di)
    return Fn, Fd


def _numpy_conditions(inp: dict, d_abs: np.ndarray, params: list, alpha: float, config: dict) -> dict:
    """Worst margins of (24), (26), (28) on one variant, written out in numpy (paper eqs. 20-22)."""
    from casapeak.margins import circle, interaction_index, loop_margins

    P, C = inp["plant"], inp["controllers"]
    w = P.omega
    G = P.response[0, 0] * C.response[0, 0]
    Fn, Fd = _filter_polynomials(params, w)
    sigma, r_m = circle(config.design.gain_margin_db, config.design.phase_margin_deg)
    fc = loop_margins(G, w).crossover_hz
    lo, hi = config.design.gershgorin_band
    band = (w / (2 * np.pi) >= lo * fc) & (w / (2 * np.pi) < hi * fc)
    lam = np.asarray(interaction_index(P))
    V = G * Fn + Fd
    return {"circle": np.min(1 - r_m * np.abs(Fd) / np.abs(G * Fn + sigma * Fd)),
            "gershgorin": np.min(1 - lam[band] * np.abs(G * Fn)[band] / np.abs(V)[band]),
            "sensitivity": np.min(1 - alpha * d_abs * np.abs(Fd) / np.abs(V))}


def test_robust_filter_satisfies_20_to_22_for_every_training_variant(fleet_run):
    fleet, out, result = fleet_run
    training = [v["name"] for v in result.variants if v["role"] == "training" and v["status"] == "complete"]
    inputs = {n: design_inputs(out / "variants" / n) for n in training}
    d_env = disturbance_envelope(inputs, ["x"])["x"]
    alpha, params = result.robust["alpha"]["x"], result.robust["filters"]["x"]
    for name, inp in inputs.items():
        m = _numpy_conditions(inp, d_env, params, alpha, fleet.base)
        assert m["circle"] >= -1e-9 and m["gershgorin"] >= -1e-9 and m["sensitivity"] >= -1e-6, (name, m)
    # The alpha the robust filter certifies on each variant's own |d| (fleet.json), against numpy.
    for row in result.variants:
        if row["status"] == "complete":
            inp = design_inputs(out / "variants" / row["name"])
            expected = _alpha_star_numpy(inp, inp["d_abs"]["x"], params, fleet.base)
            assert row["axes"]["x"]["margins_robust_filter"]["alpha_star"] == pytest.approx(expected, rel=1e-9)
            if row["role"] == "training":
                assert expected >= alpha * (1 - 1e-9)        # its own |d| is inside the envelope
    # ... and the bound binds for some variant: 1 % more alpha fails (22) somewhere (it is the largest).
    worst = min(_numpy_conditions(inp, d_env, params, alpha * 1.011, fleet.base)["sensitivity"]
                for inp in inputs.values())
    assert worst < 0


def test_held_out_variant_scanned_with_the_robust_filter(fleet_run):
    _, out, result = fleet_run
    (held,) = result.robust["held_out"]
    assert held["name"] == "spare" and held["status"] == "complete"
    assert held["change_percent"] < 0 and held["p2p_with"] < held["p2p_without"]
    # The same baseline and window as the study's own verification stage (its own filter).
    own = json.loads((out / "variants" / "spare" / "verification.json").read_text())
    assert held["p2p_without"] == own["axes"]["x"]["p2p_without"]
    stored = json.loads((out / "variants" / "spare" / "robust_verification.json").read_text())
    assert stored["filters"] == result.robust["filters"]
    assert result.robust["held_out_all_lowered"] is True


def test_rerun_resumes_every_study_and_the_held_out_scan(fleet_run, client):
    fleet, out, first = fleet_run
    manifest = json.loads((out / "variants" / "light" / "manifest.json").read_text())
    again = run_fleet(fleet, out, client=client, progress=False, report=False)
    kept = json.loads((out / "variants" / "light" / "manifest.json").read_text())
    for stage, entry in manifest["stages"].items():
        assert kept["stages"][stage]["finished_unix"] == entry["finished_unix"]     # not recomputed
    assert again.robust["alpha"] == first.robust["alpha"]
    verification = json.loads((out / "variants" / "spare" / "robust_verification.json").read_text())
    assert again.robust["held_out"][0]["change_percent"] == verification["change_percent"]


def _alpha_star_numpy(inp, d_abs, params, config) -> float:
    """Largest alpha of (22) with (20)/(21) holding, in closed form (0 if they fail)."""
    m = _numpy_conditions(inp, d_abs, params, 1.0, config)
    if m["circle"] < 0 or m["gershgorin"] < 0:
        return 0.0
    w = inp["plant"].omega
    G = inp["plant"].response[0, 0] * inp["controllers"].response[0, 0]
    Fn, Fd = _filter_polynomials(params, w)
    keep = d_abs > 0
    return float(np.min(np.abs(G * Fn + Fd)[keep] / (d_abs[keep] * np.abs(Fd)[keep])))


def test_infeasible_robust_problem_names_the_variants(fleet_run):
    fleet, out, result = fleet_run
    names = ["light", "heavy", "spare"]      # three plants, so the culprits can be a proper subset
    inputs = {n: design_inputs(out / "variants" / n) for n in names}
    config = fleet.base
    d_env = disturbance_envelope(inputs, ["x"])["x"]
    common = design_robust(inputs, config)
    # alpha_min between the variants' alphas at the common filter: some can meet it, some cannot.
    alphas = [_alpha_star_numpy(inputs[n], d_env, common.filters["x"], config) for n in names]
    alpha_min = float(np.sqrt(min(alphas) * max(alphas)))
    config = config.with_values({"design.alpha_min": alpha_min, "design.alpha_max": 10 * alpha_min})
    rd = design_robust(inputs, config)
    assert rd.status == "infeasible" and rd.culprits
    assert set(rd.culprits) < set(names), (rd.culprits, alphas)       # a proper subset
    assert all(n in rd.error for n in rd.culprits)
    diag = rd.diagnosis["x"]
    # Independent check at the reported common filter: culprits below alpha_min, the others not.
    for n in names:
        a = _alpha_star_numpy(inputs[n], d_env, diag["params"], config)
        assert (a < config.design.alpha_min) == (n in rd.culprits), (n, a, config.design.alpha_min)
    assert diag["alpha_common_best"] == pytest.approx(common.alpha["x"], rel=0.02)


def test_fleet_with_infeasible_robust_design_keeps_the_variant_designs(fleet_run, client, tmp_path):
    import shutil

    fleet, first_out, result = fleet_run
    out = tmp_path / "fleet"
    shutil.copytree(first_out / "variants", out / "variants")       # resume the studies, keep the original
    raw = thaw(fleet.raw)                                            # the frozen tables, editable
    raw["robust"] = {"alpha_min": 3.0 * max(v["alpha"] or 0 for v in result.variants)}
    again = run_fleet(fleet_from_dict(raw), out, client=client, progress=False)
    assert again.robust["status"] == "infeasible" and again.robust["culprits"]
    assert again.robust["held_out"] == []
    by_name = {v["name"]: v for v in again.variants}
    assert by_name["light"]["alpha"] == pytest.approx(next(v["alpha"] for v in result.variants if v["name"] == "light"))
    assert "infeasible" in (out / "fleet_report.html").read_text()


# --- lost workers ----------------------------------------------------------------------------------
def _kill_worker_running(client, *needles: str, when=lambda: True, timeout_s: float = 120.0) -> int:
    """SIGKILL the worker process that holds a task whose key contains every one of ``needles``; its pid.

    Every needle, not any: a killed worker also loses the other variants' finished tasks, which Dask
    then runs again under a ``-try2`` key of their own, so ``-try2`` alone can name the wrong variant.
    The task must be executing on that worker, not only assigned to it (the scheduler's
    ``processing()`` lists queued tasks too): a queued task is given to another worker when its
    worker dies, so killing the worker it waits on would not cost it an attempt.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        # (a worker that is being restarted does not answer: passed over this round)
        for address, keys in client.run(_executing_keys, on_error="ignore").items():
            if any(all(n in k for n in needles) for k in keys) and when():
                pid = client.run(os.getpid, workers=[address])[address]
                os.kill(pid, signal.SIGKILL)
                return pid
        time.sleep(0.05)
    raise AssertionError(f"no task with {needles!r} started within {timeout_s} s")


def _executing_keys(dask_worker) -> list[str]:
    """The keys of the tasks a Dask worker is executing now (run on the worker by ``client.run``)."""
    return [str(ts.key) for ts in dask_worker.state.executing]


def _run_in_thread(fleet, out, client):
    box = {}

    def target():
        try:
            box["result"] = run_fleet(fleet, out, client=client, progress=False, report=False)
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box


def _no_half_written_files(folder: Path):
    assert not list(folder.rglob("*.tmp")), list(folder.rglob("*.tmp"))
    manifest = json.loads((folder / "manifest.json").read_text())
    import hashlib

    for stage, entry in manifest["stages"].items():
        for filename, digest in entry["files"].items():
            assert hashlib.sha256((folder / filename).read_bytes()).hexdigest() == digest, (stage, filename)


def test_worker_killed_mid_study_is_retried_once(client, tmp_path):
    fleet = fleet_from_dict(small_fleet([TRAINING[0]]))
    folder = tmp_path / "variants" / "light"

    def started():    # mid-run: the study has written at least one stage
        try:
            return bool(json.loads((folder / "manifest.json").read_text())["stages"])
        except (OSError, ValueError, KeyError):
            return False

    thread, box = _run_in_thread(fleet, tmp_path, client)
    _kill_worker_running(client, "fleet-study-light-", when=started)
    thread.join(300)
    assert "error" not in box, box.get("error")
    (row,) = box["result"].variants
    assert row["status"] == "complete" and row["attempts"] == 2
    _no_half_written_files(folder)
    assert json.loads((folder / "manifest.json").read_text())["status"] == "complete"


def test_worker_lost_twice_records_the_variant_as_failed(client, tmp_path):
    fleet = fleet_from_dict(small_fleet([TRAINING[1]]))
    thread, box = _run_in_thread(fleet, tmp_path, client)
    _kill_worker_running(client, "fleet-study-heavy-")
    _kill_worker_running(client, "fleet-study-heavy-", "-try2")
    thread.join(300)
    assert "error" not in box, box.get("error")
    (row,) = box["result"].variants
    assert row["status"] == "failed" and row["attempts"] == 2
    assert "worker lost twice" in row["error"] and row["error_type"] == "KilledWorker"
    # a writer killed mid-write leaves its temporary file; after the last attempt the fleet removes it
    assert row["stale_temporaries_removed"] >= 0
    assert box["result"].robust["status"] == "failed"          # no training variant left, said so
    if (tmp_path / "variants" / "heavy" / "manifest.json").exists():
        _no_half_written_files(tmp_path / "variants" / "heavy")


# --- a scheduler and a worker started with Dask's own commands -------------------------------------
def test_fleet_on_dask_scheduler_and_worker_commands_with_shipped_fmu(tmp_path):
    import subprocess
    import sys

    from casapeak.fleet.tasks import materialise_fmu

    dask_cli = Path(sys.executable).with_name("dask")
    file = tmp_path / "scheduler.json"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    procs = [subprocess.Popen([str(dask_cli), "scheduler", "--scheduler-file", str(file), "--port", "0",
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        with pytest.raises(ClusterError, match="has no worker"):       # reachable, but nobody to run the tasks
            with fleet_client(scheduler=address, connect_timeout_s=1.0):
                pass
        procs.append(subprocess.Popen([str(dask_cli), "worker", "--scheduler-file", str(file), "--nthreads", "1",
                                       "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        address = json.loads(file.read_text())["address"]
        path = tmp_path / "fleet.toml"
        lines = ["[fleet]", "ship_fmu = true", "", "[study.grid]", "n = 200", "[study.scan]",
                 "constant_velocity_s = 0.6", "[study.identification]", "enabled = false", "",
                 "[[variants]]", 'name = "light"', "parameters = { mass_kg = 23.5, cogging_amp1_N = 5.8 }"]
        path.write_text("\n".join(lines) + "\n")
        assert load_fleet(path).ship_fmu
        code = main(["fleet", str(path), "--out", str(tmp_path / "out"), "--scheduler", address,
                     "--connect-timeout-s", "30", "--no-progress"])
        assert code == 0
        summary = json.loads((tmp_path / "out" / "fleet.json").read_text())
        (row,) = summary["variants"]
        assert row["status"] == "complete" and summary["cluster"]["workers"] == 1
        # The worker ran the study on its own copy of the FMU, named by content.
        plant = json.loads((tmp_path / "out" / "variants" / "light" / "plant.json").read_text())
        shipped = materialise_fmu(validate({"plant": {"fmu": "x"}}), SHIPPED_STAGE_FMU.read_bytes()).plant.fmu
        assert plant["fmu"] == shipped and plant["fmu"] != str(SHIPPED_STAGE_FMU)
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_report_figures_carry_the_fleet_numbers(fleet_run):
    from matplotlib.figure import Figure

    from casapeak.fleet.report import plot_alpha_spread, plot_held_out, plot_margins

    _, out, result = fleet_run
    summary = json.loads((out / "fleet.json").read_text())
    done = [v for v in summary["variants"] if v["status"] == "complete"]
    drawn = plot_alpha_spread(Figure().add_subplot(), summary)
    assert drawn["names"] == [v["name"] for v in done]
    np.testing.assert_array_equal(drawn["alpha"], [v["alpha"] for v in done])
    assert drawn["robust_alpha"] == summary["robust"]["alpha"]["x"]
    held = plot_held_out(Figure().add_subplot(), summary)
    np.testing.assert_array_equal(held["p2p_with"], [h["p2p_with"] for h in summary["robust"]["held_out"]])
    margins = plot_margins(Figure().add_subplot(), summary, "phase_margin_deg")
    np.testing.assert_array_equal(margins["robust"],
                                  [v["axes"]["x"]["margins_robust_filter"]["phase_margin_deg"] for v in done])
    assert "broken" in (out / "fleet_report.html").read_text()      # the failed variant is in the table


def test_held_out_scan_is_the_studys_own_experiment(fleet_run):
    # verification_scan with a study's own designed filters must give that study's own verification
    # stage result to the bit: the same setpoint (settle time, start), controllers, disturbance and
    # seed (casapeak.pipeline.scan_call), only run from the fleet's task instead of the stage.
    from casapeak.config import load_config
    from casapeak.fleet.tasks import verification_scan

    _, out, _ = fleet_run
    folder = out / "variants" / "spare"
    config = load_config(folder / "config.toml").with_values({"output.folder": str(folder)})
    own = json.loads((folder / "verification.json").read_text())
    filters = json.loads((folder / "design.json").read_text())["filters"]
    again = verification_scan(config, filters, folder)
    for axis, row in own["axes"].items():
        assert again["axes"][axis]["p2p_with"] == pytest.approx(row["p2p_with"], rel=1e-12, abs=0), axis
        assert again["axes"][axis]["p2p_without"] == row["p2p_without"]


def test_every_entry_of_variants_and_distributions_is_checked_at_once():
    # Each [[variants]] / [[distributions]] entry: a table, with known keys, an fmu that is a path.
    uniform = {"distribution": "uniform", "low": 22.5, "high": 27.5}
    raw = small_fleet([TRAINING[0], {"name": "b", "parameters": {"mass_kg": 25.0}, "colour": "red"}])
    raw["variants"] += [7, {"name": "c", "fmu": 3}]
    raw["distributions"] = [{"prefix": "d", "count": 1, "sed": 2, "fmu": ["x"], "parameters": {"mass_kg": uniform}},
                            "x"]
    with pytest.raises(ConfigError) as err:
        fleet_from_dict(raw)
    problems = err.value.problems
    for expected in ("variants[1].colour: unknown key",
                     "variants[2]: expected a table with name, parameters and/or fmu",
                     "variants[3].fmu: expected string, got int 3",
                     "distributions[0].sed: unknown key (did you mean 'seed'?)",
                     "distributions[0].fmu: expected string, got list ['x']",
                     "distributions[1]: expected a table with prefix, count, seed and parameters"):
        assert any(p.startswith(expected) for p in problems), (expected, problems)
    with pytest.raises(ConfigError, match=r"variants: expected an array of tables \[\[variants\]\]"):
        fleet_from_dict({"study": SMALL_STUDY, "variants": {"name": "a"}})


class KilledWorker(Exception):
    """Named as distributed's, which the coordinator tells by its name (distributed's own needs the
    scheduler's worker state to be raised)."""


def _write_half_then_lose_the_worker(folder: str):
    """Run on a worker: a writer's temporary file left in ``folder``, then the task ends as a lost
    worker's does."""
    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / ".manifest.json.12345.0123456789ab.tmp").write_text("{half")
    raise KilledWorker("simulated: the worker died mid-write")


def test_temporaries_of_a_task_lost_for_the_last_time_are_removed(client, tmp_path):
    """A task whose worker is lost on both attempts, each leaving a half-written temporary file:
    the coordinator removes it after the last attempt (a next task would have, none comes) and
    the record counts it; the failure is recorded as such."""
    from casapeak.fleet.run import _run_tasks

    folder = tmp_path / "variants" / "v"
    records = _run_tasks(client, {"v": (_write_half_then_lose_the_worker, (str(folder),))}, "study", False, "t",
                         {"v": folder})
    rec = records["v"]
    assert rec["status"] == "failed" and rec["attempts"] == 2 and rec["error_type"] == "KilledWorker"
    assert rec["stale_temporaries_removed"] == 1
    assert not list(folder.rglob("*.tmp"))
