"""The self-calibrating NeRFs that the figures of modules 12 and 13 show: trained once, then reused.

Two runs of ``course.engine.scnerf_train`` on the bundled forward-facing scene
``data_synthetic/scnerf_forward``, both from the camera of its ``transforms_*.json`` (focal
9 % long, principal point centred, no distortion, poses 1 to 2 degrees off):

- ``frozen``: the NeRF alone on that camera (``stages=()``), the ablation's first row;
- ``full``: every stage of the curriculum (``camera``, ``distortion``, ``prd``).

Each trains for :data:`SCNERF_MINUTES` on the ``cpu`` preset into ``OUT/scnerf/<run>/``
(the checkpoint, ``metrics.json`` with the curve of camera errors, ``camera.json``, the
test renders and the correspondences). Beside them ``cache.json`` records what made them:
the implementation (``course`` or ``solutions``), a hash of its ``scnerf/`` and ``nerf/``
exercise files, a hash of the trainer's files, the preset, the budget, the evaluation and
a hash of the dataset's transforms and ground truth. A later ``course figures`` whose key
is the same loads them instead of training again; any difference retrains that run.

The budget keeps the two runs and their evaluation to about 3.5 minutes on a 2-core
laptop, so that the whole ``make demo`` stays under 10 minutes. The environment variables
``COURSE_SCNERF_MINUTES`` and ``COURSE_SCNERF_PRESET`` override it (the project's tests
train the ``tiny`` preset for a few seconds). ``python bench/bench_scnerf.py`` trains the
same configurations for longer, and the other rows of the paper's ablation.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from data_synthetic import SCNERF_FORWARD_DIR

from .. import impl
from .nerf_model import _hash_files

SCNERF_MINUTES = 1.0  # training time of each run (evaluation comes on top)
SCNERF_PRESET = "cpu"
MINUTES_VARIABLE = "COURSE_SCNERF_MINUTES"
PRESET_VARIABLE = "COURSE_SCNERF_PRESET"
# The runs: the curriculum's stages each trains (the trainer's --stages).
RUNS = {"frozen": (), "full": ("camera", "distortion", "prd")}
# Views scored at the end, test views and as many training views, by preset (the
# forward scene has 4 test views); the tiny preset is the tests'.
EVALUATION = {"tiny": 1}
DEFAULT_EVALUATION = 4
CURVE_POINTS = 40  # the camera's errors are recorded about this many times a run
FOLDER = "scnerf"  # under the figures' output folder
CACHE = "cache.json"
CORRESPONDENCES = "correspondences.npz"  # keyed by the trainer itself: shared by the runs
# What a training run leaves in its folder; removed before training again.
OUTPUTS = ("checkpoint.pt", "checkpoint.pt.tmp", "metrics.json", "camera.json",
           "camera.json.tmp", "test", CACHE)  # fmt: skip
TRAINER_FILES = ("scnerf_train.py", "nerf_train.py", "nerf_config.py", "occupancy.py",
                 "blender.py", "calibration.py", "correspondences.py")  # fmt: skip


def budget() -> tuple[str, float]:
    """``(preset, minutes)``: the defaults, or the environment's overrides."""
    from course.engine.nerf_config import PRESETS

    preset = os.environ.get(PRESET_VARIABLE, "").strip() or SCNERF_PRESET
    if preset not in PRESETS:
        raise ValueError(f"{PRESET_VARIABLE} must be one of {', '.join(PRESETS)}, got {preset!r}")
    text = os.environ.get(MINUTES_VARIABLE, "").strip()
    try:
        minutes = float(text) if text else SCNERF_MINUTES
    except ValueError:
        raise ValueError(f"{MINUTES_VARIABLE} must be a number of minutes, got {text!r}") from None
    if not minutes > 0:
        raise ValueError(f"{MINUTES_VARIABLE} must be positive, got {text!r}")
    return preset, minutes


def cache_key(run: str, data_dir: Path = SCNERF_FORWARD_DIR) -> dict:
    """What run ``run`` depends on; a cached one is reused only when all of it matches."""
    if run not in RUNS:
        raise ValueError(f"run must be one of {', '.join(RUNS)}, got {run!r}")
    preset, minutes = budget()
    tree = impl.implementation()
    data_dir = Path(data_dir)
    code = [*(impl.ROOT / tree / "scnerf").glob("*.py"), *(impl.ROOT / tree / "nerf").glob("*.py")]
    return {
        "run": run,
        "stages": list(RUNS[run]),
        "implementation": tree,
        "code": _hash_files(code),
        "trainer": _hash_files(impl.ROOT / "course" / "provided" / n for n in TRAINER_FILES),
        "preset": preset,
        "max_minutes": minutes,
        "eval_views": EVALUATION.get(preset, DEFAULT_EVALUATION),
        "curve_points": CURVE_POINTS,
        "data": _hash_files(
            [*data_dir.glob("transforms_*.json"), *data_dir.glob("ground_truth.json")]
        ),
    }


@dataclass
class TrainedSCNeRF:
    """One run's folder and metrics; ``trained`` says whether this ``course figures`` trained it."""

    run: str
    folder: Path
    data_dir: Path
    metrics: dict
    key: dict
    trained: bool
    _camera: object = field(default=None, repr=False)

    @property
    def checkpoint(self) -> Path:
        return self.folder / self.metrics.get("checkpoint", "checkpoint.pt")

    @property
    def test_views(self) -> list[str]:
        """The names of the scored test views (``test/<name>.png``), in scoring order."""
        return self.metrics["test_views"]

    def camera(self):
        """The learned ``SelfCalibratingCamera`` (the chosen implementation's), on the CPU."""
        if self._camera is None:
            from course.engine.nerf_train import load_checkpoint

            state = load_checkpoint(self.checkpoint, "cpu")
            camera = start_camera(self.data_dir, grid_size=int(state["camera_shape"][3]))
            camera.load_state_dict(state["camera"])
            self._camera = _frozen(camera)
        return self._camera


def start_camera(data_dir: Path = SCNERF_FORWARD_DIR, grid_size: int = 10):
    """The camera every run starts from: ``transforms_train.json``'s, residuals at zero."""
    from course.data.blender import load_blender

    camera_module = impl.load("scnerf.camera")
    train = load_blender(data_dir, "train")
    return _frozen(
        camera_module.SelfCalibratingCamera(
            train.height, train.width, train.K, train.c2w,
            tuple(float(v) for v in train.distortion), grid_size,
        )
    )  # fmt: skip


def true_camera(data_dir: Path = SCNERF_FORWARD_DIR):
    """The true camera of the training views (``ground_truth.json``), residuals at zero."""
    import torch

    from course.data.blender import load_blender
    from course.evaluation.calibration import load_calibration_ground_truth

    camera_module = impl.load("scnerf.camera")
    train = load_blender(data_dir, "train")
    truth = load_calibration_ground_truth(data_dir)
    if truth is None:
        raise FileNotFoundError(f"{Path(data_dir) / 'ground_truth.json'} does not exist")
    return _frozen(
        camera_module.SelfCalibratingCamera(
            train.height, train.width, torch.as_tensor(truth.K, dtype=torch.float32),
            torch.as_tensor(truth.poses(train.file_paths), dtype=torch.float32),
            tuple(float(v) for v in truth.distortion),
        )
    )  # fmt: skip


def check_camera() -> None:
    """Build the chosen implementation's camera once, for a 1 x 1 image: a stub says so
    here, before any data is read or any correspondence is searched for."""
    import torch

    camera_module = impl.load("scnerf.camera")
    camera_module.SelfCalibratingCamera(1, 1, torch.eye(3), torch.eye(4)[None])


def _frozen(camera):
    for parameter in camera.parameters():
        parameter.requires_grad_(False)
    return camera


def trained_scnerf(context, run: str, data_dir: Path = SCNERF_FORWARD_DIR) -> TrainedSCNeRF:
    """Run ``run`` of ``context.out / "scnerf"``: loaded when its cache matches, else trained.

    Training runs the chosen implementation's code (the student's, or the reference's);
    its errors propagate, so a stub gives the usual "not implemented yet" section. Within
    one ``course figures`` run the result (or the error) is kept on the context, so a
    second module that asks neither loads nor trains again.
    """
    memo = context.__dict__.setdefault("_trained_scnerf", {})
    if isinstance(memo.get(run), BaseException):
        raise memo[run]
    if run in memo:
        return memo[run]
    try:
        check_camera()
        result = _load_or_train(Path(context.out) / FOLDER, run, Path(data_dir))
    except Exception as error:
        memo[run] = error
        raise
    memo[run] = result
    return result


def _cached(folder: Path, key: dict) -> dict | None:
    """The metrics of the run in ``folder`` if it was made with ``key``, else None."""
    try:
        stored = json.loads((folder / CACHE).read_text())
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    complete = (folder / metrics.get("checkpoint", "checkpoint.pt")).is_file() and all(
        (folder / "test" / f"{name}.png").is_file() for name in metrics.get("test_views", [""])
    )
    return metrics if stored == key and complete else None


def _scored_views(data_dir: Path, count: int) -> list[str]:
    """The test views the trainer scores with ``eval_views=count`` (``Views.evenly``)."""
    import numpy as np

    names = [Path(f["file_path"]).stem for f in
             json.loads((data_dir / "transforms_test.json").read_text())["frames"]]  # fmt: skip
    if len(names) <= count:
        return names
    return [names[k] for k in np.linspace(0, len(names) - 1, count).round().astype(int)]


def _load_or_train(root: Path, run: str, data_dir: Path) -> TrainedSCNeRF:
    from tqdm.auto import tqdm

    from course.engine import scnerf_train

    folder = root / run
    key = cache_key(run, data_dir)
    metrics = _cached(folder, key)
    if metrics is not None:
        return TrainedSCNeRF(run, folder, data_dir, metrics, key, trained=False)
    for name in OUTPUTS:
        path = folder / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    # The correspondences depend on the images and the initial poses only (the trainer
    # checks its own key), so one run's are the other's: SIFT runs once.
    for other in RUNS:
        found = root / other / CORRESPONDENCES
        if other != run and found.is_file() and not (folder / CORRESPONDENCES).is_file():
            shutil.copyfile(found, folder / CORRESPONDENCES)
    stages = ", ".join(key["stages"]) or "none: the camera frozen"
    tqdm.write(
        f"training the self-calibrating NeRF of modules 12 and 13, run {run!r} (stages "
        f"{stages}; {key['preset']} preset, {key['max_minutes']:g} min) into {folder}/; "
        "later runs reuse it"
    )
    started = time.perf_counter()
    options = scnerf_train.SCTrainOptions(
        data=data_dir,
        out=folder,
        stages=tuple(key["stages"]),
        preset=key["preset"],
        max_minutes=key["max_minutes"],
        progress=True,
        eval_views=key["eval_views"],
        curve_every_s=max(1.0, 60.0 * key["max_minutes"] / CURVE_POINTS),
    )
    metrics = scnerf_train.train(options)
    metrics["test_views"] = _scored_views(data_dir, key["eval_views"])
    metrics["wall_seconds"] = time.perf_counter() - started  # training, evaluation, matching
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    # Written last: a run stopped midway leaves no key, so the next run trains again.
    (folder / CACHE).write_text(json.dumps(key, indent=2) + "\n")
    return TrainedSCNeRF(run, folder, data_dir, metrics, key, trained=True)
