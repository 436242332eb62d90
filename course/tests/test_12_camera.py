"""Module 12: the self-calibrating camera.

Tests for course/scnerf/camera.py: the 6D rotation against Gram-Schmidt written out here
(orthonormal, det +1, first column along a1, the identity, batches); the radial
distortion against its formula and its inverse; the camera at construction against the
initial pinhole camera (rays built here with NumPy, c2w, every residual zero); rays with
distortion and with residuals in K; pose residuals that keep c2w rigid; project undoing
forward (with distortion, residuals and ray offsets); gradients that reach every
parameter group and agree with finite differences; and the bad inputs.
"""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from course.grader import GradingFailure, exercise, expect_value_error
from data_synthetic.scenes import case_rng

from .common import describe, tensor, to_numpy

camera = exercise("scnerf.camera")
points = pytest.mark.points

# The learnable residuals of the docstring, their groups and shapes (N images, G grid).
RESIDUALS = {
    "intrinsics_residual": ("intrinsics", lambda N, G: (4,)),
    "rotation_residual": ("extrinsics", lambda N, G: (N, 6)),
    "translation_residual": ("extrinsics", lambda N, G: (N, 3)),
    "distortion_residual": ("distortion", lambda N, G: (2,)),
    "ray_origin_offset": ("ray_offsets", lambda N, G: (3, G, G)),
    "ray_direction_offset": ("ray_offsets", lambda N, G: (3, G, G)),
}
# float32 rays of unit-sized cameras are exact to ~1e-6; pixels to ~1e-4 px.
RAY_ATOL = 2e-5
PIXEL_ATOL = 1e-3


# --- The camera model, written out in NumPy ---------------------------------------------


def gram_schmidt(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) with columns b1 = N(a1), b2 = N(a2 - (b1.a2) b1), b3 = b1 x b2."""
    a1, a2 = np.split(a, 2, axis=-1)
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    u = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def radial_factor(n: np.ndarray, k) -> np.ndarray:
    r2 = np.sum(n * n, axis=-1, keepdims=True)
    return 1.0 + k[0] * r2 + k[1] * r2 * r2


def undistort_np(n: np.ndarray, k) -> np.ndarray:
    """The normalised coordinates of the ray of a pixel's n: n (1 + k1 r^2 + k2 r^4)."""
    return n * radial_factor(n, k)


def distort_np(n_u: np.ndarray, k) -> np.ndarray:
    """The inverse of undistort_np, by bisection on the scale s of n = s n_u (the radial
    map is increasing for the coefficients and radii of these tests)."""
    r2 = np.sum(n_u * n_u, axis=-1, keepdims=True)
    lo, hi = np.zeros_like(r2), np.full_like(r2, 2.0)
    for _ in range(80):
        s = 0.5 * (lo + hi)
        too_far = s * (1.0 + k[0] * r2 * s * s + k[1] * (r2 * s * s) ** 2) > 1.0
        hi, lo = np.where(too_far, s, hi), np.where(too_far, lo, s)
    return 0.5 * (lo + hi) * n_u


def normalised(K: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """n = ((u - cx - s y) / fx, y) with y = (v - cy) / fy."""
    y = (pixels[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([(pixels[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0], y], axis=-1)


def to_pixels(K: np.ndarray, n: np.ndarray) -> np.ndarray:
    return np.stack(
        [K[0, 0] * n[:, 0] + K[0, 1] * n[:, 1] + K[0, 2], K[1, 1] * n[:, 1] + K[1, 2]], -1
    )


def rays_np(K, k, c2w, pixels, n_u=None, y_sign=-1.0):
    """(rays_o, rays_d) of ``pixels`` through the cameras ``c2w`` (M, 4, 4): the ray of
    n_u = undistort(n) in the OpenGL camera, d_c = (n_u.x, -n_u.y, -1); ``n_u`` and
    ``y_sign`` give the rays of mistaken models."""
    if n_u is None:
        n_u = undistort_np(normalised(K, pixels), k)
    d_cam = np.stack([n_u[:, 0], y_sign * n_u[:, 1], -np.ones(len(n_u))], axis=-1)
    return c2w[:, :3, 3].copy(), np.einsum("mij,mj->mi", c2w[:, :3, :3], d_cam)


def project_np(K, k, c2w, X, inverse=distort_np, y_sign=-1.0):
    """The pixels of world points X (M, 3) in the cameras c2w (M, 4, 4), offsets zero."""
    x_cam = np.einsum("mji,mj->mi", c2w[:, :3, :3], X - c2w[:, :3, 3])
    depth = -x_cam[:, 2]
    n_u = np.stack([x_cam[:, 0] / depth, y_sign * x_cam[:, 1] / depth], axis=-1)
    return to_pixels(K, inverse(n_u, k))


# --- Cases ------------------------------------------------------------------------------


def camera_case(seed: int, n_images: int = 2, skew: bool = False):
    """(H, W, K, c2w (N, 4, 4), k) of a random small camera, in float64.

    K and c2w are rounded to float32, the camera's precision, so that the NumPy model
    here and the camera see the same numbers; k is a radial distortion to use or not."""
    rng = case_rng(seed)
    H, W = int(rng.integers(10, 16)), int(rng.integers(16, 22))  # H != W
    f = W * rng.uniform(0.9, 1.3)
    K = np.array(
        [
            [f * rng.uniform(0.9, 1.1), rng.uniform(-1.0, 1.0) if skew else 0.0, W / 2],
            [0.0, f * rng.uniform(0.9, 1.1), H / 2],
            [0.0, 0.0, 1.0],
        ]
    )
    K[:2, 2] += rng.uniform(-1.0, 1.0, 2)
    c2w = np.tile(np.eye(4), (n_images, 1, 1))
    c2w[:, :3, :3] = Rotation.random(n_images, random_state=rng).as_matrix()
    c2w[:, :3, 3] = rng.uniform(-3.0, 3.0, (n_images, 3))
    k = (rng.choice([-1.0, 1.0]) * rng.uniform(0.08, 0.2), rng.uniform(-0.02, 0.02))
    return H, W, float32(K), float32(c2w), tuple(float32(k))


def float32(a) -> np.ndarray:
    """``a`` rounded to float32, kept as float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def make_camera(H, W, K, c2w, distortion=(0.0, 0.0), grid_size=3):
    return camera.SelfCalibratingCamera(H, W, tensor(K), tensor(c2w), distortion, grid_size)


def pixel_centres(H, W) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5, indexing="xy")
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def random_pixels(rng, H, W, M) -> np.ndarray:
    return rng.uniform([0.0, 0.0], [W, H], (M, 2))


def residual(cam, name: str) -> nn.Parameter:
    value = getattr(cam, name, None)
    if not isinstance(value, nn.Parameter):
        raise GradingFailure(
            f"SelfCalibratingCamera has no parameter {name}: create it in __init__ as an "
            f"nn.Parameter (got {type(value).__name__})"
        )
    return value


def set_residuals(cam, rng):
    """Small random values in every residual: 0.3 px in K, 0.01 in the ray offsets and
    0.02 in the rest (pose and distortion)."""
    sizes = {"intrinsics_residual": 0.3, "ray_origin_offset": 0.01, "ray_direction_offset": 0.01}
    with torch.no_grad():
        for name in RESIDUALS:
            p = residual(cam, name)
            noise = rng.normal(0.0, sizes.get(name, 0.02), tuple(p.shape))
            p.copy_(torch.as_tensor(noise, dtype=p.dtype))


def call_forward(cam, image_idx, pixels):
    out = cam(image_idx, pixels)
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise GradingFailure("SelfCalibratingCamera.forward should return (rays_o, rays_d)")
    M = len(pixels)
    return to_numpy(out[0], "rays_o", (M, 3)), to_numpy(out[1], "rays_d", (M, 3))


def call_project(cam, X, image_idx):
    return to_numpy(cam.project(tensor(X), image_idx), "project's pixels", (len(X), 2))


def c2w_of(cam, n_images: int) -> np.ndarray:
    return to_numpy(cam.c2w(), "c2w()", (n_images, 4, 4))


# --- rotation_6d_to_matrix ----------------------------------------------------------------


def random_6d(rng, shape) -> np.ndarray:
    """a1, a2 of random directions and lengths (0.5 to 3), at least 19 degrees apart."""
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    a1 = rng.normal(size=(*shape, 3))
    a2 = rng.normal(size=(*shape, 3))
    # Its part across a1 becomes at least |a2| while |a2| grows at most 3 times: sin >= 1/3.
    a2 += 2 * np.linalg.norm(a2, axis=-1, keepdims=True) * unit(np.cross(a1, a2))
    a1 *= rng.uniform(0.5, 3.0, (*shape, 1)) / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 *= rng.uniform(0.5, 3.0, (*shape, 1)) / np.linalg.norm(a2, axis=-1, keepdims=True)
    return np.concatenate([a1, a2], axis=-1)


def rotation_of(a: np.ndarray) -> np.ndarray:
    R = camera.rotation_6d_to_matrix(torch.tensor(a, dtype=torch.float64))
    return to_numpy(R, f"rotation_6d_to_matrix of a {a.shape}", (*a.shape[:-1], 3, 3))


# float32 arithmetic is accurate to ~1e-7 on these unit vectors.
ROTATION_ATOL = 1e-5


@points(3)
def test_rotation_6d_is_gram_schmidt_with_b1_along_a1():
    a = random_6d(case_rng(100), (16,))
    R = rotation_of(a)
    b1, b2, b3 = R[..., 0], R[..., 1], R[..., 2]  # the columns
    length = np.linalg.norm(R, axis=-2)  # (16, 3): the length of each column
    where = "for a random a (a1 and a2 of lengths 0.5 to 3)"
    if np.abs(length[:, 0] - 1).max() > ROTATION_ATOL:
        raise GradingFailure(
            f"{where} the first column b1 has length {describe(length[:, 0])}: b1 is not "
            "normalised (b1 = a1 / |a1|)"
        )
    if np.abs(length[:, 1] - 1).max() > ROTATION_ATOL:
        raise GradingFailure(
            f"{where} the second column b2 has length {describe(length[:, 1])}: b2 is not "
            "normalised (b2 = u / |u| with u = a2 - (b1 . a2) b1)"
        )
    dots = np.abs(np.sum(b1 * b2, axis=-1))
    if dots.max() > ROTATION_ATOL:
        raise GradingFailure(
            f"{where} |b1 . b2| is {describe(dots)}: b2 is not orthogonal to b1 (remove "
            "from a2 its component along b1 before normalising)"
        )
    if np.abs(b3 + np.cross(b1, b2)).max() < ROTATION_ATOL:
        raise GradingFailure(
            f"{where} det(R) = -1 (a reflection): the third column is b3 = b2 x b1; "
            "b3 must be b1 x b2"
        )
    expected = gram_schmidt(a)
    if np.abs(R - expected).max() > ROTATION_ATOL:
        hint = ""
        if np.abs(np.swapaxes(R, -1, -2) - expected).max() < ROTATION_ATOL:
            hint = (
                ": b1, b2, b3 are the rows of your R; they must be its columns (you "
                "returned R^T; stack them along the last axis)"
            )
        elif np.abs(b1 - expected[..., 0]).max() > ROTATION_ATOL:
            hint = ": the first column must be a1 / |a1|"
        raise GradingFailure(
            f"{where} R differs from Gram-Schmidt's [b1 | b2 | b3] by up to "
            f"{np.abs(R - expected).max():.3g}{hint}"
        )


@points(2)
def test_rotation_6d_identity_batches_and_invariances():
    identity = to_numpy(
        camera.rotation_6d_to_matrix(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])),
        "rotation_6d_to_matrix of (1, 0, 0, 0, 1, 0)",
        (3, 3),
    )
    if np.abs(identity - np.eye(3)).max() > ROTATION_ATOL:
        raise GradingFailure(
            f"a = (1, 0, 0, 0, 1, 0) should give the identity, got {np.round(identity, 4).tolist()}"
        )
    rng = case_rng(101)
    a = random_6d(rng, (2, 3))
    batch = rotation_of(a)  # (2, 3, 3, 3)
    one_by_one = np.stack([rotation_of(row) for row in a.reshape(-1, 6)]).reshape(batch.shape)
    if np.abs(batch - one_by_one).max() > ROTATION_ATOL:
        raise GradingFailure(
            "a batch a of shape (2, 3, 6) gave other matrices than its 6 rows one by one: "
            "work along the last axis only (a[..., :3], a[..., 3:])"
        )
    # Gram-Schmidt sees directions only: scaling a1, and adding to a2 a multiple of a1 and
    # scaling it, give the same rotation.
    flat = a.reshape(-1, 6)
    a1, a2 = flat[:, :3], flat[:, 3:]
    c = rng.uniform(0.3, 3.0, (len(flat), 1))
    moved = np.concatenate([c * a1, rng.uniform(0.3, 3.0, (len(flat), 1)) * (a2 + c * a1)], -1)
    if np.abs(rotation_of(moved) - rotation_of(flat)).max() > ROTATION_ATOL:
        raise GradingFailure(
            "scaling a1 (or adding a multiple of a1 to a2, or scaling a2) changed R; "
            "Gram-Schmidt depends only on the directions: normalise b1 and b2"
        )


# --- undistort_normalized and distort_normalized -----------------------------------------


def distortion_case(seed: int, M: int = 24):
    rng = case_rng(seed)
    n = rng.uniform(-0.6, 0.6, (M, 2))
    n[0] = 0.0  # the optical axis
    ks = [
        (rng.uniform(0.05, 0.2), rng.uniform(-0.02, 0.02)),  # barrel, pixel to ray
        (-rng.uniform(0.05, 0.2), rng.uniform(-0.02, 0.02)),  # pincushion
    ]
    return n, ks


@points(2)
def test_undistort_normalized_matches_the_formula():
    n, ks = distortion_case(110)
    for k in [*ks, (0.0, 0.0)]:
        got = to_numpy(
            camera.undistort_normalized(torch.tensor(n), torch.tensor(k)), "n_u", n.shape
        )
        expected = undistort_np(n, k)
        error = np.abs(got - expected).max()
        if error > 1e-6:
            hint = ""
            if np.abs(got - n / radial_factor(n, k)).max() < 1e-6:
                hint = (
                    ": it divides by the radial factor; from the pixel to the ray the "
                    "coordinates are multiplied by it"
                )
            raise GradingFailure(
                f"undistort_normalized with k = ({k[0]:.3f}, {k[1]:.3f}) differs from "
                f"n (1 + k1 r^2 + k2 r^4) by up to {error:.3g}{hint}"
            )


@points(2)
def test_distort_normalized_inverts_undistort():
    n_u, ks = distortion_case(111)
    for k in ks:
        got = to_numpy(
            camera.distort_normalized(torch.tensor(n_u), torch.tensor(k)), "n", n_u.shape
        )
        if not np.all(np.isfinite(got)):
            raise GradingFailure(
                f"distort_normalized with k = ({k[0]:.3f}, {k[1]:.3f}) returned NaN or inf "
                f"(row 0 is the optical axis, n_u = (0, 0))"
            )
        back = undistort_np(got, k)
        error = np.abs(back - n_u).max()
        if error > 1e-6:
            hint = ""
            if np.abs(got - n_u / radial_factor(n_u, k)).max() < 1e-6:
                hint = (
                    ": n = n_u / (1 + k1 r_u^2 + k2 r_u^4) is only a first approximation "
                    "of the inverse; solve s (1 + k1 s^2 r_u^2 + k2 s^4 r_u^4) = 1 for n = s "
                    "n_u (Newton's method)"
                )
            raise GradingFailure(
                f"with k = ({k[0]:.3f}, {k[1]:.3f}), undistort_normalized(distort_normalized"
                f"(n_u)) is up to {error:.3g} from n_u; distort_normalized must invert the "
                f"radial map n -> n (1 + k1 r^2 + k2 r^4){hint}"
            )


# --- SelfCalibratingCamera: construction and forward --------------------------------------


def check_residuals_are_zero(cam, n_images: int, grid_size: int) -> None:
    for name, (group, shape) in RESIDUALS.items():
        value = to_numpy(residual(cam, name), name, shape(n_images, grid_size))
        if np.any(value != 0):
            raise GradingFailure(
                f"{name} ({group}) is not zero at construction (|values| up to "
                f"{np.abs(value).max():.3g}): every residual must start at zero, so that the "
                "camera starts as the initial one"
            )


def ray_mistake(rays_d: np.ndarray, K, k, c2w, pixels) -> str:
    """'; <the mistake>' when rays_d are those of a known mistake, else ''."""
    n = normalised(K, pixels)
    pixel_offsets = n * np.array([K[0, 0], K[1, 1]])
    candidates = {
        "the camera-frame y has the wrong sign: OpenGL's +y is up while v grows downwards, "
        "so d_c = (n_u.x, -n_u.y, -1)": rays_np(K, k, c2w, pixels, y_sign=1.0)[1],
    }
    if k[0] or k[1]:
        candidates.update(
            {
                "the distortion is applied in pixels (to u - cx, v - cy): apply it to the "
                "normalised coordinates n = K^-1 (u, v)": rays_np(
                    K,
                    k,
                    c2w,
                    pixels,
                    n_u=undistort_np(pixel_offsets, k) / np.array([K[0, 0], K[1, 1]]),
                )[1],
                "it divides by the radial factor; from the pixel to the ray the "
                "coordinates are multiplied by it": rays_np(
                    K, k, c2w, pixels, n_u=n / radial_factor(n, k)
                )[1],
                "the rays are those of n_u = distort_normalized(n): from the pixel to the "
                "ray, forward uses undistort_normalized (its inverse is for project)": rays_np(
                    K, k, c2w, pixels, n_u=distort_np(n, k)
                )[1],
            }
        )
    for mistake, expected in candidates.items():
        scale = max(1.0, np.abs(expected).max())  # the pixel-unit mistake's rays are long
        if np.abs(rays_d - expected).max() < RAY_ATOL * scale:
            return "; " + mistake
    return ""


def check_rays(cam, image_idx, pixels, K, k, c2w_rows, what: str) -> None:
    """The camera's rays of ``pixels`` against the NumPy model of K, k and c2w_rows."""
    rays_o, rays_d = call_forward(cam, image_idx, tensor(pixels))
    expected_o, expected_d = rays_np(K, k, c2w_rows, pixels)
    error_o = np.abs(rays_o - expected_o).max()
    if error_o > RAY_ATOL:
        raise GradingFailure(
            f"{what}: rays_o is up to {error_o:.3g} from the camera centres c2w[:3, 3] "
            "(every ray of a camera without offsets starts at its centre)"
        )
    error = np.linalg.norm(rays_d - expected_d, axis=-1)
    if error.max() > RAY_ATOL:
        j = int(np.argmax(error))
        raise GradingFailure(
            f"{what}: rays_d is {describe(error)} from R (n_u.x, -n_u.y, -1), e.g. pixel "
            f"(u, v) = {np.round(pixels[j], 2).tolist()} gave {np.round(rays_d[j], 4).tolist()}"
            f", expected {np.round(expected_d[j], 4).tolist()}"
            + ray_mistake(rays_d, K, k, c2w_rows, pixels)
        )


@points(3)
def test_camera_starts_as_the_initial_camera():
    H, W, K, c2w, _ = camera_case(120, n_images=3)
    cam = make_camera(H, W, K, c2w, grid_size=4)
    check_residuals_are_zero(cam, 3, 4)
    got = c2w_of(cam, 3)
    if np.abs(got - c2w).max() > 1e-6:
        hint = ""
        rotations = got[:, :3, :3]
        if not np.all(np.isfinite(rotations)) or np.abs(rotations).max() < 1e-6:
            hint = (
                ": with da = 0 the rotation is 0 or NaN, so the residual is not added to "
                "the identity's 6D vector (1, 0, 0, 0, 1, 0)"
            )
        raise GradingFailure(
            "c2w() at construction differs from the c2w given by up to "
            f"{np.nanmax(np.abs(got - c2w)):.3g}{hint}"
        )
    K_now = to_numpy(cam.intrinsics(), "intrinsics()", (3, 3))
    k_now = to_numpy(cam.distortion(), "distortion()", (2,))
    if np.abs(K_now - K).max() > 1e-5 or np.abs(k_now).max() > 0:
        raise GradingFailure(
            "at construction intrinsics() should be the K given and distortion() (0, 0); "
            f"got K = {np.round(K_now, 3).tolist()}, k = {k_now.tolist()}"
        )
    # Every pixel centre of each image, as get_rays of module 9 gives them.
    pixels = pixel_centres(H, W)
    for i in range(3):
        rows = np.repeat(c2w[i : i + 1], len(pixels), axis=0)
        check_rays(cam, i, pixels, K, (0.0, 0.0), rows, f"image {i} at construction")
    # One call over several images, with an index per pixel.
    rng = case_rng(121)
    idx = rng.integers(0, 3, 10)
    pixels = random_pixels(rng, H, W, 10)
    check_rays(cam, torch.as_tensor(idx), pixels, K, (0, 0), c2w[idx], "an index per pixel")


@points(3)
def test_camera_rays_with_radial_distortion():
    H, W, K, c2w, k = camera_case(122, skew=True)
    cam = make_camera(H, W, K, c2w, distortion=k)
    check_residuals_are_zero(cam, 2, 3)
    k_now = to_numpy(cam.distortion(), "distortion()", (2,))
    if np.abs(k_now - np.array(k)).max() > 1e-7:
        raise GradingFailure(
            f"distortion() at construction is {k_now.tolist()}, expected the initial {list(k)}"
        )
    pixels = pixel_centres(H, W)
    for i in range(2):
        rows = np.repeat(c2w[i : i + 1], len(pixels), axis=0)
        what = f"image {i}, {H}x{W}, k = ({k[0]:.3f}, {k[1]:.3f}), skew {K[0, 1]:.2f}"
        check_rays(cam, i, pixels, K, k, rows, what)


@points(2)
def test_camera_intrinsics_and_distortion_residuals():
    H, W, K, c2w, k = camera_case(123)
    cam = make_camera(H, W, K, c2w, distortion=k)
    rng = case_rng(124)
    dK = rng.uniform(-1.0, 1.0, 4)
    dk = rng.uniform(-0.03, 0.03, 2)
    with torch.no_grad():
        residual(cam, "intrinsics_residual").copy_(tensor(dK))
        residual(cam, "distortion_residual").copy_(tensor(dk))
    K_new = K.copy()
    K_new[0, 0] += dK[0]
    K_new[1, 1] += dK[1]
    K_new[0, 2] += dK[2]
    K_new[1, 2] += dK[3]
    got = to_numpy(cam.intrinsics(), "intrinsics()", (3, 3))
    if np.abs(got - K_new).max() > 1e-5:
        raise GradingFailure(
            f"with intrinsics_residual = (dfx, dfy, dcx, dcy) = {np.round(dK, 3).tolist()}, "
            f"intrinsics() is {np.round(got, 3).tolist()}, expected K0 + dK = "
            f"{np.round(K_new, 3).tolist()}"
        )
    k_new = np.array(k) + dk
    got_k = to_numpy(cam.distortion(), "distortion()", (2,))
    if np.abs(got_k - k_new).max() > 1e-6:
        raise GradingFailure(
            f"with distortion_residual = {np.round(dk, 4).tolist()}, distortion() is "
            f"{got_k.tolist()}, expected k0 + dk = {k_new.tolist()}"
        )
    idx = rng.integers(0, 2, 30)
    pixels = random_pixels(rng, H, W, 30)
    check_rays(cam, torch.as_tensor(idx), pixels, K_new, k_new, c2w[idx], "K0 + dK and k0 + dk")


@points(2)
def test_camera_pose_residuals_keep_c2w_rigid():
    # The docstring does not fix the side on which the rotation residual acts (R0 R(da) or
    # R(da) R0): either is accepted, and forward must use the c2w it reports.
    H, W, K, c2w, _ = camera_case(125, n_images=3)
    cam = make_camera(H, W, K, c2w)
    rng = case_rng(126)
    da = rng.normal(0.0, 0.1, (3, 6))
    dt = rng.normal(0.0, 0.2, (3, 3))
    with torch.no_grad():
        residual(cam, "rotation_residual").copy_(tensor(da))
        residual(cam, "translation_residual").copy_(tensor(dt))
    got = c2w_of(cam, 3)
    R = got[:, :3, :3]
    delta = gram_schmidt(np.array([1.0, 0, 0, 0, 1, 0]) + da)
    either = [c2w[:, :3, :3] @ delta, delta @ c2w[:, :3, :3]]
    if not any(np.abs(R - side).max() < 1e-5 for side in either):
        orthonormal = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max() < 1e-5
        raise GradingFailure(
            "with rotation residuals da, the rotation of c2w() is neither R0 R(a_I + da) nor "
            "R(a_I + da) R0, R(.) the 6D rotation and a_I = (1, 0, 0, 0, 1, 0)"
            + ("" if orthonormal else " (it is not even orthonormal)")
        )
    t_expected = c2w[:, :3, 3] + dt
    if np.abs(got[:, :3, 3] - t_expected).max() > 1e-5:
        raise GradingFailure(
            "with translation residuals dt, the translation of c2w() is not t0 + dt "
            f"(off by up to {np.abs(got[:, :3, 3] - t_expected).max():.3g})"
        )
    if np.abs(got[:, 3] - [0, 0, 0, 1]).max() > 0:
        raise GradingFailure("the last row of c2w() should be (0, 0, 0, 1)")
    picked = to_numpy(cam.c2w(torch.tensor([2, 0])), "c2w(tensor([2, 0]))", (2, 4, 4))
    if np.abs(picked - got[[2, 0]]).max() > 1e-6:
        raise GradingFailure("c2w(tensor([2, 0])) is not rows 2 and 0 of c2w()")
    idx = rng.integers(0, 3, 20)
    pixels = random_pixels(rng, H, W, 20)
    check_rays(cam, torch.as_tensor(idx), pixels, K, (0, 0), got[idx], "with pose residuals")


# --- project --------------------------------------------------------------------------------


@points(3)
def test_project_of_the_initial_camera():
    # Points on the rays of random pixels, built here with NumPy: project must give those
    # pixels back (through the inverse distortion); points behind the camera give NaN.
    H, W, K, c2w, k = camera_case(130, skew=True)
    cam = make_camera(H, W, K, c2w, distortion=k)
    rng = case_rng(131)
    idx = rng.integers(0, 2, 40)
    pixels = random_pixels(rng, H, W, 40)
    o, d = rays_np(K, k, c2w[idx], pixels)
    X = o + rng.uniform(0.5, 4.0, (40, 1)) * d
    got = call_project(cam, X, torch.as_tensor(idx))
    error = np.linalg.norm(got - pixels, axis=-1)
    if not np.all(error < PIXEL_ATOL):
        hint = ""
        alternatives = {
            "project's pixels are those of n = undistort_normalized(n_u): from the ray to "
            "the pixel, project inverts the distortion with distort_normalized": project_np(
                K, k, c2w[idx], X, inverse=undistort_np
            ),
            "the camera-frame y has the wrong sign: OpenGL's +y is up while v grows "
            "downwards, so d_c = (n_u.x, -n_u.y, -1)": project_np(K, k, c2w[idx], X, y_sign=1.0),
        }
        for mistake, expected in alternatives.items():
            if np.all(np.isfinite(got)) and np.abs(got - expected).max() < PIXEL_ATOL:
                hint = "; " + mistake
        raise GradingFailure(
            f"points on the rays of 40 pixels (k = ({k[0]:.3f}, {k[1]:.3f})) project "
            f"{describe(error)} px from those pixels{hint}"
        )
    behind = o - rng.uniform(0.5, 4.0, (40, 1)) * d
    got = call_project(cam, behind, torch.as_tensor(idx))
    if not np.all(np.isnan(got)):
        raise GradingFailure(
            f"{int(np.sum(~np.isnan(got[:, 0])))} of 40 points behind the camera got pixels; "
            "project returns NaN for points at or behind the camera"
        )


@points(3)
def test_project_undoes_forward_with_residuals_and_ray_offsets():
    H, W, K, c2w, k = camera_case(132, n_images=3)
    cam = make_camera(H, W, K, c2w, distortion=k, grid_size=4)
    rng = case_rng(133)
    set_residuals(cam, rng)
    idx = torch.as_tensor(rng.integers(0, 3, 40))
    pixels = random_pixels(rng, H, W, 40)
    rays_o, rays_d = call_forward(cam, idx, tensor(pixels))
    X = rays_o + rng.uniform(0.5, 4.0, (40, 1)) * rays_d
    got = call_project(cam, X, idx)
    error = np.linalg.norm(got - pixels, axis=-1)
    # The reference's fixed point on the offsets lands within 1e-5 px in float32.
    if not np.all(error < PIXEL_ATOL):
        raise GradingFailure(
            "with small non-zero residuals in every group (ray offsets too), points on "
            f"forward's rays of 40 pixels project {describe(error)} px from those pixels: "
            "project must undo forward with the same K, distortion, offsets and pose"
        )


# --- Gradients ------------------------------------------------------------------------------


def gradient_case(seed: int, dtype=torch.float32, M: int = 12):
    H, W, K, c2w, k = camera_case(seed)
    cam = make_camera(H, W, K, c2w, distortion=k)
    rng = case_rng(seed + 1)
    set_residuals(cam, rng)
    cam = cam.to(dtype)
    idx = torch.as_tensor(rng.integers(0, 2, M))
    pixels = torch.as_tensor(random_pixels(rng, H, W, M), dtype=dtype)
    return cam, idx, pixels, rng


def parameter_groups(cam) -> dict:
    groups = cam.parameter_groups()
    for name, (group, _) in RESIDUALS.items():
        residual(cam, name)
        if not any(p is getattr(cam, name) for p in groups.get(group, ())):
            raise GradingFailure(f"parameter_groups()[{group!r}] does not hold {name}")
    return {name: getattr(cam, name) for name in RESIDUALS}


@points(2)
def test_gradients_reach_every_parameter_group():
    cam, idx, pixels, rng = gradient_case(140)
    tensors = parameter_groups(cam)
    rays_o, rays_d = cam(idx, pixels)
    with torch.no_grad():
        X = rays_o + 2.0 * rays_d
    weights = [torch.as_tensor(rng.normal(size=s), dtype=torch.float32) for s in ((12, 6), (12, 2))]
    losses = {
        "forward's rays": lambda: (torch.cat(cam(idx, pixels), -1) * weights[0]).sum(),
        "project's pixels": lambda: (cam.project(X, idx) * weights[1]).sum(),
    }
    for what, loss_of in losses.items():
        cam.zero_grad(set_to_none=True)
        loss = loss_of()
        if not isinstance(loss, torch.Tensor) or not loss.requires_grad:
            raise GradingFailure(
                f"{what} are not in the autograd graph of the camera's parameters: build "
                "them with torch operations (no .detach(), .item() or torch.tensor(...) of "
                "the parameters)"
            )
        loss.backward()
        for name, p in tensors.items():
            if p.grad is None or not bool(torch.any(p.grad != 0)):
                raise GradingFailure(
                    f"no gradient reaches {name} ({RESIDUALS[name][0]}) through {what}: "
                    "every camera parameter must enter the computation with torch operations"
                )


class _Project(nn.Module):
    """``camera.project`` as a module's forward, for torch.func.functional_call."""

    def __init__(self, cam):
        super().__init__()
        self.camera = cam

    def forward(self, X, idx):
        return self.camera.project(X, idx)


@points(3)
def test_gradients_match_finite_differences():
    # gradcheck in float64 on a camera with small random residuals: the analytic gradient
    # of forward and of project against central differences, parameter by parameter.
    cam, idx, pixels, _ = gradient_case(142, dtype=torch.float64, M=4)
    tensors = parameter_groups(cam)
    with torch.no_grad():
        rays_o, rays_d = cam(idx, pixels)
        X = rays_o + 2.0 * rays_d
    wrapper = _Project(cam)
    fixed = {name: p.detach() for name, p in tensors.items()}

    names = tuple(tensors)

    def rays(*values):
        out = torch.func.functional_call(cam, dict(zip(names, values, strict=True)), (idx, pixels))
        return torch.cat(tuple(out), -1)

    def projected(*values):
        params = {f"camera.{k}": v for k, v in zip(names, values, strict=True)}
        return torch.func.functional_call(wrapper, params, (X, idx))

    for what, function in (("forward's rays", rays), ("project's pixels", projected)):
        if gradcheck(function, *fixed.values()):
            continue
        for name in names:  # which parameter: the others held fixed

            def partial(value, name=name, function=function):
                return function(*(value if k == name else fixed[k] for k in names))

            if not gradcheck(partial, fixed[name]):
                raise GradingFailure(
                    f"the gradient of {what} with respect to {name} disagrees with finite "
                    "differences (torch.autograd.gradcheck on camera.double()): an operation "
                    "that torch cannot differentiate, or a value used after .detach()?"
                )
        raise GradingFailure(
            f"the gradient of {what} disagrees with finite differences (torch.autograd."
            "gradcheck on camera.double())"
        )


def gradcheck(function, *values) -> bool:
    inputs = tuple(v.detach().clone().requires_grad_(True) for v in values)
    try:
        return torch.autograd.gradcheck(function, inputs, raise_exception=False, fast_mode=True)
    except RuntimeError as error:  # e.g. an output that does not depend on the inputs
        raise GradingFailure(
            f"torch.autograd.gradcheck of the camera failed: {str(error).splitlines()[0]}"
        ) from None


# --- Bad input ------------------------------------------------------------------------------


@points(1)
def test_camera_bad_input():
    f = camera.rotation_6d_to_matrix
    expect_value_error(f, torch.zeros(4, 5), case="a of shape (4, 5)")
    expect_value_error(f, torch.full((2, 6), float("nan")), case="a NaN in a")
    g = camera.undistort_normalized
    expect_value_error(g, torch.zeros(5, 3), torch.zeros(2), case="n of shape (5, 3)")
    expect_value_error(g, torch.zeros(5, 2), torch.zeros(3), case="k of shape (3,)")
    bad = torch.zeros(5, 2)
    bad[1, 0] = float("nan")
    expect_value_error(camera.distort_normalized, bad, torch.zeros(2), case="a NaN in n_u")
    H, W, K, c2w, _ = camera_case(150)
    cam = make_camera(H, W, K, c2w)
    pixels = torch.ones(4, 2)
    forward = cam.forward
    expect_value_error(forward, 0, torch.ones(4, 3), case="pixels of shape (4, 3)")
    expect_value_error(forward, 2, pixels, case="image_idx = 2 for 2 images")
    expect_value_error(forward, torch.tensor([0, 1, 0]), pixels, case="3 indices for 4 pixels")
    expect_value_error(cam.project, torch.ones(4, 2), 0, case="points of shape (4, 2)")
