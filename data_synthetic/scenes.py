"""Random synthetic scenes with known ground truth, generated in memory.

The autograder builds its test cases from these: a two-view problem for the fundamental
matrix, RANSAC, the essential matrix and triangulation, and a multi-view scene for PnP
and bundle adjustment. Everything is deterministic given ``seed`` (or ``rng``).

Hidden cases: an integer seed is combined with the environment variable
``COURSE_CASE_SEED`` when it is set (see :func:`case_rng`), so the graded run of a class
(the Gradescope autograder sets a value drawn when it is built) draws other cases than
the visible tests, and an answer hard-coded to the visible cases fails. Unset, or ``0``,
the cases are the visible ones.

Conventions (as in the course): a pose is ``(C, R)``, ``C`` the camera centre in the world
and ``R`` world-to-camera, so ``x ~ K R (X - C)``; pixels are ``[u, v]`` = (column, row)
with pixel centres at integer coordinates (OpenCV), so an image of size ``(W, H)`` covers
``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``. ``F`` satisfies ``x2^T F x1 = 0`` and
has unit Frobenius norm. The world is z-up.

Public API
----------
``random_intrinsics(rng, width=800, height=600) -> K``
``two_view_problem(n_points=200, *, ...) -> TwoViewProblem``
``pure_rotation_problem(n_points=200, *, ...) -> TwoViewProblem``  (zero baseline)
``multi_view_scene(n_views=5, n_points=500, *, ...) -> MultiViewScene``
``sampson_error_px(F, x1, x2) -> (N,)`` the generator's own Sampson distance, so that the
data never depends on code students write; ``random_pixels`` and ``place_outliers``, the
outlier sampler shared with ``data_synthetic.building``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from course.provided.checks import check_array, check_rng
from course.provided.geometry import depth, fundamental_from_poses, look_at, project

__all__ = [
    "MultiViewScene",
    "TwoViewProblem",
    "multi_view_scene",
    "place_outliers",
    "pure_rotation_problem",
    "random_pixels",
    "random_intrinsics",
    "case_rng",
    "sampson_error_px",
    "two_view_problem",
]

CASE_SEED_ENV = "COURSE_CASE_SEED"


def case_rng(seed=None) -> np.random.Generator:
    """The generator of a test case: ``seed`` (an int, a Generator or None) as
    ``check_rng`` makes it, or, when ``COURSE_CASE_SEED`` is set to a non-zero integer
    and ``seed`` is an int, a stream keyed by both (the hidden cases)."""
    key = os.environ.get(CASE_SEED_ENV, "").strip()
    if key in ("", "0") or isinstance(seed, np.random.Generator) or seed is None:
        return check_rng(seed)
    try:
        return np.random.default_rng([int(key), int(seed)])
    except ValueError:
        raise ValueError(f"{CASE_SEED_ENV} must be a non-negative integer, got {key!r}") from None


# Margin (px) between true projections and the image border, so that pixel noise of a
# few px keeps observations inside the image.
BORDER_PX = 8.0


def random_intrinsics(rng=None, width: int = 800, height: int = 600) -> np.ndarray:
    """A plausible pinhole ``K`` (3, 3) for a ``width x height`` image.

    Focal length ``fx`` uniform in 400..1000 px, ``fy`` within 0.5..2 % of ``fx`` (never
    equal), principal point within 3 % of the image size from the centre
    ``((W - 1) / 2, (H - 1) / 2)``, no skew. ``rng``: None, an int seed or a Generator.
    """
    rng = case_rng(rng)
    if width < 2 or height < 2:
        raise ValueError(f"width and height must be at least 2, got {width} x {height}")
    fx = rng.uniform(400.0, 1000.0)
    fy = fx * (1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.005, 0.02))
    cx = (width - 1) / 2 + rng.uniform(-0.03, 0.03) * width
    cy = (height - 1) / 2 + rng.uniform(-0.03, 0.03) * height
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sampson_error_px(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Sampson distance (N,) in pixels of correspondences ``x1``, ``x2`` (N, 2) under ``F``.

    ``sqrt((x2^T F x1)^2 / ((F x1)_1^2 + (F x1)_2^2 + (F^T x2)_1^2 + (F^T x2)_2^2))``, the
    first-order geometric error (Hartley & Zisserman, eq. 11.9). ``F`` may also be
    (N, 3, 3), one matrix per correspondence.
    """
    h1 = np.hstack([x1, np.ones((len(x1), 1))])
    h2 = np.hstack([x2, np.ones((len(x2), 1))])
    F = np.asarray(F, dtype=np.float64)
    if F.ndim == 2:
        Fx1 = h1 @ F.T
        Ftx2 = h2 @ F
    else:
        Fx1 = np.einsum("nij,nj->ni", F, h1)
        Ftx2 = np.einsum("nji,nj->ni", F, h2)
    algebraic = np.sum(h2 * Fx1, axis=1)
    gradient = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return np.abs(algebraic) / np.sqrt(np.maximum(gradient, 1e-300))


def _inside(x: np.ndarray, image_size: tuple[int, int], margin: float) -> np.ndarray:
    """(N,) bool: pixels at least ``margin`` px inside the image of size ``(W, H)``."""
    width, height = image_size
    return (
        (x[:, 0] >= margin - 0.5)
        & (x[:, 0] <= width - 0.5 - margin)
        & (x[:, 1] >= margin - 0.5)
        & (x[:, 1] <= height - 0.5 - margin)
    )


def random_pixels(rng: np.random.Generator, n: int, image_size: tuple[int, int]) -> np.ndarray:
    """(n, 2) pixels uniform over an image of size ``(W, H)`` (``-0.5 <= u < W - 0.5``)."""
    width, height = image_size
    return np.column_stack([rng.uniform(-0.5, width - 0.5, n), rng.uniform(-0.5, height - 0.5, n)])


def _roll(angle: float) -> np.ndarray:
    """Rotation about the camera's optical axis (z), applied after ``look_at``."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _check_intrinsics(K, rng, image_size) -> np.ndarray:
    if K is None:
        return random_intrinsics(rng, *image_size)
    K = check_array(K, "K", (3, 3))
    if K[2, 2] == 0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must have positive focal lengths and K[2, 2] != 0, got\n{K}")
    return K / K[2, 2]


def _check_fraction(value: float, name: str) -> float:
    if not 0.0 <= value < 1.0:
        raise ValueError(f"{name} must be in [0, 1), got {value}")
    return float(value)


def place_outliers(
    rng: np.random.Generator,
    n_outliers: int,
    n_total: int,
    image_size: tuple[int, int],
    distance,
    min_px: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Choose outliers: ``n_outliers`` of ``n_total`` indices and a random in-image pixel
    for each whose ``distance(indices (M,), pixels (M, 2)) -> (M,)`` from the true data is at
    least ``min_px``. Rejection sampling, vectorised per round.

    Returns:
        indices (n_outliers,) sorted, pixels (n_outliers, 2).
    """
    index = np.sort(rng.choice(n_total, size=n_outliers, replace=False))
    pixels = np.zeros((n_outliers, 2))
    todo = np.arange(n_outliers)
    for _ in range(1000):
        if len(todo) == 0:
            return index, pixels
        candidates = random_pixels(rng, len(todo), image_size)
        ok = distance(index[todo], candidates) >= min_px
        pixels[todo[ok]] = candidates[ok]
        todo = todo[~ok]
    raise RuntimeError(
        f"could not place outliers at least {min_px} px from their true position; "
        "lower outlier_min_px"
    )


# ----------------------------------------------------------------------------- two views


@dataclass
class TwoViewProblem:
    """Two calibrated views of N points, with noise and outliers (see ``two_view_problem``).

    Attributes:
        K1, K2: (3, 3) intrinsics. C1, R1, C2, R2: the poses, ``x ~ K R (X - C)``.
        X: (N, 3) world points, in front of both cameras.
        x1, x2: (N, 2) observed pixels (Gaussian noise; ``x2`` replaced for outliers).
        x1_true, x2_true: (N, 2) noise-free projections of ``X``.
        is_outlier: (N,) bool, True where ``x2`` is an outlier.
        F: (3, 3) true fundamental matrix, ``x2^T F x1 = 0``, unit Frobenius norm; all
            zeros for a pure rotation (zero baseline), where it is undefined.
        image_size: ``(W, H)`` of both images.
        H: (3, 3) true homography ``x2 ~ H x1`` (unit Frobenius norm) when the points are
            planar or the baseline is zero, else None.
    """

    K1: np.ndarray
    K2: np.ndarray
    C1: np.ndarray
    R1: np.ndarray
    C2: np.ndarray
    R2: np.ndarray
    X: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    x1_true: np.ndarray
    x2_true: np.ndarray
    is_outlier: np.ndarray
    F: np.ndarray
    image_size: tuple[int, int]
    H: np.ndarray | None = None


def _transfer_error(H: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(N,) distance in image 2 between ``x2`` and ``H x1``."""
    mapped = np.hstack([x1, np.ones((len(x1), 1))]) @ H.T
    return np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - x2, axis=1)


def two_view_problem(
    n_points: int = 200,
    *,
    K: np.ndarray | None = None,
    noise_px: float = 0.0,
    outlier_fraction: float = 0.0,
    outlier_min_px: float = 10.0,
    seed=0,
    baseline: float = 1.0,
    planar: bool = False,
    image_size: tuple[int, int] = (800, 600),
) -> TwoViewProblem:
    """Two views of ``n_points`` points, with the true F, noise and outliers.

    The scene: points in a 3 x 3 x 3 box (or, with ``planar=True``, on a tilted plane)
    around the origin; camera 1 about 6 units away looking at it, camera 2 ``baseline``
    units to the side (and a little forwards or backwards), looking at a point near the
    origin, so the views converge (about 10 degrees for the default baseline) and both
    have a small random roll. Points are kept only when they project at least 8 px inside
    both images. ``K`` defaults to ``random_intrinsics`` (the same K for both views).

    Observations get Gaussian noise of std ``noise_px`` on each coordinate in both images
    (they can leave the image only when the noise is comparable to the 8 px margin).
    Then exactly ``round(outlier_fraction * n_points)`` correspondences, at random
    positions in the arrays, have ``x2`` replaced by a random in-image pixel whose Sampson
    distance to the true ``F`` (from the observed ``x1``) is at least ``outlier_min_px``.

    ``baseline=0`` gives a pure rotation: no parallax, ``F`` undefined (returned as zeros)
    and ``H`` the infinite homography; outliers are then at least ``outlier_min_px`` from
    ``H x1``. ``seed``: an int or a numpy Generator.
    """
    rng = case_rng(seed)
    if int(n_points) < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    n_points = int(n_points)
    if noise_px < 0:
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    outlier_fraction = _check_fraction(outlier_fraction, "outlier_fraction")
    if baseline < 0:
        raise ValueError(f"baseline must be >= 0, got {baseline}")
    K = _check_intrinsics(K, rng, image_size)

    distance = 6.0
    azimuth = rng.uniform(0, 2 * np.pi)
    towards = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])  # from the scene to camera 1
    side = np.array([-towards[1], towards[0], 0.0])
    C1 = distance * towards + np.array([0.0, 0.0, rng.uniform(-1.0, 1.0)])
    R1 = _roll(rng.uniform(-0.1, 0.1)) @ look_at(C1, rng.normal(0, 0.1, 3))
    if baseline > 0:
        # Mostly sideways, with some forward and vertical motion: a general translation.
        direction = side * rng.choice([-1.0, 1.0]) + towards * rng.uniform(-0.3, 0.3)
        direction[2] = rng.uniform(-0.2, 0.2)
        C2 = C1 + baseline * direction / np.linalg.norm(direction)
        target2 = rng.normal(0, 0.1, 3)
    else:
        C2 = C1.copy()
        # Turn the camera instead: look about 9 degrees to the side of the scene centre.
        target2 = side * rng.choice([-1.0, 1.0]) * 0.16 * distance + rng.normal(0, 0.05, 3)
    R2 = _roll(rng.uniform(-0.1, 0.1)) @ look_at(C2, target2)

    if planar:
        # A plane through (near) the origin, its normal within ~40 degrees of camera 1.
        normal = towards + rng.normal(0, 0.45, 3)
        normal /= np.linalg.norm(normal)
        e1 = np.cross(normal, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        offset = rng.normal(0, 0.1, 3)

    X = np.zeros((0, 3))
    for _ in range(100):
        m = 4 * n_points + 100
        if planar:
            ab = rng.uniform(-1.8, 1.8, (m, 2))
            candidates = offset + ab[:, :1] * e1 + ab[:, 1:] * e2
        else:
            candidates = rng.uniform(-1.5, 1.5, (m, 3))
        ok = (depth(C1, R1, candidates) > 0.5) & (depth(C2, R2, candidates) > 0.5)
        ok &= _inside(project(K, C1, R1, candidates), image_size, BORDER_PX)
        ok &= _inside(project(K, C2, R2, candidates), image_size, BORDER_PX)
        X = np.vstack([X, candidates[ok]])
        if len(X) >= n_points:
            break
    else:
        raise RuntimeError("could not place the points inside both images; check K")
    X = X[:n_points]

    x1_true = project(K, C1, R1, X)
    x2_true = project(K, C2, R2, X)
    x1 = x1_true + rng.normal(0.0, noise_px, x1_true.shape) if noise_px > 0 else x1_true.copy()
    x2 = x2_true + rng.normal(0.0, noise_px, x2_true.shape) if noise_px > 0 else x2_true.copy()

    H = None
    if baseline > 0:
        F = fundamental_from_poses(K, C1, R1, K, C2, R2)
        if planar:
            # Plane n.X = d in world; H = K2 (R - t n1^T / d1) K1^-1 in camera-1 coordinates.
            R = R2 @ R1.T
            t = R2 @ (C1 - C2)
            n1 = R1 @ normal
            d1 = normal @ offset - normal @ C1  # signed distance of the plane from C1
            H = K @ (R + np.outer(t, n1) / d1) @ np.linalg.inv(K)
            H /= np.linalg.norm(H)
    else:
        F = np.zeros((3, 3))
        H = K @ R2 @ R1.T @ np.linalg.inv(K)
        H /= np.linalg.norm(H)

    is_outlier = np.zeros(n_points, dtype=bool)
    n_outliers = int(round(outlier_fraction * n_points))
    if n_outliers:
        if baseline > 0:

            def error(i, pixels):
                return sampson_error_px(F, x1[i], pixels)
        else:

            def error(i, pixels):
                return _transfer_error(H, x1[i], pixels)

        index, pixels = place_outliers(rng, n_outliers, n_points, image_size, error, outlier_min_px)
        x2[index] = pixels
        is_outlier[index] = True

    return TwoViewProblem(
        K1=K,
        K2=K.copy(),
        C1=C1,
        R1=R1,
        C2=C2,
        R2=R2,
        X=X,
        x1=x1,
        x2=x2,
        x1_true=x1_true,
        x2_true=x2_true,
        is_outlier=is_outlier,
        F=F,
        image_size=tuple(image_size),
        H=H,
    )


def pure_rotation_problem(n_points: int = 200, **kwargs) -> TwoViewProblem:
    """A degenerate two-view problem: both cameras at the same centre (zero baseline).

    Same keywords as ``two_view_problem`` (except ``baseline``). F is undefined (zeros);
    ``H`` maps image 1 to image 2 exactly.
    """
    if "baseline" in kwargs:
        raise ValueError("pure_rotation_problem has zero baseline; do not pass baseline")
    return two_view_problem(n_points, baseline=0.0, **kwargs)


# ----------------------------------------------------------------------------- many views


@dataclass
class MultiViewScene:
    """V cameras observing P points (see ``multi_view_scene``).

    Attributes:
        K: (3, 3) intrinsics shared by all cameras.
        Cs: (V, 3) camera centres; Rs: (V, 3, 3) world-to-camera rotations.
        X: (P, 3) world points; colors: (P, 3) uint8.
        camera_idx, point_idx: (O,) 0-based camera and point of each observation, sorted
            by point, then camera; every point has at least 2 observations.
        uv: (O, 2) observed pixels (noise, outliers); uv_true: (O, 2) true projections.
        is_outlier: (O,) bool.
        image_size: ``(W, H)``.
    """

    K: np.ndarray
    Cs: np.ndarray
    Rs: np.ndarray
    X: np.ndarray
    colors: np.ndarray
    camera_idx: np.ndarray
    point_idx: np.ndarray
    uv: np.ndarray
    uv_true: np.ndarray
    is_outlier: np.ndarray
    image_size: tuple[int, int]

    def dataset_rows(self) -> list[tuple[int, tuple, list[tuple[int, float, float]]]]:
        """The scene as rows for ``course.data.sfm_dataset.write_sfm_dataset``.

        Camera ``c`` is image ``c + 1``; each point becomes one row in the file of the
        first camera that sees it, with its observed pixels.
        """
        starts = np.searchsorted(self.point_idx, np.arange(len(self.X) + 1))
        rows = []
        for p in range(len(self.X)):  # writing text row by row is inherently a loop
            sl = slice(starts[p], starts[p + 1])
            cams = self.camera_idx[sl] + 1
            obs = [
                (int(c), float(u), float(v)) for c, (u, v) in zip(cams, self.uv[sl], strict=True)
            ]
            rows.append((int(cams[0]), tuple(int(c) for c in self.colors[p]), obs))
        return rows


def multi_view_scene(
    n_views: int = 5,
    n_points: int = 500,
    *,
    K: np.ndarray | None = None,
    noise_px: float = 0.0,
    outlier_fraction: float = 0.0,
    outlier_min_px: float = 10.0,
    seed=0,
    image_size: tuple[int, int] = (800, 600),
    dropout: float = 0.15,
) -> MultiViewScene:
    """``n_views`` cameras around ``n_points`` points, with observations, noise and outliers.

    Points fill a 4 x 4 x 2.5 box around the origin. The cameras stand on an arc at about
    8 units from it, 15 degrees apart (less when there are many views, at most 330 degrees
    in all), at slightly varying heights, each looking at a point near the origin with a
    small roll. A point is observed by a camera when it lies in front of it and projects
    at least 8 px inside the image; each such observation is then dropped with
    probability ``dropout`` (as a feature detector misses some), and only points left with
    at least 2 observations are kept. ``K`` defaults to ``random_intrinsics``.

    Every observation gets Gaussian noise of std ``noise_px`` per coordinate; then exactly
    ``round(outlier_fraction * O)`` observations at random are replaced by an in-image
    pixel at least ``outlier_min_px`` from the true projection.
    """
    rng = case_rng(seed)
    if int(n_views) < 2 or int(n_points) < 1:
        raise ValueError(f"need n_views >= 2 and n_points >= 1, got {n_views} and {n_points}")
    n_views, n_points = int(n_views), int(n_points)
    if noise_px < 0:
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    outlier_fraction = _check_fraction(outlier_fraction, "outlier_fraction")
    dropout = _check_fraction(dropout, "dropout")
    K = _check_intrinsics(K, rng, image_size)

    step = np.radians(min(15.0, 330.0 / max(n_views - 1, 1)))
    angles = rng.uniform(0, 2 * np.pi) + step * (np.arange(n_views) - (n_views - 1) / 2)
    angles += rng.normal(0, 0.1 * step, n_views)
    radius = 8.0 * rng.uniform(0.9, 1.1, n_views)
    Cs = np.column_stack(
        [radius * np.cos(angles), radius * np.sin(angles), rng.uniform(0.5, 2.0, n_views)]
    )
    Rs = np.stack([_roll(rng.uniform(-0.08, 0.08)) @ look_at(C, rng.normal(0, 0.2, 3)) for C in Cs])

    X = np.zeros((0, 3))
    V = np.zeros((0, n_views), dtype=bool)
    for _ in range(100):
        m = 3 * n_points + 100
        candidates = rng.uniform(-1, 1, (m, 3)) * [2.0, 2.0, 1.25]
        seen = np.zeros((m, n_views), dtype=bool)
        for c in range(n_views):
            seen[:, c] = (depth(Cs[c], Rs[c], candidates) > 0.5) & _inside(
                project(K, Cs[c], Rs[c], candidates), image_size, BORDER_PX
            )
        seen &= rng.random(seen.shape) >= dropout
        keep = seen.sum(axis=1) >= 2
        X = np.vstack([X, candidates[keep]])
        V = np.vstack([V, seen[keep]])
        if len(X) >= n_points:
            break
    else:
        raise RuntimeError("could not place points seen by two cameras; check K")
    X, V = X[:n_points], V[:n_points]

    point_idx, camera_idx = np.nonzero(V)  # sorted by point, then camera
    uv_true = np.zeros((len(point_idx), 2))
    for c in range(n_views):
        here = camera_idx == c
        uv_true[here] = project(K, Cs[c], Rs[c], X[point_idx[here]])
    uv = uv_true + rng.normal(0.0, noise_px, uv_true.shape) if noise_px > 0 else uv_true.copy()

    is_outlier = np.zeros(len(uv), dtype=bool)
    n_outliers = int(round(outlier_fraction * len(uv)))
    if n_outliers:

        def error(i, pixels):
            return np.linalg.norm(pixels - uv_true[i], axis=1)

        index, pixels = place_outliers(rng, n_outliers, len(uv), image_size, error, outlier_min_px)
        uv[index] = pixels
        is_outlier[index] = True

    colors = rng.integers(0, 256, (n_points, 3)).astype(np.uint8)
    return MultiViewScene(
        K=K,
        Cs=Cs,
        Rs=Rs,
        X=X,
        colors=colors,
        camera_idx=camera_idx,
        point_idx=point_idx,
        uv=uv,
        uv_true=uv_true,
        is_outlier=is_outlier,
        image_size=tuple(image_size),
    )
