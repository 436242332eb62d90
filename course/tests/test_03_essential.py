"""Module 3: essential matrix.

Tests for course/sfm/essential.py on synthetic two-view problems with known poses: E from
F and K against the true E, its singular values, and the four pose candidates (the true
pose among them, proper rotations, camera centres rather than translations).
"""

import numpy as np
import pytest

from course.grader import GradingFailure, exercise, expect_value_error
from course.provided.geometry import skew
from data_synthetic.scenes import case_rng, random_intrinsics, two_view_problem

from .common import as_array, as_strings, expect_refusal, matrix_distance_up_to_scale

essential = exercise("sfm.essential")
points = pytest.mark.points

SEEDS = (0, 1, 2, 3)
# W rotates by 90 degrees about z (H&Z 9.13): the rotations are U W V^T and U W^T V^T.
W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def relative_pose(problem) -> tuple[np.ndarray, np.ndarray]:
    """Camera 2 in camera 1's frame (camera 1 at C = 0, R = I), unit baseline."""
    R = problem.R2 @ problem.R1.T
    C = problem.R1 @ (problem.C2 - problem.C1)
    return C / np.linalg.norm(C), R


def true_essential(C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """E = [t]x R with t = -R C; for |C| = 1 its singular values are exactly (1, 1, 0)."""
    return skew(-R @ C) @ R


def noisy(matrix: np.ndarray, seed: int, level: float = 1e-2) -> np.ndarray:
    """``matrix`` plus Gaussian noise of ``level`` times its norm: rank 3, like an estimate."""
    rng = case_rng(seed)
    return matrix + level * np.linalg.norm(matrix) * rng.normal(size=(3, 3))


def essential_part(M: np.ndarray) -> np.ndarray:
    """The closest matrix with singular values (1, 1, 0) to M (the grader's own)."""
    U, _, Vt = np.linalg.svd(M)
    return U[:, :2] @ Vt[:2]


def compute_E(F, K) -> np.ndarray:
    return as_array(essential.essential_matrix_from_fundamental_matrix(F, K), "E", (3, 3))


def candidates(E) -> tuple[np.ndarray, np.ndarray]:
    result = essential.extract_camera_pose(E)
    if not isinstance(result, tuple) or len(result) != 2:
        raise GradingFailure("extract_camera_pose should return a pair (Cs, Rs)")
    Cs = as_array(result[0], "Cs", (4, 3))
    Rs = as_array(result[1], "Rs", (4, 3, 3))
    if np.any(np.linalg.norm(Cs, axis=1) < 1e-9):
        raise GradingFailure("a candidate centre in Cs is (0, 0, 0): C = +-V[:, 2], a unit vector")
    return Cs, Rs


def direction_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in radians between the directions of the 3-vectors a and b."""
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def parallel(a: np.ndarray, b: np.ndarray, tol: float = 1e-6) -> bool:
    """a and b along the same line, either way."""
    angle = direction_angle(a, b)
    return min(angle, np.pi - angle) < tol


# --- essential_matrix_from_fundamental_matrix ---------------------------------------------


@points(3)
def test_E_from_the_true_F_is_the_true_E():
    for seed in SEEDS:
        # random_intrinsics has fx != fy and an off-centre principal point, so K^T F K,
        # K F K^T and K^-T F K^-1 all differ.
        K = random_intrinsics(case_rng(seed))
        problem = two_view_problem(20, K=K, seed=seed)
        E_true = true_essential(*relative_pose(problem))
        E = compute_E(problem.F, K)
        error = matrix_distance_up_to_scale(E, E_true)
        if error < 1e-6:
            continue
        F, Ki = problem.F, np.linalg.inv(K)
        wrong = {
            "K F K^T": K @ F @ K.T,
            "K^-T F K^-1 (that maps E to F, not F to E)": Ki.T @ F @ Ki,
            "F itself (K is not used)": F,
            "K^T F^T K (x1 and x2 swapped: E^T)": K.T @ F.T @ K,
        }
        hint = next(
            (
                f": this is {name}; with x = K x_hat in x2^T F x1 = 0, E = K^T F K"
                for name, M in wrong.items()
                if min(
                    matrix_distance_up_to_scale(E, M),
                    matrix_distance_up_to_scale(E, essential_part(M)),
                )
                < 1e-6
            ),
            "; expected E = K^T F K with its singular values set to (1, 1, 0)",
        )
        raise GradingFailure(
            f"seed {seed}: E differs from the true E = [t]x R by {error:.2e} (both scaled to "
            f"unit norm, up to sign){hint}"
        )


@points(2)
def test_E_has_singular_values_1_1_0():
    cases = []
    for seed in SEEDS[:2]:
        problem = two_view_problem(20, seed=seed)
        for label, F in (
            ("the true F", problem.F),
            ("a noisy F of rank 3", noisy(problem.F, seed)),
        ):
            s = np.linalg.svd(compute_E(F, problem.K1), compute_uv=False)
            if not np.allclose(s, [1.0, 1.0, 0.0], atol=1e-9):
                cases.append((seed, label, s))
    if not cases:
        return
    # The most telling case first: a rank-3 E (only a noisy F shows it), then two unequal
    # singular values, then the right shape at the wrong scale.
    rank_3 = [case for case in cases if case[2][2] > 1e-9 * case[2][0]]
    unequal = [case for case in cases if abs(case[2][0] - case[2][1]) > 1e-9 * case[2][0]]
    if rank_3:
        (seed, label, s), hint = rank_3[0], "E has rank 3: set its smallest singular value to 0"
    elif unequal:
        (seed, label, s), hint = (
            unequal[0],
            "only the rank was fixed: an essential matrix has two EQUAL singular values",
        )
    else:
        (seed, label, s), hint = (
            cases[0],
            "the two non-zero singular values should be exactly 1 (diag(1, 1, 0))",
        )
    raise GradingFailure(
        f"seed {seed}, {label}: E has singular values ({s[0]:.6g}, {s[1]:.6g}, "
        f"{s[2]:.3g}), expected (1, 1, 0): {hint}"
    )


@points(1)
def test_E_is_the_closest_essential_matrix():
    # From a noisy F, E is U diag(1, 1, 0) V^T with U, V the singular vectors of K^T F K
    # (the closest essential matrix in Frobenius norm, up to scale; H&Z sec. 9.6).
    problem = two_view_problem(20, seed=5)
    K = problem.K1
    F = noisy(problem.F, 5, level=0.05)
    expected = essential_part(K.T @ F @ K)
    E = compute_E(F, K)
    error = matrix_distance_up_to_scale(E, expected)
    if error > 1e-8:
        hint = ""
        if matrix_distance_up_to_scale(E, essential_part(F)) < 1e-8:
            hint = ": these are the singular vectors of F; take those of K^T F K"
        raise GradingFailure(
            f"for a noisy F, E differs from U diag(1, 1, 0) V^T (U S V^T the SVD of K^T F K) "
            f"by {error:.2e} (both scaled to unit norm, up to sign){hint}"
        )


@points(1)
def test_E_does_not_depend_on_the_scale_of_F_or_the_pixel_units():
    problem = two_view_problem(20, seed=6)
    F, K = noisy(problem.F, 6), problem.K1
    E = compute_E(F, K)
    if matrix_distance_up_to_scale(compute_E(-37.0 * F, K), E) > 1e-9:
        raise GradingFailure("multiplying F by -37 changed E (beyond its sign)")
    # New pixel units: x' = S x. Then K' = S K and F' = S^-T F S^-1 describe the same
    # cameras, and E = K'^T F' K' = K^T F K does not change.
    S = np.array([[2.5, 0.0, -40.0], [0.0, 2.5, 13.0], [0.0, 0.0, 1.0]])
    Si = np.linalg.inv(S)
    E_units = compute_E(Si.T @ F @ Si, S @ K)
    if matrix_distance_up_to_scale(E_units, E) > 1e-9:
        raise GradingFailure(
            "E changed when the pixels were measured in other units (K' = S K, "
            "F' = S^-T F S^-1): E must be K^T F K (normalised), which does not depend on them"
        )


@points(1)
def test_E_bad_input():
    f = essential.essential_matrix_from_fundamental_matrix
    problem = two_view_problem(20, seed=7)
    F, K = problem.F, problem.K1
    expect_value_error(f, np.hstack([F, F[:, :1]]), K, case="F of shape (3, 4)")
    expect_value_error(f, F, K[:2, :2], case="K of shape (2, 2)")
    with_nan = F.copy()
    with_nan[1, 2] = np.nan
    expect_value_error(f, with_nan, K, case="a NaN in F")
    singular = K.copy()
    singular[2] = 0.0
    expect_value_error(f, F, singular, case="a K with last row 0 (not invertible)")
    expect_value_error(f, np.zeros((3, 3)), K, case="F = 0")


# --- extract_camera_pose ------------------------------------------------------------------


@points(3)
def test_the_true_pose_is_one_of_the_four():
    for seed in SEEDS:
        C, R = relative_pose(two_view_problem(20, seed=seed))
        Cs, Rs = candidates(true_essential(C, R))
        found = [
            k
            for k in range(4)
            if np.linalg.norm(Rs[k] - R) < 1e-6 and direction_angle(Cs[k], C) < 1e-6
        ]
        if found:
            continue
        t = -R @ C
        if any(parallel(c, t) for c in Cs):
            raise GradingFailure(
                f"seed {seed}: Cs holds +-t, the translation t = -R C (U[:, 2], the left null "
                "space of E), not the camera centre: C spans the right null space, E C = 0, so "
                "C = +-V[:, 2]"
            )
        # What U W V gives, U W V^T the grader's SVD of the same E (V^T transposed once more).
        U, _, Vt = np.linalg.svd(true_essential(C, R))
        with_V = [U @ Wk @ Vt.T for Wk in (W, W.T)]
        if any(np.linalg.norm(Rk + R) < 1e-6 for Rk in Rs):
            hint = "a candidate is -R, det = -1: where det(R) = -1, negate both R and C"
        elif any(np.linalg.norm(Rk.T - R) < 1e-6 for Rk in Rs):
            hint = "a candidate is R^T: R is world-to-camera, R = U W V^T or U W^T V^T"
        elif any(
            min(np.linalg.norm(Rk - M), np.linalg.norm(Rk + M)) < 1e-6 for Rk in Rs for M in with_V
        ):
            hint = (
                "the rotations are U W V and U W^T V: numpy's svd returns V^T, so "
                "R = U W V^T is U @ W @ Vt"
            )
        elif any(np.linalg.norm(Rk - R) < 1e-6 for Rk in Rs):
            hint = "the true R is there but not with a centre along the true C = +-V[:, 2]"
        else:
            hint = "no candidate has the true rotation: R = U W V^T or U W^T V^T"
        raise GradingFailure(
            f"seed {seed}: no candidate is the true pose of camera 2 (its rotation, and its "
            f"centre up to a positive scale), on a noise-free E: {hint}"
        )


@points(2)
def test_rotations_are_proper_and_orthonormal():
    for seed in SEEDS[:2]:
        C, R = relative_pose(two_view_problem(20, seed=seed))
        E = noisy(5.0 * true_essential(C, R), seed)
        # det(U) det(V) = sign(det E) for any SVD of a rank-3 E: with det(E) < 0 the raw
        # U W V^T is a reflection, whatever the SVD routine's choice of signs.
        for label, case in (("det(E) < 0", -np.sign(np.linalg.det(E)) * E), ("E", E)):
            _, Rs = candidates(case)
            for k, Rk in enumerate(Rs):
                error = np.linalg.norm(Rk.T @ Rk - np.eye(3))
                if error > 1e-9:
                    raise GradingFailure(
                        f"seed {seed}, a noisy {label}: Rs[{k}] is not orthonormal "
                        f"(|R^T R - I| = {error:.2e}): build R = U W V^T (or U W^T V^T) from "
                        "the singular vectors only"
                    )
                det = np.linalg.det(Rk)
                if det < 0:
                    raise GradingFailure(
                        f"seed {seed}, a noisy {label}: det(Rs[{k}]) = {det:.3f}, a reflection: "
                        "where det(R) = -1, negate both R and C"
                    )


@points(2)
def test_each_candidate_explains_E():
    for seed in SEEDS[:2]:
        C, R = relative_pose(two_view_problem(20, seed=seed))
        E = true_essential(C, R)
        Cs, Rs = candidates(E)
        for k in range(4):
            c = Cs[k] / np.linalg.norm(Cs[k])
            if np.linalg.norm(E @ c) > 1e-8:
                hint = ""
                if np.linalg.norm(E.T @ c) < 1e-8:
                    hint = (
                        ": it solves E^T C = 0 instead, so it is the translation t = -R C "
                        "(U[:, 2]); the centre is in the right null space, C = +-V[:, 2]"
                    )
                raise GradingFailure(
                    f"seed {seed}: candidate {k} has E C = {np.round(E @ c, 6)} (C scaled to "
                    f"unit length), expected 0: E = -R [C]x, so E C = 0{hint}"
                )
            explained = skew(-Rs[k] @ c) @ Rs[k]
            error = matrix_distance_up_to_scale(explained, E)
            if error > 1e-8:
                raise GradingFailure(
                    f"seed {seed}: candidate {k} does not give back E: [t]x R with t = -R C "
                    f"differs from E by {error:.2e} (up to scale and sign)"
                )


def check_distinct(Cs: np.ndarray, Rs: np.ndarray) -> None:
    for k in range(4):
        for m in range(k):
            same_R = np.linalg.norm(Rs[k] - Rs[m]) < 1e-6
            if same_R and direction_angle(Cs[k], Cs[m]) < 1e-6:
                raise GradingFailure(f"candidates {m} and {k} are the same pose")
            if same_R and not parallel(Cs[k], Cs[m]):
                raise GradingFailure(
                    f"candidates {m} and {k} share a rotation but their centres are not "
                    "opposite: the candidates are (+-C) x (two rotations)"
                )
    n_rotations = len({tuple(np.round(Rk, 6).ravel()) for Rk in Rs})
    if n_rotations != 2:
        raise GradingFailure(
            f"the candidates hold {n_rotations} different rotations, expected 2 "
            "(U W V^T and U W^T V^T), each with both centres +C and -C"
        )


@points(1)
def test_the_four_candidates_are_distinct():
    C, R = relative_pose(two_view_problem(20, seed=8))
    E = noisy(true_essential(C, R), 8)
    for sign in (1.0, -1.0):  # one of the two has det(E) < 0, so U W V^T is a reflection
        check_distinct(*candidates(sign * E))


@points(1)
def test_candidates_ignore_the_scale_and_sign_of_E():
    C, R = relative_pose(two_view_problem(20, seed=9))
    E = true_essential(C, R)
    Cs, Rs = candidates(E)
    Cs_other, Rs_other = candidates(-3.0 * E)
    for k in range(4):
        if not any(
            np.linalg.norm(Rs[k] - Rs_other[m]) < 1e-6
            and direction_angle(Cs[k], Cs_other[m]) < 1e-6
            for m in range(4)
        ):
            raise GradingFailure(
                f"candidate {k} of E is not among the candidates of -3 E: the scale and sign "
                "of E are arbitrary, so they must not change the four poses"
            )


@points(1)
def test_extract_camera_pose_bad_input():
    f = essential.extract_camera_pose
    C, R = relative_pose(two_view_problem(20, seed=10))
    E = true_essential(C, R)
    expect_value_error(f, E[:2], case="E of shape (2, 3)")
    with_nan = E.copy()
    with_nan[0, 0] = np.nan
    expect_value_error(f, with_nan, case="a NaN in E")
    expect_value_error(f, np.zeros((3, 3)), case="E = 0")
    expect_value_error(f, np.outer([1.0, 2.0, 3.0], [0.5, -1.0, 2.0]), case="an E of rank 1")


# --- both functions: values that are not real numbers, and intrinsics that are not -----


@points(1)
def test_bad_values_are_refused_naming_the_argument():
    problem = two_view_problem(20, seed=43)
    F, K = problem.F, problem.K1
    C, R = relative_pose(problem)
    E = true_essential(C, R)
    last_row_2 = K.copy()
    last_row_2[2, 2] = 2.0
    skewed_last_row = K.copy()
    skewed_last_row[2, 0] = 0.01
    rank_2 = K.copy()
    rank_2[1] = K[0]  # last row (0, 0, 1), but two equal rows: singular
    f = essential.essential_matrix_from_fundamental_matrix
    cases = [
        (f, (F, np.zeros((3, 3))), "K", "an all-zero K"),
        (f, (F, last_row_2), "K", "a K with last row (0, 0, 2)"),
        (f, (F, skewed_last_row), "K", "a K with last row (0.01, 0, 1)"),
        (f, (F, rank_2), "K", "a singular K (two equal rows) with last row (0, 0, 1)"),
        (f, (F, as_strings(K)), "K", "K as numeric strings"),
        (f, (F * (1 + 1j), K), "F", "F of complex numbers"),
        (f, (as_strings(F).tolist(), K), "F", "F as strings"),
        (essential.extract_camera_pose, (as_strings(E),), "E", "E as numeric strings"),
        (essential.extract_camera_pose, (E - 1j,), "E", "E of complex numbers"),
    ]
    for function, args, name, case in cases:
        expect_refusal(function, *args, name=name, case=case)
