"""Mappings between non-matching coupling points (beyond the paper; preCICE's data mapping).

When the lower solver declares coupling points of its own (``interface`` in its configure
reply) that are not the upper's, every coupling variable is carried across from the
points of the side that produced it to the points of the side that receives it, along
the track (x; the catalogue's variables are vertical quantities per point):

* a **motion** (a field sampled at the points: ``ground_motion``, ``sleeper_motion``)
  *consistently*: v_target = W v_source, with W (n_target, n_source) the interpolation
  from the source's points to the target's. Every row of W sums to 1, so a constant
  field is reproduced exactly; the linear mapping reproduces every linear field.
* a **force** (what each point carries, unit N: ``ballast_force``) *conservatively*,
  with the transpose of the consistent interpolation the other way: f_target = W^T
  f_source, W (n_source, n_target) the interpolation from the target's points to the
  source's. Then::

      sum_j f_target,j      = (W 1)^T f_source = sum_i f_source,i     (W 1 = 1: any mapping)
      sum_j x_j f_target,j  = (W x)^T f_source = sum_i x_i f_source,i (W x = x: linear)
      f_source . (W v)      = (W^T f_source) . v                      (the same power)

  so total force and, for the linear mapping, its moment about any point are conserved
  to round-off, and the power a force does on the motion is the same on both sides. In
  X-T the force's W is the ground motion's (both between the soil's points and the
  sleepers), so the mapping itself creates no interface energy.

A point to interpolate at must lie within the span [x_0, x_{n-1}] of the points it is
interpolated from, to within :attr:`PointMapping.SPAN_TOL` (relative to the largest |x|,
at least 1 m); one just outside takes the end point's value. Anything else (a point
beyond the other side's interface, two sides that do not overlap, an empty side, points
not in increasing x as every coupling array orders them) is a :class:`MappingError` at
set-up naming both sides and the offending point.

Registry: :data:`railcosim.master.mappings.MAPPINGS`, name -> class; every entry is tested
against the same contract (tests/master/test_master_mapping.py).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from railcosim.protocol.errors import CapabilityMismatch
from railcosim.protocol.variables import VARIABLES

from ..couplings.base import Link

__all__ = ["CouplingMap", "MappingError", "PointMapping", "Points", "is_force"]


class MappingError(CapabilityMismatch):
    """The coupling points of the two sides cannot be mapped (names both and the point)."""


@dataclass(frozen=True, eq=False)
class Points:
    """One side's coupling points as a mapping sees them: ``x`` along the track (m), in the
    order of every coupling array, and ``side``, who declared them (for messages)."""

    x: np.ndarray
    side: str

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=np.float64).reshape(-1)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)

    @property
    def n(self) -> int:
        return int(self.x.size)


def is_force(variable: str) -> bool:
    """True for a force per point (unit N), which is mapped conservatively (module doc)."""
    return VARIABLES[variable].unit == "N"


class PointMapping(ABC):
    """The interpolation W (n_target, n_source) from the points ``source`` to the points
    ``target``; :meth:`consistent` carries a field source -> target, :meth:`conservative`
    a force target -> source (module doc). The constructor checks the points,
    :meth:`_weights_impl` computes W."""

    NAME: ClassVar[str]
    #: How far outside the source's span a target point may lie, relative to the largest
    #: |x| of both sides (at least 1 m): the tolerance of the coupling-point check.
    SPAN_TOL: ClassVar[float] = 1e-6

    def __init__(self, source: Points, target: Points):
        for side, other in ((source, target), (target, source)):
            _check_points(self.NAME, side, other)
        scale = max(1.0, float(np.max(np.abs(source.x))), float(np.max(np.abs(target.x))))
        self.tolerance = self.SPAN_TOL * scale
        lo, hi = float(source.x[0]), float(source.x[-1])
        outside = (target.x < lo - self.tolerance) | (target.x > hi + self.tolerance)
        if outside.any():
            i = int(np.nonzero(outside)[0][0])
            what = ("the two sides' coupling points do not overlap"
                    if outside.all() else "a point lies beyond the other side's interface")
            raise MappingError(
                f"mapping {self.NAME!r}: {what}: point {i} of {target.side} at "
                f"x = {target.x[i]:.9g} m is outside the span [{lo:.9g}, {hi:.9g}] m of the "
                f"coupling points of {source.side} (tolerance {self.tolerance:.3g} m); every "
                f"point must lie between the other side's first and last points",
                op="configure")
        self.source, self.target = source, target
        W = np.asarray(self._weights_impl(source.x, np.clip(target.x, lo, hi)), dtype=np.float64)
        if W.shape != (target.n, source.n):  # a registry entry's bug, not the solvers'
            raise ValueError(f"mapping {self.NAME!r} made weights of shape {W.shape}, "
                             f"expected {(target.n, source.n)}")
        W.setflags(write=False)
        self.matrix = W

    def consistent(self, values: np.ndarray, axis: int = 0) -> np.ndarray:
        """A field on the source's points (along ``axis``) at the target's: W v."""
        return _along(self.matrix, values, axis)

    def conservative(self, values: np.ndarray, axis: int = 0) -> np.ndarray:
        """A force on the target's points (along ``axis``) onto the source's: W^T f."""
        return _along(self.matrix.T, values, axis)

    @abstractmethod
    def _weights_impl(self, source: np.ndarray, target: np.ndarray) -> np.ndarray:
        """W (n_target, n_source) for increasing ``source`` and ``target`` within its span."""


class CouplingMap:
    """The operator of every coupling link between the two sides' points: ``links`` (the
    coupling type's), ``points`` role -> :class:`Points`, ``kind`` the mapping class. A
    motion is interpolated from its source's points to its target's, a force spread with
    the transpose of the interpolation from its target's points to its source's (module
    doc); one W serves every link between the same two point sets."""

    def __init__(self, kind: type[PointMapping], links: Iterable[Link],
                 points: Mapping[str, Points]):
        self.kind = kind
        self.points = dict(points)
        made: dict[tuple[str, str], PointMapping] = {}
        self._ops: dict[tuple[str, str], tuple[PointMapping, bool]] = {}
        for link in links:
            force = is_force(link.variable)
            pair = (link.target, link.source) if force else (link.source, link.target)
            if pair not in made:
                made[pair] = kind(points[pair[0]], points[pair[1]])
            self._ops[(link.source, link.variable)] = (made[pair], force)

    def apply(self, source: str, variable: str, values: np.ndarray, axis: int = 0) -> np.ndarray:
        """``variable`` output by ``source`` (points along ``axis``) on the receiver's points."""
        mapping, force = self._ops[(source, variable)]
        return mapping.conservative(values, axis) if force else mapping.consistent(values, axis)

    def describe(self) -> dict[str, object]:
        """Plain data for the results summary: the mapping and each side's point count."""
        return {"kind": self.kind.NAME, "points": {r: p.n for r, p in self.points.items()},
                "conservative": sorted(v for (_, v), (_, f) in self._ops.items() if f),
                "consistent": sorted(v for (_, v), (_, f) in self._ops.items() if not f)}


def _check_points(name: str, side: Points, other: Points) -> None:
    """MappingError unless ``side`` holds at least one finite point, in increasing x."""
    x = side.x
    if x.size == 0:
        raise MappingError(f"mapping {name!r}: {side.side} declares no coupling point, "
                           f"{other.side} {other.n}: there is nothing to map onto",
                           op="configure")
    if not np.isfinite(x).all():
        i = int(np.nonzero(~np.isfinite(x))[0][0])
        raise MappingError(f"mapping {name!r}: point {i} of {side.side} is at "
                           f"x = {float(x[i])!r}", op="configure")
    step = np.diff(x)
    if (step <= 0.0).any():
        i = int(np.nonzero(step <= 0.0)[0][0]) + 1
        raise MappingError(
            f"mapping {name!r}: point {i} of {side.side} at x = {x[i]:.9g} m does not follow "
            f"point {i - 1} at {x[i - 1]:.9g} m: coupling points must be in increasing x "
            f"(mapped against the {other.n} of {other.side})", op="configure")


def _along(W: np.ndarray, values: np.ndarray, axis: int) -> np.ndarray:
    """W applied to the point axis ``axis`` of ``values`` (C-contiguous float64 result)."""
    a = np.moveaxis(np.asarray(values, dtype=np.float64), axis, 0)
    if a.shape[0] != W.shape[1]:
        raise ValueError(f"values have {a.shape[0]} points along axis {axis}, the mapping "
                         f"takes {W.shape[1]}")
    out = np.tensordot(W, a, axes=(1, 0))
    return np.ascontiguousarray(np.moveaxis(out, 0, axis))
