"""Scores against ground truth: similarity alignment, pose and camera errors, bounds.

- ``alignment``: an SfM reconstruction (poses ``(C, R)``) against the truth;
- ``calibration``: a learned NeRF camera (poses ``c2w``) against the truth;
- ``calibration_bound``: what a bundle adjustment could know of that camera.
"""
