"""FMU work of a study runs in a worker when plant.isolated: a crash there ends the worker, not the run."""

import ctypes

import pytest

from casapeak import exceptions as ex
from casapeak.config import SHIPPED_STAGE_FMU, default_config
from casapeak.pipeline import Study
from casapeak.study.context import fmu_work
from casapeak.results import RunFolder


def study(tmp_path, isolated):
    cfg = default_config()
    cfg["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    cfg["plant"]["isolated"] = isolated
    cfg["plant"]["timeout_s"] = 20.0
    cfg["output"]["folder"] = str(tmp_path / "run")
    return Study(cfg, RunFolder(tmp_path / "run", cfg), progress=False, log=lambda s: None)


def test_a_segfault_in_the_worker_is_an_error_that_names_the_fmu(tmp_path):
    st = study(tmp_path, isolated=True)
    st.run.save_stage("plant", {"kept": True})
    with pytest.raises(ex.FMUCrashError) as info:
        fmu_work(st, ctypes.string_at, 0)   # reads address 0: SIGSEGV, in the worker
    assert "stage6dof.fmu" in str(info.value) and "SIGSEGV" in str(info.value)
    assert st.run.has_stage("plant")          # what was finished is still there


def test_isolated_and_in_process_give_the_same_answer(tmp_path):
    # a pure function of its arguments: the worker returns exactly what the caller would compute
    assert fmu_work(study(tmp_path / "a", True), sum, [1.5, 2.25]) == fmu_work(study(tmp_path / "b", False), sum,
                                                                                [1.5, 2.25]) == 3.75


def test_one_worker_serves_every_fmu_stage_and_runs_the_c_loop(tmp_path):
    """The study keeps one worker (one pid for all its FMU work), restarts it after a crash, and
    the worker, which may not start a compiler, runs the C sample loop the caller built."""
    import os

    from casapeak.controllers import default_stage_controllers
    from casapeak.scan import ScanSetpoint, run_scan
    from casapeak.scan.c_loop import library

    st = study(tmp_path, isolated=True)
    try:
        first, second = fmu_work(st, os.getpid), fmu_work(st, os.getpid)
        assert first == second != os.getpid()
        with pytest.raises(ex.FMUCrashError):
            fmu_work(st, ctypes.string_at, 0)
        assert fmu_work(st, os.getpid) not in (first, os.getpid())   # a new worker after the crash
        sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.02, accel_m_s2=20.0, start_m=-0.01, settle_s=0.01)
        res = fmu_work(st, run_scan, SHIPPED_STAGE_FMU, default_stage_controllers(), sp, progress=False)
        expected = "c" if library()[0] is not None else "ctypes"
        assert res.metadata["engine"]["engine"] == expected, res.metadata["engine"]
    finally:
        st.close()
