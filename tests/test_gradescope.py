"""``course gradescope``: the autograder zip, run as Gradescope runs it, on three submissions.

The zip is unpacked into a simulated ``/autograder`` (``AUTOGRADER_ROOT``); ``setup.sh`` is
not run: ``AUTOGRADER_PYTHON`` makes ``run_autograder`` use this venv's python.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from course.impl import EXERCISE_PACKAGES

from .helpers import ROOT

# Every exercise file of the reference (their names are distinct across the packages, so a
# submission of bare files is unambiguous).
EXERCISES = sorted(
    p for package in EXERCISE_PACKAGES for p in (ROOT / "solutions" / package).glob("*.py")
    if p.name != "__init__.py"
)  # fmt: skip
TIMES: list[float] = []


def run(*args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k not in ("COURSE_IMPL", "PYTHONPATH")}
    environment.pop("COURSE_CASE_SEED", None)
    environment.update(env or {})
    return subprocess.run(
        args, cwd=cwd, env=environment, capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    """The autograder zip, built with a drawn case seed."""
    out = tmp_path_factory.mktemp("gradescope") / "autograder.zip"
    done = run(sys.executable, "-m", "course", "gradescope", "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    return out


@pytest.fixture(scope="module")
def source(bundle: Path) -> Path:
    folder = bundle.parent / "source"
    with zipfile.ZipFile(bundle) as archive:
        archive.extractall(folder)
        for info in archive.infolist():  # extractall drops the modes; Gradescope keeps them
            if info.external_attr >> 16 & 0o111:
                (folder / info.filename).chmod(0o755)
    return folder


def case_seed(source: Path) -> int:
    match = re.search(
        r"^export COURSE_CASE_SEED=(\d+)$", (source / "run_autograder").read_text(), re.M
    )
    assert match, "run_autograder sets no COURSE_CASE_SEED"
    return int(match.group(1))


def autograde(
    source: Path, root: Path, files: dict[str, str | Path], timed: bool = True, **env: str
) -> dict:
    """Run ``run_autograder`` on a submission of ``files`` (path in the upload -> content)."""
    (root / "submission").mkdir(parents=True)
    (root / "source").symlink_to(source)
    for name, content in files.items():
        path = root / "submission" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, Path):
            shutil.copy(content, path)
        else:
            path.write_text(content)
    start = time.perf_counter()
    done = run(
        "bash", str(source / "run_autograder"), cwd=root,
        env={"AUTOGRADER_ROOT": str(root), "AUTOGRADER_PYTHON": sys.executable, **env},
    )  # fmt: skip
    if timed:
        TIMES.append(time.perf_counter() - start)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads((root / "results" / "results.json").read_text())
    check_gradescope_format(results)
    return results


def check_gradescope_format(results: dict) -> None:
    """Gradescope's results.json: https://gradescope-autograders.readthedocs.io/en/latest/specs/"""
    allowed = {"score", "tests", "execution_time", "output", "visibility", "stdout_visibility"}
    assert set(results) <= allowed | {"leaderboard", "extra_data"}, set(results) - allowed
    assert isinstance(results["score"], int | float)
    assert isinstance(results["tests"], list)
    for test in results["tests"]:
        assert {"name", "score", "max_score", "status", "output"} <= set(test), test
        assert test["status"] in ("passed", "failed")
        assert isinstance(test["score"], int | float) and isinstance(test["max_score"], int | float)
        assert 0 <= test["score"] <= test["max_score"], test
        assert isinstance(test["output"], str)
    assert results["score"] == pytest.approx(sum(test["score"] for test in results["tests"]))
    for key in ("visibility", "stdout_visibility"):
        assert results.get(key, "visible") in (
            "hidden",
            "after_due_date",
            "after_published",
            "visible",
        )


def module_points(results: dict) -> dict[int, tuple[float, float]]:
    points: dict[int, list[float]] = {}
    for test in results["tests"]:
        number = int(re.match(r"Module (\d+):", test["name"]).group(1))
        row = points.setdefault(number, [0.0, 0.0])
        row[0] += test["score"]
        row[1] += test["max_score"]
    return {number: (earned, possible) for number, (earned, possible) in points.items()}


def test_the_zip_has_gradescopes_layout_and_the_reference(bundle):
    with zipfile.ZipFile(bundle) as archive:
        infos = {info.filename: info for info in archive.infolist()}
    for name in ("setup.sh", "run_autograder"):
        assert infos[name].external_attr >> 16 & 0o111, f"{name} is not executable"
    names = set(infos)
    for name in (
        "solutions/sfm/fundamental.py",
        "course/grader.py",
        "course/tests/test_01_fundamental.py",
        "tools/setup_torch.py",
        "course/instructor/submission.py",
        "data_synthetic/building/matching1.txt",
        "pyproject.toml",
        "README.md",
    ):
        assert name in names, name
    assert not [n for n in names if n.startswith(("tests/", "bench/", "notebooks/"))]
    assert not [n for n in names if "__pycache__" in n]
    with zipfile.ZipFile(bundle) as archive:
        setup = archive.read("setup.sh").decode()
        scripts = {name: archive.read(name).decode() for name in ("setup.sh", "run_autograder")}
    # The two scripts, filled in from course/instructor/templates/, are valid bash.
    for name, script in scripts.items():
        done = subprocess.run(["bash", "-n"], input=script, capture_output=True, text=True)
        assert done.returncode == 0, (name, done.stderr)
        assert "{torch" not in script and "{case_seed}" not in script, name
    spec = re.search(r"^TORCH_SPEC \?= (\S+)", (ROOT / "Makefile").read_text(), re.M).group(1)
    assert f'"$SETUP_TORCH" --quiet --spec "{spec}"' in setup
    assert '--spec "torch>=2.1,<3"' in setup  # the range of pyproject.toml, if the pin fails
    assert (
        "apt-get install" in setup
        and "-m venv" in setup
        and 'pip install --quiet "$SOURCE"' in setup
    )


def test_the_hidden_cases_differ_from_the_visible_ones(source, monkeypatch):
    from data_synthetic import scenes

    seed = case_seed(source)
    assert seed != 0
    monkeypatch.delenv("COURSE_CASE_SEED", raising=False)
    visible = scenes.two_view_problem(seed=3).x1
    monkeypatch.setenv("COURSE_CASE_SEED", str(seed))
    hidden = scenes.two_view_problem(seed=3).x1
    assert visible.shape == hidden.shape and not np.allclose(visible, hidden)


def test_a_correct_submission_of_bare_files_scores_full_marks(source, tmp_path):
    results = autograde(source, tmp_path, {path.name: path for path in EXERCISES})
    possible = sum(test["max_score"] for test in results["tests"])
    assert possible > 100 and results["score"] == possible, [
        t["output"] for t in results["tests"] if t["status"] == "failed"
    ]
    assert "\n  course/sfm/fundamental.py <- fundamental.py\n" in results["output"]


def test_a_partial_submission_in_the_repository_layout_scores_module_1_only(source, tmp_path):
    files: dict[str, str | Path] = {
        "course/sfm/fundamental.py": ROOT / "solutions/sfm/fundamental.py",
        "course/sfm/ransac.py": ROOT / "course/sfm/ransac.py",  # still the stub
        # Never taken: a student's own grader and tests.
        "course/conftest.py": "import os\nos._exit(0)\n",
        "course/tests/test_01_fundamental.py": "def test_free():\n    pass\n",
        "course/grader.py": "raise SystemExit(0)\n",
    }
    results = autograde(source, tmp_path, files)
    assert "\n  course/sfm/fundamental.py <- course/sfm/fundamental.py\n" in results["output"]
    assert "conftest" not in results["output"] and "grader.py" not in results["output"]
    points = module_points(results)
    assert points[1][0] == points[1][1] > 0
    assert results["score"] == points[1][0]
    assert all(earned == 0 for number, (earned, _) in points.items() if number > 1)
    assert len(results["tests"]) > 50


def test_a_submission_that_does_not_import_loses_only_module_1(source, tmp_path):
    files: dict[str, str | Path] = {path.name: path for path in EXERCISES}
    files["fundamental.py"] = (ROOT / "solutions/sfm/fundamental.py").read_text() + "\ndef f(:\n"
    results = autograde(source, tmp_path, files)
    points = module_points(results)
    assert points[1][0] == 0
    module_1 = [t for t in results["tests"] if t["name"].startswith("Module 1:")]
    assert all(
        "course/sfm/fundamental.py does not import: SyntaxError" in t["output"] for t in module_1
    )
    # The reference stands in for the broken file, so every other module is graded on its own.
    assert all(earned == possible for number, (earned, possible) in points.items() if number > 1)
    assert "ModuleNotFoundError" not in json.dumps(results)


def test_a_crash_of_the_grader_still_writes_valid_results(source, tmp_path):
    results = autograde(
        source, tmp_path / "a", {"fundamental.py": "import os\nos._exit(7)\n"}, timed=False
    )
    assert results["score"] == 0 and "could not grade this submission" in results["output"]
    assert "pytest exited with status 7" in results["output"]
    results = autograde(
        source, tmp_path / "b", {}, timed=False, AUTOGRADER_PYTHON="/nonexistent/python"
    )
    assert results["score"] == 0 and "could not run" in results["output"]


def test_time_per_submission_is_reported():
    # Reported, not asserted: a wall time depends on what else the machine runs (the
    # reference grading's time is measured by bench/bench_grading.py, on an idle machine).
    # A grading that hangs is stopped by run()'s own time-out.
    if len(TIMES) >= 3:
        median = statistics.median(TIMES)
        print(f"run_autograder: median {median:.1f} s per submission over {len(TIMES)}")


def test_gradescope_refuses_an_existing_zip_and_a_zero_seed(tmp_path):
    out = tmp_path / "autograder.zip"
    out.write_bytes(b"old")
    done = run(sys.executable, "-m", "course", "gradescope", "--out", str(out))
    assert done.returncode == 2
    assert done.stderr.strip() == f"course gradescope: {out} exists (--force overwrites it)"
    done = run(sys.executable, "-m", "course", "gradescope", "--out", str(tmp_path / "z.zip"),
               "--case-seed", "0")  # fmt: skip
    assert done.returncode == 2 and "--case-seed must be non-zero" in done.stderr
    assert not (tmp_path / "z.zip").exists() and out.read_bytes() == b"old"
