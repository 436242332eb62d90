"""The one switch that chooses which implementation runs: the student's or the reference.

Everything that runs exercise code (the autograder, notebooks, figures, the CLI) goes
through :func:`load`, so one setting decides for all of them:

* ``COURSE_IMPL=course`` (the default): the student's files in ``course/``;
* ``COURSE_IMPL=solutions``, or ``--solutions`` on ``pytest course/`` and on every
  ``course`` subcommand: the reference in ``solutions/``.

Exercise modules import each other relatively (``from .fundamental import ...``), so each
tree is self-consistent: the student's RANSAC calls the student's 8-point algorithm.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import sys
import traceback
from pathlib import Path

ENV_VAR = "COURSE_IMPL"
CHOICES = ("course", "solutions")
# The exercise packages: the same files exist in course/ (stubs) and solutions/ (reference).
EXERCISE_PACKAGES = ("sfm", "nerf", "scnerf")
ROOT = Path(__file__).resolve().parent.parent


class ExerciseImportError(ImportError):
    """An exercise file could not be imported (syntax error, failing import, ...)."""


def implementation() -> str:
    """``"course"`` or ``"solutions"``, from ``COURSE_IMPL`` (default ``"course"``)."""
    choice = os.environ.get(ENV_VAR, "course").strip() or "course"
    if choice not in CHOICES:
        raise ValueError(f"{ENV_VAR} must be one of {', '.join(CHOICES)}, got {choice!r}")
    return choice


def use_solutions() -> None:
    """Switch this process (and the processes it starts) to the reference solutions."""
    os.environ[ENV_VAR] = "solutions"


def exercise_file(name: str, tree: str | None = None) -> Path:
    """Path of exercise ``name`` (e.g. ``"sfm.fundamental"``) in ``tree``."""
    return ROOT / (tree or implementation()) / Path(*name.split(".")).with_suffix(".py")


def _relative(path: Path | str) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _failing_exercise(error: BaseException, tree: str) -> str | None:
    """The exercise (dotted name) whose file raised ``error`` while importing, if any."""
    # The deepest frame is last; a SyntaxError names its file itself, deeper than any frame.
    files = [frame.filename for frame in traceback.extract_tb(error.__traceback__)]
    if isinstance(error, SyntaxError) and error.filename:
        files.append(error.filename)
    base = (ROOT / tree).resolve()
    packages = [base / package for package in EXERCISE_PACKAGES]
    for filename in reversed(files):
        path = Path(filename).resolve()
        if path.suffix == ".py" and any(package in path.parents for package in packages):
            return ".".join(path.relative_to(base).with_suffix("").parts)
    return None


def _describe(error: BaseException) -> str:
    if isinstance(error, SyntaxError):
        return f"{type(error).__name__}: {error.msg} (line {error.lineno})"
    return f"{type(error).__name__}: {error}"


def load(name: str):
    """Import exercise ``name`` (e.g. ``"sfm.ransac"``) from the chosen tree.

    Raises :class:`ExerciseImportError` with a one-line reason, naming the exercise file
    that failed (it may be another one that ``name`` imports), when the file does not
    import. The autograder grades a module with stand-ins for the files it imports
    instead: :func:`load_isolated`.
    """
    tree = implementation()
    try:
        return importlib.import_module(f"{tree}.{name}")
    except Exception as error:  # any error raised by student code while importing
        culprit = _failing_exercise(error, tree)
        where = _relative(exercise_file(culprit or name, tree))
        raise ExerciseImportError(f"{where} does not import: {_describe(error)}") from None


# --- Grading one module on its own ----------------------------------------------------


def has_reference() -> bool:
    """Whether the reference ``solutions/`` is here (the instructor's tree, Gradescope)."""
    return (ROOT / "solutions" / "__init__.py").is_file()


def module_number(name: str) -> int | None:
    """The syllabus number of exercise ``name``, e.g. 1 for ``"sfm.fundamental"``."""
    return SYLLABUS.get(name)


# Exercise file -> module of the syllabus; an exercise depends only on earlier ones.
SYLLABUS = {
    "sfm.fundamental": 1,
    "sfm.ransac": 2,
    "sfm.essential": 3,
    "sfm.triangulation": 4,
    "sfm.nonlinear_triangulation": 5,
    "sfm.pnp": 6,
    "sfm.bundle_adjustment": 7,
    "sfm.pipeline": 8,
    "nerf.rays": 9,
    "nerf.encoding": 9,
    "nerf.rendering": 10,
    "nerf.model": 11,
    "scnerf.camera": 12,
    "scnerf.prd": 13,
    "scnerf.curriculum": 13,
}


def exercise_imports(name: str, tree: str = "course") -> list[str]:
    """The other exercises that the file of ``name`` imports (relatively or by full name)."""
    path = exercise_file(name, tree)
    package = name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1 and node.module:
                found.append(f"{package}.{node.module}")
            elif node.level == 1:  # from . import ransac
                found += [f"{package}.{alias.name}" for alias in node.names]
            elif node.level == 0 and node.module and node.module.startswith(f"{tree}."):
                found.append(node.module.split(".", 1)[1])
        elif isinstance(node, ast.Import):
            found += [a.name.split(".", 1)[1] for a in node.names if a.name.startswith(f"{tree}.")]
    exercises = {f"{package}.{p.stem}" for p in (ROOT / tree / package).glob("*.py")}
    return [dep for dep in dict.fromkeys(found) if dep in exercises and dep != name]


def load_isolated(name: str, stand_in, prepare=None):
    """A fresh copy of the student's exercise ``name``, its exercise imports bound to
    ``stand_in(dep)``.

    The file of ``course/<name>.py`` is executed as a new module object while
    ``sys.modules`` holds ``stand_in(dep)`` for every exercise ``dep`` it imports (the
    reference, or the student's own module), then ``sys.modules`` is put back: the
    student's other files, and other tests, never see this copy. ``prepare(module)``, if
    given, runs on the executed module before it is returned.
    """
    path = exercise_file(name, "course")
    try:
        dependencies = exercise_imports(name)
    except SyntaxError as error:
        raise ExerciseImportError(
            f"{_relative(path)} does not import: {_describe(error)}"
        ) from None
    full = f"course.{name}"
    importlib.import_module(full.rsplit(".", 1)[0])  # the package, e.g. course.sfm
    saved = {key: sys.modules.get(key) for key in [full] + [f"course.{d}" for d in dependencies]}
    try:
        for dependency in dependencies:
            sys.modules[f"course.{dependency}"] = stand_in(dependency)
        spec = importlib.util.spec_from_file_location(full, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module  # dataclasses and pickling look their module up here
        try:
            spec.loader.exec_module(module)
        except Exception as error:
            raise ExerciseImportError(
                f"{_relative(path)} does not import: {_describe(error)}"
            ) from None
    finally:
        for key, value in saved.items():
            if value is None:
                sys.modules.pop(key, None)
            else:
                sys.modules[key] = value
    if prepare is not None:
        prepare(module)
    return module
