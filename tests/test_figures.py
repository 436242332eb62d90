"""``course figures`` on the student's code, and the report's markdown and HTML.

With the stubs every module is marked "not implemented yet" and the command still exits
0; with modules 1 and 2 implemented (the reference's files copied over the stubs in a
copy of the project) those two render and the others are marked. A module whose code
fails is marked "failed" and leaves nothing behind.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import types

import matplotlib
import pytest

from course import figures
from course.figures import Section, Table, to_html, to_markdown
from data_synthetic import BUNDLED_DIR, NERF_SCENE_DIR

from .test_cli import course

matplotlib.use("Agg")


@pytest.fixture
def project(project_copy):
    """A copy of the project with the images of the bundled building and NeRF scene (the
    figures draw them, and the NeRF modules train on the scene)."""
    for image in BUNDLED_DIR.glob("*.png"):
        shutil.copy(image, project_copy / "data_synthetic" / BUNDLED_DIR.name / image.name)
    for image in NERF_SCENE_DIR.glob("*/*.png"):
        relative = image.relative_to(NERF_SCENE_DIR)
        shutil.copy(image, project_copy / "data_synthetic" / NERF_SCENE_DIR.name / relative)
    return project_copy


def sections_of(report: str) -> dict[str, str]:
    """The body of every ``## title`` section of REPORT.md, by title."""
    parts = re.split(r"^## (.+)$", report, flags=re.MULTILINE)
    return {title: body.strip() for title, body in zip(parts[1::2], parts[2::2], strict=True)}


def module_titles() -> list[str]:
    return [
        __import__(f"course.figures.{name}", fromlist=["TITLE"]).TITLE for name in figures.MODULES
    ]


# ----------------------------------------------------------------------------- the command


def test_the_copy_runs_its_own_course_package(project):
    done = subprocess.run(
        [sys.executable, "-c", "import course; print(course.__file__)"],
        cwd=project,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.stdout.strip() == str(project / "course" / "__init__.py")


def test_with_every_stub_every_module_is_not_implemented_yet(project):
    out = project / "figures"
    done = course("figures", "--out", str(out), cwd=project)
    assert done.returncode == 0, done.stderr[-3000:]
    n = len(figures.MODULES)
    assert done.stdout.strip().splitlines()[-1] == (
        f"{n} of {n} modules not implemented yet: see {out / 'REPORT.md'}"
    )
    assert "Traceback" not in done.stderr
    report = (out / "REPORT.md").read_text()
    assert "from the implementation in `course/`" in report
    sections = sections_of(report)
    for title in module_titles():
        assert sections[title].startswith("**Not implemented yet**: "), (title, sections[title])
    assert sections["Module 1: fundamental matrix"] == (
        "**Not implemented yet**: estimate_fundamental_matrix in course/sfm/fundamental.py "
        "is not implemented yet"
    )
    # Module 3 needs module 2's RANSAC, and says so.
    assert (
        "needs get_inliers_ransac in course/sfm/ransac.py (module 2)"
        in (sections["Module 3: essential matrix"])
    )
    assert not list(out.glob("*.png"))
    html = (out / "index.html").read_text()
    assert html.count("<strong>Not implemented yet</strong>") == n
    assert "<code>course figures</code>" in html and "`" not in html


def test_modules_one_and_two_implemented_render_and_the_others_are_marked(project):
    for name in ("fundamental.py", "ransac.py"):
        shutil.copy(project / "solutions/sfm" / name, project / "course/sfm" / name)
    out = project / "figures"
    done = course("figures", "--out", str(out), cwd=project)
    assert done.returncode == 0, done.stderr[-3000:]
    n = len(figures.MODULES)
    lines = done.stdout.strip().splitlines()
    assert lines[-2] == f"wrote {out / 'REPORT.md'} and 3 figures in {out}/"
    assert lines[-1] == f"{n - 2} of {n} modules not implemented yet: see {out / 'REPORT.md'}"
    assert sorted(p.name for p in out.glob("*.png")) == [
        "01_epipolar_lines.png",
        "02_inliers_outliers.png",
        "02_sampson_histogram.png",
    ]
    report = (out / "REPORT.md").read_text()
    sections = sections_of(report)
    for title in module_titles()[:2]:
        assert "not implemented" not in sections[title].lower(), title
        assert "![" in sections[title]
    for title in module_titles()[2:]:
        assert sections[title].startswith("**Not implemented yet**: "), title
    assert sections["Module 3: essential matrix"] == (
        "**Not implemented yet**: essential_matrix_from_fundamental_matrix in "
        "course/sfm/essential.py is not implemented yet"
    )
    html = (out / "index.html").read_text()
    assert 'src="01_epipolar_lines.png"' in html and 'src="02_sampson_histogram.png"' in html


def test_a_module_that_raises_is_marked_failed_and_the_next_ones_go_on(project):
    for name in ("fundamental.py", "ransac.py"):
        shutil.copy(project / "solutions/sfm" / name, project / "course/sfm" / name)
    ransac = project / "course/sfm/ransac.py"
    text = ransac.read_text()
    head, body = text.split("def get_inliers_ransac(", 1)
    signature, rest = body.split('    """', 1)
    docstring, code = rest.split('    """', 1)
    ransac.write_text(
        head + "def get_inliers_ransac(" + signature + '    """' + docstring + '    """\n'
        "    raise ZeroDivisionError('a bug')\n" + code
    )
    line = ransac.read_text().splitlines().index("    raise ZeroDivisionError('a bug')") + 1
    out = project / "figures"
    done = course("figures", "--out", str(out), cwd=project)
    assert done.returncode == 0, done.stderr[-3000:]
    n = len(figures.MODULES)
    # Besides the SfM modules that need module 2, the NeRF modules (9 on) are stubs.
    nerf = sum(int(name[1:3]) >= 9 for name in figures.MODULES)
    assert done.stdout.strip().splitlines()[-1] == (
        f"{2 + nerf} of {n} modules not implemented yet, 4 skipped, 1 failed: "
        f"see {out / 'REPORT.md'}"
    )
    sections = sections_of((out / "REPORT.md").read_text())
    assert sections["Module 2: RANSAC"] == (
        f"**Failed**: ZeroDivisionError: a bug (course/sfm/ransac.py, line {line}, in "
        "get_inliers_ransac)"
    )
    assert sections["Module 3: essential matrix"] == (
        "**Skipped**: needs course/sfm/ransac.py (module 2), which failed: ZeroDivisionError: a bug"
    )
    assert "![" in sections["Module 1: fundamental matrix"]
    assert (out / "01_epipolar_lines.png").is_file() and not list(out.glob("02_*.png"))


def test_with_the_reference_an_error_propagates(project):
    path = project / "solutions/sfm/essential.py"
    path.write_text(path.read_text().replace("def extract_camera_pose(", "def _gone(", 1))
    done = course("figures", "--solutions", "--out", str(project / "f"), cwd=project)
    assert done.returncode != 0


# ----------------------------------------------------------------------------- one module


@pytest.fixture
def fake_module(monkeypatch):
    """A figure module ``m99_fake`` whose ``render`` is the test's."""
    module = types.ModuleType("course.figures.m99_fake")
    module.TITLE = "Module 99: fake"
    monkeypatch.setitem(sys.modules, module.__name__, module)
    return module


def test_a_failed_module_leaves_no_figure_no_results_and_no_file(fake_module, tmp_path):
    import matplotlib.pyplot as plt

    context = figures.Context(tmp_path)
    context.results["earlier"] = {"kept": 1}

    def render(context):
        context.results["fake"] = 1
        context.results["earlier"]["added"] = 2
        figure, _ = plt.subplots()
        context.save(figure, "99_partial.png")
        plt.subplots()  # left open
        matplotlib.rcParams["lines.linewidth"] = 9.0
        raise ValueError("bad shape")

    fake_module.render = render
    width = matplotlib.rcParams["lines.linewidth"]
    result, section = figures._render_module("m99_fake", context, [], strict=False)
    assert result.status == figures.FAILED
    assert result.reason.startswith("ValueError: bad shape (tests/test_figures.py, line ")
    assert section.title == "Module 99: fake" and section.paragraphs[0].startswith("**Failed**")
    assert dict(context.results) == {"earlier": {"kept": 1}}
    assert not plt.get_fignums() and not (tmp_path / "99_partial.png").exists()
    assert matplotlib.rcParams["lines.linewidth"] == width
    with pytest.raises(ValueError, match="bad shape"):
        figures._render_module("m99_fake", context, [], strict=True)


def test_a_missing_result_names_the_module_that_makes_it(fake_module, tmp_path):
    context = figures.Context(tmp_path)
    fake_module.render = lambda context: context.results["ransac"]
    done = [figures.ModuleResult("m02_ransac", "Module 2: RANSAC", figures.NOT_IMPLEMENTED, "x")]
    result, _ = figures._render_module("m99_fake", context, done, strict=False)
    assert result.status == figures.NOT_IMPLEMENTED
    assert result.reason == (
        "needs the results of module 2 (Module 2: RANSAC), which is not implemented yet"
    )
    done[0].status = figures.FAILED
    result, _ = figures._render_module("m99_fake", context, done, strict=False)
    assert result.status == figures.SKIPPED and result.reason.endswith("which failed")


def test_an_os_error_outside_the_students_code_propagates(fake_module, tmp_path):
    def render(context):
        raise PermissionError("read-only folder")

    fake_module.render = render
    with pytest.raises(PermissionError):
        figures._render_module("m99_fake", figures.Context(tmp_path), [], strict=False)


# ----------------------------------------------------------------------------- the text


def test_markdown_escapes_pipes_in_tables_and_captions():
    table = Table(["a | b", "|E|"], [["|E - E_true| / |E|", 1.5]], "caption with |x|")
    text = to_markdown([Section("S", tables=[table], figures=[("f.png", "|y| `a|b`")])], "# H")
    lines = text.splitlines()
    assert "| a \\| b | \\|E\\| |" in lines
    assert "| \\|E - E_true\\| / \\|E\\| | 1.5 |" in lines
    assert "*caption with \\|x\\|*" in lines
    assert "*\\|y\\| `a|b`*" in lines  # code spans outside tables stay as they are
    # Every row of the table has as many unescaped pipes as the header.
    rows = [line for line in lines if line.startswith("|")]
    counts = {len(re.findall(r"(?<!\\)\|", row)) for row in rows}
    assert counts == {3}


def test_html_renders_code_bold_and_italic_after_escaping():
    section = Section(
        "T", ["Run `course figures --out <dir>` with **care** and *not* 2 * 3 or a*b*c."]
    )
    html = to_html([section], "# H")
    assert (
        "<p>Run <code>course figures --out &lt;dir&gt;</code> with <strong>care</strong> and "
        "<em>not</em> 2 * 3 or a*b*c.</p>"
    ) in html
    html = to_html([Section("T", ["`<b>**x**</b>`"])], "# H")
    assert "<code>&lt;b&gt;**x**&lt;/b&gt;</code>" in html
