"""Extrapolation/interpolation of coupling inputs (railcosim.master.extrapolation)."""

from __future__ import annotations

import numpy as np
import pytest
from railcosim.master.extrapolation import EXTRAPOLATIONS, lagrange_weights
from railcosim.protocol.signals import sample_nodes


@pytest.mark.parametrize("order", sorted(EXTRAPOLATIONS))
def test_reproduces_polynomials_of_its_degree_exactly(order):
    # A Lagrange polynomial through k+1 points of a degree-k polynomial is
    # that polynomial: samples exact to rounding (1e-9 on values ~1e2).
    ex = EXTRAPOLATIONS[order]()
    assert order == ex.ORDER
    rng = np.random.default_rng(order)
    c = rng.normal(size=(order + 1, 3, 2))

    def g(t):
        return sum(c[m] * t**m for m in range(order + 1))

    H = 0.37
    times = [0.5 + j * H for j in range(5)]  # longer history than needed
    t = times[-1]
    s = ex.samples(times, [g(x) for x in times], t, H)
    assert s.shape == (order + 1, 3, 2)
    want = np.stack([g(x) for x in sample_nodes(t, H, order)])
    np.testing.assert_allclose(s, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("order", sorted(EXTRAPOLATIONS))
def test_reduced_order_with_short_history_still_sends_order_plus_one_samples(order):
    ex = EXTRAPOLATIONS[order]()
    s = ex.samples([0.0], [np.array([4.0])], 0.0, 0.1)
    assert s.shape == (order + 1, 1)
    np.testing.assert_array_equal(s, 4.0)  # one point: a hold
    if order >= 2:  # two points: the line through them
        s = ex.samples([0.0, 0.1], [np.array([1.0]), np.array([2.0])], 0.1, 0.1)
        np.testing.assert_allclose(s[:, 0], [2.0, 2.5, 3.0])


@pytest.mark.parametrize("order", sorted(EXTRAPOLATIONS))
def test_extrapolation_error_has_order_k_plus_one(order):
    # |p(tau) - sin(tau)| on [t, t+H] is O(H^(k+1)); slope of the log-log fit
    # over H = 0.04..0.005 (well inside the asymptotic range for sin) within 0.1.
    ex = EXTRAPOLATIONS[order]()
    Hs = np.array([0.04, 0.02, 0.01, 0.005])
    errs = []
    for H in Hs:
        times = [1.0 - j * H for j in range(order, -1, -1)]
        s = ex.samples(times, [np.array(np.sin(x)) for x in times], 1.0, H)
        nodes = sample_nodes(1.0, H, order)
        errs.append(np.max(np.abs(s - np.sin(nodes))) if order else abs(s[0] - np.sin(1 + H)))
    if order == 0:  # the hold's sample is at t itself: exact; its error is at t+H
        errs = [abs(np.sin(1.0) - np.sin(1.0 + H)) for H in Hs]
    slope = np.polyfit(np.log(Hs), np.log(errs), 1)[0]
    assert abs(slope - (order + 1)) < 0.1, slope


def test_interpolation_when_newest_point_is_at_t_plus_h():
    ex = EXTRAPOLATIONS[1]()
    s = ex.samples([0.0, 0.2], [np.array([1.0]), np.array([3.0])], 0.0, 0.2)
    np.testing.assert_allclose(s[:, 0], [1.0, 3.0])


def test_lagrange_weights_partition_of_unity():
    W = lagrange_weights(np.array([0.0, 1.0, 3.0]), np.linspace(-1, 4, 7))
    np.testing.assert_allclose(W.sum(axis=1), 1.0)


def test_empty_history_is_an_error():
    with pytest.raises(ValueError, match="at least one"):
        EXTRAPOLATIONS[0]().samples([], [], 0.0, 1.0)
