"""The figures of modules 9 to 11 and the cache of their trained NeRF.

They run in-process on the three NeRF modules only, with the ``tiny`` preset trained for a
few steps (``COURSE_NERF_PRESET``, ``COURSE_NERF_STEPS``) and a short ablation, so that
the whole file takes well under a minute.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib
import pytest

from course import figures, impl
from course.engine import nerf_config, nerf_train
from course.figures import m09_rays_encoding, nerf_model
from data_synthetic import NERF_SCENE_DIR

from .test_figures import sections_of

matplotlib.use("Agg")

NERF_MODULES = tuple(name for name in figures.MODULES if name[1:3] in ("09", "10", "11"))


@pytest.fixture
def nerf_only(monkeypatch):
    """The NeRF modules alone, a budget of a few steps, and a short ablation."""
    monkeypatch.setattr(figures, "MODULES", NERF_MODULES)
    monkeypatch.setenv(nerf_model.PRESET_VARIABLE, "tiny")
    monkeypatch.setenv(nerf_model.STEPS_VARIABLE, "20")
    monkeypatch.setattr(m09_rays_encoding, "ABLATION_STEPS", 30)


@pytest.fixture
def trainings(monkeypatch):
    """Counts the trainer's runs (it still trains)."""
    calls = []
    real = nerf_train.train

    def counted(options):
        calls.append(options)
        return real(options)

    monkeypatch.setattr(nerf_train, "train", counted)
    return calls


def test_the_nerf_modules_are_nine_to_eleven_in_this_order():
    assert NERF_MODULES == ("m09_rays_encoding", "m10_rendering", "m11_model")


def test_the_reference_renders_every_nerf_figure_and_a_second_run_reuses_the_model(
    nerf_only, trainings, monkeypatch, tmp_path, capsys
):
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 3
    assert len(trainings) == 1
    # A budget in steps, with the progress bar (its total known, so it shows the time left).
    (options,) = trainings
    assert (options.iterations, options.max_minutes, options.progress) == (20, None, True)
    metrics = json.loads((out / "nerf" / "metrics.json").read_text())
    assert metrics["iterations"] == 20
    expected = ["09_rays.png", "09_encoding.png", "09_ablation.png", "10_ray_weights.png",
                "11_training_curve.png", "11_test_views.png", "11_orbit.gif"]  # fmt: skip
    assert rendering.figures == expected
    for name in expected:
        assert (out / name).stat().st_size > 5_000, name
    assert (out / "11_orbit.gif").read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    html = (out / "index.html").read_text()
    report = (out / "REPORT.md").read_text()
    for name in expected:
        assert f'<img src="{name}"' in html and f"]({name})" in report, name
    sections = sections_of(report)
    model_section = sections["Module 11: the NeRF model, trained"]
    assert "trained by this run" in model_section
    assert "(tiny preset, 20 steps of training in " in model_section
    # The tiny preset has no expected quality: a note, if any, is the trainer's own.
    notes = [line for line in model_section.splitlines() if line.startswith("**Note**")]
    trainers = [nerf_model.quality_note(metrics, nerf_model.cache_key())]
    assert notes == (trainers if "note" in metrics else [])
    assert all(note.startswith("**Note** (the trainer of the NeRF): ") for note in notes)
    key = json.loads((out / "nerf" / nerf_model.CACHE).read_text())
    assert key == nerf_model.cache_key()
    assert key["implementation"] == "solutions" and key["preset"] == "tiny"
    assert key["steps"] == 20 and "max_minutes" not in key
    checkpoint = out / "nerf" / "checkpoint.pt"
    mtime = checkpoint.stat().st_mtime_ns

    # The second run loads it; were the tiny preset's 20 steps the expected budget, its
    # PSNR would be far below the floor: one line in the report and on the terminal.
    monkeypatch.setattr(nerf_model, "NERF_PRESET", "tiny")
    monkeypatch.setattr(nerf_model, "NERF_STEPS", 20)
    monkeypatch.setattr(nerf_model, "NERF_PSNR_FLOOR", 99.0)
    capsys.readouterr()
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 3
    assert len(trainings) == 1, "the second run trained again"
    assert checkpoint.stat().st_mtime_ns == mtime
    sections = sections_of((out / "REPORT.md").read_text())
    assert "loaded from the cache" in sections["Module 11: the NeRF model, trained"]
    assert "loaded from the cache" in sections["Module 10: sampling and volume rendering"]
    notes = [line for line in sections["Module 11: the NeRF model, trained"].splitlines()
             if line.startswith("**Note**")]  # fmt: skip
    assert len(notes) == 1 and "far below" in notes[0] and "after 20 steps" in notes[0]
    said = [line for line in capsys.readouterr().out.splitlines() if line.startswith("Note:")]
    assert said == [notes[0].replace("**", "")]

    # A run that stopped short of its steps is not reused: trained again.
    metrics_path = out / "nerf" / "metrics.json"
    short = json.loads(metrics_path.read_text())
    metrics_path.write_text(json.dumps({**short, "iterations": 12}))
    rendering = figures.render_all(out)
    assert len(trainings) == 2
    assert json.loads(metrics_path.read_text())["iterations"] == 20

    # Another budget is another model: trained again, into the same folder.
    monkeypatch.setenv(nerf_model.STEPS_VARIABLE, "15")
    rendering = figures.render_all(out)
    assert len(trainings) == 3
    assert trainings[-1].iterations == 15
    assert json.loads((out / "nerf" / nerf_model.CACHE).read_text())["steps"] == 15


def test_the_cache_key_follows_the_data_the_code_and_the_budget(monkeypatch, tmp_path):
    monkeypatch.delenv(nerf_model.PRESET_VARIABLE, raising=False)
    monkeypatch.delenv(nerf_model.STEPS_VARIABLE, raising=False)
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    key = nerf_model.cache_key()
    assert (key["preset"], key["steps"]) == (nerf_model.NERF_PRESET, nerf_model.NERF_STEPS)
    assert (nerf_model.NERF_PRESET, nerf_model.NERF_STEPS) == ("cpu", 3600)
    data = tmp_path / "scene"
    data.mkdir()
    for path in NERF_SCENE_DIR.glob("transforms_*.json"):
        shutil.copy(path, data / path.name)
    assert nerf_model.cache_key(data) == key
    train = data / "transforms_train.json"
    train.write_text(train.read_text().replace("0.", "0.0", 1))
    assert nerf_model.cache_key(data)["data"] != key["data"]
    monkeypatch.setenv(impl.ENV_VAR, "course")
    student = nerf_model.cache_key()
    assert student["implementation"] == "course" and student["code"] != key["code"]
    monkeypatch.setenv(nerf_model.STEPS_VARIABLE, " 250 ")
    assert nerf_model.cache_key()["steps"] == 250


def test_the_cache_key_hashes_the_trainers_files_where_they_are(monkeypatch):
    from course.data import blender
    from course.engine import loop, occupancy

    files = nerf_model.module_files(nerf_model.TRAINER_MODULES)
    for module in (nerf_train, nerf_config, occupancy, loop, blender):
        assert Path(module.__file__) in files, module.__name__
    assert all(path.is_file() and impl.ROOT / "course" in path.parents for path in files)
    assert nerf_model.cache_key()["trainer"] == nerf_model._hash_files(files)
    # A module that is not there (yet, or any more) is left out; one that is, counts.
    assert nerf_model.module_files(["course.engine.no_such_module", "no_such_package.x"]) == []
    monkeypatch.setattr(nerf_model, "TRAINER_MODULES", nerf_model.TRAINER_MODULES[:-1])
    assert nerf_model.cache_key()["trainer"] != nerf_model._hash_files(files)


def _a_cached_run(folder: Path, key: dict, iterations: int) -> None:
    """What a finished run leaves (the files the cache checks), made ``iterations`` steps."""
    folder.mkdir(parents=True)
    for name in ("checkpoint.pt", "orbit.gif"):
        (folder / name).write_bytes(b"x")
    metrics = {"iterations": iterations, "checkpoint": "checkpoint.pt", "test_psnr": 30.0}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    (folder / nerf_model.CACHE).write_text(json.dumps(key))


def test_the_cache_keeps_only_a_run_that_made_its_whole_budget(monkeypatch, tmp_path):
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    key = nerf_model.cache_key()
    whole, short = tmp_path / "whole", tmp_path / "short"
    _a_cached_run(whole, key, key["steps"])
    _a_cached_run(short, key, key["steps"] - 1)  # Ctrl-C, or a run that stopped early
    assert nerf_model._cached(whole, key)["iterations"] == key["steps"]
    assert nerf_model._cached(short, key) is None
    assert nerf_model._cached(whole, {**key, "steps": key["steps"] + 1}) is None
    (whole / "metrics.json").write_text(json.dumps({"checkpoint": "checkpoint.pt"}))
    assert nerf_model._cached(whole, key) is None, "no iterations: not known to be whole"


def test_a_run_far_below_its_budgets_quality_says_so_in_one_line():
    key = {"preset": "cpu", "steps": 3600}
    note = nerf_model.quality_note({"iterations": 3600, "test_psnr": 17.1}, key)
    assert note.startswith("**Note**") and "\n" not in note
    assert "17.10 dB" in note and "3600 steps" in note and "24 dB" in note
    assert nerf_model.quality_note({"iterations": 3600, "test_psnr": 29.8}, key) is None
    # Only the default budget (or more) of the default preset has an expected quality.
    assert nerf_model.quality_note({"iterations": 20, "test_psnr": 9.0},
                                   {"preset": "tiny", "steps": 20}) is None  # fmt: skip
    assert nerf_model.quality_note({"iterations": 100, "test_psnr": 9.0},
                                   {"preset": "cpu", "steps": 100}) is None  # fmt: skip
    short = nerf_model.quality_note({"iterations": 166, "test_psnr": 17.1}, key)
    assert "stopped after 166 of its 3600 steps" in short and "\n" not in short
    # Else the trainer's own note (a run no better than a constant colour), on one line.
    said = {"iterations": 20, "test_psnr": 9.0, "note": "far below:\nthe training PSNR"}
    assert nerf_model.quality_note(said, {"preset": "tiny", "steps": 20}) == (
        "**Note** (the trainer of the NeRF): far below: the training PSNR"
    )
    assert nerf_model.quality_note({**said, "iterations": 3600, "test_psnr": 17.1}, key).startswith(
        "**Note**: the NeRF's test PSNR is 17.10 dB"
    ), "the floor's note comes first"


@pytest.mark.parametrize("value", ["0", "-1", "six", "2.5"])
def test_a_bad_budget_is_a_one_line_error(monkeypatch, value):
    monkeypatch.setenv(nerf_model.STEPS_VARIABLE, value)
    with pytest.raises(ValueError, match=nerf_model.STEPS_VARIABLE):
        nerf_model.budget()


def test_a_bad_preset_is_a_one_line_error(monkeypatch):
    monkeypatch.setenv(nerf_model.PRESET_VARIABLE, "huge")
    with pytest.raises(ValueError, match="tiny, cpu, paper"):
        nerf_model.budget()


def test_the_students_stubs_mark_modules_nine_to_eleven_not_implemented(
    nerf_only, trainings, monkeypatch, tmp_path
):
    monkeypatch.setenv(impl.ENV_VAR, "course")
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.NOT_IMPLEMENTED] * 3
    sections = sections_of((out / "REPORT.md").read_text())
    assert sections["Module 9: rays and positional encoding"] == (
        "**Not implemented yet**: get_rays in course/nerf/rays.py is not implemented yet"
    )
    for title in ("Module 10: sampling and volume rendering", "Module 11: the NeRF model, trained"):
        assert sections[title] == (
            "**Not implemented yet**: get_rays in course/nerf/rays.py is not implemented yet"
        ), title
    assert len(trainings) == 1, "module 11 tried to train again after module 10's error"
    assert not list(out.glob("*.png")) and not list(out.glob("*.gif"))
    assert not (out / "nerf" / nerf_model.CACHE).exists()


def test_module_nine_renders_while_the_students_model_is_a_stub(
    nerf_only, trainings, monkeypatch, tmp_path
):
    """Rays and encoding written (the reference's), rendering and model still stubs."""
    monkeypatch.setenv(impl.ENV_VAR, "course")
    load = impl.load

    def partly_written(name):
        if name in ("nerf.rays", "nerf.encoding"):
            return __import__(f"solutions.{name}", fromlist=["_"])
        return load(name)

    monkeypatch.setattr(impl, "load", partly_written)
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [
        figures.RENDERED, figures.NOT_IMPLEMENTED, figures.NOT_IMPLEMENTED
    ]  # fmt: skip
    assert rendering.figures == ["09_rays.png", "09_encoding.png", "09_ablation.png"]
    reason = rendering.modules[1].reason
    assert reason == (
        "needs course/nerf/model.py (module 11): NeRF.__init__ in course/nerf/model.py is "
        "not implemented yet"
    )
    assert (
        rendering.modules[2].reason
        == "NeRF.__init__ in course/nerf/model.py is not implemented yet"
    )
