"""Figures of module 2: RANSAC's inliers and outliers on every pair of the building."""

from __future__ import annotations

import inspect
import time

import matplotlib.pyplot as plt
import numpy as np
from tqdm.auto import tqdm

from course.data.sfm_truth import pair_outliers
from course.provided.plotting import draw_matches
from data_synthetic.scenes import sampson_error_px

from .. import impl
from . import Section, Table

TITLE = "Module 2: RANSAC"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("ransac",)

PAIR = (1, 2)


def render(context) -> Section:
    ransac = impl.load("sfm.ransac")
    rows, results = [], {}
    for i, j in tqdm(context.dataset.pairs(), desc="RANSAC on image pairs", leave=False):
        x1, x2, _ = context.dataset.pair(i, j)
        if len(x1) < 8:
            continue
        outlier = pair_outliers(context.dataset, context.truth, i, j)
        start = time.perf_counter()
        F, inliers = ransac.get_inliers_ransac(x1, x2, rng=0)
        seconds = time.perf_counter() - start
        results[(i, j)] = (F, inliers)
        d = sampson_error_px(F, x1[~outlier], x2[~outlier])
        rows.append(
            [
                f"{i}-{j}",
                len(x1),
                int(outlier.sum()),
                int(inliers.sum()),
                f"{np.mean(inliers[~outlier]):.1%}",
                f"{np.mean(inliers[outlier]):.1%}" if outlier.any() else "-",
                float(np.mean(d)),
                f"{1000 * seconds:.0f}",
            ]
        )
    context.results["ransac"] = results
    table = Table(
        [
            "pair",
            "matches",
            "true outliers",
            "inliers found",
            "inlier recall",
            "outliers accepted",
            "mean Sampson of true inliers (px)",
            "time (ms)",
        ],
        rows,
        "get_inliers_ransac with its default threshold on every image pair",
    )

    i, j = PAIR
    x1, x2, _ = context.dataset.pair(i, j)
    outlier = pair_outliers(context.dataset, context.truth, i, j)
    F, inliers = results[PAIR]
    figure, ax = plt.subplots(figsize=(13, 5))
    title = f"images {i} and {j}: RANSAC's inliers and outliers (400 of {len(x1)} matches shown)"
    images = context.dataset.load_image(i), context.dataset.load_image(j)
    draw_matches(ax, *images, x1, x2, inliers, title)
    matches = context.save(figure, "02_inliers_outliers.png")

    d = sampson_error_px(F, x1, x2)
    threshold = inspect.signature(ransac.get_inliers_ransac).parameters["threshold"].default
    figure, ax = plt.subplots(figsize=(7, 3.6))
    bins = np.linspace(0, 20, 81)
    ax.hist(np.minimum(d[~outlier], 20), bins, alpha=0.7, label="true matches")
    ax.hist(np.minimum(d[outlier], 20), bins, alpha=0.7, label="true outliers (20 = beyond)")
    ax.axvline(threshold, color="k", linestyle="--", label=f"threshold ({threshold:g} px)")
    ax.set_xlabel("Sampson distance under RANSAC's F (px)")
    ax.set_ylabel("matches")
    ax.legend()
    histogram = context.save(figure, "02_sampson_histogram.png")
    return Section(
        TITLE,
        [
            "RANSAC fits F to random samples of 8 matches, keeps the hypothesis with the "
            "best MSAC score (squared Sampson distances truncated at the threshold) and "
            "refits F on its inliers. The ground truth of the synthetic building says which "
            "matches really are outliers.",
        ],
        [table],
        [
            (
                matches,
                f"Inliers (green) and outliers (red) that RANSAC found in images {i} and {j}",
            ),
            (histogram, "The threshold separates the true matches from the outliers"),
        ],
    )
