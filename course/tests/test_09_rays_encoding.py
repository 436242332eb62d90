"""Module 9: rays and positional encoding.

Tests for course/nerf/rays.py and course/nerf/encoding.py against closed forms: every
pixel's ray must pass through the back-projection of its centre in the OpenGL camera
(projected back with the grader's own formula), with camera-frame z = -1; the encoding
must equal the formula of its docstring (docs/conventions.md) term by term; and the bad
inputs.
"""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from course.grader import GradingFailure, exercise, expect_value_error
from data_synthetic.scenes import case_rng

from .common import describe, tensor, to_numpy

rays = exercise("nerf.rays")
encoding = exercise("nerf.encoding")
points = pytest.mark.points


# --- get_rays -------------------------------------------------------------------------


def camera_case(seed: int, skew: bool = False):
    """(H, W, K, c2w) of a random small camera: K and c2w as float64 arrays."""
    rng = case_rng(seed)
    H, W = int(rng.integers(4, 8)), int(rng.integers(8, 12))  # H != W: rows and columns differ
    f = W * rng.uniform(0.8, 1.6)
    K = np.array(
        [
            [f * rng.uniform(0.9, 1.1), rng.uniform(-2.0, 2.0) if skew else 0.0, W / 2],
            [0.0, f * rng.uniform(0.9, 1.1), H / 2],
            [0.0, 0.0, 1.0],
        ]
    )
    K[:2, 2] += rng.uniform(-1.0, 1.0, 2)
    c2w = np.eye(4)
    c2w[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    c2w[:3, 3] = rng.uniform(-3.0, 3.0, 3)
    return H, W, K, c2w


def call_get_rays(H, W, K, c2w):
    result = rays.get_rays(H, W, tensor(K), tensor(c2w))
    if not isinstance(result, tuple | list) or len(result) != 2:
        raise GradingFailure("get_rays should return a pair (rays_o, rays_d)")
    return result


def camera_directions(H, W, K, offset=0.5, opencv=False) -> np.ndarray:
    """(H, W, 3) camera-frame directions through (i + offset, j + offset) of every pixel."""
    u, v = np.meshgrid(np.arange(W) + offset, np.arange(H) + offset, indexing="xy")
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    if opencv:
        return np.stack([x, y, np.ones_like(x)], axis=-1)
    return np.stack([x, -y, -np.ones_like(x)], axis=-1)


def opengl_to_pixel(p_camera: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 2) pixel coordinates (u, v) of camera-frame points of the OpenGL camera."""
    depth = -p_camera[..., 2]
    x, y = p_camera[..., 0] / depth, -p_camera[..., 1] / depth
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ray_mistake(rays_d: np.ndarray, H, W, K, c2w) -> str:
    """'; <the mistake>' when the directions are those of a known mistake, else ''."""
    R = c2w[:3, :3]
    candidates = {
        "the ray passes through the pixel corner (i, j) instead of its centre "
        "(i + 0.5, j + 0.5)": camera_directions(H, W, K, offset=0.0) @ R.T,
        "this is the OpenCV camera (+z forward, y down); NeRF's OpenGL camera looks down -z "
        "with +y up": camera_directions(H, W, K, opencv=True) @ R.T,
        "the rotation applied transposed: the world direction is c2w[:3, :3] @ v, "
        "not its transpose": camera_directions(H, W, K) @ R,
    }
    for mistake, expected in candidates.items():
        if np.allclose(unit(rays_d), unit(expected), atol=1e-5):
            return "; " + mistake
    return ""


@points(1)
def test_get_rays_shapes_and_origins():
    for seed in (0, 1):
        H, W, K, c2w = camera_case(seed)
        rays_o, rays_d = call_get_rays(H, W, K, c2w)
        shape = tuple(getattr(rays_o, "shape", np.shape(rays_o)))
        if shape != (H, W, 3):
            hint = ""
            if shape in ((3,), (1, 1, 3), (1, 3)):
                hint = ": broadcast the camera centre to every pixel (one origin per ray)"
            raise GradingFailure(
                f"rays_o has shape {shape}, expected (H, W, 3) = {(H, W, 3)}{hint}"
            )
        rays_o = to_numpy(rays_o, "rays_o", (H, W, 3))
        to_numpy(rays_d, "rays_d", (H, W, 3))
        error = np.abs(rays_o - c2w[:3, 3]).max()
        if error > 1e-5:
            raise GradingFailure(
                f"rays_o differs from the camera centre c2w[:3, 3] by up to {error:.3g} "
                f"(H={H}, W={W}); every ray starts at the camera centre"
            )
        # A (3, 4) camera-to-world matrix is the same camera.
        _, rays_d_34 = call_get_rays(H, W, K, c2w[:3])
        if not np.allclose(
            to_numpy(rays_d_34, "rays_d", (H, W, 3)), to_numpy(rays_d, "", (H, W, 3))
        ):
            raise GradingFailure("c2w of shape (3, 4) gave other rays than the same (4, 4) matrix")


@points(2)
@pytest.mark.parametrize("seed", [2, 3, 4])
def test_get_rays_pass_through_the_pixel_centres(seed):
    # o + d projected back with the OpenGL camera must land on the pixel's centre. float32
    # directions are exact to ~1e-7 relative, i.e. well below 1e-3 px for these focals.
    H, W, K, c2w = camera_case(seed)
    rays_o, rays_d = call_get_rays(H, W, K, c2w)
    rays_d = to_numpy(rays_d, "rays_d", (H, W, 3))
    p_camera = rays_d @ c2w[:3, :3]  # R^T d: the camera-frame direction of o + d - o
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5, indexing="xy")
    centres = np.stack([u, v], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = opengl_to_pixel(p_camera, K)
    error = np.linalg.norm(pixels - centres, axis=-1)
    if not np.all(p_camera[..., 2] < 0) or not np.all(error < 1e-3):
        where = ""
        if np.all(np.isfinite(error)):
            j, i = np.unravel_index(np.argmax(error), error.shape)
            where = f", e.g. pixel (i={i}, j={j}) lands at {np.round(pixels[j, i], 3)}"
        raise GradingFailure(
            f"{H}x{W} image: o + d projected back through K lands {describe(error)} px from "
            f"the pixel centres (i + 0.5, j + 0.5){where}" + ray_mistake(rays_d, H, W, K, c2w)
        )


@points(2)
def test_get_rays_directions_have_camera_z_minus_one():
    for seed in (5, 6):
        H, W, K, c2w = camera_case(seed)
        _, rays_d = call_get_rays(H, W, K, c2w)
        rays_d = to_numpy(rays_d, "rays_d", (H, W, 3))
        z = (rays_d @ c2w[:3, :3])[..., 2]  # camera-frame z of every direction
        if np.allclose(z, -1.0, atol=1e-5):
            continue
        norms = np.linalg.norm(rays_d, axis=-1)
        if np.allclose(norms, 1.0, atol=1e-5):
            hint = (
                "rays_d is normalised (unit length); keep the camera-frame z = -1 so that t "
                "is the depth along the viewing axis"
            )
        else:
            hint = "expected -1 at every pixel" + ray_mistake(rays_d, H, W, K, c2w)
        raise GradingFailure(f"the camera-frame z of rays_d (R^T d) is {describe(z)}: {hint}")


@points(1)
def test_get_rays_with_a_skewed_K():
    # K[0, 1] = s != 0: x = (u - cx - s y) / fx, as in the docstring.
    H, W, K, c2w = camera_case(7, skew=True)
    _, rays_d = call_get_rays(H, W, K, c2w)
    rays_d = to_numpy(rays_d, "rays_d", (H, W, 3))
    expected = camera_directions(H, W, K) @ c2w[:3, :3].T
    error = np.abs(rays_d - expected).max()
    if error > 1e-5:
        raise GradingFailure(
            f"with skew K[0, 1] = {K[0, 1]:.3f} rays_d is off by up to {error:.3g}: the skew "
            "enters x = (u - cx - s y) / fx"
        )


@points(1)
def test_get_rays_bad_input():
    H, W, K, c2w = camera_case(8)
    f = rays.get_rays
    expect_value_error(f, H, W, tensor(K), tensor(c2w[:3, :3]), case="c2w of shape (3, 3)")
    expect_value_error(f, H, W, tensor(K[:2]), tensor(c2w), case="K of shape (2, 3)")
    expect_value_error(f, 0, W, tensor(K), tensor(c2w), case="H = 0")
    bad = c2w.copy()
    bad[0, 3] = np.nan
    expect_value_error(f, H, W, tensor(K), tensor(bad), case="a NaN in c2w")


# --- positional_encoding ----------------------------------------------------------------


def expected_encoding(x: np.ndarray, L: int, include_input=True, freqs=None, layout="documented"):
    """gamma(x) in float64 with the documented layout (or a mistaken one).

    ``freqs`` defaults to 2^0 pi ... 2^(L-1) pi. ``layout``: "documented" (each term over all D
    coordinates, sin and cos of a frequency together), "sines-first" (all sines, then all
    cosines), "per-coordinate" (sin and cos of each coordinate side by side).
    """
    freqs = np.pi * 2.0 ** np.arange(L) if freqs is None else np.asarray(freqs)
    phases = np.einsum("...d,l->...ld", x, freqs)  # (..., L, D)
    s, c = np.sin(phases), np.cos(phases)
    if layout == "documented":
        terms = np.stack([s, c], axis=-2)  # (..., L, 2, D)
    elif layout == "sines-first":
        terms = np.stack([s, c], axis=-3)  # (..., 2, L, D)
    else:
        terms = np.stack([s, c], axis=-1)  # (..., L, D, 2)
    encoded = terms.reshape(*x.shape[:-1], -1)
    return np.concatenate([x, encoded], axis=-1) if include_input else encoded


def encode(x: np.ndarray, L: int, include_input=True, **kwargs) -> np.ndarray:
    D = x.shape[-1]
    size = D * (2 * L + (1 if include_input else 0))
    result = encoding.positional_encoding(tensor(x), L, include_input=include_input, **kwargs)
    shape = tuple(getattr(result, "shape", np.shape(result)))
    if shape != (*x.shape[:-1], size):
        hint = ""
        if include_input and shape == (*x.shape[:-1], size - D):
            hint = ": the input x itself is left out (include_input=True puts x first)"
        raise GradingFailure(
            f"positional_encoding of x {x.shape} with num_freqs={L}, include_input="
            f"{include_input} has shape {shape}, expected {(*x.shape[:-1], size)} "
            f"(D (2 L + 1) = {size} values per point with the input, 2 L D without){hint}"
        )
    return to_numpy(result, "gamma(x)", (*x.shape[:-1], size))


# float32: an angle 2^(L-1) pi x with |x| <= 1 and L = 4 is ~25, rounded to ~2e-6.
ENCODING_ATOL = 2e-5


def encoding_mistake(got: np.ndarray, x: np.ndarray, L: int) -> str:
    D = x.shape[-1]
    alternatives = {
        "all the sines come before all the cosines; the docstring interleaves them: "
        "sin(2^0 pi x), cos(2^0 pi x), sin(2^1 pi x), ...": expected_encoding(
            x, L, layout="sines-first"
        ),
        "each term must hold all D coordinates (x0, x1, x2, sin(pi x0), sin(pi x1), "
        "sin(pi x2), cos(pi x0), ...), not sin and cos of one coordinate side by side": (
            expected_encoding(x, L, layout="per-coordinate")
        ),
        "the factor pi is missing from the frequencies (2^k pi x)": expected_encoding(
            x, L, freqs=2.0 ** np.arange(L)
        ),
        "the frequencies run 2^1 pi ... 2^L pi; they start at 2^0 pi and end at "
        "2^(L-1) pi": expected_encoding(x, L, freqs=np.pi * 2.0 ** np.arange(1, L + 1)),
    }
    for mistake, expected in alternatives.items():
        if np.allclose(got, expected, atol=ENCODING_ATOL):
            return ": " + mistake
    if not np.allclose(got[..., :D], x, atol=1e-6):
        return ": the output should start with x itself"
    return ""


@points(1)
def test_positional_encoding_shape():
    rng = case_rng(10)
    for shape, L in (((4, 5, 3), 3), ((7, 2), 2), ((6, 1), 5)):
        x = rng.uniform(-1.0, 1.0, shape)
        encode(x, L)
        encode(x, L, include_input=False)
    if encoding.encoded_size(3, 10) != 63 or encoding.encoded_size(3, 4, False) != 24:
        raise GradingFailure("encoded_size(3, 10) should be 63 and encoded_size(3, 4, False) 24")


@points(2)
@pytest.mark.parametrize("seed", [11, 12])
def test_positional_encoding_values(seed):
    rng = case_rng(seed)
    L = 4
    x = rng.uniform(-1.0, 1.0, (2, 5, 3))
    got = encode(x, L)
    expected = expected_encoding(x, L)
    error = np.abs(got - expected)
    if error.max() > ENCODING_ATOL:
        k = int(np.argmax(error.max(axis=(0, 1))))
        raise GradingFailure(
            f"gamma(x) for x of shape (2, 5, 3), num_freqs=4 differs from [x, sin(2^0 pi x), "
            f"cos(2^0 pi x), ..., cos(2^3 pi x)] by up to {error.max():.3g}, first at output "
            f"index {k}" + encoding_mistake(got, x, L)
        )


@points(1)
def test_positional_encoding_without_the_input_and_with_no_frequencies():
    x = case_rng(13).uniform(-2.0, 2.0, (6, 3))
    got = encode(x, 3, include_input=False)
    if not np.allclose(got, expected_encoding(x, 3, include_input=False), atol=ENCODING_ATOL):
        raise GradingFailure(
            "include_input=False should give [sin(2^0 pi x), cos(2^0 pi x), ...] alone, "
            "the same terms as with the input, without x in front"
        )
    if not np.allclose(encode(x, 0), x, atol=1e-6):
        raise GradingFailure("num_freqs=0 with include_input=True should give x itself")


@points(1)
def test_positional_encoding_is_differentiable():
    x_np = case_rng(14).uniform(-1.0, 1.0, (5, 3))
    x = tensor(x_np).requires_grad_(True)
    out = encoding.positional_encoding(x, 3)
    if not isinstance(out, torch.Tensor) or not out.requires_grad:
        raise GradingFailure(
            "positional_encoding's output is not in the autograd graph of x: build it with "
            "torch operations (no .detach(), .numpy() or torch.tensor(...) of the values)"
        )
    out.sum().backward()
    freqs = np.pi * 2.0 ** np.arange(3)
    angles = x_np[..., None] * freqs
    expected = 1.0 + np.sum(freqs * (np.cos(angles) - np.sin(angles)), axis=-1)
    grad = to_numpy(x.grad, "x.grad", (5, 3)) if x.grad is not None else None
    if grad is None or not np.allclose(grad, expected, atol=1e-4):
        raise GradingFailure(
            "d sum(gamma(x)) / dx is not 1 + sum_k 2^k pi (cos(2^k pi x) - sin(2^k pi x))"
        )


@points(1)
def test_positional_encoding_bad_input():
    f = encoding.positional_encoding
    expect_value_error(f, torch.zeros(4, 3), -1, case="num_freqs = -1")
    expect_value_error(f, torch.tensor(0.5), 2, case="a 0-d x (no last axis)")
    expect_value_error(f, torch.zeros(4, 0), 2, case="x of shape (4, 0)")
    expect_value_error(f, torch.zeros(4, 3), 0, include_input=False, case="nothing to encode")
