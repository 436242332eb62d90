"""The options of ``course nerf train`` and ``course nerf render``, and the ones the
self-calibrating trainer shares, each written once (``course.options``).

They live apart from ``course.engine.nerf_train`` so that the command line is built
without importing torch; ``course.engine.nerf_train`` re-exports :class:`TrainOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from course.engine.nerf_config import PRESETS
from course.options import at_least, check_options, option, positive

PRESET_CHOICES = tuple(PRESETS)
CHECKPOINT = "checkpoint.pt"  # what both trainers write in OUT


# The options both trainers have (course nerf train, course scnerf train).


def data_option():
    return option(help="the dataset", metavar="DIR")


def out_option():
    return option(help="output folder (created)")


def preset_option(help: str):
    return option("cpu", help, choices=PRESET_CHOICES)


def max_minutes_option():
    return option(None, "training time budget in minutes", check=positive)


def iterations_option():
    return option(None, "steps, instead of the preset's", check=at_least(1))


def resume_option():
    return option(False, "continue from OUT/checkpoint.pt if it exists")


def seed_option():
    return option(0, "seed of every random choice")


@dataclass
class TrainOptions:
    """``course nerf train``'s options (the fields with help), and the library's."""

    data: Path = data_option()
    out: Path = out_option()
    preset: str = preset_option(
        "network and sampling size: tiny (tests), cpu (a laptop, the default), paper "
        "(the original configuration, for a GPU)"
    )
    max_minutes: float | None = max_minutes_option()
    iterations: int | None = iterations_option()
    resume: bool = resume_option()
    seed: int = seed_option()
    device: str | None = None
    downscale: int = option(1, "shrink the images by this factor first", check=at_least(1))
    progress: bool = True
    evaluate: bool = True  # render the test views, the orbit, metrics.json at the end
    eval_views: int | None = None  # score this many evenly spaced test views (None: all)
    orbit: bool = True
    curve_every_s: float = 15.0  # PSNR-against-time points, on a fixed set of test rays
    checkpoint_every_s: float = 60.0
    overrides: dict = field(default_factory=dict)  # Preset fields to change (benchmarks)
    network: type | None = None  # a class to use instead of NeRF (benchmarks)

    def __post_init__(self) -> None:
        check_options(self)


@dataclass
class RenderOptions:
    """``course nerf render``'s options."""

    checkpoint: Path = option(help="OUT/checkpoint.pt")
    out: Path = out_option()
    orbit: bool = option(False, "also write an orbit GIF")
    data: Path | None = option(None, "the dataset (default: the one trained on)")

    def __post_init__(self) -> None:
        check_options(self)
