"""Rigid surfaces: one half-sleeper footprint per coupling sleeper, rigid in vertical translation.

Footprint r is the rectangle x in [x_r - b/2, x_r + b/2], y in [0, l/2]
(b = ``footprint.length_x``, l/2 = ``footprint.width_y``; y = 0 is the track
centre line, the symmetry plane, so the half model carries half the sleeper).
The vertical displacements of its surface nodes are tied to one extra DOF q_r,
the motion of the footprint's centre point (x_r, 0, 0) (paper §2, Fig. 3):
u_z(n) = q_r for every tied node n. The constraint is eliminated (u = T q): the
rigid DOF's mass is the sum of its nodes' lumped masses and its force the sum of
theirs; horizontal motion of the footprint nodes stays free.

What a tie represents. With trilinear elements a rigid footprint can only be a
set of tied nodes: the surface is flat (u_z = q_r) on the elements whose four
surface nodes are tied, the hull of the tied nodes, and ramps bilinearly to the
first free node line one element further, where the free surface has sunk by
roughly half of q_r. That ramp carries about half of what a rigid strip of its
width would: a tie represents the rigid rectangle of its hull grown by a quarter
element, h/4, at every edge that is not on a symmetry plane (the mirrored half
continues there). So

* the nodes tied are those within the footprint grown by h/4 along each axis
  (the represented edge is then the one nearest the declared edge: within h/2 of
  it); a footprint that holds no node itself is refused, and
* the represented rectangle, its area and the ratio of the half-space static
  stiffness of the represented rectangle to that of the declared one (the
  closed form of Gazetas 1991, :func:`~railcosim.soil_server.analytic.rectangle_stiffness_gazetas`,
  of the full footprint the symmetry planes mirror) are reported
  (:meth:`RigidSurfaces.info`, in the soil's configure reply), and
* a warning is given (:meth:`RigidSurfaces.warnings`) when that ratio is off 1 by
  more than :data:`STIFFNESS_TOLERANCE` = 10 %: at an element size near the
  footprint's width (the 0.3 m sleeper on 0.3 m elements, one tied node line
  across) the tie is a line, not a rectangle, and softer than the sleeper.

Why not weights. A kinematic tie is what "rigid" means; area weights make the
footprint a distributing coupling (uniform pressure, q_r the weighted mean
displacement), which is flexible, softer than the rigid footing at every mesh (by
8 % for a disc: the mean displacement under uniform pressure, 16/(3 pi^2) P (1 -
nu^2)/(E a), against the rigid disc's P (1 - nu^2)/(2 E a)), and a partial tie of a
node is no constraint at all. The tie converges to
the rigid footprint as h -> 0 (the represented edges within h/2 of the declared
ones) and the warning says when a mesh is too coarse for it; the test
(tests/soil/test_footprint_stiffness.py) checks the static stiffness of one footing
against Gazetas' closed form over a sequence of element sizes and the reported
ratio against the computed stiffness.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .analytic import rectangle_stiffness_gazetas
from .mesh import BoxMesh
from .parameters import MeshParameters, TrackParameters

__all__ = ["STIFFNESS_TOLERANCE", "RigidSurfaces", "build_rigid_surfaces"]

#: Largest relative difference between the represented and the declared footprint's
#: half-space static stiffness that passes without a warning.
STIFFNESS_TOLERANCE = 0.10
#: The represented rectangle reaches this fraction of an element beyond the outermost
#: tied node line (module docstring).
RAMP_FRACTION = 0.25


@dataclass(frozen=True)
class RigidSurfaces:
    """Footprint node sets in CSR form: surface r owns ``nodes[ptr[r]:ptr[r+1]]``.

    ``positions``: centre abscissae x_r (m); ``nodes`` are mesh node numbers.
    ``declared`` and ``represented`` (n, 4): the rectangles [x_lo, x_hi, y_lo, y_hi] (m)
    of the footprint as given (cut by the box's symmetry plane x = 0 in a quarter model)
    and as the tie represents it (module docstring); ``stiffness_ratio`` (n,): Gazetas'
    static stiffness of the represented footprint over that of the declared one.
    """

    positions: np.ndarray
    ptr: np.ndarray
    nodes: np.ndarray
    declared: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    represented: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    stiffness_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    def nodes_of(self, r: int) -> np.ndarray:
        return self.nodes[self.ptr[r] : self.ptr[r + 1]]

    @staticmethod
    def _areas(rect: np.ndarray) -> np.ndarray:
        return (rect[:, 1] - rect[:, 0]) * (rect[:, 3] - rect[:, 2])

    def info(self) -> dict[str, list[float]]:
        """The footprints' declared and represented areas (m^2, in the box) and stiffness
        ratios, one per rigid surface."""
        return {
            "footprint_area": self._areas(self.declared).tolist(),
            "footprint_represented_area": self._areas(self.represented).tolist(),
            "footprint_stiffness_ratio": self.stiffness_ratio.tolist(),
        }

    def warnings(self) -> list[str]:
        """One warning when some footprint's represented stiffness is off by more than
        :data:`STIFFNESS_TOLERANCE`, naming the worst."""
        off = np.abs(self.stiffness_ratio - 1.0)
        if off.size == 0 or not off.max() > STIFFNESS_TOLERANCE:
            return []
        r = int(np.argmax(off))
        d, p = self.declared[r], self.represented[r]
        count = int((off > STIFFNESS_TOLERANCE).sum())
        return [
            f"model.footprint: the mesh represents footprint {r} ({d[1] - d[0]:.4g} m x "
            f"{d[3] - d[2]:.4g} m) by tied nodes standing for {p[1] - p[0]:.4g} m x "
            f"{p[3] - p[2]:.4g} m, whose static stiffness on a half-space is "
            f"{self.stiffness_ratio[r]:.3g} times the declared footprint's ({count} of "
            f"{self.n} footprints off by more than {STIFFNESS_TOLERANCE:.0%}); use an element "
            "size of at most half the footprint's width along x and y"
        ]


def _full_sides(rect: np.ndarray, x_mirror: float | None) -> tuple[float, float]:
    """Sides of the full footprint the symmetry planes mirror: y = 0 always, x = ``x_mirror``
    when the rectangle starts on that plane (a quarter model's centre footprint)."""
    ax = rect[1] - rect[0]
    if x_mirror is not None and rect[0] <= x_mirror:
        ax = 2.0 * (rect[1] - x_mirror)
    return ax, 2.0 * (rect[3] - rect[2])


def build_rigid_surfaces(
    mesh: BoxMesh, track: TrackParameters, mesh_params: MeshParameters
) -> RigidSurfaces:
    """Select each footprint's surface nodes; refuse footprints outside the mesh or empty."""
    (x_lo, x_hi), (_, y_hi), _ = mesh.extent
    hx, hy = mesh.h[0], mesh.h[1]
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
    x_mirror = x_lo if mesh_params.x_symmetry else None
    lo_limit = x_lo - b2 if mesh_params.x_symmetry else x_lo
    xa = mesh.axis(0)
    ya = mesh.axis(1)
    k = mesh.nz - 1
    ptr = [0]
    nodes: list[int] = []
    gx, gy = RAMP_FRACTION * hx, RAMP_FRACTION * hy
    jj = np.nonzero(ya <= wy + gy + tol)[0]
    y_rep = (0.0, min(float(ya[jj[-1]]) + gy, y_hi)) if jj.size else (0.0, 0.0)
    declared, represented, ratio = [], [], []
    # Each footprint's nodes are looked for among the grid lines a search brackets (one
    # element wider on each side than the footprint), not along the whole axis: the same
    # test on the same lines, in O(n log nx) for n sleepers instead of O(n nx).
    reach = b2 + gx + tol + hx
    for r, x in enumerate(xs):
        if x - b2 < lo_limit - tol or x + b2 > x_hi + tol:
            raise InvalidArgument(
                "model.footprint",
                f"footprint of coupling sleeper {r} spans x in [{x - b2:.6g}, {x + b2:.6g}] m, "
                f"outside the mesh x in [{x_lo:.6g}, {x_hi:.6g}] m",
            )
        lo, hi = np.searchsorted(xa, (x - reach, x + reach))
        dist = np.abs(xa[lo:hi] - x)
        ii = lo + np.nonzero(dist <= b2 + gx + tol)[0]
        if not (dist <= b2 + tol).any() or jj.size == 0:
            raise InvalidArgument(
                "model.footprint",
                f"footprint of sleeper {r} ({2 * b2:g} m x {wy:g} m) holds no mesh node at "
                f"element size {mesh.h}; refine the mesh or enlarge the footprint",
            )
        sel = [mesh.node(int(i), int(j), k) for j in jj for i in ii]
        nodes.extend(sel)
        ptr.append(len(nodes))
        on_plane = x_mirror is not None and xa[ii[0]] <= x_mirror + tol
        rep_x = (x_lo if on_plane else max(x_lo, float(xa[ii[0]]) - gx),
                 min(x_hi, float(xa[ii[-1]]) + gx))
        dec = np.array([max(x - b2, x_lo) if x_mirror is not None else x - b2, x + b2, 0.0, wy])
        rep = np.array([*rep_x, *y_rep])
        declared.append(dec)
        represented.append(rep)
        if not (dec[1] > dec[0] and dec[3] > dec[2]):  # a side lost below x's resolution
            raise InvalidArgument(
                "model.footprint.length_x" if not dec[1] > dec[0] else "model.footprint.width_y",
                f"footprint of sleeper {r} ({2 * b2!r} m x {wy!r} m) has no extent at "
                f"x = {x:g} m in double precision")
        # G and nu cancel in the ratio.
        ratio.append(rectangle_stiffness_gazetas(1.0, 0.25, *_full_sides(rep, x_mirror))
                     / rectangle_stiffness_gazetas(1.0, 0.25, *_full_sides(dec, x_mirror)))
    arr = np.asarray(nodes, dtype=np.int64)
    if np.unique(arr).size != arr.size:
        raise InvalidArgument(
            "model.footprint",
            f"footprints of neighbouring sleepers share mesh nodes (length_x = {2 * b2:g} m, "
            f"spacing {track.spacing:g} m, hx = {hx:g} m)",
        )
    return RigidSurfaces(xs, np.asarray(ptr, dtype=np.int64), arr, np.array(declared),
                         np.array(represented), np.array(ratio))
