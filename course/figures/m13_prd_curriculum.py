"""Figures of module 13: the projected ray distance, the curriculum, and the ablation.

From the two runs of :mod:`course.figures.scnerf_model` on ``data_synthetic/scnerf_forward``
(``frozen``: the NeRF alone on the given camera; ``full``: every stage of the curriculum):

- the camera's errors against the training steps (the full run's ``metrics.json`` curve:
  pixel-ray error, focal error, median projected ray distance), with the curriculum's
  stage boundaries, beside the frozen run's;
- the histogram of the projected ray distance of the trainer's SIFT correspondences under
  the start camera, the learned one and the true one;
- the ablation table (the two runs: PSNR, SSIM, PRD and the camera's errors), with the
  tables of ``python bench/bench_scnerf.py`` when ``bench/results/scnerf.md`` exists;
- error maps of a held-out view for each run, as in the SCNeRF paper's Figure 8.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from .. import impl
from . import Section, Table
from .scnerf_model import (
    CORRESPONDENCES,
    RUNS,
    quality_note,
    start_camera,
    trained_scnerf,
    true_camera,
)

TITLE = "Module 13: the projected ray distance and the curriculum"
# The context.results entries this module makes for later ones.
PROVIDES: tuple[str, ...] = ()

BENCH_RESULTS = impl.ROOT / "bench" / "results" / "scnerf.md"
BENCH_COMMAND = "python bench/bench_scnerf.py"
RUN_LABELS = {"frozen": "NeRF, camera frozen", "full": "all stages (SCNeRF)"}


# ----------------------------------------------------------------------------- the curve


def _values(curve: list[dict], key: str, scale: float = 1.0) -> np.ndarray:
    return np.array([math.nan if p.get(key) is None else scale * p[key] for p in curve])


def stage_steps(metrics: dict, steps: int) -> dict[str, float]:
    """The step at which each stage of the run's curriculum started: the trainer counts
    the curriculum in thousandths of its budget of ``steps`` steps."""
    return {stage: start / 1000 * steps for stage, start in metrics["curriculum"].items()}


def curve_figure(runs: dict):
    """Pixel-ray error, focal error and median PRD against the steps (name -> (metrics,
    budget in steps)); the stages of the last run are marked, and the steps shown are
    its own (a run with the camera frozen is faster a step, and its errors flat)."""
    figure, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    rows = [
        ("pixel-ray error (px)", [("pixel_ray_error_px", 1.0, "")]),
        ("focal error (%)", [("focal_error_x", 100.0, " fx"), ("focal_error_y", 100.0, " fy")]),
        ("median PRD (px)", [("prd_px_median", 1.0, "")]),
    ]
    styles = {"frozen": dict(color="grey", ls="--"), "full": dict(color="tab:blue")}
    for ax, (label, series) in zip(axes, rows, strict=True):
        for name, (metrics, _) in runs.items():
            curve = metrics["curve"]
            steps = _values(curve, "step")
            for (key, scale, suffix), marker in zip(series, "o^", strict=False):
                ax.plot(steps, _values(curve, key, scale), marker=marker, markersize=3,
                        label=f"{RUN_LABELS.get(name, name)}{suffix}",
                        **styles.get(name, {}))  # fmt: skip
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[1].axhline(0.0, color="k", lw=0.8)
    axes[0].set_yscale("log")
    axes[2].set_yscale("log")
    name, (metrics, steps) = list(runs.items())[-1]
    last = max(float(metrics["curve"][-1]["step"]), 1.0)
    axes[-1].set_xlim(-0.02 * last, 1.02 * last)
    for stage, begin in stage_steps(metrics, steps).items():
        for ax in axes:
            ax.axvline(begin, color="tab:red", lw=0.8, ls=":")
        axes[0].text(begin, 0.97, f" {stage}", transform=axes[0].get_xaxis_transform(),
                     rotation=90, ha="left", va="top", color="tab:red", fontsize=9)  # fmt: skip
    axes[0].legend(loc="lower left", fontsize=8)
    axes[1].legend(loc="upper right", fontsize=8)
    seconds = metrics.get("seconds")
    took = f": {int(last)} steps in {seconds:.0f} s of training" if seconds is not None else ""
    axes[-1].set_xlabel(f"training step ({name} run{took})")
    figure.suptitle("The camera's errors during training, and the curriculum's stages", y=1.0)
    figure.tight_layout()
    return figure


# ----------------------------------------------------------------------------- the PRD


def correspondence_distances(cameras: dict, matches) -> dict[str, np.ndarray]:
    """The projected ray distance (px) of every correspondence under each camera
    (name -> camera); NaN where it is not defined."""
    import torch

    prd = impl.load("scnerf.prd")
    out = {}
    with torch.no_grad():
        for name, camera in cameras.items():
            d = prd.projected_ray_distance(
                camera, torch.as_tensor(matches.idx_a), torch.as_tensor(matches.idx_b),
                torch.as_tensor(matches.p_a, dtype=torch.float32),
                torch.as_tensor(matches.p_b, dtype=torch.float32),
            )  # fmt: skip
            out[name] = d.double().numpy()
    return out


def histogram_figure(distances: dict[str, np.ndarray]):
    """Histograms (log-spaced bins) of the projected ray distance under each camera."""
    finite = {name: d[np.isfinite(d)] for name, d in distances.items()}
    everything = np.concatenate([d for d in finite.values() if len(d)] or [np.ones(1)])
    low = max(float(np.percentile(everything, 0.5)), 1e-3)
    high = max(float(everything.max()), 10 * low)
    bins = np.geomspace(low, high, 50)
    figure, ax = plt.subplots(figsize=(8, 4.5))
    for (name, d), color in zip(finite.items(), ("tab:orange", "tab:blue", "k"), strict=False):
        median = float(np.median(d)) if len(d) else math.nan
        ax.hist(np.clip(d, low, high), bins=bins, histtype="step", lw=1.8, color=color,
                label=f"{name}: median {median:.2f} px ({len(d)} defined)")  # fmt: skip
        ax.axvline(median, color=color, lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.35 * ax.get_ylim()[1])  # room for the legend
    ax.set_xlabel("projected ray distance (px)")
    ax.set_ylabel("correspondences")
    n = len(next(iter(distances.values())))
    ax.set_title(f"The projected ray distance of the trainer's {n} SIFT correspondences")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=9)
    return figure


# ----------------------------------------------------------------------------- error maps


def error_maps_figure(runs: dict, view: str):
    """A held-out view: the truth, then each run's render and |render - truth| (name ->
    TrainedSCNeRF); the trainer's ``test/<view>.png`` holds render | truth | depth."""
    import imageio.v3 as iio

    strips = {}
    for name, run in runs.items():
        strip = iio.imread(run.folder / "test" / f"{view}.png")[..., :3].astype(np.float64) / 255
        width = strip.shape[1] // 3
        strips[name] = (strip[:, :width], strip[:, width : 2 * width])
    truth = next(iter(strips.values()))[1]
    errors = {name: np.abs(render - target).mean(-1) for name, (render, target) in strips.items()}
    top = max(float(np.percentile(e, 99.5)) for e in errors.values()) or 1.0
    figure, axes = plt.subplots(1, 1 + 2 * len(runs), figsize=(3.3 * (1 + 2 * len(runs)), 3.3))
    axes[0].imshow(truth)
    axes[0].set_title(f"ground truth ({view})")
    for k, (name, run) in enumerate(runs.items()):
        index = run.test_views.index(view)
        psnr = run.metrics["test_psnr_per_view"][index]
        axes[1 + 2 * k].imshow(strips[name][0])
        axes[1 + 2 * k].set_title(f"{RUN_LABELS.get(name, name)}\n{psnr:.2f} dB")
        shown = axes[2 + 2 * k].imshow(errors[name], cmap="inferno", vmin=0, vmax=top)
        axes[2 + 2 * k].set_title(f"|error|, mean {errors[name].mean():.3f}")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    figure.colorbar(shown, ax=list(axes), fraction=0.012, pad=0.01,
                    label="|render - truth| (mean of RGB)")  # fmt: skip
    return figure


# ----------------------------------------------------------------------------- tables


def _camera_cells(camera: dict | None) -> list:
    if not camera:
        return ["-"] * 6
    return [
        camera["pixel_ray_error_px"],
        100 * camera["focal_error_x"],
        100 * camera["focal_error_y"],
        camera["principal_point_error_px"],
        camera["k1"],
        camera["rotation_deg_median"],
    ]


def ablation_table(runs: dict) -> Table:
    def cell(metrics, key):
        value = metrics.get(key)
        return "-" if value is None else value

    rows = []
    for name, run in runs.items():
        m = run.metrics
        rows.append(
            [RUN_LABELS.get(name, name), cell(m, "train_psnr"), cell(m, "train_ssim"),
             cell(m, "test_psnr"), cell(m, "test_ssim"), cell(m, "prd_px_median"),
             *_camera_cells(m.get("camera")), m["iterations"], cell(m, "seconds")]
        )  # fmt: skip
    first = next(iter(runs.values()))
    budgets = " and ".join(f"{run.key['steps']} steps ({name})" for name, run in runs.items())
    return Table(
        ["run", "train PSNR (dB)", "train SSIM", "test PSNR (dB)", "test SSIM", "PRD (px)",
         "pixel rays (px)", "fx (%)", "fy (%)", "principal point (px)", "k1", "rotation (deg)",
         "steps", "seconds"],
        rows,
        f"The ablation of this report: {budgets}, {first.key['preset']} preset, "
        f"{len(first.test_views)} test views and as many training views scored; PRD is the "
        "median over the correspondences, seconds the measured training time",
    )  # fmt: skip


def bench_tables(path=BENCH_RESULTS) -> tuple[str, list[Table]]:
    """The title and the tables of the benchmark's markdown, cells as written there.

    Each table's caption is the text between it and the table before (its heading and
    any line of text).
    """
    title, tables, caption, header, rows = "", [], [], None, []
    for line in [*path.read_text().splitlines(), ""]:
        text = line.strip()
        if text.startswith("|"):
            cells = [c.strip() for c in text.strip("|").split("|")]
            if header is None:
                header, rows = cells, []
            elif not all(set(c) <= set("-: ") for c in cells):
                rows.append(cells)
            continue
        if header is not None:
            tables.append(Table(header, rows, " ".join(caption)))
            header, caption = None, []
        if text.startswith("# "):
            title = text[2:].strip()
        elif text.startswith("#"):
            caption = [text.lstrip("#").strip()]
        elif text:
            caption.append(text)
    return title, tables


# ----------------------------------------------------------------------------- the module


def render(context) -> Section:
    from course.data.blender import load_blender
    from course.data.correspondences import load_or_find

    runs = {name: trained_scnerf(context, name) for name in RUNS}
    full = runs["full"]
    curve = context.save(
        curve_figure({name: (run.metrics, run.key["steps"]) for name, run in runs.items()}),
        "13_camera_errors.png",
    )

    train = load_blender(full.data_dir, "train")
    matches = load_or_find(full.folder / CORRESPONDENCES, train.images.numpy(),
                           train.c2w.double().numpy())  # fmt: skip
    cameras = {"start": start_camera(full.data_dir), "learned": full.camera(),
               "true": true_camera(full.data_dir)}  # fmt: skip
    distances = correspondence_distances(cameras, matches)
    histogram = context.save(histogram_figure(distances), "13_prd_histogram.png")

    view = full.test_views[0]
    maps = context.save(error_maps_figure(runs, view), "13_error_maps.png")

    tables = [ablation_table(runs)]
    paragraphs = []
    trained = [name for name, run in runs.items() if run.trained]
    seconds = sum(runs[name].metrics.get("wall_seconds", 0.0) for name in trained)
    if len(trained) == len(runs):
        paragraphs.append(
            f"Both runs were trained by this run ({seconds:.0f} s in all, with the "
            "correspondences and the evaluation)."
        )
    elif trained:
        kept = [name for name in runs if name not in trained]
        paragraphs.append(
            f"The run `{trained[0]}` was trained by this run ({seconds:.0f} s, with the "
            f"evaluation); `{kept[0]}` was loaded from its cache."
        )
    else:
        paragraphs.append(
            "Both runs were loaded from the cache (`scnerf/*/cache.json` matched: same "
            "implementation, code, preset, budget and data), not trained again."
        )
    paragraphs += [note for note in map(quality_note, runs.values()) if note]
    starts = full.metrics["curriculum"]
    at = stage_steps(full.metrics, full.key["steps"])
    paragraphs.append(
        f"The curriculum of the full run, in thousandths of its {full.key['steps']} steps: "
        + ", ".join(
            f"`{stage}` from {start} (step {at[stage]:.0f})" for stage, start in starts.items()
        )
        + ". Before `camera` starts only the NeRF trains; the projected ray distance (PRD) "
        "joins the loss last."
    )
    finite = {name: d[np.isfinite(d)] for name, d in distances.items()}
    paragraphs.append(
        "The median PRD of the trainer's SIFT correspondences: "
        + ", ".join(f"{name} camera {np.median(d):.2f} px" for name, d in finite.items() if len(d))
        + ". Under the true camera what remains is the matching noise (and the few wrong "
        "matches that RANSAC kept)."
    )
    if BENCH_RESULTS.is_file():
        title, bench = bench_tables(BENCH_RESULTS)
        paragraphs.append(
            f"**From `{BENCH_COMMAND}`** (`bench/results/scnerf.md`"
            + (f": {title}" if title else "")
            + "): its tables follow this report's own, as the benchmark wrote them."
        )
        tables += bench
    else:
        paragraphs.append(
            f"The longer ablation (the paper's Table 5, four rows) and the calibration against "
            f"the bundle-adjustment bound come from `{BENCH_COMMAND}`, which writes "
            "`bench/results/scnerf.md`."
        )
    return Section(
        TITLE,
        paragraphs,
        tables,
        [
            (
                curve,
                "The camera's errors against the training steps: the full run (blue) "
                "and the frozen camera (grey); dotted red lines mark where each stage of "
                "the curriculum starts",
            ),
            (
                histogram,
                "The projected ray distance of the trainer's correspondences under "
                "the start, the learned and the true camera",
            ),
            (
                maps,
                f"Held-out view {view}: each run's render and its error map (as the SCNeRF "
                "paper's Figure 8)",
            ),
        ],  # fmt: skip
    )
