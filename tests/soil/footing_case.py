"""Static vertical stiffness of one rigid footprint: the soil model's own assembly, a box
whose far faces carry Boussinesq's point-load displacement (railcosim.soil_server.analytic).

Quarter model (symmetry planes x = 0 and y = 0) of one footprint at x = 0, medium soil.
The far faces (x = R, y = R, z = -R) are held at the displacement of a point load equal to
the footing's total load (four times the quarter's), so that the finite box stands for the
half-space: a rigid footing's field differs from the point load's by its near field only,
which decays faster than 1/r (the dipole vanishes by symmetry), where a clamped box would
stiffen the footing by a term in L/R. The problem is linear: one solve with the unit load
on the rigid DOF and the boundary displacement of the unit load gives the compliance.
"""

from __future__ import annotations

import numpy as np
from railcosim.soil_server.analytic import boussinesq_field
from railcosim.soil_server.linear_solver import factorize
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.system import SoilSystem

LENGTH_X, WIDTH_Y = 0.3, 1.3  # the half-sleeper footprint, m


def footing_system(h, R, length_x=LENGTH_X, width_y=WIDTH_Y):
    """The soil model of one footprint in a quarter box [0, R] x [0, R] x [-R, 0] (m)."""
    model = {
        "material": "medium",
        "mesh": {"element_size": h, "x_symmetry": True, "margin_x": R - 0.5 * length_x,
                 "half_width": R, "depth": R, "boundary": "fixed"},
        "track": {"n_coupling": 1, "spacing": 0.6},
        "footprint": {"length_x": length_x, "width_y": width_y},
        "receivers": {"distances": [0.0], "x": 0.0},
        "integrator": {"kind": "hht"},
    }
    return SoilSystem(SoilParameters.from_mapping(model))


def footing_stiffness(system):
    """Static vertical stiffness (N/m) of the full footprint (four quarters)."""
    mesh, mat = system.mesh, system.material
    red = system.reduced_matrices()
    N = mesh.n_nodes
    X = mesh.coordinates()
    (_, x_hi), (_, y_hi), (z_lo, _) = mesh.extent
    tol = 1e-9 * max(mesh.h)
    far = (X[:, 0] > x_hi - tol) | (X[:, 1] > y_hi - tol) | (X[:, 2] < z_lo + tol)
    g = np.zeros((3, N))
    g[:, far] = boussinesq_field(4.0, mat.mu, mat.nu, X[far]).T  # 4 N down on the whole
    g = g.ravel()
    g[red.red_index >= 0] = 0.0  # only the held DOFs carry the boundary displacement
    rhs = -(red.T.T @ (system.stiffness() @ g))
    rhs[red.rigid_dofs[0]] -= 1.0  # 1 N down on the quarter
    q = factorize(red.K).solve(rhs)[red.rigid_dofs[0]]
    return 4.0 / -q
