"""Worker-process isolation: crashing, hanging, memory-hungry and misbehaving FMUs.

Known answers: each FMU is the hand-written C two-mass model of tests/fmu_factory.py compiled
with one deliberate failure (segfault = NULL read -> SIGSEGV, abort() -> SIGABRT, sleep loop ->
time limit, malloc+memset loop -> memory limit, NaN derivative, fmi2Error / fmi2Discard status,
NULL instance), so the error type and the signal or status in the message follow from the source.
The test process surviving each case is itself the check that isolation works.
"""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from casapeak.exceptions import FMUCallError, FMUCrashError, FMUTimeoutError
from casapeak.fmu import load_fmu

try:
    from tests import fmu_factory
except ImportError:
    import fmu_factory


@pytest.fixture(scope="session")
def factory_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu_factory_iso")


def bad(factory_dir, kind, site):
    return fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name=f"bad_{kind}_{site}",
                              fail_site=site, fail_kind=kind)


@pytest.mark.parametrize("site", ["instantiate", "derivatives"])
@pytest.mark.parametrize("kind,signal_name", [("segfault", "SIGSEGV"), ("abort", "SIGABRT")])
def test_crash_ends_the_worker_not_the_caller(factory_dir, kind, site, signal_name):
    path = bad(factory_dir, kind, site)
    with pytest.raises(FMUCrashError) as info:
        with load_fmu(path, isolated=True, timeout_s=20) as model:  # instantiate crashes here
            model.linearise()                                        # derivatives crash here
    text = str(info.value)
    assert str(path) in text and signal_name in text
    assert ("loading the FMU" if site == "instantiate" else "linearising") in text


def test_hang_hits_the_time_limit(factory_dir):
    path = bad(factory_dir, "hang", "derivatives")
    with load_fmu(path, isolated=True, timeout_s=1.0) as model:
        t0 = time.perf_counter()
        with pytest.raises(FMUTimeoutError) as info:
            model.linearise()
        elapsed = time.perf_counter() - t0
        pid = model._session.pid
    assert elapsed >= 1.0  # not before the limit; that it was the limit says the error below, not a clock
    text = str(info.value)
    assert str(path) in text and "time limit of 1 s" in text and "killed" in text
    with pytest.raises(ProcessLookupError):  # the hung worker is gone
        os.kill(pid, 0)


def test_hang_during_load_hits_the_time_limit(factory_dir):
    path = bad(factory_dir, "hang", "instantiate")
    with pytest.raises(FMUTimeoutError, match="did not finish loading the FMU within the time limit of 1.5 s"):
        load_fmu(path, isolated=True, timeout_s=1.5)


def test_runaway_memory_hits_the_memory_limit(factory_dir):
    path = bad(factory_dir, "alloc", "derivatives")
    limit = 512 << 20
    with load_fmu(path, isolated=True, timeout_s=30, memory_limit_bytes=limit) as model:
        with pytest.raises(FMUCrashError) as info:
            model.linearise()
    text = str(info.value)
    # malloc returns NULL at RLIMIT_AS; the FMU writes through it -> SIGSEGV; the peak RSS tells why
    assert "SIGSEGV" in text and "memory limit of 512 MiB" in text and "RLIMIT_AS" in text


@pytest.mark.parametrize("isolated", [True, False])
def test_nan_from_the_fmu(factory_dir, isolated):
    with load_fmu(bad(factory_dir, "nan", "derivatives"), isolated=isolated) as model:
        with pytest.raises(FMUCallError) as info:
            model.linearise()
    text = str(info.value)
    assert "fmi2GetDerivatives returned non-finite values" in text and "der(v1)=nan" in text


@pytest.mark.parametrize("isolated", [True, False])
@pytest.mark.parametrize("kind,status", [("error", "error"), ("null", "discard")])
def test_error_status_from_the_fmu(factory_dir, isolated, kind, status):
    with load_fmu(bad(factory_dir, kind, "derivatives"), isolated=isolated) as model:
        with pytest.raises(FMUCallError) as info:
            model.linearise()
    text = str(info.value)
    assert f"fmi2GetDerivatives returned status '{status}'" in text
    assert "der(v1)" in text  # the variables involved


@pytest.mark.parametrize("isolated", [True, False])
def test_failed_instantiation(factory_dir, isolated):
    with pytest.raises(FMUCallError, match="fmi2Instantiate .*trial instantiation.*Failed to instantiate"):
        load_fmu(bad(factory_dir, "null", "instantiate"), isolated=isolated)


def test_isolated_and_in_process_give_the_same_model(factory_dir):
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    with load_fmu(path, isolated=True) as iso, load_fmu(path, isolated=False) as local:
        a = iso.linearise(parameters={"m1": 5.0})
        b = local.linearise(parameters={"m1": 5.0})
        proc = iso._session._proc
    for name in "ABCD":
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_allclose(a.A, fmu_factory.twomass_matrices(m1=5.0)[0], rtol=1e-8, atol=1e-8)
    assert proc.returncode == 0  # close() ended the worker cleanly


def test_worker_restarts_after_a_crash(factory_dir):
    # a crash in one request does not make the model unusable: the next request gets a new worker
    path = bad(factory_dir, "segfault", "derivatives")
    with load_fmu(path, isolated=True) as model:
        first = model._session.pid
        folder = Path(model._session.folder)
        with pytest.raises(FMUCrashError):
            model.linearise()
        with pytest.raises(FMUCrashError):
            model.linearise()
        assert model._session.pid != first
        # the dead workers' extraction folders are the caller's to remove: one left at most
        assert len(list(folder.glob("casapeak_fmu_*"))) <= 1
    assert not folder.exists()


def test_warnings_from_the_worker_reach_the_caller(factory_dir):
    # At this point FD (step ~6e-6) differs from the exact DD by round-off only, ~1e-12..1e-9
    # relative (B: 1/0.7 is not a binary fraction): a tolerance of 1e-13 must warn, 1e-6 must not.
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="dd", directional=True)
    point = dict(parameters={"m1": 3.0, "m2": 0.7}, states=[0.1, 0.2, 0.3, 0.4])
    with load_fmu(path, isolated=True) as model:
        with pytest.warns(RuntimeWarning, match="directional derivatives and finite differences differ"):
            lin = model.linearise(crosscheck_rtol=1e-13, **point)
        quiet = model.linearise(crosscheck_rtol=1e-6, **point)  # filterwarnings=error: would fail
    assert lin.method == "directional"
    assert 0 < lin.crosscheck["max_rel"] < 1e-8
    np.testing.assert_array_equal(lin.A, quiet.A)


def test_bad_limits_are_refused(factory_dir):
    from casapeak.exceptions import DataError

    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    for kwargs in ({"timeout_s": 0}, {"timeout_s": float("inf")}, {"memory_limit_bytes": -1}):
        with pytest.raises(DataError, match="must be a positive number"):
            load_fmu(path, **kwargs)


def _simulate_static_deflection(context, stop_time_s):
    """Runs where the FMU lives: a Co-Simulation run with fmpy on the extracted folder."""
    import fmpy

    result = fmpy.simulate_fmu(str(context.unzip_dir), fmi_type="CoSimulation", stop_time=stop_time_s,
                               output_interval=0.01, start_values={"F1": 1.0, "c1": 20.0}, output=["x1"])
    return os.getpid(), float(result["x1"][-1])


def _segfault(context):
    import signal

    os.kill(os.getpid(), signal.SIGSEGV)  # what a NULL dereference in native code ends in


@pytest.mark.parametrize("isolated", [True, False])
def test_run_executes_fmu_work_where_the_fmu_lives(factory_dir, isolated):
    # Known answer: with a constant F1 = 1 N the statics give x2 = x1 and k1 x1 = F1, so
    # x1 -> 1/k1 = 0.01 m; c1 = 20 N s/m damps the slowest mode (zeta ~ 0.63) well within 3 s.
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    with load_fmu(path, isolated=isolated) as model:
        pid, x1 = model.run(_simulate_static_deflection, 3.0)
    assert (pid != os.getpid()) == isolated
    assert x1 == pytest.approx(0.01, rel=1e-4)


def test_crash_inside_run_is_contained(factory_dir):
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    with load_fmu(path, isolated=True) as model:
        with pytest.raises(FMUCrashError, match="while running segfault.*SIGSEGV"):
            model.run(_segfault)


# --- attacks: FMUs that misbehave on purpose against the process running them -----------------------
# Each attack FMU is the C two-mass model with one attack compiled in (tests/fmu_factory.py,
# CASAPEAK_FAIL_KIND 8..17), fired once in fmi2Instantiate, i.e. while `casapeak info` loads it.
# The evidence of an attack that worked is a marker file outside the worker's folder (or an
# abort() for a network socket), so containment is observed, not assumed.
ATTACK_TIMEOUT_S = 3.0


@pytest.fixture(scope="session")
def outside_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("outside_the_worker")


def attack_fmu(factory_dir, outside_dir, kind, **kwargs):
    marker = str(outside_dir / f"{kind}.marker")
    return fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name=f"attack_{kind}", fail_site="instantiate",
                              fail_kind=kind, marker=marker, shell=f"echo pwned > {marker}", **kwargs), Path(marker)


@pytest.fixture(scope="session")
def protections(factory_dir):
    """What the worker reports as applied on this machine (one benign worker)."""
    with load_fmu(fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass), isolated=True) as model:
        return {p["name"]: p for p in model.protections}


def need(protections, name):
    p = protections.get(name)
    if p is None or not p["active"]:
        pytest.skip(f"{name} is not active on this machine: {p['detail'] if p else 'not reported'}")


def _processes_left() -> list[str]:
    """Live (not zombie) processes the attacks could leave: an FMU's forked children and workers."""
    left = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1:stat.rindex(")")]
        state, ppid = stat[stat.rindex(")") + 2:].split()[:2]
        if state != "Z" and (comm == "cpk_orphan" or int(ppid) == os.getpid()):
            left.append(f"{entry.name} {comm}")
    return left


@pytest.fixture
def contained(tmp_path, monkeypatch):
    """Run `casapeak info` in this process with its own temp folder; afterwards nothing may be left."""
    import tempfile

    from casapeak import cli

    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    before = set(_processes_left())

    def run(path, *extra):
        t0 = time.perf_counter()
        code = cli.main(["info", str(path), "--timeout-s", str(ATTACK_TIMEOUT_S), *extra])
        return code, time.perf_counter() - t0

    yield run
    assert set(_processes_left()) <= before, "a process was left behind"
    assert list(temp.iterdir()) == [], "a temporary folder was left behind"


@pytest.mark.parametrize("kind,payload", [
    ("socket_payload", fmu_factory.pickled_reply_payload),
    ("forged", fmu_factory.forged_object_payload),
])
def test_a_crafted_reply_runs_nothing_in_the_caller(factory_dir, outside_dir, contained, capsys, kind, payload):
    marker = outside_dir / f"{kind}_reply.marker"
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name=f"attack_reply_{kind}",
                              fail_site="instantiate", fail_kind="socket_payload", payload=payload(str(marker)))
    code, _ = contained(path)
    assert code == 3
    assert "malformed reply" in capsys.readouterr().err
    assert not marker.exists()  # the shell command inside the pickle never ran


def test_a_stalled_frame_is_a_time_out(factory_dir, contained, capsys):
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="attack_stalled", fail_site="instantiate",
                              fail_kind="stalled_frame", payload=fmu_factory.stalled_frame_payload())
    code, elapsed = contained(path)
    assert code == 3 and elapsed >= ATTACK_TIMEOUT_S
    assert f"within the time limit of {ATTACK_TIMEOUT_S:g} s" in capsys.readouterr().err


def test_a_forked_child_is_refused_or_ended(factory_dir, outside_dir, contained, capsys):
    path, _ = attack_fmu(factory_dir, outside_dir, "fork_orphan")
    code, _ = contained(path)
    assert code == 0  # with seccomp fork fails; without it the group kill ends the child (below)


def test_the_whole_process_group_is_ended_without_the_sandbox(factory_dir, outside_dir):
    from casapeak.fmu.archive import check_archive
    from casapeak.fmu.worker import WorkerSession

    path, _ = attack_fmu(factory_dir, outside_dir, "fork_orphan")
    session = WorkerSession(check_archive(path), 1 << 26, timeout_s=ATTACK_TIMEOUT_S, sandbox=False)
    try:
        assert any("cpk_orphan" in p for p in _processes_left())  # the fork worked here
    finally:
        session.close()
    deadline = time.monotonic() + 60  # returns as soon as they are gone; the bound only ends a failure
    while any("cpk_orphan" in p for p in _processes_left()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any("cpk_orphan" in p for p in _processes_left())


@pytest.mark.parametrize("sandbox", [True, False])
def test_fork_then_segfault_is_a_crash_not_a_time_out(factory_dir, outside_dir, sandbox):
    from casapeak.fmu.archive import check_archive
    from casapeak.fmu.worker import WorkerSession

    path, _ = attack_fmu(factory_dir, outside_dir, "fork_segfault")
    # a crash, not FMUTimeoutError after the 20 s limit: the child holding the socket does not hide it
    with pytest.raises(FMUCrashError, match="SIGSEGV"):
        WorkerSession(check_archive(path), 1 << 26, timeout_s=20, sandbox=sandbox)
    time.sleep(0.1)
    assert not any("cpk_orphan" in p for p in _processes_left())


def test_a_raised_memory_limit_still_holds(factory_dir, outside_dir, contained, capsys):
    path, _ = attack_fmu(factory_dir, outside_dir, "raise_rlimit")
    code, _ = contained(path, "--memory-limit-mib", "256")
    err = capsys.readouterr().err
    assert code == 3 and "SIGSEGV" in err and "memory limit of 256 MiB" in err


def test_an_output_flood_is_capped(factory_dir, outside_dir, contained, capsys):
    path, _ = attack_fmu(factory_dir, outside_dir, "flood", flood_bytes=32 << 20)
    code, _ = contained(path)
    assert code == 0  # the FMU works after its flood; nothing was written to disk (fixture)


def test_the_kept_worker_output_is_capped_with_a_note(factory_dir, outside_dir):
    from casapeak.fmu.archive import check_archive
    from casapeak.fmu.worker import WorkerSession

    path, _ = attack_fmu(factory_dir, outside_dir, "flood", flood_bytes=32 << 20)
    session = WorkerSession(check_archive(path), 1 << 26, timeout_s=20, log_limit_bytes=1 << 16)
    try:
        deadline = time.monotonic() + 5
        while session._output.total < 32 << 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        text, kept = session._output.text(), session._output.kept_bytes
    finally:
        session.close()
    assert len(text) < (1 << 16) + 200 and "bytes of worker output dropped" in text
    assert kept <= 3 << 15  # what is held in memory stays capped too


def test_exec_of_a_shell_is_refused(factory_dir, outside_dir, contained, protections):
    need(protections, "seccomp")
    path, marker = attack_fmu(factory_dir, outside_dir, "exec_shell")
    code, _ = contained(path)
    assert code == 0 and not marker.exists()


def test_a_network_socket_is_refused(factory_dir, outside_dir, contained, protections):
    need(protections, "seccomp")
    path, _ = attack_fmu(factory_dir, outside_dir, "network")
    code, _ = contained(path)
    assert code == 0  # the FMU aborts (exit 3) if it can open an AF_INET or AF_INET6 socket


def test_writing_outside_the_worker_folder_is_refused(factory_dir, outside_dir, contained, protections):
    need(protections, "landlock")
    path, marker = attack_fmu(factory_dir, outside_dir, "write_outside")
    code, _ = contained(path)
    assert code == 0 and not marker.exists()


def test_closing_every_file_descriptor_ends_in_an_error(factory_dir, outside_dir, contained, capsys):
    path, _ = attack_fmu(factory_dir, outside_dir, "close_fds")
    code, _ = contained(path)
    assert code == 3
    assert "crashed while loading the FMU" in capsys.readouterr().err


def test_a_module_planted_in_the_working_folder_is_not_imported(factory_dir, tmp_path):
    import subprocess
    import sys

    marker = tmp_path / "planted.marker"
    work = tmp_path / "work"
    work.mkdir()
    for name in ("fmpy", "numpy", "casadi"):
        (work / f"{name}.py").write_text(f"open({str(marker)!r}, 'a').write('{name} imported\\n')\n")
    script = Path(sys.executable).with_name("casapeak")
    command = [str(script)] if script.exists() else [sys.executable, "-P", "-m", "casapeak"]
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    done = subprocess.run(command + ["info", str(path), "--timeout-s", "20"], cwd=work, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert not marker.exists(), marker.read_text()


def test_info_reports_the_protections(factory_dir, capsys):
    from casapeak import cli

    assert cli.main(["info", str(fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass))]) == 0
    out = capsys.readouterr().out
    assert "Protections" in out and "RLIMIT_AS" in out and "seccomp" in out and "landlock" in out


def test_sigterm_interrupts_a_run_and_leaves_nothing(tmp_path):
    # SIGTERM while a worker runs (the plant or the scan stage): exit 130, the manifest says
    # "interrupted", the worker's whole group is gone and no temporary folder is left.
    import json
    import signal
    import subprocess
    import sys

    from casapeak.config import default_config, dumps

    temp = tmp_path / "tmp"
    temp.mkdir()
    cfg = default_config()
    cfg["output"]["folder"] = str(tmp_path / "run")
    cfg["plant"]["fmu"] = str(Path(__file__).resolve().parents[1] / "fmus" / "stage6dof.fmu")
    (tmp_path / "study.toml").write_text(dumps(cfg))
    script = Path(sys.executable).with_name("casapeak")
    command = [str(script)] if script.exists() else [sys.executable, "-P", "-m", "casapeak"]
    env = dict(os.environ, TMPDIR=str(temp))
    proc = subprocess.Popen(command + ["design", str(tmp_path / "study.toml"), "--no-progress", "--no-report"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(temp.glob("casapeak_worker_*")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        assert list(temp.glob("casapeak_worker_*")), "no worker started"
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert json.loads((tmp_path / "run" / "manifest.json").read_text())["status"] == "interrupted"
    assert list(temp.iterdir()) == []
    for entry in Path("/proc").iterdir():  # no process still runs in the worker's folder
        try:
            assert str(temp) not in (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue


def _counting_work(context, steps):
    """Runs in the worker: a tqdm bar, drawn only where stderr is a terminal (as the scan's is)."""
    import sys

    from tqdm.auto import tqdm

    bar = tqdm(total=steps, desc="counting", disable=not sys.stderr.isatty())
    for _ in range(steps):
        time.sleep(0.12)  # longer than the forwarding interval: every step is sent
        bar.update(1)
    bar.close()
    return steps


def test_progress_of_work_in_the_worker_reaches_the_caller(factory_dir):
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)
    updates = []
    with load_fmu(path, isolated=True) as model:
        model._session.progress = updates.append
        assert model.run(_counting_work, 4) == 4
    assert [u["done"] for u in updates] == [1, 2, 3, 4, 4]
    assert all(u["desc"] == "counting" and u["total"] == 4 for u in updates)
    assert [u["closed"] for u in updates] == [False] * 4 + [True]


def test_the_folder_of_a_killed_caller_is_removed_by_the_next(factory_dir, tmp_path, monkeypatch):
    # A caller killed with SIGKILL cannot clean up; the next worker start removes its folder
    # (named after its pid), and leaves a folder of a live caller alone.
    import subprocess
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    ended = subprocess.Popen(["true"])
    ended.wait()
    stale = tmp_path / f"casapeak_worker_pid{ended.pid}_abc"
    live = tmp_path / f"casapeak_worker_pid{os.getppid()}_abc"
    for folder in (stale, live):
        (folder / "casapeak_fmu_x").mkdir(parents=True)
    with load_fmu(fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass), isolated=True):
        pass
    assert not stale.exists() and live.exists()


def test_the_protections_are_kept_in_the_plant_stage(tmp_path):
    from casapeak.config import SHIPPED_STAGE_FMU, default_config
    from casapeak.pipeline import Study
    from casapeak.study.plant import stage_plant
    from casapeak.results import RunFolder

    cfg = default_config()
    cfg["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    cfg["output"]["folder"] = str(tmp_path / "run")
    summary, _ = stage_plant(Study(cfg, RunFolder(tmp_path / "run", cfg), progress=False, log=lambda s: None))
    names = {p["name"]: p["active"] for p in summary["protections"]}
    assert {"RLIMIT_AS", "RLIMIT_CORE", "seccomp", "landlock", "no_new_privs"} <= set(names)
    assert names["RLIMIT_AS"] is True


def test_a_signal_to_the_caller_is_refused(factory_dir, outside_dir, contained, protections):
    import signal

    # seccomp refuses signals to other processes; Landlock from ABI 6 scopes them too
    scoped = protections.get("landlock", {}).get("active") and "no signals" in protections["landlock"]["detail"]
    if not (protections.get("seccomp", {}).get("active") or scoped):
        pytest.skip("neither seccomp nor Landlock's signal scope (ABI 6) is active on this machine")
    received = []
    previous = signal.signal(signal.SIGUSR2, lambda *a: received.append(a[0]))
    try:
        path, _ = attack_fmu(factory_dir, outside_dir, "signal_caller")
        code, _ = contained(path)
        time.sleep(0.1)
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert code == 0 and received == []
