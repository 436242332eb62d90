"""``course sfm DATA_DIR --out OUT [--from-images] [thresholds]``: reconstruct a dataset.

The work and its checks are ``course.engine.sfm_command``'s; the thresholds and the
matching are :class:`~course.engine.sfm_options.SfMOptions`, a group of options here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course.commands.checks import writable_folder
from course.engine.sfm_options import SfMOptions
from course.options import Command, option


@dataclass(frozen=True)
class SfMCommandOptions:
    data_dir: Path = option(help="the dataset folder", positional=True, metavar="DATA_DIR")
    out: Path = option(
        help="output folder (created; not DATA_DIR: the dataset's files are never changed)"
    )
    from_images: bool = option(
        False, "match SIFT features on the images first (into OUT/matching/), ignoring the "
        "folder's matching files",
    )  # fmt: skip
    seed: int = option(0, "seed of every random choice")
    settings: SfMOptions = option(
        default_factory=SfMOptions,
        group="thresholds and matching (defaults: see course/engine/sfm_command.py)",
    )


def run(options: SfMCommandOptions) -> int:
    """``course sfm``: ``reconstruct_dataset``, then print what it found and wrote."""
    from course.engine.sfm_command import reconstruct_dataset, summary_lines

    writable_folder(options.out)
    report = reconstruct_dataset(
        options.data_dir, options.out, from_images=options.from_images, seed=options.seed,
        options=options.settings,
    )  # fmt: skip
    for line in summary_lines(report, options.out):
        print(line)
    return 0


COMMAND = Command(
    name="sfm",
    help="reconstruct a course-format dataset: COLMAP text model, .ply and report.json",
    description=(
        "Run the incremental SfM pipeline (course/sfm/pipeline.py) on DATA_DIR, a folder "
        "with calibration.txt and matching1.txt ... (or, with --from-images, the images "
        "1.png/1.jpg ...), and write OUT/sparse/{cameras,images,points3D}.txt (COLMAP's "
        "text model), OUT/points.ply and OUT/report.json (the reprojection error after "
        "every stage and, when DATA_DIR has ground_truth.json, the accuracy)."
    ),
    options=SfMCommandOptions,
    run=run,
)
