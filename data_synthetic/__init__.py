"""Synthetic ground truth for the course: random scenes in memory and the bundled datasets.

- ``data_synthetic.scenes``: random two-view problems and multi-view scenes (fixed seeds)
  from which the autograder builds its test cases.
- ``data_synthetic.building``: the procedural "building", a 5-image dataset in the course
  SfM format with rendered images and ``ground_truth.json``.
- ``data_synthetic.nerf_scene``: an analytic scene of textured, shiny primitives rendered
  exactly, in the Blender format of the original ``nerf_synthetic`` datasets
  (``transforms_{train,val,test}.json``, RGBA images, ground-truth depth of the test views).

``BUNDLED_DIR`` (``data_synthetic/building/``) and ``NERF_SCENE_DIR``
(``data_synthetic/nerf_scene/``: 100 x 100, 100 train, 10 val and 20 test views) are the
copies shipped with the course, made by ``write_bundled`` (what ``course data`` runs);
regenerating them gives the same files.
"""

from __future__ import annotations

from pathlib import Path

BUNDLED_DIR = Path(__file__).parent / "building"
NERF_SCENE_DIR = Path(__file__).parent / "nerf_scene"

__all__ = ["BUNDLED_DIR", "NERF_SCENE_DIR", "write_bundled"]


def write_bundled(out_dir) -> list[Path]:
    """Write the bundled datasets with their default parameters under ``out_dir``.

    Writes ``out_dir / "building"`` and ``out_dir / "nerf_scene"`` and returns those two
    folders, in that order. ``write_bundled(BUNDLED_DIR.parent)`` refreshes the bundled
    copies.
    """
    from .building import write_building  # imported here: cv2 only loads when needed
    from .nerf_scene import write_nerf_scene

    out_dir = Path(out_dir)
    return [write_building(out_dir / "building"), write_nerf_scene(out_dir / "nerf_scene")]
