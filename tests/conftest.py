"""Fixtures for the project's own tests (not the autograder)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .helpers import ROOT

# `course figures` trains a NeRF for thousands of steps (modules 10 and 11); the project's
# tests that run it end to end check what it writes, so they train the tiny preset for a
# few steps. Tests of the budget itself set these variables themselves.
os.environ.setdefault("COURSE_NERF_PRESET", "tiny")
os.environ.setdefault("COURSE_NERF_STEPS", "20")
# The same for the self-calibrating NeRF of modules 12 and 13 (two runs, the same steps).
os.environ.setdefault("COURSE_SCNERF_PRESET", "tiny")
os.environ.setdefault("COURSE_SCNERF_STEPS", "15")


@pytest.fixture
def project_copy(tmp_path: Path) -> Path:
    """A copy of the course tree in which a test may break the student's files."""
    copy = tmp_path / "project"
    ignore = shutil.ignore_patterns("__pycache__", "*.png", ".ipynb_checkpoints")
    for name in ("course", "solutions", "data_synthetic"):
        shutil.copytree(ROOT / name, copy / name, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    return copy


@pytest.fixture(scope="session")
def regenerated_data(tmp_path_factory) -> Path:
    """``course data --out DIR`` run once, as a user runs it: the folder holding the five
    regenerated datasets (``building``, ``nerf_scene``, ``scnerf_forward``, ``scnerf_object``,
    ``building_nerf``). Read-only for the tests that compare them with the bundled copies.

    Under pytest-xdist the workers share it: the first to ask runs the command, under a
    file lock in the session's common temporary folder, and the others wait for it."""
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # a worker's base is a folder of the session's
        shared = shared.parent
    out, done_mark = shared / "course_data", shared / "course_data.done"
    with FileLock(str(shared / "course_data.lock")):
        if not done_mark.is_file():
            shutil.rmtree(out, ignore_errors=True)
            env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
            done = subprocess.run(
                [sys.executable, "-m", "course", "data", "--out", str(out)],
                cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
            )  # fmt: skip
            assert done.returncode == 0, done.stderr[-3000:]
            done_mark.touch()
    return out


def pytest_terminal_summary(terminalreporter) -> None:
    """The mutation score table of ``test_mutants.py``, whichever process ran it."""
    for outcome in ("passed", "failed"):
        for report in terminalreporter.stats.get(outcome, []):
            for name, value in getattr(report, "user_properties", []):
                if name == "mutation score":
                    terminalreporter.write_sep("-", "mutation score per module (mutants that "
                                               "lose points, named correctly)")  # fmt: skip
                    terminalreporter.write_line(value)


# The longest test files, slowest first (durations measured with ``--durations``). Under
# pytest-xdist (``make test``) each file runs whole in one worker, in collection order:
# starting the long ones first leaves the short ones to fill both workers at the end,
# where a long file started last would run alone on one core.
LONGEST_FIRST = (
    "test_mutants.py",
    "test_notebooks.py",
    "test_cli.py",
    "test_autograder.py",
    "test_release.py",
    "test_gradescope.py",
    "test_scnerf_train.py",
    "test_scnerf_figures.py",
    "test_nerf_figures.py",
)


def pytest_collection_modifyitems(items) -> None:
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole
