"""Figures of module 12: the camera the self-calibrating NeRF learned, against the truth.

The ``full`` run of :mod:`course.figures.scnerf_model` (every stage of the curriculum, on
``data_synthetic/scnerf_forward``) starts from the camera of ``transforms_train.json``
(focal 9 % long, principal point centred, no distortion) and learns one. Against the true
camera of ``ground_truth.json``:

- where the rays of a grid of pixels land in the true camera's image, start and learned
  (as the SCNeRF paper's figure of initial and calibrated rays), as magnified arrows;
- the pixel-ray error of every pixel (``course.evaluation.calibration.pixel_ray_error``);
- the radial displacement against the distance from the principal point, true and learned;
- the focal-depth valley (``course.evaluation.calibration_bound.focal_valley``): the best
  bundle-adjustment cost with the focal length held off the truth, on exact
  correspondences, for the forward-facing scene and the object-centric one;

and the table of the camera's errors, start and learned.
"""

from __future__ import annotations

import time

import matplotlib.pyplot as plt
import numpy as np

from data_synthetic import SCNERF_FORWARD_DIR, SCNERF_OBJECT_DIR

from . import Section, Table
from .scnerf_model import FOLDER, quality_note, start_camera, trained_scnerf

TITLE = "Module 12: the self-calibrating camera"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

ARROW_STRIDE = 8  # pixels between the arrows of the ray figure
# The focal-depth valley: (focal offsets from -20 % to +20 %, exact correspondences,
# cameras) by the SCNeRF preset of scnerf_model (the tiny one is the tests'). On the
# forward scene every adjustment runs to its 200 evaluations (the valley is that flat),
# seconds each on a laptop, so the problem is small and its result cached beside the runs.
VALLEY = {"tiny": (3, 15, 4)}
DEFAULT_VALLEY = (5, 30, 6)
VALLEY_RANGE = 0.2
VALLEY_CACHE = "valley.json"  # in OUT/scnerf/
VALLEY_SCENES = {"scnerf_forward (forward-facing)": SCNERF_FORWARD_DIR,
                 "scnerf_object (object-centric)": SCNERF_OBJECT_DIR}  # fmt: skip


# ----------------------------------------------------------------------------- rays


def ray_displacements(camera, truth, stride: int = ARROW_STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """``(pixels (M, 2), displacement (M, 2))``: a grid of pixels, and how far from each
    the camera's ray through it lands in the true camera's image (px)."""
    from course.evaluation.calibration import image_pixels

    pixels = image_pixels(camera.height, camera.width, stride)
    pixels = pixels + (stride - 1) / 2  # centred in the image
    return pixels, landings_of(camera, truth, pixels) - pixels


def landings_of(camera, truth, pixels: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) where ``camera``'s rays of ``pixels`` land in the true camera's image.

    The bundle is first turned by the one rotation that best aligns it with the true rays
    of the same pixels, as :func:`~course.evaluation.calibration.pixel_ray_error` does (a
    common rotation of the camera frame trades off with the poses: no camera error).
    """
    from course.engine.scnerf_train import camera_frame_rays
    from course.evaluation.alignment import project_to_rotation
    from course.evaluation.calibration import true_directions
    from course.evaluation.calibration_bound import project

    a = _unit(camera_frame_rays(camera, pixels))
    b = _unit(true_directions(truth.K, truth.distortion, pixels))
    Q = project_to_rotation(b.T @ a)  # b ~ Q a
    return project(truth.K, truth.distortion, np.eye(4), a @ Q.T)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def pixel_errors(camera, truth) -> tuple[float, np.ndarray]:
    """``(median, (H, W) image)``: the pixel-ray error (px) of every pixel of ``camera``."""
    from course.engine.scnerf_train import camera_frame_rays
    from course.evaluation.calibration import image_pixels, pixel_ray_error, true_directions

    pixels = image_pixels(camera.height, camera.width)
    median, errors = pixel_ray_error(
        camera_frame_rays(camera, pixels),
        true_directions(truth.K, truth.distortion, pixels),
        float(truth.K[0, 0]),
    )
    return median, errors.reshape(camera.height, camera.width)


def _nice(value: float) -> float:
    """The largest of 1, 2, 5 times a power of ten at most ``value`` (at least 1)."""
    if not value > 1:
        return 1.0
    power = 10.0 ** np.floor(np.log10(value))
    return float(max(m * power for m in (1, 2, 5) if m * power <= value))


def rays_figure(cameras: dict, truth, image: np.ndarray, stride: int = ARROW_STRIDE):
    """For each camera of ``cameras`` (name -> camera), arrows from a grid of pixels to
    where its rays land in the true camera's image, magnified (the factor is in the title)."""
    height, width = image.shape[:2]
    figure, axes = plt.subplots(1, len(cameras), figsize=(6.4 * len(cameras), 5.2), squeeze=False)
    for ax, (name, camera) in zip(axes[0], cameras.items(), strict=True):
        pixels, shift = ray_displacements(camera, truth, stride)
        length = np.linalg.norm(shift, axis=1)
        magnify = _nice(0.9 * stride / max(float(length.max()), 1e-9))
        ax.imshow(image, extent=(0, width, height, 0), alpha=0.35)
        arrows = ax.quiver(
            pixels[:, 0], pixels[:, 1], magnify * shift[:, 0], magnify * shift[:, 1], length,
            angles="xy", scale_units="xy", scale=1.0, cmap="viridis", width=0.004,
        )  # fmt: skip
        ax.set_xlim(0, width)
        ax.set_ylim(height, 0)
        ax.set_title(f"{name}: median {np.median(length):.2f} px, arrows x{magnify:g}")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        figure.colorbar(arrows, ax=ax, fraction=0.035, label="displacement (px)")
    figure.tight_layout()
    return figure


def errors_figure(errors: dict):
    """The pixel-ray error image of each camera (name -> (median, (H, W)))."""
    figure, axes = plt.subplots(1, len(errors), figsize=(6.4 * len(errors), 4.6), squeeze=False)
    for ax, (name, (median, image)) in zip(axes[0], errors.items(), strict=True):
        height, width = image.shape
        shown = ax.imshow(image, extent=(0, width, height, 0), cmap="magma", vmin=0)
        ax.set_title(f"{name}: median {median:.2f} px")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        figure.colorbar(shown, ax=ax, fraction=0.035, label="pixel-ray error (px)")
    figure.tight_layout()
    return figure


def radial_displacement(K: np.ndarray, k, radius_px: np.ndarray) -> np.ndarray:
    """How far out (px) the ray of a pixel ``radius_px`` from the principal point is
    seen than a pinhole camera's: ``f r (k1 r^2 + k2 r^4)``, ``r = radius_px / f``."""
    f = float(K[0, 0])
    r = np.asarray(radius_px, dtype=np.float64) / f
    return f * r * (k[0] * r**2 + k[1] * r**4)


def distortion_figure(cameras: dict, truth, height: int, width: int):
    """The radial displacement against the radius for the true camera and ``cameras``
    (name -> (K (3, 3), k (2,)))."""
    cx, cy = truth.K[0, 2], truth.K[1, 2]
    corners = np.array([[0, 0], [width, 0], [0, height], [width, height]]) - [cx, cy]
    radius = np.linspace(0, float(np.linalg.norm(corners, axis=1).max()), 200)
    figure, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(radius, radial_displacement(truth.K, truth.distortion, radius), "k-", lw=2.5,
            label=f"truth: k1 {truth.distortion[0]:.4f}, k2 {truth.distortion[1]:.4f}")  # fmt: skip
    for (name, (K, k)), style in zip(cameras.items(), ("--", "-"), strict=False):
        ax.plot(radius, radial_displacement(K, k, radius), style, lw=1.8,
                label=f"{name}: k1 {k[0]:.4f}, k2 {k[1]:.4f}")  # fmt: skip
    for r, text in (
        (min(cx, cy, width - cx, height - cy), "nearest edge"),
        (max(cx, width - cx), "farthest side"),
        (radius[-1], "farthest corner"),
    ):
        ax.axvline(r, color="grey", lw=0.8, ls=":")  # fmt: skip
        ax.text(r, ax.get_ylim()[1], f" {text}", rotation=90, va="top", ha="right",
                fontsize=8, color="grey")  # fmt: skip
    ax.set_xlabel("distance from the principal point (px)")
    ax.set_ylabel("radial displacement of the ray (px)")
    ax.set_title("Radial distortion: how much further out a pixel sees than a pinhole camera")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    return figure


# ----------------------------------------------------------------------------- the valley


def valley_problem(folder, n_points: int, n_cameras: int | None = None, seed: int = 0):
    """``(problem, start)`` of ``calibration_bound`` for a self-calibration folder.

    The problem: the true camera, ``n_cameras`` of the training views (evenly spread over
    the capture; all by default) and the exact correspondences of ``n_points`` surface
    points, those seen by at least two of the chosen views. The start is the truth: the
    valley is the best cost at each focal length whatever the start, and from the truth
    the adjustment (the focal held off it) gets there in the fewest steps.
    """
    from data_synthetic import scnerf_scenes

    truth = scnerf_scenes.true_camera(folder)
    exact = scnerf_scenes.exact_correspondences(folder, n_points=n_points, seed=seed)
    c2w = truth["c2w_train"]
    views = np.linspace(0, len(c2w) - 1, n_cameras or len(c2w)).round().astype(int)
    visible = exact["visible"][:, views]
    points = visible.sum(axis=1) >= 2
    problem = {
        "K": truth["K"], "k": np.asarray(truth["k"]), "c2w": c2w[views],
        "height": truth["height"], "width": truth["width"], "X": exact["X"][points],
        "uv": np.nan_to_num(exact["uv"][points][:, views]), "visible": visible[points],
    }  # fmt: skip
    start = {"K": problem["K"], "k": problem["k"], "c2w": problem["c2w"]}
    return problem, start


def valley_settings() -> tuple[np.ndarray, int, int]:
    """``(deltas, n_points, n_cameras)`` of the valley for the SCNeRF preset in use."""
    from .scnerf_model import budget

    count, n_points, n_cameras = VALLEY.get(budget()[0], DEFAULT_VALLEY)
    return np.linspace(-VALLEY_RANGE, VALLEY_RANGE, count), n_points, n_cameras


def focal_valleys(deltas, n_points: int, n_cameras: int | None = None, scenes=None) -> dict:
    """The RMS cost (px) along the focal-depth valley of each scene (name -> folder)."""
    from course.evaluation.calibration_bound import focal_valley

    valleys = {}
    for name, folder in (scenes or VALLEY_SCENES).items():
        problem, start = valley_problem(folder, n_points, n_cameras)
        valleys[name] = focal_valley(problem, start, deltas)
    return valleys


def valley_key(deltas, n_points: int, n_cameras: int) -> dict:
    """What the valley depends on: the adjustment's code, the scenes and the settings."""
    from .. import impl
    from .nerf_model import _hash_files, module_files

    # The adjustment's module where it is now (found by import), and the scenes' makers.
    files = [*module_files(["course.evaluation.calibration_bound"]),
             impl.ROOT / "data_synthetic" / "building.py",
             impl.ROOT / "data_synthetic" / "scnerf_scenes.py"]  # fmt: skip
    for folder in VALLEY_SCENES.values():
        files += [folder / name for name in ("ground_truth.json", "transforms_train.json",
                                             "scene.json")]  # fmt: skip
    return {
        "code": _hash_files(files),
        "scenes": list(VALLEY_SCENES),
        "deltas": [float(d) for d in deltas],
        "n_points": n_points,
        "n_cameras": n_cameras,
    }


def cached_valleys(path, deltas, n_points: int, n_cameras: int) -> tuple[dict, float, bool]:
    """``(valleys, seconds, cached)``: :func:`focal_valleys`, kept in ``path`` (JSON)."""
    import json
    from pathlib import Path

    path = Path(path)
    key = valley_key(deltas, n_points, n_cameras)
    try:
        stored = json.loads(path.read_text())
        if stored["key"] == key:
            return stored["valleys"], float(stored["seconds"]), True
    except (OSError, ValueError, KeyError, TypeError):
        pass
    began = time.perf_counter()
    valleys = focal_valleys(deltas, n_points, n_cameras)
    seconds = time.perf_counter() - began
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "valleys": valleys, "seconds": seconds}, indent=2))
    return valleys, seconds, False


def valley_figure(valleys: dict, deltas):
    """The cost of the best bundle adjustment against the focal length's offset."""
    figure, ax = plt.subplots(figsize=(8, 4.5))
    for (name, costs), marker in zip(valleys.items(), "os^", strict=False):
        ax.plot(100 * np.asarray(deltas), costs, f"{marker}-", label=name)
    ax.axvline(0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("focal length held at (1 + delta) f_true: delta (%)")
    ax.set_ylabel("RMS reprojection error after adjustment (px)")
    ax.set_title("The focal-depth valley: exact correspondences, everything else free")
    ax.grid(alpha=0.3)
    ax.legend()
    return figure


# ----------------------------------------------------------------------------- the module


def _errors_row(name: str, report: dict) -> list:
    return [
        name,
        report["pixel_ray_error_px"],
        100 * report["focal_error_x"],
        100 * report["focal_error_y"],
        report["principal_point_error_px"],
        report["k1"],
        report["k2"],
        report["rotation_deg_median"],
    ]


def render(context) -> Section:
    from course.data.blender import load_blender
    from course.engine.scnerf_train import calibration_report
    from course.evaluation.calibration import load_calibration_ground_truth

    full = trained_scnerf(context, "full")
    data_dir = full.data_dir
    truth = load_calibration_ground_truth(data_dir)
    train = load_blender(data_dir, "train")
    train_true = truth.poses(train.file_paths)
    start, learned = start_camera(data_dir), full.camera()
    cameras = {"start": start, "learned": learned}
    height, width = train.height, train.width

    rays = context.save(rays_figure(cameras, truth, train.images[0].numpy()), "12_rays.png")
    errors = {name: pixel_errors(camera, truth) for name, camera in cameras.items()}
    error_images = context.save(errors_figure(errors), "12_pixel_ray_error.png")
    lenses = {
        name: (c.intrinsics().double().numpy(), c.distortion().double().numpy())
        for name, c in cameras.items()
    }
    distortion = context.save(distortion_figure(lenses, truth, height, width), "12_distortion.png")
    deltas, n_points, n_cameras = valley_settings()
    valleys, valley_seconds, valley_cached = cached_valleys(
        context.out / FOLDER / VALLEY_CACHE, deltas, n_points, n_cameras
    )
    valley = context.save(valley_figure(valleys, deltas), "12_focal_valley.png")

    reports = {
        name: calibration_report(camera, truth, train_true, height, width, stride=1)
        for name, camera in cameras.items()
    }
    k_true = truth.distortion
    camera_table = Table(
        ["camera", "pixel rays (px)", "focal x (%)", "focal y (%)", "principal point (px)",
         "k1", "k2", "rotation (deg)"],
        [_errors_row("start (transforms_train.json)", reports["start"]),
         _errors_row(f"learned ({full.metrics['iterations']} steps, all stages)",
                     reports["learned"]),
         ["truth (ground_truth.json)", 0.0, 0.0, 0.0, 0.0, float(k_true[0]), float(k_true[1]),
          0.0]],
        "The camera against the truth: median pixel-ray error over every pixel (after the "
        "best common rotation), focal and principal point errors, the distortion "
        "coefficients themselves, and the median rotation error of the training poses "
        "(after the best similarity)",
    )  # fmt: skip
    names = list(valleys)
    valley_table = Table(
        ["focal offset (%)", *[f"{name}: RMS (px)" for name in names]],
        [[100 * float(d), *[valleys[n][i] for n in names]] for i, d in enumerate(deltas)],
        "The focal-depth valley: the bundle adjustment's RMS reprojection error on exact "
        "correspondences with the focal length held off the truth",
    )  # fmt: skip
    source = (
        "trained by this run"
        if full.trained
        else "loaded from the cache (`scnerf/full/cache.json` matched: same implementation, "
        "code, preset, budget and data), not trained again"
    )
    metrics = full.metrics
    return Section(
        TITLE,
        [
            f"The self-calibrating NeRF (`{metrics['preset']}` preset, "
            f"{metrics['iterations']} steps in {metrics['seconds']:.0f} s of training, every "
            f"stage of the curriculum) on `{data_dir.name}` was {source}. It started from the "
            "camera of `transforms_train.json` (focal 9 % long, principal point at the centre, "
            "no distortion, poses 1 to 2 degrees off) and is scored against "
            "`ground_truth.json`. Train it longer with `course scnerf train --data "
            "data_synthetic/scnerf_forward --out runs/scnerf --max-minutes 10`.",
            *filter(None, [quality_note(full)]),
            (
                f"The focal-depth valley was loaded from `{FOLDER}/{VALLEY_CACHE}` (it took "
                f"{valley_seconds:.1f} s; "
                if valley_cached
                else f"The focal-depth valley took {valley_seconds:.1f} s ("
            )
            + f"{len(deltas)} bundle adjustments a scene, on {n_cameras} of the training "
            f"views and {n_points} surface points). Forward-facing cameras that only "
            "translate can trade the focal length for depth at almost no cost; cameras that "
            "turn around an object cannot. On the forward scene the adjustments stop at their "
            "limit of evaluations, so its valley is, if anything, flatter than drawn.",
        ],
        [camera_table, valley_table],
        [
            (
                rays,
                "Where the rays of a grid of pixels land in the true camera's image, for the "
                "start camera and the learned one (arrows magnified by the factor in the "
                "title, coloured by their length in px)",
            ),
            (
                error_images,
                "The pixel-ray error of every pixel: the angle between the camera's "
                "ray and the true one, in px, after the best common rotation",
            ),
            (
                distortion,
                "Radial distortion: the displacement of a pixel's ray against its "
                "distance from the principal point (the ray offsets not included)",
            ),
            (
                valley,
                "The focal-depth valley of the forward-facing and the object-centric "
                "scene: the best cost with the focal length held off the truth",
            ),
        ],  # fmt: skip
    )
