"""all_finite is exactly np.isfinite(a).all(), including where its shortcut cannot decide."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from railcosim.protocol.finite import DOT_LIMIT, all_finite

# +inf and -inf in one array, or finite values whose sum overflows, make numpy warn
# (protocol/finite.py); hypothesis draws such arrays.
pytestmark = pytest.mark.filterwarnings(
    "ignore:invalid value encountered in dot", "ignore:overflow encountered in dot"
)

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, st.integers(0, 300), elements=FLOATS))
def test_matches_isfinite_on_any_float64_array(a: np.ndarray) -> None:
    assert all_finite(a) is bool(np.isfinite(a).all())


@settings(max_examples=100, deadline=None)
@given(arrays(np.float32, st.tuples(st.integers(0, 20), st.integers(1, 3)),
              elements=st.floats(allow_nan=True, allow_infinity=True, width=32)))
def test_matches_isfinite_on_float32_matrices(a: np.ndarray) -> None:
    assert all_finite(a) is bool(np.isfinite(a).all())


@pytest.mark.parametrize("size", [1, 81, DOT_LIMIT, DOT_LIMIT + 1, 100_000])
@pytest.mark.parametrize("bad", [None, np.nan, np.inf, -np.inf])
def test_every_position_and_both_paths(size: int, bad: float | None) -> None:
    rng = np.random.default_rng(size)
    a = rng.standard_normal(size)
    if bad is None:
        assert all_finite(a)
        return
    for i in (0, size // 2, size - 1):
        b = a.copy()
        b[i] = bad
        assert not all_finite(b)


def test_finite_values_whose_sum_overflows_are_finite() -> None:
    # The sum is inf: the shortcut cannot decide and the exact test must run.
    assert all_finite(np.full(10, 1.7e308))
    assert all_finite(np.array([-1.7e308, 1.7e308, 5e-324, -0.0]))
    assert not all_finite(np.array([1e300, np.nan]))
    assert not all_finite(np.array([np.inf, -np.inf]))


@pytest.mark.filterwarnings("error")
def test_a_single_nan_or_infinity_does_not_warn() -> None:
    # What a diverging solver or a bad input produces: rejected without numpy noise.
    for bad in (np.nan, np.inf, -np.inf):
        a = np.ones((81, 2))
        a[40, 1] = bad
        assert not all_finite(a)


def test_other_dtypes_take_the_exact_test() -> None:
    assert all_finite(np.ones(5, dtype=">f8"))
    assert not all_finite(np.array([1.0, np.inf], dtype=">f8"))
    assert not all_finite(np.array([np.nan], dtype=np.float32))


def test_non_contiguous_and_multidimensional_views() -> None:
    a = np.arange(24.0).reshape(4, 6)[:, ::2]
    assert all_finite(a)
    a = a.copy()
    a[3, 2] = np.inf
    assert not all_finite(a[:, 1:])  # the column holding it
    assert all_finite(a[:, :2])
