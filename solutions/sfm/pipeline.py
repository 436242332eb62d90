"""Module 8: the incremental Structure-from-Motion pipeline.

Modules 1-7 are the parts; this module puts them together into the pipeline that turns
the feature tracks of N images into cameras and 3D points (incremental SfM, as in Bundler
and COLMAP):

1. **RANSAC on every pair** of images with enough matches (module 2): a fundamental
   matrix and the inlier mask per pair. A match that RANSAC rejects in a pair is never
   used for that pair. Beside F, each pair gets a homography and a verdict on its
   geometry (``course.provided.two_view.classify_pair``, as COLMAP's two-view geometry):
   *general*, or *planar*, *panoramic* or *collinear* when a homography, a pure rotation
   or a line explains more than 80% of F's inliers.
2. **The initial pair**: the two views the reconstruction starts from must have a general
   geometry, many inliers *and* a wide enough baseline; a pair with (almost) no
   translation has an F that carries no depth, and points triangulated from it are nearly
   at infinity. The pipeline takes the pair with the most inliers among the general ones
   whose *median triangulation angle* (the angle at each point between the rays to the two
   cameras, after a trial reconstruction of the pair) is at least
   ``min_initial_angle_deg``.
3. **Two views**: E from F (module 3), the four poses, linear triangulation and the
   cheirality test (module 4), nonlinear triangulation (module 5). Camera 1 of the pair
   is the world frame (``C = 0, R = I``) and ``|C2| = 1`` fixes the scale.
4. **Registration of the other images**, the one that sees the most reconstructed points
   first: PnP RANSAC and nonlinear PnP (module 6) on its 2D-3D correspondences; then its
   observations of known points are added (those within ``max_reprojection_px``), new
   points are triangulated with every registered image it shares RANSAC inliers with
   (linear, then nonlinear), and **bundle adjustment** (module 7) refines everything.
5. **Filtering**: after every triangulation and every bundle adjustment, observations
   with a reprojection error above ``max_reprojection_px`` are dropped, and so are the
   points that are left behind a camera, with fewer than two observations, or whose
   largest triangulation angle is below ``min_angle_deg`` (a point seen from almost the
   same direction has an undetermined depth).

The reprojection error after every stage is recorded in ``Reconstruction.stages``
(:class:`course.provided.reconstruction.StageRecord`: stage, images, mean and RMS error
in pixels, numbers of points and observations):

=========================== ======================================================
``linear triangulation``    the new points, linear DLT (the initial pair's, then
                            those of each new image with its partners)
``nonlinear triangulation`` the same points after module 5
``linear PnP``              the new image's inlier correspondences, PnP RANSAC pose
``nonlinear PnP``           the same after nonlinear PnP
``before BA``, ``after BA`` every observation, around each bundle adjustment
``final``                   every observation of the returned reconstruction
=========================== ======================================================

Bundle adjustment (BA) always refines the initial pair, with every point in front of both
cameras, before any point is judged by its error: its relative pose comes from F, the
least accurate estimate of the whole pipeline (on a nearly planar scene, badly so). Then
BA runs after every registration (``bundle_adjust="each"``, the default) or once after
the last one (``"end"``). The first camera of the initial pair is always held fixed (the
gauge: it stays at ``C = 0, R = I``), and module 7 also holds the scale.

**Degenerate scenes** are said, never reconstructed into a confident wrong model:

- *an error* (``ValueError``, which ``course sfm`` turns into one line and exit status 2)
  when no pair is general: every pair is planar (a façade: the 8-point system has rank 6
  on coplanar points, a family of F fits, and the pose from F is arbitrary), panoramic
  (the camera only turned, or the points are so far away that no parallax exceeds the
  noise) or collinear (points on one line decide neither F nor a homography). The
  message names the configuration and the pairs. A model started from such a pair would
  be a guess.
- *a warning* in ``info["warnings"]`` (one sentence each; ``course sfm`` prints them and
  writes them into ``report.json``) when the result is right as far as it goes but
  weaker than asked: the initial pair's median triangulation angle is below
  ``min_initial_angle_deg`` because no general pair has a wider one (the depths are
  poorly determined), or an image is left unregistered, with the reason.

An image is registered only with a pose the data decide. Its pairs with the registered
images must not all be planar: its 2D-3D matches would then lie on one plane, where the
DLT of linear PnP is undetermined (a 4-dimensional family of camera matrices fits them),
and PnP RANSAC returns a pose fitted to a few chance inliers. (The pose of a calibrated
camera seen from a plane is unique, but a planar PnP is not part of the course.) And the
pose after nonlinear PnP must explain ``min_pnp_points`` and a quarter of its 2D-3D
matches (``MIN_PNP_INLIER_RATIO``, COLMAP's ``abs_pose_min_inlier_ratio``) within
``pnp_threshold_px``. A planar or panoramic pair still gives new points once both its
images are registered: their poses then come from elsewhere.

Conventions: poses ``(C, R)``, ``x ~ K R (X - C)``; pixels ``[u, v]`` (OpenCV); image ids
1-based as in the dataset; every random choice comes from the one ``rng``, so a seed
gives the same reconstruction every time.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., chapter 18 (N-view
computational methods, bundle adjustment); Snavely, Seitz & Szeliski, "Photo tourism",
SIGGRAPH 2006 (incremental SfM); Schönberger & Frahm, "Structure-from-Motion
Revisited", CVPR 2016 (COLMAP: next-best view, triangulation angle, filtering).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from course.data.sfm_dataset import SfMDataset
from course.provided.checks import (
    check_intrinsics,
    check_positive_finite,
    check_positive_int,
    check_rng,
)
from course.provided.geometry import depth, project
from course.provided.reconstruction import Reconstruction, StageRecord
from course.provided.two_view import PairGeometry, classify_pair, degenerate_pairs_message

from .bundle_adjustment import bundle_adjustment
from .essential import essential_matrix_from_fundamental_matrix, extract_camera_pose
from .nonlinear_triangulation import nonlinear_triangulation
from .pnp import nonlinear_pnp, pnp_ransac
from .ransac import get_inliers_ransac
from .triangulation import disambiguate_camera_pose, linear_triangulation

# ----------------------------------------------------------------------------- provided


@dataclass
class PairMatches:
    """The matches of one image pair ``i < j`` and RANSAC's verdict on them.

    Attributes:
        i, j: the image ids (1-based), ``i < j``.
        rows: (M,) dataset rows (tracks) seen in both images, as ``dataset.pair(i, j)``.
        x_i, x_j: (M, 2) the pixels of those rows in images i and j.
        F: (3, 3) RANSAC's fundamental matrix, ``x_j^T F x_i = 0``.
        inliers: (M,) bool, RANSAC's inlier mask.
        geometry: what the matches decide (``course.provided.two_view.classify_pair``):
            ``geometry.config`` is ``"general"``, ``"planar"``, ``"panoramic"`` or
            ``"collinear"``; None when the pair was not classified (taken as general).
    """

    i: int
    j: int
    rows: np.ndarray
    x_i: np.ndarray
    x_j: np.ndarray
    F: np.ndarray
    inliers: np.ndarray
    geometry: PairGeometry | None = None

    @property
    def n_inliers(self) -> int:
        return int(np.sum(self.inliers))

    @property
    def config(self) -> str:
        """``geometry.config``, or ``"general"`` when the pair was not classified."""
        return "general" if self.geometry is None else self.geometry.config


def observation_table(dataset: SfMDataset) -> np.ndarray:
    """(R, N) int: the index of row r's observation in image i at ``[r, i - 1]``, or -1.

    Indices refer to ``dataset.obs_image``, ``dataset.obs_uv`` and ``dataset.obs_row``.
    """
    table = np.full((dataset.n_rows, dataset.n_images), -1, dtype=np.int64)
    table[dataset.obs_row, dataset.obs_image - 1] = np.arange(len(dataset.obs_row))
    return table


def triangulation_angles(C1: np.ndarray, C2: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Angle in degrees (N,) at each point ``X`` (N, 3) between its rays to ``C1`` and ``C2``."""
    a = np.asarray(C1) - X
    b = np.asarray(C2) - X
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def reprojection_errors(K, C, R, X, x) -> np.ndarray:
    """Euclidean reprojection error (N,) in pixels; ``inf`` for points not in front."""
    with np.errstate(divide="ignore", invalid="ignore"):
        errors = np.linalg.norm(project(K, C, R, X) - x, axis=1)
    return np.where(depth(C, R, X) > 0, errors, np.inf)


# ----------------------------------------------------------------------------- exercises


def ransac_on_all_pairs(
    dataset: SfMDataset,
    *,
    threshold: float = 3.0,
    min_matches: int = 30,
    rng: np.random.Generator | int | None = None,
    progress: bool = False,
) -> dict[tuple[int, int], PairMatches]:
    """Step 1: RANSAC (module 2) on every image pair with at least ``min_matches`` matches,
    and each pair's two-view geometry.

    After RANSAC, ``course.provided.two_view.classify_pair(x_i, x_j, inliers, dataset.K,
    threshold)`` (provided) fits a homography beside F and tells whether the pair is
    general, or planar, panoramic (no baseline) or collinear, where F does not decide
    the relative pose; its result goes into ``PairMatches.geometry``.

    Args:
        dataset: the tracks (``dataset.pairs()`` lists the pairs, ``dataset.pair(i, j)``
            gives their matches).
        threshold: RANSAC's threshold on the Sampson distance, in pixels, a finite
            number > 0.
        min_matches: pairs with fewer matches (or fewer than 8) are skipped; an integer
            >= 0.
        rng: one generator for all the pairs, in the order of ``dataset.pairs()``.
        progress: show a progress bar.

    Returns:
        ``{(i, j): PairMatches}`` for every pair with ``i < j`` that has enough matches and
        for which RANSAC found a model (a pair where RANSAC raises ``ValueError`` is left
        out), with its ``geometry``.

    Raises:
        ValueError: when ``dataset`` is not an ``SfMDataset``, ``threshold`` is not a
        finite number > 0, ``min_matches`` is not an integer >= 0 (a bool or a float such
        as 30.0 is refused), or ``rng`` is none of a Generator, a seed or None. The
        options are checked before any pair is tried, so that a bad one is not mistaken
        for pairs without a model.
    """
    # BEGIN SOLUTION
    if not isinstance(dataset, SfMDataset):
        raise ValueError(f"dataset must be an SfMDataset, got {type(dataset).__name__}")
    threshold = check_positive_finite(threshold, "threshold")
    min_matches = check_positive_int(min_matches, "min_matches", minimum=0)
    rng = check_rng(rng)
    results = {}
    pairs = dataset.pairs()
    for i, j in tqdm(pairs, desc="RANSAC on image pairs", leave=False, disable=not progress):
        x_i, x_j, rows = dataset.pair(i, j)
        if len(rows) < max(8, min_matches):
            continue
        try:
            F, inliers = get_inliers_ransac(x_i, x_j, threshold=threshold, rng=rng)
        except ValueError:  # no consensus: the pair says nothing reliable
            continue
        inliers = np.asarray(inliers, dtype=bool)
        geometry = classify_pair(x_i, x_j, inliers, dataset.K, threshold)
        results[(i, j)] = PairMatches(i, j, rows, x_i, x_j, F, inliers, geometry)
    return results
    # END SOLUTION


def choose_initial_pair(
    pairs: dict[tuple[int, int], PairMatches],
    K: np.ndarray,
    *,
    min_angle_deg: float = 4.0,
) -> tuple[int, int]:
    """Step 2: the pair to start from: a general geometry, many inliers and a wide enough
    baseline.

    Only a pair whose geometry is general (``pm.config == "general"``) can start: on a
    planar pair a family of F fits the matches (the 8-point system has rank 6), on a
    panoramic one there is no baseline, on a collinear one nothing is determined, so the
    pose from F would be arbitrary. For each general pair, reconstruct it on a trial basis
    from its RANSAC inliers (E from F, the four poses, linear triangulation, cheirality)
    and take the median triangulation angle of the points in front of both cameras
    (:func:`triangulation_angles`). Among the pairs whose median angle is at least
    ``min_angle_deg``, return the one with the most inliers (ties: the smaller
    ``(i, j)``). When no pair reaches the angle, return the pair with the largest median
    angle.

    Args:
        pairs: the output of :func:`ransac_on_all_pairs`.
        K: (3, 3) intrinsics, invertible, last row ``(0, 0, 1)``.
        min_angle_deg: the smallest median triangulation angle of an initial pair, in
            degrees, a finite number > 0.

    Returns:
        ``(i, j)``, a key of ``pairs``.

    Raises:
        ValueError: when ``pairs`` is empty, no pair is general (the message,
        ``course.provided.two_view.degenerate_pairs_message({key: pm.config})``, names
        the pairs' configurations: planar, panoramic, collinear), or no general pair gives
        a two-view reconstruction, ``K`` is not a (3, 3) array of real numbers, is all
        zeros, singular or has a last row other than ``(0, 0, 1)``, or ``min_angle_deg``
        is not a finite number > 0.
    """
    # BEGIN SOLUTION
    K = check_intrinsics(K)
    min_angle_deg = check_positive_finite(min_angle_deg, "min_angle_deg")
    if not pairs:
        raise ValueError("no image pair has enough matches to start the reconstruction")
    general = {key: pm for key, pm in pairs.items() if pm.config == "general"}
    if not general:  # F decides no pair's pose: say why rather than guess one
        raise ValueError(degenerate_pairs_message({key: pm.config for key, pm in pairs.items()}))
    angles = {}
    for key, pm in general.items():
        x_i, x_j = pm.x_i[pm.inliers], pm.x_j[pm.inliers]
        try:
            C, R, X = _two_view_candidates(pm.F, K, x_i, x_j)
        except ValueError:  # a degenerate pair: no pose explains it
            continue
        front = (X[:, 2] > 0) & (depth(C, R, X) > 0)
        angles[key] = float(np.median(triangulation_angles(np.zeros(3), C, X[front])))
    if not angles:
        raise ValueError("no image pair gives a two-view reconstruction (degenerate matches)")
    wide = [key for key, angle in angles.items() if angle >= min_angle_deg]
    if not wide:
        return max(angles, key=lambda key: (angles[key], [-k for k in key]))
    return max(wide, key=lambda key: (pairs[key].n_inliers, [-k for k in key]))
    # END SOLUTION


# BEGIN SOLUTION


def _two_view_candidates(F, K, x1, x2):
    """E from F, the four poses, the DLT for each and cheirality: ``(C, R, X)``."""
    E = essential_matrix_from_fundamental_matrix(F, K)
    Cs, Rs = extract_camera_pose(E)
    C0, R0 = np.zeros(3), np.eye(3)
    Xs = np.stack(
        [linear_triangulation(K, C0, R0, C, R, x1, x2) for C, R in zip(Cs, Rs, strict=True)]
    )
    return disambiguate_camera_pose(Cs, Rs, Xs)


# An image is registered only when its pose explains this fraction of its 2D-3D matches
# (COLMAP's abs_pose_min_inlier_ratio).
MIN_PNP_INLIER_RATIO = 0.25


class _Builder:
    """The reconstruction while it grows: cameras, points and the observations used.

    ``row_point[r]`` is the point of dataset row r (-1: not reconstructed); ``used[o]``
    says whether dataset observation o supports its row's point.
    """

    def __init__(self, dataset: SfMDataset, options: dict, pairs: dict):
        self.dataset = dataset
        self.pairs = pairs
        self.K = dataset.K
        self.options = options
        self.table = observation_table(dataset)
        self.order: list[int] = []  # registered images, in registration order
        self.cameras: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.X = np.zeros((0, 3))
        self.point_row = np.zeros(0, dtype=np.int64)
        self.row_point = np.full(dataset.n_rows, -1, dtype=np.int64)
        self.used = np.zeros(len(dataset.obs_row), dtype=bool)
        self.stages: list[StageRecord] = []
        self.registration_poses: dict[int, tuple] = {}  # as first estimated, before BA
        self.failures: dict[int, str] = {}  # why an image's last registration failed

    # -- bookkeeping

    def record(self, stage, images, errors, n_points):
        self.stages.append(StageRecord.from_errors(stage, images, errors, n_points))

    def observations(self):
        """Used observations: dataset indices, their point, camera (index in order), uv."""
        index = np.flatnonzero(self.used)
        point = self.row_point[self.dataset.obs_row[index]]
        lookup = np.full(self.dataset.n_images + 1, -1)
        lookup[self.order] = np.arange(len(self.order))
        camera = lookup[self.dataset.obs_image[index]]
        return index, point, camera, self.dataset.obs_uv[index]

    def errors(self):
        """Reprojection error of every used observation (aligned with observations())."""
        index, point, camera, uv = self.observations()
        errors = np.empty(len(index))
        for c, image in enumerate(self.order):  # a loop over cameras
            here = camera == c
            C, R = self.cameras[image]
            errors[here] = reprojection_errors(self.K, C, R, self.X[point[here]], uv[here])
        return index, point, camera, errors

    def add_points(self, rows, X, images):
        """New points of ``rows`` at ``X``, observed in ``images`` (two arrays of ids)."""
        start = len(self.X)
        self.X = np.vstack([self.X, X])
        self.point_row = np.concatenate([self.point_row, rows])
        self.row_point[rows] = start + np.arange(len(rows))
        for image in images:
            self.used[self.table[rows, np.asarray(image) - 1]] = True
        return start + np.arange(len(rows))

    def attach(self, image, rows=None):
        """Observations in ``image`` of reconstructed points within the error threshold."""
        C, R = self.cameras[image]
        if rows is None:
            rows = np.flatnonzero(self.row_point >= 0)
        obs = self.table[rows, image - 1]
        rows, obs = rows[obs >= 0], obs[obs >= 0]
        obs_new = ~self.used[obs]
        rows, obs = rows[obs_new], obs[obs_new]
        e = reprojection_errors(
            self.K, C, R, self.X[self.row_point[rows]], self.dataset.obs_uv[obs]
        )
        self.used[obs[e <= self.options["max_reprojection_px"]]] = True

    def filter(self):
        """Drop bad observations, then points with < 2 of them or too small an angle."""
        index, point, camera, errors = self.errors()
        bad = ~(errors <= self.options["max_reprojection_px"])  # inf behind a camera
        self.used[index[bad]] = False
        index, point, camera = index[~bad], point[~bad], camera[~bad]
        count = np.bincount(point, minlength=len(self.X))
        # The widest angle between two of a point's rays (a loop over camera pairs).
        seen = np.zeros((len(self.X), len(self.order)), dtype=bool)
        seen[point, camera] = True
        widest = np.zeros(len(self.X))
        for c in range(len(self.order)):
            for d in range(c + 1, len(self.order)):
                both = seen[:, c] & seen[:, d]
                angle = triangulation_angles(
                    self.cameras[self.order[c]][0], self.cameras[self.order[d]][0], self.X[both]
                )
                widest[both] = np.maximum(widest[both], angle)
        keep = (count >= 2) & (widest >= self.options["min_angle_deg"])
        self.remove_points(~keep)

    def remove_points(self, drop):
        if not np.any(drop):
            return
        rows = self.point_row[drop]
        for image in self.order:
            obs = self.table[rows, image - 1]
            self.used[obs[obs >= 0]] = False
        self.row_point[rows] = -1
        keep = ~drop
        new_index = np.cumsum(keep) - 1
        self.X = self.X[keep]
        self.point_row = self.point_row[keep]
        alive = self.row_point >= 0
        self.row_point[alive] = new_index[self.row_point[alive]]

    # -- stages

    def triangulate(self, pairs, images_label, check_error=True):
        """Linear then nonlinear triangulation of the rows of ``pairs`` [(a, b, rows)].

        New points must be in front of both cameras, with a wide enough angle and (with
        ``check_error``) a reprojection error within the threshold in both.
        """
        jobs, linear_errors, n_points = [], [], 0
        for a, b, rows in pairs:
            (Ca, Ra), (Cb, Rb) = self.cameras[a], self.cameras[b]
            xa = self.dataset.obs_uv[self.table[rows, a - 1]]
            xb = self.dataset.obs_uv[self.table[rows, b - 1]]
            X = linear_triangulation(self.K, Ca, Ra, Cb, Rb, xa, xb)
            front = (depth(Ca, Ra, X) > 0) & (depth(Cb, Rb, X) > 0)
            rows, xa, xb, X = rows[front], xa[front], xb[front], X[front]
            if len(rows) == 0:
                continue
            jobs.append((a, b, rows, xa, xb, X))
            linear_errors += [
                reprojection_errors(self.K, Ca, Ra, X, xa),
                reprojection_errors(self.K, Cb, Rb, X, xb),
            ]
            n_points += len(rows)
        if not jobs:
            return
        self.record("linear triangulation", images_label, np.concatenate(linear_errors), n_points)
        nonlinear_errors, new_points = [], []
        for a, b, rows, xa, xb, X0 in jobs:
            (Ca, Ra), (Cb, Rb) = self.cameras[a], self.cameras[b]
            X = nonlinear_triangulation(self.K, Ca, Ra, Cb, Rb, xa, xb, X0)
            ea = reprojection_errors(self.K, Ca, Ra, X, xa)
            eb = reprojection_errors(self.K, Cb, Rb, X, xb)
            nonlinear_errors += [ea, eb]
            limit = self.options["max_reprojection_px"] if check_error else np.inf
            keep = (ea <= limit) & (eb <= limit)
            keep &= triangulation_angles(Ca, Cb, X) >= self.options["min_angle_deg"]
            new_points.append(self.add_points(rows[keep], X[keep], (a, b)))
        self.record(
            "nonlinear triangulation", images_label, np.concatenate(nonlinear_errors), n_points
        )
        # The new points may be seen by the other registered images too.
        new_rows = self.point_row[np.concatenate(new_points)]
        for image in self.order:
            self.attach(image, new_rows)

    def register(self, image, rng) -> bool:
        """PnP RANSAC and nonlinear PnP of ``image``; False when it cannot be registered."""
        partners = [(min(m, image), max(m, image)) for m in self.order]
        configs = {self.pairs[key].config for key in partners if key in self.pairs}
        if configs == {"planar"}:
            self.failures[image] = (
                "its pairs with the registered images are planar: the points it shares "
                "with them lie on one plane, where the DLT of linear PnP is undetermined"
            )
            return False
        rows = np.flatnonzero((self.row_point >= 0) & (self.table[:, image - 1] >= 0))
        least = self.options["min_pnp_points"]
        matches = f"its {len(rows)} matches with reconstructed points"
        if len(rows) < least:
            self.failures[image] = f"{matches} are fewer than min_pnp_points = {least}"
            return False
        X = self.X[self.row_point[rows]]
        x = self.dataset.obs_uv[self.table[rows, image - 1]]
        try:
            C, R, inliers = pnp_ransac(
                X, x, self.K, threshold=self.options["pnp_threshold_px"], rng=rng
            )
        except ValueError:
            self.failures[image] = f"PnP RANSAC found no pose for {matches}"
            return False
        if np.sum(inliers) < least:
            self.failures[image] = (
                f"the best PnP pose explains {np.sum(inliers)} of {matches}, fewer than "
                f"min_pnp_points = {least}"
            )
            return False
        linear_errors = reprojection_errors(self.K, C, R, X[inliers], x[inliers])
        C, R = nonlinear_pnp(X[inliers], x[inliers], self.K, C, R)
        # The pose must be one the data decide: explain min_pnp_points and a quarter of
        # the matches after nonlinear PnP. PnP RANSAC's DLT is undetermined on points of
        # one plane, and a pose fitted to a handful of its chance inliers explains nothing.
        errors = reprojection_errors(self.K, C, R, X, x)
        explained = int(np.sum(errors <= self.options["pnp_threshold_px"]))
        needed = max(least, int(np.ceil(MIN_PNP_INLIER_RATIO * len(rows))))
        if explained < needed:
            self.failures[image] = (
                f"the pose from PnP explains {explained} of {matches}, fewer than "
                f"{needed} (min_pnp_points = {least}, and a quarter of them)"
            )
            return False
        self.record("linear PnP", (image,), linear_errors, np.sum(inliers))
        self.record("nonlinear PnP", (image,), errors[inliers], np.sum(inliers))
        self.cameras[image] = (C, R)
        self.registration_poses[image] = (C, R)
        self.order.append(image)
        self.attach(image, rows)
        return True

    def bundle_adjust(self):
        index, point, camera, errors = self.errors()
        self.record("before BA", self.order, errors, len(self.X))
        Cs = np.array([self.cameras[i][0] for i in self.order])
        Rs = np.array([self.cameras[i][1] for i in self.order])
        uv = self.dataset.obs_uv[index]
        Cs, Rs, X, _ = bundle_adjustment(Cs, Rs, self.X, self.K, camera, point, uv, (0,))
        for image, C, R in zip(self.order, Cs, Rs, strict=True):
            self.cameras[image] = (C, R)
        self.X = X
        _, _, _, errors = self.errors()
        self.record("after BA", self.order, errors, len(self.X))

    def result(self, pairs, initial, initial_angle, warnings) -> Reconstruction:
        index, point, _, errors = self.errors()
        self.record("final", self.order, errors, len(self.X))
        names = [
            f"{i}.png"
            if self.dataset.image_files[i - 1] is None
            else self.dataset.image_files[i - 1].name
            for i in self.order
        ]
        return Reconstruction(
            K=self.K,
            image_ids=np.array(self.order),
            C=np.array([self.cameras[i][0] for i in self.order]),
            R=np.array([self.cameras[i][1] for i in self.order]),
            X=self.X,
            colors=self.dataset.row_color[self.point_row],
            point_row=self.point_row,
            obs_point=point,
            obs_image=self.dataset.obs_image[index],
            obs_uv=self.dataset.obs_uv[index],
            obs_index=index,
            stages=self.stages,
            image_names=tuple(names),
            info={
                "initial_pair": list(initial),
                "initial_pair_angle_deg": initial_angle,
                "pairs": [
                    {"pair": [i, j], "matches": len(pm.rows), "inliers": pm.n_inliers}
                    | ({} if pm.geometry is None else pm.geometry.as_dict())
                    for (i, j), pm in pairs.items()
                ],
                "not_registered": sorted(
                    set(range(1, self.dataset.n_images + 1)) - set(self.order)
                ),
                "registration_poses": {
                    image: {"C": C.tolist(), "R": R.tolist()}
                    for image, (C, R) in self.registration_poses.items()
                },
                "warnings": list(warnings),
            },
        )


# END SOLUTION


def reconstruct(
    dataset: SfMDataset,
    *,
    ransac_threshold_px: float = 3.0,
    min_matches: int = 30,
    min_initial_angle_deg: float = 4.0,
    pnp_threshold_px: float = 4.0,
    min_pnp_points: int = 12,
    max_reprojection_px: float = 4.0,
    min_angle_deg: float = 1.5,
    bundle_adjust: str = "each",
    rng: np.random.Generator | int | None = 0,
    progress: bool = True,
) -> Reconstruction:
    """The incremental SfM pipeline: from the tracks of a dataset to cameras and points.

    Steps (see the module docstring): RANSAC on every pair (:func:`ransac_on_all_pairs`),
    the initial pair (:func:`choose_initial_pair`), its two-view reconstruction (E, the
    four poses, linear triangulation, cheirality, nonlinear triangulation), then, while an
    image can be registered, the unregistered image with the most 2D-3D correspondences:
    PnP RANSAC, nonlinear PnP, its observations of known points, new points triangulated
    with every registered image it shares RANSAC inliers with, bundle adjustment, and
    the filter of bad observations and points. Each stage appends a ``StageRecord`` to
    the result's ``stages``.

    Args:
        dataset: a course dataset (``course.data.sfm_dataset.load_sfm_dataset``).
        ransac_threshold_px: RANSAC's Sampson-distance threshold for F, pixels.
        min_matches: image pairs with fewer matches are not used (an integer >= 0).
        min_initial_angle_deg: the initial pair's smallest median triangulation angle.
        pnp_threshold_px: PnP RANSAC's reprojection-error threshold, pixels.
        min_pnp_points: an image needs this many PnP inliers to be registered (an
            integer >= 6, PnP's sample).
        max_reprojection_px: observations with a larger reprojection error are dropped.
        min_angle_deg: points whose widest triangulation angle is smaller are dropped.
        bundle_adjust: ``"each"`` (after every registration) or ``"end"`` (once, after
            the last registration); the initial pair is bundle-adjusted in both cases.
        rng: a numpy Generator or a seed for every random choice (RANSAC, PnP RANSAC).
        progress: show progress bars.

    Returns:
        a :class:`course.provided.reconstruction.Reconstruction`: the registered images in
        registration order (the initial pair first; its first image at ``C = 0, R = I``),
        their poses, the points with their colours and dataset rows, their observations
        (``obs_index`` included: each observation's index in the dataset), and the stage
        records ending with ``"final"``. ``info`` holds ``initial_pair`` and its median
        triangulation angle (``initial_pair_angle_deg``), the RANSAC counts and the
        geometry per pair (``pairs``: ``matches``, ``inliers``, ``config``,
        ``homography_inliers``, ...), the images that could not be registered
        (``not_registered``), each image's pose as first estimated, before any bundle
        adjustment (``registration_poses``: ``{id: {"C", "R"}}``, from E for the initial
        pair, from nonlinear PnP for the others), and ``warnings``: a list of sentences,
        one for an initial pair below ``min_initial_angle_deg`` and one for each image
        left unregistered, with the reason.

    Raises:
        ValueError: when ``dataset`` is not an ``SfMDataset``, a threshold or angle
        (``ransac_threshold_px``, ``min_initial_angle_deg``, ``pnp_threshold_px``,
        ``max_reprojection_px``, ``min_angle_deg``) is not a finite number > 0,
        ``min_matches`` is not an integer >= 0 or ``min_pnp_points`` an integer >= 6 (a
        bool or a float is refused), ``bundle_adjust`` is neither ``"each"`` nor ``"end"``,
        ``rng`` is none of a Generator, a seed or None, no image pair has enough
        matches to start, or no pair has a general geometry (every one planar, panoramic
        or collinear: the message of :func:`choose_initial_pair` says which). The options
        are checked before any work is done, each message naming its option.
    """
    # Hints: keep the state in arrays over the dataset's rows and observations: the point
    # of each row (-1 while it has none), which observations support their row's point,
    # and the poses in registration order; observation_table(dataset) finds a row's
    # observation in an image. Filter before every bundle adjustment (module 7 refuses
    # a point behind a camera or with one observation). StageRecord.from_errors(stage,
    # images, errors, n_points) makes a stage record. Put what makes the result doubtful
    # into info["warnings"], one sentence each, rather than print it.
    # BEGIN SOLUTION
    if not isinstance(dataset, SfMDataset):
        raise ValueError(f"dataset must be an SfMDataset, got {type(dataset).__name__}")
    if bundle_adjust not in ("each", "end"):
        raise ValueError(f'bundle_adjust must be "each" or "end", got {bundle_adjust!r}')
    ransac_threshold_px = check_positive_finite(ransac_threshold_px, "ransac_threshold_px")
    min_initial_angle_deg = check_positive_finite(min_initial_angle_deg, "min_initial_angle_deg")
    pnp_threshold_px = check_positive_finite(pnp_threshold_px, "pnp_threshold_px")
    max_reprojection_px = check_positive_finite(max_reprojection_px, "max_reprojection_px")
    min_angle_deg = check_positive_finite(min_angle_deg, "min_angle_deg")
    min_matches = check_positive_int(min_matches, "min_matches", minimum=0)
    # At least PnP's sample of 6.
    min_pnp_points = check_positive_int(min_pnp_points, "min_pnp_points", minimum=6)
    rng = check_rng(rng)
    options = {
        "pnp_threshold_px": pnp_threshold_px,
        "min_pnp_points": min_pnp_points,
        "max_reprojection_px": max_reprojection_px,
        "min_angle_deg": min_angle_deg,
    }

    pairs = ransac_on_all_pairs(
        dataset, threshold=ransac_threshold_px, min_matches=min_matches, rng=rng,
        progress=progress,
    )  # fmt: skip
    if not pairs:
        raise ValueError(
            f"no image pair has at least {max(min_matches, 8)} matches with a RANSAC "
            "model: nothing to start the reconstruction from"
        )
    # Only a general pair can start; none: a ValueError that says which configuration.
    i, j = choose_initial_pair(pairs, dataset.K, min_angle_deg=min_initial_angle_deg)
    builder = _Builder(dataset, options, pairs)
    warnings = []

    # Two views: camera i is the world frame, camera j from E (|C_j| = 1).
    pm = pairs[(i, j)]
    rows = pm.rows[pm.inliers]
    C, R, X = _two_view_candidates(pm.F, dataset.K, pm.x_i[pm.inliers], pm.x_j[pm.inliers])
    front = (X[:, 2] > 0) & (depth(C, R, X) > 0)
    angle = 0.0
    if np.any(front):  # the median angle that choose_initial_pair measured
        angle = float(np.median(triangulation_angles(np.zeros(3), C, X[front])))
    if angle < min_initial_angle_deg:  # choose_initial_pair found no wider general pair
        warnings.append(
            f"the initial pair {i}-{j} has a median triangulation angle of {angle:.2f} "
            f"degrees, below min_initial_angle_deg = {min_initial_angle_deg:g}, and no "
            "general pair has a wider one: its depths, and every pose registered on them, "
            "are poorly determined"
        )
    builder.cameras = {i: (np.zeros(3), np.eye(3)), j: (C, R)}
    builder.registration_poses = dict(builder.cameras)
    builder.order = [i, j]
    # The pose from F is the least accurate step of all: bundle-adjust the pair with all
    # its points in front of both cameras before judging them by their error.
    builder.triangulate([(i, j, rows)], (i, j), check_error=False)
    if len(builder.X) == 0:
        raise ValueError(f"the initial pair {i}-{j} gives no point in front of both cameras")
    builder.bundle_adjust()
    builder.filter()

    # Register the rest, the image that sees the most reconstructed points first.
    left = set(range(1, dataset.n_images + 1)) - {i, j}
    with tqdm(total=len(left), desc="registering images", leave=False, disable=not progress) as bar:
        while left:
            reconstructed = builder.row_point >= 0
            counts = {k: int(np.sum(reconstructed & (builder.table[:, k - 1] >= 0))) for k in left}
            candidates = sorted(left, key=lambda k: (-counts[k], k))
            for k in candidates:
                if builder.register(k, rng):
                    break
            else:
                break  # no image left can be registered
            left.discard(k)
            bar.update(1)
            # New points with every registered partner, widest baseline first.
            partners = sorted(
                (m for m in builder.order if m != k and (min(m, k), max(m, k)) in pairs),
                key=lambda m: -np.linalg.norm(builder.cameras[m][0] - builder.cameras[k][0]),
            )
            jobs, taken = [], np.zeros(dataset.n_rows, dtype=bool)
            for m in partners:
                pm = pairs[(min(m, k), max(m, k))]
                new = pm.rows[pm.inliers]
                new = new[(builder.row_point[new] < 0) & ~taken[new]]
                taken[new] = True
                if len(new):
                    jobs.append((m, k, new))
            if jobs:
                builder.triangulate(jobs, (k, *[m for m, _, _ in jobs]))
            builder.filter()
            if bundle_adjust == "each":
                builder.bundle_adjust()
                builder.filter()
    if bundle_adjust == "end":
        builder.bundle_adjust()
        builder.filter()
    for k in sorted(left):
        warnings.append(f"image {k} is not registered: {builder.failures[k]}")
    return builder.result(pairs, (i, j), angle, warnings)
    # END SOLUTION
