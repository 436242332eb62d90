"""The ``course`` command: figures, data, and one-line errors on bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from course import impl
from course.figures import MODULES

from .helpers import ROOT


def course(*args: str, env: dict | None = None, cwd=ROOT) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    environment.update(env or {})
    return subprocess.run(
        [sys.executable, "-m", "course", *args],
        cwd=cwd,
        env=environment,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_figures_with_the_reference_writes_every_figure_and_the_report(tmp_path):
    out = tmp_path / "figures"
    done = course("figures", "--solutions", "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    for name in ("01_epipolar_lines.png", "02_inliers_outliers.png", "02_sampson_histogram.png"):
        assert (out / name).stat().st_size > 10_000, name
    report = (out / "REPORT.md").read_text()
    assert "## Module 1: fundamental matrix" in report and "## Module 2: RANSAC" in report
    assert "from the implementation in `solutions/`" in report
    # Every image the report links to exists, and the HTML page shows the same ones.
    html = (out / "index.html").read_text()
    for name in ("01_epipolar_lines.png", "02_inliers_outliers.png"):
        assert f"]({name})" in report and f'src="{name}"' in html


def test_figures_with_the_stubs_marks_every_module_and_exits_0(tmp_path):
    done = course("figures", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    last = done.stdout.strip().splitlines()[-1]
    n = len(MODULES)  # every module with figures: all of them are stubs
    assert last == f"{n} of {n} modules not implemented yet: see {tmp_path / 'REPORT.md'}"
    report = (tmp_path / "REPORT.md").read_text()
    assert (
        "**Not implemented yet**: estimate_fundamental_matrix in course/sfm/fundamental.py is "
        "not implemented yet"
    ) in report


def test_course_impl_environment_variable_selects_the_reference(tmp_path):
    from data_synthetic import BUNDLED_DIR

    out = tmp_path / "sfm"
    done = course("sfm", str(BUNDLED_DIR), "--out", str(out), env={"COURSE_IMPL": "solutions"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads((out / "report.json").read_text())["implementation"] == "solutions"
    done = course("sfm", str(BUNDLED_DIR), "--out", str(tmp_path / "stubs"))
    assert done.returncode == 2 and "not implemented yet" in done.stderr


def test_a_bad_course_impl_is_a_one_line_error(tmp_path):
    done = course("figures", "--out", str(tmp_path), env={"COURSE_IMPL": "reference"})
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "course figures: COURSE_IMPL must be one of course, solutions, got 'reference'"
    )


def test_an_unwritable_output_folder_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    done = course("figures", "--solutions", "--out", str(blocker / "figures"))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("course figures: ")
    assert "Traceback" not in done.stderr


def test_data_regenerates_the_building(regenerated_data):
    # `course data --out DIR` (run once for the session: the bundled-copy tests of every
    # dataset compare with the same run) writes every dataset, the building as shipped.
    folders = sorted(p.name for p in regenerated_data.iterdir())
    assert folders == sorted(
        ["building", "nerf_scene", "scnerf_forward", "scnerf_object", "building_nerf"]
    )
    names = sorted(p.name for p in (regenerated_data / "building").iterdir())
    expected = ["1.png", "2.png", "3.png", "4.png", "5.png", "calibration.txt"]
    expected += [f"matching{i}.txt" for i in range(1, 5)] + ["ground_truth.json"]
    assert names == sorted(expected)


def test_data_has_no_solutions_option():
    done = course("data", "--solutions")
    assert done.returncode == 2
    assert "unrecognized arguments: --solutions" in done.stderr


@pytest.mark.parametrize(
    "command, words",
    [
        ("figures", ["REPORT.md", "index.html", "not implemented yet", "(default: figures/)"]),
        ("grade", ["autograder", "pytest", "--gradescope", "results.json"]),
        ("data", ["ground_truth.json", "whichever implementation", "(default: data_synthetic/)"]),
    ],
)
def test_every_command_describes_itself(command, words):
    done = course(command, "--help")
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())
    for word in words:
        assert word in text, (command, word)


@pytest.mark.parametrize("args", [["nosuchcommand"], ["figures", "--nosuchoption"], []])
def test_usage_errors_exit_non_zero(args):
    done = course(*args)
    assert done.returncode == 2
    assert "usage: course" in done.stderr


def test_console_script_is_installed():
    script = os.path.join(os.path.dirname(sys.executable), "course")
    done = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "figures" in done.stdout and "grade" in done.stdout


# --- grade-batch -------------------------------------------------------------------------


def _submissions(folder):
    """alice/: every reference file, bare; bob.zip: module 1 in the repository layout;
    carol/: every reference file but fundamental.py with a syntax error; dave.zip: no zip."""
    import zipfile

    exercises = [
        p for package in impl.EXERCISE_PACKAGES for p in (ROOT / "solutions" / package).glob("*.py")
        if p.name != "__init__.py"
    ]  # fmt: skip
    (folder / "alice").mkdir(parents=True)
    (folder / "carol" / "upload").mkdir(parents=True)
    for path in exercises:
        (folder / "alice" / path.name).write_text(path.read_text())
        (folder / "carol" / "upload" / path.name).write_text(path.read_text())
    broken = folder / "carol" / "upload" / "fundamental.py"
    broken.write_text(broken.read_text() + "\ndef f(:\n")
    with zipfile.ZipFile(folder / "bob.zip", "w") as archive:
        archive.write(ROOT / "solutions/sfm/fundamental.py", "repo/course/sfm/fundamental.py")
        archive.write(ROOT / "course/sfm/ransac.py", "repo/course/sfm/ransac.py")
    (folder / "dave.zip").write_text("not a zip")


def test_grade_batch_grades_each_submission_in_isolation(tmp_path):
    import csv

    _submissions(tmp_path / "in")
    out = tmp_path / "grades.csv"
    done = course("grade-batch", str(tmp_path / "in"), "--out", str(out), "--jobs", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    rows = {row["name"]: row for row in csv.DictReader(out.open())}
    assert list(rows) == ["alice", "bob", "carol", "dave"]
    header = next(csv.reader(out.open()))
    modules = header[1:-4]
    assert header[0] == "name" and header[-4:] == ["total", "possible", "status", "seconds"]
    n_modules = len(set(impl.SYLLABUS.values()))  # one column per module of the syllabus
    assert modules[0] == "Module 1: fundamental matrix" and len(modules) == n_modules
    alice, bob, carol, dave = rows.values()
    possible = float(alice["possible"])
    assert alice["status"] == "graded" and float(alice["total"]) == possible > 100
    assert bob["status"] == "graded" and float(bob["total"]) == float(bob[modules[0]]) > 0
    assert all(float(bob[m]) == 0 for m in modules[1:])
    assert carol["status"] == "graded" and float(carol[modules[0]]) == 0
    assert float(carol["total"]) == possible - float(bob[modules[0]])
    assert dave["status"].startswith("error: dave.zip is not a readable zip")
    assert dave[modules[0]] == "" and float(dave["total"]) == 0
    assert all(float(row["seconds"]) > 0 for row in (alice, bob, carol))
    # One progress line per submission, then the summary.
    for name in ("alice", "bob", "carol", "dave"):
        assert f"{name}: " in done.stdout + done.stderr
    assert "graded 4 submissions" in done.stdout and "(1 with errors)" in done.stdout


def test_grade_batch_bad_input_is_a_one_line_error(tmp_path):
    done = course("grade-batch", str(tmp_path / "missing"), "--out", str(tmp_path / "g.csv"))
    assert done.returncode == 2
    assert done.stderr.strip() == f"course grade-batch: {tmp_path / 'missing'}/ is not a folder"
    (tmp_path / "empty").mkdir()
    done = course("grade-batch", str(tmp_path / "empty"), "--out", str(tmp_path / "g.csv"))
    assert done.returncode == 2 and "holds no submission" in done.stderr
    (tmp_path / "g.csv").write_text("old\n")
    done = course("grade-batch", str(tmp_path / "empty"), "--out", str(tmp_path / "g.csv"))
    assert done.returncode == 2 and "exists (--force overwrites it)" in done.stderr
    done = course("grade-batch", str(tmp_path), "--out", str(tmp_path / "x.csv"), "--jobs", "0")
    assert done.returncode == 2 and "--jobs must be at least 1" in done.stderr
    assert (tmp_path / "g.csv").read_text() == "old\n" and not (tmp_path / "x.csv").exists()


@pytest.mark.parametrize(
    "command, words",
    [
        ("release", ["No solutions/", "--force", "stubs"]),
        ("gradescope", ["setup.sh", "run_autograder", "COURSE_CASE_SEED", "100%"]),
        ("grade-batch", ["SUBMISSIONS", ".zip", "status", "--jobs"]),
    ],
)
def test_the_instructor_commands_describe_themselves(command, words):
    done = course(command, "--help")
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())
    for word in words:
        assert word in text, (command, word)
