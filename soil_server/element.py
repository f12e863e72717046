"""Trilinear 8-node hexahedron on a rectangular box: stiffness and lumped mass.

For a rectangular element the shape functions factor, N_A = phi_a(x) phi_b(y)
phi_c(z), so every integral factors into 1D ones (Hughes, *The Finite Element
Method*, §3.x; sum factorisation): with the 1D element matrices

    m(h) = h/6 [[2, 1], [1, 2]]       int phi_a phi_b
    k(h) = 1/h [[1, -1], [-1, 1]]     int phi_a' phi_b'
    g    = 1/2 [[-1, -1], [1, 1]]     int phi_a' phi_b       (size-independent)

the integral T(p, q)[A, B] = int dN_A/dx_p dN_B/dx_q over the box is the
Kronecker product, along each axis d, of k if d = p = q, g if d = p != q,
g^T if d = q != p, and m otherwise. The isotropic stiffness is

    K_ij = lambda T(i, j) + mu T(j, i) + mu delta_ij sum_d T(d, d),

a fixed combination of these reference products scaled by hx, hy, hz — no
quadrature. Local node order a + 2b + 4c (x fastest); element DOF order is
component-major: 8*c + local node.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hex_lumped_mass", "hex_stiffness", "one_d_matrices"]


def one_d_matrices(h: float) -> dict[str, np.ndarray]:
    """The 1D linear-element matrices m, k, g, gT for an element of length h."""
    g = 0.5 * np.array([[-1.0, -1.0], [1.0, 1.0]])
    return {
        "m": h / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]]),
        "k": 1.0 / h * np.array([[1.0, -1.0], [-1.0, 1.0]]),
        "g": g,
        "gT": g.T.copy(),
    }


def _derivative_product(p: int, q: int, ones: list[dict[str, np.ndarray]]) -> np.ndarray:
    """T(p, q)[A, B] = int dN_A/dx_p * dN_B/dx_q over the element (8 x 8)."""
    factors = []
    for d in range(3):
        if d == p == q:
            factors.append(ones[d]["k"])
        elif d == p:
            factors.append(ones[d]["g"])
        elif d == q:
            factors.append(ones[d]["gT"])
        else:
            factors.append(ones[d]["m"])
    # Local node index a + 2b + 4c: z is the slowest Kronecker factor.
    return np.kron(factors[2], np.kron(factors[1], factors[0]))


def hex_stiffness(h: tuple[float, float, float], lam: float, mu: float) -> np.ndarray:
    """24 x 24 stiffness of an hx x hy x hz trilinear hexahedron, isotropic (lam, mu)."""
    ones = [one_d_matrices(h[d]) for d in range(3)]
    T = [[_derivative_product(p, q, ones) for q in range(3)] for p in range(3)]
    lap = T[0][0] + T[1][1] + T[2][2]
    K = np.zeros((24, 24))
    for i in range(3):
        for j in range(3):
            blk = lam * T[i][j] + mu * T[j][i]
            if i == j:
                blk = blk + mu * lap
            K[8 * i : 8 * i + 8, 8 * j : 8 * j + 8] = blk
    return K


def hex_lumped_mass(h: tuple[float, float, float], rho: float) -> float:
    """Row-sum lumped mass per node of a rectangular hexahedron: rho * hx*hy*hz / 8."""
    return rho * h[0] * h[1] * h[2] / 8.0
