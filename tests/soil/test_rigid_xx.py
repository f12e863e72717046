"""Rigid surfaces and the X-X ballast element against static solutions of the assembled system.

Reference: the static solution of the reduced sparse system (scipy spsolve) on
a small box with a clamped far boundary (so a static state exists). The
dynamic runs are damped (beta = 0.002 s) until the transient has decayed below
1e-4 of the static value; both integrators must land on it, with every
footprint node exactly at its rigid DOF, the elastic reactions of the
footprint nodes (full K u, not the reduced system) balancing the applied force,
and in X-X the soil's ballast force k_b (q_g - q_s) (positive downward)
matching the static ballast force.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from railcosim.protocol.signals import InputSignal
from railcosim.protocol.solver import CouplingSpec
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.solver import SoilSolver
from railcosim.soil_server.system import SoilSystem
from scipy.sparse.linalg import spsolve

MODEL = {
    "material": {"E": 155e6, "beta": 2e-3},
    "mesh": {
        "element_size": 0.6,
        "margin_x": 1.2,
        "half_width": 3.0,
        "depth": 2.4,
        "boundary": "fixed",
    },
    "track": {"n_coupling": 3, "spacing": 0.6},
    "footprint": {"length_x": 0.3, "width_y": 1.3},
    "receivers": {"distances": [0.0, 1.2]},
}
XT = CouplingSpec("x-t", "lower", ("ballast_force",), ("ground_motion",))
XX = CouplingSpec("x-x", "lower", ("sleeper_motion",), ("ground_motion", "soil_ballast_force"))
H = 2e-3
T_END = 0.8


def _model(kind):
    m = {k: dict(v) for k, v in MODEL.items()}
    m["integrator"] = {"kind": kind}
    return m


def _run(kind, coupling, samples):
    s = SoilSolver()
    s.configure(_model(kind), coupling)
    s.initialize(0.0)
    name = coupling.inputs[0]
    t = 0.0
    for _ in range(round(T_END / H)):
        res = s.step(t, H, {name: InputSignal(t, H, samples[None])})
        t += H
    return s, res


@pytest.fixture(scope="module")
def reduced():
    system = SoilSystem(SoilParameters.from_mapping(MODEL))
    return system, system.reduced_matrices()


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_rigid_surface_static_force_balance(reduced, kind):
    system, red = reduced
    f_down = np.array([0.0, 20e3, 5e3])  # ballast forces on the soil, positive downward
    F = np.zeros(red.n)
    F[red.rigid_dofs] = -f_down
    q_ref = spsolve(red.K.tocsc(), F)
    solver, res = _run(kind, XT, f_down)
    q = res.outputs["ground_motion"][:, 0]
    np.testing.assert_allclose(q, q_ref[red.rigid_dofs], rtol=1e-3)
    assert np.all(q[1:] < 0)  # a downward force moves the ground down
    assert np.abs(res.outputs["ground_motion"][:, 1]).max() < 1e-4 * np.abs(q).max() / H
    u = solver.integrator.displacement().reshape(3, -1)
    for r in range(system.rigid.n):
        nodes = system.rigid.nodes_of(r)
        assert np.all(u[2, nodes] == q[r])  # tied exactly
    # Reactions with the full, unreduced K: the footprint's z-forces sum to the load.
    Ku = (system.stiffness() @ u.ravel()).reshape(3, -1)
    for r in range(system.rigid.n):
        np.testing.assert_allclose(
            Ku[2, system.rigid.nodes_of(r)].sum(), -f_down[r], atol=2e-3 * f_down.max()
        )


@pytest.mark.parametrize("kind", ["explicit", "hht"])
def test_xx_static_ballast_force(reduced, kind):
    _, red = reduced
    kb = 25.5e6
    qs = np.array([[-1e-3, 0.0], [-2e-3, 0.0], [0.0, 0.0]])  # sleepers held down, at rest
    e = sp.csr_matrix((np.full(3, kb), (red.rigid_dofs, red.rigid_dofs)), shape=(red.n, red.n))
    F = np.zeros(red.n)
    F[red.rigid_dofs] = kb * qs[:, 0]
    q_ref = spsolve((red.K + e).tocsc(), F)[red.rigid_dofs]
    f_ref = kb * (q_ref - qs[:, 0])  # on the soil, positive downward (compression)
    _, res = _run(kind, XX, qs)
    gm = res.outputs["ground_motion"]
    f = res.outputs["soil_ballast_force"]
    np.testing.assert_allclose(gm[:, 0], q_ref, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(f, f_ref, rtol=2e-3, atol=1e-3 * np.abs(f_ref).max())
    assert f[1] > 0  # the sleeper pressed down compresses the ballast: force on soil downward
    # At rest the soil's ballast force is the spring force alone: k_b (q_g - q_s).
    np.testing.assert_allclose(f, kb * (gm[:, 0] - qs[:, 0]), atol=2e-3 * np.abs(f_ref).max())
