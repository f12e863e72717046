"""Boundary conditions of the soil box: symmetry planes and Lysmer-Kuhlemeyer dashpots.

Faces: ``x_min``, ``x_max``, ``y_min``, ``y_max``, ``z_min`` (bottom) and
``z_max`` (the ground surface, always traction-free). Each face is one of

* ``"symmetric"``: the normal displacement is zero (y = 0, the track centre
  line, always; x = 0 too in quarter models) — v_n = 0, tangential free;
* ``"absorbing"``: viscous dashpots of Lysmer & Kuhlemeyer (1969), traction
  t = -rho c_p v_n n - rho c_s v_t per unit area, lumped on the face nodes with
  their tributary area — the quiet boundary that ABAQUS infinite elements give
  in dynamics (exact for plane waves at normal incidence);
* ``"free"`` or ``"fixed"`` (all three components zero).

Both integrators see the dashpots as a diagonal damping matrix C_b.

Limitation (as for any purely viscous boundary): the dashpots carry no static
load. A net force that persists (the weight of a passing vehicle is part of the
dynamic ballast forces) makes the whole box sink at the terminal velocity
F / sum(c_z) on top of the wave field — for the default medium-soil box and a
50 kN half-axle load 0.04 mm/s, small next to the PPV near the track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import BoxMesh
from .parameters import Material, MeshParameters

__all__ = ["FACES", "Faces", "constrained_mask", "dashpot_diagonal"]

FACES = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
_FACE_AXIS = {
    "x_min": (0, 0),
    "x_max": (0, 1),
    "y_min": (1, 0),
    "y_max": (1, 1),
    "z_min": (2, 0),
    "z_max": (2, 1),
}


@dataclass(frozen=True)
class Faces:
    """The condition on each face of the box."""

    x_min: str = "absorbing"
    x_max: str = "absorbing"
    y_min: str = "symmetric"
    y_max: str = "absorbing"
    z_min: str = "absorbing"
    z_max: str = "free"

    @classmethod
    def from_mesh_parameters(cls, p: MeshParameters) -> Faces:
        far = p.boundary
        return cls(
            x_min="symmetric" if p.x_symmetry else far,
            x_max=far,
            y_min="symmetric",
            y_max=far,
            z_min=far,
            z_max="free",
        )

    def items(self) -> list[tuple[str, str]]:
        return [(f, getattr(self, f)) for f in FACES]


def _face_slice(mesh: BoxMesh, face: str) -> tuple[slice | int, slice | int, slice | int]:
    """Index (k, j, i) into a (nz, ny, nx) nodal array selecting the face's nodes."""
    axis, side = _FACE_AXIS[face]
    idx: list[slice | int] = [slice(None)] * 3
    n = mesh.n[axis]
    idx[2 - axis] = 0 if side == 0 else n - 1
    return tuple(idx)  # type: ignore[return-value]


def _edge_weights(n: int) -> np.ndarray:
    """Tributary fractions of the nodes of a 1D grid: 1/2 at both ends, 1 inside."""
    w = np.ones(n)
    w[0] = w[-1] = 0.5
    return w


def constrained_mask(mesh: BoxMesh, faces: Faces) -> np.ndarray:
    """Boolean (3, nz, ny, nx): True where a displacement component is held at zero."""
    mask = np.zeros(mesh.shape, dtype=bool)
    for face, kind in faces.items():
        sl = _face_slice(mesh, face)
        axis = _FACE_AXIS[face][0]
        if kind == "symmetric":
            mask[(axis, *sl)] = True
        elif kind == "fixed":
            for c in range(3):
                mask[(c, *sl)] = True
    return mask


def dashpot_diagonal(mesh: BoxMesh, faces: Faces, material: Material) -> np.ndarray:
    """Lumped Lysmer-Kuhlemeyer dashpot coefficients (3, nz, ny, nx) in N s/m.

    Node coefficient on an absorbing face with normal axis a: rho*c_p*A for the
    normal component, rho*c_s*A for the two tangential ones, A the node's
    tributary area on that face (edges and corners collect from every absorbing
    face they lie on).
    """
    c = np.zeros(mesh.shape)
    rho_cp = material.rho * material.c_p
    rho_cs = material.rho * material.c_s
    w = [_edge_weights(mesh.n[d]) * mesh.h[d] for d in range(3)]
    if mesh.graded:  # tributary depth: half of each adjacent layer
        dz = mesh.spacing(2)
        w[2] = np.zeros(mesh.nz)
        w[2][:-1] += 0.5 * dz
        w[2][1:] += 0.5 * dz
    for face, kind in faces.items():
        if kind != "absorbing":
            continue
        axis = _FACE_AXIS[face][0]
        # Tributary area on the face: product of the 1D weights of the two in-plane axes.
        wz = w[2] if axis != 2 else np.ones(1)
        wy = w[1] if axis != 1 else np.ones(1)
        wx = w[0] if axis != 0 else np.ones(1)
        area = wz[:, None, None] * wy[None, :, None] * wx[None, None, :]
        sl = _face_slice(mesh, face)
        area = area.squeeze(axis=2 - axis)
        for comp in range(3):
            c[(comp, *sl)] += (rho_cp if comp == axis else rho_cs) * area
    return c
