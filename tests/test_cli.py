"""The ``course`` command: figures, data, and one-line errors on bad input."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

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
    assert last == f"8 of 8 modules not implemented yet: see {tmp_path / 'REPORT.md'}"
    report = (tmp_path / "REPORT.md").read_text()
    assert (
        "**Not implemented yet**: estimate_fundamental_matrix in course/sfm/fundamental.py is "
        "not implemented yet"
    ) in report


def test_course_impl_environment_variable_selects_the_reference(tmp_path):
    done = course("figures", "--out", str(tmp_path), env={"COURSE_IMPL": "solutions"})
    assert done.returncode == 0, done.stderr[-2000:]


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


def test_data_regenerates_the_building(tmp_path):
    done = course("data", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr[-2000:]
    names = sorted(p.name for p in (tmp_path / "building").iterdir())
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
