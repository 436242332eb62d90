"""The input checks shared by every exercise (course/provided/checks.py)."""

from __future__ import annotations

import numpy as np
import pytest

from course.provided.checks import (
    check_array,
    check_intrinsics,
    check_nonzero,
    check_positive_finite,
    check_positive_int,
    check_probability,
    check_tensor,
)


@pytest.mark.parametrize(
    "value",
    [
        "1.5",
        ["1", "2"],
        np.array([["1.5", "2.0"]]),
        np.array([1.0, 2.0]).astype(str),
        [b"1", b"2"],
        [1.0 + 2.0j, 3.0],
        np.array([1.0, 2.0]) + 0j,  # complex, even with no imaginary part
        np.array([1, 2], dtype=object),
        np.array(["2024-01-01"], dtype="datetime64[D]"),
    ],
    ids=repr,
)
def test_check_array_refuses_values_that_are_not_real_numbers(value):
    with pytest.raises(ValueError, match=r"^x must be a numeric array of shape .*got values of"):
        check_array(value, "x", np.shape(value))


def test_check_array_accepts_bool_int_unsigned_and_float():
    for dtype in (bool, np.int8, np.int64, np.uint16, np.float32, np.float64):
        array = check_array(np.ones((2, 3), dtype=dtype), "x", (None, 3))
        assert array.dtype == np.float64 and array.shape == (2, 3)
        np.testing.assert_array_equal(array, np.ones((2, 3)))
    assert check_array([[1, 2.5]], "x", (1, 2)).tolist() == [[1.0, 2.5]]


def test_check_array_copies_only_when_needed_and_never_modifies_the_input():
    x = np.arange(6.0).reshape(3, 2)
    assert check_array(x, "x", (None, 2)) is x
    ints = np.arange(6).reshape(3, 2)
    converted = check_array(ints, "x", (None, 2))
    converted[0, 0] = 99.0
    assert ints[0, 0] == 0


def test_check_array_still_names_shape_and_nan_problems():
    with pytest.raises(ValueError, match=r"^x1 must have shape \(N, 2\), got \(3, 3\)$"):
        check_array(np.zeros((3, 3)), "x1", (None, 2))
    with pytest.raises(ValueError, match="^x1 contains NaN or infinite values$"):
        check_array([[np.nan, 1.0]], "x1", (None, 2))
    with pytest.raises(ValueError, match="^x1 must be a numeric array of shape"):
        check_array([[1.0, 2.0], [3.0]], "x1", (None, 2))  # ragged


def test_check_tensor_refuses_the_same_values():
    pytest.importorskip("torch")
    for value in (["1", "2"], [1.0 + 2.0j, 3.0]):
        with pytest.raises(ValueError, match="^t must be a numeric tensor"):
            check_tensor(value, "t", (2,))


@pytest.mark.parametrize("value", [0.0, 1.0, -0.1, 1.5, np.nan, np.inf, "0.5", None, True, [0.5]])
def test_check_probability_refuses(value):
    with pytest.raises(ValueError, match="^confidence must be"):
        check_probability(value, "confidence")


def test_check_probability_accepts_numbers_strictly_between_0_and_1():
    for value in (0.999, 1e-9, np.float32(0.5), np.array(0.25)):
        assert check_probability(value, "confidence") == pytest.approx(float(value))
        assert type(check_probability(value, "confidence")) is float


@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf, -np.inf, "3", None, True, [3.0]])
def test_check_positive_finite_refuses(value):
    with pytest.raises(ValueError, match="^threshold must be a finite number > 0"):
        check_positive_finite(value, "threshold")


def test_check_positive_finite_accepts_and_may_allow_zero():
    assert check_positive_finite(3, "threshold") == 3.0
    assert check_positive_finite(np.float64(0.5), "threshold") == 0.5
    assert check_positive_finite(np.array(2.0), "threshold") == 2.0
    assert check_positive_finite(0.0, "tolerance", zero=True) == 0.0
    for value in (-1e-9, np.nan, np.inf):
        with pytest.raises(ValueError, match="^tolerance must be a finite number >= 0"):
            check_positive_finite(value, "tolerance", zero=True)


@pytest.mark.parametrize("value", [0, -1, 2.0, 2.5, True, "10", None])
def test_check_positive_int_refuses_iteration_counts(value):
    with pytest.raises(ValueError, match="^max_iters must be"):
        check_positive_int(value, "max_iters")


def test_check_positive_int_accepts_integers():
    assert check_positive_int(np.int64(5), "max_iters") == 5
    assert check_positive_int(0, "n", minimum=0) == 0


def test_check_nonzero():
    check_nonzero(np.eye(3), "F")
    with pytest.raises(ValueError, match="^F is all zeros$"):
        check_nonzero(np.zeros((3, 3)), "F")


def test_check_intrinsics():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(check_intrinsics(K), K)
    last_row_2 = K.copy()
    last_row_2[2, 2] = 2.0
    skewed = K.copy()
    skewed[2, 0] = 1e-3
    rank_2 = K.copy()
    rank_2[1] = K[0]
    for bad, message in (
        (np.zeros((3, 3)), "^K is all zeros$"),
        (last_row_2, r"^K must have last row \(0, 0, 1\)"),
        (skewed, r"^K must have last row \(0, 0, 1\)"),
        (rank_2, "^K must be invertible"),
        (K[:2], r"^K must have shape \(3, 3\)"),
        (K.astype(str), "^K must be a numeric array"),
        (K + 1j, "^K must be a numeric array"),
    ):
        with pytest.raises(ValueError, match=message):
            check_intrinsics(bad)
    with pytest.raises(ValueError, match="^K2 is all zeros$"):
        check_intrinsics(np.zeros((3, 3)), "K2")
