"""Synthetic datasets for the self-calibrating NeRF (modules 12 and 13), with a known camera.

Three datasets whose true camera (intrinsics, radial distortion, poses) is known, so that a
self-calibrating NeRF can be scored against the truth:

- ``scnerf_forward``: a forward-facing scene in the spirit of LLFF: a textured back wall
  8 units away, a tiled floor, and textured boxes, spheres and a panel between 2.5 and 8
  units, seen by 24 cameras on a jittered 6 x 4 planar grid (1.5 x 0.6 units) that all
  look forward, their rotations within 2.4 degrees of each other. This geometry leaves the
  focal length and the depth nearly interchangeable (the focal-depth ambiguity), on
  purpose. 20 train and 4 test views (grid positions 2, 10, 13 and 21, row-major from the
  top left).
- ``scnerf_object``: an object-centric scene in the spirit of NeRF++ / Blender: textured
  boxes and spheres on the floor of a closed, textured room (10 x 10 x 5 units), filling
  most of the frame, seen by 30 cameras about 3.8 units from the objects, on an arc of 150
  degrees at two elevations (12 and 30 degrees), all looking at the objects. 24 train and
  6 test views (on each ring, azimuth indices 2, 7, 12 and 3, 8, 13 of 15).
- ``building_nerf``: the procedural building of ``data_synthetic.building`` in the course
  SfM format, 30 views over 70 degrees at 320 x 240, lightly distorted (see
  ``write_building_nerf``).

Every pixel of the first two is opaque and textured: every ray hits a surface (asserted
while rendering), so there is no background to composite.

The camera (exact; module 12's model)
-------------------------------------
Blender/OpenGL camera: ``c2w`` is camera-to-world 4 x 4, the camera looks down its -z axis
with +y up. Pixel coordinates ``(u, v)`` are continuous in the frame of ``K``, where the
centre of pixel column i, row j is ``(i + 0.5, j + 0.5)``. The ray through ``(u, v)``::

    n = ((u - cx) / fx, (v - cy) / fy),   r^2 = n.n
    n_u = n (1 + k1 r^2 + k2 r^4)
    direction = c2w[:3, :3] @ (n_u[0], -n_u[1], -1),   origin = c2w[:3, 3]

so the ray parameter ``t`` of a hit is its z-depth (``pixel_rays``). With this pixel -> ray
convention barrel distortion is ``k1 > 0``: a pixel near the border sees a ray further out.
Projection (``project_points``) inverts the radial factor, ``rho (1 + k1 rho^2 + k2 rho^4)
= |n_u|``, by Newton's method (``course.provided.geometry.invert_radial``; increasing for
k1, k2 >= 0, so one root). The true camera of a W x H dataset, with ``s = W / 128``::

    fx = 112 s, fy = 111 s      (horizontal field of view 59.5 degrees)
    cx = W / 2 + 3.5 s, cy = H / 2 - 2.5 s        (the principal point off the centre)
    k1 = 0.08, k2 = 0.01        (barrel; at 128 x 96 the image corners are displaced
                                 2.9 to 4.1 px from where a pinhole camera puts them)

Rendering: every pixel averages ``samples x samples`` rays (default 4 x 4) through the
points ``(i + (a + 0.5) / samples, j + (b + 0.5) / samples)``, cast exactly with the
distorted model above; each ray takes the colour of its nearest hit (closed-form
intersection with rectangles, the faces of boxes, and spheres). Shading is Lambertian::

    colour = albedo * (AMBIENT + (1 - AMBIENT) * max(n.l, 0))

with one directional light ``l`` (no shadows), so the images do not depend on the viewing
direction. Albedos are procedural texture images generated from the seed (one random
stream per surface): "leaves" (dead leaves: overlapping ellipses of power-law sizes in
colours around a hue, as natural images have edges and corners at every scale), "tiles"
and "bricks" (blocks with a random tone each, stains and grime), all multiplied by
multi-scale noise, so that SIFT finds many distinct features (about 180 to 300 per view at
128 x 96) and a NeRF has detail to fit. Rectangles look their texture up bilinearly at the
hit's rectangle coordinates (``data_synthetic.building.Plane``); spheres blend three
planar projections of their own textures (triplanar mapping, weights ``|n_i|^4``).

Files of a self-calibration folder (the course's "self-calibration dataset")
-----------------------------------------------------------------------------
``transforms_train.json``, ``transforms_test.json``: the initial camera, what a user would
have from COLMAP::

    {"camera_angle_x": 2 atan(w / (2 fl_x)), "fl_x": 1.09 fx, "fl_y": 1.09 fy,
     "cx": w / 2, "cy": h / 2, "k1": 0.0, "k2": 0.0, "w": W, "h": H, "near": ..., "far": ...,
     "frames": [{"file_path": "./train/r_0", "transform_matrix": [[4 rows of 4]]}, ...]}

The focal is 9 % too long on both axes, the principal point at the image centre, no
distortion; each frame's ``transform_matrix`` is its true c2w perturbed (seeded, per frame,
train first, then test) by a rotation of 1 to 2 degrees about a random axis through the
camera centre (``R' = dR R``) and a shift of 0.75 to 1.25 % of the camera-to-scene
distance (5 units forward, the distance to the look-at point for the object) in a random
direction.

``ground_truth.json``: the same layout with the true camera, ``camera_angle_x, fl_x,
fl_y, cx, cy, k1, k2, w, h, near, far``, ``distortion_model`` (text) and ``frames`` for the
train and then the test views, each ``{"file_path", "split", "transform_matrix"}`` (true).

``train/r_K.png``, ``test/r_K.png``: 8-bit RGB. ``test/r_K_depth.npy``: float32 (H, W),
the z-depth of the nearest hit of the (distorted) ray through the pixel's centre, which is
also that ray's parameter ``t``. ``scene.json``: the primitives with their textures'
parameters, the light, the true and initial camera, the view layout, the perturbation,
seed, size and samples.

Primitives in ``scene.json`` (world units; the forward scene has world y up, the object
scene world z up): ``rectangle`` {center, e1, e2, width, height}, the points ``center + a
e1 + b e2`` with ``|a| <= width / 2``, ``|b| <= height / 2``, front normal ``e1 x e2``;
``box`` {center, half_size, axes, no_bottom, inward}, ``axes`` the box-to-world rotation
(its columns are the box's axes), drawn as its face rectangles (without the one facing
down when ``no_bottom``, facing in for the room); ``sphere`` {center, radius}. Each has a
``texture`` {kind, ppm (texels per unit), hue (degrees), and ``radii``, ``saturation``,
``off_hue`` for "leaves" or ``block`` (w, h) for "tiles" and "bricks"}, the room one
texture per face (``+x`` ... ``-z``); the seed and the primitive's index choose its
random stream.

``near`` and ``far`` (the same in all three JSON files; forward 2 and 9, object 1.2 and 11.5)
bound every hit of every rendered ray (asserted while rendering). Matrices are rounded to
12 decimals before anything is rendered from them, so the files describe the images
exactly. The generators are deterministic: a regeneration gives the same files (PNG
pixels; the other files byte for byte).

Public API
----------
``write_scnerf_forward(out_dir, size=(128, 96), samples=4, seed=FORWARD_SEED) -> Path``
``write_scnerf_object(out_dir, size=(128, 96), samples=4, seed=OBJECT_SEED) -> Path``
``write_building_nerf(out_dir) -> Path``               the building in the SfM format
``true_intrinsics(width, height, camera=None) -> (K (3, 3), (k1, k2))``
``pixel_rays(K, k, c2w, uv) -> (origins (N, 3), directions (N, 3))``
``project_points(K, k, c2w, X) -> (uv (N, 2), z_depth (N,))``
``forward_scene(seed)``, ``object_scene(seed)``, ``load_scene(folder) -> Scene``
``cast(scene, origin, directions) -> dict(t, surface, a, b)``
``render_view(scene, K, k, c2w, width, height, samples=4) -> (H, W, 3) uint8``
``render_depth(scene, K, k, c2w, width, height) -> (H, W) float32``
``true_camera(folder) -> dict(K, k, c2w_train, c2w_test, height, width)``
``exact_correspondences(folder, n_points=300, seed=0) -> dict(X, uv, visible, source)``
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from course.provided.geometry import apply_radial, invert_radial, look_at, opencv_to_opengl

from .building import (
    Plane,
    _blobs,
    _blocks,
    _fractal,
    _json_text,
    _sample_texture,
    cast_rays,
    write_building,
)
from .nerf_scene import _hit_sphere

__all__ = [
    "BUILDING_NERF",
    "DEFAULT_SIZE",
    "DISTORTION",
    "FOCAL_ERROR",
    "FORWARD_SEED",
    "OBJECT_SEED",
    "Scene",
    "Sphere",
    "cast",
    "exact_correspondences",
    "forward_scene",
    "load_scene",
    "object_scene",
    "pixel_rays",
    "project_points",
    "render_depth",
    "render_view",
    "true_camera",
    "true_intrinsics",
    "write_building_nerf",
    "write_scnerf_forward",
    "write_scnerf_object",
]

DEFAULT_SIZE = (128, 96)  # (W, H)
MIN_SIZE = (32, 24)
# The true camera at 128 px across (scaled by W / 128).
FX_128, FY_128 = 112.0, 111.0
CX_OFFSET_128, CY_OFFSET_128 = 3.5, -2.5  # principal point minus the image centre
DISTORTION = (0.08, 0.01)  # (k1, k2), barrel in the pixel -> ray convention
# The initial camera and poses of transforms_*.json.
FOCAL_ERROR = 0.09
ROTATION_ERROR_DEG = (1.0, 2.0)
TRANSLATION_ERROR = (0.0075, 0.0125)  # fraction of the camera-to-scene distance

FORWARD_SEED = 1213
OBJECT_SEED = 1312
FORWARD_NEAR_FAR = (2.0, 9.0)
OBJECT_NEAR_FAR = (1.2, 11.5)
FORWARD_GRID = (6, 4)  # columns, rows
FORWARD_TEST = (2, 10, 13, 21)
FORWARD_DISTANCE = 5.0
OBJECT_RING_VIEWS = 15
OBJECT_ELEVATIONS_DEG = (12.0, 30.0)
OBJECT_ARC_DEG = 150.0
OBJECT_TEST = ((2, 7, 12), (3, 8, 13))  # per ring
OBJECT_TARGET = (0.0, 0.0, 0.8)
OBJECT_DISTANCE = 3.8
DISTORTION_MODEL = (
    "radial, module 12's model: a pixel (u, v), in the frame of K where the centre of pixel "
    "column i, row j is (i + 0.5, j + 0.5), has n = ((u - cx) / fx, (v - cy) / fy), "
    "r^2 = n.n, n_u = n (1 + k1 r^2 + k2 r^4) and the camera-frame ray direction "
    "(n_u[0], -n_u[1], -1) (OpenGL camera: looking down -z, +y up); k1 > 0 is barrel"
)

# The building for a NeRF: the arguments of data_synthetic.building.write_building.
BUILDING_NERF = {
    "n_views": 30,
    "image_size": (320, 240),
    "arc_deg": 70.0,
    "distortion": (0.0075, 0.001),
}


# ----------------------------------------------------------------------------- the camera


# The keys of a ``camera`` override (see ``true_intrinsics``), in units of a 128-wide image.
CAMERA_KEYS = ("fx_128", "fy_128", "cx_offset_128", "cy_offset_128", "k1", "k2")


def true_intrinsics(
    width: int, height: int, camera: dict | None = None
) -> tuple[np.ndarray, tuple[float, float]]:
    """The true ``K`` (3, 3) in the i + 0.5 frame and ``(k1, k2)`` of a W x H dataset.

    ``camera`` overrides any of ``CAMERA_KEYS`` (another lens for the same scene: the
    benchmark's unseen scenes).
    """
    defaults = dict(
        zip(CAMERA_KEYS, (FX_128, FY_128, CX_OFFSET_128, CY_OFFSET_128, *DISTORTION), strict=True)
    )
    unknown = set(camera or {}) - set(CAMERA_KEYS)
    if unknown:
        raise ValueError(f"unknown camera key(s) {sorted(unknown)}; use {CAMERA_KEYS}")
    c = {**defaults, **(camera or {})}
    s = width / 128.0
    K = np.array(
        [
            [c["fx_128"] * s, 0.0, 0.5 * width + c["cx_offset_128"] * s],
            [0.0, c["fy_128"] * s, 0.5 * height + c["cy_offset_128"] * s],
            [0.0, 0.0, 1.0],
        ]
    )
    return K, (float(c["k1"]), float(c["k2"]))


def _check_camera(K, k, c2w) -> tuple[np.ndarray, tuple[float, float], np.ndarray]:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must have positive focal lengths, got {K[0, 0]} and {K[1, 1]}")
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.shape != (2,):
        raise ValueError(f"k must have shape (2,) (k1, k2), got {k.shape}")
    c2w = np.asarray(c2w, dtype=np.float64)
    if c2w.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"c2w must have shape (4, 4) or (3, 4), got {c2w.shape}")
    return K, (float(k[0]), float(k[1])), c2w


def _points(name: str, x, width: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {x.shape}")
    return x


def pixel_rays(K, k, c2w, uv) -> tuple[np.ndarray, np.ndarray]:
    """The rays through the continuous pixel coordinates ``uv`` (N, 2) (module 12's model).

    ``K`` (3, 3) in the frame where pixel (i, j) has its centre at (i + 0.5, j + 0.5), ``k``
    the radial coefficients (k1, k2), ``c2w`` the OpenGL camera-to-world (4, 4). Returns
    the origins (N, 3) and the directions (N, 3), not normalised: camera-frame z = -1, so
    a hit's ``t`` is its z-depth. The skew ``K[0, 1]`` is not part of the model (ignored).
    """
    K, k, c2w = _check_camera(K, k, c2w)
    uv = _points("uv", uv, 2)
    n = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]], 1)
    n_u = apply_radial(n, k)
    x, y = n_u[:, 0], -n_u[:, 1]
    R = c2w[:3, :3]  # elementwise, not BLAS: the same bits on every CPU
    d = np.stack([x * R[r, 0] + y * R[r, 1] - R[r, 2] for r in range(3)], 1)
    return np.broadcast_to(c2w[:3, 3], d.shape).copy(), d


def project_points(K, k, c2w, X) -> tuple[np.ndarray, np.ndarray]:
    """World points ``X`` (N, 3) -> their pixels ``uv`` (N, 2) and z-depths (N,).

    The inverse of :func:`pixel_rays`: the point ``o + t d`` of the ray through ``uv``
    projects back to ``uv`` with z-depth ``t``. The radial factor is inverted by Newton's
    method. Points with z-depth <= 0 (behind the camera) get ``uv`` NaN.
    """
    K, k, c2w = _check_camera(K, k, c2w)
    X = _points("X", X, 3)
    p = X - c2w[:3, 3]
    R = c2w[:3, :3]
    camera = np.stack([p[:, 0] * R[0, c] + p[:, 1] * R[1, c] + p[:, 2] * R[2, c] for c in range(3)])
    z = -camera[2]
    in_front = z > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        n_u = np.stack([camera[0] / z, -camera[1] / z], 1)
    n_u[~in_front] = 0.0
    n = invert_radial(n_u, k)
    uv = np.stack([K[0, 0] * n[:, 0] + K[0, 2], K[1, 1] * n[:, 1] + K[1, 2]], 1)
    uv[~in_front] = np.nan
    return uv, z


# ----------------------------------------------------------------------------- textures


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Colours (N, 3) float32 in [0, 1] from hue (degrees), saturation and value (N,)."""
    hsv = np.stack([np.mod(h, 360.0), s, v], 1).astype(np.float32)[:, None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[:, 0]


def _leaves(rng, shape, ppm, hue, radii, saturation, off_hue, coverage=2.5) -> np.ndarray:
    """Dead leaves: ellipses of radii ``radii`` (metres, density ~ r^-3), painted in turn,
    their hues about ``hue`` (std 20 degrees; a fraction ``off_hue`` of them any hue),
    saturations uniform in ``saturation``, values in [0.2, 0.95]."""
    rows, cols = shape
    r_min, r_max = max(radii[0] * ppm, 1.0), max(radii[1] * ppm, 2.0)
    # E[r^2] of the power law on [r_min, r_max]; ellipses have 3/4 of the disc's area.
    mean_area = 0.75 * math.pi * math.log(r_max / r_min) / (0.5 * (r_min**-2 - r_max**-2))
    n = int(math.ceil(coverage * (rows + 2 * r_max) * (cols + 2 * r_max) / mean_area))
    u = rng.uniform(size=n)
    r = (r_min**-2 - u * (r_min**-2 - r_max**-2)) ** -0.5
    aspect = rng.uniform(0.5, 1.0, n)
    angle = rng.uniform(0.0, 180.0, n)
    cx = rng.uniform(-r_max, cols + r_max, n)
    cy = rng.uniform(-r_max, rows + r_max, n)
    other = rng.random(n) < off_hue
    h = np.where(other, rng.uniform(0, 360, n), hue + rng.normal(0, 20, n))
    colours = _hsv_to_rgb(h, rng.uniform(*saturation, n), rng.uniform(0.2, 0.95, n))
    colours = np.round(colours * 255).astype(np.int64)
    canvas = np.zeros((rows, cols, 3), np.uint8)
    canvas[:] = colours[0]
    shift = 4  # cv2 draws in fixed point, 1 / 2^shift of a texel
    one = 1 << shift
    for e in range(n):
        cv2.ellipse(
            canvas,
            (int(round(cx[e] * one)), int(round(cy[e] * one))),
            (int(round(r[e] * one)), int(round(r[e] * aspect[e] * one))),
            float(angle[e]),
            0.0,
            360.0,
            tuple(int(c) for c in colours[e]),
            -1,
            cv2.LINE_AA,
            shift,
        )
    return canvas.astype(np.float32) / np.float32(255)


def _texture(spec: dict, rng, width_m: float, height_m: float) -> np.ndarray:
    """The albedo image (rows, cols, 3) float32 in [0, 1] of a ``width_m x height_m`` surface."""
    ppm = float(spec["ppm"])
    shape = (max(2, int(round(height_m * ppm))), max(2, int(round(width_m * ppm))))
    kind, hue = spec["kind"], float(spec["hue"])
    if kind == "leaves":
        tex = _leaves(rng, shape, ppm, hue, spec["radii"], spec["saturation"], spec["off_hue"])
        tex = tex * (1 + 0.2 * _fractal(rng, shape, (32, 8)))[:, :, None]
    elif kind in ("tiles", "bricks"):
        w, h = spec["block"]
        base = _hsv_to_rgb(np.array([hue]), np.array([0.45]), np.array([0.7]))[0]
        mortar = _hsv_to_rgb(np.array([hue + 180]), np.array([0.2]), np.array([0.3]))[0]
        tex = _blocks(
            rng, shape, w * ppm, h * ppm, base, 0.3, 1.5, mortar, stagger=kind == "bricks"
        )
        tex = _blobs(rng, tex, 16, 0.5, 0.9)
        tex = tex * (1 + 0.3 * _fractal(rng, shape, (48, 12, 4)))[:, :, None]
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------------------- scenes


@dataclass
class Sphere:
    """A textured sphere; ``faces`` are its three triplanar projections (along x, y, z)."""

    name: str
    center: np.ndarray
    radius: float
    faces: tuple[Plane, Plane, Plane] = field(repr=False)


@dataclass
class Scene:
    """The surfaces of a scene: rectangles (box faces included) and spheres.

    Surface ids: ``0 .. len(planes) - 1`` the rectangles, then the spheres.
    """

    name: str
    seed: int
    planes: list[Plane]
    spheres: list[Sphere]
    primitives: list[dict]
    light: np.ndarray
    ambient: float
    near: float
    far: float
    world_up: tuple[float, float, float]


def _axes(yaw_deg: float, tilt_deg: float = 0.0, up: str = "z") -> list[list[float]]:
    """Box-to-world rotation (columns are the box's axes): a tilt about the box's first
    axis, then a yaw about the world's up axis (``"z"`` or ``"y"``), rounded to 12 places."""
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    ct, st = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    if up == "z":
        yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    else:
        yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    return (np.round(yaw @ tilt, 12) + 0.0).tolist()


def _shade(normal: np.ndarray, light: np.ndarray, ambient: float) -> np.ndarray:
    return ambient + (1.0 - ambient) * np.maximum(normal @ light, 0.0)


def _box_faces(prim: dict, rng, light, ambient, up: np.ndarray) -> list[Plane]:
    """The faces of a box as rectangles (outward, or inward for a room), each textured."""
    c = np.asarray(prim["center"], float)
    A = np.asarray(prim["axes"], float)
    h = np.asarray(prim["half_size"], float)
    inward = prim.get("inward", False)
    textures = prim["texture"]
    faces = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        for s in (1.0, -1.0):
            normal = s * A[:, i] * (-1.0 if inward else 1.0)
            if prim.get("no_bottom") and normal @ up < -0.999:
                continue
            a1, a2 = (j, k) if (s > 0) != inward else (k, j)
            e1, e2 = A[:, a1], A[:, a2]
            origin = c + s * h[i] * A[:, i] - h[a1] * e1 - h[a2] * e2
            label = ("+", "-")[s < 0] + "xyz"[i]
            spec = (
                textures[label]
                if isinstance(textures, dict) and "kind" not in textures
                else textures
            )
            width, height = 2 * h[a1], 2 * h[a2]
            plane = Plane(
                f"{prim['name']} {label}",
                origin,
                e1,
                e2,
                width,
                height,
                float(spec["ppm"]),
                _texture(spec, rng, width, height),
            )
            plane.shade = float(_shade(plane.normal, light, ambient))
            faces.append(plane)
    return faces


def _build(name, seed, primitives, light, ambient, near_far, up) -> Scene:
    light = np.asarray(light, float) / np.linalg.norm(light)
    up_vector = np.array([float(c == up) for c in "xyz"])
    planes, spheres = [], []
    for index, prim in enumerate(primitives):
        rng = np.random.default_rng([int(seed), index])  # one stream per primitive
        if prim["type"] == "rectangle":
            e1, e2 = np.asarray(prim["e1"], float), np.asarray(prim["e2"], float)
            w, h = float(prim["width"]), float(prim["height"])
            origin = np.asarray(prim["center"], float) - 0.5 * w * e1 - 0.5 * h * e2
            plane = Plane(
                prim["name"],
                origin,
                e1,
                e2,
                w,
                h,
                float(prim["texture"]["ppm"]),
                _texture(prim["texture"], rng, w, h),
            )
            plane.shade = float(_shade(plane.normal, light, ambient))
            planes.append(plane)
        elif prim["type"] == "box":
            planes.extend(_box_faces(prim, rng, light, ambient, up_vector))
        elif prim["type"] == "sphere":
            c, r = np.asarray(prim["center"], float), float(prim["radius"])
            eye = np.eye(3)
            faces = tuple(
                Plane(
                    f"{prim['name']} {'xyz'[i]}",
                    c - r * eye[(i + 1) % 3] - r * eye[(i + 2) % 3],
                    eye[(i + 1) % 3],
                    eye[(i + 2) % 3],
                    2 * r,
                    2 * r,
                    float(prim["texture"]["ppm"]),
                    _texture(prim["texture"], rng, 2 * r, 2 * r),
                )
                for i in range(3)
            )
            spheres.append(Sphere(prim["name"], c, r, faces))
        else:
            raise ValueError(f"unknown primitive type {prim['type']!r}")
    return Scene(
        name,
        int(seed),
        planes,
        spheres,
        [dict(p) for p in primitives],
        light,
        float(ambient),
        *near_far,
        tuple(up_vector.tolist()),
    )


# The leaves' radii are scaled up from the values below by these factors: the smallest
# leaves then span about 2 pixels at 128 x 96 instead of well under one, detail a NeRF on a
# laptop can fit in minutes (and SIFT still finds hundreds of keypoints a view).
LEAF_MIN_SCALE, LEAF_MAX_SCALE = 3.0, 2.0


def _leaves_spec(ppm, hue, r_min, r_max, saturation=(0.3, 0.8), off_hue=0.1) -> dict:
    return {
        "kind": "leaves",
        "ppm": ppm,
        "hue": hue,
        "radii": [r_min * LEAF_MIN_SCALE, r_max * LEAF_MAX_SCALE],
        "saturation": list(saturation),
        "off_hue": off_hue,
    }


def _blocks_spec(kind, ppm, hue, w, h) -> dict:
    return {"kind": kind, "ppm": ppm, "hue": hue, "block": [w, h]}


FORWARD_LIGHT = (0.35, 0.55, 0.75)  # towards the light; world y up
FORWARD_AMBIENT = 0.35
FORWARD_PRIMITIVES: tuple[dict, ...] = (
    {
        "name": "back wall",
        "type": "rectangle",
        "center": [0.0, 2.4, -8.0],
        "e1": [1.0, 0.0, 0.0],
        "e2": [0.0, 1.0, 0.0],
        "width": 20.0,
        "height": 10.0,
        "texture": _leaves_spec(32.0, 35.0, 0.12, 1.2, (0.1, 0.45), 0.15),
    },
    {
        "name": "floor",
        "type": "rectangle",
        "center": [0.0, -2.6, -4.5],
        "e1": [0.0, 0.0, 1.0],
        "e2": [1.0, 0.0, 0.0],
        "width": 7.0,
        "height": 20.0,
        "texture": _blocks_spec("tiles", 32.0, 40.0, 0.6, 0.6),
    },
    {
        "name": "crate",
        "type": "box",
        "center": [-1.05, -0.45, -3.4],
        "half_size": [0.5, 0.5, 0.5],
        "axes": _axes(35.0, 15.0, up="y"),
        "texture": _leaves_spec(96.0, 200.0, 0.03, 0.25),
    },
    {
        "name": "ball",
        "type": "sphere",
        "center": [0.85, 0.55, -3.1],
        "radius": 0.55,
        "texture": _leaves_spec(128.0, 10.0, 0.025, 0.2),
    },
    {
        "name": "marble",
        "type": "sphere",
        "center": [-0.25, 1.45, -4.3],
        "radius": 0.35,
        "texture": _leaves_spec(128.0, 120.0, 0.03, 0.2),
    },
    {
        "name": "block",
        "type": "box",
        "center": [-0.2, -2.05, -5.0],
        "half_size": [1.3, 0.55, 0.6],
        "axes": _axes(10.0, up="y"),
        "no_bottom": True,
        "texture": _blocks_spec("tiles", 64.0, 60.0, 0.25, 0.25),
    },
    {
        "name": "panel",
        "type": "rectangle",
        "center": [2.1, -0.5, -5.3],
        "e1": [round(math.cos(math.radians(30.0)), 12), 0.0, 0.5],  # facing 30 deg to -x
        "e2": [0.0, 1.0, 0.0],
        "width": 2.2,
        "height": 1.7,
        "texture": _blocks_spec("bricks", 64.0, 15.0, 0.3, 0.15),
    },
    {
        "name": "far ball",
        "type": "sphere",
        "center": [-2.5, 1.4, -6.3],
        "radius": 0.95,
        "texture": _leaves_spec(64.0, 270.0, 0.05, 0.4),
    },
    {
        "name": "pillar",
        "type": "box",
        "center": [2.9, 0.9, -6.8],
        "half_size": [0.4, 3.5, 0.4],
        "axes": _axes(20.0, up="y"),
        "no_bottom": True,
        "texture": _blocks_spec("bricks", 48.0, 350.0, 0.4, 0.2),
    },
)

OBJECT_LIGHT = (0.4, -0.45, 0.8)  # towards the light; world z up
OBJECT_AMBIENT = 0.4
OBJECT_PRIMITIVES: tuple[dict, ...] = (
    {
        "name": "room",
        "type": "box",
        "center": [0.0, 0.0, 2.5],
        "half_size": [5.0, 5.0, 2.5],
        "axes": _axes(0.0),
        "inward": True,
        "texture": {
            "+x": _leaves_spec(24.0, 40.0, 0.1, 1.0),
            "-x": _leaves_spec(24.0, 190.0, 0.1, 1.0),
            "+y": _blocks_spec("bricks", 24.0, 20.0, 0.6, 0.3),
            "-y": _leaves_spec(24.0, 100.0, 0.1, 1.0),
            "+z": _leaves_spec(16.0, 60.0, 0.15, 1.2),
            "-z": _blocks_spec("tiles", 32.0, 30.0, 0.5, 0.5),
        },
    },
    {
        "name": "chest",
        "type": "box",
        "center": [0.0, 0.1, 0.5],
        "half_size": [0.75, 0.5, 0.5],
        "axes": _axes(20.0),
        "no_bottom": True,
        "texture": _leaves_spec(128.0, 30.0, 0.02, 0.2),
    },
    {
        "name": "globe",
        "type": "sphere",
        "center": [0.05, 0.1, 1.55],
        "radius": 0.55,
        "texture": _leaves_spec(128.0, 200.0, 0.02, 0.2),
    },
    {
        "name": "ball",
        "type": "sphere",
        "center": [-1.55, -0.55, 0.6],
        "radius": 0.6,
        "texture": _leaves_spec(128.0, 340.0, 0.02, 0.2),
    },
    {
        "name": "tower",
        "type": "box",
        "center": [1.4, 0.85, 0.95],
        "half_size": [0.35, 0.35, 0.95],
        "axes": _axes(-15.0),
        "no_bottom": True,
        "texture": _blocks_spec("bricks", 128.0, 10.0, 0.16, 0.08),
    },
    {
        "name": "cube",
        "type": "box",
        "center": [0.95, -1.1, 0.3],
        "half_size": [0.3, 0.3, 0.3],
        "axes": _axes(40.0),
        "no_bottom": True,
        "texture": _blocks_spec("tiles", 128.0, 160.0, 0.12, 0.12),
    },
    {
        "name": "orb",
        "type": "sphere",
        "center": [-0.75, 1.3, 0.45],
        "radius": 0.45,
        "texture": _leaves_spec(128.0, 90.0, 0.02, 0.2),
    },
)


def forward_scene(seed: int = FORWARD_SEED) -> Scene:
    """The forward-facing scene (world y up, the cameras near the origin looking down -z)."""
    return _build(
        "forward",
        seed,
        FORWARD_PRIMITIVES,
        FORWARD_LIGHT,
        FORWARD_AMBIENT,
        FORWARD_NEAR_FAR,
        "y",
    )


def object_scene(seed: int = OBJECT_SEED) -> Scene:
    """The object-centric scene (world z up, the floor at z = 0, objects near the origin)."""
    return _build(
        "object", seed, OBJECT_PRIMITIVES, OBJECT_LIGHT, OBJECT_AMBIENT, OBJECT_NEAR_FAR, "z"
    )


def load_scene(folder) -> Scene:
    """The scene of a dataset folder, rebuilt from its ``scene.json`` (name and seed)."""
    description = json.loads((Path(folder) / "scene.json").read_text())
    builders = {"forward": forward_scene, "object": object_scene}
    if description.get("scene") not in builders:
        raise ValueError(f"{folder}/scene.json: unknown scene {description.get('scene')!r}")
    return builders[description["scene"]](description["seed"])


# ----------------------------------------------------------------------------- ray casting


def cast(scene: Scene, origin, directions: np.ndarray) -> dict:
    """Nearest hit of the rays ``origin + t directions`` (``t > 0``) with the scene.

    ``origin`` (3,) is shared (a camera centre), ``directions`` (N, 3). Returns ``t`` (N,)
    (inf on a miss), ``surface`` (N,) int (-1 on a miss; rectangles first, then spheres)
    and, for rectangles, ``a``, ``b`` (N,) the hit's rectangle coordinates.
    """
    origin = np.asarray(origin, dtype=np.float64)
    hits = cast_rays(scene.planes, origin, directions)
    t, surface = hits["t"], hits["plane"]
    o = np.broadcast_to(origin, directions.shape)
    for s, sphere in enumerate(scene.spheres):
        prim = {"center": sphere.center, "radius": sphere.radius}
        t_s = _hit_sphere(prim, o, directions)
        closer = t_s < t
        t = np.where(closer, t_s, t)
        surface = np.where(closer, len(scene.planes) + s, surface)
    return {"t": t, "surface": surface, "a": hits["a"], "b": hits["b"]}


def _colour(scene: Scene, origin: np.ndarray, d: np.ndarray, hits: dict) -> np.ndarray:
    """Shaded colour (N, 3) of each ray's hit."""
    colour = np.zeros((len(d), 3))
    for k, plane in enumerate(scene.planes):
        mask = hits["surface"] == k
        if mask.any():
            colour[mask] = _sample_texture(plane, hits["a"][mask], hits["b"][mask]) * plane.shade
    for s, sphere in enumerate(scene.spheres):
        mask = hits["surface"] == len(scene.planes) + s
        if not mask.any():
            continue
        q = origin + hits["t"][mask, None] * d[mask] - sphere.center
        normal = q / sphere.radius
        weights = normal**4
        weights /= weights.sum(axis=1, keepdims=True)
        r = sphere.radius
        albedo = np.zeros((len(q), 3))
        for i, face in enumerate(sphere.faces):
            j, k = (i + 1) % 3, (i + 2) % 3
            albedo += weights[:, i : i + 1] * _sample_texture(face, q[:, j] + r, q[:, k] + r)
        colour[mask] = albedo * _shade(normal, scene.light, scene.ambient)[:, None]
    return np.clip(colour, 0.0, 1.0)


def _check_hits(scene: Scene, t: np.ndarray) -> None:
    if not np.all(np.isfinite(t)):
        raise AssertionError(f"{np.sum(~np.isfinite(t))} rays of the {scene.name} scene miss")
    if not (t.min() > scene.near and t.max() < scene.far):
        raise AssertionError(
            f"hits from t = {t.min():.3f} to {t.max():.3f}, outside "
            f"[{scene.near}, {scene.far}] ({scene.name} scene)"
        )


def render_view(scene: Scene, K, k, c2w, width: int, height: int, samples: int = 4) -> np.ndarray:
    """The RGB image (H, W, 3) uint8 of the camera ``(K, k, c2w)``: the mean colour of
    ``samples x samples`` distorted rays per pixel (see the module docstring)."""
    K, k, c2w = _check_camera(K, k, c2w)
    grid = (np.arange(samples) + 0.5) / samples
    offsets = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2)[:, ::-1]
    S = samples * samples
    image = np.zeros((height * width, 3))
    rows_per_chunk = max(1, 2**17 // (width * S))
    for row in range(0, height, rows_per_chunk):
        rows = np.arange(row, min(row + rows_per_chunk, height), dtype=float)
        j, i = np.meshgrid(rows, np.arange(width, dtype=float), indexing="ij")
        uv = np.stack(
            [(i[..., None] + offsets[:, 0]).ravel(), (j[..., None] + offsets[:, 1]).ravel()], 1
        )
        origins, d = pixel_rays(K, k, c2w, uv)
        hits = cast(scene, origins[0], d)
        _check_hits(scene, hits["t"])
        colour = _colour(scene, origins[0], d, hits)
        image[row * width : row * width + len(rows) * width] = colour.reshape(-1, S, 3).mean(1)
    return np.round(image.reshape(height, width, 3) * 255.0).astype(np.uint8)


def render_depth(scene: Scene, K, k, c2w, width: int, height: int) -> np.ndarray:
    """The z-depth (H, W) float32 of the nearest hit of the ray through each pixel's centre."""
    j, i = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    origins, d = pixel_rays(K, k, c2w, np.stack([i.ravel(), j.ravel()], 1))
    t = cast(scene, origins[0], d)["t"]
    _check_hits(scene, t)
    return t.reshape(height, width).astype(np.float32)


# ----------------------------------------------------------------------------- cameras


def _round_pose(c2w: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(c2w, dtype=np.float64), 12) + 0.0


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` (radians) about the unit ``axis``."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _random_axis(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def forward_cameras(seed: int = FORWARD_SEED) -> dict:
    """The true c2w (OpenGL) of the forward scene: ``{"train": (20, 4, 4), "test": (4, 4, 4)}``.

    A 6 x 4 grid, x from -0.75 to 0.75 and y from 0.3 down to -0.3 (row-major from the top
    left), each position jittered by up to 0.05 in x and z and 0.04 in y, each camera
    rotated from the forward view (-z, y up) by up to 1.2 degrees about a random axis.
    """
    rng = np.random.default_rng([int(seed), 1000])
    columns, rows = FORWARD_GRID
    poses = []
    for y in np.linspace(0.3, -0.3, rows):
        for x in np.linspace(-0.75, 0.75, columns):
            centre = np.array([x, y, 0.0]) + rng.uniform(-1, 1, 3) * np.array([0.05, 0.04, 0.05])
            R = _rotation(_random_axis(rng), math.radians(rng.uniform(0.0, 1.2)))
            c2w = np.eye(4)
            c2w[:3, :3], c2w[:3, 3] = R, centre
            poses.append(_round_pose(c2w))
    test = [k for k in range(len(poses)) if k in FORWARD_TEST]
    train = [k for k in range(len(poses)) if k not in FORWARD_TEST]
    return {
        "train": np.stack([poses[k] for k in train]),
        "test": np.stack([poses[k] for k in test]),
    }


def object_cameras(seed: int = OBJECT_SEED) -> dict:
    """The true c2w (OpenGL) of the object scene: ``{"train": (24, 4, 4), "test": (6, 4, 4)}``.

    Two rings (elevations 12 and 30 degrees, each jittered by up to 1.5) of 15 azimuths
    evenly over 150 degrees (jittered by up to 1.5) at 3.8 +- 0.15 units from a look-at
    point ``OBJECT_TARGET`` jittered by 0.05 (std), world z up in the image. The train views
    come ring by ring, then the test views ring by ring.
    """
    rng = np.random.default_rng([int(seed), 1000])
    train, test = [], []
    azimuths = np.linspace(-0.5 * OBJECT_ARC_DEG, 0.5 * OBJECT_ARC_DEG, OBJECT_RING_VIEWS)
    for ring, elevation in enumerate(OBJECT_ELEVATIONS_DEG):
        for k, azimuth in enumerate(azimuths):
            az = math.radians(azimuth + rng.uniform(-1.5, 1.5))
            el = math.radians(elevation + rng.uniform(-1.5, 1.5))
            distance = OBJECT_DISTANCE + rng.uniform(-0.15, 0.15)
            target = np.asarray(OBJECT_TARGET) + rng.normal(0.0, 0.05, 3)
            centre = np.asarray(OBJECT_TARGET) + distance * np.array(
                [math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)]
            )
            R = look_at(centre, target)  # OpenCV world-to-camera
            c2w_cv = np.eye(4)
            c2w_cv[:3, :3], c2w_cv[:3, 3] = R.T, centre
            (test if k in OBJECT_TEST[ring] else train).append(
                _round_pose(opencv_to_opengl(c2w_cv))
            )
    return {"train": np.stack(train), "test": np.stack(test)}


def _perturb(poses: np.ndarray, rng, distances: np.ndarray) -> np.ndarray:
    """Each c2w rotated by 1-2 degrees about its centre and shifted by ~1 % of ``distances``."""
    out = []
    for c2w, distance in zip(poses, distances, strict=True):
        dR = _rotation(_random_axis(rng), math.radians(rng.uniform(*ROTATION_ERROR_DEG)))
        shift = _random_axis(rng) * rng.uniform(*TRANSLATION_ERROR) * distance
        noisy = c2w.copy()
        noisy[:3, :3] = dR @ c2w[:3, :3]
        noisy[:3, 3] = c2w[:3, 3] + shift
        out.append(_round_pose(noisy))
    return np.stack(out)


# ----------------------------------------------------------------------------- files


def _size(size) -> tuple[int, int]:
    if isinstance(size, int | np.integer):
        width, height = int(size), int(size) * 3 // 4
    else:
        width, height = (int(v) for v in size)
    if width < MIN_SIZE[0] or height < MIN_SIZE[1]:
        raise ValueError(
            f"size must be at least {MIN_SIZE[0]} x {MIN_SIZE[1]}, got {width} x {height}"
        )
    return width, height


def _camera_keys(K, k, width, height, near, far) -> dict:
    fx, fy = float(K[0, 0]), float(K[1, 1])
    return {
        "camera_angle_x": 2.0 * math.atan(0.5 * width / fx),
        "fl_x": fx,
        "fl_y": fy,
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "k1": float(k[0]),
        "k2": float(k[1]),
        "w": int(width),
        "h": int(height),
        "near": float(near),
        "far": float(far),
    }


def _matrix(c2w: np.ndarray) -> list:
    return [[float(v) for v in row] for row in c2w]


def _write(
    folder, scene: Scene, cameras: dict, distances: dict, size, samples, extra, camera=None
) -> Path:
    import imageio.v3 as iio

    width, height = _size(size)
    if int(samples) < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    samples = int(samples)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    K, k = true_intrinsics(width, height, camera)
    K0 = np.array(
        [
            [round(K[0, 0] * (1 + FOCAL_ERROR), 9), 0.0, 0.5 * width],
            [0.0, round(K[1, 1] * (1 + FOCAL_ERROR), 9), 0.5 * height],
            [0.0, 0.0, 1.0],
        ]
    )
    rng = np.random.default_rng([scene.seed, 2000])
    initial = {
        split: _perturb(cameras[split], rng, distances[split]) for split in ("train", "test")
    }
    truth_frames = []
    for split in ("train", "test"):
        (folder / split).mkdir(exist_ok=True)
        frames = []
        for i, (c2w, c2w0) in enumerate(zip(cameras[split], initial[split], strict=True)):
            name = f"./{split}/r_{i}"
            frames.append({"file_path": name, "transform_matrix": _matrix(c2w0)})
            truth_frames.append(
                {"file_path": name, "split": split, "transform_matrix": _matrix(c2w)}
            )
            image = render_view(scene, K, k, c2w, width, height, samples)
            iio.imwrite(folder / split / f"r_{i}.png", image)
            if split == "test":
                depth = render_depth(scene, K, k, c2w, width, height)
                np.save(folder / split / f"r_{i}_depth.npy", depth)
        transforms = _camera_keys(K0, (0.0, 0.0), width, height, scene.near, scene.far)
        transforms["frames"] = frames
        (folder / f"transforms_{split}.json").write_text(
            _json_text(transforms) + "\n", newline="\n"
        )
    truth = _camera_keys(K, k, width, height, scene.near, scene.far)
    truth["distortion_model"] = DISTORTION_MODEL
    truth["frames"] = truth_frames
    (folder / "ground_truth.json").write_text(_json_text(truth) + "\n", newline="\n")
    description = {
        "generator": f"data_synthetic.scnerf_scenes.write_scnerf_{scene.name}",
        "scene": scene.name,
        "seed": scene.seed,
        "width": width,
        "height": height,
        "samples_per_pixel": samples * samples,
        "n_train": len(cameras["train"]),
        "n_test": len(cameras["test"]),
        "near": scene.near,
        "far": scene.far,
        "world_up": list(scene.world_up),
        "light_direction": scene.light.tolist(),
        "ambient": scene.ambient,
        "shading": "Lambertian: albedo * (ambient + (1 - ambient) * max(n.l, 0)), no shadows",
        "true_camera": {"K": K.tolist(), "k1": k[0], "k2": k[1]},
        "initial_camera": {
            "K": K0.tolist(),
            "k1": 0.0,
            "k2": 0.0,
            "focal_error": FOCAL_ERROR,
            "rotation_error_deg": list(ROTATION_ERROR_DEG),
            "translation_error": list(TRANSLATION_ERROR),
            "translation_error_of": "the camera-to-scene distance",
        },
        **extra,
        "primitives": scene.primitives,
    }
    (folder / "scene.json").write_text(_json_text(description) + "\n", newline="\n")
    return folder


def write_scnerf_forward(
    out_dir, size=DEFAULT_SIZE, samples: int = 4, seed: int = FORWARD_SEED, camera=None
) -> Path:
    """Render the forward-facing dataset into ``out_dir``; returns ``out_dir``.

    ``size`` is ``(W, H)`` (or ``W``, with ``H = 3 W / 4``), at least 32 x 24;
    ``samples`` the sub-pixel rays per side; ``camera`` another true camera
    (``true_intrinsics``).
    """
    cameras = forward_cameras(seed)
    distances = {s: np.full(len(c), FORWARD_DISTANCE) for s, c in cameras.items()}
    extra = {
        "camera_layout": "a jittered 6 x 4 planar grid at z = 0, all looking down -z",
        "grid": list(FORWARD_GRID),
        "test_grid_positions": list(FORWARD_TEST),
        "scene_distance": FORWARD_DISTANCE,
    }
    return _write(out_dir, forward_scene(seed), cameras, distances, size, samples, extra, camera)


def write_scnerf_object(
    out_dir, size=DEFAULT_SIZE, samples: int = 4, seed: int = OBJECT_SEED, camera=None
) -> Path:
    """Render the object-centric dataset into ``out_dir``; returns ``out_dir``.

    ``size`` is ``(W, H)`` (or ``W``, with ``H = 3 W / 4``), at least 32 x 24;
    ``samples`` the sub-pixel rays per side; ``camera`` another true camera
    (``true_intrinsics``).
    """
    cameras = object_cameras(seed)
    target = np.asarray(OBJECT_TARGET)
    distances = {s: np.linalg.norm(c[:, :3, 3] - target, axis=1) for s, c in cameras.items()}
    extra = {
        "camera_layout": "two rings about the look-at point, all looking at the objects",
        "look_at": list(OBJECT_TARGET),
        "distance": OBJECT_DISTANCE,
        "elevations_deg": list(OBJECT_ELEVATIONS_DEG),
        "arc_deg": OBJECT_ARC_DEG,
        "ring_views": OBJECT_RING_VIEWS,
        "test_ring_indices": [list(t) for t in OBJECT_TEST],
    }
    return _write(out_dir, object_scene(seed), cameras, distances, size, samples, extra, camera)


def write_building_nerf(out_dir, **overrides) -> Path:
    """The building (``data_synthetic.building``) for a NeRF, in the course SfM format.

    ``write_building`` with ``BUILDING_NERF``: 30 views evenly over an arc of 70 degrees,
    320 x 240, the course's K scaled to that size (``calibration.txt``, the pinhole part),
    and the radial distortion k1 = 0.0075, k2 = 0.001 of module 12's model in normalised
    coordinates (the image corners move by 1.35 to 1.6 px). The images and the matching
    files are distorted alike (the matches are the distorted projections of the true
    points, with the usual noise and outliers); ``ground_truth.json`` adds ``k1``, ``k2``
    and ``distortion_model``. ``overrides`` replace any argument of ``write_building``.
    """
    return write_building(out_dir, **(BUILDING_NERF | overrides))


# ----------------------------------------------------------------------------- helpers


def true_camera(folder) -> dict:
    """The true camera of a self-calibration folder, from its ``ground_truth.json``.

    Returns ``K`` (3, 3) in the i + 0.5 frame, ``k`` (k1, k2), ``c2w_train`` (N, 4, 4) and
    ``c2w_test`` (M, 4, 4) (OpenGL camera-to-world, in file order), ``height``, ``width``.
    """
    path = Path(folder) / "ground_truth.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    truth = json.loads(path.read_text())
    K = np.array(
        [[truth["fl_x"], 0.0, truth["cx"]], [0.0, truth["fl_y"], truth["cy"]], [0.0, 0.0, 1.0]]
    )

    def poses(split):
        return np.array(
            [f["transform_matrix"] for f in truth["frames"] if f["split"] == split], dtype=float
        ).reshape(-1, 4, 4)

    return {
        "K": K,
        "k": (float(truth["k1"]), float(truth["k2"])),
        "c2w_train": poses("train"),
        "c2w_test": poses("test"),
        "height": int(truth["h"]),
        "width": int(truth["w"]),
    }


def exact_correspondences(folder, n_points: int = 300, seed: int = 0) -> dict:
    """Exact multi-view correspondences of the train views of a self-calibration folder.

    Each of ``n_points`` points is the hit of the true (distorted) ray through a random
    continuous pixel of a random train view (``source``); its exact projection into every
    train view is in ``uv`` (NaN where the point is behind that camera), and ``visible``
    says where it is seen: in front of the camera, inside the image (``0 <= u <= W``,
    ``0 <= v <= H``) and not occluded (the ray from that camera to the point hits nothing
    before it). Returns ``X`` (P, 3), ``uv`` (P, N_train, 2), ``visible`` (P, N_train) bool
    and ``source`` (P,) int. Deterministic in ``seed``.
    """
    if int(n_points) < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    camera = true_camera(folder)
    scene = load_scene(folder)
    K, k, poses = camera["K"], camera["k"], camera["c2w_train"]
    W, H = camera["width"], camera["height"]
    rng = np.random.default_rng(int(seed))
    n = int(n_points)
    source = rng.integers(0, len(poses), n)
    pixels = rng.uniform(0.0, 1.0, (n, 2)) * np.array([W, H])
    X = np.zeros((n, 3))
    for v in range(len(poses)):
        here = source == v
        if here.any():
            o, d = pixel_rays(K, k, poses[v], pixels[here])
            t = cast(scene, o[0], d)["t"]
            X[here] = o + t[:, None] * d
    uv = np.zeros((n, len(poses), 2))
    visible = np.zeros((n, len(poses)), dtype=bool)
    for v, c2w in enumerate(poses):
        uv_v, z = project_points(K, k, c2w, X)
        uv[:, v] = uv_v
        inside = (z > 0) & (uv_v[:, 0] >= 0) & (uv_v[:, 0] <= W)
        inside &= (uv_v[:, 1] >= 0) & (uv_v[:, 1] <= H)
        t = cast(scene, c2w[:3, 3], X - c2w[:3, 3])["t"]  # the point itself is at t = 1
        visible[:, v] = inside & (t >= 1.0 - 1e-6)
    return {"X": X, "uv": uv, "visible": visible, "source": source}
