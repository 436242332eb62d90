"""Every hint is proven by a mutant: the mistake table in tests/mutants/.

For every row, the reference with that one mistake is graded as a student's file: its
module must lose points, a failure message must name the mistake, and no failure message
may name another mistake of the table. A bug costs points only in its own module.

The gradings are forked from a warm process that has imported torch and SciPy once
(tests/mutants/warm.py); the tests below check that such a grading is what a fresh
process gives, and that gradings forked from one parent share nothing.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest

from tests.mutants import CLAIMS, MUTANTS
from tests.mutants.run import (
    WarmGrader,
    detail_lines,
    grade_all,
    grade_mutant,
    grading_env,
    mutated_source,
    score_table,
    student_tree,
)

from .helpers import ROOT


def test_every_row_applies_to_the_reference():
    ids = [m.id for m in MUTANTS]
    assert len(ids) == len(set(ids)), "mutant ids must be unique"
    for mutant in MUTANTS:
        mutated_source(mutant)  # raises unless each change applies exactly once


def test_every_module_has_rows_and_phrases_are_distinct():
    modules = {m.module for m in MUTANTS}
    tests = sorted((ROOT / "course" / "tests").glob("test_[0-9][0-9]_*.py"))
    assert modules == {int(p.name[5:7]) for p in tests}, modules
    by_phrase: dict[str, set[str]] = {}
    for m in MUTANTS:
        by_phrase.setdefault(m.phrase, set()).add(m.mistake)
    for phrase, mistakes in by_phrase.items():
        assert len(mistakes) == 1, f"one phrase for several mistakes: {phrase!r}: {mistakes}"
        for other in by_phrase:
            assert other == phrase or phrase not in other, (phrase, other)


def test_every_mistake_the_readme_names_has_rows():
    readme = (ROOT / "README.md").read_text()
    start = readme.index("Tests are written against the usual mistakes and name them:")
    sentence = " ".join(readme[start:].split(":", 1)[1].split(". ", 1)[0].split())
    claims = sentence.split(", ")
    assert sorted(claims) == sorted(CLAIMS), set(claims) ^ set(CLAIMS)
    ids = {m.id for m in MUTANTS}
    for claim, rows in CLAIMS.items():
        assert rows and set(rows) <= ids, (claim, set(rows) - ids)


@pytest.fixture(scope="module")
def warm_grader():
    """One warm parent for every grading of this file (two at a time: one thread each)."""
    with WarmGrader(grading_env(single_threaded=True)) as grader:
        yield grader


@pytest.fixture(scope="module")
def outcomes(warm_grader):
    return grade_all(MUTANTS, ROOT, jobs=2, grader=warm_grader)


def test_every_mutant_loses_points_and_is_named(outcomes, record_property):
    # Printed at the end of the session (tests/conftest.py), from any pytest-xdist worker.
    record_property("mutation score", score_table(outcomes))
    assert len(outcomes) == len(MUTANTS) > 0  # every row was graded
    phrases = {m.phrase for m in MUTANTS}
    bad = [
        line
        for o, line in zip(outcomes, detail_lines(outcomes), strict=True)
        if o.error or not (o.loses_points() and o.named() and not o.misnamed(phrases))
    ]
    assert not bad, "\n".join(bad)


def _by_id(ids):
    return [m for m in MUTANTS if m.id in ids]


BUG_ONCE = ("squared-sampson", "nlpnp-quaternion-not-normalised")


@pytest.fixture(scope="module")
def graded_everywhere(warm_grader):
    """The mutants of BUG_ONCE, each graded by the whole autograder (side by side)."""
    graded = grade_all(_by_id(BUG_ONCE), ROOT, jobs=2, scope="all", grader=warm_grader)
    return {o.mutant.id: o for o in graded}


@pytest.mark.parametrize("mutant_id", BUG_ONCE)
def test_a_bug_costs_points_once(mutant_id, graded_everywhere):
    outcome = graded_everywhere[mutant_id]
    assert not outcome.error, outcome.error
    assert outcome.loses_points(), detail_lines([outcome])
    assert outcome.costs_elsewhere() == {}, detail_lines([outcome])


# One mutant of module 1 (NumPy only) and one of module 11, whose tests step torch's
# optimiser: the most the warm parent's imports could change.
COLD = ("squared-sampson", "density-negative")


@pytest.fixture(scope="module")
def graded_cold():
    """The mutants of COLD, each graded in a fresh ``python -m pytest`` (side by side)."""
    return {o.mutant.id: o for o in grade_all(_by_id(COLD), ROOT, jobs=2, warm=False)}


@pytest.mark.parametrize("mutant_id", COLD)
def test_a_warm_grading_is_the_grading_of_a_fresh_process(mutant_id, outcomes, graded_cold):
    (warm,) = [o for o in outcomes if o.mutant.id == mutant_id]
    cold = graded_cold[mutant_id]
    assert not cold.error and not warm.error, (cold.error, warm.error)
    assert (warm.earned, warm.possible) == (cold.earned, cold.possible)
    assert warm.messages == cold.messages


ENV_PROBE = """
import json
import os

import course  # what it sets in the environment, it sets before torch loads


def test_environment():
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}
    with open("environment.json", "w") as out:
        json.dump(env, out)
"""


def test_a_warm_grading_sees_the_environment_of_a_fresh_one(warm_grader, tmp_path):
    seen = {}
    for how in ("warm", "cold"):
        tree = student_tree(ROOT, tmp_path / how)
        (tree / "test_env_probe.py").write_text(ENV_PROBE)
        args = ["test_env_probe.py", "-q", "-p", "no:cacheprovider"]
        if how == "warm":
            assert warm_grader.run(tree, args).returncode == 0
        else:
            command = [sys.executable, "-m", "pytest", *args]
            env = grading_env(single_threaded=True)
            subprocess.run(command, cwd=tree, env=env, check=True, capture_output=True)
        seen[how] = json.loads((tree / "environment.json").read_text())
    assert seen["warm"] == seen["cold"], set(seen["warm"].items()) ^ set(seen["cold"].items())


# A test file run in the warm parent's children: each finds the project's packages
# unloaded, imports `course` from its own tree, and marks numpy, which the parent imported.
PROBE = """
import os
import sys

import numpy

assert "torch" in sys.modules  # the warm parent's import
LOADED = sorted(n for n in sys.modules if n.partition(".")[0] in ("course", "solutions"))


def test_fresh():
    assert not LOADED, LOADED
    assert not hasattr(numpy, "_probe_mark"), "a mark left by another grading"
    numpy._probe_mark = True
    import course

    assert course.TREE == os.path.basename(os.getcwd()), course.__file__
"""


def _probe_tree(folder, name, own_course=True):
    tree = folder / name
    tree.mkdir()
    (tree / "test_probe.py").write_text(PROBE)
    if own_course:
        (tree / "course").mkdir()
        (tree / "course" / "__init__.py").write_text(f"TREE = {name!r}\n")
    return tree


PROBE_ARGS = ["test_probe.py", "-q", "-p", "no:cacheprovider"]


def test_warm_gradings_share_nothing(warm_grader, tmp_path):
    for name in ("a", "b"):
        run = warm_grader.run(_probe_tree(tmp_path, name), PROBE_ARGS)
        assert run.returncode == 0, run.output
        assert run.foreign == [] and not run.timed_out and run.cpu_s > 0, run
    assert "torch" in warm_grader.preloaded and "scipy.optimize" in warm_grader.preloaded
    assert not any(n.partition(".")[0] in ("course", "solutions") for n in warm_grader.preloaded)


def test_a_grading_that_loads_the_checkout_is_caught(warm_grader, tmp_path):
    # No course/ in the tree: `import course` finds this checkout's, which a grading of
    # another tree must never use.
    run = warm_grader.run(_probe_tree(tmp_path, "c", own_course=False), PROBE_ARGS)
    assert run.returncode == 1, run.output
    assert any(name.startswith("course (") for name in run.foreign), run.foreign


def test_a_grading_past_its_limit_is_killed(warm_grader, tmp_path):
    tree = tmp_path / "hang"
    tree.mkdir()
    (tree / "test_hang.py").write_text("import time\n\ndef test_hang():\n    time.sleep(600)\n")
    run = warm_grader.run(tree, ["test_hang.py", "-q", "-p", "no:cacheprovider"], timeout_s=2)
    assert run.timed_out and run.returncode == -9, run
    # The parent goes on: the next grading (its own, generous, limit) runs as usual.
    run = warm_grader.run(_probe_tree(tmp_path, "d"), PROBE_ARGS)
    assert run.returncode == 0, run.output


def test_a_grading_that_collects_nothing_is_an_error(warm_grader, tmp_path):
    run = warm_grader.run(_probe_tree(tmp_path, "e"), [*PROBE_ARGS, "-k", "no_such_test"])
    assert run.returncode == 5, run.output  # pytest: no test collected
    mutant = dataclasses.replace(MUTANTS[0], module=99)  # a module without tests
    outcome = grade_mutant(mutant, ROOT, grader=warm_grader)
    assert outcome.error == "no test file of module 99 in course/tests", outcome.error
    assert not outcome.loses_points()
