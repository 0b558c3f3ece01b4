"""Study 1 (paper reproduction) at reduced size: the whole chain on the shipped stage FMU."""

import math

import pytest

from studies import paper_reproduction


@pytest.mark.slow
def test_paper_reproduction_reduced(tmp_path):
    out = paper_reproduction.run(tmp_path / "paper", reduced=True, log=lambda s: None)
    solvers = out["solvers"]
    assert set(solvers) == {"nlp", "cccp"}
    for s in solvers.values():
        assert s["success"] and s["alpha_certified"] > 0
        # the filter sits at the cogging line v / pitch = 0.2 / 0.030 = 6.67 Hz (paper section 4)
        assert s["freq_hz"] == pytest.approx(0.2 / 0.030, rel=0.01)
        assert 1e-6 <= s["rho"] <= 1.0 and 0.0 <= s["eta"] <= 1e-9
    # both solvers agree within the bisection tolerance, or the disagreement is explained
    ag = out["agreement"]
    assert ag["within_tolerance"] or ag["explanation"]
    # Table 1: the x error shrinks by both evaluations; the other axes barely move
    x = out["table1"]["x"]
    assert x["change_eq30_percent"] < -20 and x["change_time_domain_percent"] < -20
    for axis in ("y", "z", "theta_x"):
        assert abs(out["table1"][axis]["change_eq30_percent"]) < 10
    assert all(math.isfinite(r["without"]) for r in out["table1"].values())
    assert out["table1"]["x"]["paper"]["before"] == pytest.approx(4.65e-6)
    report = (tmp_path / "paper" / "report.html").read_text()
    assert "Table 1" in report or "Peak-to-peak" in report
    assert len(list((tmp_path / "paper" / "figures").glob("*.png"))) >= 8
