"""Module 9 (part 2): positional encoding.

An MLP fed raw coordinates learns only smooth functions of them (its spectral bias); fed
sines and cosines of the coordinates at octave-spaced frequencies it can fit fine detail.
NeRF encodes each 3D position with 10 frequencies and each view direction with 4.

Reference: Mildenhall et al., ECCV 2020, sec. 5.1, eq. 4; M. Tancik et al., "Fourier
Features Let Networks Learn High Frequency Functions in Low Dimensional Domains",
NeurIPS 2020.
"""

# Exercise: replace each `raise NotImplementedError(...)` below with your code.
# (Generated from solutions/nerf/encoding.py by `python -m solutions.make_stubs`.)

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
    raise NotImplementedError("positional_encoding in course/nerf/encoding.py is not implemented yet")
