"""Module 2: RANSAC.

Tests for course/sfm/ransac.py: the inlier mask and F on synthetic matches with known
outliers, the meaning of the threshold, the refit, reproducibility and bad input.
"""

import numpy as np
import pytest
from scipy import stats

from course.grader import GradingFailure, earlier_module, exercise, expect_value_error
from data_synthetic.scenes import case_rng, sampson_error_px, two_view_problem

from .common import as_array, as_strings, describe, expect_refusal, matrix_distance_up_to_scale

ransac = exercise("sfm.ransac")
fm = earlier_module("sfm.fundamental")
points = pytest.mark.points


def run(problem, **kwargs):
    kwargs.setdefault("rng", 0)
    result = ransac.get_inliers_ransac(problem.x1, problem.x2, **kwargs)
    if not isinstance(result, tuple) or len(result) != 2:
        raise GradingFailure("get_inliers_ransac should return a pair (F, inliers)")
    F = as_array(result[0], "F", (3, 3))
    inliers = as_array(result[1], "inliers", (len(problem.x1),))
    if inliers.dtype != bool:
        raise GradingFailure(f"inliers should be a boolean mask, got dtype {inliers.dtype}")
    return F, inliers


@points(3)
def test_noise_free_matches_give_exactly_the_true_inliers():
    for seed in (0, 1):
        problem = two_view_problem(200, outlier_fraction=0.3, seed=seed)
        F, inliers = run(problem, threshold=1.0)
        truth = ~problem.is_outlier
        if not np.array_equal(inliers, truth):
            raise GradingFailure(
                f"seed {seed}: {np.sum(truth & ~inliers)} true inliers missed and "
                f"{np.sum(~truth & inliers)} outliers accepted (200 noise-free matches, 30% "
                "outliers, all outliers >= 10 px from their epipolar line)"
            )
        error = matrix_distance_up_to_scale(F, problem.F)
        if error > 1e-6:
            raise GradingFailure(f"seed {seed}: F differs from the true F by {error:.2e}")


@points(3)
def test_noisy_matches_with_outliers():
    # sigma = 1 px and threshold = 3 px: a true match's Sampson distance is ~|N(0, 1)|, so
    # 99.7% of them fall within the threshold under the true F; we ask for 97% on average.
    # Outliers are >= 10 px from their true epipolar line, but an F fitted to noisy
    # matches can be off by a few pixels near the image borders, where an occasional
    # outlier slips in: at most 3% on average.
    recalls, accepted, errors = [], [], []
    for seed in range(5):
        problem = two_view_problem(300, noise_px=1.0, outlier_fraction=0.3, seed=20 + seed)
        F, inliers = run(problem, threshold=3.0, rng=seed)
        recalls.append(np.mean(inliers[~problem.is_outlier]))
        accepted.append(np.mean(inliers[problem.is_outlier]))
        errors.append(np.median(sampson_error_px(F, problem.x1_true, problem.x2_true)))
    if np.mean(recalls) < 0.97:
        raise GradingFailure(
            f"inlier recall over 5 problems: {describe(recalls)}, expected a mean >= 0.97"
        )
    if np.mean(accepted) > 0.03:
        raise GradingFailure(
            f"fraction of the outliers accepted over 5 problems: {describe(accepted)}, "
            "expected a mean <= 0.03"
        )
    if np.median(errors) > 0.5:
        raise GradingFailure(
            f"true matches are {describe(errors)} px from the returned F's epipolar geometry "
            "(median over problems expected below 0.5 px)"
        )


@points(2)
def test_threshold_is_the_sampson_distance_in_pixels():
    # Without outliers, a threshold of 2 sigma keeps P(|N(0, 1)| < 2) = 95.4% of the
    # matches; 1000 matches give a binomial standard deviation of 0.7%, and fitting F
    # to the inliers shrinks their residuals a little, so we accept 93% to 98%.
    problem = two_view_problem(1000, noise_px=1.0, seed=30)
    _, inliers = run(problem, threshold=2.0)
    expected = stats.chi.cdf(2.0, df=1)
    recall = inliers.mean()
    if not 0.93 <= recall <= 0.98:
        hint = "the squared distance?" if recall < 0.93 else "a distance that is too small?"
        raise GradingFailure(
            f"with 1 px noise and threshold=2, {recall:.1%} of the matches are inliers, "
            f"expected about {expected:.1%}: is the threshold compared with the Sampson "
            f"distance in pixels ({hint})"
        )


@points(2)
def test_F_is_refit_on_all_inliers():
    problem = two_view_problem(150, noise_px=1.0, outlier_fraction=0.2, seed=40)
    F, inliers = run(problem, threshold=3.0)
    # The 8-point algorithm that get_inliers_ransac itself uses.
    fit = (
        getattr(ransac.module(), "estimate_fundamental_matrix", None)
        or fm.estimate_fundamental_matrix
    )
    refit = fit(problem.x1[inliers], problem.x2[inliers])
    error = matrix_distance_up_to_scale(F, refit)
    if error > 1e-8:
        raise GradingFailure(
            "F is not estimate_fundamental_matrix(x1[inliers], x2[inliers]) "
            f"(difference {error:.2e}): refit F on all the inliers, not just the best sample"
        )


@points(1)
def test_same_rng_same_result():
    problem = two_view_problem(100, noise_px=1.0, outlier_fraction=0.5, seed=50)
    # The samples must come from the rng given: its state moves on.
    rng = case_rng(7)
    before = rng.bit_generator.state
    run(problem, rng=rng)
    if rng.bit_generator.state == before:
        raise GradingFailure(
            "get_inliers_ransac did not use the Generator it was given (its state is "
            "unchanged): draw samples with rng"
        )
    # Few samples at 50% outliers: the result depends on which samples are drawn, so two
    # runs agree only when both draw them from equal rngs. (Both may raise ValueError,
    # finding no 8 inliers in 3 samples: then they must say the same.)
    outcomes = []
    for _ in range(2):
        try:
            outcomes.append(run(problem, rng=case_rng(7), max_iters=3))
        except ValueError as error:
            outcomes.append((None, str(error)))
    (F_a, in_a), (F_b, in_b) = outcomes
    same = (F_a is None and F_b is None and in_a == in_b) or (
        F_a is not None and F_b is not None and np.array_equal(in_a, in_b) and np.allclose(F_a, F_b)
    )
    if not same:
        raise GradingFailure(
            "two runs with the same rng gave different results: draw samples with rng"
        )
    run(problem, rng=None)


@points(2)
def test_half_outliers():
    # 50% outliers need about 1800 samples for 99.9% confidence (w^8 = 1/256). Not every
    # all-inlier sample of noisy points gives a good F (Chum et al. 2003), so even a correct
    # RANSAC ends on a poor hypothesis in a few percent of such problems (the reference:
    # 26 of 600 problems drawn with other case seeds, 4.3%): the median of 5 problems
    # allows two of them (a correct RANSAC then fails with probability below 1e-3). Too
    # few samples fail nearly every problem.
    recalls, accepted = [], []
    for seed in range(5):
        problem = two_view_problem(300, noise_px=0.5, outlier_fraction=0.5, seed=60 + seed)
        _, inliers = run(problem, threshold=2.0, rng=seed)
        recalls.append(np.mean(inliers[~problem.is_outlier]))
        accepted.append(np.mean(inliers[problem.is_outlier]))
    if np.median(recalls) < 0.95 or np.median(accepted) > 0.03:
        raise GradingFailure(
            f"with 50% outliers: recall {describe(recalls)} (expected a median >= 0.95), "
            f"outliers accepted {describe(accepted)} (expected a median <= 0.03); does the "
            "loop draw enough samples?"
        )


@points(1)
def test_bad_input():
    problem = two_view_problem(20, seed=70)
    f = ransac.get_inliers_ransac
    expect_value_error(f, problem.x1[:7], problem.x2[:7], case="7 correspondences")
    expect_value_error(f, problem.x1, problem.x2[:10], case="x1 (20 rows), x2 (10 rows)")
    expect_value_error(f, problem.x1, problem.x2, threshold=0.0, case="threshold=0")


@points(1)
def test_bad_options_are_refused_naming_the_argument():
    problem = two_view_problem(20, seed=41)
    x1, x2 = problem.x1, problem.x2
    cases = [
        ({"threshold": np.nan}, "threshold", "threshold=nan"),
        ({"threshold": np.inf}, "threshold", "threshold=inf"),
        ({"threshold": -1.0}, "threshold", "threshold=-1"),
        ({"threshold": "3"}, "threshold", 'threshold="3" (a string)'),
        ({"max_iters": 0}, "max_iters", "max_iters=0"),
        ({"max_iters": -5}, "max_iters", "max_iters=-5"),
        ({"max_iters": 2.5}, "max_iters", "max_iters=2.5"),
        ({"max_iters": 100.0}, "max_iters", "max_iters=100.0 (a float)"),
        ({"max_iters": True}, "max_iters", "max_iters=True"),
        ({"confidence": 0.0}, "confidence", "confidence=0"),
        ({"confidence": 1.0}, "confidence", "confidence=1"),
        ({"confidence": 1.5}, "confidence", "confidence=1.5"),
        ({"confidence": np.nan}, "confidence", "confidence=nan"),
    ]
    for kwargs, name, case in cases:
        expect_refusal(ransac.get_inliers_ransac, x1, x2, name=name, case=case, rng=0, **kwargs)
    f = ransac.get_inliers_ransac
    expect_refusal(f, as_strings(x1), x2, name="x1", case="x1 as numeric strings", rng=0)
    expect_refusal(f, x1, x2 + 1j, name="x2", case="x2 of complex numbers", rng=0)
