"""The rigid footprint against the static stiffness of a rigid rectangle on a half-space.

Reference: the half-sleeper footprint 0.3 m x 1.3 m is, with its mirror image across
the track centre line, a 0.3 m x 2.6 m rigid rectangle; its static vertical stiffness
on a half-space is Gazetas' (1991) closed form, or Pais and Kausel's (1988), which
differ by 4 % for this shape (L/B = 8.7). The soil model's own stiffness is the static
solve of its assembled system in a box whose far faces carry Boussinesq's displacement
(footing_case): the box's size moves it by 0.3 % between R = 2.1 m and 3 m (asserted
below within 1 %).

Tolerances:
* 10 % of each closed form at element sizes of half the footprint's width and finer
  (h = 0.15, 0.1, 0.075 m; the computed stiffness is 0.98, 0.91, 0.98 of Gazetas'
  and 1.02, 0.95, 1.01 of Pais and Kausel's): the closed forms' 4 % spread, plus the
  tie's quantisation (a represented edge is within h/2 of the declared one) and the
  trilinear elements' discretisation error.
* the reported stiffness ratio (the tie's represented rectangle against the declared
  one, rigid_surface) accounts for the quantisation: the computed stiffness divided by
  it is within 10 % of the mean of the two closed forms on every mesh here (0.91 to
  1.00), from 0.3 m elements (one tied node line across the sleeper, a computed
  stiffness 0.78 of Gazetas') to 0.075 m, where the raw stiffness spreads over 0.78 to
  1.08.
* a mesh the soil warns about is one whose computed stiffness is more than 7.5 % off;
  the default 0.3 m mesh is off by more than 10 % (the warning's threshold).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.analytic import (
    boussinesq,
    boussinesq_field,
    rectangle_stiffness_gazetas,
    rectangle_stiffness_pais_kausel,
)
from railcosim.soil_server.rigid_surface import STIFFNESS_TOLERANCE
from railcosim.soil_server.solver import CONFORMANCE_MODEL, SoilSolver

from .footing_case import LENGTH_X, WIDTH_Y, footing_stiffness, footing_system

XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
MU, NU = 155e6 / 2.5, 0.25  # the medium soil
K_GAZETAS = rectangle_stiffness_gazetas(MU, NU, LENGTH_X, 2.0 * WIDTH_Y)
K_PAIS_KAUSEL = rectangle_stiffness_pais_kausel(MU, NU, LENGTH_X, 2.0 * WIDTH_Y)
K_CLOSED = 0.5 * (K_GAZETAS + K_PAIS_KAUSEL)
R_BOX = 2.1  # m: a whole number of elements at every h below


@pytest.fixture(scope="module")
def stiffness():
    """(computed stiffness, reported ratio, warned) per element size."""
    out = {}
    for h in (0.3, 0.2, (0.3, 0.6, 0.6), 0.15, 0.1, 0.075):
        system = footing_system(list(h) if isinstance(h, tuple) else h,
                                2.4 if isinstance(h, tuple) else R_BOX)
        out[h] = (footing_stiffness(system), float(system.rigid.stiffness_ratio[0]),
                  bool(system.rigid.warnings()))
        print(f"h = {h}: K = {out[h][0] / 1e6:.2f} MN/m = {out[h][0] / K_GAZETAS:.4f} Gazetas, "
              f"{out[h][0] / K_PAIS_KAUSEL:.4f} Pais-Kausel; reported ratio {out[h][1]:.4f}")
    return out


def test_closed_forms_match_the_rigid_disc_of_the_same_area():
    """A square 2L x 2L against the rigid disc of equal area, K = 4 G a / (1 - nu) with
    a = 2 L / sqrt(pi) (Boussinesq's punch): Gazetas within 1 %, Pais-Kausel 4.5 %."""
    L = 1.0
    disc = 4.0 * MU * (2.0 * L / np.sqrt(np.pi)) / (1.0 - NU)
    assert abs(rectangle_stiffness_gazetas(MU, NU, 2 * L, 2 * L) / disc - 1.0) < 0.01
    assert abs(rectangle_stiffness_pais_kausel(MU, NU, 2 * L, 2 * L) / disc - 1.0) < 0.045
    assert abs(K_GAZETAS / K_PAIS_KAUSEL - 1.0) < 0.05
    # Symmetric in the two sides; refused for a side that is not > 0.
    assert rectangle_stiffness_gazetas(MU, NU, 0.3, 2.6) == rectangle_stiffness_gazetas(
        MU, NU, 2.6, 0.3)
    with pytest.raises(ValueError, match="two sides"):
        rectangle_stiffness_gazetas(MU, NU, 0.0, 1.0)


def test_boussinesq_field_solves_navier_and_is_free_at_the_surface():
    """Navier's equation mu lap u + (lam + mu) grad div u = 0 by central differences
    (residual below 1e-4 of one term's size: the differences' O(d^2) error is 1e-5),
    zero shear traction on z = 0 and the surface value of :func:`boussinesq`."""
    lam = 2.0 * MU * NU / (1.0 - 2.0 * NU)
    p = np.array([0.7, 0.4, -0.9])
    d = 1e-3
    e = np.eye(3) * d

    def u(x):
        return boussinesq_field(1.0, MU, NU, x[None, :])[0]

    grad = np.array([[(u(p + e[j])[i] - u(p - e[j])[i]) / (2 * d) for j in range(3)]
                     for i in range(3)])
    hess = np.zeros((3, 3, 3))  # d2 u_i / dx_j dx_k
    for j in range(3):
        for k in range(3):
            hess[:, j, k] = (u(p + e[j] + e[k]) - u(p + e[j] - e[k]) - u(p - e[j] + e[k])
                             + u(p - e[j] - e[k])) / (4 * d * d)
    lap = np.trace(hess, axis1=1, axis2=2)
    grad_div = np.array([sum(hess[i, i, k] for i in range(3)) for k in range(3)])
    residual = MU * lap + (lam + MU) * grad_div
    assert np.abs(residual).max() < 1e-4 * np.abs(MU * lap).max()  # O(d^2) differences
    assert np.abs(grad).max() > 0
    # Shear tractions sigma_xz, sigma_yz vanish on the surface away from the load.
    s = np.array([0.5, 0.3, 0.0])
    for i in (0, 1):
        du_dz = (u(s) - u(s - e[2]))[i] / d  # one-sided, from below
        du3_dxi = (u(s + e[i]) - u(s - e[i]))[2] / (2 * d)
        assert abs(du_dz + du3_dxi) < 1e-3 * abs(du3_dxi)
    r = float(np.hypot(*s[:2]))
    assert np.isclose(-u(s)[2], boussinesq(1.0, MU, NU, r), rtol=1e-12)


def test_box_size_does_not_move_the_stiffness():
    k = [footing_stiffness(footing_system(0.15, R)) for R in (R_BOX, 3.0)]
    print(f"h = 0.15: K(R = 2.1) / K(R = 3) = {k[0] / k[1]:.4f}")
    assert abs(k[0] / k[1] - 1.0) < 0.01


def test_stiffness_converges_within_10_percent_of_the_closed_forms(stiffness):
    for h in (0.15, 0.1, 0.075):
        k, _, warned = stiffness[h]
        assert not warned
        assert abs(k / K_GAZETAS - 1.0) < 0.10, (h, k / K_GAZETAS)
        assert abs(k / K_PAIS_KAUSEL - 1.0) < 0.10, (h, k / K_PAIS_KAUSEL)


def test_reported_ratio_accounts_for_the_tie(stiffness):
    raw = [k / K_CLOSED for k, _, _ in stiffness.values()]
    assert max(raw) - min(raw) > 0.25  # the mesh moves the raw stiffness by a lot...
    for h, (k, ratio, _) in stiffness.items():
        assert abs(k / (ratio * K_CLOSED) - 1.0) < 0.10, (h, k / (ratio * K_CLOSED))


def test_warned_meshes_are_off(stiffness):
    assert stiffness[0.3][2] and stiffness[0.3][0] / K_CLOSED < 1.0 - STIFFNESS_TOLERANCE
    for h, (k, ratio, warned) in stiffness.items():
        assert warned == (abs(ratio - 1.0) > STIFFNESS_TOLERANCE), h
        if warned:  # off in the direction the ratio says, by more than 7.5 %
            assert (k / K_CLOSED - 1.0) * (ratio - 1.0) > 0 and abs(k / K_CLOSED - 1) > 0.075, h


def _configured(element_size):
    m = copy.deepcopy(CONFORMANCE_MODEL)
    m["mesh"]["element_size"] = element_size
    return SoilSolver().validate(m, XT).info


def test_configure_reports_areas_and_warns_at_coarse_meshes():
    info = _configured(0.3)  # one tied node line across the 0.3 m sleeper
    assert np.allclose(info["footprint_area"], LENGTH_X * WIDTH_Y, rtol=1e-12)
    # hull x = 0 and y in [0, 1.2] grown by h/4: 0.15 m x 1.275 m
    assert np.allclose(info["footprint_represented_area"], 0.15 * 1.275, rtol=1e-12)
    assert all(r < 1.0 - STIFFNESS_TOLERANCE for r in info["footprint_stiffness_ratio"])
    (msg,) = info["warnings"]
    assert msg.startswith("model.footprint:") and "0.15 m x 1.275 m" in msg
    info = _configured(0.6)  # the CI mesh: x grown to +-0.15 m, y to 1.35 m
    assert np.allclose(info["footprint_represented_area"], 0.3 * 1.35, rtol=1e-12)
    assert info["warnings"] == []


def test_quarter_model_footprint_is_cut_at_the_symmetry_plane():
    system = footing_system(0.15, R_BOX)
    dec, rep = system.rigid.declared[0], system.rigid.represented[0]
    np.testing.assert_allclose(dec, [0.0, 0.15, 0.0, 1.3], atol=1e-12)
    # tied x in {0, 0.15} (cut at x = 0: no growth there), y up to 1.2: grown by 0.0375 m
    np.testing.assert_allclose(rep, [0.0, 0.1875, 0.0, 1.2375], atol=1e-12)
