"""The explicit microstep: largest-eigenvalue estimate and the damped stability limit.

References: lambda_max of the generalized problem K x = lambda M x on the free
DOFs by scipy ARPACK (eigsh); the Gershgorin bound must lie above it; the
power-iteration estimate within 1 % below it. Then the limit itself: with
dt 5 % above 2/omega (sqrt(1 + xi^2) - xi) the scheme blows up, 5 % below it
stays bounded — for beta = 0 and for the paper's beta = 0.0004 s on a stiff soil
(xi ~ 1, where the damping reduction matters by a factor ~2.4).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from railcosim.protocol.errors import Divergence
from railcosim.soil_server.explicit import ExplicitIntegrator
from railcosim.soil_server.parameters import SoilParameters
from railcosim.soil_server.system import SoilSystem
from scipy.sparse.linalg import eigsh


def small_model(beta=0.0, E=155e6, boundary="absorbing"):
    return {
        "material": {"E": E, "beta": beta},
        "mesh": {
            "element_size": 0.6,
            "margin_x": 1.2,
            "half_width": 2.4,
            "depth": 2.4,
            "boundary": boundary,
        },
        "track": {"n_coupling": 3, "spacing": 0.6},
        "receivers": {"distances": [0.0, 1.2]},
    }


def exact_lambda_max(system):
    K = system.stiffness()
    free = ~system.full_constrained().ravel()
    idx = np.nonzero(free)[0]
    Kf = K[idx][:, idx]
    Mf = sp.diags(system.full_mass().ravel()[idx])
    return float(eigsh(Kf, k=1, M=Mf, which="LA", return_eigenvectors=False)[0])


def test_lambda_estimates_bracket_the_exact_value():
    system = SoilSystem(SoilParameters.from_mapping(small_model()))
    exact = exact_lambda_max(system)
    power = system.lambda_max_power()
    gersh = system.lambda_max_gershgorin()
    assert gersh >= exact * (1 - 1e-9)
    assert exact * 0.99 <= power <= exact * (1 + 1e-9)


class _Kick:
    """A short sharp vertical force on every rigid surface: excites the whole spectrum."""

    def rigid_force(self, tau, out):
        out[:] = 1e4 if tau < 1e-4 else 0.0


@pytest.mark.parametrize("beta,E", [(0.0, 155e6), (4e-4, 750e6)])
def test_damped_stability_limit(beta, E):
    params = SoilParameters.from_mapping(small_model(beta=beta, E=E, boundary="free"))
    system = SoilSystem(params)
    lam = exact_lambda_max(system)
    omega = math.sqrt(lam)
    xi = 0.5 * beta * omega
    dt_crit = 2 / omega * (math.sqrt(1 + xi * xi) - xi)
    n = 3
    integ = ExplicitIntegrator(system, params.integrator, np.zeros(n), np.zeros(n))
    # The integrator's own limit is the formula with the power-iteration estimate.
    assert integ.dt_critical >= dt_crit * (1 - 1e-9)
    assert integ.dt_critical <= dt_crit * 1.01
    assert integ.dt == pytest.approx(params.integrator.safety * integ.dt_critical)

    def run(dt, steps=400):
        integ.reset()
        integ._dt = dt  # force the microstep (the test probes the limit itself)
        t = 0.0
        for _ in range(steps):
            integ.advance(t, dt, _Kick())
            t += dt
        return np.abs(integ.velocity()).max()

    assert run(0.95 * dt_crit) < 1.0  # bounded (the kick gives ~1e-2 m/s)
    with pytest.raises(Divergence):
        run(1.05 * dt_crit)
