"""``course figures [--out OUT]``: every module's figures and the report."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course import impl
from course.commands.checks import writable_folder
from course.options import Command, option


@dataclass(frozen=True)
class FiguresOptions:
    out: Path = option(Path("figures"), "output folder, created if needed (default: figures/)")


def run(options: FiguresOptions) -> int:
    from course.figures import render_all

    writable_folder(options.out)
    rendering = render_all(options.out)
    count = len(rendering.figures)
    print(
        f"wrote {rendering.report} and {count} figure{'' if count == 1 else 's'} in {options.out}/"
    )
    note = rendering.note()
    if note:
        print(f"{note}: see {rendering.report}")
    return 0


COMMAND = Command(
    name="figures",
    help="render every figure and figures/REPORT.md on the bundled data",
    description=(
        "Render the figures of every module (1 to 13) on the bundled synthetic data "
        "with the student's code in course/"
        + (" (or, with --solutions, the reference in solutions/)" if impl.has_reference() else "")
        + ", and write them as OUT/NN_*.png with OUT/REPORT.md (the tables, "
        "with links to the figures) and OUT/index.html (the same, figures shown). With "
        "the student's code, a module that is not implemented yet (or that fails) gets a "
        "one-line section in the report saying why, and the other modules still render; "
        "the command then ends with a note that counts them. Modules 10 and 11 train a "
        "NeRF on the bundled scene once (minutes, the cpu preset) into OUT/nerf/ and "
        "reuse it while the code, data and budget are unchanged."
    ),
    options=FiguresOptions,
    run=run,
)
