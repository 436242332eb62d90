"""What the commands check about the files they read and write before any work.

Each raises ``ValueError`` with one line that names the option and the path:

- :func:`writable_folder`: an output folder that exists as a folder, or can be made (the
  nearest folder above it that exists is a folder), and where a file can be created:
  a read-only or foreign folder is refused before hours of training, not after;
- :func:`outside_data`: the rule of ``course sfm`` for the trainers: a dataset folder is
  never written, so an output folder that is the dataset's folder, lies inside it or
  holds it is refused;
- :func:`output_file`: an output file that does not exist yet (unless ``force``) in a
  folder that does;
- :func:`image_size_for_ssim`: images large enough for the SSIM of the evaluation.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

# The smallest side SSIM accepts, as course.provided.metrics.ssim computes it:
# scikit-image's Gaussian window of sigma 1.5 is 2 * int(3.5 * 1.5 + 0.5) + 1 = 11 pixels
# wide (its own error message says 7, the width of its uniform window).
SSIM_MIN_SIDE = 11


def writable_folder(out: Path, flag: str = "--out") -> None:
    """Refuse an output folder that cannot be made or written into (nothing is created)."""
    existing = out
    while not (existing.exists() or existing.is_symlink()) and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        if existing == out:
            raise ValueError(f"{flag} {out} is a file, not a folder")
        raise ValueError(f"{flag} {out} cannot be made: {existing} is not a folder")
    try:  # an unnamed file (O_TMPFILE where there is one): the test leaves nothing behind
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        reason = error.strerror or type(error).__name__
        raise ValueError(f"{flag} {out}: cannot write into {existing}/ ({reason})") from None


def outside_data(data: Path, out: Path, flag: str = "--out") -> None:
    """Refuse an ``out`` that is the dataset folder ``data``, lies inside it or holds it
    (through links too): the dataset's files are never changed."""
    data_real, out_real = data.resolve(), out.resolve()
    if out_real == data_real:
        where = "is"
    elif data_real in out_real.parents:
        where = "lies inside"
    elif out_real in data_real.parents:
        where = "holds"
    else:
        return
    raise ValueError(
        f"{flag} {out} {where} the dataset folder {data}, which is never written: give an "
        "output folder beside it"
    )


def output_file(path: Path, force: bool, flag: str = "--out") -> None:
    """Refuse an output file that exists (unless ``force``) or whose folder does not."""
    if path.is_dir():
        raise ValueError(f"{path} is a folder")
    if path.exists() and not force:
        raise ValueError(f"{path} exists (--force overwrites it)")
    if not path.parent.is_dir():
        raise ValueError(f"{path.parent}/ does not exist")
    writable_folder(path.parent, flag)


def image_size_for_ssim(size: tuple[int, int], what: str, downscale: int = 1) -> None:
    """Refuse images of ``size`` (width, height, after ``downscale``) too small for SSIM."""
    width, height = size
    if min(width, height) >= SSIM_MIN_SIDE:
        return
    if downscale > 1:
        raise ValueError(
            f"--downscale {downscale} leaves {what} {width}x{height} px, smaller than the "
            f"{SSIM_MIN_SIDE} x {SSIM_MIN_SIDE} window of the SSIM they are scored with: "
            "give a smaller --downscale"
        )
    raise ValueError(
        f"{what} are {width}x{height} px, smaller than the {SSIM_MIN_SIDE} x "
        f"{SSIM_MIN_SIDE} window of the SSIM they are scored with"
    )
