"""``course sfm DATA_DIR --out OUT``: reconstruct a course-format dataset.

:func:`reconstruct_dataset` runs the incremental SfM pipeline (``course/sfm/pipeline.py``,
or the reference with ``--solutions``) on ``DATA_DIR``, a folder with ``calibration.txt``
and ``matching1.txt ...`` (or, with ``from_images``, the images ``1.png``/``1.jpg ...``,
matched first into ``OUT/matching/``), and writes

- ``OUT/sparse/{cameras,images,points3D}.txt``: COLMAP's text model;
- ``OUT/points.ply``: the point cloud, coloured where the images are present;
- ``OUT/transforms_train.json``, ``OUT/transforms_test.json``: the registered cameras
  as a NeRF dataset in the self-calibration layout (OpenGL camera-to-world poses,
  ``fl_x, fl_y, cx, cy`` in the NeRF pixel frame, ``k1 = k2 = 0``, ``w, h``, ``near``,
  ``far``, ``file_path`` pointing at the dataset's images), so that
  ``course nerf train --data OUT`` runs on the result; every 8th registered image (0, 8,
  16, ... in image order) is a test view, or the middle one with fewer than 8; and, when
  ``DATA_DIR`` has ``ground_truth.json``, ``OUT/ground_truth.json`` with the true camera
  and poses of the same frames. Without images (matching files alone) they are not
  written, and the report and the summary say why. ``course.provided.nerf_export``
  documents the rules (near and far included);
- ``OUT/report.json``: the reprojection error after every stage, the final one, the
  seconds of every step, when ``DATA_DIR`` has ``ground_truth.json`` the accuracy, and
  under ``nerf`` what went into the transforms files (the split, near and far, the
  images left out: unregistered or without a file).

It never changes a file of ``DATA_DIR``. When it fails, what it created goes: ``OUT``
itself (and the parents it made) when it did not exist before, else the entries of
``OUT`` that were not there before. :func:`run` is the command: the same, then a summary.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

from data_synthetic.building import load_ground_truth

from .. import impl
from .alignment import reconstruction_accuracy
from .colmap_io import write_colmap_text, write_ply
from .features import find_images, match_images
from .nerf_export import write_transforms
from .reconstruction import Reconstruction
from .sfm_dataset import DatasetFormatError, load_sfm_dataset


def run(args: argparse.Namespace) -> int:
    """``course sfm``: :func:`reconstruct_dataset`, then print what it found and wrote."""
    report = reconstruct_dataset(
        args.data_dir, args.out, from_images=args.from_images, seed=args.seed
    )
    for line in summary_lines(report, Path(args.out)):
        print(line)
    return 0


def reconstruct_dataset(
    data_dir: str | Path, out: str | Path, from_images: bool = False, seed: int = 0
) -> dict:
    """Reconstruct ``data_dir`` and write ``out/sparse/``, ``out/points.ply``,
    ``out/transforms_{train,test}.json`` (with images), ``out/ground_truth.json`` (with
    images and a ground truth) and ``out/report.json`` (see the module's docstring);
    return the report.

    The report is returned as it is built, with NumPy types and NaN where there is no
    value; ``report.json`` holds it as strict JSON (NaN and inf as null). On failure,
    what this call created is removed and the error goes on.
    """
    out = Path(out)
    created = None  # the topmost folder of OUT's path that does not exist yet
    for folder in [out, *out.parents]:
        if folder.exists() or folder.is_symlink():
            break
        created = folder
    before = set(out.iterdir()) if created is None and out.is_dir() else set()
    try:
        return _reconstruct(Path(data_dir), out, from_images, seed)
    except BaseException:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        elif out.is_dir():
            for path in set(out.iterdir()) - before:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        raise


def summary_lines(report: dict, out: Path) -> list[str]:
    """What ``course sfm`` prints once ``report`` (from :func:`reconstruct_dataset`) is
    written into ``out``: the counts, the final error, the accuracy if known, the files."""
    final, accuracy = report["final"], report["accuracy"]
    lines = [
        f"registered {final['n_images']} of {report['n_images']} images, "
        f"{final['n_points']} points; final reprojection error {final['mean_px']:.3f} px "
        f"mean, {final['rms_px']:.3f} px RMS"
    ]
    if accuracy:
        lines.append(
            f"against the ground truth: rotation error at most "
            f"{accuracy['rotation_deg']['max']:.3f} deg, centre error at most "
            f"{100 * accuracy['centre_fraction']['max']:.3f}% of the scene size"
        )
    nerf = report.get("nerf")
    if nerf and nerf["written"]:
        lines.append(
            f"NeRF dataset: {len(nerf['train'])} train and {len(nerf['test'])} test views "
            f"(test: images {', '.join(map(str, nerf['test']))}), near {nerf['near']:.4g}, "
            f"far {nerf['far']:.4g}"
        )
        left_out = nerf["left_out"]["unregistered"] + nerf["left_out"]["no_image"]
        if left_out:
            lines.append(
                f"left out of it: images {', '.join(map(str, sorted(left_out)))} "
                "(unregistered or without an image file)"
            )
    elif nerf:
        lines.append(f"no transforms_*.json written: {nerf['reason']}")
    written = ", ".join(f"{out}/{name}" for name in nerf["files"]) if nerf else ""
    lines.append(
        f"wrote {out}/sparse/ (COLMAP text model), {out}/points.ply, "
        + (f"{written} " if written else "")
        + f"and {out}/report.json"
    )
    return lines


def _reconstruct(data: Path, out: Path, from_images: bool, seed: int) -> dict:
    """The work of :func:`reconstruct_dataset`, which cleans up after it when it fails."""
    if not data.is_dir():
        raise DatasetFormatError(f"{data}: dataset folder does not exist")
    pipeline = impl.load("sfm.pipeline")
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}
    features = None
    start = time.perf_counter()
    if from_images:
        features = match_images(data, out / "matching")
        images = find_images(data)
        dataset = load_sfm_dataset(out / "matching", n_images=max(images))
        # The tracks live in OUT/matching/, the images stay where they are.
        dataset = dataclasses.replace(
            dataset, image_files=tuple(images.get(i) for i in range(1, max(images) + 1))
        )
        seconds["matching"] = time.perf_counter() - start
    else:
        dataset = load_sfm_dataset(data)

    start = time.perf_counter()
    reconstruction = pipeline.reconstruct(dataset, rng=seed)
    seconds["reconstruction"] = time.perf_counter() - start
    if not isinstance(reconstruction, Reconstruction):
        raise ValueError(
            f"reconstruct returned a {type(reconstruction).__name__}, expected a "
            "course.provided.reconstruction.Reconstruction"
        )
    present = [path for path in dataset.image_files if path is not None]
    if present and reconstruction.image_size is None:
        import imageio.v3 as iio

        height, width = iio.improps(present[0]).shape[:2]
        reconstruction.image_size = (int(width), int(height))

    start = time.perf_counter()
    write_colmap_text(out / "sparse", reconstruction)
    write_ply(out / "points.ply", reconstruction.X, reconstruction.colors)
    seconds["writing"] = time.perf_counter() - start

    start = time.perf_counter()
    truth_file = data / "ground_truth.json"
    nerf = write_transforms(
        reconstruction, dataset, out, truth_file if truth_file.is_file() else None
    )
    seconds["transforms"] = time.perf_counter() - start

    accuracy = None
    if truth_file.is_file():
        truth = load_ground_truth(data)
        accuracy = reconstruction_accuracy(reconstruction, truth, None if from_images else dataset)
        if not from_images:
            accuracy["noise_px"] = truth["noise_px"]  # the matching files' pixel noise
            accuracy["units"]["noise_px"] = "pixels (std of the noise on each coordinate)"
    report = {
        "dataset": str(data),
        "implementation": impl.implementation(),
        "from_images": bool(from_images),
        "seed": seed,
        "n_images": dataset.n_images,
        "registered_images": reconstruction.image_ids.tolist(),
        "image_names": dict(
            zip(reconstruction.image_ids.tolist(), reconstruction.image_names, strict=True)
        ),
        "info": reconstruction.info,
        "features": features,
        "stages": reconstruction.stage_table(),
        "final": reconstruction.summary(),
        "accuracy": accuracy,
        "nerf": nerf,
        "seconds": seconds,
        "files": {"model": "sparse/", "ply": "points.ply", "matching": "matching/"
                  if from_images else None, "nerf": nerf["files"]},
    }  # fmt: skip
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=2) + "\n")
    return report


def _jsonable(value):
    """``value`` with numpy types as Python ones and NaN/inf as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.integer | bool | np.bool_):
        return value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value
