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

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/pipeline.py by `python -m solutions.make_stubs`.)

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
    raise NotImplementedError("ransac_on_all_pairs in course/sfm/pipeline.py is not implemented yet")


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
    raise NotImplementedError("choose_initial_pair in course/sfm/pipeline.py is not implemented yet")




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
    raise NotImplementedError("reconstruct in course/sfm/pipeline.py is not implemented yet")
