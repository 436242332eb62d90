"""Figures of module 8: the incremental pipeline on the bundled building.

The stage-by-stage reprojection-error table (the one the course report asks for), the
camera poses as first registered (from E, then PnP) and after bundle adjustment against
the truth, and the reconstructed points seen from above and in 3D. The reconstruction is
stored in ``context.results["reconstruction"]`` for later modules.
"""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

from course.evaluation.alignment import align_cameras, pose_errors_from_centres, scene_size

from .. import impl
from . import Section, Table

TITLE = "Module 8: the SfM pipeline"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ("reconstruction",)


def _aligned_poses(rec, truth, C, R):
    """Errors of the cameras (C, R) (in rec's image order) after their own alignment."""
    index = rec.image_ids - 1
    return pose_errors_from_centres(
        C, R, truth["C"][index], truth["R"][index], size=scene_size(truth["X"])
    )


def _draw_cameras(ax, C, R, color, label, length=1.5, marker="o"):
    """Camera centres (top-down, x-y) with their viewing directions."""
    ax.scatter(C[:, 0], C[:, 1], s=40, color=color, marker=marker, label=label, zorder=3)
    for centre, rotation in zip(C, R, strict=True):
        axis = rotation[2] * length  # the optical axis in the world
        ax.plot([centre[0], centre[0] + axis[0]], [centre[1], centre[1] + axis[1]], color=color)


def render(context) -> Section:
    pipeline = impl.load("sfm.pipeline")
    start = time.perf_counter()
    rec = pipeline.reconstruct(context.dataset, rng=0)
    seconds = time.perf_counter() - start
    context.results["reconstruction"] = rec
    truth = context.truth

    stage_rows = [
        [s.stage, "-".join(str(i) for i in s.images), s.mean_px, s.rms_px, s.n_points,
         s.n_observations]
        for s in rec.stages
    ]  # fmt: skip
    stage_table = Table(
        ["stage", "images", "mean error (px)", "RMS error (px)", "points", "observations"],
        stage_rows,
        "Reprojection error after every stage of the incremental pipeline (Euclidean, per "
        "observation; the building's noise is 0.5 px per coordinate, i.e. 0.71 px RMS)",
    )

    final = _aligned_poses(rec, truth, rec.C, rec.R)
    first = rec.info.get("registration_poses") if isinstance(rec.info, dict) else None
    early = None
    if first and all(int(i) in first or str(i) in first for i in rec.image_ids):

        def pose(i):
            entry = first.get(int(i), first.get(str(i)))
            return np.asarray(entry["C"]), np.asarray(entry["R"])

        C0 = np.array([pose(i)[0] for i in rec.image_ids])
        R0 = np.array([pose(i)[1] for i in rec.image_ids])
        early = _aligned_poses(rec, truth, C0, R0)
    pose_rows = []
    for k, image in enumerate(rec.image_ids):
        row = [int(image), "initial pair" if k < 2 else f"registered {k - 1}"]
        if early is not None:
            row += [float(early["rotation_deg"][k]), 100 * float(early["centre_fraction"][k])]
        row += [float(final["rotation_deg"][k]), 100 * float(final["centre_fraction"][k])]
        pose_rows.append(row)
    header = ["image", "order"]
    if early is not None:
        header += ["rotation error as registered (deg)", "centre error as registered (%)"]
    header += ["rotation error after BA (deg)", "centre error after BA (%)"]
    pose_table = Table(
        header,
        pose_rows,
        "Camera errors against the truth after a similarity alignment (rotation from the "
        "cameras' orientations, scale and translation from their centres); centre errors "
        "in % of the scene size. 'As registered' is the pose from E (initial pair) or from "
        "nonlinear PnP, before any bundle adjustment.",
    )

    # Top-down view: the points and cameras in the true frame.
    similarity = align_cameras(rec.C, rec.R, truth["C"][rec.image_ids - 1],
                               truth["R"][rec.image_ids - 1])  # fmt: skip
    X = similarity.apply(rec.X)
    C, R = similarity.apply_to_cameras(rec.C, rec.R)
    figure, ax = plt.subplots(figsize=(8, 7))
    ax.scatter(truth["X"][:, 0], truth["X"][:, 1], s=2, color="0.8", label="true points")
    ax.scatter(X[:, 0], X[:, 1], s=3, c=rec.colors / 255.0, label="reconstructed points")
    _draw_cameras(ax, truth["C"], truth["R"], "black", "true cameras", marker="x")
    if early is not None:
        _draw_cameras(ax, early["C_aligned"], early["R_aligned"], "tab:orange", "as registered")
    _draw_cameras(ax, C, R, "tab:blue", "after bundle adjustment")
    for image, centre in zip(rec.image_ids, C, strict=True):
        ax.annotate(str(image), centre[:2], textcoords="offset points", xytext=(6, -12))
    ax.set_xlim(-13, 13)
    ax.set_ylim(-21, 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Top-down view of the reconstruction, aligned to the truth")
    ax.legend(loc="center left", fontsize=8)
    top = context.save(figure, "08_top_view.png")

    figure = plt.figure(figsize=(9, 7))
    ax = figure.add_subplot(projection="3d")
    inside = np.all(np.abs(X - np.median(X, axis=0)) < 25, axis=1)
    ax.scatter(*X[inside].T, s=2, c=rec.colors[inside] / 255.0)
    ax.scatter(*C.T, color="tab:blue", s=30)
    for centre, rotation in zip(C, R, strict=True):
        ax.plot(*np.stack([centre, centre + 2 * rotation[2]]).T, color="tab:blue")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=20, azim=-70)
    ax.set_box_aspect((1, 1, 0.5))
    ax.set_title(f"{rec.n_points} points from {rec.n_images} images")
    view = context.save(figure, "08_points_3d.png")

    figure, ax = plt.subplots(figsize=(7, 3.6))
    stages = list(rec.stages)
    ax.plot(range(len(stages)), [s.rms_px for s in stages], "o-")
    ax.set_xticks(range(len(stages)))
    ax.set_xticklabels(
        [f"{s.stage} {'-'.join(map(str, s.images))}" for s in stages], rotation=80, fontsize=7
    )
    ax.axhline(
        0.5 * np.sqrt(2),
        color="k",
        linestyle="--",
        label="noise: 0.5 px per coordinate, 0.71 px RMS",
    )
    ax.set_ylabel("RMS reprojection error (px)")
    ax.set_yscale("log")
    # Above the axes: inside, the legend would hide the highest points.
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), frameon=False)
    curve = context.save(figure, "08_stage_errors.png")

    summary = rec.summary()
    return Section(
        TITLE,
        [
            f"reconstruct registered {rec.n_images} of {context.dataset.n_images} images "
            f"(initial pair {rec.info.get('initial_pair')}, then in the order "
            f"{rec.image_ids[2:].tolist()}) and {rec.n_points} points from "
            f"{rec.n_observations} observations in {seconds:.1f} s. Final RMS error "
            f"{summary['rms_px']:.3f} px per observation, {summary['rms_per_coordinate_px']:.3f} "
            f"px per coordinate; corrected for the degrees of freedom of the fit this is "
            f"{summary['noise_estimate_px']:.3f} px of noise per coordinate "
            f"(the truth: {truth['noise_px']} px).",
        ],
        [stage_table, pose_table],
        [
            (top, "The reconstruction from above, aligned to the truth: points, true cameras, "
             "cameras as registered and after bundle adjustment"),
            (view, "The reconstructed points and cameras in 3D"),
            (curve, "RMS reprojection error after every stage"),
        ],
    )  # fmt: skip
