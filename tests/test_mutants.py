"""Every hint is proven by a mutant: the mistake table in tests/mutants/.

For every row, the reference with that one mistake is graded as a student's file: its
module must lose points, a failure message must name the mistake, and no failure message
may name another mistake of the table. A bug costs points only in its own module.
"""

from __future__ import annotations

import pytest

from tests.mutants import CLAIMS, MUTANTS
from tests.mutants.run import detail_lines, grade_all, grade_mutant, mutated_source, score_table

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
def outcomes():
    return grade_all(MUTANTS, ROOT, jobs=2)


def test_every_mutant_loses_points_and_is_named(outcomes, record_property):
    # Printed at the end of the session (tests/conftest.py), from any pytest-xdist worker.
    record_property("mutation score", score_table(outcomes))
    phrases = {m.phrase for m in MUTANTS}
    bad = [
        line
        for o, line in zip(outcomes, detail_lines(outcomes), strict=True)
        if o.error or not (o.loses_points() and o.named() and not o.misnamed(phrases))
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("mutant_id", ["squared-sampson", "nlpnp-quaternion-not-normalised"])
def test_a_bug_costs_points_once(mutant_id):
    (mutant,) = [m for m in MUTANTS if m.id == mutant_id]
    outcome = grade_mutant(mutant, ROOT, scope="all")
    assert not outcome.error, outcome.error
    assert outcome.loses_points(), detail_lines([outcome])
    assert outcome.costs_elsewhere() == {}, detail_lines([outcome])
