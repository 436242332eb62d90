"""Data in and out: dataset readers and writers, model formats, features.

- ``sfm_dataset``: the course SfM format (``calibration.txt``, ``matching*.txt``);
- ``sfm_truth``: its ``ground_truth.json``;
- ``blender``: Blender/NeRF datasets (``transforms_*.json``), images read as RGBA;
- ``colmap_io``: COLMAP's text model and ``.ply`` point clouds;
- ``nerf_export``: an SfM result written as a NeRF dataset;
- ``features``: SIFT, matching and tracks from images (``course sfm --from-images``);
- ``correspondences``: the self-calibrating trainer's pixel pairs.

The formats are described in ``docs/formats.md``.
"""
