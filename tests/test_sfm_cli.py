"""``course sfm`` and the files it writes: COLMAP text model, .ply, report.json.

The command runs on the bundled building (from its matching files and from its images),
on a hand-made folder laid out like the course's real data, and on bad input. The COLMAP
writer and reader and the .ply writer and reader are also checked on their own.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from course.data.colmap_io import read_colmap_text, read_ply, write_colmap_text, write_ply
from course.provided.geometry import project, rotation_from_quaternion
from course.provided.reconstruction import Reconstruction, StageRecord
from data_synthetic import BUNDLED_DIR
from data_synthetic.building import COURSE_K
from data_synthetic.scenes import multi_view_scene

from .helpers import sfm_error_line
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
    from course.data.sfm_dataset import load_sfm_dataset
    from solutions.sfm.pipeline import reconstruct

    done, out = building_run
    assert done.returncode == 0, done.stderr[-3000:]
    # With the thresholds the report says the command chose (from the matches' noise).
    chosen = json.loads((out / "report.json").read_text())["thresholds"]["pipeline"]
    assert set(chosen) == {"ransac_threshold_px", "pnp_threshold_px", "max_reprojection_px",
                           "min_angle_deg"}  # fmt: skip
    rec = reconstruct(load_sfm_dataset(BUNDLED_DIR), rng=0, progress=False, **chosen)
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


# ----------------------------------------------------------------------------- robustness
# In-process runs of `course sfm` (course.cli.main) on small generated folders: the same
# handler and the same exit status as the command, without a process start per case.


@pytest.fixture
def solutions(monkeypatch):
    monkeypatch.setenv("COURSE_IMPL", "solutions")


def sfm(capsys, *args) -> tuple[int, str]:
    """``course sfm ARGS`` in this process: (exit status, stderr)."""
    from course.cli import main

    status = main(["sfm", *map(str, args)])
    return status, capsys.readouterr().err


def only_line(status: int, err: str) -> str:
    """The one line of a failure that happened before any work began."""
    assert status == 2, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("course sfm: "), err
    return lines[0]


def folder_state(folder) -> dict[str, bytes | None]:
    """Every entry under ``folder``: its bytes (a file) or None (a folder)."""
    return {
        p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None)
        for p in sorted(folder.rglob("*"))
    }


def old_result(out):
    """A previous result in ``out`` (every entry the command writes) and a file of the
    user's; returns the state to compare with."""
    (out / "sparse").mkdir(parents=True)
    (out / "matching").mkdir()
    for name in ("sparse/cameras.txt", "sparse/images.txt", "sparse/points3D.txt",
                 "points.ply", "report.json", "transforms_train.json",
                 "transforms_test.json", "ground_truth.json", "matching/matching1.txt",
                 "notes.txt"):  # fmt: skip
        (out / name).write_text(f"old {name}\n")
    return folder_state(out)


def edit_line(path, number: int, edit) -> None:
    lines = path.read_text().splitlines()
    lines[number - 1] = edit(lines[number - 1])
    path.write_text("\n".join(lines) + "\n")


def set_token(k: int, value: str):
    def edit(line: str) -> str:
        tokens = line.split()
        tokens[k] = value
        return " ".join(tokens)

    return edit


REFUSED_OUTS = ["matching with --from-images", "the dataset", "inside sparse", "a link", "a file"]


@pytest.mark.parametrize("case", REFUSED_OUTS)
def test_an_out_that_would_change_the_dataset_is_refused(tmp_path, capsys, solutions, case):
    out = tmp_path / "out"
    extra = []
    if case == "matching with --from-images":  # it would rewrite the dataset's matching files
        data = out / "matching"
        extra = ["--from-images"]
        expected = f"the dataset folder {data} is {out}/matching, which course sfm --out {out}"
    elif case == "the dataset":  # it would overwrite the dataset's ground_truth.json
        data = out = tmp_path / "data"
        expected = f"--out {out} is the dataset folder {data}, whose files are never changed"
    elif case == "inside sparse":
        data = out / "sparse" / "run1"
        expected = f"the dataset folder {data} lies inside {out}/sparse, which"
    elif case == "a link":
        data = tmp_path / "data"
        link = tmp_path / "link"
        link.symlink_to(data, target_is_directory=True)
        out = link
        expected = f"--out {link} is the dataset folder {data}"
    else:  # the dataset's matching files are links into OUT/matching/
        data = tmp_path / "data"
    write_course_folder(data)
    out.mkdir(exist_ok=True)
    (out / "notes.txt").write_text("mine")
    if case == "a file":
        (out / "matching").mkdir()
        for name in ("matching1.txt", "matching2.txt", "matching3.txt"):
            (data / name).rename(out / "matching" / name)
            (data / name).symlink_to(out / "matching" / name)
        expected = f"the dataset's {data}/matching1.txt leads into {out}/matching, which"
    before_data, before_out = folder_state(data), folder_state(out)
    line = only_line(*sfm(capsys, data, "--out", out, *extra))
    assert line.startswith(f"course sfm: {expected}") and line.endswith("give another --out")
    assert folder_state(data) == before_data and folder_state(out) == before_out


def test_a_huge_image_id_is_a_one_line_error(tmp_path, capsys, solutions):
    data = tmp_path / "data"
    write_course_folder(data)
    edit_line(data / "matching1.txt", 2, set_token(6, "1e15"))
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out"))
    assert line == (
        f"course sfm: {data}/matching1.txt, line 2: image id 1000000000000000 is beyond the "
        "4 images (matching files up to matching3.txt)"
    )
    assert not (tmp_path / "out").exists()


BAD_CALIBRATIONS = {
    "all zero": ("0 0 0\n0 0 0\n0 0 0\n", "line 1: the focal length fx = K[0, 0] must be positive"),
    "negative focal": (
        "531 0 407\n0 -531 313\n0 0 1\n",
        "line 2: the focal length fy = K[1, 1] must be positive, got -531",
    ),
    "skew": ("531 1.5 407\n0 531 313\n0 0 1\n", "line 1: the skew K[0, 1] must be 0"),
}


@pytest.mark.parametrize("text, message", BAD_CALIBRATIONS.values(), ids=BAD_CALIBRATIONS.keys())
def test_a_calibration_that_is_no_pinhole_is_a_one_line_error(
    tmp_path, capsys, solutions, text, message
):
    data = tmp_path / "data"
    write_course_folder(data)
    (data / "calibration.txt").write_text(text)
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out"))
    assert line.startswith(f"course sfm: {data}/calibration.txt, {message}")
    assert not (tmp_path / "out").exists()


def test_two_matching_files_for_one_image_are_a_one_line_error(tmp_path, capsys, solutions):
    data = tmp_path / "data"
    write_course_folder(data)
    shutil.copy(data / "matching2.txt", data / "matching02.txt")
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out"))
    assert line == (
        f"course sfm: {data}: two matching files for image 2, matching02.txt and "
        "matching2.txt: keep one"
    )


def test_a_pixel_far_off_the_image_is_a_one_line_error(tmp_path, capsys, solutions):
    data = tmp_path / "data"
    write_course_folder(data)
    edit_line(data / "matching2.txt", 3, set_token(4, "1e300"))
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out"))
    assert line.startswith(f"course sfm: {data}/matching2.txt, line 3: pixel (1e+300, ")
    assert "from the principal point" in line


def building_copy(tmp_path):
    data = tmp_path / "building"
    shutil.copytree(BUNDLED_DIR, data, ignore=shutil.ignore_patterns("*.png"))
    return data


def drop_last_row(data):
    path = data / "matching2.txt"
    lines = path.read_text().splitlines()
    n = int(lines[0].split(":")[1])
    path.write_text("\n".join([f"nFeatures: {n - 1}", *lines[1:-1]]) + "\n")
    return f"describes {n} rows of matching2.txt, which has {n - 1}"


def add_a_file(data):
    (data / "matching5.txt").write_text("nFeatures: 1\n2 0 0 0 400 300 6 401 301\n")
    return "describes 0 rows of matching5.txt, which has 1"


def shorten_a_row(data):
    path = data / "matching1.txt"
    lines = path.read_text().splitlines()
    k = next(k for k, line in enumerate(lines[1:], start=1) if int(line.split()[0]) >= 3)
    tokens = lines[k].split()
    n = int(tokens[0])
    lines[k] = " ".join([str(n - 1), *tokens[1:-3]])
    path.write_text("\n".join(lines) + "\n")
    return f"the row at matching1.txt, line {k + 1} has {n - 1} observations, the ground truth {n}"


def drop_a_camera(data):
    truth = json.loads((data / "ground_truth.json").read_text())
    truth["cameras"] = [c for c in truth["cameras"] if c["image_id"] != 5]
    (data / "ground_truth.json").write_text(json.dumps(truth))
    return "no true camera for image 5 of the dataset"


def corrupt_the_json(data):
    text = (data / "ground_truth.json").read_text()
    (data / "ground_truth.json").write_text(text[: len(text) // 2])
    return "not valid JSON"


STALE = {
    "a row removed": drop_last_row,
    "a matching file added": add_a_file,
    "an observation removed": shorten_a_row,
    "a camera missing": drop_a_camera,
    "truncated": corrupt_the_json,
}


@pytest.mark.parametrize("change", STALE.values(), ids=STALE.keys())
def test_a_stale_or_corrupt_ground_truth_is_named_before_reconstructing(
    tmp_path, capsys, solutions, change
):
    data = building_copy(tmp_path)
    message = change(data)
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out"))
    assert line.startswith(f"course sfm: {data}/ground_truth.json")
    assert message in line, line
    if change is corrupt_the_json:
        assert re.match(r"course sfm: .*ground_truth\.json, line \d+: not valid JSON", line)
    assert not (tmp_path / "out").exists()


def test_from_images_a_ground_truth_without_a_camera_of_an_image_is_named(
    tmp_path, capsys, solutions
):
    data = tmp_path / "photos"
    data.mkdir()
    for name in ["calibration.txt", "ground_truth.json", "1.png", "2.png", "3.png"]:
        shutil.copy(BUNDLED_DIR / name, data / name)
    shutil.copy(BUNDLED_DIR / "1.png", data / "6.png")  # no such camera in the truth
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out", "--from-images"))
    assert line.startswith(f"course sfm: {data}/ground_truth.json: no true camera for image 6")


@pytest.mark.parametrize("from_images", [False, True], ids=["matching files", "from images"])
def test_images_of_different_sizes_are_a_one_line_error(tmp_path, capsys, solutions, from_images):
    data = tmp_path / "data"
    write_course_folder(data)
    iio.imwrite(data / "3.jpg", np.zeros((300, 400, 3), np.uint8))
    args = ["--from-images"] if from_images else []
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out", *args))
    assert line.startswith(
        f"course sfm: {data}: the images are not all of one size (800x600: 1.jpg, 2.jpg, "
        "4.jpg; 400x300: 3.jpg; W x H)"
    )
    assert not (tmp_path / "out").exists()


def test_a_truncated_image_is_named(tmp_path, capsys, solutions):
    data = tmp_path / "data"
    write_course_folder(data)
    content = (data / "2.jpg").read_bytes()
    (data / "2.jpg").write_bytes(content[: len(content) // 2])
    line = only_line(*sfm(capsys, data, "--out", tmp_path / "out", "--from-images"))
    assert line.startswith(f"course sfm: {data}/2.jpg: cannot be read as an image: ")
    assert "truncated" in line
    assert not (tmp_path / "out").exists()


def test_a_full_disk_names_the_file_and_leaves_the_old_result(
    tmp_path, capsys, solutions, monkeypatch
):
    import errno
    import os
    from pathlib import Path

    data = tmp_path / "data"
    write_course_folder(data)
    out = tmp_path / "out"
    before = old_result(out)
    write_text = Path.write_text

    def full(self, *args, **kwargs):
        if self.name == "points3D.txt":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)
    line = sfm_error_line(*sfm(capsys, data, "--out", out))
    assert re.fullmatch(
        rf"course sfm: cannot write {re.escape(str(out))}/\.course-sfm-\w+/sparse/"
        r"points3D\.txt: No space left on device",
        line,
    ), line
    assert folder_state(out) == before


def test_an_empty_out_is_refused(tmp_path, capsys, monkeypatch):
    from course.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["sfm", str(BUNDLED_DIR), "--out", ""]) == 2
    assert capsys.readouterr().err.strip() == (
        "course sfm: --out is empty: give a path (an empty one would mean the current folder)"
    )
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_run_leaves_the_old_result(tmp_path, capsys, solutions, monkeypatch):
    import course.engine.sfm_command as command

    data = tmp_path / "data"
    write_course_folder(data)
    out = tmp_path / "out"
    before = old_result(out)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # Ctrl-C while the new model is being written

    monkeypatch.setattr(command, "write_ply", interrupted)
    assert sfm_error_line(*sfm(capsys, data, "--out", out)) == "course sfm: interrupted"
    assert folder_state(out) == before  # no staging folder left, nothing mixed


def test_ctrl_c_during_the_commit_waits_for_it(tmp_path, capsys, solutions, monkeypatch):
    import os
    import signal
    import threading

    data = tmp_path / "data"
    write_course_folder(data)
    out = tmp_path / "out"
    old_result(out)
    replace = os.replace
    calls = []

    def replace_then_ctrl_c(source, target):
        # The commit's first rename in OUT, by the main thread: only there is the Ctrl-C
        # sure to come during the commit (a rename elsewhere, say by another thread, may
        # come before it or after).
        commit = Path(target).parent in (out, out.resolve())
        if commit and not calls and threading.current_thread() is threading.main_thread():
            calls.append((target, signal.getsignal(signal.SIGINT)))
            # To this thread, handled before raise_signal returns: during the commit. (A
            # process-wide os.kill may land on another thread and arrive after it.)
            signal.raise_signal(signal.SIGINT)
        replace(source, target)

    monkeypatch.setattr(os, "replace", replace_then_ctrl_c)
    # Ctrl-C as in a terminal, whatever handler the test runner's process has set.
    outside = signal.signal(signal.SIGINT, signal.default_int_handler)
    mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        status, err = sfm(capsys, data, "--out", out)
    finally:
        signal.signal(signal.SIGINT, outside)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    monkeypatch.undo()
    assert calls, "the commit renamed nothing into OUT"
    assert status == 2, f"the handler when Ctrl-C came: {calls[0][1]}; {err[-500:]}"
    assert sfm_error_line(status, err) == "course sfm: interrupted"
    # The commit went to its end: the new result, whole, and the old entries that the new
    # run does not write (ground_truth.json, matching/: no truth, no --from-images) gone.
    assert sorted(p.name for p in out.iterdir()) == [
        "notes.txt",
        "points.ply",
        "report.json",
        "sparse",
        "transforms_test.json",
        "transforms_train.json",
    ]
    assert json.loads((out / "report.json").read_text())["dataset"] == str(data)
    assert sorted(p.name for p in (out / "sparse").iterdir()) == [
        "cameras.txt",
        "images.txt",
        "points3D.txt",
    ]
    assert read_colmap_text(out / "sparse").images
    assert (out / "notes.txt").read_text() == "old notes.txt\n"


def test_a_new_result_replaces_the_old_entries_it_does_not_write(tmp_path, capsys, solutions):
    data = tmp_path / "data"
    write_course_folder(data)
    for image in data.glob("*.jpg"):
        image.unlink()  # no images: no transforms_*.json
    out = tmp_path / "out"
    old_result(out)
    (out / "sparse" / "mine.txt").write_text("inside an entry the command replaces")
    status, err = sfm(capsys, data, "--out", out)
    assert status == 0, err
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "notes.txt",
        "points.ply",
        "report.json",
        "sparse",
        "sparse/cameras.txt",
        "sparse/images.txt",
        "sparse/points3D.txt",
    ]
    assert json.loads((out / "report.json").read_text())["nerf"]["written"] is False


def test_a_failed_commit_puts_the_old_result_back(tmp_path, capsys, solutions, monkeypatch):
    import os

    data = tmp_path / "data"
    write_course_folder(data)
    out = tmp_path / "out"
    before = old_result(out)
    replace = os.replace

    def fail_on_report(source, target):
        if os.path.basename(target) == "report.json" and ".course-sfm-" not in str(target):
            if ".course-sfm-" in str(source) and ".course-sfm-old-" not in str(source):
                raise OSError("cannot move it")
        replace(source, target)

    monkeypatch.setattr(os, "replace", fail_on_report)
    assert sfm_error_line(*sfm(capsys, data, "--out", out)) == "course sfm: cannot move it"
    assert folder_state(out) == before


def broken_truth(edit):
    truth = json.loads((BUNDLED_DIR / "ground_truth.json").read_text())
    edit(truth)
    return truth


BAD_TRUTHS = {
    "another object": (lambda t: t.clear() or t.update(x=1), "missing key 'seed'"),
    "no cameras": (lambda t: t.pop("cameras"), "missing key 'cameras'"),
    "a camera without R": (lambda t: t["cameras"][2].pop("R"), "cameras[2] has no 'R'"),
    "a 2x3 K": (lambda t: t["K"].pop(), "K must be 3 x 3, got shape (2, 3)"),
    "a ragged X": (lambda t: t["points"]["X"][5].pop(), "points' X is not an array of numbers"),
    "a point id out of range": (
        lambda t: t["matching"][1]["point_id"].__setitem__(0, 10**6),
        "a point id is outside 0..",
    ),
    "an outlier list short": (
        lambda t: t["matching"][0]["outlier"].pop(),
        "matching1.txt's outlier must have one list per row",
    ),
    "a repeated camera": (
        lambda t: t["cameras"][1].__setitem__("image_id", 1),
        "an image id appears twice in 'cameras'",
    ),
}


@pytest.mark.parametrize("edit, message", BAD_TRUTHS.values(), ids=BAD_TRUTHS.keys())
def test_load_sfm_ground_truth_names_the_file_and_the_problem(tmp_path, edit, message):
    from course.data.sfm_dataset import DatasetFormatError
    from course.data.sfm_truth import load_sfm_ground_truth

    (tmp_path / "ground_truth.json").write_text(json.dumps(broken_truth(edit)))
    with pytest.raises(DatasetFormatError, match=re.escape(f"ground_truth.json: {message}")):
        load_sfm_ground_truth(tmp_path)
    (tmp_path / "ground_truth.json").write_text('{\n  "seed": 0,\n  oops\n}\n')
    with pytest.raises(DatasetFormatError, match=r"ground_truth\.json, line 3: not valid JSON"):
        load_sfm_ground_truth(tmp_path)
