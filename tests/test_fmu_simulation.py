"""The sample loop's FMU instance (casapeak.fmu.simulation): one description reader, one
linearisation, Model Exchange and Co-Simulation, against the hand-derived two-mass model."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from casapeak.config import REPO_ROOT
from casapeak.exceptions import ExperimentError
from casapeak.fmu.description import parse_model_description
from casapeak.fmu.simulation import SimulationPlant
from fmus import twomass

TWOMASS = REPO_ROOT / "fmus" / "twomass_fmi2.fmu"
TWOMASS_CS = REPO_ROOT / "fmus" / "twomass_fmi2_cs.fmu"


def test_model_exchange_instance_linearises_to_the_hand_derived_matrices():
    lm = twomass.linear_model()      # fmus/twomass.py: the model written out by hand
    plant = SimulationPlant(TWOMASS, kind="ModelExchange")
    try:
        assert plant.nx == 4 and not plant.time_dependent
        ins = [plant.variable(n, "input") for n in lm["inputs"]]
        outs = [plant.variable(n, "output") for n in lm["outputs"]]
        A, B, C, D = plant.linearise(ins, outs, np.zeros(len(ins)))
    finally:
        plant.close()
    order = [list(plant.state_names).index(s) for s in lm["states"]]
    np.testing.assert_allclose(A[np.ix_(order, order)], lm["A"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(B[order], lm["B"], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(C[:, order], lm["C"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(D, lm["D"], rtol=1e-6, atol=1e-9)


def test_co_simulation_instance_steps_and_has_nothing_to_linearise():
    plant = SimulationPlant(TWOMASS_CS, parameters={"m2": 4.0})
    try:
        assert plant.kind == "CoSimulation" and plant.nx == 0 and plant.parameters == {"m2": 4.0}
        y = plant.get_reals([plant.variable("x_load", "output")])
        assert y.tolist() == [0.0]
        with pytest.raises(ExperimentError, match="no equations to linearise"):
            plant.linearise([], [], [])
    finally:
        plant.close()


@pytest.mark.parametrize("edit, events, completed", [
    (lambda x: x, 0, False),
    (lambda x: x.replace('numberOfEventIndicators="0"', 'numberOfEventIndicators="2"'), 2, False),
    (lambda x: x.replace('completedIntegratorStepNotNeeded="true"', ""), 0, True),
])
def test_description_flags_read_as_fmpy_reads_them(tmp_path, edit, events, completed):
    # fmpy's own reader of the same XML is the independent reference
    from fmpy import read_model_description

    with zipfile.ZipFile(TWOMASS) as z:
        xml = z.read("modelDescription.xml").decode()
    assert 'numberOfEventIndicators="0"' in xml and 'completedIntegratorStepNotNeeded="true"' in xml
    xml = edit(xml)
    d = parse_model_description(xml.encode())
    path = tmp_path / "modelDescription.xml"
    path.write_text(xml)
    theirs = read_model_description(str(path), validate=False)
    assert d.event_indicators == theirs.numberOfEventIndicators == events
    assert d.needs_completed_integrator_step == bool(theirs.modelExchange.needsCompletedIntegratorStep) == completed
