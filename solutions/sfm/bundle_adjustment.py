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


# BEGIN SOLUTION
def _check_indices(values, name: str, n: int) -> np.ndarray:
    """``values`` as a 1-D int64 array of indices in ``0 .. n - 1``, or ``ValueError``."""
    array = np.asarray(values)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of indices, got shape {array.shape}")
    if array.size == 0:
        return array.astype(np.int64)
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name} must hold integer indices, got dtype {array.dtype}")
    if array.min() < 0 or array.max() >= n:
        raise ValueError(
            f"{name} must be in 0 .. {n - 1}, got values from {array.min()} to {array.max()}"
        )
    return array.astype(np.int64)


# The solver keeps the per-observation blocks "entry-major": an (O, m, n) stack of blocks
# as an (m, n, O) array, so that each entry is one contiguous array over the observations.
# NumPy's ``@`` on a stack of tiny matrices loops over them one at a time; a product of
# entry-major blocks is a few multiply-adds of whole arrays (about 5 times faster here).


def _entry_major(blocks: np.ndarray) -> np.ndarray:
    """(O, m, n) blocks as a C-contiguous (m, n, O) array: a copy, unless ``blocks`` is
    itself a view of one (as ``reprojection_jacobians`` returns)."""
    return np.ascontiguousarray(np.moveaxis(blocks, 0, -1))


def _block_product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The blockwise ``A @ B`` of entry-major blocks (m, k, O) and (k, n, O): (m, n, O)."""
    m, k, n = A.shape[0], A.shape[1], B.shape[1]
    out = np.empty((m, n, A.shape[-1]))
    for a in range(m):
        for c in range(n):
            out[a, c] = A[a, 0] * B[0, c]
            for j in range(1, k):
                out[a, c] += A[a, j] * B[j, c]
    return out


def _symmetric_product(Z: np.ndarray, camera_idx, point_idx, n_cameras: int) -> np.ndarray:
    """``reduced_camera_matrix`` of entry-major blocks Z (6, 3, O), sorted by point.

    Each chunk of points is laid out as D (3, 6, n_c, m): D[j, a, camera, point] is entry
    (a, j) of that observation's block, so row (a, camera), column (j, point) of the dense
    matrix; the rows come out ordered (a, camera), and are put back as (camera, a).
    """
    n_points = int(point_idx[-1]) + 1
    chunk = max(1, CHUNK_NUMBERS // (18 * n_cameras))
    S = np.zeros((6 * n_cameras, 6 * n_cameras), order="F")
    for first in range(0, n_points, chunk):
        start, stop = np.searchsorted(point_idx, [first, first + chunk])
        m = min(chunk, n_points - first)
        dense = np.zeros((3, 6, n_cameras * m))
        dense[:, :, camera_idx[start:stop] * m + point_idx[start:stop] - first] = Z[
            :, :, start:stop
        ].transpose(1, 0, 2)
        for j in range(3):  # S += D_j D_j^T, the upper triangle only (BLAS syrk)
            rows = dense[j].reshape(6 * n_cameras, m)
            S = scipy.linalg.blas.dsyrk(1.0, rows.T, beta=1.0, c=S, trans=1, overwrite_c=True)
    S = np.triu(S) + np.triu(S, 1).T
    order = (np.arange(6)[None, :] * n_cameras + np.arange(n_cameras)[:, None]).ravel()
    return S[np.ix_(order, order)]


# END SOLUTION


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
    # BEGIN SOLUTION
    n_cameras = check_positive_int(n_cameras, "n_cameras", minimum=0)
    n_points = check_positive_int(n_points, "n_points", minimum=0)
    camera_idx = _check_indices(camera_idx, "camera_idx", n_cameras)
    point_idx = _check_indices(point_idx, "point_idx", n_points)
    check_same_length(camera_idx, point_idx, "camera_idx", "point_idx")
    V = np.zeros((n_points, n_cameras), dtype=bool)
    V[point_idx, camera_idx] = True
    return V
    # END SOLUTION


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
    # BEGIN SOLUTION
    # Entry-major (see _entry_major): R[i, j] and Y[i] are arrays over the observations.
    R = np.moveaxis(Rs, 0, -1)[:, :, camera_idx]  # (3, 3, O)
    D = (X[point_idx] - Cs[camera_idx]).T  # X - C, (3, O)
    Y = R[:, 0] * D[0] + R[:, 1] * D[1] + R[:, 2] * D[2]  # R (X - C), (3, O)
    z = Y[2]
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    uv_hat = np.stack([(fx * Y[0] + s * Y[1]) / z + K[0, 2], fy * Y[1] / z + K[1, 2]])

    J_Y = np.zeros((2, 3, len(z)))
    J_Y[0, 0] = fx / z
    J_Y[0, 1] = s / z
    J_Y[0, 2] = -(fx * Y[0] + s * Y[1]) / z**2
    J_Y[1, 1] = fy / z
    J_Y[1, 2] = -fy * Y[1] / z**2

    J_point = _block_product(J_Y, R)  # d uv / d Y @ R, (2, 3, O)
    J_rotation = np.empty_like(J_Y)  # Y x a for each row a of d uv / d Y
    for r in range(2):
        a = J_Y[r]
        J_rotation[r] = [
            Y[1] * a[2] - Y[2] * a[1],
            Y[2] * a[0] - Y[0] * a[2],
            Y[0] * a[1] - Y[1] * a[0],
        ]
    J_cam = np.concatenate([J_rotation, -J_point], axis=1)  # (2, 6, O)
    # Back to one block per observation (views: the solver takes them entry-major again).
    return uv_hat.T, np.moveaxis(J_cam, -1, 0), np.moveaxis(J_point, -1, 0), z
    # END SOLUTION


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
    # BEGIN SOLUTION
    return _symmetric_product(_entry_major(Z), camera_idx, point_idx, n_cameras)
    # END SOLUTION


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
    # BEGIN SOLUTION
    Cs = check_array(Cs, "Cs", (None, 3), min_rows=1)
    n_cameras = len(Cs)
    Rs = check_array(Rs, "Rs", (n_cameras, 3, 3))
    X = check_array(X, "X", (None, 3), min_rows=1)
    n_points = len(X)
    K = check_intrinsics(K)
    K = K / K[2, 2]
    uv = check_array(uv, "uv", (None, 2), min_rows=1)
    camera_idx = _check_indices(camera_idx, "camera_idx", n_cameras)
    point_idx = _check_indices(point_idx, "point_idx", n_points)
    check_same_length(camera_idx, uv, "camera_idx", "uv")
    check_same_length(point_idx, uv, "point_idx", "uv")
    orthonormal = np.abs(Rs @ Rs.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2)) < 1e-6
    bad = np.flatnonzero(~orthonormal | (np.linalg.det(Rs) < 0))
    if len(bad):
        raise ValueError(f"Rs[{bad[0]}] is not a rotation (R R^T = I and det R = +1 needed)")
    if (
        isinstance(fixed_cameras, str | bytes)
        or not isinstance(fixed_cameras, Iterable)
        or (isinstance(fixed_cameras, np.ndarray) and fixed_cameras.ndim == 0)
    ):
        raise ValueError(
            "fixed_cameras must be a sequence of camera indices, e.g. (0,), got "
            f"{type(fixed_cameras).__name__} {fixed_cameras!r}"
        )
    fixed = _check_indices(list(fixed_cameras), "fixed_cameras", n_cameras)
    if len(fixed) == 0:
        raise ValueError("fixed_cameras must name at least one camera: the gauge is free")
    counts = np.bincount(point_idx, minlength=n_points)
    if counts.min() < 2:
        j = int(np.argmin(counts))
        raise ValueError(f"every point needs at least 2 observations; point {j} has {counts[j]}")
    max_iterations = check_positive_int(max_iterations, "max_iterations")
    function_tolerance = check_positive_finite(function_tolerance, "function_tolerance", zero=True)
    parameter_tolerance = check_positive_finite(
        parameter_tolerance, "parameter_tolerance", zero=True
    )

    # Sort the observations by point (reduced_camera_matrix needs it, and the sums over
    # each point's observations become sums of contiguous runs); the order of the
    # residuals does not change the problem.
    order = np.lexsort((camera_idx, point_idx))
    camera_idx, point_idx, uv = camera_idx[order], point_idx[order], uv[order]
    first_of_point = np.searchsorted(point_idx, np.arange(n_points))
    # Each camera's observations as one contiguous run, for the camera blocks.
    by_camera = np.argsort(camera_idx, kind="stable")
    first_of_camera = np.searchsorted(camera_idx[by_camera], np.arange(n_cameras + 1))

    # The gauge: which camera parameters (omega, C) may change.
    free = np.ones((n_cameras, 6), dtype=bool)
    free[fixed] = False
    scale_gauge = None
    if len(np.unique(fixed)) == 1 and n_cameras > 1:
        f = int(fixed[0])
        distance = np.linalg.norm(Cs - Cs[f], axis=1)
        distance[fixed] = -1.0
        k = int(np.argmax(distance))
        baseline = np.abs(Cs[k] - Cs[f])
        if baseline.max() <= 1e-12 * max(1.0, np.abs(Cs).max()):
            raise ValueError(
                f"cameras {f} (fixed) and {k} have the same centre: holding a coordinate of "
                f"camera {k}'s centre cannot fix the scale"
            )
        scale_gauge = (k, int(np.argmax(baseline)))
        free[k, 3 + scale_gauge[1]] = False
    free = free.ravel()

    def linearise(Cs, Rs, X):
        """Residuals (2, O), J_cam (2, 6, O), J_point (2, 3, O) entry-major, depths (O,)."""
        uv_hat, J_cam, J_point, depth = reprojection_jacobians(K, Cs, Rs, X, camera_idx, point_idx)
        return _entry_major(uv_hat - uv), _entry_major(J_cam), _entry_major(J_point), depth

    residuals, J_cam, J_point, depth = linearise(Cs, Rs, X)
    if depth.min() <= 0:
        k = int(np.argmin(depth))
        raise ValueError(
            f"point {point_idx[k]} is behind camera {camera_idx[k]} (depth {depth[k]:.3g}): "
            "remove such observations first"
        )
    cost = 0.5 * float(np.sum(residuals**2))
    initial_error = float(np.mean(np.linalg.norm(residuals, axis=0)))
    history = [cost]
    damping, nu = INITIAL_DAMPING, 2.0
    termination = f"reached max_iterations={max_iterations}"
    iteration = 0
    new_jacobian = True

    while iteration < max_iterations:
        iteration += 1
        if new_jacobian:
            # The blocks of J^T J and of the gradient g = J^T r (see the module docstring),
            # from the entry-major Jacobians: J_cam[r] is row r (u or v) of every
            # observation's (2, 6) block, a (6, O) array.
            U = np.zeros((n_cameras, 6, 6))
            g_cam = np.zeros((n_cameras, 6))
            J_cam_c, residuals_c = J_cam[:, :, by_camera], residuals[:, by_camera]
            for i in range(n_cameras):
                run = slice(first_of_camera[i], first_of_camera[i + 1])
                for r in range(2):
                    J = J_cam_c[r, :, run]  # (6, n): the camera's rows of J
                    U[i] += J @ J.T
                    g_cam[i] += J @ residuals_c[r, run]
            J_point_T = J_point.transpose(1, 0, 2)
            V = np.add.reduceat(_block_product(J_point_T, J_point), first_of_point, axis=-1)
            V = np.moveaxis(V, -1, 0)  # (n_p, 3, 3)
            g_point = np.add.reduceat(
                J_point[0] * residuals[0] + J_point[1] * residuals[1], first_of_point, axis=-1
            ).T  # (n_p, 3)
            # W's blocks J_cam^T J_point are never formed: every product with W is taken
            # through J_cam and J_point, which hold half the numbers (2 x 9 against 6 x 3).
            # Marquardt's damping matrix D = diag(J^T J), clamped as in Ceres.
            D_cam = np.clip(np.diagonal(U, axis1=1, axis2=2), MIN_DIAGONAL, MAX_DIAGONAL)
            D_point = np.clip(np.diagonal(V, axis1=1, axis2=2), MIN_DIAGONAL, MAX_DIAGONAL)
            new_jacobian = False

        # The damped normal equations with the points eliminated, S delta_cam = b, using
        # V^-1 = L^-T L^-1 from the Cholesky factors of the damped point blocks.
        try:
            L = np.linalg.cholesky(V + damping * D_point[:, :, None] * np.eye(3))
        except np.linalg.LinAlgError:  # not positive definite: damp more
            history.append(cost)
            damping, nu = damping * nu, 2 * nu
            continue
        L_inv = np.linalg.inv(L)
        L_inv_T = L_inv.transpose(0, 2, 1)
        # Z = W L^-T = J_cam^T (J_point L^-T), one 6 x 3 block per observation.
        P = _block_product(J_point, _entry_major(L_inv_T)[:, :, point_idx])  # (2, 3, O)
        Z = _block_product(J_cam.transpose(1, 0, 2), P)  # (6, 3, O)
        S = -_symmetric_product(Z, camera_idx, point_idx, n_cameras)
        # W V^-1 g_point = J_cam^T (P (L^-1 g_point)), one 6-vector per observation.
        h = np.einsum("pij,pj->ip", L_inv, g_point)[:, point_idx]  # (3, O)
        q = P[:, 0] * h[0] + P[:, 1] * h[1] + P[:, 2] * h[2]  # (2, O)
        W_V_g = J_cam[0] * q[0] + J_cam[1] * q[1]  # (6, O)
        b = np.zeros((n_cameras, 6))
        for i in range(n_cameras):
            run = by_camera[first_of_camera[i] : first_of_camera[i + 1]]
            S[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] += U[i] + damping * np.diag(D_cam[i])
            b[i] = W_V_g[:, run].sum(axis=1) - g_cam[i]  # -(g_cam - W V^-1 g_point)
        # Solve for the free camera parameters only (the fixed ones do not move), then
        # back-substitute for the points.
        delta_cam = np.zeros(6 * n_cameras)
        if free.any():
            try:
                factor = scipy.linalg.cho_factor(S[np.ix_(free, free)])
            except np.linalg.LinAlgError:  # not positive definite: damp more
                history.append(cost)
                damping, nu = damping * nu, 2 * nu
                continue
            delta_cam[free] = scipy.linalg.cho_solve(factor, b.ravel()[free])
        delta_cam = delta_cam.reshape(n_cameras, 6)
        # W^T delta_cam = J_point^T (J_cam delta_cam), one 3-vector per observation.
        J_cam_delta = np.einsum("rao,ao->ro", J_cam, delta_cam.T[:, camera_idx])  # (2, O)
        W_T_delta = J_point[0] * J_cam_delta[0] + J_point[1] * J_cam_delta[1]  # (3, O)
        rhs = g_point + np.add.reduceat(W_T_delta, first_of_point, axis=-1).T
        delta_point = -np.einsum("pij,pj->pi", L_inv_T @ L_inv, rhs)

        new_Cs = Cs + delta_cam[:, 3:]
        new_Rs = rotation_exp(delta_cam[:, :3]) @ Rs
        new_X = X + delta_point
        new = linearise(new_Cs, new_Rs, new_X)
        new_cost = 0.5 * float(np.sum(new[0] ** 2))
        # The gain ratio: the actual decrease over the decrease the linear model predicts,
        # 1/2 step^T (lambda D step - g).
        step = np.concatenate([delta_cam.ravel(), delta_point.ravel()])
        gradient = np.concatenate([g_cam.ravel(), g_point.ravel()])
        D = np.concatenate([D_cam.ravel(), D_point.ravel()])
        predicted = 0.5 * float(step @ (damping * D * step - gradient))
        rho = (cost - new_cost) / predicted if predicted > 0 else -1.0
        if rho > 0 and new[3].min() > 0:  # better, and no point behind a camera
            decrease = (cost - new_cost) / cost if cost > 0 else 0.0
            Cs, Rs, X, cost = new_Cs, new_Rs, new_X, new_cost
            residuals, J_cam, J_point, depth = new
            new_jacobian = True
            damping *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            history.append(cost)
            if decrease < function_tolerance:
                termination = f"relative decrease of the cost below {function_tolerance:g}"
                break
        else:  # refused: a shorter step, nearer the gradient direction
            history.append(cost)
            damping, nu = damping * nu, 2 * nu
        size = np.linalg.norm(Cs) + np.linalg.norm(X)
        if np.linalg.norm(step) <= parameter_tolerance * (size + parameter_tolerance):
            termination = f"step below parameter_tolerance={parameter_tolerance:g}"
            break

    info = {
        "initial_error_px": initial_error,
        "final_error_px": float(np.mean(np.linalg.norm(residuals, axis=0))),
        "initial_cost": history[0],
        "final_cost": cost,
        "cost_history": history,
        "iterations": iteration,
        "termination": termination,
        "scale_gauge": scale_gauge,
    }
    return Cs, Rs, X, info
    # END SOLUTION
