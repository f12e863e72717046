"""Element matrices and the matrix-free kernel against independent constructions.

References: the 24x24 hexahedron stiffness by 2x2x2 Gauss quadrature of B^T D B
(the textbook route, exact for trilinear shape functions on a box), rigid-body
modes, and the global K assembled element by element with scipy COO — the
kernel and the stencil CSR must reproduce that matrix to round-off.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from railcosim.soil_server.assembly import (
    assemble_stiffness,
    lumped_mass,
    stiffness_csr,
    type_tables,
)
from railcosim.soil_server.boundary import Faces
from railcosim.soil_server.element import hex_stiffness
from railcosim.soil_server.kernels import stencil_apply
from railcosim.soil_server.mesh import BoxMesh
from railcosim.soil_server.parameters import Material

MAT = Material(E=155e6, nu=0.25, rho=1540.0)


def gauss_hex_stiffness(h, lam, mu):
    """K_e = sum over 2x2x2 Gauss points of B^T D B |J| w (engineering strain order)."""
    D = np.zeros((6, 6))
    D[:3, :3] = lam
    D[np.arange(3), np.arange(3)] += 2 * mu
    D[np.arange(3, 6), np.arange(3, 6)] = mu
    g = [(1 - 1 / np.sqrt(3)) / 2, (1 + 1 / np.sqrt(3)) / 2]  # points on [0, 1]
    K = np.zeros((24, 24))
    for xi, eta, zeta in itertools.product(g, g, g):
        B = np.zeros((6, 24))
        for c, b, a in itertools.product((0, 1), (0, 1), (0, 1)):
            A = a + 2 * b + 4 * c
            fx = xi if a else 1 - xi
            fy = eta if b else 1 - eta
            fz = zeta if c else 1 - zeta
            dx = (1 if a else -1) / h[0] * fy * fz
            dy = (1 if b else -1) / h[1] * fx * fz
            dz = (1 if c else -1) / h[2] * fx * fy
            ux, uy, uz = A, 8 + A, 16 + A
            B[0, ux], B[1, uy], B[2, uz] = dx, dy, dz
            B[3, ux], B[3, uy] = dy, dx  # gamma_xy
            B[4, uy], B[4, uz] = dz, dy  # gamma_yz
            B[5, ux], B[5, uz] = dz, dx  # gamma_xz
        K += B.T @ D @ B * (h[0] * h[1] * h[2]) / 8.0
    return K


@pytest.mark.parametrize("h", [(1.0, 1.0, 1.0), (0.3, 0.25, 0.2), (2.0, 0.5, 1.0)])
def test_hex_stiffness_matches_gauss_quadrature(h):
    Ke = hex_stiffness(h, MAT.lam, MAT.mu)
    ref = gauss_hex_stiffness(h, MAT.lam, MAT.mu)
    # Both are exact for the box element: equal to round-off.
    np.testing.assert_allclose(Ke, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_hex_stiffness_rigid_body_modes():
    h = (0.3, 0.25, 0.2)
    Ke = hex_stiffness(h, MAT.lam, MAT.mu)
    X = np.array([[a * h[0], b * h[1], c * h[2]] for c in (0, 1) for b in (0, 1) for a in (0, 1)])
    modes = []
    for d in range(3):  # translations
        m = np.zeros((3, 8))
        m[d] = 1.0
        modes.append(m.ravel())
    for p, q in ((0, 1), (1, 2), (0, 2)):  # rotations u_p = -x_q, u_q = x_p
        m = np.zeros((3, 8))
        m[p], m[q] = -X[:, q], X[:, p]
        modes.append(m.ravel())
    for m in modes:
        assert np.abs(Ke @ m).max() < 1e-9 * np.abs(Ke).max()
    ev = np.linalg.eigvalsh(Ke)
    assert np.sum(ev < 1e-9 * ev.max()) == 6  # exactly six zero-energy modes: no hourglassing


def test_lumped_mass_total():
    mesh = BoxMesh((0.0, 0.0, -1.2), (0.3, 0.25, 0.2), (5, 4, 7))
    m = lumped_mass(mesh, MAT)
    vol = np.prod([e[1] - e[0] for e in mesh.extent])
    np.testing.assert_allclose(m[0].sum(), MAT.rho * vol, rtol=1e-13)


@pytest.mark.parametrize("n,h", [((7, 5, 6), (0.3, 0.25, 0.2)), ((3, 4, 3), (1.0, 1.0, 1.0))])
def test_matrix_free_equals_element_assembly(n, h):
    mesh = BoxMesh((-1.0, 0.0, -2.0), h, n)
    K = assemble_stiffness(mesh, MAT)
    tables = type_tables(mesh.h, MAT, Faces())
    u = np.random.default_rng(1).standard_normal(mesh.shape)
    out = np.empty_like(u)
    stencil_apply(u, out, tables.stencil, tables.sparse_interior)
    ref = (K @ u.ravel()).reshape(mesh.shape)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    Kc = stiffness_csr(mesh, tables)
    assert abs(Kc - K).max() <= 1e-13 * abs(K).max()
    # K is symmetric and annihilates a rigid translation.
    assert abs(Kc - Kc.T).max() <= 1e-13 * abs(K).max()
    t = np.zeros(mesh.shape)
    t[2] = 1.0
    stencil_apply(t, out, tables.stencil, tables.sparse_interior)
    assert np.abs(out).max() < 1e-9 * np.abs(ref).max()


def test_sparse_interior_path_equals_general_path():
    mesh = BoxMesh((0.0, 0.0, -2.0), (0.3, 0.25, 0.2), (9, 7, 8))
    tables = type_tables(mesh.h, MAT, Faces())
    assert tables.sparse_interior  # isotropic, homogeneous, uniform: the zero blocks exist
    u = np.random.default_rng(2).standard_normal(mesh.shape)
    fast, general = np.empty_like(u), np.empty_like(u)
    stencil_apply(u, fast, tables.stencil, True)
    stencil_apply(u, general, tables.stencil, False)
    np.testing.assert_allclose(fast, general, rtol=0, atol=1e-14 * np.abs(general).max())
