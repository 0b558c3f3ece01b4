"""Margins on FRD, the margin circle and the interaction index.

References: closed forms for ``L = k e^{-s tau} / (s (s + a))`` (crossover from the quartic
``w^4 + a^2 w^2 - k^2 = 0``, phase crossover from ``atan(w/a) + w tau = pi/2`` solved by brentq),
python-control's ``stability_margins`` on rational loops, the paper's circle numbers (4 dB, 20 deg
-> 0.9748, 0.3438) and the geometry of that circle, the spectral radius of small matrices by hand.
"""

import math

import control
import numpy as np
import pytest
import scipy.optimize

from casapeak.exceptions import DataError, GridError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.margins import (
    circle,
    gershgorin_band,
    gershgorin_clearance,
    interaction_index,
    interaction_matrix,
    loop_margins,
)


def test_margins_of_integrator_lag_delay_against_closed_form():
    k, a, tau = (2 * np.pi * 40) ** 2, 2 * np.pi * 15, 1e-3
    w = paper_grid_rad_s()
    s = 1j * w
    L = k * np.exp(-s * tau) / (s * (s + a))
    m = loop_margins(L, w)
    wc = math.sqrt((-a * a + math.sqrt(a ** 4 + 4 * k * k)) / 2)
    pm = 90 - math.degrees(math.atan(wc / a)) - math.degrees(wc * tau)
    w180 = scipy.optimize.brentq(lambda x: math.atan(x / a) + x * tau - math.pi / 2, 1.0, 1e4)
    gm_db = -20 * math.log10(k / (w180 * math.hypot(w180, a)))
    assert m.crossover_hz == pytest.approx(wc / (2 * np.pi), rel=1e-5)
    assert m.phase_margin_deg == pytest.approx(pm, abs=2e-3)
    assert m.phase_crossover_hz == pytest.approx(w180 / (2 * np.pi), rel=1e-5)
    assert m.gain_margin_db == pytest.approx(gm_db, abs=1e-3)
    assert m.gain_crossovers_hz.size == 1 and m.phase_crossovers_hz.size == 1
    # the same from a 1x1 FRD
    m2 = loop_margins(FRD.from_siso(w, L))
    assert m2.gain_margin_db == m.gain_margin_db


def test_margins_with_several_crossings_against_python_control():
    # PID on a double integrator with a low-pass: a conditionally stable loop with two phase
    # crossovers (|L| > 1 at the low one), plus a lightly damped resonance that crosses 0 dB twice.
    s = control.tf("s")
    wc = 2 * np.pi * 50
    wr = 2 * np.pi * 300
    L = (3e6 * (1 + s / (wc / 3)) * (1 + (wc / 8) / s) / (1 + s / (3 * wc)) / (25 * s ** 2)
         * (2 * np.pi * 400) ** 2 / (s ** 2 + 2 * 0.7 * 2 * np.pi * 400 * s + (2 * np.pi * 400) ** 2)
         * (s ** 2 + 2 * 0.05 * wr * s + wr ** 2) / (s ** 2 + 2 * 0.002 * wr * s + wr ** 2))
    w = np.logspace(0, np.log10(3000), 20000) * 2 * np.pi
    h = np.asarray(L(1j * w)).ravel()
    m = loop_margins(h, w)
    gm, pm, sm, w180, wcs, wstab = control.stability_margins(L, returnall=True)
    pc = np.sort(np.asarray(w180)) / (2 * np.pi)
    gc = np.sort(np.asarray(wcs)) / (2 * np.pi)
    assert m.phase_crossovers_hz.size == pc.size >= 2
    assert m.gain_crossovers_hz.size == gc.size >= 3
    assert np.allclose(m.phase_crossovers_hz, pc, rtol=1e-4)
    assert np.allclose(m.gain_crossovers_hz, gc, rtol=1e-4)
    order = np.argsort(np.asarray(w180))
    # log-linear interpolation between grid points: second-order error, largest next to the
    # lightly damped resonance where the phase turns fastest (measured 3.7e-3 dB there at 20000 points, 3.7e-5 at 200000)
    assert np.allclose(m.gain_margins_db, 20 * np.log10(np.asarray(gm)[order]), atol=1e-2)
    order = np.argsort(np.asarray(wcs))
    assert np.allclose(m.phase_margins_deg, np.asarray(pm)[order], atol=1e-2)
    # worst ones as python-control picks them (smallest |log gm|, smallest |pm|)
    gm1, pm1, _, _, _, _ = control.stability_margins(L)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(gm1), abs=1e-3)
    assert m.phase_margin_deg == pytest.approx(pm1, abs=1e-2)
    assert m.crossover_hz == pytest.approx(gc[0], rel=1e-4)
    assert m.modulus_margin == pytest.approx(np.min(np.abs(1 + h)), rel=1e-12)


def test_no_crossing_gives_inf():
    w = paper_grid_rad_s(100)
    m = loop_margins(0.5 / (1 + 1j * w / 100.0), w)
    assert m.phase_margin_deg == math.inf and m.gain_margin_db == math.inf
    assert math.isnan(m.crossover_hz)


def test_circle_reference_numbers_and_geometry():
    sigma, r = circle(4.0, 20.0)
    assert sigma == pytest.approx(0.9748, abs=5e-5) and r == pytest.approx(0.3438, abs=5e-5)
    for gm_db, pm_deg in [(4, 20), (6, 30), (10, 45), (3, 10)]:
        sigma, r = circle(gm_db, pm_deg)
        g = 10 ** (gm_db / 20)
        # passes through -1/g and through the unit-circle point at the phase margin
        assert abs(-1 / g + sigma) == pytest.approx(r, rel=1e-12)
        p = np.exp(1j * math.radians(-180 + pm_deg))
        assert abs(p + sigma) == pytest.approx(r, rel=1e-12)
        assert r < sigma  # the origin is outside, -1 inside
        assert abs(-1 + sigma) < r
    with pytest.raises(SpecificationError, match="g cos"):
        circle(1.0, 60.0)
    with pytest.raises(SpecificationError, match="> 0 dB"):
        circle(-2.0, 20.0)
    with pytest.raises(SpecificationError, match=r"\(0, 90\)"):
        circle(4.0, 95.0)


def test_interaction_index_on_known_matrices():
    n_f = 3
    P = np.zeros((2, 2, n_f), dtype=complex)
    P[0, 0], P[1, 1] = 2.0, -4.0j
    P[0, 1], P[1, 0] = 0.4, 0.1 + 0.1j
    # M = [[0, |P01/P11|], [|P10/P00|, 0]] -> lambda = sqrt(0.1 * |0.1+0.1j|/2)
    lam = interaction_index(P)
    assert np.allclose(lam, math.sqrt(0.4 / 4 * abs(0.1 + 0.1j) / 2), rtol=1e-12)
    M = interaction_matrix(P)
    assert M[0, 0, 0] == 0 and M[0, 1, 0] == pytest.approx(0.1)
    # unit invariance: scale outputs and inputs of a random 6x6 plant
    rng = np.random.default_rng(0)
    P6 = rng.normal(size=(6, 6, 5)) + 1j * rng.normal(size=(6, 6, 5))
    d_out, d_in = np.diag(rng.uniform(0.1, 10, 6)), np.diag(rng.uniform(0.1, 10, 6))
    P6s = np.einsum("ij,jkf,kl->ilf", d_out, P6, d_in)
    assert np.allclose(interaction_index(P6s), interaction_index(P6), rtol=1e-10)
    # the same value as numpy on one frequency
    M6 = np.abs(P6[:, :, 2] / np.diag(P6[:, :, 2])[None, :])
    np.fill_diagonal(M6, 0)
    assert interaction_index(P6)[2] == pytest.approx(np.max(np.abs(np.linalg.eigvals(M6))), rel=1e-12)
    # FRD input
    w = np.array([1.0, 2.0, 3.0])
    assert np.allclose(interaction_index(FRD(w, P)), lam)


def test_gershgorin_band_and_clearance():
    w = paper_grid_rad_s()
    mask = gershgorin_band(w, 50.0)
    f = w[mask] / (2 * np.pi)
    assert f.min() >= 25.0 and f.max() < 100.0
    s = 1j * w
    L = (2 * np.pi * 50) ** 2 / (s * s) * (1 + s / (2 * np.pi * 50 / 3)) / (1 + s / (2 * np.pi * 150)) / 3
    lam = np.full(w.size, 0.1)
    c = gershgorin_clearance(L, lam, w, 50.0)
    assert c == pytest.approx(np.min((np.abs(1 + L) - 0.1 * np.abs(L))[mask]), rel=1e-12)
    assert gershgorin_clearance(L, lam * 0, w, 50.0) > c


def test_bad_input():
    w = paper_grid_rad_s(10)
    with pytest.raises(GridError):
        loop_margins(np.ones(10), w[::-1])
    with pytest.raises(DataError):
        loop_margins(np.full(10, np.nan), w)
    with pytest.raises(GridError):
        loop_margins(np.ones(10))


def test_modulus_margin_and_its_frequency_against_python_control():
    # python-control's stability_margins on the same FRD: sm = min |1 + L| and its frequency wms
    # (rad/s); python-control refines between grid points, casapeak reads the grid point
    k, a, tau = (2 * np.pi * 40) ** 2, 2 * np.pi * 15, 1e-3
    w = paper_grid_rad_s()
    s = 1j * w
    L = k * np.exp(-s * tau) / (s * (s + a))
    m = loop_margins(L, w)
    _, _, sm, _, _, wms = control.stability_margins(control.frd(L, w))
    assert m.modulus_margin == pytest.approx(sm, rel=1e-4)
    assert m.modulus_margin_hz == pytest.approx(wms / (2 * np.pi), rel=1e-3)


def test_gershgorin_band_edges_are_those_of_eq_11():
    # eq. (11): f_c/2 <= f < 2 f_c, the lower edge in the band and the upper edge out of it
    # (f_c = 32 Hz: powers of two make 2 pi f / (2 pi) exact, so the edges sit on the grid)
    f = np.array([15.0, 16.0, 32.0, 63.0, 64.0, 65.0])
    w = 2 * np.pi * f
    assert np.array_equal((w / (2 * np.pi))[[1, 4]], [16.0, 64.0])
    assert gershgorin_band(w, 32.0).tolist() == [False, True, True, True, False, False]
