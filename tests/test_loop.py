"""The linearised closed loop, the default controllers on the shipped stage, and the eq. (30) error filter.

References: python-control ``feedback`` / ``sample_system`` on SISO loops (independent closed-loop
poles), FRD algebra ``(I + P C)^-1`` and ``(I + P F C)^-1 (I + P C)`` with the exact delay
``e^{-j w tau}`` (casapeak.frd), steady-state sine response = ``T(j w)`` (linear systems), and
the margin targets the default controllers are tuned to (GM >= 6 dB, PM >= 30 deg, crossover 30-100 Hz, x 50-60 Hz).
"""

import math

import control
import numpy as np
import pytest

from casapeak.controllers import AxisController, ControllerSet, PeakFilter, default_stage_controllers
from casapeak.controllers import statespace
from casapeak.exceptions import DimensionError, InstabilityError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.loop import (
    LOOP_DELAY_S,
    apply_error_filter,
    check_closed_loop_stable,
    closed_loop,
    discrete_closed_loop,
    error_filter,
)
from casapeak.margins import circle, gershgorin_clearance, interaction_index, loop_margins

stage_model = pytest.importorskip("fmus.stage_model")

MASS = {"x": 25.0, "y": 25.0, "theta_z": 0.375, "z": 25.0, "theta_x": 0.2, "theta_y": 0.2}


@pytest.fixture(scope="module")
def plant():
    return stage_model.linear_model()


@pytest.fixture(scope="module")
def controllers():
    return default_stage_controllers()


def rigid_plant(axes):
    """Diagonal 1/(m s^2) per axis as a tuple (A, B, C, D)."""
    blocks = []
    for a in axes:
        blocks.append((np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0 / MASS[a]]]),
                       np.array([[1.0, 0.0]]), np.zeros((1, 1))))
    return statespace.block_diag(blocks)


def test_default_controllers_margins_on_stage(plant, controllers):
    w = 2 * np.pi * np.logspace(0, math.log10(4999.0), 5000)  # to Nyquist of the 10 kHz loop
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], w,
                             input_delay_s=LOOP_DELAY_S)
    C = controllers.frd(w)
    wg = paper_grid_rad_s()
    Pg = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], wg,
                              input_delay_s=LOOP_DELAY_S)
    lam = interaction_index(Pg)
    Cg = controllers.frd(wg)
    sigma, r_m = circle(4.0, 20.0)
    rows = []
    for i, a in enumerate(controllers.axis_order):
        assert plant["outputs"][i] == a
        m = loop_margins(P.response[i, i] * C.response[i, i], w)
        Lg = Pg.response[i, i] * Cg.response[i, i]
        gersh = gershgorin_clearance(Lg, lam, wg, m.crossover_hz)
        circ = np.min(np.abs(Lg + sigma)) - r_m
        rows.append((a, m.crossover_hz, m.gain_margin_db, m.phase_crossover_hz, m.phase_margin_deg, gersh, circ))
        assert 30.0 <= m.crossover_hz <= 100.0
        assert m.gain_crossovers_hz.size == 1  # no mode pokes above 0 dB
        assert m.gain_margin_db >= 6.0 and m.phase_margin_deg >= 30.0
        assert gersh > 0.0  # generalized Gershgorin band clear of -1 for f_c/2 <= f < 2 f_c (eq. 11)
        assert circ > 0.0   # outside the 4 dB / 20 deg circle without peak filter (eq. 20)
    assert 50.0 <= rows[0][1] <= 60.0
    print("\naxis  f_c[Hz]  GM[dB] @f[Hz]  PM[deg]  Gershgorin  circle(4dB,20deg)")
    for r in rows:
        print(f"{r[0]:8s} {r[1]:6.1f} {r[2]:6.2f} {r[3]:7.1f} {r[4]:7.1f} {r[5]:8.3f} {r[6]:8.3f}")


def test_default_closed_loop_stable_continuous_and_discrete(plant, controllers):
    cl = check_closed_loop_stable(plant, controllers)
    assert cl.is_stable and cl.max_real_part < -10.0
    assert cl.A.shape[0] == plant["A"].shape[0] + 6 * 3 + controllers.state_space()[0].shape[0]
    d = discrete_closed_loop(plant, controllers, 10_000.0, delay_samples=1)
    assert d.is_stable
    # the slowest closed-loop dynamics agree between the sampled loop and the 150 us model
    pc = np.sort(cl.poles.real)[::-1][:4]
    pd = np.sort(d.continuous_equivalent_poles().real)[::-1][:4]
    assert np.allclose(pc, pd, rtol=0.02)
    # with the paper's filter on x (rho = 0.0065, eta = 0) the loop stays stable
    cl_f = check_closed_loop_stable(plant, controllers, {"x": [PeakFilter(6.67, 0.0065, 0.0)]})
    assert cl_f.max_real_part < 0


def test_closed_loop_poles_against_python_control_siso():
    # diagonal rigid plant: the 6x6 poles are the union of the SISO loops' poles
    cs = default_stage_controllers()
    axes = cs.axis_order
    cl = closed_loop(rigid_plant(axes), cs, delay_s=LOOP_DELAY_S, pade_order=3)
    num, den = control.pade(LOOP_DELAY_S, 3)
    ref = []
    for a in axes:
        # all in state space: python-control's tf products lose the clustered poles near s = 0
        Pi = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0 / MASS[a]]], [[1.0, 0.0]], [[0.0]])
        Ci = control.ss(*cs[a].state_space())
        ref.extend(control.feedback(Pi * control.ss(control.tf(num, den)) * Ci, 1).poles())
    ref = np.sort_complex(np.asarray(ref))
    got = np.sort_complex(cl.poles)
    assert got.size == ref.size
    # match each pole to its nearest reference pole
    d = np.abs(got[:, None] - ref[None, :]).min(axis=1)
    assert np.all(d <= 1e-6 * np.maximum(np.abs(got), 1.0))
    # and the sampled loop against python-control's ZOH sampling with one sample of delay
    fs = 10_000.0
    dl = discrete_closed_loop(rigid_plant(axes[:1]), ControllerSet({"x": cs["x"]}), fs, delay_samples=1)
    Pz = control.sample_system(control.ss(*rigid_plant(axes[:1])), 1 / fs, method="zoh")
    Cz = control.ss(*cs["x"].discretise(fs), 1 / fs)
    zinv = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], 1 / fs)  # one sample of computation delay
    ref_z = np.sort_complex(control.feedback(Pz * zinv * Cz, 1).poles())
    got_z = np.sort_complex(dl.poles)
    dz = np.abs(got_z[:, None] - ref_z[None, :]).min(axis=1)
    assert np.all(dz < 1e-9)


def test_closed_loop_frd_matches_sensitivity(plant, controllers):
    w = 2 * np.pi * np.logspace(0, math.log10(500), 60)
    cl = closed_loop(plant, controllers)
    S_cl = cl.frd(w, outputs=[f"e_{a}" for a in controllers.axis_order],
                  inputs=[f"r_{a}" for a in controllers.axis_order])
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], w,
                             input_delay_s=LOOP_DELAY_S)
    I6 = FRD.identity(w, list(P.outputs))
    S = (I6 + P @ controllers.frd(w)).inv()
    # Pade(3) of 150 us is accurate to ~1e-9 in phase at 500 Hz
    assert np.max(np.abs(S_cl.response - S.response)) < 1e-6
    assert cl.inputs[6] == "du_x" and cl.outputs[12] == "u_x"
    assert "floor_acc_x" in cl.inputs and "d_F_z" in cl.inputs


def test_error_filter_matches_frd_and_time_domain(plant, controllers):
    filt = {"x": [PeakFilter(6.67, 0.05, 0.005)], "z": [PeakFilter(20.0, 0.02, 0.004)]}
    T = error_filter(plant, controllers, filt)
    w = 2 * np.pi * np.array([2.0, 6.67, 20.0, 55.0, 300.0])
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], w,
                             input_delay_s=LOOP_DELAY_S)
    I6 = FRD.identity(w, list(P.outputs))
    T_frd = (I6 + P @ controllers.with_filters(filt).frd(w)).inv() @ (I6 + P @ controllers.frd(w))
    T_ss = statespace.ss_response(T, 1j * w)
    assert np.max(np.abs(T_ss - T_frd.response)) < 1e-6
    # the peak filter cuts the error at its frequency by ~ the filter gain (rho/eta = 10)
    assert abs(T_frd[0, 0][1]) < 0.15
    # columns of axes without a filter are unit vectors (their (I - F) is zero)
    assert np.allclose(T_ss[:, 1, :], np.eye(6)[:, 1:2], atol=0)
    # time domain: a sine through apply_error_filter settles to T(j w) times the sine
    fs, f0 = 2_000.0, 6.67  # linear interpolation of a 20 Hz sine at 2 kHz: ~1e-4 relative error
    t = np.arange(0.0, 10.0, 1 / fs)
    e = np.zeros((6, t.size))
    e[0] = 1e-6 * np.sin(2 * np.pi * f0 * t)
    e[3] = 2e-6 * np.sin(2 * np.pi * 20.0 * t + 0.3)
    out = apply_error_filter(t, e, plant, controllers, filt)
    sel = t > 7.0  # transient of the filtered loop has decayed (slowest pole -2.1 1/s: e^-15)
    X = np.column_stack([np.sin(2 * np.pi * f0 * t[sel]), np.cos(2 * np.pi * f0 * t[sel]),
                         np.sin(2 * np.pi * 20 * t[sel]), np.cos(2 * np.pi * 20 * t[sel])])
    c = np.linalg.lstsq(X, out[0, sel], rcond=None)[0]
    assert abs((c[0] + 1j * c[1]) / 1e-6 - T_frd[0, 0][1]) < 1e-3 * abs(T_frd[0, 0][1])
    c = np.linalg.lstsq(X, out[3, sel], rcond=None)[0]
    assert abs((c[2] + 1j * c[3]) / (2e-6 * np.exp(0.3j)) - T_frd[3, 3][2]) < 1e-3
    # the build-up transient: at the start the filter has not acted yet (e_F(0) = e(0))
    assert np.allclose(out[:, 0], e[:, 0])
    # every output, coupling included, settles to T_i0(j w0) e_0 + T_i3(j 2 pi 20) e_3; the
    # linear interpolation of the samples costs about (w T)^2 / 12 relative: 3.7e-5 at 6.67 Hz and
    # 3.3e-4 at 20 Hz for T = 0.5 ms
    for i in range(6):
        c = np.linalg.lstsq(X, out[i, sel], rcond=None)[0]
        want0 = T_frd[i, 0][1] * 1e-6
        want3 = T_frd[i, 3][2] * 2e-6 * np.exp(0.3j)
        assert abs(c[0] + 1j * c[1] - want0) < 1e-4 * 1e-6, (i, abs(c[0] + 1j * c[1] - want0))
        assert abs(c[2] + 1j * c[3] - want3) < 5e-4 * 2e-6, (i, abs(c[2] + 1j * c[3] - want3))
    assert np.abs(out[4]).max() > 1e-8  # the coupling is really there (theta_x sees x and z)


def test_instability_is_reported(plant, controllers):
    wrong = dict(plant)
    wrong["B"] = plant["B"].copy()
    wrong["B"][:, 0] *= -1.0  # F_x with the wrong sign: positive feedback on x
    with pytest.raises(InstabilityError, match=r"Hz, damping"):
        check_closed_loop_stable(wrong, controllers)


def test_bad_input(plant, controllers):
    with pytest.raises(SpecificationError, match="unknown axes"):
        closed_loop(plant, controllers, {"w": [PeakFilter(6.67, 0.01)]})
    with pytest.raises(SpecificationError, match="no output"):
        closed_loop(plant, controllers, measured_outputs=["x", "y", "theta_z", "z", "theta_x", "phi"])
    with pytest.raises(SpecificationError, match="must be 6 different"):
        closed_loop(plant, controllers, control_inputs=["F_x", "F_x", "T_z", "F_z", "T_x", "T_y"])
    with pytest.raises(DimensionError, match="the controllers need 6"):
        closed_loop(rigid_plant(["x", "y"]), controllers)
    t = np.arange(0, 0.01, 1e-4)
    with pytest.raises(DimensionError, match=r"\(6, 100\)"):
        apply_error_filter(t, np.zeros((5, t.size)), plant, controllers, {"x": [PeakFilter(6.67, 0.01)]})
    with pytest.raises(SpecificationError, match="at least one peak filter"):
        error_filter(plant, controllers, {})
    one = ControllerSet({"x": AxisController("x", controllers["x"].blocks)})
    assert closed_loop(rigid_plant(["x"]), one).is_stable


@pytest.mark.parametrize("order", [1, 3, 5])
def test_pade_matches_python_control(order):
    from casapeak.loop import pade_coefficients, pade_delay

    num, den = pade_coefficients(LOOP_DELAY_S, order)
    rnum, rden = control.pade(LOOP_DELAY_S, order)
    assert np.allclose(num, rnum, rtol=1e-12) and np.allclose(den, rden, rtol=1e-12)
    w = 2 * np.pi * np.array([10.0, 100.0, 500.0])
    h = statespace.ss_response(pade_delay(LOOP_DELAY_S, order), 1j * w)[0, 0]
    assert np.allclose(np.abs(h), 1.0, rtol=1e-12)  # all-pass
    # phase error of the [n/n] approximant grows like (w tau)^(2n+1)
    assert abs(np.angle(h[0] * np.exp(1j * w[0] * LOOP_DELAY_S))) < (w[0] * LOOP_DELAY_S) ** (2 * order + 1) + 1e-14


def test_sampled_loop_margins_agree_with_the_150us_model(plant, controllers):
    # the digital loop (ZOH plant, Tustin controllers, one sample of computation delay) against
    # the continuous model with LOOP_DELAY_S = 1.5 samples: measured within 0.02 dB / 0.06 deg
    from casapeak.loop import discrete_loop_response
    from casapeak.margins import axis_margins

    w = 2 * np.pi * np.logspace(0, math.log10(4990.0), 4000)
    Ld = discrete_loop_response(plant, controllers, w, 10_000.0, delay_samples=1)
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], w,
                             input_delay_s=LOOP_DELAY_S)
    mc = axis_margins(P, controllers)
    md = axis_margins(Ld, np.ones((6, w.size)))  # Ld already contains the controllers
    for i, a in enumerate(controllers.axis_order):
        d = md[plant["outputs"][i]]
        assert abs(d.crossover_hz - mc[a].crossover_hz) < 0.05
        assert abs(d.gain_margin_db - mc[a].gain_margin_db) < 0.1
        assert abs(d.phase_margin_deg - mc[a].phase_margin_deg) < 0.2


def test_plant_channels_picked_by_name(plant, controllers):
    # the same plant with its inputs and outputs in another order gives the same closed loop
    rng = np.random.default_rng(1)
    pi = rng.permutation(len(plant["inputs"]))
    po = rng.permutation(len(plant["outputs"]))
    shuffled = {"A": plant["A"], "B": plant["B"][:, pi], "C": plant["C"][po], "D": plant["D"][np.ix_(po, pi)],
                "inputs": [plant["inputs"][i] for i in pi], "outputs": [plant["outputs"][i] for i in po]}
    a = closed_loop(plant, controllers)
    b = closed_loop(shuffled, controllers)
    assert np.allclose(np.sort_complex(a.poles), np.sort_complex(b.poles), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("variant", [{"mass_kg": 20.0}, {"mass_kg": 30.0},
                                     {"Jxx_kg_m2": 0.16, "Jyy_kg_m2": 0.24, "Jzz_kg_m2": 0.3}])
def test_default_controllers_keep_margins_for_20_percent_inertia_errors(variant):
    # the nominal controllers on a stage whose masses/inertias are off by up to 20 %: the
    # brief's minimum (GM >= 4 dB, PM >= 20 deg) holds with room (measured >= 7.1 dB, >= 41 deg)
    plant = stage_model.linear_model(variant)
    cs = default_stage_controllers()
    w = 2 * np.pi * np.logspace(0, math.log10(4999.0), 3000)
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], w,
                             input_delay_s=LOOP_DELAY_S)
    from casapeak.margins import axis_margins

    for a, m in axis_margins(P, cs).items():
        assert m.gain_margin_db >= 6.0 and m.phase_margin_deg >= 30.0, (a, m)
        assert 30.0 <= m.crossover_hz <= 100.0
    assert check_closed_loop_stable(plant, cs).is_stable


@pytest.mark.parametrize("order", [1, 2, 3, 5, 8])
def test_pade_coefficients_equal_the_closed_form(order):
    # [n/n] Pade of e^{-s tau} (Baker & Graves-Morris, Pade Approximants, eq. 1.2.8):
    # den = sum_k c_k (tau s)^k, num = sum_k (-1)^k c_k (tau s)^k, c_k = (2n-k)! n! / ((2n)! k! (n-k)!)
    from casapeak.loop import pade_coefficients

    n, tau = order, LOOP_DELAY_S
    c = np.array([math.factorial(2 * n - k) * math.factorial(n)
                  / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k)) for k in range(n + 1)])
    den = (c * tau ** np.arange(n + 1))[::-1]
    num = (c * (-tau) ** np.arange(n + 1))[::-1]
    got_num, got_den = pade_coefficients(tau, order)
    np.testing.assert_allclose(got_num, num / den[0], rtol=1e-14, atol=0)
    np.testing.assert_allclose(got_den, den / den[0], rtol=1e-14, atol=0)


def test_zoh_equals_the_augmented_matrix_exponential(plant):
    # exact ZOH (Franklin, Powell & Workman, Digital Control, eq. 4.59):
    # expm([[A, B], [0, 0]] T) = [[Ad, Bd], [0, I]]; C and D unchanged
    import scipy.linalg

    from casapeak.loop import zoh

    A, B = np.asarray(plant["A"], float), np.asarray(plant["B"], float)
    C, D = np.asarray(plant["C"], float), np.asarray(plant["D"], float)
    n, m, T = A.shape[0], B.shape[1], 1e-4
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * T, B * T
    E = scipy.linalg.expm(M)
    for got, ref in zip(zoh((A, B, C, D), 1 / T), (E[:n, :n], E[:n, n:], C, D)):
        assert np.max(np.abs(got - ref)) <= 1e-14 * np.max(np.abs(ref))
