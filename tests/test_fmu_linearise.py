"""Linearisation of FMUs by directional derivatives and by finite differences.

Known answers:
* the two-mass spring-damper of tests/fmu_factory.py, whose A, B, C, D are derived by hand from
  its two force balances (fmu_factory.twomass_matrices), exported two independent ways: by
  CasADi's DaeBuilder (FMI 3.0 ME, directional derivatives) and hand-written C (FMI 2.0);
* fmus/twomass_fmi2.fmu (built by fmus/build_twomass.py) against its own hand-derived fmus/twomass.py;
* the stage FMU: directional derivatives against central finite differences (independent
  methods), and against the independent linear model fmus/stage_model.py where present.
"""

from pathlib import Path

import numpy as np
import pytest

from casapeak.exceptions import (CapabilityError, DataError, DimensionError, UnknownVariableError)
from casapeak.fmu import LinearModel, load_fmu

try:
    from tests import fmu_factory
except ImportError:
    import fmu_factory

REPO = Path(__file__).resolve().parents[1]
STAGE_FMU = REPO / "fmus" / "stage6dof.fmu"
TWOMASS_FMI2 = REPO / "fmus" / "twomass_fmi2.fmu"
TWOMASS_FMI2_CS = REPO / "fmus" / "twomass_fmi2_cs.fmu"

PARAMS = {"m1": 3.0, "m2": 0.8, "k1": 150.0, "k12": 250.0, "c1": 0.5, "c12": 3.0}


@pytest.fixture(scope="session")
def factory_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu_factory_lin")


@pytest.fixture(scope="session")
def casadi_model(factory_dir):
    model = load_fmu(fmu_factory.cached(factory_dir, fmu_factory.build_casadi_twomass), isolated=False)
    yield model
    model.close()


@pytest.fixture(scope="session")
def c_model(factory_dir):
    model = load_fmu(fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass), isolated=False)
    yield model
    model.close()


def assert_matrices(lin, expected, atol=1e-8):
    for name, want in zip("ABCD", expected):
        np.testing.assert_allclose(getattr(lin, name), want, rtol=1e-8, atol=atol, err_msg=name)


@pytest.mark.parametrize("method", ["directional", "finite-difference", "auto"])
def test_casadi_fmi3_twomass_matches_hand_derivation(casadi_model, method):
    lin = casadi_model.linearise(inputs=["F1", "F2"], outputs=["x1", "a2"], parameters=PARAMS,
                                 states={"x1": 1e-3, "v2": -0.2}, method=method)
    assert isinstance(lin, LinearModel)
    assert lin.states == ("x1", "v1", "x2", "v2")
    assert lin.inputs == ("F1", "F2") and lin.outputs == ("x1", "a2")
    assert_matrices(lin, fmu_factory.twomass_matrices(**PARAMS))
    assert lin.method == ("finite-difference" if method == "finite-difference" else "directional")
    if method == "auto":
        # both methods ran; on a linear model they agree to round-off (FD step ~6e-6)
        assert set(lin.crosscheck) == {f"{m}_max_{k}" for m in "ABCD" for k in ("abs", "rel")} | {"max_rel"}
        assert lin.crosscheck["max_rel"] == max(lin.crosscheck[f"{m}_max_rel"] for m in "ABCD")
        assert lin.crosscheck["max_rel"] < 1e-8
    else:
        assert lin.crosscheck is None
    md = lin.metadata
    assert md["fmu_sha256"] == casadi_model.file_sha256 and md["fmi_version"] == "3.0"
    assert md["parameters"] == PARAMS
    assert md["operating_point"]["states"] == {"x1": 1e-3, "v1": 0.0, "x2": 0.0, "v2": -0.2}


def test_input_output_order_and_subsets(casadi_model):
    # columns/rows follow the names given: swapped inputs swap B's columns
    lin = casadi_model.linearise(inputs=["F2", "F1"], outputs=["a2"], method="directional")
    A, B, C, D = fmu_factory.twomass_matrices()
    np.testing.assert_allclose(lin.B, B[:, ::-1], atol=1e-12)
    np.testing.assert_allclose(lin.D, D[1:, ::-1], atol=1e-12)


def test_c_fmi2_twomass_by_finite_differences(c_model):
    assert c_model.fmi_version == "2.0" and not c_model.provides_directional_derivatives
    lin = c_model.linearise(parameters=PARAMS)  # default: all inputs, all outputs
    assert lin.method == "finite-difference" and lin.crosscheck is None
    assert lin.inputs == ("F1", "F2") and lin.outputs == ("x1", "a2")
    assert_matrices(lin, fmu_factory.twomass_matrices(**PARAMS))
    with pytest.raises(CapabilityError, match="does not provide directional derivatives"):
        c_model.linearise(method="directional")


def test_state_output_with_empty_dependencies_and_zero_dd_row(factory_dir):
    # The exporter trap: x1 is an output that is a state, declared with dependencies="" and its
    # directional-derivative row is zero (CASAPEAK_DD_TRAP). The C row must still be [1 0 0 0].
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="trap", directional=True, trap=True)
    with load_fmu(path, isolated=False) as model:
        assert model.provides_directional_derivatives
        raw = model._session._instance
        raw.start({}, 0.0)
        by = model._info.description.by_name()
        zero_row = raw.directional_derivative([by["x1"]], [by["x1"]], [1.0])
        raw.free()
        assert zero_row.tolist() == [0.0]  # the trap really is there
        lin = model.linearise(method="auto")
    assert_matrices(lin, fmu_factory.twomass_matrices())
    assert any("is the state itself" in n for n in lin.metadata["notes"])


def test_output_with_empty_dependencies_gets_its_rows_by_finite_differences(factory_dir):
    # a2 is not a state, yet declared dependencies="" with a zero DD row: C, D rows from FD
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="trap_a2", directional=True,
                              trap_a2=True)
    with load_fmu(path, isolated=False) as model:
        lin = model.linearise(method="directional")
    assert lin.method == "directional"
    assert_matrices(lin, fmu_factory.twomass_matrices())
    assert any("'a2' declares no dependencies" in n for n in lin.metadata["notes"])


def test_nominal_zero_is_clamped(factory_dir):
    # nominal="0" on state x2 and input F1 (illegal, occurs): FD steps must use nominal 1
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="nom0", nominal_zero=True)
    with load_fmu(path, isolated=False) as model:
        lin = model.linearise()
    assert_matrices(lin, fmu_factory.twomass_matrices())
    steps = lin.metadata["notes"][0]
    assert "0.0," not in steps and "6.05545" in steps  # eps**(1/3) * max(|0|, 1)


def test_to_frd_matches_direct_evaluation(casadi_model):
    # independent evaluation: C (jw I - A)^-1 B + D by numpy.linalg.solve, with a pure delay
    lin = casadi_model.linearise(method="directional")
    omega = np.logspace(0, 3, 7)
    frd = lin.to_frd(omega, input_delay_s=1e-3)
    A, B, C, D = fmu_factory.twomass_matrices()
    for k, w in enumerate(omega):
        h = C @ np.linalg.solve(1j * w * np.eye(4) - A, B) + D
        np.testing.assert_allclose(frd.response[:, :, k], h * np.exp(-1j * w * 1e-3), rtol=1e-9, atol=1e-14)
    assert frd.inputs == ("F1", "F2") and frd.outputs == ("x1", "a2")
    assert frd.metadata["fmu_sha256"] == casadi_model.file_sha256


def test_variables_and_describe(casadi_model, c_model):
    assert [v.name for v in casadi_model.variables("input")] == ["F1", "F2"]
    assert [v.name for v in casadi_model.variables("state")] == ["x1", "v1", "x2", "v2"]
    p = {v.name: v for v in casadi_model.variables("parameter")}
    assert p["k12"].start == 400.0 and p["k12"].variability == "tunable"
    f1 = casadi_model.variables("input")[0]
    assert (f1.unit, f1.description) == ("N", "force on mass 1")
    text = casadi_model.describe()
    for word in ("FMI 3.0", "ModelExchange", "directional derivatives: yes", "Inputs (2)",
                 "Outputs (2)", "Parameters (6)", "States (4)", "force on mass 1"):
        assert word in text
    assert "directional derivatives: no" in c_model.describe()
    with pytest.raises(DataError, match="causality 'inptu' is not one of"):
        casadi_model.variables("inptu")


def test_bad_names_list_close_matches(casadi_model):
    with pytest.raises(UnknownVariableError) as info:
        casadi_model.linearise(inputs=["F_1"])
    text = str(info.value)
    assert "no input named 'F_1'" in text and "close matches: F1" in text and "valid inputs: F1, F2" in text
    with pytest.raises(UnknownVariableError, match="it exists, with causality 'output'"):
        casadi_model.linearise(inputs=["a2"])
    # states may be asked for as outputs too, so x2 is as close a match as x1
    with pytest.raises(UnknownVariableError, match="no output named 'x'.*close matches: x2, x1"):
        casadi_model.linearise(outputs=["x"])
    # difflib ratios against 'k2': k12 0.8, m2 0.5, k1 0.5 (cutoff 0.5), best first
    with pytest.raises(UnknownVariableError, match="no parameter named 'k2'.*close matches: k12, m2, k1"):
        casadi_model.linearise(parameters={"k2": 1.0})
    with pytest.raises(UnknownVariableError, match="no state named 'x3'"):
        casadi_model.linearise(states={"x3": 0.0})
    with pytest.raises(UnknownVariableError, match="no input named 'F3'"):
        casadi_model.linearise(inputs=["F1"], input_values={"F3": 1.0})


def test_bad_operating_points(casadi_model):
    with pytest.raises(DimensionError, match="sequence of 4 values.*got shape \\(3,\\)"):
        casadi_model.linearise(states=[0.0, 0.0, 0.0])
    with pytest.raises(DimensionError, match="sequence of 2 values"):
        casadi_model.linearise(inputs=["F1", "F2"], input_values=[1.0])
    with pytest.raises(DimensionError, match="listed twice"):
        casadi_model.linearise(inputs=["F1", "F1"])
    with pytest.raises(DataError, match="must be finite"):
        casadi_model.linearise(states={"x1": float("nan")})
    with pytest.raises(DataError, match="must be a real number"):
        casadi_model.linearise(parameters={"m1": "heavy"})
    with pytest.raises(DataError, match="method 'newton' is not one of"):
        casadi_model.linearise(method="newton")
    # an array in state order is accepted and lands in the metadata
    lin = casadi_model.linearise(states=np.array([1e-3, 0.0, 2e-3, 0.0]), method="directional")
    assert lin.metadata["operating_point"]["states"]["x2"] == 2e-3


@pytest.mark.skipif(not TWOMASS_FMI2.is_file(), reason="fmus/twomass_fmi2.fmu not built (fmus/build_twomass.py)")
def test_shipped_fmi2_twomass_against_its_hand_derivation():
    import importlib.util

    spec = importlib.util.spec_from_file_location("twomass_ref", REPO / "fmus" / "twomass.py")
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    params = {"m1": 1.5, "m2": 4.0, "k": 2.0e5, "c": 35.0}
    want = ref.linear_model(params)
    with load_fmu(TWOMASS_FMI2, isolated=True) as model:
        lin = model.linearise(inputs=list(want["inputs"]), outputs=list(want["outputs"]), parameters=params)
    assert lin.method == "finite-difference"
    scale = np.max(np.abs(want["A"]))
    for name in "ABCD":
        np.testing.assert_allclose(getattr(lin, name), want[name], rtol=1e-7, atol=1e-9 * scale, err_msg=name)


@pytest.mark.skipif(not TWOMASS_FMI2_CS.is_file(), reason="fmus/twomass_fmi2_cs.fmu not built (fmus/build_twomass.py)")
def test_cosimulation_only_fmu_cannot_be_linearised():
    with load_fmu(TWOMASS_FMI2_CS, isolated=False) as model:
        assert model.kinds == {"CoSimulation"}
        with pytest.raises(CapabilityError) as info:
            model.linearise()
    text = str(info.value)
    assert "Co-Simulation only" in text and "casapeak.scan.identify" in text


def test_cosimulation_only_factory_fmu(factory_dir):
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="csonly", kinds=("CS",))
    with load_fmu(path, isolated=True) as model:
        assert model.kinds == {"CoSimulation"}
        with pytest.raises(CapabilityError, match="Co-Simulation only.*casapeak.scan.identify"):
            model.linearise()


def _row_relative(a, b):
    """max |a - b| relative to each row's largest |entry| (rows carry different units)."""
    scale = np.maximum(np.abs(a).max(axis=1), np.abs(b).max(axis=1))[:, None]
    return float(np.max(np.divide(np.abs(a - b), scale, out=np.zeros_like(a), where=scale > 0)))


@pytest.mark.skipif(not STAGE_FMU.is_file(), reason="fmus/stage6dof.fmu not built yet (fmus/build_stage.py)")
def test_stage_directional_derivatives_agree_with_finite_differences():
    import warnings

    # at x = 4 mm, inside the cogging period, so the linearisation sees the cogging stiffness
    point = {"pos_x": 0.004}
    with load_fmu(STAGE_FMU, isolated=False) as model:
        assert model.fmi_version == "3.0" and model.provides_directional_derivatives
        inputs = [v.name for v in model.variables("input")]
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the auto cross-check must not warn
            lin = model.linearise(states=point, method="auto")
        fd = model.linearise(states=point, method="finite-difference")
    assert lin.outputs[:6] == ("x", "y", "theta_z", "z", "theta_x", "theta_y")
    assert lin.inputs[:6] == ("F_x", "F_y", "T_z", "F_z", "T_x", "T_y") and list(lin.inputs) == inputs
    assert lin.method == "directional"
    for name in "ABCD":
        assert _row_relative(getattr(lin, name), getattr(fd, name)) < 1e-5, name
        assert lin.crosscheck[f"{name}_max_rel"] < 1e-5
    # independent reference: fmus/stage_model.py's CasADi-Jacobian linear model of the same equations
    stage_model = pytest.importorskip("fmus.stage_model")
    ref = stage_model.linear_model(x_op=0.004)
    assert list(lin.states) == list(ref["states"]) and list(lin.inputs) == list(ref["inputs"])
    for name in "ABCD":
        assert _row_relative(getattr(lin, name), ref[name]) < 1e-9, name
