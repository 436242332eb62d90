"""``course nerf train`` and ``course nerf render``: the NeRF trainer's command line.

Before any work, on top of the options' own checks: the dataset is read as far as its
files' headers (``course.data.blender.check_blender``: transforms, rigid poses, the
images' kinds and sizes), its test images are large enough for the SSIM they are scored
with at ``--downscale``, ``--out`` is neither the dataset's folder nor inside it nor
above it, and it can be written. A bad input is a one-line error, and nothing is written.
"""

from __future__ import annotations

from pathlib import Path

from course import impl
from course.commands.checks import image_size_for_ssim, outside_data, writable_folder
from course.engine.nerf_options import CHECKPOINT, RenderOptions, TrainOptions
from course.options import Command


def check_dataset(data: Path, out: Path, downscale: int, splits=("train", "test")) -> dict:
    """The checks of a trainer's input that need the files (see the module's docstring);
    returns ``check_blender``'s findings for each split."""
    from course.data.blender import check_blender

    if not data.is_dir():
        raise ValueError(f"{data}: dataset folder does not exist")
    outside_data(data, out)
    found = {split: check_blender(data, split, downscale) for split in splits}
    test = found["test"]
    image_size_for_ssim((test.width, test.height), f"{data}'s test images", downscale)
    writable_folder(out)
    return found


def train(options: TrainOptions) -> int:
    """``course nerf train``."""
    from course.engine import nerf_train
    from course.engine.loop import TrainingError

    check_dataset(options.data, options.out, options.downscale)
    try:
        metrics = nerf_train.train(options)
    except TrainingError as error:
        raise ValueError(str(error)) from None
    print(
        f"trained {metrics['iterations']} steps in {metrics['seconds']:.0f} s "
        f"({metrics['iterations_per_second']:.2f} it/s): test PSNR "
        f"{metrics['test_psnr']:.2f} dB, SSIM {metrics['test_ssim']:.3f}"
    )
    out = options.out
    print(f"wrote {out}/{CHECKPOINT}, {out}/test/, {out}/orbit.gif and {out}/metrics.json")
    return 0


def render(options: RenderOptions) -> int:
    """``course nerf render``."""
    from course.engine import nerf_train
    from course.engine.loop import TrainingError

    try:
        state = nerf_train.load_checkpoint(options.checkpoint, "cpu")
        data = options.data if options.data is not None else Path(state["data"])
        downscale = int(state.get("downscale", 1))
        if not data.is_dir():
            raise ValueError(
                f"{data}: dataset folder does not exist"
                + ("" if options.data is not None else f" (the one {options.checkpoint} names: "
                   "give --data)")
            )  # fmt: skip
        check_dataset(data, options.out, downscale, splits=("test",))
        from course.engine.render import render

        metrics = render(options.checkpoint, options.out, data=options.data, orbit=options.orbit)
    except TrainingError as error:
        raise ValueError(str(error)) from None
    print(f"test PSNR {metrics['test_psnr']:.2f} dB, SSIM {metrics['test_ssim']:.3f}")
    out = options.out
    print(f"wrote {out}/test/" + (f" and {out}/orbit.gif" if options.orbit else ""))
    return 0


REFERENCE = impl.has_reference()
COMMAND = Command(
    name="nerf",
    help="train a NeRF on a Blender-format scene, or render a trained one",
    description="Train the NeRF of modules 9 to 11 (course/nerf/) or render a trained one.",
    subcommands=(
        Command(
            name="train",
            help="train on a Blender-format dataset: checkpoint, test renders, orbit, metrics.json",
            description=(
                "Train a NeRF (course/nerf/model.py and the functions it calls"
                + (", or with --solutions the reference" if REFERENCE else "")
                + ") on the Blender-format dataset DIR (transforms_{train,test}.json and its "
                "images, e.g. data_synthetic/nerf_scene or an original nerf_synthetic scene), "
                "and write OUT/checkpoint.pt, OUT/test/ (each test view beside the truth, with "
                "depth), OUT/orbit.gif and OUT/metrics.json (test_psnr, test_ssim, iterations, "
                "seconds, the PSNR-against-time curve). With --max-minutes the budget is the "
                "training time (the learning rate decays over it); else the preset's steps."
            ),
            options=TrainOptions,
            run=train,
        ),
        Command(
            name="render",
            help="render the test views (and an orbit GIF) of a trained NeRF",
            description=(
                "Render the test views of the dataset a checkpoint was trained on (or --data) "
                "into OUT: OUT/test/ (prediction beside the truth, with depth) and "
                "OUT/metrics.json (test PSNR and SSIM); with --orbit also OUT/orbit.gif."
            ),
            options=RenderOptions,
            run=render,
        ),
    ),
)
