"""Figures of module 4: the four pose candidates triangulated, and the one cheirality picks.

On the first pair of the building (RANSAC's inliers from module 2, E and its four
candidates from module 3): each candidate's points are triangulated with camera 1 at
``C = 0, R = I`` and drawn from above, coloured by the cameras they are in front of;
``disambiguate_camera_pose`` picks the candidate with the most points in front of both.
The chosen pose and its points are compared with the ground truth.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from course.data.sfm_truth import pair_outliers
from course.provided.geometry import depth, reprojection_errors, rotation_angle_deg

from .. import impl
from . import Section, Table
from .m03_essential import PAIR, angle_deg, ransac_of_pair, relative_truth

TITLE = "Module 4: triangulation"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("triangulation",)

# Which cameras a point is in front of: (in front of camera 1, in front of camera 2).
CLASSES = {
    (True, True): ("in front of both", "tab:green"),
    (True, False): ("in front of camera 1 only", "tab:orange"),
    (False, True): ("in front of camera 2 only", "tab:purple"),
    (False, False): ("behind both", "tab:red"),
}


def point_classes(C: np.ndarray, R: np.ndarray, X: np.ndarray) -> dict:
    """Masks (N,) of the points of each class in ``CLASSES`` for camera 2 at (C, R)."""
    front1, front2 = X[:, 2] > 0, depth(C, R, X) > 0
    return {key: (front1 == key[0]) & (front2 == key[1]) for key in CLASSES}


def draw_camera(ax, C, R, color: str, label: str, size: float = 0.6, offset=(4, -12)):
    """A camera seen from above (camera 1's x-z plane): its field of view as a triangle
    from the centre, opening along the optical axis, and the axis itself dashed."""
    axis, right = R[2], R[0]  # the camera's z and x axes in the world
    corners = np.array([C, C + size * (axis + 0.75 * right), C + size * (axis - 0.75 * right), C])
    ax.fill(corners[:, 0], corners[:, 2], color=color, alpha=0.35)
    ax.plot(corners[:, 0], corners[:, 2], color=color, linewidth=1.5)
    tip = C + 2.0 * size * axis
    ax.plot([C[0], tip[0]], [C[2], tip[2]], color=color, linewidth=1.2, linestyle="--")
    ax.annotate(label, (C[0], C[2]), textcoords="offset points", xytext=offset, color=color)


def draw_candidates(axes, Cs, Rs, Xs, chosen: int | None = None) -> None:
    """Four top-down panels: each candidate's cameras and points, the chosen one framed."""
    for k, ax in enumerate(np.ravel(axes)):
        classes = point_classes(Cs[k], Rs[k], Xs[k])
        for key, mask in classes.items():
            name, color = CLASSES[key]
            ax.scatter(Xs[k][mask, 0], Xs[k][mask, 2], s=3, color=color, label=name)
        # Robust limits: the bulk of the points (some twisted ones go far) and both cameras.
        shown = np.vstack([Xs[k][:, [0, 2]], [[0.0, 0.0]], Cs[k][[0, 2]][None]])
        low = np.minimum(np.percentile(shown, 2, axis=0), -1.0)
        high = np.maximum(np.percentile(shown, 98, axis=0), 1.0)
        half = 0.5 * (high - low).max() * 1.15 + 0.5
        middle = 0.5 * (low + high)
        ax.set_xlim(middle[0] - half, middle[0] + half)
        ax.set_ylim(middle[1] - half, middle[1] + half)
        ax.set_aspect("equal", adjustable="box")
        size = 0.1 * half
        draw_camera(ax, np.zeros(3), np.eye(3), "black", "camera 1", size, (-62, -4))
        draw_camera(ax, Cs[k], Rs[k], "tab:blue", "camera 2", size, (6, -14))
        n_both = int(classes[(True, True)].sum())
        title = f"candidate {k}: {n_both} of {len(Xs[k])} in front of both"
        if k == chosen:
            title += " (chosen)"
            for spine in ax.spines.values():
                spine.set_edgecolor("tab:green")
                spine.set_linewidth(3)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x (camera 1, baselines)")
        ax.set_ylabel("z, depth in camera 1")
        ax.grid(alpha=0.3)
    np.ravel(axes)[0].legend(loc="lower left", fontsize=7, markerscale=3)


def render(context) -> Section:
    triangulation = impl.load("sfm.triangulation")
    K = context.dataset.K
    i, j = PAIR
    x1, x2, rows = context.dataset.pair(i, j)
    F, inliers = ransac_of_pair(context, PAIR)
    stored = context.results.get("essential", {}).get(PAIR)
    if stored is None:
        essential = impl.load("sfm.essential")
        E = essential.essential_matrix_from_fundamental_matrix(F, K)
        Cs, Rs = essential.extract_camera_pose(E)
    else:
        _, Cs, Rs = stored
    a, b = x1[inliers], x2[inliers]
    origin, identity = np.zeros(3), np.eye(3)
    Xs = np.stack(
        [
            triangulation.linear_triangulation(K, origin, identity, C, R, a, b)
            for C, R in zip(Cs, Rs, strict=True)
        ]
    )
    C, R, X = triangulation.disambiguate_camera_pose(Cs, Rs, Xs)
    chosen = next(k for k in range(4) if np.allclose(Cs[k], C) and np.allclose(Rs[k], R))
    context.results.setdefault("triangulation", {})[PAIR] = {
        "C": C,
        "R": R,
        "X": X,
        "inliers": inliers,
    }

    C_true, R_true = relative_truth(context.truth, PAIR)
    rows_table = []
    for k in range(4):
        counts = {key: int(mask.sum()) for key, mask in point_classes(Cs[k], Rs[k], Xs[k]).items()}
        rows_table.append(
            [k]
            + [counts[key] for key in CLASSES]
            + [
                f"{rotation_angle_deg(Rs[k], R_true):.2f}",
                f"{angle_deg(Cs[k], C_true):.2f}",
                "yes" if k == chosen else "",
            ]
        )
    candidates = Table(
        ["candidate"]
        + [name for name, _ in CLASSES.values()]
        + ["rotation error (deg)", "centre direction error (deg)", "chosen"],
        rows_table,
        f"The {len(a)} RANSAC inliers of images {i} and {j} triangulated with each candidate",
    )

    # The truth in the reconstruction's frame: camera 1 at the origin, unit baseline.
    t = context.truth
    baseline = np.linalg.norm(t["C"][j - 1] - t["C"][i - 1])
    X_true = (t["X"][t["row_point"][rows]] - t["C"][i - 1]) @ t["R"][i - 1].T / baseline
    good = ~pair_outliers(context.dataset, t, i, j)[inliers]  # true matches among the inliers
    error_m = baseline * np.linalg.norm(X[good] - X_true[inliers][good], axis=1)
    e1 = reprojection_errors(K, origin, identity, X, a)
    e2 = reprojection_errors(K, C, R, X, b)
    chosen_table = Table(
        ["quantity", "value"],
        [
            ["chosen candidate", chosen],
            ["rotation error (deg)", f"{rotation_angle_deg(R, R_true):.3f}"],
            ["centre direction error (deg)", f"{angle_deg(C, C_true):.3f}"],
            [
                "median 3D error of the true matches (m, at the true baseline)",
                f"{np.median(error_m):.3f}",
            ],
            [
                "median reprojection error, image 1 / image 2 (px)",
                f"{np.median(e1):.3f} / {np.median(e2):.3f}",
            ],
        ],
        f"The chosen pose of camera {j} and its points against the ground truth "
        f"(baseline {baseline:.2f} m, noise {t['noise_px']} px)",
    )

    figure, axes = plt.subplots(2, 2, figsize=(12, 11))
    draw_candidates(axes, Cs, Rs, Xs, chosen)
    figure.suptitle(f"The four poses of camera 2 from E, images {i} and {j}, seen from above")
    figure.tight_layout()
    name = context.save(figure, "04_pose_candidates.png")
    return Section(
        TITLE,
        [
            "Each candidate pose triangulates the same matches (DLT) to different points. "
            "Only the true pose puts them in front of both cameras; the baseline reversed "
            "puts them behind both, and the twisted pair in front of one camera and behind "
            "the other, which is why cheirality must be checked in both.",
        ],
        [candidates, chosen_table],
        [(name, f"The four pose candidates of images {i} and {j} and their triangulated points")],
    )
