"""Structured box mesh of 8-node hexahedra (uniform spacing per axis, or graded in depth).

Nodes sit on a tensor grid x_i = x0 + i*hx (i < nx), y_j = y0 + j*hy,
z_k = z0 + k*hz, with k = nz-1 the ground surface z = 0 and k = 0 the bottom.
A mesh *graded in depth* gives the node depths z_k explicitly (``z_nodes``,
increasing): element layer k spans [z_k, z_{k+1}]; ``h[2]`` is then the top
layer's thickness (the finest, at the ground surface) and x, y stay uniform.
Node number n = (k*ny + j)*nx + i; a nodal field is stored component-major as
an array of shape (3, nz, ny, nx), so DOF number = c*n_nodes + n
(c = 0, 1, 2 for x, y, z). Element (i, j, k) has the nodes (i+a, j+b, k+c),
a, b, c in {0, 1}, in lexicographic order (a fastest).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from railcosim.protocol.errors import InvalidArgument

from .parameters import DEFAULT_ELEMENT_SIZE, Material, MeshParameters, TrackParameters

__all__ = ["SIZE_KEYS", "BoxMesh", "build_mesh", "element_size_for", "node_counts", "size_values"]


@dataclass(frozen=True)
class BoxMesh:
    """A structured hexahedral box: origin (x0, y0, z0), spacings h, node counts n."""

    origin: tuple[float, float, float]
    h: tuple[float, float, float]
    n: tuple[int, int, int]
    #: Node depths z_0 < ... < z_{nz-1} of a mesh graded in depth; None: uniform hz.
    z_nodes: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if any(int(v) < 3 for v in self.n):
            raise InvalidArgument(
                "model.mesh", f"the box needs at least 2 elements along each axis, got {self.n}"
            )
        z = self.z_nodes
        if z is not None:
            dz = np.diff(np.asarray(z, dtype=float))
            if len(z) != self.n[2] or not (dz > 0).all() or z[0] != self.origin[2]:
                raise InvalidArgument(
                    "model.mesh", f"graded depths must be {self.n[2]} increasing values from "
                    f"z0 = {self.origin[2]}, got {z!r}")

    @property
    def graded(self) -> bool:
        """True when the element layers are not all of one thickness (``z_nodes``)."""
        return self.z_nodes is not None

    def spacing(self, d: int) -> np.ndarray:
        """Element lengths along axis d (n[d] - 1 of them)."""
        if d == 2 and self.z_nodes is not None:
            return np.diff(np.asarray(self.z_nodes, dtype=float))
        return np.full(self.n[d] - 1, self.h[d])

    @property
    def nx(self) -> int:
        return self.n[0]

    @property
    def ny(self) -> int:
        return self.n[1]

    @property
    def nz(self) -> int:
        return self.n[2]

    @property
    def n_nodes(self) -> int:
        return self.n[0] * self.n[1] * self.n[2]

    @property
    def n_dofs(self) -> int:
        return 3 * self.n_nodes

    @property
    def n_elements(self) -> int:
        return (self.n[0] - 1) * (self.n[1] - 1) * (self.n[2] - 1)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Shape of a nodal vector field: (3, nz, ny, nx)."""
        return (3, self.n[2], self.n[1], self.n[0])

    def axis(self, d: int) -> np.ndarray:
        """Node coordinates along axis d (0 = x, 1 = y, 2 = z)."""
        if d == 2 and self.z_nodes is not None:
            return np.asarray(self.z_nodes, dtype=float)
        return self.origin[d] + self.h[d] * np.arange(self.n[d])

    @property
    def extent(self) -> tuple[tuple[float, float], ...]:
        return tuple(
            (self.origin[d], float(self.axis(d)[-1]) if d == 2 and self.graded
             else self.origin[d] + self.h[d] * (self.n[d] - 1)) for d in range(3)
        )

    def node(self, i: int, j: int, k: int) -> int:
        return (k * self.n[1] + j) * self.n[0] + i

    def coordinates(self) -> np.ndarray:
        """(n_nodes, 3) node coordinates in node-number order."""
        z, y, x = np.meshgrid(self.axis(2), self.axis(1), self.axis(0), indexing="ij")
        return np.column_stack([x.ravel(), y.ravel(), z.ravel()])

    def element_nodes(self) -> np.ndarray:
        """(n_elements, 8) node numbers of every element, local order a + 2b + 4c."""
        nx, ny, nz = self.n
        k, j, i = np.meshgrid(
            np.arange(nz - 1), np.arange(ny - 1), np.arange(nx - 1), indexing="ij"
        )
        base = ((k * ny + j) * nx + i).ravel()
        offs = np.array([(c * ny + b) * nx + a for c in (0, 1) for b in (0, 1) for a in (0, 1)])
        return base[:, None] + offs[None, :]

    def refined(self, factor: int = 2) -> BoxMesh:
        """The same box with every element split ``factor`` times along each axis."""
        n = tuple((v - 1) * factor + 1 for v in self.n)
        z = None
        if self.z_nodes is not None:
            zz = np.asarray(self.z_nodes, dtype=float)
            frac = np.arange(factor) / factor
            z = tuple([*(zz[:-1, None] + np.diff(zz)[:, None] * frac).ravel(), zz[-1]])
        return BoxMesh(self.origin, tuple(v / factor for v in self.h), n, z)  # type: ignore[arg-type]


def element_size_for(
    material: Material, mesh: MeshParameters, track: TrackParameters
) -> tuple[float, float, float]:
    """Element size (hx, hy, hz) by the rule documented in :class:`MeshParameters`."""
    return _element_size(material, mesh.element_size, mesh.f_max, mesh.elements_per_wavelength,
                         track.spacing)


def _element_size(material: Material, size: tuple[float, ...] | None, f_max: float | None,
                  n_per_wl: float, spacing: float) -> tuple[float, float, float]:
    """:func:`element_size_for` from the values themselves (what :func:`node_counts` varies).
    An ``f_max`` so high that no element is small enough gives h = 0 (a mesh of infinitely
    many nodes, which the size check refuses), one so low that an element would span many
    sleeper bays gives one bay."""
    if size is not None:
        return size  # type: ignore[return-value]
    if f_max is not None:
        h = material.c_s / (n_per_wl * f_max)
        # Round down so the sleeper spacing is a whole number of elements: sleeper centres
        # are then nodes and every footprint holds the same node pattern.
        bays = spacing / h - 1e-9 if h > 0.0 else math.inf
        if not math.isfinite(bays):
            return (0.0, 0.0, 0.0)
        h = spacing / max(1, math.ceil(bays))
        return (h, h, h)
    return (DEFAULT_ELEMENT_SIZE,) * 3


def achievable_frequency(
    material: Material, h: tuple[float, float, float], n_per_wl: float
) -> float:
    """Highest frequency resolved with ``n_per_wl`` elements per shear wavelength (Hz)."""
    return material.c_s / (n_per_wl * max(h))


def _count(length: float, h: float) -> int:
    """Number of elements covering ``length`` with size ``h`` (rounded up, tolerant)."""
    return max(2, math.ceil(length / h - 1e-9))


def _count_size(length: float, h: float) -> float:
    """:func:`_count` as a float, infinite where the count is not a number (h = 0, a box
    of 1e300 m): a size to compare, never a loop bound or an allocation."""
    return max(2.0, _ceil(length / h - 1e-9 if h > 0.0 else math.inf))


# ---- the size of a box before it is built ---------------------------------------------

#: The keys :func:`node_counts` reads: the mesh's own and, as ``n_coupling``, ``spacing``
#: and ``length_x``, the coupling zone's (its length and the footprints set the box's x).
SIZE_KEYS = ("element_size", "f_max", "elements_per_wavelength", "margin_x", "half_width",
             "depth", "x_symmetry", "grade_below", "grade_ratio", "grade_max", "n_coupling",
             "spacing", "length_x")


def size_values(mesh: MeshParameters, track: TrackParameters) -> dict[str, Any]:
    """The values of :data:`SIZE_KEYS` in ``mesh`` and ``track``."""
    own = {"n_coupling": track.n_coupling, "spacing": track.spacing,
           "length_x": track.footprint.length_x}
    return {k: own[k] if k in own else getattr(mesh, k) for k in SIZE_KEYS}


def node_counts(material: Material, values: Mapping[str, Any]) -> tuple[float, float, float]:
    """Nodes along x, y and z of the box :func:`build_mesh` builds from ``values``
    (:func:`size_values`), in closed form: no grid, no list, nothing allocated, so that a
    box too large is refused before anything is built. Floats, infinite where the count
    overflows. Exact for a uniform box; with grading in depth, a lower bound of nz within
    a few layers (the geometric series of :func:`graded_depths` summed, not stepped)."""
    hx, hy, hz = _element_size(material, values["element_size"], values["f_max"],
                               values["elements_per_wavelength"], values["spacing"])
    half_zone = 0.5 * (values["n_coupling"] - 1) * values["spacing"]
    n_hi = _count_size(half_zone + 0.5 * values["length_x"] + values["margin_x"], hx)
    nx = n_hi + 1 if values["x_symmetry"] else 2 * n_hi + 1
    ny = _count_size(values["half_width"], hy) + 1
    below = values["grade_below"]
    if below is None:
        return nx, ny, _count_size(values["depth"], hz) + 1
    ratio = 1.2 if values["grade_ratio"] is None else values["grade_ratio"]
    h_max = values["grade_max"] if values["grade_max"] is not None else 4.0 * hz
    return nx, ny, _graded_layers(hz, values["depth"], below, ratio, h_max) + 1


def _graded_layers(hz: float, depth: float, below: float, ratio: float,
                   h_max: float) -> float:
    """A lower bound of the element layers of :func:`graded_depths` (within three): the
    fine layers, then the graded ones hz r, hz r^2, ... up to h_max, then h_max each,
    until the box's depth; all from sums of the series."""
    layers = _count_size(depth, hz)
    fine = _count_size(below, hz)
    rest = (layers - fine) * hz
    if not math.isfinite(layers) or rest <= 0.0 or h_max <= hz:
        return layers if h_max <= hz or not math.isfinite(layers) else fine
    log_r = math.log(ratio)
    # Layers hz r^k below h_max (k = 1 .. n_geo) and what they sum to.
    n_geo = max(0.0, _ceil(math.log(h_max / hz) / log_r) - 1.0)
    geo = hz * ratio * math.expm1(n_geo * log_r) / (ratio - 1.0)
    if geo >= rest:
        graded = _ceil(math.log1p(rest * (ratio - 1.0) / (hz * ratio)) / log_r)
    else:
        graded = n_geo + _ceil((rest - geo) / h_max)
    return fine + max(0.0, graded - 3.0)


def _ceil(x: float) -> float:
    """math.ceil as a float, infinite for an infinite x (math.ceil raises there)."""
    return float(math.ceil(x)) if math.isfinite(x) else math.inf


def build_mesh(material: Material, mesh: MeshParameters, track: TrackParameters) -> BoxMesh:
    """The box under the coupling zone (ARCHITECTURE: x = 0 at the mid-track sleeper).

    Along x the box is snapped to the node grid through x = 0, so sleeper
    centres that are multiples of hx are nodes.
    """
    hx, hy, hz = element_size_for(material, mesh, track)
    half_zone = 0.5 * (track.n_coupling - 1) * track.spacing
    x_hi = half_zone + 0.5 * track.footprint.length_x + mesh.margin_x
    n_hi = _count(x_hi, hx)
    if mesh.x_symmetry:
        x0, nx = 0.0, n_hi + 1
    else:
        x0, nx = -n_hi * hx, 2 * n_hi + 1
    ny = _count(mesh.half_width, hy) + 1
    if mesh.grade_below is None:
        nz = _count(mesh.depth, hz) + 1
        return BoxMesh((x0, 0.0, -(nz - 1) * hz), (hx, hy, hz), (nx, ny, nz))
    depths = graded_depths(hz, mesh.depth, mesh.grade_below,
                           1.2 if mesh.grade_ratio is None else mesh.grade_ratio,
                           mesh.grade_max if mesh.grade_max is not None else 4.0 * hz)
    z = tuple(float(v) for v in -depths[::-1])
    return BoxMesh((x0, 0.0, z[0]), (hx, hy, hz), (nx, ny, len(z)), z)


def graded_depths(hz: float, depth: float, below: float, ratio: float,
                  h_max: float) -> np.ndarray:
    """Node depths 0 = d_0 < d_1 < ... (m, increasing downward) of a depth-graded box:
    layers of ``hz`` down to ``below`` (whole layers, rounded up), then each ``ratio``
    times the one above, capped at ``h_max``, until ``depth`` is reached; the graded
    layers are then scaled together (ratio kept) so that the box ends exactly where the
    uniform box of the same ``hz`` ends (``depth`` rounded up to whole layers of ``hz``):
    grading changes the elements, not the box and its bottom boundary."""
    if h_max < hz:
        raise InvalidArgument("model.mesh.grade_max",
                              f"must be >= the element size hz = {hz} m, got {h_max!r}")
    total = _count(depth, hz) * hz
    n_fine = _count(below, hz)
    layers = [hz] * n_fine
    t = hz
    goal = total - 1e-9 * total
    # ``sum(layers) < goal`` decides each layer; a running sum differs from it by rounding
    # only (at most len * eps * total), so ``sum`` is taken only where that could matter:
    # the same layers as summing every time, in linear rather than quadratic time.
    running = float(sum(layers))
    while running < goal - 4.0 * len(layers) * sys.float_info.epsilon * total or sum(
            layers) < goal:
        t = min(t * ratio, h_max)
        layers.append(t)
        running += t
    rest = total - n_fine * hz
    coarse = np.asarray(layers[n_fine:])
    if coarse.size:
        # Fit the graded layers to the rest: scaled down as they are, or, when that gives
        # a layer finer than hz (a smaller explicit microstep), one layer fewer scaled up,
        # which may exceed h_max by up to 10 % (h_max is a target, not a bound).
        options = [coarse * (rest / coarse.sum())]
        if coarse.size > 1:
            options.append(coarse[:-1] * (rest / coarse[:-1].sum()))
        ok = [c for c in options if c.min() >= hz * (1 - 1e-9) and c.max() <= 1.1 * h_max]
        coarse = ok[0] if ok else options[0]
    d = np.concatenate([[0.0], np.cumsum(np.concatenate([layers[:n_fine], coarse]))])
    d[-1] = total
    return d
