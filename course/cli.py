"""The ``course`` command (also ``python -m course``).

Every subcommand runs the student's code in ``course/`` unless ``--solutions`` is given
or ``COURSE_IMPL=solutions`` is set, and exits non-zero with a one-line reason on bad
input.

Where the reference is absent (a student release), ``--solutions`` and the instructor's
commands (release, gradescope, grade-batch) are not offered.

This module only dispatches: ``build_parser`` defines the commands and their options,
``COMMANDS`` maps each to its handler, and each handler calls into the module that does
the command's job (``course sfm``: ``course.engine.sfm_command``).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from collections.abc import Callable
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
            "Render the figures of every module (1 to 11) on the bundled synthetic data "
            "with the student's code in course/"
            + (" (or, with --solutions, the reference in solutions/)" if REFERENCE else "")
            + ", and write them as OUT/NN_*.png with OUT/REPORT.md (the tables, "
            "with links to the figures) and OUT/index.html (the same, figures shown). With "
            "the student's code, a module that is not implemented yet (or that fails) gets a "
            "one-line section in the report saying why, and the other modules still render; "
            "the command then ends with a note that counts them. Modules 10 and 11 train a "
            "NeRF on the bundled scene once (minutes, the cpu preset) into OUT/nerf/ and "
            "reuse it while the code, data and budget are unchanged."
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
            "matching1.txt ... matching4.txt and ground_truth.json, and OUT/nerf_scene/ (the "
            "Blender-format NeRF scene: transforms_{train,val,test}.json, RGBA images, the "
            "test views' true depth), OUT/scnerf_forward/ and OUT/scnerf_object/ (the "
            "self-calibration scenes, rendered through a distorted camera, with "
            "ground_truth.json) and OUT/building_nerf/ (the building in 30 lightly distorted "
            "views). The data are the same "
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

    def sfm_out(text: str) -> Path:
        if not text:  # Path("") is the current folder
            raise argparse.ArgumentTypeError("is empty: give the output folder's name")
        return Path(text)

    sfm.add_argument(
        "--out",
        type=sfm_out,
        required=True,
        help="output folder (created; not DATA_DIR: the dataset's files are never changed)",
    )
    sfm.add_argument(
        "--from-images",
        action="store_true",
        help="match SIFT features on the images first (into OUT/matching/), ignoring the "
        "folder's matching files",
    )
    sfm.add_argument("--seed", type=int, default=0, help="seed of every random choice")

    def positive(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
        return value

    def count(text: str) -> int:
        if not text.isdigit():
            raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
        return int(text)

    tuning = sfm.add_argument_group(
        "thresholds and matching (defaults: see course/engine/sfm_command.py)"
    )
    tuning.add_argument("--ransac-threshold", type=positive, default=None, metavar="PX",
                        help="RANSAC's Sampson threshold for F (default: 1.96 times the "
                             "matches' noise, measured on the data)")  # fmt: skip
    tuning.add_argument("--reprojection-threshold", type=positive, default=None, metavar="PX",
                        help="PnP's threshold and the largest reprojection error kept "
                             "(default: 4 times the measured noise)")  # fmt: skip
    tuning.add_argument("--min-angle", type=positive, default=None, metavar="DEG",
                        help="drop points whose widest triangulation angle is smaller "
                             "(default: 1.5)")  # fmt: skip
    tuning.add_argument(
        "--ratio",
        type=positive,
        default=None,
        help="--from-images: Lowe's ratio test (default: 0.8)",
    )
    tuning.add_argument(
        "--max-features",
        type=count,
        default=None,
        metavar="N",
        help="--from-images: keypoints kept per image, 0 for all (default)",
    )
    tuning.add_argument("--contrast-threshold", type=positive, default=None, metavar="C",
                        help="--from-images: SIFT's contrast threshold (default: 0.02, "
                             "COLMAP's)")  # fmt: skip
    _common(sfm)
    _nerf_commands(commands)
    _scnerf_commands(commands)
    if REFERENCE:
        _instructor_commands(commands)
    return parser


def _scnerf_commands(commands) -> None:
    """course scnerf train (modules 12 and 13's trainer)."""
    scnerf = commands.add_parser(
        "scnerf",
        help="train a self-calibrating NeRF: the scene and the camera together",
        description="Train the self-calibrating NeRF of modules 12 and 13 (course/scnerf/).",
    )
    scnerf_commands = scnerf.add_subparsers(dest="scnerf_command", required=True, metavar="COMMAND")
    train = scnerf_commands.add_parser(
        "train",
        help="learn the camera with the scene; writes camera.json and metrics.json",
        description=(
            "Train a NeRF whose rays come from course/scnerf/camera.py's "
            "SelfCalibratingCamera on the self-calibration dataset DIR "
            "(transforms_{train,test}.json hold the initial camera, ground_truth.json, when "
            "present, the truth), with the projected ray distance on SIFT correspondences "
            "and the curriculum of course/scnerf/curriculum.py. Writes OUT/camera.json (the "
            "learned fl_x, fl_y, cx, cy, k1, k2 and poses), OUT/metrics.json (PSNR and SSIM "
            "of the held-out views after aligning the poses, the camera's errors when the "
            "truth is known), OUT/test/ and OUT/checkpoint.pt."
        ),
    )
    train.add_argument("--data", type=Path, required=True, metavar="DIR", help="the dataset")
    train.add_argument("--out", type=Path, required=True, help="output folder (created)")
    train.add_argument(
        "--init",
        choices=("given", "self"),
        default="given",
        help="start from the dataset's camera (given, the default) or from the paper's "
        "self-calibration start (focal = image width, centred principal point, no "
        "distortion, identity poses: for forward-facing captures)",
    )
    train.add_argument(
        "--stages",
        default="camera,distortion,prd",
        help="the curriculum's stages after NeRF alone, comma separated, from camera "
        "(intrinsics and extrinsics), distortion (radial and ray offsets) and prd (the "
        "projected ray distance); 'none' freezes the camera (default: all three)",
    )
    train.add_argument(
        "--schedule",
        default="0.1,0.15,0.2",
        help="when camera, distortion and prd start, as fractions of the budget "
        "(default 0.1,0.15,0.2)",
    )
    train.add_argument(
        "--fix-aspect-ratio",
        action="store_true",
        help="keep fy / fx at the start's value (for a start whose pixel aspect is known, "
        "such as a calibrated K or an SfM result: cameras at one height barely constrain "
        "fy on their own); default: fx and fy learned apart, as in the paper",
    )
    train.add_argument(
        "--preset", choices=("tiny", "cpu", "paper"), default="cpu", help="the NeRF preset"
    )
    train.add_argument(
        "--max-minutes", type=float, default=None, help="training time budget in minutes"
    )
    train.add_argument(
        "--iterations", type=int, default=None, help="steps, instead of the preset's"
    )
    train.add_argument(
        "--resume", action="store_true", help="continue from OUT/checkpoint.pt if it exists"
    )
    train.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    _common(train)


def _nerf_commands(commands) -> None:
    """course nerf train and course nerf render (modules 9 to 11's trainer)."""
    nerf = commands.add_parser(
        "nerf",
        help="train a NeRF on a Blender-format scene, or render a trained one",
        description="Train the NeRF of modules 9 to 11 (course/nerf/) or render a trained one.",
    )
    nerf_commands = nerf.add_subparsers(dest="nerf_command", required=True, metavar="COMMAND")
    train = nerf_commands.add_parser(
        "train",
        help="train on a Blender-format dataset: checkpoint, test renders, orbit, metrics.json",
        description=(
            "Train a NeRF (course/nerf/model.py and the functions it calls"
            + (", or with --solutions the reference" if REFERENCE else "")
            + ") on the Blender-format dataset DIR (transforms_{train,test}.json and its "
            "images, e.g. data_synthetic/nerf_scene or an original nerf_synthetic scene), "
            "and write OUT/checkpoint.pt, OUT/test/ (each test view beside the truth, with "
            "depth), OUT/orbit.gif and OUT/metrics.json (test_psnr, test_ssim, iterations, "
            "seconds, the PSNR-against-time curve). With --max-minutes the budget is the "
            "training time (the learning rate decays over it); else the preset's steps."
        ),
    )
    train.add_argument("--data", type=Path, required=True, metavar="DIR", help="the dataset")
    train.add_argument("--out", type=Path, required=True, help="output folder (created)")
    train.add_argument(
        "--preset",
        choices=("tiny", "cpu", "paper"),
        default="cpu",
        help="network and sampling size: tiny (tests), cpu (a laptop, the default), paper "
        "(the original configuration, for a GPU)",
    )
    train.add_argument(
        "--max-minutes", type=float, default=None, help="training time budget in minutes"
    )
    train.add_argument(
        "--iterations", type=int, default=None, help="steps, instead of the preset's"
    )
    train.add_argument(
        "--resume", action="store_true", help="continue from OUT/checkpoint.pt if it exists"
    )
    train.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    train.add_argument(
        "--downscale", type=int, default=1, help="shrink the images by this factor first"
    )
    _common(train)
    render = nerf_commands.add_parser(
        "render",
        help="render the test views (and an orbit GIF) of a trained NeRF",
        description=(
            "Render the test views of the dataset a checkpoint was trained on (or --data) "
            "into OUT: OUT/test/ (prediction beside the truth, with depth) and "
            "OUT/metrics.json (test PSNR and SSIM); with --orbit also OUT/orbit.gif."
        ),
    )
    render.add_argument("--checkpoint", type=Path, required=True, help="OUT/checkpoint.pt")
    render.add_argument("--out", type=Path, required=True, help="output folder (created)")
    render.add_argument("--orbit", action="store_true", help="also write an orbit GIF")
    render.add_argument(
        "--data", type=Path, default=None, help="the dataset (default: the one trained on)"
    )
    _common(render)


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


# The commands' jobs, each in a module of its own, imported only when its command runs
# (release, gradescope and grade-batch are not in a student release). What stays here is
# the glue of the command line: checking its arguments and printing what was written.


def _figures(args: argparse.Namespace) -> int:
    from .figures import render_all

    rendering = render_all(args.out)
    count = len(rendering.figures)
    print(f"wrote {rendering.report} and {count} figure{'' if count == 1 else 's'} in {args.out}/")
    note = rendering.note()
    if note:
        print(f"{note}: see {rendering.report}")
    return 0


def _grade(args: argparse.Namespace) -> int:
    """pytest on course/, with the grader's options and what ``course grade`` passes on."""
    command = [sys.executable, "-m", "pytest", str(impl.ROOT / "course")]
    if args.solutions:
        command.append("--solutions")
    if args.gradescope:
        command += ["--gradescope", str(Path(args.gradescope).resolve())]
    return subprocess.call(command + args.pytest_options, cwd=impl.ROOT)


def _data(args: argparse.Namespace) -> int:
    from data_synthetic import write_bundled

    for folder in write_bundled(args.out):
        print(f"wrote {folder}/")
    return 0


def _sfm(args: argparse.Namespace) -> int:
    from .engine.sfm_command import run

    return run(args)


def _nerf(args: argparse.Namespace) -> int:
    from .engine.nerf_train import run

    return run(args)


def _scnerf(args: argparse.Namespace) -> int:
    from .engine.scnerf_train import run

    return run(args)


def _release(args: argparse.Namespace) -> int:
    from .instructor.release import ReleaseError, write_release

    try:
        out = write_release(args.out, force=args.force)
    except ReleaseError as error:
        raise ValueError(str(error)) from None
    print(f"wrote the student release to {out}/")
    return 0


def _gradescope(args: argparse.Namespace) -> int:
    from .instructor.gradescope import GradescopeError, build_autograder

    _output_file(args.out, args.force)
    try:
        seed = build_autograder(args.out, case_seed=args.case_seed)
    except GradescopeError as error:
        raise ValueError(str(error)) from None
    print(f"wrote {args.out} (hidden cases: COURSE_CASE_SEED={seed}, in its run_autograder)")
    return 0


def _grade_batch(args: argparse.Namespace) -> int:
    from .instructor.grade_batch import BatchError, grade_batch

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


def _output_file(path: Path, force: bool) -> None:
    """Refuse an output file that exists (unless ``force``) or whose folder does not."""
    if path.is_dir():
        raise ValueError(f"{path} is a folder")
    if path.exists() and not force:
        raise ValueError(f"{path} exists (--force overwrites it)")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent}/ does not exist")


# A command's name -> its handler, which takes the parsed arguments and returns the exit
# status. A command with subcommands (nerf train, nerf render) has one handler, which
# dispatches on them in its module.
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "figures": _figures,
    "grade": _grade,
    "data": _data,
    "sfm": _sfm,
    "nerf": _nerf,
    "scnerf": _scnerf,
    "release": _release,
    "gradescope": _gradescope,
    "grade-batch": _grade_batch,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "grade":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.pytest_options = extra  # course grade passes the options it does not know to pytest
    if args.solutions:
        impl.use_solutions()
    try:
        if impl.implementation() == "solutions" and not REFERENCE:
            raise ValueError(
                f"{impl.ENV_VAR}=solutions: there is no reference here; unset it to run "
                "your code in course/"
            )
        return COMMANDS[args.command](args)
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
