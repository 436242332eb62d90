"""Module 2: RANSAC for the fundamental matrix.

Real matches contain outliers (wrong matches) that ruin a least-squares fit. RANSAC
repeatedly fits F to a random minimal sample of 8 matches, finds the matches whose
Sampson distance under it is within a threshold (the inliers), keeps the best
hypothesis, and refits F on all of its inliers.

"Best" here is the MSAC score (Torr & Zisserman): the sum over all matches of the squared
distance, truncated at the threshold. It is the inlier count of plain RANSAC with each
inlier also charged for its distance, so among hypotheses with nearly the same support the
one that fits its inliers more tightly wins; it costs nothing extra and gives a better F.

Reference: Fischler & Bolles, "Random sample consensus", CACM 1981; Torr & Zisserman,
"MLESAC", CVIU 2000 (the MSAC score); Hartley & Zisserman, 2nd ed., sec. 4.7 (algorithm
4.5 and the adaptive number of samples, eq. 4.18) and sec. 11.6.
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/ransac.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import numpy as np

from course.provided.checks import (
    check_array,
    check_positive_finite,
    check_positive_int,
    check_probability,
    check_rng,
    check_same_length,
)

from .fundamental import estimate_fundamental_matrix, sampson_distance

SAMPLE_SIZE = 8


def iterations_needed(
    inlier_ratio: float, confidence: float, sample_size: int = SAMPLE_SIZE
) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``.

    ``log(1 - p) / log(1 - w^s)`` (H&Z eq. 4.18), ``inf`` when ``w^s`` is 0.
    """
    good = inlier_ratio**sample_size
    if good >= 1.0:
        return 0.0
    if good <= 0.0:
        return np.inf
    return np.log(1.0 - confidence) / np.log1p(-good)


def truncated_cost(distances: np.ndarray, threshold: float) -> float:
    """MSAC score of a hypothesis, ``sum(min(d, threshold)^2)`` over all matches: lower wins."""
    return float(np.sum(np.minimum(distances, threshold) ** 2))


def get_inliers_ransac(
    x1: np.ndarray,
    x2: np.ndarray,
    threshold: float = 3.0,
    max_iters: int = 2000,
    rng: np.random.Generator | int | None = None,
    confidence: float = 0.999,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust estimate of F and of which correspondences are inliers.

    Args:
        x1, x2: (N, 2) matching pixels in images 1 and 2, N >= 8.
        threshold: largest Sampson distance in pixels of an inlier. With Gaussian pixel
            noise of std sigma the Sampson distance of a true match is about |N(0, sigma)|,
            so 3 px keeps 99.7% of the true matches at sigma = 1 px.
        max_iters: the most random samples drawn, an integer >= 1.
        rng: a numpy Generator, a seed, or None for a fresh generator.
        confidence: stop early once an all-inlier sample has been drawn with this
            probability, given the inlier ratio of the best hypothesis so far; strictly
            between 0 and 1.

    Returns:
        ``(F, inliers)``: F (3, 3), rank 2, unit norm, refit on all the inliers (F is
        ``estimate_fundamental_matrix(x1[inliers], x2[inliers])``), and the inlier mask
        ``inliers`` (N,) bool.

    Raises:
        ValueError: on bad shapes, fewer than 8 correspondences, NaN, values that are not
        real numbers (numeric strings, complex), a ``threshold`` that is not a finite
        number > 0, a ``max_iters`` that is not an integer >= 1 (a bool or a float such as
        2.0 is refused), a ``confidence`` not strictly between 0 and 1 (or NaN), an
        ``rng`` that is none of the three, or when no sample has 8 inliers.
    """
    # Hint: check_positive_finite, check_positive_int and check_probability in
    # course.provided.checks validate the options with the course's wording.
    raise NotImplementedError("get_inliers_ransac in course/sfm/ransac.py is not implemented yet")
