"""The ``course`` command (also ``python -m course``).

Every subcommand runs the student's code in ``course/`` unless ``--solutions`` is given
or ``COURSE_IMPL=solutions`` is set, and exits non-zero with a one-line reason on bad
input.

Where the reference is absent (a student release), ``--solutions`` and the instructor's
commands (release, gradescope, grade-batch) are not offered.

This module only dispatches: :data:`COMMANDS` lists the commands, each a module of
``course/commands/`` that holds its options (one dataclass, from which
``course.options`` makes the command line), its checks and its
``run(options)``; :func:`main` parses, builds the options (their checks run), runs the
command, and turns a bad input into one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import impl
from .options import Command, add_command, from_namespace

# The reference is here: the instructor's tree, not a student release.
REFERENCE = impl.has_reference()

# The modules of course/commands/, in the order ``course --help`` lists their commands.
# The instructor's commands (release, gradescope, grade-batch) are in course.instructor,
# which a student release lacks: they are offered only where the reference is.
COMMANDS = ("figures", "grade", "data", "sfm", "nerf", "scnerf")


def commands() -> list[Command]:
    found = [importlib.import_module(f"course.commands.{name}").COMMAND for name in COMMANDS]
    if REFERENCE:
        from .instructor.commands import COMMANDS as INSTRUCTOR_COMMANDS

        found += INSTRUCTOR_COMMANDS
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="course", description="Structure from Motion and NeRF, by hand: course tools."
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in commands():
        add_command(subparsers, command, REFERENCE)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    command: Command = args.spec
    if extra and command.unknown is None:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if args.solutions:
        impl.use_solutions()
    try:
        if impl.implementation() == "solutions" and not REFERENCE:
            raise ValueError(
                f"{impl.ENV_VAR}=solutions: there is no reference here; unset it to run "
                "your code in course/"
            )
        given = {command.unknown: tuple(extra)} if command.unknown else {}
        return command.run(from_namespace(command.options, args, **given))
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
