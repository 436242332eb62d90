"""Figures of module 6: registering images 3, 4 and 5 of the building by PnP.

The 3D points are the first pair's, triangulated and refined by modules 2 to 5 (camera 1
at ``C = 0, R = I``, unit baseline; reused from module 5's figure when it ran). Every
later image sees some of them: ``pnp_ransac`` (its default threshold) finds its pose and
inliers among these 2D-3D correspondences and ``nonlinear_pnp`` refines the pose on the
inliers. The estimates are drawn in the world of the ground truth: the reconstruction's
frame is camera 1's scaled by the baseline, so mapping it with the true camera 1 and the
true baseline (``X_world = C1 + b R1^T X``) compares every pose with the truth directly.
"""

from __future__ import annotations

import inspect
import time
from functools import partial

import matplotlib.pyplot as plt
import numpy as np

from course.provided.geometry import reprojection_errors, rotation_angle_deg
from course.provided.plotting import draw_camera_from_above

from .. import impl
from . import Section, Table
from .m05_nonlinear_triangulation import PAIR, two_view_start

TITLE = "Module 6: PnP"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("pnp",)


def reconstruction_of_pair(context) -> dict:
    """Module 5's refined points of the first pair (see ``two_view_start``)."""
    stored = context.results.get("nonlinear_triangulation", {}).get(PAIR)
    if stored is not None:
        return stored
    start = two_view_start(context)
    nt = impl.load("sfm.nonlinear_triangulation")
    X = nt.nonlinear_triangulation(
        context.dataset.K,
        np.zeros(3),
        np.eye(3),
        start["C"],
        start["R"],
        start["x1"],
        start["x2"],
        start["X"],
    )
    return {**start, "X": X}


def to_world(truth: dict, C: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pose in the pair's frame (camera 1 at the origin, unit baseline) in the world."""
    i, j = PAIR[0] - 1, PAIR[1] - 1
    baseline = np.linalg.norm(truth["C"][j] - truth["C"][i])
    return truth["C"][i] + baseline * truth["R"][i].T @ C, R @ truth["R"][i]


def correspondences(context, pair: dict, image: int):
    """2D-3D correspondences of ``image``: the pair's points it observes, its pixels, and
    which are wrong (the observation replaced by an outlier, or the pair's match)."""
    dataset, truth = context.dataset, context.truth
    seen = np.flatnonzero(dataset.obs_image == image)
    _, a, b = np.intersect1d(pair["rows"], dataset.obs_row[seen], return_indices=True)
    outlier = pair["outlier"][a] | truth["obs_outlier"][seen[b]]
    return pair["X"][a], dataset.obs_uv[seen[b]], outlier


# Cameras from above, at this figure's scale.
draw_camera = partial(draw_camera_from_above, size=1.2)


def render(context) -> Section:
    pnp = impl.load("sfm.pnp")
    K, truth = context.dataset.K, context.truth
    pair = reconstruction_of_pair(context)
    threshold = inspect.signature(pnp.pnp_ransac).parameters["threshold"].default

    rows, poses = [], {}
    for image in range(1, context.dataset.n_images + 1):
        if image in PAIR:
            continue
        X, x, outlier = correspondences(context, pair, image)
        if len(X) < 6:
            continue
        began = time.perf_counter()
        C_lin, R_lin, inliers = pnp.pnp_ransac(X, x, K, rng=0)
        C_nl, R_nl = pnp.nonlinear_pnp(X[inliers], x[inliers], K, C_lin, R_lin)
        seconds = time.perf_counter() - began
        estimates = {"linear": (C_lin, R_lin), "nonlinear": (C_nl, R_nl)}
        poses[image] = {name: to_world(truth, *pose) for name, pose in estimates.items()}
        C_true, R_true = truth["C"][image - 1], truth["R"][image - 1]
        row = [
            image,
            len(X),
            int(outlier.sum()),
            int(inliers.sum()),
            f"{np.mean(inliers[~outlier]):.1%}",
            int(np.sum(inliers & outlier)),
        ]
        for name, (C, R) in estimates.items():
            errors = reprojection_errors(K, C, R, X[inliers], x[inliers])
            C_world, R_world = poses[image][name]
            row += [
                float(np.mean(errors)),
                float(rotation_angle_deg(R_world, R_true)),
                float(100 * np.linalg.norm(C_world - C_true)),
            ]
        row.append(f"{1000 * seconds:.0f}")
        rows.append(row)
    context.results["pnp"] = poses
    table = Table(
        [
            "image",
            "2D-3D matches",
            "true outliers",
            "inliers",
            "inlier recall",
            "outliers accepted",
            "linear: mean reproj. error (px)",
            "linear: rotation error (deg)",
            "linear: centre error (cm)",
            "nonlinear: mean reproj. error (px)",
            "nonlinear: rotation error (deg)",
            "nonlinear: centre error (cm)",
            "time (ms)",
        ],
        rows,
        f"pnp_ransac (threshold {threshold:g} px) then nonlinear_pnp on its inliers, for "
        f"every image outside the first pair; 3D points from images {PAIR[0]} and {PAIR[1]} "
        "only; errors against the ground truth",
    )

    figure, ax = plt.subplots(figsize=(10, 7.5))
    X_world = (
        truth["C"][PAIR[0] - 1]
        + np.linalg.norm(truth["C"][PAIR[1] - 1] - truth["C"][PAIR[0] - 1])
        * pair["X"]
        @ truth["R"][PAIR[0] - 1]
    )
    ax.scatter(X_world[:, 0], X_world[:, 1], s=1, color="0.7", label="points of the first pair")
    for k in range(context.dataset.n_images):
        draw_camera(
            ax, truth["C"][k], truth["R"][k], "k", lw=2.5, label="true cameras" if k == 0 else None
        )
        ax.annotate(str(k + 1), truth["C"][k][:2], textcoords="offset points", xytext=(-4, -16))
    for image, estimates in poses.items():
        first = image == min(poses)
        draw_camera(
            ax,
            *estimates["linear"],
            "tab:orange",
            lw=1.5,
            ls="--",
            label="linear PnP (RANSAC)" if first else None,
        )
        draw_camera(
            ax,
            *estimates["nonlinear"],
            "tab:blue",
            lw=1.5,
            label="nonlinear PnP" if first else None,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("The building's cameras from above: PnP against the truth")
    overview = context.save(figure, "06_camera_poses.png")

    # The differences are centimetres: a close-up of each registered camera.
    figure, axes = plt.subplots(1, len(poses), figsize=(4.2 * len(poses), 4), squeeze=False)
    for ax, (image, estimates) in zip(axes[0], poses.items(), strict=True):
        C_true = truth["C"][image - 1]
        for (C, _), color, label in (
            (estimates["linear"], "tab:orange", "linear"),
            (estimates["nonlinear"], "tab:blue", "nonlinear"),
        ):
            offset = 100 * (C - C_true)
            ax.scatter(offset[0], offset[1], s=60, color=color, label=label)
        ax.scatter(0, 0, marker="+", s=120, color="k", label="truth")
        ax.set_title(f"camera {image}: centre offsets")
        ax.set_xlabel("world x offset (cm)")
        ax.set_ylabel("world y offset (cm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    figure.tight_layout()
    close_up = context.save(figure, "06_camera_centres_close_up.png")

    return Section(
        TITLE,
        [
            "Each image outside the first pair is registered from the first pair's 3D points: "
            "RANSAC over 6-point linear PnP (DLT) samples with the threshold on the "
            "reprojection error in pixels, a linear refit on the inliers, then nonlinear PnP. "
            "The points come from two views 10 degrees apart, so they carry depth errors of "
            "several centimetres; the farther a camera is from the pair, the larger the "
            "reprojection errors of true matches and the more of them fall outside the "
            "threshold. Nonlinear PnP lowers the reprojection error of the linear pose; its "
            "pose is the best fit to these imperfect points, not the truth, so its rotation "
            "and centre errors (table) need not both shrink. Bundle adjustment (module 7) "
            "refines the points and the cameras together.",
        ],
        [table],
        [
            (
                overview,
                "Camera poses from above: truth (black), linear PnP (orange, dashed) and "
                "nonlinear PnP (blue), estimates mapped to the world with the true camera 1 and "
                "the true baseline",
            ),
            (close_up, "Estimated camera centres relative to the truth (cm), world x-y"),
        ],
    )
