"""The Middlebury 2014 "Motorcycle" pair (inside scikit-image) as a course SfM dataset.

``skimage.data.stereo_motorcycle()`` returns the rectified left and right images, 4 times
down-sampled (500 x 741), and the left image's ground-truth disparity (``inf`` where it is
unknown). Its docstring gives their calibration: focal length ``F`` = 994.978 px, the
principal points ``(CX0, CY)`` = (311.193, 254.877) of the left image and ``CX0 + DOFFS``
of the right (``DOFFS`` = 31.086 px), and the baseline, 193.001 mm. Rectified means that
the right camera is the left one moved by the baseline along its +x axis, with the same
rotation, and that a left pixel ``(u, v)`` of disparity ``d`` is at depth
``F * baseline / (d + DOFFS)``.

:func:`write_motorcycle` writes ``1.png`` (left) and ``2.png`` (right) with one
``calibration.txt`` for both: the right image loses its first ``CROP`` = 31 columns, which
moves its principal point to ``CX0 + DOFFS - 31``, within 0.09 px of the left's, and the
left image loses its last 31 so that both are 710 x 500. Left pixels keep their
coordinates, so the disparity map still indexes them.

:func:`pair_accuracy` measures a two-view reconstruction of it against that truth: the
rotation error (the true relative rotation is the identity), the angle between the
baseline and the left camera's +x axis, and the median relative depth error of the points
seen in the left image, at the scale that fits them best (and at the true baseline's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

F = 994.978
CX0 = 311.193
CY = 254.877
DOFFS = 31.086
BASELINE_MM = 193.001
CROP = 31

__all__ = [
    "BASELINE_MM",
    "CROP",
    "K",
    "load_motorcycle",
    "model_accuracy",
    "pair_accuracy",
    "vertical_disparity_fit",
    "write_motorcycle",
]

K = np.array([[F, 0.0, CX0], [0.0, F, CY], [0.0, 0.0, 1.0]])


def load_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(left (500, 710, 3), right (500, 710, 3), disparity (500, 741))`` as cropped above."""
    from skimage.data import stereo_motorcycle

    left, right, disparity = stereo_motorcycle()
    return left[:, :-CROP], right[:, CROP:], disparity


def write_motorcycle(folder) -> Path:
    """Write ``1.png``, ``2.png`` and ``calibration.txt`` into ``folder``; return it."""
    import imageio.v3 as iio

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    left, right, _ = load_motorcycle()
    iio.imwrite(folder / "1.png", left)
    iio.imwrite(folder / "2.png", right)
    rows = [" ".join(np.format_float_positional(v, trim="-") for v in row) for row in K]
    (folder / "calibration.txt").write_text("\n".join(rows) + "\n")
    return folder


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    cosine = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def pair_accuracy(C, R, X, uv_left) -> dict:
    """Errors of a reconstruction of the pair against the truth.

    Args:
        C: (2, 3) centres of the left and the right camera, in any world frame.
        R: (2, 3, 3) their world-to-camera rotations, ``x ~ K R (X - C)``.
        X: (P, 3) points; uv_left: (P, 2) the pixel ``[u, v]`` at which the left image
            observes each (course pixels: centres at integer coordinates).

    Returns:
        ``rotation_deg`` (angle of ``R_right R_left^T``), ``baseline_deg`` (angle between
        the baseline ``R_left (C_right - C_left)`` and +x), ``baseline_forward_deg`` (its
        signed elevation out of the image plane: positive when the right camera sits
        ahead of the left along the optical axis), ``depth_error_median`` (the
        median of ``|s Z - Z_true| / Z_true`` over the points in front of the left camera
        with a known disparity, ``Z`` their depth in the left camera and ``s`` the median
        of ``Z_true / Z``: the error of the shape, whatever the reconstruction's scale),
        ``depth_error_median_true_baseline`` (the same with the scale that makes the
        baseline the true one: stricter, since a rotation error about the vertical axis
        shifts every disparity alike) and ``n_depths`` (how many points were compared).
    """
    C, R = np.asarray(C, dtype=float), np.asarray(R, dtype=float)
    X, uv_left = np.asarray(X, dtype=float), np.asarray(uv_left, dtype=float)
    _, _, disparity = load_motorcycle()
    relative = R[1] @ R[0].T
    rotation = float(np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0))))
    baseline = R[0] @ (C[1] - C[0])
    length = np.linalg.norm(baseline)
    scale = BASELINE_MM / length
    depth = scale * ((X - C[0]) @ R[0].T)[:, 2]
    col = np.rint(uv_left[:, 0]).astype(int)
    row = np.rint(uv_left[:, 1]).astype(int)
    inside = (row >= 0) & (row < disparity.shape[0]) & (col >= 0) & (col < disparity.shape[1])
    d = np.full(len(X), np.inf)
    d[inside] = disparity[row[inside], col[inside]]
    known = np.isfinite(d) & (depth > 0)
    truth = F * BASELINE_MM / (d[known] + DOFFS)
    errors = np.abs(depth[known] - truth) / truth
    fitted = np.median(truth / depth[known]) if known.any() else np.nan
    shape_errors = np.abs(fitted * depth[known] - truth) / truth
    return {
        "rotation_deg": rotation,
        "baseline_deg": _angle_deg(baseline, np.array([1.0, 0.0, 0.0])),
        "baseline_forward_deg": float(np.degrees(np.arcsin(baseline[2] / length))),
        "depth_error_median": float(np.median(shape_errors)) if known.any() else np.nan,
        "depth_error_median_true_baseline": float(np.median(errors)) if known.any() else np.nan,
        "n_depths": int(known.sum()),
    }


def model_accuracy(folder) -> dict:
    """:func:`pair_accuracy` of a COLMAP text model in ``folder`` (ours or COLMAP's).

    The images are found by name (``1.png`` left, ``2.png`` right); pixels are read in the
    course's convention (``course.data.colmap_io.read_colmap_text``). Also returns
    ``registered`` (image names) and ``points``.
    """
    from course.data.colmap_io import read_colmap_text

    model = read_colmap_text(folder)
    by_name = {image.name: image for image in model.images.values()}
    result = {"registered": sorted(by_name), "points": len(model.X)}
    if not {"1.png", "2.png"} <= by_name.keys():
        return result
    left, right = by_name["1.png"], by_name["2.png"]
    index = {pid: k for k, pid in enumerate(model.point_ids.tolist())}
    seen = left.point3D_ids >= 0
    rows = [index[pid] for pid in left.point3D_ids[seen].tolist()]
    accuracy = pair_accuracy(
        np.array([left.C, right.C]), np.array([left.R, right.R]), model.X[rows], left.xys[seen]
    )
    return {**result, **accuracy, "vertical_disparities": vertical_disparity_fit(left, right)}


def vertical_disparity_fit(left, right) -> dict:
    """What the pair's own vertical disparities say of the pose, with no use of the truth.

    If the calibration's claim held exactly (rectified: same rotation, baseline along +x),
    a point's pixels would have ``v_right = v_left``. Over the points that both images of a
    model observe (``left``, ``right``: ``course.data.colmap_io`` images), this fits by
    least squares

        v_right - v_left = pitch + roll (u_left - CX0) + forward (v_left - CY) D / F,

    where ``D = u_left - u_right + DOFFS - CROP`` is the pixel's full disparity, so ``D / F``
    is the baseline over the depth. ``pitch`` (px) is a rotation about x, ``roll``
    (radians) one about the optical axis, and ``forward`` (radians) the baseline's
    component along the optical axis over its length: a right camera ahead by ``t_z``
    magnifies its image about the principal point by ``1 + t_z / Z``. A matched point's
    vertical disparity does not depend on its depth being right, so the fit measures the
    claim itself, to within its standard errors (ordinary least squares).

    Returns ``pitch_px``, ``roll_deg``, ``forward_deg``, their ``*_se``, and ``n``.
    """
    ids_left = {pid: k for k, pid in enumerate(left.point3D_ids.tolist()) if pid >= 0}
    both = [(ids_left[pid], k) for k, pid in enumerate(right.point3D_ids.tolist())
            if pid >= 0 and pid in ids_left]  # fmt: skip
    if len(both) < 4:
        return {"n": len(both)}
    a, b = np.array(both).T
    uv_l, uv_r = left.xys[a], right.xys[b]
    full_disparity = uv_l[:, 0] - uv_r[:, 0] + DOFFS - CROP
    design = np.column_stack([
        np.ones(len(a)), uv_l[:, 0] - CX0, (uv_l[:, 1] - CY) * full_disparity / F,
    ])  # fmt: skip
    dv = uv_r[:, 1] - uv_l[:, 1]
    coef, *_ = np.linalg.lstsq(design, dv, rcond=None)
    residual = dv - design @ coef
    variance = residual @ residual / max(len(dv) - 3, 1)
    se = np.sqrt(np.diag(np.linalg.inv(design.T @ design)) * variance)
    return {
        "pitch_px": float(coef[0]), "pitch_px_se": float(se[0]),
        "roll_deg": float(np.degrees(coef[1])), "roll_deg_se": float(np.degrees(se[1])),
        "forward_deg": float(np.degrees(coef[2])), "forward_deg_se": float(np.degrees(se[2])),
        "n": len(dv),
    }  # fmt: skip
