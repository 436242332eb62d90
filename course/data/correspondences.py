"""Correspondences between training images for the projected ray distance (module 13).

The self-calibrating trainer needs pixel pairs ``(image a, p_a) <-> (image b, p_b)`` that
see the same point. They are found once, before training, and cached:

1. **Pairs by viewing angle.** Two views whose optical axes differ by more than
   ``max_angle_deg`` see too little in common (or the same surfaces too obliquely) for SIFT
   to match; two almost identical views give rays that are nearly parallel, whose
   distance says little about the camera. Each image is paired with its
   ``pairs_per_image`` nearest views by the angle between the initial cameras' axes,
   among those between ``min_angle_deg`` and ``max_angle_deg``.
2. **SIFT on upsampled images.** SIFT finds few keypoints on small images (50 to 120 a
   view at 128 x 96) because its finest scale is a few pixels. Images whose shorter side
   is under ``min_side`` pixels are upsampled (bicubic) by the integer factor that brings
   it there first, and a lower contrast threshold (``contrast_threshold``) keeps the
   faint corners of small, smooth images. Keypoints come back in the original image.
3. **Ratio test and mutual nearest neighbours** (``course.data.features``), then a
   **RANSAC fundamental matrix** (OpenCV, ``ransac_px`` on the original pixels) per pair
   removes the matches that no rigid geometry explains. Radial distortion bends epipolar
   lines a little, so the threshold is a few pixels, not a fraction of one; the trainer's
   own pixel threshold on the distance removes what remains.

Pixels are returned in the frame of ``K`` of the NeRF modules (pixel centres at
(i + 0.5, j + 0.5)); OpenCV's keypoints have centres at integers, hence the + 0.5.

Public API
----------
``Correspondences`` (dataclass): ``idx_a, idx_b`` (M,) int64, ``p_a, p_b`` (M, 2) float64,
    ``pairs`` (P, 2), ``keypoints`` per image, ``upsample`` factor; ``len()``, ``summary()``.
``find_correspondences(images, c2w, **options) -> Correspondences``
``load_or_find(cache_path, images, c2w, **options) -> Correspondences``: cached in an
    ``.npz`` keyed by the images, the poses and the options (a cache that cannot be read
    is found again, with a warning).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from course.data.features import detect_sift, match_descriptors
from course.data.files import write_atomically

DEFAULTS = {
    "max_angle_deg": 45.0,
    "min_angle_deg": 1.0,
    "pairs_per_image": 4,
    "ratio": 0.8,
    "min_side": 384,
    "contrast_threshold": 0.02,
    "ransac_px": 2.0,
}
CACHE_VERSION = 1


@dataclass
class Correspondences:
    idx_a: np.ndarray
    idx_b: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    pairs: np.ndarray
    keypoints: list[int] = field(default_factory=list)
    upsample: int = 1

    def __len__(self) -> int:
        return len(self.idx_a)

    def summary(self) -> dict:
        per_pair = [
            int(((self.idx_a == a) & (self.idx_b == b)).sum()) for a, b in self.pairs.tolist()
        ]
        return {
            "correspondences": len(self),
            "pairs": len(self.pairs),
            "per_pair_median": float(np.median(per_pair)) if per_pair else 0.0,
            "keypoints_per_image_median": float(np.median(self.keypoints))
            if self.keypoints
            else 0.0,
            "upsample": self.upsample,
        }


def choose_pairs(c2w: np.ndarray, *, max_angle_deg, min_angle_deg, pairs_per_image) -> np.ndarray:
    """Image pairs (P, 2), a < b, by the angle between the cameras' viewing axes."""
    axes = -np.asarray(c2w, dtype=np.float64)[:, :3, 2]
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.degrees(np.arccos(np.clip(axes @ axes.T, -1.0, 1.0)))
    pairs = set()
    for a in range(len(axes)):
        order = np.argsort(angles[a])
        chosen = [b for b in order if b != a and min_angle_deg <= angles[a, b] <= max_angle_deg][
            :pairs_per_image
        ]
        pairs.update((min(a, b), max(a, b)) for b in chosen)
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return (np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _sift(image: np.ndarray, factor: int, contrast_threshold: float):
    grey = cv2.cvtColor(_to_uint8(image), cv2.COLOR_RGB2GRAY)
    if factor > 1:
        grey = cv2.resize(grey, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
    uv, descriptors = detect_sift(grey, contrast_threshold=contrast_threshold)
    # Upsampled pixel k (centre at k in OpenCV's frame) is the original point (k + 0.5) / f.
    return (uv + 0.5) / factor, descriptors


def find_correspondences(images, c2w, **options) -> Correspondences:
    """Correspondences between the training ``images`` (N, H, W, 3) in [0, 1] (see above).

    ``c2w`` (N, 4, 4) are the initial camera-to-world matrices (OpenGL), used only to
    choose the pairs. ``options`` override ``DEFAULTS``.
    """
    settings = {**DEFAULTS, **options}
    unknown = set(settings) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown correspondence option(s): {sorted(unknown)}")
    images = np.asarray(images)
    height, width = images.shape[1:3]
    factor = max(1, math.ceil(settings["min_side"] / min(height, width)))
    features = [_sift(image, factor, settings["contrast_threshold"]) for image in images]
    pairs = choose_pairs(
        c2w,
        max_angle_deg=settings["max_angle_deg"],
        min_angle_deg=settings["min_angle_deg"],
        pairs_per_image=settings["pairs_per_image"],
    )
    idx_a, idx_b, p_a, p_b = [], [], [], []
    for a, b in pairs.tolist():
        (uv_a, d_a), (uv_b, d_b) = features[a], features[b]
        if len(d_a) < 8 or len(d_b) < 8:
            continue
        matches = match_descriptors(d_a, d_b, ratio=settings["ratio"], mutual=True)
        if len(matches) < 8:
            continue
        x_a, x_b = uv_a[matches[:, 0]], uv_b[matches[:, 1]]
        _, mask = cv2.findFundamentalMat(
            x_a, x_b, cv2.FM_RANSAC, settings["ransac_px"], 0.999, 2000
        )
        if mask is None:
            continue
        keep = mask.ravel().astype(bool)
        idx_a.append(np.full(keep.sum(), a))
        idx_b.append(np.full(keep.sum(), b))
        p_a.append(x_a[keep])
        p_b.append(x_b[keep])

    def cat(parts, shape):
        return np.concatenate(parts) if parts else np.zeros(shape)

    return Correspondences(
        idx_a=cat(idx_a, (0,)).astype(np.int64),
        idx_b=cat(idx_b, (0,)).astype(np.int64),
        p_a=cat(p_a, (0, 2)),
        p_b=cat(p_b, (0, 2)),
        pairs=pairs,
        keypoints=[len(f[0]) for f in features],
        upsample=factor,
    )


def _cache_key(images: np.ndarray, c2w: np.ndarray, settings: dict) -> str:
    digest = hashlib.sha256()
    digest.update(_to_uint8(images).tobytes())
    digest.update(np.round(np.asarray(c2w, dtype=np.float64), 9).tobytes())
    digest.update(json.dumps({**settings, "version": CACHE_VERSION}, sort_keys=True).encode())
    digest.update(cv2.__version__.encode())
    return digest.hexdigest()


def load_or_find(cache_path, images, c2w, *, warn=None, **options) -> Correspondences:
    """:func:`find_correspondences`, cached in ``cache_path`` (an ``.npz``).

    A cache of other images, poses or options is found again and replaced; so is one that
    cannot be read (truncated, not an ``.npz``, keys missing), after ``warn`` (a function
    of one line; by default printed on stderr) says so and names the file.
    """
    settings = {**DEFAULTS, **options}
    images = np.asarray(images)
    key = _cache_key(images, c2w, settings)
    cache_path = Path(cache_path)
    if cache_path.is_file():
        try:
            stored = _read_cache(cache_path, key)
        except (OSError, ValueError, KeyError, EOFError, TypeError, AttributeError,
                zipfile.BadZipFile) as error:  # fmt: skip
            reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
            (warn or _warn)(
                f"{cache_path} cannot be read ({type(error).__name__}: {reason}): the "
                "correspondences are found again and the file replaced"
            )
            stored = None
        if stored is not None:
            return stored
    found = find_correspondences(images, c2w, **options)
    cache_path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "key": key,
        "idx_a": found.idx_a,
        "idx_b": found.idx_b,
        "p_a": found.p_a,
        "p_b": found.p_b,
        "pairs": found.pairs,
        "keypoints": np.array(found.keypoints, dtype=np.int64),
        "upsample": found.upsample,
    }

    def save(file: Path) -> None:
        with open(file, "wb") as handle:  # a file object: savez would append ".npz" to a name
            np.savez(handle, **arrays)

    write_atomically(cache_path, save)
    return found


def _read_cache(path: Path, key: str) -> Correspondences | None:
    """The correspondences stored in ``path`` under ``key``; None when they are another key's."""
    with np.load(path) as stored:
        if str(stored["key"]) != key:
            return None
        return Correspondences(
            idx_a=stored["idx_a"],
            idx_b=stored["idx_b"],
            p_a=stored["p_a"],
            p_b=stored["p_b"],
            pairs=stored["pairs"],
            keypoints=stored["keypoints"].tolist(),
            upsample=int(stored["upsample"]),
        )


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)
