"""``course scnerf train``: a NeRF that learns its camera (modules 12 and 13 at work).

The loop of ``course nerf train`` (``loop.py``: budget, learning rates, the occupancy
grid, checkpoints, resume, the guards; module 11's networks and ``render_rays``), with a
step of its own (:class:`SCNeRFMethod`) whose rays are made by the student's
``SelfCalibratingCamera`` (module 12) instead of ``get_rays``, so that the photometric
loss reaches the camera, plus the projected ray distance on correspondences and the
curriculum (module 13):

1. **Data**: a self-calibration dataset (``docs/formats.md``): ``transforms_train.json``
   and ``transforms_test.json`` hold the initial camera (``fl_x, fl_y, cx, cy, k1, k2``,
   the poses), ``ground_truth.json``, when present, the truth. ``--init given`` starts
   from the transforms; ``--init self`` from the paper's start without COLMAP: focal
   length = the image width (a 53 degree field of view), principal point at the centre,
   no distortion, and every camera at the origin with the identity rotation (meant, as
   in the paper, for forward-facing captures).
2. **Correspondences** (``course.data.correspondences``): SIFT on the training
   images, pairs by viewing angle, ratio test, RANSAC; cached in
   ``OUT/correspondences.npz``.
3. **Each step**: a batch of random pixels of random training images, their rays by
   ``camera(idx, pixels)``, ``render_rays``, the MSE of both passes; once the ``prd``
   stage is on, ``+ prd_weight * mean(d)`` over a batch of correspondences, keeping only
   those whose distance is defined (both t > 0) and under ``prd_threshold_px`` (wrong
   matches that slipped through, and pairs the current camera cannot yet explain, do not
   pull). Two Adam optimisers: the networks' (the NeRF preset's schedule) and the
   camera's, one parameter group per camera group with its own learning rate
   (``CAMERA_LR``, decayed tenfold over the run). Groups the curriculum has not started
   have ``requires_grad`` off, so they neither move nor cost a gradient. With
   ``--fix-aspect-ratio`` both focal lengths then take their mean relative change, so
   ``fy / fx`` keeps the start's value.
4. **The curriculum** counts progress in thousandths of the budget (of the steps, or of
   the time with ``--max-minutes``): ``Curriculum({"nerf": 0, "camera": 1000 * s[0],
   ...})`` with the fractions ``schedule`` (default 0.1, 0.15, 0.2) for the stages
   ``camera``, ``distortion``, ``prd`` that ``--stages`` keeps (default all three;
   ``--stages none`` is NeRF on a frozen camera).
5. **Evaluation**: the learned training poses are aligned to the reference ones (the
   truth when known, else the initial transforms) by a similarity; the held-out views'
   reference poses are carried into the learned frame by its inverse and rendered with
   the learned intrinsics, distortion and offsets. With ground truth, the camera's
   errors (``course.evaluation.calibration``) are recorded during training and at the end.

Writes ``OUT/checkpoint.pt`` (resumable with ``--resume``), ``OUT/metrics.json``,
``OUT/camera.json`` (the learned ``fl_x, fl_y, cx, cy`` in the dataset's pixel frame,
centres at i + 0.5, ``k1, k2`` and ``frames[].transform_matrix`` of the training views,
then the test views at their aligned poses), ``OUT/test/*.png`` and
``OUT/correspondences.npz``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from course import impl
from course.data.blender import load_blender
from course.data.correspondences import DEFAULTS as MATCH_DEFAULTS
from course.data.correspondences import load_or_find
from course.data.files import write_atomically
from course.engine.loop import (
    Decay,
    LoopSettings,
    RunIdentity,
    TrainingLoop,
    constant_colour_psnr,
    preset_decay,
)
from course.engine.nerf_config import PRESETS
from course.engine.nerf_train import (
    Views,
    _density_fn,
    _fields,
    _parameters,
    build_models,
    pick_device,
    render_image,
    scene_cube,
    write_renders,
)
from course.engine.occupancy import OccupancyGrid
from course.engine.scnerf_options import DEFAULT_SCHEDULE, STAGE_CHOICES, SCTrainOptions
from course.evaluation.calibration import (
    align_poses,
    camera_errors,
    image_pixels,
    load_calibration_ground_truth,
    map_poses,
    pixel_ray_error,
    pose_errors_from_c2w,
    true_directions,
)
from course.provided.metrics import image_psnr, psnr, ssim

# Adam's step sizes per camera group at the start (decayed tenfold by the end). Adam moves
# each parameter by about its learning rate per step, so these are in the parameters'
# units: intrinsics in units of the focal length (scaled by it below), the 6D rotation in
# radians, translations in units of the scene cube's half-size (scaled below), the
# distortion coefficients as they are, and the offsets in camera-frame units.
CAMERA_LR = {
    "intrinsics": 1e-3,
    "extrinsics_rotation": 1e-3,
    "extrinsics_translation": 5e-4,
    "distortion": 1e-3,
    "ray_offsets": 2e-6,
}
# The NeRF preset's fields changed for this trainer: fewer samples and rays a step, so a
# laptop takes about twice the steps in the same time (measured on scnerf_forward: 18.4 dB
# after 2 minutes against 16.9 with the cpu preset as it is).
PRESET_CHANGES = {"cpu": {"n_coarse": 32, "n_fine": 16, "batch_rays": 512}}
PRD_BATCH = 1024
PRD_EXTRA_STEPS = 3  # camera-only steps on the distance after each joint step


# --- data -------------------------------------------------------------------------------


@dataclass
class SceneFrame:
    """The NeRF's own coordinates: the scene cube mapped onto [-1, 1]^3.

    The positional encoding's frequencies (``2^k pi x``) suit a scene of about unit size, as
    the Blender scenes are; a forward-facing scene 9 units deep would get no low
    frequency at all. Rays are mapped by ``o -> (o - centre) / scale``, ``d -> d / scale``,
    so a sample's t (the depth, hence near and far) is unchanged.
    """

    centre: torch.Tensor
    scale: float

    def __call__(self, rays_o: torch.Tensor, rays_d: torch.Tensor):
        centre = self.centre.to(rays_o)
        return (rays_o - centre) / self.scale, rays_d / self.scale


def _frames(folder: Path, split: str) -> list[str]:
    data = json.loads((folder / f"transforms_{split}.json").read_text())
    return [str(frame["file_path"]) for frame in data["frames"]]


def self_start(height: int, width: int, n_images: int):
    """The paper's start without COLMAP: K from the image size, identity poses at 0."""
    K = np.array([[width, 0.0, width / 2], [0.0, width, height / 2], [0.0, 0.0, 1.0]])
    return K, np.zeros(2), np.tile(np.eye(4), (n_images, 1, 1))


def _curriculum(options: SCTrainOptions):
    curriculum_module = impl.load("scnerf.curriculum")
    starts = {"nerf": 0}
    for stage, fraction in zip(STAGE_CHOICES, options.schedule, strict=True):
        if stage in options.stages:
            starts[stage] = int(round(1000 * fraction))
    return curriculum_module.Curriculum(starts)


# --- the camera's optimiser ------------------------------------------------------------


def camera_optimizer(camera, focal: float, scene_scale: float) -> torch.optim.Adam:
    groups = camera.parameter_groups()
    rotation, translation = groups["extrinsics"]
    settings = [
        ("intrinsics", groups["intrinsics"], CAMERA_LR["intrinsics"] * focal),
        ("extrinsics", [rotation], CAMERA_LR["extrinsics_rotation"]),
        ("extrinsics", [translation], CAMERA_LR["extrinsics_translation"] * scene_scale),
        ("distortion", groups["distortion"], CAMERA_LR["distortion"]),
        ("ray_offsets", groups["ray_offsets"], CAMERA_LR["ray_offsets"]),
    ]
    return torch.optim.Adam(
        [
            {"params": params, "lr": lr, "initial_lr": lr, "name": name}
            for name, params, lr in settings
        ]
    )


@torch.no_grad()
def _tie_focal_lengths(camera) -> None:
    """Keep fy / fx at its initial value: both focal lengths get their mean relative change."""
    residual = camera.intrinsics_residual
    f0 = torch.stack([camera.K0[0, 0], camera.K0[1, 1]])
    relative = (residual[:2] / f0).mean()
    residual[:2] = relative * f0


def _set_trainable(camera, active: frozenset) -> None:
    for name, params in camera.parameter_groups().items():
        for p in params:
            p.requires_grad_(name in active)


# --- evaluation ---------------------------------------------------------------------------


@torch.no_grad()
def camera_frame_rays(camera, pixels: np.ndarray, image: int = 0) -> np.ndarray:
    """The learned camera-frame rays (M, 3) of ``pixels``: world rays turned back by the pose."""
    p = torch.as_tensor(pixels, dtype=torch.float32, device=camera.K0.device)
    _, d = camera(image, p)
    R = camera.c2w(torch.tensor([image]))[0, :3, :3]
    return (d @ R).double().cpu().numpy()


@torch.no_grad()
def learned_state(camera) -> dict:
    return {
        "K": camera.intrinsics().double().cpu().numpy(),
        "k": camera.distortion().double().cpu().numpy(),
        "c2w": camera.c2w().double().cpu().numpy(),
    }


def calibration_report(camera, truth, train_true_c2w, height, width, stride=4) -> dict:
    """The camera's errors against the truth (see ``course.evaluation.calibration``)."""
    state = learned_state(camera)
    pixels = image_pixels(height, width, stride)
    ray_px, _ = pixel_ray_error(
        camera_frame_rays(camera, pixels),
        true_directions(truth.K, truth.distortion, pixels),
        float(truth.K[0, 0]),
    )
    return {
        "pixel_ray_error_px": ray_px,
        **camera_errors(state["K"], state["k"], truth.K, truth.distortion),
        **pose_errors_from_c2w(state["c2w"], train_true_c2w),
    }


def _test_camera(camera_module, camera, c2w_test: np.ndarray):
    """A camera with the learned intrinsics, distortion and offsets at the poses given."""
    K = camera.intrinsics().detach()
    test = camera_module.SelfCalibratingCamera(
        camera.height,
        camera.width,
        K.cpu(),
        torch.as_tensor(c2w_test, dtype=torch.float32),
        tuple(float(v) for v in camera.distortion().detach().cpu()),
        camera.grid_size,
    ).to(K.device)
    with torch.no_grad():
        test.ray_origin_offset.copy_(camera.ray_origin_offset)
        test.ray_direction_offset.copy_(camera.ray_direction_offset)
    return test


@torch.no_grad()
def _image_rays(camera, count: int, height: int, width: int, device):
    pixels = torch.as_tensor(image_pixels(height, width), dtype=torch.float32, device=device)
    origins, directions = [], []
    for k in range(count):
        o, d = camera(k, pixels)
        origins.append(o.reshape(height, width, 3))
        directions.append(d.reshape(height, width, 3))
    return torch.stack(origins), torch.stack(directions)


def _prd_values(prd_module, camera, matches, index=None) -> torch.Tensor:
    device = camera.K0.device
    index = slice(None) if index is None else index
    return prd_module.projected_ray_distance(
        camera,
        torch.as_tensor(matches.idx_a[index], device=device),
        torch.as_tensor(matches.idx_b[index], device=device),
        torch.as_tensor(matches.p_a[index], dtype=torch.float32, device=device),
        torch.as_tensor(matches.p_b[index], dtype=torch.float32, device=device),
    )


def _prd_loss(prd_module, camera, matches, threshold: float, generator):
    """The mean projected ray distance of a batch of trusted correspondences, and their count.

    A pair is trusted when its distance is defined (both t > 0) and under the threshold:
    the fixed cap (wrong matches), tightened to 3 times the batch's median once the camera
    explains most pairs (never under 1 px, the matching noise's scale).
    """
    device = camera.K0.device
    count = min(PRD_BATCH, len(matches))
    pick = torch.randint(len(matches), (count,), generator=generator, device=device).cpu().numpy()
    d = _prd_values(prd_module, camera, matches, pick)
    finite = torch.isfinite(d)
    if not bool(finite.any()):
        return None, 0
    limit = min(threshold, max(1.0, 3.0 * float(d[finite].detach().median())))
    keep = finite & (d < limit)
    used = int(keep.sum())
    return (d[keep].mean() if used else None), used


# --- training -----------------------------------------------------------------------------


def _tick(fraction: float) -> int:
    """The curriculum's clock: thousandths of the budget."""
    return min(int(1000 * fraction), 1000)


class SCNeRFMethod:
    """One step of the NeRF and its camera together, and the state it changes; the loop
    (``loop.py``) does the rest, as for ``course nerf train``.

    A step: the curriculum's groups are made trainable, a batch of random pixels of random
    training images gets its rays from the camera, both passes' MSE (plus, once the ``prd``
    stage is on, the projected ray distance) trains networks and camera; then the camera
    takes ``PRD_EXTRA_STEPS`` more steps on the distance alone.
    """

    def __init__(self, options: SCTrainOptions, preset, curriculum, camera, coarse, fine, grid,
                 frame: SceneFrame, train_data, focal: float, matches, threshold: float,
                 generator, truth=None):  # fmt: skip
        self.options, self.preset, self.curriculum = options, preset, curriculum
        self.model_module = impl.load("nerf.model")
        self.prd_module = impl.load("scnerf.prd")
        self.camera, self.coarse, self.fine, self.grid = camera, coarse, fine, grid
        self.fields = _fields(coarse, fine, grid)
        self.frame, self.matches, self.threshold = frame, matches, threshold
        self.generator = generator
        self.device = camera.K0.device
        self.images = train_data.images.to(self.device)
        height, width, n_images = train_data.height, train_data.width, len(train_data)
        self.camera_shape = [height, width, n_images, options.grid_size]
        self.near, self.far = train_data.near, train_data.far
        self.optimizer = torch.optim.Adam(_parameters(coarse, fine), lr=preset.lr)
        self.camera_optimizer = camera_optimizer(camera, focal, frame.scale)
        self.decays = [
            preset_decay(self.optimizer, preset),
            Decay(self.camera_optimizer, 0.1,
                  [group["initial_lr"] for group in self.camera_optimizer.param_groups]),
        ]  # fmt: skip
        self.truth = truth  # with ground truth, the curve records the camera's errors
        self.train_true = truth.poses(train_data.file_paths) if truth is not None else None
        probe = torch.Generator().manual_seed(options.seed + 7)  # the curve's fixed pairs
        self.probe_matches = torch.randperm(len(matches), generator=probe)[:2000].numpy()

    def _camera_step(self) -> None:
        self.camera_optimizer.step()
        if self.options.fix_aspect_ratio:
            _tie_focal_lengths(self.camera)

    def step(self, step: int, fraction: float) -> dict:
        options, preset, camera = self.options, self.preset, self.camera
        groups = self.curriculum.groups(_tick(fraction))
        _set_trainable(camera, groups)
        n_images, height, width = self.images.shape[:3]
        flat = torch.randint(n_images * height * width, (preset.batch_rays,),
                             generator=self.generator, device=self.device)  # fmt: skip
        image_idx, pixel = flat // (height * width), flat % (height * width)
        rows, columns = pixel // width, pixel % width
        pixels = torch.stack([columns, rows], dim=-1).float() + 0.5
        target = self.images[image_idx, rows, columns]
        rays_o, rays_d = self.frame(*camera(image_idx, pixels))
        out_rays = self.model_module.render_rays(
            self.fields[0], self.fields[1], rays_o, rays_d, self.near, self.far,
            preset.n_coarse, preset.n_fine, perturb=True, white_background=True,
            generator=self.generator,
        )  # fmt: skip
        loss_rgb = torch.mean((out_rays["coarse"]["rgb"] - target) ** 2)
        final = out_rays.get("fine") or out_rays["coarse"]
        mse_final = torch.mean((final["rgb"] - target) ** 2)
        loss = loss_rgb + (mse_final if out_rays.get("fine") is not None else 0.0)
        use_prd = "prd" in groups and len(self.matches) > 0
        prd_used, prd_term = 0, None
        if use_prd:
            prd_loss, prd_used = self._prd_loss()
            if prd_used:
                prd_term = options.prd_weight * prd_loss
        total = loss if prd_term is None else loss + prd_term
        if not bool(torch.isfinite(total)):  # nothing is stepped; the loop stops the run
            return {"loss": math.nan, "psnr": math.nan}
        self.optimizer.zero_grad(set_to_none=True)
        self.camera_optimizer.zero_grad(set_to_none=True)
        if prd_term is not None and options.lens_from_prd:
            # The photometric loss trains the poses and offsets; the lens learns from
            # the correspondences alone.
            loss.backward()
            for group in ("intrinsics", "distortion"):
                for p in camera.parameter_groups()[group]:
                    p.grad = None
            prd_term.backward()
        else:
            total.backward()
        self.optimizer.step()
        if len(groups) > 1:
            self._camera_step()
        if use_prd:
            # The distance is cheap next to a NeRF step: the camera takes a few more
            # steps on it alone (a bundle adjustment running beside the NeRF).
            for _ in range(PRD_EXTRA_STEPS):
                prd_loss, used = self._prd_loss()
                if used:
                    self.camera_optimizer.zero_grad(set_to_none=True)
                    (options.prd_weight * prd_loss).backward()
                    self._camera_step()
        return {
            "loss": float(total.detach()),
            "psnr": float(psnr(mse_final.detach())),
            "stage": self.curriculum.stage(_tick(fraction)),
            "prd": prd_used,
        }

    def _prd_loss(self):
        return _prd_loss(self.prd_module, self.camera, self.matches, self.threshold,
                         self.generator)  # fmt: skip

    def curve_point(self, step: int, fraction: float, recent_psnr) -> dict:
        point = {"stage": self.curriculum.stage(_tick(fraction))}
        if recent_psnr is not None:
            point["train_psnr_recent"] = recent_psnr
        if len(self.matches):
            with torch.no_grad():
                d = _prd_values(self.prd_module, self.camera, self.matches, self.probe_matches)
            point["prd_px_median"] = (
                float(torch.nanmedian(d)) if bool(torch.isfinite(d).any()) else None
            )
        if self.truth is not None:
            height, width = self.images.shape[1:3]
            point.update(calibration_report(self.camera, self.truth, self.train_true, height,
                                            width, stride=8))  # fmt: skip
        return point

    def grid_density(self, points: torch.Tensor) -> torch.Tensor:
        return _density_fn(self.coarse)(points)

    def parameters(self):
        return [*_parameters(self.coarse, self.fine), *self.camera.parameters()]

    def state_dict(self) -> dict:
        return {
            "coarse": self.coarse.state_dict(),
            "fine": self.fine.state_dict() if self.fine is not None else None,
            "camera": self.camera.state_dict(),
            "camera_shape": self.camera_shape,
            "optimizer": self.optimizer.state_dict(),
            "camera_optimizer": self.camera_optimizer.state_dict(),
            "scene_frame": {"centre": self.frame.centre.tolist(), "scale": self.frame.scale},
            "grid": self.grid.state_dict() if self.grid is not None else None,
            "stages": list(self.options.stages),
        }

    def load_state_dict(self, state: dict) -> None:
        self.coarse.load_state_dict(state["coarse"])
        if self.fine is not None and state.get("fine") is not None:
            self.fine.load_state_dict(state["fine"])
        self.camera.load_state_dict(state["camera"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.camera_optimizer.load_state_dict(state["camera_optimizer"])
        if self.grid is not None and state.get("grid"):
            self.grid = OccupancyGrid.from_state(state["grid"], self.device)
            self.fields = _fields(self.coarse, self.fine, self.grid)


def train(options: SCTrainOptions) -> dict:
    """Train NeRF and camera together; returns the metrics written to ``OUT/metrics.json``."""
    if options.init not in ("given", "self"):
        raise ValueError(f"--init must be 'given' or 'self', got {options.init!r}")
    unknown = set(options.stages) - set(STAGE_CHOICES)
    if unknown:
        raise ValueError(
            f"--stages: unknown stage(s) {sorted(unknown)}; choose from {STAGE_CHOICES}"
        )
    if options.preset not in PRESETS:
        raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {options.preset!r}")
    if options.max_minutes is not None and not options.max_minutes > 0:
        raise ValueError(f"--max-minutes must be positive, got {options.max_minutes:g}")
    if len(options.schedule) != 3 or not all(0 <= s < 1 for s in options.schedule):
        raise ValueError(f"--schedule needs three fractions in [0, 1), got {options.schedule}")
    preset = PRESETS[options.preset].replace(
        **{**PRESET_CHANGES.get(options.preset, {}), **options.overrides}
    )
    if options.iterations is not None:
        preset = preset.replace(iterations=int(options.iterations))
    data_dir, out = Path(options.data), Path(options.out)
    device = pick_device(options.device)
    # Made first: it refuses another run's checkpoint before SIFT runs or anything is written.
    identity = RunIdentity("scnerf", preset, data_dir, same={"init": options.init})
    loop = TrainingLoop(LoopSettings.of(options, identity, preset.iterations, device))
    torch.manual_seed(options.seed)
    generator = torch.Generator(device=device).manual_seed(options.seed)
    camera_module = impl.load("scnerf.camera")
    curriculum = _curriculum(options)

    train_data = load_blender(data_dir, "train")
    test_data = load_blender(data_dir, "test")
    height, width, n_train = train_data.height, train_data.width, len(train_data)
    truth = load_calibration_ground_truth(data_dir)
    if options.init == "self":
        K0, k0, c2w0 = self_start(height, width, n_train)
    else:
        K0 = train_data.K.double().numpy()
        k0 = np.asarray(train_data.distortion, dtype=np.float64)
        c2w0 = train_data.c2w.double().numpy()
    camera = camera_module.SelfCalibratingCamera(
        height, width, torch.as_tensor(K0, dtype=torch.float32),
        torch.as_tensor(c2w0, dtype=torch.float32), tuple(float(v) for v in k0),
        options.grid_size,
    ).to(device)  # fmt: skip
    coarse, fine = build_models(preset, device)
    centre, half_size = scene_cube(
        torch.as_tensor(c2w0, dtype=torch.float32), train_data.far, train_data.near, K0,
        (width, height),
    )  # fmt: skip
    if options.init == "self":
        centre = torch.tensor([0.0, 0.0, -0.5 * (train_data.near + train_data.far)])
    frame = SceneFrame(centre, half_size)
    grid = None
    if preset.occupancy_grid:
        grid = OccupancyGrid(torch.zeros(3), 1.0, preset.grid_resolution, device=device)
        grid.use_density = False

    out.mkdir(parents=True, exist_ok=True)
    matches = load_or_find(
        out / "correspondences.npz", train_data.images.numpy(), c2w0, **options.matching
    )
    threshold = options.prd_threshold_px or 0.03 * math.hypot(height, width)
    method = SCNeRFMethod(options, preset, curriculum, camera, coarse, fine, grid, frame,
                          train_data, float(K0[0, 0]), matches, threshold, generator,
                          truth)  # fmt: skip
    result = loop.run(method, generator, constant_colour_psnr(method.images.reshape(-1, 3)))
    _set_trainable(camera, frozenset())
    curve = result.curve

    metrics = {
        "kind": "scnerf",
        "preset": preset.name,
        "init": options.init,
        "stages": list(options.stages),
        "schedule": list(options.schedule),
        "fix_aspect_ratio": options.fix_aspect_ratio,
        "curriculum": curriculum.starts,
        "implementation": impl.implementation(),
        "data": str(options.data),
        "device": str(device),
        **result.metrics(),
        "correspondences": {**matches.summary(), "threshold_px": threshold},
    }
    if len(matches):
        with torch.no_grad():
            d = _prd_values(method.prd_module, camera, matches)
        finite = d[torch.isfinite(d)]
        metrics["prd_px_median"] = float(finite.median()) if len(finite) else None
        metrics["correspondences"]["used_final"] = int((finite < threshold).sum())
    if truth is not None:
        metrics["camera"] = calibration_report(camera, truth, method.train_true, height, width,
                                               stride=1)  # fmt: skip
        metrics["camera_start"] = curve[0] if curve else None
    test_c2w = test_poses(camera, train_data, test_data, truth)
    write_camera_json(out / "camera.json", camera, data_dir, learned_state(camera), test_c2w,
                      train_data)  # fmt: skip
    if options.evaluate:
        views = held_out_views(camera_module, camera, frame, test_c2w, test_data, train_data)
        renders = write_renders(
            out, views.evenly(options.eval_views), coarse, fine, method.grid, preset,
            orbit=False, progress=options.progress,
        )  # fmt: skip
        metrics.update(renders)
        scores = _train_scores(method.model_module, camera, frame, method.fields, method.images,
                               train_data, preset, options)  # fmt: skip
        metrics.update(scores)
    write_atomically(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


# --- the held-out views -------------------------------------------------------------------


def test_poses(camera, train_data, test_data, truth) -> np.ndarray:
    """The held-out views' poses in the learned frame: their reference poses (the truth
    when known, else the initial transforms) carried by the inverse of the similarity that
    aligns the learned training poses to the reference ones."""
    learned = learned_state(camera)
    if truth is not None:
        reference_train = truth.poses(train_data.file_paths)
        reference_test = truth.poses(test_data.file_paths)
    else:
        reference_train = train_data.c2w.double().numpy()
        reference_test = test_data.c2w.double().numpy()
    similarity = align_poses(learned["c2w"], reference_train)
    return map_poses(similarity.inverse(), reference_test)


def held_out_views(camera_module, camera, frame, test_c2w, test_data, train_data) -> Views:
    """The held-out views with the rays of the learned camera (intrinsics, distortion and
    offsets) at the poses ``test_c2w``, in the NeRF's frame."""
    height, width, device = train_data.height, train_data.width, camera.K0.device
    test_camera = _test_camera(camera_module, camera, test_c2w)
    rays_o, rays_d = frame(*_image_rays(test_camera, len(test_data), height, width, device))
    return Views(
        rays_o=rays_o, rays_d=rays_d, rgb=test_data.images.to(device),
        alphas=test_data.alphas, c2w=torch.as_tensor(test_c2w, dtype=torch.float32),
        K=camera.intrinsics().detach().cpu(), height=height, width=width,
        near=train_data.near, far=train_data.far,
        names=[Path(p).stem for p in test_data.file_paths],
    )  # fmt: skip


def checkpoint_test_views(state: dict, data_dir: Path, device) -> Views:
    """The held-out views of ``data_dir`` as a self-calibration checkpoint's run scored
    them (``course nerf render`` of such a checkpoint): its learned camera, rebuilt."""
    camera_module = impl.load("scnerf.camera")
    height, width, n_images, grid_size = (int(v) for v in state["camera_shape"])
    camera = camera_module.SelfCalibratingCamera(
        height, width, state["camera"]["K0"].float().cpu(), torch.eye(4).repeat(n_images, 1, 1),
        (0.0, 0.0), grid_size,
    ).to(device)  # fmt: skip
    camera.load_state_dict(state["camera"])  # the start and the residuals learned from it
    frame = SceneFrame(torch.tensor(state["scene_frame"]["centre"], dtype=torch.float32),
                       float(state["scene_frame"]["scale"]))  # fmt: skip
    train_data = load_blender(data_dir, "train")
    test_data = load_blender(data_dir, "test")
    truth = load_calibration_ground_truth(data_dir)
    test_c2w = test_poses(camera, train_data, test_data, truth)
    return held_out_views(camera_module, camera, frame, test_c2w, test_data, train_data)


@torch.no_grad()
def _train_scores(model_module, camera, frame, fields, images, data, preset, options) -> dict:
    """PSNR and SSIM of (up to 8 evenly spaced) training views under the learned camera."""
    for module in fields:
        if module is not None:
            module.eval()
    count = min(len(data), options.eval_views or 8)
    index = np.linspace(0, len(data) - 1, count).round().astype(int)
    pixels = torch.as_tensor(image_pixels(data.height, data.width), dtype=torch.float32,
                             device=images.device)  # fmt: skip
    psnrs, ssims = [], []
    for k in index.tolist():
        o, d = frame(*camera(k, pixels))
        shape = (data.height, data.width, 3)
        image = render_image(model_module, *fields, o.reshape(shape), d.reshape(shape),
                             data.near, data.far, preset)["rgb"]  # fmt: skip
        truth = images[k].cpu()
        psnrs.append(image_psnr(image, truth))
        ssims.append(ssim(image, truth))
    return {"train_psnr": float(np.mean(psnrs)), "train_ssim": float(np.mean(ssims))}


def write_camera_json(
    path: Path, camera, data_dir: Path, learned: dict, test_c2w, train_data
) -> None:
    """``OUT/camera.json``: the learned camera in the layout of ``transforms_*.json``."""
    K, k = learned["K"], learned["k"]
    train_paths = _frames(data_dir, "train")
    test_paths = _frames(data_dir, "test")
    frames = [
        {"file_path": p, "split": "train", "transform_matrix": m.tolist()}
        for p, m in zip(train_paths, learned["c2w"], strict=True)
    ] + [
        {"file_path": p, "split": "test", "transform_matrix": m.tolist()}
        for p, m in zip(test_paths, test_c2w, strict=True)
    ]
    with torch.no_grad():
        offsets = {
            "grid_size": camera.grid_size,
            "max_origin_offset": float(camera.ray_origin_offset.abs().max()),
            "max_direction_offset": float(camera.ray_direction_offset.abs().max()),
        }
    data = {
        "fl_x": float(K[0, 0]),
        "fl_y": float(K[1, 1]),
        "cx": float(K[0, 2]),
        "cy": float(K[1, 2]),
        "k1": float(k[0]),
        "k2": float(k[1]),
        "w": train_data.width,
        "h": train_data.height,
        "near": float(train_data.near),
        "far": float(train_data.far),
        "camera_model": "pinhole + radial (n_u = n (1 + k1 r^2 + k2 r^4), pixel to ray) "
        "+ ray offsets (in checkpoint.pt); pixel centres at i + 0.5",
        "ray_offsets": offsets,
        "frames": frames,
    }
    write_atomically(path, json.dumps(data, indent=2) + "\n")


__all__ = [
    "DEFAULT_SCHEDULE",
    "MATCH_DEFAULTS",
    "STAGE_CHOICES",
    "SCTrainOptions",
    "train",
    "write_camera_json",
]
