"""Property-based tests (hypothesis) of the FRD algebra, the margin circle, the design's exact
constraint evaluation and the peak filter.

Known answers, each from an independent computation:
- FRD algebra against numpy per frequency (``np.linalg.inv``, ``@``) and matrix identities
  (``A^-1 A = I``, ``(AB)^-1 = B^-1 A^-1``, ``S + T = I``, ``S (I + L) = I``);
- interpolation against the closed form of power laws ``k (j w)^p`` (log-magnitude and phase are
  affine in ``log w``, so polar interpolation in log-frequency is exact);
- the margin circle of eqs. (2)-(3) against its defining geometry: it passes through ``-1/g`` and
  through the unit-circle point at the phase margin, ``e^{j(-180 deg + pm)}``;
- ``AxisProblem.check`` / ``alpha_star`` against (20)-(22) evaluated directly with numpy in their
  original, divided form with ``L = G Fn / Fd`` (paper eqs. 20-22), not the multiplied-through rows;
- the peak filter of eq. (1): ``F(j w0) = rho / eta`` and ``|F(j w)| >= 1`` because
  ``|Fn|^2 - |Fd|^2 = 4 w0^2 w^2 (rho^2 - eta^2)``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from casapeak.frd import FRD, paper_grid_rad_s

PROPS = settings(deadline=None, max_examples=50)
seeds = st.integers(0, 2**32 - 1)


def _random_frd(rng, n_out, n_in, n_freq, omega=None, diag_boost=0.0):
    omega = omega if omega is not None else np.sort(rng.uniform(1.0, 1e3, n_freq))
    r = rng.normal(size=(n_out, n_in, n_freq)) + 1j * rng.normal(size=(n_out, n_in, n_freq))
    if diag_boost:
        k = min(n_out, n_in)
        r[np.arange(k), np.arange(k), :] += diag_boost
    return FRD(omega, 0.5 * r, [f"u{i}" for i in range(n_in)], [f"y{i}" for i in range(n_out)])


def _per_freq(frd):
    return np.moveaxis(frd.response, -1, 0)  # (n_freq, n_out, n_in)


# --- FRD algebra ------------------------------------------------------------------------------------
@PROPS
@given(seed=seeds, n=st.integers(1, 4), n_freq=st.integers(2, 12))
def test_inverse_matches_numpy_and_is_an_inverse(seed, n, n_freq):
    rng = np.random.default_rng(seed)
    a = _random_frd(rng, n, n, n_freq, diag_boost=3.0)   # diagonally dominant: well conditioned
    inv = a.inv()
    np.testing.assert_allclose(_per_freq(inv), np.linalg.inv(_per_freq(a)), rtol=1e-12, atol=1e-14)
    eye = np.broadcast_to(np.eye(n), (n_freq, n, n))
    np.testing.assert_allclose(_per_freq(inv @ a), eye, atol=1e-12)
    np.testing.assert_allclose(_per_freq(a @ inv), eye, atol=1e-12)
    assert inv.inputs == a.outputs and inv.outputs == a.inputs


@PROPS
@given(seed=seeds, dims=st.tuples(*[st.integers(1, 3)] * 4), n_freq=st.integers(2, 10))
def test_series_products_match_numpy_and_associate(seed, dims, n_freq):
    rng = np.random.default_rng(seed)
    p, q, r, s = dims
    omega = np.sort(rng.uniform(1.0, 1e3, n_freq))
    omega = np.unique(omega)
    assume(omega.size == n_freq)
    a, b, c = (_random_frd(rng, m, k, n_freq, omega) for m, k in ((p, q), (q, r), (r, s)))
    ab = a @ b
    np.testing.assert_allclose(_per_freq(ab), _per_freq(a) @ _per_freq(b), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose((ab @ c).response, (a @ (b @ c)).response, rtol=1e-10, atol=1e-12)
    assert ab.inputs == b.inputs and ab.outputs == a.outputs
    # scalar and sum rules
    np.testing.assert_allclose((2.5 * a - a).response, 1.5 * a.response, rtol=1e-12, atol=1e-15)


@PROPS
@given(seed=seeds, n=st.integers(1, 3), n_freq=st.integers(2, 10))
def test_inverse_of_a_product(seed, n, n_freq):
    rng = np.random.default_rng(seed)
    a = _random_frd(rng, n, n, n_freq, diag_boost=3.0)
    b = _random_frd(rng, n, n, n_freq, omega=a.omega, diag_boost=3.0)
    np.testing.assert_allclose((a @ b).inv().response, (b.inv() @ a.inv()).response, rtol=1e-10, atol=1e-12)


@PROPS
@given(seed=seeds, n=st.integers(1, 4), n_freq=st.integers(2, 10))
def test_sensitivity_identities(seed, n, n_freq):
    rng = np.random.default_rng(seed)
    L = _random_frd(rng, n, n, n_freq, diag_boost=3.0)     # I + L well conditioned
    S, T = L.sensitivity(), L.complementary_sensitivity()
    eye = np.broadcast_to(np.eye(n), (n_freq, n, n))
    np.testing.assert_allclose(_per_freq(S) + _per_freq(T), eye, atol=1e-12)          # S + T = I
    np.testing.assert_allclose(_per_freq(S) @ (eye + _per_freq(L)), eye, atol=1e-12)  # S (I + L) = I
    if n == 1:  # SISO closed form 1 / (1 + L)
        np.testing.assert_allclose(S.response[0, 0], 1 / (1 + L.response[0, 0]), rtol=1e-12)


@PROPS
@given(seed=seeds, n_out=st.integers(1, 3), n_in=st.integers(1, 3), n_freq=st.integers(1, 15),
       note=st.text(max_size=20))
def test_save_load_round_trip_is_exact(tmp_path_factory, seed, n_out, n_in, n_freq, note):
    rng = np.random.default_rng(seed)
    a = _random_frd(rng, n_out, n_in, n_freq)
    omega = np.unique(a.omega)
    assume(omega.size == n_freq)
    a.metadata = {"note": note, "seed": seed, "values": [1.5, -2.0]}
    path = a.save(tmp_path_factory.mktemp("frd") / "a.npz")
    b = FRD.load(path)
    np.testing.assert_array_equal(b.omega, a.omega)
    np.testing.assert_array_equal(b.response, a.response)
    assert (b.inputs, b.outputs, b.metadata) == (a.inputs, a.outputs, a.metadata)


@PROPS
@given(p=st.floats(-3.0, 3.0), log_k=st.floats(-6.0, 6.0), seed=seeds, n_new=st.integers(2, 30))
def test_interpolation_is_exact_on_power_laws(p, log_k, seed, n_new):
    omega = paper_grid_rad_s(n=40)
    k = 10.0 ** log_k

    def law(w):
        return k * (1j * w) ** p

    frd = FRD.from_siso(omega, law(omega))
    rng = np.random.default_rng(seed)
    new = np.unique(rng.uniform(omega[0], omega[-1], n_new))
    out = frd.interpolate(new)
    np.testing.assert_allclose(out.response[0, 0], law(new), rtol=1e-9)


# --- the margin circle ------------------------------------------------------------------------------
def _circle_limit_db(pm_deg):
    """The gain margin at which g cos(phi) = 1 (eqs. 2-3 have a circle only above it)."""
    return -20 * math.log10(math.cos(math.radians(pm_deg)))


@PROPS
@given(excess_db=st.floats(1e-3, 30.0), pm_deg=st.floats(0.5, 80.0))
def test_margin_circle_passes_through_both_margin_points(excess_db, pm_deg):
    from casapeak.margins import circle

    gm_db = _circle_limit_db(pm_deg) + excess_db
    g, phi = 10 ** (gm_db / 20), math.radians(pm_deg)
    assert g * math.cos(phi) > 1
    sigma, r_m = circle(gm_db, pm_deg)
    centre = -sigma
    gain_point = -1.0 / g                                  # on the negative real axis: gain margin g
    phase_point = complex(math.cos(math.pi + phi), -math.sin(math.pi + phi))  # |.| = 1 at angle -180 + pm
    assert abs(phase_point) == pytest.approx(1.0)
    assert abs(gain_point - centre) == pytest.approx(r_m, rel=1e-9)
    assert abs(phase_point - centre) == pytest.approx(r_m, rel=1e-9)
    assert abs(-1.0 - centre) < r_m                        # the critical point lies inside the disc


@PROPS
@given(fraction=st.floats(0.01, 0.99), pm_deg=st.floats(0.5, 89.5))
def test_no_circle_when_g_cos_phi_is_at_most_one(fraction, pm_deg):
    from casapeak.exceptions import SpecificationError
    from casapeak.margins import circle

    gm_db = fraction * _circle_limit_db(pm_deg)
    g, phi = 10 ** (gm_db / 20), math.radians(pm_deg)
    assert g * math.cos(phi) < 1
    with pytest.raises(SpecificationError, match="no margin circle exists"):
        circle(gm_db, pm_deg)


# --- the design's exact constraint evaluation --------------------------------------------------------
GM_DB, PM_DEG = 4.0, 20.0


def _loop(w):
    """Double integrator 1/(m s^2) with a 150 us delay under lead + PI control, crossover 50 Hz."""
    wc = 2 * np.pi * 50.0

    def pc(s):
        lead_pi = (s / (wc / 3) + 1) / (s / (wc * 3) + 1) * (1 + wc / 10 / s)
        return lead_pi * np.exp(-s * 150e-6) / (25.0 * s ** 2)

    return pc(1j * w) / abs(pc(1j * wc))   # |P C| = 1 at 50 Hz by construction


def _problem(freqs_hz):
    from casapeak.design import AxisProblem, DesignSettings, PeakFilterSpec, Variant
    from casapeak.margins import circle

    w = paper_grid_rad_s(n=120)
    f = w / 2 / np.pi
    lam_full = 0.3 * np.ones_like(w)
    lam = np.where((f >= 25.0) & (f < 100.0), lam_full, 0.0)   # Gershgorin band 0.5..2 x 50 Hz
    d = 1e-6 / np.sqrt(1 + (f / 20) ** 2) + 3e-5 * np.exp(-0.5 * ((f - 6.67) / 0.3) ** 2)
    sigma, r_m = circle(GM_DB, PM_DEG)
    filters = [PeakFilterSpec(fr, rho_min=1e-3, eta_max=1e-4, rho_init=1e-3) for fr in freqs_hz]
    return AxisProblem("x", w, [Variant("m25", _loop(w), lam, lam_full, 50.0)], d, filters,
                       DesignSettings(gm_db=GM_DB, pm_deg=PM_DEG), sigma, r_m)


@pytest.fixture(scope="module")
def problems():
    # one filter (the affine fast path) and two filters (the casadi row map)
    return {1: _problem([6.67]), 2: _problem([6.67, 13.4])}


def numpy_ratios(ap, params, alpha):
    """(20)-(22) in their divided form with L = G F, F = prod Fn/Fd (paper eq. 1), numpy only."""
    s = 1j * ap.omega
    F = np.ones_like(s)
    for p in params:
        w0 = 2 * np.pi * p["freq_hz"]
        F = F * (s ** 2 + 2 * p["rho"] * w0 * s + w0 ** 2) / (s ** 2 + 2 * p["eta"] * w0 * s + w0 ** 2)
    var = ap.variants[0]
    L = var.loop * F
    return {"circle": ap.r_m / np.abs(ap.sigma + L),                 # (20) |sigma + L| >= r_m
            "gershgorin": var.lam * np.abs(L) / np.abs(1 + L),       # (21) |1 + L| >= lambda |L|
            "sensitivity": alpha * ap.disturbance_abs / np.abs(1 + L)}  # (22) |alpha d S| <= 1


@settings(deadline=None, max_examples=50)
@given(n_filters=st.sampled_from([1, 2]), log_rho=st.lists(st.floats(-3.0, 0.0), min_size=2, max_size=2),
       eta_frac=st.lists(st.floats(1e-3, 1.0), min_size=2, max_size=2), log_alpha=st.floats(3.0, 8.0))
def test_exact_constraint_check_matches_numpy(problems, n_filters, log_rho, eta_frac, log_alpha):
    ap = problems[n_filters]
    params = [{"freq_hz": spec.freq_hz, "rho": 10.0 ** log_rho[j], "eta": eta_frac[j] * spec.eta_max}
              for j, spec in enumerate(ap.filters)]
    alpha = 10.0 ** log_alpha
    q = ap.q_from_params(params)
    ref = numpy_ratios(ap, params, alpha)
    check = ap.check(q, alpha)
    for kind, ratio in ref.items():
        worst = check.worst(kind)
        masked = ratio[ap.variants[0].lam > 0] if kind == "gershgorin" else ratio
        assert worst.worst_margin == pytest.approx(1.0 - masked.max(), rel=1e-8, abs=1e-9), kind
        assert worst.worst_freq_hz == pytest.approx(ap.freq_hz[np.nonzero(ratio == masked.max())[0][0]], rel=1e-12)
    feasible = all(r.max() <= 1.0 for r in ref.values())
    margin = min(abs(1.0 - r.max()) for r in ref.values())
    if margin > 1e-9:  # away from the boundary the verdicts must agree exactly
        assert check.feasible == feasible
    # alpha_star: the largest alpha with (22) holding, = min |1 + L| / |d|, when (20)-(21) hold
    stab_ok = max(ref["circle"].max(), ref["gershgorin"].max()) <= 1.0
    a_star, ok = ap.alpha_star(q)
    if abs(max(ref["circle"].max(), ref["gershgorin"].max()) - 1.0) > 1e-9:
        assert ok == stab_ok
        expected = float(np.min(alpha / ref["sensitivity"])) if stab_ok else 0.0
        assert a_star == pytest.approx(expected, rel=1e-9)


# --- the peak filter --------------------------------------------------------------------------------
@PROPS
@given(freq_hz=st.floats(0.5, 2000.0), rho=st.floats(1e-6, 1.0), eta_frac=st.floats(1e-6, 0.999),
       seed=seeds)
def test_peak_filter_gain_is_rho_over_eta_at_w0(freq_hz, rho, eta_frac, seed):
    from casapeak.controllers import PeakFilter

    eta = eta_frac * rho
    pf = PeakFilter(freq_hz, rho, eta)
    w0 = 2 * np.pi * freq_hz
    h0 = pf.frequency_response(np.array([w0]))[0]
    assert h0.real == pytest.approx(rho / eta, rel=1e-9)
    assert abs(h0.imag) <= 1e-9 * rho / eta
    assert pf.peak_gain == pytest.approx(rho / eta, rel=1e-15)
    # |F| >= 1 everywhere (|Fn|^2 - |Fd|^2 = 4 w0^2 w^2 (rho^2 - eta^2)), -> 1 far from w0
    w = np.random.default_rng(seed).uniform(1e-3, 1e3, 20) * w0
    h = pf.frequency_response(w)
    assert np.all(np.abs(h) >= 1.0 - 1e-12)
    num_re, num_im = pf.numerator_response(w)
    den_re, den_im = pf.denominator_response(w)
    np.testing.assert_allclose(h, (num_re + 1j * num_im) / (den_re + 1j * den_im), rtol=1e-12)
    # against the transfer-function polynomials (an independent evaluation of eq. 1)
    num, den = pf.coefficients()
    np.testing.assert_allclose(h, np.polyval(num, 1j * w) / np.polyval(den, 1j * w), rtol=1e-8)
