"""``course data [--out OUT]``: regenerate the bundled synthetic datasets."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from course import impl
from course.commands.checks import writable_folder
from course.options import Command, option


@dataclass(frozen=True)
class DataOptions:
    out: Path = option(
        Path("data_synthetic"), "folder to write them into (default: data_synthetic/)"
    )


def run(options: DataOptions) -> int:
    from data_synthetic import write_bundled

    writable_folder(options.out)
    for folder in write_bundled(options.out):
        print(f"wrote {folder}/")
    return 0


COMMAND = Command(
    name="data",
    help="regenerate the bundled synthetic datasets",
    description=(
        "Regenerate the bundled synthetic datasets from their generators in "
        "data_synthetic/: OUT/building/ with its images 1.png ... 5.png, calibration.txt, "
        "matching1.txt ... matching4.txt and ground_truth.json, and OUT/nerf_scene/ (the "
        "Blender-format NeRF scene: transforms_{train,val,test}.json, RGBA images, the "
        "test views' true depth), OUT/scnerf_forward/ and OUT/scnerf_object/ (the "
        "self-calibration scenes, rendered through a distorted camera, with "
        "ground_truth.json) and OUT/building_nerf/ (the building in 30 lightly distorted "
        "views). The data are the same "
        "whichever implementation is chosen (no exercise code runs)"
        + (": there is no --solutions" if impl.has_reference() else "")
        + ". The generators' seeds are fixed."
    ),
    options=DataOptions,
    run=run,
    solutions=False,  # no exercise code runs
)
