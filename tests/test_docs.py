"""The README and docs/: the front page's shape, links and paths that exist, the commands
documented, and the copies of README text in docs/ kept equal."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from course.instructor.release import STUDENT_DOCS

from .helpers import ROOT

README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
# A path of the repository written in backticks (no placeholder, wildcard or space in it).
REPO_PATH = re.compile(
    r"`((?:course|solutions|data_synthetic|data_real|tests|bench|tools|docs|notebooks)"
    r"/[\w./-]*)`"
)


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


def test_the_readme_opens_with_the_two_commands_and_is_short():
    lines = README.read_text().splitlines()
    assert lines[2:6] == [
        "```sh",
        "make demo   # set up .venv, then render every solution figure and figures/REPORT.md",
        "make test   # set up .venv, then run the whole test suite",
        "```",
    ], lines[:6]
    assert len(lines) < 200, len(lines)


def test_the_docs_pages_exist():
    names = {path.name for path in DOCS}
    assert {"conventions.md", "formats.md", "cli.md", "architecture.md", "decisions.md",
            "benchmarks.md", "self_calibration.md", "grading.md"} <= names  # fmt: skip
    for page in STUDENT_DOCS:
        assert (ROOT / page).is_file(), page


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_link_and_path_leads_somewhere(page):
    text = page.read_text()
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):
            continue  # an outside address
        file, _, anchor = target.partition("#")
        resolved = (page.parent / file).resolve() if file else page
        assert resolved.exists(), f"{page.name}: {target} leads nowhere"
        if anchor:
            assert anchor in anchors(resolved), f"{page.name}: no heading for {target}"
    for path in REPO_PATH.findall(text):
        assert (ROOT / path).exists(), f"{page.name}: `{path}` does not exist"


def test_the_student_docs_link_only_to_each_other():
    # The release ships only these pages: a link to another would lead nowhere there.
    shipped = {(ROOT / page).resolve() for page in STUDENT_DOCS}
    for page in STUDENT_DOCS:
        for target in LINK.findall((ROOT / page).read_text()):
            file = target.partition("#")[0]
            if file and not re.match(r"[a-z]+:", target):
                assert ((ROOT / page).parent / file).resolve() in shipped, (page, target)


def test_no_page_cites_a_specification_outside_the_repository():
    for page in PAGES:
        text = page.read_text()
        # (written in two parts, so that a search of the tree for them finds none here)
        for words in ("COURSE_" + "SPEC", "course " + "specification"):
            assert words not in text, (page.name, words)


def _module_rows(text: str) -> list[str]:
    return [line for line in text.splitlines() if re.match(r"\| (\d+|all \d+ modules) ", line)]


def test_the_points_table_of_grading_md_is_the_readmes():
    # tests/test_autograder.py checks the README's table against the grader.
    readme = _module_rows(README.read_text())
    assert len(readme) == 14, readme
    assert _module_rows((ROOT / "docs" / "grading.md").read_text()) == readme


def _mistakes(text: str) -> str:
    start = text.index("Tests are written against the usual mistakes and name them:")
    return " ".join(text[start:].split(":", 1)[1].split(". ", 1)[0].split())


def test_the_mistakes_of_grading_md_are_the_readmes():
    # tests/test_mutants.py checks the README's list against the mistake table.
    grading = (ROOT / "docs" / "grading.md").read_text()
    assert _mistakes(grading) == _mistakes(README.read_text())


def _help(*command: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "course", *command, "--help"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def _subcommands(text: str) -> list[str]:
    """The subcommands listed under ``COMMAND`` in a --help text."""
    if "  COMMAND\n" not in text:
        return []
    listing = text.split("  COMMAND\n", 1)[1].split("\noptions:")[0]
    return re.findall(r"^    ([a-z][a-z-]*)", listing, re.M)


def test_cli_md_documents_every_command_and_option():
    cli = (ROOT / "docs" / "cli.md").read_text()
    commands = _subcommands(_help())
    assert {"figures", "grade", "data", "sfm", "nerf", "scnerf"} <= set(commands), commands
    for command in commands:
        text = _help(command)
        leaves = [(command, sub) for sub in _subcommands(text)] or [(command,)]
        for leaf in leaves:
            name = " ".join(leaf)
            assert f"### `course {name}`" in cli, name
            options = set(re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", _help(*leaf)))
            missing = sorted(options - {"--help"} - set(re.findall(r"--[a-z][a-z-]*", cli)))
            assert not missing, (name, missing)
