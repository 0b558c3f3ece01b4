"""FMU import against the FMI standard, on FMUs that use what other tools' FMUs use.

Every FMU here is built by tests/conformance_fmus.py from hand-written C equations; the
reference A, B, C, D of each is written by hand next to its builder (``*_matrices``), and the
drivetrain's frequency response in closed form from its two torque balances
(``drivetrain_response``). Features and where they are tested:

=================================  =========  =========  ==========================================
feature                            FMI 2.0    FMI 3.0    outcome
=================================  =========  =========  ==========================================
no inputs                          yes        yes (DD)   A, C and eigenvalues; frd reports them
Float32 channels                   -          yes        steps at float32 resolution, D exact
discrete / Integer / Boolean       yes        yes        refused as channels, with the reason
arrays, sizes from structural par  -          yes        element-wise A, B, C, D (DD and FD)
declared types (unit, nominal)     yes        yes        units shown, nominal sets the FD step
clocks                             -          yes        continuous part linearised, clocked refused
identical / different duplicates   yes        -          accepted / refused as duplicates
no states (static gain)            yes        yes (DD)   D only
nothing to linearise               yes        -          refused, saying why
empty directional-derivative call  -          yes        never sent to the FMU
check against the description      yes        -          every problem at once, platform included
=================================  =========  =========  ==========================================
"""

from __future__ import annotations

import json
import re
import tomllib

import numpy as np
import pytest
import tomli_w

from casapeak.cli import main
from casapeak.exceptions import CapabilityError, ConfigError, FMUArchiveError, UnknownVariableError
from casapeak.fmu import check_archive, load_fmu
from casapeak.fmu.conformance import check_channels, default_channels, read_description
from casapeak.fmu.description import parse_model_description
from casapeak.fmu.linearise import DEFAULT_REL_STEP
from casapeak.frd import FRD
from casapeak.loop import LOOP_DELAY_S

try:
    from tests import conformance_fmus as cf
except ImportError:  # pytest run from inside tests/
    import conformance_fmus as cf


def build(folder, builder, **kwargs):
    return cf.cached(folder, builder, **kwargs)


def assert_model(lin, matrices, rtol=1e-9, atol=1e-9):
    for name, got, want in zip("ABCD", (lin.A, lin.B, lin.C, lin.D), matrices):
        want = np.asarray(want, dtype=float)
        assert got.shape == want.shape, (name, got.shape, want.shape)
        np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=name)


# --- no inputs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmi3, dd", [(False, False), (True, True)], ids=["fmi2-fd", "fmi3-dd"])
def test_a_model_without_inputs_linearises_to_A_and_C(conformance_dir, fmi3, dd):
    fmu = build(conformance_dir, cf.build_dahlquist, fmi3=fmi3, dd=dd)
    with load_fmu(fmu, isolated=False) as model:
        lin = model.linearise()
    assert lin.method == ("directional" if dd else "finite-difference")
    assert lin.inputs == () and lin.outputs == ("x",)
    # FD at x0 = 1 with step 6e-6: round-off ~ eps/h = 4e-11
    assert_model(lin, cf.dahlquist_matrices(), rtol=1e-9)
    np.testing.assert_allclose(lin.eigenvalues, [-cf.DAHLQUIST_K], rtol=1e-9)
    assert any(n.startswith("no inputs: the model is dx/dt = A x") for n in lin.metadata["notes"])
    with pytest.raises(CapabilityError, match="0 inputs and 1 outputs.*no frequency response.*-2.0"):
        lin.to_frd(np.array([1.0, 2.0]))


def test_frd_command_reports_a_model_without_inputs(conformance_dir, tmp_path, capsys):
    fmu = build(conformance_dir, cf.build_dahlquist)
    out = tmp_path / "dahlquist.npz"
    assert main(["frd", str(fmu), "--trusted", "--out", str(out), "--param", "k=5"]) == 0
    text = capsys.readouterr().out
    assert "no inputs" in text and "eigenvalues of A (1/s): -5" in text
    saved = np.load(out)
    np.testing.assert_allclose(saved["A"], [[-5.0]], rtol=1e-9)   # der(x) = -k x with k = 5
    np.testing.assert_allclose(saved["C"], [[1.0]], rtol=1e-9)
    assert saved["B"].shape == (1, 0)


def test_default_channels_are_the_fmus_own_continuous_ones(conformance_dir):
    assert default_channels(build(conformance_dir, cf.build_dahlquist)) == ([], ["x"])
    assert default_channels(build(conformance_dir, cf.build_discrete)) == (["u"], ["y"])
    assert default_channels(build(conformance_dir, cf.build_statespace)) == (
        ["u[1]", "u[2]", "u[3]"], ["y[1]", "y[2]"])
    assert default_channels(build(conformance_dir, cf.build_drivetrain_fmi2)) == (["tau"], ["speed"])
    # no continuous output: the states stand in (here x is local and the only output discrete)
    xml = read_description(build(conformance_dir, cf.build_dahlquist, fmi3=True, dd=True))
    local = parse_model_description(_dahlquist_without_outputs())
    assert default_channels(local) == ([], ["x"])
    assert xml.states[0].state.name == "x"


def _dahlquist_without_outputs() -> bytes:
    return b"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="d" instantiationToken="{t}">
  <ModelExchange modelIdentifier="d"/>
  <ModelVariables>
    <Float64 name="x" valueReference="0" initial="exact" start="1"/>
    <Float64 name="der(x)" valueReference="1" derivative="0"/>
    <Int32 name="count" valueReference="2" causality="output" variability="discrete"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
    <ContinuousStateDerivative valueReference="1"/>
  </ModelStructure>
</fmiModelDescription>"""


# --- Float32 ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("u", [1.0, 1000.0, 1e5])
def test_float32_channels_get_float32_steps(conformance_dir, u):
    fmu = build(conformance_dir, cf.build_feedthrough32)
    with load_fmu(fmu, isolated=False) as model:
        lin = model.linearise(input_values={"u32": u, "u64": u})
    # y32 = u32 (Float32 in and out), y64 = 2 u64, z32 = fl32(4 u64): D by hand, 0 states.
    # A float64-sized step gives errors of up to 1 % here (float32 rounding over a 6e-6 step).
    assert_model(lin, cf.feedthrough_matrices(), rtol=1e-4, atol=1e-6)
    assert abs(lin.D[0, 0] - 1.0) < 1e-6   # the step actually applied to a Float32 input is used


# --- discrete variables ------------------------------------------------------------------------------
@pytest.mark.parametrize("fmi3", [False, True], ids=["fmi2", "fmi3"])
def test_discrete_channels_are_refused_with_the_reason(conformance_dir, fmi3):
    fmu = build(conformance_dir, cf.build_discrete, fmi3=fmi3)
    with load_fmu(fmu, isolated=False) as model:
        assert_model(model.linearise(), cf.discrete_matrices())   # defaults skip the discrete ones
        with pytest.raises(CapabilityError, match=r"input 'gear' .*Int.*continuous-time mode"):
            model.linearise(inputs=["gear"])
        with pytest.raises(CapabilityError, match=r"output 'yd' .*variability is 'discrete'.*no derivative"):
            model.linearise(outputs=["yd"])
        with pytest.raises(CapabilityError, match=r"output 'reset' .*type Boolean"):
            model.linearise(outputs=["reset"])


# --- FMI 3 arrays ------------------------------------------------------------------------------------
@pytest.mark.parametrize("dd", [True, False], ids=["dd", "fd"])
def test_array_variables_linearise_element_by_element(conformance_dir, dd):
    fmu = build(conformance_dir, cf.build_statespace, dd=dd)
    with load_fmu(fmu, isolated=False) as model:
        lin = model.linearise()
        assert lin.method == ("directional" if dd else "finite-difference")
        assert lin.states == ("x[1]", "x[2]") and lin.outputs == ("y[1]", "y[2]")
        assert_model(lin, cf.statespace_matrices())
        # some elements of arrays, out of order: columns u[3], u[1] and row y[2] of B, C, D
        part = model.linearise(inputs=["u[3]", "u[1]"], outputs=["y[2]"], input_values={"u[1]": 0.5})
        # one element of an array parameter set, the others keep their start values
        changed = model.linearise(parameters={"A[1,2]": 7.0, "D[2,3]": -1.5})
    A, B, C, D = cf.statespace_matrices()
    assert_model(part, (A, B[:, [2, 0]], C[[1]], D[[1]][:, [2, 0]]))
    A, B, C, D = cf.statespace_matrices()
    A[0, 1], D[1, 2] = 7.0, -1.5
    assert_model(changed, (A, B, C, D))
    # FRD from the model against C (jwI - A)^-1 B + D evaluated from the parameters directly
    omega = np.array([0.5, 3.0, 40.0])
    frd = lin.to_frd(omega)
    A, B, C, D = cf.statespace_matrices()
    for k, w in enumerate(omega):
        ref = C @ np.linalg.solve(1j * w * np.eye(2) - A, B) + D
        np.testing.assert_allclose(frd.response[:, :, k], ref, rtol=1e-9, atol=1e-12)


def test_array_description_names_each_element_once(conformance_dir):
    desc = read_description(build(conformance_dir, cf.build_statespace))
    names = [v.name for v in desc.variables]
    assert len(names) == len(set(names))
    # row-major, 1-based: B is 2x3 with start "1 0 0.5 0 2 0", so B[1,3] = 0.5 and B[2,2] = 2
    by = desc.by_name()
    assert by["B[1,3]"].start == 0.5 and by["B[2,2]"].start == 2.0 and by["B[2,1]"].start == 0.0
    assert by["y[2]"].array_name == "y" and by["y[2]"].element == 1 and by["y[2]"].array_size == 2


# --- declared types --------------------------------------------------------------------------------
def _steps(lin):
    note = next(n for n in lin.metadata["notes"] if n.startswith("finite-difference steps"))
    states, inputs = re.match(r"finite-difference steps: states \[(.*)\], inputs \[(.*)\]", note).groups()
    return ([float(x) for x in states.split(",") if x.strip()], [float(x) for x in inputs.split(",") if x.strip()])


def test_declared_types_lend_units_and_nominals_fmi2(conformance_dir, capsys):
    fmu = build(conformance_dir, cf.build_drivetrain_fmi2)
    with load_fmu(fmu, isolated=False) as model:
        by = {v.name: v for v in model.variables()}
        assert by["inertia1.phi"].unit == "rad" and by["inertia1.J"].unit == "kg.m2"
        assert by["inertia1.phi"].nominal == cf.ANGLE_NOMINAL and by["inertia1.w"].nominal is None
        lin = model.linearise(method="finite-difference")
    assert_model(lin, cf.drivetrain_matrices(), rtol=1e-6, atol=1e-6)
    # step = eps^(1/3) max(|x|, nominal) at x = 0: the Angle type's nominal for the angles
    h = DEFAULT_REL_STEP
    states, inputs = _steps(lin)
    np.testing.assert_allclose(states, [h * cf.ANGLE_NOMINAL, h, h * cf.ANGLE_NOMINAL, h], rtol=1e-12)
    assert main(["info", str(fmu), "--trusted"]) == 0
    table = capsys.readouterr().out
    assert re.search(r"inertia1\.phi\s+Real \(Modelica\.SIunits\.Angle\)\s+rad\s", table)
    assert re.search(r"inertia1\.J\s+Real \(Modelica\.SIunits\.Inertia\)\s+kg\.m2\s", table)


def test_declared_types_lend_units_and_nominals_fmi3(conformance_dir):
    fmu = build(conformance_dir, cf.build_declared_types_fmi3)
    with load_fmu(fmu, isolated=False) as model:
        by = {v.name: v for v in model.variables()}
        assert (by["p"].unit, by["p"].nominal, by["F"].unit, by["F"].nominal) == ("m", 1e-3, "N", 100.0)
        assert by["a"].unit == "m/s2"   # its own unit, no declared type
        lin = model.linearise()
    assert_model(lin, cf.declared_types_matrices())
    h = DEFAULT_REL_STEP
    states, inputs = _steps(lin)
    np.testing.assert_allclose(states, [h * 1e-3, h], rtol=1e-12)
    np.testing.assert_allclose(inputs, [h * 100.0], rtol=1e-12)


def test_an_undefined_declared_type_is_a_description_problem():
    xml = _dahlquist_without_outputs().replace(b'name="x" valueReference="0"',
                                                b'name="x" valueReference="0" declaredType="Nowhere"')
    with pytest.raises(ValueError, match="declaredType 'Nowhere' is not defined"):
        parse_model_description(xml)


# --- clocks ------------------------------------------------------------------------------------------
def test_clocked_variables_are_refused_and_the_rest_linearises(conformance_dir):
    fmu = build(conformance_dir, cf.build_clocked)
    with load_fmu(fmu, isolated=False) as model:
        assert_model(model.linearise(), cf.clocked_matrices())
        with pytest.raises(CapabilityError, match="output 'sampled' .*FMI 3 clocks"):
            model.linearise(outputs=["sampled"])


# --- duplicate entries -------------------------------------------------------------------------------
def test_identical_duplicate_entries_are_accepted(conformance_dir, tmp_path):
    fmu = cf.with_duplicate_entry(build(conformance_dir, cf.build_gain), tmp_path / "dup.fmu", identical=True)
    check_archive(fmu)
    with load_fmu(fmu, isolated=False) as model:
        assert_model(model.linearise(), (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[cf.GAIN]]))


def test_different_duplicate_entries_are_refused_as_duplicates(conformance_dir, tmp_path):
    fmu = cf.with_duplicate_entry(build(conformance_dir, cf.build_gain), tmp_path / "dup.fmu", identical=False)
    with pytest.raises(FMUArchiveError) as info:
        check_archive(fmu)
    text = str(info.value)
    assert "duplicate entries that differ" in text and "'modelDescription.xml' appears twice" in text
    assert "outside the extraction folder" not in text


# --- models without states ---------------------------------------------------------------------------
@pytest.mark.parametrize("fmi3, dd", [(False, False), (True, True)], ids=["fmi2-fd", "fmi3-dd"])
def test_a_stateless_model_is_its_D_matrix(conformance_dir, fmi3, dd):
    with load_fmu(build(conformance_dir, cf.build_gain, fmi3=fmi3, dd=dd), isolated=False) as model:
        lin = model.linearise()
    assert lin.method == ("directional" if dd else "finite-difference")
    assert_model(lin, (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[cf.GAIN]]))
    assert "no continuous states: the model is its D matrix (a static gain)" in lin.metadata["notes"]
    frd = lin.to_frd(np.array([1.0, 10.0]))
    np.testing.assert_allclose(frd.response, np.full((1, 1, 2), cf.GAIN))


def test_nothing_to_linearise_is_refused_saying_why(conformance_dir):
    with load_fmu(build(conformance_dir, cf.build_empty), isolated=False) as model:
        with pytest.raises(CapabilityError, match="nothing to linearise: 0 continuous states, 0 inputs and 0 outputs"):
            model.linearise()
    with load_fmu(build(conformance_dir, cf.build_gain), isolated=False) as model:
        with pytest.raises(CapabilityError, match="0 continuous states, 1 inputs and 0 outputs"):
            model.linearise(outputs=[])


def _empty_directional_requests(context):
    """In the FMU's process: directional derivatives with no unknowns and with no knowns."""
    from casapeak.fmu.instance import MEInstance

    inst = MEInstance(context.description, context.unzip_dir, context.path)
    inst.start({})
    try:
        state = context.description.states[0]
        no_unknowns = inst.directional_derivative([], [state.state], [1.0])
        no_knowns = inst.directional_derivative([state.derivative], [], [])
        full = inst.directional_derivative([state.derivative], [state.state], [1.0])
    finally:
        inst.free()
    return no_unknowns, no_knowns, full


def test_empty_directional_derivative_requests_are_not_sent(conformance_dir):
    # the FMU answers an empty request with an error, as some exporters' FMUs do
    with load_fmu(build(conformance_dir, cf.build_dahlquist, fmi3=True, dd=True), isolated=False) as model:
        no_unknowns, no_knowns, full = model.run(_empty_directional_requests)
    assert no_unknowns.shape == (0,)
    np.testing.assert_array_equal(no_knowns, [0.0])
    np.testing.assert_allclose(full, [-cf.DAHLQUIST_K])   # d der(x) / dx = -k


# --- check against the description -------------------------------------------------------------------
def test_check_channels_lists_every_problem(conformance_dir):
    fmu = build(conformance_dir, cf.build_drivetrain_fmi2)
    assert check_channels(fmu, ["tau"], ["speed"], {"spring.c": 1e3}, {"inertia1.w": 1.0}, {"tau": 0.5}) == []
    bad_inputs = [f"torque{i}" for i in range(6)]
    bad_outputs = [f"w{i}" for i in range(6)]
    problems = check_channels(fmu, bad_inputs, bad_outputs, {"spring.k": 1.0, "damper.d": "x"},
                              {"inertia3.w": 0.0}, n_controller_axes=4)
    text = "\n".join(problems)
    for name in bad_inputs + bad_outputs:
        assert f"{name!r}" in text   # all twelve bad names, not only the first
    assert "plant.parameters['spring.k']: the FMU has no parameter named 'spring.k'" in text
    assert "parameter 'damper.d' is Real; got 'x'" in text
    assert "operating_point.states['inertia3.w']: the FMU has no state named 'inertia3.w'" in text
    assert "plant.inputs: 6 inputs given, but the fixed controllers have 4 axes" in text
    assert len(problems) == 12 + 2 + 1 + 2
    # a parameter or a state in the wrong role is named for what it is
    problems = check_channels(fmu, ["inertia1.J"], ["inertia1.w"], locations={"inputs": "[plant] inputs"})
    assert problems == ["[plant] inputs[0]: 'inertia1.J' is not an input of the FMU (it is a parameter variable); "
                        "inputs are: tau"]


def test_check_channels_sees_discrete_channels_and_a_missing_platform(conformance_dir, tmp_path):
    discrete = build(conformance_dir, cf.build_discrete)
    problems = check_channels(discrete, ["gear"], ["reset"])
    assert len(problems) == 2 and all("cannot be linearised" in p for p in problems)
    win = cf.build_drivetrain_fmi2(tmp_path, name="drivetrain_win", platform="win64")
    problems = check_channels(win, ["tau"], ["nope"])
    assert any("plant.fmu" in p and "no binary for this platform" in p and "win64" in p for p in problems)
    assert any("'nope'" in p for p in problems)   # names are still checked from the description


def test_config_check_uses_the_fmu_description(conformance_dir, tmp_path, capsys):
    fmu = build(conformance_dir, cf.build_drivetrain_fmi2)
    path = tmp_path / "study.toml"
    assert main(["init", str(path)]) == 0
    doc = tomllib.loads(path.read_text())
    doc["plant"].update(fmu=str(fmu), inputs=["tau", "torque", "F_y", "T_z", "F_z", "T_x"])
    path.write_text(tomli_w.dumps(doc))
    capsys.readouterr()
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    for name in ("torque", "F_y", "T_z", "F_z", "T_x", "'x'", "'theta_y'"):
        assert name in err
    assert "ConfigError" in err
    missing = tmp_path / "missing.toml"
    missing.write_text(f'[plant]\nfmu = "{tmp_path / "none.fmu"}"\n')
    with pytest.raises(ConfigError) as info:
        from casapeak.config import load_config

        load_config(missing)
    assert "relative to the config's folder" not in str(info.value)


# --- the drivetrain: frd, info, API ------------------------------------------------------------------
def test_drivetrain_frd_matches_its_closed_form(conformance_dir, tmp_path, capsys):
    fmu = build(conformance_dir, cf.build_drivetrain_fmi2, dd=True)
    out = tmp_path / "drivetrain.npz"
    assert main(["frd", str(fmu), "--out", str(out), "--n", "300", "--f-min-hz", "1", "--f-max-hz", "200",
                 "--input", "tau=0.5"]) == 0   # isolated, as a user runs it
    frd = FRD.load(out)
    assert frd.inputs == ("tau",) and frd.outputs == ("speed",)
    # the rigid-body double pole at 0 is defective: FRD.from_state_space's spot checks send it to
    # the solve path, which agrees with the closed form to rounding
    # `casapeak frd` adds the study's loop delay (ZOH + computation) unless --delay-s says otherwise
    delay = np.exp(-1j * frd.omega * LOOP_DELAY_S)
    np.testing.assert_allclose(frd.response[0, 0], cf.drivetrain_response(frd.omega) * delay, rtol=1e-10)
    # the torsional resonance sqrt(k (J1 + J2) / (J1 J2)) = 529 rad/s (84 Hz) is on the grid's peak
    peak = frd.omega[np.argmax(np.abs(frd.response[0, 0]) * frd.omega)]
    assert abs(peak / cf.drivetrain_resonance_rad_s() - 1) < 0.02
    assert "directional derivatives against finite differences" in capsys.readouterr().out
    with load_fmu(fmu) as model:
        lin = model.linearise(input_values={"tau": 0.5})
    assert lin.method == "directional" and lin.crosscheck["max_rel"] < 1e-6
    assert_model(lin, cf.drivetrain_matrices(), rtol=1e-12, atol=1e-12)
    assert lin.metadata["operating_point"]["inputs"] == {"tau": 0.5}


def test_info_verbose_is_one_finding_per_line(conformance_dir, capsys):
    assert main(["info", str(build(conformance_dir, cf.build_drivetrain_fmi2)), "--trusted", "-v"]) == 0
    out = capsys.readouterr().out
    assert "archive check:" in out and "binaries/linux64/drivetrain2.so" in out
    assert max(len(line) for line in out.splitlines()) < 200
    assert "ModelDescription(" not in out and "VariableInfo(" not in out


# --- the FMUs themselves meet the standard -----------------------------------------------------------
@pytest.mark.parametrize("builder, kwargs", [
    (cf.build_dahlquist, {}), (cf.build_dahlquist, {"fmi3": True, "dd": True}), (cf.build_feedthrough32, {}),
    (cf.build_discrete, {}), (cf.build_discrete, {"fmi3": True}), (cf.build_statespace, {}),
    (cf.build_drivetrain_fmi2, {}), (cf.build_declared_types_fmi3, {}), (cf.build_gain, {}),
    (cf.build_clocked, {}), (cf.build_empty, {}),
], ids=lambda x: getattr(x, "__name__", str(x)))
def test_conformance_fmus_pass_fmpys_schema_validation(conformance_dir, builder, kwargs):
    # an independent reader (fmpy's, against the FMI XML schemas) accepts each description
    from fmpy import read_model_description

    md = read_model_description(str(build(conformance_dir, builder, **kwargs)), validate=True)
    assert md.fmiVersion in ("2.0", "3.0")


def test_an_array_of_size_zero_has_no_elements_and_no_problems():
    # StateSpace with r = 0 outputs: y and its Output entry have no elements
    xml = b"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="s" instantiationToken="{t}">
  <ModelExchange modelIdentifier="s"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <UInt64 name="r" valueReference="1" causality="structuralParameter" variability="fixed" start="0"/>
    <Float64 name="y" valueReference="2" causality="output"><Dimension valueReference="1"/></Float64>
    <Float64 name="x" valueReference="3" initial="exact" start="1"/>
    <Float64 name="der(x)" valueReference="4" derivative="3"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
    <ContinuousStateDerivative valueReference="4" dependencies="3"/>
  </ModelStructure>
</fmiModelDescription>"""
    desc = parse_model_description(xml)
    assert desc.outputs == () and [s.state.name for s in desc.states] == ["x"]
    assert "y" not in desc.by_name()


def test_frd_with_no_inputs_named_reports_the_drivetrains_eigenvalues(conformance_dir, tmp_path, capsys):
    fmu = build(conformance_dir, cf.build_drivetrain_fmi2)
    out = tmp_path / "free.npz"
    assert main(["frd", str(fmu), "--trusted", "--inputs", "--outputs", "speed", "--out", str(out)]) == 0
    assert "no inputs" in capsys.readouterr().out
    saved = np.load(out)
    eig = saved["eigenvalues_real"] + 1j * saved["eigenvalues_imag"]
    # by hand from the torque balances: a rigid-body double zero and the torsional pair
    # -sigma +- j sqrt(w0^2 - sigma^2), sigma = (d / 2)(1/J1 + 1/J2), w0^2 = k (J1 + J2) / (J1 J2)
    p = cf.DRIVETRAIN
    sigma = 0.5 * p["d"] * (1 / p["J1"] + 1 / p["J2"])
    wd = np.sqrt(cf.drivetrain_resonance_rad_s() ** 2 - sigma ** 2)
    want = np.array([0.0, 0.0, -sigma + 1j * wd, -sigma - 1j * wd])
    order = np.lexsort((eig.imag, eig.real))
    np.testing.assert_allclose(eig[order], want[np.lexsort((want.imag, want.real))], atol=1e-4)
    assert saved["B"].shape == (4, 0) and saved["C"].shape == (1, 4)


def test_every_bad_channel_is_reported_at_once(conformance_dir):
    with load_fmu(build(conformance_dir, cf.build_discrete), isolated=False) as model:
        with pytest.raises(UnknownVariableError) as info:
            model.linearise(inputs=[f"u{i}" for i in range(6)] + ["gear"], outputs=[f"y{i}" for i in range(6)])
    text = str(info.value)
    assert "13 of the requested inputs and outputs cannot be used" in text
    for name in [f"u{i}" for i in range(6)] + [f"y{i}" for i in range(6)]:
        assert f"named {name!r}" in text
    assert "input 'gear' cannot be linearised" in text


def test_drivetrain_runs_from_init_to_the_report(conformance_dir, tmp_path, monkeypatch):
    # The 1x1 FMI 2.0 drivetrain (torque in, speed out, torsional resonance 84 Hz) from an empty
    # folder: `init --fmu` pairs tau -> speed, and the study runs to the report. Its angle is a mode
    # on the unit circle that the speed loop does not see (z = 1): the scan's stability check must
    # not call that unstable.
    from casapeak.design.export import recheck
    from casapeak.results import read_manifest

    fmu = build(conformance_dir, cf.build_drivetrain_fmi2)
    monkeypatch.chdir(tmp_path)
    assert main(["init", "my.toml", "--fmu", str(fmu)]) == 0
    text = (tmp_path / "my.toml").read_text()
    (tmp_path / "my.toml").write_text(text.replace("n = 1000", "n = 200"))
    code = main(["design", "my.toml", "--out", "R", "--no-progress"])
    run = tmp_path / "R"
    assert read_manifest(run)["status"] == "complete" and (run / "report.html").is_file()
    # the command's exit follows the verdict on the plant: 0 only when the filter lowers the error
    verdict = json.loads((run / "verdict.json").read_text())
    assert code == (0 if verdict["status"] == "improved" else 4), verdict
    assert verdict["status"] != "worse_on_plant" and verdict["reason"]
    scan = json.loads((run / "scan.json").read_text())
    assert scan["setpoint"]["axis"] == "speed"
    assert 0.0 in scan["metadata"]["stability"]["marginal_unseen_modes_hz"]
    assert recheck(run / "design_export")["speed"]["feasible"]
