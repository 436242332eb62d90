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

``setup.sh``, ``run_autograder`` and the README are the files ``templates/gradescope_setup.sh``,
``templates/gradescope_run_autograder`` and ``templates/gradescope_README.md`` beside this
module; the first two are ``str.format`` templates (a literal brace is doubled): ``{torch}``
is the project's ``TORCH_SPEC``, ``{torch_range}`` the torch requirement of
``pyproject.toml``, ``{case_seed}`` the hidden cases' seed. ``docs/grading.md`` describes
the grading for instructors.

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
from course.instructor.release import template, torch_spec
from course.instructor.submission import TREE, run_grader

DRAWS = 5  # seeds tried before giving up on drawing one the reference passes


def _torch_range() -> str:
    """The torch requirement that pyproject.toml declares, e.g. ``torch>=2.1,<3``."""
    text = (impl.ROOT / "pyproject.toml").read_text()
    match = re.search(r'^\s*"(torch[<>=!~][^"]*)"', text, re.M)
    if match is None:
        raise ValueError("pyproject.toml declares no torch requirement")
    return match.group(1)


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
            template("gradescope_setup.sh").format(torch=torch_spec(), torch_range=_torch_range()),
            True,
        )
        run_autograder = template("gradescope_run_autograder").format(case_seed=seed)
        _add_text(archive, "run_autograder", run_autograder, True)
        _add_text(archive, "README.md", template("gradescope_README.md"), False)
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
