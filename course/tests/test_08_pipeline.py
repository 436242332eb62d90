"""Module 8: the SfM pipeline.

Tests for course/sfm/pipeline.py: RANSAC on every pair, the choice of the initial pair,
and the whole incremental pipeline (``reconstruct``) on small synthetic scenes written in
the course format: which images are registered, the reprojection error against the pixel
noise, the poses and points against the truth after a similarity alignment, the stages
recorded, the fields of the Reconstruction, outliers, reproducibility and bad input.
Everything is measured with the grader's own tools (``course.provided.geometry``,
``course.evaluation.alignment``), never with the student's functions.
"""

from __future__ import annotations

import re
import tempfile
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.linalg

from course import impl
from course.data.sfm_dataset import load_sfm_dataset, write_sfm_dataset
from course.evaluation.alignment import pose_errors_from_centres, robust_umeyama, scene_size
from course.grader import GradingFailure, exercise, expect_value_error, student_chain
from course.provided.geometry import depth, project
from course.provided.reconstruction import Reconstruction, StageRecord
from data_synthetic.scenes import case_rng, multi_view_scene, sampson_error_px, two_view_problem

from .common import as_strings, describe, expect_refusal

pipeline = exercise("sfm.pipeline")
points = pytest.mark.points

N_VIEWS = 5
NOISE_PX = 0.5
_FOLDER = tempfile.TemporaryDirectory(prefix="course-test-08-")


class Case:
    """A multi-view scene written as a course dataset, with the maps back to the truth."""

    def __init__(self, name: str, n_views: int = N_VIEWS, n_points: int = 300, **scene):
        self.scene = s = multi_view_scene(n_views, n_points, **scene)
        folder = Path(_FOLDER.name) / name
        write_sfm_dataset(folder, s.K, s.dataset_rows(), n_images=n_views)
        self.dataset = load_sfm_dataset(folder)
        # Rows are grouped by the file of their first image: row r is point row_point[r].
        starts = np.searchsorted(s.point_idx, np.arange(len(s.X) + 1))
        first_camera = s.camera_idx[starts[:-1]]
        self.row_point = np.argsort(first_camera, kind="stable")
        # The dataset's observations, row by row, are the scene's of those points in order.
        lengths = np.diff(starts)[self.row_point]
        offsets = np.repeat(np.cumsum(lengths) - lengths, lengths)
        self.obs_scene = np.repeat(starts[self.row_point], lengths) + (
            np.arange(lengths.sum()) - offsets
        )
        self.size = scene_size(s.X)


@cache
def case(name: str) -> Case:
    if name == "exact":
        return Case(name, seed=3)
    if name == "noisy":
        return Case(name, noise_px=NOISE_PX, outlier_fraction=0.05, seed=105)
    if name == "small":
        return Case(name, 4, 120, noise_px=NOISE_PX, outlier_fraction=0.05, seed=7)
    raise KeyError(name)


_RESULTS: dict = {}


def reconstruct(name: str, **options) -> Reconstruction:
    """The student's reconstruction of a case (computed once per options)."""
    key = (name, tuple(sorted(options.items())))
    if key not in _RESULTS:
        result = pipeline.reconstruct(case(name).dataset, rng=0, progress=False, **options)
        if not isinstance(result, Reconstruction):
            raise GradingFailure(
                f"reconstruct returned a {type(result).__name__}; it should return a "
                "course.provided.reconstruction.Reconstruction"
            )
        _RESULTS[key] = result
    return _RESULTS[key]


def registered_truth(c: Case, rec: Reconstruction):
    """The true poses of the registered images, in the reconstruction's order."""
    index = rec.image_ids - 1
    return c.scene.Cs[index], c.scene.Rs[index]


def reprojection(rec: Reconstruction) -> np.ndarray:
    """Euclidean reprojection error (O,) of every observation, with the grader's project."""
    errors = np.zeros(rec.n_observations)
    for k, image in enumerate(rec.image_ids):
        here = rec.obs_image == image
        errors[here] = np.linalg.norm(
            project(rec.K, rec.C[k], rec.R[k], rec.X[rec.obs_point[here]]) - rec.obs_uv[here],
            axis=1,
        )
    return errors


def _reprojection_with(rec: Reconstruction, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    errors = np.zeros(rec.n_observations)
    for k, image in enumerate(rec.image_ids):
        here = rec.obs_image == image
        with np.errstate(all="ignore"):
            uv = project(rec.K, C[k], R[k], rec.X[rec.obs_point[here]])
        errors[here] = np.linalg.norm(uv - rec.obs_uv[here], axis=1)
    return errors


def convention_problem(rec: Reconstruction) -> str | None:
    """A pose convention mistake that the result's own points and pixels show, or None.

    The points fit their observations (median error within 2 px) only with the centres
    ``-R^T C`` (the student's C is then the translation ``t = -R C``) or only with ``R^T``.
    """
    C, R = np.asarray(rec.C, dtype=float), np.asarray(rec.R, dtype=float)
    if np.median(_reprojection_with(rec, C, R)) <= 10.0:
        return None
    as_centre = -np.einsum("vji,vj->vi", R, C)  # C = -R^T t
    if np.median(_reprojection_with(rec, as_centre, R)) <= 2.0:
        return (
            "the points fit their observations only with the centres -R^T C: you returned "
            "the translation t = -R C as the centre (a pose is (C, R), x ~ K R (X - C))"
        )
    if np.median(_reprojection_with(rec, C, R.transpose(0, 2, 1))) <= 2.0:
        return (
            "the points fit their observations only with R^T: you returned R^T (camera to "
            "world) for R, which maps the world to the camera (x ~ K R (X - C))"
        )
    return None


def check_conventions(rec: Reconstruction) -> None:
    problem = convention_problem(rec)
    if problem is not None:
        raise GradingFailure(problem)


def remaining_decrease(rec: Reconstruction) -> float:
    """How much one Gauss-Newton step on every camera and point could still lower the
    reprojection cost 1/2 sum |e|^2, as a fraction of it (~0 at a minimum).

    The Jacobian is central differences of the grader's projection (a residual depends on
    one camera and one point, so perturbing one parameter of every camera, or of every
    point, at once gives that column for all of them); the step is the least-squares
    solution, which leaves the 7 gauge directions alone.
    """
    from scipy.spatial.transform import Rotation

    C, R, X = (np.asarray(a, dtype=float) for a in (rec.C, rec.R, rec.X))
    camera = np.searchsorted(rec.image_ids, rec.obs_image, sorter=np.argsort(rec.image_ids))
    camera = np.argsort(rec.image_ids)[camera]
    point = np.asarray(rec.obs_point)

    def residuals(C, R, X):
        out = np.empty((len(point), 2))
        for k in range(len(C)):
            here = camera == k
            out[here] = project(rec.K, C[k], R[k], X[point[here]]) - rec.obs_uv[here]
        return out.ravel()

    r = residuals(C, R, X)
    eps = 1e-6
    n_c, n_p = len(C), len(X)
    J = scipy.sparse.lil_matrix((len(r), 6 * n_c + 3 * n_p))
    rows = np.arange(len(r)).reshape(-1, 2)
    for a in range(3):
        d = np.zeros(3)
        d[a] = eps
        turn = [Rotation.from_rotvec(sign * d).as_matrix() for sign in (1.0, -1.0)]
        columns = (
            (6 * camera + a, residuals(C, turn[0] @ R, X) - residuals(C, turn[1] @ R, X)),
            (6 * camera + 3 + a, residuals(C + d, R, X) - residuals(C - d, R, X)),
            (6 * n_c + 3 * point + a, residuals(C, R, X + d) - residuals(C, R, X - d)),
        )
        for column, difference in columns:
            J[rows.ravel(), np.repeat(column, 2)] = difference / (2 * eps)
    J = scipy.sparse.csr_matrix(J)
    step = scipy.sparse.linalg.lsqr(J, -r, atol=1e-12, btol=1e-12)[0]
    return float(np.sum((J @ step) ** 2) / np.sum(r**2))


def pose_bounds(c: Case) -> tuple[float, float]:
    """The largest rotation error (degrees) and centre error (fraction of the scene) that
    the pixel noise explains on the 5-view noisy case."""
    # The errors come from the pixel noise: a pose fitted to pixels with noise sigma is
    # off by about sigma / f radians times a factor of the geometry (the number of points,
    # the arc of cameras along which rotation and centre trade off, the alignment), and so
    # is each centre as a fraction of the scene. Measured on the reference over 40 seeds of
    # this scene generator (5 views, 300 points, 0.5 px, 5% outliers; seeds 200-239), the
    # worst camera of a scene is at 1.37 +- 0.57 sigma / f (max 3.0) in radians and
    # 1.37 +- 0.51 (max 2.9) in scene fractions. The rotation has a longer tail (40 other
    # seeds, 300-339: one scene at 5.6 with bundle_adjust="end"), so we allow 8 sigma / f
    # for the rotation and 4.5 sigma / f for the centres: 0.23 to 0.57 degrees and 0.23%
    # to 0.56% of the scene for f = 1000 to 400 px.
    f = float(min(c.scene.K[0, 0], c.scene.K[1, 1]))
    max_rotation_deg = np.degrees(8.0 * NOISE_PX / f)
    max_centre = 4.5 * NOISE_PX / f
    return float(max_rotation_deg), float(max_centre)


# ----------------------------------------------------------------------------- RANSAC


@points(2)
def test_ransac_on_all_pairs_keeps_every_pair_and_rejects_outliers():
    c = case("noisy")
    pairs = pipeline.ransac_on_all_pairs(c.dataset, rng=0, min_matches=30)
    if not isinstance(pairs, dict):
        raise GradingFailure(f"ransac_on_all_pairs should return a dict, got {type(pairs)}")
    expected = [p for p in c.dataset.pairs() if len(c.dataset.pair(*p)[2]) >= 30]
    if sorted(pairs) != expected:
        raise GradingFailure(
            f"pairs with >= 30 matches: {expected}, but the keys are {sorted(pairs)}"
        )
    recalls, accepted = [], []
    for (i, j), pm in pairs.items():
        x_i, x_j, rows = c.dataset.pair(i, j)
        if not (np.array_equal(pm.rows, rows) and np.allclose(pm.x_i, x_i)):
            raise GradingFailure(
                f"pair {i}-{j}: rows, x_i and x_j should be those of dataset.pair({i}, {j})"
            )
        inliers = np.asarray(pm.inliers)
        if inliers.dtype != bool or inliers.shape != rows.shape:
            raise GradingFailure(f"pair {i}-{j}: inliers should be a bool mask of the matches")
        # A match is wrong when either of its two observations is an outlier.
        obs_i = c.obs_scene[_observation(c, rows, i)]
        obs_j = c.obs_scene[_observation(c, rows, j)]
        wrong = c.scene.is_outlier[obs_i] | c.scene.is_outlier[obs_j]
        F = np.asarray(pm.F, dtype=float)
        good = inliers & ~wrong
        if (
            np.median(sampson_error_px(F, x_i[good], x_j[good])) > 3 * NOISE_PX
            and np.median(sampson_error_px(F.T, x_i[good], x_j[good])) <= 3 * NOISE_PX
        ):
            raise GradingFailure(
                f"pair {i}-{j}: F satisfies x_i^T F x_j = 0; it should satisfy x_j^T F x_i = 0 "
                "(image i first)"
            )
        recalls.append(np.mean(inliers[~wrong]))
        accepted.append(np.mean(inliers[wrong]) if wrong.any() else 0.0)
    # 0.5 px noise and RANSAC's 3 px threshold: nearly every true match is an inlier;
    # a wrong match is >= 10 px from its true pixel but may fall near its epipolar line
    # by chance (a few per cent of them).
    if np.mean(recalls) < 0.95 or np.mean(accepted) > 0.2:
        raise GradingFailure(
            f"over the pairs, true matches kept: {describe(recalls)} (expected >= 0.95 on "
            f"average), wrong matches kept: {describe(accepted)} (expected <= 0.2): is "
            "RANSAC run on each pair with its threshold?"
        )


def _observation(c: Case, rows: np.ndarray, image: int) -> np.ndarray:
    """Dataset observation index of each row in ``image``."""
    table = np.full((c.dataset.n_rows, c.dataset.n_images), -1)
    table[c.dataset.obs_row, c.dataset.obs_image - 1] = np.arange(len(c.dataset.obs_row))
    return table[rows, image - 1]


@points(1)
def test_ransac_on_all_pairs_skips_pairs_with_few_matches():
    c = case("exact")
    counts = {p: len(c.dataset.pair(*p)[2]) for p in c.dataset.pairs()}
    limit = sorted(counts.values())[len(counts) // 2] + 1  # about half the pairs pass
    pairs = pipeline.ransac_on_all_pairs(c.dataset, rng=0, min_matches=limit)
    expected = sorted(p for p, n in counts.items() if n >= limit)
    if sorted(pairs) != expected:
        raise GradingFailure(
            f"with min_matches={limit} the pairs should be {expected}, got {sorted(pairs)}"
        )


# ----------------------------------------------------------------------------- initial pair


def _pair(problem) -> object:
    n = len(problem.x1)
    return pipeline.PairMatches(
        1, 2, np.arange(n), problem.x1, problem.x2, problem.F, np.ones(n, dtype=bool)
    )


@points(2)
def test_initial_pair_needs_a_baseline():
    # Three pairs with the same K: a near pure rotation with the most inliers (baseline
    # 0.02 at 6 units: rays meet at about 0.2 degrees), and two wide pairs (10 degrees).
    K = np.array([[600.0, 0, 400], [0, 605.0, 300], [0, 0, 1]])
    narrow = two_view_problem(400, K=K, baseline=0.02, seed=1)
    wide = two_view_problem(300, K=K, baseline=1.0, seed=2)
    wider = two_view_problem(200, K=K, baseline=1.5, seed=3)
    pairs = {(1, 2): _pair(narrow), (1, 3): _pair(wide), (2, 3): _pair(wider)}
    chosen = tuple(pipeline.choose_initial_pair(pairs, K, min_angle_deg=4.0))
    if chosen == (1, 2):
        raise GradingFailure(
            "choose_initial_pair chose the pair with the most inliers although its median "
            "triangulation angle is 0.2 degrees (almost no baseline): check the angle"
        )
    if chosen != (1, 3):
        raise GradingFailure(
            f"choose_initial_pair chose {chosen}; of the pairs with a wide enough angle, "
            "(1, 3) has the most inliers (300 against 200)"
        )


# ----------------------------------------------------------------------------- reconstruct


@points(2)
def test_registers_every_image():
    for name in ("exact", "noisy"):
        rec = reconstruct(name)
        ids = sorted(int(i) for i in rec.image_ids)
        if ids != list(range(1, N_VIEWS + 1)):
            raise GradingFailure(
                f"{name} scene ({N_VIEWS} images, 300 points): registered images {ids}, "
                f"expected all of 1..{N_VIEWS}"
            )


@points(3)
def test_noise_free_scene_is_reconstructed_exactly():
    c = case("exact")
    rec = reconstruct("exact")
    check_conventions(rec)
    C_true, R_true = registered_truth(c, rec)
    errors = pose_errors_from_centres(rec.C, rec.R, C_true, R_true, size=c.size)
    if errors["rotation_deg"].max() > 1e-4 or errors["centre_fraction"].max() > 1e-5:
        raise GradingFailure(
            "noise-free matches should give the true cameras up to a similarity; after "
            f"alignment the rotation errors are {describe(errors['rotation_deg'])} degrees and "
            f"the centre errors {describe(errors['centre_fraction'])} of the scene size"
        )
    error = reprojection(rec)
    if error.max() > 1e-3:  # 1e-6 of the image size: the solvers stop at such tolerances
        raise GradingFailure(
            f"noise-free data, yet the reprojection errors are {describe(error)} px"
        )


@points(3)
def test_reprojection_error_matches_the_noise():
    c = case("noisy")
    rec = reconstruct("noisy")
    check_conventions(rec)
    errors = reprojection(rec)
    # After bundle adjustment the residuals are smaller than the noise by the degrees of
    # freedom of the fit: sum(e^2) / (2 O - (3 P + 6 V - 7)) estimates sigma^2 per pixel
    # coordinate. With ~1000 observations its relative standard error is ~2-3%; outliers
    # left in, or no bundle adjustment, inflate it far beyond the 15% allowed.
    dof = 2 * rec.n_observations - (3 * rec.n_points + 6 * rec.n_images - 7)
    sigma = float(np.sqrt(np.sum(errors**2) / max(dof, 1)))
    if not 0.85 * NOISE_PX <= sigma <= 1.15 * NOISE_PX:
        what = (
            f"the residuals say the pixel noise is {sigma:.3f} px per coordinate; it is "
            f"{NOISE_PX} px (expected within 15%)"
        )
        # At a minimum a Gauss-Newton step gains ~0; the filter after the last bundle
        # adjustment moves it off by a few per cent at most (3% where a broken pair F
        # made it drop a third of the points), and a result that bundle adjustment never
        # refined gains 40-75%.
        gain = remaining_decrease(rec)
        outlier = c.scene.is_outlier[c.obs_scene[np.asarray(rec.obs_index)]]
        if gain > 0.1:
            what += (
                f": the result is not a minimum of the reprojection error (one Gauss-Newton "
                f"step on all the cameras and points would lower it by {gain:.0%})"
            )
        elif outlier.mean() > 0.005:
            what += f": {outlier.sum()} of the {len(outlier)} observations used are outliers"
        raise GradingFailure(what)


@points(3)
def test_poses_match_the_truth_after_alignment():
    c = case("noisy")
    for options in ({}, {"bundle_adjust": "end"}):
        rec = reconstruct("noisy", **options)
        check_conventions(rec)
        C_true, R_true = registered_truth(c, rec)
        errors = pose_errors_from_centres(rec.C, rec.R, C_true, R_true, size=c.size)
        max_rotation_deg, max_centre = pose_bounds(c)
        rotation, centre = errors["rotation_deg"].max(), errors["centre_fraction"].max()
        if rotation > max_rotation_deg or centre > max_centre:
            raise GradingFailure(
                f"reconstruct(..., {options or 'defaults'}) on 0.5 px noise with 5% outliers: "
                f"rotation errors {describe(errors['rotation_deg'])} degrees (at most "
                f"{max_rotation_deg:.3f}), centre errors "
                f"{describe(100 * errors['centre_fraction'])}% of the scene (at most "
                f"{100 * max_centre:.3f}%) after a similarity alignment"
            )


@points(2)
def test_points_match_the_truth():
    c = case("noisy")
    rec = reconstruct("noisy")
    if rec.n_points < 0.9 * len(c.scene.X):
        raise GradingFailure(
            f"{rec.n_points} points reconstructed of {len(c.scene.X)} (each seen by >= 2 "
            "cameras): expected at least 90%"
        )
    X_true = c.scene.X[c.row_point[rec.point_row]]
    similarity, _ = robust_umeyama(rec.X, X_true)
    distance = np.linalg.norm(similarity.apply(rec.X) - X_true, axis=1) / c.size
    # Two-view points with a wrong match near its epipolar line are undetectable, but
    # they are rare (5% outliers, a few per cent of them near the line).
    if np.mean(distance < 0.01) < 0.95:
        raise GradingFailure(
            f"only {np.mean(distance < 0.01):.1%} of the points are within 1% of the scene "
            "size of the true position of their row (point_row), expected >= 95%"
        )


@points(2)
def test_outliers_are_not_used():
    c = case("noisy")
    rec = reconstruct("noisy")
    check_conventions(rec)
    index = np.asarray(rec.obs_index)
    if index.min(initial=0) < 0:
        raise GradingFailure("obs_index should give each observation's index in the dataset")
    outlier = c.scene.is_outlier[c.obs_scene[index]]
    # 5% of the observations are outliers; RANSAC, PnP RANSAC and the reprojection
    # threshold should leave only those that happen to agree with the geometry.
    if outlier.mean() > 0.005:
        raise GradingFailure(
            f"{outlier.sum()} of the {len(outlier)} observations used are outliers "
            f"({outlier.mean():.1%}; expected below 0.5%)"
        )
    # The last step is the filter: no observation may be left above the threshold.
    worst = reprojection(rec).max()
    if worst > 4.0 + 1e-6:
        raise GradingFailure(
            f"an observation has a reprojection error of {worst:.2f} px, above "
            "max_reprojection_px = 4 px: drop such observations after every bundle adjustment"
        )


@points(2)
def test_stages_are_recorded():
    rec = reconstruct("noisy")
    check_conventions(rec)
    stages = list(rec.stages)
    if not stages or not all(isinstance(s, StageRecord) for s in stages):
        raise GradingFailure("Reconstruction.stages should be a list of StageRecord")
    names = [s.stage for s in stages]
    for required in (
        "linear triangulation",
        "nonlinear triangulation",
        "linear PnP",
        "nonlinear PnP",
        "before BA",
        "after BA",
        "final",
    ):
        if required not in names:
            raise GradingFailure(f"no {required!r} stage recorded; stages: {sorted(set(names))}")
    registered_later = set(int(i) for i in rec.image_ids[2:])
    pnp_images = {s.images[0] for s in stages if s.stage == "nonlinear PnP" and s.images}
    if pnp_images != registered_later:
        raise GradingFailure(
            f"'nonlinear PnP' records for images {sorted(pnp_images)}, expected one for each "
            f"image registered by PnP: {sorted(registered_later)}"
        )
    # Each refinement starts from the estimate before it and minimises the reprojection
    # error of the same observations: on noisy data it must lower their RMS error (the
    # linear methods minimise an algebraic error, not this one).
    refinements = {
        "linear triangulation": "nonlinear triangulation",
        "linear PnP": "nonlinear PnP",
        "before BA": "after BA",
    }
    for before, after in zip(stages, stages[1:], strict=False):
        if refinements.get(before.stage) == after.stage:
            if after.rms_px == before.rms_px and after.n_observations == before.n_observations:
                raise GradingFailure(
                    f"images {before.images}: '{after.stage}' did not change the error of "
                    f"'{before.stage}' ({before.rms_px:.4f} px on {before.n_observations} "
                    "observations): the refinement should lower it"
                )
            if not after.rms_px < before.rms_px or after.n_observations != before.n_observations:
                raise GradingFailure(
                    f"images {before.images}: '{before.stage}' RMS {before.rms_px:.4f} px on "
                    f"{before.n_observations} observations, then '{after.stage}' "
                    f"{after.rms_px:.4f} px on {after.n_observations}: the refinement should "
                    "lower the error of the same observations"
                )
    final = stages[-1]
    errors = reprojection(rec)
    rms = float(np.sqrt(np.mean(errors**2)))
    if final.stage != "final" or abs(final.rms_px - rms) > 1e-6 * max(rms, 1):
        raise GradingFailure(
            f"the last record should be 'final', with the RMS error of the result ({rms:.4f} "
            f"px); got {final.stage!r} with {final.rms_px:.4f} px"
        )
    if final.n_observations != rec.n_observations or final.n_points != rec.n_points:
        raise GradingFailure("the 'final' record should count every point and observation")


@points(2)
def test_reconstruction_fields_are_consistent():
    c = case("noisy")
    rec = reconstruct("noisy")
    rec.validate()
    check_conventions(rec)
    ds = c.dataset
    if not np.allclose(rec.K, ds.K):
        raise GradingFailure("Reconstruction.K should be the dataset's K")
    if not (np.allclose(rec.C[0], 0) and np.allclose(rec.R[0], np.eye(3))):
        raise GradingFailure(
            "the first registered image is the world frame: C = 0 and R = I (the gauge)"
        )
    gram = np.einsum("vji,vjk->vik", rec.R, rec.R)
    if not (np.allclose(gram, np.eye(3), atol=1e-9) and np.all(np.linalg.det(rec.R) > 0)):
        raise GradingFailure("every R should be a rotation (R^T R = I, det R = +1)")
    if len(np.unique(rec.point_row)) != rec.n_points:
        raise GradingFailure("two points come from the same dataset row")
    index = rec.obs_index
    if not (
        np.array_equal(ds.obs_row[index], rec.point_row[rec.obs_point])
        and np.array_equal(ds.obs_image[index], rec.obs_image)
        and np.allclose(ds.obs_uv[index], rec.obs_uv)
    ):
        raise GradingFailure(
            "each observation (obs_point, obs_image, obs_uv) should be the dataset's "
            "observation obs_index of the point's row"
        )
    if not np.array_equal(rec.colors, ds.row_color[rec.point_row]):
        raise GradingFailure("colors should be the colours of the points' rows")
    pairs = np.unique(np.column_stack([rec.obs_point, rec.obs_image]), axis=0)
    if len(pairs) != rec.n_observations:
        raise GradingFailure("a point has two observations in the same image")
    counts = np.bincount(rec.obs_point, minlength=rec.n_points)
    if counts.min() < 2:
        raise GradingFailure(f"{np.sum(counts < 2)} points have fewer than 2 observations")
    for k, image in enumerate(rec.image_ids):
        here = rec.obs_image == image
        if np.any(depth(rec.C[k], rec.R[k], rec.X[rec.obs_point[here]]) <= 0):
            raise GradingFailure(f"a point is behind camera {image}, which observes it")


@points(1)
def test_same_seed_same_reconstruction():
    c = case("small")
    rng = case_rng(7)
    state = rng.bit_generator.state
    pipeline.ransac_on_all_pairs(c.dataset, rng=rng)
    if rng.bit_generator.state == state:
        raise GradingFailure(
            "ransac_on_all_pairs did not draw from the rng it was given: pass it on to "
            "get_inliers_ransac"
        )
    a = pipeline.reconstruct(c.dataset, rng=7, progress=False)
    b = pipeline.reconstruct(c.dataset, rng=7, progress=False)
    # Equal up to rounding: multithreaded BLAS (in scipy's least squares) may sum in a
    # different order from one run to the next. Another RANSAC sample changes far more.
    same = np.array_equal(a.image_ids, b.image_ids) and a.X.shape == b.X.shape
    if not (same and np.allclose(a.X, b.X, rtol=0, atol=1e-8 * np.abs(a.X).max())):
        raise GradingFailure(
            "the same rng seed should give the same reconstruction: is rng passed on to "
            "every random choice (RANSAC, PnP RANSAC)?"
        )


@points(1)
def test_bad_input():
    expect_value_error(
        pipeline.reconstruct, "data/", case="a folder name, not an SfMDataset", progress=False
    )
    expect_value_error(
        pipeline.reconstruct,
        case("exact").dataset,
        case='bundle_adjust="sometimes"',
        bundle_adjust="sometimes",
        progress=False,
    )
    expect_value_error(
        pipeline.reconstruct,
        five_matches(),
        case="a dataset whose only pair has 5 matches",
        progress=False,
    )
    # Every point on one plane: a family of F fits each pair, and a pose from one of them
    # would be a guess. ransac_on_all_pairs classifies the pairs (classify_pair), and
    # choose_initial_pair starts only from a general one.
    case_text = "a façade (every point on one plane, so classify_pair finds every pair planar)"
    message = expect_value_error(pipeline.reconstruct, facade(), case=case_text, progress=False)
    if not re.search(r"\bplanar\b", message):
        raise GradingFailure(
            f"reconstruct with {case_text} raised ValueError({message!r}); the message should "
            "say that the pairs are planar (degenerate_pairs_message gives it)"
        )


@cache
def facade():
    """The cameras of a multi-view scene looking at points on one vertical plane."""
    s = multi_view_scene(N_VIEWS, 10, seed=11)
    rng = case_rng(12)
    towards = s.Cs.mean(axis=0) * [1.0, 1.0, 0.0]  # from the plane to the cameras
    normal = towards / np.linalg.norm(towards)
    side = np.cross([0.0, 0.0, 1.0], normal)
    ab = rng.uniform(-1.0, 1.0, (400, 2)) * [2.5, 1.5]
    X = ab[:, :1] * side + ab[:, 1:] * [0.0, 0.0, 1.0]
    width, height = s.image_size
    rows = []
    for p in range(len(X)):  # one row per point, in the file of its first image
        observations = []
        for c in range(N_VIEWS):
            uv = project(s.K, s.Cs[c], s.Rs[c], X[p : p + 1])[0] + rng.normal(0, NOISE_PX, 2)
            if 8 <= uv[0] <= width - 9 and 8 <= uv[1] <= height - 9:
                observations.append((c + 1, float(uv[0]), float(uv[1])))
        if len(observations) >= 2:
            rows.append((observations[0][0], (128, 128, 128), observations))
    folder = Path(_FOLDER.name) / "facade"
    write_sfm_dataset(folder, s.K, rows, n_images=N_VIEWS)
    return load_sfm_dataset(folder)


@cache
def five_matches():
    """Two images that share only 5 matches: no pair can start the reconstruction."""
    s = multi_view_scene(2, 5, seed=0, dropout=0.0)
    folder = Path(_FOLDER.name) / "five"
    write_sfm_dataset(folder, s.K, s.dataset_rows(), n_images=2)
    return load_sfm_dataset(folder)


@points(1)
def test_bad_options_are_refused_naming_the_argument():
    # The dataset has no pair to start from: an option is refused before any work.
    dataset = five_matches()
    for kwargs, name, case in (
        ({"threshold": np.nan}, "threshold", "threshold=nan"),
        ({"threshold": 0.0}, "threshold", "threshold=0"),
        ({"threshold": np.inf}, "threshold", "threshold=inf"),
        ({"min_matches": 30.0}, "min_matches", "min_matches=30.0 (a float)"),
        ({"min_matches": -1}, "min_matches", "min_matches=-1"),
        ({"min_matches": True}, "min_matches", "min_matches=True"),
    ):
        expect_refusal(pipeline.ransac_on_all_pairs, dataset, name=name, case=case, rng=0, **kwargs)
    expect_refusal(
        pipeline.ransac_on_all_pairs, "data/", name="dataset", case="a folder name, not a dataset"
    )

    K = np.array([[600.0, 0, 400], [0, 605.0, 300], [0, 0, 1]])
    problem = two_view_problem(100, K=K, baseline=1.0, seed=4)
    pairs = {(1, 2): _pair(problem)}
    last_row_2 = K.copy()
    last_row_2[2, 2] = 2.0
    rank_2 = K.copy()
    rank_2[1] = K[0]
    for bad_K, kwargs, name, case in (
        (np.zeros((3, 3)), {}, "K", "an all-zero K"),
        (last_row_2, {}, "K", "a K with last row (0, 0, 2)"),
        (rank_2, {}, "K", "a singular K with last row (0, 0, 1)"),
        (as_strings(K), {}, "K", "K as numeric strings"),
        (K + 1j, {}, "K", "K of complex numbers"),
        (K, {"min_angle_deg": np.nan}, "min_angle_deg", "min_angle_deg=nan"),
        (K, {"min_angle_deg": -4.0}, "min_angle_deg", "min_angle_deg=-4"),
        (K, {"min_angle_deg": np.inf}, "min_angle_deg", "min_angle_deg=inf"),
    ):
        expect_refusal(pipeline.choose_initial_pair, pairs, bad_K, name=name, case=case, **kwargs)

    for option, value in (
        ("ransac_threshold_px", np.nan),
        ("ransac_threshold_px", -3.0),
        ("min_initial_angle_deg", np.nan),
        ("min_initial_angle_deg", 0.0),
        ("pnp_threshold_px", np.inf),
        ("max_reprojection_px", np.nan),
        ("max_reprojection_px", np.inf),
        ("min_angle_deg", -1.5),
        ("min_angle_deg", np.inf),
        ("min_matches", 30.0),
        ("min_pnp_points", 5),
        ("min_pnp_points", 12.5),
        ("min_pnp_points", True),
    ):
        expect_refusal(
            pipeline.reconstruct,
            dataset,
            name=option,
            case=f"{option}={value!r}",
            progress=False,
            **{option: value},
        )


# ----------------------------------------------------------------------------- integration


_ORIGIN: dict = {}  # the module of the function the last chain's exception left


def _chain_problem(reconstruct_function) -> str | None:
    """What goes wrong when ``reconstruct_function`` runs on the noisy case, or None."""
    c = case("noisy")
    _ORIGIN.clear()
    try:
        rec = reconstruct_function(c.dataset, rng=0, progress=False)
    except Exception as error:
        origin = getattr(error, "course_origin", None)
        if origin is not None:
            _ORIGIN["module"] = origin[2]
        where = f" in `{origin[0]}` ({origin[1]})" if origin else ""
        if isinstance(error, NotImplementedError):
            if origin is None or origin[2] == 8:
                raise  # the pipeline itself is not written yet: its one line
            return str(error)
        return f"{type(error).__name__}{where}: {error}"
    if not isinstance(rec, Reconstruction):
        return f"reconstruct returned a {type(rec).__name__}, not a Reconstruction"
    ids = sorted(int(i) for i in rec.image_ids)
    if ids != list(range(1, N_VIEWS + 1)):
        return f"registered images {ids} of 1..{N_VIEWS}"
    problem = convention_problem(rec)
    if problem is not None:
        return problem
    C_true, R_true = registered_truth(c, rec)
    errors = pose_errors_from_centres(rec.C, rec.R, C_true, R_true, size=c.size)
    max_rotation_deg, max_centre = pose_bounds(c)
    rotation, centre = errors["rotation_deg"].max(), errors["centre_fraction"].max()
    if rotation > max_rotation_deg or centre > max_centre:
        return (
            f"poses off by up to {rotation:.3f} degrees and {100 * centre:.3f}% of the scene "
            f"(the noise explains {max_rotation_deg:.3f} degrees and {100 * max_centre:.3f}%)"
        )
    return None


@points(0)
def test_integration_your_whole_chain():
    # Scores nothing (each module is graded on its own code): it runs your pipeline with
    # YOUR modules 1-7, and names the first module whose code breaks the chain.
    if impl.implementation() != "course":
        problem = _chain_problem(pipeline.reconstruct)
        if problem is not None:
            raise GradingFailure(f"the whole chain: {problem}")
        return
    if not impl.has_reference():
        problem = _chain_problem(impl.load("sfm.pipeline").reconstruct)
        if problem is not None:
            raise GradingFailure(f"your whole chain breaks: {problem}")
        return
    if _chain_problem(student_chain("sfm.pipeline").reconstruct) is None:
        return
    earlier = sorted((n, name) for name, n in impl.SYLLABUS.items() if n < 8)
    for k in range(0, 8):
        student = {name for n, name in earlier if n <= k}
        problem = _chain_problem(student_chain("sfm.pipeline", student).reconstruct)
        if problem is None:
            continue
        if k == 0:
            raise GradingFailure(f"your pipeline fails with the reference modules 1-7: {problem}")
        # An exception that left a function of an earlier module (e.g. module 1's, called by
        # your RANSAC) breaks in that module.
        origin = _ORIGIN.get("module")
        if origin is not None and origin < k:
            k = origin
        name = next(name for n, name in earlier if n == k)
        path = impl.exercise_file(name, "course").relative_to(impl.ROOT)
        raise GradingFailure(f"your whole chain breaks in module {k} ({path}): {problem}")
    raise GradingFailure("your whole chain fails, but not reproducibly")
