"""The semi-discrete soil model M a + C v + K u = f, and its assembled (reduced) matrices.

:class:`SoilSystem` gathers the mesh, boundary, rigid surfaces, receivers and
the per-node-type tables the kernels need. It is also the pure-Python entry
point to the assembled system, for a monolithic vehicle+soil reference::

    sys = SoilSystem(SoilParameters.from_mapping(model))
    red = sys.reduced_matrices()      # ReducedMatrices
    red.M, red.C, red.K               # scipy.sparse CSR, reduced DOFs
    red.rigid_dofs                    # reduced index of rigid surface r (sleeper order)
    red.T, red.red_index              # full DOF -> reduced DOF map (u_full = T u_red)

The reduced DOFs are the free soil DOFs (symmetry/fixed components removed,
footprint z components replaced by their rigid DOF) followed by the n rigid
DOFs q_r. C = beta*K + C_b (C_b the diagonal Lysmer-Kuhlemeyer dashpots). The
X-X ballast element is *not* in these matrices: a monolithic model adds k_b,
d_b between each rigid DOF and its sleeper. Both integrators integrate exactly
this system (lumped mass), so a monolithic run with the same time step
reproduces a co-simulated one up to the coupling error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp
from railcosim.protocol.errors import InvalidArgument

from .assembly import TypeTables, axis_types, expand, level_index, mesh_tables, stiffness_csr
from .boundary import Faces
from .kernels import stencil_apply
from .mesh import BoxMesh, build_mesh
from .parameters import SoilParameters
from .receivers import Receivers, build_receivers
from .rigid_surface import RigidSurfaces, build_rigid_surfaces

__all__ = ["ReducedMatrices", "SoilGeometry", "SoilSystem", "build_geometry", "memory_estimate"]

#: Explicit integrator: w, v, K*w, their rollback copies, power-iteration scratch (float64).
EXPLICIT_BYTES_PER_DOF = 8 * 10
#: HHT: CSR K (~49 nnz/DOF, 12 B each) three times (K, reduced K, effective matrix),
#: plus vectors; the factor is estimated separately (:func:`memory_estimate`).
HHT_BYTES_PER_DOF = 3 * 49 * 12 + 8 * 16


def _available_memory() -> float:
    """MemAvailable from /proc/meminfo (bytes); 8 GiB when it cannot be read."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return 8.0 * 2**30


def memory_estimate(mesh: BoxMesh, kind: str) -> float:
    """Bytes the integrator ``kind`` will hold for ``mesh`` (estimated before allocation).

    HHT's sparse factor of a 3D grid (nested dissection) grows like N^(4/3): its
    size is estimated as 33 * N^(4/3) non-zeros of 12 bytes (N the DOF count),
    calibrated on PARDISO's factors of this model: 9.2e6 non-zeros at 13.7k DOF,
    6.9e7 at 54k DOF (iparm(18); 30.1 and 32.9 N^(4/3)).
    """
    n = float(mesh.n_dofs)
    if kind == "explicit":
        return EXPLICIT_BYTES_PER_DOF * n
    return HHT_BYTES_PER_DOF * n + 12.0 * 33.0 * n ** (4.0 / 3.0)


@dataclass(frozen=True)
class SoilGeometry:
    """The cheap part of a soil model: the mesh (its node grid, not its fields), the
    integrator's memory estimate, the boundary faces, the rigid surfaces and the
    receivers. Building it checks every geometric rule (box, memory, footprints,
    receivers) and allocates no matrix and no field, so a model can be checked in full
    without being assembled (the solver's ``validate``)."""

    mesh: BoxMesh
    memory_bytes: float
    faces: Faces
    rigid: RigidSurfaces
    receivers: Receivers

    def info(self) -> dict[str, object]:
        """The geometric facts of configure's result."""
        mesh = self.mesh
        return {
            "n_nodes": mesh.n_nodes,
            "n_dofs": mesh.n_dofs,
            "mesh_nodes": list(mesh.n),
            "element_size": list(mesh.h),
            **({"layer_thickness": mesh.spacing(2).tolist()} if mesh.graded else {}),
            "box": [list(e) for e in mesh.extent],
            "faces": dict(self.faces.items()),
            "footprint_nodes": [
                int(self.rigid.ptr[r + 1] - self.rigid.ptr[r]) for r in range(self.rigid.n)
            ],
            "receiver_names": list(self.receivers.names),
            "receiver_positions": self.receivers.positions.tolist(),
            "memory_estimate_bytes": self.memory_bytes,
        }


def build_geometry(params: SoilParameters) -> SoilGeometry:
    """Mesh, memory check, faces, rigid surfaces and receivers of ``params``, in that order:
    a mesh too large for the memory is refused before anything is built on it."""
    mesh = build_mesh(params.material, params.mesh, params.track)
    memory_bytes = memory_estimate(mesh, params.integrator.kind)
    limit = params.mesh.memory_limit or 0.8 * _available_memory()
    if memory_bytes > limit:
        raise InvalidArgument(
            "model.mesh",
            f"a mesh of {mesh.n_dofs} DOF ({mesh.n[0]} x {mesh.n[1]} x "
            f"{mesh.n[2]} nodes) needs about {memory_bytes / 2**30:.3g} GiB for the "
            f"{params.integrator.kind} integrator, over the limit of {limit / 2**30:.3g} GiB; "
            "coarsen the element size or shrink the box",
            estimate_bytes=memory_bytes,
            limit_bytes=limit,
        )
    faces = Faces.from_mesh_parameters(params.mesh)
    rigid = build_rigid_surfaces(mesh, params.track, params.mesh)
    x_mid = float(rigid.positions[(rigid.n - 1) // 2])
    receivers = build_receivers(mesh, params.receivers, x_mid)
    return SoilGeometry(mesh, memory_bytes, faces, rigid, receivers)


@dataclass(frozen=True)
class ReducedMatrices:
    """The assembled reduced system (see module docstring). All matrices CSR."""

    M: sp.csr_matrix
    C: sp.csr_matrix
    K: sp.csr_matrix
    T: sp.csr_matrix
    red_index: np.ndarray
    rigid_dofs: np.ndarray
    dashpot: np.ndarray
    beta: float

    @property
    def n(self) -> int:
        return int(self.K.shape[0])


class SoilSystem:
    """Mesh + material + boundary + rigid surfaces + receivers of one soil model."""

    def __init__(self, params: SoilParameters, geometry: SoilGeometry | None = None):
        """``geometry``: :func:`build_geometry` of ``params`` when the caller has it."""
        self.params = params
        self.material = params.material
        self.geometry = build_geometry(params) if geometry is None else geometry
        self.mesh = self.geometry.mesh
        self.memory_bytes = self.geometry.memory_bytes
        self.faces = self.geometry.faces
        self.rigid: RigidSurfaces = self.geometry.rigid
        self.receivers: Receivers = self.geometry.receivers
        self.tables: TypeTables = mesh_tables(self.mesh, self.material, self.faces)
        self.rigid_mass = np.array(
            [self.node_mass(self.rigid.nodes_of(r)).sum() for r in range(self.rigid.n)]
        )

    # ---- per-node quantities ----------------------------------------------------

    def node_types(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tk, tj, ti) table rows of mesh nodes (tk: the level when graded in depth)."""
        nx, ny = self.mesh.nx, self.mesh.ny
        i = nodes % nx
        j = (nodes // nx) % ny
        k = nodes // (nx * ny)
        return (level_index(self.mesh)[k], axis_types(ny)[j], axis_types(nx)[i])

    def node_mass(self, nodes: np.ndarray) -> np.ndarray:
        tk, tj, ti = self.node_types(np.asarray(nodes))
        return self.tables.mass[tk, tj, ti]

    def full_mass(self) -> np.ndarray:
        """Lumped mass per DOF, (3, nz, ny, nx)."""
        m = expand(self.mesh, self.tables.mass)
        return np.broadcast_to(m, self.mesh.shape).copy()

    def full_dashpot(self) -> np.ndarray:
        return np.ascontiguousarray(np.moveaxis(expand(self.mesh, self.tables.dashpot), -1, 0))

    def full_constrained(self) -> np.ndarray:
        return np.ascontiguousarray(np.moveaxis(expand(self.mesh, self.tables.constrained), -1, 0))

    # ---- stability ----------------------------------------------------------------

    def lambda_max_gershgorin(self) -> float:
        """Gershgorin bound on the largest eigenvalue of M^-1 K (constrained rows skipped)."""
        S = np.abs(self.tables.stencil)
        row_sums = S.sum(axis=(3, 4, 5, 7))  # [tk, tj, ti, a]
        free = ~self.tables.constrained
        ratios = row_sums / self.tables.mass[..., None]
        return float(ratios[free].max())

    def lambda_max_power(self, iterations: int = 60) -> float:
        """Largest eigenvalue of M^-1 K on the constrained space by power iteration.

        Starts from the grid's checkerboard pattern (the highest mode of a
        uniform lumped-mass grid is close to it) plus a seeded perturbation; the
        M-weighted Rayleigh quotient x'Kx / x'Mx of the last iterate is returned
        (a lower bound that converges to lambda_max).
        """
        mesh = self.mesh
        free = ~self.full_constrained()
        m = self.full_mass()
        minv = np.where(free, 1.0 / m, 0.0)
        k, j, i = np.meshgrid(
            np.arange(mesh.nz), np.arange(mesh.ny), np.arange(mesh.nx), indexing="ij"
        )
        sign = np.where((i + j + k) % 2 == 0, 1.0, -1.0)
        rng = np.random.default_rng(12345)
        x = np.empty(mesh.shape)
        for c in range(3):
            x[c] = sign * (1.0 + 0.1 * rng.standard_normal(sign.shape)) * (1.0 if c != 1 else -1.0)
        x *= free
        y = np.empty_like(x)
        lam = 0.0
        for _ in range(iterations):
            stencil_apply(x, y, self.tables.stencil, self.tables.sparse_interior)
            lam = float(np.vdot(x, y) / np.vdot(x, m * x))
            np.multiply(y, minv, out=x)
            x /= math.sqrt(float(np.vdot(x, m * x)))
        return lam

    # ---- assembled matrices ------------------------------------------------------------

    def stiffness(self) -> sp.csr_matrix:
        """Full (unconstrained) stiffness K as CSR, DOF order c*N + node."""
        return stiffness_csr(self.mesh, self.tables)

    def reduced_index(self) -> np.ndarray:
        """Map full DOF -> reduced DOF (-1 for a constrained component)."""
        n_full = self.mesh.n_dofs
        N = self.mesh.n_nodes
        red = np.full(n_full, -1, dtype=np.int64)
        keep = ~self.full_constrained().ravel()
        slaved = np.zeros(n_full, dtype=bool)
        slaved[2 * N + self.rigid.nodes] = True
        free = keep & ~slaved
        n_free = int(free.sum())
        red[free] = np.arange(n_free)
        for r in range(self.rigid.n):
            red[2 * N + self.rigid.nodes_of(r)] = n_free + r
        return red

    def reduced_matrices(self) -> ReducedMatrices:
        """M, C, K on the reduced DOFs (constraints and rigid ties eliminated, u = T q)."""
        red = self.reduced_index()
        n_red = int(red.max()) + 1
        rows = np.nonzero(red >= 0)[0]
        T = sp.csr_matrix((np.ones(rows.size), (rows, red[rows])), shape=(self.mesh.n_dofs, n_red))
        K = (T.T @ self.stiffness() @ T).tocsr()
        m = T.T @ self.full_mass().ravel()
        c = T.T @ self.full_dashpot().ravel()
        M = sp.diags(m, format="csr")
        C = (self.material.beta * K + sp.diags(c)).tocsr()
        n_free = n_red - self.rigid.n
        return ReducedMatrices(
            M, C, K, T, red, n_free + np.arange(self.rigid.n), c, self.material.beta
        )

    def info(self) -> dict[str, object]:
        """Facts for configure's result and the results metadata: the geometry's, the rigid
        surfaces' masses and the kernels' thread count."""
        return {
            **self.geometry.info(),
            "rigid_mass": self.rigid_mass.tolist(),
            "threads": numba.get_num_threads(),
        }
