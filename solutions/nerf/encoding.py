"""Module 9 (part 2): positional encoding.

An MLP fed raw coordinates learns only smooth functions of them (its spectral bias); fed
sines and cosines of the coordinates at octave-spaced frequencies it can fit fine detail.
NeRF encodes each 3D position with 10 frequencies and each view direction with 4.

Reference: Mildenhall et al., ECCV 2020, sec. 5.1, eq. 4; M. Tancik et al., "Fourier
Features Let Networks Learn High Frequency Functions in Low Dimensional Domains",
NeurIPS 2020.
"""

from __future__ import annotations

import math

import torch

from course.provided.checks import check_positive_int


def encoded_size(dims: int, num_freqs: int, include_input: bool = True) -> int:
    """The length of ``positional_encoding``'s last axis for ``dims`` input coordinates."""
    return dims * (2 * num_freqs + (1 if include_input else 0))


def positional_encoding(x, num_freqs: int, include_input: bool = True) -> torch.Tensor:
    """gamma(x): sines and cosines of x at the frequencies 2^0 pi, ..., 2^(L-1) pi.

    Along the last axis the output is
    ``[x, sin(2^0 pi x), cos(2^0 pi x), sin(2^1 pi x), cos(2^1 pi x), ...,
    sin(2^(L-1) pi x), cos(2^(L-1) pi x)]``, where each term holds all D coordinates
    (so for D = 3 it starts ``x0, x1, x2, sin(pi x0), sin(pi x1), sin(pi x2), cos(pi x0)``).

    Args:
        x: (..., D) float32 tensor (any number of leading axes, D >= 1).
        num_freqs: L, the number of frequencies, >= 0 (0 with ``include_input`` gives x).
        include_input: whether x itself comes first (as NeRF does).

    Returns:
        (..., D * (2 L + 1)) float32, or (..., 2 L D) without the input; differentiable in x.

    Raises:
        ValueError: if x is not a float tensor with a last axis, or num_freqs < 0, or
        the result would be empty.
    """
    # BEGIN SOLUTION
    num_freqs = check_positive_int(num_freqs, "num_freqs", minimum=0)
    if not isinstance(x, torch.Tensor):
        x = torch.as_tensor(x, dtype=torch.float32)
    if x.ndim < 1 or x.shape[-1] < 1:
        raise ValueError(f"x must have shape (..., D) with D >= 1, got {tuple(x.shape)}")
    if not torch.is_floating_point(x):
        x = x.to(torch.float32)
    if num_freqs == 0 and not include_input:
        raise ValueError("num_freqs = 0 without include_input encodes nothing")
    freqs = math.pi * 2.0 ** torch.arange(num_freqs, dtype=x.dtype, device=x.device)  # (L,)
    angles = x[..., None, :] * freqs[:, None]  # (..., L, D)
    terms = torch.stack([torch.sin(angles), torch.cos(angles)], dim=-2)  # (..., L, 2, D)
    encoded = terms.reshape(*x.shape[:-1], 2 * num_freqs * x.shape[-1])
    return torch.cat([x, encoded], dim=-1) if include_input else encoded
    # END SOLUTION
