"""``course release --out OUT [--force]``: the repository a student receives (instructors)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course.commands.options import Command, option


@dataclass(frozen=True)
class ReleaseOptions:
    out: Path = option(help="the folder to write")
    force: bool = option(False, "empty a non-empty OUT first")


def run(options: ReleaseOptions) -> int:
    from course.instructor.release import ReleaseError, write_release

    try:
        out = write_release(options.out, force=options.force)
    except ReleaseError as error:
        raise ValueError(str(error)) from None
    print(f"wrote the student release to {out}/")
    return 0


COMMAND = Command(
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
    run=run,
    solutions=False,
)
