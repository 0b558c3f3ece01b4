"""The scan window's predicted error (casapeak.design.window), the window condition in the design
(casapeak.design.window_choice) and the verdict on the plant (casapeak.verdict).

References: a sample-by-sample simulation of the sampled loop (the closed loop's first-order-hold
realisation and the filter's own Tustin state space, casapeak.controllers.PeakFilter.discretise,
the algebraic loop solved at every sample), independent of the damped transform; the continuous
error filter of eq. (30) (casapeak.loop.apply_error_filter), which the Tustin filter approaches at
10 kHz; central differences for the Jacobian; and the FMU's own verification scan of a linear
plant, which the prediction must reproduce.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from casapeak.cli import main
from casapeak.controllers import PID, AxisController, ControllerSet, PeakFilter, PhaseLead, statespace
from casapeak.design.window import window_loop
from casapeak.loop import LOOP_DELAY_S, apply_error_filter, closed_loop, foh_discretise
from casapeak.verdict import judge

FS = 10_000.0
MASS = 25.0


def _mass_loop():
    """One rigid axis 1/(m s^2) under PID + lead, crossover near 40 Hz."""
    plant = {"A": np.array([[0.0, 1.0], [0.0, 0.0]]), "B": np.array([[0.0], [1.0 / MASS]]),
             "C": np.array([[1.0, 0.0]]), "D": np.zeros((1, 1))}
    wc = 2 * np.pi * 40
    kp = MASS * wc ** 2 / 3
    pid = PID(kp=kp, ki=kp * 2 * np.pi * 5, kd=MASS * wc / 3, derivative_filter_hz=400.0)
    return plant, ControllerSet({"x": AxisController("x", [pid, PhaseLead(40.0, 30.0)])})


def _record(n: int = 3000):
    t = np.arange(n) / FS
    # a settling transient, the line the filter is for and its second harmonic, some noise
    e = (4e-6 * np.exp(-t / 0.05) * np.cos(2 * np.pi * 13 * t) + 1e-6 * np.sin(2 * np.pi * 6.67 * t)
         + 3e-7 * np.sin(2 * np.pi * 13.34 * t + 0.3) + 2e-8 * np.random.default_rng(0).standard_normal(n))
    return t, e[None, :]


def _reference_simulation(plant, cs, e, params):
    """The loop e_F = e - T (F - 1) e_F stepped sample by sample (module docstring)."""
    cl = closed_loop(plant, cs, None, LOOP_DELAY_S, 3)
    ir, iy = cl.inputs.index("r_x"), cl.outputs.index("y_x")
    A, B, C, D = cl.A, cl.B[:, [ir]], cl.C[[iy], :], cl.D[np.ix_([iy], [ir])]
    Ad, Bd0, Bd1 = foh_discretise((A, B, C, D), 1 / FS)
    Bh, Dh = (Ad @ Bd1 + Bd0)[:, 0], float((C @ Bd1 + D)[0, 0])
    F = statespace.static_gain(1.0)
    for p in params:
        F = statespace.series(F, PeakFilter(p["freq_hz"], p["rho"], p["eta"]).discretise(FS))
    Af, Bf, Cf, Df = (np.asarray(m, dtype=float) for m in F)
    x, xf = np.zeros(Ad.shape[0]), np.zeros(Af.shape[0])
    out = np.empty(e.size)
    for k in range(e.size):
        # u = (F - 1) e_F = Cf xf + (Df - 1) e_F, y = C x + Dh u, e_F = e - y: solved for e_F
        cf, d1 = float((Cf @ xf)[0]), float(Df[0, 0]) - 1.0
        ef = (e[k] - float(C[0] @ x) - Dh * cf) / (1.0 + Dh * d1)
        u = cf + d1 * ef
        xf = Af @ xf + Bf[:, 0] * ef
        x = Ad @ x + Bh * u
        out[k] = ef
    return out


@pytest.fixture(scope="module")
def mass_window():
    plant, cs = _mass_loop()
    t, e = _record()
    return plant, cs, t, e, window_loop(plant, cs, "x", t, e, (0.2, t[-1]))


@pytest.mark.parametrize("params", [[{"freq_hz": 6.67, "rho": 1.0, "eta": 0.0}],
                                    [{"freq_hz": 6.67, "rho": 0.003, "eta": 1e-10}],
                                    [{"freq_hz": 6.67, "rho": 0.3, "eta": 0.0}, {"freq_hz": 13.34, "rho": 0.05, "eta": 0.0}]])
def test_window_error_is_the_sampled_loop_stepped_sample_by_sample(mass_window, params):
    plant, cs, t, e, wl = mass_window
    ref = _reference_simulation(plant, cs, e[0], params)[wl.window]
    got = wl.error(params)
    assert np.max(np.abs(got - ref)) <= 1e-7 * np.ptp(ref)
    assert wl.ratio(params) == pytest.approx(np.ptp(ref) / np.ptp(e[0][wl.window]), rel=1e-7)


def test_window_error_approaches_the_continuous_error_filter_of_eq_30(mass_window):
    plant, cs, t, e, wl = mass_window
    params = [{"freq_hz": 6.67, "rho": 0.5, "eta": 0.0}]
    cont = apply_error_filter(t, e, plant, cs, {"x": [PeakFilter(6.67, 0.5, 0.0)]})[0][wl.window]
    assert np.max(np.abs(wl.error(params) - cont)) <= 1e-3 * np.ptp(cont)


def test_a_filter_with_rho_equal_eta_changes_nothing(mass_window):
    *_, e, wl = mass_window
    np.testing.assert_allclose(wl.error([{"freq_hz": 6.67, "rho": 0.2, "eta": 0.2}]), e[0][wl.window],
                               rtol=0, atol=1e-9 * np.ptp(e))


def test_window_jacobian_against_central_differences(mass_window):
    *_, wl = mass_window
    p = [{"freq_hz": 6.67, "rho": 0.3, "eta": 1e-3}]
    wrt = [(0, "rho"), (0, "eta"), (0, "w0")]
    _, J = wl.error_and_jacobian(p, wrt)
    for c, (_, name) in enumerate(wrt):
        # steps well above the prediction's rounding level (~1e-9 relative after the undamping)
        key, h = ("freq_hz", 1e-2) if name == "w0" else (name, 1e-4)
        step = h / (2 * np.pi) if name == "w0" else h
        up, dn = [dict(p[0])], [dict(p[0])]
        up[0][key] += step
        dn[0][key] -= step
        fd = (wl.error(up) - wl.error(dn)) / (2 * h)
        assert np.max(np.abs(fd - J[:, c])) <= 1e-4 * np.max(np.abs(J[:, c])), name


def test_batch_ratio_equals_single_ratios(mass_window):
    *_, wl = mass_window
    batch = [[{"freq_hz": 6.67, "rho": r, "eta": 0.0}] for r in (1e-4, 1e-2, 0.3, 1.0)]
    np.testing.assert_allclose(wl.batch_ratio(batch, chunk=3), [wl.ratio(b) for b in batch], rtol=1e-12)


# --- the window condition in a study, and the verdict --------------------------------------------
def _axis(run):
    return json.loads((run / "design.json").read_text())["axes"]


def test_window_condition_turns_a_filter_that_ruins_the_scan_into_one_that_helps(stranger_study):
    # The 2x2 chain: its steady-state optimum (rho = 1) slows the loop's settling through the window.
    axes = _axis(stranger_study)
    (axis, d), = axes.items()
    w = d["window"]
    assert w["judged"] and w["binds"] and w["steady_state_choice"]["ratio"] > 2.0
    assert w["offered"] and w["ratio"] < 0.9 and d["chosen"]["source"] == "ipopt:window"
    assert d["chosen"]["params"][0]["rho"] < 0.1 < d["window"]["steady_state_choice"]["params"][0]["rho"]
    ver = json.loads((stranger_study / "verification.json").read_text())["axes"][axis]
    # a linear plant: the prediction is what the FMU measures
    assert 100 * (w["ratio"] - 1) == pytest.approx(ver["change_percent"], abs=1.0)
    verdict = json.loads((stranger_study / "verdict.json").read_text())
    assert verdict["status"] == "improved" and verdict["judged_on"] == "fmu"
    assert verdict["change_percent"]["plant"] == pytest.approx(ver["change_percent"])


def test_without_the_window_condition_the_study_ends_worse_on_plant_with_exit_4(stranger_study, tmp_path, capsys):
    config = (stranger_study / "config.toml").read_text().replace("window_condition = true", "window_condition = false")
    assert "window_condition = false" in config
    (tmp_path / "c.toml").write_text(config)
    assert main(["design", str(tmp_path / "c.toml"), "--out", str(tmp_path / "R"), "--no-progress", "--no-report"]) == 4
    lines = capsys.readouterr().out.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("results:"))
    assert lines[first - 1].startswith("VERDICT WORSE_ON_PLANT") and lines[-1] == lines[first - 1]
    verdict = json.loads((tmp_path / "R" / "verdict.json").read_text())
    assert verdict["status"] == "worse_on_plant" and verdict["change_percent"]["plant"] > 100
    assert verdict["change_percent"]["eq30"] < 0       # the steady-state proxy said better


def _summaries(plant=None, td=None, eq30=-50.0, offered=True, others=None):
    design = {"axes": {"x": {"window": {"offered": offered, "reason": "none lowers it"}}}}
    row = {"change_percent": {"x": eq30, **(others or {})}}
    evaluation = {"steady_state": row, "time_domain": None if td is None else {"change_percent": {"x": td, **(others or {})}}}
    verification = ({"source": "fmu", "axes": {"x": {"change_percent": plant},
                                               **{a: {"change_percent": v} for a, v in (others or {}).items()}}}
                    if plant is not None else {"source": "from data", "axes": {}})
    return design, evaluation, verification


@pytest.mark.parametrize("plant, td, expected", [(-40.0, -41.0, "improved"), (+30.0, -41.0, "worse_on_plant"),
                                                 (-0.5, -41.0, "no_filter"), (None, -41.0, "improved"),
                                                 (None, +5.0, "worse_on_plant"), (None, None, "improved")])
def test_verdict_follows_the_measurement_closest_to_the_machine(plant, td, expected):
    v = judge("x", *_summaries(plant=plant, td=td), tolerance_points=1.0)
    assert v["status"] == expected
    assert v["judged_on"] == ("fmu" if plant is not None else "time_domain" if td is not None else "eq30")


def test_verdict_names_axes_worse_through_coupling_and_refused_filters_and_placeholders():
    v = judge("x", *_summaries(plant=-40.0, others={"y": 12.5, "z": 0.4}), placeholder_disturbance=True)
    assert v["status"] == "improved" and v["worse_axes"] == {"y": 12.5} and "y +12.50 %" in v["reason"]
    assert "placeholder" in v["reason"]
    v = judge("x", *_summaries(plant=-40.0, offered=False))
    assert v["status"] == "no_filter" and not v["offered"] and "none lowers it" in v["reason"]
