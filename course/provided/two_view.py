"""The geometry of an image pair: general, planar, panoramic or collinear (provided).

A fundamental matrix describes a pair of views only when the matched points fill a
volume seen from two centres. Three configurations fool it, and the 8-point algorithm
then fits one of a family of F that all explain the matches equally well:

- **planar**: the points lie on one plane (a façade, a floor). One homography
  ``x_j ~ H x_i`` maps every match; the 8-point system has rank 6 instead of 8 and every
  ``F = H^-T [v]x`` (``v`` any 3-vector) fits, so the pose taken from "the" F is arbitrary.
- **panoramic**: the camera turned without moving (a pure rotation), or the points are so
  far away that their parallax is below the noise. Then ``x_j ~ K R K^-1 x_i``, the
  homography of a rotation: there is no baseline and no depth to triangulate.
- **collinear**: the matches lie on one line in an image; neither F nor a homography is
  determined.

:func:`classify_pair` tells them apart from the inlier support of each model, as COLMAP's
two-view geometry does (Schönberger & Frahm, "Structure-from-Motion Revisited", CVPR
2016, geometric verification): beside RANSAC's F it fits a homography
(:func:`homography_inliers`, OpenCV's ``findHomography``), the rotation that best maps
the homography's inliers (:func:`rotation_inliers`) and the line that holds the most
matches in each image (:func:`line_inliers`), and compares their inlier counts with F's:

==============  ===============================================================
``collinear``   one line holds more than ``MAX_RATIO`` (0.8) of F's inliers in
                image i or in image j
``panoramic``   the rotation's inliers are more than 0.8 of F's inliers
``planar``      the homography's inliers are more than 0.8 of F's inliers
                (COLMAP's ``max_H_inlier_ratio``)
``general``     none of these: F, and the pose from it, are decided by the data
==============  ===============================================================

The checks run in that order (a rotation is a homography, and collinear points fit
any of them). Thresholds: a line's inliers are within the F threshold ``t`` of it (a
point's distance from a line carries the noise of one coordinate, as the Sampson
distance does); the homography's and the rotation's inliers have a transfer error
``|H x_i - x_j|`` within ``HOMOGRAPHY_FACTOR * t`` (1.62 t). The factor makes the two
tests equally tolerant at ``t = 3 sigma`` (the pipeline's default of 3 px for noise up to
1 px): F's threshold keeps 99.73% of the true matches (the Sampson distance is about
``|N(0, sigma)|``), while a transfer error carries the noise of both images (a 2D Gaussian
of std ``sqrt(2) sigma`` per coordinate, whose length passes ``r`` with probability
``1 - exp(-r^2 / (4 sigma^2))``), and passes with the same 99.73% at ``r = 4.86 sigma``.
At ``t`` itself an exact plane would keep only about 89% of its matches as homography
inliers, close to the 0.8 that decides. At the threshold ``course sfm`` measures,
``t = 1.96 sigma`` (``course.engine.match_noise``), F keeps 95% and the homography 92%,
so an exact plane still gives a ratio of 0.97.

Everything here is deterministic and draws from no generator of the caller (OpenCV's
RANSAC seeds itself, the line search uses its own fixed seed), so classifying the pairs
leaves the pipeline's random choices as they were.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_positive_finite,
    check_positive_int,
    check_same_length,
)

__all__ = [
    "CONFIGS",
    "HOMOGRAPHY_FACTOR",
    "MAX_RATIO",
    "PairGeometry",
    "classify_pair",
    "degenerate_pairs_message",
    "homography_inliers",
    "line_inliers",
    "rotation_inliers",
    "transfer_errors",
]

MAX_RATIO = 0.8  # COLMAP's max_H_inlier_ratio
# The transfer-error threshold of a homography, in units of F's Sampson threshold t = 3
# sigma: both pass 99.73% of true matches (see the module docstring).
_P_3SIGMA = math.erf(3.0 / math.sqrt(2.0))
HOMOGRAPHY_FACTOR = 2.0 * math.sqrt(-math.log(1.0 - _P_3SIGMA)) / 3.0
LINE_SAMPLES = 200  # random pairs of points tried as a line
CONFIDENCE = 0.999  # of finding a homography that holds max_ratio of F's inliers

# What each degenerate configuration means, and what would help, for messages.
CONFIGS = {
    "planar": (
        "one homography explains their matches (the points lie on one plane), so a whole "
        "family of F fits them and F does not decide the relative pose",
        "photograph the scene with some of it off that plane",
    ),
    "panoramic": (
        "a pure rotation explains their matches (the camera turned without moving, or the "
        "points are too far away for any parallax), so there is no baseline to "
        "triangulate depth from",
        "move the camera between the photographs",
    ),
    "collinear": (
        "their matches lie on one line in an image, which decides neither F nor a homography",
        "photograph a scene with more than one line of features",
    ),
}


@dataclass(frozen=True)
class PairGeometry:
    """What one image pair's matches decide (see the module docstring).

    Attributes:
        config: ``"general"``, ``"planar"``, ``"panoramic"`` or ``"collinear"``.
        n_inliers: F's inliers (RANSAC's, as given to :func:`classify_pair`).
        H: (3, 3) the homography ``x_j ~ H x_i`` (unit Frobenius norm), or None when
            OpenCV found none.
        h_inliers: (M,) bool, the matches within the homography's threshold.
        R: (3, 3) the rotation of the pure-rotation model ``x_j ~ K R K^-1 x_i`` (the
            identity when there is no homography).
        rotation_inliers: (M,) bool, the matches that rotation explains.
        h_ratio, rotation_ratio: their counts over ``n_inliers`` (0 when it is 0).
            RANSAC draws just enough samples to find, with 99.9% confidence, a
            homography that holds ``max_ratio`` of F's inliers, so on a general pair
            ``h_ratio`` may stay below the best homography's.
        line_ratio: the largest fraction of F's inliers on one line, over both images.
    """

    config: str
    n_inliers: int
    H: np.ndarray | None
    h_inliers: np.ndarray
    R: np.ndarray
    rotation_inliers: np.ndarray
    h_ratio: float
    rotation_ratio: float
    line_ratio: float

    @property
    def is_general(self) -> bool:
        return self.config == "general"

    def as_dict(self) -> dict:
        """The counts and ratios, JSON-ready (for a report)."""
        return {
            "config": self.config,
            "homography_inliers": int(np.sum(self.h_inliers)),
            "rotation_inliers": int(np.sum(self.rotation_inliers)),
            "h_ratio": round(self.h_ratio, 4),
            "rotation_ratio": round(self.rotation_ratio, 4),
            "line_ratio": round(self.line_ratio, 4),
        }


def transfer_errors(H: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(N,) ``|H x1 - x2|`` in pixels of image 2; ``inf`` where ``H x1`` is at infinity."""
    mapped = np.column_stack([x1, np.ones(len(x1))]) @ np.asarray(H, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        errors = np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - x2, axis=1)
    return np.where(np.isfinite(errors), errors, np.inf)


def homography_inliers(
    x1: np.ndarray, x2: np.ndarray, threshold: float, max_iters: int = 2000
) -> tuple[np.ndarray | None, np.ndarray]:
    """The homography ``x2 ~ H x1`` that RANSAC finds, and its inliers.

    OpenCV's ``findHomography`` (RANSAC on 4-point samples, at most ``max_iters`` of
    them, confidence 0.999, then a Levenberg-Marquardt refinement on the inliers), refit
    once by least squares on the inliers; an inlier has a transfer error ``|H x1 - x2|``
    (:func:`transfer_errors`) of at most ``threshold`` pixels.

    Args:
        x1, x2: (N, 2) matching pixels, N >= 4.
        threshold: the largest transfer error of an inlier, pixels, finite and > 0.
        max_iters: the most samples drawn, an integer >= 1.

    Returns:
        ``(H, inliers)``: H (3, 3) with unit Frobenius norm, or None when no homography
        has 4 inliers (then ``inliers`` is all False); ``inliers`` (N,) bool.
    """
    x1 = check_array(x1, "x1", (None, 2), min_rows=4)
    x2 = check_array(x2, "x2", (None, 2), min_rows=4)
    check_same_length(x1, x2, "x1", "x2")
    threshold = check_positive_finite(threshold, "threshold")
    max_iters = check_positive_int(max_iters, "max_iters")
    none = np.zeros(len(x1), dtype=bool)
    a, b = np.ascontiguousarray(x1), np.ascontiguousarray(x2)
    H, _ = cv2.findHomography(
        a, b, cv2.RANSAC, threshold, maxIters=max_iters, confidence=CONFIDENCE
    )
    if H is None or not np.all(np.isfinite(H)):
        return None, none
    inliers = transfer_errors(H, x1, x2) <= threshold
    if inliers.sum() >= 4:
        refit, _ = cv2.findHomography(a[inliers], b[inliers], 0)
        if refit is not None and np.all(np.isfinite(refit)):
            more = transfer_errors(refit, x1, x2) <= threshold
            if more.sum() >= inliers.sum():
                H, inliers = refit, more
    if inliers.sum() < 4:
        return None, none
    return H / np.linalg.norm(H), inliers


def rotation_inliers(
    x1: np.ndarray, x2: np.ndarray, K: np.ndarray, threshold: float, fit: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The pure rotation ``x2 ~ K R K^-1 x1`` that best maps the matches ``fit``, and the
    matches it explains.

    ``R`` is the least-squares rotation between the unit rays ``K^-1 x`` of the matches
    selected by ``fit`` (Kabsch: the SVD of their correlation matrix); an inlier has a
    transfer error under the homography ``K R K^-1`` of at most ``threshold`` pixels.

    Returns:
        ``(R, inliers)``: R (3, 3) with det +1 (the identity when ``fit`` selects fewer
        than 2 matches, and then no inlier), ``inliers`` (N,) bool.
    """
    K = check_intrinsics(K)
    fit = np.asarray(fit, dtype=bool)
    if fit.sum() < 2:
        return np.eye(3), np.zeros(len(x1), dtype=bool)
    K_inv = np.linalg.inv(K)
    rays = []
    for x in (x1, x2):
        ray = np.column_stack([x, np.ones(len(x))]) @ K_inv.T
        rays.append(ray / np.linalg.norm(ray, axis=1, keepdims=True))
    U, _, Vt = np.linalg.svd(rays[1][fit].T @ rays[0][fit])
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return R, transfer_errors(K @ R @ K_inv, x1, x2) <= threshold


def line_inliers(x: np.ndarray, threshold: float, seed: int = 0) -> np.ndarray:
    """(N,) bool: the points ``x`` (N, 2) within ``threshold`` px of the line that holds
    the most of them, among the lines through ``LINE_SAMPLES`` random pairs of points
    (a generator of its own, seeded by ``seed``)."""
    n = len(x)
    if n < 3:
        return np.ones(n, dtype=bool)
    rng = np.random.default_rng(seed)
    a = rng.integers(0, n, LINE_SAMPLES)
    b = (a + rng.integers(1, n, LINE_SAMPLES)) % n  # another point than a
    direction = x[b] - x[a]
    length = np.linalg.norm(direction, axis=1)
    ok = length > 0
    if not np.any(ok):
        return np.ones(n, dtype=bool)  # every point at one place
    normal = np.column_stack([-direction[ok, 1], direction[ok, 0]]) / length[ok, None]
    distance = np.abs(np.einsum("snk,sk->sn", x[None, :, :] - x[a[ok]][:, None, :], normal))
    best = int(np.argmax(np.sum(distance <= threshold, axis=1)))
    return distance[best] <= threshold


def classify_pair(
    x1: np.ndarray,
    x2: np.ndarray,
    inliers: np.ndarray,
    K: np.ndarray,
    threshold: float,
    *,
    max_ratio: float = MAX_RATIO,
) -> PairGeometry:
    """The geometry of one image pair from the inlier support of F, H, a rotation, a line.

    Args:
        x1, x2: (M, 2) the pair's matches (all of them, as RANSAC got them), M >= 4.
        inliers: (M,) bool, RANSAC's inliers of F.
        K: (3, 3) intrinsics of both images.
        threshold: RANSAC's Sampson threshold for F, pixels; a homography's and the
            rotation's inliers are within ``HOMOGRAPHY_FACTOR * threshold`` of their
            transfer, a line's within ``threshold`` of it.
        max_ratio: the fraction of F's inliers above which a simpler model is taken to
            explain the pair (0.8, COLMAP's).

    Returns:
        a :class:`PairGeometry`; ``config`` by the first rule that holds among
        collinear, panoramic, planar (see the module docstring), else ``"general"``.
    """
    x1 = check_array(x1, "x1", (None, 2), min_rows=4)
    x2 = check_array(x2, "x2", (None, 2), min_rows=4)
    check_same_length(x1, x2, "x1", "x2")
    inliers = np.asarray(inliers, dtype=bool)
    if inliers.shape != (len(x1),):
        raise ValueError(f"inliers must have shape ({len(x1)},), got {inliers.shape}")
    K = check_intrinsics(K)
    threshold = check_positive_finite(threshold, "threshold")
    n = int(inliers.sum())
    h_threshold = HOMOGRAPHY_FACTOR * threshold
    # Enough 4-point samples to find, with 99.9% confidence, a homography that holds
    # max_ratio of F's inliers if there is one (RANSAC's count, H&Z eq. 4.18); without
    # one the pair is general, whatever the best homography.
    w = min(max_ratio * n / len(x1), 1.0)
    needed = math.log(1.0 - CONFIDENCE) / math.log(1.0 - w**4) if 0 < w < 1 else 1.0
    H, h_in = homography_inliers(x1, x2, h_threshold, max_iters=min(2000, math.ceil(needed)))
    R, r_in = rotation_inliers(x1, x2, K, h_threshold, h_in)
    line = 0.0
    if n >= 3:
        line = max(float(np.mean(line_inliers(x[inliers], threshold))) for x in (x1, x2))

    def ratio(mask):
        return float(mask.sum()) / n if n else 0.0

    h_ratio, rotation_ratio = ratio(h_in), ratio(r_in)
    if line > max_ratio:
        config = "collinear"
    elif rotation_ratio > max_ratio:
        config = "panoramic"
    elif h_ratio > max_ratio:
        config = "planar"
    else:
        config = "general"
    return PairGeometry(config, n, H, h_in, R, r_in, h_ratio, rotation_ratio, line)


def degenerate_pairs_message(configs: dict[tuple[int, int], str]) -> str:
    """One line saying why no pair can start a reconstruction: ``configs`` maps each pair
    ``(i, j)`` to its configuration, none of them ``"general"``."""
    groups: dict[str, list] = {}
    for key, config in sorted(configs.items()):
        groups.setdefault(config, []).append(key)

    def why(config: str) -> str:
        explanation, remedy = CONFIGS.get(config, (f"its geometry is {config}", ""))
        return explanation + (f"; {remedy}" if remedy else "")

    head = "no image pair can start the reconstruction: "
    if len(groups) == 1:
        ((config, keys),) = groups.items()
        which = (f"the only pair, {keys[0][0]}-{keys[0][1]}, is" if len(keys) == 1
                 else f"all {len(keys)} pairs are")  # fmt: skip
        return f"{head}{which} {config}: {why(config)}"
    parts, reasons = [], []
    for config, keys in sorted(groups.items(), key=lambda item: (-len(item[1]), item[0])):
        shown = ", ".join(f"{i}-{j}" for i, j in keys[:3]) + (", ..." if len(keys) > 3 else "")
        parts.append(f"{len(keys)} {config} ({shown})")
        reasons.append(f"{config.capitalize()}: {why(config)}.")
    return f"{head}of {len(configs)} pairs, " + ", ".join(parts) + ". " + " ".join(reasons)
