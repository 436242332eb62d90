"""Input validation shared by every exercise.

Each public function of the course checks its arguments up front and raises
``ValueError`` with a message that names the argument, the expected shape and the
shape it got, instead of returning NaN or garbage further down.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _shape_text(shape: Sequence[int | None]) -> str:
    return (
        "("
        + ", ".join("N" if s is None else str(s) for s in shape)
        + ("," if len(shape) == 1 else "")
        + ")"
    )


def _check_shape(actual, name: str, shape: Sequence[int | None]) -> None:
    """Raise ``ValueError`` unless ``actual`` matches ``shape`` (None: any size)."""
    if len(actual) != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, actual, strict=True)
    ):
        raise ValueError(f"{name} must have shape {_shape_text(shape)}, got {tuple(actual)}")


def check_array(
    value,
    name: str,
    shape: Sequence[int | None],
    *,
    min_rows: int = 0,
    finite: bool = True,
    dtype=np.float64,
) -> np.ndarray:
    """Return ``value`` as a float array of the given shape, or raise ``ValueError``.

    ``shape`` may use ``None`` for a free dimension, e.g. ``(None, 2)`` for N pixels.
    ``min_rows`` is the fewest rows the first axis may have (e.g. 8 for the 8-point
    algorithm). The input is never modified; a copy is made only when needed.
    """
    try:
        array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{name} must be a numeric array of shape {_shape_text(shape)}: {error}"
        ) from None
    _check_shape(array.shape, name, shape)
    if array.ndim and array.shape[0] < min_rows:
        raise ValueError(f"{name} needs at least {min_rows} rows, got {array.shape[0]}")
    if finite and not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


def check_same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    """Raise ``ValueError`` unless ``a`` and ``b`` have the same number of rows."""
    if len(a) != len(b):
        raise ValueError(
            f"{name_a} and {name_b} must have the same number of rows, got {len(a)} and {len(b)}"
        )


def check_rng(rng) -> np.random.Generator:
    """``None`` -> a fresh generator, an int -> a seeded one, a Generator -> itself."""
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    if isinstance(rng, np.random.Generator):
        return rng
    raise ValueError(
        f"rng must be None, an int seed or a numpy Generator, got {type(rng).__name__}"
    )


def check_tensor(value, name: str, shape: Sequence[int | None], *, finite: bool = True, dtype=None):
    """Return ``value`` as a float torch tensor of the given shape, or raise ``ValueError``.

    The NeRF counterpart of :func:`check_array`: ``shape`` may use ``None`` for a free
    dimension. ``dtype`` is the floating type wanted, float32 when ``None``. A tensor of
    that type comes back as it is (same device, still in the autograd graph); any other
    tensor, NumPy array or nested list is converted (on the tensor's device). The input
    is never modified.
    """
    import torch  # here, so that the SfM modules do not load torch

    dtype = torch.float32 if dtype is None else dtype
    if isinstance(value, torch.Tensor):
        if value.is_complex():
            raise ValueError(f"{name} must be a real tensor, got {value.dtype}")
        tensor = value if value.dtype == dtype else value.to(dtype)
    else:
        try:
            array = np.asarray(value)
            if array.dtype.kind not in "biuf":
                raise TypeError(f"got values of type {array.dtype}")
            tensor = torch.as_tensor(array.astype(np.float64)).to(dtype)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"{name} must be a numeric tensor of shape {_shape_text(shape)}: {error}"
            ) from None
    _check_shape(tensor.shape, name, shape)
    if finite and not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name} contains NaN or infinite values")
    return tensor


def check_positive_int(value, name: str, minimum: int = 1) -> int:
    """``value`` as an int of at least ``minimum``, or raise ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)
