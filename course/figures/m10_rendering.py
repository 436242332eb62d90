"""Figures of module 10: the weights along one ray of the trained NeRF.

One pixel of a test view, rendered by the model of module 11 (trained, or loaded from the
cache, by :mod:`course.figures.nerf_model`): the coarse pass's weights w_i = T_i alpha_i
over its strata, and the fine pass's samples, drawn by ``sample_pdf`` where the coarse
weights are large, with their weights; the pixel's true depth is marked on both.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from data_synthetic import NERF_SCENE_DIR

from .. import impl
from . import Section, Table
from .nerf_model import trained_nerf

TITLE = "Module 10: sampling and volume rendering"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

TEST_VIEW = 0
PIXEL = (60, 50)  # (row, column): a pixel of test view 0 on the pedestal's front


def render_one_ray(nerf, view=TEST_VIEW, pixel=PIXEL, data_dir=NERF_SCENE_DIR) -> dict:
    """The passes of ``render_rays`` (deterministic) on the ray of ``pixel`` of a test view.

    Returns a dict: ``coarse`` and ``fine`` (the passes, as numpy arrays), ``true_depth``,
    ``near``, ``far``, ``n_coarse``, ``n_fine``, ``image`` (the test view, (H, W, 3)).
    """
    from course.data.blender import load_blender
    from course.engine.occupancy import SkipEmpty

    rays = impl.load("nerf.rays")
    model = impl.load("nerf.model")
    test = load_blender(data_dir, "test")
    preset, coarse, fine, grid = nerf.models()
    if grid is not None:  # the fields as the trainer renders them: empty cells skipped
        coarse = SkipEmpty(coarse, grid, record=False)
        fine = SkipEmpty(fine, grid, record=False) if fine is not None else None
    rays_o, rays_d = rays.get_rays(test.height, test.width, test.K, test.c2w[view])
    row, column = pixel
    o = torch.as_tensor(rays_o[row, column], dtype=torch.float32)[None]
    d = torch.as_tensor(rays_d[row, column], dtype=torch.float32)[None]
    with torch.no_grad():
        result = model.render_rays(
            coarse, fine, o, d, test.near, test.far, preset.n_coarse, preset.n_fine,
            perturb=False, white_background=True,
        )  # fmt: skip
    passes = {
        name: {key: value[0].detach().cpu().numpy() for key, value in result[name].items()}
        for name in result
    }
    depth = np.load(data_dir / "test" / f"r_{view}_depth.npy")
    return {
        **passes,
        "true_depth": float(depth[row, column]),
        "near": test.near,
        "far": test.far,
        "n_coarse": preset.n_coarse,
        "n_fine": preset.n_fine,
        "image": test.images[view].numpy(),
    }


def _surface(render_pass: dict) -> float:
    """The pass's depth of the surface: the expected t divided by the opacity."""
    return float(render_pass["depth"] / max(float(render_pass["acc"]), 1e-6))


def draw_ray_weights(ray: dict, view=TEST_VIEW, pixel=PIXEL):
    """The test view with the pixel marked, the coarse weights and the fine samples."""
    figure = plt.figure(figsize=(14, 5.5))
    grid = figure.add_gridspec(2, 2, width_ratios=(1, 2.6), hspace=0.45, wspace=0.22)
    ax = figure.add_subplot(grid[:, 0])
    ax.imshow(ray["image"])
    row, column = pixel
    ax.scatter([column + 0.5], [row + 0.5], s=120, facecolors="none", edgecolors="red")
    ax.set_title(f"test view {view}\npixel (row {row}, column {column})")
    ax.set_xticks([])
    ax.set_yticks([])

    near, far, truth = ray["near"], ray["far"], ray["true_depth"]
    coarse = ray["coarse"]
    ax = figure.add_subplot(grid[0, 1])
    stratum = (far - near) / len(coarse["t"])
    ax.bar(coarse["t"], coarse["weights"], width=stratum, color="tab:blue", alpha=0.7,
           edgecolor="tab:blue", label=f"coarse weights, {len(coarse['t'])} strata")  # fmt: skip
    ax.axvline(truth, color="black", label=f"true depth {truth:.3f}")
    ax.axvline(_surface(coarse), color="tab:blue", linestyle="--",
               label=f"coarse depth {_surface(coarse):.3f}")  # fmt: skip
    ax.set_xlim(near, far)
    ax.set_ylabel("weight $w_i = T_i \\alpha_i$")
    ax.set_title(f"Coarse pass: one sample at the centre of each stratum (opacity "
                 f"{float(coarse['acc']):.3f})")  # fmt: skip
    ax.legend(fontsize=8, loc="upper right")

    ax = figure.add_subplot(grid[1, 1], sharex=ax)
    if "fine" in ray:
        fine = ray["fine"]
        new = ~np.isin(fine["t"], coarse["t"])  # the samples sample_pdf added
        groups = (
            (~new, "tab:blue", "coarse samples"),
            (new, "tab:orange", f"{int(new.sum())} samples from sample_pdf"),
        )
        for mask, colour, label in groups:
            ax.vlines(fine["t"][mask], 0, fine["weights"][mask], color=colour, linewidth=1)
            ax.scatter(fine["t"][mask], fine["weights"][mask], s=10, color=colour, label=label)
        ax.axvline(truth, color="black")
        ax.axvline(_surface(fine), color="tab:orange", linestyle="--",
                   label=f"fine depth {_surface(fine):.3f}")  # fmt: skip
        ax.set_title(f"Fine pass: all {len(fine['t'])} samples and their weights (opacity "
                     f"{float(fine['acc']):.3f})")  # fmt: skip
        ax.legend(fontsize=8, loc="upper right")
    else:
        ax.set_title("No fine pass (n_fine = 0)")
    ax.set_xlabel("ray parameter t (z-depth, scene units)")
    ax.set_ylabel("weight $w_i$")
    return figure


def render(context) -> Section:
    nerf = trained_nerf(context)
    ray = render_one_ray(nerf)
    name = context.save(draw_ray_weights(ray), "10_ray_weights.png")
    truth = ray["true_depth"]
    rows = []
    for pass_name in ("coarse", "fine"):
        if pass_name not in ray:
            continue
        p = ray[pass_name]
        near_surface = int(np.sum(np.abs(p["t"] - truth) < 0.1))
        rows.append([pass_name, len(p["t"]), near_surface, float(p["acc"]), _surface(p),
                     _surface(p) - truth])  # fmt: skip
    table = Table(
        ["pass", "samples", "samples within 0.1 of the surface", "opacity (sum of w)",
         "depth (sum w t / sum w)", "depth error"],
        rows,
        f"The ray of pixel {PIXEL} of test view {TEST_VIEW}; its true depth is {truth:.3f} "
        "(from the scene's geometry, test/r_0_depth.npy)",
    )  # fmt: skip
    source = "trained by this run" if nerf.trained else "loaded from the cache"
    return Section(
        TITLE,
        [
            "The weights of one ray, rendered by the NeRF of module 11 "
            f"({source}, `{nerf.folder.name}/`). The coarse pass spreads its samples "
            "evenly over [near, far]; `sample_pdf` then puts the fine pass's samples where "
            "the coarse weights are large, around the surface, so the fine pass resolves "
            "it with many samples instead of one or two.",
        ],
        [table],
        [
            (
                name,
                "Weights along one ray: the coarse strata and the fine samples, with the "
                "pixel's true depth (black)",
            )
        ],  # fmt: skip
    )
