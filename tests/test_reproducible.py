"""A re-run with the same configuration and seed gives the same numbers (results keep their provenance, CONTRIBUTING.md, conventions)."""

import json

import numpy as np

from casapeak.pipeline import run_study


def test_same_config_and_seed_give_identical_results(small_study, small_study_config, tmp_path):
    # the session's small study (tests/conftest.py) run again, in this process, from the same config
    stages = ("plant", "controllers", "scan", "identification", "spectrum", "design")
    again = run_study(small_study_config(tmp_path / "b"), report=False, stages=stages, log=lambda s: None)
    for stage in ("scan", "spectrum"):
        with np.load(small_study / f"{stage}.npz") as za, np.load(tmp_path / "b" / f"{stage}.npz") as zb:
            assert za.files == zb.files
            for key in za.files:
                np.testing.assert_array_equal(za[key], zb[key], err_msg=f"{stage}.{key}")
    da = json.loads((small_study / "design.json").read_text())["axes"]["x"]
    db = again.summaries["design"]["axes"]["x"]
    for solver in ("nlp", "cccp"):
        assert da[solver]["alpha"] == db[solver]["alpha"]
        assert da[solver]["params"] == db[solver]["params"]
    # another seed gives another noise record, so the numbers are not the same by construction
    other = small_study_config(tmp_path / "c")
    other["scan"]["seed"] = 7
    run_study(other, report=False, stages=("plant", "controllers", "scan"), log=lambda s: None)
    with np.load(small_study / "scan.npz") as za, np.load(tmp_path / "c" / "scan.npz") as zc:
        assert not np.array_equal(za["error"], zc["error"])
