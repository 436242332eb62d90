"""Module 5: nonlinear triangulation.

The linear triangulation of module 4 minimises an algebraic error, which has no
geometric meaning: its point is not the one that best explains the pixels. Given the two
cameras, the maximum-likelihood point under Gaussian pixel noise minimises the
reprojection error in both views,

    X* = argmin_X |pi(P1, X) - x1|^2 + |pi(P2, X) - x2|^2,

with ``pi(P, X)`` the pixel where camera ``P = K R [I | -C]`` sees ``X``. The cost is not
quadratic in X (the projection divides by the depth), so it is minimised iteratively,
starting from the linear point X0. Every point is its own problem with 3 unknowns and 4
residuals, so the Gauss-Newton / Levenberg-Marquardt iteration runs on all points at once
with a 4x3 Jacobian and a 3x3 solve per point.

Conventions: a pose is ``(C, R)``, ``C`` the camera centre and ``R`` world-to-camera,
``x ~ K R (X - C)``; pixels are ``(N, 2)`` ``[u, v]``.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 12.4 (the
geometric error cost, eq. 12.1) and appendix A6.2 (Levenberg-Marquardt); sec. 18.1 for
the per-point structure that bundle adjustment (module 7) also exploits.
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/nonlinear_triangulation.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import numpy as np

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_nonzero,
    check_positive_int,
    check_same_length,
)


def nonlinear_triangulation(
    K: np.ndarray,
    C1: np.ndarray,
    R1: np.ndarray,
    C2: np.ndarray,
    R2: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    X0: np.ndarray,
    max_iters: int = 50,
) -> np.ndarray:
    """Refine triangulated points by minimising their reprojection error in both views.

    Each point is refined independently by Levenberg-Marquardt from its start ``X0``:
    Gauss-Newton steps ``(J^T J + lambda diag(J^T J)) dX = -J^T r`` with the residual
    ``r = [pi1(X) - x1, pi2(X) - x2]`` (4,) in pixels and its Jacobian J (4, 3), computed
    for all points at once. A step is taken only by the points whose error it lowers
    (their damping ``lambda`` then shrinks, else it grows), so no point ever ends with a
    larger error than it started with. A point stops when its step is negligible
    (``|dX| <= 1e-12 (|X| + 1e-12)``), and the loop stops when every point has, or after
    ``max_iters`` iterations.

    Args:
        K: (3, 3) intrinsics of both cameras, invertible, last row ``(0, 0, 1)``.
        C1, R1: pose of camera 1, centre (3,) and world-to-camera rotation (3, 3).
        C2, R2: pose of camera 2.
        x1, x2: (N, 2) pixels of the points in images 1 and 2, N >= 1.
        X0: (N, 3) the starting points, e.g. ``linear_triangulation``'s.
        max_iters: the most iterations, an integer >= 1.

    Returns:
        X (N, 3), the refined world points. A start behind a camera is allowed (the
        reprojection error does not see the sign of the depth): it is refined like any
        other point and the caller tests cheirality afterwards, as in module 4. A start on
        a camera's principal plane (depth 0, no projection) is returned unchanged.

    Raises:
        ValueError: on bad shapes, NaN or infinite values, values that are not real
        numbers (numeric strings, complex), a ``K`` that is all zeros, singular or whose
        last row is not ``(0, 0, 1)``, an all-zero ``R1`` or ``R2``, or a ``max_iters``
        that is not an integer >= 1 (a bool or a float such as 2.0 is refused).
    """
    # Hint: with p = K R (X - C), d(p1 / p3) / dX = (m1 - (p1 / p3) m3) / p3 for the rows m_i
    # of K R; np.linalg.solve solves a stack of 3x3 systems (N, 3, 3) at once.
    raise NotImplementedError("nonlinear_triangulation in course/sfm/nonlinear_triangulation.py is not implemented yet")
