"""``course release --out DIR``: write the repository a student receives.

The release holds ``course/`` as it is (the generated stubs, the provided code, the
autograder and its tests, the figures) minus the instructor-only modules below, the
notebooks with their outputs cleared, ``data_synthetic/``, the pages of ``docs/`` that a
student needs (:data:`STUDENT_DOCS`: the conventions and signatures, the file formats),
and four files written here: ``pyproject.toml`` (the project's, without ``solutions*`` and
``data_real*`` among the packages and the project's test and benchmark extras), a
``Makefile`` with the student targets (setup, grade, test, figures; torch installed as
the project's Makefile does), ``.gitignore`` and a student ``README.md``. There is no
``solutions/``, no ``tests/`` (the project's own), no ``bench/`` and no ``figures/``.

The Makefile, ``.gitignore`` and README are the files ``templates/student_Makefile``,
``templates/student_gitignore`` and ``templates/student_README.md`` beside this module,
filled in with ``str.format`` (a literal brace is doubled in them): the Makefile's
``{torch}`` is the project's ``TORCH_SPEC``, the README's ``{modules}`` the table of
exercise files and ``{points}`` the points per module, from grading the release's stubs.

Without ``solutions/`` the autograder grades each module with the student's own earlier
files, and ``--solutions`` does not exist (``course/conftest.py`` and ``course/cli.py``
offer it only where the reference is present).

The release is built from the instructor's tree only when the stubs are current
(``python -m solutions.make_stubs --check``), and never into a non-empty folder unless
``force`` (which empties it first).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from course import impl
from course.instructor.submission import run_grader

# The instructor's package (this one) is never released: the release is the course
# package minus course/instructor/, plus the set-up script that runs before it is installed.
INSTRUCTOR_ONLY = ("course/instructor",)
COPIED = ("course", "data_synthetic", "tools")  # as they are, minus INSTRUCTOR_ONLY
# The pages of docs/ a student needs (the others are for instructors and maintainers).
STUDENT_DOCS = ("docs/conventions.md", "docs/formats.md")
TEMPLATES = Path(__file__).parent / "templates"
IGNORED = ("__pycache__", "*.pyc", ".ipynb_checkpoints", "*.egg-info")


class ReleaseError(Exception):
    """The release cannot be written (one line, for the command line)."""


def template(name: str) -> str:
    """The text of ``templates/<name>``, a ``str.format`` template (literal braces doubled)."""
    return (TEMPLATES / name).read_text()


def torch_spec(root: Path | None = None) -> str:
    """The torch requirement the project's Makefile installs (``TORCH_SPEC ?= ...``)."""
    makefile = Path(root or impl.ROOT) / "Makefile"
    match = re.search(r"^TORCH_SPEC \?= *(\S+)", makefile.read_text(), re.MULTILINE)
    if match is None:
        raise ReleaseError(f"{makefile} sets no TORCH_SPEC")
    return match.group(1)


def _ignore(source_root: Path):
    excluded = {(source_root / path).resolve() for path in INSTRUCTOR_ONLY}
    patterns = shutil.ignore_patterns(*IGNORED)

    def ignore(folder: str, names: list[str]) -> set[str]:
        skipped = set(patterns(folder, names))
        skipped |= {name for name in names if (Path(folder, name).resolve()) in excluded}
        return skipped

    return ignore


def clear_notebook(text: str) -> str:
    """A notebook's JSON with no outputs, execution counts or execution metadata."""
    notebook = json.loads(text)
    for cell in notebook.get("cells", []):
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
        cell.get("metadata", {}).pop("execution", None)
    return json.dumps(notebook, indent=1, ensure_ascii=False) + "\n"


def student_pyproject(text: str) -> str:
    """The project's pyproject.toml for a release: no solutions or data_real package, no
    project extras."""
    text, count = re.subn(r'"solutions\*",\s*', "", text)
    if count != 1:
        raise ReleaseError('pyproject.toml: no "solutions*" in the packages to take out')
    # data_real serves the project's own tests and benchmarks, and is not released.
    text = re.sub(r',\s*"data_real\*"', "", text)
    text = re.sub(
        r'^description = ".*"$',
        'description = "Structure from Motion implemented by hand: exercises and autograder."',
        text,
        flags=re.MULTILINE,
    )
    # The instructor's templates are not released, nor is their package-data entry.
    text = re.sub(r'^(#.*\n)*"course\.instructor" = .*\n', "", text, flags=re.MULTILINE)
    # The test and benchmark extras serve the project's own tests/ and bench/.
    text = re.sub(r"^\[project\.optional-dependencies\]\n.*?(?=^\[)", "", text, flags=re.M | re.S)
    lines = [
        line
        for line in text.splitlines()
        if not (line.lstrip().startswith("#") and re.search(r"solutions|tests/|bench", line))
    ]
    return "\n".join(lines) + "\n"


def _module_table(root: Path) -> str:
    rows = ["| module | exercise file | notebook |", "| --- | --- | --- |"]
    notebooks = {path.name[:2]: path.name for path in (root / "notebooks").glob("*.ipynb")}
    for name, number in impl.SYLLABUS.items():
        notebook = notebooks.get(f"{number:02d}")
        rows.append(
            f"| {number} | `course/{name.replace('.', '/')}.py` | "
            + (f"`notebooks/{notebook}` |" if notebook else "- |")
        )
    return "\n".join(rows)


def _points_table(release: Path) -> str:
    """The points of every module, from grading the release's own stubs."""
    env = {k: v for k, v in os.environ.items() if k not in ("COURSE_IMPL", "COURSE_CASE_SEED")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    run = run_grader(release, env=env)
    if run.results is None:
        tail = run.output.strip().splitlines()[-1:] or [""]
        raise ReleaseError(f"the release's autograder did not run: {tail[0]}")
    tests = run.results["tests"]
    points: dict[str, list[float]] = {}
    for test in tests:
        module = test["name"].rsplit(": ", 1)[0]
        row = points.setdefault(module, [0.0, 0])
        row[0] += test["max_score"]
        row[1] += 1
    rows = ["| module | points | tests |", "| --- | --- | --- |"]
    rows += [f"| {module} | {p:g} | {n} |" for module, (p, n) in points.items()]
    total = sum(p for p, _ in points.values())
    rows.append(f"| total | {total:g} | {sum(n for _, n in points.values())} |")
    return "\n".join(rows)


def _check_out(out: Path, root: Path, force: bool) -> None:
    resolved = out.resolve()
    if resolved == root or resolved in root.parents:
        raise ReleaseError(f"{out} holds the course's own tree")
    inside = resolved.relative_to(root).parts[0] if root in resolved.parents else None
    if inside in ("course", "solutions", "notebooks", "data_synthetic", "tests", "bench", "tools"):
        raise ReleaseError(f"{out} is inside the course's own {inside}/")
    if out.exists() and not out.is_dir():
        raise ReleaseError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ReleaseError(f"{out} is not empty (--force empties it first)")
        for path in out.iterdir():
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()


def write_release(out: Path, force: bool = False, log=print) -> Path:
    """Write the student release into ``out`` (see the module docstring)."""
    root = impl.ROOT
    out = Path(out)
    if not impl.has_reference():
        raise ReleaseError(f"{root}/solutions/ is missing: a release is built from the reference")
    _check_out(out, root, force)
    from solutions.make_stubs import out_of_date

    stale = out_of_date()
    if stale:
        raise ReleaseError(
            f"the stubs are out of date ({', '.join(stale)}): run python -m solutions.make_stubs"
        )
    out.mkdir(parents=True, exist_ok=True)
    for name in COPIED:
        shutil.copytree(root / name, out / name, ignore=_ignore(root), dirs_exist_ok=True)
    # The stubs' banner names the reference they were generated from: not in a release.
    for package in impl.EXERCISE_PACKAGES:
        for stub in sorted((out / "course" / package).glob("*.py")):
            lines = stub.read_text().splitlines(keepends=True)
            kept = [line for line in lines if not line.startswith("# (Generated from solutions/")]
            if kept != lines:
                stub.write_text("".join(kept))
    (out / "notebooks").mkdir()
    for notebook in sorted((root / "notebooks").glob("*.ipynb")):
        (out / "notebooks" / notebook.name).write_text(clear_notebook(notebook.read_text()))
    (out / "pyproject.toml").write_text(student_pyproject((root / "pyproject.toml").read_text()))
    for page in STUDENT_DOCS:
        if not (root / page).is_file():
            raise ReleaseError(f"{root / page} is missing: the release ships it to students")
        (out / page).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(root / page, out / page)
    (out / "Makefile").write_text(template("student_Makefile").format(torch=torch_spec(root)))
    (out / ".gitignore").write_text(template("student_gitignore"))
    log(f"grading the release's stubs in {out}/ for the score table of its README ...")
    points = _points_table(out)
    readme = template("student_README.md").format(modules=_module_table(root), points=points)
    (out / "README.md").write_text(readme)
    return out
