"""Figures of module 7: bundle adjustment on the building.

The visibility matrix is the dataset's own: one row per track (a row of the matching
files), one column per image. Bundle adjustment needs a starting reconstruction; the
pipeline's (module 8) is rendered after this module, so this one starts from the ground
truth perturbed: every camera but the first (the fixed one) turned by 1 degree and moved by
30 cm (standard deviations per axis), every point moved by 10 cm, observed at the dataset's pixels
(its noise) with the known outliers left out (plain least squares has no defence against
them: the pipeline removes them with RANSAC first).
"""

from __future__ import annotations

import time
from functools import partial

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator
from scipy.spatial.transform import Rotation

from course.provided.geometry import reprojection_errors, rotation_angle_deg
from course.provided.plotting import draw_camera_from_above

from .. import impl
from . import Section, Table

TITLE = "Module 7: bundle adjustment"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("bundle_adjustment",)

SEED = 7
ROTATION_DEG, CENTRE_M, POINT_M = 1.0, 0.3, 0.1


def perturbed_truth(truth: dict, X: np.ndarray, rng: np.random.Generator):
    """The true cameras and the points ``X`` with Gaussian errors; camera 0 left exact."""
    n = len(truth["C"])
    Cs = truth["C"] + rng.normal(0.0, CENTRE_M, (n, 3))
    turn = Rotation.from_rotvec(rng.normal(0.0, np.radians(ROTATION_DEG), (n, 3))).as_matrix()
    Rs = turn @ truth["R"]
    Cs[0], Rs[0] = truth["C"][0], truth["R"][0]
    return Cs, Rs, X + rng.normal(0.0, POINT_M, X.shape)


def observations(dataset, truth: dict):
    """(camera_idx, point_idx, uv, X_true) of the true observations of the tracks seen at
    least twice; points renumbered 0.. in track order."""
    good = ~truth["obs_outlier"]
    point = truth["row_point"][dataset.obs_row]
    counts = np.bincount(point[good], minlength=len(truth["X"]))
    keep = good & (counts[point] >= 2)
    used, point_idx = np.unique(point[keep], return_inverse=True)
    return dataset.obs_image[keep] - 1, point_idx, dataset.obs_uv[keep], truth["X"][used]


def mean_errors(K, Cs, Rs, X, camera_idx, point_idx, uv) -> np.ndarray:
    """Mean reprojection error (px) of each camera's observations."""
    means = np.zeros(len(Cs))
    for i in range(len(Cs)):
        seen = camera_idx == i
        means[i] = np.mean(reprojection_errors(K, Cs[i], Rs[i], X[point_idx[seen]], uv[seen]))
    return means


# Cameras from above, at this figure's scale.
draw_camera = partial(draw_camera_from_above, size=2.0)


def render(context) -> Section:
    ba = impl.load("sfm.bundle_adjustment")
    dataset, truth, K = context.dataset, context.truth, context.dataset.K

    # The visibility matrix of the tracks, as the dataset stores them.
    V = ba.build_visibility_matrix(
        dataset.obs_image - 1, dataset.obs_row, dataset.n_images, dataset.n_rows
    )
    figure, ax = plt.subplots(figsize=(6.5, 6))
    ax.imshow(V, aspect="auto", interpolation="nearest", cmap="Greys")
    ax.set_xticks(range(dataset.n_images), [str(i + 1) for i in range(dataset.n_images)])
    ax.set_xlabel("image")
    ax.set_ylabel("track (row of the matching files)")
    ax.set_title(
        f"Visibility: {V.sum()} observations of {len(V)} tracks in {dataset.n_images} images"
    )
    visibility = context.save(figure, "07_visibility_matrix.png")

    # Bundle adjustment from the perturbed truth.
    camera_idx, point_idx, uv, X_true = observations(dataset, truth)
    rng = np.random.default_rng(SEED)
    Cs0, Rs0, X0 = perturbed_truth(truth, X_true, rng)
    began = time.perf_counter()
    Cs, Rs, X, info = ba.bundle_adjustment(Cs0, Rs0, X0, K, camera_idx, point_idx, uv)
    seconds = time.perf_counter() - began
    context.results["bundle_adjustment"] = {"C": Cs, "R": Rs, "X": X, "info": info}
    cost_true = 0.0
    for i in range(len(Cs)):
        seen = camera_idx == i
        r = reprojection_errors(K, truth["C"][i], truth["R"][i], X_true[point_idx[seen]], uv[seen])
        cost_true += 0.5 * float(np.sum(r**2))

    # Camera 1 is fixed at the truth; the gauge holds one coordinate of another camera at
    # its perturbed value, which leaves the result a scale s about camera 1 away from the
    # truth. Undo s (least squares over centres and points) to compare.
    c1 = truth["C"][0]
    true = np.vstack([truth["C"], X_true]) - c1
    found = np.vstack([Cs, X]) - c1
    s = float(np.sum(true * found) / np.sum(found * found))
    Cs_scaled, X_scaled = c1 + s * (Cs - c1), c1 + s * (X - c1)

    before = mean_errors(K, Cs0, Rs0, X0, camera_idx, point_idx, uv)
    after = mean_errors(K, Cs, Rs, X, camera_idx, point_idx, uv)
    rows = []
    for i in range(len(Cs)):
        rows.append(
            [
                i + 1,
                int(np.sum(camera_idx == i)),
                float(before[i]),
                float(after[i]),
                float(rotation_angle_deg(Rs0[i], truth["R"][i])),
                float(rotation_angle_deg(Rs[i], truth["R"][i])),
                float(100 * np.linalg.norm(Cs0[i] - truth["C"][i])),
                float(100 * np.linalg.norm(Cs_scaled[i] - truth["C"][i])),
            ]
        )
    table = Table(
        [
            "image",
            "observations",
            "start: mean reproj. error (px)",
            "after BA: mean reproj. error (px)",
            "start: rotation error (deg)",
            "after BA: rotation error (deg)",
            "start: centre error (cm)",
            "after BA: centre error (cm, scale undone)",
        ],
        rows,
        f"bundle_adjustment from the perturbed truth, camera 1 fixed: {len(uv)} true "
        f"observations of {len(X)} points; {info['iterations']} iterations in "
        f"{1000 * seconds:.0f} ms; the gauge's scale s = {s:.4f}",
    )

    figure, ax = plt.subplots(figsize=(7, 4.2))
    history = np.asarray(info["cost_history"])
    ax.semilogy(np.arange(len(history)), history, "o-", label="bundle adjustment")
    ax.axhline(cost_true, color="k", ls="--", lw=1, label="cost at the true poses and points")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost: 1/2 sum of squared residuals (px^2)")
    ax.set_title(
        f"Mean reprojection error {info['initial_error_px']:.2f} px -> "
        f"{info['final_error_px']:.3f} px (noise {truth['noise_px']} px per coordinate)"
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    curve = context.save(figure, "07_cost_per_iteration.png")

    figure, ax = plt.subplots(figsize=(10, 7.5))
    sample = np.random.default_rng(0).permutation(len(X))[:1500]
    ax.scatter(*X_scaled[sample, :2].T, s=1, color="0.65", label="points after BA (scale undone)")
    for i in range(len(Cs)):
        first = i == 0
        draw_camera(ax, truth["C"][i], truth["R"][i], "k", lw=2.5, label="truth" if first else None)
        draw_camera(
            ax, Cs0[i], Rs0[i], "tab:red", lw=1.5, ls="--", label="start" if first else None
        )
        draw_camera(
            ax, Cs_scaled[i], Rs[i], "tab:blue", lw=1.5, label="after BA" if first else None
        )
        ax.annotate(str(i + 1), truth["C"][i][:2], textcoords="offset points", xytext=(-4, -16))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("The building's cameras from above, before and after bundle adjustment")
    poses = context.save(figure, "07_camera_poses.png")

    return Section(
        TITLE,
        [
            "Bundle adjustment refines all camera poses and points at once by Levenberg-"
            "Marquardt on the reprojection error, with the analytic sparse Jacobian and the "
            "points eliminated by the Schur complement. The pipeline's reconstruction "
            "(module 8) is rendered after this module, so here it starts from the ground "
            f"truth perturbed (cameras 2 to {len(Cs)} turned by {ROTATION_DEG:g} degree and "
            f"moved by {100 * CENTRE_M:.0f} cm, points moved by {100 * POINT_M:.0f} cm: "
            "standard deviations per axis), "
            "on the true observations (the known outliers left out). Camera 1 keeps its pose "
            "and one coordinate of the camera farthest from it keeps its (perturbed) value: "
            "the gauge. That leaves the result a scale away from the truth, undone for the "
            "comparison. The cost ends below the cost at the truth, as the minimum of a "
            "noisy problem must.",
        ],
        [table],
        [
            (
                visibility,
                "The visibility matrix of the building's tracks (black: the track has a "
                "feature in that image); each track is listed in the file of its first image",
            ),
            (curve, "Bundle adjustment's cost per iteration, from the perturbed truth"),
            (
                poses,
                "Camera poses from above: the truth, the perturbed start and the result of "
                "bundle adjustment (its gauge's scale undone)",
            ),
        ],
    )
