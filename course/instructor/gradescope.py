"""``course gradescope``: build Gradescope's autograder zip.

Gradescope (https://gradescope-autograders.readthedocs.io/en/latest/specs/) unpacks the
zip into ``/autograder/source`` and runs ``setup.sh`` there once, to build the image; then,
for every submission, ``run_autograder``, with the student's upload in
``/autograder/submission``; the results must be in ``/autograder/results/results.json``.

The zip holds

* ``setup.sh``: installs python3, pip and venv with apt when they are missing, creates the
  virtual environment ``/autograder/venv``, installs torch there with
  ``tools/setup_torch.py --spec`` (a CPU build: Gradescope has no GPU), then the
  package itself (``pip install /autograder/source``);
* ``run_autograder``: ``python -m course.instructor.submission`` from the source tree, which
  finds the student's exercise files in the submission (the repository layout
  ``course/sfm/ransac.py`` or the bare files, at the top or anywhere below), copies only
  those into a fresh copy of the source tree (never a student's tests or grader), runs
  ``pytest course/ --gradescope`` there with ``COURSE_CASE_SEED`` set to the bundle's secret,
  and writes results.json (score 0 and the reason when grading itself fails). The python
  is ``$AUTOGRADER_PYTHON`` when set, else the venv's that ``setup.sh`` made, else
  ``python3`` on PATH; the root is ``$AUTOGRADER_ROOT`` when set, else ``/autograder``;
* the source: ``course/`` (grader, tests, provided code, stubs), ``solutions/`` (the
  reference, which stands in for a student's earlier file that is broken or missing;
  students never see the zip), ``data_synthetic/``, ``pyproject.toml`` and a README.

The hidden cases: the secret ``COURSE_CASE_SEED`` is drawn when the zip is built (the
``secrets`` module) unless ``--case-seed N`` is given. Every seeded synthetic test case is
then drawn from a stream keyed by both seeds (``data_synthetic.scenes.case_rng``), so the
graded cases differ from the visible ones and an answer hard-coded to those fails. Before
the zip is written the reference is graded with that seed (``pytest course/ --solutions``,
about 10 s); a drawn seed on which it does not score 100% is replaced by another, a given
one is refused, so the hidden cases never fail a correct submission.
"""

from __future__ import annotations

import os
import re
import secrets
import zipfile
from pathlib import Path

from course import impl
from course.instructor.release import torch_spec
from course.instructor.submission import TREE, run_grader

DRAWS = 5  # seeds tried before giving up on drawing one the reference passes

SETUP_SH = """\
#!/usr/bin/env bash
# Gradescope runs this once, to build the image; the zip is unpacked in /autograder/source.
set -euo pipefail
ROOT="${{AUTOGRADER_ROOT:-/autograder}}"
SOURCE="$ROOT/source"
if ! command -v python3 >/dev/null || ! python3 -c "import venv, ensurepip" 2>/dev/null; then
    apt-get update
    DEBIAN_FRONTEND=noninteractive apt-get install -y python3 python3-pip python3-venv
fi
python3 -m venv "$ROOT/venv"
"$ROOT/venv/bin/python" -m pip install --quiet --upgrade pip
# torch first, pinned, as the course's Makefile does (a CPU build: there is no GPU). Where
# the pinned version has no wheel for this image's Python, the range the package declares.
SETUP_TORCH="$SOURCE/tools/setup_torch.py"
"$ROOT/venv/bin/python" "$SETUP_TORCH" --quiet --spec "{torch}" \
    || "$ROOT/venv/bin/python" "$SETUP_TORCH" --quiet --spec "{torch_range}"
"$ROOT/venv/bin/python" -m pip install --quiet "$SOURCE"
"""


def _torch_range() -> str:
    """The torch requirement that pyproject.toml declares, e.g. ``torch>=2.1,<3``."""
    text = (impl.ROOT / "pyproject.toml").read_text()
    match = re.search(r'^\s*"(torch[<>=!~][^"]*)"', text, re.M)
    if match is None:
        raise ValueError("pyproject.toml declares no torch requirement")
    return match.group(1)


RUN_AUTOGRADER = """\
#!/usr/bin/env bash
# Gradescope runs this for every submission: grade the exercise files found in
# $ROOT/submission with the hidden cases, and write $ROOT/results/results.json.
set -u
ROOT="${{AUTOGRADER_ROOT:-/autograder}}"
SOURCE="$ROOT/source"
RESULTS="$ROOT/results/results.json"
# The hidden cases (drawn when this autograder was built; the reference scores 100% on them).
export COURSE_CASE_SEED={case_seed}
# The python of the venv that setup.sh made, unless AUTOGRADER_PYTHON names another.
PYTHON="${{AUTOGRADER_PYTHON:-}}"
if [ -z "$PYTHON" ]; then
    if [ -x "$ROOT/venv/bin/python" ]; then PYTHON="$ROOT/venv/bin/python"; else PYTHON=python3; fi
fi
mkdir -p "$ROOT/results"
cd "$SOURCE" || exit 1
"$PYTHON" -m course.instructor.submission --source "$SOURCE" --submission "$ROOT/submission" \\
    --results "$RESULTS" --case-seed "$COURSE_CASE_SEED"
if [ ! -s "$RESULTS" ]; then
    # The grader did not even start: still a valid results.json, saying so.
    echo '{{"score": 0, "output": "The autograder could not run.", "tests": []}}' >"$RESULTS"
fi
exit 0
"""

README = """\
# Autograder of the course "Structure from Motion and NeRF, by hand"

Built by `course gradescope`. `setup.sh` builds the image, `run_autograder` grades one
submission (see the docstring of `course/instructor/gradescope.py` in the course's tree).
"""


class GradescopeError(Exception):
    """The autograder cannot be built (one line, for the command line)."""


def draw_case_seed() -> int:
    """A secret, non-zero ``COURSE_CASE_SEED``."""
    return secrets.randbelow(2**31 - 2) + 1


def reference_score(case_seed: int, root: Path | None = None) -> tuple[float, float]:
    """(earned, possible) of the reference graded on the cases of ``case_seed``."""
    root = Path(root or impl.ROOT)
    env = {k: v for k, v in os.environ.items() if k != "COURSE_IMPL"}
    env["COURSE_CASE_SEED"] = str(case_seed)
    run = run_grader(root, "--solutions", env=env)
    results = run.results
    if results is None:
        tail = run.output.strip().splitlines()[-1:] or [""]
        raise GradescopeError(f"grading the reference failed: {tail[0]}")
    possible = sum(test["max_score"] for test in results["tests"])
    return float(results["score"]), float(possible)


def choose_case_seed(case_seed: int | None, log=print) -> int:
    """``case_seed``, or a drawn one, on which the reference scores 100%."""
    given = case_seed is not None
    for _ in range(1 if given else DRAWS):
        seed = case_seed if given else draw_case_seed()
        if seed == 0:
            raise GradescopeError("--case-seed must be non-zero (0 means the visible cases)")
        log(f"grading the reference on the hidden cases of case seed {seed} ...")
        earned, possible = reference_score(seed)
        if possible and earned == possible:
            return seed
        log(f"the reference scored {earned:g} of {possible:g} with case seed {seed}")
    if given:
        raise GradescopeError(
            f"the reference does not score 100% with case seed {case_seed}; choose another"
        )
    raise GradescopeError(
        f"the reference did not score 100% on any of {DRAWS} drawn case seeds; "
        "some tests are too tight for other cases"
    )


def _add_text(archive: zipfile.ZipFile, name: str, text: str, executable: bool) -> None:
    info = zipfile.ZipInfo(name, date_time=(2024, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = (0o100755 if executable else 0o100644) << 16
    archive.writestr(info, text)


def build_autograder(out: Path, case_seed: int | None = None, log=print) -> int:
    """Write the autograder zip to ``out``; return its case seed."""
    root = impl.ROOT
    if not impl.has_reference():
        raise GradescopeError(f"{root}/solutions/ is missing: the autograder needs the reference")
    seed = choose_case_seed(case_seed, log)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".part")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
        _add_text(
            archive,
            "setup.sh",
            SETUP_SH.format(torch=torch_spec(), torch_range=_torch_range()),
            True,
        )
        _add_text(archive, "run_autograder", RUN_AUTOGRADER.format(case_seed=seed), True)
        _add_text(archive, "README.md", README, False)
        for name in TREE:
            path = root / name
            if path.is_file() and name != "README.md":
                archive.write(path, name)
            for file in sorted(path.rglob("*")) if path.is_dir() else []:
                skip = {"__pycache__", ".ipynb_checkpoints"} & set(file.parts)
                if file.is_file() and not skip and file.suffix != ".pyc":
                    archive.write(file, file.relative_to(root).as_posix())
    partial.replace(out)
    return seed
