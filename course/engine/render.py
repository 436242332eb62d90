"""``course nerf render``: the test views (and an orbit GIF) of a trained model.

It renders the checkpoint of either trainer: a NeRF's (``course nerf train``) on the
dataset's test cameras, a self-calibrating NeRF's (``course scnerf train``) with the camera
it learned. It imports both trainers, which do not import each other.
"""

from __future__ import annotations

import json
from pathlib import Path

from course.data.files import write_atomically
from course.engine.loop import TrainingError, trainer_of
from course.engine.nerf_train import (
    load_checkpoint,
    load_views,
    models_from_checkpoint,
    pick_device,
    write_renders,
)
from course.engine.scnerf_train import checkpoint_test_views


def render(checkpoint: Path, out: Path, data: Path | None = None, orbit: bool = False,
           progress: bool = True) -> dict:  # fmt: skip
    """``course nerf render``: the test views (and an orbit GIF) of a trained model.

    A self-calibration checkpoint (``course scnerf train``) renders its held-out views with
    the camera it learned (intrinsics, distortion, ray offsets, the poses aligned), as its
    training run scored them; ``get_rays`` on the dataset's camera would be another camera.
    """
    device = pick_device()
    state = load_checkpoint(checkpoint, device)
    preset, coarse, fine, grid = models_from_checkpoint(state, device)
    data = Path(data) if data is not None else Path(state["data"])
    if trainer_of(state) == "scnerf":
        if orbit:
            raise TrainingError(
                f"{checkpoint} is a self-calibration checkpoint (course scnerf train): its rays "
                "come from the camera it learned, and an orbit has none; render without --orbit"
            )
        views = checkpoint_test_views(state, data, device)
    else:
        views = load_views(data, "test", device, state.get("downscale", 1))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = write_renders(out, views, coarse, fine, grid, preset, orbit=orbit, progress=progress)
    write_atomically(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics
