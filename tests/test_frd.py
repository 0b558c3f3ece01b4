"""FRD type: evaluation against python-control, algebra identities, persistence, bad input."""

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casapeak.exceptions import DataError, DimensionError, GridError
from casapeak.frd import FRD, check_grid, paper_grid_rad_s


def test_paper_grid_is_1000_log_points_from_1_to_500_hz():
    # Paper section 4: 1000 points, log-spaced, 1 Hz to 500 Hz.
    w = paper_grid_rad_s()
    assert w.size == 1000
    assert w[0] == pytest.approx(2 * np.pi * 1.0) and w[-1] == pytest.approx(2 * np.pi * 500.0)
    assert np.allclose(np.diff(np.log(w)), np.log(500) / 999)


@pytest.mark.parametrize("seed", range(4))
def test_state_space_response_matches_python_control(seed):
    # Reference: python-control's own frequency response of the same system, 1e-9 relative.
    np.random.seed(seed)
    sys = control.rss(10, 3, 2)
    w = paper_grid_rad_s(200)
    ours = FRD.from_state_space(sys.A, sys.B, sys.C, sys.D, w).response
    ref = control.frequency_response(sys, w).complex
    ref = ref.reshape(ours.shape)
    assert np.max(np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-300)) < 1e-9


def test_stage_plant_matches_python_control_elementwise():
    # The shipped stage's 6x6 plant: couplings 1e6 below the diagonal at 1 Hz, two equal
    # suspension eigenvalues; the plain modal sum is off by 2e-8 there. Reference: python-control
    # (LU solve per frequency), elementwise relative 1e-9 (benchmarks/bench_frd.py's accuracy target).
    from fmus.stage_model import linear_model

    lin = linear_model()
    A, B, C, D = lin["A"], lin["B"][:, :6], lin["C"], lin["D"][:, :6]
    w = paper_grid_rad_s()
    ours = FRD.from_state_space(A, B, C, D, w).response
    ref = control.frequency_response(control.ss(A, B, C, D), w).complex.reshape(ours.shape)
    assert np.max(np.abs(ours - ref) / np.abs(ref)) < 1e-9


def test_double_integrator_with_modes_and_delay_matches_closed_form():
    # Known answer: 1/(m s^2) e^{-s tau} for a 25 kg mass, evaluated by hand.
    m, tau = 25.0, 150e-6
    A = np.array([[0, 1], [0, 0]])
    B = np.array([[0], [1 / m]])
    C = np.array([[1, 0]])
    D = np.zeros((1, 1))
    w = paper_grid_rad_s(50)
    frd = FRD.from_state_space(A, B, C, D, w, input_delay_s=tau)
    expected = np.exp(-1j * w * tau) / (m * (1j * w) ** 2)
    assert np.allclose(frd[0, 0], expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("tau_in, tau_out", [((1e-4, 3e-4), (2e-4, 5e-5, 0.0)),   # one per channel
                                              (1.5e-4, 5e-5)])                         # one for all
def test_delays_per_channel_and_common_multiply_each_element(tau_in, tau_out):
    # Known answer: element (i, j) of a system with delays is G_ij(jw) exp(-jw (tau_in_j + tau_out_i)),
    # G from python-control without delays; D != 0 so the feedthrough is delayed too.
    np.random.seed(7)
    sys = control.rss(6, 3, 2)
    sys.D[:] = np.random.default_rng(7).standard_normal(sys.D.shape)
    w = paper_grid_rad_s(120)
    ours = FRD.from_state_space(sys.A, sys.B, sys.C, sys.D, w, input_delay_s=tau_in, output_delay_s=tau_out)
    G = control.frequency_response(sys, w).complex.reshape(ours.response.shape)
    t_in = np.broadcast_to(tau_in, (2,))
    t_out = np.broadcast_to(tau_out, (3,))
    total = t_out[:, None, None] + t_in[None, :, None]
    expected = G * np.exp(-1j * w[None, None, :] * total)
    assert np.max(np.abs(ours.response - expected) / np.abs(expected)) < 1e-9


def test_near_defective_matrix_uses_solve_and_stays_accurate():
    # A Jordan block: the modal form is ill-conditioned; reference is python-control.
    A = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    w = paper_grid_rad_s(30)
    ours = FRD.from_state_space(A, B, C, np.zeros((1, 1)), w)[0, 0]
    assert np.allclose(ours, 1 / (1j * w + 1) ** 3, rtol=1e-10)


def test_rigid_body_double_pole_is_exact_where_eig_splits_it():
    # A two-inertia drivetrain (torque on inertia 1, speed of inertia 2): the rigid-body double
    # pole at 0 is defective; eig splits it into +-5e-7j with cond(V) ~ 2e6, and the modal sum
    # alone is off by 2.5e-7. Known answer by hand: w2/tau = (c s + k) / (s (J1 J2 s^2 + c (J1 + J2) s
    # + k (J1 + J2))).
    J1, J2, k, c = 0.01, 0.02, 50.0, 0.01
    A = np.array([[0, 1, 0, 0], [-k / J1, -c / J1, k / J1, c / J1], [0, 0, 0, 1], [k / J2, c / J2, -k / J2, -c / J2]])
    B = np.array([[0.0], [1 / J1], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 0.0, 1.0]])
    w = paper_grid_rad_s(400, 0.1, 1000.0)
    s = 1j * w
    expected = (c * s + k) / (s * (J1 * J2 * s**2 + c * (J1 + J2) * s + k * (J1 + J2)))
    ours = FRD.from_state_space(A, B, C, np.zeros((1, 1)), w)[0, 0]
    assert np.max(np.abs(ours - expected) / np.abs(expected)) < 1e-12


def test_control_round_trip_keeps_names_and_data():
    w = paper_grid_rad_s(20)
    frd = FRD(w, np.random.default_rng(0).standard_normal((2, 3, 20)) + 0j, ["a", "b", "c"], ["p", "q"])
    back = FRD.from_control(frd.to_control())
    assert back.inputs == ("a", "b", "c") and back.outputs == ("p", "q")
    assert np.array_equal(back.response, frd.response)


def test_save_load_round_trip(tmp_path):
    w = paper_grid_rad_s(20)
    frd = FRD(w, np.exp(1j * np.outer(np.ones(4), w)).reshape(2, 2, 20), metadata={"fmu_sha256": "ab", "op": [1, 2]})
    path = frd.save(tmp_path / "p.npz")
    back = FRD.load(path)
    assert np.array_equal(back.response, frd.response) and back.metadata == frd.metadata
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temporary file


def test_stage_arrays_round_trip_keeps_parts_names_and_no_complex_array():
    w = paper_grid_rad_s(20)
    rng = np.random.default_rng(1)
    frd = FRD(w, rng.standard_normal((2, 3, 20)) + 1j * rng.standard_normal((2, 3, 20)), ["a", "b", "c"], ["p", "q"])
    arrays = frd.to_arrays("P_grid")
    assert sorted(arrays) == ["P_grid_im", "P_grid_inputs", "P_grid_omega", "P_grid_outputs", "P_grid_re"]
    assert not any(np.iscomplexobj(v) for v in arrays.values())      # what a stage's .npz holds
    assert np.array_equal(arrays["P_grid_im"], frd.response.imag)
    back = FRD.from_arrays({**arrays, "other": np.zeros(1)}, "P_grid", {"source": "identified"})
    assert np.array_equal(back.response, frd.response) and np.array_equal(back.omega, w)
    assert back.inputs == ("a", "b", "c") and back.outputs == ("p", "q") and back.metadata == {"source": "identified"}
    with pytest.raises(DataError, match=r"'C'.*C_omega"):
        FRD.from_arrays(arrays, "C")


complex_matrices = st.integers(min_value=0, max_value=2**31 - 1).map(
    lambda seed: np.random.default_rng(seed).standard_normal((3, 3, 7, 2)) @ np.array([1, 1j]))


@settings(max_examples=40, deadline=None)
@given(complex_matrices, complex_matrices)
def test_algebra_identities(a, b):
    # Per-frequency algebra: (ab)^-1 = b^-1 a^-1, S + T = I, L (I+L)^-1 = (I+L)^-1 L.
    w = paper_grid_rad_s(7)
    A, B = FRD(w, a + 3 * np.eye(3)[:, :, None]), FRD(w, b + 3 * np.eye(3)[:, :, None])
    assert np.allclose(((A @ B).inv()).response, (B.inv() @ A.inv()).response, atol=1e-9)
    eye = FRD.identity(w, A.outputs)
    assert np.allclose((A.sensitivity() + A.complementary_sensitivity()).response, eye.response, atol=1e-9)
    assert np.allclose((A @ A.sensitivity()).response, A.complementary_sensitivity().response, atol=1e-9)


@pytest.mark.parametrize("omega, match", [
    ([1.0, 3.0, 2.0], "strictly increasing"),
    ([0.0, 1.0], "positive"),
    ([1.0, np.nan], "NaN"),
    ([[1.0, 2.0]], "1-D"),
])
def test_bad_grids_are_rejected_with_the_reason(omega, match):
    with pytest.raises(GridError, match=match):
        check_grid(omega)


def test_bad_shapes_and_values_are_rejected():
    w = paper_grid_rad_s(5)
    with pytest.raises(DimensionError, match=r"n_freq=5"):
        FRD(w, np.ones((1, 1, 4)))
    with pytest.raises(DataError, match="NaN"):
        FRD(w, np.full((1, 1, 5), np.nan))
    with pytest.raises(DimensionError, match="2 inputs but b has 3 outputs"):
        FRD(w, np.ones((2, 2, 5))) @ FRD(w, np.ones((3, 1, 5)))
    with pytest.raises(GridError, match="same grid"):
        FRD(w, np.ones((1, 1, 5))) + FRD(w * 2, np.ones((1, 1, 5)))
    with pytest.raises(DimensionError, match="did you mean"):
        FRD(w, np.ones((1, 1, 5)), ["F_x"], ["x"])["xx", "F_x"]
    with pytest.raises(DataError, match="singular"):
        FRD(w, np.zeros((2, 2, 5))).inv()


def test_star_is_scalar_only_and_elementwise_is_named():
    # python-control's sys1 * sys2 is the series connection; here that is @, and two FRDs refuse *
    w = paper_grid_rad_s(5)
    a = FRD(w, np.arange(1, 21, dtype=complex).reshape(2, 2, 5))
    b = FRD(w, np.full((2, 2, 5), 2.0 + 1.0j))
    with pytest.raises(DimensionError, match="a @ b for the series connection"):
        a * b
    np.testing.assert_array_equal(a.elementwise(b).response, a.response * b.response)
    np.testing.assert_array_equal((3.0 * a).response, 3.0 * a.response)
    np.testing.assert_array_equal((a * 3.0).response, 3.0 * a.response)
    np.testing.assert_allclose((a @ b).response, np.einsum("ijk,jlk->ilk", a.response, b.response))
    with pytest.raises(DimensionError, match="takes an FRD"):
        a.elementwise(2.0)
