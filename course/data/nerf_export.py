"""The SfM cameras as a NeRF dataset: ``transforms_{train,test}.json`` (``course sfm``).

:func:`write_transforms` turns a :class:`~course.provided.reconstruction.Reconstruction`
into the course's *self-calibration dataset* layout (a Blender-format folder, see
``course/data/blender.py``), so that ``course nerf train --data OUT`` (and the
self-calibrating trainer) run on an SfM result directly. It writes into ``out``:

``transforms_train.json``, ``transforms_test.json``
    Top-level camera keys (nerfstudio's): ``fl_x, fl_y, cx, cy`` from the reconstruction's
    ``K``, ``k1 = k2 = 0`` (the SfM camera is a pinhole), ``w, h`` (read from the images),
    ``camera_angle_x`` (``2 atan(w / (2 fl_x))``, for readers that know only that key),
    ``near`` and ``far``; and ``frames[]`` with ``file_path``, ``transform_matrix`` and
    ``image_id`` (the course's 1-based image number).
``ground_truth.json`` (only when the dataset's ground truth is given)
    The same camera keys for the *true* camera (``k1, k2`` from the ground truth's keys
    of that name, else 0) and ``frames[]`` with ``file_path``, ``split`` (``"train"`` or
    ``"test"``), ``transform_matrix`` (the true pose) and ``image_id``, for the same
    frames, so that a self-calibrating trainer can score itself. These poses are in the
    ground truth's world; the transforms files are in the reconstruction's (SfM fixes
    the world only up to a similarity, so align before comparing poses).

Conventions. ``transform_matrix`` is the OpenGL/Blender camera-to-world matrix (camera
looking down -z, +y up): the OpenCV camera-to-world ``[[R^T, C], [0, 1]]`` of the SfM
pose ``(C, R)`` converted by :func:`course.provided.geometry.opencv_to_opengl`. The NeRF
pixel frame puts the centre of pixel (column i, row j) at ``(i + 0.5, j + 0.5)``, the
course's ``K`` (OpenCV's) at ``(i, j)``, so ``cx = K[0, 2] + 0.5`` and
``cy = K[1, 2] + 0.5``; the focal lengths are unchanged. ``file_path`` is the image's path
relative to ``out`` when one exists (else absolute), with its extension. The scale of the
poses is the reconstruction's (arbitrary, as SfM's): nothing is rescaled, and ``near`` and
``far`` are in the same units.

Frames. Only registered images with an image file become frames, in the order of their
image numbers; unregistered images and registered ones without a file are left out (the
returned info lists both). With no image file at all (a dataset of matching files alone)
nothing is written, since a NeRF trains on images; likewise with fewer than two frames or
images of different sizes, or when ``out`` is the dataset's own folder (whose files are
never changed). The info's ``reason`` says why. An ``OSError`` while writing a file is
raised again with the file's path in its message.

Split (:func:`split_images`): with 8 or more frames, LLFF's convention: frames 0, 8, 16,
... (in image order) are the test views, the rest train. With fewer than 8, one test view,
the middle frame (index ``n // 2``), so that it lies between training views rather than at
the end of the path.

Near and far (:func:`near_far`): the z-depth ``r3 . (X - C)`` of every observation (a
point in a camera that observes it) over all exported cameras; ``near = 0.8 * p1`` and
``far = 1.25 * p99`` with ``p1``, ``p99`` the 1st and 99th percentiles of those depths, so
that a few stray points (a far outlier, a point just in front of a camera) do not set
the range, and a 25% margin on either side covers the surfaces between the sparse points.
``near`` is at least ``far / 1000``.

Public API
----------
``write_transforms(reconstruction, dataset, out, ground_truth=None, *, truth=None,
final_out=None) -> dict``
``split_images(image_ids) -> (train_ids, test_ids)``
``near_far(reconstruction, image_ids) -> (near, far)``
``camera_to_world_opengl(C, R) -> (4, 4)``
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from course.data.files import write_file
from course.provided.geometry import depth, opencv_to_opengl
from course.provided.reconstruction import Reconstruction

__all__ = ["camera_to_world_opengl", "near_far", "split_images", "write_transforms"]

TEST_EVERY = 8  # LLFF's hold-out: every 8th image
NEAR_FAR_PERCENTILES = (1.0, 99.0)
NEAR_FACTOR, FAR_FACTOR = 0.8, 1.25
PIXEL_SHIFT = 0.5  # the NeRF pixel frame minus the course's (OpenCV's)
TRANSFORMS = ("transforms_train.json", "transforms_test.json")
GROUND_TRUTH = "ground_truth.json"


def split_images(image_ids) -> tuple[list[int], list[int]]:
    """``(train, test)`` image ids of the frames ``image_ids`` (see the module's docstring).

    The ids are sorted first; with ``n >= 8`` the test ids are those at positions 0, 8,
    16, ...; with ``2 <= n < 8`` the one at position ``n // 2``. Needs two ids or more.
    """
    ids = sorted(int(i) for i in image_ids)
    if len(ids) < 2:
        raise ValueError(f"need at least 2 images to split into train and test, got {ids}")
    test_positions = (
        set(range(0, len(ids), TEST_EVERY)) if len(ids) >= TEST_EVERY else {len(ids) // 2}
    )
    train = [i for k, i in enumerate(ids) if k not in test_positions]
    test = [i for k, i in enumerate(ids) if k in test_positions]
    return train, test


def near_far(reconstruction: Reconstruction, image_ids) -> tuple[float, float]:
    """NeRF's sampling range from the z-depths of the observations in ``image_ids``.

    ``near = 0.8 * p1``, ``far = 1.25 * p99`` of the depths of every observation in
    those cameras, ``near >= far / 1000``. Raises ``ValueError`` when the cameras observe
    no point in front of them.
    """
    depths = []
    for image_id in image_ids:
        C, R = reconstruction.pose(int(image_id))
        seen = reconstruction.obs_point[reconstruction.obs_image == int(image_id)]
        depths.append(depth(C, R, reconstruction.X[seen]))
    depths = np.concatenate(depths) if depths else np.zeros(0)
    depths = depths[np.isfinite(depths)]
    if len(depths) == 0:
        raise ValueError(f"images {list(image_ids)} observe no reconstructed point")
    low, high = np.percentile(depths, NEAR_FAR_PERCENTILES)
    far = FAR_FACTOR * float(high)
    if not far > 0:
        raise ValueError(f"the points observed by images {list(image_ids)} are behind them")
    return max(NEAR_FACTOR * float(low), far / 1000.0), far


def camera_to_world_opengl(C, R) -> np.ndarray:
    """The OpenGL camera-to-world (4, 4) of the SfM pose ``(C, R)`` (world to camera)."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.asarray(R, dtype=np.float64).T
    c2w[:3, 3] = np.asarray(C, dtype=np.float64)
    return opencv_to_opengl(c2w)


def _camera_keys(K, width: int, height: int, k1: float = 0.0, k2: float = 0.0) -> dict:
    """The top-level camera keys of a transforms file for the course's ``K``."""
    K = np.asarray(K, dtype=np.float64)
    if abs(K[0, 1]) > 1e-12 * abs(K[0, 0]):
        raise ValueError(f"K has skew {K[0, 1]}, which a transforms file cannot hold")
    fx, fy = float(K[0, 0]), float(K[1, 1])
    return {
        "camera_angle_x": 2.0 * math.atan(0.5 * width / fx),
        "fl_x": fx,
        "fl_y": fy,
        "cx": float(K[0, 2]) + PIXEL_SHIFT,
        "cy": float(K[1, 2]) + PIXEL_SHIFT,
        "k1": float(k1),
        "k2": float(k2),
        "w": int(width),
        "h": int(height),
    }


def _file_path(image: Path, out: Path) -> str:
    """``image`` relative to ``out`` when that path leads to it, else absolute."""
    image = image.resolve()
    try:
        relative = os.path.relpath(image, out.resolve())
    except ValueError:  # another drive
        return image.as_posix()
    if (out / relative).resolve() == image:
        return Path(relative).as_posix()
    return image.as_posix()


def _image_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` of an image, from its header."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            return tuple(int(v) for v in image.size)
    except (OSError, UnidentifiedImageError) as error:
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"{path}: cannot be read as an image: {reason}") from None


def _matrix(c2w: np.ndarray) -> list:
    return [[float(v) for v in row] for row in c2w]


def write_transforms(
    reconstruction: Reconstruction,
    dataset,
    out,
    ground_truth=None,
    *,
    truth: dict | None = None,
    final_out=None,
) -> dict:
    """Write ``out/transforms_{train,test}.json`` (and ``out/ground_truth.json``).

    Args:
        reconstruction: the SfM result (its cameras, ``K`` and points are exported).
        dataset: the :class:`~course.data.sfm_dataset.SfMDataset` it was built from;
            ``dataset.image_files`` locates the images.
        out: the output folder (it exists); nothing outside it is written.
        ground_truth: the path of the dataset's ``ground_truth.json`` (the course's
            building format, ``course.data.sfm_truth.load_sfm_ground_truth``), or None.
        truth: that file as ``load_sfm_ground_truth`` returned it, when the caller has read
            it already (it is then not read again).
        final_out: the folder the files will be read from, when ``out`` is a staging
            folder that is moved there afterwards (``course sfm`` writes into one):
            ``file_path`` is relative to it, and it is the folder compared with the
            dataset's. Default ``out``.

    Returns:
        What was done, JSON-ready: ``written`` (bool), ``reason`` (why nothing was
        written, else None), ``files``, ``train`` and ``test`` (image ids), ``left_out``
        (``unregistered`` and ``no_image`` ids), ``near``, ``far``, ``image_size``
        ``[W, H]`` and the rules used (``split_rule``, ``near_far_rule``).
    """
    out = Path(out)
    final_out = out if final_out is None else Path(final_out)
    registered = sorted(int(i) for i in reconstruction.image_ids)
    files = dict(enumerate(dataset.image_files, start=1))
    with_image = [i for i in registered if files.get(i) is not None]
    info = {
        "written": False,
        "reason": None,
        "files": [],
        "train": [],
        "test": [],
        "left_out": {
            "unregistered": [i for i in range(1, dataset.n_images + 1) if i not in registered],
            "no_image": [i for i in registered if files.get(i) is None],
        },
        "near": None,
        "far": None,
        "image_size": None,
        "split_rule": "every 8th image (0, 8, 16, ... in image order) is a test view; "
        "with fewer than 8 images, the middle one (index n // 2)",
        "near_far_rule": "near = 0.8 * 1st percentile, far = 1.25 * 99th percentile of "
        "the z-depths of every observation",
    }
    folders = {Path(files[i]).resolve().parent for i in with_image}
    if ground_truth is not None:
        folders.add(Path(ground_truth).resolve().parent)
    if final_out.resolve() in folders:
        info["reason"] = (
            f"{final_out} is the dataset's folder, whose files are never changed: give "
            "another --out"
        )
        return info
    if not with_image:
        info["reason"] = (
            "the dataset has no images of the registered cameras, and a NeRF trains on images"
        )
        return info
    if len(with_image) < 2:
        info["reason"] = (
            f"only image {with_image[0]} is registered and has a file: a NeRF needs at "
            "least 2 (one to train on, one to test)"
        )
        return info
    sizes = {i: _image_size(Path(files[i])) for i in with_image}
    if len(set(sizes.values())) > 1:
        shown = ", ".join(f"{i}: {w}x{h}" for i, (w, h) in sizes.items())
        info["reason"] = f"the images are not all of one size ({shown}; WxH)"
        return info
    width, height = sizes[with_image[0]]

    train, test = split_images(with_image)
    near, far = near_far(reconstruction, with_image)
    split_of = {**dict.fromkeys(train, "train"), **dict.fromkeys(test, "test")}
    paths = {i: _file_path(Path(files[i]), final_out) for i in with_image}
    camera = _camera_keys(reconstruction.K, width, height)
    for name, ids in zip(TRANSFORMS, (train, test), strict=True):
        frames = [
            {
                "file_path": paths[i],
                "transform_matrix": _matrix(camera_to_world_opengl(*reconstruction.pose(i))),
                "image_id": i,
            }
            for i in ids
        ]
        content = {**camera, "near": near, "far": far, "frames": frames}
        write_file(out / name, json.dumps(content, indent=2) + "\n")
    info.update(
        written=True,
        files=list(TRANSFORMS),
        train=train,
        test=test,
        near=near,
        far=far,
        image_size=[width, height],
    )

    if ground_truth is not None:
        if truth is None:
            from course.data.sfm_truth import load_sfm_ground_truth

            truth = load_sfm_ground_truth(Path(ground_truth).parent)
        _write_ground_truth(truth, out, with_image, split_of, paths)
        info["files"].append(GROUND_TRUTH)
    return info


def _write_ground_truth(truth: dict, out: Path, image_ids, split_of, paths) -> None:
    """``out/ground_truth.json``: the true camera and poses of the frames ``image_ids``."""
    width, height = (int(v) for v in truth["image_size"])
    camera = _camera_keys(truth["K"], width, height, *truth["distortion"])
    pose = {
        int(i): (C, R) for i, C, R in zip(truth["image_id"], truth["C"], truth["R"], strict=True)
    }
    frames = [
        {
            "file_path": paths[i],
            "split": split_of[i],
            "transform_matrix": _matrix(camera_to_world_opengl(*pose[i])),
            "image_id": i,
        }
        for i in image_ids
        if i in pose
    ]
    content = {
        **camera,
        "world": "the ground truth's (the transforms files are in the reconstruction's, "
        "a similarity transform away)",
        "frames": frames,
    }
    write_file(out / GROUND_TRUTH, json.dumps(content, indent=2) + "\n")
