"""Module 12: a differentiable camera whose every parameter can be learned.

A NeRF trusts its camera: if the focal length is 9% off or the lens bends straight lines,
the rays it marches miss the surfaces they should see, and the best the network can do is
blur. The self-calibrating NeRF (SCNeRF) makes the camera itself a set of parameters that
the photometric loss (and, in module 13, a geometric loss) trains with the scene.

The camera model, from the pixel to the ray (SCNeRF, sec. 3):

1. intrinsics ``K = K0 + dK`` (``dK`` on fx, fy, cx, cy): the pixel ``(u, v)`` gives the
   normalised coordinates ``n = ((u - cx - s y) / fx, y)`` with ``y = (v - cy) / fy``;
2. radial distortion ``k = k0 + dk``: ``n_u = n (1 + k1 r^2 + k2 r^4)``, ``r^2 = |n|^2``
   (:func:`undistort_normalized`). This goes from the pixel to the ray, so *barrel*
   distortion (straight lines bowed outwards, the usual wide-angle lens) has ``k1 > 0``:
   a pixel near the border sees a ray further out than a pinhole would. OpenCV's model
   goes the other way (ray to pixel), where barrel distortion has ``k1 < 0``;
3. the camera-frame ray ``d_c = (n_u.x, -n_u.y, -1)`` (OpenGL camera: -z forward, +y up)
   plus the generic per-pixel offsets ``d_c += delta_d(u, v)`` and origin
   ``o_c = delta_o(u, v)``: each a 3-vector field stored on a coarse ``G x G`` grid over
   the image and upsampled bilinearly, which can absorb what the radial model cannot;
4. the pose: ``c2w = [R0 @ R(a_identity + da) | t0 + dt]`` per image, with the rotation
   residual ``da`` in the continuous 6D representation (:func:`rotation_6d_to_matrix`);
   ``rays_o = R o_c + t``, ``rays_d = R d_c``.

Every residual starts at zero, so at construction the camera is exactly the initial one.
Pixels are continuous coordinates in the frame of ``K``: the centre of pixel column i,
row j is (i + 0.5, j + 0.5), as in module 9. ``rays_d`` is not normalised (camera-frame
z = -1 before the offsets), so t along a ray is the depth.

References: Y. Jeong et al., "Self-Calibrating Neural Radiance Fields", ICCV 2021, sec. 3
(the camera model) and 4.2; Y. Zhou et al., "On the Continuity of Rotation
Representations in Neural Networks", CVPR 2019 (the 6D representation, sec. 4, eq. 15).
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/scnerf/camera.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from course.provided.checks import check_positive_int, check_tensor

# The 6D vector of the identity rotation: a1 = e_x, a2 = e_y.
IDENTITY_6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
# Newton steps that invert the radial factor in `project` (quadratic convergence: 8 steps
# reach float64 precision for any distortion that keeps the radial map increasing).
NEWTON_STEPS = 8
# Fixed-point steps that undo the ray offsets in `project` (exact when they are zero).
OFFSET_STEPS = 6
OFFSET_TOLERANCE = 1e-4  # pixels: the fixed point stops once a step moves no pixel more
# Names of the parameter groups, as `SelfCalibratingCamera.parameter_groups` returns them.
PARAMETER_GROUPS = ("intrinsics", "extrinsics", "distortion", "ray_offsets")


def rotation_6d_to_matrix(a) -> torch.Tensor:
    """The rotation matrix of a 6D vector, by Gram-Schmidt (Zhou et al. 2019, eq. 15).

    ``b1 = N(a1)``, ``b2 = N(a2 - (b1 . a2) b1)``, ``b3 = b1 x b2``, where ``N``
    normalises to unit length; ``b1, b2, b3`` are the *columns* of ``R``. So ``R`` is
    orthonormal with det +1 for any ``a1, a2`` that are not parallel, its first column
    points along ``a1``, and ``a = (1, 0, 0, 0, 1, 0)`` gives the identity.

    Args:
        a: (..., 6): ``a1 = a[..., :3]`` and ``a2 = a[..., 3:]``.

    Returns:
        (..., 3, 3) rotation matrices, differentiable in ``a``, in the dtype of ``a``
        (float32 for anything but a float64 tensor).

    Raises:
        ValueError: if the last axis is not 6 or ``a`` holds NaN.
    """
    # Hint: torch.nn.functional.normalize, torch.linalg.cross, torch.stack(..., dim=-1)
    # (dim=-1 stacks columns; dim=-2 would stack rows and give R^T).
    raise NotImplementedError("rotation_6d_to_matrix in course/scnerf/camera.py is not implemented yet")


def undistort_normalized(n, k) -> torch.Tensor:
    """Radial distortion from the pixel to the ray: ``n (1 + k1 r^2 + k2 r^4)``.

    ``n`` are *normalised* image coordinates (``(u - cx) / fx``, ...: dimensionless, 0 on
    the optical axis), never pixels: the coefficients of a lens do not depend on the
    image's resolution only in these units.

    Args:
        n: (N, 2) normalised coordinates of pixels.
        k: (2,) the coefficients ``(k1, k2)``.

    Returns:
        (N, 2) the normalised coordinates of the rays, ``n * (1 + k1 r^2 + k2 r^4)`` with
        ``r^2 = n_x^2 + n_y^2``; differentiable in ``n`` and ``k``.

    Raises:
        ValueError: on wrong shapes or NaN.
    """
    raise NotImplementedError("undistort_normalized in course/scnerf/camera.py is not implemented yet")


def distort_normalized(n_u, k) -> torch.Tensor:
    """The inverse of :func:`undistort_normalized`: the pixel's ``n`` of a ray's ``n_u``.

    Writes ``n = s n_u`` and solves ``s (1 + k1 s^2 r_u^2 + k2 s^4 r_u^4) = 1`` for the
    scale ``s`` with ``NEWTON_STEPS`` Newton steps from ``s = 1`` (no division by
    ``r_u``, so the optical axis needs no special case).

    Args:
        n_u: (N, 2) normalised coordinates of rays.
        k: (2,) the coefficients ``(k1, k2)``.

    Returns:
        (N, 2) ``n`` with ``undistort_normalized(n, k) == n_u``, differentiable.

    Raises:
        ValueError: on wrong shapes or NaN.
    """
    # Hint: g(s) = s + k1 r^2 s^3 + k2 r^4 s^5 - 1 and g'(s) = 1 + 3 k1 r^2 s^2 + 5 k2 r^4 s^4.
    raise NotImplementedError("distort_normalized in course/scnerf/camera.py is not implemented yet")


class SelfCalibratingCamera(nn.Module):
    """One pinhole camera with radial distortion and ray offsets, seen from N poses.

    ``SelfCalibratingCamera(height, width, K, c2w, distortion=(0.0, 0.0), grid_size=10)``

    Args:
        height, width: the image size in pixels (positive integers).
        K: (3, 3) the initial intrinsics, in the frame where pixel centres are at
            (i + 0.5, j + 0.5).
        c2w: (N, 4, 4) (or (N, 3, 4)) the initial camera-to-world matrices, OpenGL camera.
        distortion: the initial ``(k1, k2)``.
        grid_size: G, the side of the coarse grids of the ray offsets (G >= 2): entry
            ``[:, b, a]`` (row b, column a) sits at ``(u, v) = (a W / (G - 1), b H / (G - 1))``.

    Learnable parameters, all zero at construction (see ``parameter_groups``):

    - ``intrinsics_residual`` (4,): ``dfx, dfy, dcx, dcy`` in pixels;
    - ``rotation_residual`` (N, 6): the 6D residual ``da`` of each image;
    - ``translation_residual`` (N, 3): ``dt`` of each image, in world units;
    - ``distortion_residual`` (2,): ``dk1, dk2``;
    - ``ray_origin_offset`` and ``ray_direction_offset`` (3, G, G): the camera-frame
      offset fields of the ray origin and direction.

    The initial values are buffers (``K0`` (3, 3), ``R0`` (N, 3, 3), ``t0`` (N, 3),
    ``k0`` (2,)); ``camera.double()`` turns everything to float64 (for gradcheck).

    Raises:
        ValueError: on wrong shapes, NaN, a zero focal length or a rotation in ``c2w``
        that is not orthonormal.
    """

    def __init__(self, height, width, K, c2w, distortion=(0.0, 0.0), grid_size=10):
        super().__init__()
        self.height = check_positive_int(height, "height")
        self.width = check_positive_int(width, "width")
        self.grid_size = check_positive_int(grid_size, "grid_size", minimum=2)
        K = check_tensor(K, "K", (3, 3), dtype=torch.float64)
        if float(K[0, 0]) == 0.0 or float(K[1, 1]) == 0.0:
            raise ValueError("K: the focal lengths K[0, 0] and K[1, 1] must not be 0")
        c2w = check_tensor(c2w, "c2w", (None, None, 4), dtype=torch.float64)
        if c2w.shape[1] not in (3, 4) or len(c2w) == 0:
            raise ValueError(f"c2w must have shape (N, 4, 4) or (N, 3, 4), got {tuple(c2w.shape)}")
        R0 = c2w[:, :3, :3]
        eye = torch.eye(3, dtype=R0.dtype).expand_as(R0)
        if not torch.allclose(R0.transpose(-1, -2) @ R0, eye, atol=1e-4):
            raise ValueError("c2w: the rotation part of every matrix must be orthonormal")
        k0 = check_tensor(distortion, "distortion", (2,), dtype=torch.float64)
        dtype = torch.float32
        self.register_buffer("K0", K.to(dtype))
        self.register_buffer("R0", R0.to(dtype))
        self.register_buffer("t0", c2w[:, :3, 3].to(dtype))
        self.register_buffer("k0", k0.to(dtype))
        self.register_buffer("identity_6d", torch.tensor(IDENTITY_6D, dtype=dtype))
        raise NotImplementedError("SelfCalibratingCamera.__init__ in course/scnerf/camera.py is not implemented yet")

    @property
    def n_images(self) -> int:
        return len(self.R0)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """The learnable parameters by group, in the order of ``PARAMETER_GROUPS``."""
        return {
            "intrinsics": [self.intrinsics_residual],
            "extrinsics": [self.rotation_residual, self.translation_residual],
            "distortion": [self.distortion_residual],
            "ray_offsets": [self.ray_origin_offset, self.ray_direction_offset],
        }

    def intrinsics(self) -> torch.Tensor:
        """The current ``K = K0 + dK`` (3, 3)."""
        raise NotImplementedError("SelfCalibratingCamera.intrinsics in course/scnerf/camera.py is not implemented yet")

    def distortion(self) -> torch.Tensor:
        """The current ``(k1, k2) = k0 + dk`` (2,)."""
        raise NotImplementedError("SelfCalibratingCamera.distortion in course/scnerf/camera.py is not implemented yet")

    def c2w(self, image_idx=None) -> torch.Tensor:
        """The current camera-to-world matrices (M, 4, 4) of ``image_idx`` (default all)."""
        raise NotImplementedError("SelfCalibratingCamera.c2w in course/scnerf/camera.py is not implemented yet")

    def forward(self, image_idx, pixels) -> tuple[torch.Tensor, torch.Tensor]:
        """The world rays through ``pixels`` of the images ``image_idx``.

        Args:
            image_idx: an int (every pixel in that image) or an integer tensor (M,).
            pixels: (M, 2) continuous pixel coordinates ``(u, v)`` in the frame of ``K``
                (pixel centres at i + 0.5).

        Returns:
            ``(rays_o, rays_d)``, each (M, 3) in the camera's dtype, differentiable in every
            parameter: ``rays_o = R delta_o + t`` and ``rays_d = R ((n_u.x, -n_u.y, -1) +
            delta_d)``, not normalised.

        Raises:
            ValueError: on wrong shapes, NaN, or an index outside [0, N).
        """
        # Hint: the order is pixel -> K -> distortion -> camera frame (+ offsets) -> world;
        # `_offsets(pixels)` samples the two offset grids at the pixels.
        raise NotImplementedError("SelfCalibratingCamera.forward in course/scnerf/camera.py is not implemented yet")

    def project(self, points, image_idx) -> torch.Tensor:
        """The pixels of world ``points`` in the images ``image_idx``: ``forward`` undone.

        The point is taken into the camera frame (``R^T (X - t)``), divided by its depth
        and distorted with :func:`distort_normalized`, then taken through ``K``. With
        ray offsets this is a fixed point (the offsets depend on the pixel being sought):
        up to ``OFFSET_STEPS`` steps of "subtract the offsets at the current pixel,
        project again", stopping once no pixel moves more than ``OFFSET_TOLERANCE``:
        exact when the offsets are zero (two passes) and converging when they vary slowly.

        Args:
            points: (M, 3) world points.
            image_idx: an int or an integer tensor (M,).

        Returns:
            (M, 2) pixel coordinates in the frame of ``K`` such that the ray
            ``forward(image_idx, pixels)`` passes through the point; NaN for a point at
            or behind the camera (z-depth <= 0). Differentiable in every parameter.

        Raises:
            ValueError: on wrong shapes, NaN, or an index outside [0, N).
        """
        raise NotImplementedError("SelfCalibratingCamera.project in course/scnerf/camera.py is not implemented yet")

    # Provided helpers -------------------------------------------------------------------

    def _offsets(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both offset grids sampled bilinearly at ``pixels`` (M, 2): two (M, 3) tensors.

        The grids span the image, [0, W] x [0, H] (``align_corners=True``); outside it
        the border value is kept.
        """
        scale = pixels.new_tensor([2.0 / self.width, 2.0 / self.height])
        where = (pixels * scale - 1.0).view(1, 1, -1, 2)  # grid_sample's [-1, 1] frame
        grids = torch.cat([self.ray_origin_offset, self.ray_direction_offset])[None]
        sampled = F.grid_sample(
            grids.to(pixels), where, mode="bilinear", padding_mode="border", align_corners=True
        )[0, :, 0, :]  # (6, M)
        return sampled[:3].T, sampled[3:].T

    def _pixels(self, pixels) -> torch.Tensor:
        return _floats(pixels, "pixels", (None, 2), like=self.K0)

    def _indices(self, image_idx, count: int | None) -> torch.Tensor:
        """``image_idx`` as a long tensor of ``count`` indices (all images when None)."""
        n = self.n_images
        if image_idx is None:
            return torch.arange(n, device=self.K0.device)
        if isinstance(image_idx, bool):
            raise ValueError("image_idx must be an int or an integer tensor, got bool")
        if isinstance(image_idx, int) or (
            isinstance(image_idx, torch.Tensor) and image_idx.ndim == 0
        ):
            idx = torch.full((count if count is not None else 1,), int(image_idx))
        else:
            idx = torch.as_tensor(image_idx)
            if idx.dtype.is_floating_point or idx.dtype == torch.bool or idx.ndim != 1:
                raise ValueError(
                    f"image_idx must be an int or a 1-D integer tensor, got {idx.dtype} "
                    f"of shape {tuple(idx.shape)}"
                )
            if count is not None and len(idx) != count:
                raise ValueError(f"image_idx has {len(idx)} entries for {count} pixels/points")
        if len(idx) and (int(idx.min()) < 0 or int(idx.max()) >= n):
            raise ValueError(f"image_idx must be in [0, {n}), got {idx.min()}..{idx.max()}")
        return idx.to(device=self.K0.device, dtype=torch.long)


def _floats(value, name: str, shape, like: torch.Tensor | None = None) -> torch.Tensor:
    """``value`` as a checked tensor: float64 stays float64, all else becomes float32.

    ``shape`` may start with ``...`` (any leading axes); ``like`` gives the dtype and
    device to match (the camera's, so that ``camera.double()`` works end to end).
    """
    if shape and shape[0] is Ellipsis:
        tail = tuple(shape[1:])
        dims = getattr(value, "ndim", None)
        if dims is None:
            import numpy as np

            dims = np.ndim(value)
        shape = (None,) * max(dims - len(tail), 0) + tail
    if like is not None:
        dtype = like.dtype
    elif isinstance(value, torch.Tensor) and value.dtype == torch.float64:
        dtype = torch.float64
    else:
        dtype = torch.float32
    tensor = check_tensor(value, name, shape, dtype=dtype)
    return tensor if like is None else tensor.to(like.device)
