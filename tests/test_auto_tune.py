"""The "auto" controllers: per-axis loop shaping from the plant's own FRD.

References: hand-derived PID + lead on the double integrator ``1/(m s^2)`` (closed forms below),
python-control's ``stability_margins`` on the same loops (FRD and transfer function with a Pade
delay), the hand-tuned stage preset (``casapeak.controllers.defaults``) and the margin circle of
paper eqs. (2)-(3) for 4 dB / 20 deg.
"""

import math

import control
import numpy as np
import pytest

from casapeak.controllers import ControllerSet, PhaseLead, default_stage_controllers
from casapeak.controllers.auto import AutoTuneSettings, auto_tune, find_resonances, upper_gain_margin_db
from casapeak.exceptions import DimensionError, InfeasibleError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.loop import LOOP_DELAY_S, check_closed_loop_stable
from casapeak.margins import circle, loop_margins

OMEGA = paper_grid_rad_s(600)
S = 1j * OMEGA


def siso(h, inp="u", out="y"):
    return FRD.from_siso(OMEGA, h, inp, out)


def test_hand_derived_pd_on_double_integrator():
    # No integral, no low-pass, no delay: C = kp (1 + s beta/wc) / (1 + s/(beta wc)) on 1/(m s^2).
    # |C(j wc)| = kp beta (|1 + j beta| / |1 + j/beta| = beta), so |L(j wc)| = 1 gives kp = m wc^2 / beta;
    # the phase at wc is atan(beta) - atan(1/beta) = 53.130 deg for beta = 3, the loop's phase margin.
    m, fc, beta = 2.5, 40.0, 3.0
    wc = 2 * math.pi * fc
    settings = AutoTuneSettings(target_crossover_hz=fc, phase_margin_deg=50.0, integral_ratio=0.0,
                                lowpass_ratio=0.0, lead_beta=beta, loop_delay_s=0.0)
    res = auto_tune(siso(1.0 / (m * S ** 2)), settings)
    ctrl = res.controllers["y"]
    pid = ctrl.blocks[0]
    assert len(ctrl.blocks) == 1  # 53.13 deg > 50 deg: no extra lead
    assert pid.kp == pytest.approx(m * wc ** 2 / beta, rel=1e-9)
    assert pid.ki == 0.0
    pm_hand = math.degrees(math.atan(beta) - math.atan(1.0 / beta))
    assert pm_hand == pytest.approx(53.130, abs=1e-3)
    # python-control on the exact transfer function (no grid) agrees
    L = control.tf(1.0, [m, 0.0, 0.0]) * ctrl.to_transfer_function()
    gm, pm, wcg, wcp = control.margin(L)
    assert wcp / (2 * math.pi) == pytest.approx(fc, rel=1e-6)
    assert pm == pytest.approx(pm_hand, abs=1e-6)
    assert res.axes["y"]["phase_margin_deg"] == pytest.approx(pm_hand, abs=0.05)
    assert res.axes["y"]["crossover_hz"] == pytest.approx(fc, rel=1e-4)
    assert res.axes["y"]["plant"]["fitted_mass"] == pytest.approx(m, rel=1e-9)


def test_hand_derived_lead_sized_for_the_phase_margin():
    # Same loop asking for 60 deg: the added lead must give 60 - 53.130 = 6.870 deg at wc, and its
    # unit gain at its centre keeps kp = m wc^2 / beta.
    m, fc, beta = 0.4, 25.0, 3.0
    wc = 2 * math.pi * fc
    settings = AutoTuneSettings(target_crossover_hz=fc, phase_margin_deg=60.0, integral_ratio=0.0,
                                lowpass_ratio=0.0, lead_beta=beta, loop_delay_s=0.0)
    ctrl = auto_tune(siso(1.0 / (m * S ** 2)), settings).controllers["y"]
    lead = [b for b in ctrl.blocks if isinstance(b, PhaseLead)]
    assert len(lead) == 1
    assert lead[0].phase_deg == pytest.approx(60.0 - 53.130102, abs=1e-4)
    assert ctrl.blocks[0].kp == pytest.approx(m * wc ** 2 / beta, rel=1e-9)
    L = control.tf(1.0, [m, 0.0, 0.0]) * ctrl.to_transfer_function()
    _, pm, _, wcp = control.margin(L)
    assert pm == pytest.approx(60.0, abs=1e-6)
    assert wcp / (2 * math.pi) == pytest.approx(fc, rel=1e-6)


def test_full_structure_with_delay_agrees_with_python_control():
    # PID + lead + low-pass on e^{-s tau}/(m s^2), crossover chosen: python-control's margins on the
    # same FRD and on the transfer function with a 5th-order Pade delay agree with casapeak's.
    m = 2.0
    res = auto_tune(siso(np.exp(-S * LOOP_DELAY_S) / (m * S ** 2), "T_a", "phi"))
    axis = res.axes["phi"]
    ctrl = res.controllers["phi"]
    L = np.exp(-S * LOOP_DELAY_S) / (m * S ** 2) * ctrl.frequency_response(OMEGA)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.FRD(L, OMEGA))
    assert axis["phase_margin_deg"] == pytest.approx(pm, abs=0.05)
    assert axis["phase_margin_deg"] == pytest.approx(45.0, abs=0.05)
    assert axis["crossover_hz"] == pytest.approx(wgc / (2 * math.pi), rel=1e-3)
    assert axis["gain_margin_db"] == pytest.approx(20 * math.log10(gm), abs=0.05)
    Ltf = control.tf(1.0, [m, 0.0, 0.0]) * ctrl.to_transfer_function() * control.tf(*control.pade(LOOP_DELAY_S, 5))
    gms, pms, _, _, wgcs, _ = control.stability_margins(Ltf, returnall=True)
    assert pms[0] == pytest.approx(axis["phase_margin_deg"], abs=0.05)
    upper = [g for g in gms if g > 1]
    assert 20 * math.log10(min(upper)) == pytest.approx(axis["gain_margin_db"], abs=0.05)
    # the crossover is the delay-bounded one: 2 pi f_c tau = 0.05 rad
    assert axis["crossover_hz"] == pytest.approx(0.05 / (2 * math.pi * LOOP_DELAY_S), rel=1e-3)
    sigma, r_m = circle(4.0, 20.0)
    assert axis["circle_clearance"] == pytest.approx(np.min(np.abs(L + sigma)) - r_m, abs=1e-12)
    assert axis["circle_clearance"] >= 0.05


def resonant_plant(m=1.5, f_r=220.0, zeta=0.01, weight=0.3):
    # rigid body plus a lightly damped mode: 1/(m s^2) + weight/(m (s^2 + 2 zeta w_r s + w_r^2))
    w_r = 2 * math.pi * f_r
    return np.exp(-S * LOOP_DELAY_S) * (1.0 / (m * S ** 2) + weight / (m * (S ** 2 + 2 * zeta * w_r * S + w_r ** 2)))


def test_lightly_damped_mode_above_crossover_gets_a_notch():
    # The mode's peak is about weight/(2 zeta) = 15 times (+23.5 dB) the rigid line at 220 Hz; with the
    # crossover at 40 Hz the loop's gain there is about -20 dB before the notch: it breaks the gain margin.
    P = siso(resonant_plant(), "F", "q")
    no_notch = AutoTuneSettings(target_crossover_hz=40.0, max_notches=0)
    with pytest.raises(InfeasibleError, match=r"axis 'q'.*GM"):
        auto_tune(P, no_notch)
    res = auto_tune(P, AutoTuneSettings(target_crossover_hz=40.0))
    axis = res.axes["q"]
    assert len(axis["notches_hz"]) == 1
    # the poles of P are the mode's (220 Hz); its zeros, the antiresonance, at 220 / sqrt(1 + weight)
    assert axis["notches_hz"][0] == pytest.approx(220.0, rel=0.02)
    assert axis["circle_clearance"] >= 0.05
    assert axis["gain_margin_db"] >= 8.0
    assert axis["phase_margin_deg"] == pytest.approx(45.0, abs=0.1)
    L = P.response[0, 0] * res.controllers["q"].frequency_response(OMEGA)
    m = loop_margins(L, OMEGA)
    assert upper_gain_margin_db(m, m.crossover_hz) >= 8.0
    sigma, r_m = circle(4.0, 20.0)
    assert np.min(np.abs(L + sigma)) - r_m >= 0.05


def test_find_resonances_against_the_analytic_mode():
    res = find_resonances(resonant_plant(zeta=0.02), OMEGA)
    assert len(res) == 1
    assert res[0].freq_hz == pytest.approx(220.0, rel=0.02)
    assert 0.005 < res[0].damping < 0.06
    assert find_resonances(np.exp(-S * LOOP_DELAY_S) / S ** 2, OMEGA) == []


def test_spring_mass_with_resonance_below_crossover():
    # 1/(m s^2 + c s + k): suspension at 3 Hz, far below the crossover; units rad and N m
    m, f0, zeta = 0.02, 3.0, 0.02
    w0 = 2 * math.pi * f0
    P = siso(np.exp(-S * LOOP_DELAY_S) / (m * (S ** 2 + 2 * zeta * w0 * S + w0 ** 2)), "T_b", "beta")
    res = auto_tune(P)
    axis = res.axes["beta"]
    assert axis["crossover_hz"] == pytest.approx(53.05, rel=0.01)
    assert axis["phase_margin_deg"] == pytest.approx(45.0, abs=0.1)
    assert axis["notches_hz"] == []
    assert axis["plant"]["fitted_mass"] == pytest.approx(m, rel=0.01)  # 1/(m s^2) above the suspension


def test_mimo_names_sizes_and_description_round_trip():
    # 3x3, other names, order and units; off-diagonal coupling is ignored by the tuning
    masses = {"q2": 0.05, "p1": 40.0, "r3": 3.0}
    names = list(masses)
    r = np.zeros((3, 3, OMEGA.size), dtype=complex)
    for i, n in enumerate(names):
        r[i, i] = np.exp(-S * LOOP_DELAY_S) / (masses[n] * S ** 2)
    r[0, 1] = 0.01 * r[0, 0]
    P = FRD(OMEGA, r, ["u_" + n for n in names], names)
    res = auto_tune(P, AutoTuneSettings(sample_rate_hz=5000.0))
    assert isinstance(res.controllers, ControllerSet)
    assert res.controllers.axis_order == tuple(names)
    for n in names:
        assert res.axes[n]["plant"]["fitted_mass"] == pytest.approx(masses[n], rel=1e-6)
        res.controllers[n].check_sample_rate(5000.0)
    again = ControllerSet.from_description(res.controllers.describe())
    assert np.allclose(again.frequency_responses(OMEGA), res.controllers.frequency_responses(OMEGA), rtol=1e-12)
    # 1x1 and 6x6 work too: 6 decoupled double integrators
    six = FRD.diagonal(OMEGA, np.array([np.exp(-S * LOOP_DELAY_S) / (k * S ** 2) for k in range(1, 7)]),
                       [f"in{k}" for k in range(6)], [f"out{k}" for k in range(6)])
    assert len(auto_tune(six).controllers) == 6


def test_auto_on_the_stage_matches_the_hand_tuned_preset():
    stage_model = pytest.importorskip("fmus.stage_model")
    plant = stage_model.linear_model()
    omega = paper_grid_rad_s()
    P = FRD.from_state_space(plant["A"], plant["B"][:, :6], plant["C"], plant["D"][:, :6], omega,
                             inputs=plant["inputs"][:6], outputs=plant["outputs"], input_delay_s=LOOP_DELAY_S)
    res = auto_tune(P)
    hand = default_stage_controllers()
    assert res.controllers.axis_order == hand.axis_order
    for i, a in enumerate(hand.axis_order):
        m = loop_margins(P.response[i, i] * hand[a].frequency_response(omega), omega)
        auto = res.axes[a]
        assert abs(auto["crossover_hz"] / m.crossover_hz - 1.0) <= 0.10, a
        assert abs(auto["phase_margin_deg"] - m.phase_margin_deg) <= 5.0, a
        assert auto["circle_clearance"] > 0.05
    # the 6x6 closed loop (with the loop delay, Pade 3) is stable with the auto controllers
    assert check_closed_loop_stable(plant, res.controllers).is_stable


def test_bad_input():
    with pytest.raises(SpecificationError) as err:
        AutoTuneSettings(phase_margin_deg=95.0, lead_beta=0.5, gain_margin_db=-1.0)
    text = str(err.value)
    assert "phase_margin_deg" in text and "lead_beta" in text and "gain_margin_db" in text
    with pytest.raises(DimensionError, match="square"):
        auto_tune(FRD(OMEGA, np.ones((2, 3, OMEGA.size))))
    with pytest.raises(SpecificationError, match="outside the FRD's grid"):
        auto_tune(siso(1 / S ** 2), AutoTuneSettings(target_crossover_hz=1e4))
    # a crossover the delay cannot allow: PM 45 deg needs more lead than allowed at 2 kHz of 1 ms delay
    with pytest.raises(InfeasibleError, match="axis 'y'"):
        auto_tune(siso(np.exp(-S * 1e-3) / S ** 2), AutoTuneSettings(target_crossover_hz=300.0))


# --- plants that are not masses ------------------------------------------------------------------
def _python_control_margins(h, ctrl):
    """python-control's stability margins of ``h C`` on the FRD grid (an independent reference)."""
    L = control.frd(h * ctrl.frequency_response(OMEGA), OMEGA)
    gm, pm, _, _ = control.stability_margins(L)[:4]
    return 20 * np.log10(gm) if np.isfinite(gm) else math.inf, pm


def test_current_loop_gets_an_integral_structure_that_clears_the_circle():
    # i / v = 1 / (L s + R), L = 2 mH, R = 0.5 Ohm (corner 39.8 Hz), with the loop delay: a mass-line
    # PID would need ~190 deg of lead here; an integrating structure meets 45 deg and the circle
    delay = np.exp(-S * LOOP_DELAY_S)
    h = delay / (2e-3 * S + 0.5)
    res = auto_tune(siso(h))
    ax = res.axes["y"]
    assert ax["plant_type"] == 0 and ax["structure"] in ("PI", "I")
    sigma, r_m = circle(4.0, 20.0)                       # paper eqs. (2)-(3)
    L = h * res.controllers["y"].frequency_response(OMEGA)
    assert np.min(np.abs(L + sigma) - r_m) > 0.05
    gm_db, pm = _python_control_margins(h, res.controllers["y"])
    assert pm >= 44.0 and gm_db >= 8.0
    assert ax["phase_margin_deg"] == pytest.approx(pm, abs=0.5)


@pytest.mark.parametrize("h, kind, structure", [
    # two carriages on springs: 4 kg at 2 Hz (type 0), the mass line above the mode -> PID
    (1 / (4.0 * S ** 2 + 2 * 0.02 * 4.0 * (2 * np.pi * 2) * S + 4.0 * (2 * np.pi * 2) ** 2), 0, "PID"),
    # torque -> speed of a free inertia 0.08 kg m^2 (type 1) -> PI
    (1 / (0.08 * S), 1, "PI"),
    # a rigid body 25 kg (type 2) -> PID, as on the stage
    (1 / (25.0 * S ** 2), 2, "PID"),
])
def test_the_plant_type_from_its_low_frequency_phase_picks_the_structure(h, kind, structure):
    h = h * np.exp(-S * LOOP_DELAY_S)
    ax = auto_tune(siso(h)).axes["y"]
    assert (ax["plant_type"], ax["structure"]) == (kind, structure)
    assert ax["phase_margin_deg"] >= 44.0 and ax["circle_clearance"] > 0.05


def test_a_differentiating_plant_is_refused_with_a_reason():
    # a velocity against a stiff spring: s / k at low frequency, +90 deg
    h = S / (1e4 + 0.01 * S ** 2) * np.exp(-S * LOOP_DELAY_S)
    with pytest.raises(InfeasibleError, match=r"\+90 deg.*differentiating.*--pair IN:OUT"):
        auto_tune(siso(h))
