"""The student stubs are generated from the solutions and are in sync with them."""

from __future__ import annotations

import ast
import re

import pytest

from solutions import make_stubs
from solutions.make_stubs import MarkerError, make_stub

from .helpers import ROOT


def test_course_stubs_are_up_to_date():
    stale = make_stubs.out_of_date()
    assert not stale, f"run `python -m solutions.make_stubs`: {stale}"


def test_every_exercise_function_is_a_stub():
    for path in make_stubs.expected_stubs():
        source = path.read_text()
        assert "BEGIN SOLUTION" not in source and "END SOLUTION" not in source, path
        ast.parse(source)
        solution = (ROOT / "solutions" / path.relative_to(ROOT / "course")).read_text()
        # One raise per solution block inside a function (indented markers).
        raises = re.findall(r"^[ \t]+raise NotImplementedError\(", source, re.M)
        assert len(raises) == len(re.findall(r"^[ \t]+# BEGIN SOLUTION$", solution, re.M)), path


def test_make_stub_replaces_function_bodies_and_drops_module_blocks():
    source = '''"""Doc."""

# BEGIN SOLUTION
import secret_helper
# END SOLUTION


def f(x):
    """Docstring kept."""
    # Hint: kept.
    # BEGIN SOLUTION
    return x + 1
    # END SOLUTION


class Model:
    def forward(self, x):
        if x:
            # BEGIN SOLUTION
            return 2 * x
            # END SOLUTION
        return 0
'''
    stub = make_stub(source, "sfm/example.py")
    assert "secret_helper" not in stub and "return x + 1" not in stub and "2 * x" not in stub
    assert (
        '    """Docstring kept."""\n    # Hint: kept.\n'
        '    raise NotImplementedError("f in course/sfm/example.py is not implemented yet")' in stub
    )
    assert (
        "            raise NotImplementedError("
        '"Model.forward in course/sfm/example.py is not implemented yet")' in stub
    )
    assert "        return 0" in stub
    namespace: dict = {}
    exec(compile(stub, "stub", "exec"), namespace)
    with pytest.raises(
        NotImplementedError, match="^f in course/sfm/example.py is not implemented yet$"
    ):
        namespace["f"](1)


@pytest.mark.parametrize(
    "source, message",
    [
        ("def f():\n    # BEGIN SOLUTION\n    pass\n", "never closed"),
        ("def f():\n    pass\n    # END SOLUTION\n", "without"),
        (
            "def f():\n    # BEGIN SOLUTION\n    # BEGIN SOLUTION\n    pass\n    # END SOLUTION\n",
            "nested",
        ),
    ],
)
def test_bad_markers_are_reported_with_the_line(source, message):
    with pytest.raises(MarkerError, match=rf"sfm/bad.py:\d+: .*{message}"):
        make_stub(source, "sfm/bad.py")


def test_check_mode_reports_a_stale_stub(tmp_path, monkeypatch):
    (tmp_path / "solutions" / "sfm").mkdir(parents=True)
    (tmp_path / "course" / "sfm").mkdir(parents=True)
    (tmp_path / "solutions" / "sfm" / "a.py").write_text(
        '"""A."""\n\n\ndef f():\n    # BEGIN SOLUTION\n    return 1\n    # END SOLUTION\n'
    )
    (tmp_path / "course" / "sfm" / "a.py").write_text("old\n")
    (tmp_path / "course" / "sfm" / "orphan.py").write_text("x = 1\n")
    # "old" is the stub last generated, so it is not a student's edit.
    old_hash = make_stubs.digest("old\n")
    (tmp_path / "solutions" / "stubs.sha256").write_text(f"{old_hash}  course/sfm/a.py\n")
    monkeypatch.setattr(make_stubs, "ROOT", tmp_path)
    monkeypatch.setattr(make_stubs, "SOLUTIONS", tmp_path / "solutions")
    monkeypatch.setattr(make_stubs, "COURSE", tmp_path / "course")
    assert make_stubs.main(["--check"]) == 1
    assert sorted(make_stubs.out_of_date()) == [
        "course/sfm/a.py",
        "course/sfm/orphan.py (no file in solutions/)",
    ]
    assert make_stubs.main([]) == 0
    assert make_stubs.out_of_date() == ["course/sfm/orphan.py (no file in solutions/)"]
    assert "raise NotImplementedError" in (tmp_path / "course" / "sfm" / "a.py").read_text()


def _solution(body: str) -> str:
    return f'"""A."""\n\n\ndef f():\n    # BEGIN SOLUTION\n    {body}\n    # END SOLUTION\n'


@pytest.fixture
def stub_tree(tmp_path, monkeypatch, capsys):
    """A temporary solutions/ and course/ whose stubs a.py and b.py have been generated."""
    (tmp_path / "solutions" / "sfm").mkdir(parents=True)
    for name in ("a", "b"):
        (tmp_path / "solutions" / "sfm" / f"{name}.py").write_text(_solution("return 1"))
    monkeypatch.setattr(make_stubs, "ROOT", tmp_path)
    monkeypatch.setattr(make_stubs, "SOLUTIONS", tmp_path / "solutions")
    monkeypatch.setattr(make_stubs, "COURSE", tmp_path / "course")
    assert make_stubs.main([]) == 0  # the missing course files are written
    out = capsys.readouterr().out
    assert "wrote course/sfm/a.py" in out and "wrote solutions/stubs.sha256" in out
    assert make_stubs.main(["--check"]) == 0
    return tmp_path


def test_a_student_edit_is_refused_and_nothing_is_written(stub_tree, capsys):
    course = stub_tree / "course" / "sfm"
    (course / "a.py").write_text("def f():\n    return 42  # my work\n")
    for name in ("a", "b"):  # the instructor changes both solutions
        (stub_tree / "solutions" / "sfm" / f"{name}.py").write_text(_solution("return 2"))
    stub_b = (course / "b.py").read_text()
    manifest = (stub_tree / "solutions" / "stubs.sha256").read_text()
    capsys.readouterr()
    assert make_stubs.main([]) == 1
    out = capsys.readouterr().out
    assert "course/sfm/a.py" in out and "--force" in out and "course/sfm/b.py" not in out
    assert (course / "a.py").read_text() == "def f():\n    return 42  # my work\n"
    assert (course / "b.py").read_text() == stub_b  # checked all files first: none written
    assert (stub_tree / "solutions" / "stubs.sha256").read_text() == manifest
    assert not list(course.glob("*.bak*"))


def test_force_overwrites_an_edit_and_keeps_a_backup(stub_tree, capsys):
    course = stub_tree / "course" / "sfm"
    for attempt, text in enumerate(["first try\n", "second try\n"]):
        (course / "a.py").write_text(text)
        capsys.readouterr()
        assert make_stubs.main(["--force"]) == 0
        backup = course / ("a.py.bak" if attempt == 0 else "a.py.bak.1")
        assert backup.read_text() == text  # an earlier backup is never overwritten
        assert f"kept in course/sfm/{backup.name}" in capsys.readouterr().out
        assert "raise NotImplementedError" in (course / "a.py").read_text()
    assert (course / "a.py.bak").read_text() == "first try\n"
    assert make_stubs.main(["--check"]) == 0


def test_a_solution_change_updates_an_unedited_stub(stub_tree, capsys):
    solution = stub_tree / "solutions" / "sfm" / "a.py"
    solution.write_text(solution.read_text().replace('"""A."""', '"""A, revised."""'))
    assert make_stubs.main(["--check"]) == 1
    capsys.readouterr()
    assert make_stubs.main([]) == 0
    out = capsys.readouterr().out
    assert "wrote course/sfm/a.py" in out and "wrote solutions/stubs.sha256" in out
    assert "course/sfm/b.py" not in out
    assert (stub_tree / "course" / "sfm" / "a.py").read_text().startswith('"""A, revised."""')
    assert make_stubs.main(["--check"]) == 0
    assert make_stubs.main([]) == 0 and "wrote" not in capsys.readouterr().out


def test_check_fails_when_the_manifest_does_not_match(stub_tree, capsys):
    manifest = stub_tree / "solutions" / "stubs.sha256"
    manifest.write_text(manifest.read_text().replace("course/sfm/b.py\n", "course/sfm/c.py\n"))
    capsys.readouterr()
    assert make_stubs.main(["--check"]) == 1
    assert "solutions/stubs.sha256" in capsys.readouterr().out
    manifest.unlink()
    assert make_stubs.main(["--check"]) == 1


def test_the_manifest_matches_the_committed_stubs():
    assert not make_stubs.manifest_out_of_date(), "run `python -m solutions.make_stubs`"
    stubs = make_stubs.expected_stubs()
    entries = make_stubs.read_manifest()
    assert set(entries) == {path.relative_to(ROOT).as_posix() for path in stubs}
    for path in stubs:
        assert entries[path.relative_to(ROOT).as_posix()] == make_stubs.digest(path.read_text())
