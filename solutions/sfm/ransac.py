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


# BEGIN SOLUTION
def _local_optimisation(x1, x2, inliers, cost, threshold):
    """Refits that lower the MSAC score, from a wide inlier band to the threshold:
    ``(inliers, cost)`` of the best.

    An all-inlier sample of noisy points can still give a poor F away from the sample,
    whose inliers then cover only part of the image (LO-RANSAC, Chum, Matas & Kittler
    2003). A refit on the matches within a wider band reaches the rest, and narrowing the
    band back to the threshold drops the outliers it took in.
    """
    F = None
    for band in (4.0, 2.0, 1.0, 1.0, 1.0):
        if F is not None:
            candidates = sampson_distance(F, x1, x2) <= band * threshold
        else:
            candidates = inliers
        if candidates.sum() < SAMPLE_SIZE:
            break
        try:
            F = estimate_fundamental_matrix(x1[candidates], x2[candidates])
        except ValueError:
            break
        distances = sampson_distance(F, x1, x2)
        refit_cost = truncated_cost(distances, threshold)
        if refit_cost < cost:
            inliers, cost = distances <= threshold, refit_cost
    return inliers, cost


# END SOLUTION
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
    # BEGIN SOLUTION
    x1 = check_array(x1, "x1", (None, 2), min_rows=SAMPLE_SIZE)
    x2 = check_array(x2, "x2", (None, 2), min_rows=SAMPLE_SIZE)
    check_same_length(x1, x2, "x1", "x2")
    threshold = check_positive_finite(threshold, "threshold")
    max_iters = check_positive_int(max_iters, "max_iters")
    confidence = check_probability(confidence, "confidence")
    rng = check_rng(rng)

    n = len(x1)
    best, best_cost = np.zeros(n, dtype=bool), np.inf
    needed = np.inf
    iteration = 0
    while iteration < min(max_iters, needed):
        iteration += 1
        sample = rng.choice(n, SAMPLE_SIZE, replace=False)
        try:
            F = estimate_fundamental_matrix(x1[sample], x2[sample])
        except ValueError:  # a degenerate sample (e.g. repeated points) says nothing
            continue
        distances = sampson_distance(F, x1, x2)
        cost = truncated_cost(distances, threshold)
        if cost < best_cost:
            best, best_cost = distances <= threshold, cost
            best, best_cost = _local_optimisation(x1, x2, best, best_cost, threshold)
            needed = iterations_needed(best.mean(), confidence)

    if best.sum() < SAMPLE_SIZE:
        raise ValueError(
            f"RANSAC found no F with {SAMPLE_SIZE} inliers in {iteration} samples "
            f"(threshold {threshold} px): too many outliers, or a degenerate scene"
        )

    # Refit on all inliers. The better F may change who is an inlier; take the new set
    # while its refit lowers the score. F always stays the fit to exactly the inliers.
    F = estimate_fundamental_matrix(x1[best], x2[best])
    cost = truncated_cost(sampson_distance(F, x1, x2), threshold)
    for _ in range(10):
        inliers = sampson_distance(F, x1, x2) <= threshold
        if inliers.sum() < SAMPLE_SIZE or np.array_equal(inliers, best):
            break
        F_new = estimate_fundamental_matrix(x1[inliers], x2[inliers])
        cost_new = truncated_cost(sampson_distance(F_new, x1, x2), threshold)
        if cost_new >= cost:
            break
        best, F, cost = inliers, F_new, cost_new
    return F, best
    # END SOLUTION
