"""The synthetic Blender-format NeRF scene (data_synthetic/nerf_scene.py) and its bundled copy."""

from __future__ import annotations

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest

from data_synthetic import NERF_SCENE_DIR
from data_synthetic.nerf_scene import (
    CAMERA_ANGLE_X,
    PRIMITIVES,
    render_view,
)

SPLITS = {"train": 100, "val": 10, "test": 20}
SIZE = 100


def files_of(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def transforms(split):
    return json.loads((NERF_SCENE_DIR / f"transforms_{split}.json").read_text())


def scene():
    return json.loads((NERF_SCENE_DIR / "scene.json").read_text())


@pytest.fixture(scope="module")
def regenerated(regenerated_data):
    return regenerated_data / "nerf_scene"  # `course data`'s, see tests/conftest.py


def test_bundled_copy_is_up_to_date(regenerated):
    """Regenerating gives the bundled copy: the same files, byte for byte.

    The PNG files are compared by their pixels, which is what the generator decides; the
    bytes of a PNG stream also depend on the zlib build that compressed it.
    """
    names = files_of(NERF_SCENE_DIR)
    assert names == files_of(regenerated)
    for name in names:
        old, new = NERF_SCENE_DIR / name, regenerated / name
        if name.endswith(".png"):
            np.testing.assert_array_equal(iio.imread(old), iio.imread(new), err_msg=name)
        else:
            assert old.read_bytes() == new.read_bytes(), f"{name} differs from its regeneration"


def test_layout_and_sizes():
    names = set(files_of(NERF_SCENE_DIR))
    expected = {"scene.json"} | {f"transforms_{s}.json" for s in SPLITS}
    for split, n in SPLITS.items():
        expected |= {f"{split}/r_{k}.png" for k in range(n)}
    expected |= {f"test/r_{k}_depth.npy" for k in range(SPLITS["test"])}
    assert names == expected
    for split, n in SPLITS.items():
        assert len(transforms(split)["frames"]) == n
    for name in ("train/r_0.png", "val/r_9.png", "test/r_19.png"):
        image = iio.imread(NERF_SCENE_DIR / name)
        assert image.shape == (SIZE, SIZE, 4) and image.dtype == np.uint8
    depth = np.load(NERF_SCENE_DIR / "test/r_0_depth.npy")
    assert depth.shape == (SIZE, SIZE) and depth.dtype == np.float32
    total = sum((NERF_SCENE_DIR / name).stat().st_size for name in names)
    assert total < 4e6, f"the bundled scene takes {total / 1e6:.1f} MB"
    described = scene()
    assert (described["width"], described["height"]) == (SIZE, SIZE)
    assert [described[f"n_{s}"] for s in SPLITS] == list(SPLITS.values())
    assert (described["near"], described["far"]) == (2.0, 6.0)


@pytest.mark.parametrize("split", list(SPLITS))
def test_transforms_format(split):
    data = transforms(split)
    assert set(data) == {"camera_angle_x", "frames"}
    assert data["camera_angle_x"] == pytest.approx(0.6911112070083618)
    for k, frame in enumerate(data["frames"]):
        assert set(frame) == {"file_path", "rotation", "transform_matrix"}
        assert frame["file_path"] == f"./{split}/r_{k}"
        assert isinstance(frame["rotation"], float)
        c2w = np.array(frame["transform_matrix"])
        assert c2w.shape == (4, 4)
        np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
        R, C = c2w[:3, :3], c2w[:3, 3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
        assert np.linalg.norm(C) == pytest.approx(4.0, abs=1e-9)
        assert C[2] >= 0
        # The camera looks down its -z axis, at the origin; world z is up in the image.
        np.testing.assert_allclose(-R[:, 2], -C / np.linalg.norm(C), atol=1e-9)
        assert R[2, 1] > 0 and abs(R[2, 0]) < 1e-9
    if split == "test":  # an orbit at a fixed elevation
        heights = [f["transform_matrix"][2][3] for f in data["frames"]]
        np.testing.assert_allclose(heights, 2.0, atol=1e-9)


def test_splits_have_different_cameras():
    centres = {
        s: np.array([np.array(f["transform_matrix"])[:3, 3] for f in transforms(s)["frames"]])
        for s in SPLITS
    }
    for a, b in [("train", "val"), ("train", "test"), ("val", "test")]:
        gaps = np.linalg.norm(centres[a][:, None] - centres[b][None], axis=2)
        assert gaps.min() > 1e-3, f"{a} and {b} share a camera"


def surface_distance(primitive: dict, X: np.ndarray) -> np.ndarray:
    """Distance of points (N, 3) to the surface of a primitive of scene.json."""
    if primitive["type"] == "sphere":
        return np.abs(np.linalg.norm(X - primitive["center"], axis=1) - primitive["radius"])
    if primitive["type"] == "box":
        q = np.abs((X - primitive["center"]) @ np.array(primitive["axes"]))
        excess = q - np.array(primitive["half_size"])
        outside = np.linalg.norm(np.maximum(excess, 0), axis=1)
        return np.abs(outside + np.minimum(excess.max(axis=1), 0))
    rho = np.linalg.norm(X[:, :2] - primitive["center"], axis=1)
    mid = 0.5 * (primitive["z_min"] + primitive["z_max"])
    half_height = 0.5 * (primitive["z_max"] - primitive["z_min"])
    excess = np.stack([rho - primitive["radius"], np.abs(X[:, 2] - mid) - half_height], 1)
    outside = np.linalg.norm(np.maximum(excess, 0), axis=1)
    return np.abs(outside + np.minimum(excess.max(axis=1), 0))


@pytest.mark.parametrize("view", [0, 7, 13])
def test_depth_points_lie_on_the_surfaces(view):
    frame = transforms("test")["frames"][view]
    c2w = np.array(frame["transform_matrix"])
    depth = np.load(NERF_SCENE_DIR / f"test/r_{view}_depth.npy")
    f = 0.5 * SIZE / math.tan(0.5 * transforms("test")["camera_angle_x"])
    rows, cols = np.nonzero(np.isfinite(depth))
    pick = np.random.default_rng(view).choice(len(rows), 200, replace=False)
    j, i = rows[pick], cols[pick]
    d_cam = np.stack([(i + 0.5 - SIZE / 2) / f, -(j + 0.5 - SIZE / 2) / f, -np.ones(len(i))], 1)
    X = c2w[:3, 3] + depth[j, i, None].astype(float) * (d_cam @ c2w[:3, :3].T)
    distances = np.stack([surface_distance(p, X) for p in scene()["primitives"]])
    assert distances.min(axis=0).max() < 2e-6
    # Every primitive shows up somewhere in the test views.
    if view == 0:
        seen = set()
        for k in range(SPLITS["test"]):
            frame = transforms("test")["frames"][k]
            c2w = np.array(frame["transform_matrix"])
            depth = np.load(NERF_SCENE_DIR / f"test/r_{k}_depth.npy")
            j, i = np.nonzero(np.isfinite(depth))
            d_cam = np.stack([(i + 0.5 - 50) / f, -(j + 0.5 - 50) / f, -np.ones(len(i))], 1)
            X = c2w[:3, 3] + depth[j, i, None].astype(float) * (d_cam @ c2w[:3, :3].T)
            d = np.stack([surface_distance(p, X) for p in scene()["primitives"]])
            seen |= set(np.argmin(d, axis=0).tolist())
        assert seen == set(range(len(PRIMITIVES)))


def test_scene_json_matches_the_generator():
    assert scene()["primitives"] == [dict(p) for p in PRIMITIVES]
    assert scene()["camera_angle_x"] == CAMERA_ANGLE_X


@pytest.mark.parametrize("view", range(0, 20, 4))
def test_alpha_matches_the_depth(view):
    alpha = iio.imread(NERF_SCENE_DIR / f"test/r_{view}.png")[..., 3].astype(int)
    depth = np.load(NERF_SCENE_DIR / f"test/r_{view}_depth.npy")
    finite = np.pad(np.isfinite(depth), 1, constant_values=False)
    padded = np.pad(depth, 1, constant_values=np.inf)
    centre = finite[1:-1, 1:-1]
    neighbours = [finite[:-2, 1:-1], finite[2:, 1:-1], finite[1:-1, :-2], finite[1:-1, 2:]]
    empty = ~centre & ~np.any(neighbours, axis=0)
    assert empty.sum() > 1000 and np.all(alpha[empty] == 0)
    # Interior: the pixel and its 8 neighbours hit the same smooth surface.
    window = np.stack(
        [padded[1 + a : SIZE + 1 + a, 1 + b : SIZE + 1 + b] for a in (-1, 0, 1) for b in (-1, 0, 1)]
    )
    hit = np.all(np.isfinite(window), axis=0)
    interior = hit & (np.ptp(np.where(hit, window, 0.0), axis=0) < 0.05)
    assert interior.sum() > 300 and np.all(alpha[interior] == 255)
    # Partly covered pixels exist along the silhouettes (anti-aliasing).
    assert np.any((alpha > 0) & (alpha < 255))


def test_colours_of_empty_pixels_are_zero():
    image = iio.imread(NERF_SCENE_DIR / "train/r_0.png")
    assert np.all(image[image[..., 3] == 0] == 0)


def test_near_far_contain_every_depth():
    for k in range(SPLITS["test"]):
        depth = np.load(NERF_SCENE_DIR / f"test/r_{k}_depth.npy")
        hit = depth[np.isfinite(depth)]
        assert len(hit) > 1000
        assert hit.min() > 2.0 and hit.max() < 6.0
        assert np.all(np.isinf(depth[~np.isfinite(depth)]))


def test_specular_term_is_view_dependent():
    frame = transforms("test")["frames"][3]
    c2w = np.array(frame["transform_matrix"])
    shiny = render_view(c2w, SIZE)
    np.testing.assert_array_equal(shiny, iio.imread(NERF_SCENE_DIR / "test/r_3.png"))
    matte = render_view(c2w, SIZE, specular=False)
    np.testing.assert_array_equal(shiny[..., 3], matte[..., 3])
    brighter = shiny[..., :3].astype(int) - matte[..., :3]
    assert brighter.min() >= 0 and brighter.max() > 60 and np.mean(brighter > 5) > 0.005


def test_same_point_seen_from_two_views_changes_colour():
    """The Lambertian part is the same from every view, the highlight is not: a surface point
    seen in two test views has the same matte colour and different shiny colours."""
    data = transforms("test")
    f = 0.5 * SIZE / math.tan(0.5 * data["camera_angle_x"])
    c2w_a = np.array(data["frames"][0]["transform_matrix"])
    c2w_b = np.array(data["frames"][2]["transform_matrix"])
    depth = np.load(NERF_SCENE_DIR / "test/r_0_depth.npy")
    shiny = [render_view(c, SIZE, samples=1) for c in (c2w_a, c2w_b)]
    matte = [render_view(c, SIZE, samples=1, specular=False) for c in (c2w_a, c2w_b)]
    j, i = np.nonzero(np.isfinite(depth))
    d_cam = np.stack([(i + 0.5 - 50) / f, -(j + 0.5 - 50) / f, -np.ones(len(i))], 1)
    X = c2w_a[:3, 3] + depth[j, i, None].astype(float) * (d_cam @ c2w_a[:3, :3].T)
    # Project into view b, keep points seen there exactly at a pixel centre's neighbourhood.
    camera = (X - c2w_b[:3, 3]) @ c2w_b[:3, :3]
    u = f * camera[:, 0] / -camera[:, 2] + 50
    v = -f * camera[:, 1] / -camera[:, 2] + 50
    ib, jb = np.floor(u).astype(int), np.floor(v).astype(int)
    close = (np.abs(u - ib - 0.5) < 0.05) & (np.abs(v - jb - 0.5) < 0.05)
    depth_b = np.load(NERF_SCENE_DIR / "test/r_2_depth.npy")
    visible = close & (np.abs(depth_b[jb.clip(0, 99), ib.clip(0, 99)] - -camera[:, 2]) < 1e-3)
    assert visible.sum() >= 5
    a = (j[visible], i[visible])
    b = (jb[visible], ib[visible])
    matte_gap = np.abs(matte[0][a][:, :3].astype(int) - matte[1][b][:, :3]).max(axis=1)
    shiny_gap = np.abs(shiny[0][a][:, :3].astype(int) - shiny[1][b][:, :3]).max(axis=1)
    # Without the highlight the point looks the same from both views (up to rounding).
    assert matte_gap.max() <= 3
    assert shiny_gap.max() >= 10
