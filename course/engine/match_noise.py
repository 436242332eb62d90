"""The matches' pixel noise, measured on the data, and the thresholds that follow from it.

``course sfm`` chooses its inlier thresholds from the noise of the dataset at hand rather
than from constants: SIFT matches on real photographs are off by about 0.15 px per
coordinate (the Motorcycle pair of ``data_real``), the bundled synthetic building by its
0.5 px of added noise, and a threshold of 3 px that suits the second lets matches off by
1 to 4 px into the first, which are then what decides its poses.

:func:`match_noise` fits one fundamental matrix to each of the pairs with the most matches
(OpenCV's ``findFundamentalMat``, USAC, at a loose threshold) and takes a robust scale of
the Sampson distances of its inliers, pooled over the pairs: ``sigma = 1.4826 x median``.
For a true match whose four coordinates carry Gaussian noise of std ``sigma``, the
Sampson distance is about ``|N(0, sigma)|``, whose median is ``0.6745 sigma``; the median
ignores the wrong matches that RANSAC kept, up to half of them. When the first fit's
threshold turns out tight for the noise it measured (less than ``4 sigma``), the fit is
repeated at ``6 sigma``.

:func:`thresholds` turns it into the pipeline's thresholds: RANSAC's Sampson threshold
``1.96 sigma``, the 95% quantile of a true match's distance (the squared distance is
``sigma^2`` times a chi-square with one degree of freedom, whose 95% point is 3.84:
Hartley and Zisserman, *Multiple View Geometry*, Table 4.2, for F), and the reprojection
thresholds of PnP and of the filters ``4 sigma`` (the length of a 2D Gaussian error of std
``sigma`` passes it with probability 0.03%), with ``sigma`` at least ``MIN_SIGMA_PX`` so
that noise-free data still gets thresholds above rounding.
"""

from __future__ import annotations

import numpy as np

from course.data.features import fundamental_usac

__all__ = ["MIN_SIGMA_PX", "RANSAC_SIGMAS", "REPROJECTION_SIGMAS", "match_noise", "thresholds"]

# 3 sigma (99.7%) was measured against it on the Motorcycle pair, six seeds each: rotation
# 0.022 against 0.005-0.006 degrees and median depth error 0.25% against 0.19%; the extra
# matches that 3 sigma admits fit the refined pair as well (a reprojection filter at 2 sigma
# removes none of them) but pull its poorly determined yaw. On the building's files (0.5 px
# Gaussian noise, `course sfm --seed 0..3`), the largest rotation error is 0.0077, 0.0116,
# 0.0072, 0.0074 degrees at 3 sigma and 0.0379, 0.0072, 0.0080, 0.0077 at 1.96 sigma.
RANSAC_SIGMAS = 1.96
REPROJECTION_SIGMAS = 4.0
MIN_SIGMA_PX = 0.1  # matches' coordinates are written with 4 decimals; SIFT is not better
FIRST_THRESHOLD_PX = 4.0  # the first fit's, as COLMAP's two-view geometry
MIN_MATCHES = 30


def sampson_distances(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(N,) Sampson distances in pixels of the matches ``x1 <-> x2`` (N, 2) under ``F``."""
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    Fx1, Ftx2 = h1 @ F.T, h2 @ F
    algebraic = np.sum(h2 * Fx1, axis=1)
    gradient = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.abs(algebraic) / np.sqrt(np.maximum(gradient, 1e-300))


def _inlier_distances(x1, x2, threshold: float, seed: int) -> np.ndarray:
    F, inliers = fundamental_usac(x1, x2, threshold, seed)
    return np.zeros(0) if F is None else sampson_distances(F, x1[inliers], x2[inliers])


def match_noise(dataset, *, max_pairs: int = 10, seed: int = 0) -> dict:
    """The matches' noise per coordinate (px), measured on the ``max_pairs`` largest pairs.

    Args:
        dataset: a ``course.data.sfm_dataset.SfMDataset``.

    Returns:
        ``{"sigma_px": float or NaN when no pair has MIN_MATCHES matches, "pairs": the
        pairs used, "inliers": how many distances the median was taken over,
        "threshold_px": the fits' threshold}``.
    """
    sizes = []
    for i, j in dataset.pairs():
        x1, x2, _ = dataset.pair(i, j)
        if len(x1) >= MIN_MATCHES:
            sizes.append((len(x1), (i, j), x1, x2))
    sizes.sort(key=lambda s: -s[0])
    chosen = sizes[:max_pairs]
    threshold, sigma, distances = FIRST_THRESHOLD_PX, float("nan"), np.zeros(0)
    for _ in range(3):
        parts = [_inlier_distances(x1, x2, threshold, seed) for _, _, x1, x2 in chosen]
        distances = np.concatenate(parts) if parts else np.zeros(0)
        if len(distances) == 0:
            break
        sigma = 1.4826 * float(np.median(distances))
        if REPROJECTION_SIGMAS * sigma <= threshold:
            break
        threshold = 1.5 * REPROJECTION_SIGMAS * sigma
    return {
        "sigma_px": sigma,
        "pairs": [list(pair) for _, pair, _, _ in chosen],
        "inliers": int(len(distances)),
        "threshold_px": threshold,
    }


def thresholds(sigma_px: float) -> dict:
    """The pipeline's thresholds (px) for matches of noise ``sigma_px`` per coordinate."""
    if not np.isfinite(sigma_px):
        raise ValueError(f"the matches' noise could not be measured (sigma = {sigma_px})")
    sigma = max(float(sigma_px), MIN_SIGMA_PX)
    return {
        "ransac_threshold_px": RANSAC_SIGMAS * sigma,
        "pnp_threshold_px": REPROJECTION_SIGMAS * sigma,
        "max_reprojection_px": REPROJECTION_SIGMAS * sigma,
    }
