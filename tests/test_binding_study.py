"""studies/binding.py at a reduced size: each of (20), (21), (22) binds in its case."""

import json
from pathlib import Path

import pytest

from studies import binding


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    cases = [c for c in binding.binding_cases()
             if c.name in ("paper settings", "margins 7 dB / 35 deg", "strong coupling")]
    out = tmp_path_factory.mktemp("binding")
    return out, binding.run(out, reduced=True, cases=cases, figures=True, log=lambda s: None)


def test_each_condition_binds_in_its_case(reduced):
    # the full study (python -m studies.binding): paper settings (22) at 13.3 Hz, rho = 1;
    # 7 dB / 35 deg (20) at 101.7 Hz, rho 0.0169; strong coupling (21) at 22.4 Hz, rho 0.21
    _, res = reduced
    rows = {r["case"]: r for r in res["rows"]}
    assert rows["paper settings"]["binding"] == "(22)" and not rows["paper settings"]["rho_interior"]
    assert rows["margins 7 dB / 35 deg"]["binding"] == "(20)" and rows["margins 7 dB / 35 deg"]["rho_interior"]
    assert rows["margins 7 dB / 35 deg"]["circle_margin"] == pytest.approx(0.0, abs=1e-3)
    assert rows["strong coupling"]["binding"] == "(21)" and rows["strong coupling"]["rho_interior"]
    assert rows["strong coupling"]["gershgorin_margin"] == pytest.approx(0.0, abs=1e-3)
    for r in rows.values():
        lo, hi = r["rho_range_99"]
        assert lo <= r["rho"] <= hi


def test_binding_outputs(reduced):
    out, res = reduced
    doc = json.loads(res["files"]["json"].read_text(), parse_constant=lambda t: pytest.fail(f"token {t}"))
    assert [r["case"] for r in doc["rows"]] == [r["case"] for r in res["rows"]]
    assert "| strong coupling | (21) |" in res["files"]["markdown"].read_text()
    for r in res["rows"]:
        assert set(r["figures"]) == {"profile", "nyquist"}
        for p in r["figures"].values():
            assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
