"""What the geometry allows: a bundle adjustment over the whole camera, on exact matches.

Self-calibration can only be as good as the scene's geometry lets any method be. This
module answers "how well could the camera be known here?" the classical way: a bundle
adjustment over the focal lengths, the principal point, ``k1, k2``, every pose and every
point, started where the trainer starts (the COLMAP-like camera of ``transforms_*.json``)
and fed the *exact* projections of known surface points plus Gaussian noise of the
measured matching noise. What it reaches is the bound each target is read against.

It also draws the focal-depth valley of notebook 12: the best cost of the adjustment
when the focal length is held at ``(1 + delta) f_true`` and everything else is free.
Cameras that only translate in a plane (forward-facing) can trade focal length for depth
at almost no cost, so the valley is flat and the focal length is not observable; cameras
that turn around an object cannot, and the valley is sharp.

The camera model is module 12's (``course.evaluation.calibration.true_directions``): the
pixel ``(u, v)`` (centres at i + 0.5) sees the camera-frame ray ``(n_u.x, -n_u.y, -1)``
with ``n_u = n (1 + k1 r^2 + k2 r^4)``. Projection inverts the radial factor by Newton's
method (``course.provided.geometry.invert_radial``, which renders the datasets).

Public API
----------
``project(K, k, c2w, X) -> uv (P, 2)`` for one camera.
``bundle_bound(problem, start, noise_px, seed=0) -> dict`` the
    adjustment's result: the learned camera and its errors (as the trainer reports them).
``focal_valley(problem, start, deltas, noise_px=0.0) -> [cost per delta]``.
A ``problem`` is a dict with ``K`` (3, 3), ``k`` (2,), ``c2w`` (N, 4, 4), ``height``,
``width``, ``X`` (P, 3), ``uv`` (P, N, 2) and ``visible`` (P, N) bool: the truth and
the exact observations.
A ``start`` is a dict with ``K``, ``k`` and ``c2w``.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from course.evaluation.calibration import (
    camera_errors,
    image_pixels,
    pixel_ray_error,
    pose_errors_from_c2w,
    true_directions,
)
from course.provided.geometry import invert_radial


def project(K, k, c2w, X) -> np.ndarray:
    """Pixels (P, 2) of world points ``X`` (P, 3) in the camera ``K, k, c2w`` (OpenGL)."""
    X = np.asarray(X, dtype=np.float64)
    camera = (X - c2w[:3, 3]) @ c2w[:3, :3]
    depth = -camera[:, 2]
    n_u = np.stack([camera[:, 0] / depth, -camera[:, 1] / depth], axis=1)
    n = invert_radial(n_u, k)
    u = K[0, 0] * n[:, 0] + K[0, 1] * n[:, 1] + K[0, 2]
    v = K[1, 1] * n[:, 1] + K[1, 2]
    return np.stack([u, v], axis=1)


def _pack(K, k, c2w, X):
    poses = []
    for pose in c2w:
        poses += [*Rotation.from_matrix(pose[:3, :3]).as_rotvec(), *pose[:3, 3]]
    return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], k, poses, X.ravel()])


def _unpack(x, n_cameras: int, n_points: int, fix_focal=None):
    offset = 0
    if fix_focal is None:
        fx, fy = x[0], x[1]
        offset = 2
    else:
        fx, fy = fix_focal
    cx, cy, k1, k2 = x[offset : offset + 4]
    offset += 4
    poses = x[offset : offset + 6 * n_cameras].reshape(n_cameras, 6)
    X = x[offset + 6 * n_cameras :].reshape(n_points, 3)
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    c2w = np.tile(np.eye(4), (n_cameras, 1, 1))
    c2w[:, :3, :3] = Rotation.from_rotvec(poses[:, :3]).as_matrix()
    c2w[:, :3, 3] = poses[:, 3:]
    return K, np.array([k1, k2]), c2w, X


def _residuals(x, observed, visible, n_cameras, n_points, fix_focal):
    K, k, c2w, X = _unpack(x, n_cameras, n_points, fix_focal)
    out = []
    for j in range(n_cameras):
        seen = visible[:, j]
        out.append((project(K, k, c2w[j], X[seen]) - observed[seen, j]).ravel())
    return np.concatenate(out)


def _sparsity(visible, n_cameras, n_points, n_intrinsics):
    rows = int(visible.sum()) * 2
    pattern = lil_matrix((rows, n_intrinsics + 6 * n_cameras + 3 * n_points), dtype=int)
    row = 0
    for j in range(n_cameras):
        for p in np.flatnonzero(visible[:, j]):
            pattern[row : row + 2, :n_intrinsics] = 1
            start = n_intrinsics + 6 * j
            pattern[row : row + 2, start : start + 6] = 1
            start = n_intrinsics + 6 * n_cameras + 3 * p
            pattern[row : row + 2, start : start + 3] = 1
            row += 2
    return pattern


def _adjust(problem, start, observed, fix_focal=None):
    n_points, n_cameras = problem["visible"].shape
    x0 = _pack(start["K"], np.asarray(start["k"], float), start["c2w"], problem["X0"])
    if fix_focal is not None:
        x0 = x0[2:]
    n_intrinsics = 4 if fix_focal is not None else 6
    result = least_squares(
        _residuals,
        x0,
        jac_sparsity=_sparsity(problem["visible"], n_cameras, n_points, n_intrinsics),
        x_scale="jac",
        method="trf",
        max_nfev=200,
        args=(observed, problem["visible"], n_cameras, n_points, fix_focal),
    )
    return result, _unpack(result.x, n_cameras, n_points, fix_focal)


def _start_points(problem, start, seed: int) -> np.ndarray:
    """Initial points: the true ones moved by 1% of their depth (a triangulation's error)."""
    rng = np.random.default_rng(seed)
    centre = problem["c2w"][:, :3, 3].mean(0)
    scale = np.linalg.norm(problem["X"] - centre, axis=1, keepdims=True)
    return problem["X"] + 0.01 * scale * rng.normal(size=problem["X"].shape)


def bundle_bound(problem, start, noise_px: float, seed: int = 0) -> dict:
    """The bundle adjustment's camera from ``start`` on the exact matches + noise."""
    rng = np.random.default_rng(seed)
    observed = problem["uv"] + noise_px * rng.normal(size=problem["uv"].shape)
    problem = {**problem, "X0": _start_points(problem, start, seed)}
    result, (K, k, c2w, _) = _adjust(problem, start, observed)
    pixels = image_pixels(problem["height"], problem["width"], 2)
    ray_px, _ = pixel_ray_error(
        true_directions(K, k, pixels),
        true_directions(problem["K"], problem["k"], pixels),
        float(problem["K"][0, 0]),
    )
    rms = float(np.sqrt(np.mean(result.fun**2)))
    return {
        "pixel_ray_error_px": ray_px,
        **camera_errors(K, k, problem["K"], problem["k"]),
        **pose_errors_from_c2w(c2w, problem["c2w"]),
        "reprojection_rms_px": rms,
        "noise_px": noise_px,
        "observations": int(problem["visible"].sum()),
    }


def focal_valley(problem, start, deltas, noise_px: float = 0.0, seed: int = 0) -> list[float]:
    """The adjustment's RMS reprojection error (px) with the focal held at (1 + delta) f."""
    rng = np.random.default_rng(seed)
    observed = problem["uv"] + noise_px * rng.normal(size=problem["uv"].shape)
    problem = {**problem, "X0": _start_points(problem, start, seed)}
    costs = []
    for delta in deltas:
        focal = (problem["K"][0, 0] * (1 + delta), problem["K"][1, 1] * (1 + delta))
        result, _ = _adjust(problem, start, observed, fix_focal=focal)
        costs.append(float(np.sqrt(np.mean(result.fun**2))))
    return costs
