"""Shared fixtures: the default materials and one study run per test session."""
from __future__ import annotations

import os

import pytest

# rerun 0.41 only honours CI (not RERUN_ANALYTICS) to keep usage analytics off.
os.environ.setdefault("CI", "true")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def materials():
    from modarm.config.materials import default_materials
    return default_materials()


@pytest.fixture(scope="session")
def study_result(materials):
    from modarm.study import StudyConfig, run_study
    return run_study(StudyConfig(materials))
