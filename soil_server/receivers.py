"""Surface receivers: a line perpendicular to the track, plus the point under the mid sleeper.

Receiver d sits at the surface node nearest to (x, d, 0) (x = ``receivers.x``,
0 by default: the mid-track sleeper), d the distance from the track centre
line; the last receiver, ``mid_sleeper``, is the centre point (x_mid, 0, 0) of
the mid-track sleeper's rigid surface. Their three velocity components are
recorded every ``sample_every`` microsteps and returned with each step as
``receiver_velocity`` (n_samples, n_receivers, 3) with ``receiver_times``
(n_samples,), for PPV = max |v_z| (paper Eq. 6b) or max ||v|| (Eq. 6a).

The solver takes receivers only where they are asked for: :func:`check_on_nodes`
refuses a point that is not a surface node (the snap would record another place
under the asked point's name).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .mesh import BoxMesh
from .parameters import ReceiverParameters

__all__ = ["Receivers", "build_receivers", "check_on_nodes"]


@dataclass(frozen=True)
class Receivers:
    """Receiver names, node coordinates (n, 3), node numbers and DOF numbers (n, 3)."""

    names: tuple[str, ...]
    positions: np.ndarray
    nodes: np.ndarray
    dofs: np.ndarray

    @property
    def n(self) -> int:
        return len(self.names)


def build_receivers(mesh: BoxMesh, p: ReceiverParameters, x_mid: float) -> Receivers:
    """Snap each requested point to the nearest surface node; refuse points off the mesh."""
    (x_lo, x_hi), (_, y_hi), _ = mesh.extent
    tol = 1e-6 * min(mesh.h)
    if not x_lo - tol <= p.x <= x_hi + tol:
        raise InvalidArgument(
            "model.receivers.x", f"x = {p.x} m is outside the mesh x in [{x_lo}, {x_hi}] m"
        )
    far = [d for d in p.distances if d > y_hi + tol]
    if far:
        raise InvalidArgument(
            "model.receivers.distances",
            f"distances {far} m lie beyond the mesh half-width {y_hi} m",
        )
    k = mesh.nz - 1
    pts = [(p.x, d) for d in p.distances] + [(x_mid, 0.0)]
    names = (*tuple(f"y={d:g}" for d in p.distances), "mid_sleeper")
    nodes, coords = [], []
    xa, ya, za = mesh.axis(0), mesh.axis(1), mesh.axis(2)
    for x, y in pts:
        i = int(np.clip(round((x - mesh.origin[0]) / mesh.h[0]), 0, mesh.nx - 1))
        j = int(np.clip(round((y - mesh.origin[1]) / mesh.h[1]), 0, mesh.ny - 1))
        nodes.append(mesh.node(i, j, k))
        coords.append([xa[i], ya[j], za[k]])
    nodes_a = np.asarray(nodes, dtype=np.int64)
    coords = np.asarray(coords)
    dofs = nodes_a[:, None] + mesh.n_nodes * np.arange(3)[None, :]
    return Receivers(names, coords, nodes_a, np.ascontiguousarray(dofs))


def check_on_nodes(receivers: Receivers, p: ReceiverParameters, mesh: BoxMesh) -> None:
    """Refuse a receiver of the line that :func:`build_receivers` moved to another node
    than the point asked for (beyond 1e-6 h). One exactly on a node is left as it is, so
    the receivers, and every result, of a model that passes are unchanged."""
    h = mesh.h
    tol = 1e-6 * min(h)
    if not p.distances:  # no line: only the mid-sleeper point, a node by construction
        return
    x_node = float(receivers.positions[0][0])
    if abs(x_node - p.x) > tol:
        raise InvalidArgument(
            "model.receivers.x",
            f"{p.x:g} m is not on the soil mesh (nearest node at x = {x_node:g} m); "
            f"use a multiple of hx = {h[0]:g} m",
        )
    for d, pos in zip(p.distances, receivers.positions, strict=False):
        if abs(float(pos[1]) - d) > tol:
            raise InvalidArgument(
                "model.receivers.distances",
                f"{d:g} m is not on the soil mesh (nearest node at {float(pos[1]):g} m); "
                f"use multiples of hy = {h[1]:g} m",
            )
