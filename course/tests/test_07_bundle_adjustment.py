"""Module 7: bundle adjustment.

Tests for course/sfm/bundle_adjustment.py: the visibility matrix on known indices; bundle
adjustment on synthetic multi-view scenes started from perturbed poses and points (noise-free:
the truth up to the gauge; noisy: a minimum, no costlier than the truth, with the error of
the noise), the gauge (fixed cameras, the scale), orthonormal rotations, the info it
reports, memory that grows linearly with the observations, and bad input. Every result is
measured with the grader's own projection (course.provided.geometry.project).
"""

import tracemalloc

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import project, rotation_angle_deg
from data_synthetic.scenes import case_rng, multi_view_scene

from .common import as_array, as_strings, describe, expect_refusal

ba = exercise("sfm.bundle_adjustment")
points = pytest.mark.points


# --- helpers --------------------------------------------------------------------------


def perturbed_start(scene, seed: int, rotation_deg=1.0, centre=0.1, point=0.05):
    """Poses and points of ``scene`` with Gaussian errors; camera 0 (the fixed one) exact.

    The scenes are about 8 units across and 8 units from the cameras, so the default errors
    move the projections by about 10 px.
    """
    rng = case_rng(seed)
    n = len(scene.Cs)
    Cs = scene.Cs + rng.normal(0.0, centre, (n, 3))
    Rs = Rotation.from_rotvec(rng.normal(0.0, np.radians(rotation_deg), (n, 3))).as_matrix()
    Rs = Rs @ scene.Rs
    Cs[0], Rs[0] = scene.Cs[0], scene.Rs[0]
    X = scene.X + rng.normal(0.0, point, scene.X.shape)
    return Cs, Rs, X


def run(scene, Cs, Rs, X, **kwargs):
    result = ba.bundle_adjustment(
        Cs, Rs, X, scene.K, scene.camera_idx, scene.point_idx, scene.uv, **kwargs
    )
    if not isinstance(result, tuple) or len(result) != 4:
        raise GradingFailure("bundle_adjustment should return a tuple (Cs, Rs, X, info)")
    n, m = len(Cs), len(X)
    Cs_out = as_array(result[0], "Cs", (n, 3)).astype(float)
    Rs_out = as_array(result[1], "Rs", (n, 3, 3)).astype(float)
    X_out = as_array(result[2], "X", (m, 3)).astype(float)
    if not isinstance(result[3], dict):
        raise GradingFailure(f"info should be a dict, got {type(result[3]).__name__}")
    return Cs_out, Rs_out, X_out, result[3]


def residuals(scene, Cs, Rs, X) -> np.ndarray:
    """(O, 2) reprojection residuals in pixels, with the grader's projection."""
    r = np.empty_like(scene.uv)
    for c in range(len(Cs)):
        here = scene.camera_idx == c
        r[here] = project(scene.K, Cs[c], Rs[c], X[scene.point_idx[here]]) - scene.uv[here]
    return r


def cost(scene, Cs, Rs, X) -> float:
    return 0.5 * float(np.sum(residuals(scene, Cs, Rs, X) ** 2))


def mean_error(scene, Cs, Rs, X) -> float:
    return float(np.mean(np.linalg.norm(residuals(scene, Cs, Rs, X), axis=1)))


def available_decrease(scene, Cs, Rs, X) -> tuple[np.ndarray, float]:
    """How much the cost could still drop by moving one camera alone, or the points alone.

    The Gauss-Newton decrease ``1/2 g^T H^-1 g`` of each camera's 6 parameters (rotation
    ``R <- exp(w) R`` and centre) with everything else fixed, summed over the cameras, and
    the same for the points. The Jacobians are central differences: a residual depends on
    one camera and one point, so perturbing one parameter of every camera (or point) at
    once gives that column for all of them. At a minimum the gradient is zero in every
    direction, whatever the gauge, so all are ~0; moving the points alone cannot gain
    more than the whole problem's remaining decrease. Returns the decrease of each camera
    (n_c,) and that of the points.
    """
    eps = 1e-6
    r = residuals(scene, Cs, Rs, X)
    n_obs = len(r)
    J_cam = np.zeros((n_obs, 2, 6))
    J_point = np.zeros((n_obs, 2, 3))
    for a in range(6):
        d = np.zeros(6)
        d[a] = eps
        shifted = []
        for sign in (1.0, -1.0):
            turn = Rotation.from_rotvec(sign * d[:3]).as_matrix()
            shifted.append(residuals(scene, Cs + sign * d[3:], turn @ Rs, X))
        J_cam[:, :, a] = (shifted[0] - shifted[1]) / (2 * eps)
    for a in range(3):
        dX = np.zeros(3)
        dX[a] = eps
        J_point[:, :, a] = (residuals(scene, Cs, Rs, X + dX) - residuals(scene, Cs, Rs, X - dX)) / (
            2 * eps
        )
    cameras = np.zeros(len(Cs))
    for c in range(len(Cs)):
        here = scene.camera_idx == c
        J = J_cam[here].reshape(-1, 6)
        g = J.T @ r[here].ravel()
        cameras[c] = 0.5 * g @ np.linalg.solve(J.T @ J, g)
    H = np.zeros((len(X), 3, 3))
    g = np.zeros((len(X), 3))
    np.add.at(H, scene.point_idx, J_point.transpose(0, 2, 1) @ J_point)
    np.add.at(g, scene.point_idx, np.einsum("oki,ok->oi", J_point, r))
    points_only = 0.5 * float(np.sum(g * np.linalg.solve(H, g[:, :, None])[:, :, 0]))
    return cameras, points_only


def numeric_jacobians(K, Cs, Rs, X, camera_idx, point_idx):
    """Central differences of the grader's projection: (O, 2, 6) for (omega, C), (O, 2, 3)."""
    eps = 1e-6

    def uv(Cs, Rs, X):
        out = np.empty((len(camera_idx), 2))
        for c in range(len(Cs)):
            here = camera_idx == c
            out[here] = project(K, Cs[c], Rs[c], X[point_idx[here]])
        return out

    J_cam = np.zeros((len(camera_idx), 2, 6))
    J_point = np.zeros((len(camera_idx), 2, 3))
    for a in range(3):
        d = np.zeros(3)
        d[a] = eps
        turn = [Rotation.from_rotvec(sign * d).as_matrix() for sign in (1.0, -1.0)]
        J_cam[:, :, a] = (uv(Cs, turn[0] @ Rs, X) - uv(Cs, turn[1] @ Rs, X)) / (2 * eps)
        J_cam[:, :, 3 + a] = (uv(Cs + d, Rs, X) - uv(Cs - d, Rs, X)) / (2 * eps)
        J_point[:, :, a] = (uv(Cs, Rs, X + d) - uv(Cs, Rs, X - d)) / (2 * eps)
    return uv(Cs, Rs, X), J_cam, J_point


_JACOBIAN_VERDICT: list = []


def jacobian_hint() -> str:
    """'; <what is wrong with the Jacobians>' for a failure message, or ''."""
    try:
        verdict = jacobian_problem()
    except Exception:  # not written, or broken: its own test says so
        return ""
    return f"; {verdict}" if verdict else ""


def jacobian_problem() -> str | None:
    """What is wrong with the student's reprojection_jacobians on a small scene, or None.

    Each block (the rotation and centre parts of J_cam, and J_point) is compared with
    central differences of the grader's projection (error ~1e-9 relative); a block equal
    to minus the truth has the wrong sign.
    """
    if _JACOBIAN_VERDICT:
        return _JACOBIAN_VERDICT[0]
    scene = multi_view_scene(3, 20, seed=60)
    Cs, Rs, X = perturbed_start(scene, seed=60)
    args = (scene.K, Cs, Rs, X, scene.camera_idx, scene.point_idx)
    uv_true, cam_true, point_true = numeric_jacobians(*args)
    result = ba.reprojection_jacobians(*args)
    if not isinstance(result, tuple) or len(result) != 4:
        verdict = "reprojection_jacobians should return (uv_hat, J_cam, J_point, depth)"
    else:
        n = len(scene.uv)
        uv_hat = as_array(result[0], "uv_hat", (n, 2)).astype(float)
        J_cam = as_array(result[1], "J_cam", (n, 2, 6)).astype(float)
        J_point = as_array(result[2], "J_point", (n, 2, 3)).astype(float)
        verdict = None
        if np.abs(uv_hat - uv_true).max() > 1e-6:
            verdict = "reprojection_jacobians: uv_hat is not the projection K R (X - C)"
        blocks = (
            ("the rotation part of J_cam", J_cam[:, :, :3], cam_true[:, :, :3]),
            ("the centre part of J_cam", J_cam[:, :, 3:], cam_true[:, :, 3:]),
            ("J_point", J_point, point_true),
        )
        for name, got, true in blocks:
            if verdict is not None:
                break
            scale = np.abs(true).max()
            if np.abs(got - true).max() <= 1e-5 * scale:
                continue
            if np.abs(got + true).max() <= 1e-5 * scale:
                verdict = f"{name} has the wrong sign (it is minus the derivative)"
            else:
                verdict = (
                    f"{name} differs from finite differences of the projection by up to "
                    f"{np.abs(got - true).max():.3g} (entries up to {scale:.3g})"
                )
    _JACOBIAN_VERDICT.append(verdict)
    return verdict


# --- build_visibility_matrix -----------------------------------------------------------


@points(2)
def test_visibility_matrix_on_known_indices():
    # 4 cameras (camera 3 sees nothing) and 5 points (point 4 is seen by no camera).
    camera_idx = np.array([0, 2, 1, 0, 2, 1, 0])
    point_idx = np.array([0, 0, 1, 2, 2, 3, 3])
    expected = np.zeros((5, 4), dtype=bool)
    expected[point_idx, camera_idx] = True
    V = np.asarray(ba.build_visibility_matrix(camera_idx, point_idx, 4, 5))
    if V.shape == (4, 5):
        raise GradingFailure(
            "V has shape (n_cameras, n_points) = (4, 5); rows are points and columns are "
            "cameras: (n_points, n_cameras) = (5, 4)"
        )
    V = as_array(V, "V", (5, 4))
    if V.dtype != bool:
        raise GradingFailure(f"V should be a boolean array, got dtype {V.dtype}")
    if not np.array_equal(V, expected):
        wrong = np.argwhere(V != expected)
        j, i = wrong[0]
        raise GradingFailure(
            f"V differs from the truth in {len(wrong)} entries, e.g. V[{j}, {i}] (point {j}, "
            f"camera {i}) is {V[j, i]}, expected {expected[j, i]}"
        )


@points(1)
def test_visibility_matrix_of_a_scene_and_duplicates():
    scene = multi_view_scene(4, 60, seed=3)
    n_points, n_cameras = len(scene.X), len(scene.Cs)
    V = as_array(
        ba.build_visibility_matrix(scene.camera_idx, scene.point_idx, n_cameras, n_points),
        "V",
        (n_points, n_cameras),
    )
    expected = np.zeros((n_points, n_cameras), dtype=bool)
    expected[scene.point_idx, scene.camera_idx] = True
    if not np.array_equal(V.astype(bool), expected):
        raise GradingFailure(
            f"on a scene of {n_cameras} cameras and {n_points} points, {np.sum(V != expected)} "
            "entries of V are wrong"
        )
    # The same observations listed twice, in another order, give the same matrix.
    order = case_rng(0).permutation(2 * len(scene.camera_idx))
    twice = ba.build_visibility_matrix(
        np.tile(scene.camera_idx, 2)[order], np.tile(scene.point_idx, 2)[order], n_cameras, n_points
    )
    if not np.array_equal(np.asarray(twice, dtype=bool), expected):
        raise GradingFailure("observations listed twice (or shuffled) changed V")


@points(1)
def test_visibility_matrix_bad_input():
    f = ba.build_visibility_matrix
    cams, pts = np.array([0, 1, 2]), np.array([0, 1, 1])
    expect_value_error(f, np.array([0, 1, 3]), pts, 3, 2, case="camera index 3 of 3 cameras")
    expect_value_error(f, cams, np.array([0, 2, 1]), 3, 2, case="point index 2 of 2 points")
    expect_value_error(
        f, np.array([0, -1, 2]), pts, 3, 2, case="a negative camera index (-1 would wrap around)"
    )
    expect_value_error(f, cams, pts[:2], 3, 2, case="3 camera indices and 2 point indices")


# --- bundle_adjustment ------------------------------------------------------------------


@points(1)
def test_reprojection_jacobians_match_finite_differences():
    verdict = jacobian_problem()
    if verdict is not None:
        raise GradingFailure(f"on 3 cameras and 20 points: {verdict}")


@points(2)
def test_noise_free_observations_recover_the_truth():
    scene = multi_view_scene(5, 150, seed=70)
    Cs0, Rs0, X0 = perturbed_start(scene, seed=1)
    Cs, Rs, X, _ = run(scene, Cs0, Rs0, X0)
    before, after = mean_error(scene, Cs0, Rs0, X0), mean_error(scene, Cs, Rs, X)
    if not after < 1e-6:
        raise GradingFailure(
            f"noise-free observations: the mean reprojection error went from {before:.3g} px to "
            f"{after:.3g} px, expected ~0: the optimisation does not converge" + jacobian_hint()
        )
    # Camera 0 is fixed at the truth, so the gauge leaves only a scale about its centre.
    c0 = scene.Cs[0]
    true = np.vstack([scene.Cs, scene.X]) - c0
    found = np.vstack([Cs, X]) - c0
    s = float(np.sum(true * found) / np.sum(true * true))
    size = np.abs(true).max()
    position = np.abs(s * true - found).max() / size
    angles = [rotation_angle_deg(Rs[i], scene.Rs[i]) for i in range(len(Rs))]
    if max(angles) > 1e-5 or position > 1e-6:
        raise GradingFailure(
            "noise-free observations: the result is not the truth up to a scale about camera "
            f"0: rotation errors {describe(angles)} degrees, positions off by {position:.2e} "
            "of the scene size after the best scale"
        )


def noisy_problems():
    for seed in (71, 72):
        scene = multi_view_scene(6, 300, noise_px=1.0, seed=seed)
        yield scene, perturbed_start(scene, seed=seed)


@points(2)
def test_noisy_result_is_a_minimum():
    for scene, start in noisy_problems():
        Cs, Rs, X, info = run(scene, *start)
        final = cost(scene, Cs, Rs, X)
        cameras, points_only = available_decrease(scene, Cs, Rs, X)
        # Converged to a relative change of 1e-6, nothing may gain more than 1e-5 of the cost.
        limit = 1e-5 * final
        if max(cameras.sum(), points_only) <= limit:
            continue
        what = (
            f"1 px noise: the result is not a minimum; moving the cameras one at a time could "
            f"still lower the cost {final:.6g} by {cameras.sum():.3g}, moving the points by "
            f"{points_only:.3g}"
        )
        stuck = [int(i) for i in np.flatnonzero(cameras > limit)]
        if jacobian_hint():
            raise GradingFailure(what + jacobian_hint())
        if points_only <= limit and len(stuck) < len(Cs) - 1:
            # Everything else is at its optimum: those cameras did not move freely. The
            # gauge camera k keeps one coordinate of its centre, which costs nothing.
            k = int(np.argmax(np.linalg.norm(start[0] - start[0][0], axis=1)))
            names = ", ".join(
                f"camera {i} (the scale gauge) is held but only one coordinate of its centre "
                "should be"
                if i == k
                else f"camera {i} is held but is not in fixed_cameras"
                for i in stuck
            )
            raise GradingFailure(f"{what}: only cameras {stuck} can still gain, so {names}")
        raise GradingFailure(
            f"{what}: bundle_adjustment stopped before the minimum (after "
            f"{info.get('iterations', '?')} iterations)"
        )


@points(2)
def test_noisy_cost_is_below_the_truth_and_the_error_is_the_noise():
    sigma = 1.0
    for scene, start in noisy_problems():
        Cs, Rs, X, _ = run(scene, *start)
        final, truth = cost(scene, Cs, Rs, X), cost(scene, scene.Cs, scene.Rs, scene.X)
        if final > truth * (1 + 1e-9):
            raise GradingFailure(
                f"1 px noise: the final cost {final:.6g} is above the cost at the true poses and "
                f"points, {truth:.6g}: bundle adjustment should find the minimum"
            )
        # At the minimum the 2 O residuals keep about 2 O - n degrees of freedom (n free
        # parameters: 6 per camera, less 7 for the gauge, and 3 per point), so the cost is
        # sigma^2 chi^2(2 O - n) / 2, of mean sigma^2 (2 O - n) / 2 and standard deviation
        # sigma^2 sqrt(2 (2 O - n)) / 2: we accept 6 standard deviations.
        n_obs = len(scene.uv)
        dof = 2 * n_obs - (6 * len(Cs) - 7 + 3 * len(X))
        expected, std = sigma**2 * dof / 2, sigma**2 * np.sqrt(2 * dof) / 2
        if abs(final - expected) > 6 * std:
            raise GradingFailure(
                f"1 px noise: the final cost is {final:.6g}, expected {expected:.6g} +- {std:.3g} "
                f"(sigma^2 (2 O - n) / 2 with {2 * n_obs} residuals and {2 * n_obs - dof} "
                "parameters)"
            )
        # Each residual is then about Gaussian with std sigma sqrt(dof / 2 O) per coordinate,
        # whose norm has mean sqrt(pi / 2) times that; the mean over O ~ 1500 observations
        # has a relative std of about 1.4%, and the leverage differs between observations:
        # we accept 0.85 to 1.1 times it.
        mean = mean_error(scene, Cs, Rs, X)
        predicted = sigma * np.sqrt(dof / (2 * n_obs)) * np.sqrt(np.pi / 2)
        if not 0.85 * predicted <= mean <= 1.1 * predicted:
            raise GradingFailure(
                f"1 px noise: the mean reprojection error after bundle adjustment is {mean:.3f} "
                f"px, expected about {predicted:.3f} px"
            )


def small_problem(seed=80, n_views=4):
    scene = multi_view_scene(n_views, 80, noise_px=0.5, seed=seed)
    return scene, perturbed_start(scene, seed=seed)


def pose_change(Cs_a, Rs_a, Cs_b, Rs_b, i) -> float:
    return float(max(np.abs(Cs_a[i] - Cs_b[i]).max(), np.abs(Rs_a[i] - Rs_b[i]).max()))


@points(2)
def test_fixed_cameras_keep_their_pose():
    scene, (Cs0, Rs0, X0) = small_problem()
    for fixed in ((0,), (1,), (0, 2)):
        kwargs = {} if fixed == (0,) else {"fixed_cameras": fixed}
        Cs, Rs, _, _ = run(scene, Cs0, Rs0, X0, **kwargs)
        for i in fixed:
            moved = pose_change(Cs, Rs, Cs0, Rs0, i)
            if moved > 1e-12:
                what = "by default (fixed_cameras=(0,))" if not kwargs else f"with {kwargs}"
                raise GradingFailure(
                    f"{what}: fixed camera {i} changed (by up to {moved:.3g}); its centre "
                    "and rotation must keep their initial values"
                )
        free = [i for i in range(len(Cs)) if i not in fixed]
        if max(pose_change(Cs, Rs, Cs0, Rs0, i) for i in free) < 1e-9:
            raise GradingFailure(
                f"with fixed_cameras={fixed}: the cameras {free} did not move either"
            )


@points(2)
def test_the_scale_gauge_is_held():
    scene, (Cs0, Rs0, X0) = small_problem(seed=81, n_views=5)
    for f in (0, 3):
        kwargs = {} if f == 0 else {"fixed_cameras": (f,)}
        Cs, _, _, _ = run(scene, Cs0, Rs0, X0, **kwargs)
        # The docstring's gauge: camera k, the farthest from f, keeps coordinate a of its
        # centre, a = argmax |C_k - C_f|.
        distance = np.linalg.norm(Cs0 - Cs0[f], axis=1)
        distance[f] = -1.0
        k = int(np.argmax(distance))
        a = int(np.argmax(np.abs(Cs0[k] - Cs0[f])))
        if abs(Cs[k, a] - Cs0[k, a]) > 1e-12 * np.abs(Cs0).max():
            raise GradingFailure(
                f"with camera {f} fixed, the scale is not held: coordinate {a} of the centre of "
                f"camera {k} (the camera farthest from camera {f}) went from {Cs0[k, a]:.9g} to "
                f"{Cs[k, a]:.9g}; it must keep its initial value"
            )


@points(1)
def test_rotations_stay_orthonormal():
    scene = multi_view_scene(5, 150, noise_px=1.0, seed=82)
    start = perturbed_start(scene, seed=3, rotation_deg=4.0)
    _, Rs, _, _ = run(scene, *start)
    off = np.abs(Rs @ Rs.transpose(0, 2, 1) - np.eye(3)).max()
    det = np.linalg.det(Rs)
    if off > 1e-9 or det.min() < 0:
        raise GradingFailure(
            f"the returned rotations are not rotations: max |R R^T - I| = {off:.2e}, det R "
            f"{describe(det)}; update R by a rotation (R <- exp([w]x) R)"
        )


@points(2)
def test_info_reports_the_errors_and_the_cost_history():
    scene, start = small_problem(seed=83)
    check_info(scene, *start)
    # Past the minimum (no tolerance, 15 iterations) steps are refused: a step that only
    # rounding could lower gains nothing. A refused step is an iteration with the cost
    # unchanged, so the history never goes up, not even by rounding.
    check_info(scene, *start, function_tolerance=0.0, parameter_tolerance=0.0, max_iterations=15)


def check_info(scene, Cs0, Rs0, X0, **options):
    Cs, Rs, X, info = run(scene, Cs0, Rs0, X0, **options)
    missing = {"initial_error_px", "final_error_px", "iterations", "cost_history"} - set(info)
    if missing:
        raise GradingFailure(f"info has no {', '.join(sorted(missing))}")
    for key, expected in (
        ("initial_error_px", mean_error(scene, Cs0, Rs0, X0)),
        ("final_error_px", mean_error(scene, Cs, Rs, X)),
    ):
        got = float(info[key])
        if not np.isclose(got, expected, rtol=1e-6):
            rms = np.sqrt(2 * cost(scene, *((Cs0, Rs0, X0) if "initial" in key else (Cs, Rs, X))))
            hint = " (the RMS?)" if np.isclose(got, rms / np.sqrt(len(scene.uv)), rtol=1e-6) else ""
            raise GradingFailure(
                f"info['{key}'] is {got:.6g}, but the mean reprojection error (mean of the "
                f"Euclidean distances, px) is {expected:.6g}{hint}"
            )
    iterations = info["iterations"]
    history = np.asarray(info["cost_history"], dtype=float)
    if not isinstance(iterations, int | np.integer) or iterations < 1:
        raise GradingFailure(f"info['iterations'] should be a positive int, got {iterations!r}")
    if history.ndim != 1 or len(history) != iterations + 1:
        raise GradingFailure(
            f"info['cost_history'] should hold iterations + 1 = {iterations + 1} costs (before "
            f"the first iteration and after each, a refused step included), got shape "
            f"{history.shape}"
        )
    for at, expected in ((0, cost(scene, Cs0, Rs0, X0)), (-1, cost(scene, Cs, Rs, X))):
        if not np.isclose(history[at], expected, rtol=1e-6):
            hint = (
                " (the sum of squares without the 1/2?)"
                if np.isclose(history[at], 2 * expected, rtol=1e-6)
                else ""
            )
            raise GradingFailure(
                f"info['cost_history'][{at}] is {history[at]:.6g}, expected the cost 1/2 sum of "
                f"squared residuals = {expected:.6g}{hint}"
            )
    if np.any(np.diff(history) > (0.0 if options else 1e-9 * history[0])):
        raise GradingFailure(
            "info['cost_history'] increases: it holds the cost after each iteration, and "
            "Levenberg-Marquardt only accepts steps that lower the cost"
        )


def peak_memory(scene) -> int:
    start = perturbed_start(scene, seed=4)
    tracemalloc.start()
    try:
        run(scene, *start)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@points(2)
def test_memory_grows_linearly_with_the_observations():
    small = multi_view_scene(5, 300, noise_px=0.5, seed=84)
    large = multi_view_scene(5, 1200, noise_px=0.5, seed=84)
    ratio_obs = len(large.uv) / len(small.uv)
    memory_small, memory_large = peak_memory(small), peak_memory(large)
    # A dense Jacobian has 2 O x (6 n_c + 3 n_p) entries: 4 times the points and the
    # observations make it 16 times bigger. Ours keeps a few blocks per observation.
    per_obs = memory_large / len(large.uv)
    if memory_large / memory_small > 1.5 * ratio_obs or per_obs > 20_000:
        what = (
            f"peak memory {memory_small / 2**20:.1f} MB for {len(small.uv)} observations, "
            f"{memory_large / 2**20:.1f} MB ({per_obs / 1000:.0f} kB per observation) for "
            f"{len(large.uv)}: it should grow linearly"
        )
        # Growth as the square (exponent ~2) is a matrix dense in both directions: the
        # 2 O x (6 n_c + 3 n_p) Jacobian or the (6 n_c + 3 n_p)^2 normal matrix.
        exponent = np.log(memory_large / memory_small) / np.log(ratio_obs)
        if exponent > 1.6:
            what += (
                f", but it grows about as the square of the observations (exponent "
                f"{exponent:.1f}): a dense matrix over all the points, such as J or J^T J"
            )
        raise GradingFailure(what)


@points(1)
def test_bad_input_shapes_and_values():
    scene, (Cs, Rs, X) = small_problem(seed=85, n_views=3)
    f = ba.bundle_adjustment
    args = (Cs, Rs, X, scene.K, scene.camera_idx, scene.point_idx, scene.uv)

    def with_(**changes):
        names = ("Cs", "Rs", "X", "K", "camera_idx", "point_idx", "uv")
        return tuple(changes.get(name, value) for name, value in zip(names, args, strict=True))

    nan_uv = scene.uv.copy()
    nan_uv[5, 1] = np.nan
    nan_X = X.copy()
    nan_X[2, 0] = np.nan
    cases = {
        "camera_idx shorter than uv": with_(camera_idx=scene.camera_idx[:-1]),
        "point_idx shorter than uv": with_(point_idx=scene.point_idx[:-1]),
        "a NaN in uv": with_(uv=nan_uv),
        "a NaN in X": with_(X=nan_X),
        "no observations": with_(
            camera_idx=np.zeros(0, int), point_idx=np.zeros(0, int), uv=np.zeros((0, 2))
        ),
        "Rs for 2 of the 3 cameras": with_(Rs=Rs[:2]),
    }
    for case, bad in cases.items():
        expect_value_error(f, *bad, case=case)


@points(1)
def test_bad_input_indices():
    scene, (Cs, Rs, X) = small_problem(seed=86, n_views=3)
    f = ba.bundle_adjustment
    too_far = scene.camera_idx.copy()
    too_far[0] = 3
    negative = scene.camera_idx.copy()
    negative[0] = -1
    point_too_far = scene.point_idx.copy()
    point_too_far[-1] = len(X)
    common = (scene.K,)
    for case, cams, pts, kwargs in (
        ("camera index 3 of 3 cameras", too_far, scene.point_idx, {}),
        ("a negative camera index", negative, scene.point_idx, {}),
        (f"point index {len(X)} of {len(X)} points", scene.camera_idx, point_too_far, {}),
        (
            "fixed_cameras=(3,) of 3 cameras",
            scene.camera_idx,
            scene.point_idx,
            {"fixed_cameras": (3,)},
        ),
    ):
        expect_value_error(f, Cs, Rs, X, *common, cams, pts, scene.uv, case=case, **kwargs)


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    f = ba.build_visibility_matrix
    cams, pts = np.array([0, 1, 2]), np.array([0, 1, 1])
    for args, name, case in (
        ((cams, pts, 3.0, 2), "n_cameras", "n_cameras=3.0 (a float)"),
        ((cams, pts, 3, True), "n_points", "n_points=True"),
        ((cams, pts, "3", 2), "n_cameras", 'n_cameras="3" (a string)'),
        ((as_strings(cams), pts, 3, 2), "camera_idx", "camera_idx as numeric strings"),
        ((cams, pts + 0j, 3, 2), "point_idx", "point_idx of complex numbers"),
    ):
        expect_refusal(f, *args, name=name, case=case)

    scene, (Cs, Rs, X) = small_problem(seed=87, n_views=3)
    names = ("Cs", "Rs", "X", "K", "camera_idx", "point_idx", "uv")
    values = (Cs, Rs, X, scene.K, scene.camera_idx, scene.point_idx, scene.uv)
    args = dict(zip(names, values, strict=True))
    last_row_2 = scene.K.copy()
    last_row_2[2, 2] = 2.0
    rank_2 = scene.K.copy()
    rank_2[1] = scene.K[0]
    zero_rotation = Rs.copy()
    zero_rotation[1] = 0.0
    for changes, name, case in (
        ({"K": np.zeros((3, 3))}, "K", "an all-zero K"),
        ({"K": last_row_2}, "K", "a K with last row (0, 0, 2)"),
        ({"K": rank_2}, "K", "a singular K with last row (0, 0, 1)"),
        ({"K": as_strings(scene.K)}, "K", "K as numeric strings"),
        ({"Rs": zero_rotation}, "Rs", "an all-zero rotation Rs[1]"),
        ({"Cs": as_strings(Cs).tolist()}, "Cs", "Cs as strings"),
        ({"X": X + 1j}, "X", "X of complex numbers"),
        ({"uv": as_strings(scene.uv)}, "uv", "uv as numeric strings"),
        ({"fixed_cameras": 0}, "fixed_cameras", "fixed_cameras=0 (an int, not a sequence)"),
        ({"fixed_cameras": np.int64(1)}, "fixed_cameras", "fixed_cameras=np.int64(1)"),
        ({"fixed_cameras": (0.0,)}, "fixed_cameras", "fixed_cameras=(0.0,) (a float index)"),
        ({"max_iterations": 0}, "max_iterations", "max_iterations=0"),
        ({"max_iterations": -1}, "max_iterations", "max_iterations=-1"),
        ({"max_iterations": 2.5}, "max_iterations", "max_iterations=2.5"),
        ({"max_iterations": 20.0}, "max_iterations", "max_iterations=20.0 (a float)"),
        ({"max_iterations": True}, "max_iterations", "max_iterations=True"),
        ({"function_tolerance": np.nan}, "function_tolerance", "function_tolerance=nan"),
        ({"function_tolerance": -1e-6}, "function_tolerance", "function_tolerance=-1e-6"),
        ({"parameter_tolerance": np.inf}, "parameter_tolerance", "parameter_tolerance=inf"),
        ({"parameter_tolerance": -1.0}, "parameter_tolerance", "parameter_tolerance=-1"),
    ):
        expect_refusal(ba.bundle_adjustment, name=name, case=case, **{**args, **changes})
