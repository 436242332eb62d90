"""Module 6: Perspective-n-Point (PnP), registering a new camera to known 3D points.

Once some points are triangulated, a new image is added to the reconstruction by finding
its pose from the correspondences between those 3D points ``X`` and its pixels ``x``:

* **linear PnP** (the DLT): ``x ~ K [R | t] X`` is linear in the 12 entries of
  ``P_n = [R | t]`` once the pixels are normalised by ``K^-1``; two equations per point,
  so 6 points determine it. The least-squares ``P_n`` has a 3x3 part ``M = lambda R`` that
  is not exactly a rotation with noise: the closest rotation is ``U V^T`` from the SVD
  ``M = U S V^T`` and the scale ``lambda`` is the mean singular value;
* **PnP RANSAC**: the correspondences include wrong matches, so the pose is fitted to
  random 6-point samples, scored by the reprojection error in pixels (a point behind the
  camera cannot be an inlier), and refit on the largest consensus set;
* **nonlinear PnP**: the pose that minimises the reprojection error, by least squares
  over the centre and a quaternion (normalised inside the residual, so every parameter
  vector gives a rotation).

Conventions: a pose is ``(C, R)``, ``C`` the camera centre and ``R`` world-to-camera,
``x ~ K R (X - C)``, so ``t = -R C`` and ``C = -R^T t``; pixels are ``(N, 2)`` ``[u, v]``.

Reference: Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., sec. 7.1 (the DLT for
the camera matrix, algorithm 7.1, with data normalisation) and sec. 7.2 (geometric error);
sec. 4.7 for RANSAC; Lepetit, Moreno-Noguer & Fua, "EPnP", IJCV 2009, for the problem's
name and better minimal solvers.
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/sfm/pnp.py by `python -m solutions.make_stubs`.)

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_positive_finite,
    check_positive_int,
    check_probability,
    check_rng,
    check_same_length,
)
from course.provided.geometry import (
    depth,
    project,
    quaternion_from_rotation,
    rotation_from_quaternion,
    to_homogeneous,
)

from .ransac import iterations_needed

SAMPLE_SIZE = 6



def linear_pnp(X: np.ndarray, x: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose from N >= 6 3D-2D correspondences by the DLT.

    Args:
        X: (N, 3) world points, N >= 6, not all on one plane.
        x: (N, 2) their pixels in the image.
        K: (3, 3) intrinsics, invertible, last row ``(0, 0, 1)``.

    Returns:
        ``(C, R)``: the camera centre C (3,) and the world-to-camera rotation R (3, 3),
        orthonormal with ``det(R) = +1``, with ``x ~ K R (X - C)``.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), fewer than 6 correspondences, a ``K`` that is all zeros, singular or
        whose last row is not ``(0, 0, 1)``, or points that do not determine the camera
        (e.g. all on one plane or one line).

    Steps: normalise the pixels with ``K^-1`` and condition the 3D points (centroid at 0,
    mean distance sqrt 3), solve ``A p = 0`` by SVD for ``P_n = [M | p4]``, undo the
    conditioning, fix the sign so that ``det(M) > 0``, project M onto the rotations
    (``R = U V^T``), divide ``p4`` by the scale (the mean singular value of M) to get
    ``t``, and return ``C = -R^T t``. (The course text divides by the largest singular
    value: exact without noise, a little less accurate with it.)
    """
    # Hint: check_array(X, "X", (None, 3), min_rows=6) and check_intrinsics(K) validate;
    # build A with two rows per point, take the right singular vector of A's smallest
    # singular value.
    raise NotImplementedError("linear_pnp in course/sfm/pnp.py is not implemented yet")


def pnp_ransac(
    X: np.ndarray,
    x: np.ndarray,
    K: np.ndarray,
    threshold: float = 4.0,
    max_iters: int = 2000,
    rng: np.random.Generator | int | None = None,
    confidence: float = 0.999,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust camera pose from 3D-2D correspondences with outliers.

    Args:
        X: (N, 3) world points, N >= 6.
        x: (N, 2) their pixels.
        K: (3, 3) intrinsics, invertible, last row ``(0, 0, 1)``.
        threshold: largest reprojection error in pixels of an inlier. With Gaussian noise
            of std sigma per pixel coordinate, the reprojection error of a true
            correspondence under the true pose has a Rayleigh distribution
            (``P(e > t) = exp(-t^2 / (2 sigma^2))``): 4 px keeps 99.97% of them at
            sigma = 1 px and leaves room for the error of triangulated points.
        max_iters: the most random samples drawn, an integer >= 1.
        rng: a numpy Generator, a seed, or None for a fresh generator.
        confidence: stop early once an all-inlier sample of 6 has been drawn with this
            probability, given the best inlier ratio so far (H&Z eq. 4.18); strictly
            between 0 and 1.

    Returns:
        ``(C, R, inliers)``: the pose refit by ``linear_pnp`` on all the inliers (it is
        ``linear_pnp(X[inliers], x[inliers], K)``) and the mask ``inliers`` (N,) bool: the
        correspondences in front of the camera with a reprojection error within the
        threshold.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), fewer than 6 correspondences, a ``K`` as ``linear_pnp`` refuses, a
        ``threshold`` that is not a finite number > 0, a ``max_iters`` that is not an
        integer >= 1 (a bool or a float such as 2.0 is refused), a ``confidence`` not
        strictly between 0 and 1 (or NaN), an ``rng`` that is none of the three, or when
        no sample has 6 inliers.
    """
    # Hint: as get_inliers_ransac in module 2, with linear_pnp on samples of 6,
    # iterations_needed(w, confidence, SAMPLE_SIZE) and depth(C, R, X) > 0 for cheirality.
    raise NotImplementedError("pnp_ransac in course/sfm/pnp.py is not implemented yet")


def nonlinear_pnp(
    X: np.ndarray, x: np.ndarray, K: np.ndarray, C0: np.ndarray, R0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The pose that minimises the reprojection error, from a start ``(C0, R0)``.

    Minimises ``sum_i |pi(K, C, R, X_i) - x_i|^2`` over 7 parameters, the centre C and a
    quaternion q with ``R = rotation_from_quaternion(q)``. The quaternion is normalised
    inside the residual, so every parameter vector is a valid rotation (its length is a
    free direction that the cost does not see; least squares handles it).

    Args:
        X: (N, 3) world points (inliers), N >= 6.
        x: (N, 2) their pixels.
        K: (3, 3) intrinsics, invertible, last row ``(0, 0, 1)``.
        C0: (3,) the starting centre, e.g. from ``pnp_ransac``.
        R0: (3, 3) the starting rotation, world to camera.

    Returns:
        ``(C, R)``: the refined centre (3,) and rotation (3, 3), orthonormal with
        ``det(R) = +1``.

    Raises:
        ValueError: on bad shapes, NaN, values that are not real numbers (numeric strings,
        complex), fewer than 6 correspondences, a ``K`` as ``linear_pnp`` refuses, or an
        ``R0`` that is not a rotation (an all-zero ``R0`` included).
    """
    # Hint: parameters [C, q] (7,); rotation_from_quaternion(q) normalises q; let
    # scipy.optimize.least_squares minimise the flattened pixel residuals (2N,).
    raise NotImplementedError("nonlinear_pnp in course/sfm/pnp.py is not implemented yet")
