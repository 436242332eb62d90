"""Comparing a reconstruction with the ground truth: similarity alignment and pose errors.

A reconstruction from images is only defined up to a similarity (rotation, translation
and scale: the gauge freedom of SfM, Hartley & Zisserman sec. 10.2 and 18.1), so before
its cameras and points are compared with the truth it is brought into the true frame by
the similarity ``X_true ~ s Q X + t`` that fits best.

- :func:`umeyama` fits that similarity to corresponding 3D points in the least-squares
  sense (Umeyama, "Least-squares estimation of transformation parameters between two
  point patterns", PAMI 1991): the rotation from the SVD of the cross-covariance, with a
  reflection guard, then the scale and the translation.
- :func:`align_cameras` aligns a set of cameras. Only a handful of centres, nearly on a
  line or an arc, determine the rotation of the frame poorly (a few centimetres of error
  on a 1 m sagitta tilts the frame by a degree), so with ``method="poses"`` (default) the
  rotation ``Q`` is the average of ``R_true_i^T R_i`` over the cameras (the chordal L2
  mean, projected onto SO(3)) and the scale and translation then come from the centres
  by least squares with ``Q`` fixed; ``method="centres"`` is plain Umeyama on the centres;
  ``method="points"`` uses corresponding 3D points that you pass.
- :func:`pose_errors_from_centres` gives, after the alignment, each camera's rotation error (the
  angle of ``R_aligned R_true^T`` in degrees) and centre error (in the truth's units and
  as a fraction of the scene size).

A camera ``(C, R)`` maps under the similarity to ``(s Q C + t, R Q^T)``: then
``R Q^T (X_true - C_true) = s R (X - C)``, the same image point.

The scene size (:func:`scene_size`) is the diagonal of the axis-aligned bounding box of
the true points (the building's: about 35 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from course.provided.checks import check_array, check_same_length
from course.provided.geometry import rotation_angle_deg

__all__ = [
    "ACCURACY_UNITS",
    "Similarity",
    "align_cameras",
    "pose_errors_from_centres",
    "project_to_rotation",
    "reconstruction_accuracy",
    "robust_umeyama",
    "scene_size",
    "umeyama",
]


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * R @ x + t``: the map from the reconstruction's frame to the truth's."""

    scale: float
    R: np.ndarray
    t: np.ndarray

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Map points (N, 3) (or one point (3,))."""
        X = np.asarray(X, dtype=np.float64)
        return self.scale * X @ self.R.T + self.t

    def apply_to_cameras(self, C: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map cameras: centres (V, 3) and world-to-camera rotations (V, 3, 3)."""
        return self.apply(C), np.asarray(R) @ self.R.T

    def inverse(self) -> Similarity:
        return Similarity(1.0 / self.scale, self.R.T, -(self.R.T @ self.t) / self.scale)


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation matrix nearest to ``M`` (3, 3) in the Frobenius norm (det = +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def umeyama(source: np.ndarray, target: np.ndarray, *, with_scale: bool = True) -> Similarity:
    """The similarity ``target ~ s Q source + t`` minimising the sum of squared distances.

    Args:
        source, target: (N, 3) corresponding points, N >= 3 not all on a line.
        with_scale: fit the scale (else ``s = 1``: a rigid motion).

    Raises:
        ValueError: bad shapes, fewer than 3 points, or a degenerate (collinear) set.
    """
    source = check_array(source, "source", (None, 3), min_rows=3)
    target = check_array(target, "target", (None, 3), min_rows=3)
    check_same_length(source, target, "source", "target")
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    covariance = b.T @ a / len(a)
    U, S, Vt = np.linalg.svd(covariance)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        raise ValueError("the points are collinear (or coincide): the rotation is undefined")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    Q = U @ D @ Vt
    variance = np.mean(np.sum(a**2, axis=1))
    scale = float(np.trace(np.diag(S) @ D) / variance) if with_scale else 1.0
    return Similarity(scale, Q, mu_t - scale * Q @ mu_s)


def robust_umeyama(
    source: np.ndarray, target: np.ndarray, *, rounds: int = 3, factor: float = 5.0
) -> tuple[Similarity, np.ndarray]:
    """:func:`umeyama` refit on the pairs within ``factor`` times the median distance.

    A few wrong points (a wrong match that slipped through) pull a least-squares fit;
    each round refits on the pairs whose distance after the last fit is at most
    ``factor`` times the median distance (for Gaussian errors, 5 medians is about 7.7
    standard deviations: no correct point is dropped). Returns ``(similarity, kept)``,
    ``kept`` (N,) bool.
    """
    similarity = umeyama(source, target)
    kept = np.ones(len(source), dtype=bool)
    for _ in range(rounds):
        distance = np.linalg.norm(similarity.apply(source) - target, axis=1)
        kept = distance <= factor * np.median(distance) + 1e-12
        if kept.sum() < 3:
            break
        similarity = umeyama(source[kept], target[kept])
    return similarity, kept


def _scale_and_translation(Q, source, target, with_scale=True) -> Similarity:
    """Least-squares ``s`` and ``t`` of ``target ~ s Q source + t`` with ``Q`` fixed."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    rotated = (source - mu_s) @ Q.T
    spread = np.sum(rotated**2)
    scale = float(np.sum(rotated * (target - mu_t)) / spread) if with_scale and spread else 1.0
    return Similarity(scale, Q, mu_t - scale * Q @ mu_s)


def align_cameras(
    C: np.ndarray,
    R: np.ndarray,
    C_true: np.ndarray,
    R_true: np.ndarray,
    *,
    method: str = "poses",
    X: np.ndarray | None = None,
    X_true: np.ndarray | None = None,
) -> Similarity:
    """The similarity that brings cameras ``(C, R)`` onto the true ``(C_true, R_true)``.

    Args:
        C, C_true: (V, 3) centres; R, R_true: (V, 3, 3) world-to-camera rotations, the
            same cameras in the same order.
        method: ``"poses"`` (rotation from the camera orientations, scale and translation
            from the centres; needs V >= 2), ``"centres"`` (Umeyama on the centres; V >= 3)
            or ``"points"`` (Umeyama on ``X`` -> ``X_true``, corresponding 3D points).
    """
    C = check_array(C, "C", (None, 3), min_rows=2)
    C_true = check_array(C_true, "C_true", (None, 3), min_rows=2)
    R = check_array(R, "R", (None, 3, 3))
    R_true = check_array(R_true, "R_true", (None, 3, 3))
    check_same_length(C, C_true, "C", "C_true")
    check_same_length(R, C, "R", "C")
    check_same_length(R_true, C_true, "R_true", "C_true")
    if method == "poses":
        # R_aligned = R Q^T should equal R_true, i.e. Q = R_true^T R for every camera.
        Q = project_to_rotation(np.sum(np.transpose(R_true, (0, 2, 1)) @ R, axis=0))
        return _scale_and_translation(Q, C, C_true)
    if method == "centres":
        return umeyama(C, C_true)
    if method == "points":
        if X is None or X_true is None:
            raise ValueError('method="points" needs the corresponding points X and X_true')
        return umeyama(X, X_true)
    raise ValueError(f'method must be "poses", "centres" or "points", got {method!r}')


def scene_size(X_true: np.ndarray) -> float:
    """Diagonal of the axis-aligned bounding box of the true points (N, 3)."""
    X_true = check_array(X_true, "X_true", (None, 3), min_rows=1)
    return float(np.linalg.norm(X_true.max(axis=0) - X_true.min(axis=0)))


def pose_errors_from_centres(
    C: np.ndarray,
    R: np.ndarray,
    C_true: np.ndarray,
    R_true: np.ndarray,
    *,
    size: float,
    method: str = "poses",
    X: np.ndarray | None = None,
    X_true: np.ndarray | None = None,
) -> dict:
    """Per-camera errors after :func:`align_cameras` (same arguments, plus ``size``).

    Returns a dict: ``similarity`` (:class:`Similarity`), ``C_aligned`` (V, 3),
    ``R_aligned`` (V, 3, 3), ``rotation_deg`` (V,), ``centre`` (V,) in the truth's units
    and ``centre_fraction`` (V,) = centre / ``size`` (e.g. :func:`scene_size`).
    """
    if not size > 0:
        raise ValueError(f"size must be a positive length, got {size}")
    similarity = align_cameras(C, R, C_true, R_true, method=method, X=X, X_true=X_true)
    C_aligned, R_aligned = similarity.apply_to_cameras(C, R)
    rotation = np.array(
        [rotation_angle_deg(a, b) for a, b in zip(R_aligned, R_true, strict=True)]
    )  # a loop over cameras
    centre = np.linalg.norm(C_aligned - C_true, axis=1)
    return {
        "similarity": similarity,
        "C_aligned": C_aligned,
        "R_aligned": R_aligned,
        "rotation_deg": rotation,
        "centre": centre,
        "centre_fraction": centre / size,
    }


# The unit of every quantity of reconstruction_accuracy(), by key ("points.x" for the
# entry x of "points"); "truth length unit" is that of the ground truth's coordinates
# (metres for the bundled building).
ACCURACY_UNITS = {
    "scene_size": "truth length unit (diagonal of the true points' bounding box)",
    "rotation_deg": "degrees",
    "centre": "truth length unit",
    "centre_fraction": "fraction of scene_size (0.01 = 1%)",
    "points.tolerance": "truth length unit",
    "points.rows": "count",
    "points.reconstructable_rows": "count",
    "points.within_tolerance": "count",
    "points.fraction": "fraction of points.reconstructable_rows",
    "points.median_error": "truth length unit",
    "points.p95_error": "truth length unit",
    "points.max_error": "truth length unit",
}


def reconstruction_accuracy(
    reconstruction,
    truth: dict,
    dataset=None,
    *,
    point_tolerance: float = 0.01,
    method: str = "poses",
) -> dict:
    """A reconstruction against the ground truth of a synthetic dataset, JSON-ready.

    Args:
        reconstruction: a ``course.provided.reconstruction.Reconstruction``.
        truth: ``course.data.sfm_truth.load_sfm_ground_truth(folder)``: ``image_id``, ``C``,
            ``R``, ``X`` and, for the points, ``row_point`` and ``obs_outlier``.
        dataset: the ``SfMDataset`` the truth describes (its matching files), when the
            reconstruction's ``point_row`` are its rows; None for tracks made from the
            images (``--from-images``), which have no true point: only the cameras are
            scored then.
        point_tolerance: a row's point counts as reconstructed when, after the points'
            alignment, it is within this fraction of the scene size of the true point.
        method: the cameras' alignment (:func:`align_cameras`).

    Returns:
        ``{"units", "scene_size", "alignment", "rotation_deg": {"per_image", "median", "max"},
        "centre": {"per_image", "median", "max"} (truth units), "centre_fraction":
        {"per_image", "median", "max"}}`` and ``"points"``:
        ``tolerance``, ``rows``, ``reconstructable_rows`` (rows with at least two correct
        observations), ``within_tolerance``, ``fraction`` (of the reconstructable rows),
        ``median_error``, ``p95_error``, ``max_error`` (truth units, after a robust
        Umeyama alignment of the points, :func:`robust_umeyama`) when ``dataset`` is given.
        ``units`` (:data:`ACCURACY_UNITS`) says the unit of every quantity.
    """
    rec = reconstruction
    lookup = {int(i): k for k, i in enumerate(truth["image_id"])}
    missing = [int(i) for i in rec.image_ids if int(i) not in lookup]
    if missing:
        raise ValueError(f"images {missing} have no ground truth")
    index = np.array([lookup[int(i)] for i in rec.image_ids], dtype=np.int64)
    size = scene_size(truth["X"])
    if rec.n_images >= 2:
        errors = pose_errors_from_centres(
            rec.C, rec.R, truth["C"][index], truth["R"][index], size=size, method=method
        )
    else:
        nan = np.full(rec.n_images, np.nan)
        errors = {"rotation_deg": nan, "centre": nan, "centre_fraction": nan}

    def stats(values) -> dict:
        values = np.asarray(values, dtype=np.float64)
        return {
            "per_image": {int(i): float(v) for i, v in zip(rec.image_ids, values, strict=True)},
            "median": float(np.median(values)) if len(values) else float("nan"),
            "max": float(np.max(values)) if len(values) else float("nan"),
        }

    result = {
        "units": dict(ACCURACY_UNITS),
        "scene_size": size,
        "alignment": method,
        "rotation_deg": stats(errors["rotation_deg"]),
        "centre": stats(errors["centre"]),
        "centre_fraction": stats(errors["centre_fraction"]),
    }
    if dataset is not None:
        row_point = np.asarray(truth["row_point"])
        n_rows = len(row_point)
        # Rows with two correct observations can be reconstructed; the others cannot.
        obs_row = np.asarray(dataset.obs_row)
        correct = np.bincount(obs_row[~np.asarray(truth["obs_outlier"])], minlength=n_rows)
        reconstructable = correct >= 2
        tolerance = point_tolerance * size
        X_true = np.asarray(truth["X"])[row_point[rec.point_row]]
        within = 0
        distance = np.zeros(0)
        if rec.n_points >= 3:
            similarity, _ = robust_umeyama(rec.X, X_true)
            distance = np.linalg.norm(similarity.apply(rec.X) - X_true, axis=1)
            good_rows = rec.point_row[distance <= tolerance]
            within = int(np.sum(reconstructable[good_rows]))
        result["points"] = {
            "tolerance": tolerance,
            "rows": int(n_rows),
            "reconstructable_rows": int(reconstructable.sum()),
            "within_tolerance": within,
            "fraction": within / max(int(reconstructable.sum()), 1),
            "median_error": float(np.median(distance)) if len(distance) else float("nan"),
            "p95_error": float(np.percentile(distance, 95)) if len(distance) else float("nan"),
            "max_error": float(np.max(distance)) if len(distance) else float("nan"),
        }
    return result
