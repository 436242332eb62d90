"""The figures of modules 12 and 13 and the cache of their self-calibrating NeRFs.

They run in-process on modules 12 and 13 only, with the ``tiny`` preset trained for a few
steps a run (``COURSE_SCNERF_PRESET``, ``COURSE_SCNERF_STEPS``) and the tiny focal-depth
valley, so that the whole file takes about a minute.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib
import pytest

from course import figures, impl
from course.engine import scnerf_train
from course.figures import m12_camera, m13_prd_curriculum, scnerf_model
from data_synthetic import SCNERF_FORWARD_DIR

from .test_figures import sections_of

matplotlib.use("Agg")

SCNERF_MODULES = tuple(name for name in figures.MODULES if name[1:3] in ("12", "13"))
RUN_STAGES_FULL = scnerf_model.RUNS["full"]
TITLE_12 = "Module 12: the self-calibrating camera"
TITLE_13 = "Module 13: the projected ray distance and the curriculum"
FIGURES = ["12_rays.png", "12_pixel_ray_error.png", "12_distortion.png", "12_focal_valley.png",
           "13_camera_errors.png", "13_prd_histogram.png", "13_error_maps.png"]  # fmt: skip
BENCH_MARKDOWN = """# Self-calibrating NeRF, 5 minutes a run (2-core CPU)

## The paper's Table 5 on scnerf_forward (COLMAP-like start)

| row | test PSNR | pixel rays (px) |
|---|---|---|
| NeRF (camera frozen) | 21.07 | 4.31 |
| + projected ray distance | 24.93 | 0.52 |

Forward-facing bound (noise 0.41 px):

| scnerf_forward | pixel rays (px) |
|---|---|
| BA bound | 0.08 |
"""


@pytest.fixture
def scnerf_only(monkeypatch, tmp_path):
    """Modules 12 and 13 alone, a budget of a few steps, and no benchmark results."""
    monkeypatch.setattr(figures, "MODULES", SCNERF_MODULES)
    monkeypatch.setenv(scnerf_model.PRESET_VARIABLE, "tiny")
    monkeypatch.setenv(scnerf_model.STEPS_VARIABLE, "15")
    monkeypatch.setattr(m13_prd_curriculum, "BENCH_RESULTS", tmp_path / "no_bench" / "scnerf.md")


@pytest.fixture
def trainings(monkeypatch):
    """Counts the trainer's runs (it still trains)."""
    calls = []
    real = scnerf_train.train

    def counted(options):
        calls.append(options)
        return real(options)

    monkeypatch.setattr(scnerf_train, "train", counted)
    return calls


def test_the_scnerf_modules_are_twelve_and_thirteen_in_this_order():
    assert SCNERF_MODULES == ("m12_camera", "m13_prd_curriculum")


def test_the_reference_renders_every_figure_and_a_second_run_reuses_both_trainings(
    scnerf_only, trainings, monkeypatch, tmp_path, capsys
):
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 2
    assert sorted(options.stages for options in trainings) == [(), RUN_STAGES_FULL]
    assert all(options.progress and options.preset == "tiny" for options in trainings)
    # Budgets in steps (the progress bar's total known, so it shows the time left).
    assert [(o.iterations, o.max_minutes) for o in trainings] == [(15, None)] * 2
    assert all(o.curve_every_s == scnerf_model.curve_every_s("full", 15) for o in trainings)
    assert rendering.figures == FIGURES
    for name in FIGURES:
        assert (out / name).stat().st_size > 5_000, name
    html = (out / "index.html").read_text()
    report = (out / "REPORT.md").read_text()
    for name in FIGURES:
        assert f'<img src="{name}"' in html and f"]({name})" in report, name
    sections = sections_of(report)
    assert "trained by this run" in sections[TITLE_12]
    assert "The focal-depth valley took" in sections[TITLE_12]
    assert (out / scnerf_model.FOLDER / m12_camera.VALLEY_CACHE).is_file()
    assert "| start (transforms_train.json) |" in sections[TITLE_12]
    assert "| learned (15 steps, all stages) |" in sections[TITLE_12]
    assert "`tiny` preset, 15 steps in " in sections[TITLE_12]
    assert "Both runs were trained by this run" in sections[TITLE_13]
    assert "15 steps (frozen) and 15 steps (full), tiny preset" in sections[TITLE_13]
    assert "in thousandths of its 15 steps" in sections[TITLE_13]
    # The tiny preset has no expected quality: a note, if any, is the trainer's own.
    assert all(line.startswith("**Note** (the trainer of the self-calibration run `")
               for line in report.splitlines() if line.startswith("**Note**"))  # fmt: skip
    assert "| NeRF, camera frozen |" in sections[TITLE_13]
    assert "| all stages (SCNeRF) |" in sections[TITLE_13]
    assert "come from `python bench/bench_scnerf.py`" in sections[TITLE_13]
    checkpoints = {}
    for run in scnerf_model.RUNS:
        folder = out / scnerf_model.FOLDER / run
        key = json.loads((folder / scnerf_model.CACHE).read_text())
        assert key == scnerf_model.cache_key(run)
        assert key["implementation"] == "solutions" and key["preset"] == "tiny"
        assert (folder / "test" / "r_0.png").is_file() and (folder / "camera.json").is_file()
        checkpoints[run] = (folder / "checkpoint.pt").stat().st_mtime_ns

    # The second run loads both trainings, and shows the benchmark's tables as it wrote them.
    bench = tmp_path / "bench" / "scnerf.md"
    bench.parent.mkdir()
    bench.write_text(BENCH_MARKDOWN)
    monkeypatch.setattr(m13_prd_curriculum, "BENCH_RESULTS", bench)
    # Were the tiny preset's 15 steps the expected budget, both runs would be far below
    # the floor: one line each in the report and on the terminal.
    monkeypatch.setattr(scnerf_model, "SCNERF_PRESET", "tiny")
    monkeypatch.setattr(scnerf_model, "SCNERF_STEPS", {"frozen": 15, "full": 15})
    monkeypatch.setattr(scnerf_model, "SCNERF_PSNR_FLOOR", 99.0)
    capsys.readouterr()
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED] * 2
    assert len(trainings) == 2, "the second run trained again"
    for run, mtime in checkpoints.items():
        assert (out / scnerf_model.FOLDER / run / "checkpoint.pt").stat().st_mtime_ns == mtime
    sections = sections_of((out / "REPORT.md").read_text())
    assert "loaded from the cache" in sections[TITLE_12]
    assert "The focal-depth valley was loaded from `scnerf/valley.json`" in sections[TITLE_12]
    assert "Both runs were loaded from the cache" in sections[TITLE_13]

    def notes(title):
        return [line for line in sections[title].splitlines() if line.startswith("**Note**")]

    assert len(notes(TITLE_12)) == 1 and "run `full` ends at" in notes(TITLE_12)[0]
    assert len(notes(TITLE_13)) == 2 and "run `frozen` ends at" in notes(TITLE_13)[0]
    said = [line for line in capsys.readouterr().out.splitlines() if line.startswith("Note:")]
    assert len(said) == 2 and all("far below" in line for line in said)
    assert "**From `python bench/bench_scnerf.py`**" in sections[TITLE_13]
    for line in ("| NeRF (camera frozen) | 21.07 | 4.31 |", "| BA bound | 0.08 |",
                 "*The paper's Table 5 on scnerf_forward (COLMAP-like start)*",
                 "*Forward-facing bound (noise 0.41 px):*"):  # fmt: skip
        assert line in sections[TITLE_13], line

    # A run that stopped short of its steps is not reused: module 13 retrains it alone.
    folder = out / scnerf_model.FOLDER
    metrics_path = folder / "frozen" / "metrics.json"
    metrics_path.write_text(json.dumps({**json.loads(metrics_path.read_text()), "iterations": 9}))
    rendering = figures.render_all(out)
    assert [options.stages for options in trainings[2:]] == [()]
    assert json.loads(metrics_path.read_text())["iterations"] == 15

    # Another budget is another training: module 12 alone retrains the full run only.
    monkeypatch.setattr(figures, "MODULES", SCNERF_MODULES[:1])
    monkeypatch.setenv(scnerf_model.STEPS_VARIABLE, "12")
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.RENDERED]
    assert [options.stages for options in trainings[3:]] == [RUN_STAGES_FULL]
    assert trainings[-1].iterations == 12
    assert json.loads((folder / "full" / scnerf_model.CACHE).read_text())["steps"] == 12
    assert json.loads((folder / "frozen" / scnerf_model.CACHE).read_text())["steps"] == 15


def test_the_cache_key_follows_the_run_the_data_the_code_and_the_budget(monkeypatch, tmp_path):
    monkeypatch.delenv(scnerf_model.PRESET_VARIABLE, raising=False)
    monkeypatch.delenv(scnerf_model.STEPS_VARIABLE, raising=False)
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    key = scnerf_model.cache_key("full")
    assert (key["preset"], key["steps"]) == ("cpu", 300) and "max_minutes" not in key
    assert key["stages"] == ["camera", "distortion", "prd"]
    frozen = scnerf_model.cache_key("frozen")
    assert frozen["stages"] == [] and frozen["steps"] == 400
    # About CURVE_POINTS points of the camera's curve in a run's expected minute.
    assert key["curve_every_s"] == pytest.approx(60 / scnerf_model.CURVE_POINTS)
    assert frozen["curve_every_s"] == pytest.approx(60 / scnerf_model.CURVE_POINTS)

    def shared(k):
        return {name: value for name, value in k.items() if name not in ("run", "stages", "steps")}

    assert shared(frozen) == shared(key)
    data = tmp_path / "scene"
    data.mkdir()
    for name in ("transforms_train.json", "transforms_test.json", "ground_truth.json"):
        shutil.copy(SCNERF_FORWARD_DIR / name, data / name)
    assert scnerf_model.cache_key("full", data) == key
    truth = data / "ground_truth.json"
    truth.write_text(truth.read_text().replace("0.", "0.0", 1))
    assert scnerf_model.cache_key("full", data)["data"] != key["data"]
    monkeypatch.setenv(scnerf_model.STEPS_VARIABLE, "2000")
    assert scnerf_model.cache_key("full")["steps"] == scnerf_model.cache_key("frozen")["steps"]
    assert scnerf_model.cache_key("full")["steps"] == 2000
    assert scnerf_model.cache_key("full")["curve_every_s"] == 2000 / 5 / 40
    monkeypatch.setenv(impl.ENV_VAR, "course")
    student = scnerf_model.cache_key("full")
    assert student["implementation"] == "course" and student["code"] != key["code"]
    with pytest.raises(ValueError, match="frozen, full"):
        scnerf_model.cache_key("half")


def test_the_cache_key_hashes_the_trainers_files_where_they_are():
    from course.data import blender, correspondences
    from course.engine import loop, nerf_train
    from course.evaluation import calibration

    files = scnerf_model.module_files(scnerf_model.TRAINER_MODULES)
    for module in (scnerf_train, nerf_train, loop, blender, correspondences, calibration):
        assert Path(module.__file__) in files, module.__name__
    assert scnerf_model.cache_key("full")["trainer"] == scnerf_model._hash_files(files)


def _a_cached_run(folder: Path, key: dict, iterations: int) -> None:
    """What a finished run leaves (the files the cache checks), made ``iterations`` steps."""
    (folder / "test").mkdir(parents=True)
    (folder / "checkpoint.pt").write_bytes(b"x")
    (folder / "test" / "r_0.png").write_bytes(b"x")
    metrics = {"iterations": iterations, "checkpoint": "checkpoint.pt", "test_views": ["r_0"]}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    (folder / scnerf_model.CACHE).write_text(json.dumps(key))


def test_the_cache_keeps_only_a_run_that_made_its_whole_budget(monkeypatch, tmp_path):
    monkeypatch.setenv(impl.ENV_VAR, "solutions")
    key = scnerf_model.cache_key("frozen")
    whole, short = tmp_path / "whole", tmp_path / "short"
    _a_cached_run(whole, key, key["steps"])
    _a_cached_run(short, key, key["steps"] - 1)  # Ctrl-C, or a run that stopped early
    assert scnerf_model._cached(whole, key)["iterations"] == key["steps"]
    assert scnerf_model._cached(short, key) is None
    assert scnerf_model._cached(whole, {**key, "steps": key["steps"] + 1}) is None


def test_a_run_far_below_its_budgets_quality_says_so_in_one_line(tmp_path):
    def run(name, preset, steps, iterations, psnr):
        key = {"preset": preset, "steps": steps}
        metrics = {"iterations": iterations, "test_psnr": psnr}
        return scnerf_model.TrainedSCNeRF(name, tmp_path, tmp_path, metrics, key, True)

    note = scnerf_model.quality_note(run("frozen", "cpu", 400, 400, 12.5))
    assert note.startswith("**Note**") and "\n" not in note
    assert "`frozen`" in note and "12.50 dB" in note and "18 dB" in note
    assert scnerf_model.quality_note(run("frozen", "cpu", 400, 400, 20.6)) is None
    assert scnerf_model.quality_note(run("full", "cpu", 300, 300, 17.0)) is not None
    assert scnerf_model.quality_note(run("full", "cpu", 100, 100, 9.0)) is None
    assert scnerf_model.quality_note(run("full", "tiny", 300, 300, 9.0)) is None
    short = scnerf_model.quality_note(run("full", "cpu", 300, 45, 15.0))
    assert "stopped after 45 of its 300 steps" in short
    said = run("full", "tiny", 15, 15, 9.0)
    said.metrics["note"] = "far below what it could reach"
    assert scnerf_model.quality_note(said) == (
        "**Note** (the trainer of the self-calibration run `full`): far below what it could reach"
    )


@pytest.mark.parametrize("value", ["0", "-1", "six", "0.5"])
def test_a_bad_budget_is_a_one_line_error(monkeypatch, value):
    monkeypatch.setenv(scnerf_model.STEPS_VARIABLE, value)
    with pytest.raises(ValueError, match=scnerf_model.STEPS_VARIABLE):
        scnerf_model.budget()


def test_a_bad_preset_is_a_one_line_error(monkeypatch):
    monkeypatch.setenv(scnerf_model.PRESET_VARIABLE, "huge")
    with pytest.raises(ValueError, match="tiny, cpu, paper"):
        scnerf_model.budget()


def test_the_students_stubs_mark_both_modules_not_implemented_before_any_training(
    scnerf_only, trainings, monkeypatch, tmp_path
):
    monkeypatch.setenv(impl.ENV_VAR, "course")
    out = tmp_path / "figures"
    rendering = figures.render_all(out)
    assert [m.status for m in rendering.modules] == [figures.NOT_IMPLEMENTED] * 2
    sections = sections_of((out / "REPORT.md").read_text())
    assert sections[TITLE_12] == (
        "**Not implemented yet**: SelfCalibratingCamera.__init__ in course/scnerf/camera.py "
        "is not implemented yet"
    )
    assert sections[TITLE_13] == (
        "**Not implemented yet**: needs course/scnerf/camera.py (module 12): "
        "SelfCalibratingCamera.__init__ in course/scnerf/camera.py is not implemented yet"
    )
    assert trainings == []
    assert not list(out.glob("*.png"))
    assert not (out / scnerf_model.FOLDER).exists()


def test_the_benchmarks_tables_are_read_as_written(tmp_path):
    path = tmp_path / "scnerf.md"
    path.write_text(BENCH_MARKDOWN)
    title, tables = m13_prd_curriculum.bench_tables(path)
    assert title == "Self-calibrating NeRF, 5 minutes a run (2-core CPU)"
    assert [t.caption for t in tables] == [
        "The paper's Table 5 on scnerf_forward (COLMAP-like start)",
        "Forward-facing bound (noise 0.41 px):",
    ]
    assert tables[0].header == ["row", "test PSNR", "pixel rays (px)"]
    assert tables[0].rows == [["NeRF (camera frozen)", "21.07", "4.31"],
                              ["+ projected ray distance", "24.93", "0.52"]]  # fmt: skip
    assert tables[1].rows == [["BA bound", "0.08"]]


def test_the_valley_is_smaller_for_the_tests(monkeypatch):
    monkeypatch.setenv(scnerf_model.PRESET_VARIABLE, "tiny")
    deltas, points, cameras = m12_camera.valley_settings()
    assert (len(deltas), points, cameras) == (3, 15, 4)
    assert deltas[0] == -0.2 and deltas[-1] == 0.2
    monkeypatch.setenv(scnerf_model.PRESET_VARIABLE, "cpu")
    deltas, points, cameras = m12_camera.valley_settings()
    assert (len(deltas), points, cameras) == (5, 30, 6)


def test_the_valleys_problem_keeps_the_chosen_views_and_the_points_they_share():
    problem, start = m12_camera.valley_problem(SCNERF_FORWARD_DIR, 20, 4)
    assert problem["c2w"].shape == (4, 4, 4) and start["c2w"].shape == (4, 4, 4)
    assert problem["uv"].shape == (len(problem["X"]), 4, 2)
    assert (problem["visible"].sum(axis=1) >= 2).all() and 0 < len(problem["X"]) <= 20
