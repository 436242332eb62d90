"""Reader of Blender-format NeRF datasets (the layout of the original ``nerf_synthetic``).

A dataset is a folder ``root`` holding ``transforms_{train,val,test}.json`` and the
images they name::

    {"camera_angle_x": 0.69..., "frames": [{"file_path": "./train/r_0",
     "transform_matrix": [[4 rows of 4]], ...}, ...]}

- ``file_path`` is relative to ``root``; without an image extension ``.png`` is appended
  (the Blender scenes), with one (``.png``, ``.jpg``, ``.jpeg``, as nerfstudio writes)
  it is used as it is. Other files beside the images (the Blender test split's
  ``r_0_depth_0000.png``, ``r_0_normal_0000.png``) and other keys (``rotation``) are
  ignored.
- ``transform_matrix`` is camera-to-world in the Blender/OpenGL convention: the camera
  looks down its -z axis with +y up (``course.provided.geometry.opengl_to_opencv``
  converts to OpenCV's camera). It must be rigid: its upper-left 3 x 3 a rotation
  (``R^T R = I`` within ``ROTATION_TOLERANCE``, determinant +1), so an all-zero matrix,
  a scaled or sheared one, or a reflection is refused.
- Images are colour images, all of one size, read by Pillow and converted to straight
  RGBA by ``Image.convert("RGBA")`` (one path for every kind, :func:`_read_image`): RGB
  and RGBA (8-bit, as the Blender scenes; a 16-bit PNG Pillow reads at 8 bits, its high
  bytes, so 65535 is 1), a palette image (its transparency, when it has one, is its
  alpha), CMYK (a JPEG from print software: converted to RGB), YCbCr. A greyscale image is
  refused. With ``white_background`` the colour is composited on white,
  ``rgb * a + (1 - a)`` (the original ``white_bkgd``), else on black, ``rgb * a``; an
  image without alpha has alpha 1.
- Intrinsics: ``focal = 0.5 W / tan(0.5 camera_angle_x)`` for both axes and the principal
  point at the image centre, ``K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]]`` (the pixel
  (column i, row j) has its centre at (i + 0.5, j + 0.5)). The optional top-level keys
  ``fl_x, fl_y, cx, cy, k1, k2`` (nerfstudio's) override this: ``fl_x`` alone gives
  both focals, a missing ``cx`` / ``cy`` stays at the centre, ``k1, k2`` are the radial
  distortion (0 when absent). Optional ``w``, ``h`` must match the images.
- ``downscale = s`` (an integer) averages every s x s block of pixels (area
  downsampling) of the premultiplied colour ``rgb * a`` and of ``a``, then composites,
  so the result is the average of the composited pixels; images whose size is not a
  multiple of s lose their last rows / columns. ``K`` is scaled to ``f / s``,
  ``c / s`` (exact: block (i, j) covers the original pixels s i ... s i + s - 1).

Near and far (the NeRF sampling range along rays whose direction has camera-frame
z = -1, i.e. z-depth), decided from the cameras of every split present in ``root``
(``transforms_train/val/test.json``), so that all splits of a dataset get the same range:

1. top-level ``near`` and ``far`` keys (or ``near_far: [near, far]``) in the split's
   transforms file, when present, are used as they are;
2. a Blender scene, recognised by ``camera_angle_x`` without ``fl_x`` and every camera
   centre at a distance in [3.5, 4.5] of the origin (the Blender cameras stand at about
   4.03): near 2, far 6, as the original NeRF;
3. otherwise the cameras' bounding sphere: centre ``c`` = the mean of the camera centres,
   radius ``R`` = the largest distance of a centre to ``c``. The scene is assumed to lie
   inside that sphere, so a camera at distance ``d_i`` from ``c`` sees it between
   ``d_i - R`` and ``d_i + R``: ``near = max(min_i d_i - R, 0.01 R)``,
   ``far = max_i d_i + R`` (for cameras on a sphere: ``0.01 R`` and ``2 R``). A z-depth
   is at most the distance, so every point of the sphere is nearer than ``far``. A single
   camera position (R = 0) is an error: give ``near`` and ``far``.

Bad input raises :class:`BlenderFormatError` (a ``ValueError``) with a one-line message
that names the file, and the frame (its index and ``file_path``) where there is one.
Nothing is written anywhere.

Public API
----------
``BlenderFormatError(ValueError)``
``load_blender(root, split="train", downscale=1, white_background=True) -> BlenderSplit``
``check_blender(root, split="train", downscale=1) -> BlenderFiles``: every check of
    ``load_blender`` but the images' pixels (their headers are read), for a command to
    run before any work; ``width``, ``height`` (after ``downscale``), ``file_paths``.
``load_blender_splits(root, splits=("train", "val", "test"), **options) -> {split: ...}``
``BlenderSplit`` (frozen dataclass): ``root`` Path, ``split`` str, ``images`` float32
    (N, H, W, 3) in [0, 1], composited; ``alphas`` float32 (N, H, W); ``c2w`` float32
    (N, 4, 4); ``K`` float32 (3, 3); ``distortion`` (k1, k2); ``height``, ``width``;
    ``near``, ``far``; ``file_paths`` list of the images' Paths; ``white_background``;
    ``downscale``. ``len(split)`` is N; ``focal`` is ``(fx, fy)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

__all__ = [
    "BlenderFiles",
    "BlenderFormatError",
    "BlenderSplit",
    "check_blender",
    "load_blender",
    "load_blender_splits",
]

SPLITS = ("train", "val", "test")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
BLENDER_NEAR_FAR = (2.0, 6.0)
BLENDER_CAMERA_RADIUS = (3.5, 4.5)
# The largest |R^T R - I| entry of a pose's rotation part: JSON's rounding is far below it.
ROTATION_TOLERANCE = 1e-3
# Pillow's modes of colour images, converted by Image.convert("RGBA").
COLOUR_MODES = ("RGB", "RGBA", "RGBX", "RGBa", "P", "PA", "CMYK", "YCbCr", "LAB", "HSV")


class BlenderFormatError(ValueError):
    """A Blender-format dataset file is missing or malformed (the message names it)."""


@dataclass(frozen=True)
class BlenderSplit:
    """One split of a Blender-format dataset, as the NeRF trainer uses it."""

    root: Path
    split: str
    images: torch.Tensor  # (N, H, W, 3) float32 in [0, 1], composited on the background
    alphas: torch.Tensor  # (N, H, W) float32 in [0, 1]
    c2w: torch.Tensor  # (N, 4, 4) float32, OpenGL camera-to-world
    K: torch.Tensor  # (3, 3) float32
    distortion: tuple[float, float]  # (k1, k2)
    height: int
    width: int
    near: float
    far: float
    file_paths: list[Path]
    white_background: bool = True
    downscale: int = 1

    def __len__(self) -> int:
        return len(self.file_paths)

    @property
    def focal(self) -> tuple[float, float]:
        return float(self.K[0, 0]), float(self.K[1, 1])


# ----------------------------------------------------------------------------- transforms


def _read_transforms(path: Path) -> dict:
    if not path.is_file():
        raise BlenderFormatError(f"{path} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise BlenderFormatError(
            f"{path}: invalid JSON at line {error.lineno}, column {error.colno}: {error.msg}"
        ) from None
    except (OSError, UnicodeDecodeError) as error:
        raise BlenderFormatError(f"{path}: cannot be read: {error}") from None
    if not isinstance(data, dict):
        raise BlenderFormatError(f"{path}: expected a JSON object, got {type(data).__name__}")
    frames = data.get("frames")
    if not isinstance(frames, list):
        raise BlenderFormatError(f"{path}: no 'frames' list")
    if not frames:
        raise BlenderFormatError(f"{path}: the 'frames' list is empty")
    if "camera_angle_x" not in data and "fl_x" not in data:
        raise BlenderFormatError(f"{path}: neither 'camera_angle_x' nor 'fl_x' is given")
    for key in ("camera_angle_x", "fl_x", "fl_y", "cx", "cy", "k1", "k2", "w", "h"):
        if key in data:
            value = data[key]
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise BlenderFormatError(f"{path}: '{key}' must be a number, got {value!r}")
            if not math.isfinite(value):
                raise BlenderFormatError(f"{path}: '{key}' must be finite, got {value}")
    angle = data.get("camera_angle_x")
    if "fl_x" not in data and not 0 < angle < math.pi:
        raise BlenderFormatError(f"{path}: 'camera_angle_x' must be in (0, pi), got {angle}")
    for key in ("fl_x", "fl_y"):
        if key in data and data[key] <= 0:
            raise BlenderFormatError(f"{path}: '{key}' must be positive, got {data[key]}")
    return data


def _frame_name(k: int, frame) -> str:
    file_path = frame.get("file_path") if isinstance(frame, dict) else None
    return f"frame {k}" + (f" ({file_path})" if isinstance(file_path, str) else "")


def _poses(path: Path, data: dict) -> np.ndarray:
    """The frames' camera-to-world matrices (N, 4, 4) float64, each checked."""
    poses = []
    for k, frame in enumerate(data["frames"]):
        name = _frame_name(k, frame)
        if not isinstance(frame, dict):
            raise BlenderFormatError(f"{path}: {name}: expected an object")
        if not isinstance(frame.get("file_path"), str) or not frame["file_path"]:
            raise BlenderFormatError(f"{path}: {name}: no 'file_path'")
        if "transform_matrix" not in frame:
            raise BlenderFormatError(f"{path}: {name}: no 'transform_matrix'")
        try:
            matrix = np.array(frame["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise BlenderFormatError(
                f"{path}: {name}: 'transform_matrix' must be a 4x4 array of numbers"
            ) from None
        if matrix.shape != (4, 4):
            raise BlenderFormatError(
                f"{path}: {name}: 'transform_matrix' must be 4x4, got shape {matrix.shape}"
            )
        if not np.all(np.isfinite(matrix)):
            raise BlenderFormatError(f"{path}: {name}: 'transform_matrix' has NaN or inf")
        _check_rigid(matrix, f"{path}: {name}")
        poses.append(matrix)
    return np.stack(poses)


def _check_rigid(matrix: np.ndarray, where: str) -> None:
    """Raise unless the upper-left 3 x 3 of ``matrix`` is a rotation (see the docstring)."""
    R = matrix[:3, :3]
    if not np.any(R):
        raise BlenderFormatError(
            f"{where}: 'transform_matrix' has an all-zero rotation part: not a camera pose"
        )
    error = float(np.abs(R.T @ R - np.eye(3)).max())
    if error > ROTATION_TOLERANCE:
        raise BlenderFormatError(
            f"{where}: the rotation part (upper-left 3x3) of 'transform_matrix' is not a "
            f"rotation: R^T R differs from the identity by up to {error:.3g} (a scaled or "
            "sheared matrix is not a camera pose)"
        )
    determinant = float(np.linalg.det(R))
    if determinant < 0:
        raise BlenderFormatError(
            f"{where}: the rotation part (upper-left 3x3) of 'transform_matrix' is a "
            f"reflection (determinant {determinant:.3g}), not a rotation"
        )


def _near_far(path: Path, data: dict, root: Path, split: str) -> tuple[float, float]:
    given = None
    if "near_far" in data:
        given = data["near_far"]
        if not isinstance(given, list) or len(given) != 2:
            raise BlenderFormatError(f"{path}: 'near_far' must be [near, far], got {given!r}")
    elif "near" in data or "far" in data:
        if "near" not in data or "far" not in data:
            raise BlenderFormatError(f"{path}: give both 'near' and 'far', or neither")
        given = [data["near"], data["far"]]
    if given is not None:
        near, far = given
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in given):
            raise BlenderFormatError(f"{path}: near and far must be numbers, got {given!r}")
        if not (math.isfinite(far) and 0 <= near < far):
            raise BlenderFormatError(f"{path}: need 0 <= near < far, got {near} and {far}")
        return float(near), float(far)

    # Every split present, so that train, val and test get the same range.
    centres, blender = [], True
    for other in SPLITS:
        other_path = root / f"transforms_{other}.json"
        if other != split and not other_path.is_file():
            continue
        other_data = data if other == split else _read_transforms(other_path)
        centres.append(_poses(other_path, other_data)[:, :3, 3])
        blender &= "camera_angle_x" in other_data and "fl_x" not in other_data
    centres = np.concatenate(centres)
    radii = np.linalg.norm(centres, axis=1)
    low, high = BLENDER_CAMERA_RADIUS
    if blender and np.all((radii >= low) & (radii <= high)):
        return BLENDER_NEAR_FAR
    centre = centres.mean(axis=0)
    distances = np.linalg.norm(centres - centre, axis=1)
    R = float(distances.max())
    if R <= 1e-9 * max(1.0, float(np.abs(centre).max())):
        raise BlenderFormatError(
            f"{path}: every camera stands at one point, so the scene cannot be bounded: "
            "give 'near' and 'far'"
        )
    near = max(float(distances.min()) - R, 0.01 * R)
    return near, float(distances.max()) + R


# ----------------------------------------------------------------------------- images


def _image_path(root: Path, file_path: str) -> Path:
    path = root / file_path
    return path if path.suffix.lower() in IMAGE_EXTENSIONS else path.with_name(path.name + ".png")


def _open_image(path: Path, where: str):
    """The image at ``path`` opened by Pillow (its header read, not its pixels), checked to
    be a colour image; the caller closes it."""
    from PIL import Image

    if not path.is_file():
        raise BlenderFormatError(f"{where}: image {path} does not exist")
    try:
        image = Image.open(path)
    except Exception as error:  # Pillow raises many kinds for a broken file
        raise BlenderFormatError(
            f"{where}: image {path} cannot be read: {_reason(error)}"
        ) from None
    if image.mode not in COLOUR_MODES:
        image.close()
        raise BlenderFormatError(
            f"{where}: image {path} must be RGB or RGBA (or palette, CMYK), got Pillow mode "
            f"{image.mode} (greyscale)"
        )
    return image


def _reason(error: Exception) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def _read_image(path: Path, where: str) -> np.ndarray:
    """The image as float32 (H, W, 4) straight RGBA in [0, 1].

    The one conversion of every kind of image: Pillow's ``convert("RGBA")``, which gives
    a palette image its transparency as alpha, turns CMYK into RGB and adds alpha 1 where
    there is none."""
    with _open_image(path, where) as image:
        try:
            rgba = np.asarray(image.convert("RGBA"))
        except Exception as error:  # truncated or corrupt pixel data
            raise BlenderFormatError(
                f"{where}: image {path} cannot be read: {_reason(error)}"
            ) from None
    return rgba.astype(np.float32) / np.float32(255)


def _composite(rgba: np.ndarray, s: int, white: bool) -> tuple[np.ndarray, np.ndarray]:
    """Area-downsample by ``s`` (premultiplied) and composite: (h, w, 3), (h, w)."""
    alpha = rgba[..., 3]
    premultiplied = rgba[..., :3] * alpha[..., None]
    if s > 1:
        h, w = rgba.shape[0] // s, rgba.shape[1] // s
        premultiplied = premultiplied[: h * s, : w * s].reshape(h, s, w, s, 3).mean(axis=(1, 3))
        alpha = alpha[: h * s, : w * s].reshape(h, s, w, s).mean(axis=(1, 3))
    rgb = premultiplied + (1.0 - alpha[..., None]) if white else premultiplied
    return np.clip(rgb, 0.0, 1.0).astype(np.float32), alpha.astype(np.float32)


# ----------------------------------------------------------------------------- loading


def _check_downscale(downscale) -> None:
    if isinstance(downscale, bool) or not isinstance(downscale, int | np.integer):
        raise ValueError(f"downscale must be a positive integer, got {downscale!r}")
    if downscale < 1:
        raise ValueError(f"downscale must be a positive integer, got {downscale}")


def _read_split(root: Path, split: str):
    """The split's transforms file, its data, poses, near and far, and for every frame
    where it is (for messages) and its image's path."""
    path = root / f"transforms_{split}.json"
    data = _read_transforms(path)
    poses = _poses(path, data)
    near, far = _near_far(path, data, root, split)
    frames = [
        (f"{path}: {_frame_name(k, frame)}", _image_path(root, frame["file_path"]))
        for k, frame in enumerate(data["frames"])
    ]
    return path, data, poses, (near, far), frames


def _same_size(size, shape, where: str):
    if size is not None and shape != size:
        raise BlenderFormatError(
            f"{where}: image is {shape[1]}x{shape[0]} (WxH), frame 0's is {size[1]}x{size[0]}"
        )
    return shape


def _check_size(path: Path, data: dict, size, downscale: int) -> None:
    H, W = size
    for key, actual in (("w", W), ("h", H)):
        if key in data and data[key] != actual:
            raise BlenderFormatError(f"{path}: '{key}' is {data[key]} but the images have {actual}")
    if H < downscale or W < downscale:
        raise ValueError(f"downscale {downscale} is larger than the {W}x{H} images")


@dataclass(frozen=True)
class BlenderFiles:
    """What :func:`check_blender` found: the images' size after ``downscale``, and their
    paths (as :attr:`BlenderSplit.file_paths`)."""

    width: int
    height: int
    file_paths: list[Path]


def check_blender(root, split: str = "train", downscale: int = 1) -> BlenderFiles:
    """Check ``root/transforms_{split}.json`` and its images as :func:`load_blender` does,
    reading only the images' headers. Raises what :func:`load_blender` would (pixel data
    that is corrupt past the header is found only by reading it)."""
    root = Path(root)
    _check_downscale(downscale)
    path, data, _, _, frames = _read_split(root, split)
    size = None
    for where, image_path in frames:
        with _open_image(image_path, where) as image:
            size = _same_size(size, image.size[::-1], where)
    _check_size(path, data, size, downscale)
    paths = [image_path for _, image_path in frames]
    return BlenderFiles(size[1] // downscale, size[0] // downscale, paths)


def load_blender(
    root, split: str = "train", downscale: int = 1, white_background: bool = True
) -> BlenderSplit:
    """Read ``root/transforms_{split}.json`` and its images (see the module docstring)."""
    root = Path(root)
    _check_downscale(downscale)
    path, data, poses, (near, far), frames = _read_split(root, split)

    file_paths, images, alphas, size = [], [], [], None
    for where, image_path in frames:
        rgba = _read_image(image_path, where)
        size = _same_size(size, rgba.shape[:2], where)
        rgb, alpha = _composite(rgba, int(downscale), white_background)
        file_paths.append(image_path)
        images.append(rgb)
        alphas.append(alpha)
    _check_size(path, data, size, downscale)
    H, W = size

    if "fl_x" in data:
        fx = float(data["fl_x"])
        fy = float(data.get("fl_y", fx))
    else:
        fx = fy = 0.5 * W / math.tan(0.5 * float(data["camera_angle_x"]))
    cx, cy = float(data.get("cx", 0.5 * W)), float(data.get("cy", 0.5 * H))
    s = float(downscale)
    K = torch.tensor([[fx / s, 0.0, cx / s], [0.0, fy / s, cy / s], [0.0, 0.0, 1.0]])
    return BlenderSplit(
        root=root,
        split=split,
        images=torch.from_numpy(np.stack(images)),
        alphas=torch.from_numpy(np.stack(alphas)),
        c2w=torch.from_numpy(poses.astype(np.float32)),
        K=K.to(torch.float32),
        distortion=(float(data.get("k1", 0.0)), float(data.get("k2", 0.0))),
        height=int(H // downscale),
        width=int(W // downscale),
        near=near,
        far=far,
        file_paths=file_paths,
        white_background=bool(white_background),
        downscale=int(downscale),
    )


def load_blender_splits(root, splits=SPLITS, **options) -> dict[str, BlenderSplit]:
    """``{split: load_blender(root, split, **options)}`` for each of ``splits``."""
    return {split: load_blender(root, split, **options) for split in splits}
