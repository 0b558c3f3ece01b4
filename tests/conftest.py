"""Shared test set-up: FMUs built once per test session, and one small study run on the shipped stage FMU."""

from __future__ import annotations

import pytest

from casapeak import pipeline
from casapeak.config import SHIPPED_STAGE_FMU, default_config


@pytest.fixture(scope="session")
def conformance_dir(tmp_path_factory):
    """Session folder of the conformance FMUs (tests/conformance_fmus.py), each built once."""
    return tmp_path_factory.mktemp("conformance_fmus")


@pytest.fixture(scope="session")
def small_study(tmp_path_factory):
    """A complete results folder of a reduced study (200 grid points, 0.6 s at constant velocity, no
    identification), without a report: the report tests write their own."""
    folder = tmp_path_factory.mktemp("small_study") / "run"
    cfg = default_config()
    cfg["plant"]["fmu"] = str(SHIPPED_STAGE_FMU)
    cfg["grid"]["n"] = 200
    cfg["scan"]["constant_velocity_s"] = 0.6
    cfg["identification"]["enabled"] = False
    cfg["output"]["folder"] = str(folder)
    cfg["output"]["progress"] = False
    pipeline.run_study(cfg, report=False, log=lambda _msg: None)
    return folder
