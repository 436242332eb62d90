"""``course release --out DIR``: write the repository a student receives.

The release holds ``course/`` as it is (the generated stubs, the provided code, the
autograder and its tests, the figures) minus the instructor-only modules below, the
notebooks with their outputs cleared, ``data_synthetic/``, and four files written here:
``pyproject.toml`` (the project's, without ``solutions*`` and ``data_real*`` among the packages and
the project's test and benchmark extras), a ``Makefile`` with the student targets (setup,
grade, test, figures; torch installed as the project's Makefile does), ``.gitignore`` and
a student ``README.md``. There is no ``solutions/``, no ``tests/`` (the project's own),
no ``bench/`` and no ``figures/``.

Without ``solutions/`` the autograder grades each module with the student's own earlier
files, and ``--solutions`` does not exist (``course/conftest.py`` and ``course/cli.py``
offer it only where the reference is present).

The release is built from the instructor's tree only when the stubs are current
(``python -m solutions.make_stubs --check``), and never into a non-empty folder unless
``force`` (which empties it first).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from course import impl
from course.instructor.submission import run_grader

# Modules of course/ for instructors only: building the release and the autograders.
INSTRUCTOR_ONLY = (
    "course/instructor/release.py",
    "course/instructor/gradescope.py",
    "course/instructor/grade_batch.py",
    "course/instructor/submission.py",
)
COPIED = ("course", "data_synthetic")  # as they are, minus INSTRUCTOR_ONLY
IGNORED = ("__pycache__", "*.pyc", ".ipynb_checkpoints", "*.egg-info")


class ReleaseError(Exception):
    """The release cannot be written (one line, for the command line)."""


def torch_spec(root: Path | None = None) -> str:
    """The torch requirement the project's Makefile installs (``TORCH_SPEC ?= ...``)."""
    makefile = Path(root or impl.ROOT) / "Makefile"
    match = re.search(r"^TORCH_SPEC \?= *(\S+)", makefile.read_text(), re.MULTILINE)
    if match is None:
        raise ReleaseError(f"{makefile} sets no TORCH_SPEC")
    return match.group(1)


MAKEFILE = """\
# make setup    once: create .venv with torch (a CPU build where there is no GPU) and the course
# make grade    run the autograder: your score per module (same as make test, pytest course/)
# make figures  render the figures of the modules you have written into figures/
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# tools/setup_torch.py picks the torch build: with no GPU, a CPU build instead of
# the multi-GB CUDA one. TORCH_PIP_ARGS, when given, is passed to pip as it is.
TORCH_SPEC ?= {torch}
TORCH_PIP_ARGS ?=

.PHONY: setup grade test figures clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python tools/setup_torch.py --quiet --spec "$(TORCH_SPEC)" \\
		$(if $(TORCH_PIP_ARGS),--pip-args="$(TORCH_PIP_ARGS)")
	$(BIN)/python -m pip install --quiet -e .
	touch $@

setup: $(BIN)/.installed

# make grade ends on the score: failing tests are part of a score, not an error of make
# (pytest's exit 1); make test keeps pytest's exit status.
grade: setup
	@$(BIN)/python -m pytest course/ || [ $$? -eq 1 ]

test: setup
	$(BIN)/python -m pytest course/

figures: setup
	$(BIN)/course figures --out figures

clean:
	rm -rf $(VENV) figures .pytest_cache
"""

GITIGNORE = """\
.venv/
__pycache__/
*.egg-info/
/build/
/figures/
.ipynb_checkpoints/
results.json
"""

README = """\
# Structure from Motion and NeRF, by hand

```sh
make setup                  # once: creates .venv with everything (needs Python 3.10+)
source .venv/bin/activate
jupyter lab notebooks/      # open 01_fundamental_matrix.ipynb
pytest course/              # or: make grade; your score, per module
```

`make setup` installs torch first, pinned (a CPU build where there is no NVIDIA GPU, so
no multi-GB download), then this package with everything the notebooks and the
autograder need.

You implement Structure from Motion in NumPy (modules 1 to 8), then Neural Radiance
Fields in PyTorch (modules 9 to 11), one module at a time:

{modules}

## Working on a module

Each exercise file starts as a stub: every function you write has its signature, a
docstring with shapes, conventions and references, and a body
`raise NotImplementedError(...)`. Replace that line with your code. The notebook of the
module calls your functions (it reloads your edits automatically) and draws what they
compute. `make figures` (`course figures --out figures`) renders the figures of the
modules you have written, with `figures/REPORT.md`.

Conventions (each docstring repeats them):

- Arrays are NumPy `float64`; pixels are `(N, 2)` arrays `[u, v]`, `u` the column, pixel
  centres at integer coordinates (OpenCV).
- NeRF tensors are torch `float32`; cameras are the Blender/OpenGL ones (camera-to-world
  4x4, looking down -z, +y up) and a pixel's ray passes through its centre (i + 0.5, j + 0.5).
- A pose is `(C, R)`: camera centre `C` in the world and rotation `R` from world to camera,
  `x ~ K R (X - C)`. Functions take and return `C` before `R`.
- `F` satisfies `x2^T F x1 = 0` and has unit Frobenius norm.
- Every public function checks its inputs and raises `ValueError` naming the argument and
  the expected and actual shapes (the helpers in `course/provided/checks.py` do this).

Provided code you may use lives in `course/provided/`: the dataset reader
(`sfm_dataset.py`), camera geometry (`geometry.py`), input checks (`checks.py`) and
plotting (`plotting.py`). The bundled data set is `data_synthetic/building/`.

## Your score

```sh
pytest course/                                   # every module (or: make grade)
pytest course/tests/test_01_fundamental.py       # one module
pytest course/ -k sampson                        # the tests whose name has "sampson"
pytest course/ -s                                # also show what your code prints
```

The run ends with a table of points per module and a total; what it can give:

{points}

What the messages mean:

- `<function> in course/sfm/<file>.py is not implemented yet`: the stub is still there.
- A failing test prints a short diagnostic: what was expected, what came back, on which
  case, and often the usual mistake that gives this result.
- `course/sfm/<file>.py does not import: SyntaxError ...`: fix that file first; only the
  modules that import it fail with it.
- `<file> cannot be graded until <earlier file> (module k) imports`: a later module that
  uses an earlier one waits until that one imports.
- `failed in <function>, module k: fix that first (...)`: the test of a later module
  called your earlier function, and that failed; the points of this module come once the
  earlier one works.
- `... modified its argument ... in place`: work on a copy of the input array.
- `timed out after 60 s`: an endless loop, or a Python loop where NumPy would be
  vectorised (`--test-timeout S` changes the limit).

The tests you see use fixed cases; the graded run of your submission draws other cases
of the same kind, so code that works in general scores the same there.

## Layout

| path | holds |
| --- | --- |
| `course/sfm/`, `course/nerf/` | the exercise files you write |
| `course/provided/` | provided code you may use |
| `course/tests/` | the autograder's tests, one file per module |
| `notebooks/` | one notebook per module |
| `data_synthetic/` | the synthetic scenes, the bundled building and the NeRF scene |

## Training your NeRF

`course nerf train --data data_synthetic/nerf_scene --out runs/nerf` trains your NeRF
(modules 9 to 11) on the bundled scene: minutes on a laptop with the default `cpu`
preset (`--max-minutes M` sets the budget, `--preset tiny` takes seconds). It writes
`runs/nerf/checkpoint.pt`, the test views beside the truth in `runs/nerf/test/`, an orbit
`runs/nerf/orbit.gif` and `runs/nerf/metrics.json` (test PSNR and SSIM); `--resume`
continues a run. `course nerf render --checkpoint runs/nerf/checkpoint.pt --out DIR
--orbit` renders a trained model again.
"""


def _ignore(source_root: Path):
    excluded = {(source_root / path).resolve() for path in INSTRUCTOR_ONLY}
    patterns = shutil.ignore_patterns(*IGNORED)

    def ignore(folder: str, names: list[str]) -> set[str]:
        skipped = set(patterns(folder, names))
        skipped |= {name for name in names if (Path(folder, name).resolve()) in excluded}
        return skipped

    return ignore


def clear_notebook(text: str) -> str:
    """A notebook's JSON with no outputs, execution counts or execution metadata."""
    notebook = json.loads(text)
    for cell in notebook.get("cells", []):
        if cell.get("cell_type") == "code":
            cell["outputs"] = []
            cell["execution_count"] = None
        cell.get("metadata", {}).pop("execution", None)
    return json.dumps(notebook, indent=1, ensure_ascii=False) + "\n"


def student_pyproject(text: str) -> str:
    """The project's pyproject.toml for a release: no solutions or data_real package, no
    project extras."""
    text, count = re.subn(r'"solutions\*",\s*', "", text)
    if count != 1:
        raise ReleaseError('pyproject.toml: no "solutions*" in the packages to take out')
    # data_real serves the project's own tests and benchmarks, and is not released.
    text = re.sub(r',\s*"data_real\*"', "", text)
    text = re.sub(
        r'^description = ".*"$',
        'description = "Structure from Motion implemented by hand: exercises and autograder."',
        text,
        flags=re.MULTILINE,
    )
    # The test and benchmark extras serve the project's own tests/ and bench/.
    text = re.sub(r"^\[project\.optional-dependencies\]\n.*?(?=^\[)", "", text, flags=re.M | re.S)
    lines = [
        line
        for line in text.splitlines()
        if not (line.lstrip().startswith("#") and re.search(r"solutions|tests/|bench", line))
    ]
    return "\n".join(lines) + "\n"


def _module_table(root: Path) -> str:
    rows = ["| module | exercise file | notebook |", "| --- | --- | --- |"]
    notebooks = {path.name[:2]: path.name for path in (root / "notebooks").glob("*.ipynb")}
    for name, number in impl.SYLLABUS.items():
        notebook = notebooks.get(f"{number:02d}")
        rows.append(
            f"| {number} | `course/{name.replace('.', '/')}.py` | "
            + (f"`notebooks/{notebook}` |" if notebook else "- |")
        )
    return "\n".join(rows)


def _points_table(release: Path) -> str:
    """The points of every module, from grading the release's own stubs."""
    env = {k: v for k, v in os.environ.items() if k not in ("COURSE_IMPL", "COURSE_CASE_SEED")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    run = run_grader(release, env=env)
    if run.results is None:
        tail = run.output.strip().splitlines()[-1:] or [""]
        raise ReleaseError(f"the release's autograder did not run: {tail[0]}")
    tests = run.results["tests"]
    points: dict[str, list[float]] = {}
    for test in tests:
        module = test["name"].rsplit(": ", 1)[0]
        row = points.setdefault(module, [0.0, 0])
        row[0] += test["max_score"]
        row[1] += 1
    rows = ["| module | points | tests |", "| --- | --- | --- |"]
    rows += [f"| {module} | {p:g} | {n} |" for module, (p, n) in points.items()]
    total = sum(p for p, _ in points.values())
    rows.append(f"| total | {total:g} | {sum(n for _, n in points.values())} |")
    return "\n".join(rows)


def _check_out(out: Path, root: Path, force: bool) -> None:
    resolved = out.resolve()
    if resolved == root or resolved in root.parents:
        raise ReleaseError(f"{out} holds the course's own tree")
    inside = resolved.relative_to(root).parts[0] if root in resolved.parents else None
    if inside in ("course", "solutions", "notebooks", "data_synthetic", "tests", "bench", "tools"):
        raise ReleaseError(f"{out} is inside the course's own {inside}/")
    if out.exists() and not out.is_dir():
        raise ReleaseError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ReleaseError(f"{out} is not empty (--force empties it first)")
        for path in out.iterdir():
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()


def write_release(out: Path, force: bool = False, log=print) -> Path:
    """Write the student release into ``out`` (see the module docstring)."""
    root = impl.ROOT
    out = Path(out)
    if not impl.has_reference():
        raise ReleaseError(f"{root}/solutions/ is missing: a release is built from the reference")
    _check_out(out, root, force)
    from solutions.make_stubs import out_of_date

    stale = out_of_date()
    if stale:
        raise ReleaseError(
            f"the stubs are out of date ({', '.join(stale)}): run python -m solutions.make_stubs"
        )
    out.mkdir(parents=True, exist_ok=True)
    for name in COPIED:
        shutil.copytree(root / name, out / name, ignore=_ignore(root), dirs_exist_ok=True)
    # The stubs' banner names the reference they were generated from: not in a release.
    for package in impl.EXERCISE_PACKAGES:
        for stub in sorted((out / "course" / package).glob("*.py")):
            lines = stub.read_text().splitlines(keepends=True)
            kept = [line for line in lines if not line.startswith("# (Generated from solutions/")]
            if kept != lines:
                stub.write_text("".join(kept))
    (out / "notebooks").mkdir()
    for notebook in sorted((root / "notebooks").glob("*.ipynb")):
        (out / "notebooks" / notebook.name).write_text(clear_notebook(notebook.read_text()))
    (out / "pyproject.toml").write_text(student_pyproject((root / "pyproject.toml").read_text()))
    (out / "Makefile").write_text(MAKEFILE.format(torch=torch_spec(root)))
    (out / ".gitignore").write_text(GITIGNORE)
    log(f"grading the release's stubs in {out}/ for the score table of its README ...")
    points = _points_table(out)
    (out / "README.md").write_text(README.format(modules=_module_table(root), points=points))
    return out
