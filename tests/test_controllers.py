"""Controller blocks, axis controllers and the controller set.

References: python-control transfer functions built from the textbook formulas (independently of
the blocks' own coefficients), the Tustin frequency-warping identity
``H_d(e^{j w T}) = H_c(j c tan(w T / 2))`` (exact for any bilinear map, c = 2/T or the prewarped
constant), analytic gains of notch/peak/lead at their centre, and the textbook disturbance-observer
property ``P/(1 + P C_eq) = P (1 - Q)/(1 + P C_pre)`` when ``P = P_n`` (Ohnishi et al. 1996).
"""

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casapeak.controllers import (
    PID,
    AxisController,
    ControllerSet,
    DisturbanceObserver,
    LowPass,
    Notch,
    PeakFilter,
    PhaseLead,
    default_stage_controllers,
)
from casapeak.controllers import statespace
from casapeak.exceptions import ExperimentError, SpecificationError

W = 2 * np.pi * np.logspace(-1, 3.5, 400)  # 0.1 Hz .. 3.2 kHz, rad/s
S = control.tf("s")
FS = 10_000.0


def tf_eval(sys, w):
    return np.asarray(sys(1j * w)).ravel()


def rel_err(a, b):
    return np.max(np.abs(a - b) / np.abs(b))


def reference_tfs():
    """(block, python-control TF from the textbook formula)."""
    wd = 2 * np.pi * 300.0
    kp, ki, kd = 2.0e5, 3.0e6, 600.0
    wc = 2 * np.pi * 50
    phi = math.radians(40)
    a = (1 + math.sin(phi)) / (1 - math.sin(phi))
    wz, wp = wc / math.sqrt(a), wc * math.sqrt(a)
    w1, w2 = 2 * np.pi * 400, 2 * np.pi * 450
    w0 = 2 * np.pi * 6.67
    return [
        (PID(kp, ki, kd, 300.0), kp + ki / S + kd * S / (1 + S / wd)),
        (PID(kp, 0.0, kd, 300.0), kp + kd * S / (1 + S / wd)),
        (PID(kp, ki), kp + ki / S),
        (PID(kp), kp + 0 * S),
        (PhaseLead(50.0, 40.0), (1 + S / wz) / (1 + S / wp) / math.sqrt(a)),
        (LowPass(400.0, 2, 0.5), w1 ** 2 / (S ** 2 + 2 * 0.5 * w1 * S + w1 ** 2)),
        (LowPass(400.0, 1), 1 / (1 + S / w1)),
        (Notch(450.0, 0.02, 0.3), (S ** 2 + 2 * 0.02 * w2 * S + w2 ** 2) / (S ** 2 + 2 * 0.3 * w2 * S + w2 ** 2)),
        (PeakFilter(6.67, 0.0065, 1e-4), (S ** 2 + 2 * 0.0065 * w0 * S + w0 ** 2) / (S ** 2 + 2e-4 * w0 * S + w0 ** 2)),
    ]


@pytest.mark.parametrize("case", range(9))
def test_block_response_matches_python_control(case):
    block, ref = reference_tfs()[case]
    h_ref = tf_eval(ref, W)
    assert rel_err(block.frequency_response(W), h_ref) < 1e-9
    # the realisation and the transfer function give the same response
    A, B, C, D = block.state_space()
    assert rel_err(tf_eval(control.ss(A, B, C, D), W), h_ref) < 1e-9
    assert rel_err(tf_eval(block.to_transfer_function(), W), h_ref) < 1e-9
    # minimal: state count = denominator degree of the reference after cancellation
    assert A.shape[0] == len(control.minreal(ref, verbose=False).poles())


def test_dob_equivalent_block_has_textbook_disturbance_rejection():
    # Ohnishi: with P = P_n and a DOB, y/d = P (1 - Q) / (1 + P C_pre), y/r = P C_pre/(1 + P C_pre).
    m = 25.0
    wq = 2 * np.pi * 5.0
    Q = wq ** 2 / (S ** 2 + 2 * wq * S + wq ** 2)
    P = 1 / (m * S ** 2)
    pid = PID(3e6, 2e7, 8e3, 150.0)
    lp = LowPass(500.0, 2, 0.7)
    dob = DisturbanceObserver(m, 5.0, q_damping=1.0)
    ax = AxisController("x", [pid, dob])
    h_p = tf_eval(P, W)
    h_q = tf_eval(Q, W)
    h_pre = pid.frequency_response(W)
    c_eq = ax.frequency_response(W)
    assert rel_err(h_p / (1 + h_p * c_eq), h_p * (1 - h_q) / (1 + h_p * h_pre)) < 1e-9
    assert rel_err(dob.q_response(W), h_q) < 1e-12
    # the two-input realisation: inputs (u_c, e) -> u = (u_c + Q m s^2 e)/(1 - Q)
    A, B, C, D = dob.two_input_state_space()
    h2 = statespace.ss_response((A, B, C, D), 1j * W)
    s = 1j * W
    assert rel_err(h2[0, 0], 1 / (1 - h_q)) < 1e-9
    assert rel_err(h2[0, 1], h_q * m * s ** 2 / (1 - h_q)) < 1e-9
    # a chain with blocks on both sides: C_post (C_pre + Q m s^2)/(1 - Q)
    ax2 = AxisController("x", [pid, dob, lp])
    ref = lp.frequency_response(W) * (h_pre + h_q * m * s ** 2) / (1 - h_q)
    assert rel_err(ax2.frequency_response(W), ref) < 1e-9
    A, B, C, D = ax2.state_space()
    assert rel_err(tf_eval(control.ss(A, B, C, D), W), ref) < 1e-8
    assert rel_err(tf_eval(ax2.to_transfer_function(), W), ref) < 1e-8
    # integral action from the observer: 1 - Q has a zero at s = 0 -> a pole of C at 0
    assert np.min(np.abs(np.linalg.eigvals(A))) < 1e-6


def test_analytic_gains_at_centre():
    lead = PhaseLead(55.0, 30.0)
    h = lead.frequency_response(np.array([2 * np.pi * 55.0]))[0]
    assert abs(abs(h) - 1) < 1e-12 and abs(math.degrees(np.angle(h)) - 30.0) < 1e-9
    # the maximum of the phase is at the centre (derivative of the phase vanishes there)
    f = 55.0 * np.array([0.999, 1.001])
    ph = np.angle(lead.frequency_response(2 * np.pi * f))
    assert np.all(ph < math.radians(30.0))
    notch = Notch(720.0, 0.01, 0.2)
    assert abs(abs(notch.frequency_response(np.array([2 * np.pi * 720.0]))[0]) - 0.05) < 1e-12
    assert abs(notch.depth_db - 20 * math.log10(0.05)) < 1e-12
    pf = PeakFilter(6.67, 0.0065, 1e-4)
    assert abs(abs(pf.frequency_response(np.array([2 * np.pi * 6.67]))[0]) - 65.0) < 1e-9
    assert pf.peak_gain == pytest.approx(65.0, rel=1e-12)
    assert PeakFilter(6.67, 0.0065, 0.0).peak_gain == math.inf


@settings(max_examples=40, deadline=None)
@given(f0=st.floats(1.0, 400.0), rho=st.floats(1e-6, 1.0), frac=st.floats(0.0, 0.999))
def test_peak_filter_affine_parts(f0, rho, frac):
    eta = rho * frac
    pf = PeakFilter(f0, rho, eta)
    w = np.linspace(0.5, 3000.0, 50)
    nr, ni = pf.numerator_response(w)
    dr, di = pf.denominator_response(w)
    w0 = 2 * np.pi * f0
    # Fn = w0^2 - w^2 + j 2 rho w0 w (paper eq. 1 at s = j w)
    assert np.allclose(nr, w0 ** 2 - w ** 2, rtol=1e-12, atol=1e-9) and np.allclose(ni, 2 * rho * w0 * w)
    assert np.allclose(di, 2 * eta * w0 * w)
    h = pf.frequency_response(w)
    assert np.allclose(h, (nr + 1j * ni) / (dr + 1j * di), rtol=1e-12)
    # |F| >= 1 everywhere for eta < rho, = 1 at DC
    assert np.all(np.abs(h) >= 1 - 1e-12)


def _warped(block, w, fs):
    wp = block.prewarp_rad_s
    c = 2 * fs if wp is None else wp / math.tan(wp / (2 * fs))
    return c * np.tan(w / (2 * fs))


@pytest.mark.parametrize("case", range(9))
def test_tustin_equals_warped_continuous(case):
    block, _ = reference_tfs()[case]
    w = 2 * np.pi * np.logspace(-1, math.log10(0.45 * FS), 300)
    Ad, Bd, Cd, Dd = block.discretise(FS)
    hd = statespace.discrete_response((Ad, Bd, Cd, Dd), w, FS)[0, 0]
    # exact identity of the bilinear map (any c): H_d(e^{jwT}) = H_c(j c tan(wT/2))
    assert rel_err(hd, block.frequency_response(_warped(block, w, FS))) < 1e-8
    if block.prewarp_rad_s is not None:  # exact at the prewarp frequency
        wp = np.array([block.prewarp_rad_s])
        hd0 = statespace.discrete_response((Ad, Bd, Cd, Dd), wp, FS)[0, 0]
        assert rel_err(hd0, block.frequency_response(wp)) < 1e-9


def test_axis_discrete_close_to_continuous_below_tenth_of_fs():
    cs = default_stage_controllers()
    d = cs.discretise(FS)
    w = 2 * np.pi * np.logspace(0, 3, 300)  # 1 Hz .. fs/10
    for a in cs.axis_order:
        hc = cs[a].frequency_response(w)
        hd = d.axes[a].frequency_response(w)[0, 0]
        # each block is exact at its (prewarped) warped frequency; the chain deviates by the
        # warping only: measured on the shipped defaults 0.1 % / 0.06 deg at 55 Hz, 1.1 % at 500 Hz,
        # 7.1 % / 3.3 deg at fs/10 = 1 kHz (frequency warping there: tan(pi/10)/(pi/10) - 1 = 3.3 %)
        ratio = hd / hc
        err = np.abs(ratio - 1)
        assert err.max() < 0.1, (a, err.max())
        assert err[w <= 2 * np.pi * 100].max() < 2e-3
        assert np.abs(np.degrees(np.angle(ratio[w <= 2 * np.pi * 100]))).max() < 0.1
        # block by block: the discrete chain is the product of per-block warped responses
        # (no DOB in between only) -> check the composition through the DOB against the formula
        blocks = cs[a].blocks
        dob_i = next(i for i, b in enumerate(blocks) if isinstance(b, DisturbanceObserver))
        pre = np.prod([b.frequency_response(_warped(b, w, FS)) for b in blocks[:dob_i]], axis=0)
        post = np.prod([b.frequency_response(_warped(b, w, FS)) for b in blocks[dob_i + 1:]], axis=0)
        dob = blocks[dob_i]
        ref = post * dob.equivalent_response(_warped(dob, w, FS), pre)
        assert rel_err(hd, ref) < 1e-8
    # block diagonal = per axis
    hbd = statespace.discrete_response(d.block_diagonal.abcd, w[:5], FS)
    assert np.allclose(np.diagonal(hbd, axis1=0, axis2=1).T,
                       [d.axes[a].frequency_response(w[:5])[0, 0] for a in cs.axis_order], rtol=1e-9)
    assert np.count_nonzero(np.abs(hbd[0, 1]) > 0) == 0


def test_controller_set_frd_and_state_space():
    cs = default_stage_controllers()
    w = 2 * np.pi * np.logspace(0, np.log10(500), 50)
    C = cs.frd(w)
    assert C.shape == (6, 6)
    assert C.inputs[0] == "e_x" and C.outputs[2] == "u_theta_z"
    off = C.response.copy()
    off[np.arange(6), np.arange(6)] = 0
    assert np.all(off == 0)
    h = statespace.ss_response(cs.state_space(), 1j * w)
    for i in range(6):
        for j in range(6):
            if i == j:
                assert rel_err(h[i, i], C.response[i, i]) < 1e-8
            else:
                assert np.all(h[i, j] == 0)
    for i, a in enumerate(cs.axis_order):
        assert rel_err(C.response[i, i], cs[a].frequency_response(w)) == 0.0


def test_bad_parameters_raise():
    with pytest.raises(SpecificationError, match="eta < rho"):
        PeakFilter(6.67, 0.01, 0.01)
    with pytest.raises(SpecificationError, match="eta < rho"):
        PeakFilter(6.67, 1.5, 0.0)
    with pytest.raises(SpecificationError, match=">= 0"):
        PID(-1.0)
    with pytest.raises(SpecificationError, match="derivative_filter_hz"):
        PID(1.0, 0.0, 1.0)
    with pytest.raises(SpecificationError, match="zeta_zero < zeta_pole"):
        Notch(450.0, 0.3, 0.1)
    with pytest.raises(SpecificationError, match=r"\(0, 90\)"):
        PhaseLead(50.0, 95.0)
    with pytest.raises(SpecificationError, match="Nyquist"):
        Notch(6000.0).discretise(FS)
    with pytest.raises(ExperimentError, match="at least 7200 Hz"):
        Notch(720.0).discretise(5000.0)
    with pytest.raises(ExperimentError, match="axis 'x'"):
        default_stage_controllers()["x"].discretise(2000.0)
    with pytest.raises(SpecificationError, match="at most one DisturbanceObserver"):
        AxisController("x", [DisturbanceObserver(25, 5), DisturbanceObserver(25, 5)])
    ax = AxisController("x", [PID(1.0)])
    with pytest.raises(SpecificationError, match="missing"):
        ControllerSet({"x": ax}, ["x", "y"])
    with pytest.raises(SpecificationError, match="unknown axes"):
        ControllerSet({"x": ax}).with_filters({"q": [PeakFilter(6.67, 0.01)]})


def test_default_gains_follow_the_mass():
    # kp scales with the mass: the same loop shape on 1/(m s^2) for any m (linear in m)
    a = default_stage_controllers()
    b = default_stage_controllers({"mass_kg": (50.0, "kg", "doubled")})
    w = 2 * np.pi * np.array([10.0, 55.0, 200.0])
    ha, hb = a["x"].frequency_response(w), b["x"].frequency_response(w)
    assert rel_err(hb, 2 * ha) < 1e-9
    assert rel_err(b["theta_z"].frequency_response(w), a["theta_z"].frequency_response(w)) == 0.0


def test_description_round_trip():
    import json

    cs = default_stage_controllers().with_filters({"x": [PeakFilter(6.67, 0.0065, 0.0)]})
    text = json.dumps(cs.describe())
    back = ControllerSet.from_description(json.loads(text))
    w = 2 * np.pi * np.logspace(0, 3, 50)
    assert back.axis_order == cs.axis_order
    assert np.array_equal(back.frequency_responses(w), cs.frequency_responses(w))
    with pytest.raises(SpecificationError, match="unknown block kind"):
        ControllerSet.from_description({"axis_order": ["x"], "axes": {"x": {"name": "x", "blocks": [{"kind": "PIDX"}]}}})


def _textbook_tustin(sys, fs, prewarp):
    """Bilinear map written out (Franklin, Powell & Workman, Digital Control, sec. 6.3.2): step
    ``h = 2/c``, ``Ad = (I - hA/2)^-1 (I + hA/2)``, ``Bd = (I - hA/2)^-1 h B``,
    ``Cd = C (I - hA/2)^-1``, ``Dd = D + C Bd / 2``."""
    A, B, C, D = sys
    c = 2 * fs if prewarp is None else prewarp / math.tan(prewarp / (2 * fs))
    h = 2 / c
    ima = np.eye(A.shape[0]) - 0.5 * h * A
    Bd = np.linalg.solve(ima, h * B)
    return np.linalg.solve(ima, np.eye(A.shape[0]) + 0.5 * h * A), Bd, np.linalg.solve(ima.T, C.T).T, D + 0.5 * C @ Bd


def _textbook_tf2ss(num, den):
    """Controllable canonical form (Kailath, Linear Systems, sec. 2.1): first row ``-a``, ones
    below the diagonal, ``B = e_1``, ``C`` the strictly proper remainder, ``D`` the direct term."""
    num, den = np.asarray(num, float) / den[0], np.asarray(den, float) / den[0]
    num = np.concatenate([np.zeros(den.size - num.size), num])
    n = den.size - 1
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[0]]])
    A = np.zeros((n, n))
    A[0], A[1:, :-1] = -den[1:], np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    return A, B, (num[1:] - num[0] * den[1:]).reshape(1, n), np.array([[num[0]]])


@pytest.mark.parametrize("case", range(9))
def test_library_realisation_and_tustin_equal_the_textbook_formulas(case):
    # casapeak's tf_to_ss and tustin call scipy.signal.tf2ss / cont2discrete; the same numbers
    # as the formulas written out, to 1e-14 relative, for every reference block
    block, _ = reference_tfs()[case]
    num, den = block.coefficients()
    ss = statespace.tf_to_ss(num, den)
    pairs = list(zip(ss, _textbook_tf2ss(num, den)))
    pairs += zip(statespace.tustin(ss, FS, block.prewarp_rad_s), _textbook_tustin(ss, FS, block.prewarp_rad_s))
    for got, ref in pairs:
        assert got.shape == ref.shape
        assert np.max(np.abs(got - ref), initial=0.0) <= 1e-14 * np.max(np.abs(ref), initial=0.0)


def test_tf_to_ss_edge_cases():
    # a static gain has no states (scipy's tf2ss would add one at s = 0); zero is static; improper is refused
    A, B, C, D = statespace.tf_to_ss([6.0], [2.0])
    assert A.shape == (0, 0) and D[0, 0] == 3.0
    assert statespace.tf_to_ss([0.0, 0.0], [1.0, 1.0])[0].shape == (0, 0)
    from casapeak.exceptions import DimensionError

    with pytest.raises(DimensionError, match="improper"):
        statespace.tf_to_ss([1.0, 0.0, 0.0], [1.0, 1.0])
