"""The self-calibrating NeRFs that the figures of modules 12 and 13 show: trained once, then reused.

Two runs of ``course.engine.scnerf_train`` on the bundled forward-facing scene
``data_synthetic/scnerf_forward``, both from the camera of its ``transforms_*.json`` (focal
9 % long, principal point centred, no distortion, poses 1 to 2 degrees off):

- ``frozen``: the NeRF alone on that camera (``stages=()``), the ablation's first row;
- ``full``: every stage of the curriculum (``camera``, ``distortion``, ``prd``).

Each trains for its :data:`SCNERF_STEPS` on the ``cpu`` preset into ``OUT/scnerf/<run>/``
(the checkpoint, ``metrics.json`` with the curve of camera errors, ``camera.json``, the
test renders and the correspondences). Beside them ``cache.json`` records what made them:
the implementation (``course`` or ``solutions``), a hash of its ``scnerf/`` and ``nerf/``
exercise files, a hash of the trainer's files, the preset, the budget in steps, the
evaluation and a hash of the dataset's transforms and ground truth. A later ``course
figures`` whose key is the same, and whose ``metrics.json`` says that the run made its whole
budget, loads them instead of training again; any difference, or a run that stopped short,
retrains that run.

The budget, about a minute a run on an idle 2-core laptop, keeps the two runs and their
evaluation to about 3.5 minutes there, so that the whole ``make demo`` stays under 10
minutes. A budget in steps makes the same figures on every machine (a busy one is only
slower; the progress bar shows the time left). The environment variables
``COURSE_SCNERF_STEPS`` (one number for both runs) and ``COURSE_SCNERF_PRESET`` override it
(the project's tests train the ``tiny`` preset for a few steps). A run of the default
budget whose test PSNR ends below :data:`SCNERF_PSNR_FLOOR` says so in one line, on the
terminal and in the report. ``python bench/bench_scnerf.py`` trains the same
configurations for longer, and the other rows of the paper's ablation.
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
from .nerf_model import TRAINER_MODULES as NERF_TRAINER_MODULES
from .nerf_model import (
    _hash_files,
    _trainers_note,
    complete_run,
    module_files,
    steps_from_env,
)

# Steps of each run: about a minute each on an idle 2-core laptop with the cpu preset
# (evaluation comes on top); a step of the full run does more (the camera, the projected
# ray distance), so it makes fewer.
SCNERF_STEPS = {"frozen": 400, "full": 300}
SCNERF_PRESET = "cpu"
# The steps a second of each run, on an idle 2-core laptop with the cpu preset
# (SCNERF_STEPS in about a minute). The trainer records the camera's error curve by
# training time only (``curve_every_s``), so the interval is chosen from the run's
# expected time, steps / this: about CURVE_POINTS points on such a machine, more on a
# slower one.
EXPECTED_STEPS_PER_SECOND = {run: steps / 60.0 for run, steps in SCNERF_STEPS.items()}
# The frozen run reaches about 20-21 dB on the test views after its default budget; a run
# of that budget (or more) that ends below this floor says so, in one line.
SCNERF_PSNR_FLOOR = 18.0
STEPS_VARIABLE = "COURSE_SCNERF_STEPS"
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
# The trainer's modules, hashed into the cache key (where they are now, found by import):
# a change to any of them trains again. A module that does not exist is left out.
TRAINER_MODULES = (
    "course.engine.scnerf_train",
    "course.engine.scnerf_options",
    *NERF_TRAINER_MODULES,  # the NeRF trainer's, whose loop and networks it runs
    "course.data.correspondences",
    "course.evaluation.calibration",
    "course.evaluation.alignment",
)


def budget() -> tuple[str, dict[str, int]]:
    """``(preset, steps of each run)``: the defaults, or the environment's overrides (one
    number of steps for both runs)."""
    from course.engine.nerf_config import PRESETS

    preset = os.environ.get(PRESET_VARIABLE, "").strip() or SCNERF_PRESET
    if preset not in PRESETS:
        raise ValueError(f"{PRESET_VARIABLE} must be one of {', '.join(PRESETS)}, got {preset!r}")
    if os.environ.get(STEPS_VARIABLE, "").strip():
        steps = steps_from_env(STEPS_VARIABLE, 0)
        return preset, dict.fromkeys(RUNS, steps)
    return preset, {run: SCNERF_STEPS[run] for run in RUNS}


def curve_every_s(run: str, steps: int) -> float:
    """The trainer's ``curve_every_s`` for ``steps`` steps of ``run``: the run's expected
    time (``steps / EXPECTED_STEPS_PER_SECOND``) over :data:`CURVE_POINTS`, at least 1 s.
    (The trainer has no interval in steps; a time interval cannot follow the steps made.)"""
    return max(1.0, steps / EXPECTED_STEPS_PER_SECOND[run] / CURVE_POINTS)


def cache_key(run: str, data_dir: Path = SCNERF_FORWARD_DIR) -> dict:
    """What run ``run`` depends on; a cached one is reused only when all of it matches."""
    if run not in RUNS:
        raise ValueError(f"run must be one of {', '.join(RUNS)}, got {run!r}")
    preset, steps = budget()
    tree = impl.implementation()
    data_dir = Path(data_dir)
    code = [*(impl.ROOT / tree / "scnerf").glob("*.py"), *(impl.ROOT / tree / "nerf").glob("*.py")]
    return {
        "run": run,
        "stages": list(RUNS[run]),
        "implementation": tree,
        "code": _hash_files(code),
        "trainer": _hash_files(module_files(TRAINER_MODULES)),
        "preset": preset,
        "steps": steps[run],
        "eval_views": EVALUATION.get(preset, DEFAULT_EVALUATION),
        "curve_points": CURVE_POINTS,
        "curve_every_s": curve_every_s(run, steps[run]),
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
    """The metrics of the run in ``folder`` if it was made with ``key`` and made the whole
    budget (``metrics.json``'s ``iterations``), else None: a run that stopped short trains
    again."""
    try:
        stored = json.loads((folder / CACHE).read_text())
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict) or stored != key or not complete_run(metrics, key):
        return None
    complete = (folder / metrics.get("checkpoint", "checkpoint.pt")).is_file() and all(
        (folder / "test" / f"{name}.png").is_file() for name in metrics.get("test_views", [""])
    )
    return metrics if complete else None


def quality_note(run: TrainedSCNeRF) -> str | None:
    """One line when ``run`` ended far below what its budget gives, else None: it stopped
    short of its steps, or a run of the default budget (or more) on the default preset
    ends below :data:`SCNERF_PSNR_FLOOR`, or else the trainer noted that it ended far below
    what it could reach (``metrics.json``'s ``note``)."""
    metrics, key = run.metrics, run.key
    made = metrics.get("iterations")
    if isinstance(made, int) and made < key["steps"]:
        return (
            f"**Note**: the self-calibration run `{run.run}` stopped after {made} of its "
            f"{key['steps']} steps, so its figures show a model trained short of its budget."
        )
    value = metrics.get("test_psnr")
    expected = key["preset"] == SCNERF_PRESET and key["steps"] >= SCNERF_STEPS[run.run]
    if expected and isinstance(value, (int, float)) and value < SCNERF_PSNR_FLOOR:
        return (
            f"**Note**: the self-calibration run `{run.run}` ends at {value:.2f} dB of test "
            f"PSNR after {key['steps']} steps, far below what this budget gives (about "
            f"20-21 dB with the camera frozen; floor {SCNERF_PSNR_FLOOR:g} dB): something "
            "in the implementation or the training is off."
        )
    return _trainers_note(metrics, f"the self-calibration run `{run.run}`")


def _say(run: TrainedSCNeRF) -> None:
    """The run's :func:`quality_note` on the terminal, when it has one."""
    from tqdm.auto import tqdm

    note = quality_note(run)
    if note:
        tqdm.write(note.replace("**", "").replace("`", ""))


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
        cached = TrainedSCNeRF(run, folder, data_dir, metrics, key, trained=False)
        _say(cached)
        return cached
    # The outputs, and the temporary files of a run killed while writing (the trainer's
    # atomic writes name them <file>.<pid>.<token>.tmp).
    for path in [*(folder / name for name in OUTPUTS), *folder.glob("*.tmp")]:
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
        f"{stages}; {key['preset']} preset, {key['steps']} steps) into {folder}/; "
        "later runs reuse it"
    )
    started = time.perf_counter()
    options = scnerf_train.SCTrainOptions(
        data=data_dir,
        out=folder,
        stages=tuple(key["stages"]),
        preset=key["preset"],
        iterations=key["steps"],
        max_minutes=None,  # a budget in steps: the same run on every machine
        progress=True,  # a bar with the steps' total, so with the time left
        eval_views=key["eval_views"],
        curve_every_s=key["curve_every_s"],
    )
    metrics = scnerf_train.train(options)
    metrics["test_views"] = _scored_views(data_dir, key["eval_views"])
    metrics["wall_seconds"] = time.perf_counter() - started  # training, evaluation, matching
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    result = TrainedSCNeRF(run, folder, data_dir, metrics, key, trained=True)
    # Written last, and only for a run that made its whole budget: a run stopped midway
    # (or short) leaves no key, so the next run trains again.
    if complete_run(metrics, key):
        (folder / CACHE).write_text(json.dumps(key, indent=2) + "\n")
    _say(result)
    return result
