"""``course sfm`` writes the SfM cameras as a NeRF dataset (``course.data.nerf_export``).

The command runs once on the bundled building (5 views, with images and a ground truth);
the tests read what it wrote back with the NeRF loader and check it against the COLMAP
model of the same run, the ground truth and the dataset folder (unchanged). The rules
(split, near and far) and the cases where nothing is written are checked on their own.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from course.data.blender import load_blender
from course.data.colmap_io import read_colmap_text
from course.data.nerf_export import near_far, split_images, write_transforms
from course.data.sfm_dataset import load_sfm_dataset
from course.data.sfm_truth import load_sfm_ground_truth
from course.provided.geometry import depth, opengl_to_opencv, project
from course.provided.reconstruction import Reconstruction
from data_synthetic import BUNDLED_DIR

from .test_cli import course


def folder_hashes(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder``, by relative path."""
    return {
        path.relative_to(folder).as_posix(): hashlib.sha256(path.read_bytes()).hexdigest()
        for path in sorted(folder.rglob("*"))
        if path.is_file()
    }


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    """The reference ``course sfm`` on the bundled building, and its data's hashes."""
    before = folder_hashes(BUNDLED_DIR)
    out = tmp_path_factory.mktemp("export") / "out"
    done = course("sfm", str(BUNDLED_DIR), "--out", str(out), "--solutions")
    assert done.returncode == 0, done.stderr[-3000:]
    return {"done": done, "out": out, "before": before, "after": folder_hashes(BUNDLED_DIR)}


def transforms(out: Path, split: str) -> dict:
    return json.loads((out / f"transforms_{split}.json").read_text())


def test_the_nerf_loader_reads_both_splits_with_the_datasets_images(building):
    out = building["out"]
    K = np.loadtxt(BUNDLED_DIR / "calibration.txt")
    ids = {}
    for split in ("train", "test"):
        data = load_blender(out, split)
        assert (data.height, data.width) == (600, 800) and data.images.shape[1:] == (600, 800, 3)
        assert len(data) == len(transforms(out, split)["frames"])
        ids[split] = [int(p.stem) for p in data.file_paths]
        for path, frame in zip(data.file_paths, transforms(out, split)["frames"], strict=True):
            assert path.resolve() == (BUNDLED_DIR / f"{frame['image_id']}.png").resolve()
            assert not Path(frame["file_path"]).is_absolute()  # relative to OUT
            assert frame["file_path"].endswith(f"{frame['image_id']}.png")
        # NeRF's pixel centres are at i + 0.5, the course's K's at i.
        expected = K.copy()
        expected[:2, 2] += 0.5
        np.testing.assert_allclose(data.K.numpy(), expected, rtol=1e-6)
        assert data.distortion == (0.0, 0.0)
    # 5 registered images, fewer than 8: the middle one is the test view.
    assert ids == {"train": [1, 2, 4, 5], "test": [3]}
    report = json.loads((out / "report.json").read_text())
    nerf = report["nerf"]
    assert nerf["written"] is True and nerf["reason"] is None
    assert (nerf["train"], nerf["test"]) == (ids["train"], ids["test"])
    assert nerf["left_out"] == {"unregistered": [], "no_image": []}
    assert report["files"]["nerf"] == [
        "transforms_train.json",
        "transforms_test.json",
        "ground_truth.json",
    ]
    assert "NeRF dataset: 4 train and 1 test views" in building["done"].stdout


def nerf_pixels(c2w_gl: np.ndarray, fx, fy, cx, cy, X: np.ndarray) -> np.ndarray:
    """The pixels (N, 2) of world points in the OpenGL camera ``c2w_gl`` (looking down -z,
    +y up) in NeRF's pixel frame: the ray through (u, v) has the camera-frame direction
    ``((u - cx) / fx, -(v - cy) / fy, -1)``."""
    camera = (np.linalg.inv(c2w_gl) @ np.hstack([X, np.ones((len(X), 1))]).T).T[:, :3]
    x, y, z = camera.T
    assert np.all(z < 0), "points behind the camera"
    return np.stack([cx + fx * x / -z, cy - fy * y / -z], axis=1)


def test_the_poses_project_the_points_where_the_sfm_cameras_do(building):
    out = building["out"]
    model = read_colmap_text(out / "sparse")
    K = model.K()
    index = {pid: k for k, pid in enumerate(model.point_ids)}
    for split in ("train", "test"):
        data = transforms(out, split)
        for frame in data["frames"]:
            image = model.images[frame["image_id"]]
            c2w = np.array(frame["transform_matrix"])
            # The convention, directly: R^T and C in the OpenCV camera-to-world.
            c2w_cv = opengl_to_opencv(c2w)
            np.testing.assert_allclose(c2w_cv[:3, :3], image.R.T, atol=1e-12)
            np.testing.assert_allclose(c2w_cv[:3, 3], image.C, atol=1e-12)
            np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
            # And through a projection of the sparse points the image observes.
            X = model.X[[index[p] for p in image.point3D_ids[image.point3D_ids >= 0]]]
            ours = nerf_pixels(c2w, data["fl_x"], data["fl_y"], data["cx"], data["cy"], X)
            np.testing.assert_allclose(ours, project(K, image.C, image.R, X) + 0.5, atol=1e-6)


def test_near_and_far_bracket_the_observed_depths(building):
    out = building["out"]
    model = read_colmap_text(out / "sparse")
    index = {pid: k for k, pid in enumerate(model.point_ids)}
    depths = np.concatenate(
        [
            depth(image.C, image.R, model.X[[index[p] for p in image.point3D_ids]])
            for image in model.images.values()
        ]
    )
    train, test = transforms(out, "train"), transforms(out, "test")
    near, far = train["near"], train["far"]
    assert (test["near"], test["far"]) == (near, far)
    data = load_blender(out, "test")
    assert (data.near, data.far) == (near, far)
    inside = np.mean((depths > near) & (depths < far))
    assert inside >= 0.98, (near, far, inside)
    # A margin, not a blind range: far is within 2x of the farthest observed depth.
    assert 0 < near < np.min(depths) * 1.2 and np.max(depths) < far < 2 * np.max(depths)


def test_ground_truth_json_holds_the_true_camera_and_poses_of_the_same_frames(building):
    out = building["out"]
    truth = load_sfm_ground_truth(BUNDLED_DIR)
    exported = json.loads((out / "ground_truth.json").read_text())
    K = truth["K"]
    assert exported["fl_x"] == K[0, 0] and exported["fl_y"] == K[1, 1]
    np.testing.assert_allclose([exported["cx"], exported["cy"]], K[:2, 2] + 0.5, rtol=1e-15)
    assert (exported["k1"], exported["k2"]) == (0.0, 0.0)
    assert (exported["w"], exported["h"]) == (800, 600)
    frames = {split: transforms(out, split)["frames"] for split in ("train", "test")}
    expected = {f["image_id"]: (s, f["file_path"]) for s, fs in frames.items() for f in fs}
    assert sorted(f["image_id"] for f in exported["frames"]) == sorted(expected)
    row = {int(i): k for k, i in enumerate(truth["image_id"])}
    for frame in exported["frames"]:
        i = frame["image_id"]
        assert (frame["split"], frame["file_path"]) == expected[i]
        c2w_cv = opengl_to_opencv(np.array(frame["transform_matrix"]))
        np.testing.assert_allclose(c2w_cv[:3, :3], truth["R"][row[i]].T, atol=1e-12)
        np.testing.assert_allclose(c2w_cv[:3, 3], truth["C"][row[i]], atol=1e-12)


def test_no_file_of_the_dataset_changed(building):
    assert building["before"] == building["after"]
    assert "ground_truth.json" in building["after"] and "3.png" in building["after"]


def test_a_dataset_without_images_writes_no_transforms_and_says_why(tmp_path):
    data = tmp_path / "matching_only"
    shutil.copytree(BUNDLED_DIR, data, ignore=shutil.ignore_patterns("*.png"))
    out = tmp_path / "out"
    done = course("sfm", str(data), "--out", str(out), "--solutions")
    assert done.returncode == 0, done.stderr[-3000:]
    assert not list(out.glob("transforms_*.json")) and not (out / "ground_truth.json").exists()
    nerf = json.loads((out / "report.json").read_text())["nerf"]
    assert nerf["written"] is False and "no images" in nerf["reason"]
    assert nerf["left_out"]["no_image"] == [1, 2, 3, 4, 5] and nerf["files"] == []
    assert "no transforms_*.json written: the dataset has no images" in done.stdout


# ----------------------------------------------------------------------------- the rules


def test_the_split_is_llffs_every_8th_image_or_the_middle_one():
    assert split_images([5, 1, 3, 2, 4]) == ([1, 2, 4, 5], [3])
    assert split_images([7, 9]) == ([7], [9])
    assert split_images(range(1, 9)) == (list(range(2, 9)), [1])
    train, test = split_images(range(1, 18))
    assert test == [1, 9, 17] and len(train) == 14 and not set(train) & set(test)
    with pytest.raises(ValueError, match="at least 2"):
        split_images([4])


def reconstruction_from_model(model, keep) -> Reconstruction:
    """A Reconstruction of the COLMAP model read back, with only the images ``keep``."""
    index = {pid: k for k, pid in enumerate(model.point_ids)}
    ids = sorted(keep)
    obs = [
        (i, index[p], uv)
        for i in ids
        for p, uv in zip(model.images[i].point3D_ids, model.images[i].xys, strict=True)
    ]
    return Reconstruction(
        K=model.K(),
        image_ids=ids,
        C=[model.images[i].C for i in ids],
        R=[model.images[i].R for i in ids],
        X=model.X,
        colors=model.colors,
        point_row=np.arange(len(model.X)),
        obs_point=[o[1] for o in obs],
        obs_image=[o[0] for o in obs],
        obs_uv=[o[2] for o in obs],
    )


def test_unregistered_images_are_left_out_and_listed(building, tmp_path):
    model = read_colmap_text(building["out"] / "sparse")
    rec = reconstruction_from_model(model, [1, 2, 3, 5])
    info = write_transforms(rec, load_sfm_dataset(BUNDLED_DIR), tmp_path)
    assert info["written"] and info["left_out"] == {"unregistered": [4], "no_image": []}
    assert (info["train"], info["test"]) == ([1, 2, 5], [3])
    assert info["files"] == ["transforms_train.json", "transforms_test.json"]  # no truth given
    ids = [f["image_id"] for s in ("train", "test") for f in transforms(tmp_path, s)["frames"]]
    assert sorted(ids) == [1, 2, 3, 5]
    assert (info["near"], info["far"]) == near_far(rec, [1, 2, 3, 5])
    assert len(load_blender(tmp_path, "train")) == 3


def test_nothing_is_written_into_the_dataset_folder_or_for_mixed_image_sizes(building, tmp_path):
    model = read_colmap_text(building["out"] / "sparse")
    rec = reconstruction_from_model(model, [1, 2, 3, 4, 5])
    data = tmp_path / "data"
    shutil.copytree(BUNDLED_DIR, data)
    before = folder_hashes(data)
    info = write_transforms(rec, load_sfm_dataset(data), data, data / "ground_truth.json")
    assert not info["written"] and "dataset's folder" in info["reason"]
    assert folder_hashes(data) == before
    from PIL import Image

    with Image.open(data / "2.png") as image:
        image.resize((400, 300)).save(data / "2.png")
    info = write_transforms(rec, load_sfm_dataset(data), tmp_path / "out_mixed")
    assert not info["written"] and "not all of one size" in info["reason"]
