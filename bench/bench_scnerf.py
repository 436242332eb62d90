"""The self-calibrating NeRF against ground truth: the paper's ablation and the calibration.

Usage::

    python bench/bench_scnerf.py                    # everything, 5 minutes a run
    python bench/bench_scnerf.py --minutes 10 --only ablation
    python bench/bench_scnerf.py --only ablation --ablation-minutes 15  # bench/results' budgets
    python bench/bench_scnerf.py --only object,unseen,bound,chain --minutes 8
    python bench/bench_scnerf.py --only self --ablation-minutes 5
    python bench/bench_scnerf.py --only object,unseen,bound

``--only`` runs some parts and keeps the others' tables from the last ``scnerf.json`` in
``--out`` (each part's heading says its budget).

Every run is ``course scnerf train`` with the reference (``course/engine/scnerf_train.py``)
on this machine's CPU, for the same time budget, each in its own process one after the
other, so rows compare at equal cost. Tables (Markdown) are printed and saved to
``--out`` (``bench/results/scnerf.md`` and ``.json``):

1. **ablation** (the paper's Table 5) on ``scnerf_forward`` from the COLMAP-like start:
   NeRF with the camera frozen; + intrinsics and extrinsics; + distortion and ray
   offsets; + the projected ray distance. PSNR / SSIM on training and held-out views,
   the projected ray distance (median over the matches), the pixel-ray error, both
   focal lengths' errors, the principal point error, k1, k2, rotation and camera-centre
   errors. A fifth row, the ceiling, trains with the true camera frozen (a copy of the
   scene whose transforms hold the truth): the most any calibration can give at that
   budget.
2. **object**: the full model on ``scnerf_object``, printed beside its start and beside
   the **bound**: what a bundle adjustment over the whole camera reaches on exact
   correspondences with the measured matching noise (``course.evaluation.calibration_bound``).
3. **unseen**: the same trainer, untouched, on object-centric scenes it was never tuned on
   (another focal length, principal point, k1 and image size), with their bounds.
4. **self**: the forward-facing scene from the paper's self-calibration start
   (``--init self``) beside the COLMAP-like start.
5. **chain**: photos to SfM to NeRF on ``building_nerf``: ``course sfm --from-images``,
   then the camera frozen at SfM's against self-calibrated (``--fix-aspect-ratio``: the
   SfM camera's K is the dataset's calibration, and cameras at one height barely fix fy
   alone), with the camera's errors against the truth at each step.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ABLATION = [
    ("NeRF (camera frozen)", ()),
    ("+ intrinsics, extrinsics", ("camera",)),
    ("+ distortion, ray offsets", ("camera", "distortion")),
    ("+ projected ray distance", ("camera", "distortion", "prd")),
]
CEILING = "true camera (frozen)"
PARTS = ("ablation", "object", "unseen", "self", "bound", "chain")
# Object-centric scenes the trainer was not tuned on: other lenses, other sizes.
UNSEEN = [
    ("160x120, f -12%, k1 0.12", (160, 120), {"fx_128": 98.0, "fy_128": 98.5,
                                              "cx_offset_128": -4.0, "cy_offset_128": 3.0,
                                              "k1": 0.12, "k2": 0.0}),
    ("96x72, f +15%, k1 0.05", (96, 72), {"fx_128": 129.0, "fy_128": 128.0,
                                          "cx_offset_128": 2.0, "cy_offset_128": 2.0,
                                          "k1": 0.05, "k2": 0.02}),
]  # fmt: skip


def _run(data: str, out: str, minutes: float, stages, init: str, seed: int, extra: dict) -> dict:
    from course import impl

    impl.use_solutions()
    from course.engine.scnerf_train import SCTrainOptions, train

    options = SCTrainOptions(
        data=Path(data), out=Path(out), stages=tuple(stages), init=init,
        max_minutes=minutes, seed=seed, progress=False, **extra,
    )  # fmt: skip
    return train(options)


def run_isolated(data, out, minutes, stages=("camera", "distortion", "prd"), init="given",
                 seed=0, **extra) -> dict:  # fmt: skip
    """One training in a fresh process (no state, caches or threads carried over);
    ``extra`` are more ``SCTrainOptions`` fields."""
    started = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        metrics = pool.apply(_run, (str(data), str(out), minutes, stages, init, seed, extra))
    metrics["wall_s"] = time.perf_counter() - started
    metrics["load_average"] = os.getloadavg()  # 1, 5 and 15 minutes, at the row's end
    return metrics


def _course(argv: list[str]) -> int:
    import subprocess

    return subprocess.call([sys.executable, "-m", "course", *argv], cwd=ROOT)


def matching_noise(folder: Path, out: Path) -> float:
    """The SIFT matches' noise sigma per coordinate (px), under the true camera.

    The median projected ray distance of the trainer's own correspondences under the true
    camera, over 1.18 (the median of a 2D Gaussian error's length is 1.18 sigma).
    """
    import torch

    from course.data.blender import load_blender
    from course.data.correspondences import load_or_find
    from course.evaluation.calibration import load_calibration_ground_truth
    from solutions.scnerf.camera import SelfCalibratingCamera
    from solutions.scnerf.prd import projected_ray_distance

    data = load_blender(folder, "train")
    truth = load_calibration_ground_truth(folder)
    found = load_or_find(out / "correspondences.npz", data.images.numpy(), data.c2w.numpy())
    camera = SelfCalibratingCamera(
        data.height, data.width, torch.tensor(truth.K, dtype=torch.float32),
        torch.tensor(truth.poses(data.file_paths), dtype=torch.float32), tuple(truth.distortion),
    ).double()  # fmt: skip
    with torch.no_grad():
        d = projected_ray_distance(
            camera, torch.as_tensor(found.idx_a), torch.as_tensor(found.idx_b),
            torch.as_tensor(found.p_a), torch.as_tensor(found.p_b),
        )  # fmt: skip
    return float(torch.nanmedian(d)) / 1.18


def bound(folder: Path, noise_px: float) -> dict:
    """The bundle adjustment's camera from the start of ``transforms_train.json``."""
    from course.data.blender import load_blender
    from course.evaluation.calibration_bound import bundle_bound
    from data_synthetic.scnerf_scenes import exact_correspondences, true_camera

    truth = true_camera(folder)
    exact = exact_correspondences(folder, n_points=300, seed=0)
    start = load_blender(folder, "train")
    problem = {
        "K": truth["K"], "k": np.asarray(truth["k"]), "c2w": truth["c2w_train"],
        "height": truth["height"], "width": truth["width"], "X": exact["X"],
        "uv": np.nan_to_num(exact["uv"]), "visible": exact["visible"],
    }  # fmt: skip
    initial = {
        "K": start.K.double().numpy(),
        "k": np.asarray(start.distortion, dtype=float),
        "c2w": start.c2w.double().numpy(),
    }
    return bundle_bound(problem, initial, noise_px)


# --- tables -----------------------------------------------------------------------------


def _f(value, fmt):
    return "" if value is None else format(value, fmt)


CAMERA_COLUMNS = [
    ("pixel rays (px)", "pixel_ray_error_px", ".2f", 1),
    ("fx (%)", "focal_error_x", "+.2f", 100),
    ("fy (%)", "focal_error_y", "+.2f", 100),
    ("principal pt (px)", "principal_point_error_px", ".2f", 1),
    ("k1", "k1", ".4f", 1),
    ("k2", "k2", ".4f", 1),
    ("rotation (deg)", "rotation_deg_median", ".3f", 1),
    ("centre (% spread)", "centre_error_median", ".2f", 100),
]


def camera_cells(camera: dict | None) -> list[str]:
    if not camera:
        return [""] * len(CAMERA_COLUMNS)
    return [_f(camera.get(key) * scale if camera.get(key) is not None else None, fmt)
            for _, key, fmt, scale in CAMERA_COLUMNS]  # fmt: skip


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def training_row(name: str, m: dict) -> list[str]:
    return [
        name,
        _f(m.get("train_psnr"), ".2f"),
        _f(m.get("train_ssim"), ".3f"),
        _f(m.get("test_psnr"), ".2f"),
        _f(m.get("test_ssim"), ".3f"),
        _f(m.get("prd_px_median"), ".3f"),
        *camera_cells(m.get("camera")),
        str(m.get("iterations", "")),
    ]


TRAINING_HEADER = ["row", "train PSNR", "train SSIM", "test PSNR", "test SSIM", "PRD (px)",
                   *[c[0] for c in CAMERA_COLUMNS], "steps"]  # fmt: skip


def calibration_rows(name: str, m: dict, bound_result: dict | None) -> list[list[str]]:
    start = dict(m["curve"][0]) if m.get("curve") else {}
    rows = [
        [f"{name}: start", *camera_cells(start)],
        [f"{name}: learned", *camera_cells(m.get("camera"))],
    ]
    if bound_result is not None:
        rows.append([f"{name}: BA bound", *camera_cells(bound_result)])
    return rows  # fmt: skip


def true_camera_copy(folder: Path, dest: Path) -> Path:
    """A copy of a self-calibration folder whose ``transforms_*.json`` hold the true camera.

    Trained with the camera frozen, it is the ablation's ceiling: what the same NeRF reaches
    in the same budget when nothing about the camera is wrong.
    """
    import shutil

    shutil.copytree(folder, dest)
    truth = json.loads((dest / "ground_truth.json").read_text())
    for split in ("train", "test"):
        path = dest / f"transforms_{split}.json"
        start = json.loads(path.read_text())
        frames = [{k: v for k, v in f.items() if k != "split"}
                  for f in truth["frames"] if f["split"] == split]  # fmt: skip
        if [f["file_path"] for f in frames] != [f["file_path"] for f in start["frames"]]:
            raise ValueError(f"{folder}: ground_truth.json and {path.name} list other frames")
        fields = {k: v for k, v in truth.items() if k in start and k != "frames"}
        path.write_text(json.dumps({**start, **fields, "frames": frames}, indent=2) + "\n")
    return dest


def render(results: dict) -> str:
    """The Markdown report of every part in ``results`` (also those of earlier runs)."""
    report = ["# Self-calibrating NeRF on a 2-core CPU\n",
              "Each part was trained for the minutes its heading gives, every row in its own "
              "process, one after the other, on the same machine.\n"]  # fmt: skip
    if "ablation" in results:
        part = results["ablation"]
        rows = [training_row(name, m) for name, m in part["rows"].items()]
        note = (f"The row {CEILING!r} is not one of the paper's: the same NeRF trained with the "
                "camera frozen on a copy of the scene whose transforms hold the true camera, "
                "the most any camera can give in this budget.")  # fmt: skip
        report += [f"## The paper's Table 5 on scnerf_forward (COLMAP-like start), "
                   f"{part['minutes']:g} minutes a row\n",
                   note + "\n" if CEILING in part["rows"] else "",
                   table(TRAINING_HEADER, rows), ""]  # fmt: skip
        loads = [f"{m['load_average'][0]:.1f}" for m in part["rows"].values()
                 if m.get("load_average")]  # fmt: skip
        if len(loads) == len(rows):
            report += ["Load average (1 minute) at the end of each row, in order: "
                       f"{', '.join(loads)} (2 is both cores busy).\n"]  # fmt: skip
    if "calibration" in results:
        part = results["calibration"]
        rows = []
        for name, row in part["rows"].items():
            rows += calibration_rows(name, row["training"], row["bound"])
        report += [f"## Calibration against the truth and the bundle-adjustment bound, "
                   f"{part['minutes']:g} minutes a run\n",
                   table(["", *[c[0] for c in CAMERA_COLUMNS]], rows), ""]  # fmt: skip
    if "forward_bound" in results:
        b = results["forward_bound"]
        report += [f"Forward-facing bound (noise {b['noise_px']:.2f} px):\n",
                   table(["scnerf_forward", *[c[0] for c in CAMERA_COLUMNS]],
                         [["BA bound", *camera_cells(b)]]), ""]  # fmt: skip
    if "chain" in results:
        part = results["chain"]
        heading = (f"## Photos to SfM to NeRF: building_nerf (SfM {part['sfm_s']:.0f} s, then "
                   f"{part['minutes']:g} minutes a row, --fix-aspect-ratio)\n")  # fmt: skip
        if part.get("sfm_exit", 0) != 0:
            text = f"course sfm failed (exit {part['sfm_exit']})"
        else:
            text = table(
                TRAINING_HEADER, [training_row(name, m) for name, m in part["rows"].items()]
            )
            text += "\n\n" + table(["camera", *[c[0] for c in CAMERA_COLUMNS]], [
                ["SfM (the start)", *camera_cells(part["start_camera"])],
                ["self-calibrated", *camera_cells(part["rows"][ABLATION[-1][0]].get("camera"))],
            ])  # fmt: skip
        report += [heading, text, ""]
    if "start" in results:
        part = results["start"]
        rows = [training_row(f"--init {init}", m) for init, m in part["rows"].items()]
        report += [
            f"## From the paper's self-calibration start (scnerf_forward), "
            f"{part['minutes']:g} minutes a row\n",
            table(TRAINING_HEADER, rows),
            "",
        ]
    return "\n".join(report) + "\n"


def _portable(value):
    """``value`` with the folders of the runs as the dataset's name (``data_synthetic/...``
    for a bundled one): the results do not depend on where they were computed."""
    if isinstance(value, dict):
        return {k: _folder_name(v) if k in ("data", "out") else _portable(v)
                for k, v in value.items()}  # fmt: skip
    if isinstance(value, list):
        return [_portable(v) for v in value]
    return value


def _folder_name(path) -> str:
    parts = Path(str(path)).parts
    if "data_synthetic" in parts:
        return "/".join(parts[parts.index("data_synthetic") :])
    return Path(str(path)).name


def _without_curves(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k != "curve"}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=5.0, help="training budget per run")
    parser.add_argument("--ablation-minutes", type=float, default=None,
                        help="budget of the ablation's and the starts' runs "
                             "(default: --minutes)")  # fmt: skip
    parser.add_argument(
        "--only",
        default=",".join(PARTS),
        help=f"comma-separated parts to run, of {','.join(PARTS)}; the "
        "others' tables are kept from the last run's scnerf.json",
    )
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    parts = set(args.only.split(","))
    if not parts <= set(PARTS):
        parser.error(f"--only: unknown parts {sorted(parts - set(PARTS))}; known: {PARTS}")
    from data_synthetic import SCNERF_FORWARD_DIR, SCNERF_OBJECT_DIR
    from data_synthetic.scnerf_scenes import write_scnerf_object

    args.out.mkdir(parents=True, exist_ok=True)
    saved = args.out / "scnerf.json"
    results: dict = json.loads(saved.read_text()) if saved.is_file() else {}
    if results.get("seed", args.seed) != args.seed:
        results = {}  # another seed's tables are not kept beside these
    results["seed"] = args.seed
    ablation_minutes = args.ablation_minutes or args.minutes
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        if "ablation" in parts:
            rows = {}
            runs = [(name, SCNERF_FORWARD_DIR, stages) for name, stages in ABLATION]
            runs.append((CEILING, true_camera_copy(SCNERF_FORWARD_DIR, scratch / "true"), ()))
            for name, folder, stages in runs:
                print(f"ablation: {name} ...", flush=True)
                rows[name] = _without_curves(run_isolated(
                    folder, scratch / f"ablation{len(rows)}", ablation_minutes, stages,
                    seed=args.seed))  # fmt: skip
                print("  " + " | ".join(training_row(name, rows[name])[:5]), flush=True)
            results["ablation"] = {"minutes": ablation_minutes, "rows": rows}
        if "object" in parts or "unseen" in parts:
            scenes = [("scnerf_object", SCNERF_OBJECT_DIR)] if "object" in parts else []
            if "unseen" in parts:
                for name, size, camera in UNSEEN:
                    folder = write_scnerf_object(scratch / name.split(",")[0], size=size,
                                                 camera=camera)  # fmt: skip
                    scenes.append((f"unseen {name}", folder))
            kept = results.get("calibration", {})  # the other scenes' rows, same budget
            rows = dict(kept.get("rows", {})) if kept.get("minutes") == args.minutes else {}
            for index, (name, folder) in enumerate(scenes):
                print(f"calibration: {name} ...", flush=True)
                out = scratch / f"calibration{index}"
                m = run_isolated(folder, out, args.minutes, seed=args.seed)
                b = None
                if "bound" in parts:
                    noise = matching_noise(folder, out)
                    b = {**bound(folder, noise), "noise_px": noise}
                rows[name] = {"training": m, "bound": b}
                print(f"  test PSNR {m.get('test_psnr', float('nan')):.2f} dB", flush=True)
            results["calibration"] = {"minutes": args.minutes, "rows": rows}
        if "bound" in parts:
            out = scratch / "forward_matches"  # the trainer's correspondences, found afresh
            noise = matching_noise(SCNERF_FORWARD_DIR, out)
            results["forward_bound"] = {**bound(SCNERF_FORWARD_DIR, noise), "noise_px": noise}
        if "chain" in parts:
            from data_synthetic import BUILDING_NERF_DIR

            sfm_out = scratch / "chain_sfm"
            print("chain: course sfm --from-images ...", flush=True)
            started = time.perf_counter()
            code = _course(["sfm", str(BUILDING_NERF_DIR), "--out", str(sfm_out),
                            "--from-images", "--solutions"])  # fmt: skip
            part = {"minutes": args.minutes, "sfm_s": time.perf_counter() - started,
                    "sfm_exit": code, "rows": {}}  # fmt: skip
            if code == 0:
                for name, stages in (ABLATION[0], ABLATION[-1]):
                    print(f"chain: {name} ...", flush=True)
                    m = run_isolated(sfm_out, scratch / f"chain{len(part['rows'])}",
                                     args.minutes, stages, seed=args.seed,
                                     fix_aspect_ratio=True)  # fmt: skip
                    if not part["rows"]:
                        part["start_camera"] = dict(m["curve"][0]) if m.get("curve") else {}
                    part["rows"][name] = _without_curves(m)
            results["chain"] = part
        if "self" in parts:
            rows = {}
            last = results.get("ablation", {})
            for init in ("given", "self"):
                if init == "given" and last.get("minutes") == ablation_minutes:
                    rows[init] = last["rows"][ABLATION[-1][0]]  # the ablation's last row
                    continue
                print(f"start: {init} ...", flush=True)
                rows[init] = _without_curves(run_isolated(
                    SCNERF_FORWARD_DIR, scratch / f"start_{init}", ablation_minutes,
                    init=init, seed=args.seed))  # fmt: skip
            results["start"] = {"minutes": ablation_minutes, "rows": rows}
    text = render(results)
    print(text, flush=True)
    (args.out / "scnerf.md").write_text(text)
    saved.write_text(json.dumps(_portable(results), indent=2, default=str) + "\n")
    print(f"wrote {args.out / 'scnerf.md'} and {saved}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
