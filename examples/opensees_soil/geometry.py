"""The structured box under the coupling points, its faces, rigid footprints and receivers,
as plain arrays.

Nothing here calls OpenSees: :mod:`examples.opensees_soil.domain` turns these
arrays into OpenSees commands. The soil's side of the interface is built from
the points the vehicle declared (configure's ``coupling.interface``), so the
model never repeats the sleepers:

* the coupling points must lie on the ground (z = 0) on the symmetry plane
  y = 0 (the half model carries one rail line) and a whole number of
  elements apart along x: each point is the mesh node its footprint is tied
  to, and the soil's output for it is that node's motion;
* box: element size (hx, hy, hz) = ``box.element_size``; x from
  x_first - m hx to x_last + m hx with m = ceil((length_x / 2 + margin_x) / hx),
  so that x_first + i hx are grid nodes (x_first, x_last: the smallest and
  largest point x); y in [0, ny hy], ny = ceil(half_width / hy); z in
  [-nz hz, 0], nz = ceil(depth / hz) (at least two elements each); node
  (i, j, k) at (x0 + i hx, j hy, z0 + k hz), numbered (k ny + j) nx + i
  (k = nz - 1 is the ground surface);
* faces: y = 0 the symmetry plane, the ground free, the other four
  ``box.boundary``: "absorbing" (Lysmer-Kuhlemeyer dashpots rho c_p A normal,
  rho c_s A tangential, A the node's tributary area), "free" or "fixed";
* footprint r: the surface nodes with |x - x_r| <= length_x / 2 and
  y <= width_y, their vertical motion tied to the node at (x_r, 0, 0);
* receivers: the surface node at (receivers.x, d, 0) for each distance d
  (refused when there is none: a receiver is never moved silently), then
  "mid_sleeper", the node of the middle coupling point (index (n - 1) // 2);
* lumped mass: rho times the node's tributary volume (row-sum lumping).

What cannot be represented is refused before anything is built: points off
y = 0, z = 0 or off the grid (``coupling.interface.coordinates``), no
interface at all (``coupling.interface``), footprints sharing nodes,
a footprint wider than the box or on a fixed face, receivers off the mesh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import InvalidArgument
from railcosim.protocol.solver import CouplingSpec, Interface

from .parameters import Material, OpenSeesSoilParameters

__all__ = ["ELEMENTS_PER_WAVELENGTH", "Box", "Footprints", "ReceiverSet",
           "achievable_frequency", "ballast_element", "build_box", "check_cross_section",
           "coupling_points"]

#: Elements per shear wavelength behind the achievable frequency reported in configure.
ELEMENTS_PER_WAVELENGTH = 10.0

#: Face name -> (axis, side): side 0 is the face at the axis' first node.
FACE_AXIS = {"x_min": (0, 0), "x_max": (0, 1), "y_min": (1, 0), "y_max": (1, 1),
             "z_min": (2, 0), "z_max": (2, 1)}


def achievable_frequency(material: Material, h: tuple[float, float, float]) -> float:
    """Highest frequency with :data:`ELEMENTS_PER_WAVELENGTH` elements per shear
    wavelength (Hz)."""
    return material.c_s / (ELEMENTS_PER_WAVELENGTH * max(h))


def _count(length: float, h: float) -> int:
    return max(2, math.ceil(length / h - 1e-9))


def _tolerance(h: tuple[float, float, float]) -> float:
    return 1e-6 * min(h)


def _interface(coupling: CouplingSpec) -> Interface:
    if coupling.interface is None:
        raise InvalidArgument(
            "coupling.interface",
            "the OpenSees soil builds its rigid footprints at the coupling points the upper "
            "solver declares; configure received none (a master passes them from protocol "
            "1.2 on)",
        )
    return coupling.interface


def coupling_points(coupling: CouplingSpec, h: tuple[float, float, float]) -> np.ndarray:
    """x of every coupling point (m), in the interface's order, refusing points the box
    cannot carry (module docstring)."""
    coords = _interface(coupling).coordinates
    tol = _tolerance(h)
    off = np.nonzero((np.abs(coords[:, 1]) > tol) | (np.abs(coords[:, 2]) > tol))[0]
    if off.size:
        r = int(off[0])
        raise InvalidArgument(
            "coupling.interface.coordinates",
            f"point {r} at {coords[r].tolist()} m is not on the ground of the symmetry plane: "
            "this half model takes points at y = 0, z = 0 only",
            point=r,
        )
    xs = coords[:, 0].copy()
    steps = (xs - xs.min()) / h[0]
    bad = np.nonzero(np.abs(steps - np.round(steps)) * h[0] > tol)[0]
    if bad.size:
        r = int(bad[0])
        raise InvalidArgument(
            "coupling.interface.coordinates",
            f"point {r} at x = {xs[r]:.6g} m is {xs[r] - xs.min():.6g} m from the first point, "
            f"not a whole number of elements (hx = {h[0]:g} m): each point must be a mesh "
            "node; choose box.element_size to divide the point spacing",
            point=r,
        )
    return xs


def ballast_element(coupling: CouplingSpec) -> tuple[float, float]:
    """(k_b N/m, d_b N s/m) of the soil's own ballast copy in X-X: the interface's
    coupling element."""
    element = _interface(coupling).element
    out = []
    for key in ("stiffness", "damping"):
        v = element.get(key)
        if v is None or not v >= 0.0:
            raise InvalidArgument(
                f"coupling.interface.element.{key}",
                f"in x-x the soil owns its copy of the coupling element: needs its {key} "
                f">= 0, got {v!r}",
            )
        out.append(float(v))
    return out[0], out[1]


@dataclass(frozen=True)
class Footprints:
    """Footprint r owns mesh nodes ``nodes[ptr[r]:ptr[r+1]]``; ``centre[r]`` is the node at
    the coupling point (the DOF the others are tied to)."""

    positions: np.ndarray
    ptr: np.ndarray
    nodes: np.ndarray
    centre: np.ndarray

    @property
    def n(self) -> int:
        return int(self.positions.size)

    def nodes_of(self, r: int) -> np.ndarray:
        return self.nodes[self.ptr[r] : self.ptr[r + 1]]


@dataclass(frozen=True)
class ReceiverSet:
    names: tuple[str, ...]
    nodes: np.ndarray
    positions: np.ndarray


@dataclass(frozen=True)
class Box:
    """The box mesh with everything the OpenSees domain needs, as arrays."""

    origin: tuple[float, float, float]
    h: tuple[float, float, float]
    n: tuple[int, int, int]
    faces: dict[str, str]
    footprints: Footprints
    receivers: ReceiverSet

    @property
    def n_nodes(self) -> int:
        return self.n[0] * self.n[1] * self.n[2]

    @property
    def n_dofs(self) -> int:
        """3 per grid node (constrained components included), the usual DOF count."""
        return 3 * self.n_nodes

    @property
    def n_elements(self) -> int:
        return (self.n[0] - 1) * (self.n[1] - 1) * (self.n[2] - 1)

    def axis(self, d: int) -> np.ndarray:
        return self.origin[d] + self.h[d] * np.arange(self.n[d])

    @property
    def extent(self) -> list[list[float]]:
        return [[self.origin[d], self.origin[d] + self.h[d] * (self.n[d] - 1)] for d in range(3)]

    def tributary(self, d: int) -> np.ndarray:
        """Tributary length of each node along axis d: h/2 at both ends, h inside."""
        w = np.full(self.n[d], self.h[d])
        w[0] = w[-1] = 0.5 * self.h[d]
        return w

    def lumped_mass(self, rho: float) -> np.ndarray:
        """(nz, ny, nx) nodal mass rho * tributary volume."""
        wx, wy, wz = (self.tributary(d) for d in range(3))
        return rho * wz[:, None, None] * wy[None, :, None] * wx[None, None, :]

    def _face_index(self, face: str) -> tuple[slice | int, ...]:
        axis, side = FACE_AXIS[face]
        idx: list[slice | int] = [slice(None)] * 3
        idx[2 - axis] = 0 if side == 0 else self.n[axis] - 1
        return tuple(idx)

    def fixed_mask(self) -> np.ndarray:
        """(nz, ny, nx, 3) True where a displacement component is held at zero."""
        mask = np.zeros((self.n[2], self.n[1], self.n[0], 3), dtype=bool)
        for face, kind in self.faces.items():
            idx = self._face_index(face)
            if kind == "symmetric":
                mask[(*idx, FACE_AXIS[face][0])] = True
            elif kind == "fixed":
                mask[idx] = True
        return mask

    def dashpots(self, material: Material) -> np.ndarray:
        """(nz, ny, nx, 3) Lysmer-Kuhlemeyer coefficients (N s/m), summed over the
        absorbing faces a node lies on."""
        c = np.zeros((self.n[2], self.n[1], self.n[0], 3))
        rho_cp, rho_cs = material.rho * material.c_p, material.rho * material.c_s
        w = [self.tributary(d) for d in range(3)]
        for face, kind in self.faces.items():
            if kind != "absorbing":
                continue
            axis = FACE_AXIS[face][0]
            ones = [np.ones(1) if d == axis else w[d] for d in range(3)]
            area = ones[2][:, None, None] * ones[1][None, :, None] * ones[0][None, None, :]
            area = area.squeeze(axis=2 - axis)
            idx = self._face_index(face)
            for comp in range(3):
                c[(*idx, comp)] += (rho_cp if comp == axis else rho_cs) * area
        return c


def check_cross_section(p: OpenSeesSoilParameters) -> tuple[int, int]:
    """(ny, nz) node counts across and down the box, refusing a footprint wider than the
    box and receivers off its surface nodes across the track (what the model alone
    decides, without the coupling points)."""
    _, hy, hz = h = p.box.element_size
    ny = _count(p.box.half_width, hy) + 1
    nz = _count(p.box.depth, hz) + 1
    y_hi, tol = (ny - 1) * hy, _tolerance(h)
    if p.footprint.width_y > y_hi + tol:
        raise InvalidArgument(
            "model.footprint.width_y",
            f"footprint reaches y = {p.footprint.width_y:g} m, beyond the box's half width "
            f"{y_hi:g} m",
        )
    for q, d in enumerate(p.receivers.distances):
        j = round(d / hy)
        if d > y_hi + tol or abs(j * hy - d) > tol:
            where = (f"beyond the box's half width {y_hi:g} m" if d > y_hi + tol else
                     f"between surface nodes (hy = {hy:g} m; nearest {j * hy:g} m)")
            raise InvalidArgument(f"model.receivers.distances[{q}]", f"{d:g} m is {where}")
    return ny, nz


def _footprints(xa: np.ndarray, ya: np.ndarray, nz: int, p: OpenSeesSoilParameters,
                xs: np.ndarray, tol: float) -> Footprints:
    nx, ny = xa.size, ya.size
    b2 = 0.5 * p.footprint.length_x
    jj = np.nonzero(ya <= p.footprint.width_y + tol)[0]
    top = (nz - 1) * ny * nx
    ptr, nodes, centre = [0], [], []
    for x in xs:
        ii = np.nonzero(np.abs(xa - x) <= b2 + tol)[0]
        nodes.extend(int(top + j * nx + i) for j in jj for i in ii)
        ptr.append(len(nodes))
        centre.append(top + int(np.argmin(np.abs(xa - x))))
    arr = np.asarray(nodes, dtype=np.int64)
    if np.unique(arr).size != arr.size:
        gap = float(np.min(np.diff(np.sort(xs))))
        raise InvalidArgument(
            "model.footprint.length_x",
            f"footprints of neighbouring coupling points share mesh nodes (length_x = "
            f"{2 * b2:g} m for points {gap:g} m apart, hx = {xa[1] - xa[0]:g} m)",
        )
    return Footprints(xs, np.asarray(ptr, dtype=np.int64), arr, np.asarray(centre, np.int64))


def _receivers(xa: np.ndarray, ya: np.ndarray, nz: int, p: OpenSeesSoilParameters,
               mid: int, tol: float) -> ReceiverSet:
    """The receiver line's nodes (its distances checked by :func:`check_cross_section`)
    and the mid-sleeper node ``mid``."""
    nx, ny = xa.size, ya.size
    x, hx = p.receivers.x, p.box.element_size[0]
    i = int(np.argmin(np.abs(xa - x)))
    if abs(xa[i] - x) > tol:
        inside = xa[0] - tol <= x <= xa[-1] + tol
        where = (f"between surface nodes (hx = {hx:g} m from x = {xa[0]:.6g} m)" if inside
                 else f"outside the box x in [{xa[0]:.6g}, {xa[-1]:.6g}] m")
        raise InvalidArgument("model.receivers.x", f"x = {x:g} m is {where}")
    top = (nz - 1) * ny * nx
    js = [int(np.argmin(np.abs(ya - d))) for d in p.receivers.distances]
    arr = np.asarray([top + j * nx + i for j in js] + [mid], dtype=np.int64)
    coords = np.column_stack([xa[arr % nx], ya[(arr // nx) % ny], np.zeros(arr.size)])
    names = (*(f"y={d:g}" for d in p.receivers.distances), "mid_sleeper")
    return ReceiverSet(names, arr, coords)


def build_box(p: OpenSeesSoilParameters, coupling: CouplingSpec) -> Box:
    """The box, faces, footprints and receivers of model ``p`` under the coupling points
    of ``coupling.interface``, refusing what does not fit (the model's own checks first)."""
    ny, nz = check_cross_section(p)
    hx, hy, hz = h = p.box.element_size
    xs = coupling_points(coupling, h)
    m = math.ceil((0.5 * p.footprint.length_x + p.box.margin_x) / hx - 1e-9)
    x_first = float(xs.min())
    nx = round((float(xs.max()) - x_first) / hx) + 2 * m + 1
    origin = (x_first - m * hx, 0.0, -(nz - 1) * hz)
    xa, ya = origin[0] + hx * np.arange(nx), hy * np.arange(ny)
    tol = _tolerance(h)
    fp = _footprints(xa, ya, nz, p, xs, tol)
    rec = _receivers(xa, ya, nz, p, int(fp.centre[(fp.n - 1) // 2]), tol)
    far = p.box.boundary
    faces = {"x_min": far, "x_max": far, "y_min": "symmetric", "y_max": far,
             "z_min": far, "z_max": "free"}
    box = Box(origin, h, (nx, ny, nz), faces, fp, rec)
    # A footprint node held vertically by a fixed face cannot also follow its rigid DOF.
    fixed_z = box.fixed_mask()[..., 2].ravel()[fp.nodes]
    if fixed_z.any():
        on_x_face = np.isin(fp.nodes[fixed_z] % nx, (0, nx - 1)).any()
        raise InvalidArgument(
            "model.box.margin_x" if on_x_face else "model.footprint.width_y",
            "a footprint touches a fixed face (its nodes cannot be both fixed and tied to the "
            "rigid surface); keep the footprints inside the box's fixed faces",
        )
    return box
