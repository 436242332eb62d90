"""Grading one submission in isolation: used by Gradescope's ``run_autograder`` and by
``course grade-batch``.

A submission is a folder (an unpacked upload). Its exercise files are found by name: the
repository layout ``course/sfm/ransac.py`` (or ``sfm/ransac.py``) and bare files such as
``ransac.py`` at the top or anywhere below are all accepted. Only those files are taken;
a student's tests, grader or other files are never used. They are copied into a fresh
copy of the source tree (``course/`` with the grader and its tests, ``solutions/`` so the
reference stands in for an earlier file, ``data_synthetic/``, ``pyproject.toml``), where
``pytest course/ --gradescope`` runs in a process of its own.

Whatever happens, a valid Gradescope ``results.json`` is written: when grading itself
fails (a crash of pytest, the time limit), it has score 0 and says why.

Usage (what ``run_autograder`` runs)::

    python -m course.instructor.submission --source SRC --submission DIR --results PATH \\
        [--case-seed N] [--timeout S]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from course.impl import EXERCISE_PACKAGES  # the packages whose files a submission replaces

# What a grading tree holds, copied from the source tree.
TREE = ("course", "solutions", "data_synthetic", "tools", "pyproject.toml", "README.md")
DEFAULT_TIMEOUT_S = 540.0  # under Gradescope's default limit of 10 minutes
_SKIP_DIRS = {"__pycache__", "__MACOSX", ".git", ".ipynb_checkpoints", ".venv", "venv"}


def exercise_files(source: Path) -> list[str]:
    """The exercise files a student writes, relative to ``source``: ``course/sfm/ransac.py``..."""
    found = []
    for package in EXERCISE_PACKAGES:
        folder = source / "course" / package
        if folder.is_dir():
            found += [
                f"course/{package}/{path.name}"
                for path in sorted(folder.glob("*.py"))
                if path.name != "__init__.py"
            ]
    return found


@dataclass
class Found:
    """The submission's file for each exercise file, and notes about the choice."""

    files: dict[str, Path] = field(default_factory=dict)  # "course/sfm/x.py" -> file
    notes: list[str] = field(default_factory=list)


def _candidates(submission: Path) -> list[Path]:
    """Every regular ``.py`` file below ``submission`` (no links, no hidden folders)."""
    found = []
    for folder, dirs, files in os.walk(submission):
        dirs[:] = sorted(d for d in dirs if d not in _SKIP_DIRS and not d.startswith("."))
        for name in sorted(files):
            path = Path(folder, name)
            if name.endswith(".py") and not path.is_symlink() and path.is_file():
                found.append(path)
    return found


def find_exercise_files(submission: Path, source: Path) -> Found:
    """Match the files of ``submission`` to the exercise files of ``source``.

    A file matches an exercise file by its name; where several do, the one whose path ends
    like the repository's (``course/sfm/x.py``, then ``sfm/x.py``) wins, then the one
    nearest the top. A bare name that two packages share would need its package folder.
    """
    targets = exercise_files(source)
    by_name: dict[str, list[str]] = {}
    for target in targets:
        by_name.setdefault(Path(target).name, []).append(target)
    ranked: dict[str, list[tuple[int, int, str, Path]]] = {}
    for path in _candidates(submission):
        parts = path.relative_to(submission).parts
        for target in by_name.get(path.name, []):
            package = Path(target).parent.name
            if parts[-3:] == ("course", package, path.name):
                rank = 0
            elif parts[-2:] == (package, path.name):
                rank = 1
            elif len(by_name[path.name]) == 1:
                rank = 2
            else:
                continue  # ambiguous without its package folder
            ranked.setdefault(target, []).append((rank, len(parts), "/".join(parts), path))
    found = Found()
    for target in targets:
        options = sorted(ranked.get(target, []), key=lambda option: option[:3])
        if not options:
            continue
        found.files[target] = options[0][3]
        if len(options) > 1:
            others = ", ".join(option[2] for option in options[1:])
            found.notes.append(f"{target}: graded {options[0][2]}, ignored {others}")
    return found


def copy_tree(source: Path, destination: Path) -> Path:
    """A fresh grading tree: the parts of ``source`` named in ``TREE``."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".ipynb_checkpoints")
    destination.mkdir(parents=True, exist_ok=True)
    for name in TREE:
        path = source / name
        if path.is_dir():
            shutil.copytree(path, destination / name, ignore=ignore)
        elif path.is_file():
            shutil.copy2(path, destination / name)
    return destination


def put_in(found: Found, tree: Path) -> None:
    """Copy the submission's exercise files (their bytes only) into ``tree``."""
    for target, path in found.files.items():
        shutil.copyfile(path, tree / target)


def failed_results(reason: str, output: str = "") -> dict:
    """A valid Gradescope results.json for a submission that could not be graded."""
    text = f"The autograder could not grade this submission: {reason}"
    return {
        "score": 0.0,
        "output": text + (f"\n\n{output}" if output else ""),
        "visibility": "visible",
        "stdout_visibility": "hidden",
        "tests": [
            {
                "name": "grading",
                "score": 0.0,
                "max_score": 0.0,
                "status": "failed",
                "output": text,
                "visibility": "visible",
            }
        ],
    }


def failure_reason(results: dict) -> str | None:
    """The reason a submission could not be graded, for results from :func:`failed_results`."""
    tests = results.get("tests") or []
    if len(tests) == 1 and tests[0].get("name") == "grading":
        return tests[0].get("output", "").split(": ", 1)[-1]
    return None


def check_results(results: object) -> str | None:
    """Why ``results`` is not a Gradescope results.json as the grader writes it, or None."""
    if not isinstance(results, dict):
        return "results.json is not an object"
    score, tests = results.get("score"), results.get("tests")
    if not isinstance(score, int | float) or isinstance(score, bool):
        return "results.json has no numeric score"
    if not isinstance(tests, list) or not tests:
        return "results.json has no tests"
    for test in tests:
        if not isinstance(test, dict) or not {"name", "score", "max_score"} <= test.keys():
            return "a test in results.json lacks its name, score or max_score"
        if not 0 <= test["score"] <= test["max_score"]:
            return f"test {test['name']!r} scored {test['score']} of {test['max_score']}"
    if abs(score - sum(test["score"] for test in tests)) > 1e-9:
        return "the score is not the sum of the tests' scores"
    return None


@dataclass
class GraderRun:
    """One run of the autograder in a tree: pytest's exit status, what it printed, and the
    results.json it wrote (None, with ``problem`` saying why, when there is none)."""

    returncode: int
    output: str
    results: dict | None
    problem: str = ""


def run_grader(
    tree: Path,
    *pytest_args: str,
    tests: tuple[str, ...] = ("course/",),
    env: dict[str, str] | None = None,
    timeout_s: float | None = None,
    python: str | None = None,
) -> GraderRun:
    """Run the autograder, ``pytest course/ --gradescope`` (or the test files ``tests``),
    in ``tree`` in a process of its own.

    Raises ``subprocess.TimeoutExpired`` past ``timeout_s`` and ``OSError`` when the
    process cannot start.
    """
    with tempfile.TemporaryDirectory(prefix="course-grader-") as scratch:
        path = Path(scratch) / "results.json"
        command = [python or sys.executable, "-m", "pytest", *tests, "-q"]
        command += ["-p", "no:cacheprovider", "--gradescope", str(path), *pytest_args]
        done = subprocess.run(
            command,
            cwd=tree,
            env=env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            errors="replace",
            timeout=timeout_s,
        )
        output = done.stdout + done.stderr
        try:
            results = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            return GraderRun(done.returncode, output, None, str(error))
    return GraderRun(done.returncode, output, results)


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def grade_submission(
    source: Path,
    submission: Path,
    *,
    case_seed: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    python: str | None = None,
    extra_env: dict[str, str] | None = None,
) -> dict:
    """Grade ``submission`` (a folder) against the source tree ``source``; the results.

    The grading tree is a temporary copy, removed afterwards. ``case_seed`` sets
    ``COURSE_CASE_SEED`` (the hidden cases); None keeps the environment's value.
    ``extra_env`` is added to the environment of the grading process.
    """
    source, submission = Path(source).resolve(), Path(submission).resolve()
    if not submission.is_dir():
        return failed_results(f"{submission} is not a folder")
    start = time.perf_counter()
    found = find_exercise_files(submission, source)
    env = {k: v for k, v in os.environ.items() if k not in ("COURSE_IMPL", "PYTHONPATH")}
    if case_seed is not None:
        env["COURSE_CASE_SEED"] = str(case_seed)
    env.update(extra_env or {})
    with tempfile.TemporaryDirectory(prefix="course-grading-") as scratch:
        tree = copy_tree(source, Path(scratch) / "tree")
        put_in(found, tree)
        try:
            run = run_grader(tree, env=env, timeout_s=timeout_s, python=python)
        except subprocess.TimeoutExpired:
            return failed_results(f"grading took longer than {timeout_s:g} s and was stopped")
        except OSError as error:
            return failed_results(f"the grader could not start: {error}")
    output, results = run.output, run.results
    if run.returncode not in (0, 1):  # 0: all passed, 1: some failed
        return failed_results(f"pytest exited with status {run.returncode}", _tail(output))
    if results is None:
        return failed_results(f"no valid results.json ({run.problem})", _tail(output))
    problem = check_results(results)
    if problem:
        return failed_results(problem, _tail(output))
    if found.files:
        taken = "files graded from the submission:" + "".join(
            f"\n  {target} <- {path.relative_to(submission).as_posix()}"
            for target, path in found.files.items()
        )
    else:
        names = ", ".join(Path(target).name for target in exercise_files(source))
        taken = f"no exercise file found in the submission (looked for {names})"
    notes = [taken, *found.notes]
    results["output"] = "\n".join(notes) + "\n\n" + results.get("output", "")
    results["execution_time"] = round(time.perf_counter() - start, 3)
    return results


def write_results(results: dict, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m course.instructor.submission",
        description="Grade one submission in a fresh copy of the source tree and write "
        "Gradescope's results.json (score 0 with the reason when grading fails).",
    )
    parser.add_argument("--source", type=Path, required=True, help="the source tree")
    parser.add_argument("--submission", type=Path, required=True, help="the student's files")
    parser.add_argument("--results", type=Path, required=True, help="results.json to write")
    parser.add_argument("--case-seed", type=int, default=None, help="COURSE_CASE_SEED to use")
    parser.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="seconds for the whole grading"
    )
    args = parser.parse_args(argv)
    try:
        results = grade_submission(
            args.source, args.submission, case_seed=args.case_seed, timeout_s=args.timeout
        )
    except Exception as error:  # the results must be written whatever went wrong
        results = failed_results(f"{type(error).__name__}: {error}")
    write_results(results, args.results)
    print(f"score {results['score']:g}; wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
