"""Tests of casapeak.scan.identify: multisine design, sampled reference FRD, closed-loop identification.

Known answers: the hand-derived two-mass model (fmus.twomass.linear_model) for the FMI 2.0 FMU in
Model Exchange and Co-Simulation, the stage's CasADi linear model (fmus.stage_model.linear_model)
for the 6x6 FMI 3.0 FMU, python-control's ZOH discretisation for the sampled reference, and
Parseval for the excitation's RMS.
"""

from __future__ import annotations

from pathlib import Path

import control
import numpy as np
import pytest

from casapeak.controllers import PID, AxisController, ControllerSet, default_stage_controllers
from casapeak.exceptions import ExperimentError
from casapeak.frd import FRD
from casapeak.scan import compare_frd, design_multisine, identify_frd, sampled_plant_frd
from fmus import stage_model, twomass

ROOT = Path(__file__).resolve().parents[1]
STAGE_FMU = ROOT / "fmus" / "stage6dof.fmu"
TWOMASS_FMU = ROOT / "fmus" / "twomass_fmi2.fmu"
TWOMASS_CS_FMU = ROOT / "fmus" / "twomass_fmi2_cs.fmu"
FS = 10_000.0


def _twomass_controller():
    # PID on the collocated motor position, crossover ~15 Hz on the 5 kg total mass
    m, wc = 5.0, 2 * np.pi * 15
    kp = m * wc ** 2 / 3
    return ControllerSet({"x_motor": AxisController("x_motor", [PID(kp=kp, ki=kp * 2 * np.pi * 2, kd=m * wc,
                                                                    derivative_filter_hz=150.0)])})


# --- design and reference ---------------------------------------------------------------------
def test_multisine_design_rms_bins_and_seed():
    d = design_multisine(2, FS, band_hz=(1, 300), resolution_hz=2.0, rms=[3.0, 0.5], knee_hz=50.0,
                         rng=np.random.default_rng(5))
    assert d.period_samples == 5000 and d.bins[0] == 1 and d.bins[-1] == 150
    for j, rms in enumerate((3.0, 0.5)):
        x = d.period_signal(j)
        assert np.sqrt(np.mean(x ** 2)) == pytest.approx(rms, rel=1e-12)     # Parseval
        X = np.abs(np.fft.rfft(x)) * 2 / x.size
        off = np.ones(X.size, bool)
        off[d.bins] = False
        assert np.max(X[off]) < 1e-12 * np.max(X)                             # energy only on the bins
        np.testing.assert_allclose(X[d.bins], d.amplitudes[j], rtol=1e-9)
    # flat to the knee, proportional to f above it
    a = d.input_amplitudes[0]
    assert a[0] == pytest.approx(a[24]) and a[149] == pytest.approx(a[24] * 300 / 50)
    again = design_multisine(2, FS, band_hz=(1, 300), resolution_hz=2.0, rms=[3.0, 0.5], rng=np.random.default_rng(5))
    assert np.array_equal(again.phases_rad, d.phases_rad)
    # the output cap lowers exactly the bins whose output would exceed it (response 2 per unit input)
    cap = 2.0 * np.median(d.amplitudes, axis=1)
    capped = d.capped(np.full(d.amplitudes.shape, 2.0), cap)
    np.testing.assert_allclose(capped.amplitudes, np.minimum(d.amplitudes, cap[:, None] / 2.0), rtol=1e-12)
    # wanted frequencies are rounded to the bins of the period, duplicates merged
    from casapeak.frd import paper_grid_rad_s

    g = design_multisine(1, FS, omega=paper_grid_rad_s(), resolution_hz=1.0)
    assert g.bins[0] == 1 and g.bins[-1] == 500 and np.all(np.diff(g.bins) > 0)
    with pytest.raises(ExperimentError, match="whole samples"):
        design_multisine(1, FS, resolution_hz=3.0)
    with pytest.raises(ExperimentError, match="Nyquist"):
        design_multisine(1, FS, band_hz=(1, 6000))


def test_sampled_plant_frd_against_python_control():
    lm = twomass.linear_model()
    A, B, C, D = lm["A"], lm["B"][:, :1], lm["C"][:2], lm["D"][:2, :1]
    w = 2 * np.pi * np.linspace(1, 400, 57)
    mine = sampled_plant_frd(A, B, C, D, w, FS, delay_samples=1)
    sysd = control.sample_system(control.ss(A, B, C, D), 1 / FS, method="zoh")
    z = np.exp(1j * w / FS)
    ref = np.stack([sysd(zk) for zk in z], axis=-1).reshape(2, 1, -1) / z[None, None, :]
    np.testing.assert_allclose(mine.response, ref, rtol=1e-9)


# --- identification ---------------------------------------------------------------------------
@pytest.mark.parametrize("path, kind", [(TWOMASS_FMU, "ModelExchange"), (TWOMASS_CS_FMU, "CoSimulation")])
def test_twomass_identified_against_hand_derived_model(path, kind):
    ident = identify_frd(path, _twomass_controller(), actuators={"x_motor": "F"}, band_hz=(2, 300),
                         resolution_hz=2.0, periods=3, amplitude=2.0, kind=kind, progress=False)
    assert ident.metadata["fmu_interface"] == kind
    lm = twomass.linear_model()
    ref = sampled_plant_frd(lm["A"], lm["B"][:, :1], lm["C"][:1], lm["D"][:1, :1], ident.frd.omega, FS, 1)
    cmp = compare_frd(ident.frd, ref, (2, 300), mag_tol=0.01, phase_tol_deg=1.0)[("x_motor", "F")]
    assert cmp["ok"], cmp
    # The noise estimate is consistent with the actual error: the median over bins of
    # |error| / standard error is ~0.8 for a t-distribution with periods - 1 = 2 degrees of freedom.
    err = np.abs(ident.frd.response - ref.response)
    assert np.median(err / ident.noise_std) < 2.0
    if kind == "CoSimulation":
        assert ident.metadata["stability"]["checked"] is False


@pytest.fixture(scope="module")
def stage_ident():
    return identify_frd(STAGE_FMU, default_stage_controllers(), band_hz=(2, 300), resolution_hz=2.0, periods=3,
                        transient_periods=1, seed=0, progress=False)


def test_stage_6x6_identified_against_linearised_model(stage_ident):
    ident = stage_ident
    lm = stage_model.linear_model()      # at rest at x = 0, where the experiment runs (cogging stiffness included)
    ref = sampled_plant_frd(lm["A"], lm["B"][:, :6], lm["C"], lm["D"][:, :6], ident.frd.omega, FS, 1,
                            inputs=lm["inputs"][:6], outputs=lm["outputs"])
    assert ident.frd.shape == (6, 6) and ident.frd.inputs == tuple(lm["inputs"][:6])
    cmp = compare_frd(ident.frd, ref, (2, 300), mag_tol=0.01, phase_tol_deg=1.0)
    for i, out in enumerate(lm["outputs"]):
        entry = cmp[(out, lm["inputs"][i])]
        assert entry["ok"], (out, entry)       # diagonal: 1 % and 1 deg over 2-300 Hz
    # Off-diagonal elements, relative to their column's diagonal (the Gershgorin scale): 2 %; they
    # are noise-limited (an off-diagonal element is 20-40 dB below the diagonal, so is its SNR), so
    # the check that matters is that the error agrees with the noise estimate element by element.
    assert max(v["max_error_rel_diagonal"] for v in cmp.values()) < 0.02
    err = np.abs(ident.frd.response - ref.response)
    assert np.all(np.median(err / ident.noise_std, axis=-1) < 2.0)
    assert ident.metadata["design"]["compensated_by_input_sensitivity"] is True


def test_frd_without_loop_delay(stage_ident):
    ident = stage_ident
    lm = stage_model.linear_model()
    P = FRD.from_state_space(lm["A"], lm["B"][:, :6], lm["C"], lm["D"][:, :6], ident.frd.omega)
    # Removing (d + 1/2) samples leaves the continuous plant up to the ZOH's second-order sinc error,
    # |sin(x)/x - 1| <= x^2/6 with x = pi f / fs (0.15 % at 300 Hz), plus the estimate's noise.
    est = ident.frd_without_loop_delay().diagonal_elements()
    ref = P.diagonal_elements()
    sel = ident.frd.freq_hz <= 300
    np.testing.assert_allclose(np.abs(est[:, sel] / ref[:, sel]), 1.0, atol=0.01)
    assert np.max(np.degrees(np.abs(np.angle(est[:, sel] / ref[:, sel])))) < 1.0


def test_excitation_beyond_stroke_found_before_simulating():
    with pytest.raises(ExperimentError, match="beyond its stroke"):
        identify_frd(STAGE_FMU, default_stage_controllers(), band_hz=(2, 300), resolution_hz=2.0, amplitude=1e4,
                     max_output_per_bin=None, progress=False)
    # A Co-Simulation FMU cannot be linearised: the stroke is enforced during the run.
    with pytest.raises(ExperimentError, match="left its stroke"):
        identify_frd(TWOMASS_CS_FMU, _twomass_controller(), actuators={"x_motor": "F"}, band_hz=(2, 100),
                     resolution_hz=2.0, amplitude=2.0, stroke={"x_motor": 1e-7}, progress=False)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_closed_loop_responses_by_blocks_equal_the_whole_loop(delay):
    """T_y = (I + G K)^-1 G and T_u = (I + K G)^-1 (G = P_zoh z^-d) against (zI - F)^-1 of the
    whole sampled loop of casapeak.loop.discrete_closed_loop, the matrices check_stability builds."""
    from casapeak.scan import ClosedLoopSimulator
    from casapeak.scan.identify import _closed_loop_responses

    omega = 2 * np.pi * np.array([1.0, 6.67, 47.0, 120.0, 449.0, 452.0, 720.0, 2000.0])
    with ClosedLoopSimulator(STAGE_FMU, default_stage_controllers(), delay_samples=delay) as sim:
        sim.check_stability()
        T_y, T_u = _closed_loop_responses(sim, omega)
        F, B_cmd, C_y, U_x = sim.closed_loop_matrices
    z = np.exp(1j * omega / sim.sample_rate_hz)
    X = np.linalg.solve(z[:, None, None] * np.eye(F.shape[0])[None] - F[None],
                        np.broadcast_to(B_cmd.astype(complex), (z.size, *B_cmd.shape)))
    ref_y = np.moveaxis(C_y @ X, 0, -1)
    ref_u = np.moveaxis(U_x @ X, 0, -1) + np.eye(B_cmd.shape[1])[:, :, None]
    # Both are rounding-level solutions of the same equations; at 1 Hz, where |K G| ~ 1e4,
    # T_u = (I + K G)^-1 loses about four digits in either form: 1e-7 of the largest entry per
    # frequency (1.4e-8 measured), far below what the excitation's shaping could notice.
    for got, ref in ((T_y, ref_y), (T_u, ref_u)):
        scale = np.max(np.abs(ref), axis=(0, 1), keepdims=True)   # per frequency
        assert np.max(np.abs(got - ref) / scale) < 1e-7
