"""Module 11: the NeRF MLP, hierarchical rendering of a ray batch, one training step.

The field F(x, d) -> (c, sigma) is an MLP on the positional encodings of the position x and
the view direction d. The density depends on x only (a point is solid or not whatever the
view); the colour also depends on d (highlights move with the viewer). A batch of rays is
rendered twice: a coarse pass on stratified samples, then a fine pass on those samples
plus more drawn where the coarse weights are large; both passes are trained on the
pixels' colours.

Reference: Mildenhall et al., ECCV 2020, sec. 5 and appendix A (the 8 x 256 MLP with a
skip connection at the fifth layer, density from the position only, colour from a 128-wide
layer that also sees the direction); J. Barron et al., "Mip-NeRF", ICCV 2021, appendix
(softplus density: ReLU's zero gradient can kill the density at initialisation).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course.provided.checks import check_positive_int, check_tensor
from course.provided.metrics import psnr

from .encoding import encoded_size, positional_encoding
from .rendering import sample_along_rays, sample_pdf, volume_render

# softplus(raw + DENSITY_SHIFT): positive, with a gradient everywhere, and a small initial
# density (about 0.3 per unit length) so that rays start mostly transparent (mip-NeRF).
DENSITY_SHIFT = -1.0


class NeRF(nn.Module):
    """The NeRF MLP.

    Layers (``depth`` Linear layers of ``width`` with ReLU on gamma(x); after the layers
    whose 0-based index is in ``skips`` the encoded input is concatenated again):

        gamma(x) -> [Linear(width), ReLU] x depth -> h
        sigma = softplus(Linear(h -> 1) - 1)                     (x only: not d)
        rgb   = sigmoid(Linear(ReLU(Linear([Linear(h), gamma(d / |d|)] -> width // 2)) -> 3))

    Args:
        depth: number of layers on the position, >= 1 (8 in the paper).
        width: their width, >= 2 (256 in the paper).
        skips: indices i (0 <= i < depth - 1) after which gamma(x) is concatenated to the
            features (the paper's (4,)).
        pos_freqs: L of the position's encoding (10); dir_freqs: L of the direction's (4).

    Raises:
        ValueError: on a bad size or a skip index outside [0, depth - 1).
    """

    def __init__(self, depth=8, width=256, skips=(4,), pos_freqs=10, dir_freqs=4):
        super().__init__()
        # BEGIN SOLUTION
        self.depth = check_positive_int(depth, "depth")
        self.width = check_positive_int(width, "width", minimum=2)
        self.pos_freqs = check_positive_int(pos_freqs, "pos_freqs", minimum=0)
        self.dir_freqs = check_positive_int(dir_freqs, "dir_freqs", minimum=0)
        self.skips = tuple(int(i) for i in skips)
        bad = [i for i in self.skips if not 0 <= i < self.depth - 1]
        if bad:
            raise ValueError(
                f"skips must be layer indices in [0, {self.depth - 1}) for depth {self.depth},"
                f" got {bad}"
            )
        x_size, d_size = encoded_size(3, self.pos_freqs), encoded_size(3, self.dir_freqs)
        sizes = [x_size] + [width + (x_size if i in self.skips else 0) for i in range(depth - 1)]
        self.layers = nn.ModuleList(nn.Linear(n, width) for n in sizes)
        self.sigma_head = nn.Linear(width, 1)
        self.feature = nn.Linear(width, width)
        self.view = nn.Linear(width + d_size, width // 2)
        self.rgb_head = nn.Linear(width // 2, 3)
        # END SOLUTION

    def forward(self, x, d) -> tuple[torch.Tensor, torch.Tensor]:
        """The field at positions ``x`` seen along directions ``d``.

        Args:
            x: (..., 3) positions; d: (..., 3) view directions (any length: they are
                normalised here), the same leading shape as x.

        Returns:
            ``(rgb, sigma)``: rgb (..., 3) in [0, 1] and sigma (...,) >= 0, the density
            (per unit length), which depends on x only.

        Raises:
            ValueError: if x or d is not (..., 3) or their shapes differ.
        """
        # BEGIN SOLUTION
        if x.shape[-1:] != (3,) or d.shape != x.shape:
            raise ValueError(
                f"x and d must both have shape (..., 3), got {tuple(x.shape)} and {tuple(d.shape)}"
            )
        gamma_x = positional_encoding(x, self.pos_freqs)
        h = gamma_x
        for i, layer in enumerate(self.layers):
            h = F.relu(layer(h))
            if i in self.skips:
                h = torch.cat([gamma_x, h], dim=-1)
        sigma = F.softplus(self.sigma_head(h)[..., 0] + DENSITY_SHIFT)
        gamma_d = positional_encoding(F.normalize(d, dim=-1), self.dir_freqs)
        h = F.relu(self.view(torch.cat([self.feature(h), gamma_d], dim=-1)))
        return torch.sigmoid(self.rgb_head(h)), sigma
        # END SOLUTION


# BEGIN SOLUTION
def _query(model, rays_o, rays_d, t, white_background) -> dict:
    """Evaluate ``model`` at the samples ``t`` (R, S) of the rays and composite them."""
    points = rays_o[:, None, :] + t[..., None] * rays_d[:, None, :]  # (R, S, 3)
    directions = rays_d[:, None, :].expand_as(points)
    rgb, sigma = model(points, directions)
    result = volume_render(rgb, sigma, t, rays_d, white_background=white_background)
    result["t"] = t
    return result


# END SOLUTION


def render_rays(
    coarse,
    fine,
    rays_o,
    rays_d,
    near,
    far,
    n_coarse: int,
    n_fine: int,
    perturb: bool = True,
    white_background: bool = False,
    generator=None,
) -> dict:
    """Hierarchical volume rendering of a batch of R rays (NeRF sec. 5.2).

    1. Coarse pass: ``n_coarse`` stratified samples in [near, far]
       (``sample_along_rays``), evaluated by ``coarse`` and composited (``volume_render``).
    2. Fine pass (when ``n_fine > 0``): ``n_fine`` samples drawn from the coarse weights
       (``sample_pdf`` on the midpoints of the coarse samples as bin edges, with the
       weights of the inner samples ``weights[:, 1:-1]``), merged with the coarse samples
       and sorted; all ``n_coarse + n_fine`` are evaluated by ``fine`` and composited.

    Args:
        coarse: the coarse field, called as ``coarse(x, d) -> (rgb, sigma)`` on (R, S, 3)
            positions and directions (a ``NeRF``, or anything that behaves like one).
        fine: the fine field; ``None`` lets ``coarse`` render the fine pass too (one
            network for both passes, as mip-NeRF).
        rays_o, rays_d: (R, 3) origins and directions (not necessarily unit).
        near, far: numbers or (R,) tensors.
        n_coarse: samples per ray of the coarse pass, >= 2 (sample_pdf needs a bin);
            n_fine: extra samples of the fine pass, >= 0 (0: no fine pass).
        perturb: stratified offsets and random fine samples (training); False gives
            the strata's centres and the CDF's quantiles (evaluation, deterministic).
        white_background: composite on white (the Blender scenes).
        generator: an optional ``torch.Generator`` for every random draw.

    Returns:
        ``{"coarse": pass, "fine": pass}`` (no ``"fine"`` when ``n_fine == 0``), each pass
        the dict of ``volume_render`` (rgb, depth, acc, weights) plus ``t``, its samples.

    Raises:
        ValueError: on bad shapes or counts.
    """
    # BEGIN SOLUTION
    rays_o = check_tensor(rays_o, "rays_o", (None, 3))
    rays_d = check_tensor(rays_d, "rays_d", (rays_o.shape[0], 3))
    n_coarse = check_positive_int(n_coarse, "n_coarse", minimum=2)
    n_fine = check_positive_int(n_fine, "n_fine", minimum=0)
    n_rays = rays_o.shape[0]
    if isinstance(near, torch.Tensor):
        near = near.to(rays_o.device)
    else:
        near = torch.tensor(float(near), device=rays_o.device)
    t = sample_along_rays(near, far, n_rays, n_coarse, perturb, generator=generator)
    result = {"coarse": _query(coarse, rays_o, rays_d, t, white_background)}
    if n_fine > 0:
        middles = 0.5 * (t[:, 1:] + t[:, :-1])  # (R, S - 1) edges of S - 2 bins
        weights = result["coarse"]["weights"][:, 1:-1]
        t_fine = sample_pdf(
            middles, weights, n_fine, deterministic=not perturb, generator=generator
        )
        t_all = torch.sort(torch.cat([t, t_fine], dim=1), dim=1).values
        model = coarse if fine is None else fine
        result["fine"] = _query(model, rays_o, rays_d, t_all, white_background)
    return result
    # END SOLUTION


def train_step(
    coarse,
    fine,
    optimizer,
    rays_o,
    rays_d,
    target_rgb,
    near,
    far,
    n_coarse: int,
    n_fine: int,
    white_background: bool = False,
    generator=None,
) -> dict:
    """One optimisation step on a batch of R rays.

    Zero the gradients, render the batch with ``render_rays`` (``perturb=True``), take the
    loss = MSE(coarse rgb, target) + MSE(fine rgb, target) (both passes are trained: the
    coarse one must learn where to put the fine samples), back-propagate, and step.

    Args:
        coarse, fine, rays_o, rays_d, near, far, n_coarse, n_fine, white_background,
            generator: as for ``render_rays``.
        optimizer: a ``torch.optim`` optimizer over the parameters of both networks.
        target_rgb: (R, 3) the pixels' true colours.

    Returns:
        dict of floats: ``loss`` (the sum that was minimised), ``loss_coarse``,
        ``loss_fine`` (equal to ``loss_coarse`` with no fine pass), and ``psnr`` (dB) of
        the final pass (fine, else coarse), all measured before the step.

    Raises:
        ValueError: on bad shapes, and on a loss that is not finite (nothing is stepped).
    """
    # BEGIN SOLUTION
    rays_o = check_tensor(rays_o, "rays_o", (None, 3))
    target_rgb = check_tensor(target_rgb, "target_rgb", (rays_o.shape[0], 3)).to(rays_o.device)
    optimizer.zero_grad(set_to_none=True)
    result = render_rays(
        coarse, fine, rays_o, rays_d, near, far, n_coarse=n_coarse, n_fine=n_fine,
        perturb=True, white_background=white_background, generator=generator,
    )  # fmt: skip
    loss_coarse = F.mse_loss(result["coarse"]["rgb"], target_rgb)
    loss_fine = F.mse_loss(result["fine"]["rgb"], target_rgb) if "fine" in result else None
    loss = loss_coarse if loss_fine is None else loss_coarse + loss_fine
    if not bool(torch.isfinite(loss)):
        raise ValueError(f"the loss is not finite ({float(loss)}): nothing was stepped")
    loss.backward()
    optimizer.step()
    final = loss_coarse if loss_fine is None else loss_fine
    return {
        "loss": float(loss.detach()),
        "loss_coarse": float(loss_coarse.detach()),
        "loss_fine": float(final.detach()),
        "psnr": psnr(final.detach()),
    }
    # END SOLUTION
