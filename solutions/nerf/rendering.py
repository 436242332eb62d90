"""Module 10: sampling along rays and volume rendering.

A ray r(t) = o + t d is cut into samples t_1 < ... < t_S between ``near`` and ``far``.
At each sample the field gives a density sigma_i (per unit length) and a colour c_i; the
pixel's colour is the expected colour seen along the ray (the quadrature of the volume
rendering integral, Max 1995):

    delta_i = (t_{i+1} - t_i) |d|          (the last delta is 1e10: the ray ends opaque)
    alpha_i = 1 - exp(-sigma_i delta_i)    (the chance the ray stops within sample i)
    T_i     = exp(-sum_{j<i} sigma_j delta_j) = prod_{j<i} (1 - alpha_j)
                                           (the chance it reaches sample i: exclusive)
    w_i     = T_i alpha_i,  C = sum_i w_i c_i

Hierarchical sampling (``sample_pdf``) then draws the fine pass's samples where the
coarse pass's weights w_i are large.

Reference: Mildenhall et al., ECCV 2020, sec. 4 (eq. 1-3) and sec. 5.2 (eq. 5);
N. Max, "Optical Models for Direct Volume Rendering", IEEE TVCG 1995.
"""

from __future__ import annotations

import torch

from course.provided.checks import check_positive_int, check_tensor

LAST_DELTA = 1e10  # the length given to the last sample: whatever is left is absorbed there


def _bounds(value, name: str, n_rays: int, device) -> torch.Tensor:
    """``near`` or ``far`` (a number, or a tensor of 1 or n_rays values) as (n_rays, 1)."""
    tensor = value if isinstance(value, torch.Tensor) else torch.tensor(float(value))
    tensor = check_tensor(tensor.to(device), name, tuple(tensor.shape))
    if tensor.numel() == 1:
        return tensor.reshape(1, 1).expand(n_rays, 1)
    if tuple(tensor.shape) not in ((n_rays,), (n_rays, 1)):
        raise ValueError(
            f"{name} must be a number or have shape ({n_rays},), got {tuple(tensor.shape)}"
        )
    return tensor.reshape(n_rays, 1)


def sample_along_rays(
    near, far, n_rays: int, n_samples: int, perturb: bool, generator=None
) -> torch.Tensor:
    """Stratified samples of the ray parameter t in [near, far].

    [near, far] is cut into ``n_samples`` equal strata and one sample is drawn in each
    (NeRF's eq. 2): ``t_i = near + (i + u_i) (far - near) / n_samples`` for i = 0 .. S - 1,
    with ``u_i`` uniform in [0, 1), drawn independently for every ray and every stratum
    when ``perturb`` (training), and ``u_i = 0.5`` (the strata's centres) otherwise.

    Args:
        near, far: numbers, or tensors of shape (n_rays,) (one interval per ray), with
            0 <= near < far.
        n_rays: R >= 1; n_samples: S >= 1.
        perturb: random offsets (True) or the centres (False).
        generator: an optional ``torch.Generator`` for the offsets (reproducible draws).

    Returns:
        t (R, S) float32, sorted along each ray, on the device of ``near`` (or ``far``).

    Raises:
        ValueError: on a bad count, a bad shape of near or far, or near >= far.
    """
    # Hint: torch.rand(shape, generator=generator, device=...) draws the offsets.
    # BEGIN SOLUTION
    n_rays = check_positive_int(n_rays, "n_rays")
    n_samples = check_positive_int(n_samples, "n_samples")
    device = next(
        (v.device for v in (near, far) if isinstance(v, torch.Tensor)),
        generator.device if generator is not None else torch.device("cpu"),
    )
    near = _bounds(near, "near", n_rays, device)
    far = _bounds(far, "far", n_rays, device)
    if bool((near < 0).any()) or bool((far <= near).any()):
        raise ValueError("near and far must satisfy 0 <= near < far on every ray")
    if perturb:
        offsets = torch.rand(
            (n_rays, n_samples), generator=generator, device=device, dtype=torch.float32
        )
    else:
        offsets = torch.full((n_rays, n_samples), 0.5, device=device)
    strata = torch.arange(n_samples, dtype=torch.float32, device=device)
    return near + (strata + offsets) * (far - near) / n_samples
    # END SOLUTION


def volume_render(rgb, sigma, t, rays_d, white_background: bool = False) -> dict:
    """Composite the samples of R rays into pixel colours (the quadrature above).

    Args:
        rgb: (R, S, 3) colours c_i in [0, 1].
        sigma: (R, S) densities sigma_i >= 0, per unit length of the ray.
        t: (R, S) the samples' ray parameters, sorted along each ray.
        rays_d: (R, 3) the rays' directions, not necessarily unit: a step dt along the ray
            covers a distance dt |d|.
        white_background: composite on white, ``rgb + (1 - acc)``, as for the Blender
            scenes loaded with a white background.

    Returns:
        dict with ``rgb`` (R, 3) the pixel colours; ``depth`` (R,) ``sum_i w_i t_i``, the
        expected ray parameter (rays that hit nothing contribute little, so divide by
        ``acc`` for the depth of the surface); ``acc`` (R,) ``sum_i w_i``, the opacity;
        ``weights`` (R, S) the w_i. Differentiable in rgb and sigma.

    Raises:
        ValueError: on shapes that do not match.
    """
    # Hint: torch.cumsum gives sum_{j<=i}; shift it by one sample for the exclusive sum.
    # BEGIN SOLUTION
    sigma = check_tensor(sigma, "sigma", (None, None))
    n_rays, n_samples = sigma.shape
    rgb = check_tensor(rgb, "rgb", (n_rays, n_samples, 3))
    t = check_tensor(t, "t", (n_rays, n_samples))
    rays_d = check_tensor(rays_d, "rays_d", (n_rays, 3))
    last = torch.full_like(t[:, :1], LAST_DELTA)
    delta = torch.cat([t[:, 1:] - t[:, :-1], last], dim=1) * rays_d.norm(dim=-1, keepdim=True)
    optical_depth = sigma * delta
    alpha = 1.0 - torch.exp(-optical_depth)
    # The sum over j < i, by shifting the running sum: subtracting the current sample from
    # an inclusive cumsum would lose everything to the 1e10 of the last sample in float32.
    before = torch.cat([torch.zeros_like(t[:, :1]), torch.cumsum(optical_depth[:, :-1], 1)], 1)
    transmittance = torch.exp(-before)
    weights = transmittance * alpha
    acc = weights.sum(dim=1)
    color = (weights[..., None] * rgb).sum(dim=1)
    if white_background:
        color = color + (1.0 - acc)[:, None]
    return {"rgb": color, "depth": (weights * t).sum(dim=1), "acc": acc, "weights": weights}
    # END SOLUTION


def sample_pdf(bins, weights, n_samples: int, deterministic: bool = False, generator=None):
    """Inverse-transform sampling of the piecewise-constant density given by ``weights``.

    Bin k is the interval [bins[:, k], bins[:, k + 1]], with probability proportional to
    ``weights[:, k] + 1e-5`` (the small constant keeps all-zero weights, e.g. a ray through
    empty space, from dividing by zero: it makes them uniform) and uniform inside.
    The CDF is inverted at u_k = (k + 0.5) / n (``deterministic``) or at sorted uniform
    draws, so the samples come out sorted.

    Args:
        bins: (R, S + 1) sorted bin edges along each ray (the fine pass uses the midpoints
            of the coarse samples).
        weights: (R, S) non-negative weights of the bins (the coarse weights w_i).
        n_samples: how many samples to draw per ray, >= 1.
        deterministic: quantiles instead of random draws (evaluation).
        generator: an optional ``torch.Generator`` for the draws.

    Returns:
        (R, n_samples) float32, sorted, each in [bins[:, 0], bins[:, -1]], and detached
        from the graph: the fine samples are positions, not something to train.

    Raises:
        ValueError: on shapes that do not match, negative weights or n_samples < 1.
    """
    # Hint: torch.searchsorted(cdf, u, right=True) finds the bin of each u.
    # BEGIN SOLUTION
    n_samples = check_positive_int(n_samples, "n_samples")
    weights = check_tensor(weights, "weights", (None, None)).detach()
    n_rays, n_bins = weights.shape
    bins = check_tensor(bins, "bins", (n_rays, n_bins + 1)).detach()
    if bool((weights < 0).any()):
        raise ValueError("weights must be non-negative")
    weights = weights + 1e-5
    pdf = weights / weights.sum(dim=1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, dim=1)], dim=1)
    cdf[:, -1] = 1.0  # exactly, whatever the rounding of the sum
    if deterministic:
        u = (torch.arange(n_samples, dtype=torch.float32, device=bins.device) + 0.5) / n_samples
        u = u.expand(n_rays, n_samples).contiguous()
    else:
        u = torch.rand((n_rays, n_samples), generator=generator, device=bins.device)
        u = torch.sort(u, dim=1).values
    above = torch.searchsorted(cdf, u, right=True).clamp(1, n_bins)  # cdf[above-1] <= u
    below = above - 1
    cdf_below, cdf_above = cdf.gather(1, below), cdf.gather(1, above)
    bins_below, bins_above = bins.gather(1, below), bins.gather(1, above)
    span = cdf_above - cdf_below
    fraction = torch.where(span > 0, (u - cdf_below) / span.clamp_min(1e-12), 0.0)
    return bins_below + fraction.clamp(0.0, 1.0) * (bins_above - bins_below)
    # END SOLUTION
