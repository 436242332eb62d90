"""Synthetic ground truth for the course: random scenes in memory and the bundled datasets.

- ``data_synthetic.scenes``: random two-view problems and multi-view scenes (fixed seeds)
  from which the autograder builds its test cases.
- ``data_synthetic.building``: the procedural "building", a 5-image dataset in the course
  SfM format with rendered images and ``ground_truth.json``.
- ``data_synthetic.nerf_scene``: an analytic scene of textured, shiny primitives rendered
  exactly, in the Blender format of the original ``nerf_synthetic`` datasets
  (``transforms_{train,val,test}.json``, RGBA images, ground-truth depth of the test views).
- ``data_synthetic.scnerf_scenes``: the self-calibrating NeRF's datasets, rendered with a
  known distorted camera: a forward-facing and an object-centric scene in the
  self-calibration layout (``transforms_{train,test}.json`` with the initial camera,
  ``ground_truth.json`` with the true one), and the building with 30 distorted views.

The copies shipped with the course, made by ``write_bundled`` (what ``course data`` runs;
regenerating them gives the same files):

- ``BUNDLED_DIR`` (``data_synthetic/building/``): the 5-view building, 800 x 600;
- ``NERF_SCENE_DIR`` (``data_synthetic/nerf_scene/``): 100 x 100, 100 train, 10 val and 20
  test views;
- ``SCNERF_FORWARD_DIR`` (``data_synthetic/scnerf_forward/``): 128 x 96, 20 train and 4 test
  views on a planar grid, all facing forward;
- ``SCNERF_OBJECT_DIR`` (``data_synthetic/scnerf_object/``): 128 x 96, 24 train and 6 test
  views on an arc of 150 degrees around the objects;
- ``BUILDING_NERF_DIR`` (``data_synthetic/building_nerf/``): the building in the course SfM
  format, 30 views over 70 degrees, 320 x 240, lightly distorted.
"""

from __future__ import annotations

from pathlib import Path

BUNDLED_DIR = Path(__file__).parent / "building"
NERF_SCENE_DIR = Path(__file__).parent / "nerf_scene"
SCNERF_FORWARD_DIR = Path(__file__).parent / "scnerf_forward"
SCNERF_OBJECT_DIR = Path(__file__).parent / "scnerf_object"
BUILDING_NERF_DIR = Path(__file__).parent / "building_nerf"

__all__ = [
    "BUILDING_NERF_DIR",
    "BUNDLED_DIR",
    "NERF_SCENE_DIR",
    "SCNERF_FORWARD_DIR",
    "SCNERF_OBJECT_DIR",
    "write_bundled",
]


def write_bundled(out_dir) -> list[Path]:
    """Write the bundled datasets with their default parameters under ``out_dir``.

    Writes ``out_dir / "building"``, ``"nerf_scene"``, ``"scnerf_forward"``,
    ``"scnerf_object"`` and ``"building_nerf"`` and returns those five folders, in that
    order. ``write_bundled(BUNDLED_DIR.parent)`` refreshes the bundled copies.
    """
    from .building import write_building  # imported here: cv2 only loads when needed
    from .nerf_scene import write_nerf_scene
    from .scnerf_scenes import write_building_nerf, write_scnerf_forward, write_scnerf_object

    out_dir = Path(out_dir)
    return [
        write_building(out_dir / "building"),
        write_nerf_scene(out_dir / "nerf_scene"),
        write_scnerf_forward(out_dir / "scnerf_forward"),
        write_scnerf_object(out_dir / "scnerf_object"),
        write_building_nerf(out_dir / "building_nerf"),
    ]
