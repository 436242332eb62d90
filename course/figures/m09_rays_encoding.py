"""Figures of module 9: the rays of a camera and the positional encoding.

The rays of one test camera of the bundled NeRF scene (``get_rays``) in 3D with their
near and far bounds, the scene's bounding sphere, the cube the trainer's occupancy grid
covers and the training cameras; the sines and cosines of gamma(x); and the ablation of
the course: a small MLP fitted to one image from its pixel coordinates, with and without
``positional_encoding``.
"""

from __future__ import annotations

import json
import time

import matplotlib.pyplot as plt
import numpy as np
import torch

from data_synthetic import NERF_SCENE_DIR

from .. import impl
from . import Section, Table

TITLE = "Module 9: rays and positional encoding"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

TEST_VIEW = 0  # the camera whose rays are drawn, and the image the ablation fits
RAY_GRID = 8  # rays drawn: an 8 x 8 grid of the image's pixels
ABLATION_SIZE = 64  # the fitted image is resized to 64 x 64
ABLATION_FREQS = 8  # L of the encoding in the ablation (2^7 pi: 2 pixels a period at 64 px)
ABLATION_STEPS = 300
ABLATION_WIDTH = 96
ABLATION_LR = 3e-3


# ----------------------------------------------------------------------------- cameras


def camera_corners(c2w: np.ndarray, K: np.ndarray, height: int, width: int, size: float):
    """The apex and 4 image corners (5, 3) of a camera's frustum drawn ``size`` deep."""
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=float)
    x = (corners[:, 0] - K[0, 2]) / K[0, 0]
    y = (corners[:, 1] - K[1, 2]) / K[1, 1]
    directions = np.stack([x, -y, -np.ones(4)], axis=1)  # OpenGL camera: -z forward, +y up
    points = c2w[:3, 3] + size * directions @ c2w[:3, :3].T
    return np.vstack([c2w[:3, 3], points])


def draw_frustum(ax, c2w, K, height, width, size=0.4, **style):
    """A camera as a pyramid (apex at the centre), on a 3D axis."""
    apex, *corners = camera_corners(np.asarray(c2w), np.asarray(K), height, width, size)
    for corner in corners:
        ax.plot(*np.stack([apex, corner]).T, **style)
    loop = np.array([*corners, corners[0]])
    ax.plot(*loop.T, **style)


def draw_cube(ax, centre, half_size, **style):
    """The edges of the cube ``centre +- half_size``."""
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
    points = np.asarray(centre) + half_size * signs
    for a in range(8):
        for b in range(a + 1, 8):
            if np.sum(signs[a] != signs[b]) == 1:  # an edge joins corners differing in one axis
                ax.plot(*points[[a, b]].T, **style)


def draw_sphere(ax, radius, **style):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 25), np.linspace(0, np.pi, 13))
    ax.plot_wireframe(
        radius * np.cos(u) * np.sin(v), radius * np.sin(u) * np.sin(v), radius * np.cos(v),
        **style,
    )  # fmt: skip


def draw_rays(ax, rays_o, rays_d, near, far, every):
    """Every ``every``-th ray of (H, W, 3) origins and directions, from the camera to
    ``far``: grey before ``near``, blue inside [near, far], with the bounds marked."""
    o = np.asarray(rays_o)[every // 2 :: every, every // 2 :: every].reshape(-1, 3)
    d = np.asarray(rays_d)[every // 2 :: every, every // 2 :: every].reshape(-1, 3)
    start, end = o + near * d, o + far * d
    for a, b, c in zip(o, start, end, strict=True):
        ax.plot(*np.stack([a, b]).T, color="0.6", linewidth=0.6)
        ax.plot(*np.stack([b, c]).T, color="tab:blue", linewidth=0.8, alpha=0.8)
    ax.scatter(*start.T, color="tab:green", s=6, label=f"t = near = {near:g}")
    ax.scatter(*end.T, color="tab:red", s=6, label=f"t = far = {far:g}")


def rays_figure(rays, data_dir=NERF_SCENE_DIR, view=TEST_VIEW, every=None):
    """The 3D figure of the rays of test camera ``view``, drawn with ``rays.get_rays``."""
    from course.data.blender import load_blender
    from course.engine.nerf_train import views_cube

    test = load_blender(data_dir, "test")
    train = load_blender(data_dir, "train")
    scene = json.loads((data_dir / "scene.json").read_text())
    height, width = test.height, test.width
    rays_o, rays_d = rays.get_rays(height, width, test.K, test.c2w[view])
    every = every or max(1, width // RAY_GRID)
    figure = plt.figure(figsize=(9, 8))
    ax = figure.add_subplot(projection="3d")
    draw_rays(ax, rays_o.detach().cpu(), rays_d.detach().cpu(), test.near, test.far, every)
    draw_frustum(ax, test.c2w[view], test.K, height, width, 0.6, color="tab:blue")
    for pose in train.c2w[::4]:
        draw_frustum(ax, pose, train.K, height, width, 0.3, color="0.3", linewidth=0.6)
    ax.plot([], [], color="0.3", linewidth=0.6, label=f"training cameras ({len(train)}, 1 in 4)")
    draw_sphere(ax, scene["scene_radius"], color="tab:orange", linewidth=0.4, alpha=0.6)
    ax.plot(
        [], [], color="tab:orange", label=f"scene's bounding sphere (r = {scene['scene_radius']:g})"
    )
    centre, half_size = views_cube(train)
    draw_cube(ax, centre.numpy(), half_size, color="tab:purple", linewidth=0.8)
    ax.plot([], [], color="tab:purple", label=f"occupancy grid's cube (half-size {half_size:.2g})")
    limit = 1.1 * float(train.c2w[:, :3, 3].norm(dim=1).max())
    for set_limit in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        set_limit(-limit, limit)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (world)")
    ax.set_ylabel("y (world)")
    ax.set_zlabel("z (world, up)")
    ax.view_init(elev=25, azim=-35)
    n = len(range(every // 2, height, every)) * len(range(every // 2, width, every))
    ax.set_title(f"{n} of the {height} x {width} rays of test camera {view}, t in [near, far]")
    ax.legend(loc="upper left", fontsize=8)
    return figure


# ----------------------------------------------------------------------------- encoding


def encoding_figure(encoding, num_freqs=4, image_freqs=8):
    """gamma(x) for x in [-1, 1]: each frequency's sine and cosine, and all features."""
    x = torch.linspace(-1, 1, 801)[:, None]
    gamma = encoding.positional_encoding(x, num_freqs, include_input=True)[:, 1:]  # (N, 2L)
    figure = plt.figure(figsize=(13, 6))
    grid = figure.add_gridspec(num_freqs, 2, width_ratios=(1.2, 1), wspace=0.25)
    for k in range(num_freqs):
        ax = figure.add_subplot(grid[k, 0])
        ax.plot(x[:, 0], gamma[:, 2 * k], label="sin")
        ax.plot(x[:, 0], gamma[:, 2 * k + 1], "--", label="cos")
        ax.set_ylabel(f"$2^{k}\\pi$", rotation=0, labelpad=18)
        ax.set_ylim(-1.15, 1.15)
        ax.set_xlim(-1, 1)
        if k == 0:
            ax.set_title(f"sin and cos of $2^k \\pi x$, k = 0 .. {num_freqs - 1}")
            ax.legend(loc="upper right", fontsize=8, ncol=2)
        if k < num_freqs - 1:
            ax.set_xticklabels([])
        else:
            ax.set_xlabel("x")
    ax = figure.add_subplot(grid[:, 1])
    features = encoding.positional_encoding(x, image_freqs, include_input=False)
    ax.imshow(
        features.T.numpy(), aspect="auto", cmap="RdBu_r", vmin=-1, vmax=1,
        extent=(-1, 1, 2 * image_freqs - 0.5, -0.5), interpolation="nearest",
    )  # fmt: skip
    ax.set_yticks(range(0, 2 * image_freqs, 2))
    ax.set_yticklabels([f"sin $2^{{{k}}}\\pi x$" for k in range(image_freqs)], fontsize=8)
    ax.set_xlabel("x")
    ax.set_title(f"gamma(x), L = {image_freqs}: a sin row, then a cos row, per frequency")
    return figure


# ----------------------------------------------------------------------------- the ablation


def ablation_image(data_dir=NERF_SCENE_DIR, view=TEST_VIEW, size=ABLATION_SIZE) -> torch.Tensor:
    """Test view ``view`` composited on white and resized (area) to size x size: (S, S, 3)."""
    from PIL import Image

    rgba = np.asarray(Image.open(data_dir / "test" / f"r_{view}.png").convert("RGBA"))
    rgba = rgba.astype(np.float32) / 255
    rgb = rgba[..., :3] * rgba[..., 3:] + (1 - rgba[..., 3:])
    image = Image.fromarray((rgb * 255 + 0.5).astype(np.uint8)).resize((size, size), Image.BOX)
    return torch.tensor(np.asarray(image), dtype=torch.float32) / 255


def pixel_coordinates(height: int, width: int) -> torch.Tensor:
    """The pixel centres of an H x W image as (u, v) in [-1, 1]^2: (H * W, 2)."""
    u = (torch.arange(width, dtype=torch.float32) + 0.5) / width * 2 - 1
    v = (torch.arange(height, dtype=torch.float32) + 0.5) / height * 2 - 1
    rows, columns = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([columns, rows], dim=-1).reshape(-1, 2)


def fit_image(
    image, encode=None, steps=ABLATION_STEPS, width=ABLATION_WIDTH, lr=ABLATION_LR, seed=0
):
    """Fit an MLP (u, v) -> rgb to ``image`` (H, W, 3) by full-batch Adam on the MSE.

    ``encode`` maps the (H * W, 2) coordinates to the network's input (None: the raw
    coordinates). Returns ``(fitted image (H, W, 3), PSNR (dB) after every step)``.
    """
    from course.provided.metrics import psnr

    height, width_px = image.shape[:2]
    coordinates = pixel_coordinates(height, width_px)
    inputs = coordinates if encode is None else encode(coordinates)
    target = image.reshape(-1, 3)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        network = torch.nn.Sequential(
            torch.nn.Linear(inputs.shape[1], width), torch.nn.ReLU(),
            torch.nn.Linear(width, width), torch.nn.ReLU(),
            torch.nn.Linear(width, width), torch.nn.ReLU(),
            torch.nn.Linear(width, 3), torch.nn.Sigmoid(),
        )  # fmt: skip
    optimizer = torch.optim.Adam(network.parameters(), lr=lr)
    curve = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for _ in range(steps):
            optimizer.zero_grad()
            loss = torch.mean((network(inputs) - target) ** 2)
            loss.backward()
            optimizer.step()
            curve.append(psnr(loss))
        with torch.no_grad():
            fitted = network(inputs).reshape(height, width_px, 3)
    finally:
        torch.set_num_threads(threads)
    return fitted, curve


def ablation_figure(truth, fits: dict):
    """The truth beside each fit (name -> (image, curve)), and the PSNR curves."""
    from course.provided.metrics import image_psnr

    figure, axes = plt.subplots(1, len(fits) + 2, figsize=(4 * (len(fits) + 2), 4.2))
    axes[0].imshow(truth.numpy())
    axes[0].set_title(f"truth ({truth.shape[1]} x {truth.shape[0]})")
    for ax, (name, (image, _)) in zip(axes[1:], fits.items(), strict=False):
        ax.imshow(image.clamp(0, 1).numpy())
        ax.set_title(f"{name}\nPSNR {image_psnr(image, truth):.1f} dB")
    for ax in axes[:-1]:
        ax.set_xticks([])
        ax.set_yticks([])
    ax = axes[-1]
    for name, (_, curve) in fits.items():
        ax.plot(np.arange(1, len(curve) + 1), curve, label=name)
    ax.set_xlabel("Adam step")
    ax.set_ylabel("PSNR of the fit (dB)")
    ax.set_title("Training PSNR")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def render(context) -> Section:
    rays = impl.load("nerf.rays")
    encoding = impl.load("nerf.encoding")
    ray_figure = context.save(rays_figure(rays), "09_rays.png")
    frequency_figure = context.save(encoding_figure(encoding), "09_encoding.png")

    truth = ablation_image()
    fits, rows = {}, []
    for name, encode in (
        ("raw (u, v)", None),
        (
            f"gamma(u, v), L = {ABLATION_FREQS}",
            lambda uv: encoding.positional_encoding(uv, ABLATION_FREQS),
        ),
    ):
        start = time.perf_counter()
        image, curve = fit_image(truth, encode, steps=ABLATION_STEPS)
        seconds = time.perf_counter() - start
        fits[name] = (image, curve)
        inputs = 2 if encode is None else encoding.encoded_size(2, ABLATION_FREQS)
        rows.append([name, inputs, curve[-1], seconds])
    ablation = context.save(ablation_figure(truth, fits), "09_ablation.png")
    table = Table(
        ["network input", "input size", "PSNR after the last step (dB)", "seconds"],
        rows,
        f"The ablation: an MLP (3 hidden layers of {ABLATION_WIDTH}, ReLU, sigmoid output) "
        f"fitted to test view {TEST_VIEW} at {ABLATION_SIZE} x {ABLATION_SIZE} pixels from "
        f"its pixel coordinates, {ABLATION_STEPS} full-batch Adam steps (learning rate "
        f"{ABLATION_LR:g}), the same initialisation seed for both",
    )
    return Section(
        TITLE,
        [
            "`get_rays` gives one ray per pixel through its centre, from the camera's centre "
            "along a direction whose camera-frame z is -1 (so the ray parameter t is the "
            "depth). The trainer samples each ray in [near, far] = [2, 6], which holds the "
            "whole scene for cameras at radius 4.",
            "On raw pixel coordinates an MLP learns only a blurred image (its spectral "
            "bias); on their positional encoding the same network, trained for as long, "
            "fits the edges and textures.",
        ],
        [table],
        [
            (
                ray_figure,
                f"The rays of test camera {TEST_VIEW} (grey: before near; blue: "
                "from near to far) among the training cameras",
            ),
            (
                frequency_figure,
                "The positional encoding of x in [-1, 1]: the frequencies "
                "double from one pair of features to the next",
            ),
            (
                ablation,
                "A 2D image fitted from its pixel coordinates, without and with the "
                "positional encoding",
            ),
        ],  # fmt: skip
    )
