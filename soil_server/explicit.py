"""Explicit central differences with lumped mass, matrix-free (the default soil integrator).

Leapfrog form with the stiffness damping C = beta*K folded into one product
and the diagonal dashpots averaged over the step (second order, no stability
limit of their own):

    w_n       = u_n + beta v_{n-1/2}
    M (v_{n+1/2} - v_{n-1/2}) / dt + C_b (v_{n+1/2} + v_{n-1/2}) / 2 = f_n - K w_n
    u_{n+1}   = u_n + dt v_{n+1/2}

The state kept is (w, v, K w) plus the rigid DOFs (q, dq/dt at half steps): u is
w - beta v. One microstep is one call of :func:`kernels.explicit_microstep` (the
node update and the rigid-surface fix-up) and one :func:`kernels.stencil_apply`.

Stable microstep (Belytschko, Liu & Moran, *Nonlinear FE*, §6.3, central
difference with damping): dt <= 2/omega_max * (sqrt(1 + xi^2) - xi), with
xi = beta*omega_max/2 the stiffness-damping ratio at omega_max, and
dt = safety * that. omega_max^2 = lambda_max(M^-1 K) is estimated by power
iteration on the model's own operator (:meth:`SoilSystem.lambda_max_power`,
a Rayleigh quotient, so from below: the safety factor 0.9 covers up to a 23 %
underestimate; the Gershgorin bound, always above, is reported beside it).
Tying footprint nodes to rigid DOFs restricts the system to a subspace and
cannot raise lambda_max; the X-X ballast spring adds at most k_b / M_r (Weyl).
Microsteps are H / ceil(H / dt), so they land exactly on the macro-step end.

Receiver velocities are the leapfrog velocities v_{n+1/2}, sampled at the
half-step times t_n + dt/2; ground_motion's dq/dt at t_n is the average of
v_{n-1/2} and the next half step's velocity computed without committing it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from railcosim.protocol.errors import Divergence, InvalidArgument

from .integrator import Forcing, Integrator, StepRecord, copy_state
from .kernels import explicit_microstep, gather_receivers, rigid_tentative, stencil_apply
from .parameters import IntegratorParameters, Material
from .system import SoilSystem

__all__ = ["ExplicitIntegrator"]


def _no_microstep(system: SoilSystem, why: str, *, damped: bool = False) -> InvalidArgument:
    """The refusal of a model whose stable microstep is not a number: its material (or its
    damping) is outside what double precision resolves on this mesh. Named at the key
    that is: ``beta`` when the damping sets it, else whichever of E and rho lies further
    from the medium soil's in orders of magnitude."""
    mat = system.material
    if damped:
        field = "model.material.beta"
    else:
        field = ("model.material.E"
                 if abs(math.log10(mat.E / Material.E)) >= abs(math.log10(mat.rho / Material.rho))
                 else "model.material.rho")
    return InvalidArgument(field, f"no explicit microstep for this soil: {why}; E = {mat.E!r} "
                           f"Pa, rho = {mat.rho!r} kg/m^3, beta = {mat.beta!r} s")


class ExplicitIntegrator(Integrator):
    kind = "explicit"

    def __init__(
        self,
        system: SoilSystem,
        params: IntegratorParameters,
        k_extra: np.ndarray,
        d_extra: np.ndarray,
    ):
        super().__init__(system, params, k_extra, d_extra)
        mesh = system.mesh
        self.beta = system.material.beta
        self.lambda_power = system.lambda_max_power()
        self.lambda_gershgorin = system.lambda_max_gershgorin()
        extra = float(np.max(self.k_extra / system.rigid_mass)) if system.rigid.n else 0.0
        lam = self.lambda_power + extra
        if not (math.isfinite(lam) and lam > 0.0):
            raise _no_microstep(system, f"the highest eigenvalue of M^-1 K came out {lam!r}")
        omega = math.sqrt(lam)
        xi = 0.5 * self.beta * omega
        self.dt_critical = 2.0 / omega * (math.sqrt(1.0 + xi * xi) - xi)
        self._dt = params.safety * self.dt_critical
        if not (math.isfinite(self._dt) and self._dt > 0.0):
            raise _no_microstep(system, f"the stable microstep came out {self._dt!r} s "
                                f"(damping ratio {xi:.3g} at omega_max {omega:.3g} rad/s, "
                                f"safety {params.safety!r})", damped=xi > 1.0)
        self.vbound = params.max_velocity
        # State.
        self.w = np.zeros(mesh.shape)
        self.v = np.zeros(mesh.shape)
        self.Kw = np.zeros(mesh.shape)
        n = system.rigid.n
        self.q = np.zeros(n)
        self.vq = np.zeros(n)
        self.last_dt = self._dt
        # Rollback copies (a failed step leaves the state as it was, Solver rule 6).
        self._backup = [np.empty_like(a) for a in (self.w, self.v, self.Kw, self.q, self.vq)]
        # Scratch and flat views for the serial kernels.
        self._bad = np.zeros(mesh.nz * mesh.ny, dtype=np.bool_)
        self._f = np.zeros(n)
        self._vt = np.zeros(n)
        N = mesh.n_nodes
        self._Kz = self.Kw.reshape(-1)[2 * N :]
        self._vz = self.v.reshape(-1)[2 * N :]
        self._wz = self.w.reshape(-1)[2 * N :]
        self._vflat = self.v.reshape(-1)
        self._coeff: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def dt(self) -> float:
        return self._dt

    def _coefficients(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Per-node-type A1 = (m - dt c/2)/(m + dt c/2), A2 = dt/(m + dt c/2) (0 if constrained)."""
        got = self._coeff.get(dt)
        if got is None:
            tab = self.system.tables
            m = tab.mass[..., None]
            h = 0.5 * dt * tab.dashpot
            free = ~tab.constrained
            A1 = np.ascontiguousarray(np.where(free, (m - h) / (m + h), 0.0))
            A2 = np.ascontiguousarray(np.where(free, dt / (m + h), 0.0))
            if len(self._coeff) > 8:
                self._coeff.clear()
            got = self._coeff[dt] = (A1, A2)
        return got

    def reset(self) -> None:
        for a in (self.w, self.v, self.Kw, self.q, self.vq):
            a[...] = 0.0
        self.count = 0

    def _keep(self) -> None:
        for dst, src in zip(self._backup, (self.w, self.v, self.Kw, self.q, self.vq), strict=True):
            np.copyto(dst, src)

    def _rollback(self, count: int) -> None:
        for src, dst in zip(self._backup, (self.w, self.v, self.Kw, self.q, self.vq), strict=True):
            np.copyto(dst, src)
        self.count = count

    def advance(self, t: float, H: float, forcing: Forcing,
                check: Callable[[], None] | None = None) -> StepRecord:
        n = self.microsteps(H)
        dt = H / n
        A1, A2 = self._coefficients(dt)
        times, vel = self._sample_buffers(n)
        count0 = self.count
        self._keep()
        rig = self.system.rigid
        S = self.system.tables.stencil
        sparse = self.system.tables.sparse_interior
        rec = self.system.receivers.dofs
        every = self.sample_every
        s = 0
        for j in range(n):
            if check is not None:
                try:
                    check()
                except Exception:
                    self._rollback(count0)
                    raise
            tau = t + j * dt
            forcing.rigid_force(tau, self._f)
            ok = explicit_microstep(
                self.Kw, self.v, self.w, A1, A2, self.beta, dt, self.vbound, self._bad,
                self._Kz, self._vz, self._wz, rig.ptr, rig.nodes, self.system.rigid_mass,
                self.k_extra, self.d_extra, self._f, self.q, self.vq,
            )  # fmt: skip
            if not ok:
                self._rollback(count0)
                raise Divergence(
                    f"soil velocity exceeds {self.vbound:g} m/s (or is not finite) in the "
                    f"explicit microstep [{tau:.9g}, {tau + dt:.9g}] s",
                    t=tau + dt,
                    bound=self.vbound,
                )
            stencil_apply(self.w, self.Kw, S, sparse)
            self.count += 1
            if self.count % every == 0:
                gather_receivers(self._vflat, rec, vel[s])
                times[s] = tau + 0.5 * dt
                s += 1
        self.last_dt = dt
        return StepRecord(n, times, vel)

    def ground_motion(self, t: float, forcing: Forcing | None) -> np.ndarray:
        out = np.empty((self.system.rigid.n, 2))
        out[:, 0] = self.q
        if forcing is None:
            out[:, 1] = self.vq
            return out
        forcing.rigid_force(t, self._f)
        rig = self.system.rigid
        rigid_tentative(
            self._Kz,
            rig.ptr,
            rig.nodes,
            self.system.rigid_mass,
            self.k_extra,
            self.d_extra,
            self._f,
            self.q,
            self.vq,
            self.last_dt,
            self._vt,
        )
        out[:, 1] = 0.5 * (self.vq + self._vt)
        return out

    def displacement(self) -> np.ndarray:
        return self.w - self.beta * self.v

    def velocity(self) -> np.ndarray:
        return self.v.copy()

    def save(self, reuse: Any = None) -> Any:
        """The state (copies); ``reuse``: an earlier state whose arrays are overwritten."""
        live = (self.w, self.v, self.Kw, self.q, self.vq)
        arrays = copy_state(live, None if reuse is None else reuse[0])
        return (arrays, self.count, self.last_dt)

    def restore(self, state: Any) -> None:
        arrays, count, last_dt = state
        for dst, src in zip((self.w, self.v, self.Kw, self.q, self.vq), arrays, strict=True):
            np.copyto(dst, src)
        self.count = count
        self.last_dt = last_dt

    def info(self) -> dict[str, Any]:
        return {
            "integrator": self.kind,
            "microstep": self._dt,
            "microstep_critical": self.dt_critical,
            "safety": self.params.safety,
            "lambda_max_power": self.lambda_power,
            "lambda_max_gershgorin": self.lambda_gershgorin,
            "omega_max": math.sqrt(self.lambda_power),
            "damping_ratio_at_omega_max": 0.5 * self.beta * math.sqrt(self.lambda_power),
        }

