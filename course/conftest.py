"""Makes ``pytest course/`` the autograder; the hooks live in course/grader.py."""

from __future__ import annotations

import os
import sys

import pytest

from course import grader, impl


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("course autograder")
    if impl.has_reference():  # a student release has no reference, and no such option
        group.addoption(
            "--solutions",
            action="store_true",
            help="grade the reference solutions/ instead of course/ (same as "
            "COURSE_IMPL=solutions)",
        )
    group.addoption("--gradescope", metavar="PATH", help="also write Gradescope's results.json")
    group.addoption(
        "--test-timeout",
        type=float,
        default=float(os.environ.get("COURSE_TEST_TIMEOUT", grader.DEFAULT_TIMEOUT_S)),
        help="seconds one test may run before it fails (default: %(default)s)",
    )


def pytest_configure(config: pytest.Config) -> None:
    if impl.has_reference() and config.getoption("--solutions"):
        impl.use_solutions()
    if impl.implementation() == "solutions" and not impl.has_reference():
        raise pytest.UsageError(
            f"{impl.ENV_VAR}=solutions: there is no reference here; unset it to grade your "
            "code in course/"
        )
    # The NeRF tests' tensors are tiny: one thread is faster than several fighting over
    # busy cores (and graders often run side by side). OMP_NUM_THREADS set by the user wins.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    config.pluginmanager.register(grader.AutograderPlugin(config), "course-autograder")
