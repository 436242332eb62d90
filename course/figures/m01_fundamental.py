"""Figures of module 1: epipolar lines of the 8-point estimate on the bundled building."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from course.data.sfm_truth import pair_outliers
from course.provided.geometry import fundamental_from_poses
from course.provided.plotting import draw_epipolar_lines
from data_synthetic.scenes import sampson_error_px

from .. import impl
from . import Section, Table

TITLE = "Module 1: fundamental matrix"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

PAIR = (1, 2)


def render(context) -> Section:
    fm = impl.load("sfm.fundamental")
    i, j = PAIR
    x1, x2, _ = context.dataset.pair(i, j)
    outlier = pair_outliers(context.dataset, context.truth, i, j)
    t = context.truth
    a, b = i - 1, j - 1
    F_true = fundamental_from_poses(t["K"], t["C"][a], t["R"][a], t["K"], t["C"][b], t["R"][b])

    inl = ~outlier
    estimates = {
        "all matches (outliers included)": fm.estimate_fundamental_matrix(x1, x2),
        "true inliers only": fm.estimate_fundamental_matrix(x1[inl], x2[inl]),
        "ground truth F": F_true,
    }
    rows = []
    for name, F in estimates.items():
        d = sampson_error_px(F, x1[inl], x2[inl])
        rows.append([name, float(np.median(d)), float(np.mean(d)), float(np.percentile(d, 95))])
    table = Table(
        ["F from", "median (px)", "mean (px)", "95th percentile (px)"],
        rows,
        f"Sampson distance of the {inl.sum()} true inlier matches of images {i} and {j} "
        f"(noise {context.truth['noise_px']} px per coordinate)",
    )

    F = estimates["true inliers only"]
    rng = np.random.default_rng(0)
    chosen = rng.choice(np.flatnonzero(inl), 12, replace=False)
    figure, axes = plt.subplots(1, 2, figsize=(13, 4.9))
    # The lines in image 1 of points of image 2 are F^T x2: epipolar_lines with F^T.
    draw_epipolar_lines(
        axes[0],
        context.dataset.load_image(i),
        fm.epipolar_lines(F.T, x2[chosen]),
        x1[chosen],
        f"image {i}: lines F^T x2",
    )
    draw_epipolar_lines(
        axes[1],
        context.dataset.load_image(j),
        fm.epipolar_lines(F, x1[chosen]),
        x2[chosen],
        f"image {j}: lines F x1",
    )
    figure.tight_layout()
    name = context.save(figure, "01_epipolar_lines.png")
    return Section(
        TITLE,
        [
            "The normalised 8-point algorithm on the matches of the first image pair. "
            "With outliers among the matches the least-squares F is useless; on the true "
            "inliers it comes close to the ground truth, whose Sampson distances are the "
            "noise floor.",
        ],
        [table],
        [(name, f"Epipolar lines of 12 true matches, F fitted to the true inliers of {i}-{j}")],
    )
