"""Wheel/rail contact: Hertz law and the beam's Hermite shape functions (Nielsen).

Compression (m, > 0 in contact) at the contact point x_c(t) = x0 + v0 (t - t0):

    delta = w(x_c) + r(x_c) - z_v,     w(x_c) = N(xi) . [w_e, theta_e, w_e+1, theta_e+1]

with N the cubic Hermite shape functions of the rail element e holding x_c,
xi in [0, 1] the position in it, r the rail profile and z_v the wheel's
displacement (all upward). Contact force (N, pushes the wheel up and the rail
down):

    f = k_Hz * delta^1.5  for delta > 0,   0 otherwise (loss of contact).

The same N spread f on the element's nodes as forces and moments (Nielsen &
Igeland 1995), so the contact vector g with delta = g.q + r is also the
generalised-force direction: the equations carry -g f. Hermite interpolation
is C1 along the rail, so w(x_c(t)) is smooth enough for a second-order
integrator as the wheel crosses nodes.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "compression_root",
    "contact_vector",
    "hermite",
    "hertz_force",
    "hertz_static_compression",
    "locate",
]


@numba.njit(cache=True)
def locate(x: float, x_start: float, L_e: float, n_el: int) -> tuple[int, float]:
    """Element index e and local coordinate xi in [0, 1] of abscissa ``x`` on the rail."""
    s = (x - x_start) / L_e
    e = math.floor(s)
    if e < 0:
        e = 0
    elif e > n_el - 1:
        e = n_el - 1
    return e, s - e


@numba.njit(cache=True)
def hermite(xi: float, L: float, out: np.ndarray) -> None:
    """Cubic Hermite shape functions at xi for an element of length L, into ``out`` (4,).

    N1 = 1 - 3xi^2 + 2xi^3, N2 = L(xi - 2xi^2 + xi^3), N3 = 3xi^2 - 2xi^3,
    N4 = L(xi^3 - xi^2): w(xi) = N1 w1 + N2 theta1 + N3 w2 + N4 theta2.
    """
    x2 = xi * xi
    x3 = x2 * xi
    out[0] = 1.0 - 3.0 * x2 + 2.0 * x3
    out[1] = L * (xi - 2.0 * x2 + x3)
    out[2] = 3.0 * x2 - 2.0 * x3
    out[3] = L * (x3 - x2)


@numba.njit(cache=True)
def hertz_force(delta: float, k_hz: float) -> float:
    """f = k_Hz * delta^1.5 for delta > 0, else 0."""
    if delta > 0.0:
        return k_hz * delta * math.sqrt(delta)
    return 0.0


@numba.njit(cache=True)
def compression_root(delta0: float, c: float, k_hz: float, rtol: float, maxit: int):
    """Solve delta + c * k_Hz * delta^1.5 = delta0 for delta (c > 0) by Newton.

    This is the whole Newmark step condensed on the contact: with
    q = q_b - y f (q_b, y from two solves with the effective matrix),
    delta = delta0 - c f(delta) with c = g.y > 0. For delta0 <= 0 the root is
    delta0 itself (no contact). For delta0 > 0 the left side is increasing
    and convex, so Newton from an upper bound of the root converges
    monotonically. Returns (delta, iterations); iterations = -1 if not
    converged to |step| <= rtol * delta within ``maxit``.
    """
    if delta0 <= 0.0:
        return delta0, 0
    ck = c * k_hz
    # both delta0 and (delta0 / ck)^(2/3) bound the root from above
    d = min(delta0, (delta0 / ck) ** (2.0 / 3.0))
    for it in range(1, maxit + 1):
        sq = math.sqrt(d)
        F = d + ck * d * sq - delta0
        dF = 1.0 + 1.5 * ck * sq
        step = F / dF
        d -= step
        if d <= 0.0:  # cannot happen from the right in exact arithmetic; guard rounding
            d = 0.5 * (d + step)
        if abs(step) <= rtol * d:
            return d, it
    return d, -1


def hertz_static_compression(load: float, k_hz: float) -> float:
    """delta = (P / k_Hz)^(2/3): the compression carrying a static load P."""
    return (load / k_hz) ** (2.0 / 3.0) if load > 0.0 else 0.0


def contact_vector(dofs, x: float) -> tuple[np.ndarray, np.ndarray]:
    """The contact vector g at abscissa x: DOF indices (5,) and values (5,).

    delta = g . q + r(x); the rail part is the Hermite shape functions of the
    element holding x, the wheel entry is -1. Pure Python (setup, statics,
    the monolithic reference); the integrator has its own compiled copy.
    """
    e, xi = locate(float(x), dofs.x_start, dofs.element_length, dofs.n_elements)
    n = np.empty(4)
    hermite(xi, dofs.element_length, n)
    idx = np.array(
        [dofs.rail_w[e], dofs.rail_theta[e], dofs.rail_w[e + 1], dofs.rail_theta[e + 1], dofs.wheel]
    )
    return idx, np.array([n[0], n[1], n[2], n[3], -1.0])
