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

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/fundamental.py by `python -m solutions.make_stubs`.)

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
    raise NotImplementedError("normalize_points in course/sfm/fundamental.py is not implemented yet")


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
    raise NotImplementedError("estimate_fundamental_matrix in course/sfm/fundamental.py is not implemented yet")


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
    raise NotImplementedError("epipolar_lines in course/sfm/fundamental.py is not implemented yet")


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
    raise NotImplementedError("sampson_distance in course/sfm/fundamental.py is not implemented yet")
