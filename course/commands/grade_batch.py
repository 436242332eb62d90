"""``course grade-batch SUBMISSIONS --out CSV``: grade a folder of submissions (instructors)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course.commands.checks import output_file
from course.commands.options import Command, at_least, option, positive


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


def run(options: GradeBatchOptions) -> int:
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


COMMAND = Command(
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
    run=run,
    solutions=False,
)
