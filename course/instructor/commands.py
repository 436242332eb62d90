"""The instructor's commands: ``course release``, ``course gradescope``, ``course grade-batch``.

Their options (one dataclass each, ``course.options``) and glue. They live in the
instructor's package, which is never released: ``course/cli.py`` offers them only where
this package and the reference are present.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course.commands.checks import output_file
from course.options import Command, at_least, option, positive

# --- ``course release --out OUT [--force]``: the repository a student receives (instructors).


@dataclass(frozen=True)
class ReleaseOptions:
    out: Path = option(help="the folder to write")
    force: bool = option(False, "empty a non-empty OUT first")


def run_release(options: ReleaseOptions) -> int:
    from course.instructor.release import ReleaseError, write_release

    try:
        out = write_release(options.out, force=options.force)
    except ReleaseError as error:
        raise ValueError(str(error)) from None
    print(f"wrote the student release to {out}/")
    return 0


RELEASE = Command(
    name="release",
    help="write the repository a student receives (no solutions)",
    description=(
        "Write into OUT the repository a student receives: course/ with the stubs, the "
        "provided code and the autograder's tests (without the instructor-only "
        "modules), the notebooks with their outputs cleared, data_synthetic/, and a "
        "pyproject.toml, Makefile, .gitignore and README.md for students. No "
        "solutions/, tests/ or bench/, and no solution text. OUT must be empty or new "
        "(--force empties it first); the stubs must be current."
    ),
    options=ReleaseOptions,
    run=run_release,
    solutions=False,
)


# --- ``course gradescope [--out ZIP]``: Gradescope's autograder zip (instructors).


def _nonzero(seed: int) -> str | None:
    return None if seed != 0 else "must be non-zero (0 means the visible cases)"


@dataclass(frozen=True)
class GradescopeOptions:
    out: Path = option(Path("autograder.zip"), "the zip (default: %(default)s)")
    case_seed: int | None = option(None, "the hidden cases' seed (default: drawn)", check=_nonzero)
    force: bool = option(False, "overwrite OUT if it exists")


def run_gradescope(options: GradescopeOptions) -> int:
    from course.instructor.gradescope import GradescopeError, build_autograder

    output_file(options.out, options.force)
    try:
        seed = build_autograder(options.out, case_seed=options.case_seed)
    except GradescopeError as error:
        raise ValueError(str(error)) from None
    print(f"wrote {options.out} (hidden cases: COURSE_CASE_SEED={seed}, in its run_autograder)")
    return 0


GRADESCOPE = Command(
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
    run=run_gradescope,
    solutions=False,
)


# --- ``course grade-batch SUBMISSIONS --out CSV``: grade a folder of submissions (instructors).


@dataclass(frozen=True)
class GradeBatchOptions:
    submissions: Path = option(help="the folder", positional=True, metavar="SUBMISSIONS")
    out: Path = option(help="the CSV file to write")
    jobs: int | None = option(
        None, "submissions graded at once (default: CPUs, <= 8)", check=at_least(1)
    )
    timeout: float = option(
        600.0, "seconds one submission may take (default: %(default)s)", check=positive
    )
    case_seed: int | None = option(
        None, "COURSE_CASE_SEED for hidden cases (default: the environment's, else the "
        "visible cases)",
    )  # fmt: skip
    force: bool = option(False, "overwrite OUT if it exists")


def run_grade_batch(options: GradeBatchOptions) -> int:
    from course.instructor.grade_batch import BatchError, grade_batch

    if not options.submissions.is_dir():
        raise ValueError(f"{options.submissions}/ is not a folder")
    output_file(options.out, options.force)
    try:
        grade_batch(
            options.submissions, options.out, options.jobs, options.timeout,
            case_seed=options.case_seed,
        )  # fmt: skip
    except BatchError as error:
        raise ValueError(str(error)) from None
    return 0


GRADE_BATCH = Command(
    name="grade-batch",
    help="grade a folder of submissions, each in isolation, into a CSV",
    description=(
        "Grade every entry of SUBMISSIONS (a folder or a .zip per student, named after "
        "the student), each in a fresh copy of the source tree with only its exercise "
        "files put in and the reference standing in for a broken earlier file, JOBS at "
        "a time, and write one row per submission to OUT: name, the points of every "
        "module, total, possible, status (graded, or error: reason) and seconds."
    ),
    options=GradeBatchOptions,
    run=run_grade_batch,
    solutions=False,
)


COMMANDS = (RELEASE, GRADESCOPE, GRADE_BATCH)
