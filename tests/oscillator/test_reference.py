"""The monolithic exact solution (matrix exponential) against independent checks."""

from __future__ import annotations

import numpy as np
from railcosim.oscillator_server.params import OscillatorParams
from railcosim.oscillator_server.reference import ballast_force, exact_solution, system_matrix
from scipy.integrate import solve_ivp


def test_matches_solve_ivp_over_the_benchmark():
    # The two-mass oscillator benchmark, 10 s. DOP853 at rtol = atol = 1e-12 on |z| <= ~100
    # keeps its global error well below 1e-7 over 10 s; asserted at 1e-7.
    p = OscillatorParams()
    times = np.linspace(0.0, 10.0, 201)
    z = exact_solution(p, times)
    A = system_matrix(p)
    sol = solve_ivp(
        lambda t, y: A @ y, (0, 10), z[0], method="DOP853", t_eval=times, rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(z, sol.y.T, rtol=0, atol=1e-7)


def test_modal_solution_undamped():
    # Independent closed form: undamped modes of M x'' + K x = 0.
    p = OscillatorParams()
    K = np.array([[p.k1 + p.kc, -p.kc], [-p.kc, p.k2 + p.kc]])
    w2, phi = np.linalg.eigh(K)  # unit masses
    w = np.sqrt(w2)
    a = phi.T @ np.array(p.x0)
    b = phi.T @ np.array(p.v0) / w
    t = np.linspace(0, 10, 57)
    x = (phi @ (a[:, None] * np.cos(np.outer(w, t)) + b[:, None] * np.sin(np.outer(w, t)))).T
    z = exact_solution(p, t)
    # expm vs closed form: both to rounding; amplitude ~3 m -> 1e-10 is ample.
    np.testing.assert_allclose(z[:, [0, 2]], x, rtol=0, atol=1e-10)


def test_energy_is_conserved_without_damping():
    p = OscillatorParams()
    z = exact_solution(p, np.linspace(0, 10, 101))
    x1, v1, x2, v2 = z.T
    e = 0.5 * (p.m1 * v1**2 + p.m2 * v2**2 + p.k1 * x1**2 + p.k2 * x2**2 + p.kc * (x1 - x2) ** 2)
    # exact up to expm's rounding: scaling-and-squaring at ||A t|| up to 1.1e4
    # (t = 10 s) loses a few digits (measured ~6e-12 relative); asserted 1e-10.
    np.testing.assert_allclose(e, e[0], rtol=1e-10)


def test_ballast_force_definition():
    p = OscillatorParams(dc=2.0)
    z = np.array([1.0, 3.0, 0.5, -1.0])
    assert ballast_force(p, z) == p.kc * (0.5 - 1.0) + 2.0 * (-1.0 - 3.0)
