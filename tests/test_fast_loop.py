"""The sample loop in C against its fall-back, the Python loop over ctypes (casapeak.scan.simulate.ENGINES).

The 'c' engine (casapeak/scan/c_loop.py) makes the same FMU calls as the ctypes loop, so the FMU's
derivatives and outputs are the same bits. What may differ is the rounding of the sums (the
controller product, the RK4 combination): the stated tolerance is 1e-9 of each axis's
peak-to-peak record, far above the few ulps measured (4e-12 on the paper's 1.68 s scan) and far
below anything the error spectrum or the design could see.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from casapeak.controllers import default_stage_controllers
from casapeak.exceptions import ExperimentError
from casapeak.scan import ClosedLoopSimulator
from casapeak.scan.c_loop import c_loop_unavailable, library

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
TWOMASS_ME = ROOT / "fmus" / "twomass_fmi2.fmu"
TWOMASS_CS = ROOT / "fmus" / "twomass_fmi2_cs.fmu"
#: the stated tolerance, relative to each axis's peak-to-peak record
TOLERANCE = 1e-9
N = 2500

needs_c = pytest.mark.skipif(library()[0] is None, reason=f"no C sample loop here: {library()[1]}")


@pytest.fixture(scope="module")
def controllers():
    return default_stage_controllers()


def _stage_signals(axes, n, seed=3):
    """A reference step on x, random forces on every axis, floor vibration, sensor noise."""
    rng = np.random.default_rng(seed)
    reference = np.zeros((len(axes), n))
    reference[0, n // 5:] = 2e-6
    feedforward = rng.normal(scale=[[2.0], [2.0], [0.05], [2.0], [0.05], [0.05]], size=(len(axes), n))
    exogenous = {name: rng.normal(scale=1e-3, size=n) for name in ("floor_acc_x", "floor_acc_y", "floor_acc_z")}
    noise = rng.normal(scale=1e-9, size=(len(axes), n))
    return dict(reference=reference, feedforward=feedforward, exogenous=exogenous, sensor_noise=noise)


def _run(fmu, controllers, engine, signals, n, **kwargs):
    with ClosedLoopSimulator(fmu, controllers, engine=engine, **kwargs) as sim:
        rec = sim.run(n, progress=False, **signals)
        return rec, sim.engine_info


def _assert_within_tolerance(rec, base):
    for name in ("position", "measured", "error", "command", "applied"):
        got, ref = getattr(rec, name), getattr(base, name)
        scale = np.ptp(ref, axis=1, keepdims=True)
        assert np.all(scale > 0), name
        worst = float(np.max(np.abs(got - ref) / scale))
        assert worst <= TOLERANCE, f"{name}: {worst:.3g} of the peak-to-peak record"


@needs_c
@pytest.mark.parametrize("engine", ["c"])
@pytest.mark.parametrize("delay, substeps", [(1, 1), (2, 2), (0, 1)])
def test_engine_matches_baseline_on_stage(controllers, engine, delay, substeps):
    axes = list(controllers.axis_order)
    signals = _stage_signals(axes, N)
    kwargs = dict(delay_samples=delay, substeps=substeps, parameters={"cogging_enable": 1.0})
    base, info_base = _run(STAGE_FMU, controllers, "ctypes", signals, N, **kwargs)
    rec, info = _run(STAGE_FMU, controllers, engine, signals, N, **kwargs)
    assert info_base == {"requested": "ctypes", "engine": "ctypes", "fallback_reason": None}
    assert info == {"requested": engine, "engine": engine, "fallback_reason": None}
    # the plant moved: a loop that did nothing would match trivially
    assert np.ptp(base.position[0]) > 1e-6
    _assert_within_tolerance(rec, base)


@needs_c
def test_c_engine_on_fmi2_model_exchange():
    """FMI 2 calls (GetReal/SetReal without the values count) on the two-mass FMU, a 1-state lag controller."""
    ctrl = {"x_load": (np.array([[0.5]]), np.array([[1.0]]), np.array([[-200.0]]), np.array([[-2000.0]]))}
    rng = np.random.default_rng(1)
    signals = dict(reference=np.full((1, N), 1e-4), feedforward=rng.normal(size=(1, N)),
                   exogenous={"d_F": rng.normal(scale=0.1, size=N)})
    kwargs = dict(actuators={"x_load": "F"}, stroke={"x_load": 1.0})
    base, _ = _run(TWOMASS_ME, ctrl, "ctypes", signals, N, **kwargs)
    rec, info = _run(TWOMASS_ME, ctrl, "auto", signals, N, **kwargs)
    assert info["engine"] == "c"
    assert np.ptp(base.position[0]) > 1e-5
    _assert_within_tolerance(rec, base)


def test_co_simulation_falls_back_to_baseline():
    """A Co-Simulation FMU: 'auto' runs the ctypes loop, says why, and gives the baseline's bits."""
    ctrl = {"x_load": (np.array([[0.5]]), np.array([[1.0]]), np.array([[-200.0]]), np.array([[-2000.0]]))}
    rng = np.random.default_rng(2)
    signals = dict(reference=np.full((1, 400), 1e-4), feedforward=rng.normal(size=(1, 400)))
    kwargs = dict(actuators={"x_load": "F"}, stroke={"x_load": 1.0})
    base, _ = _run(TWOMASS_CS, ctrl, "ctypes", signals, 400, **kwargs)
    rec, info = _run(TWOMASS_CS, ctrl, "auto", signals, 400, **kwargs)
    assert info["engine"] == "ctypes" and "CoSimulation FMU" in info["fallback_reason"]
    np.testing.assert_array_equal(rec.position, base.position)
    np.testing.assert_array_equal(rec.command, base.command)
    with pytest.raises(ExperimentError, match="engine='c' does not apply .*CoSimulation"):
        _run(TWOMASS_CS, ctrl, "c", signals, 400, **kwargs)


def test_unknown_engine(controllers):
    with pytest.raises(ExperimentError, match="engine must be one of"):
        ClosedLoopSimulator(STAGE_FMU, controllers, engine="fortran")


@needs_c
def test_scan_metadata_names_the_engine(controllers):
    from casapeak.scan import ScanSetpoint, run_scan

    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.02, accel_m_s2=20.0, start_m=-0.01, settle_s=0.01)
    res = run_scan(STAGE_FMU, controllers, sp, seed=0, progress=False)
    assert res.metadata["engine"] == {"requested": "auto", "engine": "c", "fallback_reason": None}
    with ClosedLoopSimulator(STAGE_FMU, controllers) as sim:
        assert c_loop_unavailable(sim.plant) is None
