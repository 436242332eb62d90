"""Bad input to every command: one line on stderr, exit status 2, before any work.

Each case runs ``course.cli.main`` in this process on a small Blender scene (a few views
of the bundled one) and checks the exit status, that the message is one line naming what
is wrong, and that the dataset folder is unchanged. Every training run is given
``--preset tiny --iterations 1`` so that a check that is missing costs seconds, not the
default budget. Also here: the options machinery (``course.options``), the
readers' checks behind the commands (rigid poses, images of every kind converted to
RGBA) and the correspondences' cache.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from course.cli import main
from course.commands.checks import SSIM_MIN_SIDE
from course.data.blender import BlenderFormatError, check_blender, load_blender
from data_synthetic import NERF_SCENE_DIR

FRAMES = {"train": 3, "test": 2}
TINY = ("--preset", "tiny", "--iterations", "1")


def write_scene(root: Path, frames=FRAMES) -> Path:
    """A Blender folder with a few views of each split of the bundled scene (100 x 100)."""
    for split, count in frames.items():
        transforms = json.loads((NERF_SCENE_DIR / f"transforms_{split}.json").read_text())
        chosen = transforms["frames"][:: len(transforms["frames"]) // count][:count]
        transforms["frames"] = chosen
        (root / split).mkdir(parents=True)
        for frame in chosen:
            image = Path(frame["file_path"] + ".png")
            shutil.copy(NERF_SCENE_DIR / image, root / image)
        (root / f"transforms_{split}.json").write_text(json.dumps(transforms, indent=2))
    return root


def folder_state(folder: Path) -> dict[str, bytes | None]:
    return {
        p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None)
        for p in sorted(folder.rglob("*"))
    }


@pytest.fixture
def scene(tmp_path) -> Path:
    return write_scene(tmp_path / "scene")


@dataclass
class Run:
    code: int
    out: str
    err: str

    def line(self) -> str:
        """The one line of a refusal."""
        assert self.code == 2, (self.code, self.err)
        assert "Traceback" not in self.err, self.err
        lines = self.err.strip().splitlines()
        assert len(lines) == 1, self.err
        return lines[0]


@pytest.fixture
def course(monkeypatch, capsys):
    """``course ARGS`` in this process with the reference; COURSE_IMPL restored after."""
    monkeypatch.setenv("COURSE_IMPL", "solutions")

    def run(*args) -> Run:
        code = main([str(a) for a in args])
        captured = capsys.readouterr()
        return Run(code, captured.out, captured.err)

    return run


# --- the data folder is never written ------------------------------------------------------


@pytest.mark.parametrize("where", ["is", "lies inside", "holds"])
@pytest.mark.parametrize("command", ["nerf", "scnerf"])
def test_a_trainer_never_writes_into_its_dataset(command, where, scene, course):
    out = {"is": scene, "lies inside": scene / "run", "holds": scene.parent}[where]
    before = folder_state(scene)
    line = course(command, "train", "--data", scene, "--out", out, *TINY).line()
    assert line == (
        f"course {command}: --out {out} {where} the dataset folder {scene}, which is never "
        "written: give an output folder beside it"
    )
    assert folder_state(scene) == before


def test_a_trainer_sees_through_links_to_its_dataset(scene, tmp_path, course):
    link = tmp_path / "link"
    link.symlink_to(scene)
    before = folder_state(scene)
    line = course("nerf", "train", "--data", scene, "--out", link, *TINY).line()
    assert f"--out {link} is the dataset folder {scene}" in line
    assert folder_state(scene) == before


def fake_checkpoint(path: Path, data: Path) -> Path:
    import torch

    from course.engine.nerf_train import CHECKPOINT_KEYS

    torch.save({**dict.fromkeys(CHECKPOINT_KEYS), "data": str(data)}, path)
    return path


@pytest.mark.parametrize("given", [True, False], ids=["--data", "the checkpoint's data"])
def test_render_never_writes_into_its_dataset(given, scene, tmp_path, course):
    checkpoint = fake_checkpoint(tmp_path / "model.pt", scene)
    before = folder_state(scene)
    data = ["--data", scene] if given else []
    line = course("nerf", "render", "--checkpoint", checkpoint, "--out", scene, *data).line()
    assert f"--out {scene} is the dataset folder {scene}" in line
    assert folder_state(scene) == before


# --- the output folder -------------------------------------------------------------------


EMPTY_OUT = {
    "nerf train": lambda scene, tmp: ["nerf", "train", "--data", scene, *TINY],
    "scnerf train": lambda scene, tmp: ["scnerf", "train", "--data", scene, *TINY],
    "nerf render": lambda scene, tmp: [
        "nerf", "render", "--checkpoint", fake_checkpoint(tmp / "m.pt", scene)
    ],
    "sfm": lambda scene, tmp: ["sfm", scene],
    "figures": lambda scene, tmp: ["figures"],
    "data": lambda scene, tmp: ["data"],
}  # fmt: skip


@pytest.mark.parametrize("command", list(EMPTY_OUT))
def test_an_empty_out_is_refused(command, scene, tmp_path, course, monkeypatch):
    work = tmp_path / "work"  # the current folder, which an empty --out would mean
    work.mkdir()
    monkeypatch.chdir(work)
    line = course(*EMPTY_OUT[command](scene, tmp_path), "--out", "").line()
    name = command.split()[0]
    assert line == (
        f"course {name}: --out is empty: give a path (an empty one would mean the current folder)"
    )
    assert list(work.iterdir()) == []


@pytest.mark.parametrize("command", ["nerf", "scnerf"])
def test_an_out_that_cannot_be_made_is_refused_before_training(command, scene, tmp_path, course):
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = course(command, "train", "--data", scene, "--out", blocker / "out", *TINY).line()
    assert (
        line
        == f"course {command}: --out {blocker / 'out'} cannot be made: {blocker} is not a folder"
    )
    line = course(command, "train", "--data", scene, "--out", blocker, *TINY).line()
    assert line == f"course {command}: --out {blocker} is a file, not a folder"
    assert blocker.read_text() == ""


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
@pytest.mark.parametrize("inside", [False, True], ids=["OUT read-only", "OUT's parent read-only"])
def test_a_read_only_out_is_refused_before_training(inside, scene, tmp_path, course):
    locked = tmp_path / "locked"
    locked.mkdir()
    out = locked / "run" if inside else locked
    locked.chmod(0o500)
    try:
        line = course("nerf", "train", "--data", scene, "--out", out, *TINY).line()
    finally:
        locked.chmod(0o700)
    assert line.startswith(f"course nerf: --out {out}: cannot write into {locked}/ (")
    assert list(locked.iterdir()) == []


@pytest.mark.parametrize("command", ["nerf", "scnerf"])
def test_an_unwritable_out_is_refused_before_training_even_as_root(
    command, scene, tmp_path, course, monkeypatch
):
    """The same refusal where permissions cannot show it (root writes anywhere): the
    folder's file system refuses writes, as a read-only mount or a full disk does."""
    import tempfile

    locked = tmp_path / "locked"
    locked.mkdir()
    real = tempfile.TemporaryFile

    def refuse(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == locked:
            raise OSError(30, "Read-only file system")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    out = locked / "run"
    line = course(command, "train", "--data", scene, "--out", out, *TINY).line()
    assert line == (
        f"course {command}: --out {out}: cannot write into {locked}/ (Read-only file system)"
    )
    assert list(locked.iterdir()) == []


def test_the_write_check_leaves_nothing_behind(tmp_path):
    from course.commands.checks import writable_folder

    writable_folder(tmp_path / "new" / "run")
    writable_folder(tmp_path)
    assert list(tmp_path.iterdir()) == []


# --- the options' own checks ---------------------------------------------------------------


OPTION_CASES = {
    "scnerf --iterations 0": (
        ["scnerf", "train", "--preset", "tiny", "--iterations", "0"],
        "course scnerf: --iterations must be at least 1, got 0",
    ),
    "nerf --iterations 0": (
        ["nerf", "train", "--preset", "tiny", "--iterations", "0"],
        "course nerf: --iterations must be at least 1, got 0",
    ),
    "scnerf --max-minutes 0": (
        ["scnerf", "train", *TINY, "--max-minutes", "0"],
        "course scnerf: --max-minutes must be finite and > 0, got 0",
    ),
    "nerf --max-minutes nan": (
        ["nerf", "train", *TINY, "--max-minutes", "nan"],
        "course nerf: --max-minutes must be finite and > 0, got nan",
    ),
    "nerf --downscale 0": (
        ["nerf", "train", *TINY, "--downscale", "0"],
        "course nerf: --downscale must be at least 1, got 0",
    ),
    "scnerf --schedule": (
        ["scnerf", "train", *TINY, "--schedule", "0.1,2,0.3"],
        "course scnerf: --schedule needs three fractions in [0, 1), got 0.1,2,0.3",
    ),
    "scnerf --stages": (
        ["scnerf", "train", *TINY, "--stages", "camera,lens"],
        "course scnerf: --stages has unknown stage(s) ['lens']; choose from camera, "
        "distortion, prd or none",
    ),
}


@pytest.mark.parametrize("case", list(OPTION_CASES))
def test_a_bad_option_is_refused_by_name(case, scene, tmp_path, course):
    arguments, expected = OPTION_CASES[case]
    before = folder_state(scene)
    out = tmp_path / "out"
    line = course(*arguments, "--data", scene, "--out", out).line()
    assert line == expected
    assert not out.exists() and folder_state(scene) == before


def test_sfm_thresholds_are_checked_by_name(tmp_path, course):
    from data_synthetic import BUNDLED_DIR

    out = tmp_path / "out"
    line = course("sfm", BUNDLED_DIR, "--out", out, "--ratio", "1.5").line()
    assert line == "course sfm: --ratio must be in (0, 1], got 1.5"
    line = course("sfm", BUNDLED_DIR, "--out", out, "--max-features", "-1").line()
    assert line == "course sfm: --max-features must be an integer >= 0, got -1"
    line = course("sfm", BUNDLED_DIR, "--out", out, "--min-angle", "0").line()
    assert line == "course sfm: --min-angle must be finite and > 0, got 0"
    assert not out.exists()


def test_the_library_refuses_what_the_command_line_refuses(scene, tmp_path):
    from course.engine.nerf_train import TrainOptions
    from course.engine.scnerf_train import SCTrainOptions
    from course.engine.sfm_command import SfMOptions

    with pytest.raises(ValueError, match=r"^iterations must be at least 1, got 0$"):
        SCTrainOptions(data=scene, out=tmp_path, iterations=0)
    with pytest.raises(ValueError, match=r"^preset must be one of tiny, cpu, paper, got 'huge'$"):
        TrainOptions(data=scene, out=tmp_path, preset="huge")
    with pytest.raises(ValueError, match=r"^ratio must be in \(0, 1\], got 2$"):
        SfMOptions(ratio=2.0)


def test_the_preset_choices_are_the_presets():
    from course.commands.nerf import COMMAND
    from course.engine.nerf_config import PRESETS
    from course.engine.nerf_options import TrainOptions
    from course.engine.scnerf_options import SCTrainOptions

    for options in (TrainOptions, SCTrainOptions):
        field = options.__dataclass_fields__["preset"]
        assert field.metadata["choices"] == tuple(PRESETS)
    assert COMMAND.subcommands[0].options is TrainOptions


def test_the_sfm_contrast_threshold_is_the_matchers():
    from course.data.features import CONTRAST_THRESHOLD
    from course.engine.sfm_options import SfMOptions

    assert SfMOptions().contrast_threshold == CONTRAST_THRESHOLD


# --- the dataset, checked before training --------------------------------------------------


def test_ssim_needs_the_window_the_check_names():
    from course.provided.metrics import ssim

    rng = np.random.default_rng(0)
    image = rng.random((SSIM_MIN_SIDE, SSIM_MIN_SIDE + 5, 3))
    assert np.isfinite(ssim(image, image))
    with pytest.raises(ValueError):
        ssim(image[:-1], image[:-1])


def test_a_downscale_too_small_for_ssim_is_refused_before_training(scene, tmp_path, course):
    before = folder_state(scene)
    out = tmp_path / "out"
    line = course("nerf", "train", "--data", scene, "--out", out, *TINY, "--downscale", 16).line()
    assert line == (
        f"course nerf: --downscale 16 leaves {scene}'s test images 6x6 px, smaller than "
        f"the {SSIM_MIN_SIDE} x {SSIM_MIN_SIDE} window of the SSIM they are scored with: "
        "give a smaller --downscale"
    )
    assert not out.exists() and folder_state(scene) == before


def edit_frame(scene: Path, split: str, k: int, matrix) -> str:
    path = scene / f"transforms_{split}.json"
    data = json.loads(path.read_text())
    data["frames"][k]["transform_matrix"] = np.asarray(matrix).tolist()
    path.write_text(json.dumps(data))
    return data["frames"][k]["file_path"]


def rotation_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    pose[:3, 3] = [0.5, -4.0, 1.0]
    return pose


def scaled(pose):
    pose = pose.copy()
    pose[:3, :3] *= 2
    return pose


def reflected(pose):
    pose = pose.copy()
    pose[:3, 0] *= -1
    return pose


POSES = {
    "all zero": (lambda: np.zeros((4, 4)), "has an all-zero rotation part"),
    "scaled": (lambda: scaled(rotation_z(30)), "is not a rotation: R^T R differs"),
    "reflection": (lambda: reflected(rotation_z(30)), "is a reflection (determinant -1)"),
}


@pytest.mark.parametrize("case", list(POSES))
@pytest.mark.parametrize("command", ["nerf", "scnerf"])
def test_a_pose_that_is_not_rigid_names_the_file_and_frame(command, case, scene, tmp_path, course):
    matrix, expected = POSES[case]
    file_path = edit_frame(scene, "train", 1, matrix())
    before = folder_state(scene)
    out = tmp_path / "out"
    line = course(command, "train", "--data", scene, "--out", out, *TINY).line()
    assert line.startswith(
        f"course {command}: {scene / 'transforms_train.json'}: frame 1 ({file_path}): "
    ), line
    assert expected in line, line
    assert not out.exists() and folder_state(scene) == before


def test_a_pose_checked_by_the_reader_too(scene):
    edit_frame(scene, "test", 0, np.zeros((4, 4)))
    with pytest.raises(BlenderFormatError, match="frame 0 .*all-zero"):
        load_blender(scene, "test")
    edit_frame(scene, "test", 0, rotation_z(10) + 1e-5)  # JSON rounding passes
    assert check_blender(scene, "test").width == 100


def write_ground_truth(scene: Path, splits=("train", "test"), drop: int = 0) -> Path:
    frames = []
    for split in splits:
        data = json.loads((scene / f"transforms_{split}.json").read_text())
        frames += [{**frame, "split": split} for frame in data["frames"]]
    frames = frames[drop:]
    truth = {"fl_x": 138.9, "w": 100, "h": 100, "k1": 0.0, "k2": 0.0, "frames": frames}
    path = scene / "ground_truth.json"
    path.write_text(json.dumps(truth))
    return path


def test_a_ground_truth_missing_frames_is_refused_before_training(scene, tmp_path, course):
    path = write_ground_truth(scene, drop=2)
    before = folder_state(scene)
    out = tmp_path / "out"
    line = course("scnerf", "train", "--data", scene, "--out", out, *TINY).line()
    assert line.startswith(f"course scnerf: {path}: no true pose for 2 of the 3 train images")
    assert "regenerate or remove it" in line
    assert not out.exists() and folder_state(scene) == before
    write_ground_truth(scene, splits=("train",))
    line = course("scnerf", "train", "--data", scene, "--out", out, *TINY).line()
    assert "no true pose for 2 of the 2 test images" in line


def test_a_ground_truth_that_does_not_read_is_refused_before_training(scene, tmp_path, course):
    (scene / "ground_truth.json").write_text("{")
    line = course("scnerf", "train", "--data", scene, "--out", tmp_path / "out", *TINY).line()
    assert f"{scene / 'ground_truth.json'}: not a self-calibration ground truth" in line


# --- the correspondences' cache ----------------------------------------------------------


def dummy_correspondences():
    from course.data.correspondences import Correspondences

    return Correspondences(
        idx_a=np.zeros(0, np.int64), idx_b=np.zeros(0, np.int64), p_a=np.zeros((0, 2)),
        p_b=np.zeros((0, 2)), pairs=np.zeros((0, 2), np.int64), keypoints=[0, 0, 0],
    )  # fmt: skip


@pytest.mark.parametrize(
    "content", [b"not a zip", b"PK\x03\x04broken", None], ids=["garbage", "broken zip", "no keys"]
)
def test_a_corrupt_correspondence_cache_is_found_again_with_a_warning(content, tmp_path,
                                                                      monkeypatch):  # fmt: skip
    from course.data import correspondences as matching

    cache = tmp_path / "correspondences.npz"
    if content is None:
        np.savez(cache, other=np.zeros(3))
    else:
        cache.write_bytes(content)
    found = []
    monkeypatch.setattr(matching, "find_correspondences", lambda *a, **k: dummy_correspondences())
    images, c2w = np.zeros((3, 8, 8, 3)), np.tile(np.eye(4), (3, 1, 1))
    matching.load_or_find(cache, images, c2w, warn=found.append)
    assert len(found) == 1 and found[0].startswith(f"{cache} cannot be read (")
    assert "found again" in found[0] and "\n" not in found[0]
    # The cache was replaced by a readable one, used from now on.
    monkeypatch.setattr(matching, "find_correspondences", None)
    again = matching.load_or_find(cache, images, c2w, warn=found.append)
    assert len(found) == 1 and len(again) == 0


def test_scnerf_train_recovers_from_a_corrupt_cache(scene, tmp_path, course, monkeypatch):
    from course.data import correspondences as matching

    out = tmp_path / "out"
    out.mkdir()
    (out / "correspondences.npz").write_bytes(b"truncated")
    monkeypatch.setattr(matching, "find_correspondences", lambda *a, **k: dummy_correspondences())
    done = course("scnerf", "train", "--data", scene, "--out", out, *TINY)
    assert done.code == 0, done.err
    warnings = [line for line in done.err.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == 1 and str(out / "correspondences.npz") in warnings[0]
    assert "BadZipFile" not in done.out and "Traceback" not in done.err
    assert (out / "camera.json").is_file()


# --- images of every kind, converted to RGBA ---------------------------------------------


def write_one_view(root: Path, name: str) -> Path:
    """A one-split folder whose three frames all show the image ``root/train/NAME``."""
    frames = []
    for k in range(3):
        pose = rotation_z(40 * k)
        frames.append({"file_path": f"train/{name}", "transform_matrix": pose.tolist()})
    data = {"camera_angle_x": 0.7, "near": 1.0, "far": 5.0, "frames": frames}
    (root / "transforms_train.json").write_text(json.dumps(data))
    return root / "train" / name


@pytest.fixture
def view(tmp_path):
    (tmp_path / "train").mkdir()
    return tmp_path


def test_a_palette_png_gets_its_transparency_as_alpha(view):
    from PIL import Image

    path = write_one_view(view, "palette.png")
    index = np.zeros((4, 4), np.uint8)
    index[0, 0] = 1
    image = Image.fromarray(index, "P")
    image.putpalette([255, 0, 0, 0, 0, 255])  # 0: red (transparent), 1: blue
    image.save(path, transparency=0)
    assert Image.open(path).mode == "P"
    data = load_blender(view, white_background=False)
    alpha = data.alphas[0].numpy()
    assert alpha[0, 0] == 1 and np.all(alpha.reshape(-1)[1:] == 0)
    assert data.images[0, 0, 0].tolist() == [0.0, 0.0, 1.0]
    assert data.images[0, 1, 1].tolist() == [0.0, 0.0, 0.0]  # transparent: the background


def test_a_cmyk_jpeg_is_converted_to_rgb_with_alpha_one(view):
    from PIL import Image

    path = write_one_view(view, "print.jpg")
    Image.new("CMYK", (16, 16), (0, 255, 255, 0)).save(path, quality=100)  # red
    assert Image.open(path).mode == "CMYK"
    data = load_blender(view, white_background=False)
    assert bool((data.alphas == 1).all())  # K (0 here) is not alpha
    red = data.images[0].reshape(-1, 3).mean(0).numpy()
    np.testing.assert_allclose(red, [1.0, 0.0, 0.0], atol=0.03)


def test_a_16_bit_png_is_scaled_to_one(view):
    import cv2

    path = write_one_view(view, "deep.png")
    rgba = np.zeros((4, 4, 4), np.uint16)
    rgba[..., 0] = 65535
    rgba[..., 1] = np.arange(16).reshape(4, 4) * 4369  # 0 ... 65535
    rgba[..., 3] = 65535
    rgba[0, 0, 3] = 32768
    cv2.imwrite(str(path), rgba[..., [2, 1, 0, 3]])  # OpenCV writes BGRA, 16 bits
    data = load_blender(view, white_background=False)
    alpha = data.alphas[0].numpy()
    np.testing.assert_allclose(alpha[0, 0], 0.5, atol=1 / 255)
    assert np.all(alpha.reshape(-1)[1:] == 1)
    colour = data.images[0].numpy() / np.maximum(alpha, 1e-9)[..., None]  # un-premultiplied
    np.testing.assert_allclose(colour[..., 0], 1.0, atol=1 / 255)
    np.testing.assert_allclose(colour[..., 1], rgba[..., 1] / 65535, atol=1 / 255)


def test_a_greyscale_image_is_still_refused(view):
    import cv2

    path = write_one_view(view, "grey.png")
    cv2.imwrite(str(path), np.full((4, 4), 40000, np.uint16))  # 16 bits, one channel
    with pytest.raises(BlenderFormatError, match="must be RGB or RGBA .*mode I;16"):
        load_blender(view)
    with pytest.raises(BlenderFormatError, match="must be RGB or RGBA"):
        check_blender(view)
