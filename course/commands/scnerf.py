"""``course scnerf train``: the self-calibrating trainer's command line.

Before any work, on top of the options' own checks and those of ``course nerf train``
(``course.commands.nerf.check_dataset``, on the training images too, which are scored
as well): a ``ground_truth.json`` must read and have a true pose for every image of the
dataset, which is otherwise found missing only after training.
"""

from __future__ import annotations

from pathlib import Path

from course.commands.checks import image_size_for_ssim
from course.commands.nerf import check_dataset
from course.engine.nerf_options import CHECKPOINT
from course.engine.scnerf_options import SCTrainOptions
from course.options import Command


def check_ground_truth(data: Path, found: dict) -> None:
    """Refuse a ``ground_truth.json`` without a true pose for every image of ``found``
    (``check_blender``'s findings, by split)."""
    from course.evaluation.calibration import (
        GROUND_TRUTH,
        frame_key,
        load_calibration_ground_truth,
    )

    truth = load_calibration_ground_truth(data)  # None without one; a bad one names itself
    if truth is None:
        return
    for split, files in found.items():
        missing = [p for p in files.file_paths if frame_key(p) not in truth.c2w]
        if missing:
            raise ValueError(
                f"{data / GROUND_TRUTH}: no true pose for {len(missing)} of the "
                f"{len(files.file_paths)} {split} images (e.g. {missing[0]}): it is stale or "
                "of another dataset; regenerate or remove it"
            )


def train(options: SCTrainOptions) -> int:
    """``course scnerf train``."""
    from course.engine import scnerf_train
    from course.engine.loop import TrainingError

    found = check_dataset(options.data, options.out, 1)
    training = found["train"]
    image_size_for_ssim((training.width, training.height), f"{options.data}'s training images")
    check_ground_truth(options.data, found)
    try:
        metrics = scnerf_train.train(options)
    except TrainingError as error:
        raise ValueError(str(error)) from None
    nan = float("nan")
    line = (
        f"trained {metrics['iterations']} steps in {metrics['seconds']:.0f} s: test PSNR "
        f"{metrics.get('test_psnr', nan):.2f} dB, SSIM {metrics.get('test_ssim', nan):.3f}"
    )
    if "camera" in metrics:
        c = metrics["camera"]
        line += (
            f"; pixel rays {c['pixel_ray_error_px']:.2f} px, focal "
            f"{100 * c['focal_error_x']:+.2f}% (x) {100 * c['focal_error_y']:+.2f}% (y), "
            "principal point "
            f"{c['principal_point_error_px']:.2f} px, rotations {c['rotation_deg_median']:.2f} deg"
        )
    print(line)
    out = options.out
    print(f"wrote {out}/camera.json, {out}/metrics.json, {out}/test/ and {out}/{CHECKPOINT}")
    return 0


COMMAND = Command(
    name="scnerf",
    help="train a self-calibrating NeRF: the scene and the camera together",
    description="Train the self-calibrating NeRF of modules 12 and 13 (course/scnerf/).",
    subcommands=(
        Command(
            name="train",
            help="learn the camera with the scene; writes camera.json and metrics.json",
            description=(
                "Train a NeRF whose rays come from course/scnerf/camera.py's "
                "SelfCalibratingCamera on the self-calibration dataset DIR "
                "(transforms_{train,test}.json hold the initial camera, ground_truth.json, "
                "when present, the truth), with the projected ray distance on SIFT "
                "correspondences and the curriculum of course/scnerf/curriculum.py. Writes "
                "OUT/camera.json (the learned fl_x, fl_y, cx, cy, k1, k2 and poses), "
                "OUT/metrics.json (PSNR and SSIM of the held-out views after aligning the "
                "poses, the camera's errors when the truth is known), OUT/test/ and "
                "OUT/checkpoint.pt."
            ),
            options=SCTrainOptions,
            run=train,
        ),
    ),
)
