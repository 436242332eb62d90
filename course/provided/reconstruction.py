"""The result of the incremental SfM pipeline (module 8): a sparse reconstruction.

A :class:`Reconstruction` holds the registered cameras, the 3D points and, for every point,
the observations that support it, plus the table of reprojection errors after every stage
of the pipeline (:class:`StageRecord`). It is a plain data type, not an exercise: the
pipeline (``course/sfm/pipeline.py``) builds one, the COLMAP writer
(``course.data.colmap_io``), the figures, the CLI and the benchmark read it.

Conventions (as everywhere in the course): poses are ``(C, R)`` with ``C`` the camera
centre in the world and ``R`` world-to-camera, ``x ~ K R (X - C)``; pixels ``[u, v]`` with
pixel centres at integer coordinates (OpenCV); image ids are the course's 1-based image
numbers; point and observation indices are 0-based.

The reprojection error of an observation is the Euclidean distance in pixels between the
observed pixel and the projection of its point. A stage record gives the mean and the RMS
(root mean square) of these distances; the RMS per coordinate is ``rms_px / sqrt(2)``,
which is what Gaussian pixel noise of std sigma per coordinate should be compared with.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from course.provided.geometry import project

__all__ = ["Reconstruction", "StageRecord", "error_summary"]


def error_summary(errors) -> dict:
    """``{"mean_px", "rms_px", "median_px", "max_px"}`` of reprojection errors (N,) in px.

    All NaN when ``errors`` is empty.
    """
    errors = np.asarray(errors, dtype=np.float64).ravel()
    if len(errors) == 0:
        return {"mean_px": np.nan, "rms_px": np.nan, "median_px": np.nan, "max_px": np.nan}
    return {
        "mean_px": float(np.mean(errors)),
        "rms_px": float(np.sqrt(np.mean(errors**2))),
        "median_px": float(np.median(errors)),
        "max_px": float(np.max(errors)),
    }


@dataclass(frozen=True)
class StageRecord:
    """The reprojection error after one stage of the pipeline.

    Attributes:
        stage: what was just done, e.g. ``"linear triangulation"``, ``"nonlinear PnP"``,
            ``"before BA"``, ``"after BA"`` (the pipeline's docstring lists its stages).
        images: the image ids the stage worked on (the pair for a two-view stage, the new
            image for PnP, every registered image for bundle adjustment).
        mean_px: mean Euclidean reprojection error (px) of the observations involved.
        rms_px: root mean square of the same errors (px).
        n_points: number of 3D points involved.
        n_observations: number of observations (2D points) whose errors are summarised.
    """

    stage: str
    images: tuple[int, ...]
    mean_px: float
    rms_px: float
    n_points: int
    n_observations: int

    @classmethod
    def from_errors(cls, stage: str, images, errors, n_points: int) -> StageRecord:
        """A record summarising the Euclidean reprojection ``errors`` (O,) in pixels."""
        summary = error_summary(errors)
        return cls(
            stage=str(stage),
            images=tuple(int(i) for i in images),
            mean_px=summary["mean_px"],
            rms_px=summary["rms_px"],
            n_points=int(n_points),
            n_observations=len(np.ravel(errors)),
        )

    def as_dict(self) -> dict:
        """The record as JSON-ready types (``images`` a list)."""
        record = asdict(self)
        record["images"] = list(self.images)
        return record


@dataclass(eq=False)
class Reconstruction:
    """A sparse reconstruction: registered cameras, 3D points and their observations.

    Attributes:
        K: (3, 3) intrinsic matrix shared by every image.
        image_ids: (V,) int, the registered images (1-based ids) in registration order:
            the initial pair first.
        C: (V, 3) camera centres, row ``k`` for image ``image_ids[k]``.
        R: (V, 3, 3) world-to-camera rotations, same order.
        X: (P, 3) 3D points.
        colors: (P, 3) uint8 RGB colour of each point.
        point_row: (P,) int, the dataset row (track) each point was triangulated from,
            an index into ``SfMDataset.row_*``.
        obs_point: (O,) int, the point (index into ``X``) of each observation.
        obs_image: (O,) int, the image id of each observation (a registered image).
        obs_uv: (O, 2) the observed pixel ``[u, v]``.
        obs_index: (O,) int, the observation's index in the dataset (``SfMDataset.obs_*``),
            or -1 when it does not come from one.
        stages: the :class:`StageRecord` of every stage, in the order they ran.
        image_names: (V,) file name of each registered image (e.g. ``"3.png"``), as written
            into COLMAP's ``images.txt``.
        image_size: ``(W, H)`` of the images, or None when unknown.
        info: anything else the pipeline reports (initial pair, RANSAC per pair, timings).

    Every point has observations in at least two registered images.
    """

    K: np.ndarray
    image_ids: np.ndarray
    C: np.ndarray
    R: np.ndarray
    X: np.ndarray
    colors: np.ndarray
    point_row: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_uv: np.ndarray
    obs_index: np.ndarray | None = None
    stages: list[StageRecord] = field(default_factory=list)
    image_names: tuple[str, ...] = ()
    image_size: tuple[int, int] | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.image_ids = np.asarray(self.image_ids, dtype=np.int64).reshape(-1)
        self.C = np.asarray(self.C, dtype=np.float64).reshape(-1, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(-1, 3, 3)
        self.X = np.asarray(self.X, dtype=np.float64).reshape(-1, 3)
        self.colors = np.asarray(self.colors, dtype=np.uint8).reshape(-1, 3)
        self.point_row = np.asarray(self.point_row, dtype=np.int64).reshape(-1)
        self.obs_point = np.asarray(self.obs_point, dtype=np.int64).reshape(-1)
        self.obs_image = np.asarray(self.obs_image, dtype=np.int64).reshape(-1)
        self.obs_uv = np.asarray(self.obs_uv, dtype=np.float64).reshape(-1, 2)
        if self.obs_index is None:
            self.obs_index = np.full(len(self.obs_point), -1, dtype=np.int64)
        self.obs_index = np.asarray(self.obs_index, dtype=np.int64).reshape(-1)
        if not self.image_names:
            self.image_names = tuple(f"{i}.png" for i in self.image_ids)
        self.image_names = tuple(str(name) for name in self.image_names)
        self.stages = list(self.stages)
        self.validate()

    # ------------------------------------------------------------------ consistency

    def validate(self) -> None:
        """Raise ``ValueError`` unless the arrays have consistent shapes and references."""
        V, P, O = len(self.image_ids), len(self.X), len(self.obs_point)
        for name, length, expected in (
            ("C", len(self.C), V),
            ("R", len(self.R), V),
            ("image_names", len(self.image_names), V),
            ("colors", len(self.colors), P),
            ("point_row", len(self.point_row), P),
            ("obs_image", len(self.obs_image), O),
            ("obs_uv", len(self.obs_uv), O),
            ("obs_index", len(self.obs_index), O),
        ):
            if length != expected:
                raise ValueError(f"Reconstruction.{name} has {length} entries, expected {expected}")
        if len(np.unique(self.image_ids)) != V:
            raise ValueError(f"Reconstruction.image_ids has repeated ids: {self.image_ids}")
        if O and (self.obs_point.min() < 0 or self.obs_point.max() >= P):
            raise ValueError("Reconstruction.obs_point refers to a point that does not exist")
        if O and not np.all(np.isin(self.obs_image, self.image_ids)):
            raise ValueError("Reconstruction.obs_image refers to an image that is not registered")

    # ------------------------------------------------------------------ queries

    @property
    def n_images(self) -> int:
        """Number of registered images V."""
        return len(self.image_ids)

    @property
    def n_points(self) -> int:
        """Number of 3D points P."""
        return len(self.X)

    @property
    def n_observations(self) -> int:
        """Number of observations O."""
        return len(self.obs_point)

    def camera_index(self, image_ids) -> np.ndarray:
        """Row in ``C``/``R`` of each image id (array or int); ``ValueError`` if unregistered."""
        ids = np.asarray(image_ids, dtype=np.int64)
        lookup = np.full(int(max(self.image_ids.max(initial=0), ids.max(initial=0))) + 1, -1)
        lookup[self.image_ids] = np.arange(self.n_images)
        index = lookup[np.clip(ids, 0, None)]
        if np.any(index < 0) or np.any(ids < 0):
            missing = np.unique(ids[(index < 0) | (ids < 0)]).tolist()
            raise ValueError(
                f"image {missing} is not registered (registered: {self.image_ids.tolist()})"
            )
        return index

    def pose(self, image_id: int) -> tuple[np.ndarray, np.ndarray]:
        """``(C, R)`` of a registered image."""
        k = int(self.camera_index(int(image_id)))
        return self.C[k].copy(), self.R[k].copy()

    def reprojection_errors(self) -> np.ndarray:
        """Euclidean reprojection error (O,) in pixels of every observation."""
        errors = np.zeros(self.n_observations)
        camera = self.camera_index(self.obs_image) if self.n_observations else []
        for k in range(self.n_images):  # a loop over cameras; each is vectorised
            here = camera == k
            if np.any(here):
                projected = project(self.K, self.C[k], self.R[k], self.X[self.obs_point[here]])
                errors[here] = np.linalg.norm(projected - self.obs_uv[here], axis=1)
        return errors

    def point_errors(self) -> np.ndarray:
        """Mean reprojection error (P,) in pixels of each point over its observations."""
        errors = self.reprojection_errors()
        total = np.bincount(self.obs_point, weights=errors, minlength=self.n_points)
        count = np.bincount(self.obs_point, minlength=self.n_points)
        return total / np.maximum(count, 1)

    def track_lengths(self) -> np.ndarray:
        """Number of observations (P,) of each point."""
        return np.bincount(self.obs_point, minlength=self.n_points)

    def summary(self) -> dict:
        """Counts and the final reprojection error, as JSON-ready types.

        ``mean_px``, ``rms_px``, ``median_px``, ``max_px`` (Euclidean, per observation),
        ``rms_per_coordinate_px`` (= rms / sqrt 2), ``noise_estimate_px`` (the pixel noise
        std per coordinate that explains the residuals, corrected for the degrees of
        freedom of the fit: compare it with the true noise), and the counts.
        """
        errors = self.reprojection_errors()
        summary = error_summary(errors)
        summary["rms_per_coordinate_px"] = summary["rms_px"] / np.sqrt(2.0)
        # The residuals of a least-squares fit are smaller than the noise: 2 O residuals
        # minus 3 P + 6 V - 7 parameters (the 7 of the similarity gauge are not fitted)
        # degrees of freedom. sqrt(SSR / dof) estimates the noise std per coordinate.
        dof = 2 * self.n_observations - (3 * self.n_points + 6 * self.n_images - 7)
        summary["noise_estimate_px"] = (
            float(np.sqrt(np.sum(errors**2) / dof)) if dof > 0 else float("nan")
        )
        summary.update(
            n_images=self.n_images,
            n_points=self.n_points,
            n_observations=self.n_observations,
            mean_track_length=float(np.mean(self.track_lengths())) if self.n_points else 0.0,
        )
        return summary

    def stage_table(self) -> list[dict]:
        """The stage records as a list of dicts (see :meth:`StageRecord.as_dict`)."""
        return [record.as_dict() for record in self.stages]

    def __repr__(self) -> str:
        return (
            f"Reconstruction(images={self.image_ids.tolist()}, points={self.n_points}, "
            f"observations={self.n_observations}, stages={len(self.stages)})"
        )
