"""Generate the student stubs in ``course/`` from the reference in ``solutions/``.

Usage::

    python -m solutions.make_stubs           # rewrite the out-of-date stubs
    python -m solutions.make_stubs --check   # exit 1 if any stub is out of date
    python -m solutions.make_stubs --force   # also overwrite edited files, keeping a backup

Student work is never overwritten silently. ``solutions/stubs.sha256`` (``sha256sum``
format, committed) records the stubs last generated. A file in ``course/`` that equals
its new stub is left alone; one that equals the stub last generated is rewritten; one
that differs from both (a student's work or a hand edit) makes the command refuse,
name it and write nothing, unless ``--force``, which copies it to ``<file>.bak`` (or
``.bak.1``, ...) first. ``--check`` also fails when the manifest does not match the stubs.

Signatures, docstrings, hints and provided helpers are written once, in ``solutions/``.
Code between ``# BEGIN SOLUTION`` and ``# END SOLUTION`` is the solution: inside a
function it becomes ``raise NotImplementedError("<function> in <file> is not implemented
yet")`` at the block's indentation; at module level (a solution-only helper or import)
it is dropped.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import sys
from pathlib import Path

from course.impl import EXERCISE_PACKAGES

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS = ROOT / "solutions"
COURSE = ROOT / "course"
MANIFEST_NAME = "stubs.sha256"  # in SOLUTIONS
BEGIN, END = "# BEGIN SOLUTION", "# END SOLUTION"


class MarkerError(ValueError):
    """Unbalanced or misplaced solution markers."""


def _enclosing_functions(tree: ast.AST, prefix: str = "") -> list[tuple[int, int, str]]:
    """(first line, last line, name) of every function; a method is named ``Class.method``."""
    found = []
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            found.append((node.lineno, node.end_lineno or node.lineno, prefix + node.name))
            found += _enclosing_functions(node, prefix + node.name + ".")
        elif isinstance(node, ast.ClassDef):
            found += _enclosing_functions(node, prefix + node.name + ".")
        else:
            found += _enclosing_functions(node, prefix)
    return found


def make_stub(source: str, relative: str) -> str:
    """The stub text of one solution file; ``relative`` is its path below ``course/``."""
    lines = source.splitlines()
    functions = _enclosing_functions(ast.parse(source))
    out: list[str] = []
    begin: int | None = None
    for number, line in enumerate(lines, start=1):
        marker = line.strip()
        if marker == BEGIN:
            if begin is not None:
                raise MarkerError(f"{relative}:{number}: nested {BEGIN}")
            begin = number
            inside = [f for f in functions if f[0] < number <= f[1]]
            if inside:
                name = max(inside)[2]  # the innermost function starts last
                indent = line[: len(line) - len(line.lstrip())]
                out.append(
                    f'{indent}raise NotImplementedError("{name} in course/{relative} '
                    'is not implemented yet")'
                )
        elif marker == END:
            if begin is None:
                raise MarkerError(f"{relative}:{number}: {END} without {BEGIN}")
            begin = None
        elif begin is None:
            out.append(line)
    if begin is not None:
        raise MarkerError(f"{relative}:{begin}: {BEGIN} is never closed")
    text = "\n".join(out) + "\n"
    return _insert_banner(text, relative)


def _insert_banner(text: str, relative: str) -> str:
    tree = ast.parse(text)
    has_docstring = (
        tree.body
        and isinstance(tree.body[0], ast.Expr)
        and isinstance(getattr(tree.body[0], "value", None), ast.Constant)
    )
    if not has_docstring or "raise NotImplementedError" not in text:
        return text
    lines = text.splitlines()
    end = tree.body[0].end_lineno
    banner = [
        "",
        "# Exercise: replace each `raise NotImplementedError(...)` below with your code.",
        f"# (Generated from solutions/{relative} by `python -m solutions.make_stubs`.)",
    ]
    return "\n".join(lines[:end] + banner + lines[end:]) + "\n"


def expected_stubs() -> dict[Path, str]:
    """Every file of ``course/<package>/`` that the solutions determine, with its text."""
    stubs = {}
    for package in EXERCISE_PACKAGES:
        for path in sorted((SOLUTIONS / package).rglob("*.py")):
            relative = path.relative_to(SOLUTIONS).as_posix()
            stubs[COURSE / relative] = make_stub(path.read_text(), relative)
    return stubs


def out_of_date() -> list[str]:
    """Stub files that differ from what the solutions generate, or that have no solution."""
    stubs = expected_stubs()
    stale = [
        str(path.relative_to(ROOT))
        for path, text in stubs.items()
        if not path.exists() or path.read_text() != text
    ]
    for package in EXERCISE_PACKAGES:
        for path in sorted((COURSE / package).rglob("*.py")):
            if path not in stubs:
                stale.append(f"{path.relative_to(ROOT)} (no file in solutions/)")
    return stale


def manifest_path() -> Path:
    """The manifest of the stubs last generated (found through ``SOLUTIONS`` when called)."""
    return SOLUTIONS / MANIFEST_NAME


def digest(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _name(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def manifest_text(stubs: dict[Path, str]) -> str:
    """The manifest of ``stubs``: ``<sha256>  <path below ROOT>`` lines, as ``sha256sum``."""
    return "".join(f"{digest(text)}  {_name(path)}\n" for path, text in sorted(stubs.items()))


def read_manifest() -> dict[str, str]:
    """Path below ROOT -> sha256 of the stub last generated there (empty if no manifest)."""
    path = manifest_path()
    if not path.exists():
        return {}
    entries = {}
    for line in path.read_text().splitlines():
        if line.strip():
            hash_, _, name = line.partition("  ")
            entries[name.strip()] = hash_.strip()
    return entries


def manifest_out_of_date(stubs: dict[Path, str] | None = None) -> list[str]:
    """Problems with the manifest: missing, or not the hashes of the current stubs."""
    stubs = expected_stubs() if stubs is None else stubs
    path = manifest_path()
    if not path.exists():
        return [f"{_name(path)} (missing)"]
    if path.read_text() != manifest_text(stubs):
        return [f"{_name(path)} (does not match the stubs)"]
    return []


def _backup(path: Path) -> Path:
    backup = path.with_name(path.name + ".bak")
    number = 0
    while backup.exists():
        number += 1
        backup = path.with_name(f"{path.name}.bak.{number}")
    return backup


def write_stubs(force: bool = False) -> int:
    """Write the stubs that are missing or stale; refuse to overwrite edits unless ``force``."""
    stubs = expected_stubs()
    generated = read_manifest()
    to_write: list[Path] = []
    edited: list[Path] = []
    for path, text in stubs.items():
        if not path.exists():
            to_write.append(path)
            continue
        current = path.read_text()
        if current == text:
            continue
        if digest(current) == generated.get(_name(path)):
            to_write.append(path)
        else:
            edited.append(path)
    if edited and not force:
        for path in edited:
            print(f"edited: {_name(path)} differs from the stub last generated")
        print(
            "refusing to overwrite edited files, nothing was written; "
            "`python -m solutions.make_stubs --force` overwrites them, keeping a backup"
        )
        return 1
    for path in edited:
        backup = _backup(path)
        backup.write_bytes(path.read_bytes())
        path.write_text(stubs[path])
        print(f"wrote {_name(path)} (the edited file is kept in {_name(backup)})")
    for path in to_write:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(stubs[path])
        print(f"wrote {_name(path)}")
    if manifest_out_of_date(stubs):
        manifest_path().write_text(manifest_text(stubs))
        print(f"wrote {_name(manifest_path())}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only report out-of-date stubs")
    parser.add_argument(
        "--force",
        action="store_true",
        help="overwrite files that differ from the stub last generated, keeping a .bak copy",
    )
    args = parser.parse_args(argv)
    if args.check:
        stale = out_of_date() + manifest_out_of_date()
        for name in stale:
            print(f"out of date: {name}")
        if stale:
            print("run `python -m solutions.make_stubs` to regenerate the stubs")
        return 1 if stale else 0
    return write_stubs(force=args.force)


if __name__ == "__main__":
    sys.exit(main())
