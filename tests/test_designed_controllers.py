"""Preset "designed": the rows of the problem, the block realisation, both solvers, and the margins.

Plants (known answers by construction): a current loop ``1 / (L s + R)`` (L = 2 mH, R = 1 ohm, pole
at 79.6 Hz) and a mass ``1 / (m s^2)`` (m = 25 kg, the shipped stage's x mass), each with the
study's 150 us loop delay. The circle's reference values (0.9748, 0.3438) for 4 dB / 20 deg are
the paper's eqs. (2)-(3) (checked in ``tests/test_margins.py``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from casapeak.controllers.auto import auto_tune, circle_clearance
from casapeak.controllers.designed import (AxisProblem, AxisStructure, DesignedSettings, choose_structure,
                                           design_controllers, loop_rows, tuning_frd)
from casapeak.exceptions import SpecificationError
from casapeak.frd import FRD
from casapeak.loop import LOOP_DELAY_S
from casapeak.margins import circle, loop_margins

TWO_PI = 2 * math.pi


def _siso(A, B, C, D, name, n=300):
    w = TWO_PI * np.logspace(0, math.log10(500), 200)
    P = FRD.from_state_space(A, B, C, D, w, input_delay_s=LOOP_DELAY_S, inputs=[f"u_{name}"], outputs=[name])
    abcd = {"A": np.atleast_2d(A), "B": np.atleast_2d(B), "C": np.atleast_2d(C), "D": np.atleast_2d(D)}
    return tuning_frd(P, abcd, 10_000.0, n=n), abcd


@pytest.fixture(scope="module")
def current_loop():
    L, R = 2e-3, 1.0
    P, abcd = _siso(np.array([[-R / L]]), np.array([[1 / L]]), np.array([[1.0]]), np.array([[0.0]]), "i")
    return P, abcd, design_controllers(P, DesignedSettings(), abcd)


@pytest.fixture(scope="module")
def mass():
    m = 25.0
    P, abcd = _siso(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1 / m]]), np.array([[1.0, 0.0]]),
                    np.array([[0.0]]), "x")
    return P, abcd, design_controllers(P, DesignedSettings(free_corners=False), abcd)


def test_rows_known_answers():
    sigma, r_m = circle(4.0, 20.0)
    assert (sigma, r_m) == pytest.approx((0.9748, 0.3438), abs=1e-4)
    # L = -1 + 0.5j: |L + sigma| = |(-0.0252) + 0.5j|; L = 1: |1 + L| / |L| = 2, lambda = 0.5 -> log 4
    Lr, Li = np.array([-1.0, 1.0]), np.array([0.5, 0.0])
    rows = loop_rows(Lr, Li, [(sigma, r_m)], np.array([0.3, 0.5]), np.array([False, True]), np.log)
    assert rows[0] == pytest.approx(np.log(np.hypot(Lr + sigma, Li) / r_m), rel=1e-12)
    assert rows[0][0] == pytest.approx(math.log(math.hypot(-1 + 0.9747717148630882, 0.5) / 0.34381437038289503))
    assert rows[1] == pytest.approx([math.log(4.0)])


def test_rows_casadi_equal_numpy():
    import casadi as ca

    Lr, Li = np.array([-0.3, 2.0, 40.0]), np.array([-0.9, -1.0, 3.0])
    lam = np.array([0.1, 0.4, 0.2])
    band = np.array([True, True, False])
    circles = [circle(4.0, 20.0), circle(9.0, 40.0)]
    x = ca.MX.sym("x", 3)
    y = ca.MX.sym("y", 3)
    f = ca.Function("rows", [x, y], [ca.vertcat(*loop_rows(x, y, circles, lam, band, ca.log))])
    got = np.asarray(f(Lr, Li)).ravel()
    assert got == pytest.approx(np.concatenate(loop_rows(Lr, Li, circles, lam, band, np.log)), rel=1e-12)


def test_structure_from_plant_type(current_loop, mass):
    assert current_loop[2].axes["i"]["structure"]["kind"] == "PI"
    assert current_loop[2].axes["i"]["structure"]["plant_type"] == 0
    assert mass[2].axes["x"]["structure"]["kind"] == "PID"
    assert mass[2].axes["x"]["structure"]["plant_type"] == 2


def test_realised_controller_is_the_parametrised_one(current_loop, mass):
    """The blocks the factory returns respond exactly as the solvers' L (Hz vs rad/s, the D filter)."""
    for P, abcd, res in (current_loop, mass):
        a = P.outputs[0]
        row = res.axes[a]
        s = res.settings
        prob = AxisProblem(a, P.omega, P.response[0, 0], np.zeros(P.n_freq),
                           AxisStructure(row["structure"]["kind"], 0, 0.0, ()), [], s)
        g = row[row["chosen"]]["gains"]
        c = row[row["chosen"]]["corners_hz"]
        L_param = prob.loop((g["kp"], g["ki"], g["kd"]), TWO_PI * c["derivative_filter"], TWO_PI * c["lowpass"])
        L_real = P.response[0, 0] * res.controllers[a].frequency_response(P.omega)
        assert np.max(np.abs(L_real / L_param - 1)) < 1e-9
        # realisable at the sample rate: every corner within fs / min_samples_per_period
        res.controllers[a].check_sample_rate(s.sample_rate_hz, s.min_samples_per_period)
        assert max(res.controllers[a].characteristic_frequencies_hz()) <= s.sample_rate_hz / s.min_samples_per_period


def test_designed_loop_meets_every_row_and_margin(current_loop, mass):
    for P, abcd, res in (current_loop, mass):
        a = P.outputs[0]
        L = P.response[0, 0] * res.controllers[a].frequency_response(P.omega)
        assert np.min(circle_clearance(L, 4.0, 20.0)) > 0           # (20), the paper's circle
        assert np.min(circle_clearance(L, 9.0, 40.0)) > 0           # the reserve circle
        m = loop_margins(L, P.omega)
        assert m.phase_margin_deg >= 40.0 - 1e-6
        assert m.upper_gain_margin_db >= 9.0 - 1e-6
        assert m.lower_gain_margin_db >= 10.0 - 0.05 or not np.isfinite(m.lower_gain_margin_db)
        assert res.stability["stable"]
        # the optimum sits on a row (IPOPT's rows are the numpy rows): the worst row is the clearance
        worst = min(r["worst_log_margin"] for r in res.axes[a]["rows"].values())
        assert worst == pytest.approx(res.settings.row_clearance, abs=1e-5)


def test_current_loop_designed_beyond_the_rule_based_pi(current_loop):
    # 'auto' reads the current loop's type and tunes a PI by its rules; 'designed' tunes the same
    # structure by the problem and goes further (crossover above 50 Hz, objective above its start)
    P, abcd, res = current_loop
    rule = auto_tune(P).axes["i"]
    row = res.axes["i"]
    assert row["crossover_hz"] > 50.0 and row["crossover_hz"] > rule["crossover_hz"]
    assert row["start"]["objective"] < row[row["chosen"]]["objective"]


def test_both_solvers_within_one_percent(current_loop, mass):
    for res, a in ((current_loop[2], "i"), (mass[2], "x")):
        cc = res.axes[a]["crosscheck"]
        assert cc["agree"] and cc["relative_difference"] < 0.01
        assert res.axes[a]["cccp"]["status"] == "converged"


def test_choose_structure_of_a_lag_and_a_mass():
    w = TWO_PI * np.logspace(0, 3, 300)
    assert choose_structure(1 / (1 + 1j * w / 50.0), w).kind == "PI"
    assert choose_structure(1 / (25.0 * (1j * w) ** 2), w).kind == "PID"


def test_bad_settings_are_named():
    with pytest.raises(SpecificationError, match="objective"):
        DesignedSettings(objective="fastest")
    with pytest.raises(SpecificationError, match="band_factors"):
        DesignedSettings(band_factors=(2.0, 0.5))


def test_unstable_answer_is_passed_over_for_a_stable_one():
    """Force on mass 1, position of mass 2 (non-collocated, mode at 46 Hz, as fmus/twomass_fmi2.fmu):
    the rows on the grid cannot see an encirclement of -1, and IPOPT's answer with the corners free
    crosses over above the mode, meeting every row yet unstable; the factory must take a stable one.
    Which of IPOPT's two answers (corners free or fixed) lands there depends on the linear-algebra
    build, so the test asks for one of them."""
    m1, m2, k, c = 2.0, 3.0, 1.0e5, 20.0
    A = np.array([[0, 1, 0, 0], [-k / m1, -c / m1, k / m1, c / m1], [0, 0, 0, 1], [k / m2, c / m2, -k / m2, -c / m2]])
    B = np.array([[0.0], [1 / m1], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    P, abcd = _siso(A, B, C, np.zeros((1, 1)), "x_load")
    res = design_controllers(P, DesignedSettings(), abcd)
    row = res.axes["x_load"]
    trapped = [name for name in ("ipopt_free", "ipopt_fixed")
               if row[name]["rows_hold"] and not row[name]["own_loop_stable"]]
    assert trapped, "no IPOPT answer meets the rows while unstable: the case no longer tests the choice"
    assert row["chosen"] not in trapped
    assert row[row["chosen"]]["own_loop_stable"]
    assert res.stability["stable"] is True and res.stability["source"].startswith("state space")


# --- the window objective (casapeak.controllers.designed_window) ---------------------------------
def _sine_record(f_hz=5.0, amp=1e-6, fs=2000.0, t_end=2.0):
    t = np.arange(int(t_end * fs)) / fs
    return t, amp * np.sin(TWO_PI * f_hz * t)


def _mass_plant(s):
    """The ``mass`` fixture's plant (25 kg) with the loop delay, at complex ``s``."""
    return np.exp(-s * LOOP_DELAY_S) / (25.0 * s ** 2)


def _mass_record(mass, f_hz=5.0):
    """A sine record (1 um at ``f_hz``, 4 kHz, 2 s) as if measured with the ``mass`` fixture's
    integral-gain controller: ``(t, e, C_old, L_old on the tuning grid)``."""
    P, _, first = mass
    t, e = _sine_record(f_hz=f_hz, fs=4000.0)
    c_old = first.controllers.controllers["x"]
    return t, e, c_old, P.response[0, 0] * c_old.frequency_response(P.omega)


def test_window_prediction_known_answers():
    """e_new = (1 + L_old)/(1 + L_new) e_old: constant loops scale the record exactly (P = 1,
    C_old = 1, C_new = 3: ratio 1/2, energy ratio 1/4); the same controller predicts the record
    itself; an integral controller C_new = k/s on C_old = 0 is the high-pass s / (s + k),
    whose steady sine has the amplitude |j w / (j w + k)| (k = 20 1/s, f = 5 Hz: 0.8436)."""
    from casapeak.controllers.designed_window import window_target

    t, e = _sine_record()
    w = TWO_PI * np.logspace(-1, 3, 400)
    ones = np.ones(w.size, dtype=complex)

    def const(c):
        return lambda s: np.full(np.shape(s), c, dtype=complex)

    tgt = window_target("x", w, ones, t, e, (1.0, 1.9), const(1.0), const(1.0))
    assert tgt.predicted_p2p(const(1.0)) == pytest.approx(tgt.p2p_old, rel=1e-9)
    # (to the damped transform's rounding: undamping multiplies it by up to ALIAS_LEVEL^-1/2 = 1e5)
    assert tgt.predicted_window(const(3.0)) == pytest.approx(0.5 * e[tgt.window], abs=1e-10 * 1e-6)
    assert tgt.energy(3 * ones) / tgt.energy(ones) == pytest.approx(0.25, rel=1e-12)
    tgt0 = window_target("x", w, 0 * ones, t, e, (1.0, 1.7995), const(1.0), const(0.0))  # 4 whole periods
    k = 20.0
    q = abs(1j * TWO_PI * 5 / (1j * TWO_PI * 5 + k))
    assert q == pytest.approx(0.8436, abs=1e-4)
    assert tgt0.predicted_p2p(lambda s: k / s) == pytest.approx(2e-6 * q, rel=5e-3)
    # the energy puts the sine's power on the grid point nearest 5 Hz (no leakage over whole periods)
    assert w[np.argmax(tgt0.weight)] / TWO_PI == pytest.approx(5.0, rel=0.015)
    assert np.max(tgt0.weight) / np.sum(tgt0.weight) > 0.99
    # with the 5 Hz line left to the peak filters, a pure 5 Hz record leaves nothing in the window
    tgt_l = window_target("x", w, ones, t, e, (1.0, 1.9), const(1.0), const(1.0), lines_hz=(5.0,))
    assert tgt_l.predicted_p2p(const(3.0)) < 1e-9 * tgt.p2p_old


def test_window_prediction_of_a_slow_loop_is_the_causal_one():
    """A unit step record (the acceleration's error, say) on P = 1, C_old = 0, put through C_new =
    k/s with k = 0.2 1/s, a closed-loop pole whose 5 s time constant outlasts the 2 s record and its
    zero padding: the causal answer is the high-pass s / (s + k)'s step response exp(-k t). The
    damped transform gives it to 1e-4 over the window (1.0-1.9 s: 0.819-0.684); the plain
    zero-padded transform (damped = False) is off by 0.32, its wrap-around (designed_window's
    module docstring)."""
    from casapeak.controllers.designed_window import window_target

    fs = 2000.0
    t = np.arange(int(2.0 * fs)) / fs
    w = TWO_PI * np.logspace(-1, 3, 400)
    k = 0.2

    def const(c):
        return lambda s: np.full(np.shape(s), c, dtype=complex)

    errors = {}
    for damped in (True, False):
        tgt = window_target("x", w, np.zeros(w.size, dtype=complex), t, np.ones_like(t), (1.0, 1.9), const(1.0),
                            const(0.0), damped=damped)
        errors[damped] = np.max(np.abs(tgt.predicted_window(lambda s: k / s) - np.exp(-k * t[tgt.window])))
    assert errors[True] < 1e-4
    assert errors[False] > 0.1


def test_window_leaves_the_filters_lines_out_of_both_uses():
    """A record of a 5 Hz line (1 um) and a 13 Hz sine (0.2 um), whole periods of both in the
    window, with C_new = C_old: left to the peak filters, the 5 Hz line is gone from the criterion
    (the window's peak-to-peak is the 13 Hz sine's, sampled) and from the objective's weight (its
    energy is the 13 Hz sine's share, 0.2^2 / (1^2 + 0.2^2), by Parseval)."""
    from casapeak.controllers.designed_window import window_target

    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    line, other = 1e-6 * np.sin(TWO_PI * 5.0 * t), 2e-7 * np.sin(TWO_PI * 13.0 * t + 0.4)
    w = TWO_PI * np.logspace(-1, 3, 400)
    ones = np.ones(w.size, dtype=complex)

    def one(om):
        return np.ones(np.shape(om), dtype=complex)

    window = (1.0, 3.0 - 1.0 / fs)   # two whole seconds: 10 and 26 periods
    plain = window_target("x", w, ones, t, line + other, window, one, one)
    left = window_target("x", w, ones, t, line + other, window, one, one, lines_hz=(5.0,))
    assert plain.predicted_p2p(one) == pytest.approx(np.ptp((line + other)[plain.window]), rel=1e-9)
    assert left.predicted_p2p(one) == pytest.approx(np.ptp(other[left.window]), rel=1e-6)
    assert np.sum(left.weight) / np.sum(plain.weight) == pytest.approx(0.04 / 1.04, rel=1e-6)
    # the 13 Hz sine's weight stays where it was; the 5 Hz grid point's is gone
    k5, k13 = (int(np.argmin(np.abs(w / TWO_PI - f))) for f in (5.0, 13.0))
    assert left.weight[k5] < 1e-9 * plain.weight[k5]
    assert left.weight[k13] == pytest.approx(plain.weight[k13], rel=1e-6)


def test_nominal_filter_is_in_the_prediction_not_in_the_controller(mass):
    """``designed_window_lines = "filtered"``: the window objective predicts the loop with a nominal
    peak filter at the line (paper eq. 1, eta = 1e-9: an internal model of the 5 Hz sine), so a
    pure 5 Hz record is predicted to vanish from the window once the filter has built up (1/(rho
    w0) = 0.106 s, the window starting 1 s in: below 1 % of the unfiltered prediction); the tuned
    controller itself carries no peak filter, and each answer's reported criterion is the window
    predicted with ``C F``."""
    from dataclasses import replace

    from casapeak.controllers.blocks import PeakFilter
    from casapeak.controllers.designed_window import window_target

    P, abcd, first = mass
    t, e, c_old, L_old = _mass_record(mass)

    F = PeakFilter(5.0, 0.3, 1e-9)
    tgt = window_target("x", P.omega, L_old, t, e, (1.0, 1.9), _mass_plant, c_old.response_at, loop_filters=(F,))

    def with_f(s):
        return c_old.response_at(s) * F.response_at(s)
    assert tgt.predicted_p2p(with_f) < 0.01 * tgt.predicted_p2p(c_old.response_at)
    res = design_controllers(P, replace(first.settings, objective="window"), abcd, windows={"x": tgt})
    row = res.axes["x"]
    chosen = res.controllers.controllers["x"]
    assert not any(type(b).__name__ == "PeakFilter" for b in chosen.blocks)

    def chosen_with_f(s):
        return chosen.response_at(s) * F.response_at(s)
    assert row[row["chosen"]]["predicted_window_p2p"] == pytest.approx(tgt.predicted_p2p(chosen_with_f), rel=1e-9)


@pytest.mark.parametrize("mode", ["kept", "left", "filtered", "joint"])
def test_window_lines_setting_reaches_the_target(mass, monkeypatch, mode):
    """``controllers.designed_window_lines`` as the window objective's target sees it: "kept" no
    lines, "left" the record's 5 Hz line in ``lines_hz`` and no filter, "filtered" a nominal peak
    filter at it (rho NOMINAL_FILTER_RHO, eta NOMINAL_FILTER_ETA) and no line left out, "joint" the
    same filter as the start of its tuned rho. The reference
    scan is a 5 Hz sine (no FMU); the tuning with the target is cut short once it is handed over."""
    from dataclasses import replace
    from types import SimpleNamespace

    import casapeak.controllers.designed as designed
    import casapeak.controllers.designed_window as designed_window
    from casapeak.config import default_config, validate

    P, abcd, first = mass
    t, e = _sine_record(fs=4000.0)
    monkeypatch.setattr(designed_window, "reference_record",
                        lambda study, controllers, fc: (t, e[None, :], ["x"], (1.0, 1.9), 0.5))
    handed = {}
    real = designed.design_controllers

    class HandedOver(Exception):
        pass

    def capture(P_, settings, abcd_, windows=None, **kw):
        if windows is None:
            return real(P_, settings, abcd_, **kw)
        handed.update(windows)
        raise HandedOver

    monkeypatch.setattr(designed, "design_controllers", capture)
    cfg = default_config()
    cfg["design"]["axes"] = ["x"]
    cfg["controllers"].update(preset="designed", designed_objective="window", designed_window_lines=mode)
    study = SimpleNamespace(config=validate(cfg), recipe=SimpleNamespace(scan=SimpleNamespace(axis="x")))
    with pytest.raises(HandedOver):
        designed._window_design(study, P, replace(first.settings, objective="integral"), abcd)
    tgt = handed["x"]
    if mode == "kept":
        assert tgt.lines_hz == () and tgt.loop_filters == ()
    elif mode == "left":
        assert tgt.lines_hz == pytest.approx((5.0,), rel=2e-3) and tgt.loop_filters == ()
    else:
        (f,) = tgt.loop_filters
        assert tgt.lines_hz == () and tgt.joint == (mode == "joint")
        assert (f.freq_hz, f.rho, f.eta) == (pytest.approx(5.0, rel=2e-3), designed.NOMINAL_FILTER_RHO,
                                             designed.NOMINAL_FILTER_ETA)


def test_lines_left_to_filters_are_the_design_stages():
    """The window objective's lines are the design stage's filter frequencies found in the reference
    record: its spectrum's maximum in the peak-search band (1-100 Hz on the default 1-500 Hz grid)
    and its harmonics up to design.harmonics; a fixed design.peak_frequency_hz instead; nothing for
    an axis without a filter."""
    from types import SimpleNamespace

    from casapeak.config import default_config, validate
    from casapeak.controllers.designed import lines_left_to_filters

    fs = 2000.0
    t = np.arange(int(3.0 * fs)) / fs
    e = np.vstack([1e-6 * np.sin(TWO_PI * 6.5 * t) + 3e-7 * np.sin(TWO_PI * 13.0 * t) + 2e-6 * np.sin(TWO_PI * 150 * t),
                   np.zeros_like(t)])
    window = (1.0, 3.0)

    def study(**design):
        cfg = default_config()
        cfg["design"].update(axes=["x"], **design)
        return SimpleNamespace(config=validate(cfg))

    lines = lines_left_to_filters(study(harmonics=2), t, e, ["x", "y"], window, "x")
    assert lines == pytest.approx((6.5, 13.0), rel=1e-3)     # 150 Hz is above the band's 100 Hz
    assert lines_left_to_filters(study(peak_frequency_hz=7.0), t, e, ["x", "y"], window, "x") == (7.0,)
    assert lines_left_to_filters(study(), t, e, ["x", "y"], window, "y") == ()


def test_window_objective_cccp_never_rises(mass):
    """The CCCP's majoriser (designed_cccp) on the mass with a 5 Hz reference record: the window
    energy falls monotonically from the rule's start, and the chosen answer's predicted
    peak-to-peak is the least among the answers."""
    from dataclasses import replace

    from casapeak.controllers.designed_window import window_target

    P, abcd, first = mass
    t, e, c_old, L_old = _mass_record(mass)
    assert _mass_plant(1j * P.omega) == pytest.approx(P.response[0, 0], rel=1e-6)
    tgt = window_target("x", P.omega, L_old, t, e, (1.0, 1.9), _mass_plant, c_old.response_at)
    res = design_controllers(P, replace(first.settings, objective="window"), abcd, windows={"x": tgt})
    row = res.axes["x"]
    assert row["cccp"]["rows_hold"]
    p2p = {k: row[k]["predicted_window_p2p"] for k in ("start", "ipopt_fixed", "cccp") if "predicted_window_p2p" in row[k]}
    assert row["chosen"] in p2p and p2p[row["chosen"]] == min(p2p.values())
    assert row["cccp"]["objective"] >= row["start"]["objective"] - 1e-12 * abs(row["start"]["objective"])
    # IPOPT minimises the predicted peak-to-peak itself (decimated window): never above its start's
    assert p2p["ipopt_fixed"] <= p2p["start"] * (1 + 1e-3)


def test_report_controller_figures_plot_the_tuning(mass):
    """The report's controller figures (casapeak.report.controller_figures) of a 'designed' tuning:
    the Bode diagram plots 20 log10 |C| of the rule start and of the designed controller, and the
    Nyquist diagram P C for both; the rule start rebuilt from the tuning row has the loop the
    tuning's own problem gives at the start point (AxisProblem.loop)."""
    from pathlib import Path

    import matplotlib.pyplot as plt

    from casapeak.controllers.axis import AxisController
    from casapeak.controllers.designed import _axis_problem
    from casapeak.report.controller_figures import designed_controller_specs, rule_controller
    from casapeak.report.run_files import RunFiles

    P, abcd, res = mass
    row = res.axes["x"]
    run = RunFiles(Path("."), {}, summaries={"controllers": {"preset": "designed", "tuning": {"x": row}}},
                   arrays={"plant": {"P_omega": P.omega, "P_re": P.response.real, "P_im": P.response.imag,
                                     "P_inputs": np.array(P.inputs), "P_outputs": np.array(P.outputs)}},
                   design_doc={"settings": {"gm_db": 4.0, "pm_deg": 20.0}})
    specs = {s.name: s for s in designed_controller_specs(run)}
    assert set(specs) == {"controller_bode_x", "controller_nyquist_x"}
    h = P.response[0, 0]
    C_des = AxisController.from_description(row["parameters"]).frequency_response(P.omega)
    C_rule = rule_controller("x", row).frequency_response(P.omega)
    prob = _axis_problem("x", h, P.omega, np.zeros(P.omega.size), res.settings)
    st = row["start"]
    g = [st["gains"][k] for k in ("kp", "ki", "kd")]
    L_start = prob.loop(g, TWO_PI * st["corners_hz"]["derivative_filter"], TWO_PI * st["corners_hz"]["lowpass"])
    assert h * C_rule == pytest.approx(L_start, rel=1e-9)
    bode = specs["controller_bode_x"].draw()
    nyq = specs["controller_nyquist_x"].draw()
    try:
        x, y = bode.line_xy("C1_db").T
        assert x == pytest.approx(P.omega / TWO_PI) and y == pytest.approx(20 * np.log10(np.abs(C_des)))
        assert bode.line_xy("C0_db")[:, 1] == pytest.approx(20 * np.log10(np.abs(C_rule)))
        assert nyq.data["L_after"] == pytest.approx(h * C_des) and nyq.data["L_before"] == pytest.approx(L_start)
    finally:
        plt.close(bode.figure)
        plt.close(nyq.figure)


def test_export_controllers_document(mass):
    """casapeak.export.controllers: the designed controller's transfer function and state space
    give the controller's own frequency response (PID, low-pass, notches in series), and a PI
    kp = 2, ki = 3 is num [2, 3], den [1, 0] (C(s) = 2 + 3/s)."""
    from casapeak.controllers.axis import AxisController, ControllerSet
    from casapeak.controllers.blocks import PID
    from casapeak.export.controllers import controllers_document

    P, abcd, res = mass
    doc = controllers_document(res.controllers, "designed", {"x": res.axes["x"]})
    row = doc["axes"]["x"]
    assert row["tuning"]["chosen"] == res.axes["x"]["chosen"]
    w = P.omega[::20]
    C = res.controllers.controllers["x"].frequency_response(w)
    s = 1j * w
    tf = np.polyval(row["transfer_function"]["num"], s) / np.polyval(row["transfer_function"]["den"], s)
    assert tf == pytest.approx(C, rel=1e-8)
    A, B, Cm, D = (np.asarray(row["state_space"][k]) for k in "ABCD")
    ss = np.array([(Cm @ np.linalg.solve(sk * np.eye(A.shape[0]) - A, B) + D)[0, 0] for sk in s])
    assert ss == pytest.approx(C, rel=1e-7)
    pi = controllers_document(ControllerSet({"i": AxisController("i", [PID(2.0, 3.0, 0.0)])}, ["i"]))
    assert pi["axes"]["i"]["transfer_function"] == {"num": [2.0, 3.0], "den": [1.0, 0.0]}


def test_relative_nyquist_count_with_a_suspension_mode_at_the_grid_start():
    """casapeak.precondition.relative_unstable_poles: a 25 kg mass on a 1.1 Hz suspension (zeta 0.02,
    150 us delay) with a PID, on a grid from 1 Hz. The absolute count is unreliable there (the mode
    at the grid's start); counted against the PID at the reference gain (stable), the relative
    count gives the answer of the absolute count on a grid from 10^-2.5 Hz (reliable): stable at
    gain 1 and 10, two right-half-plane poles at 0.05 (too little gain against the spring's phase)
    and at 40 (past the delay's limit)."""
    from casapeak.precondition import nyquist_unstable_poles, relative_unstable_poles

    m, fn, zeta, tau, fc = 25.0, 1.1, 0.02, 150e-6, 20.0
    k = m * (TWO_PI * fn) ** 2
    c = 2 * zeta * math.sqrt(k * m)

    def P(w):
        s = 1j * w
        return np.exp(-s * tau) / (m * s * s + c * s + k)

    def C(w, kp, f=fc):
        s, wc = 1j * w, TWO_PI * f
        return kp * (1 + wc / 8 / s) * (1 + s / (wc / 3)) / (1 + s / (3 * wc)) / (1 + s / (TWO_PI * 2000)) ** 2

    w = TWO_PI * np.logspace(0, 4, 1500)
    wf = TWO_PI * np.logspace(-2.5, 4, 3000)
    kp0 = m * (TWO_PI * fc) ** 2 / 3
    for gain, expected in ((1.0, 0), (10.0, 0), (0.05, 2), (40.0, 2)):
        kp = kp0 * gain
        truth = nyquist_unstable_poles((P(wf) * C(wf, kp))[None, None], wf)
        assert truth.reliable and truth.unstable_poles == expected
        assert not nyquist_unstable_poles((P(w) * C(w, kp))[None, None], w).reliable
        rel = relative_unstable_poles((P(w) * C(w, kp))[None, None], (P(w) * C(w, kp0))[None, None], w,
                                      lambda om, kp=kp: C(om, kp) / C(om, kp0))
        assert rel.reliable and rel.unstable_poles == expected, (gain, rel)
    # another shape (the PID's corners at 6 Hz instead of 20 Hz, same gain at its crossover): the
    # controllers' ratio below the grid turns, and the count still equals the reliable one
    for gain in (1.0, 300.0):
        kp = m * (TWO_PI * 6.0) ** 2 / 3 * gain
        truth = nyquist_unstable_poles((P(wf) * C(wf, kp, 6.0))[None, None], wf)
        rel = relative_unstable_poles((P(w) * C(w, kp, 6.0))[None, None], (P(w) * C(w, kp0))[None, None], w,
                                      lambda om, kp=kp: C(om, kp, 6.0) / C(om, kp0))
        assert truth.reliable and rel.reliable and rel.unstable_poles == truth.unstable_poles, (gain, rel, truth)
    # a reference with two integrators (C_ref (1 + w1/s), as the shipped stage's hand preset): the
    # controllers' ratio goes like s at the origin, and the indentation's term keeps the count
    def C2(om):
        return C(om, kp0) * (1 + TWO_PI * 0.5 / (1j * om))

    for gain, expected in ((1.0, 0), (40.0, 2)):
        kp = kp0 * gain
        rel = relative_unstable_poles((P(w) * C(w, kp))[None, None], (P(w) * C2(w))[None, None], w,
                                      lambda om, kp=kp: C(om, kp) / C2(om))
        assert rel.reliable and rel.unstable_poles == expected, (gain, rel)


def test_complex_parts_are_the_blocks_responses():
    """The joint problem's real-and-imaginary forms (what CasADi sees) against the blocks' own
    transfer functions, on the imaginary axis and right of it (the damped transform's bins): PID
    with its derivative filter times the low-pass, and a product of two peak filters (paper eq. 1)."""
    from casapeak.controllers.blocks import PID, LowPass, PeakFilter
    from casapeak.controllers.designed import _peak_filters_parts, _pid_lowpass_parts

    w = TWO_PI * np.logspace(-1, 3.5, 200)
    gains, wd, wlp, zeta = (3.0e4, 2.0e5, 150.0), TWO_PI * 60.0, TWO_PI * 400.0, 0.6
    ref_c = PID(*gains, wd / TWO_PI).response_at
    ref_lp = LowPass(wlp / TWO_PI, 2, zeta).response_at
    filters = (PeakFilter(5.0, 0.3, 1e-9), PeakFilter(13.0, 0.05, 1e-4))
    for sigma in (0.0, 2.3):
        s = sigma + 1j * w
        cr, ci = _pid_lowpass_parts(gains, wd, wlp, zeta, sigma, w)
        assert cr + 1j * ci == pytest.approx(ref_c(s) * ref_lp(s), rel=1e-12)
        fr, fi = _peak_filters_parts(filters, [f.rho for f in filters], sigma, w)
        assert fr + 1j * fi == pytest.approx(filters[0].response_at(s) * filters[1].response_at(s), rel=1e-9)


def test_joint_filters_are_tuned_with_the_controllers(mass):
    """``designed_window_lines = "joint"`` on the mass with a 90 Hz line in the reference record,
    below the ~115 Hz crossover, where the filter's phase lag meets the circle: IPOPT tunes the peak
    filter's rho with the gains (from the nominal 0.3, within JOINT_RHO_BOUNDS) and its answer is the
    one taken; the loop with its filter meets the paper's circle (20) and the Gershgorin band (21),
    recomputed here from the realised controller and PeakFilter, and the filtered rows bind (worst
    at the rows' clearance: without them in the problem IPOPT's answer breaks them and the CCCP's
    is taken); the reported prediction is that of C F with the answer's own filter."""
    from dataclasses import replace

    from casapeak.controllers.blocks import PeakFilter
    from casapeak.controllers.designed import JOINT_RHO_BOUNDS, NOMINAL_FILTER_ETA, NOMINAL_FILTER_RHO
    from casapeak.controllers.designed_window import window_target

    P, abcd, first = mass
    t, e, c_old, L_old = _mass_record(mass, f_hz=90.0)

    F0 = PeakFilter(90.0, NOMINAL_FILTER_RHO, NOMINAL_FILTER_ETA)
    tgt = window_target("x", P.omega, L_old, t, e, (1.0, 1.9), _mass_plant, c_old.response_at, loop_filters=(F0,), joint=True)
    res = design_controllers(P, replace(first.settings, objective="window"), abcd, windows={"x": tgt})
    row = res.axes["x"]
    joint = row["joint_filters"]
    assert joint["usable"] and joint["tuned"] and joint["answer"] == row["chosen"]
    assert joint["worst_row"] == pytest.approx(first.settings.row_clearance, abs=1e-4)
    (p,) = joint["filters"]
    assert JOINT_RHO_BOUNDS[0] <= p["rho"] <= JOINT_RHO_BOUNDS[1] and p["freq_hz"] == 90.0
    assert p["rho"] != pytest.approx(NOMINAL_FILTER_RHO, rel=1e-3)   # moved by IPOPT
    F = PeakFilter(p["freq_hz"], p["rho"], p["eta"])
    chosen = res.controllers.controllers["x"]
    L = P.response[0, 0] * chosen.frequency_response(P.omega) * F.frequency_response(P.omega)
    fc = row[row["chosen"]]["crossover_hz"]
    band = (P.omega / TWO_PI >= 0.5 * fc) & (P.omega / TWO_PI < 2.0 * fc)
    rows = loop_rows(L.real, L.imag, [circle(4.0, 20.0)], np.zeros(P.omega.size), band, np.log)
    assert min(float(np.min(r)) for r in rows if r.size) >= 0
    assert joint["predicted_window_p2p"] == pytest.approx(
        tgt.predicted_p2p(lambda s: chosen.response_at(s) * F.response_at(s)), rel=1e-9)


def test_gains_a_rounding_above_their_bound_are_zero(mass):
    """snap_gains: a term of the PID whose share of the controller's response at the crossover is
    below GAIN_SNAP (a ki of 3e-8 beside kd = 222 at 7 Hz: 7e-10 / 9.8e3) is the solvers' rounding at
    the bound 0 and becomes 0 (no integrator left to realise); negative roundings too; a real
    integral gain (3543 at 6.5 Hz: 87 beside kp = 1386) stays."""
    from casapeak.controllers.blocks import PID
    from casapeak.controllers.designed import snap_gains

    P, abcd, first = mass
    prob = AxisProblem("x", P.omega, P.response[0, 0], np.zeros(P.omega.size),
                       choose_structure(P.response[0, 0], P.omega), [], DesignedSettings())
    wd = TWO_PI * 39.0
    assert list(snap_gains(prob, (1.7e-9, 3.2e-8, 222.0), wd, 7.1)) == [0.0, 0.0, 222.0]
    assert list(snap_gains(prob, (1386.0, -2e-4, 198.0), wd, 6.5)) == [1386.0, 0.0, 198.0]
    assert list(snap_gains(prob, (1386.0, 3543.0, 198.0), wd, 6.5)) == [1386.0, 3543.0, 198.0]
    # the tamed D alone: no pole at the origin (the denominator's constant term is not 0)
    assert PID(*snap_gains(prob, (1.7e-9, 3.2e-8, 222.0), wd, 7.1), 39.0).coefficients()[1][-1] != 0.0


def test_tuned_window_is_the_scanned_window():
    """scan_setup: with settle_s 'auto' the scans of controllers tuned for a reference scan's
    window keep that scan's settle time (controllers.json tuning.AXIS.window_reference.settle_s),
    so the window measured is the window predicted; other controllers get the crossover's rule
    (max(0.15, 40 / (2 pi f_c)): 0.6366 s at 10 Hz); a settle time given in the config wins."""
    from types import SimpleNamespace

    from casapeak.plant_recipe import ScanSetup
    from casapeak.study.context import scan_setup

    def study(settle_s, tuning):
        summary = {"margins": {"x": {"crossover_hz": 10.0}}, "tuning": tuning}
        return SimpleNamespace(recipe=SimpleNamespace(scan=ScanSetup("x", settle_s=settle_s)),
                               load=lambda name: (summary, {}))

    tuned = {"x": {"window_reference": {"settle_s": 0.4928}}}
    assert scan_setup(study(None, tuned)).settle_s == 0.4928
    assert scan_setup(study(None, {"x": {}})).settle_s == pytest.approx(40.0 / (2 * math.pi * 10.0))
    assert scan_setup(study(None, None)).settle_s == pytest.approx(0.6366, abs=1e-4)
    assert scan_setup(study(0.3, tuned)).settle_s == 0.3


def test_window_objective_starts_from_the_records_controllers_too(mass):
    """With the record's own controllers as a point of the problem (the integral-gain answer), the
    window objective runs IPOPT from there as well and keeps that point as a candidate: its
    summary is the reference's own gains, and the chosen answer's predicted window is no worse than
    the reference's (a 5 Hz record on the mass)."""
    from dataclasses import replace

    from casapeak.controllers.designed import _chosen_point
    from casapeak.controllers.designed_window import window_target

    P, abcd, first = mass
    t, e, c_old, L_old = _mass_record(mass)

    point = _chosen_point(first.axes["x"])
    tgt = window_target("x", P.omega, L_old, t, e, (1.0, 1.9), _mass_plant, c_old.response_at, reference_point=point)
    res = design_controllers(P, replace(first.settings, objective="window"), abcd, windows={"x": tgt})
    row = res.axes["x"]
    assert row["reference"]["gains"] == pytest.approx(first.axes["x"][first.axes["x"]["chosen"]]["gains"])
    assert "ipopt_reference" in row and row["reference"]["rows_hold"]
    assert row[row["chosen"]]["predicted_window_p2p"] <= row["reference"]["predicted_window_p2p"]
    assert row["reference"]["predicted_window_p2p"] == pytest.approx(tgt.p2p_old, rel=1e-6)
