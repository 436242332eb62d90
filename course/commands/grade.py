"""``course grade [--gradescope PATH] [pytest's options]``: the autograder, pytest on course/."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from course import impl
from course.options import Command, option


@dataclass(frozen=True)
class GradeOptions:
    gradescope: Path | None = option(
        None, "also write the results in Gradescope's results.json format to PATH",
        metavar="PATH",
    )  # fmt: skip
    pytest_options: tuple[str, ...] = field(default=())  # what the command line passes on


def run(options: GradeOptions) -> int:
    """pytest on course/, with the grader's options and what ``course grade`` passes on."""
    command = [sys.executable, "-m", "pytest", str(impl.ROOT / "course")]
    if impl.implementation() == "solutions":
        command.append("--solutions")
    if options.gradescope:
        command += ["--gradescope", str(options.gradescope.resolve())]
    return subprocess.call(command + list(options.pytest_options), cwd=impl.ROOT)


COMMAND = Command(
    name="grade",
    help="run the autograder (pytest course/) and print the score table",
    description=(
        "Run the autograder, pytest on course/ (the student's code"
        + (", or with --solutions the reference" if impl.has_reference() else "")
        + "), and print the score of every module in a table at the end; "
        "with --gradescope PATH, also write Gradescope's results.json. Other options are "
        "passed on to pytest, e.g. 'course grade -k ransac' or 'course grade -x'. The "
        "exit status is pytest's."
    ),
    options=GradeOptions,
    run=run,
    unknown="pytest_options",
)
