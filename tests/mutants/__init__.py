"""The mistake table: every hint the autograder gives is proven by a mutant.

A row is a :class:`Mutant`: a small change to one reference function that makes one
mistake a student really makes, the module it belongs to, and the phrase that the
autograder's failure message must contain when a student's file makes that mistake.
Each module has its own file here (``m01_fundamental.py`` ...) with a ``MUTANTS`` list;
:data:`MUTANTS` is all of them in syllabus order.

``python -m tests.mutants`` grades every mutant and prints the mutation score per module
(``tests/test_mutants.py`` runs the same and checks every row).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Mutant:
    """One student mistake, as a change to the reference.

    ``find`` must occur exactly once in the reference ``file`` (a path below
    ``solutions/``, e.g. ``"sfm/fundamental.py"``), inside ``function``; the mutant is
    the reference with it replaced by ``replace`` (and likewise for the pairs in
    ``also``, for a mistake that needs more than one change). ``phrase`` is what the failure
    message of a test of ``module`` must contain; no failure message may contain the
    phrase of another mistake.
    """

    id: str
    module: int
    file: str
    function: str
    find: str
    replace: str
    phrase: str
    mistake: str
    also: tuple[tuple[str, str], ...] = ()  # further (find, replace) pairs, same rules

    def changes(self) -> list[tuple[str, str]]:
        return [(self.find, self.replace), *self.also]


def _collect() -> list[Mutant]:
    rows: list[Mutant] = []
    for path in sorted(Path(__file__).parent.glob("m[0-9][0-9]_*.py")):
        rows += importlib.import_module(f"{__name__}.{path.stem}").MUTANTS
    return rows


MUTANTS: list[Mutant] = _collect()
