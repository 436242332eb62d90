"""The procedural "building": a 5-photo SfM dataset with ground truth, like the course's.

The course's real data set is five photos of Unity Hall with SIFT tracks. This module
makes a synthetic stand-in whose truth is known: a building made of textured rectangles
(a main façade, two wings coming forward at an angle, a tower and a porch standing out of
the façade, paved ground in front, grass beyond), photographed by 5 cameras from a walk
in front of it (about 10 degrees apart, each looking at the building), rendered by a
vectorised ray caster, and a set of feature tracks in the course format.

Geometry (metres, world z up): the main façade is the plane y = 0 facing -y, for
-6 <= x <= 6 and 0 <= z <= 9; the cameras stand about 17 m in front of it, 1.5-1.7 m high.
Poses follow the course: ``(C, R)``, ``R`` world-to-camera, ``x ~ K R (X - C)``, pixels
``[u, v]`` with pixel centres at integer coordinates (OpenCV); images are 800 x 600 and
``K`` is the course's calibration.

Rendering: every pixel is sampled 2 x 2 times (at ``u +- 0.25``, ``v +- 0.25``), each ray
takes the colour of the nearest rectangle it hits (so occlusion is exact), looked up in
that rectangle's texture with ``cv2.remap`` and shaded by a fixed sun (Lambert, no
shadows), or the sky; the 4 samples are averaged (area downsampling). Textures are images
generated per rectangle from the seed: stone blocks, planks and paving with random tones,
windows with random curtains, multi-scale value noise (grime) and blobs (stains, posters),
so SIFT finds many distinct, repeatable features.

Variants (the arguments of ``building_scene`` and ``write_building``): ``n_views``
cameras spread evenly over an arc of ``arc_deg`` degrees (the default 5 over 40 degrees,
each angle jittered by 15 % of the step), another ``image_size`` (``K`` scaled from the
course's: ``f * s`` and ``(c + 0.5) * s - 0.5`` with ``s = W / 800`` across and ``H / 600``
down, pixel centres staying at integer coordinates), and a radial ``distortion`` (k1, k2).
The distortion is the model of module 12 (the self-calibrating camera), applied in
normalised coordinates: a pixel ``x`` has ``n = K^-1 [u, v, 1]`` (first two components) and
its ray has the undistorted direction ``R^T [n (1 + k1 r^2 + k2 r^4), 1]``, ``r^2 = n.n``;
a point projects to the ``n`` that solves this (Newton's method,
``course.provided.geometry.invert_radial``). The
normalised coordinates do not depend on where the pixel centres are (integer here, i + 0.5
in the NeRF frame, with ``cx``, ``cy`` shifted alike), so the coefficients mean the same in
both frames. With the defaults (``distortion=(0, 0)``) nothing of this runs and the
dataset is the 5-view one, byte for byte.

Tracks: about 3000 points sampled on surfaces seen by the cameras (random pixels of each
view, cast into the scene). A point is observed by a camera when it projects at least 8 px
inside the image, its surface faces the camera (at less than ~80 degrees from the normal)
and the ray caster, cast from the camera through the point, hits nothing before it (the
occlusion test of the renderer, exact to the rendered depth); each such observation is
then dropped with probability ``dropout`` (features a detector misses), and points with
fewer than 2 observations are discarded. Each track is written once, in the file of the
first image that sees it, with its observations in the later images (triples in
increasing image order). Every observation gets Gaussian noise of std ``noise_px`` per
coordinate; then ``round(outlier_fraction * T)`` of the T triples, at random, are replaced
by a random in-image pixel whose Sampson distance to the row's first observation, under
the true F of the pair (I, j), is at least ``outlier_min_px`` (F of the pinhole cameras: with
a distortion the true epipolar curves bend by at most the distortion's displacement).
Colours are the shaded texture colour at the point. With a distortion the observations
are the distorted projections, so they agree with the images.

``ground_truth.json`` (written next to the dataset files) holds::

    generator, seed, noise_px, outlier_fraction, outlier_min_px, dropout
    image_size: [W, H]
    K: 3x3
    k1, k2, distortion_model                        (only when a distortion is given)
    cameras: [{image_id, C: [x, y, z], R: 3x3 world-to-camera}, ...]      (image order)
    points: {X: [[x, y, z], ...], color: [[r, g, b], ...]}                  (point ids 0..)
    matching: [{file: "matchingI.txt", image_id: I,
                point_id: [p per row, in file order],
                outlier: [[0 or 1 per triple, in row order] per row]}, ...]

Point ids are numbered in file order (``matching1.txt`` first), so row k of the whole
dataset is point k. ``course.data.sfm_truth.load_sfm_ground_truth`` returns the same as numpy
arrays, with the rows
and observations in the order of ``course.data.sfm_dataset.SfMDataset``.

Public API
----------
``COURSE_K``, ``IMAGE_SIZE``
``building_scene(seed=0, *, n_views=5, image_size=(800, 600), arc_deg=40,
distortion=(0, 0)) -> BuildingScene``  the rectangles, their textures and cameras
``render_view(scene, index) -> (H, W, 3) uint8``
``cast_rays(planes, origin, directions) -> dict``  nearest hit (t, rectangle, a, b) per ray
``project_distorted(scene, index, X) -> (N, 2)``   pixels of world points in view ``index``
``write_building(folder, *, seed=0, noise_px=0.5, outlier_fraction=0.10, images=True, ...,
n_views=5, image_size=(800, 600), arc_deg=40, distortion=None)``
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from course.data.sfm_dataset import write_sfm_dataset
from course.provided.geometry import (
    apply_radial,
    fundamental_from_poses,
    invert_radial,
    look_at,
    project,
    radial_coefficients,
)

from .scenes import place_outliers, sampson_error_px

__all__ = [
    "COURSE_K",
    "IMAGE_SIZE",
    "BuildingScene",
    "Plane",
    "building_scene",
    "cast_rays",
    "project_distorted",
    "render_view",
    "write_building",
]

# The course's calibration.txt (Unity Hall, 800 x 600).
COURSE_K = np.array(
    [
        [531.122155322710, 0.0, 407.192550839899],
        [0.0, 531.541737503901, 313.308715048366],
        [0.0, 0.0, 1.0],
    ]
)
IMAGE_SIZE = (800, 600)  # (W, H)
N_VIEWS = 5
ARC_DEG = 40.0
DISTORTION_MODEL = (
    "radial, as the self-calibrating camera of module 12: a pixel's normalised coordinates "
    "n = ((u - cx) / fx, (v - cy) / fy) give the ray of the pinhole point "
    "n (1 + k1 r^2 + k2 r^4), r^2 = n.n; applied in normalised coordinates, which are the "
    "same in the OpenCV integer-centre frame of this dataset and in the i + 0.5 frame"
)
SUPERSAMPLE = 2
BORDER_PX = 8.0  # observations stay this far inside the image, so noise keeps them in
MIN_FACING_COS = 0.17  # ~80 degrees: surfaces seen more obliquely give no features
SUN = np.array([-0.4, -0.7, 0.6]) / np.linalg.norm([-0.4, -0.7, 0.6])
SKY_HORIZON = np.array([0.80, 0.86, 0.93], dtype=np.float32)
SKY_ZENITH = np.array([0.45, 0.62, 0.86], dtype=np.float32)


@dataclass
class Plane:
    """A textured rectangle ``origin + a e1 + b e2``, ``0 <= a <= width``, ``0 <= b <= height``.

    ``e1``, ``e2`` are orthonormal; its front normal is ``e1 x e2``. Texel ``(col, row)`` of
    ``texture`` (rows, cols, 3) float32 in [0, 1] has its centre at ``a = (col + 0.5) /
    ppm``, ``b = height - (row + 0.5) / ppm`` (row 0 at the top edge). ``shade`` is the
    constant Lambert factor of the sun on it.
    """

    name: str
    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    width: float
    height: float
    ppm: float
    texture: np.ndarray = field(repr=False)
    shade: float = 1.0

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)


@dataclass
class BuildingScene:
    """The rectangles and the cameras: ``Cs`` (V, 3), ``Rs`` (V, 3, 3), shared ``K`` and
    radial ``distortion`` (k1, k2)."""

    planes: list[Plane]
    K: np.ndarray
    Cs: np.ndarray
    Rs: np.ndarray
    image_size: tuple[int, int]
    seed: int
    distortion: tuple[float, float] = (0.0, 0.0)

    @property
    def n_views(self) -> int:
        return len(self.Cs)


# ----------------------------------------------------------------------------- textures


def _noise(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Smooth value noise (rows, cols) float32 in about [-1, 1] with features ``cell`` texels."""
    rows, cols = shape
    grid = rng.uniform(-1, 1, (rows // cell + 4, cols // cell + 4)).astype(np.float32)
    big = cv2.resize(
        grid, (grid.shape[1] * cell, grid.shape[0] * cell), interpolation=cv2.INTER_CUBIC
    )
    return big[cell : cell + rows, cell : cell + cols]


def _fractal(rng, shape, cells=(96, 48, 24, 12, 6, 3)) -> np.ndarray:
    """Multi-scale noise, the finer octaves weaker (amplitude ~ cell^0.5), std ~0.5."""
    total = sum(np.sqrt(c) * _noise(rng, shape, c) for c in cells)
    return total / sum(np.sqrt(c) for c in cells) * 1.4


def _color_noise(rng, shape, cells=(64, 16)) -> np.ndarray:
    """(rows, cols, 3) low-frequency colour field in about [0, 1]."""
    return np.stack([0.5 + 0.5 * _fractal(rng, shape, cells) for _ in range(3)], axis=2)


def _blobs(rng, texture: np.ndarray, cell: int, threshold: float, strength: float) -> np.ndarray:
    """Overlay soft coloured blobs (stains, posters): where a noise field is high."""
    shape = texture.shape[:2]
    field_ = _fractal(rng, shape, (cell, cell // 2, max(cell // 4, 2)))
    alpha = np.clip((field_ - threshold) * 6.0, 0.0, 1.0)[:, :, None] * strength
    # Muted colours, from dark stains to faded posters, varying across each blob.
    colors = _color_noise(rng, shape, (cell * 2, cell))
    colors = 0.15 + 0.8 * (0.6 * colors + 0.4 * colors.mean(axis=2, keepdims=True))
    return texture * (1 - alpha) + colors * alpha


def _grid_cells(shape, cell_w: float, cell_h: float, stagger: bool, rng) -> tuple:
    """Per-texel brick/tile indices and position inside the cell (all vectorised)."""
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    row = np.floor(y / cell_h).astype(np.int64)
    n_rows = int(row.max()) + 2
    shift = rng.uniform(0, cell_w, n_rows).astype(np.float32)
    if stagger:
        shift = (np.arange(n_rows) % 2 * 0.5 * cell_w).astype(np.float32) + 0.15 * shift
    xs = x + shift[row]
    col = np.floor(xs / cell_w).astype(np.int64)
    return row, col, xs - col * cell_w, y - row * cell_h


def _blocks(rng, shape, cell_w, cell_h, base, spread, mortar, mortar_color, stagger=True):
    """Stone blocks / bricks / paving: each block its own tone (brightness varies by
    ``spread``, hue by a third of it), mortar lines ``mortar`` texels wide between."""
    row, col, fx, fy = _grid_cells(shape, cell_w, cell_h, stagger, rng)
    n_rows, n_cols = int(row.max()) + 2, int(col.max()) + 2
    tones = rng.normal(0, spread, (n_rows, n_cols, 1)).astype(np.float32)
    tones = tones + rng.normal(0, spread / 3, (n_rows, n_cols, 3)).astype(np.float32)
    tex = np.asarray(base, np.float32) * (1 + tones[row, col])
    joint = (fx < mortar) | (fy < mortar)
    tex[joint] = mortar_color
    return tex


def _grime(rng, tex: np.ndarray, amount: float) -> np.ndarray:
    """Darken/lighten by multi-scale noise, the same in all channels (dirt, weathering)."""
    return tex * (1 + amount * _fractal(rng, tex.shape[:2]))[:, :, None]


def _windows(
    rng, tex, ppm, height_m, *, x0, spacing, width, height, floors, sill, frame=0.09, skip=None
) -> np.ndarray:
    """Paint a grid of windows (metres along the façade, floors of ``floors`` metres).

    Each window has a light frame, a cross mullion, dark glass with a random tint and
    reflections, and a curtain drawn to a random height in a random colour.
    """
    rows, cols = tex.shape[:2]
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    a = (x + 0.5) / ppm  # metres from the left edge
    z = height_m - (y + 0.5) / ppm  # metres above the bottom edge
    col = np.floor((a - x0) / spacing).astype(np.int64)
    floor = np.floor(z / floors).astype(np.int64)
    wa = (a - x0) - col * spacing  # position inside the window's cell
    wz = z - floor * floors - sill
    inside = (col >= 0) & (a >= x0) & (wa < width) & (wz >= 0) & (wz < height)
    inside &= z < height_m - 0.6
    if skip is not None:
        inside &= ~skip(a, z)
    n_c, n_f = int(col.max()) + 2, int(floor.max()) + 2
    col, floor = np.clip(col, 0, n_c - 1), np.clip(floor, 0, n_f - 1)
    curtain = rng.uniform(0.0, 0.9, (n_f, n_c)).astype(np.float32)
    curtain_color = rng.uniform(0.2, 0.95, (n_f, n_c, 3)).astype(np.float32)
    glass_tint = rng.uniform(0.08, 0.3, (n_f, n_c, 3)).astype(np.float32)

    reflections = 0.5 + 0.5 * _fractal(rng, (rows, cols), (48, 24, 12, 6))
    glass = glass_tint[floor, col] * (0.6 + 0.9 * reflections[:, :, None])
    drawn = (height - wz) < curtain[floor, col] * height
    folds = 0.85 + 0.15 * np.sin(wa * 40.0 + 3 * curtain[floor, col])
    pane = np.where(drawn[:, :, None], curtain_color[floor, col] * folds[:, :, None], glass)
    is_frame = (wa < frame) | (wa > width - frame) | (wz < frame) | (wz > height - frame)
    is_frame |= np.abs(wa - width / 2) < frame / 2
    is_frame |= np.abs(wz - 0.62 * height) < frame / 2
    window = np.where(is_frame[:, :, None], np.float32(0.92), pane)
    return np.where(inside[:, :, None], window, tex)


def _texture(kind: str, rng, width_m: float, height_m: float, ppm: float) -> np.ndarray:
    """The texture image (rows, cols, 3) float32 in [0, 1] of a rectangle of this size."""
    shape = (int(round(height_m * ppm)), int(round(width_m * ppm)))
    if kind == "main":
        tex = _blocks(
            rng, shape, 0.62 * ppm, 0.31 * ppm, (0.62, 0.36, 0.28), 0.12, 2.0, (0.78, 0.74, 0.68)
        )
        tex = _grime(rng, tex, 0.35)
        tex = _blobs(rng, tex, 40, 0.55, 0.85)
        tex = _windows(
            rng,
            tex,
            ppm,
            height_m,
            x0=0.45,
            spacing=1.9,
            width=1.1,
            height=1.5,
            floors=3.0,
            sill=0.9,
            skip=lambda a, z: (np.abs(a - 6) < 3.0) & (z < 3),
        )
    elif kind == "wing":
        # Stucco: a warm plaster, weathered at every scale.
        tex = np.ones(shape + (3,), np.float32) * np.float32([0.82, 0.75, 0.60])
        tex = tex * (0.9 + 0.2 * _color_noise(rng, shape, (128, 32)))
        tex = _grime(rng, tex, 0.5)
        tex = _blobs(rng, tex, 32, 0.5, 0.9)
        tex = _windows(
            rng,
            tex,
            ppm,
            height_m,
            x0=0.7,
            spacing=2.2,
            width=1.0,
            height=1.4,
            floors=2.5,
            sill=0.8,
        )
    elif kind == "tower":
        tex = _blocks(
            rng,
            shape,
            0.5 * ppm,
            0.5 * ppm,
            (0.55, 0.57, 0.6),
            0.15,
            2.0,
            (0.35, 0.35, 0.38),
            stagger=False,
        )
        tex = _grime(rng, tex, 0.4)
        tex = _blobs(rng, tex, 24, 0.5, 0.8)
    elif kind == "porch":
        # Horizontal planks, each its own tone, with grain and knots.
        tex = _blocks(
            rng,
            shape,
            2.5 * ppm,
            0.18 * ppm,
            (0.55, 0.40, 0.25),
            0.18,
            1.5,
            (0.2, 0.15, 0.1),
            stagger=False,
        )
        grain = _noise(rng, shape, 4)
        tex = tex * (1 + 0.15 * grain)[:, :, None]
        tex = _blobs(rng, tex, 20, 0.55, 0.9)
    elif kind == "paving":
        tex = _blocks(
            rng,
            shape,
            0.8 * ppm,
            0.8 * ppm,
            (0.58, 0.56, 0.52),
            0.14,
            1.5,
            (0.30, 0.30, 0.28),
            stagger=False,
        )
        tex = _grime(rng, tex, 0.5)
        tex = _blobs(rng, tex, 24, 0.55, 0.7)
    elif kind == "grass":
        tex = np.ones(shape + (3,), np.float32) * np.float32([0.30, 0.50, 0.22])
        tex = tex * (0.8 + 0.4 * _color_noise(rng, shape, (32, 8)))
    else:
        raise ValueError(f"unknown texture kind {kind!r}")
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------------------- scene


def _rect(name, kind, start, end, z0, height, ppm, rng) -> Plane:
    """A vertical rectangle standing on the ground from ``start`` to ``end`` (x, y),
    facing the side to the right of the direction start -> end."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    e1 = np.array([*(end - start), 0.0])
    width = float(np.linalg.norm(e1))
    e1 /= width
    e2 = np.array([0.0, 0.0, 1.0])
    return Plane(
        name,
        np.array([*start, z0]),
        e1,
        e2,
        width,
        height,
        ppm,
        _texture(kind, rng, width, height, ppm),
    )


def _scaled_K(image_size: tuple[int, int]) -> np.ndarray:
    """The course's K for another image size (pixel centres stay at integer coordinates)."""
    if tuple(image_size) == IMAGE_SIZE:
        return COURSE_K.copy()
    sx, sy = image_size[0] / IMAGE_SIZE[0], image_size[1] / IMAGE_SIZE[1]
    K = COURSE_K.copy()
    K[0, 0], K[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    return K


def building_scene(
    seed: int = 0,
    *,
    n_views: int = N_VIEWS,
    image_size: tuple[int, int] = IMAGE_SIZE,
    arc_deg: float = ARC_DEG,
    distortion: tuple[float, float] = (0.0, 0.0),
) -> BuildingScene:
    """The building's rectangles (textures from ``seed``) and its ``n_views`` cameras.

    The geometry is fixed; the seed chooses the textures and jitters the cameras, which
    stand evenly over an arc of ``arc_deg`` degrees in front of the building. The
    defaults give the 5-view dataset. ``image_size`` is (W, H); ``distortion`` (k1, k2).
    """
    seed = int(seed)
    n_views = int(n_views)
    if n_views < 2:
        raise ValueError(f"n_views must be at least 2, got {n_views}")
    width, height = (int(v) for v in image_size)
    if width < 16 or height < 16:
        raise ValueError(f"image_size must be at least 16 x 16, got {tuple(image_size)}")
    k1, k2 = radial_coefficients(distortion)

    def rng(k):  # one stream per rectangle, so textures do not depend on each other
        return np.random.default_rng([seed, k])

    ppm = 64.0
    planes = [
        _rect("main facade", "main", (-6, 0), (6, 0), 0, 9.0, ppm, rng(1)),
        _rect("left wing", "wing", (-10.5, -3.8), (-6, 0), 0, 7.5, ppm, rng(2)),
        _rect("right wing", "wing", (6, 0), (10, -4.2), 0, 7.5, ppm, rng(3)),
        _rect("tower front", "tower", (3.2, -1.4), (5.4, -1.4), 0, 12.0, ppm, rng(4)),
        _rect("tower left", "tower", (3.2, 0), (3.2, -1.4), 0, 12.0, ppm, rng(5)),
        _rect("tower right", "tower", (5.4, -1.4), (5.4, 0), 0, 12.0, ppm, rng(6)),
        _rect("porch front", "porch", (-2.5, -3), (2.5, -3), 0, 3.0, ppm, rng(7)),
        _rect("porch left", "porch", (-2.5, 0), (-2.5, -3), 0, 3.0, ppm, rng(8)),
        _rect("porch right", "porch", (2.5, -3), (2.5, 0), 0, 3.0, ppm, rng(9)),
    ]
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    planes.append(
        Plane(
            "paving",
            np.array([-16.0, -26.0, 0.0]),
            x,
            y,
            32.0,
            30.0,
            40.0,
            _texture("paving", rng(10), 32.0, 30.0, 40.0),
        )
    )
    # Grass far around, a hair below the paving so the paving wins where both are.
    planes.append(
        Plane(
            "grass",
            np.array([-150.0, -150.0, -0.01]),
            x,
            y,
            300.0,
            300.0,
            4.0,
            _texture("grass", rng(11), 300.0, 300.0, 4.0),
        )
    )
    for plane in planes:
        plane.shade = float(0.45 + 0.55 * max(0.0, plane.normal @ SUN))

    # A walk along an arc in front of the building (by default 10 degrees per step),
    # each angle jittered by 15 % of the step.
    r = np.random.default_rng([seed, 100])
    target = np.array([0.0, -1.0, 3.6])
    step = float(arc_deg) / (n_views - 1)
    jitter = 1.5 * step / 10.0
    angles = np.linspace(-0.5 * float(arc_deg), 0.5 * float(arc_deg), n_views)
    angles = np.radians(angles + r.uniform(-jitter, jitter, n_views))
    radius = 17.0 + r.uniform(-1.0, 1.0, n_views)
    Cs = np.column_stack(
        [
            target[0] + radius * np.sin(angles),
            target[1] - radius * np.cos(angles),
            r.uniform(1.5, 1.7, n_views),
        ]
    )
    Rs = np.stack([look_at(C, target + r.normal(0, 0.3, 3)) for C in Cs])
    K = _scaled_K((width, height))
    return BuildingScene(planes, K, Cs, Rs, (width, height), seed, (k1, k2))


# ----------------------------------------------------------------------------- ray casting


def cast_rays(planes: list[Plane], origin: np.ndarray, directions: np.ndarray) -> dict:
    """Nearest hit of rays ``origin + t d`` (``t > 0``) with the rectangles.

    Args:
        origin: (3,) shared ray origin (the camera centre); directions: (N, 3).
    Returns:
        dict with ``t`` (N,) (inf on a miss), ``plane`` (N,) int (-1 on a miss), and ``a``,
        ``b`` (N,) the hit's coordinates in its rectangle.
    """
    # Dot products as sums over the 3 components: a tall (N, 3) @ (3, 3) matmul is
    # oddly slow in some BLAS builds, elementwise arithmetic never is.
    dx, dy, dz = (np.ascontiguousarray(directions[:, k], dtype=np.float64) for k in range(3))
    n = len(dx)
    best_t = np.full(n, np.inf)
    best_plane = np.full(n, -1, dtype=np.int64)
    best_a, best_b = np.zeros(n), np.zeros(n)
    for k, plane in enumerate(planes):  # a loop over rectangles; each is vectorised
        normal = plane.normal
        offset = origin - plane.origin
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(offset @ normal) / (dx * normal[0] + dy * normal[1] + dz * normal[2])
        a = offset @ plane.e1 + t * (dx * plane.e1[0] + dy * plane.e1[1] + dz * plane.e1[2])
        b = offset @ plane.e2 + t * (dx * plane.e2[0] + dy * plane.e2[1] + dz * plane.e2[2])
        hit = (t > 1e-9) & (t < best_t) & (a >= 0) & (a <= plane.width) & (b >= 0)
        hit &= b <= plane.height
        best_t[hit], best_plane[hit], best_a[hit], best_b[hit] = t[hit], k, a[hit], b[hit]
    return {"t": best_t, "plane": best_plane, "a": best_a, "b": best_b}


def _sample_texture(plane: Plane, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bilinear texture colour (M, 3) at rectangle coordinates ``a``, ``b`` (M,)."""
    m = len(a)
    if m == 0:
        return np.zeros((0, 3), np.float32)
    # cv2.remap wants 2-D maps no wider than SHRT_MAX: lay the M lookups out in rows.
    width = 4096
    rows = -(-m // width)
    map_x = np.zeros(rows * width, np.float32)
    map_y = np.zeros(rows * width, np.float32)
    map_x[:m] = a * plane.ppm - 0.5
    map_y[:m] = (plane.height - b) * plane.ppm - 0.5
    out = cv2.remap(
        plane.texture,
        map_x.reshape(rows, width),
        map_y.reshape(rows, width),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REFLECT,
    )
    return out.reshape(-1, 3)[:m]


def _pixel_rays(
    K: np.ndarray, R: np.ndarray, u: np.ndarray, v: np.ndarray, distortion=(0.0, 0.0)
) -> np.ndarray:
    """World directions (N, 3) of the rays through pixels ``u``, ``v`` (N,)."""
    if distortion[0] == 0 and distortion[1] == 0:
        M = np.linalg.inv(K).T @ R  # row-wise R^T K^-1 [u, v, 1]
        return u[:, None] * M[0] + v[:, None] * M[1] + M[2]
    K_inv = np.linalg.inv(K)
    n = u[:, None] * K_inv[:, 0] + v[:, None] * K_inv[:, 1] + K_inv[:, 2]
    n_u = apply_radial(n[:, :2] / n[:, 2:], distortion)
    return n_u[:, :1] * R[0] + n_u[:, 1:] * R[1] + R[2]


def project_distorted(scene: BuildingScene, index: int, X: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of world points ``X`` (N, 3) in view ``index`` (0-based), with the
    scene's distortion (``project`` itself when there is none)."""
    K, C, R = scene.K, scene.Cs[index], scene.Rs[index]
    if scene.distortion[0] == 0 and scene.distortion[1] == 0:
        return project(K, C, R, X)
    camera = (np.asarray(X, dtype=np.float64) - C) @ R.T
    n = invert_radial(camera[:, :2] / camera[:, 2:], scene.distortion)
    return n @ K[:2, :2].T + K[:2, 2]


def _shade(scene: BuildingScene, hits: dict, directions: np.ndarray) -> np.ndarray:
    """Colour (N, 3) float32 of each ray: shaded texture of its rectangle, or the sky."""
    up = directions[:, 2] / np.linalg.norm(directions, axis=1)
    sky_mix = np.clip(up * 2.5, 0, 1).astype(np.float32)[:, None]
    color = SKY_HORIZON * (1 - sky_mix) + SKY_ZENITH * sky_mix
    for k, plane in enumerate(scene.planes):
        mask = hits["plane"] == k
        color[mask] = _sample_texture(plane, hits["a"][mask], hits["b"][mask]) * plane.shade
    return color


def render_view(scene: BuildingScene, index: int) -> np.ndarray:
    """Render camera ``index`` (0-based) as an (H, W, 3) uint8 RGB image.

    Each pixel averages 2 x 2 rays at ``(u +- 0.25, v +- 0.25)``, pixel centres at integer
    coordinates.
    """
    width, height = scene.image_size
    s = SUPERSAMPLE
    us = (np.arange(width * s) + 0.5) / s - 0.5
    vs = (np.arange(height * s) + 0.5) / s - 0.5
    u, v = np.meshgrid(us, vs)
    directions = _pixel_rays(scene.K, scene.Rs[index], u.ravel(), v.ravel(), scene.distortion)
    hits = cast_rays(scene.planes, scene.Cs[index], directions)
    color = _shade(scene, hits, directions).reshape(height, s, width, s, 3).mean(axis=(1, 3))
    return np.clip(np.round(color * 255.0), 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- tracks


def _visibility(scene: BuildingScene, X: np.ndarray, plane_of: np.ndarray) -> np.ndarray:
    """(P, V) bool: point seen by camera (inside the image, facing it, not occluded)."""
    normals = np.stack([p.normal for p in scene.planes])[plane_of]
    seen = np.zeros((len(X), len(scene.Cs)), dtype=bool)
    width, height = scene.image_size
    for c, (C, R) in enumerate(zip(scene.Cs, scene.Rs, strict=True)):
        to_camera = C - X
        distance = np.linalg.norm(to_camera, axis=1)
        facing = np.sum(normals * to_camera, axis=1) / distance > MIN_FACING_COS
        in_front = (X - C) @ R[2] > 0.1
        x = project_distorted(scene, c, X)
        inside = (x[:, 0] >= BORDER_PX - 0.5) & (x[:, 0] <= width - 0.5 - BORDER_PX)
        inside &= (x[:, 1] >= BORDER_PX - 0.5) & (x[:, 1] <= height - 0.5 - BORDER_PX)
        hits = cast_rays(scene.planes, C, X - C)  # the point itself is at t = 1
        unoccluded = (hits["plane"] == plane_of) | (hits["t"] >= 1 - 1e-6)
        seen[:, c] = facing & in_front & inside & unoccluded
    return seen


def _sample_points(scene: BuildingScene, rng, n_tracks: int, dropout: float):
    """Points on visible surfaces, their rectangles and (P, V) observation masks."""
    width, height = scene.image_size
    per_view = n_tracks  # generous: some miss, some are seen only once
    X, plane_of = [], []
    for C, R in zip(scene.Cs, scene.Rs, strict=True):
        u = rng.uniform(BORDER_PX, width - 1 - BORDER_PX, per_view)
        v = rng.uniform(BORDER_PX, height - 1 - BORDER_PX, per_view)
        d = _pixel_rays(scene.K, R, u, v, scene.distortion)
        hits = cast_rays(scene.planes, C, d)
        # The far grass has no features worth tracking (and is nearly at the horizon).
        ok = (hits["plane"] >= 0) & (hits["plane"] != len(scene.planes) - 1)
        X.append(C + hits["t"][ok, None] * d[ok])
        plane_of.append(hits["plane"][ok])
    X, plane_of = np.concatenate(X), np.concatenate(plane_of)
    seen = _visibility(scene, X, plane_of)
    seen &= rng.random(seen.shape) >= dropout
    keep = np.flatnonzero(seen.sum(axis=1) >= 2)
    if len(keep) < n_tracks:
        raise RuntimeError(f"only {len(keep)} points seen twice, wanted {n_tracks}")
    keep = rng.permutation(keep)[:n_tracks]
    X, plane_of, seen = X[keep], plane_of[keep], seen[keep]
    # Number points in file order: by first image, then as sampled.
    order = np.argsort(np.argmax(seen, axis=1), kind="stable")
    return X[order], plane_of[order], seen[order]


def _point_colors(scene: BuildingScene, X: np.ndarray, plane_of: np.ndarray) -> np.ndarray:
    colors = np.zeros((len(X), 3), np.float32)
    for k, plane in enumerate(scene.planes):
        mask = plane_of == k
        rel = X[mask] - plane.origin
        colors[mask] = _sample_texture(plane, rel @ plane.e1, rel @ plane.e2) * plane.shade
    return np.clip(np.round(colors * 255), 0, 255).astype(np.uint8)


def _round(array, decimals: int) -> list:
    return np.round(np.asarray(array, dtype=np.float64), decimals).tolist()


def _json_text(value, indent: int = 0) -> str:
    """JSON with objects indented and each list of numbers (or list of such lists, one
    per line) kept compact, so the file is small and still readable."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    if isinstance(value, dict):
        items = [f"{inner}{json.dumps(k)}: {_json_text(v, indent + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list) and value and isinstance(value[0], (dict, list)):
        if all(
            isinstance(v, list) and all(not isinstance(e, (list, dict)) for e in v) for v in value
        ):
            return "[\n" + ",\n".join(inner + json.dumps(v) for v in value) + "\n" + pad + "]"
        parts = [inner + _json_text(v, indent + 1) for v in value]
        return "[\n" + ",\n".join(parts) + "\n" + pad + "]"
    return json.dumps(value)


def write_building(
    folder,
    *,
    seed: int = 0,
    noise_px: float = 0.5,
    outlier_fraction: float = 0.10,
    images: bool = True,
    n_tracks: int = 3000,
    dropout: float = 0.2,
    outlier_min_px: float = 10.0,
    n_views: int = N_VIEWS,
    image_size: tuple[int, int] = IMAGE_SIZE,
    arc_deg: float = ARC_DEG,
    distortion: tuple[float, float] | None = None,
) -> Path:
    """Write the building dataset into ``folder`` (created if needed); returns the folder.

    Files: ``calibration.txt``, ``matching1.txt ... matching{V-1}.txt`` (via
    ``course.data.sfm_dataset.write_sfm_dataset``), ``1.png ... V.png`` when
    ``images`` is true, and ``ground_truth.json`` (see the module docstring). ``n_views``,
    ``image_size``, ``arc_deg`` and ``distortion`` (k1, k2) go to ``building_scene``; with
    a ``distortion`` (even (0, 0)) ``ground_truth.json`` also holds ``k1``, ``k2`` and
    ``distortion_model``, and ``calibration.txt`` is still the K of the pinhole part.
    Deterministic: the same arguments give byte-identical text files and identical pixels.
    """
    if noise_px < 0:
        raise ValueError(f"noise_px must be >= 0, got {noise_px}")
    if not 0 <= outlier_fraction < 1:
        raise ValueError(f"outlier_fraction must be in [0, 1), got {outlier_fraction}")
    if not 0 <= dropout < 1:
        raise ValueError(f"dropout must be in [0, 1), got {dropout}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    scene = building_scene(
        seed,
        n_views=n_views,
        image_size=image_size,
        arc_deg=arc_deg,
        distortion=(0.0, 0.0) if distortion is None else distortion,
    )
    n_views = scene.n_views
    rng = np.random.default_rng([int(seed), 200])
    X, plane_of, seen = _sample_points(scene, rng, int(n_tracks), dropout)
    colors = _point_colors(scene, X, plane_of)

    # Observations ordered point by point, cameras increasing: the first of each point
    # is its row's own observation, the rest its triples.
    point_idx, camera_idx = np.nonzero(seen)
    uv_true = np.zeros((len(point_idx), 2))
    for c in range(n_views):
        here = camera_idx == c
        uv_true[here] = project_distorted(scene, c, X[point_idx[here]])
    uv = uv_true + rng.normal(0.0, noise_px, uv_true.shape)
    is_first = np.r_[True, point_idx[1:] != point_idx[:-1]]
    first = np.flatnonzero(is_first)[point_idx]  # index of each observation's row start

    triples = np.flatnonzero(~is_first)
    F_pair = np.zeros((n_views, n_views, 3, 3))
    for i in range(n_views):
        for j in range(i + 1, n_views):
            F_pair[i, j] = fundamental_from_poses(
                scene.K, scene.Cs[i], scene.Rs[i], scene.K, scene.Cs[j], scene.Rs[j]
            )

    def epipolar_distance(k, pixels):
        obs = triples[k]
        F = F_pair[camera_idx[first[obs]], camera_idx[obs]]
        return sampson_error_px(F, uv[first[obs]], pixels)

    is_outlier = np.zeros(len(uv), dtype=bool)
    n_outliers = int(round(outlier_fraction * len(triples)))
    if n_outliers:
        k, pixels = place_outliers(
            rng, n_outliers, len(triples), scene.image_size, epipolar_distance, outlier_min_px
        )
        uv[triples[k]] = pixels
        is_outlier[triples[k]] = True

    starts = np.flatnonzero(is_first)
    ends = np.r_[starts[1:], len(point_idx)]
    rows = [  # text is written row by row
        (
            int(camera_idx[s]) + 1,
            colors[p].tolist(),
            [
                (int(c) + 1, float(a), float(b))
                for c, (a, b) in zip(camera_idx[s:e], uv[s:e], strict=True)
            ],
        )
        for p, (s, e) in enumerate(zip(starts, ends, strict=True))
    ]
    write_sfm_dataset(folder, scene.K, rows, n_images=n_views)

    first_image = camera_idx[starts] + 1
    matching = []
    for image_id in range(1, n_views):
        points = np.flatnonzero(first_image == image_id)
        matching.append(
            {
                "file": f"matching{image_id}.txt",
                "image_id": image_id,
                "point_id": points.tolist(),
                "outlier": [
                    is_outlier[starts[p] + 1 : ends[p]].astype(int).tolist() for p in points
                ],
            }
        )
    truth = {
        "generator": "data_synthetic.building.write_building",
        "seed": int(seed),
        "noise_px": float(noise_px),
        "outlier_fraction": float(outlier_fraction),
        "outlier_min_px": float(outlier_min_px),
        "dropout": float(dropout),
        "image_size": list(scene.image_size),
        "K": scene.K.tolist(),
    }
    if distortion is not None:
        truth["k1"], truth["k2"] = scene.distortion
        truth["distortion_model"] = DISTORTION_MODEL
    truth |= {
        "cameras": [
            {"image_id": c + 1, "C": _round(scene.Cs[c], 9), "R": _round(scene.Rs[c], 12)}
            for c in range(n_views)
        ],
        "points": {"X": _round(X, 6), "color": colors.tolist()},
        "matching": matching,
    }
    (folder / "ground_truth.json").write_text(_json_text(truth) + "\n", newline="\n")

    if images:
        import imageio.v3 as iio

        for c in range(n_views):
            iio.imwrite(folder / f"{c + 1}.png", render_view(scene, c))
    return folder
