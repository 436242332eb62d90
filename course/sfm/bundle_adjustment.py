"""Module 7: bundle adjustment.

The problem. n_c cameras ``(C_i, R_i)``, with the intrinsics ``K`` known and shared, n_p
points ``X_j``, and O observations: observation k says that camera ``i_k`` saw point ``j_k``
at pixel ``uv_k``. Bundle adjustment refines every pose and every point together to
minimise the reprojection error, a non-linear least-squares problem:

    E = 1/2 sum_k | pi(K, C_{i_k}, R_{i_k}, X_{j_k}) - uv_k |^2,   pi(K, C, R, X) ~ K R (X - C)

(in pixels: with Gaussian pixel noise, E is the negative log-likelihood; the 1/2 is the
convention of ``scipy.optimize.least_squares`` and Ceres). Levenberg-Marquardt solves it by
repeating a damped Gauss-Newton step: with the residuals ``r`` and their Jacobian ``J``,

    (J^T J + lambda D) delta = -J^T r,     D = diag(J^T J),

accepting the step when it lowers E (then lambda shrinks) and refusing it otherwise (then
lambda grows, which shortens the step and turns it towards the gradient).

The sparsity. Each residual depends on one camera (6 parameters: a small rotation omega and
the centre C) and one point (3 parameters), so each pair of rows of J has only 9 non-zeros,
``J_cam`` (2, 6) and ``J_point`` (2, 3), derived analytically in ``reprojection_jacobians``.
With the cameras' unknowns first, the normal matrix has the block structure

    J^T J = [ U    W ]    U = diag(U_i), one 6 x 6 block per camera,
            [ W^T  V ]    V = diag(V_j), one 3 x 3 block per point,
                          W: one 6 x 3 block J_cam^T J_point per observation.

The Schur complement. V is block diagonal, so eliminating the points costs one 3 x 3
factorisation per point and leaves the reduced camera system, only 6 n_c x 6 n_c:

    S delta_cam = -(g_cam - W V^-1 g_point),   S = U - W V^-1 W^T,
    delta_point = -V^-1 (g_point + W^T delta_cam)

(``g = J^T r``; the damping is added to U and V first). An iteration costs time linear in
the observations plus (6 n_c)^3 for the small dense Cholesky of S, instead of
(6 n_c + 3 n_p)^3 for the whole system; J itself is never formed, only its blocks, so
memory stays linear in the observations.

The gauge. The reprojection error does not change when the whole scene (cameras and points)
moves by a similarity: 3 rotations, 3 translations and a scale leave E unchanged, so the
normal equations are singular along these 7 directions and the minimum is not unique. Fixing
a gauge removes them. The cameras in ``fixed_cameras`` keep their pose (one fixed camera
removes the rotations and translations). With a single fixed camera f the scale is fixed as
COLMAP does, by holding one coordinate of the centre of a second camera k: k is the camera
farthest from f (the lowest index on a tie), and the coordinate is the axis
``a = argmax |C_k - C_f|`` along which their centres differ most. (A camera near f would fix
the scale only weakly: a nearly flat direction that the damping makes Levenberg-Marquardt
crawl along.) Two or more fixed cameras fix the scale by themselves.

Rotations are updated by a small rotation on the left, ``R <- exp([omega]x) R`` (omega in the
camera frame, ``exp`` by Rodrigues' formula), so they stay orthonormal; centres and points
are updated additively.

References: B. Triggs, P. McLauchlan, R. Hartley, A. Fitzgibbon, "Bundle adjustment - a
modern synthesis", Vision Algorithms: Theory and Practice, 2000 (sec. 6: the normal
equations, the Schur complement and the reduced camera system; sec. 9: gauge freedom);
Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., appendix A6 (A6.2
Levenberg-Marquardt, A6.3 sparse Levenberg-Marquardt, A6.4 its application to bundle
adjustment); K. Madsen, H. B. Nielsen, O. Tingleff, "Methods for non-linear least squares
problems", 2004, sec. 3.2 (the update of lambda used here).
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/bundle_adjustment.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import scipy.linalg

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_positive_finite,
    check_positive_int,
    check_same_length,
)
from course.provided.threads import blas_threads_for_cameras

# Levenberg-Marquardt settings, as Ceres' defaults: the first damping factor (the inverse
# of its initial trust region radius) and the clamp on the diagonal of J^T J used as D.
INITIAL_DAMPING = 1e-4
MIN_DIAGONAL, MAX_DIAGONAL = 1e-6, 1e32
# Dense blocks of the reduced camera system are formed for this many numbers at most at a
# time (8 MB), so that memory stays linear in the observations (see reduced_camera_matrix).
CHUNK_NUMBERS = 2**20




def build_visibility_matrix(
    camera_idx: np.ndarray, point_idx: np.ndarray, n_cameras: int, n_points: int
) -> np.ndarray:
    """Which camera sees which point.

    Args:
        camera_idx: (O,) integer camera index of each observation, in ``0 .. n_cameras - 1``.
        point_idx: (O,) integer point index of each observation, in ``0 .. n_points - 1``.
        n_cameras, n_points: the numbers of cameras and points (a camera or point may have
            no observation: its column or row is then all False).

    Returns:
        V (n_points, n_cameras) bool, ``V[j, i]`` True when camera i observes point j
        (rows are points, e.g. the tracks of a dataset, columns are cameras). An
        observation listed twice is simply True.

    Raises:
        ValueError: if the index arrays are not 1-D integer arrays of the same length (bool,
        float, numeric strings and complex values are refused), an index is out of range
        (negative indices are not allowed: they would wrap around), or a count is not an
        integer >= 0 (a bool or a float such as 3.0 is refused).
    """
    raise NotImplementedError("build_visibility_matrix in course/sfm/bundle_adjustment.py is not implemented yet")


def rotation_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([omega]x)`` (N, 3, 3) of axis-angle vectors ``omega`` (N, 3).

    Rodrigues' formula ``I + sin(t) [k]x + (1 - cos(t)) [k]x^2`` with ``t = |omega|`` and
    ``k = omega / t``; a zero vector gives the identity. (Provided.)
    """
    omega = np.asarray(omega, dtype=np.float64).reshape(-1, 3)
    theta = np.linalg.norm(omega, axis=1)
    k = omega / np.where(theta > 0, theta, 1.0)[:, None]
    Kx = np.zeros((len(omega), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    sin, cos = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + sin * Kx + (1.0 - cos) * (Kx @ Kx)


def reprojection_jacobians(
    K: np.ndarray,
    Cs: np.ndarray,
    Rs: np.ndarray,
    X: np.ndarray,
    camera_idx: np.ndarray,
    point_idx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Projection of every observation and its analytic Jacobians.

    With the point in the camera frame ``Y = R (X - C)`` and the pixel
    ``u = fx Y1 / Y3 + s Y2 / Y3 + cx``, ``v = fy Y2 / Y3 + cy`` (K upper triangular):

    - ``d uv / d Y`` (2, 3) = ``[[fx, s, -(fx Y1 + s Y2) / Y3], [0, fy, -fy Y2 / Y3]] / Y3``;
    - the point: ``d Y / d X = R``; the centre: ``d Y / d C = -R``;
    - the rotation, perturbed as ``exp([omega]x) R``: ``Y`` becomes ``Y + omega x Y``, so
      ``d Y / d omega = -[Y]x``, and a row ``a`` of ``d uv / d Y`` gives the row
      ``-a [Y]x = Y x a``.

    Args:
        K: (3, 3) intrinsics with last row (0, 0, 1).
        Cs: (n_c, 3) centres; Rs: (n_c, 3, 3) world-to-camera rotations; X: (n_p, 3) points.
        camera_idx, point_idx: (O,) the camera and the point of each observation.

    Returns:
        ``(uv_hat, J_cam, J_point, depth)``: the projections (O, 2), ``d uv_hat / d (omega,
        C)`` (O, 2, 6), ``d uv_hat / d X`` (O, 2, 3) and the depths ``Y3`` (O,).
    """
    raise NotImplementedError("reprojection_jacobians in course/sfm/bundle_adjustment.py is not implemented yet")


def reduced_camera_matrix(
    Z: np.ndarray, camera_idx: np.ndarray, point_idx: np.ndarray, n_cameras: int
) -> np.ndarray:
    """The (6 n_c, 6 n_c) matrix ``W V^-1 W^T`` of the Schur complement, as ``Z Z^T``.

    With the Cholesky factorisation ``V_j = L_j L_j^T`` of a point's block,
    ``V_j^-1 = L_j^-T L_j^-1``, so ``W V^-1 W^T = Z Z^T`` with ``Z = W L^-T``: ``Z`` (O, 6, 3)
    holds one block ``W_k L_j^-T`` per observation k (j its point). Camera blocks i, l get
    ``Z_k Z_m^T`` for every two observations k (by camera i) and m (by camera l) of the same
    point. The observations must be sorted by point.

    The points are taken in chunks: a chunk's blocks are laid out as one dense
    (6 n_c, 3 n_chunk) matrix, and ``Z Z^T`` is one symmetric BLAS product. A chunk holds at
    most ``CHUNK_NUMBERS`` numbers, so memory stays linear in the observations; the work is
    (6 n_c)^2 per point, which is right when most cameras see most points, as in this course
    (with many cameras that each see few points, a sparse product of the same matrices,
    e.g. with ``scipy.sparse.bsr_matrix``, does only the work needed).
    """
    raise NotImplementedError("reduced_camera_matrix in course/sfm/bundle_adjustment.py is not implemented yet")


@blas_threads_for_cameras  # one BLAS thread for a small reduced system (course/provided)
def bundle_adjustment(
    Cs: np.ndarray,
    Rs: np.ndarray,
    X: np.ndarray,
    K: np.ndarray,
    camera_idx: np.ndarray,
    point_idx: np.ndarray,
    uv: np.ndarray,
    fixed_cameras: Sequence[int] = (0,),
    *,
    max_iterations: int = 100,
    function_tolerance: float = 1e-6,
    parameter_tolerance: float = 1e-10,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Refine all camera poses and points by minimising the reprojection error.

    Levenberg-Marquardt on ``1/2 sum |pi(K, C, R, X) - uv|^2`` with the analytic sparse
    Jacobian (``reprojection_jacobians``), the points eliminated by the Schur complement
    (``reduced_camera_matrix``), and the gauge fixed as the module docstring says.

    Args:
        Cs: (n_c, 3) initial camera centres; Rs: (n_c, 3, 3) initial world-to-camera
            rotations, ``x ~ K R (X - C)``.
        X: (n_p, 3) initial points.
        K: (3, 3) intrinsics, shared by all cameras, invertible, last row (0, 0, 1); kept
            fixed.
        camera_idx, point_idx: (O,) integer camera and point of each observation.
        uv: (O, 2) observed pixels ``[u, v]``.
        fixed_cameras: a sequence of the indices of the cameras whose pose is held (at
            least one), e.g. ``(0,)``, not a bare int. With a single fixed camera f the
            scale is held too: camera k, the camera farthest from f (the lowest index on a
            tie), keeps coordinate ``a = argmax |C_k - C_f|`` of its centre at its initial
            value.
        max_iterations: the most Levenberg-Marquardt iterations (linear solves), an
            integer >= 1.
        function_tolerance: stop when an accepted step lowers the cost by less than this
            fraction of it; a finite number >= 0 (0: never stop for this reason).
        parameter_tolerance: stop when a step is shorter than this times the size of the
            parameters; a finite number >= 0 (0: never stop for this reason).

    Returns:
        ``(Cs, Rs, X, info)``: the refined centres (n_c, 3), rotations (n_c, 3, 3)
        (orthonormal, det +1) and points (n_p, 3), new arrays, and a dict ``info`` with

        - ``initial_error_px``, ``final_error_px``: mean reprojection error (the mean
          Euclidean distance in pixels over the observations) before and after;
        - ``initial_cost``, ``final_cost``: the cost ``1/2 sum of squared residuals``;
        - ``cost_history``: list of ``iterations + 1`` costs, before the first iteration
          and after each (unchanged after a refused step), for a cost-curve plot;
        - ``iterations``: the number of iterations done;
        - ``termination``: why it stopped;
        - ``scale_gauge``: ``(k, a)``, the camera and the coordinate of its centre that were
          held, or None when two or more cameras are fixed.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), no observations, indices out of range or not integers, rotations that
        are not rotations (all zeros included), a ``K`` that is all zeros, singular or
        whose last row is not ``(0, 0, 1)``, a ``fixed_cameras`` that is not a sequence
        (e.g. a bare int) or names no camera, a ``max_iterations`` that is not an integer
        >= 1 (a bool or a float such as 2.0 is refused), a ``function_tolerance`` or
        ``parameter_tolerance`` that is not a finite number >= 0, a point with fewer than
        2 observations, a point behind a camera that observes it, or cameras k and f at
        the same centre.
    """
    raise NotImplementedError("bundle_adjustment in course/sfm/bundle_adjustment.py is not implemented yet")
