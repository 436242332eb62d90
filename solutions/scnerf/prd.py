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
    # BEGIN SOLUTION
    o_a = _rays(o_a, "o_a")
    d_a, o_b, d_b = (
        _rays(v, n, len(o_a), o_a) for v, n in ((d_a, "d_a"), (o_b, "o_b"), (d_b, "d_b"))
    )
    a = (d_a * d_a).sum(-1)
    c = (d_b * d_b).sum(-1)
    if bool((a == 0).any()) or bool((c == 0).any()):
        raise ValueError("d_a and d_b must not hold zero directions")
    b = (d_a * d_b).sum(-1)
    w = o_a - o_b
    d = (d_a * w).sum(-1)
    e = (d_b * w).sum(-1)
    denominator = torch.clamp(a * c - b * b, min=PARALLEL_EPS * a * c)
    t_a = (b * e - c * d) / denominator
    t_b = (a * e - b * d) / denominator
    return o_a + t_a[:, None] * d_a, o_b + t_b[:, None] * d_b, t_a, t_b
    # END SOLUTION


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
    # BEGIN SOLUTION
    o_a, d_a = camera(idx_a, p_a)
    o_b, d_b = camera(idx_b, p_b)
    x_a, x_b, t_a, t_b = closest_points_between_rays(o_a, d_a, o_b, d_b)
    p_a = check_tensor(p_a, "p_a", (len(o_a), 2), dtype=o_a.dtype).to(o_a.device)
    p_b = check_tensor(p_b, "p_b", (len(o_b), 2), dtype=o_b.dtype).to(o_b.device)
    # Both projections in one call (pi_A of x_B, then pi_B of x_A): half the small steps.
    n = len(p_a)

    def index(i):  # an int, or a tensor the camera has accepted, as (n,) longs
        if isinstance(i, torch.Tensor) and i.ndim == 1:
            return i.to(device=x_a.device, dtype=torch.long)
        return torch.full((n,), int(i), dtype=torch.long, device=x_a.device)

    both = camera.project(torch.cat([x_b, x_a]), torch.cat([index(idx_a), index(idx_b)]))
    error_a = torch.linalg.vector_norm(both[:n] - p_a, dim=-1)
    error_b = torch.linalg.vector_norm(both[n:] - p_b, dim=-1)
    distance = 0.5 * (error_a + error_b)
    valid = (t_a > 0) & (t_b > 0) & torch.isfinite(distance)
    return torch.where(valid, distance, torch.full_like(distance, float("nan")))
    # END SOLUTION


def _rays(value, name: str, count: int | None = None, like: torch.Tensor | None = None):
    dtype = (
        like.dtype
        if like is not None
        else (torch.float64 if getattr(value, "dtype", None) == torch.float64 else None)
    )
    tensor = check_tensor(value, name, (count, 3), dtype=dtype)
    return tensor if like is None else tensor.to(like.device)
