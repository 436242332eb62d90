"""The options of ``course scnerf train``, written once (``course.options``).

They live apart from ``course.engine.scnerf_train`` so that the command line is built
without importing torch; ``course.engine.scnerf_train`` re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from course.engine.nerf_options import (
    data_option,
    iterations_option,
    max_minutes_option,
    out_option,
    preset_option,
    resume_option,
    seed_option,
)
from course.options import check_options, option

STAGE_CHOICES = ("camera", "distortion", "prd")
DEFAULT_SCHEDULE = (0.1, 0.15, 0.2)


def _parse_stages(text: str) -> tuple[str, ...]:
    return tuple(s for s in text.split(",") if s and s != "none")


def _check_stages(stages) -> str | None:
    unknown = sorted(set(stages) - set(STAGE_CHOICES))
    if unknown:
        return f"has unknown stage(s) {unknown}; choose from {', '.join(STAGE_CHOICES)} or none"
    return None


def _parse_schedule(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(s) for s in text.split(","))
    except ValueError:
        raise ValueError(f"needs three fractions, got {text!r}") from None


def _check_schedule(schedule) -> str | None:
    if len(schedule) != 3 or not all(0 <= s < 1 for s in schedule):
        shown = ",".join(f"{s:g}" for s in schedule)
        return f"needs three fractions in [0, 1), got {shown}"
    return None


@dataclass
class SCTrainOptions:
    """``course scnerf train``'s options (the fields with help), and the library's."""

    data: Path = data_option()
    out: Path = out_option()
    init: str = option(
        "given", "start from the dataset's camera (given, the default) or from the paper's "
        "self-calibration start (focal = image width, centred principal point, no "
        "distortion, identity poses: for forward-facing captures)", choices=("given", "self"),
    )  # fmt: skip
    stages: tuple[str, ...] = option(
        STAGE_CHOICES, "the curriculum's stages after NeRF alone, comma separated, from "
        "camera (intrinsics and extrinsics), distortion (radial and ray offsets) and prd "
        "(the projected ray distance); 'none' freezes the camera (default: all three)",
        parse=_parse_stages, check=_check_stages,
    )  # fmt: skip
    schedule: tuple[float, float, float] = option(
        DEFAULT_SCHEDULE, "when camera, distortion and prd start, as fractions of the "
        "budget (default 0.1,0.15,0.2)", parse=_parse_schedule, check=_check_schedule,
    )  # fmt: skip
    # fy / fx held at the start's value (``--fix-aspect-ratio``): both focal lengths take
    # their mean relative change after every camera step, as OpenCV's
    # CALIB_FIX_ASPECT_RATIO. For a start whose aspect ratio is known (a calibrated K, a
    # COLMAP camera): cameras at one height, looking level, barely fix fy, as a vertical
    # stretch of the scene about their plane looks like a change of fy (the chain's
    # building_nerf: fy -2.2% free, fx = fy -0.3% held, in 3 minutes). Off by default, as
    # in the paper, which learns fx and fy apart.
    fix_aspect_ratio: bool = option(
        False, "keep fy / fx at the start's value (for a start whose pixel aspect is known, "
        "such as a calibrated K or an SfM result: cameras at one height barely constrain "
        "fy on their own); default: fx and fy learned apart, as in the paper",
    )  # fmt: skip
    preset: str = preset_option("the NeRF preset")
    max_minutes: float | None = max_minutes_option()
    iterations: int | None = iterations_option()
    resume: bool = resume_option()
    seed: int = seed_option()
    device: str | None = None
    progress: bool = True
    evaluate: bool = True
    eval_views: int | None = None
    curve_every_s: float = 15.0
    checkpoint_every_s: float = 60.0
    # The distance (pixels) against the MSE: only the camera feels it, and at 0.05 the
    # photometric pull of a young NeRF won (scnerf_object, 2 minutes: pixel rays 0.46 px,
    # focal +1.4%, principal point 1.3 px at 0.05; 0.28 px, +0.9%, 0.9 px at 0.5; 5 as 0.5).
    prd_weight: float = 0.5
    prd_threshold_px: float | None = None  # default: 3% of the image diagonal
    # Once the distance is on, the intrinsics and the distortion learn from it alone, not
    # from the photometric loss (off: both, as in the paper). The photometric loss of a
    # NeRF still blurry drove fy 2.2% off on building_nerf in 3 minutes, where the
    # distance alone keeps it within 0.3%. On, at the same budgets: the chain's rays 0.85
    # against 1.17 px, the unseen 96 x 72 lens fx +1.02% against +1.30%, scnerf_forward's
    # focal +4.9% against +6.9% but 21.66 against 22.23 dB held out; hence off for now.
    lens_from_prd: bool = False
    grid_size: int = 10
    matching: dict = field(default_factory=dict)  # correspondence options
    overrides: dict = field(default_factory=dict)  # NeRF preset fields to change

    def __post_init__(self) -> None:
        check_options(self)
