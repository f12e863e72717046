"""HHT-alpha (Hilber, Hughes & Taylor 1977), implicit, constant microstep, factor once.

On the reduced system of :meth:`SoilSystem.reduced_matrices` (lumped M,
C = beta*K + C_b, K) plus the X-X ballast spring/damper on the rigid DOFs
(K_x, D_x: not beta-damped):

    M a_{n+1} + (1+alpha)(C v_{n+1} + K_t u_{n+1}) - alpha (C v_n + K_t u_n)
        = (1+alpha) f_{n+1} - alpha f_n,          K_t = K + K_x, C = beta K + C_b + D_x
    u_{n+1} = u_n + dt v_n + dt^2 ((1/2 - b) a_n + b a_{n+1}),
    v_{n+1} = v_n + dt ((1-g) a_n + g a_{n+1})

with b = (1 - alpha)^2 / 4, g = 1/2 - alpha (second order, unconditionally
stable, numerical dissipation growing with |alpha|; alpha = -0.05 is
ABAQUS/Standard's default). The effective matrix
A = M + (1+alpha)(g dt C + b dt^2 K_t) is factorised once per microstep size
(:mod:`railcosim.soil_server.linear_solver`); each microstep is one product with K and
one solve. Default microstep: 20 steps per period of the mesh's achievable
frequency c_s / (n_per_wavelength h). Receivers are sampled at the microstep ends.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp
from railcosim.protocol.errors import Divergence, InvalidArgument

from .integrator import Forcing, Integrator, StepRecord, copy_state
from .kernels import csr_matvec
from .linear_solver import Factor, factorize
from .mesh import achievable_frequency
from .parameters import IntegratorParameters
from .system import SoilSystem

__all__ = ["HHTIntegrator"]


class HHTIntegrator(Integrator):
    kind = "hht"

    def __init__(
        self,
        system: SoilSystem,
        params: IntegratorParameters,
        k_extra: np.ndarray,
        d_extra: np.ndarray,
    ):
        super().__init__(system, params, k_extra, d_extra)
        red = system.reduced_matrices()
        self.red = red
        n = red.n
        self.alpha = params.alpha
        self.b = 0.25 * (1.0 - self.alpha) ** 2
        self.g = 0.5 - self.alpha
        self.beta_d = red.beta
        self.m = red.M.diagonal().copy()
        self.kx = np.zeros(n)
        self.kx[red.rigid_dofs] = self.k_extra
        self.dx = red.dashpot.copy()
        self.dx[red.rigid_dofs] += self.d_extra
        f_ach = achievable_frequency(
            system.material, system.mesh.h, system.params.mesh.elements_per_wavelength
        )
        if params.dt is None and not 0.0 < f_ach < math.inf:
            raise InvalidArgument(
                "model.integrator.dt", f"the default microstep 1 / (20 f) needs the mesh's "
                f"achievable frequency f, which is {f_ach!r} Hz here; give the microstep")
        self._dt = params.dt if params.dt is not None else 1.0 / (20.0 * f_ach)
        self.vbound = params.max_velocity
        self.K = red.K
        self.u = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self._tmp = np.zeros(n)
        self._Kx = np.zeros(n)
        self._rhs = np.zeros(n)
        self._f0 = np.zeros(system.rigid.n)
        self._f1 = np.zeros(system.rigid.n)
        self._factors: dict[float, Factor] = {}
        # Receiver DOFs in the reduced system (-1: constrained component, always 0).
        self._rec = red.red_index[system.receivers.dofs]
        self.factor_seconds = 0.0

    @property
    def dt(self) -> float:
        return self._dt

    def factor(self, dt: float) -> Factor:
        """The factorised effective matrix for microstep dt (cached)."""
        got = self._factors.get(dt)
        if got is None:
            c1 = (1.0 + self.alpha) * self.g * dt
            c2 = (1.0 + self.alpha) * self.b * dt * dt
            A = (c1 * self.beta_d + c2) * self.K + sp.diags(self.m + c1 * self.dx + c2 * self.kx)
            t0 = time.perf_counter()
            got = factorize(A.tocsr(), self.params.linear_solver)
            self.factor_seconds = time.perf_counter() - t0
            if len(self._factors) > 4:
                self._factors.clear()
            self._factors[dt] = got
        return got

    def reset(self) -> None:
        for a in (self.u, self.v, self.a):
            a[...] = 0.0
        self.count = 0

    def _microstep(self, fac: Factor, dt: float) -> None:
        al, b, g, bd = self.alpha, self.b, self.g, self.beta_d
        u, v, a = self.u, self.v, self.a
        ut = u + dt * v + (0.5 - b) * dt * dt * a
        vt = v + (1.0 - g) * dt * a
        # K [(1+al)(ut + bd vt) - al (u + bd v)]: one product with K for both C and K terms.
        np.multiply(ut + bd * vt, 1.0 + al, out=self._tmp)
        self._tmp -= al * (u + bd * v)
        K = self.K
        csr_matvec(K.indptr, K.indices, K.data, self._tmp, self._Kx)
        rhs = self._rhs
        np.negative(self._Kx, out=rhs)
        rhs -= self.kx * ((1.0 + al) * ut - al * u)
        rhs -= self.dx * ((1.0 + al) * vt - al * v)
        rhs[self.red.rigid_dofs] += (1.0 + al) * self._f1 - al * self._f0
        a_new = fac.solve(rhs)
        self.u[...] = ut + b * dt * dt * a_new
        self.v[...] = vt + g * dt * a_new
        self.a[...] = a_new

    def advance(self, t: float, H: float, forcing: Forcing,
                check: Callable[[], None] | None = None) -> StepRecord:
        n = self.microsteps(H)
        dt = H / n
        fac = self.factor(dt)
        times, vel = self._sample_buffers(n)
        saved = self.save()
        s = 0
        for j in range(n):
            if check is not None:
                try:
                    check()
                except Exception:
                    self.restore(saved)
                    raise
            tau = t + j * dt
            forcing.rigid_force(tau, self._f0)
            forcing.rigid_force(tau + dt, self._f1)
            self._microstep(fac, dt)
            if not np.all(np.abs(self.v) <= self.vbound):
                self.restore(saved)
                raise Divergence(
                    f"soil velocity exceeds {self.vbound:g} m/s (or is not finite) in the HHT "
                    f"microstep [{tau:.9g}, {tau + dt:.9g}] s",
                    t=tau + dt,
                    bound=self.vbound,
                )
            self.count += 1
            if self.count % self.sample_every == 0:
                vel[s] = np.where(self._rec >= 0, self.v[self._rec], 0.0)
                times[s] = tau + dt
                s += 1
        return StepRecord(n, times, vel)

    def ground_motion(self, t: float, forcing: Forcing | None) -> np.ndarray:
        r = self.red.rigid_dofs
        return np.column_stack([self.u[r], self.v[r]])

    def _full(self, x: np.ndarray) -> np.ndarray:
        return (self.red.T @ x).reshape(self.system.mesh.shape)

    def displacement(self) -> np.ndarray:
        return self._full(self.u)

    def velocity(self) -> np.ndarray:
        return self._full(self.v)

    def save(self, reuse: Any = None) -> Any:
        """The state (copies); ``reuse``: an earlier state whose arrays are overwritten."""
        u, v, a = copy_state((self.u, self.v, self.a), None if reuse is None else reuse[:3])
        return (u, v, a, self.count)

    def restore(self, state: Any) -> None:
        u, v, a, count = state
        np.copyto(self.u, u)
        np.copyto(self.v, v)
        np.copyto(self.a, a)
        self.count = count

    def info(self) -> dict[str, Any]:
        return {
            "integrator": self.kind,
            "microstep": self._dt,
            "alpha": self.alpha,
            "newmark_beta": self.b,
            "newmark_gamma": self.g,
            "reduced_dofs": self.red.n,
            "linear_solver": self.params.linear_solver,
        }
