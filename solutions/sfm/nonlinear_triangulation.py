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
    # BEGIN SOLUTION
    K = check_intrinsics(K)
    C1, C2 = check_array(C1, "C1", (3,)), check_array(C2, "C2", (3,))
    R1, R2 = check_array(R1, "R1", (3, 3)), check_array(R2, "R2", (3, 3))
    check_nonzero(R1, "R1")
    check_nonzero(R2, "R2")
    x1 = check_array(x1, "x1", (None, 2), min_rows=1)
    x2 = check_array(x2, "x2", (None, 2), min_rows=1)
    X0 = check_array(X0, "X0", (None, 3), min_rows=1)
    check_same_length(x1, x2, "x1", "x2")
    check_same_length(x1, X0, "x1", "X0")
    max_iters = check_positive_int(max_iters, "max_iters")
    K = K / K[2, 2]

    def projections_and_jacobians(C, R, X):
        # p = M (X - C) with M = K R; u = p1 / p3 has d(u)/dX = (m1 - u m3) / p3 (m_i the
        # rows of M), likewise v: the (N, 2, 3) Jacobians of all points at once.
        M = K @ R
        p = (X - C) @ M.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = p[:, :2] / p[:, 2:]
            J = (M[None, :2, :] - uv[:, :, None] * M[None, 2:, :]) / p[:, 2, None, None]
        return uv, J

    def residuals_and_jacobians(X, index):
        uv1, J1 = projections_and_jacobians(C1, R1, X)
        uv2, J2 = projections_and_jacobians(C2, R2, X)
        r = np.hstack([uv1 - x1[index], uv2 - x2[index]])  # (N, 4): both views count
        J = np.concatenate([J1, J2], axis=1)  # (N, 4, 3)
        return r, J

    X = X0.copy()
    r, J = residuals_and_jacobians(X, slice(None))
    cost = np.sum(r**2, axis=1)
    # A point with no finite projection (on a principal plane) cannot be refined.
    active = np.isfinite(cost)
    damping = np.full(len(X), 1e-3)
    for _ in range(max_iters):
        if not active.any():
            break
        A = np.einsum("nki,nkj->nij", J[active], J[active])  # J^T J (n, 3, 3)
        g = np.einsum("nki,nk->ni", J[active], r[active])  # J^T r (n, 3)
        # Marquardt's damping scales each unknown by its own curvature; the tiny absolute
        # term keeps the 3x3 systems solvable when a point is near-degenerate.
        diagonal = np.einsum("nii->ni", A)
        floor = 1e-12 * diagonal.max(axis=1, keepdims=True) + 1e-300
        A_damped = A + np.eye(3) * (damping[active, None] * (diagonal + floor))[:, None, :]
        step = -np.linalg.solve(A_damped, g[:, :, None])[:, :, 0]

        index = np.flatnonzero(active)
        X_new = X[index] + step
        r_new, J_new = residuals_and_jacobians(X_new, index)
        cost_new = np.sum(r_new**2, axis=1)
        better = np.isfinite(cost_new) & (cost_new < cost[index])

        # Accept only where the error went down; LM shrinks the damping there (more
        # Gauss-Newton) and grows it elsewhere (shorter, gradient-like steps).
        accept = index[better]
        X[accept], r[accept], J[accept], cost[accept] = (
            X_new[better],
            r_new[better],
            J_new[better],
            cost_new[better],
        )
        damping[accept] = np.maximum(damping[accept] / 10.0, 1e-12)
        damping[index[~better]] *= 10.0

        small = np.linalg.norm(step, axis=1) <= 1e-12 * (np.linalg.norm(X[index], axis=1) + 1e-12)
        done = small | (damping[index] > 1e12) | (cost[index] == 0.0)
        active[index[done]] = False
    return X
    # END SOLUTION
