"""``course grade-batch SUBMISSIONS/ --out grades.csv [--jobs N]``: grade a class without
Gradescope.

Every entry of ``SUBMISSIONS/`` is one student's submission, named after the student: a
folder, or a ``.zip`` (unpacked into a temporary folder). Each is graded in isolation, as
Gradescope's ``run_autograder`` grades it (one implementation for both:
:mod:`course.instructor.submission`): a fresh temporary copy of the course's tree, with
``solutions/`` so the reference stands in for an earlier file, receives only that
submission's exercise files, and ``pytest course/`` runs on it in a process of its own,
``jobs`` of them at a time, each stopped after ``timeout_s``.

``grades.csv`` has one row per submission: ``name``, the points of every module (one column
per module, headed by its label), ``total``, ``possible``, ``status`` (``graded`` or
``error: <reason>``) and ``seconds``. ``case_seed`` (``--case-seed``, default
``COURSE_CASE_SEED`` of the environment, else the visible cases) chooses the cases.
"""

from __future__ import annotations

import csv
import os
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from course import impl
from course.instructor.submission import failure_reason, grade_submission

MAX_DEFAULT_JOBS = 8
DEFAULT_TIMEOUT_S = 600.0
# One thread per grading process: N processes in parallel should use N cores, not N^2.
SINGLE_THREADED = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                          "MKL_NUM_THREADS")}  # fmt: skip


class BatchError(Exception):
    """The batch cannot be graded (one line, for the command line)."""


@dataclass
class Grade:
    name: str
    modules: dict[str, float] = field(default_factory=dict)  # module label -> points
    total: float = 0.0
    possible: float = 0.0
    status: str = "graded"
    seconds: float = 0.0


def default_jobs() -> int:
    return max(1, min(os.cpu_count() or 1, MAX_DEFAULT_JOBS))


def find_submissions(folder: Path) -> list[tuple[str, Path]]:
    """(name, path) of every folder and ``.zip`` in ``folder``, by name."""
    entries = []
    for path in sorted(Path(folder).iterdir()):
        if path.name.startswith(".") or path.name == "__MACOSX":
            continue
        if path.is_dir() or (path.is_file() and path.suffix.lower() == ".zip"):
            entries.append((path.stem if path.is_file() else path.name, path))
    names = [name for name, _ in entries]
    # A folder and a zip of the same student keep their full names apart.
    return [(p.name if names.count(n) > 1 else n, p) for n, p in entries]


def _module_of(test_name: str) -> str:
    """'Module 1: fundamental matrix' of 'Module 1: fundamental matrix: test_rank_two'."""
    return test_name.rsplit(": ", 1)[0]


def grade_one(name: str, path: Path, case_seed: int | None, timeout_s: float, env) -> Grade:
    """Grade the submission at ``path`` (a folder or a zip)."""
    start = time.perf_counter()
    grade = Grade(name)
    with tempfile.TemporaryDirectory(prefix="course-batch-") as scratch:
        folder = path
        if path.is_file():
            folder = Path(scratch) / "submission"
            try:
                with zipfile.ZipFile(path) as archive:
                    archive.extractall(folder)  # names with '..' or a root are made safe
            except (zipfile.BadZipFile, OSError, ValueError) as error:
                grade.status = f"error: {path.name} is not a readable zip ({error})"
        if grade.status == "graded":
            results = grade_submission(
                impl.ROOT, folder, case_seed=case_seed, timeout_s=timeout_s, extra_env=env
            )
            reason = failure_reason(results)
            if reason:
                grade.status = f"error: {reason}"
            else:
                for test in results["tests"]:
                    module = _module_of(test["name"])
                    grade.modules[module] = grade.modules.get(module, 0.0) + test["score"]
                    grade.possible += test["max_score"]
                grade.total = float(results["score"])
    grade.seconds = time.perf_counter() - start
    return grade


def write_csv(grades: list[Grade], out: Path) -> list[str]:
    """Write ``grades`` (in their order) to ``out``; return the module columns."""
    modules: list[str] = []
    for grade in grades:
        modules += [module for module in grade.modules if module not in modules]
    possible = max((grade.possible for grade in grades), default=0.0)
    partial = out.with_name(out.name + ".part")
    with partial.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["name", *modules, "total", "possible", "status", "seconds"])
        for grade in grades:
            points = [f"{grade.modules[m]:g}" if m in grade.modules else "" for m in modules]
            writer.writerow(
                [grade.name, *points, f"{grade.total:g}", f"{grade.possible or possible:g}",
                 grade.status, f"{grade.seconds:.1f}"]
            )  # fmt: skip
    partial.replace(out)
    return modules


def grade_batch(
    folder: Path,
    out: Path,
    jobs: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    case_seed: int | None = None,
    log=print,
) -> list[Grade]:
    """Grade every submission in ``folder`` and write ``out`` (see the module docstring)."""
    from tqdm import tqdm

    if not impl.has_reference():
        raise BatchError(f"{impl.ROOT}/solutions/ is missing: grading needs the reference")
    submissions = find_submissions(folder)
    if not submissions:
        raise BatchError(f"{folder} holds no submission (a folder or a .zip per student)")
    jobs = jobs or default_jobs()
    env = SINGLE_THREADED if jobs > 1 else {}
    start = time.perf_counter()
    grades: dict[str, Grade] = {}
    with (
        ThreadPoolExecutor(max_workers=jobs) as pool,
        tqdm(total=len(submissions), unit="submission", desc="grading") as bar,
    ):
        futures = {
            pool.submit(grade_one, name, path, case_seed, timeout_s, env): name
            for name, path in submissions
        }
        for future in as_completed(futures):
            grade = future.result()
            grades[grade.name] = grade
            if grade.status == "graded":
                line = f"{grade.name}: {grade.total:g} of {grade.possible:g}"
            else:
                line = f"{grade.name}: {grade.status}"
            bar.write(f"{line} ({grade.seconds:.1f} s)")
            bar.update()
    ordered = [grades[name] for name, _ in submissions]
    write_csv(ordered, out)
    errors = sum(grade.status != "graded" for grade in ordered)
    graded = [grade for grade in ordered if grade.status == "graded"]
    mean = sum(grade.total for grade in graded) / len(graded) if graded else 0.0
    possible = max((grade.possible for grade in ordered), default=0.0)
    log(
        f"graded {len(ordered)} submission{'s' if len(ordered) != 1 else ''} in "
        f"{time.perf_counter() - start:.0f} s with {jobs} job{'s' if jobs != 1 else ''}"
        f" ({errors} with errors); mean total {mean:.1f} of {possible:g}; wrote {out}"
    )
    return ordered
