"""The paper's regime (studies/paper_regime.toml): a narrow, interior filter with (22) binding beside the line.

The design rows come from ``python -m studies.paper_reproduction --both --out R --save-rows
tests/data/paper_regime_x`` (the full study on the shipped stage FMU, 2026-12-23): there IPOPT gave
rho = 0.006747 at f0 = 6.665 Hz, alpha 375591, the CCCP 375499, the global check 375590, with (22)
binding at 6.627, 6.710 and 98.24 Hz. The paper (section 4) has rho = 0.0065; the range asked of
the calibration is [0.002, 0.02]. Re-solving the rows takes milliseconds, so this test sees both a
change of the design maths and a study file that moved away from the rows it was measured with.
"""

from pathlib import Path

import numpy as np
import pytest

from casapeak.config import load_config
from casapeak.design.crosscheck import regime
from casapeak.design.export import axis_problem_from_export, load_design
from casapeak.report.run_files import design_facts
from studies import paper_reproduction

ROWS = Path(__file__).parent / "data" / "paper_regime_x"
#: The range of rho the calibration must reach (the paper's 0.0065 lies inside).
RHO_RANGE = (0.002, 0.02)


@pytest.fixture(scope="module")
def rows():
    doc, _ = load_design(ROWS)
    return axis_problem_from_export(ROWS), doc


def test_the_rows_belong_to_the_study_file(rows):
    # a changed scan, grid, disturbance or mapping in studies/paper_regime.toml changes the regime:
    # then the rows must be measured again (the command in the module docstring)
    _, doc = rows
    assert paper_reproduction.regime_keys(load_config(paper_reproduction.REGIME_CONFIG)) == doc["regime_keys"]


def test_the_optimum_of_the_rows_is_a_narrow_interior_filter(rows):
    ap, doc = rows
    q0 = np.asarray(doc["axes"][0]["chosen"]["q"], dtype=float)
    # alpha*(rho) in closed form at the design's eta and w0, 1e-4 .. 1: its maximum lies in the range,
    # well above both ends (interior, not a flat plateau reaching a bound)
    rho = np.logspace(-4, 0, 241)
    Q = np.repeat(q0[None, :], rho.size, axis=0)
    Q[:, 0] = rho
    alpha = ap.batch_alpha_star(Q)
    k = int(np.argmax(alpha))
    assert RHO_RANGE[0] <= rho[k] <= RHO_RANGE[1], rho[k]
    assert rho[k] == pytest.approx(0.006747, rel=0.1)    # the study run's rho (a grid step here is 3.9 %)
    assert alpha[k] > 1.5 * alpha[0] and alpha[k] > 1.05 * alpha[-1]
    # the solvers' answer as measured (the study run): alpha 375591 at rho 0.006747
    assert alpha[k] == pytest.approx(375591, rel=0.01)


def test_22_binds_beside_the_line_and_near_crossover(rows):
    ap, doc = rows
    chosen = doc["axes"][0]["chosen"]
    reg = regime(ap, np.asarray(chosen["q"]), chosen["alpha"])
    f0 = chosen["params"][0]["freq_hz"]
    assert reg["binding"] == "(22)" and reg["rho_interior"]
    rows_hz = np.asarray(reg["sensitivity_rows_hz"])
    below, above = rows_hz[rows_hz < f0], rows_hz[(rows_hz > f0) & (rows_hz < 2 * f0)]
    # one grid spacing (0.042 Hz at 6.67 Hz on the 1000-point grid) from the line on each side
    assert below.size and above.size and f0 - below.max() < 0.05 and above.min() - f0 < 0.05
    assert np.any(np.abs(rows_hz - 98.24) < 0.01)          # the floor line at output:x
    assert "binds beside the line" in reg["text"]
    facts = design_facts({"regime": reg})
    assert facts["regime"]["rows_hz"] == pytest.approx(list(rows_hz))


def test_the_side_by_side_table_has_a_column_per_regime_and_the_papers():
    row = {"alpha": 375590.72, "rho": 0.006747, "eta": 5e-10, "f0_hz": 6.665, "binding": "(22)",
           "binding_rows_hz": [6.627, 6.71, 98.24], "pm_without_deg": 48.08, "pm_with_deg": 47.98,
           "alpha_ipopt": 375590.72, "alpha_cccp": 375499.04, "alpha_global": 375590.01, "fmu_percent": -13.37}
    md = paper_reproduction.side_by_side_markdown({"paper_regime": row})
    head = next(line for line in md.splitlines() if line.startswith("| |"))
    assert head == "| | paper_regime | paper (section 4) |"
    lines = {line.split(" | ")[0]: line for line in md.splitlines() if line.startswith("| ")}
    assert "| 375590.72 | 941113 |" in lines["| alpha"]                 # alpha to 8 digits, the paper's 941113
    assert "| 0.006747 | 0.0065 |" in lines["| rho"]
    assert "48.08 / 47.98" in lines["| PM without / with filter, deg"]
    assert "[6.627, 6.71, 98.24]" in lines["| rows of (22) within 0.1 %, Hz"]
