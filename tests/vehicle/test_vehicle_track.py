"""Track assembly, beam elements, Hermite shape functions and the banded kernels.

References: scipy's dense/banded LAPACK (to rounding, 1e-12 relative), the
Euler-Bernoulli cantilever (tip deflection P L^3 / 3EI, exact for cubic
Hermite elements), the rigid-body properties of a free beam element, and
conservation of mass and weight by the assembly.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
from railcosim.vehicle_server.banded import (
    KD,
    band_cholesky,
    band_matvec,
    band_matvec3,
    band_solve,
    band_solve2,
    bandwidth,
    to_rows,
)
from railcosim.vehicle_server.contact import contact_vector, hermite
from railcosim.vehicle_server.model import VehicleModel
from railcosim.vehicle_server.parameters import VehicleParams
from railcosim.vehicle_server.track import assemble, beam_element
from vehicle_helpers import SHORT


def _random_spd_band(n: int, rng) -> sp.csr_matrix:
    A = sp.diags(np.full(n, 4.0 * KD + 1.0) + rng.random(n))
    for d in range(1, min(KD, n - 1) + 1):
        off = sp.diags(rng.standard_normal(n - d), d, shape=(n, n))
        A = A + off + off.T
    return sp.csr_matrix(A)


@pytest.mark.parametrize("n", [1, 3, 5, 9, 57])
def test_band_kernels_match_lapack(n):
    rng = np.random.default_rng(n)
    A = _random_spd_band(n, rng)
    Ad = A.toarray()
    rows = to_rows(A)
    fac = np.zeros((n, KD + 1))
    assert band_cholesky(rows, fac)
    b, c = rng.standard_normal(n), rng.standard_normal(n)
    x = b.copy()
    band_solve(fac, x)
    ref = sla.solve(Ad, b, assume_a="pos")
    assert np.allclose(x, ref, rtol=1e-12, atol=1e-14)
    x2, y2 = b.copy(), c.copy()
    band_solve2(fac, x2, y2)
    assert np.array_equal(x2, x)  # same arithmetic as the single solve
    assert np.allclose(y2, sla.solve(Ad, c, assume_a="pos"), rtol=1e-12, atol=1e-14)
    out = np.zeros(n)
    band_matvec(rows, b, out)
    assert np.allclose(out, Ad @ b, rtol=1e-13, atol=1e-13)
    out = np.ones(n)
    band_matvec3(rows, b, 2.0 * rows, c, 3.0 * rows, b + c, out)
    assert np.allclose(out, 1.0 + Ad @ b + 2 * Ad @ c - 3 * Ad @ (b + c), rtol=1e-12, atol=1e-12)


def test_band_cholesky_refuses_an_indefinite_matrix():
    A = sp.csr_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    assert not band_cholesky(to_rows(A), np.zeros((2, KD + 1)))


def test_beam_element_cantilever_is_exact():
    """Clamped at x = 0, point load P at the tip: w(L) = P L^3/(3 EI), theta(L) = P L^2/(2 EI).

    Cubic Hermite elements contain the exact (cubic) solution, so any mesh
    reproduces it to rounding.
    """
    EI, P, Ltot, ne = 4.2e6, 1e4, 3.0, 5
    k, _ = beam_element(EI, 1.0, Ltot / ne)
    n = 2 * (ne + 1)
    K = np.zeros((n, n))
    for e in range(ne):
        K[2 * e: 2 * e + 4, 2 * e: 2 * e + 4] += k
    f = np.zeros(n)
    f[-2] = P
    u = np.linalg.solve(K[2:, 2:], f[2:])
    assert u[-2] == pytest.approx(P * Ltot**3 / (3 * EI), rel=1e-12)
    assert u[-1] == pytest.approx(P * Ltot**2 / (2 * EI), rel=1e-12)


def test_beam_element_rigid_modes_and_mass():
    L, rhoA = 0.3, 49.76
    k, m = beam_element(4.2e6, rhoA, L)
    translation = np.array([1.0, 0.0, 1.0, 0.0])
    rotation = np.array([-L / 2, 1.0, L / 2, 1.0])  # w = x - L/2, theta = 1
    assert np.allclose(k @ translation, 0.0, atol=1e-6)
    assert np.allclose(k @ rotation, 0.0, atol=1e-6)
    assert translation @ m @ translation == pytest.approx(rhoA * L, rel=1e-14)
    # rotary inertia about the centre: rhoA L^3 / 12
    assert rotation @ m @ rotation == pytest.approx(rhoA * L**3 / 12, rel=1e-12)


def test_hermite_shape_functions_interpolate_cubics():
    L = 0.3
    n = np.empty(4)
    for xi in np.linspace(0.0, 1.0, 7):
        hermite(xi, L, n)
        x = xi * L
        for c in ([1, 0, 0, 0], [0.2, -1.5, 0, 0], [0.1, 0.3, -2.0, 4.0]):
            w = lambda s, c=c: c[0] + c[1] * s + c[2] * s**2 + c[3] * s**3  # noqa: E731
            dw = lambda s, c=c: c[1] + 2 * c[2] * s + 3 * c[3] * s**2  # noqa: E731
            nodal = np.array([w(0.0), dw(0.0), w(L), dw(L)])
            assert n @ nodal == pytest.approx(w(x), abs=1e-14)


def test_assembly_conserves_mass_and_weight_and_is_banded():
    p = VehicleParams.from_mapping(SHORT)
    tr = assemble(p)
    dm = tr.dofs
    assert bandwidth(tr.K) <= KD and bandwidth(tr.M) <= KD and bandwidth(tr.C) <= KD
    for A in (tr.M, tr.C, tr.K):
        assert abs(A - A.T).max() == 0.0
    rail_len = dm.x_end - dm.x_start
    assert rail_len == pytest.approx((p.sleeper.count - 1) * p.sleeper.spacing)
    # a unit vertical translation of everything carries the whole mass
    u = np.zeros(dm.n_dof)
    u[dm.rail_w] = 1.0
    u[dm.sleeper] = 1.0
    u[dm.wheel] = 1.0
    total = p.rail.mass_per_length * rail_len + p.sleeper.count * p.sleeper.mass + p.wheelset.mass
    assert u @ (tr.M @ u) == pytest.approx(total, rel=1e-13)
    assert u @ tr.f_gravity == pytest.approx(-total * p.gravity, rel=1e-13)
    # the same translation only stretches the ballast: energy = n k_b / 2
    assert 0.5 * u @ (tr.K @ u) == pytest.approx(0.5 * p.sleeper.count * p.ballast.k, rel=1e-12)
    # the ground load of the coupling sleepers only
    assert sorted(tr.ground_k.nonzero()[0]) == sorted(dm.coupling_dof)
    assert np.allclose(tr.ground_k.sum(axis=0), p.ballast.k)
    assert np.allclose(tr.ground_d.sum(axis=0), p.ballast.d)
    # sleepers sit under every elements_per_bay-th rail node, at the same x
    assert np.allclose(dm.node_x[:: p.rail.elements_per_bay], dm.sleeper_x)


def test_contact_vector_spreads_a_load_with_its_resultant():
    """The Hermite load of P at x has resultant P and moment P x (Nielsen)."""
    m = VehicleModel.from_mapping(SHORT)
    dm = m.dofs
    for x in (-4.0, -0.15, 0.0, 0.07, 3.3):
        idx, val = contact_vector(dm, x)
        f = np.zeros(dm.n_dof)
        f[idx[:4]] = val[:4]
        assert f[dm.rail_w].sum() == pytest.approx(1.0, abs=1e-14)
        moment = (f[dm.rail_w] * dm.node_x).sum() + f[dm.rail_theta].sum()
        assert moment == pytest.approx(x, abs=1e-13)
        assert val[4] == -1.0 and idx[4] == dm.wheel
