"""Module 10: sampling along rays and volume rendering.

Tests for course/nerf/rendering.py: stratified samples (strata centres, inside [near,
far], offsets uniform and independent by a Kolmogorov-Smirnov test and correlations with
tolerances from the sample size, reproducible with a generator), volume rendering against
closed forms (empty space, an opaque wall, a constant-density slab, the quadrature in
float64, the white background, its gradient), inverse-transform sampling against a known
piecewise-constant distribution, and the bad inputs.
"""

import numpy as np
import pytest
import torch
from scipy.stats import kstest

from course.grader import GradingFailure, exercise, expect_value_error
from data_synthetic.scenes import case_rng

from .common import describe, tensor, to_numpy

rendering = exercise("nerf.rendering")
points = pytest.mark.points

# The two-sided KS critical value at level 1e-4 is sqrt(-ln(1e-4 / 2) / 2) / sqrt(n), about
# 2.23 / sqrt(n); a correct sampler fails one such test in 10,000 hidden cases.
KS_LEVEL = 1e-4
# A correlation of n independent pairs is about N(0, 1/n); 4.5 / sqrt(n) is passed by a
# correct sampler with probability 1 - 7e-6.
CORRELATION_SIGMAS = 4.5


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(case_rng(seed).integers(2**31)))


# --- sample_along_rays ------------------------------------------------------------------


def sample(near, far, n_rays, n_samples, perturb, gen=None) -> np.ndarray:
    t = rendering.sample_along_rays(near, far, n_rays, n_samples, perturb, generator=gen)
    return to_numpy(t, "t", (n_rays, n_samples))


def offsets_of(t: np.ndarray, near, far) -> np.ndarray:
    """u_i = (t_i - near) S / (far - near) - i: the offset of each sample in its stratum."""
    S = t.shape[1]
    near = np.reshape(near, (-1, 1))
    far = np.reshape(far, (-1, 1))
    return (t - near) * S / (far - near) - np.arange(S)


@points(2)
def test_sample_along_rays_without_perturb_gives_the_strata_centres():
    t = sample(2.0, 6.0, 3, 8, False)
    expected = 2.0 + (np.arange(8) + 0.5) * 4.0 / 8
    error = np.abs(t - expected).max()
    if error > 1e-5:
        raise GradingFailure(
            f"near=2, far=6, 8 samples, perturb=False: t[0] = {np.round(t[0], 4)}, expected "
            f"the strata centres near + (i + 0.5) (far - near) / S = {expected}"
        )


@points(2)
def test_sample_along_rays_inside_and_sorted():
    near, far = 2.0, 6.0
    t = sample(near, far, 64, 16, True, generator(20))
    if t.min() < near - 1e-5 or t.max() > far + 1e-5:
        raise GradingFailure(
            f"with perturb=True some samples lie outside [near, far] = [2, 6]: t ranges over "
            f"[{t.min():.4g}, {t.max():.4g}]"
        )
    if np.any(np.diff(t, axis=1) < 0):
        raise GradingFailure(
            "with perturb=True t is not sorted along each ray: one sample per stratum, in "
            "order, t_i = near + (i + u_i) (far - near) / S"
        )


@points(2)
def test_sample_along_rays_offsets_are_uniform():
    near, far, R, S = 1.0, 5.0, 200, 16
    u = offsets_of(sample(near, far, R, S, True, generator(21)), near, far)
    if u.min() < -1e-4 or u.max() > 1 + 1e-4:
        raise GradingFailure(
            f"sample i should lie in stratum i (offset u_i in [0, 1)); the offsets range over "
            f"[{u.min():.3g}, {u.max():.3g}]"
        )
    result = kstest(u.ravel(), "uniform")
    if result.pvalue < KS_LEVEL:
        raise GradingFailure(
            f"the offsets u_i of {R} rays x {S} strata are not uniform on [0, 1): "
            f"Kolmogorov-Smirnov distance {result.statistic:.3f} (p = {result.pvalue:.2g}), "
            f"expected below {np.sqrt(-np.log(KS_LEVEL / 2) / 2) / np.sqrt(u.size):.3f}"
        )


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@points(2)
def test_sample_along_rays_offsets_are_independent():
    near, far, R, S = 2.0, 6.0, 200, 16
    u = offsets_of(sample(near, far, R, S, True, generator(22)), near, far)
    if np.abs(u - u[:1]).max() < 1e-4:
        raise GradingFailure(
            "every ray got the same offsets u_i: the same offsets on every ray make the "
            "samples of all pixels identical; draw an (n_rays, n_samples) tensor of offsets"
        )
    if np.abs(u - u[:, :1]).max() < 1e-4:
        raise GradingFailure(
            "one offset for all the strata of a ray: each stratum needs its own, independent offset"
        )
    checks = {
        "adjacent strata of a ray": (u[:, :-1], u[:, 1:]),
        "neighbouring rays in a stratum": (u[:-1], u[1:]),
    }
    for what, (a, b) in checks.items():
        r = correlation(a.ravel(), b.ravel())
        limit = CORRELATION_SIGMAS / np.sqrt(a.size)
        if abs(r) > limit:
            raise GradingFailure(
                f"the offsets of {what} are correlated (r = {r:.3f} over {a.size} pairs, "
                f"expected |r| < {limit:.3f}): draw every offset independently"
            )


@points(1)
def test_sample_along_rays_with_one_interval_per_ray():
    rng = case_rng(23)
    R, S = 5, 6
    near = rng.uniform(0.0, 2.0, R)
    far = near + rng.uniform(0.5, 4.0, R)
    t = sample(tensor(near), tensor(far), R, S, False)
    expected = near[:, None] + (np.arange(S) + 0.5) * (far - near)[:, None] / S
    if np.abs(t - expected).max() > 1e-5:
        raise GradingFailure(
            "with near and far tensors of shape (n_rays,), perturb=False should give each "
            "ray's own strata centres near_r + (i + 0.5) (far_r - near_r) / S"
        )
    u = offsets_of(sample(tensor(near), tensor(far), R, S, True, generator(24)), near, far)
    if u.min() < -1e-4 or u.max() > 1 + 1e-4:
        raise GradingFailure(
            "with one interval per ray and perturb=True, a sample left its ray's stratum "
            f"(offsets range over [{u.min():.3g}, {u.max():.3g}], expected [0, 1))"
        )


@points(1)
def test_sample_along_rays_generator_makes_draws_reproducible():
    seed = int(case_rng(25).integers(2**31))
    with torch.random.fork_rng():
        torch.manual_seed(1)
        a = sample(2.0, 6.0, 4, 8, True, torch.Generator().manual_seed(seed))
        torch.manual_seed(2)
        b = sample(2.0, 6.0, 4, 8, True, torch.Generator().manual_seed(seed))
        c = sample(2.0, 6.0, 4, 8, True, torch.Generator().manual_seed(seed + 1))
    if not np.array_equal(a, b):
        raise GradingFailure(
            "two generators seeded alike gave different samples: the generator is not used "
            "(pass generator=generator to torch.rand)"
        )
    if np.array_equal(a, c):
        raise GradingFailure("generators seeded differently gave the same samples")


@points(1)
def test_sample_along_rays_bad_input():
    f = rendering.sample_along_rays
    expect_value_error(f, 6.0, 2.0, 4, 8, False, case="near = 6 > far = 2")
    expect_value_error(f, 2.0, 6.0, 4, 0, False, case="n_samples = 0")
    expect_value_error(f, torch.ones(3), 6.0, 4, 8, False, case="near of shape (3,) for 4 rays")


# --- volume_render ----------------------------------------------------------------------


def render_np(rgb, sigma, t, rays_d, white_background=False) -> dict:
    """The quadrature of the module's docstring, in float64."""
    norms = np.linalg.norm(rays_d, axis=-1, keepdims=True)
    delta = np.concatenate([np.diff(t, axis=1), np.full_like(t[:, :1], 1e10)], axis=1) * norms
    optical_depth = sigma * delta
    before = np.concatenate([np.zeros_like(t[:, :1]), np.cumsum(optical_depth, 1)[:, :-1]], 1)
    weights = np.exp(-before) * (1.0 - np.exp(-optical_depth))
    acc = weights.sum(axis=1)
    color = (weights[..., None] * rgb).sum(axis=1)
    if white_background:
        color = color + (1.0 - acc)[:, None]
    return {"rgb": color, "depth": (weights * t).sum(axis=1), "acc": acc, "weights": weights}


def render(rgb, sigma, t, rays_d, white_background=False) -> dict:
    R, S = np.shape(sigma)
    out = rendering.volume_render(
        tensor(rgb), tensor(sigma), tensor(t), tensor(rays_d), white_background=white_background
    )
    if not isinstance(out, dict):
        raise GradingFailure(f"volume_render should return a dict, got {type(out).__name__}")
    shapes = {"rgb": (R, 3), "depth": (R,), "acc": (R,), "weights": (R, S)}
    missing = sorted(set(shapes) - set(out))
    if missing:
        raise GradingFailure(f"volume_render's dict has no {missing} (keys: {sorted(out)})")
    return {key: to_numpy(out[key], key, shape) for key, shape in shapes.items()}


def random_case(seed: int, R=6, S=12):
    rng = case_rng(seed)
    t = np.sort(rng.uniform(2.0, 6.0, (R, S)), axis=1)
    sigma = rng.uniform(0.0, 3.0, (R, S))
    rgb = rng.uniform(0.0, 1.0, (R, S, 3))
    rays_d = rng.normal(size=(R, 3))
    rays_d *= rng.uniform(0.5, 2.0, (R, 1)) / np.linalg.norm(rays_d, axis=1, keepdims=True)
    return rgb, sigma, t, rays_d


def weights_mistake(got: np.ndarray, rgb, sigma, t, rays_d) -> str:
    """'; <the mistake>' when the weights are those of a known mistake, else ''."""
    norms = np.linalg.norm(rays_d, axis=-1, keepdims=True)
    delta = np.concatenate([np.diff(t, axis=1), np.full_like(t[:, :1], 1e10)], axis=1)
    inclusive = np.exp(-np.cumsum(sigma * delta * norms, 1)) * (1 - np.exp(-sigma * delta * norms))
    if np.allclose(got, inclusive, atol=1e-5):
        return (
            "; the transmittance includes the current sample: T_i = exp(-sum_{j<i} sigma_j "
            "delta_j) runs over the samples before i only"
        )
    if np.allclose(got, render_np(rgb, sigma, t, rays_d / norms)["weights"], atol=1e-5):
        return "; delta is not scaled by |d|: a step dt along the ray covers dt |d|"
    expected = render_np(rgb, sigma, t, rays_d)["weights"]
    if np.allclose(got[:, :-1], expected[:, :-1], atol=1e-5):
        return (
            "; only the last sample's weight is wrong: the last delta must be 1e10 (the ray "
            "ends opaque)"
        )
    return ""


@points(1)
def test_volume_render_empty_space():
    rgb, _, t, rays_d = random_case(30, R=4, S=8)
    sigma = np.zeros_like(t)
    for white in (False, True):
        out = render(rgb, sigma, t, rays_d, white_background=white)
        if np.abs(out["weights"]).max() > 1e-7 or np.abs(out["acc"]).max() > 1e-7:
            raise GradingFailure(
                f"sigma = 0 everywhere: the weights and acc should be 0, got weights "
                f"{describe(out['weights'])}, acc {describe(out['acc'])}"
            )
        background = 1.0 if white else 0.0
        if np.abs(out["rgb"] - background).max() > 1e-6:
            raise GradingFailure(
                f"sigma = 0 everywhere with white_background={white}: rgb should be "
                f"{background:g} (nothing but the background), got {describe(out['rgb'])}"
            )
        if np.abs(out["depth"]).max() > 1e-6:
            raise GradingFailure(
                f"sigma = 0 everywhere with white_background={white}: depth = sum w_i t_i "
                f"should be 0, got {describe(out['depth'])}"
            )


@points(2)
def test_volume_render_opaque_wall():
    rgb, sigma, t, rays_d = random_case(31, R=5, S=10)
    k = case_rng(31).integers(1, 9, size=5)
    rows = np.arange(5)
    sigma[np.arange(10)[None] < k[:, None]] = 0.0  # empty before the wall ...
    sigma[rows, k] = 1e7  # ... an opaque sample (sigma delta |d| >> 100) ...
    out = render(rgb, sigma, t, rays_d)  # ... and anything behind it
    expected = np.zeros_like(t)
    expected[rows, k] = 1.0
    if np.abs(out["weights"] - expected).max() > 1e-5:
        hint = weights_mistake(out["weights"], rgb, sigma, t, rays_d)
        w_wall = out["weights"][rows, k]
        raise GradingFailure(
            f"empty space, then an opaque sample (sigma = 1e7) at index {k.tolist()}: its "
            f"weight should be 1 and every other 0; the wall's weights are "
            f"{np.round(w_wall, 4).tolist()}" + hint
        )
    if np.abs(out["rgb"] - rgb[rows, k]).max() > 1e-5:
        raise GradingFailure("behind empty space, an opaque sample's colour should be the pixel's")
    if np.abs(out["depth"] - t[rows, k]).max() > 1e-4 or np.abs(out["acc"] - 1).max() > 1e-5:
        raise GradingFailure(
            "an opaque sample at t_k should give depth = t_k and acc = 1, got depth "
            f"{np.round(out['depth'], 4).tolist()} for t_k {np.round(t[rows, k], 4).tolist()}"
        )


@points(2)
@pytest.mark.parametrize("seed", [32, 33])
def test_volume_render_matches_the_quadrature(seed):
    # float64 closed form; float32 sums of a dozen terms of order 1 agree to ~1e-6.
    rgb, sigma, t, rays_d = random_case(seed)
    out = render(rgb, sigma, t, rays_d)
    expected = render_np(rgb, sigma, t, rays_d)
    error = np.abs(out["weights"] - expected["weights"]).max()
    if error > 1e-5:
        raise GradingFailure(
            f"6 rays, 12 samples, random densities and |d| in [0.5, 2]: the weights differ "
            f"from w_i = T_i (1 - exp(-sigma_i delta_i |d|)) by up to {error:.3g}"
            + weights_mistake(out["weights"], rgb, sigma, t, rays_d)
        )
    for key, definition in (
        ("acc", "sum_i w_i"),
        ("depth", "sum_i w_i t_i"),
        ("rgb", "sum_i w_i c_i"),
    ):
        error = np.abs(out[key] - expected[key]).max()
        if error > 1e-4:
            raise GradingFailure(
                f"the weights are right but {key} differs from {definition} by {error:.3g}"
            )


@points(2)
def test_volume_render_constant_density_slab():
    # sigma inside [a, b] along t, 0 elsewhere, 400 samples on [1, 7]: acc must be
    # 1 - exp(-sigma (b - a) |d|). The quadrature covers the slab from its first sample
    # to the sample after its last, i.e. (b - a) within one spacing h, so the optical depth
    # is off by at most sigma h |d| and acc (whose derivative is exp(-tau) <= 1) too.
    rng = case_rng(34)
    R, S = 4, 400
    t = np.tile(np.linspace(1.0, 7.0, S), (R, 1))
    h = 6.0 / (S - 1)
    a = rng.uniform(2.0, 3.0, (R, 1))
    b = a + rng.uniform(0.5, 2.0, (R, 1))
    density = rng.uniform(0.3, 1.5, (R, 1))
    sigma = np.where((t >= a) & (t <= b), density, 0.0)
    rays_d = rng.normal(size=(R, 3))
    norms = rng.uniform(1.3, 2.0, R)
    rays_d *= (norms / np.linalg.norm(rays_d, axis=1))[:, None]
    colour = rng.uniform(0.0, 1.0, 3)
    rgb = np.broadcast_to(colour, (R, S, 3))
    out = render(rgb, sigma, t, rays_d)
    expected = 1.0 - np.exp(-density[:, 0] * (b - a)[:, 0] * norms)
    tolerance = density[:, 0] * h * norms + 1e-5
    if np.any(np.abs(out["acc"] - expected) > tolerance):
        hint = ""
        flat = 1.0 - np.exp(-density[:, 0] * (b - a)[:, 0])
        if np.all(np.abs(out["acc"] - flat) <= density[:, 0] * h + 1e-5):
            hint = ": delta is not scaled by |d| (here |d| is 1.3 to 2)"
        raise GradingFailure(
            f"a slab of constant density: acc {np.round(out['acc'], 4).tolist()}, expected "
            f"1 - exp(-sigma L |d|) = {np.round(expected, 4).tolist()} (within "
            f"{tolerance.max():.3g}){hint}"
        )
    if np.abs(out["rgb"] - out["acc"][:, None] * colour).max() > 1e-4:
        raise GradingFailure("a slab of one colour c should give rgb = acc * c on black")


@points(1)
def test_volume_render_weights_sum_to_at_most_one():
    rgb, sigma, t, rays_d = random_case(35, R=8, S=16)
    sigma = sigma * 10.0 ** case_rng(35).uniform(-3, 3, sigma.shape)  # thin to opaque
    out = render(rgb, sigma, t, rays_d)
    w = out["weights"]
    if w.min() < -1e-7 or w.sum(axis=1).max() > 1 + 1e-5:
        raise GradingFailure(
            f"the weights are probabilities of where the ray stops: w_i >= 0 and sum_i w_i "
            f"<= 1, got w_i {describe(w)} and sums {describe(w.sum(axis=1))}"
        )
    if np.abs(out["acc"] - w.sum(axis=1)).max() > 1e-5:
        raise GradingFailure("acc should be the sum of the weights")


@points(2)
def test_volume_render_white_background():
    rgb, sigma, t, rays_d = random_case(36, R=5, S=8)
    sigma[:, -1] = 0.0  # so that some light reaches the background
    sigma *= 0.2
    black = render(rgb, sigma, t, rays_d, white_background=False)
    white = render(rgb, sigma, t, rays_d, white_background=True)
    expected = render_np(rgb, sigma, t, rays_d)
    acc = expected["acc"]
    colour = expected["rgb"]
    if np.abs(black["rgb"] - colour).max() > 1e-5:
        hint = ""
        if np.abs(black["rgb"] - (colour + (1 - acc)[:, None])).max() < 1e-5:
            hint = ": the white background was added with white_background=False"
        raise GradingFailure(
            f"white_background=False: rgb should be sum_i w_i c_i (a black background){hint}"
        )
    error = np.abs(white["rgb"] - (colour + (1 - acc)[:, None])).max()
    if error > 1e-5:
        hint = ""
        if np.abs(white["rgb"] - (acc[:, None] * colour + (1 - acc)[:, None])).max() < 1e-5:
            hint = (
                ": the colour is weighted by the opacity twice (sum_i w_i c_i already "
                "includes acc): rgb + (1 - acc)"
            )
        raise GradingFailure(
            f"white_background=True: rgb differs from sum_i w_i c_i + (1 - acc) by "
            f"{error:.3g}{hint}"
        )
    if np.abs(white["depth"] - expected["depth"]).max() > 1e-5:
        hint = ""
        if np.abs(white["depth"] - expected["depth"] - (1 - acc)).max() < 1e-5:
            hint = ": the white background was added to the depth too; only rgb changes"
        raise GradingFailure(f"white_background=True changed the depth{hint}")


@points(1)
def test_volume_render_gradient():
    # d(sum of rgb) / d sigma by autograd against central differences of the float64
    # closed form (error ~1e-9): float32 autograd agrees to ~1e-5 relative.
    rgb, sigma, t, rays_d = random_case(37, R=3, S=6)
    sigma = sigma + 0.1
    sigma_t = tensor(sigma).requires_grad_(True)
    rgb_t = tensor(rgb).requires_grad_(True)
    out = rendering.volume_render(rgb_t, sigma_t, tensor(t), tensor(rays_d))
    color = out["rgb"] if isinstance(out, dict) and "rgb" in out else None
    if not isinstance(color, torch.Tensor) or not color.requires_grad:
        raise GradingFailure(
            "volume_render's rgb is not in the autograd graph of sigma and rgb: use torch "
            "operations only (no .detach(), .numpy() or in-place edits of the inputs)"
        )
    color.sum().backward()
    if sigma_t.grad is None or rgb_t.grad is None:
        raise GradingFailure("no gradient reached sigma or rgb through volume_render's rgb")
    step = 1e-6
    expected = np.zeros_like(sigma)
    for index in np.ndindex(*sigma.shape):
        e = np.zeros_like(sigma)
        e[index] = step
        plus = render_np(rgb, sigma + e, t, rays_d)["rgb"].sum()
        minus = render_np(rgb, sigma - e, t, rays_d)["rgb"].sum()
        expected[index] = (plus - minus) / (2 * step)
    grad = to_numpy(sigma_t.grad, "sigma.grad", sigma.shape)
    if not np.all(np.isfinite(grad)) or not np.allclose(grad, expected, rtol=1e-3, atol=1e-4):
        raise GradingFailure(
            f"d(sum of rgb) / d sigma differs from central differences by up to "
            f"{np.abs(grad - expected).max():.3g}"
        )


@points(1)
def test_volume_render_bad_input():
    rgb, sigma, t, rays_d = (tensor(v) for v in random_case(38, R=3, S=5))
    f = rendering.volume_render
    expect_value_error(f, rgb[..., 0], sigma, t, rays_d, case="rgb of shape (3, 5)")
    expect_value_error(f, rgb, sigma, t[:, :4], rays_d, case="t of shape (3, 4) for 5 samples")
    expect_value_error(f, rgb, sigma, t, rays_d[:, :2], case="rays_d of shape (3, 2)")


# --- sample_pdf -------------------------------------------------------------------------


def draw(bins, weights, n, deterministic=False, gen=None) -> np.ndarray:
    R = np.shape(weights)[0]
    out = rendering.sample_pdf(tensor(bins), tensor(weights), n, deterministic, generator=gen)
    return to_numpy(out, "samples", (R, n))


def exact_cdf(x: np.ndarray, bins: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """F(x) of the piecewise-constant density (weights + 1e-5 per bin), row by row."""
    w = weights + 1e-5
    edges = np.concatenate([np.zeros((len(w), 1)), np.cumsum(w / w.sum(1, keepdims=True), 1)], 1)
    return np.stack([np.interp(x[r], bins[r], edges[r]) for r in range(len(x))])


def quantiles(bins: np.ndarray, weights: np.ndarray, n: int) -> np.ndarray:
    """F^-1((k + 0.5) / n): the deterministic samples."""
    w = weights + 1e-5
    edges = np.concatenate([np.zeros((len(w), 1)), np.cumsum(w / w.sum(1, keepdims=True), 1)], 1)
    u = (np.arange(n) + 0.5) / n
    return np.stack([np.interp(u, edges[r], bins[r]) for r in range(len(w))])


@points(2)
def test_sample_pdf_all_zero_weights_give_uniform_samples():
    R, S, n = 3, 6, 12
    bins = np.tile(np.linspace(2.0, 6.0, S + 1), (R, 1))
    expected = 2.0 + (np.arange(n) + 0.5) / n * 4.0
    zero = draw(bins, np.zeros((R, S)), n, deterministic=True)
    if np.all(np.isfinite(zero)) and np.abs(zero - expected).max() < 1e-4:
        return
    ones = draw(bins, np.ones((R, S)), n, deterministic=True)
    if np.abs(ones - expected).max() < 1e-4:  # only all-zero weights fail
        what = "contain NaN" if not np.all(np.isfinite(zero)) else "are not uniform"
        raise GradingFailure(
            f"with all-zero weights (a ray through empty space) the samples {what}: add a "
            "small constant to the weights (1e-5) so that they become uniform"
        )
    raise GradingFailure(
        "deterministic samples of equal weights on equal bins should be uniform quantiles "
        f"{np.round(expected[:4], 3).tolist()}..., got {np.round(ones[0, :4], 3).tolist()}..."
    )


@points(2)
def test_sample_pdf_inside_the_bins_and_sorted():
    rng = case_rng(40)
    R, S, n = 16, 10, 32
    bins = np.sort(rng.uniform(2.0, 6.0, (R, S + 1)), axis=1)
    weights = rng.exponential(1.0, (R, S)) * (rng.uniform(size=(R, S)) < 0.6)
    for deterministic in (False, True):
        x = draw(bins, weights, n, deterministic, generator(41))
        low, high = bins[:, :1] - 1e-5, bins[:, -1:] + 1e-5
        if np.any((x < low) | (x > high)):
            raise GradingFailure(
                f"deterministic={deterministic}: some samples lie outside the bins "
                f"[bins[:, 0], bins[:, -1]] (by up to "
                f"{max((low - x).max(), (x - high).max()):.3g})"
            )
        if np.any(np.diff(x, axis=1) < 0):
            raise GradingFailure(
                f"deterministic={deterministic}: sample_pdf's samples are not sorted along "
                "each ray (sort the uniform draws before inverting the CDF)"
            )


@points(3)
def test_sample_pdf_follows_the_weights():
    # Rays with 2 bins weighted 1:3 and rays with random bins and weights: each sample's
    # exact CDF value F(x) is uniform on [0, 1] when x follows the piecewise-constant
    # density; the pooled values are compared with U[0, 1] by Kolmogorov-Smirnov.
    rng = case_rng(42)
    n = 250
    two_bins = np.tile([0.0, 1.0, 2.0], (8, 1)) * rng.uniform(0.5, 2.0, (8, 1))
    two_weights = np.tile([1.0, 3.0], (8, 1))
    random_bins = np.sort(rng.uniform(2.0, 6.0, (8, 9)), axis=1)
    random_weights = rng.exponential(1.0, (8, 8)) * (rng.uniform(size=(8, 8)) < 0.7)
    for bins, weights, what in (
        (two_bins, two_weights, "2 bins with weights 1:3"),
        (random_bins, random_weights, "8 bins with random weights"),
    ):
        x = draw(bins, weights, n, gen=generator(43))
        values = exact_cdf(x, bins, weights).ravel()
        result = kstest(values, "uniform")
        if result.pvalue < KS_LEVEL:
            raise GradingFailure(
                f"{what}: the samples do not follow the weights (Kolmogorov-Smirnov distance "
                f"{result.statistic:.3f} between their CDF and the exact piecewise-linear "
                f"CDF over {values.size} samples, expected below "
                f"{np.sqrt(-np.log(KS_LEVEL / 2) / 2) / np.sqrt(values.size):.3f})"
            )


@points(1)
def test_sample_pdf_deterministic_gives_the_quantiles():
    rng = case_rng(44)
    bins = np.sort(rng.uniform(2.0, 6.0, (4, 7)), axis=1)
    weights = rng.exponential(1.0, (4, 6))
    x = draw(bins, weights, 16, deterministic=True)
    expected = quantiles(bins, weights, 16)
    if np.abs(x - expected).max() > 1e-4:
        raise GradingFailure(
            "deterministic=True should give the quantiles F^-1((k + 0.5) / n) of the "
            f"weights' CDF; they differ by up to {np.abs(x - expected).max():.3g}"
        )


@points(1)
def test_sample_pdf_output_is_detached():
    rng = case_rng(45)
    bins = tensor(np.sort(rng.uniform(2.0, 6.0, (3, 6)), axis=1)).requires_grad_(True)
    weights = tensor(rng.exponential(1.0, (3, 5))).requires_grad_(True)
    out = rendering.sample_pdf(bins, weights, 8, generator=generator(46))
    if isinstance(out, torch.Tensor) and out.requires_grad:
        raise GradingFailure(
            "the fine samples must not require grad: they are positions, not something to "
            "train (detach the weights and bins)"
        )


@points(1)
def test_sample_pdf_bad_input():
    bins, weights = torch.linspace(0, 1, 6).expand(2, 6), torch.ones(2, 5)
    f = rendering.sample_pdf
    expect_value_error(f, bins[:, :5], weights, 8, case="bins of shape (2, 5) for 5 weights")
    expect_value_error(f, bins, -weights, 8, case="negative weights")
    expect_value_error(f, bins, weights, 0, case="n_samples = 0")
