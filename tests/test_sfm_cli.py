"""``course sfm`` and the files it writes: COLMAP text model, .ply, report.json.

The command runs on the bundled building (from its matching files and from its images),
on a hand-made folder laid out like the course's real data, and on bad input. The COLMAP
writer and reader and the .ply writer and reader are also checked on their own.
"""

from __future__ import annotations

import json
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from course.provided.colmap_io import read_colmap_text, read_ply, write_colmap_text, write_ply
from course.provided.geometry import project, rotation_from_quaternion
from course.provided.reconstruction import Reconstruction, StageRecord
from data_synthetic import BUNDLED_DIR
from data_synthetic.building import COURSE_K
from data_synthetic.scenes import multi_view_scene

from .test_cli import course


def model_errors(model, K) -> tuple[np.ndarray, dict]:
    """Reprojection errors (O,) of a COLMAP model read back, and the errors per point."""
    index = {pid: k for k, pid in enumerate(model.point_ids)}
    errors, per_point = [], {}
    for image in model.images.values():
        has = image.point3D_ids >= 0
        X = model.X[[index[p] for p in image.point3D_ids[has]]]
        e = np.linalg.norm(project(K, image.C, image.R, X) - image.xys[has], axis=1)
        errors.append(e)
        for p, value in zip(image.point3D_ids[has], e, strict=True):
            per_point.setdefault(int(p), []).append(value)
    return np.concatenate(errors), per_point


@pytest.fixture(scope="module")
def building_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sfm") / "out"
    done = course("sfm", str(BUNDLED_DIR), "--out", str(out), "--solutions")
    return done, out


def test_sfm_on_the_building_writes_the_model_the_cloud_and_the_report(building_run):
    done, out = building_run
    assert done.returncode == 0, done.stderr[-3000:]
    assert "registered 5 of 5 images" in done.stdout
    for name in ("sparse/cameras.txt", "sparse/images.txt", "sparse/points3D.txt"):
        assert (out / name).stat().st_size > 100, name
    report = json.loads((out / "report.json").read_text())
    assert report["registered_images"] and sorted(report["registered_images"]) == [1, 2, 3, 4, 5]
    assert report["implementation"] == "solutions" and report["from_images"] is False
    stages = [s["stage"] for s in report["stages"]]
    for stage in ("linear triangulation", "nonlinear triangulation", "linear PnP"):
        assert stage in stages
    assert stages[-1] == "final" and "after BA" in stages
    for record in report["stages"]:
        assert set(record) == {"stage", "images", "mean_px", "rms_px", "n_points", "n_observations"}
    final = report["final"]
    assert final["n_points"] > 2500 and final["n_images"] == 5
    # The building's noise is 0.5 px per coordinate: the fit's residuals, corrected for
    # its degrees of freedom, estimate it (within 10%).
    assert abs(final["noise_estimate_px"] - 0.5) < 0.05, final
    accuracy = report["accuracy"]
    assert accuracy["rotation_deg"]["max"] < 0.2
    assert accuracy["centre_fraction"]["max"] < 0.01
    assert accuracy["points"]["fraction"] >= 0.95
    # Every quantity of the accuracy has its unit, the first entry of the block.
    units = accuracy["units"]
    assert next(iter(accuracy)) == "units"
    quantities = [k for k in accuracy if k not in ("units", "alignment", "points")]
    quantities += [f"points.{k}" for k in accuracy["points"]]
    assert sorted(units) == sorted(quantities)
    assert units["centre_fraction"].startswith("fraction of scene_size")
    assert units["rotation_deg"] == "degrees" and units["noise_px"].startswith("pixels")
    # Strict JSON: no NaN.
    assert "NaN" not in (out / "report.json").read_text()


def test_the_colmap_model_agrees_with_the_report_and_the_ply(building_run):
    done, out = building_run
    assert done.returncode == 0, done.stderr[-3000:]
    model = read_colmap_text(out / "sparse")
    report = json.loads((out / "report.json").read_text())
    assert sorted(model.images) == sorted(report["registered_images"])
    assert {i: im.name for i, im in model.images.items()} == {
        int(k): v for k, v in report["image_names"].items()
    }
    assert all(im.name == f"{i}.png" for i, im in model.images.items())
    K = model.K()
    np.testing.assert_allclose(K, np.loadtxt(BUNDLED_DIR / "calibration.txt"), rtol=1e-12)
    assert model.cameras[1]["model"] == "PINHOLE"
    assert (model.cameras[1]["width"], model.cameras[1]["height"]) == (800, 600)
    # The first image of the initial pair is the world frame.
    first = model.images[report["registered_images"][0]]
    np.testing.assert_allclose(first.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(first.tvec, 0, atol=1e-12)
    errors, per_point = model_errors(model, K)
    final = report["final"]
    assert len(errors) == final["n_observations"] and len(model.X) == final["n_points"]
    np.testing.assert_allclose(np.mean(errors), final["mean_px"], rtol=1e-9)
    np.testing.assert_allclose(np.sqrt(np.mean(errors**2)), final["rms_px"], rtol=1e-9)
    # ERROR of each point is its mean reprojection error; tracks point at its POINTS2D.
    for pid, error, track in zip(model.point_ids[:200], model.errors, model.tracks, strict=False):
        np.testing.assert_allclose(error, np.mean(per_point[int(pid)]), rtol=1e-9)
        for image_id, idx in track:
            assert model.images[image_id].point3D_ids[idx] == pid
    X, colors = read_ply(out / "points.ply")
    np.testing.assert_allclose(X, model.X, rtol=1e-6, atol=1e-6)  # float32 in the .ply
    np.testing.assert_array_equal(colors, model.colors)


def test_the_colmap_model_is_the_reconstruction(building_run):
    from course.provided.sfm_dataset import load_sfm_dataset
    from solutions.sfm.pipeline import reconstruct

    done, out = building_run
    assert done.returncode == 0, done.stderr[-3000:]
    rec = reconstruct(load_sfm_dataset(BUNDLED_DIR), rng=0, progress=False)
    model = read_colmap_text(out / "sparse")
    assert sorted(model.images) == sorted(rec.image_ids.tolist())
    for k, image_id in enumerate(rec.image_ids):
        image = model.images[int(image_id)]
        # Equal up to the rounding of another process's BLAS.
        np.testing.assert_allclose(image.R, rec.R[k], atol=1e-8)
        np.testing.assert_allclose(image.C, rec.C[k], atol=1e-8)
        mine = rec.obs_image == image_id
        np.testing.assert_allclose(image.xys, rec.obs_uv[mine], atol=1e-9)
        np.testing.assert_array_equal(image.point3D_ids, rec.obs_point[mine] + 1)
    np.testing.assert_allclose(model.X, rec.X, atol=1e-7 * np.abs(rec.X).max())
    np.testing.assert_array_equal(model.colors, rec.colors)


def test_pycolmap_reads_the_text_model(building_run):
    import pycolmap  # in the test extra: COLMAP itself must read what we write

    done, out = building_run
    assert done.returncode == 0, done.stderr[-3000:]
    ours = read_colmap_text(out / "sparse", opencv_pixels=False)
    theirs = pycolmap.Reconstruction(str(out / "sparse"))
    assert theirs.num_reg_images() == len(ours.images) == 5
    assert theirs.num_points3D() == len(ours.X)
    camera = theirs.cameras[1]
    np.testing.assert_allclose(camera.params, ours.cameras[1]["params"], rtol=1e-12)
    errors = []
    for image_id, image in ours.images.items():
        their = theirs.images[image_id]
        pose = their.cam_from_world() if callable(their.cam_from_world) else their.cam_from_world
        np.testing.assert_allclose(pose.rotation.matrix(), image.R, atol=1e-9)
        np.testing.assert_allclose(pose.translation, image.tvec, atol=1e-9)
        assert their.name == image.name
        # pycolmap's own projection of each point against the stored POINTS2D.
        for point2d in list(their.points2D)[:100]:
            xyz = theirs.points3D[point2d.point3D_id].xyz
            errors.append(np.linalg.norm(their.project_point(xyz) - point2d.xy))
    report = json.loads((out / "report.json").read_text())
    assert np.max(errors) < 5.0 and abs(np.mean(errors) - report["final"]["mean_px"]) < 0.1


def test_sfm_from_images_matches_sift_and_does_not_touch_the_data(tmp_path):
    data = tmp_path / "photos"
    data.mkdir()
    for name in ["calibration.txt", "ground_truth.json"] + [f"{i}.png" for i in range(1, 6)]:
        shutil.copy(BUNDLED_DIR / name, data / name)
    before = sorted(p.name for p in data.iterdir())
    out = tmp_path / "out"
    done = course("sfm", str(data), "--out", str(out), "--from-images", "--solutions")
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in data.iterdir()) == before
    assert (out / "matching" / "matching4.txt").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["from_images"] is True and sorted(report["registered_images"]) == [1, 2, 3, 4, 5]
    assert report["features"]["tracks"] > 1000
    # From images the points are the SIFT tracks': only the cameras have a ground truth.
    assert "points" not in report["accuracy"]
    assert report["accuracy"]["rotation_deg"]["max"] < 0.5
    model = read_colmap_text(out / "sparse")
    assert sorted(im.name for im in model.images.values()) == [f"{i}.png" for i in range(1, 6)]


def write_course_folder(folder, n_views=4):
    """A folder as the course hands it out: calibration.txt, matchingI.txt with the
    course's header, rows ending in spaces and CRLF line ends, and JPEG images."""
    scene = multi_view_scene(n_views, 250, K=COURSE_K, noise_px=0.3, seed=11)
    folder.mkdir(parents=True)
    (folder / "calibration.txt").write_text(
        "\n".join(" ".join(f"{v:.12g}" for v in row) for row in COURSE_K) + "\n"
    )
    lines = {i: [] for i in range(1, n_views)}
    for first, color, observations in scene.dataset_rows():
        own = observations[0]
        text = f"{len(observations)} {color[0]} {color[1]} {color[2]} {own[1]:.6f} {own[2]:.6f}"
        text += "".join(f" {j} {u:.6f} {v:.6f}" for j, u, v in observations[1:])
        lines[first].append(text + " ")
    for i, rows in lines.items():
        text = f"nFeatures: {len(rows)}\r\n" + "".join(row + "\r\n" for row in rows)
        (folder / f"matching{i}.txt").write_bytes(text.encode())
    rng = np.random.default_rng(0)
    for i in range(1, n_views + 1):
        image = rng.integers(0, 256, (600, 800, 3), dtype=np.uint8)
        iio.imwrite(folder / f"{i}.jpg", image, quality=80)
    return scene


def test_sfm_on_a_folder_laid_out_like_the_course_data(tmp_path):
    data = tmp_path / "P3Data"
    write_course_folder(data)
    out = tmp_path / "out"
    done = course("sfm", str(data), "--out", str(out), "--solutions")
    assert done.returncode == 0, done.stderr[-3000:]
    model = read_colmap_text(out / "sparse")
    assert sorted(im.name for im in model.images.values()) == ["1.jpg", "2.jpg", "3.jpg", "4.jpg"]
    assert (model.cameras[1]["width"], model.cameras[1]["height"]) == (800, 600)
    report = json.loads((out / "report.json").read_text())
    assert report["accuracy"] is None  # no ground_truth.json
    assert report["final"]["mean_px"] < 1.0


# ----------------------------------------------------------------------------- bad input


def one_line_error(done, start: str) -> str:
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), done.stderr
    return lines[0]


def test_a_missing_folder_is_a_one_line_error(tmp_path):
    done = course("sfm", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"), "--solutions")
    assert one_line_error(done, "course sfm: ").endswith("dataset folder does not exist")
    assert not (tmp_path / "o").exists()


def test_a_malformed_dataset_names_file_and_line(tmp_path):
    data = tmp_path / "bad"
    shutil.copytree(BUNDLED_DIR, data, ignore=shutil.ignore_patterns("*.png"))
    lines = (data / "matching2.txt").read_text().splitlines()
    lines[4] = lines[4].replace(" ", " x ", 1)
    (data / "matching2.txt").write_text("\n".join(lines) + "\n")
    done = course("sfm", str(data), "--out", str(tmp_path / "o" / "run"), "--solutions")
    line = one_line_error(done, "course sfm: ")
    assert "matching2.txt, line 5" in line
    assert not (tmp_path / "o").exists()  # OUT and the parent it made are gone


def test_from_images_without_images_is_a_one_line_error(tmp_path):
    data = tmp_path / "noimages"
    data.mkdir()
    shutil.copy(BUNDLED_DIR / "calibration.txt", data)
    done = course("sfm", str(data), "--out", str(tmp_path / "o"), "--from-images", "--solutions")
    assert "needs at least 2 images" in one_line_error(done, "course sfm: ")
    assert not (tmp_path / "o").exists()


def test_the_stub_is_a_one_line_error(tmp_path):
    done = course("sfm", str(BUNDLED_DIR), "--out", str(tmp_path / "o"))
    assert one_line_error(done, "course sfm: ") == (
        "course sfm: reconstruct in course/sfm/pipeline.py is not implemented yet "
        "(or run with --solutions for the reference)"
    )
    assert not (tmp_path / "o").exists()


def test_a_failure_keeps_an_output_folder_that_was_there_and_its_files(tmp_path):
    out = tmp_path / "o"
    (out / "sparse").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "sparse" / "old.txt").write_text("mine too")
    data = tmp_path / "photos"
    data.mkdir()
    for name in ("calibration.txt", "1.png", "2.png"):
        shutil.copy(BUNDLED_DIR / name, data)
    # The stub fails after the matching was written into OUT/matching/.
    done = course("sfm", str(data), "--out", str(out), "--from-images")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert (
        done.stderr.strip()
        .splitlines()[-1]
        .startswith("course sfm: reconstruct in course/sfm/pipeline.py is not implemented yet")
    )
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "notes.txt",
        "sparse",
        "sparse/old.txt",
    ]
    assert (out / "notes.txt").read_text() == "mine"


def test_sfm_needs_out(tmp_path):
    done = course("sfm", str(BUNDLED_DIR))
    assert done.returncode == 2 and "--out" in done.stderr


# ----------------------------------------------------------------------------- the files


def small_reconstruction(seed=0) -> Reconstruction:
    rng = np.random.default_rng(seed)
    scene = multi_view_scene(3, 40, noise_px=0.5, seed=seed)
    obs = rng.permutation(len(scene.uv))[: len(scene.uv) // 2]
    return Reconstruction(
        K=scene.K,
        image_ids=np.array([2, 1, 3]),
        C=scene.Cs[[1, 0, 2]],
        R=scene.Rs[[1, 0, 2]],
        X=scene.X,
        colors=scene.colors,
        point_row=np.arange(len(scene.X)),
        obs_point=scene.point_idx[obs],
        obs_image=scene.camera_idx[obs] + 1,
        obs_uv=scene.uv[obs],
        stages=[StageRecord.from_errors("final", (2, 1, 3), [0.5, 1.5], 40)],
        image_size=(800, 600),
    )


def test_colmap_text_round_trip(tmp_path):
    rec = small_reconstruction()
    write_colmap_text(tmp_path / "model", rec)
    model = read_colmap_text(tmp_path / "model")
    np.testing.assert_allclose(model.K(), rec.K, rtol=1e-15)
    assert sorted(model.images) == [1, 2, 3]
    for k, image_id in enumerate(rec.image_ids):
        image = model.images[int(image_id)]
        np.testing.assert_allclose(image.R, rec.R[k], atol=1e-12)
        np.testing.assert_allclose(image.C, rec.C[k], atol=1e-9)
        np.testing.assert_allclose(rotation_from_quaternion(image.qvec), rec.R[k], atol=1e-12)
        assert image.qvec[0] >= 0 and abs(np.linalg.norm(image.qvec) - 1) < 1e-12
        np.testing.assert_allclose(image.tvec, -rec.R[k] @ rec.C[k], atol=1e-9)
        mine = rec.obs_image == image_id
        np.testing.assert_allclose(image.xys, rec.obs_uv[mine], atol=1e-12)
        np.testing.assert_array_equal(image.point3D_ids, rec.obs_point[mine] + 1)
    # Points in order, ids 1-based, colours and tracks as written.
    np.testing.assert_array_equal(model.point_ids, np.arange(1, rec.n_points + 1))
    np.testing.assert_allclose(model.X, rec.X, rtol=1e-15)
    np.testing.assert_array_equal(model.colors, rec.colors)
    np.testing.assert_allclose(model.errors, rec.point_errors(), rtol=1e-12)
    lengths = [len(t) for t in model.tracks]
    np.testing.assert_array_equal(lengths, rec.track_lengths())


def test_colmap_pixels_are_shifted_by_half_a_pixel(tmp_path):
    rec = small_reconstruction()
    write_colmap_text(tmp_path / "model", rec)
    raw = read_colmap_text(tmp_path / "model", opencv_pixels=False)
    fx, fy, cx, cy = raw.cameras[1]["params"]
    assert (fx, fy) == (rec.K[0, 0], rec.K[1, 1])
    np.testing.assert_allclose([cx, cy], rec.K[:2, 2] + 0.5, rtol=1e-15)
    image = raw.images[1]
    np.testing.assert_allclose(image.xys, rec.obs_uv[rec.obs_image == 1] + 0.5, atol=1e-12)


def test_colmap_writer_refuses_a_skewed_camera(tmp_path):
    rec = small_reconstruction()
    rec.K = rec.K.copy()
    rec.K[0, 1] = 2.0
    with pytest.raises(ValueError, match="skew"):
        write_colmap_text(tmp_path / "model", rec)


def test_colmap_reader_names_the_file_and_line(tmp_path):
    rec = small_reconstruction()
    write_colmap_text(tmp_path / "model", rec)
    path = tmp_path / "model" / "points3D.txt"
    lines = path.read_text().splitlines()
    lines[4] = lines[4].replace(" ", " oops ", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"points3D.txt, line 5"):
        read_colmap_text(tmp_path / "model")


def test_ply_round_trip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(0)
    X = rng.normal(0, 10, (50, 3))
    colors = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    path = write_ply(tmp_path / "cloud.ply", X, colors)
    header = path.read_bytes()[:300].decode("ascii", "replace")
    assert header.startswith("ply\nformat binary_little_endian 1.0\n")
    assert "element vertex 50\n" in header and "property uchar red\n" in header
    assert len(path.read_bytes()) == header.index("end_header\n") + 11 + 50 * 15
    X_back, colors_back = read_ply(path)
    np.testing.assert_allclose(X_back, X.astype(np.float32))
    np.testing.assert_array_equal(colors_back, colors)
    ascii_text = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        "end_header\n1 2 3 10 20 30\n4 5 6 40 50 60\n"
    )
    (tmp_path / "a.ply").write_text(ascii_text)
    X_a, colors_a = read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(X_a, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(colors_a, [[10, 20, 30], [40, 50, 60]])
