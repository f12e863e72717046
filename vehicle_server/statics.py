"""Step 0: static equilibrium of vehicle and track under gravity, soil held fixed (paper §4).

Solve R(q) = K q + g f(g.q + r) - f_g = 0 (ground motion zero) by Newton
with the Jacobian J = K + k_t g g^T, k_t = df/ddelta = 1.5 k_Hz delta^0.5.
K is singular in the wheel's DOF (the wheel has mass only), J is not while
in contact; the Newton step is condensed by block elimination on (track,
wheel), with K_t the track block (positive definite: every sleeper is held
by its ballast):

    R_z = m_v g - f,   Delta_t = -K_t^-1 (R_t + N R_z),   Delta_z = N.Delta_t - R_z / k_t.

The initial guess is the unloaded track with the wheel pressed by the Hertz
compression of its weight, delta = (m_v g / k_Hz)^(2/3), so R_z = 0 and the
first step is the exact linear track solution: Newton converges in one
iteration (the second only confirms it). With the ``moving_force`` contact
the load is m_v g whatever delta, and the wheel is placed with the same
Hertz compression.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from railcosim.protocol.errors import SolverFailure

from .banded import KD, band_cholesky, band_solve, to_rows
from .contact import hertz_static_compression

__all__ = ["StaticState", "static_equilibrium"]


@dataclass(frozen=True)
class StaticState:
    """The static equilibrium: q (n_dof,), contact force (N), compression (m), x0 (m)."""

    q: np.ndarray
    contact_force: float
    compression: float
    x0: float
    iterations: int
    residual: float  # max |R| / max |f_g| at the solution


def static_equilibrium(model, max_iterations: int = 20, rtol: float = 1e-12) -> StaticState:
    """Static equilibrium of ``model`` (a :class:`~railcosim.vehicle_server.model.VehicleModel`)."""
    p = model.params
    tr = model.track
    dm = tr.dofs
    wheel = dm.wheel
    track = np.arange(dm.n_dof) != wheel
    if wheel != dm.n_dof - 1:  # the band slice below relies on it
        raise RuntimeError("the wheel DOF must be the last one")
    factor = np.zeros((dm.n_dof - 1, KD + 1))
    if not band_cholesky(to_rows(tr.K[:-1, :-1]), factor):
        # The ballast holds every sleeper, so K is positive definite in exact arithmetic;
        # in double precision a rail far stiffer than its supports (E I / L^3 some 1e16
        # times the railpad and ballast stiffness) makes it singular.
        p = model.params
        raise SolverFailure(
            "static equilibrium: the track stiffness matrix is not positive definite in "
            f"double precision (rail E I / L^3 = {p.rail.EI / dm.element_length**3:.3g} N/m "
            f"against railpad k = {p.railpad.k:.3g} N/m and ballast k = {p.ballast.k:.3g} "
            "N/m): the stiffnesses span too many orders of magnitude", t=0.0)
    idx, val = model.contact_vector(0.0)
    N = val[:4]
    ridx = idx[:4]
    r = model.rail_profile(model.x0)
    k_hz = p.contact.k_hz
    load = p.static_wheel_load
    hertz = p.contact.model == "hertz"

    delta_static = hertz_static_compression(load, k_hz)
    q = np.zeros(dm.n_dof)
    q[wheel] = r - delta_static
    f_g = tr.f_gravity
    scale = max(float(np.max(np.abs(f_g))), 1.0)
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        delta = float(val @ q[idx]) + r
        f = k_hz * max(delta, 0.0) ** 1.5 if hertz else load
        R = tr.K @ q - f_g
        R[idx] += val * f
        Rz = R[wheel]
        rhs = -R[track]
        rhs[ridx] -= N * Rz
        dt = np.ascontiguousarray(rhs)
        band_solve(factor, dt)
        dq = np.zeros(dm.n_dof)
        dq[track] = dt
        dz = float(N @ dq[ridx])
        if Rz != 0.0:
            if not (hertz and delta > 0.0):
                raise SolverFailure(
                    "static equilibrium: the wheel is not in contact with the rail", t=0.0
                )
            dz -= Rz / (1.5 * k_hz * np.sqrt(delta))
        dq[wheel] = dz
        q += dq
        if np.max(np.abs(dq)) <= rtol * max(float(np.max(np.abs(q))), 1e-30):
            break
    else:
        raise SolverFailure(
            f"static equilibrium: Newton did not converge in {max_iterations} iterations", t=0.0
        )
    delta = float(val @ q[idx]) + r
    f = k_hz * max(delta, 0.0) ** 1.5 if hertz else load
    R = tr.K @ q - f_g
    R[idx] += val * f
    return StaticState(
        q=q,
        contact_force=float(f),
        compression=delta,
        x0=model.x0,
        iterations=iterations,
        residual=float(np.max(np.abs(R))) / scale,
    )
