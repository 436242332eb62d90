"""Module 6: PnP.

Tests for course/sfm/pnp.py on synthetic 3D-2D correspondences with a known camera:
linear PnP exact on noise-free data and a rotation on noisy data, PnP RANSAC's inliers
(the threshold in pixels, points behind the camera, the refit), nonlinear PnP at the
least-squares optimum, and bad input. Errors are measured with the grader's own
projection, never with the student's functions.
"""

from dataclasses import dataclass
from functools import partial

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import depth, look_at, project, rotation_angle_deg
from data_synthetic.scenes import case_rng, multi_view_scene, place_outliers, random_intrinsics

from .common import as_array, as_strings, describe, expect_refusal

pnp = exercise("sfm.pnp")
points = pytest.mark.points

IMAGE_SIZE = (800, 600)


@dataclass
class PnPProblem:
    K: np.ndarray
    C: np.ndarray
    R: np.ndarray
    X: np.ndarray  # (N, 3) world points
    x: np.ndarray  # (N, 2) observed pixels (noise, outliers)
    x_true: np.ndarray  # (N, 2) true projections
    is_outlier: np.ndarray

    @property
    def scale(self) -> float:
        """The scene's size for relative errors: the camera's distance from the points."""
        return float(np.linalg.norm(self.C - self.X.mean(axis=0)))


def pnp_problem(n, *, noise_px=0.0, outlier_fraction=0.0, seed=0) -> PnPProblem:
    """One camera about 8 units from n points in a 4 x 4 x 4 box around the origin."""
    rng = case_rng(seed)
    K = random_intrinsics(rng, *IMAGE_SIZE)
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(-0.6, 0.6)
    C = 8.0 * np.array(
        [
            np.cos(azimuth) * np.cos(elevation),
            np.sin(azimuth) * np.cos(elevation),
            np.sin(elevation),
        ]
    )
    roll = Rotation.from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)]).as_matrix()
    R = roll @ look_at(C, rng.normal(0.0, 0.3, 3))
    X = rng.uniform(-2.0, 2.0, (20 * n + 100, 3))
    x_true = project(K, C, R, X)
    inside = np.all((x_true >= 8) & (x_true <= np.array(IMAGE_SIZE) - 9), axis=1)
    X, x_true = X[inside][:n], x_true[inside][:n]
    assert len(X) == n
    x = x_true + rng.normal(0.0, noise_px, x_true.shape) if noise_px else x_true.copy()
    is_outlier = np.zeros(n, dtype=bool)
    n_outliers = int(round(outlier_fraction * n))
    if n_outliers:
        index, pixels = place_outliers(
            rng,
            n_outliers,
            n,
            IMAGE_SIZE,
            lambda i, p: np.linalg.norm(p - x_true[i], axis=1),
            10.0,
        )
        x[index], is_outlier[index] = pixels, True
    return PnPProblem(K, C, R, X, x, x_true, is_outlier)


def as_pose(result, name: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(result, tuple) or len(result) != 2:
        raise GradingFailure(f"{name} should return a pair (C, R)")
    return as_array(result[0], "C", (3,)), as_array(result[1], "R", (3, 3))


def rotation_problem(R) -> str | None:
    """Why R is not a rotation, or None."""
    orthogonality = np.abs(R.T @ R - np.eye(3)).max()
    if orthogonality > 1e-9:
        return f"R is not a rotation: |R^T R - I| = {orthogonality:.2e}"
    if np.linalg.det(R) < 0:
        return (
            "R is not a rotation: det(R) = -1, a reflection (P is known up to sign: flip it "
            "so that the det of its 3x3 part is > 0 before R = U V^T)"
        )
    return None


def linear_rotation_problem(R) -> str | None:
    """rotation_problem, with the fix for a DLT's 3x3 part that is not orthonormal."""
    why = rotation_problem(R)
    if why is not None and "|R^T R - I|" in why:
        why += "; re-orthogonalise the 3x3 part of P by SVD (R = U V^T)"
    return why


def quaternion_problem(R) -> str | None:
    """Why the R of nonlinear_pnp is not a rotation, or None. The rotation formula of a
    quaternion q of squared length s != 1 gives R = (1 - s) I + s Q, Q a rotation; with
    b = 1 - s, (R - b I)^T (R - b I) = s^2 I is linear in b, so b is a least-squares fit."""
    why = rotation_problem(R)
    if why is None:
        return None
    E, D = R.T @ R - np.eye(3), R + R.T - 2 * np.eye(3)
    if np.linalg.norm(D) > 1e-12:
        b = float(np.sum(E * D) / np.sum(D * D))
        s = 1.0 - b
        Q = (R - b * np.eye(3)) / s if abs(s) > 1e-12 else np.zeros((3, 3))
        if np.abs(Q.T @ Q - np.eye(3)).max() <= 1e-9 and np.linalg.det(Q) > 0:
            return (
                f"{why}; R = (1 - s) I + s Q with Q a rotation and s = {s:.6g}: the rotation "
                "formula of a quaternion of squared length s, not 1: build R from q / |q|, in "
                "the residual and for the returned R"
            )
    return f"{why}: nonlinear_pnp must return a rotation"


def pose_mistake(problem, C, R, otherwise: str) -> str:
    """A hint at the likely mistake when (C, R) is not the true pose."""
    if (why := rotation_problem(R)) is not None:
        return why
    if np.allclose(R, problem.R.T, atol=1e-6) and not np.allclose(R, problem.R, atol=1e-6):
        return "R is the transpose of the true rotation: R maps world to camera"
    t = -problem.R @ problem.C
    if np.allclose(C, t, atol=1e-6 * problem.scale):
        return "C is the translation t = -R C: return the camera centre C = -R^T t"
    if np.allclose(C, -problem.C, atol=1e-6 * problem.scale):
        return "C has the wrong sign: C = -R^T t"
    # The DLT on raw pixels estimates K [R | t]: its R is the closest rotation to K R.
    U, _, Vt = np.linalg.svd(problem.K @ problem.R)
    if np.allclose(R, U @ Vt, atol=1e-6):
        return (
            "this is the pose the DLT gives on raw pixels (K [R | t] read off as [R | t]): "
            "normalise the pixels with K^-1 first"
        )
    ratio = np.linalg.norm(C) / np.linalg.norm(problem.C)
    parallel = np.linalg.norm(C / np.linalg.norm(C) - problem.C / np.linalg.norm(problem.C))
    if np.allclose(R, problem.R, atol=1e-6) and parallel < 1e-6 and abs(ratio - 1) > 1e-6:
        return (
            f"C is {ratio:.4g} times the true centre: divide t by the scale of [R | t] in P "
            "(the singular values of its 3x3 part)"
        )
    return otherwise() if callable(otherwise) else otherwise


def check_pose(problem, C, R, case: str, what=("R", "C"), otherwise="the pose is wrong"):
    """Fail unless (C, R) is the true pose; ``otherwise`` (a text, or a function giving
    it) is the hint when pose_mistake sees none of its mistakes."""
    R_error = np.abs(R - problem.R).max()
    C_error = np.linalg.norm(C - problem.C) / problem.scale
    if "R" in what and not R_error <= 1e-8:
        raise GradingFailure(
            f"{case}: R differs from the true rotation by {R_error:.2e} (largest entry, "
            f"expected <= 1e-8): {pose_mistake(problem, C, R, otherwise)}"
        )
    if "C" in what and not C_error <= 1e-6:
        raise GradingFailure(
            f"{case}: C is {C_error:.2e} of the scene's size from the true centre (expected "
            f"<= 1e-6): {pose_mistake(problem, C, R, otherwise)}"
        )


def true_projection_error_sq(problem, C, R) -> float:
    """sum_i |pi(C, R, X_i) - x_true_i|^2: how far the estimated pose moves the true
    projections. For the maximum-likelihood pose with Gaussian noise of std sigma it is
    sigma^2 chi^2(6) (6 unknowns), mean 6 sigma^2 whatever N."""
    return float(np.sum((project(problem.K, C, R, problem.X) - problem.x_true) ** 2))


def scene_views(seed: int):
    """(problem, camera) for every camera of a multi-view scene, with its own points."""
    scene = multi_view_scene(4, 200, seed=seed)
    for c in range(len(scene.Cs)):
        seen = scene.camera_idx == c
        X = scene.X[scene.point_idx[seen]]
        yield PnPProblem(
            scene.K,
            scene.Cs[c],
            scene.Rs[c],
            X,
            scene.uv[seen],
            scene.uv_true[seen],
            np.zeros(len(X), dtype=bool),
        )


# --- linear_pnp -----------------------------------------------------------------------


def linear(problem, subset=slice(None)):
    return as_pose(pnp.linear_pnp(problem.X[subset], problem.x[subset], problem.K), "linear_pnp")


@points(2)
def test_linear_pnp_rotation_exact_on_noise_free_data():
    for seed in (0, 1):
        for c, problem in enumerate(scene_views(seed)):
            for subset, label in ((slice(None), "all points"), (slice(0, 6), "6 points")):
                C, R = linear(problem, subset)
                check_pose(problem, C, R, f"scene {seed}, camera {c}, {label}", what=("R",))


@points(2)
def test_linear_pnp_centre_exact_on_noise_free_data():
    for seed in (0, 1):
        for c, problem in enumerate(scene_views(seed)):
            for subset, label in ((slice(None), "all points"), (slice(0, 6), "6 points")):
                C, R = linear(problem, subset)
                check_pose(problem, C, R, f"scene {seed}, camera {c}, {label}", what=("C",))


@points(2)
def test_linear_pnp_returns_a_rotation_on_noisy_data():
    # With noise the DLT's 3x3 block is only close to lambda R: it must be projected
    # onto the rotations (U V^T), with the overall sign fixed so that det(R) = +1.
    for seed in range(5):
        problem = pnp_problem(12, noise_px=2.0, seed=seed)
        _, R = linear(problem)
        why = linear_rotation_problem(R)
        if why is not None:
            raise GradingFailure(f"12 points with 2 px noise (seed {seed}): {why}")


@points(2)
def test_linear_pnp_accuracy_on_noisy_data():
    # 100 points, 1 px noise: the maximum-likelihood pose moves the true projections by
    # sigma^2 chi^2(6) px^2 in all (mean 6). The DLT fits a general 11-parameter camera and
    # then forces its 3x3 part onto the rotations, which costs accuracy: on these 10
    # problems it gives a mean of about 19 px^2 with t scaled by the mean singular value,
    # about 80 px^2 with the largest one (the course text's recipe, accepted). A pose read
    # off wrongly (a wrong scale, sign or singular vector) is far worse; we fail above 100.
    errors = []
    for seed in range(10):
        problem = pnp_problem(100, noise_px=1.0, seed=10 + seed)
        errors.append(true_projection_error_sq(problem, *linear(problem)))
    if np.mean(errors) > 100.0:
        raise GradingFailure(
            "100 points with 1 px noise: the estimated pose moves the true projections by "
            f"{describe(errors)} px^2 in all (over 10 problems), expected a mean below 100 "
            "(the optimum is about 6)"
        )


@points(1)
def test_linear_pnp_bad_input():
    problem = pnp_problem(20, seed=20)
    f = pnp.linear_pnp
    X, x, K = problem.X, problem.x, problem.K
    expect_value_error(f, X[:5], x[:5], K, case="5 correspondences")
    expect_value_error(f, X, x[:10], K, case="X (20 rows), x (10 rows)")
    expect_value_error(f, X[:, :2], x, K, case="X of shape (20, 2)")
    expect_value_error(f, X, np.where(np.arange(20)[:, None] == 3, np.nan, x), K, case="NaN in x")
    planar = X * [1.0, 1.0, 0.0]  # all on the plane z = 0
    expect_value_error(
        f, planar, project(K, problem.C, problem.R, planar), K, case="20 coplanar points"
    )


# --- pnp_ransac -----------------------------------------------------------------------


def inlier_rule_mistake(problem, C, R, inliers, threshold) -> str | None:
    """The mistake in the inlier test, when a wrong rule explains the returned inliers
    under the returned pose (the grader's projection) better than the right one: points
    in front of the camera with a Euclidean reprojection error within the threshold."""
    with np.errstate(divide="ignore", invalid="ignore"):
        d = project(problem.K, C, R, problem.X) - problem.x
    e = np.linalg.norm(d, axis=1)
    front = depth(C, R, problem.X) > 0
    rules = {
        "": front & (e <= threshold),
        "squared": front & (e**2 <= threshold),
        "coordinate": front & (np.abs(d).max(axis=1) <= threshold),
        "cheirality": e <= threshold,
    }
    misses = {rule: int(np.sum(mask != inliers)) for rule, mask in rules.items()}
    best = min(misses, key=misses.get)  # the right rule wins a tie
    if not best or misses[best] >= misses[""] or misses[best] > max(2, 0.01 * len(inliers)):
        return None
    return {
        "squared": (
            "the inliers are those whose squared error is within the threshold, as a threshold "
            f"on the squared error ({threshold:g} then keeps errors up to "
            f"{np.sqrt(threshold):.3g} px): compare |pi(X) - x| itself with it"
        ),
        "coordinate": (
            "the inliers are those with |du| and |dv| within the threshold, as a threshold on "
            "each coordinate on its own: compare the Euclidean error |pi(X) - x| with it"
        ),
        "cheirality": (
            "points behind the camera are counted as inliers: a point with depth "
            "r3 (X - C) <= 0 is an outlier whatever its reprojection error"
        ),
    }[best]


def linear_pnp_mistake(problem, truth) -> str | None:
    """What is wrong with the student's linear_pnp on the true inliers ``truth``, or None."""
    X, x, x_true = problem.X[truth], problem.x[truth], problem.x_true[truth]
    try:
        C, R = as_pose(pnp.linear_pnp(X, x, problem.K), "linear_pnp")
    except ValueError as error:
        return f"linear_pnp raised ValueError ({error}) on the {len(X)} true inliers alone"
    why = linear_rotation_problem(R)
    if why is None and np.array_equal(x, x_true):
        R_error = np.abs(R - problem.R).max()
        if R_error > 1e-8 or np.linalg.norm(C - problem.C) > 1e-6 * problem.scale:
            why = pose_mistake(problem, C, R, "the pose is wrong")
    # Noisy (1 px): the DLT on the 120-140 inliers of these problems moves their true
    # projections by ~30 px^2 in all (mean over 300 problems; the largest was 160), a pose
    # read off wrongly by thousands; 300 tells them apart.
    elif why is None and np.sum((project(problem.K, C, R, X) - x_true) ** 2) > 300.0:
        why = "the pose is far from the truth"
    if why is None:
        return None
    return f"linear_pnp on the true inliers alone gives a wrong pose ({why}): fix linear_pnp first"


def too_few_samples(problem, found: str) -> str:
    w = np.mean(~problem.is_outlier)
    needed = int(np.ceil(np.log(0.001) / np.log(1.0 - w**6)))
    return (
        f"{found}, although linear_pnp and pnp_ransac on the inliers alone find the pose: with "
        f"{w:.0%} inliers a sample of 6 is clean with probability {w**6:.2g}, so 99.9% "
        f"confidence takes about {needed} samples; it needs more samples than were drawn "
        "(iterations_needed(w, confidence, 6), w the best inlier ratio so far)"
    )


def ransac_mistake(problem, threshold, result=None) -> str:
    """What the grader can tell about a wrong result (C, R, inliers) of pnp_ransac, or
    about a ValueError (result None), on a problem with known outliers."""
    truth = ~problem.is_outlier
    if (why := linear_pnp_mistake(problem, truth)) is not None:
        return why
    if result is None:
        try:
            pnp.pnp_ransac(problem.X[truth], problem.x[truth], problem.K, threshold=threshold)
        except ValueError:
            return "it raises ValueError even on the inliers alone"
        return too_few_samples(problem, "no pose was found")
    C, R, inliers = result
    if (why := inlier_rule_mistake(problem, C, R, inliers, threshold)) is not None:
        return why
    if inliers.sum() >= 6:
        C_fit, R_fit = as_pose(
            pnp.linear_pnp(problem.X[inliers], problem.x[inliers], problem.K), "linear_pnp"
        )
        difference = max(np.abs(R - R_fit).max(), np.linalg.norm(C - C_fit) / problem.scale)
        if difference > 1e-8:
            return (
                "the pose is not linear_pnp(X[inliers], x[inliers], K) (difference "
                f"{difference:.2e}): refit on all the inliers, not just the best sample"
            )
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.linalg.norm(project(problem.K, problem.C, problem.R, problem.X) - problem.x, axis=1)
    explained = int(np.sum(e <= threshold))
    if inliers.sum() < 0.9 * explained:
        return too_few_samples(
            problem,
            f"the true pose has {explained} inliers, the returned one {inliers.sum()}",
        )
    return "the inliers or the pose are wrong"


def ransac(problem, **kwargs):
    kwargs.setdefault("rng", 0)
    try:
        result = pnp.pnp_ransac(problem.X, problem.x, problem.K, **kwargs)
    except ValueError:
        raise GradingFailure(
            f"pnp_ransac raised ValueError on {len(problem.X)} correspondences with "
            f"{np.mean(problem.is_outlier):.0%} outliers: "
            f"{ransac_mistake(problem, kwargs.get('threshold', 4.0))}"
        ) from None
    if not isinstance(result, tuple) or len(result) != 3:
        raise GradingFailure("pnp_ransac should return a triple (C, R, inliers)")
    C, R = as_pose(result[:2], "pnp_ransac")
    inliers = as_array(result[2], "inliers", (len(problem.X),))
    if inliers.dtype != bool:
        raise GradingFailure(f"inliers should be a boolean mask, got dtype {inliers.dtype}")
    return C, R, inliers


@points(3)
def test_ransac_noise_free_gives_exactly_the_true_inliers():
    for seed in (0, 1):
        problem = pnp_problem(150, outlier_fraction=0.35, seed=30 + seed)
        C, R, inliers = ransac(problem, threshold=1.0)
        truth = ~problem.is_outlier
        if not np.array_equal(inliers, truth):
            raise GradingFailure(
                f"seed {seed}: {np.sum(truth & ~inliers)} true inliers missed and "
                f"{np.sum(~truth & inliers)} outliers accepted (150 noise-free correspondences, "
                "35% outliers, all >= 10 px from their true projection, threshold 1 px): "
                f"{ransac_mistake(problem, 1.0, (C, R, inliers))}"
            )
        check_pose(problem, C, R, f"seed {seed}, 35% outliers, noise-free")


@points(3)
def test_ransac_noisy_with_outliers():
    # 1 px noise, threshold 4 px: under the true pose a true correspondence's error is
    # Rayleigh, exceeding 4 sigma with probability exp(-8) = 0.03%; the pose fitted to
    # ~130 noisy inliers moves the projections by ~0.3 px, so we ask for a mean recall of
    # 98%. Outliers are >= 10 px from the truth, so hardly any can come within 4 px.
    recalls, accepted, errors, cases = [], [], [], []
    for k, fraction in enumerate((0.3, 0.35, 0.4, 0.3, 0.4)):
        problem = pnp_problem(200, noise_px=1.0, outlier_fraction=fraction, seed=40 + k)
        C, R, inliers = ransac(problem, threshold=4.0, rng=k)
        recalls.append(np.mean(inliers[~problem.is_outlier]))
        accepted.append(np.mean(inliers[problem.is_outlier]))
        errors.append(true_projection_error_sq(problem, C, R))
        cases.append((problem, (C, R, inliers)))

    def mistake(worst: int) -> str:
        return ransac_mistake(cases[worst][0], 4.0, cases[worst][1])

    if np.mean(recalls) < 0.98:
        raise GradingFailure(
            f"inlier recall over 5 problems (30-40% outliers, 1 px noise, threshold 4 px): "
            f"{describe(recalls)}, expected a mean >= 0.98: {mistake(int(np.argmin(recalls)))}"
        )
    if np.mean(accepted) > 0.01:
        raise GradingFailure(
            f"fraction of the outliers accepted over 5 problems: {describe(accepted)}, "
            f"expected a mean <= 0.01: {mistake(int(np.argmax(accepted)))}"
        )
    # The DLT refit on ~130 inliers gives a mean of ~26 px^2 here (see the linear_pnp
    # accuracy test; ~170 with the largest singular value as the scale); the pose of the
    # best 6-point sample, not refit, gives ~1000. We fail above 300.
    if np.mean(errors) > 300.0:
        raise GradingFailure(
            f"the returned pose moves the true projections by {describe(errors)} px^2 in all "
            f"(mean over 5 problems expected below 300): {mistake(int(np.argmax(errors)))}"
        )


@points(2)
def test_ransac_threshold_is_the_reprojection_error_in_pixels():
    # 1000 correspondences: 960 exact, 20 moved by 1.5-1.8 px and 20 by 2.3-2.8 px, along
    # the diagonals. With threshold=2 the first 20 are inliers and the last 20 are not.
    # The exact majority pins the pose down (a sample of 6 is all exact with probability
    # 0.96^6 = 78%), so the ~0.2 px margins are not blurred by the fit. A threshold on the
    # squared error (1.41 px) rejects the first group; a test per coordinate (|du| and
    # |dv| <= 2) or the max-norm accepts the second.
    problem = pnp_problem(1000, seed=50)
    rng = case_rng(50)
    near, far = np.arange(1000) < 20, (np.arange(1000) >= 20) & (np.arange(1000) < 40)
    radius = np.zeros(1000)
    radius[near], radius[far] = rng.uniform(1.5, 1.8, 20), rng.uniform(2.3, 2.8, 20)
    diagonal = rng.choice([-1.0, 1.0], (1000, 2)) / np.sqrt(2.0)
    problem.x = problem.x_true + radius[:, None] * diagonal
    C, R, inliers = ransac(problem, threshold=2.0)
    rejected, accepted = np.sum(~inliers[near]), np.sum(inliers[far])
    if rejected or accepted or not np.all(inliers[radius == 0]):
        raise GradingFailure(
            f"threshold=2: {rejected} of 20 correspondences 1.5-1.8 px from their projection "
            f"were rejected, {accepted} of 20 at 2.3-2.8 px (diagonally) were accepted, and "
            f"{np.sum(~inliers[radius == 0])} of 960 exact ones rejected: "
            + (
                inlier_rule_mistake(problem, C, R, inliers, 2.0)
                or "compare the Euclidean reprojection error in pixels, |pi(X) - x|, with the "
                "threshold"
            )
        )


@points(2)
def test_ransac_points_behind_the_camera_are_outliers():
    # X mirrored through the camera centre, 2 C - X, projects to exactly the same pixel
    # (K R (C - X) is -K R (X - C)), but lies behind the camera: only a cheirality test,
    # depth r3 (X - C) > 0, tells them apart. The DLT itself cannot.
    problem = pnp_problem(100, seed=60)
    behind = np.arange(100) % 3 == 0
    problem.X[behind] = 2 * problem.C - problem.X[behind]
    problem.is_outlier = behind
    C, R, inliers = ransac(problem, threshold=1.0)
    if np.any(inliers[behind]):
        raise GradingFailure(
            f"{np.sum(inliers[behind])} of {behind.sum()} points behind the camera (with "
            "zero reprojection error) were counted as inliers: "
            + (
                inlier_rule_mistake(problem, C, R, inliers, 1.0)
                or "the inliers are not those within the threshold of the returned pose"
            )
        )
    if not np.all(inliers[~behind]):
        raise GradingFailure(
            f"{np.sum(~inliers[~behind])} of {np.sum(~behind)} noise-free points in front of "
            "the camera were rejected"
        )
    check_pose(problem, C, R, "noise-free, a third of the points behind the camera")


@points(2)
def test_ransac_refits_on_all_inliers():
    problem = pnp_problem(150, noise_px=1.0, outlier_fraction=0.3, seed=70)
    C, R, inliers = ransac(problem, threshold=4.0)
    C_fit, R_fit = as_pose(
        pnp.linear_pnp(problem.X[inliers], problem.x[inliers], problem.K), "linear_pnp"
    )
    difference = max(np.abs(R - R_fit).max(), np.linalg.norm(C - C_fit) / problem.scale)
    if difference > 1e-8:
        raise GradingFailure(
            "the pose is not linear_pnp(X[inliers], x[inliers], K) (difference "
            f"{difference:.2e}): refit on all the inliers, not just the best sample"
        )


@points(1)
def test_ransac_same_rng_same_result():
    problem = pnp_problem(80, noise_px=1.0, outlier_fraction=0.3, seed=80)
    # The refit makes the result rarely depend on the samples, so also check that numpy's
    # global generator is left alone: the samples must come from rng.
    _, key, position, *_ = np.random.get_state()  # noqa: NPY002 (the legacy global state)
    key = key.copy()
    rng = case_rng(7)
    state = rng.bit_generator.state
    C_a, R_a, in_a = ransac(problem, rng=rng)
    _, key_after, position_after, *_ = np.random.get_state()  # noqa: NPY002
    if position_after != position or not np.array_equal(key_after, key):
        raise GradingFailure(
            "pnp_ransac drew from numpy's global generator (np.random.*): draw the samples "
            "with rng (rng.choice(n, 6, replace=False))"
        )
    if rng.bit_generator.state == state:
        raise GradingFailure(
            "pnp_ransac left the state of its rng unchanged, so its samples came from "
            "elsewhere: draw them with rng, not with a generator of its own"
        )
    C_b, R_b, in_b = ransac(problem, rng=case_rng(7))
    if not (np.array_equal(in_a, in_b) and np.allclose(C_a, C_b) and np.allclose(R_a, R_b)):
        raise GradingFailure(
            "two runs with the same rng gave different results: draw the samples with rng"
        )
    ransac(problem, rng=None)


@points(1)
def test_ransac_bad_input():
    problem = pnp_problem(20, seed=90)
    f = pnp.pnp_ransac
    X, x, K = problem.X, problem.x, problem.K
    expect_value_error(f, X[:5], x[:5], K, case="5 correspondences")
    expect_value_error(f, X, x[:10], K, case="X (20 rows), x (10 rows)")
    expect_value_error(f, X, x, K, threshold=0.0, case="threshold=0")
    expect_value_error(f, X, np.where(np.arange(20)[:, None] == 3, np.nan, x), K, case="NaN in x")


# --- nonlinear_pnp --------------------------------------------------------------------


def perturbed(problem, degrees: float, distance: float, seed: int):
    """The true pose turned by ``degrees`` about a random axis and moved by ``distance``."""
    rng = case_rng(seed)
    axis = rng.normal(size=3)
    turn = Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()
    shift = rng.normal(size=3)
    return problem.C + distance * shift / np.linalg.norm(shift), turn @ problem.R


def nonlinear(problem, C0, R0):
    return as_pose(pnp.nonlinear_pnp(problem.X, problem.x, problem.K, C0, R0), "nonlinear_pnp")


def not_converged(problem, C, R) -> str:
    """The hint when nonlinear_pnp's (C, R), a rotation, is not the least-squares pose: a
    second call from it tells an early stop from a fixed point elsewhere."""
    C2, R2 = nonlinear(problem, C, R)
    moved = max(np.abs(R2 - R).max(), np.linalg.norm(C2 - C) / problem.scale)
    if moved > 1e-9:
        return (
            "not converged: a second call, started from the pose it returned, moves it by "
            f"{moved:.2e} (error {cost(problem, C, R):.8g} -> {cost(problem, C2, R2):.8g} px^2): "
            "iterate until the steps vanish"
        )
    return "the pose does not minimise the sum of squared pixel reprojection errors"


def cost(problem, C, R) -> float:
    """Sum of squared reprojection errors (px^2) of the observations."""
    return float(np.sum((project(problem.K, C, R, problem.X) - problem.x) ** 2))


def optimum(problem, C0, R0) -> float:
    """The grader's own least-squares pose (centre and rotation vector), its cost."""

    def residuals(p):
        R = Rotation.from_rotvec(p[3:]).as_matrix() @ R0
        return (project(problem.K, p[:3], R, problem.X) - problem.x).ravel()

    best = least_squares(
        residuals, np.concatenate([C0, np.zeros(3)]), xtol=1e-15, ftol=1e-15, gtol=1e-15
    )
    return 2 * best.cost


@points(3)
def test_nonlinear_pnp_exact_from_a_perturbed_start():
    for seed in (0, 1):
        problem = pnp_problem(50, seed=100 + seed)
        C0, R0 = perturbed(problem, 3.0, 0.3, seed)
        C, R = nonlinear(problem, C0, R0)
        if np.allclose(C, C0) and np.allclose(R, R0):
            raise GradingFailure(
                f"seed {seed}: nonlinear_pnp returned its start (3 degrees and 0.3 units off) "
                "unchanged"
            )
        case = f"noise-free, start 3 degrees and 0.3 units off (seed {seed})"
        if (why := quaternion_problem(R)) is not None:
            raise GradingFailure(f"{case}: {why}")
        check_pose(problem, C, R, case, otherwise=partial(not_converged, problem, C, R))


@points(3)
def test_nonlinear_pnp_lowers_the_error_of_its_start_to_the_optimum():
    # The grader's own least squares (another rotation parameterisation) from the same
    # start gives the optimum; the student's cost must match it to 1e-6 relative.
    problem = pnp_problem(40, noise_px=1.0, seed=110)
    C0, R0 = perturbed(problem, 2.0, 0.2, 110)
    C, R = nonlinear(problem, C0, R0)
    start, reached, best = cost(problem, C0, R0), cost(problem, C, R), optimum(problem, C0, R0)
    if not reached < start:
        raise GradingFailure(
            f"the reprojection error went from {start:.6g} px^2 at the start to {reached:.6g}: "
            "it should go down"
        )
    if reached > best * (1 + 1e-6):
        why = quaternion_problem(R) or not_converged(problem, C, R)
        raise GradingFailure(
            f"40 points, 1 px noise: the sum of squared reprojection errors is {reached:.8g} "
            f"px^2 (start {start:.6g}) but the least-squares optimum is {best:.8g}: {why}"
        )


@points(2)
def test_nonlinear_pnp_reaches_the_noise_floor():
    # At the maximum-likelihood pose the true projections move by sigma^2 chi^2(6) px^2
    # in all (mean 6, std sqrt(12), a little more with 50 points as the projection is not
    # linear); the mean over 10 problems has std ~1.1, so we accept up to 12. A start 1
    # degree off moves them by thousands of px^2.
    errors, poses = [], []
    for seed in range(10):
        problem = pnp_problem(50, noise_px=1.0, seed=120 + seed)
        C, R = nonlinear(problem, *perturbed(problem, 1.0, 0.1, seed))
        if (why := quaternion_problem(R)) is not None:
            raise GradingFailure(f"seed {seed}: {why}")
        errors.append(true_projection_error_sq(problem, C, R))
        poses.append((problem, C, R))
    if np.mean(errors) > 12.0:
        worst = poses[int(np.argmax(errors))]
        raise GradingFailure(
            "50 points with 1 px noise: the refined pose moves the true projections by "
            f"{describe(errors)} px^2 in all over 10 problems, expected a mean near 6 (below "
            f"12): {not_converged(*worst)}"
        )


@points(2)
def test_nonlinear_pnp_returns_a_rotation():
    for seed in range(3):
        problem = pnp_problem(30, noise_px=2.0, seed=130 + seed)
        C0, R0 = perturbed(problem, 5.0, 0.5, seed)
        _, R = nonlinear(problem, C0, R0)
        why = quaternion_problem(R)
        if why is not None:
            raise GradingFailure(f"seed {seed}, 2 px noise: {why}")
        if rotation_angle_deg(R, problem.R) > 2.0:
            raise GradingFailure(
                f"seed {seed}: R is {rotation_angle_deg(R, problem.R):.2f} degrees from the "
                "truth after refinement (30 points, 2 px noise; expected well below 2)"
            )


@points(1)
def test_nonlinear_pnp_bad_input():
    problem = pnp_problem(20, seed=140)
    f = pnp.nonlinear_pnp
    X, x, K, C, R = problem.X, problem.x, problem.K, problem.C, problem.R
    expect_value_error(f, X[:5], x[:5], K, C, R, case="5 correspondences")
    expect_value_error(f, X, x[:10], K, C, R, case="X (20 rows), x (10 rows)")
    expect_value_error(f, X, x, K, C[:2], R, case="C0 of shape (2,)")
    expect_value_error(f, X, x, K, C, 2.0 * R, case="R0 = 2 R, not a rotation")
    expect_value_error(f, X, x, K, C, -R, case="R0 with det -1")
    expect_value_error(f, X, np.where(np.arange(20)[:, None] == 3, np.nan, x), K, C, R, case="NaN")


# --- every function: values that are not real numbers, intrinsics, the options --------


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    problem = pnp_problem(20, seed=150)
    X, x, K, C, R = problem.X, problem.x, problem.K, problem.C, problem.R
    last_row_2 = K.copy()
    last_row_2[2, 2] = 2.0
    rank_2 = K.copy()
    rank_2[1] = K[0]
    zero = np.zeros((3, 3))
    for function, rest in (
        (pnp.linear_pnp, ()),
        (pnp.pnp_ransac, ()),
        (pnp.nonlinear_pnp, (C, R)),
    ):
        for args, name, case in (
            ((X, x, zero), "K", "an all-zero K"),
            ((X, x, last_row_2), "K", "a K with last row (0, 0, 2)"),
            ((X, x, rank_2), "K", "a singular K with last row (0, 0, 1)"),
            ((X, x, as_strings(K)), "K", "K as numeric strings"),
            ((as_strings(X).tolist(), x, K), "X", "X as strings"),
            ((X, x + 1j, K), "x", "x of complex numbers"),
        ):
            expect_refusal(function, *args, *rest, name=name, case=case)
    for kwargs, name, case in (
        ({"threshold": np.nan}, "threshold", "threshold=nan"),
        ({"threshold": np.inf}, "threshold", "threshold=inf"),
        ({"threshold": -4.0}, "threshold", "threshold=-4"),
        ({"max_iters": 0}, "max_iters", "max_iters=0"),
        ({"max_iters": 2.5}, "max_iters", "max_iters=2.5"),
        ({"max_iters": 100.0}, "max_iters", "max_iters=100.0 (a float)"),
        ({"max_iters": True}, "max_iters", "max_iters=True"),
        ({"confidence": 0.0}, "confidence", "confidence=0"),
        ({"confidence": 1.0}, "confidence", "confidence=1"),
        ({"confidence": np.nan}, "confidence", "confidence=nan"),
    ):
        expect_refusal(pnp.pnp_ransac, X, x, K, name=name, case=case, rng=0, **kwargs)
    f = pnp.nonlinear_pnp
    expect_refusal(f, X, x, K, C, zero, name="R0", case="an all-zero R0")
    expect_refusal(f, X, x, K, as_strings(C), R, name="C0", case="C0 as numeric strings")
    expect_refusal(f, X, x, K, C, R + 1j, name="R0", case="R0 of complex numbers")
