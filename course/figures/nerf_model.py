"""The NeRF that the figures of modules 10 and 11 show: trained once, then reused.

The first module that needs it (module 10, by the files' order) trains the bundled scene
``data_synthetic/nerf_scene`` with ``course.engine.nerf_train`` into ``OUT/nerf/``: the
checkpoint, ``metrics.json``, the test renders and the orbit GIF. Beside them
``OUT/nerf/cache.json`` records what made them: the implementation (``course`` or
``solutions``), a hash of its NeRF exercise files, the preset, the time budget and a hash
of the dataset's transforms files. A later ``course figures`` whose key is the same loads
them instead of training again (seconds instead of minutes); any difference retrains.

The budget is :data:`NERF_MINUTES` of training on the ``cpu`` preset, so that the whole
``make demo`` stays under 10 minutes on a 2-core laptop. The environment variables
``COURSE_NERF_MINUTES`` and ``COURSE_NERF_PRESET`` override both (the project's tests
train the ``tiny`` preset for a few seconds).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from data_synthetic import NERF_SCENE_DIR

from .. import impl

NERF_MINUTES = 5.0  # training time of the demo's NeRF (evaluation and rendering come on top)
NERF_PRESET = "cpu"
# Rendering a 100 x 100 view with the cpu preset takes seconds on a laptop's CPU, so the
# figures score an evenly spaced subset of the test views and render a short orbit:
# (test views, orbit frames) by preset. The tiny preset is the tests'.
EVALUATION = {"tiny": (2, 4)}
DEFAULT_EVALUATION = (5, 20)
ORBIT_DOWNSCALE = 2  # the orbit is rendered at half the resolution, shown at full size
MINUTES_VARIABLE = "COURSE_NERF_MINUTES"
PRESET_VARIABLE = "COURSE_NERF_PRESET"
FOLDER = "nerf"  # under the figures' output folder
CACHE = "cache.json"
# What a training run leaves in the folder; removed before training again.
OUTPUTS = ("checkpoint.pt", "checkpoint.pt.tmp", "metrics.json", "orbit.gif", "test", CACHE)


def budget() -> tuple[str, float]:
    """``(preset, minutes)``: the defaults, or the environment's overrides."""
    from course.engine.nerf_config import PRESETS

    preset = os.environ.get(PRESET_VARIABLE, "").strip() or NERF_PRESET
    if preset not in PRESETS:
        raise ValueError(f"{PRESET_VARIABLE} must be one of {', '.join(PRESETS)}, got {preset!r}")
    text = os.environ.get(MINUTES_VARIABLE, "").strip()
    try:
        minutes = float(text) if text else NERF_MINUTES
    except ValueError:
        raise ValueError(f"{MINUTES_VARIABLE} must be a number of minutes, got {text!r}") from None
    if not minutes > 0:
        raise ValueError(f"{MINUTES_VARIABLE} must be positive, got {text!r}")
    return preset, minutes


def _hash_files(paths) -> str:
    digest = hashlib.sha256()
    for path in sorted(paths):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_key(data_dir: Path = NERF_SCENE_DIR) -> dict:
    """What the trained model depends on; a cached one is reused only when all match."""
    preset, minutes = budget()
    tree = impl.implementation()
    return {
        "implementation": tree,
        "code": _hash_files((impl.ROOT / tree / "nerf").glob("*.py")),
        "trainer": _hash_files(
            impl.ROOT / "course" / "provided" / name
            for name in ("nerf_train.py", "nerf_config.py", "occupancy.py", "blender.py")
        ),
        "preset": preset,
        "max_minutes": minutes,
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
    """The metrics of the model in ``folder`` if it was made with ``key``, else None."""
    try:
        stored = json.loads((folder / CACHE).read_text())
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    complete = (folder / metrics.get("checkpoint", "checkpoint.pt")).is_file() and (
        folder / "orbit.gif"
    ).is_file()
    return metrics if stored == key and complete else None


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
        return TrainedNeRF(folder, metrics, key, trained=False)
    for name in OUTPUTS:
        path = folder / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    tqdm.write(
        f"training the NeRF of modules 10 and 11 ({key['preset']} preset, "
        f"{key['max_minutes']:g} min) into {folder}/; later runs reuse it"
    )
    options = TrainOptions(
        data=data_dir,
        out=folder,
        preset=key["preset"],
        max_minutes=key["max_minutes"],
        evaluate=False,
    )
    metrics = train(options)
    metrics.update(_evaluate(folder, data_dir))
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    # Written last: a run stopped midway leaves no key, so the next run trains again.
    (folder / CACHE).write_text(json.dumps(key, indent=2) + "\n")
    return TrainedNeRF(folder, metrics, key, trained=True)
