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
from .mesh import BoxMesh, build_mesh, node_counts, size_values
from .parameters import MeshParameters, SoilParameters, TrackParameters
from .receivers import Receivers, build_receivers
from .rigid_surface import RigidSurfaces, build_rigid_surfaces

__all__ = ["ReducedMatrices", "SoilGeometry", "SoilSystem", "build_geometry", "memory_estimate",
           "memory_for_dofs", "memory_limit"]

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
    """Bytes the integrator ``kind`` will hold for ``mesh`` (estimated before allocation)."""
    return memory_for_dofs(float(mesh.n_dofs), kind)


def memory_for_dofs(n: float, kind: str) -> float:
    """Bytes the integrator ``kind`` will hold for ``n`` DOF (a float: infinite for a box
    whose size overflows, which is then simply too large).

    HHT's sparse factor of a 3D grid (nested dissection) grows like N^(4/3): its
    size is estimated as 33 * N^(4/3) non-zeros of 12 bytes (N the DOF count),
    calibrated on PARDISO's factors of this model: 9.2e6 non-zeros at 13.7k DOF,
    6.9e7 at 54k DOF (iparm(18); 30.1 and 32.9 N^(4/3)). Measured peaks of a
    configure and a first step (resident-set growth): explicit 55 and 52 B/DOF at 140k
    and 1.06M DOF against 80 estimated; HHT with SuperLU 17.8 kB/DOF at 140k DOF against
    22.5 kB/DOF estimated.
    """
    if kind == "explicit":
        return EXPLICIT_BYTES_PER_DOF * n
    try:
        factor = n ** (4.0 / 3.0)
    except OverflowError:  # float ** raises where * gives infinity
        factor = math.inf
    return HHT_BYTES_PER_DOF * n + 12.0 * 33.0 * factor


def memory_limit(model_limit: float | None, server_cap: float | None) -> tuple[float, str]:
    """The bytes a model may take and what sets them: the server's cap (``railcosim serve
    soil --memory-cap``) or, without one, 80 % of the memory available now, lowered by the
    model's ``mesh.memory_limit`` when that is smaller. A peer's model can only lower the
    limit: it cannot push the server beyond its cap or into the host's last 20 %."""
    if server_cap is not None:
        limit = (float(server_cap), "the server's memory cap")
    else:
        limit = (0.8 * _available_memory(), "80 % of the available memory")
    if model_limit is not None and model_limit < limit[0]:
        limit = (float(model_limit), "model.mesh.memory_limit")
    return limit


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


def build_geometry(params: SoilParameters, *, memory_cap: float | None = None,
                   interface_points: bool = False) -> SoilGeometry:
    """Size check, mesh, memory check, faces, rigid surfaces and receivers of ``params``, in
    that order. The box's node counts and memory are estimated from the parameters alone
    first (:func:`~railcosim.soil_server.mesh.node_counts`), so that a box too large is
    refused before anything is allocated, however large; the mesh built is then checked
    again with its exact counts (the estimate of a graded box is a lower bound).
    ``memory_cap``: the server's cap (:func:`memory_limit`); ``interface_points``: the
    coupling points are the upper solver's interface's (not ``model.track``), which a
    refusal then names."""
    kind = params.integrator.kind
    limit = memory_limit(params.mesh.memory_limit, memory_cap)
    values = size_values(params.mesh, params.track)
    counts = node_counts(params.material, values)
    estimate = memory_for_dofs(3.0 * counts[0] * counts[1] * counts[2], kind)
    if not estimate <= limit[0]:
        raise _too_large(params, values, counts, estimate, limit, interface_points)
    mesh = build_mesh(params.material, params.mesh, params.track)
    memory_bytes = memory_estimate(mesh, kind)
    if memory_bytes > limit[0]:
        raise _too_large(params, values, tuple(float(v) for v in mesh.n), memory_bytes, limit,
                         interface_points)
    faces = Faces.from_mesh_parameters(params.mesh)
    rigid = build_rigid_surfaces(mesh, params.track, params.mesh)
    x_mid = float(rigid.positions[(rigid.n - 1) // 2])
    receivers = build_receivers(mesh, params.receivers, x_mid)
    return SoilGeometry(mesh, memory_bytes, faces, rigid, receivers)


#: Where a refusal of the box's size points, per key of :data:`SIZE_KEYS`, in the order
#: ties are broken (the element size first: the usual knob).
_SIZE_FIELDS = {
    "element_size": "model.mesh.element_size",
    "elements_per_wavelength": "model.mesh.elements_per_wavelength",
    "f_max": "model.mesh.f_max",
    "depth": "model.mesh.depth",
    "half_width": "model.mesh.half_width",
    "margin_x": "model.mesh.margin_x",
    "grade_below": "model.mesh.grade_below",
    "grade_ratio": "model.mesh.grade_ratio",
    "grade_max": "model.mesh.grade_max",
    "n_coupling": "model.track.n_coupling",
    "spacing": "model.track.spacing",
    "length_x": "model.footprint.length_x",
}
#: The same, for the coupling points when the upper solver's interface gives them.
_INTERFACE_FIELDS = {"n_coupling": "coupling.interface.coordinates",
                     "spacing": "coupling.interface.spacing"}


def _culprit(params: SoilParameters, values: dict[str, object], limit: float,
             interface_points: bool) -> str:
    """The key that makes the box too large, among those set away from their default:
    the one whose default alone would make the box fit and change it least (an element
    size of 0.0005 m, a depth of 1e300 m; of f_max = 25 Hz and elements_per_wavelength =
    1e300 the latter), else, when no key alone would, the one whose default would shrink
    it most; ``model.mesh.memory_limit`` when no default would shrink it and the model set
    that limit, else ``model.mesh.element_size``."""
    defaults = size_values(MeshParameters(), TrackParameters())
    kind = params.integrator.kind
    fits, shrinks = [], []
    for key in _SIZE_FIELDS:
        if values[key] == defaults[key]:
            continue
        other = dict(values, **{key: defaults[key]})
        if key == "grade_below":  # uniform again: the grading keys go with it
            other.update(grade_ratio=None, grade_max=None)
        dofs = 3.0 * math.prod(node_counts(params.material, other))
        (fits if memory_for_dofs(dofs, kind) <= limit else shrinks).append((dofs, key))
    if fits:  # the largest box that fits: max() keeps the first key of a tie
        best: str | None = max(fits, key=lambda c: c[0])[1]
    else:
        now = 3.0 * math.prod(node_counts(params.material, values))
        best = min(((d, k) for d, k in shrinks if d < now), default=(0.0, None),
                   key=lambda c: c[0])[1]
    if best is None:
        return ("model.mesh.memory_limit" if params.mesh.memory_limit is not None
                else "model.mesh.element_size")
    if interface_points and best in _INTERFACE_FIELDS:
        return _INTERFACE_FIELDS[best]
    return _SIZE_FIELDS[best]


def _too_large(params: SoilParameters, values: dict[str, object],
               counts: tuple[float, ...], estimate: float, limit: tuple[float, str],
               interface_points: bool) -> InvalidArgument:
    """The refusal of a box over the memory limit, naming the key that makes it so and the
    estimate against the limit."""
    dofs = 3.0 * math.prod(counts)
    nodes = " x ".join(f"{c:.6g}" for c in counts)
    return InvalidArgument(
        _culprit(params, values, limit[0], interface_points),
        f"a mesh of {dofs:.6g} DOF ({nodes} nodes) needs about {estimate / 2**30:.3g} GiB "
        f"for the {params.integrator.kind} integrator, over the limit of "
        f"{limit[0] / 2**30:.3g} GiB ({limit[1]}); coarsen the element size or shrink the box",
        estimate_bytes=estimate,
        limit_bytes=limit[0],
        limit_source=limit[1],
        dofs=dofs,
    )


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
