"""The NeRF trainer (provided, not an exercise): ``course nerf train`` and ``course nerf render``.

It trains the student's NeRF (or, with ``--solutions``, the reference): every function of
modules 9 to 11 is called through the implementation switch on every step: ``get_rays``
builds the rays, ``NeRF`` is the field, ``train_step`` (and inside it ``render_rays``,
``sample_along_rays``, ``volume_render``, ``sample_pdf``, ``positional_encoding``)
trains it, and ``render_rays`` renders the test views.

What the trainer adds around them:
- its step (:class:`NeRFMethod`): batches of random rays across all training images,
  Adam; the rest is the training loop's (``loop.py``, shared with ``course scnerf
  train``): the learning rate's exponential decay from ``lr`` to ``lr_final`` over the
  budget (a number of steps, or ``--max-minutes``, in which case the decay follows the
  clock so a short run still ends decayed), the occupancy grid's refresh (the grid,
  ``occupancy.py``, skips the MLP on samples in empty space), the progress bar, atomic
  checkpoints that ``--resume`` picks up, and the guards that stop a divergence or a
  collapse with a clear message, keeping the last good checkpoint;
- the device chosen automatically (CUDA when present, else the CPU with one thread per
  core);
- evaluation: test PSNR, SSIM (scikit-image), test renders beside the ground truth with
  depth, an orbit GIF, and ``OUT/metrics.json`` with the PSNR-against-time curve.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from course import impl
from course.data.files import naming, replace_folder, temporary_path, write_atomically
from course.engine.loop import (
    LoopSettings,
    RunIdentity,
    TrainingLoop,
    constant_colour_psnr,
    preset_decay,
)
from course.engine.loop import load_checkpoint as _load_checkpoint
from course.engine.nerf_config import PRESETS, Preset
from course.engine.nerf_options import (
    TrainOptions,  # the options, written once
)
from course.engine.occupancy import OccupancyGrid, SkipEmpty
from course.provided.metrics import image_psnr, psnr, ssim

CHECKPOINT_KEYS = ("preset", "coarse", "fine", "optimizer", "grid", "step", "seconds", "curve")


# --- device and data ------------------------------------------------------------------


def pick_device(name: str | None = None) -> torch.device:
    """CUDA when present (or ``name``), else the CPU with one thread per core."""
    if name:
        return torch.device(name)
    if torch.cuda.is_available():
        return torch.device("cuda")
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    return torch.device("cpu")


@dataclass
class Views:
    """The rays and colours of a set of views, flattened: every pixel of every image."""

    rays_o: torch.Tensor  # (N, H, W, 3)
    rays_d: torch.Tensor  # (N, H, W, 3)
    rgb: torch.Tensor  # (N, H, W, 3)
    alphas: torch.Tensor  # (N, H, W): the silhouettes (1 everywhere without an alpha channel)
    c2w: torch.Tensor  # (N, 4, 4)
    K: torch.Tensor
    height: int
    width: int
    near: float
    far: float
    names: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        return int(self.rgb.shape[0])

    def evenly(self, count: int | None) -> Views:
        """``count`` evenly spaced views of these (all of them for None or fewer views)."""
        if count is None or self.count <= count:
            return self
        index = np.linspace(0, self.count - 1, count).round().astype(int).tolist()
        return dataclasses.replace(
            self,
            rays_o=self.rays_o[index],
            rays_d=self.rays_d[index],
            rgb=self.rgb[index],
            alphas=self.alphas[index],
            c2w=self.c2w[index],
            names=[self.names[k] for k in index],
        )


def views_rays(rays_module, K, c2w, height, width, device):
    """The rays of every camera ``c2w`` (N, 4, 4), by the student's ``get_rays``."""
    origins, directions = [], []
    for pose in c2w:
        o, d = rays_module.get_rays(height, width, K.to(device), pose.to(device))
        origins.append(torch.as_tensor(o, dtype=torch.float32, device=device))
        directions.append(torch.as_tensor(d, dtype=torch.float32, device=device))
    return torch.stack(origins), torch.stack(directions)


def load_views(data_dir, split: str, device, downscale: int = 1) -> Views:
    """The ``split`` of a Blender-format folder, with its rays from ``get_rays``."""
    from course.data.blender import load_blender

    data = load_blender(data_dir, split, downscale=downscale, white_background=True)
    rays = impl.load("nerf.rays")
    rays_o, rays_d = views_rays(rays, data.K, data.c2w, data.height, data.width, device)
    return Views(
        rays_o=rays_o,
        rays_d=rays_d,
        rgb=data.images.to(device),
        alphas=data.alphas,
        c2w=data.c2w.to(device),
        K=data.K,
        height=data.height,
        width=data.width,
        near=float(data.near),
        far=float(data.far),
        names=[Path(p).stem for p in data.file_paths],
    )


# Cameras whose axes all lie within this many degrees of their mean face forward (LLFF).
FORWARD_FACING_DEG = 20.0


def scene_cube(
    c2w: torch.Tensor, far: float, near: float | None = None, K=None, size=None
) -> tuple[torch.Tensor, float]:
    """The cube the occupancy grid covers (and the scene frame maps to [-1, 1]^3).

    Cameras that look at a common point (an orbit): the cube is centred on the point
    closest to every camera's viewing axis (least squares) and reaches ``far`` from the
    nearest camera along its axis. For the Blender scenes (cameras at radius 4 looking at
    the origin, far 6) it is the cube of half-size 2 around the origin (their objects lie
    within 1.5 of it).

    Given ``near``, the cameras must really converge: their axes spread at least
    ``FORWARD_FACING_DEG`` from the mean axis, and that point lies between ``near`` and
    ``far`` in front of every camera. Forward-facing cameras (nearly parallel axes) fail
    this: their least-squares point is ill-conditioned (it can land behind them, or deep in
    the scene), and a cube around it would cut the scene off. They get the cube around
    their viewing frusta between ``near`` and ``far`` instead (the image corners through
    ``K`` and ``size = (width, height)`` when given, else the axes), 10% larger for the
    lens's distortion.
    With the occupancy grid, points outside the cube are empty.
    """
    centres = c2w[:, :3, 3].double()
    axes = -c2w[:, :3, 2].double()
    axes = axes / axes.norm(dim=1, keepdim=True)
    eye = torch.eye(3, dtype=torch.float64)
    projectors = eye - axes[:, :, None] * axes[:, None, :]  # onto each axis's normal plane
    A = projectors.sum(0)
    b = (projectors @ centres[:, :, None]).sum(0)[:, 0]
    converging = torch.linalg.matrix_rank(A) == 3
    centre = torch.linalg.solve(A, b) if converging else centres.mean(0)
    if near is not None:
        depth = ((centre - centres) * axes).sum(1)
        mean_axis = axes.mean(0) / axes.mean(0).norm().clamp_min(1e-12)
        spread = float(torch.rad2deg(torch.arccos((axes @ mean_axis).clamp(-1, 1))).max())
        converging = (
            converging
            and spread >= FORWARD_FACING_DEG
            and bool(((depth > near) & (depth < far)).all())
        )
        if not converging:
            return _frustum_cube(c2w.double(), float(near), float(far), K, size)
    distance = (centres - centre).norm(dim=1).min()
    half_size = max(float(far - distance), 0.05 * float(far))
    return centre.float(), half_size


def views_cube(views) -> tuple[torch.Tensor, float]:
    """:func:`scene_cube` of loaded views (anything with ``c2w, near, far, K, width,
    height``)."""
    return scene_cube(views.c2w.cpu(), views.far, views.near, views.K, (views.width, views.height))


def _frustum_cube(c2w, near: float, far: float, K, size) -> tuple[torch.Tensor, float]:
    """The cube around every camera's frustum between the depths ``near`` and ``far``."""
    if K is not None and size is not None:
        K = torch.as_tensor(K, dtype=torch.float64)
        width, height = size
        u = torch.tensor([0.0, width, 0.0, width], dtype=torch.float64)
        v = torch.tensor([0.0, 0.0, height, height], dtype=torch.float64)
        x = (u - K[0, 2]) / K[0, 0]
        y = -(v - K[1, 2]) / K[1, 1]  # OpenGL camera: +y up, looking down -z
        rays = torch.stack([x, y, -torch.ones_like(x)], dim=-1)
    else:
        rays = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    rays = torch.cat([rays * near, rays * far])  # camera-frame points at both depths
    points = rays[None] @ c2w[:, :3, :3].transpose(1, 2) + c2w[:, None, :3, 3]
    points = points.reshape(-1, 3)
    low, high = points.min(0).values, points.max(0).values
    half_size = 1.1 * float((high - low).max()) / 2
    return ((low + high) / 2).float(), max(half_size, 0.05 * far)


# --- the models -------------------------------------------------------------------------


def build_models(preset: Preset, device, network=None):
    """(coarse, fine) NeRFs of the student's (or the reference's) ``NeRF``; fine may be None.

    ``network`` replaces the ``NeRF`` class (benchmarks build the peers' variants with it).
    """
    network = network or impl.load("nerf.model").NeRF

    def make():
        return network(
            depth=preset.depth,
            width=preset.width,
            skips=preset.skips,
            pos_freqs=preset.pos_freqs,
            dir_freqs=preset.dir_freqs,
        ).to(device)

    coarse = make()
    fine = make() if preset.separate_fine and preset.n_fine > 0 else None
    return coarse, fine


def _parameters(coarse, fine):
    return list(coarse.parameters()) + (list(fine.parameters()) if fine is not None else [])


def _density_fn(model):
    def density(points):
        directions = torch.zeros_like(points)
        directions[:, 2] = -1.0
        return model(points, directions)[1].reshape(-1).float()

    return density


# --- checkpoints ------------------------------------------------------------------------


def load_checkpoint(path: Path, device) -> dict:
    """A checkpoint of either trainer (``loop.save_checkpoint`` wrote it), or a one-line
    :class:`TrainingError` when it is missing or not one."""
    return _load_checkpoint(path, device, CHECKPOINT_KEYS)


def models_from_checkpoint(state: dict, device):
    preset = Preset(**{**state["preset"], "skips": tuple(state["preset"]["skips"])})
    coarse, fine = build_models(preset, device)
    coarse.load_state_dict(state["coarse"])
    if fine is not None:
        fine.load_state_dict(state["fine"])
    grid = OccupancyGrid.from_state(state["grid"], device) if state.get("grid") else None
    return preset, coarse, fine, grid


# --- rendering whole images -------------------------------------------------------------


@torch.no_grad()
def render_image(model_module, coarse, fine, rays_o, rays_d, near, far, preset, chunk=4096) -> dict:
    """Render rays (..., 3), e.g. an image's (H, W, 3), by the student's ``render_rays``
    (deterministic, white background), in chunks; returns rgb (..., 3), depth and acc (...),
    on the CPU."""
    shape = rays_o.shape[:-1]
    flat_o, flat_d = rays_o.reshape(-1, 3), rays_d.reshape(-1, 3)
    parts = {"rgb": [], "depth": [], "acc": []}
    for start in range(0, flat_o.shape[0], chunk):
        out = model_module.render_rays(
            coarse, fine, flat_o[start : start + chunk], flat_d[start : start + chunk],
            near, far, preset.n_coarse, preset.n_fine, perturb=False, white_background=True,
        )  # fmt: skip
        final = out.get("fine", out["coarse"])
        for key in parts:
            parts[key].append(final[key].detach().float().cpu())
    return {
        "rgb": torch.cat(parts["rgb"]).reshape(*shape, 3).clamp(0, 1),
        "depth": torch.cat(parts["depth"]).reshape(shape),
        "acc": torch.cat(parts["acc"]).reshape(shape),
    }


def _fields(coarse, fine, grid):
    """The fields that render: the networks wrapped by the grid when there is one."""
    if grid is None:
        return coarse, fine
    return SkipEmpty(coarse, grid), (SkipEmpty(fine, grid) if fine is not None else None)


def depth_image(depth: torch.Tensor, acc: torch.Tensor, near: float, far: float) -> np.ndarray:
    """A depth map as an RGB image (turbo colour map), white where the ray hit nothing."""
    import matplotlib

    surface = (depth / acc.clamp_min(1e-6)).numpy()
    scaled = np.clip((surface - near) / (far - near), 0, 1)
    colours = matplotlib.colormaps["turbo"](scaled)[..., :3]
    alpha = np.clip(acc.numpy(), 0, 1)[..., None]
    return colours * alpha + (1 - alpha)


def _to_uint8(image) -> np.ndarray:
    image = image.numpy() if isinstance(image, torch.Tensor) else image
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)


def orbit_poses(c2w: torch.Tensor, n_frames: int = 40) -> torch.Tensor:
    """Camera-to-world matrices on a circle around the world z axis, at the mean radius
    and elevation of the cameras ``c2w``, looking at the scene's centre (the cameras'
    look-at point; for a single camera, the point one unit ahead of it)."""
    centre, _ = scene_cube(c2w.cpu(), 1.0)
    offsets = c2w[:, :3, 3].cpu() - centre
    if float(offsets.norm(dim=1).max()) < 1e-6:  # one camera (or all at one place)
        offsets = c2w[:, :3, 2].cpu().mean(0, keepdim=True)  # orbit a unit ahead of it
        centre = c2w[:, :3, 3].cpu().mean(0) - offsets[0]
    radius = float(offsets.norm(dim=1).mean())
    elevation = float(torch.asin((offsets[:, 2] / offsets.norm(dim=1)).clamp(-1, 1)).mean())
    poses = []
    for k in range(n_frames):
        azimuth = 2 * math.pi * k / n_frames
        eye = centre + radius * torch.tensor(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        back = (eye - centre) / (eye - centre).norm()  # the camera's +z (it looks down -z)
        right = torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0]), back)
        if right.norm() < 1e-6:
            right = torch.tensor([1.0, 0.0, 0.0])
        right = right / right.norm()
        up = torch.linalg.cross(back, right)
        pose = torch.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, up, back, eye
        poses.append(pose)
    return torch.stack(poses)


def write_orbit(path: Path, views: Views, fields, preset, n_frames=40, downscale=1,
                progress=True) -> str:  # fmt: skip
    """Render ``orbit_poses`` of the cameras of ``views`` with the fields (coarse, fine) as
    a GIF at ``path``: at 1 / ``downscale`` of the views' resolution (K scaled with it),
    each pixel repeated back to full size. Returns the file's name."""
    import imageio.v3 as iio
    from tqdm import tqdm

    model_module = impl.load("nerf.model")
    rays_module = impl.load("nerf.rays")
    device = views.rays_o.device
    K = views.K.clone().to(device)
    K[:2] /= downscale
    height, width = views.height // downscale, views.width // downscale
    for module in fields:
        if module is not None:
            module.eval()
    frames = []
    poses = orbit_poses(views.c2w, n_frames)
    for pose in tqdm(poses, desc="orbit", disable=not progress, leave=False):
        o, d = rays_module.get_rays(height, width, K, pose.to(device))
        image = render_image(model_module, *fields, o, d, views.near, views.far, preset)["rgb"]
        full = image.repeat_interleave(downscale, dim=0).repeat_interleave(downscale, dim=1)
        frames.append(_to_uint8(full))
    frames = np.stack(frames)
    write_atomically(
        path, lambda file: iio.imwrite(file, frames, extension=".gif", duration=80, loop=0)
    )
    return path.name


def write_renders(
    out: Path, views: Views, coarse, fine, grid, preset, orbit=True, orbit_frames=40, progress=True
) -> dict:
    """Render every view of ``views`` to ``out/test/`` (prediction | truth | depth), score
    them, and write ``out/orbit.gif``; returns the metrics."""
    import imageio.v3 as iio
    from tqdm import tqdm

    model_module = impl.load("nerf.model")
    fields = _fields(coarse, fine, grid)
    for module in fields:
        if module is not None:
            module.eval()
    # The views are written into a folder of this process beside out/test/, which then
    # replaces it whole: a run stopped midway leaves the old renders, not half of new ones.
    folder = temporary_path(out / "test")
    folder.mkdir(parents=True)
    psnrs, ssims = [], []
    try:
        for k in tqdm(range(views.count), desc="test views", disable=not progress, leave=False):
            o, d = views.rays_o[k], views.rays_d[k]
            image = render_image(model_module, *fields, o, d, views.near, views.far, preset)
            truth = views.rgb[k].cpu()
            psnrs.append(image_psnr(image["rgb"], truth))
            ssims.append(ssim(image["rgb"], truth))
            depth = depth_image(image["depth"], image["acc"], views.near, views.far)
            row = np.concatenate([image["rgb"].numpy(), truth.numpy(), depth], axis=1)
            png, npy = folder / f"{views.names[k]}.png", folder / f"{views.names[k]}_depth.npy"
            with naming(png):
                iio.imwrite(png, _to_uint8(row))
            with naming(npy):
                np.save(npy, image["depth"].numpy().astype(np.float32))
        replace_folder(folder, out / "test")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    metrics = {
        "test_psnr": float(np.mean(psnrs)),
        "test_ssim": float(np.mean(ssims)),
        "test_psnr_per_view": [float(v) for v in psnrs],
        "test_ssim_per_view": [float(v) for v in ssims],
    }
    if orbit:
        write_orbit(out / "orbit.gif", views, fields, preset, orbit_frames, progress=progress)
        metrics["orbit"] = "orbit.gif"
    return metrics


# --- training ---------------------------------------------------------------------------


def _centre_crop(views: Views, size: float) -> torch.Tensor:
    """Flat indices (into every pixel of every view) of the central ``size`` of each image."""
    h0 = int(views.height * (1 - size) / 2)
    w0 = int(views.width * (1 - size) / 2)
    rows = torch.arange(h0, views.height - h0)
    columns = torch.arange(w0, views.width - w0)
    pixels = (rows[:, None] * views.width + columns[None, :]).reshape(-1)
    images = torch.arange(views.count)[:, None] * (views.height * views.width)
    return (images + pixels[None, :]).reshape(-1)


def _probe_rays(views: Views, count: int, generator) -> tuple:
    """A fixed random set of test rays, for the PSNR-against-time curve."""
    n = views.rgb[..., 0].numel()
    index = torch.randperm(n, generator=generator)[: min(count, n)].to(views.rgb.device)
    return (
        views.rays_o.reshape(-1, 3)[index],
        views.rays_d.reshape(-1, 3)[index],
        views.rgb.reshape(-1, 3)[index],
    )


@torch.no_grad()
def _probe_psnr(model_module, fields, probe, views, preset) -> float:
    rays_o, rays_d, target = probe
    for module in fields:
        if module is not None:
            module.eval()
    rendered = render_image(model_module, *fields, rays_o, rays_d, views.near, views.far, preset)
    for module in fields:
        if module is not None:
            module.train()
    return psnr(torch.mean((rendered["rgb"] - target.cpu()) ** 2))


class NeRFMethod:
    """One NeRF training step (a batch of random rays across every training image, the
    student's ``train_step``) and the state it changes; the loop (``loop.py``) does the
    rest: budget, learning rate, occupancy grid, progress, checkpoints, guards."""

    def __init__(self, preset: Preset, coarse, fine, grid, train_views: Views, test_views: Views,
                 generator, probe_generator):  # fmt: skip
        self.preset = preset
        self.model_module = impl.load("nerf.model")
        self.coarse, self.fine, self.grid = coarse, fine, grid
        self.fields = _fields(coarse, fine, grid)  # what renders: the grid skips empty space
        self.optimizer = torch.optim.Adam(_parameters(coarse, fine), lr=preset.lr)
        self.decays = [preset_decay(self.optimizer, preset)]
        self.generator = generator
        self.views, self.test_views = train_views, test_views
        self.rays_o = train_views.rays_o.reshape(-1, 3)
        self.rays_d = train_views.rays_d.reshape(-1, 3)
        self.target = train_views.rgb.reshape(-1, 3)
        self.crop = _centre_crop(train_views, preset.precrop_size).to(self.rays_o.device)
        self.probe = _probe_rays(test_views, 2048, probe_generator)  # the curve's test rays

    def _batch(self, step: int, fraction: float) -> torch.Tensor:
        """Indices of this step's rays: from the images' centres during the warm-up."""
        preset, device = self.preset, self.rays_o.device
        size = (preset.batch_rays,)
        if step < preset.precrop_steps or fraction < preset.precrop_budget:
            pick = torch.randint(len(self.crop), size, generator=self.generator, device=device)
            return self.crop[pick]
        return torch.randint(self.rays_o.shape[0], size, generator=self.generator, device=device)

    def step(self, step: int, fraction: float) -> dict:
        index = self._batch(step, fraction)
        preset = self.preset
        try:
            stats = self.model_module.train_step(
                self.fields[0], self.fields[1], self.optimizer, self.rays_o[index],
                self.rays_d[index], self.target[index], self.views.near, self.views.far,
                preset.n_coarse, preset.n_fine, white_background=True, generator=self.generator,
            )  # fmt: skip
        except ValueError as error:
            if "finite" in str(error):  # train_step refuses a NaN loss: the loop says so
                return {"loss": math.nan, "psnr": math.nan}
            raise
        return {"loss": stats["loss"], "psnr": stats["psnr"]}

    def curve_point(self, step: int, fraction: float, recent_psnr) -> dict:
        return {"psnr": _probe_psnr(self.model_module, self.fields, self.probe,
                                    self.test_views, self.preset)}  # fmt: skip

    def grid_density(self, points: torch.Tensor) -> torch.Tensor:
        return _density_fn(self.coarse)(points)

    def parameters(self):
        return _parameters(self.coarse, self.fine)

    def state_dict(self) -> dict:
        return {
            "coarse": self.coarse.state_dict(),
            "fine": self.fine.state_dict() if self.fine is not None else None,
            "optimizer": self.optimizer.state_dict(),
            "grid": self.grid.state_dict() if self.grid is not None else None,
        }

    def load_state_dict(self, state: dict) -> None:
        self.coarse.load_state_dict(state["coarse"])
        if self.fine is not None and state.get("fine") is not None:
            self.fine.load_state_dict(state["fine"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.grid is not None and state.get("grid"):
            self.grid = OccupancyGrid.from_state(state["grid"], self.rays_o.device)
            self.fields = _fields(self.coarse, self.fine, self.grid)


def train(options: TrainOptions) -> dict:
    """Train, checkpoint, evaluate; returns the metrics written to ``OUT/metrics.json``."""
    if options.preset not in PRESETS:
        raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {options.preset!r}")
    if options.max_minutes is not None and not options.max_minutes > 0:
        raise ValueError(f"--max-minutes must be positive, got {options.max_minutes:g}")
    preset = PRESETS[options.preset].replace(**options.overrides)
    if options.iterations is not None:
        preset = preset.replace(iterations=int(options.iterations))
    out = Path(options.out)
    device = pick_device(options.device)
    # Made first: it refuses another run's checkpoint before the data is read.
    identity = RunIdentity("nerf", preset, Path(options.data), options.downscale)
    loop = TrainingLoop(LoopSettings.of(options, identity, preset.iterations, device))
    torch.manual_seed(options.seed)
    generator = torch.Generator(device=device).manual_seed(options.seed)
    probe_generator = torch.Generator().manual_seed(options.seed + 1)

    train_views = load_views(options.data, "train", device, options.downscale)
    test_views = load_views(options.data, "test", device, options.downscale)
    coarse, fine = build_models(preset, device, options.network)
    grid = None
    if preset.occupancy_grid:
        centre, half_size = views_cube(train_views)
        grid = OccupancyGrid(centre, half_size, preset.grid_resolution, device=device)
        grid.carve(train_views.c2w, train_views.K, train_views.alphas)
        grid.use_density = False  # until the warm-up ends
    method = NeRFMethod(preset, coarse, fine, grid, train_views, test_views, generator,
                        probe_generator)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    result = loop.run(method, generator, constant_colour_psnr(method.target))

    metrics = {
        "preset": preset.name,
        "config": {**preset.__dict__, "skips": list(preset.skips)},
        "implementation": impl.implementation(),
        "data": str(options.data),
        "device": str(device),
        **result.metrics(),
    }
    grid, fields = method.grid, method.fields  # a resumed run has the checkpoint's grid
    if grid is not None:
        metrics["occupancy"] = {
            "occupied_fraction": grid.occupied_fraction(),
            "samples_evaluated_fraction": fields[0].evaluated / max(fields[0].asked, 1),
        }
    if options.evaluate:
        metrics.update(
            write_renders(
                out,
                test_views.evenly(options.eval_views),
                coarse,
                fine,
                grid,
                preset,
                orbit=options.orbit,
                progress=options.progress,
            )  # fmt: skip
        )
    write_atomically(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics
