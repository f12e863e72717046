"""The whole solver against an independent integrator on the public linear model.

Reference: scipy's DOP853 (explicit Runge-Kutta of order 8, rtol 1e-11) on
the first-order form of M q'' + C q' + K q = f_g - g(t) f_Hz(g.q) built
only from :class:`railcosim.vehicle_server.model.VehicleModel`'s documented matrices,
contact vector and Hertz law (the API a monolithic reference uses), started
from the same static state, on the short track at 300 km/h with rigid
ground. The solver runs at tolerance 1e-10 m; asserted: the wheel
displacement to 1e-10 m (measured ~4e-12 m) and the contact force to
1e-4 of its range over the run (measured 7e-5 over 10 ms; the force is
the stiffest output: k_t ~ 1.4e9 N/m times the displacement error).
This ties the condensed Newmark step, the contact spreading and the
microstep control to the plain equations of motion.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.sparse.linalg import splu
from vehicle_helpers import SHORT, make_solver, merged, run


@pytest.mark.parametrize("n_steps", [2, pytest.param(10, marks=pytest.mark.slow)])
def test_solver_matches_solve_ivp_on_the_linear_model(n_steps):
    model = merged(SHORT, {"wheelset": {"x0": -4.5}, "integrator": {"tolerance": 1e-10}})
    s, _ = make_solver(model, ground=False)
    H = 1e-3
    out = run(s, n_steps, H, None, record=("contact_force", "wheel_displacement_absolute"))
    m = s.model
    N = m.n_dof
    lu = splu(m.M.tocsc())
    k_hz = m.params.contact.k_hz

    def force(t, q):
        idx, val = m.contact_vector(t)
        delta = val @ q[idx]
        return idx, val, (k_hz * delta**1.5 if delta > 0 else 0.0)

    def rhs(t, y):
        q, v = y[:N], y[N:]
        idx, val, f = force(t, q)
        F = m.f_gravity - m.K @ q - m.C @ v
        F[idx] -= val * f
        return np.concatenate([v, lu.solve(F)])

    times = H * np.arange(1, n_steps + 1)
    sol = solve_ivp(rhs, (0.0, times[-1]), np.concatenate([s.static.q, np.zeros(N)]),
                    method="DOP853", rtol=1e-11, atol=1e-14, t_eval=times)
    assert sol.status == 0
    z = sol.y[m.dofs.wheel]
    assert np.max(abs(z - out["wheel_displacement_absolute"][:, 0])) < 1e-10
    f_ref = np.array([force(t, sol.y[:N, k])[2] for k, t in enumerate(sol.t)])
    f_all = np.r_[s.static.contact_force, f_ref]
    assert np.max(abs(f_ref - out["contact_force"][:, 0])) < 1e-4 * np.ptp(f_all)
