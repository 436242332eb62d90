"""Figures of module 11: the trained NeRF of the bundled scene.

The test PSNR against training time (``metrics.json``'s curve), test views beside the
ground truth with the rendered depth, the orbit GIF, and the table of the run: test PSNR
and SSIM, iterations, seconds, iterations per second, the preset. The model is the one
:mod:`course.figures.nerf_model` trained (or found in its cache) for module 10.
"""

from __future__ import annotations

import shutil

import matplotlib.pyplot as plt
import numpy as np

from . import Section, Table
from .nerf_model import quality_note, trained_nerf

TITLE = "Module 11: the NeRF model, trained"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

SHOWN_VIEWS = 3  # test views drawn beside the truth


def curve_figure(metrics: dict):
    """Test PSNR (on the trainer's fixed 2048 test rays) against training time."""
    curve = metrics["curve"]
    seconds = np.array([point["seconds"] for point in curve])
    value = np.array([point["psnr"] for point in curve])
    steps = np.array([point["step"] for point in curve])
    figure, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(seconds, value, "o-", markersize=3, label="2048 fixed test rays")
    if "test_psnr" in metrics:
        ax.axhline(metrics["test_psnr"], color="tab:orange", linestyle="--",
                   label=f"final, {len(metrics.get('test_psnr_per_view', []))} whole test views: "
                         f"{metrics['test_psnr']:.2f} dB")  # fmt: skip
    ax.set_xlabel("training time (s)")
    ax.set_ylabel("test PSNR (dB)")
    ax.set_title(f"NeRF, {metrics['preset']} preset: {int(steps[-1])} steps in "
                 f"{seconds[-1]:.0f} s")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return figure


def views_figure(folder, names: list[str], psnrs: dict, near: float, far: float):
    """Rows of (prediction, truth, depth) from the trainer's ``test/<name>.png``."""
    import imageio.v3 as iio

    figure, axes = plt.subplots(len(names), 3, figsize=(9, 3.1 * len(names)), squeeze=False)
    for row, name in zip(axes, names, strict=True):
        strip = iio.imread(folder / "test" / f"{name}.png")
        width = strip.shape[1] // 3
        for k, ax in enumerate(row):
            ax.imshow(strip[:, k * width : (k + 1) * width])
            ax.set_xticks([])
            ax.set_yticks([])
        row[0].set_ylabel(f"{name}\nPSNR {psnrs[name]:.2f} dB")
    for ax, title in zip(axes[0], ("NeRF", "ground truth", f"NeRF depth ({near:g} to {far:g})"),
                         strict=True):  # fmt: skip
        ax.set_title(title)
    figure.tight_layout()
    return figure


def render(context) -> Section:
    nerf = trained_nerf(context)
    metrics = nerf.metrics
    curve = context.save(curve_figure(metrics), "11_training_curve.png")

    names = metrics.get("test_views") or sorted(
        p.stem for p in (nerf.folder / "test").glob("*.png")
    )
    psnrs = dict(zip(names, metrics["test_psnr_per_view"], strict=True))
    ssims = dict(zip(names, metrics["test_ssim_per_view"], strict=True))
    shown = names[:: max(1, len(names) // SHOWN_VIEWS)][:SHOWN_VIEWS]
    near, far = metrics.get("near", 2.0), metrics.get("far", 6.0)
    views = context.save(views_figure(nerf.folder, shown, psnrs, near, far), "11_test_views.png")

    orbit = "11_orbit.gif"
    context.saved.append(orbit)
    shutil.copyfile(nerf.folder / metrics.get("orbit", "orbit.gif"), context.out / orbit)

    total = metrics.get("test_views_total", len(names))
    summary = Table(
        ["preset", "implementation", "device", "test PSNR (dB)", "test SSIM", "iterations",
         "seconds", "iterations/s"],
        [[metrics["preset"], metrics["implementation"], metrics["device"], metrics["test_psnr"],
          metrics["test_ssim"], metrics["iterations"], metrics["seconds"],
          metrics["iterations_per_second"]]],
        f"The NeRF of the bundled scene, scored on {len(names)} of its {total} test views "
        "(100 x 100, on white); seconds of training, evaluation not included",
    )  # fmt: skip
    per_view = Table(
        ["test view", "PSNR (dB)", "SSIM"],
        [[name, psnrs[name], ssims[name]] for name in names],
        "Every scored test view",
    )
    source = (
        "trained by this run"
        if nerf.trained
        else "loaded from the cache (`nerf/cache.json` matched: same implementation, code, "
        "preset, budget and data), not trained again"
    )
    paragraphs = [
        f"The NeRF ({metrics['preset']} preset, {metrics['iterations']} steps of training "
        f"in {metrics['seconds']:.0f} s) was {source}. "
        f"Its checkpoint, test renders and metrics are in `{nerf.folder.name}/`; delete that "
        "folder to train again, or train longer with "
        "`course nerf train --data data_synthetic/nerf_scene --out runs/nerf`.",
    ]
    note = quality_note(metrics, nerf.key)
    if note:
        paragraphs.append(note)
    return Section(
        TITLE,
        paragraphs,
        [summary, per_view],
        [
            (curve, "Test PSNR against training time"),
            (
                views,
                "Test views: the NeRF's render, the ground truth, the rendered depth "
                "(turbo colour map, white where the ray hits nothing)",
            ),
            (orbit, "An orbit around the scene rendered by the trained NeRF"),
        ],  # fmt: skip
    )
