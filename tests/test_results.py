"""Run folders: atomic stages, integrity, resume, refusal to overwrite another configuration."""

import json

import numpy as np
import pytest

from casapeak.config import default_config
from casapeak.exceptions import ResultsError
from casapeak.results import RunFolder, read_manifest


def test_stage_round_trip_and_completion(tmp_path):
    run = RunFolder(tmp_path / "run", default_config())
    assert run.status == "running" and not run.has_stage("frd")
    run.save_stage("frd", {"alpha": 1.5}, {"omega": np.arange(3.0)})
    summary, arrays = run.load_stage("frd")
    assert summary == {"alpha": 1.5} and np.array_equal(arrays["omega"], [0, 1, 2])
    run.mark_complete()
    assert read_manifest(tmp_path / "run")["status"] == "complete"


def test_resume_keeps_completed_stages_and_detects_damage(tmp_path):
    config = default_config()
    run = RunFolder(tmp_path, config)
    run.save_stage("scan", {"p2p": 1.0}, {"e": np.ones(4)})
    run.save_stage("design", {"alpha": 2.0})
    again = RunFolder(tmp_path, config)
    assert again.has_stage("scan") and again.has_stage("design")
    (tmp_path / "design.json").write_text("{}")  # damaged after the fact: no longer trusted
    assert not RunFolder(tmp_path, config).has_stage("design")


def test_another_configuration_is_refused_unless_overwrite(tmp_path):
    RunFolder(tmp_path, default_config()).save_stage("scan", {"x": 1})
    other = default_config()
    other["design"]["gain_margin_db"] = 6.0
    with pytest.raises(ResultsError, match="different configuration"):
        RunFolder(tmp_path, other)
    assert not RunFolder(tmp_path, other, overwrite=True).has_stage("scan")


def test_folder_that_is_a_file_is_a_results_error(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ResultsError, match="cannot create results folder"):
        RunFolder(tmp_path / "afile" / "run", default_config())


def test_failed_run_records_the_error(tmp_path):
    run = RunFolder(tmp_path, default_config())
    run.mark_failed(KeyboardInterrupt())
    assert json.loads((tmp_path / "manifest.json").read_text())["status"] == "interrupted"
