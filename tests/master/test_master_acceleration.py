"""The accelerations of the coupling iteration, on maps whose fixed point is known exactly.

Reference: a linear map S(x) = A x + b has the fixed point x* = (I - A)^-1 b
(numpy.linalg.solve, independent of the code under test). Every registered
acceleration must reach it on a contracting map; the claims each one makes in
master/acceleration.py are checked on their own terms:

* constant: the error contracts by exactly |1 - omega (1 - a)| per update on
  a scalar map S(x) = a x + b;
* aitken: exact after its second update on a scalar linear map (the secant
  through two residuals of a line hits its root);
* iqn-ils: on an m-dimensional linear map, at most m + 1 updates to reach
  x* to rounding (the least-squares inverse Jacobian is exact once m
  independent differences are in; Degroote et al. 2009); with ``reuse`` the
  next macro step on the same linear part converges in one update;
* weights make the iterates independent of the units: a component measured
  in a unit 1e6 times smaller, with its weight 1e6 times smaller, gives the
  same iterates in that unit.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from railcosim.master.acceleration import ACCELERATIONS, IQNILS, Aitken, ConstantRelaxation


def iterate(acc, A, b, x0, n):
    xs = [x0]
    x = x0
    for _ in range(n):
        x = acc.next(x, A @ x + b)
        xs.append(x)
    return xs


def contracting_map(m, seed, radius=0.6):
    """A random linear map of the given spectral radius and its exact fixed point."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, m))
    A *= radius / max(abs(np.linalg.eigvals(A)))  # spectral radius: < 1 contracts
    b = rng.standard_normal(m)
    return A, b, np.linalg.solve(np.eye(m) - A, b)


@pytest.mark.parametrize("name", sorted(ACCELERATIONS))
def test_every_acceleration_reaches_the_fixed_point_of_a_contraction(name):
    A, b, xstar = contracting_map(4, seed=1)
    # Aitken's single factor is for scalar-like (Gauss-Seidel) maps; it still
    # converges on this mildly non-normal contraction, only slower.
    acc = ACCELERATIONS[name](omega=0.5)
    xs = iterate(acc, A, b, np.zeros(4), 200)
    assert np.linalg.norm(xs[-1] - xstar) < 1e-10 * np.linalg.norm(xstar)


def test_constant_relaxation_contracts_at_its_theoretical_rate():
    a, b, omega = 0.3, 2.0, 0.5
    xstar = b / (1 - a)
    acc = ConstantRelaxation(omega)
    xs = iterate(acc, np.array([[a]]), np.array([b]), np.zeros(1), 6)
    errs = [abs(float(x[0]) - xstar) for x in xs]
    rate = abs(1 - omega * (1 - a))
    for e0, e1 in itertools.pairwise(errs):
        assert e1 == pytest.approx(rate * e0, rel=1e-12)


def test_aitken_is_exact_after_two_updates_on_a_scalar_line():
    a, b = -0.9, 1.0  # the slowly alternating kind plain iteration struggles with
    xstar = b / (1 - a)
    acc = Aitken(omega=0.5)
    xs = iterate(acc, np.array([[a]]), np.array([b]), np.zeros(1), 2)
    assert abs(float(xs[2][0]) - xstar) < 1e-14
    assert acc.current == pytest.approx(1 / (1 - a), rel=1e-12)  # the optimal factor


@pytest.mark.parametrize("m", [1, 3, 6])
def test_iqn_ils_solves_a_linear_map_in_m_plus_one_updates(m):
    # radius 1.5: even a map that plain fixed-point iteration diverges on
    A, b, xstar = contracting_map(m, seed=m, radius=1.5)
    acc = IQNILS(omega=0.5)
    xs = iterate(acc, A, b, np.zeros(m), m + 1)
    assert np.linalg.norm(xs[-1] - xstar) < 1e-9 * np.linalg.norm(xstar)


def test_start_forgets_the_previous_macro_step():
    A, b, _ = contracting_map(2, seed=3)
    acc = IQNILS(omega=0.5)
    iterate(acc, A, b, np.zeros(2), 3)
    acc.start()
    x1 = acc.next(np.zeros(2), b)  # first update after start: plain relaxation again
    np.testing.assert_allclose(x1, 0.5 * b)


@pytest.mark.parametrize("name", sorted(ACCELERATIONS))
def test_bad_calls_are_refused_by_name(name):
    cls = ACCELERATIONS[name]
    for bad in (0.0, -0.5, 2.5, float("nan")):
        with pytest.raises(ValueError, match="omega must be in"):
            cls(omega=bad)
    acc = cls(omega=1.0)
    with pytest.raises(ValueError, match="1-D of one size"):
        acc.next(np.zeros(2), np.zeros(3))
    acc.next(np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match="interface size changed"):
        acc.next(np.zeros(3), np.ones(3))


def test_iqn_ils_reuse_carries_the_jacobian_to_the_next_macro_step():
    A, b, _ = contracting_map(3, seed=7, radius=0.9)
    acc = IQNILS(omega=0.5, reuse=1)
    iterate(acc, A, b, np.zeros(3), 4)  # macro step 1: learns A
    acc.start()
    b2 = b + 1.0  # macro step 2: same linear part, another fixed point
    x2 = np.linalg.solve(np.eye(3) - A, b2)
    xs = iterate(acc, A, b2, np.ones(3), 1)
    assert np.linalg.norm(xs[1] - x2) < 1e-9 * np.linalg.norm(x2)
    plain = IQNILS(omega=0.5)  # without reuse the first update is a mere relaxation
    assert np.linalg.norm(iterate(plain, A, b2, np.ones(3), 1)[1] - x2) > 1e-2


@pytest.mark.parametrize("name", sorted(ACCELERATIONS))
def test_weights_make_the_iterates_independent_of_units(name):
    A, b, _ = contracting_map(3, seed=11, radius=0.8)
    D = np.diag([1.0, 1e6, 1.0])  # component 1 in micro-units
    Ad, bd = D @ A @ np.linalg.inv(D), D @ b
    w = 1.0 / np.diag(D)
    plain, scaled = ACCELERATIONS[name](omega=0.5), ACCELERATIONS[name](omega=0.5)
    x, y = np.zeros(3), np.zeros(3)
    for _ in range(5):
        x = plain.next(x, A @ x + b)
        y = scaled.next(y, Ad @ y + bd, w)
        np.testing.assert_allclose(np.linalg.inv(D) @ y, x, rtol=1e-9, atol=1e-12)


def test_bad_weights_and_reuse_are_refused():
    acc = IQNILS(omega=0.5)
    with pytest.raises(ValueError, match="weights must be positive"):
        acc.next(np.zeros(2), np.ones(2), np.array([1.0, 0.0]))
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="reuse must be an integer"):
            IQNILS(reuse=bad)
