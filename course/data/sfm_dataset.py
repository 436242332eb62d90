"""Reader and writer of the course SfM dataset (the "Buildings built in minutes" format).

A dataset is a folder holding

- ``calibration.txt``: the 3x3 intrinsic matrix ``K``, one row per line, values separated
  by spaces (commas are tolerated);
- ``matching1.txt ... matching{N-1}.txt``: the feature tracks, see below;
- optionally the images ``1.png ... N.png`` (``.jpg`` and ``.jpeg`` are accepted too).

``matchingI.txt`` starts with the header ``nFeatures: M`` and then has one row per
feature of image ``I``::

    n R G B u v j1 u_j1 v_j1 j2 u_j2 v_j2 ...

``n`` counts image ``I`` too, so a row has ``n - 1`` triples ``(j, u_j, v_j)``; ``R G B``
is the colour (0..255) and ``u v`` the feature's pixel in image ``I``. Image ids are
1-based and a file only lists matches to later images (``j > I``), so every track is
written once, in the file of the first image that sees it. Rows may end in spaces, blank
lines are ignored, CRLF line ends and a missing final newline are fine. Pixels are
``[u, v]`` = (column, row) with pixel centres at integer coordinates, as in OpenCV.

A malformed file raises :class:`DatasetFormatError` (a ``ValueError``) whose message names
the file and the 1-based line and says what is wrong. A header count that differs from
the number of rows only gives a warning (``warnings.warn``), because it does no harm.

What is checked beyond the syntax, so that a bad file fails at once, in one line, with
its name, rather than as a wrong result or an exhausted memory later:

- ``calibration.txt``: ``K`` must be a pinhole matrix, ``[[fx, 0, cx], [0, fy, cy],
  [0, 0, 1]]`` with ``fx > 0`` and ``fy > 0``: its last row exactly ``0 0 1``,
  ``K[1, 0] = 0`` and no skew (``K[0, 1] = 0``; the outputs' COLMAP ``PINHOLE`` camera
  has none). An all-zero or singular ``K`` fails here.
- Image ids. Without ``n_images``, an image id must be at most ``max(number of matching
  files + 1, highest image file number present)``: ``matching1.txt ...
  matching{N-1}.txt`` describe ``N`` images, and an image file names one more. With
  ``n_images``, an id must be at most ``n_images``. An image file's number must itself
  be at most ``number of matching files + 1 + number of image files`` (a stray
  ``1000000.png`` would otherwise make a million images); with ``n_images``, files
  beyond it are ignored. So the arrays, ``image_files`` included, grow with the files'
  contents, never with the size of a number in them.
- Pixels. A pixel coordinate more than ``10 * S`` from the principal point, in ``u`` or
  in ``v``, is an error: ``S = max(2 |cx|, 2 |cy|, fx, fy)`` estimates the image size
  from ``K`` (``2 cx`` and ``2 cy`` are about the width and height; the focal lengths
  stand in when the principal point sits near a corner). Such a pixel is no feature of
  this camera but a broken number (``1e300``).
- One file per image number: ``matching2.txt`` beside ``matching02.txt`` (or
  ``Matching2.txt``), or ``1.png`` beside ``01.png``, is an error naming both. (Of
  ``1.png``, ``1.jpg`` and ``1.jpeg``, the first present is used, as documented below.)
- Duplicate rows. A row that repeats an earlier row of its file exactly (the same
  colour and the same observations, compared as numbers) is the same track written
  twice: it is dropped, so that it becomes one point, not two, and a warning
  (``warnings.warn``) names the file and the lines dropped. ``row_line`` keeps the line
  of the row kept.

Public API
----------
``DatasetFormatError(ValueError)``
    raised for a malformed or missing dataset file.
``load_sfm_dataset(folder, *, n_images=None) -> SfMDataset``
    read a dataset folder. The number of images is the largest of (number of matching
    files + 1), the highest image id seen and the highest image file present (an image
    id beyond the first and the last is an error, see above); pass ``n_images`` to fix
    it, and an image id beyond it is then an error.
``read_image(path) -> (H, W, 3) uint8``, ``read_image_size(path) -> (W, H)``
    read an image file, or only its size from its header; an unreadable one raises
    :class:`DatasetFormatError` naming it.
``SfMDataset``
    the tracks as flat arrays, one entry per row and one per observation (a row with
    ``n = 3`` gives 3 observations: its own ``u v`` in image ``I`` and its two triples).
    Fields: ``folder, K (3, 3), n_images, image_files, row_image (R,), row_color (R, 3),
    row_line (R,), obs_row (O,), obs_image (O,), obs_uv (O, 2)``. Observations are stored
    row by row, the row's own observation first, then its triples in file order.
    Methods: ``pair(i, j) -> (x_i (M, 2), x_j (M, 2), rows (M,))`` the correspondences
    between two images; ``pairs() -> [(i, j), ...]`` the image pairs with at least one
    match (counted sparsely: memory grows with the observations, not with
    ``rows x n_images``); ``load_image(i) -> (H, W, 3) uint8``.
``write_sfm_dataset(folder, K, rows, *, n_images=None) -> None``
    write ``calibration.txt`` and ``matching1.txt ... matching{N-1}.txt`` (through
    ``course.data.files.write_file``, whose errors name the file).
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from course.data.files import write_file

__all__ = [
    "DatasetFormatError",
    "SfMDataset",
    "load_sfm_dataset",
    "read_image",
    "read_image_size",
    "write_sfm_dataset",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_HEADER = re.compile(r"^nFeatures\s*:\s*([+-]?\d+)$", re.IGNORECASE)
_MATCHING = re.compile(r"^matching(\d+)\.txt$", re.IGNORECASE)
_IMAGE = re.compile(r"^(\d+)\.(png|jpe?g)$", re.IGNORECASE)
# A pixel may lie at most this many image sizes from the principal point (module docstring).
PIXEL_BOUND_IMAGE_SIZES = 10


class DatasetFormatError(ValueError):
    """A dataset file is missing or malformed; the message names the file and line."""


@dataclass(frozen=True, eq=False, repr=False)
class SfMDataset:
    """The tracks of a course SfM dataset, as flat arrays (see the module docstring).

    Rows are the lines of the matching files, file 1 first, in file order; observations
    are stored row by row (the row's own ``u v`` in image ``row_image`` first, then its
    triples). Image ids are 1-based everywhere, row and observation indices 0-based.

    Attributes:
        folder: the dataset folder.
        K: (3, 3) float64 intrinsic matrix, shared by all images.
        n_images: number of images N.
        image_files: N entries, index ``i - 1`` -> ``Path`` of image ``i`` or ``None``.
        row_image: (R,) int, the image ``I`` of the file ``matchingI.txt`` of each row.
        row_color: (R, 3) uint8 RGB colour of each row.
        row_line: (R,) int, 1-based line number of each row in its file.
        obs_row: (O,) int, the row each observation belongs to (non-decreasing).
        obs_image: (O,) int, 1-based image id of each observation.
        obs_uv: (O, 2) float64 pixel ``[u, v]`` of each observation.
    """

    folder: Path
    K: np.ndarray
    n_images: int
    image_files: tuple
    row_image: np.ndarray
    row_color: np.ndarray
    row_line: np.ndarray
    obs_row: np.ndarray
    obs_image: np.ndarray
    obs_uv: np.ndarray

    def __post_init__(self) -> None:
        # Frozen all the way down: own read-only copies, so no caller corrupts them.
        dtypes = {
            "K": np.float64,
            "row_image": np.int64,
            "row_color": np.uint8,
            "row_line": np.int64,
            "obs_row": np.int64,
            "obs_image": np.int64,
            "obs_uv": np.float64,
        }
        for name, dtype in dtypes.items():
            array = np.array(getattr(self, name), dtype=dtype)
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        object.__setattr__(self, "folder", Path(self.folder))
        object.__setattr__(self, "image_files", tuple(self.image_files))

    def __repr__(self) -> str:
        n_present = sum(f is not None for f in self.image_files)
        return (
            f"SfMDataset(folder={str(self.folder)!r}, n_images={self.n_images}, "
            f"rows={len(self.row_image)}, observations={len(self.obs_row)}, "
            f"images_present={n_present})"
        )

    @property
    def n_rows(self) -> int:
        """Number of rows (tracks) R."""
        return len(self.row_image)

    def _check_image_id(self, i, name: str) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise ValueError(f"{name} must be an integer image id, got {i!r}")
        if not 1 <= i <= self.n_images:
            raise ValueError(f"{name} must be an image id in 1..{self.n_images}, got {i}")
        return int(i)

    def pair(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Correspondences between images ``i`` and ``j`` (1-based, ``i != j``, any order).

        Returns:
            x_i: (M, 2) pixels in image ``i``; x_j: (M, 2) pixels in image ``j``;
            rows: (M,) indices of the rows observed in both images, increasing.
        """
        i = self._check_image_id(i, "i")
        j = self._check_image_id(j, "j")
        if i == j:
            raise ValueError(f"i and j must be different images, got i = j = {i}")
        in_i = np.flatnonzero(self.obs_image == i)
        in_j = np.flatnonzero(self.obs_image == j)
        # A row has at most one observation per image and obs_row is sorted, so the
        # intersection of the two row lists is exactly the matches, in row order.
        rows, a, b = np.intersect1d(
            self.obs_row[in_i], self.obs_row[in_j], assume_unique=True, return_indices=True
        )
        return self.obs_uv[in_i[a]].copy(), self.obs_uv[in_j[b]].copy(), rows

    def pairs(self) -> list[tuple[int, int]]:
        """Every image pair ``(i, j)``, ``i < j``, with at least one match, sorted.

        The visibility matrix is sparse (one entry per observation), so memory grows with
        the observations and the pairs found, not with ``rows x n_images``.
        """
        from scipy import sparse

        if len(self.obs_row) == 0:
            return []
        visible = sparse.csr_matrix(
            (np.ones(len(self.obs_row), dtype=np.int64), (self.obs_row, self.obs_image - 1)),
            shape=(self.n_rows, self.n_images),
        )
        shared = sparse.triu(visible.T @ visible, k=1).tocoo()  # rows seen in both images
        keep = shared.data > 0
        order = np.lexsort((shared.col[keep], shared.row[keep]))
        i, j = shared.row[keep][order], shared.col[keep][order]
        return [(int(a) + 1, int(b) + 1) for a, b in zip(i, j, strict=True)]

    def load_image(self, i: int) -> np.ndarray:
        """Image ``i`` (1-based) as an (H, W, 3) uint8 RGB array (:func:`read_image`)."""
        i = self._check_image_id(i, "i")
        path = self.image_files[i - 1]
        if path is None:
            names = ", ".join(f"{i}{ext}" for ext in IMAGE_EXTENSIONS)
            raise FileNotFoundError(f"image {i} is not in {self.folder} (looked for {names})")
        return read_image(path)


def _first_line(error: BaseException) -> str:
    """The first line of an exception's message (or its type when it has none)."""
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def _unreadable(path: Path, error: BaseException) -> DatasetFormatError:
    return DatasetFormatError(f"{path}: cannot be read as an image: {_first_line(error)}")


# What image decoders raise on a truncated or corrupt file.
_DECODE_ERRORS = (OSError, ValueError, SyntaxError, EOFError)


def read_image_size(path) -> tuple[int, int]:
    """``(W, H)`` of an image file, from its header (imageio's ``improps``); raises
    :class:`DatasetFormatError` naming the file when it cannot be read."""
    import imageio.v3 as iio

    path = Path(path)
    try:
        shape = iio.improps(path).shape
    except FileNotFoundError:
        raise
    except _DECODE_ERRORS as error:
        raise _unreadable(path, error) from None
    if len(shape) < 2:
        raise DatasetFormatError(f"{path}: expected an image, got shape {shape}")
    return int(shape[1]), int(shape[0])


def read_image(path) -> np.ndarray:
    """An image file as an (H, W, 3) uint8 RGB array, read with imageio.

    Grey images are repeated into three channels, alpha is dropped and 16-bit pixels are
    scaled to 8 bits. Raises :class:`DatasetFormatError` naming the file when it cannot
    be read (a truncated or corrupt file, an unknown format) or is not an RGB image.
    """
    import imageio.v3 as iio

    path = Path(path)
    try:
        image = np.asarray(iio.imread(path))
    except FileNotFoundError:
        raise
    except _DECODE_ERRORS as error:
        raise _unreadable(path, error) from None
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise DatasetFormatError(f"{path}: expected an RGB image, got shape {image.shape}")
    image = image[:, :, :3]
    if image.dtype != np.uint8:
        if image.dtype == np.uint16:
            image = (image // 257).astype(np.uint8)
        else:
            raise DatasetFormatError(f"{path}: expected 8-bit pixels, got {image.dtype}")
    return np.ascontiguousarray(image)


# ----------------------------------------------------------------------------- reading


def _read_lines(path: Path) -> list[str]:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise DatasetFormatError(f"{path}: not a text file ({error})") from None
    return text.splitlines()  # handles \n, \r\n and a missing final newline


def load_calibration(path) -> np.ndarray:
    """Read a 3x3 ``K`` from ``calibration.txt`` (spaces or commas between values).

    ``K`` must be a pinhole matrix (see the module docstring): ``fx > 0``, ``fy > 0``,
    ``K[0, 1] = K[1, 0] = 0`` and the last row ``0 0 1``; else :class:`DatasetFormatError`
    naming the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetFormatError(f"{path}: calibration file is missing")
    rows, numbers = [], []
    for number, line in enumerate(_read_lines(path), start=1):
        tokens = line.replace(",", " ").replace(";", " ").replace("[", " ").replace("]", " ")
        tokens = tokens.split()
        if not tokens:
            continue
        if len(tokens) != 3:
            raise DatasetFormatError(
                f"{path}, line {number}: calibration must be 3x3, this row has {len(tokens)} values"
            )
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise DatasetFormatError(
                f"{path}, line {number}: non-numeric value in calibration row {line.strip()!r}"
            ) from None
        if not all(math.isfinite(v) for v in values):
            raise DatasetFormatError(f"{path}, line {number}: calibration value is not finite")
        rows.append(values)
        numbers.append(number)
    if len(rows) != 3:
        raise DatasetFormatError(f"{path}: calibration must be 3x3, found {len(rows)} rows")
    K = np.array(rows, dtype=np.float64)
    _check_pinhole(K, path, numbers)
    return K


def _check_pinhole(K: np.ndarray, path: Path, numbers: list[int]) -> None:
    """Raise :class:`DatasetFormatError` unless ``K`` is ``[[fx, 0, cx], [0, fy, cy],
    [0, 0, 1]]`` with positive focal lengths; ``numbers`` are the lines of its rows."""
    where = [f"{path}, line {n}" for n in numbers]
    if not K[0, 0] > 0:
        raise DatasetFormatError(
            f"{where[0]}: the focal length fx = K[0, 0] must be positive, got {K[0, 0]:g}"
        )
    if K[0, 1] != 0:
        raise DatasetFormatError(
            f"{where[0]}: the skew K[0, 1] must be 0 (the outputs' COLMAP PINHOLE camera has "
            f"none), got {K[0, 1]:g}"
        )
    if K[1, 0] != 0:
        raise DatasetFormatError(f"{where[1]}: K[1, 0] must be 0, got {K[1, 0]:g}")
    if not K[1, 1] > 0:
        raise DatasetFormatError(
            f"{where[1]}: the focal length fy = K[1, 1] must be positive, got {K[1, 1]:g}"
        )
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        shown = " ".join(f"{v:g}" for v in K[2])
        raise DatasetFormatError(f"{where[2]}: the last row of K must be 0 0 1, got {shown}")


def pixel_bound(K: np.ndarray) -> float:
    """How far (in ``u`` or in ``v``) a pixel may lie from the principal point of ``K``:
    ``10 * max(2 |cx|, 2 |cy|, fx, fy)``, ten times an estimate of the image size."""
    K = np.asarray(K, dtype=np.float64)
    size = max(2 * abs(K[0, 2]), 2 * abs(K[1, 2]), abs(K[0, 0]), abs(K[1, 1]))
    return PIXEL_BOUND_IMAGE_SIZES * float(size)


def _parse_int(token: str, path: Path, number: int, what: str) -> int:
    try:
        value = float(token)
    except ValueError:
        raise DatasetFormatError(
            f"{path}, line {number}: {what} {token!r} is not a number"
        ) from None
    if not math.isfinite(value) or value != int(value):
        raise DatasetFormatError(f"{path}, line {number}: {what} {token!r} is not an integer")
    return int(value)


def parse_matching_file(
    path,
    image_id: int,
    n_images: int | None = None,
    *,
    K: np.ndarray | None = None,
    bound_reason: str | None = None,
) -> dict:
    """Parse one ``matching{image_id}.txt``; see the module docstring for the format.

    Returns a dict of arrays: ``color`` (R, 3) uint8, ``line`` (R,) int, ``counts`` (R,)
    int (observations per row, ``n``), ``obs_image`` (O,) int and ``obs_uv`` (O, 2), with
    the observations row by row (the row's own first). ``n_images``, when given, bounds
    the image ids (``bound_reason``, when given, says where that bound comes from);
    ``K``, when given, bounds the pixels (:func:`pixel_bound`). A row that repeats an
    earlier row exactly is dropped with a warning. Raises :class:`DatasetFormatError`
    naming the file and line.
    """
    path = Path(path)
    if K is not None:
        limit = pixel_bound(K)
        centre = (float(K[0, 2]), float(K[1, 2]))
    lines = _read_lines(path)
    numbered = [(k, line.strip()) for k, line in enumerate(lines, start=1) if line.strip()]
    if not numbered:
        raise DatasetFormatError(f"{path}, line 1: empty file, expected the header 'nFeatures: M'")
    header_line, header = numbered[0]
    match = _HEADER.match(header)
    if match is None:
        raise DatasetFormatError(
            f"{path}, line {header_line}: expected the header 'nFeatures: M', got {header[:40]!r}"
        )
    try:
        declared = int(match.group(1))
    except ValueError:  # more digits than Python converts
        declared = -1 if match.group(1).startswith("-") else math.inf
    if declared < 0:
        raise DatasetFormatError(f"{path}, line {header_line}: negative feature count {declared}")

    colors, line_numbers, counts, obs_image, obs_uv = [], [], [], [], []
    seen: dict[tuple, int] = {}  # a row's values -> the line of its first occurrence
    duplicates: list[tuple[int, int]] = []  # (line dropped, line it repeats)
    for number, line in numbered[1:]:
        tokens = line.split()
        n = _parse_int(tokens[0], path, number, "the observation count n")
        if n < 2:
            raise DatasetFormatError(
                f"{path}, line {number}: n = {n}, but a row needs n >= 2 (image {image_id} "
                "and at least one later image)"
            )
        expected = 3 * n + 3  # n, R G B, u v, then n - 1 triples
        if len(tokens) != expected:
            raise DatasetFormatError(
                f"{path}, line {number}: n = {n} needs {expected} values "
                f"(n R G B u v and {n - 1} triples j u v), got {len(tokens)}"
            )
        color = [_parse_int(t, path, number, "colour value") for t in tokens[1:4]]
        if not all(0 <= c <= 255 for c in color):
            raise DatasetFormatError(
                f"{path}, line {number}: colour {tuple(color)} is outside 0..255"
            )
        ids = [image_id] + [_parse_int(t, path, number, "image id") for t in tokens[6::3]]
        for j in ids[1:]:
            if j <= image_id:
                raise DatasetFormatError(
                    f"{path}, line {number}: image id {j} is not a later image than "
                    f"{image_id} (matchingI.txt lists only images j > I)"
                )
            if n_images is not None and j > n_images:
                raise DatasetFormatError(
                    f"{path}, line {number}: image id {j} is beyond the {n_images} images"
                    + (f" ({bound_reason})" if bound_reason else "")
                )
        if len(set(ids)) != len(ids):
            repeated = sorted({j for j in ids if ids.count(j) > 1})
            raise DatasetFormatError(
                f"{path}, line {number}: image id {repeated[0]} appears twice in one row"
            )
        uv_tokens = [tokens[4], tokens[5]] + [
            t for k in range(7, len(tokens), 3) for t in tokens[k : k + 2]
        ]
        try:
            uv = [float(t) for t in uv_tokens]
        except ValueError:
            bad = next(t for t in uv_tokens if not _is_float(t))
            raise DatasetFormatError(
                f"{path}, line {number}: pixel coordinate {bad!r} is not a number"
            ) from None
        if not all(math.isfinite(v) for v in uv):
            raise DatasetFormatError(f"{path}, line {number}: pixel coordinate is not finite")
        if K is not None:
            for k, j in enumerate(ids):
                u, v = uv[2 * k], uv[2 * k + 1]
                if abs(u - centre[0]) > limit or abs(v - centre[1]) > limit:
                    raise DatasetFormatError(
                        f"{path}, line {number}: pixel ({u:g}, {v:g}) of image {j} is more "
                        f"than {limit:g} px from the principal point ({centre[0]:g}, "
                        f"{centre[1]:g}), {PIXEL_BOUND_IMAGE_SIZES} image sizes: not a pixel "
                        "of this camera"
                    )
        key = (tuple(color), tuple(ids), tuple(uv))
        if key in seen:
            duplicates.append((number, seen[key]))
            continue
        seen[key] = number
        colors.append(color)
        line_numbers.append(number)
        counts.append(n)
        obs_image.extend(ids)
        obs_uv.extend(uv)

    n_rows = len(counts) + len(duplicates)
    if declared != n_rows:
        warnings.warn(
            f"{path}: header says nFeatures: {declared} but the file has {n_rows} rows",
            stacklevel=3,
        )
    if duplicates:
        shown = ", ".join(f"line {a} repeats line {b}" for a, b in duplicates[:5])
        more = f" and {len(duplicates) - 5} more" if len(duplicates) > 5 else ""
        warnings.warn(
            f"{path}: dropped {len(duplicates)} duplicate row"
            f"{'s' if len(duplicates) > 1 else ''} (the same track written twice; kept "
            f"once): {shown}{more}",
            stacklevel=3,
        )
    return {
        "color": np.array(colors, dtype=np.uint8).reshape(-1, 3),
        "line": np.array(line_numbers, dtype=np.int64),
        "counts": np.array(counts, dtype=np.int64),
        "obs_image": np.array(obs_image, dtype=np.int64),
        "obs_uv": np.array(obs_uv, dtype=np.float64).reshape(-1, 2),
    }


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _find_images(folder: Path) -> dict[int, Path]:
    """The image files ``{number: path}`` of ``folder``: .png before .jpg before .jpeg
    for one number; two files of one number and one extension (``1.png`` and ``01.png``)
    raise :class:`DatasetFormatError` naming both."""
    found: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        match = _IMAGE.match(path.name)
        if match and path.is_file():
            # Prefer .png over .jpg over .jpeg when several exist for one id.
            i = int(match.group(1))
            rank = IMAGE_EXTENSIONS.index(_extension(match.group(2)))
            if i in found:
                other = IMAGE_EXTENSIONS.index(_extension(found[i].suffix[1:]))
                if rank == other:
                    raise DatasetFormatError(
                        f"{folder}: two files for image {i}, {found[i].name} and {path.name}: "
                        "keep one"
                    )
                if rank > other:
                    continue
            found[i] = path
    return found


def _extension(text: str) -> str:
    return "." + text.lower()


def _find_matching_files(folder: Path) -> dict[int, Path]:
    """``{I: path}`` of the files ``matchingI.txt`` of ``folder``; two files for one ``I``
    (``matching2.txt`` and ``matching02.txt``) raise :class:`DatasetFormatError`."""
    matching: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        match = _MATCHING.match(path.name)
        if match and path.is_file():
            i = int(match.group(1))
            if i in matching:
                raise DatasetFormatError(
                    f"{folder}: two matching files for image {i}, {matching[i].name} and "
                    f"{path.name}: keep one"
                )
            matching[i] = path
    return matching


def load_sfm_dataset(folder, *, n_images: int | None = None) -> SfMDataset:
    """Read a course SfM dataset folder (see the module docstring).

    Args:
        folder: the folder holding ``calibration.txt`` and ``matching*.txt``.
        n_images: the number of images, when known; by default it is the larger of
            (number of matching files + 1) and the highest image file present, and an
            image id beyond it is an error.

    Raises:
        DatasetFormatError: a missing folder, calibration or matching file, a gap in the
            numbering of the matching files, two files for one image number, a
            calibration that is no pinhole ``K``, or a malformed line (file and line
            named); see the module docstring for the bounds on image ids and pixels.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetFormatError(f"{folder}: dataset folder does not exist")
    if n_images is not None and (
        isinstance(n_images, bool) or not isinstance(n_images, (int, np.integer))
    ):
        raise ValueError(f"n_images must be an integer, got {n_images!r}")
    K = load_calibration(folder / "calibration.txt")
    matching = _find_matching_files(folder)
    if not matching:
        raise DatasetFormatError(f"{folder}: no matching files (matching1.txt, ...) found")
    n_files = max(matching)
    missing = [i for i in range(1, n_files + 1) if i not in matching]
    if missing:
        raise DatasetFormatError(
            f"{folder}: matching{missing[0]}.txt is missing (matching files must be numbered "
            f"1..{n_files} without gaps)"
        )
    if n_images is not None and n_images < n_files + 1:
        raise ValueError(
            f"n_images = {n_images}, but the folder has matching files up to "
            f"matching{n_files}.txt, so at least {n_files + 1} images"
        )

    images = _find_images(folder)
    reason = None
    if n_images is None:
        # The bounds of the module docstring: an image file's number at most
        # n_files + 1 + (number of image files), an image id at most the larger of
        # n_files + 1 and the highest image file's number.
        most = n_files + 1 + len(images)
        for i, path in sorted(images.items()):
            if i > most:
                raise DatasetFormatError(
                    f"{path}: image number {i} is far beyond the dataset's images (matching "
                    f"files up to matching{n_files}.txt and {len(images)} image files allow "
                    f"at most {most}); rename or remove it"
                )
        highest_file = max(images, default=0)
        n_images = max(n_files + 1, highest_file)
        reason = f"matching files up to matching{n_files}.txt" + (
            f" and image files up to {images[highest_file].name}"
            if highest_file > n_files + 1
            else ""
        )
    else:
        images = {i: path for i, path in images.items() if i <= n_images}
    parsed = [
        parse_matching_file(matching[i], i, n_images, K=K, bound_reason=reason)
        for i in range(1, n_files + 1)
    ]
    counts = np.concatenate([p["counts"] for p in parsed])
    row_image = np.concatenate(
        [np.full(len(p["counts"]), i, dtype=np.int64) for i, p in enumerate(parsed, start=1)]
    )
    obs_image = np.concatenate([p["obs_image"] for p in parsed])
    image_files = tuple(images.get(i) for i in range(1, n_images + 1))
    return SfMDataset(
        folder=folder,
        K=K,
        n_images=int(n_images),
        image_files=image_files,
        row_image=row_image,
        row_color=np.concatenate([p["color"] for p in parsed]).reshape(-1, 3),
        row_line=np.concatenate([p["line"] for p in parsed]),
        obs_row=np.repeat(np.arange(len(counts)), counts),
        obs_image=obs_image,
        obs_uv=np.concatenate([p["obs_uv"] for p in parsed]).reshape(-1, 2),
    )


# ----------------------------------------------------------------------------- writing


def _format_number(value: float) -> str:
    # Shortest text that reads back to the same float, without an exponent.
    return np.format_float_positional(float(value), trim="-")


def write_sfm_dataset(
    folder,
    K: np.ndarray,
    rows: Iterable[tuple[int, Sequence[int], Sequence[tuple[int, float, float]]]],
    *,
    n_images: int | None = None,
) -> None:
    """Write ``calibration.txt`` and ``matching1.txt ... matching{N-1}.txt`` into ``folder``.

    Args:
        folder: created if missing; existing files of the same names are replaced.
        K: (3, 3) intrinsic matrix, written exactly (shortest round-trip decimals).
        rows: one entry per track, ``(I, color, observations)``: ``I`` the 1-based image
            of the file it goes to, ``color`` three integers 0..255 and ``observations``
            a list of ``(j, u, v)`` holding exactly one observation of image ``I`` (written
            first, as the row's ``u v``) and at least one of later images ``j > I``
            (written in the given order). Rows keep their order within each file.
        n_images: the number of images N; by default the highest image id in ``rows``.

    Every file ``matching1 ... matching{N-1}`` is written, with ``nFeatures: 0`` when it
    has no rows, and matching files of higher numbers left in the folder by an earlier
    dataset are removed (they would otherwise be read as part of this one). Pixels are
    written with 4 decimals and each row ends in a space, as in the course's own files.

    Raises:
        ValueError: a row that breaks the format (its index and the problem named).
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite (3, 3) array, got shape {K.shape}")
    lines_by_image: dict[int, list[str]] = {}
    highest = 0
    for index, (image_id, color, observations) in enumerate(rows):
        I = int(image_id)
        color = [int(c) for c in color]
        if len(color) != 3 or not all(0 <= c <= 255 for c in color):
            raise ValueError(f"rows[{index}]: color must be 3 integers in 0..255, got {color}")
        observations = [(int(j), float(u), float(v)) for j, u, v in observations]
        ids = [j for j, _, _ in observations]
        if ids.count(I) != 1:
            raise ValueError(
                f"rows[{index}]: observations must hold exactly one entry of image {I}, "
                f"got image ids {ids}"
            )
        if len(ids) < 2:
            raise ValueError(f"rows[{index}]: a row needs at least 2 observations, got {ids}")
        if len(set(ids)) != len(ids):
            raise ValueError(f"rows[{index}]: repeated image id in {ids}")
        if I < 1 or any(j < I for j in ids):
            raise ValueError(
                f"rows[{index}]: image ids must be 1-based and the others later than {I}, got {ids}"
            )
        if not all(math.isfinite(u) and math.isfinite(v) for _, u, v in observations):
            raise ValueError(f"rows[{index}]: pixel coordinates must be finite")
        own = next(o for o in observations if o[0] == I)
        later = [o for o in observations if o[0] != I]
        tokens = [str(len(observations)), *map(str, color), f"{own[1]:.4f}", f"{own[2]:.4f}"]
        for j, u, v in later:
            tokens += [str(j), f"{u:.4f}", f"{v:.4f}"]
        lines_by_image.setdefault(I, []).append(" ".join(tokens) + " ")
        highest = max(highest, *ids)
    if n_images is None:
        n_images = highest
    if n_images < 2 or n_images < highest:
        raise ValueError(
            f"n_images must be at least 2 and at least the highest image id {highest}, "
            f"got {n_images}"
        )

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    calibration = "\n".join(" ".join(_format_number(v) for v in row) for row in K) + "\n"
    write_file(folder / "calibration.txt", calibration)
    for I in range(1, n_images):
        lines = lines_by_image.get(I, [])
        text = f"nFeatures: {len(lines)}\n" + "".join(line + "\n" for line in lines)
        write_file(folder / f"matching{I}.txt", text)
    for path in folder.iterdir():
        match = _MATCHING.match(path.name)
        if match and int(match.group(1)) >= n_images and path.is_file():
            path.unlink()
