"""The structured box, its boundary, rigid footprints and receivers, as plain arrays.

Nothing here calls OpenSees: :mod:`examples.opensees_soil.domain` turns these
arrays into OpenSees commands. The geometry rules are those every railcosim
soil server follows (the scenario documentation):

* element size h: ``mesh.element_size`` (one number or [hx, hy, hz]); else from
  ``mesh.f_max`` by h = c_s / (elements_per_wavelength * f_max), rounded down
  so that the sleeper spacing is a whole number of elements; else 0.3 m;
* box: x from -(n_hi * hx) to +(n_hi * hx) with n_hi = ceil(x_hi / hx),
  x_hi = half the coupling zone + half a footprint + ``margin_x`` (from x = 0
  in a quarter model, ``x_symmetry``), y in [0, ceil(half_width / hy) hy],
  z in [-ceil(depth / hz) hz, 0]; node (i, j, k) at (x0 + i hx, j hy, z0 + k hz),
  node number n = (k ny + j) nx + i (k = nz - 1 is the ground surface);
* faces: y = 0 (and x = 0 in a quarter model) symmetry planes, the ground
  free, the others ``mesh.boundary``: "absorbing" (Lysmer-Kuhlemeyer
  dashpots rho c_p A normal, rho c_s A tangential, A the node's tributary
  area), "free" or "fixed";
* footprint r: the surface nodes with |x - x_r| <= length_x / 2 and
  y <= width_y, their vertical motion tied to one DOF;
* receivers: the surface node nearest (receivers.x, d, 0) for each distance
  d, then "mid_sleeper", the node nearest the mid sleeper's centre (x_mid, 0, 0);
* lumped mass: rho times the node's tributary volume (row-sum lumping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .parameters import Material, OpenSeesSoilParameters

__all__ = ["DEFAULT_ELEMENT_SIZE", "Box", "Footprints", "ReceiverSet", "achievable_frequency",
           "build_box", "element_size"]

DEFAULT_ELEMENT_SIZE = 0.3

#: Face name -> (axis, side): side 0 is the face at the axis' first node.
FACE_AXIS = {"x_min": (0, 0), "x_max": (0, 1), "y_min": (1, 0), "y_max": (1, 1),
             "z_min": (2, 0), "z_max": (2, 1)}


def element_size(p: OpenSeesSoilParameters) -> tuple[float, float, float]:
    """(hx, hy, hz) by the rule in the module docstring."""
    m = p.mesh
    if m.element_size is not None:
        return m.element_size  # type: ignore[return-value]
    if m.f_max is not None:
        h = p.material.c_s / (m.elements_per_wavelength * m.f_max)
        h = p.track.spacing / math.ceil(p.track.spacing / h - 1e-9)
        return (h, h, h)
    return (DEFAULT_ELEMENT_SIZE,) * 3


def achievable_frequency(material: Material, h: tuple[float, float, float], n_wl: float) -> float:
    """Highest frequency with ``n_wl`` elements per shear wavelength (Hz)."""
    return material.c_s / (n_wl * max(h))


def _count(length: float, h: float) -> int:
    return max(2, math.ceil(length / h - 1e-9))


@dataclass(frozen=True)
class Footprints:
    """Footprint r owns mesh nodes ``nodes[ptr[r]:ptr[r+1]]``; ``centre[r]`` is the one
    nearest the footprint's centre point (the DOF the others are tied to)."""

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

    def node(self, i: int, j: int, k: int) -> int:
        return (k * self.n[1] + j) * self.n[0] + i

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


def _footprints(box_origin: tuple[float, float, float], h: tuple[float, float, float],
                n: tuple[int, int, int], p: OpenSeesSoilParameters) -> Footprints:
    nx, ny, nz = n
    xa = box_origin[0] + h[0] * np.arange(nx)
    ya = h[1] * np.arange(ny)
    x_lo, x_hi, y_hi = xa[0], xa[-1], ya[-1]
    b2, wy = 0.5 * p.track.footprint.length_x, p.track.footprint.width_y
    tol = 1e-6 * min(h)
    if wy > y_hi + tol:
        raise InvalidArgument(
            "model.track.footprint.width_y",
            f"footprint reaches y = {wy} m, beyond the mesh half-width {y_hi} m",
        )
    lo_limit = x_lo - b2 if p.mesh.x_symmetry else x_lo
    k = nz - 1
    ptr, nodes, centre = [0], [], []
    xs = np.asarray(p.track.positions())
    for r, x in enumerate(xs):
        if x - b2 < lo_limit - tol or x + b2 > x_hi + tol:
            raise InvalidArgument(
                "model.track.footprint",
                f"footprint of coupling sleeper {r} spans x in [{x - b2:.6g}, {x + b2:.6g}] m, "
                f"outside the mesh x in [{x_lo:.6g}, {x_hi:.6g}] m",
            )
        ii = np.nonzero(np.abs(xa - x) <= b2 + tol)[0]
        jj = np.nonzero(ya <= wy + tol)[0]
        if ii.size == 0 or jj.size == 0:
            raise InvalidArgument(
                "model.track.footprint",
                f"footprint of sleeper {r} ({2 * b2:g} m x {wy:g} m) holds no mesh node at "
                f"element size {h}; refine the mesh or enlarge the footprint",
            )
        sel = [(int(kk) * ny + int(j)) * nx + int(i) for kk in (k,) for j in jj for i in ii]
        nodes.extend(sel)
        ptr.append(len(nodes))
        i_c = int(ii[np.argmin(np.abs(xa[ii] - x))])
        centre.append((k * ny + int(jj[0])) * nx + i_c)
    arr = np.asarray(nodes, dtype=np.int64)
    if np.unique(arr).size != arr.size:
        raise InvalidArgument(
            "model.track.footprint",
            f"footprints of neighbouring sleepers share mesh nodes (length_x = {2 * b2:g} m, "
            f"spacing {p.track.spacing:g} m, hx = {h[0]:g} m)",
        )
    return Footprints(xs, np.asarray(ptr, dtype=np.int64), arr, np.asarray(centre, np.int64))


def _receivers(origin: tuple[float, float, float], h: tuple[float, float, float],
               n: tuple[int, int, int], p: OpenSeesSoilParameters, x_mid: float) -> ReceiverSet:
    nx, ny, nz = n
    x_lo, x_hi = origin[0], origin[0] + h[0] * (nx - 1)
    y_hi = h[1] * (ny - 1)
    tol = 1e-6 * min(h)
    rp = p.receivers
    if not x_lo - tol <= rp.x <= x_hi + tol:
        raise InvalidArgument(
            "model.receivers.x", f"x = {rp.x} m is outside the mesh x in [{x_lo}, {x_hi}] m"
        )
    far = [d for d in rp.distances if d > y_hi + tol]
    if far:
        raise InvalidArgument(
            "model.receivers.distances", f"distances {far} m lie beyond the mesh half-width "
            f"{y_hi} m",
        )
    pts = [(rp.x, d) for d in rp.distances] + [(x_mid, 0.0)]
    names = (*(f"y={d:g}" for d in rp.distances), "mid_sleeper")
    nodes, coords = [], []
    for x, y in pts:
        i = int(np.clip(round((x - origin[0]) / h[0]), 0, nx - 1))
        j = int(np.clip(round(y / h[1]), 0, ny - 1))
        nodes.append(((nz - 1) * ny + j) * nx + i)
        coords.append([origin[0] + i * h[0], j * h[1], 0.0])
    return ReceiverSet(names, np.asarray(nodes, dtype=np.int64), np.asarray(coords))


def build_box(p: OpenSeesSoilParameters) -> Box:
    """The box, faces, footprints and receivers of model ``p`` (refusing what does not fit)."""
    hx, hy, hz = element_size(p)
    half_zone = 0.5 * (p.track.n_coupling - 1) * p.track.spacing
    n_hi = _count(half_zone + 0.5 * p.track.footprint.length_x + p.mesh.margin_x, hx)
    x0, nx = (0.0, n_hi + 1) if p.mesh.x_symmetry else (-n_hi * hx, 2 * n_hi + 1)
    ny = _count(p.mesh.half_width, hy) + 1
    nz = _count(p.mesh.depth, hz) + 1
    origin, h, n = (x0, 0.0, -(nz - 1) * hz), (hx, hy, hz), (nx, ny, nz)
    far = p.mesh.boundary
    faces = {"x_min": "symmetric" if p.mesh.x_symmetry else far, "x_max": far,
             "y_min": "symmetric", "y_max": far, "z_min": far, "z_max": "free"}
    fp = _footprints(origin, h, n, p)
    rec = _receivers(origin, h, n, p, float(fp.positions[(fp.n - 1) // 2]))
    box = Box(origin, h, n, faces, fp, rec)
    # A footprint node held vertically by a fixed face cannot also follow its rigid DOF.
    fixed_z = box.fixed_mask()[..., 2].ravel()
    if fixed_z[fp.nodes].any():
        raise InvalidArgument(
            "model.mesh.margin_x",
            "a footprint touches a fixed face (its nodes cannot be both fixed and tied to the "
            "rigid surface); use margin_x > 0",
        )
    return box
