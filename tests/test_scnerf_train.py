"""The self-calibrating trainer (``course scnerf train``) and its measures.

On small copies of the forward-facing dataset (64 x 48, one ray a pixel), with the tiny
NeRF preset: the outputs and their layout, the curriculum's control of the camera groups,
resuming, the correspondences' pixel frame, the calibration measures, and bad input.
"""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from course import cli
from course.data import correspondences as matching
from course.data.blender import load_blender
from course.engine import render, scnerf_train
from course.engine.loop import TrainingError
from course.engine.scnerf_train import SCTrainOptions, camera_frame_rays, train
from course.evaluation.alignment import Similarity
from course.evaluation.calibration import (
    camera_errors,
    image_pixels,
    load_calibration_ground_truth,
    map_poses,
    pixel_ray_error,
    pose_errors_from_c2w,
    true_directions,
)
from data_synthetic.scnerf_scenes import write_scnerf_forward, write_scnerf_object
from solutions.scnerf.camera import SelfCalibratingCamera
from solutions.scnerf.prd import projected_ray_distance


@pytest.fixture(scope="module", autouse=True)
def reference():
    """Every run here uses the reference (the student's stubs are not implemented)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("COURSE_IMPL", "solutions")
        yield


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_scnerf_forward(tmp_path_factory.mktemp("scnerf") / "forward", size=64, samples=1)


def _train(dataset, out, **options):
    defaults = dict(preset="tiny", iterations=30, progress=False, curve_every_s=1e9, eval_views=1)
    cache = dataset.parent / "correspondences.npz"  # found once, by the first run
    out.mkdir(parents=True, exist_ok=True)
    if cache.is_file() and not (out / cache.name).exists():
        shutil.copy(cache, out / cache.name)
    metrics = train(SCTrainOptions(data=dataset, out=out, **{**defaults, **options}))
    if not cache.is_file():
        shutil.copy(out / cache.name, cache)
    return metrics


@pytest.fixture(scope="module")
def object_dataset(tmp_path_factory):
    """The object-centric scene: there the focal length is observable (not forward-facing)."""
    return write_scnerf_object(tmp_path_factory.mktemp("scnerf") / "object", size=64, samples=1)


@pytest.fixture(scope="module")
def full_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("scnerf_full")
    return out, _train(dataset, out, schedule=(0.1, 0.2, 0.3))


def test_outputs_follow_the_layout(full_run, dataset):
    out, metrics = full_run
    camera = json.loads((out / "camera.json").read_text())
    for key in ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "w", "h", "near", "far"):
        assert isinstance(camera[key], float | int), key
    given = json.loads((dataset / "transforms_train.json").read_text())
    test = json.loads((dataset / "transforms_test.json").read_text())
    splits = [frame["split"] for frame in camera["frames"]]
    assert splits == ["train"] * len(given["frames"]) + ["test"] * len(test["frames"])
    paths = [frame["file_path"] for frame in camera["frames"]]
    assert paths == [f["file_path"] for f in given["frames"] + test["frames"]]
    for frame in camera["frames"]:
        matrix = np.array(frame["transform_matrix"])
        assert matrix.shape == (4, 4)
        assert np.allclose(matrix[:3, :3].T @ matrix[:3, :3], np.eye(3), atol=1e-5)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["iterations"] == 30 == metrics["iterations"]
    for key in ("test_psnr", "test_ssim", "train_psnr", "train_ssim", "prd_px_median"):
        assert np.isfinite(on_disk[key]), key
    assert on_disk["correspondences"]["correspondences"] > 100
    for key in ("pixel_ray_error_px", "focal_error_x", "principal_point_error_px",
                "rotation_deg_median", "centre_error_median"):  # fmt: skip
        assert np.isfinite(on_disk["camera"][key]), key
    assert [p["stage"] for p in on_disk["curve"]][0] == "nerf"
    assert (out / "test").is_dir() and (out / "checkpoint.pt").is_file()


def test_a_frozen_camera_stays_the_given_one(dataset, tmp_path):
    _train(dataset, tmp_path, stages=(), evaluate=False)
    camera = json.loads((tmp_path / "camera.json").read_text())
    given = json.loads((dataset / "transforms_train.json").read_text())
    for key in ("fl_x", "fl_y", "cx", "cy", "k1", "k2"):
        assert camera[key] == pytest.approx(given[key], abs=1e-4), key
    for learned, start in zip(camera["frames"], given["frames"], strict=False):
        assert np.allclose(learned["transform_matrix"], start["transform_matrix"], atol=1e-5)


def test_the_curriculum_decides_which_groups_move(dataset, tmp_path):
    _train(dataset, tmp_path, stages=("camera",), schedule=(0.0, 0.0, 0.0), evaluate=False)
    camera = json.loads((tmp_path / "camera.json").read_text())
    given = json.loads((dataset / "transforms_train.json").read_text())
    assert camera["fl_x"] != pytest.approx(given["fl_x"], abs=1e-6)  # intrinsics trained
    assert camera["k1"] == 0.0 and camera["k2"] == 0.0  # distortion never started
    assert camera["ray_offsets"]["max_origin_offset"] == 0.0
    assert camera["ray_offsets"]["max_direction_offset"] == 0.0
    moved = [
        not np.allclose(a["transform_matrix"], b["transform_matrix"], atol=1e-7)
        for a, b in zip(camera["frames"], given["frames"], strict=False)
    ]
    assert all(moved)  # extrinsics trained


def test_the_projected_ray_distance_pulls_the_camera(object_dataset, tmp_path):
    metrics = _train(
        object_dataset, tmp_path / "run", iterations=60, schedule=(0.0, 0.9, 0.0),
        stages=("camera", "prd"), evaluate=False,
    )  # fmt: skip
    start, end = metrics["curve"][0], metrics["curve"][-1]
    assert end["prd_px_median"] < 0.6 * start["prd_px_median"]
    assert abs(end["focal_error_x"]) < 0.7 * abs(start["focal_error_x"])
    assert end["pixel_ray_error_px"] < 0.8 * start["pixel_ray_error_px"]


def test_resume_continues_the_run(dataset, tmp_path):
    _train(dataset, tmp_path, iterations=10, evaluate=False)
    first = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert first["step"] == 10 and first["trainer"] == "scnerf" and "generator" in first
    metrics = _train(dataset, tmp_path, iterations=20, evaluate=False, resume=True)
    assert metrics["iterations"] == 20
    assert metrics["curve"][0]["step"] == 0  # the curve carries on from the first run
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=False)["step"] == 20


# --- the loop's guards and refusals, for this trainer too ---------------------------------


def poisoned_step(failure: str, at: int):
    """SCNeRFMethod.step, failing at step ``at`` (0-based): a NaN loss (nothing stepped), or
    a step whose update leaves a camera parameter NaN."""
    real = scnerf_train.SCNeRFMethod.step

    def step(self, step, fraction):
        if step == at and failure == "loss":
            return {"loss": math.nan, "psnr": math.nan}
        stats = real(self, step, fraction)
        if step == at:
            with torch.no_grad():
                self.camera.intrinsics_residual[0] = math.nan
        return stats

    return step


@pytest.mark.parametrize(
    ("failure", "stopped_at"), [("loss", 5), ("camera", 6)], ids=["nan loss", "nan camera"]
)
def test_a_diverging_run_stops_and_keeps_a_finite_checkpoint(
    failure, stopped_at, dataset, tmp_path, monkeypatch
):
    monkeypatch.setattr(scnerf_train.SCNeRFMethod, "step", poisoned_step(failure, 5))
    with pytest.raises(TrainingError) as caught:
        _train(dataset, tmp_path, iterations=20, checkpoint_every_s=0.0, evaluate=False)
    message = str(caught.value)
    assert message.startswith(f"training diverged at step {stopped_at}"), message
    assert "\n" not in message
    checkpoint = tmp_path / "checkpoint.pt"
    assert f"the checkpoint on disk is the last good one (step 5): {checkpoint}" in message
    state = torch.load(checkpoint, weights_only=False)
    assert state["step"] == 5
    for part in ("camera", "coarse"):
        for name, value in state[part].items():
            assert bool(torch.isfinite(value).all()), (part, name)
    assert not (tmp_path / "metrics.json").exists()
    assert list(tmp_path.glob("*.tmp")) == []


@pytest.fixture(scope="module")
def short_run(dataset, tmp_path_factory):
    """Ten steps, the camera learning from the first, every test view scored."""
    out = tmp_path_factory.mktemp("scnerf_short")
    return out, _train(dataset, out, iterations=10, schedule=(0.0, 0.0, 0.0), eval_views=None)


def cli_error(capsys, *argv) -> str:
    """``course ARGV``'s one-line error (exit 2)."""
    assert cli.main([str(a) for a in argv]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_resuming_on_another_dataset_or_trainer_is_refused_in_one_line(
    short_run, object_dataset, tmp_path, capsys
):
    first_out, _ = short_run
    out = tmp_path / "out"
    out.mkdir()
    checkpoint = out / "checkpoint.pt"
    shutil.copy(first_out / "checkpoint.pt", checkpoint)
    before = checkpoint.read_bytes()
    # Another dataset (other images, cameras, image count): not "size mismatch for t0".
    line = cli_error(capsys, "scnerf", "train", "--data", object_dataset, "--out", out,
                     "--preset", "tiny", "--iterations", 1, "--resume", "--solutions")  # fmt: skip
    assert "another dataset" in line and str(checkpoint) in line, line
    # The NeRF trainer does not take a self-calibration checkpoint over.
    line = cli_error(capsys, "nerf", "train", "--data", short_run_data(short_run), "--out", out,
                     "--preset", "tiny", "--iterations", 1, "--resume", "--solutions")  # fmt: skip
    assert "course scnerf train, not course nerf train" in line, line
    assert checkpoint.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt"]


def short_run_data(short_run) -> str:
    return torch.load(short_run[0] / "checkpoint.pt", weights_only=False)["data"]


def test_nerf_render_of_a_self_calibration_checkpoint_uses_the_learned_camera(short_run, tmp_path):
    out, metrics = short_run
    given = json.loads((Path(short_run_data(short_run)) / "transforms_train.json").read_text())
    learned = json.loads((out / "camera.json").read_text())
    assert learned["fl_x"] != pytest.approx(given["fl_x"], abs=1e-4)  # the camera moved
    again = render.render(out / "checkpoint.pt", tmp_path / "render", progress=False)
    # The views the training run scored, with the camera it learned: the same scores.
    assert again["test_psnr"] == pytest.approx(metrics["test_psnr"], abs=1e-4)
    assert again["test_psnr_per_view"] == pytest.approx(metrics["test_psnr_per_view"], abs=1e-4)
    with pytest.raises(TrainingError, match="self-calibration checkpoint.*--orbit"):
        render.render(out / "checkpoint.pt", tmp_path / "orbit", orbit=True, progress=False)


def test_correspondences_are_in_the_pixel_frame_of_K(dataset, tmp_path):
    data = load_blender(dataset, "train")
    truth = load_calibration_ground_truth(dataset)
    found = matching.load_or_find(tmp_path / "c.npz", data.images.numpy(), data.c2w.numpy())
    assert len(found) > 100
    camera = SelfCalibratingCamera(
        data.height, data.width, torch.tensor(truth.K, dtype=torch.float32),
        torch.tensor(truth.poses(data.file_paths), dtype=torch.float32), tuple(truth.distortion),
    ).double()  # fmt: skip
    d = projected_ray_distance(
        camera, torch.as_tensor(found.idx_a), torch.as_tensor(found.idx_b),
        torch.as_tensor(found.p_a), torch.as_tensor(found.p_b),
    )  # fmt: skip
    median = float(torch.nanmedian(d))
    # SIFT's localisation noise is a few tenths of a pixel; half a pixel off (centres at
    # integers) would put the median near 0.5 px or above.
    assert median < 0.35, median
    shifted = projected_ray_distance(
        camera, torch.as_tensor(found.idx_a), torch.as_tensor(found.idx_b),
        torch.as_tensor(found.p_a - 0.5), torch.as_tensor(found.p_b - 0.5),
    )  # fmt: skip
    assert float(torch.nanmedian(shifted)) > median


def test_correspondences_are_cached(dataset, tmp_path, monkeypatch):
    data = load_blender(dataset, "train")
    images, c2w = data.images.numpy(), data.c2w.numpy()
    first = matching.load_or_find(tmp_path / "c.npz", images, c2w)

    def refuse(*args, **kwargs):
        raise AssertionError("the cache was not used")

    monkeypatch.setattr(matching, "find_correspondences", refuse)
    again = matching.load_or_find(tmp_path / "c.npz", images, c2w)
    assert np.array_equal(first.p_a, again.p_a) and np.array_equal(first.idx_b, again.idx_b)
    monkeypatch.undo()
    other = matching.load_or_find(tmp_path / "c.npz", images, c2w, ratio=0.7)
    assert len(other) < len(first)  # other options: found again, not read back


def test_pixel_ray_error_measures_the_camera_not_its_rotation():
    K = np.array([[100.0, 0, 66], [0, 99, 46], [0, 0, 1]])
    k = (0.08, 0.01)
    pixels = image_pixels(96, 128, 2)
    truth = true_directions(K, k, pixels)
    turned = truth @ Rotation.from_euler("xyz", [2, -1, 3], degrees=True).as_matrix().T
    assert pixel_ray_error(turned, truth, 100.0)[0] < 1e-6
    longer = K.copy()
    longer[0, 0] *= 1.02
    error = pixel_ray_error(true_directions(longer, k, pixels), truth, 100.0)[0]
    assert 0.1 < error < 2.0  # 2% of a focal length over a 128-pixel-wide image
    assert pixel_ray_error(true_directions(K, (0.0, 0.0), pixels), truth, 100.0)[0] > 0.2
    errors = camera_errors(longer, k, K, k)
    assert errors["focal_error_x"] == pytest.approx(0.02)
    assert errors["principal_point_error_px"] == 0.0


def test_pose_errors_ignore_a_similarity():
    rng = np.random.default_rng(0)
    c2w = np.tile(np.eye(4), (6, 1, 1))
    c2w[:, :3, :3] = Rotation.random(6, random_state=1).as_matrix()
    c2w[:, :3, 3] = rng.normal(size=(6, 3))
    similarity = Similarity(2.5, Rotation.random(random_state=2).as_matrix(), np.ones(3))
    errors = pose_errors_from_c2w(map_poses(similarity, c2w), c2w)
    assert errors["rotation_deg_max"] < 1e-6 and errors["centre_error_max"] < 1e-6
    c2w_off = c2w.copy()
    c2w_off[0, :3, :3] = Rotation.from_euler("z", 1.0, degrees=True).as_matrix() @ c2w[0, :3, :3]
    assert pose_errors_from_c2w(c2w_off, c2w)["rotation_deg_max"] > 0.5


def test_the_trainer_measures_the_camera_it_trains(dataset):
    truth = load_calibration_ground_truth(dataset)
    data = load_blender(dataset, "train")
    camera = SelfCalibratingCamera(
        data.height, data.width, torch.tensor(truth.K, dtype=torch.float32),
        torch.tensor(truth.poses(data.file_paths), dtype=torch.float32), tuple(truth.distortion),
    )  # fmt: skip
    pixels = image_pixels(data.height, data.width, 3)
    learned = camera_frame_rays(camera, pixels, image=2)
    assert (
        pixel_ray_error(learned, true_directions(truth.K, truth.distortion, pixels), 1.0)[0] < 1e-4
    )


def test_bad_input_is_one_line(dataset, tmp_path, capsys):
    assert cli.main(["scnerf", "train", "--data", str(tmp_path / "nothing"), "--out",
                     str(tmp_path / "o"), "--solutions"]) == 2  # fmt: skip
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(["scnerf", "train", "--data", str(dataset), "--out", str(tmp_path / "o"),
                     "--stages", "camera,lens", "--solutions"]) == 2  # fmt: skip
    assert "unknown stage" in capsys.readouterr().err
    assert cli.main(["scnerf", "train", "--data", str(dataset), "--out", str(tmp_path / "o"),
                     "--schedule", "0.1,0.2", "--solutions"]) == 2  # fmt: skip
    assert "--schedule" in capsys.readouterr().err


def test_lens_from_prd_keeps_the_photometric_loss_off_the_lens(dataset, tmp_path):
    # With the distance's weight at 0, only the photometric loss could move the camera:
    # with lens_from_prd it still moves the poses, and no longer the intrinsics or k.
    given = json.loads((dataset / "transforms_train.json").read_text())
    for lens_from_prd in (False, True):
        out = tmp_path / f"lens_from_prd_{lens_from_prd}"
        _train(dataset, out, iterations=10, stages=("camera", "distortion", "prd"),
               schedule=(0.0, 0.0, 0.0), prd_weight=0.0, lens_from_prd=lens_from_prd,
               evaluate=False)  # fmt: skip
        camera = json.loads((out / "camera.json").read_text())
        lens_moved = any(
            camera[key] != pytest.approx(given[key], abs=1e-6) for key in ("fl_x", "cx", "k1")
        )
        assert lens_moved != lens_from_prd, camera
        poses_moved = any(
            not np.allclose(a["transform_matrix"], b["transform_matrix"], atol=1e-7)
            for a, b in zip(camera["frames"], given["frames"], strict=False)
        )
        assert poses_moved


def test_fix_aspect_ratio_holds_fy_over_fx(dataset, tmp_path):
    # Free, fx and fy take steps of their own; held, fy / fx stays the start's while the
    # focal length still moves.
    given = json.loads((dataset / "transforms_train.json").read_text())
    start_ratio = given["fl_y"] / given["fl_x"]
    for fix in (False, True):
        out = tmp_path / f"fix_{fix}"
        metrics = _train(dataset, out, iterations=10, stages=("camera", "distortion", "prd"),
                         schedule=(0.0, 0.0, 0.0), fix_aspect_ratio=fix,
                         evaluate=False)  # fmt: skip
        assert metrics["fix_aspect_ratio"] is fix
        camera = json.loads((out / "camera.json").read_text())
        assert camera["fl_x"] != pytest.approx(given["fl_x"], abs=1e-3)
        ratio = camera["fl_y"] / camera["fl_x"]
        if fix:
            assert ratio == pytest.approx(start_ratio, rel=1e-6)
        else:
            assert ratio != pytest.approx(start_ratio, rel=1e-6)


def test_cli_passes_fix_aspect_ratio(dataset, monkeypatch, tmp_path):
    seen = {}

    def fake_train(options):
        seen["options"] = options
        return {"iterations": 0, "seconds": 0.0}

    monkeypatch.setattr(scnerf_train, "train", fake_train)
    for flag, expected in (([], False), (["--fix-aspect-ratio"], True)):
        argv = ["scnerf", "train", "--data", str(dataset), "--out", str(tmp_path / "o"), *flag]
        assert cli.main([*argv, "--solutions"]) == 0
        assert seen["options"].fix_aspect_ratio is expected
