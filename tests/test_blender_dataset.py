"""The Blender-format dataset reader (course/data/blender.py) and the OpenGL/OpenCV helper."""

from __future__ import annotations

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from course.data.blender import BlenderFormatError, load_blender, load_blender_splits
from course.provided.geometry import look_at, opencv_to_opengl, opengl_to_opencv
from data_synthetic import NERF_SCENE_DIR

ANGLE = 0.6911112070083618


def look_at_origin_gl(centre) -> np.ndarray:
    """OpenGL camera-to-world at ``centre`` looking at the origin, z up."""
    centre = np.asarray(centre, float)
    R_cv = look_at(centre, np.zeros(3))  # world to OpenCV camera
    c2w = np.eye(4)
    c2w[:3, :3] = R_cv.T
    c2w[:3, 3] = centre
    return opencv_to_opengl(c2w)


def rgba_image(seed, size=(8, 8)):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (*size, 4), dtype=np.uint8)
    image[0, 0, 3] = 128
    image[0, 1, 3] = 0
    image[0, 2, 3] = 255
    return image


def write_scene(root, centres=None, splits=("train", "test"), extra=None, n=3, image=rgba_image):
    """A tmp replica of the original lego layout: ./split/r_K paths, a rotation key,
    RGBA 8x8 PNGs, and in the test split the depth and normal images beside them."""
    if centres is None:
        centres = [
            [4.0 * math.cos(a) * 0.8, 4.0 * math.sin(a) * 0.8, 2.4] for a in np.arange(n) * 2.1
        ]
    root.mkdir(parents=True, exist_ok=True)
    for s, split in enumerate(splits):
        (root / split).mkdir(exist_ok=True)
        frames = []
        for k, centre in enumerate(centres):
            iio.imwrite(root / split / f"r_{k}.png", image(100 * s + k))
            if split == "test":
                iio.imwrite(root / split / f"r_{k}_depth_0000.png", np.zeros((8, 8), np.uint8))
                iio.imwrite(root / split / f"r_{k}_normal_0000.png", np.zeros((8, 8, 4), np.uint8))
            frames.append(
                {
                    "file_path": f"./{split}/r_{k}",
                    "rotation": 0.012566370614359171,
                    "transform_matrix": look_at_origin_gl(centre).tolist(),
                }
            )
        data = {"camera_angle_x": ANGLE, "frames": frames} | (extra or {})
        (root / f"transforms_{split}.json").write_text(json.dumps(data, indent=4))
    return root


def edit(root, split, change):
    path = root / f"transforms_{split}.json"
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=4))


# ----------------------------------------------------------------------------- loading


def test_bundled_nerf_scene_loads():
    splits = load_blender_splits(NERF_SCENE_DIR)
    assert {s: len(v) for s, v in splits.items()} == {"train": 100, "val": 10, "test": 20}
    train = splits["train"]
    assert train.images.shape == (100, 100, 100, 3) and train.images.dtype == torch.float32
    assert train.alphas.shape == (100, 100, 100) and train.c2w.shape == (100, 4, 4)
    assert train.c2w.dtype == torch.float32 and train.K.dtype == torch.float32
    assert (train.height, train.width) == (100, 100)
    assert (train.near, train.far) == (2.0, 6.0)
    f = 50 / math.tan(0.5 * ANGLE)
    torch.testing.assert_close(train.K, torch.tensor([[f, 0, 50], [0, f, 50], [0, 0, 1.0]]))
    assert train.distortion == (0.0, 0.0)
    assert train.file_paths[3] == NERF_SCENE_DIR / "train" / "r_3.png"
    assert float(train.images.min()) >= 0 and float(train.images.max()) <= 1
    # The background is white, the objects are not.
    empty = train.alphas == 0
    assert bool(torch.all(train.images[empty] == 1)) and float(empty.float().mean()) > 0.5
    frame = json.loads((NERF_SCENE_DIR / "transforms_train.json").read_text())["frames"][7]
    torch.testing.assert_close(
        train.c2w[7], torch.tensor(frame["transform_matrix"], dtype=torch.float32)
    )


def test_lego_layout_loads(tmp_path):
    root = write_scene(tmp_path / "lego")
    test = load_blender(root, "test")
    assert len(test) == 3 and test.images.shape == (3, 8, 8, 3)
    assert [p.name for p in test.file_paths] == ["r_0.png", "r_1.png", "r_2.png"]
    assert test.split == "test" and test.root == root
    train = load_blender(root)
    assert train.split == "train"
    f = 4 / math.tan(0.5 * ANGLE)
    torch.testing.assert_close(train.K, torch.tensor([[f, 0, 4], [0, f, 4], [0, 0, 1.0]]))
    assert (train.near, train.far) == (2.0, 6.0)


def test_compositing_on_white_and_black(tmp_path):
    root = write_scene(tmp_path / "s")
    raw = rgba_image(0).astype(np.float64) / 255
    white = load_blender(root, white_background=True)
    black = load_blender(root, white_background=False)
    a = 128 / 255
    expected_white = raw[0, 0, :3] * a + (1 - a)
    np.testing.assert_allclose(white.images[0, 0, 0].numpy(), expected_white, atol=1e-6)
    np.testing.assert_allclose(black.images[0, 0, 0].numpy(), raw[0, 0, :3] * a, atol=1e-6)
    assert float(white.alphas[0, 0, 0]) == pytest.approx(a, abs=1e-7)
    # alpha 0: the background itself; alpha 255: the stored colour.
    np.testing.assert_array_equal(white.images[0, 0, 1].numpy(), [1, 1, 1])
    np.testing.assert_array_equal(black.images[0, 0, 1].numpy(), [0, 0, 0])
    np.testing.assert_allclose(white.images[0, 0, 2].numpy(), raw[0, 2, :3], atol=1e-7)


def test_every_pixel_composited(tmp_path):
    root = write_scene(tmp_path / "s")
    data = load_blender(root)
    for k in range(3):
        raw = rgba_image(k).astype(np.float64) / 255
        expected = raw[..., :3] * raw[..., 3:] + 1 - raw[..., 3:]
        np.testing.assert_allclose(data.images[k].numpy(), expected, atol=1e-6)
        np.testing.assert_allclose(data.alphas[k].numpy(), raw[..., 3], atol=1e-7)


def test_rgb_images_have_alpha_one(tmp_path):
    root = write_scene(tmp_path / "s", image=lambda seed: rgba_image(seed)[..., :3])
    data = load_blender(root)
    assert bool(torch.all(data.alphas == 1))
    np.testing.assert_allclose(data.images[1].numpy(), rgba_image(1)[..., :3] / 255, atol=1e-7)


def test_downscale_by_two(tmp_path):
    root = write_scene(tmp_path / "s")
    full = load_blender(root, white_background=True)
    half = load_blender(root, downscale=2, white_background=True)
    assert half.images.shape == (3, 4, 4, 3) and (half.height, half.width) == (4, 4)
    raw = rgba_image(1).astype(np.float64) / 255
    block = raw[2:4, 4:6].reshape(4, 4)  # the pixel (row 1, column 2) of the half image
    alpha = block[:, 3].mean()
    colour = (block[:, :3] * block[:, 3:]).mean(axis=0) + (1 - alpha)
    np.testing.assert_allclose(half.images[1, 1, 2].numpy(), colour, atol=1e-6)
    assert float(half.alphas[1, 1, 2]) == pytest.approx(alpha, abs=1e-6)
    # The average of the composited pixels, i.e. area downsampling of the white image.
    np.testing.assert_allclose(
        half.images.numpy(),
        full.images.numpy().reshape(3, 4, 2, 4, 2, 3).mean(axis=(2, 4)),
        atol=1e-6,
    )
    expected_K = full.K.clone()
    expected_K[:2] /= 2
    torch.testing.assert_close(half.K, expected_K)
    torch.testing.assert_close(half.c2w, full.c2w)


def test_downscale_of_the_bundled_scene_keeps_the_rays():
    """The centre of a half-size pixel is where the centre of its 2x2 block was."""
    full = load_blender(NERF_SCENE_DIR, "test")
    half = load_blender(NERF_SCENE_DIR, "test", downscale=2)
    u_half = torch.tensor([10.5, 20.5, 1.0])
    u_full = torch.tensor([21.0, 41.0, 1.0])  # the corner shared by the four pixels
    torch.testing.assert_close(
        torch.linalg.solve(half.K, u_half), torch.linalg.solve(full.K, u_full)
    )


def test_nerfstudio_intrinsics(tmp_path):
    extra = {"fl_x": 9.5, "fl_y": 9.75, "cx": 4.25, "cy": 3.5, "k1": -0.05, "k2": 0.01}
    root = write_scene(tmp_path / "s", extra=extra | {"w": 8, "h": 8})
    data = load_blender(root)
    torch.testing.assert_close(data.K, torch.tensor([[9.5, 0, 4.25], [0, 9.75, 3.5], [0, 0, 1.0]]))
    assert data.distortion == (-0.05, 0.01)
    assert data.focal == (9.5, 9.75)
    # fl_x alone sets both focals; a missing cx / cy stays at the centre.
    edit(root, "train", lambda d: [d.pop(k) for k in ("fl_y", "cx", "cy", "k2")])
    data = load_blender(root)
    torch.testing.assert_close(data.K, torch.tensor([[9.5, 0, 4], [0, 9.5, 4], [0, 0, 1.0]]))
    assert data.distortion == (-0.05, 0.0)
    half = load_blender(root, downscale=2)
    torch.testing.assert_close(half.K, torch.tensor([[4.75, 0, 2], [0, 4.75, 2], [0, 0, 1.0]]))
    # No camera_angle_x at all is fine when fl_x is given.
    edit(root, "train", lambda d: d.pop("camera_angle_x"))
    assert load_blender(root).K[0, 0] == 9.5


def test_file_paths_with_an_extension(tmp_path):
    root = write_scene(tmp_path / "s")
    iio.imwrite(root / "train" / "frame_1.jpg", rgba_image(5)[..., :3], quality=95)

    def change(data):
        data["frames"][0]["file_path"] = "train/r_0.png"
        data["frames"][1]["file_path"] = "./train/frame_1.jpg"

    edit(root, "train", change)
    data = load_blender(root)
    assert [p.name for p in data.file_paths] == ["r_0.png", "frame_1.jpg", "r_2.png"]
    assert float(data.alphas[1].min()) == 1.0


# ----------------------------------------------------------------------------- near, far


def test_near_far_of_blender_cameras(tmp_path):
    centres = [[4.03 * math.cos(a), 4.03 * math.sin(a), 0.5] for a in (0.1, 1.2, 2.5)]
    centres = [np.array(c) * 4.03 / np.linalg.norm(c) for c in centres]
    root = write_scene(tmp_path / "s", centres=centres)
    for split in ("train", "test"):
        data = load_blender(root, split)
        assert (data.near, data.far) == (2.0, 6.0)


def sphere_depth_range(c2w: np.ndarray, centre: np.ndarray, radius: float) -> tuple:
    """Smallest and largest z-depth (along the camera's -z) of the sphere's points."""
    axis = -c2w[:3, 2]
    along = (centre - c2w[:3, 3]) @ axis
    return along - radius, along + radius


@pytest.mark.parametrize("scale", [1.0, 0.4, 25.0])
def test_near_far_of_the_cameras_bounding_sphere(tmp_path, scale):
    rng = np.random.default_rng(int(scale * 10))
    centres = rng.normal(size=(6, 3))
    centres = scale * 1.5 * centres / np.linalg.norm(centres, axis=1, keepdims=True)
    centres[:, 2] = np.abs(centres[:, 2]) + 0.1 * scale
    centres += [0.3 * scale, -0.2 * scale, 0.0]
    root = write_scene(tmp_path / "s", centres=centres)
    data = load_blender(root)
    assert (data.near, data.far) != (2.0, 6.0)
    # Cameras of every split count (the test split has the same ones here).
    assert (load_blender(root, "test").near, load_blender(root, "test").far) == (
        data.near,
        data.far,
    )
    centre = centres.mean(axis=0)
    R = np.linalg.norm(centres - centre, axis=1).max()
    assert data.near == pytest.approx(0.01 * R) and data.far == pytest.approx(2 * R)
    for c2w in data.c2w.double().numpy():
        lowest, highest = sphere_depth_range(c2w, centre, R)
        assert highest <= data.far * (1 + 1e-6)
        assert lowest <= data.near or lowest <= 0  # the sphere reaches the camera itself


def test_near_far_keys_override(tmp_path):
    root = write_scene(tmp_path / "s", extra={"near": 0.5, "far": 3.0})
    assert (load_blender(root).near, load_blender(root).far) == (0.5, 3.0)
    root = write_scene(tmp_path / "t", extra={"near_far": [1, 9]})
    assert (load_blender(root).near, load_blender(root).far) == (1.0, 9.0)


def test_a_non_blender_focal_uses_the_bounding_sphere(tmp_path):
    root = write_scene(tmp_path / "s", extra={"fl_x": 10.0})
    data = load_blender(root)
    assert data.near < 1 and data.far > 6


# ----------------------------------------------------------------------------- bad input


def error_of(root, split="train", **options) -> str:
    with pytest.raises(BlenderFormatError) as caught:
        load_blender(root, split, **options)
    message = str(caught.value)
    assert "\n" not in message
    return message


def test_missing_transforms_file(tmp_path):
    root = write_scene(tmp_path / "s")
    assert error_of(root, "val") == f"{root}/transforms_val.json does not exist"
    assert issubclass(BlenderFormatError, ValueError)


def test_missing_image(tmp_path):
    root = write_scene(tmp_path / "s")
    (root / "train" / "r_1.png").unlink()
    message = error_of(root)
    assert "transforms_train.json" in message and "frame 1 (./train/r_1)" in message
    assert "r_1.png does not exist" in message


def test_images_of_different_sizes(tmp_path):
    root = write_scene(tmp_path / "s")
    iio.imwrite(root / "train" / "r_2.png", rgba_image(0, size=(6, 8)))
    message = error_of(root)
    assert "frame 2 (./train/r_2)" in message and "8x6" in message and "8x8" in message


@pytest.mark.parametrize(
    "matrix",
    [np.eye(3).tolist(), np.eye(4)[:3].tolist(), [[1, 0, 0, 0]] * 5, "eye", [[1, 2], [3]]],
)
def test_transform_matrix_not_4x4(tmp_path, matrix):
    root = write_scene(tmp_path / "s")
    edit(root, "train", lambda d: d["frames"][1].update(transform_matrix=matrix))
    message = error_of(root)
    assert "transforms_train.json" in message and "frame 1 (./train/r_1)" in message
    assert "4x4" in message


def test_no_focal(tmp_path):
    root = write_scene(tmp_path / "s")
    edit(root, "train", lambda d: d.pop("camera_angle_x"))
    message = error_of(root)
    assert "transforms_train.json" in message and "camera_angle_x" in message and "fl_x" in message


def test_invalid_json(tmp_path):
    root = write_scene(tmp_path / "s")
    path = root / "transforms_train.json"
    path.write_text(
        '{\n    "camera_angle_x": 0.69,\n    "frames": [\n        {"file_path": 1,}\n]}'
    )
    message = error_of(root)
    assert message.startswith(f"{path}: invalid JSON at line 4")


def test_empty_frames(tmp_path):
    root = write_scene(tmp_path / "s")
    edit(root, "train", lambda d: d.update(frames=[]))
    assert "'frames' list is empty" in error_of(root)
    edit(root, "train", lambda d: d.pop("frames"))
    assert "no 'frames' list" in error_of(root)


def test_images_not_rgb(tmp_path):
    root = write_scene(tmp_path / "s")
    iio.imwrite(root / "train" / "r_0.png", np.zeros((8, 8), np.uint8))
    message = error_of(root)
    assert "frame 0 (./train/r_0)" in message and "RGB or RGBA" in message


def test_unreadable_image(tmp_path):
    root = write_scene(tmp_path / "s")
    (root / "train" / "r_1.png").write_bytes(b"not a png")
    message = error_of(root)
    assert "frame 1 (./train/r_1)" in message and "cannot be read" in message


def test_frame_without_file_path(tmp_path):
    root = write_scene(tmp_path / "s")
    edit(root, "train", lambda d: d["frames"][2].pop("file_path"))
    assert "frame 2: no 'file_path'" in error_of(root)


def test_size_keys_must_match(tmp_path):
    root = write_scene(tmp_path / "s", extra={"w": 10, "h": 8})
    assert "'w' is 10 but the images have 8" in error_of(root)


def test_bad_near_far_and_downscale(tmp_path):
    root = write_scene(tmp_path / "s", extra={"near": 3.0, "far": 1.0})
    assert "0 <= near < far" in error_of(root)
    root = write_scene(tmp_path / "t", centres=[[0.5, 1.0, 1.0]] * 3)
    assert "give 'near' and 'far'" in error_of(root)
    with pytest.raises(ValueError, match="downscale"):
        load_blender(root, downscale=0)


def test_nothing_is_written(tmp_path):
    root = write_scene(tmp_path / "s")
    (root / "train" / "r_1.png").unlink()
    before = sorted(p for p in tmp_path.rglob("*"))
    error_of(root)
    load_blender(root, "test")
    assert sorted(p for p in tmp_path.rglob("*")) == before


# ----------------------------------------------------------------------------- OpenGL, OpenCV


def test_opengl_opencv_round_trip():
    rng = np.random.default_rng(0)
    c2w = look_at_origin_gl(rng.normal(size=3) * 3)
    cv = opengl_to_opencv(c2w)
    np.testing.assert_allclose(opencv_to_opengl(cv), c2w, atol=0)
    np.testing.assert_allclose(cv, c2w @ np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-15)
    # The OpenCV camera's +z is the OpenGL camera's -z (both look at the origin), +y is -y.
    np.testing.assert_allclose(cv[:3, 2], -c2w[:3, 2])
    np.testing.assert_allclose(cv[:3, 1], -c2w[:3, 1])
    np.testing.assert_allclose(cv[:3, 0], c2w[:3, 0])
    np.testing.assert_allclose(cv[:3, 2] @ -cv[:3, 3], np.linalg.norm(cv[:3, 3]), rtol=1e-12)
    # The OpenCV pose (C, R) projects the origin to the principal point.
    R, C = cv[:3, :3].T, cv[:3, 3]
    K = np.array([[100.0, 0, 50], [0, 100, 40], [0, 0, 1]])
    x = K @ R @ (np.zeros(3) - C)
    np.testing.assert_allclose(x[:2] / x[2], [50, 40], atol=1e-9)


def test_opengl_opencv_torch_and_batches():
    batch = torch.from_numpy(np.stack([look_at_origin_gl([3, 1, 2]), np.eye(4)])).float()
    original = batch.clone()
    cv = opengl_to_opencv(batch)
    assert isinstance(cv, torch.Tensor) and cv.dtype == torch.float32 and cv.shape == (2, 4, 4)
    torch.testing.assert_close(batch, original)  # the input is not modified
    torch.testing.assert_close(opencv_to_opengl(cv), batch)
    torch.testing.assert_close(cv[1], torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0])))
    three_by_four = opengl_to_opencv(np.eye(4)[:3])
    np.testing.assert_array_equal(three_by_four, np.diag([1.0, -1.0, -1.0, 1.0])[:3])
    with pytest.raises(ValueError, match="c2w"):
        opengl_to_opencv(np.eye(3))
