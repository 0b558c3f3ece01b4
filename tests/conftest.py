"""Shared test set-up: FMUs built once per test session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def conformance_dir(tmp_path_factory):
    """Session folder of the conformance FMUs (tests/conformance_fmus.py), each built once."""
    return tmp_path_factory.mktemp("conformance_fmus")
