"""The ground truth of a course SfM dataset: ``ground_truth.json`` beside its files.

The synthetic building (``data_synthetic.building``) writes it; ``course sfm``, the
figures and the benchmarks read it here to score a reconstruction. Its layout is in
``docs/formats.md`` ("SfM ground truth").

- :func:`load_sfm_ground_truth` reads it into NumPy arrays, in the order of
  :class:`~course.data.sfm_dataset.SfMDataset`;
- :func:`pair_outliers` says which matches of an image pair are wrong.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from course.data.sfm_dataset import DatasetFormatError


def load_sfm_ground_truth(folder) -> dict:
    """Read ``ground_truth.json`` of a building dataset into numpy arrays.

    Returns a dict with ``seed``, ``noise_px``, ``outlier_fraction``, ``outlier_min_px``,
    ``dropout``, ``image_size`` (W, H), ``K`` (3, 3), ``distortion`` (k1, k2) ((0, 0)
    when the file has none), ``image_id`` (V,), ``C`` (V, 3),
    ``R`` (V, 3, 3), ``X`` (P, 3), ``color`` (P, 3) uint8, and, in the order of
    ``SfMDataset`` (files in order, rows in file order, each row's own observation then
    its triples): ``row_image`` (R,) and ``row_point`` (R,) the point of each row,
    ``row_count`` (R,) the observations of each row (its ``n``), and ``obs_outlier``
    (O,) bool (always False for a row's own observation).

    Raises:
        FileNotFoundError: there is no ``ground_truth.json``.
        DatasetFormatError: (a ``ValueError``) the file is not JSON (its line named), or
            not laid out as ``docs/formats.md`` says (a missing key, an array of the
            wrong shape, repeated image ids, a point id out of range); the message names
            the file and what is wrong.
    """
    path = Path(folder) / "ground_truth.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    try:
        truth = json.loads(path.read_bytes().decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise DatasetFormatError(f"{path}: not a text file") from None
    except json.JSONDecodeError as error:
        raise DatasetFormatError(
            f"{path}, line {error.lineno}: not valid JSON ({error.msg})"
        ) from None

    def bad(what: str) -> DatasetFormatError:
        return DatasetFormatError(f"{path}: {what}")

    def array(value, what: str, dtype, shape: tuple) -> np.ndarray:
        try:
            result = np.asarray(value, dtype=dtype)
        except (TypeError, ValueError, OverflowError):
            raise bad(f"{what} is not an array of numbers") from None
        if result.ndim != len(shape) or any(
            n is not None and n != m for n, m in zip(shape, result.shape, strict=True)
        ):
            expected = " x ".join("N" if n is None else str(n) for n in shape)
            raise bad(f"{what} must be {expected}, got shape {result.shape}")
        if dtype is np.float64 and not np.all(np.isfinite(result)):
            raise bad(f"{what} holds a value that is not finite")
        return result

    if not isinstance(truth, dict):
        raise bad("expected a JSON object at the top")
    required = ("seed", "noise_px", "outlier_fraction", "outlier_min_px", "dropout",
                "image_size", "K", "cameras", "points", "matching")  # fmt: skip
    missing = [key for key in required if key not in truth]
    if missing:
        raise bad(f"missing key {missing[0]!r} (is it a building dataset's ground truth?)")
    cameras, points, matching = truth["cameras"], truth["points"], truth["matching"]
    if not isinstance(cameras, list) or not all(isinstance(c, dict) for c in cameras):
        raise bad("'cameras' must be a list of {image_id, C, R}")
    if not isinstance(points, dict) or not {"X", "color"} <= set(points):
        raise bad("'points' must be {X, color}")
    if not isinstance(matching, list) or not all(isinstance(f, dict) for f in matching):
        raise bad("'matching' must be a list of {file, image_id, point_id, outlier}")
    for what, entries, keys in (
        ("cameras", cameras, ("image_id", "C", "R")),
        ("matching", matching, ("image_id", "point_id", "outlier")),
    ):
        for k, entry in enumerate(entries):
            absent = [key for key in keys if key not in entry]
            if absent:
                raise bad(f"{what}[{k}] has no {absent[0]!r}")

    image_size = array(truth["image_size"], "image_size", np.int64, (2,))
    K = array(truth["K"], "K", np.float64, (3, 3))
    image_id = array([c["image_id"] for c in cameras], "cameras' image_id", np.int64, (None,))
    if len(set(image_id.tolist())) != len(image_id):
        raise bad(f"an image id appears twice in 'cameras' ({image_id.tolist()})")
    if np.any(image_id < 1):
        raise bad(f"cameras' image ids must be 1-based, got {image_id.min()}")
    C = array([c["C"] for c in cameras], "cameras' C", np.float64, (len(cameras), 3))
    R = array([c["R"] for c in cameras], "cameras' R", np.float64, (len(cameras), 3, 3))
    X = array(points["X"], "points' X", np.float64, (None, 3))
    color = array(points["color"], "points' color", np.int64, (len(X), 3))
    if np.any((color < 0) | (color > 255)):
        raise bad("points' color holds a value outside 0..255")

    files = sorted(matching, key=lambda f: f["image_id"])
    file_ids = array([f["image_id"] for f in files], "matching's image_id", np.int64, (None,))
    if len(set(file_ids.tolist())) != len(file_ids):
        raise bad(f"an image id appears twice in 'matching' ({file_ids.tolist()})")
    if np.any(file_ids < 1):
        raise bad(f"matching's image ids must be 1-based, got {file_ids.min()}")
    row_images, row_points, row_counts, flags = [], [], [], []
    for f in files:
        name = f.get("file", f"matching{f['image_id']}.txt")
        point_id = array(f["point_id"], f"{name}'s point_id", np.int64, (None,))
        outlier = f["outlier"]
        if not isinstance(outlier, list) or len(outlier) != len(point_id):
            raise bad(f"{name}'s outlier must have one list per row ({len(point_id)})")
        for row in outlier:
            if not isinstance(row, list) or not all(v in (0, 1) for v in row):
                raise bad(f"{name}'s outlier must hold lists of 0 or 1, one per triple")
            flags.append(0)
            flags.extend(row)
        row_images.append(np.full(len(point_id), f["image_id"], dtype=np.int64))
        row_points.append(point_id)
        row_counts.append(np.array([1 + len(row) for row in outlier], dtype=np.int64))
    row_point = np.concatenate(row_points) if row_points else np.zeros(0, np.int64)
    if len(row_point) and (row_point.min() < 0 or row_point.max() >= len(X)):
        raise bad(f"a point id is outside 0..{len(X) - 1}, the points' indices")
    try:
        distortion = (float(truth.get("k1", 0.0)), float(truth.get("k2", 0.0)))
    except (TypeError, ValueError):
        raise bad("k1 and k2 must be numbers") from None
    return {
        "seed": truth["seed"],
        "noise_px": truth["noise_px"],
        "outlier_fraction": truth["outlier_fraction"],
        "outlier_min_px": truth["outlier_min_px"],
        "dropout": truth["dropout"],
        "image_size": tuple(int(v) for v in image_size),
        "K": K,
        "distortion": distortion,
        "image_id": image_id,
        "C": C,
        "R": R,
        "X": X,
        "color": color.astype(np.uint8),
        "row_image": np.concatenate(row_images) if row_images else np.zeros(0, np.int64),
        "row_point": row_point,
        "row_count": np.concatenate(row_counts) if row_counts else np.zeros(0, np.int64),
        "obs_outlier": np.array(flags, dtype=bool),
    }


def pair_outliers(dataset, truth: dict, i: int, j: int) -> np.ndarray:
    """Which matches of ``dataset.pair(i, j)`` are wrong, from the ground truth.

    A match between images i and j is an outlier when either of its two observations was
    replaced by a random pixel. Returns a bool mask aligned with ``dataset.pair(i, j)``.
    """
    _, _, rows = dataset.pair(i, j)
    bad = np.zeros((2, dataset.n_rows), dtype=bool)
    for k, image in enumerate((i, j)):
        seen = dataset.obs_image == image
        bad[k, dataset.obs_row[seen]] = truth["obs_outlier"][seen]
    return bad[0, rows] | bad[1, rows]
