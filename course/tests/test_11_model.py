"""Module 11: the NeRF MLP, hierarchical rendering and the training step.

Tests for course/nerf/model.py: the MLP's outputs (shapes, rgb in [0, 1], sigma >= 0 even
for extreme weights, density independent of the view direction and alive at
initialisation, the parameter count of the documented layers); render_rays on fields with
a known answer (the documented dict, the fine samples, one network for both passes,
determinism); train_step against the closed-form gradient of a constant field (both
passes trained, gradients zeroed); and short training runs of the tiny preset on a
sphere rendered analytically.
"""

import math

import numpy as np
import pytest
import torch
from torch import nn

from course.engine.nerf_config import PRESETS
from course.grader import GradingFailure, exercise, expect_value_error
from data_synthetic.scenes import case_rng

from .common import tensor, to_numpy

model = exercise("nerf.model")
points = pytest.mark.points
TINY = PRESETS["tiny"]


def torch_seed(seed: int) -> int:
    return int(case_rng(seed).integers(2**31))


def make_nerf(
    seed: int,
    depth=TINY.depth,
    width=TINY.width,
    skips=TINY.skips,
    pos_freqs=TINY.pos_freqs,
    dir_freqs=TINY.dir_freqs,
):
    with torch.random.fork_rng():
        torch.manual_seed(torch_seed(seed))
        return model.NeRF(depth, width, skips, pos_freqs, dir_freqs)


def field(net, x: torch.Tensor, d: torch.Tensor):
    out = net(x, d)
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise GradingFailure("NeRF.forward should return a pair (rgb, sigma)")
    rgb, sigma = out
    lead = tuple(x.shape[:-1])
    return to_numpy(rgb, "rgb", (*lead, 3)), to_numpy(sigma, "sigma", lead)


def random_points(seed: int, n: int, scale=1.5):
    rng = case_rng(seed)
    return tensor(rng.uniform(-scale, scale, (n, 3))), tensor(rng.normal(size=(n, 3)))


# --- NeRF -------------------------------------------------------------------------------


@points(1)
def test_nerf_output_shapes():
    for seed, config in ((50, {}), (51, {"depth": 3, "skips": (1,), "width": 16})):
        net = make_nerf(seed, **config)
        x, d = random_points(seed, 20)
        field(net, x.reshape(4, 5, 3), d.reshape(4, 5, 3))
        field(net, x, d)


def extreme_versions(seed: int):
    """The tiny NeRF with its weights scaled up and its biases pushed to +-30."""
    for change in ("scale", "biases -30", "biases +30"):
        net = make_nerf(seed)
        with torch.no_grad():
            for p in net.parameters():
                if change == "scale":
                    p.mul_(30.0)
                elif p.ndim == 1:
                    p.fill_(-30.0 if change == "biases -30" else 30.0)
        yield change, net


@points(2)
def test_nerf_density_is_never_negative():
    x, d = random_points(52, 200, scale=50.0)
    for change, net in extreme_versions(52):
        _, sigma = field(net, x, d)
        if sigma.min() < 0:
            raise GradingFailure(
                f"with the weights changed ({change}) sigma < 0 at {(sigma < 0).mean():.0%} "
                f"of the points (min {sigma.min():.3g}): the density can be negative; a "
                "density needs an activation that is never negative"
            )


@points(1)
def test_nerf_rgb_in_the_unit_range():
    x, d = random_points(53, 200, scale=50.0)
    for change, net in extreme_versions(53):
        rgb, _ = field(net, x, d)
        if rgb.min() < 0 or rgb.max() > 1:
            raise GradingFailure(
                f"with the weights changed ({change}) rgb outside [0, 1] (it ranges over "
                f"[{rgb.min():.3g}, {rgb.max():.3g}]): colours must be squashed into [0, 1]"
            )


@points(2)
def test_nerf_density_ignores_the_view_direction():
    net = make_nerf(54)
    x, d = random_points(54, 100)
    _, d_other = random_points(55, 100)
    _, sigma = field(net, x, d)
    _, sigma_other = field(net, x, d_other)
    if np.abs(sigma - sigma_other).max() > 1e-6 * max(1.0, np.abs(sigma).max()):
        raise GradingFailure(
            "the same points seen along other directions got other densities (up to "
            f"{np.abs(sigma - sigma_other).max():.3g} apart): the density depends on the view "
            "direction; it must come from the position alone"
        )


@points(1)
def test_nerf_direction_length_does_not_matter():
    net = make_nerf(56)
    x, d = random_points(56, 50)
    rgb, _ = field(net, x, d)
    rgb_long, _ = field(net, x, 3.7 * d)
    if np.abs(rgb - rgb_long).max() > 1e-5:
        raise GradingFailure(
            "rgb changed when d was made 3.7 times longer: normalise d inside forward (the "
            "directions of get_rays are not unit)"
        )


@points(2)
def test_nerf_density_is_alive_at_initialisation():
    # At initialisation, sigma and its gradient must be non-zero at most points: a ReLU
    # on the density is 0, with zero gradient, wherever its input is negative, and over
    # these 10 seeds it is so at most of the points for most seeds (the network then
    # never learns there).
    x_np, d = random_points(57, 256)
    for k in range(10):
        net = make_nerf(100 + k)
        x = x_np.clone().requires_grad_(True)
        sigma = net(x, d)[1]
        values = to_numpy(sigma, "sigma", (256,))
        if values.min() < 0:
            raise GradingFailure(
                f"sigma < 0 at initialisation (seed {k}): the density can be negative"
            )
        sigma.sum().backward()
        grad = np.zeros((256, 3)) if x.grad is None else to_numpy(x.grad, "grad", (256, 3))
        alive = (values > 0) & (np.abs(grad).sum(axis=1) > 0)
        if alive.mean() < 0.75:
            raise GradingFailure(
                f"seed {k}: at initialisation sigma is 0 or has zero gradient at "
                f"{1 - alive.mean():.0%} of 256 random points in [-1.5, 1.5]^3: the density is "
                "dead at initialisation (a ReLU on it? softplus keeps a gradient everywhere)"
            )


def parameter_count(depth, width, skips, pos_freqs, dir_freqs, with_skips=True) -> int:
    """The layers of NeRF's docstring, counted."""
    x_size, d_size = 3 * (2 * pos_freqs + 1), 3 * (2 * dir_freqs + 1)
    count = x_size * width + width
    for i in range(depth - 1):
        n_in = width + (x_size if with_skips and i in skips else 0)
        count += n_in * width + width
    count += width + 1  # sigma
    count += width * width + width  # feature
    count += (width + d_size) * (width // 2) + width // 2  # view
    count += (width // 2) * 3 + 3  # rgb
    return count


@points(2)
def test_nerf_parameter_count():
    configs = ((2, 32, (), 6, 2), (4, 16, (1,), 3, 2), (5, 8, (0, 2), 2, 1), (8, 12, (4,), 10, 4))
    for config in configs:
        net = make_nerf(58, *config)
        count = sum(p.numel() for p in net.parameters())
        expected = parameter_count(*config)
        if count != expected:
            hint = ""
            if config[2] and count == parameter_count(*config, with_skips=False):
                hint = (
                    ": the skip connection is missing (the layer after each index in skips "
                    "takes width + the encoded input)"
                )
            raise GradingFailure(
                f"NeRF(depth={config[0]}, width={config[1]}, skips={config[2]}, pos_freqs="
                f"{config[3]}, dir_freqs={config[4]}) has {count} parameters, expected "
                f"{expected} for the layers of its docstring{hint}"
            )


@points(1)
def test_nerf_bad_input():
    expect_value_error(model.NeRF, 8, 32, (7,), 4, 2, case="skips=(7,) for depth 8")
    expect_value_error(model.NeRF, 0, 32, (), 4, 2, case="depth = 0")
    net = make_nerf(59)
    x, d = random_points(59, 5)
    expect_value_error(net, x[:, :2], d, case="x of shape (5, 2)")
    expect_value_error(net, x, d[:4], case="x (5, 3) and d (4, 3)")


# --- render_rays ------------------------------------------------------------------------


class Slab(nn.Module):
    """A known field: density ``density`` where depth0 <= -z <= depth1, colour ``colour``;
    counts its calls."""

    def __init__(self, depth0=3.8, depth1=4.2, density=50.0, colour=(0.2, 0.5, 0.9)):
        super().__init__()
        self.depth0, self.depth1, self.density = depth0, depth1, density
        self.colour = nn.Parameter(torch.tensor(colour))
        self.calls = 0

    def forward(self, x, d):
        self.calls += 1
        inside = (-x[..., 2] >= self.depth0) & (-x[..., 2] <= self.depth1)
        sigma = torch.where(inside, self.density, 0.0)
        return self.colour.expand(*x.shape[:-1], 3), sigma


def forward_rays(n: int, seed: int):
    """n rays from the origin looking down -z (directions with z = -1, as get_rays')."""
    rng = case_rng(seed)
    d = np.concatenate([rng.uniform(-0.2, 0.2, (n, 2)), -np.ones((n, 1))], axis=1)
    return torch.zeros(n, 3), tensor(d)


def render(coarse, fine, n_rays=8, n_coarse=16, n_fine=16, perturb=False, seed=60, gen=None):
    rays_o, rays_d = forward_rays(n_rays, seed)
    out = model.render_rays(
        coarse, fine, rays_o, rays_d, 2.0, 6.0, n_coarse, n_fine, perturb=perturb, generator=gen
    )
    if not isinstance(out, dict) or "coarse" not in out:
        raise GradingFailure("render_rays should return a dict with a 'coarse' pass")
    return out


def check_pass(result, name: str, R: int, S: int) -> dict:
    if not isinstance(result, dict):
        raise GradingFailure(f"render_rays' {name!r} pass should be a dict")
    shapes = {"rgb": (R, 3), "depth": (R,), "acc": (R,), "weights": (R, S), "t": (R, S)}
    missing = sorted(set(shapes) - set(result))
    if missing:
        raise GradingFailure(f"render_rays' {name!r} pass has no {missing} (keys {sorted(result)})")
    if tuple(result["t"].shape) != (R, S) and name == "fine" and result["t"].shape[-1] < S:
        raise GradingFailure(
            f"the fine pass has {tuple(result['t'].shape)} samples, expected ({R}, n_coarse + "
            "n_fine): the fine pass must evaluate the coarse samples too, merged with the new "
            "ones"
        )
    return {key: to_numpy(result[key], f"{name} {key}", shape) for key, shape in shapes.items()}


@points(1)
def test_render_rays_returns_the_documented_dict():
    out = render(
        make_nerf(61),
        None,
        n_rays=6,
        n_coarse=8,
        n_fine=12,
        perturb=True,
        gen=torch.Generator().manual_seed(torch_seed(61)),
    )
    check_pass(out["coarse"], "coarse", 6, 8)
    if "fine" not in out:
        raise GradingFailure("render_rays with n_fine = 12 returned no 'fine' pass")
    check_pass(out["fine"], "fine", 6, 20)


@points(2)
def test_render_rays_fine_samples_are_the_coarse_ones_plus_n_fine_sorted():
    gen = torch.Generator().manual_seed(torch_seed(62))
    out = render(Slab(), None, n_coarse=16, n_fine=24, perturb=True, gen=gen)
    coarse = check_pass(out["coarse"], "coarse", 8, 16)
    fine = check_pass(out.get("fine"), "fine", 8, 40)
    if np.any(np.diff(fine["t"], axis=1) < 0):
        raise GradingFailure(
            "the merged samples of the fine pass are not sorted along each ray (volume "
            "rendering needs t in order: sort the coarse and fine samples together)"
        )
    for r in range(8):
        found = np.min(np.abs(fine["t"][r][None, :] - coarse["t"][r][:, None]), axis=1)
        if found.max() > 1e-5:
            raise GradingFailure(
                f"ray {r}: a coarse sample t = {coarse['t'][r][np.argmax(found)]:.4f} is not "
                "among the fine pass's samples: the fine pass must evaluate the coarse samples "
                "too"
            )
    if fine["t"].min() < 2.0 - 1e-5 or fine["t"].max() > 6.0 + 1e-5:
        raise GradingFailure("the fine pass has samples outside [near, far] = [2, 6]")


@points(2)
def test_render_rays_fine_samples_follow_the_coarse_weights():
    # An opaque slab at depth 3.8 to 4.2 between near 2 and far 6: the coarse weights are
    # all there, so the new fine samples must be too (within a coarse spacing, 0.25).
    out = render(Slab(), None, n_coarse=16, n_fine=32, perturb=False)
    coarse = check_pass(out["coarse"], "coarse", 8, 16)
    fine = check_pass(out.get("fine"), "fine", 8, 48)
    near_slab = (fine["t"] >= 3.8 - 0.25) & (fine["t"] <= 4.2 + 0.25)
    coarse_near = ((coarse["t"] >= 3.8 - 0.25) & (coarse["t"] <= 4.2 + 0.25)).sum(axis=1)
    new_near = near_slab.sum(axis=1) - coarse_near
    if np.any(new_near < 0.8 * 32):
        raise GradingFailure(
            "an opaque slab at depth 3.8 to 4.2 holds the coarse weights, yet only "
            f"{new_near.min()} of the 32 fine samples of some ray lie near it: draw the fine "
            "samples with sample_pdf from the coarse weights (bins at the coarse midpoints)"
        )


@points(1)
def test_render_rays_uses_the_coarse_network_when_fine_is_none():
    coarse, fine = Slab(), Slab()
    render(coarse, fine, n_coarse=8, n_fine=8)
    if (coarse.calls, fine.calls) != (1, 1):
        raise GradingFailure(
            f"with two networks, the coarse one was called {coarse.calls} times and the fine "
            f"one {fine.calls} times; expected once each"
        )
    single = Slab()
    try:
        render(single, None, n_coarse=8, n_fine=8)
    except TypeError as error:
        raise GradingFailure(
            f"render_rays with fine=None raised TypeError ({error}): with fine=None the coarse "
            "network renders the fine pass too"
        ) from None
    if single.calls != 2:
        raise GradingFailure(
            f"with fine=None the coarse network was called {single.calls} times: it renders "
            "both passes (twice)"
        )


@points(1)
def test_render_rays_without_perturb_is_deterministic():
    net = make_nerf(63)
    a, b = render(net, None, n_coarse=8, n_fine=8), render(net, None, n_coarse=8, n_fine=8)
    for name in ("coarse", "fine"):
        first, second = check_pass(a[name], name, 8, 8 if name == "coarse" else 16), None
        second = check_pass(b[name], name, 8, 8 if name == "coarse" else 16)
        if any(not np.array_equal(first[k], second[k]) for k in first):
            raise GradingFailure(f"perturb=False: two calls gave different {name} passes")
    expected = 2.0 + (np.arange(8) + 0.5) * 4.0 / 8
    if np.abs(check_pass(a["coarse"], "coarse", 8, 8)["t"] - expected).max() > 1e-5:
        raise GradingFailure("perturb=False: the coarse samples should be the strata centres")


@points(1)
def test_render_rays_without_fine_samples():
    out = render(Slab(), None, n_coarse=8, n_fine=0)
    if "fine" in out:
        raise GradingFailure("render_rays with n_fine = 0 should return no 'fine' pass")
    check_pass(out["coarse"], "coarse", 8, 8)


@points(1)
def test_render_rays_bad_input():
    rays_o, rays_d = forward_rays(4, 64)
    f, net = model.render_rays, Slab()
    expect_value_error(f, net, None, rays_o[:, :2], rays_d, 2.0, 6.0, 8, 8, case="rays_o (4, 2)")
    expect_value_error(f, net, None, rays_o, rays_d[:3], 2.0, 6.0, 8, 8, case="rays_d (3, 3)")
    expect_value_error(f, net, None, rays_o, rays_d, 2.0, 6.0, 1, 8, case="n_coarse = 1")


# --- train_step -------------------------------------------------------------------------


class ConstantField(nn.Module):
    """rgb = a learnable colour c everywhere, sigma = 1: every ray renders exactly c (its
    last sample is opaque), so the loss of a batch is MSE(c, target) in closed form."""

    def __init__(self, colour):
        super().__init__()
        self.colour = nn.Parameter(tensor(colour))

    def forward(self, x, d):
        return self.colour.expand(*x.shape[:-1], 3), torch.ones(x.shape[:-1])


def train_case(seed: int, R=16):
    rng = case_rng(seed)
    rays_o, rays_d = forward_rays(R, seed)
    return rays_o, rays_d, rng.uniform(0, 1, (R, 3)), rng.uniform(0, 1, 3), rng.uniform(0, 1, 3)


def step(coarse, fine, optimizer, rays_o, rays_d, target, n_fine=8):
    out = model.train_step(
        coarse,
        fine,
        optimizer,
        rays_o,
        rays_d,
        tensor(target),
        2.0,
        6.0,
        8,
        n_fine,
        generator=torch.Generator().manual_seed(0),
    )
    keys = {"loss", "loss_coarse", "loss_fine", "psnr"}
    if not isinstance(out, dict) or not keys <= set(out):
        got = sorted(out) if isinstance(out, dict) else type(out).__name__
        raise GradingFailure(f"train_step should return a dict with {sorted(keys)}, got {got}")
    return {k: float(out[k]) for k in keys}


def mse_gradient(colour, target) -> np.ndarray:
    """d MSE(c, target) / dc for one pass: 2 sum_r (c - y_r) / (3 R)."""
    return 2.0 * (colour - target).sum(axis=0) / target.size


@points(1)
def test_train_step_returns_the_losses_before_the_step():
    rays_o, rays_d, target, c, _ = train_case(70)
    mse = float(np.mean((c - target) ** 2))
    for n_fine in (8, 0):
        net = ConstantField(c)
        out = step(
            net, None, torch.optim.SGD(net.parameters(), lr=0.1), rays_o, rays_d, target, n_fine
        )
        passes = 2 if n_fine else 1
        expected = {
            "loss": passes * mse,
            "loss_coarse": mse,
            "loss_fine": mse,
            "psnr": -10 * math.log10(mse),
        }
        for key, value in expected.items():
            if not math.isclose(out[key], value, rel_tol=1e-4):
                raise GradingFailure(
                    f"n_fine={n_fine}: train_step returned {key} = {out[key]:.6g}, expected "
                    f"{value:.6g} (the loss is MSE(coarse) + MSE(fine), measured before the "
                    "step; loss_fine is loss_coarse without a fine pass; psnr of the last pass)"
                )


@points(2)
def test_train_step_trains_the_coarse_network_too():
    rays_o, rays_d, target, c_coarse, c_fine = train_case(71)
    coarse, fine = ConstantField(c_coarse), ConstantField(c_fine)
    lr = 0.1
    optimizer = torch.optim.SGD([*coarse.parameters(), *fine.parameters()], lr=lr)
    step(coarse, fine, optimizer, rays_o, rays_d, target)
    moved = to_numpy(coarse.colour, "colour", (3,)) - c_coarse
    expected = -lr * mse_gradient(c_coarse, target)
    if np.abs(moved).max() < 1e-7:
        raise GradingFailure(
            "with separate coarse and fine networks the coarse one did not change: the coarse "
            "pass's loss is left out (loss = MSE(coarse rgb) + MSE(fine rgb))"
        )
    if np.abs(moved - expected).max() > 1e-5:
        raise GradingFailure(
            f"one SGD step (lr {lr}) moved the coarse network's colour by "
            f"{np.round(moved, 5).tolist()}, expected {np.round(expected, 5).tolist()} from "
            "the gradient of MSE(coarse rgb, target)"
        )
    moved_fine = to_numpy(fine.colour, "colour", (3,)) - c_fine
    if np.abs(moved_fine + lr * mse_gradient(c_fine, target)).max() > 1e-5:
        raise GradingFailure("the fine network's step is not that of MSE(fine rgb, target)")


@points(2)
def test_train_step_zeroes_the_gradients():
    rays_o, rays_d, target, c, _ = train_case(72)
    net = ConstantField(c)
    lr = 0.01
    optimizer = torch.optim.SGD(net.parameters(), lr=lr)
    net.colour.grad = torch.full((3,), 100.0)  # left over from an earlier step
    step(net, None, optimizer, rays_o, rays_d, target)
    moved = to_numpy(net.colour, "colour", (3,)) - c
    expected = -lr * 2 * mse_gradient(c, target)  # one network, both passes
    if np.abs(moved - expected).max() > 1e-5:
        hint = ""
        if np.abs(moved - (expected - lr * 100.0)).max() < 1e-4:
            hint = (
                ": the gradients are not zeroed, so the old gradient was added to the new "
                "one (optimizer.zero_grad() before backward)"
            )
        raise GradingFailure(
            f"with a stale gradient of 100 in .grad, one SGD step moved the colour by "
            f"{np.round(moved, 5).tolist()}, expected {np.round(expected, 5).tolist()}{hint}"
        )


@points(1)
def test_train_step_bad_input():
    rays_o, rays_d, target, c, _ = train_case(73, R=4)
    net = ConstantField(c)
    optimizer = torch.optim.SGD(net.parameters(), lr=0.1)
    f = model.train_step
    expect_value_error(
        f,
        net,
        None,
        optimizer,
        rays_o,
        rays_d,
        tensor(target[:, :2]),
        2.0,
        6.0,
        8,
        8,
        case="target_rgb of shape (4, 2)",
    )
    expect_value_error(
        f,
        net,
        None,
        optimizer,
        rays_o[:, :2],
        rays_d,
        tensor(target),
        2.0,
        6.0,
        8,
        8,
        case="rays_o of shape (4, 2)",
    )


# --- training the tiny preset -----------------------------------------------------------


def look_at(eye: np.ndarray) -> np.ndarray:
    """c2w of an OpenGL camera at ``eye`` looking at the origin, z up."""
    back = eye / np.linalg.norm(eye)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    c2w[:3, 3] = eye
    return c2w


def sphere_scene(n_views=2, size=16, colour=(0.9, 0.2, 0.1)):
    """Rays of ``n_views`` size x size views of a unit sphere of one colour at the origin,
    4 units away, and their pixels on white: the ray through each pixel's centre either
    meets the sphere (its colour) or not (white)."""
    f = 1.2 * size
    u, v = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5, indexing="xy")
    camera = np.stack([(u - size / 2) / f, -(v - size / 2) / f, -np.ones_like(u)], -1)
    origins, directions, colours = [], [], []
    for k in range(n_views):
        angle = 2 * np.pi * k / n_views
        c2w = look_at(4.0 * np.array([np.cos(angle), np.sin(angle), 0.3]) / np.sqrt(1.09))
        d = camera.reshape(-1, 3) @ c2w[:3, :3].T
        o = np.broadcast_to(c2w[:3, 3], d.shape)
        b, a = np.sum(o * d, axis=1), np.sum(d * d, axis=1)
        hit = b * b - a * (np.sum(o * o, axis=1) - 1.0) > 0
        origins.append(o)
        directions.append(d)
        colours.append(np.where(hit[:, None], colour, 1.0))
    return [tensor(np.concatenate(v)) for v in (origins, directions, colours)]


def scene_mse(net, rays_o, rays_d, target, n_coarse, n_fine) -> float:
    with torch.no_grad():
        out = model.render_rays(
            net,
            None,
            rays_o,
            rays_d,
            2.0,
            6.0,
            n_coarse,
            n_fine,
            perturb=False,
            white_background=True,
        )
    final = out["fine"] if n_fine else out["coarse"]
    rgb = to_numpy(final["rgb"], "rgb", tuple(target.shape))
    return float(np.mean((rgb - target.numpy()) ** 2))


def train(net, rays_o, rays_d, target, steps, batch, n_coarse, n_fine, seed):
    rng = case_rng(seed)
    optimizer = torch.optim.Adam(net.parameters(), lr=TINY.lr)
    gen = torch.Generator().manual_seed(torch_seed(seed))
    for _ in range(steps):
        index = torch.as_tensor(rng.integers(0, len(rays_o), batch))
        model.train_step(
            net,
            None,
            optimizer,
            rays_o[index],
            rays_d[index],
            target[index],
            2.0,
            6.0,
            n_coarse,
            n_fine,
            white_background=True,
            generator=gen,
        )


@points(3)
def test_ten_seeds_of_the_tiny_preset_train():
    # 10 steps of 32 rays (the coarse pass alone, 8 samples a ray, to keep it quick) lower
    # the reference's loss by a factor 1.6 to 2 on every seed; a network that cannot learn
    # (e.g. no gradient reaches it) keeps its loss (factor 1).
    rays_o, rays_d, target = sphere_scene()
    probe = torch.as_tensor(case_rng(80).choice(len(rays_o), 64, replace=False))
    for k in range(10):
        net = make_nerf(200 + k)
        before = scene_mse(net, rays_o[probe], rays_d[probe], target[probe], 8, 0)
        train(net, rays_o, rays_d, target, 10, 32, 8, 0, 300 + k)
        after = scene_mse(net, rays_o[probe], rays_d[probe], target[probe], 8, 0)
        if not after <= 0.8 * before:
            raise GradingFailure(
                f"NeRF of the tiny preset, seed {k}: 10 train_step calls took the loss on a "
                f"sphere from {before:.4f} to {after:.4f}, expected a fall by at least a fifth"
            )


@points(2)
def test_a_tiny_nerf_overfits_a_tiny_scene():
    # Any image of one colour is at best the pixels' variance from the target (about
    # 9.8 dB here); a field that has learnt where the sphere is must do much better. The
    # reference reaches 18 to 22 dB in 80 steps; we ask for 6 dB over the best constant.
    rays_o, rays_d, target = sphere_scene()
    baseline = -10 * math.log10(float(((target - target.mean(0)) ** 2).mean()))
    net = make_nerf(90)
    train(net, rays_o, rays_d, target, 80, 64, 8, 8, 91)
    reached = -10 * math.log10(scene_mse(net, rays_o, rays_d, target, 8, 8))
    if reached < baseline + 6.0:
        raise GradingFailure(
            f"80 train_step calls of the tiny NeRF on two 16x16 views of a sphere reach "
            f"{reached:.1f} dB; the best single colour gives {baseline:.1f} dB and a NeRF "
            f"should reach at least {baseline + 6.0:.1f} dB"
        )
