"""Figures of module 5: linear against nonlinear triangulation on the building's first pair.

The two-view start is computed with the exercise code: RANSAC's inliers of images 1 and 2
(module 2), E and its four candidates (module 3), the DLT points of each and the
candidate cheirality picks (module 4), with camera 1 at ``C = 0, R = I`` and a unit
baseline. ``nonlinear_triangulation`` then refines every point. The ground truth is
brought into the same frame (camera 1's, divided by the true baseline) to compare the
points with it.
"""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

from course.data.sfm_truth import pair_outliers
from course.provided.geometry import reprojection_errors

from .. import impl
from . import Section, Table

TITLE = "Module 5: nonlinear triangulation"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("nonlinear_triangulation",)

PAIR = (1, 2)


def two_view_start(context) -> dict:
    """The first pair reconstructed with modules 2 to 4 (camera 1 at the origin).

    Returns a dict: ``C``, ``R`` the pose of camera 2, ``X`` (M, 3) the DLT points of the
    RANSAC inliers, ``x1``, ``x2`` (M, 2) their pixels, ``rows`` (M,) their dataset rows
    and ``outlier`` (M,) bool, True for the wrong matches among the inliers (truth).
    """
    K = context.dataset.K
    x1, x2, rows = context.dataset.pair(*PAIR)
    stored = context.results.get("ransac", {}).get(PAIR)
    if stored is None:
        stored = impl.load("sfm.ransac").get_inliers_ransac(x1, x2, rng=0)
    F, inliers = stored
    essential = impl.load("sfm.essential")
    triangulation = impl.load("sfm.triangulation")
    Cs, Rs = essential.extract_camera_pose(essential.essential_matrix_from_fundamental_matrix(F, K))
    a, b = x1[inliers], x2[inliers]
    origin, identity = np.zeros(3), np.eye(3)
    Xs = [
        triangulation.linear_triangulation(K, origin, identity, C, R, a, b)
        for C, R in zip(Cs, Rs, strict=True)
    ]
    C, R, X = triangulation.disambiguate_camera_pose(Cs, Rs, np.stack(Xs))
    outlier = pair_outliers(context.dataset, context.truth, *PAIR)[inliers]
    return {"C": C, "R": R, "X": X, "x1": a, "x2": b, "rows": rows[inliers], "outlier": outlier}


def truth_in_pair_frame(truth: dict, rows: np.ndarray) -> tuple[np.ndarray, float]:
    """The true points of ``rows`` in camera 1's frame over the true baseline, and it."""
    i, j = PAIR[0] - 1, PAIR[1] - 1
    baseline = float(np.linalg.norm(truth["C"][j] - truth["C"][i]))
    X = truth["X"][truth["row_point"][rows]]
    return (X - truth["C"][i]) @ truth["R"][i].T / baseline, baseline


def point_errors(K, start: dict, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection errors (M,) in px of X in images 1 and 2."""
    e1 = reprojection_errors(K, np.zeros(3), np.eye(3), X, start["x1"])
    e2 = reprojection_errors(K, start["C"], start["R"], X, start["x2"])
    return e1, e2


def render(context) -> Section:
    nt = impl.load("sfm.nonlinear_triangulation")
    K = context.dataset.K
    start = two_view_start(context)
    origin, identity = np.zeros(3), np.eye(3)
    began = time.perf_counter()
    X_nl = nt.nonlinear_triangulation(
        K, origin, identity, start["C"], start["R"], start["x1"], start["x2"], start["X"]
    )
    seconds = time.perf_counter() - began
    context.results.setdefault("nonlinear_triangulation", {})[PAIR] = {**start, "X": X_nl}

    X_true, baseline = truth_in_pair_frame(context.truth, start["rows"])
    good = ~start["outlier"]
    rows, per_point = [], {}
    for label, X in (("linear (DLT)", start["X"]), ("nonlinear", X_nl)):
        e1, e2 = point_errors(K, start, X)
        per_point[label] = np.sqrt((e1**2 + e2**2) / 2)  # RMS over the two views
        error_m = baseline * np.linalg.norm(X[good] - X_true[good], axis=1)
        rows.append(
            [
                label,
                float(np.mean(e1)),
                float(np.mean(e2)),
                float(np.mean(np.concatenate([e1, e2]) ** 2)),
                float(np.max(per_point[label])),
                float(np.median(error_m)),
            ]
        )
    moved = baseline * np.linalg.norm(X_nl - start["X"], axis=1)
    table = Table(
        [
            "triangulation",
            "mean error image 1 (px)",
            "mean error image 2 (px)",
            "mean squared error (px^2)",
            "largest point RMS error (px)",
            "median 3D error of true matches (m)",
        ],
        rows,
        f"The {len(X_nl)} RANSAC inliers of images {PAIR[0]} and {PAIR[1]} "
        f"(noise {context.truth['noise_px']} px; 3D errors at the true baseline, "
        f"{baseline:.2f} m); nonlinear_triangulation took {1000 * seconds:.0f} ms",
    )

    linear, nonlinear = per_point["linear (DLT)"], per_point["nonlinear"]
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2))
    bins = np.linspace(0, np.percentile(linear, 99.5), 60)
    for values, label, color in (
        (linear, "linear (DLT)", "tab:orange"),
        (nonlinear, "nonlinear", "tab:blue"),
    ):
        left.hist(
            values,
            bins,
            histtype="step",
            linewidth=1.8,
            color=color,
            label=f"{label}: mean {np.mean(values):.4f} px",
        )
    left.set_xlabel("per-point reprojection error, RMS over images 1 and 2 (px)")
    left.set_ylabel("points")
    left.legend()
    left.set_title("Reprojection errors before and after refinement")
    gain = linear**2 - nonlinear**2
    right.scatter(linear, gain, s=3, color="tab:blue")
    right.axhline(0.0, color="k", linewidth=0.8)
    right.set_xlabel("linear (DLT) error (px)")
    right.set_ylabel("decrease of the squared error (px^2)")
    right.set_title(f"Every point improves or stays: min decrease {gain.min():.2e} px^2")
    figure.tight_layout()
    histogram = context.save(figure, "05_reprojection_errors.png")

    # From above: all points, and a close-up of the 30 nearest to a point mid-façade.
    top = [0, 2]  # camera 1's x and z (depth) axes, in metres below
    linear_m, nonlinear_m, truth_m = (baseline * Y[:, top] for Y in (start["X"], X_nl, X_true))
    seed = np.flatnonzero(good)[
        np.argmin(np.linalg.norm(nonlinear_m[good] - np.median(nonlinear_m[good], axis=0), axis=1))
    ]
    order = np.argsort(np.linalg.norm(nonlinear_m - nonlinear_m[seed], axis=1))
    near = order[np.isin(order, np.flatnonzero(good))][:30]
    figure, (overview, ax) = plt.subplots(
        1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.2, 1]}
    )
    overview.scatter(*nonlinear_m.T, s=2, color="0.6", label="refined points")
    overview.scatter(*nonlinear_m[near].T, s=6, color="tab:red", label="the close-up's points")
    cameras = baseline * np.stack([origin, start["C"]])[:, top]
    overview.scatter(*cameras.T, marker="^", s=60, color="k", label="cameras 1 and 2")
    overview.set_aspect("equal", adjustable="datalim")
    overview.set_xlabel("x in camera 1 (m)")
    overview.set_ylabel("depth in camera 1 (m)")
    overview.grid(alpha=0.3)
    overview.legend(loc="lower right", fontsize=8)
    overview.set_title("The first pair's points from above")
    for k in near:
        ax.plot(*np.stack([linear_m[k], nonlinear_m[k]]).T, color="0.4", lw=0.8)
        ax.plot(*np.stack([nonlinear_m[k], truth_m[k]]).T, color="0.8", lw=0.6, ls=":")
    ax.scatter(*linear_m[near].T, s=22, color="tab:orange", label="linear (DLT)")
    ax.scatter(*nonlinear_m[near].T, s=22, marker="x", color="tab:blue", label="nonlinear")
    ax.scatter(*truth_m[near].T, s=30, marker="+", color="k", label="truth")
    ax.set_xlabel("x in camera 1 (m)")
    ax.set_ylabel("depth in camera 1 (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Close-up: {len(near)} points, DLT -> refined (dotted: to the truth)")
    figure.tight_layout()
    close_up = context.save(figure, "05_points_close_up.png")

    return Section(
        TITLE,
        [
            "The DLT minimises an algebraic error; nonlinear triangulation moves each point to "
            "the minimum of its reprojection error in both views (Levenberg-Marquardt, point by "
            "point, from the DLT). With two views the linear points are "
            "already close to that optimum: the refinement lowers the error of every point a "
            f"little and moves them by {1000 * np.median(moved):.1f} mm (median, "
            f"{1000 * moved.max():.0f} mm at most), far less than their distance to the truth, "
            "which the pixel noise and the short baseline set.",
        ],
        [table],
        [
            (histogram, "Per-point reprojection error of the linear and the refined points"),
            (
                close_up,
                "A close-up from above: each DLT point (orange) moves to its refined "
                "position (blue x); the truth (black +) is farther away, along the depth",
            ),
        ],
    )
