"""Shared test set-up: FMUs built once per test session, one small study run on the shipped stage FMU and one
on a stranger's 2x2 plant, each also with its report written once for the tests that only read it."""

from __future__ import annotations

import shutil

import pytest

from casapeak import pipeline
from casapeak.config import SHIPPED_STAGE_FMU, default_config


@pytest.fixture(scope="session")
def conformance_dir(tmp_path_factory):
    """Session folder of the conformance FMUs (tests/conformance_fmus.py), each built once."""
    return tmp_path_factory.mktemp("conformance_fmus")


def _small_study_config(folder) -> dict:
    cfg = default_config()
    cfg["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    cfg["grid"]["n"] = 200
    cfg["scan"]["constant_velocity_s"] = 0.6
    cfg["identification"]["enabled"] = False
    cfg["output"]["folder"] = str(folder)
    cfg["output"]["progress"] = False
    return cfg


@pytest.fixture(scope="session")
def small_study_config():
    """``config(folder) -> dict``: the configuration :func:`small_study` ran, writing into ``folder``."""
    return _small_study_config


@pytest.fixture(scope="session")
def small_study(tmp_path_factory):
    """A complete results folder of a reduced study (200 grid points, 0.6 s at constant velocity, no
    identification), without a report (:func:`small_report` has it)."""
    folder = tmp_path_factory.mktemp("small_study") / "run"
    pipeline.run_study(_small_study_config(folder), report=False, log=lambda _msg: None)
    return folder


@pytest.fixture(scope="session")
def stranger_study(tmp_path_factory):
    """A complete results folder, without a report, of a plant that is not the shipped stage: the 2x2
    mass chain of tests/plant_factory.py (its own names, outputs in mm) set up by ``casapeak init
    --fmu`` and designed at a reduced size (200 grid points, 0.6 s at constant velocity: two periods of
    its 5 Hz line after the settling)."""
    from casapeak.cli import main
    from tests.plant_factory import PLANT_2X2, build_mass_chain

    folder = tmp_path_factory.mktemp("stranger_study")
    fmu = build_mass_chain(folder, "chain2", PLANT_2X2)
    cfg = folder / "my.toml"
    assert main(["init", str(cfg), "--fmu", str(fmu), *sum((["--pair", p] for p in PLANT_2X2.pairs()), [])]) == 0
    cfg.write_text(cfg.read_text().replace("n = 1000", "n = 200").replace("constant_velocity_s = 1.5",
                                                                           "constant_velocity_s = 0.6"))
    assert main(["design", str(cfg), "--out", str(folder / "run"), "--no-progress", "--no-report"]) == 0
    return folder / "run"


def _reported_copy(folder, tmp_path_factory, name):
    """A copy of the results folder ``folder`` with its HTML report (figures drawn once per session)."""
    from casapeak.report.study_report import study_report

    copy = tmp_path_factory.mktemp(name) / "run"
    shutil.copytree(folder, copy)
    study_report(copy)
    return copy


@pytest.fixture(scope="session")
def small_report(small_study, tmp_path_factory):
    """:func:`small_study` with its report (``report.html``, ``figures/``), for tests that only read it: a test
    that changes the folder copies it first."""
    return _reported_copy(small_study, tmp_path_factory, "small_report")


@pytest.fixture(scope="session")
def stranger_report(stranger_study, tmp_path_factory):
    """:func:`stranger_study` with its report, for tests that only read it (copy it to change it)."""
    return _reported_copy(stranger_study, tmp_path_factory, "stranger_report")
