"""One trapezoidal rule (Newmark beta = 1/4, gamma = 1/2) for the whole coupled system.

Microstep h from t_n to t_{n+1} = t_n + h, in increments D = x_{n+1} - x_n of
the global displacement x = [q ; u] (rounding stays at the level of D):

    A D = F - K x_n + M (4/h v_n + a_n) + C v_n - g_{n+1} f_c,   A = K + 2/h C + 4/h^2 M,
    v_{n+1} = 2/h D - v_n,   a_{n+1} = 4/h^2 D - 4/h v_n - a_n,

with K, C, M the global matrices of :class:`railcosim.monolithic.system.CoupledSystem`
(the ballast elements inside them, so the interface is solved exactly every
microstep) and f_c the Hertz force at t_{n+1}. Block elimination by the
Schur complement on the upper block:

    A = [[A_v, -c_b E_c E_r^T], [-c_b E_r E_c^T, A_s]],   c_b = k_b + 2 d_b/h,
    Z = A_s^-1 E_r  (once per h),   S = A_v - c_b^2 E_c (E_r^T Z) E_c^T  (dense, n_v x n_v),

    y_s = A_s^-1 r_s                                    (one soil solve)
    D_v = S^-1 (r_v + c_b E_c y_s[r]) - f_c S^-1 g      (two small dense solves)
    D_s = y_s + c_b Z D_v[c]                            (sparse, n_c columns)

The contact is the only nonlinearity and lives on the upper block: with
D_v,b the increment without it and y = S^-1 g, the compression solves the
scalar equation delta + (g . y) k_Hz delta^1.5 = g . (q_n + D_v,b) + r by
Newton (railcosim.vehicle_server.contact.compression_root) — the same condensation as
the vehicle server's integrator, now with the soil's flexibility inside S.
So a Newton iteration costs nothing extra: no refactorisation, one soil
solve per microstep whatever the contact does.

The soil solve starts from the predictor D_s0 = h v_n + h^2/2 a_n, whose
residual r_s - A_s D_s0 is the dynamic residual of the soil rows at the
predicted state (one sparse product with K_s), and corrects it by PCG
(:mod:`railcosim.monolithic.soil_solve`).

Undamped and with a constant load, this scheme conserves
E = 1/2 v^T M v + 1/2 x^T K x - F^T x exactly; with damping,
E_{n+1} - E_n = -h/4 (v_n + v_{n+1})^T C (v_n + v_{n+1}) (the tests check both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from railcosim.protocol.errors import SolverFailure
from railcosim.vehicle_server.contact import compression_root

from .soil_solve import SoilBlockSolver, _norm
from .system import CoupledSystem

__all__ = ["State", "Trapezoidal"]


@dataclass
class State:
    """Displacement, velocity, acceleration of both blocks at time t, and the contact."""

    t: float
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray
    w: np.ndarray
    b: np.ndarray
    contact_force: float = 0.0
    compression: float = 0.0

    def copy(self) -> State:
        return State(self.t, self.q.copy(), self.v.copy(), self.a.copy(), self.u.copy(),
                     self.w.copy(), self.b.copy(), self.contact_force, self.compression)


class Trapezoidal:
    """Advance a :class:`CoupledSystem` with a constant microstep ``h``.

    ``soil_solver``: "auto" | "pcg" | "direct" (:class:`SoilBlockSolver`);
    ``rtol``: the soil solve's relative residual; ``newton_rtol``: the contact's.
    """

    def __init__(
        self,
        system: CoupledSystem,
        h: float,
        *,
        soil_solver: str = "auto",
        rtol: float = 1e-9,
        newton_rtol: float = 1e-13,
        newton_max_iterations: int = 50,
    ):
        self.system = system
        self.h = float(h)
        self.newton_rtol = newton_rtol
        self.newton_max_iterations = newton_max_iterations
        up, lo = system.upper, system.lower
        h = self.h
        self.c_b = system.k_b + 2.0 * system.d_b / h
        self.soil = SoilBlockSolver(lo, h, self.c_b, soil_solver, rtol=rtol)
        self.Z = self.soil.rigid_response(lo.rigid)
        W = np.asarray((self.Z[lo.rigid, :]).todense())
        Av = (up.K + 2.0 / h * up.C + 4.0 / (h * h) * up.M).toarray()
        c = up.coupling
        S = Av.copy()
        S[np.ix_(c, c)] -= self.c_b**2 * W
        try:
            fac = sla.cho_factor(S, lower=False, check_finite=True)
        except np.linalg.LinAlgError as exc:
            raise SolverFailure(f"coupled effective matrix is not positive definite: {exc}") \
                from exc
        # S^-1 explicitly (n_v <= ~500): per microstep one product, done by einsum, not
        # LAPACK/BLAS, whose threads cost milliseconds per call on a busy shared host.
        self.Sinv = np.ascontiguousarray(sla.cho_solve(fac, np.eye(up.n)))
        self.Mv, self.Cv, self.Kv = up.M, up.C, up.K
        self.microsteps = 0
        self.newton_iterations = 0
        self.soil_iterations = 0

    # ---- one microstep ----------------------------------------------------------------

    def step(self, s: State) -> None:
        """Advance ``s`` in place by one microstep h (raises SolverFailure, ``s`` unchanged)."""
        sysm = self.system
        up, lo = sysm.upper, sysm.lower
        h = self.h
        c, r = up.coupling, lo.rigid
        kb, db = sysm.k_b, sysm.d_b
        t1 = s.t + h
        # lower block: residual at the predictor, one sparse product with K_s
        x0 = h * s.w + 0.5 * h * h * s.b
        u_p = s.u + x0
        w_p = 2.0 / h * x0 - s.w
        b_p = 4.0 / (h * h) * x0 - 4.0 / h * s.w - s.b
        r_s = lo.f - lo.m * b_p - lo.c * w_p
        r_s -= lo.K @ (u_p + lo.beta * w_p)
        r_s[r] -= kb * (u_p[r] - s.q[c]) + db * (w_p[r] + s.v[c])
        dy, its = self.soil.solve(r_s, scale=_norm(self.soil.d * x0))
        y_s = x0 + dy
        # upper block, condensed
        r_v = up.f - self.Kv @ s.q + self.Mv @ (4.0 / h * s.v + s.a) + self.Cv @ s.v
        r_v[c] += kb * s.u[r] - db * s.w[r] + self.c_b * y_s[r]
        D = np.einsum("ij,j->i", self.Sinv, r_v)
        f, delta, nit = self._contact(t1, s.q, D)
        # the soil increment with the final coupling-sleeper increments
        D_s = y_s + self.c_b * (self.Z @ D[c])
        if not (np.all(np.isfinite(D)) and np.all(np.isfinite(D_s))):
            raise SolverFailure("monolithic state became non-finite", t=t1)
        for x, vel, acc, d in ((s.q, s.v, s.a, D), (s.u, s.w, s.b, D_s)):
            x += d
            acc *= -1.0
            acc -= 4.0 / h * vel
            acc += 4.0 / (h * h) * d
            vel *= -1.0
            vel += 2.0 / h * d
        s.t = t1
        s.contact_force = f
        s.compression = delta
        self.microsteps += 1
        self.newton_iterations += nit
        self.soil_iterations += its

    def _contact(self, t1: float, q: np.ndarray, D: np.ndarray) -> tuple[float, float, int]:
        """Apply the contact at t1 to the increment D in place; (force, compression, iterations)."""
        con = self.system.contact
        if con is None:
            return 0.0, 0.0, 0
        idx, val, rr = con.at(t1)
        y = np.einsum("ij,j->i", self.Sinv[:, idx], val)  # S^-1 g (S symmetric)
        delta0 = float(val @ (q[idx] + D[idx])) + rr
        cy = float(val @ y[idx])
        if con.load is not None:  # moving force: constant load whatever the compression
            D -= y * con.load
            return con.load, delta0 - cy * con.load, 0
        delta, nit = compression_root(delta0, cy, con.k_hz, self.newton_rtol,
                                      self.newton_max_iterations)
        if nit < 0:
            raise SolverFailure("Newton on the Hertz contact did not converge", t=t1)
        f = con.k_hz * delta**1.5 if delta > 0.0 else 0.0
        D -= y * f
        return f, delta, nit
