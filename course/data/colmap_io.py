"""Writing and reading a reconstruction as a COLMAP text model, and a ``.ply`` point cloud.

COLMAP's text model (https://colmap.github.io/format.html, "Output Format") is a folder
with three files; lines starting with ``#`` are comments:

``cameras.txt``
    ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``. The course writes one ``PINHOLE`` camera
    (id 1) with ``PARAMS = fx fy cx cy`` from the dataset's ``K`` (its skew must be 0).
``images.txt``
    two lines per image: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``, then
    ``POINTS2D[]`` as ``(X, Y, POINT3D_ID)`` triples (the line is empty when the image has
    none). ``IMAGE_ID`` is the course's 1-based image number. The pose is world-to-camera:
    ``(QW, QX, QY, QZ)`` is the unit quaternion of ``R`` (``QW >= 0``) and
    ``(TX, TY, TZ) = t = -R C``, so ``x_cam = R X + t``.
``points3D.txt``
    ``POINT3D_ID X Y Z R G B ERROR TRACK[]`` with ``TRACK[]`` as ``(IMAGE_ID, POINT2D_IDX)``
    pairs, ``POINT2D_IDX`` the 0-based position of the observation in that image's
    ``POINTS2D`` line; ``ERROR`` is the point's mean reprojection error in pixels.
    ``POINT3D_ID`` is the point's index in ``Reconstruction.X`` plus 1.

Only the observations of reconstructed points are written as ``POINTS2D`` (COLMAP also
keeps unmatched keypoints with ``POINT3D_ID = -1``; this reader accepts those too).

Pixel centres. COLMAP puts the centre of the upper-left pixel at ``(0.5, 0.5)``; the
course (OpenCV) puts it at ``(0, 0)``. The writer therefore adds 0.5 to every ``POINTS2D``
coordinate and to ``cx, cy`` in ``cameras.txt``, and the reader subtracts it again
(``opencv_pixels=True``, the default). The model is self-consistent either way (the
projections move with the principal point), but with the shift a COLMAP consumer that
samples the image files at these coordinates (dense MVS, NeRF and Gaussian-splatting
loaders) looks at the right pixels. Poses and 3D points are not affected.

Newer COLMAP versions also write ``rigs.txt`` and ``frames.txt``; they are optional for
a model with one camera per image, and COLMAP and pycolmap read the three files alone.

The ``.ply`` cloud is binary little-endian with one vertex per point: ``x y z`` as
``float`` (32-bit, as COLMAP writes them) and ``red green blue`` as ``uchar``; MeshLab,
Open3D and CloudCompare open it. ``read_ply`` reads it back (and the ASCII variant).

The writers raise an ``OSError`` that names the file when writing it fails (a full disk,
a read-only folder): ``course.data.files.write_file``.

Public API
----------
``write_colmap_text(folder, reconstruction) -> Path``
``read_colmap_text(folder, *, opencv_pixels=True) -> ColmapModel``
``write_ply(path, X, colors) -> Path``, ``read_ply(path) -> (X (P, 3), colors (P, 3))``
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from course.data.files import write_file
from course.provided.geometry import quaternion_from_rotation, rotation_from_quaternion
from course.provided.reconstruction import Reconstruction

__all__ = [
    "ColmapFormatError",
    "ColmapImage",
    "ColmapModel",
    "read_colmap_text",
    "read_ply",
    "write_colmap_text",
    "write_ply",
]

PIXEL_SHIFT = 0.5  # COLMAP's pixel coordinates minus the course's (OpenCV's)
CAMERA_ID = 1


class ColmapFormatError(ValueError):
    """A COLMAP text model that cannot be read; the message names the file and line."""


@dataclass
class ColmapImage:
    """One entry of ``images.txt``. ``R`` world-to-camera, ``C = -R^T t``."""

    image_id: int
    qvec: np.ndarray  # (4,) QW QX QY QZ
    tvec: np.ndarray  # (3,)
    camera_id: int
    name: str
    xys: np.ndarray  # (M, 2) POINTS2D pixels (in the course's convention by default)
    point3D_ids: np.ndarray  # (M,) int, -1 where the keypoint has no 3D point

    @property
    def R(self) -> np.ndarray:
        return rotation_from_quaternion(self.qvec)

    @property
    def C(self) -> np.ndarray:
        return -self.R.T @ self.tvec


@dataclass
class ColmapModel:
    """A COLMAP text model as read by :func:`read_colmap_text`.

    Attributes:
        cameras: camera id -> ``{"model", "width", "height", "params"}``.
        images: image id -> :class:`ColmapImage`.
        point_ids: (P,) int; X: (P, 3); colors: (P, 3) uint8; errors: (P,) float;
        tracks: P lists of ``(image_id, point2D_idx)`` pairs.
    """

    cameras: dict
    images: dict
    point_ids: np.ndarray
    X: np.ndarray
    colors: np.ndarray
    errors: np.ndarray
    tracks: list

    def K(self, camera_id: int = CAMERA_ID) -> np.ndarray:
        """The 3x3 intrinsic matrix of a PINHOLE (or SIMPLE_PINHOLE) camera."""
        camera = self.cameras[camera_id]
        params = camera["params"]
        if camera["model"] == "PINHOLE":
            fx, fy, cx, cy = params[:4]
        elif camera["model"] == "SIMPLE_PINHOLE":
            fx, cx, cy = params[:3]
            fy = fx
        else:
            raise ValueError(f"camera {camera_id} is a {camera['model']}, not a pinhole camera")
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _number(value: float) -> str:
    return repr(float(value))  # shortest text that reads back exactly


def write_colmap_text(folder, reconstruction: Reconstruction) -> Path:
    """Write ``cameras.txt``, ``images.txt`` and ``points3D.txt`` into ``folder``.

    See the module docstring for the format and the half-pixel shift. The image size in
    ``cameras.txt`` is ``reconstruction.image_size``; when unknown it is estimated as the
    smallest size that holds every observation and the principal point at its centre.

    Returns the folder. Raises ``ValueError`` when ``K`` has a skew (PINHOLE has none).
    """
    rec = reconstruction
    rec.validate()
    K = rec.K
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError(f"K must be a pinhole matrix without skew to write PINHOLE, got {K}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if rec.image_size is not None:
        width, height = (int(v) for v in rec.image_size)
    else:
        top = rec.obs_uv.max(axis=0) if rec.n_observations else np.zeros(2)
        width = int(np.ceil(max(2 * K[0, 2] + 1, top[0] + 1)))
        height = int(np.ceil(max(2 * K[1, 2] + 1, top[1] + 1)))
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] + PIXEL_SHIFT, K[1, 2] + PIXEL_SHIFT
    write_file(
        folder / "cameras.txt",
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# Number of cameras: 1\n"
        f"{CAMERA_ID} PINHOLE {width} {height} "
        + " ".join(_number(v) for v in (fx, fy, cx, cy))
        + "\n",
    )

    # POINT2D_IDX of each observation: its position among its image's observations, in
    # the order of rec.obs_* (a stable sort by image keeps that order within an image).
    order = np.argsort(rec.obs_image, kind="stable")
    point2d_idx = np.zeros(rec.n_observations, dtype=np.int64)
    sorted_images = rec.obs_image[order]
    first = np.searchsorted(sorted_images, sorted_images, side="left")
    point2d_idx[order] = np.arange(rec.n_observations) - first

    image_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {rec.n_images}, mean observations per image: "
        f"{rec.n_observations / max(rec.n_images, 1):.1f}",
    ]
    for k in np.argsort(rec.image_ids):  # images in id order, as COLMAP writes them
        image_id = int(rec.image_ids[k])
        q = quaternion_from_rotation(rec.R[k])
        t = -rec.R[k] @ rec.C[k]
        name = rec.image_names[k]
        if any(c.isspace() for c in name):
            raise ValueError(f"image name {name!r} contains a space, which COLMAP cannot read")
        image_lines.append(
            " ".join([str(image_id), *(_number(v) for v in (*q, *t)), str(CAMERA_ID), name])
        )
        here = order[sorted_images == image_id]
        uv = rec.obs_uv[here] + PIXEL_SHIFT
        ids = rec.obs_point[here] + 1
        image_lines.append(
            " ".join(
                f"{_number(u)} {_number(v)} {int(p)}" for (u, v), p in zip(uv, ids, strict=True)
            )
        )
    write_file(folder / "images.txt", "\n".join(image_lines) + "\n")

    errors = rec.point_errors()
    by_point = np.argsort(rec.obs_point, kind="stable")
    bounds = np.searchsorted(rec.obs_point[by_point], np.arange(rec.n_points + 1))
    lengths = np.diff(bounds)
    point_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
        f"# Number of points: {rec.n_points}, mean track length: "
        f"{np.mean(lengths) if rec.n_points else 0:.4f}",
    ]
    for p in range(rec.n_points):  # writing text is a loop over lines
        track = by_point[bounds[p] : bounds[p + 1]]
        pairs = " ".join(f"{int(rec.obs_image[o])} {int(point2d_idx[o])}" for o in track)
        x, y, z = rec.X[p]
        r, g, b = (int(c) for c in rec.colors[p])
        point_lines.append(
            f"{p + 1} {_number(x)} {_number(y)} {_number(z)} {r} {g} {b} "
            f"{_number(errors[p])} {pairs}"
        )
    write_file(folder / "points3D.txt", "\n".join(point_lines) + "\n")
    return folder


# ----------------------------------------------------------------------------- reading


def _data_lines(path: Path):
    """(line number, stripped text) of the lines that are not comments."""
    if not path.is_file():
        raise ColmapFormatError(f"{path}: file is missing")
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text.startswith("#"):
            yield number, text


def _floats(tokens, path, number, what):
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise ColmapFormatError(f"{path}, line {number}: {what} is not numeric") from None


def read_colmap_text(folder, *, opencv_pixels: bool = True) -> ColmapModel:
    """Read a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``).

    With ``opencv_pixels=True`` (default) the half-pixel shift of the writer is undone:
    ``cx, cy`` of pinhole cameras and every ``POINTS2D`` coordinate get 0.5 subtracted, so
    a model written by :func:`write_colmap_text` reads back in the course's convention.
    Raises :class:`ColmapFormatError` (a ``ValueError``) naming the file and line.
    """
    folder = Path(folder)
    shift = PIXEL_SHIFT if opencv_pixels else 0.0

    cameras = {}
    path = folder / "cameras.txt"
    for number, text in _data_lines(path):
        if not text:
            continue
        tokens = text.split()
        if len(tokens) < 4:
            raise ColmapFormatError(f"{path}, line {number}: expected ID MODEL WIDTH HEIGHT ...")
        params = np.array(_floats(tokens[4:], path, number, "a camera parameter"))
        model = tokens[1]
        if model in ("PINHOLE", "SIMPLE_PINHOLE") and len(params):
            centre = slice(2, 4) if model == "PINHOLE" else slice(1, 3)
            params[centre] -= shift
        cameras[int(tokens[0])] = {
            "model": model,
            "width": int(tokens[2]),
            "height": int(tokens[3]),
            "params": params,
        }

    images = {}
    path = folder / "images.txt"
    lines = list(_data_lines(path))
    k = 0
    while k < len(lines):
        number, text = lines[k]
        k += 1
        if not text:
            continue
        tokens = text.split()
        if len(tokens) < 10:
            raise ColmapFormatError(
                f"{path}, line {number}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
            )
        values = _floats(tokens[1:8], path, number, "the pose")
        # The next line holds the POINTS2D, and may be empty.
        points_text = lines[k][1] if k < len(lines) else ""
        points_number = lines[k][0] if k < len(lines) else number + 1
        k += 1
        triples = points_text.split()
        if len(triples) % 3:
            raise ColmapFormatError(
                f"{path}, line {points_number}: POINTS2D needs (X, Y, POINT3D_ID) triples"
            )
        data = np.array(_floats(triples, path, points_number, "POINTS2D")).reshape(-1, 3)
        images[int(tokens[0])] = ColmapImage(
            image_id=int(tokens[0]),
            qvec=np.array(values[:4]),
            tvec=np.array(values[4:7]),
            camera_id=int(tokens[8]),
            name=" ".join(tokens[9:]),
            xys=data[:, :2] - shift,
            point3D_ids=data[:, 2].astype(np.int64),
        )

    ids, X, colors, errors, tracks = [], [], [], [], []
    path = folder / "points3D.txt"
    for number, text in _data_lines(path):
        if not text:
            continue
        tokens = text.split()
        if len(tokens) < 8 or (len(tokens) - 8) % 2:
            raise ColmapFormatError(
                f"{path}, line {number}: expected ID X Y Z R G B ERROR and (IMAGE_ID, "
                "POINT2D_IDX) pairs"
            )
        values = _floats(tokens[1:8], path, number, "the point")
        ids.append(int(tokens[0]))
        X.append(values[:3])
        colors.append(values[3:6])
        errors.append(values[6])
        track = [int(t) for t in tokens[8:]]
        tracks.append(list(zip(track[0::2], track[1::2], strict=True)))
    return ColmapModel(
        cameras=cameras,
        images=images,
        point_ids=np.array(ids, dtype=np.int64),
        X=np.array(X, dtype=np.float64).reshape(-1, 3),
        colors=np.array(colors, dtype=np.uint8).reshape(-1, 3),
        errors=np.array(errors, dtype=np.float64),
        tracks=tracks,
    )


# ----------------------------------------------------------------------------- ply


def write_ply(path, X, colors) -> Path:
    """Write points ``X`` (P, 3) with RGB ``colors`` (P, 3, 0..255) as a binary ``.ply``."""
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    colors = np.asarray(colors).reshape(-1, 3)
    if len(colors) != len(X):
        raise ValueError(f"X has {len(X)} points but colors has {len(colors)} rows")
    vertex = np.zeros(
        len(X),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
               ("blue", "u1")],
    )  # fmt: skip
    vertex["x"], vertex["y"], vertex["z"] = X.T
    vertex["red"], vertex["green"], vertex["blue"] = np.clip(colors, 0, 255).astype(np.uint8).T
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment written by the SfM course\n"
        f"element vertex {len(X)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file(path, header.encode("ascii") + vertex.tobytes())
    return path


_PLY_TYPES = {
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
    "uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
}  # fmt: skip


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Read the vertices of a ``.ply`` (binary little-endian or ASCII, no list properties).

    Returns ``(X (P, 3) float64, colors (P, 3) uint8)``; colours are 0 when absent.
    """
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a .ply file")
    body_start = data.index(b"\n", end) + 1
    header = data[:body_start].decode("ascii").splitlines()
    fmt, count, properties, in_vertex = None, 0, [], False
    for line in header:
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "format":
            fmt = tokens[1]
        elif tokens[0] == "element":
            in_vertex = tokens[1] == "vertex"
            if in_vertex:
                count = int(tokens[2])
        elif tokens[0] == "property" and in_vertex:
            if tokens[1] == "list":
                raise ValueError(f"{path}: list properties on vertices are not supported")
            properties.append((tokens[2], _PLY_TYPES[tokens[1]]))
    names = [name for name, _ in properties]
    if fmt == "binary_little_endian":
        dtype = np.dtype([(name, "<" + code) for name, code in properties])
        vertex = np.frombuffer(data, dtype=dtype, count=count, offset=body_start)
        columns = {name: vertex[name] for name in names}
    elif fmt == "ascii":
        rows = data[body_start:].decode("ascii").split("\n")[:count]
        table = np.array([row.split() for row in rows], dtype=np.float64).reshape(count, -1)
        columns = {name: table[:, k] for k, name in enumerate(names)}
    else:
        raise ValueError(f"{path}: unsupported .ply format {fmt!r}")
    X = np.column_stack([columns[c] for c in ("x", "y", "z")]).astype(np.float64)
    if all(c in columns for c in ("red", "green", "blue")):
        colors = np.column_stack([columns[c] for c in ("red", "green", "blue")]).astype(np.uint8)
    else:
        colors = np.zeros((count, 3), dtype=np.uint8)
    return X, colors
