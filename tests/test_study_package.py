"""The study package's own pieces: the typed stage summaries read and write exactly the stage files,
the one recipe's peak band, and a study without a stage table says what it needs.

Known answers: the summaries' documents are the files of the shared reduced study
(``small_study`` in tests/conftest.py), written by the stages; the peak band is the study's
1-100 Hz on the paper's 1-500 Hz grid (section 4: the cogging line at 6.67 Hz on x).
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import casapeak
from analytic_design import analytic_loop
from casapeak.design.recipe import peak_search_band_hz, problem_from_scan
from casapeak.exceptions import ResultsError, SpecificationError
from casapeak.frd import FRD, paper_grid_rad_s
from casapeak.strict_json import NON_FINITE_KEY
from casapeak.study.summaries import (DesignSummary, EvaluationSummary, RobustDesignSummary, RobustFilterSummary,
                                      VerificationSummary, VerifiedAxis, design_summary_from_json)


def _doc(folder, stage: str) -> dict:
    return json.loads((folder / f"{stage}.json").read_text())


def test_design_and_verification_files_read_back_to_the_same_document(small_study):
    design = _doc(small_study, "design")
    typed = DesignSummary.from_json(design)
    assert design_summary_from_json(design) == typed and typed.to_json() == design
    assert typed.filters["x"][0]["freq_hz"] == pytest.approx(6.67, abs=0.05)    # the paper's line on x
    evaluation = _doc(small_study, "evaluation")
    assert EvaluationSummary.from_json(evaluation).to_json() == evaluation
    verification = _doc(small_study, "verification")
    read = VerificationSummary.from_json(verification)
    assert read.source == "fmu" and isinstance(read.axes["x"], VerifiedAxis)
    assert read.to_json() == verification                           # every key, the optional ones too
    assert read.axes["x"].p2p_with < read.axes["x"].p2p_without      # the filter lowers x (the verdict's case)


def test_the_writers_note_of_null_numbers_is_carried_under_its_key():
    doc = {"source": "robust design of R", "filters": {"x": [{"freq_hz": 6.67, "rho": 0.1, "eta": 1e-3}]},
           "robust_alpha": {"x": 3e6}, "plants": ["base", "heavy"], "wall_time_s": 0.01,
           NON_FINITE_KEY: {"count": 1, "paths": ["robust_alpha.y"]}}
    typed = design_summary_from_json(doc)
    assert isinstance(typed, RobustFilterSummary) and typed.to_json() == doc
    del doc[NON_FINITE_KEY], doc["wall_time_s"]
    assert RobustFilterSummary.from_json(doc).to_json() == doc       # absent stays absent


def test_a_document_of_another_form_is_refused_with_what_is_wrong(small_study):
    design = _doc(small_study, "design")
    robust = {k: design[k] for k in ("axes", "filters", "sigma", "r_m", "settings")}
    robust["robust"] = {"plants": ["base"], "alpha": {"x": 1.0}}
    assert isinstance(design_summary_from_json(robust), RobustDesignSummary)
    broken = copy.deepcopy(design)
    del broken["sigma"]
    broken["extra"] = 1
    with pytest.raises(ResultsError, match=r"missing \['sigma'\]; unknown \['extra'\]"):
        DesignSummary.from_json(broken)
    broken = copy.deepcopy(design)
    broken["filters"]["x"][0]["rho"] = "0.1"
    with pytest.raises(ResultsError, match=r"filters\['x'\]\[0\].*\['rho'\]"):
        DesignSummary.from_json(broken)
    verification = _doc(small_study, "verification")
    del verification["axes"]["x"]["explanation"]
    with pytest.raises(ResultsError, match=r"axes\['x'\].*missing \['explanation'\]"):
        VerificationSummary.from_json(verification)
    with pytest.raises(ResultsError, match="expected a JSON object"):
        VerificationSummary.from_json([])
    evaluation = _doc(small_study, "evaluation")
    del evaluation["steady_state"]["with"]
    with pytest.raises(ResultsError, match=r"'steady_state' row lacks \['with'\]"):
        EvaluationSummary.from_json(evaluation)


def test_the_recipe_searches_the_studys_band_by_default():
    # a line at 20/3 Hz (the paper's 6.67 Hz) and a larger one at 150 Hz: the study searches 1-100 Hz
    assert peak_search_band_hz(1, 500) == (1.0, 100.0)
    w = paper_grid_rad_s(300)
    p, c = analytic_loop(w)
    P = FRD.from_siso(w, p, input="F_x", output="x")
    C = FRD.from_siso(w, c, input="x", output="F_x")
    t = np.arange(int(3.5 * 2000)) / 2000.0
    e = 1e-8 * np.random.default_rng(2).standard_normal((1, t.size))
    e[0] += 1e-6 * np.sin(2 * np.pi * (20 / 3) * t) + 5e-6 * np.sin(2 * np.pi * 150.0 * t)
    default = problem_from_scan(P, C, t, e, (0.5, 3.5 - 1 / 2000))
    assert default.peak_frequency_hz["x"] == pytest.approx(20 / 3, abs=0.01)
    wide = problem_from_scan(P, C, t, e, (0.5, 3.5 - 1 / 2000), peak_band_hz=(1.0, 500.0))
    assert wide.peak_frequency_hz["x"] == pytest.approx(150.0, abs=0.05)


def test_a_study_without_a_stage_table_names_what_it_needs(small_study):
    from casapeak.config import load_config
    from casapeak.study.runner import STAGE_FUNCTIONS
    from casapeak.study.study import Study
    from casapeak.study.verdict import stage_verdict

    cfg = load_config(small_study / "config.toml")

    class Folder:       # the study reads its folder only through load_stage
        path = small_study

    study = Study(cfg, Folder(), progress=False, log=lambda _msg: None)
    with pytest.raises(SpecificationError, match="no stage functions.*STAGE_FUNCTIONS"):
        study.stage_function("plant")
    given = Study(cfg, Folder(), progress=False, log=lambda _msg: None, stage_functions=STAGE_FUNCTIONS,
                  overrides={"design": stage_verdict})
    assert given.stage_function("plant") is STAGE_FUNCTIONS["plant"] and given.stage_function("design") is stage_verdict


def test_importing_the_study_leaves_the_heavy_modules_to_the_background_thread():
    # the runner imports casadi, cvxpy, scipy.signal and matplotlib in a background thread while the
    # FMU stages run (casapeak.study.runner.SIGNAL_MODULES ...): importing it must not import them first
    root = str(Path(casapeak.__file__).resolve().parents[1])
    code = ("import sys, casapeak.pipeline, casapeak.study.runner; "
            "print(sorted(m for m in ('casadi', 'cvxpy', 'matplotlib', 'scipy.signal') if m in sys.modules))")
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env, cwd=root)
    assert out.stdout.strip() == "[]"
