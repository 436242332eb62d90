"""A command's options, written once: one dataclass whose fields carry default, help and check.

Every field of a command's options dataclass that is on the command line is made by
:func:`option`: its default, its help, its check, its choices, its flag. From that
dataclass :func:`add_command` builds the command's argparse subparser, and
:func:`from_namespace` builds the dataclass back from what argparse parsed, running every
field's check, so that an option's name, default, help and rule are each written in one
place. Fields made with ``dataclasses.field`` (or a bare default) are not on the command
line: they belong to the library (a device, a progress bar, a benchmark's overrides).

The command line is argparse's, generated here: argparse is in the standard library (no
new dependency for students to install) and the course already uses it; this module is
the only one that knows about it.

- **Types** come from the annotations: ``Path`` (an empty string is refused, as it would
  mean the current folder), ``int``, ``float``, ``str``, each possibly ``| None``, and
  ``bool`` (a flag: ``--x`` sets True). Other types (a tuple given as ``a,b,c``) need
  ``parse``, a function from the text to the value that raises ``ValueError`` with what
  is wrong. A field whose type is a dataclass is a group of options: that dataclass's
  own fields, flattened under the heading ``group``.
- **Checks**: ``check`` is a function of the value that returns None when it is good,
  else what is wrong, e.g. ``"must be at least 1, got 0"``; ``choices`` restricts the
  value to a few. A value left at None (an optional option not given) is not checked.
  :func:`from_namespace` raises ``ValueError("--iterations must be at least 1, got 0")``
  (the option's flag, or a positional argument's metavar, first); :func:`check_options`,
  which a dataclass calls from ``__post_init__``, raises the same with the field's name,
  so that the library refuses what the command line refuses.
- **Commands**: a :class:`Command` holds a command's name, help, description, options
  dataclass and ``run(options) -> int``, or its subcommands (``course nerf train``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import Any

SOLUTIONS_HELP = "use the reference solutions/ instead of course/ (same as COURSE_IMPL=solutions)"


def option(
    default: Any = MISSING,
    help: str = "",
    *,
    check: Callable[[Any], str | None] | None = None,
    choices: tuple | None = None,
    parse: Callable[[str], Any] | None = None,
    flag: str | None = None,
    metavar: str | None = None,
    positional: bool = False,
    group: str | None = None,
    default_factory: Callable[[], Any] | Any = MISSING,
) -> Any:
    """A dataclass field that is on the command line (see the module's docstring).

    ``default`` MISSING: a required option (or a positional argument, ``positional``).
    ``flag``: the option's name, by default ``--`` and the field's name with dashes.
    ``group``: the heading of a field whose type is a dataclass of more options.
    """
    metadata = {
        "cli": True,
        "help": help,
        "check": check,
        "choices": choices,
        "parse": parse,
        "flag": flag,
        "metavar": metavar,
        "positional": positional,
        "group": group,
    }
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata)


# --- checks: None when the value is good, else what is wrong -----------------------------


def at_least(low: int) -> Callable[[Any], str | None]:
    def check(value) -> str | None:
        return None if value >= low else f"must be at least {low}, got {value}"

    return check


def positive(value) -> str | None:
    """A finite number > 0."""
    return None if math.isfinite(value) and value > 0 else f"must be finite and > 0, got {value:g}"


# --- dataclass <-> argparse -----------------------------------------------------------------


def _on_cli(field: dataclasses.Field) -> bool:
    return bool(field.metadata.get("cli"))


def _kind(hint) -> type:
    """The type of an annotation without its ``| None``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        kinds = [k for k in typing.get_args(hint) if k is not type(None)]
        if len(kinds) == 1:
            return _kind(kinds[0])
    return typing.get_origin(hint) or hint


def _fields(cls) -> list[tuple[dataclasses.Field, type]]:
    """The command-line fields of ``cls`` with their types."""
    hints = typing.get_type_hints(cls)
    return [(f, _kind(hints[f.name])) for f in dataclasses.fields(cls) if _on_cli(f)]


def cli_name(field: dataclasses.Field) -> str:
    """How the command line names ``field``: its flag, or a positional argument's metavar."""
    if field.metadata["positional"]:
        return field.metadata["metavar"] or field.name.upper()
    return field.metadata["flag"] or "--" + field.name.replace("_", "-")


def _default(field: dataclasses.Field):
    if field.default is not MISSING:
        return field.default
    if field.default_factory is not MISSING:
        return field.default_factory()
    return MISSING


def add_arguments(parser, cls) -> None:
    """The command-line options of the dataclass ``cls``, added to ``parser``."""
    for field, kind in _fields(cls):
        meta = field.metadata
        if dataclasses.is_dataclass(kind):
            add_arguments(parser.add_argument_group(meta["group"]), kind)
            continue
        default = _default(field)
        arguments: dict[str, Any] = {"help": meta["help"]}
        if kind is bool:
            if default is not False:
                raise TypeError(f"{cls.__name__}.{field.name}: a flag's default must be False")
            arguments["action"] = "store_true"
        else:
            # Paths and parsed values stay text here: from_namespace converts and checks them.
            if kind in (int, float):
                arguments["type"] = kind
            elif kind not in (str, Path) and meta["parse"] is None:
                raise TypeError(f"{cls.__name__}.{field.name}: {kind} needs parse=")
            if meta["choices"] is not None:
                arguments["choices"] = meta["choices"]
            if meta["metavar"] is not None:
                arguments["metavar"] = meta["metavar"]
        if meta["positional"]:
            parser.add_argument(field.name, **arguments)
            continue
        if default is MISSING:
            arguments["required"] = True
        else:
            arguments["default"] = default
        parser.add_argument(cli_name(field), dest=field.name, **arguments)


def _problem(field: dataclasses.Field, value) -> str | None:
    """What is wrong with ``value`` for ``field`` (its choices, its check), or None."""
    if value is None:
        return None
    choices = field.metadata["choices"]
    if choices is not None and value not in choices:
        return f"must be one of {', '.join(map(str, choices))}, got {value!r}"
    check = field.metadata["check"]
    return check(value) if check is not None else None


def check_options(options) -> None:
    """Raise ``ValueError`` naming the field when a field of ``options`` fails its check
    (for a dataclass's ``__post_init__``: the library refuses what the command line does)."""
    for field, kind in _fields(type(options)):
        if dataclasses.is_dataclass(kind):
            continue  # a group checks itself
        problem = _problem(field, getattr(options, field.name))
        if problem:
            raise ValueError(f"{field.name} {problem}")


def from_namespace(cls, namespace: argparse.Namespace, **given):
    """The dataclass ``cls`` from parsed arguments, every value converted and checked.

    Raises ``ValueError`` with a one-line message that starts with the option's name.
    ``given`` sets fields that are not on the command line.
    """
    values = dict(given)
    for field, kind in _fields(cls):
        if field.name in values:
            continue
        if dataclasses.is_dataclass(kind):
            values[field.name] = from_namespace(kind, namespace)
            continue
        value = getattr(namespace, field.name)
        name = cli_name(field)
        if isinstance(value, str) and kind is Path:
            if not value:
                raise ValueError(
                    f"{name} is empty: give a path (an empty one would mean the current folder)"
                )
            value = Path(value)
        elif isinstance(value, str) and field.metadata["parse"] is not None:
            try:
                value = field.metadata["parse"](value)
            except ValueError as error:
                raise ValueError(f"{name} {error}") from None
        problem = _problem(field, value)
        if problem:
            raise ValueError(f"{name} {problem}")
        values[field.name] = value
    return cls(**values)


# --- commands -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Command:
    """A ``course`` command: its options (a dataclass) and ``run(options) -> int``, or its
    subcommands.

    ``solutions``: whether it offers ``--solutions`` (where the reference is present; no
    exercise code runs in ``course data`` or the instructor's commands). ``unknown``: the
    options field that receives the arguments the command line does not know (``course
    grade`` passes them on to pytest); elsewhere they are an error.
    """

    name: str
    help: str
    description: str
    options: type | None = None
    run: Callable[[Any], int] | None = None
    subcommands: tuple[Command, ...] = ()
    solutions: bool = True
    unknown: str | None = None


def add_command(subparsers, command: Command, reference: bool) -> None:
    """``command``'s subparser (and its subcommands'), made from its options dataclass.

    The parsed namespace of a command that runs holds it as ``spec``."""
    parser = subparsers.add_parser(command.name, help=command.help, description=command.description)
    if command.subcommands:
        inner = parser.add_subparsers(
            dest=f"{command.name}_command", required=True, metavar="COMMAND"
        )
        for subcommand in command.subcommands:
            add_command(inner, subcommand, reference)
        return
    add_arguments(parser, command.options)
    if command.solutions and reference:
        parser.add_argument("--solutions", action="store_true", help=SOLUTIONS_HELP)
    else:  # a release has nothing to switch to; some commands run no exercise code
        parser.set_defaults(solutions=False)
    parser.set_defaults(spec=command)
