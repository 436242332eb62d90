"""Module 5: nonlinear triangulation.

Tests for course/sfm/nonlinear_triangulation.py on synthetic two-view problems with known
cameras and points: exact recovery on noise-free pixels, the least-squares optimum and the
noise floor on noisy ones, no point made worse, starts behind a camera, and bad input.
The linear starts are computed here (a private DLT), never with the student's module 4,
and errors are measured with the grader's own projection.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import project
from data_synthetic.scenes import case_rng, two_view_problem

from .common import as_array, as_strings, describe, expect_refusal

nt = exercise("sfm.nonlinear_triangulation")
points = pytest.mark.points


def dlt(problem) -> np.ndarray:
    """The grader's own linear triangulation (H&Z sec. 12.2), vectorised over points."""
    Ps = [
        problem.K1 @ problem.R1 @ np.hstack([np.eye(3), -problem.C1[:, None]]),
        problem.K2 @ problem.R2 @ np.hstack([np.eye(3), -problem.C2[:, None]]),
    ]
    rows = []
    for P, x in zip(Ps, (problem.x1, problem.x2), strict=True):
        rows += [x[:, :1] * P[2] - P[0], x[:, 1:] * P[2] - P[1]]
    _, _, Vt = np.linalg.svd(np.stack(rows, axis=1))
    return Vt[:, -1, :3] / Vt[:, -1, 3:]


def view_errors(problem, X) -> tuple[np.ndarray, np.ndarray]:
    """Squared reprojection errors (N,) of X in views 1 and 2, in px^2."""
    e1 = np.sum((project(problem.K1, problem.C1, problem.R1, X) - problem.x1) ** 2, axis=1)
    e2 = np.sum((project(problem.K2, problem.C2, problem.R2, X) - problem.x2) ** 2, axis=1)
    return e1, e2


def refine(problem, X0, x1=None, x2=None) -> np.ndarray:
    p = problem
    x1 = p.x1 if x1 is None else x1
    x2 = p.x2 if x2 is None else x2
    X = nt.nonlinear_triangulation(p.K1, p.C1, p.R1, p.C2, p.R2, x1, x2, X0)
    return as_array(X, "X", (len(X0), 3))


def subset(problem, index):
    """The problem restricted to the points ``index``."""
    return replace(
        problem,
        X=problem.X[index],
        x1=problem.x1[index],
        x2=problem.x2[index],
        x1_true=problem.x1_true[index],
        x2_true=problem.x2_true[index],
        is_outlier=problem.is_outlier[index],
    )


def first_step_uphill(problem, X0) -> bool:
    """Whether one iteration (max_iters=1) from X0 moves most of the points it moves in a
    direction that raises their error: the grader's central difference of its own
    reprojection error along the step."""
    p = problem
    X1 = nt.nonlinear_triangulation(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2, X0, max_iters=1)
    d = as_array(X1, "X", X0.shape) - X0
    moved = np.all(np.isfinite(d), axis=1) & np.any(d != 0, axis=1)
    if not moved.any():
        return False
    u = d[moved] / np.linalg.norm(d[moved], axis=1, keepdims=True)
    h = 1e-6 * np.linalg.norm(X0[moved] - problem.C1, axis=1, keepdims=True)
    part = subset(problem, moved)
    slope = sum(view_errors(part, X0[moved] + h * u)) - sum(view_errors(part, X0[moved] - h * u))
    return bool(np.mean(slope > 0) >= 0.9)


def diagnose(problem, X0, X) -> str:
    """What the grader can tell about X, the student's refinement of X0 (not the true
    point): each hint is given only when the grader sees its symptom."""
    e1, e2 = view_errors(problem, X)
    s1, s2 = view_errors(problem, X0)
    if np.allclose(X, X0, rtol=1e-12, atol=0.0):
        return (
            "X is X0 unchanged: no step was taken. The step -(J^T J + lambda D)^-1 J^T r, "
            "with r = projection - observation and J = dr/dX, lowers the error; with a sign "
            "error in J or r every step goes uphill and none is accepted"
        )
    for fitted, other, (a, b) in ((e1, e2, (1, 2)), (e2, e1, (2, 1))):
        exact = np.median(fitted) <= 1e-6 * min(np.median(other), np.median(s1 + s2))
        if exact:
            return (
                f"view {a} is fitted exactly but view {b} is not: minimise the error in both views"
            )
    # A point that ends 1000 times as far from camera 1 as it started ran off along its
    # ray (its error there can be a little lower than at a far start): as bad as worse.
    with np.errstate(invalid="ignore", over="ignore"):
        ratio = np.linalg.norm(X - problem.C1, axis=1) / np.linalg.norm(X0 - problem.C1, axis=1)
    ran_off = ~np.all(np.isfinite(X), axis=1) | ~(ratio <= 1e3)
    worse = ran_off | (e1 + e2 > (s1 + s2) * (1 + 1e-9) + 1e-12)
    if worse.any() and first_step_uphill(problem, X0):
        return (
            "its first step (max_iters=1) moves the points uphill from X0, along +J^T r: "
            "check the signs of J and r, with r = projection - observation and J = dr/dX"
        )
    if worse.any():
        off = ""
        if ran_off.any():
            off = f" or ran off to {np.nanmax(ratio):.2g} times their start's distance"
        return (
            f"{worse.sum()} of {len(X)} points end with a larger reprojection error than they "
            f"started with{off}: accept a step only for the points whose error it lowers"
        )
    again = as_array(
        nt.nonlinear_triangulation(
            problem.K1, problem.C1, problem.R1, problem.C2, problem.R2, problem.x1, problem.x2, X
        ),
        "X",
        X.shape,
    )
    moved = np.linalg.norm(again - X, axis=1) / np.linalg.norm(X - problem.C1, axis=1)
    if moved.max() > 1e-6:
        return (
            "not converged: a second call, started from the X it returned, moves the points by "
            f"up to {moved.max():.2e} of their depth (error {np.sum(e1 + e2):.8g} -> "
            f"{np.sum(sum(view_errors(problem, again))):.8g} px^2): iterate until the step is "
            "negligible"
        )
    return "X is not the point of least squared reprojection error in both views"


def relative_error(problem, X) -> np.ndarray:
    """Distance (N,) of X from the true points, relative to their distance from camera 1."""
    scale = np.linalg.norm(problem.X - problem.C1, axis=1)
    return np.linalg.norm(X - problem.X, axis=1) / scale


def held_back(problem, X0, X, failed) -> str:
    """The hint for points of a batch (noise-free) that missed the truth: when each of
    them, refined alone, reaches it, the others held it back; else what diagnose sees."""
    index = np.flatnonzero(failed)[:20]
    alone = np.array([refine(subset(problem, [i]), X0[[i]])[0] for i in index])
    if relative_error(subset(problem, index), alone).max() <= 1e-6:
        return (
            "refined alone, each of these points reaches the truth, so the others hold it back: "
            "damp and accept the steps point by point (Levenberg-Marquardt with a lambda per "
            "point)"
        )
    return diagnose(subset(problem, failed), X0[failed], X[failed])


def check_exact(problem, X0, case: str) -> None:
    X = refine(problem, X0)
    error = relative_error(problem, X)
    if not error.max() <= 1e-6:
        raise GradingFailure(
            f"{case}: X is off the true points by {describe(error)} (relative to their "
            f"distance from camera 1; expected <= 1e-6): {diagnose(problem, X0, X)}"
        )


@points(3)
def test_recovers_the_true_points_from_a_perturbed_start():
    # On noise-free pixels the true point has zero reprojection error, the global minimum.
    for seed in (0, 1):
        problem = two_view_problem(100, seed=seed)
        X0 = problem.X + case_rng(seed).normal(0.0, 0.05, problem.X.shape)
        check_exact(problem, X0, f"noise-free pixels, X0 = truth + 5 cm (seed {seed})")


@points(2)
def test_converges_from_a_distant_start():
    # Starts 0.4 units (~7% of the depth, tens of px) off: Gauss-Newton needs several
    # iterations, so this fails when the loop stops early.
    problem = two_view_problem(100, seed=2)
    X0 = problem.X + case_rng(2).normal(0.0, 0.4, problem.X.shape)
    check_exact(problem, X0, "noise-free pixels, X0 = truth + 0.4 units")


@points(2)
def test_reaches_the_noise_floor_from_a_poor_start():
    # 1 px noise: at the optimum, 4 residuals minus 3 fitted unknowns leave a sum of
    # squared errors ~ sigma^2 chi^2(1) per point, mean 1 px^2. Its mean over 300 points
    # has std sqrt(2 / 300) = 0.08, so we accept 0.6 to 1.4 px^2 (5 std). The start
    # (truth + 5 cm) is ~10 px off in each view.
    problem = two_view_problem(300, noise_px=1.0, seed=3)
    X0 = problem.X + case_rng(3).normal(0.0, 0.05, problem.X.shape)
    X = refine(problem, X0)
    e1, e2 = view_errors(problem, X)
    s1, s2 = view_errors(problem, X0)
    mean = np.mean(e1 + e2)
    if not 0.6 <= mean <= 1.4:
        raise GradingFailure(
            f"1 px noise, start {np.mean(s1 + s2):.3g} px^2: the mean squared reprojection "
            f"error (both views) after refinement is {mean:.3g} px^2, expected about 1 px^2 "
            f"(view 1: {np.mean(e1):.3g}, view 2: {np.mean(e2):.3g}): "
            f"{diagnose(problem, X0, X)}"
        )


@points(2)
def test_never_raises_a_points_error():
    # Each point is its own least-squares problem: a step that lowers the total error can
    # still raise some points' errors, so steps are accepted (and damped) point by point.
    problem = two_view_problem(300, noise_px=1.0, seed=4)
    rng = case_rng(4)
    X_lin = dlt(problem)
    for case, X0 in (
        ("the linear (DLT) start", X_lin),
        ("starts up to 0.5 units off", X_lin + rng.normal(0.0, 0.2, X_lin.shape)),
    ):
        X = refine(problem, X0)
        before, after = (sum(view_errors(problem, Y)) for Y in (X0, X))
        worse = after > before * (1 + 1e-9) + 1e-12
        if worse.any():
            i = np.flatnonzero(worse)[0]
            raise GradingFailure(
                f"from {case}, the reprojection error of point {i} went from {before[i]:.4g} "
                f"to {after[i]:.4g} px^2: {diagnose(problem, X0, X)}"
            )
        if not np.sum(after) < np.sum(before):
            raise GradingFailure(
                f"from {case}, the total reprojection error did not go down "
                f"({np.sum(before):.6g} -> {np.sum(after):.6g} px^2): {diagnose(problem, X0, X)}"
            )


@points(3)
def test_reaches_the_least_squares_optimum():
    # The grader's own high-accuracy Levenberg-Marquardt, point by point, from the same
    # starts. Near the minimum the cost is flat, so the points are compared to 1e-6 of
    # their depth and the costs to 1e-6 relative.
    problem = two_view_problem(8, noise_px=1.0, seed=5)
    X0 = dlt(problem) + case_rng(5).normal(0.0, 0.03, (8, 3))
    X = refine(problem, X0)
    cost = sum(view_errors(problem, X))
    for i in range(len(X0)):  # the reference optimum, one point at a time

        def residuals(Y, i=i):
            return np.concatenate(
                [
                    project(problem.K1, problem.C1, problem.R1, Y[None])[0] - problem.x1[i],
                    project(problem.K2, problem.C2, problem.R2, Y[None])[0] - problem.x2[i],
                ]
            )

        best = least_squares(residuals, X0[i], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        optimum = 2 * best.cost
        distance = np.linalg.norm(X[i] - best.x) / np.linalg.norm(best.x - problem.C1)
        if cost[i] > optimum * (1 + 1e-6) + 1e-12 or distance > 1e-6:
            raise GradingFailure(
                f"point {i} (1 px noise): reprojection error {cost[i]:.8g} px^2 at X, but the "
                f"least-squares optimum is {optimum:.8g} px^2, {distance:.2e} of the depth "
                f"away: {diagnose(problem, X0, X)}"
            )


@points(2)
def test_far_starts_do_not_hold_back_the_others():
    # Half the starts are 3 to 30 times as far from camera 1 as the truth (as a DLT gives
    # for points near infinity): their first Gauss-Newton steps overshoot. Damping and
    # step acceptance per point let every point converge; one damping factor for the
    # whole batch stalls the far ones (or the near ones).
    problem = two_view_problem(100, seed=8)
    rng = case_rng(8)
    X0 = problem.X + rng.normal(0.0, 0.05, problem.X.shape)
    far = np.arange(100) % 2 == 0
    X0[far] = problem.C1 + (X0[far] - problem.C1) * rng.uniform(3.0, 30.0, (50, 1))
    X = refine(problem, X0)
    error = relative_error(problem, X)
    if not np.all(np.isfinite(error)) or error.max() > 1e-6:
        raise GradingFailure(
            "noise-free pixels, 50 starts near the truth and 50 far along the ray of camera 1: "
            f"the far points are off the truth by {describe(error[far])}, the near ones by "
            f"{describe(error[~far])} (relative, expected <= 1e-6): "
            f"{held_back(problem, X0, X, error > 1e-6)}"
        )


@points(1)
def test_a_start_behind_a_camera_is_refined_not_rejected():
    # The DLT puts points near infinity behind a camera now and then; the pipeline refines
    # every point and tests cheirality afterwards (module 4). X0 mirrored through camera
    # 1's centre is behind it and projects to the same pixel in image 1.
    problem = two_view_problem(20, seed=6)
    X0 = problem.X + case_rng(6).normal(0.0, 0.05, problem.X.shape)
    behind = np.arange(20) < 3
    X0[behind] = 2 * problem.C1 - problem.X[behind]
    try:
        X = refine(problem, X0)
    except ValueError as error:
        raise GradingFailure(
            f"nonlinear_triangulation raised {type(error).__name__} ({error}) for starts behind "
            "camera 1; refine them like the others and leave the cheirality test to the caller"
        ) from None
    before, after = (sum(view_errors(problem, Y)) for Y in (X0, X))
    if not np.all(after[behind] <= before[behind] * (1 + 1e-9) + 1e-12):
        raise GradingFailure(
            "the 3 starts behind camera 1 end with NaN or a larger reprojection error: "
            f"{diagnose(subset(problem, behind), X0[behind], X[behind])}"
        )
    error = relative_error(problem, X)
    if not np.all(error[~behind] <= 1e-6):
        raise GradingFailure(
            "with 3 starts behind camera 1 in the batch, the other 17 (noise-free) points are "
            f"off the truth by {describe(error[~behind])} (relative, expected <= 1e-6): "
            f"{held_back(problem, X0, X, ~behind & (error > 1e-6))}"
        )


@points(1)
def test_bad_input():
    p = two_view_problem(10, seed=7)
    f = nt.nonlinear_triangulation
    args = [p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2, p.X]
    for position, value, case in (
        (5, np.hstack([p.x1, np.ones((10, 1))]), "x1 of shape (10, 3)"),
        (6, p.x2[:9], "x1 (10 rows), x2 (9 rows)"),
        (7, p.X[:9], "x1 (10 rows), X0 (9 rows)"),
        (7, np.where(np.arange(10)[:, None] == 4, np.nan, p.X), "a NaN in X0"),
        (0, p.K1[:2], "K of shape (2, 3)"),
        (1, p.C1[:2], "C1 of shape (2,)"),
    ):
        bad = list(args)
        bad[position] = value
        expect_value_error(f, *bad, case=case)


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    p = two_view_problem(10, seed=46)
    f = nt.nonlinear_triangulation
    names = ("K", "C1", "R1", "C2", "R2", "x1", "x2", "X0")
    args = dict(zip(names, (p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2, dlt(p)), strict=True))
    last_row_2 = p.K1.copy()
    last_row_2[2, 2] = 2.0
    rank_2 = p.K1.copy()
    rank_2[1] = p.K1[0]
    zero = np.zeros((3, 3))
    cases = [
        ({"K": zero}, "K", "an all-zero K"),
        ({"K": last_row_2}, "K", "a K with last row (0, 0, 2)"),
        ({"K": rank_2}, "K", "a singular K with last row (0, 0, 1)"),
        ({"R1": zero}, "R1", "an all-zero R1"),
        ({"R2": zero}, "R2", "an all-zero R2"),
        ({"K": as_strings(p.K1)}, "K", "K as numeric strings"),
        ({"C2": p.C2 + 1j}, "C2", "C2 of complex numbers"),
        ({"x1": as_strings(p.x1).tolist()}, "x1", "x1 as strings"),
        ({"X0": as_strings(args["X0"])}, "X0", "X0 as numeric strings"),
        ({"max_iters": 0}, "max_iters", "max_iters=0"),
        ({"max_iters": -3}, "max_iters", "max_iters=-3"),
        ({"max_iters": 2.5}, "max_iters", "max_iters=2.5"),
        ({"max_iters": 10.0}, "max_iters", "max_iters=10.0 (a float)"),
        ({"max_iters": True}, "max_iters", "max_iters=True"),
    ]
    for changes, name, case in cases:
        expect_refusal(f, name=name, case=case, **{**args, **changes})
