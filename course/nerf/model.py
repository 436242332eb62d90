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

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/nerf/model.py by `python -m solutions.make_stubs`.)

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
        raise NotImplementedError("NeRF.__init__ in course/nerf/model.py is not implemented yet")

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
        raise NotImplementedError("NeRF.forward in course/nerf/model.py is not implemented yet")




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
    raise NotImplementedError("render_rays in course/nerf/model.py is not implemented yet")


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
    raise NotImplementedError("train_step in course/nerf/model.py is not implemented yet")
