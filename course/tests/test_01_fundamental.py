"""Module 1: fundamental matrix.

Tests for course/sfm/fundamental.py on synthetic two-view problems with known F:
exact on noise-free matches, statistical on noisy ones, and the bad inputs.
"""

import numpy as np
import pytest

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import to_homogeneous
from data_synthetic.scenes import case_rng, random_intrinsics, sampson_error_px, two_view_problem

from .common import (
    as_array,
    as_strings,
    describe,
    expect_refusal,
    matrix_distance_up_to_scale,
)

fm = exercise("sfm.fundamental")
points = pytest.mark.points

SEEDS = (0, 1, 2)


def estimate(x1, x2) -> np.ndarray:
    return as_array(fm.estimate_fundamental_matrix(x1, x2), "F", (3, 3))


def hartley(x: np.ndarray) -> np.ndarray:
    """The grader's own Hartley similarity T of points x (centroid 0, mean distance sqrt 2)."""
    centroid = x.mean(axis=0)
    s = np.sqrt(2.0) / np.linalg.norm(x - centroid, axis=1).mean()
    return np.array([[s, 0.0, -s * centroid[0]], [0.0, s, -s * centroid[1]], [0.0, 0.0, 1.0]])


def median_error_px(F: np.ndarray, problem) -> float:
    """Median Sampson distance of the true (noise-free) matches under F, in pixels."""
    return float(np.median(sampson_error_px(F, problem.x1_true, problem.x2_true)))


def named_mistake(F: np.ndarray, problem, tolerance_px: float) -> str:
    """': <the mistake>' when F is what a known mistake gives on ``problem``, else ''.

    Each candidate is checked by undoing that one mistake and measuring the result
    against the true matches, so that a hint names only what it can tell apart.
    """
    if median_error_px(F, problem) <= tolerance_px:
        return ""
    if median_error_px(F.T, problem) <= tolerance_px:
        return ": you returned F^T; F must satisfy x2^T F x1 = 0 with x1 in image 1"
    T1, T2 = hartley(problem.x1), hartley(problem.x2)
    if median_error_px(T2.T @ F @ T1, problem) <= tolerance_px:
        return (
            ": this F holds for the Hartley-normalised points, so the normalisation is not "
            "undone (F = T2^T F_n T1)"
        )
    return ""


# --- normalize_points -----------------------------------------------------------------


@points(2)
def test_normalize_points_centroid_and_mean_distance():
    rng = case_rng(0)
    x = rng.normal([400.0, 300.0], [150.0, 60.0], size=(50, 2))
    x_n, _ = fm.normalize_points(x)
    x_n = as_array(x_n, "x_n", (50, 2))
    centroid = x_n.mean(axis=0)
    if not np.allclose(centroid, 0.0, atol=1e-9):
        raise GradingFailure(f"the centroid of x_n is {centroid}, expected (0, 0)")
    distances = np.linalg.norm(x_n, axis=1)
    if not np.isclose(distances.mean(), np.sqrt(2), rtol=1e-9):
        hint = ""
        # Unit std on each axis makes the RMS distance exactly sqrt(2) too, so that case
        # is told apart first.
        if np.allclose(x_n.std(axis=0), 1.0, rtol=1e-9):
            hint = " (you scaled each axis to unit std; use one scale, the mean distance)"
        elif np.isclose(np.sqrt((distances**2).mean()), np.sqrt(2), rtol=1e-9):
            hint = " (you scaled the RMS distance; Hartley uses the mean distance)"
        raise GradingFailure(
            f"the mean distance of x_n from the origin is {distances.mean():.6f}, "
            f"expected sqrt(2) = 1.414214{hint}"
        )


@points(1)
def test_normalize_points_T_maps_the_pixels():
    rng = case_rng(1)
    x = rng.uniform([0, 0], [800, 600], size=(20, 2))
    x_n, T = fm.normalize_points(x)
    T = as_array(T, "T", (3, 3))
    mapped = to_homogeneous(x) @ T.T
    if not np.allclose(T[2], [0, 0, 1], atol=1e-12):
        raise GradingFailure(f"the last row of T should be [0, 0, 1], got {T[2]}")
    if not np.allclose(mapped[:, :2], x_n, atol=1e-9):
        raise GradingFailure("T [x, 1]^T does not give [x_n, 1]^T: T and x_n disagree")


@points(1)
def test_normalize_points_bad_input():
    expect_value_error(fm.normalize_points, np.zeros((10, 3)), case="x of shape (10, 3)")
    expect_value_error(fm.normalize_points, np.full((5, 2), 3.0), case="5 identical points")
    expect_value_error(
        fm.normalize_points, np.array([[1.0, 2.0], [np.nan, 0.0]]), case="a NaN in x"
    )


# --- estimate_fundamental_matrix ------------------------------------------------------


@points(2)
@pytest.mark.parametrize("n_points", [8, 100])
def test_estimate_exact_on_noise_free_matches(n_points):
    for seed in SEEDS:
        K = random_intrinsics(case_rng(seed))
        problem = two_view_problem(n_points, K=K, seed=seed)
        F = estimate(problem.x1, problem.x2)
        error = matrix_distance_up_to_scale(F, problem.F)
        if error > 1e-6:
            raise GradingFailure(
                f"{n_points} noise-free matches (seed {seed}): F differs from the true F by "
                f"{error:.2e} (after scaling both to unit norm, up to sign); expected < 1e-6"
                + named_mistake(F, problem, 1e-4)
            )


@points(2)
def test_estimate_has_rank_two():
    problem = two_view_problem(60, noise_px=1.0, seed=3)
    F = estimate(problem.x1, problem.x2)
    s = np.linalg.svd(F, compute_uv=False)
    if s[2] > 1e-10 * s[0]:
        raise GradingFailure(
            f"F has rank 3 (singular values {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g}): with noisy "
            "matches the least-squares F must be projected to rank 2 by zeroing its "
            "smallest singular value"
        )


@points(1)
def test_estimate_has_unit_norm():
    problem = two_view_problem(30, noise_px=0.5, seed=4)
    norm = np.linalg.norm(estimate(problem.x1, problem.x2))
    if not np.isclose(norm, 1.0, rtol=1e-9):
        raise GradingFailure(f"F should have unit Frobenius norm, got {norm:.6g}")


@points(1)
def test_estimate_does_not_depend_on_match_order():
    problem = two_view_problem(40, noise_px=1.0, seed=5)
    order = case_rng(0).permutation(40)
    F = estimate(problem.x1, problem.x2)
    F_shuffled = estimate(problem.x1[order], problem.x2[order])
    if matrix_distance_up_to_scale(F, F_shuffled) > 1e-8:
        raise GradingFailure("shuffling the correspondences (both images alike) changed F")


@points(2)
def test_estimate_is_invariant_to_pixel_units():
    # The normalised 8-point algorithm gives the same answer whatever the origin and unit
    # of the pixel coordinates (Hartley 1997); without normalisation it does not.
    problem = two_view_problem(50, noise_px=1.0, seed=6)
    S = np.array([[3.0, 0.0, 250.0], [0.0, 3.0, -120.0], [0.0, 0.0, 1.0]])
    move = lambda x: x * 3.0 + [250.0, -120.0]  # noqa: E731
    F = estimate(problem.x1, problem.x2)
    F_moved = estimate(move(problem.x1), move(problem.x2))
    expected = np.linalg.inv(S).T @ F @ np.linalg.inv(S)
    error = matrix_distance_up_to_scale(F_moved, expected)
    if error > 1e-7:
        # Transposing F or forgetting to undo T breaks this too; only when F itself is
        # right (within the noise) is the lack of normalisation the one explanation left.
        hint = named_mistake(F, problem, 0.5)
        if not hint and median_error_px(F, problem) <= 0.5:
            hint = ": missing Hartley normalisation? (the normalised DLT does not depend on units)"
        raise GradingFailure(
            "scaling and shifting all pixel coordinates changed the estimate "
            f"(difference {error:.2e}, expected below 1e-7){hint}"
        )


@points(3)
def test_estimate_accuracy_on_noisy_matches():
    # 100 matches with 1 px noise: a consistent estimator of F's 7 degrees of freedom
    # leaves the true (noise-free) points at about sigma * sqrt(7 / N) ~ 0.26 px from
    # their epipolar lines; we allow twice that. Without Hartley normalisation the
    # error is several times larger.
    errors = []
    for seed in range(10):
        K = random_intrinsics(case_rng(seed))
        problem = two_view_problem(100, K=K, noise_px=1.0, seed=100 + seed)
        F = estimate(problem.x1, problem.x2)
        errors.append(median_error_px(F, problem))
        # A transposed F or a normalisation not undone is far off on every problem.
        hint = named_mistake(F, problem, 0.5)
        if hint:
            raise GradingFailure(f"with 1 px noise (seed {100 + seed}){hint}")
    if np.median(errors) > 0.5:
        raise GradingFailure(
            "with 1 px noise the true matches lie far from the estimated epipolar geometry "
            f"(Sampson distance over 10 problems: {describe(errors)} px, expected median "
            "below 0.5 px): missing Hartley normalisation?"
        )


@points(2)
def test_estimate_bad_input():
    problem = two_view_problem(20, seed=7)
    x1, x2 = problem.x1, problem.x2
    f = fm.estimate_fundamental_matrix
    expect_value_error(f, x1[:7], x2[:7], case="7 correspondences (fewer than 8)")
    expect_value_error(f, x1, x2[:19], case="x1 with 20 rows and x2 with 19")
    expect_value_error(f, to_homogeneous(x1), x2, case="x1 of shape (20, 3)")
    with_nan = x1.copy()
    with_nan[3, 0] = np.nan
    expect_value_error(f, with_nan, x2, case="a NaN in x1")


@points(1)
def test_estimate_rejects_a_degenerate_configuration():
    planar = two_view_problem(30, seed=8, planar=True)
    expect_value_error(
        fm.estimate_fundamental_matrix,
        planar.x1,
        planar.x2,
        case="noise-free points that all lie on one plane (F is not determined)",
    )


# --- epipolar_lines -------------------------------------------------------------------


@points(2)
def test_epipolar_lines_pass_through_the_matches():
    problem = two_view_problem(50, seed=9)
    lines = as_array(fm.epipolar_lines(problem.F, problem.x1), "lines", (50, 3))
    norms = np.hypot(lines[:, 0], lines[:, 1])
    if not np.allclose(norms, 1.0, atol=1e-12):
        raise GradingFailure(f"lines should have a^2 + b^2 = 1, got a^2 + b^2 {describe(norms**2)}")
    distances = np.abs(np.sum(lines * to_homogeneous(problem.x2), axis=1))
    if distances.max() > 1e-6:
        transposed = to_homogeneous(problem.x1) @ problem.F
        transposed /= np.hypot(transposed[:, 0], transposed[:, 1])[:, None]
        hint = ""
        if np.allclose(np.abs(lines), np.abs(transposed), atol=1e-9):
            hint = ": you computed F^T x1; the line of x1 in image 2 is F x1"
        raise GradingFailure(
            f"the matches x2 are {describe(distances)} px from their lines, expected 0 "
            f"(a line l = F x1 holds every x2 with x2^T l = 0){hint}"
        )


@points(1)
def test_epipolar_lines_bad_input():
    expect_value_error(fm.epipolar_lines, np.eye(2), np.zeros((3, 2)), case="F of shape (2, 2)")
    expect_value_error(fm.epipolar_lines, np.eye(3), np.zeros((3, 3)), case="x1 of shape (3, 3)")


# --- sampson_distance -----------------------------------------------------------------


def first_order_distance(F, x1, x2, step=1e-4):
    """The Sampson distance from its definition, by numerical differentiation.

    |r| / |grad r| with r(u1, v1, u2, v2) = x2^T F x1, the distance to the zero set of
    the linearised constraint.
    """

    def residual(y):
        return np.sum(to_homogeneous(y[:, 2:]) * (to_homogeneous(y[:, :2]) @ F.T), axis=1)

    y = np.hstack([x1, x2])
    gradient = np.stack(
        [(residual(y + step * e) - residual(y - step * e)) / (2 * step) for e in np.eye(4)], axis=1
    )
    return np.abs(residual(y)) / np.linalg.norm(gradient, axis=1)


@points(1)
def test_sampson_distance_is_zero_on_exact_matches():
    problem = two_view_problem(40, seed=10)
    d = as_array(fm.sampson_distance(problem.F, problem.x1, problem.x2), "distances", (40,))
    if d.max() > 1e-6:
        raise GradingFailure(f"exact matches should be at distance 0, got {describe(d)} px")


@points(2)
def test_sampson_distance_is_the_first_order_error_in_pixels():
    problem = two_view_problem(40, noise_px=2.0, seed=11)
    d = as_array(fm.sampson_distance(problem.F, problem.x1, problem.x2), "distances", (40,))
    expected = first_order_distance(problem.F, problem.x1, problem.x2)
    if np.allclose(d, expected, rtol=1e-5):
        return
    if np.allclose(d, expected**2, rtol=1e-5):
        hint = "this is the squared Sampson error; return its square root (pixels)"
    elif np.all(d >= expected * (1 - 1e-5)) and np.allclose(d, expected, rtol=1.0):
        hint = "larger than expected: the denominator needs the gradients in both images"
    else:
        hint = "expected |x2^T F x1| / sqrt((Fx1)_1^2 + (Fx1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)"
    raise GradingFailure(f"distances {describe(d)} px, expected {describe(expected)} px: {hint}")


@points(1)
def test_sampson_distance_ignores_the_scale_and_sign_of_F():
    problem = two_view_problem(30, noise_px=1.0, seed=12)
    d = fm.sampson_distance(problem.F, problem.x1, problem.x2)
    d_scaled = fm.sampson_distance(-250.0 * problem.F, problem.x1, problem.x2)
    if not np.allclose(d, d_scaled, rtol=1e-9):
        raise GradingFailure("multiplying F by -250 changed the Sampson distances")
    if np.any(np.asarray(d) < 0):
        raise GradingFailure("distances must not be negative")


@points(1)
def test_sampson_distance_bad_input():
    x = np.zeros((5, 2))
    expect_value_error(fm.sampson_distance, np.eye(3), x, x[:4], case="x1 (5 rows), x2 (4 rows)")
    expect_value_error(fm.sampson_distance, np.eye(4), x, x, case="F of shape (4, 4)")


# --- every function: values that are not real numbers, and an all-zero F -------------


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    problem = two_view_problem(20, seed=12)
    x1, x2, F = problem.x1, problem.x2, problem.F
    zero = np.zeros((3, 3))
    cases = [
        (fm.normalize_points, (as_strings(x1),), "x", "x as numeric strings"),
        (fm.normalize_points, (x1 + 1j,), "x", "x of complex numbers"),
        (fm.estimate_fundamental_matrix, (as_strings(x1).tolist(), x2), "x1", "x1 as strings"),
        (fm.estimate_fundamental_matrix, (x1, x2 + 0.5j), "x2", "x2 of complex numbers"),
        (fm.epipolar_lines, (zero, x1), "F", "an all-zero F"),
        (fm.epipolar_lines, (as_strings(F), x1), "F", "F as numeric strings"),
        (fm.epipolar_lines, (F, x1 - 2j), "x1", "x1 of complex numbers"),
        (fm.sampson_distance, (zero, x1, x2), "F", "an all-zero F"),
        (fm.sampson_distance, (F + 1j, x1, x2), "F", "F of complex numbers"),
        (fm.sampson_distance, (F, x1, as_strings(x2)), "x2", "x2 as numeric strings"),
    ]
    for function, args, name, case in cases:
        expect_refusal(function, *args, name=name, case=case)
