"""The NeRF that the figures of modules 10 and 11 show: trained once, then reused.

The first module that needs it (module 10, by the files' order) trains the bundled scene
``data_synthetic/nerf_scene`` with ``course.engine.nerf_train`` into ``OUT/nerf/``: the
checkpoint, ``metrics.json``, the test renders and the orbit GIF. Beside them
``OUT/nerf/cache.json`` records what made them: the implementation (``course`` or
``solutions``), a hash of its NeRF exercise files, a hash of the trainer's files, the
preset, the budget in steps and a hash of the dataset's transforms files. A later ``course
figures`` whose key is the same, and whose ``metrics.json`` says that the run made its whole
budget, loads them instead of training again (seconds instead of minutes); any difference,
or a run that stopped short, retrains.

The budget is :data:`NERF_STEPS` steps of the ``cpu`` preset: about 5 minutes on an idle
2-core laptop, so that the whole ``make demo`` stays under 10 minutes there. A budget in
steps makes the same figures on every machine (a busy one is only slower; the progress bar
shows the time left). The environment variables ``COURSE_NERF_STEPS`` and
``COURSE_NERF_PRESET`` override both (the project's tests train the ``tiny`` preset for a
few steps). A run of the default budget whose test PSNR ends below
:data:`NERF_PSNR_FLOOR` says so in one line, on the terminal and in the report.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from data_synthetic import NERF_SCENE_DIR

from .. import impl

# Steps of the demo's NeRF: about 5 minutes at the 12 steps/s of the cpu preset on an idle
# 2-core laptop (evaluation and rendering come on top).
NERF_STEPS = 3600
NERF_PRESET = "cpu"
# The cpu preset reaches about 30 dB on the bundled scene's test views after NERF_STEPS
# steps; a run of that budget (or more) that ends below this floor says so, in one line.
NERF_PSNR_FLOOR = 24.0
# Rendering a 100 x 100 view with the cpu preset takes seconds on a laptop's CPU, so the
# figures score an evenly spaced subset of the test views and render a short orbit:
# (test views, orbit frames) by preset. The tiny preset is the tests'.
EVALUATION = {"tiny": (2, 4)}
DEFAULT_EVALUATION = (5, 20)
ORBIT_DOWNSCALE = 2  # the orbit is rendered at half the resolution, shown at full size
STEPS_VARIABLE = "COURSE_NERF_STEPS"
PRESET_VARIABLE = "COURSE_NERF_PRESET"
FOLDER = "nerf"  # under the figures' output folder
CACHE = "cache.json"
# What a training run leaves in the folder; removed before training again.
OUTPUTS = ("checkpoint.pt", "checkpoint.pt.tmp", "metrics.json", "orbit.gif", "test", CACHE)
# The trainer's modules, hashed into the cache key (where they are now, found by import):
# a change to any of them trains again. A module that does not exist is left out.
TRAINER_MODULES = (
    "course.engine.nerf_train",
    "course.engine.nerf_options",
    "course.engine.nerf_config",
    "course.engine.occupancy",
    "course.engine.loop",
    "course.data.blender",
    "course.provided.metrics",
)


def steps_from_env(variable: str, default: int) -> int:
    """The positive number of steps in the environment's ``variable``, else ``default``."""
    text = os.environ.get(variable, "").strip()
    if not text:
        return default
    try:
        steps = int(text)
    except ValueError:
        raise ValueError(f"{variable} must be a whole number of steps, got {text!r}") from None
    if steps < 1:
        raise ValueError(f"{variable} must be a positive number of steps, got {text!r}")
    return steps


def budget() -> tuple[str, int]:
    """``(preset, steps)``: the defaults, or the environment's overrides."""
    from course.engine.nerf_config import PRESETS

    preset = os.environ.get(PRESET_VARIABLE, "").strip() or NERF_PRESET
    if preset not in PRESETS:
        raise ValueError(f"{PRESET_VARIABLE} must be one of {', '.join(PRESETS)}, got {preset!r}")
    return preset, steps_from_env(STEPS_VARIABLE, NERF_STEPS)


def _hash_files(paths) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def module_files(names) -> list[Path]:
    """The source files of the modules ``names`` (dotted), found without importing them
    (only their packages); the ones that do not exist are left out."""
    files = []
    for name in names:
        try:
            spec = importlib.util.find_spec(name)
        except ModuleNotFoundError:  # its package is gone
            spec = None
        if spec is not None and spec.origin and Path(spec.origin).is_file():
            files.append(Path(spec.origin))
    return files


def complete_run(metrics: dict, key: dict) -> bool:
    """Whether ``metrics`` (a run's ``metrics.json``) made the whole budget of ``key``."""
    return metrics.get("iterations") == key["steps"]


def cache_key(data_dir: Path = NERF_SCENE_DIR) -> dict:
    """What the trained model depends on; a cached one is reused only when all match."""
    preset, steps = budget()
    tree = impl.implementation()
    return {
        "implementation": tree,
        "code": _hash_files((impl.ROOT / tree / "nerf").glob("*.py")),
        "trainer": _hash_files(module_files(TRAINER_MODULES)),
        "preset": preset,
        "steps": steps,
        "evaluation": [*EVALUATION.get(preset, DEFAULT_EVALUATION), ORBIT_DOWNSCALE],
        "data": _hash_files(Path(data_dir).glob("transforms_*.json")),
    }


@dataclass
class TrainedNeRF:
    """A trained model's folder and metrics; ``trained`` says whether this run trained it."""

    folder: Path
    metrics: dict
    key: dict
    trained: bool
    _models: tuple | None = field(default=None, repr=False)

    @property
    def checkpoint(self) -> Path:
        return self.folder / self.metrics.get("checkpoint", "checkpoint.pt")

    def models(self):
        """``(preset, coarse, fine, grid)`` from the checkpoint, on the CPU, in eval mode."""
        if self._models is None:
            from course.engine.nerf_train import load_checkpoint, models_from_checkpoint

            state = load_checkpoint(self.checkpoint, "cpu")
            preset, coarse, fine, grid = models_from_checkpoint(state, "cpu")
            for model in (coarse, fine):
                if model is not None:
                    model.eval()
            self._models = (preset, coarse, fine, grid)
        return self._models


def _cached(folder: Path, key: dict) -> dict | None:
    """The metrics of the model in ``folder`` if it was made with ``key`` and made the whole
    budget (``metrics.json``'s ``iterations``), else None: a run that stopped short trains
    again."""
    try:
        stored = json.loads((folder / CACHE).read_text())
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict) or stored != key or not complete_run(metrics, key):
        return None
    complete = (folder / metrics.get("checkpoint", "checkpoint.pt")).is_file() and (
        folder / "orbit.gif"
    ).is_file()
    return metrics if complete else None


def quality_note(metrics: dict, key: dict) -> str | None:
    """One line when the run ended far below what its budget gives, else None: it stopped
    short of its steps, or a run of the default budget (or more) on the default preset
    ends below :data:`NERF_PSNR_FLOOR`, or else the trainer noted that it ended far below
    what it could reach (``metrics.json``'s ``note``)."""
    made = metrics.get("iterations")
    if isinstance(made, int) and made < key["steps"]:
        return (
            f"**Note**: the NeRF stopped after {made} of its {key['steps']} steps, so these "
            "figures show a model trained short of its budget."
        )
    value = metrics.get("test_psnr")
    expected = key["preset"] == NERF_PRESET and key["steps"] >= NERF_STEPS
    if expected and isinstance(value, (int, float)) and value < NERF_PSNR_FLOOR:
        return (
            f"**Note**: the NeRF's test PSNR is {value:.2f} dB after {key['steps']} steps, "
            f"far below the about 30 dB this budget gives (floor {NERF_PSNR_FLOOR:g} dB): "
            "something in the implementation or the training is off."
        )
    return _trainers_note(metrics, "the NeRF")


def _trainers_note(metrics: dict, what: str) -> str | None:
    """The trainer's own one-line note in ``metrics`` (``note``: a run that ended far below
    what it could reach), as a note of the report, or None."""
    note = metrics.get("note")
    if not isinstance(note, str) or not note.strip():
        return None
    return f"**Note** (the trainer of {what}): {' '.join(note.split())}"


def trained_nerf(context, data_dir: Path = NERF_SCENE_DIR) -> TrainedNeRF:
    """The NeRF of ``context.out / "nerf"``: loaded when the cache matches, else trained.

    Training runs the chosen implementation's code (the student's, or the reference's);
    its errors propagate, so a stub gives the usual "not implemented yet" section. Within
    one ``course figures`` run the result (or the error) is kept on the context, so the
    second module that asks neither loads nor trains again.
    """
    memo = getattr(context, "_trained_nerf", None)
    if isinstance(memo, BaseException):
        raise memo
    if memo is not None:
        return memo
    try:
        result = _load_or_train(Path(context.out) / FOLDER, Path(data_dir))
    except Exception as error:
        context._trained_nerf = error
        raise
    context._trained_nerf = result
    return result


def _evaluate(folder: Path, data_dir: Path) -> dict:
    """Score the checkpoint on a few test views and render the orbit GIF (:data:`EVALUATION`).

    The trainer's own evaluation renders every test view and a 40-frame orbit at full
    resolution; this is the same (``write_renders``) on fewer views, and a shorter orbit at
    half resolution, so that the demo keeps to its budget.
    """
    import time

    from course.engine.nerf_train import (
        load_checkpoint,
        load_views,
        models_from_checkpoint,
        write_orbit,
        write_renders,
    )
    from course.engine.occupancy import SkipEmpty

    start = time.perf_counter()
    state = load_checkpoint(folder / "checkpoint.pt", "cpu")
    preset, coarse, fine, grid = models_from_checkpoint(state, "cpu")
    views = load_views(data_dir, "test", "cpu")
    n_views, n_frames = EVALUATION.get(preset.name, DEFAULT_EVALUATION)
    chosen = views.evenly(n_views)
    metrics = write_renders(folder, chosen, coarse, fine, grid, preset, orbit=False)
    fields = [m if grid is None or m is None else SkipEmpty(m, grid, record=False)
              for m in (coarse, fine)]  # fmt: skip
    metrics["orbit"] = write_orbit(
        folder / "orbit.gif", views, fields, preset, n_frames, downscale=ORBIT_DOWNSCALE
    )
    metrics["test_views"] = chosen.names
    metrics["test_views_total"] = views.count
    metrics["evaluation_seconds"] = time.perf_counter() - start
    return metrics


def _load_or_train(folder: Path, data_dir: Path) -> TrainedNeRF:
    from tqdm.auto import tqdm

    from course.engine.nerf_train import TrainOptions, train

    key = cache_key(data_dir)
    metrics = _cached(folder, key)
    if metrics is not None:
        cached = TrainedNeRF(folder, metrics, key, trained=False)
        _say(cached)
        return cached
    # The outputs, and the temporary files of a run killed while writing (the trainer's
    # atomic writes name them <file>.<pid>.<token>.tmp).
    for path in [*(folder / name for name in OUTPUTS), *folder.glob("*.tmp")]:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    tqdm.write(
        f"training the NeRF of modules 10 and 11 ({key['preset']} preset, "
        f"{key['steps']} steps) into {folder}/; later runs reuse it"
    )
    options = TrainOptions(
        data=data_dir,
        out=folder,
        preset=key["preset"],
        iterations=key["steps"],
        max_minutes=None,  # a budget in steps: the same model on every machine
        progress=True,  # a bar with the steps' total, so with the time left
        evaluate=False,
    )
    metrics = train(options)
    metrics.update(_evaluate(folder, data_dir))
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    result = TrainedNeRF(folder, metrics, key, trained=True)
    # Written last, and only for a run that made its whole budget: a run stopped midway
    # (or short) leaves no key, so the next run trains again.
    if complete_run(metrics, key):
        (folder / CACHE).write_text(json.dumps(key, indent=2) + "\n")
    _say(result)
    return result


def _say(nerf: TrainedNeRF) -> None:
    """The run's :func:`quality_note` on the terminal, when it has one."""
    from tqdm.auto import tqdm

    note = quality_note(nerf.metrics, nerf.key)
    if note:
        tqdm.write(note.replace("**", ""))
