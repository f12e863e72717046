"""Boundary conditions: dashpot coefficients integrate to rho*c*area; symmetry constraints."""

from __future__ import annotations

import numpy as np
from railcosim.soil_server.boundary import Faces, constrained_mask, dashpot_diagonal
from railcosim.soil_server.mesh import BoxMesh
from railcosim.soil_server.parameters import Material

MAT = Material()


def test_dashpot_totals_per_face():
    mesh = BoxMesh((0.0, 0.0, -1.6), (0.3, 0.25, 0.2), (6, 5, 9))
    (x0, x1), (y0, y1), (z0, z1) = mesh.extent
    faces = Faces(
        x_min="free", x_max="absorbing", y_min="symmetric", y_max="free", z_min="free", z_max="free"
    )
    c = dashpot_diagonal(mesh, faces, MAT)
    area = (y1 - y0) * (z1 - z0)
    rho = MAT.rho
    # Lumped nodal dashpots sum to the face integral of rho*c_p (normal), rho*c_s (tangential).
    np.testing.assert_allclose(c[0].sum(), rho * MAT.c_p * area, rtol=1e-12)
    np.testing.assert_allclose(c[1].sum(), rho * MAT.c_s * area, rtol=1e-12)
    np.testing.assert_allclose(c[2].sum(), rho * MAT.c_s * area, rtol=1e-12)
    assert np.all(c[:, :, :, :-1] == 0.0)  # nothing off the x_max face
    bottom = Faces(
        x_min="free", x_max="free", y_min="symmetric", y_max="free", z_min="absorbing", z_max="free"
    )
    cb = dashpot_diagonal(mesh, bottom, MAT)
    np.testing.assert_allclose(cb[2].sum(), rho * MAT.c_p * (x1 - x0) * (y1 - y0), rtol=1e-12)


def test_symmetry_plane_holds_normal_component_only():
    mesh = BoxMesh((0.0, 0.0, -1.0), (0.5, 0.5, 0.5), (4, 4, 3))
    faces = Faces(
        x_min="symmetric",
        x_max="absorbing",
        y_min="symmetric",
        y_max="fixed",
        z_min="absorbing",
        z_max="free",
    )
    m = constrained_mask(mesh, faces)
    assert m[1, :, 0, :].all() and m[0, :, :, 0].all()
    assert not m[2, :, 0, 1:].any()  # v_z free on y = 0 (away from the fixed face)
    assert m[:, :, -1, :].all()  # fixed face: all components
    assert not m[:, :, 1:-1, 1:].any()
