"""Eq. (30) in frequency and time, Table-1 rows, closed-loop poles with the filter."""

import numpy as np
import pytest

from casapeak.controllers import PeakFilter, default_stage_controllers
from casapeak.evaluate import (Table1Row, error_transfer, evaluate_design, peak_filters_from_params,
                               steady_state_error, transfer_at)
from casapeak.exceptions import DimensionError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from analytic_design import analytic_loop


def test_error_transfer_siso_closed_form():
    # SISO eq. (30): T = (1 + L) / (1 + L F) with F = Fn / Fd; at w0 (eta = 0) T = 0 exactly
    w = paper_grid_rad_s()
    P, C = analytic_loop(w)
    f = PeakFilter(6.67, 0.05, 1e-9)
    T = error_transfer(FRD.from_siso(w, P), FRD.from_siso(w, C), {"y": [f]})
    F = f.frequency_response(w)
    np.testing.assert_allclose(T.response[0, 0], (1 + P * C) / (1 + P * C * F), rtol=1e-9)
    w0 = np.array([2 * np.pi * 6.67])
    P0, C0 = analytic_loop(w0)
    T0 = error_transfer(FRD.from_siso(w0, P0), FRD.from_siso(w0, C0), {"y": [PeakFilter(6.67, 0.05, 0.0)]})
    assert T0.response[0, 0, 0] == 0


@pytest.fixture(scope="module")
def stage():
    from fmus.stage_model import linear_model

    return linear_model(), default_stage_controllers()


def test_steady_state_of_a_sine_on_a_bin(stage):
    # a linear system's steady state: A cos(w t) -> |T| A cos(w t + arg T), T from transfer_at
    lm, cs = stage
    fs, t = 2000.0, np.arange(4000) / 2000.0
    filt = {"x": [PeakFilter(6.0, 0.05, 0.0)]}
    e = np.zeros((6, t.size))
    e[0] = 1e-6 * np.cos(2 * np.pi * 10.0 * t)
    out = steady_state_error(t, e, (0.0, t[-1]), lambda w: transfer_at(lm, cs, filt, w))
    T = transfer_at(lm, cs, filt, np.array([2 * np.pi * 10.0]))[:, 0, 0]
    expect = np.abs(T)[:, None] * 1e-6 * np.cos(2 * np.pi * 10.0 * t[None, :] + np.angle(T)[:, None])
    np.testing.assert_allclose(out, expect, atol=1e-12 * 1e-6 + 1e-18)


def test_evaluate_design_line_at_w0(stage):
    lm, cs = stage
    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    rng = np.random.default_rng(0)
    e = 2e-8 * rng.standard_normal((6, t.size))
    e[0] += 2e-6 * np.sin(2 * np.pi * (20 / 3) * t)          # 6.67 Hz: bin 10 of the 1.5 s window
    filt = peak_filters_from_params({"x": [{"freq_hz": 20 / 3, "rho": 0.05, "eta": 0.0}]})
    ev = evaluate_design(t, e, (1.5, 3.0 - 1 / fs), lm, cs, filt)
    p0, ss, td = ev.steady_state.p2p_without["x"], ev.steady_state.p2p_with["x"], ev.time_domain.p2p_with["x"]
    assert p0 > 3.9e-6
    assert ss < 0.1 * p0        # eq. (30): the internal model removes the line in steady state
    assert ss < td < p0         # in time the filter is still building up (1/(rho w0) = 0.48 s)
    assert ev.t_window_s == pytest.approx((1.5, 3.0 - 1 / fs))
    assert ev.build_up_time_s["x"] == pytest.approx(1 / (0.05 * 2 * np.pi * 20 / 3))
    assert ev.closed_loop_stable and ev.max_real_part_1_s < 0
    assert abs(ev.steady_state.change_percent["y"]) < 5.0   # other axes barely move
    assert "change %" in ev.format()


def test_table1_row_change():
    row = Table1Row("x", {"x": 4.65e-6, "y": 8.74e-7}, {"x": 2.93e-6, "y": 8.85e-7})
    assert row.change_percent["x"] == pytest.approx(-36.99, abs=0.01)   # paper Table 1: about -37 %
    assert row.change_percent["y"] == pytest.approx(1.2586, abs=1e-3)


def test_bad_input(stage):
    lm, cs = stage
    t = np.arange(100) / 1000.0
    with pytest.raises(DimensionError):
        evaluate_design(t, np.zeros((5, 100)), (0.0, 0.09), lm, cs, {"x": [PeakFilter(6.67, 0.05)]})
    with pytest.raises(SpecificationError, match="unknown axes"):
        transfer_at(lm, cs, {"q": [PeakFilter(6.67, 0.05)]}, np.array([1.0]))
    with pytest.raises(SpecificationError, match="start < end"):
        steady_state_error(t, np.zeros((6, 100)), (0.09, 0.0), lambda w: None)


def test_whole_periods_window():
    from casapeak.evaluate import whole_periods_window

    dt = 1 / 2000.0
    t = np.arange(6000) * dt
    for f, n_expect in ((20 / 3, 3000), (6.0, 3000), (7.0, 2857)):   # 10, 9 and 10 periods
        t0, t1 = whole_periods_window((1.5, 3.0 - dt), f, dt)
        n = int(((t >= t0) & (t <= t1)).sum())
        assert n == n_expect
        assert n * dt * f == pytest.approx(round(n * dt * f), abs=0.02)
    with pytest.raises(SpecificationError, match="shorter than one period"):
        whole_periods_window((0.0, 0.1), 5.0, dt)


def test_transfer_at_is_eq_30_of_the_delayed_mimo_plant(stage):
    # T = (I + P F C)^-1 (I + P C) (eq. 30) written with plain numpy per frequency: P from the
    # state space by a dense solve times exp(-j w tau) (the loop delay), C and F diagonal. The
    # stage couples x and theta_z etc., and the axes' controllers differ, so P C != C P.
    from casapeak.loop import LOOP_DELAY_S

    lm, cs = stage
    n = len(cs.axis_order)
    filt = {"x": [PeakFilter(6.67, 0.05, 1e-3)], "z": [PeakFilter(12.0, 0.1, 2e-3)]}
    w = 2 * np.pi * np.array([3.0, 6.67, 12.0, 40.0, 150.0])
    A, B, Cm, D = (np.asarray(lm[k], float) for k in "ABCD")
    c = np.asarray(cs.frequency_responses(w))
    T = transfer_at(lm, cs, filt, w)
    for k, wk in enumerate(w):
        P = (Cm[:n] @ np.linalg.solve(1j * wk * np.eye(A.shape[0]) - A, B[:, :n]) + D[:n, :n]) * np.exp(-1j * wk * LOOP_DELAY_S)
        F = np.ones(n, complex)
        for i, a in enumerate(cs.axis_order):
            for f in filt.get(a, []):
                F[i] *= f.frequency_response(np.array([wk]))[0]
        PC, PFC = P @ np.diag(c[:, k]), P @ np.diag(F * c[:, k])
        ref = np.linalg.solve(np.eye(n) + PFC, np.eye(n) + PC)
        np.testing.assert_allclose(T[:, :, k], ref, rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(T[1:, 0, :])) > 1e-6             # the coupling is really there


def test_steady_state_keeps_the_mean(stage):
    # T(0) = I (F(0) = 1): a constant offset in the window passes unchanged
    lm, cs = stage
    t = np.arange(2000) / 2000.0
    e = np.zeros((6, t.size))
    e[0] = 3e-7 + 1e-6 * np.cos(2 * np.pi * 10.0 * t)
    out = steady_state_error(t, e, (0.0, t[-1]), lambda w: transfer_at(lm, cs, {"x": [PeakFilter(6.0, 0.05, 0.0)]}, w))
    assert np.mean(out[0]) == pytest.approx(3e-7, rel=1e-9)


def test_both_estimates_use_a_window_of_whole_filter_periods(stage):
    # whole_periods_window: a 6.67 Hz filter (0.15 s period) cuts the 1.45 s window to 9 periods,
    # 1.35 s = 2700 samples at 2 kHz, so the window's last sample is 1.5 + 2699 / 2000 s.
    lm, cs = stage
    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    e = 1e-8 * np.random.default_rng(1).standard_normal((6, t.size))
    filt = peak_filters_from_params({"x": [{"freq_hz": 20 / 3, "rho": 0.05, "eta": 0.0}]})
    whole = evaluate_design(t, e, (1.5, 2.95), lm, cs, filt, time_domain=False, poles=False)
    assert whole.t_window_s == pytest.approx((1.5, 1.5 + 2699 / fs))
    assert whole.e_window.shape == (6, 2700)
    as_given = evaluate_design(t, e, (1.5, 2.95), lm, cs, filt, time_domain=False, poles=False, whole_periods=False)
    assert as_given.t_window_s == pytest.approx((1.5, 2.95))
