"""No NaN or Infinity in any JSON casapeak writes; an internal error is exit 1 with 'please report'."""

import json
import math

import numpy as np
import pytest

from casapeak import exceptions as ex
from casapeak.strict_json import NON_FINITE_KEY, dumps
from casapeak.cli import main
from casapeak.config import default_config, dumps as config_dumps


def _strict(text: str):
    def refuse(token):
        raise AssertionError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_numbers_become_null_with_a_note():
    doc = {"a": float("nan"), "b": [1.0, np.inf, {"c": -np.inf}], "d": np.array([0.5, np.nan]), "e": np.float64(2.0)}
    out = _strict(dumps(doc))
    assert out["a"] is None and out["b"][1] is None and out["b"][2]["c"] is None and out["d"] == [0.5, None]
    assert out["e"] == 2.0
    note = out[NON_FINITE_KEY]
    assert note["count"] == 4 and note["locations"] == ["a", "b[1]", "b[2].c", "d[1]"]


def test_finite_documents_are_unchanged():
    doc = {"x": [1.0, 2, True, None, "s"], "y": {"z": 1e-300}}
    assert _strict(dumps(doc)) == doc


def test_stage_summaries_are_strict_json(tmp_path):
    from casapeak.results import RunFolder

    cfg = default_config()
    cfg["output"]["folder"] = str(tmp_path / "run")
    run = RunFolder(cfg["output"]["folder"], cfg)
    run.save_stage("plant", {"coupling_db": [[math.nan, 1.0]], "ok": 1.0})
    out = _strict((tmp_path / "run" / "plant.json").read_text())
    assert out["coupling_db"] == [[None, 1.0]] and out[NON_FINITE_KEY]["count"] == 1


@pytest.mark.parametrize("error", [ex.DataError("near_optimal_band as a range must be 0 < rho_lo <= rho_hi; "
                                                "got (nan, nan)"),
                                   ex.DimensionError("shapes"), ex.GridError("grid")])
def test_internal_data_error_in_design_is_exit_1_please_report(tmp_path, capsys, monkeypatch, error):
    import casapeak.pipeline

    path = tmp_path / "study.toml"
    path.write_text(config_dumps(default_config()))

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(casapeak.pipeline, "run_study", broken)
    assert main(["design", str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "please report" in err


def test_configuration_error_stays_exit_2(tmp_path, capsys):
    path = tmp_path / "study.toml"
    path.write_text(config_dumps(default_config()).replace("gain_margin_db = 4.0", "gain_margin_db = -4.0"))
    assert main(["design", str(path)]) == 2
    assert "please report" not in capsys.readouterr().err
