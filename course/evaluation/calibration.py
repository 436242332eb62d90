"""How good a learned camera is: ground truth, pose alignment and camera errors.

A self-calibration dataset (``docs/formats.md``) may carry ``ground_truth.json``: the
layout of ``transforms_*.json`` with the true ``fl_x, fl_y, cx, cy, k1, k2`` and, in
``frames``, the true ``transform_matrix`` of every image (``file_path`` names it,
``split`` says train or test). This module reads it and measures a learned camera
against it:

- **pose alignment**: the learned world frame is the initial one only up to a similarity
  (the scene can drift, grow or turn as a whole while the cameras learn), so learned
  cameras are mapped onto the reference ones by the best similarity (``align_poses``)
  before poses are compared, and held-out views are rendered at
  their reference poses mapped back into the learned frame;
- **pixel-ray error**: for every pixel, the angle between the learned and the true
  camera-frame ray, after the one rotation that best aligns the two bundles of rays (a
  common rotation of the camera frame trades off with the poses, so it is no camera
  error), expressed in pixels (times the true focal length); the median over the image.
  It measures intrinsics, distortion and ray offsets together, in the unit a reader
  feels: a 0.3 px ray error puts every pixel within 0.3 px of where it belongs;
- **parameter errors**: focal (relative), principal point (px), k1, k2, rotation
  (degrees) and camera-centre error (in units of the reference cameras' spread).

Public API
----------
``GroundTruth`` (dataclass): ``K`` (3, 3), ``distortion`` (2,), ``height``, ``width``,
    ``c2w`` {``frame_key``: (4, 4)}; ``poses(file_paths)``.
``load_calibration_ground_truth(folder) -> GroundTruth | None``
``true_directions(K, k, pixels) -> (M, 3)`` camera-frame rays of the true camera.
``pixel_ray_error(directions, true_directions, focal) -> (median px, per-pixel px)``
``align_poses(c2w_learned, c2w_reference) -> Similarity`` (learned -> reference)
``pose_errors_from_c2w(c2w_learned, c2w_reference) -> dict``
``camera_errors(K, k, K_true, k_true) -> dict``
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from course.evaluation.alignment import Similarity, project_to_rotation

GROUND_TRUTH = "ground_truth.json"


class GroundTruthError(ValueError):
    """``ground_truth.json`` is malformed or does not match the dataset."""


@dataclass
class GroundTruth:
    K: np.ndarray
    distortion: np.ndarray
    width: int | None
    height: int | None
    c2w: dict[str, np.ndarray]

    def poses(self, file_paths) -> np.ndarray:
        """The true c2w (N, 4, 4) of the images ``file_paths`` (matched by ``frame_key``)."""
        missing = [str(p) for p in file_paths if frame_key(p) not in self.c2w]
        if missing:
            raise GroundTruthError(
                f"{GROUND_TRUTH} has no frame for {len(missing)} image(s), e.g. {missing[0]}"
            )
        return np.stack([self.c2w[frame_key(p)] for p in file_paths])


def frame_key(file_path) -> str:
    """An image's name for matching frames: its folder and stem (``train/r_0``).

    The stem alone is not enough: the Blender layout has ``train/r_0`` and ``test/r_0``.
    """
    parts = Path(str(file_path)).with_suffix("").parts
    return "/".join(part for part in parts[-2:] if part != ".")


def load_calibration_ground_truth(folder) -> GroundTruth | None:
    """``folder / ground_truth.json`` in the self-calibration layout, or None if absent."""
    path = Path(folder) / GROUND_TRUTH
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        fx = float(data["fl_x"])
        fy = float(data.get("fl_y", fx))
        width = data.get("w")
        height = data.get("h")
        cx = float(data.get("cx", width / 2 if width else math.nan))
        cy = float(data.get("cy", height / 2 if height else math.nan))
        k = np.array([float(data.get("k1", 0.0)), float(data.get("k2", 0.0))])
        frames = {}
        for frame in data["frames"]:
            matrix = np.array(frame["transform_matrix"], dtype=np.float64)
            if matrix.shape != (4, 4):
                raise ValueError(f"transform_matrix of {frame.get('file_path')} is not 4x4")
            frames[frame_key(frame["file_path"])] = matrix
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as error:
        raise GroundTruthError(f"{path}: not a self-calibration ground truth: {error}") from None
    if not all(map(math.isfinite, (fx, fy, cx, cy))):
        raise GroundTruthError(f"{path}: fl_x, fl_y, cx, cy must be finite (give w and h)")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return GroundTruth(K, k, width, height, frames)


def true_directions(K: np.ndarray, k, pixels: np.ndarray) -> np.ndarray:
    """Camera-frame rays (OpenGL, z = -1) of ``pixels`` (M, 2) under the camera ``K``, ``k``.

    The model of module 12: ``n = K^-1 (u, v)``, ``n_u = n (1 + k1 r^2 + k2 r^4)``.
    """
    from course.provided.geometry import apply_radial  # the model the datasets are made with

    pixels = np.asarray(pixels, dtype=np.float64)
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    x = (pixels[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    n_u = apply_radial(np.stack([x, y], axis=1), k)
    return np.stack([n_u[:, 0], -n_u[:, 1], -np.ones_like(x)], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def pixel_ray_error(directions, true_dirs, focal: float) -> tuple[float, np.ndarray]:
    """Median angle (in pixels: radians times ``focal``) between learned and true rays.

    ``directions`` and ``true_dirs`` (M, 3) are camera-frame rays of the same pixels. The
    learned bundle is first turned by the rotation that best aligns it with the true one
    (Kabsch / Wahba, on unit vectors). Returns the median and every pixel's error.
    """
    a, b = _unit(np.asarray(directions, dtype=np.float64)), _unit(np.asarray(true_dirs))
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    Q = U @ D @ Vt  # b ~ Q a
    turned = a @ Q.T
    # atan2 of sine and cosine: exact for the tiny angles that matter (arccos is not).
    sines = np.linalg.norm(np.cross(turned, b), axis=1)
    errors = np.arctan2(sines, np.sum(turned * b, axis=1)) * float(focal)
    return float(np.median(errors)), errors


def image_pixels(height: int, width: int, stride: int = 1) -> np.ndarray:
    """Pixel centres (M, 2) of an image, every ``stride``-th row and column."""
    u, v = np.meshgrid(np.arange(0, width, stride) + 0.5, np.arange(0, height, stride) + 0.5)
    return np.stack([u.ravel(), v.ravel()], axis=1)


def align_poses(c2w_learned, c2w_reference) -> Similarity:
    """The similarity taking the learned cameras onto the reference ones.

    Its rotation is the average of the cameras' relative orientations (the rotation
    nearest to ``sum_i R_ref,i R_learned,i^T``), its scale and translation the least-squares
    fit of the centres under that rotation. Orientations fix the rotation far better than
    centres do when the cameras stand close together or in a plane (forward-facing
    captures, where a centre-only fit turns by degrees on centimetres of noise).
    """
    learned = np.asarray(c2w_learned, dtype=np.float64)
    reference = np.asarray(c2w_reference, dtype=np.float64)
    Q = project_to_rotation(np.einsum("nij,nkj->ik", reference[:, :3, :3], learned[:, :3, :3]))
    source, target = learned[:, :3, 3], reference[:, :3, 3]
    a, b = source - source.mean(0), target - target.mean(0)
    variance = float(np.sum(a * a))
    scale = float(np.sum((a @ Q.T) * b) / variance) if variance > 1e-18 else 1.0
    return Similarity(scale, Q, target.mean(0) - scale * Q @ source.mean(0))


def map_poses(similarity: Similarity, c2w) -> np.ndarray:
    """Camera-to-world matrices (N, 4, 4) carried by ``x -> s Q x + t`` (``similarity``)."""
    c2w = np.asarray(c2w, dtype=np.float64)
    out = c2w.copy()
    out[:, :3, :3] = similarity.R @ c2w[:, :3, :3]
    out[:, :3, 3] = similarity.apply(c2w[:, :3, 3])
    return out


def pose_errors_from_c2w(c2w_learned, c2w_reference) -> dict:
    """Rotation (degrees) and centre errors after aligning learned onto reference poses.

    Centre errors are relative to the spread of the reference centres (their RMS distance
    to their mean), so they read the same at any scene scale.
    """
    reference = np.asarray(c2w_reference, dtype=np.float64)
    similarity = align_poses(c2w_learned, reference)
    aligned = map_poses(similarity, c2w_learned)
    relative = np.einsum("nji,njk->nik", reference[:, :3, :3], aligned[:, :3, :3])
    rotation = np.degrees(Rotation.from_matrix(relative).magnitude())
    centres = reference[:, :3, 3]
    spread = float(np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, axis=1))))
    centre = np.linalg.norm(aligned[:, :3, 3] - centres, axis=1) / max(spread, 1e-12)
    return {
        "rotation_deg_median": float(np.median(rotation)),
        "rotation_deg_max": float(np.max(rotation)),
        "centre_error_median": float(np.median(centre)),
        "centre_error_max": float(np.max(centre)),
        "scale": float(similarity.scale),
    }


def camera_errors(K, k, K_true, k_true) -> dict:
    """Intrinsic and distortion errors of ``K``, ``k`` against the truth."""
    K, K_true = np.asarray(K, dtype=np.float64), np.asarray(K_true, dtype=np.float64)
    return {
        "focal_error_x": float(K[0, 0] / K_true[0, 0] - 1.0),
        "focal_error_y": float(K[1, 1] / K_true[1, 1] - 1.0),
        "principal_point_error_px": float(np.hypot(K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2])),
        "k1": float(k[0]),
        "k2": float(k[1]),
        "k1_true": float(k_true[0]),
        "k2_true": float(k_true[1]),
    }
