"""The ``course`` command (also ``python -m course``).

Every subcommand runs the student's code in ``course/`` unless ``--solutions`` is given
or ``COURSE_IMPL=solutions`` is set, and exits non-zero with a one-line reason on bad
input.

Where the reference is absent (a student release), ``--solutions`` and the instructor's
commands (release, gradescope, grade-batch) are not offered.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from . import impl

# The reference is here: the instructor's tree, not a student release.
REFERENCE = impl.has_reference()


def _common(parser: argparse.ArgumentParser) -> None:
    if not REFERENCE:  # a release: nothing to switch to
        parser.set_defaults(solutions=False)
        return
    parser.add_argument(
        "--solutions",
        action="store_true",
        help="use the reference solutions/ instead of course/ (same as COURSE_IMPL=solutions)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="course", description="Structure from Motion and NeRF, by hand: course tools."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    figures = commands.add_parser(
        "figures",
        help="render every figure and figures/REPORT.md on the bundled data",
        description=(
            "Render the figures of every module (1 to 8) on the bundled synthetic building "
            "with the student's code in course/"
            + (" (or, with --solutions, the reference in solutions/)" if REFERENCE else "")
            + ", and write them as OUT/NN_*.png with OUT/REPORT.md (the tables, "
            "with links to the figures) and OUT/index.html (the same, figures shown). With "
            "the student's code, a module that is not implemented yet (or that fails) gets a "
            "one-line section in the report saying why, and the other modules still render; "
            "the command then ends with a note that counts them."
        ),
    )
    figures.add_argument(
        "--out",
        type=Path,
        default=Path("figures"),
        help="output folder, created if needed (default: figures/)",
    )
    _common(figures)

    grade = commands.add_parser(
        "grade",
        help="run the autograder (pytest course/) and print the score table",
        description=(
            "Run the autograder, pytest on course/ (the student's code"
            + (", or with --solutions the reference" if REFERENCE else "")
            + "), and print the score of every module in a table at the end; "
            "with --gradescope PATH, also write Gradescope's results.json. Other options are "
            "passed on to pytest, e.g. 'course grade -k ransac' or 'course grade -x'. The "
            "exit status is pytest's."
        ),
    )
    grade.add_argument(
        "--gradescope",
        metavar="PATH",
        help="also write the results in Gradescope's results.json format to PATH",
    )
    _common(grade)

    data = commands.add_parser(
        "data",
        help="regenerate the bundled synthetic datasets",
        description=(
            "Regenerate the bundled synthetic datasets from their generators in "
            "data_synthetic/: OUT/building/ with its images 1.png ... 5.png, calibration.txt, "
            "matching1.txt ... matching4.txt and ground_truth.json. The data are the same "
            "whichever implementation is chosen (no exercise code runs)"
            + (": there is no --solutions" if REFERENCE else "")
            + ". The generators' seeds are fixed."
        ),
    )
    data.add_argument(
        "--out",
        type=Path,
        default=Path("data_synthetic"),
        help="folder to write them into (default: data_synthetic/)",
    )
    data.set_defaults(solutions=False)  # no --solutions: no exercise code runs

    sfm = commands.add_parser(
        "sfm",
        help="reconstruct a course-format dataset: COLMAP text model, .ply and report.json",
        description=(
            "Run the incremental SfM pipeline (course/sfm/pipeline.py) on DATA_DIR, a folder "
            "with calibration.txt and matching1.txt ... (or, with --from-images, the images "
            "1.png/1.jpg ...), and write OUT/sparse/{cameras,images,points3D}.txt (COLMAP's "
            "text model), OUT/points.ply and OUT/report.json (the reprojection error after "
            "every stage and, when DATA_DIR has ground_truth.json, the accuracy)."
        ),
    )
    sfm.add_argument("data_dir", type=Path, metavar="DATA_DIR", help="the dataset folder")
    sfm.add_argument("--out", type=Path, required=True, help="output folder (created)")
    sfm.add_argument(
        "--from-images",
        action="store_true",
        help="match SIFT features on the images first (into OUT/matching/), ignoring the "
        "folder's matching files",
    )
    sfm.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    _common(sfm)
    if REFERENCE:
        _instructor_commands(commands)
    return parser


def _instructor_commands(commands) -> None:
    """release, gradescope and grade-batch: they need the reference, absent in a release."""
    release = commands.add_parser(
        "release",
        help="write the repository a student receives (no solutions)",
        description=(
            "Write into OUT the repository a student receives: course/ with the stubs, the "
            "provided code and the autograder's tests (without the instructor-only "
            "modules), the notebooks with their outputs cleared, data_synthetic/, and a "
            "pyproject.toml, Makefile, .gitignore and README.md for students. No "
            "solutions/, tests/ or bench/, and no solution text. OUT must be empty or new "
            "(--force empties it first); the stubs must be current."
        ),
    )
    release.add_argument("--out", type=Path, required=True, help="the folder to write")
    release.add_argument("--force", action="store_true", help="empty a non-empty OUT first")
    release.set_defaults(solutions=False)

    gradescope = commands.add_parser(
        "gradescope",
        help="build Gradescope's autograder zip (hidden cases, the reference standing in)",
        description=(
            "Build Gradescope's autograder zip: setup.sh (python, a venv, torch, the "
            "package), run_autograder (grades only the exercise files found in the "
            "submission, in a fresh copy of the source tree, and writes results.json), the "
            "grader and its tests, and solutions/ (the reference that stands in for a "
            "broken or missing earlier file). The hidden cases' COURSE_CASE_SEED is drawn "
            "now unless --case-seed is given; the reference is graded with it first and "
            "must score 100%."
        ),
    )
    gradescope.add_argument(
        "--out", type=Path, default=Path("autograder.zip"), help="the zip (default: %(default)s)"
    )
    gradescope.add_argument(
        "--case-seed", type=int, default=None, help="the hidden cases' seed (default: drawn)"
    )
    gradescope.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    gradescope.set_defaults(solutions=False)

    batch = commands.add_parser(
        "grade-batch",
        help="grade a folder of submissions, each in isolation, into a CSV",
        description=(
            "Grade every entry of SUBMISSIONS (a folder or a .zip per student, named after "
            "the student), each in a fresh copy of the source tree with only its exercise "
            "files put in and the reference standing in for a broken earlier file, JOBS at "
            "a time, and write one row per submission to OUT: name, the points of every "
            "module, total, possible, status (graded, or error: reason) and seconds."
        ),
    )
    batch.add_argument("submissions", type=Path, metavar="SUBMISSIONS", help="the folder")
    batch.add_argument("--out", type=Path, required=True, help="the CSV file to write")
    batch.add_argument(
        "--jobs", type=int, default=None, help="submissions graded at once (default: CPUs, <= 8)"
    )
    batch.add_argument(
        "--timeout",
        type=float,
        default=600.0,
        help="seconds one submission may take (default: %(default)s)",
    )
    batch.add_argument(
        "--case-seed",
        type=int,
        default=None,
        help="COURSE_CASE_SEED for hidden cases (default: the environment's, else the "
        "visible cases)",
    )
    batch.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    batch.set_defaults(solutions=False)


def _grade(args: argparse.Namespace, extra: list[str]) -> int:
    command = [sys.executable, "-m", "pytest", str(impl.ROOT / "course")]
    if args.solutions:
        command.append("--solutions")
    if args.gradescope:
        command += ["--gradescope", str(Path(args.gradescope).resolve())]
    return subprocess.call(command + extra, cwd=impl.ROOT)


def _release(args: argparse.Namespace) -> int:
    from .provided.release import ReleaseError, write_release

    try:
        out = write_release(args.out, force=args.force)
    except ReleaseError as error:
        raise ValueError(str(error)) from None
    print(f"wrote the student release to {out}/")
    return 0


def _output_file(path: Path, force: bool) -> None:
    """Refuse an output file that exists (unless ``force``) or whose folder does not."""
    if path.is_dir():
        raise ValueError(f"{path} is a folder")
    if path.exists() and not force:
        raise ValueError(f"{path} exists (--force overwrites it)")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent}/ does not exist")


def _gradescope(args: argparse.Namespace) -> int:
    from .provided.gradescope import GradescopeError, build_autograder

    _output_file(args.out, args.force)
    try:
        seed = build_autograder(args.out, case_seed=args.case_seed)
    except GradescopeError as error:
        raise ValueError(str(error)) from None
    print(f"wrote {args.out} (hidden cases: COURSE_CASE_SEED={seed}, in its run_autograder)")
    return 0


def _grade_batch(args: argparse.Namespace) -> int:
    from .provided.grade_batch import BatchError, grade_batch

    if not args.submissions.is_dir():
        raise ValueError(f"{args.submissions}/ is not a folder")
    _output_file(args.out, args.force)
    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    if args.timeout <= 0:
        raise ValueError(f"--timeout must be positive, got {args.timeout:g}")
    try:
        grade_batch(args.submissions, args.out, args.jobs, args.timeout, case_seed=args.case_seed)
    except BatchError as error:
        raise ValueError(str(error)) from None
    return 0


def _figures(args: argparse.Namespace) -> int:
    from .figures import render_all

    rendering = render_all(args.out)
    count = len(rendering.figures)
    print(f"wrote {rendering.report} and {count} figure{'' if count == 1 else 's'} in {args.out}/")
    note = rendering.note()
    if note:
        print(f"{note}: see {rendering.report}")
    return 0


def _data(args: argparse.Namespace) -> int:
    from data_synthetic import write_bundled

    for folder in write_bundled(args.out):
        print(f"wrote {folder}/")
    return 0


def _jsonable(value):
    """``value`` with numpy types as Python ones and NaN/inf as None (strict JSON)."""
    import math

    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.integer | bool | np.bool_):
        return value.item() if isinstance(value, np.generic) else value
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


def _sfm(args: argparse.Namespace) -> int:
    """``course sfm``: reconstruct, write OUT/sparse/ (COLMAP text), OUT/points.ply and
    OUT/report.json (see ``course sfm --help``).

    When it fails, what it created goes: OUT itself (and the parents it made) when it did
    not exist before, else the entries of OUT that were not there before.
    """
    import shutil

    out = Path(args.out)
    created = None  # the topmost folder of OUT's path that does not exist yet
    for folder in [out, *out.parents]:
        if folder.exists() or folder.is_symlink():
            break
        created = folder
    before = set(out.iterdir()) if created is None and out.is_dir() else set()
    try:
        return _reconstruct(args)
    except BaseException:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        elif out.is_dir():
            for path in set(out.iterdir()) - before:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        raise


def _reconstruct(args: argparse.Namespace) -> int:
    """The work of ``course sfm``, which cleans up after it when it fails."""
    import dataclasses
    import json
    import time

    from data_synthetic.building import load_ground_truth

    from .provided.alignment import reconstruction_accuracy
    from .provided.colmap_io import write_colmap_text, write_ply
    from .provided.features import find_images, match_images
    from .provided.reconstruction import Reconstruction
    from .provided.sfm_dataset import DatasetFormatError, load_sfm_dataset

    data, out = Path(args.data_dir), Path(args.out)
    if not data.is_dir():
        raise DatasetFormatError(f"{data}: dataset folder does not exist")
    pipeline = impl.load("sfm.pipeline")
    out.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}
    features = None
    start = time.perf_counter()
    if args.from_images:
        features = match_images(data, out / "matching")
        images = find_images(data)
        dataset = load_sfm_dataset(out / "matching", n_images=max(images))
        # The tracks live in OUT/matching/, the images stay where they are.
        dataset = dataclasses.replace(
            dataset, image_files=tuple(images.get(i) for i in range(1, max(images) + 1))
        )
        seconds["matching"] = time.perf_counter() - start
    else:
        dataset = load_sfm_dataset(data)

    start = time.perf_counter()
    reconstruction = pipeline.reconstruct(dataset, rng=args.seed)
    seconds["reconstruction"] = time.perf_counter() - start
    if not isinstance(reconstruction, Reconstruction):
        raise ValueError(
            f"reconstruct returned a {type(reconstruction).__name__}, expected a "
            "course.provided.reconstruction.Reconstruction"
        )
    present = [path for path in dataset.image_files if path is not None]
    if present and reconstruction.image_size is None:
        import imageio.v3 as iio

        height, width = iio.improps(present[0]).shape[:2]
        reconstruction.image_size = (int(width), int(height))

    start = time.perf_counter()
    write_colmap_text(out / "sparse", reconstruction)
    write_ply(out / "points.ply", reconstruction.X, reconstruction.colors)
    seconds["writing"] = time.perf_counter() - start

    accuracy = None
    if (data / "ground_truth.json").is_file():
        truth = load_ground_truth(data)
        accuracy = reconstruction_accuracy(
            reconstruction, truth, None if args.from_images else dataset
        )
        if not args.from_images:
            accuracy["noise_px"] = truth["noise_px"]  # the matching files' pixel noise
            accuracy["units"]["noise_px"] = "pixels (std of the noise on each coordinate)"
    report = {
        "dataset": str(data),
        "implementation": impl.implementation(),
        "from_images": bool(args.from_images),
        "seed": args.seed,
        "n_images": dataset.n_images,
        "registered_images": reconstruction.image_ids.tolist(),
        "image_names": dict(
            zip(reconstruction.image_ids.tolist(), reconstruction.image_names, strict=True)
        ),
        "info": reconstruction.info,
        "features": features,
        "stages": reconstruction.stage_table(),
        "final": reconstruction.summary(),
        "accuracy": accuracy,
        "seconds": seconds,
        "files": {"model": "sparse/", "ply": "points.ply", "matching": "matching/"
                  if args.from_images else None},
    }  # fmt: skip
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=2) + "\n")

    final = report["final"]
    print(
        f"registered {reconstruction.n_images} of {dataset.n_images} images, "
        f"{reconstruction.n_points} points; final reprojection error {final['mean_px']:.3f} px "
        f"mean, {final['rms_px']:.3f} px RMS"
    )
    if accuracy:
        print(
            f"against the ground truth: rotation error at most "
            f"{accuracy['rotation_deg']['max']:.3f} deg, centre error at most "
            f"{100 * accuracy['centre_fraction']['max']:.3f}% of the scene size"
        )
    print(f"wrote {out}/sparse/ (COLMAP text model), {out}/points.ply and {out}/report.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "grade":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.solutions:
        impl.use_solutions()
    try:
        if impl.implementation() == "solutions" and not REFERENCE:
            raise ValueError(
                f"{impl.ENV_VAR}=solutions: there is no reference here; unset it to run "
                "your code in course/"
            )
        if args.command == "grade":
            return _grade(args, extra)
        if args.command == "figures":
            return _figures(args)
        if args.command == "sfm":
            return _sfm(args)
        if args.command == "release":
            return _release(args)
        if args.command == "gradescope":
            return _gradescope(args)
        if args.command == "grade-batch":
            return _grade_batch(args)
        return _data(args)
    except NotImplementedError as error:
        hint = (
            " (or run with --solutions for the reference)"
            if impl.implementation() == "course" and REFERENCE
            else ""
        )
        print(f"course {args.command}: {error}{hint}", file=sys.stderr)
    except (ValueError, OSError, impl.ExerciseImportError) as error:
        print(f"course {args.command}: {error}", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"course {args.command}: interrupted", file=sys.stderr)
    return 2
