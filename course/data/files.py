"""Writing output files so that a failure names its file and a reader never sees half a file.

Every command writes through these (``course sfm``, the trainers, ``course nerf render``):

- :func:`write_file` writes text or bytes; a system error (a full disk, a read-only
  folder) is raised again as an ``OSError`` whose message names the file, so it never
  reads as a bare "No space left on device";
- :func:`write_atomically` writes a file through a temporary one beside it and renames it
  into place, so that a reader, a second run or a Ctrl-C sees the old file or the new one;
- :func:`temporary_path` names that temporary file after this process and a random token,
  so that two runs writing into one folder never write the same temporary file;
- :func:`replace_folder` puts a folder written elsewhere in place of another, whole;
- :func:`naming` names the file in the error of any other writer (an image library's).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path

__all__ = ["naming", "replace_folder", "temporary_path", "write_atomically", "write_file"]


def _reason(error: BaseException) -> str:
    return (
        getattr(error, "strerror", None)
        or (str(error).strip().splitlines() or [type(error).__name__])[0]
    )


@contextlib.contextmanager
def naming(path):
    """Raise an ``OSError`` of the block as ``OSError("cannot write PATH: reason")``."""
    try:
        yield Path(path)
    except OSError as error:
        raise OSError(f"cannot write {path}: {_reason(error)}") from error


def write_file(path, content: str | bytes) -> Path:
    """Write ``content`` into ``path``: text with ``\\n`` line ends, or bytes.

    Raises ``OSError("cannot write PATH: reason")`` when the system refuses the write.
    """
    path = Path(path)
    try:
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, newline="\n")
    except OSError as error:
        raise OSError(f"cannot write {path}: {_reason(error)}") from error
    return path


def temporary_path(path: Path) -> Path:
    """Where ``path`` is written before the rename: in its folder (a rename across file
    systems is not atomic), named by this process and a random token."""
    path = Path(path)
    return path.with_name(f"{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def write_atomically(path, write: str | bytes | Callable[[Path], object]) -> Path:
    """Write ``path`` through a temporary file and a rename.

    ``write`` is the content (text or bytes) or a function that writes the file it is
    given (e.g. ``lambda p: imageio.imwrite(p, image, extension=".png")``: the temporary
    name has no image extension). Raises ``OSError("cannot write PATH: reason")``; the
    temporary file is removed whatever happens.
    """
    path = Path(path)
    temporary = temporary_path(path)
    try:
        if callable(write):
            write(temporary)
        else:
            write_file(temporary, write)
        os.replace(temporary, path)
    except OSError as error:
        _remove(temporary)
        raise OSError(f"cannot write {path}: {_reason(error.__cause__ or error)}") from error
    except BaseException:
        _remove(temporary)
        raise
    return path


def replace_folder(staged: Path, folder: Path) -> Path:
    """Put the folder ``staged`` (written beside ``folder``) in place of ``folder``, whole:
    the old one is renamed away first and removed after, so a failure leaves one of them."""
    staged, folder = Path(staged), Path(folder)
    old = temporary_path(folder)
    try:
        if folder.exists():
            os.replace(folder, old)
        os.replace(staged, folder)
    except OSError as error:
        if old.exists() and not folder.exists():
            os.replace(old, folder)
        raise OSError(f"cannot write {folder}/: {_reason(error)}") from error
    shutil.rmtree(old, ignore_errors=True)
    return folder


def _remove(path: Path) -> None:
    """Remove a temporary file if there is one (where it could not be made, there is not)."""
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass
