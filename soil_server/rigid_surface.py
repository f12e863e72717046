"""Rigid surfaces: one half-sleeper footprint per coupling sleeper, rigid in vertical translation.

Footprint r covers the surface nodes with x in [x_r - b/2, x_r + b/2] and
y in [0, l/2] (b = ``footprint.length_x``, l/2 = ``footprint.width_y``;
y = 0 is the track centre line, the symmetry plane, so the half model carries
half the sleeper). Their vertical displacements are tied to one extra DOF
q_r, the motion of the footprint's centre point (x_r, 0, 0) (paper §2, Fig. 3):
u_z(n) = q_r for every footprint node n. The constraint is eliminated
(u = T q): the rigid DOF's mass is the sum of its nodes' lumped masses and its
force the sum of theirs; horizontal motion of the footprint nodes stays free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .mesh import BoxMesh
from .parameters import MeshParameters, TrackParameters

__all__ = ["RigidSurfaces", "build_rigid_surfaces"]


@dataclass(frozen=True)
class RigidSurfaces:
    """Footprint node sets in CSR form: surface r owns ``nodes[ptr[r]:ptr[r+1]]``.

    ``positions``: centre abscissae x_r (m); ``nodes`` are mesh node numbers.
    """

    positions: np.ndarray
    ptr: np.ndarray
    nodes: np.ndarray

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    def nodes_of(self, r: int) -> np.ndarray:
        return self.nodes[self.ptr[r] : self.ptr[r + 1]]


def build_rigid_surfaces(
    mesh: BoxMesh, track: TrackParameters, mesh_params: MeshParameters
) -> RigidSurfaces:
    """Select each footprint's surface nodes; refuse footprints outside the mesh or empty."""
    (x_lo, x_hi), (_, y_hi), _ = mesh.extent
    b2 = 0.5 * track.footprint.length_x
    wy = track.footprint.width_y
    tol = 1e-6 * min(mesh.h)
    if wy > y_hi + tol:
        raise InvalidArgument(
            "model.footprint.width_y",
            f"footprint reaches y = {wy} m, beyond the mesh half-width {y_hi} m",
        )
    xs = np.asarray(track.sleeper_positions())
    # A quarter model (symmetry plane x = 0) may cut a footprint there; its mirror holds the rest.
    lo_limit = x_lo - b2 if mesh_params.x_symmetry else x_lo
    xa = mesh.axis(0)
    ya = mesh.axis(1)
    k = mesh.nz - 1
    ptr = [0]
    nodes: list[int] = []
    jj = np.nonzero(ya <= wy + tol)[0]
    # Each footprint's nodes are looked for among the grid lines a search brackets (one
    # element wider on each side than the footprint), not along the whole axis: the same
    # test on the same lines, in O(n log nx) for n sleepers instead of O(n nx).
    reach = b2 + tol + mesh.h[0]
    for r, x in enumerate(xs):
        if x - b2 < lo_limit - tol or x + b2 > x_hi + tol:
            raise InvalidArgument(
                "model.footprint",
                f"footprint of coupling sleeper {r} spans x in [{x - b2:.6g}, {x + b2:.6g}] m, "
                f"outside the mesh x in [{x_lo:.6g}, {x_hi:.6g}] m",
            )
        lo, hi = np.searchsorted(xa, (x - reach, x + reach))
        ii = lo + np.nonzero(np.abs(xa[lo:hi] - x) <= b2 + tol)[0]
        if ii.size == 0 or jj.size == 0:
            raise InvalidArgument(
                "model.footprint",
                f"footprint of sleeper {r} ({2 * b2:g} m x {wy:g} m) holds no mesh node at "
                f"element size {mesh.h}; refine the mesh or enlarge the footprint",
            )
        sel = [mesh.node(int(i), int(j), k) for j in jj for i in ii]
        nodes.extend(sel)
        ptr.append(len(nodes))
    arr = np.asarray(nodes, dtype=np.int64)
    if np.unique(arr).size != arr.size:
        raise InvalidArgument(
            "model.footprint",
            f"footprints of neighbouring sleepers share mesh nodes (length_x = {2 * b2:g} m, "
            f"spacing {track.spacing:g} m, hx = {mesh.h[0]:g} m)",
        )
    return RigidSurfaces(xs, np.asarray(ptr, dtype=np.int64), arr)
