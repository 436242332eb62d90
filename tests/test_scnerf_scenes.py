"""The self-calibrating NeRF's datasets (data_synthetic/scnerf_scenes.py) and their copies."""

from __future__ import annotations

import json
import math

import cv2
import imageio.v3 as iio
import numpy as np
import pytest

from course.data.blender import load_blender
from course.data.sfm_dataset import load_sfm_dataset
from course.data.sfm_truth import load_sfm_ground_truth
from course.provided.geometry import apply_radial, invert_radial, project, rotation_angle_deg
from data_synthetic import (
    BUILDING_NERF_DIR,
    BUNDLED_DIR,
    SCNERF_FORWARD_DIR,
    SCNERF_OBJECT_DIR,
)
from data_synthetic.building import (
    COURSE_K,
    IMAGE_SIZE,
    building_scene,
    project_distorted,
)
from data_synthetic.building import render_view as render_building
from data_synthetic.scnerf_scenes import (
    BUILDING_NERF,
    FOCAL_ERROR,
    cast,
    exact_correspondences,
    load_scene,
    pixel_rays,
    project_points,
    true_camera,
    true_intrinsics,
    write_building_nerf,
    write_scnerf_forward,
    write_scnerf_object,
)

BUNDLED = {"forward": SCNERF_FORWARD_DIR, "object": SCNERF_OBJECT_DIR}
WRITERS = {"forward": write_scnerf_forward, "object": write_scnerf_object}
COUNTS = {"forward": (20, 4), "object": (24, 6)}
SMALL = (96, 72)


def files_of(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def read(folder, name):
    return json.loads((folder / name).read_text())


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Each scene written twice at 96 x 72 with 2 x 2 samples (fast)."""
    root = tmp_path_factory.mktemp("scnerf")
    return {
        name: [writer(root / f"{name}_{k}", size=SMALL, samples=2) for k in range(2)]
        for name, writer in WRITERS.items()
    }


# ----------------------------------------------------------------------------- the camera


def formula_ray(K, k, c2w, u, v):
    """The documented ray (docs/formats.md) once more: origin and direction (camera z = -1)."""
    n = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]])
    r2 = n @ n
    n_u = n * (1 + k[0] * r2 + k[1] * r2 * r2)
    return c2w[:3, 3], c2w[:3, :3] @ np.array([n_u[0], -n_u[1], -1.0])


def test_true_camera_is_as_documented():
    K, k = true_intrinsics(128, 96)
    np.testing.assert_array_equal(K, [[112, 0, 67.5], [0, 111, 45.5], [0, 0, 1]])
    assert k[0] > 0 and 0 < k[1] < k[0]  # barrel in the pixel -> ray convention
    fov = math.degrees(2 * math.atan(64 / K[0, 0]))
    assert 55 <= fov <= 65
    # Every image corner moves by at least 2.5 px from where a pinhole camera puts it.
    corners = np.array([[0, 0], [128, 0], [0, 96], [128, 96]], float)
    f = np.diag(K)[:2]
    n = (corners - K[:2, 2]) / f
    moved = np.linalg.norm((apply_radial(n, k) - n) * f, axis=1)
    assert moved.min() >= 2.5 and moved.max() < 6
    # Intrinsics scale with the size; the distortion is in normalised coordinates.
    K2, k2 = true_intrinsics(256, 192)
    np.testing.assert_allclose(K2[:2], 2 * K[:2])
    assert k2 == k
    K3, _ = true_intrinsics(96, 72)
    assert K3[0, 2] - 48 == pytest.approx(0.75 * 3.5) and K3[1, 2] - 36 == pytest.approx(
        -0.75 * 2.5
    )


@pytest.mark.parametrize("name", BUNDLED)
def test_distortion_is_the_documented_model(name):
    """Cast the documented ray, hit the scene, project the hit: the pixel comes back."""
    folder = BUNDLED[name]
    camera = true_camera(folder)
    scene = load_scene(folder)
    K, k = camera["K"], camera["k"]
    rng = np.random.default_rng(5)
    for c2w in camera["c2w_train"][::5]:
        uv = rng.uniform(0, 1, (40, 2)) * [camera["width"], camera["height"]]
        uv[:4] = [[0, 0], [128, 0], [0, 96], [128, 96]]  # the corners, most distorted
        for u, v in uv:
            o, d = formula_ray(K, k, c2w, u, v)
            t = cast(scene, o, d[None])["t"][0]
            assert np.isfinite(t) and scene.near < t < scene.far
            back, z = project_points(K, k, c2w, (o + t * d)[None])
            np.testing.assert_allclose(back[0], [u, v], atol=1e-6)
            assert z[0] == pytest.approx(t, rel=1e-9)
        o, d = pixel_rays(K, k, c2w, uv)
        expected = np.array([formula_ray(K, k, c2w, u, v)[1] for u, v in uv])
        np.testing.assert_allclose(d, expected, atol=1e-12)


def test_project_points_inverts_pixel_rays_and_checks_input():
    K, k = true_intrinsics(128, 96)
    c2w = np.eye(4)
    c2w[:3, 3] = [0.3, -0.2, 1.0]
    uv = np.random.default_rng(0).uniform(-10, 140, (500, 2))
    o, d = pixel_rays(K, k, c2w, uv)
    t = np.random.default_rng(1).uniform(0.5, 9, 500)
    back, z = project_points(K, k, c2w, o + t[:, None] * d)
    np.testing.assert_allclose(back, uv, atol=1e-8)
    np.testing.assert_allclose(z, t, rtol=1e-12)
    behind, z = project_points(K, k, c2w, o[:1] - d[:1])
    assert z[0] < 0 and np.isnan(behind).all()
    n = np.random.default_rng(2).uniform(-0.8, 0.8, (100, 2))
    np.testing.assert_allclose(invert_radial(apply_radial(n, k), k), n, atol=1e-14)
    for bad, message in (
        ((np.eye(2), k, c2w, uv), "K must have shape"),
        ((K, (0.1,), c2w, uv), "k must have shape"),
        ((K, k, np.eye(3), uv), "c2w must have shape"),
        ((K, k, c2w, uv[:, :1]), "uv must have shape"),
    ):
        with pytest.raises(ValueError, match=message):
            pixel_rays(*bad)
    with pytest.raises(ValueError, match="X must have shape"):
        project_points(K, k, c2w, uv)


# ----------------------------------------------------------------------------- the files


def test_regeneration_is_deterministic(small):
    for name, (a, b) in small.items():
        names = files_of(a)
        assert names == files_of(b)
        assert len([n for n in names if n.endswith(".png")]) == sum(COUNTS[name])
        for file in names:
            if file.endswith(".png"):
                image = iio.imread(a / file)
                assert image.shape == (SMALL[1], SMALL[0], 3) and image.dtype == np.uint8
                np.testing.assert_array_equal(image, iio.imread(b / file), err_msg=file)
            else:
                assert (a / file).read_bytes() == (b / file).read_bytes(), f"{name}: {file}"


def same_json(a, b, where="") -> None:
    """Equal JSON values, numbers to 1e-11 (the files print 12 decimals; floating point
    may differ in the last bit across CPUs and library builds)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), where
        for key in a:
            same_json(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            same_json(x, y, f"{where}[{k}]")
    elif isinstance(a, bool | str) or a is None:
        assert a == b, where
    else:
        assert abs(a - b) <= 1e-11 * max(1.0, abs(a)), f"{where}: {a} != {b}"


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_copy_is_up_to_date(name, regenerated_data):
    """Regenerating gives the bundled copy: the same files, JSON numbers to the last
    printed digit, depths exactly and pixels within 1 (OpenCV builds the textures and
    samples them, and its SIMD paths may round differently on another CPU)."""
    old, new = BUNDLED[name], regenerated_data / f"scnerf_{name}"  # `course data`'s
    names = files_of(old)
    assert names == files_of(new)
    for file in names:
        if file.endswith(".png"):
            a, b = iio.imread(old / file).astype(int), iio.imread(new / file).astype(int)
            assert a.shape == b.shape and np.abs(a - b).max() <= 1, file
        elif file.endswith(".npy"):
            np.testing.assert_array_equal(np.load(old / file), np.load(new / file), err_msg=file)
        else:
            same_json(read(old, file), read(new, file), file)


def test_building_nerf_copy_is_up_to_date(tmp_path):
    """The text files of building_nerf regenerate exactly (to the last printed digit),
    and its first and last images within 1 per pixel."""
    new = write_building_nerf(tmp_path, images=False)
    for path in sorted(new.iterdir()):
        old = (BUILDING_NERF_DIR / path.name).read_text().split()
        fresh = path.read_text().split()
        assert len(old) == len(fresh), path.name
        for a, b in zip(old, fresh, strict=True):
            if a != b:
                assert abs(float(a.strip(",[]")) - float(b.strip(",[]"))) <= 1e-6, path.name
    assert len(list(BUILDING_NERF_DIR.glob("*.png"))) == BUILDING_NERF["n_views"]
    scene = building_scene(0, **BUILDING_NERF)
    for index in (0, BUILDING_NERF["n_views"] - 1):
        image = render_building(scene, index).astype(int)
        bundled = iio.imread(BUILDING_NERF_DIR / f"{index + 1}.png").astype(int)
        assert np.abs(image - bundled).max() <= 1, f"{index + 1}.png"


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_layout_and_loader(name):
    folder = BUNDLED[name]
    n_train, n_test = COUNTS[name]
    names = set(files_of(folder))
    expected = {"ground_truth.json", "scene.json", "transforms_train.json", "transforms_test.json"}
    expected |= {f"train/r_{i}.png" for i in range(n_train)}
    expected |= {f"test/r_{i}.png" for i in range(n_test)} | {
        f"test/r_{i}_depth.npy" for i in range(n_test)
    }
    assert names == expected
    truth = read(folder, "ground_truth.json")
    for split, n in (("train", n_train), ("test", n_test)):
        data = load_blender(folder, split)
        assert len(data) == n and (data.height, data.width) == (96, 128)
        assert data.distortion == (0.0, 0.0)
        assert (data.near, data.far) == (truth["near"], truth["far"])
        assert data.alphas.min() == 1
    camera = true_camera(folder)
    assert camera["c2w_train"].shape == (n_train, 4, 4)
    assert camera["c2w_test"].shape == (n_test, 4, 4)
    K, k = true_intrinsics(128, 96)
    np.testing.assert_array_equal(camera["K"], K)
    assert camera["k"] == k
    paths = [f["file_path"] for f in truth["frames"]]
    assert paths == [f"./train/r_{i}" for i in range(n_train)] + [
        f"./test/r_{i}" for i in range(n_test)
    ]
    assert read(folder, "scene.json")["scene"] == name


@pytest.mark.parametrize("name", BUNDLED)
def test_initial_camera_is_off_as_documented(name):
    folder = BUNDLED[name]
    truth = read(folder, "ground_truth.json")
    camera = true_camera(folder)
    for split in ("train", "test"):
        given = read(folder, f"transforms_{split}.json")
        ratio = (given["fl_x"] / truth["fl_x"], given["fl_y"] / truth["fl_y"])
        assert ratio[0] == pytest.approx(1 + FOCAL_ERROR) and ratio[1] == pytest.approx(ratio[0])
        assert 0.08 <= ratio[0] - 1 <= 0.10
        assert (given["cx"], given["cy"]) == (64.0, 48.0)
        assert (given["k1"], given["k2"]) == (0.0, 0.0)
        assert (given["w"], given["h"]) == (128, 96)
        assert (given["near"], given["far"]) == (truth["near"], truth["far"])
        poses = np.array([f["transform_matrix"] for f in given["frames"]])
        true = camera[f"c2w_{split}"]
        for c2w, c2w_true in zip(poses, true, strict=True):
            np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
            np.testing.assert_allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-10)
            assert 1.0 <= rotation_angle_deg(c2w[:3, :3], c2w_true[:3, :3]) <= 2.0
            distance = 5.0 if name == "forward" else np.linalg.norm(c2w_true[:3, 3] - [0, 0, 0.8])
            shift = np.linalg.norm(c2w[:3, 3] - c2w_true[:3, 3]) / distance
            assert 0.005 <= shift <= 0.015


def test_camera_layouts():
    forward = true_camera(SCNERF_FORWARD_DIR)
    R = np.concatenate([forward["c2w_train"], forward["c2w_test"]])[:, :3, :3]
    assert max(rotation_angle_deg(a, b) for a in R for b in R) < 3.0
    # All look forward (down world -z).
    assert np.all(R[:, 2, 2] > math.cos(math.radians(3)))
    obj = true_camera(SCNERF_OBJECT_DIR)
    poses = np.concatenate([obj["c2w_train"], obj["c2w_test"]])
    centres = poses[:, :3, 3] - [0, 0, 0.8]
    azimuth = np.degrees(np.arctan2(centres[:, 0], -centres[:, 1]))
    assert azimuth.max() - azimuth.min() >= 120
    # Each camera looks at the objects: its -z axis passes near the look-at point.
    forward_axis = -poses[:, :3, 2]
    to_target = -centres / np.linalg.norm(centres, axis=1, keepdims=True)
    assert np.all(np.sum(forward_axis * to_target, axis=1) > math.cos(math.radians(5)))


@pytest.mark.parametrize("name", BUNDLED)
def test_test_depth_is_the_ray_casting(name):
    folder = BUNDLED[name]
    camera = true_camera(folder)
    scene = load_scene(folder)
    truth = read(folder, "ground_truth.json")
    W, H = camera["width"], camera["height"]
    j, i = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    centres = np.stack([i.ravel(), j.ravel()], 1)
    for index, c2w in enumerate(camera["c2w_test"]):
        depth = np.load(folder / "test" / f"r_{index}_depth.npy")
        assert depth.shape == (H, W) and depth.dtype == np.float32
        o, d = pixel_rays(camera["K"], camera["k"], c2w, centres)
        t = cast(scene, o[0], d)["t"].reshape(H, W)
        np.testing.assert_array_equal(depth, t.astype(np.float32))
        # near and far contain every surface; the generator asserts it for every ray.
        assert truth["near"] < depth.min() and depth.max() < truth["far"]
        X = (o + t.reshape(-1, 1) * d)[::97]
        uv, z = project_points(camera["K"], camera["k"], c2w, X)
        np.testing.assert_allclose(uv, centres[::97], atol=1e-6)
        np.testing.assert_allclose(z, depth.reshape(-1)[::97], rtol=1e-6)


@pytest.mark.parametrize("name", BUNDLED)
def test_views_have_sift_features(name):
    sift = cv2.SIFT_create()
    counts = []
    for path in sorted(BUNDLED[name].glob("*/r_*.png")):
        grey = cv2.cvtColor(iio.imread(path), cv2.COLOR_RGB2GRAY)
        counts.append(len(sift.detect(grey, None)))
    assert len(counts) == sum(COUNTS[name])
    assert min(counts) >= 40, counts


@pytest.mark.parametrize("name", BUNDLED)
def test_exact_correspondences(name):
    folder = BUNDLED[name]
    camera = true_camera(folder)
    scene = load_scene(folder)
    c = exact_correspondences(folder, n_points=200, seed=3)
    n_train = COUNTS[name][0]
    assert c["X"].shape == (200, 3) and c["uv"].shape == (200, n_train, 2)
    assert c["visible"].shape == (200, n_train) and c["visible"].dtype == bool
    rows = np.arange(200)
    assert c["visible"][rows, c["source"]].all()
    assert c["visible"].sum(axis=1).mean() >= 4  # most points are seen several times
    # Every visible observation's ray hits the point itself first.
    for v in range(n_train):
        seen = c["visible"][:, v]
        o, d = pixel_rays(camera["K"], camera["k"], camera["c2w_train"][v], c["uv"][seen, v])
        t = cast(scene, o[0], d)["t"]
        np.testing.assert_allclose(o + t[:, None] * d, c["X"][seen], atol=1e-8)
    # Occlusion is tested, not only the image bounds.
    uv = c["uv"]
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= 128) & (uv[..., 1] >= 0) & (uv[..., 1] <= 96)
    assert (inside & ~c["visible"]).any()
    again = exact_correspondences(folder, n_points=200, seed=3)
    np.testing.assert_array_equal(again["uv"], c["uv"])


def test_small_size_works(small):
    for name, (folder, _) in small.items():
        truth = read(folder, "ground_truth.json")
        K, k = true_intrinsics(*SMALL)
        assert (truth["w"], truth["h"]) == SMALL
        assert (truth["fl_x"], truth["cx"], truth["cy"]) == (K[0, 0], K[0, 2], K[1, 2])
        assert load_blender(folder, "test").images.shape[1:] == (72, 96, 3)
        assert read(folder, "scene.json")["samples_per_pixel"] == 4, name


# ----------------------------------------------------------------------------- the building


@pytest.fixture(scope="module")
def building_nerf():
    return load_sfm_dataset(BUILDING_NERF_DIR), load_sfm_ground_truth(BUILDING_NERF_DIR)


def test_building_nerf_layout(building_nerf):
    ds, gt = building_nerf
    n_views = BUILDING_NERF["n_views"]
    assert ds.n_images == n_views == len(gt["C"]) and 24 <= n_views <= 40
    assert all(f is not None for f in ds.image_files)
    assert ds.load_image(1).shape == (240, 320, 3)
    assert gt["image_size"] == (320, 240)
    np.testing.assert_allclose(ds.K, gt["K"], rtol=1e-12)  # the pinhole K, no distortion
    np.testing.assert_allclose(gt["K"][0, 0], COURSE_K[0, 0] * 0.4)
    assert gt["distortion"] == BUILDING_NERF["distortion"]
    truth = read(BUILDING_NERF_DIR, "ground_truth.json")
    assert "normalised coordinates" in truth["distortion_model"]
    assert sum(p.stat().st_size for p in BUILDING_NERF_DIR.iterdir()) < 6.5e6
    angles = np.degrees(np.arctan2(gt["C"][:, 0], -(gt["C"][:, 1] + 1.0)))
    assert angles.max() - angles.min() > 60


def test_building_nerf_matches_agree_with_ground_truth(building_nerf):
    ds, gt = building_nerf
    scene = building_scene(
        gt["seed"],
        n_views=BUILDING_NERF["n_views"],
        image_size=BUILDING_NERF["image_size"],
        arc_deg=BUILDING_NERF["arc_deg"],
        distortion=gt["distortion"],
    )
    np.testing.assert_allclose(scene.Cs, gt["C"], atol=1e-9)
    np.testing.assert_allclose(scene.Rs, gt["R"], atol=1e-12)
    point = gt["row_point"][ds.obs_row]
    predicted = np.zeros_like(ds.obs_uv)
    pinhole = np.zeros_like(ds.obs_uv)
    for c in range(ds.n_images):
        m = ds.obs_image == c + 1
        predicted[m] = project_distorted(scene, c, gt["X"][point[m]])
        pinhole[m] = project(gt["K"], gt["C"][c], gt["R"][c], gt["X"][point[m]])
    error = np.linalg.norm(ds.obs_uv - predicted, axis=1)
    inlier = ~gt["obs_outlier"]
    noise = gt["noise_px"]
    assert error[inlier].max() < 5 * noise
    assert error[inlier].mean() == pytest.approx(noise * np.sqrt(np.pi / 2), rel=0.05)
    # The distortion is in the observations: the pinhole projections are off, most near
    # the image's border.
    shift = np.linalg.norm(predicted - pinhole, axis=1)
    assert 1.0 < shift.max() < 2.0
    assert np.linalg.norm(ds.obs_uv - pinhole, axis=1)[inlier].mean() > error[inlier].mean()


def test_building_nerf_points_have_the_rendered_colours(building_nerf):
    """Inlier observations show their point's colour in the (distorted) images.

    The colour of each inlier observation's point against the image, bilinearly at the
    observation's true (noise-free) position: close almost everywhere (texture edges and
    occlusion boundaries, a pixel wide at 320 x 240, account for the rest), and near the
    border, where the distortion moves the points by 1 to 1.6 px, clearly closer with the
    distorted projection than with the pinhole one.
    """
    ds, gt = building_nerf
    scene = building_scene(gt["seed"], **(BUILDING_NERF | {"distortion": gt["distortion"]}))
    point = gt["row_point"][ds.obs_row]
    diffs = {"distorted": [], "pinhole": []}
    radius = []
    for c in range(ds.n_images):
        image = ds.load_image(c + 1).astype(np.float32)
        m = (ds.obs_image == c + 1) & ~gt["obs_outlier"]
        X, colour = gt["X"][point[m]], gt["color"][point[m]]
        for mode in diffs:
            if mode == "distorted":
                x = project_distorted(scene, c, X).astype(np.float32)
            else:
                x = project(gt["K"], gt["C"][c], gt["R"][c], X).astype(np.float32)
            seen = cv2.remap(image, x[None, :, 0], x[None, :, 1], cv2.INTER_LINEAR)[0]
            diffs[mode].append(np.abs(seen - colour).max(axis=1))
        radius.append(np.linalg.norm(x - gt["K"][:2, 2], axis=1))
    distorted, pinhole = (np.concatenate(diffs[m]) for m in ("distorted", "pinhole"))
    border = np.concatenate(radius) > 150
    assert np.median(distorted) <= 8
    assert np.mean(distorted > 60) < 0.05
    assert border.sum() > 1000
    assert np.median(distorted[border]) < 0.8 * np.median(pinhole[border])


def test_old_building_unchanged_by_construction():
    """The defaults are the 5-view dataset: same cameras, K and size, no distortion keys."""
    gt = load_sfm_ground_truth(BUNDLED_DIR)
    scene = building_scene(gt["seed"])
    assert scene.image_size == IMAGE_SIZE and scene.distortion == (0.0, 0.0)
    np.testing.assert_array_equal(scene.K, COURSE_K)
    np.testing.assert_allclose(scene.Cs, gt["C"], atol=1e-9)
    np.testing.assert_allclose(scene.Rs, gt["R"], atol=1e-12)
    truth = read(BUNDLED_DIR, "ground_truth.json")
    assert not {"k1", "k2", "distortion_model"} & set(truth)
    assert gt["distortion"] == (0.0, 0.0)
