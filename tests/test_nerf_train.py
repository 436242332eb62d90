"""``course nerf train`` and ``course nerf render``: the NeRF trainer and its command line.

The trainer runs on a small copy of the bundled scene (8 training and 2 test views, read
at a quarter of their size) with the ``tiny`` preset, through ``course.cli.main`` in this
process; the stubs' run is a separate process. The guards are driven by networks that
turn NaN, or never put any density anywhere, at a chosen step.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import re
import shutil
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from course.cli import main
from course.data.blender import load_blender
from course.engine.loop import TrainingError, save_checkpoint
from course.engine.nerf_config import PRESETS
from course.engine.nerf_options import CHECKPOINT
from course.engine.nerf_train import (
    CHECKPOINT_KEYS,
    TrainOptions,
    load_checkpoint,
    models_from_checkpoint,
    orbit_poses,
    scene_cube,
    train,
)
from course.engine.render import render
from course.provided.metrics import image_psnr, psnr
from data_synthetic import NERF_SCENE_DIR
from solutions.nerf.model import NeRF

from .test_cli import course as course_process

FRAMES = {"train": 8, "val": 1, "test": 2}
DOWNSCALE = 4  # 100 x 100 -> 25 x 25
SIZE = 100 // DOWNSCALE
ITERATIONS = 40


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread, also where the trainer would take one per core: the machines that
    run the tests share their cores with other work, and torch's threads then wait on each
    other (a training run is several times slower with two)."""
    threads = torch.get_num_threads()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(os, "cpu_count", lambda: 1)
        torch.set_num_threads(1)
        yield
    torch.set_num_threads(threads)


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str

    def error_line(self) -> str:
        lines = self.stderr.strip().splitlines()
        assert len(lines) == 1, self.stderr
        return lines[0]


def course(*args) -> Run:
    """``course ARGS`` through ``course.cli.main`` in this process, the student's code by
    default (as a shell without COURSE_IMPL); the environment is restored afterwards."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as patch, redirect_stdout(stdout), redirect_stderr(stderr):
        patch.setenv("COURSE_IMPL", "course")  # --solutions changes it; restored on exit
        try:
            code = main([str(a) for a in args])
        except SystemExit as error:  # argparse
            code = error.code
    return Run(code, stdout.getvalue(), stderr.getvalue())


def write_small_scene(root: Path) -> Path:
    """A Blender folder with FRAMES views of each split of the bundled scene, spread around
    it (every k-th frame), with their images; camera_angle_x kept."""
    for split, count in FRAMES.items():
        transforms = json.loads((NERF_SCENE_DIR / f"transforms_{split}.json").read_text())
        frames = transforms["frames"]
        transforms["frames"] = frames[:: len(frames) // count][:count]
        (root / split).mkdir(parents=True)
        for frame in transforms["frames"]:
            image = Path(frame["file_path"] + ".png")
            shutil.copy(NERF_SCENE_DIR / image, root / image)
        (root / f"transforms_{split}.json").write_text(json.dumps(transforms))
    return root


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return write_small_scene(tmp_path_factory.mktemp("scene") / "small")


@pytest.fixture(scope="module")
def held_out(scene):
    """The small scene's test views, as the trainer reads them."""
    return load_blender(scene, "test", downscale=DOWNSCALE)


def train_args(scene, out, *extra):
    return ("nerf", "train", "--data", scene, "--out", out, "--preset", "tiny",
            "--downscale", DOWNSCALE, "--solutions", *extra)  # fmt: skip


@pytest.fixture(scope="module")
def trained(scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "out"
    done = course(*train_args(scene, out, "--iterations", ITERATIONS))
    assert done.returncode == 0, done.stderr[-3000:]
    return done, out, json.loads((out / "metrics.json").read_text())


def view_names(held_out) -> list[str]:
    return [Path(p).stem for p in held_out.file_paths]


def as_uint8(image) -> np.ndarray:
    return (np.clip(np.asarray(image), 0, 1) * 255 + 0.5).astype(np.uint8)


# --- course nerf train ---------------------------------------------------------------------


def test_train_writes_the_checkpoint_the_metrics_the_renders_and_the_orbit(trained, held_out):
    done, out, metrics = trained
    assert f"trained {ITERATIONS} steps" in done.stdout
    assert (out / CHECKPOINT).is_file()
    assert list(out.rglob("*.tmp")) == []
    for key in ("test_psnr", "test_ssim", "iterations", "seconds", "preset", "curve"):
        assert key in metrics, key
    assert metrics["preset"] == "tiny" and metrics["iterations"] == ITERATIONS
    assert metrics["implementation"] == "solutions"
    assert math.isfinite(metrics["seconds"]) and metrics["seconds"] > 0
    assert 0 < metrics["test_ssim"] <= 1
    # The PSNR-against-time curve: from the untrained network at step 0 to the last step.
    curve = metrics["curve"]
    for point in curve:
        assert set(point) == {"seconds", "step", "psnr"} and math.isfinite(point["psnr"])
    assert curve[0]["step"] == 0 and curve[0]["seconds"] == 0
    assert curve[-1]["step"] == ITERATIONS and curve[-1]["seconds"] == metrics["seconds"]
    assert [p["step"] for p in curve] == sorted(p["step"] for p in curve)
    assert [p["seconds"] for p in curve] == sorted(p["seconds"] for p in curve)
    # Every test view: prediction | truth | depth, each of the image's size.
    names = view_names(held_out)
    assert sorted(p.name for p in (out / "test").glob("*.png")) == sorted(f"{n}.png" for n in names)
    for k, name in enumerate(names):
        row = iio.imread(out / "test" / f"{name}.png")
        assert row.shape == (SIZE, 3 * SIZE, 3)
        truth = held_out.images[k].numpy()
        assert np.abs(row[:, SIZE : 2 * SIZE].astype(int) - as_uint8(truth)).max() <= 1
        # The left panel is the prediction the PSNR was measured on (8-bit rounding moves
        # the PSNR by < 1e-3 dB at these errors).
        assert image_psnr(row[:, :SIZE] / 255.0, truth) == pytest.approx(
            metrics["test_psnr_per_view"][k], abs=0.01
        )
    assert np.mean(metrics["test_psnr_per_view"]) == pytest.approx(metrics["test_psnr"])
    frames = iio.imread(out / "orbit.gif", index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 10 and frames.shape[1:3] == (SIZE, SIZE)


def test_training_learns_more_than_a_white_image(trained, held_out):
    _, _, metrics = trained
    white = np.mean([image_psnr(torch.ones_like(im), im) for im in held_out.images])
    # White is the background: 9.6 dB on these views. Forty tiny steps reach 10.8 to
    # 11.0 dB (seeds 0 to 3); the untrained network, grey, is at 7.3 dB.
    assert math.isfinite(metrics["test_psnr"])
    assert metrics["test_psnr"] > white + 0.5, (metrics["test_psnr"], white)
    assert metrics["curve"][-1]["psnr"] > metrics["curve"][0]["psnr"] + 2


def test_resume_continues_from_the_checkpoint(trained, scene, tmp_path):
    _, first_out, first = trained
    out = tmp_path / "out"
    shutil.copytree(first_out, out)
    done = course(*train_args(scene, out, "--iterations", 2 * ITERATIONS, "--resume"))
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"trained {2 * ITERATIONS} steps" in done.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["iterations"] == 2 * ITERATIONS
    assert load_checkpoint(out / CHECKPOINT, "cpu")["step"] == 2 * ITERATIONS
    # The curve goes on where it stopped: the first run's points, then later ones.
    curve = metrics["curve"]
    assert curve[: len(first["curve"])] == first["curve"]
    added = curve[len(first["curve"]) :]
    assert added and all(p["step"] > ITERATIONS for p in added)
    assert all(p["seconds"] > first["seconds"] for p in added)
    assert metrics["seconds"] > first["seconds"]
    # ... from the trained weights: a fresh network starts 3.5 dB lower and climbs slowly.
    assert min(p["psnr"] for p in added) > first["curve"][0]["psnr"] + 2
    assert list(out.rglob("*.tmp")) == []


# --- course nerf render --------------------------------------------------------------------


def test_render_of_the_checkpoint_gives_the_trained_scores(trained, held_out, tmp_path):
    _, out, metrics = trained
    rendered = tmp_path / "render"
    done = course("nerf", "render", "--checkpoint", out / CHECKPOINT, "--out", rendered,
                  "--orbit", "--solutions")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    again = json.loads((rendered / "metrics.json").read_text())
    # Rendering is deterministic (no perturbation): the same numbers to float rounding.
    assert again["test_psnr"] == pytest.approx(metrics["test_psnr"], abs=1e-4)
    assert again["test_ssim"] == pytest.approx(metrics["test_ssim"], abs=1e-5)
    for name in view_names(held_out):
        row = iio.imread(rendered / "test" / f"{name}.png")
        trained_row = iio.imread(out / "test" / f"{name}.png")
        assert np.abs(row.astype(int) - trained_row.astype(int)).max() <= 1, name
    frames = iio.imread(rendered / "orbit.gif", index=None)
    assert frames.shape[0] >= 10 and frames.shape[1:3] == (SIZE, SIZE)


def test_render_without_orbit_reads_another_copy_of_the_data(trained, tmp_path):
    _, out, metrics = trained
    copy = write_small_scene(tmp_path / "copy")
    rendered = tmp_path / "render"
    done = course("nerf", "render", "--checkpoint", out / CHECKPOINT, "--out", rendered,
                  "--data", copy, "--solutions")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert not (rendered / "orbit.gif").exists()
    again = json.loads((rendered / "metrics.json").read_text())
    assert again["test_psnr"] == pytest.approx(metrics["test_psnr"], abs=1e-4)


def test_the_occupancy_grid_travels_in_the_checkpoint(scene, tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_IMPL", "solutions")
    options = TrainOptions(
        data=scene, out=tmp_path / "out", preset="tiny", iterations=32, downscale=DOWNSCALE,
        device="cpu", progress=False, orbit=False,
        overrides={"occupancy_grid": True, "grid_resolution": 16},
    )  # fmt: skip
    metrics = train(options)
    occupancy = metrics["occupancy"]
    assert 0 < occupancy["occupied_fraction"] < 1
    assert 0 < occupancy["samples_evaluated_fraction"] <= 1
    state = load_checkpoint(tmp_path / "out" / CHECKPOINT, "cpu")
    _, _, _, grid = models_from_checkpoint(state, "cpu")
    assert grid is not None and grid.occupied_fraction() == occupancy["occupied_fraction"]
    again = render(tmp_path / "out" / CHECKPOINT, tmp_path / "render", progress=False)
    assert again["test_psnr"] == pytest.approx(metrics["test_psnr"], abs=1e-4)


# --- bad input -----------------------------------------------------------------------------


def test_the_stubs_stop_at_get_rays_and_suggest_the_reference(scene, tmp_path):
    out = tmp_path / "out"
    done = course_process(
        "nerf", "train", "--data", str(scene), "--out", str(out), "--preset", "tiny"
    )
    assert done.returncode == 2
    line = Run(done.returncode, done.stdout, done.stderr).error_line()
    assert "get_rays" in line and "not implemented" in line and "--solutions" in line, line
    assert "course/nerf/rays.py" in line
    assert not out.exists()


BAD_TRAIN = {
    "missing data folder": (lambda s, t: ["--data", t / "nowhere"], "nowhere"),
    "no transforms_train.json": (lambda s, t: ["--data", no_train_split(s, t)],
                                 "transforms_train.json does not exist"),
    "unknown preset": (lambda s, t: ["--data", s, "--preset", "huge"], "invalid choice: 'huge'"),
    "zero minutes": (lambda s, t: ["--data", s, "--max-minutes", "0"], "--max-minutes"),
    "negative minutes": (lambda s, t: ["--data", s, "--max-minutes", "-1"], "--max-minutes"),
    "zero downscale": (lambda s, t: ["--data", s, "--downscale", "0"], "--downscale"),
    "negative iterations": (lambda s, t: ["--data", s, "--iterations", "-5"], "--iterations"),
}  # fmt: skip


def no_train_split(scene: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "no_train"
    folder.mkdir()
    shutil.copy(scene / "transforms_test.json", folder)
    shutil.copytree(scene / "test", folder / "test")
    return folder


@pytest.mark.parametrize("case", list(BAD_TRAIN))
def test_bad_training_input_is_a_one_line_error_and_writes_nothing(case, scene, tmp_path):
    arguments, expected = BAD_TRAIN[case]
    out = tmp_path / "out"
    extra = arguments(scene, tmp_path)
    preset = [] if "--preset" in extra else ["--preset", "tiny"]
    size = [] if "--downscale" in extra else ["--downscale", DOWNSCALE]  # quick if it runs
    done = course("nerf", "train", "--out", out, *preset, *size, *extra, "--solutions")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    # argparse prints its usage first; every other error is one line.
    line = done.stderr.strip().splitlines()[-1] if case == "unknown preset" else done.error_line()
    assert expected in line, line
    assert not out.exists()


def write_garbage(path: Path) -> None:
    path.write_bytes(bytes(range(256)) * 8)


def write_foreign(path: Path) -> None:
    torch.save({"weights": torch.zeros(3)}, path)  # a torch file, not a NeRF checkpoint


@pytest.mark.parametrize(
    ("write", "expected"),
    [(None, "no such checkpoint"), (write_garbage, "not a NeRF checkpoint"),
     (write_foreign, "not a NeRF checkpoint")],
    ids=["missing", "garbage bytes", "foreign torch file"],
)  # fmt: skip
def test_a_bad_checkpoint_is_a_one_line_error(write, expected, tmp_path):
    checkpoint = tmp_path / "model.pt"
    if write is not None:
        write(checkpoint)
    out = tmp_path / "render"
    done = course("nerf", "render", "--checkpoint", checkpoint, "--out", out, "--solutions")
    assert done.returncode == 2
    line = done.error_line()
    assert expected in line and "model.pt" in line, line
    assert not out.exists()


def test_resuming_with_another_preset_is_a_one_line_error(trained, scene, tmp_path):
    _, first_out, _ = trained
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(first_out / CHECKPOINT, out / CHECKPOINT)
    done = course("nerf", "train", "--data", scene, "--out", out, "--preset", "cpu",
                  "--iterations", "1", "--resume", "--solutions")  # fmt: skip
    assert done.returncode == 2
    line = done.error_line()
    assert "tiny" in line and "cpu" in line, line
    # The checkpoint is left as it was.
    assert load_checkpoint(out / CHECKPOINT, "cpu")["step"] == ITERATIONS


def as_scnerf_checkpoint(path: Path) -> None:
    """The checkpoint at ``path`` relabelled as the self-calibrating trainer's."""
    state = torch.load(path, weights_only=False)
    torch.save({**state, "trainer": "scnerf"}, path)


def other_scene(scene: Path, tmp_path: Path) -> Path:
    """Another dataset: the small scene with its training views in another order."""
    folder = tmp_path / "other"
    shutil.copytree(scene, folder)
    transforms = json.loads((folder / "transforms_train.json").read_text())
    transforms["frames"] = transforms["frames"][::-1]
    (folder / "transforms_train.json").write_text(json.dumps(transforms))
    return folder


def another_trainer(scene: Path, tmp_path: Path, checkpoint: Path) -> list:
    as_scnerf_checkpoint(checkpoint)
    return ["--data", scene]


RESUME_REFUSALS = {
    "another dataset": (lambda s, t, c: ["--data", other_scene(s, t)], "another dataset"),
    "another downscale": (lambda s, t, c: ["--data", s, "--downscale", 2 * DOWNSCALE],
                          f"--downscale {DOWNSCALE}, not {2 * DOWNSCALE}"),
    "another trainer": (another_trainer, "course scnerf train, not course nerf train"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(RESUME_REFUSALS))
def test_resuming_another_run_is_refused_in_one_line_and_keeps_its_checkpoint(
    case, trained, scene, tmp_path
):
    _, first_out, _ = trained
    out = tmp_path / "out"
    out.mkdir()
    checkpoint = out / CHECKPOINT
    shutil.copy(first_out / CHECKPOINT, checkpoint)
    arguments, expected = RESUME_REFUSALS[case]
    extra = arguments(scene, tmp_path, checkpoint)
    size = [] if "--downscale" in extra else ["--downscale", DOWNSCALE]
    before = checkpoint.read_bytes()
    done = course("nerf", "train", "--out", out, "--preset", "tiny", *size, *extra,
                  "--iterations", "1", "--resume", "--solutions")  # fmt: skip
    assert done.returncode == 2
    line = done.error_line()
    assert expected in line and str(checkpoint) in line, line
    assert checkpoint.read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == [CHECKPOINT]


def test_a_resumed_run_is_the_run_it_continues(scene, tmp_path, monkeypatch):
    # Interrupted at step 12 of 20 and resumed, a run ends with the weights of the run that
    # went straight through: the checkpoint holds the step, the optimiser and the
    # generator's state, and the learning rate is the step's.
    from course.engine import nerf_train

    monkeypatch.setenv("COURSE_IMPL", "solutions")
    straight = tmp_path / "straight"
    train(guard_options(scene, straight, checkpoint_every_s=60.0))
    real_step = nerf_train.NeRFMethod.step

    def interrupted(self, step, fraction):
        if step == 12:
            raise KeyboardInterrupt  # Ctrl-C
        return real_step(self, step, fraction)

    resumed = tmp_path / "resumed"
    with monkeypatch.context() as patch:
        patch.setattr(nerf_train.NeRFMethod, "step", interrupted)
        with pytest.raises(KeyboardInterrupt):
            train(guard_options(scene, resumed))
    state = load_checkpoint(resumed / CHECKPOINT, "cpu")
    assert state["step"] == 12 and "generator" in state
    train(guard_options(scene, resumed, resume=True, checkpoint_every_s=60.0))
    one = load_checkpoint(straight / CHECKPOINT, "cpu")
    two = load_checkpoint(resumed / CHECKPOINT, "cpu")
    assert one["step"] == two["step"] == 20
    assert torch.equal(one["generator"], two["generator"])
    for name, value in one["coarse"].items():
        torch.testing.assert_close(two["coarse"][name], value, rtol=0, atol=0, msg=name)


# --- the guards ----------------------------------------------------------------------------


class NaNGradient(torch.autograd.Function):
    """The identity, whose gradient is NaN."""

    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, grad):
        return grad * math.nan


def failing_network(step: int, failure: str) -> type:
    """The reference NeRF that fails from training step ``step`` (1-based) on: its output
    turns NaN (``"output"``), or its gradients do (``"gradient"``, once: Adam then makes
    the weights NaN while the loss was still finite). A step is counted at its coarse
    pass (the tiny preset renders the fine pass with the same network)."""
    n_coarse = PRESETS["tiny"].n_coarse

    class Failing(NeRF):
        steps = 0

        def forward(self, x, d):
            rgb, sigma = super().forward(x, d)
            if self.training and x.shape[-2] == n_coarse:
                type(self).steps += 1
            if type(self).steps < step:
                return rgb, sigma
            if failure == "output":
                return rgb * math.nan, sigma * math.nan
            if type(self).steps == step:
                return rgb, NaNGradient.apply(sigma)
            return rgb, sigma

    return Failing


def guard_options(scene, out, **changes) -> TrainOptions:
    options = {
        "data": scene, "out": out, "preset": "tiny", "iterations": 20, "downscale": DOWNSCALE,
        "device": "cpu", "progress": False, "evaluate": False, "checkpoint_every_s": 0.0,
    }  # fmt: skip
    return TrainOptions(**{**options, **changes})


def assert_finite_checkpoint(path: Path, step: int) -> None:
    state = load_checkpoint(path, "cpu")
    assert state["step"] == step
    _, coarse, fine, _ = models_from_checkpoint(state, "cpu")
    for model in (coarse, fine):
        if model is not None:
            for name, p in model.named_parameters():
                assert bool(torch.isfinite(p).all()), name
    for moments in state["optimizer"]["state"].values():
        for value in moments.values():
            assert bool(torch.isfinite(torch.as_tensor(value)).all())
    rgb, sigma = coarse(torch.zeros(4, 3), torch.ones(4, 3))
    assert bool(torch.isfinite(rgb).all() and torch.isfinite(sigma).all())


def test_a_nan_output_stops_training_and_keeps_the_last_good_checkpoint(scene, tmp_path,
                                                                        monkeypatch):  # fmt: skip
    monkeypatch.setenv("COURSE_IMPL", "solutions")
    out = tmp_path / "out"
    with pytest.raises(TrainingError) as caught:
        train(guard_options(scene, out, network=failing_network(6, "output")))
    message = str(caught.value)
    # Steps 0 to 4 went well and were checkpointed; step 5 (the sixth) gave NaN.
    assert message.startswith("training diverged at step 5"), message
    assert str(out / CHECKPOINT) in message and "\n" not in message
    assert_finite_checkpoint(out / CHECKPOINT, 5)
    assert not (out / "metrics.json").exists()
    assert list(out.glob("*.tmp")) == []


@pytest.mark.parametrize(
    ("iterations", "curve_every_s"),
    [(20, 15.0), (20, 0.0), (6, 15.0)],
    ids=["mid-run", "mid-run, a curve point every step", "last step"],
)
def test_weights_that_turn_nan_are_never_checkpointed(iterations, curve_every_s, scene, tmp_path,
                                                       monkeypatch):  # fmt: skip
    monkeypatch.setenv("COURSE_IMPL", "solutions")
    out = tmp_path / "out"
    options = guard_options(scene, out, iterations=iterations, curve_every_s=curve_every_s,
                            network=failing_network(6, "gradient"))  # fmt: skip
    with pytest.raises(TrainingError) as caught:
        train(options)
    # The sixth step's loss was finite, its update made the weights NaN: mid-run, the
    # seventh step's loss (or the curve point after the sixth) is NaN; on the last step,
    # the final check finds them. Either way it is step 6 that diverged.
    message = str(caught.value)
    assert message.startswith("training diverged at step 6"), message
    assert_finite_checkpoint(out / CHECKPOINT, 5)
    assert not (out / "metrics.json").exists()


class NoDensity(NeRF):
    """Predicts density 0 everywhere: every ray renders the white background."""

    def forward(self, x, d):
        rgb, sigma = super().forward(x, d)
        return rgb, sigma * 0


@pytest.mark.parametrize(
    ("iterations", "stopped_at"),
    [(600, 500), (2000, 501)],
    ids=["after 500 steps", "after a quarter of the budget"],
)
def test_a_collapse_stops_training(iterations, stopped_at, scene, tmp_path, monkeypatch):
    monkeypatch.setenv("COURSE_IMPL", "solutions")
    options = guard_options(
        scene, tmp_path / "out", iterations=iterations, network=NoDensity,
        checkpoint_every_s=60.0, overrides={"n_coarse": 4, "n_fine": 0},
    )  # fmt: skip
    with pytest.raises(TrainingError) as caught:
        train(options)
    message = str(caught.value)
    assert message.startswith(f"training collapsed: after {stopped_at} steps"), message
    # The baseline it names is a constant colour's PSNR on the training pixels.
    target = load_blender(scene, "train", downscale=DOWNSCALE).images.reshape(-1, 3)
    baseline = psnr(torch.mean((target - target.mean(0)) ** 2))
    named = float(re.search(r"a constant colour \(([-\d.]+) dB\)", message).group(1))
    assert named == pytest.approx(baseline, abs=0.01)
    assert "--seed" in message
    # The first checkpoint comes a few steps in (then one a minute): it is the one named.
    checkpoint = tmp_path / "out" / CHECKPOINT
    assert "the checkpoint on disk is the last good one (step " in message, message
    assert message.endswith(str(checkpoint)), message
    assert 0 < load_checkpoint(checkpoint, "cpu")["step"] < stopped_at


# --- checkpoints and orbit poses ----------------------------------------------------------


def test_a_failed_save_keeps_the_previous_checkpoint_and_leaves_no_temporary(tmp_path):
    path = tmp_path / CHECKPOINT
    keys = dict.fromkeys(CHECKPOINT_KEYS)  # what load_checkpoint requires of a checkpoint
    save_checkpoint(path, {**keys, "step": 1, "weights": torch.ones(3)})
    save_checkpoint(path, {**keys, "step": 2, "weights": torch.full((3,), 2.0)})
    assert load_checkpoint(path, "cpu")["step"] == 2
    with pytest.raises((AttributeError, TypeError, pickle.PicklingError)):
        save_checkpoint(path, {**keys, "step": 3, "unsaveable": lambda: None})
    assert load_checkpoint(path, "cpu")["step"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT]


@pytest.mark.parametrize("shift", [(0.0, 0.0, 0.0), (1.5, -2.0, 0.7)], ids=["origin", "moved"])
def test_orbit_poses_circle_the_scene_and_look_at_its_centre(shift):
    c2w = load_blender(NERF_SCENE_DIR, "train").c2w.clone()
    shift = torch.tensor(shift)
    c2w[:, :3, 3] += shift  # the bundled cameras look at the origin: now at ``shift``
    offsets = c2w[:, :3, 3] - shift
    radius = float(offsets.norm(dim=1).mean())
    elevation = float(torch.asin(offsets[:, 2] / offsets.norm(dim=1)).mean())
    poses = orbit_poses(c2w, 12)
    assert poses.shape == (12, 4, 4)
    assert torch.equal(poses[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(12, 4))
    rotations, eyes = poses[:, :3, :3], poses[:, :3, 3]
    eye3 = torch.eye(3).expand(12, 3, 3)
    torch.testing.assert_close(rotations.transpose(1, 2) @ rotations, eye3, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rotations), torch.ones(12), atol=1e-5, rtol=0)
    towards = eyes - shift
    torch.testing.assert_close(towards.norm(dim=1), torch.full((12,), radius), atol=1e-4, rtol=0)
    # Each camera's -z axis points at the centre; its +y (up in the image) is upwards.
    looking = -rotations[:, :, 2]
    torch.testing.assert_close(looking, -towards / towards.norm(dim=1, keepdim=True), atol=1e-5,
                               rtol=0)  # fmt: skip
    assert bool((rotations[:, 2, 1] > 0).all())
    # One circle at the cameras' mean elevation, evenly spaced in azimuth.
    heights = torch.asin(towards[:, 2] / towards.norm(dim=1))
    torch.testing.assert_close(heights, torch.full((12,), elevation), atol=1e-5, rtol=0)
    azimuths = torch.atan2(towards[:, 1], towards[:, 0])
    steps = torch.remainder(azimuths.roll(-1) - azimuths, 2 * math.pi)
    torch.testing.assert_close(steps, torch.full((12,), 2 * math.pi / 12), atol=1e-5, rtol=0)
    centre, _ = scene_cube(c2w, 6.0)
    torch.testing.assert_close(centre, shift, atol=1e-5, rtol=0)
