"""The settings of ``course sfm`` (thresholds and matching), kept apart from
``course.engine.sfm_command`` so that the command line is built without importing it
(OpenCV, the pipeline). ``course.engine.sfm_command`` re-exports :class:`SfMOptions`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from course.options import check_options, option, positive

# course.data.features.CONTRAST_THRESHOLD (COLMAP's); that module loads OpenCV, and a
# test checks that the two agree.
CONTRAST_THRESHOLD = 0.02


def _ratio(value) -> str | None:
    return None if 0 < value <= 1 else f"must be in (0, 1], got {value:g}"


def _contrast(value) -> str | None:
    return None if math.isfinite(value) and 0 < value < 1 else f"must be in (0, 1), got {value:g}"


def _count(value) -> str | None:
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
    return None if ok else f"must be an integer >= 0, got {value!r}"


@dataclass(frozen=True)
class SfMOptions:
    """The settings of ``course sfm`` (its command-line options), with their defaults.

    Attributes:
        ransac_threshold_px: RANSAC's Sampson threshold for F; None: 1.96 times the
            matches' noise, measured on the data (``course.engine.match_noise``).
        reprojection_threshold_px: PnP RANSAC's threshold and the largest reprojection
            error an observation keeps; None: 4 times the measured noise.
        min_angle_deg: points whose widest triangulation angle is smaller are dropped.
        ratio, max_features, contrast_threshold: the matching of ``--from-images``
            (``course.data.features``): Lowe's ratio, the most keypoints an image
            keeps (0: all), SIFT's contrast threshold.
    """

    ransac_threshold_px: float | None = option(
        None, "RANSAC's Sampson threshold for F (default: 1.96 times the matches' noise, "
        "measured on the data)", check=positive, flag="--ransac-threshold", metavar="PX",
    )  # fmt: skip
    reprojection_threshold_px: float | None = option(
        None, "PnP's threshold and the largest reprojection error kept (default: 4 times the "
        "measured noise)", check=positive, flag="--reprojection-threshold", metavar="PX",
    )  # fmt: skip
    min_angle_deg: float = option(
        1.5, "drop points whose widest triangulation angle is smaller (default: 1.5)",
        check=positive, flag="--min-angle", metavar="DEG",
    )  # fmt: skip
    ratio: float = option(0.8, "--from-images: Lowe's ratio test (default: 0.8)", check=_ratio)
    max_features: int = option(
        0, "--from-images: keypoints kept per image, 0 for all (default)", check=_count,
        metavar="N",
    )  # fmt: skip
    contrast_threshold: float = option(
        CONTRAST_THRESHOLD, "--from-images: SIFT's contrast threshold (default: 0.02, COLMAP's)",
        check=_contrast, metavar="C",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_options(self)
