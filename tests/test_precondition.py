"""The pre-condition before any design: circle (eq. 20, F = 1), Gershgorin bands (eq. 21, F = 1) and
closed-loop stability (state space, or the generalized Nyquist criterion on the FRD).

References: python-control's ``stability_margins`` (the gain margin of the raised-gain loop), the
closed-loop poles of the state-space loop (``casapeak.loop.closed_loop``, eigenvalues), the
analytic loops ``k/s`` and ``-k/s`` (closed-loop pole ``s = -k`` and ``s = +k``).
"""

import math

import control
import numpy as np
import pytest

from casapeak.controllers import PID, AxisController, ControllerSet, default_stage_controllers
from casapeak.controllers.auto import AutoTuneSettings, auto_tune
from casapeak.exceptions import DimensionError, GridError, InfeasibleError, PreconditionError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.loop import LOOP_DELAY_S, closed_loop
from casapeak.precondition import check_unfiltered_loops, nyquist_unstable_poles

OMEGA = paper_grid_rad_s(600)
S = 1j * OMEGA


def scaled(cs: ControllerSet, gains: dict) -> ControllerSet:
    """Each axis controller times a static gain (a PID with kp only)."""
    return ControllerSet({a: AxisController(a, [PID(gains.get(a, 1.0)), *cs[a].blocks]) for a in cs.axis_order},
                         cs.axis_order)


@pytest.fixture(scope="module")
def two_axes():
    """Two double integrators (kg, kg m^2) with a weak coupling, their auto controllers."""
    r = np.zeros((2, 2, OMEGA.size), dtype=complex)
    r[0, 0] = np.exp(-S * LOOP_DELAY_S) / (3.0 * S ** 2)
    r[1, 1] = np.exp(-S * LOOP_DELAY_S) / (0.2 * S ** 2)
    r[0, 1] = 0.02 * r[0, 0]
    P = FRD(OMEGA, r, ["F_a", "T_b"], ["a", "b"])
    return P, auto_tune(P).controllers


def test_raised_gain_fails_naming_the_axis(two_axes):
    P, cs = two_axes
    report = check_unfiltered_loops(P, cs.frd(OMEGA), gm_db=4.0, pm_deg=20.0)
    assert report.passed and set(report.axes) == {"a", "b"}
    # raise b's gain until python-control's gain margin (on the same FRD loop) is below 4 dB
    gain = 10 ** (9.0 / 20)
    bad = scaled(cs, {"b": gain})
    Lb = P.response[1, 1] * bad["b"].frequency_response(OMEGA)
    gm, _, _, _, _, _ = control.stability_margins(control.FRD(Lb, OMEGA))
    assert 20 * math.log10(gm) < 4.0
    with pytest.raises(PreconditionError) as err:
        check_unfiltered_loops(P, bad.frd(OMEGA), gm_db=4.0, pm_deg=20.0, closed_loop_stable=True)
    text = str(err.value)
    assert "axis 'b'" in text and "axis 'a'" not in text
    assert "margin circle" in text and "Hz" in text and "GM" in text and "PM" in text
    row = err.value.report.axes["b"]
    assert row["gain_margin_db"] == pytest.approx(20 * math.log10(gm), abs=0.05)
    assert row["circle_clearance"] < 0 and not row["passed"]
    assert err.value.report.axes["a"]["passed"]
    assert isinstance(err.value, InfeasibleError)  # exit code 4


def test_every_failing_axis_at_once(two_axes):
    P, cs = two_axes
    bad = scaled(cs, {"a": 3.0, "b": 3.0})
    with pytest.raises(PreconditionError) as err:
        check_unfiltered_loops(P, bad.frd(OMEGA), gm_db=4.0, pm_deg=20.0, closed_loop_stable=True)
    assert "axis 'a'" in str(err.value) and "axis 'b'" in str(err.value)
    assert len([p for p in err.value.problems if "margin circle" in p]) == 2


def test_resonance_gets_notch_advice():
    # a lightly damped mode at 220 Hz on a loop tuned for the rigid body alone
    w_r = 2 * math.pi * 220.0
    rigid = np.exp(-S * LOOP_DELAY_S) / (1.5 * S ** 2)
    P = FRD.from_siso(OMEGA, rigid * (1 + 0.3 * S ** 2 / (S ** 2 + 2 * 0.01 * w_r * S + w_r ** 2)), "F", "q")
    cs = auto_tune(FRD.from_siso(OMEGA, rigid, "F", "q"), AutoTuneSettings(target_crossover_hz=40.0)).controllers
    with pytest.raises(PreconditionError, match=r"axis 'q'.*notch at 2[12]\d(\.\d+)? Hz"):
        check_unfiltered_loops(P, cs, gm_db=4.0, pm_deg=20.0, closed_loop_stable=True)


def stage_frd(omega):
    stage_model = pytest.importorskip("fmus.stage_model")
    plant = stage_model.linear_model()
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], omega,
                             inputs=plant["inputs"][:6], outputs=plant["outputs"], input_delay_s=LOOP_DELAY_S)
    return plant, P


def test_stage_hand_tuned_loops_pass():
    omega = paper_grid_rad_s()
    plant, P = stage_frd(omega)
    cs = default_stage_controllers()
    stable = closed_loop(plant, cs).is_stable
    report = check_unfiltered_loops(P, cs.frd(omega), gm_db=4.0, pm_deg=20.0, closed_loop_stable=stable)
    assert report.passed and report.stability_source == "state space"
    # on the FRD alone the Nyquist count agrees (the design grid starts above the suspension modes)
    report = check_unfiltered_loops(P, cs.frd(omega), gm_db=4.0, pm_deg=20.0)
    assert report.closed_loop_stable and report.nyquist.reliable
    for row in report.axes.values():
        assert row["circle_clearance"] > 0 and row["gershgorin_clearance"] > 0


@pytest.mark.parametrize("gain", [1.0, 4.0, 0.05])
def test_nyquist_count_agrees_with_state_space_poles(gain):
    # 1 mHz - 10 kHz: the whole loop, suspension modes and the delay's roll-off included
    omega = 2 * np.pi * np.logspace(-3, 4, 3000)
    plant, P = stage_frd(omega)
    cs = scaled(default_stage_controllers(), {a: gain for a in default_stage_controllers().axis_order})
    poles = closed_loop(plant, cs, pade_order=5).poles
    L = np.einsum("ijk,jk->ijk", P.response, cs.frequency_responses(omega))
    count = nyquist_unstable_poles(L, omega)
    assert count.reliable
    assert count.unstable_poles == int(np.sum(poles.real > 0))
    assert count.origin_poles == 12  # PID integral and disturbance observer on each of 6 axes


def test_nyquist_analytic_first_order_loops():
    w = 2 * np.pi * np.logspace(-3, 3, 400)
    k = 50.0
    ok = nyquist_unstable_poles((k / (1j * w))[None, None, :], w)
    assert ok.unstable_poles == 0 and ok.origin_poles == 1
    bad = nyquist_unstable_poles((-k / (1j * w))[None, None, :], w)  # closed-loop pole at s = +k
    assert bad.unstable_poles == 1
    # an open-loop unstable plant stabilised: L = k/(s - 1), k = 5: closed loop s = 1 - k < 0
    L = (5.0 / (1j * w - 1.0))[None, None, :]
    assert nyquist_unstable_poles(L, w, open_loop_unstable_poles=1).unstable_poles == 0
    wrong = nyquist_unstable_poles(L, w, open_loop_unstable_poles=0)  # the open loop's pole not given
    assert not wrong.reliable and "open loop has more" in wrong.notes[0]
    # PD on a double integrator, grid starting where the lead already acts (slope -1.1, phase -108 deg):
    # the closures at both ends are exact, so the count is a whole number to rounding
    z = 2 * np.pi * 1e-2
    pd = (100.0 * (1 + 1j * w / z) / (1j * w) ** 2)[None, None, :]
    count = nyquist_unstable_poles(pd[:, :, w >= 3 * z], w[w >= 3 * z])
    assert count.unstable_poles == 0 and count.raw_count == pytest.approx(0.0, abs=1e-9)
    # gain still above 1 at the grid's end: not reliable
    assert not nyquist_unstable_poles((1e9 / (1j * w))[None, None, :], w).reliable


def test_unstable_closed_loop_reported_by_nyquist(two_axes):
    P, cs = two_axes
    with pytest.raises(PreconditionError, match="unstable"):
        check_unfiltered_loops(P, scaled(cs, {"a": 8.0}).frd(OMEGA), gm_db=4.0, pm_deg=20.0)
    with pytest.raises(PreconditionError, match="state space"):
        check_unfiltered_loops(P, cs.frd(OMEGA), gm_db=4.0, pm_deg=20.0, closed_loop_stable=False)


def test_bad_input(two_axes):
    P, cs = two_axes
    C = cs.frd(OMEGA)
    with pytest.raises(SpecificationError, match="band_factors"):
        check_unfiltered_loops(P, C, gm_db=4.0, pm_deg=20.0, band_factors=(2.0, 0.5))
    with pytest.raises(SpecificationError, match="circle"):
        check_unfiltered_loops(P, C, gm_db=1.0, pm_deg=60.0)
    full = FRD(OMEGA, C.response + 0.1, C.inputs, C.outputs)
    with pytest.raises(DimensionError, match="diagonal"):
        check_unfiltered_loops(P, full, gm_db=4.0, pm_deg=20.0)
    with pytest.raises(GridError, match="same frequency grid"):
        check_unfiltered_loops(P, cs.frd(OMEGA * 1.01), gm_db=4.0, pm_deg=20.0)


def test_strong_coupling_fails_the_gershgorin_band():
    # P_12 = 0.9 P_11, P_21 = 0.9 P_22: M = [[0, 0.9], [0.9, 0]] (eq. 9), spectral radius 0.9 (eq. 10).
    # With PM 45 deg at the crossover, |1 + L| = 2 sin(22.5 deg) = 0.765 < 0.9 |L| = 0.9 there.
    r = np.zeros((2, 2, OMEGA.size), dtype=complex)
    r[0, 0] = np.exp(-S * LOOP_DELAY_S) / (3.0 * S ** 2)
    r[1, 1] = np.exp(-S * LOOP_DELAY_S) / (0.2 * S ** 2)
    r[0, 1] = 0.9 * r[0, 0]
    r[1, 0] = 0.9 * r[1, 1]
    P = FRD(OMEGA, r, ["F_a", "T_b"], ["a", "b"])
    diag = FRD(OMEGA, r * np.eye(2)[:, :, None], ["F_a", "T_b"], ["a", "b"])
    cs = auto_tune(diag).controllers
    with pytest.raises(PreconditionError) as err:
        check_unfiltered_loops(P, cs, gm_db=4.0, pm_deg=20.0, closed_loop_stable=True)
    assert "Gershgorin" in str(err.value) and "axis 'a'" in str(err.value) and "axis 'b'" in str(err.value)
    row = err.value.report.axes["a"]
    assert row["circle_clearance"] > 0  # the circle alone is met
    L = r[0, 0] * cs["a"].frequency_response(OMEGA)
    f = OMEGA / (2 * np.pi)
    band = (f >= 0.5 * row["crossover_hz"]) & (f < 2.0 * row["crossover_hz"])
    assert row["gershgorin_clearance"] == pytest.approx(np.min(np.abs(1 + L[band]) - 0.9 * np.abs(L[band])), rel=1e-9)
    assert row["gershgorin_clearance"] < 0


def test_nyquist_says_when_the_grid_cannot_tell():
    # the stage's suspension (0.35-1.23 Hz) sits at the paper grid's start (1 Hz): with the auto
    # controllers (integral action only, no observer) the count on that grid is not trusted; the
    # state-space closed loop (stable) passes, and a grid from 10 mHz counts 0 unstable poles.
    omega = paper_grid_rad_s()
    plant, P = stage_frd(omega)
    cs = auto_tune(P).controllers
    with pytest.raises(PreconditionError, match="cannot be told from the FRD") as err:
        check_unfiltered_loops(P, cs, gm_db=4.0, pm_deg=20.0)
    assert not err.value.report.nyquist.reliable
    assert all(row["passed"] for row in err.value.report.axes.values())  # only the stability was unknown
    stable = closed_loop(plant, cs).is_stable
    assert stable
    assert check_unfiltered_loops(P, cs, gm_db=4.0, pm_deg=20.0, closed_loop_stable=stable).passed
    wide = 2 * np.pi * np.logspace(-2, np.log10(500.0), 1500)
    _, Pw = stage_frd(wide)
    count = nyquist_unstable_poles(np.einsum("ijk,jk->ijk", Pw.response, cs.frequency_responses(wide)), wide)
    assert count.reliable and count.unstable_poles == 0 and count.origin_poles == 6
