"""Grade the mutants of the mistake table and score the autograder's hints.

``python -m tests.mutants [--root DIR] [--jobs N] [--only ID ...]`` grades every mutant
(each in a copy of the tree at ``DIR``, default this checkout, whose student files are
the reference but for the one mutated file) and prints, per module, how many mutants lose
points and how many are named correctly, then one line per mutant with the points it
cost. ``--all-modules`` grades the whole autograder for each mutant, so that line also
shows what the mistake costs in other modules.

The gradings are forked from one warm process (:class:`WarmGrader`, ``warm.py``), which
has imported NumPy, SciPy, torch and pytest once; each still runs in a fresh copy of the
tree and imports the project's packages from it. ``--cold`` runs each in a fresh
``python -m pytest`` instead, as a submission is graded.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from course.impl import EXERCISE_PACKAGES
from course.instructor.grade_batch import SINGLE_THREADED
from course.instructor.submission import GraderRun, copy_tree, run_grader

from . import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parents[2]
WARM_SCRIPT = Path(__file__).resolve().with_name("warm.py")
GRADING_TIMEOUT_S = 900.0  # a whole grading; the autograder's limit per test is --test-timeout
# The autograder's limit per test in a mutant's grading. No mutant hangs: a limit that a
# slow test could reach on a loaded machine would turn its message into "timed out".
MUTANT_TEST_TIMEOUT_S = 300.0


def mutated_source(mutant: Mutant, root: Path = ROOT) -> str:
    """The reference file of ``mutant`` with its changes made; checks that they apply."""
    source = (root / "solutions" / mutant.file).read_text()
    spans = [
        (node.lineno, node.end_lineno)
        for node in ast.walk(ast.parse(source))
        if isinstance(node, ast.FunctionDef) and node.name == mutant.function
    ]
    changed = source
    for find, replace in mutant.changes():
        count = source.count(find)
        if count != 1:
            raise ValueError(
                f"{mutant.id}: the text to change occurs {count} times in {mutant.file}"
            )
        line = source[: source.index(find)].count("\n") + 1
        if not any(start <= line <= end for start, end in spans):
            raise ValueError(f"{mutant.id}: the change is not inside {mutant.function}")
        changed = changed.replace(find, replace)
    if changed == source:
        raise ValueError(f"{mutant.id}: the change changes nothing")
    ast.parse(changed)
    return changed


def student_tree(root: Path, where: Path) -> Path:
    """A grading tree of ``root`` at ``where`` (as a submission gets one) whose student
    files are the reference."""
    copy_tree(root, where)
    for package in EXERCISE_PACKAGES:
        for path in (where / "solutions" / package).rglob("*.py"):
            shutil.copy(path, where / "course" / path.relative_to(where / "solutions"))
    return where


def grading_env(single_threaded: bool = False) -> dict[str, str]:
    """The environment of a grading: this one without ``COURSE_IMPL``; ``single_threaded``
    when other gradings run beside it (torch's threads would fight over the cores)."""
    env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    if single_threaded:
        env.update(SINGLE_THREADED)
    return env


@dataclass
class WarmRun:
    """One run of pytest by the warm grader."""

    returncode: int | None  # None: it did not run (``error`` says why)
    output: str  # stdout and stderr
    foreign: list[str]  # modules of the project it loaded from outside its tree
    timed_out: bool = False
    error: str = ""
    cpu_s: float = 0.0  # user and system time of the run's process


class WarmGrader:
    """Runs of pytest forked from one warm process (``warm.py``), which imported NumPy,
    SciPy, torch and pytest once: each run is a fresh process but for those imports.

    Its environment, ``env`` (default: :func:`grading_env`), is the environment of every
    run, with what ``import course`` would set before torch loads. Several threads may
    call :meth:`run` at once; the runs go on side by side.
    """

    def __init__(self, env: dict[str, str] | None = None, python: str | None = None):
        self.env = grading_env() if env is None else dict(env)
        # What `import course` does before torch loads (course.provided.threads.
        # wait_passively): in a fresh grading course comes first; here torch does, so the
        # setting is made for it in advance.
        self.env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        self.process = subprocess.Popen(
            [python or sys.executable, str(WARM_SCRIPT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=self.env,
            cwd=tempfile.gettempdir(),
            text=True,
        )
        first = self.process.stdout.readline()
        try:
            ready = json.loads(first)
        except ValueError:
            ready = {}
        if not isinstance(ready, dict) or not ready.get("ready"):
            self.process.kill()
            self.process.wait()
            raise RuntimeError(f"the warm grader did not start (it said {first!r})")
        self.preloaded: list[str] = ready["preloaded"]
        self.pid: int = ready["pid"]
        self._lock = threading.Lock()
        self._waiting: dict[int, Future] = {}
        self._ended = False
        self._ids = itertools.count(1)
        self._reader = threading.Thread(target=self._read, name="warm-grader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.process.stdout:
            reply = json.loads(line)
            with self._lock:
                future = self._waiting.pop(reply["id"], None)
            if future is not None:
                future.set_result(reply)
        with self._lock:
            self._ended = True
            waiting, self._waiting = self._waiting, {}
        for future in waiting.values():
            future.set_exception(RuntimeError("the warm grader ended during a grading"))

    def run(self, tree: Path, args: list[str], timeout_s: float = GRADING_TIMEOUT_S) -> WarmRun:
        """``pytest ARGS`` in ``tree``, in a process forked from the warm one; killed
        past ``timeout_s``."""
        with tempfile.TemporaryDirectory(prefix="warm-grading-") as scratch:
            log, report = Path(scratch) / "output.txt", Path(scratch) / "report.json"
            future: Future = Future()
            with self._lock:
                if self._ended:
                    raise RuntimeError("the warm grader has ended")
                number = next(self._ids)
                self._waiting[number] = future
                request = {
                    "id": number,
                    "tree": str(Path(tree).resolve()),
                    "args": list(args),
                    "log": str(log),
                    "report": str(report),
                    "timeout_s": timeout_s,
                }
                self.process.stdin.write(json.dumps(request) + "\n")
                self.process.stdin.flush()
            reply = future.result()
            output = log.read_text(errors="replace") if log.is_file() else ""
            foreign = json.loads(report.read_text())["foreign"] if report.is_file() else []
        return WarmRun(
            reply["returncode"], output, foreign, reply["timed_out"], reply["error"], reply["cpu_s"]
        )

    def run_grader(
        self,
        tree: Path,
        *pytest_args: str,
        tests: tuple[str, ...] = ("course/",),
        timeout_s: float = GRADING_TIMEOUT_S,
    ) -> GraderRun:
        """What :func:`course.instructor.submission.run_grader` runs, ``pytest TESTS -q
        --gradescope ...``, run here. Its ``results`` are None, and ``problem`` says
        why, when the grading did not end by itself or loaded the project from
        elsewhere than ``tree``."""
        with tempfile.TemporaryDirectory(prefix="course-grader-") as scratch:
            path = Path(scratch) / "results.json"
            args = [*tests, "-q", "-p", "no:cacheprovider", "--gradescope", str(path)]
            run = self.run(tree, [*args, *pytest_args], timeout_s)
            code = -1 if run.returncode is None else run.returncode
            if run.error or run.timed_out or run.foreign:
                problem = run.error or (
                    f"the grading took longer than {timeout_s:g} s and was stopped"
                    if run.timed_out
                    else f"the grading loaded modules from outside its tree: {run.foreign}"
                )
                return GraderRun(code, run.output, None, problem)
            try:
                results = json.loads(path.read_text())
            except (OSError, ValueError) as error:
                return GraderRun(code, run.output, None, str(error))
        return GraderRun(code, run.output, results)

    def close(self) -> None:
        """Wait for the runs, then end the warm process."""
        with contextlib.suppress(OSError):
            self.process.stdin.close()
        try:
            self.process.wait(timeout=GRADING_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join()

    def __enter__(self) -> WarmGrader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class Outcome:
    """What the autograder said about one mutant."""

    mutant: Mutant
    earned: dict[int, float] = field(default_factory=dict)
    possible: dict[int, float] = field(default_factory=dict)
    messages: dict[int, list[str]] = field(default_factory=dict)  # failure messages
    error: str = ""
    seconds: float = 0.0  # wall time of its grading
    slowest_s: float = 0.0  # the longest of its tests (results.json's execution_time)

    def lost(self, module: int) -> float:
        return self.possible.get(module, 0.0) - self.earned.get(module, 0.0)

    def loses_points(self) -> bool:
        return self.lost(self.mutant.module) > 0

    def named(self) -> bool:
        return any(self.mutant.phrase in m for m in self.messages.get(self.mutant.module, []))

    def misnamed(self, phrases: set[str]) -> list[str]:
        """Phrases of other mistakes in the failure messages of the mutant's module."""
        others = {p for p in phrases if p != self.mutant.phrase and p not in self.mutant.phrase}
        text = "\n".join(self.messages.get(self.mutant.module, []))
        return sorted(p for p in others if p in text)

    def costs_elsewhere(self) -> dict[int, float]:
        return {m: self.lost(m) for m in self.possible if m != self.mutant.module and self.lost(m)}


def grade_mutant(
    mutant: Mutant,
    root: Path = ROOT,
    scope: str = "module",
    timeout_s: float = MUTANT_TEST_TIMEOUT_S,
    single_threaded: bool = False,
    grader: WarmGrader | None = None,
) -> Outcome:
    """Grade a tree with ``mutant`` as the student's file: the tests of its module
    (``scope="module"``) or the whole autograder (``scope="all"``); ``single_threaded``
    when other gradings run beside it (torch's threads would fight over the cores).

    The grading runs in ``grader`` (whose environment it gets), else in a fresh ``python
    -m pytest``. Either way it is a process of its own in a fresh copy of the tree. An
    exit status of pytest other than 0 (all passed) or 1 (some failed) is an error:
    5, for one, would be a grading that collected no test."""
    outcome = Outcome(mutant)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.id}-") as folder:
        tree = student_tree(root, Path(folder) / "project")
        (tree / "course" / mutant.file).write_text(mutated_source(mutant, root))
        tests = ("course/",)
        if scope == "module":
            tests = tuple(
                str(p) for p in (tree / "course" / "tests").glob(f"test_{mutant.module:02d}_*.py")
            )
            if not tests:
                outcome.error = f"no test file of module {mutant.module} in course/tests"
                return outcome
        options = ("--test-timeout", f"{timeout_s:g}")
        if grader is None:
            env = grading_env(single_threaded)
            run = run_grader(tree, *options, tests=tests, env=env, timeout_s=GRADING_TIMEOUT_S)
        else:
            run = grader.run_grader(tree, *options, tests=tests, timeout_s=GRADING_TIMEOUT_S)
        outcome.seconds = time.perf_counter() - start
        if run.results is None or run.returncode not in (0, 1):
            problem = run.problem or f"pytest exited with status {run.returncode}"
            outcome.error = f"{problem}\n{run.output[-2000:]}"
            return outcome
        for test in run.results["tests"]:
            match = re.match(r"Module (\d+):", test["name"])
            module = int(match.group(1)) if match else 0
            outcome.possible[module] = outcome.possible.get(module, 0.0) + test["max_score"]
            outcome.earned[module] = outcome.earned.get(module, 0.0) + test["score"]
            if test["status"] != "passed":
                outcome.messages.setdefault(module, []).append(test["output"])
            outcome.slowest_s = max(outcome.slowest_s, test.get("execution_time", 0.0))
    return outcome


def grade_all(
    mutants: list[Mutant] = MUTANTS,
    root: Path = ROOT,
    jobs: int = 2,
    scope: str = "module",
    warm: bool = True,
    grader: WarmGrader | None = None,
) -> list[Outcome]:
    """Grade ``mutants``, ``jobs`` at a time: forked from ``grader``, or from a
    :class:`WarmGrader` of their own (``warm``), else each in a fresh python."""
    single_threaded = jobs > 1
    with contextlib.ExitStack() as stack:
        if grader is None and warm:
            grader = stack.enter_context(WarmGrader(grading_env(single_threaded)))

        def grade(mutant: Mutant) -> Outcome:
            return grade_mutant(mutant, root, scope, single_threaded=single_threaded, grader=grader)

        with ThreadPoolExecutor(max_workers=jobs) as pool:
            return list(pool.map(grade, mutants))


def score_table(outcomes: list[Outcome]) -> str:
    """Per module: mutants, those that lose points, those named correctly."""
    phrases = {o.mutant.phrase for o in outcomes}
    rows: dict[int, list[int]] = {}
    for o in outcomes:
        row = rows.setdefault(o.mutant.module, [0, 0, 0])
        row[0] += 1
        row[1] += o.loses_points()
        row[2] += o.loses_points() and o.named() and not o.misnamed(phrases)
    lines = [f"{'module':>6}  {'mutants':>7}  {'lose points':>11}  {'named correctly':>15}"]
    for module in sorted(rows):
        n, lose, named = rows[module]
        lines.append(f"{module:>6}  {n:>7}  {lose:>7}/{n:<3}  {named:>11}/{n:<3}")
    n = sum(r[0] for r in rows.values())
    lose = sum(r[1] for r in rows.values())
    named = sum(r[2] for r in rows.values())
    lines.append(f"{'all':>6}  {n:>7}  {lose:>7}/{n:<3}  {named:>11}/{n:<3}")
    return "\n".join(lines)


def detail_lines(outcomes: list[Outcome]) -> list[str]:
    phrases = {o.mutant.phrase for o in outcomes}
    lines = []
    for o in outcomes:
        m = o.mutant
        if o.error:
            lines.append(f"{m.id}: grading failed: {o.error.splitlines()[-1:]}")
            continue
        verdict = "named" if o.named() and not o.misnamed(phrases) else "NOT NAMED"
        if o.misnamed(phrases):
            verdict += f" (also says {o.misnamed(phrases)})"
        if not o.loses_points():
            verdict = "LOSES NOTHING"
        elsewhere = ", ".join(f"module {k} -{v:g}" for k, v in o.costs_elsewhere().items())
        lines.append(
            f"module {m.module} {m.id}: -{o.lost(m.module):g} of {o.possible.get(m.module, 0):g}"
            f", {verdict}"
            + (f"; elsewhere: {elsewhere}" if elsewhere else "")
            + f" ({o.seconds:.1f} s, slowest test {o.slowest_s:.1f} s)"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=ROOT, help="the tree to grade (default: here)")
    parser.add_argument("--jobs", type=int, default=2, help="mutants graded at once (default: 2)")
    parser.add_argument("--only", nargs="*", default=None, metavar="ID", help="these mutants")
    parser.add_argument("--module", type=int, nargs="*", default=None, help="these modules")
    parser.add_argument(
        "--all-modules",
        action="store_true",
        help="grade every module for each mutant (shows what a bug costs elsewhere; slower)",
    )
    parser.add_argument(
        "--cold",
        action="store_true",
        help="grade each mutant in a fresh python process (slower), not forked from a warm one",
    )
    args = parser.parse_args(argv)
    mutants = [
        m
        for m in MUTANTS
        if (args.only is None or m.id in args.only)
        and (args.module is None or m.module in args.module)
    ]
    scope = "all" if args.all_modules else "module"
    outcomes = grade_all(mutants, args.root.resolve(), args.jobs, scope, warm=not args.cold)
    print(score_table(outcomes))
    print()
    print("\n".join(detail_lines(outcomes)))
    return 0
