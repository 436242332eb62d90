"""A synthetic NeRF scene in the format of the original ``nerf_synthetic`` datasets.

An analytic scene rendered exactly in NumPy: a few solid primitives with closed-form ray
intersection (a pedestal box, a rotated box, a capped vertical cylinder and two spheres),
all inside the sphere of radius ``SCENE_RADIUS`` = 1.3 around the origin, on nothing (a
transparent background). World z is up; lengths are scene units.

Appearance: each primitive has a smooth procedural colour texture (smoothed stripes or
checkers, period 0.2-0.5 units, i.e. about 7-17 pixels at 100 x 100, blended with a gentle
gradient), lit by one directional light ``LIGHT_DIRECTION`` (no shadows)::

    colour = albedo * (AMBIENT + (1 - AMBIENT) * max(n.l, 0))
             + SPECULAR * max(n.h, 0) ** SHININESS * [n.l > 0]

with ``n`` the outward normal, ``l`` the direction to the light, ``v`` the direction to the
camera and ``h = normalise(l + v)`` (Blinn-Phong), clipped to [0, 1]. The specular term
depends on the viewing direction, so a NeRF needs its direction input to fit the images.

Cameras follow the Blender/OpenGL convention of the NeRF datasets: ``transform_matrix`` is
camera-to-world, the camera looks down its -z axis with +y up; every camera stands at
distance ``CAMERA_RADIUS`` = 4 from the origin and looks at it, with world +z up in the
image. Train and val cameras are drawn at random on the upper hemisphere (uniform on the
sphere for ``z / 4`` in [0.05, 0.95]) from ``SEED`` (train first, then val); test cameras
walk an orbit at 30 degrees of elevation, ``2 pi / n_test`` apart, as the Blender test
sets do. ``camera_angle_x`` is 0.6911112070083618 (the Blender scenes' value), so
``f = 0.5 W / tan(0.5 camera_angle_x)``, ``cx = W / 2``, ``cy = H / 2``, and the ray of
pixel (column i, row j) through the point (u, v) of the image has the camera-frame
direction ``((u - cx) / f, -(v - cy) / f, -1)``; the pixel's centre is (i + 0.5, j + 0.5).

Rendering: every pixel is sampled by ``samples x samples`` rays on a regular sub-pixel grid
(the centres of the strata, offsets ``(k + 0.5) / samples``), each taking the shaded colour
of its nearest hit. The pixel's alpha is the fraction of its rays that hit; its colour is
the mean colour of the rays that hit (straight, not premultiplied, as PNG RGBA stores it),
0 where none hit. So compositing on white, ``rgb * a + (1 - a)``, gives the anti-aliased
image over white. Images are written as 8-bit RGBA PNG.

Files, as in ``nerf_synthetic``::

    transforms_train.json, transforms_val.json, transforms_test.json
        {"camera_angle_x": ..., "frames": [{"file_path": "./train/r_0", "rotation": ...,
         "transform_matrix": [[4 rows of 4]]}, ...]}
    train/r_K.png, val/r_K.png, test/r_K.png
    test/r_K_depth.npy    float32 (H, W): the z-depth (along the camera's -z axis) of the
                          nearest hit of the ray through the pixel's centre, inf where it
                          hits nothing; this is also the ray parameter t of the NeRF ray
                          with camera-frame z = -1
    scene.json            the primitives, the light and shading constants, near, far,
                          radii, seed, resolution and view counts

Primitives in ``scene.json`` (and ``PRIMITIVES``): ``sphere`` {center, radius}; ``box``
{center, half_size, axes} where ``axes`` is the box-to-world rotation (its columns are the
box's axes), the box being ``|axes^T (x - center)| <= half_size``; ``cylinder`` {center
(x, y of its vertical axis), radius, z_min, z_max}, closed by its two caps.

``file_path`` has no extension (readers append ``.png``). ``rotation`` is 0 for the random
views and the orbit step for the test views (the Blender files carry such a key; readers
ignore it). Matrices are rounded to 12 decimals before anything is rendered from them, so
the JSON describes the images exactly. Every hit lies in [``NEAR``, ``FAR``] = [2, 6] along
its ray (asserted while rendering). The generator is deterministic: a regeneration gives
the same files.

Public API
----------
``write_nerf_scene(out_dir, size=100, n_train=100, n_val=10, n_test=20, samples=4) -> Path``
``scene_description() -> dict``                       what ``scene.json`` holds, less views
``camera_poses(split, n) -> (n, 4, 4)``                the cameras of a split (``"train"``,
                                                       ``"val"`` or ``"test"``)
``render_view(c2w, size, samples=4, specular=True) -> (H, W, 4) uint8``   RGBA image
``render_depth(c2w, size) -> (H, W) float32``           z-depth at the pixel centres
``cast(origins, directions) -> (t, primitive)``         nearest hit of each ray
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = [
    "CAMERA_ANGLE_X",
    "CAMERA_RADIUS",
    "FAR",
    "NEAR",
    "PRIMITIVES",
    "SCENE_RADIUS",
    "SEED",
    "camera_poses",
    "cast",
    "render_depth",
    "render_view",
    "scene_description",
    "write_nerf_scene",
]

CAMERA_ANGLE_X = 0.6911112070083618
CAMERA_RADIUS = 4.0
SCENE_RADIUS = 1.3
NEAR, FAR = 2.0, 6.0
SEED = 549
TEST_ELEVATION_DEG = 30.0

LIGHT_DIRECTION = (0.4, -0.55, 0.75)  # towards the light; normalised below
AMBIENT = 0.3
SPECULAR = 0.45
SHININESS = 40.0

_YAW = math.radians(35.0)
PRIMITIVES: tuple[dict, ...] = (
    {
        "name": "pedestal",
        "type": "box",
        "center": [0.0, 0.0, -0.35],
        "half_size": [0.75, 0.75, 0.15],
        "axes": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    },
    {"name": "ball", "type": "sphere", "center": [0.3, 0.25, 0.15], "radius": 0.35},
    {
        "name": "column",
        "type": "cylinder",
        "center": [-0.35, -0.3],
        "radius": 0.22,
        "z_min": -0.2,
        "z_max": 0.65,
    },
    {
        "name": "crate",
        "type": "box",
        "center": [0.4, -0.4, 0.0],
        "half_size": [0.16, 0.16, 0.2],
        # Box-to-world rotation (its columns are the box's axes): 35 degrees about z.
        "axes": [
            [round(math.cos(_YAW), 12), round(-math.sin(_YAW), 12), 0.0],
            [round(math.sin(_YAW), 12), round(math.cos(_YAW), 12), 0.0],
            [0.0, 0.0, 1.0],
        ],
    },
    {"name": "moon", "type": "sphere", "center": [-0.1, 0.45, 0.55], "radius": 0.18},
)


# ----------------------------------------------------------------------------- helpers


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Elementwise, not BLAS: the same bits on every CPU.
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(_dot(v, v))[..., None]


def _mix(a, b, s: np.ndarray) -> np.ndarray:
    """``a (1 - s) + b s`` for colours ``a``, ``b`` and weights ``s`` (N,) -> (N, 3)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a + (b - a) * s[:, None]


def _smooth_square(x: np.ndarray, sharpness: float = 2.5) -> np.ndarray:
    """A smoothed square wave of period 1 with values in (0, 1)."""
    return 0.5 + 0.5 * np.tanh(sharpness * np.sin(2.0 * np.pi * x))


def _to_local(points: np.ndarray, center, axes) -> np.ndarray:
    """World points -> the frame of a box (``axes`` columns are its axes in the world)."""
    A = np.asarray(axes, float)
    p = points - np.asarray(center, float)
    return np.stack(
        [p[:, 0] * A[0, k] + p[:, 1] * A[1, k] + p[:, 2] * A[2, k] for k in range(3)], 1
    )


def _to_world(vectors: np.ndarray, axes) -> np.ndarray:
    A = np.asarray(axes, float)
    return np.stack([_dot(vectors, A[k]) for k in range(3)], 1)


# ----------------------------------------------------------------------------- intersection


def _hit_sphere(prim: dict, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    oc = o - np.asarray(prim["center"], float)
    a = _dot(d, d)
    b = _dot(d, oc)
    c = _dot(oc, oc) - prim["radius"] ** 2
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = (-b - root) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _hit_box(prim: dict, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    ol = _to_local(o, prim["center"], prim["axes"])
    dl = _to_local(d, (0.0, 0.0, 0.0), prim["axes"])
    h = np.asarray(prim["half_size"], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-h - ol) / dl
        t2 = (h - ol) / dl
    t_near = np.max(np.minimum(t1, t2), axis=1)
    t_far = np.min(np.maximum(t1, t2), axis=1)
    return np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)


def _hit_cylinder(prim: dict, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    cx, cy = prim["center"]
    r, z0, z1 = prim["radius"], prim["z_min"], prim["z_max"]
    ox, oy = o[:, 0] - cx, o[:, 1] - cy
    dx, dy = d[:, 0], d[:, 1]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z = o[:, 2] + t_side * d[:, 2]
        t_side = np.where(
            (disc >= 0) & (a > 0) & (t_side > 0) & (z >= z0) & (z <= z1), t_side, np.inf
        )
        best = t_side
        for z_cap in (z0, z1):
            t_cap = (z_cap - o[:, 2]) / d[:, 2]
            x = ox + t_cap * dx
            y = oy + t_cap * dy
            ok = (t_cap > 0) & (x * x + y * y <= r * r)
            best = np.minimum(best, np.where(ok, t_cap, np.inf))
    return best


_HIT = {"sphere": _hit_sphere, "box": _hit_box, "cylinder": _hit_cylinder}


def cast(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of each ray ``origins + t directions`` (N, 3) with the scene.

    Returns ``t`` (N,), inf where a ray hits nothing, and the index in ``PRIMITIVES`` of the
    hit primitive (N,), -1 where none. ``directions`` need not be unit vectors.
    """
    ts = np.stack([_HIT[p["type"]](p, origins, directions) for p in PRIMITIVES])
    index = np.argmin(ts, axis=0)
    t = np.take_along_axis(ts, index[None], 0)[0]
    return t, np.where(np.isfinite(t), index, -1)


# ----------------------------------------------------------------------------- appearance


def _normal_and_albedo(k: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normal and texture colour (M, 3) of primitive ``k`` at surface points."""
    prim = PRIMITIVES[k]
    name = prim["name"]
    if prim["type"] == "sphere":
        q = (p - np.asarray(prim["center"], float)) / prim["radius"]
        normal = _normalise(q)
        phi = np.arctan2(q[:, 1], q[:, 0])
        if name == "ball":  # spiral stripes, orange on cream, darker towards the bottom
            s = _smooth_square(1.5 * q[:, 2] + 2.0 * phi / (2.0 * np.pi))
            albedo = _mix((0.98, 0.9, 0.72), (0.92, 0.45, 0.12), s)
            albedo *= (0.85 + 0.15 * q[:, 2])[:, None]
        else:  # the moon: a blue checker on latitude / longitude
            s = _smooth_square(3.0 * phi / (2.0 * np.pi)) * 2 - 1
            s = 0.5 + 0.5 * s * (_smooth_square(0.75 * q[:, 2]) * 2 - 1)
            albedo = _mix((0.2, 0.3, 0.75), (0.7, 0.8, 0.95), s)
        return normal, albedo
    if prim["type"] == "box":
        q = _to_local(p, prim["center"], prim["axes"])
        h = np.asarray(prim["half_size"], float)
        axis = np.argmax(np.abs(q) / h, axis=1)
        local_normal = np.zeros_like(q)
        rows = np.arange(len(q))
        local_normal[rows, axis] = np.sign(q[rows, axis])
        normal = _to_world(local_normal, prim["axes"])
        if name == "pedestal":  # a sand / teal checker, shaded by a gradient in x
            s = (_smooth_square(q[:, 0] / 0.5 + 0.25) * 2 - 1) * (
                _smooth_square(q[:, 1] / 0.5 + 0.25) * 2 - 1
            )
            albedo = _mix((0.88, 0.84, 0.7), (0.22, 0.47, 0.55), 0.5 + 0.5 * s)
            albedo *= (0.9 + 0.1 * q[:, 0] / h[0])[:, None]
        else:  # the crate: diagonal green / purple stripes
            s = _smooth_square((q[:, 0] + q[:, 1] + q[:, 2]) / 0.2)
            albedo = _mix((0.25, 0.7, 0.35), (0.5, 0.3, 0.78), s)
        return normal, albedo
    # the column: red and white rings on the side, concentric rings on the caps
    cx, cy = prim["center"]
    x, y = p[:, 0] - cx, p[:, 1] - cy
    rho = np.sqrt(x * x + y * y)
    on_cap = (np.abs(p[:, 2] - prim["z_max"]) < 1e-9) | (np.abs(p[:, 2] - prim["z_min"]) < 1e-9)
    on_cap &= rho < prim["radius"] * (1 - 1e-9)
    side = np.stack([x, y, np.zeros_like(x)], 1) / prim["radius"]
    cap = np.zeros_like(p)
    cap[:, 2] = np.where(p[:, 2] > 0.5 * (prim["z_min"] + prim["z_max"]), 1.0, -1.0)
    normal = np.where(on_cap[:, None], cap, side)
    phi = np.arctan2(y, x)
    s_side = _smooth_square((p[:, 2] - prim["z_min"]) / 0.2)
    s_cap = _smooth_square(rho / 0.1)
    s = np.where(on_cap, s_cap, s_side)
    albedo = _mix((0.95, 0.94, 0.9), (0.8, 0.15, 0.2), s)
    albedo *= (0.85 + 0.15 * np.cos(phi))[:, None]
    return normal, albedo


def _shade(
    k: int, p: np.ndarray, d: np.ndarray, specular: bool = True
) -> np.ndarray:  # (M, 3) in [0, 1]
    normal, albedo = _normal_and_albedo(k, p)
    light = _normalise(np.asarray(LIGHT_DIRECTION, float))
    n_dot_l = _dot(normal, light)
    colour = albedo * (AMBIENT + (1.0 - AMBIENT) * np.maximum(n_dot_l, 0.0))[:, None]
    if specular:
        half = _normalise(light - _normalise(d))
        highlight = np.maximum(_dot(normal, half), 0.0) ** SHININESS * (n_dot_l > 0)
        colour = colour + SPECULAR * highlight[:, None]
    return np.clip(colour, 0.0, 1.0)


# ----------------------------------------------------------------------------- cameras


def _focal(size: int) -> float:
    return 0.5 * size / math.tan(0.5 * CAMERA_ANGLE_X)


def _look_at_origin(center: tuple[float, float, float]) -> np.ndarray:
    """OpenGL camera-to-world at ``center`` looking at the origin, world z up in the image."""
    x, y, z = center
    n = math.sqrt(x * x + y * y + z * z)
    back = (x / n, y / n, z / n)  # the camera's +z points away from the target
    right = (-back[1], back[0], 0.0)  # up x back with up = (0, 0, 1)
    m = math.sqrt(right[0] ** 2 + right[1] ** 2)
    right = (right[0] / m, right[1] / m, 0.0)
    up = (
        back[1] * right[2] - back[2] * right[1],
        back[2] * right[0] - back[0] * right[2],
        back[0] * right[1] - back[1] * right[0],
    )
    c2w = [[right[i], up[i], back[i], center[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
    return np.array([[round(v, 12) + 0.0 for v in row] for row in c2w])


def _on_sphere(z_unit: float, azimuth: float) -> tuple[float, float, float]:
    ring = math.sqrt(1.0 - z_unit * z_unit)
    return (
        CAMERA_RADIUS * ring * math.cos(azimuth),
        CAMERA_RADIUS * ring * math.sin(azimuth),
        CAMERA_RADIUS * z_unit,
    )


def camera_poses(split: str, n: int, *, n_train: int = 100) -> np.ndarray:
    """The camera-to-world matrices (n, 4, 4) of a split.

    ``"train"`` and ``"val"`` come from one generator seeded with ``SEED``: ``n_train``
    train views are drawn first, then the val views (so the val views depend on
    ``n_train``); ``"test"`` is the orbit at ``TEST_ELEVATION_DEG``.
    """
    if split == "test":
        z_unit = math.sin(math.radians(TEST_ELEVATION_DEG))
        return np.stack(
            [_look_at_origin(_on_sphere(z_unit, 2 * math.pi * k / n)) for k in range(n)]
        )
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train', 'val' or 'test', got {split!r}")
    rng = np.random.default_rng(SEED)
    draws = rng.uniform(size=(n_train + (n if split == "val" else 0), 2))
    draws = draws[:n] if split == "train" else draws[n_train:]
    return np.stack(
        [
            _look_at_origin(_on_sphere(0.05 + 0.9 * float(u), 2 * math.pi * float(v)))
            for u, v in draws
        ]
    )


def _rays(
    c2w: np.ndarray, size: int, offsets: np.ndarray, rows: range | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the points (i + offset_u, j + offset_v) of every pixel of ``rows``.

    Pixel-major: the S = len(offsets) rays of pixel (row j, column 0) first, then column 1.
    """
    f, c = _focal(size), 0.5 * size
    rows = range(size) if rows is None else rows
    j, i = np.meshgrid(np.asarray(rows, dtype=float), np.arange(size, dtype=float), indexing="ij")
    u = (i[..., None] + offsets[:, 0]).reshape(-1)
    v = (j[..., None] + offsets[:, 1]).reshape(-1)
    x, y = (u - c) / f, -(v - c) / f
    R = c2w[:3, :3]
    d = np.stack([x * R[k, 0] + y * R[k, 1] - R[k, 2] for k in range(3)], 1)
    return np.broadcast_to(c2w[:3, 3], d.shape).copy(), d


def _check_range(t: np.ndarray) -> None:
    hit = t[np.isfinite(t)]
    if len(hit) and not (hit.min() > NEAR and hit.max() < FAR):
        raise AssertionError(f"hits from t = {hit.min():.3f} to {hit.max():.3f}, outside [2, 6]")


def render_view(c2w, size: int, samples: int = 4, specular: bool = True) -> np.ndarray:
    """The RGBA image (size, size, 4) uint8 of the camera ``c2w`` (OpenGL camera-to-world).

    ``samples x samples`` rays per pixel; alpha is the fraction that hit, colour the mean
    colour of those that hit. ``specular=False`` leaves out the highlight (for checks).
    """
    c2w = np.asarray(c2w, float)
    grid = (np.arange(samples) + 0.5) / samples
    offsets = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2)[:, ::-1]
    rgb_sum = np.zeros((size * size, 3))
    hits = np.zeros(size * size)
    rows_per_chunk = max(1, 2**17 // (size * samples * samples))
    S = samples * samples
    for row in range(0, size, rows_per_chunk):
        rows = min(rows_per_chunk, size - row)
        o, d = _rays(c2w, size, offsets, range(row, row + rows))
        t, index = cast(o, d)
        _check_range(t)
        colour = np.zeros_like(o)
        for k in range(len(PRIMITIVES)):
            mask = index == k
            if mask.any():
                colour[mask] = _shade(k, o[mask] + t[mask, None] * d[mask], d[mask], specular)
        pixels = slice(row * size, (row + rows) * size)
        rgb_sum[pixels] = colour.reshape(-1, S, 3).sum(1)
        hits[pixels] = (index >= 0).reshape(-1, S).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = np.where(hits[:, None] > 0, rgb_sum / hits[:, None], 0.0)
    rgba = np.concatenate([rgb, (hits / S)[:, None]], 1).reshape(size, size, 4)
    return np.round(np.clip(rgba, 0.0, 1.0) * 255.0).astype(np.uint8)


def render_depth(c2w, size: int) -> np.ndarray:
    """The z-depth (size, size) float32 of the nearest hit through each pixel's centre.

    inf where the ray hits nothing. With directions of camera-frame z = -1 this is the ray
    parameter t of the hit.
    """
    o, d = _rays(np.asarray(c2w, float), size, np.array([[0.5, 0.5]]))
    t, _ = cast(o, d)
    _check_range(t)
    return t.reshape(size, size).astype(np.float32)


# ----------------------------------------------------------------------------- files


def scene_description() -> dict:
    """The scene's geometry, light and constants (``scene.json`` less the views)."""
    return {
        "generator": "data_synthetic.nerf_scene.write_nerf_scene",
        "primitives": [dict(p) for p in PRIMITIVES],
        "light_direction": list(LIGHT_DIRECTION),
        "ambient": AMBIENT,
        "specular": SPECULAR,
        "shininess": SHININESS,
        "scene_radius": SCENE_RADIUS,
        "camera_radius": CAMERA_RADIUS,
        "camera_angle_x": CAMERA_ANGLE_X,
        "test_elevation_deg": TEST_ELEVATION_DEG,
        "near": NEAR,
        "far": FAR,
        "seed": SEED,
        "world_up": [0.0, 0.0, 1.0],
    }


def _json_text(value) -> str:
    return json.dumps(value, indent=4) + "\n"


def write_nerf_scene(
    out_dir,
    size: int = 100,
    n_train: int = 100,
    n_val: int = 10,
    n_test: int = 20,
    samples: int = 4,
) -> Path:
    """Render the scene into ``out_dir`` in the ``nerf_synthetic`` layout; returns ``out_dir``.

    ``size`` is the width and height in pixels, ``samples`` the sub-pixel rays per side.
    """
    import imageio.v3 as iio

    if size < 1 or samples < 1 or min(n_train, n_val, n_test) < 1:
        raise ValueError("size, samples and every view count must be at least 1")
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    counts = {"train": n_train, "val": n_val, "test": n_test}
    for split, n in counts.items():
        (folder / split).mkdir(exist_ok=True)
        poses = camera_poses(split, n, n_train=n_train)
        step = 2 * math.pi / n if split == "test" else 0.0
        frames = []
        for k, c2w in enumerate(poses):
            frames.append(
                {
                    "file_path": f"./{split}/r_{k}",
                    "rotation": step,
                    "transform_matrix": c2w.tolist(),
                }
            )
            iio.imwrite(folder / split / f"r_{k}.png", render_view(c2w, size, samples))
            if split == "test":
                np.save(folder / split / f"r_{k}_depth.npy", render_depth(c2w, size))
        transforms = {"camera_angle_x": CAMERA_ANGLE_X, "frames": frames}
        (folder / f"transforms_{split}.json").write_text(_json_text(transforms), newline="\n")
    description = scene_description()
    description.update(
        {"width": size, "height": size, "samples_per_pixel": samples * samples}
        | {f"n_{split}": n for split, n in counts.items()}
    )
    (folder / "scene.json").write_text(_json_text(description), newline="\n")
    return folder
