"""Global matrices of the structured box, and the per-node-type tables the kernels use.

On a uniform structured grid with one homogeneous material every interior
node sees the same 27-point stencil of 3x3 blocks; a node on a face, edge or
corner sees a truncated one. Classify each node by its type along each axis
(0 = first node, 1 = interior, 2 = last node): 27 types cover every node, and
their stencils, lumped masses, dashpots and constraints are exactly the rows
of the same quantities assembled on a 3 x 3 x 3-node box (2 x 2 x 2 elements)
of the same spacing, whose node (ti, tj, tk) *is* the node of that type.
The kernels therefore use tables of the model itself, not a re-derivation.

A mesh graded in depth (:attr:`BoxMesh.z_nodes`) has one table row per node
*level* k instead of three z-types: the row of level k is read off a
3 x 3 x 3-node box whose two element layers are the layers around level k
(:func:`mesh_tables`); the kernels tell the two kinds apart by the tables'
first dimension (3 or nz). x and y keep their three types.

:func:`assemble_stiffness` is the textbook element-by-element assembly (the
independent reference the tests compare the kernels with); production code
builds CSR from the stencil tables (:func:`stiffness_csr`), which needs no
COO triplets and no duplicate summation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .boundary import Faces, constrained_mask, dashpot_diagonal
from .element import hex_lumped_mass, hex_stiffness
from .kernels import interior_zero_pattern_holds, stencil_to_csr
from .mesh import BoxMesh
from .parameters import Material

__all__ = ["TypeTables", "assemble_stiffness", "lumped_mass", "mesh_tables", "stiffness_csr",
           "type_tables"]


def assemble_stiffness(mesh: BoxMesh, material: Material) -> sp.csr_matrix:
    """K by the element loop: sum over elements of P_e^T K_e P_e (no constraints applied)."""
    conn = mesh.element_nodes()  # (ne, 8), element layers (k) slowest
    N = mesh.n_nodes
    edofs = np.concatenate([conn + c * N for c in range(3)], axis=1)  # (ne, 24) comp-major
    rows = np.repeat(edofs, 24, axis=1).ravel()
    cols = np.tile(edofs, (1, 24)).ravel()
    if mesh.graded:  # one element matrix per layer
        per_layer = (mesh.nx - 1) * (mesh.ny - 1)
        data = np.concatenate([
            np.tile(hex_stiffness((mesh.h[0], mesh.h[1], float(dz)), material.lam,
                                  material.mu).ravel(), per_layer)
            for dz in mesh.spacing(2)])
    else:
        Ke = hex_stiffness(mesh.h, material.lam, material.mu)
        data = np.tile(Ke.ravel(), conn.shape[0])
    K = sp.coo_matrix((data, (rows, cols)), shape=(mesh.n_dofs, mesh.n_dofs)).tocsr()
    K.sum_duplicates()
    return K


def lumped_mass(mesh: BoxMesh, material: Material) -> np.ndarray:
    """Row-sum lumped mass (3, nz, ny, nx): each element gives rho*V/8 to each of its nodes."""
    if mesh.graded:
        m_layer = np.array([hex_lumped_mass((mesh.h[0], mesh.h[1], float(dz)), material.rho)
                            for dz in mesh.spacing(2)])
        per_level = np.zeros(mesh.nz)
        per_level[:-1] += m_layer  # the layer above a level...
        per_level[1:] += m_layer  # ...and the one below
        cxy = np.zeros((mesh.ny, mesh.nx))
        for b in (0, 1):
            for a in (0, 1):
                cxy[b : mesh.ny - 1 + b, a : mesh.nx - 1 + a] += 1.0
        m = per_level[:, None, None] * cxy[None]
        return np.broadcast_to(m, mesh.shape).copy()
    m_e = hex_lumped_mass(mesh.h, material.rho)
    count = np.zeros((mesh.nz, mesh.ny, mesh.nx))
    for c in (0, 1):
        for b in (0, 1):
            for a in (0, 1):
                count[c : mesh.nz - 1 + c, b : mesh.ny - 1 + b, a : mesh.nx - 1 + a] += 1.0
    return np.broadcast_to(m_e * count, mesh.shape).copy()


@dataclass(frozen=True)
class TypeTables:
    """Per-node-type tables (index [tk, tj, ti], types 0/1/2 along each axis).

    ``stencil[tk, tj, ti, dk+1, dj+1, di+1, a, b]``: coefficient of u_b at the
    neighbour (i+di, j+dj, k+dk) in (K u)_a at the node; ``mass[tk, tj, ti]``;
    ``dashpot[tk, tj, ti, a]`` and ``constrained[tk, tj, ti, a]``; ``sparse_interior``:
    the interior stencil has the zero blocks the fast kernel path skips.
    """

    stencil: np.ndarray
    mass: np.ndarray
    dashpot: np.ndarray
    constrained: np.ndarray
    sparse_interior: bool = False


def type_tables(h: tuple[float, float, float], material: Material, faces: Faces) -> TypeTables:
    """The tables for spacing ``h``, read off a 3 x 3 x 3-node box (see module docstring)."""
    S, mass, dash, cons = _tiny_tables(BoxMesh((0.0, 0.0, 0.0), h, (3, 3, 3)), material, faces)
    return TypeTables(S, mass, dash, cons, interior_zero_pattern_holds(S))


def mesh_tables(mesh: BoxMesh, material: Material, faces: Faces) -> TypeTables:
    """The kernels' tables for ``mesh``: :func:`type_tables` if uniform, else one row per
    z level (module docstring), each read off the 3 x 3 x 3-node box of its two layers."""
    if not mesh.graded:
        return type_tables(mesh.h, material, faces)
    z = mesh.axis(2)
    nz = mesh.nz
    rows = []
    for k in range(nz):
        if k == 0:  # the bottom level sees the layer above only: the node of type 0
            zt, tk = (z[0], z[1], 2.0 * z[1] - z[0]), 0
        elif k == nz - 1:  # the surface sees the layer below only: type 2
            zt, tk = (2.0 * z[k - 1] - z[k], z[k - 1], z[k]), 2
        else:
            zt, tk = (z[k - 1], z[k], z[k + 1]), 1
        tiny = BoxMesh((0.0, 0.0, zt[0]), (mesh.h[0], mesh.h[1], zt[2] - zt[1]), (3, 3, 3),
                       tuple(float(v) for v in zt))
        rows.append([t[tk] for t in _tiny_tables(tiny, material, faces)])
    S, mass, dash, cons = (np.ascontiguousarray(np.stack([r[i] for r in rows]))
                           for i in range(4))
    return TypeTables(S, mass, dash, cons, interior_zero_pattern_holds(S))


def _tiny_tables(tiny: BoxMesh, material: Material, faces: Faces
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stencil, mass, dashpot and constraint rows of the 27 nodes of a 3 x 3 x 3-node box."""
    K = assemble_stiffness(tiny, material).toarray()
    S = np.zeros((3, 3, 3, 3, 3, 3, 3, 3))
    for tk in range(3):
        for tj in range(3):
            for ti in range(3):
                n = tiny.node(ti, tj, tk)
                for dk in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        for di in (-1, 0, 1):
                            kk, jj, ii = tk + dk, tj + dj, ti + di
                            if not (0 <= kk < 3 and 0 <= jj < 3 and 0 <= ii < 3):
                                continue
                            m = tiny.node(ii, jj, kk)
                            blk = K[np.arange(3) * 27 + n][:, np.arange(3) * 27 + m]
                            S[tk, tj, ti, dk + 1, dj + 1, di + 1] = blk
    mass = lumped_mass(tiny, material)[0]
    dash = np.moveaxis(dashpot_diagonal(tiny, faces, material), 0, -1)
    cons = np.moveaxis(constrained_mask(tiny, faces), 0, -1)
    return S, mass.copy(), np.ascontiguousarray(dash), np.ascontiguousarray(cons)


def axis_types(n: int) -> np.ndarray:
    """Node type along an axis of n nodes: 0 first, 1 interior, 2 last."""
    t = np.ones(n, dtype=np.int64)
    t[0], t[-1] = 0, 2
    return t


def level_index(mesh: BoxMesh) -> np.ndarray:
    """Row of the tables for each z level: its type (uniform) or the level (graded)."""
    return np.arange(mesh.nz) if mesh.graded else axis_types(mesh.nz)


def expand(mesh: BoxMesh, table: np.ndarray) -> np.ndarray:
    """Broadcast a per-type table [tk, tj, ti, ...] to the nodes: (nz, ny, nx, ...)."""
    tk, tj, ti = level_index(mesh), axis_types(mesh.ny), axis_types(mesh.nx)
    return table[tk[:, None, None], tj[None, :, None], ti[None, None, :]]


def stiffness_csr(mesh: BoxMesh, tables: TypeTables) -> sp.csr_matrix:
    """K as CSR, built row by row from the stencil tables (no constraints applied)."""
    indptr, indices, data = stencil_to_csr(tables.stencil, mesh.nx, mesh.ny, mesh.nz)
    return sp.csr_matrix((data, indices, indptr), shape=(mesh.n_dofs, mesh.n_dofs))
