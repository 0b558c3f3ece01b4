"""A re-run with the same configuration and seed gives the same numbers (results keep their provenance, CONTRIBUTING.md, conventions)."""

import json

import numpy as np

from casapeak.config import SHIPPED_STAGE_FMU, default_config
from casapeak.pipeline import run_study


def config(folder):
    cfg = default_config()
    cfg["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    cfg["grid"]["n"] = 120
    cfg["scan"]["constant_velocity_s"] = 0.45
    cfg["identification"]["enabled"] = False
    cfg["output"]["folder"] = str(folder)
    cfg["output"]["progress"] = False
    return cfg


def test_same_config_and_seed_give_identical_results(tmp_path):
    stages = ("plant", "controllers", "scan", "identification", "spectrum", "design")
    runs = [run_study(config(tmp_path / name), report=False, stages=stages, log=lambda s: None)
            for name in ("a", "b")]
    for stage in ("scan", "spectrum"):
        with np.load(tmp_path / "a" / f"{stage}.npz") as za, np.load(tmp_path / "b" / f"{stage}.npz") as zb:
            assert za.files == zb.files
            for key in za.files:
                np.testing.assert_array_equal(za[key], zb[key], err_msg=f"{stage}.{key}")
    da, db = (r.summaries["design"]["axes"]["x"] for r in runs)
    for solver in ("nlp", "cccp"):
        assert da[solver]["alpha"] == db[solver]["alpha"]
        assert da[solver]["params"] == db[solver]["params"]
    # another seed gives another noise record, so the numbers are not the same by construction
    other = config(tmp_path / "c")
    other["scan"]["seed"] = 7
    run_study(other, report=False, stages=("plant", "controllers", "scan"), log=lambda s: None)
    with np.load(tmp_path / "a" / "scan.npz") as za, np.load(tmp_path / "c" / "scan.npz") as zc:
        assert not np.array_equal(za["error"], zc["error"])
    assert json.loads((tmp_path / "a" / "manifest.json").read_text())["config_sha256"] != \
        json.loads((tmp_path / "c" / "manifest.json").read_text())["config_sha256"]
