"""Module 1: the fundamental matrix.

For a point ``x1`` in image 1 and its match ``x2`` in image 2 (homogeneous pixels), the
fundamental matrix ``F`` (3, 3) satisfies the epipolar constraint ``x2^T F x1 = 0``; ``F x1``
is the epipolar line in image 2 on which ``x2`` must lie. ``F`` has 7 degrees of freedom:
it is defined up to scale and has rank 2 (all epipolar lines meet at the epipole).

Conventions: pixels are ``(N, 2)`` float arrays ``[u, v]`` (column, row); ``F`` follows
OpenCV's ``findFundamentalMat(points1, points2)`` and is returned with unit Frobenius norm.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 11.1-11.2
(the normalised 8-point algorithm, algorithm 11.1) and sec. 11.4.3 (Sampson distance);
R. Hartley, "In defense of the eight-point algorithm", PAMI 1997.
"""

from __future__ import annotations

import numpy as np

from course.provided.checks import check_array, check_nonzero, check_same_length
from course.provided.geometry import to_homogeneous


def normalize_points(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation of 2D points.

    Translates the points so that their centroid is at the origin and scales them so
    that their mean distance from it is ``sqrt(2)``.

    Args:
        x: (N, 2) pixels, N >= 1.

    Returns:
        ``(x_n, T)``: the normalised points (N, 2) and the similarity T (3, 3) that maps
        homogeneous pixels to them, ``[x_n, 1]^T = T [x, 1]^T``.

    Raises:
        ValueError: if ``x`` is not (N, 2), holds NaN or infinite values, is not real
        numbers (numeric strings and complex values are refused), or all its points
        coincide.
    """
    # Hint: validate with check_array(x, "x", (None, 2), min_rows=1) from course.provided.checks.
    # BEGIN SOLUTION
    x = check_array(x, "x", (None, 2), min_rows=1)
    centroid = x.mean(axis=0)
    mean_distance = np.linalg.norm(x - centroid, axis=1).mean()
    if mean_distance <= 1e-12 * max(1.0, np.abs(centroid).max()):
        raise ValueError("x: all points coincide, so they cannot be normalised")
    s = np.sqrt(2.0) / mean_distance
    T = np.array([[s, 0.0, -s * centroid[0]], [0.0, s, -s * centroid[1]], [0.0, 0.0, 1.0]])
    return s * (x - centroid), T
    # END SOLUTION


def estimate_fundamental_matrix(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """The normalised 8-point algorithm.

    Args:
        x1: (N, 2) pixels in image 1, N >= 8.
        x2: (N, 2) the matching pixels in image 2.

    Returns:
        F (3, 3) of rank 2 and unit Frobenius norm with ``x2^T F x1 ~ 0`` (least squares
        on the normalised points).

    Raises:
        ValueError: on bad shapes, fewer than 8 correspondences, NaN, values that are not
        real numbers (numeric strings, complex), or a degenerate configuration that does
        not determine F (e.g. repeated points, all points on a plane seen by both cameras).

    Steps: normalise each image's points, build one linear equation per correspondence,
    take the least-squares null vector, enforce rank 2, undo the normalisation.
    """
    # BEGIN SOLUTION
    x1 = check_array(x1, "x1", (None, 2), min_rows=8)
    x2 = check_array(x2, "x2", (None, 2), min_rows=8)
    check_same_length(x1, x2, "x1", "x2")

    # Without normalisation the columns of A differ by ~1e5 in scale (u*u against 1) and
    # the least-squares solution is dominated by noise (Hartley 1997).
    x1n, T1 = normalize_points(x1)
    x2n, T2 = normalize_points(x2)

    # x2^T F x1 = 0 is linear in the 9 entries of F (row-major): one row of A per match.
    u1, v1 = x1n.T
    u2, v2 = x2n.T
    A = np.stack([u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, np.ones_like(u1)], axis=1)
    # The reduced SVD keeps this cheap for many matches (no N x N U); with exactly 8
    # matches only the full SVD has the 9th right singular vector, the null vector.
    _, S, Vt = np.linalg.svd(A, full_matrices=len(A) < 9)
    # 8 independent equations are needed; fewer leave a family of solutions.
    if S[7] <= 1e-9 * S[0]:
        raise ValueError(
            "degenerate configuration: the correspondences give fewer than 8 independent "
            "equations (repeated points, or all points on one plane?)"
        )
    # The unit vector f minimising |A f| is the right singular vector of the smallest
    # singular value.
    F = Vt[-1].reshape(3, 3)

    # A fundamental matrix has rank 2: zeroing the smallest singular value gives the
    # closest rank-2 matrix in Frobenius norm.
    U, S, Vt = np.linalg.svd(F)
    F = U @ np.diag([S[0], S[1], 0.0]) @ Vt

    # x2n^T Fn x1n = x2^T (T2^T Fn T1) x1.
    F = T2.T @ F @ T1
    return F / np.linalg.norm(F)
    # END SOLUTION


def epipolar_lines(F: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Epipolar lines in image 2 of points in image 1.

    Args:
        F: (3, 3) fundamental matrix, ``x2^T F x1 = 0``.
        x1: (N, 2) pixels in image 1.

    Returns:
        (N, 3) lines ``(a, b, c)`` with ``a u + b v + c = 0`` and ``a^2 + b^2 = 1``, so that
        ``a u2 + b v2 + c`` is the signed distance in pixels of a pixel ``(u2, v2)`` from
        the line.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), an all-zero ``F``, or for a point at the epipole (no line).
    """
    # BEGIN SOLUTION
    F = check_array(F, "F", (3, 3))
    x1 = check_array(x1, "x1", (None, 2))
    check_nonzero(F, "F")
    lines = to_homogeneous(x1) @ F.T
    norm = np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    if np.any(norm <= 1e-12 * np.linalg.norm(F)):
        raise ValueError("x1 contains the epipole of image 1, which has no epipolar line")
    return lines / norm
    # END SOLUTION


def sampson_distance(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Sampson distance of correspondences under F, in pixels.

    The first-order approximation of the geometric (reprojection) error: the length of
    the smallest change of ``(u1, v1, u2, v2)`` that satisfies the linearised epipolar
    constraint, ``|x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2)``
    (H&Z eq. 11.9, square-rooted so that it is a distance, not its square).

    Args:
        F: (3, 3) fundamental matrix.
        x1, x2: (N, 2) matching pixels in images 1 and 2.

    Returns:
        (N,) distances in pixels, invariant to the scale and sign of F.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), or an all-zero ``F`` (no distance is defined).
    """
    # BEGIN SOLUTION
    F = check_array(F, "F", (3, 3))
    x1 = check_array(x1, "x1", (None, 2))
    x2 = check_array(x2, "x2", (None, 2))
    check_same_length(x1, x2, "x1", "x2")
    check_nonzero(F, "F")
    h1, h2 = to_homogeneous(x1), to_homogeneous(x2)
    lines2 = h1 @ F.T  # F x1: epipolar lines in image 2
    lines1 = h2 @ F  # F^T x2: epipolar lines in image 1
    residual = np.sum(h2 * lines2, axis=1)
    gradient_sq = lines2[:, 0] ** 2 + lines2[:, 1] ** 2 + lines1[:, 0] ** 2 + lines1[:, 1] ** 2
    return np.abs(residual) / np.sqrt(gradient_sq)
    # END SOLUTION
