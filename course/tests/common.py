"""Comparisons shared by the autograder's tests."""

from __future__ import annotations

import re

import numpy as np

from course.grader import GradingFailure, expect_value_error


def as_array(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a float array of ``shape`` (None = any), or a failure naming ``name``."""
    if isinstance(value, tuple | list) and len(value) and not np.isscalar(value[0]):
        raise GradingFailure(
            f"{name} should be one array of shape {shape}, got a {type(value).__name__}"
        )
    array = np.asarray(value)
    if array.ndim != len(shape) or any(
        s is not None and s != a for s, a in zip(shape, array.shape, strict=True)
    ):
        raise GradingFailure(f"{name} should have shape {shape}, got {array.shape}")
    if not np.issubdtype(array.dtype, np.number) and array.dtype != bool:
        raise GradingFailure(f"{name} should be numeric, got dtype {array.dtype}")
    return array


def expect_refusal(function, *args, name: str, case: str, **kwargs) -> str:
    """Fail unless ``function(*args, **kwargs)`` raises ``ValueError`` with a message that
    names the argument ``name`` (as a whole word); return the message.

    ``case`` describes the bad input for the student, as for ``expect_value_error``.
    """
    message = expect_value_error(function, *args, case=case, **kwargs)
    if not re.search(rf"\b{re.escape(name)}\b", message):
        function_name = getattr(function, "__name__", "the function")
        raise GradingFailure(
            f"{function_name} with {case} raised ValueError({message!r}); the message should "
            f"name the argument {name}"
        )
    return message


def as_strings(array) -> np.ndarray:
    """``array`` as numeric strings, e.g. ``[["1.5", "2.0"]]``: not an array of numbers."""
    return np.asarray(array).astype(str)


def matrix_distance_up_to_scale(A: np.ndarray, B: np.ndarray) -> float:
    """Frobenius distance between A and B after scaling both to unit norm, up to sign."""
    a = A / np.linalg.norm(A)
    b = B / np.linalg.norm(B)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def describe(values: np.ndarray) -> str:
    """'min 0.01, median 0.12, max 0.5' of an array of values."""
    values = np.asarray(values, dtype=float)
    return f"min {np.min(values):.3g}, median {np.median(values):.3g}, max {np.max(values):.3g}"


def to_numpy(value, name: str, shape: tuple) -> np.ndarray:
    """A tensor (or array) returned by the student as float64 NumPy, with its shape checked."""
    import torch  # here: the SfM modules' tests do not load torch

    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().to(torch.float64).numpy()
    return as_array(value, name, shape).astype(np.float64)


def tensor(array):
    """``array`` as a float32 torch tensor (the NeRF modules' inputs)."""
    import torch

    return torch.tensor(np.asarray(array), dtype=torch.float32)
