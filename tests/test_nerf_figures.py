"""The figures of modules 9 to 11 and the cache of their trained NeRF.

They run in-process on the three NeRF modules only, with the ``tiny`` preset trained for a
few seconds (``COURSE_NERF_PRESET``, ``COURSE_NERF_MINUTES``) and a short ablation, so
that the whole file takes well under a minute.
"""

from __future__ import annotations

import json
import shutil

import matplotlib
import pytest

from course import figures, impl
from course.engine import nerf_train
from course.figures import m09_rays_encoding, nerf_model
from data_synthetic import NERF_SCENE_DIR

from .test_figures import sections_of

matplotlib.use("Agg")

NERF_MODULES = tuple(name for name in figures.MODULES if name[1:3] in ("09", "10", "11"))


@pytest.fixture
def nerf_only(monkeypatch):
    """The NeRF modules alone, a seconds-long budget, and a short ablation."""
    monkeypatch.setattr(figures, "MODULES", NERF_MODULES)
    monkeypatch.setenv(nerf_model.PRESET_VARIABLE, "tiny")
    monkeypatch.setenv(nerf_model.MINUTES_VARIABLE, "0.03")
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
    nerf_only, trainings, monkeypatch, tmp_path
):
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 3
    assert len(trainings) == 1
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
    assert "trained by this run" in sections["Module 11: the NeRF model, trained"]
    key = json.loads((out / "nerf" / nerf_model.CACHE).read_text())
    assert key == nerf_model.cache_key()
    assert key["implementation"] == "solutions" and key["preset"] == "tiny"
    checkpoint = out / "nerf" / "checkpoint.pt"
    mtime = checkpoint.stat().st_mtime_ns

    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 3
    assert len(trainings) == 1, "the second run trained again"
    assert checkpoint.stat().st_mtime_ns == mtime
    sections = sections_of((out / "REPORT.md").read_text())
    assert "loaded from the cache" in sections["Module 11: the NeRF model, trained"]
    assert "loaded from the cache" in sections["Module 10: sampling and volume rendering"]

    # Another budget is another model: trained again, into the same folder.
    monkeypatch.setenv(nerf_model.MINUTES_VARIABLE, "0.02")
    rendering = figures.render_all(out)
    assert len(trainings) == 2
    assert json.loads((out / "nerf" / nerf_model.CACHE).read_text())["max_minutes"] == 0.02


def test_the_cache_key_follows_the_data_the_code_and_the_budget(monkeypatch, tmp_path):
    monkeypatch.delenv(nerf_model.PRESET_VARIABLE, raising=False)
    monkeypatch.delenv(nerf_model.MINUTES_VARIABLE, raising=False)
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    key = nerf_model.cache_key()
    assert (key["preset"], key["max_minutes"]) == (nerf_model.NERF_PRESET, nerf_model.NERF_MINUTES)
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


@pytest.mark.parametrize("value", ["0", "-1", "six"])
def test_a_bad_budget_is_a_one_line_error(monkeypatch, value):
    monkeypatch.setenv(nerf_model.MINUTES_VARIABLE, value)
    with pytest.raises(ValueError, match=nerf_model.MINUTES_VARIABLE):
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
