"""Measured error records carried to other controllers (casapeak.carried_records): against a
time-domain simulation of the same disturbance through both closed loops."""

from __future__ import annotations

import numpy as np
import pytest

from casapeak.carried_records import carry_records, loop_ratio
from casapeak.controllers.axis import AxisController, ControllerSet
from casapeak.controllers.blocks import PID, LowPass
from casapeak.exceptions import DataError, DimensionError
from casapeak.frd import FRD

TWO_PI = 2.0 * np.pi


def _coupled_masses():
    """Two masses (2 kg, 3 kg) coupled by a spring (1e4 N/m) and a damper (20 N s/m), forces in,
    positions out: a 2 x 2 plant whose off-diagonal terms matter near 10 Hz."""
    m1, m2, k, c = 2.0, 3.0, 1e4, 20.0
    A = np.array([[0, 1, 0, 0], [-k / m1, -c / m1, k / m1, c / m1], [0, 0, 0, 1], [k / m2, c / m2, -k / m2, -c / m2]])
    B = np.array([[0, 0], [1 / m1, 0], [0, 0], [0, 1 / m2]])
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    return A, B, C, np.zeros((2, 2))


def _controllers(fc_hz):
    """PID + low-pass per axis for the masses (2 kg, 3 kg) at a crossover near ``fc_hz``: derivative
    gain m w_c, kp = m w_c^2 / 3, integral zero at w_c / 10, derivative filter at 3 w_c, low-pass at
    10 w_c."""
    wc = TWO_PI * fc_hz
    out = {}
    for a, m in (("x1", 2.0), ("x2", 3.0)):
        kp = m * wc * wc / 3.0
        out[a] = AxisController(a, [PID(kp, kp * wc / 10.0, m * wc, 3.0 * fc_hz), LowPass(10.0 * fc_hz, 2)])
    return ControllerSet(out, ["x1", "x2"])


def _simulate(abcd, cs, t, d):
    """e = -(I + P C)^-1 d for an output disturbance d, by the closed loop's state space (python-control)."""
    import control

    P = control.ss(*abcd)
    Cs = control.append(*[control.ss(*cs.controllers[a].state_space()) for a in ("x1", "x2")])
    S = control.feedback(control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), np.eye(2)), P * Cs)
    return -control.forced_response(S, t, d).outputs


@pytest.fixture(scope="module")
def setting():
    abcd = _coupled_masses()
    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    # an output disturbance: lines at 7 and 23 Hz, and a smooth transient at the start (an acceleration)
    d = np.vstack([1e-6 * np.sin(TWO_PI * 7.0 * t) + 5e-5 * np.exp(-((t - 0.15) / 0.05) ** 2),
                   4e-7 * np.sin(TWO_PI * 23.0 * t + 0.3) - 3e-5 * np.exp(-((t - 0.2) / 0.06) ** 2)])
    old, new = _controllers(15.0), _controllers(40.0)
    w = TWO_PI * np.logspace(-1, np.log10(900.0), 900)
    P = FRD.from_state_space(*abcd, w, inputs=["F1", "F2"], outputs=["x1", "x2"])
    return abcd, t, d, old, new, P


def test_carried_records_are_the_new_loops_error(setting):
    """The records simulated with C_old (crossovers near 15 Hz), carried to C_new (near 40 Hz),
    against those simulated with C_new (the same disturbance): within 1e-3 of the new error's
    peak-to-peak in the window (1-3 s; 1.6e-4 and 2.3e-4 here), on both axes, while C_new lowers
    it 4.7 and 3.5 times; the wrap-around reported is below 2e-3 of it (8e-4 and 3e-4)."""
    abcd, t, d, old, new, P = setting
    e_old, e_new = _simulate(abcd, old, t, d), _simulate(abcd, new, t, d)
    res = carry_records(t, e_old, P, old.frequency_responses(P.omega), new.frequency_responses(P.omega), (1.0, 3.0))
    inside = t >= 1.0
    for i in range(2):
        p2p = np.ptp(e_new[i, inside])
        assert np.ptp(e_old[i, inside]) > 3 * p2p
        assert np.max(np.abs(res.error[i, inside] - e_new[i, inside])) < 1e-3 * p2p
        assert res.wraparound[i] < 2e-3 * p2p
    assert res.loop_gain_at_grid_ends["new"][0] > 1e3 and res.loop_gain_at_grid_ends["new"][1] < 0.1


def test_loop_ratio_known_answers():
    """R = (I + P C_new)^-1 (I + P C_old): the identity for the same controllers; for a scalar
    plant P = 2 and controllers 1 -> 3, (1 + 2)/(1 + 6) = 3/7; the order of the product matters for
    a coupled plant (R differs from (I + P C_old)(I + P C_new)^-1)."""
    w = TWO_PI * np.array([1.0, 10.0])
    P = FRD.diagonal(w, np.full((1, 2), 2.0 + 0j))
    assert loop_ratio(P, np.ones((1, 2)), np.ones((1, 2))) == pytest.approx(np.ones((1, 1, 2)))
    assert loop_ratio(P, np.ones((1, 2)), 3 * np.ones((1, 2)))[0, 0] == pytest.approx([3 / 7, 3 / 7])
    H = np.array([[1.0, 0.5], [0.3, 2.0]], dtype=complex)[:, :, None].repeat(2, axis=2)
    P2 = FRD(w, H, inputs=["a", "b"], outputs=["a", "b"])
    c_old, c_new = np.array([[1.0, 1.0], [2.0, 2.0]]), np.array([[3.0, 3.0], [0.5, 0.5]])
    R = loop_ratio(P2, c_old, c_new)[:, :, 0]
    Hn, Ho = H[:, :, 0] @ np.diag(c_new[:, 0]), H[:, :, 0] @ np.diag(c_old[:, 0])
    assert R == pytest.approx(np.linalg.solve(np.eye(2) + Hn, np.eye(2) + Ho), rel=1e-12)
    assert not R == pytest.approx((np.eye(2) + Ho) @ np.linalg.inv(np.eye(2) + Hn), rel=1e-3)


def test_bad_records_are_named(setting):
    abcd, t, d, old, new, P = setting
    c_old, c_new = old.frequency_responses(P.omega), new.frequency_responses(P.omega)
    with pytest.raises(DimensionError, match="records must be"):
        carry_records(t, d[:1], P, c_old, c_new, (1.0, 3.0))
    with pytest.raises(DimensionError, match="controllers must be"):
        carry_records(t, d, P, c_old[:, :10], c_new, (1.0, 3.0))
    bad = d.copy()
    bad[0, 5] = np.nan
    with pytest.raises(DataError, match="NaN"):
        carry_records(t, bad, P, c_old, c_new, (1.0, 3.0))
