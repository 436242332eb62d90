"""``course figures``: every solution figure and the results report, on the bundled data.

Each module of the syllabus that has figures has a file here with a ``render(context)``
function that draws its figures into the output folder and returns a :class:`Section`
of the report. :func:`render_all` runs them in syllabus order and writes
``REPORT.md`` (the tables, with links to the figures) and ``index.html`` (the same with
the figures shown). The exercise code comes from :func:`course.impl.load`, so the
figures show the student's implementation unless ``--solutions`` is given.

With the student's code, a module that is not implemented yet (or that fails) does not
stop the others: its section in the report says why, in one line. Each module's file
names its report section (``TITLE``) and the ``context.results`` entries it makes for
later modules (``PROVIDES``).
"""

from __future__ import annotations

import copy
import html
import importlib
import re
import time
import traceback
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import matplotlib
from tqdm.auto import tqdm

from data_synthetic import BUNDLED_DIR

from .. import impl

# Every module with figures has a file mNN_<name>.py here; they run in syllabus order.
MODULES = tuple(sorted(path.stem for path in Path(__file__).parent.glob("m[0-9][0-9]_*.py")))


# What a module that is not rendered is marked with, in REPORT.md and index.html.
RENDERED = "rendered"
NOT_IMPLEMENTED = "not implemented yet"
SKIPPED = "skipped"
FAILED = "failed"


class MissingResultError(KeyError):
    """A module needs ``context.results[key]``, which an earlier module did not make."""

    def __init__(self, key):
        super().__init__(key)
        self.key = key

    def __str__(self) -> str:
        return f"context.results[{self.key!r}] is missing"


class Results(dict):
    """``context.results``: a missing entry raises :class:`MissingResultError`."""

    def __missing__(self, key):
        raise MissingResultError(key)


@dataclass
class Table:
    header: list[str]
    rows: list[list]
    caption: str = ""


@dataclass
class Section:
    title: str
    paragraphs: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[tuple[str, str]] = field(default_factory=list)  # (file name, caption)


@dataclass
class ModuleResult:
    """How one module's figures went: ``status`` is one of RENDERED, NOT_IMPLEMENTED,
    SKIPPED (it needs an earlier module that did not render) or FAILED."""

    name: str  # e.g. "m02_ransac"
    title: str  # e.g. "Module 2: RANSAC"
    status: str
    reason: str = ""  # one line, for every status but RENDERED
    figures: list[str] = field(default_factory=list)


@dataclass
class Rendering:
    """What :func:`render_all` did: the report's path and every module's result."""

    report: Path
    modules: list[ModuleResult]

    @property
    def figures(self) -> list[str]:
        return [name for module in self.modules for name in module.figures]

    def count(self, status: str) -> int:
        return sum(module.status == status for module in self.modules)

    def note(self) -> str | None:
        """'3 of 8 modules not implemented yet, 1 failed', or None when all rendered."""
        counts = [
            (self.count(status), status)
            for status in (NOT_IMPLEMENTED, SKIPPED, FAILED)
            if self.count(status)
        ]
        if not counts:
            return None
        (first, status), *others = counts
        n = len(self.modules)
        note = f"{first} of {n} {'module' if n == 1 else 'modules'} {status}"
        return note + "".join(f", {count} {status}" for count, status in others)


class Context:
    """What every module's ``render`` gets: where to write, the data, shared results."""

    def __init__(self, out: Path, data_dir: Path = BUNDLED_DIR):
        self.out = Path(out)
        self.data_dir = Path(data_dir)
        self.results = Results()  # results later modules reuse, e.g. RANSAC per image pair
        self.saved: list[str] = []  # the files written by the module being rendered

    @cached_property
    def dataset(self):
        from course.data.sfm_dataset import load_sfm_dataset

        return load_sfm_dataset(self.data_dir)

    @cached_property
    def truth(self) -> dict:
        from course.data.sfm_truth import load_sfm_ground_truth

        return load_sfm_ground_truth(self.data_dir)

    def save(self, figure, name: str) -> str:
        self.saved.append(name)
        figure.savefig(self.out / name, dpi=110, bbox_inches="tight")
        matplotlib.pyplot.close(figure)
        return name


# ----------------------------------------------------------------------------- report text


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


_CODE_SPAN = re.compile(r"(`[^`]*`)")


def _escape_pipes(text: str, *, in_table: bool) -> str:
    """``text`` with ``|`` as ``\\|`` (and on one line), so it cannot break a table.

    In a table cell every ``|`` is escaped, code spans included (GitHub's rule); elsewhere
    code spans are left alone, where a backslash would show.
    """
    text = " ".join(str(text).splitlines())
    if in_table:
        return text.replace("|", "\\|")
    parts = _CODE_SPAN.split(text)
    return "".join(p if p.startswith("`") else p.replace("|", "\\|") for p in parts)


def _inline_html(text: str) -> str:
    """Markdown's inline ``code``, **bold** and *italic* as HTML, the rest escaped."""
    out = []
    for part in _CODE_SPAN.split(str(text)):
        if len(part) >= 2 and part.startswith("`") and part.endswith("`"):
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
            continue
        part = html.escape(part)
        part = re.sub(r"\*\*(?=\S)(.+?)(?<=\S)\*\*", r"<strong>\1</strong>", part)
        part = re.sub(r"(?<![\w*])\*(?=[^\s*])([^*]+?)(?<=[^\s*])\*(?![\w*])", r"<em>\1</em>", part)
        out.append(part)
    return "".join(out)


def _plain(text: str) -> str:
    """``text`` without markdown's inline marks, e.g. for an image's alt text."""
    return re.sub(r"`|\*\*", "", str(text))


def to_markdown(sections: list[Section], header: str) -> str:
    lines = [header, ""]
    for section in sections:
        lines += [f"## {section.title}", ""]
        for paragraph in section.paragraphs:
            lines += [paragraph, ""]
        for table in section.tables:
            if table.caption:
                lines += [f"*{_escape_pipes(table.caption, in_table=False)}*", ""]

            def row(cells) -> str:
                return "| " + " | ".join(_escape_pipes(c, in_table=True) for c in cells) + " |"

            lines.append(row(table.header))
            lines.append("|" + "---|" * len(table.header))
            lines += [row(_cell(v) for v in values) for values in table.rows]
            lines.append("")
        for name, caption in section.figures:
            alt = _plain(caption).replace("[", "(").replace("]", ")")
            lines += [f"![{alt}]({name})", "", f"*{_escape_pipes(caption, in_table=False)}*", ""]
    return "\n".join(lines)


def to_html(sections: list[Section], header: str) -> str:
    e, inline = html.escape, _inline_html
    body = [f"<h1>{inline(header.lstrip('# '))}</h1>"]
    for section in sections:
        body.append(f"<h2>{inline(section.title)}</h2>")
        body += [f"<p>{inline(p)}</p>" for p in section.paragraphs]
        for table in section.tables:
            rows = "".join(
                "<tr>" + "".join(f"<td>{inline(_cell(v))}</td>" for v in row) + "</tr>"
                for row in table.rows
            )
            head = "".join(f"<th>{inline(h)}</th>" for h in table.header)
            caption = f"<caption>{inline(table.caption)}</caption>" if table.caption else ""
            body.append(f"<table>{caption}<tr>{head}</tr>{rows}</table>")
        for name, caption in section.figures:
            body.append(
                f'<figure><img src="{e(name)}" alt="{e(_plain(caption))}">'
                f"<figcaption>{inline(caption)}</figcaption></figure>"
            )
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "img{max-width:100%}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}"
        "caption{font-style:italic;text-align:left}figcaption{font-style:italic}"
        "code{background:#f3f3f3;padding:0 .2em}"
    )
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>"
        f"{e(_plain(header.lstrip('# ')))}</title><style>{style}</style></head><body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )


# ----------------------------------------------------------------------------- rendering


def _relative(filename: str) -> str:
    try:
        return Path(filename).resolve().relative_to(impl.ROOT).as_posix()
    except ValueError:
        return filename


def _student_frames(error: BaseException) -> list[traceback.FrameSummary]:
    """The frames of ``error``'s traceback in the student's exercise files, deepest last."""
    packages = [(impl.ROOT / "course" / p).resolve() for p in impl.EXERCISE_PACKAGES]
    frames = []
    for frame in traceback.extract_tb(error.__traceback__):
        path = Path(frame.filename).resolve()
        if any(package in path.parents for package in packages):
            frames.append(frame)
    return frames


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _module_of(exercise_file: str) -> str | None:
    """The figure module of an exercise file, e.g. ``m02_ransac`` for ``.../ransac.py``."""
    stem = Path(exercise_file).stem
    return next((name for name in MODULES if name[4:] == stem), None)


def _not_rendered(name: str, error: Exception, done: list[ModuleResult]) -> tuple[str, str]:
    """``(status, one-line reason)`` of module ``name`` that raised ``error``.

    Raises ``error`` again when it is not the student's: an ``OSError`` outside the
    student's code (e.g. an output folder that cannot be written).
    """
    frames = _student_frames(error)
    if isinstance(error, MissingResultError):
        producers = {key: m.name for m in done for key in _provides(m.name)}
        producer = next((m for m in done if m.name == producers.get(error.key)), None)
        if producer is None:
            return SKIPPED, f"needs context.results[{error.key!r}], which no module made"
        number = int(producer.name[1:3])
        status = NOT_IMPLEMENTED if producer.status == NOT_IMPLEMENTED else SKIPPED
        which = {
            NOT_IMPLEMENTED: f"is {NOT_IMPLEMENTED}",
            FAILED: "failed",
            SKIPPED: "was skipped",
        }.get(producer.status, "did not make them")
        return status, f"needs the results of module {number} ({producer.title}), which {which}"
    if isinstance(error, impl.ExerciseImportError):
        return NOT_IMPLEMENTED, _one_line(error)
    if isinstance(error, NotImplementedError) and frames:
        frame = frames[-1]
        path = _relative(frame.filename)
        standard = f"{frame.name} in {path} is not implemented yet"  # the stubs' message
        message = _one_line(error) or standard
        owner = _module_of(frame.filename)
        if owner is not None and owner != name:  # the code of an earlier module
            number = int(owner[1:3])
            if message == standard:
                message = (
                    f"needs {frame.name} in {path} (module {number}), which is {NOT_IMPLEMENTED}"
                )
            else:
                message = f"needs {path} (module {number}): {message}"
        return NOT_IMPLEMENTED, message
    if isinstance(error, OSError) and not frames:
        raise error
    where = ""
    if frames:
        frame = frames[-1]
        owner = _module_of(frame.filename)
        failed = {m.name for m in done if m.status == FAILED}
        if owner != name and owner in failed:  # the code of an earlier module that failed
            path = _relative(frame.filename)
            return SKIPPED, _one_line(
                f"needs {path} (module {int(owner[1:3])}), which failed: "
                f"{type(error).__name__}: {error}"
            )
    # Where it went wrong: the student's deepest frame, else the figure code's.
    inside = frames or [
        f for f in traceback.extract_tb(error.__traceback__) if _relative(f.filename) != f.filename
    ]
    if inside:
        frame = inside[-1]
        where = f" ({_relative(frame.filename)}, line {frame.lineno}, in {frame.name})"
    return FAILED, _one_line(f"{type(error).__name__}: {error}") + where


def _provides(name: str) -> tuple[str, ...]:
    return getattr(importlib.import_module(f"{__name__}.{name}"), "PROVIDES", ())


def _render_module(name: str, context: Context, done: list[ModuleResult], strict: bool):
    """Render module ``name``: ``(ModuleResult, Section)``.

    With ``strict`` (the reference) every error propagates. Otherwise an error of the
    student's code gives a section that says why the module is not rendered, and leaves
    nothing behind: no open figure, no partial ``context.results``, no partial file.
    """
    import matplotlib.pyplot as plt

    module = importlib.import_module(f"{__name__}.{name}")
    title = getattr(module, "TITLE", name)
    before = {key: copy.copy(value) for key, value in context.results.items()}
    context.saved = []
    try:
        with matplotlib.rc_context():
            section = module.render(context)
    except Exception as error:
        if strict:
            raise
        plt.close("all")
        status, reason = _not_rendered(name, error, done)
        context.results.clear()
        context.results.update(before)
        for saved in context.saved:
            (context.out / saved).unlink(missing_ok=True)
        section = Section(title, [f"**{status.capitalize()}**: {reason}"])
        return ModuleResult(name, title, status, reason), section
    plt.close("all")
    return ModuleResult(name, title, RENDERED, figures=list(context.saved)), section


def render_all(out: Path | str = "figures", data_dir: Path | str = BUNDLED_DIR) -> Rendering:
    """Render every module's figures into ``out`` and write REPORT.md and index.html.

    With the student's code (``course/``), a module whose code is not implemented yet
    (a ``NotImplementedError`` or an exercise file that does not import), that needs such
    a module, or whose code fails, gets a section that says so in one line, and the next
    module is rendered. With the reference (``solutions/``) any error propagates.
    """
    matplotlib.use("Agg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    context = Context(out, Path(data_dir))
    tree = impl.implementation()
    modules: list[ModuleResult] = []
    sections = []
    start = time.perf_counter()
    for name in tqdm(MODULES, desc="figures", unit="module"):
        result, section = _render_module(name, context, modules, strict=tree == "solutions")
        modules.append(result)
        sections.append(section)
    header = "# Results report"
    paragraphs = [
        f"Rendered by `course figures` from the implementation in `{tree}/` on the "
        f"dataset `{context.data_dir.name}` in {time.perf_counter() - start:.1f} s.",
    ]
    missing = [m for m in modules if m.status != RENDERED]
    if missing:
        paragraphs.append(
            f"{len(missing)} of {len(modules)} modules are not rendered: their sections say "
            "why. Implement the functions they name and run `course figures` again"
            + (
                ", or run `course figures --solutions` for the reference's figures."
                if impl.has_reference()
                else "."
            )
        )
    rows = [
        [m.title, m.status if m.status == RENDERED else f"{m.status}: {m.reason}",
         ", ".join(m.figures) or "-"]
        for m in modules
    ]  # fmt: skip
    intro = Section("About this report", paragraphs, [Table(["module", "status", "figures"], rows)])
    (out / "REPORT.md").write_text(to_markdown([intro, *sections], header))
    (out / "index.html").write_text(to_html([intro, *sections], header))
    return Rendering(out / "REPORT.md", modules)
