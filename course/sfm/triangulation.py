"""Module 4: linear triangulation, and choosing the one pose that is physically possible.

A point seen at pixel ``x1`` by camera ``P1`` and at ``x2`` by ``P2`` lies where the two
back-projected rays meet. With ``x ~ P X`` (``P = K R [I | -C]``, ``X`` homogeneous), the
cross product ``x x (P X) = 0`` gives two independent linear equations per view,

    u (p3^T X) - p1^T X = 0,    v (p3^T X) - p2^T X = 0    (p_i^T the rows of P),

so two views give a 4 x 4 homogeneous system ``A X = 0``. The direct linear transform
(DLT) takes the unit ``X`` minimising ``|A X|``: the right singular vector of ``A`` with
the smallest singular value (H&Z sec. 12.2). It is exact on noise-free pixels and close
to the optimal (reprojection-error) triangulation otherwise; module 5 refines it.

Of the four poses that an essential matrix allows (module 3), only one puts the scene
in front of both cameras (H&Z fig. 9.12). A point is in front of a camera ``(C, R)`` when
its depth ``r3 (X - C)`` is positive, ``r3`` the third row of ``R`` (the camera's optical
axis in the world): the *cheirality* condition. The *twisted pair* candidates put each
point in front of one camera and behind the other, so the check must be made in both.

Conventions: a pose is ``(C, R)``, ``C`` the centre in the world and ``R`` the
world-to-camera rotation, ``x ~ K R (X - C)``; pixels are ``(N, 2)`` arrays ``[u, v]``.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 12.2 (linear
triangulation), sec. 9.6.2-9.6.3 and fig. 9.12 (the four solutions and cheirality),
chapter 21 (cheirality).
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/triangulation.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import numpy as np

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_nonzero,
    check_same_length,
)
from course.provided.geometry import projection_matrix


def linear_triangulation(
    K: np.ndarray,
    C1: np.ndarray,
    R1: np.ndarray,
    C2: np.ndarray,
    R2: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
) -> np.ndarray:
    """Triangulate N correspondences by the DLT, all at once.

    Builds the (N, 4, 4) stack of systems ``A X = 0`` (two rows per view) and solves them
    with one batched SVD. This is the system of OpenCV's ``cv2.triangulatePoints``, so
    the two agree to rounding.

    Args:
        K: (3, 3) intrinsics of both cameras, invertible, last row ``(0, 0, 1)``.
        C1, C2: (3,) camera centres in the world; they must differ (a baseline).
        R1, R2: (3, 3) world-to-camera rotations, ``x ~ K R (X - C)``.
        x1, x2: (N, 2) matching pixels ``[u, v]`` in images 1 and 2, N >= 1.

    Returns:
        X (N, 3): the world points, row k triangulated from ``x1[k]`` and ``x2[k]``. A
        point is returned where the rays meet even when that is behind a camera (its
        depth ``r3 (X - C)`` is then negative): the cheirality check needs to see it.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), a ``K`` that is all zeros, singular or whose last row is not
        ``(0, 0, 1)``, an all-zero ``R1`` or ``R2``, ``x1`` and ``x2`` of different lengths,
        equal camera centres (no baseline: nothing can be triangulated), or a
        correspondence whose rays are parallel (a point at infinity).
    """
    raise NotImplementedError("linear_triangulation in course/sfm/triangulation.py is not implemented yet")


def disambiguate_camera_pose(
    Cs: np.ndarray, Rs: np.ndarray, Xs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The candidate pose of camera 2 that puts the most points in front of both cameras.

    Camera 1 is at ``C = 0, R = I``, so a point's depth in it is its z coordinate; in
    camera 2 ``(C, R)`` it is ``r3 (X - C)``, ``r3 = R[2]`` the third row of ``R``. A
    point counts when both depths are positive (cheirality, H&Z sec. 9.6.3); checking one
    camera only cannot tell the twisted pair apart.

    Args:
        Cs: (M, 3) candidate centres of camera 2 (M = 4 from ``extract_camera_pose``).
        Rs: (M, 3, 3) candidate rotations.
        Xs: (M, N, 3) (or a list of M arrays (N, 3)): the points triangulated with each
            candidate, camera 1 at ``(0, I)``.

    Returns:
        ``(C, R, X)``: the winning candidate's centre (3,), rotation (3, 3) and its N
        triangulated points (N, 3), all of them, in the order of the correspondences
        (points behind a camera included; drop them with their depths if needed).

    Raises:
        ValueError: on bad or inconsistent shapes, NaN, values that are not real numbers
        (numeric strings, complex), an all-zero rotation in ``Rs``, no points, when no
        candidate has a point in front of both cameras, or when two candidates tie for the
        most (the data cannot decide).
    """
    raise NotImplementedError("disambiguate_camera_pose in course/sfm/triangulation.py is not implemented yet")
