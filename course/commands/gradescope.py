"""``course gradescope [--out ZIP]``: Gradescope's autograder zip (instructors)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course.commands.checks import output_file
from course.commands.options import Command, option


def _nonzero(seed: int) -> str | None:
    return None if seed != 0 else "must be non-zero (0 means the visible cases)"


@dataclass(frozen=True)
class GradescopeOptions:
    out: Path = option(Path("autograder.zip"), "the zip (default: %(default)s)")
    case_seed: int | None = option(None, "the hidden cases' seed (default: drawn)", check=_nonzero)
    force: bool = option(False, "overwrite OUT if it exists")


def run(options: GradescopeOptions) -> int:
    from course.instructor.gradescope import GradescopeError, build_autograder

    output_file(options.out, options.force)
    try:
        seed = build_autograder(options.out, case_seed=options.case_seed)
    except GradescopeError as error:
        raise ValueError(str(error)) from None
    print(f"wrote {options.out} (hidden cases: COURSE_CASE_SEED={seed}, in its run_autograder)")
    return 0


COMMAND = Command(
    name="gradescope",
    help="build Gradescope's autograder zip (hidden cases, the reference standing in)",
    description=(
        "Build Gradescope's autograder zip: setup.sh (python, a venv, torch, the "
        "package), run_autograder (grades only the exercise files found in the "
        "submission, in a fresh copy of the source tree, and writes results.json), the "
        "grader and its tests, and solutions/ (the reference that stands in for a "
        "broken or missing earlier file). The hidden cases' COURSE_CASE_SEED is drawn "
        "now unless --case-seed is given; the reference is graded with it first and "
        "must score 100%."
    ),
    options=GradescopeOptions,
    run=run,
    solutions=False,
)
