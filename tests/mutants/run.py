"""Grade the mutants of the mistake table and score the autograder's hints.

``python -m tests.mutants [--root DIR] [--jobs N] [--only ID ...]`` grades every mutant
(each in a copy of the tree at ``DIR``, default this checkout, whose student files are
the reference but for the one mutated file) and prints, per module, how many mutants lose
points and how many are named correctly, then one line per mutant with the points it
cost. ``--all-modules`` grades the whole autograder for each mutant, so that line also
shows what the mistake costs in other modules.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from course.impl import EXERCISE_PACKAGES
from course.instructor.grade_batch import SINGLE_THREADED
from course.instructor.submission import copy_tree, run_grader

from . import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parents[2]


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


@dataclass
class Outcome:
    """What the autograder said about one mutant."""

    mutant: Mutant
    earned: dict[int, float] = field(default_factory=dict)
    possible: dict[int, float] = field(default_factory=dict)
    messages: dict[int, list[str]] = field(default_factory=dict)  # failure messages
    error: str = ""
    seconds: float = 0.0  # wall time of its grading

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
    timeout_s: float = 30.0,
    single_threaded: bool = False,
) -> Outcome:
    """Grade a tree with ``mutant`` as the student's file: the tests of its module
    (``scope="module"``) or the whole autograder (``scope="all"``); ``single_threaded``
    when other gradings run beside it (torch's threads would fight over the cores)."""
    outcome = Outcome(mutant)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.id}-") as folder:
        tree = student_tree(root, Path(folder) / "project")
        (tree / "course" / mutant.file).write_text(mutated_source(mutant, root))
        env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
        if single_threaded:
            env.update(SINGLE_THREADED)
        tests = ("course/",)
        if scope == "module":
            tests = tuple(
                str(p) for p in (tree / "course" / "tests").glob(f"test_{mutant.module:02d}_*.py")
            )
        run = run_grader(
            tree, "--test-timeout", f"{timeout_s:g}", tests=tests, env=env, timeout_s=900
        )
        outcome.seconds = time.perf_counter() - start
        if run.results is None:
            outcome.error = run.output[-2000:]
            return outcome
        for test in run.results["tests"]:
            match = re.match(r"Module (\d+):", test["name"])
            module = int(match.group(1)) if match else 0
            outcome.possible[module] = outcome.possible.get(module, 0.0) + test["max_score"]
            outcome.earned[module] = outcome.earned.get(module, 0.0) + test["score"]
            if test["status"] != "passed":
                outcome.messages.setdefault(module, []).append(test["output"])
    return outcome


def grade_all(
    mutants: list[Mutant] = MUTANTS, root: Path = ROOT, jobs: int = 2, scope: str = "module"
) -> list[Outcome]:
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(
            pool.map(lambda m: grade_mutant(m, root, scope, single_threaded=jobs > 1), mutants)
        )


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
            + f" ({o.seconds:.1f} s)"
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
    args = parser.parse_args(argv)
    mutants = [
        m
        for m in MUTANTS
        if (args.only is None or m.id in args.only)
        and (args.module is None or m.module in args.module)
    ]
    outcomes = grade_all(
        mutants, args.root.resolve(), args.jobs, "all" if args.all_modules else "module"
    )
    print(score_table(outcomes))
    print()
    print("\n".join(detail_lines(outcomes)))
    return 0
