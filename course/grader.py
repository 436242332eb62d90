"""The autograder: points, short diagnostics, the score table and Gradescope's results.json.

Autograder tests live in ``course/tests/`` and are run with ``pytest course/``. They
reach the code under test only through :func:`exercise`, which imports lazily (so a
broken file never stops collection) and wraps every function so that a student's
mutation of an input array is caught. :func:`short_failure` turns whatever went wrong
into the one or few lines a student sees; ``course/conftest.py`` wires this module into
pytest.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import json
import re
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from . import impl

DEFAULT_TIMEOUT_S = 60.0
MAX_MESSAGE_CHARS = 600


class GradingFailure(AssertionError):
    """A test's verdict about student code, shown to the student as is."""


def _copy(value):
    if isinstance(value, np.ndarray):
        return value.copy()
    if type(value).__module__ == "torch" and hasattr(value, "clone"):
        return value.detach().clone()
    return None


def _same(before, after) -> bool:
    if isinstance(before, np.ndarray):
        return before.shape == after.shape and np.array_equal(before, after, equal_nan=True)
    if before.shape != after.shape:
        return False
    return bool((before.eq(after) | (before.isnan() & after.isnan())).all())


# --- Watching the student's functions while they run --------------------------------
#
# Every function of a student's exercise file is wrapped (in its module's namespace, so
# calls between the student's own functions go through the wrapper too). The wrapper
#  * fails at once when the function timed out in an earlier test (one hang costs one
#    time-out, not one per test);
#  * names the function that changed a test's input array in place, even when a caller
#    passed the array on to it;
#  * labels an exception with the function and module it left, so that a failure inside
#    an earlier module's function is reported against that module.

_TRACKED: dict = {}  # code object of a student function -> (name, path)
_HUNG: dict[tuple[str, str], float] = {}  # (path, name) -> the time-out it ran past
_PROTECTED: list[tuple[np.ndarray, np.ndarray]] = []  # a test's input arrays, and copies


def _parameter_names(function) -> list[str]:
    try:
        return list(inspect.signature(function).parameters)
    except (TypeError, ValueError):
        return []


def _named_arguments(parameters: list[str], args, kwargs) -> list[tuple[str, object]]:
    """(name, value) of every argument of a call, named by ``parameters`` where it can."""
    names = parameters + [f"argument {i + 1}" for i in range(len(args))]
    return list(zip(names, args, strict=False)) + list(kwargs.items())


def _changed_in_place(display: str, before: list) -> None:
    """Fail naming ``display`` if an array of ``before`` (name, array, copy) changed."""
    for name, array, snapshot in before:
        if not _same(snapshot, array):
            raise GradingFailure(
                f"{display} modified its argument {name} in place; "
                "work on a copy (e.g. x = x.copy() or x - c instead of x -= c)"
            )


def _track(function, name: str, path: str, module: int | None):
    """``function`` wrapped as described above; ``module`` is its syllabus number."""
    _TRACKED[function.__code__] = (name, path)
    display = f"{name} ({path})"
    parameters = _parameter_names(function)

    @functools.wraps(function)
    def tracked(*args, **kwargs):
        if (path, name) in _HUNG:
            hung = GradingFailure(
                f"{name} did not return within {_HUNG[path, name]:g} s in an earlier test"
            )
            hung.course_origin = (name, path, module)
            raise hung
        watched = []
        if _PROTECTED:
            for arg_name, value in _named_arguments(parameters, args, kwargs):
                if isinstance(value, np.ndarray):
                    for array, snapshot in _PROTECTED:
                        if value is array or np.may_share_memory(value, array):
                            watched.append((arg_name, array, snapshot))
        try:
            result = function(*args, **kwargs)
        except Exception as error:
            if not hasattr(error, "course_origin"):
                try:
                    error.course_origin = (name, path, module)
                except AttributeError:  # an exception type without a __dict__
                    pass
            raise
        try:
            _changed_in_place(display, watched)
        except GradingFailure as error:
            error.course_origin = (name, path, module)
            raise
        return result

    return tracked


def track_module(module) -> None:
    """Wrap, in place, every function that the student's ``module`` defines."""
    if getattr(module, "__course_tracked__", False):
        return
    path = impl._relative(module.__file__)
    name = module.__name__.split(".", 1)[1]
    number = impl.module_number(name)
    for attribute, value in list(vars(module).items()):
        if inspect.isfunction(value) and value.__module__ == module.__name__:
            setattr(module, attribute, _track(value, attribute, path, number))
    module.__course_tracked__ = True


def _guard_inputs(function, display: str):
    """Wrap ``function`` so that changing an array argument in place fails the test."""

    parameters = _parameter_names(function)

    @functools.wraps(function)
    def guarded(*args, **kwargs):
        named = _named_arguments(parameters, args, kwargs)
        snapshots = [(name, value, _copy(value)) for name, value in named]
        protected = [(v, b) for _, v, b in snapshots if isinstance(v, np.ndarray)]
        _PROTECTED.extend(protected)
        try:
            result = function(*args, **kwargs)
        finally:
            del _PROTECTED[len(_PROTECTED) - len(protected) :]
        _changed_in_place(display, [s for s in snapshots if s[2] is not None])
        return result

    return guarded


# --- The code under test, and the code it builds on ----------------------------------

_UNDER_TEST: dict = {}


def _earlier(dependency: str):
    """What stands in for exercise ``dependency`` while another module is graded."""
    if impl.has_reference():
        return importlib.import_module(f"solutions.{dependency}")
    module = impl.load(dependency)
    track_module(module)
    return module


def _stand_in_for(name: str):
    def stand_in(dependency: str):
        try:
            return _earlier(dependency)
        except impl.ExerciseImportError as error:
            here = impl._relative(impl.exercise_file(name, "course"))
            there = impl._relative(impl.exercise_file(dependency, "course"))
            number = impl.module_number(dependency)
            label = f" (module {number})" if number else ""
            raise impl.ExerciseImportError(
                f"{here} cannot be graded until {there}{label} imports: "
                + str(error).split(" does not import: ", 1)[-1]
            ) from None

    return stand_in


def module_under_test(name: str):
    """Exercise ``name`` as graded: the student's file, the earlier modules it imports
    replaced by the reference where it is present (so each module's points measure its
    own code), else by the student's own files."""
    if impl.implementation() != "course":
        return impl.load(name)
    if name not in _UNDER_TEST:
        _UNDER_TEST[name] = impl.load_isolated(name, _stand_in_for(name), prepare=track_module)
    return _UNDER_TEST[name]


_CHAINS: dict = {}


def student_chain(name: str, student: frozenset[str] | set[str] | None = None):
    """Exercise ``name`` with the student's files for the exercises in ``student`` (all of
    them when None) and the reference for the others: the integration check."""
    key = (name, None if student is None else frozenset(student))
    if key in _CHAINS:
        return _CHAINS[key]

    def stand_in(dependency: str):
        if student is None or dependency in student:
            return student_chain(dependency, student)
        return importlib.import_module(f"solutions.{dependency}")

    _CHAINS[key] = impl.load_isolated(name, stand_in, prepare=track_module)
    return _CHAINS[key]


class Exercise:
    """Lazy handle on an exercise module, e.g. ``exercise("sfm.fundamental")``.

    Attribute access imports the module (see :func:`module_under_test`) and returns the
    function wrapped by :func:`_guard_inputs`.
    """

    def __init__(self, name: str, earlier: bool = False):
        self.name = name
        self.earlier = earlier

    @property
    def path(self) -> str:
        return str(impl.exercise_file(self.name).relative_to(impl.ROOT))

    def module(self):
        if self.earlier and impl.implementation() == "course":
            return _earlier(self.name)
        return module_under_test(self.name)

    def __getattr__(self, attribute: str):
        if attribute.startswith("__"):
            raise AttributeError(attribute)
        module = self.module()
        try:
            value = getattr(module, attribute)
        except AttributeError:
            raise GradingFailure(f"{self.path} has no function {attribute}") from None
        if inspect.isfunction(value):
            return _guard_inputs(value, f"{attribute} ({self.path})")
        return value


def exercise(name: str) -> Exercise:
    """The exercise module ``name`` under test, e.g. ``exercise("sfm.ransac")``."""
    return Exercise(name)


def earlier_module(name: str) -> Exercise:
    """An earlier module that a test builds on: the reference where it is present."""
    return Exercise(name, earlier=True)


def expect_value_error(function, *args, case: str, **kwargs) -> str:
    """Call ``function`` and fail unless it raises ``ValueError``; return its message.

    ``case`` names the bad input for the student, e.g. ``"7 correspondences"``.
    """
    name = getattr(function, "__name__", "the function")
    try:
        function(*args, **kwargs)
    except ValueError as error:
        return str(error)
    except NotImplementedError:
        raise
    except GradingFailure:
        raise
    except Exception as error:
        raise GradingFailure(
            f"{name} with {case} raised {type(error).__name__} ({error}); "
            "it should raise ValueError with a message saying what is wrong"
        ) from None
    raise GradingFailure(f"{name} with {case} returned normally; it should raise ValueError")


# --- Turning a failure into a short message -----------------------------------------


def _student_frame(tb) -> str | None:
    """'file:line in function' of the deepest traceback frame inside an exercise tree."""
    roots = [(impl.ROOT / tree).resolve() for tree in impl.CHOICES]
    tests = (impl.ROOT / "course" / "tests").resolve()
    where = None
    for frame in traceback.extract_tb(tb):
        path = Path(frame.filename).resolve()
        if any(root in path.parents for root in roots) and tests not in path.parents:
            if path.name not in ("grader.py", "impl.py", "conftest.py"):
                rel = path.relative_to(impl.ROOT)
                where = f"{rel}:{frame.lineno} in {frame.name}"
    return where


def _running_function(tb) -> tuple[str, str] | None:
    """(name, path) of the deepest student function in the traceback ``tb``."""
    found = None
    while tb is not None:
        found = _TRACKED.get(tb.tb_frame.f_code, found)
        tb = tb.tb_next
    return found


def _one_line(error: BaseException, tb) -> str:
    text = str(error).strip()
    if isinstance(error, NotImplementedError | GradingFailure | impl.ExerciseImportError):
        return text or type(error).__name__
    where = _student_frame(tb)
    return f"{type(error).__name__}: {text}" + (f" (at {where})" if where else "")


def short_failure(
    excinfo: pytest.ExceptionInfo, timeout_s: float | None = None, module: int | None = None
) -> str:
    """The few lines a student sees for a failed test (never a full traceback).

    ``module`` is the syllabus number of the module under test: an exception that left a
    function of another (earlier) module is reported against that function and module.
    """
    error = excinfo.value
    text = str(error).strip()
    origin = getattr(error, "course_origin", None)
    if origin is not None and module is not None and origin[2] not in (None, module):
        name, path, number = origin
        message = (
            f"failed in `{name}`, module {number}: fix that first ({_one_line(error, excinfo.tb)})"
        )
    elif isinstance(error, NotImplementedError):
        message = text or f"not implemented yet ({_student_frame(excinfo.tb) or 'unknown place'})"
    elif isinstance(error, impl.ExerciseImportError | GradingFailure):
        message = text
    elif isinstance(error, AssertionError):
        # Our assertions carry their diagnostic as the message; drop pytest's rewrite detail.
        message = text.split("\nassert ")[0].strip() or "assertion failed"
    elif excinfo.typename == "Failed" and text.startswith("Timeout"):
        seconds = timeout_s or DEFAULT_TIMEOUT_S
        running = _running_function(excinfo.tb)
        where = ""
        if running is not None:
            _HUNG[running[1], running[0]] = seconds
            where = f" in {running[0]} ({running[1]})"
        message = (
            f"timed out after {seconds:g} s{where}: an endless loop, or a Python loop over "
            "many points where NumPy would be vectorised?"
        )
    elif excinfo.typename == "Failed":
        message = text
    else:
        message = _one_line(error, excinfo.tb)
    message = re.sub(r"\n\s*\n", "\n", message)
    if len(message) > MAX_MESSAGE_CHARS:
        message = message[: MAX_MESSAGE_CHARS - 3] + "..."
    return message


def module_of(item: pytest.Item) -> int | None:
    """The syllabus number of a test file, from its name: 2 for test_02_ransac.py."""
    match = re.match(r"test_(\d+)_", Path(str(item.fspath)).name)
    return int(match.group(1)) if match else None


# --- Scores ---------------------------------------------------------------------------


@dataclass
class Result:
    nodeid: str
    name: str
    module: str
    points: float
    passed: bool = False
    message: str = ""
    seconds: float = 0.0


@dataclass
class Scoreboard:
    implementation: str
    results: dict[str, Result] = field(default_factory=dict)

    def modules(self) -> list[tuple[str, float, float, int, int]]:
        """(module, earned, possible, passed, tests) in the order the modules were collected."""
        rows: dict[str, list[float]] = {}
        for result in self.results.values():
            row = rows.setdefault(result.module, [0.0, 0.0, 0, 0])
            row[0] += result.points if result.passed else 0.0
            row[1] += result.points
            row[2] += int(result.passed)
            row[3] += 1
        return [(module, *values) for module, values in rows.items()]

    def total(self) -> tuple[float, float]:
        earned = sum(r.points for r in self.results.values() if r.passed)
        return earned, sum(r.points for r in self.results.values())

    def table(self) -> str:
        rows = self.modules()
        width = max([len("module")] + [len(m) for m, *_ in rows] + [len("total")])
        lines = [f"{'module':<{width}}  {'points':>7}  {'of':>5}  {'tests passed':>12}"]
        lines.append("-" * len(lines[0]))
        for module, earned, possible, passed, tests in rows:
            lines.append(f"{module:<{width}}  {earned:>7g}  {possible:>5g}  {passed:>6}/{tests:<5}")
        earned, possible = self.total()
        lines.append("-" * len(lines[0]))
        percent = 100.0 * earned / possible if possible else 0.0
        lines.append(f"{'total':<{width}}  {earned:>7g}  {possible:>5g}  ({percent:.0f}%)")
        return "\n".join(lines)

    def gradescope(self) -> dict:
        """Gradescope's results.json: https://gradescope-autograders.readthedocs.io"""
        tests = [
            {
                "name": f"{r.module}: {r.name}",
                "number": str(i + 1),
                "score": r.points if r.passed else 0.0,
                "max_score": r.points,
                "status": "passed" if r.passed else "failed",
                "output": r.message,
                "execution_time": round(r.seconds, 3),
                "visibility": "visible",
            }
            for i, r in enumerate(self.results.values())
        ]
        earned, _ = self.total()
        return {
            "score": earned,
            "execution_time": round(sum(r.seconds for r in self.results.values()), 3),
            "output": self.table(),
            "visibility": "visible",
            "stdout_visibility": "hidden",
            "tests": tests,
        }

    def write_gradescope(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.gradescope(), indent=2) + "\n")


def module_label(item: pytest.Item) -> str:
    """The first line of the test file's docstring, e.g. 'Module 1: fundamental matrix'."""
    doc = (item.module.__doc__ or "").strip() if item.module else ""
    return doc.splitlines()[0].rstrip(".") if doc else Path(item.fspath).stem


def test_points(item: pytest.Item) -> float:
    marker = item.get_closest_marker("points")
    if marker is None or not marker.args:
        raise pytest.UsageError(
            f"{item.nodeid}: every autograder test needs @pytest.mark.points(n)"
        )
    return float(marker.args[0])


class AutograderPlugin:
    """The pytest hooks of the autograder; registered by ``course/conftest.py``."""

    def __init__(self, config: pytest.Config):
        self.config = config
        self.scores = Scoreboard(impl.implementation())

    def pytest_report_header(self) -> str:
        tree = self.scores.implementation
        who = "the reference solutions" if tree == "solutions" else "your code"
        return f"grading {tree}/ ({who})"

    def pytest_collection_modifyitems(self, items: list[pytest.Item]) -> None:
        timeout = self.config.getoption("--test-timeout")
        for item in items:
            if item.get_closest_marker("timeout") is None:
                item.add_marker(pytest.mark.timeout(timeout, method="signal"))

    def pytest_collection_finish(self, session: pytest.Session) -> None:
        # session.items is final here: what -k or -m deselected is not scored.
        for item in session.items:
            self.scores.results[item.nodeid] = Result(
                item.nodeid, item.name, module_label(item), test_points(item)
            )

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_makereport(self, item: pytest.Item, call: pytest.CallInfo):
        report = yield
        if report.failed and call.excinfo is not None:
            marker = item.get_closest_marker("timeout")
            report.longrepr = short_failure(
                call.excinfo, marker.args[0] if marker else None, module_of(item)
            )
            # What the student's code printed stays out of the report (-s shows it).
            report.sections = [s for s in report.sections if not s[0].startswith("Captured")]
        return report

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        result = self.scores.results.get(report.nodeid)
        if result is None:
            return
        if report.when == "call":
            result.passed = report.passed
            result.seconds = report.duration
        if report.failed:
            result.passed = False
            result.message = str(report.longrepr)

    def pytest_terminal_summary(self, terminalreporter) -> None:
        # The failures were shown above, one short message each; a second list of them
        # ("FAILED ..." lines) would push the score off the screen.
        terminalreporter.reportchars = ""

    def pytest_unconfigure(self, config: pytest.Config) -> None:
        # After pytest's own closing line, so that the score is the last thing shown.
        terminal = config.pluginmanager.get_plugin("terminalreporter")
        if self.scores.results and terminal is not None:
            terminal.section(f"score ({self.scores.implementation}/)")
            terminal.write_line(self.scores.table())

    def pytest_sessionfinish(self) -> None:
        path = self.config.getoption("--gradescope")
        if path:
            self.scores.write_gradescope(path)
