"""Fixtures for the project's own tests (not the autograder)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from .helpers import ROOT

# `course figures` trains a NeRF for minutes (modules 10 and 11); the project's tests that
# run it end to end check what it writes, so they train the tiny preset for seconds. Tests
# of the budget itself set these variables themselves.
os.environ.setdefault("COURSE_NERF_PRESET", "tiny")
os.environ.setdefault("COURSE_NERF_MINUTES", "0.05")
# The same for the self-calibrating NeRF of modules 12 and 13 (two runs).
os.environ.setdefault("COURSE_SCNERF_PRESET", "tiny")
os.environ.setdefault("COURSE_SCNERF_MINUTES", "0.05")


@pytest.fixture
def project_copy(tmp_path: Path) -> Path:
    """A copy of the course tree in which a test may break the student's files."""
    copy = tmp_path / "project"
    ignore = shutil.ignore_patterns("__pycache__", "*.png", ".ipynb_checkpoints")
    for name in ("course", "solutions", "data_synthetic"):
        shutil.copytree(ROOT / name, copy / name, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    return copy
