"""Module 4: triangulation.

Tests for course/sfm/triangulation.py: the DLT on noise-free and noisy matches of
synthetic two-view problems (and points behind a camera), and the cheirality check that
picks the one physically possible pose among the four of the essential matrix.
"""

import numpy as np
import pytest

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import depth, project, projection_matrix, rotation_from_quaternion
from data_synthetic.scenes import case_rng, random_pixels, two_view_problem

from .common import as_array, as_strings, describe, expect_refusal

triangulation = exercise("sfm.triangulation")
points = pytest.mark.points

SEEDS = (0, 1, 2, 3)
ORIGIN, IDENTITY = np.zeros(3), np.eye(3)


def triangulate(K, C1, R1, C2, R2, x1, x2) -> np.ndarray:
    X = triangulation.linear_triangulation(K, C1, R1, C2, R2, x1, x2)
    return as_array(X, "X", (len(x1), 3))


def grader_triangulation(K, C1, R1, C2, R2, x1, x2) -> np.ndarray:
    """The grader's own DLT (H&Z sec. 12.2), to build the cases of disambiguate_camera_pose."""
    return dlt(projection_matrix(K, C1, R1), projection_matrix(K, C2, R2), x1, x2)


EQUATIONS = (
    "u equation of view 1",
    "v equation of view 1",
    "u equation of view 2",
    "v equation of view 2",
)


def dlt(P1, P2, x1, x2, drop: int | None = None, unit_rows: bool = True) -> np.ndarray:
    """The DLT with the cameras P1, P2 (3, 4); ``drop`` leaves out one of the EQUATIONS.
    With ``unit_rows`` each row of A is scaled to unit norm (it matters only where the
    equations do not meet exactly, e.g. with wrong cameras)."""
    rows = []
    for P, x in ((P1, x1), (P2, x2)):
        rows += [x[:, :1] * P[2] - P[0], x[:, 1:] * P[2] - P[1]]
    if drop is not None:
        del rows[drop]
    A = np.stack(rows, axis=1)
    if unit_rows:
        A /= np.linalg.norm(A, axis=2, keepdims=True)
    X_h = np.linalg.svd(A)[2][:, -1]
    return X_h[:, :3] / X_h[:, 3:]


def dropped_equation(X, K, C1, R1, C2, R2, x1, x2) -> str:
    """', the v equation of view 2 is missing' (say) when X is the DLT without that
    equation (three equations still meet exactly at a noise-free point), else ''."""
    P1, P2 = projection_matrix(K, C1, R1), projection_matrix(K, C2, R2)
    scale = np.linalg.norm(X - C1, axis=1).max()
    for k, name in enumerate(EQUATIONS):
        if np.linalg.norm(X - dlt(P1, P2, x1, x2, drop=k), axis=1).max() <= 1e-6 * scale:
            return f": this is the DLT on three equations, the {name} is missing"
    return ""


def relative_scene(problem):
    """(K, C, R, X): camera 2 and the points in camera 1's frame (C = 0, R = I), |C| = 1."""
    scale = np.linalg.norm(problem.C2 - problem.C1)
    C = problem.R1 @ (problem.C2 - problem.C1) / scale
    R = problem.R2 @ problem.R1.T
    X = (problem.X - problem.C1) @ problem.R1.T / scale
    return problem.K1, C, R, X


def four_candidates(C, R) -> tuple[np.ndarray, np.ndarray]:
    """The four poses an essential matrix allows, built from the truth: the true (C, R),
    the baseline reversed (-C, R), and the twisted pair (+-C, R_pi R), R_pi the rotation by
    180 degrees about the baseline t = -R C (H&Z sec. 9.6.3). Index 0 is the true pose."""
    t = -R @ C / np.linalg.norm(C)
    twisted = (2.0 * np.outer(t, t) - np.eye(3)) @ R
    return np.array([C, -C, C, -C]), np.array([R, R, twisted, twisted])


def candidate_reconstructions(seed: int):
    """The four poses of a two-view problem's E and the grader's points under each:
    ``(Cs (4, 3), Rs (4, 3, 3), Xs (4, N, 3))``."""
    K, C, R, X = relative_scene(two_view_problem(20, seed=seed))
    Cs, Rs = four_candidates(C, R)
    x1, x2 = project(K, ORIGIN, IDENTITY, X), project(K, C, R, X)
    Xs = np.stack(
        [
            grader_triangulation(K, ORIGIN, IDENTITY, c, r, x1, x2)
            for c, r in zip(Cs, Rs, strict=True)
        ]
    )
    return Cs, Rs, Xs


def depths(Cs, Rs, Xs) -> tuple[np.ndarray, np.ndarray]:
    """(M, N) depths of the points of each candidate in camera 1 (at the origin) and 2."""
    d1 = np.asarray(Xs)[..., 2]
    d2 = np.stack([depth(C, R, X) for C, R, X in zip(Cs, Rs, Xs, strict=True)])
    return d1, d2


def disambiguate(Cs, Rs, Xs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    result = triangulation.disambiguate_camera_pose(Cs, Rs, Xs)
    if not isinstance(result, tuple) or len(result) != 3:
        raise GradingFailure("disambiguate_camera_pose should return a triple (C, R, X)")
    n = np.asarray(Xs[0]).shape[0]
    C = as_array(result[0], "C", (3,))
    R = as_array(result[1], "R", (3, 3))
    X = np.asarray(result[2])
    if X.shape != (n, 3):
        raise GradingFailure(
            f"X should have shape ({n}, 3), got {X.shape}: return all the points of the chosen "
            "candidate, in the order of the correspondences"
        )
    return C, R, X


def chosen_index(Cs, Rs, C, R) -> int | None:
    """Which candidate (C, R) is, or None."""
    for k in range(len(Cs)):
        if np.allclose(Cs[k], C, atol=1e-12) and np.allclose(Rs[k], R, atol=1e-12):
            return k
    return None


# --- linear_triangulation -----------------------------------------------------------------


@points(3)
def test_exact_on_noise_free_matches():
    for seed in SEEDS:
        p = two_view_problem(100, seed=seed)
        X = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
        scale = np.linalg.norm(p.X - p.C1, axis=1).max()  # the distance of the scene
        error = np.linalg.norm(X - p.X, axis=1) / scale
        if error.max() <= 1e-6:
            continue
        e1 = np.linalg.norm(project(p.K1, p.C1, p.R1, X) - p.x1, axis=1)
        e2 = np.linalg.norm(project(p.K2, p.C2, p.R2, X) - p.x2, axis=1)
        X_h = np.hstack([p.X, np.ones((len(p.X), 1))])
        X_h /= np.linalg.norm(X_h, axis=1, keepdims=True)
        # What P = K [R | C] gives (the centre taken for the translation t = -R C), with the
        # rows of A as they come or scaled to unit norm: these rays do not meet exactly.
        P1_t = p.K1 @ np.hstack([p.R1, p.C1[:, None]])
        P2_t = p.K2 @ np.hstack([p.R2, p.C2[:, None]])
        with_t = [dlt(P1_t, P2_t, p.x1, p.x2, unit_rows=unit) for unit in (True, False)]
        reprojected = f"; they reproject {describe(e1)} px from x1 and {describe(e2)} px from x2"
        if np.allclose(np.abs(X), np.abs(X_h[:, :3]), atol=1e-6):
            hint = ": divide the homogeneous solution (a unit 4-vector) by its 4th coordinate"
        elif any(np.linalg.norm(X - Y, axis=1).max() <= 1e-6 * scale for Y in with_t):
            hint = (
                f"{reprojected}: these are the points of P = K [R | C], with the centre C taken "
                "for the translation; P = K R [I | -C] (the translation is t = -R C)"
            )
        else:
            hint = (
                f"{reprojected}: each view gives u p3.X - p1.X = 0 and v p3.X - p2.X = 0 with "
                "P = K R [I | -C]"
            )
        raise GradingFailure(
            f"seed {seed}: 100 noise-free matches triangulate {describe(error)} (relative to the "
            f"scene's distance) from the true points, expected below 1e-6{hint}"
        )


@points(1)
def test_one_match_and_the_order_of_matches():
    p = two_view_problem(30, seed=4)
    one = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1[:1], p.x2[:1])
    if not np.allclose(one, p.X[:1], rtol=1e-6, atol=1e-6):
        raise GradingFailure(f"one match triangulates to {one[0]}, expected {p.X[0]}")
    order = case_rng(0).permutation(30)
    X = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
    X_shuffled = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1[order], p.x2[order])
    if not np.allclose(X_shuffled, X[order], rtol=1e-9, atol=1e-9):
        raise GradingFailure("shuffling the matches did not shuffle the points alike")


@points(3)
def test_accuracy_on_noisy_matches():
    # With Gaussian pixel noise of std sigma, the optimal triangulation's error e has,
    # to first order, the covariance sigma^2 (J^T J)^-1, J (4, 3) the Jacobian of the two
    # projections at the true point; so e^T (J^T J / sigma^2) e is chi-square with 3
    # degrees of freedom, of mean 3. The DLT is close to optimal on these well-conditioned
    # views (its mean is 2.7 to 3.3 over 60 such sets of problems). Over 3 x 150 points the
    # mean of chi-square(3) has a standard deviation of sqrt(6 / 450) = 0.12, so we allow
    # 3.5, 4 standard deviations above 3; dropping one of the four equations gives about 4.
    sigma = 1.0
    scores, hint = [], ""
    for seed in range(3):
        p = two_view_problem(150, noise_px=sigma, seed=200 + seed)
        X = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
        hint = hint or dropped_equation(X, p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
        J = np.concatenate(
            [
                projection_jacobian(p.K1, p.C1, p.R1, p.X),
                projection_jacobian(p.K2, p.C2, p.R2, p.X),
            ],
            axis=1,
        )
        information = np.einsum("nki,nkj->nij", J, J) / sigma**2
        e = X - p.X
        scores.append(np.einsum("ni,nij,nj->n", e, information, e))
    mean = float(np.mean(scores))
    if not mean <= 3.5:
        raise GradingFailure(
            f"with {sigma} px noise the points are too far from the truth: the mean "
            f"normalised squared error e^T (J^T J / sigma^2) e is {mean:.3g}, expected about 3 "
            f"(the optimum) and below 3.5{hint}"
        )


def projection_jacobian(K, C, R, X, step=1e-6) -> np.ndarray:
    """(N, 2, 3): d project(K, C, R, X) / dX by central differences."""
    columns = [
        (project(K, C, R, X + step * e) - project(K, C, R, X - step * e)) / (2 * step)
        for e in np.eye(3)
    ]
    return np.stack(columns, axis=2)


@points(2)
def test_points_behind_the_cameras_are_not_moved_in_front():
    # With the baseline reversed, (-C, R), the same pixels are explained by -X: camera 1
    # sees K (-X) ~ K X and camera 2 K R (-X + C) ~ K R (X - C). The DLT must return -X,
    # behind both cameras, for the cheirality check to reject this candidate.
    for seed in SEEDS[:2]:
        K, C, R, X_true = relative_scene(two_view_problem(50, noise_px=0.0, seed=seed))
        x1, x2 = project(K, ORIGIN, IDENTITY, X_true), project(K, C, R, X_true)
        X = triangulate(K, ORIGIN, IDENTITY, -C, R, x1, x2)
        error = np.linalg.norm(X + X_true, axis=1).max() / np.linalg.norm(X_true, axis=1).max()
        if error <= 1e-6:
            continue
        if np.allclose(X, X_true, rtol=1e-5, atol=1e-5):
            hint = (
                ": it returned +X, in front of both cameras; a point behind a camera must be "
                "returned where it is, not flipped"
            )
        else:
            hint = ""
        raise GradingFailure(
            f"seed {seed}: with camera 2 at -C the points should triangulate to -X (depths "
            f"{describe(-X_true[:, 2])}), got depths {describe(X[:, 2])} in camera 1{hint}"
        )


@points(1)
def test_both_views_play_the_same_role():
    p = two_view_problem(40, noise_px=1.0, seed=5)
    X = triangulate(p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
    X_swapped = triangulate(p.K1, p.C2, p.R2, p.C1, p.R1, p.x2, p.x1)
    scale = np.linalg.norm(p.X - p.C1, axis=1).max()
    difference = np.linalg.norm(X - X_swapped, axis=1).max() / scale
    if difference > 1e-6:
        hint = dropped_equation(X, p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2)
        raise GradingFailure(
            f"swapping the two cameras (and x1, x2) moved the noisy points by up to "
            f"{difference:.2e} of the scene's distance: both views must play the same role"
            f"{hint}"
        )


@points(2)
def test_linear_triangulation_bad_input():
    p = two_view_problem(10, seed=6)
    f = triangulation.linear_triangulation
    K, C1, R1, C2, R2, x1, x2 = p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2
    expect_value_error(f, K, C1, R1, C2, R2, x1, x2[:9], case="x1 with 10 rows and x2 with 9")
    expect_value_error(f, K, C1, R1, C2, R2, np.hstack([x1, x1[:, :1]]), x2, case="x1 (10, 3)")
    expect_value_error(f, K, C1[:2], R1, C2, R2, x1, x2, case="C1 of shape (2,)")
    expect_value_error(f, K, C1, R1, C2, R2[:, :2], x1, x2, case="R2 of shape (3, 2)")
    with_nan = x2.copy()
    with_nan[4, 1] = np.nan
    expect_value_error(f, K, C1, R1, C2, R2, x1, with_nan, case="a NaN in x2")
    singular = K.copy()
    singular[2] = 0.0
    expect_value_error(f, singular, C1, R1, C2, R2, x1, x2, case="a K with last row 0")
    expect_value_error(f, K, C1, R1, C1.copy(), R2, x1, x2, case="C1 = C2 (no baseline)")
    expect_value_error(f, K, C1, R1, C2, R2, x1[:0], x2[:0], case="no matches")
    # Match 3 moved to the images of one direction d: its rays are parallel (X at infinity).
    d = p.X[3] - C1
    at_infinity1, at_infinity2 = x1.copy(), x2.copy()
    at_infinity1[3] = (K @ R1 @ d)[:2] / (K @ R1 @ d)[2]
    at_infinity2[3] = (K @ R2 @ d)[:2] / (K @ R2 @ d)[2]
    expect_value_error(
        f, K, C1, R1, C2, R2, at_infinity1, at_infinity2, case="a match with parallel rays"
    )


# --- disambiguate_camera_pose -------------------------------------------------------------


@points(3)
def test_picks_the_true_pose_among_the_four():
    for seed in SEEDS:
        p = two_view_problem(100, noise_px=1.0, seed=300 + seed)
        K, C, R, _ = relative_scene(p)
        Cs, Rs = four_candidates(C, R)
        order = case_rng(seed).permutation(4)  # the true pose anywhere
        Cs, Rs = Cs[order], Rs[order]
        Xs = [
            grader_triangulation(K, ORIGIN, IDENTITY, c, r, p.x1, p.x2)
            for c, r in zip(Cs, Rs, strict=True)
        ]
        true = int(np.flatnonzero(order == 0)[0])
        # As a list (4 arrays) for even seeds, as one (4, N, 3) array for odd ones.
        C_got, R_got, X_got = disambiguate(Cs, Rs, Xs if seed % 2 == 0 else np.stack(Xs))
        k = chosen_index(Cs, Rs, C_got, R_got)
        if k is None:
            raise GradingFailure(
                f"seed {seed}: the returned (C, R) is none of the four candidates; return "
                "Cs[k] and Rs[k] of the winner k"
            )
        d1, d2 = depths(Cs, Rs, Xs)
        both = np.sum((d1 > 0) & (d2 > 0), axis=1)
        if k != true:
            raise GradingFailure(
                f"seed {seed}: chose candidate {k}, but candidate {true} has the most points in "
                f"front of both cameras (counts per candidate: {both.tolist()})"
            )
        if not np.allclose(X_got, Xs[k], rtol=1e-12, atol=1e-12):
            raise GradingFailure(
                f"seed {seed}: X is not Xs[{k}], the points of the chosen candidate (all of "
                "them, in the order of the correspondences)"
            )


def one_sided_case(seed: int, camera: int):
    """A case where counting the points in front of ``camera`` (1 or 2) alone picks a
    twisted-pair candidate, while counting those in front of both picks the true pose.

    The twisted candidates put each point in front of one camera and behind the other:
    in front of camera 2 for the points on one side of the plane that bisects the
    baseline, of camera 1 for the others (H&Z sec. 9.6.3). We keep 60 true matches from
    the side where a twisted candidate T puts them in front of ``camera``, and add 12 wrong
    matches (random pixel pairs) whose rays meet behind both cameras under the true pose
    but in front of ``camera`` under T. So T has all 72 points in front of ``camera``, the
    true pose 60.
    """
    K, C, R, X = relative_scene(two_view_problem(300, seed=seed))
    Cs, Rs = four_candidates(C, R)
    x1, x2 = project(K, ORIGIN, IDENTITY, X), project(K, C, R, X)
    rng = case_rng(seed)
    w1, w2 = random_pixels(rng, 3000, (800, 600)), random_pixels(rng, 3000, (800, 600))
    true_w = grader_triangulation(K, ORIGIN, IDENTITY, C, R, w1, w2)
    behind_both = (true_w[:, 2] < 0) & (depth(C, R, true_w) < 0)
    for twisted in (2, 3):
        here = [
            grader_triangulation(K, ORIGIN, IDENTITY, Cs[twisted], Rs[twisted], a, b)
            for a, b in ((x1, x2), (w1, w2))
        ]
        fronts = [(Y[:, 2] > 0, depth(Cs[twisted], Rs[twisted], Y) > 0) for Y in here]
        # In front of `camera` only, under the twisted candidate.
        only = [f[camera - 1] & ~f[2 - camera] for f in fronts]
        good = np.flatnonzero(only[0])[:60]
        wrong = np.flatnonzero(only[1] & behind_both)[:12]
        if len(good) == 60 and len(wrong) == 12:
            break
    else:
        raise RuntimeError(f"seed {seed}: no one-sided case; pick another seed")
    m1 = np.vstack([x1[good], w1[wrong]])
    m2 = np.vstack([x2[good], w2[wrong]])
    Xs = np.stack(
        [
            grader_triangulation(K, ORIGIN, IDENTITY, c, r, m1, m2)
            for c, r in zip(Cs, Rs, strict=True)
        ]
    )
    # The candidates in a random order: (index of the true pose, index of T).
    order = rng.permutation(4)
    return (
        Cs[order],
        Rs[order],
        Xs[order],
        int(np.argmax(order == 0)),
        int(np.argmax(order == twisted)),
    )


@points(2)
@pytest.mark.parametrize("camera", [2, 1], ids=["camera_2_alone", "camera_1_alone"])
def test_cheirality_in_one_camera_is_not_enough(camera):
    for seed in (0, 1):
        Cs, Rs, Xs, true, twisted = one_sided_case(seed, camera)
        d1, d2 = depths(Cs, Rs, Xs)
        one = np.sum((d1 if camera == 1 else d2) > 0, axis=1)
        both = np.sum((d1 > 0) & (d2 > 0), axis=1)
        assert one[twisted] > one[true] and both[true] > np.max(np.delete(both, true)), (one, both)
        C, R, _ = disambiguate(Cs, Rs, Xs)
        k = chosen_index(Cs, Rs, C, R)
        if k == true:
            continue
        if k == twisted:
            other = "X_z > 0" if camera == 2 else "r3 (X - C) > 0"
            raise GradingFailure(
                f"seed {seed}: chose candidate {k}, with the most points in front of camera "
                f"{camera} ({one[k]} of {Xs.shape[1]}) but {both[k]} in front of both; the "
                f"true pose, candidate {true}, has {both[true]} in front of both. Cheirality "
                f"must hold in BOTH cameras: check camera {3 - camera} too ({other})"
            )
        raise GradingFailure(
            f"seed {seed}: chose candidate {k}; candidate {true} has the most points in front "
            f"of both cameras (counts per candidate: {both.tolist()})"
        )


@points(3)
def test_depth_is_r3_times_X_minus_C():
    # Random candidates (rotations far from I, centres far from 0) and random points, so
    # that every way of getting the depth wrong picks another candidate somewhere.
    rng = case_rng(4)
    wrong_rules = {
        "the depth in camera 2 taken as r3 . X (C not subtracted)": lambda C, R, X: (
            (X[:, 2] > 0) & (X @ R[2] > 0)
        ),
        "the depth in camera 2 taken with the third column of R (r3 is the third row, R[2])": (
            lambda C, R, X: (X[:, 2] > 0) & ((X - C) @ R[:, 2] > 0)
        ),
        "the depth in camera 2 taken as (R X + C)_z, C used as the translation (t = -R C)": (
            lambda C, R, X: (X[:, 2] > 0) & ((X @ R.T + C)[:, 2] > 0)
        ),
        "points counted in front of camera 1 only": lambda C, R, X: X[:, 2] > 0,
        "points counted in front of camera 2 only": lambda C, R, X: depth(C, R, X) > 0,
    }
    chosen, expected, predicted = [], [], {name: [] for name in wrong_rules}
    while len(chosen) < 25:
        Cs = rng.normal(0.0, 2.0, (4, 3))
        Rs = np.stack([rotation_from_quaternion(q) for q in rng.normal(size=(4, 4))])
        Xs = rng.normal(0.0, 2.0, (4, 40, 3)) + [0.0, 0.0, 1.5]
        d1, d2 = depths(Cs, Rs, Xs)
        both = np.sum((d1 > 0) & (d2 > 0), axis=1)
        if np.sum(both == both.max()) > 1:
            continue  # a tie: no right answer
        try:
            C, R, _ = disambiguate(Cs, Rs, Xs)
            chosen.append(chosen_index(Cs, Rs, C, R))
        except ValueError:  # e.g. a tie under a wrong rule
            chosen.append(-1)
        expected.append(int(np.argmax(both)))
        for name, rule in wrong_rules.items():
            counts = [np.sum(rule(c, r, X)) for c, r, X in zip(Cs, Rs, Xs, strict=True)]
            predicted[name].append(int(np.argmax(counts)))
    wrong = [i for i in range(25) if chosen[i] != expected[i]]
    if not wrong:
        return
    # The wrong rule that explains every choice made (raising ValueError at its ties).
    answered = [i for i in range(25) if chosen[i] != -1]
    hint = next(
        (
            f"this is what {name} gives"
            for name, guess in predicted.items()
            if all(guess[i] == chosen[i] for i in answered)
        ),
        "count the points with X_z > 0 and r3 (X - C) > 0",
    )
    k = wrong[0]
    what = "raised ValueError" if chosen[k] == -1 else f"chose {chosen[k]}"
    raise GradingFailure(
        f"in {len(wrong)} of 25 random cases the choice is not the candidate with the most "
        f"points in front of both cameras (e.g. case {k}: {what}, expected {expected[k]}): "
        f"{hint}"
    )


@points(2)
def test_disambiguate_bad_input_ties_and_degenerate_cases():
    f = triangulation.disambiguate_camera_pose
    Cs, Rs, Xs = candidate_reconstructions(seed=7)
    expect_value_error(f, Cs, Rs[:3], Xs, case="4 centres but 3 rotations")
    expect_value_error(f, Cs, Rs, Xs[:3], case="4 candidates but 3 point sets")
    expect_value_error(
        f, Cs, Rs, [Xs[0], Xs[1], Xs[2], Xs[3][:10]], case="point sets of 20, 20, 20 and 10 points"
    )
    expect_value_error(f, Cs, Rs, Xs[:, :, :2], case="Xs of shape (4, 20, 2)")
    with_nan = Xs.copy()
    with_nan[2, 5, 0] = np.nan
    expect_value_error(f, Cs, Rs, with_nan, case="a NaN in Xs")
    expect_value_error(f, Cs, Rs, Xs[:, :0], case="no points")
    # Every point behind camera 1 for every candidate: nothing decides.
    behind = Xs.copy()
    behind[..., 2] = -np.abs(behind[..., 2]) - 1.0
    expect_value_error(
        f, Cs, Rs, behind, case="no point in front of both cameras for any candidate"
    )
    # Candidates 0 and 2 each have one of their two points in front of both cameras.
    tie = np.full((4, 2, 3), [0.0, 0.0, -5.0])  # behind camera 1
    for k, point in ((0, 0), (2, 1)):
        tie[k, point] = point_in_front_of_both(Cs[k], Rs[k])
    expect_value_error(
        f, Cs, Rs, tie, case="candidates 0 and 2 tied with 1 point each in front of both cameras"
    )


def point_in_front_of_both(C, R) -> np.ndarray:
    """A point in front of camera 1 (at the origin) and of camera 2 (C, R)."""
    rng = case_rng(0)
    candidates = rng.normal(0.0, 5.0, (2000, 3))
    ok = (candidates[:, 2] > 0) & (depth(C, R, candidates) > 0)
    return candidates[np.argmax(ok)]


# --- both functions: values that are not real numbers, intrinsics, all-zero rotations --


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    p = two_view_problem(10, seed=44)
    K, C1, R1, C2, R2, x1, x2 = p.K1, p.C1, p.R1, p.C2, p.R2, p.x1, p.x2
    last_row_2 = K.copy()
    last_row_2[2, 2] = 2.0
    rank_2 = K.copy()
    rank_2[1] = K[0]
    zero = np.zeros((3, 3))
    f = triangulation.linear_triangulation
    cases = [
        ((zero, C1, R1, C2, R2, x1, x2), "K", "an all-zero K"),
        ((last_row_2, C1, R1, C2, R2, x1, x2), "K", "a K with last row (0, 0, 2)"),
        ((rank_2, C1, R1, C2, R2, x1, x2), "K", "a singular K with last row (0, 0, 1)"),
        ((K, C1, zero, C2, R2, x1, x2), "R1", "an all-zero R1"),
        ((K, C1, R1, C2, zero, x1, x2), "R2", "an all-zero R2"),
        ((as_strings(K), C1, R1, C2, R2, x1, x2), "K", "K as numeric strings"),
        ((K, as_strings(C1).tolist(), R1, C2, R2, x1, x2), "C1", "C1 as strings"),
        ((K, C1, R1, C2, R2 + 1j, x1, x2), "R2", "R2 of complex numbers"),
        ((K, C1, R1, C2, R2, x1 * (1 - 1j), x2), "x1", "x1 of complex numbers"),
        ((K, C1, R1, C2, R2, x1, as_strings(x2)), "x2", "x2 as numeric strings"),
    ]
    for args, name, case in cases:
        expect_refusal(f, *args, name=name, case=case)

    Cs, Rs, Xs = candidate_reconstructions(seed=45)
    zero_rotation = Rs.copy()
    zero_rotation[2] = 0.0
    f = triangulation.disambiguate_camera_pose
    cases = [
        ((Cs, zero_rotation, Xs), "Rs", "an all-zero rotation Rs[2]"),
        ((as_strings(Cs), Rs, Xs), "Cs", "Cs as numeric strings"),
        ((Cs, Rs + 1j, Xs), "Rs", "Rs of complex numbers"),
        ((Cs, Rs, as_strings(Xs)), "Xs", "Xs as numeric strings"),
    ]
    for args, name, case in cases:
        expect_refusal(f, *args, name=name, case=case)
