"""Module 3: the essential matrix and the four camera poses it allows.

With calibrated cameras the epipolar constraint can be written on normalised image
coordinates ``x_hat = K^-1 x``: ``x_hat2^T E x_hat1 = 0``. Substituting ``x = K x_hat`` into
``x2^T F x1 = 0`` gives ``E = K2^T F K1`` (here one ``K`` for both images). For camera 1
at ``C = 0, R = I`` and camera 2 at ``(C, R)``,

    E = [t]x R = -R [C]x,   t = -R C,

so ``E`` has two equal non-zero singular values and one zero (H&Z result 9.17): an ``E``
computed from a noisy ``F`` is projected onto that set by setting its singular values to
``(1, 1, 0)`` (the overall scale of ``E``, like that of the baseline, cannot be known).

Decomposing ``E = U diag(1, 1, 0) V^T`` gives four poses of camera 2 (H&Z result 9.19):
the rotation is ``U W V^T`` or ``U W^T V^T``, and the centre is ``+-V[:, 2]``, both up to
the unknown scale. Beware: many texts (and the course's project page) write
``C = +-U[:, 3]``. That column spans the *translation* ``t = -R C``, the left null space of
``E = [t]x R`` (``t^T E = 0``). The camera centre spans the right null space: ``E C = -R [C]x
C = 0``, so ``C = +-V[:, 2]``. The two differ by the rotation, ``t = -R C``.

Conventions: a pose is ``(C, R)``, ``C`` the centre in the world (here, camera 1's frame)
and ``R`` the world-to-camera rotation, ``x ~ K R (X - C)``; pixels are ``[u, v]``; ``F``
satisfies ``x2^T F x1 = 0``.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 9.6 (the
essential matrix, results 9.17-9.19, fig. 9.12), sec. 9.6.2 (extraction of cameras from
E); Nistér, "An efficient solution to the five-point relative pose problem", PAMI 2004.
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/essential.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import numpy as np

from course.provided.checks import check_array, check_intrinsics

# W rotates by 90 degrees about z: U W V^T and U W^T V^T are the two rotations (H&Z 9.13).
W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def essential_matrix_from_fundamental_matrix(F: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The essential matrix of two views with the same intrinsics.

    ``E = K^T F K`` (from ``x = K x_hat`` in ``x2^T F x1 = 0``), then projected onto the
    essential matrices by replacing its singular values with ``(1, 1, 0)``:
    ``E = U diag(1, 1, 0) V^T`` where ``K^T F K = U S V^T`` (H&Z sec. 9.6, the closest
    essential matrix in Frobenius norm, up to scale).

    Args:
        F: (3, 3) fundamental matrix, ``x2^T F x1 = 0``, any scale.
        K: (3, 3) intrinsic matrix of both cameras, invertible, last row ``(0, 0, 1)``.

    Returns:
        E (3, 3) with singular values exactly ``(1, 1, 0)`` and
        ``x_hat2^T E x_hat1 = 0`` for ``x_hat = K^-1 [u, v, 1]^T``. It does not depend on
        the scale of ``F``, nor on the units of the pixels (scaling the pixels changes
        ``K`` and ``F`` but not ``E``).

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), a ``K`` that is all zeros, singular or whose last row is not
        ``(0, 0, 1)``, or an ``F`` of rank below 2 (an all-zero ``F`` included).
    """
    # Hint: check_intrinsics(K) from course.provided.checks validates an intrinsic matrix.
    raise NotImplementedError("essential_matrix_from_fundamental_matrix in course/sfm/essential.py is not implemented yet")


def extract_camera_pose(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The four poses of camera 2 that the essential matrix allows.

    Camera 1 is at ``C = 0, R = I``. With ``E = U diag(1, 1, 0) V^T`` and
    ``W = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]``, the candidates are

        (C,  R) = ( V[:, 2], U W V^T), (-V[:, 2], U W V^T),
                  ( V[:, 2], U W^T V^T), (-V[:, 2], U W^T V^T),

    and wherever ``det(R) = -1`` (the SVD's ``U`` and ``V`` may be reflections), both
    ``C`` and ``R`` are negated. ``C`` is the camera *centre*, the right null vector of
    ``E`` (``E C = 0``), not the translation ``t = -R C`` (the left null vector,
    ``U[:, 2]``). Only one of the four puts the scene in front of both cameras
    (``disambiguate_camera_pose`` in module 4 finds it).

    Args:
        E: (3, 3) essential matrix (any scale or sign; the SVD is taken, so an ``E`` with
            singular values not exactly ``(1, 1, 0)`` is projected first).

    Returns:
        ``(Cs, Rs)``: the centres Cs (4, 3), unit vectors (the scale of the baseline is
        unknown), and the rotations Rs (4, 3, 3), orthonormal with ``det = +1``, in the
        order above. Each satisfies ``E ~ [t]x R`` with ``t = -R C``, up to scale.

    Raises:
        ValueError: on a bad shape, NaN, values that are not real numbers (numeric
        strings, complex), or an ``E`` of rank below 2 (an all-zero ``E`` included).
    """
    raise NotImplementedError("extract_camera_pose in course/sfm/essential.py is not implemented yet")
