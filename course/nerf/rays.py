"""Module 9 (part 1): the rays of a pinhole camera.

A NeRF renders a pixel by marching along the ray that leaves the camera centre through
that pixel. This module builds those rays for every pixel of an image.

Conventions (the Blender/OpenGL camera of the NeRF datasets): ``c2w`` is the 4x4
camera-to-world matrix; the camera looks down its -z axis, +y is up and +x to the right.
Pixel (column i, row j) covers [i, i + 1] x [j, j + 1] in the frame of ``K``, so its ray
passes through its centre (i + 0.5, j + 0.5). Rows grow downwards in the image but +y is
up in the camera, hence the minus sign on y below. Tensors are torch ``float32``.
``course.provided.geometry.opengl_to_opencv`` converts a pose to OpenCV's camera (+z
forward, +y down) and back.

Reference: B. Mildenhall et al., "NeRF: Representing Scenes as Neural Radiance Fields for
View Synthesis", ECCV 2020, sec. 4 (the ray r(t) = o + t d).
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/nerf/rays.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import torch

from course.provided.checks import check_positive_int, check_tensor


def get_rays(H: int, W: int, K, c2w) -> tuple[torch.Tensor, torch.Tensor]:
    """The ray through the centre of every pixel of an H x W image.

    For pixel (column i, row j), with ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, the
    direction in the camera frame is ``(x, -y, -1)`` where ``y = (j + 0.5 - cy) / fy`` and
    ``x = (i + 0.5 - cx - s y) / fx``; it is rotated into the world by ``c2w[:3, :3]``.

    Args:
        H, W: the image height (rows) and width (columns), positive integers.
        K: (3, 3) intrinsic matrix.
        c2w: (4, 4) (or (3, 4)) camera-to-world matrix, OpenGL camera.

    Returns:
        ``(rays_o, rays_d)``, each (H, W, 3) float32 on the device of ``c2w``:
        ``rays_o[j, i]`` the camera centre ``c2w[:3, 3]`` (repeated for every pixel) and
        ``rays_d[j, i]`` the world direction, *not* normalised: its camera-frame z is -1,
        so the ray parameter t is the depth along the viewing axis (as the original NeRF).

    Raises:
        ValueError: if H or W is not a positive integer, K is not (3, 3), c2w is not
        (4, 4) or (3, 4), or either holds NaN.
    """
    # Hint: torch.meshgrid(..., indexing="xy") gives (H, W) grids of columns and rows;
    # the world direction of a camera-frame direction v is R v, i.e. v @ R.T for rows v.
    raise NotImplementedError("get_rays in course/nerf/rays.py is not implemented yet")
