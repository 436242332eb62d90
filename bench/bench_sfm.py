"""Benchmark: the course's incremental SfM beside pycolmap's incremental mapper.

    python bench/bench_sfm.py [--seed 0] [--no-colmap]

Data: the bundled building (5 images, 800 x 600, the course's K), with its default noise
of 0.5 px per coordinate and 10% outlier matches in the matching files. Three rows:

- ``ours, matching files``: ``solutions.sfm.pipeline.reconstruct`` on the course files,
  with the thresholds ``course sfm`` gives it (from the matches' noise, measured by
  ``course.engine.match_noise``);
- ``ours, from images``: SIFT tracks of the rendered images
  (``course.data.features.match_images``, what ``course sfm --from-images`` does),
  then the same pipeline;
- ``pycolmap, from images``: ``pycolmap.extract_features``, ``match_exhaustive`` and
  ``incremental_mapping`` on the same images, with the known PINHOLE camera held fixed
  (COLMAP's principal point is the course's + 0.5 px: its pixel centres are at 0.5).

Columns:

- ``images``: registered of 5; ``points``: 3D points; ``track``: mean track length;
  ``3+``: the same over the points seen by 3 images or more, and ``2-view``: the points
  seen by 2 only (COLMAP's triangulator skips such tracks, ``ignore_two_view_tracks``, so
  its mean is over longer tracks; the course keeps them, as they still constrain the
  poses);
- ``RMS/coord``: final RMS reprojection error per pixel coordinate (the Euclidean RMS
  per observation divided by sqrt 2), in px;
- ``sigma_hat``: the noise it implies, corrected for the degrees of freedom of the fit,
  ``sqrt(SSR / (2 O - (3 P + 6 V - 7)))``, and its ratio to the true 0.5 px (matching
  files only: the noise of SIFT keypoints is unknown);
- ``rot med/max``: rotation errors in degrees and ``centre med/max``: centre errors in %
  of the scene size (the diagonal of the true points' bounding box, 27.4 m), after the
  similarity alignment of ``course.evaluation.alignment.align_cameras`` (rotation from the
  cameras' orientations, scale and translation from their centres), the same for all rows;
- ``points ok``: the reconstructable rows of the matching files (two correct
  observations) whose point is within 1% of the scene size of the truth after a robust
  Umeyama alignment of the points (matching files only);
- ``time``: wall time in seconds (for "from images", feature matching included).

Then the **real pair**: the Middlebury Motorcycle pair inside scikit-image
(``data_real.motorcycle``), ``course sfm --from-images`` (the command itself) beside
pycolmap on the same two images with the calibration's PINHOLE camera held (COLMAP's
steps taken one by one, as its incremental mapper discards a pair alone: ``colmap_pair``):
registered images, points, the rotation error (the truth is the identity), the angle of
the baseline from +x and its signed part along the optical axis, and the median relative
depth error against the disparity map, at the best scale and at the true baseline's.
Below them, what each model's points say of the truth's claim: the pitch, roll and forward
motion that their vertical disparities fit (``vertical_disparity_fit``).

Targets: RMS within 10% of the noise level (sigma_hat), rotations
within 0.2 deg and centres within 1% of the scene size, >= 95% of the true points; from
images, rotations within 0.5 deg; on the real pair at most COLMAP's: a rotation error of
0.009 deg (0.01 in ``tests/test_real_pair.py``) and a median depth error of 0.22%, with the
baseline direction reported beside them.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from course.data.features import match_images  # noqa: E402
from course.data.sfm_dataset import load_sfm_dataset  # noqa: E402
from course.data.sfm_truth import load_sfm_ground_truth  # noqa: E402
from course.engine.sfm_command import SfMOptions, pipeline_thresholds  # noqa: E402
from course.evaluation.alignment import (  # noqa: E402
    pose_errors_from_centres,
    reconstruction_accuracy,
    scene_size,
)
from data_synthetic import BUNDLED_DIR  # noqa: E402
from solutions.sfm.pipeline import reconstruct  # noqa: E402

NOISE_PX = 0.5


def ours(dataset, truth, seed, with_points: bool) -> dict:
    """The pipeline as ``course sfm`` runs it: thresholds from the matches' noise."""
    start = time.perf_counter()
    chosen = pipeline_thresholds(dataset, SfMOptions(), seed)
    rec = reconstruct(dataset, rng=seed, progress=False, **chosen["pipeline"])
    seconds = time.perf_counter() - start
    summary = rec.summary()
    accuracy = reconstruction_accuracy(rec, truth, dataset if with_points else None)
    return {
        "images": rec.n_images,
        "points": rec.n_points,
        "track": summary["mean_track_length"],
        "track_3": _track_3(rec.track_lengths()),
        "rms_coord": summary["rms_per_coordinate_px"],
        "sigma_hat": summary["noise_estimate_px"],
        "rotation": accuracy["rotation_deg"],
        "centre": accuracy["centre_fraction"],
        "points_ok": accuracy["points"]["fraction"] if with_points else None,
        "seconds": seconds,
        "stages": rec.stages,
    }


def _track_3(lengths) -> tuple[float, int]:
    """The mean track length of the points seen by 3 images or more, and how many points
    are seen by 2 only (COLMAP's triangulator leaves those out: ``ignore_two_view_tracks``)."""
    lengths = np.asarray(lengths)
    long = lengths[lengths >= 3]
    return (float(long.mean()) if len(long) else float("nan"), int(np.sum(lengths == 2)))


def colmap_database(image_files, K, work: Path):
    """pycolmap's SIFT and exhaustive matching (with its geometric verification) of
    ``image_files`` with the PINHOLE camera ``K`` (course pixels); returns ``(database,
    images)``, the database file and the folder of the images."""
    import pycolmap

    pycolmap.logging.minloglevel = 2  # warnings and errors only: no per-step log
    images = work / "images"
    images.mkdir()
    for path in image_files:
        shutil.copy(path, images / Path(path).name)
    database = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    # COLMAP's pixel centres are at 0.5, the course's at 0: shift the principal point.
    reader.camera_params = ",".join(
        str(v) for v in (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)
    )
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    pycolmap.extract_features(
        database,
        images,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    return database, images


def colmap_mapping(image_files, K, seed, work: Path):
    """pycolmap's SIFT, exhaustive matching and incremental mapping of ``image_files``
    with the PINHOLE camera ``K`` (course pixels) held; returns its largest model."""
    import pycolmap

    database, images = colmap_database(image_files, K, work)
    options = pycolmap.IncrementalPipelineOptions()
    options.ba_refine_focal_length = False
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    options.random_seed = seed
    options.num_threads = 2
    models = pycolmap.incremental_mapping(database, images, work / "sparse", options)
    if not models:
        raise RuntimeError("pycolmap's incremental mapper reconstructed nothing")
    return max(models.values(), key=lambda m: m.num_reg_images())


def colmap_pair(image_files, K, work: Path):
    """COLMAP's reconstruction of two images, from its own steps; returns the model.

    Its incremental mapper cannot start from a pair alone: the triangulation of its
    initial pair skips two-view tracks (``IncrementalTriangulator``'s
    ``ignore_two_view_tracks``, on, and not an option there), and with two images every
    track is one, so the pair is discarded as a "bad initial pair". The same steps are
    taken here from COLMAP's pieces: its matches and two-view geometry
    (``colmap_database``), the relative pose from that geometry
    (``estimate_two_view_geometry_pose``), ``triangulate_points`` with two-view tracks
    kept, and a global bundle adjustment with the first camera held (intrinsics fixed)."""
    import pycolmap

    database, images = colmap_database(image_files, K, work)
    db = pycolmap.Database.open(str(database))
    try:
        first, second = sorted(db.read_all_images(), key=lambda image: image.name)
        geometry = db.read_two_view_geometry(first.image_id, second.image_id)
        camera = db.read_camera(first.camera_id)
        keypoints = [db.read_keypoints(i.image_id)[:, :2] for i in (first, second)]
    finally:
        db.close()
    if not len(geometry.inlier_matches) or not pycolmap.estimate_two_view_geometry_pose(
        camera, keypoints[0], camera, keypoints[1], geometry
    ):
        raise RuntimeError("COLMAP's two-view geometry found no relative pose")
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(camera)
    for image, pose in ((first, pycolmap.Rigid3d()), (second, geometry.cam2_from_cam1)):
        model.add_image_with_trivial_frame(
            pycolmap.Image(name=image.name, camera_id=camera.camera_id, image_id=image.image_id)
        )
        frame = model.frame(model.image(image.image_id).frame_id)
        frame.rig_from_world = pose
        model.register_frame(frame.frame_id)
    options = pycolmap.IncrementalPipelineOptions()
    options.triangulation.ignore_two_view_tracks = False
    (work / "sparse").mkdir()
    model = pycolmap.triangulate_points(
        model, database, images, work / "sparse", options=options, refine_intrinsics=False
    )
    from bench_ba import colmap_bundle_adjustment_setup

    ba, config = colmap_bundle_adjustment_setup(model, fixed_image=first.image_id)
    pycolmap.create_default_bundle_adjuster(ba, config, model).solve()
    return model


def colmap(truth, seed) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench-sfm-colmap-"))
    start = time.perf_counter()
    try:
        files = [BUNDLED_DIR / f"{i}.png" for i in truth["image_id"]]
        model = colmap_mapping(files, truth["K"], seed, work)
    except RuntimeError:
        shutil.rmtree(work, ignore_errors=True)
        raise
    seconds = time.perf_counter() - start

    ids, Cs, Rs, errors = [], [], [], []
    for image in model.images.values():
        if not image.has_pose:
            continue
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        R = pose.rotation.matrix()
        ids.append(int(Path(image.name).stem))
        Rs.append(R)
        Cs.append(-R.T @ pose.translation)
        for point2d in image.points2D:
            if point2d.has_point3D():
                xyz = model.points3D[point2d.point3D_id].xyz
                errors.append(np.linalg.norm(image.project_point(xyz) - point2d.xy))
    order = np.argsort(ids)
    ids, Cs, Rs = np.array(ids)[order], np.array(Cs)[order], np.array(Rs)[order]
    errors = np.array(errors)
    n_obs, n_points, n_images = len(errors), model.num_points3D(), len(ids)
    dof = 2 * n_obs - (3 * n_points + 6 * n_images - 7)
    index = ids - 1
    e = pose_errors_from_centres(
        Cs, Rs, truth["C"][index], truth["R"][index], size=scene_size(truth["X"])
    )
    shutil.rmtree(work, ignore_errors=True)
    return {
        "images": n_images,
        "points": n_points,
        "track": n_obs / max(n_points, 1),
        "track_3": _track_3([p.track.length() for p in model.points3D.values()]),
        "rms_coord": float(np.sqrt(np.mean(errors**2) / 2)),
        "sigma_hat": float(np.sqrt(np.sum(errors**2) / dof)),
        "rotation": {"median": float(np.median(e["rotation_deg"])),
                     "max": float(np.max(e["rotation_deg"]))},
        "centre": {"median": float(np.median(e["centre_fraction"])),
                   "max": float(np.max(e["centre_fraction"]))},
        "points_ok": None,
        "seconds": seconds,
    }  # fmt: skip


def real_pair(seed, with_colmap: bool) -> dict:
    """The Motorcycle pair (data_real): ``course sfm --from-images`` and pycolmap."""
    from course import impl
    from course.engine.sfm_command import reconstruct_dataset
    from data_real.motorcycle import K as MOTORCYCLE_K
    from data_real.motorcycle import model_accuracy, write_motorcycle

    impl.use_solutions()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="bench-sfm-motorcycle-") as work:
        work = Path(work)
        data = write_motorcycle(work / "data")
        start = time.perf_counter()
        report = reconstruct_dataset(data, work / "ours", from_images=True, seed=seed)
        rows["ours, course sfm"] = {**model_accuracy(work / "ours" / "sparse"),
                                    "seconds": time.perf_counter() - start,
                                    "sigma": report["thresholds"]["noise"]["sigma_px"]}  # fmt: skip
        if with_colmap:
            start = time.perf_counter()
            (work / "colmap").mkdir()
            try:
                model = colmap_pair([data / "1.png", data / "2.png"], MOTORCYCLE_K,
                                    work / "colmap")  # fmt: skip
            except RuntimeError as error:
                rows["pycolmap"] = {"registered": [], "points": 0, "failed": str(error)}
            else:
                seconds = time.perf_counter() - start
                (work / "colmap_text").mkdir()
                model.write_text(str(work / "colmap_text"))
                rows["pycolmap"] = {**model_accuracy(work / "colmap_text"), "seconds": seconds}
    return rows


def print_real_pair(rows: dict) -> None:
    print("\nThe Motorcycle pair (Middlebury 2014 in scikit-image, 710 x 500, rectified):")
    header = (f"{'method':<24} {'images':>6} {'points':>6} {'rot deg':>8} {'baseline deg':>12} "
              f"{'forward':>8} {'depth err':>9} {'at true B':>9} {'time s':>7}")  # fmt: skip
    print(header)
    print("-" * len(header))
    for name, r in rows.items():
        if "rotation_deg" not in r:
            why = r.get("failed") or f"registered {r['registered']}"
            print(f"{name:<24} {why}: no pair to measure")
            continue
        depth, at_baseline = r["depth_error_median"], r["depth_error_median_true_baseline"]
        print(f"{name:<24} {len(r['registered']):>4}/2 {r['points']:>6} {r['rotation_deg']:>8.4f} "
              f"{r['baseline_deg']:>12.4f} {r['baseline_forward_deg']:>8.4f} {100 * depth:>8.3f}% "
              f"{100 * at_baseline:>8.3f}% {r['seconds']:>7.2f}")  # fmt: skip
    ours = rows["ours, course sfm"]
    print(f"matches' noise measured by course sfm: {ours['sigma']:.3f} px per coordinate; "
          "forward: the baseline's signed angle along the optical axis (truth 0); depth err: "
          "median relative error at the best scale (at true B: at the true baseline's)"
          )  # fmt: skip
    print("What each model's own points say of the truth's claim (v_right = v_left), fitted to "
          "their vertical disparities (data_real.motorcycle.vertical_disparity_fit):")  # fmt: skip
    for name, r in rows.items():
        fit = r.get("vertical_disparities", {})
        if "forward_deg" in fit:
            print(f"  {name:<22} {fit['n']:>5} points: pitch {fit['pitch_px']:+.3f} "
                  f"+- {fit['pitch_px_se']:.3f} px, roll {fit['roll_deg']:+.4f} +- "
                  f"{fit['roll_deg_se']:.4f} deg, forward {fit['forward_deg']:+.3f} +- "
                  f"{fit['forward_deg_se']:.3f} deg")  # fmt: skip
    if "rotation_deg" in ours:
        targets = [
            # COLMAP's numbers on this pair: 0.009 deg (0.01 here, as in the test), 0.22%.
            ("rotation within 0.01 deg", ours["rotation_deg"] <= 0.01),
            ("median depth error within 0.22%", ours["depth_error_median"] <= 0.0022),
        ]
        colmap = rows.get("pycolmap", {})
        if "rotation_deg" in colmap:
            targets += [
                ("rotation at most pycolmap's", ours["rotation_deg"] <= colmap["rotation_deg"]),
                (
                    "depth error at most pycolmap's",
                    ours["depth_error_median"] <= colmap["depth_error_median"],
                ),
            ]
        for name, ok in targets:
            print(f"{'PASS' if ok else 'FAIL'}  real pair: {name}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    parser.add_argument("--no-colmap", action="store_true", help="leave pycolmap's row out")
    args = parser.parse_args()

    truth = load_sfm_ground_truth(BUNDLED_DIR)
    rows = {}
    rows["ours, matching files"] = ours(load_sfm_dataset(BUNDLED_DIR), truth, args.seed, True)

    with tempfile.TemporaryDirectory(prefix="bench-sfm-sift-") as folder:
        start = time.perf_counter()
        match_images(BUNDLED_DIR, folder, progress=False)
        matching_seconds = time.perf_counter() - start
        row = ours(load_sfm_dataset(folder), truth, args.seed, False)
        row["seconds"] += matching_seconds
        rows["ours, from images"] = row

    if not args.no_colmap:
        try:
            import pycolmap  # noqa: F401
        except ImportError:
            print("pycolmap is not installed (pip install -e '.[bench]'): its row is left out")
        else:
            rows["pycolmap, from images"] = colmap(truth, args.seed)

    colmap_available = False
    if not args.no_colmap:
        try:
            import pycolmap  # noqa: F401

            colmap_available = True
        except ImportError:
            pass
    pair_rows = real_pair(args.seed, colmap_available)

    header = (
        f"{'method':<24} {'images':>6} {'points':>6} {'track':>5} {'3+':>5} {'2-view':>6} "
        f"{'RMS/coord':>9} "
        f"{'sigma_hat':>9} {'/noise':>6} {'rot med':>8} {'rot max':>8} {'centre med':>10} "
        f"{'centre max':>10} {'points ok':>9} {'time s':>7}"
    )
    print(header)
    print("-" * len(header))
    for name, r in rows.items():
        from_files = name.endswith("matching files")
        ratio = f"{r['sigma_hat'] / NOISE_PX:6.3f}" if from_files else f"{'-':>6}"
        points_ok = f"{100 * r['points_ok']:8.2f}%" if r["points_ok"] is not None else f"{'-':>9}"
        print(
            f"{name:<24} {r['images']:>4}/5 {r['points']:>6} {r['track']:>5.2f} "
            f"{r['track_3'][0]:>5.2f} {r['track_3'][1]:>6} {r['rms_coord']:>9.4f} "
            f"{r['sigma_hat']:>9.4f} {ratio} "
            f"{r['rotation']['median']:>8.4f} {r['rotation']['max']:>8.4f} "
            f"{100 * r['centre']['median']:>9.4f}% {100 * r['centre']['max']:>9.4f}% "
            f"{points_ok} {r['seconds']:>7.2f}"
        )
    print(
        f"\nnoise of the matching files: {NOISE_PX} px per coordinate, 10% outliers; rotation "
        "errors in degrees, centre errors in % of the scene size, after the same similarity "
        "alignment for every row"
    )

    files, images = rows["ours, matching files"], rows["ours, from images"]
    targets = [
        ("RMS within 10% of the noise (sigma_hat / 0.5 px)",
         abs(files["sigma_hat"] / NOISE_PX - 1) <= 0.10, f"{files['sigma_hat'] / NOISE_PX:.3f}"),
        ("rotations within 0.2 deg (matching files)", files["rotation"]["max"] <= 0.2,
         f"{files['rotation']['max']:.4f} deg"),
        ("centres within 1% of the scene size (matching files)", files["centre"]["max"] <= 0.01,
         f"{100 * files['centre']['max']:.4f}%"),
        (">= 95% of the true points reconstructed", files["points_ok"] >= 0.95,
         f"{100 * files['points_ok']:.2f}%"),
        ("from images: rotations within 0.5 deg", images["rotation"]["max"] <= 0.5,
         f"{images['rotation']['max']:.4f} deg"),
    ]  # fmt: skip
    print()
    for name, ok, value in targets:
        print(f"{'PASS' if ok else 'FAIL'}  {name}: {value}")

    print_real_pair(pair_rows)

    print("\nstages, ours on the matching files:")
    print(f"{'stage':<25} {'images':<12} {'mean px':>8} {'RMS px':>8} {'points':>7} {'obs':>7}")
    for s in files["stages"]:
        images_text = "-".join(map(str, s.images))
        print(
            f"{s.stage:<25} {images_text:<12} {s.mean_px:8.3f} {s.rms_px:8.3f} "
            f"{s.n_points:7d} {s.n_observations:7d}"
        )


if __name__ == "__main__":
    main()
