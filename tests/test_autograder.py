"""The autograder itself: the reference scores 100%, the stubs 0 with clean failures,
broken or hanging student code is contained, and results.json is what Gradescope reads."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys

import pytest

from .helpers import ROOT, grade


@pytest.fixture(scope="module")
def reference_run():
    return grade(ROOT, solutions=True)


@pytest.fixture(scope="module")
def stub_run():
    return grade(ROOT)


def test_the_readme_gives_each_modules_points(reference_run):
    # The README's table of modules states the points each is worth: the grader's own.
    graded: dict[int, float] = {}
    for test in reference_run.results["tests"]:
        module = int(re.match(r"Module (\d+):", test["name"]).group(1))
        graded[module] = graded.get(module, 0.0) + test["max_score"]
    table = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        row = re.match(r"\| (\d+) .*\| (\d+) \|$", line)
        if row:
            table[int(row.group(1))] = float(row.group(2))
    total = re.search(r"^\| all \d+ modules \| \| \| (\d+) \|$",
                      (ROOT / "README.md").read_text(), re.M)  # fmt: skip
    assert table == graded
    assert total and float(total.group(1)) == sum(graded.values())


def test_reference_scores_full_marks(reference_run):
    failed = [
        t["name"] + ": " + t["output"]
        for t in reference_run.results["tests"]
        if t["status"] != "passed"
    ]
    assert reference_run.returncode == 0, reference_run.output[-3000:]
    assert not failed, failed
    total = sum(t["max_score"] for t in reference_run.results["tests"])
    assert total > 0
    assert reference_run.results["score"] == total
    assert re.search(r"^total\s+(\S+)\s+(\S+)\s+\(100%\)$", reference_run.output, re.M), (
        reference_run.output[-2000:]
    )
    assert "grading solutions/" in reference_run.output


def _module_labels() -> list[str]:
    """The first docstring line of every autograder test file, in syllabus order."""
    labels = []
    for path in sorted((ROOT / "course" / "tests").glob("test_*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text()))
        labels.append(doc.splitlines()[0].rstrip("."))
    return labels


def test_every_module_has_a_row_in_the_score_table(reference_run, stub_run):
    labels = _module_labels()
    assert len(labels) >= 8 and labels[0] == "Module 1: fundamental matrix", labels
    for run in (reference_run, stub_run):
        rows = re.findall(r"^(Module \d+: .+?)\s{2,}(\S+)\s+(\S+)\s+(\d+)/(\d+)", run.output, re.M)
        assert [row[0] for row in rows] == labels, rows
        for label, earned, possible, passed, tests in rows:
            expected = possible if run is reference_run else "0"
            assert earned == expected and float(possible) > 0, (label, earned, possible)
            assert (passed == tests) == (run is reference_run), (label, passed, tests)


def test_the_score_is_the_last_thing_shown(reference_run, stub_run):
    for run in (reference_run, stub_run):
        lines = run.output.rstrip().splitlines()
        assert re.fullmatch(r"total\s+\S+\s+\S+\s+\(\d+%\)", lines[-1]), lines[-5:]
        # pytest's closing line comes before the table, and no "FAILED ..." list follows it.
        assert re.search(r"^=+ \d+ (passed|failed).* in [\d.]+s", run.output, re.M)
        assert not re.search(r"^FAILED ", run.output, re.M), run.output[-2000:]


def test_stubs_score_zero_with_one_line_failures(stub_run):
    assert stub_run.returncode == 1, stub_run.output[-3000:]
    tests = stub_run.results["tests"]
    assert tests and all(t["status"] == "failed" for t in tests)
    assert stub_run.results["score"] == 0
    # Failures only: no test errors (collection or fixture errors would say "error").
    (summary,) = re.findall(r"^=+ (\d+ failed.*) =+$", stub_run.output, re.M)
    assert "error" not in summary, summary
    for test in tests:
        message = test["output"]
        assert "\n" not in message and "Traceback" not in message, message
        stub = r"[\w.]+ in course/\w+/\w+\.py is not implemented yet"  # Class.method too
        assert re.fullmatch(stub, message), message


def test_gradescope_results_are_valid(reference_run, stub_run):
    for results in (reference_run.results, stub_run.results):
        assert set(results) >= {"score", "tests"}
        assert isinstance(results["score"], int | float)
        names = [t["name"] for t in results["tests"]]
        assert len(names) == len(set(names))
        for test in results["tests"]:
            assert isinstance(test["name"], str) and test["name"]
            assert isinstance(test["score"], int | float) and isinstance(
                test["max_score"], int | float
            )
            assert 0 <= test["score"] <= test["max_score"]
            assert test["status"] in ("passed", "failed")
            assert isinstance(test["output"], str)
            assert test["visibility"] in ("visible", "hidden", "after_due_date", "after_published")
        assert results["score"] == sum(t["score"] for t in results["tests"])


def _use_reference(project, name):
    shutil.copy(
        project / "solutions" / "sfm" / f"{name}.py", project / "course" / "sfm" / f"{name}.py"
    )


def test_a_syntax_error_fails_only_that_module(project_copy):
    _use_reference(project_copy, "ransac")
    (project_copy / "course/sfm/fundamental.py").write_text("def broken(:\n    pass\n")
    run = grade(project_copy)
    module1, module2 = run.tests("Module 1"), run.tests("Module 2")
    assert module1 and all(t["status"] == "failed" for t in module1)
    for test in module1:
        assert test["output"].startswith(
            "course/sfm/fundamental.py does not import: SyntaxError"
        ), test
    # RANSAC is graded with the reference 8-point algorithm standing in for the broken file.
    assert module2 and all(t["status"] == "passed" for t in module2), module2


def test_an_import_error_is_reported_with_the_file(project_copy):
    stub = project_copy / "course/sfm/ransac.py"
    stub.write_text(stub.read_text() + "\nimport numpy_misspelled\n")
    run = grade(project_copy, "-k", "test_02")
    outputs = {t["output"] for t in run.tests("Module 2")}
    assert outputs == {
        "course/sfm/ransac.py does not import: "
        "ModuleNotFoundError: No module named 'numpy_misspelled'"
    }


# The time-out tests give the test that runs into the hang a short limit of its own and
# every other test a limit that only a hang can reach (a test keeps a `timeout` marker it
# already has; the grader gives --test-timeout to the others), so that on a loaded machine
# the slow but finite tests are not the ones stopped. No test here reads a clock.
HANG_LIMIT_S = 5
GENEROUS_LIMIT_S = 300


def _short_limit_for(project, file_prefix: str, name_part: str = "") -> None:
    """A conftest.py at the top of ``project`` that gives the tests of the autograder's
    test file ``file_prefix`` whose names contain ``name_part`` a limit of HANG_LIMIT_S."""
    (project / "conftest.py").write_text(
        "import pytest\n\n\n"
        "@pytest.hookimpl(tryfirst=True)\n"
        "def pytest_collection_modifyitems(items):\n"
        "    for item in items:\n"
        f"        if item.path.name.startswith({file_prefix!r}) and {name_part!r} in item.name:\n"
        f'            item.add_marker(pytest.mark.timeout({HANG_LIMIT_S}, method="signal"))\n'
    )


def test_a_hang_costs_one_time_out(project_copy):
    for name in ("fundamental", "ransac"):
        _use_reference(project_copy, name)
    path = project_copy / "course/sfm/fundamental.py"
    source = path.read_text()
    body = '    F = check_array(F, "F", (3, 3))\n    x1 = check_array(x1, "x1", (None, 2))\n    x2'
    assert source.count(body) == 1
    path.write_text(source.replace(body, "    while True:\n        pass\n" + body))
    # The Sampson tests of module 1 have the short limit: the first of them runs into the
    # hang. Module 2's tests, slow on a loaded machine, have the generous one.
    _short_limit_for(project_copy, "test_01_", "sampson")
    run = grade(project_copy, "--test-timeout", str(GENEROUS_LIMIT_S), "-k", "test_01 or test_02")
    module1 = run.tests("Module 1")
    calls = [t for t in module1 if "sampson" in t["name"]]
    timed_out = [t for t in module1 if t["output"].startswith("timed out after")]
    # The first test that calls it waits the time-out and names the function; the others
    # fail at once, without calling it (had they waited, they would say "timed out" too).
    assert len(timed_out) == 1, module1
    assert timed_out[0] is calls[0], (timed_out, calls)
    assert timed_out[0]["output"].startswith(
        f"timed out after {HANG_LIMIT_S} s in sampson_distance (course/sfm/fundamental.py)"
    ), timed_out
    later = [t for t in calls if t not in timed_out]
    assert len(later) >= 3, calls
    for test in later:
        assert test["status"] == "failed"
        assert test["output"] == (
            f"sampson_distance did not return within {HANG_LIMIT_S} s in an earlier test"
        )
    # The other tests of module 1 that call it, whatever their limit, fail at once too.
    bad_values = [t for t in module1 if "refused_naming_the_argument" in t["name"]]
    assert bad_values and bad_values[0]["output"] == later[0]["output"], bad_values
    # Module 2 is graded with the reference Sampson distance standing in: it loses nothing.
    module2 = run.tests("Module 2")
    assert module2 and all(t["status"] == "passed" for t in module2), module2


def test_a_hanging_function_is_stopped(project_copy):
    _use_reference(project_copy, "fundamental")
    stub = project_copy / "course/sfm/ransac.py"
    body = '    raise NotImplementedError("get_inliers_ransac'
    stub.write_text(stub.read_text().replace(body, "    while True:\n        pass\n" + body))
    _short_limit_for(project_copy, "test_02_")
    run = grade(
        project_copy,
        "--test-timeout", str(GENEROUS_LIMIT_S),
        "-k", "(test_01 or test_02) and (bad_input or rng or sampson)",
    )  # fmt: skip
    module2 = run.tests("Module 2")
    first, *later = module2
    assert first["output"].startswith(f"timed out after {HANG_LIMIT_S} s in get_inliers_ransac"), (
        first
    )
    assert later and all(
        t["output"]
        == f"get_inliers_ransac did not return within {HANG_LIMIT_S} s in an earlier test"
        for t in later
    ), later
    module1 = run.tests("Module 1")
    assert module1 and all(t["status"] == "passed" for t in module1), module1


def test_mutated_input_and_printing_are_contained(project_copy):
    _use_reference(project_copy, "fundamental")
    path = project_copy / "course/sfm/fundamental.py"
    source = path.read_text()
    # A common slip: normalising the caller's array in place, while printing a lot.
    source = source.replace(
        "    centroid = x.mean(axis=0)\n",
        "    centroid = x.mean(axis=0)\n    for i in range(2000):\n        print('debug', i)\n",
        1,
    ).replace('    x = check_array(x, "x", (None, 2), min_rows=1)\n', "", 1)
    source = source.replace(
        "return s * (x - centroid), T", "x -= centroid\n    x *= s\n    return x, T"
    )
    path.write_text(source)
    run = grade(project_copy, "-k", "normalize_points_centroid")
    (test,) = run.tests("Module 1")
    assert test["status"] == "failed"
    assert test["output"] == (
        "normalize_points (course/sfm/fundamental.py) modified its argument x in place; "
        "work on a copy (e.g. x = x.copy() or x - c instead of x -= c)"
    )
    assert "debug 1999" not in run.output


def test_course_grade_runs_the_autograder():
    done = subprocess.run(
        [sys.executable, "-m", "course", "grade", "--solutions", "-k", "sampson"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert re.search(r"^total\s+\S+\s+\S+\s+\(100%\)$", done.stdout, re.M), done.stdout[-2000:]


def test_without_the_reference_a_failure_in_an_earlier_module_is_named(project_copy):
    # A student release: no solutions/, module 1 not written yet, module 2 written.
    _use_reference(project_copy, "ransac")
    shutil.rmtree(project_copy / "solutions")
    run = grade(project_copy, "-k", "test_02")
    # Its bad-input test passes: RANSAC checks its own arguments before calling module 1.
    module2 = [t for t in run.tests("Module 2") if t["status"] == "failed"]
    assert len(module2) >= 5, run.tests("Module 2")
    for test in module2:
        assert test["output"].startswith("failed in `estimate_fundamental_matrix`, module 1: ")
        assert "fix that first" in test["output"] and "solutions" not in test["output"], test


def test_without_the_reference_a_broken_file_fails_only_its_dependents(project_copy):
    _use_reference(project_copy, "ransac")
    _use_reference(project_copy, "essential")
    shutil.rmtree(project_copy / "solutions")
    (project_copy / "course/sfm/fundamental.py").write_text("def broken(:\n    pass\n")
    run = grade(project_copy, "-k", "test_01 or test_02 or test_03")
    module2, module3 = run.tests("Module 2"), run.tests("Module 3")
    assert module2 and module3, run.output[-2000:]  # each was collected
    for test in module2:
        assert test["output"].startswith(
            "course/sfm/ransac.py cannot be graded until course/sfm/fundamental.py (module 1) "
            "imports: SyntaxError"
        ), test
    # Module 3 imports no other exercise: it is graded as usual.
    assert all(t["status"] == "passed" for t in module3), module3
    assert "ModuleNotFoundError" not in run.output and "--solutions" not in run.output


def test_with_the_reference_each_module_measures_its_own_code(project_copy):
    # Module 1 not written: module 2 is graded with the reference 8-point algorithm.
    _use_reference(project_copy, "ransac")
    run = grade(project_copy, "-k", "test_01 or test_02")
    module1, module2 = run.tests("Module 1"), run.tests("Module 2")
    assert module1 and module2, run.output[-2000:]  # each was collected
    assert all(t["status"] == "failed" for t in module1)
    assert all(t["status"] == "passed" for t in module2), module2
