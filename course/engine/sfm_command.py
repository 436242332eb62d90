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
  written, and the report and the summary say why. ``course.data.nerf_export``
  documents the rules (near and far included);
- ``OUT/report.json``: the reprojection error after every stage, the final one, the
  seconds of every step, when ``DATA_DIR`` has ``ground_truth.json`` the accuracy, and
  under ``nerf`` what went into the transforms files (the split, near and far, the
  images left out: unregistered or without a file); under ``warnings`` what the pipeline
  found doubtful about its result (``info["warnings"]``: an initial pair of too narrow a
  baseline, images left unregistered), which the summary prints too.

It never changes a file of ``DATA_DIR``: before anything is written it refuses an
``OUT`` that is ``DATA_DIR`` itself (its ``ground_truth.json`` would be overwritten), or
one into whose entries above (``sparse/``, ..., ``matching/``) ``DATA_DIR`` or one of its
files leads, naming both paths. An empty ``OUT`` is refused too (it would mean the current
folder).

Before reconstructing, it checks what would otherwise fail late or silently, each a
one-line error naming the file: the dataset itself (``course.data.sfm_dataset``:
``K``, ids, pixels, ...), that its images can be read and are all of one size (the
dataset has one ``K`` and the model one camera), and, when there is a
``ground_truth.json``, that it reads and still describes the matching files (the same
rows in every file, the same observations in every row, a true camera for every image
observed), so that a stale ground truth is named rather than crashing after the model
was written.

Outputs are written into a staging folder inside ``OUT`` (``OUT/.course-sfm-*``, on the
same filesystem) and moved into place at the end, in one commit step during which
Ctrl-C is held back (and delivered after it): an interrupted run leaves the old result
or the new one, never a mix. The commit also removes the entries of the command's own
set above that an earlier run wrote and this one does not (``matching/`` after a run
from images, ``transforms_*.json`` when the images are gone, ...); nothing else in
``OUT`` is touched. A write that fails (a full disk) names its file. When it fails, what
it created goes: ``OUT`` itself (and the parents it made) when it did not exist before,
else the entries of ``OUT`` that were not there before (the staging folder among them).
``course.commands.sfm`` is the command: the same, then :func:`summary_lines`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from course import impl
from course.data.colmap_io import write_colmap_text, write_ply
from course.data.features import find_images, match_images
from course.data.files import write_file
from course.data.nerf_export import write_transforms
from course.data.sfm_dataset import (
    DatasetFormatError,
    load_sfm_dataset,
    read_image,
    read_image_size,
)
from course.data.sfm_truth import load_sfm_ground_truth
from course.engine.match_noise import match_noise, thresholds
from course.engine.sfm_options import SfMOptions  # the settings, written once
from course.evaluation.alignment import reconstruction_accuracy
from course.provided.reconstruction import Reconstruction

# What the command writes into OUT: the entries it replaces (and removes when a run does
# not produce them). Everything else in OUT is left alone.
OUTPUTS = (
    "sparse",
    "points.ply",
    "report.json",
    "transforms_train.json",
    "transforms_test.json",
    "ground_truth.json",
    "matching",
)
STAGING_PREFIX = ".course-sfm-"


def pipeline_thresholds(dataset, options: SfMOptions, seed: int = 0) -> dict:
    """The thresholds the pipeline gets, and where they came from (``report["thresholds"]``).

    A threshold the options leave at None follows from the matches' noise, measured on the
    dataset's largest pairs (``course.engine.match_noise``); when it cannot be measured
    (no pair with 30 matches) the pipeline's own defaults stay, and the pipeline will say
    what is missing.
    """
    noise = None
    chosen: dict = {}
    if options.ransac_threshold_px is None or options.reprojection_threshold_px is None:
        noise = match_noise(dataset, seed=seed)
        if math.isfinite(noise["sigma_px"]):
            chosen = thresholds(noise["sigma_px"])
    if options.ransac_threshold_px is not None:
        chosen["ransac_threshold_px"] = options.ransac_threshold_px
    if options.reprojection_threshold_px is not None:
        chosen["pnp_threshold_px"] = options.reprojection_threshold_px
        chosen["max_reprojection_px"] = options.reprojection_threshold_px
    if "ransac_threshold_px" not in chosen:
        chosen.pop("pnp_threshold_px", None)  # not measured: every default stays
        chosen.pop("max_reprojection_px", None)
    return {
        "pipeline": {**chosen, "min_angle_deg": options.min_angle_deg},
        "noise": noise,
        "given": {
            "ransac_threshold_px": options.ransac_threshold_px,
            "reprojection_threshold_px": options.reprojection_threshold_px,
        },
    }


def reconstruct_dataset(
    data_dir: str | Path,
    out: str | Path,
    from_images: bool = False,
    seed: int = 0,
    options: SfMOptions | None = None,
) -> dict:
    """Reconstruct ``data_dir`` and write ``out/sparse/``, ``out/points.ply``,
    ``out/transforms_{train,test}.json`` (with images), ``out/ground_truth.json`` (with
    images and a ground truth) and ``out/report.json`` (see the module's docstring);
    return the report.

    ``options`` (:class:`SfMOptions`) sets the thresholds and the matching; by default
    the thresholds follow from the matches' measured noise.

    The report is returned as it is built, with NumPy types and NaN where there is no
    value; ``report.json`` holds it as strict JSON (NaN and inf as null). On failure,
    what this call created is removed and the error goes on.
    """
    if str(out) == "":
        raise ValueError("the output folder is empty: give --out a folder name")
    out, data = Path(out), Path(data_dir)
    if not data.is_dir():
        raise DatasetFormatError(f"{data}: dataset folder does not exist")
    check_out(data, out)  # before anything is written
    created = None  # the topmost folder of OUT's path that does not exist yet
    for folder in [out, *out.parents]:
        if folder.exists() or folder.is_symlink():
            break
        created = folder
    before = set(out.iterdir()) if created is None and out.is_dir() else set()
    keep: set[Path] = set()
    held = _HeldSigint()
    try:
        report, stage = _reconstruct(data, out, from_images, seed, options or SfMOptions())
        with held:
            _commit(stage, out, keep)
    except BaseException:
        if created is not None and not keep:
            shutil.rmtree(created, ignore_errors=True)
        elif out.is_dir():
            for path in set(out.iterdir()) - before - keep:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        raise
    held.deliver()  # a Ctrl-C during the commit, now that the new result is whole
    return report


def check_out(data: Path, out: Path) -> None:
    """Refuse an ``out`` whose writing could change a file of the dataset ``data``.

    Raises ``ValueError`` naming both paths when ``out`` is ``data`` (through links too),
    or when ``data`` or one of its files lies inside an entry of :data:`OUTPUTS` of
    ``out`` (``--out D/..`` for a dataset ``D`` named ``matching``, say), which the
    command replaces.
    """
    data_real, out_real = data.resolve(), out.resolve()
    if data_real == out_real:
        raise ValueError(
            f"--out {out} is the dataset folder {data}, whose files are never changed "
            "(its ground_truth.json would be overwritten): give another --out"
        )
    targets = [out_real / name for name in OUTPUTS]
    for target in targets:
        if data_real == target or target in data_real.parents:
            where = "is" if data_real == target else "lies inside"
            raise ValueError(
                f"the dataset folder {data} {where} {out / target.name}, which "
                f"course sfm --out {out} replaces: give another --out"
            )
    for path in sorted(data.iterdir()):
        real = path.resolve()
        for target in targets:
            if real == target or target in real.parents:
                raise ValueError(
                    f"the dataset's {path} leads into {out / target.name}, which course "
                    f"sfm --out {out} replaces: give another --out"
                )


class _HeldSigint:
    """Within ``with``, Ctrl-C (SIGINT) is only recorded; :meth:`deliver` then hands a
    recorded one to the handler that was there before (``KeyboardInterrupt`` by default).
    Outside the main thread, where Python receives no signals, it does nothing."""

    def __init__(self) -> None:
        self.pending = False
        self.installed = False
        self.previous = None

    def _record(self, signum, frame) -> None:
        self.pending = True

    def __enter__(self) -> _HeldSigint:
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._record)
            self.installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self.installed:
            # None: a handler not set from Python; the default is the closest to it.
            signal.signal(signal.SIGINT, signal.SIG_DFL if self.previous is None else self.previous)
            self.installed = False

    def deliver(self) -> None:
        if not self.pending:
            return
        self.pending = False
        if self.previous is signal.default_int_handler:
            raise KeyboardInterrupt
        if callable(self.previous):
            self.previous(signal.SIGINT, None)
        elif self.previous == signal.SIG_DFL:
            signal.raise_signal(signal.SIGINT)


def _commit(stage: Path, out: Path, keep: set) -> None:
    """Move the entries of ``stage`` into ``out``, replacing the old entries of
    :data:`OUTPUTS` and removing those the new run did not write.

    The old entries are first renamed into a second staging folder, the new ones renamed
    into place, then the old ones deleted: renames within one filesystem, so the step is
    short. When a rename fails, what moved is moved back; if even that fails, the folder
    that holds the old entries is kept (added to ``keep``) and the error says where.
    """
    new = sorted(path.name for path in stage.iterdir())
    unexpected = [name for name in new if name not in OUTPUTS]
    if unexpected:
        raise RuntimeError(f"staged outputs outside the command's own set: {unexpected}")
    old = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX + "old-", dir=out))
    moved_old, moved_new = [], []
    try:
        for name in OUTPUTS:
            if (out / name).exists() or (out / name).is_symlink():
                os.replace(out / name, old / name)
                moved_old.append(name)
        for name in new:
            os.replace(stage / name, out / name)
            moved_new.append(name)
    except BaseException as error:
        try:
            for name in reversed(moved_new):
                os.replace(out / name, stage / name)
            for name in reversed(moved_old):
                os.replace(old / name, out / name)
        except OSError:
            keep.add(old)
            raise OSError(
                f"cannot move the new result into {out} ({error}), nor the old one back: "
                f"the old one is in {old}"
            ) from error
        raise
    stage.rmdir()
    shutil.rmtree(old, ignore_errors=True)


def summary_lines(report: dict, out: Path) -> list[str]:
    """What ``course sfm`` prints once ``report`` (from :func:`reconstruct_dataset`) is
    written into ``out``: the counts, the final error, the pipeline's warnings, the
    accuracy if known, the files."""
    final, accuracy = report["final"], report["accuracy"]
    lines = [
        f"registered {final['n_images']} of {report['n_images']} images, "
        f"{final['n_points']} points; final reprojection error {final['mean_px']:.3f} px "
        f"mean, {final['rms_px']:.3f} px RMS"
    ]
    lines += [f"warning: {warning}" for warning in report.get("warnings", [])]
    chosen = report.get("thresholds")
    if chosen and "ransac_threshold_px" in chosen["pipeline"]:
        p, noise = chosen["pipeline"], chosen["noise"]
        measured = (f" (the matches' noise: {noise['sigma_px']:.3f} px per coordinate)"
                    if noise and math.isfinite(noise["sigma_px"]) else "")  # fmt: skip
        reprojection = p.get("max_reprojection_px")
        lines.append(
            f"thresholds: RANSAC {p['ransac_threshold_px']:.3g} px, reprojection "
            + (f"{reprojection:.3g} px" if reprojection else "the pipeline's default")
            + measured
        )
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


def _reconstruct(
    data: Path, out: Path, from_images: bool, seed: int, options: SfMOptions
) -> tuple[dict, Path]:
    """The work of :func:`reconstruct_dataset`, which cleans up after it when it fails:
    check the input, reconstruct, and write every output into a staging folder inside
    ``out``. Returns the report and that folder, for :func:`_commit`."""
    pipeline = impl.load("sfm.pipeline")
    seconds: dict[str, float] = {}
    features = None
    truth_file = data / "ground_truth.json"
    truth = None
    start = time.perf_counter()
    if from_images:
        images = find_images(data)
        image_size = _one_image_size(data, images)
        if truth_file.is_file():
            truth = load_sfm_ground_truth(data)
            _check_truth_cameras(truth, truth_file, sorted(images))
        for path in images.values():  # a corrupt file fails here, by name
            read_image(path)
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
        features = match_images(
            data, stage / "matching", ratio=options.ratio, max_features=options.max_features,
            contrast_threshold=options.contrast_threshold,
        )  # fmt: skip
        dataset = load_sfm_dataset(stage / "matching", n_images=max(images))
        # The tracks live in OUT/matching/, the images stay where they are.
        dataset = dataclasses.replace(
            dataset, image_files=tuple(images.get(i) for i in range(1, max(images) + 1))
        )
        seconds["matching"] = time.perf_counter() - start
    else:
        dataset = load_sfm_dataset(data)
        present = {i: p for i, p in enumerate(dataset.image_files, start=1) if p is not None}
        image_size = _one_image_size(data, present)
        if truth_file.is_file():
            truth = load_sfm_ground_truth(data)
            _check_truth_rows(truth, truth_file, dataset)
            _check_truth_cameras(truth, truth_file, np.unique(dataset.obs_image).tolist())
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))

    start = time.perf_counter()
    chosen = pipeline_thresholds(dataset, options, seed)
    seconds["noise"] = time.perf_counter() - start
    start = time.perf_counter()
    reconstruction = pipeline.reconstruct(dataset, rng=seed, **chosen["pipeline"])
    seconds["reconstruction"] = time.perf_counter() - start
    if not isinstance(reconstruction, Reconstruction):
        raise ValueError(
            f"reconstruct returned a {type(reconstruction).__name__}, expected a "
            "course.provided.reconstruction.Reconstruction"
        )
    if image_size is not None and reconstruction.image_size is None:
        reconstruction.image_size = image_size

    start = time.perf_counter()
    write_colmap_text(stage / "sparse", reconstruction)
    write_ply(stage / "points.ply", reconstruction.X, reconstruction.colors)
    seconds["writing"] = time.perf_counter() - start

    start = time.perf_counter()
    nerf = write_transforms(
        reconstruction,
        dataset,
        stage,
        truth_file if truth is not None else None,
        truth=truth,
        final_out=out,
    )
    seconds["transforms"] = time.perf_counter() - start

    accuracy = None
    if truth is not None:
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
        "warnings": _warnings(reconstruction.info),
        "features": features,
        "thresholds": chosen,
        "stages": reconstruction.stage_table(),
        "final": reconstruction.summary(),
        "accuracy": accuracy,
        "nerf": nerf,
        "seconds": seconds,
        "files": {"model": "sparse/", "ply": "points.ply", "matching": "matching/"
                  if from_images else None, "nerf": nerf["files"]},
    }  # fmt: skip
    write_file(stage / "report.json", json.dumps(_jsonable(report), indent=2) + "\n")
    return report, stage


def _warnings(info) -> list[str]:
    """The pipeline's ``info["warnings"]``, each as one line; [] when it reports none."""
    warnings = info.get("warnings") if isinstance(info, dict) else None
    if not isinstance(warnings, list | tuple):
        return []
    return [" ".join(str(warning).split()) for warning in warnings]


def _one_image_size(data: Path, images: dict) -> tuple[int, int] | None:
    """``(W, H)`` shared by the image files ``images`` ({id: path}), None without any.

    Raises ``DatasetFormatError`` naming the images when their sizes differ (the dataset
    has one ``K``, the model one camera), or naming a file that cannot be read."""
    sizes = {i: read_image_size(path) for i, path in sorted(images.items())}
    if len(set(sizes.values())) > 1:
        by_size: dict[tuple[int, int], list[str]] = {}
        for i, size in sizes.items():
            by_size.setdefault(size, []).append(Path(images[i]).name)
        shown = "; ".join(
            f"{w}x{h}: {', '.join(names[:4])}"
            + (f" and {len(names) - 4} more" if len(names) > 4 else "")
            for (w, h), names in sorted(by_size.items(), key=lambda item: -len(item[1]))
        )
        raise DatasetFormatError(
            f"{data}: the images are not all of one size ({shown}; W x H), but a dataset "
            "has one K and its model one camera: give every image the same size"
        )
    return next(iter(sizes.values()), None)


def _check_truth_rows(truth: dict, path: Path, dataset) -> None:
    """Raise ``DatasetFormatError`` naming ``path`` unless the ground truth describes the
    rows of ``dataset``'s matching files: as many in every file, each with as many
    observations."""
    stale = "the ground truth is stale (the matching files changed since it was written)"
    described, present = _counts(truth["row_image"]), _counts(dataset.row_image)
    for i in sorted(set(described) | set(present)):
        if described.get(i, 0) != present.get(i, 0):
            raise DatasetFormatError(
                f"{path}: describes {described.get(i, 0)} rows of matching{i}.txt, which has "
                f"{present.get(i, 0)}: {stale}; regenerate or remove it"
            )
    counts = np.bincount(dataset.obs_row, minlength=dataset.n_rows)
    differ = np.flatnonzero(truth["row_count"] != counts)
    if len(differ):
        k = int(differ[0])
        raise DatasetFormatError(
            f"{path}: the row at matching{dataset.row_image[k]}.txt, line "
            f"{dataset.row_line[k]} has {counts[k]} observations, the ground truth "
            f"{truth['row_count'][k]}: {stale}; regenerate or remove it"
        )


def _counts(values) -> dict[int, int]:
    """``{value: how many times}`` of an integer array."""
    unique, counts = np.unique(np.asarray(values), return_counts=True)
    return dict(zip(unique.tolist(), counts.tolist(), strict=True))


def _check_truth_cameras(truth: dict, path: Path, image_ids) -> None:
    """Raise ``DatasetFormatError`` naming ``path`` unless it has a camera for every one
    of ``image_ids``."""
    known = set(truth["image_id"].tolist())
    missing = [int(i) for i in image_ids if int(i) not in known]
    if missing:
        shown = ", ".join(map(str, missing[:10])) + (", ..." if len(missing) > 10 else "")
        raise DatasetFormatError(
            f"{path}: no true camera for image{'s' if len(missing) > 1 else ''} {shown} "
            "of the dataset: the ground truth is stale or of another dataset; regenerate "
            "or remove it"
        )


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
