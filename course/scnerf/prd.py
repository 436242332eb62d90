"""Module 13 (part 1): the projected ray distance, a geometric loss on the camera.

The photometric loss of a NeRF says little about the camera where the images are flat,
and the network can bend its geometry to hide a wrong focal length. Correspondences do
not lie: if pixel ``p_A`` of image A and pixel ``p_B`` of image B see the same point, their
rays must meet there. SCNeRF measures how far they miss *in pixels*: take the closest
points ``x_A`` on ray A and ``x_B`` on ray B, project ``x_B`` into image A and ``x_A``
into image B, and average the distances to the observed pixels,

    d = (|pi_A(x_B) - p_A| + |pi_B(x_A) - p_B|) / 2.

With the true camera and exact correspondences the rays intersect and ``d = 0``; a camera
error makes them skew and ``d`` grows with it. The distance is in pixels, like a
reprojection error, so one threshold suits every scene scale. It is defined only where
both closest points lie in front of their cameras (``t > 0``): elsewhere the rays "meet"
behind a camera, which no real correspondence does.

Reference: Y. Jeong et al., "Self-Calibrating Neural Radiance Fields", ICCV 2021, sec. 4.1
(eq. 10-12).
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/scnerf/prd.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import torch

from course.provided.checks import check_tensor

# Rays whose directions are closer to parallel than this (sin^2 of the angle) are treated
# as parallel: their closest points are taken at the ray origins' projection instead of
# dividing by nearly zero.
PARALLEL_EPS = 1e-12


def closest_points_between_rays(o_a, d_a, o_b, d_b):
    """The closest points of the lines ``o_a + t_a d_a`` and ``o_b + t_b d_b``.

    Minimising ``|o_a + t_a d_a - o_b - t_b d_b|^2`` gives two linear equations; with
    ``w = o_a - o_b``, ``a = d_a.d_a``, ``b = d_a.d_b``, ``c = d_b.d_b``, ``d = d_a.w``,
    ``e = d_b.w`` and ``D = a c - b^2``::

        t_a = (b e - c d) / D,    t_b = (a e - b d) / D.

    ``D`` vanishes for parallel rays (every point is then as close as any other); it is
    clamped to ``PARALLEL_EPS a c`` so that near-parallel rays give finite points, never
    NaN. The directions need not be unit vectors (``t`` is in their units).

    Args:
        o_a, d_a, o_b, d_b: (N, 3) origins and directions of the two rays of each pair.

    Returns:
        ``(x_a, x_b, t_a, t_b)``: (N, 3) the closest point on each ray and (N,) their ray
        parameters, differentiable in the inputs.

    Raises:
        ValueError: on wrong shapes, NaN, or a zero direction.
    """
    # Hint: D = |d_a|^2 |d_b|^2 sin^2(angle) >= 0; clamp it with torch.clamp(min=...).
    raise NotImplementedError("closest_points_between_rays in course/scnerf/prd.py is not implemented yet")


def projected_ray_distance(camera, idx_a, idx_b, p_a, p_b) -> torch.Tensor:
    """The projected ray distance of correspondences ``p_a`` (image ``idx_a``) <-> ``p_b``.

    Args:
        camera: a ``SelfCalibratingCamera`` (module 12): ``camera(idx, pixels)`` gives the
            rays, ``camera.project(points, idx)`` the pixels.
        idx_a, idx_b: int or integer tensors (N,): the image of each side.
        p_a, p_b: (N, 2) pixel coordinates (frame of ``K``, centres at i + 0.5).

    Returns:
        (N,) ``(|pi_A(x_B) - p_A| + |pi_B(x_A) - p_B|) / 2`` in pixels, differentiable in
        every camera parameter; NaN where ``t_a <= 0`` or ``t_b <= 0`` (the distance is
        not defined there: mask with ``torch.isfinite``).

    Raises:
        ValueError: on wrong shapes, NaN or bad indices (from the camera).
    """
    raise NotImplementedError("projected_ray_distance in course/scnerf/prd.py is not implemented yet")


def _rays(value, name: str, count: int | None = None, like: torch.Tensor | None = None):
    dtype = (
        like.dtype
        if like is not None
        else (torch.float64 if getattr(value, "dtype", None) == torch.float64 else None)
    )
    tensor = check_tensor(value, name, (count, 3), dtype=dtype)
    return tensor if like is None else tensor.to(like.device)
