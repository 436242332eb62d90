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
    # BEGIN SOLUTION
    H = check_positive_int(H, "H")
    W = check_positive_int(W, "W")
    c2w = torch.as_tensor(c2w) if not isinstance(c2w, torch.Tensor) else c2w
    if tuple(c2w.shape) not in ((4, 4), (3, 4)):
        raise ValueError(f"c2w must have shape (4, 4) or (3, 4), got {tuple(c2w.shape)}")
    c2w = check_tensor(c2w, "c2w", tuple(c2w.shape))
    K = check_tensor(K, "K", (3, 3)).to(c2w.device)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    if float(fx) == 0.0 or float(fy) == 0.0:
        raise ValueError("K: the focal lengths K[0, 0] and K[1, 1] must not be 0")
    columns = torch.arange(W, dtype=torch.float32, device=c2w.device) + 0.5
    rows = torch.arange(H, dtype=torch.float32, device=c2w.device) + 0.5
    u, v = torch.meshgrid(columns, rows, indexing="xy")  # each (H, W)
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    directions = torch.stack([x, -y, -torch.ones_like(x)], dim=-1)  # camera frame, (H, W, 3)
    rays_d = directions @ c2w[:3, :3].T
    rays_o = c2w[:3, 3].expand(H, W, 3).contiguous()
    return rays_o, rays_d
    # END SOLUTION
