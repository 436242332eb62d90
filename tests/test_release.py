"""``course release``: the student's repository holds no solution and grades on its own."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from course import impl
from course.instructor.release import STUDENT_DOCS

from .helpers import ROOT

BEGIN, END = "# BEGIN SOLUTION", "# END SOLUTION"


def run(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if k not in ("COURSE_IMPL", "PYTHONPATH")}
    environment.pop("COURSE_CASE_SEED", None)
    environment["PYTHONDONTWRITEBYTECODE"] = "1"
    environment.update(env or {})
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=environment, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip


@pytest.fixture(scope="module")
def release(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("release") / "student"
    done = run("-m", "course", "release", "--out", str(out), cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    return out


@pytest.fixture
def release_copy(release: Path, tmp_path: Path) -> Path:
    """A copy of the release in which a test may change the student's files."""
    return Path(shutil.copytree(release, tmp_path / "student"))


def grade(release: Path, env: dict | None = None) -> tuple[dict, str]:
    results = release.parent / "r.json"
    results.unlink(missing_ok=True)
    done = run("-m", "pytest", "course/", "--gradescope", str(results), cwd=release, env=env)
    assert results.is_file(), (done.stdout + done.stderr)[-3000:]
    return json.loads(results.read_text()), done.stdout + done.stderr


def by_module(results: dict) -> dict[int, list[dict]]:
    modules: dict[int, list[dict]] = {}
    for test in results["tests"]:
        number = int(re.match(r"Module (\d+):", test["name"]).group(1))
        modules.setdefault(number, []).append(test)
    return modules


# --- No solution text ------------------------------------------------------------------


def _normalise(text: str) -> str:
    return " ".join(text.split())


def solution_blocks() -> list[tuple[str, list[str]]]:
    """(where, lines) of every solution block of solutions/."""
    blocks = []
    for path in sorted((ROOT / "solutions").rglob("*.py")):
        lines = path.read_text().splitlines()
        start = None
        for number, line in enumerate(lines, 1):
            if line.strip() == BEGIN:
                start = number
            elif line.strip() == END and start is not None:
                body = [text for text in lines[start : number - 1] if text.strip()]
                blocks.append((f"{path.relative_to(ROOT)}:{start}", body))
                start = None
    return blocks


def release_texts(release: Path) -> dict[str, str]:
    texts = {}
    for path in sorted(release.rglob("*")):
        if path.is_file():
            try:
                texts[str(path.relative_to(release))] = path.read_text()
            except UnicodeDecodeError:  # the images, and the NeRF scene's depth maps
                assert path.suffix in (".png", ".npy"), path
    return texts


# Solution lines that the autograder's tests or a notebook also use, on their own: a loop
# header and a one-line helper, too generic to give a solution away.
SHARED_WITH_THE_TESTS = {
    "k = int(np.argmax(distance))",
    "for (i, j), pm in pairs.items()",
    # Test 10 checks volume_render against the quadrature that the module's docstring
    # writes out (delta, alpha = 1 - exp(-sigma delta), T, w, rgb + (1 - acc)), in float64;
    # these two lines of it read as the reference's do.
    "optical_depth = sigma * delta",
    "color = color + (1.0 - acc)[:, None]",
    # torch's idiom, which the trainers use on their own optimizers (self.optimizer...).
    "optimizer.zero_grad(set_to_none=True)",
}


def test_the_release_holds_no_solution_text(release):
    blocks = solution_blocks()
    assert len(blocks) >= 20, "the solution blocks were not found"
    texts = release_texts(release)
    normalised = {name: _normalise(text) for name, text in texts.items()}
    # Lines that the stubs, the provided code, the grader or the scene generators show anyway
    # (an input check, say) are not solution text; whole blocks are searched for all the same.
    shown = {
        _normalise(line)
        for pattern in (
            "course/sfm/*.py",
            "course/nerf/*.py",
            "course/scnerf/*.py",
            "course/provided/*.py",
            # The rest of the provided code, released as it is (provided/ before the layout
            # of course/data, engine, evaluation, figures and commands).
            "course/data/*.py",
            "course/engine/*.py",
            "course/evaluation/*.py",
            "course/figures/*.py",
            "course/commands/*.py",
            "course/*.py",
            "data_synthetic/*.py",
        )
        for path in ROOT.glob(pattern)
        for line in path.read_text().splitlines()
    } | SHARED_WITH_THE_TESTS
    distinctive = 0
    for where, body in blocks:
        whole = _normalise("\n".join(body))
        leaks = [name for name, text in normalised.items() if whole in text]
        assert not leaks, f"the solution block at {where} is in {leaks}"
        for line in body:
            line = _normalise(line)
            if len(line.replace(" ", "")) < 25 or line in shown:
                continue
            distinctive += 1
            leaks = [name for name, text in normalised.items() if line in text]
            assert not leaks, f"{line!r} (solution at {where}) is in {leaks}"
    assert distinctive >= 100, f"only {distinctive} distinctive solution lines were searched for"
    assert not any(BEGIN in text for text in texts.values())


def test_the_release_has_the_student_files_only(release):
    names = {path.name for path in release.iterdir()}
    assert names == {
        "course", "notebooks", "data_synthetic", "docs", "tools", "pyproject.toml", "Makefile",
        "README.md", ".gitignore",
    }  # fmt: skip
    # The release is the course package minus the instructor's, and the set-up script
    # its Makefile runs before the package is installed.
    assert not (release / "course" / "instructor").exists()
    assert [p.name for p in (release / "tools").iterdir()] == ["setup_torch.py"]
    assert not list(release.rglob("solutions*")) and not list(release.rglob("__pycache__"))
    for name in ("release", "gradescope", "grade_batch", "submission"):
        assert not (release / "course" / "provided" / f"{name}.py").exists(), name
        assert not (release / "course" / "instructor" / f"{name}.py").exists(), name
    assert not (release / "course" / "instructor" / "templates").exists()
    # The pages a student needs, as they are in the course's docs/, and no other.
    docs = sorted(str(p.relative_to(release)) for p in (release / "docs").iterdir())
    assert docs == sorted(STUDENT_DOCS), docs
    for page in STUDENT_DOCS:
        assert (release / page).read_text() == (ROOT / page).read_text(), page
    stubs = sorted(p.name for p in (release / "course" / "sfm").glob("*.py"))
    assert stubs == sorted(p.name for p in (ROOT / "course" / "sfm").glob("*.py"))
    pyproject = (release / "pyproject.toml").read_text()
    assert "solutions" not in pyproject and 'include = ["course*", "data_synthetic*"]' in pyproject
    assert "instructor" not in pyproject
    for notebook in sorted((release / "notebooks").glob("*.ipynb")):
        cells = json.loads(notebook.read_text())["cells"]
        code = [cell for cell in cells if cell["cell_type"] == "code"]
        assert code, notebook.name
        assert all(c["outputs"] == [] and c["execution_count"] is None for c in code), notebook
    assert len(list((release / "notebooks").glob("*.ipynb"))) == len(
        list((ROOT / "notebooks").glob("*.ipynb"))
    )


def test_the_makefile_and_readme_are_the_students(release):
    makefile = (release / "Makefile").read_text()
    for target in ("setup", "grade", "test", "figures"):
        assert re.search(rf"^{target}:", makefile, re.MULTILINE), target
    spec = re.search(r"^TORCH_SPEC \?= (\S+)", (ROOT / "Makefile").read_text(), re.M).group(1)
    assert f"TORCH_SPEC ?= {spec}" in makefile
    assert "tools/setup_torch.py --quiet --spec" in makefile
    readme = (release / "README.md").read_text()
    for words in ("make setup", "pytest course/", "jupyter lab notebooks/", "| Module 1: "):
        assert words in readme, words
    # Every module, the self-calibrating camera's included, and its trainer.
    for number in sorted(set(impl.SYLLABUS.values())):
        assert f"| Module {number}: " in readme, number
    for name in impl.SYLLABUS:
        assert f"`course/{name.replace('.', '/')}.py`" in readme, name
    for words in ("modules 12 and 13", "course scnerf train", "docs/conventions.md"):
        assert words in readme, words
    assert "{" not in readme.replace("transforms_{train,test}.json", "")  # all filled in
    assert re.search(r"^\| total \| \d+ \| \d+ \|$", readme, re.MULTILINE)
    for words in ("solutions", "instructor", "gradescope", "COURSE_IMPL", "make_stubs"):
        assert words not in readme.lower(), words


def test_what_a_student_reads_never_points_at_the_reference(release):
    # The stubs and the notebooks are what a student reads (what the commands print is
    # checked by the tests below).
    paths = [*release.glob("course/sfm/*.py"), *release.glob("notebooks/*.ipynb")]
    assert len(paths) > 10
    for path in paths:
        text = path.read_text()
        for words in ("--solutions", "COURSE_IMPL=solutions", "solutions/", "make_stubs"):
            assert words not in text, (path.relative_to(release), words)


# --- The release grades on its own ---------------------------------------------------


def test_the_release_imports_its_own_course_package(release):
    done = run("-c", "import course; print(course.__file__)", cwd=release)
    assert Path(done.stdout.strip()).resolve() == (release / "course" / "__init__.py").resolve()


def test_the_stubs_fail_with_one_line_each_and_no_word_of_the_reference(release):
    results, output = grade(release)
    tests = results["tests"]
    assert len(tests) > 50 and results["score"] == 0
    for test in tests:
        assert test["status"] == "failed", test["name"]
        message = test["output"]
        assert message and "\n" not in message and "Traceback" not in message, test
    everything = output + json.dumps(results)
    assert "--solutions" not in everything and "solutions/" not in everything
    assert "ModuleNotFoundError" not in everything
    # The grader found the release's own files, not those of the course's tree.
    assert "grading course/ (your code)" in output
    assert str(ROOT / "course") not in everything


def test_no_solutions_option_or_reference_in_a_release(release):
    done = run("-m", "pytest", "course/", "--solutions", cwd=release)
    assert done.returncode != 0 and "unrecognized arguments: --solutions" in done.stderr
    for args in (("-m", "pytest", "--help"), ("-m", "course", "--help")):
        text = run(*args, cwd=release).stdout
        assert "--solutions" not in text and "reference" not in text, args
    commands = run("-m", "course", "--help", cwd=release).stdout
    for command in ("release", "gradescope", "grade-batch"):
        assert command not in commands
    for command in ("figures", "grade", "data", "sfm"):
        text = run("-m", "course", command, "--help", cwd=release).stdout
        assert "--solutions" not in text and "reference" not in text, command
    done = run("-m", "course", "release", "--out", "x", cwd=release)
    assert done.returncode == 2 and "invalid choice: 'release'" in done.stderr


def test_course_impl_solutions_in_a_release_is_a_one_line_error(release, tmp_path):
    env = {"COURSE_IMPL": "solutions"}
    done = run("-m", "pytest", "course/", cwd=release, env=env)
    assert done.returncode != 0
    assert "COURSE_IMPL=solutions: there is no reference here" in done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    done = run("-m", "course", "figures", "--out", str(tmp_path), cwd=release, env=env)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert "COURSE_IMPL=solutions: there is no reference here" in done.stderr


def test_a_correct_module_1_scores_full_marks_in_the_release(release_copy):
    shutil.copy(ROOT / "solutions/sfm/fundamental.py", release_copy / "course/sfm/fundamental.py")
    results, output = grade(release_copy)
    modules = by_module(results)
    assert all(t["status"] == "passed" for t in modules[1]), [
        t["output"] for t in modules[1] if t["status"] != "passed"
    ]
    assert results["score"] == sum(t["max_score"] for t in modules[1])
    assert all(t["status"] == "failed" for n, tests in modules.items() if n > 1 for t in tests)
    assert "--solutions" not in output and "ModuleNotFoundError" not in output


def dependents(name: str) -> set[int]:
    """The modules whose files import exercise ``name``, directly or through another."""
    found: set[str] = set()
    changed = True
    while changed:
        changed = False
        for other in impl.SYLLABUS:
            imports = set(impl.exercise_imports(other))
            if other not in found and imports & (found | {name}):
                found.add(other)
                changed = True
    return {impl.SYLLABUS[other] for other in found}


def test_a_syntax_error_in_module_1_fails_only_the_modules_that_import_it(release_copy):
    path = release_copy / "course/sfm/fundamental.py"
    path.write_text(path.read_text() + "\ndef broken(:\n")
    results, output = grade(release_copy)
    importing = dependents("sfm.fundamental")
    assert importing >= {2}, importing
    for number, tests in by_module(results).items():
        for test in tests:
            assert test["status"] == "failed" and "\n" not in test["output"], test
            if number == 1:
                expected = "course/sfm/fundamental.py does not import: SyntaxError"
            elif number in importing:
                expected = "cannot be graded until"
                # A 0-point test of the student's whole chain imports the broken file itself.
                if test["max_score"] == 0 and "does not import: SyntaxError" in test["output"]:
                    expected = "course/sfm/fundamental.py does not import: SyntaxError"
            else:
                expected = "is not implemented yet"
            assert expected in test["output"], (number, test["output"])
    everything = output + json.dumps(results)
    assert "ModuleNotFoundError" not in everything and "'solutions'" not in everything
    assert "--solutions" not in everything


# --- Bad input -------------------------------------------------------------------------


def test_release_refuses_a_non_empty_folder_unless_forced(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    done = run("-m", "course", "release", "--out", str(out), cwd=ROOT)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"course release: {out} is not empty (--force empties it first)"
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    done = run("-m", "course", "release", "--out", str(out), "--force", cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not (out / "notes.txt").exists() and (out / "course" / "sfm").is_dir()


def test_release_refuses_to_write_into_the_course_tree():
    done = run("-m", "course", "release", "--out", str(ROOT / "course" / "x"), cwd=ROOT)
    assert done.returncode == 2 and "inside the course's own course/" in done.stderr
    assert not (ROOT / "course" / "x").exists()
