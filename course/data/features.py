"""Feature tracks from images: SIFT, ratio-test matching and tracks (``course sfm --from-images``).

The course's datasets come with their matches (``matching*.txt``). To reconstruct from
photos alone, this module makes those files:

1. **Detect** SIFT keypoints and descriptors in every image (``cv2.SIFT_create``, Lowe,
   "Distinctive image features from scale-invariant keypoints", IJCV 2004), on the grey
   image, at a contrast threshold of 0.02 (``CONTRAST_THRESHOLD``, COLMAP's); keypoint
   pixels are OpenCV's, pixel centres at integer coordinates.
2. **Match** every pair of images: for each descriptor of image i its two nearest
   neighbours in image j (L2); keep the match when the nearest is clearly closer than the
   second (Lowe's ratio test, ``d1 < ratio * d2``, default 0.8) and, with ``mutual=True``,
   when the two keypoints are each other's nearest neighbour.
3. **Verify** every pair as COLMAP's two-view geometry does: keep the matches that one
   fundamental matrix explains within 4 px of their epipolar lines, and none of a pair
   where fewer than 15 agree (OpenCV's ``findFundamentalMat``, USAC). The threshold is
   loose on purpose: the pipeline's own RANSAC judges every pair finely afterwards.
4. **Tracks**: the verified matches of all pairs link (image, keypoint) nodes. They are
   joined best first (the smallest ratio of the ratio test first) by union-find, and a
   match that would put two keypoints of one image into one track is left out, so the
   track is split there instead of being dropped: one wrong match costs that match only.
   Keypoints at the same pixel (SIFT gives one per dominant orientation) are one node.
   Tracks with a single node are dropped.
5. **Write** the tracks in the course format (``write_sfm_dataset``): each track is one
   row in the file of its first image, its colour the image's RGB at that keypoint
   (rounded to the nearest pixel); the calibration is copied from the folder's
   ``calibration.txt``.

Public API
----------
``detect_sift(image, *, max_features=0, contrast_threshold=0.02) -> (uv (N, 2),
descriptors (N, 128) float32)``
``match_descriptors(d1, d2, *, ratio=0.8, mutual=True, return_ratio=False) -> (M, 2) int``
index pairs (and their ratios)
``verify_matches(x1, x2, *, threshold_px=4.0, min_inliers=15) -> (M,) bool``
``build_tracks(n_keypoints, matches, quality=None) -> list of (L, 2) int arrays (image id,
keypoint)``
``match_images(folder, out, *, ratio=0.8, mutual=True, max_features=0,
contrast_threshold=0.02, verify_threshold_px=4.0, min_verified=15, progress=True) -> dict``
write ``calibration.txt`` and ``matching*.txt`` of the images in ``folder`` into ``out``;
returns counts (keypoints per image, matches and verified matches per pair, tracks).
``find_images(folder) -> {image id: Path}``
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from course.data.sfm_dataset import (
    DatasetFormatError,
    _find_images,
    load_calibration,
    write_sfm_dataset,
)

__all__ = [
    "CONTRAST_THRESHOLD",
    "build_tracks",
    "detect_sift",
    "find_images",
    "fundamental_usac",
    "match_descriptors",
    "match_images",
    "verify_matches",
]

# OpenCV divides contrastThreshold by its 3 layers per octave; 0.02 is COLMAP's SIFT peak
# threshold (0.02 / 3), where OpenCV's default of 0.04 finds about two thirds as many
# keypoints (2.5k against 3.6k on the Motorcycle pair of data_real).
CONTRAST_THRESHOLD = 0.02
# Geometric verification of a pair: the matches that one fundamental matrix explains to
# this distance from their epipolar lines (px), as COLMAP's two-view geometry (4 px, 15
# inliers) does before it builds tracks. Loose on purpose: the pipeline's RANSAC judges
# finely.
VERIFY_THRESHOLD_PX = 4.0
MIN_VERIFIED = 15


def find_images(folder) -> dict[int, Path]:
    """The course's images ``1.png``, ``2.jpg``, ... of ``folder``: ``{id: path}``, sorted."""
    return dict(sorted(_find_images(Path(folder)).items()))


def detect_sift(
    image: np.ndarray,
    *,
    max_features: int = 0,
    contrast_threshold: float = CONTRAST_THRESHOLD,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints and descriptors of an RGB (H, W, 3) or grey (H, W) uint8 image.

    Returns ``(uv (N, 2) float64, descriptors (N, 128) float32)``; ``max_features = 0``
    keeps every keypoint, else the strongest ones (OpenCV's ``nfeatures``).
    ``contrast_threshold`` is OpenCV's ``contrastThreshold`` (see ``CONTRAST_THRESHOLD``).
    """
    if not 0 < contrast_threshold < 1:
        raise ValueError(f"contrast_threshold must be in (0, 1), got {contrast_threshold}")
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=contrast_threshold)
    keypoints, descriptors = sift.detectAndCompute(grey, None)
    if descriptors is None:
        return np.zeros((0, 2)), np.zeros((0, 128), dtype=np.float32)
    uv = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)
    return uv, descriptors.astype(np.float32)


def _two_nearest(d1: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (N1, 2) and distances (N1, 2) of the two nearest rows of ``d2`` per row of ``d1``."""
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    index = np.zeros((len(d1), 2), dtype=np.int64)
    distance = np.full((len(d1), 2), np.inf)
    for row, pair in enumerate(matcher.knnMatch(d1, d2, k=2)):  # OpenCV returns lists
        for k, match in enumerate(pair):
            index[row, k], distance[row, k] = match.trainIdx, match.distance
    return index, distance


def match_descriptors(
    d1: np.ndarray,
    d2: np.ndarray,
    *,
    ratio: float = 0.8,
    mutual: bool = True,
    return_ratio: bool = False,
):
    """Matches between two descriptor sets by Lowe's ratio test (and mutual check).

    Returns an (M, 2) int array of ``(index in d1, index in d2)``, sorted by the first;
    with ``return_ratio``, also the (M,) ratios ``d1 / d2`` of the matches (smaller is a
    more distinctive match).
    """
    if not 0 < ratio <= 1:
        raise ValueError(f"ratio must be in (0, 1], got {ratio}")
    if len(d1) < 2 or len(d2) < 2:
        empty = np.zeros((0, 2), dtype=np.int64)
        return (empty, np.zeros(0)) if return_ratio else empty
    index, distance = _two_nearest(d1, d2)
    keep = distance[:, 0] < ratio * distance[:, 1]
    if mutual:
        back, _ = _two_nearest(d2, d1)
        keep &= back[index[:, 0], 0] == np.arange(len(d1))
    first = np.flatnonzero(keep)
    matches = np.column_stack([first, index[first, 0]])
    if return_ratio:
        return matches, distance[first, 0] / np.maximum(distance[first, 1], 1e-12)
    return matches


def fundamental_usac(x1: np.ndarray, x2: np.ndarray, threshold_px: float, seed: int = 0):
    """One F for the matches ``x1 <-> x2`` (N, 2), N >= 8: OpenCV's ``findFundamentalMat``
    with ``USAC_ACCURATE`` (RANSAC with local optimisation), ``threshold_px`` the largest
    distance to the epipolar line. Returns ``(F (3, 3) or None, inliers (N,) bool)``."""
    cv2.setRNGSeed(int(seed))
    F, mask = cv2.findFundamentalMat(
        np.ascontiguousarray(x1, dtype=np.float64), np.ascontiguousarray(x2, dtype=np.float64),
        cv2.USAC_ACCURATE, float(threshold_px), 0.9999, 10000,
    )  # fmt: skip
    if F is None or mask is None or F.shape != (3, 3):
        return None, np.zeros(len(x1), dtype=bool)
    return F, mask.ravel().astype(bool)


def verify_matches(
    x1: np.ndarray,
    x2: np.ndarray,
    *,
    threshold_px: float = VERIFY_THRESHOLD_PX,
    min_inliers: int = MIN_VERIFIED,
    seed: int = 0,
) -> np.ndarray:
    """The (M,) bool mask of the matches that one fundamental matrix explains
    (:func:`fundamental_usac`); all False when fewer than ``min_inliers`` (at least 8)
    agree.
    """
    if len(x1) < max(8, min_inliers):
        return np.zeros(len(x1), dtype=bool)
    _, keep = fundamental_usac(x1, x2, threshold_px, seed)
    return keep if keep.sum() >= max(8, min_inliers) else np.zeros(len(x1), dtype=bool)


def build_tracks(
    n_keypoints: dict[int, int],
    matches: dict[tuple[int, int], np.ndarray],
    quality: dict[tuple[int, int], np.ndarray] | None = None,
):
    """Tracks from pairwise matches: the match graph's components, split where they conflict.

    The matches are joined best first (smallest ``quality``, e.g. the ratio test's ratio;
    in the order given when ``quality`` is None) by union-find, and a match that would put
    two keypoints of one image into one track is left out: the track stays split there,
    as COLMAP's correspondence graph keeps one observation per image. So one wrong match
    costs that match, not the tracks it touches.

    Args:
        n_keypoints: ``{image id: number of keypoints}``.
        matches: ``{(i, j): (M, 2) int}`` keypoint index pairs between images i and j.
        quality: ``{(i, j): (M,)}`` a score per match, smaller first.

    Returns:
        a list of (L, 2) int arrays ``[image id, keypoint]``, sorted by image id, one per
        track with L >= 2 nodes and exactly one keypoint per image, ordered by their first
        node.
    """
    ids = sorted(n_keypoints)
    offsets = dict(zip(ids, np.cumsum([0] + [n_keypoints[i] for i in ids[:-1]]), strict=True))
    n_nodes = int(sum(n_keypoints.values()))
    if n_nodes == 0:
        return []
    node_image = np.repeat(ids, [n_keypoints[i] for i in ids])
    a, b, score = [], [], []
    for pair, m in matches.items():
        if len(m):
            i, j = pair
            a.append(offsets[i] + m[:, 0])
            b.append(offsets[j] + m[:, 1])
            q = np.zeros(len(m)) if quality is None else np.asarray(quality[pair], float)
            score.append(q)
    if not a:
        return []
    a, b, score = np.concatenate(a), np.concatenate(b), np.concatenate(score)
    order = np.argsort(score, kind="stable")
    image_of = node_image.tolist()
    parent = list(range(n_nodes))
    members: dict[int, dict[int, int]] = {}  # root -> {image id: node}

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for x, y in zip(a[order].tolist(), b[order].tolist(), strict=True):
        rx, ry = find(x), find(y)
        if rx == ry:
            continue
        mx = members.get(rx) or {image_of[x]: x}
        my = members.get(ry) or {image_of[y]: y}
        if len(mx) < len(my):
            rx, ry, mx, my = ry, rx, my, mx
        if not mx.keys().isdisjoint(my.keys()):
            continue  # two keypoints of one image: this match is the wrong one
        mx.update(my)
        parent[ry] = rx
        members[rx] = mx
        members.pop(ry, None)
    base = {i: offsets[i] for i in ids}
    tracks = [
        np.array([[i, node - base[i]] for i, node in sorted(nodes.items())], dtype=np.int64)
        for nodes in members.values()
        if len(nodes) >= 2
    ]
    tracks.sort(key=lambda t: (t[0, 0], t[0, 1]))
    return tracks


def match_images(
    folder,
    out,
    *,
    ratio: float = 0.8,
    mutual: bool = True,
    max_features: int = 0,
    contrast_threshold: float = CONTRAST_THRESHOLD,
    verify_threshold_px: float = VERIFY_THRESHOLD_PX,
    min_verified: int = MIN_VERIFIED,
    progress: bool = True,
) -> dict:
    """SIFT tracks of the images in ``folder``, written as a course dataset into ``out``.

    ``folder`` must hold ``calibration.txt`` and the images ``1.png`` (or ``.jpg``) to
    ``N.png``; ``out`` receives ``calibration.txt`` and ``matching1.txt ...
    matching{N-1}.txt`` (it is created; ``folder`` is never written to). Every pair is
    matched (:func:`match_descriptors`) and verified (:func:`verify_matches`), and the
    verified matches of all pairs are joined into tracks (:func:`build_tracks`).

    Returns ``{"images": {id: file name}, "keypoints": {id: count}, "matches":
    {"i-j": count}, "verified": {"i-j": count}, "tracks": count, "observations": count,
    "settings": {...}}``.

    Raises:
        DatasetFormatError: no images, a gap in their numbering, a missing calibration,
        an image that cannot be read (the file named).
    """
    from course.data.sfm_dataset import read_image

    folder, out = Path(folder), Path(out)
    if not folder.is_dir():
        raise DatasetFormatError(f"{folder}: dataset folder does not exist")
    K = load_calibration(folder / "calibration.txt")
    images = find_images(folder)
    if len(images) < 2:
        raise DatasetFormatError(
            f"{folder}: --from-images needs at least 2 images named 1.png (or .jpg), 2.png, "
            f"...; found {len(images)}"
        )
    missing = [i for i in range(1, max(images) + 1) if i not in images]
    if missing:
        raise DatasetFormatError(f"{folder}: image {missing[0]} is missing (1..{max(images)})")

    uv, descriptors, pictures = {}, {}, {}
    for i, path in tqdm(images.items(), desc="SIFT", leave=False, disable=not progress):
        pictures[i] = read_image(path)
        uv[i], descriptors[i] = detect_sift(
            pictures[i], max_features=max_features, contrast_threshold=contrast_threshold
        )

    pairs = [(i, j) for i in images for j in images if i < j]
    matches, verified, quality = {}, {}, {}
    for i, j in tqdm(pairs, desc="matching pairs", leave=False, disable=not progress):
        found, ratios = match_descriptors(
            descriptors[i], descriptors[j], ratio=ratio, mutual=mutual, return_ratio=True
        )
        keep = verify_matches(
            uv[i][found[:, 0]], uv[j][found[:, 1]],
            threshold_px=verify_threshold_px, min_inliers=min_verified,
        )  # fmt: skip
        matches[(i, j)] = found
        verified[(i, j)], quality[(i, j)] = found[keep], ratios[keep]
    # SIFT gives a keypoint one descriptor per dominant orientation, so one pixel can be
    # several keypoints: they are one node of the tracks, else one 2D point would end in
    # two tracks (two 3D points from one observation).
    location, node = {}, {}
    for i in images:
        location[i], node[i] = np.unique(uv[i], axis=0, return_inverse=True)
        node[i] = node[i].ravel()
    by_node = {pair: np.column_stack([node[pair[0]][m[:, 0]], node[pair[1]][m[:, 1]]])
               for pair, m in verified.items()}  # fmt: skip
    tracks = build_tracks({i: len(location[i]) for i in images}, by_node, quality)

    rows = []
    for track in tracks:  # text rows, one per track
        first, keypoint = track[0]
        u, v = location[first][keypoint]
        picture = pictures[first]
        row, col = int(round(v)), int(round(u))
        row = min(max(row, 0), picture.shape[0] - 1)
        col = min(max(col, 0), picture.shape[1] - 1)
        color = picture[row, col].tolist()
        rows.append((int(first), color, [(int(i), *location[i][k]) for i, k in track]))
    write_sfm_dataset(out, K, rows, n_images=max(images))
    return {
        "images": {i: p.name for i, p in images.items()},
        "keypoints": {i: len(uv[i]) for i in images},
        "matches": {f"{i}-{j}": len(m) for (i, j), m in matches.items()},
        "verified": {f"{i}-{j}": len(m) for (i, j), m in verified.items()},
        "tracks": len(tracks),
        "observations": int(sum(len(t) for t in tracks)),
        "settings": {
            "ratio": ratio, "mutual": mutual, "max_features": max_features,
            "contrast_threshold": contrast_threshold,
            "verify_threshold_px": verify_threshold_px, "min_verified": min_verified,
        },
    }  # fmt: skip
