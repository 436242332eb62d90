"""Camera geometry used throughout the SfM half of the course.

Conventions (``docs/conventions.md``): a pose is ``(C, R)`` with ``C`` the camera centre in the
world and ``R`` the rotation from world to camera, so a world point ``X`` projects to
``x ~ K R (X - C)``, i.e. ``P = K R [I | -C]``. Pixels are ``[u, v]`` (column, row)
with pixel centres at integer coordinates, as in OpenCV.
"""

from __future__ import annotations

import numpy as np

from course.provided.checks import check_array


def to_homogeneous(x: np.ndarray) -> np.ndarray:
    """(N, D) -> (N, D + 1) by appending a column of ones."""
    return np.hstack([x, np.ones((len(x), 1))])


def from_homogeneous(x: np.ndarray) -> np.ndarray:
    """(N, D + 1) -> (N, D) by dividing by the last coordinate."""
    return x[:, :-1] / x[:, -1:]


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 matrix ``[v]x`` with ``[v]x w = v x w``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def projection_matrix(K: np.ndarray, C: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``P = K R [I | -C]`` (3, 4)."""
    return K @ R @ np.hstack([np.eye(3), -np.reshape(C, (3, 1))])


def project(K: np.ndarray, C: np.ndarray, R: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Project world points ``X`` (N, 3) into pixels (N, 2) of camera ``(C, R)``."""
    camera = (np.asarray(X) - C) @ R.T
    pixels = camera @ K.T
    return pixels[:, :2] / pixels[:, 2:]


def depth(C: np.ndarray, R: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Depth of points ``X`` (N, 3) along the optical axis: ``r3 . (X - C)`` (N,)."""
    return (np.asarray(X) - C) @ R[2]


def reprojection_errors(K, C, R, X, x) -> np.ndarray:
    """Euclidean reprojection error in pixels (N,) of points ``X`` observed at ``x``."""
    return np.linalg.norm(project(K, C, R, X) - x, axis=1)


def fundamental_from_poses(K1, C1, R1, K2, C2, R2) -> np.ndarray:
    """The fundamental matrix with ``x2^T F x1 = 0``, unit Frobenius norm.

    With ``R = R2 R1^T`` and ``t = R2 (C1 - C2)`` (camera 1 to camera 2),
    ``E = [t]x R`` and ``F = K2^-T E K1^-1`` (Hartley & Zisserman, eq. 9.12).
    """
    R = R2 @ R1.T
    t = R2 @ (np.asarray(C1) - C2)
    F = np.linalg.inv(K2).T @ skew(t) @ R @ np.linalg.inv(K1)
    return F / np.linalg.norm(F)


def look_at(C: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-to-camera rotation of an OpenCV camera at ``C`` looking at ``target``.

    The camera's z axis points at the target, x to the right and y down, with ``up``
    the world's up direction.
    """
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the quaternion ``q = (w, x, y, z)`` (normalised first)."""
    q = check_array(q, "q", (4,))
    norm = np.linalg.norm(q)
    if norm == 0:
        raise ValueError("q must not be the zero quaternion")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix."""
    R = check_array(R, "R", (3, 3))
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle in degrees of the rotation ``R_a R_b^T`` (0 when they are equal)."""
    cos = (np.trace(R_a @ R_b.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def opengl_to_opencv(c2w):
    """An OpenGL/Blender camera-to-world matrix as OpenCV's: ``c2w_gl @ diag(1, -1, -1, 1)``.

    The NeRF datasets' camera looks down its -z axis with +y up; OpenCV's looks down +z
    with +y down. Both share the centre and the x axis, so the conversion negates the
    camera's y and z axes (columns 1 and 2 of the rotation part). ``c2w`` is (..., 4, 4) or
    (..., 3, 4), a NumPy array or a torch tensor; the result is a new array of the same kind
    (the input is not modified). The map is its own inverse, see :func:`opencv_to_opengl`.
    For an SfM pose ``(C, R)`` (world to camera) of the OpenCV camera: ``R = c2w_cv[:3, :3].T``
    and ``C = c2w_cv[:3, 3]``.
    """
    shape = tuple(c2w.shape) if hasattr(c2w, "shape") else np.shape(c2w)
    if len(shape) < 2 or shape[-2:] not in ((4, 4), (3, 4)):
        raise ValueError(f"c2w must have shape (..., 4, 4) or (..., 3, 4), got {shape}")
    if hasattr(c2w, "clone") and hasattr(c2w, "detach"):  # a torch tensor
        converted = c2w.clone()
    else:
        converted = np.array(c2w, dtype=np.float64)
    converted[..., :3, 1:3] = -converted[..., :3, 1:3]
    return converted


def opencv_to_opengl(c2w):
    """An OpenCV camera-to-world matrix as OpenGL's: ``c2w_cv @ diag(1, -1, -1, 1)``.

    The inverse of :func:`opengl_to_opencv` (the same map: it is its own inverse).
    """
    return opengl_to_opencv(c2w)


# The radial camera model (module 12 and the self-calibration datasets), in NumPy.


def radial_coefficients(k) -> tuple[float, float]:
    """``k`` as two finite floats ``(k1, k2)``; raises ``ValueError`` otherwise."""
    values = np.asarray(k, dtype=np.float64).reshape(-1)
    if values.shape != (2,) or not np.all(np.isfinite(values)):
        raise ValueError(f"k must be two finite numbers (k1, k2), got {k!r}")
    return float(values[0]), float(values[1])


def apply_radial(n: np.ndarray, k) -> np.ndarray:
    """The radial model: normalised image coordinates ``n`` (N, 2) -> ``n (1 + k1 r^2 +
    k2 r^4)`` (N, 2), ``r^2 = n.n``: the pinhole coordinates of the pixel's ray."""
    n = np.asarray(n, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 2:
        raise ValueError(f"n must have shape (N, 2), got {n.shape}")
    k1, k2 = radial_coefficients(k)
    r2 = n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1]
    return n * (1.0 + k1 * r2 + k2 * r2 * r2)[:, None]


def invert_radial(n_u: np.ndarray, k, iterations: int = 50) -> np.ndarray:
    """The inverse of :func:`apply_radial`: the ``n`` (N, 2) with ``apply_radial(n) = n_u``.

    Solves ``rho (1 + k1 rho^2 + k2 rho^4) = |n_u|`` for the radius ``rho`` of ``n`` by
    Newton's method from ``rho = |n_u|`` (for k1, k2 >= 0 the left side is increasing and
    convex, so the iterates fall monotonically onto the root); ``n = n_u rho / |n_u|``.
    Raises ``ValueError`` where it does not converge (a radius beyond the model's
    monotone range, for negative coefficients).
    """
    n_u = np.asarray(n_u, dtype=np.float64)
    if n_u.ndim != 2 or n_u.shape[1] != 2:
        raise ValueError(f"n_u must have shape (N, 2), got {n_u.shape}")
    k1, k2 = radial_coefficients(k)
    rho_u = np.sqrt(n_u[:, 0] * n_u[:, 0] + n_u[:, 1] * n_u[:, 1])
    rho = rho_u.copy()
    for _ in range(iterations):
        r2 = rho * rho
        residual = rho * (1.0 + k1 * r2 + k2 * r2 * r2) - rho_u
        slope = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
        with np.errstate(invalid="ignore", divide="ignore"):
            step = residual / slope
        rho = rho - step
        if not np.any(np.abs(step) > 1e-15 * (1.0 + rho)):
            break
    r2 = rho * rho
    residual = np.abs(rho * (1.0 + k1 * r2 + k2 * r2 * r2) - rho_u)
    slope = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2
    if not np.all((residual <= 1e-12 * (1.0 + rho_u)) & (rho >= 0) & (slope > 0)):
        raise ValueError(
            f"invert_radial: no monotone inverse for k = ({k1}, {k2}) up to the radius "
            f"{float(rho_u.max()):.4g}"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(rho_u > 0, rho / rho_u, 1.0)
    return n_u * scale[:, None]
