"""Tests of casapeak.scan: setpoint, closed-loop engine over the FMU, constant-velocity scan.

The shipped stage FMU (fmus/stage6dof.fmu) is the plant; its independent linear statement is
``fmus.stage_model.linear_model`` (CasADi jacobians of the same equations), and the reference
closed loops are built here with numpy/scipy from that model and the controllers' own
frequency responses / discretisations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from casapeak.controllers import default_stage_controllers
from casapeak.exceptions import ExperimentError, InstabilityError, UnknownVariableError
from casapeak.loop import LOOP_DELAY_S, discrete_closed_loop
from casapeak.scan import ClosedLoopSimulator, ScanResult, ScanSetpoint, run_scan
from fmus.stage_model import DEFAULT_PARAMETERS, linear_model

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
FS = 10_000.0

# Reduced scan: 0.2 m/s (paper), the analysis window exactly 6 cogging periods (6 x 0.15 s) so
# that 6.67 Hz and its harmonics fall on FFT bins (1/0.9 s = 1.11 Hz bins).
PITCH_M = DEFAULT_PARAMETERS["cogging_pitch_m"][0]
V_M_S = 0.2
F_COG_HZ = V_M_S / PITCH_M
REDUCED = ScanSetpoint(velocity_m_s=V_M_S, scan_length_m=V_M_S * (0.1 + 6 / F_COG_HZ), accel_m_s2=5.0,
                       start_m=-0.1, settle_s=0.1, dwell_before_s=0.05, dwell_after_s=0.02)


@pytest.fixture(scope="module")
def controllers():
    return default_stage_controllers()


@pytest.fixture(scope="module")
def reduced_scan(controllers):
    return run_scan(STAGE_FMU, controllers, REDUCED, seed=1, progress=False)


# --- setpoint -----------------------------------------------------------------------------
@pytest.mark.parametrize("jerk", [None, 500.0])
def test_setpoint_profile_closed_form(jerk):
    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.3, accel_m_s2=5.0, jerk_m_s3=jerk, start_m=-0.15)
    t = np.arange(int(sp.duration_s * FS) + 2) / FS
    pos, vel, acc = sp.profile(t)
    # Known answers: constant velocity in the window; travel = scan + v * t_accel (symmetric ramps);
    # rest at both ends.
    t0, t1 = sp.constant_velocity_interval_s
    inside = (t >= t0) & (t < t1)
    np.testing.assert_allclose(vel[inside], 0.2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(acc[inside], 0.0, atol=1e-12)
    assert pos[0] == pytest.approx(-0.15) and pos[-1] == pytest.approx(-0.15 + sp.travel_m, abs=1e-12)
    assert sp.travel_m == pytest.approx(0.3 + 0.2 * sp.accel_time_s)
    # Independent check: position is the integral of velocity (trapezoid rule, O(h^2) exact to 1e-9 m).
    integral = -0.15 + np.concatenate([[0.0], np.cumsum((vel[1:] + vel[:-1]) / 2) / FS])
    np.testing.assert_allclose(pos, integral, atol=1e-8)
    assert np.max(np.abs(acc)) == pytest.approx(5.0, rel=1e-3)


def test_setpoint_rejects_bad_values():
    with pytest.raises(ExperimentError, match="velocity_m_s"):
        ScanSetpoint(velocity_m_s=-0.2)
    with pytest.raises(ExperimentError, match="jerk_m_s3 >= accel"):
        ScanSetpoint(velocity_m_s=0.2, accel_m_s2=5.0, jerk_m_s3=10.0)
    with pytest.raises(ExperimentError, match="settle_s"):
        ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.01, settle_s=0.1)


# --- the scan ----------------------------------------------------------------------------
def _cogging_line_amplitudes(controllers, freqs_hz):
    """|e_x| of the linearised continuous loop for the FMU's cogging force lines (known answer).

    e = -y, y = (I + P_u C e^{-s tau})^-1 P_d F_cog with P from the linear model without the
    cogging stiffness (it averages out over a pitch), C the controllers' own FRD, tau = LOOP_DELAY_S.
    """
    lm = linear_model(parameters={"cogging_enable": 0.0})
    idx_d = lm["inputs"].index("d_F_x")          # the cogging force acts at the CoG along x, as d_F_x
    w = 2 * np.pi * np.asarray(freqs_hz)
    out = []
    C_diag = controllers.frequency_responses(w)   # (6, n_freq)
    for k, wk in enumerate(w):
        G = lm["C"] @ np.linalg.solve(1j * wk * np.eye(lm["A"].shape[0]) - lm["A"], lm["B"])
        Pu, Pd = G[:, :6], G[:, idx_d]
        L = Pu @ np.diag(C_diag[:, k]) * np.exp(-1j * wk * LOOP_DELAY_S)
        y = np.linalg.solve(np.eye(6) + L, Pd)
        out.append(abs(y[0]))
    return np.array(out)


def test_scan_error_spectrum_has_the_cogging_line_and_harmonics(reduced_scan, controllers):
    res = reduced_scan
    spec = res.spectrum()
    f, amp = spec.freq_hz, np.abs(spec.value[0])
    df = f[1] - f[0]
    assert df == pytest.approx(F_COG_HZ / 6, rel=1e-3)  # the window is 6 cogging periods
    band = (f > 2.0) & (f < 40.0)
    f_peak = f[band][np.argmax(amp[band])]
    assert f_peak == pytest.approx(F_COG_HZ, abs=df / 2)  # 6.67 Hz = v / pitch
    # Each line (fundamental, 2nd, 3rd harmonic) is a local maximum far above the floor between lines.
    floor = np.median(amp[band])
    for n in (1, 2, 3):
        k = int(np.argmin(np.abs(f - n * F_COG_HZ)))
        assert amp[k] > amp[k - 2] and amp[k] > amp[k + 2]
        assert amp[k] > 20 * floor
    # Known answer: amplitude of each line = A_n |process sensitivity| of the linear loop (10 %).
    amps_n = np.array([DEFAULT_PARAMETERS[f"cogging_amp{n}_N"][0] for n in (1, 2, 3)])
    expected = amps_n * _cogging_line_amplitudes(controllers, F_COG_HZ * np.array([1, 2, 3]))
    measured = np.array([amp[int(np.argmin(np.abs(f - n * F_COG_HZ)))] for n in (1, 2, 3)])
    np.testing.assert_allclose(measured, expected, rtol=0.10)


def test_cogging_comes_from_the_fmu(controllers, reduced_scan):
    # Same scan with the FMU's cogging switched off by its parameter: the 6.67 Hz line vanishes.
    off = run_scan(STAGE_FMU, controllers, REDUCED, seed=1, progress=False, parameters={"cogging_enable": 0.0})
    f = off.spectrum().freq_hz
    k = int(np.argmin(np.abs(f - F_COG_HZ)))
    on_amp = abs(reduced_scan.spectrum().value[0, k])
    off_amp = abs(off.spectrum().value[0, k])
    assert off_amp < on_amp / 100
    assert off.metadata["parameters"] == {"cogging_enable": 0.0}


def test_reduced_scan_records_and_speed(reduced_scan):
    res = reduced_scan
    n_t = res.t_s.size
    assert res.error.shape == (6, n_t) == res.position.shape == res.command_force.shape
    assert res.axes == ("x", "y", "theta_z", "z", "theta_x", "theta_y")
    np.testing.assert_allclose(np.diff(res.t_s), 1 / FS, rtol=1e-9)
    t0, t1 = res.constant_velocity_window
    assert (t0, t1) == pytest.approx(REDUCED.constant_velocity_window_s)
    assert res.constant_velocity_mask.sum() == pytest.approx((t1 - t0) * FS, abs=1)
    # The scanned axis follows the setpoint to within the error; the error is r - y_measured.
    np.testing.assert_allclose(res.error, res.reference - res.measured, atol=1e-15)
    assert np.max(np.abs(res.error[0])) < 1e-3
    assert res.metadata["fmu_sha256"] and res.metadata["seed"] == 1
    assert res.metadata["stability"]["spectral_radius"] < 1
    # "runs in a few seconds": 1.2 s simulated at 10 kHz
    assert res.metadata["wall_s"] < 10.0


def test_same_seed_same_records(controllers):
    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.04, settle_s=0.05, start_m=0.0, dwell_before_s=0.01,
                      dwell_after_s=0.0)
    a = run_scan(STAGE_FMU, controllers, sp, seed=7, progress=False)
    b = run_scan(STAGE_FMU, controllers, sp, seed=7, progress=False)
    c = run_scan(STAGE_FMU, controllers, sp, seed=8, progress=False)
    for name in ("error", "position", "measured", "command_force"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.measured, c.measured)
    # the noise is seeded, the deterministic part is not: without noise the seeds agree
    d = run_scan(STAGE_FMU, controllers, sp, seed=7, progress=False, floor_vibration=None, sensor_noise=None)
    e = run_scan(STAGE_FMU, controllers, sp, seed=8, progress=False, floor_vibration=None, sensor_noise=None)
    assert np.array_equal(d.error, e.error)


def test_save_roundtrip_and_interrupt_leaves_nothing(controllers, tmp_path):
    sp = ScanSetpoint(velocity_m_s=0.2, scan_length_m=0.03, settle_s=0.05, dwell_before_s=0.01, dwell_after_s=0.0)
    target = tmp_path / "scan.npz"
    res = run_scan(STAGE_FMU, controllers, sp, seed=3, progress=False, save_to=target)
    back = ScanResult.load(target)
    assert np.array_equal(back.error, res.error) and back.axes == res.axes
    assert back.metadata["seed"] == 3 and (tmp_path / "scan.json").is_file()

    calls = []

    def interrupt(done, total):
        calls.append(done)
        if done >= 2000:
            raise KeyboardInterrupt

    other = tmp_path / "interrupted.npz"
    with pytest.raises(KeyboardInterrupt):
        run_scan(STAGE_FMU, controllers, sp, seed=3, progress=False, save_to=other, on_chunk=interrupt)
    assert calls == [1000, 2000]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.json", "scan.npz"]


# --- engine against an independent linear simulation ----------------------------------------
def test_engine_matches_exact_sampled_linear_loop(controllers):
    """Without cogging the FMU is linear: the loop must equal the exact ZOH recursion of the linear model,
    up to the RK4 truncation error, which falls as h^4 (classical RK4 global order)."""
    n = 600
    step = np.zeros((6, n))
    step[1, 50:] = 1e-6                       # a 1 um step on y
    errors = []
    # Reference: linear model, exact ZOH (expm), controllers' Tustin realisation, 1-sample delay.
    lm = linear_model(parameters={"cogging_enable": 0.0})
    A, B, C = lm["A"], lm["B"][:, :6], lm["C"]
    nx = A.shape[0]
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((6, nx + 6))]]) / FS)
    Ad, Bd = M[:nx, :nx], M[:nx, nx:]
    Ac, Bc, Cc, Dc = controllers.discretise(FS).block_diagonal.abcd
    xp, xc, u_applied = np.zeros(nx), np.zeros(Ac.shape[0]), np.zeros(6)
    y_ref = np.zeros((6, n))
    for k in range(n):
        y = C @ xp
        y_ref[:, k] = y
        e = step[:, k] - y
        cmd = Cc @ xc + Dc @ e
        xc = Ac @ xc + Bc @ e
        xp = Ad @ xp + Bd @ u_applied          # the previous command acts now (1-sample delay)
        u_applied = cmd
    scale = np.max(np.abs(y_ref), axis=1)
    for substeps in (1, 2):
        with ClosedLoopSimulator(STAGE_FMU, controllers, parameters={"cogging_enable": 0.0},
                                 substeps=substeps) as sim:
            rec = sim.run(n, reference=step, progress=False)
        errors.append(np.max(np.abs(rec.position - y_ref), axis=1) / scale)
    # The stepped axis is exact to 1e-6 of its response; the small coupled responses, carried by the
    # 450/720 Hz modes (omega h up to 0.45), to 2e-3 at one RK4 step per sample.
    assert errors[0][1] < 1e-6
    assert np.max(errors[0]) < 2e-3
    # halving the step divides the error by 2^4 = 16 (within 15 %) on every axis
    np.testing.assert_allclose(errors[0] / errors[1], 16.0, rtol=0.15)


def test_stability_check_matches_loop_module(controllers):
    """Spectral radius of the FD-linearised FMU loop = casapeak.loop.discrete_closed_loop on the linear model."""
    with ClosedLoopSimulator(STAGE_FMU, controllers) as sim:
        mine = sim.check_stability()["spectral_radius"]
    theirs = discrete_closed_loop(linear_model(), controllers, sample_rate_hz=FS, delay_samples=1)
    assert mine == pytest.approx(theirs.max_pole_magnitude, rel=1e-7)


# --- bad input -----------------------------------------------------------------------------
def test_scan_longer_than_stroke(controllers):
    with pytest.raises(ExperimentError, match="beyond the stroke"):
        run_scan(STAGE_FMU, controllers, ScanSetpoint(scan_length_m=0.5, start_m=-0.25), progress=False)


def test_unstable_loop_found_before_simulating(controllers):
    d = controllers.discretise(FS)
    hot = {a: (s.A, s.B, 30 * s.C, 30 * s.D) for a, s in d.axes.items()}   # 30x the gain: unstable
    calls = []
    with pytest.raises(InstabilityError, match="nothing was simulated"):
        run_scan(STAGE_FMU, hot, REDUCED, progress=False, on_chunk=lambda done, total: calls.append(done))
    assert calls == []


def test_sample_rate_too_low(controllers):
    with pytest.raises(ExperimentError, match="sample_rate_hz = 1000 Hz does not suit"):
        run_scan(STAGE_FMU, controllers, REDUCED, sample_rate_hz=1000.0, progress=False)


def test_mismatched_axis_names(controllers):
    two = {a: controllers.discretise(FS).axes[a] for a in ("x", "y")}
    with pytest.raises(ExperimentError, match="do not match the loop axes"):
        ClosedLoopSimulator(STAGE_FMU, two, axes=["x", "y", "z"])
    with pytest.raises(UnknownVariableError, match="theta_q"):
        ClosedLoopSimulator(STAGE_FMU, {"theta_q": two["x"]}, actuators={"theta_q": "F_x"})
    with pytest.raises(ExperimentError, match="setpoint axis 'w'"):
        run_scan(STAGE_FMU, controllers, ScanSetpoint(axis="w"), progress=False)
