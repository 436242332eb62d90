"""Input validation shared by every exercise.

Each public function of the course checks its arguments up front and raises
``ValueError`` with a message that names the argument, the expected shape and the
shape it got, instead of returning NaN or garbage further down. The helpers here give
every exercise the same wording: arrays (:func:`check_array`), tensors
(:func:`check_tensor`), probabilities such as a RANSAC confidence
(:func:`check_probability`), thresholds and tolerances (:func:`check_positive_finite`),
counts such as a number of iterations (:func:`check_positive_int`), matrices that must
not be all zeros (:func:`check_nonzero`) and intrinsic matrices (:func:`check_intrinsics`).
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

# The kinds of NumPy dtype accepted as numbers: bool, signed and unsigned int, float.
# Strings ("1.5"), complex numbers, objects and dates are refused, not converted.
NUMERIC_KINDS = "biuf"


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
    algorithm). Only real numbers are accepted (bool, int, unsigned or float values):
    numeric strings such as ``"1.5"`` and complex values are refused, not converted (a
    conversion would read the strings and drop the imaginary parts). The input is never
    modified; a copy is made only when needed.
    """
    try:
        array = np.asarray(value)
        if array.dtype.kind not in NUMERIC_KINDS:
            raise TypeError(f"got values of type {array.dtype}")
        array = array.astype(dtype, copy=False)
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
            if array.dtype.kind not in NUMERIC_KINDS:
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
    """``value`` as an int of at least ``minimum``, or raise ``ValueError`` naming ``name``.

    For counts such as a number of iterations: a bool, a float (even 2.0) or a string is
    refused, not converted.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value}")
    return int(value)


def _real_number(value, name: str, what: str) -> float:
    """``value`` as a float when it is one real number (not a bool, string or array)."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value.item()
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be {what}, got {type(value).__name__} {value!r}")
    return float(value)


def check_probability(value, name: str) -> float:
    """``value`` as a float strictly between 0 and 1 (e.g. a RANSAC confidence), or raise
    ``ValueError`` naming ``name``: 0, 1, NaN and anything but a real number are refused."""
    p = _real_number(value, name, "a number strictly between 0 and 1")
    if not 0.0 < p < 1.0:  # NaN fails the comparison too
        raise ValueError(f"{name} must be strictly between 0 and 1, got {value!r}")
    return p


def check_positive_finite(value, name: str, *, zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``zero=True``), or raise ``ValueError``
    naming ``name``.

    For thresholds (pixels, distances, angles) and tolerances: NaN, infinity, a bool and
    anything but a real number are refused.
    """
    bound = ">= 0" if zero else "> 0"
    number = _real_number(value, name, f"a finite number {bound}")
    if not np.isfinite(number) or number < 0 or (number == 0 and not zero):
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return number


def check_nonzero(array: np.ndarray, name: str) -> None:
    """Raise ``ValueError`` naming ``name`` when ``array`` is all zeros (e.g. F = 0)."""
    if not np.any(array):
        raise ValueError(f"{name} is all zeros")


def check_intrinsics(value, name: str = "K") -> np.ndarray:
    """``value`` as a (3, 3) float intrinsic matrix, or raise ``ValueError`` naming ``name``.

    Refused: a bad shape, NaN or infinite values, all zeros, a last row other than
    ``(0, 0, 1)`` (to 1e-9), and a singular matrix (smallest singular value below 1e-12
    times the largest).
    """
    K = check_array(value, name, (3, 3))
    check_nonzero(K, name)
    if np.abs(K[2] - (0.0, 0.0, 1.0)).max() > 1e-9:
        raise ValueError(f"{name} must have last row (0, 0, 1), got {K[2]}")
    s = np.linalg.svd(K, compute_uv=False)
    if s[2] <= 1e-12 * s[0]:
        raise ValueError(f"{name} must be invertible, got singular values {s}")
    return K
