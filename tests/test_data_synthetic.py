"""The synthetic data: random scenes (data_synthetic/scenes.py) and the bundled building."""

from __future__ import annotations

import re
from decimal import Decimal

import cv2
import imageio.v3 as iio
import numpy as np
import pytest

from course.data.sfm_dataset import load_sfm_dataset, write_sfm_dataset
from course.data.sfm_truth import load_sfm_ground_truth
from course.provided.geometry import depth, fundamental_from_poses, project, rotation_angle_deg
from data_synthetic import BUNDLED_DIR
from data_synthetic.building import COURSE_K, write_building
from data_synthetic.scenes import (
    multi_view_scene,
    pure_rotation_problem,
    random_intrinsics,
    sampson_error_px,
    two_view_problem,
)

BUNDLED_FILES = [
    "1.png",
    "2.png",
    "3.png",
    "4.png",
    "5.png",
    "calibration.txt",
    "ground_truth.json",
    "matching1.txt",
    "matching2.txt",
    "matching3.txt",
    "matching4.txt",
]


def transfer_error(H, x1, x2):
    mapped = np.hstack([x1, np.ones((len(x1), 1))]) @ H.T
    return np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - x2, axis=1)


def inside(x, image_size, margin=0.0):
    width, height = image_size
    return np.all((x >= margin - 0.5) & (x <= np.array([width, height]) - 0.5 - margin), axis=1)


# ----------------------------------------------------------------------------- intrinsics


@pytest.mark.parametrize("seed", range(20))
def test_random_intrinsics_plausible(seed):
    K = random_intrinsics(np.random.default_rng(seed), 800, 600)
    assert 400 <= K[0, 0] <= 1000
    assert K[0, 0] != K[1, 1] and abs(K[1, 1] / K[0, 0] - 1) <= 0.02
    assert abs(K[0, 2] - 399.5) <= 24 and abs(K[1, 2] - 299.5) <= 18
    np.testing.assert_array_equal(K[2], [0, 0, 1])
    assert K[0, 1] == 0 and K[1, 0] == 0


# ----------------------------------------------------------------------------- two views

TWO_VIEW_CASES = [
    dict(seed=0),
    dict(seed=1, noise_px=1.0, outlier_fraction=0.3),
    dict(seed=2, noise_px=0.5, outlier_fraction=0.5, outlier_min_px=20.0, n_points=500),
    dict(seed=3, K=COURSE_K, baseline=2.0, noise_px=2.0, outlier_fraction=0.1),
    dict(seed=4, planar=True, noise_px=0.5, outlier_fraction=0.2),
]


@pytest.mark.parametrize("case", TWO_VIEW_CASES, ids=lambda c: str(c.get("seed")))
def test_two_view_problem_invariants(case):
    p = two_view_problem(**case)
    n = case.get("n_points", 200)
    assert p.X.shape == (n, 3) and p.x1.shape == p.x2.shape == (n, 2)
    # F is the true one: unit norm, rank 2, zero epipolar error on the noise-free points.
    assert np.linalg.norm(p.F) == pytest.approx(1.0)
    assert np.linalg.svd(p.F, compute_uv=False)[2] < 1e-12
    assert sampson_error_px(p.F, p.x1_true, p.x2_true).max() < 1e-6
    h1 = np.hstack([p.x1_true, np.ones((n, 1))])
    h2 = np.hstack([p.x2_true, np.ones((n, 1))])
    F = fundamental_from_poses(p.K1, p.C1, p.R1, p.K2, p.C2, p.R2)
    np.testing.assert_allclose(p.F, F)
    assert np.abs(np.sum(h2 * (h1 @ p.F.T), axis=1)).max() < 1e-8
    # The true pixels are the projections, in front of and inside both images.
    np.testing.assert_allclose(p.x1_true, project(p.K1, p.C1, p.R1, p.X))
    np.testing.assert_allclose(p.x2_true, project(p.K2, p.C2, p.R2, p.X))
    assert depth(p.C1, p.R1, p.X).min() > 0 and depth(p.C2, p.R2, p.X).min() > 0
    assert inside(p.x1_true, p.image_size, 5).all() and inside(p.x2_true, p.image_size, 5).all()
    assert inside(p.x1, p.image_size).all() and inside(p.x2, p.image_size).all()
    # A real baseline and convergent views.
    assert np.linalg.norm(p.C2 - p.C1) == pytest.approx(case.get("baseline", 1.0))
    assert 3.0 < rotation_angle_deg(p.R1, p.R2) < 40.0
    # Exactly round(fraction * N) outliers, each at least outlier_min_px from its
    # epipolar line; the rest carry only the requested noise.
    n_out = round(case.get("outlier_fraction", 0.0) * n)
    assert p.is_outlier.sum() == n_out
    d = sampson_error_px(p.F, p.x1, p.x2)
    if n_out:
        assert d[p.is_outlier].min() >= case.get("outlier_min_px", 10.0)
        # Outliers sit at random positions, not in a block at one end.
        assert 0 < np.flatnonzero(p.is_outlier).mean() / n < 1 and not p.is_outlier[:n_out].all()
    noise = case.get("noise_px", 0.0)
    residual = np.vstack([p.x1 - p.x1_true, (p.x2 - p.x2_true)[~p.is_outlier]])
    if noise == 0:
        assert np.abs(residual).max() == 0
    else:
        # The std of about 700 samples is within 10 % of the truth with overwhelming odds.
        assert np.std(residual) == pytest.approx(noise, rel=0.1)
        assert np.abs(residual).max() < 5 * noise


def test_two_view_general_position_and_planar():
    general = two_view_problem(300, seed=5)
    centred = general.X - general.X.mean(axis=0)
    # A 3-D volume: spread along every principal axis, not a plane.
    assert np.linalg.svd(centred, compute_uv=False).min() / np.sqrt(300) > 0.3
    assert general.H is None

    planar = two_view_problem(300, seed=5, planar=True)
    centred = planar.X - planar.X.mean(axis=0)
    assert np.linalg.svd(centred, compute_uv=False)[2] < 1e-9
    assert transfer_error(planar.H, planar.x1_true, planar.x2_true).max() < 1e-6
    assert sampson_error_px(planar.F, planar.x1_true, planar.x2_true).max() < 1e-6


def test_pure_rotation():
    p = pure_rotation_problem(150, seed=6, noise_px=0.3, outlier_fraction=0.2)
    np.testing.assert_array_equal(p.C1, p.C2)
    np.testing.assert_array_equal(p.F, np.zeros((3, 3)))  # undefined without a baseline
    assert rotation_angle_deg(p.R1, p.R2) > 3.0
    assert transfer_error(p.H, p.x1_true, p.x2_true).max() < 1e-6
    assert p.is_outlier.sum() == 30
    assert transfer_error(p.H, p.x1, p.x2)[p.is_outlier].min() >= 10.0
    with pytest.raises(ValueError, match="baseline"):
        pure_rotation_problem(10, baseline=1.0)


def test_two_view_deterministic_by_seed():
    a = two_view_problem(50, seed=7, noise_px=1, outlier_fraction=0.2)
    b = two_view_problem(50, seed=7, noise_px=1, outlier_fraction=0.2)
    c = two_view_problem(50, seed=8, noise_px=1, outlier_fraction=0.2)
    np.testing.assert_array_equal(a.x2, b.x2)
    np.testing.assert_array_equal(a.is_outlier, b.is_outlier)
    assert not np.allclose(a.X, c.X)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(n_points=0), "n_points"),
        (dict(noise_px=-1), "noise_px"),
        (dict(outlier_fraction=1.5), "outlier_fraction"),
        (dict(K=np.eye(2)), r"K must have shape \(3, 3\)"),
    ],
)
def test_two_view_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        two_view_problem(**kwargs)


# ----------------------------------------------------------------------------- many views


@pytest.mark.parametrize(
    "case",
    [
        dict(seed=0),
        dict(seed=1, n_views=8, n_points=300, noise_px=1.0, outlier_fraction=0.1),
        dict(seed=2, n_views=2, n_points=100, K=COURSE_K),
    ],
    ids=lambda c: str(c["seed"]),
)
def test_multi_view_scene_invariants(case):
    s = multi_view_scene(**case)
    V, P = case.get("n_views", 5), case.get("n_points", 500)
    assert s.Cs.shape == (V, 3) and s.Rs.shape == (V, 3, 3) and s.X.shape == (P, 3)
    assert s.colors.shape == (P, 3) and s.colors.dtype == np.uint8
    np.testing.assert_allclose(
        np.einsum("vij,vkj->vik", s.Rs, s.Rs), np.broadcast_to(np.eye(3), (V, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(s.Rs), 1.0)
    # Every point seen at least twice; observations sorted by point, then camera.
    assert np.bincount(s.point_idx, minlength=P).min() >= 2
    order = np.lexsort((s.camera_idx, s.point_idx))
    np.testing.assert_array_equal(order, np.arange(len(order)))
    assert set(np.unique(s.camera_idx)) == set(range(V))
    for c in range(V):  # the true pixels are the projections, in front and inside
        m = s.camera_idx == c
        X = s.X[s.point_idx[m]]
        np.testing.assert_allclose(s.uv_true[m], project(s.K, s.Cs[c], s.Rs[c], X))
        assert depth(s.Cs[c], s.Rs[c], X).min() > 0
        # The cameras look at the points: the scene centre is near the image centre.
        centre = project(s.K, s.Cs[c], s.Rs[c], np.zeros((1, 3)))[0]
        assert np.linalg.norm(centre - [399.5, 299.5]) < 150
    assert inside(s.uv_true, s.image_size, 5).all() and inside(s.uv, s.image_size).all()
    n_out = round(case.get("outlier_fraction", 0.0) * len(s.uv))
    assert s.is_outlier.sum() == n_out
    error = np.linalg.norm(s.uv - s.uv_true, axis=1)
    if n_out:
        assert error[s.is_outlier].min() >= 10.0
    noise = case.get("noise_px", 0.0)
    assert error[~s.is_outlier].max() <= 5 * noise + 1e-12


def test_multi_view_scene_as_course_dataset(tmp_path):
    s = multi_view_scene(4, 60, seed=3, noise_px=0.5)
    write_sfm_dataset(tmp_path, s.K, s.dataset_rows(), n_images=4)
    ds = load_sfm_dataset(tmp_path)
    assert ds.n_rows == 60 and len(ds.obs_uv) == len(s.uv)
    # Files group the points by the first camera that sees them, in point order.
    first_camera = s.camera_idx[np.searchsorted(s.point_idx, np.arange(60))]
    row_of_point = np.argsort(np.argsort(first_camera, kind="stable"))
    order = np.argsort(row_of_point[s.point_idx], kind="stable")
    np.testing.assert_array_equal(ds.row_image, np.sort(first_camera) + 1)
    np.testing.assert_array_equal(ds.obs_image, s.camera_idx[order] + 1)
    np.testing.assert_allclose(ds.obs_uv, s.uv[order], atol=0.5e-4)


# ----------------------------------------------------------------------------- the building


@pytest.fixture(scope="module")
def regenerated(regenerated_data):
    return regenerated_data / "building"  # `course data`'s, see tests/conftest.py


@pytest.fixture(scope="module")
def bundled():
    return load_sfm_dataset(BUNDLED_DIR), load_sfm_ground_truth(BUNDLED_DIR)


def tokens(text: str) -> list[str]:
    return [t for t in re.split(r'[\s,\[\]{}:"]+', text) if t]


NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def test_bundled_copy_is_up_to_date(regenerated):
    """Regenerating gives the bundled files again (``course data`` is deterministic).

    Numbers may differ by one unit in their last printed digit and pixels by 1, which
    allows for floating-point differences across CPUs and library builds (SIMD paths of
    NumPy and OpenCV round differently); anything more means the copy is stale.
    """
    assert sorted(p.name for p in BUNDLED_DIR.iterdir()) == BUNDLED_FILES
    assert sorted(p.name for p in regenerated.iterdir()) == BUNDLED_FILES
    for name in BUNDLED_FILES:
        if name.endswith(".png"):
            old = iio.imread(BUNDLED_DIR / name).astype(int)
            new = iio.imread(regenerated / name).astype(int)
            assert old.shape == new.shape == (600, 800, 3), name
            assert np.abs(old - new).max() <= 1, f"{name} differs from its regeneration"
            continue
        old = tokens((BUNDLED_DIR / name).read_text())
        new = tokens((regenerated / name).read_text())
        assert len(old) == len(new), f"{name}: {len(old)} tokens, regenerated {len(new)}"
        for k, (a, b) in enumerate(zip(old, new, strict=True)):
            if a == b:
                continue
            assert NUMBER.match(a) and NUMBER.match(b), f"{name}, token {k}: {a!r} != {b!r}"
            unit = max(
                10.0 ** Decimal(a).as_tuple().exponent, 10.0 ** Decimal(b).as_tuple().exponent
            )
            assert abs(float(a) - float(b)) <= unit * (1 + 1e-9), f"{name}, token {k}: {a} != {b}"


def test_bundled_data_matches_ground_truth(bundled):
    ds, gt = bundled
    np.testing.assert_array_equal(ds.K, COURSE_K)
    np.testing.assert_array_equal(gt["K"], COURSE_K)
    assert ds.n_images == 5 and all(f is not None for f in ds.image_files)
    assert ds.n_rows == len(gt["X"]) == 3000
    np.testing.assert_array_equal(gt["row_image"], ds.row_image)
    np.testing.assert_array_equal(gt["color"][gt["row_point"]], ds.row_color)
    assert len(gt["obs_outlier"]) == len(ds.obs_uv)
    noise = gt["noise_px"]
    point = gt["row_point"][ds.obs_row]
    predicted = np.zeros_like(ds.obs_uv)
    for c in range(5):
        m = ds.obs_image == c + 1
        predicted[m] = project(gt["K"], gt["C"][c], gt["R"][c], gt["X"][point[m]])
        assert depth(gt["C"][c], gt["R"][c], gt["X"][point[m]]).min() > 0
    error = np.linalg.norm(ds.obs_uv - predicted, axis=1)
    outlier = gt["obs_outlier"]
    # Inliers: Gaussian noise of std noise_px per coordinate, so a Rayleigh distance
    # with mean noise * sqrt(pi / 2); none beyond 5 sigma (odds ~4e-6 each).
    assert error[~outlier].max() < 5 * noise
    assert error[~outlier].mean() == pytest.approx(noise * np.sqrt(np.pi / 2), rel=0.05)
    # Outliers: exactly 10 % of the triples, never a row's own observation.
    is_own = np.r_[True, ds.obs_row[1:] != ds.obs_row[:-1]]
    assert not outlier[is_own].any()
    assert outlier.sum() == round(gt["outlier_fraction"] * (~is_own).sum())
    # ... each at least 10 px (Sampson) from the epipolar line of its row's first
    # observation (less a hair for the 4 printed decimals).
    first = np.flatnonzero(is_own)[ds.obs_row]
    for k in np.flatnonzero(outlier)[:: max(1, outlier.sum() // 200)]:
        i, j = ds.obs_image[first[k]], ds.obs_image[k]
        F = fundamental_from_poses(
            gt["K"], gt["C"][i - 1], gt["R"][i - 1], gt["K"], gt["C"][j - 1], gt["R"][j - 1]
        )
        d = sampson_error_px(F, ds.obs_uv[first[k]][None], ds.obs_uv[k][None])[0]
        assert d >= gt["outlier_min_px"] - 1e-3
    # Tracks of every length, in every file, and matches between every pair.
    counts = np.bincount(ds.obs_row)
    assert counts.min() >= 2 and set(counts) == {2, 3, 4, 5}
    assert set(ds.row_image) == {1, 2, 3, 4}
    assert len(ds.pairs()) == 10


def test_bundled_points_have_the_rendered_colours(bundled):
    """Each inlier observation shows its point's colour in the rendered image.

    This checks the occlusion test against the renderer: an observation of a point that
    is hidden (behind the porch or the tower) would show the occluder's colour. Texture
    edges make a few pixels differ even then, hence the best of the 3 x 3 neighbourhood
    and a small allowance; generating the data without the occlusion test gives ~0.85 %.
    """
    ds, gt = bundled
    point = gt["row_point"][ds.obs_row]
    best = []
    for c in range(5):
        image = ds.load_image(c + 1).astype(int)
        m = (ds.obs_image == c + 1) & ~gt["obs_outlier"]
        x = np.round(project(gt["K"], gt["C"][c], gt["R"][c], gt["X"][point[m]])).astype(int)
        colour = gt["color"][point[m]].astype(int)
        diffs = [
            np.abs(image[x[:, 1] + dv, x[:, 0] + du] - colour).max(axis=1)
            for du in (-1, 0, 1)
            for dv in (-1, 0, 1)
        ]
        best.append(np.min(diffs, axis=0))
    best = np.concatenate(best)
    assert np.median(best) <= 3
    assert np.mean(best > 40) < 0.005


def test_sift_finds_true_matches_in_the_rendered_images(bundled):
    """The images are textured enough for the course's from-images pipeline."""
    ds, gt = bundled
    sift = cv2.SIFT_create()
    features = []
    for i in (1, 2):
        gray = cv2.cvtColor(ds.load_image(i), cv2.COLOR_RGB2GRAY)
        features.append(sift.detectAndCompute(gray, None))
    (k1, d1), (k2, d2) = features
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in knn if m.distance < 0.75 * n.distance]  # Lowe's ratio test
    x1 = np.array([k1[m.queryIdx].pt for m in good])
    x2 = np.array([k2[m.trainIdx].pt for m in good])
    F = fundamental_from_poses(gt["K"], gt["C"][0], gt["R"][0], gt["K"], gt["C"][1], gt["R"][1])
    d = sampson_error_px(F, x1, x2)
    assert len(good) >= 300, f"only {len(good)} SIFT matches"
    assert np.mean(d < 2.0) >= 0.8, f"only {np.mean(d < 2.0):.0%} of SIFT matches are true"


def test_write_building_without_noise(tmp_path):
    folder = write_building(
        tmp_path, seed=3, noise_px=0.0, outlier_fraction=0.0, images=False, n_tracks=500
    )
    assert not list(folder.glob("*.png"))
    ds, gt = load_sfm_dataset(folder), load_sfm_ground_truth(folder)
    assert ds.n_images == 5 and ds.n_rows == 500 and not gt["obs_outlier"].any()
    point = gt["row_point"][ds.obs_row]
    for c in range(5):
        m = ds.obs_image == c + 1
        x = project(gt["K"], gt["C"][c], gt["R"][c], gt["X"][point[m]])
        # Only the printed decimals: 4 for pixels, 6 (metres) for X.
        np.testing.assert_allclose(ds.obs_uv[m], x, atol=1e-3)
    other = load_sfm_ground_truth(
        write_building(tmp_path / "seed4", seed=4, images=False, n_tracks=500)
    )
    assert not np.allclose(gt["X"], other["X"])
