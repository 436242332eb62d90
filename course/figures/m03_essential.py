"""Figures of module 3: the essential matrix of the first pair and its four pose candidates.

A table only: how close E (from RANSAC's F) is to the true E, and how each of the four
candidates of camera 2 compares with the true relative pose; plus the size of the
"C = U[:, 2]" trap on this pair. The candidates are stored in ``context.results`` for
module 4, which triangulates them and draws them.
"""

from __future__ import annotations

import numpy as np

from course.provided.geometry import rotation_angle_deg, skew

from .. import impl
from . import Section, Table

TITLE = "Module 3: essential matrix"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("essential",)

PAIR = (1, 2)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle in degrees between the directions of two 3-vectors."""
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def relative_truth(truth: dict, pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The true pose of camera j in camera i's frame, ``(C, R)`` with ``|C| = 1``."""
    a, b = pair[0] - 1, pair[1] - 1
    R = truth["R"][b] @ truth["R"][a].T
    C = truth["R"][a] @ (truth["C"][b] - truth["C"][a])
    return C / np.linalg.norm(C), R


def ransac_of_pair(context, pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``(F, inliers)`` of the pair from module 2's figures, or RANSAC run here."""
    stored = context.results.get("ransac", {}).get(pair)
    if stored is not None:
        return stored
    x1, x2, _ = context.dataset.pair(*pair)
    return impl.load("sfm.ransac").get_inliers_ransac(x1, x2, rng=0)


def render(context) -> Section:
    essential = impl.load("sfm.essential")
    K = context.dataset.K
    F, inliers = ransac_of_pair(context, PAIR)
    E = essential.essential_matrix_from_fundamental_matrix(F, K)
    Cs, Rs = essential.extract_camera_pose(E)
    context.results.setdefault("essential", {})[PAIR] = (E, Cs, Rs)

    C_true, R_true = relative_truth(context.truth, PAIR)
    E_true = skew(-R_true @ C_true) @ R_true
    distance = min(np.linalg.norm(E - s * E_true) for s in (1.0, -1.0)) / np.linalg.norm(E)
    s_raw = np.linalg.svd(K.T @ F @ K, compute_uv=False)
    s_raw = s_raw / s_raw[0]
    s_E = np.linalg.svd(E, compute_uv=False)

    rows = [
        [
            k,
            f"{rotation_angle_deg(Rs[k], R_true):.3f}",
            f"{angle_deg(Cs[k], C_true):.3f}",
            f"{np.linalg.det(Rs[k]):+.3f}",
        ]
        for k in range(4)
    ]
    candidates = Table(
        ["candidate", "rotation error (deg)", "angle of C to the true centre (deg)", "det R"],
        rows,
        f"The four poses of camera {PAIR[1]} from E (camera {PAIR[0]} at C = 0, R = I), "
        "against the true relative pose. One has the true rotation and centre direction; "
        "which one is physically possible is decided in module 4.",
    )
    U = np.linalg.svd(E)[0]
    trap = min(angle_deg(U[:, 2], C_true), angle_deg(-U[:, 2], C_true))
    summary = Table(
        ["quantity", "value"],
        [
            ["RANSAC inliers used for F", int(np.sum(inliers))],
            [
                "singular values of K^T F K (scaled)",
                f"{s_raw[0]:.4f}, {s_raw[1]:.4f}, {s_raw[2]:.2e}",
            ],
            ["singular values of E", f"{s_E[0]:.4f}, {s_E[1]:.4f}, {s_E[2]:.2e}"],
            ["|E - E_true| / |E| (up to sign)", f"{distance:.4f}"],
            ["angle between +-U[:, 2] (the translation) and the true centre (deg)", f"{trap:.2f}"],
        ],
        f"E of images {PAIR[0]} and {PAIR[1]}, from the F that RANSAC fitted to its inliers",
    )
    return Section(
        TITLE,
        [
            "E = K^T F K with its singular values set to (1, 1, 0). Its SVD gives two "
            "rotations and two opposite centres C = +-V[:, 2]: four poses for camera 2. "
            "The column U[:, 2] that many texts call C is the translation t = -R C: the last "
            "row of the table shows how far that would put the camera on this pair.",
        ],
        [summary, candidates],
    )
